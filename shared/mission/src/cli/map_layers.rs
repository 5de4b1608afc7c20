//! `vap map layers` and `vap map landmarks`: map layers and landmarks on any DEM
//! (the science is `vap_mapping::layers` and `vap_mapping::landmarks`; this module only
//! parses arguments, reads files and prints).
//!
//! - `vap map layers --dem dem.tif --out DIR [--rover rover.toml]` writes
//!   `slope_deg`, `roughness_m`, `step_m` and `traversability` as `.tif` (32-bit float
//!   GeoTIFF, unknown NaN; traversability as class codes 0 unknown, 1 free, 2 caution,
//!   3 hazard) and `.png` (north up, unknown black) in DIR, and prints the share of each
//!   class. The rover file is [`TraversabilityParams`] in TOML (every field optional;
//!   the defaults are the simulator's chassis).
//! - `vap map landmarks --dem dem.tif [--pair DIR] --out landmarks.json` writes the
//!   craters and rocks found, with their descriptors, as the documented JSON file of
//!   `vap_mapping::landmarks`. With `--pair`, the orbiter's views' camera files
//!   `DIR/orbiter1.json` and `DIR/orbiter2.json` (as `vap world render --view orbiter`
//!   writes them) give each landmark its pixel position in both views.

use std::path::{Path, PathBuf};

use anyhow::Context;
use vap_dem::Dem;
use vap_geometry::Camera;
use vap_mapping::landmarks::{LandmarkKind, LandmarkParams, find_landmarks};
use vap_mapping::layers::{TraversabilityParams, compute_layers};

/// Arguments of `vap map layers`.
#[derive(Debug, clap::Args)]
pub struct LayersArgs {
    /// The DEM (32-bit float GeoTIFF, as `vap world dem` or `vap map dem` write it).
    #[arg(long)]
    pub dem: PathBuf,
    /// Rover parameters (TOML: wheelbase_m, track_m, clearance_m, wheel_radius_m, max_roll_deg,
    /// max_pitch_deg, caution_fraction); default: the simulator's chassis.
    #[arg(long)]
    pub rover: Option<PathBuf>,
    /// Output folder (created).
    #[arg(long)]
    pub out: PathBuf,
}

/// Arguments of `vap map landmarks`.
#[derive(Debug, clap::Args)]
pub struct LandmarksArgs {
    /// The DEM (32-bit float GeoTIFF).
    #[arg(long)]
    pub dem: PathBuf,
    /// Folder of the orbiter's pair (`orbiter1.json`, `orbiter2.json`): adds each
    /// landmark's pixel position in both views.
    #[arg(long)]
    pub pair: Option<PathBuf>,
    /// Output landmark file (JSON).
    #[arg(long)]
    pub out: PathBuf,
}

fn read_dem(path: &Path) -> anyhow::Result<Dem> {
    Dem::read_geotiff(path).with_context(|| format!("reading the DEM {}", path.display()))
}

/// Runs `vap map layers`.
pub fn run_layers(a: &LayersArgs) -> anyhow::Result<()> {
    let dem = read_dem(&a.dem)?;
    let params = match &a.rover {
        None => TraversabilityParams::default(),
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            toml::from_str(&text).with_context(|| format!("rover file {}", p.display()))?
        }
    };
    let layers = compute_layers(&dem, &params).with_context(|| format!("layers of {}", a.dem.display()))?;
    layers.write(&a.out).with_context(|| format!("writing the layers in {}", a.out.display()))?;
    let c = layers.counts();
    let n = (dem.width() * dem.height()) as f64;
    let pc = |k: usize| 100.0 * k as f64 / n;
    println!(
        "layers of {} ({}x{} posts at {} m, footprint radius {:.2} m): free {:.1} %, caution {:.1} %, hazard {:.1} %, unknown {:.1} %",
        a.dem.display(),
        dem.width(),
        dem.height(),
        dem.spacing(),
        layers.footprint_radius_m,
        pc(c.free),
        pc(c.caution),
        pc(c.hazard),
        pc(c.unknown)
    );
    println!("wrote {}", a.out.display());
    Ok(())
}

/// Runs `vap map landmarks`.
pub fn run_landmarks(a: &LandmarksArgs) -> anyhow::Result<()> {
    let dem = read_dem(&a.dem)?;
    let mut file = find_landmarks(&dem, &LandmarkParams::default())
        .with_context(|| format!("landmarks of {}", a.dem.display()))?;
    if let Some(dir) = &a.pair {
        let cams = ["orbiter1.json", "orbiter2.json"]
            .iter()
            .map(|n| {
                let p = dir.join(n);
                Camera::read(&p).with_context(|| format!("reading the orbiter camera {}", p.display()))
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        file.add_image_positions(&cams);
    }
    file.write(&a.out)?;
    println!(
        "landmarks of {}: {} craters, {} rocks; wrote {}",
        a.dem.display(),
        file.of_kind(LandmarkKind::Crater).count(),
        file.of_kind(LandmarkKind::Rock).count(),
        a.out.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use vap_mapping::landmarks::LandmarkFile;
    use vap_mapping::layers::LAYER_FILES;

    /// The simulator's chassis and the map's defaults are the same numbers.
    #[test]
    fn traversability_defaults_are_the_simulators_chassis() {
        let g = vap_terrain::vehicle::RoverGeometry::default();
        let t = TraversabilityParams::default();
        assert_eq!(
            (t.wheelbase_m, t.track_m, t.clearance_m, t.wheel_radius_m, t.max_roll_deg, t.max_pitch_deg),
            (g.wheelbase_m, g.track_m, g.clearance_m, g.wheel_radius_m, g.max_roll_deg, g.max_pitch_deg)
        );
    }

    fn small_site_dem(dir: &Path) -> PathBuf {
        let site = vap_terrain::Site::new(vap_terrain::SiteConfig::default()).unwrap();
        let dem = vap_terrain::export::truth_dem_region(&site, -60.0, -60.0, 1.0, 121, 121).unwrap();
        let path = dir.join("dem.tif");
        dem.write_geotiff(&path).unwrap();
        path
    }

    #[test]
    fn layers_and_landmarks_commands_write_their_files() {
        let dir = tempfile::tempdir().unwrap();
        let dem = small_site_dem(dir.path());
        let out = dir.path().join("layers");
        run_layers(&LayersArgs { dem: dem.clone(), rover: None, out: out.clone() }).unwrap();
        for name in LAYER_FILES {
            assert!(out.join(format!("{name}.tif")).exists() && out.join(format!("{name}.png")).exists(), "{name}");
        }
        let rover = dir.path().join("rover.toml");
        std::fs::write(&rover, "clearance_m = 0.5\n").unwrap();
        run_layers(&LayersArgs { dem: dem.clone(), rover: Some(rover.clone()), out: dir.path().join("l2") }).unwrap();
        std::fs::write(&rover, "clearance = 0.5\n").unwrap();
        let e =
            run_layers(&LayersArgs { dem: dem.clone(), rover: Some(rover), out: dir.path().join("l3") }).unwrap_err();
        assert!(format!("{e:#}").contains("clearance"), "{e:#}");
        let json = dir.path().join("landmarks.json");
        run_landmarks(&LandmarksArgs { dem: dem.clone(), pair: None, out: json.clone() }).unwrap();
        let file = LandmarkFile::read(&json).unwrap();
        assert_eq!(file.dem.width, 121);
        assert!(!file.landmarks.is_empty());
        assert!(file.landmarks.iter().all(|l| l.orbiter_px.is_none()));
        // With the orbiter's camera files (as `vap world render --view orbiter` writes
        // them), every landmark gets its pixel in both views.
        let pair = dir.path().join("orbiter");
        std::fs::create_dir_all(&pair).unwrap();
        let cams = vap_terrain::OrbiterRig::default().cameras([0.0, 0.0, 0.0]).unwrap();
        for (k, cam) in cams.iter().enumerate() {
            cam.write(pair.join(format!("orbiter{}.json", k + 1))).unwrap();
        }
        let e = run_landmarks(&LandmarksArgs { dem: dem.clone(), pair: Some(dir.path().into()), out: json.clone() })
            .unwrap_err();
        assert!(format!("{e:#}").contains("orbiter1.json"), "{e:#}");
        run_landmarks(&LandmarksArgs { dem, pair: Some(pair), out: json.clone() }).unwrap();
        let file = LandmarkFile::read(&json).unwrap();
        for l in &file.landmarks {
            let px = l.orbiter_px.as_ref().expect("orbiter pixels");
            assert_eq!(px.len(), 2);
            for (cam, uv) in cams.iter().zip(px) {
                let want = cam.project(&vap_geometry::nalgebra::Point3::new(l.x_m, l.y_m, l.z_m)).unwrap();
                let uv = uv.expect("the site centre is in both views");
                assert!((uv[0] - want.x).abs() < 1e-6 && (uv[1] - want.y).abs() < 1e-6, "{l:?}");
            }
        }
    }

    #[test]
    fn bad_dems_are_named() {
        let dir = tempfile::tempdir().unwrap();
        // A DEM of unknown posts only.
        let all_nan = dir.path().join("nan.tif");
        Dem::new(0.0, 0.0, 1.0, 20, 20).unwrap().write_geotiff(&all_nan).unwrap();
        let e = run_layers(&LayersArgs { dem: all_nan.clone(), rover: None, out: dir.path().join("o") }).unwrap_err();
        assert!(format!("{e:#}").contains("no known height"), "{e:#}");
        let e = run_landmarks(&LandmarksArgs { dem: all_nan, pair: None, out: dir.path().join("l.json") }).unwrap_err();
        assert!(format!("{e:#}").contains("no known height"), "{e:#}");
        // A GeoTIFF whose pixel scale is 0: the two scale doubles (0.5, 0.5) patched to 0.
        let good = dir.path().join("good.tif");
        Dem::from_fn(0.0, 0.0, 0.5, 8, 8, |x, _| x as f32).unwrap().write_geotiff(&good).unwrap();
        let mut bytes = std::fs::read(&good).unwrap();
        let half: Vec<u8> = [0.5f64.to_le_bytes(), 0.5f64.to_le_bytes()].concat();
        let at = bytes.windows(16).position(|w| w == half.as_slice()).expect("pixel scale in the file");
        bytes[at..at + 16].fill(0);
        let zero = dir.path().join("zero.tif");
        std::fs::write(&zero, bytes).unwrap();
        let e = run_layers(&LayersArgs { dem: zero.clone(), rover: None, out: dir.path().join("o2") }).unwrap_err();
        let msg = format!("{e:#}");
        assert!(msg.contains("spacing") && msg.contains("zero.tif"), "{msg}");
    }
}
