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

use std::path::Path;

use anyhow::Context as _;
use serde_json::{Value, json};
use vap_config::Scenario;
use vap_dem::Dem;
use vap_protocol::Teleprogram;
use vap_protocol::route::Route;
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
    if !scenario.earth.goals.is_empty() {
        out["goals"] = goals_on_truth(scenario, &run_dir.join(vap_record::truth::TRUTH_TRACK))?;
    }
    Ok(out)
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
