//! A DEM against a reference DEM (the simulator's truth, for evaluation only: this
//! module knows nothing of the simulator, only two grids).
//!
//! The footprint is the DEM's posts inside the optional region whose reference height is
//! known (the reference is sampled bilinearly at the post, exactly the reference's own
//! height when the posts coincide). Over the footprint: `valid_fraction` = posts with a
//! height / footprint posts; over the valid posts, with `e = dem - reference`:
//! `rmse_m = sqrt(mean e^2)`, `median_abs_m` and `p95_abs_m` (nearest-rank quantiles of
//! `|e|`), `bias_m = mean e`.

use serde::{Deserialize, Serialize};
use vap_dem::Dem;

use super::quantile;

/// An axis-aligned region of the site frame, metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Region {
    /// West edge.
    pub x_min: f64,
    /// South edge.
    pub y_min: f64,
    /// East edge.
    pub x_max: f64,
    /// North edge.
    pub y_max: f64,
}

impl Region {
    /// True when `(x, y)` is inside (edges included).
    pub fn contains(&self, x: f64, y: f64) -> bool {
        (self.x_min..=self.x_max).contains(&x) && (self.y_min..=self.y_max).contains(&y)
    }
}

/// Errors of the evaluation.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EvalError {
    /// No post of the DEM has a known reference height (in the region).
    #[error("the DEM and the reference have no common footprint{0}")]
    NoFootprint(String),
    /// The DEM has no height in the common footprint.
    #[error("the DEM is all NaN over the common footprint ({0} posts)")]
    AllNan(usize),
}

/// Errors of a DEM against a reference, over the common footprint.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DemErrors {
    /// Root mean square of `dem - reference`, metres.
    pub rmse_m: f64,
    /// Median of `|dem - reference|`, metres.
    pub median_abs_m: f64,
    /// 95th percentile of `|dem - reference|`, metres.
    pub p95_abs_m: f64,
    /// Mean of `dem - reference`, metres.
    pub bias_m: f64,
    /// Posts with a height over posts of the footprint.
    pub valid_fraction: f64,
    /// Posts of the footprint.
    pub footprint_posts: usize,
    /// Posts with a height in the footprint.
    pub valid_posts: usize,
}

/// Evaluates `dem` against `reference` over the footprint (optionally within `region`).
pub fn evaluate(dem: &Dem, reference: &Dem, region: Option<&Region>) -> Result<DemErrors, EvalError> {
    evaluate_where(dem, reference, region, |_, _| true)
}

/// [`evaluate`] restricted to the posts where `keep(x, y)` (a class of ground, say).
pub fn evaluate_where(
    dem: &Dem,
    reference: &Dem,
    region: Option<&Region>,
    keep: impl Fn(f64, f64) -> bool,
) -> Result<DemErrors, EvalError> {
    let mut errors = Vec::new();
    let mut footprint = 0usize;
    for row in 0..dem.height() {
        for col in 0..dem.width() {
            let (x, y) = dem.post_xy(col, row);
            if region.is_some_and(|r| !r.contains(x, y)) || !keep(x, y) {
                continue;
            }
            let Some(t) = reference.sample(x, y) else { continue };
            footprint += 1;
            let z = dem.get(col, row).unwrap_or(f32::NAN);
            if z.is_finite() {
                errors.push(z as f64 - t);
            }
        }
    }
    if footprint == 0 {
        let inside = region.map_or(String::new(), |r| format!(" inside {r:?}"));
        return Err(EvalError::NoFootprint(inside));
    }
    if errors.is_empty() {
        return Err(EvalError::AllNan(footprint));
    }
    let n = errors.len() as f64;
    let bias_m = errors.iter().sum::<f64>() / n;
    let rmse_m = (errors.iter().map(|e| e * e).sum::<f64>() / n).sqrt();
    let mut abs: Vec<f64> = errors.iter().map(|e| e.abs()).collect();
    Ok(DemErrors {
        rmse_m,
        median_abs_m: quantile(&mut abs, 0.5),
        p95_abs_m: quantile(&mut abs, 0.95),
        bias_m,
        valid_fraction: errors.len() as f64 / footprint as f64,
        footprint_posts: footprint,
        valid_posts: errors.len(),
    })
}

/// `dem - reference` at every post of `dem` (NaN where either is unknown).
pub fn error_map(dem: &Dem, reference: &Dem) -> Dem {
    let mut out = dem.clone();
    for row in 0..dem.height() {
        for col in 0..dem.width() {
            let (x, y) = dem.post_xy(col, row);
            let z = dem.get(col, row).unwrap_or(f32::NAN) as f64;
            let e = reference.sample(x, y).map_or(f64::NAN, |t| z - t);
            out.set(col, row, e as f32);
        }
    }
    out
}

/// The posts of `dem` inside `region` (the smallest sub-grid holding them), `None` when
/// none is.
pub fn crop(dem: &Dem, region: &Region) -> Option<Dem> {
    let s = dem.spacing();
    let (ox, oy) = dem.origin();
    let c0 = ((region.x_min - ox) / s).ceil().max(0.0) as usize;
    let r0 = ((region.y_min - oy) / s).ceil().max(0.0) as usize;
    let c1 = (((region.x_max - ox) / s).floor() as i64).min(dem.width() as i64 - 1);
    let r1 = (((region.y_max - oy) / s).floor() as i64).min(dem.height() as i64 - 1);
    if c1 < c0 as i64 || r1 < r0 as i64 {
        return None;
    }
    let (w, h) = (c1 as usize - c0 + 1, r1 as usize - r0 + 1);
    let (x0, y0) = dem.post_xy(c0, r0);
    let heights =
        (0..h).flat_map(|r| (0..w).map(move |c| (c, r))).map(|(c, r)| dem.get(c0 + c, r0 + r).unwrap_or(f32::NAN));
    Dem::from_heights(x0, y0, s, w, h, heights.collect()).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn figures_computed_by_hand() {
        // Reference: flat 10 m on a 3x3 grid (posts at 0, 1, 2). DEM on the same posts:
        // errors +1, -1, +2, 0 and five unknown (NaN) posts.
        let reference = Dem::from_heights(0.0, 0.0, 1.0, 3, 3, vec![10.0; 9]).unwrap();
        let n = f32::NAN;
        let dem = Dem::from_heights(0.0, 0.0, 1.0, 3, 3, vec![11.0, 9.0, 12.0, 10.0, n, n, n, n, n]).unwrap();
        let e = evaluate(&dem, &reference, None).unwrap();
        assert_eq!((e.footprint_posts, e.valid_posts), (9, 4));
        assert!((e.valid_fraction - 4.0 / 9.0).abs() < 1e-12);
        assert!((e.bias_m - 0.5).abs() < 1e-12, "(1 - 1 + 2 + 0) / 4");
        assert!((e.rmse_m - 1.5f64.sqrt()).abs() < 1e-12, "sqrt((1 + 1 + 4 + 0) / 4)");
        // |e| sorted 0, 1, 1, 2: nearest rank of 1.5 is index 2 -> 1; of 2.85 is 3 -> 2.
        assert_eq!(e.median_abs_m, 1.0);
        assert_eq!(e.p95_abs_m, 2.0);
        // The region keeps the southern row only; a DEM outside the reference has no footprint.
        let south = Region { x_min: -1.0, y_min: -0.5, x_max: 5.0, y_max: 0.5 };
        let e = evaluate(&dem, &reference, Some(&south)).unwrap();
        assert_eq!((e.footprint_posts, e.valid_posts, e.bias_m), (3, 3, 2.0 / 3.0));
        let far = Dem::from_heights(100.0, 0.0, 1.0, 3, 3, vec![1.0; 9]).unwrap();
        assert!(matches!(evaluate(&far, &reference, None), Err(EvalError::NoFootprint(_))));
        let none = Dem::new(0.0, 0.0, 1.0, 3, 3).unwrap();
        assert_eq!(evaluate(&none, &reference, None), Err(EvalError::AllNan(9)));
        let c = crop(&dem, &south).unwrap();
        assert_eq!((c.width(), c.height(), c.heights()), (3, 1, &[11.0, 9.0, 12.0][..]));
        assert!(crop(&dem, &Region { x_min: 5.0, y_min: 0.0, x_max: 6.0, y_max: 1.0 }).is_none());
        let map = error_map(&dem, &reference);
        assert_eq!(map.get(2, 0), Some(2.0));
        assert!(map.get(1, 1).unwrap().is_nan());
    }
}
