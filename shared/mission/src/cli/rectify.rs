//! `vap rectify`: binocular and trinocular rectification of raw views.
//!
//! - `vap rectify --cameras c1.json c2.json c3.json --images i1 i2 i3 --out DIR` writes the
//!   rectified images (`rect1.png`...), their valid-pixel masks (`mask1.png`...), their
//!   camera files (`rect1.json`...) and the rectified geometry (`geometry.json`: focal
//!   length, baselines, reference vectors, distortion of each image). Two cameras give a
//!   binocular rectification.
//! - `vap rectify map --cameras ... --points FILE.json` maps raw pixels given per image
//!   (`{"image1": [[x, y], ...], "image2": ..., "image3": ...}`) to rectified pixels and
//!   prints them as JSON of the same shape (`--binocular` with two cameras).
//! - `vap rectify distortion --cameras c1.json c2.json c3.json` prints the distortion of
//!   each rectified image for the paper's shared reference vectors and for Ayache-Hansen.
//! - `vap rectify trinocular` matches 1-2 along rows and 1-3 along columns and fuses the
//!   depths; `vap rectify calibrate` calibrates a camera from known marks.
//! - `vap rectify l-rig --out DIR` writes the camera files of an ideal L rig (the paper's
//!   mast) to start from.
//!
//! This module reads the arguments and the files, calls the libraries and writes and
//! prints what they return: the geometry and its JSON files are `vap_geometry`'s
//! (`Rectification`, `DistortionReport`, `files`), the pipeline from raw views is
//! `vap_vision::perception`'s, the matching `vap_vision::trinocular`'s.

use std::path::{Path, PathBuf};

use anyhow::{Context, ensure};
use vap_geometry::calib::DistortionModel;
use vap_geometry::rectify::l_rig;
use vap_geometry::{Camera, DistortionReport, ImagePoints, MarksFile, Rectification, ReferenceChoice};
use vap_vision::GrayImage;
use vap_vision::perception::{rectified_truth, rectify_and_match_trinocular, rectify_views};

/// Reference vectors on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Choice {
    /// The paper's: the same U (along C1C2) and V (along C1C3) for the three images.
    Shared,
    /// Ayache-Hansen (1988): also columns of image 2 match rows of image 3 (V3 = U2).
    AyacheHansen,
}

impl From<Choice> for ReferenceChoice {
    fn from(c: Choice) -> Self {
        match c {
            Choice::Shared => ReferenceChoice::Shared,
            Choice::AyacheHansen => ReferenceChoice::AyacheHansen,
        }
    }
}

/// `vap rectify`: rectify images, or one of the subcommands.
#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct Args {
    /// A subcommand; without one, rectify images.
    #[command(subcommand)]
    pub command: Option<Command>,
    /// Rectify images (the default action).
    #[command(flatten)]
    pub images: ImagesArgs,
}

/// Arguments of the default action.
#[derive(Debug, clap::Args)]
pub struct ImagesArgs {
    /// Camera files of cameras 1, 2 (beside 1: rows) and optionally 3 (above or below 1:
    /// columns).
    #[arg(long, num_args = 2..=3, required = true)]
    pub cameras: Vec<PathBuf>,
    /// Raw images, in the cameras' order (PNG, PGM/PPM, JPEG; read as grey).
    #[arg(long, num_args = 2..=3, required = true)]
    pub images: Vec<PathBuf>,
    /// Output folder (created).
    #[arg(long, required = true)]
    pub out: Option<PathBuf>,
    /// Reference vectors of a trinocular rectification.
    #[arg(long, value_enum, default_value_t = Choice::Shared)]
    pub choice: Choice,
}

/// Arguments of `vap rectify trinocular`.
#[derive(Debug, clap::Args)]
pub struct TrinocularArgs {
    /// Camera files of the three cameras (not with --demo).
    #[arg(long, num_args = 3, required_unless_present = "demo")]
    pub cameras: Vec<PathBuf>,
    /// Raw images of the three cameras (not with --demo).
    #[arg(long, num_args = 3, required_unless_present = "demo")]
    pub images: Vec<PathBuf>,
    /// Use the built-in synthetic occlusion scene (known depth) and score binocular
    /// against trinocular.
    #[arg(long, conflicts_with_all = ["cameras", "images"])]
    pub demo: bool,
    /// Output folder (created).
    #[arg(long)]
    pub out: PathBuf,
    /// Nearest depth searched, metres.
    #[arg(long, default_value_t = 1.5)]
    pub min_depth: f64,
    /// Farthest depth searched, metres.
    #[arg(long, default_value_t = 30.0)]
    pub max_depth: f64,
    /// Correlation criterion: c1|nssd, c2|ncc, c3|znssd, c4|zncc.
    #[arg(long, default_value = "c4")]
    pub criterion: vap_vision::Criterion,
    /// Correlation window side (odd, 3 to 19).
    #[arg(long, default_value_t = 7)]
    pub window: usize,
    /// Largest disagreement of the two pairs to fuse them, pixels of disparity.
    #[arg(long, default_value_t = 1.0)]
    pub tolerance: f64,
    /// True depth of raw image 1 along its optical axis (PFM, NaN or inf = unknown), as
    /// `vap world render --view mast` writes it: scores binocular against trinocular.
    #[arg(long, conflicts_with = "demo")]
    pub truth: Option<PathBuf>,
}

/// `vap rectify` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Map raw pixel coordinates to rectified ones; prints JSON on standard output.
    Map {
        /// Camera files (three, or two with --binocular).
        #[arg(long, num_args = 2..=3, required = true)]
        cameras: Vec<PathBuf>,
        /// JSON file: {"image1": [[x, y], ...], "image2": [...], "image3": [...]}.
        #[arg(long)]
        points: PathBuf,
        /// Binocular rectification of two cameras.
        #[arg(long)]
        binocular: bool,
        /// Reference vectors of a trinocular rectification.
        #[arg(long, value_enum, default_value_t = Choice::Shared)]
        choice: Choice,
    },
    /// Print the distortion of each rectified image for both choices of reference vectors.
    Distortion {
        /// Camera files of the three cameras.
        #[arg(long, num_args = 3, required = true)]
        cameras: Vec<PathBuf>,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Trinocular matching: rectify (shared vectors), correlate 1-2 along rows and 1-3 along
    /// columns, fuse the depths; writes depth.pfm (fused), depth12.pfm, depth13.pfm,
    /// sources.png (red 1-2 only, blue 1-3 only, green fused, yellow rejected), depth.png.
    Trinocular(TrinocularArgs),
    /// Calibrate a camera from known 3D marks and their pixels (DLT, then Levenberg-Marquardt
    /// over all parameters); writes the camera file and prints the RMS reprojection error.
    Calibrate {
        /// JSON: {"width": W, "height": H, "world": [[x, y, z], ...], "pixels": [[u, v], ...]}.
        #[arg(long)]
        marks: PathBuf,
        /// Also estimate radial-tangential distortion (k1 k2 p1 p2 k3).
        #[arg(long)]
        distortion: bool,
        /// Held-out marks (same format) to report the reprojection error on.
        #[arg(long)]
        check: Option<PathBuf>,
        /// Camera file to write.
        #[arg(long)]
        out: PathBuf,
    },
    /// Write the camera files of an ideal L rig (camera 2 right of 1, camera 3 above it).
    LRig {
        /// Output folder: c1.json, c2.json, c3.json.
        #[arg(long)]
        out: PathBuf,
        /// Image size (square), pixels.
        #[arg(long, default_value_t = 512)]
        size: u32,
        /// Focal length, pixels (12.5 mm on 16 um pixels: 781).
        #[arg(long, default_value_t = 781.25)]
        focal: f64,
        /// Distance between centres, metres.
        #[arg(long, default_value_t = 0.4)]
        baseline: f64,
    },
}

/// Runs `vap rectify`.
pub fn run(args: Args) -> anyhow::Result<()> {
    match args.command {
        None => {
            let ImagesArgs { cameras, images, out, choice } = args.images;
            let out = out.context("--out is required")?;
            rectify_images(&cameras, &images, &out, choice.into())
        }
        Some(Command::Map { cameras, points, binocular, choice }) => {
            let text = map_points(&cameras, &points, binocular, choice.into())?;
            println!("{text}");
            Ok(())
        }
        Some(Command::Distortion { cameras, json }) => {
            let report = distortion_report(&cameras)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                print!("{}", distortion_table(&report));
            }
            Ok(())
        }
        Some(Command::Trinocular(a)) => trinocular(&a),
        Some(Command::Calibrate { marks, distortion, check, out }) => {
            calibrate(&marks, distortion, check.as_deref(), &out).map(|text| println!("{text}"))
        }
        Some(Command::LRig { out, size, focal, baseline }) => {
            ensure!(size >= 2, "--size must be at least 2, got {size}");
            ensure!(focal > 0.0 && focal.is_finite(), "--focal must be positive, got {focal}");
            ensure!(baseline > 0.0 && baseline.is_finite(), "--baseline must be positive, got {baseline}");
            std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
            for (i, c) in l_rig(size, focal, baseline)?.iter().enumerate() {
                let path = out.join(format!("c{}.json", i + 1));
                c.write(&path)?;
                println!("{}", path.display());
            }
            Ok(())
        }
    }
}

fn read_cameras(paths: &[PathBuf]) -> anyhow::Result<Vec<Camera>> {
    paths.iter().map(|p| Camera::read(p).map_err(anyhow::Error::from)).collect()
}

fn read_images(paths: &[PathBuf]) -> anyhow::Result<Vec<GrayImage>> {
    paths.iter().map(|p| vap_vision::io::read_gray(p).map_err(anyhow::Error::from)).collect()
}

/// "a.json, b.json": the files named in an error's context.
fn file_list(paths: &[PathBuf]) -> String {
    paths.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
}

/// `vap rectify --cameras ... --images ... --out DIR`.
pub fn rectify_images(
    camera_paths: &[PathBuf],
    image_paths: &[PathBuf],
    out: &Path,
    choice: ReferenceChoice,
) -> anyhow::Result<()> {
    let cameras = read_cameras(camera_paths)?;
    let images = read_images(image_paths)?;
    let views = rectify_views(&cameras, &images, choice).with_context(|| {
        format!("rectifying images {} with cameras {}", file_list(image_paths), file_list(camera_paths))
    })?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    for (i, (img, mask)) in views.images.iter().zip(&views.masks).enumerate() {
        let n = i + 1;
        vap_vision::io::write_png(out.join(format!("rect{n}.png")), img)?;
        vap_vision::io::write_png(out.join(format!("mask{n}.png")), mask)?;
        match views.rectification.rectified_camera(n) {
            Ok(c) => c.write(out.join(format!("rect{n}.json")))?,
            Err(e) => eprintln!("rect{n}.json not written: {e}"),
        }
    }
    let file = views.geometry_file()?;
    file.write(out.join("geometry.json"))?;
    let g = &file.geometry;
    println!(
        "rectified {} images ({:?}) into {}: {}x{}, focal {:.2} px, baseline 1-2 {:.4} m{}, valid {}",
        views.rectification.len(),
        g.choice,
        out.display(),
        g.width,
        g.height,
        g.focal_px,
        g.baseline_12_m,
        g.baseline_13_m.map(|b| format!(", baseline 1-3 {b:.4} m")).unwrap_or_default(),
        file.valid_fraction.iter().map(|f| format!("{:.1} %", 100.0 * f)).collect::<Vec<_>>().join(" / ")
    );
    Ok(())
}

/// `vap rectify map`: the JSON text printed.
pub fn map_points(
    camera_paths: &[PathBuf],
    points: &Path,
    binocular: bool,
    choice: ReferenceChoice,
) -> anyhow::Result<String> {
    let expected = if binocular { 2 } else { 3 };
    ensure!(
        camera_paths.len() == expected,
        "{} cameras given: {}",
        camera_paths.len(),
        if binocular {
            "--binocular takes two cameras"
        } else {
            "a trinocular map takes three cameras (or use --binocular with two)"
        }
    );
    let cameras = read_cameras(camera_paths)?;
    let rect = Rectification::from_cameras(&cameras, choice)?;
    let mapped =
        ImagePoints::read(points)?.rectified(&rect).with_context(|| format!("points file {}", points.display()))?;
    Ok(mapped.to_json_string())
}

/// `vap rectify calibrate`: the report printed.
pub fn calibrate(marks: &Path, distortion: bool, check: Option<&Path>, out: &Path) -> anyhow::Result<String> {
    let file = MarksFile::read(marks)?;
    let model = if distortion { DistortionModel::RadialTangential } else { DistortionModel::None };
    let cal = file.calibrate(model).with_context(|| format!("calibrating from {}", marks.display()))?;
    cal.camera.write(out)?;
    let mut text = format!(
        "{} marks: DLT RMS {:.3} px, refined RMS {:.3} px (max {:.3} px, {} evaluations); camera written to {}",
        file.world.len(),
        cal.dlt_rms_px,
        cal.rms_px,
        cal.max_px,
        cal.evaluations,
        out.display()
    );
    if let Some(check) = check {
        let held_out = MarksFile::read(check)?;
        let (rms, max) =
            held_out.reprojection_error(&cal.camera).with_context(|| format!("held-out file {}", check.display()))?;
        text += &format!("\n{} held-out marks: RMS {rms:.3} px, max {max:.3} px", held_out.world.len());
    }
    Ok(text)
}

/// The three cameras or images of a trinocular rig.
fn three<'a, T>(items: &'a [T], what: &str) -> anyhow::Result<&'a [T; 3]> {
    items.try_into().map_err(|_| anyhow::anyhow!("trinocular matching takes three {what}, got {}", items.len()))
}

/// `vap rectify trinocular`.
pub fn trinocular(args: &TrinocularArgs) -> anyhow::Result<()> {
    use vap_vision::trinocular::{OcclusionScene, TrinocularParams, TrinocularScore, match_trinocular};
    let params = TrinocularParams {
        matching: vap_vision::MatchParams {
            criterion: args.criterion,
            window: args.window,
            ..vap_vision::MatchParams::default()
        },
        min_depth_m: args.min_depth,
        max_depth_m: args.max_depth,
        tolerance_px: args.tolerance,
        coarse_to_fine: None,
    };
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let (out, truth) = if args.demo {
        let scene = OcclusionScene::standard();
        let (images, truth) = scene.render();
        for (i, img) in images.iter().enumerate() {
            vap_vision::io::write_png(args.out.join(format!("rect{}.png", i + 1)), img)?;
        }
        let out = match_trinocular([&images[0], &images[1], &images[2]], None, &scene.geometry(), &params)?;
        (out, Some(truth))
    } else {
        let cameras = read_cameras(&args.cameras)?;
        let raw = read_images(&args.images)?;
        // Read before matching, so that a missing file stops the command at once.
        let raw_truth = match &args.truth {
            Some(path) => Some((path, vap_vision::io::read_pfm(path)?)),
            None => None,
        };
        let matched = rectify_and_match_trinocular(three(&cameras, "cameras")?, three(&raw, "images")?, &params)
            .with_context(|| {
                format!("matching images {} with cameras {}", file_list(&args.images), file_list(&args.cameras))
            })?;
        let truth = match raw_truth {
            Some((path, t)) => Some(
                rectified_truth(&matched.views.rectification, &t)
                    .with_context(|| format!("--truth {}", path.display()))?,
            ),
            None => None,
        };
        (matched.depth, truth)
    };
    let dir = &args.out;
    vap_vision::io::write_pfm(dir.join("depth.pfm"), &out.depth)?;
    vap_vision::io::write_pfm(dir.join("depth12.pfm"), &out.depth_12)?;
    vap_vision::io::write_pfm(dir.join("depth13.pfm"), &out.depth_13)?;
    let (w, h) = (out.source.width, out.source.height);
    vap_vision::io::write_rgb_png(dir.join("sources.png"), w, h, &vap_vision::trinocular::source_colours(&out.source))?;
    for (name, map) in [("depth.png", &out.depth), ("depth12.png", &out.depth_12)] {
        let pic = vap_vision::trinocular::depth_picture(map, args.min_depth, args.max_depth);
        vap_vision::io::write_png(dir.join(name), &pic)?;
    }
    let s = &out.stats;
    println!(
        "density: binocular 1-2 {:.1} %, 1-3 {:.1} %, trinocular fused {:.1} % (both {:.1} %, 1-2 only {:.1} %, 1-3 only {:.1} %, rejected {:.1} %); written to {}",
        100.0 * s.density_12,
        100.0 * s.density_13,
        100.0 * s.density_fused,
        100.0 * s.both,
        100.0 * s.only_12,
        100.0 * s.only_13,
        100.0 * s.rejected,
        dir.display()
    );
    let mut report = serde_json::json!({ "stats": s });
    if let Some(truth) = truth {
        let TrinocularScore { binocular: b, trinocular: t } = out.score(&truth, 8);
        println!(
            "against the true depth (8-px border): binocular density {:.1} %, bad (>5 %) {:.2} %, good {:.1} %; trinocular density {:.1} %, bad {:.2} %, good {:.1} %",
            100.0 * b.density,
            100.0 * b.bad_5pct,
            100.0 * b.good_density,
            100.0 * t.density,
            100.0 * t.bad_5pct,
            100.0 * t.good_density
        );
        vap_vision::io::write_pfm(dir.join("truth.pfm"), &truth)?;
        report["binocular"] = serde_json::to_value(b)?;
        report["trinocular"] = serde_json::to_value(t)?;
    }
    let path = dir.join("trinocular.json");
    std::fs::write(&path, serde_json::to_string_pretty(&report)? + "\n")
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// `vap rectify distortion`: the report of three camera files.
pub fn distortion_report(camera_paths: &[PathBuf]) -> anyhow::Result<DistortionReport> {
    ensure!(camera_paths.len() == 3, "the distortion comparison takes three cameras, got {}", camera_paths.len());
    let cameras = read_cameras(camera_paths)?;
    Ok(DistortionReport::of_rig(three(&cameras, "cameras")?.each_ref())?)
}

/// The distortion report as the plain-text table `vap rectify distortion` prints.
pub fn distortion_table(report: &DistortionReport) -> String {
    let mut s = format!(
        "angle C2-C1-C3 = {:.2} deg\nchoice         image  skew(deg)  aspect  area max/min  mean area  mirrored\n",
        report.angle_uv_deg
    );
    for (name, rows) in [("shared", &report.shared), ("ayache-hansen", &report.ayache_hansen)] {
        for (i, d) in rows.iter().enumerate() {
            s += &format!(
                "{name:<14} {:>5}  {:>9.3}  {:>6.4}  {:>12.4}  {:>9.4}  {}\n",
                i + 1,
                d.skew_deg,
                d.aspect_change,
                d.area_scale_ratio,
                d.mean_area_scale,
                if d.mirrored { "yes" } else { "no" }
            );
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use super::*;
    use vap_geometry::GeometryFile;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("vap-rectify-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn rectifies_images_and_maps_points() {
        let dir = tmp("images");
        let cams = l_rig(64, 80.0, 0.4).unwrap();
        let mut cam_paths = Vec::new();
        let mut img_paths = Vec::new();
        for (i, c) in cams.iter().enumerate() {
            let p = dir.join(format!("c{}.json", i + 1));
            c.write(&p).unwrap();
            cam_paths.push(p);
            let img = GrayImage::from_fn(64, 64, |x, y| ((x * 7 + y * 13 + i * 5) % 251) as u8);
            let p = dir.join(format!("i{}.png", i + 1));
            vap_vision::io::write_png(&p, &img).unwrap();
            img_paths.push(p);
        }
        let out = dir.join("out");
        rectify_images(&cam_paths, &img_paths, &out, ReferenceChoice::Shared).unwrap();
        let geo: GeometryFile =
            serde_json::from_str(&std::fs::read_to_string(out.join("geometry.json")).unwrap()).unwrap();
        assert!((geo.geometry.baseline_12_m - 0.4).abs() < 1e-12);
        assert!((geo.geometry.baseline_13_m.unwrap() - 0.4).abs() < 1e-12);
        assert!((geo.geometry.focal_px - 80.0).abs() < 1e-12);
        // An ideal L rig is already rectified: the images come back unchanged.
        let r1 = vap_vision::io::read_gray(out.join("rect1.png")).unwrap();
        let i1 = vap_vision::io::read_gray(&img_paths[0]).unwrap();
        assert_eq!(r1, i1);
        let rc3 = Camera::read(out.join("rect3.json")).unwrap();
        assert!((rc3.centre_world() - cams[2].centre_world()).norm() < 1e-12);

        let points = dir.join("points.json");
        std::fs::write(&points, r#"{"image1": [[10, 20], [30.5, 40]], "image3": [[1, 2]]}"#).unwrap();
        let text = map_points(&cam_paths, &points, false, ReferenceChoice::Shared).unwrap();
        let back: BTreeMap<String, Vec<[f64; 2]>> = serde_json::from_str(&text).unwrap();
        assert_eq!(back.len(), 2);
        assert!((back["image1"][1][0] - 30.5).abs() < 1e-9);

        // Bad inputs are named.
        std::fs::write(&points, r#"{"image4": [[1, 2]]}"#).unwrap();
        let e = map_points(&cam_paths, &points, false, ReferenceChoice::Shared).unwrap_err();
        assert!(format!("{e:#}").contains("image4"), "{e:#}");
        let e = map_points(&cam_paths, &points, true, ReferenceChoice::Shared).unwrap_err();
        assert!(format!("{e:#}").contains("--binocular takes two"), "{e:#}");
        let e = rectify_images(&cam_paths, &img_paths[..2], &out, ReferenceChoice::Shared).unwrap_err();
        assert!(format!("{e:#}").contains("one image per camera"), "{e:#}");

        let report = distortion_report(&cam_paths).unwrap();
        assert!(report.shared[1].skew_deg < report.ayache_hansen[1].skew_deg);
        assert!(distortion_table(&report).contains("ayache-hansen"));
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn calibrates_from_a_marks_file() {
        let dir = tmp("calibrate");
        let truth = &l_rig(512, 781.25, 0.4).unwrap()[1];
        let (mut world, mut pixels) = (Vec::new(), Vec::new());
        for k in 0..2 {
            for j in 0..8 {
                for i in 0..8 {
                    let x = vap_geometry::nalgebra::Point3::new(
                        -0.6 + 0.2 * i as f64,
                        -0.6 + 0.17 * j as f64,
                        3.0 + k as f64,
                    );
                    let p = truth.project(&x).unwrap();
                    world.push([x.x, x.y, x.z]);
                    pixels.push([p.x, p.y]);
                }
            }
        }
        let marks = dir.join("marks.json");
        let file = MarksFile { width: 512, height: 512, world, pixels };
        std::fs::write(&marks, serde_json::to_string(&file).unwrap()).unwrap();
        let out = dir.join("cam.json");
        let text = calibrate(&marks, false, Some(&marks), &out).unwrap();
        assert!(text.contains("128 marks"), "{text}");
        let cam = Camera::read(&out).unwrap();
        assert!((cam.centre_world() - truth.centre_world()).norm() < 1e-6);
        std::fs::write(&marks, r#"{"width": 512, "height": 512, "world": [[0, 0, 1]], "pixels": []}"#).unwrap();
        let e = calibrate(&marks, false, None, &out).unwrap_err();
        assert!(format!("{e:#}").contains("1 world points but 0 pixels"), "{e:#}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn trinocular_from_camera_files_and_raw_images() {
        let dir = tmp("trinocular");
        let scene = vap_vision::trinocular::OcclusionScene::standard();
        let (images, _) = scene.render();
        let cams = l_rig(scene.size as u32, scene.focal_px, scene.baseline_m).unwrap();
        let (mut cameras, mut paths) = (Vec::new(), Vec::new());
        for (i, (c, img)) in cams.iter().zip(&images).enumerate() {
            cameras.push(dir.join(format!("c{}.json", i + 1)));
            c.write(&cameras[i]).unwrap();
            paths.push(dir.join(format!("i{}.png", i + 1)));
            vap_vision::io::write_png(&paths[i], img).unwrap();
        }
        let args = TrinocularArgs {
            cameras,
            images: paths,
            demo: false,
            out: dir.join("out"),
            min_depth: 2.0,
            max_depth: 20.0,
            criterion: vap_vision::Criterion::C4Zncc,
            window: 7,
            tolerance: 1.0,
            truth: None,
        };
        trinocular(&args).unwrap();
        let report: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("out/trinocular.json")).unwrap()).unwrap();
        let s = &report["stats"];
        assert!(s["density_fused"].as_f64().unwrap() > s["density_12"].as_f64().unwrap() + 0.02, "{s}");
        let depth = vap_vision::io::read_pfm(dir.join("out/depth.pfm")).unwrap();
        assert!((depth.get(128, 128) - 3.0).abs() < 0.05, "{}", depth.get(128, 128));
        assert!(dir.join("out/sources.png").exists());
        std::fs::remove_dir_all(&dir).ok();
    }
}
