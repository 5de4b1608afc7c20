//! The simulated Mars as a process: the orbiter (and, with the world
//! simulator, the rover's hardware).
//!
//! For now [`run`] joins the Mars network, sends heartbeats home through the
//! link, and announces the orbiter's stereo image products of the rover's area
//! at the scenario's acquisition time (metadata; the pixels come with the world
//! simulator).

use std::sync::Arc;

use anyhow::Context as _;
use vap_clock::{MissionDuration, MissionTime, ScaledClock, SharedClock};
use vap_config::OrbiterConfig;
use vap_net::Outbox;
use vap_protocol::keys::{self, Direction};
use vap_protocol::{ImageMeta, Message, MessageKind, Node};

/// Runs orbiter-sim until asked to stop.
pub async fn run(config: OrbiterConfig) -> anyhow::Result<()> {
    let clock: SharedClock = Arc::new(ScaledClock::new(config.common.clock).context("orbiter-sim clock")?);
    let session = vap_net::open(&config.net).await.context("orbiter-sim: joining the Mars network")?;
    let outbox = Outbox::new(session.clone(), Node::OrbiterSim, clock.clone());
    let linked = vap_net::wait_for(&session, keys::LINK_STATS, std::time::Duration::from_secs(30)).await?;
    anyhow::ensure!(linked, "orbiter-sim: no link statistics on the Mars network within 30 s");
    let started = clock.now();
    println!("READY orbiter-sim {started}");

    let o = config.orbiter;
    let heartbeat_period = MissionDuration::from_secs_f64(o.heartbeat_period_s);
    let image_at = MissionTime::from_secs_f64(o.image_at_s);
    let mut next_heartbeat = started;
    let mut imaged = false;
    let down = |kind| keys::carried_key(Direction::Downlink, kind);
    loop {
        let now = clock.now();
        if now >= next_heartbeat {
            outbox.send(&down(MessageKind::Heartbeat), Message::Heartbeat { node: Node::OrbiterSim, started }).await?;
            while next_heartbeat <= now {
                next_heartbeat += heartbeat_period;
            }
        }
        if !imaged && now >= image_at {
            for view in [1u8, 2] {
                let meta = ImageMeta {
                    product_id: format!("orbiter-{}-view{view}", config.common.seed),
                    view,
                    width: o.image_size,
                    height: o.image_size,
                    gsd_m: o.gsd_m,
                    acquired: now,
                };
                tracing::info!(product = %meta.product_id, "image product announced");
                outbox
                    .send(&down(MessageKind::ImageProduct), Message::ImageProduct { meta, pixels: Vec::new() })
                    .await?;
            }
            imaged = true;
        }
        let wake = if imaged { next_heartbeat } else { next_heartbeat.min(image_at) };
        tokio::select! {
            _ = vap_clock::sleep_until(clock.as_ref(), wake) => {}
            _ = vap_net::shutdown_signal() => break,
        }
    }
    tracing::info!(now = %clock.now(), "orbiter-sim stopping on request");
    session.close().await.map_err(|e| anyhow::anyhow!("closing the session: {e}"))?;
    Ok(())
}
