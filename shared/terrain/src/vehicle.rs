//! The rover on the terrain, as plain physics for the hardware simulation: the pose
//! following the ground from the wheel contacts, wheel slip, odometry and an IMU with
//! seeded noise and bias, and the safety check that stops the rover with a fault.
//!
//! Conventions as in [`BodyPose`]: body x forward, y left, z up; roll > 0 left side up,
//! pitch > 0 nose up; yaw counter-clockwise from east.

use serde::{Deserialize, Serialize};

use crate::noise::CellRng;
use crate::rig::BodyPose;
use crate::site::{Site, Surface};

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
    /// Odometry: relative error of the wheel distance (scale), 1 sigma.
    pub odometry_noise: f64,
    /// Gyro white noise, rad/s, 1 sigma per reading.
    pub gyro_noise: f64,
    /// Gyro bias magnitude, rad/s (each axis drawn once in +-).
    pub gyro_bias: f64,
    /// Accelerometer white noise, m/s^2.
    pub accel_noise: f64,
    /// Accelerometer bias magnitude, m/s^2.
    pub accel_bias: f64,
}

impl Default for SensorModel {
    fn default() -> Self {
        Self { odometry_noise: 0.01, gyro_noise: 2e-4, gyro_bias: 5e-5, accel_noise: 5e-3, accel_bias: 2e-3 }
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

/// Why the rover stopped.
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
    #[error("rock of {height_m:.2} m at ({x:.2}, {y:.2}) is taller than the clearance")]
    RockStrike {
        /// The rock's height, metres.
        height_m: f64,
        /// Where, site frame.
        x: f64,
        /// Where, site frame.
        y: f64,
    },
    /// The move would leave the site.
    #[error("position ({x:.1}, {y:.1}) is outside the site")]
    OutOfSite {
        /// Where.
        x: f64,
        /// Where.
        y: f64,
    },
}

/// Body-frame positions (x forward, y left) of the four wheels: FL, FR, RL, RR.
pub fn wheel_offsets(g: &RoverGeometry) -> [(f64, f64); 4] {
    let (a, b) = (0.5 * g.wheelbase_m, 0.5 * g.track_m);
    [(a, b), (a, -b), (-a, b), (-a, -b)]
}

/// Height where a wheel at (x, y) rests: the highest ground under its contact patch
/// (five points along the heading within +-0.6 wheel radius).
pub fn wheel_contact(site: &Site, x: f64, y: f64, yaw: f64, radius: f64) -> f64 {
    let (s, c) = yaw.sin_cos();
    (-2..=2)
        .map(|k| {
            let d = 0.3 * radius * k as f64;
            site.height(x + d * c, y + d * s)
        })
        .fold(f64::NEG_INFINITY, f64::max)
}

/// The pose of the rover at (x, y, yaw) resting on its four wheel contacts: z the mean
/// contact height, pitch from front against rear, roll from left against right.
pub fn settle(site: &Site, x: f64, y: f64, yaw: f64, g: &RoverGeometry) -> BodyPose {
    let (s, c) = yaw.sin_cos();
    let z: Vec<f64> = wheel_offsets(g)
        .iter()
        .map(|&(fx, ly)| wheel_contact(site, x + fx * c - ly * s, y + fx * s + ly * c, yaw, g.wheel_radius_m))
        .collect();
    let front = 0.5 * (z[0] + z[1]);
    let rear = 0.5 * (z[2] + z[3]);
    let left = 0.5 * (z[0] + z[2]);
    let right = 0.5 * (z[1] + z[3]);
    BodyPose {
        x,
        y,
        z: 0.25 * (z[0] + z[1] + z[2] + z[3]),
        roll: ((left - right) / g.track_m).atan(),
        pitch: ((front - rear) / g.wheelbase_m).atan(),
        yaw,
    }
}

/// The safety check of a pose: tip limits, rocks under the body taller than the
/// clearance, staying on the site.
pub fn check_pose(site: &Site, pose: &BodyPose, g: &RoverGeometry) -> Result<(), Fault> {
    let half = site.half_size() - g.wheelbase_m;
    if pose.x.abs() > half || pose.y.abs() > half {
        return Err(Fault::OutOfSite { x: pose.x, y: pose.y });
    }
    if pose.roll.abs().to_degrees() > g.max_roll_deg || pose.pitch.abs().to_degrees() > g.max_pitch_deg {
        return Err(Fault::TipOver { roll_deg: pose.roll.to_degrees(), pitch_deg: pose.pitch.to_degrees() });
    }
    // Rocks whose centre lies within the wheel footprint (between and under the wheels).
    let (s, c) = pose.yaw.sin_cos();
    let (a, b) = (0.5 * g.wheelbase_m + g.wheel_radius_m, 0.5 * g.track_m);
    let r = a.hypot(b);
    let mut hit: Option<Fault> = None;
    site.rocks_in(pose.x - r, pose.y - r, pose.x + r, pose.y + r, |rock| {
        let (dx, dy) = (rock.x - pose.x, rock.y - pose.y);
        let (fwd, left) = (dx * c + dy * s, -dx * s + dy * c);
        if fwd.abs() <= a && left.abs() <= b && rock.height > g.clearance_m && hit.is_none() {
            hit = Some(Fault::RockStrike { height_m: rock.height, x: rock.x, y: rock.y });
        }
    });
    match hit {
        Some(f) => Err(f),
        None => Ok(()),
    }
}

/// A drive command: forward speed (m/s) and turn rate (rad/s, left positive).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DriveCommand {
    /// Forward speed, m/s.
    pub speed: f64,
    /// Turn rate, rad/s.
    pub turn_rate: f64,
}

impl DriveCommand {
    /// The command that drives an arc of `radius` metres (left positive) at `speed`.
    pub fn arc(speed: f64, radius: f64) -> Self {
        Self { speed, turn_rate: if radius.is_finite() && radius != 0.0 { speed / radius } else { 0.0 } }
    }
}

/// An IMU reading in the body frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ImuReading {
    /// Angular rate, rad/s, body axes.
    pub gyro: [f64; 3],
    /// Specific force, m/s^2, body axes (gravity reaction when still).
    pub accel: [f64; 3],
}

/// Odometry since the start: what the wheel encoders say.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Odometry {
    /// Distance travelled by the wheels, metres (includes slip: wheels turn, rover does not).
    pub distance_m: f64,
    /// Heading change from differential wheel travel, radians.
    pub heading_rad: f64,
    /// Dead-reckoned position in the start frame (x forward at start), metres.
    pub x_m: f64,
    /// Dead-reckoned position in the start frame, metres.
    pub y_m: f64,
}

/// The result of one step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepReport {
    /// The true pose after the step.
    pub pose: BodyPose,
    /// The slip applied during the step.
    pub slip: f64,
    /// Odometry after the step.
    pub odometry: Odometry,
    /// The IMU reading at the end of the step.
    pub imu: ImuReading,
    /// Set when the step was refused: the rover stays where it was.
    pub fault: Option<Fault>,
}

/// The simulated rover chassis on a site.
#[derive(Debug, Clone)]
pub struct Vehicle {
    cfg: VehicleConfig,
    pose: BodyPose,
    odometry: Odometry,
    rng: CellRng,
    gyro_bias: [f64; 3],
    accel_bias: [f64; 3],
    fault: Option<Fault>,
}

fn gaussian(rng: &mut CellRng) -> f64 {
    let u1 = rng.unit().max(1e-300);
    let u2 = rng.unit();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

impl Vehicle {
    /// Places the rover at (x, y, yaw); fails if that pose is already unsafe.
    pub fn new(site: &Site, x: f64, y: f64, yaw: f64, cfg: VehicleConfig, seed: u64) -> Result<Self, Fault> {
        let pose = settle(site, x, y, yaw, &cfg.geometry);
        check_pose(site, &pose, &cfg.geometry)?;
        let mut rng = CellRng::new(seed, 0x5645_4849, 0, 0);
        let sm = &cfg.sensors;
        let gyro_bias = [0; 3].map(|_| rng.range(-1.0, 1.0) * sm.gyro_bias);
        let accel_bias = [0; 3].map(|_| rng.range(-1.0, 1.0) * sm.accel_bias);
        Ok(Self { cfg, pose, odometry: Odometry::default(), rng, gyro_bias, accel_bias, fault: None })
    }

    /// The true pose.
    pub fn pose(&self) -> BodyPose {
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
        let uphill = if forward { self.pose.pitch } else { -self.pose.pitch };
        let sand = if site.ground_material(self.pose.x, self.pose.y).surface == Surface::Sand { m.sand } else { 0.0 };
        (m.base + m.per_uphill_deg * uphill.to_degrees().max(0.0) + sand).clamp(0.0, 0.95)
    }

    /// Advances by `dt` seconds under `cmd`. A faulted rover does not move until the
    /// fault is cleared; a step that would be unsafe is refused and raises a fault.
    pub fn step(&mut self, site: &Site, cmd: DriveCommand, dt: f64) -> StepReport {
        let before = self.pose;
        let mut slip = 0.0;
        let (mut wheel_dist, mut wheel_turn) = (0.0, 0.0);
        if self.fault.is_none() && dt > 0.0 && (cmd.speed != 0.0 || cmd.turn_rate != 0.0) {
            let nominal = self.slip_at(site, cmd.speed >= 0.0);
            let jitter = 1.0 + self.cfg.slip.jitter * gaussian(&mut self.rng).clamp(-2.5, 2.5);
            slip = (nominal * jitter).clamp(0.0, 0.95);
            let ds = cmd.speed * dt * (1.0 - slip);
            let dyaw = cmd.turn_rate * dt * (1.0 - 0.5 * slip);
            let mid = before.yaw + 0.5 * dyaw;
            let (x, y) = (before.x + ds * mid.cos(), before.y + ds * mid.sin());
            let next = settle(site, x, y, before.yaw + dyaw, &self.cfg.geometry);
            match check_pose(site, &next, &self.cfg.geometry) {
                Ok(()) => {
                    self.pose = next;
                    wheel_dist = cmd.speed * dt;
                    wheel_turn = cmd.turn_rate * dt;
                }
                Err(f) => {
                    self.fault = Some(f);
                    slip = 0.0;
                }
            }
        }
        // Odometry: wheel travel with a scale error, integrated in the start frame.
        let scale = 1.0 + self.cfg.sensors.odometry_noise * gaussian(&mut self.rng);
        let od = &mut self.odometry;
        let mid = od.heading_rad + 0.5 * wheel_turn;
        od.distance_m += wheel_dist * scale;
        od.x_m += wheel_dist * scale * mid.cos();
        od.y_m += wheel_dist * scale * mid.sin();
        od.heading_rad += wheel_turn * scale;
        let imu = self.imu(&before, dt);
        StepReport { pose: self.pose, slip, odometry: self.odometry, imu, fault: self.fault.clone() }
    }

    /// IMU reading: body rates from the pose change over `dt` plus gravity's reaction,
    /// with bias and white noise.
    fn imu(&mut self, before: &BodyPose, dt: f64) -> ImuReading {
        let r = self.pose.world_from_body().rotation;
        let rate = |a: f64, b: f64| {
            if dt > 0.0 { wrap(b - a) / dt } else { 0.0 }
        };
        // Small-angle body rates: roll and pitch rates about body x and y (pitch up is
        // a negative rotation about y), yaw rate about world z seen in the body.
        let yaw_body = r.inverse() * nalgebra::Vector3::new(0.0, 0.0, rate(before.yaw, self.pose.yaw));
        let gyro_true = [
            rate(before.roll, self.pose.roll) + yaw_body.x,
            -rate(before.pitch, self.pose.pitch) + yaw_body.y,
            yaw_body.z,
        ];
        let g_body = r.inverse() * nalgebra::Vector3::new(0.0, 0.0, MARS_GRAVITY);
        let sm = self.cfg.sensors.clone();
        let mut gyro = [0.0; 3];
        let mut accel = [0.0; 3];
        for k in 0..3 {
            gyro[k] = gyro_true[k] + self.gyro_bias[k] + sm.gyro_noise * gaussian(&mut self.rng);
            accel[k] = g_body[k] + self.accel_bias[k] + sm.accel_noise * gaussian(&mut self.rng);
        }
        ImuReading { gyro, accel }
    }
}

fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{CraterConfig, ReliefConfig, RockConfig, SandConfig, SiteConfig};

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

    #[test]
    fn flat_ground_gives_a_level_rover_and_sloped_ground_its_slope() {
        let g = RoverGeometry::default();
        let flat = smooth_site(0.0);
        let p = settle(&flat, 3.0, 4.0, 0.7, &g);
        assert!(p.z.abs() < 1e-12 && p.roll.abs() < 1e-12 && p.pitch.abs() < 1e-12);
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
            assert!((p.pitch - pitch).abs() < 0.01, "{} vs {pitch}", p.pitch);
            assert!((p.roll - roll).abs() < 0.01, "{} vs {roll}", p.roll);
            assert!((p.z - hilly.height(x, y)).abs() < 0.05);
            max_pitch = max_pitch.max(p.pitch.abs());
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
            let r = v.step(&site, DriveCommand::arc(0.1, f64::INFINITY), 1.0);
            assert!(r.fault.is_none(), "{:?}", r.fault);
            slips.push(r.slip);
        }
        let true_dist = (v.pose().x - start.x).hypot(v.pose().y - start.y);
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
        flat.pose.pitch = 0.0;
        let mut up = v.clone();
        up.pose.pitch = 15f64.to_radians();
        let (sx, sy) = (0..400).map(|i| (i as f64 * 3.0 - 600.0, 17.0)).find(|&(a, b)| site.sand(a, b) > 0.9).unwrap();
        let mut on_sand = flat.clone();
        on_sand.pose.x = sx;
        on_sand.pose.y = sy;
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
        assert!(matches!(e, Fault::RockStrike { .. }), "{e}");
        // Driving at it from 4 m away: the rover stops before and stays stopped.
        let (sx, sy) = (rock.x - 4.0, rock.y);
        {
            let mut v = Vehicle::new(&site, sx, sy, 0.0, VehicleConfig::default(), 1)
                .expect("4 m west of the rock is a safe start");
            let mut stopped_at = None;
            for k in 0..100 {
                let r = v.step(&site, DriveCommand::arc(0.1, f64::INFINITY), 1.0);
                if let Some(f) = r.fault {
                    stopped_at = Some((k, r.pose, f));
                    break;
                }
            }
            let (_, pose, _) = stopped_at.expect("the rover must stop");
            assert!((pose.x - rock.x).abs() > 0.1 || (pose.y - rock.y).abs() > 0.1);
            let after = v.step(&site, DriveCommand::arc(0.1, f64::INFINITY), 1.0);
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
        let turn = DriveCommand { speed: 0.0, turn_rate: 0.1 };
        let (mut gz, mut az) = (0.0, 0.0);
        let n = 200;
        for _ in 0..n {
            let ra = a.step(&site, turn, 0.1);
            let rb = b.step(&site, turn, 0.1);
            let rc = c.step(&site, turn, 0.1);
            assert_eq!(ra, rb, "same seed, same readings");
            assert_ne!(ra.imu, rc.imu, "another seed, other noise");
            gz += ra.imu.gyro[2];
            az += ra.imu.accel[2];
        }
        let (gz, az) = (gz / n as f64, az / n as f64);
        // Turning in place on firm flat ground: base slip halves the turn.
        let expected = 0.1 * (1.0 - 0.5 * a.cfg.slip.base);
        assert!((gz - expected).abs() < 0.01, "{gz} vs {expected}");
        assert!((az - MARS_GRAVITY).abs() < 0.01, "{az}");
        // Odometry heading from the wheels: the commanded turn (no slip seen by wheels).
        assert!((a.odometry.heading_rad - 0.1 * 0.1 * n as f64).abs() < 0.1);
    }
}
