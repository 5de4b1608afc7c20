//! Crater detection on a DEM by fitting a crater template.
//!
//! The template is a simple crater's radial height profile per unit of diameter D, at
//! `rho = r / R` (R = D/2): a parabolic bowl `-d + (d + h) rho^2` inside the rim and a
//! raised rim with ejecta falling off to two radii, `h w^2 / rho^3`, `w = 1 - (rho-1)^2`
//! (d = [`CraterParams::depth_ratio`], h = [`CraterParams::rim_ratio`]: 0.15 and 0.03,
//! fresh small Martian craters). A crater of freshness f is `f D` times the template.
//!
//! At a centre (x, y) and radius R the DEM's heights within `extent` radii are fitted by
//! least squares as `a + b dx + c dy + e (r/R)^2 + A D t(r / R)`: a local plane, an
//! isotropic quadratic, and the template. The score is the partial correlation of the
//! template with the heights given the plane and quadratic: the share of the variance
//! they leave that the template explains, square-rooted, negative for a dome (1: exactly
//! a crater of that size on a tilted or curved background). The quadratic takes what a
//! bowl alone explains, so a part of a larger crater's floor, or a hollow of the
//! background, does not score: the rim's break and the ejecta must be there. `A`
//! estimates the freshness.
//!
//! Search: radii in geometric steps of [`CraterParams::radius_step`] from
//! `min_diameter_m / 2`; for each radius, centres on the DEM's posts every
//! `max(1, R / (5 s))` posts, templates sampled on the posts with the same stride. A
//! candidate is a local maximum of the score among its 8 neighbours at that radius with
//! score >= `min_score` and freshness >= `min_freshness`. Candidates are refined by a
//! pattern search on (x, y, R) of the same fit with bilinear samples on a polar grid (12
//! radii x 32 angles, area-weighted), then kept in order of score unless one already
//! kept is within half the larger radius with radii within a factor 1.6.
//!
//! Samples on unknown posts are left out of a fit (never filled); a fit needs 90 % of
//! its samples known, and its centre's post known.

use nalgebra::{SMatrix, SVector};
use vap_dem::Dem;

use crate::layers::InputError;

/// Parameters of the crater detector.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CraterParams {
    /// Smallest diameter searched, metres (detections may come out a little smaller).
    pub min_diameter_m: f64,
    /// Largest diameter searched, metres (also bounded by the DEM's size).
    pub max_diameter_m: f64,
    /// Ratio between successive radii of the search.
    pub radius_step: f64,
    /// Fit window, in radii.
    pub extent: f64,
    /// Fresh crater depth / diameter of the template.
    pub depth_ratio: f64,
    /// Fresh rim height / diameter of the template.
    pub rim_ratio: f64,
    /// Least score (partial correlation of the template, see the module doc).
    pub min_score: f64,
    /// Least fitted freshness (template amplitude).
    pub min_freshness: f64,
}

impl Default for CraterParams {
    fn default() -> Self {
        Self {
            min_diameter_m: 8.0,
            max_diameter_m: 200.0,
            radius_step: 1.1,
            extent: 1.5,
            depth_ratio: 0.15,
            rim_ratio: 0.03,
            min_score: 0.6,
            min_freshness: 0.2,
        }
    }
}

impl CraterParams {
    /// Checks every field, naming the first bad one.
    pub fn validate(&self) -> Result<(), InputError> {
        use crate::layers::require_positive;
        require_positive("craters.min_diameter_m", self.min_diameter_m)?;
        require_positive("craters.depth_ratio", self.depth_ratio)?;
        require_positive("craters.rim_ratio", self.rim_ratio)?;
        require_positive("craters.min_freshness", self.min_freshness)?;
        let bad = |name, value, expected| Err(InputError::BadParameter { name, value, expected });
        if self.max_diameter_m.is_nan() || self.max_diameter_m < self.min_diameter_m {
            return bad("craters.max_diameter_m", self.max_diameter_m, ">= craters.min_diameter_m");
        }
        if !(self.radius_step > 1.0 && self.radius_step <= 2.0) {
            return bad("craters.radius_step", self.radius_step, "in (1, 2]");
        }
        if !(self.extent >= 1.2 && self.extent <= 2.0) {
            return bad("craters.extent", self.extent, "in [1.2, 2] radii");
        }
        if !(self.min_score > 0.0 && self.min_score < 1.0) {
            return bad("craters.min_score", self.min_score, "in (0, 1)");
        }
        Ok(())
    }

    /// The template at `rho = r / R`, per unit of diameter.
    pub fn template(&self, rho: f64) -> f64 {
        let (d, h) = (self.depth_ratio, self.rim_ratio);
        if rho < 1.0 {
            -d + (d + h) * rho * rho
        } else if rho < 2.0 {
            let w = 1.0 - (rho - 1.0) * (rho - 1.0);
            h * w * w / (rho * rho * rho)
        } else {
            0.0
        }
    }
}

/// A crater found on the DEM.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CraterFit {
    /// Centre, site frame, metres.
    pub x_m: f64,
    /// Centre, site frame, metres.
    pub y_m: f64,
    /// Rim-to-rim diameter, metres.
    pub diameter_m: f64,
    /// Partial correlation of the template with the heights (see the module doc).
    pub score: f64,
    /// Fitted freshness (template amplitude).
    pub freshness: f64,
}

impl CraterFit {
    /// Rim crest above the floor, metres: `(depth_ratio + rim_ratio) f D`.
    pub fn relief_m(&self, p: &CraterParams) -> f64 {
        (p.depth_ratio + p.rim_ratio) * self.freshness * self.diameter_m
    }
}

/// Weighted least-squares accumulator of `a + b dx + c dy + e q + A t`, with
/// `q = (dx^2 + dy^2) / R^2`.
#[derive(Default)]
struct Fit {
    ata: SMatrix<f64, 5, 5>,
    atz: SVector<f64, 5>,
    zz: f64,
    known: f64,
    total: f64,
}

impl Fit {
    fn add(&mut self, w: f64, dx: f64, dy: f64, q: f64, t: f64, z: Option<f64>) {
        self.total += w;
        let Some(z) = z else { return };
        let row = SVector::<f64, 5>::new(1.0, dx, dy, q, t);
        self.ata += w * row * row.transpose();
        self.atz += w * z * row;
        self.zz += w * z * z;
        self.known += w;
    }

    /// (score, amplitude of `t`) or `None` if too few samples or a singular system.
    fn solve(&self) -> Option<(f64, f64)> {
        if self.known < 0.9 * self.total || self.known <= 0.0 {
            return None;
        }
        // The null model (plane and isotropic quadratic) and the full fit: the
        // template's share of the variance the null model leaves, as a correlation.
        let full = self.ata.cholesky()?.solve(&self.atz);
        let null_ata = self.ata.fixed_view::<4, 4>(0, 0).into_owned();
        let null_atz = self.atz.fixed_rows::<4>(0).into_owned();
        let null = null_ata.cholesky()?.solve(&null_atz);
        let sse_null = self.zz - null.dot(&null_atz);
        let sse_full = self.zz - full.dot(&self.atz);
        if sse_null.is_nan() || sse_null <= 1e-12 * self.zz.max(1.0) {
            return None;
        }
        let r2 = ((sse_null - sse_full) / sse_null).clamp(0.0, 1.0);
        let amp = full[4];
        // A dome (negative amplitude) is not a crater.
        let score = if amp > 0.0 { r2.sqrt() } else { -r2.sqrt() };
        Some((score, amp))
    }
}

/// Offsets of the coarse template: posts within `extent R` with stride `q`.
struct Coarse {
    q: usize,
    samples: Vec<(i64, i64, f64, f64, f64, f64)>,
}

fn coarse(p: &CraterParams, spacing: f64, radius_m: f64) -> Coarse {
    let q = ((radius_m / (5.0 * spacing)).floor() as usize).max(1);
    let step = q as f64 * spacing;
    let reach_steps = (p.extent * radius_m / step).floor() as i64;
    let mut samples = Vec::new();
    for j in -reach_steps..=reach_steps {
        for i in -reach_steps..=reach_steps {
            let (dx, dy) = (i as f64 * step, j as f64 * step);
            let r = dx.hypot(dy);
            if r <= p.extent * radius_m {
                let rho = r / radius_m;
                let t = p.template(rho) * 2.0 * radius_m;
                samples.push((i * q as i64, j * q as i64, dx, dy, rho * rho, t));
            }
        }
    }
    Coarse { q, samples }
}

fn coarse_fit(dem: &Dem, c: &Coarse, col: i64, row: i64) -> Option<(f64, f64)> {
    let (w, h) = (dem.width() as i64, dem.height() as i64);
    let z = |cc: i64, rr: i64| -> Option<f64> {
        if cc < 0 || rr < 0 || cc >= w || rr >= h {
            return None;
        }
        let v = dem.heights()[(rr * w + cc) as usize];
        (!v.is_nan()).then_some(f64::from(v))
    };
    z(col, row)?;
    let mut fit = Fit::default();
    for &(dc, dr, dx, dy, q, t) in &c.samples {
        fit.add(1.0, dx, dy, q, t, z(col + dc, row + dr));
    }
    fit.solve()
}

/// The polar fit at (x, y, R) with bilinear samples: (score, freshness). The template
/// column is `D t(rho)`, so its amplitude is the freshness.
fn polar_fit(dem: &Dem, p: &CraterParams, x: f64, y: f64, radius_m: f64) -> Option<(f64, f64)> {
    const NR: usize = 12;
    const NA: usize = 32;
    let (cc, rr) = dem.grid_coords(x, y);
    dem.get(cc.round().max(0.0) as usize, rr.round().max(0.0) as usize).filter(|z| !z.is_nan())?;
    let mut fit = Fit::default();
    for i in 0..NR {
        let rho = (i as f64 + 0.5) / NR as f64 * p.extent;
        let t = p.template(rho) * 2.0 * radius_m;
        for k in 0..NA {
            let a = (k as f64 + 0.5 * (i % 2) as f64) * std::f64::consts::TAU / NA as f64;
            let (dx, dy) = (rho * radius_m * a.cos(), rho * radius_m * a.sin());
            fit.add(rho, dx, dy, rho * rho, t, dem.sample(x + dx, y + dy));
        }
    }
    let (score, amp) = fit.solve()?;
    Some((score, amp))
}

/// The fit of a crater of diameter `diameter_m` centred at (x, y) (the refinement's polar
/// fit, see the module documentation): `(score, freshness)`, `None` when too few of its
/// samples are known.
pub fn crater_fit_at(dem: &Dem, p: &CraterParams, x: f64, y: f64, diameter_m: f64) -> Option<(f64, f64)> {
    polar_fit(dem, p, x, y, 0.5 * diameter_m)
}

/// Refines (x, y, R) by a pattern search on the polar fit's score.
fn refine(dem: &Dem, p: &CraterParams, start: CraterFit, step_m: f64) -> Option<CraterFit> {
    let eval = |x: f64, y: f64, d: f64| polar_fit(dem, p, x, y, 0.5 * d);
    let (mut x, mut y, mut d) = (start.x_m, start.y_m, start.diameter_m);
    let (mut best, mut fresh) = eval(x, y, d)?;
    let (mut sxy, mut sd) = (step_m.max(0.5 * dem.spacing()), 0.05 * d);
    let min_step = 0.05 * dem.spacing();
    for _ in 0..80 {
        let mut moved = false;
        for (ddx, ddy, ddd) in
            [(sxy, 0.0, 0.0), (-sxy, 0.0, 0.0), (0.0, sxy, 0.0), (0.0, -sxy, 0.0), (0.0, 0.0, sd), (0.0, 0.0, -sd)]
        {
            let (nx, ny, nd) = (x + ddx, y + ddy, d + ddd);
            if nd < 0.5 * p.min_diameter_m {
                continue;
            }
            if let Some((s, f)) = eval(nx, ny, nd)
                && s > best
            {
                (x, y, d, best, fresh) = (nx, ny, nd, s, f);
                moved = true;
            }
        }
        if !moved {
            sxy *= 0.5;
            sd *= 0.5;
            if sxy < min_step {
                break;
            }
        }
    }
    Some(CraterFit { x_m: x, y_m: y, diameter_m: d, score: best, freshness: fresh })
}

/// Keeps fits in order of score, dropping one near a kept fit of similar size.
fn suppress(mut fits: Vec<CraterFit>) -> Vec<CraterFit> {
    fits.sort_by(|a, b| b.score.total_cmp(&a.score).then(a.x_m.total_cmp(&b.x_m)).then(a.y_m.total_cmp(&b.y_m)));
    let mut kept: Vec<CraterFit> = Vec::new();
    for f in fits {
        let clash = kept.iter().any(|k| {
            let ratio = k.diameter_m.max(f.diameter_m) / k.diameter_m.min(f.diameter_m);
            let dist = (k.x_m - f.x_m).hypot(k.y_m - f.y_m);
            ratio < 1.6 && dist < 0.25 * k.diameter_m.max(f.diameter_m)
        });
        if !clash {
            kept.push(f);
        }
    }
    kept
}

/// Finds the craters of a DEM (see the module documentation), best score first.
pub fn find_craters(dem: &Dem, p: &CraterParams) -> Result<Vec<CraterFit>, InputError> {
    use rayon::prelude::*;
    p.validate()?;
    crate::layers::require_known(dem)?;
    let s = dem.spacing();
    let side = (dem.width().min(dem.height()) - 1) as f64 * s;
    let max_r = (0.5 * p.max_diameter_m).min(side / (2.0 * p.extent));
    let mut radii = Vec::new();
    let mut r = 0.5 * p.min_diameter_m;
    while r <= max_r {
        radii.push(r);
        r *= p.radius_step;
    }
    let mut candidates = Vec::new();
    for &radius in &radii {
        let c = coarse(p, s, radius);
        let q = c.q as i64;
        let (w, h) = (dem.width() as i64, dem.height() as i64);
        // Centres on a lattice of stride q; the fit may reach past the edges (unknown).
        let nx = (w + q - 1) / q;
        let ny = (h + q - 1) / q;
        let scores: Vec<Option<(f64, f64)>> = (0..nx * ny)
            .into_par_iter()
            .map(|k| {
                let (i, j) = (k % nx, k / nx);
                coarse_fit(dem, &c, i * q, j * q)
            })
            .collect();
        let at = |i: i64, j: i64| -> Option<(f64, f64)> {
            if i < 0 || j < 0 || i >= nx || j >= ny { None } else { scores[(j * nx + i) as usize] }
        };
        for j in 0..ny {
            for i in 0..nx {
                let Some((score, amp)) = at(i, j) else { continue };
                if score < p.min_score || amp < p.min_freshness {
                    continue;
                }
                let local_max = (-1..=1).all(|dj| {
                    (-1..=1).all(|di| (di == 0 && dj == 0) || at(i + di, j + dj).is_none_or(|(o, _)| o <= score))
                });
                if local_max {
                    let (x, y) = dem.post_xy((i * q) as usize, (j * q) as usize);
                    candidates.push((
                        CraterFit { x_m: x, y_m: y, diameter_m: 2.0 * radius, score, freshness: amp },
                        q as f64 * s,
                    ));
                }
            }
        }
    }
    let refined: Vec<CraterFit> = candidates
        .par_iter()
        .filter_map(|&(c, step)| refine(dem, p, c, step))
        .filter(|f| f.score >= p.min_score && f.freshness >= p.min_freshness)
        .collect();
    Ok(suppress(refined))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A DEM with craters of the template's own shape on a tilted plane.
    fn cratered(craters: &[(f64, f64, f64, f64)], p: &CraterParams) -> Dem {
        Dem::from_fn(-60.0, -60.0, 1.0, 121, 121, |x, y| {
            let mut z = 0.05 * x - 0.03 * y + 100.0;
            for &(cx, cy, d, f) in craters {
                let r = (x - cx).hypot(y - cy);
                z += f * d * p.template(r / (0.5 * d));
            }
            z as f32
        })
        .unwrap()
    }

    #[test]
    fn template_is_a_bowl_with_a_raised_rim() {
        let p = CraterParams::default();
        assert!((p.template(0.0) + 0.15).abs() < 1e-12);
        assert!((p.template(1.0) - 0.03).abs() < 1e-12);
        assert!(p.template(1.5) > 0.0 && p.template(1.5) < 0.03);
        assert_eq!(p.template(2.0), 0.0);
    }

    #[test]
    fn craters_of_known_size_are_found_where_they_are() {
        let p = CraterParams::default();
        let truth = [(-20.3, 15.6, 12.0, 0.8), (18.7, -10.2, 24.0, 0.5), (10.4, 30.9, 9.0, 1.0)];
        let dem = cratered(&truth, &p);
        let found = find_craters(&dem, &p).unwrap();
        assert_eq!(found.len(), truth.len(), "{found:?}");
        for &(cx, cy, d, f) in &truth {
            let m = found
                .iter()
                .find(|k| (k.x_m - cx).hypot(k.y_m - cy) < 1.0)
                .unwrap_or_else(|| panic!("({cx}, {cy}) not found in {found:?}"));
            assert!((m.x_m - cx).hypot(m.y_m - cy) < 0.3, "{m:?}");
            assert!((m.diameter_m / d - 1.0).abs() < 0.05, "{m:?} vs {d}");
            assert!((m.freshness - f).abs() < 0.1, "{m:?} vs {f}");
            assert!(m.score > 0.95, "{m:?}");
        }
    }

    #[test]
    fn a_plane_and_a_dome_hold_no_crater() {
        let p = CraterParams::default();
        let plane = cratered(&[], &p);
        assert!(find_craters(&plane, &p).unwrap().is_empty());
        // An inverted crater (a dome with a moat) fits with a negative amplitude.
        let dome = cratered(&[(0.0, 0.0, 20.0, -0.8)], &p);
        assert!(find_craters(&dome, &p).unwrap().is_empty());
    }

    #[test]
    fn a_crater_half_in_a_hole_is_not_guessed() {
        let p = CraterParams::default();
        let mut dem = cratered(&[(0.0, 0.0, 16.0, 0.8)], &p);
        // Unknown posts over the crater's western half.
        for row in 0..dem.height() {
            for col in 0..=60 {
                dem.set(col, row, f32::NAN);
            }
        }
        assert!(find_craters(&dem, &p).unwrap().is_empty());
    }
}
