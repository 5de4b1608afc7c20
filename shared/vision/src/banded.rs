//! Matching with a disparity range of its own for each band of rows.
//!
//! A mast camera looking down at the ground sees near ground at the bottom of its image
//! and far ground at the top: the disparities of one band of rows span a few dozen
//! pixels where the whole image spans a few hundred. [`match_pair_banded`] matches each
//! [`RowBand`] of image 1 with its own range and puts the bands together into one
//! [`Disparity`] of the whole image; rows outside every band have no disparity.
//!
//! How each band is matched, `r` being half the window:
//!
//! - **Along rows** ([`Direction::Horizontal`]): image 1 and image 2 cropped to the band's
//!   rows and `r` more on each side (the window's), matched with the band's range. A
//!   pixel's candidates and its reverse match stay on its own row, so every band pixel is
//!   matched, validated and refined exactly as the whole image would be with that range
//!   (a test checks it bit for bit).
//! - **Along columns** ([`Direction::Vertical`]): a pixel at row `y` with disparity `d`
//!   matches image 2 at row `y - d`, outside the band. With `m` the middle of the range
//!   and `s` its half span, image 1 is cropped to the band's rows and `r + s` more on each
//!   side, image 2 to the same rows moved by `-m` (rows outside the image are black), and
//!   the crops matched with the range less `m`: every forward candidate lies in the
//!   crops; the reverse match of a candidate is searched only within them (up to `s`
//!   rows beyond the band), which keeps a pixel whose reverse winner lay farther (on the
//!   test's pair of disparity steps, with the whole range in every band, 11 % more
//!   pixels than the whole image keeps, the forward winners the same); black rows
//!   beyond the image's top and bottom are scored where the whole image scores no
//!   candidate.
//!
//! Bands are matched in parallel (`params.threads` as for [`crate::match_pair`]), each on
//! one thread.

use rayon::prelude::*;

use crate::error::VisionError;
use crate::image::{FloatMap, GrayImage};
use crate::params::{Direction, Disparity, MatchParams};

/// A band of rows of image 1 and the disparities searched there (inclusive, the
/// matcher's convention: [`MatchParams::min_disparity`]).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RowBand {
    /// Rows of image 1.
    pub rows: std::ops::Range<usize>,
    /// Smallest disparity tested.
    pub min_disparity: i32,
    /// Largest disparity tested.
    pub max_disparity: i32,
}

/// Matches `left` (image 1) with `right` (image 2) band by band (module documentation):
/// `params` as for [`crate::match_pair`], its disparity range replaced by each band's.
/// Errors: the pair or the parameters as [`crate::match_pair`]; bands that overlap, are
/// empty, leave the image or have an empty or too wide range.
pub fn match_pair_banded(
    left: &GrayImage,
    right: &GrayImage,
    params: &MatchParams,
    bands: &[RowBand],
) -> Result<Disparity, VisionError> {
    crate::matching::check_pair(left, right, params)?;
    let (w, h) = (left.width, left.height);
    let mut sorted: Vec<&RowBand> = bands.iter().collect();
    sorted.sort_by_key(|b| b.rows.start);
    for (i, b) in sorted.iter().enumerate() {
        if b.rows.is_empty() || b.rows.end > h {
            return Err(VisionError::InvalidParameter(format!(
                "row band {:?} is empty or leaves the image of {h} rows",
                b.rows
            )));
        }
        if i > 0 && sorted[i - 1].rows.end > b.rows.start {
            return Err(VisionError::InvalidParameter(format!(
                "row bands {:?} and {:?} overlap",
                sorted[i - 1].rows,
                b.rows
            )));
        }
        let p = MatchParams { min_disparity: b.min_disparity, max_disparity: b.max_disparity, ..params.clone() };
        p.validate(usize::MAX, usize::MAX)
            .map_err(|e| VisionError::InvalidParameter(format!("row band {:?}: {e}", b.rows)))?;
    }
    let one = |b: &RowBand| match_band(left, right, params, b);
    let parts: Vec<Result<(FloatMap, FloatMap), VisionError>> = match params.threads {
        1 => sorted.iter().map(|b| one(b)).collect(),
        0 => sorted.par_iter().map(|b| one(b)).collect(),
        t => crate::matching::pool(t)?.install(|| sorted.par_iter().map(|b| one(b)).collect()),
    };
    let mut disparity = FloatMap::filled(w, h, f32::NAN);
    let mut score = FloatMap::filled(w, h, f32::NAN);
    for (b, part) in sorted.iter().zip(parts) {
        let (d, s) = part?;
        let n = b.rows.start * w..b.rows.end * w;
        disparity.data[n.clone()].copy_from_slice(&d.data);
        score.data[n].copy_from_slice(&s.data);
    }
    Ok(Disparity { disparity, score })
}

/// One band's disparities and scores (its rows only).
fn match_band(
    left: &GrayImage,
    right: &GrayImage,
    params: &MatchParams,
    band: &RowBand,
) -> Result<(FloatMap, FloatMap), VisionError> {
    let (w, h) = (left.width, left.height);
    let r = params.window / 2;
    let (y0, y1) = (band.rows.start, band.rows.end);
    let (mid, half) = match params.direction {
        Direction::Horizontal => (0, 0),
        Direction::Vertical => {
            let mid = (i64::from(band.min_disparity) + i64::from(band.max_disparity)).div_euclid(2);
            (mid, (i64::from(band.max_disparity) - mid).max(mid - i64::from(band.min_disparity)) as usize)
        }
    };
    // Crop rows [top, top + rows) of image 1, the same rows moved by -mid of image 2;
    // along rows the crop stays inside the image, grown to a window if the band is thin.
    let mut top = y0 as i64 - (r + half) as i64;
    let mut rows = (y1 - y0) + 2 * (r + half);
    if params.direction == Direction::Horizontal {
        let bottom = (y1 + r).min(h) as i64;
        top = top.max(0);
        rows = (bottom - top) as usize;
        if rows < params.window {
            let grow = params.window.min(h);
            top = top.min((h - grow) as i64);
            rows = grow;
        }
    }
    let crop = |img: &GrayImage, shift: i64| {
        GrayImage::from_fn(w, rows, |x, c| {
            let y = top + c as i64 - shift;
            if (0..h as i64).contains(&y) { img.data[y as usize * w + x] } else { 0 }
        })
    };
    let (a, b) = (crop(left, 0), crop(right, mid));
    let p = MatchParams {
        min_disparity: (i64::from(band.min_disparity) - mid) as i32,
        max_disparity: (i64::from(band.max_disparity) - mid) as i32,
        threads: 1,
        ..params.clone()
    };
    let out = crate::match_pair(&a, &b, &p)?;
    let first = (y0 as i64 - top) as usize;
    let keep = |m: &FloatMap, add: f32| FloatMap {
        width: w,
        height: y1 - y0,
        data: m.data[first * w..(first + y1 - y0) * w].iter().map(|v| v + add).collect(),
    };
    Ok((keep(&out.disparity, mid as f32), keep(&out.score, 0.0)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::textured_pair;

    fn bits(m: &FloatMap) -> Vec<u32> {
        m.data.iter().map(|v| v.to_bits()).collect()
    }

    #[test]
    fn bands_along_rows_match_as_the_whole_image_does_with_their_range() {
        let (l, r) = textured_pair(96, 80, 16, 3);
        let p = MatchParams { min_disparity: 0, max_disparity: 15, threads: 1, ..MatchParams::default() };
        let whole = crate::match_pair(&l, &r, &p).unwrap();
        // Bands of 1, 5 and 30 rows, at the top and the bottom, the full range each.
        let cuts = [0, 1, 6, 36, 66, 75, 80];
        let bands: Vec<RowBand> =
            cuts.windows(2).map(|c| RowBand { rows: c[0]..c[1], min_disparity: 0, max_disparity: 15 }).collect();
        for threads in [1, 0] {
            let banded = match_pair_banded(&l, &r, &MatchParams { threads, ..p.clone() }, &bands).unwrap();
            assert_eq!(bits(&banded.disparity), bits(&whole.disparity), "threads {threads}");
            assert_eq!(bits(&banded.score), bits(&whole.score));
        }
        // A band of its own range is the whole image's with that range on its rows.
        let narrow = MatchParams { min_disparity: 4, max_disparity: 9, ..p.clone() };
        let whole_narrow = crate::match_pair(&l, &r, &narrow).unwrap();
        let bands = [
            RowBand { rows: 0..40, min_disparity: 0, max_disparity: 15 },
            RowBand { rows: 40..80, min_disparity: 4, max_disparity: 9 },
        ];
        let banded = match_pair_banded(&l, &r, &p, &bands).unwrap();
        assert_eq!(bits(&banded.disparity)[..40 * 96], bits(&whole.disparity)[..40 * 96]);
        assert_eq!(bits(&banded.disparity)[40 * 96..], bits(&whole_narrow.disparity)[40 * 96..]);
        // Rows in no band have none.
        let some = match_pair_banded(&l, &r, &p, &bands[1..]).unwrap();
        assert!(some.disparity.data[..40 * 96].iter().all(|v| v.is_nan()));
    }

    #[test]
    fn bands_along_columns_find_the_disparities_the_whole_image_finds() {
        let (l, r) = textured_pair(80, 96, 16, 5);
        let (l, r) = (l.transposed(), r.transposed());
        let p = MatchParams {
            min_disparity: 0,
            max_disparity: 15,
            direction: Direction::Vertical,
            threads: 1,
            ..MatchParams::default()
        };
        let whole = crate::match_pair(&l, &r, &p).unwrap();
        let bands: Vec<RowBand> = [0usize, 8, 40, 70, 80]
            .windows(2)
            .map(|c| RowBand { rows: c[0]..c[1], min_disparity: 0, max_disparity: 15 })
            .collect();
        let banded = match_pair_banded(&l, &r, &p, &bands).unwrap();
        // Where every candidate's window lies inside the image (rows 18 and below: the
        // whole image scores no candidate leaving it, a crop's black rows are scored),
        // the forward winners are the same, and so is every disparity both keep (to the
        // rounding of adding the crop's shift back).
        let (w, r) = (l.width, p.window / 2);
        let inside = |i: usize| i / w >= 15 + r;
        let (mut same, mut both, mut known) = (0, 0, 0);
        for (i, (a, b)) in whole.disparity.data.iter().zip(&banded.disparity.data).enumerate() {
            known += usize::from(a.is_finite() && inside(i));
            if a.is_finite() && b.is_finite() && inside(i) {
                both += 1;
                same += usize::from((a - b).abs() < 1e-4);
            }
        }
        assert!(known > w * 20, "{known}");
        assert!(same == both && both as f64 >= 0.97 * known as f64, "{same} of {both} agree, {known} known");
        // The reverse match cut at the crops keeps more (11 % on this pair of steps).
        let kept = banded.disparity.data.iter().enumerate().filter(|(i, v)| v.is_finite() && inside(*i)).count();
        println!("rows 18 and below: {known} disparities on the whole image, {kept} by bands, {both} in both");
        assert!(kept >= known && (kept as f64) < 1.15 * known as f64, "{kept} kept, {known} on the whole image");
    }

    #[test]
    fn bad_bands_are_refused() {
        let (l, r) = textured_pair(40, 30, 8, 1);
        let p = MatchParams { min_disparity: 0, max_disparity: 7, threads: 1, ..MatchParams::default() };
        let band = |rows: std::ops::Range<usize>, lo, hi| RowBand { rows, min_disparity: lo, max_disparity: hi };
        for bands in [
            vec![band(0..20, 0, 7), band(10..30, 0, 7)],
            vec![band(0..31, 0, 7)],
            vec![band(5..5, 0, 7)],
            vec![band(0..10, 7, 0)],
        ] {
            let e = match_pair_banded(&l, &r, &p, &bands).unwrap_err();
            assert!(e.to_string().contains("band") || e.to_string().contains("range"), "{e}");
        }
    }
}
