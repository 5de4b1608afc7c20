//! Trinocular matching: the third camera for occlusions (the paper's future work).
//!
//! The three images are rectified with the paper's shared reference vectors
//! ([`vap_geometry::rectify`], choice `shared`): image 2 beside image 1 (matches on the same
//! row) and image 3 above or below it (matches on the same column), one focal length and
//! one principal point for all three. Image 1 is correlated with image 2 along rows and with
//! image 3 along columns ([`crate::match_pair`], [`Direction::Vertical`]), both disparities
//! are brought to depth `Z` in camera 1's rectified frame (`Z = f B12 / d12 = f B13 / d13`),
//! and fused per pixel:
//!
//! - both valid and agreeing (inverse depths within `tolerance_px` pixels of disparity on
//!   the longer baseline): combined, inverse depths weighted by the squared baselines (the
//!   precision of each disparity in depth);
//! - one missing (an occlusion along one baseline, or a flat direction of texture): the
//!   other is kept;
//! - both valid but disagreeing: rejected.

use vap_geometry::rectify::{RectifiedGeometry, ReferenceChoice};

use crate::banded::{RowBand, match_pair_banded, regroup_bands};
use crate::error::VisionError;
use crate::image::{FloatMap, GrayImage};
use crate::params::{Direction, MatchParams};

/// What each pixel of the fused depth came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum Source {
    /// No depth from either pair.
    None = 0,
    /// Only the 1-2 (row) pair.
    Only12 = 1,
    /// Only the 1-3 (column) pair.
    Only13 = 2,
    /// Both, agreeing: combined.
    Fused = 3,
    /// Both, disagreeing: rejected.
    Rejected = 4,
}

/// Parameters of trinocular matching.
#[derive(Clone, Debug, PartialEq)]
pub struct TrinocularParams {
    /// Criterion, window, validation, sub-pixel, threads; the direction and the disparity
    /// range are set for each pair from the depth range.
    pub matching: MatchParams,
    /// Nearest depth searched, metres.
    pub min_depth_m: f64,
    /// Farthest depth searched, metres.
    pub max_depth_m: f64,
    /// Largest disagreement of the two pairs, in pixels of disparity on the longer
    /// baseline, for them to be fused.
    pub tolerance_px: f64,
    /// Search each band of rows only over the depths a half-resolution match found there
    /// ([`CoarseToFine`]); `None`: the whole depth range everywhere.
    pub coarse_to_fine: Option<CoarseToFine>,
}

impl Default for TrinocularParams {
    fn default() -> Self {
        Self {
            matching: MatchParams::default(),
            min_depth_m: 1.5,
            max_depth_m: 30.0,
            tolerance_px: 1.0,
            coarse_to_fine: None,
        }
    }
}

/// The depth range of each band of rows from a match at half resolution.
///
/// Images 1 and 2 are halved ([`GrayImage::halved`]) and matched along rows over the
/// whole depth range (half the disparities, a quarter of the pixels: an eighth of one
/// full match), and the regions of that disparity map smaller than
/// [`CoarseToFine::min_region_px`] dropped (mismatches). For each band of
/// [`CoarseToFine::band_rows`] rows of image 1, the inverse depths of the half-resolution disparities on its rows and one half-resolution
/// row either side, inside image 1's valid pixels, give the band's range: from the
/// [`CoarseToFine::tail`] quantile to the `1 - tail` one, widened by
/// [`CoarseToFine::margin_px`] pixels of disparity on each pair, within the whole depth
/// range. A band where fewer than [`CoarseToFine::min_known`] of the half-resolution
/// pixels have a disparity is searched from the farthest depth of the whole range to its
/// nearest found (what a half-resolution match misses is mostly far, finely textured
/// ground: the near is large in the image); a band where none has one, over the whole
/// range. Half-resolution pixels whose window is flat (a standard deviation of grey
/// levels below [`CoarseToFine::min_texture`]: the sky, which has only its sensor noise;
/// or not wholly inside image 1's valid pixels) are left out of the band's range and count, and a band with no textured half-resolution
/// pixel at all is not searched: its rows get no disparity (a flat window has no match, and
/// random ones from noise would stretch the band's range across the whole image's). Both
/// pairs are then matched
/// band by band ([`crate::banded::match_pair_banded`]); a pixel whose winner lies within
/// half a pixel of an end of its band's range (an end that is not the whole range's) has
/// no disparity, since its best match may lie beyond; then the pairs are fused as
/// without coarse-to-fine.
///
/// What it can miss: a thing nearer or farther than the band's range that fills less
/// than `tail` of the band's half-resolution pixels and lies beyond the margin (a narrow
/// near post at the edge of a far band); it then gets a wrong disparity inside the range
/// or, far more often, none (the reverse match fails).
#[derive(Clone, Debug, PartialEq)]
pub struct CoarseToFine {
    /// Rows of image 1 per band (the last band takes the rest).
    pub band_rows: usize,
    /// Pixels of disparity added on each side of a band's range, on each pair.
    pub margin_px: f64,
    /// Fraction of a band's half-resolution disparities left out at each end (outliers).
    pub tail: f64,
    /// Fewest half-resolution pixels of a band, as a fraction, with a disparity for the
    /// far end of its range to be narrowed.
    pub min_known: f64,
    /// The half-resolution disparities' speckle filter
    /// ([`crate::speckle::remove_small_components`]): regions smaller than this many
    /// half-resolution pixels are mismatches, left out of the bands' ranges.
    pub min_region_px: usize,
    /// Smallest standard deviation of grey levels, over the matching window at half
    /// resolution, for a pixel to count as textured (0: every pixel does). The default, 1
    /// grey level, is above a flat sky's sensor noise at half resolution (0.5-0.8 on the
    /// simulated mast, 1 grey level of noise at full resolution) and below the smoothest
    /// sand's (0.9 at the 1st percentile).
    pub min_texture: f64,
}

impl Default for CoarseToFine {
    fn default() -> Self {
        Self { band_rows: 32, margin_px: 10.0, tail: 0.0, min_known: 0.5, min_region_px: 25, min_texture: 1.0 }
    }
}

/// Counts over the image (fractions of all pixels).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct TrinocularStats {
    /// Pixels with a depth from the 1-2 pair (binocular).
    pub density_12: f64,
    /// Pixels with a depth from the 1-3 pair.
    pub density_13: f64,
    /// Pixels with a fused depth (trinocular).
    pub density_fused: f64,
    /// Pixels where both agreed and were combined.
    pub both: f64,
    /// Pixels kept from 1-2 alone.
    pub only_12: f64,
    /// Pixels kept from 1-3 alone.
    pub only_13: f64,
    /// Pixels rejected because the pairs disagreed.
    pub rejected: f64,
}

/// The result of trinocular matching, all in camera 1's rectified frame.
#[derive(Clone, Debug, PartialEq)]
pub struct TrinocularDepth {
    /// Fused depth, metres (NaN where none).
    pub depth: FloatMap,
    /// Depth from the 1-2 pair alone (binocular), metres.
    pub depth_12: FloatMap,
    /// Depth from the 1-3 pair alone, metres.
    pub depth_13: FloatMap,
    /// [`Source`] of each pixel, as its `u8` value.
    pub source: GrayImage,
    /// Densities.
    pub stats: TrinocularStats,
}

/// Disparity range (matcher convention) covering depths `[zmin, zmax]` for `k = f * B`
/// (signed), with one pixel of margin.
fn disparity_range(k: f64, zmin: f64, zmax: f64) -> (i32, i32) {
    let (a, b) = (k / zmin, k / zmax);
    ((a.min(b).floor() - 1.0) as i32, (a.max(b).ceil() + 1.0) as i32)
}

/// Matches image 1 with image 2 along rows and with image 3 along columns and fuses the
/// depths. The images are rectified with the shared reference vectors; `geometry` is the
/// rectification's ([`vap_geometry::Rectification::geometry`]); `mask1` (optional) marks
/// the valid pixels of rectified image 1 (0 = no depth there).
pub fn match_trinocular(
    images: [&GrayImage; 3],
    mask1: Option<&GrayImage>,
    geometry: &RectifiedGeometry,
    params: &TrinocularParams,
) -> Result<TrinocularDepth, VisionError> {
    let bad = |m: String| Err(VisionError::InvalidParameter(m));
    if geometry.choice != ReferenceChoice::Shared {
        return bad(format!(
            "trinocular matching needs the shared reference vectors (rows 1-2, columns 1-3, one principal point), got {:?}",
            geometry.choice
        ));
    }
    let Some(b13) = geometry.baseline_13_m else {
        return bad("trinocular matching needs a three-camera rectification (no baseline 1-3)".into());
    };
    if !(params.min_depth_m > 0.0 && params.max_depth_m > params.min_depth_m && params.max_depth_m.is_finite()) {
        return bad(format!(
            "depth range {}..{} m must be positive and increasing",
            params.min_depth_m, params.max_depth_m
        ));
    }
    if !(params.tolerance_px >= 0.0 && params.tolerance_px.is_finite()) {
        return bad(format!("tolerance {} px must be a finite number >= 0", params.tolerance_px));
    }
    let [i1, i2, i3] = images;
    let (w, h) = (i1.width, i1.height);
    for (name, img) in [("image 2", i2), ("image 3", i3)].into_iter().chain(mask1.map(|m| ("mask 1", m))) {
        if (img.width, img.height) != (w, h) {
            return Err(VisionError::SizeMismatch {
                what: name.into(),
                a_width: img.width,
                a_height: img.height,
                b_width: w,
                b_height: h,
            });
        }
    }
    // Matcher disparities: 1-2 horizontal, a2 = a1 - d, d = f B12 / Z; 1-3 vertical,
    // b3 = b1 - d, and b3 = b1 + f B13 / Z, so d = -f B13 / Z.
    let k12 = geometry.focal_px * geometry.baseline_12_m;
    let k13 = -geometry.focal_px * b13;
    let pair = |other: &GrayImage, k: f64, direction: Direction, bands: Option<&[InverseDepthBand]>| {
        let (lo, hi) = disparity_range(k, params.min_depth_m, params.max_depth_m);
        let p = MatchParams { direction, min_disparity: lo, max_disparity: hi, ..params.matching.clone() };
        match bands {
            None => crate::match_pair(i1, other, &p),
            Some(bands) => {
                let margin = params.coarse_to_fine.as_ref().map_or(0.0, |c| c.margin_px);
                let rows: Vec<RowBand> = bands
                    .iter()
                    .map(|b| {
                        let (a, c) = (k * b.inverse_depth.0, k * b.inverse_depth.1);
                        let band_lo = ((a.min(c) - margin).floor() as i32).clamp(lo, hi);
                        let band_hi = ((a.max(c) + margin).ceil() as i32).clamp(band_lo, hi);
                        RowBand { rows: b.rows.clone(), min_disparity: band_lo, max_disparity: band_hi }
                    })
                    .collect();
                let rows = regroup_bands(&rows, p.window, direction);
                let mut out = match_pair_banded(i1, other, &p, &rows)?;
                // A winner on an end of its band's range (not the whole range's) may
                // stand for a match beyond it: none.
                let w = i1.width;
                for b in &rows {
                    let ends = [
                        (b.min_disparity > lo).then_some(b.min_disparity),
                        (b.max_disparity < hi).then_some(b.max_disparity),
                    ];
                    for d in &mut out.disparity.data[b.rows.start * w..b.rows.end * w] {
                        if ends.iter().flatten().any(|&e| (*d - e as f32).abs() < 0.5) {
                            *d = f32::NAN;
                        }
                    }
                }
                Ok(out)
            }
        }
    };
    let bands = match &params.coarse_to_fine {
        None => None,
        Some(c) => Some(coarse_bands([i1, i2], mask1, k12, params, c)?),
    };
    let d12 = pair(i2, k12, Direction::Horizontal, bands.as_deref())?;
    let d13 = pair(i3, k13, Direction::Vertical, bands.as_deref())?;

    let n = w * h;
    let inverse = |d: f32, k: f64| -> Option<f64> {
        let inv = d as f64 / k;
        (d.is_finite() && inv > 0.0).then_some(inv)
    };
    let (w12, w13) = (k12 * k12, k13 * k13);
    let kmax = k12.abs().max(k13.abs());
    let mut depth = vec![f32::NAN; n];
    let mut depth_12 = vec![f32::NAN; n];
    let mut depth_13 = vec![f32::NAN; n];
    let mut source = vec![Source::None as u8; n];
    let mut counts = [0usize; 7];
    for i in 0..n {
        if mask1.is_some_and(|m| m.data[i] == 0) {
            continue;
        }
        let a = inverse(d12.disparity.data[i], k12);
        let b = inverse(d13.disparity.data[i], k13);
        if let Some(a) = a {
            depth_12[i] = (1.0 / a) as f32;
            counts[0] += 1;
        }
        if let Some(b) = b {
            depth_13[i] = (1.0 / b) as f32;
            counts[1] += 1;
        }
        let (inv, s) = match (a, b) {
            (Some(a), Some(b)) if (a - b).abs() * kmax <= params.tolerance_px => {
                (Some((w12 * a + w13 * b) / (w12 + w13)), Source::Fused)
            }
            (Some(_), Some(_)) => (None, Source::Rejected),
            (Some(a), None) => (Some(a), Source::Only12),
            (None, Some(b)) => (Some(b), Source::Only13),
            (None, None) => (None, Source::None),
        };
        if let Some(inv) = inv {
            depth[i] = (1.0 / inv) as f32;
            counts[2] += 1;
        }
        source[i] = s as u8;
        counts[3 + (s as usize).saturating_sub(1).min(3)] += usize::from(s != Source::None);
    }
    let f = |c: usize| c as f64 / n.max(1) as f64;
    // counts[3..7] are Only12, Only13, Fused, Rejected.
    let stats = TrinocularStats {
        density_12: f(counts[0]),
        density_13: f(counts[1]),
        density_fused: f(counts[2]),
        only_12: f(counts[3]),
        only_13: f(counts[4]),
        both: f(counts[5]),
        rejected: f(counts[6]),
    };
    let map = |data| FloatMap { width: w, height: h, data };
    Ok(TrinocularDepth {
        depth: map(depth),
        depth_12: map(depth_12),
        depth_13: map(depth_13),
        source: GrayImage { width: w, height: h, data: source },
        stats,
    })
}

/// A band of rows and the inverse depths searched there, 1/m (low, high).
#[derive(Clone, Debug, PartialEq)]
struct InverseDepthBand {
    rows: std::ops::Range<usize>,
    inverse_depth: (f64, f64),
}

/// The bands' inverse depth ranges from the half-resolution match of images 1 and 2
/// ([`CoarseToFine`]).
fn coarse_bands(
    [i1, i2]: [&GrayImage; 2],
    mask1: Option<&GrayImage>,
    k12: f64,
    params: &TrinocularParams,
    c: &CoarseToFine,
) -> Result<Vec<InverseDepthBand>, VisionError> {
    if !(c.band_rows >= params.matching.window
        && c.margin_px.is_finite()
        && c.margin_px >= 0.0
        && (0.0..0.5).contains(&c.tail)
        && (0.0..=1.0).contains(&c.min_known)
        && c.min_texture.is_finite()
        && c.min_texture >= 0.0)
    {
        return Err(VisionError::InvalidParameter(format!(
            "coarse-to-fine {c:?}: bands of at least the window's {} rows, a margin >= 0, a tail in [0, 0.5), a known fraction in [0, 1] and a minimum texture >= 0",
            params.matching.window
        )));
    }
    let (w, h) = (i1.width, i1.height);
    let whole = (1.0 / params.max_depth_m, 1.0 / params.min_depth_m);
    let (lo, hi) = disparity_range(0.5 * k12, params.min_depth_m, params.max_depth_m);
    let p = MatchParams {
        direction: Direction::Horizontal,
        min_disparity: lo,
        max_disparity: hi,
        ..params.matching.clone()
    };
    let (h1, h2) = (i1.halved(), i2.halved());
    let mut coarse =
        (h1.width >= p.window && h1.height >= p.window).then(|| crate::match_pair(&h1, &h2, &p)).transpose()?;
    // Textured: the window's spread at least the minimum, and the window wholly inside
    // image 1's valid pixels (a window on the edge of the rectified image's black border
    // has the border's contrast, not the scene's).
    let texture =
        (c.min_texture > 0.0).then(|| (h1.window_std(p.window), mask1.map(|m| m.halved().window_std(p.window))));
    let textured = |i: usize| match &texture {
        None => true,
        Some((t, m)) => f64::from(t.data[i]) >= c.min_texture && m.as_ref().is_none_or(|m| m.data[i] == 0.0),
    };
    if let Some(coarse) = coarse.as_mut() {
        crate::speckle::remove_small_components(&mut coarse.disparity, c.min_region_px);
    }
    let mut bands = Vec::new();
    let mut y0 = 0;
    while y0 < h {
        let y1 = if h - y0 < 2 * c.band_rows { h } else { y0 + c.band_rows };
        let mut inverse = Vec::new();
        let mut pixels = 0usize;
        if let Some(coarse) = &coarse {
            let (r0, r1) = ((y0 / 2).saturating_sub(1), (y1.div_ceil(2) + 1).min(coarse.disparity.height));
            for r in r0..r1 {
                for x in 0..coarse.disparity.width {
                    if mask1.is_some_and(|m| m.data[(2 * r).min(h - 1) * w + (2 * x).min(w - 1)] == 0)
                        || !textured(r * coarse.disparity.width + x)
                    {
                        continue;
                    }
                    pixels += 1;
                    let d = coarse.disparity.data[r * coarse.disparity.width + x];
                    let inv = f64::from(d) / (0.5 * k12);
                    if d.is_finite() && inv > 0.0 {
                        inverse.push(inv);
                    }
                }
            }
        }
        if coarse.is_some() && pixels == 0 {
            // Nothing textured in view on these rows (the sky): nothing to search.
            y0 = y1;
            continue;
        }
        let inverse_depth = if inverse.is_empty() {
            whole
        } else {
            inverse.sort_by(f64::total_cmp);
            let at = |q: f64| inverse[((q * (inverse.len() - 1) as f64).round() as usize).min(inverse.len() - 1)];
            let near = at(1.0 - c.tail).clamp(whole.0, whole.1);
            if (inverse.len() as f64) < c.min_known * pixels as f64 {
                (whole.0, near)
            } else {
                (at(c.tail).clamp(whole.0, whole.1), near)
            }
        };
        bands.push(InverseDepthBand { rows: y0..y1, inverse_depth });
        y0 = y1;
    }
    Ok(bands)
}

/// RGB colours of the [`Source`] codes, for a picture of where each depth came from:
/// none black, 1-2 only red, 1-3 only blue, fused green, rejected yellow.
pub fn source_colours(source: &GrayImage) -> Vec<u8> {
    let mut rgb = Vec::with_capacity(source.data.len() * 3);
    for &s in &source.data {
        rgb.extend_from_slice(match s {
            1 => &[220, 50, 40],
            2 => &[40, 90, 230],
            3 => &[60, 200, 80],
            4 => &[240, 210, 40],
            _ => &[0, 0, 0],
        });
    }
    rgb
}

/// A grey picture of a depth map: near bright, far dark (`1/Z` scaled over
/// `[1/zmax, 1/zmin]`), unknown black.
pub fn depth_picture(depth: &FloatMap, zmin: f64, zmax: f64) -> GrayImage {
    let (lo, hi) = (1.0 / zmax, 1.0 / zmin);
    let data = depth
        .data
        .iter()
        .map(|&z| {
            if z.is_finite() && z > 0.0 {
                let t = ((1.0 / z as f64 - lo) / (hi - lo)).clamp(0.0, 1.0);
                (30.0 + 225.0 * t).round() as u8
            } else {
                0
            }
        })
        .collect();
    GrayImage { width: depth.width, height: depth.height, data }
}

/// A synthetic scene seen by an ideal (already rectified) L rig, with known depth: a
/// textured background plane at `background_m` and a textured square of side `square_m`
/// at `foreground_m`, centred on camera 1's axis, which occludes the background differently
/// along the two baselines. Cameras: `size x size`, focal `focal_px`, principal point at
/// the centre, camera 2 at `+baseline` along x, camera 3 at `-baseline` along y (above).
/// Returns the three images and camera 1's true depth.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OcclusionScene {
    /// Image side, pixels.
    pub size: usize,
    /// Focal length, pixels.
    pub focal_px: f64,
    /// Distance between centres, metres.
    pub baseline_m: f64,
    /// Depth of the background plane, metres.
    pub background_m: f64,
    /// Depth of the foreground square, metres.
    pub foreground_m: f64,
    /// Side of the foreground square, metres.
    pub square_m: f64,
}

fn hash(ix: i64, iy: i64, seed: u64) -> f64 {
    let mut z = (ix as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (iy as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ seed.wrapping_mul(0x1656_67B1_9E37_79F9);
    z ^= z >> 31;
    z = z.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z ^= z >> 29;
    (z >> 11) as f64 / (1u64 << 53) as f64
}

/// Bilinear value noise on a lattice of spacing `cell`, in `[0, 1]`.
fn value_noise(x: f64, y: f64, cell: f64, seed: u64) -> f64 {
    let (u, v) = (x / cell, y / cell);
    let (ix, iy) = (u.floor(), v.floor());
    let (fx, fy) = (u - ix, v - iy);
    let (ix, iy) = (ix as i64, iy as i64);
    let a = hash(ix, iy, seed) * (1.0 - fx) + hash(ix + 1, iy, seed) * fx;
    let b = hash(ix, iy + 1, seed) * (1.0 - fx) + hash(ix + 1, iy + 1, seed) * fx;
    a * (1.0 - fy) + b * fy
}

impl Default for OcclusionScene {
    fn default() -> Self {
        Self::standard()
    }
}

impl OcclusionScene {
    /// The scene used by the tests and `vap rectify trinocular --demo`.
    pub fn standard() -> Self {
        Self { size: 256, focal_px: 300.0, baseline_m: 0.4, background_m: 10.0, foreground_m: 3.0, square_m: 1.2 }
    }

    /// Ray cast from centre `(cx, cy, 0)` through pixel `(u, v)`: `(depth, grey level)`.
    fn cast(&self, cx: f64, cy: f64, u: f64, v: f64) -> (f64, f64) {
        let c = 0.5 * (self.size as f64 - 1.0);
        let (dx, dy) = ((u - c) / self.focal_px, (v - c) / self.focal_px);
        let half = 0.5 * self.square_m;
        let (xf, yf) = (cx + dx * self.foreground_m, cy + dy * self.foreground_m);
        // Feature size about 2.5 pixels at each plane's depth.
        if xf.abs() <= half && yf.abs() <= half {
            let cell = 2.5 * self.foreground_m / self.focal_px;
            return (self.foreground_m, value_noise(xf, yf, cell, 1));
        }
        let (xb, yb) = (cx + dx * self.background_m, cy + dy * self.background_m);
        let cell = 2.5 * self.background_m / self.focal_px;
        (self.background_m, value_noise(xb, yb, cell, 2))
    }

    /// Renders the three views (2x2 supersampling) and camera 1's true depth.
    pub fn render(&self) -> ([GrayImage; 3], FloatMap) {
        let centres = [(0.0, 0.0), (self.baseline_m, 0.0), (0.0, -self.baseline_m)];
        let n = self.size;
        let images = centres.map(|(cx, cy)| {
            GrayImage::from_fn(n, n, |x, y| {
                let mut sum = 0.0;
                for (ox, oy) in [(-0.25, -0.25), (0.25, -0.25), (-0.25, 0.25), (0.25, 0.25)] {
                    sum += self.cast(cx, cy, x as f64 + ox, y as f64 + oy).1;
                }
                (20.0 + 215.0 * sum / 4.0).round() as u8
            })
        });
        let depth = FloatMap::from_fn(n, n, |x, y| self.cast(0.0, 0.0, x as f64, y as f64).0 as f32);
        (images, depth)
    }

    /// The rectified geometry of the scene's rig.
    pub fn geometry(&self) -> RectifiedGeometry {
        let c = 0.5 * (self.size as f64 - 1.0);
        RectifiedGeometry {
            choice: ReferenceChoice::Shared,
            width: self.size as u32,
            height: self.size as u32,
            focal_px: self.focal_px,
            baseline_12_m: self.baseline_m,
            baseline_13_m: Some(self.baseline_m),
            principal_points: vec![[c, c]; 3],
            u: [1.0, 0.0, 0.0],
            v: [0.0, 1.0, 0.0],
            n: [0.0, 0.0, 1.0],
            angle_uv_deg: 90.0,
        }
    }
}

/// Density and accuracy of a depth map against the truth, away from a border, over the
/// pixels that have a true depth.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct DepthScore {
    /// Fraction of the pixels with a true depth that have a depth.
    pub density: f64,
    /// Fraction of those whose depth is off by more than 5 %.
    pub bad_5pct: f64,
    /// Fraction of the pixels with a true depth that have a depth within 5 %.
    pub good_density: f64,
}

/// The depth of the 1-2 pair alone (binocular) and the fused depth (trinocular), scored
/// against the same truth ([`score_depth`]).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct TrinocularScore {
    /// [`TrinocularDepth::depth_12`] against the truth.
    pub binocular: DepthScore,
    /// [`TrinocularDepth::depth`] against the truth.
    pub trinocular: DepthScore,
}

impl TrinocularDepth {
    /// Scores the binocular and the fused depth against `truth` (camera 1's rectified frame,
    /// same size), ignoring a border of `border` pixels.
    pub fn score(&self, truth: &FloatMap, border: usize) -> TrinocularScore {
        TrinocularScore {
            binocular: score_depth(&self.depth_12, truth, border),
            trinocular: score_depth(&self.depth, truth, border),
        }
    }
}

/// Scores `depth` against `truth`, ignoring a border of `border` pixels.
pub fn score_depth(depth: &FloatMap, truth: &FloatMap, border: usize) -> DepthScore {
    let (mut total, mut with, mut bad) = (0usize, 0usize, 0usize);
    for y in border..depth.height.saturating_sub(border) {
        for x in border..depth.width.saturating_sub(border) {
            let (z, t) = (depth.get(x, y), truth.get(x, y));
            if !(t.is_finite() && t > 0.0) {
                continue; // no truth here (sky, outside the raw image)
            }
            total += 1;
            if z.is_finite() {
                with += 1;
                if ((z - t) / t).abs() > 0.05 {
                    bad += 1;
                }
            }
        }
    }
    let total = total.max(1) as f64;
    DepthScore {
        density: with as f64 / total,
        bad_5pct: bad as f64 / (with.max(1)) as f64,
        good_density: (with - bad) as f64 / total,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_third_camera_fills_occlusions() {
        let scene = OcclusionScene::standard();
        let (images, truth) = scene.render();
        let params = TrinocularParams { min_depth_m: 2.0, max_depth_m: 20.0, ..TrinocularParams::default() };
        let out = match_trinocular([&images[0], &images[1], &images[2]], None, &scene.geometry(), &params).unwrap();
        let border = 8;
        let bino = score_depth(&out.depth_12, &truth, border);
        let tri = score_depth(&out.depth, &truth, border);
        assert_eq!(out.score(&truth, border), TrinocularScore { binocular: bino, trinocular: tri });
        println!("binocular (1-2): {bino:?}\ntrinocular (fused): {tri:?}\n{:?}", out.stats);
        // The square occludes a band beside it along each baseline: the fused map recovers
        // most of the 1-2 occlusion from the 1-3 pair.
        assert!(tri.good_density > bino.good_density + 0.02, "{tri:?} vs {bino:?}");
        assert!(tri.bad_5pct <= bino.bad_5pct + 0.005, "{tri:?} vs {bino:?}");
        assert!(out.stats.both > 0.5 && out.stats.only_13 > 0.02, "{:?}", out.stats);
        // The fused depth is the truth where both pairs agree, away from depth edges.
        let (x, y) = (128, 128);
        assert!((out.depth.get(x, y) - 3.0).abs() < 0.03, "{}", out.depth.get(x, y));
        assert!((out.depth.get(20, 20) - 10.0).abs() < 0.2, "{}", out.depth.get(20, 20));
    }

    #[test]
    fn coarse_to_fine_does_not_search_a_flat_sky() {
        let scene = OcclusionScene::standard();
        let (mut images, _) = scene.render();
        // The top 64 rows of every view a flat sky with a grey level of sensor noise of
        // its own (uniform in -1..=1, about 0.8 of standard deviation).
        let sky = 64;
        for (k, img) in images.iter_mut().enumerate() {
            for y in 0..sky {
                for x in 0..img.width {
                    let noise = (hash(x as i64, y as i64, 7 + k as u64) * 3.0).floor() as i32 - 1;
                    img.data[y * img.width + x] = (140 + noise) as u8;
                }
            }
        }
        let base = TrinocularParams { min_depth_m: 2.0, max_depth_m: 20.0, ..TrinocularParams::default() };
        let run = |c: CoarseToFine| {
            let p = TrinocularParams { coarse_to_fine: Some(c), ..base.clone() };
            match_trinocular([&images[0], &images[1], &images[2]], None, &scene.geometry(), &p).unwrap()
        };
        let skipped = run(CoarseToFine::default());
        let searched = run(CoarseToFine { min_texture: 0.0, ..CoarseToFine::default() });
        let w = scene.size;
        let known = |d: &FloatMap, rows: std::ops::Range<usize>| {
            d.data[rows.start * w..rows.end * w].iter().filter(|v| v.is_finite()).count()
        };
        // Nothing on the sky's rows but what the band of the horizon searched (rows of a
        // band that starts on the sky and holds the textured ground's first rows); below,
        // the ground as when the sky is searched.
        assert_eq!(known(&skipped.depth, 0..sky - 32), 0);
        let (a, b) = (known(&skipped.depth, sky..w), known(&searched.depth, sky..w));
        assert!(a as f64 >= 0.98 * b as f64 && a > w * (w - sky) / 2, "{a} against {b}");
        assert!((skipped.depth.get(128, 128) - 3.0).abs() < 0.03, "{}", skipped.depth.get(128, 128));
        println!(
            "sky rows searched: {} depths there; skipped: {}",
            known(&searched.depth, 0..sky),
            known(&skipped.depth, 0..sky)
        );
    }

    #[test]
    fn bad_inputs_are_named() {
        let scene = OcclusionScene { size: 32, ..OcclusionScene::standard() };
        let (images, _) = scene.render();
        let small = GrayImage::filled(16, 32, 0);
        let p = TrinocularParams::default();
        let g = scene.geometry();
        let e = match_trinocular([&images[0], &small, &images[2]], None, &g, &p).unwrap_err();
        assert!(e.to_string().contains("image 2"), "{e}");
        let ah = RectifiedGeometry { choice: ReferenceChoice::AyacheHansen, ..g.clone() };
        let e = match_trinocular([&images[0], &images[1], &images[2]], None, &ah, &p).unwrap_err();
        assert!(e.to_string().contains("shared reference vectors"), "{e}");
        let bino = RectifiedGeometry { baseline_13_m: None, ..g.clone() };
        assert!(match_trinocular([&images[0], &images[1], &images[2]], None, &bino, &p).is_err());
        let p2 = TrinocularParams { min_depth_m: 5.0, max_depth_m: 2.0, ..p };
        let e = match_trinocular([&images[0], &images[1], &images[2]], None, &g, &p2).unwrap_err();
        assert!(e.to_string().contains("depth range"), "{e}");
    }
}
