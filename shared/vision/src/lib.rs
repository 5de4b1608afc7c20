//! Stereovision by correlation (the paper's four criteria), images, rectification.
//!
//! - [`image`]: [`GrayImage`] (8-bit) and [`FloatMap`] (`f32`, NaN = unknown).
//! - [`io`]: reading PNG/PGM/PPM/JPEG as grey, writing PNG, reading and writing PFM.
//! - [`match_pair`]: dense matching of a rectified pair with one of the paper's four
//!   criteria ([`Criterion`]), left-right validation, sub-pixel, a score map.
//! - [`reference`](mod@reference): the naive implementation straight from the formulas, for tests.
//! - [`eval`]: density, bad-1/bad-2, errors, and the paper's K reference points.
//! - [`depth`]: disparity to depth and 3D points; [`colour`]: false-colour maps.
//! - [`trinocular`]: matching 1-2 along rows and 1-3 along columns, fused depths.
//! - [`perception`]: the pipeline from raw views (cameras and images): rectification,
//!   trinocular matching, the true depth in the rectified frame.
//! - [`data`]: where the real stereo data is, and how real-data tests skip or fail without it.
//!
//! # Matching
//!
//! ```
//! use vap_vision::{match_pair, Criterion, GrayImage, MatchParams};
//! // A textured image and a copy shifted 4 pixels: left (x, y) is right (x - 4, y).
//! let left = GrayImage::from_fn(64, 48, |x, y| ((x * 7919 + y * 104729) % 251) as u8);
//! let right = GrayImage::from_fn(64, 48, |x, y| left.get((x + 4).min(63), y));
//! let params = MatchParams {
//!     criterion: Criterion::C4Zncc,
//!     window: 7,
//!     min_disparity: 0,
//!     max_disparity: 15,
//!     ..MatchParams::default()
//! };
//! let result = match_pair(&left, &right, &params)?;
//! assert!((result.disparity.get(32, 24) - 4.0).abs() < 0.05);
//! assert!((result.score.get(32, 24) - 1.0).abs() < 1e-5);
//! # Ok::<(), vap_vision::VisionError>(())
//! ```
//!
//! ## The contract
//!
//! - **Geometry.** Horizontal ([`Direction::Horizontal`]): image-1 pixel `(x, y)` with
//!   disparity `d` matches image-2 pixel `(x - d, y)` (the Middlebury convention; the
//!   paper writes `x + d`, which is the same with the sign of `d` flipped). Vertical
//!   ([`Direction::Vertical`], image 1 with image 3 of the trinocular rig): `(x, y)`
//!   matches `(x, y - d)`; it is run by the same code on the transposed images.
//! - **Windows** are odd squares from 3x3 to 19x19. **Disparities** `min..=max` (may be
//!   negative), at most 4096 of them.
//! - **Borders.** Pixels closer than `w/2` to an image edge have no disparity (NaN). A
//!   candidate whose window in image 2 leaves that image is not scored, so pixels near the
//!   left edge test fewer disparities (a true match outside the image cannot be found;
//!   validation usually rejects what is found instead).
//! - **Flat windows.** When a denominator of the criterion is zero (C3/C4: a window of
//!   constant grey level; C1/C2: an all-black window), the score is undefined: a flat
//!   image-1 window gives NaN, a flat image-2 window is never chosen. Low but non-zero
//!   texture is scored as it is (the paper's method); [`MatchParams::min_texture`]
//!   rejects it if wanted.
//! - **Winner-take-all**: the best score (max for C2/C4, min for C1/C3); on a tie the
//!   smallest disparity wins (scores are compared as 32-bit keys whose low
//!   `ceil(log2 D)` bits carry the disparity: scores closer than about `2^-30 · D` (C2/C4)
//!   or `D` ulps (C1/C3) count as tied).
//! - **Sub-pixel**: `d + (s₋ - s₊) / (2 (s₋ - 2 s₀ + s₊))` through the winner's score and
//!   its two neighbours, clamped to half a pixel, when both neighbours are scored;
//!   otherwise the integer disparity.
//! - **Validation** (the paper's: "the same process is applied the other way from image 2
//!   to image 1 and the result is validated only if the two disparity values are
//!   similar"): the reverse match finds, for image-2 pixel `u`, the best disparity `k'`
//!   over image-1 pixels `u + k'`, refined by the same parabola along that diagonal of
//!   scores. The forward match `d = k + t` lands at image-2 position `x - d`, between
//!   pixels `x - k` and `x - k - sign(t)`; the reverse disparity there is interpolated
//!   linearly, `D = (1 - |t|) d'(x - k) + |t| d'(x - k - sign t)`, and the pixel is kept
//!   only if `|d - D| <= tolerance` (default 1 px). Without sub-pixel this is the integer
//!   check `|k - k'(x - k)| <= tolerance`. Otherwise the pixel is "not correlated" (NaN).
//!   Comparing the refined values (rather than the integer winners) rejects about 1-2 % of
//!   pixels more, half of them wrong: see docs/stereo.md.
//! - **Score map** ([`Disparity::score`]): the criterion's value at the forward winner.
//! - **Optional rejections**, off by default: [`MatchParams::min_texture`],
//!   [`MatchParams::uniqueness`].
//!
//! ## Exactness and speed
//!
//! The fast matcher computes every window sum as an exact integer and only normalises in
//! `f32`; it agrees with [`reference`](mod@reference) to 1e-4 in score (tests check it for every criterion
//! and window size on random and real images). Its cost per pixel and disparity does not
//! depend on the window (running sums), it uses AVX-512 or AVX2 when the CPU has them
//! (runtime detection), streams the image by bands of rows (memory `O(D · width)` per
//! thread, never a cost volume) and runs bands in parallel ([`MatchParams::threads`]).

pub mod banded;
pub mod colour;
pub mod data;
pub mod depth;
pub mod error;
pub mod eval;
mod fast;
pub mod image;
pub mod io;
pub mod marks;
mod matching;
pub mod params;
pub mod perception;
pub mod reference;
pub mod speckle;
pub mod sweep;
pub mod synthetic;
pub mod trinocular;

#[cfg(test)]
mod agreement_tests;
#[cfg(test)]
mod realdata_tests;
#[cfg(test)]
mod testutil;

pub use error::VisionError;
pub use fast::simd_name;
pub use image::{FloatMap, GrayImage};
pub use matching::match_pair;
pub use params::{Criterion, Direction, Disparity, MatchParams};
/// The camera models, calibration, rectification and their files (from `vap-geometry`).
pub use vap_geometry::{calib, camera, files, rectify};
