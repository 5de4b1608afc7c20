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

use std::path::Path;

use anyhow::Context as _;
use serde_json::{Value, json};
use vap_config::Scenario;
use vap_dem::Dem;

/// Scores the products in `run_dir` of a run of `scenario` against the truth.
pub fn evaluate_run(scenario: &Scenario, run_dir: &Path) -> anyhow::Result<Value> {
    let dem_path = run_dir.join("dem.tif");
    if !dem_path.exists() {
        return Ok(
            json!({ "map": null, "map_missing": "the run made no dem.tif (see the Earth station's map records)" }),
        );
    }
    let dem = Dem::read_geotiff(&dem_path).with_context(|| format!("reading {}", dem_path.display()))?;
    let seed = scenario.world.site_seed_for(scenario.seed);
    let site = vap_terrain::Site::new(vap_terrain::SiteConfig { seed, ..vap_terrain::SiteConfig::default() })
        .context("regenerating the site's truth")?;
    let (x0, y0) = dem.origin();
    let truth = vap_terrain::export::truth_dem_region(&site, x0, y0, dem.spacing(), dem.width(), dem.height())
        .context("the truth at the DEM's posts")?;
    let errors = vap_mapping::orbital::eval::evaluate(&dem, &truth, None).context("the DEM against the truth")?;
    Ok(json!({ "map": errors, "site_seed": seed }))
}
