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
//! kept is within half the larger radius with radii within a factor 1.6. The centre is
//! then taken from the **rim**: on 48 rays the crest (highest point, the fit's plane
//! removed) between 0.7 and 1.3 radii, a least-squares circle through the crests,
//! refitted without those more than 0.1 radius off it (where a neighbour disturbs the
//! rim); it replaces the template's centre when 60 % of the rays agree and it lies
//! within 0.15 D of it.
//!
//! Two rounds: after the search on the DEM, the fitted relief of the craters found
//! (their templates, no background) is subtracted and the search runs again on that
//! residual (craters hidden by an overlapping one); then every crater is refitted once
//! on the DEM with its overlapping neighbours' relief subtracted.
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
        self.solve_full().map(|(score, c)| (score, c[4]))
    }

    /// (score, the full fit's coefficients `a, b, c, e, A`).
    fn solve_full(&self) -> Option<(f64, SVector<f64, 5>)> {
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
        Some((score, full))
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
    let z = |cc: i64, rr: i64| super::known_post(dem, cc, rr);
    z(col, row)?;
    let mut fit = Fit::default();
    for &(dc, dr, dx, dy, q, t) in &c.samples {
        fit.add(1.0, dx, dy, q, t, z(col + dc, row + dr));
    }
    fit.solve()
}

/// The polar fit at (x, y, R) with bilinear samples: (score, the full fit's
/// coefficients). The template column is `D t(rho)`, so its amplitude is the freshness.
fn polar_fit_full(dem: &Dem, p: &CraterParams, x: f64, y: f64, radius_m: f64) -> Option<(f64, SVector<f64, 5>)> {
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
    fit.solve_full()
}

/// (score, freshness) of the polar fit.
fn polar_fit(dem: &Dem, p: &CraterParams, x: f64, y: f64, radius_m: f64) -> Option<(f64, f64)> {
    polar_fit_full(dem, p, x, y, radius_m).map(|(s, c)| (s, c[4]))
}

/// The rim circle of a fitted crater: on 48 rays from its centre, the crest (highest
/// point once the fit's plane is removed) between 0.7 and 1.3 radii, refined by a
/// parabola; a least-squares circle through the crests, refitted without the crests
/// more than 0.1 radius off it (a neighbouring crater's, say). `None` when under 60 %
/// of the rays give a crest kept.
fn rim_circle(dem: &Dem, p: &CraterParams, f: &CraterFit) -> Option<(f64, f64, f64)> {
    const RAYS: usize = 48;
    const STEPS: usize = 31;
    let r = 0.5 * f.diameter_m;
    let (_, coef) = polar_fit_full(dem, p, f.x_m, f.y_m, r)?;
    let (gx, gy) = (coef[1], coef[2]);
    let mut crests = Vec::with_capacity(RAYS);
    for k in 0..RAYS {
        let (sa, ca) = (k as f64 * std::f64::consts::TAU / RAYS as f64).sin_cos();
        let prof: Vec<Option<f64>> = (0..STEPS)
            .map(|i| {
                let rho = 0.7 + 0.6 * i as f64 / (STEPS - 1) as f64;
                let (dx, dy) = (rho * r * ca, rho * r * sa);
                dem.sample(f.x_m + dx, f.y_m + dy).map(|z| z - gx * dx - gy * dy)
            })
            .collect();
        let Some(prof) = prof.into_iter().collect::<Option<Vec<f64>>>() else { continue };
        let (imax, _) = prof.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1))?;
        if imax == 0 || imax == STEPS - 1 {
            continue;
        }
        let (zm, z0, zp) = (prof[imax - 1], prof[imax], prof[imax + 1]);
        let den = zm - 2.0 * z0 + zp;
        let off = if den < 0.0 { (0.5 * (zm - zp) / den).clamp(-0.5, 0.5) } else { 0.0 };
        let rho = 0.7 + 0.6 * (imax as f64 + off) / (STEPS - 1) as f64;
        crests.push((f.x_m + rho * r * ca, f.y_m + rho * r * sa));
    }
    let mut kept = crests.clone();
    let mut circle = None;
    for _ in 0..3 {
        if (kept.len() as f64) < 0.6 * RAYS as f64 {
            return None;
        }
        let c = fit_circle(&kept)?;
        kept = crests.iter().copied().filter(|&(x, y)| ((x - c.0).hypot(y - c.1) - c.2).abs() <= 0.1 * r).collect();
        circle = Some(c);
    }
    if (kept.len() as f64) < 0.6 * RAYS as f64 {
        return None;
    }
    circle
}

/// Least-squares circle (Kasa) through points: (x, y, radius).
fn fit_circle(pts: &[(f64, f64)]) -> Option<(f64, f64, f64)> {
    let n = pts.len() as f64;
    let (mx, my) = pts.iter().fold((0.0, 0.0), |a, &(x, y)| (a.0 + x / n, a.1 + y / n));
    let mut ata = nalgebra::Matrix3::<f64>::zeros();
    let mut atb = nalgebra::Vector3::<f64>::zeros();
    for &(x, y) in pts {
        let (u, v) = (x - mx, y - my);
        let row = nalgebra::Vector3::new(u, v, 1.0);
        ata += row * row.transpose();
        atb += row * (u * u + v * v);
    }
    let sol = ata.cholesky()?.solve(&atb);
    let (cu, cv) = (0.5 * sol[0], 0.5 * sol[1]);
    let r2 = sol[2] + cu * cu + cv * cv;
    (r2 > 0.0).then(|| (mx + cu, my + cv, r2.sqrt()))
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
    let fit = CraterFit { x_m: x, y_m: y, diameter_m: d, score: best, freshness: fresh };
    // The rim circle, when it agrees with the template's fit, gives the centre (its
    // radius is biased outwards by the crest's sampling: the diameter stays the fit's).
    match rim_circle(dem, p, &fit) {
        Some((cx, cy, cr)) if (cx - x).hypot(cy - y) <= 0.15 * d && (2.0 * cr / d - 1.0).abs() <= 0.15 => {
            let (score, fresh) = polar_fit(dem, p, cx, cy, 0.5 * d)?;
            Some(CraterFit { x_m: cx, y_m: cy, diameter_m: d, score, freshness: fresh })
        }
        _ => Some(fit),
    }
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

/// One search of the DEM: candidates, refinement, suppression.
fn search(dem: &Dem, p: &CraterParams) -> Vec<CraterFit> {
    use rayon::prelude::*;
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
    suppress(refined)
}

/// The fitted template of `f` (its crater's own relief, no background) at (x, y).
fn crater_relief(p: &CraterParams, f: &CraterFit, x: f64, y: f64) -> f64 {
    let r = 0.5 * f.diameter_m;
    f.freshness * f.diameter_m * p.template((x - f.x_m).hypot(y - f.y_m) / r)
}

/// The posts of `dem` within `half` metres of (x, y), with the relief of `others`
/// removed (unknown posts stay unknown).
fn residual_crop(dem: &Dem, p: &CraterParams, x: f64, y: f64, half: f64, others: &[&CraterFit]) -> Option<Dem> {
    let s = dem.spacing();
    let (gc, gr) = dem.grid_coords(x, y);
    let n = (half / s).ceil();
    let c0 = (gc - n).floor().max(0.0) as usize;
    let r0 = (gr - n).floor().max(0.0) as usize;
    let c1 = ((gc + n).ceil() as usize).min(dem.width() - 1);
    let r1 = ((gr + n).ceil() as usize).min(dem.height() - 1);
    if c1 <= c0 || r1 <= r0 {
        return None;
    }
    let (ox, oy) = dem.post_xy(c0, r0);
    let mut heights = Vec::with_capacity((c1 - c0 + 1) * (r1 - r0 + 1));
    for row in r0..=r1 {
        for col in c0..=c1 {
            let (px, py) = dem.post_xy(col, row);
            let z = f64::from(dem.get(col, row)?);
            heights.push((z - others.iter().map(|o| crater_relief(p, o, px, py)).sum::<f64>()) as f32);
        }
    }
    Dem::from_heights(ox, oy, s, c1 - c0 + 1, r1 - r0 + 1, heights).ok()
}

/// Finds the craters of a DEM (see the module documentation), best score first.
///
/// Two rounds: the search on the DEM, then the search on the DEM with the relief of the
/// craters found removed (craters hidden by overlapping ones); then every crater is
/// refitted once on the DEM with the relief of its overlapping neighbours removed.
pub fn find_craters(dem: &Dem, p: &CraterParams) -> Result<Vec<CraterFit>, InputError> {
    p.validate()?;
    crate::layers::require_known(dem)?;
    let mut all = search(dem, p);
    for _ in 0..ROUNDS - 1 {
        let mut more = all.clone();
        more.extend(search(&without_relief(dem, p, &all), p));
        all = refit(dem, p, &suppress(more));
    }
    Ok(all)
}

/// Search rounds: the first on the DEM, each next on the DEM without the relief found.
const ROUNDS: usize = 2;

/// The DEM with the relief of `craters` removed.
fn without_relief(dem: &Dem, p: &CraterParams, craters: &[CraterFit]) -> Dem {
    use rayon::prelude::*;
    let mut residual = dem.clone();
    let w = dem.width();
    residual.heights_mut().par_chunks_mut(w).enumerate().for_each(|(row, line)| {
        for (col, z) in line.iter_mut().enumerate() {
            let (x, y) = dem.post_xy(col, row);
            *z -= craters.iter().map(|f| crater_relief(p, f, x, y)).sum::<f64>() as f32;
        }
    });
    residual
}

/// Every crater refitted once on the DEM without its overlapping neighbours' relief.
fn refit(dem: &Dem, p: &CraterParams, all: &[CraterFit]) -> Vec<CraterFit> {
    use rayon::prelude::*;
    let refitted: Vec<CraterFit> = all
        .par_iter()
        .enumerate()
        .filter_map(|(k, f)| {
            let reach = p.extent * 0.5 * f.diameter_m * 1.3;
            let others: Vec<&CraterFit> = all
                .iter()
                .enumerate()
                .filter(|&(j, o)| j != k && (o.x_m - f.x_m).hypot(o.y_m - f.y_m) < reach + o.diameter_m)
                .map(|(_, o)| o)
                .collect();
            if others.is_empty() {
                return Some(*f);
            }
            let crop = residual_crop(dem, p, f.x_m, f.y_m, reach + dem.spacing(), &others)?;
            refine(&crop, p, *f, 0.1 * f.diameter_m)
        })
        .filter(|f| f.score >= p.min_score && f.freshness >= p.min_freshness)
        .collect();
    suppress(refitted)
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
