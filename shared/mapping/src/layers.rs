//! Map layers on any DEM: slope, roughness, step height and traversability for a
//! given rover.
//!
//! Every layer is a [`Dem`]-shaped grid on the input DEM's posts (same origin,
//! spacing and size, row 0 southern). The value at a post describes the rover's
//! **footprint** centred there: the posts within the footprint radius
//! [`TraversabilityParams::footprint_radius_m`] (half the diagonal of the wheelbase x
//! track rectangle, but never less than two post spacings, so that a footprint always
//! holds at least the 13 posts of a radius-2 disc):
//!
//! - **slope** (`slope_deg`, degrees): the angle from horizontal of the least-squares
//!   plane through the footprint's posts. A plane of gradient g gives atan(|g|).
//! - **roughness** (`roughness_m`, metres): the root mean square of the posts' heights
//!   about that plane. A plane gives 0.
//! - **step** (`step_m`, metres): the largest jump between two 4-neighbouring posts of
//!   the footprint beyond what the footprint's typical gradient explains:
//!   `max |dz - g d|` over the neighbour pairs, with `g` the median of the post-to-post
//!   differences along the same axis (x pairs use the median x difference, y pairs the
//!   median y difference). A plane of any slope gives 0; a vertical step of height h
//!   that a minority of the footprint's pairs straddle gives h.
//! - **traversability** ([`Traversability`]): `Unknown` when a layer is unknown;
//!   `Hazard` when slope > the tilt limit (the smaller of the roll and pitch limits:
//!   on a map the heading is not known), or step > clearance, or 3 x roughness >
//!   clearance (a roughness of sigma has peaks of about 3 sigma under the belly);
//!   `Caution` when one of them exceeds [`TraversabilityParams::caution_fraction`] of
//!   its limit; `Free` otherwise.
//!
//! **Unknown stays unknown.** A footprint that holds an unknown (NaN) post, or that
//! reaches past the edge of the DEM, has unknown slope, roughness and step (NaN) and is
//! `Unknown` in traversability: nothing is filled or extrapolated, so holes grow by the
//! footprint radius and the DEM's border of that width is unknown.

use std::path::Path;

use serde::{Deserialize, Serialize};
use vap_dem::{Dem, DemError};

/// Errors of the map inputs shared by layers and landmarks.
#[derive(Debug, thiserror::Error)]
pub enum InputError {
    /// The DEM holds no known post.
    #[error("DEM of {width}x{height} posts has no known height (every post is NaN)")]
    NoKnownPost {
        /// Posts per row.
        width: usize,
        /// Rows.
        height: usize,
    },
    /// A parameter is out of its range.
    #[error("{name} must be {expected}, got {value}")]
    BadParameter {
        /// The parameter's name.
        name: &'static str,
        /// Its value.
        value: f64,
        /// What it must be.
        expected: &'static str,
    },
}

/// Refuses a DEM with no known post.
pub(crate) fn require_known(dem: &Dem) -> Result<(), InputError> {
    if dem.known_count() == 0 {
        return Err(InputError::NoKnownPost { width: dem.width(), height: dem.height() });
    }
    Ok(())
}

/// Refuses a parameter that is not finite and > 0.
pub(crate) fn require_positive(name: &'static str, value: f64) -> Result<(), InputError> {
    if !(value.is_finite() && value > 0.0) {
        return Err(InputError::BadParameter { name, value, expected: "a finite number > 0" });
    }
    Ok(())
}

/// Errors of the layer computation and output.
#[derive(Debug, thiserror::Error)]
pub enum LayerError {
    /// Bad DEM or parameter.
    #[error(transparent)]
    Input(#[from] InputError),
    /// A GeoTIFF could not be written.
    #[error(transparent)]
    Dem(#[from] DemError),
    /// A PNG could not be written.
    #[error(transparent)]
    Png(#[from] vap_vision::VisionError),
    /// The output folder could not be created.
    #[error("creating {path}: {source}")]
    Io {
        /// The folder.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
}

/// The rover parameters the layers are computed for.
///
/// The defaults are the simulator's chassis (`vap_terrain::vehicle::RoverGeometry`'s
/// defaults: 1.2 m wheelbase, 1.0 m track, 0.3 m clearance, 25 deg roll and pitch
/// limits); the `vap` crate tests that the two agree. This type is the map's view of
/// the rover (what the layers are thresholded on), not a vehicle model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TraversabilityParams {
    /// Distance between front and rear axles, metres.
    pub wheelbase_m: f64,
    /// Distance between left and right wheels, metres.
    pub track_m: f64,
    /// Ground clearance under the body, metres.
    pub clearance_m: f64,
    /// Wheel radius, metres: the belly pan reaches from the front wheels' leading edge
    /// to the rear wheels' trailing edge ([`TraversabilityParams::belly_half_extent_m`]).
    pub wheel_radius_m: f64,
    /// Roll limit, degrees.
    pub max_roll_deg: f64,
    /// Pitch limit, degrees.
    pub max_pitch_deg: f64,
    /// Fraction of a limit beyond which a post is `Caution`, in (0, 1].
    pub caution_fraction: f64,
}

impl Default for TraversabilityParams {
    fn default() -> Self {
        Self {
            wheelbase_m: 1.2,
            track_m: 1.0,
            clearance_m: 0.3,
            wheel_radius_m: 0.2,
            max_roll_deg: 25.0,
            max_pitch_deg: 25.0,
            caution_fraction: 0.5,
        }
    }
}

impl TraversabilityParams {
    /// Checks every field, naming the first bad one.
    pub fn validate(&self) -> Result<(), InputError> {
        require_positive("wheelbase_m", self.wheelbase_m)?;
        require_positive("track_m", self.track_m)?;
        require_positive("clearance_m", self.clearance_m)?;
        require_positive("wheel_radius_m", self.wheel_radius_m)?;
        for (name, v) in [("max_roll_deg", self.max_roll_deg), ("max_pitch_deg", self.max_pitch_deg)] {
            if !(v.is_finite() && v > 0.0 && v < 90.0) {
                return Err(InputError::BadParameter { name, value: v, expected: "in (0, 90) degrees" });
            }
        }
        let f = self.caution_fraction;
        if !(f.is_finite() && f > 0.0 && f <= 1.0) {
            return Err(InputError::BadParameter { name: "caution_fraction", value: f, expected: "in (0, 1]" });
        }
        Ok(())
    }

    /// Half the length and half the width of the belly pan, metres (body frame: along
    /// and across the heading): from the front wheels' leading edge to the rear wheels'
    /// trailing edge, between the wheel tracks.
    pub fn belly_half_extent_m(&self) -> (f64, f64) {
        (0.5 * self.wheelbase_m + self.wheel_radius_m, 0.5 * self.track_m)
    }

    /// The tilt limit on a map (heading unknown): the smaller of roll and pitch limits.
    pub fn tilt_limit_deg(&self) -> f64 {
        self.max_roll_deg.min(self.max_pitch_deg)
    }

    /// Footprint radius on a DEM of `spacing_m`: half the wheelbase x track diagonal,
    /// at least two post spacings.
    pub fn footprint_radius_m(&self, spacing_m: f64) -> f64 {
        (0.5 * self.wheelbase_m.hypot(self.track_m)).max(2.0 * spacing_m)
    }

    /// The class of a footprint from its layer values (NaN: unknown).
    pub fn classify(&self, slope_deg: f64, roughness_m: f64, step_m: f64) -> Traversability {
        if slope_deg.is_nan() || roughness_m.is_nan() || step_m.is_nan() {
            return Traversability::Unknown;
        }
        // Each measure as a fraction of its limit.
        let worst = (slope_deg / self.tilt_limit_deg())
            .max(step_m / self.clearance_m)
            .max(3.0 * roughness_m / self.clearance_m);
        if worst > 1.0 {
            Traversability::Hazard
        } else if worst > self.caution_fraction {
            Traversability::Caution
        } else {
            Traversability::Free
        }
    }
}

/// Traversability class of a footprint. The codes are the values written in
/// `traversability.tif`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum Traversability {
    /// Some of the footprint is not known (no data, or past the DEM's edge).
    Unknown = 0,
    /// Every measure within the caution fraction of its limit.
    Free = 1,
    /// A measure between the caution fraction and its limit.
    Caution = 2,
    /// A measure beyond its limit.
    Hazard = 3,
}

impl Traversability {
    /// All classes in code order.
    pub const ALL: [Traversability; 4] = [Self::Unknown, Self::Free, Self::Caution, Self::Hazard];

    /// The picture colour (RGB).
    pub fn colour(self) -> [u8; 3] {
        match self {
            Self::Unknown => [0, 0, 0],
            Self::Free => [60, 170, 70],
            Self::Caution => [235, 190, 40],
            Self::Hazard => [200, 40, 35],
        }
    }
}

/// The layers of a DEM, each on the DEM's posts.
#[derive(Debug, Clone)]
pub struct Layers {
    /// Slope of the footprint's plane, degrees (NaN unknown).
    pub slope_deg: Dem,
    /// RMS of the footprint about its plane, metres (NaN unknown).
    pub roughness_m: Dem,
    /// Step height in the footprint, metres (NaN unknown).
    pub step_m: Dem,
    /// Height of the footprint's highest post above its plane, metres (NaN unknown):
    /// what would stand under the belly. Not part of the traversability classes (a 1 m
    /// map holds a rock in one post, which the step sees); the rover's fine local map
    /// (`crate::local`) classifies on it.
    pub bump_m: Dem,
    /// Gradient of the footprint's plane, `[dz/dx, dz/dy]` (x east, y north; NaN
    /// unknown): the plane whose angle is `slope_deg`, for the pitch and roll of a
    /// heading (`vap_dem::roll_pitch_from_gradient`).
    pub gradient: [Dem; 2],
    /// Class per post, row-major, row 0 southern.
    pub traversability: Vec<Traversability>,
    /// The parameters used.
    pub params: TraversabilityParams,
    /// The footprint radius used, metres.
    pub footprint_radius_m: f64,
}

/// Posts of each class.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ClassCounts {
    /// `Unknown` posts.
    pub unknown: usize,
    /// `Free` posts.
    pub free: usize,
    /// `Caution` posts.
    pub caution: usize,
    /// `Hazard` posts.
    pub hazard: usize,
}

/// The measures of one footprint: its least-squares plane and what stands off it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FootprintFit {
    /// Gradient of the plane, (dz/dx, dz/dy) in the site frame (x east, y north).
    pub gradient: [f64; 2],
    /// Slope of the plane, degrees: atan(|gradient|).
    pub slope_deg: f64,
    /// RMS of the posts about the plane, metres.
    pub roughness_m: f64,
    /// Step height (see the module documentation), metres.
    pub step_m: f64,
    /// Height of the highest post above the plane, metres (a rock under the belly).
    pub bump_m: f64,
}

/// The posts of a footprint on a DEM of a given spacing: a disc of
/// [`TraversabilityParams::footprint_radius_m`] centred on a post. The one footprint
/// of the layers, also measured post by post along a route by `crate::routes`.
#[derive(Debug, Clone)]
pub struct FootprintShape {
    /// (dc, dr) offsets of the disc's posts.
    offsets: Vec<(i64, i64)>,
    /// Posts from the centre to the disc's edge along an axis.
    reach: i64,
    /// Row-major (2 reach + 1)^2 mask of the disc.
    mask: Vec<bool>,
    /// Radius, metres.
    radius_m: f64,
}

impl FootprintShape {
    /// The footprint of `rover` on a DEM of `spacing_m`.
    pub fn new(rover: &TraversabilityParams, spacing_m: f64) -> Self {
        let radius_m = rover.footprint_radius_m(spacing_m);
        let radius_posts = radius_m / spacing_m;
        let offsets = disc_offsets(radius_posts);
        let reach = radius_posts.floor() as i64;
        let side = (2 * reach + 1) as usize;
        let mut mask = vec![false; side * side];
        for &(dc, dr) in &offsets {
            mask[((dr + reach) as usize) * side + (dc + reach) as usize] = true;
        }
        Self { offsets, reach, mask, radius_m }
    }

    /// The radius, metres.
    pub fn radius_m(&self) -> f64 {
        self.radius_m
    }

    /// Whether (dc, dr) is in the disc.
    fn inside(&self, dc: i64, dr: i64) -> bool {
        let side = 2 * self.reach + 1;
        dc.abs() <= self.reach
            && dr.abs() <= self.reach
            && self.mask[((dr + self.reach) * side + dc + self.reach) as usize]
    }

    /// The footprint centred on post (col, row) of `dem` (whose spacing the shape was
    /// made for); `None` when a post of it is unknown or outside the grid.
    pub fn measure(&self, dem: &Dem, col: usize, row: usize) -> Option<FootprintFit> {
        let (w, h) = (dem.width() as i64, dem.height() as i64);
        let (c, r) = (col as i64, row as i64);
        let radius = self.reach;
        if c < radius || r < radius || c + radius >= w || r + radius >= h {
            return None;
        }
        let s = dem.spacing();
        let z = |dc: i64, dr: i64| f64::from(dem.heights()[((r + dr) * w + c + dc) as usize]);
        // The offsets are symmetric: the plane fit decouples (sum dx = sum dy = sum dx dy = 0).
        let (mut sz, mut sxz, mut syz, mut sxx, mut syy) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for &(dc, dr) in &self.offsets {
            let v = z(dc, dr);
            if v.is_nan() {
                return None;
            }
            let (x, y) = (dc as f64 * s, dr as f64 * s);
            sz += v;
            sxz += x * v;
            syz += y * v;
            sxx += x * x;
            syy += y * y;
        }
        let n = self.offsets.len() as f64;
        let (a, gx, gy) = (sz / n, sxz / sxx, syz / syy);
        let (mut ss, mut bump) = (0.0, f64::NEG_INFINITY);
        for &(dc, dr) in &self.offsets {
            let res = z(dc, dr) - (a + gx * dc as f64 * s + gy * dr as f64 * s);
            ss += res * res;
            bump = bump.max(res);
        }
        // Neighbour differences along x and y inside the footprint.
        let mut dx = Vec::with_capacity(self.offsets.len());
        let mut dy = Vec::with_capacity(self.offsets.len());
        for &(dc, dr) in &self.offsets {
            if self.inside(dc + 1, dr) {
                dx.push(z(dc + 1, dr) - z(dc, dr));
            }
            if self.inside(dc, dr + 1) {
                dy.push(z(dc, dr + 1) - z(dc, dr));
            }
        }
        let mx = median(&mut dx.clone());
        let my = median(&mut dy.clone());
        let step = dx.iter().map(|d| (d - mx).abs()).chain(dy.iter().map(|d| (d - my).abs())).fold(0.0, f64::max);
        Some(FootprintFit {
            gradient: [gx, gy],
            slope_deg: gx.hypot(gy).atan().to_degrees(),
            roughness_m: (ss / n).sqrt(),
            step_m: step,
            bump_m: bump,
        })
    }
}

impl FootprintShape {
    /// The footprint centred on post (col, row) measured on its **known** posts only, when
    /// at least `min_known` (a fraction, 0..=1) of them are known: the least-squares plane
    /// through the known posts (full normal equations, the known posts are not symmetric),
    /// the RMS and highest post about it, the step over the 4-neighbour pairs whose two
    /// posts are known. Returns the fit and the known fraction; `None` when too few posts
    /// are known, the plane is degenerate or the disc leaves the grid. This is evidence of
    /// a hazard where part of the footprint is hidden (the far side of a rock); it never
    /// says that the hidden part is free.
    pub fn measure_known(&self, dem: &Dem, col: usize, row: usize, min_known: f64) -> Option<(FootprintFit, f64)> {
        let (w, h) = (dem.width() as i64, dem.height() as i64);
        let (c, r) = (col as i64, row as i64);
        let radius = self.reach;
        if c < radius || r < radius || c + radius >= w || r + radius >= h {
            return None;
        }
        let s = dem.spacing();
        let z = |dc: i64, dr: i64| f64::from(dem.heights()[((r + dr) * w + c + dc) as usize]);
        let mut m = nalgebra::Matrix3::<f64>::zeros();
        let mut b = nalgebra::Vector3::<f64>::zeros();
        let mut known = 0usize;
        for &(dc, dr) in &self.offsets {
            let v = z(dc, dr);
            if v.is_nan() {
                continue;
            }
            known += 1;
            let a = nalgebra::Vector3::new(1.0, dc as f64 * s, dr as f64 * s);
            m += a * a.transpose();
            b += a * v;
        }
        let fraction = known as f64 / self.offsets.len() as f64;
        if fraction < min_known || known < 3 {
            return None;
        }
        let p = m.lu().solve(&b)?;
        let (mut ss, mut bump) = (0.0, f64::NEG_INFINITY);
        for &(dc, dr) in &self.offsets {
            let v = z(dc, dr);
            if v.is_nan() {
                continue;
            }
            let res = v - (p[0] + p[1] * dc as f64 * s + p[2] * dr as f64 * s);
            ss += res * res;
            bump = bump.max(res);
        }
        let (mut dx, mut dy) = (Vec::new(), Vec::new());
        for &(dc, dr) in &self.offsets {
            let v = z(dc, dr);
            if self.inside(dc + 1, dr) && !(v + z(dc + 1, dr)).is_nan() {
                dx.push(z(dc + 1, dr) - v);
            }
            if self.inside(dc, dr + 1) && !(v + z(dc, dr + 1)).is_nan() {
                dy.push(z(dc, dr + 1) - v);
            }
        }
        let step = if dx.is_empty() || dy.is_empty() {
            0.0
        } else {
            let mx = median(&mut dx.clone());
            let my = median(&mut dy.clone());
            dx.iter().map(|d| (d - mx).abs()).chain(dy.iter().map(|d| (d - my).abs())).fold(0.0, f64::max)
        };
        let (gx, gy) = (p[1], p[2]);
        let fit = FootprintFit {
            gradient: [gx, gy],
            slope_deg: gx.hypot(gy).atan().to_degrees(),
            roughness_m: (ss / known as f64).sqrt(),
            step_m: step,
            bump_m: bump,
        };
        Some((fit, fraction))
    }
}

/// Offsets (dc, dr) of the posts within `radius` posts of a centre post.
fn disc_offsets(radius_posts: f64) -> Vec<(i64, i64)> {
    let r = radius_posts.floor() as i64;
    let mut out = Vec::new();
    for dr in -r..=r {
        for dc in -r..=r {
            if ((dc * dc + dr * dr) as f64) <= radius_posts * radius_posts + 1e-9 {
                out.push((dc, dr));
            }
        }
    }
    out
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) }
}

/// Computes the layers of `dem` for the rover `params`.
///
/// Errors: bad parameters (named), a DEM with no known post.
pub fn compute_layers(dem: &Dem, params: &TraversabilityParams) -> Result<Layers, LayerError> {
    params.validate()?;
    require_known(dem)?;
    use rayon::prelude::*;
    let s = dem.spacing();
    let shape = FootprintShape::new(params, s);
    let (w, h) = (dem.width(), dem.height());
    let (ox, oy) = dem.origin();
    let rows: Vec<Vec<Option<FootprintFit>>> =
        (0..h).into_par_iter().map(|row| (0..w).map(|col| shape.measure(dem, col, row)).collect()).collect();
    let grid = |f: &dyn Fn(&FootprintFit) -> f64| -> Result<Dem, DemError> {
        let v = rows.iter().flatten().map(|fp| fp.as_ref().map_or(f32::NAN, |fp| f(fp) as f32)).collect();
        Dem::from_heights(ox, oy, s, w, h, v)
    };
    let slope_deg = grid(&|f| f.slope_deg)?;
    let roughness_m = grid(&|f| f.roughness_m)?;
    let step_m = grid(&|f| f.step_m)?;
    let bump_m = grid(&|f| f.bump_m)?;
    let gradient = [grid(&|f| f.gradient[0])?, grid(&|f| f.gradient[1])?];
    let traversability = rows
        .iter()
        .flatten()
        .map(|fp| match fp {
            Some(f) => params.classify(f.slope_deg, f.roughness_m, f.step_m),
            None => Traversability::Unknown,
        })
        .collect();
    Ok(Layers {
        slope_deg,
        roughness_m,
        step_m,
        bump_m,
        gradient,
        traversability,
        params: params.clone(),
        footprint_radius_m: shape.radius_m(),
    })
}

/// The names of the files [`Layers::write`] creates, without extension (each as
/// `.tif` and `.png`).
pub const LAYER_FILES: [&str; 4] = ["slope_deg", "roughness_m", "step_m", "traversability"];

impl Layers {
    /// The class of post (col, row), `None` outside the grid.
    pub fn class_at(&self, col: usize, row: usize) -> Option<Traversability> {
        (col < self.slope_deg.width() && row < self.slope_deg.height())
            .then(|| self.traversability[row * self.slope_deg.width() + col])
    }

    /// How many posts fall in each class.
    pub fn counts(&self) -> ClassCounts {
        let mut c = ClassCounts::default();
        for t in &self.traversability {
            match t {
                Traversability::Unknown => c.unknown += 1,
                Traversability::Free => c.free += 1,
                Traversability::Caution => c.caution += 1,
                Traversability::Hazard => c.hazard += 1,
            }
        }
        c
    }

    /// The traversability class codes as a grid (GeoTIFF-ready; 0 = unknown).
    pub fn traversability_grid(&self) -> Dem {
        let d = &self.slope_deg;
        let (ox, oy) = d.origin();
        let codes = self.traversability.iter().map(|&t| t as u8 as f32).collect();
        Dem::from_heights(ox, oy, d.spacing(), d.width(), d.height(), codes).expect("same shape as a valid grid")
    }

    /// Writes `slope_deg`, `roughness_m`, `step_m` and `traversability` as 32-bit
    /// float GeoTIFF (`.tif`, unknown NaN; traversability as class codes, 0 unknown)
    /// and PNG pictures (`.png`, north up; measures in false colour from 0 (blue) to
    /// 1.2 x their hazard limit (red), unknown in black; classes in green, amber, red,
    /// unknown black). Creates `dir`.
    pub fn write(&self, dir: &Path) -> Result<(), LayerError> {
        std::fs::create_dir_all(dir).map_err(|source| LayerError::Io { path: dir.display().to_string(), source })?;
        let p = &self.params;
        let measures = [
            (&self.slope_deg, p.tilt_limit_deg()),
            (&self.roughness_m, p.clearance_m / 3.0),
            (&self.step_m, p.clearance_m),
        ];
        for ((grid, limit), name) in measures.iter().zip(LAYER_FILES) {
            grid.write_geotiff(&dir.join(format!("{name}.tif")))?;
            let hi = 1.2 * limit;
            let rgb =
                picture(grid, |z| if z.is_nan() { [0, 0, 0] } else { vap_vision::colour::rainbow((z / hi) as f32) });
            vap_vision::io::write_rgb_png(dir.join(format!("{name}.png")), grid.width(), grid.height(), &rgb)?;
        }
        let classes = self.traversability_grid();
        classes.write_geotiff(&dir.join("traversability.tif"))?;
        let rgb = picture(&classes, |code| Traversability::ALL[code as usize].colour());
        vap_vision::io::write_rgb_png(dir.join("traversability.png"), classes.width(), classes.height(), &rgb)?;
        Ok(())
    }
}

/// RGB bytes of a grid, north up (picture row 0 is the northern row).
pub(crate) fn picture(grid: &Dem, colour: impl Fn(f64) -> [u8; 3]) -> Vec<u8> {
    let (w, h) = (grid.width(), grid.height());
    let mut rgb = Vec::with_capacity(w * h * 3);
    for row in (0..h).rev() {
        for &z in &grid.heights()[row * w..(row + 1) * w] {
            rgb.extend_from_slice(&colour(f64::from(z)));
        }
    }
    rgb
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> TraversabilityParams {
        TraversabilityParams::default()
    }

    /// A 21 x 21 grid at `spacing` from (0, 0), each post `f(x, y)`.
    fn grid(spacing: f64, f: impl FnMut(f64, f64) -> f32) -> Dem {
        Dem::from_fn(0.0, 0.0, spacing, 21, 21, f).unwrap()
    }

    #[test]
    fn a_plane_gives_its_slope_no_roughness_no_step() {
        // z = 0.2 x - 0.1 y: slope atan(sqrt(0.05)) = 12.60 deg.
        let dem = grid(0.5, |x, y| (0.2 * x - 0.1 * y + 7.0) as f32);
        let l = compute_layers(&dem, &params()).unwrap();
        let want = 0.05f64.sqrt().atan().to_degrees();
        let (slope, rough, step) =
            (l.slope_deg.get(10, 10).unwrap(), l.roughness_m.get(10, 10).unwrap(), l.step_m.get(10, 10).unwrap());
        assert!((f64::from(slope) - want).abs() < 1e-3, "{slope} vs {want}");
        assert!(rough < 1e-4 && step < 1e-4, "{rough} {step}");
        // The plane's gradient is exposed, in the site frame.
        let (gx, gy) = (l.gradient[0].get(10, 10).unwrap(), l.gradient[1].get(10, 10).unwrap());
        assert!((gx - 0.2).abs() < 1e-5 && (gy + 0.1).abs() < 1e-5, "{gx} {gy}");
        let fit = FootprintShape::new(&params(), 0.5).measure(&dem, 10, 10).unwrap();
        assert!(fit.bump_m.abs() < 1e-4 && f64::from(gx).to_bits() != 0, "{fit:?}");
        // 12.6 deg is above half the 25 deg limit: caution.
        assert_eq!(l.class_at(10, 10), Some(Traversability::Caution));
        // Footprint at 0.5 m: half of hypot(1.2, 1.0) = 0.781 m < 2 spacings = 1.0 m.
        assert_eq!(l.footprint_radius_m, 1.0);
        // The border of the footprint's reach (2 posts) is unknown.
        assert_eq!(l.class_at(1, 10), Some(Traversability::Unknown));
        assert!(l.slope_deg.get(1, 10).unwrap().is_nan());
        assert!(!l.slope_deg.get(2, 10).unwrap().is_nan());
    }

    #[test]
    fn steep_plane_is_a_hazard_gentle_plane_is_free() {
        let steep = grid(1.0, |x, _| (0.6 * x) as f32); // 30.96 deg
        let l = compute_layers(&steep, &params()).unwrap();
        assert_eq!(l.class_at(10, 10), Some(Traversability::Hazard));
        let gentle = grid(1.0, |x, _| (0.1 * x) as f32); // 5.7 deg
        let l = compute_layers(&gentle, &params()).unwrap();
        assert_eq!(l.class_at(10, 10), Some(Traversability::Free));
        let c = l.counts();
        // 17 x 17 posts have a whole footprint inside the 21 x 21 grid.
        assert_eq!(c.free, 17 * 17);
        assert_eq!(c.unknown, 21 * 21 - 17 * 17);
    }

    #[test]
    fn a_step_of_known_height_gives_that_step_on_a_slope() {
        // A 0.4 m cliff between x = 10 and x = 11 on ground rising 0.1 per metre.
        let dem = grid(1.0, |x, _| (0.1 * x + if x > 10.5 { 0.4 } else { 0.0 }) as f32);
        let l = compute_layers(&dem, &params()).unwrap();
        // Footprints at col 9..=12 straddle the cliff with a minority of their pairs.
        for col in 9..=12 {
            let step = l.step_m.get(col, 10).unwrap();
            assert!((step - 0.4).abs() < 1e-5, "col {col}: {step}");
            assert_eq!(l.class_at(col, 10), Some(Traversability::Hazard), "col {col}");
        }
        // Away from it, the plane: no step.
        assert!(l.step_m.get(5, 10).unwrap() < 1e-5);
        assert!(l.step_m.get(15, 10).unwrap() < 1e-5);
    }

    #[test]
    fn roughness_of_a_checkerboard_about_a_plane() {
        // +-a alternating posts on a plane. The centre's 13-post disc holds 9 posts of
        // its parity (+a) and 4 of the other (-a): the plane fit lifts by 5a/13 and the
        // RMS about it is sqrt(a^2 - (5a/13)^2).
        let a = 0.05;
        let dem = grid(1.0, |x, y| {
            let sign = if (x as i64 + y as i64) % 2 == 0 { 1.0 } else { -1.0 };
            (0.05 * y + sign * a) as f32
        });
        let l = compute_layers(&dem, &params()).unwrap();
        let r = f64::from(l.roughness_m.get(10, 10).unwrap());
        let want = (a * a - (5.0 * a / 13.0).powi(2)).sqrt();
        assert!((r - want).abs() < 1e-5, "{r} vs {want}");
        // Every x pair jumps +-2a, half each way: the median is 0 and the step 2a.
        let step = f64::from(l.step_m.get(10, 10).unwrap());
        assert!((step - 2.0 * a).abs() < 1e-5, "{step}");
        // 3 x 0.046 m and 0.1 m are both under half the 0.3 m clearance: free.
        assert_eq!(l.class_at(10, 10), Some(Traversability::Free));
    }

    #[test]
    fn unknown_posts_stay_unknown_and_are_never_filled() {
        let mut dem = grid(1.0, |x, y| (0.05 * x + 0.02 * y) as f32);
        dem.set(10, 10, f32::NAN);
        let l = compute_layers(&dem, &params()).unwrap();
        // Every footprint holding (10, 10) is unknown: the 13-post disc around it.
        for (dc, dr) in disc_offsets(2.0) {
            let (c, r) = ((10 + dc) as usize, (10 + dr) as usize);
            assert_eq!(l.class_at(c, r), Some(Traversability::Unknown), "({c}, {r})");
            assert!(l.slope_deg.get(c, r).unwrap().is_nan());
            assert!(l.roughness_m.get(c, r).unwrap().is_nan());
            assert!(l.step_m.get(c, r).unwrap().is_nan());
        }
        // A post just outside that disc is known and free.
        assert_eq!(l.class_at(13, 10), Some(Traversability::Free));
        assert_eq!(l.class_at(12, 11), Some(Traversability::Free));
    }

    #[test]
    fn bad_inputs_are_refused_naming_the_problem() {
        let all_nan = Dem::new(0.0, 0.0, 1.0, 10, 10).unwrap();
        let e = compute_layers(&all_nan, &params()).unwrap_err();
        assert!(e.to_string().contains("no known height"), "{e}");
        let dem = grid(1.0, |_, _| 0.0);
        let e = compute_layers(&dem, &TraversabilityParams { clearance_m: 0.0, ..params() }).unwrap_err();
        assert!(e.to_string().contains("clearance_m"), "{e}");
        let e = compute_layers(&dem, &TraversabilityParams { max_roll_deg: 95.0, ..params() }).unwrap_err();
        assert!(e.to_string().contains("max_roll_deg"), "{e}");
        let e = compute_layers(&dem, &TraversabilityParams { caution_fraction: f64::NAN, ..params() }).unwrap_err();
        assert!(e.to_string().contains("caution_fraction"), "{e}");
        // A spacing <= 0 cannot make a Dem at all: the grid refuses it, naming it.
        let e = Dem::from_heights(0.0, 0.0, -1.0, 2, 2, vec![0.0; 4]).unwrap_err();
        assert!(e.to_string().contains("spacing"), "{e}");
    }

    #[test]
    fn files_are_written_and_read_back() {
        let mut dem = grid(1.0, |x, y| (0.3 * x + 0.01 * y * y) as f32);
        dem.set(4, 4, f32::NAN);
        let l = compute_layers(&dem, &params()).unwrap();
        let dir = tempfile::tempdir().unwrap();
        l.write(dir.path()).unwrap();
        for name in LAYER_FILES {
            let back = Dem::read_geotiff(&dir.path().join(format!("{name}.tif"))).unwrap();
            assert_eq!(back.width(), 21);
            assert_eq!(back.origin(), dem.origin());
            assert!(std::fs::metadata(dir.path().join(format!("{name}.png"))).unwrap().len() > 100);
        }
        let slope = Dem::read_geotiff(&dir.path().join("slope_deg.tif")).unwrap();
        for (a, b) in slope.heights().iter().zip(l.slope_deg.heights()) {
            assert!(a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()));
        }
        let classes = Dem::read_geotiff(&dir.path().join("traversability.tif")).unwrap();
        assert_eq!(classes.get(4, 4), Some(0.0));
        assert_eq!(classes.get(10, 10), Some(l.class_at(10, 10).unwrap() as u8 as f32));
    }
}
