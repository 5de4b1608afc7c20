//! Deterministic hashing, a tiny per-cell random generator and gradient noise.
//!
//! Everything here is a pure function of the seed and the integer lattice
//! coordinates, so the site is the same on every machine and in every thread.

/// SplitMix64 finaliser: a good 64-bit mixer.
#[inline]
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Hash of a seed, a layer tag and a 2D lattice cell.
#[inline]
pub fn hash_cell(seed: u64, layer: u64, ix: i64, iy: i64) -> u64 {
    mix64(
        seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ mix64(layer.wrapping_add(0x632B_E59B_D9B4_E019))
            ^ (ix as u64).wrapping_mul(0xD6E8_FEB8_6659_FD93)
            ^ (iy as u64).wrapping_mul(0xA076_1D64_78BD_642F).rotate_left(29),
    )
}

/// A small deterministic generator (SplitMix64) for per-cell object lists.
#[derive(Debug, Clone)]
pub struct CellRng(u64);

impl CellRng {
    /// A generator for one cell of one layer.
    pub fn new(seed: u64, layer: u64, ix: i64, iy: i64) -> Self {
        Self(hash_cell(seed, layer, ix, iy))
    }
    /// Next 64 random bits.
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        mix64(self.0)
    }
    /// Uniform in [0, 1).
    #[inline]
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
    /// Uniform in [lo, hi).
    #[inline]
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }
    /// Poisson-distributed count of mean `lambda` (Knuth; split for large means).
    pub fn poisson(&mut self, lambda: f64) -> u32 {
        let mut remaining = lambda.max(0.0);
        let mut n = 0u32;
        while remaining > 0.0 {
            let step = remaining.min(20.0);
            remaining -= step;
            let limit = (-step).exp();
            let mut p = self.unit();
            while p > limit {
                n += 1;
                p *= self.unit();
            }
        }
        n
    }
    /// A sample of a power law truncated to [lo, hi]: cumulative N(>x) ~ x^-exponent.
    pub fn power_law(&mut self, lo: f64, hi: f64, exponent: f64) -> f64 {
        let u = self.unit();
        let a = lo.powf(-exponent);
        let b = hi.powf(-exponent);
        (a - u * (a - b)).powf(-1.0 / exponent)
    }
}

/// `floor` as an integer without a libm call (exact for |x| < 2^52).
#[inline(always)]
pub fn ifloor(x: f64) -> i64 {
    let i = x as i64;
    if (i as f64) > x { i - 1 } else { i }
}

/// The key of one noise layer (one octave): mixes seed and layer once.
#[inline]
pub fn layer_key(seed: u64, layer: u64) -> u64 {
    mix64(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ mix64(layer.wrapping_add(0x632B_E59B_D9B4_E019)))
}

/// Hash of a lattice point under a layer key (one mix).
#[inline(always)]
fn hash_point(key: u64, ix: i64, iy: i64) -> u64 {
    mix64(
        key ^ (ix as u64).wrapping_mul(0xD6E8_FEB8_6659_FD93)
            ^ (iy as u64).wrapping_mul(0xA076_1D64_78BD_642F).rotate_left(29),
    )
}

#[inline]
fn fade(t: f64) -> f64 {
    t * t * t * (t * (t * 6.0 - 15.0) + 10.0)
}

/// 16 unit gradient directions, every 22.5 degrees.
#[allow(clippy::excessive_precision)]
const GRADIENTS: [(f64, f64); 16] = [
    (1.0, 0.0),
    (0.9238795325112867, 0.3826834323650898),
    (std::f64::consts::FRAC_1_SQRT_2, std::f64::consts::FRAC_1_SQRT_2),
    (0.38268343236508984, 0.9238795325112867),
    (6.123233995736766e-17, 1.0),
    (-0.3826834323650897, 0.9238795325112867),
    (-std::f64::consts::FRAC_1_SQRT_2, std::f64::consts::FRAC_1_SQRT_2),
    (-0.9238795325112867, 0.3826834323650899),
    (-1.0, 1.2246467991473532e-16),
    (-0.9238795325112868, -0.38268343236508967),
    (-std::f64::consts::FRAC_1_SQRT_2, -std::f64::consts::FRAC_1_SQRT_2),
    (-0.3826834323650895, -0.9238795325112868),
    (-1.8369701987210297e-16, -1.0),
    (0.38268343236509, -0.9238795325112866),
    (std::f64::consts::FRAC_1_SQRT_2, -std::f64::consts::FRAC_1_SQRT_2),
    (0.9238795325112868, -0.38268343236508956),
];

/// Perlin gradient noise at (x, y) in lattice units, in about [-1, 1].
#[inline]
pub fn gradient_noise(seed: u64, layer: u64, x: f64, y: f64) -> f64 {
    keyed_noise(layer_key(seed, layer), x, y)
}

/// Perlin gradient noise under a precomputed [`layer_key`].
#[inline]
pub fn keyed_noise(key: u64, x: f64, y: f64) -> f64 {
    let (ix, iy) = (ifloor(x), ifloor(y));
    let (fx, fy) = (x - ix as f64, y - iy as f64);
    let dot = |cx: i64, cy: i64, dx: f64, dy: f64| {
        let (gx, gy) = GRADIENTS[(hash_point(key, cx, cy) >> 60) as usize];
        gx * dx + gy * dy
    };
    let n00 = dot(ix, iy, fx, fy);
    let n10 = dot(ix + 1, iy, fx - 1.0, fy);
    let n01 = dot(ix, iy + 1, fx, fy - 1.0);
    let n11 = dot(ix + 1, iy + 1, fx - 1.0, fy - 1.0);
    let (u, v) = (fade(fx), fade(fy));
    let a = n00 + u * (n10 - n00);
    let b = n01 + u * (n11 - n01);
    // Perlin 2D peaks at about 0.7: scale to about [-1, 1].
    1.42 * (a + v * (b - a))
}

/// (sin, cos) of the rotation of octave `o`: 0.5 o + 0.3 radians.
#[allow(clippy::excessive_precision)]
const OCTAVE_ROTATION: [(f64, f64); 16] = [
    (0.29552020666133955, 0.955336489125606),
    (0.7173560908995228, 0.6967067093471654),
    (0.963558185417193, 0.26749882862458735),
    (0.9738476308781951, -0.2272020946930871),
    (0.7457052121767203, -0.6662760212798241),
    (0.3349881501559051, -0.9422223406686581),
    (-0.1577456941432482, -0.9874797699088649),
    (-0.6118578909427189, -0.7909677119144168),
    (-0.9161659367494549, -0.40079917207997545),
    (-0.9961646088358407, 0.0874989834394464),
    (-0.8322674422239013, 0.5543743361791608),
    (-0.46460217941375737, 0.8855195169413189),
    (0.016813900484349713, 0.9998586363834151),
    (0.49411335113860816, 0.8693974903498253),
    (0.8504366206285644, 0.5260775173811053),
    (0.998543345374605, 0.05395542056264975),
];

/// Fractal sum of gradient noise: `octaves` octaves from wavelength `wavelength`
/// downwards, each half the wavelength and `gain` times the amplitude of the previous.
/// Octaves whose wavelength is below `min_wavelength` fade out (level of detail), so
/// a renderer can ask for what its pixel footprint resolves. Normalised so that the
/// first octave has amplitude 1.
#[inline]
#[allow(clippy::too_many_arguments)]
pub fn fbm(
    seed: u64,
    layer: u64,
    x: f64,
    y: f64,
    wavelength: f64,
    octaves: u32,
    gain: f64,
    min_wavelength: f64,
) -> f64 {
    LayerKeys::new(seed, layer).fbm(x, y, wavelength, octaves, gain, min_wavelength)
}

/// The per-octave keys of one fractal layer, computed once (octave `o` uses layer
/// `layer + o`), so that evaluating the layer costs four point hashes per octave.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LayerKeys([u64; 16]);

impl LayerKeys {
    /// Keys of the layer `layer` under `seed`.
    pub fn new(seed: u64, layer: u64) -> Self {
        Self(std::array::from_fn(|o| layer_key(seed, layer + o as u64)))
    }

    /// [`fbm`] with these keys (at most 16 octaves).
    #[inline]
    pub fn fbm(&self, x: f64, y: f64, wavelength: f64, octaves: u32, gain: f64, min_wavelength: f64) -> f64 {
        let mut sum = 0.0;
        let mut amp = 1.0;
        let mut wl = wavelength;
        let mut inv = 1.0 / wavelength;
        let inv_min = if min_wavelength > 0.0 { 1.0 / min_wavelength } else { f64::INFINITY };
        for (key, &(s, c)) in self.0.iter().zip(&OCTAVE_ROTATION).take(octaves.min(16) as usize) {
            if wl < min_wavelength {
                break;
            }
            // Fade an octave in over the last factor of two above the cut-off.
            let weight = (wl * inv_min - 1.0).clamp(0.0, 1.0);
            // Rotate each octave a little so lattice artefacts do not line up.
            let (rx, ry) = (c * x - s * y, s * x + c * y);
            sum += weight * amp * keyed_noise(*key, rx * inv, ry * inv);
            amp *= gain;
            wl *= 0.5;
            inv *= 2.0;
        }
        sum
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gradients_are_unit_and_distinct() {
        for (i, &(c, s)) in GRADIENTS.iter().enumerate() {
            assert!(((c * c + s * s) - 1.0).abs() < 1e-12, "{i}: {c} {s}");
            let angle = s.atan2(c).to_degrees().rem_euclid(360.0);
            assert!((angle - 22.5 * i as f64).abs() < 1e-9, "{i}: {angle}");
        }
    }

    #[test]
    fn noise_is_deterministic_bounded_and_seed_dependent() {
        let mut max = 0.0f64;
        let mut differ = 0;
        for i in 0..2000 {
            let (x, y) = (i as f64 * 0.37, i as f64 * -0.21 + 5.0);
            let a = gradient_noise(7, 1, x, y);
            assert_eq!(a, gradient_noise(7, 1, x, y));
            max = max.max(a.abs());
            if (a - gradient_noise(8, 1, x, y)).abs() > 1e-6 {
                differ += 1;
            }
        }
        assert!(max < 1.1 && max > 0.5, "{max}");
        assert!(differ > 1800, "{differ}");
    }

    #[test]
    fn poisson_and_power_law_have_the_right_statistics() {
        let mut rng = CellRng::new(1, 2, 3, 4);
        let n = 20_000;
        let mean = (0..n).map(|_| rng.poisson(3.5) as f64).sum::<f64>() / n as f64;
        assert!((mean - 3.5).abs() < 0.08, "{mean}");
        let mean = (0..n).map(|_| rng.poisson(45.0) as f64).sum::<f64>() / n as f64;
        assert!((mean - 45.0).abs() < 0.4, "{mean}");
        // N(>2) / N(>1) = 2^-2 for exponent 2 on [1, 100].
        let xs: Vec<f64> = (0..n).map(|_| rng.power_law(1.0, 100.0, 2.0)).collect();
        assert!(xs.iter().all(|&x| (1.0..=100.0).contains(&x)));
        let above2 = xs.iter().filter(|&&x| x > 2.0).count() as f64 / n as f64;
        assert!((above2 - 0.25).abs() < 0.015, "{above2}");
    }
}
