//! The rover's hardware, simulated: a plain state machine over the terrain
//! crate's vehicle physics, tested without a network.
//!
//! [`Hardware`] holds the chassis on the site ([`vap_terrain::vehicle::Vehicle`]:
//! pose following the terrain from its wheel contacts, slip, odometry and IMU
//! with seeded noise and bias, and the safety check) and steps it at a fixed
//! mission-time step under the last [`DriveCommand`], which holds for its own
//! `hold_s` (capped by the chassis) and then lapses to a stop. It produces:
//!
//! - a [`Message::Sensors`] every sensor period (and at once when a fault trips):
//!   the wheels' cumulative distance and heading, the IMU averaged over the
//!   period, the command in force, the mast, the fault. This is all the rover
//!   learns about its motion;
//! - a [`Message::TruthPose`] every truth period, for the evaluation keys only.
//!
//! [`Hardware::capture`] points the pan-tilt mast and renders the three mast
//! cameras in an L with the terrain crate's ray caster; [`orbiter_pair`]
//! renders the orbiter's two views of the rover's area.
//!
//! What the terrain crate's `vehicle.rs` does not provide and is written here:
//! the fixed-step loop with command hold and lapse, the IMU (`vehicle.rs`'s
//! per-step readings) averaged over a sensor period, the true travelled
//! distance, and the conversion of its `Fault` (the simulator's truth) to the
//! protocol's [`HardwareFault`]: what the chassis felt and what it was
//! commanded, never the rock's height or position.

use std::sync::Arc;

use vap_clock::{MissionDuration, MissionTime};
use vap_config::WorldSection;
use vap_config::scenario::OrbiterSection;
use vap_protocol::hardware::{DriveCommand, HardwareFault, ImuReading, Pose3, WheelOdometry};
use vap_protocol::keys;
use vap_protocol::{ImageMeta, Message};
use vap_terrain::render::render;
use vap_terrain::scene::{self, MastTerrain, TileLevel};
use vap_terrain::vehicle::{Fault, Vehicle, VehicleConfig};
use vap_terrain::{MastConfig, OrbiterRig, PanTilt, RenderSettings, Site, SiteConfig};

/// Why the hardware could not be set up or could not serve a request.
#[derive(Debug, thiserror::Error)]
pub enum HardwareError {
    /// The site configuration is invalid.
    #[error("site: {0}")]
    Site(#[from] vap_terrain::ConfigError),
    /// The start pose is not safe (tips, sits on a rock, or is off the site).
    #[error("the rover's start pose ({x:.2}, {y:.2}) is unsafe: {fault}")]
    UnsafeStart {
        /// East, metres.
        x: f64,
        /// North, metres.
        y: f64,
        /// What the safety check found.
        fault: Fault,
    },
    /// A capture request asked for something the cameras cannot do.
    #[error("capture request {request_id}: {reason}")]
    BadCapture {
        /// The request.
        request_id: u64,
        /// Why.
        reason: String,
    },
    /// A camera model could not be built.
    #[error("camera: {0}")]
    Camera(#[from] vap_geometry::CameraError),
}

/// The protocol's view of a terrain fault tripped under `commanded`: what the
/// chassis' own sensors tell (the attitude the move would reach; which part of
/// the belly pan touched, and the motion commanded then), never where the rock
/// or the rover is, nor how tall the rock is.
pub fn to_protocol_fault(f: &Fault, commanded: &DriveCommand) -> HardwareFault {
    match f {
        Fault::TipOver { roll_deg, pitch_deg } => HardwareFault::TipOver { roll_deg: *roll_deg, pitch_deg: *pitch_deg },
        Fault::RockStrike { along, side, .. } => HardwareFault::BellyContact {
            along: *along,
            side: *side,
            commanded_speed_mps: commanded.speed_mps,
            commanded_turn_rate_radps: commanded.turn_rate_radps,
        },
        Fault::OutOfSite { .. } => HardwareFault::OutOfSite,
    }
}

/// The site of a run: the terrain crate's default site with the run's site seed and rock
/// abundance (`world.rock_abundance`).
pub fn site_for(world: &WorldSection, scenario_seed: u64) -> Result<Site, HardwareError> {
    Ok(Site::new(SiteConfig::for_run(world.site_seed_for(scenario_seed), world.rock_abundance))?)
}

#[derive(Clone, Copy, Debug, Default)]
struct ImuAccumulator {
    gyro: [f64; 3],
    accel: [f64; 3],
    steps: u32,
    seconds: f64,
}

impl ImuAccumulator {
    fn add(&mut self, gyro: [f64; 3], accel: [f64; 3], dt: f64) {
        for k in 0..3 {
            self.gyro[k] += gyro[k];
            self.accel[k] += accel[k];
        }
        self.steps += 1;
        self.seconds += dt;
    }

    fn take(&mut self) -> (f64, ImuReading) {
        let n = self.steps.max(1) as f64;
        let out =
            (self.seconds, ImuReading { gyro_radps: self.gyro.map(|g| g / n), accel_mps2: self.accel.map(|a| a / n) });
        *self = ImuAccumulator::default();
        out
    }
}

/// The rover's chassis, mast and cameras on the simulated site.
#[derive(Debug)]
pub struct Hardware {
    site: Arc<Site>,
    vehicle: Vehicle,
    world: WorldSection,
    t: MissionTime,
    step: MissionDuration,
    command: DriveCommand,
    command_until: MissionTime,
    in_force: DriveCommand,
    imu: ImuAccumulator,
    next_sensors: MissionTime,
    next_truth: MissionTime,
    travelled_m: f64,
    last_slip: f64,
    mast: PanTilt,
    /// The chassis' fault as its sensors report it, set when it trips.
    sensed_fault: Option<HardwareFault>,
    steps: u64,
    odometry: WheelOdometry,
    mast_terrain: MastCache,
}

impl Hardware {
    /// Places the chassis at `(x, y, yaw)` (metres, radians) at mission time `now`.
    pub fn new(
        site: Arc<Site>,
        start: (f64, f64, f64),
        world: WorldSection,
        seed: u64,
        now: MissionTime,
    ) -> Result<Self, HardwareError> {
        let (x, y, yaw) = start;
        let cfg = VehicleConfig::default();
        let vehicle =
            Vehicle::new(&site, x, y, yaw, cfg, seed).map_err(|fault| HardwareError::UnsafeStart { x, y, fault })?;
        Ok(Hardware {
            site,
            vehicle,
            world,
            t: now,
            step: MissionDuration::from_secs_f64(world.step_s),
            command: DriveCommand::stop(),
            command_until: now,
            in_force: DriveCommand::stop(),
            imu: ImuAccumulator::default(),
            next_sensors: now,
            next_truth: now,
            travelled_m: 0.0,
            last_slip: 0.0,
            mast: PanTilt::default(),
            sensed_fault: None,
            steps: 0,
            odometry: WheelOdometry::default(),
            mast_terrain: MastCache::default(),
        })
    }

    /// The site.
    pub fn site(&self) -> &Arc<Site> {
        &self.site
    }
    /// The true pose (for evaluation and for the cameras, never for the rover).
    pub fn truth(&self) -> Pose3 {
        self.vehicle.pose()
    }
    /// The chassis' fault, if it is stopped on one.
    pub fn fault(&self) -> Option<&Fault> {
        self.vehicle.fault()
    }
    /// Mission time the physics has reached.
    pub fn time(&self) -> MissionTime {
        self.t
    }
    /// When the next sensor reading is due.
    pub fn next_sensors(&self) -> MissionTime {
        self.next_sensors
    }
    /// The true distance travelled, metres.
    pub fn travelled_m(&self) -> f64 {
        self.travelled_m
    }
    /// Physics steps run so far.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// A new drive command, received at `now`: the physics is first brought to
    /// `now` (whose outputs are returned), then the command holds for its
    /// `hold_s`, at most the chassis' `drive_hold_s`.
    pub fn command(&mut self, command: DriveCommand, now: MissionTime) -> Vec<(&'static str, Message)> {
        let out = self.advance(now);
        let hold = if command.hold_s.is_finite() { command.hold_s.clamp(0.0, self.world.drive_hold_s) } else { 0.0 };
        let finite = command.speed_mps.is_finite() && command.turn_rate_radps.is_finite();
        self.command = if finite { command } else { DriveCommand::stop() };
        self.command_until = self.t + MissionDuration::from_secs_f64(hold);
        out
    }

    fn sensors(&mut self) -> Message {
        let (period_s, imu) = self.imu.take();
        Message::Sensors {
            period_s,
            wheels: self.odometry,
            imu,
            command: self.in_force,
            mast_deg: (self.mast.pan_deg, self.mast.tilt_deg),
            fault: self.sensed_fault.clone(),
        }
    }

    /// The truth message.
    pub fn truth_pose(&self) -> Message {
        Message::TruthPose {
            world_from_rover: self.vehicle.pose(),
            slip: self.last_slip,
            travelled_m: self.travelled_m,
            fault: self.sensed_fault.clone(),
        }
    }

    /// The site, for the evaluation keys.
    pub fn truth_site(&self) -> Message {
        let cfg = self.site.config();
        Message::TruthSite {
            seed: cfg.seed,
            size_m: cfg.size_m,
            config_json: serde_json::to_string(cfg).unwrap_or_default(),
        }
    }

    /// Runs the physics up to `now` in fixed steps; returns the messages due, with their keys.
    pub fn advance(&mut self, now: MissionTime) -> Vec<(&'static str, Message)> {
        let mut out = Vec::new();
        let sensor_period = MissionDuration::from_secs_f64(self.world.sensor_period_s);
        let truth_period = MissionDuration::from_secs_f64(self.world.truth_period_s);
        while self.t + self.step <= now {
            let live = self.t < self.command_until;
            self.in_force = if live && self.vehicle.fault().is_none() { self.command } else { DriveCommand::stop() };
            let before = self.vehicle.pose();
            let dt = self.step.as_secs_f64();
            let report = self.vehicle.step(&self.site, self.in_force, dt);
            self.odometry = report.odometry;
            self.steps += 1;
            self.t += self.step;
            self.travelled_m += (report.pose.x_m - before.x_m).hypot(report.pose.y_m - before.y_m);
            self.last_slip = report.slip;
            self.imu.add(report.imu.gyro_radps, report.imu.accel_mps2, dt);
            let new_fault = report.fault.is_some() && self.sensed_fault.is_none();
            if let Some(f) = report.fault.as_ref().filter(|_| new_fault) {
                self.sensed_fault = Some(to_protocol_fault(f, &self.in_force));
                tracing::warn!(t = %self.t, fault = %f, pose = ?report.pose, "chassis stopped on a fault");
            }
            if new_fault || self.t >= self.next_sensors {
                out.push((keys::HW_SENSORS, self.sensors()));
                while self.next_sensors <= self.t {
                    self.next_sensors += sensor_period;
                }
            }
            if new_fault || self.t >= self.next_truth {
                out.push((keys::EVAL_POSE, self.truth_pose()));
                while self.next_truth <= self.t {
                    self.next_truth += truth_period;
                }
            }
        }
        out
    }

    /// Points the mast and captures the three cameras (rendered on the terrain
    /// around the rover's true pose): camera 1, 2 and 3 in that order.
    pub fn capture(
        &mut self,
        request_id: u64,
        pan_deg: f64,
        tilt_deg: f64,
        size_px: u32,
    ) -> Result<CaptureJob, HardwareError> {
        let bad = |reason: String| HardwareError::BadCapture { request_id, reason };
        if !(16..=2048).contains(&size_px) {
            return Err(bad(format!("size_px {size_px} is not in 16..=2048")));
        }
        if !(pan_deg.is_finite() && (-180.0..=180.0).contains(&pan_deg)) {
            return Err(bad(format!("pan {pan_deg} deg is not in [-180, 180]")));
        }
        if !(tilt_deg.is_finite() && (-60.0..=80.0).contains(&tilt_deg)) {
            return Err(bad(format!("tilt {tilt_deg} deg is not in [-60, 80]")));
        }
        self.mast = PanTilt { pan_deg, tilt_deg };
        Ok(CaptureJob {
            site: self.site.clone(),
            body: self.vehicle.pose(),
            mast: self.mast,
            request_id,
            size_px,
            cache: self.mast_terrain.clone(),
        })
    }
}

/// A capture to render (off the physics loop: rendering takes a while).
#[derive(Debug, Clone)]
pub struct CaptureJob {
    site: Arc<Site>,
    body: Pose3,
    mast: PanTilt,
    request_id: u64,
    size_px: u32,
    cache: MastCache,
}

/// Distance the rover may move before the mast's baked terrain is baked again, metres.
pub const MAST_REBAKE_M: f64 = 2.0;

/// The mast's baked terrain, shared by the captures (baked on the first one).
pub type MastCache = Arc<std::sync::Mutex<Option<MastTerrain>>>;

impl CaptureJob {
    /// Renders the three mast cameras: one [`Message::CameraImage`] each.
    pub fn render(&self) -> Result<Vec<Message>, HardwareError> {
        let mast = MastConfig { width: self.size_px, height: self.size_px, ..MastConfig::default() };
        let cams = mast.cameras(&self.body, self.mast)?;
        let mut cache = self.cache.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        let (site, (x, y)) = (&self.site, (self.body.x_m, self.body.y_m));
        let terrain = cache.get_or_insert_with(|| MastTerrain::new(site, x, y, MAST_REBAKE_M)).around(site, x, y);
        let settings = RenderSettings { noise_seed: self.site.config().seed, ..RenderSettings::default() };
        Ok(cams
            .iter()
            .enumerate()
            .map(|(k, cam)| {
                let r = render(&self.site, terrain, cam, &settings, self.request_id * 3 + k as u64 + 1);
                Message::CameraImage {
                    request_id: self.request_id,
                    camera: k as u8 + 1,
                    width: r.width as u32,
                    height: r.height as u32,
                    pan_deg: self.mast.pan_deg,
                    tilt_deg: self.mast.tilt_deg,
                    pixels: r.image,
                }
            })
            .collect())
    }
}

/// The orbiter's stereo pair of the area around `(x, y)`: view 1 near nadir,
/// view 2 off nadir (the terrain crate's orbiter rig, about 20 degrees of
/// convergence), `image_size` pixels square at `gsd_m`, as image products.
pub fn orbiter_pair(
    site: &Site,
    o: &OrbiterSection,
    centre: (f64, f64),
    product_prefix: &str,
    acquired: MissionTime,
) -> Result<Vec<Message>, HardwareError> {
    let (x, y) = centre;
    let rig = OrbiterRig { gsd_m: o.gsd_m, size_px: o.image_size, ..OrbiterRig::default() };
    // One tile at the ground sample distance, half as wide again as the footprint
    // (the off-nadir view sees a little more).
    let posts = ((o.image_size as f64 * 1.5) as usize) | 1;
    let terrain = scene::bake_around(site, x, y, &[TileLevel { spacing_m: o.gsd_m, posts }]);
    let cams = rig.cameras([x, y, site.height(x, y)])?;
    let settings = RenderSettings { noise_seed: site.config().seed, ..RenderSettings::default() };
    Ok(cams
        .iter()
        .enumerate()
        .map(|(k, cam)| {
            let r = render(site, &terrain, cam, &settings, 100 + k as u64);
            let view = k as u8 + 1;
            Message::ImageProduct {
                meta: ImageMeta {
                    product_id: format!("{product_prefix}-view{view}"),
                    view,
                    width: r.width as u32,
                    height: r.height as u32,
                    gsd_m: o.gsd_m,
                    acquired,
                    camera_json: cam.to_json_string(),
                },
                pixels: r.image,
            }
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rover::executor::{DriveParams, Executor, Output};
    use rover::navigation::DeadReckoning;
    use vap_config::Scenario;
    use vap_protocol::{Pose2, RoverState, Task, TaskAction, TaskEventKind, Teleprogram};
    use vap_terrain::vehicle;

    fn t(s: f64) -> MissionTime {
        MissionTime::from_secs_f64(s)
    }

    fn world() -> WorldSection {
        WorldSection { site_seed: Some(1), ..WorldSection::default() }
    }

    struct Loop {
        events: Vec<TaskEventKind>,
        estimate: Pose2,
        truth: Pose3,
        executor: Executor,
        sensors: usize,
        truths: usize,
    }

    /// The rover's executor and dead reckoning driving this hardware, as the two
    /// processes do over the Mars network, without the network.
    fn closed_loop(hw: &mut Hardware, program: Teleprogram, speed: f64, start: Pose2, end_s: f64) -> Loop {
        closed_loop_with(hw, program, DriveParams::at_speed(speed), start, end_s)
    }

    fn closed_loop_with(
        hw: &mut Hardware,
        program: Teleprogram,
        params: DriveParams,
        start: Pose2,
        end_s: f64,
    ) -> Loop {
        let period = hw.world.sensor_period_s;
        let mut ex = Executor::new(program, params, hw.time());
        let mut dr = DeadReckoning::new(start);
        let mut fault = None;
        let (mut sensors, mut truths) = (0, 0);
        let mut events = Vec::new();
        let mut now = hw.time().as_secs_f64();
        let mut pending: Vec<(&'static str, Message)> = Vec::new();
        while now < end_s && !ex.finished() {
            now += period;
            pending.extend(hw.advance(t(now)));
            for (key, msg) in pending.drain(..) {
                match msg {
                    Message::Sensors { period_s, wheels, imu, fault: f, .. } => {
                        assert_eq!(key, keys::HW_SENSORS);
                        sensors += 1;
                        dr.update(period_s, wheels.distance_m, &imu);
                        fault = f;
                    }
                    Message::TruthPose { .. } => {
                        assert_eq!(key, keys::EVAL_POSE, "truth only on the evaluation keys");
                        truths += 1;
                    }
                    other => panic!("unexpected {other:?} on {key}"),
                }
            }
            for o in ex.advance(t(now), dr.estimate(), fault.as_ref()) {
                match o {
                    Output::Drive(c) => pending.extend(hw.command(c, t(now))),
                    Output::Event { event, .. } => events.push(event),
                    Output::Transmit { .. } => {}
                    Output::Look { .. } => panic!("a blind executor does not look"),
                    Output::ModelWorksite { .. } => panic!("no worksite task here"),
                }
            }
        }
        Loop { events, estimate: dr.pose(), truth: hw.truth(), executor: ex, sensors, truths }
    }

    fn error_m(l: &Loop) -> f64 {
        (l.estimate.x_m - l.truth.x_m).hypot(l.estimate.y_m - l.truth.y_m)
    }

    #[test]
    fn a_traverse_of_the_default_site_drives_on_the_terrain_and_dead_reckoning_stays_near_the_truth() {
        let s = Scenario::default_scenario();
        // The default mission's goal reached by hand-written waypoints (the planned
        // route is the Earth station's, tested end to end).
        let program = Teleprogram::from_toml_str(
            "id = \"sol-1\"\n[[tasks]]\ntype = \"move_to\"\nwaypoints = [[12.0, 0.0], [18.0, 6.0]]\n\
             [[tasks]]\ntype = \"experiment\"\nname = \"soil-sample\"\nduration_s = 120\n\
             [[tasks]]\ntype = \"transmit\"\nproduct = \"soil-sample\"\nbytes = 40000\n",
        )
        .unwrap();
        let site = Arc::new(site_for(&s.world, s.seed).unwrap());
        let st = s.rover.start;
        let start = Pose2 { x_m: st.x_m, y_m: st.y_m, yaw_rad: st.yaw_deg.to_radians() };
        let mut hw = Hardware::new(site, (start.x_m, start.y_m, start.yaw_rad), s.world, s.seed, t(0.0)).unwrap();
        let l = closed_loop(&mut hw, program, s.rover.speed_mps, start, 3000.0);
        let completed = TaskEventKind::ProgramCompleted { completed: 3, failed: 0 };
        assert_eq!(l.events.last(), Some(&completed), "{:?}", l.events);
        // Ends at the last waypoint (18, 6) by its own estimate, and truly near it.
        let travelled = hw.travelled_m();
        let err = error_m(&l);
        eprintln!(
            "default mission: travelled {travelled:.2} m, truth ({:.2}, {:.2}, z {:.2}), estimate ({:.2}, {:.2}), \
             error {err:.3} m ({:.2} % of the distance), {} sensor readings, {} truths, {} steps",
            l.truth.x_m,
            l.truth.y_m,
            l.truth.z_m,
            l.estimate.x_m,
            l.estimate.y_m,
            100.0 * err / travelled,
            l.sensors,
            l.truths,
            hw.steps()
        );
        eprintln!("yaw truth {:.4} estimate {:.4}", l.truth.yaw_rad, l.estimate.yaw_rad);
        assert!((l.estimate.x_m - 18.0).hypot(l.estimate.y_m - 6.0) <= 0.1);
        // 12 m then 8.5 m, less the slip.
        assert!(travelled > 18.5 && travelled < 20.6, "{travelled}");
        // Slip (a few per cent) is not corrected by dead reckoning: allow 5 % of the distance.
        assert!(err < 0.05 * travelled, "dead-reckoning error {err} m over {travelled} m");
        assert!(err > 1e-4, "an estimate equal to the truth would mean it read the truth");
        assert!(l.sensors > 100 && l.truths > 50);
        assert_eq!(l.executor.state(), RoverState::Idle);
    }

    /// A tall rock near the site centre with a clear approach from the west.
    fn tall_rock_approach(site: &Site) -> (f64, f64, f64) {
        let mut rocks = Vec::new();
        site.rocks_in(-150.0, -150.0, 150.0, 150.0, |r| {
            if r.height > 0.6 {
                rocks.push(r);
            }
        });
        rocks.sort_by(|a, b| a.x.hypot(a.y).total_cmp(&b.x.hypot(b.y)));
        for r in rocks {
            let (x, y) = (r.x - 4.0, r.y);
            if let Ok(v) = Vehicle::new(site, x, y, 0.0, VehicleConfig::default(), 1) {
                // Nothing else in the way for the first 2 m.
                let clear = (1..=20).all(|k| {
                    let p = vehicle::settle(site, x + 0.1 * k as f64, y, 0.0, &v.config().geometry);
                    vehicle::check_pose(site, &p, &v.config().geometry).is_ok()
                });
                if clear {
                    return (x, y, r.height);
                }
            }
        }
        panic!("no tall rock with a clear approach near the centre");
    }

    fn move_to(x: f64, y: f64) -> Teleprogram {
        Teleprogram {
            id: "into-the-rock".into(),
            tasks: vec![
                Task { id: "m".into(), action: TaskAction::MoveTo { waypoints: vec![[x, y]] } },
                Task { id: "w".into(), action: TaskAction::Wait { duration_s: 10.0 } },
            ],
            network: None,
            map: None,
        }
    }

    #[test]
    fn the_drive_tilt_limit_stops_the_rover_on_the_rough_approach_and_backs_it_off_before_the_chassis_faults() {
        let site = Arc::new(site_for(&world(), 1).unwrap());
        let (x, y, _) = tall_rock_approach(&site);
        let start = Pose2 { x_m: x, y_m: y, yaw_rad: 0.0 };
        let mut hw = Hardware::new(site, (x, y, 0.0), world(), 1, t(0.0)).unwrap();
        let l = closed_loop(&mut hw, move_to(x + 8.0, y), 0.1, start, 1000.0);
        let TaskEventKind::Failed { reason } = &l.events[1] else { panic!("{:?}", l.events) };
        eprintln!("{reason}; truth {:?}, chassis fault {:?}", hw.truth(), hw.fault());
        assert!(reason.starts_with("safe mode: pitch") && reason.contains("backed off 1.0"), "{reason}");
        assert!(hw.fault().is_none(), "stopped before the chassis faulted: {:?}", hw.fault());
        assert_eq!(l.executor.state(), RoverState::Fault, "the safe mode, waiting for Earth");
        // Backed off to where the ground is within the drive's limits again (the true
        // attitude, not the rover's estimate).
        let p = hw.truth();
        assert!(p.pitch_rad.abs().max(p.roll_rad.abs()) < 22f64.to_radians(), "{p:?}");
    }

    #[test]
    fn a_drive_into_a_tall_rock_raises_a_fault_and_stops_the_rover() {
        let site = Arc::new(site_for(&world(), 1).unwrap());
        let (x, y, height) = tall_rock_approach(&site);
        let start = Pose2 { x_m: x, y_m: y, yaw_rad: 0.0 };
        let mut hw = Hardware::new(site, (x, y, 0.0), world(), 1, t(0.0)).unwrap();
        // The drive's tilt limits off: this is what the chassis does when pressed on
        // (with them, the rover stops before: the next test).
        let pressing_on = DriveParams { max_roll_rad: 1.5, max_pitch_rad: 1.5, ..DriveParams::at_speed(0.1) };
        let l = closed_loop_with(&mut hw, move_to(x + 8.0, y), pressing_on, start, 1000.0);
        assert!(matches!(hw.fault(), Some(Fault::RockStrike { .. })), "{:?}", hw.fault());
        let TaskEventKind::Failed { reason } = &l.events[1] else { panic!("{:?}", l.events) };
        // What the rover learns: its belly pan touched at the front while it drove ahead,
        // nothing of the rock's height or place.
        assert!(reason.starts_with("hardware fault: belly contact at the front"), "{reason}");
        assert!(!reason.contains(&format!("{height:.2}")), "the rock's height leaked: {reason}");
        assert_eq!(l.events[2], TaskEventKind::ProgramCompleted { completed: 0, failed: 1 });
        assert_eq!(l.executor.state(), RoverState::Fault);
        // Stopped short of the rock's centre (4 m ahead), and it stays stopped.
        let stopped = hw.truth();
        assert!(stopped.x_m < x + 4.0, "{stopped:?}");
        let out = hw.command(DriveCommand { speed_mps: 0.1, turn_rate_radps: 0.0, hold_s: 5.0 }, t(2000.0));
        let later = hw.advance(t(2010.0));
        assert_eq!(hw.truth(), stopped, "a faulted chassis does not move");
        let faults: Vec<&HardwareFault> = out
            .iter()
            .chain(&later)
            .filter_map(|(_, m)| match m {
                Message::Sensors { fault: Some(f), .. } => Some(f),
                _ => None,
            })
            .collect();
        assert!(!faults.is_empty(), "the sensors keep reporting the fault");
        for f in faults {
            let HardwareFault::BellyContact { along, commanded_speed_mps, .. } = f else { panic!("{f:?}") };
            assert_eq!(*along, vap_protocol::hardware::BodyAlong::Front, "{f:?}");
            // The executor's cruise speed (it slows down only on the last metre, 4 m past the rock).
            assert!((commanded_speed_mps - 0.1).abs() < 0.01, "{f:?}");
        }
        eprintln!("rock of {height:.2} m: stopped at x {:.2}, rock at {:.2}", stopped.x_m, x + 4.0);
    }

    #[test]
    fn a_drive_up_a_too_steep_slope_raises_a_tip_over_fault() {
        // Relief of 60 m over 100 m wavelengths: slopes far beyond the 25 degree limits.
        let cfg = SiteConfig {
            seed: 3,
            relief: vap_terrain::config::ReliefConfig { amplitude_m: 60.0, wavelength_m: 100.0, ..Default::default() },
            ..SiteConfig::default()
        };
        let site = Arc::new(Site::new(cfg).unwrap());
        let g = VehicleConfig::default().geometry;
        // A safe start on the flattest of a few spots.
        let start = (-20..=20)
            .flat_map(|i| (-20..=20).map(move |j| (i as f64 * 5.0, j as f64 * 5.0)))
            .find(|&(x, y)| {
                let p = vehicle::settle(&site, x, y, 0.0, &g);
                vehicle::check_pose(&site, &p, &g).is_ok() && p.pitch_rad.abs() < 5f64.to_radians()
            })
            .expect("a safe start");
        let mut hw = Hardware::new(site, (start.0, start.1, 0.0), world(), 1, t(0.0)).unwrap();
        let p0 = Pose2 { x_m: start.0, y_m: start.1, yaw_rad: 0.0 };
        let l = closed_loop(&mut hw, move_to(start.0 + 60.0, start.1), 0.2, p0, 3000.0);
        assert!(matches!(hw.fault(), Some(Fault::TipOver { .. })), "{:?} after {:?}", hw.fault(), l.events);
        let TaskEventKind::Failed { reason } = &l.events[1] else { panic!("{:?}", l.events) };
        assert!(reason.contains("tip-over"), "{reason}");
    }

    #[test]
    fn a_command_lapses_after_its_hold() {
        let site = Arc::new(site_for(&world(), 1).unwrap());
        let mut hw = Hardware::new(site, (0.0, 0.0, 0.0), world(), 1, t(0.0)).unwrap();
        hw.command(DriveCommand { speed_mps: 0.1, turn_rate_radps: 0.0, hold_s: 3.0 }, t(0.0));
        hw.advance(t(10.0));
        let after_hold = hw.travelled_m();
        assert!(after_hold > 0.25 && after_hold < 0.31, "{after_hold}");
        hw.advance(t(20.0));
        assert_eq!(hw.travelled_m(), after_hold, "stopped once the hold ran out");
        // The chassis caps the hold.
        hw.command(DriveCommand { speed_mps: 0.1, turn_rate_radps: 0.0, hold_s: 1e6 }, t(20.0));
        hw.advance(t(100.0));
        let capped = hw.travelled_m() - after_hold;
        assert!(capped < 0.1 * (hw.world.drive_hold_s + 0.2), "{capped}");
    }

    #[test]
    fn sensors_come_every_period_with_the_imu_averaged_and_gravity_in_it() {
        let site = Arc::new(site_for(&world(), 1).unwrap());
        let mut hw = Hardware::new(site, (0.0, 0.0, 0.0), world(), 1, t(0.0)).unwrap();
        let out = hw.advance(t(10.0));
        let sensors: Vec<_> = out.iter().filter(|(k, _)| *k == keys::HW_SENSORS).collect();
        assert!((19..=21).contains(&sensors.len()), "{}", sensors.len());
        let Message::Sensors { period_s, imu, wheels, .. } = &sensors[5].1 else { unreachable!() };
        assert!((period_s - 0.5).abs() < 1e-9, "{period_s}");
        let g = imu.accel_mps2.iter().map(|a| a * a).sum::<f64>().sqrt();
        assert!((g - vehicle::MARS_GRAVITY).abs() < 0.01, "{g}");
        assert!(imu.gyro_radps.iter().all(|w| w.abs() < 1e-3), "still: only bias and noise");
        assert_eq!(*wheels, WheelOdometry::default());
    }

    #[test]
    fn a_capture_renders_the_three_mast_cameras() {
        let site = Arc::new(site_for(&world(), 1).unwrap());
        let mut hw = Hardware::new(site, (0.0, 0.0, 0.0), world(), 1, t(0.0)).unwrap();
        assert!(hw.capture(1, 0.0, 14.0, 8).is_err());
        assert!(hw.capture(1, 0.0, f64::NAN, 64).is_err());
        let job = hw.capture(7, 10.0, 14.0, 96).unwrap();
        let images = job.render().unwrap();
        assert_eq!(images.len(), 3);
        let mut pixels = Vec::new();
        for (k, m) in images.iter().enumerate() {
            let Message::CameraImage { request_id, camera, width, height, pan_deg, pixels: p, .. } = m else {
                panic!("{m:?}")
            };
            assert_eq!((*request_id, *camera as usize, *width, *height, *pan_deg), (7, k + 1, 96, 96, 10.0));
            let mean = p.iter().map(|&v| v as f64).sum::<f64>() / p.len() as f64;
            let var = p.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / p.len() as f64;
            assert!(var.sqrt() > 5.0, "camera {camera}: a textured view (sd {})", var.sqrt());
            pixels.push(p.clone());
        }
        assert_ne!(pixels[0], pixels[1]);
        assert_ne!(pixels[0], pixels[2]);
        // A second capture from the same place reuses the bake and differs only by the sensor noise.
        let again = hw.capture(8, 10.0, 14.0, 96).unwrap().render().unwrap();
        assert_eq!(hw.mast_terrain.lock().unwrap().as_ref().map(MastTerrain::bakes), Some(1));
        let Message::CameraImage { pixels: p2, .. } = &again[0] else { unreachable!() };
        let diff = p2.iter().zip(&pixels[0]).map(|(a, b)| (*a as f64 - *b as f64).abs()).sum::<f64>() / p2.len() as f64;
        assert!(diff > 0.1 && diff < 3.0, "mean difference {diff}");
        let Message::Sensors { mast_deg, .. } = hw.sensors() else { unreachable!() };
        assert_eq!(mast_deg, (10.0, 14.0), "the mast stays where it was pointed");
    }

    #[test]
    fn the_orbiter_pair_is_rendered_at_the_requested_size() {
        let site = site_for(&world(), 1).unwrap();
        let o = OrbiterSection { image_size: 96, ..OrbiterSection::default() };
        let products = orbiter_pair(&site, &o, (0.0, 0.0), "p", t(5.0)).unwrap();
        assert_eq!(products.len(), 2);
        let mut seen = Vec::new();
        for (k, m) in products.iter().enumerate() {
            let Message::ImageProduct { meta, pixels } = m else { panic!() };
            assert_eq!((meta.view as usize, meta.width, meta.height), (k + 1, 96, 96));
            assert_eq!(meta.product_id, format!("p-view{}", k + 1));
            assert_eq!(pixels.len(), 96 * 96);
            // The camera model travels with the pixels: it projects the view's centre to the image centre.
            let cam = vap_geometry::Camera::from_json_str(&meta.camera_json).unwrap();
            let centre = nalgebra::Point3::new(0.0, 0.0, site.height(0.0, 0.0));
            let p = cam.project(&centre).unwrap();
            assert!((p.x - 47.5).abs() < 0.5 && (p.y - 47.5).abs() < 0.5, "{p}");
            let dark = pixels.iter().filter(|&&v| v == 0).count();
            assert!(dark < pixels.len() / 20, "view {}: {dark} black pixels (terrain missing?)", k + 1);
            seen.push(pixels.clone());
        }
        assert_ne!(seen[0], seen[1], "two different views");
        // Same inputs, same bytes.
        assert_eq!(orbiter_pair(&site, &o, (0.0, 0.0), "p", t(5.0)).unwrap(), products);
    }

    /// The three mast cameras' 512x512 images of one capture, as the rover's eyes take them.
    fn capture_512(hw: &mut Hardware, id: u64, pan_deg: f64, tilt_deg: f64) -> [(u32, u32, Vec<u8>); 3] {
        let images: Vec<(u32, u32, Vec<u8>)> = hw
            .capture(id, pan_deg, tilt_deg, 512)
            .unwrap()
            .render()
            .unwrap()
            .into_iter()
            .map(|m| match m {
                Message::CameraImage { width, height, pixels, .. } => (width, height, pixels),
                other => panic!("{other:?}"),
            })
            .collect();
        images.try_into().unwrap()
    }

    /// The rover's eyes on the simulated Mars, without the network: the look cycle of
    /// `rover::perception` fed with captures rendered by this hardware, from the true
    /// pose (the estimate of a rover that has not moved yet).
    fn look(
        hw: &mut Hardware,
        world: &mut rover::perception::WorldModel,
        stretch: rover::perception::Stretch,
    ) -> rover::perception::Sight {
        use rover::perception::{LookCycle, Next};
        let (mut cycle, mut next) = LookCycle::start(world, 1, stretch, hw.truth(), None);
        let mut id = 0;
        loop {
            let view = match next {
                Next::Done(sight) => return *sight,
                Next::Capture(view) => view,
            };
            id += 1;
            next = cycle.captured(world, view, capture_512(hw, id, view.pan_deg, view.tilt_deg));
        }
    }

    #[test]
    fn the_rovers_eyes_see_a_rock_above_its_clearance_on_the_way_and_plan_a_way_round_it() {
        use vap_mapping::mast::MastCameras;
        let world_cfg = WorldSection { site_seed: Some(3), rock_abundance: Some(0.05), ..WorldSection::default() };
        let site = Arc::new(site_for(&world_cfg, 3).unwrap());
        // A rock 0.45-0.8 m tall with clear ground on the 7 m before it and around the start.
        let mut rocks = Vec::new();
        site.rocks_in(-40.0, -40.0, 40.0, 40.0, |r| rocks.push(r));
        let tall = |r: &vap_terrain::site::Rock| r.height > 0.2;
        let rock = rocks
            .iter()
            .filter(|r| (0.45..0.8).contains(&r.height))
            .find(|r| {
                let start = (r.x - 7.0, r.y);
                !rocks.iter().any(|o| {
                    tall(o)
                        && !std::ptr::eq(o, *r)
                        && ((o.x - r.x).abs() < 9.0 && (o.y - r.y).abs() < 3.5
                            || (o.x - start.0).hypot(o.y - start.1) < 2.0)
                })
            })
            .copied()
            .expect("a lone rock on the site");
        let mut hw = Hardware::new(site.clone(), (rock.x - 7.0, rock.y, 0.0), world_cfg, 3, t(0.0)).unwrap();
        // The rover's cameras: the mast as built (what its calibration finds to 0.003 deg).
        let mast = MastConfig { width: 512, height: 512, ..MastConfig::default() };
        let level = Pose3 { x_m: 0.0, y_m: 0.0, z_m: 0.0, roll_rad: 0.0, pitch_rad: 0.0, yaw_rad: 0.0 };
        let cams = mast.cameras(&level, PanTilt { pan_deg: 0.0, tilt_deg: 0.0 }).unwrap();
        let built = mast.clone();
        let mast = MastCameras::from_rover_frame("as built", mast.head_body_m, &cams).unwrap();
        // The rover's model of its head turns its cameras as the simulated head does.
        for (pan_deg, tilt_deg) in [(0.0, 20.0), (24.0, 20.0), (-30.0, 38.0)] {
            let sim = built.cameras(&level, PanTilt { pan_deg, tilt_deg }).unwrap();
            let own = mast.rover_from_camera(pan_deg, tilt_deg);
            for k in 0..3 {
                let d = sim[k].centre_world() - own[k].centre_world();
                let r = sim[k].world_from_camera().rotation.angle_to(&own[k].world_from_camera().rotation);
                assert!(
                    d.norm() < 1e-9 && r < 1e-9,
                    "camera {} at pan {pan_deg} tilt {tilt_deg}: {d:?}, {r} rad",
                    k + 1
                );
            }
        }
        let mut world = rover::perception::WorldModel::new(
            mast,
            vap_mapping::local::PerceptionParams::default(),
            vap_mapping::layers::TraversabilityParams {
                clearance_m: 0.3 - rover::perception::CLEARANCE_MARGIN_M,
                ..Default::default()
            },
            vap_mapping::routes::RouteParams::default(),
            rover::perception::EyesParams::default(),
        )
        .unwrap();
        // A look from 7 m, then one from 4.5 m (the rover drove 2.5 m: its near ground
        // was seen from the first).
        let stretch = |from: &Pose3| rover::perception::Stretch {
            points_m: vec![[from.x_m, from.y_m], [rock.x + 3.0, rock.y]],
            path_index: vec![0, 0],
            need_m: 8.0,
            turn_in_place_rad: rover::executor::DriveParams::at_speed(0.1).turn_in_place_rad,
            reversed_segments: 0,
        };
        let first = hw.truth();
        let sight = look(&mut hw, &mut world, stretch(&first));
        assert!(sight.outcome.is_ok(), "{sight:?}");
        let mut hw = Hardware::new(site.clone(), (rock.x - 4.5, rock.y, 0.0), world_cfg, 3, t(0.0)).unwrap();
        let start = hw.truth();
        let sight = look(&mut hw, &mut world, stretch(&start));
        let seen = sight.outcome.expect("the look succeeds");
        let blocked = seen.blocked.clone().expect("the rock blocks the way");
        let to_rock = (blocked.at_m[0] - rock.x).hypot(blocked.at_m[1] - rock.y);
        println!(
            "rock {:.2} m tall, radius {:.2} m at ({:.1}, {:.1}); blocked {:.2} m from its centre by {}; {} views, {:.0} ms",
            rock.height, rock.radius, rock.x, rock.y, to_rock, blocked.by, seen.views, seen.compute_ms
        );
        assert!(
            to_rock < rock.radius + 1.2 && to_rock > rock.radius,
            "blocked {to_rock:.2} m from the rock: {blocked:?}"
        );
        let detour = seen.detour.expect("a way round");
        let mut path = vec![[start.x_m, start.y_m]];
        path.extend(&detour.points_m);
        // The belly pan (half-width 0.5 m) never over the rock.
        for seg in path.windows(2) {
            for k in 0..=40 {
                let f = k as f64 / 40.0;
                let p = [seg[0][0] + f * (seg[1][0] - seg[0][0]), seg[0][1] + f * (seg[1][1] - seg[0][1])];
                let d = (p[0] - rock.x).hypot(p[1] - rock.y);
                assert!(d > rock.radius + 0.5, "the detour passes {d:.2} m from the rock: {path:?}");
            }
        }
        // The local map against the truth within 6 m of the mast (the pose the look was
        // made from is the truth here, so the map is in the site's frame).
        let map = world.map().unwrap().dem();
        let (mut sq, mut n, mut visible) = (0.0, 0usize, 0usize);
        for row in 0..map.height() {
            for col in 0..map.width() {
                let (x, y) = map.post_xy(col, row);
                let (dx, dy) = (x - first.x_m, y - first.y_m);
                let (range, bearing) = (dx.hypot(dy), dy.atan2(dx).to_degrees());
                // The far view's ground footprint from 2.5 to 6 m, away from the rock.
                if !(2.5..=6.0).contains(&range)
                    || bearing.abs() > 12.0
                    || (x - rock.x).hypot(y - rock.y) < rock.radius + 0.3
                {
                    continue;
                }
                visible += 1;
                let z = map.heights()[row * map.width() + col];
                if z.is_finite() {
                    let truth = site.height(x, y);
                    sq += (f64::from(z) - truth).powi(2);
                    n += 1;
                }
            }
        }
        let rmse = (sq / n as f64).sqrt();
        let known = n as f64 / visible as f64;
        println!("local map 2.5-6 m ahead, +-12 deg: RMSE {rmse:.4} m over {n} posts, {:.1} % known", 100.0 * known);
        // Issue 12's target for the local map: RMSE <= 0.03 m, >= 90 % of the cells known.
        assert!(rmse <= 0.03 && known >= 0.9, "RMSE {rmse} m, {known} known");
    }

    /// The rover's eyes with the mast as built (what its calibration finds to 0.003 deg)
    /// and the default perception, hazard, route and look parameters.
    fn as_built_world() -> rover::perception::WorldModel {
        let mast = MastConfig { width: 512, height: 512, ..MastConfig::default() };
        let level = Pose3 { x_m: 0.0, y_m: 0.0, z_m: 0.0, roll_rad: 0.0, pitch_rad: 0.0, yaw_rad: 0.0 };
        let cams = mast.cameras(&level, PanTilt { pan_deg: 0.0, tilt_deg: 0.0 }).unwrap();
        let mast = vap_mapping::mast::MastCameras::from_rover_frame("as built", mast.head_body_m, &cams).unwrap();
        rover::perception::WorldModel::new(
            mast,
            vap_mapping::local::PerceptionParams::default(),
            vap_mapping::layers::TraversabilityParams::default(),
            vap_mapping::routes::RouteParams::default(),
            rover::perception::EyesParams::default(),
        )
        .unwrap()
    }

    /// The visual odometry: a look from a start known exactly, then a true 2 m leg that
    /// dead reckoning saw as 2.3 m and 0.1 degree too far left (slip and drift); the
    /// second look's first capture, registered on the first look's map, measures where the
    /// rover truly stands, and the estimate takes it.
    #[test]
    fn visual_odometry_measures_a_legs_slip_on_the_map_of_the_look_before() {
        use rover::localisation::{Localiser, LocaliserParams};
        use rover::perception::{FixAttempt, LookCycle, Next};
        let world_cfg = WorldSection { site_seed: Some(3), rock_abundance: Some(0.05), ..WorldSection::default() };
        let site = Arc::new(site_for(&world_cfg, 3).unwrap());
        let mut world = as_built_world();
        let look = |hw: &mut Hardware, world: &mut rover::perception::WorldModel, pose: Pose3, prior: &Localiser| {
            let stretch = rover::perception::Stretch {
                points_m: vec![[pose.x_m, pose.y_m], [pose.x_m + 8.0, pose.y_m]],
                path_index: vec![0, 0],
                need_m: 2.0,
                turn_in_place_rad: rover::executor::DriveParams::at_speed(0.1).turn_in_place_rad,
                reversed_segments: 0,
            };
            let (mut cycle, mut next) = LookCycle::start(world, 1, stretch, pose, Some(prior.clone()));
            let mut id = 0;
            loop {
                let view = match next {
                    Next::Done(sight) => return sight.outcome.expect("the look succeeds"),
                    Next::Capture(view) => view,
                };
                id += 1;
                next = cycle.captured(world, view, capture_512(hw, id, view.pan_deg, view.tilt_deg));
            }
        };
        let (x0, y0) = (5.0, -3.0);
        let mut hw = Hardware::new(site.clone(), (x0, y0, 0.0), world_cfg, 3, t(0.0)).unwrap();
        let first = hw.truth();
        let pose2 = |p: &Pose3| Pose2 { x_m: p.x_m, y_m: p.y_m, yaw_rad: p.yaw_rad };
        let mut loc = Localiser::new(pose2(&first), LocaliserParams { start_scale: 1.0, ..LocaliserParams::default() });
        let seen = look(&mut hw, &mut world, first, &loc);
        assert!(matches!(seen.odometry, FixAttempt::Refused { .. }), "nothing seen before: {:?}", seen.odometry);
        loc.anchor();
        // The true leg: 2 m along x. Dead reckoning: 2.3 m, turned 0.1 degree left.
        let mut hw = Hardware::new(site.clone(), (x0 + 2.0, y0, 0.0), world_cfg, 3, t(0.0)).unwrap();
        let truth = hw.truth();
        let dr_after = Pose2 { x_m: 2.3, y_m: 0.0, yaw_rad: 0.1f64.to_radians() };
        loc.predict(Pose2 { x_m: 0.0, y_m: 0.0, yaw_rad: 0.0 }, dr_after);
        let est = loc.pose();
        let pose = Pose3 { x_m: est.x_m, y_m: est.y_m, yaw_rad: est.yaw_rad, ..truth };
        let seen = look(&mut hw, &mut world, pose, &loc);
        let FixAttempt::Accepted { fix, registration, compute_ms } = &seen.odometry else {
            panic!("the odometry was refused: {:?}", seen.odometry)
        };
        let off = (fix.pose.x_m - truth.x_m).hypot(fix.pose.y_m - truth.y_m);
        println!(
            "visual odometry: estimate {:.3} m off, measured {off:.3} m ({:.3}, {:.3}) off the truth, sigma {:.3} m, residual {:.3} m, {} samples, {compute_ms:.0} ms",
            (est.x_m - truth.x_m).hypot(est.y_m - truth.y_m),
            fix.pose.x_m - truth.x_m,
            fix.pose.y_m - truth.y_m,
            registration.sigma_m,
            registration.residual_m,
            registration.samples
        );
        // The translation only: the heading is the estimate's.
        assert!(off < 0.05, "{off} m");
        assert_eq!(fix.pose.yaw_rad, est.yaw_rad);
        // The estimate takes it as the rover's estimator will.
        loc.relative_fix(fix).unwrap();
        let after = loc.pose();
        assert!((after.x_m - truth.x_m).hypot(after.y_m - truth.y_m) < 0.06, "{after:?} vs {truth:?}");
    }

    /// The visual odometry on sparse overlap: the map before holds only a near view's
    /// ground (1 to 3.4 m ahead of the start), so after a 0.5 m leg the far view (2 to 10
    /// m ahead) barely overlaps it and its odometry is refused; the look tries its near
    /// view, which does overlap, and the estimate takes that one.
    #[test]
    fn a_far_view_the_map_barely_overlaps_leaves_the_visual_odometry_to_the_near_view() {
        use rover::localisation::{Localiser, LocaliserParams};
        use rover::perception::{FixAttempt, LookCycle, Next, View};
        let world_cfg = WorldSection { site_seed: Some(3), rock_abundance: Some(0.05), ..WorldSection::default() };
        let site = Arc::new(site_for(&world_cfg, 3).unwrap());
        let eyes = rover::perception::EyesParams::default();
        let mut world = as_built_world();
        let (x0, y0) = (5.0, -3.0);
        let mut hw = Hardware::new(site.clone(), (x0, y0, 0.0), world_cfg, 3, t(0.0)).unwrap();
        let first = hw.truth();
        let near = View::new(0.0, eyes.near_tilt_deg);
        let points = world.capture(near, capture_512(&mut hw, 1, near.pan_deg, near.tilt_deg), &first).unwrap();
        world.add(points, &first).unwrap();
        let pose2 = |p: &Pose3| Pose2 { x_m: p.x_m, y_m: p.y_m, yaw_rad: p.yaw_rad };
        let mut loc = Localiser::new(pose2(&first), LocaliserParams { start_scale: 1.0, ..LocaliserParams::default() });
        loc.anchor();
        // The true leg: 0.5 m along x; dead reckoning: 0.6 m.
        let mut hw = Hardware::new(site.clone(), (x0 + 0.5, y0, 0.0), world_cfg, 3, t(0.0)).unwrap();
        let truth = hw.truth();
        loc.predict(Pose2 { x_m: 0.0, y_m: 0.0, yaw_rad: 0.0 }, Pose2 { x_m: 0.6, y_m: 0.0, yaw_rad: 0.0 });
        let est = loc.pose();
        let pose = Pose3 { x_m: est.x_m, y_m: est.y_m, yaw_rad: est.yaw_rad, ..truth };
        let stretch = rover::perception::Stretch {
            points_m: vec![[pose.x_m, pose.y_m], [pose.x_m + 8.0, pose.y_m]],
            path_index: vec![0, 0],
            need_m: 2.0,
            turn_in_place_rad: rover::executor::DriveParams::at_speed(0.1).turn_in_place_rad,
            reversed_segments: 0,
        };
        let (mut cycle, mut next) = LookCycle::start(&world, 2, stretch, pose, Some(loc.clone()));
        let (mut id, mut views) = (1, Vec::new());
        let seen = loop {
            let view = match next {
                Next::Done(sight) => break sight.outcome.expect("the look succeeds"),
                Next::Capture(view) => view,
            };
            id += 1;
            views.push(view);
            next = cycle.captured(&mut world, view, capture_512(&mut hw, id, view.pan_deg, view.tilt_deg));
        };
        assert_eq!(views[0].tilt_deg, eyes.far_tilt_deg, "{views:?}");
        assert_eq!(views[1], View::new(views[0].pan_deg, eyes.near_tilt_deg), "the near view comes next: {views:?}");
        let FixAttempt::Accepted { fix, registration, .. } = &seen.odometry else {
            panic!("the near view's odometry was refused: {:?}", seen.odometry)
        };
        let off = (fix.pose.x_m - truth.x_m).hypot(fix.pose.y_m - truth.y_m);
        println!(
            "visual odometry on the near view: estimate {:.3} m off, measured {off:.3} m off, sigma {:.3} m, {} samples; views {:?}",
            (est.x_m - truth.x_m).hypot(est.y_m - truth.y_m),
            registration.sigma_m,
            registration.samples,
            views.iter().map(|v| (v.pan_deg.round(), v.tilt_deg)).collect::<Vec<_>>()
        );
        assert!(off < 0.05, "{off} m");
        // The far view's points were held, then laid with the near view's: the map has
        // the ground 5-8 m ahead, which only the far view saw, and it fits the truth.
        let map = world.map().unwrap().dem();
        let (mut sq, mut n) = (0.0, 0usize);
        for row in 0..map.height() {
            for col in 0..map.width() {
                let (x, y) = map.post_xy(col, row);
                let ahead = x - truth.x_m;
                if (5.0..8.0).contains(&ahead) && (y - truth.y_m).abs() < 1.0 {
                    let z = map.heights()[row * map.width() + col];
                    if z.is_finite() {
                        sq += (f64::from(z) - site.height(x, y)).powi(2);
                        n += 1;
                    }
                }
            }
        }
        let rmse = (sq / n.max(1) as f64).sqrt();
        println!("the far view's ground 5-8 m ahead: RMSE {rmse:.4} m over {n} posts");
        assert!(n > 200 && rmse < 0.05, "RMSE {rmse} m over {n} posts");
    }

    /// A turn in place into ground no view has seen: the look takes close views of the
    /// sweep before it answers, and a rock beside the rover (outside the belly pan where
    /// it stands, under it during an about-turn) blocks the turn.
    #[test]
    fn a_turn_into_unseen_ground_is_looked_at_first_and_the_rock_beside_the_rover_blocks_it() {
        use rover::perception::{LookCycle, Next};
        use vap_mapping::local::{sweep_of_turn, turns_in_place};
        use vap_mapping::mast::MastCameras;
        let world_cfg = WorldSection { site_seed: Some(3), rock_abundance: Some(0.05), ..WorldSection::default() };
        let site = Arc::new(site_for(&world_cfg, 3).unwrap());
        let mut rocks = Vec::new();
        site.rocks_in(-40.0, -40.0, 40.0, 40.0, |r| rocks.push(r));
        // A rock 0.35-0.8 m tall with no other rock above 0.2 m within 3 m of the rover,
        // which stands 0.8 m to its right, facing +x.
        let rock = rocks
            .iter()
            .filter(|r| (0.35..0.8).contains(&r.height) && r.radius < 0.4)
            .find(|r| {
                !rocks
                    .iter()
                    .any(|o| o.height > 0.2 && !std::ptr::eq(o, *r) && (o.x - r.x).hypot(o.y - (r.y - 0.8)) < 3.0)
            })
            .copied()
            .expect("a lone rock on the site");
        let mut hw = Hardware::new(site.clone(), (rock.x, rock.y - 0.8, 0.0), world_cfg, 3, t(0.0)).unwrap();
        let mast = MastConfig { width: 512, height: 512, ..MastConfig::default() };
        let level = Pose3 { x_m: 0.0, y_m: 0.0, z_m: 0.0, roll_rad: 0.0, pitch_rad: 0.0, yaw_rad: 0.0 };
        let cams = mast.cameras(&level, PanTilt { pan_deg: 0.0, tilt_deg: 0.0 }).unwrap();
        let mast = MastCameras::from_rover_frame("as built", mast.head_body_m, &cams).unwrap();
        let rover_params = vap_mapping::layers::TraversabilityParams {
            clearance_m: 0.3 - rover::perception::CLEARANCE_MARGIN_M,
            ..Default::default()
        };
        let mut world = rover::perception::WorldModel::new(
            mast,
            vap_mapping::local::PerceptionParams::default(),
            rover_params.clone(),
            vap_mapping::routes::RouteParams::default(),
            rover::perception::EyesParams::default(),
        )
        .unwrap();
        // Back the way it came: an about-turn where it stands, then 3 m.
        let pose = hw.truth();
        let turn_in_place_rad = rover::executor::DriveParams::at_speed(0.1).turn_in_place_rad;
        let points_m = vec![[pose.x_m, pose.y_m], [pose.x_m - 3.0, pose.y_m + 0.01]];
        let stretch = rover::perception::Stretch {
            points_m: points_m.clone(),
            path_index: vec![0, 0],
            need_m: 2.0,
            turn_in_place_rad,
            reversed_segments: 0,
        };
        let turn = turns_in_place(pose.yaw_rad, &points_m, 0, turn_in_place_rad);
        assert_eq!(turn.len(), 1, "{turn:?}");
        let (mut cycle, mut next) = LookCycle::start(&world, 1, stretch, pose, None);
        let (mut id, mut views, mut unknown_before_close) = (0, Vec::new(), None);
        let sight = loop {
            let view = match next {
                Next::Done(sight) => break *sight,
                Next::Capture(view) => view,
            };
            if view.close && unknown_before_close.is_none() {
                let fine = world.map().unwrap().dem();
                unknown_before_close = Some(sweep_of_turn(&fine, &rover_params, &turn[0]).unknown_fraction());
            }
            views.push(view);
            id += 1;
            next = cycle.captured(&mut world, view, capture_512(&mut hw, id, view.pan_deg, view.tilt_deg));
        };
        let fine = world.map().unwrap().dem();
        let cover = sweep_of_turn(&fine, &rover_params, &turn[0]);
        let seen = sight.outcome.expect("the look succeeds");
        println!(
            "rock {:.2} m tall, radius {:.2} m, 0.8 m left of the rover; views {views:?}; sweep unknown {:.0} % before the close views, {:.0} % after; {:?}; {:.0} ms",
            rock.height,
            rock.radius,
            100.0 * unknown_before_close.unwrap_or(f64::NAN),
            100.0 * cover.unknown_fraction(),
            seen.blocked,
            seen.compute_ms
        );
        let close = views.iter().filter(|v| v.close).count();
        assert!(close >= 1, "no close view of the sweep: {views:?}");
        assert!(
            unknown_before_close.is_some_and(|u| u > 0.3),
            "the look's first views already knew the sweep: {unknown_before_close:?}"
        );
        // What stays unseen: the rock's far side and the ground right under the mast.
        assert!(cover.unknown_fraction() < 0.4, "the sweep is still {:.2} unknown", cover.unknown_fraction());
        let blocked = seen.blocked.expect("the turn is blocked");
        assert!(blocked.by.contains("turn in place"), "{blocked:?}");
        assert!(
            (blocked.at_m[0] - rock.x).hypot(blocked.at_m[1] - rock.y) < rock.radius + 0.1,
            "blocked at {:?}, the rock at ({:.2}, {:.2})",
            blocked.at_m,
            rock.x,
            rock.y
        );
        // The close views' ground against the truth, away from the rock.
        let (mut sq, mut n) = (0.0, 0usize);
        for row in 0..fine.height() {
            for col in 0..fine.width() {
                let (x, y) = fine.post_xy(col, row);
                let r = (x - pose.x_m).hypot(y - pose.y_m);
                let z = fine.heights()[row * fine.width() + col];
                if (0.5..=1.0).contains(&r) && (x - rock.x).hypot(y - rock.y) > rock.radius + 0.3 && z.is_finite() {
                    sq += (f64::from(z) - site.height(x, y)).powi(2);
                    n += 1;
                }
            }
        }
        let rmse = (sq / n as f64).sqrt();
        println!("the ground 0.5-1 m from the rover: RMSE {rmse:.4} m over {n} posts");
        assert!(n > 200 && rmse < 0.03, "RMSE {rmse} m over {n} posts");
    }

    /// The `model_worksite` task's science, closed loop: the rover's panorama of the
    /// simulated site (its mast as built, the pose the truth), fused into the worksite's
    /// DEM and ortho-image, against the site's true heights.
    #[test]
    fn the_worksite_panorama_makes_a_dem_and_an_ortho_image_that_match_the_site() {
        use rover::perception::{WorksiteCycle, WorksiteNext};
        use vap_mapping::mast::MastCameras;
        let world_cfg = WorldSection { site_seed: Some(5), rock_abundance: Some(0.05), ..WorldSection::default() };
        let site = Arc::new(site_for(&world_cfg, 5).unwrap());
        let mut hw = Hardware::new(site.clone(), (3.0, -2.0, 0.4), world_cfg, 5, t(0.0)).unwrap();
        let mast = MastConfig { width: 512, height: 512, ..MastConfig::default() };
        let level = Pose3 { x_m: 0.0, y_m: 0.0, z_m: 0.0, roll_rad: 0.0, pitch_rad: 0.0, yaw_rad: 0.0 };
        let cams = mast.cameras(&level, PanTilt { pan_deg: 0.0, tilt_deg: 0.0 }).unwrap();
        let mast = MastCameras::from_rover_frame("as built", mast.head_body_m, &cams).unwrap();
        let world = rover::perception::WorldModel::new(
            mast,
            vap_mapping::local::PerceptionParams::default(),
            vap_mapping::layers::TraversabilityParams {
                clearance_m: 0.3 - rover::perception::CLEARANCE_MARGIN_M,
                ..Default::default()
            },
            vap_mapping::routes::RouteParams::default(),
            rover::perception::EyesParams::default(),
        )
        .unwrap();
        let pose = hw.truth();
        let (cycle, mut next) = WorksiteCycle::start(7, "ws", 12, 4.0, pose);
        let mut cycle = cycle.expect("a valid window");
        let mut id = 0;
        let modelled = loop {
            let view = match next {
                WorksiteNext::Done(m) => break m,
                WorksiteNext::Capture(view) => view,
            };
            id += 1;
            next = cycle.captured(&world, view, capture_512(&mut hw, id, view.pan_deg, view.tilt_deg));
        };
        assert_eq!(modelled.request, 7);
        let m = modelled.outcome.expect("the model is made");
        assert_eq!(m.captures, 12);
        let names: Vec<&str> = m.files.iter().map(|f| f.file_name.as_str()).collect();
        assert_eq!(&names[..3], ["ws-dem.tif", "ws-ortho.png", "ws-view-1.jpg"]);
        assert_eq!(names.len(), 14, "the DEM, the ortho-image and the 12 views");
        let dem = vap_dem::Dem::read_geotiff_from(std::io::Cursor::new(&m.files[0].bytes)).unwrap();
        // The ring the panorama sees (1.5 to 4 m from the mast) against the true heights.
        let (mut sq, mut n, mut ring) = (0.0, 0usize, 0usize);
        for row in 0..dem.height() {
            for col in 0..dem.width() {
                let (x, y) = dem.post_xy(col, row);
                let r = (x - pose.x_m).hypot(y - pose.y_m);
                if !(1.5..=4.0).contains(&r) {
                    continue;
                }
                ring += 1;
                let z = dem.heights()[row * dem.width() + col];
                if z.is_finite() {
                    sq += (f64::from(z) - site.height(x, y)).powi(2);
                    n += 1;
                }
            }
        }
        let rmse = (sq / n as f64).sqrt();
        let known = n as f64 / ring as f64;
        let ortho = vap_vision::io::decode_gray(&m.files[1].bytes).unwrap();
        println!(
            "worksite: {} captures, {:.1} % of the square known, ring 1.5-4 m: RMSE {rmse:.4} m over {n} posts ({:.1} % known); files {} bytes; {:.0} ms",
            m.captures,
            100.0 * m.known_fraction,
            100.0 * known,
            m.files.iter().map(|f| f.bytes.len()).sum::<usize>(),
            m.compute_ms
        );
        assert_eq!((ortho.width, ortho.height), (dem.width(), dem.height()));
        // Measured (seed 5, 12 views): RMSE 0.0065 m, 88.4 % of the ring known.
        assert!(rmse <= 0.03 && known >= 0.8, "RMSE {rmse} m, {known} known");
    }
}
