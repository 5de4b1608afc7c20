//! The Earth operator station.
//!
//! [`run`] joins the Earth network, waits for the link, validates the
//! teleprogram (before it leaves Earth), uploads it at the planned mission
//! time, and records everything that comes back (the acknowledgement, task
//! events, telemetry, data, heartbeats) with its mission time of sending and
//! of arrival, until the program's completion arrives or the mission times out.

pub mod record;

use std::sync::Arc;

use anyhow::Context as _;
use vap_clock::{MissionDuration, MissionTime, ScaledClock, SharedClock};
use vap_config::EarthConfig;
use vap_net::{Inbox, Outbox};
use vap_protocol::keys::{self, Direction};
use vap_protocol::{AckOutcome, Message, MessageKind, Node, TaskEventKind};

use record::{Outcome, Recorder};

/// Runs the Earth station until the program completes, is rejected, or the mission times out.
/// Returns how it ended.
pub async fn run(config: EarthConfig) -> anyhow::Result<Outcome> {
    config.teleprogram.validate().context("the teleprogram is invalid: not uploaded")?;
    let clock: SharedClock = Arc::new(ScaledClock::new(config.common.clock).context("earth-station clock")?);
    let session = vap_net::open(&config.net).await.context("earth-station: joining the Earth network")?;
    let outbox = Outbox::new(session.clone(), Node::EarthStation, clock.clone());
    let mut downlink = Inbox::subscribe(&session, keys::DOWNLINK_ALL, keys::carried_kinds(Direction::Downlink))
        .await
        .context("earth-station: subscribing to the downlink")?;
    let linked = vap_net::wait_for(&session, keys::LINK_STATS, std::time::Duration::from_secs(30)).await?;
    anyhow::ensure!(linked, "earth-station: no link statistics on the Earth network within 30 s");
    println!("READY earth-station {}", clock.now());

    let mut recorder = Recorder::create(&config.common.run_dir.join("earth-records.jsonl"))?;
    let upload_at = MissionTime::from_secs_f64(config.upload_at_s);
    let deadline = MissionTime::from_secs_f64(config.timeout_s);
    let mut uploaded = false;
    let mut done_at: Option<MissionTime> = None;
    let mut outcome = Outcome::Timeout;

    loop {
        let now = clock.now();
        if !uploaded && now >= upload_at {
            let program = config.teleprogram.clone();
            let env = outbox
                .send(
                    &keys::carried_key(Direction::Uplink, MessageKind::TeleprogramUpload),
                    Message::TeleprogramUpload { program },
                )
                .await?;
            tracing::info!(sent = %env.sent, program = %config.teleprogram.id, "teleprogram uploaded");
            recorder.sent(&env)?;
            uploaded = true;
        }
        if done_at.is_some_and(|t| now >= t + MissionDuration::from_secs_f64(config.linger_s)) {
            break;
        }
        if now >= deadline {
            tracing::warn!(%now, "mission timed out before the program completed");
            break;
        }
        let mut wake = deadline;
        if !uploaded {
            wake = wake.min(upload_at);
        }
        if let Some(t) = done_at {
            wake = wake.min(t + MissionDuration::from_secs_f64(config.linger_s));
        }
        tokio::select! {
            received = downlink.recv() => {
                let Some(received) = received else { anyhow::bail!("earth-station: the Earth network session closed") };
                let arrived = clock.now();
                let (_key, env) = match received {
                    Ok(r) => r,
                    Err((key, e)) => {
                        recorder.malformed(&key, &e.to_string(), arrived)?;
                        continue;
                    }
                };
                recorder.received(&env, arrived)?;
                match &env.body {
                    Message::TeleprogramAck { program_id, outcome: AckOutcome::Rejected { task_index, reason } } => {
                        tracing::warn!(%program_id, ?task_index, %reason, "teleprogram rejected on board");
                        outcome = Outcome::Rejected { reason: reason.clone() };
                        done_at.get_or_insert(arrived);
                    }
                    Message::TeleprogramAck { program_id, outcome: AckOutcome::Accepted } => {
                        tracing::info!(%program_id, sent = %env.sent, %arrived, "teleprogram accepted on board");
                    }
                    Message::TaskEvent { event: TaskEventKind::ProgramCompleted { completed, failed }, program_id, .. } => {
                        tracing::info!(%program_id, completed, failed, sent = %env.sent, %arrived, "program completed");
                        outcome = Outcome::Completed { completed: *completed, failed: *failed };
                        done_at.get_or_insert(arrived);
                    }
                    Message::TaskEvent { task_id, event, .. } => tracing::info!(%task_id, ?event, sent = %env.sent, %arrived, "task event"),
                    _ => {}
                }
            }
            _ = vap_clock::sleep_until(clock.as_ref(), wake) => {}
            _ = vap_net::shutdown_signal() => {
                tracing::info!("earth-station stopping on request");
                outcome = Outcome::Stopped;
                break;
            }
        }
    }
    recorder.finish(&outcome, downlink.malformed(), clock.now())?;
    session.close().await.map_err(|e| anyhow::anyhow!("closing the session: {e}"))?;
    Ok(outcome)
}
