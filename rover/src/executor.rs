//! Task-by-task execution of a teleprogram, without an operator.
//!
//! A plain, network-free state machine driven by mission time and the rover's
//! own pose estimate: [`Executor::advance`] takes `now`, the dead-reckoned pose
//! and the chassis' fault (if any) and returns what to do: task events, data
//! to send home, and [`DriveCommand`]s for the locomotion. A `move_to` steers
//! towards each waypoint in turn (turn in place when the heading error is
//! large, then drive arcs that null it, slowing down on the last metre) until
//! the estimate is within [`DriveParams::arrive_m`] of it. A `follow_route`
//! drives the named route of the program's network the same way, vertex by
//! vertex, from the vertex nearest the rover to the route's end (its
//! alternatives are carried for on-board re-routing, below).
//!
//! A hardware fault during a move stops the rover: the move fails with the
//! fault's reason, the rest of the program is not run (the program completes
//! with the failure counted) and the rover stays in [`RoverState::Fault`],
//! waiting for Earth. A move that does not arrive in time fails the same way.
//!
//! **Vehicle safety.** While driving, the attitude from the rover's own IMU is
//! checked against [`DriveParams::max_roll_rad`] and
//! [`DriveParams::max_pitch_rad`] (below the chassis' tip limits, above the
//! route planner's): on a breach the rover stops, backs straight off along its
//! track by [`DriveParams::back_off_m`] (stopping sooner if the chassis faults),
//! then fails the task with the breach and the back-off in the reason and
//! stays in [`RoverState::Fault`]: the safe mode, which Earth sees in the task
//! event and in telemetry, instead of pressing on. (Slip against an estimate
//! independent of the wheels needs visual odometry or a localisation fix: not
//! yet.)
//!
//! **Re-routing on board.** A `follow_route` blocked this way does not wait for
//! Earth while its alternatives offer another way: after backing off it takes the
//! first alternative (in the program's order) that meets its route at a vertex
//! behind the rover (a branch point) and does not itself take the blocked
//! stretch, backs to that vertex along its own track (the ground it has driven,
//! detours included; along the route's vertices where it never passed the branch
//! point), in reverse: it keeps its heading and turns only where the track bends,
//! so it never turns about beside what blocked it; the look checks that way back
//! as driven, see [`Stretch::reversed_segments`]. It then turns there onto the
//! alternative and drives on along it, and reports the decision home as a `Rerouted` task event (from,
//! to, where, why). Only when no alternative is left does it go into the safe
//! mode. Blocked means a tilt beyond the drive's limits as the rover's own IMU
//! feels it, or a look that sees the stretch ahead blocked with no detour round
//! it on the local map ([`Executor::sight`]).

use std::sync::Arc;

use vap_clock::{MissionDuration, MissionTime};
use vap_protocol::angle::wrap_pi;
use vap_protocol::hardware::{DriveCommand, HardwareFault};
use vap_protocol::route::point_m;
use vap_protocol::{Pose2, RoverState, Task, TaskAction, TaskEventKind, Teleprogram};

use crate::navigation::Estimate;
#[cfg(test)]
use crate::perception::ModelledWorksite;
use crate::perception::{Modelled, Sight, Stretch};
use vap_mapping::worksite::{ProductFile, within_quota};

/// The products the rover holds for Earth, by name: the files a `transmit` sends.
pub type Products = std::collections::BTreeMap<String, Vec<ProductFile>>;

/// Something the executor wants the rover to report or do.
#[derive(Clone, Debug, PartialEq)]
pub enum Output {
    /// A task event (the program's completion is the last one).
    Event {
        /// Index of the task.
        task_index: u32,
        /// Id of the task (empty for the program's completion).
        task_id: String,
        /// What happened.
        event: TaskEventKind,
        /// The mission time at which it happened.
        at: MissionTime,
    },
    /// Send these files of a product home (a `transmit`, within its quota).
    Transmit {
        /// Which product.
        product: String,
        /// The files, in the order to send them.
        files: Vec<ProductFile>,
        /// The task that asked.
        task_id: String,
    },
    /// The rover stands still: capture the worksite's panorama and answer with
    /// [`Executor::modelled`] for `request`.
    ModelWorksite {
        /// The request's number (answers to another are ignored).
        request: u64,
        /// The product it makes.
        product: String,
        /// Captures round the mast.
        views: u32,
        /// Half side of the modelled square, metres.
        radius_m: f64,
    },
    /// Send this command to the locomotion.
    Drive(DriveCommand),
    /// The rover has stopped: look along this stretch and answer with
    /// [`Executor::sight`] for look `request` ([`crate::perception`]).
    Look {
        /// The look's number (answers to another are ignored).
        request: u64,
        /// What to look along.
        stretch: Stretch,
    },
}

/// How the rover drives.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DriveParams {
    /// Cruise speed, m/s.
    pub speed_mps: f64,
    /// Largest turn rate asked for, rad/s.
    pub max_turn_radps: f64,
    /// Heading error above which the rover turns in place, radians.
    pub turn_in_place_rad: f64,
    /// Turn rate per radian of heading error while driving, 1/s.
    pub heading_gain: f64,
    /// A waypoint is reached when the estimate is this close, metres.
    pub arrive_m: f64,
    /// How long each command holds on the chassis, mission seconds.
    pub hold_s: f64,
    /// An unchanged command is sent again after this long, mission seconds.
    pub refresh_s: f64,
    /// A leg may take this many times its nominal duration (plus a minute) before the move fails.
    pub time_margin: f64,
    /// Largest roll while driving before the rover stops and backs off, radians.
    pub max_roll_rad: f64,
    /// Largest pitch while driving before the rover stops and backs off, radians.
    pub max_pitch_rad: f64,
    /// How far the rover backs off after a breach, metres.
    pub back_off_m: f64,
    /// The rover stops and looks every this many metres of a move; 0: it drives blind
    /// (no perception).
    pub perceive_every_m: f64,
    /// Length of the stretch ahead it looks along, metres (more than `perceive_every_m`).
    pub lookahead_m: f64,
    /// It stops this far short of what it saw blocking, metres.
    pub stop_margin_m: f64,
    /// A look that clears less than this is a blockage: detour, alternative or safe mode, metres.
    pub min_progress_m: f64,
    /// The watchdog of a look or a worksite model, mission seconds: when no capture of
    /// it has come back for this long (since the request, or since the last capture:
    /// [`Executor::captured`]), a look fails (the rover stops in its safe mode) and a
    /// worksite model fails its task. A panorama of many captures is not cut short
    /// for being long, only for being stalled.
    pub look_timeout_s: f64,
}

/// The track keeps a point every this many metres driven forwards ([`Executor`]'s way back).
pub const TRACK_STEP_M: f64 = 0.25;
/// A track point this near a branch point is where the rover passed it, metres.
pub const BRANCH_ON_TRACK_M: f64 = 0.35;

/// Default roll and pitch limits of the drive, degrees: above the route planner's
/// 20 (a route planned on the map may meet a little more on the ground), below the
/// chassis' 25 degree tip limits (the scenario's `rover.drive_tilt_limit_deg`).
pub const DRIVE_TILT_LIMIT_DEG: f64 = 22.0;

impl DriveParams {
    /// The defaults at a cruise speed.
    pub fn at_speed(speed_mps: f64) -> Self {
        DriveParams {
            speed_mps,
            max_turn_radps: 0.25,
            turn_in_place_rad: 0.35,
            heading_gain: 1.0,
            arrive_m: 0.1,
            hold_s: 10.0,
            refresh_s: 2.0,
            time_margin: 3.0,
            max_roll_rad: DRIVE_TILT_LIMIT_DEG.to_radians(),
            max_pitch_rad: DRIVE_TILT_LIMIT_DEG.to_radians(),
            back_off_m: 1.0,
            perceive_every_m: 0.0,
            lookahead_m: 4.0,
            stop_margin_m: 0.5,
            min_progress_m: 0.3,
            look_timeout_s: 3600.0,
        }
    }

    /// The same, looking every `every_m` metres (0: blind).
    pub fn looking_every(self, every_m: f64) -> Self {
        DriveParams { perceive_every_m: every_m, lookahead_m: self.lookahead_m.max(every_m + 2.5), ..self }
    }
}

#[derive(Clone, Debug, PartialEq)]
enum Phase {
    /// The task at `index` has not started yet.
    Pending,
    /// Driving towards `path[next]`; fails if not there by `deadline`. `on` is the
    /// route of the network being followed (none for bare waypoints). The vertices
    /// before `reverse_until` are driven to in reverse (backing along the track to a
    /// branch point: the rover keeps its heading and turns only where the track bends).
    Driving { path: Arc<[[f64; 2]]>, next: usize, reverse_until: usize, deadline: MissionTime, on: Option<OnRoute> },
    /// Busy until `until`.
    Busy { until: MissionTime },
    /// Backing straight off from `from` after a safety breach (`reason`), the way it
    /// came (forwards if it was reversing: `forwards`), until `back_off_m` away or
    /// `deadline`; then re-routing if `on` a route with alternatives left, or the
    /// safe mode.
    BackingOff { from: Pose2, reason: String, forwards: bool, deadline: MissionTime, on: Option<(usize, OnRoute)> },
    /// Stopped, waiting for the answer to look `request` along the path from `next`
    /// (which `reaches_end` when the stretch asked about runs to the path's end); fails
    /// at `deadline`, which each capture that comes back renews.
    Looking {
        path: Arc<[[f64; 2]]>,
        next: usize,
        reverse_until: usize,
        on: Option<OnRoute>,
        request: u64,
        reaches_end: bool,
        deadline: MissionTime,
    },
    /// Standing still, waiting for the worksite model of `request`; fails at `deadline`,
    /// which each capture that comes back renews.
    Modelling { request: u64, deadline: MissionTime },
}

/// The route a `follow_route` is on and the alternatives it has left.
#[derive(Clone, Debug, PartialEq)]
struct OnRoute {
    /// The route's id.
    route: String,
    /// Its vertices, centimetres.
    points_cm: Arc<[[i32; 2]]>,
    /// The path's vertex `k` is the route's vertex `k + shift` (past the way back
    /// to the branch point, after a re-route).
    shift: isize,
    /// The route's last vertex surely passed (the branch point after a re-route).
    floor: usize,
    /// The alternatives not tried yet, in order of preference.
    alternatives: Vec<String>,
}

impl OnRoute {
    /// The route's last vertex passed while driving towards the path's vertex `next`.
    fn passed(&self, next: usize) -> usize {
        let k = next as isize - 1 + self.shift;
        (k.max(self.floor as isize) as usize).min(self.points_cm.len().saturating_sub(1))
    }
}

/// Executes one program.
#[derive(Clone, Debug)]
pub struct Executor {
    program: Teleprogram,
    index: usize,
    phase: Phase,
    params: DriveParams,
    clock: MissionTime,
    completed: u32,
    failed: u32,
    finished: bool,
    fault: Option<String>,
    last_drive: Option<(DriveCommand, MissionTime)>,
    /// Looks asked so far (the next one's number is this plus one).
    looks: u64,
    /// Metres the rover may still drive before it looks again.
    budget_m: f64,
    /// Where the estimate was at the last advance while driving (to spend the budget).
    last_position: Option<[f64; 2]>,
    /// The way the rover came in this task, the estimate's positions every
    /// [`TRACK_STEP_M`] driving forwards (site frame, metres): what a re-route backs
    /// along to its branch point. Backing shortens it to where the rover backs to.
    track_m: Vec<[f64; 2]>,
    /// The products on board (experiments' records, worksite models), for `transmit`.
    products: Products,
}

impl Executor {
    /// Starts executing `program` at `now`. The program must have been validated.
    pub fn new(program: Teleprogram, params: DriveParams, now: MissionTime) -> Self {
        Executor {
            program,
            index: 0,
            phase: Phase::Pending,
            params,
            clock: now,
            completed: 0,
            failed: 0,
            finished: false,
            fault: None,
            last_drive: None,
            looks: 0,
            budget_m: 0.0,
            last_position: None,
            track_m: Vec::new(),
            products: Products::new(),
        }
    }

    /// The same, holding `products` from before (an earlier program's).
    pub fn with_products(mut self, products: Products) -> Self {
        self.products = products;
        self
    }

    /// The products on board, taken (to hand them to the next program's executor).
    pub fn take_products(&mut self) -> Products {
        std::mem::take(&mut self.products)
    }

    /// The products on board.
    pub fn products(&self) -> &Products {
        &self.products
    }

    /// Whether the rover looks before it drives.
    pub fn sees(&self) -> bool {
        self.params.perceive_every_m > 0.0
    }

    /// The program's id.
    pub fn program_id(&self) -> &str {
        &self.program.id
    }
    /// Whether the whole program has run (or was stopped by a fault).
    pub fn finished(&self) -> bool {
        self.finished
    }
    /// Why the program was stopped, if it was.
    pub fn fault(&self) -> Option<&str> {
        self.fault.as_deref()
    }
    /// The current task's id.
    pub fn current_task(&self) -> Option<&str> {
        (!self.finished).then(|| self.program.tasks.get(self.index).map(|t| t.id.as_str())).flatten()
    }
    /// The last drive command sent, if any.
    pub fn last_drive(&self) -> Option<DriveCommand> {
        self.last_drive.map(|(c, _)| c)
    }
    /// What the rover is doing.
    pub fn state(&self) -> RoverState {
        if self.fault.is_some() {
            return RoverState::Fault;
        }
        if self.finished {
            return RoverState::Idle;
        }
        match self.program.tasks.get(self.index).map(|t| &t.action) {
            Some(TaskAction::MoveTo { .. } | TaskAction::FollowRoute { .. }) => RoverState::Moving,
            Some(TaskAction::Wait { .. }) => RoverState::Waiting,
            Some(TaskAction::Experiment { .. }) => RoverState::Experimenting,
            Some(TaskAction::Transmit { .. }) => RoverState::Transmitting,
            Some(TaskAction::ModelWorksite { .. }) => RoverState::Modelling,
            None => RoverState::Idle,
        }
    }

    /// Mission time by which `advance` must be called again even if no sensor
    /// reading arrives (a busy task's end, a move's deadline), if anything is pending.
    pub fn next_deadline(&self) -> Option<MissionTime> {
        match &self.phase {
            _ if self.finished => None,
            Phase::Busy { until } => Some(*until),
            Phase::Pending => Some(self.clock),
            Phase::Driving { deadline, .. }
            | Phase::BackingOff { deadline, .. }
            | Phase::Looking { deadline, .. }
            | Phase::Modelling { deadline, .. } => Some(*deadline),
        }
    }

    fn leg_deadline(&self, from: Pose2, to: [f64; 2], now: MissionTime) -> MissionTime {
        let d = (to[0] - from.x_m).hypot(to[1] - from.y_m);
        let turn = std::f64::consts::PI / self.params.max_turn_radps;
        let nominal = d / self.params.speed_mps + turn;
        now + MissionDuration::from_secs_f64(self.params.time_margin * nominal + 60.0)
    }

    /// The command that steers from `pose` towards `to`.
    pub fn steer(&self, pose: Pose2, to: [f64; 2]) -> DriveCommand {
        let p = &self.params;
        let (dx, dy) = (to[0] - pose.x_m, to[1] - pose.y_m);
        let dist = dx.hypot(dy);
        let err = wrap_pi(dy.atan2(dx) - pose.yaw_rad);
        let turn = (p.heading_gain * err).clamp(-p.max_turn_radps, p.max_turn_radps);
        // Each command lapses where it is done (the heading turned to, the waypoint
        // reached), at most `hold_s`: the chassis stops itself there, so a stop that
        // comes late (link to the wheels, a busy host) cannot carry the rover past.
        if err.abs() > p.turn_in_place_rad {
            let hold_s = (err.abs() / turn.abs()).min(p.hold_s);
            return DriveCommand { speed_mps: 0.0, turn_rate_radps: turn, hold_s };
        }
        // Slow down on the last metre (v <= dist per second) so as not to overshoot.
        let speed = p.speed_mps.min(dist.max(0.02)) * err.cos().max(0.0);
        let hold_s = if speed > 0.0 { (dist / speed).min(p.hold_s) } else { p.hold_s };
        DriveCommand { speed_mps: speed, turn_rate_radps: turn, hold_s }
    }

    /// The command that backs from `pose` towards `to` behind it: the same law as
    /// [`Executor::steer`] on the rover's heading turned about, at a negative speed.
    pub fn steer_back(&self, pose: Pose2, to: [f64; 2]) -> DriveCommand {
        let about = Pose2 { yaw_rad: wrap_pi(pose.yaw_rad + std::f64::consts::PI), ..pose };
        let c = self.steer(about, to);
        DriveCommand { speed_mps: -c.speed_mps, ..c }
    }

    fn drive(&mut self, out: &mut Vec<Output>, cmd: DriveCommand, now: MissionTime) {
        let due = match self.last_drive {
            None => true,
            Some((last, at)) => {
                (last.speed_mps - cmd.speed_mps).abs() > 1e-3
                    || (last.turn_rate_radps - cmd.turn_rate_radps).abs() > 1e-3
                    || (cmd.moves()
                        && now - at >= MissionDuration::from_secs_f64(self.params.refresh_s.min(0.5 * last.hold_s)))
            }
        };
        if due {
            self.last_drive = Some((cmd, now));
            out.push(Output::Drive(cmd));
        }
    }

    /// After a breach on `on` past its vertex `passed`: the first alternative that
    /// meets the route at a vertex behind the rover and does not take the blocked
    /// stretch, as the path back to that branch point (along the rover's track, which
    /// it shortens to the branch point) and on along the alternative, and the event
    /// that reports the decision. None: no alternative left that avoids the stretch.
    fn reroute(
        &mut self,
        on: &OnRoute,
        passed: usize,
        pose: Pose2,
        reason: &str,
        now: MissionTime,
    ) -> Option<(Phase, TaskEventKind)> {
        let network = self.program.network.as_ref()?;
        let r = &on.points_cm;
        let blocked = (r[passed], r.get(passed + 1).copied()?);
        for (k, alt_id) in on.alternatives.iter().enumerate() {
            let Some(alt) = network.route(alt_id) else { continue };
            let a = &alt.points_cm;
            let takes_blocked = |from: usize| a[from..].windows(2).any(|w| (w[0], w[1]) == blocked);
            // The branch point nearest behind the rover.
            let join = (0..=passed).rev().find_map(|i| {
                let j = a.iter().position(|q| *q == r[i])?;
                (j + 1 < a.len() && !takes_blocked(j)).then_some((i, j))
            });
            let Some((i, j)) = join else { continue };
            let branch = point_m(r[i]);
            // Back along its own track where it passed the branch point (the ground it
            // has driven, detours included); along the route's vertices where it never did.
            let passed_at =
                self.track_m.iter().rposition(|q| (q[0] - branch[0]).hypot(q[1] - branch[1]) <= BRANCH_ON_TRACK_M);
            let mut path: Vec<[f64; 2]> = match passed_at {
                Some(k) => self.track_m[k + 1..]
                    .iter()
                    .rev()
                    .filter(|q| (q[0] - pose.x_m).hypot(q[1] - pose.y_m) > self.params.arrive_m)
                    .copied()
                    .chain(std::iter::once(branch))
                    .collect(),
                None => (i..=passed).rev().map(|v| point_m(r[v])).collect(),
            };
            let back = path.len();
            path.extend(a[j + 1..].iter().map(|&q| point_m(q)));
            let mut left = on.alternatives.clone();
            left.remove(k);
            let next_on = OnRoute {
                route: alt_id.clone(),
                points_cm: a.as_slice().into(),
                shift: (j + 1) as isize - back as isize,
                floor: j,
                alternatives: left,
            };
            let deadline = self.leg_deadline(pose, path[0], now);
            let event = TaskEventKind::Rerouted {
                from_route: on.route.clone(),
                to_route: alt_id.clone(),
                via_m: point_m(r[i]),
                reason: reason.to_string(),
            };
            // Back to the branch point in reverse, along the track it came by: no
            // about-turn beside what blocked it; it turns where the alternative leaves.
            let phase = Phase::Driving { path: path.into(), next: 0, reverse_until: back, deadline, on: Some(next_on) };
            // What it backs over leaves the track; it goes on from the branch point.
            self.track_m.truncate(passed_at.unwrap_or(0));
            self.track_m.push(branch);
            return Some((phase, event));
        }
        None
    }

    /// Adds `pose` to the track when it is [`TRACK_STEP_M`] from its last point.
    fn extend_track(&mut self, pose: Pose2) {
        let here = [pose.x_m, pose.y_m];
        if self.track_m.last().is_none_or(|q| (q[0] - here[0]).hypot(q[1] - here[1]) >= TRACK_STEP_M) {
            self.track_m.push(here);
        }
    }

    /// The safety breach of an attitude while driving, if any.
    fn breach(&self, est: &Estimate) -> Option<String> {
        let p = &self.params;
        let at = format!("at ({:.2}, {:.2})", est.pose.x_m, est.pose.y_m);
        if est.roll_rad.abs() > p.max_roll_rad {
            return Some(format!(
                "safe mode: roll {:.1} deg beyond the {:.1} deg drive limit {at}",
                est.roll_rad.to_degrees(),
                p.max_roll_rad.to_degrees()
            ));
        }
        if est.pitch_rad.abs() > p.max_pitch_rad {
            return Some(format!(
                "safe mode: pitch {:.1} deg beyond the {:.1} deg drive limit {at}",
                est.pitch_rad.to_degrees(),
                p.max_pitch_rad.to_degrees()
            ));
        }
        None
    }

    /// Runs the program up to mission time `now`, from the rover's estimate of
    /// itself (pose and attitude), with the chassis' current fault.
    pub fn advance(&mut self, now: MissionTime, est: Estimate, fault: Option<&HardwareFault>) -> Vec<Output> {
        let pose = est.pose;
        let mut out = Vec::new();
        // Each pass either finishes a phase or consumes all the time up to `now`.
        while !self.finished && self.clock <= now {
            let task: Task = self.program.tasks[self.index].clone();
            let ti = self.index as u32;
            match self.phase.clone() {
                Phase::Pending => {
                    self.budget_m = 0.0;
                    self.last_position = None;
                    self.track_m = vec![[pose.x_m, pose.y_m]];
                    out.push(Output::Event {
                        task_index: ti,
                        task_id: task.id.clone(),
                        event: TaskEventKind::Started,
                        at: self.clock,
                    });
                    self.phase = match &task.action {
                        TaskAction::MoveTo { waypoints } => {
                            let deadline = self.leg_deadline(pose, waypoints[0], self.clock);
                            Phase::Driving {
                                path: waypoints.as_slice().into(),
                                next: 0,
                                reverse_until: 0,
                                deadline,
                                on: None,
                            }
                        }
                        TaskAction::FollowRoute { route, alternatives } => {
                            let Some(r) = self.program.network.as_ref().and_then(|n| n.route(route)) else {
                                // Validation refuses this; never drive an unknown route.
                                self.abort(&mut out, format!("route {route:?} is not in the program's network"), now);
                                break;
                            };
                            let path = r.points_m();
                            let next = nearest_vertex(&path, pose);
                            let deadline = self.leg_deadline(pose, path[next], self.clock);
                            let on = OnRoute {
                                route: route.clone(),
                                points_cm: r.points_cm.as_slice().into(),
                                shift: 0,
                                floor: 0,
                                alternatives: alternatives.clone(),
                            };
                            Phase::Driving { path: path.into(), next, reverse_until: 0, deadline, on: Some(on) }
                        }
                        TaskAction::Wait { duration_s } => {
                            Phase::Busy { until: self.clock + MissionDuration::from_secs_f64(*duration_s) }
                        }
                        TaskAction::Experiment { name, duration_s } => {
                            let until = self.clock + MissionDuration::from_secs_f64(*duration_s);
                            // The experiment's record: what it was, when and where (the product
                            // its `transmit` sends; the simulated rover has no instrument).
                            let record = serde_json::json!({
                                "experiment": name,
                                "program": self.program.id,
                                "task": task.id,
                                "started_s": self.clock.as_secs_f64(),
                                "ended_s": until.as_secs_f64(),
                                "estimate": { "x_m": pose.x_m, "y_m": pose.y_m, "yaw_deg": pose.yaw_rad.to_degrees() },
                            });
                            let file = ProductFile {
                                file_name: format!("{name}.json"),
                                media_type: "application/json".into(),
                                priority: 0,
                                bytes: serde_json::to_vec_pretty(&record).expect("a JSON value serialises"),
                            };
                            self.products.insert(name.clone(), vec![file]);
                            Phase::Busy { until }
                        }
                        TaskAction::Transmit { product, bytes } => {
                            let Some(files) = self.products.get(product) else {
                                let held: Vec<&str> = self.products.keys().map(String::as_str).collect();
                                let reason = format!(
                                    "no product {product:?} on board (held: {})",
                                    if held.is_empty() { "none".to_string() } else { held.join(", ") }
                                );
                                self.finish_task(&mut out, TaskEventKind::Failed { reason });
                                continue;
                            };
                            let (sent, withheld) = within_quota(files, *bytes);
                            let files: Vec<ProductFile> = sent.iter().map(|&i| files[i].clone()).collect();
                            let withheld: Vec<String> =
                                withheld.iter().map(|&i| self.products[product][i].file_name.clone()).collect();
                            let event = TaskEventKind::Transmitted {
                                product: product.clone(),
                                files: files.len() as u32,
                                bytes: files.iter().map(|f| f.bytes.len() as u64).sum(),
                                withheld,
                            };
                            out.push(Output::Transmit { product: product.clone(), files, task_id: task.id.clone() });
                            out.push(Output::Event { task_index: ti, task_id: task.id.clone(), event, at: self.clock });
                            Phase::Busy { until: self.clock }
                        }
                        TaskAction::ModelWorksite { product, views, radius_m } => {
                            self.drive(&mut out, DriveCommand::stop(), self.clock);
                            self.looks += 1;
                            out.push(Output::ModelWorksite {
                                request: self.looks,
                                product: product.clone(),
                                views: *views,
                                radius_m: *radius_m,
                            });
                            let deadline = self.clock + MissionDuration::from_secs_f64(self.params.look_timeout_s);
                            Phase::Modelling { request: self.looks, deadline }
                        }
                    };
                }
                Phase::Looking { deadline, request, .. } => {
                    self.clock = now;
                    if let Some(f) = fault {
                        self.abort(&mut out, format!("hardware fault while looking: {f}"), now);
                        break;
                    }
                    if now >= deadline {
                        let reason = format!(
                            "safe mode: look {request} not answered: no capture came back for {:.0} s; waiting for Earth",
                            self.params.look_timeout_s
                        );
                        self.abort(&mut out, reason, now);
                    }
                    break;
                }
                Phase::Modelling { deadline, .. } => {
                    self.clock = now;
                    if now >= deadline {
                        let reason = format!(
                            "the worksite model was not made: no capture came back for {:.0} s",
                            self.params.look_timeout_s
                        );
                        self.finish_task(&mut out, TaskEventKind::Failed { reason });
                        continue;
                    }
                    break;
                }
                Phase::Busy { until } => {
                    if until > now {
                        self.clock = now;
                        break;
                    }
                    self.clock = until;
                    self.finish_task(&mut out, TaskEventKind::Completed);
                }
                Phase::BackingOff { from, reason, forwards, deadline, on } => {
                    self.clock = now;
                    let backed = (pose.x_m - from.x_m).hypot(pose.y_m - from.y_m);
                    if fault.is_none() && backed >= self.params.back_off_m {
                        self.drive(&mut out, DriveCommand::stop(), now);
                        if let Some((phase, event)) =
                            on.and_then(|(passed, on)| self.reroute(&on, passed, pose, &reason, now))
                        {
                            out.push(Output::Event { task_index: ti, task_id: task.id.clone(), event, at: now });
                            self.phase = phase;
                            continue;
                        }
                    }
                    let why_stopped = if let Some(f) = fault {
                        Some(format!("backed off {backed:.2} m, then the chassis stopped: {f}"))
                    } else if backed >= self.params.back_off_m {
                        Some(format!("backed off {backed:.2} m"))
                    } else if now >= deadline {
                        Some(format!("backed off only {backed:.2} m by the deadline"))
                    } else {
                        None
                    };
                    if let Some(how) = why_stopped {
                        self.abort(&mut out, format!("{reason}; {how}; waiting for Earth"), now);
                        break;
                    }
                    let speed = self.params.speed_mps.min(0.1);
                    let back = DriveCommand {
                        speed_mps: if forwards { speed } else { -speed },
                        turn_rate_radps: 0.0,
                        hold_s: self.params.hold_s,
                    };
                    self.drive(&mut out, back, now);
                    break;
                }
                Phase::Driving { path: waypoints, next, reverse_until, deadline, on } => {
                    self.clock = now;
                    if let Some(f) = fault {
                        self.abort(&mut out, format!("hardware fault: {f}"), now);
                        break;
                    }
                    if let Some(reason) = self.breach(&est) {
                        self.drive(&mut out, DriveCommand::stop(), now);
                        let d = self.params.back_off_m;
                        let deadline = now
                            + MissionDuration::from_secs_f64(
                                self.params.time_margin * d / self.params.speed_mps + 60.0,
                            );
                        // Where on its route it was blocked: past the route's vertex `passed`.
                        let on = on.map(|o| (o.passed(next), o));
                        let forwards = next < reverse_until;
                        self.phase = Phase::BackingOff { from: pose, reason, forwards, deadline, on };
                        continue;
                    }
                    if next >= reverse_until {
                        self.extend_track(pose);
                    }
                    let to = waypoints[next];
                    if (to[0] - pose.x_m).hypot(to[1] - pose.y_m) <= self.params.arrive_m {
                        if next + 1 < waypoints.len() {
                            let deadline = self.leg_deadline(pose, waypoints[next + 1], now);
                            self.phase =
                                Phase::Driving { path: waypoints, next: next + 1, reverse_until, deadline, on };
                            continue;
                        }
                        self.drive(&mut out, DriveCommand::stop(), now);
                        self.finish_task(&mut out, TaskEventKind::Completed);
                        continue;
                    }
                    if now >= deadline {
                        let reason = format!("waypoint {next} ({:.2}, {:.2}) not reached in time", to[0], to[1]);
                        self.abort(&mut out, reason, now);
                        break;
                    }
                    if self.sees() {
                        let here = [pose.x_m, pose.y_m];
                        if let Some(last) = self.last_position {
                            self.budget_m -= (here[0] - last[0]).hypot(here[1] - last[1]);
                        }
                        self.last_position = Some(here);
                        if self.budget_m <= 0.0 {
                            self.drive(&mut out, DriveCommand::stop(), now);
                            let (stretch, reaches_end) = self.stretch(&waypoints, next, reverse_until, pose);
                            self.looks += 1;
                            let request = self.looks;
                            let deadline = now + MissionDuration::from_secs_f64(self.params.look_timeout_s);
                            out.push(Output::Look { request, stretch });
                            self.phase = Phase::Looking {
                                path: waypoints,
                                next,
                                reverse_until,
                                on,
                                request,
                                reaches_end,
                                deadline,
                            };
                            break;
                        }
                    }
                    let cmd = if next < reverse_until { self.steer_back(pose, to) } else { self.steer(pose, to) };
                    self.drive(&mut out, cmd, now);
                    break;
                }
            }
        }
        out
    }

    /// The stretch to look along from `pose` on `path` from vertex `next` (the vertices
    /// before `reverse_until` driven to in reverse): at most `lookahead_m` of it; and
    /// whether it runs to the path's end.
    fn stretch(&self, path: &[[f64; 2]], next: usize, reverse_until: usize, pose: Pose2) -> (Stretch, bool) {
        let mut points_m = vec![[pose.x_m, pose.y_m]];
        let mut path_index = vec![next];
        let mut left = self.params.lookahead_m;
        let mut reaches_end = true;
        for (k, &p) in path.iter().enumerate().skip(next) {
            let last = *points_m.last().expect("the stretch starts at the rover");
            let l = (p[0] - last[0]).hypot(p[1] - last[1]);
            if l >= left {
                let f = left / l;
                points_m.push([last[0] + f * (p[0] - last[0]), last[1] + f * (p[1] - last[1])]);
                path_index.push(k);
                reaches_end = false;
                break;
            }
            left -= l;
            points_m.push(p);
            path_index.push(k);
        }
        // Less than this clear and the executor must decide (detour, alternative, safe mode).
        let need_m = self.params.min_progress_m + self.params.stop_margin_m;
        // Its segments into a vertex before `reverse_until` are driven in reverse (a prefix).
        let reversed_segments = path_index[1..].iter().take_while(|&&k| k < reverse_until).count();
        let turn_in_place_rad = self.params.turn_in_place_rad;
        (Stretch { points_m, path_index, need_m, turn_in_place_rad, reversed_segments }, reaches_end)
    }

    /// The answer to a look: drive on as far as it is clear (the next look after
    /// `perceive_every_m`), or round the blockage on the local map, or along an
    /// alternative of the network from a branch point behind, or, with none of these,
    /// stop in the safe mode and wait for Earth. A failed look stops in the safe mode.
    /// Reports the look (`Perceived`) and each decision home. An answer to another
    /// look than the one pending is ignored.
    pub fn sight(&mut self, now: MissionTime, est: Estimate, sight: Sight) -> Vec<Output> {
        let mut out = Vec::new();
        let Phase::Looking { path, next, reverse_until, on, request, reaches_end, .. } = self.phase.clone() else {
            return out;
        };
        if sight.request != request || self.finished {
            return out;
        }
        let now = now.max(self.clock);
        self.clock = now;
        let pose = est.pose;
        let task = self.program.tasks[self.index].clone();
        let ti = self.index as u32;
        let seen = match sight.outcome {
            Ok(seen) => seen,
            Err(reason) => {
                self.abort(&mut out, format!("safe mode: the look failed: {reason}; waiting for Earth"), now);
                return out;
            }
        };
        let event = TaskEventKind::Perceived {
            at_m: [pose.x_m, pose.y_m],
            views: seen.views,
            clear_m: seen.clear_m,
            blocked_by: seen.blocked.as_ref().map(|b| b.by.clone()),
            compute_ms: seen.compute_ms,
            known_posts: seen.known_posts,
        };
        out.push(Output::Event { task_index: ti, task_id: task.id.clone(), event, at: now });
        self.last_position = Some([pose.x_m, pose.y_m]);
        let budget = match &seen.blocked {
            None if reaches_end => f64::INFINITY,
            _ => self.params.perceive_every_m.min(seen.clear_m - self.params.stop_margin_m),
        };
        if budget >= self.params.min_progress_m {
            self.budget_m = budget;
            let deadline = self.leg_deadline(pose, path[next], now);
            self.phase = Phase::Driving { path, next, reverse_until, deadline, on };
            return out;
        }
        let block = seen.blocked.clone().unwrap_or_else(|| crate::perception::SeenBlock {
            at_m: [pose.x_m, pose.y_m],
            along_m: seen.clear_m,
            by: "too little clear ground".into(),
        });
        let what = format!(
            "blocked at ({:.2}, {:.2}), {:.1} m ahead, by {}",
            block.at_m[0], block.at_m[1], block.along_m, block.by
        );
        if let Some(d) = seen.detour {
            let (stretch, _) = self.stretch(&path, next, reverse_until, pose);
            let resume = stretch.path_index.get(d.rejoin_segment + 1).copied().unwrap_or(path.len());
            let mut new_path: Vec<[f64; 2]> = d.points_m.clone();
            let n = new_path.len();
            new_path.extend(path[resume.min(path.len())..].iter().copied());
            let on = on.map(|o| OnRoute { shift: resume as isize - n as isize + o.shift, floor: o.passed(next), ..o });
            let event = TaskEventKind::Detoured {
                at_m: [pose.x_m, pose.y_m],
                blocked_at_m: block.at_m,
                by: block.by.clone(),
                rejoin_m: *d.points_m.last().expect("a detour ends on the route"),
                length_m: d.length_m,
            };
            out.push(Output::Event { task_index: ti, task_id: task.id.clone(), event, at: now });
            self.budget_m = self.params.perceive_every_m.min(d.length_m);
            let deadline = self.leg_deadline(pose, new_path[0], now);
            // The detour is planned forwards from the rover's heading (its turns checked).
            self.phase = Phase::Driving { path: new_path.into(), next: 0, reverse_until: 0, deadline, on };
            return out;
        }
        if let Some(o) = &on {
            let passed = o.passed(next);
            if let Some((phase, event)) = self.reroute(o, passed, pose, &format!("seen: {what}"), now) {
                out.push(Output::Event { task_index: ti, task_id: task.id.clone(), event, at: now });
                self.budget_m = 0.0;
                self.phase = phase;
                return out;
            }
        }
        self.abort(
            &mut out,
            format!("safe mode: {what}; no way round on the local map and no alternative left; waiting for Earth"),
            now,
        );
        out
    }

    /// An event of the current task (the rover's own report, e.g. where it localised
    /// itself at a stop), or of the program when it has finished.
    pub fn report(&self, event: TaskEventKind, now: MissionTime) -> Output {
        let index = self.index.min(self.program.tasks.len());
        let task_id = self.program.tasks.get(index).map(|t| t.id.clone()).unwrap_or_default();
        Output::Event { task_index: index as u32, task_id, event, at: now }
    }

    /// One capture of look or worksite model `request` came back and was fused: the
    /// request's watchdog ([`DriveParams::look_timeout_s`]) starts again from `now`.
    /// A capture of another request (an old one) changes nothing.
    pub fn captured(&mut self, request: u64, now: MissionTime) {
        if self.finished {
            return;
        }
        let renewed = now + MissionDuration::from_secs_f64(self.params.look_timeout_s);
        match &mut self.phase {
            Phase::Looking { request: r, deadline, .. } | Phase::Modelling { request: r, deadline }
                if *r == request =>
            {
                *deadline = (*deadline).max(renewed);
            }
            _ => {}
        }
    }

    /// The answer to a worksite request ([`Output::ModelWorksite`]): the product is held
    /// on board and the task completes, or the task fails with the reason (the program
    /// goes on: a missing model endangers nothing).
    pub fn modelled(&mut self, now: MissionTime, answer: Modelled) -> Vec<Output> {
        let mut out = Vec::new();
        let Phase::Modelling { request, .. } = self.phase else { return out };
        if answer.request != request || self.finished {
            return out;
        }
        self.clock = now.max(self.clock);
        match answer.outcome {
            Ok(model) => {
                let event = TaskEventKind::Modelled {
                    product: model.product.clone(),
                    captures: model.captures,
                    known_fraction: model.known_fraction,
                    files: model.files.len() as u32,
                    bytes: model.files.iter().map(|f| f.bytes.len() as u64).sum(),
                    compute_ms: model.compute_ms,
                };
                let task_id = self.program.tasks[self.index].id.clone();
                out.push(Output::Event { task_index: self.index as u32, task_id, event, at: self.clock });
                self.products.insert(model.product, model.files);
                self.finish_task(&mut out, TaskEventKind::Completed);
            }
            Err(reason) => {
                self.finish_task(&mut out, TaskEventKind::Failed { reason: format!("worksite model: {reason}") })
            }
        }
        out
    }

    /// Stops the rover, fails the current task and ends the program there.
    fn abort(&mut self, out: &mut Vec<Output>, reason: String, now: MissionTime) {
        self.drive(out, DriveCommand::stop(), now);
        self.fault = Some(reason.clone());
        self.finish_task(out, TaskEventKind::Failed { reason });
    }

    fn finish_task(&mut self, out: &mut Vec<Output>, event: TaskEventKind) {
        let task = &self.program.tasks[self.index];
        if matches!(event, TaskEventKind::Failed { .. }) {
            self.failed += 1;
        } else {
            self.completed += 1;
        }
        out.push(Output::Event { task_index: self.index as u32, task_id: task.id.clone(), event, at: self.clock });
        self.index += 1;
        self.phase = Phase::Pending;
        if self.index == self.program.tasks.len() || self.fault.is_some() {
            self.finished = true;
            out.push(Output::Event {
                task_index: self.index as u32,
                task_id: String::new(),
                event: TaskEventKind::ProgramCompleted { completed: self.completed, failed: self.failed },
                at: self.clock,
            });
        }
    }
}

/// Index of the vertex of `path` nearest the pose (the first of equals).
fn nearest_vertex(path: &[[f64; 2]], pose: Pose2) -> usize {
    let d2 = |p: &[f64; 2]| (p[0] - pose.x_m).powi(2) + (p[1] - pose.y_m).powi(2);
    let mut best = 0;
    for (i, p) in path.iter().enumerate() {
        if d2(p) < d2(&path[best]) {
            best = i;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::navigation::DeadReckoning;
    use vap_protocol::hardware::{BodyAlong, BodySide, ImuReading};

    fn program() -> Teleprogram {
        Teleprogram {
            id: "p".into(),
            tasks: vec![
                Task { id: "m".into(), action: TaskAction::MoveTo { waypoints: vec![[3.0, 4.0], [3.0, 10.0]] } },
                Task { id: "e".into(), action: TaskAction::Experiment { name: "x".into(), duration_s: 100.0 } },
                Task { id: "s".into(), action: TaskAction::Transmit { product: "x".into(), bytes: 10_000 } },
            ],
            network: None,
            map: None,
        }
    }

    fn t(s: f64) -> MissionTime {
        MissionTime::from_secs_f64(s)
    }

    /// A flat-ground chassis for the executor's own tests (the real one, on the
    /// simulated terrain, is orbiter-sim's, and drives this executor in its tests):
    /// it follows the last command exactly, stops when the command's hold runs out,
    /// and reports wheel distance and a level IMU as the real sensors do.
    struct FlatChassis {
        truth: Pose2,
        wheel_m: f64,
        cmd: DriveCommand,
        cmd_at: f64,
        fault_at_x: Option<f64>,
        fault: Option<HardwareFault>,
        /// Where `x0 <= x <= x1` and `|y| <= half_width` the ground pitches the nose
        /// up by this many radians: (x0, x1, half_width, pitch).
        ramp: Option<(f64, f64, f64, f64)>,
        /// The largest |yaw| the rover has had, radians (an about-turn shows in it).
        max_abs_yaw_rad: f64,
    }

    impl FlatChassis {
        fn step(&mut self, t: f64, dt: f64) -> ImuReading {
            let live = t - self.cmd_at <= self.cmd.hold_s;
            let (v, w) =
                if live && self.fault.is_none() { (self.cmd.speed_mps, self.cmd.turn_rate_radps) } else { (0.0, 0.0) };
            let mid = self.truth.yaw_rad + 0.5 * w * dt;
            let next_x = self.truth.x_m + v * dt * mid.cos();
            if self.fault_at_x.is_some_and(|fx| next_x >= fx) {
                self.fault = Some(HardwareFault::BellyContact {
                    along: BodyAlong::Front,
                    side: BodySide::Centre,
                    commanded_speed_mps: v,
                    commanded_turn_rate_radps: w,
                });
                return ImuReading { gyro_radps: [0.0; 3], accel_mps2: [0.0, 0.0, 3.711] };
            }
            self.truth.x_m = next_x;
            self.truth.y_m += v * dt * mid.sin();
            self.truth.yaw_rad += w * dt;
            self.max_abs_yaw_rad = self.max_abs_yaw_rad.max(wrap_pi(self.truth.yaw_rad).abs());
            // Signed, as the real odometry: backwards counts down.
            self.wheel_m += v * dt;
            let (x, y) = (self.truth.x_m, self.truth.y_m);
            let on_ramp = |&(x0, x1, w, _): &(f64, f64, f64, f64)| (x0..=x1).contains(&x) && y.abs() <= w;
            let pitch = self.ramp.filter(on_ramp).map_or(0.0, |r| r.3);
            ImuReading { gyro_radps: [0.0, 0.0, w], accel_mps2: [3.711 * pitch.sin(), 0.0, 3.711 * pitch.cos()] }
        }
    }

    /// Runs the executor against the chassis with sensor readings every `period` s until `end`.
    fn run(ex: &mut Executor, chassis: &mut FlatChassis, period: f64, end: f64) -> Vec<Output> {
        let mut dr = DeadReckoning::new(chassis.truth);
        let mut all = Vec::new();
        let mut now = 0.0;
        dr.update(period, chassis.wheel_m, &ImuReading { gyro_radps: [0.0; 3], accel_mps2: [0.0, 0.0, 3.711] });
        while now < end {
            for o in ex.advance(t(now), dr.estimate(), chassis.fault.as_ref()) {
                if let Output::Drive(c) = o {
                    chassis.cmd = c;
                    chassis.cmd_at = now;
                }
                all.push(o);
            }
            let imu = chassis.step(now, period);
            now += period;
            dr.update(period, chassis.wheel_m, &imu);
        }
        all
    }

    /// Bytes of the files sent by the transmits in `out`.
    fn sent_bytes(out: &[Output]) -> usize {
        out.iter()
            .map(|o| match o {
                Output::Transmit { files, .. } => files.iter().map(|f| f.bytes.len()).sum(),
                _ => 0,
            })
            .sum()
    }

    fn events(out: &[Output]) -> Vec<String> {
        out.iter()
            .filter_map(|o| match o {
                Output::Event { event, task_id, .. } => Some(format!("{task_id}:{event:?}")),
                Output::Transmit { product, .. } => Some(format!("tx:{product}")),
                Output::Look { request, .. } => Some(format!("look:{request}")),
                Output::ModelWorksite { request, .. } => Some(format!("model:{request}")),
                Output::Drive(_) => None,
            })
            .collect()
    }

    fn chassis() -> FlatChassis {
        FlatChassis {
            truth: Pose2::default(),
            wheel_m: 0.0,
            cmd: DriveCommand::stop(),
            cmd_at: 0.0,
            fault_at_x: None,
            fault: None,
            ramp: None,
            max_abs_yaw_rad: 0.0,
        }
    }

    fn rerouting_program(alternatives: &[&str]) -> Teleprogram {
        use vap_protocol::route::{Route, RouteNetwork};
        let route = |id: &str, pts: &[[i32; 2]]| Route { id: id.into(), points_cm: pts.to_vec() };
        Teleprogram {
            id: "re".into(),
            map: None,
            tasks: vec![Task {
                id: "go".into(),
                action: TaskAction::FollowRoute {
                    route: "r0".into(),
                    alternatives: alternatives.iter().map(|a| a.to_string()).collect(),
                },
            }],
            network: Some(RouteNetwork {
                routes: vec![
                    route("r0", &[[0, 0], [400, 0], [800, 0]]),
                    // Shares r0's first stretch: no way round the block.
                    route("r2", &[[0, 0], [400, 0], [600, -300], [800, 0]]),
                    route("r1", &[[0, 0], [400, 300], [800, 0]]),
                ],
                branch_points: vec![],
            }),
        }
    }

    #[test]
    fn a_blocked_route_is_left_for_an_alternative_at_the_branch_point_behind() {
        // Too steep on r0's first stretch (x 3-5 m, |y| < 1 m); r2 takes the same
        // stretch, r1 goes round it from the start.
        let program = rerouting_program(&["r2", "r1"]);
        program.validate().unwrap();
        let mut ex = Executor::new(program, DriveParams::at_speed(0.2), t(0.0));
        let mut c = FlatChassis { ramp: Some((3.0, 5.0, 1.0, 25f64.to_radians())), ..chassis() };
        let out = run(&mut ex, &mut c, 0.5, 600.0);
        let ev = events(&out);
        assert_eq!(ev.len(), 4, "{ev:?}");
        assert!(ev[1].starts_with("go:Rerouted { from_route: \"r0\", to_route: \"r1\", via_m: [0.0, 0.0]"), "{ev:?}");
        assert!(ev[1].contains("safe mode: pitch 25.0 deg"), "the reason it left r0: {ev:?}");
        assert_eq!(ev[2], "go:Completed");
        assert_eq!(ev[3], ":ProgramCompleted { completed: 1, failed: 0 }");
        assert!((c.truth.x_m - 8.0).abs() < 0.15 && c.truth.y_m.abs() < 0.15, "{:?}", c.truth);
    }

    #[test]
    fn with_no_alternative_round_the_block_the_rover_waits_in_safe_mode() {
        let mut ex = Executor::new(rerouting_program(&["r2"]), DriveParams::at_speed(0.2), t(0.0));
        let mut c = FlatChassis { ramp: Some((3.0, 5.0, 1.0, 25f64.to_radians())), ..chassis() };
        let ev = events(&run(&mut ex, &mut c, 0.5, 600.0));
        assert_eq!(ev.len(), 3, "{ev:?}");
        assert!(ev[1].starts_with("go:Failed") && ev[1].contains("backed off"), "{ev:?}");
        assert_eq!(ex.state(), RoverState::Fault);
    }

    #[test]
    fn a_tilt_beyond_the_limit_stops_backs_off_and_waits_in_safe_mode() {
        // Ground pitching 25 degrees beyond x = 3 m on the way to (6, 0): the wheel
        // distance still counts on the horizontal by the flat chassis, so the pitch is
        // what the accelerometer says.
        let program = Teleprogram {
            id: "steep".into(),
            tasks: vec![
                Task { id: "m".into(), action: TaskAction::MoveTo { waypoints: vec![[6.0, 0.0]] } },
                Task { id: "w".into(), action: TaskAction::Wait { duration_s: 10.0 } },
            ],
            network: None,
            map: None,
        };
        let mut ex = Executor::new(program, DriveParams::at_speed(0.1), t(0.0));
        let mut c = FlatChassis { ramp: Some((3.0, 100.0, 100.0, 25f64.to_radians())), ..chassis() };
        let out = run(&mut ex, &mut c, 0.5, 300.0);
        let ev = events(&out);
        assert_eq!(ev.len(), 3, "{ev:?}");
        assert!(
            ev[1].starts_with("m:Failed") && ev[1].contains("safe mode: pitch 25.0 deg beyond the 22.0 deg"),
            "{ev:?}"
        );
        assert!(ev[1].contains("backed off 1.0") && ev[1].contains("waiting for Earth"), "{ev:?}");
        assert_eq!(ev[2], ":ProgramCompleted { completed: 0, failed: 1 }");
        assert_eq!(ex.state(), RoverState::Fault);
        // It went back: a metre short of where the ground tilted (within a sensor period).
        assert!((c.truth.x_m - 2.0).abs() < 0.15, "{:?}", c.truth);
        assert!(out.iter().any(|o| matches!(o, Output::Drive(d) if d.speed_mps < 0.0)), "it reversed");
        assert_eq!(ex.last_drive().map(|d| d.speed_mps), Some(0.0), "and stopped");
    }

    #[test]
    fn follows_the_named_route_of_the_network_from_its_nearest_vertex() {
        use vap_protocol::route::{Route, RouteNetwork};
        let route = |id: &str, pts: &[[i32; 2]]| Route { id: id.into(), points_cm: pts.to_vec() };
        let program = Teleprogram {
            id: "r".into(),
            map: None,
            tasks: vec![Task {
                id: "go".into(),
                action: TaskAction::FollowRoute { route: "r1".into(), alternatives: vec!["r0".into()] },
            }],
            network: Some(RouteNetwork {
                routes: vec![
                    route("r0", &[[0, 0], [400, 0], [400, 400]]),
                    // The rover starts nearest r1's second vertex, 5 cm away.
                    route("r1", &[[-300, 0], [0, 5], [0, 400], [400, 400]]),
                ],
                branch_points: vec![],
            }),
        };
        program.validate().unwrap();
        let mut ex = Executor::new(program, DriveParams::at_speed(0.5), t(0.0));
        assert_eq!(ex.state(), RoverState::Moving);
        let mut c = chassis();
        let out = run(&mut ex, &mut c, 0.1, 200.0);
        assert_eq!(events(&out), ["go:Started", "go:Completed", ":ProgramCompleted { completed: 1, failed: 0 }"]);
        assert!((c.truth.x_m - 4.0).abs() < 0.1 && (c.truth.y_m - 4.0).abs() < 0.1, "{:?}", c.truth);
        // 8 m at 0.5 m/s and two quarter turns at 0.25 rad/s: about 29 s. Going back
        // to r1's first vertex first would add two half turns and 6 m (over 40 s).
        let done = out.iter().find_map(|o| match o {
            Output::Event { event: TaskEventKind::Completed, at, .. } => Some(at.as_secs_f64()),
            _ => None,
        });
        assert!(done.is_some_and(|s| s < 40.0), "{done:?}");
    }

    #[test]
    fn drives_through_the_waypoints_then_runs_the_experiment_then_transmits() {
        let mut ex = Executor::new(program(), DriveParams::at_speed(0.5), t(0.0));
        let mut c = chassis();
        let out = run(&mut ex, &mut c, 0.1, 400.0);
        assert_eq!(
            events(&out),
            [
                "m:Started",
                "m:Completed",
                "e:Started",
                "e:Completed",
                "s:Started",
                "tx:x",
                &format!("s:Transmitted {{ product: \"x\", files: 1, bytes: {}, withheld: [] }}", sent_bytes(&out)),
                "s:Completed",
                ":ProgramCompleted { completed: 3, failed: 0 }"
            ]
        );
        // What went home is the experiment's record: what, when, where.
        let Some(Output::Transmit { files, .. }) = out.iter().find(|o| matches!(o, Output::Transmit { .. })) else {
            panic!("a transmit")
        };
        assert_eq!((files[0].file_name.as_str(), files[0].media_type.as_str()), ("x.json", "application/json"));
        let record: serde_json::Value = serde_json::from_slice(&files[0].bytes).unwrap();
        assert_eq!(record["experiment"], "x");
        assert_eq!(f64::round(record["ended_s"].as_f64().unwrap() - record["started_s"].as_f64().unwrap()), 100.0);
        assert!((record["estimate"]["y_m"].as_f64().unwrap() - 10.0).abs() < 0.2, "{record}");
        assert!((c.truth.x_m - 3.0).abs() < 0.1 && (c.truth.y_m - 10.0).abs() < 0.1, "{:?}", c.truth);
        assert!(ex.finished() && ex.state() == RoverState::Idle && ex.next_deadline().is_none());
        // The move took about its length at the cruise speed (11 m at 0.5 m/s), plus turns and the slow last metre.
        let done = out
            .iter()
            .find_map(|o| match o {
                Output::Event { task_id, event: TaskEventKind::Completed, at, .. } if task_id == "m" => Some(*at),
                _ => None,
            })
            .unwrap();
        assert!(done > t(22.0) && done < t(40.0), "{done}");
        // The last command stops the rover, and the chassis is still.
        assert_eq!(ex.last_drive(), Some(DriveCommand::stop()));
    }

    #[test]
    fn commands_are_sent_when_they_change_or_to_refresh_the_hold() {
        let mut ex = Executor::new(
            Teleprogram {
                id: "s".into(),
                tasks: vec![Task { id: "m".into(), action: TaskAction::MoveTo { waypoints: vec![[20.0, 0.0]] } }],
                network: None,
                map: None,
            },
            DriveParams::at_speed(0.5),
            t(0.0),
        );
        let out = run(&mut ex, &mut chassis(), 0.1, 30.0);
        let drives: Vec<_> = out.iter().filter(|o| matches!(o, Output::Drive(_))).collect();
        // About 20 s of straight driving, refreshed every 2 s, then a slow-down and a stop:
        // far fewer commands than the 200 sensor readings.
        assert!(drives.len() >= 10 && drives.len() < 60, "{}", drives.len());
        // Each hold outlasts the refresh period, but on the last metres, where the
        // command lapses at the waypoint (speed = distance per second: one second).
        for d in &drives {
            let Output::Drive(c) = d else { unreachable!() };
            assert!(c.hold_s >= 2.0 * 2.0 || (c.speed_mps <= 1.0 && c.hold_s >= 1.0 - 1e-9), "{c:?}");
        }
    }

    #[test]
    fn a_fault_stops_the_rover_fails_the_move_and_ends_the_program() {
        let mut ex = Executor::new(program(), DriveParams::at_speed(0.5), t(0.0));
        let mut c = chassis();
        c.truth.yaw_rad = 4f64.atan2(3.0); // facing the first waypoint
        c.fault_at_x = Some(1.0);
        let out = run(&mut ex, &mut c, 0.1, 400.0);
        let ev = events(&out);
        assert_eq!(ev.len(), 3, "{ev:?}");
        assert_eq!(ev[0], "m:Started");
        assert!(
            ev[1].starts_with("m:Failed")
                && ev[1].contains("hardware fault: belly contact at the front centre of the body pan")
                && ev[1].contains("commanded 0.50 m/s"),
            "{}",
            ev[1]
        );
        assert_eq!(ev[2], ":ProgramCompleted { completed: 0, failed: 1 }");
        assert_eq!(ex.state(), RoverState::Fault);
        assert!(ex.fault().unwrap().contains("belly contact"));
        assert_eq!(ex.last_drive(), Some(DriveCommand::stop()));
        assert!(c.truth.x_m < 1.0);
    }

    #[test]
    fn a_move_that_makes_no_progress_fails_at_its_deadline() {
        let program = Teleprogram {
            id: "stuck".into(),
            tasks: vec![Task { id: "m".into(), action: TaskAction::MoveTo { waypoints: vec![[5.0, 0.0]] } }],
            network: None,
            map: None,
        };
        let mut ex = Executor::new(program, DriveParams::at_speed(0.5), t(0.0));
        // No sensor updates: the pose never changes, as if the wheels spun in place.
        let mut failed_at = None;
        let mut s = 0.0;
        while s < 1000.0 && failed_at.is_none() {
            for o in ex.advance(t(s), Estimate::default(), None) {
                if let Output::Event { event: TaskEventKind::Failed { reason }, at, .. } = o {
                    assert!(reason.contains("not reached in time"), "{reason}");
                    failed_at = Some(at);
                }
            }
            s += 1.0;
        }
        // 3 x (10 s + pi / 0.25 s) + 60 s.
        let at = failed_at.expect("the move failed").as_secs_f64();
        assert!((at - (3.0 * (10.0 + std::f64::consts::PI / 0.25) + 60.0)).abs() <= 1.0, "{at}");
        assert_eq!(ex.state(), RoverState::Fault);
    }

    #[test]
    fn steering_turns_in_place_first_then_drives_arcs() {
        let ex = Executor::new(program(), DriveParams::at_speed(0.2), t(0.0));
        let behind = ex.steer(Pose2::default(), [-5.0, 0.1]);
        assert_eq!(behind.speed_mps, 0.0);
        assert!(behind.turn_rate_radps.abs() == 0.25);
        let ahead_left = ex.steer(Pose2::default(), [5.0, 0.5]);
        assert!(ahead_left.speed_mps > 0.19 && ahead_left.turn_rate_radps > 0.0);
        let close = ex.steer(Pose2::default(), [0.3, 0.0]);
        assert!((close.speed_mps - 0.2).abs() < 1e-12);
        let closer = ex.steer(Pose2::default(), [0.05, 0.0]);
        assert!((closer.speed_mps - 0.05).abs() < 1e-12, "slows down on the last metre");
        // Each command lapses where it is done: at the waypoint, at the heading.
        assert_eq!(ahead_left.hold_s, 10.0, "far off: the chassis' usual hold");
        assert!((close.hold_s - 0.3 / 0.2).abs() < 1e-12, "{close:?}");
        assert!((closer.hold_s - 1.0).abs() < 1e-12, "{closer:?}");
        let left = ex.steer(Pose2::default(), [0.0, 5.0]);
        assert!((left.hold_s - std::f64::consts::FRAC_PI_2 / 0.25).abs() < 1e-12, "a quarter turn: {left:?}");
    }

    /// As [`run`], with eyes: each look is answered at once by `eyes` (the stretch to
    /// its answer), as the rover's perception would after its captures.
    fn run_seeing(
        ex: &mut Executor,
        chassis: &mut FlatChassis,
        end: f64,
        mut eyes: impl FnMut(&Stretch) -> Result<crate::perception::Seen, String>,
    ) -> (Vec<Output>, f64) {
        let period = 0.5;
        let mut dr = DeadReckoning::new(chassis.truth);
        let (mut all, mut closest) = (Vec::new(), f64::INFINITY);
        let mut now = 0.0;
        dr.update(period, chassis.wheel_m, &ImuReading { gyro_radps: [0.0; 3], accel_mps2: [0.0, 0.0, 3.711] });
        let mut answer = None;
        while now < end && !ex.finished() {
            let mut out = match answer.take() {
                Some(s) => ex.sight(t(now), dr.estimate(), s),
                None => Vec::new(),
            };
            out.extend(ex.advance(t(now), dr.estimate(), chassis.fault.as_ref()));
            for o in out {
                match &o {
                    Output::Drive(c) => {
                        chassis.cmd = *c;
                        chassis.cmd_at = now;
                    }
                    Output::Look { request, stretch } => {
                        answer = Some(Sight { request: *request, outcome: eyes(stretch) });
                    }
                    _ => {}
                }
                all.push(o);
            }
            let imu = chassis.step(now, period);
            now += period;
            dr.update(period, chassis.wheel_m, &imu);
            closest = closest.min((chassis.truth.x_m - 5.0).hypot(chassis.truth.y_m));
        }
        (all, closest)
    }

    /// Eyes on flat ground with one rock at (5, 0): blocked where the stretch comes within
    /// `reach` of it; the detour `detour` (if any) offered when the rover cannot drive on.
    fn rock_eyes(
        reach: f64,
        detour: Option<Vec<[f64; 2]>>,
    ) -> impl FnMut(&Stretch) -> Result<crate::perception::Seen, String> {
        move |s: &Stretch| {
            let length_m = s.length_m();
            let mut along = 0.0;
            let mut blocked = None;
            'walk: for seg in s.points_m.windows(2) {
                let l = (seg[1][0] - seg[0][0]).hypot(seg[1][1] - seg[0][1]);
                for k in 0..=100 {
                    let f = k as f64 / 100.0;
                    let p = [seg[0][0] + f * (seg[1][0] - seg[0][0]), seg[0][1] + f * (seg[1][1] - seg[0][1])];
                    if (p[0] - 5.0).hypot(p[1]) < reach {
                        blocked =
                            Some(crate::perception::SeenBlock { at_m: p, along_m: along + f * l, by: "a rock".into() });
                        break 'walk;
                    }
                }
                along += l;
            }
            let clear_m = blocked.as_ref().map_or(length_m, |b| b.along_m);
            let detour = match (&blocked, &detour) {
                (Some(_), Some(points_m)) if clear_m < s.need_m => {
                    let mut length_m = 0.0;
                    let mut last = s.points_m[0];
                    for p in points_m {
                        length_m += (p[0] - last[0]).hypot(p[1] - last[1]);
                        last = *p;
                    }
                    // It rejoins the straight route on the stretch's last segment.
                    let rejoin_segment = s.points_m.len() - 2;
                    Some(vap_mapping::detour::Detour {
                        points_m: points_m.clone(),
                        length_m,
                        rejoin_along_m: 0.0,
                        rejoin_segment,
                    })
                }
                _ => None,
            };
            Ok(crate::perception::Seen {
                clear_m,
                length_m,
                blocked,
                detour,
                views: 1,
                known_posts: 100,
                compute_ms: 5.0,
                fix: crate::perception::FixAttempt::NoMap,
                odometry: crate::perception::FixAttempt::NoMap,
            })
        }
    }

    fn straight(id: &str) -> Teleprogram {
        Teleprogram {
            id: id.into(),
            tasks: vec![Task { id: "m".into(), action: TaskAction::MoveTo { waypoints: vec![[10.0, 0.0]] } }],
            network: None,
            map: None,
        }
    }

    #[test]
    fn a_seeing_rover_looks_every_stretch_and_drives_only_what_it_saw_clear() {
        let mut ex = Executor::new(straight("p"), DriveParams::at_speed(0.1).looking_every(2.0), t(0.0));
        let mut c = chassis();
        let mut looks = Vec::new();
        let (out, _) = run_seeing(&mut ex, &mut c, 2000.0, |s| {
            looks.push(s.points_m[0]);
            rock_eyes(0.0, None)(s)
        });
        assert!(ex.finished() && ex.fault().is_none(), "{:?}", events(&out));
        assert!((c.truth.x_m - 10.0).abs() < 0.15, "{:?}", c.truth);
        // A look at the start, then one about every 2 m until the stretch reaches the end.
        assert!((4..=6).contains(&looks.len()), "{looks:?}");
        assert_eq!(looks[0], [0.0, 0.0]);
        for w in looks.windows(2) {
            let d = (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]);
            assert!(d > 1.5 && d < 2.2, "{d} m between looks: {looks:?}");
        }
        let perceived =
            out.iter().filter(|o| matches!(o, Output::Event { event: TaskEventKind::Perceived { .. }, .. })).count();
        assert_eq!(perceived, looks.len());
    }

    #[test]
    fn a_rock_seen_ahead_is_passed_on_the_detour_and_the_route_rejoined() {
        let mut ex = Executor::new(straight("p"), DriveParams::at_speed(0.1).looking_every(2.0), t(0.0));
        let mut c = chassis();
        let detour = vec![[4.0, 1.5], [6.0, 1.5], [7.0, 0.0]];
        let (out, closest) = run_seeing(&mut ex, &mut c, 4000.0, rock_eyes(1.2, Some(detour)));
        let ev = events(&out);
        assert!(ex.finished() && ex.fault().is_none(), "{ev:?}");
        assert!(ev.iter().any(|e| e.contains("Detoured") && e.contains("a rock")), "{ev:?}");
        assert!(closest > 1.2, "the rover came within {closest:.2} m of the rock");
        assert!((c.truth.x_m - 10.0).hypot(c.truth.y_m) < 0.15, "{:?}", c.truth);
    }

    #[test]
    fn a_re_route_after_a_detour_backs_along_the_detour_and_not_the_route_through_the_rock() {
        // r0 east from (0, 0) to (8, 0): the rock at (5, 0) is rounded by a detour; a
        // step at (7.5, -0.3) beside r0, with no way round, sends it back to r1 at (0, 0).
        let mut ex = Executor::new(rerouting_program(&["r1"]), DriveParams::at_speed(0.2).looking_every(2.0), t(0.0));
        let mut c = chassis();
        let mut rock = rock_eyes(1.2, Some(vec![[4.0, 1.5], [6.0, 1.5], [7.0, 0.0]]));
        let mut stretches = Vec::new();
        let eyes = |s: &Stretch| {
            stretches.push(s.clone());
            let mut seen = rock(s)?;
            let mut along = 0.0;
            for seg in s.points_m.windows(2) {
                let l = (seg[1][0] - seg[0][0]).hypot(seg[1][1] - seg[0][1]);
                for k in 0..=100 {
                    let p = [
                        seg[0][0] + k as f64 / 100.0 * (seg[1][0] - seg[0][0]),
                        seg[0][1] + k as f64 / 100.0 * (seg[1][1] - seg[0][1]),
                    ];
                    let a = along + k as f64 / 100.0 * l;
                    if (p[0] - 7.5).hypot(p[1] + 0.3) < 0.4 && a < seen.clear_m {
                        seen.clear_m = a;
                        seen.blocked = Some(crate::perception::SeenBlock { at_m: p, along_m: a, by: "a step".into() });
                        seen.detour = None;
                    }
                }
                along += l;
            }
            Ok(seen)
        };
        let (out, closest) = run_seeing(&mut ex, &mut c, 8000.0, eyes);
        let ev = events(&out);
        assert!(ev.iter().any(|e| e.contains("Detoured")), "{ev:?}");
        assert!(ev.iter().any(|e| e.contains("Rerouted") && e.contains("to_route: \"r1\"")), "{ev:?}");
        assert!(ex.fault().is_none(), "{ev:?}");
        assert!((c.truth.x_m - 8.0).hypot(c.truth.y_m) < 0.2, "{:?}", c.truth);
        // Never within the rock's reach: the way back went round it as the detour did.
        assert!(closest > 1.2, "the rover came within {closest:.2} m of the rock");
        let back = stretches.iter().find(|s| s.reversed_segments > 0).expect("a look along the way back");
        assert!(back.points_m.iter().any(|p| p[1] > 1.0), "backing along the detour: {back:?}");
    }

    #[test]
    fn a_block_with_no_way_round_and_no_alternative_stops_in_the_safe_mode_short_of_it() {
        let mut ex = Executor::new(straight("p"), DriveParams::at_speed(0.1).looking_every(2.0), t(0.0));
        let mut c = chassis();
        let (out, closest) = run_seeing(&mut ex, &mut c, 4000.0, rock_eyes(1.2, None));
        let reason = ex.fault().expect("stopped").to_string();
        assert!(
            reason.contains("safe mode") && reason.contains("no way round") && reason.contains("a rock"),
            "{reason}"
        );
        assert!(closest > 1.2 + 0.4, "stopped {closest:.2} m from the rock");
        assert_eq!(ex.state(), RoverState::Fault);
        assert_eq!(ex.last_drive(), Some(DriveCommand::stop()));
        assert!(events(&out).iter().any(|e| e.contains("Failed")));
    }

    #[test]
    fn a_route_seen_blocked_is_left_for_an_alternative_at_a_branch_point() {
        let mut ex =
            Executor::new(rerouting_program(&["r2", "r1"]), DriveParams::at_speed(0.2).looking_every(2.0), t(0.0));
        let mut c = chassis();
        let mut stretches = Vec::new();
        let mut eyes = rock_eyes(1.2, None);
        let (out, _) = run_seeing(&mut ex, &mut c, 6000.0, |s: &Stretch| {
            stretches.push(s.clone());
            eyes(s)
        });
        let ev = events(&out);
        // r2 shares the blocked stretch; r1 leaves r0 at its start.
        assert!(
            ev.iter().any(|e| e.contains("Rerouted") && e.contains("to_route: \"r1\"") && e.contains("seen")),
            "{ev:?}"
        );
        assert!(ex.fault().is_none(), "{ev:?}");
        assert!((c.truth.x_m - 8.0).hypot(c.truth.y_m) < 0.2, "{:?}", c.truth);
        // It backed to the branch point along its track, looking along the way back
        // as driven in reverse, and never turned about: its heading stayed within the
        // 37 deg of r1's first leg (and r1's last leg, 37 deg the other way).
        let back = stretches.iter().find(|s| s.reversed_segments > 0).expect("a look along the way back");
        // Along its track (a point every 0.25-0.3 m) to the branch point, then r1.
        let n = back.reversed_segments;
        assert!(n > 1 && back.points_m[n] == [0.0, 0.0], "{back:?}");
        assert!(back.points_m[..n].iter().all(|p| p[1].abs() < 1e-6), "{back:?}");
        assert!(out.iter().any(|o| matches!(o, Output::Drive(d) if d.speed_mps < 0.0)), "it backed");
        assert!(c.max_abs_yaw_rad < 40f64.to_radians(), "turned to {:.0} deg", c.max_abs_yaw_rad.to_degrees());
    }

    #[test]
    fn a_look_not_answered_or_failed_stops_the_rover_and_a_stale_answer_is_ignored() {
        let params = DriveParams::at_speed(0.1).looking_every(2.0);
        // Never answered: the look times out into the safe mode.
        let mut ex = Executor::new(straight("p"), params, t(0.0));
        let out = ex.advance(t(0.0), Estimate::default(), None);
        assert!(out.iter().any(|o| matches!(o, Output::Look { request: 1, .. })), "{out:?}");
        assert!(
            ex.advance(t(100.0), Estimate::default(), None).iter().all(|o| !matches!(o, Output::Drive(d) if d.moves()))
        );
        assert_eq!(ex.state(), RoverState::Moving);
        ex.advance(t(params.look_timeout_s + 1.0), Estimate::default(), None);
        assert!(ex.fault().unwrap().contains("look 1 not answered"), "{:?}", ex.fault());
        // Answered with a failure: the safe mode, with the reason.
        let mut ex = Executor::new(straight("p"), params, t(0.0));
        ex.advance(t(0.0), Estimate::default(), None);
        let stale = ex.sight(t(1.0), Estimate::default(), Sight { request: 7, outcome: Err("old".into()) });
        assert!(stale.is_empty() && ex.fault().is_none());
        ex.sight(t(2.0), Estimate::default(), Sight { request: 1, outcome: Err("camera 2 image is 10x10 px".into()) });
        assert!(ex.fault().unwrap().contains("the look failed: camera 2 image is 10x10 px"), "{:?}", ex.fault());
        // A blind executor never looks.
        let mut blind = Executor::new(straight("p"), DriveParams::at_speed(0.1), t(0.0));
        assert!(blind.advance(t(0.0), Estimate::default(), None).iter().all(|o| !matches!(o, Output::Look { .. })));
    }

    #[test]
    fn each_capture_that_comes_back_renews_the_watchdog_and_only_a_stall_fails() {
        let est = Estimate::default();
        let timeout_s = DriveParams::at_speed(0.1).look_timeout_s;
        // A worksite model whose captures come back one every 0.6 timeout: three of
        // them run past one timeout in all, and the task is still waiting.
        let mut ex = Executor::new(worksite_program(1000), DriveParams::at_speed(0.1), t(0.0));
        ex.advance(t(0.0), est, None);
        for k in 1..=3 {
            let at = 0.6 * timeout_s * k as f64;
            ex.captured(1, t(at));
            assert!(ex.advance(t(at), est, None).is_empty(), "capture {k}: still modelling");
        }
        assert_eq!(ex.state(), RoverState::Modelling);
        // A capture of another request renews nothing.
        ex.captured(9, t(2.5 * timeout_s));
        assert!(ex.advance(t(1.8 * timeout_s + timeout_s - 1.0), est, None).is_empty(), "just inside the watchdog");
        let ev = events(&ex.advance(t(1.8 * timeout_s + timeout_s + 1.0), est, None));
        assert!(
            ev[0].starts_with("model:Failed") && ev[0].contains(&format!("no capture came back for {timeout_s:.0} s")),
            "{ev:?}"
        );
        // A look: the same watchdog, and a stall is the safe mode.
        let params = DriveParams::at_speed(0.1).looking_every(2.0);
        let mut ex = Executor::new(straight("p"), params, t(0.0));
        ex.advance(t(0.0), est, None);
        ex.captured(1, t(0.9 * timeout_s));
        ex.advance(t(1.5 * timeout_s), est, None);
        assert!(ex.fault().is_none(), "renewed at 0.9 timeout");
        ex.advance(t(1.9 * timeout_s + 1.0), est, None);
        assert!(ex.fault().unwrap().contains("look 1 not answered: no capture came back"), "{:?}", ex.fault());
    }

    fn worksite_program(quota: u64) -> Teleprogram {
        let task = |id: &str, action| Task { id: id.into(), action };
        Teleprogram {
            id: "w".into(),
            map: None,
            tasks: vec![
                task("model", TaskAction::ModelWorksite { product: "site".into(), views: 4, radius_m: 3.0 }),
                task("send", TaskAction::Transmit { product: "site".into(), bytes: quota }),
                task("send-none", TaskAction::Transmit { product: "nothing".into(), bytes: quota }),
            ],
            network: None,
        }
    }

    fn file(name: &str, priority: u8, n: usize) -> ProductFile {
        ProductFile { file_name: name.into(), media_type: "x".into(), priority, bytes: vec![7; n] }
    }

    #[test]
    fn a_worksite_model_is_held_then_sent_by_priority_within_the_quota_and_an_unknown_product_fails_alone() {
        let est = Estimate::default();
        let mut ex = Executor::new(worksite_program(1000), DriveParams::at_speed(0.1), t(0.0));
        let out = ex.advance(t(0.0), est, None);
        assert_eq!(events(&out), ["model:Started", "model:1"], "the task starts and asks for its panorama");
        assert_eq!(ex.state(), RoverState::Modelling);
        assert!(ex.advance(t(50.0), est, None).is_empty(), "standing still, waiting for the model");
        // An answer to another request is ignored.
        let other = Modelled { request: 9, outcome: Err("x".into()) };
        assert!(ex.modelled(t(60.0), other).is_empty());
        let model = ModelledWorksite {
            product: "site".into(),
            captures: 4,
            known_fraction: 0.8,
            files: vec![file("site-view-1.jpg", 2, 300), file("site-dem.tif", 0, 600), file("site-ortho.png", 1, 500)],
            compute_ms: 40.0,
        };
        let out = ex.modelled(t(70.0), Modelled { request: 1, outcome: Ok(model) });
        assert_eq!(
            events(&out),
            [
                "model:Modelled { product: \"site\", captures: 4, known_fraction: 0.8, files: 3, bytes: 1400, compute_ms: 40.0 }",
                "model:Completed"
            ]
        );
        let out = ex.advance(t(70.0), est, None);
        let Some(Output::Transmit { files, .. }) = out.iter().find(|o| matches!(o, Output::Transmit { .. })) else {
            panic!("a transmit: {out:?}")
        };
        let names: Vec<&str> = files.iter().map(|f| f.file_name.as_str()).collect();
        assert_eq!(
            names,
            ["site-dem.tif", "site-view-1.jpg"],
            "the DEM first; the ortho (500) no longer fits, the view (300) does"
        );
        let ev = events(&out);
        assert!(
            ev.contains(
                &"send:Transmitted { product: \"site\", files: 2, bytes: 900, withheld: [\"site-ortho.png\"] }"
                    .to_string()
            ),
            "{ev:?}"
        );
        assert!(
            ev.iter()
                .any(|e| e.starts_with("send-none:Failed")
                    && e.contains("no product \\\"nothing\\\" on board (held: site)")),
            "{ev:?}"
        );
        assert_eq!(ev.last().unwrap(), ":ProgramCompleted { completed: 2, failed: 1 }");
        assert!(ex.fault().is_none(), "a missing product is no fault");
        // The products stay on board for the next program.
        let next = Executor::new(worksite_program(1000), DriveParams::at_speed(0.1), t(80.0))
            .with_products(ex.take_products());
        assert!(next.products().contains_key("site"));
    }

    #[test]
    fn a_worksite_model_that_fails_or_never_comes_fails_its_task_and_the_program_goes_on() {
        let est = Estimate::default();
        let mut ex = Executor::new(worksite_program(1000), DriveParams::at_speed(0.1), t(0.0));
        ex.advance(t(0.0), est, None);
        let out = ex.modelled(
            t(10.0),
            Modelled { request: 1, outcome: Err("capture 2 at pan 90: camera 3 did not answer".into()) },
        );
        assert_eq!(
            events(&out),
            ["model:Failed { reason: \"worksite model: capture 2 at pan 90: camera 3 did not answer\" }"]
        );
        let ev = events(&ex.advance(t(10.0), est, None));
        assert!(ev[1].starts_with("send:Failed") && ev[1].contains("held: none"), "{ev:?}");
        let mut late = Executor::new(worksite_program(1000), DriveParams::at_speed(0.1), t(0.0));
        late.advance(t(0.0), est, None);
        let ev = events(&late.advance(t(3600.0), est, None));
        assert!(
            ev[0].starts_with("model:Failed") && ev[0].contains("not made: no capture came back for 3600 s"),
            "{ev:?}"
        );
    }
}
