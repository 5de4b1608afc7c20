//! The fast matcher.
//!
//! Layout and arithmetic (see the crate docs for the contract):
//!
//! - Everything streams row by row. For each output row, the window sums of image 1 and
//!   image 2 (`S1 = ΣI`, `S11 = ΣI²`) and, per disparity `d`, the one sum that depends on
//!   both (`S12 = ΣI1·I2`) are kept as running column sums over the window rows (one row
//!   in, one row out) and turned into window sums by a prefix scan along the row: the cost
//!   per pixel and disparity does not depend on the window.
//! - For 8-bit images every sum is an exact integer. The zero-mean numerator
//!   `n·S12 - S1·S2 = n²·cov` fits in `i32` for windows up to 19x19 (|n²·cov| <= 361² ·
//!   127.5² < 2³¹), so it is computed exactly with wrapping arithmetic; only the final
//!   normalisation is done in `f32`.
//! - Rows are copied into zero-padded buffers whose width is a multiple of 16, so the
//!   column updates and the scans run on whole vectors for every disparity.
//! - A band of rows holds its column sums and one row of scores for all disparities
//!   (`2 · D · width` words), never a cost volume. Bands run in parallel with rayon.
//! - For one output row, the score of each (pixel, disparity) feeds in the same pass the
//!   forward winner-take-all (image-1 pixel `x`) and the reverse one (image-2 pixel
//!   `x - d`): the reverse matching costs no extra correlation.
//! - The inner loops are plain slices the compiler vectorises (the prefix scan has
//!   explicit AVX2 and AVX-512 versions); they are compiled three times (AVX-512,
//!   AVX2+FMA, baseline) and the best one the CPU supports is chosen at run time
//!   (`VAP_VISION_SIMD=avx2|baseline` caps it). The three builds agree bit for bit.

use rayon::prelude::*;

use crate::image::{FloatMap, GrayImage};
use crate::params::{Criterion, Disparity, MatchParams};

const LANES: usize = 16;

/// The pair copied into zero-padded rows, shared by all bands.
struct Ctx<'a> {
    p: &'a MatchParams,
    w: usize,
    h: usize,
    r: usize,
    /// Padded row width (a multiple of `LANES`, at least `w`).
    wp: usize,
    /// Image 1, `h` rows of `wp` bytes (zeros after `w`).
    lpad: Vec<u8>,
    /// Image 2, `h` rows of `rlen` bytes; pixel `x` at `off + x`, zeros around.
    rpad: Vec<u8>,
    rlen: usize,
    off: usize,
}

impl Ctx<'_> {
    #[inline(always)]
    fn lrow(&self, y: usize) -> &[u8] {
        &self.lpad[y * self.wp..(y + 1) * self.wp]
    }
    /// Image-2 row `y` shifted by `d`: element `x` is image-2 pixel `x - d` (0 outside).
    #[inline(always)]
    fn rrow(&self, y: usize, d: i64) -> &[u8] {
        let start = y * self.rlen + (self.off as i64 - d) as usize;
        &self.rpad[start..start + self.wp]
    }
}

/// Matches a validated, same-size, horizontal pair.
pub(crate) fn match_horizontal(left: &GrayImage, right: &GrayImage, p: &MatchParams) -> Disparity {
    match_horizontal_at(left, right, p, simd_level())
}

/// The same with a given kernel build (tests compare the builds).
fn match_horizontal_at(left: &GrayImage, right: &GrayImage, p: &MatchParams, level: SimdLevel) -> Disparity {
    let (w, h) = (left.width, left.height);
    let r = p.window / 2;
    let wp = w.div_ceil(LANES) * LANES;
    let off = p.max_disparity.max(0) as usize;
    let rlen = off + wp + (-(p.min_disparity.min(0) as i64)) as usize + LANES;
    let mut lpad = vec![0u8; h * wp];
    let mut rpad = vec![0u8; h * rlen];
    for y in 0..h {
        lpad[y * wp..y * wp + w].copy_from_slice(left.row(y));
        rpad[y * rlen + off..y * rlen + off + w].copy_from_slice(right.row(y));
    }
    let ctx = Ctx { p, w, h, r, wp, lpad, rpad, rlen, off };
    let mut disparity = FloatMap::filled(w, h, f32::NAN);
    let mut score = FloatMap::filled(w, h, f32::NAN);
    let threads = if p.threads == 0 { rayon::current_num_threads() } else { p.threads };
    // Bands: a few per thread smooth out the scheduling; each band restarts its column
    // sums (w-1 extra rows).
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
        // VAP_VISION_SIMD=avx2 or =baseline caps the level (to compare or to debug).
        let cap = std::env::var("VAP_VISION_SIMD").unwrap_or_default();
        if cap == "baseline" {
            return SimdLevel::Baseline;
        }
        if cap != "avx2"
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

fn process_band_dispatch(level: SimdLevel, ctx: &Ctx<'_>, y0: usize, y1: usize, disp: &mut [f32], score: &mut [f32]) {
    match level {
        SimdLevel::Baseline => process_band::<BASE>(ctx, y0, y1, disp, score),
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
    process_band::<AVX2>(ctx, y0, y1, d, s)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512dq,avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
unsafe fn process_band_avx512(ctx: &Ctx<'_>, y0: usize, y1: usize, d: &mut [f32], s: &mut [f32]) {
    process_band::<AVX512>(ctx, y0, y1, d, s)
}

/// `col[i] += a_new[i]·b_new[i] - a_old[i]·b_old[i]` (products of 8-bit values fit `u16`).
#[inline(always)]
fn update_columns(col: &mut [i32], an: &[u8], bn: &[u8], ao: &[u8], bo: &[u8]) {
    let n = col.len();
    let (an, bn, ao, bo) = (&an[..n], &bn[..n], &ao[..n], &bo[..n]);
    for i in 0..n {
        let pn = (an[i] as u16 * bn[i] as u16) as i32;
        let po = (ao[i] as u16 * bo[i] as u16) as i32;
        col[i] = col[i].wrapping_add(pn - po);
    }
}

/// `col[i] += a[i]·b[i]`.
#[inline(always)]
fn add_columns(col: &mut [i32], a: &[u8], b: &[u8]) {
    let n = col.len();
    let (a, b) = (&a[..n], &b[..n]);
    for i in 0..n {
        col[i] = col[i].wrapping_add((a[i] as u16 * b[i] as u16) as i32);
    }
}

/// Column sums of `I` and `I²` of one image: `c1[i] += an[i] - ao[i]`, same for squares.
#[inline(always)]
fn update_moments(c1: &mut [i32], c11: &mut [i32], an: &[u8], ao: &[u8]) {
    let n = c1.len();
    let (c11, an, ao) = (&mut c11[..n], &an[..n], &ao[..n]);
    for i in 0..n {
        let (a, o) = (an[i] as i32, ao[i] as i32);
        c1[i] += a - o;
        c11[i] += a * a - o * o;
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

/// The window statistics of one image row, for centres `r..w-r`.
struct RowStats {
    /// Column sums of `I` and `I²` over the window rows (padded width).
    c1: Vec<i32>,
    c11: Vec<i32>,
    /// `S1` at each centre.
    s1: Vec<i32>,
    /// C1: `S11`; C3: `n·S11 - S1²` (else unused).
    energy: Vec<i32>,
    /// `1/sqrt(S11)` (C1, C2) or `1/sqrt(n·S11 - S1²)` (C3, C4); NaN where zero.
    norm: Vec<f32>,
    /// `n·S11 - S1²` (n² times the variance), for the minimum-texture rejection.
    spread: Vec<i32>,
    p1: Vec<i32>,
    p11: Vec<i32>,
}

impl RowStats {
    fn new(wp: usize, w: usize) -> Self {
        Self {
            c1: vec![0; wp],
            c11: vec![0; wp],
            s1: vec![0; w],
            energy: vec![0; w],
            norm: vec![f32::NAN; w],
            spread: vec![0; w],
            p1: vec![0; wp + 1],
            p11: vec![0; wp + 1],
        }
    }

    /// From the column sums, the window statistics of the current row.
    #[inline(always)]
    fn compute<const SIMD: u8>(&mut self, w: usize, r: usize, c: Criterion) {
        scan::<SIMD>(&self.c1, &mut self.p1);
        scan::<SIMD>(&self.c11, &mut self.p11);
        let n = ((2 * r + 1) * (2 * r + 1)) as i32;
        let m = w - 2 * r;
        let win = 2 * r + 1;
        let zero_mean = c.zero_mean();
        let (lo1, hi1) = (&self.p1[..m], &self.p1[win..win + m]);
        let (lo11, hi11) = (&self.p11[..m], &self.p11[win..win + m]);
        let s1 = &mut self.s1[r..r + m];
        let energy = &mut self.energy[r..r + m];
        let norm = &mut self.norm[r..r + m];
        let spread = &mut self.spread[r..r + m];
        for i in 0..m {
            let a = hi1[i].wrapping_sub(lo1[i]);
            let b = hi11[i].wrapping_sub(lo11[i]);
            s1[i] = a;
            // n²·variance < 2³¹: exact in wrapping i32 arithmetic.
            let v = n.wrapping_mul(b).wrapping_sub(a.wrapping_mul(a));
            let e = if zero_mean { v } else { b };
            energy[i] = e;
            spread[i] = v;
            // Exact integers below 2^31: one f32 rounding, then a correctly rounded sqrt.
            norm[i] = if e > 0 { 1.0 / (e as f32).sqrt() } else { f32::NAN };
        }
    }
}

/// Which build of the kernels: baseline, AVX2 or AVX-512.
const BASE: u8 = 0;
const AVX2: u8 = 1;
const AVX512: u8 = 2;

/// Prefix sums with the best instruction set of this build.
#[inline(always)]
fn scan<const SIMD: u8>(v: &[i32], out: &mut [i32]) {
    #[cfg(target_arch = "x86_64")]
    {
        if SIMD == AVX512 {
            // SAFETY: `SIMD == AVX512` only in the AVX-512 build of `process_band`, which
            // runs only on CPUs with AVX-512F (checked by `simd_level`).
            unsafe { prefix_sums_avx512(v, out) };
            return;
        }
        if SIMD == AVX2 {
            // SAFETY: `SIMD == AVX2` only in the AVX2 build of `process_band`, which runs
            // only on CPUs that have AVX2.
            unsafe { prefix_sums_avx2(v, out) };
            return;
        }
    }
    prefix_sums(v, out);
}

/// Prefix sums 16 lanes at a time: four lane shifts (`valignd` with zeros) and adds, then
/// the running carry (one add per block on the dependency chain).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn prefix_sums_avx512(v: &[i32], out: &mut [i32]) {
    use std::arch::x86_64::*;
    let n = v.len();
    assert!(out.len() > n);
    out[0] = 0;
    let zero = _mm512_setzero_si512();
    let last = _mm512_set1_epi32(15);
    let mut carry = zero;
    let mut i = 0;
    while i + 16 <= n {
        // SAFETY: i + 16 <= n = v.len() and i + 17 <= out.len(): both accesses are in bounds.
        unsafe {
            let mut x = _mm512_loadu_si512(v.as_ptr().add(i) as *const _);
            x = _mm512_add_epi32(x, _mm512_alignr_epi32::<15>(x, zero));
            x = _mm512_add_epi32(x, _mm512_alignr_epi32::<14>(x, zero));
            x = _mm512_add_epi32(x, _mm512_alignr_epi32::<12>(x, zero));
            x = _mm512_add_epi32(x, _mm512_alignr_epi32::<8>(x, zero));
            let total = _mm512_permutexvar_epi32(last, x);
            _mm512_storeu_si512(out.as_mut_ptr().add(i + 1) as *mut _, _mm512_add_epi32(x, carry));
            carry = _mm512_add_epi32(carry, total);
        }
        i += 16;
    }
    let mut acc = out[i];
    while i < n {
        acc = acc.wrapping_add(v[i]);
        out[i + 1] = acc;
        i += 1;
    }
}

/// The per-pixel inputs of a score, aligned with the centres of one disparity.
struct ScoreIn<'a> {
    /// `S1` of image 1 and image 2 (C3, C4).
    a: &'a [i32],
    b: &'a [i32],
    /// Energy of image 1 and image 2 (C1, C3).
    ea: &'a [i32],
    eb: &'a [i32],
    /// Normalising factors of image 1 and image 2.
    nl: &'a [f32],
    nr: &'a [f32],
}

const C1: u8 = 1;
const C2: u8 = 2;
const C3: u8 = 3;
const C4: u8 = 4;

/// The forward winner-take-all state of the centres of one disparity: best score, its
/// disparity index, and the scores of the two neighbouring disparities (for the parabola).
struct Fwd<'a> {
    best: &'a mut [f32],
    k: &'a mut [i32],
    sm: &'a mut [f32],
    sp: &'a mut [f32],
}

/// For `i` in `0..m`: `s12 = hi[i] - lo[i]` (the window sum), `g` = the score of
/// criterion `C` (negated for C1/C3 so that larger is better), stored in `sc[i]`; kept if
/// better in the forward winner-take-all (with `prev[i]`, the score at `k - 1`, as its left
/// neighbour; `g` becomes the right neighbour of a winner at `k - 1`) and in the reverse one.
/// Runs on whole blocks of `LANES`; a tail block overlaps the full ones, which is
/// harmless because every step is idempotent (a score is stored again, a winner that is
/// already kept is not better than itself, a neighbour is set to the same value).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn fused<const C: u8>(
    lo: &[i32],
    hi: &[i32],
    inp: &ScoreIn<'_>,
    n: i32,
    prev: &[f32],
    sc: &mut [f32],
    fwd: &mut Fwd<'_>,
    rev: (&mut [f32], &mut [i32]),
    k: i32,
) {
    let m = sc.len();
    let (rb, rk) = rev;
    // The slices go in as separate arguments: `&mut` arguments tell the compiler they do
    // not alias, which a struct of slices would not (and it would add run-time checks).
    let Fwd { best: fb, k: fk, sm, sp } = fwd;
    if m < LANES {
        fused_block::<C>(lo, hi, inp, n, prev, sc, fb, fk, sm, sp, rb, rk, k, 0, m);
        return;
    }
    // The overlapping tail block goes first, so that its stores have long retired when the
    // full blocks load the same elements again (no store-to-load forwarding stall).
    if !m.is_multiple_of(LANES) {
        fused_block::<C>(lo, hi, inp, n, prev, sc, fb, fk, sm, sp, rb, rk, k, m - LANES, LANES);
    }
    let mut s = 0;
    while s + LANES <= m {
        fused_block::<C>(lo, hi, inp, n, prev, sc, fb, fk, sm, sp, rb, rk, k, s, LANES);
        s += LANES;
    }
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn fused_block<const C: u8>(
    lo: &[i32],
    hi: &[i32],
    inp: &ScoreIn<'_>,
    n: i32,
    prev: &[f32],
    sc: &mut [f32],
    fb: &mut [f32],
    fk: &mut [i32],
    fsm: &mut [f32],
    fsp: &mut [f32],
    rb: &mut [f32],
    rk: &mut [i32],
    k: i32,
    s: usize,
    len: usize,
) {
    let e = s + len;
    let (lo, hi, sc, prev) = (&lo[s..e], &hi[s..e], &mut sc[s..e], &prev[s..e]);
    let (fb, fk) = (&mut fb[s..e], &mut fk[s..e]);
    let (fsm, fsp) = (&mut fsm[s..e], &mut fsp[s..e]);
    let (rb, rk) = (&mut rb[s..e], &mut rk[s..e]);
    let (nl, nr) = (&inp.nl[s..e], &inp.nr[s..e]);
    let (a, b) = if C == C3 || C == C4 { (&inp.a[s..e], &inp.b[s..e]) } else { (lo, lo) };
    let (ea, eb) = if C == C1 || C == C3 { (&inp.ea[s..e], &inp.eb[s..e]) } else { (lo, lo) };
    let nan = f32::NAN.to_bits();
    for i in 0..len {
        let s12 = hi[i].wrapping_sub(lo[i]);
        let g = match C {
            C1 => -(ea[i].wrapping_add(eb[i]).wrapping_sub(s12.wrapping_mul(2)) as f32) * nl[i] * nr[i],
            C2 => s12 as f32 * nl[i] * nr[i],
            C3 => {
                let num = n.wrapping_mul(s12).wrapping_sub(a[i].wrapping_mul(b[i]));
                -(ea[i] as f32 + eb[i] as f32 - 2.0 * num as f32) * nl[i] * nr[i]
            }
            _ => {
                let num = n.wrapping_mul(s12).wrapping_sub(a[i].wrapping_mul(b[i]));
                num as f32 * nl[i] * nr[i]
            }
        };
        let gb = g.to_bits();
        sc[i] = g;
        // Right neighbour of a winner at k - 1.
        let mw = -((fk[i] == k - 1) as i32) as u32;
        let sp_old = (gb & mw) | (fsp[i].to_bits() & !mw);
        let mf = -((g > fb[i]) as i32);
        let mfu = mf as u32;
        fk[i] = (k & mf) | (fk[i] & !mf);
        fb[i] = f32::from_bits((gb & mfu) | (fb[i].to_bits() & !mfu));
        fsm[i] = f32::from_bits((prev[i].to_bits() & mfu) | (fsm[i].to_bits() & !mfu));
        fsp[i] = f32::from_bits((nan & mfu) | (sp_old & !mfu));
        let mr = -((g > rb[i]) as i32);
        rk[i] = (k & mr) | (rk[i] & !mr);
        rb[i] = f32::from_bits((gb & mr as u32) | (rb[i].to_bits() & !mr as u32));
    }
}

#[inline(always)]
fn process_band<const SIMD: u8>(ctx: &Ctx<'_>, y0: usize, y1: usize, disp_out: &mut [f32], score_out: &mut [f32]) {
    let (p, r, w, h, wp) = (ctx.p, ctx.r, ctx.w, ctx.h, ctx.wp);
    let wi = w as i64;
    let ri = r as i64;
    let c = p.criterion;
    let n = ((2 * r + 1) * (2 * r + 1)) as i32;
    let win = 2 * r + 1;
    let dmin = p.min_disparity as i64;
    let nd = p.disparity_count();
    // Rows whose windows fit.
    let ya = y0.max(r);
    let yb = y1.min(h.saturating_sub(r));
    if ya >= yb {
        return;
    }
    // Per disparity k (d = dmin + k): the centres [xa, xb) whose two windows fit.
    let ranges: Vec<(usize, usize)> = (0..nd)
        .map(|k| {
            let d = dmin + k as i64;
            let xa = (ri + d).max(ri);
            let xb = (wi - ri + d).min(wi - ri).max(xa);
            (xa as usize, xb as usize)
        })
        .collect();
    let mut col = vec![0i32; nd * wp];
    // Score rows: all disparities only for the uniqueness rejection; otherwise a ring of
    // two (the previous disparity's row is the left neighbour of a new winner).
    let full = p.uniqueness.is_some();
    let srows = if full { nd } else { 2 };
    let mut scores = vec![f32::NAN; srows * w];
    let nan_row = vec![f32::NAN; w];
    let mut fsm = vec![f32::NAN; w];
    let mut fsp = vec![f32::NAN; w];
    let mut prefix = vec![0i32; wp + 1];
    let mut best = vec![f32::NEG_INFINITY; w];
    let mut bestk = vec![0i32; w];
    let mut rbest = vec![f32::NEG_INFINITY; w];
    let mut rbestk = vec![0i32; w];
    let mut ls = RowStats::new(wp, w);
    let mut rs = RowStats::new(wp, w);
    let zeros = vec![0u8; wp];
    // Column sums for the first output row's window.
    for yy in ya - r..=ya + r {
        update_moments(&mut ls.c1, &mut ls.c11, ctx.lrow(yy), &zeros);
        update_moments(&mut rs.c1, &mut rs.c11, ctx.rrow(yy, 0), &zeros);
        for k in 0..nd {
            add_columns(&mut col[k * wp..(k + 1) * wp], ctx.lrow(yy), ctx.rrow(yy, dmin + k as i64));
        }
    }
    let (tolerance, min_texture, uniqueness, subpixel) = (p.tolerance, p.min_texture, p.uniqueness, p.subpixel);
    let sign = if c.maximised() { 1.0f32 } else { -1.0 };
    // Integer disparities agree within `tolerance` iff they differ by at most its floor.
    let tol_k = tolerance.map_or(i32::MAX, |t| t.floor().min(1e9) as i32);
    for y in ya..yb {
        if y > ya {
            let (yn, yo) = (y + r, y - r - 1);
            update_moments(&mut ls.c1, &mut ls.c11, ctx.lrow(yn), ctx.lrow(yo));
            update_moments(&mut rs.c1, &mut rs.c11, ctx.rrow(yn, 0), ctx.rrow(yo, 0));
            for k in 0..nd {
                let d = dmin + k as i64;
                update_columns(
                    &mut col[k * wp..(k + 1) * wp],
                    ctx.lrow(yn),
                    ctx.rrow(yn, d),
                    ctx.lrow(yo),
                    ctx.rrow(yo, d),
                );
            }
        }
        ls.compute::<SIMD>(w, r, c);
        rs.compute::<SIMD>(w, r, c);
        best.fill(f32::NEG_INFINITY);
        bestk.fill(-2);
        rbest.fill(f32::NEG_INFINITY);
        let (ln, rn, l1, r1, le, re) = (&ls.norm, &rs.norm, &ls.s1, &rs.s1, &ls.energy, &rs.energy);
        for (k, &(xa, xb)) in ranges.iter().enumerate() {
            if xa >= xb {
                continue;
            }
            let d = dmin + k as i64;
            let m = xb - xa;
            scan::<SIMD>(&col[k * wp..(k + 1) * wp], &mut prefix);
            // Window sum at centre x: prefix[x + r + 1] - prefix[x - r].
            let (lo, hi) = (&prefix[xa - r..xa - r + m], &prefix[xa - r + win..xa - r + win + m]);
            let xra = (xa as i64 - d) as usize;
            let row_k = if full { k } else { k % 2 };
            let (prev, cur): (&[f32], &mut [f32]) = if k == 0 {
                (&nan_row, &mut scores[row_k * w..(row_k + 1) * w])
            } else if full {
                let (before, after) = scores.split_at_mut(k * w);
                (&before[(k - 1) * w..], &mut after[..w])
            } else {
                let (r0, r1) = scores.split_at_mut(w);
                if row_k == 0 { (&*r1, r0) } else { (&*r0, r1) }
            };
            if !full {
                // The ring row still holds the scores of disparity k - 2 (or, for the first
                // two, of the previous image row): clear what this range does not overwrite.
                if k < 2 {
                    cur[..xa].fill(f32::NAN);
                    cur[xb..].fill(f32::NAN);
                } else {
                    let (pa, pb) = ranges[k - 2];
                    for v in &mut cur[pa..xa.clamp(pa, pb)] {
                        *v = f32::NAN;
                    }
                    for v in &mut cur[xb.clamp(pa, pb)..pb] {
                        *v = f32::NAN;
                    }
                }
            }
            let prev = &prev[xa..xb];
            let sc = &mut cur[xa..xb];
            let inp = ScoreIn {
                a: &l1[xa..xb],
                b: &r1[xra..xra + m],
                ea: &le[xa..xb],
                eb: &re[xra..xra + m],
                nl: &ln[xa..xb],
                nr: &rn[xra..xra + m],
            };
            let kk = k as i32;
            // One pass: the window sum S12, the score, and both winner-take-alls (image-1
            // pixel x forward, image-2 pixel x - d reverse) from the same score.
            let mut fwd =
                Fwd { best: &mut best[xa..xb], k: &mut bestk[xa..xb], sm: &mut fsm[xa..xb], sp: &mut fsp[xa..xb] };
            let rev = (&mut rbest[xra..xra + m], &mut rbestk[xra..xra + m]);
            match c {
                Criterion::C1Nssd => fused::<C1>(lo, hi, &inp, n, prev, sc, &mut fwd, rev, kk),
                Criterion::C2Ncc => fused::<C2>(lo, hi, &inp, n, prev, sc, &mut fwd, rev, kk),
                Criterion::C3Znssd => fused::<C3>(lo, hi, &inp, n, prev, sc, &mut fwd, rev, kk),
                Criterion::C4Zncc => fused::<C4>(lo, hi, &inp, n, prev, sc, &mut fwd, rev, kk),
            }
        }
        // Per-pixel decisions, branch-free so that the unpredictable validation outcome
        // costs no mispredictions: validation on integer disparities (|k - k_rev| <=
        // floor(tolerance)), then the parabola through the winner and its neighbours.
        let out_row = (y - y0) * w;
        let disp_row = &mut disp_out[out_row..out_row + w];
        let score_row = &mut score_out[out_row..out_row + w];
        let dmin32 = dmin as i32;
        let rbk = &rbestk[..w];
        let (bs, bk, sms, sps) = (&best[..w], &bestk[..w], &fsm[..w], &fsp[..w]);
        for x in r..w - r {
            let g = bs[x];
            let has = g > f32::NEG_INFINITY;
            let k = bk[x];
            let xr = ((x as i32 - dmin32 - k).max(0) as usize).min(w - 1);
            let ok = has & ((k - rbk[xr]).abs() <= tol_k);
            let (sm, sp) = (sms[x], sps[x]);
            let den = sm - 2.0 * g + sp;
            let o = (sm - sp) / (2.0 * den);
            // sm is NaN at k = 0 and sp at the last disparity: no parabola there.
            let off = if subpixel && den != 0.0 && o.is_finite() { o.clamp(-0.5, 0.5) } else { 0.0 };
            score_row[x] = if has { sign * g } else { f32::NAN };
            disp_row[x] = if ok { (dmin32 + k) as f32 + off } else { f32::NAN };
        }
        // The optional rejections, only when asked for.
        if min_texture.is_some() || uniqueness.is_some() {
            for x in r..w - r {
                if !disp_row[x].is_finite() {
                    continue;
                }
                let g = best[x];
                let k = bestk[x] as usize;
                let mut reject = false;
                if let Some(t) = min_texture {
                    let thr = t as f64 * n as f64;
                    reject |= (ls.spread[x] as f64) < thr * thr;
                }
                if let Some(u) = uniqueness {
                    let cost = |g: f32| if c.maximised() { 1.0 - g } else { -g };
                    let limit = cost(g) * (1.0 + u);
                    reject |= (0..nd).filter(|&kk| kk + 1 < k || kk > k + 1).any(|kk| {
                        let s = scores[kk * w + x];
                        s.is_finite() && cost(s) < limit
                    });
                }
                if reject {
                    disp_row[x] = f32::NAN;
                }
            }
        }
        // Scores of a disparity at pixels its range does not reach stay NaN: only the
        // ranges are ever written.
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::textured_pair;

    /// Every kernel build this CPU can run gives bit-identical results.
    #[test]
    fn simd_builds_agree_bit_for_bit() {
        let mut levels = vec![SimdLevel::Baseline];
        #[cfg(target_arch = "x86_64")]
        {
            if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
                levels.push(SimdLevel::Avx2);
            }
            if simd_level() == SimdLevel::Avx512 {
                levels.push(SimdLevel::Avx512);
            }
        }
        let (l, r) = textured_pair(83, 61, 14, 21);
        for c in Criterion::ALL {
            for w in [3, 9] {
                let p =
                    MatchParams { criterion: c, window: w, max_disparity: 13, threads: 1, ..MatchParams::default() };
                let base = match_horizontal_at(&l, &r, &p, SimdLevel::Baseline);
                for &lv in &levels[1..] {
                    let other = match_horizontal_at(&l, &r, &p, lv);
                    let bits = |m: &FloatMap| m.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                    assert_eq!(bits(&base.disparity), bits(&other.disparity), "{c} w{w} {lv:?}");
                    assert_eq!(bits(&base.score), bits(&other.score), "{c} w{w} {lv:?}");
                }
            }
        }
        eprintln!("compared builds: {levels:?}");
    }
}
