//! Study of the validation and sub-pixel conventions on real data (development aid; release
//! build, about 10-20 s):
//!
//! `cargo run --release -p vap-vision --example validation_variants [-- --all] [--f32]`
//!
//! For each Middlebury pair (7x7, C4, tolerance 1, 12-px border; Cones non-occluded) it
//! builds the full cost volume with the reference formulas (`f64`), re-derives the paper's
//! method independently of the fast matcher, checks that `match_pair` gives the same map,
//! runs convention checks (truth decoding, mask, signed sub-pixel error, the reverse map
//! against the right-view truth) and scores variants of the paper's method. Every variant
//! stays 7x7 ZNCC winner-take-all, two-way validation at tolerance 1 and a sub-pixel fit;
//! none uses the truth or a per-scene setting. A variant is three choices:
//!
//! - `check`, what "the two disparity values are similar" compares, for a left pixel `x`
//!   with integer winner `k` and refined disparity `d`, and the reverse winners `k'`, `d'`
//!   (reverse refined by its own fit) of right pixels:
//!   - `int`: |k - k'(x - k)| <= 1 (the paper as implemented in `match_pair`);
//!   - `ref`: |d - d'(x - k)| <= 1; `ref<`: the same with `< 1`;
//!   - `round`, `floor`: |d - d'(q)| <= 1 at q = round(x - d), floor(x - d);
//!   - `both`, `either`: that test passes at both, at one at least, of floor and ceil(x - d);
//!   - `interp`: |d - d'(x - d)| <= 1, d' linearly interpolated between floor and ceil of
//!     x - d: the round trip x -> x - d -> x - d + d'(x - d) ends within 1 px of x;
//!   - `int+ref`: both `int` and `ref`;
//! - `ends`, winners that are not a peak: `keep`; `range` rejects k = dmin or dmax; `trunc`
//!   rejects a winner at the end of a search range truncated by the image edge (its true match
//!   may lie outside image 2); `peak` rejects any winner without two scored neighbours (range
//!   ends, truncated ends, flat neighbours), `peak2` the same for the reverse winners used by
//!   the check too; `full` rejects pixels whose whole range is not searchable (x - dmax - r < 0);
//! - `fit`, the sub-pixel offset from the scores s(k-1), s(k), s(k+1): `par` parabola on s
//!   (identical to a parabola on 1 - s, an affine map); `eq` equiangular (V) fit on s;
//!   `par-sqrt`, `eq-sqrt` the same on sqrt(1 - s), which is proportional to the Euclidean
//!   distance of the two normalised windows; `none` integer disparities. A fit that is not
//!   a maximum (degenerate, only possible at exact ties) gives offset 0, as in the paper.
//!
//! By default it prints a chosen list of variants; `--all` prints the whole grid; `--f32`
//! rounds the scores to `f32` first (as the fast kernel stores them), to see that no verdict
//! hangs on the precision. It ends with
//! the variants that reach the floors of issue 3 on all four scenes.
use std::collections::BTreeMap;

use vap_vision::eval::{EvalParams, evaluate, truth_from_gray};
use vap_vision::image::{FloatMap, GrayImage};
use vap_vision::io::read_gray;
use vap_vision::params::{Criterion, MatchParams};
use vap_vision::reference::score;

/// Window radius (7x7).
const R: i64 = 3;

struct Scene {
    name: &'static str,
    left: &'static str,
    right: &'static str,
    truth: &'static str,
    /// Right-view truth, to check the reverse map and the x - d convention.
    truth_right: Option<&'static str>,
    scale: f32,
    dmax: i32,
    mask: Option<&'static str>,
    /// Issue 3 floors: minimum density %, maximum bad-1 %.
    floor: (f64, f64),
}

const SCENES: [Scene; 4] = [
    Scene {
        name: "tsukuba",
        left: "tsukuba/scene1.row3.col3.ppm",
        right: "tsukuba/scene1.row3.col4.ppm",
        truth: "tsukuba/truedisp.row3.col3.pgm",
        truth_right: None,
        scale: 16.0,
        dmax: 15,
        mask: None,
        floor: (85.0, 11.0),
    },
    Scene {
        name: "venus",
        left: "venus/im2.ppm",
        right: "venus/im6.ppm",
        truth: "venus/disp2.pgm",
        truth_right: Some("venus/disp6.pgm"),
        scale: 8.0,
        dmax: 19,
        mask: None,
        floor: (90.0, 5.0),
    },
    Scene {
        name: "teddy",
        left: "teddy/im2.png",
        right: "teddy/im6.png",
        truth: "teddy/disp2.pgm",
        truth_right: Some("teddy/disp6.pgm"),
        scale: 4.0,
        dmax: 59,
        mask: None,
        floor: (85.0, 10.0),
    },
    Scene {
        name: "cones",
        left: "cones/im2.png",
        right: "cones/im6.png",
        truth: "cones/disp2.pgm",
        truth_right: Some("cones/disp6.pgm"),
        scale: 4.0,
        dmax: 59,
        mask: Some("cones/pandora/occlusion.png"),
        floor: (90.0, 5.5),
    },
];

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Check {
    Int,
    Ref,
    RefStrict,
    Round,
    Floor,
    Both,
    Either,
    Interp,
    IntAndRef,
}

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Ends {
    Keep,
    Range,
    Trunc,
    Peak,
    Peak2,
    Full,
}

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Fit {
    Par,
    Eq,
    ParSqrt,
    EqSqrt,
    None,
}

const CHECKS: [(Check, &str); 9] = [
    (Check::Int, "int"),
    (Check::Ref, "ref"),
    (Check::RefStrict, "ref<"),
    (Check::Round, "round"),
    (Check::Floor, "floor"),
    (Check::Both, "both"),
    (Check::Either, "either"),
    (Check::Interp, "interp"),
    (Check::IntAndRef, "int+ref"),
];
const ENDS: [(Ends, &str); 6] = [
    (Ends::Keep, "keep"),
    (Ends::Range, "range"),
    (Ends::Trunc, "trunc"),
    (Ends::Peak, "peak"),
    (Ends::Peak2, "peak2"),
    (Ends::Full, "full"),
];
const FITS: [(Fit, &str); 5] =
    [(Fit::Par, "par"), (Fit::Eq, "eq"), (Fit::ParSqrt, "par-sqrt"), (Fit::EqSqrt, "eq-sqrt"), (Fit::None, "none")];

/// The variants printed by default (`paper` first): (check, ends, fit).
const CHOSEN: [(Check, Ends, Fit); 36] = [
    (Check::Int, Ends::Keep, Fit::Par),
    (Check::Int, Ends::Keep, Fit::None),
    (Check::Int, Ends::Keep, Fit::Eq),
    (Check::Int, Ends::Keep, Fit::ParSqrt),
    (Check::Int, Ends::Keep, Fit::EqSqrt),
    (Check::Int, Ends::Range, Fit::Par),
    (Check::Int, Ends::Trunc, Fit::Par),
    (Check::Int, Ends::Peak, Fit::Par),
    (Check::Int, Ends::Peak2, Fit::Par),
    (Check::Int, Ends::Full, Fit::Par),
    (Check::Ref, Ends::Keep, Fit::Par),
    (Check::RefStrict, Ends::Keep, Fit::Par),
    (Check::Round, Ends::Keep, Fit::Par),
    (Check::Floor, Ends::Keep, Fit::Par),
    (Check::Both, Ends::Keep, Fit::Par),
    (Check::Either, Ends::Keep, Fit::Par),
    (Check::Interp, Ends::Keep, Fit::Par),
    (Check::IntAndRef, Ends::Keep, Fit::Par),
    (Check::Ref, Ends::Range, Fit::Par),
    (Check::Ref, Ends::Trunc, Fit::Par),
    (Check::Ref, Ends::Peak, Fit::Par),
    (Check::Ref, Ends::Peak2, Fit::Par),
    (Check::Ref, Ends::Full, Fit::Par),
    (Check::Ref, Ends::Keep, Fit::Eq),
    (Check::Ref, Ends::Keep, Fit::ParSqrt),
    (Check::Ref, Ends::Keep, Fit::EqSqrt),
    (Check::Ref, Ends::Peak, Fit::Eq),
    (Check::Ref, Ends::Peak, Fit::ParSqrt),
    (Check::Ref, Ends::Peak2, Fit::ParSqrt),
    (Check::Int, Ends::Peak, Fit::ParSqrt),
    (Check::Both, Ends::Peak, Fit::Par),
    (Check::Interp, Ends::Keep, Fit::Eq),
    (Check::Interp, Ends::Keep, Fit::ParSqrt),
    (Check::Interp, Ends::Range, Fit::Par),
    (Check::Interp, Ends::Trunc, Fit::Par),
    (Check::Interp, Ends::Peak, Fit::Par),
];

/// The full C4 7x7 cost volume, `(y * w + x) * nd + k`, NaN where not scored.
struct Volume {
    w: usize,
    nd: usize,
    cv: Vec<f64>,
}

impl Volume {
    /// `as_f32`: round every score to `f32`, as the fast kernel stores them.
    fn new(left: &GrayImage, right: &GrayImage, nd: usize, as_f32: bool) -> Self {
        let (w, h) = (left.width, left.height);
        let mut cv = vec![f64::NAN; w * h * nd];
        for y in 0..h {
            for x in 0..w {
                for k in 0..nd {
                    if let Some(s) = score(left, right, x as i64, y as i64, k as i64, Criterion::C4Zncc, 7) {
                        cv[(y * w + x) * nd + k] = if as_f32 { s as f32 as f64 } else { s };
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

/// Sub-pixel offset in [-0.5, 0.5] from the scores at k - 1, k, k + 1 (k the best), or
/// `None` if the fit is not a maximum.
fn offset(fit: Fit, sm: f64, s0: f64, sp: f64) -> Option<f64> {
    let c = |s: f64| (1.0 - s).max(0.0).sqrt();
    let t = match fit {
        Fit::None => return Some(0.0),
        Fit::Par => {
            let den = sm - 2.0 * s0 + sp;
            if den < 0.0 { (sm - sp) / (2.0 * den) } else { return None }
        }
        Fit::Eq => {
            let den = s0 - sm.min(sp);
            if den > 0.0 { (sp - sm) / (2.0 * den) } else { return None }
        }
        Fit::ParSqrt => {
            let (cm, c0, cp) = (c(sm), c(s0), c(sp));
            let den = cm - 2.0 * c0 + cp;
            if den > 0.0 { (cm - cp) / (2.0 * den) } else { return None }
        }
        Fit::EqSqrt => {
            let (cm, c0, cp) = (c(sm), c(s0), c(sp));
            let den = cm.max(cp) - c0;
            if den > 0.0 { (cm - cp) / (2.0 * den) } else { return None }
        }
    };
    Some(t.clamp(-0.5, 0.5))
}

/// One winner-take-all result (forward for a left pixel, reverse for a right pixel).
#[derive(Clone, Copy)]
struct Win {
    k: i64,
    /// Refined disparity, one per fit (FITS order).
    d: [f64; 5],
    /// Both neighbours k - 1, k + 1 scored.
    peak: bool,
    /// k is dmin or dmax.
    range_end: bool,
    /// The range is cut by the image edge and k is its last searchable disparity.
    trunc_end: bool,
    /// The whole range 0..=dmax is searchable.
    full: bool,
    /// Another disparity has exactly the best score.
    tie: bool,
    /// The parabola is not a maximum (offset set to 0).
    degenerate: bool,
}

/// Winner over k in 0..nd of `f(k)` (first maximum), `limit` the largest searchable k.
fn winner(f: impl Fn(i64) -> f64, nd: i64, limit: i64) -> Option<Win> {
    let (mut best, mut k) = (f64::NEG_INFINITY, -1i64);
    for j in 0..nd {
        let s = f(j);
        if s > best {
            (best, k) = (s, j);
        }
    }
    if k < 0 {
        return None;
    }
    let tie = (0..nd).filter(|&j| f(j) == best).count() > 1;
    let (sm, sp) = (f(k - 1), f(k + 1));
    let peak = sm.is_finite() && sp.is_finite();
    let mut d = [k as f64; 5];
    let mut degenerate = false;
    if peak {
        for (i, &(fit, _)) in FITS.iter().enumerate() {
            match offset(fit, sm, best, sp) {
                Some(t) => d[i] += t,
                None => degenerate |= fit == Fit::Par,
            }
        }
    }
    Some(Win {
        k,
        d,
        peak,
        range_end: k == 0 || k == nd - 1,
        trunc_end: limit < nd - 1 && k == limit,
        full: limit >= nd - 1,
        tie,
        degenerate,
    })
}

/// Forward and reverse winners of one row.
fn row_winners(v: &Volume, y: usize) -> (Vec<Option<Win>>, Vec<Option<Win>>) {
    let (w, nd) = (v.w as i64, v.nd as i64);
    // Left x: right window x - k - r >= 0. Right xr: left window xr + k + r < w.
    let fwd = (0..w).map(|x| winner(|k| v.at(x, y, k), nd, x - R)).collect();
    let rev = (0..w).map(|xr| winner(|k| v.at(xr + k, y, k), nd, w - 1 - R - xr)).collect();
    (fwd, rev)
}

/// The disparity of left pixel `x` under a variant, or `None` if not validated.
fn decide(x: usize, fwd: &[Option<Win>], rev: &[Option<Win>], check: Check, ends: Ends, fit: usize) -> Option<f64> {
    let f = fwd[x]?;
    let d = f.d[fit];
    let rejected_end = match ends {
        Ends::Keep => false,
        Ends::Range => f.range_end,
        Ends::Trunc => f.trunc_end,
        Ends::Peak | Ends::Peak2 => !f.peak,
        Ends::Full => !f.full,
    };
    if rejected_end {
        return None;
    }
    let rev_at = |xr: f64| -> Option<Win> {
        if xr < 0.0 || xr >= rev.len() as f64 {
            return None;
        }
        let r = rev[xr as usize]?;
        (ends != Ends::Peak2 || r.peak).then_some(r)
    };
    let near = |a: f64, b: f64| if check == Check::RefStrict { (a - b).abs() < 1.0 } else { (a - b).abs() <= 1.0 };
    let xi = (x as i64 - f.k) as f64;
    let p = x as f64 - d;
    let ok = match check {
        Check::Int => rev_at(xi).is_some_and(|r| (f.k - r.k).abs() <= 1),
        Check::Ref | Check::RefStrict => rev_at(xi).is_some_and(|r| near(d, r.d[fit])),
        Check::IntAndRef => rev_at(xi).is_some_and(|r| (f.k - r.k).abs() <= 1 && near(d, r.d[fit])),
        Check::Round => rev_at(p.round()).is_some_and(|r| near(d, r.d[fit])),
        Check::Floor => rev_at(p.floor()).is_some_and(|r| near(d, r.d[fit])),
        Check::Both => [p.floor(), p.ceil()].iter().all(|&q| rev_at(q).is_some_and(|r| near(d, r.d[fit]))),
        Check::Either => [p.floor(), p.ceil()].iter().any(|&q| rev_at(q).is_some_and(|r| near(d, r.d[fit]))),
        Check::Interp => {
            let a = p - p.floor();
            match (rev_at(p.floor()), rev_at(p.ceil())) {
                (Some(r0), Some(r1)) => near(d, (1.0 - a) * r0.d[fit] + a * r1.d[fit]),
                _ => false,
            }
        }
    };
    ok.then_some(d)
}

fn fit_index(fit: Fit) -> usize {
    FITS.iter().position(|&(f, _)| f == fit).expect("fit listed")
}

/// Every variant of the grid (CHECKS x ENDS x FITS) with its name.
fn grid() -> Vec<((Check, Ends, Fit), String)> {
    let mut all = Vec::new();
    for &(c, cn) in &CHECKS {
        for &(e, en) in &ENDS {
            for &(f, fname) in &FITS {
                all.push(((c, e, f), format!("{cn}/{en}/{fname}")));
            }
        }
    }
    all
}

/// Mean signed error (estimate - truth) over scored pixels with |error| < 1, and their count.
fn signed_bias(map: &FloatMap, truth: &FloatMap, mask: Option<&GrayImage>) -> (f64, usize) {
    let (mut sum, mut n) = (0.0, 0usize);
    for y in 12..map.height - 12 {
        for x in 12..map.width - 12 {
            let (d, t) = (map.get(x, y), truth.get(x, y));
            if d.is_finite() && t.is_finite() && mask.is_none_or(|m| m.get(x, y) != 0) && (d - t).abs() < 1.0 {
                sum += (d - t) as f64;
                n += 1;
            }
        }
    }
    (sum / n.max(1) as f64, n)
}

fn main() {
    let show_all = std::env::args().any(|a| a == "--all");
    let as_f32 = std::env::args().any(|a| a == "--f32");
    if as_f32 {
        println!("scores rounded to f32 (--f32)");
    }
    let dir = vap_vision::data::stereo_data_dir();
    if !dir.is_dir() {
        println!("no stereo data at {} (set VAP_STEREO_DATA): nothing to do", dir.display());
        return;
    }
    let variants = grid();
    let name_of = |v: &(Check, Ends, Fit)| variants.iter().position(|(u, _)| u == v).expect("variant in grid");
    let (paper_i, integer_i) =
        (name_of(&(Check::Int, Ends::Keep, Fit::Par)), name_of(&(Check::Int, Ends::Keep, Fit::None)));
    let recommended_i = name_of(&(Check::Interp, Ends::Keep, Fit::Par));
    // results[variant][scene] = (density, bad-1, bad-2)
    let mut results = vec![Vec::new(); variants.len()];
    for s in &SCENES {
        let left = read_gray(dir.join(s.left)).expect("left image");
        let right = read_gray(dir.join(s.right)).expect("right image");
        let truth = truth_from_gray(&read_gray(dir.join(s.truth)).expect("truth"), s.scale).expect("truth scale");
        let mask = s.mask.map(|m| read_gray(dir.join(m)).expect("mask"));
        let (w, h) = (left.width, left.height);
        let vol = Volume::new(&left, &right, s.dmax as usize + 1, as_f32);
        let mut maps: Vec<FloatMap> = variants.iter().map(|_| FloatMap::filled(w, h, f32::NAN)).collect();
        let mut rev_map = FloatMap::filled(w, h, f32::NAN);
        let (mut ties, mut degenerate, mut winners) = (0usize, 0usize, 0usize);
        for y in 0..h {
            let (fwd, rev) = row_winners(&vol, y);
            for x in 0..w {
                if let Some(f) = fwd[x] {
                    winners += 1;
                    ties += f.tie as usize;
                    degenerate += f.degenerate as usize;
                }
                for (m, &((c, e, f), _)) in maps.iter_mut().zip(&variants) {
                    if let Some(d) = decide(x, &fwd, &rev, c, e, fit_index(f)) {
                        m.set(x, y, d as f32);
                    }
                }
                // Reverse refined disparity of right pixel x, validated the paper's way
                // (integer check against the forward winner of left pixel x + k').
                if let Some(r) = rev[x]
                    && let Some(f) = fwd.get(x + r.k as usize).copied().flatten()
                    && (f.k - r.k).abs() <= 1
                {
                    rev_map.set(x, y, r.d[0] as f32);
                }
            }
        }
        let (paper, integer) = (&maps[paper_i], &maps[integer_i]);
        // The fast matcher against the independent re-derivation of the paper's method.
        let p = MatchParams { max_disparity: s.dmax, tolerance: Some(1.0), window: 7, ..MatchParams::default() };
        let fast = vap_vision::match_pair(&left, &right, &p).expect("match");
        let same = fast
            .disparity
            .data
            .iter()
            .zip(&paper.data)
            .filter(|(a, b)| (a.is_nan() && b.is_nan()) || (**a - **b).abs() < 1e-3)
            .count();
        println!(
            "{}: match_pair equals the re-derived `paper` map on {:.3} % of pixels",
            s.name,
            100.0 * same as f64 / fast.disparity.data.len() as f64
        );
        // Convention checks.
        let (tmin, tmax) = truth.finite_range().expect("truth has known pixels");
        let ep = EvalParams { border: 12, mask: mask.clone(), ..EvalParams::default() };
        let scored = evaluate(paper, &truth, &ep).expect("evaluate").scored;
        let scored_unmasked =
            evaluate(paper, &truth, &EvalParams { mask: None, ..ep.clone() }).expect("evaluate").scored;
        println!(
            "{}: truth {tmin}..{tmax} px; scored {scored} px ({scored_unmasked} without mask); \
             winners {winners}, exact ties {ties}, degenerate parabolas {degenerate}",
            s.name
        );
        let (bp, np) = signed_bias(paper, &truth, mask.as_ref());
        let (bi, ni) = signed_bias(integer, &truth, mask.as_ref());
        print!(
            "{}: mean signed error on |err| < 1: paper {bp:+.4} px ({np} px), integer {bi:+.4} px ({ni} px)",
            s.name
        );
        if let Some(tr) = s.truth_right {
            let truth_r = truth_from_gray(&read_gray(dir.join(tr)).expect("right truth"), s.scale).expect("scale");
            let er = evaluate(&rev_map, &truth_r, &EvalParams { mask: None, ..ep.clone() }).expect("evaluate");
            let (br, nr) = signed_bias(&rev_map, &truth_r, None);
            print!(
                "; reverse map vs right truth: density {:.2} % bad-1 {:.2} %, signed {br:+.4} px ({nr} px)",
                er.density_percent, er.bad1_percent
            );
        }
        println!();
        // Integer errors of `paper` and the pixels the parabola pushes past 1 px.
        let (mut hist, mut pushed, mut validated) = (BTreeMap::new(), 0usize, 0usize);
        for y in 12..h - 12 {
            for x in 12..w - 12 {
                let t = truth.get(x, y);
                if !t.is_finite() || mask.as_ref().is_some_and(|m| m.get(x, y) == 0) || paper.get(x, y).is_nan() {
                    continue;
                }
                validated += 1;
                let k = integer.get(x, y);
                *hist.entry(((k - t).round() as i64).clamp(-3, 3)).or_insert(0usize) += 1;
                pushed += ((k - t).abs() <= 1.0 && (paper.get(x, y) - t).abs() > 1.0) as usize;
            }
        }
        println!(
            "{}: integer error of `paper` pixels (rounded, clamped to +-3) {hist:?}; within 1 px as \
             integers but pushed past 1 px by the parabola: {pushed} ({:.2} %)",
            s.name,
            100.0 * pushed as f64 / validated.max(1) as f64
        );
        // What the recommended check changes: pixels only `paper` keeps, only `interp` keeps.
        let interp = &maps[recommended_i];
        let (mut only_paper, mut only_paper_bad, mut only_interp, mut only_interp_bad) =
            (0usize, 0usize, 0usize, 0usize);
        for y in 12..h - 12 {
            for x in 12..w - 12 {
                let t = truth.get(x, y);
                if !t.is_finite() || mask.as_ref().is_some_and(|m| m.get(x, y) == 0) {
                    continue;
                }
                let (a, b) = (paper.get(x, y), interp.get(x, y));
                if a.is_finite() && b.is_nan() {
                    only_paper += 1;
                    only_paper_bad += ((a - t).abs() > 1.0) as usize;
                } else if a.is_nan() && b.is_finite() {
                    only_interp += 1;
                    only_interp_bad += ((b - t).abs() > 1.0) as usize;
                }
            }
        }
        println!(
            "{}: `interp/keep/par` rejects {only_paper} px that `paper` keeps ({:.1} % of them bad-1) and keeps \
             {only_interp} px that `paper` rejects ({:.1} % bad-1)",
            s.name,
            100.0 * only_paper_bad as f64 / only_paper.max(1) as f64,
            100.0 * only_interp_bad as f64 / only_interp.max(1) as f64
        );
        for (r, m) in results.iter_mut().zip(&maps) {
            let e = evaluate(m, &truth, &ep).expect("evaluate");
            r.push((e.density_percent, e.bad1_percent, e.bad2_percent));
        }
    }
    let passes = |r: &[(f64, f64, f64)]| SCENES.iter().zip(r).all(|(s, &(d, b1, _))| d >= s.floor.0 && b1 <= s.floor.1);
    println!("\nvariant check/ends/fit; per scene density / bad-1 / bad-2 (%); `*` = all four floors reached");
    println!(
        "{:24} {}",
        "floors",
        SCENES
            .iter()
            .map(|s| format!("{:>7} >= {:4.1} <= {:4.1}      ", s.name, s.floor.0, s.floor.1))
            .collect::<String>()
    );
    let shown: Vec<usize> = if show_all { (0..variants.len()).collect() } else { CHOSEN.iter().map(name_of).collect() };
    for i in shown {
        let r = &results[i];
        let cells: String = r.iter().map(|(d, b1, b2)| format!("{d:6.2} / {b1:5.2} / {b2:5.2}   ")).collect();
        println!("{:22} {} {cells}", variants[i].1, if passes(r) { '*' } else { ' ' });
    }
    let winners: Vec<&str> =
        (0..variants.len()).filter(|&i| passes(&results[i])).map(|i| variants[i].1.as_str()).collect();
    println!("\nvariants of the grid ({}) reaching all floors: {}", variants.len(), winners.len());
    for name in winners {
        println!("  {name}");
    }
}
