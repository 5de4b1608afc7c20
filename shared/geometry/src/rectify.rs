//! Binocular and trinocular rectification (the paper's section 3.2, the geometry spelled out
//! in `shared/docs/trinocular-rectification.md`).
//!
//! All images are reprojected onto one plane parallel to the plane of the optical centres.
//! A ray `d = X - C_i` from camera `i` gets rectified pixel `K'_i M_i d` (homogeneous), where
//! the rows of `M_i` are two in-plane coordinate vectors and the plane's normal `n`:
//!
//! - [`ReferenceChoice::Shared`] (the paper's): `M = [U V n]^-1` for all three images, with
//!   `U` along `C1C2` and `V` along `C1C3` (not orthogonalised). A point of image 1 has its
//!   match on the same row in image 2 and on the same column in image 3.
//! - [`ReferenceChoice::AyacheHansen`] (the original method of the paper's reference \[8\]):
//!   as well, a point on column `c` of image 2 matches a point on row `c` of image 3
//!   ("V3 = U2", taken for the coordinate vectors in which that condition is stated). Image 1
//!   keeps `(U*, V*)`, image 2 gets `(U2*, V*)` and image 3 `(U*, U2*)` with `U2*` in the
//!   plane, perpendicular to `C2C3` and scaled so that `U2* . U = 1`.
//! - Binocular: `U` along `C1C2`, `V = n0 x U` with `n0` the mean optical axis, `n = U x V`.
//!
//! Rectified pixel conventions are those of [`crate::camera`]; all rectified images have the
//! size of image 1 and the focal length `focal_px` (the mean of the original focal lengths).
//! With the shared and binocular choices they also share one principal point (centring the
//! images on average), so that disparities carry no offset; a binocular rig whose views
//! converge on a distant target (an orbiter's pair) is instead centred on each image
//! ([`Rectification::binocular_centred_on_each`]), and its disparities carry the offset
//! [`Rectification::disparity_offset_12`].
//! Disparities: `a2 = a1 - focal_px * baseline_12 / Z` (rows) and
//! `b3 = b1 + focal_px * baseline_13 / Z` (columns), `Z = n . (X - C1)` the depth in the
//! rectified frame.
//!
//! [`RectifyMaps`] holds, for every rectified pixel, its source pixel in the raw image (lens
//! distortion included) as a fixed-point bilinear sample, computed once per rig and applied
//! to plain `&[u8]` / `&[f32]` buffers with a valid-pixel mask.

use nalgebra::{Matrix3, Point2, Point3, Vector2, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::camera::{Camera, CameraError, Intrinsics, pose_from_rotation_and_centre};
use crate::linalg::rq3;

/// Smallest angle (degrees) between `C1C2` and `C1C3` for a trinocular rig.
pub const MIN_CENTRE_ANGLE_DEG: f64 = 1.0;

/// Errors from rectification.
#[derive(Debug, thiserror::Error)]
pub enum RectifyError {
    /// Two optical centres coincide.
    #[error("cameras {first} and {second} have the same optical centre (distance {distance:.3e} m): no baseline")]
    CoincidentCentres {
        /// Camera number (1-based).
        first: usize,
        /// Camera number (1-based).
        second: usize,
        /// Their distance, metres.
        distance: f64,
    },
    /// The three centres are (nearly) on one line: no plane of the centres.
    #[error(
        "the three optical centres are collinear (angle C2-C1-C3 = {angle_deg:.3} deg, need at least {MIN_CENTRE_ANGLE_DEG} deg from 0 and 180): no plane through them"
    )]
    CollinearCentres {
        /// Angle between `C1C2` and `C1C3`, degrees.
        angle_deg: f64,
    },
    /// A camera's field of view reaches the horizon of the rectification plane.
    #[error(
        "camera {camera}: the ray of image corner ({u}, {v}) is parallel to or behind the rectification plane (n . d = {cos:.3}): the camera looks too far from the plane's normal to rectify"
    )]
    HorizonInView {
        /// Camera number (1-based).
        camera: usize,
        /// Corner pixel.
        u: f64,
        /// Corner pixel.
        v: f64,
        /// Cosine between the corner ray and the normal.
        cos: f64,
    },
    /// A 3D point is behind (or on the focal plane of) a rectified camera.
    #[error("point ({x:.3}, {y:.3}, {z:.3}) is behind camera {camera} (depth {depth:.3} m along the rectified normal)")]
    BehindCamera {
        /// Camera number (1-based).
        camera: usize,
        /// The point.
        x: f64,
        /// The point.
        y: f64,
        /// The point.
        z: f64,
        /// Its depth.
        depth: f64,
    },
    /// A pixel whose lens distortion cannot be inverted.
    #[error("camera {camera}: pixel ({u}, {v}) cannot be undistorted (outside the distortion model's domain)")]
    NotUndistortable {
        /// Camera number (1-based).
        camera: usize,
        /// The pixel.
        u: f64,
        /// The pixel.
        v: f64,
    },
    /// An image number outside the rig.
    #[error("image {camera} does not exist: the rig has {count} images")]
    NoSuchImage {
        /// Requested image (1-based).
        camera: usize,
        /// Images in the rig.
        count: usize,
    },
    /// The rectified image is mirrored, so it has no camera file in the x-right/y-down
    /// convention (the Ayache-Hansen choice can do that to image 3).
    #[error("rectified image {camera} is mirrored: it cannot be written as a camera file")]
    Mirrored {
        /// Camera number (1-based).
        camera: usize,
    },
    /// A buffer does not have the size of its image.
    #[error("image {camera}: buffer of {found} values, expected {width}x{height} = {}", width * height)]
    BufferSize {
        /// Camera number (1-based).
        camera: usize,
        /// Expected width.
        width: usize,
        /// Expected height.
        height: usize,
        /// Values found.
        found: usize,
    },
    /// A rectified camera could not be built.
    #[error(transparent)]
    Camera(#[from] CameraError),
    /// A rig of neither two nor three cameras.
    #[error("need 2 or 3 cameras, got {count}")]
    CameraCount {
        /// Cameras given.
        count: usize,
    },
    /// A key of an [`ImagePoints`](crate::files::ImagePoints) set that names no image of the
    /// rig.
    #[error("unknown key {key:?} (expected image1..image{count})")]
    UnknownImageKey {
        /// The key as written.
        key: String,
        /// Images in the rig.
        count: usize,
    },
    /// One point of an [`ImagePoints`](crate::files::ImagePoints) set could not be rectified.
    #[error("{key} point {index} ({x}, {y}): {error}")]
    Point {
        /// The image's key (`image1`...).
        key: String,
        /// The point's index in that image's list (0-based).
        index: usize,
        /// The raw pixel.
        x: f64,
        /// The raw pixel.
        y: f64,
        /// Why it could not be rectified.
        error: Box<RectifyError>,
    },
}

/// The choice of in-plane reference vectors for trinocular rectification.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ReferenceChoice {
    /// The paper's: the same `U` (along C1C2) and `V` (along C1C3) for the three images.
    Shared,
    /// Ayache-Hansen (1988): image 2's columns match image 3's rows (V3 = U2).
    AyacheHansen,
    /// Two cameras: `U` along C1C2, `V` orthogonal to it and to the mean optical axis.
    Binocular,
}

/// One rectified image.
#[derive(Debug, Clone)]
struct View {
    original: Camera,
    /// Rows: the two in-plane coordinate vectors and the normal.
    m: Matrix3<f64>,
    /// `K'_i`.
    k_rect: Matrix3<f64>,
    /// Undistorted original pixel -> rectified pixel.
    h: Matrix3<f64>,
    /// Rectified pixel -> undistorted original pixel.
    h_inv: Matrix3<f64>,
}

/// A rectified rig of two or three cameras.
#[derive(Debug, Clone)]
pub struct Rectification {
    choice: ReferenceChoice,
    width: u32,
    height: u32,
    focal_px: f64,
    u: Vector3<f64>,
    v: Vector3<f64>,
    n: Vector3<f64>,
    baseline_12: f64,
    baseline_13: Option<f64>,
    views: Vec<View>,
}

/// The rectified geometry, as written next to the rectified images.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RectifiedGeometry {
    /// Which reference vectors.
    pub choice: ReferenceChoice,
    /// Rectified image size (all images).
    pub width: u32,
    /// Rectified image size (all images).
    pub height: u32,
    /// Focal length of the rectified images, pixels.
    pub focal_px: f64,
    /// Signed baseline 1-2 along `U`, metres: `a2 = a1 - focal_px * baseline_12 / Z`.
    pub baseline_12_m: f64,
    /// Signed baseline 1-3 against `V`, metres: `b3 = b1 + focal_px * baseline_13 / Z`.
    pub baseline_13_m: Option<f64>,
    /// Principal point `(cx', cy')` of each rectified image.
    pub principal_points: Vec<[f64; 2]>,
    /// Reference vector `U` (world frame).
    pub u: [f64; 3],
    /// Reference vector `V` (world frame).
    pub v: [f64; 3],
    /// Normal `n` of the rectification plane (world frame), along the optical axes.
    pub n: [f64; 3],
    /// Angle between `U` and `V`, degrees.
    pub angle_uv_deg: f64,
}

/// How far a rectifying homography departs from a similarity over the image.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DistortionMeasure {
    /// `|90 deg - angle between the mapped mid-lines|`, degrees.
    pub skew_deg: f64,
    /// Change of the mid-lines' length ratio, `max(r, 1/r) >= 1` with
    /// `r = (|h'| / |v'|) / (|h| / |v|)`.
    pub aspect_change: f64,
    /// Largest over smallest local area scale (Jacobian determinant) over the image, `>= 1`.
    pub area_scale_ratio: f64,
    /// Mean local area scale (rectified area per original area).
    pub mean_area_scale: f64,
    /// True when the rectified image is mirrored.
    pub mirrored: bool,
}

fn centre_and_axes(c: &Camera) -> (Point3<f64>, Matrix3<f64>) {
    (c.centre_world(), c.rotation_world_from_camera())
}

fn angle_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    a.normalize().dot(&b.normalize()).clamp(-1.0, 1.0).acos().to_degrees()
}

impl Rectification {
    /// The rectification of a rig of two cameras ([`Rectification::binocular`]; `choice`
    /// is not used) or three ([`Rectification::trinocular`] with `choice`).
    pub fn from_cameras(cameras: &[Camera], choice: ReferenceChoice) -> Result<Self, RectifyError> {
        match cameras {
            [c1, c2] => Self::binocular(c1, c2),
            [c1, c2, c3] => Self::trinocular([c1, c2, c3], choice),
            _ => Err(RectifyError::CameraCount { count: cameras.len() }),
        }
    }

    /// Binocular rectification of cameras 1 and 2: horizontal epipolar lines.
    pub fn binocular(c1: &Camera, c2: &Camera) -> Result<Self, RectifyError> {
        let (p1, r1) = centre_and_axes(c1);
        let (p2, r2) = centre_and_axes(c2);
        let b = p2 - p1;
        if b.norm() < 1e-9 {
            return Err(RectifyError::CoincidentCentres { first: 1, second: 2, distance: b.norm() });
        }
        let mut u = b.normalize();
        if u.dot(&(r1.column(0) + r2.column(0))) < 0.0 {
            u = -u;
        }
        let z0 = (r1.column(2) + r2.column(2)).normalize();
        let v0 = z0.cross(&u);
        if v0.norm() < 1e-6 {
            return Err(RectifyError::HorizonInView {
                camera: 1,
                u: c1.intrinsics().cx,
                v: c1.intrinsics().cy,
                cos: 0.0,
            });
        }
        let v = v0.normalize();
        let n = u.cross(&v);
        let m = Matrix3::from_rows(&[u.transpose(), v.transpose(), n.transpose()]);
        Self::build(ReferenceChoice::Binocular, &[c1, c2], [m, m], (u, v, n), false)
    }

    /// Binocular rectification with each rectified image centred on its own image centre
    /// (rows still shared): for views that converge on a distant target, such as an
    /// orbiter's stereo pair, where centring both images on average would leave each one
    /// outside the frame. Disparities then carry the offset
    /// [`Rectification::disparity_offset_12`]: `a2 = a1 - focal_px * baseline_12 / Z +
    /// offset`.
    pub fn binocular_centred_on_each(c1: &Camera, c2: &Camera) -> Result<Self, RectifyError> {
        let r = Self::binocular(c1, c2)?;
        let (u, v, n) = (r.u, r.v, r.n);
        let ms = [r.views[0].m, r.views[1].m];
        Self::build(ReferenceChoice::Binocular, &[c1, c2], ms, (u, v, n), true)
    }

    /// Trinocular rectification of an L rig: image 2 beside image 1 (rows), image 3 above or
    /// below it (columns), with the given choice of reference vectors
    /// ([`ReferenceChoice::Binocular`] is taken as [`ReferenceChoice::Shared`] here).
    pub fn trinocular(cameras: [&Camera; 3], choice: ReferenceChoice) -> Result<Self, RectifyError> {
        let [c1, c2, c3] = cameras;
        let (p1, r1) = centre_and_axes(c1);
        let (p2, r2) = centre_and_axes(c2);
        let (p3, r3) = centre_and_axes(c3);
        for (i, j, a, b) in [(1, 2, p1, p2), (1, 3, p1, p3), (2, 3, p2, p3)] {
            let distance = (b - a).norm();
            if distance < 1e-9 {
                return Err(RectifyError::CoincidentCentres { first: i, second: j, distance });
            }
        }
        let (b12, b13) = (p2 - p1, p3 - p1);
        let angle = angle_deg(&b12, &b13);
        if !(MIN_CENTRE_ANGLE_DEG..=180.0 - MIN_CENTRE_ANGLE_DEG).contains(&angle) {
            return Err(RectifyError::CollinearCentres { angle_deg: angle });
        }
        let mut u = b12.normalize();
        if u.dot(&(r1.column(0) + r2.column(0) + r3.column(0))) < 0.0 {
            u = -u;
        }
        let mut v = b13.normalize();
        if v.dot(&(r1.column(1) + r2.column(1) + r3.column(1))) < 0.0 {
            v = -v;
        }
        let n = u.cross(&v).normalize();
        let basis = Matrix3::from_columns(&[u, v, n]);
        // [U V n] is invertible: U, V are not collinear and n is orthogonal to both.
        let m = basis.try_inverse().ok_or(RectifyError::CollinearCentres { angle_deg: angle })?;
        let ms = match choice {
            ReferenceChoice::Shared | ReferenceChoice::Binocular => [m, m, m],
            ReferenceChoice::AyacheHansen => {
                let w = n.cross(&(p3 - p2));
                let u2 = w / w.dot(&u);
                let (us, vs) = (m.row(0).into_owned(), m.row(1).into_owned());
                let nt = n.transpose();
                [m, Matrix3::from_rows(&[u2.transpose(), vs, nt]), Matrix3::from_rows(&[us, u2.transpose(), nt])]
            }
        };
        let choice = match choice {
            ReferenceChoice::Binocular => ReferenceChoice::Shared,
            c => c,
        };
        Self::build(choice, &[c1, c2, c3], ms, (u, v, n), false)
    }

    fn build<const N: usize>(
        choice: ReferenceChoice,
        cams: &[&Camera; N],
        ms: [Matrix3<f64>; N],
        (u, v, n): (Vector3<f64>, Vector3<f64>, Vector3<f64>),
        centre_each: bool,
    ) -> Result<Self, RectifyError> {
        let (width, height) = (cams[0].width(), cams[0].height());
        // Every image corner must see the rectification plane (n . d > 0).
        for (i, c) in cams.iter().enumerate() {
            let (w, h) = (c.width() as f64, c.height() as f64);
            for (cu, cv) in [(-0.5, -0.5), (w - 0.5, -0.5), (-0.5, h - 0.5), (w - 0.5, h - 0.5)] {
                let d = c
                    .unproject(Point2::new(cu, cv))
                    .ok_or(RectifyError::NotUndistortable { camera: i + 1, u: cu, v: cv })?
                    .direction;
                let cos = n.dot(&d);
                if cos < 0.02 {
                    return Err(RectifyError::HorizonInView { camera: i + 1, u: cu, v: cv, cos });
                }
            }
        }
        let focal_px = cams.iter().map(|c| 0.5 * (c.intrinsics().fx + c.intrinsics().fy)).sum::<f64>() / N as f64;
        // Where each image's centre lands with cx' = cy' = 0.
        let centre_of = |i: usize| -> Result<Vector2<f64>, RectifyError> {
            let c = cams[i];
            let centre = Point2::new(0.5 * (c.width() as f64 - 1.0), 0.5 * (c.height() as f64 - 1.0));
            let d = c
                .unproject(centre)
                .ok_or(RectifyError::NotUndistortable { camera: i + 1, u: centre.x, v: centre.y })?
                .direction;
            let q = ms[i] * d;
            Ok(Vector2::new(focal_px * q.x / q.z, focal_px * q.y / q.z))
        };
        let target = Vector2::new(0.5 * (width as f64 - 1.0), 0.5 * (height as f64 - 1.0));
        let mut pp = vec![Vector2::zeros(); N];
        let centres: Vec<Vector2<f64>> = (0..N).map(centre_of).collect::<Result<_, _>>()?;
        let mean_centre = centres.iter().fold(Vector2::zeros(), |a, c| a + c) / N as f64;
        if choice == ReferenceChoice::AyacheHansen {
            // Rows of 1 and 2 shared, columns of 1 and 3 shared, column c of image 2 is row c
            // of image 3 (cx'_2 = cy'_3).
            let cx13 = target.x - 0.5 * (centres[0].x + centres[2].x);
            let cy12 = target.y - 0.5 * (centres[0].y + centres[1].y);
            let s = 0.5 * ((target.x - centres[1].x) + (target.y - centres[2].y));
            pp[0] = Vector2::new(cx13, cy12);
            pp[1] = Vector2::new(s, cy12);
            pp[2] = Vector2::new(cx13, s);
        } else if centre_each {
            // Rows shared (one cy'), each image's centre at the frame's centre along them.
            for (p, c) in pp.iter_mut().zip(&centres) {
                *p = Vector2::new(target.x - c.x, target.y - mean_centre.y);
            }
        } else {
            // One principal point for all images, centring them on average: the rectified
            // cameras then differ only by their centres and disparities are exactly
            // focal * baseline / depth.
            pp.fill(target - mean_centre);
        }
        let views = (0..N)
            .map(|i| {
                let c = cams[i];
                let k_rect = Matrix3::new(focal_px, 0.0, pp[i].x, 0.0, focal_px, pp[i].y, 0.0, 0.0, 1.0);
                let h = k_rect * ms[i] * c.rotation_world_from_camera() * c.intrinsics().inverse_matrix();
                // H is a product of invertible matrices.
                let h_inv = h.try_inverse().unwrap_or_else(Matrix3::zeros);
                View { original: c.clone(), m: ms[i], k_rect, h, h_inv }
            })
            .collect();
        let p1 = cams[0].centre_world();
        let baseline_12 = u.dot(&(cams[1].centre_world() - p1));
        let baseline_13 = (N == 3).then(|| {
            let vs = ms[0].row(1).transpose();
            -vs.dot(&(cams[2].centre_world() - p1))
        });
        Ok(Self { choice, width, height, focal_px, u, v, n, baseline_12, baseline_13, views })
    }

    /// Number of images (2 or 3).
    pub fn len(&self) -> usize {
        self.views.len()
    }

    /// Always false (a rig has two or three images).
    pub fn is_empty(&self) -> bool {
        self.views.is_empty()
    }

    /// The reference choice.
    pub fn choice(&self) -> ReferenceChoice {
        self.choice
    }

    /// Rectified image width.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Rectified image height.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// Focal length of the rectified images, pixels.
    pub fn focal_px(&self) -> f64 {
        self.focal_px
    }

    /// The plane's normal (world frame).
    pub fn normal(&self) -> Vector3<f64> {
        self.n
    }

    /// Signed baseline 1-2, metres (see the module documentation).
    pub fn baseline_12(&self) -> f64 {
        self.baseline_12
    }

    /// Signed baseline 1-3, metres, for a trinocular rig.
    pub fn baseline_13(&self) -> Option<f64> {
        self.baseline_13
    }

    /// Offset of the 1-2 disparities, pixels: `cx'_2 - cx'_1`, zero unless the images are
    /// centred on each ([`Rectification::binocular_centred_on_each`]).
    pub fn disparity_offset_12(&self) -> f64 {
        self.views.get(1).map_or(0.0, |v| v.k_rect[(0, 2)] - self.views[0].k_rect[(0, 2)])
    }

    /// Depth `Z` in the rectified frame from a 1-2 disparity `a1 - a2` (pixels), the
    /// offset [`Rectification::disparity_offset_12`] included.
    pub fn depth_from_disparity_12(&self, disparity: f64) -> f64 {
        self.focal_px * self.baseline_12 / (disparity + self.disparity_offset_12())
    }

    /// Depth `Z` in the rectified frame from a 1-3 disparity `b3 - b1` (pixels).
    pub fn depth_from_disparity_13(&self, disparity: f64) -> Option<f64> {
        self.baseline_13.map(|b| self.focal_px * b / disparity)
    }

    fn view(&self, camera: usize) -> Result<&View, RectifyError> {
        camera
            .checked_sub(1)
            .and_then(|i| self.views.get(i))
            .ok_or(RectifyError::NoSuchImage { camera, count: self.views.len() })
    }

    /// The original camera `camera` (1-based).
    pub fn original(&self, camera: usize) -> Result<&Camera, RectifyError> {
        Ok(&self.view(camera)?.original)
    }

    /// Homography from an undistorted original pixel of `camera` (1-based) to its rectified
    /// pixel.
    pub fn homography(&self, camera: usize) -> Result<Matrix3<f64>, RectifyError> {
        Ok(self.view(camera)?.h)
    }

    /// Rectified pixel of a raw pixel of image `camera` (1-based), lens distortion removed.
    pub fn rectify_pixel(&self, camera: usize, pixel: Point2<f64>) -> Result<Point2<f64>, RectifyError> {
        let view = self.view(camera)?;
        let p = view.original.undistort_pixel(pixel).ok_or(RectifyError::NotUndistortable {
            camera,
            u: pixel.x,
            v: pixel.y,
        })?;
        let q = view.h * p.to_homogeneous();
        if q.z <= 0.0 {
            return Err(RectifyError::HorizonInView { camera, u: pixel.x, v: pixel.y, cos: q.z });
        }
        Ok(Point2::new(q.x / q.z, q.y / q.z))
    }

    /// Raw pixel (with lens distortion) of a rectified pixel of image `camera`; `None` when
    /// the rectified pixel sees nothing of the camera's image plane.
    pub fn source_pixel(&self, camera: usize, rectified: Point2<f64>) -> Result<Option<Point2<f64>>, RectifyError> {
        let view = self.view(camera)?;
        Ok(source_of(view, rectified.x, rectified.y))
    }

    /// Rectified pixel of a world point in image `camera`.
    pub fn project(&self, camera: usize, world: &Point3<f64>) -> Result<Point2<f64>, RectifyError> {
        let view = self.view(camera)?;
        let d = world - view.original.centre_world();
        let depth = self.n.dot(&d);
        if depth <= 0.0 || view.original.camera_from_world_point(world).z <= 0.0 {
            return Err(RectifyError::BehindCamera { camera, x: world.x, y: world.y, z: world.z, depth });
        }
        let q = view.k_rect * view.m * d;
        Ok(Point2::new(q.x / q.z, q.y / q.z))
    }

    /// The rectified camera of image `camera`: it projects like [`Rectification::project`].
    /// Its intrinsics carry a skew term when `U` and `V` are not perpendicular; all rectified
    /// cameras of a rig share their rotation. Fails for a mirrored image.
    pub fn rectified_camera(&self, camera: usize) -> Result<Camera, RectifyError> {
        let view = self.view(camera)?;
        let a = view.k_rect * view.m;
        let (t, q) = rq3(&a).ok_or(RectifyError::Mirrored { camera })?;
        let t = t / t[(2, 2)];
        let intrinsics = Intrinsics { fx: t[(0, 0)], fy: t[(1, 1)], cx: t[(0, 2)], cy: t[(1, 2)], skew: t[(0, 1)] };
        let pose = pose_from_rotation_and_centre(&q.transpose(), &view.original.centre_world())?;
        Ok(Camera::new(self.width, self.height, intrinsics, pose, None)?)
    }

    /// The rectified geometry.
    pub fn geometry(&self) -> RectifiedGeometry {
        RectifiedGeometry {
            choice: self.choice,
            width: self.width,
            height: self.height,
            focal_px: self.focal_px,
            baseline_12_m: self.baseline_12,
            baseline_13_m: self.baseline_13,
            principal_points: self.views.iter().map(|v| [v.k_rect[(0, 2)], v.k_rect[(1, 2)]]).collect(),
            u: self.u.into(),
            v: self.v.into(),
            n: self.n.into(),
            angle_uv_deg: angle_deg(&self.u, &self.v),
        }
    }

    /// How far the rectifying homography of image `camera` departs from a similarity over
    /// the original image (lens distortion aside): mapped mid-lines for skew and aspect,
    /// the Jacobian determinant on a 17x17 grid (corners included) for the area scale.
    pub fn distortion(&self, camera: usize) -> Result<DistortionMeasure, RectifyError> {
        let view = self.view(camera)?;
        let (w, h) = (view.original.width() as f64, view.original.height() as f64);
        let map = |x: f64, y: f64| {
            let q = view.h * Vector3::new(x, y, 1.0);
            Vector2::new(q.x / q.z, q.y / q.z)
        };
        let (x0, x1, y0, y1) = (-0.5, w - 0.5, -0.5, h - 0.5);
        let (xm, ym) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
        let hl = map(x1, ym) - map(x0, ym);
        let vl = map(xm, y1) - map(xm, y0);
        let angle = hl.normalize().dot(&vl.normalize()).clamp(-1.0, 1.0).acos().to_degrees();
        let r = (hl.norm() / vl.norm()) / (w / h);
        let det_h = view.h.determinant();
        let mut scales = Vec::with_capacity(17 * 17);
        for j in 0..17 {
            for i in 0..17 {
                let x = x0 + (x1 - x0) * i as f64 / 16.0;
                let y = y0 + (y1 - y0) * j as f64 / 16.0;
                let wz = view.h.row(2).dot(&Vector3::new(x, y, 1.0).transpose());
                scales.push(det_h / (wz * wz * wz));
            }
        }
        let max = scales.iter().fold(f64::MIN, |a, &b| a.max(b.abs()));
        let min = scales.iter().fold(f64::MAX, |a, &b| a.min(b.abs()));
        let mean = scales.iter().sum::<f64>() / scales.len() as f64;
        Ok(DistortionMeasure {
            skew_deg: (90.0 - angle).abs(),
            aspect_change: r.max(1.0 / r),
            area_scale_ratio: max / min,
            mean_area_scale: mean.abs(),
            mirrored: det_h < 0.0 || hl.perp(&vl) < 0.0,
        })
    }
}

/// The distortion of each rectified image of a three-camera rig for both choices of
/// reference vectors (the comparison of `docs/rectification.md`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DistortionReport {
    /// The paper's shared reference vectors, images 1, 2, 3.
    pub shared: Vec<DistortionMeasure>,
    /// Ayache-Hansen (V3 = U2), images 1, 2, 3.
    pub ayache_hansen: Vec<DistortionMeasure>,
    /// Angle between C1C2 and C1C3, degrees.
    pub angle_uv_deg: f64,
}

impl DistortionReport {
    /// Rectifies the rig with both choices and measures every image
    /// ([`Rectification::distortion`]).
    pub fn of_rig(cameras: [&Camera; 3]) -> Result<Self, RectifyError> {
        let measure = |choice| -> Result<(Vec<DistortionMeasure>, f64), RectifyError> {
            let rect = Rectification::trinocular(cameras, choice)?;
            let d = (1..=3).map(|i| rect.distortion(i)).collect::<Result<_, _>>()?;
            Ok((d, rect.geometry().angle_uv_deg))
        };
        let (shared, angle_uv_deg) = measure(ReferenceChoice::Shared)?;
        let (ayache_hansen, _) = measure(ReferenceChoice::AyacheHansen)?;
        Ok(Self { shared, ayache_hansen, angle_uv_deg })
    }
}

/// Raw pixel (distorted) of a rectified pixel; `None` when behind.
#[inline]
fn source_of(view: &View, x: f64, y: f64) -> Option<Point2<f64>> {
    let p = view.h_inv * Vector3::new(x, y, 1.0);
    if p.z <= 0.0 {
        return None;
    }
    let und = Point2::new(p.x / p.z, p.y / p.z);
    match view.original.distortion() {
        None => Some(und),
        Some(d) => {
            let k = view.original.intrinsics();
            Some(k.pixel_from_normalized(d.distort(k.normalized_from_pixel(und))))
        }
    }
}

/// Fixed-point fraction of the bilinear weights: 1/128 pixel.
pub const WEIGHT_ONE: u32 = 128;

/// Rectified pixels between two exactly computed source positions along a row (a power of
/// two).
pub const KNOT_SPACING: usize = 8;
const _: () = assert!(KNOT_SPACING.is_power_of_two());

/// Fractional bits of the source coordinates held at the knots.
const FRAC_BITS: u32 = 16;

/// A knot whose rectified pixel sees nothing of the raw image plane.
const NO_SOURCE: [i32; 2] = [i32::MIN, i32::MIN];

/// The resampling map of one rectified image, computed once per rig.
///
/// Along every row, the exact source position (homography, then lens distortion) is held
/// every [`KNOT_SPACING`] pixels in fixed point (1/65536 pixel); pixels in between are
/// interpolated linearly (the map is smooth: the error is far below the 1/128-pixel
/// bilinear weights, see the tests), which keeps the map small enough for the resampling
/// to run at memory speed. A rectified pixel is valid when its source lies in
/// `[0, w - 1] x [0, h - 1]` of the raw image; the mask is computed with the map.
#[derive(Debug, Clone)]
pub struct RectifyMap {
    /// Rectified size.
    pub width: usize,
    /// Rectified size.
    pub height: usize,
    /// Source image size.
    pub source_width: usize,
    /// Source image size.
    pub source_height: usize,
    knots_per_row: usize,
    knots: Vec<[i32; 2]>,
    mask: Vec<u8>,
}

/// Interpolated source position of pixel `j` (0..KNOT_SPACING) of the span between two knots.
#[inline(always)]
fn lerp_fixed(k0: [i32; 2], k1: [i32; 2], j: usize) -> [i64; 2] {
    // KNOT_SPACING is a power of two: (8 k0 + (k1 - k0) j) >> 3, an arithmetic shift.
    const SHIFT: u32 = KNOT_SPACING.trailing_zeros();
    let j = j as i64;
    let at = |a: i32, b: i32| ((a as i64) * KNOT_SPACING as i64 + (b as i64 - a as i64) * j) >> SHIFT;
    [at(k0[0], k1[0]), at(k0[1], k1[1])]
}

/// Top-left index and weights (in 1/128) of a fixed-point source position, when the 2x2
/// block lies inside the `sw x sh` image.
#[inline(always)]
fn block(p: [i64; 2], sw: usize, sh: usize) -> Option<(usize, u32, u32)> {
    let one = 1i64 << FRAC_BITS;
    let (xmax, ymax) = ((sw as i64 - 1) * one, (sh as i64 - 1) * one);
    if p[0] < 0 || p[1] < 0 || p[0] > xmax || p[1] > ymax {
        return None;
    }
    let ix = ((p[0] >> FRAC_BITS) as usize).min(sw - 2);
    let iy = ((p[1] >> FRAC_BITS) as usize).min(sh - 2);
    let shift = FRAC_BITS - WEIGHT_ONE.trailing_zeros();
    let round = 1i64 << (shift - 1);
    let wx = ((p[0] - ((ix as i64) << FRAC_BITS) + round) >> shift) as u32;
    let wy = ((p[1] - ((iy as i64) << FRAC_BITS) + round) >> shift) as u32;
    Some((iy * sw + ix, wx, wy))
}

impl RectifyMap {
    /// Builds the map of image `camera` (1-based) of a rectified rig.
    pub fn new(rect: &Rectification, camera: usize) -> Result<Self, RectifyError> {
        let view = rect.view(camera)?;
        let (width, height) = (rect.width as usize, rect.height as usize);
        let (sw, sh) = (view.original.width() as usize, view.original.height() as usize);
        // Knots at x = 0, 8, 16, ... up to the first one at or past the last pixel.
        let knots_per_row = (width - 1).div_ceil(KNOT_SPACING) + 1;
        let mut knots = vec![NO_SOURCE; knots_per_row * height];
        let limit = 30_000.0; // |coordinate| in pixels representable with 16 fractional bits
        let scale = (1u32 << FRAC_BITS) as f64;
        knots.par_chunks_mut(knots_per_row).enumerate().for_each(|(y, row)| {
            if sw < 2 || sh < 2 {
                return; // no 2x2 block to sample
            }
            for (k, knot) in row.iter_mut().enumerate() {
                let x = (k * KNOT_SPACING) as f64;
                if let Some(s) = source_of(view, x, y as f64)
                    && s.x.abs() < limit
                    && s.y.abs() < limit
                {
                    *knot = [(s.x * scale).round() as i32, (s.y * scale).round() as i32];
                }
            }
        });
        let mut map =
            Self { width, height, source_width: sw, source_height: sh, knots_per_row, knots, mask: Vec::new() };
        let mut mask = vec![0u8; width * height];
        mask.par_chunks_mut(width).enumerate().for_each(|(y, row)| {
            map.for_each_in_row(y, |x, b| {
                if b.is_some() {
                    row[x] = 255;
                }
            })
        });
        map.mask = mask;
        Ok(map)
    }

    /// Calls `f(x, block)` for every pixel of rectified row `y`, in order.
    #[inline(always)]
    fn for_each_in_row(&self, y: usize, mut f: impl FnMut(usize, Option<(usize, u32, u32)>)) {
        let (sw, sh) = (self.source_width, self.source_height);
        let row = &self.knots[y * self.knots_per_row..(y + 1) * self.knots_per_row];
        for (k, pair) in row.windows(2).enumerate() {
            let x0 = k * KNOT_SPACING;
            let n = KNOT_SPACING.min(self.width - x0);
            if pair[0] == NO_SOURCE || pair[1] == NO_SOURCE {
                for j in 0..n {
                    f(x0 + j, None);
                }
                continue;
            }
            for j in 0..n {
                f(x0 + j, block(lerp_fixed(pair[0], pair[1], j), sw, sh));
            }
        }
    }

    /// The valid-pixel mask: 255 where the rectified pixel has a source, 0 elsewhere.
    pub fn mask(&self) -> &[u8] {
        &self.mask
    }

    /// Number of valid rectified pixels.
    pub fn valid_count(&self) -> usize {
        self.mask.iter().filter(|&&m| m != 0).count()
    }

    /// The source pixel (raw image, fixed point rounded to 1/128) that rectified pixel
    /// `(x, y)` samples, or `None` where it is invalid.
    pub fn source(&self, x: usize, y: usize) -> Option<Point2<f64>> {
        let mut found = None;
        if y < self.height && x < self.width {
            self.for_each_in_row(y, |xi, b| {
                if xi == x {
                    found = b;
                }
            });
        }
        found.map(|(i, wx, wy)| {
            let one = WEIGHT_ONE as f64;
            Point2::new(
                (i % self.source_width) as f64 + wx as f64 / one,
                (i / self.source_width) as f64 + wy as f64 / one,
            )
        })
    }

    fn check(&self, camera: usize, len: usize) -> Result<(), RectifyError> {
        if len != self.source_width * self.source_height {
            return Err(RectifyError::BufferSize {
                camera,
                width: self.source_width,
                height: self.source_height,
                found: len,
            });
        }
        Ok(())
    }

    fn check_out(&self, camera: usize, len: usize) -> Result<(), RectifyError> {
        if len != self.width * self.height {
            return Err(RectifyError::BufferSize { camera, width: self.width, height: self.height, found: len });
        }
        Ok(())
    }

    /// Resamples rows `y0..` of an 8-bit image into `out` (whole rows; invalid pixels 0).
    fn remap_rows_u8(&self, src: &[u8], y0: usize, out: &mut [u8]) {
        const ONE: u32 = WEIGHT_ONE;
        let (sw, sh) = (self.source_width, self.source_height);
        let sample = |i: usize, wx: u32, wy: u32| -> u8 {
            let (a, b) = (src[i] as u32, src[i + 1] as u32);
            let (c, d) = (src[i + sw] as u32, src[i + sw + 1] as u32);
            let top = a * (ONE - wx) + b * wx;
            let bottom = c * (ONE - wx) + d * wx;
            ((top * (ONE - wy) + bottom * wy + ONE * ONE / 2) / (ONE * ONE)) as u8
        };
        for (dy, orow) in out.chunks_mut(self.width).enumerate() {
            let y = y0 + dy;
            let row = &self.knots[y * self.knots_per_row..(y + 1) * self.knots_per_row];
            for (k, pair) in row.windows(2).enumerate() {
                let x0 = k * KNOT_SPACING;
                let n = KNOT_SPACING.min(self.width - x0);
                let span = &mut orow[x0..x0 + n];
                let (k0, k1) = (pair[0], pair[1]);
                if k0 == NO_SOURCE || k1 == NO_SOURCE {
                    span.fill(0);
                    continue;
                }
                // The valid region is a rectangle, hence convex: when both ends of the span
                // are inside, every interpolated position is (the common case).
                let ends_inside = block(lerp_fixed(k0, k1, 0), sw, sh).is_some()
                    && block(lerp_fixed(k0, k1, n - 1), sw, sh).is_some();
                if ends_inside {
                    for (j, o) in span.iter_mut().enumerate() {
                        let p = lerp_fixed(k0, k1, j);
                        let ix = ((p[0] >> FRAC_BITS) as usize).min(sw - 2);
                        let iy = ((p[1] >> FRAC_BITS) as usize).min(sh - 2);
                        let shift = FRAC_BITS - WEIGHT_ONE.trailing_zeros();
                        let round = 1i64 << (shift - 1);
                        let wx = ((p[0] - ((ix as i64) << FRAC_BITS) + round) >> shift) as u32;
                        let wy = ((p[1] - ((iy as i64) << FRAC_BITS) + round) >> shift) as u32;
                        *o = sample(iy * sw + ix, wx, wy);
                    }
                } else {
                    for (j, o) in span.iter_mut().enumerate() {
                        *o = match block(lerp_fixed(k0, k1, j), sw, sh) {
                            Some((i, wx, wy)) => sample(i, wx, wy),
                            None => 0,
                        };
                    }
                }
            }
        }
    }

    /// Resamples an 8-bit image (row-major, the raw image's size) into `out` (rectified
    /// size; 0 where [`RectifyMap::mask`] is 0).
    pub fn apply_u8(&self, src: &[u8], out: &mut [u8]) -> Result<(), RectifyError> {
        self.check(0, src.len())?;
        self.check_out(0, out.len())?;
        out.par_chunks_mut(ROWS_PER_JOB * self.width)
            .enumerate()
            .for_each(|(band, o)| self.remap_rows_u8(src, band * ROWS_PER_JOB, o));
        Ok(())
    }

    /// Resamples an 8-bit image, allocating the output.
    pub fn remap_u8(&self, src: &[u8]) -> Result<Vec<u8>, RectifyError> {
        let mut out = vec![0u8; self.width * self.height];
        self.apply_u8(src, &mut out)?;
        Ok(out)
    }

    /// Resamples an `f32` map; invalid pixels are NaN (and NaN sources propagate).
    pub fn remap_f32(&self, src: &[f32]) -> Result<Vec<f32>, RectifyError> {
        self.check(0, src.len())?;
        let sw = self.source_width;
        let mut out = vec![f32::NAN; self.width * self.height];
        out.par_chunks_mut(self.width).enumerate().for_each(|(y, row)| {
            self.for_each_in_row(y, |x, b| {
                if let Some((i, wx, wy)) = b {
                    let one = WEIGHT_ONE as f32;
                    let (fx, fy) = (wx as f32 / one, wy as f32 / one);
                    let top = src[i] * (1.0 - fx) + src[i + 1] * fx;
                    let bottom = src[i + sw] * (1.0 - fx) + src[i + sw + 1] * fx;
                    row[x] = top * (1.0 - fy) + bottom * fy;
                }
            })
        });
        Ok(out)
    }
}

/// Rows of one parallel resampling job.
const ROWS_PER_JOB: usize = 32;

/// The resampling maps of every image of a rig, computed once.
#[derive(Debug, Clone)]
pub struct RectifyMaps {
    /// One map per image, in camera order.
    pub maps: Vec<RectifyMap>,
}

impl RectifyMaps {
    /// Builds the maps of all images of a rectified rig.
    pub fn new(rect: &Rectification) -> Result<Self, RectifyError> {
        let maps = (1..=rect.len()).map(|i| RectifyMap::new(rect, i)).collect::<Result<_, _>>()?;
        Ok(Self { maps })
    }

    /// Resamples all images at once (in parallel over images and row bands) into
    /// caller-provided buffers of the rectified size; the masks are [`RectifyMap::mask`].
    pub fn apply_u8(&self, srcs: &[&[u8]], outs: &mut [Vec<u8>]) -> Result<(), RectifyError> {
        if srcs.len() != self.maps.len() || outs.len() != self.maps.len() {
            return Err(RectifyError::NoSuchImage { camera: srcs.len().max(outs.len()), count: self.maps.len() });
        }
        for (i, (map, src)) in self.maps.iter().zip(srcs).enumerate() {
            map.check(i + 1, src.len())?;
            map.check_out(i + 1, outs[i].len())?;
        }
        // One flat list of (image, band) jobs so both cores stay busy across images.
        let mut jobs = Vec::new();
        for (i, out) in outs.iter_mut().enumerate() {
            let rows = ROWS_PER_JOB * self.maps[i].width;
            for (band, o) in out.chunks_mut(rows).enumerate() {
                jobs.push((i, band * ROWS_PER_JOB, o));
            }
        }
        jobs.into_par_iter().for_each(|(i, y0, o)| self.maps[i].remap_rows_u8(srcs[i], y0, o));
        Ok(())
    }

    /// Resamples all images, allocating the outputs.
    pub fn remap_u8(&self, srcs: &[&[u8]]) -> Result<Vec<Vec<u8>>, RectifyError> {
        let mut outs: Vec<Vec<u8>> = self.maps.iter().map(|m| vec![0; m.width * m.height]).collect();
        self.apply_u8(srcs, &mut outs)?;
        Ok(outs)
    }
}

/// An L rig like the paper's mast (12.5 mm lenses, centres 40 cm apart): camera 2 to the right
/// of camera 1, camera 3 above it, all looking along +z of the rig frame (x right, y down),
/// `size x size` pixels with a focal length of `focal_px`. Used by tests, benchmarks and the
/// command line's examples.
pub fn l_rig(size: u32, focal_px: f64, baseline_m: f64) -> Result<[Camera; 3], CameraError> {
    let k = Intrinsics::new(focal_px, 0.5 * (size as f64 - 1.0), 0.5 * (size as f64 - 1.0));
    let make = |c: Vector3<f64>| {
        let pose = pose_from_rotation_and_centre(&Matrix3::identity(), &Point3::from(c))?;
        Camera::new(size, size, k, pose, None)
    };
    Ok([make(Vector3::zeros())?, make(Vector3::new(baseline_m, 0.0, 0.0))?, make(Vector3::new(0.0, -baseline_m, 0.0))?])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Distortion;
    use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// An L rig with every parameter perturbed: centres by up to 3 cm, orientations by up to
    /// 4 degrees, focal lengths by 3 %, principal points by 15 px, some lens distortion.
    fn random_l_rig(rng: &mut ChaCha8Rng) -> [Camera; 3] {
        let nominal = [Vector3::new(0.0, 0.0, 0.0), Vector3::new(0.4, 0.0, 0.0), Vector3::new(0.0, -0.4, 0.0)];
        let mast = Isometry3::from_parts(
            Translation3::new(rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0), rng.random_range(-1.0..1.0)),
            UnitQuaternion::from_scaled_axis(Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-3.0..3.0),
            )),
        );
        nominal.map(|c| {
            let jitter = Vector3::new(
                rng.random_range(-0.03..0.03),
                rng.random_range(-0.03..0.03),
                rng.random_range(-0.03..0.03),
            );
            let tilt = Rotation3::from_scaled_axis(Vector3::new(
                rng.random_range(-0.07..0.07),
                rng.random_range(-0.07..0.07),
                rng.random_range(-0.07..0.07),
            ));
            let local =
                Isometry3::from_parts(Translation3::from(c + jitter), UnitQuaternion::from_rotation_matrix(&tilt));
            let f = 781.0 * rng.random_range(0.97..1.03);
            let k = Intrinsics {
                fx: f,
                fy: f * rng.random_range(0.99..1.01),
                cx: 255.5 + rng.random_range(-15.0..15.0),
                cy: 255.5 + rng.random_range(-15.0..15.0),
                skew: 0.0,
            };
            let d = Distortion {
                k1: rng.random_range(-0.15..0.0),
                k2: rng.random_range(0.0..0.05),
                p1: rng.random_range(-1e-3..1e-3),
                p2: rng.random_range(-1e-3..1e-3),
                k3: 0.0,
            };
            Camera::new(512, 512, k, mast * local, Some(d)).unwrap()
        })
    }

    /// A world point seen by all three cameras, 1.5 to 20 m in front of camera 1.
    fn random_visible_point(rng: &mut ChaCha8Rng, cams: &[Camera; 3]) -> Point3<f64> {
        loop {
            let px = Point2::new(rng.random_range(0.0..511.0), rng.random_range(0.0..511.0));
            let x = cams[0].unproject_at_depth(px, rng.random_range(1.5..20.0)).unwrap();
            if cams.iter().all(|c| c.project(&x).is_some_and(|p| c.contains(p))) {
                return x;
            }
        }
    }

    #[test]
    fn shared_vectors_put_matches_on_rows_and_columns() {
        let mut rng = ChaCha8Rng::seed_from_u64(42);
        let mut worst = (0.0f64, 0.0f64);
        for _ in 0..50 {
            let cams = random_l_rig(&mut rng);
            let rect = Rectification::trinocular([&cams[0], &cams[1], &cams[2]], ReferenceChoice::Shared).unwrap();
            let rcams: Vec<Camera> = (1..=3).map(|i| rect.rectified_camera(i).unwrap()).collect();
            for _ in 0..40 {
                let x = random_visible_point(&mut rng, &cams);
                let q: Vec<Point2<f64>> =
                    (0..3).map(|i| rect.rectify_pixel(i + 1, cams[i].project(&x).unwrap()).unwrap()).collect();
                worst.0 = worst.0.max((q[0].y - q[1].y).abs());
                worst.1 = worst.1.max((q[0].x - q[2].x).abs());
                // The disparities give the depth along the normal.
                let z = rect.normal().dot(&(x - cams[0].centre_world()));
                let z12 = rect.depth_from_disparity_12(q[0].x - q[1].x);
                let z13 = rect.depth_from_disparity_13(q[2].y - q[0].y).unwrap();
                assert!((z12 - z).abs() < 1e-6 * z && (z13 - z).abs() < 1e-6 * z, "{z} {z12} {z13}");
                // The rectified cameras project the same.
                for i in 0..3 {
                    let p = rcams[i].project(&x).unwrap();
                    assert!((p - q[i]).norm() < 1e-6, "camera {i}: {p} vs {}", q[i]);
                    assert!((rect.project(i + 1, &x).unwrap() - q[i]).norm() < 1e-6);
                }
            }
            // All rectified cameras share their rotation.
            let r1 = rcams[0].rotation_world_from_camera();
            assert!((rcams[1].rotation_world_from_camera() - r1).norm() < 1e-12);
            assert!((rcams[2].rotation_world_from_camera() - r1).norm() < 1e-12);
        }
        println!("worst |row1 - row2| = {:.2e} px, worst |col1 - col3| = {:.2e} px", worst.0, worst.1);
        assert!(worst.0 < 0.01 && worst.1 < 0.01, "{worst:?}");
    }

    #[test]
    fn ayache_hansen_matches_columns_of_2_to_rows_of_3() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..20 {
            let cams = random_l_rig(&mut rng);
            let rect =
                Rectification::trinocular([&cams[0], &cams[1], &cams[2]], ReferenceChoice::AyacheHansen).unwrap();
            for _ in 0..20 {
                let x = random_visible_point(&mut rng, &cams);
                let q: Vec<Point2<f64>> =
                    (0..3).map(|i| rect.rectify_pixel(i + 1, cams[i].project(&x).unwrap()).unwrap()).collect();
                assert!((q[0].y - q[1].y).abs() < 0.01);
                assert!((q[0].x - q[2].x).abs() < 0.01);
                assert!((q[1].x - q[2].y).abs() < 0.01, "col2 {} row3 {}", q[1].x, q[2].y);
            }
        }
    }

    #[test]
    fn binocular_rows_agree() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..20 {
            let cams = random_l_rig(&mut rng);
            let rect = Rectification::binocular(&cams[0], &cams[1]).unwrap();
            let rc2 = rect.rectified_camera(2).unwrap();
            assert!(rc2.intrinsics().skew.abs() < 1e-9, "binocular U and V are orthogonal");
            for _ in 0..20 {
                let x = random_visible_point(&mut rng, &cams);
                let a = rect.rectify_pixel(1, cams[0].project(&x).unwrap()).unwrap();
                let b = rect.rectify_pixel(2, cams[1].project(&x).unwrap()).unwrap();
                assert!((a.y - b.y).abs() < 0.01);
                assert!(a.x > b.x, "camera 2 is to the right: positive disparity");
            }
        }
    }

    /// Two views of a target 12 km below, 1 deg south and 19 deg north of nadir (the
    /// orbiter's geometry): centred on average, both images would leave the frame (the
    /// target's disparity is about f B / Z = 8300 px); centred on each, the target is at
    /// the centre of both, rows agree and the offset gives the depth back.
    #[test]
    fn converging_views_centred_on_each_keep_the_target_in_frame() {
        let f = 24_000.0;
        let k = Intrinsics::new(f, 511.5, 511.5);
        let target = Point3::new(0.0, 0.0, 0.0);
        let cam = |deg: f64| {
            let a = f64::to_radians(deg);
            let c = target + Vector3::new(0.0, a.sin(), a.cos()) * 12_000.0;
            let z = (target - c).normalize();
            let x = Vector3::x();
            let r = Matrix3::from_columns(&[x, z.cross(&x), z]);
            Camera::new(1024, 1024, k, pose_from_rotation_and_centre(&r, &c).unwrap(), None).unwrap()
        };
        let (c1, c2) = (cam(-1.0), cam(19.0));
        let mean = Rectification::binocular(&c1, &c2).unwrap();
        let each = Rectification::binocular_centred_on_each(&c1, &c2).unwrap();
        assert_eq!(mean.disparity_offset_12(), 0.0);
        let (m1, e1, e2) =
            (mean.project(1, &target).unwrap(), each.project(1, &target).unwrap(), each.project(2, &target).unwrap());
        assert!(m1.x.abs() > 3000.0, "centred on average, the target is off the frame: {m1}");
        for p in [e1, e2] {
            assert!((p.x - 511.5).abs() < 1e-6 && (p.y - 511.5).abs() < 1e-6, "{p}");
        }
        for x in [Point3::new(100.0, -80.0, 30.0), Point3::new(-200.0, 150.0, -40.0)] {
            let (a, b) = (each.project(1, &x).unwrap(), each.project(2, &x).unwrap());
            assert!((a.y - b.y).abs() < 1e-6, "rows: {a} {b}");
            let z = each.normal().dot(&(x - c1.centre_world()));
            assert!((each.depth_from_disparity_12(a.x - b.x) - z).abs() < 1e-6 * z);
            // The rectified cameras project like the rectification.
            let q = each.rectified_camera(2).unwrap().project(&x).unwrap();
            assert!((q - b).norm() < 1e-6, "{q} {b}");
        }
    }

    #[test]
    fn shared_vectors_distort_no_more_than_ayache_hansen() {
        let cams = l_rig(512, 781.0, 0.4).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        // The ideal L rig and perturbed ones.
        let mut rigs = vec![cams];
        for _ in 0..10 {
            rigs.push(random_l_rig(&mut rng));
        }
        for cams in &rigs {
            let r = [&cams[0], &cams[1], &cams[2]];
            let shared = Rectification::trinocular(r, ReferenceChoice::Shared).unwrap();
            let ah = Rectification::trinocular(r, ReferenceChoice::AyacheHansen).unwrap();
            for i in 1..=3 {
                let s = shared.distortion(i).unwrap();
                let a = ah.distortion(i).unwrap();
                assert!(s.skew_deg <= a.skew_deg + 1e-9, "image {i}: {s:?} vs {a:?}");
                assert!(s.aspect_change <= a.aspect_change + 1e-9, "image {i}: {s:?} vs {a:?}");
                assert!(s.area_scale_ratio <= a.area_scale_ratio + 1e-9, "image {i}: {s:?} vs {a:?}");
                assert!(!s.mirrored);
                if i > 1 {
                    assert!(a.skew_deg > s.skew_deg + 10.0, "image {i}: {s:?} vs {a:?}");
                }
            }
        }
        let s2 = Rectification::trinocular([&rigs[0][0], &rigs[0][1], &rigs[0][2]], ReferenceChoice::Shared)
            .unwrap()
            .distortion(2)
            .unwrap();
        assert!(s2.skew_deg < 1e-9 && (s2.aspect_change - 1.0).abs() < 1e-9, "{s2:?}");
    }

    #[test]
    fn invalid_rigs_give_clear_errors() {
        let [c1, c2, c3] = l_rig(256, 400.0, 0.4).unwrap();
        let moved = |c: &Camera, p: Vector3<f64>| {
            c.with_pose(Isometry3::from_parts(Translation3::from(p), c.world_from_camera().rotation))
        };
        // Collinear centres.
        let c3_line = moved(&c3, Vector3::new(0.8, 0.0, 0.0));
        let e = Rectification::trinocular([&c1, &c2, &c3_line], ReferenceChoice::Shared).unwrap_err();
        assert!(matches!(e, RectifyError::CollinearCentres { .. }), "{e}");
        assert!(e.to_string().contains("collinear"));
        let c3_near = moved(&c3, Vector3::new(0.8, 0.001, 0.0));
        assert!(Rectification::trinocular([&c1, &c2, &c3_near], ReferenceChoice::Shared).is_err());
        // Coincident centres.
        let e = Rectification::binocular(&c1, &c1.clone()).unwrap_err();
        assert!(matches!(e, RectifyError::CoincidentCentres { .. }), "{e}");
        // A camera looking along the plane of the centres.
        let side = c2.with_pose(Isometry3::from_parts(
            c2.world_from_camera().translation,
            UnitQuaternion::from_scaled_axis(Vector3::new(0.0, std::f64::consts::FRAC_PI_2, 0.0)),
        ));
        let e = Rectification::trinocular([&c1, &side, &c3], ReferenceChoice::Shared).unwrap_err();
        assert!(matches!(e, RectifyError::HorizonInView { camera: 2, .. }), "{e}");
        // A point behind a camera.
        let rect = Rectification::trinocular([&c1, &c2, &c3], ReferenceChoice::Shared).unwrap();
        let e = rect.project(1, &Point3::new(0.0, 0.0, -3.0)).unwrap_err();
        assert!(matches!(e, RectifyError::BehindCamera { camera: 1, .. }), "{e}");
        assert!(e.to_string().contains("behind camera 1"));
        assert!(matches!(rect.distortion(4), Err(RectifyError::NoSuchImage { .. })));
    }

    #[test]
    fn maps_resample_bilinearly_with_a_valid_mask() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let cams = random_l_rig(&mut rng);
        let rect = Rectification::trinocular([&cams[0], &cams[1], &cams[2]], ReferenceChoice::Shared).unwrap();
        let maps = RectifyMaps::new(&rect).unwrap();
        // A smooth image: bilinear resampling of it is close to the function at the source.
        let f = |x: f64, y: f64| 127.5 + 100.0 * (x / 37.0).sin() * (y / 53.0).cos();
        let src: Vec<u8> = (0..512 * 512).map(|i| f((i % 512) as f64, (i / 512) as f64).round() as u8).collect();
        let srcf: Vec<f32> = (0..512 * 512).map(|i| f((i % 512) as f64, (i / 512) as f64) as f32).collect();
        let out = maps.remap_u8(&[&src, &src, &src]).unwrap();
        let mut worst_source = 0.0f64;
        for (i, img) in out.iter().enumerate() {
            let map = &maps.maps[i];
            let mask = map.mask();
            let outf = map.remap_f32(&srcf).unwrap();
            let mut valid = 0;
            for y in (0..512).step_by(3) {
                for x in 0..512 {
                    let exact = rect.source_pixel(i + 1, Point2::new(x as f64, y as f64)).unwrap();
                    let inside = exact.is_some_and(|s| s.x >= 0.0 && s.y >= 0.0 && s.x <= 511.0 && s.y <= 511.0);
                    let k = y * 512 + x;
                    // Pixels right at the border may round either way.
                    let near_edge = exact.is_some_and(|s| s.x.min(s.y) < 0.01 || s.x.max(s.y) > 510.99);
                    if !near_edge {
                        assert_eq!(mask[k] == 255, inside, "image {} pixel ({x}, {y}) source {exact:?}", i + 1);
                    }
                    if mask[k] == 255 {
                        valid += 1;
                        let s = exact.unwrap();
                        let sampled = map.source(x, y).unwrap();
                        worst_source = worst_source.max((sampled - s).norm());
                        let want = f(s.x, s.y);
                        assert!((img[k] as f64 - want).abs() <= 2.0, "{} vs {want}", img[k]);
                        assert!((outf[k] as f64 - want).abs() <= 0.6, "{} vs {want}", outf[k]);
                    } else {
                        assert_eq!(img[k], 0);
                        assert!(outf[k].is_nan());
                    }
                }
            }
            assert!(valid > 50_000, "image {}: {valid} valid samples", i + 1);
        }
        // Interpolating between knots and rounding to 1/128 px stays within 1/128 px.
        println!("worst sampled-vs-exact source position: {worst_source:.5} px");
        assert!(worst_source < 1.0 / 128.0, "{worst_source}");
        // Wrong buffer sizes are named.
        let e = maps.maps[0].remap_u8(&src[..100]).unwrap_err();
        assert!(e.to_string().contains("buffer of 100"), "{e}");
    }

    #[test]
    fn blocks_stay_inside_the_image() {
        let one = 1i64 << FRAC_BITS;
        assert_eq!(block([511 * one, 511 * one], 512, 512), Some((510 * 512 + 510, 128, 128)));
        assert_eq!(block([0, 0], 512, 512), Some((0, 0, 0)));
        assert_eq!(block([5 * one / 2, 5 * one / 4], 512, 512), Some((512 + 2, 64, 32)));
        assert_eq!(block([-1, 3 * one], 512, 512), None);
        assert_eq!(block([3 * one, 511 * one + 1], 512, 512), None);
    }
}
