//! The fast matcher against the naive reference, for every criterion and window size.

use crate::data::stereo_data_or_skip;
use crate::image::GrayImage;
use crate::params::{Criterion, Direction, MatchParams};
use crate::reference::{match_pair_reference, score};
use crate::testutil::textured_pair;
use crate::{io, match_pair};

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-4 * b.abs().max(1.0)
}

/// Winner-take-all agreement (no validation, no sub-pixel): scores to 1e-4, the same
/// integer disparity on >= 99.9 % of pixels, and where not, the two best scores within 1e-4.
fn check_wta(left: &GrayImage, right: &GrayImage, c: Criterion, window: usize, dmin: i32, dmax: i32) {
    let p = MatchParams {
        criterion: c,
        window,
        min_disparity: dmin,
        max_disparity: dmax,
        tolerance: None,
        subpixel: false,
        threads: 1,
        ..MatchParams::default()
    };
    let fast = match_pair(left, right, &p).unwrap();
    let slow = match_pair_reference(left, right, &p).unwrap();
    let (mut scored, mut differ) = (0usize, 0usize);
    for y in 0..left.height {
        for x in 0..left.width {
            let (fs, ss) = (fast.score.get(x, y), slow.score.get(x, y));
            assert_eq!(fs.is_nan(), ss.is_nan(), "{c} w{window} ({x},{y}): scored {fs} vs {ss}");
            if ss.is_nan() {
                continue;
            }
            scored += 1;
            assert!(close(fs as f64, ss as f64), "{c} w{window} ({x},{y}): score {fs} vs {ss}");
            let (fd, sd) = (fast.disparity.get(x, y), slow.disparity.get(x, y));
            if fd != sd {
                differ += 1;
                let at_fast = score(left, right, x as i64, y as i64, fd as i64, c, window).unwrap();
                assert!(
                    close(at_fast, ss as f64),
                    "{c} w{window} ({x},{y}): fast chose {fd} ({at_fast}), reference {sd} ({ss})"
                );
            }
        }
    }
    assert!(scored > 500, "{c} w{window}: only {scored} pixels scored");
    assert!(differ as f64 <= 0.001 * scored as f64, "{c} w{window}: {differ} of {scored} pixels differ");
}

/// Whole pipeline (validation at 1 px and sub-pixel): the same decisions on >= 99.5 % of
/// pixels, and the same sub-pixel value to 1e-3 where both keep the pixel.
fn check_full(left: &GrayImage, right: &GrayImage, c: Criterion, window: usize, dmax: i32) {
    let p = MatchParams {
        criterion: c,
        window,
        min_disparity: 0,
        max_disparity: dmax,
        threads: 1,
        ..MatchParams::default()
    };
    let fast = match_pair(left, right, &p).unwrap();
    let slow = match_pair_reference(left, right, &p).unwrap();
    let n = left.data.len();
    let mut bad = 0;
    for i in 0..n {
        let (a, b) = (fast.disparity.data[i], slow.disparity.data[i]);
        if a.is_nan() != b.is_nan() || (!a.is_nan() && (a - b).abs() > 1e-3) {
            bad += 1;
        }
    }
    assert!(bad as f64 <= 0.005 * n as f64, "{c} w{window}: {bad} of {n} pixels disagree");
    assert!(fast.disparity.count_finite() > n / 4, "{c} w{window}: too few validated");
}

#[test]
fn fast_agrees_with_reference_on_random_images() {
    let (l, r) = textured_pair(72, 56, 12, 7);
    for c in Criterion::ALL {
        for w in (3..=19).step_by(2) {
            check_wta(&l, &r, c, w, 0, 11);
        }
    }
}

#[test]
fn fast_agrees_with_reference_with_negative_disparities() {
    let (l, r) = textured_pair(64, 40, 10, 3);
    for c in Criterion::ALL {
        check_wta(&l, &r, c, 5, -4, 9);
    }
}

#[test]
fn full_pipeline_agrees_with_reference() {
    let (l, r) = textured_pair(64, 48, 12, 11);
    for c in Criterion::ALL {
        for w in [3, 7, 13] {
            check_full(&l, &r, c, w, 11);
        }
    }
}

#[test]
fn fast_agrees_with_reference_on_real_images() {
    let Some(dir) = stereo_data_or_skip() else { return };
    let l = io::read_gray(dir.join("tsukuba/scene1.row3.col3.ppm")).unwrap();
    let r = io::read_gray(dir.join("tsukuba/scene1.row3.col4.ppm")).unwrap();
    // A textured crop (the lamp and the head), to keep the reference quick.
    let (l, r) = (l.crop(150, 100, 72, 56), r.crop(150, 100, 72, 56));
    for c in Criterion::ALL {
        for w in (3..=19).step_by(2) {
            check_wta(&l, &r, c, w, 0, 15);
        }
        check_full(&l, &r, c, 7, 15);
    }
}

#[test]
fn vertical_is_transposed_horizontal() {
    let (l, r) = textured_pair(60, 50, 10, 5);
    let p = MatchParams { max_disparity: 9, window: 5, ..MatchParams::default() };
    let h = match_pair(&l, &r, &p).unwrap();
    let pv = MatchParams { direction: Direction::Vertical, ..p.clone() };
    let v = match_pair(&l.transposed(), &r.transposed(), &pv).unwrap();
    assert_eq!(v.disparity.transposed().data.len(), h.disparity.data.len());
    for (a, b) in v.disparity.transposed().data.iter().zip(&h.disparity.data) {
        assert!(a == b || (a.is_nan() && b.is_nan()));
    }
    let vr = match_pair_reference(&l.transposed(), &r.transposed(), &pv).unwrap();
    let same = vr
        .disparity
        .data
        .iter()
        .zip(&v.disparity.data)
        .filter(|(a, b)| (a.is_nan() && b.is_nan()) || (*a - *b).abs() < 1e-3)
        .count();
    assert!(same as f64 >= 0.995 * v.disparity.data.len() as f64);
}

#[test]
fn threads_and_bands_do_not_change_the_result() {
    let (l, r) = textured_pair(97, 83, 16, 9);
    let p = MatchParams { max_disparity: 15, threads: 1, ..MatchParams::default() };
    let one = match_pair(&l, &r, &p).unwrap();
    for t in [2, 3, 7] {
        let many = match_pair(&l, &r, &MatchParams { threads: t, ..p.clone() }).unwrap();
        assert_eq!(format!("{:?}", one.disparity.data), format!("{:?}", many.disparity.data));
    }
}

#[test]
fn optional_rejections_agree_with_reference_and_only_remove() {
    let (l, r) = textured_pair(64, 48, 12, 13);
    let base = MatchParams { max_disparity: 11, window: 5, threads: 1, ..MatchParams::default() };
    let plain = match_pair(&l, &r, &base).unwrap();
    for p in [
        MatchParams { min_texture: Some(12.0), ..base.clone() },
        MatchParams { uniqueness: Some(0.15), ..base.clone() },
    ] {
        let fast = match_pair(&l, &r, &p).unwrap();
        let slow = match_pair_reference(&l, &r, &p).unwrap();
        assert!(fast.disparity.count_finite() < plain.disparity.count_finite());
        let n = l.data.len();
        let agree = (0..n).filter(|&i| fast.disparity.data[i].is_nan() == slow.disparity.data[i].is_nan()).count();
        assert!(agree as f64 >= 0.995 * n as f64, "{p:?}: {agree} of {n}");
        for i in 0..n {
            if fast.disparity.data[i].is_finite() {
                assert!(plain.disparity.data[i].is_finite());
            }
        }
    }
}

#[test]
fn bad_input_is_an_error() {
    let a = GrayImage::filled(40, 30, 1);
    let b = GrayImage::filled(41, 30, 1);
    let p = MatchParams::default();
    assert!(match_pair(&a, &b, &p).unwrap_err().to_string().contains("size mismatch"));
    let e = match_pair(&a, &a, &MatchParams { max_disparity: -1, ..p.clone() });
    assert!(e.unwrap_err().to_string().contains("empty disparity range"));
    let e = match_pair(&a, &a, &MatchParams { window: 4, ..p.clone() });
    assert!(e.unwrap_err().to_string().contains("window"));
    let small = GrayImage::filled(40, 5, 1);
    let e = match_pair(&small, &small, &p);
    assert!(e.unwrap_err().to_string().contains("larger"));
    let broken = GrayImage { width: 10, height: 10, data: vec![0; 5] };
    assert!(match_pair(&broken, &broken, &p).is_err());
    // A disparity range wider than the image is fine: nothing can match.
    let (l, r) = textured_pair(30, 30, 4, 1);
    let far = match_pair(&l, &r, &MatchParams { min_disparity: 100, max_disparity: 120, ..p }).unwrap();
    assert_eq!(far.disparity.count_finite(), 0);
}

/// More than 128 disparities: the kernel works in chunks of 128 and merges their winners.
#[test]
fn fast_agrees_with_reference_over_several_chunks() {
    let (l, r) = textured_pair(320, 48, 24, 17);
    check_wta(&l, &r, Criterion::C4Zncc, 7, 0, 149);
    check_wta(&l, &r, Criterion::C1Nssd, 3, -3, 146);
    check_full(&l, &r, Criterion::C4Zncc, 7, 149);
}

/// Extreme but valid parameters: no panic, and the same answer as the reference where it
/// is cheap to compute.
#[test]
fn extreme_parameters_are_handled() {
    let (l, r) = textured_pair(40, 24, 6, 23);
    // Only negative disparities, and a range wider than the image.
    check_wta(&l, &r, Criterion::C4Zncc, 3, -12, -1);
    check_wta(&l, &r, Criterion::C2Ncc, 3, -30, 45);
    // The widest range allowed (4096 disparities, 32 chunks) and the largest window on an
    // image barely larger than it.
    let p = MatchParams { min_disparity: -2000, max_disparity: 2095, window: 19, threads: 1, ..MatchParams::default() };
    let (l2, r2) = textured_pair(21, 20, 4, 29);
    let fast = match_pair(&l2, &r2, &p).unwrap();
    let slow = match_pair_reference(&l2, &r2, &p).unwrap();
    let same = |a: f32, b: f32| (a.is_nan() && b.is_nan()) || (a - b).abs() < 1e-3;
    assert!(fast.disparity.data.iter().zip(&slow.disparity.data).all(|(a, b)| same(*a, *b)));
    assert!(fast.score.data.iter().zip(&slow.score.data).all(|(a, b)| a.is_nan() == b.is_nan()));
}
