//! `vap world`: the simulated Mars.
//!
//! - `vap world render [--site S] --view mast|pair|orbiter [--pose x,y,yaw]
//!   [--sun az,el] --out DIR` renders views with their exact depth and camera files:
//!   `mast`: `cam1.png`..`cam3.png`, `depth1.pfm`..`depth3.pfm`, `cam1.json`..`cam3.json`;
//!   `pair`: `left.png`, `right.png`, `disparity.pfm` (exact disparity of the left image,
//!   unknown where there is none: sky, or hidden from the right camera), `left.json`,
//!   `right.json`; `orbiter`: `orbiter1.png`, `orbiter2.png`, `orbiter1.json`,
//!   `orbiter2.json`, and their depths `orbiter-depth1.pfm`, `orbiter-depth2.pfm`.
//!   Every view also writes `view.json` (site seed, rover pose on the ground, sun).
//!   `yaw` is in degrees counter-clockwise from east; the sun's azimuth in degrees
//!   clockwise from north, its elevation above the horizon.
//! - `vap world dem [--site S] --spacing M --out dem.tif [--ortho ortho.tif]
//!   [--picture dem.png]` writes the truth DEM (32-bit float GeoTIFF), optionally the
//!   albedo ortho-image and a shaded-relief picture.
//!
//! Without `--site` the embedded default site is used; a site file is a TOML or JSON
//! file of [`vap_terrain::SiteConfig`] fields (missing ones take their defaults). It is
//! not a mission scenario (`vap simulate`'s file): only the terrain.
//! Outputs are byte-identical for the same site file and arguments.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use vap_geometry::Camera;
use vap_protocol::hardware::Pose3;
use vap_terrain::render::{pair_disparity, render};
use vap_terrain::vehicle::{RoverGeometry, settle};
use vap_terrain::{MastConfig, OrbiterRig, PanTilt, RenderSettings, Rendered, Site, SiteConfig, Sun, Terrain, scene};
use vap_vision::{FloatMap, GrayImage};

/// Which view to render.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum View {
    /// The rover's mast: three cameras in an L.
    Mast,
    /// An ideal rectified pair with exact disparity.
    Pair,
    /// The orbiter's two views of the whole site.
    Orbiter,
}

/// `vap world` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Render views with exact depth (or disparity) and camera files.
    Render(RenderArgs),
    /// Write the site's truth DEM (and ortho-image) as 32-bit float GeoTIFF.
    Dem(DemArgs),
}

/// Arguments of `vap world render`.
#[derive(Debug, clap::Args)]
pub struct RenderArgs {
    /// Site file (TOML or JSON site configuration); default: the embedded site.
    #[arg(long)]
    pub site: Option<PathBuf>,
    /// The view.
    #[arg(long, value_enum)]
    pub view: View,
    /// Rover pose `x,y,yaw` (metres, metres, degrees from east counter-clockwise);
    /// default: in front of a rock field.
    #[arg(long, value_parser = parse_triple, allow_hyphen_values = true)]
    pub pose: Option<[f64; 3]>,
    /// Sun `azimuth,elevation` in degrees (azimuth clockwise from north).
    #[arg(long, value_parser = parse_pair, allow_hyphen_values = true)]
    pub sun: Option<[f64; 2]>,
    /// Mast head `pan,tilt` in degrees (pan left positive, tilt down positive).
    #[arg(long, value_parser = parse_pair, allow_hyphen_values = true)]
    pub pan_tilt: Option<[f64; 2]>,
    /// Image size in pixels (mast and pair: square side; orbiter: square side).
    #[arg(long)]
    pub size: Option<u32>,
    /// Sensor noise, grey levels (1 sigma).
    #[arg(long)]
    pub noise: Option<f64>,
    /// Also write false-colour pictures of the depths (`depth1-colour.png`...) or the
    /// disparity (`disparity-colour.png`), unknown in black.
    #[arg(long)]
    pub pictures: bool,
    /// Output directory (created).
    #[arg(long)]
    pub out: PathBuf,
}

/// Arguments of `vap world dem`.
#[derive(Debug, clap::Args)]
pub struct DemArgs {
    /// Site file (TOML or JSON site configuration); default: the embedded site.
    #[arg(long)]
    pub site: Option<PathBuf>,
    /// Post spacing in metres.
    #[arg(long)]
    pub spacing: f64,
    /// Output GeoTIFF.
    #[arg(long)]
    pub out: PathBuf,
    /// Also write the albedo ortho-image (32-bit float GeoTIFF) here.
    #[arg(long)]
    pub ortho: Option<PathBuf>,
    /// Also write a picture of the DEM (shaded relief tinted by height, north up, PNG).
    #[arg(long)]
    pub picture: Option<PathBuf>,
}

/// `N` comma-separated finite numbers (the command line's `x,y` forms).
pub(crate) fn parse_floats<const N: usize>(s: &str) -> Result<[f64; N], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != N {
        return Err(format!("expected {N} comma-separated numbers, got {s:?}"));
    }
    let mut out = [0.0; N];
    for (o, p) in out.iter_mut().zip(&parts) {
        *o = p.parse::<f64>().ok().filter(|v| v.is_finite()).ok_or_else(|| format!("{p:?} is not a finite number"))?;
    }
    Ok(out)
}

fn parse_triple(s: &str) -> Result<[f64; 3], String> {
    parse_floats::<3>(s)
}

fn parse_pair(s: &str) -> Result<[f64; 2], String> {
    parse_floats::<2>(s)
}

/// Runs a `vap world` subcommand.
pub fn run(command: Command) -> anyhow::Result<()> {
    match command {
        Command::Render(a) => render_views(&a),
        Command::Dem(a) => write_dem(&a),
    }
}

/// Reads a site file (TOML, or JSON by extension) or takes the embedded default.
pub fn load_site(site: Option<&Path>) -> anyhow::Result<Site> {
    let cfg = match site {
        None => SiteConfig::default(),
        Some(p) => SiteConfig::read(p)?,
    };
    Ok(Site::new(cfg)?)
}

fn write_picture(path: &Path, map: &FloatMap) -> anyhow::Result<()> {
    let (lo, hi) = map.finite_range().unwrap_or((0.0, 1.0));
    let rgb = vap_vision::colour::colourise(map, lo, hi);
    vap_vision::io::write_rgb_png(path, map.width, map.height, &rgb)?;
    Ok(())
}

fn write_view(
    dir: &Path,
    name: &str,
    depth_name: Option<&str>,
    r: &Rendered,
    cam: &Camera,
    pictures: bool,
) -> anyhow::Result<()> {
    let img = GrayImage::from_vec(r.width, r.height, r.image.clone())?;
    vap_vision::io::write_png(dir.join(format!("{name}.png")), &img)?;
    if let Some(d) = depth_name {
        let map = FloatMap::from_vec(r.width, r.height, r.depth.clone())?;
        vap_vision::io::write_pfm(dir.join(format!("{d}.pfm")), &map)?;
        if pictures {
            write_picture(&dir.join(format!("{d}-colour.png")), &map)?;
        }
    }
    cam.write(dir.join(format!("{name}.json")))?;
    Ok(())
}

fn render_views(a: &RenderArgs) -> anyhow::Result<()> {
    let site = load_site(a.site.as_deref())?;
    let mut settings = RenderSettings::default();
    if let Some([az, el]) = a.sun {
        if !(-90.0..=90.0).contains(&el) {
            bail!("--sun: elevation {el} is not in [-90, 90] degrees");
        }
        settings.sun = Sun { azimuth_deg: az, elevation_deg: el };
    }
    if let Some(n) = a.noise {
        if !(n.is_finite() && n >= 0.0) {
            bail!("--noise: {n} must be a finite number >= 0");
        }
        settings.noise_sigma = n;
    }
    settings.noise_seed = site.config().seed;
    if let Some(s) = a.size
        && !(16..=8192).contains(&s)
    {
        bail!("--size: {s} must be in 16..=8192 pixels");
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let (x, y, yaw) = match a.pose {
        Some([x, y, yaw_deg]) => (x, y, yaw_deg.to_radians()),
        None => site.default_rover_pose(),
    };
    let half = site.half_size();
    if x.abs() > half || y.abs() > half {
        bail!("--pose: ({x}, {y}) is outside the site (+-{half} m)");
    }
    let body = settle(&site, x, y, yaw, &RoverGeometry::default());
    let pt = match a.pan_tilt {
        Some([pan, tilt]) => PanTilt { pan_deg: pan, tilt_deg: tilt },
        None => PanTilt::default(),
    };
    let mut mast = MastConfig::default();
    if let Some(s) = a.size {
        mast.width = s;
        mast.height = s;
    }
    match a.view {
        View::Mast | View::Pair => {
            eprintln!("world: baking the terrain around ({x:.1}, {y:.1}) ...");
            let terrain = scene::bake_for_mast(&site, x, y);
            eprintln!("world: baked {} levels, {:.1} MB", terrain.levels().len(), terrain.memory_bytes() as f64 / 1e6);
            if a.view == View::Mast {
                let cams = mast.cameras(&body, pt)?;
                for (k, cam) in cams.iter().enumerate() {
                    eprintln!("world: rendering cam{} ...", k + 1);
                    let r = render(&site, &terrain, cam, &settings, k as u64 + 1);
                    let n = k + 1;
                    write_view(&a.out, &format!("cam{n}"), Some(&format!("depth{n}")), &r, cam, a.pictures)?;
                }
            } else {
                render_pair(&site, &terrain, &mast, &body, pt, &settings, &a.out, a.pictures)?;
            }
        }
        View::Orbiter => {
            let mut orb = OrbiterRig::default();
            if let Some(s) = a.size {
                orb.size_px = s;
            }
            eprintln!("world: baking the whole site at {} m ...", orb.gsd_m);
            let terrain = scene::bake_for_orbiter(&site, orb.gsd_m, scene::ORBITER_MARGIN);
            let target = [0.0, 0.0, site.height(0.0, 0.0)];
            let cams = orb.cameras(target)?;
            for (k, cam) in cams.iter().enumerate() {
                eprintln!("world: rendering orbiter{} ...", k + 1);
                let r = render(&site, &terrain, cam, &settings, 100 + k as u64);
                let n = k + 1;
                write_view(&a.out, &format!("orbiter{n}"), Some(&format!("orbiter-depth{n}")), &r, cam, a.pictures)?;
            }
        }
    }
    write_view_json(&a.out, &site, &body, pt, &settings)?;
    eprintln!("world: wrote {}", a.out.display());
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn render_pair(
    site: &Site,
    terrain: &Terrain,
    mast: &MastConfig,
    body: &Pose3,
    pt: PanTilt,
    settings: &RenderSettings,
    out: &Path,
    pictures: bool,
) -> anyhow::Result<()> {
    let [left, right] = mast.ideal_pair(body, pt)?;
    eprintln!("world: rendering left and right ...");
    let rl = render(site, terrain, &left, settings, 11);
    let rr = render(site, terrain, &right, settings, 12);
    write_view(out, "left", None, &rl, &left, false)?;
    write_view(out, "right", None, &rr, &right, false)?;
    let disp = pair_disparity(terrain, &rl, &left, &right);
    let map = FloatMap::from_vec(rl.width, rl.height, disp)?;
    vap_vision::io::write_pfm(out.join("disparity.pfm"), &map)?;
    if pictures {
        write_picture(&out.join("disparity-colour.png"), &map)?;
    }
    Ok(())
}

fn write_view_json(
    out: &Path,
    site: &Site,
    body: &Pose3,
    pt: PanTilt,
    settings: &RenderSettings,
) -> anyhow::Result<()> {
    let v = serde_json::json!({
        "seed": site.config().seed,
        "rover_pose": body,
        "pan_tilt": pt,
        "sun": settings.sun,
        "noise_sigma": settings.noise_sigma,
        "frames": "site frame: x east, y north, z up, metres; yaw from east counter-clockwise, radians",
    });
    let path = out.join("view.json");
    std::fs::write(&path, serde_json::to_string_pretty(&v)? + "\n")
        .with_context(|| format!("writing {}", path.display()))
}

fn write_dem(a: &DemArgs) -> anyhow::Result<()> {
    let site = load_site(a.site.as_deref())?;
    if !(a.spacing.is_finite() && a.spacing >= 0.01) {
        bail!("--spacing: {} must be a number >= 0.01 m", a.spacing);
    }
    let posts = (site.config().size_m / a.spacing).floor() + 1.0;
    if posts > 20_000.0 {
        bail!(
            "--spacing: {} m gives {posts} x {posts} posts over the {} m site; use a spacing of at least {:.3} m",
            a.spacing,
            site.config().size_m,
            site.config().size_m / 19_999.0
        );
    }
    eprintln!("world: evaluating the truth DEM, {posts} x {posts} posts ...");
    let dem = vap_terrain::export::truth_dem_in_bands(&site, a.spacing, 20, |done| {
        eprintln!("world: truth DEM {:3.0} %", 100.0 * done);
    })?;
    dem.write_geotiff(&a.out).with_context(|| format!("writing {}", a.out.display()))?;
    if let Some(o) = &a.ortho {
        eprintln!("world: evaluating the ortho-image ...");
        let ortho = vap_terrain::export::ortho_albedo(&site, a.spacing)?;
        ortho.write_geotiff(o).with_context(|| format!("writing {}", o.display()))?;
    }
    if let Some(p) = &a.picture {
        let (w, h, rgb) = vap_mapping::site_map::hillshade_rgb(&dem);
        vap_vision::io::write_rgb_png(p, w, h, &rgb)?;
    }
    eprintln!("world: wrote {}", a.out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pair_args(out: &Path) -> RenderArgs {
        RenderArgs {
            site: None,
            view: View::Pair,
            pose: None,
            sun: Some([250.0, 30.0]),
            pan_tilt: None,
            size: Some(64),
            noise: None,
            pictures: false,
            out: out.to_path_buf(),
        }
    }

    #[test]
    fn same_site_gives_byte_identical_files() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a"), dir.path().join("b"));
        run(Command::Render(pair_args(&a))).unwrap();
        run(Command::Render(pair_args(&b))).unwrap();
        for name in ["left.png", "right.png", "disparity.pfm", "left.json", "right.json", "view.json"] {
            let fa = std::fs::read(a.join(name)).unwrap();
            let fb = std::fs::read(b.join(name)).unwrap();
            assert!(!fa.is_empty(), "{name}");
            assert_eq!(fa, fb, "{name} differs");
        }
        let cam = Camera::read(a.join("left.json")).unwrap();
        assert_eq!(cam.width(), 64);
    }

    #[test]
    fn bad_arguments_and_site_files_are_named() {
        let dir = tempfile::tempdir().unwrap();
        assert!(parse_triple("1,2").unwrap_err().contains("3 comma-separated"));
        assert!(parse_pair("1,x").unwrap_err().contains("\"x\""));
        let mut a = pair_args(dir.path());
        a.pose = Some([5000.0, 0.0, 0.0]);
        let e = run(Command::Render(a)).unwrap_err();
        assert!(format!("{e:#}").contains("outside the site"), "{e:#}");
        let bad = dir.path().join("bad.toml");
        std::fs::write(&bad, "[craters]\nexponent = 9\n").unwrap();
        let e = load_site(Some(&bad)).unwrap_err();
        assert!(format!("{e:#}").contains("craters.exponent"), "{e:#}");
        let e = run(Command::Dem(DemArgs {
            site: None,
            spacing: 0.0,
            out: dir.path().join("d.tif"),
            ortho: None,
            picture: None,
        }))
        .unwrap_err();
        assert!(format!("{e:#}").contains("--spacing"), "{e:#}");
    }

    /// The site file is given with `--site` (it is not a mission scenario: the old
    /// `--scenario` spelling is refused).
    #[test]
    fn the_site_file_flag_is_site() {
        use clap::Parser;
        #[derive(Debug, clap::Parser)]
        struct World {
            #[command(subcommand)]
            command: Command,
        }
        let w =
            World::try_parse_from(["world", "dem", "--site", "s.toml", "--spacing", "1", "--out", "d.tif"]).unwrap();
        let Command::Dem(a) = w.command else { panic!("parsed {:?}", w.command) };
        assert_eq!(a.site.as_deref(), Some(Path::new("s.toml")));
        let w = World::try_parse_from(["world", "render", "--site", "s.json", "--view", "pair", "--out", "o"]).unwrap();
        let Command::Render(a) = w.command else { panic!("parsed {:?}", w.command) };
        assert_eq!(a.site.as_deref(), Some(Path::new("s.json")));
        let e = World::try_parse_from(["world", "dem", "--scenario", "s.toml", "--spacing", "1", "--out", "d.tif"])
            .unwrap_err();
        assert!(e.to_string().contains("--scenario"), "{e}");
    }

    #[test]
    fn dem_command_writes_a_geotiff_that_reads_back() {
        let dir = tempfile::tempdir().unwrap();
        let scen = dir.path().join("small.toml");
        std::fs::write(&scen, "seed = 3\nsize_m = 128\n[craters]\nmax_diameter_m = 40\n").unwrap();
        let out = dir.path().join("dem.tif");
        let ortho = dir.path().join("ortho.tif");
        run(Command::Dem(DemArgs {
            site: Some(scen.clone()),
            spacing: 2.0,
            out: out.clone(),
            ortho: Some(ortho.clone()),
            picture: Some(dir.path().join("dem.png")),
        }))
        .unwrap();
        let dem = vap_dem::Dem::read_geotiff(&out).unwrap();
        assert_eq!(dem.width(), 65);
        let site = load_site(Some(&scen)).unwrap();
        let (x, y) = dem.post_xy(10, 20);
        let z = dem.get(10, 20).unwrap() as f64;
        // The command writes the whole-site export, post for post.
        let whole = vap_terrain::export::truth_dem(&site, 2.0).unwrap();
        assert_eq!(whole.heights(), dem.heights());
        assert_eq!(whole.origin(), dem.origin());
        assert!((z - site.height(x, y)).abs() < 1e-3);
        let o = vap_dem::Dem::read_geotiff(&ortho).unwrap();
        assert!(o.heights().iter().all(|&a| a > 0.0 && a < 1.0));
        assert!(std::fs::metadata(dir.path().join("dem.png")).unwrap().len() > 1000);
    }
}
