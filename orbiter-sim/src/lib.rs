//! The simulated Mars as a process: the orbiter and the rover's hardware.
//!
//! [`run`] joins the Mars network and
//! - serves the rover's hardware with no light time (it is on board; the
//!   physics and the cameras are in [`hardware`]): drive commands on
//!   `vap/mars/hw/drive`, capture requests on `vap/mars/hw/capture` answered
//!   with three images on `vap/mars/hw/image`, and the sensor stream
//!   (odometry, IMU, mast, fault) on `vap/mars/hw/sensors`;
//! - publishes the truth on the evaluation keys only: the rover's true pose on
//!   `vap/mars/eval/pose` and the site on `vap/mars/eval/site`;
//! - sends heartbeats home through the link, and at the scenario's acquisition
//!   time renders the orbiter's stereo pair of the rover's area and sends both
//!   images (pixels and metadata) to Earth through the link;
//! - writes the rover's true poses to `truth-track.csv` in the run folder, for
//!   the launcher's evaluation (`vap_record::truth`: the simulated Mars writing
//!   its own truth; no segment reads it).

pub mod hardware;

use std::sync::Arc;

use anyhow::Context as _;
use vap_clock::{MissionDuration, MissionTime, Periodic, ScaledClock, SharedClock};
use vap_config::OrbiterConfig;
use vap_net::{Inbox, Outbox};
use vap_protocol::keys::{self, Direction};
use vap_protocol::{Message, MessageKind, Node};

use hardware::Hardware;

/// Runs orbiter-sim until asked to stop.
pub async fn run(config: OrbiterConfig) -> anyhow::Result<()> {
    let clock: SharedClock = Arc::new(ScaledClock::new(config.common.clock).context("orbiter-sim clock")?);
    let site = Arc::new(hardware::site_for(&config.world, config.common.seed).context("orbiter-sim: the site")?);
    let start = config.rover.start;
    let mut hw = Hardware::new(
        site.clone(),
        (start.x_m, start.y_m, start.yaw_deg.to_radians()),
        config.world,
        config.common.seed,
        clock.now(),
    )
    .context("orbiter-sim: placing the rover")?;

    let session =
        vap_net::join("orbiter-sim", "mars", &config.net).await.context("orbiter-sim: joining the Mars network")?;
    let outbox = Outbox::new(session.clone(), Node::OrbiterSim, clock.clone());
    let mut drives = Inbox::subscribe(&session, keys::HW_DRIVE, &[MessageKind::Drive]).await?;
    let mut captures = Inbox::subscribe(&session, keys::HW_CAPTURE, &[MessageKind::CaptureRequest]).await?;
    let mut stats = Inbox::subscribe(&session, keys::LINK_STATS, &[MessageKind::LinkStats]).await?;
    vap_net::await_link(&mut stats, "orbiter-sim", std::time::Duration::from_secs(30)).await?;
    drop(stats);
    let started = clock.now();
    // The physics starts now: nothing happened before the run began.
    hw.advance(started);
    vap_net::announce_ready("orbiter-sim", started);
    tracing::info!(%started, pose = ?hw.truth(), site_seed = site.config().seed, "orbiter-sim ready");

    let mut track =
        vap_record::truth::TruthTrackWriter::create(&config.common.run_dir.join(vap_record::truth::TRUTH_TRACK))?;
    let o = config.orbiter;
    let mut heartbeat = Periodic::new(started, MissionDuration::from_secs_f64(o.heartbeat_period_s));
    let mut site_truth = Periodic::new(started, MissionDuration::from_secs_f64(60.0));
    let image_at = MissionTime::from_secs_f64(o.image_at_s);
    let mut imaging_started = false;
    let (done_tx, mut done_rx) = tokio::sync::mpsc::unbounded_channel::<(&'static str, anyhow::Result<Vec<Message>>)>();
    let down = |kind| keys::carried_key(Direction::Downlink, kind);
    // One signal future for the whole run: a SIGTERM that arrives while the loop
    // is busy (sensor traffic keeps it so) is not missed between two selects.
    let mut shutdown = vap_net::shutdown();
    loop {
        let now = clock.now();
        for (key, body) in hw.advance(now) {
            track.record(now.as_secs_f64(), &body)?;
            outbox.send(key, body).await?;
        }
        if heartbeat.take(now) {
            outbox.send(&down(MessageKind::Heartbeat), Message::Heartbeat { node: Node::OrbiterSim, started }).await?;
        }
        if site_truth.take(now) {
            outbox.send(keys::EVAL_SITE, hw.truth_site()).await?;
        }
        if !imaging_started && now >= image_at {
            imaging_started = true;
            let (site, o, tx) = (site.clone(), o, done_tx.clone());
            let centre = (start.x_m, start.y_m);
            let prefix = format!("orbiter-{}", config.common.seed);
            tokio::task::spawn_blocking(move || {
                let r = hardware::orbiter_pair(&site, &o, centre, &prefix, now).context("rendering the orbiter pair");
                let _ = tx.send(("orbiter", r));
            });
            tracing::info!(%now, size = o.image_size, gsd_m = o.gsd_m, "orbiter acquiring its stereo pair");
        }
        let mut wake = heartbeat.next().min(site_truth.next()).min(hw.next_sensors());
        if !imaging_started {
            wake = wake.min(image_at);
        }
        tokio::select! {
            received = drives.recv() => {
                let Some(received) = received else { anyhow::bail!("orbiter-sim: the Mars network session closed") };
                if let Ok((_, env)) = received
                    && let Message::Drive { command } = env.body
                {
                    let now = clock.now();
                    for (key, body) in hw.command(command, now) {
                        track.record(now.as_secs_f64(), &body)?;
                        outbox.send(key, body).await?;
                    }
                }
            }
            received = captures.recv() => {
                let Some(received) = received else { anyhow::bail!("orbiter-sim: the Mars network session closed") };
                if let Ok((_, env)) = received
                    && let Message::CaptureRequest { request_id, pan_deg, tilt_deg, size_px } = env.body
                {
                    match hw.capture(request_id, pan_deg, tilt_deg, size_px) {
                        Ok(job) => {
                            let tx = done_tx.clone();
                            tokio::task::spawn_blocking(move || {
                                let _ = tx.send(("capture", job.render().context("rendering the mast cameras")));
                            });
                        }
                        Err(e) => tracing::warn!(error = %e, "capture request refused"),
                    }
                }
            }
            Some((what, result)) = done_rx.recv() => {
                match result {
                    Ok(messages) => {
                        for body in messages {
                            let key = match body.kind() {
                                MessageKind::ImageProduct => down(MessageKind::ImageProduct),
                                _ => keys::HW_IMAGE.to_string(),
                            };
                            if let Message::ImageProduct { meta, pixels } = &body {
                                tracing::info!(product = %meta.product_id, bytes = pixels.len(), "orbiter image product sent");
                            }
                            outbox.send(&key, body).await?;
                        }
                    }
                    Err(e) => tracing::error!(what, error = %format!("{e:#}"), "rendering failed"),
                }
            }
            _ = vap_net::sleep_until(clock.as_ref(), wake) => {}
            _ = &mut shutdown => break,
        }
    }
    tracing::info!(now = %clock.now(), pose = ?hw.truth(), travelled_m = hw.travelled_m(), "orbiter-sim stopping on request");
    track.flush()?;
    vap_net::leave(session, "orbiter-sim").await?;
    Ok(())
}
