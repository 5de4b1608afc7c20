//! The procedural Mars site: exact height and material at any point.
//!
//! Site frame: x east, y north, z up, metres, origin at the centre of the site.
//! The height is
//!
//! `h(x, y) = max(G(x, y), rocks(x, y)) + roughness(x, y)`
//!
//! with `G` the fractal relief plus the craters, `rocks` the upper envelope of the rock
//! shapes sitting on `G`, and a fine roughness (50 cm to 2 cm wavelengths, weaker on sand).
//! Craters and rocks are generated per lattice cell from a hash of the seed and the cell,
//! so a point query only looks at the 3x3 neighbouring cells of each layer and nothing
//! is stored: memory is a few hundred bytes whatever the site's size.

use crate::config::SiteConfig;
use crate::noise::{CellRng, LayerKeys, keyed_noise, mix64};
use std::cell::OnceCell;

const L_RELIEF: u64 = 10;
const L_ROUGH: u64 = 100;
const L_SAND: u64 = 200;
const L_ALBEDO_LARGE: u64 = 300;
/// Layer of the fine albedo texture (used by the renderer).
pub(crate) const L_ALBEDO_FINE: u64 = 400;
const L_CRATER: u64 = 1000;
const L_FIELD: u64 = 2000;
const L_ROCK_LARGE: u64 = 3000;
const L_ROCK_SMALL: u64 = 3001;

/// Cell sizes of the rock layers (metres): the largest rock footprint must stay below.
const LARGE_ROCK_CELL: f64 = 4.0;
const SMALL_ROCK_CELL: f64 = 1.0;
/// Footprint diameters of the rocks of a site set by abundance (metres): the
/// smallest generated (finer ones are part of the roughness), the split between
/// the small and the large rock layers, and the largest.
const ABUNDANCE_DIAMETER_M: [f64; 3] = [0.12, 0.6, 1.6];

/// Wavelength of the largest roughness octave and the number of octaves (to 1.6 cm).
const ROUGH_WAVELENGTH: f64 = 0.5;
const ROUGH_OCTAVES: u32 = 5;

/// One crater.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Crater {
    /// Centre, site frame.
    pub x: f64,
    /// Centre, site frame.
    pub y: f64,
    /// Rim-to-rim diameter, metres.
    pub diameter: f64,
    /// Depth of the floor below the surroundings, metres.
    pub depth: f64,
    /// Rim height above the surroundings, metres.
    pub rim: f64,
}

impl Crater {
    /// Radius of influence (rim plus ejecta), metres.
    pub fn influence(&self) -> f64 {
        self.diameter
    }

    /// Height change the crater adds at distance `r` from its centre.
    #[inline]
    pub fn profile(&self, r: f64) -> f64 {
        let radius = 0.5 * self.diameter;
        let rho = r / radius;
        if rho < 1.0 {
            -self.depth + (self.depth + self.rim) * rho * rho
        } else if rho < 2.0 {
            let w = 1.0 - (rho - 1.0) * (rho - 1.0);
            self.rim * w * w / (rho * rho * rho)
        } else {
            0.0
        }
    }
}

/// One rock: a rounded, irregular boulder partly buried in the ground.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rock {
    /// Centre, site frame.
    pub x: f64,
    /// Centre, site frame.
    pub y: f64,
    /// Height of the top above the ground at the centre, metres.
    pub height: f64,
    /// Mean radius of the footprint, metres.
    pub radius: f64,
    /// Shape exponent (smaller: blockier).
    shape: f64,
    /// Irregularity: amplitudes and phases of the 3rd and 5th angular harmonics.
    a3: f64,
    p3: f64,
    a5: f64,
    p5: f64,
    /// Mean albedo of this rock.
    pub albedo: f64,
    /// Noise key of the rock's lumps and facets.
    key: u64,
    /// Tilt of the rock's top (height change per radius, along x and y).
    tilt: (f64, f64),
}

impl Rock {
    /// Radius of the bounding circle.
    pub fn bound(&self) -> f64 {
        self.radius * (1.0 + self.a3 + self.a5)
    }

    /// Height of the rock surface above the ground at its centre at (x, y), or `None`
    /// outside the footprint. The footprint's edge is buried (-0.25 height).
    #[inline]
    pub fn relative_height(&self, x: f64, y: f64) -> Option<f64> {
        let (dx, dy) = (x - self.x, y - self.y);
        let r2 = dx * dx + dy * dy;
        let b = self.bound();
        if r2 >= b * b {
            return None;
        }
        let theta = dy.atan2(dx);
        let reff =
            self.radius * (1.0 + self.a3 * (3.0 * theta + self.p3).cos() + self.a5 * (5.0 * theta + self.p5).cos());
        let q = r2 / (reff * reff);
        if q >= 1.0 {
            return None;
        }
        // Lumps at half and a fifth of the radius, and a tilted top: boulders, not domes.
        let inv = 1.0 / self.radius;
        let (nx, ny) = (dx * inv, dy * inv);
        let lumps = 1.0
            + 0.22 * keyed_noise(self.key, 2.0 * nx, 2.0 * ny)
            + 0.08 * keyed_noise(self.key ^ 0x55, 5.0 * nx, 5.0 * ny)
            + self.tilt.0 * nx
            + self.tilt.1 * ny;
        Some(self.height * (1.25 * (1.0 - q).powf(self.shape) * lumps - 0.25))
    }
}

/// A rock field: a disc where large rocks gather.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RockField {
    /// Centre, site frame.
    pub x: f64,
    /// Centre, site frame.
    pub y: f64,
    /// Radius, metres.
    pub radius: f64,
}

/// Surface class of a point, for scoring (textured or not).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
#[repr(u8)]
pub enum Surface {
    /// Regolith: fine texture.
    Regolith = 1,
    /// Rock: strong texture.
    Rock = 2,
    /// Sand: little texture.
    Sand = 3,
}

/// What the surface is made of at a point: base albedo and relative texture amplitude.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Material {
    /// Mean albedo before fine texture.
    pub albedo: f64,
    /// Relative amplitude of the fine texture.
    pub texture: f64,
    /// Surface class.
    pub surface: Surface,
}

/// The site: its configuration and the precomputed constants of its layers.
#[derive(Debug, Clone)]
pub struct Site {
    cfg: SiteConfig,
    seed: u64,
    crater_bins: Vec<CraterBin>,
    sand_threshold: f64,
    keys: Keys,
    abundance: Option<AbundanceLaw>,
}

/// The rock population of a site set by abundance ([`crate::config::RockConfig::abundance`]):
/// number density `n(D) = c exp(-q D) / D^2` per metre of footprint diameter and
/// square metre, whose footprints `pi D^2 / 4` cover the abundance.
#[derive(Debug, Clone, Copy)]
struct AbundanceLaw {
    /// Golombek and Rapp's exponent, per metre of diameter.
    q: f64,
    /// Mean number of rocks per cell of the large layer, and of the small one.
    lambda_large: f64,
    lambda_small: f64,
}

impl AbundanceLaw {
    fn new(k: f64) -> Self {
        let q = 1.79 + 0.152 / k;
        let [d0, d1, d2] = ABUNDANCE_DIAMETER_M;
        // Covered fraction: c pi / (4 q) (exp(-q d0) - exp(-q d2)) = k.
        let c = 4.0 * q * k / (std::f64::consts::PI * ((-q * d0).exp() - (-q * d2).exp()));
        // Rocks per square metre between two diameters (Simpson's rule on a log scale).
        let count = |a: f64, b: f64| {
            let n = 200;
            let (la, lb) = (a.ln(), b.ln());
            let h = (lb - la) / n as f64;
            // n(D) dD = c exp(-q D) / D dlnD
            let f = |t: f64| {
                let d = t.exp();
                c * (-q * d).exp() / d
            };
            let mut sum = f(la) + f(lb);
            for i in 1..n {
                sum += f(la + i as f64 * h) * if i % 2 == 1 { 4.0 } else { 2.0 };
            }
            sum * h / 3.0
        };
        AbundanceLaw {
            q,
            lambda_large: count(d1, d2) * LARGE_ROCK_CELL * LARGE_ROCK_CELL,
            lambda_small: count(d0, d1) * SMALL_ROCK_CELL * SMALL_ROCK_CELL,
        }
    }

    /// A footprint diameter of the layer, drawn by rejection: `1 / D^2` proposed
    /// (inverse CDF), accepted with probability `exp(-q (D - lo))`.
    fn diameter(&self, rng: &mut CellRng, large: bool) -> f64 {
        let [d0, d1, d2] = ABUNDANCE_DIAMETER_M;
        let (lo, hi) = if large { (d1, d2) } else { (d0, d1) };
        loop {
            let d = rng.power_law(lo, hi, 1.0);
            if rng.unit() < (-self.q * (d - lo)).exp() {
                return d;
            }
        }
    }
}

/// The noise keys of the fractal layers, computed once.
#[derive(Debug, Clone)]
struct Keys {
    relief: LayerKeys,
    rough: LayerKeys,
    sand: LayerKeys,
    albedo_large: LayerKeys,
    albedo_fine: LayerKeys,
}

#[derive(Debug, Clone, Copy)]
struct CraterBin {
    lo: f64,
    hi: f64,
    cell: f64,
    /// Mean number of craters per cell.
    lambda: f64,
}

/// Approximate standard normal quantile (logistic), good to a few percent: enough to
/// turn a sand coverage into a noise threshold.
fn normal_quantile(p: f64) -> f64 {
    let p = p.clamp(1e-4, 1.0 - 1e-4);
    (p / (1.0 - p)).ln() / 1.702
}

/// Standard deviation of the 3-octave sand noise (measured on the noise, see tests).
const SAND_NOISE_STD: f64 = 0.33;

impl Site {
    /// Builds a site from a configuration (validated here).
    pub fn new(cfg: SiteConfig) -> Result<Self, crate::config::ConfigError> {
        cfg.validate()?;
        let c = &cfg.craters;
        let mut bins = Vec::new();
        let mut lo = c.min_diameter_m;
        // Cumulative number per square metre above D.
        let cumulative = |d: f64| c.density_above_10m_per_km2 * 1e-6 * (d / 10.0).powf(-c.exponent);
        while lo < c.max_diameter_m {
            let hi = (lo * 2.0).min(c.max_diameter_m);
            let cell = 3.0 * hi;
            bins.push(CraterBin { lo, hi, cell, lambda: (cumulative(lo) - cumulative(hi)) * cell * cell });
            lo = hi;
        }
        let sand_threshold = SAND_NOISE_STD * normal_quantile(1.0 - cfg.sand.coverage);
        let seed = mix64(cfg.seed ^ 0x5641_5020_4D41_5253);
        let keys = Keys {
            relief: LayerKeys::new(seed, L_RELIEF),
            rough: LayerKeys::new(seed, L_ROUGH),
            sand: LayerKeys::new(seed, L_SAND),
            albedo_large: LayerKeys::new(seed, L_ALBEDO_LARGE),
            albedo_fine: LayerKeys::new(seed, L_ALBEDO_FINE),
        };
        let abundance = cfg.rocks.abundance.map(AbundanceLaw::new);
        Ok(Self { seed, cfg, crater_bins: bins, sand_threshold, keys, abundance })
    }

    /// The configuration.
    pub fn config(&self) -> &SiteConfig {
        &self.cfg
    }

    /// Half the site's side: the site covers [-half, half]^2.
    pub fn half_size(&self) -> f64 {
        0.5 * self.cfg.size_m
    }

    /// Bytes this site keeps in memory (the procedural description only).
    pub fn memory_bytes(&self) -> usize {
        std::mem::size_of::<Self>() + self.crater_bins.capacity() * std::mem::size_of::<CraterBin>()
    }

    // ---- Relief -------------------------------------------------------------------

    /// Fractal relief alone, with octaves below `min_wavelength` left out.
    #[inline]
    pub fn relief(&self, x: f64, y: f64, min_wavelength: f64) -> f64 {
        let r = &self.cfg.relief;
        r.amplitude_m * self.keys.relief.fbm(x, y, r.wavelength_m, r.octaves, r.gain, min_wavelength)
    }

    /// The fine roughness term (before the sand/rock factor).
    #[inline]
    pub fn roughness(&self, x: f64, y: f64, min_wavelength: f64) -> f64 {
        self.cfg.relief.roughness_m * self.keys.rough.fbm(x, y, ROUGH_WAVELENGTH, ROUGH_OCTAVES, 0.6, min_wavelength)
    }

    /// Sand fraction in [0, 1] at a point (smooth at the patch edges).
    #[inline]
    pub fn sand(&self, x: f64, y: f64) -> f64 {
        if self.cfg.sand.coverage <= 0.0 {
            return 0.0;
        }
        let n = self.keys.sand.fbm(x, y, self.cfg.sand.scale_m, 3, 0.5, 0.0);
        smoothstep(self.sand_threshold - 0.04, self.sand_threshold + 0.04, n)
    }

    // ---- Craters ------------------------------------------------------------------

    fn bin_cell_craters(&self, k: usize, ix: i64, iy: i64, out: &mut impl FnMut(Crater)) {
        let bin = self.crater_bins[k];
        let c = &self.cfg.craters;
        let mut rng = CellRng::new(self.seed, L_CRATER + k as u64, ix, iy);
        let n = rng.poisson(bin.lambda);
        for _ in 0..n {
            let x = (ix as f64 + rng.unit()) * bin.cell;
            let y = (iy as f64 + rng.unit()) * bin.cell;
            let d = rng.power_law(bin.lo, bin.hi, c.exponent);
            let fresh = rng.range(c.min_freshness, 1.0);
            out(Crater { x, y, diameter: d, depth: c.depth_ratio * d * fresh, rim: c.rim_ratio * d * fresh });
        }
    }

    /// Calls `f` for every crater whose influence may reach the box
    /// [x0, x1] x [y0, y1], bin by bin and cell by cell in a fixed order.
    pub fn craters_in(&self, x0: f64, y0: f64, x1: f64, y1: f64, mut f: impl FnMut(Crater)) {
        for k in 0..self.crater_bins.len() {
            let cell = self.crater_bins[k].cell;
            let reach = self.crater_bins[k].hi;
            let [cx0, cx1] = cell_span(x0, x1, reach, cell);
            let [cy0, cy1] = cell_span(y0, y1, reach, cell);
            for iy in cy0..=cy1 {
                for ix in cx0..=cx1 {
                    self.bin_cell_craters(k, ix, iy, &mut f);
                }
            }
        }
    }

    /// Sum of the crater profiles at a point.
    pub fn crater_height(&self, x: f64, y: f64) -> f64 {
        let mut z = 0.0;
        self.craters_in(x, y, x, y, |c| {
            let r = (x - c.x).hypot(y - c.y);
            z += c.profile(r);
        });
        z
    }

    /// `G`: relief plus craters, full detail.
    pub fn ground(&self, x: f64, y: f64) -> f64 {
        self.relief(x, y, 0.0) + self.crater_height(x, y)
    }

    // ---- Rock fields and rocks ----------------------------------------------------------

    fn field_of_cell(&self, ix: i64, iy: i64) -> Option<RockField> {
        let k = &self.cfg.rocks;
        let mut rng = CellRng::new(self.seed, L_FIELD, ix, iy);
        if rng.unit() >= k.field_probability {
            return None;
        }
        let radius = rng.range(k.field_radius_m[0], k.field_radius_m[1]);
        // Keep the disc inside its cell so a 3x3 neighbourhood finds every field.
        let s = k.field_spacing_m;
        let x = (ix as f64 + 0.5) * s + rng.range(-1.0, 1.0) * (0.5 * s - radius);
        let y = (iy as f64 + 0.5) * s + rng.range(-1.0, 1.0) * (0.5 * s - radius);
        Some(RockField { x, y, radius })
    }

    /// Rock fields whose disc meets the box, in lattice order.
    pub fn rock_fields_in(&self, x0: f64, y0: f64, x1: f64, y1: f64) -> Vec<RockField> {
        let s = self.cfg.rocks.field_spacing_m;
        let mut out = Vec::new();
        for iy in (y0 / s).floor() as i64..=(y1 / s).floor() as i64 {
            for ix in (x0 / s).floor() as i64..=(x1 / s).floor() as i64 {
                if let Some(f) = self.field_of_cell(ix, iy) {
                    out.push(f);
                }
            }
        }
        out
    }

    /// Rock-field weight in [0, 1] (1 at a field's centre, 0 outside every field).
    pub fn field_weight(&self, x: f64, y: f64) -> f64 {
        let s = self.cfg.rocks.field_spacing_m;
        let (ix, iy) = ((x / s).floor() as i64, (y / s).floor() as i64);
        let mut w: f64 = 0.0;
        for dy in -1..=1 {
            for dx in -1..=1 {
                if let Some(f) = self.field_of_cell(ix + dx, iy + dy) {
                    let q = ((x - f.x).powi(2) + (y - f.y).powi(2)) / (f.radius * f.radius);
                    if q < 1.0 {
                        w = w.max((1.0 - q) * (1.0 - q).sqrt());
                    }
                }
            }
        }
        w
    }

    fn cell_rocks(&self, large: bool, ix: i64, iy: i64, out: &mut impl FnMut(Rock)) {
        let k = &self.cfg.rocks;
        let a = &self.cfg.albedo;
        let (cell, layer) = if large { (LARGE_ROCK_CELL, L_ROCK_LARGE) } else { (SMALL_ROCK_CELL, L_ROCK_SMALL) };
        let mut rng = CellRng::new(self.seed, layer, ix, iy);
        let n = match &self.abundance {
            Some(law) => rng.poisson(if large { law.lambda_large } else { law.lambda_small }),
            None => {
                let (cx, cy) = ((ix as f64 + 0.5) * cell, (iy as f64 + 0.5) * cell);
                let w = self.field_weight(cx, cy);
                let density = if large {
                    k.large_density_background + (k.large_density_field - k.large_density_background) * w
                } else {
                    (k.small_density_background + (k.small_density_field - k.small_density_background) * w)
                        * (1.0 - 0.8 * self.sand(cx, cy))
                };
                rng.poisson(density * cell * cell)
            }
        };
        for _ in 0..n {
            let x = (ix as f64 + rng.unit()) * cell;
            let y = (iy as f64 + rng.unit()) * cell;
            let (height, radius) = match &self.abundance {
                Some(law) => {
                    let radius = 0.5 * law.diameter(&mut rng, large);
                    (radius / rng.range(0.7, 1.1), radius)
                }
                None => {
                    let height = if large {
                        rng.power_law(k.large_height_m[0], k.large_height_m[1], 1.5)
                    } else {
                        rng.power_law(k.small_height_m[0], k.small_height_m[1], k.small_exponent)
                    };
                    (height, height * rng.range(0.7, 1.1))
                }
            };
            out(Rock {
                x,
                y,
                height,
                radius,
                shape: rng.range(0.2, 0.55),
                a3: rng.range(0.0, 0.14),
                p3: rng.range(0.0, std::f64::consts::TAU),
                a5: rng.range(0.0, 0.07),
                p5: rng.range(0.0, std::f64::consts::TAU),
                albedo: rng.range(a.rock[0], a.rock[1]),
                key: rng.next_u64(),
                tilt: (rng.range(-0.15, 0.15), rng.range(-0.15, 0.15)),
            });
        }
    }

    /// The cell size of a rock layer and how far its rocks reach beyond their cell, metres.
    fn rock_layer(&self, large: bool) -> (f64, f64) {
        (if large { LARGE_ROCK_CELL } else { SMALL_ROCK_CELL }, self.max_bound(large))
    }

    /// Largest possible bounding radius of a rock of each layer.
    fn max_bound(&self, large: bool) -> f64 {
        let k = &self.cfg.rocks;
        let radius = match self.abundance {
            Some(_) => 0.5 * ABUNDANCE_DIAMETER_M[if large { 2 } else { 1 }],
            None => 1.1 * if large { k.large_height_m[1] } else { k.small_height_m[1] },
        };
        radius * 1.21
    }

    /// Calls `f` for every rock whose footprint may meet the box, large rocks first,
    /// cell by cell in a fixed order.
    pub fn rocks_in(&self, x0: f64, y0: f64, x1: f64, y1: f64, f: impl FnMut(Rock)) {
        self.rocks_in_above(x0, y0, x1, y1, 0.0, f);
    }

    /// As [`Site::rocks_in`], leaving out the layers whose rocks are all smaller than
    /// `min_radius` (a coarse bake does not enumerate pebbles). Rocks of a layer that is
    /// kept may still be smaller: filter them.
    pub fn rocks_in_above(&self, x0: f64, y0: f64, x1: f64, y1: f64, min_radius: f64, mut f: impl FnMut(Rock)) {
        for large in [true, false] {
            if self.max_bound(large) < min_radius {
                continue;
            }
            let (cell, reach) = self.rock_layer(large);
            let [cx0, cx1] = cell_span(x0, x1, reach, cell);
            let [cy0, cy1] = cell_span(y0, y1, reach, cell);
            for iy in cy0..=cy1 {
                for ix in cx0..=cx1 {
                    self.cell_rocks(large, ix, iy, &mut f);
                }
            }
        }
    }

    /// The highest rock surface at a point and that rock, if any rock covers it.
    pub fn rock_at(&self, x: f64, y: f64) -> Option<(f64, Rock)> {
        let mut best: Option<(f64, Rock)> = None;
        self.rocks_in(x, y, x, y, |r| {
            if let Some(rel) = r.relative_height(x, y) {
                let z = self.ground(r.x, r.y) + rel;
                if best.is_none_or(|(bz, _)| z > bz) {
                    best = Some((z, r));
                }
            }
        });
        best
    }

    // ---- Height and material ---------------------------------------------------------

    /// Roughness factor: full on rock, weaker on sand.
    #[inline]
    pub(crate) fn roughness_factor(on_rock: bool, sand: f64) -> f64 {
        if on_rock { 1.5 } else { 1.0 - 0.9 * sand }
    }

    /// The exact height at (x, y), full detail.
    pub fn height(&self, x: f64, y: f64) -> f64 {
        let g = self.ground(x, y);
        let (top, on_rock) = match self.rock_at(x, y) {
            Some((z, _)) if z > g => (z, true),
            _ => (g, false),
        };
        top + Self::roughness_factor(on_rock, self.sand(x, y)) * self.roughness(x, y, 0.0)
    }

    /// The craters and rocks that may reach any point of the box [x0, x1] x [y0, y1],
    /// gathered once for many exact height queries inside it ([`Patch::height`]: the
    /// chassis' twenty wheel-contact points of each physics step).
    pub fn patch(&self, x0: f64, y0: f64, x1: f64, y1: f64) -> Patch<'_> {
        let mut craters = Vec::new();
        for (k, bin) in self.crater_bins.iter().enumerate() {
            let [cx0, cx1] = cell_span(x0, x1, bin.hi, bin.cell);
            let [cy0, cy1] = cell_span(y0, y1, bin.hi, bin.cell);
            for iy in cy0..=cy1 {
                for ix in cx0..=cx1 {
                    self.bin_cell_craters(k, ix, iy, &mut |c| craters.push((k, ix, iy, c)));
                }
            }
        }
        let mut rocks = Vec::new();
        for large in [true, false] {
            let (cell, reach) = self.rock_layer(large);
            let [cx0, cx1] = cell_span(x0, x1, reach, cell);
            let [cy0, cy1] = cell_span(y0, y1, reach, cell);
            for iy in cy0..=cy1 {
                for ix in cx0..=cx1 {
                    self.cell_rocks(large, ix, iy, &mut |r| rocks.push((large, ix, iy, r, OnceCell::new())));
                }
            }
        }
        Patch { site: self, craters, rocks }
    }

    /// Material of the surface at (x, y) without the rock lookup (regolith or sand).
    #[inline]
    pub fn ground_material(&self, x: f64, y: f64) -> Material {
        self.ground_material_and_sand(x, y).0
    }

    /// [`Site::ground_material`] and the sand fraction.
    #[inline]
    pub fn ground_material_and_sand(&self, x: f64, y: f64) -> (Material, f64) {
        let a = &self.cfg.albedo;
        let s = self.sand(x, y);
        let large = 1.0 + 0.12 * self.keys.albedo_large.fbm(x, y, 40.0, 4, 0.6, 0.0);
        let m = Material {
            albedo: large * (a.regolith + (a.sand - a.regolith) * s),
            texture: a.regolith_texture + (a.sand_texture - a.regolith_texture) * s,
            surface: if s > 0.5 { Surface::Sand } else { Surface::Regolith },
        };
        (m, s)
    }

    /// Material of a rock's surface.
    pub fn rock_material(&self, rock: &Rock) -> Material {
        Material { albedo: rock.albedo, texture: self.cfg.albedo.rock_texture, surface: Surface::Rock }
    }

    /// Material at (x, y), full lookup.
    pub fn material(&self, x: f64, y: f64) -> Material {
        let g = self.ground(x, y);
        match self.rock_at(x, y) {
            Some((z, r)) if z > g => self.rock_material(&r),
            _ => self.ground_material(x, y),
        }
    }

    /// Fine albedo texture factor (about 1 +- amplitude) at a point, with detail finer
    /// than `footprint` (metres per pixel) left out so that views do not alias.
    #[inline]
    pub fn texture(&self, x: f64, y: f64, amplitude: f64, footprint: f64) -> f64 {
        // 11 octaves from 4 m to 4 mm of nearly equal amplitude: grain at every scale
        // (the correlator needs contrast at the pixel's scale, 4 mm at 4 m).
        // Octaves fade in between 1.25 and 2.5 pixels of wavelength: no aliasing that
        // would differ between two views, full contrast from 2.5 pixels up.
        let t = self.keys.albedo_fine.fbm(x, y, 4.0, 11, 1.0, 1.25 * footprint);
        (1.0 + amplitude * 0.4 * t).max(0.05)
    }

    /// Albedo at (x, y), full detail.
    pub fn albedo(&self, x: f64, y: f64) -> f64 {
        let m = self.material(x, y);
        m.albedo * self.texture(x, y, m.texture, 0.0)
    }

    /// A default rover pose in front of a rock field near the site centre: (x, y, yaw),
    /// 1 m outside the field's disc, facing its centre, on firm ground: of the fields
    /// nearest the centre and eight approach directions, the first whose view (1 to
    /// 12 m ahead) is free of sand and whose footprint has no rock above 0.3 m.
    pub fn default_rover_pose(&self) -> (f64, f64, f64) {
        let s = self.cfg.rocks.field_spacing_m;
        let mut fields = self.rock_fields_in(-3.0 * s, -3.0 * s, 3.0 * s, 3.0 * s);
        fields.sort_by(|a, b| (a.x.hypot(a.y)).total_cmp(&b.x.hypot(b.y)).then(a.x.total_cmp(&b.x)));
        let mut best: Option<(f64, (f64, f64, f64))> = None;
        for f in fields.iter().take(6) {
            for k in 0..8 {
                let away = (-f.y).atan2(-f.x) + k as f64 * std::f64::consts::FRAC_PI_4;
                let dist = f.radius + 1.0;
                let (x, y) = (f.x + dist * away.cos(), f.y + dist * away.sin());
                let yaw = (f.y - y).atan2(f.x - x);
                let sand: f64 = (0..=12)
                    .map(|i| {
                        let d = i as f64;
                        self.sand(x + d * yaw.cos(), y + d * yaw.sin())
                    })
                    .sum::<f64>()
                    / 13.0;
                let mut blocked = false;
                self.rocks_in(x - 1.5, y - 1.5, x + 1.5, y + 1.5, |r| {
                    if r.height > 0.3 && (r.x - x).hypot(r.y - y) < 1.5 + r.bound() {
                        blocked = true;
                    }
                });
                let score = sand + if blocked { 10.0 } else { 0.0 };
                if best.is_none_or(|(b, _)| score < b) {
                    best = Some((score, (x, y, yaw)));
                }
                if score < 0.02 {
                    return (x, y, yaw);
                }
            }
        }
        best.map_or((0.0, 0.0, 0.0), |(_, p)| p)
    }
}

/// Hermite smoothstep of `x` between `e0` and `e1`.
#[inline]
pub fn smoothstep(e0: f64, e1: f64, x: f64) -> f64 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// The cells `[first, last]` along one axis of size `cell` that a query of the span
/// [lo, hi] enumerates, for features reaching `reach` beyond their cell.
fn cell_span(lo: f64, hi: f64, reach: f64, cell: f64) -> [i64; 2] {
    [((lo - reach) / cell).floor() as i64, ((hi + reach) / cell).floor() as i64]
}

/// A box of a site with its craters and rocks gathered ([`Site::patch`]): exact
/// heights inside it at a fraction of [`Site::height`]'s cost, which enumerates the
/// crater and rock cells again for every point.
#[derive(Debug)]
pub struct Patch<'a> {
    site: &'a Site,
    /// (bin, cell x, cell y, crater), in the order [`Site::craters_in`] gives them.
    craters: Vec<(usize, i64, i64, Crater)>,
    /// (large layer, cell x, cell y, rock, the site's ground height at its centre once
    /// asked for), in the order [`Site::rocks_in`] gives them.
    rocks: Vec<(bool, i64, i64, Rock, OnceCell<f64>)>,
}

impl Patch<'_> {
    /// [`Site::crater_height`] at a point: the patch's craters of the cells a query at
    /// the point enumerates, in the same order (the same sum, bit for bit).
    fn crater_height(&self, x: f64, y: f64) -> f64 {
        // The cells a query at the point enumerates, bin by bin.
        let spans: Vec<_> = self
            .site
            .crater_bins
            .iter()
            .map(|b| (cell_span(x, x, b.hi, b.cell), cell_span(y, y, b.hi, b.cell)))
            .collect();
        let mut z = 0.0;
        for &(k, ix, iy, c) in &self.craters {
            if within(ix, spans[k].0) && within(iy, spans[k].1) {
                z += c.profile((x - c.x).hypot(y - c.y));
            }
        }
        z
    }

    /// [`Site::ground`] at a point of the patch.
    pub fn ground(&self, x: f64, y: f64) -> f64 {
        self.site.relief(x, y, 0.0) + self.crater_height(x, y)
    }

    /// [`Site::height`] at a point of the patch, bit for bit; outside it, rocks and
    /// craters beyond the patch are missing.
    pub fn height(&self, x: f64, y: f64) -> f64 {
        let site = self.site;
        let g = self.ground(x, y);
        // The cells a query at the point enumerates, large layer then small.
        let spans = [true, false].map(|large| {
            let (cell, reach) = site.rock_layer(large);
            (cell_span(x, x, reach, cell), cell_span(y, y, reach, cell))
        });
        let mut best: Option<f64> = None;
        for (large, ix, iy, r, ground) in &self.rocks {
            let (xs, ys) = spans[usize::from(!*large)];
            if !(within(*ix, xs) && within(*iy, ys)) {
                continue;
            }
            if let Some(rel) = r.relative_height(x, y) {
                // The rock's centre may lie beyond the patch: the site's own ground there.
                let z = *ground.get_or_init(|| site.ground(r.x, r.y)) + rel;
                if best.is_none_or(|bz| z > bz) {
                    best = Some(z);
                }
            }
        }
        let (top, on_rock) = match best {
            Some(z) if z > g => (z, true),
            _ => (g, false),
        };
        top + Site::roughness_factor(on_rock, site.sand(x, y)) * site.roughness(x, y, 0.0)
    }
}

fn within(i: i64, [lo, hi]: [i64; 2]) -> bool {
    lo <= i && i <= hi
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::CraterConfig;
    use crate::export::truth_dem_region;

    fn site(seed: u64) -> Site {
        Site::new(SiteConfig { seed, ..SiteConfig::default() }).unwrap()
    }

    #[test]
    fn a_patch_gives_the_sites_heights_bit_for_bit() {
        // The default site (rock fields) and a rocky one set by abundance; patches of
        // the chassis' size and larger, on rocks and between them.
        let rocky = Site::new(SiteConfig::for_run(3, Some(0.2))).unwrap();
        let mut rng = CellRng::new(7, 0, 0, 0);
        for site in [site(1), rocky] {
            let mut on_rock = 0;
            for k in 0..60 {
                let (mut cx, mut cy) = (rng.range(-40.0, 40.0), rng.range(-40.0, 40.0));
                if k % 2 == 1 {
                    // On the largest rock near there.
                    let mut best: Option<Rock> = None;
                    site.rocks_in(cx - 10.0, cy - 10.0, cx + 10.0, cy + 10.0, |r| {
                        if best.is_none_or(|b| r.radius > b.radius) {
                            best = Some(r);
                        }
                    });
                    if let Some(r) = best {
                        (cx, cy) = (r.x, r.y);
                    }
                }
                let half = if k % 3 == 0 { 3.0 } else { 0.7 };
                let patch = site.patch(cx - half, cy - half, cx + half, cy + half);
                for _ in 0..40 {
                    let (x, y) = (cx + rng.range(-half, half), cy + rng.range(-half, half));
                    assert_eq!(patch.height(x, y).to_bits(), site.height(x, y).to_bits(), "({x}, {y})");
                    assert_eq!(patch.ground(x, y).to_bits(), site.ground(x, y).to_bits(), "({x}, {y})");
                    on_rock += usize::from(site.rock_at(x, y).is_some());
                }
            }
            assert!(on_rock > 20, "the points met rocks: {on_rock}");
        }
    }

    #[test]
    fn same_seed_same_site_other_seed_other_site() {
        let (a, b, c) = (site(3), site(3), site(4));
        let mut differ = 0;
        for i in 0..400 {
            let (x, y) = (i as f64 * 2.37 - 470.0, (i * 7 % 400) as f64 * 2.11 - 420.0);
            assert_eq!(a.height(x, y).to_bits(), b.height(x, y).to_bits());
            assert_eq!(a.albedo(x, y).to_bits(), b.albedo(x, y).to_bits());
            if (a.height(x, y) - c.height(x, y)).abs() > 0.01 {
                differ += 1;
            }
        }
        assert!(differ > 380, "{differ}");
        let da = truth_dem_region(&a, 0.0, 0.0, 0.5, 40, 30).unwrap();
        let db = truth_dem_region(&b, 0.0, 0.0, 0.5, 40, 30).unwrap();
        assert_eq!(da, db);
    }

    #[test]
    fn rock_sizes_of_the_test_bed_and_many_smaller_near_the_rover() {
        let s = site(1992);
        let (x, y, yaw) = s.default_rover_pose();
        // The rover's view: a 20 m x 20 m square ahead.
        let (cx, cy) = (x + 10.0 * yaw.cos(), y + 10.0 * yaw.sin());
        let mut large = Vec::new();
        let mut small = 0;
        s.rocks_in(cx - 10.0, cy - 10.0, cx + 10.0, cy + 10.0, |r| {
            if (r.x - cx).abs() < 10.0 && (r.y - cy).abs() < 10.0 {
                if r.height >= 0.4 {
                    large.push(r.height);
                } else {
                    small += 1;
                }
            }
        });
        println!("rover view: {} rocks 0.4-1.2 m, {small} smaller", large.len());
        assert!(large.len() >= 5, "{large:?}");
        assert!(large.iter().all(|h| (0.4..=1.2).contains(h)));
        assert!(large.iter().any(|&h| h > 0.7), "{large:?}");
        assert!(small > 10 * large.len(), "{small} small vs {}", large.len());
        // The rocks stand out of the ground by their height (at their centre).
        let mut checked = 0;
        s.rocks_in(cx - 10.0, cy - 10.0, cx + 10.0, cy + 10.0, |r| {
            if r.height >= 0.4 && checked < 5 {
                let top = s.height(r.x, r.y) - s.ground(r.x, r.y);
                // Another rock may overlap; the top is at least this rock's height.
                assert!(top >= r.height - 0.05, "{top} vs {}", r.height);
                checked += 1;
            }
        });
    }

    #[test]
    fn slopes_reach_about_thirty_degrees_and_are_mostly_gentle() {
        let s = site(1992);
        // 1 m posts over 300 m x 300 m: craters' inner walls are the steep parts.
        let dem = truth_dem_region(&s, -150.0, -150.0, 1.0, 301, 301).unwrap();
        let mut slopes = Vec::new();
        for j in 1..300 {
            for i in 1..300 {
                let (x, y) = dem.post_xy(i, j);
                if let Some(sl) = dem.slope_deg(x + 0.5, y + 0.5) {
                    slopes.push(sl);
                }
            }
        }
        slopes.sort_by(f64::total_cmp);
        let q = |p: f64| slopes[((slopes.len() - 1) as f64 * p) as usize];
        println!(
            "slopes (1 m): median {:.1}, 99% {:.1}, 99.9% {:.1}, max {:.1} deg",
            q(0.5),
            q(0.99),
            q(0.999),
            q(1.0)
        );
        assert!(q(0.5) < 10.0);
        assert!(q(0.999) > 20.0 && q(0.999) < 40.0, "{}", q(0.999));
    }

    #[test]
    fn craters_follow_the_configured_power_law() {
        let s = site(1992);
        let c = &s.config().craters;
        let mut ds = Vec::new();
        // 2 km x 2 km: enough large craters for the statistics.
        s.craters_in(-1000.0, -1000.0, 1000.0, 1000.0, |k| {
            if k.x.abs() < 1000.0 && k.y.abs() < 1000.0 {
                ds.push(k.diameter);
            }
        });
        let area_km2 = 4.0;
        let n = |d: f64| ds.iter().filter(|&&x| x > d).count() as f64 / area_km2;
        let n10 = n(10.0);
        println!("craters: N(>2m) {:.0}, N(>10m) {n10:.0}, N(>40m) {:.1} per km2", n(2.0), n(40.0));
        assert!((n10 / c.density_above_10m_per_km2 - 1.0).abs() < 0.15, "{n10}");
        // Fitted cumulative exponent between 3 m and 30 m.
        let slope = (n(3.0) / n(30.0)).ln() / 10f64.ln();
        assert!((slope - c.exponent).abs() < 0.2, "exponent {slope}");
        // Craters have raised rims and floors below the surroundings.
        let big = ds.iter().cloned().fold(0.0, f64::max);
        assert!(big > 60.0, "{big}");
        let k = Crater { x: 0.0, y: 0.0, diameter: 20.0, depth: 3.0, rim: 0.6 };
        assert!((k.profile(0.0) + 3.0).abs() < 1e-12);
        assert!((k.profile(10.0) - 0.6).abs() < 1e-12);
        assert!(k.profile(15.0) > 0.0 && k.profile(15.0) < 0.6);
        assert_eq!(k.profile(20.0), 0.0);
    }

    #[test]
    fn sand_covers_about_the_configured_fraction_and_has_little_texture() {
        let s = site(1992);
        let mut n_sand = 0;
        let total = 150 * 150;
        for j in 0..150 {
            for i in 0..150 {
                let (x, y) = (i as f64 * 6.0 - 450.0, j as f64 * 6.0 - 450.0);
                if s.sand(x, y) > 0.5 {
                    n_sand += 1;
                }
            }
        }
        let cov = n_sand as f64 / total as f64;
        println!("sand coverage {cov:.3} (configured {})", s.config().sand.coverage);
        assert!((cov - s.config().sand.coverage).abs() < 0.1, "{cov}");
        let a = &s.config().albedo;
        assert!(a.sand_texture < 0.2 * a.regolith_texture);
    }

    #[test]
    fn rock_abundance_sets_the_covered_fraction_and_the_rocks_above_the_clearance() {
        // Over 60 m x 60 m: the footprints' share of the ground (the abundance's
        // definition), the share where a rock truly stands above the ground (less:
        // a footprint's edge is buried), and the rocks taller than the rover's 0.3 m.
        let side = 60.0;
        let mut figures = Vec::new();
        for k in [0.05, 0.15] {
            let s = Site::new(SiteConfig::for_run(11, Some(k))).unwrap();
            let (mut footprints, mut tall, mut n) = (0.0, 0usize, 0usize);
            s.rocks_in(0.0, 0.0, side, side, |r| {
                if (0.0..side).contains(&r.x) && (0.0..side).contains(&r.y) {
                    footprints += std::f64::consts::PI * r.radius * r.radius;
                    n += 1;
                    if r.height > 0.3 {
                        tall += 1;
                    }
                    assert!(r.bound() <= s.max_bound(r.radius >= 0.3 - 1e-9) + 1e-9);
                }
            });
            let covered = footprints / (side * side);
            let steps = 300;
            let above = (0..steps * steps)
                .filter(|i| {
                    let (x, y) = ((i % steps) as f64 * side / steps as f64, (i / steps) as f64 * side / steps as f64);
                    s.rock_at(x, y).is_some_and(|(z, _)| z > s.ground(x, y))
                })
                .count() as f64
                / (steps * steps) as f64;
            let tall_per_m2 = tall as f64 / (side * side);
            println!(
                "abundance {k}: footprints cover {covered:.3}, rock above ground on {above:.3}, {n} rocks, {tall_per_m2:.3} per m2 above 0.3 m"
            );
            assert!((covered / k - 1.0).abs() < 0.12, "{covered} for {k}");
            assert!(above > 0.5 * k && above < covered, "{above}");
            figures.push(tall_per_m2);
        }
        // At 0.05 a few hundredths of a rock per square metre stand above the
        // clearance, at 0.15 about a tenth (Golombek and Rapp's law).
        assert!((0.01..0.04).contains(&figures[0]) && (0.07..0.15).contains(&figures[1]), "{figures:?}");
        // The default site (no abundance) is what it was: rocks gather in fields.
        let d = site(1992);
        assert!(d.config().rocks.abundance.is_none());
        let e = SiteConfig::from_toml_str("[rocks]\nabundance = 0.5\n").unwrap_err();
        assert_eq!(e.field, "rocks.abundance");
    }

    #[test]
    fn memory_is_bounded_whatever_the_site_size() {
        let small = site(1);
        let big = Site::new(SiteConfig {
            size_m: 10_000.0,
            craters: CraterConfig { max_diameter_m: 1000.0, ..CraterConfig::default() },
            ..SiteConfig::default()
        })
        .unwrap();
        println!("site memory: {} B (1 km), {} B (10 km)", small.memory_bytes(), big.memory_bytes());
        assert!(big.memory_bytes() < 4096);
    }
}
