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

/// Work of matching one band, in units of one pixel and one disparity: the rows the crop
/// holds (the band's, the window's `2r` and, along columns, the range's span, which the
/// crop of image 1 adds on both sides together) times the disparities the kernel scores
/// (whole vectors of 16) plus [`PER_PIXEL_WORK`].
fn band_work(rows: usize, lo: i32, hi: i32, window: usize, direction: Direction) -> f64 {
    let span = (i64::from(hi) - i64::from(lo)).max(0) as usize;
    let crop = rows + 2 * (window / 2) + if direction == Direction::Vertical { span + 1 } else { 0 };
    (crop as f64) * ((span + 1).div_ceil(16) as f64 * 16.0 + PER_PIXEL_WORK)
}

/// The work per pixel that does not depend on the disparities (window statistics, the
/// decisions), in disparities: measured on the AVX2 kernel, about one vector's worth.
const PER_PIXEL_WORK: f64 = 16.0;

/// `bands` (sorted by row, not overlapping) regrouped to cost less to match: runs of
/// adjacent bands merged into one band of their rows and the union of their ranges,
/// where one crop of the union is less work than the crops of each (the regrouping of
/// least modelled work, by dynamic programming over the runs). Along columns each band's
/// crop of image 1 grows by its range's span, so that neighbouring bands of similar
/// ranges are cheaper together; along rows merging saves only the window's rows. Every
/// row keeps a range that contains its own, so a pixel is searched over at least the
/// disparities it was given.
pub fn regroup_bands(bands: &[RowBand], window: usize, direction: Direction) -> Vec<RowBand> {
    let n = bands.len();
    if n < 2 {
        return bands.to_vec();
    }
    // best[j]: the least work for bands[..j]; from[j]: where its last group starts.
    let mut best = vec![f64::INFINITY; n + 1];
    let mut from = vec![0usize; n + 1];
    best[0] = 0.0;
    for j in 1..=n {
        let (mut lo, mut hi, mut rows) = (i32::MAX, i32::MIN, 0usize);
        for i in (0..j).rev() {
            let b = &bands[i];
            if i + 1 < j && b.rows.end != bands[i + 1].rows.start {
                break;
            }
            (lo, hi, rows) = (lo.min(b.min_disparity), hi.max(b.max_disparity), rows + b.rows.len());
            let work = best[i] + band_work(rows, lo, hi, window, direction);
            if work < best[j] {
                (best[j], from[j]) = (work, i);
            }
        }
    }
    let mut out = Vec::new();
    let mut j = n;
    while j > 0 {
        let group = &bands[from[j]..j];
        out.push(RowBand {
            rows: group[0].rows.start..group[group.len() - 1].rows.end,
            min_disparity: group.iter().map(|b| b.min_disparity).min().unwrap_or(0),
            max_disparity: group.iter().map(|b| b.max_disparity).max().unwrap_or(0),
        });
        j = from[j];
    }
    out.reverse();
    out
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
    fn regrouping_merges_similar_neighbours_along_columns_and_keeps_every_range() {
        let band = |rows: std::ops::Range<usize>, lo, hi| RowBand { rows, min_disparity: lo, max_disparity: hi };
        // Four bands of one range: one crop along columns; along rows too (merging saves
        // the window's rows and nothing is searched in vain).
        let same: Vec<RowBand> = (0..4).map(|i| band(32 * i..32 * (i + 1), -60, -20)).collect();
        assert_eq!(regroup_bands(&same, 7, Direction::Vertical), vec![band(0..128, -60, -20)]);
        assert_eq!(regroup_bands(&same, 7, Direction::Horizontal), vec![band(0..128, -60, -20)]);
        // Far apart ranges stay apart: merging would search 200 more disparities on each.
        let apart = vec![band(0..32, 10, 30), band(32..64, 200, 220)];
        assert_eq!(regroup_bands(&apart, 7, Direction::Vertical), apart);
        // A gap between bands is never bridged.
        let gap = vec![band(0..32, 10, 30), band(40..72, 10, 30)];
        assert_eq!(regroup_bands(&gap, 7, Direction::Vertical), gap);
        // A ramp of ranges, as the ground gives: the groups cover the same rows, each row's
        // range contains its own, and the modelled work is no more than the bands'.
        let ramp: Vec<RowBand> =
            (0..16i32).map(|i| band(32 * i as usize..32 * (i as usize + 1), -(40 + 8 * i), -(8 + 7 * i))).collect();
        for dir in [Direction::Vertical, Direction::Horizontal] {
            let out = regroup_bands(&ramp, 7, dir);
            let work = |bs: &[RowBand]| {
                bs.iter().map(|b| band_work(b.rows.len(), b.min_disparity, b.max_disparity, 7, dir)).sum::<f64>()
            };
            assert!(work(&out) <= work(&ramp), "{dir:?}");
            assert_eq!(out.first().map(|b| b.rows.start), Some(0));
            assert_eq!(out.last().map(|b| b.rows.end), Some(512));
            assert!(out.windows(2).all(|w| w[0].rows.end == w[1].rows.start));
            for b in &ramp {
                let g = out.iter().find(|g| g.rows.start <= b.rows.start && b.rows.end <= g.rows.end).unwrap();
                assert!(g.min_disparity <= b.min_disparity && g.max_disparity >= b.max_disparity);
            }
            if dir == Direction::Vertical {
                assert!(out.len() < ramp.len(), "along columns some neighbours merge: {out:?}");
            }
        }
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
