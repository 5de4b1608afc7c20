//! The paper's parameter study (its Figure 7): every criterion at every window size,
//! scored against ground truth.

use serde::Serialize;

use crate::error::VisionError;
use crate::eval::{EvalParams, evaluate};
use crate::image::{FloatMap, GrayImage};
use crate::params::{Criterion, MatchParams};

/// One (criterion, window) point of the sweep.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct SweepRow {
    /// Criterion number (1..4).
    pub criterion: u8,
    /// Criterion name.
    pub name: &'static str,
    /// Window side.
    pub window: usize,
    /// % of scored pixels with a validated disparity.
    pub density_percent: f64,
    /// % of validated scored pixels with error > 1 px.
    pub bad1_percent: f64,
    /// Mean absolute error over validated scored pixels, px.
    pub mean_abs_error: f64,
    /// The paper's measure: % of the K reference points correlated.
    pub k_correlated_percent: f64,
    /// The paper's measure: mean error on the correlated reference points, px.
    pub k_mean_error: f64,
    /// The paper's measure: % of the K points correlated within 1 px.
    pub k_under_one_percent: f64,
}

/// Runs every `(criterion, window)` of `grid = (criteria, windows)`, calling `progress(done, total, &row)` after each point.
pub fn sweep(
    left: &GrayImage,
    right: &GrayImage,
    truth: &FloatMap,
    base: &MatchParams,
    eval: &EvalParams,
    grid: (&[Criterion], &[usize]),
    mut progress: impl FnMut(usize, usize, &SweepRow),
) -> Result<Vec<SweepRow>, VisionError> {
    let (criteria, windows) = grid;
    let total = criteria.len() * windows.len();
    let mut rows = Vec::with_capacity(total);
    for &c in criteria {
        for &w in windows {
            let p = MatchParams { criterion: c, window: w, ..base.clone() };
            let d = crate::match_pair(left, right, &p)?;
            let e = evaluate(&d.disparity, truth, eval)?;
            let row = SweepRow {
                criterion: c.number(),
                name: c.name(),
                window: w,
                density_percent: e.density_percent,
                bad1_percent: e.bad1_percent,
                mean_abs_error: e.mean_abs_error,
                k_correlated_percent: e.reference.correlated_percent,
                k_mean_error: e.reference.mean_error,
                k_under_one_percent: e.reference.under_one_pixel_percent,
            };
            progress(rows.len() + 1, total, &row);
            rows.push(row);
        }
    }
    Ok(rows)
}

/// The sweep as CSV text with a header line.
pub fn to_csv(rows: &[SweepRow]) -> String {
    let mut s = String::from(
        "criterion,name,window,density_percent,bad1_percent,mean_abs_error,k_correlated_percent,k_mean_error,k_under_one_percent\n",
    );
    for r in rows {
        s.push_str(&format!(
            "{},{},{},{:.3},{:.3},{:.4},{:.2},{:.4},{:.2}\n",
            r.criterion,
            r.name,
            r.window,
            r.density_percent,
            r.bad1_percent,
            r.mean_abs_error,
            r.k_correlated_percent,
            r.k_mean_error,
            r.k_under_one_percent
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::textured_pair;

    #[test]
    fn sweep_scores_each_point() {
        let (l, r) = textured_pair(64, 48, 10, 2);
        // Truth of the generated pair is not known exactly; use the 7x7 result as truth
        // and check that the sweep reproduces it at 7x7.
        let base = MatchParams { max_disparity: 9, threads: 1, ..MatchParams::default() };
        let truth = crate::match_pair(&l, &r, &base).unwrap().disparity;
        let mut seen = 0;
        let rows = sweep(
            &l,
            &r,
            &truth,
            &base,
            &EvalParams { border: 4, ..EvalParams::default() },
            (&[Criterion::C4Zncc], &[3, 7]),
            |_, total, _| {
                seen += 1;
                assert_eq!(total, 2)
            },
        )
        .unwrap();
        assert_eq!(seen, 2);
        assert_eq!(rows[1].bad1_percent, 0.0);
        assert_eq!(rows[1].density_percent, 100.0);
        let csv = to_csv(&rows);
        assert_eq!(csv.lines().count(), 3);
        assert!(csv.lines().nth(2).unwrap().starts_with("4,zncc,7,100.000,0.000"));
    }
}
