//! The Earth operator station.
//!
//! [`run`] joins the Earth network, waits for the link, builds the site map
//! when the orbiter's pair arrives, plans the teleprogram on it when the
//! mission gives goals (or takes the one the operator wrote), validates it
//! (before it leaves Earth), uploads it, and records everything that comes
//! back (the acknowledgement, task events, telemetry, data, heartbeats) with
//! its mission time of sending and of arrival. It announces the mission's
//! outcome as soon as it is known and records until it is stopped. The
//! decisions are in [`core`], a state machine driven by mission time and
//! arrivals, with no network; the map and the planning run on blocking threads
//! ([`map`], [`planning`]).
//!
//! Uploads go up through the reliable transport (`vap-transport`, see
//! [`uplink`]); what the rover sends reliably (its acknowledgements, task
//! events, data) is delivered once and in order per stream, stored with the
//! transport's state in one transaction ([`store::Store::received_all`]) and
//! only then acknowledged; copies are recorded as duplicates in
//! `earth-records.jsonl` and not acted on. A station restarted on its run
//! folder goes on from its store: the transport's state, the programs and
//! their status, the outcome if it was known, and the site map it had built
//! (reloaded from the run folder, [`map::reload`], so that it plans again
//! without a new orbiter pair). In operator mode
//! (`operator_mode`) it plans and uploads nothing by itself: an operator does
//! both through the API ([`api`]). Every record it stores is mirrored as JSON
//! for outside watchers ([`watch`]).

pub mod api;
pub mod core;
pub mod map;
pub mod planning;
pub mod products;
pub mod record;
pub mod store;
pub mod uplink;
pub mod watch;

use std::sync::Arc;

use anyhow::Context as _;
use vap_clock::{MissionTime, ScaledClock, SharedClock};
use vap_config::EarthConfig;
use vap_net::{Inbox, Outbox};
use vap_protocol::keys::{self, Direction};
use vap_protocol::{AckOutcome, Envelope, Message, MessageKind, Node, TaskEventKind};
use vap_transport::{Endpoint, Received, TransportConfig};

use crate::core::{Action, Plan, Station};
use record::{Outcome, Recorder};
use vap_mapping::site_map::SiteMap;
use vap_record::{MapEvent, MapState, PlanEvent};

/// The name of the transport's state in the store's journal.
pub const TRANSPORT_JOURNAL: &str = "transport";

/// Runs the Earth station until it is asked to stop (SIGTERM or Ctrl-C).
///
/// As soon as the mission's outcome is known (the program's completion or
/// its rejection reached Earth, or the mission timed out) it prints one line
/// `OUTCOME <json>` on standard output and goes on recording: what the rover
/// and the orbiter sent before the end of the mission is still on its way,
/// and the launcher stops the station only once the link has delivered it.
/// Returns the outcome (`Stopped` if none was known at the stop).
pub async fn run(config: EarthConfig) -> anyhow::Result<Outcome> {
    if let Some(p) = &config.teleprogram {
        p.validate().context("the teleprogram is invalid: not uploaded")?;
    }
    let key = config.operator_key().map_err(anyhow::Error::msg).context("earth-station configuration")?;
    let clock: SharedClock = Arc::new(ScaledClock::new(config.common.clock).context("earth-station clock")?);
    // The store and the API first: the API line comes before the LISTENING line.
    let run_dir = &config.common.run_dir;
    let store = store::Store::open(&run_dir.join(store::FILE_NAME))?;
    let mut transport: Endpoint<Envelope> = match store.journal(TRANSPORT_JOURNAL)? {
        Some(bytes) => Endpoint::from_state_bytes(TransportConfig::default(), &bytes)
            .context("earth-station: the transport state in the store")?,
        None => Endpoint::new(TransportConfig::default()),
    };
    transport.set_rate_bps(match config.link.uplink.bandwidth_bps {
        vap_config::link::Bandwidth::BitsPerSecond(b) => Some(b),
        vap_config::link::Bandwidth::Unlimited => None,
    });
    let light_time = vap_link::model::LightTime::from_config(&config.link.light_time);
    // What the station concluded before a restart, if anything.
    let restored = restored(&store, config.teleprogram.as_ref().map(|p| p.id.as_str()))?;
    // The site map it had built before a restart (reloaded from the run folder),
    // and whether it had planned and uploaded its own program on it.
    let map_before = store.site_map_report()?;
    let planned_before = store
        .programs()?
        .iter()
        .any(|r| r.source == store::ProgramSource::Automatic && r.status != store::ProgramStatus::Stored);
    let (upload_tx, mut upload_rx) = tokio::sync::mpsc::channel::<api::UploadOrder>(16);
    let mission = api::MissionContext {
        link: config.link.clone(),
        earth: config.earth.clone(),
        rover_start: config.rover_start,
        deadline: MissionTime::from_secs_f64(config.timeout_s),
    };
    let hub = Arc::new(api::Hub::new(store, clock.clone(), run_dir, upload_tx)?.with_mission(mission));
    let tokens = api::Tokens::new(&config.api.operator_token, &config.api.viewer_token);
    let url = api::serve(api::ApiState { hub: hub.clone(), tokens }).await.context("earth-station: serving the API")?;
    println!("{}", vap_config::ProcessLine::Api(url));
    let session = vap_net::join("earth-station", "earth", &config.net)
        .await
        .context("earth-station: joining the Earth network")?;
    let outbox = Outbox::new(session.clone(), Node::EarthStation, clock.clone());
    let mut downlink = Inbox::subscribe(&session, keys::DOWNLINK_ALL, keys::carried_kinds(Direction::Downlink))
        .await
        .context("earth-station: subscribing to the downlink")?;
    // Present from here on (and until `run` returns): the link hands over the
    // downlink only while the station is there to take it, and keeps what
    // arrives before (the orbiter's pair, early telemetry) until it is.
    let presence = vap_net::declare_presence(&session, keys::EARTH_STATION_PRESENT)
        .await
        .context("earth-station: declaring its presence")?;
    let mut stats = Inbox::subscribe(&session, keys::LINK_STATS, &[MessageKind::LinkStats]).await?;
    vap_net::await_link(&mut stats, "earth-station", std::time::Duration::from_secs(30)).await?;
    vap_net::announce_ready("earth-station", clock.now());

    let mut recorder = Recorder::open(&config.common.run_dir.join("earth-records.jsonl"))?;
    let mut station = Station::new(Plan {
        program: config.teleprogram.clone(),
        upload_at: MissionTime::from_secs_f64(config.earth.upload_at_s),
        deadline: MissionTime::from_secs_f64(config.timeout_s),
        automatic: !config.operator_mode,
    });
    if config.operator_mode {
        tracing::info!("operator mode: nothing is uploaded until an operator uploads through the API");
    }
    let mut restored_actions = station.restore(restored);
    let mut shutdown = vap_net::shutdown();
    // The site map is built (or reloaded) on a blocking thread; its result comes back here.
    let (map_tx, mut map_rx) = tokio::sync::mpsc::unbounded_channel::<MapResult>();
    // So is the planning.
    let (plan_tx, mut plan_rx) = tokio::sync::mpsc::unbounded_channel::<Result<Planned, String>>();
    let mut map_status = MapState::Missing;
    let mut ctx = Ctx {
        outbox: &outbox,
        map_tx: &map_tx,
        plan_tx: &plan_tx,
        map: None,
        config: &config,
        run_dir: &config.common.run_dir,
        clock: &clock,
        hub: &hub,
        key: &key,
        transport,
    };
    for action in restored_actions.drain(..) {
        act(action, &mut ctx, &mut recorder, &mut map_status).await?;
    }
    if let Some(report) = map_before {
        // Restarted: the map it built is in the run folder (a new pair builds nothing meanwhile).
        station.map_reloading();
        let (tx, dir) = (map_tx.clone(), config.common.run_dir.clone());
        tokio::task::spawn_blocking(move || {
            let _ = tx.send(MapResult::Reloaded(map::reload(&dir, report)));
        });
    }

    loop {
        let now = clock.now();
        ctx.transport.set_light_time(light_time.at(now).as_secs_f64());
        for action in station.tick(now) {
            act(action, &mut ctx, &mut recorder, &mut map_status).await?;
        }
        // What the rover has not acknowledged in time goes again.
        let again = ctx.transport.due(now);
        if !again.is_empty() {
            // Journalled (on a blocking thread) before they leave again.
            let state = ctx.transport.state_bytes();
            hub.blocking(move |s| s.set_journal(TRANSPORT_JOURNAL, &state)).await?;
        }
        for (r, first) in again {
            let key = keys::carried_key(Direction::Uplink, first.kind);
            let env = outbox.send_reliable(&key, first.body, r).await?;
            tracing::info!(kind = env.kind.name(), stream = ?r.stream, seq = r.seq, "sent again: not acknowledged in time");
            recorder.sent(&env)?;
        }
        let mut wake = station.next_deadline().unwrap_or(MissionTime(i64::MAX));
        if let Some(d) = ctx.transport.next_deadline() {
            wake = wake.min(d.max(now + vap_clock::MissionDuration::from_millis(1)));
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
                for env in arrival(env, arrived, &mut ctx.transport, &hub, &session, &mut recorder).await? {
                    log_received(&env, arrived);
                    if matches!(env.body, Message::DataProduct { .. }) {
                        let (dir, body) = (run_dir.to_path_buf(), env.body.clone());
                        match tokio::task::spawn_blocking(move || products::write(&dir, &body)).await {
                            Ok(Some(Ok(path))) => tracing::info!(path = %path.display(), "product written"),
                            Ok(Some(Err(e))) => tracing::warn!(error = %e, "product not written (it is in the store)"),
                            Ok(None) => {}
                            Err(e) => tracing::error!(error = %e, "the product writer failed"),
                        }
                    }
                    for action in station.received(&env) {
                        act(action, &mut ctx, &mut recorder, &mut map_status).await?;
                    }
                }
                // Acknowledged once stored (`arrival` stored it with the transport's state).
                if let Some(streams) = ctx.transport.take_ack() {
                    let key = keys::carried_key(Direction::Uplink, MessageKind::TransportAck);
                    let env = outbox.send(&key, Message::TransportAck { streams }).await?;
                    recorder.sent(&env)?;
                }
            }
            Some(Ok((_key, env))) = stats.recv() => {
                let record = hub.received(&env, clock.now()).await?;
                watch::mirror(&session, &record).await;
            }
            Some(order) = upload_rx.recv() => {
                let result = uplink::upload(&hub, &key, &outbox, &mut ctx.transport, &order.id).await;
                if let Ok((env, _)) = &result {
                    recorder.sent(env)?;
                }
                // The operator may have gone; the upload stands.
                let _ = order.reply.send(result.map(|(_, row)| row));
            }
            Some(result) = map_rx.recv() => {
                let now = clock.now();
                let actions = match result {
                    MapResult::Reloaded(Ok(map)) => {
                        tracing::info!(%now, posts = ?map.report.posts, "site map reloaded from the run folder (built before the restart)");
                        map_status = MapState::Ready;
                        let map = Arc::new(map);
                        hub.set_site_map(map.clone());
                        ctx.map = Some(map);
                        station.map_reloaded(Ok(()), planned_before)
                    }
                    MapResult::Reloaded(Err(e)) => {
                        tracing::warn!(%now, error = %format!("{e:#}"), "the site map built before the restart could not be reloaded: the next orbiter pair builds it again");
                        station.map_reloaded(Err(format!("{e:#}")), planned_before)
                    }
                    MapResult::Built(Ok(map)) => {
                        let report = &map.report;
                        tracing::info!(%now, craters = report.craters, rocks = report.rocks, known = report.known_fraction, "site map ready");
                        recorder.map(MapEvent::Ready(Box::new(report.clone())), now)?;
                        hub.map_ready(report).await?;
                        map_status = MapState::Ready;
                        let map = Arc::new(map);
                        hub.set_site_map(map.clone());
                        ctx.map = Some(map);
                        station.map_done(Ok(()))
                    }
                    MapResult::Built(Err(e)) => {
                        tracing::error!(%now, error = %format!("{e:#}"), "the site map could not be built");
                        recorder.map(MapEvent::Failed { error: format!("{e:#}") }, now)?;
                        map_status = MapState::Failed;
                        station.map_done(Err(format!("{e:#}")))
                    }
                };
                for action in actions {
                    act(action, &mut ctx, &mut recorder, &mut map_status).await?;
                }
            }
            Some(result) = plan_rx.recv() => {
                let now = clock.now();
                let program = match result {
                    Ok(planned) => {
                        tracing::info!(%now, program = %planned.program.id, tasks = planned.program.tasks.len(), upload_bytes = planned.detail["uplink"]["upload_bytes"].as_u64(), "teleprogram planned");
                        let files: Vec<String> = serde_json::from_value(planned.detail["files"].clone()).unwrap_or_default();
                        hub.add_map_files(&files).await?;
                        recorder.plan(PlanEvent::Ready(planned.detail), now)?;
                        Ok(planned.program)
                    }
                    Err(reason) => {
                        tracing::error!(%now, %reason, "no teleprogram could be planned: nothing is uploaded");
                        recorder.plan(PlanEvent::Failed { error: reason.clone() }, now)?;
                        Err(reason)
                    }
                };
                for action in station.planned(program) {
                    act(action, &mut ctx, &mut recorder, &mut map_status).await?;
                }
            }
            _ = vap_net::sleep_until(clock.as_ref(), wake) => {}
            _ = &mut shutdown => {
                tracing::info!(now = %clock.now(), "earth-station stopping on request");
                break;
            }
        }
    }
    let outcome = station.outcome().cloned().unwrap_or(Outcome::Stopped);
    if map_status == MapState::Missing {
        tracing::warn!("no site map: the orbiter's pair never arrived whole");
    }
    recorder.finish(&outcome, map_status, downlink.malformed(), clock.now())?;
    drop(presence);
    vap_net::leave(session, "earth-station").await?;
    Ok(outcome)
}

/// What an arrival from the downlink gives the station to act on: a best-effort
/// message as it is, a reliable one once in order (and never twice), an
/// acknowledgement of its uploads nothing (it only frees them). Everything that
/// arrives is recorded in `earth-records.jsonl` (copies as duplicates); what is
/// delivered is stored, with the transport's state when it came reliably.
async fn arrival(
    env: Envelope,
    arrived: MissionTime,
    transport: &mut Endpoint<Envelope>,
    hub: &api::Hub,
    session: &vap_net::Session,
    recorder: &mut Recorder,
) -> anyhow::Result<Vec<Envelope>> {
    if let Message::TransportAck { streams } = &env.body {
        recorder.received(&env, arrived)?;
        if transport.acknowledged(streams) > 0 {
            let state = transport.state_bytes();
            hub.blocking(move |s| s.set_journal(TRANSPORT_JOURNAL, &state)).await?;
        }
        return Ok(Vec::new());
    }
    let Some(r) = env.reliable else {
        recorder.received(&env, arrived)?;
        let record = hub.received(&env, arrived).await?;
        watch::mirror(session, &record).await;
        return Ok(vec![env]);
    };
    let outcome = transport.receive(r, env.clone());
    if outcome == Received::Duplicate {
        recorder.duplicate(&env, arrived)?;
        return Ok(Vec::new());
    }
    recorder.received(&env, arrived)?;
    let delivered: Vec<Envelope> = match outcome {
        Received::Delivered(d) => d.into_iter().map(|(_, e)| e).collect(),
        Received::Held => Vec::new(),
        Received::OutOfWindow | Received::Duplicate => {
            tracing::warn!(stream = ?r.stream, seq = r.seq, "downlink too far ahead: dropped, to come again");
            return Ok(Vec::new());
        }
    };
    // Stored with the transport's state (on a blocking thread) before the caller acknowledges them.
    for record in hub.received_all(delivered.clone(), arrived, (TRANSPORT_JOURNAL, transport.state_bytes())).await? {
        watch::mirror(session, &record).await;
    }
    Ok(delivered)
}

/// What the store says the station concluded before it restarted: the
/// outcome of the mission's program (the given program's id, or the one the
/// station planned and stored itself).
fn restored(store: &store::Store, given: Option<&str>) -> anyhow::Result<Option<Outcome>> {
    let rows = store.programs()?;
    let row = match given {
        Some(id) => rows.iter().find(|r| r.id == id),
        None => rows.iter().find(|r| r.source == store::ProgramSource::Automatic),
    };
    let Some(row) = row else { return Ok(None) };
    Ok(match row.status {
        store::ProgramStatus::Completed => Some(Outcome::Completed {
            completed: row.tasks_completed.unwrap_or(0),
            failed: row.tasks_failed.unwrap_or(0),
        }),
        store::ProgramStatus::Rejected => Some(Outcome::Rejected { reason: row.reason.clone().unwrap_or_default() }),
        _ => None,
    })
}

/// The site map, from the orbiter's pair or reloaded after a restart.
enum MapResult {
    /// Built from the pair.
    Built(anyhow::Result<SiteMap>),
    /// Reloaded from the run folder: the map built before the station restarted.
    Reloaded(anyhow::Result<SiteMap>),
}

/// A program planned on the map, and what to record of it.
struct Planned {
    program: vap_protocol::Teleprogram,
    detail: serde_json::Value,
}

/// What the actions act on.
struct Ctx<'a> {
    outbox: &'a Outbox,
    map_tx: &'a tokio::sync::mpsc::UnboundedSender<MapResult>,
    plan_tx: &'a tokio::sync::mpsc::UnboundedSender<Result<Planned, String>>,
    /// The site map, once built.
    map: Option<Arc<SiteMap>>,
    config: &'a EarthConfig,
    run_dir: &'a std::path::Path,
    clock: &'a SharedClock,
    hub: &'a api::Hub,
    key: &'a vap_protocol::signing::OperatorKey,
    /// The station's end of the reliable transport.
    transport: Endpoint<Envelope>,
}

/// Plans the program on the map, checks that the uplink can carry it before the
/// deadline, and writes the routes and the program into the run folder.
fn plan(map: &SiteMap, config: &EarthConfig, now: MissionTime) -> Result<Planned, String> {
    let start = [config.rover_start.x_m, config.rover_start.y_m];
    let planned = planning::plan_program(&map.dem, &map.layers, start, &config.earth, &config.earth.routes)
        .map_err(|e| e.to_string())?;
    let sent = now.max(MissionTime::from_secs_f64(config.earth.upload_at_s));
    let deadline = MissionTime::from_secs_f64(config.timeout_s);
    let uplink = planning::check_uplink(&planned.program, &config.link, sent, deadline).map_err(|e| e.to_string())?;
    let files = planning::write_products(&config.common.run_dir, &map.dem, &planned).map_err(|e| format!("{e:#}"))?;
    let detail = serde_json::json!({
        "program": planned.program.id,
        "tasks": planned.program.tasks.len(),
        "legs": planned.legs.iter().map(|l| &l.routes).collect::<Vec<_>>(),
        "uplink": uplink,
        "files": files,
    });
    Ok(Planned { program: planned.program, detail })
}

/// Carries out one of the core's actions.
async fn act(
    action: Action,
    ctx: &mut Ctx<'_>,
    recorder: &mut Recorder,
    map_status: &mut MapState,
) -> anyhow::Result<()> {
    match action {
        Action::BuildMap(pair) => {
            let now = ctx.clock.now();
            let views: Vec<String> = pair.views.iter().map(|(m, _)| m.product_id.clone()).collect();
            tracing::info!(%now, ?views, "orbiter pair received: building the site map");
            recorder.map(MapEvent::PairReceived { views }, now)?;
            *map_status = MapState::Building;
            let (tx, dir) = (ctx.map_tx.clone(), ctx.run_dir.to_path_buf());
            tokio::task::spawn_blocking(move || {
                let _ = tx.send(MapResult::Built(map::build(&pair, &dir)));
            });
        }
        Action::PlanProgram => {
            let now = ctx.clock.now();
            let Some(map) = ctx.map.clone() else {
                anyhow::bail!("earth-station: planning asked for before the map was ready");
            };
            tracing::info!(%now, goals = ctx.config.earth.goals.len(), "planning the teleprogram on the site map");
            let (tx, config) = (ctx.plan_tx.clone(), ctx.config.clone());
            tokio::task::spawn_blocking(move || {
                let _ = tx.send(plan(&map, &config, now));
            });
        }
        Action::Upload(program) => {
            // The same path as the operator's upload: stored, signed, sent.
            if ctx.hub.store_automatic(&program).await? {
                let (env, _) = uplink::upload(ctx.hub, ctx.key, ctx.outbox, &mut ctx.transport, &program.id).await?;
                recorder.sent(&env)?;
            } else {
                tracing::warn!(program = %program.id, "already uploaded before this station started: not again");
            }
        }
        Action::Announce(outcome) => {
            if outcome == Outcome::Timeout {
                tracing::warn!("mission timed out before the program completed");
            }
            announce(outcome)?;
        }
    }
    Ok(())
}

/// The log line of a message from the downlink.
fn log_received(env: &vap_protocol::Envelope, arrived: MissionTime) {
    match &env.body {
        Message::TeleprogramAck { program_id, sequence, outcome: AckOutcome::Rejected { task_index, reason } } => {
            tracing::warn!(%program_id, sequence, ?task_index, %reason, "teleprogram rejected on board");
        }
        Message::TeleprogramAck { program_id, sequence, outcome: AckOutcome::Accepted } => {
            tracing::info!(%program_id, sequence, sent = %env.sent, %arrived, "teleprogram accepted on board");
        }
        Message::TaskEvent { event: TaskEventKind::ProgramCompleted { completed, failed }, program_id, .. } => {
            tracing::info!(%program_id, completed, failed, sent = %env.sent, %arrived, "program completed");
        }
        Message::TaskEvent { task_id, event, .. } => {
            tracing::info!(%task_id, ?event, sent = %env.sent, %arrived, "task event");
        }
        _ => {}
    }
}

/// Prints the `OUTCOME <json>` line the launcher follows.
fn announce(outcome: Outcome) -> anyhow::Result<()> {
    println!("{}", vap_config::ProcessLine::Outcome(serde_json::to_string(&outcome)?));
    Ok(())
}
