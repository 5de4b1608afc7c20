//! `vap map`: maps from the orbiter's images (library: `vap_mapping`).
//!
//! - `vap map dem --pair DIR [--spacing M] --out dem.tif [--png FILE] [--heights LO,HI]
//!   [--window W] [--refinement affine|parabola] [--layers] [--fill] [--threads N]
//!   [--bench]`: the orbital DEM from what `vap world render --view orbiter --out DIR`
//!   writes (`orbiter1.png`, `orbiter2.png`, `orbiter1.json`, `orbiter2.json`), as a
//!   32-bit float GeoTIFF with NaN nodata, optionally a hillshade PNG; `--layers` also
//!   writes `<out>-count.tif` and `<out>-spread.tif` (and `<out>-filled.tif` with
//!   `--fill`, the gaps filled: a separate, marked layer). Prints the pipeline's report as
//!   one JSON line; `--bench` adds the wall time of each step and the peak memory.
//!   Without `--heights` the search spans the height where the optical axes meet
//!   +- [`vap_mapping::site_map::DEFAULT_HALF_HEIGHT_RANGE_M`].
//! - `vap map eval --dem dem.tif --truth truth.tif [--region x0,y0,x1,y1]
//!   [--central F]`: one JSON line, `rmse_m`, `median_abs_m`, `p95_abs_m`, `bias_m`,
//!   `valid_fraction` (and the post counts) over the common footprint
//!   (`vap_mapping::orbital::eval`); `--central 0.5` keeps the central half of the
//!   truth's extent in each direction; `--error-png` and `--dem-png` draw the error map
//!   and the hillshade of the evaluated posts.
//! - `vap map layers`, `vap map landmarks` ([`crate::cli::map_layers`]) and
//!   `vap map routes` ([`crate::cli::map_routes`]).

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use vap_clock::Stopwatch;

use crate::cli::world::parse_floats;
use vap_dem::Dem;
use vap_mapping::orbital::eval::{self, Region};
use vap_mapping::orbital::{self, OrbitalParams, Refinement};

/// `vap map` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// The orbital DEM from the orbiter's stereo pair and its two camera models.
    Dem(DemArgs),
    /// A DEM against a truth DEM (e.g. `vap world dem`): RMSE, median, 95 %, bias, valid fraction.
    Eval(EvalArgs),
    /// Map layers on a DEM: slope, roughness, step height, traversability for a rover.
    Layers(crate::cli::map_layers::LayersArgs),
    /// Landmarks on a DEM: crater rims and rocks, with descriptors a rover can match.
    Landmarks(crate::cli::map_layers::LandmarksArgs),
    /// The route network on a DEM: alternatives within pitch, roll and step limits, as GeoJSON.
    Routes(crate::cli::map_routes::RoutesArgs),
    /// An absolute fix: a local map (e.g. `vap perceive`'s) registered on an orbital DEM.
    Register(RegisterArgs),
}

/// Arguments of `vap map register`.
#[derive(Debug, clap::Args)]
pub struct RegisterArgs {
    /// The local elevation map (GeoTIFF, e.g. `vap perceive`'s `local-dem.tif`).
    #[arg(long)]
    pub local: PathBuf,
    /// The orbital DEM (GeoTIFF, e.g. a run's `dem.tif` or `vap map dem`'s).
    #[arg(long)]
    pub orbital: PathBuf,
    /// The rover's position estimate `x,y`, metres: the centre of the search and of the
    /// heading offset.
    #[arg(long, allow_hyphen_values = true)]
    pub at: String,
    /// Half side of the square of translations searched, metres (default: the
    /// registration's own).
    #[arg(long)]
    pub search: Option<f64>,
}

/// Sub-pixel refinement (command-line form of [`Refinement`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RefinementArg {
    /// Least-squares matching with an affine warp (knows the foreshortening).
    Affine,
    /// The correlator's parabola.
    Parabola,
}

/// Arguments of `vap map dem`.
#[derive(Debug, clap::Args)]
pub struct DemArgs {
    /// Folder with orbiter1.png, orbiter2.png, orbiter1.json, orbiter2.json.
    #[arg(long)]
    pub pair: PathBuf,
    /// Post spacing, metres (default: twice the ground sample distance).
    #[arg(long)]
    pub spacing: Option<f64>,
    /// Output GeoTIFF.
    #[arg(long)]
    pub out: PathBuf,
    /// Also write a hillshade of the DEM (PNG, north up, unknown posts black).
    #[arg(long)]
    pub png: Option<PathBuf>,
    /// Height range searched, `lo,hi` metres.
    #[arg(long, value_parser = parse_pair, allow_hyphen_values = true)]
    pub heights: Option<[f64; 2]>,
    /// Correlation window (default: derived from the foreshortening).
    #[arg(long)]
    pub window: Option<usize>,
    /// Sub-pixel refinement.
    #[arg(long, value_enum, default_value = "affine")]
    pub refinement: RefinementArg,
    /// Also write the count and spread layers beside the DEM.
    #[arg(long)]
    pub layers: bool,
    /// Also write a gap-filled copy (`<out>-filled.tif`, with --layers).
    #[arg(long)]
    pub fill: bool,
    /// Worker threads (0: all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Print each step's wall time and the peak memory in the JSON line.
    #[arg(long)]
    pub bench: bool,
}

/// Arguments of `vap map eval`.
#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// The DEM to evaluate (GeoTIFF).
    #[arg(long)]
    pub dem: PathBuf,
    /// The truth DEM (GeoTIFF, e.g. from `vap world dem`).
    #[arg(long)]
    pub truth: PathBuf,
    /// Only posts inside `x_min,y_min,x_max,y_max` (metres).
    #[arg(long, value_parser = parse_region, allow_hyphen_values = true, conflicts_with = "central")]
    pub region: Option<Region>,
    /// Only the central fraction (per side) of the truth's extent, e.g. 0.5.
    #[arg(long)]
    pub central: Option<f64>,
    /// Also write the error map `dem - truth` over the evaluated posts (PNG, north up,
    /// false colour from -0.5 m (violet) to +0.5 m (red), unknown black).
    #[arg(long)]
    pub error_png: Option<PathBuf>,
    /// Also write the hillshade of the evaluated posts (PNG, north up).
    #[arg(long)]
    pub dem_png: Option<PathBuf>,
}

/// Half the range of the error map's colours, metres.
pub const ERROR_PICTURE_HALF_RANGE_M: f32 = 0.5;

fn parse_pair(s: &str) -> Result<[f64; 2], String> {
    parse_floats::<2>(s)
}

fn parse_region(s: &str) -> Result<Region, String> {
    let [x_min, y_min, x_max, y_max] = parse_floats::<4>(s)?;
    if x_max <= x_min || y_max <= y_min {
        return Err(format!("region {s:?} is empty: use x_min,y_min,x_max,y_max with x_max > x_min, y_max > y_min"));
    }
    Ok(Region { x_min, y_min, x_max, y_max })
}

/// Runs a `vap map` subcommand.
pub fn run(command: Command) -> anyhow::Result<()> {
    match command {
        Command::Dem(a) => {
            let line = dem(&a)?;
            println!("{line}");
            Ok(())
        }
        Command::Eval(a) => {
            println!("{}", serde_json::to_string(&evaluate(&a)?)?);
            Ok(())
        }
        Command::Layers(a) => crate::cli::map_layers::run_layers(&a),
        Command::Landmarks(a) => crate::cli::map_layers::run_landmarks(&a),
        Command::Routes(a) => crate::cli::map_routes::run_routes(&a),
        Command::Register(a) => {
            println!("{}", register(&a)?);
            Ok(())
        }
    }
}

/// `vap map register`: the registration's JSON line (the fix, or the reason it was refused).
pub fn register(a: &RegisterArgs) -> anyhow::Result<String> {
    let local = Dem::read_geotiff(&a.local).with_context(|| format!("--local {}", a.local.display()))?;
    let orbital = Dem::read_geotiff(&a.orbital).with_context(|| format!("--orbital {}", a.orbital.display()))?;
    let at: Vec<f64> =
        a.at.split(',')
            .map(|v| v.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|e| anyhow::anyhow!("--at {:?}: expected x,y in metres ({e})", a.at))?;
    let [x, y] = at[..] else { anyhow::bail!("--at {:?}: expected two numbers, x,y in metres", a.at) };
    let mut params = vap_mapping::register::RegisterParams::default();
    if let Some(m) = a.search {
        params.search_m = m;
    }
    Ok(match vap_mapping::register::register(&local, &orbital, [x, y], &params) {
        Ok(r) => serde_json::json!({
            "fix": true,
            "offset_m": r.offset_m,
            "yaw_deg": r.yaw_rad.to_degrees(),
            "sigma_m": r.sigma_m,
            "vertical_m": r.vertical_m,
            "residual_m": r.residual_m,
            "samples": r.samples,
            "distinctness": r.distinctness,
        }),
        Err(e) => serde_json::json!({ "fix": false, "refused": e.to_string() }),
    }
    .to_string())
}

/// `<out>-<suffix>.tif` beside `out`.
fn beside(out: &Path, suffix: &str) -> PathBuf {
    let stem = out.file_stem().map_or_else(|| "dem".into(), |s| s.to_string_lossy().into_owned());
    out.with_file_name(format!("{stem}-{suffix}.tif"))
}

/// `vap map dem`: builds and writes the DEM; returns the JSON line.
pub fn dem(a: &DemArgs) -> anyhow::Result<String> {
    if let Some(s) = a.spacing
        && !(s.is_finite() && s > 0.0)
    {
        bail!("--spacing: {s} must be a number > 0 (metres)");
    }
    let clock = Stopwatch::start();
    let ([i1, i2], [c1, c2]) =
        orbital::read_pair_dir(&a.pair).with_context(|| format!("--pair {}", a.pair.display()))?;
    let t_read = clock.elapsed_s();
    let [lo, hi] = match a.heights {
        Some(h) => h,
        None => vap_mapping::site_map::default_heights(&c1, &c2)
            .context("the optical axes do not meet in front of the cameras")?,
    };
    let params = OrbitalParams {
        spacing_m: a.spacing,
        window: a.window,
        refinement: match a.refinement {
            RefinementArg::Affine => Refinement::Affine,
            RefinementArg::Parabola => Refinement::Parabola,
        },
        fill: a.fill,
        threads: a.threads,
        ..OrbitalParams::new(lo, hi)
    };
    let mut steps: Vec<(String, f64)> = Vec::new();
    let start = clock.elapsed_s();
    let mut last = start;
    // A step is named by the first word of its messages; repeated messages (a long step's
    // progress) extend it.
    let mut progress = |s: &str| {
        let now = clock.elapsed_s();
        eprintln!("map: {s} ...");
        let key = s.split_whitespace().next().unwrap_or(s).to_string();
        if steps.last().is_some_and(|(k, _)| *k == key) {
            return;
        }
        if let Some(prev) = steps.last_mut() {
            prev.1 = now - last;
        }
        last = now;
        steps.push((key, 0.0));
    };
    let out = orbital::build_dem([&i1, &i2], [&c1, &c2], &params, &mut progress)?;
    let end = clock.elapsed_s();
    if let Some(prev) = steps.last_mut() {
        prev.1 = end - last;
    }
    out.dem.write_geotiff(&a.out).with_context(|| format!("writing {}", a.out.display()))?;
    if a.layers {
        out.count.write_geotiff(&beside(&a.out, "count"))?;
        out.spread_m.write_geotiff(&beside(&a.out, "spread"))?;
        if let Some(f) = &out.filled {
            f.write_geotiff(&beside(&a.out, "filled"))?;
        }
    }
    if let Some(p) = &a.png {
        let (w, h, rgb) = vap_mapping::site_map::hillshade_rgb(&out.dem);
        vap_vision::io::write_rgb_png(p, w, h, &rgb).with_context(|| format!("writing {}", p.display()))?;
    }
    eprintln!(
        "map: wrote {} ({} x {} posts at {:.3} m, {:.1} % known)",
        a.out.display(),
        out.dem.width(),
        out.dem.height(),
        out.report.spacing_m,
        100.0 * out.report.known_posts as f64 / out.report.posts as f64
    );
    let mut v = serde_json::to_value(&out.report)?;
    v["heights_m"] = serde_json::json!([lo, hi]);
    if a.bench {
        v["bench"] = serde_json::json!({
            "read_s": t_read,
            "dem_s": end - start,
            "steps_s": steps.iter().map(|(k, t)| serde_json::json!({k: t})).collect::<Vec<_>>(),
            "threads": if a.threads == 0 { rayon_threads() } else { a.threads },
            "peak_rss_mb": crate::cli::stereo::peak_rss_mb(),
        });
    }
    Ok(serde_json::to_string(&v)?)
}

fn rayon_threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// `vap map eval`.
pub fn evaluate(a: &EvalArgs) -> anyhow::Result<eval::DemErrors> {
    let dem = Dem::read_geotiff(&a.dem).with_context(|| format!("--dem {}", a.dem.display()))?;
    let truth = Dem::read_geotiff(&a.truth).with_context(|| format!("--truth {}", a.truth.display()))?;
    let region = match (a.region, a.central) {
        (Some(r), _) => Some(r),
        (None, Some(f)) => {
            if !(f > 0.0 && f <= 1.0) {
                bail!("--central: {f} must be in (0, 1]");
            }
            Some(central_region(&truth, f))
        }
        (None, None) => None,
    };
    let errors = eval::evaluate(&dem, &truth, region.as_ref())?;
    let part = match &region {
        Some(r) => eval::crop(&dem, r).context("the region holds no post of the DEM")?,
        None => dem,
    };
    if let Some(p) = &a.dem_png {
        let (w, h, rgb) = vap_mapping::site_map::hillshade_rgb(&part);
        vap_vision::io::write_rgb_png(p, w, h, &rgb).with_context(|| format!("writing {}", p.display()))?;
    }
    if let Some(p) = &a.error_png {
        let e = eval::error_map(&part, &truth);
        let (w, h) = (e.width(), e.height());
        // Picture rows run north to south.
        let data =
            (0..h).flat_map(|r| (0..w).map(move |c| (c, h - 1 - r))).map(|(c, r)| e.get(c, r).unwrap_or(f32::NAN));
        let map = vap_vision::FloatMap::from_vec(w, h, data.collect())?;
        let rgb = vap_vision::colour::colourise(&map, -ERROR_PICTURE_HALF_RANGE_M, ERROR_PICTURE_HALF_RANGE_M);
        vap_vision::io::write_rgb_png(p, w, h, &rgb).with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(errors)
}

/// The central `fraction` (per side) of a DEM's extent.
pub fn central_region(dem: &Dem, fraction: f64) -> Region {
    let (x0, y0) = dem.origin();
    let (x1, y1) = dem.post_xy(dem.width() - 1, dem.height() - 1);
    let (cx, cy, hx, hy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.5 * fraction * (x1 - x0), 0.5 * fraction * (y1 - y0));
    Region { x_min: cx - hx, y_min: cy - hy, x_max: cx + hx, y_max: cy + hy }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::world;

    fn dem_args(pair: &Path, out: &Path) -> DemArgs {
        DemArgs {
            pair: pair.to_path_buf(),
            spacing: Some(1.0),
            out: out.to_path_buf(),
            png: Some(out.with_extension("png")),
            heights: None,
            window: None,
            refinement: RefinementArg::Affine,
            layers: true,
            fill: true,
            threads: 0,
            bench: true,
        }
    }

    /// `vap world render --view orbiter` then `vap map dem` then `vap map eval` against
    /// `vap world dem`, on a small site (256 m, a 256-pixel pair covering 128 m).
    #[test]
    fn render_then_map_then_evaluate_against_the_truth() {
        let dir = tempfile::tempdir().unwrap();
        let site = dir.path().join("site.toml");
        std::fs::write(&site, "seed = 4\nsize_m = 256\n[craters]\nmax_diameter_m = 40\n").unwrap();
        let pair = dir.path().join("pair");
        world::run(world::Command::Render(world::RenderArgs {
            site: Some(site.clone()),
            view: world::View::Orbiter,
            pose: None,
            sun: None,
            pan_tilt: None,
            size: Some(256),
            noise: None,
            pictures: false,
            out: pair.clone(),
        }))
        .unwrap();
        let truth = dir.path().join("truth.tif");
        world::run(world::Command::Dem(world::DemArgs {
            site: Some(site),
            spacing: 1.0,
            out: truth.clone(),
            ortho: None,
            picture: None,
        }))
        .unwrap();
        let out = dir.path().join("dem.tif");
        let line = dem(&dem_args(&pair, &out)).unwrap();
        let v: serde_json::Value = serde_json::from_str(&line).unwrap();
        assert_eq!(v["spacing_m"], 1.0);
        assert!(v["bench"]["dem_s"].as_f64().unwrap() > 0.0, "{line}");
        for f in ["dem.tif", "dem.png", "dem-count.tif", "dem-spread.tif", "dem-filled.tif"] {
            assert!(dir.path().join(f).exists(), "{f}");
        }
        let pictures = (dir.path().join("err.png"), dir.path().join("shade.png"));
        let e = evaluate(&EvalArgs {
            dem: out.clone(),
            truth: truth.clone(),
            region: None,
            central: Some(0.25),
            error_png: Some(pictures.0.clone()),
            dem_png: Some(pictures.1.clone()),
        })
        .unwrap();
        assert!(pictures.0.exists() && pictures.1.exists());
        eprintln!("{}", serde_json::to_string(&e).unwrap());
        // Measured: RMSE 0.10 m, median 0.053 m, 98.7 % valid in the central 64 m.
        assert!(e.rmse_m < 0.2 && e.median_abs_m < 0.1 && e.bias_m.abs() < 0.05, "{e:?}");
        assert!(e.valid_fraction > 0.97, "{e:?}");
        let filled = Dem::read_geotiff(&dir.path().join("dem-filled.tif")).unwrap();
        assert_eq!(filled.known_count(), filled.width() * filled.height(), "the filled layer has no gap");
    }

    #[test]
    fn bad_inputs_name_the_problem() {
        let dir = tempfile::tempdir().unwrap();
        let msg = |e: anyhow::Error| format!("{e:#}");
        let out = dir.path().join("d.tif");
        // Missing files.
        let e = msg(dem(&dem_args(dir.path(), &out)).unwrap_err());
        assert!(e.contains("orbiter1.png"), "{e}");
        // A malformed camera file, then images that do not match their cameras.
        let img = vap_vision::GrayImage::filled(32, 32, 7);
        for n in [1, 2] {
            vap_vision::io::write_png(dir.path().join(format!("orbiter{n}.png")), &img).unwrap();
        }
        std::fs::write(dir.path().join("orbiter1.json"), "{\"width\": 32}").unwrap();
        std::fs::write(dir.path().join("orbiter2.json"), "{}").unwrap();
        let e = msg(dem(&dem_args(dir.path(), &out)).unwrap_err());
        assert!(e.contains("orbiter1.json") && e.contains("not a camera"), "{e}");
        let [c1, c2] = vap_terrain::OrbiterRig { size_px: 64, ..Default::default() }.cameras([0.0; 3]).unwrap();
        c1.write(dir.path().join("orbiter1.json")).unwrap();
        c2.write(dir.path().join("orbiter2.json")).unwrap();
        let e = msg(dem(&dem_args(dir.path(), &out)).unwrap_err());
        assert!(e.contains("image 1 is 32x32 pixels but its camera is 64x64"), "{e}");
        let e = msg(dem(&DemArgs { spacing: Some(-1.0), ..dem_args(dir.path(), &out) }).unwrap_err());
        assert!(e.contains("--spacing"), "{e}");
        // An all-NaN DEM against a truth.
        let truth = dir.path().join("t.tif");
        Dem::from_heights(0.0, 0.0, 1.0, 4, 4, vec![1.0; 16]).unwrap().write_geotiff(&truth).unwrap();
        Dem::new(0.0, 0.0, 1.0, 4, 4).unwrap().write_geotiff(&out).unwrap();
        let e =
            msg(evaluate(&EvalArgs { dem: out, truth, region: None, central: None, error_png: None, dem_png: None })
                .unwrap_err());
        assert!(e.contains("all NaN"), "{e}");
        assert!(parse_region("1,1,0,2").unwrap_err().contains("empty"));
    }

    #[test]
    fn register_finds_the_estimate_s_error_and_names_bad_positions() {
        let dir = tempfile::tempdir().unwrap();
        let f = |x: f64, y: f64| 0.5 * (x / 3.0).sin() * (y / 2.5).cos() + 0.3 * ((x + y) / 1.7).sin();
        // The orbital map: 1 m posts over 60 m x 60 m.
        let orbital: Vec<f32> =
            (0..61 * 61).map(|k| f((k % 61) as f64 - 30.0, (k / 61) as f64 - 30.0) as f32).collect();
        let orbital = Dem::from_heights(-30.0, -30.0, 1.0, 61, 61, orbital).unwrap();
        // The rover truly at (2, 1), believing itself at (2.4, 0.7): it places the ground it
        // sees 0.4 m east and 0.3 m south of where it is (8 m x 8 m at 5 cm).
        let (truth, estimate) = ([2.0, 1.0], [2.4, 0.7]);
        let err = [estimate[0] - truth[0], estimate[1] - truth[1]];
        let (ox, oy) = (estimate[0] - 4.0, estimate[1] - 4.0);
        let local: Vec<f32> = (0..161 * 161)
            .map(|k| f(ox + 0.05 * (k % 161) as f64 - err[0], oy + 0.05 * (k / 161) as f64 - err[1]) as f32)
            .collect();
        let local = Dem::from_heights(ox, oy, 0.05, 161, 161, local).unwrap();
        let (lp, op) = (dir.path().join("local.tif"), dir.path().join("orbital.tif"));
        local.write_geotiff(&lp).unwrap();
        orbital.write_geotiff(&op).unwrap();
        let args = |at: &str| RegisterArgs { local: lp.clone(), orbital: op.clone(), at: at.into(), search: Some(2.0) };
        let v: serde_json::Value = serde_json::from_str(&register(&args("2.4,0.7")).unwrap()).unwrap();
        assert_eq!(v["fix"], true, "{v}");
        let t = [v["offset_m"][0].as_f64().unwrap(), v["offset_m"][1].as_f64().unwrap()];
        assert!((t[0] + err[0]).hypot(t[1] + err[1]) < 0.1, "offset {t:?} for an error {err:?}: {v}");
        for bad in ["2.4", "2.4,x", "1,2,3"] {
            let e = register(&args(bad)).unwrap_err().to_string();
            assert!(e.contains("--at") && e.contains(bad), "{bad}: {e}");
        }
    }
}
