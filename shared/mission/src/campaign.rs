//! `vap campaign`: many seeded missions through the real launcher, scored
//! against the simulator's truth.
//!
//! Mission `i` of a campaign seeded `S` is a default-style planned mission
//! ([`Scenario::default_scenario`]: the orbiter's pair, the Earth station's map
//! and route network, the upload through the link, the rover's execution, the
//! experiment and its data home) with seed and site seed `S + i`, the site's
//! rocks at the campaign's abundance (`world.rock_abundance`), a start near the
//! site's centre on clear ground and one goal 40 to 80 m away in a seeded
//! direction, on clear, gentle ground ([`plan_mission`]). The set-up looks at
//! the simulated site (`vap_terrain`) only to place the start and the goal, as
//! a mission's planners on Earth would pick a reachable target; the rover and
//! the Earth station never see it.
//!
//! Each mission runs through [`crate::simulate::simulate`] into its own run
//! folder `DIR/mission-NN/` (up to `jobs` at once: every process takes its
//! ports from the OS, so runs never meet), not recorded (no `mission.mcap`).
//! It is then scored from its run folder ([`score_mission`]), from the truth
//! only the launcher reads:
//! - `reached`: the rover's TRUE position at the end (the last row of
//!   `truth-track.csv`) within [`REACH_RADIUS_M`] of the goal;
//! - `hazard_contacts`: belly contacts with a rock taller than the clearance in
//!   the truth (fault episodes `belly_contact` of `truth-track.csv`);
//! - `faults`: every fault episode of the chassis in the truth (belly contacts,
//!   tip-overs, leaving the site);
//! - `safe_modes`: the rover's entries into its safe mode as Earth saw them
//!   (each `Failed` task event: a failed task stops the program and leaves the
//!   rover in its safe mode, waiting for Earth);
//! - re-routes: the rover's `Rerouted` task events (where it turned back) and
//!   `Detoured` events (where it left its route round what it saw);
//! - `distance_m`: the true distance travelled; the traverse time runs from the
//!   first to the last true step of motion (stops to look and turn included),
//!   and `mean_speed_m_per_h` is the campaign's distance over its traverse time;
//! - `perception_ms_p50`, `perception_ms_p95`: the on-board compute time of the
//!   rover's looks (its `Perceived` events' `compute_ms`: perception of every
//!   capture of the look, fusion, hazards, check, detour), over all missions;
//!   null when nothing was looked at (a blind campaign);
//! - localisation: at every stop of the rover (its `Localised` task events, one per
//!   look), where its estimate and its dead reckoning alone put it against the true
//!   track at the stop's time ([`crate::evaluation::stop_errors`]): `stops`,
//!   `fixes_applied`, `fixes_refused`, `odometry_applied` (stops whose visual odometry
//!   was taken in), `loc_error_m_p50`, `loc_error_m_p95`,
//!   `loc_error_m_max`, `dr_error_m_p50`, `dr_error_m_p95`, `dr_error_m_max` over all
//!   the campaign's stops (null percentiles without stops: a blind campaign).
//!
//! `DIR/campaign.csv` has one row per mission, `DIR/mission-NN.csv` each
//! mission's events in mission time on Mars (the rover's task events as Earth
//! received them, with their time of arrival, and the truth's faults) and
//! `DIR/mission-NN.png` its map: the Earth station's hillshade, the planned
//! routes, the true track, the goal, the points where the rover re-routed and
//! where the chassis truly faulted. `DIR/campaign.json` is the summary line the command
//! prints last. A mission that fails to start or to run is a row with its
//! error, never the end of the campaign.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

use anyhow::Context as _;
use rand::{Rng as _, SeedableRng as _};
use serde::Serialize;
use vap_clock::Stopwatch;
use vap_config::Scenario;
use vap_config::scenario::{Goal, StartPose};
use vap_protocol::{Message, TaskEventKind};
use vap_record::earth::Body;
use vap_record::truth::{FaultKind, TruthRow, fault_onsets, read_truth_track};
use vap_record::{EarthRecord, read_jsonl};
use vap_terrain::vehicle::{RoverGeometry, check_pose, settle};
use vap_terrain::{Site, SiteConfig};

use crate::evaluation::{LocalisationErrors, StopError, percentile, stop_errors};
use crate::simulate::{SimulateOptions, simulate};

/// A goal is reached when the rover's true position ends this close to it, metres.
pub const REACH_RADIUS_M: f64 = 2.0;
/// The goals' distance from the start, metres (the 40 to 80 m).
pub const GOAL_DISTANCE_M: [f64; 2] = [40.0, 80.0];
/// Margin of the orbiter's image beyond the goal, metres (the map's edge is not planned on).
const IMAGE_MARGIN_M: f64 = 24.0;
/// No rock above the clearance this close to a start or a goal, metres: the belly
/// pan's half-diagonal (0.94 m) and a margin, so the rover can turn in place there.
pub const TURN_CLEAR_M: f64 = 1.2;
/// Mission time allowed for the drive beyond the default mission's own, mission
/// seconds per metre to the goal (15 m/h: a quarter of the speed target, for rovers that stop to look every 2 m on rocky ground).
const TIMEOUT_S_PER_M: f64 = 240.0;
/// A campaign mission's timeout is at least this, mission seconds (the default
/// mission's before 24 Dec, so campaigns stay comparable).
const CAMPAIGN_MIN_TIMEOUT_S: f64 = 14400.0;

/// How to run a campaign.
#[derive(Clone, Debug)]
pub struct CampaignOptions {
    /// How many missions.
    pub missions: u32,
    /// The sites' rock abundance (fraction of the ground covered by rocks).
    pub rock_abundance: f64,
    /// Mission `i` is seeded `seed + i`.
    pub seed: u64,
    /// Missions run at once.
    pub jobs: usize,
    /// Perception off (the blind baseline).
    pub blind: bool,
    /// The campaign's folder (created; must be empty or absent).
    pub out: PathBuf,
    /// Where the process binaries are.
    pub bin_dir: PathBuf,
    /// Distance of the goals from the start, metres (min, max).
    pub goal_distance_m: [f64; 2],
    /// Print progress lines.
    pub progress: bool,
}

/// Where mission `index` starts and goes (from [`plan_mission`]).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MissionPlan {
    /// Index in the campaign, from 0.
    pub index: u32,
    /// The mission's seed and its site's.
    pub seed: u64,
    /// The rover's start, site frame.
    pub start: StartPose,
    /// The goal, site frame, metres.
    pub goal: [f64; 2],
    /// Straight-line distance from start to goal, metres.
    pub goal_distance_m: f64,
}

/// One mission's scores (a row of `campaign.csv`).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct MissionScore {
    /// The run's outcome as the Earth station announced it (JSON), or none.
    pub outcome: Option<String>,
    /// Why the mission could not be run or scored (None: it ran).
    pub error: Option<String>,
    /// The true position at the end within [`REACH_RADIUS_M`] of the goal.
    pub reached: bool,
    /// The true position at the end from the goal, metres.
    pub final_m: Option<f64>,
    /// The true track's closest approach to the goal, metres.
    pub closest_m: Option<f64>,
    /// Belly contacts with rocks in the truth.
    pub hazard_contacts: u32,
    /// Fault episodes of the chassis in the truth.
    pub faults: u32,
    /// Entries into the safe mode as Earth saw them (failed tasks).
    pub safe_modes: u32,
    /// Where the rover re-routed (its `Rerouted` events' branch points and its
    /// `Detoured` events' positions), site frame, metres.
    pub reroutes: Vec<[f64; 2]>,
    /// The compute time of each of its looks, milliseconds.
    pub looks_ms: Vec<f64>,
    /// Each stop's estimate and dead reckoning against the truth.
    pub stops: Vec<StopError>,
    /// True distance travelled, metres.
    pub distance_m: f64,
    /// Mission seconds from the first to the last true motion.
    pub traverse_s: f64,
    /// Wall seconds the run took.
    pub wall_s: f64,
}

/// The campaign's summary: the JSON line `vap campaign` prints last.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CampaignSummary {
    /// Missions run (or tried).
    pub missions: u32,
    /// Missions whose rover truly ended within [`REACH_RADIUS_M`] of its goal.
    pub reached: u32,
    /// Belly contacts with rocks, over all missions (truth).
    pub hazard_contacts: u32,
    /// Safe-mode entries, over all missions (as Earth saw them).
    pub safe_modes: u32,
    /// Chassis fault episodes, over all missions (truth).
    pub faults: u32,
    /// True distance travelled, over all missions, metres.
    pub distance_m: f64,
    /// `distance_m` over the missions' traverse time, metres per hour of mission time
    /// (None: nothing moved).
    pub mean_speed_m_per_h: Option<f64>,
    /// Median on-board compute time of a look, milliseconds (None: nothing was looked at).
    pub perception_ms_p50: Option<f64>,
    /// 95th percentile of the perception cycle, milliseconds (None: as above).
    pub perception_ms_p95: Option<f64>,
    /// The rover's position error at its stops, over all missions (estimate and dead
    /// reckoning alone, against the truth).
    #[serde(flatten)]
    pub localisation: LocalisationErrors,
    /// On-board re-routes, over all missions.
    pub reroutes: u32,
    /// Missions that could not be run or scored (each row of `campaign.csv` says why).
    pub run_failures: u32,
    /// The sites' rock abundance.
    pub rock_abundance: f64,
    /// The first mission's seed.
    pub seed: u64,
    /// Perception off.
    pub blind: bool,
    /// Wall seconds of the whole campaign.
    pub wall_s: f64,
}

/// What a campaign produced.
#[derive(Clone, Debug)]
pub struct CampaignResult {
    /// Each mission's plan and score, in order.
    pub missions: Vec<(MissionPlan, MissionScore)>,
    /// The summary.
    pub summary: CampaignSummary,
}

fn rover_clear(site: &Site, x: f64, y: f64, radius_m: f64, below_m: f64) -> bool {
    let mut clear = true;
    site.rocks_in(x - radius_m, y - radius_m, x + radius_m, y + radius_m, |r| {
        if r.height > below_m && (r.x - x).hypot(r.y - y) < radius_m + r.bound() {
            clear = false;
        }
    });
    clear
}

/// Gentle: the rover settled there has roll and pitch below `max_deg` whatever its heading.
fn gentle(site: &Site, x: f64, y: f64, max_deg: f64, g: &RoverGeometry) -> bool {
    (0..8).all(|k| {
        let p = settle(site, x, y, k as f64 * std::f64::consts::FRAC_PI_4, g);
        p.roll_rad.abs().to_degrees() < max_deg && p.pitch_rad.abs().to_degrees() < max_deg
    })
}

/// The first point of a square spiral of 0.5 m steps around `(x, y)` (at most
/// `reach_m` away) that `ok` accepts.
fn nearest_where(x: f64, y: f64, reach_m: f64, ok: impl Fn(f64, f64) -> bool) -> Option<(f64, f64)> {
    let n = (reach_m / 0.5).ceil() as i32;
    let mut ring: Vec<(i32, i32)> = Vec::new();
    for r in 0..=n {
        ring.clear();
        for i in -r..=r {
            for j in -r..=r {
                if i.abs().max(j.abs()) == r {
                    ring.push((i, j));
                }
            }
        }
        // Nearest first within a ring, in a fixed order.
        ring.sort_by_key(|&(i, j)| (i * i + j * j, i, j));
        for &(i, j) in &ring {
            let (px, py) = (x + 0.5 * i as f64, y + 0.5 * j as f64);
            if ok(px, py) {
                return Some((px, py));
            }
        }
    }
    None
}

/// Mission `index`'s start and goal on its site, each on clear, gentle ground: no
/// rock above the rover's clearance within [`TURN_CLEAR_M`] (room to turn in place)
/// and under 15 degrees of tilt whatever the heading. The start is the nearest such
/// ground to the site's centre, facing the goal; the goal at a seeded distance in
/// `goal_distance_m` and direction from it, moved to the nearest such ground.
pub fn plan_mission(
    index: u32,
    seed: u64,
    rock_abundance: f64,
    goal_distance_m: [f64; 2],
) -> anyhow::Result<MissionPlan> {
    let site = Site::new(SiteConfig::for_run(seed, Some(rock_abundance))).context("the mission's site")?;
    plan_mission_on(&site, index, seed, goal_distance_m)
}

/// [`plan_mission`] on its site already made (`SiteConfig::for_run(seed, ...)`).
pub fn plan_mission_on(site: &Site, index: u32, seed: u64, goal_distance_m: [f64; 2]) -> anyhow::Result<MissionPlan> {
    let g = RoverGeometry::default();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x4341_4d50_4149_474e);
    let bearing = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
    let distance = rng.random_range(goal_distance_m[0]..=goal_distance_m[1]);
    let safe_start = |x: f64, y: f64| {
        rover_clear(site, x, y, TURN_CLEAR_M, g.clearance_m)
            && gentle(site, x, y, 15.0, &g)
            && check_pose(site, &settle(site, x, y, bearing, &g), &g).is_ok()
    };
    let (sx, sy) = nearest_where(0.0, 0.0, 30.0, safe_start)
        .context("no clear ground for the start within 30 m of the site's centre")?;
    let (gx, gy) = (sx + distance * bearing.cos(), sy + distance * bearing.sin());
    let safe_goal =
        |x: f64, y: f64| rover_clear(site, x, y, TURN_CLEAR_M, g.clearance_m) && gentle(site, x, y, 15.0, &g);
    let (gx, gy) = nearest_where(gx, gy, 15.0, safe_goal)
        .with_context(|| format!("no clear, gentle ground within 15 m of the goal ({gx:.1}, {gy:.1})"))?;
    // The start faces the goal as it finally is.
    let yaw = (gy - sy).atan2(gx - sx);
    Ok(MissionPlan {
        index,
        seed,
        start: StartPose { x_m: sx, y_m: sy, yaw_deg: yaw.to_degrees() },
        goal: [gx, gy],
        goal_distance_m: (gx - sx).hypot(gy - sy),
    })
}

/// The scenario of a planned mission: the embedded default mission with the plan's
/// seed, site, start and goal (its experiment and data as the default's), the
/// campaign's rock abundance, an orbiter image wide enough for the goal, and a
/// timeout that leaves the drive time at half the speed target.
pub fn mission_scenario(plan: &MissionPlan, opts: &CampaignOptions) -> anyhow::Result<Scenario> {
    let mut s = Scenario::default_scenario();
    s.name = format!("campaign-{:02}", plan.index);
    s.seed = plan.seed;
    s.world.site_seed = Some(plan.seed);
    s.world.rock_abundance = Some(opts.rock_abundance);
    s.rover.start = plan.start;
    let template = s.earth.goals.first().cloned().context("the default mission has a goal")?;
    // The campaign measures the drive: no worksite model at the goal.
    s.earth.goals = vec![Goal { at: plan.goal, name: Some("goal".into()), worksite_bytes: 0, ..template }];
    // The orbiter's image is centred on the start: wide enough for the goal and a margin.
    let half_m = plan.goal_distance_m + IMAGE_MARGIN_M;
    let px = (2.0 * half_m / s.orbiter.gsd_m / 32.0).ceil() as u32 * 32;
    s.orbiter.image_size = s.orbiter.image_size.max(px);
    // Not the default mission's own bound (which leaves room for a loaded host): the
    // campaign's, the same for every campaign since 20 Dec.
    s.mission.timeout_s = CAMPAIGN_MIN_TIMEOUT_S.max(1500.0 + TIMEOUT_S_PER_M * plan.goal_distance_m);
    if opts.blind {
        s.rover.perceive_every_m = 0.0;
    }
    s.validate().context("the mission's scenario")?;
    Ok(s)
}

/// Scores a mission from its run folder: the truth track (`truth-track.csv`),
/// the Earth station's records and its `summary.json` outcome.
pub fn score_mission(plan: &MissionPlan, run_dir: &Path) -> anyhow::Result<(MissionScore, Vec<EventRow>)> {
    let truth = read_truth_track(&run_dir.join(vap_record::truth::TRUTH_TRACK))?;
    let earth: Vec<EarthRecord> = read_jsonl(&run_dir.join(vap_record::EARTH_RECORDS))?;
    let mut score = MissionScore::default();
    let mut events = Vec::new();
    let from_goal = |r: &TruthRow| (r.x_m - plan.goal[0]).hypot(r.y_m - plan.goal[1]);
    score.final_m = truth.last().map(from_goal);
    score.closest_m = truth.iter().map(from_goal).reduce(f64::min);
    score.reached = score.final_m.is_some_and(|d| d <= REACH_RADIUS_M);
    score.stops = stop_errors(&truth, &earth);
    for r in fault_onsets(&truth) {
        score.faults += 1;
        if r.fault == Some(FaultKind::BellyContact) {
            score.hazard_contacts += 1;
        }
        let name = r.fault.map_or("", FaultKind::name);
        events.push(EventRow {
            t_s: r.t_s,
            received_s: None,
            source: "truth",
            event: "fault".into(),
            task: String::new(),
            x_m: Some(r.x_m),
            y_m: Some(r.y_m),
            detail: name.into(),
        });
    }
    if let (Some(first), Some(last)) = (truth.first(), truth.last()) {
        score.distance_m = last.travelled_m - first.travelled_m;
        let moving: Vec<&TruthRow> =
            truth.windows(2).filter(|w| w[1].travelled_m > w[0].travelled_m).map(|w| &w[1]).collect();
        let began = truth.windows(2).find(|w| w[1].travelled_m > w[0].travelled_m).map(|w| w[0].t_s);
        if let (Some(t0), Some(end)) = (began, moving.last()) {
            score.traverse_s = end.t_s - t0;
        }
    }
    for r in &earth {
        let EarthRecord::Received {
            sent_s,
            received_s,
            body: Body::Message(Message::TaskEvent { task_id, event, .. }),
            ..
        } = r
        else {
            continue;
        };
        let (name, detail, at) = match event {
            TaskEventKind::Started => ("started", String::new(), None),
            TaskEventKind::Completed => ("completed", String::new(), None),
            TaskEventKind::Failed { reason } => {
                score.safe_modes += 1;
                ("failed", reason.clone(), None)
            }
            TaskEventKind::Rerouted { from_route, to_route, via_m, reason } => {
                score.reroutes.push(*via_m);
                ("rerouted", format!("{from_route} -> {to_route}: {reason}"), Some(*via_m))
            }
            TaskEventKind::Perceived { at_m, views, clear_m, blocked_by, compute_ms, known_posts } => {
                score.looks_ms.push(*compute_ms);
                let blocked = blocked_by.as_ref().map(|b| format!(", blocked by {b}")).unwrap_or_default();
                (
                    "perceived",
                    format!(
                        "{views} capture(s), {compute_ms:.0} ms, clear {clear_m:.1} m, {known_posts} posts known{blocked}"
                    ),
                    Some(*at_m),
                )
            }
            TaskEventKind::Detoured { at_m, blocked_at_m, by, rejoin_m, length_m } => {
                score.reroutes.push(*at_m);
                let detail = format!(
                    "round {by} at ({:.1}, {:.1}): {length_m:.1} m to ({:.1}, {:.1})",
                    blocked_at_m[0], blocked_at_m[1], rejoin_m[0], rejoin_m[1]
                );
                ("detoured", detail, Some(*at_m))
            }
            TaskEventKind::Modelled { product, captures, known_fraction, files, bytes, .. } => (
                "modelled",
                format!(
                    "{product}: {captures} captures, {:.0} % known, {files} files, {bytes} bytes",
                    100.0 * known_fraction
                ),
                None,
            ),
            TaskEventKind::Transmitted { product, files, bytes, withheld } => {
                ("transmitted", format!("{product}: {files} files, {bytes} bytes, {} withheld", withheld.len()), None)
            }
            TaskEventKind::Localised { at_m, dead_reckoning_m, sigma_m, fix, odometry, .. } => {
                let detail = format!(
                    "+- {sigma_m:.2} m, dead reckoning ({:.2}, {:.2}): {odometry}; {fix}",
                    dead_reckoning_m[0], dead_reckoning_m[1]
                );
                ("localised", detail, Some(*at_m))
            }
            TaskEventKind::ProgramCompleted { completed, failed } => {
                ("program_completed", format!("{completed} completed, {failed} failed"), None)
            }
        };
        events.push(EventRow {
            t_s: *sent_s,
            received_s: Some(*received_s),
            source: "rover",
            event: name.into(),
            task: task_id.clone(),
            x_m: at.map(|p| p[0]),
            y_m: at.map(|p| p[1]),
            detail,
        });
    }
    events.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
    Ok((score, events))
}

/// A row of a mission's event table (`mission-NN.csv`).
#[derive(Clone, Debug, PartialEq)]
pub struct EventRow {
    /// Mission seconds on Mars: when the rover sent its event, of the truth for a fault.
    pub t_s: f64,
    /// Mission seconds of the rover's event's arrival on Earth.
    pub received_s: Option<f64>,
    /// `rover` (a task event, as Earth received it) or `truth` (the simulator's).
    pub source: &'static str,
    /// What happened.
    pub event: String,
    /// The task's id, if any.
    pub task: String,
    /// Where (a re-route's branch point, a fault's true position), site frame.
    pub x_m: Option<f64>,
    /// Where, site frame.
    pub y_m: Option<f64>,
    /// More.
    pub detail: String,
}

/// A CSV field: quoted when it holds a comma, a quote or a line break.
fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) { format!("\"{}\"", s.replace('"', "\"\"")) } else { s.to_string() }
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or(String::new(), |v| format!("{v:.digits$}"))
}

fn write_events(path: &Path, events: &[EventRow]) -> anyhow::Result<()> {
    let mut out = String::from("t_s,received_s,source,event,task,x_m,y_m,detail\n");
    for e in events {
        let _ = writeln!(
            out,
            "{:.1},{},{},{},{},{},{},{}",
            e.t_s,
            opt(e.received_s, 1),
            e.source,
            e.event,
            csv_field(&e.task),
            opt(e.x_m, 2),
            opt(e.y_m, 2),
            csv_field(&e.detail)
        );
    }
    std::fs::write(path, out).with_context(|| format!("writing {}", path.display()))
}

/// `campaign.csv`: one row per mission.
fn write_table(path: &Path, missions: &[(MissionPlan, MissionScore)]) -> anyhow::Result<()> {
    let mut out = String::from(
        "mission,seed,start_x_m,start_y_m,goal_x_m,goal_y_m,goal_distance_m,reached,final_m,closest_m,hazard_contacts,faults,safe_modes,reroutes,distance_m,traverse_s,speed_m_per_h,stops,fixes_applied,odometry_applied,loc_error_m_p95,loc_error_m_max,dr_error_m_max,wall_s,outcome,error\n",
    );
    for (p, s) in missions {
        let speed = (s.traverse_s > 0.0).then(|| s.distance_m / s.traverse_s * 3600.0);
        let loc = LocalisationErrors::of(&s.stops);
        let _ = writeln!(
            out,
            "{},{},{:.2},{:.2},{:.2},{:.2},{:.2},{},{},{},{},{},{},{},{:.2},{:.0},{},{},{},{},{},{},{},{:.1},{},{}",
            p.index,
            p.seed,
            p.start.x_m,
            p.start.y_m,
            p.goal[0],
            p.goal[1],
            p.goal_distance_m,
            s.reached,
            opt(s.final_m, 2),
            opt(s.closest_m, 2),
            s.hazard_contacts,
            s.faults,
            s.safe_modes,
            s.reroutes.len(),
            s.distance_m,
            s.traverse_s,
            opt(speed, 1),
            loc.stops,
            loc.fixes_applied,
            loc.odometry_applied,
            opt(loc.loc_error_m_p95, 3),
            opt(loc.loc_error_m_max, 3),
            opt(loc.dr_error_m_max, 3),
            s.wall_s,
            csv_field(s.outcome.as_deref().unwrap_or("")),
            csv_field(s.error.as_deref().unwrap_or(""))
        );
    }
    std::fs::write(path, out).with_context(|| format!("writing {}", path.display()))
}

/// The summary of scored missions.
pub fn summarise(missions: &[(MissionPlan, MissionScore)], opts: &CampaignOptions, wall_s: f64) -> CampaignSummary {
    let scores = missions.iter().map(|(_, s)| s);
    let distance_m: f64 = scores.clone().map(|s| s.distance_m).sum();
    let traverse_s: f64 = scores.clone().map(|s| s.traverse_s).sum();
    CampaignSummary {
        missions: missions.len() as u32,
        reached: scores.clone().filter(|s| s.reached).count() as u32,
        hazard_contacts: scores.clone().map(|s| s.hazard_contacts).sum(),
        safe_modes: scores.clone().map(|s| s.safe_modes).sum(),
        faults: scores.clone().map(|s| s.faults).sum(),
        distance_m,
        mean_speed_m_per_h: (traverse_s > 0.0).then(|| distance_m / traverse_s * 3600.0),
        perception_ms_p50: percentile(scores.clone().flat_map(|s| s.looks_ms.iter().copied()), 0.50),
        perception_ms_p95: percentile(scores.clone().flat_map(|s| s.looks_ms.iter().copied()), 0.95),
        localisation: LocalisationErrors::of(
            &scores.clone().flat_map(|s| s.stops.iter().cloned()).collect::<Vec<StopError>>(),
        ),
        reroutes: scores.clone().map(|s| s.reroutes.len() as u32).sum(),
        run_failures: scores.filter(|s| s.error.is_some()).count() as u32,
        rock_abundance: opts.rock_abundance,
        seed: opts.seed,
        blind: opts.blind,
        wall_s,
    }
}

/// Runs and scores one mission into `opts.out/mission-NN`; every failure is in the score.
fn run_one(index: u32, opts: &CampaignOptions, stop: &Arc<AtomicBool>) -> (MissionPlan, MissionScore) {
    let seed = opts.seed + index as u64;
    let wall = Stopwatch::start();
    let placeholder = MissionPlan { index, seed, start: StartPose::default(), goal: [0.0, 0.0], goal_distance_m: 0.0 };
    let plan = match plan_mission(index, seed, opts.rock_abundance, opts.goal_distance_m) {
        Ok(p) => p,
        Err(e) => {
            return (
                placeholder,
                MissionScore { error: Some(format!("planning the mission: {e:#}")), ..MissionScore::default() },
            );
        }
    };
    let name = format!("mission-{index:02}");
    let run_dir = opts.out.join(&name);
    let result = (|| -> anyhow::Result<MissionScore> {
        let scenario = mission_scenario(&plan, opts)?;
        if opts.progress {
            eprintln!(
                "campaign: {name} (seed {seed}) starts: goal {:.1} m away at ({:.1}, {:.1})",
                plan.goal_distance_m, plan.goal[0], plan.goal[1]
            );
        }
        let sim = SimulateOptions {
            scenario,
            out: run_dir.clone(),
            bin_dir: opts.bin_dir.clone(),
            progress: false,
            ready_timeout_s: 120.0,
            record: false,
            operator: false,
        };
        let run = simulate(&sim, stop.clone())?;
        let (mut score, events) = score_mission(&plan, &run.out)?;
        score.outcome = run.summary.outcome.as_ref().map(|o| serde_json::to_string(o).unwrap_or_default());
        score.error = run.summary.failure.clone().map(|f| format!("the run failed: {f}"));
        write_events(&opts.out.join(format!("{name}.csv")), &events)?;
        let png = opts.out.join(format!("{name}.png"));
        crate::report::draw_campaign_map(&run.out, &png)?;
        Ok(score)
    })();
    let mut score =
        result.unwrap_or_else(|e| MissionScore { error: Some(format!("{e:#}")), ..MissionScore::default() });
    score.wall_s = wall.elapsed_s();
    (plan, score)
}

/// Refuses a rock abundance outside the scenario's range, naming the option.
pub fn check_rock_abundance(rock_abundance: f64) -> anyhow::Result<()> {
    let range = vap_config::scenario::ROCK_ABUNDANCE_RANGE;
    anyhow::ensure!(
        (range[0]..=range[1]).contains(&rock_abundance),
        "--rock-abundance must be in [{}, {}] (got {rock_abundance})",
        range[0],
        range[1],
    );
    Ok(())
}

/// Runs the campaign; `stop` is raised by Ctrl-C (the missions running stop, the
/// others are not started, and the campaign's files hold those that ran).
pub fn run_campaign(opts: &CampaignOptions, stop: Arc<AtomicBool>) -> anyhow::Result<CampaignResult> {
    anyhow::ensure!(opts.missions > 0, "--missions must be at least 1");
    anyhow::ensure!(opts.jobs > 0, "--jobs must be at least 1");
    let [lo, hi] = opts.goal_distance_m;
    anyhow::ensure!(
        lo.is_finite() && hi.is_finite() && 0.0 < lo && lo <= hi,
        "the goal distance must be 0 < min <= max (got {lo}, {hi})"
    );
    check_rock_abundance(opts.rock_abundance)?;
    if opts.out.exists() && std::fs::read_dir(&opts.out)?.next().is_some() {
        anyhow::bail!("campaign folder {} exists and is not empty", opts.out.display());
    }
    std::fs::create_dir_all(&opts.out).with_context(|| format!("creating {}", opts.out.display()))?;
    crate::plot::register_plot_font()?;
    let wall = Stopwatch::start();
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<(MissionPlan, MissionScore)>>> = Mutex::new(vec![None; opts.missions as usize]);
    let total = opts.missions as usize;
    std::thread::scope(|scope| {
        for _ in 0..opts.jobs.min(total) {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    if i >= total || stop.load(Ordering::SeqCst) {
                        break;
                    }
                    let (plan, score) = run_one(i as u32, opts, &stop);
                    let n = done.fetch_add(1, Ordering::SeqCst) + 1;
                    if opts.progress {
                        eprintln!(
                            "campaign: mission-{i:02} {} [{n}/{total} done, {:.0} s]",
                            describe(&score),
                            wall.elapsed_s()
                        );
                    }
                    results.lock().unwrap_or_else(|p| p.into_inner())[i] = Some((plan, score));
                }
            });
        }
    });
    let missions: Vec<(MissionPlan, MissionScore)> =
        results.into_inner().unwrap_or_else(|p| p.into_inner()).into_iter().flatten().collect();
    write_table(&opts.out.join("campaign.csv"), &missions)?;
    let summary = summarise(&missions, opts, wall.elapsed_s());
    let path = opts.out.join("campaign.json");
    std::fs::write(&path, serde_json::to_string_pretty(&summary)?)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(CampaignResult { missions, summary })
}

/// A mission's score in words, for the progress line.
fn describe(s: &MissionScore) -> String {
    if let Some(e) = &s.error {
        return format!("FAILED: {e}");
    }
    let loc = LocalisationErrors::of(&s.stops);
    format!(
        "{} ({} m from the goal at the end), {:.1} m in {:.0} s, {} hazard contacts, {} safe modes, {} re-routes, {} stops (error max {} m, dead reckoning {} m)",
        if s.reached { "reached" } else { "NOT reached" },
        opt(s.final_m, 1),
        s.distance_m,
        s.traverse_s,
        s.hazard_contacts,
        s.safe_modes,
        s.reroutes.len(),
        loc.stops,
        opt(loc.loc_error_m_max, 2),
        opt(loc.dr_error_m_max, 2)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scenario_and_the_site_accept_the_same_rock_abundances() {
        assert_eq!(vap_config::scenario::ROCK_ABUNDANCE_RANGE, vap_terrain::config::ROCK_ABUNDANCE_RANGE);
    }

    #[test]
    fn missions_start_and_end_on_clear_ground_at_the_asked_distance_the_same_for_a_seed() {
        for i in 0..3 {
            let p = plan_mission(i, 100 + i as u64, 0.15, GOAL_DISTANCE_M).unwrap();
            assert_eq!(p, plan_mission(i, 100 + i as u64, 0.15, GOAL_DISTANCE_M).unwrap());
            // Moved at most 15 m to clear ground.
            assert!(p.goal_distance_m > 40.0 - 15.0 && p.goal_distance_m < 80.0 + 15.0, "{p:?}");
            let site = Site::new(SiteConfig::for_run(p.seed, Some(0.15))).unwrap();
            let g = RoverGeometry::default();
            let start = settle(&site, p.start.x_m, p.start.y_m, p.start.yaw_deg.to_radians(), &g);
            assert!(check_pose(&site, &start, &g).is_ok());
            assert!(rover_clear(&site, p.goal[0], p.goal[1], TURN_CLEAR_M, 0.3));
            let opts = CampaignOptions {
                missions: 1,
                rock_abundance: 0.15,
                seed: 100,
                jobs: 1,
                blind: true,
                out: PathBuf::new(),
                bin_dir: PathBuf::new(),
                goal_distance_m: GOAL_DISTANCE_M,
                progress: false,
            };
            let s = mission_scenario(&p, &opts).unwrap();
            assert_eq!((s.seed, s.world.rock_abundance, s.earth.goals[0].at), (p.seed, Some(0.15), p.goal));
            // The orbiter's image covers the goal with its margin.
            let half = 0.5 * s.orbiter.image_size as f64 * s.orbiter.gsd_m;
            assert!(half >= p.goal_distance_m + IMAGE_MARGIN_M, "{half}");
        }
    }

    #[test]
    fn the_summary_adds_up_the_missions() {
        let plan =
            MissionPlan { index: 0, seed: 1, start: StartPose::default(), goal: [0.0, 0.0], goal_distance_m: 50.0 };
        let a = MissionScore {
            reached: true,
            distance_m: 50.0,
            traverse_s: 1800.0,
            reroutes: vec![[1.0, 2.0]],
            looks_ms: vec![40.0, 10.0, 30.0, 20.0],
            ..MissionScore::default()
        };
        let b = MissionScore {
            hazard_contacts: 1,
            faults: 1,
            safe_modes: 1,
            distance_m: 10.0,
            traverse_s: 1800.0,
            ..MissionScore::default()
        };
        let c = MissionScore { error: Some("no start".into()), ..MissionScore::default() };
        let opts = CampaignOptions {
            missions: 3,
            rock_abundance: 0.15,
            seed: 1,
            jobs: 1,
            blind: true,
            out: PathBuf::new(),
            bin_dir: PathBuf::new(),
            goal_distance_m: GOAL_DISTANCE_M,
            progress: false,
        };
        let s = summarise(&[(plan.clone(), a), (plan.clone(), b), (plan.clone(), c)], &opts, 1.0);
        assert_eq!(
            (s.missions, s.reached, s.hazard_contacts, s.faults, s.safe_modes, s.reroutes, s.run_failures),
            (3, 1, 1, 1, 1, 1, 1)
        );
        assert_eq!(s.distance_m, 60.0);
        assert_eq!(s.mean_speed_m_per_h, Some(60.0));
        // Nearest rank over the four looks 10, 20, 30, 40 ms: p50 is the 2nd, p95 the 4th.
        assert_eq!((s.perception_ms_p50, s.perception_ms_p95), (Some(20.0), Some(40.0)));
        let none = summarise(&[], &opts, 1.0);
        assert_eq!((none.perception_ms_p50, none.perception_ms_p95), (None, None));
        assert_eq!((none.localisation.stops, none.localisation.loc_error_m_p95), (0, None));
        // The stops of all missions together; the JSON line names them flat.
        let stop = |loc_error_m: f64, dr_error_m: f64| StopError {
            t_s: 0.0,
            truth_m: [0.0, 0.0],
            loc_error_m,
            dr_error_m,
            sigma_m: 0.1,
            fix_applied: true,
            fix_refused: false,
            odometry_applied: true,
        };
        let a = MissionScore { stops: vec![stop(0.1, 1.0), stop(0.3, 2.0)], ..MissionScore::default() };
        let b = MissionScore { stops: vec![stop(0.2, 3.0)], ..MissionScore::default() };
        let s = summarise(&[(plan.clone(), a), (plan, b)], &opts, 1.0);
        assert_eq!((s.localisation.stops, s.localisation.fixes_applied), (3, 3));
        assert_eq!(s.localisation.odometry_applied, 3);
        assert_eq!((s.localisation.loc_error_m_p50, s.localisation.loc_error_m_max), (Some(0.2), Some(0.3)));
        assert_eq!((s.localisation.dr_error_m_p95, s.localisation.dr_error_m_max), (Some(3.0), Some(3.0)));
        let line = serde_json::to_value(&s).unwrap();
        assert_eq!(line["stops"], 3);
        assert_eq!(line["loc_error_m_p95"], 0.3);
        assert_eq!(line["dr_error_m_max"], 3.0);
    }
}
