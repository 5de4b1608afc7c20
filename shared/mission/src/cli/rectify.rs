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

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail, ensure};
use vap_geometry::rectify::{DistortionMeasure, RectifiedGeometry, l_rig};
use vap_geometry::{Camera, Rectification, RectifyMaps, ReferenceChoice};
use vap_vision::GrayImage;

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

/// The true depth of raw image 1 brought into rectified image 1: for each rectified pixel,
/// the raw pixel it samples, the truth there (nearest pixel), the 3D point on that ray,
/// and its depth along the rectification normal.
pub fn rectified_truth(rect: &Rectification, raw_depth: &vap_vision::FloatMap) -> anyhow::Result<vap_vision::FloatMap> {
    use vap_geometry::nalgebra::Point2;
    let cam = rect.original(1)?;
    ensure!(
        (raw_depth.width, raw_depth.height) == (cam.width() as usize, cam.height() as usize),
        "truth depth is {}x{} but camera 1 is {}x{}",
        raw_depth.width,
        raw_depth.height,
        cam.width(),
        cam.height()
    );
    let (w, h) = (rect.width() as usize, rect.height() as usize);
    let (c1, n) = (cam.centre_world(), rect.normal());
    let mut out = vap_vision::FloatMap::filled(w, h, f32::NAN);
    for y in 0..h {
        for x in 0..w {
            let Some(s) = rect.source_pixel(1, Point2::new(x as f64, y as f64))? else { continue };
            let (u, v) = (s.x.round(), s.y.round());
            if u < 0.0 || v < 0.0 || u >= raw_depth.width as f64 || v >= raw_depth.height as f64 {
                continue;
            }
            let z = raw_depth.get(u as usize, v as usize);
            if !(z.is_finite() && z > 0.0) {
                continue;
            }
            if let Some(p) = cam.unproject_at_depth(s, z as f64) {
                out.set(x, y, n.dot(&(p - c1)) as f32);
            }
        }
    }
    Ok(out)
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
                print!("{}", report.table());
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

/// Rectifies two or three cameras.
pub fn rectification(cameras: &[Camera], choice: ReferenceChoice) -> anyhow::Result<Rectification> {
    Ok(match cameras {
        [c1, c2] => Rectification::binocular(c1, c2)?,
        [c1, c2, c3] => Rectification::trinocular([c1, c2, c3], choice)?,
        _ => bail!("need 2 or 3 cameras, got {}", cameras.len()),
    })
}

/// What `vap rectify` writes into `geometry.json`.
#[derive(Debug, serde::Serialize, serde::Deserialize)]
pub struct GeometryFile {
    /// The rectified geometry.
    #[serde(flatten)]
    pub geometry: RectifiedGeometry,
    /// Distortion of each rectified image.
    pub distortion: Vec<DistortionMeasure>,
    /// Valid pixels of each rectified image, fraction.
    pub valid_fraction: Vec<f64>,
}

/// `vap rectify --cameras ... --images ... --out DIR`.
pub fn rectify_images(
    camera_paths: &[PathBuf],
    image_paths: &[PathBuf],
    out: &Path,
    choice: ReferenceChoice,
) -> anyhow::Result<()> {
    ensure!(
        camera_paths.len() == image_paths.len(),
        "{} cameras but {} images: give one image per camera",
        camera_paths.len(),
        image_paths.len()
    );
    let cameras = read_cameras(camera_paths)?;
    let images: Vec<GrayImage> = image_paths
        .iter()
        .map(|p| vap_vision::io::read_gray(p).map_err(anyhow::Error::from))
        .collect::<anyhow::Result<_>>()?;
    for (i, (c, img)) in cameras.iter().zip(&images).enumerate() {
        ensure!(
            (img.width, img.height) == (c.width() as usize, c.height() as usize),
            "image {} ({}) is {}x{} but its camera file {} says {}x{}",
            i + 1,
            image_paths[i].display(),
            img.width,
            img.height,
            camera_paths[i].display(),
            c.width(),
            c.height()
        );
    }
    let rect = rectification(&cameras, choice)?;
    let maps = RectifyMaps::new(&rect)?;
    let srcs: Vec<&[u8]> = images.iter().map(|i| i.data.as_slice()).collect();
    let rectified = maps.remap_u8(&srcs)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let (w, h) = (rect.width() as usize, rect.height() as usize);
    let mut distortion = Vec::new();
    let mut valid_fraction = Vec::new();
    for (i, img) in rectified.into_iter().enumerate() {
        let n = i + 1;
        valid_fraction.push(maps.maps[i].valid_count() as f64 / (w * h) as f64);
        let img = GrayImage::from_vec(w, h, img)?;
        let mask = GrayImage::from_vec(w, h, maps.maps[i].mask().to_vec())?;
        vap_vision::io::write_png(out.join(format!("rect{n}.png")), &img)?;
        vap_vision::io::write_png(out.join(format!("mask{n}.png")), &mask)?;
        match rect.rectified_camera(n) {
            Ok(c) => c.write(out.join(format!("rect{n}.json")))?,
            Err(e) => eprintln!("rect{n}.json not written: {e}"),
        }
        distortion.push(rect.distortion(n)?);
    }
    let file = GeometryFile { geometry: rect.geometry(), distortion, valid_fraction };
    let path = out.join("geometry.json");
    std::fs::write(&path, serde_json::to_string_pretty(&file)? + "\n")
        .with_context(|| format!("writing {}", path.display()))?;
    let g = &file.geometry;
    println!(
        "rectified {} images ({:?}) into {}: {}x{}, focal {:.2} px, baseline 1-2 {:.4} m{}, valid {}",
        rect.len(),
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
    let rect = rectification(&cameras, choice)?;
    let text = std::fs::read_to_string(points).with_context(|| format!("reading points file {}", points.display()))?;
    let input: BTreeMap<String, Vec<[f64; 2]>> = serde_json::from_str(&text)
        .with_context(|| format!("points file {}: expected {{\"image1\": [[x, y], ...], ...}}", points.display()))?;
    let mut output = BTreeMap::new();
    for (key, pts) in input {
        let camera = key
            .strip_prefix("image")
            .and_then(|n| n.parse::<usize>().ok())
            .filter(|n| (1..=expected).contains(n))
            .with_context(|| {
                format!("points file {}: unknown key {key:?} (expected image1..image{expected})", points.display())
            })?;
        let mapped = pts
            .iter()
            .enumerate()
            .map(|(j, p)| {
                let q = rect
                    .rectify_pixel(camera, vap_geometry::nalgebra::Point2::new(p[0], p[1]))
                    .with_context(|| format!("{key} point {j} ({}, {})", p[0], p[1]))?;
                Ok([q.x, q.y])
            })
            .collect::<anyhow::Result<Vec<[f64; 2]>>>()?;
        output.insert(key, mapped);
    }
    Ok(serde_json::to_string_pretty(&output)?)
}

/// A calibration marks file.
#[derive(Debug, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MarksFile {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Known mark positions (world frame), metres.
    pub world: Vec<[f64; 3]>,
    /// Observed pixels, one per mark.
    pub pixels: Vec<[f64; 2]>,
}

type Marks = (Vec<vap_geometry::nalgebra::Point3<f64>>, Vec<vap_geometry::nalgebra::Point2<f64>>);

fn read_marks(path: &Path) -> anyhow::Result<(MarksFile, Marks)> {
    use vap_geometry::nalgebra::{Point2, Point3};
    let text = std::fs::read_to_string(path).with_context(|| format!("reading marks file {}", path.display()))?;
    let file: MarksFile = serde_json::from_str(&text).with_context(|| {
        format!(
            "marks file {}: expected {{\"width\", \"height\", \"world\": [[x, y, z], ...], \"pixels\": [[u, v], ...]}}",
            path.display()
        )
    })?;
    let world = file.world.iter().map(|p| Point3::new(p[0], p[1], p[2])).collect();
    let pixels = file.pixels.iter().map(|p| Point2::new(p[0], p[1])).collect();
    Ok((file, (world, pixels)))
}

/// `vap rectify calibrate`: the report printed.
pub fn calibrate(marks: &Path, distortion: bool, check: Option<&Path>, out: &Path) -> anyhow::Result<String> {
    use vap_geometry::calib::{DistortionModel, calibrate, reprojection_error};
    let (file, (world, pixels)) = read_marks(marks)?;
    let model = if distortion { DistortionModel::RadialTangential } else { DistortionModel::None };
    let cal = calibrate(&world, &pixels, file.width, file.height, model)
        .with_context(|| format!("calibrating from {}", marks.display()))?;
    cal.camera.write(out)?;
    let mut text = format!(
        "{} marks: DLT RMS {:.3} px, refined RMS {:.3} px (max {:.3} px, {} evaluations); camera written to {}",
        world.len(),
        cal.dlt_rms_px,
        cal.rms_px,
        cal.max_px,
        cal.evaluations,
        out.display()
    );
    if let Some(check) = check {
        let (_, (w, p)) = read_marks(check)?;
        ensure!(w.len() == p.len(), "held-out file {}: {} marks but {} pixels", check.display(), w.len(), p.len());
        let (rms, max) = reprojection_error(&cal.camera, &w, &p);
        text += &format!("\n{} held-out marks: RMS {rms:.3} px, max {max:.3} px", w.len());
    }
    Ok(text)
}

/// `vap rectify trinocular`.
pub fn trinocular(args: &TrinocularArgs) -> anyhow::Result<()> {
    use vap_vision::trinocular::{OcclusionScene, TrinocularParams, match_trinocular, score_depth};
    let params = TrinocularParams {
        matching: vap_vision::MatchParams {
            criterion: args.criterion,
            window: args.window,
            ..vap_vision::MatchParams::default()
        },
        min_depth_m: args.min_depth,
        max_depth_m: args.max_depth,
        tolerance_px: args.tolerance,
    };
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let (images, mask1, geometry, truth) = if args.demo {
        let scene = OcclusionScene::standard();
        let (images, truth) = scene.render();
        for (i, img) in images.iter().enumerate() {
            vap_vision::io::write_png(args.out.join(format!("rect{}.png", i + 1)), img)?;
        }
        (images.to_vec(), None, scene.geometry(), Some(truth))
    } else {
        let cameras = read_cameras(&args.cameras)?;
        let raw: Vec<GrayImage> = args
            .images
            .iter()
            .map(|p| vap_vision::io::read_gray(p).map_err(anyhow::Error::from))
            .collect::<anyhow::Result<_>>()?;
        for (i, (c, img)) in cameras.iter().zip(&raw).enumerate() {
            ensure!(
                (img.width, img.height) == (c.width() as usize, c.height() as usize),
                "image {} ({}) is {}x{} but its camera says {}x{}",
                i + 1,
                args.images[i].display(),
                img.width,
                img.height,
                c.width(),
                c.height()
            );
        }
        let rect = rectification(&cameras, ReferenceChoice::Shared)?;
        let maps = RectifyMaps::new(&rect)?;
        let srcs: Vec<&[u8]> = raw.iter().map(|i| i.data.as_slice()).collect();
        let (w, h) = (rect.width() as usize, rect.height() as usize);
        let images =
            maps.remap_u8(&srcs)?.into_iter().map(|d| GrayImage::from_vec(w, h, d)).collect::<Result<Vec<_>, _>>()?;
        let mask1 = GrayImage::from_vec(w, h, maps.maps[0].mask().to_vec())?;
        let truth = match &args.truth {
            Some(p) => Some(rectified_truth(&rect, &vap_vision::io::read_pfm(p)?)?),
            None => None,
        };
        (images, Some(mask1), rect.geometry(), truth)
    };
    let out = match_trinocular([&images[0], &images[1], &images[2]], mask1.as_ref(), &geometry, &params)?;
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
        let (b, t) = (score_depth(&out.depth_12, &truth, 8), score_depth(&out.depth, &truth, 8));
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

/// The distortion of each image for both choices.
#[derive(Debug, serde::Serialize)]
pub struct DistortionReport {
    /// The paper's shared reference vectors.
    pub shared: Vec<DistortionMeasure>,
    /// Ayache-Hansen (V3 = U2).
    pub ayache_hansen: Vec<DistortionMeasure>,
    /// Angle between C1C2 and C1C3, degrees.
    pub angle_uv_deg: f64,
}

impl DistortionReport {
    /// A plain-text table.
    pub fn table(&self) -> String {
        let mut s = format!(
            "angle C2-C1-C3 = {:.2} deg\nchoice         image  skew(deg)  aspect  area max/min  mean area  mirrored\n",
            self.angle_uv_deg
        );
        for (name, rows) in [("shared", &self.shared), ("ayache-hansen", &self.ayache_hansen)] {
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
}

/// `vap rectify distortion`.
pub fn distortion_report(camera_paths: &[PathBuf]) -> anyhow::Result<DistortionReport> {
    ensure!(camera_paths.len() == 3, "the distortion comparison takes three cameras, got {}", camera_paths.len());
    let cameras = read_cameras(camera_paths)?;
    let measure = |choice| -> anyhow::Result<(Vec<DistortionMeasure>, f64)> {
        let rect = rectification(&cameras, choice)?;
        let d = (1..=3).map(|i| rect.distortion(i)).collect::<Result<_, _>>()?;
        Ok((d, rect.geometry().angle_uv_deg))
    };
    let (shared, angle_uv_deg) = measure(ReferenceChoice::Shared)?;
    let (ayache_hansen, _) = measure(ReferenceChoice::AyacheHansen)?;
    Ok(DistortionReport { shared, ayache_hansen, angle_uv_deg })
}

#[cfg(test)]
mod tests {
    use super::*;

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
        assert!(report.table().contains("ayache-hansen"));
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn real_navcam_frame_through_a_tilted_distorted_rig() {
        use vap_geometry::nalgebra::{Isometry3, Point2, UnitQuaternion, Vector3};
        let Some(dir) = vap_vision::data::stereo_data_or_skip() else { return };
        let path = dir.join("msl_navcam_sol1431/NLB_524534514EDR_F0562034NCAM00280M_.jpeg");
        let raw = vap_vision::io::read_gray(&path).unwrap();
        assert_eq!((raw.width, raw.height), (1024, 1024));
        let cams = l_rig(1024, 1562.0, 0.4).unwrap();
        let tilts =
            [Vector3::new(0.01, 0.03, -0.01), Vector3::new(-0.02, -0.04, 0.02), Vector3::new(0.03, 0.02, 0.015)];
        let d = vap_geometry::Distortion { k1: -0.08, k2: 0.01, p1: 0.0005, p2: -0.0003, k3: 0.0 };
        let cams: Vec<Camera> = cams
            .iter()
            .zip(tilts)
            .map(|(c, t)| {
                let pose =
                    Isometry3::from_parts(c.world_from_camera().translation, UnitQuaternion::from_scaled_axis(t));
                Camera::new(1024, 1024, *c.intrinsics(), pose, Some(d)).unwrap()
            })
            .collect();
        let rect = rectification(&cams, ReferenceChoice::Shared).unwrap();
        let maps = RectifyMaps::new(&rect).unwrap();
        let out = maps.remap_u8(&[&raw.data, &raw.data, &raw.data]).unwrap();
        let at = |x: usize, y: usize| raw.data[y * 1024 + x] as f64;
        let (mut checked, mut worst) = (0usize, 0.0f64);
        for (i, img) in out.iter().enumerate() {
            let mask = maps.maps[i].mask();
            let valid = maps.maps[i].valid_count() as f64 / (1024.0 * 1024.0);
            assert!(valid > 0.85, "image {}: {valid} valid", i + 1);
            for y in (0..1024).step_by(5) {
                for x in (0..1024).step_by(3) {
                    if mask[y * 1024 + x] == 0 {
                        continue;
                    }
                    let s = rect.source_pixel(i + 1, Point2::new(x as f64, y as f64)).unwrap().unwrap();
                    let (ix, iy) = ((s.x as usize).min(1022), (s.y as usize).min(1022));
                    let (fx, fy) = (s.x - ix as f64, s.y - iy as f64);
                    let top = at(ix, iy) * (1.0 - fx) + at(ix + 1, iy) * fx;
                    let bottom = at(ix, iy + 1) * (1.0 - fx) + at(ix + 1, iy + 1) * fx;
                    let want = top * (1.0 - fy) + bottom * fy;
                    worst = worst.max((img[y * 1024 + x] as f64 - want).abs());
                    checked += 1;
                }
            }
        }
        println!(
            "Navcam frame: {checked} rectified pixels checked, worst difference from exact bilinear {worst:.2} grey levels"
        );
        assert!(worst <= 2.0, "{worst}");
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
    fn truth_follows_the_rectification() {
        use vap_geometry::nalgebra::{Isometry3, UnitQuaternion, Vector3};
        let scene = vap_vision::trinocular::OcclusionScene { size: 64, focal_px: 80.0, ..Default::default() };
        let (_, depth) = scene.render();
        let cams = l_rig(64, 80.0, 0.4).unwrap();
        // Ideal rig: the rectification is the identity and so is the truth.
        let rect = rectification(&cams, ReferenceChoice::Shared).unwrap();
        let t = rectified_truth(&rect, &depth).unwrap();
        for (a, b) in t.data.iter().zip(&depth.data) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
        // Camera 1 turned by 5 degrees about its y axis: the rectified depth of a pixel is
        // the depth along the rectified normal of the 3D point it samples.
        let turned = cams[0].with_pose(Isometry3::from_parts(
            cams[0].world_from_camera().translation,
            UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0873, 0.0)),
        ));
        let rig = [turned.clone(), cams[1].clone(), cams[2].clone()];
        let rect = rectification(&rig, ReferenceChoice::Shared).unwrap();
        let flat = vap_vision::FloatMap::filled(64, 64, 5.0);
        let t = rectified_truth(&rect, &flat).unwrap();
        let p = vap_geometry::nalgebra::Point2::new(32.0, 32.0);
        let s = rect.source_pixel(1, p).unwrap().unwrap();
        let x = turned.unproject_at_depth(s, 5.0).unwrap();
        let want = rect.normal().dot(&(x - turned.centre_world())) as f32;
        assert!((t.get(32, 32) - want).abs() < 0.05, "{} vs {want}", t.get(32, 32));
        assert!(rectified_truth(&rect, &vap_vision::FloatMap::filled(8, 8, 1.0)).is_err());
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
