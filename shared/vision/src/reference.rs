//! The naive reference matcher, written straight from the paper's formulas in `f64`.
//!
//! It costs `O(w² · D)` per pixel and exists to check the fast matcher
//! ([`crate::match_pair`]) in tests; use it only on small images. It follows exactly the
//! conventions the fast matcher documents (borders, flat windows, ties, validation,
//! sub-pixel), but computes every score from its window with the textbook formula.

use crate::error::VisionError;
use crate::image::{FloatMap, GrayImage};
use crate::params::{Criterion, Direction, Disparity, MatchParams};

/// The criterion's value for left pixel `(x, y)` and disparity `d` (right pixel
/// `(x - d, y)`), or `None` when a window leaves an image or a denominator is zero.
pub fn score(
    left: &GrayImage,
    right: &GrayImage,
    x: i64,
    y: i64,
    d: i64,
    criterion: Criterion,
    window: usize,
) -> Option<f64> {
    let r = (window / 2) as i64;
    let (w, h) = (left.width as i64, left.height as i64);
    let xr = x - d;
    if x - r < 0 || x + r >= w || y - r < 0 || y + r >= h || xr - r < 0 || xr + r >= w {
        return None;
    }
    let n = (window * window) as f64;
    let px = |img: &GrayImage, xx: i64, yy: i64| img.get(xx as usize, yy as usize) as f64;
    let (mut m1, mut m2) = (0.0, 0.0);
    if criterion.zero_mean() {
        for j in -r..=r {
            for i in -r..=r {
                m1 += px(left, x + i, y + j);
                m2 += px(right, xr + i, y + j);
            }
        }
        m1 /= n;
        m2 /= n;
    }
    let (mut num, mut s11, mut s22) = (0.0, 0.0, 0.0);
    for j in -r..=r {
        for i in -r..=r {
            let a = px(left, x + i, y + j) - m1;
            let b = px(right, xr + i, y + j) - m2;
            num += match criterion {
                Criterion::C1Nssd | Criterion::C3Znssd => (a - b) * (a - b),
                Criterion::C2Ncc | Criterion::C4Zncc => a * b,
            };
            s11 += a * a;
            s22 += b * b;
        }
    }
    // Exact zero test: with integer grey levels, a flat window gives sums that are
    // zero up to rounding of the mean; treat tiny values as zero.
    let tiny = 1e-9 * n;
    if s11 <= tiny || s22 <= tiny {
        return None;
    }
    Some(num / (s11.sqrt() * s22.sqrt()))
}

fn better(c: Criterion, a: f64, b: f64) -> bool {
    if c.maximised() { a > b } else { a < b }
}

/// Matches a pair with the naive formulas; same contract as [`crate::match_pair`].
pub fn match_pair_reference(
    left: &GrayImage,
    right: &GrayImage,
    params: &MatchParams,
) -> Result<Disparity, VisionError> {
    crate::matching::check_pair(left, right, params)?;
    if params.direction == Direction::Vertical {
        let p = MatchParams { direction: Direction::Horizontal, ..params.clone() };
        let t = match_pair_reference(&left.transposed(), &right.transposed(), &p)?;
        return Ok(Disparity { disparity: t.disparity.transposed(), score: t.score.transposed() });
    }
    let (w, h) = (left.width, left.height);
    let c = params.criterion;
    let (dmin, dmax) = (params.min_disparity as i64, params.max_disparity as i64);
    let win = params.window;
    let n = (win * win) as f64;
    let r = (win / 2) as i64;
    let mut disparity = FloatMap::filled(w, h, f32::NAN);
    let mut score_map = FloatMap::filled(w, h, f32::NAN);
    for y in 0..h as i64 {
        // Forward winners.
        let mut fwd: Vec<Option<(i64, f64)>> = vec![None; w];
        for x in 0..w as i64 {
            for d in dmin..=dmax {
                if let Some(s) = score(left, right, x, y, d, c, win)
                    && fwd[x as usize].is_none_or(|(_, b)| better(c, s, b))
                {
                    fwd[x as usize] = Some((d, s));
                }
            }
        }
        for x in 0..w as i64 {
            let Some((d, s)) = fwd[x as usize] else {
                continue;
            };
            score_map.set(x as usize, y as usize, s as f32);
            // The sub-pixel offset of a winner at disparity `d` with score `s` on a line of
            // candidates, where `at(dd)` scores disparity `dd` on that line.
            let refine = |d: i64, s: f64, at: &dyn Fn(i64) -> Option<f64>| -> f64 {
                if !params.subpixel {
                    return 0.0;
                }
                let sm = at(d - 1).filter(|_| d > dmin);
                let sp = at(d + 1).filter(|_| d < dmax);
                match (sm, sp) {
                    (Some(sm), Some(sp)) => parabola(sm, s, sp) as f64,
                    _ => 0.0,
                }
            };
            let t = refine(d, s, &|dd| score(left, right, x, y, dd, c, win));
            if let Some(tol) = params.tolerance {
                // The reverse match of image-2 pixel u (best over image-1 pixels u + dd),
                // refined along its diagonal; None when u has no candidate.
                let reverse = |u: i64| -> Option<f64> {
                    if u < 0 || u >= w as i64 {
                        return None;
                    }
                    let mut rev: Option<(i64, f64)> = None;
                    for dd in dmin..=dmax {
                        if let Some(s2) = score(left, right, u + dd, y, dd, c, win)
                            && rev.is_none_or(|(_, b)| better(c, s2, b))
                        {
                            rev = Some((dd, s2));
                        }
                    }
                    let (dr, s2) = rev?;
                    Some(dr as f64 + refine(dr, s2, &|dd| score(left, right, u + dd, y, dd, c, win)))
                };
                // The forward match lands at x - d - t: the reverse disparity there,
                // interpolated between its two pixels (see the crate docs).
                let u0 = x - d;
                let back = if t == 0.0 {
                    reverse(u0)
                } else {
                    let a = t.abs();
                    reverse(u0).zip(reverse(u0 - t.signum() as i64)).map(|(d0, d1)| (1.0 - a) * d0 + a * d1)
                };
                match back {
                    Some(b) if ((d as f64 + t - b).abs() as f32) <= tol => {}
                    _ => continue,
                }
            }
            if let Some(t) = params.min_texture {
                let mut sum = 0.0;
                let mut sq = 0.0;
                for j in -r..=r {
                    for i in -r..=r {
                        let v = left.get((x + i) as usize, (y + j) as usize) as f64;
                        sum += v;
                        sq += v * v;
                    }
                }
                let var = (sq / n - (sum / n) * (sum / n)).max(0.0);
                if var.sqrt() < t as f64 {
                    continue;
                }
            }
            if let Some(u) = params.uniqueness {
                let cost = |s: f64| if c.maximised() { 1.0 - s } else { s };
                let best = cost(s);
                let rival = (dmin..=dmax).filter(|dd| (dd - d).abs() > 1).any(|dd| {
                    score(left, right, x, y, dd, c, win).is_some_and(|s2| cost(s2) < best * (1.0 + u as f64))
                });
                if rival {
                    continue;
                }
            }
            let value = d as f64 + t;
            disparity.set(x as usize, y as usize, value as f32);
        }
    }
    Ok(Disparity { disparity, score: score_map })
}

/// Offset in `[-0.5, 0.5]` of the vertex of the parabola through `(-1, sm)`, `(0, s0)`,
/// `(1, sp)`; 0 when the three are collinear.
pub(crate) fn parabola(sm: f64, s0: f64, sp: f64) -> f32 {
    let den = sm - 2.0 * s0 + sp;
    if den == 0.0 || !den.is_finite() {
        return 0.0;
    }
    ((sm - sp) / (2.0 * den)).clamp(-0.5, 0.5) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identical_windows_are_perfect() {
        let img = GrayImage::from_fn(20, 20, |x, y| ((x * 37 + y * 91) % 251) as u8);
        for (c, best) in
            [(Criterion::C1Nssd, 0.0), (Criterion::C2Ncc, 1.0), (Criterion::C3Znssd, 0.0), (Criterion::C4Zncc, 1.0)]
        {
            let s = score(&img, &img, 10, 10, 0, c, 5).unwrap();
            assert!((s - best).abs() < 1e-12, "{c}: {s}");
        }
        // A shifted copy: right(x) = left(x + 3) so left x matches right x - 3.
        let right = GrayImage::from_fn(20, 20, |x, y| img.get((x + 3).min(19), y));
        assert!((score(&img, &right, 10, 10, 3, Criterion::C4Zncc, 5).unwrap() - 1.0).abs() < 1e-12);
        assert!(score(&img, &right, 1, 10, 0, Criterion::C4Zncc, 5).is_none());
        let flat = GrayImage::filled(20, 20, 7);
        assert!(score(&flat, &img, 10, 10, 0, Criterion::C4Zncc, 5).is_none());
        assert!(score(&flat, &img, 10, 10, 0, Criterion::C2Ncc, 5).is_some());
    }

    #[test]
    fn parabola_vertex() {
        // y = -(t - 0.25)^2 sampled at -1, 0, 1.
        let f = |t: f64| -(t - 0.25) * (t - 0.25);
        assert!((parabola(f(-1.0), f(0.0), f(1.0)) - 0.25).abs() < 1e-6);
        assert_eq!(parabola(1.0, 1.0, 1.0), 0.0);
    }
}
