//! The rover's own map: from the three mast views of a capture to a local elevation map,
//! a hazard map for the rover's geometry, the fusion of successive captures into one
//! world model around the rover, and the check of a stretch of route against it. Plain
//! library code (no network, no truth): the rover calls it, `vap perceive` runs it on
//! files.
//!
//! # Frames and units
//!
//! - **Site frame** (`world`): x east, y north, z up, metres, the frame of every DEM.
//! - **Rover frame** (`rover`): the body axes of [`Pose3`] (x forward, y left, z up,
//!   origin on the ground between the wheels). `world_from_rover` places it in the site
//!   frame: the rover's *pose estimate* (its own sensors), never the truth.
//!   [`world_from_rover`] builds it from a [`Pose3`].
//! - **Cameras**: a [`Camera`] whose pose is `rover_from_camera` (the camera in the
//!   rover frame for the capture's pan and tilt: [`rover_from_head`] composed with each
//!   camera's pose on the head). Camera 1 is the reference, camera 2 one baseline to its
//!   right, camera 3 one baseline above or below it (the paper's L).
//!
//! # The pipeline of one capture ([`perceive`])
//!
//! 1. The cameras are placed in the site frame (`world_from_rover * rover_from_camera`),
//!    the three raw views rectified with the paper's shared reference vectors,
//!    correlated 1-2 along rows and 1-3 along columns and the depths fused
//!    ([`vap_vision::perception::rectify_and_match_trinocular`]).
//! 2. Each fused depth becomes a 3D point in the site frame through rectified camera 1.
//!    Points whose horizontal distance from camera 1 is outside
//!    `[min_range_m, max_range_m]` are dropped.
//! 3. The points go into a [`LocalMap`] centred on the rover (side `2 half_size_m`,
//!    posts every `cell_m`): a point counts in the cell of its nearest post.
//!
//! # The grid and the fusion rule ([`LocalMap`])
//!
//! Posts sit on one lattice of the site frame, `x = i cell_m`, `y = j cell_m` (`i`, `j`
//! integers), whatever the window: two maps of the same `cell_m` share their posts, so
//! fusing never resamples. Each post keeps the number of points that fell in its cell,
//! their sum and their sum of squares. Its **height** is their mean, its **count** the
//! confidence, its **spread** their standard deviation; a post with no point is unknown
//! (NaN) and stays so: nothing is filled or interpolated. **Fusion** of successive views
//! (pan, tilt, motion) adds the sums post by post ([`LocalMap::add_points`],
//! [`LocalMap::merge`]): a post's height is the mean of every point any view put in it,
//! so a post seen by two views weighs each view by its number of points there (near
//! views, with more and better points per cell, weigh more). The window **rolls**
//! ([`LocalMap::recentre`]): when the rover moves it is shifted by whole posts to stay
//! centred; posts that leave it are forgotten, posts that enter are unknown. Each view's
//! points are placed with the pose estimate of its own capture; an error in that
//! estimate shows as a shift between views, which the fusion does not correct.
//!
//! # Hazards ([`hazard_map`])
//!
//! The layers of [`crate::layers`] on the local map's DEM (the rover's footprint disc
//! at every post: slope, roughness, step, traversability), plus the footprint's
//! **bump** (its highest post above its plane, [`Layers::bump_m`]): on a 5 cm grid a rock
//! is many posts with no single jump between neighbours, and what stops the rover is a
//! rock higher than its clearance under the belly. A post is a hazard when the layers
//! class it so or its bump exceeds the clearance (caution above `caution_fraction` of it),
//! unknown when its footprint holds an unknown post. [`HazardMap::cause`] says which
//! limits a post breaks ([`cause`] bits).
//!
//! # Checking a stretch of route ([`check_stretch`])
//!
//! Samples every `cell_m` along the polyline. At a sample the local hazard map decides
//! (nearest post): a hazard blocks, with its cause; a known post also blocks when the
//! pitch along the segment's heading or the roll across it of its footprint plane exceeds
//! the route's limits. Where the local map is unknown, the orbital map's layers decide
//! (its hazards block); where both are unknown, the stretch is blocked by `unknown`: the
//! rover looks again before it drives on.
//!
//! The footprint is a disc, the same in every direction; the belly pan is a rectangle
//! along the heading (from the front wheels' leading edge to the rear wheels' trailing
//! edge, between the tracks). Two checks on the fine map use the pan itself:
//! [`check_stretch_with_belly`] passes a disc's hazard (bump, step, roughness) when the
//! pan along the heading is known and nothing under it stands above the clearance (a
//! rock beside the pan, inside the disc), and [`check_turns`] judges the turns in place,
//! whose pan corners sweep ground beyond the disc.

use nalgebra::{Isometry3, Point2, Rotation3, Translation3, UnitQuaternion, Vector3};
use rayon::prelude::*;
use serde::Serialize;
use vap_dem::{Dem, DemError, roll_pitch_from_gradient};
use vap_geometry::Camera;
use vap_protocol::hardware::Pose3;
use vap_vision::GrayImage;
use vap_vision::perception::rectify_and_match_trinocular;
use vap_vision::trinocular::{CoarseToFine, TrinocularParams, TrinocularStats};

use crate::layers::{FootprintShape, LayerError, Layers, Traversability, TraversabilityParams, compute_layers};
use crate::routes::RouteParams;

/// Errors of the rover's local mapping.
#[derive(Debug, thiserror::Error)]
pub enum LocalError {
    /// A parameter is out of its range.
    #[error("perception parameter {name} must be {expected}, got {value}")]
    BadParameter {
        /// The parameter.
        name: &'static str,
        /// Its value.
        value: f64,
        /// What it must be.
        expected: &'static str,
    },
    /// The views could not be rectified or matched (sizes, cameras).
    #[error("perception: {0}")]
    Vision(#[from] vap_vision::VisionError),
    /// The rectified camera could not be built.
    #[error("perception: rectified camera 1: {0}")]
    Rectify(#[from] vap_geometry::RectifyError),
    /// The layers of the local map.
    #[error("hazard map: {0}")]
    Layers(#[from] LayerError),
    /// A grid could not be built.
    #[error(transparent)]
    Dem(#[from] DemError),
    /// Two maps that cannot be fused.
    #[error("cannot fuse maps of {a} m and {b} m posts: they do not share their posts")]
    CellMismatch {
        /// This map's post spacing.
        a: f64,
        /// The other's.
        b: f64,
    },
    /// A route stretch that cannot be checked.
    #[error("route stretch: {0}")]
    BadStretch(String),
}

/// Parameters of the perception cycle.
#[derive(Debug, Clone, PartialEq)]
pub struct PerceptionParams {
    /// Trinocular matching (criterion, window, validation; depth range searched).
    pub matching: TrinocularParams,
    /// Post spacing of the local map, metres.
    pub cell_m: f64,
    /// Nearest point kept, horizontal distance from camera 1, metres.
    pub min_range_m: f64,
    /// Farthest point kept, horizontal distance from camera 1, metres.
    pub max_range_m: f64,
    /// Half the side of the local map's window around the rover, metres.
    pub half_size_m: f64,
    /// Speckle filter: depth regions (4-connected pixels whose disparities on the 1-2
    /// baseline differ by at most 1 px) smaller than this many pixels are dropped; 0 = off.
    pub min_region_px: usize,
    /// The hazard map is computed on the local map coarsened by this odd factor
    /// ([`LocalMap::coarsened`]; 3: 0.15 m posts from 0.05 m), so that the footprint's
    /// few dozen posts are known where the fine map has scattered holes.
    pub hazard_factor: usize,
}

impl Default for PerceptionParams {
    fn default() -> Self {
        Self {
            matching: TrinocularParams {
                min_depth_m: 1.5,
                max_depth_m: 30.0,
                coarse_to_fine: Some(CoarseToFine::default()),
                ..TrinocularParams::default()
            },
            cell_m: 0.05,
            min_range_m: 1.0,
            max_range_m: 10.0,
            half_size_m: 11.0,
            min_region_px: 100,
            hazard_factor: 3,
        }
    }
}

impl PerceptionParams {
    /// Refuses a spacing, range or window that is not finite and positive, or a range
    /// that is empty.
    pub fn validate(&self) -> Result<(), LocalError> {
        let bad = |name, value| LocalError::BadParameter { name, value, expected: "a finite number > 0" };
        for (name, v) in [("cell_m", self.cell_m), ("max_range_m", self.max_range_m), ("half_size_m", self.half_size_m)]
        {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(name, v));
            }
        }
        if !(self.min_range_m.is_finite() && (0.0..self.max_range_m).contains(&self.min_range_m)) {
            return Err(LocalError::BadParameter {
                name: "min_range_m",
                value: self.min_range_m,
                expected: "a finite number >= 0 and below max_range_m",
            });
        }
        if self.half_size_m / self.cell_m > 4000.0 {
            return Err(LocalError::BadParameter {
                name: "half_size_m",
                value: self.half_size_m,
                expected: "at most 4000 posts of cell_m",
            });
        }
        Ok(())
    }
}

/// `world_from_rover` of a pose: the rover axes (x forward, y left, z up) rotated by
/// `Rz(yaw) Ry(-pitch) Rx(roll)` (the convention of [`Pose3`]) and placed at the pose.
pub fn world_from_rover(pose: &Pose3) -> Isometry3<f64> {
    let r = Rotation3::from_axis_angle(&Vector3::z_axis(), pose.yaw_rad)
        * Rotation3::from_axis_angle(&Vector3::y_axis(), -pose.pitch_rad)
        * Rotation3::from_axis_angle(&Vector3::x_axis(), pose.roll_rad);
    Isometry3::from_parts(Translation3::new(pose.x_m, pose.y_m, pose.z_m), UnitQuaternion::from_rotation_matrix(&r))
}

/// `rover_from_head` of the pan-tilt head at `head_rover_m` (rover frame, metres): the
/// head's axes are the rover's turned by the pan about z (left positive), then by the
/// tilt about the turned y axis (looking down positive), `Rz(pan) Ry(tilt)`.
pub fn rover_from_head(head_rover_m: [f64; 3], pan_deg: f64, tilt_deg: f64) -> Isometry3<f64> {
    let [x, y, z] = head_rover_m;
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), pan_deg.to_radians())
            * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), tilt_deg.to_radians()),
    )
}

/// The rolling local elevation map: posts every `cell_m` on the site lattice, each with
/// the count, sum and sum of squares of the heights of the points in its cell (see the
/// module documentation for the fusion rule).
#[derive(Debug, Clone, PartialEq)]
pub struct LocalMap {
    cell_m: f64,
    /// Lattice index of post (0, 0): its x is `col0 * cell_m`, its y `row0 * cell_m`.
    col0: i64,
    row0: i64,
    /// Posts per side.
    side: usize,
    count: Vec<u32>,
    sum_z: Vec<f64>,
    sum_zz: Vec<f64>,
}

impl LocalMap {
    /// An empty map of posts every `cell_m`, a square window of half side `half_size_m`
    /// centred on the lattice post nearest to `centre_m` (site frame).
    pub fn new(centre_m: [f64; 2], half_size_m: f64, cell_m: f64) -> Result<Self, LocalError> {
        PerceptionParams { cell_m, half_size_m, ..PerceptionParams::default() }.validate()?;
        if !(centre_m[0].is_finite() && centre_m[1].is_finite()) {
            return Err(LocalError::BadParameter {
                name: "centre_m",
                value: if centre_m[0].is_finite() { centre_m[1] } else { centre_m[0] },
                expected: "finite",
            });
        }
        let half = (half_size_m / cell_m).round().max(1.0) as i64;
        let side = (2 * half + 1) as usize;
        let (ci, cj) = ((centre_m[0] / cell_m).round() as i64, (centre_m[1] / cell_m).round() as i64);
        let n = side * side;
        Ok(Self {
            cell_m,
            col0: ci - half,
            row0: cj - half,
            side,
            count: vec![0; n],
            sum_z: vec![0.0; n],
            sum_zz: vec![0.0; n],
        })
    }

    /// Post spacing, metres.
    pub fn cell_m(&self) -> f64 {
        self.cell_m
    }

    /// Posts per side of the window.
    pub fn side(&self) -> usize {
        self.side
    }

    /// The site position of the window's centre post, metres.
    pub fn centre_m(&self) -> [f64; 2] {
        let half = (self.side / 2) as i64;
        [(self.col0 + half) as f64 * self.cell_m, (self.row0 + half) as f64 * self.cell_m]
    }

    /// The index of the post nearest to (x, y), `None` outside the window.
    fn index(&self, x: f64, y: f64) -> Option<usize> {
        let c = (x / self.cell_m).round() as i64 - self.col0;
        let r = (y / self.cell_m).round() as i64 - self.row0;
        let s = self.side as i64;
        (c >= 0 && r >= 0 && c < s && r < s).then(|| (r * s + c) as usize)
    }

    /// Adds points (site frame, metres) to the posts of their cells; returns how many fell
    /// inside the window. Points that are not finite are left out.
    pub fn add_points(&mut self, points_m: &[[f64; 3]]) -> usize {
        let mut added = 0;
        for p in points_m {
            if !(p[0].is_finite() && p[1].is_finite() && p[2].is_finite()) {
                continue;
            }
            if let Some(i) = self.index(p[0], p[1]) {
                self.count[i] += 1;
                self.sum_z[i] += p[2];
                self.sum_zz[i] += p[2] * p[2];
                added += 1;
            }
        }
        added
    }

    /// Fuses another map of the same spacing into this one: the sums of the posts both
    /// windows hold are added (the other's posts outside this window are left out).
    pub fn merge(&mut self, other: &LocalMap) -> Result<(), LocalError> {
        if (other.cell_m - self.cell_m).abs() > 1e-12 * self.cell_m {
            return Err(LocalError::CellMismatch { a: self.cell_m, b: other.cell_m });
        }
        let s = self.side as i64;
        for r in 0..other.side as i64 {
            let rr = other.row0 + r - self.row0;
            if !(0..s).contains(&rr) {
                continue;
            }
            for c in 0..other.side as i64 {
                let cc = other.col0 + c - self.col0;
                let j = (r * other.side as i64 + c) as usize;
                if !(0..s).contains(&cc) || other.count[j] == 0 {
                    continue;
                }
                let i = (rr * s + cc) as usize;
                self.count[i] += other.count[j];
                self.sum_z[i] += other.sum_z[j];
                self.sum_zz[i] += other.sum_zz[j];
            }
        }
        Ok(())
    }

    /// Shifts the window by whole posts so that its centre is the lattice post nearest to
    /// `centre_m`: posts in both windows keep their sums, the others are unknown.
    pub fn recentre(&mut self, centre_m: [f64; 2]) -> Result<(), LocalError> {
        let half = self.cell_m * (self.side / 2) as f64;
        let mut moved = LocalMap::new(centre_m, half, self.cell_m)?;
        if (moved.col0, moved.row0) != (self.col0, self.row0) {
            moved.merge(self)?;
            *self = moved;
        }
        Ok(())
    }

    /// Moves everything the map holds by `by_m` (site frame), rounded to whole posts (a
    /// correction of the pose it was placed from, e.g. an absolute fix); returns the
    /// shift applied, metres.
    pub fn translate(&mut self, by_m: [f64; 2]) -> [f64; 2] {
        let (dc, dr) = ((by_m[0] / self.cell_m).round(), (by_m[1] / self.cell_m).round());
        if !(dc.is_finite() && dr.is_finite()) {
            return [0.0, 0.0];
        }
        self.col0 += dc as i64;
        self.row0 += dr as i64;
        [dc * self.cell_m, dr * self.cell_m]
    }

    /// The same points on a coarser lattice of `factor` (odd, >= 1) times the spacing: each
    /// coarse post sums the posts of the `factor x factor` block centred on it. Posts are
    /// combined, never filled: a coarse post is unknown when its whole block is.
    pub fn coarsened(&self, factor: usize) -> Result<LocalMap, LocalError> {
        if factor == 0 || factor.is_multiple_of(2) {
            return Err(LocalError::BadParameter {
                name: "coarsening factor",
                value: factor as f64,
                expected: "an odd integer >= 1",
            });
        }
        let f = factor as i64;
        let coarse = |i: i64| (i + f / 2).div_euclid(f);
        let (c0, r0) = (coarse(self.col0), coarse(self.row0));
        let (c1, r1) = (coarse(self.col0 + self.side as i64 - 1), coarse(self.row0 + self.side as i64 - 1));
        let side = ((c1 - c0).max(r1 - r0) + 1) as usize;
        let n = side * side;
        let mut out = LocalMap {
            cell_m: self.cell_m * factor as f64,
            col0: c0,
            row0: r0,
            side,
            count: vec![0; n],
            sum_z: vec![0.0; n],
            sum_zz: vec![0.0; n],
        };
        for r in 0..self.side {
            let rr = (coarse(self.row0 + r as i64) - r0) as usize;
            for c in 0..self.side {
                let j = r * self.side + c;
                if self.count[j] == 0 {
                    continue;
                }
                let cc = (coarse(self.col0 + c as i64) - c0) as usize;
                let i = rr * side + cc;
                out.count[i] += self.count[j];
                out.sum_z[i] += self.sum_z[j];
                out.sum_zz[i] += self.sum_zz[j];
            }
        }
        Ok(out)
    }

    /// The hazard map of this map coarsened by `factor` ([`LocalMap::coarsened`],
    /// [`hazard_map`]).
    pub fn hazards(&self, factor: usize, rover: &TraversabilityParams) -> Result<HazardMap, LocalError> {
        hazard_map(&self.coarsened(factor)?.dem(), rover)
    }

    /// The points counted at each post (row-major, row 0 southern).
    pub fn counts(&self) -> &[u32] {
        &self.count
    }

    /// Posts with at least one point.
    pub fn known_count(&self) -> usize {
        self.count.iter().filter(|&&n| n > 0).count()
    }

    fn grid(&self, f: impl Fn(usize) -> f32) -> Dem {
        let (x0, y0) = (self.col0 as f64 * self.cell_m, self.row0 as f64 * self.cell_m);
        let v = (0..self.count.len()).map(f).collect();
        Dem::from_heights(x0, y0, self.cell_m, self.side, self.side, v).expect("a validated window is a valid grid")
    }

    /// The elevation map: each post's mean height, NaN where no point fell.
    pub fn dem(&self) -> Dem {
        self.grid(|i| if self.count[i] == 0 { f32::NAN } else { (self.sum_z[i] / self.count[i] as f64) as f32 })
    }

    /// The count of each post as a grid (0 where unknown).
    pub fn count_grid(&self) -> Dem {
        self.grid(|i| self.count[i] as f32)
    }

    /// The standard deviation of each post's heights, metres (NaN where unknown).
    pub fn spread_grid(&self) -> Dem {
        self.grid(|i| {
            let n = self.count[i] as f64;
            if n == 0.0 {
                return f32::NAN;
            }
            let m = self.sum_z[i] / n;
            (self.sum_zz[i] / n - m * m).max(0.0).sqrt() as f32
        })
    }
}

/// What one capture gave.
#[derive(Debug, Clone, Serialize)]
pub struct CaptureStats {
    /// Trinocular densities (fractions of the rectified image).
    pub matching: TrinocularStats,
    /// Pixels with a fused depth.
    pub depths: usize,
    /// Points kept within the range limits.
    pub points_in_range: usize,
    /// Of those, points inside the map's window.
    pub points_in_map: usize,
    /// Posts of the map with a point.
    pub known_posts: usize,
}

/// One capture perceived: its points and its own local map.
#[derive(Debug, Clone)]
pub struct Perception {
    /// The points kept, site frame, metres.
    pub points_m: Vec<[f64; 3]>,
    /// The local map of this capture alone, centred on the rover.
    pub map: LocalMap,
    /// Counts.
    pub stats: CaptureStats,
}

/// The 3D points of one capture in the site frame: the three raw views (camera 1, 2, 3),
/// their cameras in the rover frame (`rover_from_camera`, for the capture's pan and
/// tilt), the rover's pose estimate. Points outside the range limits are dropped. Returns
/// the points and the matching's densities.
pub fn capture_points(
    images: [&GrayImage; 3],
    rover_from_camera: &[Camera; 3],
    world_from_rover: &Isometry3<f64>,
    params: &PerceptionParams,
) -> Result<(Vec<[f64; 3]>, TrinocularStats, usize), LocalError> {
    let s = capture_samples(images, rover_from_camera, world_from_rover, params)?;
    Ok((s.points_m, s.stats, s.depths))
}

/// One capture's points with the grey level each was seen with.
#[derive(Debug, Clone)]
pub struct CaptureSamples {
    /// The points kept, site frame, metres.
    pub points_m: Vec<[f64; 3]>,
    /// The grey level of each point in rectified image 1 (the same order).
    pub grey: Vec<u8>,
    /// The matching's densities.
    pub stats: TrinocularStats,
    /// Pixels with a fused depth (before the range limits).
    pub depths: usize,
}

/// [`capture_points`] with the grey level of each point (for an ortho-image).
pub fn capture_samples(
    images: [&GrayImage; 3],
    rover_from_camera: &[Camera; 3],
    world_from_rover: &Isometry3<f64>,
    params: &PerceptionParams,
) -> Result<CaptureSamples, LocalError> {
    params.validate()?;
    let world: [Camera; 3] = std::array::from_fn(|k| {
        rover_from_camera[k].with_pose(world_from_rover * rover_from_camera[k].world_from_camera())
    });
    let raw = [images[0].clone(), images[1].clone(), images[2].clone()];
    let out = rectify_and_match_trinocular(&world, &raw, &params.matching)?;
    let rect1 = out.views.rectification.rectified_camera(1)?;
    let c1 = world[0].centre_world();
    let mut depth = out.depth.depth.clone();
    let k12 = out.views.rectification.focal_px() * out.views.rectification.baseline_12();
    remove_speckles(&mut depth, k12.abs(), params.min_region_px);
    let depth = &depth;
    let image1 = &out.views.images[0];
    // Rows in parallel, put together in row order (the same points as one pass).
    let (min2, max2) = (params.min_range_m.powi(2), params.max_range_m.powi(2));
    let rows: Vec<(Vec<[f64; 3]>, Vec<u8>, usize)> = (0..depth.height)
        .into_par_iter()
        .map(|y| {
            let (mut points, mut grey, mut depths) = (Vec::new(), Vec::new(), 0usize);
            for x in 0..depth.width {
                let z = depth.get(x, y);
                if !z.is_finite() {
                    continue;
                }
                depths += 1;
                let Some(p) = rect1.unproject_at_depth(Point2::new(x as f64, y as f64), f64::from(z)) else {
                    continue;
                };
                let range2 = (p.x - c1.x).powi(2) + (p.y - c1.y).powi(2);
                if range2 >= min2 && range2 <= max2 {
                    points.push([p.x, p.y, p.z]);
                    grey.push(image1.data[y * image1.width + x]);
                }
            }
            (points, grey, depths)
        })
        .collect();
    let n = rows.iter().map(|r| r.0.len()).sum();
    let (mut points, mut grey, mut depths) = (Vec::with_capacity(n), Vec::with_capacity(n), 0usize);
    for (p, g, d) in rows {
        points.extend(p);
        grey.extend(g);
        depths += d;
    }
    Ok(CaptureSamples { points_m: points, grey, stats: out.depth.stats, depths })
}

/// Drops the 4-connected regions of `depth` (NaN = none) smaller than `min_px` pixels,
/// two neighbours being connected when their disparities `k / z` differ by at most 1 px
/// (the orbital DEM's filter, [`crate::orbital`], on the disparities): isolated patches
/// of depth are mismatches far more often than small objects.
fn remove_speckles(depth: &mut vap_vision::FloatMap, k: f64, min_px: usize) {
    if min_px <= 1 {
        return;
    }
    let to_disparity = |z: f32| (k / f64::from(z)) as f32;
    let mut disp = depth.clone();
    disp.data.iter_mut().for_each(|v| *v = to_disparity(*v));
    vap_vision::speckle::remove_small_components(&mut disp, min_px);
    for (z, d) in depth.data.iter_mut().zip(&disp.data) {
        if d.is_nan() {
            *z = f32::NAN;
        }
    }
}

/// One capture perceived ([`capture_points`]) into a local map of its own centred on the
/// rover's estimated position.
pub fn perceive(
    images: [&GrayImage; 3],
    rover_from_camera: &[Camera; 3],
    world_from_rover: &Isometry3<f64>,
    params: &PerceptionParams,
) -> Result<Perception, LocalError> {
    let (points_m, matching, depths) = capture_points(images, rover_from_camera, world_from_rover, params)?;
    let t = world_from_rover.translation.vector;
    let mut map = LocalMap::new([t.x, t.y], params.half_size_m, params.cell_m)?;
    let points_in_map = map.add_points(&points_m);
    let stats = CaptureStats {
        matching,
        depths,
        points_in_range: points_m.len(),
        points_in_map,
        known_posts: map.known_count(),
    };
    Ok(Perception { points_m, map, stats })
}

/// The limits a hazard post breaks, as bits of [`HazardMap::cause`].
pub mod cause {
    /// Slope of the footprint plane above the tilt limit.
    pub const TILT: u8 = 1;
    /// Step between neighbouring posts above the clearance.
    pub const STEP: u8 = 2;
    /// Three times the roughness above the clearance.
    pub const ROUGHNESS: u8 = 4;
    /// A post above the footprint plane by more than the clearance (a rock under the belly).
    pub const BUMP: u8 = 8;
}

/// The hazard map of a local DEM for a rover.
#[derive(Debug, Clone)]
pub struct HazardMap {
    /// The layers of the DEM (slope, roughness, step, bump, gradient, the layers' classes);
    /// at the posts that are hazards on a partly known footprint, the values measured on
    /// its known posts.
    pub layers: Layers,
    /// Class per post, row-major: the layers' class, raised by the bump.
    pub class: Vec<Traversability>,
    /// The [`cause`] bits of each post (0 unless a hazard).
    pub cause: Vec<u8>,
}

/// Counts of a hazard map's classes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct HazardCounts {
    /// Posts whose footprint is not known.
    pub unknown: usize,
    /// Free posts.
    pub free: usize,
    /// Caution posts.
    pub caution: usize,
    /// Hazard posts.
    pub hazard: usize,
}

/// Smallest known fraction of a partly hidden footprint for its known posts to show a
/// hazard ([`FootprintShape::measure_known`]).
pub const MIN_KNOWN_FOR_HAZARD: f64 = 0.5;

/// The hazards of `dem` (a [`LocalMap::dem`], or any DEM) for `rover` (see the module
/// documentation). A post whose footprint is partly unknown is a hazard when at least
/// [`MIN_KNOWN_FOR_HAZARD`] of it is known and its known posts alone break a limit (a
/// rock whose far side is hidden); otherwise it stays unknown.
pub fn hazard_map(dem: &Dem, rover: &TraversabilityParams) -> Result<HazardMap, LocalError> {
    hazard_map_known(dem, rover, MIN_KNOWN_FOR_HAZARD)
}

/// As [`hazard_map`], a partly unknown footprint being a hazard when at least `min_known`
/// of it (in (0, 1]) is known and its known posts break a limit: the rover, which must
/// not drive over what it saw of a rock even when it saw little of it, asks for less
/// than the map's default.
pub fn hazard_map_known(dem: &Dem, rover: &TraversabilityParams, min_known: f64) -> Result<HazardMap, LocalError> {
    if !(min_known > 0.0 && min_known <= 1.0) {
        return Err(LocalError::BadParameter { name: "min_known", value: min_known, expected: "in (0, 1]" });
    }
    let mut layers = compute_layers(dem, rover)?;
    let shape = FootprintShape::new(rover, dem.spacing());
    let n = layers.traversability.len();
    let (mut class, mut causes) = (layers.traversability.clone(), vec![0u8; n]);
    let tilt = rover.tilt_limit_deg();
    let h = rover.clearance_m;
    let w = dem.width();
    let breaks = |slope: f64, step: f64, rough: f64, bump: f64| {
        (if slope > tilt { cause::TILT } else { 0 })
            | (if step > h { cause::STEP } else { 0 })
            | (if 3.0 * rough > h { cause::ROUGHNESS } else { 0 })
            | (if bump > h { cause::BUMP } else { 0 })
    };
    for i in 0..n {
        if class[i] == Traversability::Unknown {
            let Some((fit, _)) = shape.measure_known(dem, i % w, i / w, min_known) else { continue };
            let c = breaks(fit.slope_deg, fit.step_m, fit.roughness_m, fit.bump_m);
            if c != 0 {
                class[i] = Traversability::Hazard;
                causes[i] = c;
                for (grid, v) in [
                    (&mut layers.slope_deg, fit.slope_deg),
                    (&mut layers.step_m, fit.step_m),
                    (&mut layers.roughness_m, fit.roughness_m),
                    (&mut layers.bump_m, fit.bump_m),
                ] {
                    grid.heights_mut()[i] = v as f32;
                }
                let [gx, gy] = &mut layers.gradient;
                gx.heights_mut()[i] = fit.gradient[0] as f32;
                gy.heights_mut()[i] = fit.gradient[1] as f32;
            }
            continue;
        }
        let at = |d: &Dem| f64::from(d.heights()[i]);
        let bump = at(&layers.bump_m);
        if bump > h {
            class[i] = Traversability::Hazard;
        } else if bump > rover.caution_fraction * h && class[i] == Traversability::Free {
            class[i] = Traversability::Caution;
        }
        if class[i] == Traversability::Hazard {
            causes[i] = breaks(at(&layers.slope_deg), at(&layers.step_m), at(&layers.roughness_m), bump);
        }
    }
    Ok(HazardMap { layers, class, cause: causes })
}

impl HazardMap {
    /// The grid the map is on.
    pub fn grid(&self) -> &Dem {
        &self.layers.slope_deg
    }

    /// The class of the post nearest to (x, y), `Unknown` outside the grid.
    pub fn class_at_m(&self, x: f64, y: f64) -> (Traversability, Option<usize>) {
        match nearest_post(self.grid(), x, y) {
            Some(i) => (self.class[i], Some(i)),
            None => (Traversability::Unknown, None),
        }
    }

    /// Counts of the classes.
    pub fn counts(&self) -> HazardCounts {
        let mut c = HazardCounts::default();
        for t in &self.class {
            match t {
                Traversability::Unknown => c.unknown += 1,
                Traversability::Free => c.free += 1,
                Traversability::Caution => c.caution += 1,
                Traversability::Hazard => c.hazard += 1,
            }
        }
        c
    }

    /// The classes as RGB pixels, north up (the layers' colours), for a PNG.
    pub fn picture_rgb(&self) -> (usize, usize, Vec<u8>) {
        let g = self.grid();
        let (w, h) = (g.width(), g.height());
        let mut rgb = Vec::with_capacity(w * h * 3);
        for y in 0..h {
            let row = h - 1 - y;
            for col in 0..w {
                rgb.extend_from_slice(&self.class[row * w + col].colour());
            }
        }
        (w, h, rgb)
    }
}

/// Row-major index of the post of `dem` nearest to (x, y), `None` outside.
fn nearest_post(dem: &Dem, x: f64, y: f64) -> Option<usize> {
    let (gc, gr) = dem.grid_coords(x, y);
    let (c, r) = (gc.round(), gr.round());
    (c >= 0.0 && r >= 0.0 && (c as usize) < dem.width() && (r as usize) < dem.height())
        .then(|| r as usize * dem.width() + c as usize)
}

/// Length of a polyline (site frame, metres).
pub fn polyline_length_m(points_m: &[[f64; 2]]) -> f64 {
    points_m.windows(2).map(|s| (s[1][0] - s[0][0]).hypot(s[1][1] - s[0][1])).sum()
}

/// What blocks a stretch.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "by", rename_all = "snake_case")]
pub enum BlockedBy {
    /// A hazard of the local map.
    LocalHazard {
        /// Its [`cause`] bits.
        cause: u8,
        /// Its step, metres.
        step_m: f64,
        /// Its bump, metres.
        bump_m: f64,
        /// Its roughness, metres.
        roughness_m: f64,
        /// Its slope, degrees.
        slope_deg: f64,
    },
    /// The pitch or roll of the local footprint plane along the stretch's heading.
    Tilt {
        /// Pitch along the heading, degrees (absolute).
        pitch_deg: f64,
        /// Roll across it, degrees (absolute).
        roll_deg: f64,
    },
    /// The local map is unknown there and the orbital map says hazard.
    OrbitalHazard,
    /// Neither map knows the ground there.
    Unknown,
    /// A rock under the belly pan along the heading ([`check_stretch_with_belly`]).
    Belly {
        /// The rock's height above the ground plane, metres.
        height_m: f64,
    },
    /// A rock the belly pan would sweep over in a turn in place there ([`check_turns`]).
    Turn {
        /// The rock's height above the ground around the rover, metres.
        height_m: f64,
        /// The turn, degrees (counter-clockwise positive).
        turn_deg: f64,
    },
}

/// Where a stretch is blocked.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Blockage {
    /// Site position of the first blocked sample, metres.
    pub at_m: [f64; 2],
    /// Distance along the stretch to it, metres.
    pub along_m: f64,
    /// What blocks it.
    #[serde(flatten)]
    pub by: BlockedBy,
}

/// A stretch of route against the fused hazard map.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StretchCheck {
    /// Length of the stretch, metres.
    pub length_m: f64,
    /// Length checked before the first blockage (all of it when clear), metres.
    pub checked_m: f64,
    /// Of it, the length judged on the local map, metres.
    pub local_m: f64,
    /// Of it, the length judged on the orbital map (local map unknown), metres.
    pub orbital_m: f64,
    /// The first blockage, `None` when the stretch is clear.
    pub blocked: Option<Blockage>,
}

/// Checks the polyline `points_m` (site frame, metres) against the local hazard map,
/// falling back on the orbital map's layers where the local map is unknown (see the
/// module documentation). The pitch and roll limits are those of `limits`.
pub fn check_stretch(
    points_m: &[[f64; 2]],
    local: &HazardMap,
    orbital: Option<&Layers>,
    limits: &RouteParams,
) -> Result<StretchCheck, LocalError> {
    check_stretch_inner(points_m, local, orbital, limits, None)
}

/// The belly pan judged on the fine map where the footprint disc says hazard
/// ([`check_stretch_with_belly`]).
#[derive(Debug, Clone, Copy)]
pub struct BellyCheck<'a> {
    /// The fine local map ([`LocalMap::dem`]).
    pub fine: &'a Dem,
    /// The rover (its clearance, less the margin for the map's errors, and its pan).
    pub rover: &'a TraversabilityParams,
    /// The pan is judged when at least this fraction of its cells is known.
    pub min_known: f64,
    /// Where the rover stands now, if it stands on the stretch's ground (site frame:
    /// centre in metres, heading in radians): the cells under its pan there are clear
    /// whatever the map says of them, since it stands over them without a belly
    /// contact (the chassis reports one as a fault). A map that puts a rock there is
    /// wrong there (the mast's edge, or the estimate's drift between views).
    pub standing: Option<([f64; 2], f64)>,
}

/// [`check_stretch`], with a second opinion where the hazard map's footprint disc says
/// hazard by a bump, a step or roughness (not by tilt): the belly pan along the
/// segment's heading on the fine map ([`belly_clearance`]). When at least
/// `belly.min_known` of the pan is known and nothing under it stands higher than the
/// clearance above the ground plane, the sample is clear: the disc (half the wheelbase x
/// track diagonal in every direction) holds rocks beside the pan that the rover passes
/// and steps over which its wheels climb. A pan over a rock blocks it
/// ([`BlockedBy::Belly`]); a pan too little known leaves the hazard as it was.
pub fn check_stretch_with_belly(
    points_m: &[[f64; 2]],
    local: &HazardMap,
    orbital: Option<&Layers>,
    limits: &RouteParams,
    belly: &BellyCheck<'_>,
) -> Result<StretchCheck, LocalError> {
    if !(belly.min_known > 0.0 && belly.min_known <= 1.0) {
        return Err(LocalError::BadParameter { name: "min_known", value: belly.min_known, expected: "in (0, 1]" });
    }
    check_stretch_inner(points_m, local, orbital, limits, Some(belly))
}

fn check_stretch_inner(
    points_m: &[[f64; 2]],
    local: &HazardMap,
    orbital: Option<&Layers>,
    limits: &RouteParams,
    belly: Option<&BellyCheck<'_>>,
) -> Result<StretchCheck, LocalError> {
    if points_m.len() < 2 {
        return Err(LocalError::BadStretch(format!("{} point(s), at least 2 needed", points_m.len())));
    }
    if let Some((k, p)) = points_m.iter().enumerate().find(|(_, p)| !(p[0].is_finite() && p[1].is_finite())) {
        return Err(LocalError::BadStretch(format!("point {k} {p:?} is not finite")));
    }
    let step = local.grid().spacing();
    let mut out = StretchCheck { length_m: 0.0, checked_m: 0.0, local_m: 0.0, orbital_m: 0.0, blocked: None };
    out.length_m = polyline_length_m(points_m);
    let mut along0 = 0.0;
    for seg in points_m.windows(2) {
        let (p, q) = (seg[0], seg[1]);
        let l = (q[0] - p[0]).hypot(q[1] - p[1]);
        if l == 0.0 {
            continue;
        }
        let yaw = (q[1] - p[1]).atan2(q[0] - p[0]);
        let n = (l / step).ceil() as usize;
        for k in 0..=n {
            let f = k as f64 / n as f64;
            let at = [p[0] + f * (q[0] - p[0]), p[1] + f * (q[1] - p[1])];
            let along = along0 + f * l;
            let part = l / n as f64 * if k == 0 || k == n { 0.5 } else { 1.0 };
            let blocked = |by| Some(Blockage { at_m: at, along_m: along, by });
            let (class, idx) = local.class_at_m(at[0], at[1]);
            let block = match (class, idx) {
                (Traversability::Unknown, _) | (_, None) => {
                    let orbital_class =
                        orbital.and_then(|o| nearest_post(&o.slope_deg, at[0], at[1]).map(|i| o.traversability[i]));
                    match orbital_class {
                        Some(Traversability::Hazard) => blocked(BlockedBy::OrbitalHazard),
                        Some(Traversability::Free | Traversability::Caution) => {
                            out.orbital_m += part;
                            None
                        }
                        _ => blocked(BlockedBy::Unknown),
                    }
                }
                (Traversability::Hazard, Some(i)) => {
                    let l = &local.layers;
                    let v = |d: &Dem| f64::from(d.heights()[i]);
                    let pan = belly
                        .filter(|_| local.cause[i] & cause::TILT == 0)
                        .and_then(|b| belly_clearance(b.fine, b.rover, at, yaw, b.standing).map(|c| (b, c)))
                        .filter(|(b, c)| c.known_fraction >= b.min_known);
                    match pan {
                        Some((b, c)) if c.highest_m.is_some_and(|h| h > b.rover.clearance_m) => {
                            blocked(BlockedBy::Belly { height_m: c.highest_m.unwrap_or(f64::NAN) })
                        }
                        Some(_) => {
                            out.local_m += part;
                            None
                        }
                        None => blocked(BlockedBy::LocalHazard {
                            cause: local.cause[i],
                            step_m: v(&l.step_m),
                            bump_m: v(&l.bump_m),
                            roughness_m: v(&l.roughness_m),
                            slope_deg: v(&l.slope_deg),
                        }),
                    }
                }
                (_, Some(i)) => {
                    let g = &local.layers.gradient;
                    let (gx, gy) = (f64::from(g[0].heights()[i]), f64::from(g[1].heights()[i]));
                    let (roll, pitch) = roll_pitch_from_gradient(gx, gy, yaw);
                    let (roll, pitch) = (roll.to_degrees().abs(), pitch.to_degrees().abs());
                    if pitch > limits.max_pitch_deg || roll > limits.max_roll_deg {
                        blocked(BlockedBy::Tilt { pitch_deg: pitch, roll_deg: roll })
                    } else {
                        out.local_m += part;
                        None
                    }
                }
            };
            if block.is_some() {
                out.checked_m = along;
                out.blocked = block;
                return Ok(out);
            }
        }
        along0 += l;
    }
    out.checked_m = out.length_m;
    Ok(out)
}

/// Known cells of the fine map within this distance beyond the belly pan's corner
/// radius give the ground plane under the pan ([`check_turns`], [`belly_clearance`]),
/// metres.
pub const GROUND_RING_M: f64 = 0.35;
/// Cells this far above the first plane are left out of the second fit (rocks), metres.
const GROUND_ROCK_M: f64 = 0.05;
/// The fewest known cells the ground plane under the pan is fitted on; with fewer,
/// the pan is not judged.
const GROUND_MIN_CELLS: usize = 30;

/// The turns in place along a polyline (site frame, metres) the rover drives from its
/// first point with heading `start_yaw_rad`: at every vertex, the first point included,
/// where the heading changes by more than `min_turn_rad` (the executor turns in place
/// there, the short way; below it, it drives an arc), the belly pan's sweep over the
/// fine local map `fine` (a
/// [`LocalMap::dem`]). Returns the first turn that would sweep the pan over a rock.
///
/// **The sweep.** The pan is the rectangle of [`TraversabilityParams::belly_half_extent_m`]
/// about the vertex; in a turn its corners sweep ground the stretch check never judged
/// (that check's footprint is a disc of half the wheelbase x track diagonal, the pan's
/// corners lie beyond it). A known cell blocks when its height above the ground plane
/// exceeds `rover`'s clearance (the rover's, less its margin for the map's errors,
/// as for its hazard map) and the pan covers it at some heading of
/// the turn (sampled every degree) but not at the heading the rover stands at (what is
/// under the rover now it stands on). The ground plane is a least-squares fit to the
/// known cells within the pan's corner radius plus [`GROUND_RING_M`], fitted again
/// without the cells more than 5 cm above it. Unknown cells do not block (the ground
/// ahead is the stretch check's); a vertex with fewer than 30 known cells around it is
/// not judged.
pub fn check_turns(
    fine: &Dem,
    rover: &TraversabilityParams,
    start_yaw_rad: f64,
    points_m: &[[f64; 2]],
    reversed_segments: usize,
    min_turn_rad: f64,
) -> Result<Option<Blockage>, LocalError> {
    if !(min_turn_rad.is_finite() && min_turn_rad >= 0.0 && start_yaw_rad.is_finite()) {
        return Err(LocalError::BadParameter {
            name: "turn",
            value: if start_yaw_rad.is_finite() { min_turn_rad } else { start_yaw_rad },
            expected: "a finite heading and a minimum turn >= 0",
        });
    }
    let limit = rover.clearance_m;
    for t in turns_in_place(start_yaw_rad, points_m, reversed_segments, min_turn_rad) {
        if let Some((at_m, height_m)) = turn_sweep(fine, rover, limit, t.at_m, t.from_yaw_rad, t.turn_rad) {
            return Ok(Some(Blockage {
                at_m,
                along_m: t.along_m,
                by: BlockedBy::Turn { height_m, turn_deg: t.turn_rad.to_degrees() },
            }));
        }
    }
    Ok(None)
}

/// A turn in place along a polyline ([`turns_in_place`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TurnInPlace {
    /// The vertex the rover turns on, site frame, metres.
    pub at_m: [f64; 2],
    /// Distance along the polyline to it, metres.
    pub along_m: f64,
    /// The heading it turns from, radians (site frame, from x towards y).
    pub from_yaw_rad: f64,
    /// The turn, radians, the short way (left positive), `|turn| > min_turn_rad`.
    pub turn_rad: f64,
}

/// The turns in place of a rover driving `points_m` (site frame, metres) from its first
/// point with heading `start_yaw_rad`, its first `reversed_segments` segments in
/// reverse (its heading on such a segment is the segment's direction turned about):
/// every vertex, the first included, where the heading changes by more than
/// `min_turn_rad` (below it the executor drives an arc). Zero-length and non-finite
/// segments are skipped.
pub fn turns_in_place(
    start_yaw_rad: f64,
    points_m: &[[f64; 2]],
    reversed_segments: usize,
    min_turn_rad: f64,
) -> Vec<TurnInPlace> {
    let (mut heading, mut along, mut out) = (start_yaw_rad, 0.0, Vec::new());
    for (k, seg) in points_m.windows(2).enumerate() {
        let (p, q) = (seg[0], seg[1]);
        let l = (q[0] - p[0]).hypot(q[1] - p[1]);
        if !(l.is_finite() && l > 1e-9) {
            continue;
        }
        let about = if k < reversed_segments { std::f64::consts::PI } else { 0.0 };
        let yaw = vap_protocol::angle::wrap_pi((q[1] - p[1]).atan2(q[0] - p[0]) + about);
        let turn = vap_protocol::angle::wrap_pi(yaw - heading);
        if turn.abs() > min_turn_rad {
            out.push(TurnInPlace { at_m: p, along_m: along, from_yaw_rad: heading, turn_rad: turn });
        }
        heading = yaw;
        along += l;
    }
    out
}

/// The ground a turn in place sweeps ([`sweep_of_turn`]) as the fine map knows it.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepCover {
    /// Cells of the fine map's lattice the belly pan's corners sweep (not under the pan
    /// at the heading the turn starts from, under it at some heading of the turn).
    pub swept_cells: usize,
    /// The swept cells the map does not know (no height, or outside the map), site
    /// frame, metres: where to look before turning.
    pub unknown_m: Vec<[f64; 2]>,
}

impl SweepCover {
    /// The fraction of the swept cells that is unknown (0 when nothing is swept).
    pub fn unknown_fraction(&self) -> f64 {
        if self.swept_cells == 0 { 0.0 } else { self.unknown_m.len() as f64 / self.swept_cells as f64 }
    }
}

/// What the fine map `fine` knows of the ground that `turn` sweeps the belly pan over
/// (the same sweep as [`check_turns`]: the pan's rectangle about the vertex, sampled
/// every degree of the turn, less what is under the pan where it starts).
pub fn sweep_of_turn(fine: &Dem, rover: &TraversabilityParams, turn: &TurnInPlace) -> SweepCover {
    let (a, b) = rover.belly_half_extent_m();
    let corner = a.hypot(b);
    let sp = fine.spacing();
    let (x0, y0) = fine.origin();
    let steps = (turn.turn_rad.abs().to_degrees().ceil() as usize).max(1);
    let [cx, cy] = turn.at_m;
    let (i0, i1) = (((cx - corner - x0) / sp).floor() as i64, ((cx + corner - x0) / sp).ceil() as i64);
    let (j0, j1) = (((cy - corner - y0) / sp).floor() as i64, ((cy + corner - y0) / sp).ceil() as i64);
    let mut cover = SweepCover { swept_cells: 0, unknown_m: Vec::new() };
    for j in j0..=j1 {
        for i in i0..=i1 {
            let (x, y) = (x0 + i as f64 * sp, y0 + j as f64 * sp);
            let c = [x - cx, y - cy, 0.0];
            if c[0].hypot(c[1]) > corner || under_pan(&c, turn.from_yaw_rad, (a, b)) {
                continue;
            }
            let swept =
                (1..=steps).any(|k| under_pan(&c, turn.from_yaw_rad + turn.turn_rad * k as f64 / steps as f64, (a, b)));
            if !swept {
                continue;
            }
            cover.swept_cells += 1;
            let known = usize::try_from(i)
                .ok()
                .zip(usize::try_from(j).ok())
                .and_then(|(i, j)| fine.get(i, j))
                .is_some_and(f32::is_finite);
            if !known {
                cover.unknown_m.push([x, y]);
            }
        }
    }
    cover
}

/// The highest cell above `limit` that a turn of `turn_rad` from `yaw_rad` at `centre_m`
/// sweeps the belly pan over ([`check_turns`]), with its position.
fn turn_sweep(
    fine: &Dem,
    rover: &TraversabilityParams,
    limit: f64,
    centre_m: [f64; 2],
    yaw_rad: f64,
    turn_rad: f64,
) -> Option<([f64; 2], f64)> {
    let (a, b) = rover.belly_half_extent_m();
    let corner = a.hypot(b);
    let patch = GroundPatch::around(fine, centre_m, corner + GROUND_RING_M)?;
    let inside = |c: &[f64; 3], yaw: f64| under_pan(c, yaw, (a, b));
    let steps = (turn_rad.abs().to_degrees().ceil() as usize).max(1);
    let mut worst: Option<([f64; 2], f64)> = None;
    for c in &patch.cells {
        let h = patch.above(c);
        if h <= limit || c[0].hypot(c[1]) > corner || inside(c, yaw_rad) || worst.is_some_and(|w| w.1 >= h) {
            continue;
        }
        if (1..=steps).any(|j| inside(c, yaw_rad + turn_rad * j as f64 / steps as f64)) {
            worst = Some(([centre_m[0] + c[0], centre_m[1] + c[1]], h));
        }
    }
    worst
}

/// The known cells of a fine map around a point and the ground plane under them: a
/// least-squares plane, fitted again without the cells more than [`GROUND_ROCK_M`]
/// above the first (the rocks). Heights above it are what would stand under the belly.
struct GroundPatch {
    /// `[dx, dy, z]` of each known cell within the radius, relative to the centre.
    cells: Vec<[f64; 3]>,
    /// `z = p0 + p1 dx + p2 dy`.
    plane: nalgebra::Vector3<f64>,
}

impl GroundPatch {
    /// `None` when fewer than [`GROUND_MIN_CELLS`] cells are known within `radius_m`.
    fn around(fine: &Dem, centre_m: [f64; 2], radius_m: f64) -> Option<Self> {
        let (x0, y0) = fine.origin();
        let sp = fine.spacing();
        let index = |v: f64, v0: f64, n: usize| (((v - v0) / sp).round().max(0.0) as usize).min(n.saturating_sub(1));
        let (c0, c1) =
            (index(centre_m[0] - radius_m, x0, fine.width()), index(centre_m[0] + radius_m, x0, fine.width()));
        let (r0, r1) =
            (index(centre_m[1] - radius_m, y0, fine.height()), index(centre_m[1] + radius_m, y0, fine.height()));
        let mut cells = Vec::new();
        for r in r0..=r1 {
            for c in c0..=c1 {
                let Some(z) = fine.get(c, r).filter(|z| z.is_finite()) else { continue };
                let (dx, dy) = (x0 + c as f64 * sp - centre_m[0], y0 + r as f64 * sp - centre_m[1]);
                if dx.hypot(dy) <= radius_m {
                    cells.push([dx, dy, f64::from(z)]);
                }
            }
        }
        let fit = |keep: &dyn Fn(&[f64; 3]) -> bool| {
            let (mut ata, mut atb, mut n) = (nalgebra::Matrix3::<f64>::zeros(), nalgebra::Vector3::<f64>::zeros(), 0);
            for c in cells.iter().filter(|c| keep(c)) {
                let v = nalgebra::Vector3::new(1.0, c[0], c[1]);
                ata += v * v.transpose();
                atb += v * c[2];
                n += 1;
            }
            if n < GROUND_MIN_CELLS {
                return None;
            }
            ata.lu().solve(&atb)
        };
        let above = |p: &nalgebra::Vector3<f64>, c: &[f64; 3]| c[2] - (p[0] + p[1] * c[0] + p[2] * c[1]);
        let first = fit(&|_| true)?;
        let plane = fit(&|c| above(&first, c) <= GROUND_ROCK_M).unwrap_or(first);
        Some(GroundPatch { cells, plane })
    }

    /// A cell's height above the ground plane, metres.
    fn above(&self, c: &[f64; 3]) -> f64 {
        c[2] - (self.plane[0] + self.plane[1] * c[0] + self.plane[2] * c[1])
    }
}

/// The belly pan standing at `centre_m` with heading `yaw_rad` on the fine map: the
/// highest known cell under it above the ground plane ([`GroundPatch`], fitted within
/// the pan's corner radius plus [`GROUND_RING_M`]), and the
/// fraction of the pan's cells known. `None` when the ground plane cannot be fitted.
/// The cells also under the pan where the rover stands now (`standing`: centre,
/// heading) are known and clear ([`BellyCheck::standing`]): their heights are not
/// judged.
pub fn belly_clearance(
    fine: &Dem,
    rover: &TraversabilityParams,
    centre_m: [f64; 2],
    yaw_rad: f64,
    standing: Option<([f64; 2], f64)>,
) -> Option<BellyClearance> {
    let (a, b) = rover.belly_half_extent_m();
    let patch = GroundPatch::around(fine, centre_m, a.hypot(b) + GROUND_RING_M)?;
    let stood_on = |c: &[f64; 3]| {
        standing.is_some_and(|(at, yaw)| {
            let d = [c[0] + centre_m[0] - at[0], c[1] + centre_m[1] - at[1], c[2]];
            under_pan(&d, yaw, (a, b))
        })
    };
    let (mut known, mut highest) = (0usize, None::<f64>);
    for c in patch.cells.iter().filter(|c| under_pan(c, yaw_rad, (a, b))) {
        known += 1;
        if stood_on(c) {
            continue;
        }
        let h = patch.above(c);
        highest = Some(highest.map_or(h, |w| w.max(h)));
    }
    let cell = fine.spacing();
    let cells_in_pan = (2.0 * a / cell) * (2.0 * b / cell);
    Some(BellyClearance { highest_m: highest, known_fraction: (known as f64 / cells_in_pan).min(1.0) })
}

/// Whether a cell `[dx, dy, _]` relative to the rover's centre lies under the belly pan
/// of half extents `(along, across)` at heading `yaw_rad`.
fn under_pan(c: &[f64; 3], yaw_rad: f64, (along, across): (f64, f64)) -> bool {
    let (s, co) = yaw_rad.sin_cos();
    let (fwd, left) = (c[0] * co + c[1] * s, -c[0] * s + c[1] * co);
    fwd.abs() <= along && left.abs() <= across
}

/// What stands under the belly pan at a pose ([`belly_clearance`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BellyClearance {
    /// Height of the highest known cell under the pan above the ground plane, metres
    /// (`None`: no cell under the pan is known).
    pub highest_m: Option<f64>,
    /// Fraction of the pan's cells that are known.
    pub known_fraction: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn points_fall_in_the_cell_of_their_nearest_post_and_fuse_by_count() {
        let mut m = LocalMap::new([1.0, 2.0], 0.2, 0.1).unwrap();
        assert_eq!((m.side(), m.centre_m()), (5, [1.0, 2.0]));
        // Post (1.1, 2.0) gets two points, (0.8, 1.8) one; one point is outside.
        let added = m.add_points(&[[1.12, 2.04, 3.0], [1.08, 1.96, 5.0], [0.8, 1.8, 1.0], [5.0, 5.0, 0.0]]);
        assert_eq!((added, m.known_count()), (3, 2));
        let dem = m.dem();
        assert_eq!(dem.origin(), (0.8, 1.8));
        assert_eq!(dem.get(3, 2), Some(4.0));
        assert_eq!(dem.get(0, 0), Some(1.0));
        assert!(dem.get(2, 2).unwrap().is_nan());
        assert_eq!(m.spread_grid().get(3, 2), Some(1.0));
        assert_eq!(m.count_grid().get(3, 2), Some(2.0));
        // Another view puts one point of 7 there: the mean of the three points, 5.
        let mut other = LocalMap::new([1.3, 2.0], 0.2, 0.1).unwrap();
        other.add_points(&[[1.1, 2.0, 7.0]]);
        m.merge(&other).unwrap();
        assert_eq!((m.dem().get(3, 2), m.counts()[2 * 5 + 3]), (Some(5.0), 3));
        let coarse = LocalMap::new([0.0, 0.0], 1.0, 0.05).unwrap();
        assert!(m.merge(&coarse).unwrap_err().to_string().contains("0.1 m and 0.05 m"));
    }

    #[test]
    fn the_window_rolls_by_whole_posts() {
        let mut m = LocalMap::new([0.0, 0.0], 0.2, 0.1).unwrap();
        m.add_points(&[[0.2, 0.0, 1.0], [-0.2, 0.0, 2.0]]);
        m.recentre([0.14, 0.01]).unwrap();
        assert_eq!(m.centre_m(), [0.1, 0.0]);
        // (0.2, 0) is kept, (-0.2, 0) left the window; (0.3, 0) entered unknown.
        let dem = m.dem();
        assert_eq!(dem.origin(), (-0.1, -0.2));
        assert_eq!(dem.get(3, 2), Some(1.0));
        assert!(dem.get(4, 2).unwrap().is_nan());
        assert_eq!(m.known_count(), 1);
        // A correction of the pose moves what was seen with the window, by whole posts.
        let moved = m.translate([0.38, -0.12]);
        assert!((moved[0] - 0.4).abs() < 1e-12 && (moved[1] + 0.1).abs() < 1e-12, "{moved:?}");
        let dem = m.dem();
        assert!((dem.origin().0 - 0.3).abs() < 1e-12 && (dem.origin().1 + 0.3).abs() < 1e-12);
        assert_eq!(dem.get(3, 2), Some(1.0));
        assert!((m.centre_m()[0] - 0.5).abs() < 1e-12 && (m.centre_m()[1] + 0.1).abs() < 1e-12);
        assert_eq!(m.known_count(), 1);
        assert_eq!(m.translate([f64::NAN, 0.0]), [0.0, 0.0]);
    }

    #[test]
    fn coarsening_sums_blocks_of_posts() {
        let mut m = LocalMap::new([0.0, 0.0], 0.3, 0.1).unwrap();
        // Posts -0.1, 0 and 0.1 along x go to the coarse post 0 (block of 3).
        m.add_points(&[[-0.1, 0.0, 1.0], [0.0, 0.0, 2.0], [0.1, 0.1, 6.0], [0.2, 0.0, 9.0]]);
        let c = m.coarsened(3).unwrap();
        assert!((c.cell_m() - 0.3).abs() < 1e-12);
        let dem = c.dem();
        assert_eq!((dem.width(), dem.height()), (3, 3));
        let (gc, gr) = dem.grid_coords(0.0, 0.0);
        assert_eq!((gc, gr), (1.0, 1.0));
        assert_eq!(dem.get(1, 1), Some(3.0));
        assert_eq!(dem.get(2, 1), Some(9.0));
        assert!(dem.get(0, 1).unwrap().is_nan());
        assert!(m.coarsened(2).unwrap_err().to_string().contains("odd"));
    }

    #[test]
    fn the_rover_and_head_frames() {
        use std::f64::consts::FRAC_PI_2;
        let pose = Pose3 { x_m: 1.0, y_m: 2.0, z_m: 3.0, yaw_rad: FRAC_PI_2, ..Pose3::default() };
        // Facing north: the rover's forward axis is +y of the site.
        let p = world_from_rover(&pose) * nalgebra::Point3::new(1.0, 0.0, 0.0);
        assert!((p - nalgebra::Point3::new(1.0, 3.0, 3.0)).norm() < 1e-12);
        // Pan 90 deg left: the head looks along the rover's +y; tilt 90 deg down: along -z.
        let h = rover_from_head([0.3, 0.2, 1.5], 90.0, 0.0) * nalgebra::Point3::new(1.0, 0.0, 0.0);
        assert!((h - nalgebra::Point3::new(0.3, 1.2, 1.5)).norm() < 1e-12);
        let t = rover_from_head([0.0, 0.0, 1.5], 0.0, 90.0) * nalgebra::Point3::new(1.0, 0.0, 0.0);
        assert!((t - nalgebra::Point3::new(0.0, 0.0, 0.5)).norm() < 1e-12);
    }

    fn flat_with_rock() -> Dem {
        // 10 cm posts, 8 m x 4 m, a 0.5 m box rock 0.4 m wide at (5, 2).
        Dem::from_fn(
            0.0,
            0.0,
            0.1,
            81,
            41,
            |x, y| if (x - 5.0).abs() < 0.2 && (y - 2.0).abs() < 0.2 { 0.5 } else { 0.0 },
        )
        .unwrap()
    }

    #[test]
    fn the_belly_pan_passes_a_rock_beside_it_that_the_footprint_disc_holds_and_not_one_under_it() {
        let rover = TraversabilityParams { clearance_m: 0.22, ..TraversabilityParams::default() };
        let limits = RouteParams::default();
        // A box rock 0.35 m high, 0.2 m wide, its centre 0.7 m beside the line y = 2:
        // inside the footprint disc (0.78 m), outside the pan (0.5 m half width).
        let ground = |rock_y: f64| {
            move |x: f64, y: f64| if (x - 4.0).abs() < 0.1 && (y - rock_y).abs() < 0.1 { 0.35 } else { 0.0 }
        };
        let side = ground(2.7);
        let fine = Dem::from_fn(0.0, 0.0, 0.05, 161, 81, |x, y| side(x, y) as f32).unwrap();
        let hz = hazard_map(&Dem::from_fn(0.0, 0.0, 0.15, 54, 27, |x, y| side(x, y) as f32).unwrap(), &rover).unwrap();
        let line = [[1.0, 2.0], [7.0, 2.0]];
        let disc = check_stretch(&line, &hz, None, &limits).unwrap();
        assert!(matches!(disc.blocked.as_ref().map(|b| &b.by), Some(BlockedBy::LocalHazard { .. })), "{disc:?}");
        let belly = BellyCheck { fine: &fine, rover: &rover, min_known: 0.8, standing: None };
        let pan = check_stretch_with_belly(&line, &hz, None, &limits, &belly).unwrap();
        assert_eq!(pan.blocked, None, "{pan:?}");
        assert!((pan.local_m - 6.0).abs() < 1e-9);
        // The same rock 0.3 m beside the line is under the pan.
        let under = ground(2.3);
        let fine = Dem::from_fn(0.0, 0.0, 0.05, 161, 81, |x, y| under(x, y) as f32).unwrap();
        let hz = hazard_map(&Dem::from_fn(0.0, 0.0, 0.15, 54, 27, |x, y| under(x, y) as f32).unwrap(), &rover).unwrap();
        let belly = BellyCheck { fine: &fine, rover: &rover, min_known: 0.8, standing: None };
        let b = check_stretch_with_belly(&line, &hz, None, &limits, &belly).unwrap().blocked.unwrap();
        let BlockedBy::Belly { height_m } = b.by else { panic!("{b:?}") };
        assert!((height_m - 0.35).abs() < 1e-3, "{b:?}");
        // Blocked where the disc first holds it (0.62 m from the rock's centre), before
        // the pan's front edge, 0.8 m ahead of the rover's centre, is over the rock's.
        assert!((b.at_m[0] - 3.4).abs() < 1e-9 && b.at_m[0] + 0.8 < 4.0 + 0.25, "{b:?}");
        // Where the rover stands over it (no belly contact), that rock is the map's
        // error: driving on from there is clear; from 3 m short it still blocks.
        let from_it = [[4.0, 2.0], [7.0, 2.0]];
        let blind = check_stretch_with_belly(&from_it, &hz, None, &limits, &belly).unwrap();
        assert!(matches!(blind.blocked.map(|b| b.by), Some(BlockedBy::Belly { .. })));
        let standing = BellyCheck { standing: Some(([4.0, 2.0], 0.0)), ..belly };
        let on_it = check_stretch_with_belly(&from_it, &hz, None, &limits, &standing).unwrap();
        assert_eq!(on_it.blocked, None, "{on_it:?}");
        let short = BellyCheck { standing: Some(([1.0, 2.0], 0.0)), ..belly };
        let c = check_stretch_with_belly(&line, &hz, None, &limits, &short).unwrap();
        assert!(matches!(c.blocked.map(|b| b.by), Some(BlockedBy::Belly { .. })));
        // A pan too little known leaves the disc's hazard.
        let holes = Dem::from_fn(0.0, 0.0, 0.05, 161, 81, |x, y| {
            if (x * 20.0).round() as i64 % 2 == 0 { f32::NAN } else { side(x, y) as f32 }
        })
        .unwrap();
        let hz = hazard_map(&Dem::from_fn(0.0, 0.0, 0.15, 54, 27, |x, y| side(x, y) as f32).unwrap(), &rover).unwrap();
        let belly = BellyCheck { fine: &holes, rover: &rover, min_known: 0.8, standing: None };
        let c = check_stretch_with_belly(&line, &hz, None, &limits, &belly).unwrap();
        assert!(matches!(c.blocked.map(|b| b.by), Some(BlockedBy::LocalHazard { .. })));
        let bad = BellyCheck { min_known: 0.0, ..belly };
        assert!(check_stretch_with_belly(&line, &hz, None, &limits, &bad).is_err());
    }

    /// 5 cm cells, 4 m x 4 m about the origin on a 10 % slope, a box rock of `height`
    /// 0.2 m wide centred at (0.6, 0.6), the ground under the pan at yaw 0 unseen.
    fn rover_beside_a_rock(height: f32) -> Dem {
        let a = TraversabilityParams::default().belly_half_extent_m();
        Dem::from_fn(-2.0, -2.0, 0.05, 81, 81, |x, y| {
            if x.abs() <= a.0 && y.abs() <= a.1 {
                f32::NAN
            } else if (x - 0.6).abs() < 0.1 && (y - 0.6).abs() < 0.1 {
                0.1 * x as f32 + height
            } else {
                0.1 * x as f32
            }
        })
        .unwrap()
    }

    #[test]
    fn a_turn_in_place_is_blocked_by_a_rock_its_pan_corner_sweeps_and_not_the_other_way() {
        let rover = TraversabilityParams::default();
        let rover = TraversabilityParams { clearance_m: 0.22, ..rover };
        let turn = 0.35;
        let dem = rover_beside_a_rock(0.27);
        // Facing east, the rock at the front left corner, outside the pan (0.6 m to the
        // left of a pan 0.5 m wide) and outside the 0.78 m footprint disc: a quarter
        // turn to the left swings the front of the pan over it (inside from about 10 deg).
        let left = check_turns(&dem, &rover, 0.0, &[[0.0, 0.0], [0.0, 2.0]], 0, turn).unwrap().unwrap();
        assert_eq!(left.along_m, 0.0);
        let BlockedBy::Turn { height_m, turn_deg } = left.by else { panic!("{left:?}") };
        assert!((height_m - 0.27).abs() < 1e-3 && (turn_deg - 90.0).abs() < 1e-9, "{left:?}");
        assert!((left.at_m[0] - 0.6).abs() <= 0.1 && (left.at_m[1] - 0.6).abs() <= 0.1, "{left:?}");
        // A turn of 60 deg to the right swings the pan's front away from it.
        let right = [[0.0, 0.0], [1.0, -3f64.sqrt()]];
        assert_eq!(check_turns(&dem, &rover, 0.0, &right, 0, turn).unwrap(), None);
        // Straight on: no turn.
        assert_eq!(check_turns(&dem, &rover, 0.0, &[[0.0, 0.0], [2.0, 0.0]], 0, turn).unwrap(), None);
        // A rock under the clearance does not block.
        let low = rover_beside_a_rock(0.2);
        assert_eq!(check_turns(&low, &rover, 0.0, &[[0.0, 0.0], [0.0, 2.0]], 0, turn).unwrap(), None);
        // The same turn at a later vertex (east 1 m, then north), the rock 1 m further east.
        let far = Dem::from_fn(-2.0, -2.0, 0.05, 101, 81, |x, y| {
            if (x - 1.6).abs() < 0.1 && (y - 0.6).abs() < 0.1 { 0.27 } else { 0.0 }
        })
        .unwrap();
        let at = check_turns(&far, &rover, 0.0, &[[0.0, 0.0], [1.0, 0.0], [1.0, 2.0]], 0, turn).unwrap().unwrap();
        assert_eq!(at.along_m, 1.0);
        // A vertex turning less than the executor's turn in place is not judged.
        let arc = check_turns(&far, &rover, 0.0, &[[0.0, 0.0], [1.0, 0.0], [2.0, 0.3]], 0, turn).unwrap();
        assert_eq!(arc, None);
        // Nothing known around: not judged. A bad turn is refused.
        let unknown = Dem::from_fn(-2.0, -2.0, 0.05, 81, 81, |_, _| f32::NAN).unwrap();
        assert_eq!(check_turns(&unknown, &rover, 0.0, &[[0.0, 0.0], [0.0, 2.0]], 0, turn).unwrap(), None);
        assert!(check_turns(&dem, &rover, 0.0, &[[0.0, 0.0], [0.0, 2.0]], 0, f64::NAN).is_err());
    }

    #[test]
    fn backing_along_the_track_turns_only_where_it_bends_and_the_about_turn_goes() {
        let turn = 0.35;
        // Facing east at (2, 0), back to (0, 0) and on north-west: driven forwards, an
        // about-turn where it stands, then 135 deg; backed, no turn until the branch.
        let path = [[2.0, 0.0], [0.0, 0.0], [-1.0, 1.0]];
        let forwards = turns_in_place(0.0, &path, 0, turn);
        assert_eq!(forwards.len(), 2, "{forwards:?}");
        assert!((forwards[0].turn_rad.abs() - std::f64::consts::PI).abs() < 1e-9);
        let backed = turns_in_place(0.0, &path, 1, turn);
        assert_eq!(backed.len(), 1, "{backed:?}");
        assert_eq!((backed[0].at_m, backed[0].along_m), ([0.0, 0.0], 2.0));
        assert!(
            (backed[0].from_yaw_rad).abs() < 1e-9 && (backed[0].turn_rad - 0.75 * std::f64::consts::PI).abs() < 1e-9
        );
        // A bend while backing is a turn of the bend's angle (its heading turned about).
        let bend = turns_in_place(0.0, &[[2.0, 0.0], [0.0, 0.0], [-2.0, -2.0]], 2, turn);
        assert_eq!(bend.len(), 1, "{bend:?}");
        assert!((bend[0].turn_rad - 0.25 * std::f64::consts::PI).abs() < 1e-9, "{bend:?}");
        // The rock beside the rover that blocks the about-turn does not block backing.
        let rover = TraversabilityParams { clearance_m: 0.22, ..TraversabilityParams::default() };
        let dem = rover_beside_a_rock(0.27);
        let back_west = [[0.0, 0.0], [-2.0, 0.0]];
        assert!(check_turns(&dem, &rover, 0.0, &back_west, 0, turn).unwrap().is_some(), "turning about");
        assert_eq!(check_turns(&dem, &rover, 0.0, &back_west, 1, turn).unwrap(), None, "backing");
    }

    #[test]
    fn a_turns_sweep_is_the_disc_of_the_pan_corners_less_the_pan_and_says_what_is_unseen() {
        let rover = TraversabilityParams::default();
        let (a, b) = rover.belly_half_extent_m();
        let cell = 0.05;
        let known = Dem::from_fn(-2.0, -2.0, cell, 81, 81, |_, _| 0.0).unwrap();
        let turns = turns_in_place(0.0, &[[0.0, 0.0], [-2.0, 0.0], [-2.0, 1.0]], 0, 0.35);
        // An about-turn where it stands (the short way, +-180 deg), then a quarter turn
        // 2 m on.
        assert_eq!(turns.len(), 2, "{turns:?}");
        assert!((turns[0].turn_rad.abs() - std::f64::consts::PI).abs() < 1e-9 && turns[0].along_m == 0.0);
        assert!((turns[1].turn_rad + 0.5 * std::f64::consts::PI).abs() < 1e-9, "{turns:?}");
        assert_eq!((turns[1].at_m, turns[1].along_m), ([-2.0, 0.0], 2.0));
        // Half a turn sweeps the whole disc of the corners but the pan's rectangle:
        // (pi r^2 - 4 a b) / cell^2 cells, less part of the disc's outermost ring of
        // cells (2 pi r / cell), where only headings within a fraction of the 1-degree
        // sampling put the corner over a cell.
        let about = sweep_of_turn(&known, &rover, &turns[0]);
        let r = a.hypot(b);
        let expected = (std::f64::consts::PI * r * r - 4.0 * a * b) / (cell * cell);
        let ring = 2.0 * std::f64::consts::PI * r / cell;
        assert!(
            about.swept_cells as f64 > expected - ring && (about.swept_cells as f64) < expected + 0.02 * expected,
            "{} cells swept, {expected:.0} expected",
            about.swept_cells
        );
        assert!(about.unknown_m.is_empty() && about.unknown_fraction() == 0.0);
        // A smaller turn sweeps less.
        let small = TurnInPlace { turn_rad: 0.5, ..turns[0] };
        let part = sweep_of_turn(&known, &rover, &small);
        assert!(part.swept_cells > 0 && part.swept_cells < about.swept_cells / 2, "{}", part.swept_cells);
        // The left half unseen: about half the sweep is unknown, all of it left of the
        // rover; off the map's edge counts as unseen.
        let half = Dem::from_fn(-2.0, -2.0, cell, 81, 81, |_, y| if y > 0.0 { f32::NAN } else { 0.0 }).unwrap();
        let left = sweep_of_turn(&half, &rover, &turns[0]);
        assert!((left.unknown_fraction() - 0.5).abs() < 0.06, "{}", left.unknown_fraction());
        assert!(left.unknown_m.iter().all(|p| p[1] > 0.0));
        let off = sweep_of_turn(&known, &rover, &TurnInPlace { at_m: [1.8, 0.0], ..turns[0] });
        assert!(off.unknown_fraction() > 0.2 && off.unknown_m.iter().all(|p| p[0] > 2.0), "{}", off.unknown_fraction());
    }

    #[test]
    fn a_rock_is_a_hazard_and_blocks_the_stretch_through_it() {
        let rover = TraversabilityParams::default();
        let hz = hazard_map(&flat_with_rock(), &rover).unwrap();
        let (class, i) = hz.class_at_m(5.0, 2.0);
        assert_eq!(class, Traversability::Hazard);
        assert!(hz.cause[i.unwrap()] & cause::BUMP != 0);
        assert_eq!(hz.class_at_m(2.0, 2.0).0, Traversability::Free);
        let limits = RouteParams::default();
        let c = check_stretch(&[[1.0, 2.0], [7.0, 2.0]], &hz, None, &limits).unwrap();
        let b = c.blocked.clone().unwrap();
        // The footprint (radius 0.78 m) first holds a rock post 0.78 m before the rock's
        // edge at x = 4.85: the first blocked sample is at x = 4.1 (the next post).
        assert!(matches!(b.by, BlockedBy::LocalHazard { .. }), "{b:?}");
        assert!((b.at_m[0] - 4.1).abs() < 0.051 && (b.along_m - 3.1).abs() < 0.051, "{b:?}");
        assert!((c.local_m - b.along_m).abs() < 0.06 && c.orbital_m == 0.0, "{c:?}");
        // Beside the rock: clear, all of it on the local map.
        let c = check_stretch(&[[1.0, 0.9], [7.0, 0.9]], &hz, None, &limits).unwrap();
        assert_eq!((c.blocked, c.checked_m), (None, 6.0));
        assert!((c.local_m - 6.0).abs() < 1e-9);
        assert!(check_stretch(&[[1.0, 0.9]], &hz, None, &limits).unwrap_err().to_string().contains("1 point(s)"));
    }

    #[test]
    fn unknown_ground_falls_back_on_the_orbital_map() {
        let rover = TraversabilityParams::default();
        let mut dem = flat_with_rock();
        // x < 3 m is unknown on the local map.
        for row in 0..dem.height() {
            for col in 0..30 {
                dem.set(col, row, f32::NAN);
            }
        }
        let hz = hazard_map(&dem, &rover).unwrap();
        let limits = RouteParams::default();
        let c = check_stretch(&[[1.0, 0.9], [7.0, 0.9]], &hz, None, &limits).unwrap();
        let b = c.blocked.unwrap();
        assert_eq!((b.by, b.along_m), (BlockedBy::Unknown, 0.0));
        // A flat orbital map at 1 m: the unknown part is judged on it, then the local map.
        let orbital = Dem::from_fn(-5.0, -5.0, 1.0, 20, 15, |_, _| 0.0).unwrap();
        let layers = compute_layers(&orbital, &rover).unwrap();
        let c = check_stretch(&[[1.0, 0.9], [7.0, 0.9]], &hz, Some(&layers), &limits).unwrap();
        assert!(c.blocked.is_none(), "{c:?}");
        // Local unknown to x = 3.0 plus the footprint radius: about 2.75 m on the orbital map.
        assert!((c.orbital_m - 2.75).abs() < 0.1 && (c.orbital_m + c.local_m - 6.0).abs() < 1e-9, "{c:?}");
        // An orbital hazard where the local map is unknown blocks.
        let wall = Dem::from_fn(-5.0, -5.0, 1.0, 20, 15, |x, _| if x > 6.5 { 3.0 } else { 0.0 }).unwrap();
        let layers = compute_layers(&wall, &rover).unwrap();
        let c = check_stretch(&[[1.0, 0.9], [2.0, 0.9]], &hz, Some(&layers), &limits).unwrap();
        assert!(c.blocked.is_none(), "{c:?}");
        let far = Dem::from_fn(-5.0, -5.0, 1.0, 20, 15, |x, _| if x > 1.5 && x < 2.5 { 3.0 } else { 0.0 }).unwrap();
        let layers = compute_layers(&far, &rover).unwrap();
        let c = check_stretch(&[[1.0, 0.9], [2.0, 0.9]], &hz, Some(&layers), &limits).unwrap();
        assert_eq!(c.blocked.map(|b| b.by), Some(BlockedBy::OrbitalHazard));
    }

    #[test]
    fn a_half_hidden_rock_is_still_a_hazard() {
        let rover = TraversabilityParams::default();
        let mut dem = flat_with_rock();
        // Hide everything beyond the rock's centre (its far side and the ground behind).
        for row in 0..dem.height() {
            for col in 51..dem.width() {
                dem.set(col, row, f32::NAN);
            }
        }
        let hz = hazard_map(&dem, &rover).unwrap();
        assert_eq!(hz.class_at_m(5.0, 2.0).0, Traversability::Hazard);
        // Far from the rock the part-hidden footprints stay unknown.
        assert_eq!(hz.class_at_m(5.0, 0.9).0, Traversability::Unknown);
        assert_eq!(hz.class_at_m(2.0, 2.0).0, Traversability::Free);
    }

    #[test]
    fn a_capture_of_the_wrong_size_is_named() {
        let cams = vap_geometry::rectify::l_rig(64, 80.0, 0.4).unwrap();
        let good = GrayImage::from_fn(64, 64, |x, y| ((x * 7 + y * 13) % 251) as u8);
        let small = GrayImage::filled(32, 64, 9);
        let e =
            perceive([&good, &small, &good], &cams, &Isometry3::identity(), &PerceptionParams::default()).unwrap_err();
        assert!(e.to_string().contains("image 2 (seen by camera 2) is 32x64 but 64x64"), "{e}");
    }

    #[test]
    fn bad_parameters_are_named() {
        let p = PerceptionParams { cell_m: 0.0, ..PerceptionParams::default() };
        assert!(p.validate().unwrap_err().to_string().contains("cell_m must be a finite number > 0, got 0"));
        let p = PerceptionParams { min_range_m: 12.0, ..PerceptionParams::default() };
        assert!(p.validate().unwrap_err().to_string().contains("min_range_m"));
        assert!(LocalMap::new([f64::NAN, 0.0], 1.0, 0.1).unwrap_err().to_string().contains("centre_m"));
    }
}
