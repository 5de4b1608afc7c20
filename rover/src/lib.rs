//! The rover's on-board Robot Control System.
//!
//! [`run`] joins the Mars network, waits for the link, then receives
//! teleprograms, validates them again on board, acknowledges them, executes
//! them task by task without an operator ([`executor`]) and sends telemetry,
//! events and data home at the configured rates.
//!
//! Invariant: this crate never depends on the simulator's truth (no
//! `vap-terrain`, no `orbiter-sim`, no `vap/mars/eval/**` subscription).

pub mod executor;

use std::sync::Arc;

use anyhow::Context as _;
use vap_clock::{MissionDuration, ScaledClock, SharedClock};
use vap_config::RoverConfig;
use vap_net::{Inbox, Outbox};
use vap_protocol::keys::{self, Direction};
use vap_protocol::{AckOutcome, Message, MessageKind, Node, Pose2, RoverState};

use executor::{Executor, Output};

/// The rover's state between messages.
#[derive(Debug)]
struct Rcs {
    config: RoverConfig,
    pose: Pose2,
    odometry_m: f64,
    executor: Option<Executor>,
}

impl Rcs {
    fn state(&self) -> RoverState {
        self.executor.as_ref().map(Executor::state).unwrap_or(RoverState::Idle)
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

/// Runs the rover until the process is asked to stop.
pub async fn run(config: RoverConfig) -> anyhow::Result<()> {
    let clock: SharedClock = Arc::new(ScaledClock::new(config.common.clock).context("rover clock")?);
    let session = vap_net::open(&config.net).await.context("rover: joining the Mars network")?;
    let outbox = Outbox::new(session.clone(), Node::Rover, clock.clone());
    let mut uploads = Inbox::subscribe(&session, keys::UPLINK_ALL, keys::carried_kinds(Direction::Uplink))
        .await
        .context("rover: subscribing to the uplink")?;
    let linked = vap_net::wait_for(&session, keys::LINK_STATS, std::time::Duration::from_secs(30)).await?;
    anyhow::ensure!(linked, "rover: no link statistics on the Mars network within 30 s: is the link emulator up?");
    let started = clock.now();
    println!("READY rover {started}");
    tracing::info!(%started, "rover ready");

    let start = config.rover.start;
    let mut rcs = Rcs {
        pose: Pose2 { x_m: start.x_m, y_m: start.y_m, yaw_rad: start.yaw_deg.to_radians() },
        odometry_m: 0.0,
        executor: None,
        config,
    };
    let telemetry_period = MissionDuration::from_secs_f64(rcs.config.rover.telemetry_period_s);
    let heartbeat_period = MissionDuration::from_secs_f64(rcs.config.rover.heartbeat_period_s);
    let mut next_telemetry = started;
    let mut next_heartbeat = started;
    let down = |kind| keys::carried_key(Direction::Downlink, kind);

    loop {
        let now = clock.now();
        // Execute up to now and report.
        if let Some(ex) = rcs.executor.as_mut() {
            let outputs = ex.advance(now);
            rcs.pose = ex.pose();
            let program_id = ex.program_id().to_string();
            for o in outputs {
                match o {
                    Output::Event { task_index, task_id, event, at } => {
                        tracing::info!(%at, task_index, %task_id, ?event, "task event");
                        let body = Message::TaskEvent { program_id: program_id.clone(), task_id, task_index, event };
                        outbox.send(&down(MessageKind::TaskEvent), body).await?;
                    }
                    Output::Transmit { product, bytes, task_id } => {
                        let data = product_bytes(rcs.config.common.seed, &product, bytes);
                        let body = Message::DataProduct {
                            product_id: format!("{program_id}/{task_id}"),
                            description: format!("product:{product}"),
                            data,
                        };
                        outbox.send(&down(MessageKind::DataProduct), body).await?;
                    }
                }
            }
            if ex.finished() {
                rcs.odometry_m += ex.odometry_m();
                rcs.executor = None;
            }
        }
        if now >= next_telemetry {
            let odometry_m = rcs.odometry_m + rcs.executor.as_ref().map(Executor::odometry_m).unwrap_or(0.0);
            let body = Message::Telemetry {
                world_from_rover: rcs.pose,
                current_task: rcs.executor.as_ref().and_then(|e| e.current_task().map(str::to_string)),
                state: rcs.state(),
                odometry_m,
            };
            outbox.send(&down(MessageKind::Telemetry), body).await?;
            while next_telemetry <= now {
                next_telemetry += telemetry_period;
            }
        }
        if now >= next_heartbeat {
            outbox.send(&down(MessageKind::Heartbeat), Message::Heartbeat { node: Node::Rover, started }).await?;
            while next_heartbeat <= now {
                next_heartbeat += heartbeat_period;
            }
        }

        let mut wake = next_telemetry.min(next_heartbeat);
        if let Some(d) = rcs.executor.as_ref().and_then(Executor::next_deadline) {
            wake = wake.min(d.max(now + MissionDuration::from_millis(1)));
        }
        tokio::select! {
            received = uploads.recv() => {
                let Some(received) = received else { anyhow::bail!("rover: the Mars network session closed") };
                let Ok((_key, env)) = received else { continue }; // counted and logged by the inbox
                if let Message::TeleprogramUpload { program } = env.body {
                    let outcome = accept(&rcs, &program);
                    tracing::info!(program = %program.id, sent = %env.sent, ?outcome, "teleprogram received");
                    let accepted = outcome == AckOutcome::Accepted;
                    let ack = Message::TeleprogramAck { program_id: program.id.clone(), outcome };
                    outbox.send(&down(MessageKind::TeleprogramAck), ack).await?;
                    if accepted {
                        rcs.executor = Some(Executor::new(program, rcs.pose, rcs.config.rover.speed_mps, clock.now()));
                    }
                }
            }
            _ = vap_clock::sleep_until(clock.as_ref(), wake) => {}
            _ = vap_net::shutdown_signal() => {
                tracing::info!(now = %clock.now(), "rover stopping on request");
                break;
            }
        }
    }
    session.close().await.map_err(|e| anyhow::anyhow!("closing the session: {e}"))?;
    Ok(())
}

/// On-board validation of an uploaded program.
fn accept(rcs: &Rcs, program: &vap_protocol::Teleprogram) -> AckOutcome {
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
