//! Evaluation against ground truth: the Middlebury measures and the paper's K reference
//! points.
//!
//! A pixel is *scored* when it has a known truth value (finite, and non-zero in the
//! 8-bit encodings, see [`truth_from_gray`]), lies at least `border` pixels from every
//! edge, and is non-zero in the mask if one is given. Over the scored pixels:
//!
//! - `density_percent`: % with a validated (finite) disparity;
//! - `bad1_percent`, `bad2_percent`: % of validated scored pixels whose absolute error
//!   exceeds 1 px, 2 px;
//! - `mean_abs_error`, `rms_error`: over validated scored pixels.
//!
//! The paper's measure: `K` reference points (default 200) drawn without replacement,
//! with a seeded generator, among the scored pixels: % correlated (validated), mean
//! absolute error over the correlated ones, and % of the K points correlated with an
//! error under one pixel (the paper's "an error value under the pixel is found for 90 %
//! of the 200 marked points").

use serde::Serialize;

use crate::error::VisionError;
use crate::image::{FloatMap, GrayImage};

/// Converts an 8-bit ground-truth image to disparities: `value / scale`, 0 = unknown (NaN).
pub fn truth_from_gray(img: &GrayImage, scale: f32) -> Result<FloatMap, VisionError> {
    if !(scale > 0.0 && scale.is_finite()) {
        return Err(VisionError::InvalidParameter(format!("truth scale {scale} must be a positive number")));
    }
    Ok(FloatMap {
        width: img.width,
        height: img.height,
        data: img.data.iter().map(|&v| if v == 0 { f32::NAN } else { v as f32 / scale }).collect(),
    })
}

/// Reads a ground-truth disparity file: PFM (disparities in pixels, divided by `scale`
/// unless it is 1), or any other image read as 8-bit grey ([`truth_from_gray`]: `value /
/// scale`, 0 = unknown). The extension `.pfm` (any case) chooses PFM. `scale` must be a
/// positive number.
pub fn read_truth(path: impl AsRef<std::path::Path>, scale: f32) -> Result<FloatMap, VisionError> {
    let path = path.as_ref();
    if !(scale > 0.0 && scale.is_finite()) {
        return Err(VisionError::InvalidParameter(format!("truth scale {scale} must be a positive number")));
    }
    if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("pfm")) {
        let mut m = crate::io::read_pfm(path)?;
        if scale != 1.0 {
            m.data.iter_mut().for_each(|v| *v /= scale);
        }
        Ok(m)
    } else {
        truth_from_gray(&crate::io::read_gray(path)?, scale)
    }
}

/// How to score.
#[derive(Clone, Debug)]
pub struct EvalParams {
    /// Pixels closer than this to an edge are not scored.
    pub border: usize,
    /// Only pixels non-zero here are scored (e.g. the non-occluded mask).
    pub mask: Option<GrayImage>,
    /// Number of reference points for the paper's measure.
    pub reference_points: usize,
    /// Seed of the reference-point draw.
    pub seed: u64,
}

impl Default for EvalParams {
    fn default() -> Self {
        Self { border: 12, mask: None, reference_points: 200, seed: 1992 }
    }
}

/// The paper's measure on K reference points.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct ReferencePoints {
    /// Points drawn (fewer than asked if there are not enough scored pixels).
    pub k: usize,
    /// % of the points with a validated disparity.
    pub correlated_percent: f64,
    /// Mean absolute error over the correlated points, px (NaN if none).
    pub mean_error: f64,
    /// % of the K points that are correlated with an error under 1 px.
    pub under_one_pixel_percent: f64,
}

/// The result of [`evaluate`].
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Evaluation {
    /// Pixels scored.
    pub scored: usize,
    /// Scored pixels with a validated disparity.
    pub validated: usize,
    /// `validated / scored`, %.
    pub density_percent: f64,
    /// % of validated scored pixels with error > 1 px.
    pub bad1_percent: f64,
    /// % of validated scored pixels with error > 2 px.
    pub bad2_percent: f64,
    /// Mean absolute error, px.
    pub mean_abs_error: f64,
    /// Root mean square error, px.
    pub rms_error: f64,
    /// The paper's K-point measure.
    pub reference: ReferencePoints,
}

/// Scores `disparity` against `truth` (both NaN = unknown).
pub fn evaluate(disparity: &FloatMap, truth: &FloatMap, params: &EvalParams) -> Result<Evaluation, VisionError> {
    let (w, h) = (truth.width, truth.height);
    if (disparity.width, disparity.height) != (w, h) {
        return Err(VisionError::SizeMismatch {
            what: "disparity map".into(),
            a_width: disparity.width,
            a_height: disparity.height,
            b_width: w,
            b_height: h,
        });
    }
    if let Some(m) = &params.mask
        && (m.width, m.height) != (w, h)
    {
        return Err(VisionError::SizeMismatch {
            what: "mask".into(),
            a_width: m.width,
            a_height: m.height,
            b_width: w,
            b_height: h,
        });
    }
    let b = params.border;
    let mut scored_idx = Vec::new();
    for y in b..h.saturating_sub(b) {
        for x in b..w.saturating_sub(b) {
            let i = y * w + x;
            if truth.data[i].is_finite() && params.mask.as_ref().is_none_or(|m| m.data[i] != 0) {
                scored_idx.push(i);
            }
        }
    }
    let (mut validated, mut bad1, mut bad2) = (0usize, 0usize, 0usize);
    let (mut sum_abs, mut sum_sq) = (0f64, 0f64);
    for &i in &scored_idx {
        let d = disparity.data[i];
        if !d.is_finite() {
            continue;
        }
        validated += 1;
        let e = (d as f64 - truth.data[i] as f64).abs();
        bad1 += (e > 1.0) as usize;
        bad2 += (e > 2.0) as usize;
        sum_abs += e;
        sum_sq += e * e;
    }
    let pct = |a: usize, b: usize| if b == 0 { f64::NAN } else { 100.0 * a as f64 / b as f64 };
    let v = validated.max(1) as f64;
    // Seeded partial Fisher-Yates draw of K points.
    let k = params.reference_points.min(scored_idx.len());
    let mut pool = scored_idx.clone();
    let mut state = params.seed;
    let mut next = || {
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    };
    let (mut corr, mut under, mut err_sum) = (0usize, 0usize, 0f64);
    for j in 0..k {
        let pick = j + (next() % (pool.len() - j) as u64) as usize;
        pool.swap(j, pick);
        let i = pool[j];
        let d = disparity.data[i];
        if d.is_finite() {
            corr += 1;
            let e = (d as f64 - truth.data[i] as f64).abs();
            err_sum += e;
            under += (e < 1.0) as usize;
        }
    }
    Ok(Evaluation {
        scored: scored_idx.len(),
        validated,
        density_percent: pct(validated, scored_idx.len()),
        bad1_percent: pct(bad1, validated),
        bad2_percent: pct(bad2, validated),
        mean_abs_error: if validated == 0 { f64::NAN } else { sum_abs / v },
        rms_error: if validated == 0 { f64::NAN } else { (sum_sq / v).sqrt() },
        reference: ReferencePoints {
            k,
            correlated_percent: pct(corr, k),
            mean_error: if corr == 0 { f64::NAN } else { err_sum / corr as f64 },
            under_one_pixel_percent: pct(under, k),
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn truth_files_pfm_or_eight_bit() {
        let dir = tempfile::tempdir().unwrap();
        let pfm = dir.path().join("t.PFM");
        crate::io::write_pfm(&pfm, &FloatMap::filled(4, 3, 6.0)).unwrap();
        let t = read_truth(&pfm, 2.0).unwrap();
        assert_eq!((t.width, t.height, t.get(1, 1)), (4, 3, 3.0));
        assert_eq!(read_truth(&pfm, 1.0).unwrap().get(0, 0), 6.0);
        let png = dir.path().join("t.png");
        let mut g = GrayImage::filled(4, 3, 40);
        g.data[0] = 0;
        crate::io::write_png(&png, &g).unwrap();
        let t = read_truth(&png, 4.0).unwrap();
        assert!(t.get(0, 0).is_nan() && t.get(1, 0) == 10.0);
        assert!(read_truth(&pfm, 0.0).unwrap_err().to_string().contains("truth scale 0"));
        let e = read_truth(dir.path().join("missing.pfm"), 1.0).unwrap_err();
        assert!(e.to_string().contains("missing.pfm"), "{e}");
    }

    #[test]
    fn measures_on_a_known_map() {
        let truth = FloatMap::filled(10, 10, 5.0);
        let mut disp = FloatMap::filled(10, 10, 5.2);
        disp.set(3, 3, f32::NAN);
        disp.set(4, 4, 6.5); // bad-1, not bad-2
        disp.set(5, 5, 8.0); // bad-1 and bad-2
        let p = EvalParams { border: 2, reference_points: 36, ..EvalParams::default() };
        let e = evaluate(&disp, &truth, &p).unwrap();
        assert_eq!(e.scored, 36);
        assert_eq!(e.validated, 35);
        assert!((e.bad1_percent - 200.0 / 35.0).abs() < 1e-9);
        assert!((e.bad2_percent - 100.0 / 35.0).abs() < 1e-9);
        // K = all scored points: the paper's measure sees the same pixels.
        assert_eq!(e.reference.k, 36);
        assert!((e.reference.correlated_percent - 3500.0 / 36.0).abs() < 1e-9);
        assert!((e.reference.under_one_pixel_percent - 3300.0 / 36.0).abs() < 1e-9);
        let mut mask = GrayImage::filled(10, 10, 0);
        mask.set(5, 5, 1);
        let e = evaluate(&disp, &truth, &EvalParams { mask: Some(mask), ..p }).unwrap();
        assert_eq!((e.scored, e.validated), (1, 1));
        assert_eq!(e.bad2_percent, 100.0);
    }

    #[test]
    fn sizes_must_match() {
        let a = FloatMap::filled(4, 4, 1.0);
        let b = FloatMap::filled(5, 4, 1.0);
        assert!(evaluate(&a, &b, &EvalParams::default()).is_err());
        assert!(truth_from_gray(&GrayImage::filled(2, 2, 0), 0.0).is_err());
    }
}
