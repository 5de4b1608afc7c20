//! Least-squares matching (Gruen's adaptive least squares, reduced to what a rectified
//! pair needs): the sub-pixel refinement that knows the window is foreshortened.
//!
//! For an image-1 pixel `(x, y)` with the correlator's disparity `d0`, the window
//! `(x + u, y + v)`, `|u|, |v| <= w / 2`, is matched with image 2 warped by
//!
//! `x2 = x - d0 + a0 + (1 + a1) u + a2 v`, `y2 = y + b0 + v`,
//! `I1(x + u, y + v) = g I2(x2, y2) + o`,
//!
//! six parameters found by Gauss-Newton on the sum of squared residuals, weighted by a
//! Gaussian of the window position ([`gaussian_weights`]): the shift along
//! the epipolar line `a0`, the foreshortening along it (`a1`, its change with `u`) and the
//! shear `a2` (its change with `v`, a slope across the rows), the shift across the line
//! `b0` (zero for a perfect match of a perfect rectification: it is what the ray gap
//! measures), and a gain and offset `g, o`. Image 2 and its gradients (central
//! differences) are sampled bilinearly. The warp starts from the local disparity gradient
//! (`a1 = -dd/dx`, `a2 = -dd/dy` from the neighbours' disparities), iterates up to
//! [`MAX_ITERATIONS`] times until the shifts change by less than [`CONVERGED_PX`] (or by
//! less than [`SETTLED_PX`] at the last iteration), and the pixel is dropped when it
//! does not converge, moves more than 1.5 px along or 1 px across the line, needs a warp
//! beyond +-0.5, a non-positive gain, or leaves image 2's footprint. The result: the
//! disparity `d = d0 - a0` and the cross shift `b0`.

use rayon::prelude::*;
use vap_vision::{FloatMap, GrayImage};

/// Most Gauss-Newton iterations per pixel.
pub const MAX_ITERATIONS: usize = 10;
/// Converged when both shifts change by less than this, pixels. On the 512x512 test pair
/// 0.01 px gives the same figures (RMSE 0.1098 m both) and 0.05 px slightly worse ones
/// (0.1101 m).
pub const CONVERGED_PX: f64 = 0.02;
/// After the last iteration, a pixel whose shifts still change by less than this is kept
/// (f32 sums leave the last steps jittering at a few thousandths to hundredths of a pixel).
pub const SETTLED_PX: f64 = 0.05;

/// Bilinear sample of a row-major `f32` image at `(x, y)`, inside `[0, w-1] x [0, h-1]`.
#[inline]
fn bilinear(img: &[f32], w: usize, x: f32, y: f32) -> f32 {
    let (ix, iy) = (x.floor() as usize, y.floor() as usize);
    let (fx, fy) = (x - ix as f32, y - iy as f32);
    let i = iy * w + ix;
    let top = img[i] * (1.0 - fx) + img[i + 1] * fx;
    let bottom = img[i + w] * (1.0 - fx) + img[i + w + 1] * fx;
    top * (1.0 - fy) + bottom * fy
}

/// An image and its gradients (central differences) as `f32`.
struct Image2 {
    w: usize,
    h: usize,
    i: Vec<f32>,
    gx: Vec<f32>,
    gy: Vec<f32>,
}

impl Image2 {
    fn new(img: &GrayImage) -> Self {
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

/// Outcome of one pixel's refinement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Refined {
    /// Disparity along the rows (`x2 = x - d`).
    pub disparity: f32,
    /// Shift across the rows (`y2 = y + dy`).
    pub dy: f32,
}

/// Refines one pixel: see the module documentation. `a_init` is the starting warp
/// `(a1, a2)`; `mask2` (image 2's footprint, 0 outside) may be empty (no footprint).
///
/// The Gauss-Newton normal matrix is built once from image 1's own gradients and grey
/// levels (the warped image 2 matches them at the solution: `g grad I2(T) ~ grad I1`,
/// `g I2(T) + o ~ I1`), so each iteration only resamples image 2 once per window pixel;
/// the approximation changes the path to the solution (by about the foreshortening,
/// 5 %), not the solution, which zeroes `J^T r` for the residuals of the exact model.
#[allow(clippy::too_many_arguments)]
fn refine_pixel(
    i1: &Image2,
    im2: &Image2,
    mask2: &[u8],
    x: usize,
    y: usize,
    d0: f32,
    a_init: (f32, f32),
    window: usize,
    weights: &[f32],
) -> Option<Refined> {
    let r = (window / 2) as i32;
    let (w, h) = (im2.w, im2.h);
    let n = (window * window) as f32;
    let weight = |u: i32, v: i32| weights[((v + r) * (2 * r + 1) + u + r) as usize];
    // Fixed normal matrix from image 1: J = [gx, gx u, gx v, gy, I1, 1] (the gain column
    // is I1 = g I2 + o, a recombination of the gain and offset columns, undone below).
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
    // Parameters: a0, a1, a2, b0, g, o.
    let mut p = [0.0f32, a_init.0, a_init.1, 0.0, 1.0, 0.0];
    let inside = |xs: f32, ys: f32| xs >= 0.0 && ys >= 0.0 && xs < (w - 1) as f32 && ys < (h - 1) as f32;
    let mut samples = vec![0.0f32; window * window];
    for it in 0..MAX_ITERATIONS {
        let (cx, cy) = (x as f32 - d0 + p[0], y as f32 + p[3]);
        // The warped window's corners must stay inside image 2's footprint.
        for (u, v) in [(-r, -r), (r, -r), (-r, r), (r, r)] {
            let (u, v) = (u as f32, v as f32);
            let (xs, ys) = (cx + (1.0 + p[1]) * u + p[2] * v, cy + v);
            if !inside(xs, ys) {
                return None;
            }
            if !mask2.is_empty() && mask2[ys.round() as usize * w + xs.round() as usize] == 0 {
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
            // Gain and offset that match the windows' means and deviations.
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
        let rhs = nalgebra::Vector6::from_fn(|k, _| b[k] as f64);
        let dp = chol.solve(&rhs);
        // Geometric steps: image 1's gradient stands for g grad I2, so they are in image 2's
        // pixels directly. Radiometric: the step along I1 is a step of g times gain and o
        // times offset on top of the offset step.
        let (dg, doff) = (dp[4] as f32, dp[5] as f32);
        p[0] += dp[0] as f32;
        p[1] += dp[1] as f32;
        p[2] += dp[2] as f32;
        p[3] += dp[3] as f32;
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
            return Some(Refined { disparity: d0 - p[0], dy: p[3] });
        }
    }
    None
}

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

/// Refines every finite disparity of `disp` in place (NaN where refinement fails) and
/// writes the cross shift into `dy`, with Gaussian weights of `sigma_px` (0: uniform).
/// `mask2`: image 2's footprint (0 outside); `progress` gets the fraction of rows done.
#[allow(clippy::too_many_arguments)]
pub fn refine(
    i1: &GrayImage,
    i2: &GrayImage,
    disp: &mut FloatMap,
    dy: &mut FloatMap,
    window: usize,
    sigma_px: f32,
    mask2: &[u8],
    progress: &mut dyn FnMut(f64),
) {
    let weights = gaussian_weights(window, sigma_px);
    let im1 = Image2::new(i1);
    let im2 = Image2::new(i2);
    let (w, h) = (disp.width, disp.height);
    // Image 1's gradients need one more pixel around the window.
    let r = window / 2 + 1;
    let d0 = disp.clone();
    let grad = |x: usize, y: usize| -> (f32, f32) {
        let at = |xx: usize, yy: usize| d0.data[yy * w + xx];
        let gx = if x >= 1 && x + 1 < w { 0.5 * (at(x + 1, y) - at(x - 1, y)) } else { f32::NAN };
        let gy = if y >= 1 && y + 1 < h { 0.5 * (at(x, y + 1) - at(x, y - 1)) } else { f32::NAN };
        let clamp = |g: f32| if g.is_finite() { (-g).clamp(-0.3, 0.3) } else { 0.0 };
        (clamp(gx), clamp(gy))
    };
    let refine_row = |y: usize| {
        let mut out_d = vec![f32::NAN; w];
        let mut out_y = vec![0.0f32; w];
        if y < r || y + r >= h {
            return (out_d, out_y);
        }
        for x in r..w - r {
            let d = d0.data[y * w + x];
            if !d.is_finite() {
                continue;
            }
            if let Some(res) = refine_pixel(&im1, &im2, mask2, x, y, d, grad(x, y), window, &weights) {
                out_d[x] = res.disparity;
                out_y[x] = res.dy;
            }
        }
        (out_d, out_y)
    };
    // Bands of rows in turn (rows of a band in parallel), the progress after each band.
    let band = h.div_ceil(PROGRESS_STEPS).max(1);
    for y0 in (0..h).step_by(band) {
        let y1 = (y0 + band).min(h);
        let rows: Vec<(Vec<f32>, Vec<f32>)> = (y0..y1).into_par_iter().map(refine_row).collect();
        for (y, (rd, ry)) in (y0..y1).zip(rows) {
            disp.data[y * w..(y + 1) * w].copy_from_slice(&rd);
            dy.data[y * w..(y + 1) * w].copy_from_slice(&ry);
        }
        progress(y1 as f64 / h as f64);
    }
}

/// How many progress reports [`refine`] makes.
pub const PROGRESS_STEPS: usize = 10;

#[cfg(test)]
mod tests {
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
        let im2 = Image2::new(&i2);
        let got =
            refine_pixel(&Image2::new(&i1), &im2, &[], x, y, truth.round(), (0.0, 0.0), 11, &gaussian_weights(11, 2.5))
                .unwrap();
        assert!((got.disparity - truth).abs() < 0.02, "{} vs {truth}", got.disparity);
        assert!(got.dy.abs() < 0.02, "{}", got.dy);
        // Through refine(): the map and the cross shift.
        let mut disp = FloatMap::filled(w, h, f32::NAN);
        disp.set(x, y, truth.round());
        let mut dy = FloatMap::filled(w, h, 0.0);
        let mut done = Vec::new();
        refine(&i1, &i2, &mut disp, &mut dy, 11, 0.0, &vec![255; w * h], &mut |f| done.push(f));
        assert_eq!(done.len(), PROGRESS_STEPS);
        assert_eq!(done.last(), Some(&1.0));
        assert!((disp.get(x, y) - truth).abs() < 0.02);
        assert!(disp.get(x + 1, y).is_nan(), "untouched pixels stay unknown");
    }

    /// A flat window has no solution: the pixel is dropped, not guessed.
    #[test]
    fn flat_windows_are_dropped() {
        let i1 = GrayImage::filled(40, 40, 90);
        let im2 = Image2::new(&GrayImage::filled(40, 40, 90));
        assert_eq!(
            refine_pixel(&Image2::new(&i1), &im2, &[], 20, 20, 3.0, (0.0, 0.0), 7, &gaussian_weights(7, 0.0)),
            None
        );
    }
}
