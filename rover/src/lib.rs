//! The rover's on-board Robot Control System.
//!
//! [`run`] joins the Mars network, waits for the link, then receives
//! teleprograms, checks their signature and sequence number
//! ([`vap_protocol::signing::UploadGate`]), validates them again on board,
//! acknowledges them (a refusal with its reason), executes
//! them task by task without an operator ([`executor`]) and sends telemetry,
//! events and data home at the configured rates.
//!
//! The rover drives through its hardware, served on the Mars network with no
//! light time (by orbiter-sim in a simulated mission): it sends
//! [`Message::Drive`] commands on [`keys::HW_DRIVE`] and reads its odometry
//! and IMU in [`Message::Sensors`] on [`keys::HW_SENSORS`], from which
//! [`navigation::DeadReckoning`] estimates its pose; that estimate is what
//! telemetry reports.
//!
//! What must reach Earth (the acknowledgement of an upload, task events, data
//! products) goes through the reliable transport (`vap-transport`): numbered,
//! journalled ([`onboard`]) before it leaves, sent again until Earth
//! acknowledges it; an upload that arrives twice (a retransmission, a copy
//! made by the link) is dropped by its transport number before the
//! [`UploadGate`] sees it, and acknowledged again. Telemetry and heartbeats
//! stay best effort.
//!
//! Invariant: this crate never depends on the simulator's truth (no
//! `vap-terrain`, no `orbiter-sim`, no `vap/mars/eval/**` subscription). Every
//! key expression it subscribes to is in [`SUBSCRIPTIONS`] and goes through
//! [`subscribe`]; tests check both (`tests/invariants.rs` reads the sources and
//! the dependency tree).

pub mod executor;
pub mod localisation;
pub mod navigation;
pub mod onboard;
pub mod perception;

use std::sync::Arc;

use anyhow::Context as _;
use vap_clock::{MissionDuration, Periodic, ScaledClock, SharedClock};
use vap_config::RoverConfig;
use vap_net::{Inbox, Outbox, Session};
use vap_protocol::hardware::HardwareFault;
use vap_protocol::keys::{self, Direction};
use vap_protocol::signing::UploadGate;
use vap_protocol::{AckOutcome, Message, MessageKind, Node, Pose2, Reliable, RoverState};
use vap_transport::{Received, TransportConfig};

use executor::{DriveParams, Executor, Output};
use localisation::{Localiser, LocaliserParams};
use navigation::{DeadReckoning, Estimate};
use onboard::{OnBoard, Progress};

/// What the rover listens to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Subscription {
    /// Everything the link brings from Earth.
    Uplink,
    /// The chassis' odometry, IMU and faults.
    Sensors,
    /// The link's statistics (to know the link is up).
    LinkStats,
    /// The mast cameras' images of a capture.
    Camera,
}

/// Every subscription of the rover: nothing else is ever subscribed to.
pub const SUBSCRIPTIONS: [Subscription; 4] =
    [Subscription::Uplink, Subscription::Sensors, Subscription::LinkStats, Subscription::Camera];

impl Subscription {
    /// The key expression.
    pub fn key_expr(self) -> &'static str {
        match self {
            Subscription::Uplink => keys::UPLINK_ALL,
            Subscription::Sensors => keys::HW_SENSORS,
            Subscription::LinkStats => keys::LINK_STATS,
            Subscription::Camera => keys::HW_IMAGE,
        }
    }

    /// The only senders accepted on it: the link forwards what the Earth
    /// station sent (the header is kept end to end); the chassis is served by
    /// the simulated hardware; the statistics come from the link. Anything
    /// else on these keys is refused, logged and counted ([`admit`]).
    pub fn senders(self) -> &'static [Node] {
        match self {
            Subscription::Uplink => &[Node::EarthStation],
            Subscription::Sensors => &[Node::OrbiterSim],
            Subscription::LinkStats => &[Node::Link],
            Subscription::Camera => &[Node::OrbiterSim],
        }
    }

    /// The kinds accepted on it.
    pub fn kinds(self) -> &'static [MessageKind] {
        match self {
            Subscription::Uplink => keys::carried_kinds(Direction::Uplink),
            Subscription::Sensors => &[MessageKind::Sensors],
            Subscription::LinkStats => &[MessageKind::LinkStats],
            Subscription::Camera => &[MessageKind::CameraImage],
        }
    }
}

/// The one way the rover subscribes.
pub async fn subscribe(session: &Session, s: Subscription) -> anyhow::Result<Inbox> {
    debug_assert!(SUBSCRIPTIONS.contains(&s));
    Inbox::subscribe(session, s.key_expr(), s.kinds())
        .await
        .with_context(|| format!("rover: subscribing to {}", s.key_expr()))
}

/// Why a decoded envelope is refused on one of the rover's subscriptions.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{kind} from {sender} refused on {key}: only {expected} may send there")]
pub struct Refused {
    /// The message kind.
    pub kind: &'static str,
    /// Who the header says sent it.
    pub sender: &'static str,
    /// The subscription's key expression.
    pub key: &'static str,
    /// Who may.
    pub expected: String,
}

/// Admits an envelope received on `s` only from one of [`Subscription::senders`].
pub fn admit(s: Subscription, env: vap_protocol::Envelope) -> Result<vap_protocol::Envelope, Refused> {
    if s.senders().contains(&env.sender) {
        return Ok(env);
    }
    Err(Refused {
        kind: env.kind.name(),
        sender: env.sender.name(),
        key: s.key_expr(),
        expected: s.senders().iter().map(|n| n.name()).collect::<Vec<_>>().join(" or "),
    })
}

/// Receives the next envelope admitted on `s`: undecodable payloads are
/// counted and logged by the inbox, envelopes from a sender not allowed there
/// are logged and counted in `refused`; both are skipped. None when the session closed.
async fn next_admitted(
    inbox: &mut Inbox,
    s: Subscription,
    refused: &std::cell::Cell<u64>,
) -> Option<vap_protocol::Envelope> {
    loop {
        let Ok((_key, env)) = inbox.recv().await? else { continue };
        match admit(s, env) {
            Ok(env) => return Some(env),
            Err(e) => {
                refused.set(refused.get() + 1);
                tracing::warn!(error = %e, refused = refused.get(), "message refused");
            }
        }
    }
}

/// The rover's state between messages.
#[derive(Debug)]
struct Rcs {
    config: RoverConfig,
    /// Dead reckoning alone (odometry and IMU).
    nav: DeadReckoning,
    /// The estimate: dead reckoning fused with the fixes.
    loc: Localiser,
    /// The orbital map on board to localise against, if Earth sent one.
    orbital: Option<Arc<vap_dem::Dem>>,
    /// When the rover stopped for the look pending, mission time.
    look_stopped: Option<vap_clock::MissionTime>,
    chassis_fault: Option<HardwareFault>,
    /// Why the last program was stopped, if it was: the rover waits for Earth.
    stopped: Option<String>,
    executor: Option<Executor>,
    /// Products on board between programs (an executor holds them while it runs).
    products: executor::Products,
    /// Only signed uploads with a fresh sequence number pass.
    gate: UploadGate,
}

impl Rcs {
    /// What the executor drives by: the fused pose with dead reckoning's attitude and height.
    fn estimate(&self) -> Estimate {
        Estimate { pose: self.loc.pose(), ..self.nav.estimate() }
    }

    /// The stop's report home after the look's answer: the visual odometry and the fix
    /// taken into the estimate (or why not), in the order the look took them, and where
    /// the rover now thinks it is, beside dead reckoning alone. The estimate is then the
    /// visual odometry's anchor: the fused map is now placed from it.
    fn localised(&mut self, sight: &perception::Sight, now: vap_clock::MissionTime) -> vap_protocol::TaskEventKind {
        use perception::{DEM_REGISTRATION, FixAttempt, VISUAL_ODOMETRY};
        use vap_protocol::FixOutcome;
        let outcome = |loc: &mut Localiser, method: &str, attempt: Result<&FixAttempt, &String>, relative: bool| {
            let method = method.to_string();
            match attempt {
                Err(reason) => FixOutcome::Refused { method, reason: format!("the look failed: {reason}") },
                Ok(FixAttempt::NoMap) => FixOutcome::NoMap,
                Ok(FixAttempt::Refused { reason, .. }) => FixOutcome::Refused { method, reason: reason.clone() },
                Ok(FixAttempt::Accepted { fix, registration, .. }) => {
                    let taken = if relative { loc.relative_fix(fix) } else { loc.fix(fix) };
                    match taken {
                        Ok(c) => FixOutcome::Applied {
                            method,
                            correction_m: c.moved_m,
                            correction_yaw_deg: c.turned_rad.to_degrees(),
                            residual_m: registration.residual_m,
                            sigma_m: registration.sigma_m,
                        },
                        Err(e) => FixOutcome::Refused { method, reason: format!("the estimate's gate: {e}") },
                    }
                }
            }
        };
        let seen = sight.outcome.as_ref();
        let odometry = outcome(&mut self.loc, VISUAL_ODOMETRY, seen.map(|s| &s.odometry), true);
        let fix = outcome(&mut self.loc, DEM_REGISTRATION, seen.map(|s| &s.fix), false);
        self.loc.anchor();
        // The registration's wall time on its one thread (a measurement, not mission time).
        let ms = |a: &FixAttempt| match a {
            FixAttempt::Accepted { compute_ms, .. } | FixAttempt::Refused { compute_ms, .. } => Some(*compute_ms),
            FixAttempt::NoMap => None,
        };
        let (fix_ms, odometry_ms) = match seen {
            Ok(s) => (ms(&s.fix), ms(&s.odometry)),
            Err(_) => (None, None),
        };
        tracing::info!(%odometry, ?odometry_ms, "visual odometry");
        match &fix {
            FixOutcome::Applied { .. } => tracing::info!(%fix, sigma_m = self.loc.sigma_m(), ?fix_ms, "fix"),
            _ => tracing::info!(%fix, sigma_m = self.loc.sigma_m(), ?fix_ms, "no fix"),
        }
        let (pose, dr) = (self.loc.pose(), self.nav.pose());
        vap_protocol::TaskEventKind::Localised {
            stopped: self.look_stopped.take().unwrap_or(now),
            at_m: [pose.x_m, pose.y_m],
            yaw_deg: pose.yaw_rad.to_degrees(),
            dead_reckoning_m: [dr.x_m, dr.y_m],
            sigma_m: self.loc.sigma_m(),
            fix,
            odometry,
        }
    }

    fn state(&self) -> RoverState {
        match &self.executor {
            Some(ex) => ex.state(),
            None if self.stopped.is_some() => RoverState::Fault,
            None => RoverState::Idle,
        }
    }
}

/// Deterministic bytes standing for a data product (seeded by run, product and size).
pub fn product_bytes(seed: u64, product: &str, bytes: u64) -> Vec<u8> {
    let mut h: u64 = seed ^ 0x9e37_79b9_7f4a_7c15;
    for b in product.bytes() {
        h = (h ^ b as u64).wrapping_mul(0x100_0000_01b3);
    }
    (0..bytes)
        .map(|_| {
            h ^= h << 13;
            h ^= h >> 7;
            h ^= h << 17;
            h as u8
        })
        .collect()
}

/// Reliable messages numbered this turn: published once journalled.
type Outgoing = Vec<(Reliable, Message)>;

/// Numbers `body` on its stream (its kind's priority) for the trip home.
fn reliable(
    onboard: &mut OnBoard,
    out: &mut Outgoing,
    now: vap_clock::MissionTime,
    body: Message,
) -> anyhow::Result<()> {
    let r = onboard
        .transport
        .send(now, body.kind().priority(), body.clone(), 0)
        .with_context(|| format!("rover: the downlink of {} is full", body.kind().name()))?;
    onboard.dirty = true;
    out.push((r, body));
    Ok(())
}

/// Journals what changed, then publishes what was numbered and the acknowledgement owed.
async fn flush(onboard: &mut OnBoard, outbox: &Outbox, out: &mut Outgoing) -> anyhow::Result<()> {
    if onboard.dirty || onboard.transport.ack_due() {
        onboard.save().context("rover: writing the journal")?;
    }
    for (r, body) in out.drain(..) {
        let key = keys::carried_key(Direction::Downlink, body.kind());
        outbox.send_reliable(&key, body, r).await?;
    }
    if let Some(streams) = onboard.transport.take_ack() {
        let key = keys::carried_key(Direction::Downlink, MessageKind::TransportAck);
        outbox.send(&key, Message::TransportAck { streams }).await?;
    }
    Ok(())
}

/// How long the eyes wait for a capture's three images, mission seconds. The mast would
/// answer in a second or two; the simulated one renders in wall time, which a scaled
/// clock turns into minutes (60x: 30 s of rendering under load is 30 mission minutes).
pub const CAPTURE_TIMEOUT_S: f64 = 1800.0;

/// Work for the eyes, with the pose estimate it is made from: a look along a
/// stretch, or the worksite's panorama.
#[derive(Debug)]
enum EyesJob {
    Look {
        request: u64,
        stretch: perception::Stretch,
        pose: vap_protocol::hardware::Pose3,
        /// The estimate at the stop (the fix's search window and gate).
        prior: Box<Localiser>,
        /// The orbital map on board.
        orbital: Option<Arc<vap_dem::Dem>>,
    },
    Worksite {
        request: u64,
        product: String,
        views: u32,
        radius_m: f64,
        pose: vap_protocol::hardware::Pose3,
    },
}

/// What the eyes answer.
#[derive(Debug)]
enum EyesAnswer {
    /// One capture of look or worksite model `request` came back and was fused
    /// (the executor's watchdog of the request starts again).
    Captured {
        request: u64,
    },
    Sight(Box<perception::Sight>),
    Worksite(perception::Modelled),
}

/// The rover's eyes, a task of their own: for each look the executor asks for, the
/// captures the look cycle wants (a [`Message::CaptureRequest`] to the mast, its three
/// images awaited until `capture_timeout` of mission time), each fused on a blocking
/// thread ([`perception::LookCycle::captured`]) and reported (the executor's watchdog
/// starts again), and the answer sent back. The world model lives here between looks.
async fn eyes(
    mut world: perception::WorldModel,
    outbox: Outbox,
    mut images: Inbox,
    mut jobs: tokio::sync::mpsc::Receiver<EyesJob>,
    answers: tokio::sync::mpsc::Sender<EyesAnswer>,
    clock: SharedClock,
    capture_timeout: MissionDuration,
) -> anyhow::Result<()> {
    use perception::{LookCycle, Next, WorksiteCycle, WorksiteNext};
    let mut camera = Camera { outbox, images: &mut images, clock, capture_timeout, capture_id: 0 };
    while let Some(job) = jobs.recv().await {
        let answer = match job {
            EyesJob::Look { request, stretch, pose, prior, orbital } => {
                world.set_orbital_map(orbital);
                let (mut cycle, mut next) = LookCycle::start(&world, request, stretch, pose, Some(*prior));
                let sight = loop {
                    let view = match next {
                        Next::Done(sight) => break sight,
                        Next::Capture(view) => view,
                    };
                    next = match camera.capture(view, world.image_size_px()).await? {
                        Ok(imgs) => {
                            let (w, c, n) = tokio::task::spawn_blocking(move || {
                                let n = cycle.captured(&mut world, view, imgs);
                                (world, cycle, n)
                            })
                            .await
                            .context("rover: the perception thread")?;
                            (world, cycle) = (w, c);
                            if answers.send(EyesAnswer::Captured { request }).await.is_err() {
                                return Ok(());
                            }
                            n
                        }
                        Err(reason) => cycle.fail(reason),
                    };
                };
                match &sight.outcome {
                    Ok(seen) => tracing::info!(
                        look = sight.request,
                        views = seen.views,
                        clear_m = seen.clear_m,
                        blocked = ?seen.blocked,
                        detour = seen.detour.is_some(),
                        compute_ms = seen.compute_ms,
                        "looked"
                    ),
                    Err(reason) => tracing::warn!(look = sight.request, %reason, "the look failed"),
                }
                EyesAnswer::Sight(sight)
            }
            EyesJob::Worksite { request, product, views, radius_m, pose } => {
                let (cycle, mut next) = WorksiteCycle::start(request, &product, views, radius_m, pose);
                let mut cycle = cycle;
                let modelled = loop {
                    let view = match next {
                        WorksiteNext::Done(m) => break m,
                        WorksiteNext::Capture(view) => view,
                    };
                    let Some(mut c) = cycle.take() else { unreachable!("a capture is asked only by a cycle") };
                    next = match camera.capture(view, world.image_size_px()).await? {
                        Ok(imgs) => {
                            let (w, c, n) = tokio::task::spawn_blocking(move || {
                                let n = c.captured(&world, view, imgs);
                                (world, c, n)
                            })
                            .await
                            .context("rover: the worksite thread")?;
                            world = w;
                            cycle = Some(c);
                            if answers.send(EyesAnswer::Captured { request }).await.is_err() {
                                return Ok(());
                            }
                            n
                        }
                        Err(reason) => c.fail(reason),
                    };
                };
                match &modelled.outcome {
                    Ok(m) => tracing::info!(
                        request,
                        product = %m.product,
                        captures = m.captures,
                        known = m.known_fraction,
                        files = m.files.len(),
                        compute_ms = m.compute_ms,
                        "worksite modelled"
                    ),
                    Err(reason) => tracing::warn!(request, %reason, "the worksite model failed"),
                }
                EyesAnswer::Worksite(modelled)
            }
        };
        if answers.send(answer).await.is_err() {
            break;
        }
    }
    Ok(())
}

/// The mast as the eyes use it: one capture at a time, its three images awaited.
struct Camera<'a> {
    outbox: Outbox,
    images: &'a mut Inbox,
    clock: SharedClock,
    capture_timeout: MissionDuration,
    capture_id: u64,
}

impl Camera<'_> {
    /// Captures `view` ([`Message::CaptureRequest`]) and waits for its three images
    /// (until the capture timeout of mission time); the images, or why there are none.
    async fn capture(
        &mut self,
        view: perception::View,
        size_px: u32,
    ) -> anyhow::Result<Result<[(u32, u32, Vec<u8>); 3], String>> {
        self.capture_id += 1;
        let capture_id = self.capture_id;
        let request =
            Message::CaptureRequest { request_id: capture_id, pan_deg: view.pan_deg, tilt_deg: view.tilt_deg, size_px };
        self.outbox.send(keys::HW_CAPTURE, request).await?;
        let deadline = self.clock.now() + self.capture_timeout;
        let mut got: [Option<(u32, u32, Vec<u8>)>; 3] = [None, None, None];
        let mut refused = 0u64;
        loop {
            if got.iter().all(Option::is_some) {
                return Ok(Ok(got.map(|g| g.expect("all three"))));
            }
            tokio::select! {
                received = self.images.recv() => {
                    let Some(received) = received else { anyhow::bail!("rover: the Mars network session closed") };
                    let Ok((_, env)) = received else { continue };
                    let env = match admit(Subscription::Camera, env) {
                        Ok(env) => env,
                        Err(e) => {
                            refused += 1;
                            tracing::warn!(error = %e, refused, "camera image refused");
                            continue;
                        }
                    };
                    if let Message::CameraImage { request_id, camera, width, height, pixels, .. } = env.body {
                        if request_id != capture_id {
                            continue; // an earlier capture's, late
                        }
                        match got.get_mut(usize::from(camera).wrapping_sub(1)) {
                            Some(slot) => *slot = Some((width, height, pixels)),
                            None => return Ok(Err(format!("capture {capture_id}: an image from camera {camera}, which the mast does not have"))),
                        }
                    }
                }
                _ = vap_net::sleep_until(self.clock.as_ref(), deadline) => {
                    let missing: Vec<String> = (1..=3).filter(|k| got[k - 1].is_none()).map(|k| k.to_string()).collect();
                    return Ok(Err(format!(
                        "capture {capture_id} (pan {:.0}, tilt {:.0}): camera {} did not answer within {:.0} s",
                        view.pan_deg, view.tilt_deg, missing.join(", "), self.capture_timeout.as_secs_f64()
                    )));
                }
            }
        }
    }
}

/// The rover's world model from its configuration: `None` when it has no mast cameras
/// (then it can neither look nor model a worksite; `rover.perceive_every_m` = 0 drives
/// blind with them).
fn world_model(config: &RoverConfig) -> anyhow::Result<Option<perception::WorldModel>> {
    let Some(path) = config.mast_cameras.as_ref() else {
        anyhow::ensure!(
            config.rover.perceive_every_m <= 0.0,
            "rover: rover.perceive_every_m > 0 needs the mast_cameras file"
        );
        return Ok(None);
    };
    let mast = vap_mapping::mast::MastCameras::read(path).context("rover: reading its mast cameras")?;
    let world = perception::WorldModel::new(
        mast,
        vap_mapping::local::PerceptionParams::default(),
        // The rover's geometry with a margin on its clearance for the map's errors.
        vap_mapping::layers::TraversabilityParams {
            clearance_m: vap_mapping::layers::TraversabilityParams::default().clearance_m
                - perception::CLEARANCE_MARGIN_M,
            ..vap_mapping::layers::TraversabilityParams::default()
        },
        vap_mapping::routes::RouteParams::default(),
        perception::EyesParams::default(),
    )
    .context("rover: its world model")?;
    Ok(Some(world))
}

/// Runs the rover until the process is asked to stop.
pub async fn run(config: RoverConfig) -> anyhow::Result<()> {
    let clock: SharedClock = Arc::new(ScaledClock::new(config.common.clock).context("rover clock")?);
    let mut onboard =
        OnBoard::open(&config.common.run_dir, TransportConfig::default()).context("rover: opening its journal")?;
    let session = vap_net::join("rover", "mars", &config.net).await.context("rover: joining the Mars network")?;
    let outbox = Outbox::new(session.clone(), Node::Rover, clock.clone());
    let mut uploads = subscribe(&session, Subscription::Uplink).await?;
    let mut sensors = subscribe(&session, Subscription::Sensors).await?;
    let mut stats = subscribe(&session, Subscription::LinkStats).await?;
    // The eyes, when the rover sees (its own task: captures and perception run beside the loop).
    let (look_tx, mut sights) = {
        let (look_tx, look_rx) = tokio::sync::mpsc::channel::<EyesJob>(4);
        let (sight_tx, sight_rx) = tokio::sync::mpsc::channel::<EyesAnswer>(4);
        if let Some(world) = world_model(&config)? {
            let images = subscribe(&session, Subscription::Camera).await?;
            let task = eyes(
                world,
                outbox.clone(),
                images,
                look_rx,
                sight_tx,
                clock.clone(),
                MissionDuration::from_secs_f64(CAPTURE_TIMEOUT_S),
            );
            tokio::spawn(async move {
                if let Err(e) = task.await {
                    tracing::error!(error = %format!("{e:#}"), "the rover's eyes stopped");
                }
            });
        }
        (look_tx, sight_rx)
    };
    let mut answer: Option<EyesAnswer> = None;
    vap_net::await_link(&mut stats, "rover", std::time::Duration::from_secs(30)).await?;
    let started = clock.now();
    vap_net::announce_ready("rover", started);

    let start = config.rover.start;
    let key = config.operator_key().map_err(anyhow::Error::msg).context("rover configuration")?;
    let start = Pose2 { x_m: start.x_m, y_m: start.y_m, yaw_rad: start.yaw_deg.to_radians() };
    let mut rcs = Rcs {
        gate: UploadGate::resume(key, onboard.memory.last_upload),
        nav: DeadReckoning::new(start),
        loc: Localiser::new(start, LocaliserParams::default()),
        orbital: None,
        look_stopped: None,
        chassis_fault: None,
        stopped: None,
        executor: None,
        products: Default::default(),
        config,
    };
    let mut out: Outgoing = Vec::new();
    // Restarted in the middle of a program: it is not run on (see `onboard`).
    if let Some(progress) = onboard.memory.program.take() {
        let reason = format!(
            "the rover restarted at {started} during program {:?}: the program is stopped, waiting for Earth",
            progress.program_id
        );
        tracing::warn!(%reason, "restarted mid-program");
        for m in progress.interrupted(&reason) {
            reliable(&mut onboard, &mut out, started, m)?;
        }
        rcs.stopped = Some(reason);
    }
    if onboard.transport.unacknowledged_count() > 0 {
        tracing::info!(
            held = onboard.transport.unacknowledged_count(),
            "messages held for Earth from before the restart"
        );
    }
    flush(&mut onboard, &outbox, &mut out).await?;
    let mut telemetry = Periodic::new(started, MissionDuration::from_secs_f64(rcs.config.rover.telemetry_period_s));
    let mut heartbeat = Periodic::new(started, MissionDuration::from_secs_f64(rcs.config.rover.heartbeat_period_s));
    let down = |kind| keys::carried_key(Direction::Downlink, kind);
    let refused = std::cell::Cell::new(0u64);

    // One signal future for the whole run: a SIGTERM that arrives while the loop
    // is busy (sensor traffic keeps it so) is not missed between two selects.
    let mut shutdown = vap_net::shutdown();
    loop {
        let now = clock.now();
        // Execute up to now and report.
        if rcs.executor.is_some() {
            let mut outputs = Vec::new();
            match answer.take() {
                Some(EyesAnswer::Sight(s)) => {
                    let event = rcs.localised(&s, now);
                    let est = rcs.estimate();
                    let ex = rcs.executor.as_mut().expect("executing");
                    outputs.push(ex.report(event, now));
                    outputs.extend(ex.sight(now, est, *s));
                }
                Some(EyesAnswer::Worksite(m)) => {
                    let ex = rcs.executor.as_mut().expect("executing");
                    outputs.extend(ex.modelled(now, m));
                }
                Some(EyesAnswer::Captured { request }) => {
                    rcs.executor.as_mut().expect("executing").captured(request, now);
                }
                None => {}
            }
            let est = rcs.estimate();
            let ex = rcs.executor.as_mut().expect("executing");
            outputs.extend(ex.advance(now, est, rcs.chassis_fault.as_ref()));
            let program_id = ex.program_id().to_string();
            for o in outputs {
                match o {
                    Output::Event { task_index, task_id, event, at } => {
                        tracing::info!(%at, task_index, %task_id, ?event, pose = ?rcs.nav.pose(), "task event");
                        if let Some(p) = onboard.memory.program.as_mut()
                            && !p.event(&event)
                        {
                            onboard.memory.program = None;
                        }
                        let body = Message::TaskEvent { program_id: program_id.clone(), task_id, task_index, event };
                        reliable(&mut onboard, &mut out, now, body)?;
                    }
                    Output::Transmit { product, files, task_id } => {
                        for f in files {
                            let body = Message::DataProduct {
                                product_id: format!("{program_id}/{task_id}/{}", f.file_name),
                                description: format!("{product}: {}", f.file_name),
                                file_name: f.file_name,
                                media_type: f.media_type,
                                priority: f.priority,
                                data: f.bytes,
                            };
                            reliable(&mut onboard, &mut out, now, body)?;
                        }
                    }
                    Output::ModelWorksite { request, product, views, radius_m } => {
                        let pose = rcs.estimate().pose3();
                        tracing::info!(request, %product, views, radius_m, ?pose, "modelling the worksite");
                        let job = EyesJob::Worksite { request, product, views, radius_m, pose };
                        if look_tx.try_send(job).is_err() {
                            let reason = if rcs.config.mast_cameras.is_none() {
                                "the rover has no mast cameras configured".to_string()
                            } else {
                                "the eyes could not take the job".to_string()
                            };
                            answer = Some(EyesAnswer::Worksite(perception::Modelled { request, outcome: Err(reason) }));
                        }
                    }
                    Output::Drive(command) => {
                        tracing::debug!(?command, "drive");
                        outbox.send(keys::HW_DRIVE, Message::Drive { command }).await?;
                    }
                    Output::Look { request, stretch } => {
                        let pose = rcs.estimate().pose3();
                        rcs.look_stopped = Some(now);
                        tracing::info!(look = request, ?pose, ahead_m = stretch.length_m(), "stopped to look");
                        let job = EyesJob::Look {
                            request,
                            stretch,
                            pose,
                            prior: Box::new(rcs.loc.clone()),
                            orbital: rcs.orbital.clone(),
                        };
                        if look_tx.try_send(job).is_err() {
                            // The eyes are gone or flooded: the look times out and the
                            // executor stops the rover in its safe mode.
                            tracing::error!(look = request, "the look could not be handed to the eyes");
                        }
                    }
                }
            }
            let ex = rcs.executor.as_mut().expect("executing");
            if ex.finished() {
                if let Some(reason) = ex.fault() {
                    tracing::warn!(%reason, "program stopped on a fault: waiting for Earth");
                    rcs.stopped = Some(reason.to_string());
                }
                rcs.products = ex.take_products();
                rcs.executor = None;
            }
        }
        // What Earth has not acknowledged in time goes again.
        for (r, body) in onboard.transport.due(now) {
            tracing::info!(kind = body.kind().name(), stream = ?r.stream, seq = r.seq, "sent again: not acknowledged in time");
            onboard.dirty = true;
            out.push((r, body));
        }
        flush(&mut onboard, &outbox, &mut out).await?;
        if telemetry.take(now) {
            let body = Message::Telemetry {
                world_from_rover: rcs.loc.pose(),
                pose_covariance: rcs.loc.pose_covariance(),
                current_task: rcs.executor.as_ref().and_then(|e| e.current_task().map(str::to_string)),
                state: rcs.state(),
                odometry_m: rcs.nav.driven_m(),
            };
            outbox.send(&down(MessageKind::Telemetry), body).await?;
        }
        if heartbeat.take(now) {
            outbox.send(&down(MessageKind::Heartbeat), Message::Heartbeat { node: Node::Rover, started }).await?;
        }

        let mut wake = telemetry.next().min(heartbeat.next());
        if let Some(d) = rcs.executor.as_ref().and_then(Executor::next_deadline) {
            wake = wake.min(d.max(now + MissionDuration::from_millis(1)));
        }
        if let Some(d) = onboard.transport.next_deadline() {
            wake = wake.min(d.max(now + MissionDuration::from_millis(1)));
        }
        if answer.is_some() {
            wake = now; // an answer made here (the eyes could not take a job) is taken at once
        }
        tokio::select! {
            received = next_admitted(&mut uploads, Subscription::Uplink, &refused) => {
                let Some(env) = received else { anyhow::bail!("rover: the Mars network session closed") };
                let (sent, header) = (env.sent, env.reliable);
                match (header, env.body) {
                    (_, Message::TransportAck { streams }) => {
                        if onboard.transport.acknowledged(&streams) > 0 {
                            onboard.dirty = true;
                        }
                    }
                    (Some(r), body) => match onboard.transport.receive(r, body) {
                        Received::Delivered(delivered) => {
                            onboard.dirty = true;
                            for (_, body) in delivered {
                                uplinked(&mut rcs, &mut onboard, &mut out, &clock, body, sent)?;
                            }
                        }
                        Received::Held => onboard.dirty = true,
                        Received::Duplicate => tracing::info!(stream = ?r.stream, seq = r.seq, "uplink copy dropped: delivered before"),
                        Received::OutOfWindow => tracing::warn!(stream = ?r.stream, seq = r.seq, "uplink too far ahead: dropped, to come again"),
                    },
                    // Best effort (no transport header): the gate alone stands between it and a replay.
                    (None, body) => uplinked(&mut rcs, &mut onboard, &mut out, &clock, body, sent)?,
                }
                flush(&mut onboard, &outbox, &mut out).await?;
            }
            received = next_admitted(&mut sensors, Subscription::Sensors, &refused) => {
                let Some(env) = received else { anyhow::bail!("rover: the Mars network session closed") };
                if let Message::Sensors { period_s, wheels, imu, fault, command, .. } = env.body {
                    // Still when nothing commands motion, neither the executor's last command
                    // nor the one in force on the chassis (a stop may reach it late): the
                    // gyro then reads its bias (and `update_still` checks the wheels and the gyro).
                    let still = rcs.executor.as_ref().and_then(Executor::last_drive).is_none_or(|c| !c.moves())
                        && !command.moves();
                    let before = rcs.nav.pose();
                    if still {
                        rcs.nav.update_still(period_s, &wheels, &imu);
                    } else {
                        rcs.nav.update(period_s, wheels.distance_m, &imu);
                    }
                    rcs.loc.predict(before, rcs.nav.pose());
                    if fault.is_some() && rcs.chassis_fault.is_none() {
                        tracing::warn!(fault = ?fault, pose = ?rcs.nav.pose(), "chassis fault");
                    }
                    rcs.chassis_fault = fault;
                }
            }
            Some(a) = sights.recv() => answer = Some(a),
            received = next_admitted(&mut stats, Subscription::LinkStats, &refused) => {
                let Some(env) = received else { anyhow::bail!("rover: the Mars network session closed") };
                if let Message::LinkStats { light_time_s, .. } = env.body {
                    onboard.transport.set_light_time(light_time_s);
                }
            }
            _ = vap_net::sleep_until(clock.as_ref(), wake) => {}
            _ = &mut shutdown => {
                tracing::info!(now = %clock.now(), "rover stopping on request");
                break;
            }
        }
    }
    vap_net::leave(session, "rover").await?;
    Ok(())
}

/// A message from Earth, delivered once: an upload is checked, acknowledged home
/// (reliably) and, when accepted, executed; the gate's number and the program in
/// progress are remembered in the journal with the transport state.
fn uplinked(
    rcs: &mut Rcs,
    onboard: &mut OnBoard,
    out: &mut Outgoing,
    clock: &SharedClock,
    body: Message,
    sent: vap_clock::MissionTime,
) -> anyhow::Result<()> {
    let Message::TeleprogramUpload { program, sequence, signature } = body else { return Ok(()) };
    let outcome = accept(rcs, &program, sequence, &signature);
    tracing::info!(program = %program.id, sequence, %sent, ?outcome, "teleprogram received");
    let accepted = outcome == AckOutcome::Accepted;
    let now = clock.now();
    let ack = Message::TeleprogramAck { program_id: program.id.clone(), sequence, outcome };
    reliable(onboard, out, now, ack)?;
    if accepted {
        let tilt = rcs.config.rover.drive_tilt_limit_deg.to_radians();
        let params = DriveParams {
            max_roll_rad: tilt,
            max_pitch_rad: tilt,
            ..DriveParams::at_speed(rcs.config.rover.speed_mps)
        }
        .looking_every(rcs.config.rover.perceive_every_m.max(0.0));
        // The corridor's orbital map, if it came with the program: the eyes localise against it.
        rcs.orbital = match program.map.as_ref().map(vap_mapping::corridor::read_corridor) {
            None => None,
            Some(Ok(dem)) => {
                tracing::info!(posts = dem.known_count(), spacing_m = dem.spacing(), "the corridor's map is on board");
                Some(Arc::new(dem))
            }
            Some(Err(e)) => {
                tracing::warn!(error = %e, "the corridor's map could not be read: dead reckoning only");
                None
            }
        };
        onboard.memory.last_upload = rcs.gate.last();
        onboard.memory.program = Some(Progress::new(&program));
        onboard.dirty = true;
        rcs.stopped = None;
        let products = std::mem::take(&mut rcs.products);
        rcs.executor = Some(Executor::new(program, params, now).with_products(products));
    }
    Ok(())
}

/// On-board checks of an upload, in order: the operator's signature and a fresh
/// sequence number (a forged, altered or replayed upload is refused before its
/// program is even read), the program's validation, an idle executor.
fn accept(rcs: &mut Rcs, program: &vap_protocol::Teleprogram, sequence: u64, signature: &[u8]) -> AckOutcome {
    if let Err(e) = rcs.gate.admit(program, sequence, signature) {
        return AckOutcome::Rejected { task_index: None, reason: e.to_string() };
    }
    if let Err(e) = program.validate() {
        return AckOutcome::Rejected { task_index: e.task_index.map(|i| i as u32), reason: e.to_string() };
    }
    if let Some(ex) = &rcs.executor {
        return AckOutcome::Rejected {
            task_index: None,
            reason: format!("program {:?} is still executing", ex.program_id()),
        };
    }
    AckOutcome::Accepted
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_earth_station_may_command_and_only_the_hardware_report_the_chassis() {
        use vap_clock::MissionTime;
        let program = vap_protocol::Teleprogram { id: "p".into(), tasks: vec![], network: None, map: None };
        let upload = |sender| {
            vap_protocol::Envelope::new(
                sender,
                0,
                MissionTime(1),
                Message::TeleprogramUpload { program: program.clone(), sequence: 0, signature: vec![] },
            )
        };
        assert!(admit(Subscription::Uplink, upload(Node::EarthStation)).is_ok());
        for sender in [Node::Rover, Node::OrbiterSim, Node::Link] {
            let e = admit(Subscription::Uplink, upload(sender)).unwrap_err();
            assert_eq!(e.sender, sender.name());
            assert!(e.to_string().contains("only earth-station may send there"), "{e}");
        }
        for s in SUBSCRIPTIONS {
            assert!(!s.senders().is_empty(), "{s:?} admits no one");
            assert!(!s.senders().contains(&Node::Rover), "{s:?} would admit the rover's own messages");
        }
        assert_eq!(Subscription::Sensors.senders(), &[Node::OrbiterSim]);
    }

    #[test]
    fn the_rover_never_subscribes_to_the_truth() {
        for s in SUBSCRIPTIONS {
            assert!(!keys::intersects(s.key_expr(), keys::EVAL_ALL), "{s:?} ({}) could see the truth", s.key_expr());
            assert!(
                !keys::intersects(s.key_expr(), keys::EVAL_POSE) && !keys::intersects(s.key_expr(), keys::EVAL_SITE)
            );
            for k in s.kinds() {
                assert!(!matches!(k, MessageKind::TruthPose | MessageKind::TruthSite), "{s:?} accepts {k:?}");
            }
        }
    }
}
