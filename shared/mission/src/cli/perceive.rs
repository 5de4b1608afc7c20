//! `vap perceive`: the rover's perception of one capture, on files (the science is
//! `vap_mapping::local`; this module only parses arguments, reads files and prints).
//!
//! `vap perceive --views DIR [--pose x,y,yaw_deg] [--cell M] [--range LO,HI] [--full-search] [--bench N] --out OUT`
//! reads a capture as `vap world render --view mast` writes it: `cam1.png`..`cam3.png`,
//! their camera files `cam1.json`..`cam3.json` (in the site frame) and `view.json` (the
//! rover pose the views were rendered from, `rover_pose`). The cameras are brought into
//! the rover frame with that pose (`rover_from_camera`); the pose estimate the perception
//! uses is the same pose unless `--pose` gives another x, y and yaw (degrees; z, roll and
//! pitch kept), to see what a pose error does. Writes in OUT: `local-dem.tif` (5 cm
//! posts, NaN unknown), `local-count.tif` (points per post), `hazards.tif` (class codes:
//! 0 unknown, 1 free, 2 caution, 3 hazard) and `hazards.png` (north up: free green,
//! caution amber, hazard red, unknown black), and prints one JSON line of figures. With
//! `--bench N` the cycle (the perception and the hazard map) runs N times more and the
//! line's `bench` holds the median, fastest and slowest wall times of each part.

use std::path::PathBuf;

use anyhow::Context;
use vap_clock::Stopwatch;
use vap_geometry::Camera;
use vap_mapping::layers::TraversabilityParams;
use vap_mapping::local::{PerceptionParams, perceive, world_from_rover};
use vap_protocol::hardware::Pose3;

/// Arguments of `vap perceive`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Folder of the capture (`cam1.png`..`cam3.png`, `cam1.json`..`cam3.json`, `view.json`).
    #[arg(long)]
    pub views: PathBuf,
    /// Pose estimate `x,y,yaw` (metres, metres, degrees from east); default: the pose in `view.json`.
    #[arg(long, value_delimiter = ',', num_args = 3, allow_hyphen_values = true)]
    pub pose: Option<Vec<f64>>,
    /// Post spacing of the local map, metres.
    #[arg(long, default_value_t = 0.05)]
    pub cell: f64,
    /// Horizontal range of the points kept from camera 1, `lo,hi` metres.
    #[arg(long, value_delimiter = ',', num_args = 2)]
    pub range: Option<Vec<f64>>,
    /// Search the whole depth range on every row (no half-resolution match first:
    /// `vap_vision::trinocular::CoarseToFine`), to compare.
    #[arg(long)]
    pub full_search: bool,
    /// Also time the cycle (perception and hazard map) this many times more and print
    /// the median and the fastest (milliseconds of wall time, both cores).
    #[arg(long)]
    pub bench: Option<usize>,
    /// Output folder (created).
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs `vap perceive`.
pub fn run(a: &Args) -> anyhow::Result<()> {
    let view_path = a.views.join("view.json");
    let text = std::fs::read_to_string(&view_path).with_context(|| format!("reading {}", view_path.display()))?;
    let view: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{}: not JSON", view_path.display()))?;
    let rendered: Pose3 = serde_json::from_value(view["rover_pose"].clone()).with_context(|| {
        format!("{}: no rover_pose (x_m, y_m, z_m, roll_rad, pitch_rad, yaw_rad)", view_path.display())
    })?;
    let mut images = Vec::new();
    let mut cams = Vec::new();
    let to_rover = world_from_rover(&rendered).inverse();
    for k in 1..=3 {
        let png = a.views.join(format!("cam{k}.png"));
        images.push(vap_vision::io::read_gray(&png).with_context(|| format!("reading {}", png.display()))?);
        let json = a.views.join(format!("cam{k}.json"));
        let cam = Camera::read(&json).with_context(|| format!("reading the camera file {}", json.display()))?;
        cams.push(cam.with_pose(to_rover * cam.world_from_camera()));
    }
    let cams: [Camera; 3] = cams.try_into().map_err(|_| anyhow::anyhow!("three cameras"))?;
    let mut estimate = rendered;
    if let Some(p) = &a.pose {
        if !p.iter().all(|v| v.is_finite()) {
            anyhow::bail!("--pose: {p:?} must be three finite numbers x,y,yaw_deg");
        }
        (estimate.x_m, estimate.y_m, estimate.yaw_rad) = (p[0], p[1], p[2].to_radians());
    }
    let mut params = PerceptionParams { cell_m: a.cell, ..PerceptionParams::default() };
    if let Some(r) = &a.range {
        (params.min_range_m, params.max_range_m) = (r[0], r[1]);
    }
    if a.full_search {
        params.matching.coarse_to_fine = None;
    }
    params.validate().context("vap perceive")?;
    let rover = TraversabilityParams::default();
    let clock = Stopwatch::start();
    let p = perceive([&images[0], &images[1], &images[2]], &cams, &world_from_rover(&estimate), &params)?;
    let perceive_s = clock.elapsed_s();
    let clock = Stopwatch::start();
    let hz = p.map.hazards(params.hazard_factor, &rover)?;
    let hazards_s = clock.elapsed_s();
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let dem = p.map.dem();
    dem.write_geotiff(&a.out.join("local-dem.tif"))?;
    p.map.count_grid().write_geotiff(&a.out.join("local-count.tif"))?;
    let grid = hz.grid();
    let codes: Vec<f32> = hz.class.iter().map(|&c| c as u8 as f32).collect();
    let (ox, oy) = grid.origin();
    vap_dem::Dem::from_heights(ox, oy, grid.spacing(), grid.width(), grid.height(), codes)?
        .write_geotiff(&a.out.join("hazards.tif"))?;
    let (w, h, rgb) = hz.picture_rgb();
    vap_vision::io::write_rgb_png(a.out.join("hazards.png"), w, h, &rgb)?;
    let bench = match a.bench {
        None => serde_json::Value::Null,
        Some(0) => anyhow::bail!("--bench: give at least one run"),
        Some(runs) => {
            let (mut cycle, mut perception, mut hazards) = (Vec::new(), Vec::new(), Vec::new());
            for _ in 0..runs {
                let clock = Stopwatch::start();
                let p = perceive([&images[0], &images[1], &images[2]], &cams, &world_from_rover(&estimate), &params)?;
                let seen_ms = 1e3 * clock.elapsed_s();
                std::hint::black_box(p.map.hazards(params.hazard_factor, &rover)?);
                let all_ms = 1e3 * clock.elapsed_s();
                cycle.push(all_ms);
                perception.push(seen_ms);
                hazards.push(all_ms - seen_ms);
            }
            let stats = |mut v: Vec<f64>| {
                v.sort_by(f64::total_cmp);
                serde_json::json!({"median_ms": v[v.len() / 2], "min_ms": v[0], "max_ms": v[v.len() - 1]})
            };
            serde_json::json!({
                "runs": runs,
                "simd": vap_vision::simd_name(),
                "cores": std::thread::available_parallelism().map_or(1, |n| n.get()),
                "cycle": stats(cycle),
                "perceive": stats(perception),
                "hazards": stats(hazards),
            })
        }
    };
    let line = serde_json::json!({
        "capture": p.stats,
        "pose_estimate": estimate,
        "local_map": {"origin_m": dem.origin(), "cell_m": dem.spacing(), "posts": [dem.width(), dem.height()], "known_posts": dem.known_count()},
        "hazard_map": {"cell_m": grid.spacing(), "classes": hz.counts()},
        "perceive_s": perceive_s,
        "hazards_s": hazards_s,
        "bench": bench,
    });
    println!("{line}");
    Ok(())
}
