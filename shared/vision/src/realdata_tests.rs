//! Quality on the real Middlebury pairs and the Curiosity Navcam pair, against the floors
//! of the data folder's README (7x7, C4, tolerance 1, validated pixels away from a 12-px
//! border; Cones on non-occluded pixels).

use crate::data::stereo_data_or_skip;
use crate::eval::{EvalParams, evaluate, truth_from_gray};
use crate::io::read_gray;
use crate::params::{Criterion, MatchParams};
use crate::{GrayImage, match_pair};

struct Scene {
    name: &'static str,
    left: &'static str,
    right: &'static str,
    truth: &'static str,
    scale: f32,
    dmax: i32,
    mask: Option<&'static str>,
    min_density: f64,
    max_bad1: f64,
}

const SCENES: [Scene; 4] = [
    Scene {
        name: "tsukuba",
        left: "tsukuba/scene1.row3.col3.ppm",
        right: "tsukuba/scene1.row3.col4.ppm",
        truth: "tsukuba/truedisp.row3.col3.pgm",
        scale: 16.0,
        dmax: 15,
        mask: None,
        min_density: 85.0,
        max_bad1: 11.0,
    },
    Scene {
        name: "venus",
        left: "venus/im2.ppm",
        right: "venus/im6.ppm",
        truth: "venus/disp2.pgm",
        scale: 8.0,
        dmax: 19,
        mask: None,
        min_density: 90.0,
        max_bad1: 5.0,
    },
    Scene {
        name: "teddy",
        left: "teddy/im2.png",
        right: "teddy/im6.png",
        truth: "teddy/disp2.pgm",
        scale: 4.0,
        dmax: 59,
        mask: None,
        min_density: 85.0,
        max_bad1: 10.0,
    },
    Scene {
        name: "cones",
        left: "cones/im2.png",
        right: "cones/im6.png",
        truth: "cones/disp2.pgm",
        scale: 4.0,
        dmax: 59,
        mask: Some("cones/pandora/occlusion.png"),
        min_density: 90.0,
        max_bad1: 5.5,
    },
];

fn check_scene(s: &Scene) {
    let Some(dir) = stereo_data_or_skip() else { return };
    let left = read_gray(dir.join(s.left)).unwrap();
    let right = read_gray(dir.join(s.right)).unwrap();
    let truth = truth_from_gray(&read_gray(dir.join(s.truth)).unwrap(), s.scale).unwrap();
    let mask = s.mask.map(|m| read_gray(dir.join(m)).unwrap());
    let p = MatchParams {
        criterion: Criterion::C4Zncc,
        window: 7,
        min_disparity: 0,
        max_disparity: s.dmax,
        tolerance: Some(1.0),
        ..MatchParams::default()
    };
    let disp = match_pair(&left, &right, &p).unwrap();
    let e = evaluate(&disp.disparity, &truth, &EvalParams { border: 12, mask, ..EvalParams::default() }).unwrap();
    eprintln!(
        "{}: density {:.1} % (floor {}), bad-1 {:.2} % (ceiling {}), K=200: {:.0} % correlated, mean error {:.2} px",
        s.name,
        e.density_percent,
        s.min_density,
        e.bad1_percent,
        s.max_bad1,
        e.reference.correlated_percent,
        e.reference.mean_error
    );
    assert!(e.density_percent >= s.min_density, "{}: {e:?}", s.name);
    assert!(e.bad1_percent <= s.max_bad1, "{}: {e:?}", s.name);
}

#[test]
fn tsukuba_meets_the_floor() {
    check_scene(&SCENES[0]);
}

#[test]
fn venus_meets_the_floor() {
    check_scene(&SCENES[1]);
}

#[test]
fn teddy_meets_the_floor() {
    check_scene(&SCENES[2]);
}

#[test]
fn cones_non_occluded_meets_the_floor() {
    check_scene(&SCENES[3]);
}

#[test]
fn occlusion_mask_reads_as_zero_and_non_zero() {
    let Some(dir) = stereo_data_or_skip() else { return };
    let m: GrayImage = read_gray(dir.join("cones/pandora/occlusion.png")).unwrap();
    let visible = m.data.iter().filter(|&&v| v != 0).count();
    let share = visible as f64 / m.data.len() as f64;
    assert!((0.6..0.99).contains(&share), "visible share {share}");
}

#[test]
fn navcam_pair_matches_with_plausible_density() {
    let Some(dir) = stereo_data_or_skip() else { return };
    let d = dir.join("msl_navcam_sol1431");
    let left = read_gray(d.join("NLB_524534514EDR_F0562034NCAM00280M_.jpeg")).unwrap();
    let right = read_gray(d.join("NRB_524534514EDR_F0562034NCAM00280M_.jpeg")).unwrap();
    assert_eq!((left.width, left.height), (1024, 1024));
    // The raw pair is not rectified: search a generous range, both signs.
    let p = MatchParams { min_disparity: -16, max_disparity: 111, window: 7, ..MatchParams::default() };
    let disp = match_pair(&left, &right, &p).unwrap();
    let density = disp.density_percent();
    eprintln!("navcam: density after validation {density:.1} %");
    assert!((20.0..=100.0).contains(&density), "density {density}");
}
