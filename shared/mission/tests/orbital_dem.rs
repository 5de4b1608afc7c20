//! The orbital DEM on real (rendered) data: a 512x512 orbiter pair of the default site
//! (0.5 m per pixel, 20 degrees of convergence, the orbiter's own rig), rebuilt by
//! `vap_mapping::orbital::build_dem` and scored at 1 m posts against the site's exact
//! heights over the central half of the footprint, split into sand and shadow. The figures
//! asserted are those measured (printed with `--nocapture`) with margins; the full-size
//! figures (2048x2048, the whole site) are in docs/mapping.md.

use vap_geometry::Camera;
use vap_mapping::orbital::eval::{DemErrors, Region, evaluate, evaluate_where};
use vap_mapping::orbital::{OrbitalParams, Refinement, build_dem, target_height_m};
use vap_terrain::render::{RenderSettings, Sun, class, render};
use vap_terrain::scene::{TileLevel, bake_around};
use vap_terrain::{OrbiterRig, Site, SiteConfig};
use vap_vision::GrayImage;

struct Scored {
    all: DemErrors,
    sand: Option<DemErrors>,
    shadow: Option<DemErrors>,
    lit_regolith: DemErrors,
}

fn score(sun: Sun, refinement: Refinement) -> Scored {
    let site = Site::new(SiteConfig::default()).unwrap();
    let size = 512u32;
    let rig = OrbiterRig { size_px: size, ..OrbiterRig::default() };
    let terrain =
        bake_around(&site, 0.0, 0.0, &[TileLevel { spacing_m: rig.gsd_m, posts: (size as usize * 3 / 2) | 1 }]);
    let cams = rig.cameras([0.0, 0.0, site.height(0.0, 0.0)]).unwrap();
    let settings = RenderSettings { sun, noise_seed: site.config().seed, ..RenderSettings::default() };
    let renders: Vec<_> =
        cams.iter().enumerate().map(|(k, c)| render(&site, &terrain, c, &settings, 100 + k as u64)).collect();
    let images: Vec<GrayImage> =
        renders.iter().map(|r| GrayImage::from_vec(r.width, r.height, r.image.clone()).unwrap()).collect();
    // Round-trip the cameras through their JSON form, as the ImageProduct carries them.
    let cams: Vec<Camera> = cams.iter().map(|c| Camera::from_json_str(&c.to_json_string()).unwrap()).collect();
    let t = target_height_m(&cams[0], &cams[1]).unwrap();
    let params = OrbitalParams { spacing_m: Some(1.0), refinement, ..OrbitalParams::new(t - 40.0, t + 40.0) };
    let out = build_dem([&images[0], &images[1]], [&cams[0], &cams[1]], &params, &mut |_| {}).unwrap();
    eprintln!("{}", serde_json::to_string(&out.report).unwrap());
    // The central half of the 256 m footprint, at the DEM's own posts.
    let half = 64.0;
    let n = (2.0 * half) as usize + 1;
    let truth = vap_terrain::export::truth_dem_region(&site, -half, -half, 1.0, n, n).unwrap();
    let region = Region { x_min: -half, y_min: -half, x_max: half, y_max: half };
    let class_at = |x: f64, y: f64| -> u8 {
        let z = site.height(x, y);
        let p = cams[0].project(&vap_geometry::nalgebra::Point3::new(x, y, z)).unwrap();
        let (u, v) = (p.x.round() as usize, p.y.round() as usize);
        renders[0].classes[v * renders[0].width + u]
    };
    let all = evaluate(&out.dem, &truth, Some(&region)).unwrap();
    let sand = evaluate_where(&out.dem, &truth, Some(&region), |x, y| site.sand(x, y) > 0.5).ok();
    let shadow = evaluate_where(&out.dem, &truth, Some(&region), |x, y| class_at(x, y) & class::SHADOW != 0).ok();
    let lit_regolith =
        evaluate_where(&out.dem, &truth, Some(&region), |x, y| class_at(x, y) == class::REGOLITH).unwrap();
    Scored { all, sand, shadow, lit_regolith }
}

fn print(name: &str, s: &Scored) {
    eprintln!("{name} all: {}", serde_json::to_string(&s.all).unwrap());
    eprintln!("{name} lit regolith: {}", serde_json::to_string(&s.lit_regolith).unwrap());
    eprintln!("{name} sand: {}", serde_json::to_string(&s.sand).unwrap());
    eprintln!("{name} shadow: {}", serde_json::to_string(&s.shadow).unwrap());
}

// Measured (9x9 C4, then the dense refinement with 4 px Gaussian weights in 17x17, two
// iterations, 2026-12-15): default sun RMSE 0.108 m, median 0.051, p95 0.213, bias
// +0.009, 99.4 % valid (sand 0.134 / 0.072, lit regolith 0.093 / 0.044); low sun 0.109 /
// 0.056 / 0.204 / +0.017 / 98.9 %; the parabola alone 0.166 / 0.091 / 0.336 / +0.010 /
// 100 %. (The per-window Gauss-Newton before it: 0.110 / 0.051 / 0.217 / 99.3 % and
// 0.110 / 0.055 / 0.207 / 99.1 %.)

#[test]
fn default_sun_affine_refinement_meets_its_measured_figures() {
    let s = score(Sun::default(), Refinement::Affine);
    print("default sun, affine", &s);
    let a = s.all;
    assert!(a.rmse_m < 0.125, "{a:?}");
    assert!(a.median_abs_m < 0.06, "{a:?}");
    assert!(a.p95_abs_m < 0.245, "{a:?}");
    assert!(a.bias_m.abs() < 0.03, "{a:?}");
    assert!(a.valid_fraction > 0.98, "{a:?}");
    let sand = s.sand.expect("the central half has sand");
    assert!(sand.footprint_posts > 1000 && sand.rmse_m < 0.155, "{sand:?}");
    assert!(s.lit_regolith.rmse_m < 0.11, "{:?}", s.lit_regolith);
}

#[test]
fn low_sun_from_another_azimuth() {
    let s = score(Sun { azimuth_deg: 250.0, elevation_deg: 15.0 }, Refinement::Affine);
    print("low sun, affine", &s);
    let a = s.all;
    assert!(a.rmse_m < 0.125, "{a:?}");
    assert!(a.median_abs_m < 0.062, "{a:?}");
    assert!(a.p95_abs_m < 0.235, "{a:?}");
    assert!(a.bias_m.abs() < 0.03, "{a:?}");
    assert!(a.valid_fraction > 0.98, "{a:?}");
    let shadow = s.shadow.expect("a low sun casts shadows in the central half");
    assert!(shadow.footprint_posts > 50, "{shadow:?}");
}

/// The parabola alone (the naive pipeline's refinement) on the same pair: denser, and
/// measurably less precise than the least-squares refinement (RMSE 0.110 m).
#[test]
fn the_parabola_alone_is_less_precise() {
    let p = score(Sun::default(), Refinement::Parabola);
    print("default sun, parabola", &p);
    assert!(p.all.valid_fraction > 0.99, "{:?}", p.all);
    assert!(p.all.rmse_m < 0.19 && p.all.median_abs_m < 0.10, "{:?}", p.all);
    assert!(p.all.rmse_m > 0.14 && p.all.median_abs_m > 0.07, "{:?}", p.all);
}
