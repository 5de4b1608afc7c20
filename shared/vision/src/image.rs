//! Image types: 8-bit grey images and `f32` maps (disparity, depth, scores).
//!
//! Both are plain row-major buffers with public fields, so that any crate can build
//! one without ceremony: pixel `(x, y)` is `data[y * width + x]`.
//!
//! ```
//! use vap_vision::image::{FloatMap, GrayImage};
//! let img = GrayImage::from_fn(4, 3, |x, y| (x + 10 * y) as u8);
//! assert_eq!(img.get(2, 1), 12);
//! let mut map = FloatMap::filled(4, 3, f32::NAN);
//! map.set(0, 0, 1.5);
//! assert!(map.get(1, 0).is_nan());
//! ```

use crate::error::VisionError;

/// A row-major grid of pixels: pixel `(x, y)` is `data[y * width + x]`.
/// [`GrayImage`] and [`FloatMap`] are its two uses.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Grid<T> {
    /// Width in pixels (columns).
    pub width: usize,
    /// Height in pixels (rows).
    pub height: usize,
    /// `width * height` values, row by row.
    pub data: Vec<T>,
}

/// An 8-bit grey image.
pub type GrayImage = Grid<u8>;

/// A map of `f32` values (disparities, depths, scores). By convention NaN
/// (and, when read from a PFM file, infinity) means "unknown".
pub type FloatMap = Grid<f32>;

impl<T: Copy> Grid<T> {
    /// A `width x height` grid filled with `value`.
    pub fn filled(width: usize, height: usize, value: T) -> Self {
        Self { width, height, data: vec![value; width * height] }
    }

    /// Wraps a buffer, checking its length.
    pub fn from_vec(width: usize, height: usize, data: Vec<T>) -> Result<Self, VisionError> {
        check_len(width, height, data.len())?;
        Ok(Self { width, height, data })
    }

    /// Builds a grid from a function of `(x, y)`.
    pub fn from_fn(width: usize, height: usize, mut f: impl FnMut(usize, usize) -> T) -> Self {
        let mut data = Vec::with_capacity(width * height);
        for y in 0..height {
            for x in 0..width {
                data.push(f(x, y));
            }
        }
        Self { width, height, data }
    }

    /// The value at `(x, y)`. Panics outside the grid, like slice indexing.
    #[inline]
    pub fn get(&self, x: usize, y: usize) -> T {
        self.data[y * self.width + x]
    }

    /// Sets the value at `(x, y)`.
    #[inline]
    pub fn set(&mut self, x: usize, y: usize, value: T) {
        self.data[y * self.width + x] = value;
    }

    /// Row `y` as a slice.
    #[inline]
    pub fn row(&self, y: usize) -> &[T] {
        &self.data[y * self.width..(y + 1) * self.width]
    }

    /// The transposed grid (`(x, y)` becomes `(y, x)`): turns vertical epipolar lines
    /// into horizontal ones.
    pub fn transposed(&self) -> Self {
        transpose(self.width, self.height, &self.data)
            .map(|data| Self { width: self.height, height: self.width, data })
            .unwrap_or_else(|| self.clone())
    }

    /// A copy of the rectangle `x0..x0+width`, `y0..y0+height` (clipped to the grid).
    pub fn crop(&self, x0: usize, y0: usize, width: usize, height: usize) -> Self {
        let x1 = (x0 + width).min(self.width);
        let y1 = (y0 + height).min(self.height);
        let x0 = x0.min(x1);
        let y0 = y0.min(y1);
        Self::from_fn(x1 - x0, y1 - y0, |x, y| self.get(x0 + x, y0 + y))
    }
}

impl Grid<u8> {
    /// The standard deviation of the grey levels over the `window` x `window` square
    /// centred on each pixel (`window` odd), NaN where the square leaves the image: how
    /// much texture a correlation window there has (a flat sky has its sensor noise).
    pub fn window_std(&self, window: usize) -> FloatMap {
        let (w, h, r) = (self.width, self.height, window / 2);
        // Integral images of I and I², one row and column of zeros first.
        let (mut s1, mut s2) = (vec![0u64; (w + 1) * (h + 1)], vec![0u64; (w + 1) * (h + 1)]);
        for y in 0..h {
            let (mut a1, mut a2) = (0u64, 0u64);
            for x in 0..w {
                let v = u64::from(self.data[y * w + x]);
                (a1, a2) = (a1 + v, a2 + v * v);
                s1[(y + 1) * (w + 1) + x + 1] = s1[y * (w + 1) + x + 1] + a1;
                s2[(y + 1) * (w + 1) + x + 1] = s2[y * (w + 1) + x + 1] + a2;
            }
        }
        let n = (2 * r + 1) * (2 * r + 1);
        FloatMap::from_fn(w, h, |x, y| {
            if x < r || y < r || x + r >= w || y + r >= h {
                return f32::NAN;
            }
            let (x0, y0, x1, y1) = (x - r, y - r, x + r + 1, y + r + 1);
            let sum =
                |s: &[u64]| s[y1 * (w + 1) + x1] + s[y0 * (w + 1) + x0] - s[y0 * (w + 1) + x1] - s[y1 * (w + 1) + x0];
            let (m1, m2) = (sum(&s1) as f64, sum(&s2) as f64);
            let var = (n as f64 * m2 - m1 * m1) / (n as f64 * n as f64);
            var.max(0.0).sqrt() as f32
        })
    }

    /// The image at half resolution: each pixel the rounded mean of a 2x2 block (an odd
    /// last row or column is dropped).
    pub fn halved(&self) -> Self {
        let (w, h) = (self.width / 2, self.height / 2);
        Self::from_fn(w, h, |x, y| {
            let at = |dx: usize, dy: usize| u16::from(self.data[(2 * y + dy) * self.width + 2 * x + dx]);
            ((at(0, 0) + at(1, 0) + at(0, 1) + at(1, 1) + 2) / 4) as u8
        })
    }
}

impl Grid<f32> {
    /// The finite values' minimum and maximum, or `None` if there is none.
    pub fn finite_range(&self) -> Option<(f32, f32)> {
        let mut it = self.data.iter().copied().filter(|v| v.is_finite());
        let first = it.next()?;
        Some(it.fold((first, first), |(lo, hi), v| (lo.min(v), hi.max(v))))
    }

    /// Number of finite (known) values.
    pub fn count_finite(&self) -> usize {
        self.data.iter().filter(|v| v.is_finite()).count()
    }
}

fn check_len(width: usize, height: usize, len: usize) -> Result<(), VisionError> {
    let expected = width
        .checked_mul(height)
        .ok_or_else(|| VisionError::InvalidParameter(format!("image size {width}x{height} overflows")))?;
    if expected != len {
        return Err(VisionError::BadData { width, height, expected, len });
    }
    Ok(())
}

/// Cache-blocked transpose; `None` when the buffer is empty.
fn transpose<T: Copy>(width: usize, height: usize, src: &[T]) -> Option<Vec<T>> {
    let first = *src.first()?;
    let mut out = vec![first; width * height];
    const B: usize = 32;
    for y0 in (0..height).step_by(B) {
        for x0 in (0..width).step_by(B) {
            for y in y0..(y0 + B).min(height) {
                for x in x0..(x0 + B).min(width) {
                    out[x * height + y] = src[y * width + x];
                }
            }
        }
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn halved_averages_blocks() {
        let img = GrayImage::from_vec(3, 2, vec![0, 2, 9, 4, 7, 9]).unwrap();
        let half = img.halved();
        assert_eq!((half.width, half.height, half.data), (1, 1, vec![3]));
    }

    #[test]
    fn window_std_is_the_squares_spread() {
        // A flat image has none; a checkerboard of 0 and 2 has 1 in every odd window
        // up to the edge effect of an odd count: over 3x3, 5 of one level and 4 of the
        // other, sqrt(20/81) * 2 = 0.9938.
        let flat = GrayImage::from_fn(9, 7, |_, _| 140);
        let s = flat.window_std(3);
        assert!(s.get(0, 3).is_nan() && s.get(4, 0).is_nan() && s.get(8, 3).is_nan());
        assert_eq!(s.get(4, 3), 0.0);
        let board = GrayImage::from_fn(9, 7, |x, y| if (x + y) % 2 == 0 { 0 } else { 2 });
        let s = board.window_std(3);
        assert!((s.get(4, 3) - (20.0f32 / 81.0).sqrt() * 2.0).abs() < 1e-6, "{}", s.get(4, 3));
        assert!((s.get(1, 1) - s.get(4, 3)).abs() < 1e-6);
        // A ramp 0, 1, 2 along x: over 3x3 the variance is 2/3.
        let ramp = GrayImage::from_fn(5, 5, |x, _| x as u8);
        assert!((ramp.window_std(3).get(2, 2) - (2.0f32 / 3.0).sqrt()).abs() < 1e-6);
    }

    #[test]
    fn transpose_round_trips() {
        let img = GrayImage::from_fn(37, 53, |x, y| (x * 7 + y * 13) as u8);
        let t = img.transposed();
        assert_eq!((t.width, t.height), (53, 37));
        assert_eq!(t.get(5, 9), img.get(9, 5));
        assert_eq!(t.transposed(), img);
        let m = FloatMap::from_fn(3, 2, |x, y| (x + 10 * y) as f32);
        assert_eq!(m.transposed().get(1, 2), m.get(2, 1));
    }

    #[test]
    fn from_vec_checks_length() {
        assert!(GrayImage::from_vec(3, 3, vec![0; 8]).is_err());
        assert!(FloatMap::from_vec(2, 2, vec![0.0; 4]).is_ok());
    }

    #[test]
    fn crop_clips() {
        let img = GrayImage::from_fn(10, 10, |x, y| (x + 10 * y) as u8);
        let c = img.crop(8, 7, 5, 5);
        assert_eq!((c.width, c.height), (2, 3));
        assert_eq!(c.get(0, 0), 78);
    }
}
