//! `vap map routes`: the route network on a DEM (the science is
//! `vap_mapping::routes`; this module only parses arguments, reads files and prints).
//!
//! `vap map routes --dem dem.tif --from X,Y --to X,Y [--alternatives K]
//! [--max-tilt-deg D] [--params routes.toml] --out routes.geojson [--png FILE]
//! [--bench N]` computes the layers (`compute_layers`, the rover of the parameters),
//! plans the network (`plan_network`, ids `r0`, `r1`, ... and `b0`, ...), writes it
//! as GeoJSON (site frame, metres) and optionally on the hillshade, and prints one
//! JSON line: each route's length, cost, largest pitch, roll and step and whether
//! the limits are met; the branch points; the network's size on the wire
//! (`wire_bytes`); the search's figures; and the wall time of the layers and of the
//! planning. The parameters file is `vap_mapping::routes::RouteParams` in TOML (every
//! field optional, its `[rover]` table the map's rover); `--max-tilt-deg` sets both the
//! pitch and the roll limit and `--alternatives` the routes wanted, over the file.
//! `--bench N` plans N times and adds the median and the minimum planning time.

use std::path::PathBuf;

use anyhow::Context;
use serde_json::json;
use vap_clock::Stopwatch;
use vap_dem::Dem;
use vap_mapping::layers::compute_layers;
use vap_mapping::routes::{self, RouteParams};

use crate::cli::world::parse_floats;

/// Arguments of `vap map routes`.
#[derive(Debug, clap::Args)]
pub struct RoutesArgs {
    /// The DEM (32-bit float GeoTIFF, as `vap world dem` or `vap map dem` write it).
    #[arg(long)]
    pub dem: PathBuf,
    /// Start, `x,y` metres in the site frame (x east, y north).
    #[arg(long, value_parser = parse_point, allow_hyphen_values = true)]
    pub from: [f64; 2],
    /// Goal, `x,y` metres.
    #[arg(long, value_parser = parse_point, allow_hyphen_values = true)]
    pub to: [f64; 2],
    /// Routes wanted, the best one included (default: the parameters', 3).
    #[arg(long)]
    pub alternatives: Option<usize>,
    /// Pitch and roll limit, degrees (default: the parameters', 20).
    #[arg(long)]
    pub max_tilt_deg: Option<f64>,
    /// Planning parameters (TOML, `RouteParams`; every field optional).
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Output GeoJSON.
    #[arg(long)]
    pub out: PathBuf,
    /// Also draw the network on the hillshade (PNG).
    #[arg(long)]
    pub png: Option<PathBuf>,
    /// Plan N times and print the median and minimum planning time.
    #[arg(long)]
    pub bench: Option<usize>,
}

fn parse_point(s: &str) -> Result<[f64; 2], String> {
    parse_floats::<2>(s)
}

/// The parameters: the file's, then the flags over them.
fn params(a: &RoutesArgs) -> anyhow::Result<RouteParams> {
    let mut p: RouteParams = match &a.params {
        None => RouteParams::default(),
        Some(path) => {
            let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
            toml::from_str(&text).with_context(|| format!("route parameters {}", path.display()))?
        }
    };
    if let Some(k) = a.alternatives {
        p.alternatives = k;
    }
    if let Some(d) = a.max_tilt_deg {
        p.max_pitch_deg = d;
        p.max_roll_deg = d;
    }
    p.validate().context("route parameters")?;
    Ok(p)
}

/// Runs `vap map routes`; returns the JSON line.
pub fn routes(a: &RoutesArgs) -> anyhow::Result<String> {
    let p = params(a)?;
    if a.bench == Some(0) {
        anyhow::bail!("--bench: 0 runs (give at least 1)");
    }
    let dem = Dem::read_geotiff(&a.dem).with_context(|| format!("reading the DEM {}", a.dem.display()))?;
    let clock = Stopwatch::start();
    let layers = compute_layers(&dem, &p.rover).with_context(|| format!("layers of {}", a.dem.display()))?;
    let layers_s = clock.elapsed_s();
    let mut times = Vec::new();
    let mut planned = None;
    for _ in 0..a.bench.unwrap_or(1) {
        let clock = Stopwatch::start();
        let n = routes::plan_network(&dem, &layers, &p, a.from, a.to, "")?;
        times.push(clock.elapsed_s());
        planned = Some(n);
    }
    let planned = planned.expect("at least one run");
    routes::write_geojson(&planned, &a.out)?;
    if let Some(png) = &a.png {
        routes::draw_routes_png(&dem, &planned, png)?;
    }
    let mut sorted = times.clone();
    sorted.sort_by(f64::total_cmp);
    let mut line = json!({
        "dem": a.dem.display().to_string(),
        "posts": [dem.width(), dem.height()],
        "spacing_m": dem.spacing(),
        "from_m": a.from,
        "to_m": a.to,
        "routes": planned.routes,
        "branch_points": planned.network.branch_points.iter().map(|b| json!({"id": b.id, "routes": b.routes})).collect::<Vec<_>>(),
        "wire_bytes": planned.network.wire_bytes(),
        "search": planned.stats,
        "layers_s": layers_s,
        "plan_s": times[0],
        "out": a.out.display().to_string(),
    });
    if a.bench.is_some() {
        line["bench"] = json!({
            "runs": times.len(),
            "plan_median_s": sorted[sorted.len() / 2],
            "plan_min_s": sorted[0],
            // The planning runs on one thread (the layers on all cores).
            "planning_threads": 1,
        });
    }
    Ok(line.to_string())
}

/// Runs `vap map routes` and prints its line.
pub fn run_routes(a: &RoutesArgs) -> anyhow::Result<()> {
    println!("{}", routes(a)?);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(dem: PathBuf, out: PathBuf) -> RoutesArgs {
        RoutesArgs {
            dem,
            from: [-40.0, -35.0],
            to: [40.0, 30.0],
            alternatives: Some(3),
            max_tilt_deg: None,
            params: None,
            out: out.clone(),
            png: Some(out.with_extension("png")),
            bench: None,
        }
    }

    #[test]
    fn routes_on_the_truth_of_the_default_site() {
        let dir = tempfile::tempdir().unwrap();
        let site = vap_terrain::Site::new(vap_terrain::SiteConfig::default()).unwrap();
        let dem = vap_terrain::export::truth_dem_region(&site, -60.0, -60.0, 1.0, 121, 121).unwrap();
        let path = dir.path().join("dem.tif");
        dem.write_geotiff(&path).unwrap();
        let out = dir.path().join("routes.geojson");
        let line = routes(&args(path.clone(), out.clone())).unwrap();
        let v: serde_json::Value = serde_json::from_str(&line).unwrap();
        let r = v["routes"].as_array().unwrap();
        assert!(!r.is_empty(), "{line}");
        assert_eq!(r[0]["id"], "r0");
        assert!(r[0]["length_m"].as_f64().unwrap() > 100.0 && r[0]["limits_met"] == true, "{line}");
        assert!(v["wire_bytes"].as_u64().unwrap() > 10 && v["plan_s"].as_f64().unwrap() > 0.0, "{line}");
        assert!(out.exists() && out.with_extension("png").exists());
        // Bad input is named.
        let e = routes(&RoutesArgs { max_tilt_deg: Some(40.0), ..args(path.clone(), out.clone()) }).unwrap_err();
        assert!(format!("{e:#}").contains("max_pitch_deg"), "{e:#}");
        let e = routes(&RoutesArgs { to: [400.0, 0.0], ..args(path.clone(), out.clone()) }).unwrap_err();
        assert!(format!("{e:#}").contains("goal (400.00, 0.00) is outside the map"), "{e:#}");
        let file = dir.path().join("p.toml");
        std::fs::write(&file, "max_tilt = 3\n").unwrap();
        let e = routes(&RoutesArgs { params: Some(file), ..args(path, out) }).unwrap_err();
        assert!(format!("{e:#}").contains("max_tilt"), "{e:#}");
        assert!(parse_point("1,2,3").is_err());
    }
}
