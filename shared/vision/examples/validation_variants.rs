//! Diagnosis of the real-data quality (development aid; release build, about 10 s):
//!
//! `cargo run --release -p vap-vision --example validation_variants`
//!
//! For each Middlebury pair (7x7, C4, tolerance 1, 12-px border; Cones non-occluded) it
//! builds the full cost volume with the reference formulas (`f64`), re-derives the paper's
//! method independently of the fast matcher, checks that `match_pair` gives the same map,
//! and scores variants of validation and sub-pixel, to see where the bad pixels come from:
//!
//! - `paper`: winner-take-all, integer left-right check (|k - k_rev| <= 1), parabola (what
//!   `match_pair` does);
//! - `integer`: the same without the parabola;
//! - `subpixel-check`: the check on the two refined disparities (forward and reverse
//!   parabolas), |d - d_rev| <= 1;
//! - `subpixel-check-round`: the same, the reverse pixel taken at `round(x - d)`;
//! - `no-range-end`: `paper`, rejecting winners at `dmin` or `dmax` (not a peak);
//! - `subpixel-check+no-range-end`;
//! - `tolerance-0`: `paper` with an exact integer check (for reference, not the issue's
//!   setting).
//!
//! It also prints, for `paper`, the histogram of integer errors and how many validated
//! pixels are within 1 px as integers but pushed past 1 px by the parabola.
use std::collections::BTreeMap;
use std::path::PathBuf;

use vap_vision::eval::{EvalParams, evaluate, truth_from_gray};
use vap_vision::image::{FloatMap, GrayImage};
use vap_vision::io::read_gray;
use vap_vision::params::{Criterion, MatchParams};
use vap_vision::reference::score;

struct Scene {
    name: &'static str,
    left: &'static str,
    right: &'static str,
    truth: &'static str,
    scale: f32,
    dmax: i32,
    mask: Option<&'static str>,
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
    },
    Scene {
        name: "venus",
        left: "venus/im2.ppm",
        right: "venus/im6.ppm",
        truth: "venus/disp2.pgm",
        scale: 8.0,
        dmax: 19,
        mask: None,
    },
    Scene {
        name: "teddy",
        left: "teddy/im2.png",
        right: "teddy/im6.png",
        truth: "teddy/disp2.pgm",
        scale: 4.0,
        dmax: 59,
        mask: None,
    },
    Scene {
        name: "cones",
        left: "cones/im2.png",
        right: "cones/im6.png",
        truth: "cones/disp2.pgm",
        scale: 4.0,
        dmax: 59,
        mask: Some("cones/pandora/occlusion.png"),
    },
];

const VARIANTS: [&str; 7] = [
    "paper",
    "integer",
    "subpixel-check",
    "subpixel-check-round",
    "no-range-end",
    "subpixel-check+no-range-end",
    "tolerance-0",
];

/// The full C4 7x7 cost volume, `(y * w + x) * nd + k`, NaN where not scored.
struct Volume {
    w: usize,
    nd: usize,
    cv: Vec<f64>,
}

impl Volume {
    fn new(left: &GrayImage, right: &GrayImage, nd: usize) -> Self {
        let (w, h) = (left.width, left.height);
        let mut cv = vec![f64::NAN; w * h * nd];
        for y in 0..h {
            for x in 0..w {
                for k in 0..nd {
                    if let Some(s) = score(left, right, x as i64, y as i64, k as i64, Criterion::C4Zncc, 7) {
                        cv[(y * w + x) * nd + k] = s;
                    }
                }
            }
        }
        Self { w, nd, cv }
    }

    fn at(&self, x: i64, y: usize, k: i64) -> f64 {
        if x < 0 || x >= self.w as i64 || k < 0 || k >= self.nd as i64 {
            f64::NAN
        } else {
            self.cv[(y * self.w + x as usize) * self.nd + k as usize]
        }
    }
}

fn parabola(sm: f64, s0: f64, sp: f64) -> Option<f64> {
    let den = sm - 2.0 * s0 + sp;
    if !den.is_finite() || den == 0.0 { None } else { Some(((sm - sp) / (2.0 * den)).clamp(-0.5, 0.5)) }
}

/// One map per variant.
fn variants(v: &Volume, h: usize) -> Vec<FloatMap> {
    let (w, nd) = (v.w, v.nd as i64);
    let mut maps: Vec<FloatMap> = VARIANTS.iter().map(|_| FloatMap::filled(w, h, f32::NAN)).collect();
    for y in 0..h {
        let winner = |f: &dyn Fn(i64) -> f64| {
            let (mut b, mut bk) = (f64::NEG_INFINITY, -1i64);
            for k in 0..nd {
                let s = f(k);
                if s > b {
                    (b, bk) = (s, k);
                }
            }
            bk
        };
        let fk: Vec<i64> = (0..w).map(|x| winner(&|k| v.at(x as i64, y, k))).collect();
        let rk: Vec<i64> = (0..w).map(|x| winner(&|k| v.at(x as i64 + k, y, k))).collect();
        let rev_sub = |xr: usize| {
            let k = rk[xr];
            let x1 = xr as i64 + k;
            k as f64 + parabola(v.at(x1 - 1, y, k - 1), v.at(x1, y, k), v.at(x1 + 1, y, k + 1)).unwrap_or(0.0)
        };
        for (x, &k) in fk.iter().enumerate() {
            if k < 0 {
                continue;
            }
            let xi = x as i64;
            let off = parabola(v.at(xi, y, k - 1), v.at(xi, y, k), v.at(xi, y, k + 1));
            let d = k as f64 + off.unwrap_or(0.0);
            let xr = (xi - k) as usize;
            let krev = rk[xr];
            let ok_int = krev >= 0 && (k - krev).abs() <= 1;
            let ok_sub = krev >= 0 && (d - rev_sub(xr)).abs() <= 1.0;
            let xr_round = (x as f64 - d).round();
            let ok_round = xr_round >= 0.0
                && (xr_round as usize) < w
                && rk[xr_round as usize] >= 0
                && (d - rev_sub(xr_round as usize)).abs() <= 1.0;
            let inside = k > 0 && k < nd - 1;
            let keep = [
                (ok_int, d),
                (ok_int, k as f64),
                (ok_sub, d),
                (ok_round, d),
                (ok_int && inside, d),
                (ok_sub && inside, d),
                (krev == k, d),
            ];
            for (m, &(ok, value)) in maps.iter_mut().zip(&keep) {
                if ok {
                    m.set(x, y, value as f32);
                }
            }
        }
    }
    maps
}

fn main() {
    let dir = PathBuf::from(std::env::var("VAP_STEREO_DATA").unwrap_or_else(|_| "../shared/data/stereo".into()));
    if !dir.is_dir() {
        println!("no stereo data at {} (set VAP_STEREO_DATA): nothing to do", dir.display());
        return;
    }
    for s in &SCENES {
        let left = read_gray(dir.join(s.left)).expect("left image");
        let right = read_gray(dir.join(s.right)).expect("right image");
        let truth = truth_from_gray(&read_gray(dir.join(s.truth)).expect("truth"), s.scale).expect("truth scale");
        let mask = s.mask.map(|m| read_gray(dir.join(m)).expect("mask"));
        let h = left.height;
        let vol = Volume::new(&left, &right, s.dmax as usize + 1);
        let maps = variants(&vol, h);
        // The fast matcher against the independent re-derivation of the paper's method.
        let p = MatchParams { max_disparity: s.dmax, tolerance: Some(1.0), window: 7, ..MatchParams::default() };
        let fast = vap_vision::match_pair(&left, &right, &p).expect("match");
        let same = fast
            .disparity
            .data
            .iter()
            .zip(&maps[0].data)
            .filter(|(a, b)| (a.is_nan() && b.is_nan()) || (**a - **b).abs() < 1e-3)
            .count();
        println!(
            "{}: match_pair equals the re-derived `paper` map on {:.3} % of pixels",
            s.name,
            100.0 * same as f64 / fast.disparity.data.len() as f64
        );
        let ep = EvalParams { border: 12, mask: mask.clone(), ..EvalParams::default() };
        // Integer errors of `paper` and the pixels the parabola pushes past 1 px.
        let (mut hist, mut pushed, mut validated) = (BTreeMap::new(), 0usize, 0usize);
        for y in 12..h - 12 {
            for x in 12..left.width - 12 {
                let t = truth.get(x, y);
                if !t.is_finite() || mask.as_ref().is_some_and(|m| m.get(x, y) == 0) || maps[0].get(x, y).is_nan() {
                    continue;
                }
                validated += 1;
                let k = maps[1].get(x, y);
                *hist.entry(((k - t).round() as i64).clamp(-3, 3)).or_insert(0usize) += 1;
                pushed += ((k - t).abs() <= 1.0 && (maps[0].get(x, y) - t).abs() > 1.0) as usize;
            }
        }
        println!(
            "{}: integer error of validated pixels (clamped to +-3) {hist:?}; within 1 px as integers but pushed past 1 px by the parabola: {pushed} ({:.2} % of validated)",
            s.name,
            100.0 * pushed as f64 / validated.max(1) as f64
        );
        for (name, m) in VARIANTS.iter().zip(&maps) {
            let e = evaluate(m, &truth, &ep).expect("evaluate");
            println!(
                "{:8} {:28} density {:6.2} %  bad-1 {:6.2} %  bad-2 {:6.2} %",
                s.name, name, e.density_percent, e.bad1_percent, e.bad2_percent
            );
        }
    }
}
