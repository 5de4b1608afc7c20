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
//! - A band of rows holds its column sums, their prefix scans and one row of scores for
//!   all disparities (`3 · D · width` words), never a cost volume. Bands run in parallel
//!   with rayon.
//! - Forward winner-take-all: blocks of 16 image-1 pixels go through all disparities with
//!   their state (best score, its disparity, the scores of its two neighbours for the
//!   parabola) in vector registers; each score is stored once in the row of scores.
//!   Reverse winner-take-all: blocks of 16 image-2 pixels read the same stored scores
//!   (image-1 pixel `x + d` at disparity `d`), so the reverse matching costs no second
//!   correlation.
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

const C1: u8 = 1;
const C2: u8 = 2;
const C3: u8 = 3;
const C4: u8 = 4;

/// Image-1 statistics of the current row (indexed by `x`) and image-2 statistics in
/// padded rows (indexed by `pad + x`, NaN norms outside the image).
struct RowIn<'a> {
    a: &'a [i32],
    ea: &'a [i32],
    nl: &'a [f32],
    b: &'a [i32],
    eb: &'a [i32],
    nr: &'a [f32],
    pad: usize,
}

/// The score of criterion `C` from the window sums (negated for C1/C3 so that larger is
/// better); NaN when a normalising factor is NaN (flat window, or outside the image).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn score<const C: u8>(n: i32, s12: i32, a: i32, b: i32, ea: i32, eb: i32, nl: f32, nr: f32) -> f32 {
    match C {
        C1 => -(ea.wrapping_add(eb).wrapping_sub(s12.wrapping_mul(2)) as f32) * nl * nr,
        C2 => s12 as f32 * nl * nr,
        C3 => {
            let num = n.wrapping_mul(s12).wrapping_sub(a.wrapping_mul(b));
            -(ea as f32 + eb as f32 - 2.0 * num as f32) * nl * nr
        }
        _ => {
            let num = n.wrapping_mul(s12).wrapping_sub(a.wrapping_mul(b));
            num as f32 * nl * nr
        }
    }
}

/// Forward winner-take-all of the image-1 pixels `x0..x0+len` over every disparity, the
/// state (best score, its index, its two neighbours' scores) held in registers; every
/// score is also stored in `gbuf` (row `k`, column `pad + x`) for the reverse pass.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn forward_block<const C: u8, const L: usize>(
    prefix: &[i32],
    wp1: usize,
    x0: usize,
    r: usize,
    n: i32,
    nd: usize,
    dmin: i64,
    inp: &RowIn<'_>,
    gbuf: &mut [f32],
    gw: usize,
    out: (&mut [f32], &mut [i32], &mut [f32], &mut [f32]),
) {
    // Fixed-size arrays: the compiler keeps them in vector registers across disparities.
    let len = L;
    let mut fb = [f32::NEG_INFINITY; L];
    let mut fk = [-2i32; L];
    let mut fsm = [f32::NAN; L];
    let mut fsp = [f32::NAN; L];
    let mut prev = [f32::NAN; L];
    let (a, ea, nl) = (&inp.a[x0..x0 + len], &inp.ea[x0..x0 + len], &inp.nl[x0..x0 + len]);
    let pad = inp.pad;
    for k in 0..nd {
        let kk = k as i32;
        let d = dmin + k as i64;
        let pk = &prefix[k * wp1..(k + 1) * wp1];
        let lo = &pk[x0 - r..x0 - r + len];
        let hi = &pk[x0 + r + 1..x0 + r + 1 + len];
        let base = (x0 as i64 + pad as i64 - d) as usize;
        let (b, eb, nr) = (&inp.b[base..base + len], &inp.eb[base..base + len], &inp.nr[base..base + len]);
        let go = &mut gbuf[k * gw + pad + x0..k * gw + pad + x0 + len];
        for i in 0..len {
            let g = score::<C>(n, hi[i].wrapping_sub(lo[i]), a[i], b[i], ea[i], eb[i], nl[i], nr[i]);
            go[i] = g;
            // g is the right neighbour of a winner at k - 1.
            let was = fk[i] == kk - 1;
            let sp = if was { g } else { fsp[i] };
            let better = g > fb[i];
            fk[i] = if better { kk } else { fk[i] };
            fb[i] = if better { g } else { fb[i] };
            fsm[i] = if better { prev[i] } else { fsm[i] };
            fsp[i] = if better { f32::NAN } else { sp };
            prev[i] = g;
        }
    }
    let (ob, ok, om, op) = out;
    ob[x0..x0 + len].copy_from_slice(&fb);
    ok[x0..x0 + len].copy_from_slice(&fk);
    om[x0..x0 + len].copy_from_slice(&fsm);
    op[x0..x0 + len].copy_from_slice(&fsp);
}

/// Reverse winner-take-all of the image-2 pixels `x0..x0+len` from the stored scores
/// (image-1 pixel `x + d` at disparity `d`); writes the winning disparity index.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn reverse_block<const L: usize>(
    gbuf: &[f32],
    gw: usize,
    pad: usize,
    x0: usize,
    nd: usize,
    dmin: i64,
    out: &mut [i32],
) {
    let len = L;
    let mut rb = [f32::NEG_INFINITY; L];
    let mut rk = [0i32; L];
    for k in 0..nd {
        let kk = k as i32;
        let start = (k * gw) as i64 + pad as i64 + x0 as i64 + dmin + k as i64;
        let g = &gbuf[start as usize..start as usize + len];
        for i in 0..len {
            let better = g[i] > rb[i];
            rk[i] = if better { kk } else { rk[i] };
            rb[i] = if better { g[i] } else { rb[i] };
        }
    }
    out[x0..x0 + len].copy_from_slice(&rk);
}

/// [`forward_block`] with AVX-512 intrinsics for `B` blocks of 16 pixels at once (their
/// dependency chains interleave): the winner-take-all state lives in registers across all
/// disparities. Same operations in the same order as the generic code, so the results are
/// bit-identical (a test checks it).
#[cfg(target_arch = "x86_64")]
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx512f")]
fn forward_blocks_avx512<const C: u8, const B: usize>(
    prefix: &[i32],
    wp1: usize,
    x0s: [usize; B],
    r: usize,
    n: i32,
    nd: usize,
    dmin: i64,
    inp: &RowIn<'_>,
    gbuf: &mut [f32],
    gw: usize,
    out: (&mut [f32], &mut [i32], &mut [f32], &mut [f32]),
) {
    use std::arch::x86_64::*;
    const L: usize = 16;
    let pad = inp.pad;
    // SAFETY (all loads and stores below): every pointer comes from a slice of exactly
    // L = 16 elements taken with bounds-checked indexing just before.
    unsafe {
        let vn = _mm512_set1_epi32(n);
        let nan = _mm512_set1_ps(f32::NAN);
        let mut va = [_mm512_setzero_si512(); B];
        let mut vea = [_mm512_setzero_si512(); B];
        let mut vnl = [nan; B];
        for j in 0..B {
            let x0 = x0s[j];
            va[j] = _mm512_loadu_si512(inp.a[x0..x0 + L].as_ptr() as *const _);
            vea[j] = _mm512_loadu_si512(inp.ea[x0..x0 + L].as_ptr() as *const _);
            vnl[j] = _mm512_loadu_ps(inp.nl[x0..x0 + L].as_ptr());
        }
        let mut fb = [_mm512_set1_ps(f32::NEG_INFINITY); B];
        let mut fk = [_mm512_set1_epi32(-2); B];
        let mut fsm = [nan; B];
        let mut fsp = [nan; B];
        let mut prev = [nan; B];
        for k in 0..nd {
            let kk = k as i32;
            let d = dmin + k as i64;
            let pk = &prefix[k * wp1..(k + 1) * wp1];
            let vk = _mm512_set1_epi32(kk);
            let vkm = _mm512_set1_epi32(kk - 1);
            for j in 0..B {
                let x0 = x0s[j];
                let lo = &pk[x0 - r..x0 - r + L];
                let hi = &pk[x0 + r + 1..x0 + r + 1 + L];
                let base = (x0 as i64 + pad as i64 - d) as usize;
                let (b, eb, nr) = (&inp.b[base..base + L], &inp.eb[base..base + L], &inp.nr[base..base + L]);
                let s12 = _mm512_sub_epi32(
                    _mm512_loadu_si512(hi.as_ptr() as *const _),
                    _mm512_loadu_si512(lo.as_ptr() as *const _),
                );
                let vnr = _mm512_loadu_ps(nr.as_ptr());
                let g = match C {
                    C1 => {
                        let veb = _mm512_loadu_si512(eb.as_ptr() as *const _);
                        let ssd = _mm512_sub_epi32(_mm512_add_epi32(vea[j], veb), _mm512_slli_epi32::<1>(s12));
                        let neg = _mm512_castsi512_ps(_mm512_xor_si512(
                            _mm512_castps_si512(_mm512_cvtepi32_ps(ssd)),
                            _mm512_set1_epi32(i32::MIN),
                        ));
                        _mm512_mul_ps(_mm512_mul_ps(neg, vnl[j]), vnr)
                    }
                    C2 => _mm512_mul_ps(_mm512_mul_ps(_mm512_cvtepi32_ps(s12), vnl[j]), vnr),
                    C3 => {
                        let vb = _mm512_loadu_si512(b.as_ptr() as *const _);
                        let veb = _mm512_loadu_si512(eb.as_ptr() as *const _);
                        let num = _mm512_sub_epi32(_mm512_mullo_epi32(vn, s12), _mm512_mullo_epi32(va[j], vb));
                        let t = _mm512_sub_ps(
                            _mm512_add_ps(_mm512_cvtepi32_ps(vea[j]), _mm512_cvtepi32_ps(veb)),
                            _mm512_mul_ps(_mm512_set1_ps(2.0), _mm512_cvtepi32_ps(num)),
                        );
                        let neg =
                            _mm512_castsi512_ps(_mm512_xor_si512(_mm512_castps_si512(t), _mm512_set1_epi32(i32::MIN)));
                        _mm512_mul_ps(_mm512_mul_ps(neg, vnl[j]), vnr)
                    }
                    _ => {
                        let vb = _mm512_loadu_si512(b.as_ptr() as *const _);
                        let num = _mm512_sub_epi32(_mm512_mullo_epi32(vn, s12), _mm512_mullo_epi32(va[j], vb));
                        _mm512_mul_ps(_mm512_mul_ps(_mm512_cvtepi32_ps(num), vnl[j]), vnr)
                    }
                };
                let go = &mut gbuf[k * gw + pad + x0..k * gw + pad + x0 + L];
                _mm512_storeu_ps(go.as_mut_ptr(), g);
                let was = _mm512_cmpeq_epi32_mask(fk[j], vkm);
                let sp = _mm512_mask_mov_ps(fsp[j], was, g);
                let better = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(g, fb[j]);
                fk[j] = _mm512_mask_mov_epi32(fk[j], better, vk);
                fb[j] = _mm512_mask_mov_ps(fb[j], better, g);
                fsm[j] = _mm512_mask_mov_ps(fsm[j], better, prev[j]);
                fsp[j] = _mm512_mask_mov_ps(sp, better, nan);
                prev[j] = g;
            }
        }
        let (ob, ok, om, op) = out;
        for j in 0..B {
            let x0 = x0s[j];
            _mm512_storeu_ps(ob[x0..x0 + L].as_mut_ptr(), fb[j]);
            _mm512_storeu_si512(ok[x0..x0 + L].as_mut_ptr() as *mut _, fk[j]);
            _mm512_storeu_ps(om[x0..x0 + L].as_mut_ptr(), fsm[j]);
            _mm512_storeu_ps(op[x0..x0 + L].as_mut_ptr(), fsp[j]);
        }
    }
}

/// [`reverse_block`] for 16 image-2 pixels with AVX-512 intrinsics.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn reverse_block_avx512(gbuf: &[f32], gw: usize, pad: usize, x0: usize, nd: usize, dmin: i64, out: &mut [i32]) {
    use std::arch::x86_64::*;
    const L: usize = 16;
    // SAFETY: each pointer comes from a bounds-checked slice of exactly 16 elements.
    unsafe {
        let mut rb = _mm512_set1_ps(f32::NEG_INFINITY);
        let mut rk = _mm512_setzero_si512();
        for k in 0..nd {
            let start = ((k * gw) as i64 + pad as i64 + x0 as i64 + dmin + k as i64) as usize;
            let g = _mm512_loadu_ps(gbuf[start..start + L].as_ptr());
            let better = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(g, rb);
            rk = _mm512_mask_mov_epi32(rk, better, _mm512_set1_epi32(k as i32));
            rb = _mm512_mask_mov_ps(rb, better, g);
        }
        _mm512_storeu_si512(out[x0..x0 + L].as_mut_ptr() as *mut _, rk);
    }
}

/// Blocks `(x0, len)` covering `lo..hi`: an overlapping tail block first, then whole
/// blocks of `LANES` (the block functions are pure per pixel, so computing a pixel twice
/// gives the same result). A plain list, so that the heavy loop bodies stay in the
/// caller (closures would not be compiled with the caller's vector instructions).
fn block_list(lo: usize, hi: usize) -> Vec<(usize, usize)> {
    let m = hi.saturating_sub(lo);
    let mut v = Vec::with_capacity(m / LANES + 2);
    if m == 0 {
        return v;
    }
    if m < LANES {
        v.push((lo, m));
        return v;
    }
    if !m.is_multiple_of(LANES) {
        v.push((hi - LANES, LANES));
    }
    let mut x = lo;
    while x + LANES <= hi {
        v.push((x, LANES));
        x += LANES;
    }
    v
}

#[inline(always)]
fn process_band<const SIMD: u8>(ctx: &Ctx<'_>, y0: usize, y1: usize, disp_out: &mut [f32], score_out: &mut [f32]) {
    let (p, r, w, h, wp) = (ctx.p, ctx.r, ctx.w, ctx.h, ctx.wp);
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
    let mut col = vec![0i32; nd * wp];
    let wp1 = wp + 1;
    let mut prefix = vec![0i32; nd * wp1];
    // Scores of the row for every disparity, columns `pad + x` (NaN where not scored), and
    // image-2 statistics in padded rows, so that `x - d` never leaves a buffer.
    let pad = (dmin.unsigned_abs() as usize).max((dmin + nd as i64 - 1).unsigned_abs() as usize) + LANES;
    let gw = w + 2 * pad;
    let mut gbuf = vec![f32::NAN; nd * gw];
    let (mut r1p, mut rep, mut rnp) = (vec![0i32; gw], vec![0i32; gw], vec![f32::NAN; gw]);
    let mut fsm = vec![f32::NAN; w];
    let mut fsp = vec![f32::NAN; w];
    let mut best = vec![f32::NEG_INFINITY; w];
    let mut bestk = vec![0i32; w];
    let mut rbestk = vec![0i32; w];
    let block_list_row = block_list(r, w - r);
    let mut ls = RowStats::new(wp, w);
    let mut rs = RowStats::new(wp, w);
    let zeros = vec![0u8; wp];
    // Per disparity, the columns where both pixels exist: [max(d, 0), min(w + d, w)).
    // Outside them the column sums are never kept up to date; the scores that would use
    // them are NaN anyway (the image-2 norm is NaN where its window leaves the image).
    let cols: Vec<(usize, usize)> = (0..nd)
        .map(|k| {
            let d = dmin + k as i64;
            let ca = d.clamp(0, w as i64) as usize;
            let cb = (w as i64 + d).clamp(ca as i64, w as i64) as usize;
            (ca, cb)
        })
        .collect();
    // Column sums for the first output row's window.
    for yy in ya - r..=ya + r {
        update_moments(&mut ls.c1, &mut ls.c11, ctx.lrow(yy), &zeros);
        update_moments(&mut rs.c1, &mut rs.c11, ctx.rrow(yy, 0), &zeros);
        for (k, &(ca, cb)) in cols.iter().enumerate() {
            add_columns(
                &mut col[k * wp + ca..k * wp + cb],
                &ctx.lrow(yy)[ca..cb],
                &ctx.rrow(yy, dmin + k as i64)[ca..cb],
            );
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
            for (k, &(ca, cb)) in cols.iter().enumerate() {
                let d = dmin + k as i64;
                update_columns(
                    &mut col[k * wp + ca..k * wp + cb],
                    &ctx.lrow(yn)[ca..cb],
                    &ctx.rrow(yn, d)[ca..cb],
                    &ctx.lrow(yo)[ca..cb],
                    &ctx.rrow(yo, d)[ca..cb],
                );
            }
        }
        ls.compute::<SIMD>(w, r, c);
        rs.compute::<SIMD>(w, r, c);
        for (k, &(ca, cb)) in cols.iter().enumerate() {
            // The prefix starts at `ca`: window sums are differences, so the offset cancels.
            scan::<SIMD>(&col[k * wp + ca..k * wp + cb], &mut prefix[k * wp1 + ca..k * wp1 + cb + 1]);
        }
        r1p[pad..pad + w].copy_from_slice(&rs.s1);
        rep[pad..pad + w].copy_from_slice(&rs.energy);
        rnp[pad..pad + w].copy_from_slice(&rs.norm);
        let inp = RowIn { a: &ls.s1, ea: &ls.energy, nl: &ls.norm, b: &r1p, eb: &rep, nr: &rnp, pad };
        // Forward: image-1 pixels in blocks, all disparities per block. Scores are NaN
        // where the image-2 window leaves the image (its norm is NaN there).
        #[cfg(target_arch = "x86_64")]
        if SIMD == AVX512 && block_list_row.iter().all(|&(_, len)| len == LANES) {
            // Two blocks at a time: their dependency chains interleave.
            let mut i = 0;
            while i < block_list_row.len() {
                let out = (&mut best[..], &mut bestk[..], &mut fsm[..], &mut fsp[..]);
                let g = &mut gbuf[..];
                let xa = block_list_row[i].0;
                // SAFETY: `SIMD == AVX512` only in the AVX-512 build of `process_band`,
                // which runs only on CPUs with AVX-512F (checked by `simd_level`).
                unsafe {
                    if i + 1 < block_list_row.len() {
                        let xs = [xa, block_list_row[i + 1].0];
                        match c {
                            Criterion::C1Nssd => {
                                forward_blocks_avx512::<C1, 2>(&prefix, wp1, xs, r, n, nd, dmin, &inp, g, gw, out)
                            }
                            Criterion::C2Ncc => {
                                forward_blocks_avx512::<C2, 2>(&prefix, wp1, xs, r, n, nd, dmin, &inp, g, gw, out)
                            }
                            Criterion::C3Znssd => {
                                forward_blocks_avx512::<C3, 2>(&prefix, wp1, xs, r, n, nd, dmin, &inp, g, gw, out)
                            }
                            Criterion::C4Zncc => {
                                forward_blocks_avx512::<C4, 2>(&prefix, wp1, xs, r, n, nd, dmin, &inp, g, gw, out)
                            }
                        }
                    } else {
                        let xs = [xa];
                        match c {
                            Criterion::C1Nssd => {
                                forward_blocks_avx512::<C1, 1>(&prefix, wp1, xs, r, n, nd, dmin, &inp, g, gw, out)
                            }
                            Criterion::C2Ncc => {
                                forward_blocks_avx512::<C2, 1>(&prefix, wp1, xs, r, n, nd, dmin, &inp, g, gw, out)
                            }
                            Criterion::C3Znssd => {
                                forward_blocks_avx512::<C3, 1>(&prefix, wp1, xs, r, n, nd, dmin, &inp, g, gw, out)
                            }
                            Criterion::C4Zncc => {
                                forward_blocks_avx512::<C4, 1>(&prefix, wp1, xs, r, n, nd, dmin, &inp, g, gw, out)
                            }
                        }
                    }
                }
                i += 2;
            }
        }
        for &(x0, len) in &block_list_row {
            #[cfg(target_arch = "x86_64")]
            if SIMD == AVX512 && block_list_row.iter().all(|&(_, len)| len == LANES) {
                break;
            }
            let g = &mut gbuf[..];
            if len < LANES {
                // A narrow image: one pixel at a time.
                for x in x0..x0 + len {
                    let out = (&mut best[..], &mut bestk[..], &mut fsm[..], &mut fsp[..]);
                    let g = &mut *g;
                    match c {
                        Criterion::C1Nssd => forward_block::<C1, 1>(&prefix, wp1, x, r, n, nd, dmin, &inp, g, gw, out),
                        Criterion::C2Ncc => forward_block::<C2, 1>(&prefix, wp1, x, r, n, nd, dmin, &inp, g, gw, out),
                        Criterion::C3Znssd => forward_block::<C3, 1>(&prefix, wp1, x, r, n, nd, dmin, &inp, g, gw, out),
                        Criterion::C4Zncc => forward_block::<C4, 1>(&prefix, wp1, x, r, n, nd, dmin, &inp, g, gw, out),
                    }
                }
                continue;
            }
            let out = (&mut best[..], &mut bestk[..], &mut fsm[..], &mut fsp[..]);
            match c {
                Criterion::C1Nssd => forward_block::<C1, LANES>(&prefix, wp1, x0, r, n, nd, dmin, &inp, g, gw, out),
                Criterion::C2Ncc => forward_block::<C2, LANES>(&prefix, wp1, x0, r, n, nd, dmin, &inp, g, gw, out),
                Criterion::C3Znssd => forward_block::<C3, LANES>(&prefix, wp1, x0, r, n, nd, dmin, &inp, g, gw, out),
                Criterion::C4Zncc => forward_block::<C4, LANES>(&prefix, wp1, x0, r, n, nd, dmin, &inp, g, gw, out),
            }
        }
        // Reverse: image-2 pixels from the same scores.
        for &(x0, len) in &block_list_row {
            if len < LANES {
                for x in x0..x0 + len {
                    reverse_block::<1>(&gbuf, gw, pad, x, nd, dmin, &mut rbestk);
                }
            } else {
                #[cfg(target_arch = "x86_64")]
                if SIMD == AVX512 {
                    // SAFETY: as above, the AVX-512 build runs only on AVX-512F CPUs.
                    unsafe { reverse_block_avx512(&gbuf, gw, pad, x0, nd, dmin, &mut rbestk) };
                    continue;
                }
                reverse_block::<LANES>(&gbuf, gw, pad, x0, nd, dmin, &mut rbestk);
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
                        let s = gbuf[kk * gw + pad + x];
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

    /// Images narrower than one vector block take the pixel-at-a-time path: same result
    /// as the reference.
    #[test]
    fn narrow_images_match_the_reference() {
        let (l, r) = textured_pair(22, 40, 6, 4);
        for c in Criterion::ALL {
            let p = MatchParams { criterion: c, window: 9, max_disparity: 5, threads: 1, ..MatchParams::default() };
            let fast = match_horizontal(&l, &r, &p);
            let slow = crate::reference::match_pair_reference(&l, &r, &p).unwrap();
            let same = fast
                .disparity
                .data
                .iter()
                .zip(&slow.disparity.data)
                .filter(|(a, b)| (a.is_nan() && b.is_nan()) || (**a - **b).abs() < 1e-3)
                .count();
            assert!(same as f64 >= 0.995 * l.data.len() as f64, "{c}: {same} of {}", l.data.len());
            assert!(fast.disparity.count_finite() > 50, "{c}: too few matched");
        }
    }
}
