//! Colouring maps for viewing: disparity in false colour, "not correlated" in black (as
//! the paper's Figure 8 shows it).

use crate::image::FloatMap;

/// A perceptual-ish rainbow (blue, cyan, green, yellow, red) for `t` in `[0, 1]`.
pub fn rainbow(t: f32) -> [u8; 3] {
    const STOPS: [[f32; 3]; 6] = [
        [48.0, 18.0, 120.0],
        [30.0, 100.0, 230.0],
        [30.0, 200.0, 200.0],
        [120.0, 220.0, 60.0],
        [250.0, 200.0, 40.0],
        [220.0, 40.0, 30.0],
    ];
    let t = if t.is_finite() { t.clamp(0.0, 1.0) } else { 0.0 };
    let s = t * (STOPS.len() - 1) as f32;
    let i = (s.floor() as usize).min(STOPS.len() - 2);
    let f = s - i as f32;
    let mut out = [0u8; 3];
    for c in 0..3 {
        out[c] = (STOPS[i][c] * (1.0 - f) + STOPS[i + 1][c] * f).round() as u8;
    }
    out
}

/// RGB bytes of `map` coloured from `lo` (blue) to `hi` (red); unknown values in black.
pub fn colourise(map: &FloatMap, lo: f32, hi: f32) -> Vec<u8> {
    let span = if hi > lo { hi - lo } else { 1.0 };
    let mut rgb = Vec::with_capacity(map.data.len() * 3);
    for &v in &map.data {
        if v.is_finite() {
            rgb.extend_from_slice(&rainbow((v - lo) / span));
        } else {
            rgb.extend_from_slice(&[0, 0, 0]);
        }
    }
    rgb
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_is_black_and_ends_differ() {
        let m = FloatMap::from_vec(3, 1, vec![0.0, f32::NAN, 10.0]).unwrap();
        let c = colourise(&m, 0.0, 10.0);
        assert_eq!(&c[3..6], &[0, 0, 0]);
        assert_ne!(&c[0..3], &c[6..9]);
    }
}
