//! The mission recorder: an observer on both networks that writes
//! `mission.mcap` in the run folder (Foxglove's schemas, JSON encoding; see
//! [`topics`] for what goes where).
//!
//! It is evaluation infrastructure, not a segment: it reads the simulator's
//! truth (`vap/mars/eval/pose`) beside what the segments say, and nothing
//! reads what it writes during the run. [`run`] wires [`topics::entries`] (a
//! plain function) to the two sessions and the file: it writes the chunk
//! being filled every `flush_period_s` of mission time, so a recording killed
//! mid-run is readable up to its last whole chunk, and the summary at the stop.
//! The Earth station's DEM goes in once its `dem.tif` is in the run folder.

pub mod topics;

use std::path::Path;
use std::sync::Arc;

use anyhow::Context as _;
use vap_clock::{MissionDuration, MissionTime, Periodic, ScaledClock, SharedClock};
use vap_config::RecorderConfig;
use vap_net::Inbox;
use vap_protocol::MessageKind;
use vap_record::foxglove;
use vap_record::mcap_file::McapWriter;

use crate::topics::{Entry, Network};

/// Writes one entry logged at `log_time` (published at its own stamp).
pub fn write_entry(out: &mut McapWriter, entry: &Entry, log_time: MissionTime) -> Result<(), vap_record::RecordError> {
    match entry {
        Entry::Pose(topic, m) => out.write(topic, m, log_time, m.timestamp.mission_time()),
        Entry::Image(topic, m) => out.write(topic, m, log_time, m.timestamp.mission_time()),
        Entry::Calibration(topic, m) => out.write(topic, m, log_time, m.timestamp.mission_time()),
        Entry::Log(topic, m) => out.write(topic, m, log_time, m.timestamp.mission_time()),
        Entry::Stats(topic, m) => out.write(topic, m, log_time, m.timestamp.mission_time()),
    }
}

/// The DEM in `run_dir` as a grid, once `dem.tif` is there and whole (None before).
fn dem_grid(run_dir: &Path, now: MissionTime) -> Option<foxglove::Grid> {
    let path = run_dir.join("dem.tif");
    if !path.exists() {
        return None;
    }
    // Being written: it does not read yet; the next period will tell.
    let dem = vap_dem::Dem::read_geotiff(&path).ok()?;
    Some(foxglove::dem_grid(&dem, now))
}

/// Runs the recorder until asked to stop (SIGTERM or Ctrl-C).
pub async fn run(config: RecorderConfig) -> anyhow::Result<()> {
    let clock: SharedClock = Arc::new(ScaledClock::new(config.common.clock).context("recorder clock")?);
    let earth =
        vap_net::join("vap-recorder", "earth", &config.earth).await.context("recorder: joining the Earth network")?;
    let mars =
        vap_net::join("vap-recorder", "mars", &config.mars).await.context("recorder: joining the Mars network")?;
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<(Network, String, vap_protocol::Envelope)>();
    for (network, session) in [(Network::Earth, &earth), (Network::Mars, &mars)] {
        for key in topics::subscriptions(network) {
            let mut inbox = Inbox::subscribe(session, key, &MessageKind::ALL)
                .await
                .with_context(|| format!("recorder: subscribing to {key} on the {} network", network.name()))?;
            let tx = tx.clone();
            tokio::spawn(async move {
                while let Some(received) = inbox.recv().await {
                    // A malformed payload is logged by the inbox; nothing to record.
                    if let Ok((key, env)) = received
                        && tx.send((network, key, env)).is_err()
                    {
                        break;
                    }
                }
            });
        }
    }
    drop(tx);
    let path = config.common.run_dir.join(vap_record::MISSION_MCAP);
    let mut out = McapWriter::create(&path)?;
    let mut flush = Periodic::new(clock.now(), MissionDuration::from_secs_f64(config.flush_period_s));
    let mut dem_written = false;
    let mut log_clock = topics::LogClock::default();
    let mut shutdown = vap_net::shutdown();
    vap_net::announce_ready("vap-recorder", clock.now());
    loop {
        tokio::select! {
            biased;
            _ = &mut shutdown => break,
            received = rx.recv() => {
                let Some((network, key, env)) = received else { break };
                let at = log_clock.at(clock.now());
                for entry in topics::entries(network, &key, &env) {
                    write_entry(&mut out, &entry, at)?;
                }
            }
            _ = vap_net::sleep_until(clock.as_ref(), flush.next()) => {
                let now = clock.now();
                if flush.take(now) {
                    if !dem_written && let Some(grid) = dem_grid(&config.common.run_dir, now) {
                        let at = log_clock.at(now);
                        out.write(topics::DEM_TOPIC, &grid, at, now)?;
                        dem_written = true;
                    }
                    out.flush()?;
                }
            }
        }
    }
    // What arrived before the stop.
    while let Ok((network, key, env)) = rx.try_recv() {
        let at = log_clock.at(clock.now());
        for entry in topics::entries(network, &key, &env) {
            write_entry(&mut out, &entry, at)?;
        }
    }
    let now = clock.now();
    if !dem_written && let Some(grid) = dem_grid(&config.common.run_dir, now) {
        out.write(topics::DEM_TOPIC, &grid, log_clock.at(now), now)?;
    }
    let messages = out.messages();
    out.finish()?;
    tracing::info!(%now, messages, path = %path.display(), "recorder stopping");
    vap_net::leave(earth, "vap-recorder (Earth)").await?;
    vap_net::leave(mars, "vap-recorder (Mars)").await?;
    Ok(())
}
