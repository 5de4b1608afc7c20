//! Seeded synthetic pairs for benchmarks and tests.

use crate::image::GrayImage;

/// A seeded textured pair (the one `vap stereo bench` and the benchmarks use): smoothed noise, and the same scene seen with a disparity that
/// varies over the image (ramp and steps within `0..dcount`).
pub fn textured_pair(w: usize, h: usize, dcount: usize) -> (GrayImage, GrayImage) {
    let mut state = 0x5eed_u64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 40) as u32
    };
    let tw = w + dcount + 2;
    let noise: Vec<u32> = (0..tw * h).map(|_| next() & 255).collect();
    let tex = |x: usize, y: usize| -> u8 {
        let x1 = (x + 1).min(tw - 1);
        let y1 = (y + 1).min(h - 1);
        ((noise[y * tw + x] + noise[y * tw + x1] + noise[y1 * tw + x] + noise[y1 * tw + x1]) / 4) as u8
    };
    let dmax = dcount.saturating_sub(1);
    let disp = |x: usize, y: usize| -> usize {
        let ramp = x * dmax / w.max(1);
        let step = if (y / 32).is_multiple_of(2) { 0 } else { dmax / 4 };
        (ramp / 2 + step).min(dmax)
    };
    let left = GrayImage::from_fn(w, h, |x, y| tex(x + dcount, y));
    let right = GrayImage::from_fn(w, h, |x, y| tex(x + dcount - disp(x, y), y));
    (left, right)
}
