//! The fast matcher.
//!
//! Layout and arithmetic (see the crate docs for the contract):
//!
//! - **Lanes are disparities.** A vector holds 16 disparities of one image-1 pixel, so
//!   both running sums of a window are plain lane-wise additions: per column, the sum of
//!   `I1·I2` over the window rows (one row in, one row out), and along the row, the sum of
//!   the window's columns (one column in, one column out). The cost per pixel and
//!   disparity does not depend on the window and no prefix scan is needed. Lanes are
//!   ordered from the largest disparity down, so that lane `q` of pixel `x` compares with
//!   image-2 pixel `x - dmax + q`: every image-2 operand is one contiguous load.
//! - **Exact integers.** The new row's and the old row's grey levels are packed as 16-bit
//!   pairs, and one `vpdpwssd` (AVX-512 VNNI) adds `I1n·I2n - I1o·I2o` to a column sum.
//!   For the zero-mean criteria with windows up to 11x11, image 1 is pre-multiplied by
//!   `n = w²` (it still fits 16 bits), so the column sums hold `n·ΣI1·I2` and one more
//!   `vpdpwssd` gives the numerator `n·S12 - S1·S2 = n²·cov` exactly; larger windows use
//!   two 32-bit multiplies. All of it is exact (wrapping) integer arithmetic; only the
//!   normalisation is `f32`.
//! - **Winner keys.** Each score becomes one sortable 32-bit key: the score in fixed
//!   point (C2/C4, `|score| <= 1`, 2^30 per unit) or its IEEE bits made sortable (C1/C3),
//!   with the low `ceil(log2 D)` bits replaced by the disparity code (larger for smaller
//!   disparities). Winner-take-all is then a plain integer maximum that carries its
//!   disparity, and ties (scores equal to 2^-30·2^bits) go to the smaller disparity.
//!   The forward winner of a pixel is a maximum across its lanes; the reverse winner of
//!   an image-2 pixel runs along a diagonal, which a chain of registers shifted by one
//!   lane per pixel follows: the reverse matching costs two instructions per vector and
//!   reuses the forward scores.
//! - **Memory.** A band of rows keeps per column its running sums (`D · width` words),
//!   one row of scores (`D · width` floats, for the sub-pixel parabola and the optional
//!   rejections) and never a cost volume. Disparities are processed in chunks of 128
//!   (eight vectors in registers); bands run in parallel with rayon.
//! - **Builds.** The row kernel and the row decisions have an AVX-512 (F, BW, VL, DQ,
//!   VNNI) version and an AVX2 version with intrinsics (each 16-lane vector as two
//!   8-lane halves, `vpmaddwd` plus an add for `vpdpwssd`), and a portable version
//!   (baseline); the best one the CPU supports is chosen at run time
//!   (`VAP_VISION_SIMD=avx2|baseline` caps it). They perform the same operations and
//!   agree bit for bit (a test checks it).

// Lane loops index several arrays with one counter: the clearest form for the kernels.
#![allow(clippy::needless_range_loop)]

use rayon::prelude::*;

use crate::image::{FloatMap, GrayImage};
use crate::params::{Criterion, Disparity, MatchParams};

const LANES: usize = 16;
/// Vectors of disparities kept in registers at once (128 disparities).
const CHUNK: usize = 8;
/// Fixed-point scale of C2/C4 keys: `|score| <= 1` maps into `[-2^30, 2^30]`.
const KEY_SCALE: f32 = (1u32 << 30) as f32;
const INV_KEY_SCALE: f32 = 1.0 / KEY_SCALE;

/// One vector of 16 lanes, aligned for whole-vector loads.
#[derive(Clone, Copy, Debug, Default)]
#[repr(C, align(64))]
struct V16([i32; LANES]);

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
        if cap != "avx2" && cpu_lacks(SimdLevel::Avx512).is_empty() {
            return SimdLevel::Avx512;
        }
        if cpu_lacks(SimdLevel::Avx2).is_empty() {
            return SimdLevel::Avx2;
        }
    }
    SimdLevel::Baseline
}

/// The CPU features a kernel build needs that this CPU does not have (empty: it runs).
fn cpu_lacks(level: SimdLevel) -> Vec<&'static str> {
    let needs: Vec<(&'static str, bool)> = match level {
        SimdLevel::Baseline => Vec::new(),
        #[cfg(target_arch = "x86_64")]
        SimdLevel::Avx2 => vec![("avx2", is_x86_feature_detected!("avx2")), ("fma", is_x86_feature_detected!("fma"))],
        #[cfg(target_arch = "x86_64")]
        SimdLevel::Avx512 => vec![
            ("avx512f", is_x86_feature_detected!("avx512f")),
            ("avx512bw", is_x86_feature_detected!("avx512bw")),
            ("avx512vl", is_x86_feature_detected!("avx512vl")),
            ("avx512dq", is_x86_feature_detected!("avx512dq")),
            ("avx512vnni", is_x86_feature_detected!("avx512vnni")),
        ],
    };
    needs.into_iter().filter(|&(_, has)| !has).map(|(name, _)| name).collect()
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

/// How the score is formed from the sums (a const parameter of the kernels).
const K_C1: u8 = 1;
const K_C2: u8 = 2;
/// C3 / C4 with the numerator from 16-bit pairs (windows up to 11x11).
const K_C3P: u8 = 3;
const K_C4P: u8 = 4;
/// C3 / C4 with 32-bit multiplies (windows 13x13 and up).
const K_C3W: u8 = 5;
const K_C4W: u8 = 6;

/// Everything about one match that does not change from row to row.
struct Geo {
    w: usize,
    h: usize,
    r: usize,
    /// Window side `2r + 1`.
    win: usize,
    n: i32,
    dmin: i64,
    dmax: i64,
    nd: usize,
    /// Vectors of disparities, `ceil(nd / 16)`.
    nv: usize,
    kind: u8,
    /// Multiplier of image 1 in the column sums (`n` for packed zero-mean, else 1).
    s1_scale: i32,
    /// Mask of the disparity-code bits of a key.
    low: i32,
    /// Offset of image-2 pixel 0 in the padded image-2 rows.
    b2: usize,
    /// Length of the padded image-2 rows.
    len2: usize,
    /// Per vector: the disparity code of each lane (`low - k`).
    codes: Vec<V16>,
    /// Per vector: the lanes that are real disparities (the last one may be padding).
    valid: Vec<u16>,
    criterion: Criterion,
}

impl Geo {
    fn new(w: usize, h: usize, p: &MatchParams) -> Self {
        let r = p.window / 2;
        let win = 2 * r + 1;
        let n = (win * win) as i32;
        let dmin = p.min_disparity as i64;
        let dmax = p.max_disparity as i64;
        let nd = p.disparity_count();
        let nv = nd.div_ceil(LANES);
        let c = p.criterion;
        let packed = n <= 128;
        let kind = match c {
            Criterion::C1Nssd => K_C1,
            Criterion::C2Ncc => K_C2,
            Criterion::C3Znssd if packed => K_C3P,
            Criterion::C3Znssd => K_C3W,
            Criterion::C4Zncc if packed => K_C4P,
            Criterion::C4Zncc => K_C4W,
        };
        let s1_scale = if c.zero_mean() && packed { n } else { 1 };
        let bits = usize::BITS - (nd.max(2) - 1).leading_zeros();
        let low = ((1u32 << bits) - 1) as i32;
        let b2 = dmax.max(0) as usize;
        let len2 = b2 + w + dmin.unsigned_abs() as usize + dmax.unsigned_abs() as usize + LANES * nv + 2 * LANES;
        let mut codes = vec![V16::default(); nv];
        let mut valid = vec![0u16; nv];
        for (v, (cv, m)) in codes.iter_mut().zip(valid.iter_mut()).enumerate() {
            for j in 0..LANES {
                let q = v * LANES + j;
                if q < nd {
                    let k = (nd - 1 - q) as i32;
                    cv.0[j] = low - k;
                    *m |= 1 << j;
                }
            }
        }
        Self { w, h, r, win, n, dmin, dmax, nd, nv, kind, s1_scale, low, b2, len2, codes, valid, criterion: c }
    }

    /// Index in the padded image-2 rows of lane 0 of vector `v` for image-1 pixel or column
    /// `x` (image-2 pixel `x - dmax + 16 v`).
    #[inline(always)]
    fn off2(&self, v: usize) -> usize {
        (self.b2 as i64 - self.dmax + (LANES * v) as i64) as usize
    }
}

/// The pair, shared by all bands.
struct Pair<'a> {
    left: &'a GrayImage,
    right: &'a GrayImage,
}

/// Per-row operands of the kernels. Image-1 arrays are indexed by `x`; image-2 arrays by
/// `b2 + x2` (zero, or NaN norms, outside the image).
struct RowData {
    /// Image 1: `(s·I1[y+r][x], -s·I1[y-r-1][x])` as 16-bit pairs.
    lp: Vec<i32>,
    /// Image 1: `-S1` as a 16-bit pair with zero (packed) or `S1` (wide); C1: unused.
    s1: Vec<i32>,
    /// Image 1: C1 `S11`, C3 `n·S11 - S1²`.
    e1: Vec<i32>,
    /// Image 1: the norm times the key scale (C2/C4) or minus the norm (C1/C3).
    nls: Vec<f32>,
    /// Image 1: `n·S11 - S1²` for the minimum-texture rejection.
    spread: Vec<i32>,
    /// Image 2: `(I2[y+r][x2], I2[y-r-1][x2])` as 16-bit pairs.
    r2p: Vec<i32>,
    /// Image 2: `S2`.
    s2: Vec<i32>,
    /// Image 2: energies as `e1`.
    e2: Vec<i32>,
    /// Image 2: the norm, NaN where the window leaves the image or is flat.
    n2: Vec<f32>,
    /// Column sums of `I` and `I²` of both images over the window rows.
    m1: Vec<i32>,
    m11: Vec<i32>,
    m2: Vec<i32>,
    m22: Vec<i32>,
    /// Prefix sums along the row (scratch).
    p1: Vec<i32>,
    p11: Vec<i32>,
    p2: Vec<i32>,
    p22: Vec<i32>,
    /// A row of zeros (the row leaving the window before there is one).
    zero: Vec<u8>,
}

impl RowData {
    fn new(g: &Geo) -> Self {
        let (w, l2) = (g.w, g.len2);
        Self {
            lp: vec![0; w],
            s1: vec![0; w],
            e1: vec![0; w],
            nls: vec![f32::NAN; w],
            spread: vec![0; w],
            r2p: vec![0; l2],
            s2: vec![0; l2],
            e2: vec![0; l2],
            n2: vec![f32::NAN; l2],
            m1: vec![0; w],
            m11: vec![0; w],
            m2: vec![0; w],
            m22: vec![0; w],
            p1: vec![0; w + 1],
            p11: vec![0; w + 1],
            p2: vec![0; w + 1],
            p22: vec![0; w + 1],
            zero: vec![0; w],
        }
    }

    /// Row `yn` enters the window, row `yo` (if any) leaves it: the packed pairs and the
    /// column moments.
    #[inline(always)]
    fn load_rows(&mut self, g: &Geo, pair: &Pair<'_>, yn: usize, yo: Option<usize>) {
        let w = g.w;
        let s = g.s1_scale;
        let (ln, rn) = (&pair.left.row(yn)[..w], &pair.right.row(yn)[..w]);
        let (lo, ro) = match yo {
            Some(y) => (&pair.left.row(y)[..w], &pair.right.row(y)[..w]),
            None => (&self.zero[..w], &self.zero[..w]),
        };
        let (lp, m1, m11) = (&mut self.lp[..w], &mut self.m1[..w], &mut self.m11[..w]);
        for x in 0..w {
            let (a, ao) = (ln[x] as i32, lo[x] as i32);
            lp[x] = pack(s * a, -s * ao);
            m1[x] += a - ao;
            m11[x] += a * a - ao * ao;
        }
        let (r2p, m2, m22) = (&mut self.r2p[g.b2..g.b2 + w], &mut self.m2[..w], &mut self.m22[..w]);
        for x in 0..w {
            let (b, bo) = (rn[x] as i32, ro[x] as i32);
            r2p[x] = pack(b, bo);
            m2[x] += b - bo;
            m22[x] += b * b - bo * bo;
        }
    }

    /// The window statistics of the current output row, from the column moments.
    #[inline(always)]
    fn stats(&mut self, g: &Geo, level: SimdLevel) {
        let (w, r, win, n) = (g.w, g.r, g.win, g.n);
        let m = w - 2 * r;
        let zero_mean = g.criterion.zero_mean();
        let packed = matches!(g.kind, K_C3P | K_C4P);
        let key_scale = if g.criterion.maximised() { KEY_SCALE } else { -1.0 };
        let (m1, m11, m2, m22) = (&self.m1[..w], &self.m11[..w], &self.m2[..w], &self.m22[..w]);
        let (p1, p11, p2, p22) =
            (&mut self.p1[..w + 1], &mut self.p11[..w + 1], &mut self.p2[..w + 1], &mut self.p22[..w + 1]);
        #[cfg(target_arch = "x86_64")]
        let vector = level == SimdLevel::Avx512;
        #[cfg(not(target_arch = "x86_64"))]
        let vector = false;
        let _ = level;
        if vector {
            #[cfg(target_arch = "x86_64")]
            for (v, out) in [(m1, &mut *p1), (m11, &mut *p11), (m2, &mut *p2), (m22, &mut *p22)] {
                // SAFETY: only in the AVX-512 build (`level` is Avx512 only on such CPUs).
                unsafe { prefix_sums_avx512(v, out) };
            }
        } else {
            // The four prefix sums along the row in one pass (four independent chains).
            let (mut a1, mut a11, mut a2, mut a22) = (0i32, 0i32, 0i32, 0i32);
            for i in 0..w {
                p1[i] = a1;
                p11[i] = a11;
                p2[i] = a2;
                p22[i] = a22;
                a1 = a1.wrapping_add(m1[i]);
                a11 = a11.wrapping_add(m11[i]);
                a2 = a2.wrapping_add(m2[i]);
                a22 = a22.wrapping_add(m22[i]);
            }
            (p1[w], p11[w], p2[w], p22[w]) = (a1, a11, a2, a22);
        }
        let (s1, e1, sp, nls) =
            (&mut self.s1[r..r + m], &mut self.e1[r..r + m], &mut self.spread[r..r + m], &mut self.nls[r..r + m]);
        for i in 0..m {
            let a = p1[i + win].wrapping_sub(p1[i]);
            let b = p11[i + win].wrapping_sub(p11[i]);
            // n²·variance < 2³¹: exact in wrapping i32 arithmetic.
            let v = n.wrapping_mul(b).wrapping_sub(a.wrapping_mul(a));
            let e = if zero_mean { v } else { b };
            s1[i] = if packed { pack(-a, 0) } else { a };
            e1[i] = e;
            sp[i] = v;
            nls[i] = norm(e) * key_scale;
        }
        let j = g.b2 + r;
        let (s2, e2, n2) = (&mut self.s2[j..j + m], &mut self.e2[j..j + m], &mut self.n2[j..j + m]);
        for i in 0..m {
            let a = p2[i + win].wrapping_sub(p2[i]);
            let b = p22[i + win].wrapping_sub(p22[i]);
            let v = n.wrapping_mul(b).wrapping_sub(a.wrapping_mul(a));
            let e = if zero_mean { v } else { b };
            s2[i] = a;
            e2[i] = e;
            n2[i] = norm(e);
        }
    }
}

/// Prefix sums `out[0] = 0`, `out[i + 1] = out[i] + v[i]` (wrapping), 16 lanes at a time:
/// four lane shifts (`valignd` with zeros) and adds, then the running carry (one add per
/// block on the dependency chain). The same integers as the scalar loop.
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

/// `1/sqrt(e)` of an exact integer below 2^31 (one rounding to `f32`, then a correctly
/// rounded square root and division); NaN when `e <= 0` (a flat window).
#[inline(always)]
fn norm(e: i32) -> f32 {
    let v = 1.0 / (e as f32).sqrt();
    if e > 0 { v } else { f32::NAN }
}

/// Two 16-bit values in one 32-bit word (low, high), as `vpdpwssd` reads them.
#[inline(always)]
fn pack(lo: i32, hi: i32) -> i32 {
    ((lo as u32 & 0xFFFF) | ((hi as u32) << 16)) as i32
}

/// `acc + lo(a)·lo(b) + hi(a)·hi(b)` with signed 16-bit halves, wrapping: `vpdpwssd`.
#[inline(always)]
fn dpwssd(acc: i32, a: i32, b: i32) -> i32 {
    let (a0, a1) = (a as i16 as i32, (a >> 16) as i16 as i32);
    let (b0, b1) = (b as i16 as i32, (b >> 16) as i16 as i32);
    acc.wrapping_add(a0 * b0).wrapping_add(a1 * b1)
}

/// The key of a score before the disparity code goes in: fixed point (C2/C4; NaN gives
/// `i32::MIN`, as `vcvtps2dq` does) or the IEEE bits made sortable (C1/C3; NaN gives
/// `i32::MIN`).
#[inline(always)]
fn raw_key<const K: u8>(g: f32) -> i32 {
    if g.is_nan() {
        return i32::MIN;
    }
    if matches!(K, K_C2 | K_C4P | K_C4W) {
        // |g| <= 2^30 (1 + a few ulp): no overflow; rounding to nearest even like vcvtps2dq.
        g.round_ties_even() as i32
    } else {
        let b = g.to_bits() as i32;
        b ^ ((b >> 31) & 0x7FFF_FFFF)
    }
}

/// True when a key (or the best of several) came from a scored candidate.
#[inline(always)]
fn scored(key: i32, low: i32) -> bool {
    (key & !low) != i32::MIN
}

/// The criterion's value from a stored (scaled, sign-flipped) score.
#[inline(always)]
fn value_of(g: f32, c: Criterion) -> f32 {
    if c.maximised() { g * INV_KEY_SCALE } else { -g }
}

/// Per-band output buffers of one row.
struct RowOut {
    /// Best forward key per image-1 pixel.
    fkey: Vec<i32>,
    /// Best reverse key per image-2 pixel, indexed `b2 + x2`.
    rkey: Vec<i32>,
    /// Scores of the row: pixel `x`, lane `q` at `x · 16 nv + q` (16 spare at the end).
    gbuf: Vec<f32>,
}

/// Where one chunk's kernel writes: its best forward key per image-1 pixel, its best
/// reverse key per image-2 pixel (`b2 + x2`) and its lanes of the row of scores.
struct ChunkOut<'a> {
    fkey: &'a mut [i32],
    rkey: &'a mut [i32],
    gbuf: &'a mut [f32],
}

/// The portable row kernel for vectors `v0..v0 + nvc`: column update and, when `score`,
/// scores, keys, forward and reverse winners. Same operations as the AVX-512 kernel.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn chunk_row_portable<const K: u8>(
    g: &Geo,
    v0: usize,
    nvc: usize,
    rd: &RowData,
    col: &mut [V16],
    out: &mut ChunkOut<'_>,
    score: bool,
) {
    let (w, r, win) = (g.w, g.r, g.win);
    let stride = LANES * g.nv;
    let mut h = [V16::default(); CHUNK];
    let mut rb = [V16([i32::MIN; LANES]); CHUNK];
    let off = g.off2(v0);
    let notlow = !g.low;
    let last_x = if score { w - r } else { 0 };
    for t in 0..w {
        let a = rd.lp[t];
        for v in 0..nvc {
            let b = &rd.r2p[t + off + LANES * v..t + off + LANES * v + LANES];
            let ci = (t + win) * nvc + v;
            let oi = t * nvc + v;
            let (old, c) = {
                let old = col[oi];
                let c = &mut col[ci].0;
                for j in 0..LANES {
                    c[j] = dpwssd(c[j], a, b[j]);
                }
                (old, *c)
            };
            for j in 0..LANES {
                h[v].0[j] = h[v].0[j].wrapping_add(c[j].wrapping_sub(old.0[j]));
            }
        }
        if !score || t + 1 < win {
            continue;
        }
        let x = t - r;
        let (sa, ea, nl) = (rd.s1[x], rd.e1[x], rd.nls[x]);
        let mut f = i32::MIN;
        for v in 0..nvc {
            let i2 = x + off + LANES * v;
            let (s2, e2, n2) = (&rd.s2[i2..i2 + LANES], &rd.e2[i2..i2 + LANES], &rd.n2[i2..i2 + LANES]);
            let gv = &mut out.gbuf[x * stride + LANES * (v0 + v)..x * stride + LANES * (v0 + v) + LANES];
            let (codes, valid) = (&g.codes[v0 + v].0, g.valid[v0 + v]);
            for j in 0..LANES {
                let hv = h[v].0[j];
                let s = match K {
                    K_C1 => (ea.wrapping_add(e2[j]).wrapping_sub(hv.wrapping_shl(1)) as f32 * n2[j]) * nl,
                    K_C2 => (hv as f32 * n2[j]) * nl,
                    K_C3P | K_C3W => {
                        let num = if K == K_C3P {
                            dpwssd(hv, sa, s2[j])
                        } else {
                            g.n.wrapping_mul(hv).wrapping_sub(sa.wrapping_mul(s2[j]))
                        };
                        ((ea as f32 + e2[j] as f32 - 2.0 * num as f32) * n2[j]) * nl
                    }
                    K_C4P => (dpwssd(hv, sa, s2[j]) as f32 * n2[j]) * nl,
                    _ => (g.n.wrapping_mul(hv).wrapping_sub(sa.wrapping_mul(s2[j])) as f32 * n2[j]) * nl,
                };
                gv[j] = s;
                let key = if valid >> j & 1 == 1 { (raw_key::<K>(s) & notlow) | codes[j] } else { i32::MIN };
                f = f.max(key);
                rb[v].0[j] = rb[v].0[j].max(key);
            }
        }
        out.fkey[x] = f;
        reverse_emit_shift(&mut rb, nvc, &mut out.rkey[x + off]);
        if x + 1 == last_x {
            // Flush the reverse chain: the image-2 pixels still in it.
            for xf in last_x..last_x + LANES * nvc - 1 {
                reverse_emit_shift(&mut rb, nvc, &mut out.rkey[xf + off]);
            }
        }
    }
}

/// Lane 0 of the chain is complete (its image-2 pixel has seen every disparity of the
/// chunk): write it to `slot`, then shift the chain down by one lane.
#[inline(always)]
fn reverse_emit_shift(rb: &mut [V16; CHUNK], nvc: usize, slot: &mut i32) {
    *slot = rb[0].0[0];
    for v in 0..nvc {
        let next = if v + 1 < nvc { rb[v + 1].0[0] } else { i32::MIN };
        rb[v].0.copy_within(1.., 0);
        rb[v].0[LANES - 1] = next;
    }
}

/// The bounds within which the vector row kernels ([`chunk_row_avx512`],
/// [`chunk_row_avx2_simd`]) read and write for `nv` vectors from `v0`: what makes their
/// unchecked accesses sound, asserted once per row.
#[cfg(target_arch = "x86_64")]
fn assert_kernel_bounds(g: &Geo, v0: usize, nv: usize, rd: &RowData, col: &[V16], out: &ChunkOut<'_>) {
    let (w, r, win) = (g.w, g.r, g.win);
    let stride = LANES * g.nv;
    assert!(col.len() >= (w + win) * nv);
    assert!(rd.lp.len() >= w && rd.s1.len() >= w && rd.e1.len() >= w && rd.nls.len() >= w);
    let end2 = w + g.off2(v0) + LANES * nv;
    assert!(rd.r2p.len() >= end2 && rd.s2.len() >= end2 && rd.e2.len() >= end2 && rd.n2.len() >= end2);
    assert!(out.rkey.len() >= end2 + LANES * nv && out.fkey.len() >= w);
    assert!(out.gbuf.len() >= w * stride && LANES * (v0 + nv) <= stride);
    assert!(g.codes.len() >= v0 + nv && g.valid.len() >= v0 + nv && w > 2 * r);
}

/// The AVX-512 row kernel for `NV` vectors starting at `v0`: see [`chunk_row_portable`].
#[cfg(target_arch = "x86_64")]
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512dq,avx512vnni")]
fn chunk_row_avx512<const NV: usize, const K: u8>(
    g: &Geo,
    v0: usize,
    rd: &RowData,
    col: &mut [V16],
    out: &mut ChunkOut<'_>,
) {
    use std::arch::x86_64::*;
    let (w, r, win) = (g.w, g.r, g.win);
    let stride = LANES * g.nv;
    let off = g.off2(v0);
    // Every access below stays within these bounds (checked once here).
    assert_kernel_bounds(g, v0, NV, rd, col, out);
    // SAFETY: the CPU has these AVX-512 subsets (the caller checked `simd_level`), and every
    // pointer below is within the buffers by the assertions above.
    unsafe {
        let minv = _mm512_set1_epi32(i32::MIN);
        let notlow = _mm512_set1_epi32(!g.low);
        let vn = _mm512_set1_epi32(g.n);
        let two = _mm512_set1_ps(2.0);
        let mut codes = [minv; NV];
        let mut valid = [0u16; NV];
        for v in 0..NV {
            codes[v] = _mm512_load_si512(g.codes.as_ptr().add(v0 + v) as *const _);
            valid[v] = g.valid[v0 + v];
        }
        let colp = col.as_mut_ptr() as *mut __m512i;
        let (r2p, s2p, e2p, n2p) = (rd.r2p.as_ptr(), rd.s2.as_ptr(), rd.e2.as_ptr(), rd.n2.as_ptr());
        let rk = out.rkey.as_mut_ptr();
        let mut h = [_mm512_setzero_si512(); NV];
        let mut rb = [minv; NV];
        let mut fbuf = [minv; 16];
        let mut keeps = [notlow; NV];
        for v in 0..NV {
            keeps[v] = _mm512_maskz_mov_epi32(valid[v], notlow);
            codes[v] = _mm512_mask_mov_epi32(minv, valid[v], codes[v]);
        }
        for t in 0..w {
            let a = _mm512_set1_epi32(*rd.lp.get_unchecked(t));
            for v in 0..NV {
                let p = colp.add((t + win) * NV + v);
                let b = _mm512_loadu_si512(r2p.add(t + off + LANES * v) as *const _);
                let c = _mm512_dpwssd_epi32(_mm512_load_si512(p as *const _), a, b);
                _mm512_store_si512(p as *mut _, c);
                let old = _mm512_load_si512(colp.add(t * NV + v) as *const _);
                h[v] = _mm512_add_epi32(h[v], _mm512_sub_epi32(c, old));
            }
            if t + 1 < win {
                continue;
            }
            let x = t - r;
            let sa = _mm512_set1_epi32(*rd.s1.get_unchecked(x));
            let ea = _mm512_set1_epi32(*rd.e1.get_unchecked(x));
            let nl = _mm512_set1_ps(*rd.nls.get_unchecked(x));
            let mut f = minv;
            for v in 0..NV {
                let i2 = x + off + LANES * v;
                let n2 = _mm512_loadu_ps(n2p.add(i2));
                let s = match K {
                    K_C1 => {
                        let e2 = _mm512_loadu_si512(e2p.add(i2) as *const _);
                        let ssd = _mm512_sub_epi32(_mm512_add_epi32(ea, e2), _mm512_slli_epi32::<1>(h[v]));
                        _mm512_mul_ps(_mm512_mul_ps(_mm512_cvtepi32_ps(ssd), n2), nl)
                    }
                    K_C2 => _mm512_mul_ps(_mm512_mul_ps(_mm512_cvtepi32_ps(h[v]), n2), nl),
                    K_C3P | K_C3W => {
                        let s2 = _mm512_loadu_si512(s2p.add(i2) as *const _);
                        let num = if K == K_C3P {
                            _mm512_dpwssd_epi32(h[v], sa, s2)
                        } else {
                            _mm512_sub_epi32(_mm512_mullo_epi32(vn, h[v]), _mm512_mullo_epi32(sa, s2))
                        };
                        let e2 = _mm512_loadu_si512(e2p.add(i2) as *const _);
                        let t = _mm512_sub_ps(
                            _mm512_add_ps(_mm512_cvtepi32_ps(ea), _mm512_cvtepi32_ps(e2)),
                            _mm512_mul_ps(two, _mm512_cvtepi32_ps(num)),
                        );
                        _mm512_mul_ps(_mm512_mul_ps(t, n2), nl)
                    }
                    K_C4P => {
                        let s2 = _mm512_loadu_si512(s2p.add(i2) as *const _);
                        let num = _mm512_dpwssd_epi32(h[v], sa, s2);
                        _mm512_mul_ps(_mm512_mul_ps(_mm512_cvtepi32_ps(num), n2), nl)
                    }
                    _ => {
                        let s2 = _mm512_loadu_si512(s2p.add(i2) as *const _);
                        let num = _mm512_sub_epi32(_mm512_mullo_epi32(vn, h[v]), _mm512_mullo_epi32(sa, s2));
                        _mm512_mul_ps(_mm512_mul_ps(_mm512_cvtepi32_ps(num), n2), nl)
                    }
                };
                _mm512_storeu_ps(out.gbuf.as_mut_ptr().add(x * stride + LANES * (v0 + v)), s);
                let raw = if matches!(K, K_C2 | K_C4P | K_C4W) {
                    _mm512_cvtps_epi32(s)
                } else {
                    let b = _mm512_castps_si512(s);
                    let sortable = _mm512_xor_si512(
                        b,
                        _mm512_and_si512(_mm512_srai_epi32::<31>(b), _mm512_set1_epi32(0x7FFF_FFFF)),
                    );
                    _mm512_mask_mov_epi32(sortable, _mm512_cmp_ps_mask::<_CMP_UNORD_Q>(s, s), minv)
                };
                // (raw & keep) | code: one ternary-logic instruction (A&B | C = 0xEA); on
                // padding lanes keep = 0 and code = MIN.
                let key = _mm512_ternarylogic_epi32::<0xEA>(raw, keeps[v], codes[v]);
                f = _mm512_max_epi32(f, key);
                rb[v] = _mm512_max_epi32(rb[v], key);
            }
            // The forward best of 16 pixels at once: one transposed reduction (the slot
            // order makes output lane j pixel j).
            let j = (x - r) & 15;
            fbuf[((j & 3) << 2) | (j >> 2)] = f;
            if j == 15 {
                _mm512_storeu_si512(out.fkey.as_mut_ptr().add(x - 15) as *mut _, reduce16_max(&fbuf));
            }
            // Reverse: lane 0 of the chain is complete; write it, then shift by one lane.
            _mm512_mask_storeu_epi32(rk.add(x + off), 1, rb[0]);
            for v in 0..NV {
                let next = if v + 1 < NV { rb[v + 1] } else { minv };
                rb[v] = _mm512_alignr_epi32::<1>(next, rb[v]);
            }
        }
        // The pixels after the last whole group of 16.
        let m = w - 2 * r;
        for x in r + m / 16 * 16..w - r {
            let j = (x - r) & 15;
            *out.fkey.get_unchecked_mut(x) = _mm512_reduce_max_epi32(fbuf[((j & 3) << 2) | (j >> 2)]);
        }
        // Flush the reverse chain: the image-2 pixels still in it.
        for xf in w - r..w - r + LANES * NV - 1 {
            _mm512_mask_storeu_epi32(rk.add(xf + off), 1, rb[0]);
            for v in 0..NV {
                let next = if v + 1 < NV { rb[v + 1] } else { minv };
                rb[v] = _mm512_alignr_epi32::<1>(next, rb[v]);
            }
        }
    }
}

/// The AVX2 row kernel for `NV` vectors starting at `v0`: the operations of
/// [`chunk_row_portable`] and [`chunk_row_avx512`], each 16-lane vector held as two
/// 8-lane halves (lanes 0-7, 8-15). `vpmaddwd` and an add stand for `vpdpwssd` (the same
/// wrapping integers); the reverse chain moves down one lane across the halves with a
/// cross-lane permute and a byte align per half; the forward best of a pixel is a
/// horizontal maximum of 8 lanes. Without `SCORE` only the column sums are updated (the
/// rows before a band's first output row).
#[cfg(target_arch = "x86_64")]
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
fn chunk_row_avx2_simd<const NV: usize, const K: u8, const SCORE: bool>(
    g: &Geo,
    v0: usize,
    rd: &RowData,
    col: &mut [V16],
    out: &mut ChunkOut<'_>,
) {
    use std::arch::x86_64::*;
    let (w, r, win) = (g.w, g.r, g.win);
    let stride = LANES * g.nv;
    let off = g.off2(v0);
    // Every access below stays within these bounds (checked once here).
    assert_kernel_bounds(g, v0, NV, rd, col, out);
    // SAFETY: the CPU has AVX2 (the caller checked `simd_level`); `V16` is 64-byte aligned,
    // so each of its halves is 32-byte aligned for the aligned loads and stores; every
    // pointer below is within the buffers by the assertions above.
    unsafe {
        let minv = _mm256_set1_epi32(i32::MIN);
        let notlow = _mm256_set1_epi32(!g.low);
        let vn = _mm256_set1_epi32(g.n);
        let two = _mm256_set1_ps(2.0);
        let lane_bit = _mm256_setr_epi32(1, 2, 4, 8, 16, 32, 64, 128);
        // Per half: the disparity codes and what a key keeps of its raw score (padding
        // lanes: code MIN, keep nothing, so their key is MIN).
        let mut codes = [[minv; 2]; NV];
        let mut keeps = [[notlow; 2]; NV];
        for v in 0..NV {
            for half in 0..2 {
                let bits = _mm256_set1_epi32(i32::from((g.valid[v0 + v] >> (8 * half)) as u8));
                let m = _mm256_cmpeq_epi32(_mm256_and_si256(bits, lane_bit), lane_bit);
                let c = _mm256_load_si256(g.codes[v0 + v].0.as_ptr().add(8 * half) as *const __m256i);
                codes[v][half] = _mm256_blendv_epi8(minv, c, m);
                keeps[v][half] = _mm256_and_si256(notlow, m);
            }
        }
        let colp = col.as_mut_ptr() as *mut __m256i;
        let (r2p, s2p, e2p, n2p) = (rd.r2p.as_ptr(), rd.s2.as_ptr(), rd.e2.as_ptr(), rd.n2.as_ptr());
        let rk = out.rkey.as_mut_ptr();
        let gb = out.gbuf.as_mut_ptr();
        let mut h = [[_mm256_setzero_si256(); 2]; NV];
        let mut rb = [[minv; 2]; NV];
        for t in 0..w {
            let a = _mm256_set1_epi32(*rd.lp.get_unchecked(t));
            for v in 0..NV {
                for half in 0..2 {
                    let p = colp.add(((t + win) * NV + v) * 2 + half);
                    let b = _mm256_loadu_si256(r2p.add(t + off + LANES * v + 8 * half) as *const __m256i);
                    let c = _mm256_add_epi32(_mm256_load_si256(p), _mm256_madd_epi16(a, b));
                    _mm256_store_si256(p, c);
                    if SCORE {
                        let old = _mm256_load_si256(colp.add((t * NV + v) * 2 + half));
                        h[v][half] = _mm256_add_epi32(h[v][half], _mm256_sub_epi32(c, old));
                    }
                }
            }
            if !SCORE || t + 1 < win {
                continue;
            }
            let x = t - r;
            let sa = _mm256_set1_epi32(*rd.s1.get_unchecked(x));
            let ea = _mm256_set1_epi32(*rd.e1.get_unchecked(x));
            let nl = _mm256_set1_ps(*rd.nls.get_unchecked(x));
            let mut f = minv;
            for v in 0..NV {
                for half in 0..2 {
                    let i2 = x + off + LANES * v + 8 * half;
                    let hv = h[v][half];
                    let n2 = _mm256_loadu_ps(n2p.add(i2));
                    let s = match K {
                        K_C1 => {
                            let e2 = _mm256_loadu_si256(e2p.add(i2) as *const __m256i);
                            let ssd = _mm256_sub_epi32(_mm256_add_epi32(ea, e2), _mm256_slli_epi32::<1>(hv));
                            _mm256_mul_ps(_mm256_mul_ps(_mm256_cvtepi32_ps(ssd), n2), nl)
                        }
                        K_C2 => _mm256_mul_ps(_mm256_mul_ps(_mm256_cvtepi32_ps(hv), n2), nl),
                        K_C3P | K_C3W => {
                            let s2 = _mm256_loadu_si256(s2p.add(i2) as *const __m256i);
                            let num = if K == K_C3P {
                                _mm256_add_epi32(hv, _mm256_madd_epi16(sa, s2))
                            } else {
                                _mm256_sub_epi32(_mm256_mullo_epi32(vn, hv), _mm256_mullo_epi32(sa, s2))
                            };
                            let e2 = _mm256_loadu_si256(e2p.add(i2) as *const __m256i);
                            let t = _mm256_sub_ps(
                                _mm256_add_ps(_mm256_cvtepi32_ps(ea), _mm256_cvtepi32_ps(e2)),
                                _mm256_mul_ps(two, _mm256_cvtepi32_ps(num)),
                            );
                            _mm256_mul_ps(_mm256_mul_ps(t, n2), nl)
                        }
                        K_C4P => {
                            let s2 = _mm256_loadu_si256(s2p.add(i2) as *const __m256i);
                            let num = _mm256_add_epi32(hv, _mm256_madd_epi16(sa, s2));
                            _mm256_mul_ps(_mm256_mul_ps(_mm256_cvtepi32_ps(num), n2), nl)
                        }
                        _ => {
                            let s2 = _mm256_loadu_si256(s2p.add(i2) as *const __m256i);
                            let num = _mm256_sub_epi32(_mm256_mullo_epi32(vn, hv), _mm256_mullo_epi32(sa, s2));
                            _mm256_mul_ps(_mm256_mul_ps(_mm256_cvtepi32_ps(num), n2), nl)
                        }
                    };
                    _mm256_storeu_ps(gb.add(x * stride + LANES * (v0 + v) + 8 * half), s);
                    let raw = if matches!(K, K_C2 | K_C4P | K_C4W) {
                        // Out of range and NaN give i32::MIN, as `raw_key` does.
                        _mm256_cvtps_epi32(s)
                    } else {
                        let b = _mm256_castps_si256(s);
                        let sortable = _mm256_xor_si256(
                            b,
                            _mm256_and_si256(_mm256_srai_epi32::<31>(b), _mm256_set1_epi32(0x7FFF_FFFF)),
                        );
                        let nan = _mm256_castps_si256(_mm256_cmp_ps::<_CMP_UNORD_Q>(s, s));
                        _mm256_blendv_epi8(sortable, minv, nan)
                    };
                    let key = _mm256_or_si256(_mm256_and_si256(raw, keeps[v][half]), codes[v][half]);
                    f = _mm256_max_epi32(f, key);
                    rb[v][half] = _mm256_max_epi32(rb[v][half], key);
                }
            }
            // The forward best: the maximum of the 8 lanes.
            let m = _mm_max_epi32(_mm256_castsi256_si128(f), _mm256_extracti128_si256::<1>(f));
            let m = _mm_max_epi32(m, _mm_shuffle_epi32::<0b01_00_11_10>(m));
            let m = _mm_max_epi32(m, _mm_shuffle_epi32::<0b10_11_00_01>(m));
            *out.fkey.get_unchecked_mut(x) = _mm_cvtsi128_si32(m);
            // Reverse: lane 0 of the chain is complete; write it, then shift by one lane.
            *rk.add(x + off) = _mm256_cvtsi256_si32(rb[0][0]);
            avx2_shift_chain(&mut rb, minv);
        }
        if SCORE {
            // Flush the reverse chain: the image-2 pixels still in it.
            for xf in w - r..w - r + LANES * NV - 1 {
                *rk.add(xf + off) = _mm256_cvtsi256_si32(rb[0][0]);
                avx2_shift_chain(&mut rb, minv);
            }
        }
    }
}

/// The reverse chain of [`chunk_row_avx2_simd`] moved down by one lane: lane 0 leaves,
/// each half takes the next half's lane 0 as its lane 7, the last takes `fill`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn avx2_shift_chain<const NV: usize>(rb: &mut [[std::arch::x86_64::__m256i; 2]; NV], fill: std::arch::x86_64::__m256i) {
    use std::arch::x86_64::*;
    // [x1..x7, y0]: the high 128 bits of x and the low of y side by side, then a byte
    // align by one lane within each 128-bit lane.
    let shift = |x: __m256i, y: __m256i| _mm256_alignr_epi8::<4>(_mm256_permute2x128_si256::<0x21>(x, y), x);
    for v in 0..NV {
        let next = if v + 1 < NV { rb[v + 1][0] } else { fill };
        rb[v][0] = shift(rb[v][0], rb[v][1]);
        rb[v][1] = shift(rb[v][1], next);
    }
}

/// Lane `i` of the result is the maximum of the 16 lanes of `v[slot(i)]`, where
/// `slot(i) = (i % 4) * 4 + i / 4`: a transposed reduction in 46 instructions instead of
/// 16 horizontal ones.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
fn reduce16_max(v: &[std::arch::x86_64::__m512i; 16]) -> std::arch::x86_64::__m512i {
    use std::arch::x86_64::*;
    let mut l1 = [_mm512_setzero_si512(); 8];
    for j in 0..8 {
        let (a, b) = (v[2 * j], v[2 * j + 1]);
        l1[j] = _mm512_max_epi32(_mm512_shuffle_i32x4::<0x44>(a, b), _mm512_shuffle_i32x4::<0xEE>(a, b));
    }
    let mut l2 = [_mm512_setzero_si512(); 4];
    for j in 0..4 {
        let (a, b) = (l1[2 * j], l1[2 * j + 1]);
        l2[j] = _mm512_max_epi32(_mm512_shuffle_i32x4::<0x88>(a, b), _mm512_shuffle_i32x4::<0xDD>(a, b));
    }
    let mut l3 = [_mm512_setzero_si512(); 2];
    for j in 0..2 {
        let (a, b) = (l2[2 * j], l2[2 * j + 1]);
        l3[j] = _mm512_max_epi32(_mm512_unpacklo_epi64(a, b), _mm512_unpackhi_epi64(a, b));
    }
    let (a, b) = (_mm512_castsi512_ps(l3[0]), _mm512_castsi512_ps(l3[1]));
    _mm512_max_epi32(
        _mm512_castps_si512(_mm512_shuffle_ps::<0x88>(a, b)),
        _mm512_castps_si512(_mm512_shuffle_ps::<0xDD>(a, b)),
    )
}

/// One row of one chunk, with the kernel build of `level`.
#[allow(clippy::too_many_arguments)]
fn chunk_row(
    level: SimdLevel,
    g: &Geo,
    v0: usize,
    nvc: usize,
    rd: &RowData,
    col: &mut [V16],
    out: &mut ChunkOut<'_>,
    score: bool,
) {
    #[cfg(target_arch = "x86_64")]
    if level == SimdLevel::Avx512 && score {
        macro_rules! nv {
            ($k:expr) => {
                // SAFETY: `Avx512` is chosen only on CPUs with these subsets (`simd_level`).
                unsafe {
                    match nvc {
                        1 => chunk_row_avx512::<1, $k>(g, v0, rd, col, out),
                        2 => chunk_row_avx512::<2, $k>(g, v0, rd, col, out),
                        3 => chunk_row_avx512::<3, $k>(g, v0, rd, col, out),
                        4 => chunk_row_avx512::<4, $k>(g, v0, rd, col, out),
                        5 => chunk_row_avx512::<5, $k>(g, v0, rd, col, out),
                        6 => chunk_row_avx512::<6, $k>(g, v0, rd, col, out),
                        7 => chunk_row_avx512::<7, $k>(g, v0, rd, col, out),
                        _ => chunk_row_avx512::<8, $k>(g, v0, rd, col, out),
                    }
                }
            };
        }
        match g.kind {
            K_C1 => nv!(K_C1),
            K_C2 => nv!(K_C2),
            K_C3P => nv!(K_C3P),
            K_C3W => nv!(K_C3W),
            K_C4P => nv!(K_C4P),
            _ => nv!(K_C4W),
        }
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if level != SimdLevel::Baseline {
        macro_rules! nv {
            ($k:expr, $s:expr) => {
                // SAFETY: AVX2 is present (`simd_level` chose Avx2 or better).
                unsafe {
                    match nvc {
                        1 => chunk_row_avx2_simd::<1, $k, $s>(g, v0, rd, col, out),
                        2 => chunk_row_avx2_simd::<2, $k, $s>(g, v0, rd, col, out),
                        3 => chunk_row_avx2_simd::<3, $k, $s>(g, v0, rd, col, out),
                        4 => chunk_row_avx2_simd::<4, $k, $s>(g, v0, rd, col, out),
                        5 => chunk_row_avx2_simd::<5, $k, $s>(g, v0, rd, col, out),
                        6 => chunk_row_avx2_simd::<6, $k, $s>(g, v0, rd, col, out),
                        7 => chunk_row_avx2_simd::<7, $k, $s>(g, v0, rd, col, out),
                        _ => chunk_row_avx2_simd::<8, $k, $s>(g, v0, rd, col, out),
                    }
                }
            };
        }
        if !score {
            // Only the column sums: the criterion does not matter.
            nv!(K_C1, false);
            return;
        }
        match g.kind {
            K_C1 => nv!(K_C1, true),
            K_C2 => nv!(K_C2, true),
            K_C3P => nv!(K_C3P, true),
            K_C3W => nv!(K_C3W, true),
            K_C4P => nv!(K_C4P, true),
            _ => nv!(K_C4W, true),
        }
        return;
    }
    let _ = level;
    chunk_row_portable_any(g, v0, nvc, rd, col, out, score);
}

/// [`chunk_row_portable`] for the criterion of `g`.
#[inline(always)]
fn chunk_row_portable_any(
    g: &Geo,
    v0: usize,
    nvc: usize,
    rd: &RowData,
    col: &mut [V16],
    out: &mut ChunkOut<'_>,
    score: bool,
) {
    match g.kind {
        K_C1 => chunk_row_portable::<K_C1>(g, v0, nvc, rd, col, out, score),
        K_C2 => chunk_row_portable::<K_C2>(g, v0, nvc, rd, col, out, score),
        K_C3P => chunk_row_portable::<K_C3P>(g, v0, nvc, rd, col, out, score),
        K_C3W => chunk_row_portable::<K_C3W>(g, v0, nvc, rd, col, out, score),
        K_C4P => chunk_row_portable::<K_C4P>(g, v0, nvc, rd, col, out, score),
        _ => chunk_row_portable::<K_C4W>(g, v0, nvc, rd, col, out, score),
    }
}

/// The sub-pixel offset: the vertex of the parabola through the winner's score `s0` and
/// its neighbours' (`sm` at disparity `k - 1`, `sp` at `k + 1`), clamped to half a pixel;
/// 0 at the ends of the range, when a neighbour is not scored (NaN) or when the three are
/// aligned.
#[inline(always)]
fn parabola_offset(s0: f32, sm: f32, sp: f32, k: i32, nd: i32, subpixel: bool) -> f32 {
    let den = sm - 2.0 * s0 + sp;
    let o = (sm - sp) / (2.0 * den);
    let fit = subpixel & (k > 0) & (k + 1 < nd) & (den != 0.0) & o.is_finite();
    if fit { o.clamp(-0.5, 0.5) } else { 0.0 }
}

/// The disparity code of a key, as an index `0..nd` (clamped: a key without a candidate
/// gives some index whose values are not used).
#[inline(always)]
fn code_k(key: i32, low: i32, nd: i32) -> i32 {
    (low - (key & low)).min(nd - 1)
}

/// Per-pixel decisions of one row, from the forward and reverse keys and the row of
/// scores: the forward disparity refined by its parabola; the reverse disparity of every
/// image-2 pixel refined the same way (along its diagonal of the scores); then the
/// paper's validation: "the same process is applied the other way from image 2 to image 1
/// and the result is validated only if the two disparity values are similar", with the
/// two values taken as the matcher outputs them. The forward match `d = k + t` lands at
/// image-2 position `x - d`, between pixels `u0 = x - dmin - k` and `u0 - sign(t)`; the
/// reverse disparity there is interpolated linearly, `D = (1 - |t|) d'(u0) + |t| d'(u0 -
/// sign t)`, and the pixel is kept iff `|d - D| <= tolerance`. Without sub-pixel this is
/// the integer check `|k - k'| <= tolerance`.
///
/// Scalar here for the portable builds and the row tails; [`decide_row_avx512`] does the
/// same operations 16 pixels at a time.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn decide_row(
    level: SimdLevel,
    g: &Geo,
    p: &MatchParams,
    out: &RowOut,
    rev_d: &mut [f32],
    disp_row: &mut [f32],
    score_row: &mut [f32],
) {
    let (w, r) = (g.w, g.r);
    let (low, nd, dmin) = (g.low, g.nd as i32, g.dmin as i32);
    let stride = LANES * g.nv;
    let c = g.criterion;
    // Reverse: image-2 pixel u, winner k' at image-1 pixel x' = u + dmin + k'. All of it
    // before the forward pass, which reads it.
    let u_from = decide_row_vector(level, g, p, out, rev_d, disp_row, score_row, false).unwrap_or(0);
    let gb = &out.gbuf[..];
    for u in u_from..w {
        let rk = out.rkey[g.b2 + u];
        let k = code_k(rk, low, nd);
        let xp = (u as i32 + dmin + k).clamp(r as i32, (w - r - 1) as i32) as usize;
        let at = xp * stride + (nd - 1 - k) as usize;
        let t = parabola_offset(gb[at], gb[at - stride + 1], gb[at + stride - 1], k, nd, p.subpixel);
        rev_d[u + 1] = if scored(rk, low) { (dmin + k) as f32 + t } else { f32::NAN };
    }
    let x_from = decide_row_vector(level, g, p, out, rev_d, disp_row, score_row, true).unwrap_or(r);
    // Forward, and the validation.
    let last = (w + 1) as i32;
    for x in x_from..w - r {
        let key = out.fkey[x];
        let has = scored(key, low);
        let k = code_k(key, low, nd);
        let at = x * stride + (nd - 1 - k) as usize;
        let s0 = gb[at];
        let t = parabola_offset(s0, gb[at + 1], gb[at - 1], k, nd, p.subpixel);
        score_row[x] = if has { value_of(s0, c) } else { f32::NAN };
        let d = (dmin + k) as f32 + t;
        let ok = match p.tolerance {
            None => has,
            Some(tol) => {
                let u0 = x as i32 - dmin - k;
                let u1 = u0 - ((t > 0.0) as i32 - (t < 0.0) as i32);
                let d0 = rev_d[(u0 + 1).clamp(0, last) as usize];
                let d1 = rev_d[(u1 + 1).clamp(0, last) as usize];
                let a = t.abs();
                let big_d = if t == 0.0 { d0 } else { (1.0 - a) * d0 + a * d1 };
                has & ((d - big_d).abs() <= tol)
            }
        };
        disp_row[x] = if ok { d } else { f32::NAN };
    }
}

/// One pass of [`decide_row`] with the vector build of `level` ([`decide_row_avx512`],
/// [`decide_row_avx2`]): where the scalar tail starts, or `None` for the portable build.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn decide_row_vector(
    level: SimdLevel,
    g: &Geo,
    p: &MatchParams,
    out: &RowOut,
    rev_d: &mut [f32],
    disp_row: &mut [f32],
    score_row: &mut [f32],
    forward: bool,
) -> Option<usize> {
    match level {
        SimdLevel::Baseline => None,
        // SAFETY: `simd_level` chooses these levels only on CPUs that have their features.
        #[cfg(target_arch = "x86_64")]
        SimdLevel::Avx512 => Some(unsafe { decide_row_avx512(g, p, out, rev_d, disp_row, score_row, forward) }),
        #[cfg(target_arch = "x86_64")]
        SimdLevel::Avx2 => Some(unsafe { decide_row_avx2(g, p, out, rev_d, disp_row, score_row, forward) }),
    }
}

/// One pass of [`decide_row`] (the reverse one, or with `forward` the forward one and the
/// validation) 16 pixels at a time, with gathers for the data-dependent reads; returns
/// where the scalar tail starts (`u` or `x`).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512dq")]
fn decide_row_avx512(
    g: &Geo,
    p: &MatchParams,
    out: &RowOut,
    rev_d: &mut [f32],
    disp_row: &mut [f32],
    score_row: &mut [f32],
    forward: bool,
) -> usize {
    use std::arch::x86_64::*;
    let (w, r) = (g.w, g.r);
    let (low, nd, dmin) = (g.low, g.nd as i32, g.dmin as i32);
    let stride = (LANES * g.nv) as i32;
    assert!(out.gbuf.len() >= w * stride as usize + LANES && out.rkey.len() >= g.b2 + w && out.fkey.len() >= w);
    assert!(rev_d.len() >= w + 2 && disp_row.len() >= w && score_row.len() >= w && w > 2 * r);
    assert!(w * stride as usize + LANES < i32::MAX as usize);
    // SAFETY: the CPU has these subsets (the caller checked `simd_level`); loads and stores
    // are within the buffers by the loop bounds and the assertions above; gather indices
    // are clamped into the buffers exactly as in the scalar code.
    unsafe {
        let gb = out.gbuf.as_ptr();
        let vlow = _mm512_set1_epi32(low);
        let notlow = _mm512_set1_epi32(!low);
        let minv = _mm512_set1_epi32(i32::MIN);
        let ndm1 = _mm512_set1_epi32(nd - 1);
        let vdmin = _mm512_set1_epi32(dmin);
        let vstride = _mm512_set1_epi32(stride);
        let iota = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
        let zero = _mm512_setzero_ps();
        let nan = _mm512_set1_ps(f32::NAN);
        let two = _mm512_set1_ps(2.0);
        let (lo_c, hi_c) = (_mm512_set1_ps(-0.5), _mm512_set1_ps(0.5));
        let sub_ok: u16 = if p.subpixel { 0xFFFF } else { 0 };
        // The parabola offset of 16 lanes: same operations as `parabola_offset`.
        let offset = |s0: __m512, sm: __m512, sp: __m512, k: __m512i| -> __m512 {
            let den = _mm512_add_ps(_mm512_sub_ps(sm, _mm512_mul_ps(two, s0)), sp);
            let o = _mm512_div_ps(_mm512_sub_ps(sm, sp), _mm512_mul_ps(two, den));
            let inner = _mm512_cmpgt_epi32_mask(k, _mm512_setzero_si512()) & _mm512_cmplt_epi32_mask(k, ndm1);
            // fpclass 0x99: QNaN | SNaN | +inf | -inf.
            let finite = !_mm512_fpclass_ps_mask::<0x99>(o);
            let fit = sub_ok & inner & _mm512_cmp_ps_mask::<_CMP_NEQ_UQ>(den, zero) & finite;
            _mm512_maskz_mov_ps(fit, _mm512_min_ps(_mm512_max_ps(o, lo_c), hi_c))
        };
        let code = |key: __m512i| _mm512_min_epi32(_mm512_sub_epi32(vlow, _mm512_and_si512(key, vlow)), ndm1);
        let has = |key: __m512i| _mm512_cmpneq_epi32_mask(_mm512_and_si512(key, notlow), minv);
        // Reverse.
        let (rlo, rhi) = (_mm512_set1_epi32(r as i32), _mm512_set1_epi32((w - r - 1) as i32));
        // Whole blocks of 16, the last one overlapping when the count is not a multiple of
        // 16 (every pixel's result depends only on its inputs, so computing one twice is
        // harmless); scalar code only for rows narrower than 16.
        let blocks = |lo: usize, hi: usize| {
            let n = hi.saturating_sub(lo);
            (0..n / LANES)
                .map(move |i| lo + LANES * i)
                .chain((n >= LANES && !n.is_multiple_of(LANES)).then(|| hi - LANES))
        };
        if !forward {
            for u in blocks(0, w) {
                let rk = _mm512_loadu_si512(out.rkey.as_ptr().add(g.b2 + u) as *const _);
                let k = code(rk);
                let uv = _mm512_add_epi32(iota, _mm512_set1_epi32(u as i32));
                let xp = _mm512_min_epi32(_mm512_max_epi32(_mm512_add_epi32(_mm512_add_epi32(uv, vdmin), k), rlo), rhi);
                let at = _mm512_add_epi32(_mm512_mullo_epi32(xp, vstride), _mm512_sub_epi32(ndm1, k));
                let s0 = _mm512_i32gather_ps::<4>(at, gb);
                let sm = _mm512_i32gather_ps::<4>(_mm512_add_epi32(at, _mm512_set1_epi32(1 - stride)), gb);
                let sp = _mm512_i32gather_ps::<4>(_mm512_add_epi32(at, _mm512_set1_epi32(stride - 1)), gb);
                let t = offset(s0, sm, sp, k);
                let d = _mm512_add_ps(_mm512_cvtepi32_ps(_mm512_add_epi32(vdmin, k)), t);
                _mm512_storeu_ps(rev_d.as_mut_ptr().add(u + 1), _mm512_mask_mov_ps(nan, has(rk), d));
            }
            return if w >= LANES { w } else { 0 };
        }
        let last = (w + 1) as i32;
        let (dlo, dhi) = (_mm512_setzero_si512(), _mm512_set1_epi32(last));
        let sign_mask = _mm512_set1_epi32(i32::MIN);
        let one = _mm512_set1_ps(1.0);
        let tol = _mm512_set1_ps(p.tolerance.unwrap_or(0.0));
        let validate = p.tolerance.is_some();
        let maximised = g.criterion.maximised();
        let inv = _mm512_set1_ps(INV_KEY_SCALE);
        let rd = rev_d.as_ptr();
        for x in blocks(r, w - r) {
            let key = _mm512_loadu_si512(out.fkey.as_ptr().add(x) as *const _);
            let hm = has(key);
            let k = code(key);
            let xv = _mm512_add_epi32(iota, _mm512_set1_epi32(x as i32));
            let at = _mm512_add_epi32(_mm512_mullo_epi32(xv, vstride), _mm512_sub_epi32(ndm1, k));
            let s0 = _mm512_i32gather_ps::<4>(at, gb);
            let sm = _mm512_i32gather_ps::<4>(_mm512_add_epi32(at, _mm512_set1_epi32(1)), gb);
            let sp = _mm512_i32gather_ps::<4>(_mm512_sub_epi32(at, _mm512_set1_epi32(1)), gb);
            let t = offset(s0, sm, sp, k);
            let value = if maximised {
                _mm512_mul_ps(s0, inv)
            } else {
                _mm512_castsi512_ps(_mm512_xor_si512(_mm512_castps_si512(s0), sign_mask))
            };
            _mm512_storeu_ps(score_row.as_mut_ptr().add(x), _mm512_mask_mov_ps(nan, hm, value));
            let d = _mm512_add_ps(_mm512_cvtepi32_ps(_mm512_add_epi32(vdmin, k)), t);
            let ok = if validate {
                let u0 = _mm512_sub_epi32(_mm512_sub_epi32(xv, vdmin), k);
                let pos = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(t, zero);
                let neg = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(t, zero);
                let sgn = _mm512_sub_epi32(
                    _mm512_maskz_mov_epi32(pos, _mm512_set1_epi32(1)),
                    _mm512_maskz_mov_epi32(neg, _mm512_set1_epi32(1)),
                );
                let u1 = _mm512_sub_epi32(u0, sgn);
                let i0 = _mm512_min_epi32(_mm512_max_epi32(_mm512_add_epi32(u0, _mm512_set1_epi32(1)), dlo), dhi);
                let i1 = _mm512_min_epi32(_mm512_max_epi32(_mm512_add_epi32(u1, _mm512_set1_epi32(1)), dlo), dhi);
                let d0 = _mm512_i32gather_ps::<4>(i0, rd);
                let d1 = _mm512_i32gather_ps::<4>(i1, rd);
                let a = _mm512_abs_ps(t);
                let lerp = _mm512_add_ps(_mm512_mul_ps(_mm512_sub_ps(one, a), d0), _mm512_mul_ps(a, d1));
                let big_d = _mm512_mask_mov_ps(lerp, _mm512_cmp_ps_mask::<_CMP_EQ_OQ>(t, zero), d0);
                let diff = _mm512_abs_ps(_mm512_sub_ps(d, big_d));
                hm & _mm512_cmp_ps_mask::<_CMP_LE_OQ>(diff, tol)
            } else {
                hm
            };
            _mm512_storeu_ps(disp_row.as_mut_ptr().add(x), _mm512_mask_mov_ps(nan, ok, d));
        }
        if w - 2 * r >= LANES { w - r } else { r }
    }
}

/// [`decide_row_avx512`] with 8 lanes of AVX2: the same operations, masks held as vectors
/// of all-ones lanes; returns where the scalar tail starts (`u` or `x`).
#[cfg(target_arch = "x86_64")]
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx2,fma")]
fn decide_row_avx2(
    g: &Geo,
    p: &MatchParams,
    out: &RowOut,
    rev_d: &mut [f32],
    disp_row: &mut [f32],
    score_row: &mut [f32],
    forward: bool,
) -> usize {
    use std::arch::x86_64::*;
    const L: usize = 8;
    let (w, r) = (g.w, g.r);
    let (low, nd, dmin) = (g.low, g.nd as i32, g.dmin as i32);
    let stride = (LANES * g.nv) as i32;
    assert!(out.gbuf.len() >= w * stride as usize + LANES && out.rkey.len() >= g.b2 + w && out.fkey.len() >= w);
    assert!(rev_d.len() >= w + 2 && disp_row.len() >= w && score_row.len() >= w && w > 2 * r);
    assert!(w * stride as usize + LANES < i32::MAX as usize);
    // SAFETY: the CPU has AVX2 (the caller checked `simd_level`); loads and stores are
    // within the buffers by the loop bounds and the assertions above; gather indices are
    // clamped into the buffers exactly as in the scalar code.
    unsafe {
        let gb = out.gbuf.as_ptr();
        let vlow = _mm256_set1_epi32(low);
        let notlow = _mm256_set1_epi32(!low);
        let minv = _mm256_set1_epi32(i32::MIN);
        let ndm1 = _mm256_set1_epi32(nd - 1);
        let vdmin = _mm256_set1_epi32(dmin);
        let vstride = _mm256_set1_epi32(stride);
        let iota = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        let izero = _mm256_setzero_si256();
        let ione = _mm256_set1_epi32(1);
        let zero = _mm256_setzero_ps();
        let nan = _mm256_set1_ps(f32::NAN);
        let two = _mm256_set1_ps(2.0);
        let (lo_c, hi_c) = (_mm256_set1_ps(-0.5), _mm256_set1_ps(0.5));
        let inf = _mm256_set1_ps(f32::INFINITY);
        let abs_mask = _mm256_castsi256_ps(_mm256_set1_epi32(0x7FFF_FFFF));
        let sub_ok = _mm256_castsi256_ps(_mm256_set1_epi32(if p.subpixel { -1 } else { 0 }));
        // The parabola offset of 8 lanes: same operations as `parabola_offset`.
        let offset = |s0: __m256, sm: __m256, sp: __m256, k: __m256i| -> __m256 {
            let den = _mm256_add_ps(_mm256_sub_ps(sm, _mm256_mul_ps(two, s0)), sp);
            let o = _mm256_div_ps(_mm256_sub_ps(sm, sp), _mm256_mul_ps(two, den));
            let inner =
                _mm256_castsi256_ps(_mm256_and_si256(_mm256_cmpgt_epi32(k, izero), _mm256_cmpgt_epi32(ndm1, k)));
            // Finite: |o| < inf (false for NaN and both infinities).
            let finite = _mm256_cmp_ps::<_CMP_LT_OQ>(_mm256_and_ps(o, abs_mask), inf);
            let fit = _mm256_and_ps(
                _mm256_and_ps(sub_ok, inner),
                _mm256_and_ps(_mm256_cmp_ps::<_CMP_NEQ_UQ>(den, zero), finite),
            );
            _mm256_and_ps(fit, _mm256_min_ps(_mm256_max_ps(o, lo_c), hi_c))
        };
        let code = |key: __m256i| _mm256_min_epi32(_mm256_sub_epi32(vlow, _mm256_and_si256(key, vlow)), ndm1);
        // All-ones lanes where the key came from a scored candidate.
        let has = |key: __m256i| {
            _mm256_castsi256_ps(_mm256_xor_si256(
                _mm256_cmpeq_epi32(_mm256_and_si256(key, notlow), minv),
                _mm256_set1_epi32(-1),
            ))
        };
        let blocks = |lo: usize, hi: usize| {
            let n = hi.saturating_sub(lo);
            (0..n / L).map(move |i| lo + L * i).chain((n >= L && !n.is_multiple_of(L)).then(|| hi - L))
        };
        if !forward {
            let (rlo, rhi) = (_mm256_set1_epi32(r as i32), _mm256_set1_epi32((w - r - 1) as i32));
            for u in blocks(0, w) {
                let rk = _mm256_loadu_si256(out.rkey.as_ptr().add(g.b2 + u) as *const __m256i);
                let k = code(rk);
                let uv = _mm256_add_epi32(iota, _mm256_set1_epi32(u as i32));
                let xp = _mm256_min_epi32(_mm256_max_epi32(_mm256_add_epi32(_mm256_add_epi32(uv, vdmin), k), rlo), rhi);
                let at = _mm256_add_epi32(_mm256_mullo_epi32(xp, vstride), _mm256_sub_epi32(ndm1, k));
                let s0 = _mm256_i32gather_ps::<4>(gb, at);
                let sm = _mm256_i32gather_ps::<4>(gb, _mm256_add_epi32(at, _mm256_set1_epi32(1 - stride)));
                let sp = _mm256_i32gather_ps::<4>(gb, _mm256_add_epi32(at, _mm256_set1_epi32(stride - 1)));
                let t = offset(s0, sm, sp, k);
                let d = _mm256_add_ps(_mm256_cvtepi32_ps(_mm256_add_epi32(vdmin, k)), t);
                _mm256_storeu_ps(rev_d.as_mut_ptr().add(u + 1), _mm256_blendv_ps(nan, d, has(rk)));
            }
            return if w >= L { w } else { 0 };
        }
        let last = (w + 1) as i32;
        let (dlo, dhi) = (izero, _mm256_set1_epi32(last));
        let sign_mask = _mm256_castsi256_ps(minv);
        let one = _mm256_set1_ps(1.0);
        let tol = _mm256_set1_ps(p.tolerance.unwrap_or(0.0));
        let validate = p.tolerance.is_some();
        let maximised = g.criterion.maximised();
        let inv = _mm256_set1_ps(INV_KEY_SCALE);
        let rd = rev_d.as_ptr();
        for x in blocks(r, w - r) {
            let key = _mm256_loadu_si256(out.fkey.as_ptr().add(x) as *const __m256i);
            let hm = has(key);
            let k = code(key);
            let xv = _mm256_add_epi32(iota, _mm256_set1_epi32(x as i32));
            let at = _mm256_add_epi32(_mm256_mullo_epi32(xv, vstride), _mm256_sub_epi32(ndm1, k));
            let s0 = _mm256_i32gather_ps::<4>(gb, at);
            let sm = _mm256_i32gather_ps::<4>(gb, _mm256_add_epi32(at, ione));
            let sp = _mm256_i32gather_ps::<4>(gb, _mm256_sub_epi32(at, ione));
            let t = offset(s0, sm, sp, k);
            let value = if maximised { _mm256_mul_ps(s0, inv) } else { _mm256_xor_ps(s0, sign_mask) };
            _mm256_storeu_ps(score_row.as_mut_ptr().add(x), _mm256_blendv_ps(nan, value, hm));
            let d = _mm256_add_ps(_mm256_cvtepi32_ps(_mm256_add_epi32(vdmin, k)), t);
            let ok = if validate {
                let u0 = _mm256_sub_epi32(_mm256_sub_epi32(xv, vdmin), k);
                let pos = _mm256_castps_si256(_mm256_cmp_ps::<_CMP_GT_OQ>(t, zero));
                let neg = _mm256_castps_si256(_mm256_cmp_ps::<_CMP_LT_OQ>(t, zero));
                // (t > 0) - (t < 0), the masks being -1: neg - pos.
                let sgn = _mm256_sub_epi32(neg, pos);
                let u1 = _mm256_sub_epi32(u0, sgn);
                let i0 = _mm256_min_epi32(_mm256_max_epi32(_mm256_add_epi32(u0, ione), dlo), dhi);
                let i1 = _mm256_min_epi32(_mm256_max_epi32(_mm256_add_epi32(u1, ione), dlo), dhi);
                let d0 = _mm256_i32gather_ps::<4>(rd, i0);
                let d1 = _mm256_i32gather_ps::<4>(rd, i1);
                let a = _mm256_and_ps(t, abs_mask);
                let lerp = _mm256_add_ps(_mm256_mul_ps(_mm256_sub_ps(one, a), d0), _mm256_mul_ps(a, d1));
                let big_d = _mm256_blendv_ps(lerp, d0, _mm256_cmp_ps::<_CMP_EQ_OQ>(t, zero));
                let diff = _mm256_and_ps(_mm256_sub_ps(d, big_d), abs_mask);
                _mm256_and_ps(hm, _mm256_cmp_ps::<_CMP_LE_OQ>(diff, tol))
            } else {
                hm
            };
            _mm256_storeu_ps(disp_row.as_mut_ptr().add(x), _mm256_blendv_ps(nan, d, ok));
        }
        if w - 2 * r >= L { w - r } else { r }
    }
}

/// Matches a validated, same-size, horizontal pair.
pub(crate) fn match_horizontal(left: &GrayImage, right: &GrayImage, p: &MatchParams) -> Disparity {
    match_horizontal_at(left, right, p, simd_level())
}

/// The same with a given kernel build (tests compare the builds).
fn match_horizontal_at(left: &GrayImage, right: &GrayImage, p: &MatchParams, level: SimdLevel) -> Disparity {
    let (w, h) = (left.width, left.height);
    let g = Geo::new(w, h, p);
    let pair = Pair { left, right };
    let mut disparity = FloatMap::filled(w, h, f32::NAN);
    let mut score = FloatMap::filled(w, h, f32::NAN);
    let threads = if p.threads == 0 { rayon::current_num_threads() } else { p.threads };
    // Bands: a few per thread smooth out the scheduling; each band restarts its column
    // sums (2r extra rows).
    let bands = if threads <= 1 { 1 } else { threads * 2 };
    let band_rows = h.div_ceil(bands).max(1);
    let run = |(b, (dchunk, schunk)): (usize, (&mut [f32], &mut [f32]))| {
        let y0 = b * band_rows;
        let y1 = (y0 + band_rows).min(h);
        process_band_dispatch(level, &g, &pair, p, Band { y0, y1, disp: dchunk, score: schunk });
    };
    let chunk = band_rows * w;
    if threads <= 1 {
        disparity.data.chunks_mut(chunk).zip(score.data.chunks_mut(chunk)).enumerate().for_each(run);
    } else {
        disparity.data.par_chunks_mut(chunk).zip(score.data.par_chunks_mut(chunk)).enumerate().for_each(run);
    }
    Disparity { disparity, score }
}

/// Output rows `y0..y1` of one band and their slices of the disparity and score maps.
struct Band<'a> {
    y0: usize,
    y1: usize,
    disp: &'a mut [f32],
    score: &'a mut [f32],
}

fn process_band_dispatch(level: SimdLevel, g: &Geo, pair: &Pair<'_>, p: &MatchParams, band: Band<'_>) {
    match level {
        SimdLevel::Baseline => process_band(level, g, pair, p, band),
        // SAFETY: `simd_level` chose these levels only on CPUs that have the features.
        #[cfg(target_arch = "x86_64")]
        SimdLevel::Avx2 => unsafe { process_band_avx2(level, g, pair, p, band) },
        #[cfg(target_arch = "x86_64")]
        SimdLevel::Avx512 => unsafe { process_band_avx512(level, g, pair, p, band) },
    }
}

/// The band driver compiled with AVX2 (row statistics and decisions vectorised).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
fn process_band_avx2(level: SimdLevel, g: &Geo, pair: &Pair<'_>, p: &MatchParams, band: Band<'_>) {
    process_band(level, g, pair, p, band)
}

/// The band driver compiled with AVX-512.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512dq,avx512vnni,avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
fn process_band_avx512(level: SimdLevel, g: &Geo, pair: &Pair<'_>, p: &MatchParams, band: Band<'_>) {
    process_band(level, g, pair, p, band)
}

#[inline(always)]
fn process_band(level: SimdLevel, g: &Geo, pair: &Pair<'_>, p: &MatchParams, band: Band<'_>) {
    let Band { y0, y1, disp: disp_out, score: score_out } = band;
    let (r, w, h) = (g.r, g.w, g.h);
    // Rows whose windows fit.
    let ya = y0.max(r);
    let yb = y1.min(h.saturating_sub(r));
    if ya >= yb || w <= 2 * r {
        return;
    }
    let chunks: Vec<(usize, usize)> =
        (0..g.nv.div_ceil(CHUNK)).map(|c| (c * CHUNK, (g.nv - c * CHUNK).min(CHUNK))).collect();
    let mut cols: Vec<Vec<V16>> = chunks.iter().map(|&(_, nvc)| vec![V16::default(); (w + g.win) * nvc]).collect();
    let mut rd = RowData::new(g);
    let stride = LANES * g.nv;
    let mut out = RowOut {
        fkey: vec![i32::MIN; w],
        rkey: vec![i32::MIN; g.len2 + LANES * CHUNK],
        gbuf: vec![f32::NAN; w * stride + LANES],
    };
    // Chunks after the first write their best keys here; each row writes the same slots,
    // so those never written stay MIN.
    let mut fk_extra = vec![vec![i32::MIN; w]; chunks.len() - 1];
    let mut rk_extra = vec![vec![i32::MIN; out.rkey.len()]; chunks.len() - 1];
    // Refined reverse disparities of the row, image-2 pixel `u` at `u + 1`, NaN at both ends.
    let mut rev_d = vec![f32::NAN; w + 2];
    // Column sums of the first output row's window, all but its last row.
    for yy in ya - r..ya + r {
        rd.load_rows(g, pair, yy, None);
        for (&(v0, nvc), col) in chunks.iter().zip(cols.iter_mut()) {
            let mut co = ChunkOut { fkey: &mut out.fkey, rkey: &mut out.rkey, gbuf: &mut out.gbuf };
            chunk_row(level, g, v0, nvc, &rd, col, &mut co, false);
        }
    }
    let (low, nd) = (g.low, g.nd as i32);
    let c = g.criterion;
    for y in ya..yb {
        rd.load_rows(g, pair, y + r, (y > ya).then(|| y - r - 1));
        rd.stats(g, level);
        for (ci, (&(v0, nvc), col)) in chunks.iter().zip(cols.iter_mut()).enumerate() {
            let mut co = if ci == 0 {
                ChunkOut { fkey: &mut out.fkey, rkey: &mut out.rkey, gbuf: &mut out.gbuf }
            } else {
                ChunkOut { fkey: &mut fk_extra[ci - 1], rkey: &mut rk_extra[ci - 1], gbuf: &mut out.gbuf }
            };
            chunk_row(level, g, v0, nvc, &rd, col, &mut co, true);
        }
        // Several chunks: the best keys over all of them.
        for (fe, re) in fk_extra.iter().zip(&rk_extra) {
            out.fkey.iter_mut().zip(fe).for_each(|(a, b)| *a = (*a).max(*b));
            out.rkey.iter_mut().zip(re).for_each(|(a, b)| *a = (*a).max(*b));
        }
        let row = (y - y0) * w;
        let disp_row = &mut disp_out[row..row + w];
        let score_row = &mut score_out[row..row + w];
        decide_row(level, g, p, &out, &mut rev_d, disp_row, score_row);
        // The optional rejections, only when asked for.
        if p.min_texture.is_some() || p.uniqueness.is_some() {
            let n = g.n as f64;
            for x in r..w - r {
                if !disp_row[x].is_finite() {
                    continue;
                }
                let k = low - (out.fkey[x] & low);
                let gs = &out.gbuf[x * stride..x * stride + stride];
                let mut reject = false;
                if let Some(t) = p.min_texture {
                    let thr = t as f64 * n;
                    reject |= (rd.spread[x] as f64) < thr * thr;
                }
                if let Some(u) = p.uniqueness {
                    let cost = |s: f32| {
                        let v = value_of(s, c);
                        if c.maximised() { 1.0 - v } else { v }
                    };
                    let limit = cost(gs[(nd - 1 - k) as usize]) * (1.0 + u);
                    reject |= (0..nd).filter(|&kk| kk + 1 < k || kk > k + 1).any(|kk| {
                        let s = gs[(nd - 1 - kk) as usize];
                        s.is_finite() && cost(s) < limit
                    });
                }
                if reject {
                    disp_row[x] = f32::NAN;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::textured_pair;

    /// The kernel builds this CPU can run (whatever `VAP_VISION_SIMD` says), baseline
    /// first, and for each build it cannot run, its name and why.
    fn runnable_levels() -> (Vec<SimdLevel>, Vec<(&'static str, String)>) {
        let mut run = vec![SimdLevel::Baseline];
        let mut not_run = Vec::new();
        #[cfg(target_arch = "x86_64")]
        for (level, name) in [(SimdLevel::Avx2, "avx2"), (SimdLevel::Avx512, "avx512")] {
            let lacks = cpu_lacks(level);
            if lacks.is_empty() {
                run.push(level);
            } else {
                not_run.push((name, format!("this CPU lacks {}", lacks.join(", "))));
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        for name in ["avx2", "avx512"] {
            not_run.push((name, "not an x86_64 build".to_string()));
        }
        (run, not_run)
    }

    /// Every kernel build this CPU can run gives bit-identical results. Which builds were
    /// compared, and which could not be and why, is printed past the test harness's
    /// output capture, so a plain `cargo test` shows it (on a CPU without AVX2 only the
    /// baseline runs, and the test then checks nothing across builds).
    #[test]
    fn simd_builds_agree_bit_for_bit() {
        let (levels, not_run) = runnable_levels();
        let (l, r) = textured_pair(83, 61, 14, 21);
        for c in Criterion::ALL {
            for (w, dmin, dmax) in [(3, 0, 13), (9, -3, 20), (13, 0, 13), (5, 2, 150), (7, -5, 90)] {
                let p = MatchParams {
                    criterion: c,
                    window: w,
                    min_disparity: dmin,
                    max_disparity: dmax,
                    threads: 1,
                    ..MatchParams::default()
                };
                let base = match_horizontal_at(&l, &r, &p, SimdLevel::Baseline);
                for &lv in &levels[1..] {
                    let other = match_horizontal_at(&l, &r, &p, lv);
                    let bits = |m: &FloatMap| m.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                    assert_eq!(bits(&base.disparity), bits(&other.disparity), "{c} w{w} d{dmin}..{dmax} {lv:?}");
                    assert_eq!(bits(&base.score), bits(&other.score), "{c} w{w} d{dmin}..{dmax} {lv:?}");
                }
            }
        }
        crate::data::tell(&bit_identity_report(&levels, &not_run));
    }

    /// The line [`simd_builds_agree_bit_for_bit`] prints.
    fn bit_identity_report(levels: &[SimdLevel], not_run: &[(&str, String)]) -> String {
        let compared = if levels.len() > 1 {
            format!("{levels:?} agree bit for bit")
        } else {
            "only Baseline ran: NO other build was compared".to_string()
        };
        let skipped: Vec<String> = not_run.iter().map(|(name, why)| format!("{name} ({why})")).collect();
        let skipped = if skipped.is_empty() { "none".to_string() } else { skipped.join("; ") };
        format!("SIMD bit-identity: {compared}; not compared: {skipped}\n")
    }

    #[test]
    fn the_report_says_what_was_not_compared() {
        let only = bit_identity_report(
            &[SimdLevel::Baseline],
            &[("avx2", "this CPU lacks avx2".into()), ("avx512", "this CPU lacks avx512f, avx512vnni".into())],
        );
        assert_eq!(
            only,
            "SIMD bit-identity: only Baseline ran: NO other build was compared; not compared: avx2 (this CPU lacks \
             avx2); avx512 (this CPU lacks avx512f, avx512vnni)\n"
        );
        #[cfg(target_arch = "x86_64")]
        {
            let two = bit_identity_report(
                &[SimdLevel::Baseline, SimdLevel::Avx2],
                &[("avx512", "this CPU lacks avx512vnni".into())],
            );
            assert_eq!(
                two,
                "SIMD bit-identity: [Baseline, Avx2] agree bit for bit; not compared: avx512 (this CPU lacks avx512vnni)\n"
            );
        }
    }

    /// The build the matcher picks needs nothing this CPU lacks.
    #[test]
    fn the_chosen_build_runs_on_this_cpu() {
        assert!(cpu_lacks(simd_level()).is_empty(), "{:?} lacks {:?}", simd_level(), cpu_lacks(simd_level()));
        assert!(cpu_lacks(SimdLevel::Baseline).is_empty());
    }

    /// Images narrower than one vector of disparities: same result as the reference.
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

    /// The packed 16-bit pair arithmetic is what `vpdpwssd` computes.
    #[test]
    fn pairs_multiply_as_vpdpwssd() {
        let a = pack(12495, -12495);
        let b = pack(255, 200);
        assert_eq!(dpwssd(7, a, b), 7 + 12495 * 255 - 12495 * 200);
        assert_eq!(dpwssd(0, pack(-5, 0), pack(32640, 0)), -5 * 32640);
    }

    /// Keys order as the scores do and carry the disparity code.
    #[test]
    fn keys_sort_like_scores() {
        let s = [-1.0f32, -0.5, -1e-6, 0.0, 1e-6, 0.25, 1.0];
        for pair in s.windows(2) {
            assert!(raw_key::<K_C4P>(pair[0] * KEY_SCALE) < raw_key::<K_C4P>(pair[1] * KEY_SCALE));
            assert!(raw_key::<K_C1>(pair[0]) < raw_key::<K_C1>(pair[1]));
        }
        assert_eq!(raw_key::<K_C4P>(f32::NAN), i32::MIN);
        assert_eq!(raw_key::<K_C1>(f32::NAN), i32::MIN);
        assert!(!scored(i32::MIN | 5, 7));
        assert!(scored(raw_key::<K_C1>(-3000.0) | 5, 7));
    }
}
