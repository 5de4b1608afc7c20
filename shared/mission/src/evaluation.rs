//! `evaluation.json`: a run's products against the simulator's truth.
//!
//! The launcher is no segment: after the run it regenerates the site's truth
//! from the scenario's seed (`vap_terrain`) and scores what the segments made,
//! which never saw it. Today: the Earth station's orbital DEM (`dem.tif`)
//! against the true heights at the same posts, with
//! `vap_mapping::orbital::eval::evaluate` (the figures of `vap map eval`):
//!
//! ```json
//! { "map": { "rmse_m": 0.1, "median_abs_m": 0.05, "p95_abs_m": 0.2, "bias_m": 0.0,
//!            "valid_fraction": 0.99, "footprint_posts": 16384, "valid_posts": 16300 } }
//! ```
//!
//! `"map": null` with `"map_missing"` saying why when the run made no DEM.
//!
//! The planned routes (the network of the uploaded `teleprogram.toml`) on the
//! true terrain, each assessed with `vap_mapping::routes::assess_route` for the
//! rover's footprint and the scenario's limits (`earth.routes`), on the truth
//! sampled at [`FINE_SPACING_M`] around the route (where the rocks the orbiter
//! cannot resolve show; coarser only if the route's box would need more than
//! [`MAX_TRUTH_POSTS`] posts, and `spacing_m` says so):
//!
//! ```json
//! "routes": [ { "id": "rocks-r0", "length_m": 19.1,
//!               "truth": { "spacing_m": 0.1, "max_pitch_deg": 4.0, "max_roll_deg": 4.3,
//!                          "max_step_m": 0.08, "max_bump_m": 0.08, "over_any_fraction": 0.0,
//!                          "limits_met": true, ... } } ]
//! ```
//!
//! And each goal against the rover's true track (`truth-track.csv`, written by
//! orbiter-sim): `"goals": [ { "name": "rocks", "at": [18, 6], "closest_m": 0.4,
//! "reached": true } ]`, reached when the true position came within
//! [`GOAL_RADIUS_M`] of it.
//!
//! And where the rover thought it was at each of its stops against where it truly
//! was ([`stop_errors`]: each `Localised` task event of the rover as Earth received
//! it, at its mission time of the stop, against the true track interpolated there):
//!
//! ```json
//! "localisation": { "stops": 12, "fixes_applied": 9, "fixes_refused": 3,
//!                   "loc_error_m_p50": 0.1, "loc_error_m_p95": 0.25, "loc_error_m_max": 0.3,
//!                   "dr_error_m_p50": 0.4, "dr_error_m_p95": 0.8, "dr_error_m_max": 0.9 }
//! ```
//!
//! `loc_` is the rover's estimate (dead reckoning fused with its fixes), `dr_` dead
//! reckoning alone on the same run; the percentiles are null without stops.

use std::path::Path;

use anyhow::Context as _;
use serde::Serialize;
use serde_json::{Value, json};
use vap_config::Scenario;
use vap_dem::Dem;
use vap_protocol::route::Route;
use vap_protocol::{FixOutcome, Message, TaskEventKind, Teleprogram};
use vap_record::EarthRecord;
use vap_record::earth::Body;
use vap_record::truth::TruthRow;
use vap_terrain::Site;

/// Post spacing of the truth a route is assessed on, metres.
pub const FINE_SPACING_M: f64 = 0.1;
/// Most posts of the truth around one route (the spacing grows beyond).
pub const MAX_TRUTH_POSTS: f64 = 4.0e6;
/// A goal is reached when the rover's true position comes this close, metres.
pub const GOAL_RADIUS_M: f64 = 1.0;
/// Margin of truth around a route's bounding box, metres (more than a footprint).
const ROUTE_MARGIN_M: f64 = 3.0;

/// Scores the products in `run_dir` of a run of `scenario` against the truth.
pub fn evaluate_run(scenario: &Scenario, run_dir: &Path) -> anyhow::Result<Value> {
    let seed = scenario.world.site_seed_for(scenario.seed);
    let site = Site::new(vap_terrain::SiteConfig::for_run(seed, scenario.world.rock_abundance))
        .context("regenerating the site's truth")?;
    let mut out = json!({ "site_seed": seed });
    let dem_path = run_dir.join("dem.tif");
    if dem_path.exists() {
        let dem = Dem::read_geotiff(&dem_path).with_context(|| format!("reading {}", dem_path.display()))?;
        let (x0, y0) = dem.origin();
        let truth = vap_terrain::export::truth_dem_region(&site, x0, y0, dem.spacing(), dem.width(), dem.height())
            .context("the truth at the DEM's posts")?;
        let errors = vap_mapping::orbital::eval::evaluate(&dem, &truth, None).context("the DEM against the truth")?;
        out["map"] = serde_json::to_value(errors)?;
    } else {
        out["map"] = Value::Null;
        out["map_missing"] = json!("the run made no dem.tif (see the Earth station's map records)");
    }
    let program_path = run_dir.join("teleprogram.toml");
    if program_path.exists() {
        let text =
            std::fs::read_to_string(&program_path).with_context(|| format!("reading {}", program_path.display()))?;
        let program =
            Teleprogram::from_toml_str(&text).with_context(|| format!("reading {}", program_path.display()))?;
        if let Some(network) = &program.network {
            let mut routes = Vec::new();
            for r in &network.routes {
                routes.push(route_on_truth(&site, r, scenario)?);
            }
            out["routes"] = Value::Array(routes);
        }
    }
    let track_path = run_dir.join(vap_record::truth::TRUTH_TRACK);
    if !scenario.earth.goals.is_empty() {
        out["goals"] = goals_on_truth(scenario, &track_path)?;
    }
    let records_path = run_dir.join(vap_record::EARTH_RECORDS);
    if track_path.exists() && records_path.exists() {
        let track = vap_record::truth::read_truth_track(&track_path)?;
        let earth: Vec<EarthRecord> = vap_record::read_jsonl(&records_path)?;
        out["localisation"] = serde_json::to_value(LocalisationErrors::of(&stop_errors(&track, &earth)))?;
    }
    Ok(out)
}

/// One stop of the rover: where it thought it was against the truth.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StopError {
    /// Mission seconds of the stop.
    pub t_s: f64,
    /// The true position there, site frame, metres.
    pub truth_m: [f64; 2],
    /// The estimate's distance from the truth, metres.
    pub loc_error_m: f64,
    /// Dead reckoning alone's distance from the truth, metres.
    pub dr_error_m: f64,
    /// The estimate's own sigma (worst direction), metres.
    pub sigma_m: f64,
    /// Whether the stop's fix was applied.
    pub fix_applied: bool,
    /// Whether a fix was tried and refused.
    pub fix_refused: bool,
    /// The stop's visual odometry was taken in.
    pub odometry_applied: bool,
}

/// The true position at mission seconds `t_s`, linearly between the track's rows
/// (None outside the track).
pub fn truth_at(track: &[TruthRow], t_s: f64) -> Option<[f64; 2]> {
    let k = track.partition_point(|r| r.t_s < t_s);
    let after = track.get(k)?;
    if after.t_s == t_s || k == 0 {
        return (after.t_s == t_s).then_some([after.x_m, after.y_m]);
    }
    let before = &track[k - 1];
    let f = (t_s - before.t_s) / (after.t_s - before.t_s);
    Some([before.x_m + f * (after.x_m - before.x_m), before.y_m + f * (after.y_m - before.y_m)])
}

/// Every stop's error: the rover's `Localised` events as Earth received them (in the
/// order of their stops) against the true track.
pub fn stop_errors(track: &[TruthRow], earth: &[EarthRecord]) -> Vec<StopError> {
    let mut out = Vec::new();
    for r in earth {
        let EarthRecord::Received { body: Body::Message(Message::TaskEvent { event, .. }), .. } = r else { continue };
        let TaskEventKind::Localised { stopped, at_m, dead_reckoning_m, sigma_m, fix, odometry, .. } = event else {
            continue;
        };
        let t_s = stopped.as_secs_f64();
        let Some(truth_m) = truth_at(track, t_s) else { continue };
        let d = |p: &[f64; 2]| (p[0] - truth_m[0]).hypot(p[1] - truth_m[1]);
        out.push(StopError {
            t_s,
            truth_m,
            loc_error_m: d(at_m),
            dr_error_m: d(dead_reckoning_m),
            sigma_m: *sigma_m,
            fix_applied: matches!(fix, FixOutcome::Applied { .. }),
            fix_refused: matches!(fix, FixOutcome::Refused { .. }),
            odometry_applied: matches!(odometry, FixOutcome::Applied { .. }),
        });
    }
    out.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
    out
}

/// The figures of many stops (one run's, or a campaign's).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct LocalisationErrors {
    /// Stops with a true position.
    pub stops: u32,
    /// Of them, with a fix applied.
    pub fixes_applied: u32,
    /// Of them, with a fix tried and refused.
    pub fixes_refused: u32,
    /// Of them, with the visual odometry applied.
    pub odometry_applied: u32,
    /// Median error of the estimate, metres.
    pub loc_error_m_p50: Option<f64>,
    /// 95th percentile (nearest rank), metres.
    pub loc_error_m_p95: Option<f64>,
    /// Largest, metres.
    pub loc_error_m_max: Option<f64>,
    /// Median error of dead reckoning alone, metres.
    pub dr_error_m_p50: Option<f64>,
    /// Its 95th percentile, metres.
    pub dr_error_m_p95: Option<f64>,
    /// Its largest, metres.
    pub dr_error_m_max: Option<f64>,
}

impl LocalisationErrors {
    /// The figures of `stops`.
    pub fn of(stops: &[StopError]) -> Self {
        let loc = || stops.iter().map(|s| s.loc_error_m);
        let dr = || stops.iter().map(|s| s.dr_error_m);
        LocalisationErrors {
            stops: stops.len() as u32,
            fixes_applied: stops.iter().filter(|s| s.fix_applied).count() as u32,
            fixes_refused: stops.iter().filter(|s| s.fix_refused).count() as u32,
            odometry_applied: stops.iter().filter(|s| s.odometry_applied).count() as u32,
            loc_error_m_p50: percentile(loc(), 0.50),
            loc_error_m_p95: percentile(loc(), 0.95),
            loc_error_m_max: percentile(loc(), 1.0),
            dr_error_m_p50: percentile(dr(), 0.50),
            dr_error_m_p95: percentile(dr(), 0.95),
            dr_error_m_max: percentile(dr(), 1.0),
        }
    }
}

/// The `q` quantile of `values` (nearest rank), None when there are none.
pub fn percentile(values: impl Iterator<Item = f64>, q: f64) -> Option<f64> {
    let mut v: Vec<f64> = values.filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let rank = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len());
    Some(v[rank - 1])
}

/// One route assessed on the truth around it.
fn route_on_truth(site: &Site, route: &Route, scenario: &Scenario) -> anyhow::Result<Value> {
    let points = route.points_m();
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for p in &points {
        (x0, y0, x1, y1) = (x0.min(p[0]), y0.min(p[1]), x1.max(p[0]), y1.max(p[1]));
    }
    let (wx, wy) = (x1 - x0 + 2.0 * ROUTE_MARGIN_M, y1 - y0 + 2.0 * ROUTE_MARGIN_M);
    let spacing = FINE_SPACING_M.max((wx * wy / MAX_TRUTH_POSTS).sqrt());
    let (nx, ny) = ((wx / spacing).ceil() as usize + 1, (wy / spacing).ceil() as usize + 1);
    let truth = vap_terrain::export::truth_dem_region(site, x0 - ROUTE_MARGIN_M, y0 - ROUTE_MARGIN_M, spacing, nx, ny)
        .with_context(|| format!("the truth around route {}", route.id))?;
    let limits = &scenario.earth.routes;
    let a = vap_mapping::routes::assess_route(&truth, &points, &limits.rover, limits)
        .with_context(|| format!("route {} on the truth at {spacing} m", route.id))?;
    let mut t = serde_json::to_value(a)?;
    t["spacing_m"] = json!(spacing);
    Ok(json!({ "id": route.id, "length_m": route.length_m(), "truth": t }))
}

/// Each goal against the rover's true track.
fn goals_on_truth(scenario: &Scenario, track_path: &Path) -> anyhow::Result<Value> {
    let track = vap_record::truth::read_truth_track(track_path)?;
    let goals = scenario.earth.goals.iter().enumerate().map(|(i, g)| {
        let closest = track.iter().map(|p| (p.x_m - g.at[0]).hypot(p.y_m - g.at[1])).fold(f64::INFINITY, f64::min);
        json!({
            "name": g.stem(i),
            "at": g.at,
            "closest_m": closest.is_finite().then_some(closest),
            "reached": closest <= GOAL_RADIUS_M,
        })
    });
    Ok(Value::Array(goals.collect()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(t_s: f64, x_m: f64, y_m: f64) -> TruthRow {
        TruthRow {
            t_s,
            x_m,
            y_m,
            z_m: 0.0,
            roll_deg: 0.0,
            pitch_deg: 0.0,
            yaw_deg: 0.0,
            slip: 0.0,
            travelled_m: 0.0,
            fault: None,
        }
    }

    fn localised(stopped_s: f64, at_m: [f64; 2], dr_m: [f64; 2], fix: FixOutcome) -> EarthRecord {
        let event = TaskEventKind::Localised {
            stopped: vap_clock::MissionTime::from_secs_f64(stopped_s),
            at_m,
            yaw_deg: 0.0,
            dead_reckoning_m: dr_m,
            sigma_m: 0.1,
            fix,
            odometry: FixOutcome::NoMap,
        };
        let env = vap_protocol::Envelope::new(
            vap_protocol::Node::Rover,
            0,
            vap_clock::MissionTime::from_secs_f64(stopped_s + 5.0),
            Message::TaskEvent { program_id: "p".into(), task_id: "t".into(), task_index: 0, event },
        );
        EarthRecord::received(&env, vap_clock::MissionTime::from_secs_f64(stopped_s + 300.0))
    }

    #[test]
    fn each_stop_is_scored_against_the_truth_where_it_stopped() {
        let track = [row(0.0, 0.0, 0.0), row(10.0, 10.0, 0.0), row(20.0, 10.0, 10.0)];
        assert_eq!(truth_at(&track, 5.0), Some([5.0, 0.0]));
        assert_eq!(truth_at(&track, 20.0), Some([10.0, 10.0]));
        assert_eq!(truth_at(&track, 0.0), Some([0.0, 0.0]));
        assert_eq!((truth_at(&track, -1.0), truth_at(&track, 21.0)), (None, None));
        let applied = FixOutcome::Applied {
            method: "m".into(),
            correction_m: [0.1, 0.0],
            correction_yaw_deg: 0.0,
            residual_m: 0.1,
            sigma_m: 0.1,
        };
        let earth = vec![
            localised(
                15.0,
                [10.0, 5.3],
                [10.0, 4.0],
                FixOutcome::Refused { method: "m".into(), reason: "flat".into() },
            ),
            localised(5.0, [5.0, 0.2], [6.0, 0.0], applied),
            localised(30.0, [0.0, 0.0], [0.0, 0.0], FixOutcome::NoMap),
        ];
        let stops = stop_errors(&track, &earth);
        // The stop beyond the track has no truth; the others in the order of their stops.
        assert_eq!(stops.len(), 2);
        assert_eq!(stops[0].truth_m, [5.0, 0.0]);
        assert!((stops[0].loc_error_m - 0.2).abs() < 1e-9 && (stops[0].dr_error_m - 1.0).abs() < 1e-9);
        assert!((stops[1].loc_error_m - 0.3).abs() < 1e-9 && (stops[1].dr_error_m - 1.0).abs() < 1e-9);
        let e = LocalisationErrors::of(&stops);
        assert_eq!((e.stops, e.fixes_applied, e.fixes_refused), (2, 1, 1));
        assert_eq!(e.loc_error_m_p50.map(|v| (v * 1e6).round()), Some(200_000.0));
        assert_eq!(e.loc_error_m_max.map(|v| (v * 1e6).round()), Some(300_000.0));
        assert_eq!(e.dr_error_m_p95.map(|v| (v * 1e6).round()), Some(1_000_000.0));
        assert_eq!(LocalisationErrors::of(&[]).loc_error_m_p95, None);
    }
}
