//! The per-window least-squares matching that [`super::refine`] replaced, kept as the
//! reference its tests compare with: each window's normal matrix summed over its 289
//! pixels, Gauss-Newton with image 2 resampled under the window's own affine warp at each
//! iteration (about 10 us a pixel, 40 s of CPU on the 2048x2048 pair).

use super::gaussian_weights;
use vap_vision::GrayImage;

/// Most Gauss-Newton iterations per pixel.
const MAX_ITERATIONS: usize = 10;
/// Converged when both shifts change by less than this, pixels.
const CONVERGED_PX: f64 = 0.02;
/// After the last iteration, a pixel whose shifts still change by less than this is kept.
const SETTLED_PX: f64 = 0.05;

/// Bilinear sample of a row-major `f32` image at `(x, y)`, inside `[0, w-1] x [0, h-1]`.
fn bilinear(img: &[f32], w: usize, x: f32, y: f32) -> f32 {
    let (ix, iy) = (x.floor() as usize, y.floor() as usize);
    let (fx, fy) = (x - ix as f32, y - iy as f32);
    let i = iy * w + ix;
    let top = img[i] * (1.0 - fx) + img[i + 1] * fx;
    let bottom = img[i + w] * (1.0 - fx) + img[i + w + 1] * fx;
    top * (1.0 - fy) + bottom * fy
}

/// An image and its gradients (central differences) as `f32`.
pub(super) struct Image2 {
    w: usize,
    h: usize,
    i: Vec<f32>,
    gx: Vec<f32>,
    gy: Vec<f32>,
}

impl Image2 {
    pub(super) fn new(img: &GrayImage) -> Self {
        let (w, h) = (img.width, img.height);
        let i: Vec<f32> = img.data.iter().map(|&v| v as f32).collect();
        let mut gx = vec![0.0f32; w * h];
        let mut gy = vec![0.0f32; w * h];
        for y in 1..h.saturating_sub(1) {
            for x in 1..w.saturating_sub(1) {
                let k = y * w + x;
                gx[k] = 0.5 * (i[k + 1] - i[k - 1]);
                gy[k] = 0.5 * (i[k + w] - i[k - w]);
            }
        }
        Self { w, h, i, gx, gy }
    }
}

/// The refined disparity (`x2 = x - d`) and shift across the rows (`y2 = y + dy`).
pub(super) type Refined = (f32, f32);

/// Refines one pixel, starting from disparity `d0` and warp `a_init = (a1, a2)`:
/// `x2 = x - d0 + a0 + (1 + a1) u + a2 v`, `y2 = y + b0 + v`, `I1 = g I2 + o`, the normal
/// matrix built once from image 1, image 2 resampled under the warp at each iteration.
#[allow(clippy::too_many_arguments)]
pub(super) fn refine_pixel(
    i1: &Image2,
    im2: &Image2,
    x: usize,
    y: usize,
    d0: f32,
    a_init: (f32, f32),
    window: usize,
    sigma_px: f32,
) -> Option<Refined> {
    let weights = gaussian_weights(window, sigma_px);
    let r = (window / 2) as i32;
    let (w, h) = (im2.w, im2.h);
    let n = (window * window) as f32;
    let weight = |u: i32, v: i32| weights[((v + r) * (2 * r + 1) + u + r) as usize];
    let mut a = [[0.0f32; 6]; 6];
    let (mut s1, mut s11) = (0.0f32, 0.0f32);
    for v in -r..=r {
        let row = (y as i32 + v) as usize * i1.w;
        let vf = v as f32;
        for u in -r..=r {
            let k = row + (x as i32 + u) as usize;
            let (gx, gy, val) = (i1.gx[k], i1.gy[k], i1.i[k]);
            let uf = u as f32;
            let wt = weight(u, v);
            let j = [gx, gx * uf, gx * vf, gy, val, 1.0];
            for k in 0..6 {
                for l in k..6 {
                    a[k][l] += wt * j[k] * j[l];
                }
            }
            s1 += val;
            s11 += val * val;
        }
    }
    let m = nalgebra::Matrix6::from_fn(|k, l| a[k.min(l)][k.max(l)] as f64);
    let chol = m.cholesky()?;
    let (m1, v1) = (s1 / n, (s11 / n - (s1 / n) * (s1 / n)).max(0.0));
    if v1 <= 1e-6 {
        return None;
    }
    let mut p = [0.0f32, a_init.0, a_init.1, 0.0, 1.0, 0.0];
    let inside = |xs: f32, ys: f32| xs >= 0.0 && ys >= 0.0 && xs < (w - 1) as f32 && ys < (h - 1) as f32;
    let mut samples = vec![0.0f32; window * window];
    for it in 0..MAX_ITERATIONS {
        let (cx, cy) = (x as f32 - d0 + p[0], y as f32 + p[3]);
        for (u, v) in [(-r, -r), (r, -r), (-r, r), (r, r)] {
            let (u, v) = (u as f32, v as f32);
            if !inside(cx + (1.0 + p[1]) * u + p[2] * v, cy + v) {
                return None;
            }
        }
        let mut k = 0;
        for v in -r..=r {
            let vf = v as f32;
            let (x0, ys) = (cx + p[2] * vf, cy + vf);
            for u in -r..=r {
                samples[k] = bilinear(&im2.i, w, x0 + (1.0 + p[1]) * u as f32, ys);
                k += 1;
            }
        }
        if it == 0 {
            let s2: f32 = samples.iter().sum();
            let s22: f32 = samples.iter().map(|b| b * b).sum();
            let m2 = s2 / n;
            let v2 = (s22 / n - m2 * m2).max(0.0);
            if v2 <= 1e-6 {
                return None;
            }
            p[4] = (v1 / v2).sqrt();
            p[5] = m1 - p[4] * m2;
        }
        let mut b = [0.0f32; 6];
        let mut k = 0;
        for v in -r..=r {
            let vf = v as f32;
            let row = (y as i32 + v) as usize * i1.w;
            for u in -r..=r {
                let q = row + (x as i32 + u) as usize;
                let (gx, gy, val) = (i1.gx[q], i1.gy[q], i1.i[q]);
                let res = weights[k] * (val - (p[4] * samples[k] + p[5]));
                let gr = gx * res;
                b[0] += gr;
                b[1] += gr * u as f32;
                b[2] += gr * vf;
                b[3] += gy * res;
                b[4] += val * res;
                b[5] += res;
                k += 1;
            }
        }
        let dp = chol.solve(&nalgebra::Vector6::from_fn(|k, _| b[k] as f64));
        let (dg, doff) = (dp[4] as f32, dp[5] as f32);
        for k in 0..4 {
            p[k] += dp[k] as f32;
        }
        let (g, o) = (p[4], p[5]);
        p[4] = g + g * dg;
        p[5] = o + o * dg + doff;
        if !p.iter().all(|v| v.is_finite())
            || p[0].abs() > 1.5
            || p[3].abs() > 1.0
            || p[1].abs() > 0.5
            || p[2].abs() > 0.5
            || p[4] <= 0.0
        {
            return None;
        }
        let step = dp[0].abs().max(dp[3].abs());
        if step < CONVERGED_PX || (it + 1 == MAX_ITERATIONS && step < SETTLED_PX) {
            return Some((d0 - p[0], p[3]));
        }
    }
    None
}
