//! Matching parameters, criteria and the result type.

use crate::error::VisionError;
use crate::image::FloatMap;

/// The paper's four correlation criteria (section 3.3), numbered as the paper numbers them.
///
/// With `I1`, `I2` the grey levels of the two windows, `Ī1`, `Ī2` their means, and sums
/// over the `n = w*w` window pixels:
///
/// | criterion | formula | best |
/// |---|---|---|
/// | C1, normalised SSD | `Σ(I1-I2)² / sqrt(ΣI1² ΣI2²)` | minimum |
/// | C2, normalised cross-correlation (NCC) | `ΣI1·I2 / sqrt(ΣI1² ΣI2²)` | maximum |
/// | C3, zero-mean normalised SSD (ZNSSD) | `Σ((I1-Ī1)-(I2-Ī2))² / sqrt(Σ(I1-Ī1)² Σ(I2-Ī2)²)` | minimum |
/// | C4, zero-mean NCC (ZNCC) | `Σ(I1-Ī1)(I2-Ī2) / sqrt(Σ(I1-Ī1)² Σ(I2-Ī2)²)` | maximum |
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Criterion {
    /// C1: normalised sum of squared differences (minimised).
    C1Nssd,
    /// C2: normalised cross-correlation (maximised).
    C2Ncc,
    /// C3: zero-mean normalised sum of squared differences (minimised).
    C3Znssd,
    /// C4: zero-mean normalised cross-correlation (maximised).
    C4Zncc,
}

impl Criterion {
    /// All four, in the paper's order.
    pub const ALL: [Criterion; 4] = [Criterion::C1Nssd, Criterion::C2Ncc, Criterion::C3Znssd, Criterion::C4Zncc];

    /// The paper's number, 1 to 4.
    pub fn number(self) -> u8 {
        match self {
            Criterion::C1Nssd => 1,
            Criterion::C2Ncc => 2,
            Criterion::C3Znssd => 3,
            Criterion::C4Zncc => 4,
        }
    }

    /// The short name: `nssd`, `ncc`, `znssd`, `zncc`.
    pub fn name(self) -> &'static str {
        match self {
            Criterion::C1Nssd => "nssd",
            Criterion::C2Ncc => "ncc",
            Criterion::C3Znssd => "znssd",
            Criterion::C4Zncc => "zncc",
        }
    }

    /// True when the best score is the largest (C2, C4), false when the smallest (C1, C3).
    pub fn maximised(self) -> bool {
        matches!(self, Criterion::C2Ncc | Criterion::C4Zncc)
    }

    /// True for the zero-mean criteria (C3, C4).
    pub fn zero_mean(self) -> bool {
        matches!(self, Criterion::C3Znssd | Criterion::C4Zncc)
    }
}

impl std::fmt::Display for Criterion {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "c{}-{}", self.number(), self.name())
    }
}

impl std::str::FromStr for Criterion {
    type Err = VisionError;
    /// Accepts `c1`..`c4`, `1`..`4`, the names (`nssd`, `ncc`, `znssd`, `zncc`) and
    /// `c4-zncc`-style combinations, case-insensitively.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let t = s.trim().to_ascii_lowercase();
        for c in Criterion::ALL {
            let n = c.number().to_string();
            let cn = format!("c{n}");
            if t == n || t == cn || t == c.name() || t == format!("{cn}-{}", c.name()) {
                return Ok(c);
            }
        }
        Err(VisionError::InvalidParameter(format!("unknown criterion {s:?}: use c1|nssd, c2|ncc, c3|znssd or c4|zncc")))
    }
}

/// Which way the epipolar lines run in the rectified pair.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Direction {
    /// Horizontal lines (image 1 with image 2): left `(x, y)` with disparity `d` matches
    /// right `(x - d, y)`.
    #[default]
    Horizontal,
    /// Vertical lines (image 1 with image 3 in the trinocular rig): image-1 `(x, y)` with
    /// disparity `d` matches image-3 `(x, y - d)`. Served by the same code on the
    /// transposed images.
    Vertical,
}

/// Everything [`crate::match_pair`] needs to know. `MatchParams::default()` is the paper's
/// method: C4 (ZNCC), 7x7, disparities 0..=63, left-right validation at 1 px, sub-pixel on,
/// no extra rejections, all threads.
#[derive(Clone, Debug, PartialEq)]
pub struct MatchParams {
    /// The correlation criterion.
    pub criterion: Criterion,
    /// Window side, odd, 3 to 19.
    pub window: usize,
    /// Smallest disparity tested (may be negative).
    pub min_disparity: i32,
    /// Largest disparity tested (inclusive).
    pub max_disparity: i32,
    /// Left-right validation tolerance in pixels: a pixel is kept only if the reverse match
    /// (image 2 to image 1) finds a disparity within this of the forward one (the refined
    /// values when `subpixel` is on: see the crate docs). `None` disables validation (every
    /// pixel with a candidate keeps its winner).
    pub tolerance: Option<f32>,
    /// Parabolic sub-pixel refinement through the best score and its two neighbours.
    pub subpixel: bool,
    /// Epipolar direction.
    pub direction: Direction,
    /// Optional rejection (off by default): reject pixels whose left window's standard
    /// deviation of grey levels is below this.
    pub min_texture: Option<f32>,
    /// Optional rejection (off by default): reject a pixel when some candidate more than
    /// 1 px from the winner has a cost below `best_cost * (1 + ratio)`, where the cost is
    /// the score for C1/C3 and `1 - score` for C2/C4 (e.g. `0.1` for 10 %).
    pub uniqueness: Option<f32>,
    /// Worker threads: 0 = rayon's default (all cores), 1 = run on the calling thread.
    pub threads: usize,
}

impl Default for MatchParams {
    fn default() -> Self {
        Self {
            criterion: Criterion::C4Zncc,
            window: 7,
            min_disparity: 0,
            max_disparity: 63,
            tolerance: Some(1.0),
            subpixel: true,
            direction: Direction::Horizontal,
            min_texture: None,
            uniqueness: None,
            threads: 0,
        }
    }
}

impl MatchParams {
    /// Number of disparities tested.
    pub fn disparity_count(&self) -> usize {
        (self.max_disparity as i64 - self.min_disparity as i64 + 1).max(0) as usize
    }

    /// Checks the parameters against the image size (already transposed for vertical
    /// matching). Every failure names the parameter.
    pub fn validate(&self, width: usize, height: usize) -> Result<(), VisionError> {
        let bad = |m: String| Err(VisionError::InvalidParameter(m));
        if self.window.is_multiple_of(2) || !(3..=19).contains(&self.window) {
            return bad(format!("window {} is not supported: use an odd size from 3 to 19", self.window));
        }
        if self.max_disparity < self.min_disparity {
            return bad(format!("empty disparity range {}..={}", self.min_disparity, self.max_disparity));
        }
        if self.disparity_count() > 4096 {
            return bad(format!(
                "disparity range {}..={} is too wide (at most 4096 disparities)",
                self.min_disparity, self.max_disparity
            ));
        }
        if self.window > width || self.window > height {
            return bad(format!("window {w}x{w} is larger than the {width}x{height} image", w = self.window));
        }
        if let Some(t) = self.tolerance
            && !(t >= 0.0 && t.is_finite())
        {
            return bad(format!("tolerance {t} must be a finite number >= 0"));
        }
        if let Some(t) = self.min_texture
            && !(t >= 0.0 && t.is_finite())
        {
            return bad(format!("min_texture {t} must be a finite number >= 0"));
        }
        if let Some(u) = self.uniqueness
            && !(u >= 0.0 && u.is_finite())
        {
            return bad(format!("uniqueness {u} must be a finite number >= 0"));
        }
        Ok(())
    }
}

/// The result of matching a pair.
#[derive(Clone, Debug, PartialEq)]
pub struct Disparity {
    /// Disparity of each image-1 pixel, sub-pixel if asked; NaN where not correlated (no
    /// candidate, or rejected by validation or by an optional rejection).
    pub disparity: FloatMap,
    /// Score (the criterion's own value) of the forward winner; NaN where no candidate
    /// could be scored (borders, flat windows). Kept even where validation rejected the
    /// pixel, so that one can see why.
    pub score: FloatMap,
}

impl Disparity {
    /// Percentage of pixels with a validated disparity.
    pub fn density_percent(&self) -> f64 {
        100.0 * self.disparity.count_finite() as f64 / self.disparity.data.len().max(1) as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn criteria_parse_by_number_and_name() {
        for c in Criterion::ALL {
            assert_eq!(format!("c{}", c.number()).parse::<Criterion>().unwrap(), c);
            assert_eq!(c.name().parse::<Criterion>().unwrap(), c);
            assert_eq!(c.to_string().parse::<Criterion>().unwrap(), c);
        }
        assert_eq!("ZNCC".parse::<Criterion>().unwrap(), Criterion::C4Zncc);
        assert!("c5".parse::<Criterion>().is_err());
    }

    #[test]
    fn parameters_are_checked() {
        let p = MatchParams::default();
        assert!(p.validate(100, 100).is_ok());
        for w in [1, 2, 4, 21] {
            let e = MatchParams { window: w, ..p.clone() }.validate(100, 100);
            assert!(e.unwrap_err().to_string().contains("window"));
        }
        let e = MatchParams { min_disparity: 5, max_disparity: 4, ..p.clone() };
        assert!(e.validate(100, 100).unwrap_err().to_string().contains("empty"));
        let e = MatchParams { window: 9, ..p.clone() }.validate(8, 100);
        assert!(e.unwrap_err().to_string().contains("larger"));
        let e = MatchParams { tolerance: Some(-1.0), ..p };
        assert!(e.validate(100, 100).is_err());
    }
}
