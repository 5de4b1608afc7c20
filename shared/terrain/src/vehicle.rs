//! The rover on the terrain, as plain physics for the hardware simulation: the pose
//! following the ground from the wheel contacts, wheel slip, odometry and an IMU with
//! seeded noise and bias, and the safety check that stops the rover with a fault.
//!
//! Commands, readings and poses are the protocol's own types
//! ([`vap_protocol::hardware`]: [`DriveCommand`], [`WheelOdometry`], [`ImuReading`],
//! [`Pose3`]), so what the simulator serves is what this module computes.
//! Conventions as in [`Pose3`]: body x forward, y left, z up; roll > 0 left side up,
//! pitch > 0 nose up; yaw counter-clockwise from east.
//!
//! The gyro reads the exact mean body rate of each step: the rotation vector
//! between the attitudes before and after the step, over its duration
//! ([`body_rate`]), so integrating its noise-free readings gives back the true
//! attitude, on any ground. Bias (drawn once per seed) and white noise come on
//! top; the Gaussian draws are `rand_distr`'s standard normal on a seeded ChaCha8.

use rand::{Rng as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use vap_protocol::hardware::{BodyAlong, BodySide, DriveCommand, ImuReading, Pose3, WheelOdometry};

use crate::rig::world_from_body;
use crate::site::{Patch, Site, Surface};

/// Martian gravity, m/s^2.
pub const MARS_GRAVITY: f64 = 3.711;

/// The rover's chassis and limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RoverGeometry {
    /// Distance between front and rear axles, metres.
    pub wheelbase_m: f64,
    /// Distance between left and right wheels, metres.
    pub track_m: f64,
    /// Wheel radius, metres.
    pub wheel_radius_m: f64,
    /// Ground clearance under the body, metres.
    pub clearance_m: f64,
    /// Roll beyond which the rover would tip, degrees.
    pub max_roll_deg: f64,
    /// Pitch beyond which the rover would tip, degrees.
    pub max_pitch_deg: f64,
}

impl Default for RoverGeometry {
    fn default() -> Self {
        Self {
            wheelbase_m: 1.2,
            track_m: 1.0,
            wheel_radius_m: 0.2,
            clearance_m: 0.3,
            max_roll_deg: 25.0,
            max_pitch_deg: 25.0,
        }
    }
}

/// Wheel slip: the fraction of the wheels' travel lost.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SlipModel {
    /// Slip on flat firm ground.
    pub base: f64,
    /// Extra slip per degree of uphill pitch.
    pub per_uphill_deg: f64,
    /// Extra slip on sand.
    pub sand: f64,
    /// Relative random variation of the slip (seeded).
    pub jitter: f64,
}

impl Default for SlipModel {
    fn default() -> Self {
        Self { base: 0.02, per_uphill_deg: 0.012, sand: 0.15, jitter: 0.2 }
    }
}

/// Sensor noise and bias.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorModel {
    /// Odometry: relative error of the wheel travel of each step (scale), 1 sigma.
    pub odometry_scale_sigma: f64,
    /// Gyro white noise, rad/s, 1 sigma per step reading.
    pub gyro_noise_radps: f64,
    /// Gyro bias bound, rad/s (each axis drawn once, uniform in +-).
    pub gyro_bias_radps: f64,
    /// Accelerometer white noise, m/s^2, 1 sigma per step reading.
    pub accel_noise_mps2: f64,
    /// Accelerometer bias bound, m/s^2 (each axis drawn once, uniform in +-).
    pub accel_bias_mps2: f64,
}

impl Default for SensorModel {
    fn default() -> Self {
        Self {
            odometry_scale_sigma: 0.01,
            gyro_noise_radps: 2e-4,
            gyro_bias_radps: 5e-5,
            accel_noise_mps2: 5e-3,
            accel_bias_mps2: 2e-3,
        }
    }
}

/// All vehicle parameters.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VehicleConfig {
    /// Chassis and limits.
    pub geometry: RoverGeometry,
    /// Slip.
    pub slip: SlipModel,
    /// Sensors.
    pub sensors: SensorModel,
}

/// Why the rover stopped, as the simulator's truth (the rock's height and
/// position are truth: the rover's sensors only feel where on the belly it
/// pressed, see [`vap_protocol::hardware::HardwareFault`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, thiserror::Error)]
pub enum Fault {
    /// The pose would tip beyond a limit.
    #[error("tip-over risk: roll {roll_deg:.1} deg, pitch {pitch_deg:.1} deg beyond limits")]
    TipOver {
        /// Roll the move would reach, degrees.
        roll_deg: f64,
        /// Pitch the move would reach, degrees.
        pitch_deg: f64,
    },
    /// A rock under the body is taller than the clearance.
    #[error(
        "rock of {height_m:.2} m at ({x_m:.2}, {y_m:.2}) is taller than the clearance \
         (under the {along} {side} of the belly)"
    )]
    RockStrike {
        /// The rock's height, metres.
        height_m: f64,
        /// The rock's centre, site frame, east, metres.
        x_m: f64,
        /// The rock's centre, site frame, north, metres.
        y_m: f64,
        /// Which third of the belly pan, along the body, it is under.
        along: BodyAlong,
        /// Which third of the belly pan, across the body, it is under.
        side: BodySide,
    },
    /// The move would leave the site.
    #[error("position ({x_m:.1}, {y_m:.1}) is outside the site")]
    OutOfSite {
        /// Where, site frame, east, metres.
        x_m: f64,
        /// Where, site frame, north, metres.
        y_m: f64,
    },
}

/// Body-frame positions (x forward, y left) of the four wheels: FL, FR, RL, RR.
pub fn wheel_offsets(g: &RoverGeometry) -> [(f64, f64); 4] {
    let (a, b) = (0.5 * g.wheelbase_m, 0.5 * g.track_m);
    [(a, b), (a, -b), (-a, b), (-a, -b)]
}

/// Height where a wheel at (x, y) rests: the highest ground under its contact patch
/// (five points along the heading within +-0.6 wheel radius), on a patch of the site
/// that holds them ([`Site::patch`]: the same heights as [`Site::height`]).
pub fn wheel_contact(ground: &Patch<'_>, x: f64, y: f64, yaw: f64, radius: f64) -> f64 {
    let (s, c) = yaw.sin_cos();
    (-2..=2)
        .map(|k| {
            let d = 0.3 * radius * k as f64;
            ground.height(x + d * c, y + d * s)
        })
        .fold(f64::NEG_INFINITY, f64::max)
}

/// The pose of the rover at (x, y, yaw) resting on its four wheel contacts: z the mean
/// contact height, pitch from front against rear, roll from left against right.
pub fn settle(site: &Site, x: f64, y: f64, yaw: f64, g: &RoverGeometry) -> Pose3 {
    let (s, c) = yaw.sin_cos();
    // Every contact point lies within this of (x, y): one patch for the twenty of them.
    let reach = (0.5 * g.wheelbase_m + 0.6 * g.wheel_radius_m).hypot(0.5 * g.track_m) + 1e-6;
    let ground = site.patch(x - reach, y - reach, x + reach, y + reach);
    let z: Vec<f64> = wheel_offsets(g)
        .iter()
        .map(|&(fx, ly)| wheel_contact(&ground, x + fx * c - ly * s, y + fx * s + ly * c, yaw, g.wheel_radius_m))
        .collect();
    let front = 0.5 * (z[0] + z[1]);
    let rear = 0.5 * (z[2] + z[3]);
    let left = 0.5 * (z[0] + z[2]);
    let right = 0.5 * (z[1] + z[3]);
    Pose3 {
        x_m: x,
        y_m: y,
        z_m: 0.25 * (z[0] + z[1] + z[2] + z[3]),
        roll_rad: ((left - right) / g.track_m).atan(),
        pitch_rad: ((front - rear) / g.wheelbase_m).atan(),
        yaw_rad: yaw,
    }
}

/// Half-length and half-width of the belly pan, metres: from the front wheels'
/// leading edge to the rear wheels' trailing edge, between the wheel tracks.
fn belly_half_extent_m(g: &RoverGeometry) -> (f64, f64) {
    (0.5 * g.wheelbase_m + g.wheel_radius_m, 0.5 * g.track_m)
}

/// Which thirds of the belly pan (along, across) a point at body coordinates
/// (`forward_m`, `left_m`) presses on; outside the pan, the nearest third.
pub fn belly_zone(forward_m: f64, left_m: f64, g: &RoverGeometry) -> (BodyAlong, BodySide) {
    let (a, b) = belly_half_extent_m(g);
    let along = third(forward_m, a, [BodyAlong::Front, BodyAlong::Middle, BodyAlong::Rear]);
    let side = third(left_m, b, [BodySide::Left, BodySide::Centre, BodySide::Right]);
    (along, side)
}

/// The third of `[-half, half]` that `v` falls in: `[high, middle, low]`, the
/// middle one closed (`|v| <= half / 3`).
fn third<T>(v: f64, half: f64, [high, middle, low]: [T; 3]) -> T {
    if v > half / 3.0 {
        high
    } else if v < -half / 3.0 {
        low
    } else {
        middle
    }
}

/// The safety check of a pose: tip limits, rocks under the body taller than the
/// clearance, staying on the site.
pub fn check_pose(site: &Site, pose: &Pose3, g: &RoverGeometry) -> Result<(), Fault> {
    let half = site.half_size() - g.wheelbase_m;
    if pose.x_m.abs() > half || pose.y_m.abs() > half {
        return Err(Fault::OutOfSite { x_m: pose.x_m, y_m: pose.y_m });
    }
    if pose.roll_rad.abs().to_degrees() > g.max_roll_deg || pose.pitch_rad.abs().to_degrees() > g.max_pitch_deg {
        return Err(Fault::TipOver { roll_deg: pose.roll_rad.to_degrees(), pitch_deg: pose.pitch_rad.to_degrees() });
    }
    // Rocks whose centre lies under the belly pan (between and under the wheels).
    let (s, c) = pose.yaw_rad.sin_cos();
    let (a, b) = belly_half_extent_m(g);
    let r = a.hypot(b);
    let mut hit: Option<Fault> = None;
    site.rocks_in(pose.x_m - r, pose.y_m - r, pose.x_m + r, pose.y_m + r, |rock| {
        let (dx, dy) = (rock.x - pose.x_m, rock.y - pose.y_m);
        let (fwd, left) = (dx * c + dy * s, -dx * s + dy * c);
        if fwd.abs() <= a && left.abs() <= b && rock.height > g.clearance_m && hit.is_none() {
            let (along, side) = belly_zone(fwd, left, g);
            hit = Some(Fault::RockStrike { height_m: rock.height, x_m: rock.x, y_m: rock.y, along, side });
        }
    });
    match hit {
        Some(f) => Err(f),
        None => Ok(()),
    }
}

/// The result of one step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepReport {
    /// The true pose after the step.
    pub pose: Pose3,
    /// The slip applied during the step.
    pub slip: f64,
    /// The wheel odometry after the step (cumulative since the rover was placed).
    pub odometry: WheelOdometry,
    /// The IMU over the step: the gyro's mean body rate, the accelerometer at its end.
    pub imu: ImuReading,
    /// Set when the step was refused: the rover stays where it was.
    pub fault: Option<Fault>,
}

/// The simulated rover chassis on a site.
#[derive(Debug, Clone)]
pub struct Vehicle {
    cfg: VehicleConfig,
    pose: Pose3,
    odometry: WheelOdometry,
    rng: ChaCha8Rng,
    gyro_bias_radps: [f64; 3],
    accel_bias_mps2: [f64; 3],
    fault: Option<Fault>,
}

/// The mean body angular rate, rad/s about the body axes, that takes
/// `before`'s attitude to `after`'s in `dt_s` seconds: the rotation vector of
/// `world_from_body(before)^-1 * world_from_body(after)` over `dt_s` (zero if
/// `dt_s` is not positive). Exact for a constant body rate over the interval.
pub fn body_rate(before: &Pose3, after: &Pose3, dt_s: f64) -> [f64; 3] {
    if dt_s <= 0.0 {
        return [0.0; 3];
    }
    let delta = world_from_body(before).rotation.inverse() * world_from_body(after).rotation;
    let w = delta.scaled_axis() / dt_s;
    [w.x, w.y, w.z]
}

impl Vehicle {
    /// Places the rover at (x, y, yaw); fails if that pose is already unsafe.
    /// The seed selects the slip jitter, the sensor biases and the noise.
    pub fn new(site: &Site, x: f64, y: f64, yaw: f64, cfg: VehicleConfig, seed: u64) -> Result<Self, Fault> {
        let pose = settle(site, x, y, yaw, &cfg.geometry);
        check_pose(site, &pose, &cfg.geometry)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ VEHICLE_STREAM);
        let sm = &cfg.sensors;
        let gyro_bias_radps = [0; 3].map(|_| rng.random_range(-1.0..=1.0) * sm.gyro_bias_radps);
        let accel_bias_mps2 = [0; 3].map(|_| rng.random_range(-1.0..=1.0) * sm.accel_bias_mps2);
        Ok(Self { cfg, pose, odometry: WheelOdometry::default(), rng, gyro_bias_radps, accel_bias_mps2, fault: None })
    }

    /// A standard normal draw from the vehicle's seeded stream.
    fn normal(&mut self) -> f64 {
        self.rng.sample(StandardNormal)
    }

    /// The true pose.
    pub fn pose(&self) -> Pose3 {
        self.pose
    }
    /// The last fault, if the rover is stopped.
    pub fn fault(&self) -> Option<&Fault> {
        self.fault.as_ref()
    }
    /// Clears the fault (the operator's acknowledgement).
    pub fn clear_fault(&mut self) {
        self.fault = None;
    }
    /// The configuration.
    pub fn config(&self) -> &VehicleConfig {
        &self.cfg
    }

    /// The slip the rover would have at its pose driving forward (sign of speed).
    pub fn slip_at(&self, site: &Site, forward: bool) -> f64 {
        let m = &self.cfg.slip;
        let uphill = if forward { self.pose.pitch_rad } else { -self.pose.pitch_rad };
        let sand =
            if site.ground_material(self.pose.x_m, self.pose.y_m).surface == Surface::Sand { m.sand } else { 0.0 };
        (m.base + m.per_uphill_deg * uphill.to_degrees().max(0.0) + sand).clamp(0.0, 0.95)
    }

    /// Advances by `dt` seconds under `cmd`'s speed and turn rate (its `hold_s`
    /// is the caller's business: the step applies the command for `dt`). A faulted
    /// rover does not move until the fault is cleared; a step that would be unsafe
    /// is refused and raises a fault.
    pub fn step(&mut self, site: &Site, cmd: DriveCommand, dt: f64) -> StepReport {
        let before = self.pose;
        let mut slip = 0.0;
        let (mut wheel_dist, mut wheel_turn) = (0.0, 0.0);
        if self.fault.is_none() && dt > 0.0 && cmd.moves() {
            let nominal = self.slip_at(site, cmd.speed_mps >= 0.0);
            let jitter = 1.0 + self.cfg.slip.jitter * self.normal().clamp(-2.5, 2.5);
            slip = (nominal * jitter).clamp(0.0, 0.95);
            let ds = cmd.speed_mps * dt * (1.0 - slip);
            let dyaw = cmd.turn_rate_radps * dt * (1.0 - 0.5 * slip);
            let mid = before.yaw_rad + 0.5 * dyaw;
            let (x, y) = (before.x_m + ds * mid.cos(), before.y_m + ds * mid.sin());
            let next = settle(site, x, y, before.yaw_rad + dyaw, &self.cfg.geometry);
            match check_pose(site, &next, &self.cfg.geometry) {
                Ok(()) => {
                    self.pose = next;
                    wheel_dist = cmd.speed_mps * dt;
                    wheel_turn = cmd.turn_rate_radps * dt;
                }
                Err(f) => {
                    self.fault = Some(f);
                    slip = 0.0;
                }
            }
        }
        // Odometry: wheel travel with a scale error.
        let scale = 1.0 + self.cfg.sensors.odometry_scale_sigma * self.normal();
        self.odometry.distance_m += wheel_dist * scale;
        self.odometry.heading_rad += wheel_turn * scale;
        let imu = self.imu(&before, dt);
        StepReport { pose: self.pose, slip, odometry: self.odometry, imu, fault: self.fault.clone() }
    }

    /// IMU reading over a step of `dt` seconds from `before`: the gyro the exact
    /// mean body rate ([`body_rate`]), the accelerometer gravity's reaction at the
    /// step's end, each with its bias and white noise.
    fn imu(&mut self, before: &Pose3, dt: f64) -> ImuReading {
        let rate = body_rate(before, &self.pose, dt);
        let r = world_from_body(&self.pose).rotation;
        let g_body = r.inverse() * nalgebra::Vector3::new(0.0, 0.0, MARS_GRAVITY);
        let (gyro_noise, accel_noise) = (self.cfg.sensors.gyro_noise_radps, self.cfg.sensors.accel_noise_mps2);
        let mut gyro_radps = [0.0; 3];
        let mut accel_mps2 = [0.0; 3];
        for k in 0..3 {
            gyro_radps[k] = rate[k] + self.gyro_bias_radps[k] + gyro_noise * self.normal();
            accel_mps2[k] = g_body[k] + self.accel_bias_mps2[k] + accel_noise * self.normal();
        }
        ImuReading { gyro_radps, accel_mps2 }
    }
}

/// Separates the vehicle's random stream from other users of the run's seed.
const VEHICLE_STREAM: u64 = 0x5645_4849_434c_4531;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{CraterConfig, ReliefConfig, RockConfig, SandConfig, SiteConfig};
    use nalgebra::{UnitQuaternion, Vector3};
    use vap_protocol::angle::wrap_pi;

    /// Smooth rolling ground: relief only, no craters, rocks, sand or roughness.
    fn smooth_site(amplitude: f64) -> Site {
        Site::new(SiteConfig {
            relief: ReliefConfig {
                amplitude_m: amplitude,
                wavelength_m: 60.0,
                octaves: 3,
                roughness_m: 0.0,
                ..ReliefConfig::default()
            },
            craters: CraterConfig { density_above_10m_per_km2: 0.0, ..CraterConfig::default() },
            rocks: RockConfig {
                field_probability: 0.0,
                large_density_background: 0.0,
                small_density_background: 0.0,
                ..RockConfig::default()
            },
            sand: SandConfig { coverage: 0.0, ..SandConfig::default() },
            ..SiteConfig::default()
        })
        .unwrap()
    }

    /// How many of `lines` straight 60 m drives, from seeded starts and headings,
    /// a blind rover ends on a rock strike (the belly's check every 10 cm).
    fn blind_strikes(site: &Site, lines: u32) -> u32 {
        let g = RoverGeometry::default();
        let mut rng = ChaCha8Rng::seed_from_u64(42);
        let mut struck = 0;
        for _ in 0..lines {
            let (x0, y0, yaw) =
                (rng.random_range(-300.0..300.0), rng.random_range(-300.0..300.0), rng.random_range(-3.1..3.1f64));
            let hit = (0..=600).any(|i| {
                let d = 0.1 * i as f64;
                let pose = settle(site, x0 + d * yaw.cos(), y0 + d * yaw.sin(), yaw, &g);
                matches!(check_pose(site, &pose, &g), Err(Fault::RockStrike { .. }))
            });
            struck += hit as u32;
        }
        struck
    }

    #[test]
    fn a_blind_rover_strikes_a_rock_on_most_drives_at_a_rock_abundance_of_fifteen_percent() {
        let at = |k: Option<f64>| blind_strikes(&Site::new(SiteConfig::for_run(3, k)).unwrap(), 20);
        let (default, low, high) = (at(None), at(Some(0.05)), at(Some(0.15)));
        println!(
            "straight 60 m drives ending on a rock strike: default site {default}/20, abundance 0.05 {low}/20, 0.15 {high}/20"
        );
        assert!(high >= 18, "{high}");
        assert!(low >= 8 && low <= high, "{low}");
        assert!(default < high, "{default}");
    }

    #[test]
    fn flat_ground_gives_a_level_rover_and_sloped_ground_its_slope() {
        let g = RoverGeometry::default();
        let flat = smooth_site(0.0);
        let p = settle(&flat, 3.0, 4.0, 0.7, &g);
        assert!(p.z_m.abs() < 1e-12 && p.roll_rad.abs() < 1e-12 && p.pitch_rad.abs() < 1e-12);
        let hilly = smooth_site(4.0);
        let mut max_pitch: f64 = 0.0;
        for k in 0..50 {
            let (x, y, yaw) = (k as f64 * 7.3 - 150.0, k as f64 * -3.1 + 40.0, k as f64 * 0.4);
            let p = settle(&hilly, x, y, yaw, &g);
            // Pitch and roll follow the ground's slope over the wheelbase and track.
            let (c, s) = (yaw.cos(), yaw.sin());
            let h = |f: f64, l: f64| hilly.height(x + f * c - l * s, y + f * s + l * c);
            let a = 0.5 * g.wheelbase_m;
            let b = 0.5 * g.track_m;
            let pitch = ((h(a, 0.0) - h(-a, 0.0)) / g.wheelbase_m).atan();
            let roll = ((h(0.0, b) - h(0.0, -b)) / g.track_m).atan();
            assert!((p.pitch_rad - pitch).abs() < 0.01, "{} vs {pitch}", p.pitch_rad);
            assert!((p.roll_rad - roll).abs() < 0.01, "{} vs {roll}", p.roll_rad);
            assert!((p.z_m - hilly.height(x, y)).abs() < 0.05);
            max_pitch = max_pitch.max(p.pitch_rad.abs());
        }
        assert!(max_pitch > 0.05, "the test ground is not flat: {max_pitch}");
    }

    #[test]
    fn slip_grows_uphill_and_on_sand_and_odometry_overestimates_by_it() {
        let site = Site::new(SiteConfig::default()).unwrap();
        let (x, y, yaw) = site.default_rover_pose();
        let mut v = Vehicle::new(&site, x, y, yaw, VehicleConfig::default(), 9).unwrap();
        let start = v.pose();
        let mut slips = Vec::new();
        for _ in 0..20 {
            let r = v.step(&site, DriveCommand::arc(0.1, f64::INFINITY, 1.0), 1.0);
            assert!(r.fault.is_none(), "{:?}", r.fault);
            slips.push(r.slip);
        }
        let true_dist = (v.pose().x_m - start.x_m).hypot(v.pose().y_m - start.y_m);
        let odo = v.odometry.distance_m;
        let mean_slip = slips.iter().sum::<f64>() / slips.len() as f64;
        assert!((odo - 2.0).abs() < 0.1, "{odo}");
        assert!(true_dist < odo, "{true_dist} vs {odo}");
        assert!(
            ((odo - true_dist) / odo - mean_slip).abs() < 0.03,
            "lost {} vs slip {mean_slip}",
            (odo - true_dist) / odo
        );
        // The model: more slip uphill, more on sand.
        let m = SlipModel::default();
        let mut flat = v.clone();
        flat.pose.pitch_rad = 0.0;
        let mut up = v.clone();
        up.pose.pitch_rad = 15f64.to_radians();
        let (sx, sy) = (0..400).map(|i| (i as f64 * 3.0 - 600.0, 17.0)).find(|&(a, b)| site.sand(a, b) > 0.9).unwrap();
        let mut on_sand = flat.clone();
        on_sand.pose.x_m = sx;
        on_sand.pose.y_m = sy;
        let firm = flat.slip_at(&site, true);
        assert!(up.slip_at(&site, true) > firm + 15.0 * m.per_uphill_deg - 1e-9);
        assert!(on_sand.slip_at(&site, true) > firm + m.sand - 1e-9 || firm > 0.9);
    }

    #[test]
    fn rocks_taller_than_the_clearance_and_tip_limits_stop_the_rover() {
        let site = Site::new(SiteConfig::default()).unwrap();
        let g = RoverGeometry::default();
        // A large rock near the default pose: placing the rover on it is refused.
        let (x, y, _) = site.default_rover_pose();
        let mut big = None;
        site.rocks_in(x - 30.0, y - 30.0, x + 30.0, y + 30.0, |r| {
            if r.height > 0.5 && big.is_none() {
                big = Some(r);
            }
        });
        let rock = big.expect("a large rock near the rover");
        let e = Vehicle::new(&site, rock.x, rock.y, 0.0, VehicleConfig::default(), 1).unwrap_err();
        // Sitting on it: the rock is under the middle of the belly.
        assert!(matches!(e, Fault::RockStrike { along: BodyAlong::Middle, side: BodySide::Centre, .. }), "{e}");
        // Driving at it from 4 m away: the rover stops before and stays stopped.
        let (sx, sy) = (rock.x - 4.0, rock.y);
        {
            let mut v = Vehicle::new(&site, sx, sy, 0.0, VehicleConfig::default(), 1)
                .expect("4 m west of the rock is a safe start");
            let mut stopped_at = None;
            for k in 0..100 {
                let r = v.step(&site, DriveCommand::arc(0.1, f64::INFINITY, 1.0), 1.0);
                if let Some(f) = r.fault {
                    stopped_at = Some((k, r.pose, f));
                    break;
                }
            }
            let (_, pose, fault) = stopped_at.expect("the rover must stop");
            assert!((pose.x_m - rock.x).abs() > 0.1 || (pose.y_m - rock.y).abs() > 0.1);
            // Driving east into it: felt at the front of the belly, unless a wheel climbed
            // its flank first and tipped the body.
            assert!(
                matches!(fault, Fault::RockStrike { along: BodyAlong::Front, .. } | Fault::TipOver { .. }),
                "{fault}"
            );
            let after = v.step(&site, DriveCommand::arc(0.1, f64::INFINITY, 1.0), 1.0);
            assert_eq!(after.pose, pose, "a faulted rover does not move");
            assert!(after.fault.is_some());
        }
        // Tip limits: with a 0.5 degree limit, ordinary ground is too steep.
        let tight = RoverGeometry { max_roll_deg: 0.5, max_pitch_deg: 0.5, ..g.clone() };
        let tips = (0..50)
            .filter(|k| {
                let p = settle(&site, *k as f64 * 5.0 - 100.0, -60.0, 0.3, &tight);
                matches!(check_pose(&site, &p, &tight), Err(Fault::TipOver { .. }))
            })
            .count();
        assert!(tips > 25, "{tips}");
        let off = settle(&site, 600.0, 0.0, 0.0, &g);
        assert!(matches!(check_pose(&site, &off, &g), Err(Fault::OutOfSite { .. })));
    }

    #[test]
    fn imu_reads_gravity_and_turn_rate_with_seeded_noise_and_bias() {
        let site = smooth_site(0.0);
        let cfg = VehicleConfig::default();
        let mut a = Vehicle::new(&site, 0.0, 0.0, 0.0, cfg.clone(), 5).unwrap();
        let mut b = Vehicle::new(&site, 0.0, 0.0, 0.0, cfg.clone(), 5).unwrap();
        let mut c = Vehicle::new(&site, 0.0, 0.0, 0.0, cfg.clone(), 6).unwrap();
        let turn = DriveCommand { speed_mps: 0.0, turn_rate_radps: 0.1, hold_s: 1.0 };
        let (mut gz, mut az) = (0.0, 0.0);
        let n = 200;
        for _ in 0..n {
            let ra = a.step(&site, turn, 0.1);
            let rb = b.step(&site, turn, 0.1);
            let rc = c.step(&site, turn, 0.1);
            assert_eq!(ra, rb, "same seed, same readings");
            assert_ne!(ra.imu, rc.imu, "another seed, other noise");
            gz += ra.imu.gyro_radps[2];
            az += ra.imu.accel_mps2[2];
        }
        let (gz, az) = (gz / n as f64, az / n as f64);
        // Turning in place on firm flat ground: base slip halves the turn.
        let expected = 0.1 * (1.0 - 0.5 * a.cfg.slip.base);
        assert!((gz - expected).abs() < 0.01, "{gz} vs {expected}");
        assert!((az - MARS_GRAVITY).abs() < 0.01, "{az}");
        // Odometry heading from the wheels: the commanded turn (no slip seen by wheels).
        assert!((a.odometry.heading_rad - 0.1 * 0.1 * n as f64).abs() < 0.1);
    }

    #[test]
    fn belly_zones_are_thirds_of_the_pan() {
        // Default chassis: the pan is 2 x (0.6 + 0.2) = 1.6 m long, 1.0 m wide.
        let g = RoverGeometry::default();
        assert_eq!(belly_zone(0.0, 0.0, &g), (BodyAlong::Middle, BodySide::Centre));
        assert_eq!(belly_zone(0.79, 0.0, &g), (BodyAlong::Front, BodySide::Centre));
        assert_eq!(belly_zone(0.27, 0.17, &g), (BodyAlong::Front, BodySide::Left));
        assert_eq!(belly_zone(0.26, -0.16, &g), (BodyAlong::Middle, BodySide::Centre));
        assert_eq!(belly_zone(-0.27, -0.17, &g), (BodyAlong::Rear, BodySide::Right));
    }

    #[test]
    fn the_body_rate_is_the_rotation_between_attitudes_over_the_time() {
        // A yaw of 0.05 rad in 0.5 s at a constant 20 degree pitch: 0.1 rad/s about the
        // world vertical, which the pitched body sees as (sin 20 deg, 0, cos 20 deg) x 0.1.
        let p = 20f64.to_radians();
        let a = Pose3 { pitch_rad: p, yaw_rad: 0.3, ..Pose3::default() };
        let b = Pose3 { yaw_rad: 0.35, ..a };
        let w = body_rate(&a, &b, 0.5);
        let want = [0.1 * p.sin(), 0.0, 0.1 * p.cos()];
        for k in 0..3 {
            assert!((w[k] - want[k]).abs() < 1e-12, "{w:?} vs {want:?}");
        }
        // Any attitude change: rotating the first attitude by the rate for dt gives the second.
        let a = Pose3 { roll_rad: 0.1, pitch_rad: -0.2, yaw_rad: 0.3, ..Pose3::default() };
        let b = Pose3 { roll_rad: 0.12, pitch_rad: -0.15, yaw_rad: 0.35, ..a };
        let w = body_rate(&a, &b, 0.5);
        let r = world_from_body(&a).rotation * UnitQuaternion::from_scaled_axis(Vector3::from(w) * 0.5);
        assert!(r.angle_to(&world_from_body(&b).rotation) < 1e-12);
        assert_eq!(body_rate(&a, &b, 0.0), [0.0; 3]);
    }

    /// Drives an arc over rolling ground for `steps` steps of 0.1 s and integrates
    /// the gyro's readings from the start attitude: (integrated attitude, true end pose,
    /// start pose, spread of roll and of pitch along the way).
    fn integrate_gyro_over_an_arc(sensors: SensorModel, steps: usize) -> (UnitQuaternion<f64>, Pose3, Pose3, f64, f64) {
        let site = smooth_site(2.0);
        let cfg = VehicleConfig { sensors, ..VehicleConfig::default() };
        let mut v = Vehicle::new(&site, 10.0, -20.0, 0.3, cfg, 3).unwrap();
        let start = v.pose();
        let mut r = world_from_body(&start).rotation;
        let (mut roll, mut pitch) = ((f64::MAX, f64::MIN), (f64::MAX, f64::MIN));
        let arc = DriveCommand { speed_mps: 0.2, turn_rate_radps: 0.05, hold_s: 1.0 };
        for _ in 0..steps {
            let rep = v.step(&site, arc, 0.1);
            assert!(rep.fault.is_none(), "{:?}", rep.fault);
            r *= UnitQuaternion::from_scaled_axis(Vector3::from(rep.imu.gyro_radps) * 0.1);
            let p = rep.pose;
            roll = (roll.0.min(p.roll_rad), roll.1.max(p.roll_rad));
            pitch = (pitch.0.min(p.pitch_rad), pitch.1.max(p.pitch_rad));
        }
        (r, v.pose(), start, roll.1 - roll.0, pitch.1 - pitch.0)
    }

    #[test]
    fn the_noise_free_gyro_integrates_to_the_true_attitude_over_a_turn_on_rolling_ground() {
        let quiet = SensorModel { gyro_noise_radps: 0.0, gyro_bias_radps: 0.0, ..SensorModel::default() };
        let (r, end, start, roll_spread, pitch_spread) = integrate_gyro_over_an_arc(quiet, 400);
        // The ground rolls and pitches the body while it turns: this is where body rates
        // taken from Euler-angle differences go wrong (they leave out the coupling of the
        // pitch rate and the roll; that model was off here by milliradians).
        assert!(roll_spread > 0.02 && pitch_spread > 0.02, "roll {roll_spread}, pitch {pitch_spread}");
        let turned = wrap_pi(end.yaw_rad - start.yaw_rad);
        assert!(turned > 1.5 && turned < 2.0, "{turned}");
        let truth = world_from_body(&end).rotation;
        assert!(r.angle_to(&truth) < 1e-9, "integrated attitude off by {} rad", r.angle_to(&truth));
        // So the heading: yaw of the integrated attitude (R = Rz(yaw) Ry(-pitch) Rx(roll)).
        let (_, _, yaw) = r.euler_angles();
        assert!(wrap_pi(yaw - end.yaw_rad).abs() < 1e-9, "{yaw} vs {}", end.yaw_rad);
    }

    #[test]
    fn the_gyro_heading_drifts_only_by_its_bias_and_noise() {
        let sm = SensorModel::default();
        let (steps, dt) = (400, 0.1);
        let (r, end, _, _, _) = integrate_gyro_over_an_arc(sm.clone(), steps);
        let (_, _, yaw) = r.euler_angles();
        let drift = wrap_pi(yaw - end.yaw_rad).abs();
        // Bias at most gyro_bias_radps per axis over 40 s, noise a random walk of
        // sigma gyro_noise_radps x dt x sqrt(steps): 3.5e-3 + 4 x 4e-4 rad in all.
        let bound = 3f64.sqrt() * sm.gyro_bias_radps * steps as f64 * dt
            + 4.0 * 3f64.sqrt() * sm.gyro_noise_radps * dt * (steps as f64).sqrt();
        assert!(drift < bound, "drift {drift} rad over bound {bound}");
        assert!(drift > 1e-7, "a noisy gyro does not integrate exactly");
    }
}
