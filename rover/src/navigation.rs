//! Dead reckoning: the rover's pose estimate from its own sensors only (wheel
//! odometry for distance, the IMU for attitude and heading), never from the
//! simulator's truth.
//!
//! Each [`Sensors`](vap_protocol::Message::Sensors) reading gives the wheels'
//! cumulative distance and the IMU averaged over the period. Attitude comes
//! from the accelerometer (gravity's reaction: the model has no other
//! acceleration worth the name at rover speeds), heading from the gyro's rate
//! about the world vertical, distance from the wheels projected on the
//! horizontal by the pitch. Slip makes the wheels overstate the distance; it is
//! not corrected here (a visual odometry comes later).

use vap_protocol::Pose2;
use vap_protocol::angle::wrap_pi;
use vap_protocol::hardware::{ImuReading, WheelOdometry};

/// What the rover knows of itself at an instant: its pose estimate and its
/// attitude (from its own sensors).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Estimate {
    /// The planar pose, site frame.
    pub pose: Pose2,
    /// Roll, radians (> 0: left side up).
    pub roll_rad: f64,
    /// Pitch, radians (> 0: nose up).
    pub pitch_rad: f64,
    /// Height above the start, metres (the wheels' distance times the sine of the
    /// pitch, summed: it drifts; the perception registers it against the ground seen).
    pub z_m: f64,
}

impl Estimate {
    /// The estimate as a 3D pose (for placing what the mast sees).
    pub fn pose3(&self) -> vap_protocol::hardware::Pose3 {
        vap_protocol::hardware::Pose3 {
            x_m: self.pose.x_m,
            y_m: self.pose.y_m,
            z_m: self.z_m,
            roll_rad: self.roll_rad,
            pitch_rad: self.pitch_rad,
            yaw_rad: self.pose.yaw_rad,
        }
    }

    /// A level estimate at `pose`.
    pub fn level(pose: Pose2) -> Self {
        Estimate { pose, roll_rad: 0.0, pitch_rad: 0.0, z_m: 0.0 }
    }
}

/// Largest gyro rate, about any axis, of a reading taken standing still, rad/s: a
/// MEMS gyro's bias is some 1e-4 rad/s and its noise averaged over a reading less; a
/// reading above this is motion (0.1 deg/s), never learnt as bias.
pub const STILL_GYRO_MAX_RADPS: f64 = 2e-3;

/// The dead-reckoned pose and what it was built from.
#[derive(Clone, Debug, PartialEq)]
pub struct DeadReckoning {
    pose: Pose2,
    roll_rad: f64,
    pitch_rad: f64,
    z_m: f64,
    /// Sum of the gyro's readings while the rover stood still, and their count: the
    /// estimate of its bias (zero-velocity update).
    still_gyro_sum: [f64; 3],
    still_readings: u64,
    last_wheel_m: Option<f64>,
    /// The wheels' differential heading at the last still-or-not check.
    last_wheel_heading_rad: Option<f64>,
    driven_m: f64,
    readings: u64,
}

impl DeadReckoning {
    /// Starts at a known pose (the landing site, given by Earth).
    pub fn new(start: Pose2) -> Self {
        DeadReckoning {
            pose: start,
            roll_rad: 0.0,
            pitch_rad: 0.0,
            z_m: 0.0,
            still_gyro_sum: [0.0; 3],
            still_readings: 0,
            last_wheel_m: None,
            last_wheel_heading_rad: None,
            driven_m: 0.0,
            readings: 0,
        }
    }

    /// The estimated planar pose, site frame.
    pub fn pose(&self) -> Pose2 {
        self.pose
    }

    /// The pose and attitude together.
    pub fn estimate(&self) -> Estimate {
        Estimate { pose: self.pose, roll_rad: self.roll_rad, pitch_rad: self.pitch_rad, z_m: self.z_m }
    }

    /// Roll and pitch from the accelerometer, radians (roll > 0 left side up, pitch > 0 nose up).
    pub fn attitude(&self) -> (f64, f64) {
        (self.roll_rad, self.pitch_rad)
    }

    /// Wheel distance since the first reading, metres.
    pub fn driven_m(&self) -> f64 {
        self.driven_m
    }

    /// How many readings were integrated.
    pub fn readings(&self) -> u64 {
        self.readings
    }

    /// The gyro's bias as estimated from the readings taken standing still, rad/s
    /// (zero until the rover has stood still).
    pub fn gyro_bias_radps(&self) -> [f64; 3] {
        if self.still_readings == 0 {
            return [0.0; 3];
        }
        self.still_gyro_sum.map(|s| s / self.still_readings as f64)
    }

    /// Integrates one sensor reading taken standing still (the rover commanded no motion
    /// and its wheels did not turn): the gyro's reading is its bias, added to the bias
    /// estimate, and the heading is not integrated (a zero-velocity update: a rover
    /// that stops to look for minutes would otherwise turn by its gyro's bias).
    ///
    /// A reading is no still reading, whatever the caller says, when the wheels turned
    /// (distance or differential heading: a turn in place moves no distance) or the
    /// gyro reads a rate no bias has ([`STILL_GYRO_MAX_RADPS`]): a stop that reached
    /// the chassis late leaves motion in readings taken after it was sent, and a turn
    /// learnt as bias would turn the estimate for the rest of the mission.
    pub fn update_still(&mut self, period_s: f64, wheels: &WheelOdometry, imu: &ImuReading) {
        let wheel_distance_m = wheels.distance_m;
        let moved = self.last_wheel_m.is_some_and(|last| (wheel_distance_m - last).abs() > 1e-6)
            || self.last_wheel_heading_rad.is_some_and(|last| (wheels.heading_rad - last).abs() > 1e-6);
        self.last_wheel_heading_rad = Some(wheels.heading_rad);
        let turning = imu.gyro_radps.iter().any(|g| !g.is_finite() || g.abs() > STILL_GYRO_MAX_RADPS);
        if moved || turning {
            return self.update(period_s, wheel_distance_m, imu);
        }
        for (s, g) in self.still_gyro_sum.iter_mut().zip(imu.gyro_radps) {
            *s += g;
        }
        self.still_readings += 1;
        let unbiased = ImuReading { gyro_radps: self.gyro_bias_radps(), ..*imu };
        self.update(period_s, wheel_distance_m, &unbiased);
    }

    /// Integrates one sensor reading covering `period_s` mission seconds, the gyro's
    /// bias estimate ([`Self::gyro_bias_radps`]) taken off its reading.
    pub fn update(&mut self, period_s: f64, wheel_distance_m: f64, imu: &ImuReading) {
        let bias = self.gyro_bias_radps();
        let imu = &ImuReading { gyro_radps: std::array::from_fn(|k| imu.gyro_radps[k] - bias[k]), ..*imu };
        let first = self.readings == 0;
        self.readings += 1;
        let (r0, p0) = (self.roll_rad, self.pitch_rad);
        let [ax, ay, az] = imu.accel_mps2;
        if ax.is_finite() && ay.is_finite() && az.is_finite() && (ax, ay, az) != (0.0, 0.0, 0.0) {
            // Specific force at rest is g (sin p, cos p sin r, cos p cos r) in the body frame.
            self.roll_rad = ay.atan2(az);
            self.pitch_rad = ax.atan2(ay.hypot(az));
        }
        let (r0, p0) = if first { (self.roll_rad, self.pitch_rad) } else { (r0, p0) };
        // Attitude at mid-period.
        let (r, p) = (0.5 * (r0 + self.roll_rad), 0.5 * (p0 + self.pitch_rad));
        let [gx, gy, gz] = imu.gyro_radps;
        let dyaw = if period_s.is_finite() && period_s > 0.0 {
            // The body rate's component about the world vertical (the z row of
            // world_from_body, which does not depend on yaw), less the part of it
            // the roll rate contributes on a pitched body (yaw, -pitch, roll Euler angles).
            let vertical = p.sin() * gx + p.cos() * (r.sin() * gy + r.cos() * gz);
            vertical * period_s - (self.roll_rad - r0) * p.sin()
        } else {
            0.0
        };
        let ds = match self.last_wheel_m {
            Some(last) if wheel_distance_m.is_finite() => wheel_distance_m - last,
            _ => 0.0,
        };
        if wheel_distance_m.is_finite() {
            self.last_wheel_m = Some(wheel_distance_m);
        }
        self.driven_m += ds.abs();
        let mid = self.pose.yaw_rad + 0.5 * dyaw;
        let horizontal = ds * p.cos();
        // Pitch is positive nose up (the IMU's x points forward and up the slope).
        self.z_m += ds * p.sin();
        self.pose.x_m += horizontal * mid.cos();
        self.pose.y_m += horizontal * mid.sin();
        self.pose.yaw_rad = wrap_pi(self.pose.yaw_rad + dyaw);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const G: f64 = 3.711;

    fn level(gz: f64) -> ImuReading {
        ImuReading { gyro_radps: [0.0, 0.0, gz], accel_mps2: [0.0, 0.0, G] }
    }

    #[test]
    fn straight_then_a_quarter_turn_then_straight() {
        let mut dr = DeadReckoning::new(Pose2 { x_m: 1.0, y_m: 2.0, yaw_rad: 0.0 });
        dr.update(0.5, 10.0, &level(0.0)); // first reading: the wheel baseline
        assert_eq!(dr.pose(), Pose2 { x_m: 1.0, y_m: 2.0, yaw_rad: 0.0 });
        for k in 1..=10 {
            dr.update(0.5, 10.0 + 0.05 * k as f64, &level(0.0));
        }
        assert!((dr.pose().x_m - 1.5).abs() < 1e-9, "{:?}", dr.pose());
        // Turn in place: pi/2 in 10 readings of 0.5 s.
        for _ in 0..10 {
            dr.update(0.5, 10.5, &level(std::f64::consts::FRAC_PI_2 / 5.0));
        }
        assert!((dr.pose().yaw_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
        for k in 1..=20 {
            dr.update(0.5, 10.5 + 0.05 * k as f64, &level(0.0));
        }
        let p = dr.pose();
        assert!((p.x_m - 1.5).abs() < 1e-9 && (p.y_m - 3.0).abs() < 1e-9, "{p:?}");
        assert!((dr.driven_m() - 1.5).abs() < 1e-9);
    }

    #[test]
    fn attitude_from_gravity_and_distance_on_the_horizontal() {
        let (roll, pitch) = (0.1f64, 0.3f64);
        let accel = [G * pitch.sin(), G * pitch.cos() * roll.sin(), G * pitch.cos() * roll.cos()];
        let imu = ImuReading { gyro_radps: [0.0; 3], accel_mps2: accel };
        let mut dr = DeadReckoning::new(Pose2::default());
        dr.update(0.5, 0.0, &imu);
        dr.update(0.5, 1.0, &imu);
        let (r, p) = dr.attitude();
        assert!((r - roll).abs() < 1e-12 && (p - pitch).abs() < 1e-12);
        assert!((dr.pose().x_m - pitch.cos()).abs() < 1e-12, "a metre up a slope is less on the map");
    }

    #[test]
    fn the_heading_rate_is_taken_about_the_vertical_on_a_slope() {
        // Pitched 20 degrees, turning about the world vertical at w: the body sees
        // w sin(p) about x and w cos(p) about z.
        let (pitch, w) = (20f64.to_radians(), 0.1);
        let imu = ImuReading {
            gyro_radps: [w * pitch.sin(), 0.0, w * pitch.cos()],
            accel_mps2: [G * pitch.sin(), 0.0, G * pitch.cos()],
        };
        let mut dr = DeadReckoning::new(Pose2::default());
        dr.update(1.0, 0.0, &imu);
        assert!((dr.pose().yaw_rad - w).abs() < 1e-12, "{}", dr.pose().yaw_rad);
    }

    #[test]
    fn standing_still_learns_the_gyro_bias_instead_of_turning() {
        let bias = 5e-5;
        let biased = |gz: f64| ImuReading { gyro_radps: [0.0, 0.0, gz + bias], accel_mps2: [0.0, 0.0, G] };
        let (mut blind, mut zupt) = (DeadReckoning::new(Pose2::default()), DeadReckoning::new(Pose2::default()));
        // 2000 s standing (a stop to look), then 10 m straight ahead at 0.1 m/s.
        for k in 0..4000 {
            let _ = k;
            blind.update(0.5, 0.0, &biased(0.0));
            zupt.update_still(0.5, &wheels(0.0, 0.0), &biased(0.0));
        }
        assert!((blind.pose().yaw_rad - 0.1).abs() < 1e-9, "the bias turned it {}", blind.pose().yaw_rad);
        assert_eq!(zupt.pose().yaw_rad, 0.0);
        assert!((zupt.gyro_bias_radps()[2] - bias).abs() < 1e-12);
        for k in 1..=200 {
            zupt.update(0.5, 0.05 * k as f64, &biased(0.0));
        }
        let p = zupt.pose();
        assert!(p.yaw_rad.abs() < 1e-12 && (p.x_m - 10.0).abs() < 1e-9 && p.y_m.abs() < 1e-9, "{p:?}");
        // A reading whose wheels moved is no still reading, whatever it is called.
        let mut moved = DeadReckoning::new(Pose2::default());
        moved.update_still(0.5, &wheels(0.0, 0.0), &biased(0.0));
        moved.update_still(0.5, &wheels(0.05, 0.0), &biased(0.1));
        assert!(moved.pose().yaw_rad > 0.04 && moved.pose().x_m > 0.04, "{:?}", moved.pose());
    }

    #[test]
    fn a_turn_in_place_after_the_stop_was_sent_is_no_still_reading() {
        let bias = 5e-5;
        let biased = |gz: f64| ImuReading { gyro_radps: [0.0, 0.0, gz + bias], accel_mps2: [0.0, 0.0, G] };
        let mut dr = DeadReckoning::new(Pose2::default());
        for _ in 0..100 {
            dr.update_still(0.5, &wheels(0.0, 0.0), &biased(0.0));
        }
        // The stop reached the chassis late: two readings turning in place at 0.25
        // rad/s (no wheel distance, the wheels' differential heading changing), called
        // still by the caller. Integrated, not learnt as bias.
        dr.update_still(0.5, &wheels(0.0, 0.125), &biased(0.25));
        dr.update_still(0.5, &wheels(0.0, 0.25), &biased(0.25));
        assert!((dr.pose().yaw_rad - 0.25).abs() < 1e-9, "{}", dr.pose().yaw_rad);
        assert!((dr.gyro_bias_radps()[2] - bias).abs() < 1e-12, "{:?}", dr.gyro_bias_radps());
        // Even when the wheels' heading says nothing (a skid), the gyro's rate does.
        dr.update_still(0.5, &wheels(0.0, 0.25), &biased(0.1));
        assert!((dr.pose().yaw_rad - 0.3).abs() < 1e-9, "{}", dr.pose().yaw_rad);
        assert!((dr.gyro_bias_radps()[2] - bias).abs() < 1e-12, "{:?}", dr.gyro_bias_radps());
        // Standing: learnt again.
        dr.update_still(0.5, &wheels(0.0, 0.25), &biased(0.0));
        assert!((dr.pose().yaw_rad - 0.3).abs() < 1e-9);
    }

    fn wheels(distance_m: f64, heading_rad: f64) -> WheelOdometry {
        WheelOdometry { distance_m, heading_rad }
    }
}
