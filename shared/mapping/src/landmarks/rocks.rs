//! Rock detection on a DEM: isolated local height maxima above the local ground.
//!
//! A post is a rock's top when:
//! 1. it is known and no lower than any of its 8 known neighbours;
//! 2. its height above the **local ground** is at least [`RockParams::min_height_m`];
//!    the local ground is the median of the known posts in the ring from
//!    `ring_inner_m` to `ring_outer_m` around it (at least 2 and 4 post spacings; a ring
//!    with under 75 % of its posts known gives no ground and no rock): the ring's
//!    least-squares plane gives the ground's gradient, and the median of the ring's
//!    heights with that gradient removed its height at the centre (robust to other rocks
//!    in the ring). A plane is its own ground, so slopes make no rocks;
//! 3. it is **isolated**: in each of 8 directions, the DEM `isolation_m` away (at least
//!    2 spacings) is known and at least half the rock's height below the top, the
//!    ground's gradient removed. A ridge
//!    (a crater rim) stays high along itself and is no rock.
//!
//! The rock's position is the centroid of the posts within `isolation_m` that stand
//! more than half its height above the ground, weighted by how much more; its size the
//! diameter of the disc of the same area as those posts. Rocks smaller than about two
//! post spacings are seen at the DEM's resolution only: their size is at least one
//! post's. Tops within `isolation_m` of a higher one are dropped.

use vap_dem::Dem;

use crate::layers::InputError;

/// Parameters of the rock detector.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RockParams {
    /// Least height of a rock's top above the local ground, metres.
    pub min_height_m: f64,
    /// Inner radius of the local ground's ring, metres.
    pub ring_inner_m: f64,
    /// Outer radius of the local ground's ring, metres.
    pub ring_outer_m: f64,
    /// Distance at which the ground must have dropped by half the rock's height.
    pub isolation_m: f64,
}

impl Default for RockParams {
    fn default() -> Self {
        Self { min_height_m: 0.3, ring_inner_m: 3.0, ring_outer_m: 5.0, isolation_m: 2.0 }
    }
}

impl RockParams {
    /// Checks every field, naming the first bad one.
    pub fn validate(&self) -> Result<(), InputError> {
        use crate::layers::require_positive;
        require_positive("rocks.min_height_m", self.min_height_m)?;
        require_positive("rocks.ring_inner_m", self.ring_inner_m)?;
        require_positive("rocks.isolation_m", self.isolation_m)?;
        if self.ring_outer_m.is_nan() || self.ring_outer_m <= self.ring_inner_m {
            return Err(InputError::BadParameter {
                name: "rocks.ring_outer_m",
                value: self.ring_outer_m,
                expected: "> rocks.ring_inner_m",
            });
        }
        Ok(())
    }
}

/// A rock found on the DEM.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RockFit {
    /// Centre, site frame, metres.
    pub x_m: f64,
    /// Centre, site frame, metres.
    pub y_m: f64,
    /// Height of the top (the DEM post), metres.
    pub top_z_m: f64,
    /// Height of the top above the local ground, metres.
    pub height_m: f64,
    /// Diameter of the disc of the rock's area above half its height, metres.
    pub size_m: f64,
    /// Least drop over the 8 isolation directions, as a fraction of the height (>= 0.5).
    pub isolation: f64,
}

/// The local ground from the ring's known posts `(dx, dy, z)` about the centre: the
/// least-squares plane's gradient, and the median of the heights with that gradient
/// removed as the ground's height at the centre (robust to other rocks in the ring).
fn ring_ground(known: &[(f64, f64, f64)]) -> (f64, f64, f64) {
    let n = known.len() as f64;
    let (mx, my, mz) = known.iter().fold((0.0, 0.0, 0.0), |a, &(x, y, z)| (a.0 + x / n, a.1 + y / n, a.2 + z / n));
    let (mut sxx, mut sxy, mut syy, mut sxz, mut syz) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for &(x, y, z) in known {
        let (x, y, z) = (x - mx, y - my, z - mz);
        sxx += x * x;
        sxy += x * y;
        syy += y * y;
        sxz += x * z;
        syz += y * z;
    }
    let det = sxx * syy - sxy * sxy;
    let (gx, gy) =
        if det > 1e-12 { ((syy * sxz - sxy * syz) / det, (sxx * syz - sxy * sxz) / det) } else { (0.0, 0.0) };
    let mut level: Vec<f64> = known.iter().map(|&(x, y, z)| z - gx * x - gy * y).collect();
    level.sort_by(f64::total_cmp);
    (gx, gy, level[level.len() / 2])
}

/// Finds the rocks of a DEM (see the module documentation), highest first.
pub fn find_rocks(dem: &Dem, p: &RockParams) -> Result<Vec<RockFit>, InputError> {
    use rayon::prelude::*;
    p.validate()?;
    crate::layers::require_known(dem)?;
    let s = dem.spacing();
    let r_in = p.ring_inner_m.max(2.0 * s);
    let r_out = p.ring_outer_m.max(r_in + 2.0 * s);
    let iso = p.isolation_m.max(2.0 * s);
    let reach = (r_out / s).ceil() as i64;
    let mut ring = Vec::new();
    let mut disc = Vec::new();
    for dr in -reach..=reach {
        for dc in -reach..=reach {
            let d = (dc as f64).hypot(dr as f64) * s;
            if d >= r_in && d <= r_out {
                ring.push((dc, dr));
            }
            if d <= iso {
                disc.push((dc, dr));
            }
        }
    }
    let (w, h) = (dem.width() as i64, dem.height() as i64);
    let z = |c: i64, r: i64| super::known_post(dem, c, r);
    let mut rocks: Vec<RockFit> = (0..h)
        .into_par_iter()
        .flat_map_iter(|row| {
            let ring = &ring;
            let disc = &disc;
            (0..w).filter_map(move |col| {
                let top = z(col, row)?;
                let neighbours_lower = (-1..=1).all(|dr| {
                    (-1..=1).all(|dc| (dc == 0 && dr == 0) || z(col + dc, row + dr).is_none_or(|v| v <= top))
                });
                if !neighbours_lower {
                    return None;
                }
                let known: Vec<(f64, f64, f64)> = ring
                    .iter()
                    .filter_map(|&(dc, dr)| z(col + dc, row + dr).map(|v| (dc as f64 * s, dr as f64 * s, v)))
                    .collect();
                if (known.len() as f64) < 0.75 * ring.len() as f64 {
                    return None;
                }
                let (gx, gy, ground) = ring_ground(&known);
                let height = top - ground;
                if height < p.min_height_m {
                    return None;
                }
                let (x, y) = dem.post_xy(col as usize, row as usize);
                let mut least_drop = f64::INFINITY;
                for k in 0..8 {
                    let (sa, ca) = (k as f64 * std::f64::consts::FRAC_PI_4).sin_cos();
                    let (dx, dy) = (iso * ca, iso * sa);
                    let v = dem.sample(x + dx, y + dy)? - gx * dx - gy * dy;
                    least_drop = least_drop.min(top - v);
                }
                if least_drop < 0.5 * height {
                    return None;
                }
                let (mut sw, mut sx, mut sy, mut n) = (0.0, 0.0, 0.0, 0usize);
                for &(dc, dr) in disc {
                    if let Some(v) = z(col + dc, row + dr) {
                        let excess = v - gx * dc as f64 * s - gy * dr as f64 * s - ground - 0.5 * height;
                        if excess > 0.0 {
                            let (px, py) = dem.post_xy((col + dc) as usize, (row + dr) as usize);
                            sw += excess;
                            sx += excess * px;
                            sy += excess * py;
                            n += 1;
                        }
                    }
                }
                Some(RockFit {
                    x_m: sx / sw,
                    y_m: sy / sw,
                    top_z_m: top,
                    height_m: height,
                    size_m: 2.0 * (n as f64 * s * s / std::f64::consts::PI).sqrt(),
                    isolation: (least_drop / height).min(1.0),
                })
            })
        })
        .collect();
    rocks.sort_by(|a, b| b.height_m.total_cmp(&a.height_m).then(a.x_m.total_cmp(&b.x_m)).then(a.y_m.total_cmp(&b.y_m)));
    let mut kept: Vec<RockFit> = Vec::new();
    for r in rocks {
        if kept.iter().all(|k| (k.x_m - r.x_m).hypot(k.y_m - r.y_m) >= iso) {
            kept.push(r);
        }
    }
    Ok(kept)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A tilted plane at 0.5 m posts with Gaussian-ish bumps (x, y, height, radius).
    fn bumpy(bumps: &[(f64, f64, f64, f64)]) -> Dem {
        Dem::from_fn(-20.0, -20.0, 0.5, 81, 81, |x, y| {
            let mut z = 0.2 * x + 0.1 * y;
            for &(bx, by, h, r) in bumps {
                let q = ((x - bx).powi(2) + (y - by).powi(2)) / (r * r);
                if q < 1.0 {
                    z += h * (1.0 - q);
                }
            }
            z as f32
        })
        .unwrap()
    }

    #[test]
    fn rocks_on_a_slope_are_found_with_their_height() {
        // Paraboloid caps centred on posts: the top is the cap's height above the plane.
        let dem = bumpy(&[(-8.0, 5.0, 0.8, 1.1), (6.0, -4.0, 0.5, 0.8), (10.0, 10.0, 0.2, 1.0)]);
        let rocks = find_rocks(&dem, &RockParams::default()).unwrap();
        assert_eq!(rocks.len(), 2, "{rocks:?}");
        let (a, b) = (rocks[0], rocks[1]);
        assert!((a.x_m + 8.0).abs() < 1e-6 && (a.y_m - 5.0).abs() < 1e-6, "{a:?}");
        assert!((a.height_m - 0.8).abs() < 1e-4, "{a:?}");
        assert!((b.x_m - 6.0).abs() < 1e-6 && (b.y_m + 4.0).abs() < 1e-6, "{b:?}");
        assert!((b.height_m - 0.5).abs() < 1e-4, "{b:?}");
        // Above half height: q < 0.5, within 1.1 / sqrt(2) = 0.78 m of the centre: on
        // 0.5 m posts the centre and its 8 neighbours (the next at 1 m), 9 x 0.25 m2,
        // the disc of diameter 2 sqrt(2.25 / pi).
        let want = 2.0 * (2.25 / std::f64::consts::PI).sqrt();
        assert!((a.size_m - want).abs() < 1e-9, "{a:?} vs {want}");
    }

    #[test]
    fn a_ridge_and_a_plane_make_no_rock() {
        let plane = bumpy(&[]);
        assert!(find_rocks(&plane, &RockParams::default()).unwrap().is_empty());
        // A 1 m high ridge along y: high above the ring's median, but not isolated.
        let mut ridge = plane.clone();
        for row in 0..ridge.height() {
            for col in 0..ridge.width() {
                let (x, _) = ridge.post_xy(col, row);
                let z = ridge.get(col, row).unwrap() + (1.0 - (x / 1.5).powi(2)).max(0.0) as f32;
                ridge.set(col, row, z);
            }
        }
        assert!(find_rocks(&ridge, &RockParams::default()).unwrap().is_empty());
    }

    #[test]
    fn a_rock_next_to_a_hole_is_not_guessed() {
        let mut dem = bumpy(&[(0.0, 0.0, 0.8, 1.0)]);
        assert_eq!(find_rocks(&dem, &RockParams::default()).unwrap().len(), 1);
        // Unknown just east of the top: the isolation sample there is unknown.
        for row in 30..=50 {
            for col in 42..=45 {
                dem.set(col, row, f32::NAN);
            }
        }
        assert!(find_rocks(&dem, &RockParams::default()).unwrap().is_empty());
    }
}
