//! The fast matcher.
//!
//! Layout and arithmetic (see the crate docs for the contract):
//!
//! - Per image, the window sums `S1 = ΣI` and `S11 = ΣI²` at every centre, exact in `i32`,
//!   and from them one normalising factor per pixel (`1/sqrt(S11)` for C1/C2,
//!   `1/sqrt(n·S11 - S1²)` for C3/C4).
//! - Per disparity `d`, the only sum that depends on both images, `S12 = ΣI1·I2`, is kept
//!   as running column sums over the window rows (one row in, one row out per output row)
//!   and a running horizontal sum: the cost per pixel and disparity does not depend on the
//!   window. For 8-bit images every sum is an exact integer; the zero-mean numerator
//!   `n·S12 - S1·S2 = n²·cov` fits in `i32` for windows up to 19x19 (|n²·cov| <= 361² ·
//!   127.5² < 2³¹), so it is computed exactly with wrapping arithmetic, and only the final
//!   normalisation is done in `f32`.
//! - The image is processed in bands of rows; a band holds the column sums and one row of
//!   scores for all disparities (`2 · D · width` words), never a cost volume. Bands run in
//!   parallel with rayon.
//! - For one output row, the scores of every disparity feed both the forward
//!   winner-take-all (left pixel `x`) and the reverse one (right pixel `x - d`), so the
//!   reverse matching costs no extra correlation.
//! - The inner loops are plain slices that the compiler vectorises; they are compiled
//!   three times (AVX-512, AVX2+FMA, baseline) and the best one the CPU supports is
//!   chosen at run time.

use rayon::prelude::*;

use crate::image::{FloatMap, GrayImage};
use crate::params::{Criterion, Disparity, MatchParams};

/// Window sums and normalising factors of one image.
struct Stats {
    /// `S1` (ΣI) at each centre (0 where the window leaves the image).
    s1: Vec<i32>,
    /// C1: `S11`; C3: `n·S11 - S1²`; otherwise empty.
    energy: Vec<i32>,
    /// `1/sqrt(denominator term)`, NaN where it is zero or the window leaves the image.
    norm: Vec<f32>,
    /// `n·S11 - S1²` (n² times the variance), for the minimum-texture rejection.
    spread: Vec<i32>,
}

/// `ΣI` and `ΣI²` over the `w x w` window at every centre; 0 where the window leaves.
#[inline(always)]
fn box_sums(img: &GrayImage, r: usize) -> (Vec<i32>, Vec<i32>) {
    let (w, h) = (img.width, img.height);
    let win = 2 * r + 1;
    let mut s1 = vec![0i32; w * h];
    let mut s11 = vec![0i32; w * h];
    let mut c1 = vec![0i32; w];
    let mut c11 = vec![0i32; w];
    let mut p1 = vec![0i32; w + 1];
    let mut p11 = vec![0i32; w + 1];
    for y in 0..h {
        for (x, &v) in img.row(y).iter().enumerate() {
            c1[x] += v as i32;
            c11[x] += v as i32 * v as i32;
        }
        if y >= win {
            for (x, &v) in img.row(y - win).iter().enumerate() {
                c1[x] -= v as i32;
                c11[x] -= v as i32 * v as i32;
            }
        }
        if y + 1 >= win {
            let (mut a, mut b) = (0i32, 0i32);
            for x in 0..w {
                a += c1[x];
                b += c11[x];
                p1[x + 1] = a;
                p11[x + 1] = b;
            }
            let yc = y - r;
            let m = w + 1 - win;
            let o1 = &mut s1[yc * w + r..yc * w + r + m];
            let o11 = &mut s11[yc * w + r..yc * w + r + m];
            for x in 0..m {
                o1[x] = p1[x + win] - p1[x];
                o11[x] = p11[x + win] - p11[x];
            }
        }
    }
    (s1, s11)
}

#[inline(always)]
fn stats(img: &GrayImage, r: usize, c: Criterion, need_spread: bool) -> Stats {
    let (w, h) = (img.width, img.height);
    let n = ((2 * r + 1) * (2 * r + 1)) as i32;
    let (s1, s11) = box_sums(img, r);
    let mut norm = vec![f32::NAN; w * h];
    let zero_mean = c.zero_mean();
    let keep_energy = matches!(c, Criterion::C1Nssd | Criterion::C3Znssd);
    let mut energy = if keep_energy { vec![0i32; w * h] } else { Vec::new() };
    let mut spread = if need_spread { vec![0i32; w * h] } else { Vec::new() };
    for y in r..h - r {
        for x in r..w - r {
            let i = y * w + x;
            // n²·variance < 2³¹: exact in wrapping i32 arithmetic.
            let v = n.wrapping_mul(s11[i]).wrapping_sub(s1[i].wrapping_mul(s1[i]));
            let e = if zero_mean { v } else { s11[i] };
            // Exact integers below 2^31: one f32 rounding, then a correctly rounded sqrt.
            norm[i] = if e > 0 { 1.0 / (e as f32).sqrt() } else { f32::NAN };
            if keep_energy {
                energy[i] = e;
            }
            if need_spread {
                spread[i] = v;
            }
        }
    }
    Stats { s1, energy, norm, spread }
}

/// Everything a band needs, shared by all bands.
struct Ctx<'a> {
    left: &'a GrayImage,
    right: &'a GrayImage,
    p: &'a MatchParams,
    ls: Stats,
    rs: Stats,
    r: usize,
}

/// Matches a validated, same-size, horizontal pair.
pub(crate) fn match_horizontal(left: &GrayImage, right: &GrayImage, p: &MatchParams) -> Disparity {
    let (w, h) = (left.width, left.height);
    let r = p.window / 2;
    let need_spread = p.min_texture.is_some();
    let level = simd_level();
    let (ls, rs) = if p.threads == 1 {
        (stats_dispatch(level, left, r, p.criterion, need_spread), stats_dispatch(level, right, r, p.criterion, false))
    } else {
        rayon::join(
            || stats_dispatch(level, left, r, p.criterion, need_spread),
            || stats_dispatch(level, right, r, p.criterion, false),
        )
    };
    let ctx = Ctx { left, right, p, ls, rs, r };
    let mut disparity = FloatMap::filled(w, h, f32::NAN);
    let mut score = FloatMap::filled(w, h, f32::NAN);
    let threads = if p.threads == 0 { rayon::current_num_threads() } else { p.threads };
    // Bands: one per thread is enough for balance on a uniform load, but a few more
    // smooth out the scheduler; each band restarts its column sums (w-1 extra rows).
    let bands = if threads <= 1 { 1 } else { threads * 2 };
    let band_rows = h.div_ceil(bands).max(1);
    let run = |(b, (dchunk, schunk)): (usize, (&mut [f32], &mut [f32]))| {
        let y0 = b * band_rows;
        let y1 = (y0 + band_rows).min(h);
        process_band_dispatch(level, &ctx, y0, y1, dchunk, schunk);
    };
    let chunk = band_rows * w;
    if threads <= 1 {
        disparity.data.chunks_mut(chunk).zip(score.data.chunks_mut(chunk)).enumerate().for_each(run);
    } else {
        disparity.data.par_chunks_mut(chunk).zip(score.data.par_chunks_mut(chunk)).enumerate().for_each(run);
    }
    Disparity { disparity, score }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum SimdLevel {
    Baseline,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

fn simd_level() -> SimdLevel {
    #[cfg(target_arch = "x86_64")]
    {
        if std::env::var_os("VAP_VISION_NO_AVX512").is_none()
            && is_x86_feature_detected!("avx512f")
            && is_x86_feature_detected!("avx512bw")
            && is_x86_feature_detected!("avx512vl")
            && is_x86_feature_detected!("avx512dq")
        {
            return SimdLevel::Avx512;
        }
        if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
            return SimdLevel::Avx2;
        }
    }
    SimdLevel::Baseline
}

/// The vector instruction set the fast matcher uses on this CPU.
pub fn simd_name() -> &'static str {
    match simd_level() {
        SimdLevel::Baseline => "baseline",
        #[cfg(target_arch = "x86_64")]
        SimdLevel::Avx2 => "avx2",
        #[cfg(target_arch = "x86_64")]
        SimdLevel::Avx512 => "avx512",
    }
}

fn stats_dispatch(level: SimdLevel, img: &GrayImage, r: usize, c: Criterion, spread: bool) -> Stats {
    match level {
        SimdLevel::Baseline => stats(img, r, c, spread),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the CPU supports AVX2 and FMA (checked by `simd_level`).
        SimdLevel::Avx2 => unsafe { stats_avx2(img, r, c, spread) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the CPU supports these AVX-512 subsets (checked by `simd_level`).
        SimdLevel::Avx512 => unsafe { stats_avx512(img, r, c, spread) },
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
unsafe fn stats_avx2(img: &GrayImage, r: usize, c: Criterion, spread: bool) -> Stats {
    stats(img, r, c, spread)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512dq,avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
unsafe fn stats_avx512(img: &GrayImage, r: usize, c: Criterion, spread: bool) -> Stats {
    stats(img, r, c, spread)
}

fn process_band_dispatch(level: SimdLevel, ctx: &Ctx<'_>, y0: usize, y1: usize, disp: &mut [f32], score: &mut [f32]) {
    match level {
        SimdLevel::Baseline => process_band::<false>(ctx, y0, y1, disp, score),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the CPU supports AVX2 and FMA (checked by `simd_level`).
        SimdLevel::Avx2 => unsafe { process_band_avx2(ctx, y0, y1, disp, score) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the CPU supports these AVX-512 subsets (checked by `simd_level`).
        SimdLevel::Avx512 => unsafe { process_band_avx512(ctx, y0, y1, disp, score) },
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
unsafe fn process_band_avx2(ctx: &Ctx<'_>, y0: usize, y1: usize, d: &mut [f32], s: &mut [f32]) {
    process_band::<true>(ctx, y0, y1, d, s)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512dq,avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
unsafe fn process_band_avx512(ctx: &Ctx<'_>, y0: usize, y1: usize, d: &mut [f32], s: &mut [f32]) {
    process_band::<true>(ctx, y0, y1, d, s)
}

/// `col[i] += a_new[i]·b_new[i] - a_old[i]·b_old[i]` (products of 8-bit values fit `u16`).
#[inline(always)]
fn update_columns(col: &mut [i32], an: &[u8], bn: &[u8], ao: &[u8], bo: &[u8]) {
    let n = col.len();
    let (an, bn, ao, bo) = (&an[..n], &bn[..n], &ao[..n], &bo[..n]);
    for i in 0..n {
        let pn = (an[i] as u16 * bn[i] as u16) as i32;
        let po = (ao[i] as u16 * bo[i] as u16) as i32;
        col[i] += pn - po;
    }
}

/// `col[i] += a[i]·b[i]`.
#[inline(always)]
fn add_columns(col: &mut [i32], a: &[u8], b: &[u8]) {
    let n = col.len();
    let (a, b) = (&a[..n], &b[..n]);
    for i in 0..n {
        col[i] += (a[i] as u16 * b[i] as u16) as i32;
    }
}

/// Prefix sums `out[0] = 0`, `out[i + 1] = out[i] + v[i]` (wrapping), scalar.
#[inline(always)]
fn prefix_sums(v: &[i32], out: &mut [i32]) {
    let n = v.len();
    let out = &mut out[..n + 1];
    out[0] = 0;
    let mut acc = 0i32;
    for i in 0..n {
        acc = acc.wrapping_add(v[i]);
        out[i + 1] = acc;
    }
}

/// The same prefix sums, 8 lanes at a time with an in-register scan (log-step shifts
/// within each 128-bit half, then the low half's total added to the high half, then the
/// running carry): O(1) work per element.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn prefix_sums_avx2(v: &[i32], out: &mut [i32]) {
    use std::arch::x86_64::*;
    let n = v.len();
    assert!(out.len() > n);
    out[0] = 0;
    let mut carry = _mm256_setzero_si256();
    let last = _mm256_set1_epi32(7);
    let mut i = 0;
    while i + 8 <= n {
        // SAFETY: i + 8 <= n = v.len() and i + 9 <= out.len(): both accesses are in bounds.
        unsafe {
            let mut x = _mm256_loadu_si256(v.as_ptr().add(i) as *const __m256i);
            x = _mm256_add_epi32(x, _mm256_slli_si256::<4>(x));
            x = _mm256_add_epi32(x, _mm256_slli_si256::<8>(x));
            let low_total = _mm256_shuffle_epi32::<0xFF>(x);
            x = _mm256_add_epi32(x, _mm256_permute2x128_si256::<0x08>(low_total, low_total));
            // The carry chain is one add per block; the broadcast is off the chain.
            let total = _mm256_permutevar8x32_epi32(x, last);
            _mm256_storeu_si256(out.as_mut_ptr().add(i + 1) as *mut __m256i, _mm256_add_epi32(x, carry));
            carry = _mm256_add_epi32(carry, total);
        }
        i += 8;
    }
    let mut acc = out[i];
    while i < n {
        acc = acc.wrapping_add(v[i]);
        out[i + 1] = acc;
        i += 1;
    }
}

/// For `i` in `0..m`: `s12 = hi[i] - lo[i]` (the window sum), `g = score(i, s12)`, stored
/// in `sc[i]` and kept if better in the forward and the reverse winner-take-all.
#[inline(always)]
fn fused(
    lo: &[i32],
    hi: &[i32],
    sc: &mut [f32],
    fwd: (&mut [f32], &mut [i32]),
    rev: (&mut [f32], &mut [i32]),
    k: i32,
    score: impl Fn(usize, i32) -> f32,
) {
    let m = sc.len();
    let (lo, hi) = (&lo[..m], &hi[..m]);
    let (fb, fk) = (&mut fwd.0[..m], &mut fwd.1[..m]);
    let (rb, rk) = (&mut rev.0[..m], &mut rev.1[..m]);
    for i in 0..m {
        let g = score(i, hi[i].wrapping_sub(lo[i]));
        sc[i] = g;
        let mf = -((g > fb[i]) as i32);
        fk[i] = (k & mf) | (fk[i] & !mf);
        fb[i] = f32::from_bits((g.to_bits() & mf as u32) | (fb[i].to_bits() & !mf as u32));
        let mr = -((g > rb[i]) as i32);
        rk[i] = (k & mr) | (rk[i] & !mr);
        rb[i] = f32::from_bits((g.to_bits() & mr as u32) | (rb[i].to_bits() & !mr as u32));
    }
}

#[inline(always)]
fn process_band<const AVX2: bool>(ctx: &Ctx<'_>, y0: usize, y1: usize, disp_out: &mut [f32], score_out: &mut [f32]) {
    let (left, right, p, r) = (ctx.left, ctx.right, ctx.p, ctx.r);
    let (w, h) = (left.width, left.height);
    let wi = w as i64;
    let ri = r as i64;
    let c = p.criterion;
    let n = ((2 * r + 1) * (2 * r + 1)) as i32;
    let dmin = p.min_disparity as i64;
    let nd = p.disparity_count();
    // Rows whose windows fit.
    let ya = y0.max(r);
    let yb = y1.min(h.saturating_sub(r));
    if ya >= yb {
        return;
    }
    // Per disparity k (d = dmin + k): x range of the column sums [ca, cb) and of the
    // centres [xa, xb) (both windows inside).
    let ranges: Vec<(usize, usize, usize, usize)> = (0..nd)
        .map(|k| {
            let d = dmin + k as i64;
            let ca = d.max(0).min(wi);
            let cb = (wi + d).min(wi).max(ca);
            let xa = (ri + d).max(ri);
            let xb = (wi - ri + d).min(wi - ri).max(xa);
            (ca as usize, cb as usize, xa as usize, xb as usize)
        })
        .collect();
    let mut col = vec![0i32; nd * w];
    let mut scores = vec![f32::NAN; nd * w];
    let mut prefix = vec![0i32; w + 1];
    let mut best = vec![f32::NEG_INFINITY; w];
    let mut bestk = vec![0i32; w];
    let mut rbest = vec![f32::NEG_INFINITY; w];
    let mut rbestk = vec![0i32; w];
    // Column sums for the first output row's window.
    for (k, &(ca, cb, _, _)) in ranges.iter().enumerate() {
        if ca >= cb {
            continue;
        }
        let d = (dmin + k as i64) as isize;
        let colk = &mut col[k * w + ca..k * w + cb];
        for yy in ya - r..=ya + r {
            let lrow = &left.row(yy)[ca..cb];
            let rrow = &right.row(yy)[(ca as isize - d) as usize..(cb as isize - d) as usize];
            add_columns(colk, lrow, rrow);
        }
    }
    let (ln, rn) = (&ctx.ls.norm, &ctx.rs.norm);
    let (l1, r1) = (&ctx.ls.s1, &ctx.rs.s1);
    let (le, re) = (&ctx.ls.energy, &ctx.rs.energy);
    for y in ya..yb {
        if y > ya {
            for (k, &(ca, cb, _, _)) in ranges.iter().enumerate() {
                if ca >= cb {
                    continue;
                }
                let d = (dmin + k as i64) as isize;
                let (ra, rb) = ((ca as isize - d) as usize, (cb as isize - d) as usize);
                update_columns(
                    &mut col[k * w + ca..k * w + cb],
                    &left.row(y + r)[ca..cb],
                    &right.row(y + r)[ra..rb],
                    &left.row(y - r - 1)[ca..cb],
                    &right.row(y - r - 1)[ra..rb],
                );
            }
        }
        best.fill(f32::NEG_INFINITY);
        rbest.fill(f32::NEG_INFINITY);
        let row0 = y * w;
        for (k, &(_, _, xa, xb)) in ranges.iter().enumerate() {
            if xa >= xb {
                continue;
            }
            let d = (dmin + k as i64) as isize;
            let m = xb - xa;
            // Horizontal window sums of the column sums, centres xa..xb.
            let colk = &col[k * w + xa - r..k * w + xb + r];
            #[cfg(target_arch = "x86_64")]
            if AVX2 {
                // SAFETY: `AVX2` is true only in the AVX2/AVX-512 builds of this function,
                // which run only on CPUs that have AVX2.
                unsafe { prefix_sums_avx2(colk, &mut prefix) };
            } else {
                prefix_sums(colk, &mut prefix);
            }
            #[cfg(not(target_arch = "x86_64"))]
            prefix_sums(colk, &mut prefix);
            let win = 2 * r + 1;
            let (lo, hi) = (&prefix[..m], &prefix[win..win + m]);
            let xra = (xa as isize - d) as usize;
            let sc = &mut scores[k * w + xa..k * w + xb];
            let nl = &ln[row0 + xa..row0 + xb];
            let nr = &rn[row0 + xra..row0 + xra + m];
            let kk = k as i32;
            // One pass: the window sum S12, the score, and both winner-take-alls (left
            // pixel x forward, right pixel x - d reverse) from the same score.
            let fwd = (&mut best[xa..xb], &mut bestk[xa..xb]);
            let rev = (&mut rbest[xra..xra + m], &mut rbestk[xra..xra + m]);
            match c {
                Criterion::C2Ncc => fused(lo, hi, sc, fwd, rev, kk, |i, s12| s12 as f32 * nl[i] * nr[i]),
                Criterion::C4Zncc => {
                    let a = &l1[row0 + xa..row0 + xb];
                    let b = &r1[row0 + xra..row0 + xra + m];
                    fused(lo, hi, sc, fwd, rev, kk, |i, s12| {
                        let num = n.wrapping_mul(s12).wrapping_sub(a[i].wrapping_mul(b[i]));
                        num as f32 * nl[i] * nr[i]
                    })
                }
                Criterion::C1Nssd => {
                    let ea = &le[row0 + xa..row0 + xb];
                    let eb = &re[row0 + xra..row0 + xra + m];
                    fused(lo, hi, sc, fwd, rev, kk, |i, s12| {
                        let ssd = ea[i].wrapping_add(eb[i]).wrapping_sub(s12.wrapping_mul(2));
                        -(ssd as f32) * nl[i] * nr[i]
                    })
                }
                Criterion::C3Znssd => {
                    let a = &l1[row0 + xa..row0 + xb];
                    let b = &r1[row0 + xra..row0 + xra + m];
                    let ea = &le[row0 + xa..row0 + xb];
                    let eb = &re[row0 + xra..row0 + xra + m];
                    fused(lo, hi, sc, fwd, rev, kk, |i, s12| {
                        let num = n.wrapping_mul(s12).wrapping_sub(a[i].wrapping_mul(b[i]));
                        let t = ea[i] as f32 + eb[i] as f32 - 2.0 * num as f32;
                        -t * nl[i] * nr[i]
                    })
                }
            }
        }
        // Per-pixel decisions.
        let out_row = (y - y0) * w;
        let sign = if c.maximised() { 1.0f32 } else { -1.0 };
        let dmax = dmin + nd as i64 - 1;
        let (tolerance, min_texture, uniqueness, subpixel) = (p.tolerance, p.min_texture, p.uniqueness, p.subpixel);
        let disp_row = &mut disp_out[out_row..out_row + w];
        let score_row = &mut score_out[out_row..out_row + w];
        for x in r..w - r {
            let g = best[x];
            if g == f32::NEG_INFINITY {
                continue;
            }
            let k = bestk[x] as usize;
            let d = dmin + k as i64;
            score_row[x] = sign * g;
            if let Some(tol) = tolerance {
                let xr = (x as i64 - d) as usize;
                let dr = dmin + rbestk[xr] as i64;
                if ((d - dr).abs() as f32) > tol {
                    continue;
                }
            }
            if let Some(t) = min_texture {
                let thr = t as f64 * n as f64;
                if (ctx.ls.spread[row0 + x] as f64) < thr * thr {
                    continue;
                }
            }
            if let Some(u) = uniqueness {
                let cost = |g: f32| if c.maximised() { 1.0 - g } else { -g };
                let limit = cost(g) * (1.0 + u);
                let rival = (0..nd).filter(|&kk| kk + 1 < k || kk > k + 1).any(|kk| {
                    let s = scores[kk * w + x];
                    s.is_finite() && cost(s) < limit
                });
                if rival {
                    continue;
                }
            }
            let mut value = d as f32;
            if subpixel && d > dmin && d < dmax {
                let sm = scores[(k - 1) * w + x];
                let sp = scores[(k + 1) * w + x];
                if sm.is_finite() && sp.is_finite() {
                    value += crate::reference::parabola(sm as f64, g as f64, sp as f64);
                }
            }
            disp_row[x] = value;
        }
        // Scores of a disparity at pixels its range does not reach stay NaN: only the
        // ranges are ever written, so nothing to reset.
    }
}
