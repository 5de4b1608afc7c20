//! The public matching entry point.

use crate::error::VisionError;
use crate::image::GrayImage;
use crate::params::{Direction, Disparity, MatchParams};

/// Checks that the pair and the parameters can be matched.
pub(crate) fn check_pair(left: &GrayImage, right: &GrayImage, params: &MatchParams) -> Result<(), VisionError> {
    for (name, img) in [("image 1", left), ("image 2", right)] {
        if img.data.len() != img.width * img.height {
            return Err(VisionError::BadData {
                width: img.width,
                height: img.height,
                expected: img.width * img.height,
                len: img.data.len(),
            });
        }
        if img.width == 0 || img.height == 0 {
            return Err(VisionError::InvalidParameter(format!("{name} is empty")));
        }
    }
    if (left.width, left.height) != (right.width, right.height) {
        return Err(VisionError::SizeMismatch {
            what: "image 2".into(),
            a_width: right.width,
            a_height: right.height,
            b_width: left.width,
            b_height: left.height,
        });
    }
    let (w, h) = match params.direction {
        Direction::Horizontal => (left.width, left.height),
        Direction::Vertical => (left.height, left.width),
    };
    params.validate(w, h)
}

/// Dense matching of a rectified pair: for every pixel of `left` (image 1), the disparity
/// of its best match in `right` (image 2) along the epipolar line, validated by the
/// reverse match, refined to sub-pixel, with the score of the winner beside it.
///
/// See the crate documentation for the exact contract (borders, flat windows, ties).
/// Errors: images of different sizes, an empty or too wide disparity range, a window
/// that is even, outside 3..=19 or wider than the image, a bad tolerance.
pub fn match_pair(left: &GrayImage, right: &GrayImage, params: &MatchParams) -> Result<Disparity, VisionError> {
    check_pair(left, right, params)?;
    let pool = match params.threads {
        0 | 1 => None,
        t => Some(pool(t)?),
    };
    let run = || match params.direction {
        Direction::Horizontal => crate::fast::match_horizontal(left, right, params),
        Direction::Vertical => {
            let t = crate::fast::match_horizontal(&left.transposed(), &right.transposed(), params);
            Disparity { disparity: t.disparity.transposed(), score: t.score.transposed() }
        }
    };
    Ok(match pool {
        Some(pool) => pool.install(run),
        None => run(),
    })
}

/// One rayon pool per requested thread count, built once and kept for the process (a
/// rover or a bench calls the matcher many times; building threads each call would cost
/// more than a small match).
pub(crate) fn pool(threads: usize) -> Result<std::sync::Arc<rayon::ThreadPool>, VisionError> {
    use std::collections::BTreeMap;
    use std::sync::{Arc, Mutex, OnceLock};
    static POOLS: OnceLock<Mutex<BTreeMap<usize, Arc<rayon::ThreadPool>>>> = OnceLock::new();
    let mut pools = POOLS.get_or_init(|| Mutex::new(BTreeMap::new())).lock().unwrap_or_else(|e| e.into_inner());
    if let Some(p) = pools.get(&threads) {
        return Ok(p.clone());
    }
    let p = Arc::new(
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(|i| format!("vap-vision-{i}"))
            .build()
            .map_err(|e| VisionError::InvalidParameter(format!("cannot start {threads} threads: {e}")))?,
    );
    pools.insert(threads, p.clone());
    Ok(p)
}
