//! Least-squares matching (Gruen's adaptive least squares, reduced to what a rectified
//! pair needs): the sub-pixel refinement that knows the window is foreshortened.
//!
//! **The model.** For an image-1 pixel `(x, y)` the window `(x + u, y + v)`,
//! `|u|, |v| <= w / 2`, is matched with image 2 warped by
//!
//! `x2 = x + u - (p0 + p1 u + p2 v)`, `y2 = y + v + b0`, `I1(x + u, y + v) = g I2(x2, y2) + o`,
//!
//! six parameters found by Gauss-Newton on the sum of squared residuals, weighted by a
//! Gaussian of the window position ([`gaussian_weights`]): the disparity `p0`, its change
//! along the rows `p1` (the foreshortening) and across them `p2` (the shear), the shift
//! across the epipolar line `b0` (zero for a perfect match of a perfect rectification: it
//! is what the ray gap measures), a gain and an offset `g, o`. The Jacobian is image 1's
//! own (`J = [gx, gx u, gx v, gy, I1, 1]`, central differences): the warped image 2
//! matches image 1 at the solution (`g grad I2 ~ grad I1`, `g I2 + o ~ I1`), so the normal
//! matrix `N = sum w J J^T` is fixed per pixel; that changes the path to the solution, not
//! the solution, which zeroes `J^T r` for the residuals of the exact model.
//!
//! **Dense, in O(1) a pixel.** The windows of neighbouring pixels overlap almost
//! entirely, so the pipeline solves all of them at once, on images:
//!
//! - The 21 entries of every pixel's `N` are separable filters of 9 product images of
//!   image 1 (`gx^2`, `gx gy`, `gx I1`, `gx`, `gy^2`, `gy I1`, `gy`, `I1^2`, `I1`): the
//!   weight is `k(u) k(v)`, and the moments `u`, `v`, `u^2`, `u v`, `v^2` of the Jacobian
//!   are kernels `u k(u)`, `u^2 k(u)`. A row pass then a column pass of 17 taps instead
//!   of 289 products; `N` is factored once (Cholesky, `f32`) and kept.
//! - Each iteration warps image 2 once by the current disparity field `D` and cross-shift
//!   field `B` of all pixels (`R(x, y) = I2(x - D, y + B)`, bilinear) and linearises each
//!   window around that field: `I2(x2, y2) ~ R + gx2 (D - p(u, v)) + gy2 (b0 - B)` at each
//!   window pixel. With `s = gy B - gx D` (image 1's gradients standing for `g grad I2`),
//!   the right-hand side is `sum w J (I1 - g R - o + s)`: separable filters of the products
//!   of `J` with `R` and with `s`, 12 filtered images per iteration whatever the window.
//!   The solution is the absolute warp of each window (the field enters only through the
//!   linearisation, to first order), so every pixel's `D`, `B` are replaced by its own
//!   window's `p0`, `b0` and the next iteration linearises closer to the solution. The
//!   per-window model is kept: the field only says where to resample image 2, and a
//!   neighbour's error there enters at second order (the tests compare the result with
//!   the per-window Gauss-Newton it replaced, `reference`).
//!
//! The field starts from the correlator's disparities (gaps filled along the rows, so
//! every window has a field to resample with; the filled pixels are refined too, for
//! their neighbours, but only the correlator's pixels are reported), gain and offset from
//! the windows' weighted means and deviations. A fixed number of iterations, the caller's
//! (the pipeline's [`ITERATIONS`]: one, whose start is the correlator's parabola, within a
//! few tenths of a pixel; on the 2048x2048 orbiter pair two gave RMSE 0.107 / 0.114 m
//! against one's 0.108 / 0.116 m under the default / low sun, for half as much work again,
//! and three the same as two); a pixel whose parameters leave the bounds at an iteration
//! (a shift of more than 1.5 px along or 1 px across the line from the correlator's, a
//! warp beyond +-0.5, a non-positive gain, a singular `N`) keeps its field for its
//! neighbours. A pixel is reported when its last iteration stayed within the bounds, with
//! two iterations or more moved it by less than [`SETTLED_PX`], and its warped window's
//! corners are inside image 2's footprint.
//!
//! **The work.** Row bands (at most [`BAND`] rows) are refined on their own, in parallel:
//! each computes `N` and the first iteration on its rows plus `r` rows each side per
//! later iteration (`r` the window's half-width), the next iteration on `r` fewer each
//! side, so no band waits for another and its state stays small (temporal blocking).
//! Within a band the tile columns are swept as a wavefront (`refine_band`), so only a few
//! tile columns' factors of `N` are kept, in cache. The
//! filters run in tiles of [`SUB`] x [`TILE`] pixels whose filtered images stay in cache,
//! as fused multiply-adds on the vector lanes (AVX-512 or AVX2 when the CPU has them, a
//! baseline build otherwise), and the 6x6 solves 16 pixels at a time. Each pixel's
//! figures are the same operations in the same order whatever the bands, tiles, threads
//! or vector instructions (`f32::mul_add` rounds once with or without the instruction),
//! so results are bit-identical across runs, thread counts and machines (a CPU without
//! FMA, older than 2013, gets the same bits from a software multiply-add, slowly).
#[cfg(test)]
mod reference;

use rayon::prelude::*;
use vap_vision::{FloatMap, GrayImage};

/// Gauss-Newton iterations of the pipeline, all pixels at once (see the module
/// documentation for what one and two give).
pub const ITERATIONS: usize = 1;
/// Most iterations [`refine`] takes.
pub const MAX_ITERATIONS: usize = 8;
/// With two iterations or more, a pixel whose last iteration moved it by more than this
/// (pixels, along or across the line) is dropped as unsettled.
pub const SETTLED_PX: f32 = 0.05;
/// Grey levels are centred on this before the products (conditioning of `N` in `f32`).
const GREY_CENTRE: f32 = 128.0;
/// A tile of the filters: this many rows by [`TILE`] columns (its filtered images stay in
/// the second-level cache for the solves that read them).
const SUB: usize = 64;
/// Columns of a tile.
const TILE: usize = 128;
/// Widest window half-width (the refinement window is 31 at most).
const MAX_HALF: usize = 15;
/// Entries of a pixel's factor of `N`: the lower triangle, packed by rows, with the
/// diagonal stored inverted.
const NF: usize = 21;
/// Planes of a pixel's state (see `S_*`).
const NS: usize = 8;
/// The state planes: disparity field, cross-shift field, gain, offset (before the first
/// iteration: the weighted variance and mean of image 1's window), foreshortening `p1`,
/// shear `p2`, the last step (NaN: the last iteration left the bounds), and the starting
/// disparity (the correlator's, gaps filled).
const S_D: usize = 0;
const S_B: usize = 1;
const S_G: usize = 2;
const S_O: usize = 3;
const S_P1: usize = 4;
const S_P2: usize = 5;
const S_STEP: usize = 6;
const S_D0: usize = 7;

/// How many progress reports [`refine`] makes (after each group of row bands).
pub const PROGRESS_STEPS: usize = 4;

/// Gaussian weights of a `window x window` window, row-major, `exp(-(u^2 + v^2) / (2
/// sigma^2))`; uniform when `sigma_px` is not positive.
pub fn gaussian_weights(window: usize, sigma_px: f32) -> Vec<f32> {
    let r = (window / 2) as f32;
    (0..window * window)
        .map(|k| {
            let (u, v) = ((k % window) as f32 - r, (k / window) as f32 - r);
            if sigma_px > 0.0 { (-(u * u + v * v) / (2.0 * sigma_px * sigma_px)).exp() } else { 1.0 }
        })
        .collect()
}

/// The one-dimensional kernels: `k(u)`, `u k(u)`, `u^2 k(u)`, `u = -r..=r`.
struct Taps {
    k: [Vec<f32>; 3],
    /// `(sum k)^2`: the weights' total.
    total: f32,
}

impl Taps {
    fn new(window: usize, sigma_px: f32) -> Self {
        let r = (window / 2) as f32;
        let k0: Vec<f32> = (0..window)
            .map(|t| {
                let u = t as f32 - r;
                if sigma_px > 0.0 { (-(u * u) / (2.0 * sigma_px * sigma_px)).exp() } else { 1.0 }
            })
            .collect();
        let k1: Vec<f32> = k0.iter().enumerate().map(|(t, k)| (t as f32 - r) * k).collect();
        let k2: Vec<f32> = k0.iter().enumerate().map(|(t, k)| (t as f32 - r) * (t as f32 - r) * k).collect();
        let s: f32 = k0.iter().sum();
        Self { k: [k0, k1, k2], total: s * s }
    }
}

/// Everything the band kernels read.
struct Ctx<'a> {
    w: usize,
    h: usize,
    /// Window half-width.
    r: usize,
    /// Margin of the pixels refined: the window plus one pixel for the gradients.
    m: usize,
    taps: &'a Taps,
    /// Image 1 centred on [`GREY_CENTRE`], and its gradients.
    ic: &'a [f32],
    gx: &'a [f32],
    gy: &'a [f32],
    /// The reference disparity subtracted in `s` (the field's values stay small).
    dref: f32,
}

/// `out[i] = sum_t k[t] buf[first + t stride + i]`: a row's correlation with a kernel
/// (`stride` 1) or a column pass over rows `stride` apart, the taps in order, each a fused
/// multiply-add (`f32::mul_add`: the same bits with or without the instruction). `B`
/// columns are accumulated together in registers (the kernels' builds choose it: enough
/// independent sums to hide the latency of the multiply-adds).
#[inline(always)]
fn correlate<const B: usize>(buf: &[f32], first: usize, stride: usize, k: &[f32], out: &mut [f32]) {
    let n = out.len();
    assert!(buf.len() >= first + (k.len() - 1) * stride + n);
    let mut i = 0;
    while i < n {
        let c = B.min(n - i);
        let mut acc = [0.0f32; B];
        if c == B {
            for (t, &kt) in k.iter().enumerate() {
                let at = first + t * stride + i;
                let s: &[f32; B] = buf[at..at + B].try_into().expect("a block");
                for (a, &v) in acc.iter_mut().zip(s) {
                    *a = kt.mul_add(v, *a);
                }
            }
            let o: &mut [f32; B] = (&mut out[i..i + B]).try_into().expect("a block");
            *o = acc;
        } else {
            for (t, &kt) in k.iter().enumerate() {
                let at = first + t * stride + i;
                for (a, &v) in acc[..c].iter_mut().zip(&buf[at..at + c]) {
                    *a = kt.mul_add(v, *a);
                }
            }
            out[i..i + c].copy_from_slice(&acc[..c]);
        }
        i += c;
    }
}

/// A product's row passes (kernel indices) and column passes `(row pass, column kernel,
/// output plane)`.
type Passes<'a> = (&'a [usize], &'a [(usize, usize, usize)]);

/// The products of image 1 whose filters make `N`: which row kernels each takes, and
/// its column passes `(row pass, column kernel, entry of N)`, `N`'s lower triangle packed
/// by rows (entry 20, the weights' total, is known). `u` is the column offset in the
/// window, `v` the row offset: `sum w gx^2 u v` is the row kernel `u k` then the column
/// kernel `v k` of `gx^2`.
const N_PASSES: [Passes<'static>; 9] = [
    // gx^2: N00, N10 (u), N11 (u^2), N20 (v), N21 (u v), N22 (v^2)
    (&[0, 1, 2], &[(0, 0, 0), (1, 0, 1), (2, 0, 2), (0, 1, 3), (1, 1, 4), (0, 2, 5)]),
    // gx gy: N30, N31, N32
    (&[0, 1], &[(0, 0, 6), (1, 0, 7), (0, 1, 8)]),
    // gx I: N40, N41, N42
    (&[0, 1], &[(0, 0, 10), (1, 0, 11), (0, 1, 12)]),
    // gx: N50, N51, N52
    (&[0, 1], &[(0, 0, 15), (1, 0, 16), (0, 1, 17)]),
    // gy^2: N33; gy I: N43; gy: N53; I^2: N44; I: N54
    (&[0], &[(0, 0, 9)]),
    (&[0], &[(0, 0, 13)]),
    (&[0], &[(0, 0, 18)]),
    (&[0], &[(0, 0, 14)]),
    (&[0], &[(0, 0, 19)]),
];

/// Scratch of a band's filters, reused from band to band.
#[derive(Default)]
struct Scratch {
    /// One product row.
    prod: Vec<f32>,
    /// A product's row passes: `[pass][input row][column]`.
    rows: Vec<f32>,
    /// The filtered images: `[plane][output row][column]`.
    out: Vec<f32>,
}

impl Scratch {
    fn ready(&mut self, inputs: usize, planes: usize) {
        self.prod.resize(TILE + 2 * MAX_HALF, 0.0);
        self.rows.resize(3 * inputs * TILE, 0.0);
        self.out.resize(planes * SUB * TILE, 0.0);
    }
}

/// A product image the filters take, row by row ([`product_row`]).
#[derive(Clone, Copy)]
enum Product<'a> {
    /// Of image 1, for `N` (`N_PASSES`' order: `gx^2`, `gx gy`, `gx I`, `gx`, `gy^2`, `gy
    /// I`, `gy`, `I^2`, `I`).
    Normal(usize),
    /// `gx q`, `gy q`, `I q`, `q` (0 to 3) of a signal `q` whose rows start at `sbase`.
    Signal(usize, &'a [f32], usize),
    /// `q^2` of a signal.
    Square(&'a [f32], usize),
}

/// Row `y` of a product from column `x0` on (`out.len()` values). A function rather than
/// a closure: inlined into each kernel's build, with its vector instructions.
#[inline(always)]
fn product_row(ctx: &Ctx<'_>, p: Product<'_>, y: usize, x0: usize, out: &mut [f32]) {
    let w = ctx.w;
    let row = y * w + x0..y * w + x0 + out.len();
    let (gx, gy, ic) = (&ctx.gx[row.clone()], &ctx.gy[row.clone()], &ctx.ic[row]);
    #[inline(always)]
    fn times(out: &mut [f32], a: &[f32], b: &[f32]) {
        for ((o, &a), &b) in out.iter_mut().zip(a).zip(b) {
            *o = a * b;
        }
    }
    match p {
        Product::Normal(k) => match k {
            0 => times(out, gx, gx),
            1 => times(out, gx, gy),
            2 => times(out, gx, ic),
            3 => out.copy_from_slice(gx),
            4 => times(out, gy, gy),
            5 => times(out, gy, ic),
            6 => out.copy_from_slice(gy),
            7 => times(out, ic, ic),
            _ => out.copy_from_slice(ic),
        },
        Product::Signal(k, img, sbase) => {
            let q = &img[(y - sbase) * w + x0..(y - sbase) * w + x0 + out.len()];
            match k {
                0 => times(out, gx, q),
                1 => times(out, gy, q),
                2 => times(out, ic, q),
                _ => out.copy_from_slice(q),
            }
        }
        Product::Square(img, sbase) => {
            let q = &img[(y - sbase) * w + x0..(y - sbase) * w + x0 + out.len()];
            times(out, q, q)
        }
    }
}

/// Filters one product image over output rows `[a, b)` and columns `[c0, c1)` (a tile:
/// at most [`SUB`] rows, [`TILE`] columns): `product(y, x0, row)` writes its row `y` from
/// column `x0` on (`row.len()` values); each of `row_k` is a row pass (kernel index), then
/// each `(pass, kernel, plane)` a column pass into `out[plane]` (`SUB` rows of `TILE` per
/// plane, row `y - a`, column `x - c0`). Each output is the sum over the taps in order,
/// the same whatever the tiles.
#[inline(always)]
fn filter_product<const B: usize>(
    ctx: &Ctx<'_>,
    (a, b): (usize, usize),
    (c0, c1): (usize, usize),
    product: Product<'_>,
    row_k: &[usize],
    columns: &[(usize, usize, usize)],
    sc: &mut Scratch,
) {
    let r = ctx.r;
    let (tw, inputs) = (c1 - c0, b - a + 2 * r);
    for j in 0..inputs {
        product_row(ctx, product, a - r + j, c0 - r, &mut sc.prod[..tw + 2 * r]);
        for (pass, &k) in row_k.iter().enumerate() {
            let at = (pass * inputs + j) * TILE;
            correlate::<B>(&sc.prod, 0, 1, &ctx.taps.k[k], &mut sc.rows[at..at + tw]);
        }
    }
    // Column passes a strip of `B` columns at a time, down the rows: the kernel's rows of
    // the strip stay in the first-level cache from one output row to the next.
    for &(pass, k, plane) in columns {
        for i in (0..tw).step_by(B) {
            let c = B.min(tw - i);
            for y in a..b {
                let at = (plane * SUB + y - a) * TILE + i;
                let first = (pass * inputs + y - a) * TILE + i;
                correlate::<B>(&sc.rows, first, TILE, &ctx.taps.k[k], &mut sc.out[at..at + c]);
            }
        }
    }
}

/// Pixels solved together, one per vector lane.
const LANES: usize = 16;
/// One value per lane.
type Lanes = [f32; LANES];

/// Cholesky factors of [`LANES`] packed symmetric 6x6 matrices (lower triangle by rows),
/// the diagonal stored inverted; `false` where a matrix is not clearly positive definite.
#[inline(always)]
#[allow(clippy::needless_range_loop)] // lane and entry indices, as in the formulas
fn cholesky6(a: &[Lanes; NF]) -> ([Lanes; NF], [bool; LANES]) {
    let mut l = [[0.0f32; LANES]; NF];
    let mut good = [true; LANES];
    for i in 0..6 {
        let ii = i * (i + 1) / 2;
        for j in 0..=i {
            let jj = j * (j + 1) / 2;
            let mut s = a[ii + j];
            for k in 0..j {
                for c in 0..LANES {
                    s[c] -= l[ii + k][c] * l[jj + k][c];
                }
            }
            if i == j {
                for c in 0..LANES {
                    good[c] &= s[c] > 1e-6 * a[ii + i][c];
                    l[ii + i][c] = 1.0 / s[c].max(f32::MIN_POSITIVE).sqrt();
                }
            } else {
                for c in 0..LANES {
                    l[ii + j][c] = s[c] * l[jj + j][c];
                }
            }
        }
    }
    (l, good)
}

/// Solves `L L^T y = b` in each lane with factors from [`cholesky6`].
#[inline(always)]
#[allow(clippy::needless_range_loop)] // lane and entry indices, as in the formulas
fn solve6(l: &[Lanes; NF], b: &[Lanes; 6]) -> [Lanes; 6] {
    let mut z = [[0.0f32; LANES]; 6];
    for i in 0..6 {
        let ii = i * (i + 1) / 2;
        let mut s = b[i];
        for k in 0..i {
            for c in 0..LANES {
                s[c] -= l[ii + k][c] * z[k][c];
            }
        }
        for c in 0..LANES {
            z[i][c] = s[c] * l[ii + i][c];
        }
    }
    let mut y = [[0.0f32; LANES]; 6];
    for i in (0..6).rev() {
        let mut s = z[i];
        for k in i + 1..6 {
            let lk = k * (k + 1) / 2 + i;
            for c in 0..LANES {
                s[c] -= l[lk][c] * y[k][c];
            }
        }
        for c in 0..LANES {
            y[i][c] = s[c] * l[i * (i + 1) / 2 + i][c];
        }
    }
    y
}

/// `LANES` values of plane `e` (rows of `w`) from column `x0`, `c` of them (zeros after).
#[inline(always)]
fn load(src: &[f32], e: usize, w: usize, x0: usize, c: usize) -> Lanes {
    let at = e * w + x0;
    if c == LANES {
        return src[at..at + LANES].try_into().expect("a lane's worth");
    }
    let mut v = [0.0f32; LANES];
    v[..c].copy_from_slice(&src[at..at + c]);
    v
}

/// Stores the first `c` of `v` into plane `e` from column `x0` (the converse of [`load`]).
#[inline(always)]
fn store(dst: &mut [f32], e: usize, w: usize, x0: usize, c: usize, v: &Lanes) {
    let at = e * w + x0;
    if c == LANES {
        let d: &mut Lanes = (&mut dst[at..at + LANES]).try_into().expect("a lane's worth");
        *d = *v;
    } else {
        dst[at..at + c].copy_from_slice(&v[..c]);
    }
}

/// The normal matrices of rows `[a, b)` (at most [`SUB`]): their factors, and the weighted variance and
/// mean of image 1's window in the gain and offset planes.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn normal_rows_impl<const B: usize>(
    ctx: &Ctx<'_>,
    (a, b): (usize, usize),
    (c0, c1): (usize, usize),
    factor: &mut [f32],
    fbase: usize,
    state: &mut [f32],
    sbase: usize,
    sc: &mut Scratch,
) {
    let (w, r) = (ctx.w, ctx.r);
    sc.ready(b - a + 2 * r, NF - 1);
    for (k, (row_k, columns)) in N_PASSES.iter().enumerate() {
        filter_product::<B>(ctx, (a, b), (c0, c1), Product::Normal(k), row_k, columns, sc);
    }
    let total = ctx.taps.total;
    for y in a..b {
        let col = &sc.out;
        let plane = |e: usize| (e * SUB + y - a) * TILE;
        let fr = &mut factor[(y - fbase) * NF * TILE..(y - fbase + 1) * NF * TILE];
        let st = &mut state[(y - sbase) * NS * w..(y - sbase + 1) * NS * w];
        let mut x0 = c0;
        while x0 < c1 {
            let c = LANES.min(c1 - x0);
            let mut nm = [[total; LANES]; NF];
            for (e, v) in nm.iter_mut().take(NF - 1).enumerate() {
                *v = load(col, 0, 0, plane(e) + x0 - c0, c);
            }
            let (l, good) = cholesky6(&nm);
            for (e, v) in l.iter().enumerate() {
                store(fr, e, TILE, x0 - c0, c, v);
            }
            // Image 1's weighted mean and variance, for the starting gain and offset; a
            // singular N marks the pixel (NaN variance) as never refined.
            for k in 0..c {
                let mean_c = nm[19][k] / total;
                let var = nm[14][k] / total - mean_c * mean_c;
                st[S_G * w + x0 + k] = if good[k] { var } else { f32::NAN };
                st[S_O * w + x0 + k] = mean_c + GREY_CENTRE;
            }
            x0 += c;
        }
    }
}

/// Resamples image 2 by the field (`R`) and forms `s = gy B - gx (D - dref)` on rows
/// `[a, b)` and columns `[x0, x1)` (the state and the two images hold rows from `sbase`).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn resample_impl<const B: usize>(
    ctx: &Ctx<'_>,
    i2: &[u8],
    state: &[f32],
    sbase: usize,
    (a, b): (usize, usize),
    (x0, x1): (usize, usize),
    rs: &mut [f32],
    ss: &mut [f32],
) {
    let (w, h) = (ctx.w, ctx.h);
    let (xmax, ymax) = (w as f32 - 1.001, h as f32 - 1.001);
    for y in a..b {
        let j = y - sbase;
        let (rrow, srow) = (&mut rs[j * w..(j + 1) * w], &mut ss[j * w..(j + 1) * w]);
        let st = &state[j * NS * w..(j + 1) * NS * w];
        let (dd, bb) = (&st[S_D * w..(S_D + 1) * w], &st[S_B * w..(S_B + 1) * w]);
        let (gx, gy) = (&ctx.gx[y * w..(y + 1) * w], &ctx.gy[y * w..(y + 1) * w]);
        for x in x0..x1 {
            let xs = (x as f32 - dd[x]).clamp(0.0, xmax);
            let ys = (y as f32 + bb[x]).clamp(0.0, ymax);
            let (ix, iy) = (xs as usize, ys as usize);
            let (fx, fy) = (xs - ix as f32, ys - iy as f32);
            let i = iy * w + ix;
            let v = |k: usize| f32::from(i2[k]);
            let top = v(i) * (1.0 - fx) + v(i + 1) * fx;
            let bottom = v(i + w) * (1.0 - fx) + v(i + w + 1) * fx;
            rrow[x] = top * (1.0 - fy) + bottom * fy;
            srow[x] = gy[x] * bb[x] - gx[x] * (dd[x] - ctx.dref);
        }
    }
}

/// One iteration on rows `[a, b)` (at most [`SUB`]): the right-hand sides from `R` and
/// `s`, each pixel's solve and update (`R`, `s` and the state hold rows from `sbase`, the
/// factors from `fbase`).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn iterate_rows_impl<const B: usize>(
    ctx: &Ctx<'_>,
    rimg: &[f32],
    simg: &[f32],
    sbase: usize,
    first: bool,
    (a, b): (usize, usize),
    (c0, c1): (usize, usize),
    factor: &[f32],
    fbase: usize,
    state: &mut [f32],
    sc: &mut Scratch,
) {
    let (w, r) = (ctx.w, ctx.r);
    sc.ready(b - a + 2 * r, 13);
    // For each signal q (R, then s), sum w J q: planes 6 q + [gx q, gx q u, gx q v, gy q,
    // I q, q]; at the first iteration, plane 12: sum w R^2 (the starting gain).
    for (sig, img) in [rimg, simg].into_iter().enumerate() {
        let p = 6 * sig;
        let passes: [Passes<'_>; 4] = [
            (&[0, 1], &[(0, 0, p), (1, 0, p + 1), (0, 1, p + 2)]),
            (&[0], &[(0, 0, p + 3)]),
            (&[0], &[(0, 0, p + 4)]),
            (&[0], &[(0, 0, p + 5)]),
        ];
        for (k, (row_k, columns)) in passes.iter().enumerate() {
            filter_product::<B>(ctx, (a, b), (c0, c1), Product::Signal(k, img, sbase), row_k, columns, sc);
        }
    }
    if first {
        filter_product::<B>(ctx, (a, b), (c0, c1), Product::Square(rimg, sbase), &[0], &[(0, 0, 12)], sc);
    }
    let total = ctx.taps.total;
    for y in a..b {
        let col = &sc.out;
        let plane = |e: usize| (e * SUB + y - a) * TILE;
        let fr = &factor[(y - fbase) * NF * TILE..(y - fbase + 1) * NF * TILE];
        let st = &mut state[(y - sbase) * NS * w..(y - sbase + 1) * NS * w];
        let mut x0 = c0;
        while x0 < c1 {
            let c = LANES.min(c1 - x0);
            let mut l = [[0.0f32; LANES]; NF];
            for (e, v) in l.iter_mut().enumerate() {
                *v = load(fr, e, TILE, x0 - c0, c);
            }
            let (mut g, mut o) = (load(st, S_G, w, x0, c), load(st, S_O, w, x0, c));
            if first {
                // Gain and offset matching the windows' weighted means and deviations.
                let (mean2, sq2) = (load(col, 0, 0, plane(5) + x0 - c0, c), load(col, 0, 0, plane(12) + x0 - c0, c));
                for k in 0..LANES {
                    let (var1, mean1) = (g[k], o[k]);
                    let mean2 = mean2[k] / total;
                    let var2 = sq2[k] / total - mean2 * mean2;
                    g[k] = if var1 > 1e-6 && var2 > 1e-6 { (var1 / var2).sqrt() } else { f32::NAN };
                    o[k] = mean1 - g[k] * mean2;
                }
            }
            // N y = sum w J (s - g R); the solution q = y + e4 + (c - o) e5 (module
            // documentation: sum w J I1 is N's own column).
            let mut rhs = [[0.0f32; LANES]; 6];
            for (e, v) in rhs.iter_mut().enumerate() {
                let (fs, fq) = (load(col, 0, 0, plane(6 + e) + x0 - c0, c), load(col, 0, 0, plane(e) + x0 - c0, c));
                for k in 0..LANES {
                    v[k] = fs[k] - g[k] * fq[k];
                }
            }
            let yv = solve6(&l, &rhs);
            let (mut d, mut bb, d0) = (load(st, S_D, w, x0, c), load(st, S_B, w, x0, c), load(st, S_D0, w, x0, c));
            let (mut p1s, mut p2s) = (load(st, S_P1, w, x0, c), load(st, S_P2, w, x0, c));
            let mut step = [0.0f32; LANES];
            for k in 0..LANES {
                let c_o = GREY_CENTRE - o[k];
                let p0 = ctx.dref - yv[0][k];
                let (p1, p2, b0) = (-yv[1][k], -yv[2][k], yv[3][k]);
                let dgain = 1.0 + yv[4][k];
                let g2 = g[k] + g[k] * dgain;
                let o2 = o[k] + yv[5][k] - yv[4][k] * c_o;
                // NaN anywhere (a singular N, a flat window) fails the comparisons; a pixel
                // out of bounds keeps its field (and its starting gain and offset).
                let ok = (p0 - d0[k]).abs() <= 1.5
                    && b0.abs() <= 1.0
                    && p1.abs() <= 0.5
                    && p2.abs() <= 0.5
                    && g2 > 0.0
                    && o2.is_finite();
                step[k] = if ok { (p0 - d[k]).abs().max((b0 - bb[k]).abs()) } else { f32::NAN };
                d[k] = if ok { p0 } else { d[k] };
                bb[k] = if ok { b0 } else { bb[k] };
                g[k] = if ok { g2 } else { g[k] };
                o[k] = if ok { o2 } else { o[k] };
                p1s[k] = if ok { p1 } else { p1s[k] };
                p2s[k] = if ok { p2 } else { p2s[k] };
            }
            for (e, v) in [(S_STEP, &step), (S_D, &d), (S_B, &bb), (S_G, &g), (S_O, &o), (S_P1, &p1s), (S_P2, &p2s)] {
                store(st, e, w, x0, c, v);
            }
            x0 += c;
        }
    }
}

/// The vector instructions the kernels are built for on this CPU.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Level {
    Baseline,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

fn level() -> Level {
    #[cfg(target_arch = "x86_64")]
    {
        let fma = is_x86_feature_detected!("fma");
        if is_x86_feature_detected!("avx512f") && fma {
            return Level::Avx512;
        }
        if is_x86_feature_detected!("avx2") && fma {
            return Level::Avx2;
        }
    }
    Level::Baseline
}

/// A kernel built three times (baseline, AVX2 + FMA, AVX-512F + FMA) and run at a
/// [`Level`]: the same code, wider vectors; multiply-adds are fused where the code asks
/// (`f32::mul_add`, one rounding with or without the instruction) and nowhere else (Rust
/// never contracts), so the three give the same bits.
macro_rules! multiversion {
    ($name:ident => $imp:ident ( $($arg:ident : $ty:ty),* )) => {
        #[allow(clippy::too_many_arguments)]
        fn $name(level: Level, $($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[allow(clippy::too_many_arguments)]
                #[target_feature(enable = "avx512f,fma")]
                fn avx512($($arg: $ty),*) {
                    // 8 sums of 16 lanes in flight.
                    $imp::<128>($($arg),*)
                }
                #[allow(clippy::too_many_arguments)]
                #[target_feature(enable = "avx2,fma")]
                fn avx2($($arg: $ty),*) {
                    // 8 sums of 8 lanes: half the 16 vector registers.
                    $imp::<64>($($arg),*)
                }
                match level {
                    // SAFETY: `level()` chose these only on a CPU with the features.
                    Level::Avx512 => return unsafe { avx512($($arg),*) },
                    // SAFETY: as above.
                    Level::Avx2 => return unsafe { avx2($($arg),*) },
                    Level::Baseline => {}
                }
            }
            $imp::<64>($($arg),*)
        }
    };
}

multiversion!(normal_rows => normal_rows_impl(ctx: &Ctx<'_>, rows: (usize, usize), cols: (usize, usize), factor: &mut [f32], fbase: usize, state: &mut [f32], sbase: usize, sc: &mut Scratch));
multiversion!(resample => resample_impl(ctx: &Ctx<'_>, i2: &[u8], state: &[f32], sbase: usize, rows: (usize, usize), cols: (usize, usize), rs: &mut [f32], ss: &mut [f32]));
multiversion!(iterate_rows => iterate_rows_impl(ctx: &Ctx<'_>, rimg: &[f32], simg: &[f32], sbase: usize, first: bool, rows: (usize, usize), cols: (usize, usize), factor: &[f32], fbase: usize, state: &mut [f32], sc: &mut Scratch));

/// The correlator's disparities with their gaps filled along each row (linear between the
/// known neighbours, the nearest beyond the last; `fallback` on a row with none).
fn filled_rows(d: &[f32], w: usize, fallback: f32) -> Vec<f32> {
    let mut out = d.to_vec();
    out.par_chunks_mut(w).for_each(|row| {
        let mut last: Option<usize> = None;
        for x in 0..w {
            if !row[x].is_finite() {
                continue;
            }
            match last {
                None => {
                    let v = row[x];
                    row[..x].fill(v);
                }
                Some(p) if p + 1 < x => {
                    let (a, b) = (row[p], row[x]);
                    for (k, v) in row[p + 1..x].iter_mut().enumerate() {
                        *v = a + (b - a) * (k + 1) as f32 / (x - p) as f32;
                    }
                }
                Some(_) => {}
            }
            last = Some(x);
        }
        match last {
            Some(p) => {
                let v = row[p];
                row[p + 1..].fill(v);
            }
            None => row.fill(fallback),
        }
    });
    out
}

/// Refines every finite disparity of `disp` in place (NaN where refinement fails) and
/// writes the cross shift into `dy`, with Gaussian weights of `sigma_px` (0: uniform) in
/// a `window x window` window. `mask2`: image 2's footprint (0 outside; empty: none);
/// `progress` gets the fraction done.
#[allow(clippy::too_many_arguments)]
pub fn refine(
    i1: &GrayImage,
    i2: &GrayImage,
    disp: &mut FloatMap,
    dy: &mut FloatMap,
    window: usize,
    sigma_px: f32,
    iterations: usize,
    mask2: &[u8],
    progress: &mut dyn FnMut(f64),
) {
    refine_at(level(), i1, i2, disp, dy, window, sigma_px, iterations, mask2, progress);
}

/// Output rows per band of work at most: each band refines its rows on its own, with
/// the window's margin times the iterations around them (temporal blocking: the
/// iterations of a band need no other band, and its state stays small).
const BAND: usize = 256;

/// A band's buffers, reused from band to band: the factors of [`ITERATIONS`] tile
/// columns (a ring), the state of the band's rows, and `R`, `s` of each iteration.
#[derive(Default)]
struct Work {
    factor: Vec<f32>,
    state: Vec<f32>,
    rimg: Vec<f32>,
    simg: Vec<f32>,
    sc: Scratch,
}

/// What every band reads.
struct Inputs<'a> {
    ctx: Ctx<'a>,
    /// Image 2.
    i2: &'a [u8],
    /// The correlator's disparities (NaN: none) and the field's start (gaps filled).
    d0: &'a [f32],
    start: &'a [f32],
    /// Image 2's footprint (0 outside; empty: none).
    mask2: &'a [u8],
    /// Gauss-Newton iterations, 1 to [`MAX_ITERATIONS`].
    iterations: usize,
}

/// Refines output rows `[y0, y0 + rows)` into `disp`, `dy` (those rows only): the normal
/// matrices on the rows the first iteration solves, then each iteration on the rows the
/// next needs (`r` fewer each side each time), then the report of the correlator's pixels.
///
/// The band is swept by tile columns, a wavefront: at step `t` the normal matrices and the
/// first iteration of tile column `t`, then iteration `i` of tile column `t - i`, whose
/// window reaches `r` columns into tile column `t - i + 1`, done by iteration `i - 1` at
/// this step; `R` and `s` of iteration `i` are resampled on a tile column's own columns as
/// soon as iteration `i - 1` has updated them (the resampling is pixel by pixel). So the
/// factors of only [`ITERATIONS`] tile columns are kept (they stay in cache from one
/// iteration to the next), and every pixel gets the same operations as a sweep of whole
/// iterations.
fn refine_band(level: Level, inp: &Inputs<'_>, y0: usize, disp: &mut [f32], dy: &mut [f32], work: &mut Work) {
    let ctx = &inp.ctx;
    let iterations = inp.iterations;
    let (w, h, r, m) = (ctx.w, ctx.h, ctx.r, ctx.m);
    let y1 = y0 + disp.len() / w;
    let reach = |k: usize| (y0.saturating_sub(k * r), (y1 + k * r).min(h));
    // State, R and s on the rows the first iteration resamples; factors on those it solves.
    let (sbase, send) = reach(iterations);
    let (fbase, fend) = reach(iterations - 1);
    let image = (send - sbase) * w;
    let slot = (fend - fbase) * NF * TILE;
    let Work { factor, state, rimg, simg, sc } = work;
    for (buffer, len) in [
        (&mut *state, (send - sbase) * NS * w),
        (factor, iterations * slot),
        (rimg, iterations * image),
        (simg, iterations * image),
    ] {
        // A larger band than before gets fresh buffers: growing would copy the old
        // values, and every value a band reads it has written.
        if buffer.capacity() < len {
            *buffer = Vec::with_capacity(len);
        }
        buffer.resize(len, 0.0);
    }
    for (j, st) in state.chunks_exact_mut(NS * w).enumerate() {
        let row = (sbase + j) * w..(sbase + j + 1) * w;
        st.fill(0.0);
        st[S_D * w..(S_D + 1) * w].copy_from_slice(&inp.start[row.clone()]);
        st[S_D0 * w..(S_D0 + 1) * w].copy_from_slice(&inp.start[row]);
        st[S_G * w..(S_G + 1) * w].fill(f32::NAN);
        st[S_STEP * w..(S_STEP + 1) * w].fill(f32::NAN);
    }
    // Rows `[a, b)` clipped to the refined ones, in pieces of `SUB`.
    let pieces = |(a, b): (usize, usize)| {
        let (a, b) = (a.max(m), b.min(h - m));
        (a..b).step_by(SUB).map(move |y| (y, (y + SUB).min(b)))
    };
    // The rows iteration `it` solves, and those its filters read.
    let solved = |it: usize| {
        let (a, b) = reach(iterations - 1 - it);
        (a.max(m), b.min(h - m))
    };
    let tiles = (m..w - m).step_by(TILE).map(|x| (x, (x + TILE).min(w - m))).collect::<Vec<_>>();
    // R and s of the first iteration on all columns; of the later ones on the columns no
    // tile refines (the field there stays the start).
    for it in 0..iterations {
        let (a, b) = solved(it);
        if a >= b {
            continue;
        }
        let (rs, ss) = (&mut rimg[it * image..(it + 1) * image], &mut simg[it * image..(it + 1) * image]);
        let column_sets: &[(usize, usize)] = if it == 0 { &[(0, w)] } else { &[(0, m), (w - m, w)] };
        for &cols in column_sets {
            resample(level, ctx, inp.i2, state, sbase, (a - r, b + r), cols, rs, ss);
        }
    }
    for t in 0..tiles.len() + iterations - 1 {
        for it in 0..iterations {
            let Some(c) = t.checked_sub(it).filter(|&c| c < tiles.len()) else {
                continue;
            };
            let cols = tiles[c];
            let fslot = &mut factor[(c % iterations) * slot..(c % iterations + 1) * slot];
            if it == 0 {
                for rows in pieces((fbase, fend)) {
                    normal_rows(level, ctx, rows, cols, fslot, fbase, state, sbase, sc);
                }
            }
            let (a, b) = solved(it);
            if a >= b {
                continue;
            }
            let (rs, ss) = (&rimg[it * image..(it + 1) * image], &simg[it * image..(it + 1) * image]);
            for rows in pieces((a, b)) {
                iterate_rows(level, ctx, rs, ss, sbase, it == 0, rows, cols, fslot, fbase, state, sc);
            }
            if it + 1 < iterations {
                let (a, b) = solved(it + 1);
                if a < b {
                    let next = (it + 1) * image..(it + 2) * image;
                    let (rs, ss) = (&mut rimg[next.clone()], &mut simg[next]);
                    resample(level, ctx, inp.i2, state, sbase, (a - r, b + r), cols, rs, ss);
                }
            }
        }
    }
    // The correlator's pixels that settled, with their window inside image 2's footprint.
    let inside = |xs: f32, ys: f32| {
        xs >= 0.0
            && ys >= 0.0
            && xs < (w - 1) as f32
            && ys < (h - 1) as f32
            && (inp.mask2.is_empty() || inp.mask2[(ys + 0.5) as usize * w + (xs + 0.5) as usize] != 0)
    };
    let rf = r as f32;
    for y in y0.max(m)..y1.min(h - m) {
        let st = &state[(y - sbase) * NS * w..(y - sbase + 1) * NS * w];
        for x in m..w - m {
            if !inp.d0[y * w + x].is_finite() {
                continue;
            }
            // NaN (the last iteration left the bounds) is not settled either.
            let step = st[S_STEP * w + x];
            if step.is_nan() || (iterations > 1 && step >= SETTLED_PX) {
                continue;
            }
            let (p0, b0, p1, p2) = (st[S_D * w + x], st[S_B * w + x], st[S_P1 * w + x], st[S_P2 * w + x]);
            let corners = [(-rf, -rf), (rf, -rf), (-rf, rf), (rf, rf)];
            if corners.iter().all(|&(u, v)| inside(x as f32 + u - (p0 + p1 * u + p2 * v), y as f32 + v + b0)) {
                disp[(y - y0) * w + x] = p0;
                dy[(y - y0) * w + x] = b0;
            }
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn refine_at(
    level: Level,
    i1: &GrayImage,
    i2: &GrayImage,
    disp: &mut FloatMap,
    dy: &mut FloatMap,
    window: usize,
    sigma_px: f32,
    iterations: usize,
    mask2: &[u8],
    progress: &mut dyn FnMut(f64),
) {
    let iterations = iterations.clamp(1, MAX_ITERATIONS);
    let (w, h) = (disp.width, disp.height);
    let r = window / 2;
    let m = r + 1;
    let d0 = std::mem::replace(&mut disp.data, vec![f32::NAN; w * h]);
    dy.data.fill(0.0);
    if w <= 2 * m || h <= 2 * m {
        for k in 1..=PROGRESS_STEPS {
            progress(k as f64 / PROGRESS_STEPS as f64);
        }
        return;
    }
    let taps = Taps::new(window, sigma_px);
    let ic: Vec<f32> = i1.data.par_iter().map(|&v| v as f32 - GREY_CENTRE).collect();
    let mut gx = vec![0.0f32; w * h];
    let mut gy = vec![0.0f32; w * h];
    gx.par_chunks_mut(w).zip(gy.par_chunks_mut(w)).enumerate().for_each(|(y, (gxr, gyr))| {
        if y == 0 || y + 1 == h {
            return;
        }
        let k = y * w;
        for x in 1..w - 1 {
            gxr[x] = 0.5 * (ic[k + x + 1] - ic[k + x - 1]);
            gyr[x] = 0.5 * (ic[k + x + w] - ic[k + x - w]);
        }
    });
    let (sum, count) = d0.iter().filter(|d| d.is_finite()).fold((0.0f64, 0usize), |(s, n), &d| (s + d as f64, n + 1));
    let dref = if count == 0 { 0.0 } else { (sum / count as f64) as f32 };
    let start = filled_rows(&d0, w, dref);
    let inputs = Inputs {
        ctx: Ctx { w, h, r, m, taps: &taps, ic: &ic, gx: &gx, gy: &gy, dref },
        i2: &i2.data,
        d0: &d0,
        start: &start,
        mask2,
        iterations,
    };
    // Bands in groups, a progress report after each group.
    let band = h.div_ceil(4 * rayon::current_num_threads().max(1)).clamp(SUB, BAND);
    let bands = h.div_ceil(band);
    // One set of buffers per worker thread, kept from group to group (fresh pages cost
    // more than the filters); every value a band reads it has written.
    let pool: Vec<std::sync::Mutex<Work>> =
        (0..rayon::current_num_threads() + 1).map(|_| std::sync::Mutex::new(Work::default())).collect();
    for g in 0..PROGRESS_STEPS {
        let (b0, b1) = (bands * g / PROGRESS_STEPS, bands * (g + 1) / PROGRESS_STEPS);
        let rows = (b0 * band).min(h)..(b1 * band).min(h);
        disp.data[rows.start * w..rows.end * w]
            .par_chunks_mut(band * w)
            .zip(dy.data[rows.start * w..rows.end * w].par_chunks_mut(band * w))
            .enumerate()
            .for_each(|(k, (d, e))| {
                let slot = rayon::current_thread_index().map_or(pool.len() - 1, |i| i.min(pool.len() - 1));
                let mut work = pool[slot].lock().unwrap_or_else(std::sync::PoisonError::into_inner);
                refine_band(level, &inputs, rows.start + k * band, d, e, &mut work)
            });
        progress((g + 1) as f64 / PROGRESS_STEPS as f64);
    }
}

#[cfg(test)]
mod tests {
    use super::reference::{Image2, refine_pixel};
    use super::*;

    /// A smooth random texture (sum of sines) sampled at any point.
    fn texture(x: f64, y: f64) -> f64 {
        let mut s = 128.0;
        for (k, (fx, fy, ph)) in
            [(0.31, 0.17, 0.3), (0.13, -0.41, 1.1), (0.53, 0.29, 2.0), (-0.23, 0.37, 0.7), (0.07, 0.11, 1.9)]
                .into_iter()
                .enumerate()
        {
            s += (20.0 + 4.0 * k as f64) * (fx * x + fy * y + ph).sin();
        }
        s
    }

    /// Image 2 is image 1 foreshortened along the rows by 6 % with a known sub-pixel
    /// shift: the refinement recovers the disparity to a hundredth of a pixel where the
    /// parabola on the integer grid cannot, and finds no shift across the rows.
    #[test]
    fn recovers_a_foreshortened_sub_pixel_shift() {
        let (w, h) = (96, 64);
        // x2 = 0.94 (x - 48) + 48 - 7.3: disparity at x is x - x2.
        let x2 = |x: f64| 0.94 * (x - 48.0) + 48.0 - 7.3;
        let i1 = GrayImage::from_fn(w, h, |x, y| texture(x as f64, y as f64).round() as u8);
        // Image 2 at (xs, y) shows what image 1 shows at x with x2(x) = xs.
        let i2 = GrayImage::from_fn(w, h, |xs, y| {
            let x = (xs as f64 - 48.0 + 7.3) / 0.94 + 48.0;
            texture(x, y as f64).round() as u8
        });
        let (x, y) = (50usize, 30usize);
        let truth = (x as f64 - x2(x as f64)) as f32;
        let got = refine_pixel(&Image2::new(&i1), &Image2::new(&i2), x, y, truth.round(), (0.0, 0.0), 11, 2.5).unwrap();
        assert!((got.0 - truth).abs() < 0.02, "{} vs {truth}", got.0);
        assert!(got.1.abs() < 0.02, "{}", got.1);
        // Through refine(), from the rounded disparity of one pixel only: the field is
        // that pixel's, filled along the rows.
        let mut disp = FloatMap::filled(w, h, f32::NAN);
        disp.set(x, y, truth.round());
        let mut dy = FloatMap::filled(w, h, 0.0);
        let mut done = Vec::new();
        refine(&i1, &i2, &mut disp, &mut dy, 11, 0.0, 2, &vec![255; w * h], &mut |f| done.push(f));
        assert_eq!(done.len(), PROGRESS_STEPS);
        assert_eq!(done.last(), Some(&1.0));
        assert!((disp.get(x, y) - truth).abs() < 0.02, "{} vs {truth}", disp.get(x, y));
        assert!(dy.get(x, y).abs() < 0.02, "{}", dy.get(x, y));
        assert!(disp.get(x + 1, y).is_nan(), "untouched pixels stay unknown");
    }

    /// A flat window has no solution: the pixel is dropped, not guessed.
    #[test]
    fn flat_windows_are_dropped() {
        let i1 = GrayImage::filled(40, 40, 90);
        assert_eq!(refine_pixel(&Image2::new(&i1), &Image2::new(&i1), 20, 20, 3.0, (0.0, 0.0), 7, 0.0), None);
        let mut disp = FloatMap::filled(40, 40, 3.0);
        let mut dy = FloatMap::filled(40, 40, 0.0);
        refine(&i1, &i1, &mut disp, &mut dy, 7, 0.0, ITERATIONS, &[], &mut |_| {});
        assert_eq!(disp.count_finite(), 0);
    }

    /// A pair with a smoothly varying disparity (a tilted and curved ground) and a
    /// cross shift: the dense refinement lands where the per-window Gauss-Newton does.
    fn curved_pair(w: usize, h: usize) -> (GrayImage, GrayImage, impl Fn(f64, f64) -> f64) {
        let disparity = move |x: f64, y: f64| 20.0 + 0.05 * x - 0.03 * y + 1.5 * ((x + 2.0 * y) / 23.0).sin();
        let i1 = GrayImage::from_fn(w, h, |x, y| texture(x as f64, y as f64).round() as u8);
        // Image 2 at (xs, y + 0.2) shows image 1 at x with x - disparity(x) = xs: solve
        // for x by fixed point.
        let i2 = GrayImage::from_fn(w, h, |xs, ys| {
            let y = ys as f64 - 0.2;
            let mut x = xs as f64 + 20.0;
            for _ in 0..50 {
                x = xs as f64 + disparity(x, y);
            }
            texture(x, y).round() as u8
        });
        (i1, i2, disparity)
    }

    #[test]
    fn agrees_with_the_per_window_gauss_newton() {
        let (w, h) = (128, 96);
        let (i1, i2, truth) = curved_pair(w, h);
        // Start from the truth rounded (what a correlator with a parabola gets to within
        // a few tenths), on every pixel.
        let start = FloatMap::from_fn(w, h, |x, y| truth(x as f64, y as f64).round() as f32);
        let (mut disp, mut dy) = (start.clone(), FloatMap::filled(w, h, 0.0));
        refine(&i1, &i2, &mut disp, &mut dy, 13, 3.0, 2, &[], &mut |_| {});
        let (im1, im2) = (Image2::new(&i1), Image2::new(&i2));
        let (mut n, mut diff, mut err_dense, mut err_ref, mut worst) = (0, 0.0, 0.0, 0.0, 0.0f64);
        let (mut dy_diff, mut dy_err) = (0.0f32, 0.0f32);
        let mut only_ref = 0;
        for y in (16..h - 16).step_by(3) {
            for x in (30..w - 16).step_by(3) {
                let Some((d, ry)) = refine_pixel(&im1, &im2, x, y, start.get(x, y), (0.0, 0.0), 13, 3.0) else {
                    continue;
                };
                let dd = disp.get(x, y);
                if !dd.is_finite() {
                    only_ref += 1;
                    continue;
                }
                let t = truth(x as f64, y as f64);
                n += 1;
                diff += ((dd - d) as f64).abs();
                worst = worst.max(((dd - d) as f64).abs());
                err_dense += (dd as f64 - t).abs();
                err_ref += (d as f64 - t).abs();
                dy_diff = dy_diff.max((dy.get(x, y) - ry).abs());
                dy_err = dy_err.max((dy.get(x, y) - 0.2).abs());
            }
        }
        let (diff, err_dense, err_ref) = (diff / n as f64, err_dense / n as f64, err_ref / n as f64);
        eprintln!(
            "{n} pixels (and {only_ref} the dense refinement left unsettled): mean |dense - reference| {diff:.4} px (worst {worst:.4}), mean error dense {err_dense:.4}, reference {err_ref:.4}; dy: worst |dense - reference| {dy_diff:.4}, worst error {dy_err:.4}"
        );
        assert!(n > 500 && only_ref * 100 <= n, "{n} {only_ref}");
        assert!(diff < 0.01 && worst < 0.05, "{diff} {worst}");
        assert!(dy_diff < 0.03, "{dy_diff}");
        assert!(err_dense < err_ref + 0.005, "{err_dense} vs {err_ref}");
    }

    /// The pipeline's single iteration from a start as close as the correlator's parabola
    /// (within 0.2 px) lands about where the per-window Gauss-Newton does.
    #[test]
    fn one_iteration_from_a_near_start_lands_near_the_reference() {
        let (w, h) = (128, 96);
        let (i1, i2, truth) = curved_pair(w, h);
        let start = FloatMap::from_fn(w, h, |x, y| {
            (truth(x as f64, y as f64) + 0.2 * ((x * 7 + y * 13) as f64 * 0.7).sin()) as f32
        });
        let (mut disp, mut dy) = (start.clone(), FloatMap::filled(w, h, 0.0));
        refine(&i1, &i2, &mut disp, &mut dy, 13, 3.0, 1, &[], &mut |_| {});
        let (im1, im2) = (Image2::new(&i1), Image2::new(&i2));
        let (mut n, mut diff, mut err_dense, mut err_ref) = (0, 0.0, 0.0, 0.0);
        for y in (16..h - 16).step_by(3) {
            for x in (30..w - 16).step_by(3) {
                let Some((d, _)) = refine_pixel(&im1, &im2, x, y, start.get(x, y), (0.0, 0.0), 13, 3.0) else {
                    continue;
                };
                let dd = disp.get(x, y);
                assert!(dd.is_finite(), "({x}, {y}) within the bounds");
                let t = truth(x as f64, y as f64);
                n += 1;
                diff += ((dd - d) as f64).abs();
                err_dense += (dd as f64 - t).abs();
                err_ref += (d as f64 - t).abs();
            }
        }
        let (diff, err_dense, err_ref) = (diff / n as f64, err_dense / n as f64, err_ref / n as f64);
        eprintln!(
            "{n} pixels: mean |one iteration - reference| {diff:.4} px, mean error {err_dense:.4} (reference {err_ref:.4})"
        );
        assert!(n > 500, "{n}");
        assert!(diff < 0.02 && err_dense < err_ref + 0.01, "{diff} {err_dense} {err_ref}");
    }

    /// The same bits whatever the threads, the row bands and the vector instructions.
    #[test]
    fn bit_identical_across_threads_and_vector_instructions() {
        let (w, h) = (100, 90);
        let (i1, i2, truth) = curved_pair(w, h);
        let start = FloatMap::from_fn(w, h, |x, y| {
            if (x * 7 + y * 3) % 11 == 0 { f32::NAN } else { truth(x as f64, y as f64).round() as f32 }
        });
        for iterations in [1, 2, 3] {
            let run = |level: Level, threads: usize| {
                let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
                pool.install(|| {
                    let (mut d, mut dy) = (start.clone(), FloatMap::filled(w, h, 0.0));
                    refine_at(level, &i1, &i2, &mut d, &mut dy, 11, 2.5, iterations, &[], &mut |_| {});
                    let bits = |m: &FloatMap| m.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                    (bits(&d), bits(&dy))
                })
            };
            let one = run(Level::Baseline, 1);
            assert!(one.0.iter().filter(|&&b| f32::from_bits(b).is_finite()).count() > 3000);
            assert_eq!(one, run(Level::Baseline, 3), "{iterations} iterations");
            let here = level();
            assert_eq!(one, run(here, 2), "{here:?}, {iterations} iterations");
            #[cfg(target_arch = "x86_64")]
            if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
                assert_eq!(one, run(Level::Avx2, 2), "{iterations} iterations");
            }
        }
    }
}
