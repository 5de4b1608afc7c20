//! Helpers shared by the unit tests: seeded images (the real-data folder is
//! [`crate::data::stereo_data_or_skip`]).

use crate::image::GrayImage;

/// A small deterministic generator (splitmix64).
pub(crate) struct Rng(pub u64);

impl Rng {
    pub(crate) fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    pub(crate) fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// A seeded textured pair: a smoothed random texture and the same texture seen with a
/// disparity that varies slowly over the image, plus a little noise.
pub(crate) fn textured_pair(w: usize, h: usize, dmax: usize, seed: u64) -> (GrayImage, GrayImage) {
    let mut rng = Rng(seed);
    let tw = w + dmax + 4;
    let raw: Vec<f64> = (0..tw * h).map(|_| rng.unit()).collect();
    // 3x3 blur: texture with some spatial correlation, like a real image.
    let tex = |x: usize, y: usize| -> f64 {
        let mut s = 0.0;
        for j in 0..3 {
            for i in 0..3 {
                let xx = (x + i).min(tw - 1);
                let yy = (y + j).min(h - 1);
                s += raw[yy * tw + xx];
            }
        }
        s / 9.0
    };
    let left = GrayImage::from_fn(w, h, |x, y| (tex(x + dmax, y) * 255.0).round() as u8);
    let right = GrayImage::from_fn(w, h, |x, y| {
        // disparity in [1, dmax - 1], a ramp plus a step.
        let d = 1 + (x * (dmax - 2)) / w.max(1) / 2 + if y > h / 2 { dmax / 3 } else { 0 };
        let d = d.min(dmax - 1);
        let v = tex((x + dmax).saturating_sub(d), y) * 255.0 + (rng.unit() - 0.5) * 4.0;
        v.round().clamp(0.0, 255.0) as u8
    });
    (left, right)
}
