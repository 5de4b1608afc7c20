//! Pinhole cameras with optional radial-tangential lens distortion.
//!
//! # Conventions
//! - Camera axes: x right, y down, z forward (the optical axis).
//! - Pose: `world_from_camera` maps camera coordinates to world coordinates. Its rotation
//!   `R` has the camera axes as columns (in the world) and its translation `t` is the optical
//!   centre, so a world point `X` has camera coordinates `R^T (X - t)`.
//! - Pixels: `(u, v)` with `u` along the row (right) and `v` down the columns; the centre of
//!   the top-left pixel is `(0, 0)`, so the image covers `[-0.5, width - 0.5] x
//!   [-0.5, height - 0.5]`.
//! - Intrinsics: `K = [[fx, skew, cx], [0, fy, cy], [0, 0, 1]]` in pixels.
//! - Distortion (Brown-Conrady, the OpenCV order `k1 k2 p1 p2 k3`) acts on normalised
//!   coordinates `(x, y) = (X_c / Z_c, Y_c / Z_c)` before `K`.
//!
//! # Rays for every pixel
//! For an undistorted camera the world ray through a pixel is affine in the pixel:
//! [`Camera::ray_direction_world`] is one 3x3 matrix-vector product, and
//! [`Camera::pixel_rays`] returns a [`PixelRays`] whose `direction(u, v) = d00 + u du + v dv`
//! lets a ray-caster step along a row with one vector addition per pixel. For a distorted
//! camera use [`Camera::ray_directions_world`], which undistorts every pixel once and returns
//! the whole table.
//!
//! ```
//! use vap_geometry::camera::{Camera, Intrinsics, look_at};
//! use vap_geometry::nalgebra::{Point3, Vector3};
//! // A camera 1.5 m above flat ground (z up), looking 10 m ahead and down.
//! let pose = look_at(&Point3::new(0.0, 0.0, 1.5), &Point3::new(10.0, 0.0, 0.0), &Vector3::new(0.0, 0.0, -1.0))?;
//! let cam = Camera::new(64, 48, Intrinsics::new(50.0, 31.5, 23.5), pose, None)?;
//! let rays = cam.pixel_rays();
//! for v in 0..48 {
//!     let mut d = rays.direction(0.0, v as f64);
//!     for u in 0..64 {
//!         // Hit the ground z = 0 (a terrain ray-caster would march a DEM instead).
//!         if d.z < 0.0 {
//!             let hit = rays.origin + d * (-rays.origin.z / d.z);
//!             assert!(hit.z.abs() < 1e-9);
//!             let back = cam.project(&hit).unwrap();
//!             assert!((back.x - u as f64).abs() < 1e-6 && (back.y - v as f64).abs() < 1e-6);
//!         }
//!         d += rays.du; // the next pixel along the row
//!     }
//! }
//! # Ok::<(), vap_geometry::CameraError>(())
//! ```
//!
//! # File format (JSON)
//! ```json
//! {"width": 512, "height": 512,
//!  "K": [[fx, s, cx], [0, fy, cy], [0, 0, 1]],
//!  "world_from_camera": {"rotation": [[r00, r01, r02], [r10, r11, r12], [r20, r21, r22]],
//!                        "translation": [x, y, z]},
//!  "distortion": [k1, k2, p1, p2, k3]}
//! ```
//! `distortion` is optional. See [`Camera::from_json_str`] and [`Camera::to_json_string`].

use std::path::Path;

use nalgebra::{
    Isometry3, Matrix3, Matrix3x4, Point2, Point3, Rotation3, Translation3, UnitQuaternion, Vector2, Vector3,
};
use serde::{Deserialize, Serialize};

/// Largest deviation of `R^T R` from the identity accepted in a camera file.
pub const ROTATION_TOLERANCE: f64 = 1e-6;

/// Errors from building, reading or writing cameras.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    /// A camera file could not be read or written.
    #[error("camera file {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A camera file is not valid JSON of the expected shape.
    #[error(
        "camera file {path}: not a camera (expected {{\"width\", \"height\", \"K\", \"world_from_camera\": {{\"rotation\", \"translation\"}}, \"distortion\"?}}): {source}"
    )]
    Json {
        /// The file (or `<string>`).
        path: String,
        /// The parse error (with line and column).
        source: serde_json::Error,
    },
    /// A field has a value no camera can have.
    #[error("invalid camera: {field}: {reason}")]
    Invalid {
        /// The offending field, as named in the file format.
        field: &'static str,
        /// What is wrong with it.
        reason: String,
    },
}

fn invalid(field: &'static str, reason: impl Into<String>) -> CameraError {
    CameraError::Invalid { field, reason: reason.into() }
}

/// Pinhole intrinsics, in pixels: `K = [[fx, skew, cx], [0, fy, cy], [0, 0, 1]]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    /// Focal length along x, in pixels.
    pub fx: f64,
    /// Focal length along y, in pixels.
    pub fy: f64,
    /// Principal point, x.
    pub cx: f64,
    /// Principal point, y.
    pub cy: f64,
    /// Skew term `K[0][1]`.
    pub skew: f64,
}

impl Intrinsics {
    /// Square pixels, no skew.
    pub fn new(f: f64, cx: f64, cy: f64) -> Self {
        Self { fx: f, fy: f, cx, cy, skew: 0.0 }
    }

    /// The matrix `K`.
    pub fn matrix(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, self.skew, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// `K^-1` (closed form for the upper-triangular `K`).
    pub fn inverse_matrix(&self) -> Matrix3<f64> {
        let (fx, fy, s, cx, cy) = (self.fx, self.fy, self.skew, self.cx, self.cy);
        Matrix3::new(1.0 / fx, -s / (fx * fy), (s * cy - cx * fy) / (fx * fy), 0.0, 1.0 / fy, -cy / fy, 0.0, 0.0, 1.0)
    }

    /// Reads `K` from a matrix, checking its shape (upper triangular, `K[2][2] = 1`,
    /// positive focal lengths).
    pub fn from_matrix(k: &Matrix3<f64>) -> Result<Self, CameraError> {
        if k.iter().any(|v| !v.is_finite()) {
            return Err(invalid("K", "has a non-finite entry"));
        }
        if k[(1, 0)] != 0.0 || k[(2, 0)] != 0.0 || k[(2, 1)] != 0.0 {
            return Err(invalid(
                "K",
                format!(
                    "must be upper triangular [[fx, s, cx], [0, fy, cy], [0, 0, 1]], found lower entries {}, {}, {}",
                    k[(1, 0)],
                    k[(2, 0)],
                    k[(2, 1)]
                ),
            ));
        }
        if k[(2, 2)] != 1.0 {
            return Err(invalid("K", format!("K[2][2] must be 1, found {}", k[(2, 2)])));
        }
        if k[(0, 0)] <= 0.0 || k[(1, 1)] <= 0.0 {
            return Err(invalid(
                "K",
                format!("focal lengths must be positive, found fx = {}, fy = {}", k[(0, 0)], k[(1, 1)]),
            ));
        }
        Ok(Self { fx: k[(0, 0)], fy: k[(1, 1)], cx: k[(0, 2)], cy: k[(1, 2)], skew: k[(0, 1)] })
    }

    /// Pixel of normalised image coordinates `(x, y)`.
    #[inline]
    pub fn pixel_from_normalized(&self, n: Vector2<f64>) -> Point2<f64> {
        Point2::new(self.fx * n.x + self.skew * n.y + self.cx, self.fy * n.y + self.cy)
    }

    /// Normalised image coordinates of a pixel.
    #[inline]
    pub fn normalized_from_pixel(&self, p: Point2<f64>) -> Vector2<f64> {
        let y = (p.y - self.cy) / self.fy;
        let x = (p.x - self.cx - self.skew * y) / self.fx;
        Vector2::new(x, y)
    }
}

/// Radial-tangential (Brown-Conrady) lens distortion on normalised coordinates, in the
/// OpenCV order `k1 k2 p1 p2 k3`:
/// `x_d = x (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2)`,
/// `y_d = y (1 + k1 r^2 + k2 r^4 + k3 r^6) + p1 (r^2 + 2 y^2) + 2 p2 x y`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Distortion {
    /// Radial, r^2.
    pub k1: f64,
    /// Radial, r^4.
    pub k2: f64,
    /// Tangential 1.
    pub p1: f64,
    /// Tangential 2.
    pub p2: f64,
    /// Radial, r^6.
    pub k3: f64,
}

impl Distortion {
    /// From the file order `[k1, k2, p1, p2, k3]`.
    pub fn from_array(d: [f64; 5]) -> Self {
        Self { k1: d[0], k2: d[1], p1: d[2], p2: d[3], k3: d[4] }
    }

    /// In the file order `[k1, k2, p1, p2, k3]`.
    pub fn to_array(&self) -> [f64; 5] {
        [self.k1, self.k2, self.p1, self.p2, self.k3]
    }

    /// True when every coefficient is zero.
    pub fn is_zero(&self) -> bool {
        self.to_array().iter().all(|&c| c == 0.0)
    }

    /// Distorts normalised coordinates.
    #[inline]
    pub fn distort(&self, n: Vector2<f64>) -> Vector2<f64> {
        let (x, y) = (n.x, n.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        Vector2::new(
            x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x),
            y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y,
        )
    }

    /// Distorted coordinates and the 2x2 Jacobian `d distorted / d undistorted`.
    #[inline]
    pub fn distort_with_jacobian(&self, n: Vector2<f64>) -> (Vector2<f64>, nalgebra::Matrix2<f64>) {
        let (x, y) = (n.x, n.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        let dr = self.k1 + r2 * (2.0 * self.k2 + 3.0 * self.k3 * r2);
        let d = Vector2::new(
            x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x),
            y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y,
        );
        let cross = 2.0 * x * y * dr + 2.0 * self.p1 * x + 2.0 * self.p2 * y;
        let j = nalgebra::Matrix2::new(
            radial + 2.0 * x * x * dr + 2.0 * self.p1 * y + 6.0 * self.p2 * x,
            cross,
            cross,
            radial + 2.0 * y * y * dr + 6.0 * self.p1 * y + 2.0 * self.p2 * x,
        );
        (d, j)
    }

    /// Inverts [`Distortion::distort`] by Newton's method, starting from the distorted
    /// point. Returns `None` when it does not converge to 1e-12 (far outside the image,
    /// where a polynomial model folds back on itself).
    pub fn undistort(&self, distorted: Vector2<f64>) -> Option<Vector2<f64>> {
        let mut n = distorted;
        for _ in 0..30 {
            let (d, j) = self.distort_with_jacobian(n);
            let residual = d - distorted;
            if residual.norm_squared() < 1e-24 {
                return Some(n);
            }
            let step = j.try_inverse()? * residual;
            n -= step;
            if !n.x.is_finite() || !n.y.is_finite() {
                return None;
            }
        }
        let residual = self.distort(n) - distorted;
        (residual.norm() < 1e-10).then_some(n)
    }
}

/// A ray in the world frame: points `origin + lambda * direction`, `lambda >= 0`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ray {
    /// The optical centre.
    pub origin: Point3<f64>,
    /// Unit direction.
    pub direction: Vector3<f64>,
}

impl Ray {
    /// The point at distance `lambda` along the ray.
    pub fn at(&self, lambda: f64) -> Point3<f64> {
        self.origin + self.direction * lambda
    }
}

/// World rays of every pixel of an undistorted camera, affine in the pixel:
/// `direction(u, v) = d00 + u * du + v * dv`. Directions are not normalised: they are
/// scaled so that their component along the optical axis is 1, i.e. the point at
/// `origin + lambda * direction(u, v)` has depth `lambda` in the camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PixelRays {
    /// The optical centre, in the world.
    pub origin: Point3<f64>,
    /// Direction of pixel `(0, 0)`.
    pub d00: Vector3<f64>,
    /// Change of direction for one pixel to the right.
    pub du: Vector3<f64>,
    /// Change of direction for one pixel down.
    pub dv: Vector3<f64>,
}

impl PixelRays {
    /// Direction (depth-scaled) of pixel `(u, v)`.
    #[inline]
    pub fn direction(&self, u: f64, v: f64) -> Vector3<f64> {
        self.d00 + self.du * u + self.dv * v
    }
}

/// A pinhole camera: image size, intrinsics, pose and optional lens distortion.
///
/// The pose is `world_from_camera` (see the module documentation for conventions).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "CameraFile", into = "CameraFile")]
pub struct Camera {
    width: u32,
    height: u32,
    intrinsics: Intrinsics,
    world_from_camera: Isometry3<f64>,
    distortion: Option<Distortion>,
    /// `R K^-1`: world direction (depth-scaled) of a homogeneous undistorted pixel.
    world_dir_from_pixel: Matrix3<f64>,
    /// `K R^T`: pixel (homogeneous) of a world direction.
    pixel_from_world_dir: Matrix3<f64>,
}

impl Camera {
    /// A camera. Fails when the size is zero, a focal length is not positive or a value
    /// is not finite.
    pub fn new(
        width: u32,
        height: u32,
        intrinsics: Intrinsics,
        world_from_camera: Isometry3<f64>,
        distortion: Option<Distortion>,
    ) -> Result<Self, CameraError> {
        if width == 0 || height == 0 {
            return Err(invalid("width/height", format!("image size must be positive, found {width}x{height}")));
        }
        let Intrinsics { fx, fy, cx, cy, skew } = intrinsics;
        if ![fx, fy, cx, cy, skew].iter().all(|v| v.is_finite()) {
            return Err(invalid("K", "has a non-finite entry"));
        }
        if fx <= 0.0 || fy <= 0.0 {
            return Err(invalid("K", format!("focal lengths must be positive, found fx = {fx}, fy = {fy}")));
        }
        let t = world_from_camera.translation.vector;
        if !t.iter().all(|v| v.is_finite()) || !world_from_camera.rotation.coords.iter().all(|v| v.is_finite()) {
            return Err(invalid("world_from_camera", "has a non-finite entry"));
        }
        if let Some(d) = distortion
            && !d.to_array().iter().all(|v| v.is_finite())
        {
            return Err(invalid("distortion", "has a non-finite coefficient"));
        }
        let distortion = distortion.filter(|d| !d.is_zero());
        let r = world_from_camera.rotation.to_rotation_matrix().into_inner();
        Ok(Self {
            width,
            height,
            intrinsics,
            world_from_camera,
            distortion,
            world_dir_from_pixel: r * intrinsics.inverse_matrix(),
            pixel_from_world_dir: intrinsics.matrix() * r.transpose(),
        })
    }

    /// Image width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Image height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// The intrinsics.
    pub fn intrinsics(&self) -> &Intrinsics {
        &self.intrinsics
    }

    /// The lens distortion, `None` for an ideal pinhole.
    pub fn distortion(&self) -> Option<&Distortion> {
        self.distortion.as_ref()
    }

    /// The pose: camera coordinates to world coordinates.
    pub fn world_from_camera(&self) -> &Isometry3<f64> {
        &self.world_from_camera
    }

    /// The inverse pose: world coordinates to camera coordinates.
    pub fn camera_from_world(&self) -> Isometry3<f64> {
        self.world_from_camera.inverse()
    }

    /// The optical centre in the world.
    pub fn centre_world(&self) -> Point3<f64> {
        Point3::from(self.world_from_camera.translation.vector)
    }

    /// `R`, the rotation world-from-camera (columns: camera axes in the world).
    pub fn rotation_world_from_camera(&self) -> Matrix3<f64> {
        self.world_from_camera.rotation.to_rotation_matrix().into_inner()
    }

    /// The same camera with another pose (e.g. moved by a rig transform).
    pub fn with_pose(&self, world_from_camera: Isometry3<f64>) -> Self {
        // The other fields were validated already; only the cached matrices change.
        let r = world_from_camera.rotation.to_rotation_matrix().into_inner();
        Self {
            world_from_camera,
            world_dir_from_pixel: r * self.intrinsics.inverse_matrix(),
            pixel_from_world_dir: self.intrinsics.matrix() * r.transpose(),
            ..self.clone()
        }
    }

    /// The same camera without lens distortion.
    pub fn without_distortion(&self) -> Self {
        Self { distortion: None, ..self.clone() }
    }

    /// The 3x4 projection matrix `P = K R^T [I | -t]` of the undistorted camera.
    pub fn projection_matrix(&self) -> Matrix3x4<f64> {
        let c = self.world_from_camera.translation.vector;
        let m = self.pixel_from_world_dir;
        let mut p = Matrix3x4::zeros();
        p.fixed_view_mut::<3, 3>(0, 0).copy_from(&m);
        p.set_column(3, &(-(m * c)));
        p
    }

    /// True when the pixel lies inside the image (see the pixel convention).
    pub fn contains(&self, pixel: Point2<f64>) -> bool {
        pixel.x >= -0.5 && pixel.y >= -0.5 && pixel.x <= self.width as f64 - 0.5 && pixel.y <= self.height as f64 - 0.5
    }

    /// Camera coordinates of a world point.
    #[inline]
    pub fn camera_from_world_point(&self, world: &Point3<f64>) -> Point3<f64> {
        self.world_from_camera.inverse_transform_point(world)
    }

    /// Pixel of a world point, with lens distortion applied; `None` when the point is on or
    /// behind the camera's focal plane (depth <= 0). The pixel may fall outside the image.
    pub fn project(&self, world: &Point3<f64>) -> Option<Point2<f64>> {
        let pc = self.camera_from_world_point(world);
        self.project_camera_point(&pc)
    }

    /// Pixel of a point given in camera coordinates; `None` when its depth is <= 0.
    #[inline]
    pub fn project_camera_point(&self, pc: &Point3<f64>) -> Option<Point2<f64>> {
        if pc.z <= 0.0 || !pc.z.is_finite() {
            return None;
        }
        let n = Vector2::new(pc.x / pc.z, pc.y / pc.z);
        let n = match &self.distortion {
            Some(d) => d.distort(n),
            None => n,
        };
        Some(self.intrinsics.pixel_from_normalized(n))
    }

    /// Normalised undistorted coordinates `(X_c / Z_c, Y_c / Z_c)` of a pixel; `None` when
    /// the distortion model cannot be inverted there.
    pub fn normalized_from_pixel(&self, pixel: Point2<f64>) -> Option<Vector2<f64>> {
        let n = self.intrinsics.normalized_from_pixel(pixel);
        match &self.distortion {
            Some(d) => d.undistort(n),
            None => Some(n),
        }
    }

    /// The undistorted pixel (the ideal pinhole's) of an observed pixel.
    pub fn undistort_pixel(&self, pixel: Point2<f64>) -> Option<Point2<f64>> {
        match &self.distortion {
            Some(_) => self.normalized_from_pixel(pixel).map(|n| self.intrinsics.pixel_from_normalized(n)),
            None => Some(pixel),
        }
    }

    /// The world ray through a pixel (lens distortion removed), with a unit direction;
    /// `None` where the distortion model cannot be inverted.
    pub fn unproject(&self, pixel: Point2<f64>) -> Option<Ray> {
        let n = self.normalized_from_pixel(pixel)?;
        let d = self.world_from_camera.rotation * Vector3::new(n.x, n.y, 1.0);
        Some(Ray { origin: self.centre_world(), direction: d.normalize() })
    }

    /// The world point at `depth` (along the optical axis) seen at a pixel.
    pub fn unproject_at_depth(&self, pixel: Point2<f64>, depth: f64) -> Option<Point3<f64>> {
        let n = self.normalized_from_pixel(pixel)?;
        Some(self.world_from_camera.transform_point(&Point3::new(n.x * depth, n.y * depth, depth)))
    }

    /// World direction of the ray through pixel `(u, v)` of the ideal pinhole, ignoring lens
    /// distortion (exact for undistorted cameras): `R K^-1 (u, v, 1)`, scaled so that its
    /// component along the optical axis is 1. One matrix-vector product.
    #[inline]
    pub fn ray_direction_world(&self, u: f64, v: f64) -> Vector3<f64> {
        self.world_dir_from_pixel * Vector3::new(u, v, 1.0)
    }

    /// The affine per-pixel ray table of the ideal pinhole (see [`PixelRays`]): for a
    /// ray-caster over the whole image, step `du` along a row and `dv` down a column.
    pub fn pixel_rays(&self) -> PixelRays {
        let m = self.world_dir_from_pixel;
        PixelRays {
            origin: self.centre_world(),
            d00: m.column(2).into_owned(),
            du: m.column(0).into_owned(),
            dv: m.column(1).into_owned(),
        }
    }

    /// Depth-scaled world ray directions of every pixel centre, row-major
    /// (`index = v * width + u`), with lens distortion removed. Computed once per camera;
    /// `None` for a pixel where the distortion model cannot be inverted.
    pub fn ray_directions_world(&self) -> Vec<Option<Vector3<f64>>> {
        let r = self.world_from_camera.rotation;
        let mut out = Vec::with_capacity(self.width as usize * self.height as usize);
        for v in 0..self.height {
            for u in 0..self.width {
                let p = Point2::new(u as f64, v as f64);
                out.push(self.normalized_from_pixel(p).map(|n| r * Vector3::new(n.x, n.y, 1.0)));
            }
        }
        out
    }

    /// Parses a camera from JSON text in the file format of the module documentation.
    pub fn from_json_str(text: &str) -> Result<Self, CameraError> {
        Self::parse(text, "<string>")
    }

    fn parse(text: &str, path: &str) -> Result<Self, CameraError> {
        let file: CameraFile =
            serde_json::from_str(text).map_err(|source| CameraError::Json { path: path.to_string(), source })?;
        Camera::try_from(file)
    }

    /// Writes the camera as pretty JSON in the file format.
    pub fn to_json_string(&self) -> String {
        // A CameraFile is plain numbers and arrays: serialising it cannot fail.
        serde_json::to_string_pretty(&CameraFile::from(self.clone()))
            .unwrap_or_else(|e| unreachable!("serialising a camera: {e}"))
    }

    /// Reads a camera file.
    pub fn read(path: impl AsRef<Path>) -> Result<Self, CameraError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path)
            .map_err(|source| CameraError::Io { path: path.display().to_string(), source })?;
        Self::parse(&text, &path.display().to_string()).map_err(|e| match e {
            CameraError::Invalid { field, reason } => {
                CameraError::Invalid { field, reason: format!("{reason} (in {})", path.display()) }
            }
            other => other,
        })
    }

    /// Writes a camera file.
    pub fn write(&self, path: impl AsRef<Path>) -> Result<(), CameraError> {
        let path = path.as_ref();
        let mut text = self.to_json_string();
        text.push('\n');
        std::fs::write(path, text).map_err(|source| CameraError::Io { path: path.display().to_string(), source })
    }
}

/// The on-disk shape of a camera file.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct CameraFile {
    width: u32,
    height: u32,
    #[serde(rename = "K")]
    k: [[f64; 3]; 3],
    world_from_camera: PoseFile,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    distortion: Option<[f64; 5]>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct PoseFile {
    rotation: [[f64; 3]; 3],
    translation: [f64; 3],
}

fn rows_to_matrix(rows: &[[f64; 3]; 3]) -> Matrix3<f64> {
    Matrix3::from_fn(|i, j| rows[i][j])
}

fn matrix_to_rows(m: &Matrix3<f64>) -> [[f64; 3]; 3] {
    std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]))
}

/// Checks that `r` is a rotation (orthonormal, determinant +1) within
/// [`ROTATION_TOLERANCE`] and returns it re-orthonormalised.
pub fn rotation_from_matrix(r: &Matrix3<f64>) -> Result<Rotation3<f64>, CameraError> {
    if r.iter().any(|v| !v.is_finite()) {
        return Err(invalid("world_from_camera.rotation", "has a non-finite entry"));
    }
    let deviation = (r.transpose() * r - Matrix3::identity()).abs().max();
    if deviation > ROTATION_TOLERANCE {
        return Err(invalid(
            "world_from_camera.rotation",
            format!("not orthonormal: |R^T R - I| = {deviation:.3e} (tolerance {ROTATION_TOLERANCE:.0e})"),
        ));
    }
    let det = r.determinant();
    if det < 0.0 {
        return Err(invalid(
            "world_from_camera.rotation",
            format!("determinant {det:.6} is negative: a reflection, not a rotation"),
        ));
    }
    Ok(Rotation3::from_matrix_eps(r, 1e-15, 100, Rotation3::identity()))
}

impl TryFrom<CameraFile> for Camera {
    type Error = CameraError;

    fn try_from(f: CameraFile) -> Result<Self, CameraError> {
        let intrinsics = Intrinsics::from_matrix(&rows_to_matrix(&f.k))?;
        let rotation = rotation_from_matrix(&rows_to_matrix(&f.world_from_camera.rotation))?;
        let t = f.world_from_camera.translation;
        if !t.iter().all(|v| v.is_finite()) {
            return Err(invalid("world_from_camera.translation", "has a non-finite entry"));
        }
        let pose =
            Isometry3::from_parts(Translation3::new(t[0], t[1], t[2]), UnitQuaternion::from_rotation_matrix(&rotation));
        Camera::new(f.width, f.height, intrinsics, pose, f.distortion.map(Distortion::from_array))
    }
}

impl From<Camera> for CameraFile {
    fn from(c: Camera) -> Self {
        let t = c.world_from_camera.translation.vector;
        CameraFile {
            width: c.width,
            height: c.height,
            k: matrix_to_rows(&c.intrinsics.matrix()),
            world_from_camera: PoseFile {
                rotation: matrix_to_rows(&c.rotation_world_from_camera()),
                translation: [t.x, t.y, t.z],
            },
            distortion: c.distortion.map(|d| d.to_array()),
        }
    }
}

/// A pose from a rotation matrix (world from camera, columns = camera axes) and the optical
/// centre; fails when the matrix is not a rotation.
pub fn pose_from_rotation_and_centre(
    rotation_world_from_camera: &Matrix3<f64>,
    centre_world: &Point3<f64>,
) -> Result<Isometry3<f64>, CameraError> {
    let r = rotation_from_matrix(rotation_world_from_camera)?;
    Ok(Isometry3::from_parts(Translation3::from(centre_world.coords), UnitQuaternion::from_rotation_matrix(&r)))
}

/// A camera at `centre` looking at `target`, with `down` giving the image's down direction
/// (projected onto the image plane). Handy to build rigs.
pub fn look_at(centre: &Point3<f64>, target: &Point3<f64>, down: &Vector3<f64>) -> Result<Isometry3<f64>, CameraError> {
    let z = target - centre;
    if z.norm() == 0.0 {
        return Err(invalid("world_from_camera", "look_at: target equals centre"));
    }
    let z = z.normalize();
    let y = down - z * down.dot(&z);
    if y.norm() < 1e-12 {
        return Err(invalid("world_from_camera", "look_at: down is parallel to the viewing direction"));
    }
    let y = y.normalize();
    let x = y.cross(&z);
    pose_from_rotation_and_centre(&Matrix3::from_columns(&[x, y, z]), centre)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Camera {
        let pose =
            look_at(&Point3::new(1.0, -2.0, 1.5), &Point3::new(4.0, 3.0, 0.0), &Vector3::new(0.0, 0.0, -1.0)).unwrap();
        Camera::new(
            640,
            480,
            Intrinsics { fx: 800.0, fy: 790.0, cx: 321.5, cy: 238.0, skew: 0.7 },
            pose,
            Some(Distortion { k1: -0.21, k2: 0.05, p1: 0.001, p2: -0.0007, k3: -0.002 }),
        )
        .unwrap()
    }

    #[test]
    fn project_then_unproject_round_trips() {
        let cam = sample();
        for &(u, v) in &[(0.0, 0.0), (320.0, 240.0), (639.0, 479.0), (17.3, 401.9)] {
            let p = Point2::new(u, v);
            let ray = cam.unproject(p).unwrap();
            let x = ray.at(7.5);
            let back = cam.project(&x).unwrap();
            assert!((back - p).norm() < 1e-9, "{p} -> {back}");
        }
    }

    #[test]
    fn points_behind_the_camera_do_not_project() {
        let cam = sample();
        let ray = cam.unproject(Point2::new(100.0, 100.0)).unwrap();
        assert!(cam.project(&ray.at(-1.0)).is_none());
        assert!(cam.project(&cam.centre_world()).is_none());
    }

    #[test]
    fn camera_coordinates_are_r_transpose_x_minus_t() {
        let cam = sample();
        let x = Point3::new(3.0, 1.0, -0.5);
        let r = cam.rotation_world_from_camera();
        let expected = r.transpose() * (x - cam.centre_world());
        assert!((cam.camera_from_world_point(&x).coords - expected).norm() < 1e-12);
    }

    #[test]
    fn projection_matrix_agrees_with_project_without_distortion() {
        let cam = sample().without_distortion();
        let p = cam.projection_matrix();
        let x = Point3::new(4.0, 2.0, 0.3);
        let h = p * x.to_homogeneous();
        let px = Point2::new(h.x / h.z, h.y / h.z);
        assert!((cam.project(&x).unwrap() - px).norm() < 1e-9);
    }

    #[test]
    fn fast_rays_match_unproject_for_undistorted_cameras() {
        let cam = sample().without_distortion();
        let rays = cam.pixel_rays();
        for &(u, v) in &[(0.0, 0.0), (639.0, 0.0), (12.0, 470.0)] {
            let d = cam.ray_direction_world(u, v);
            let d2 = rays.direction(u, v);
            let r = cam.unproject(Point2::new(u, v)).unwrap();
            assert!((d.normalize() - r.direction).norm() < 1e-12);
            assert!((d - d2).norm() < 1e-12);
            // Depth scaling: the point origin + d has depth 1.
            let pc = cam.camera_from_world_point(&(rays.origin + d));
            assert!((pc.z - 1.0).abs() < 1e-12);
        }
        let table = sample().ray_directions_world();
        assert_eq!(table.len(), 640 * 480);
        let cam_d = sample();
        let d = table[200 * 640 + 300].unwrap();
        let back = cam_d.project(&(cam_d.centre_world() + d * 3.0)).unwrap();
        assert!((back - Point2::new(300.0, 200.0)).norm() < 1e-9);
    }

    #[test]
    fn json_round_trip_keeps_every_field() {
        let cam = sample();
        let text = cam.to_json_string();
        let back = Camera::from_json_str(&text).unwrap();
        assert_eq!(back.width(), 640);
        assert_eq!(back.intrinsics(), cam.intrinsics());
        assert_eq!(back.distortion(), cam.distortion());
        assert!((back.rotation_world_from_camera() - cam.rotation_world_from_camera()).norm() < 1e-14);
        assert_eq!(back.centre_world(), cam.centre_world());
    }

    #[test]
    fn reads_the_issue_format() {
        let text = r#"{"width": 512, "height": 512,
            "K": [[500, 0, 255.5], [0, 500, 255.5], [0, 0, 1]],
            "world_from_camera": {"rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
                                  "translation": [0.4, 0, 0]}}"#;
        let cam = Camera::from_json_str(text).unwrap();
        assert!(cam.distortion().is_none());
        let px = cam.project(&Point3::new(0.4, 0.0, 10.0)).unwrap();
        assert!((px - Point2::new(255.5, 255.5)).norm() < 1e-12);
        let px = cam.project(&Point3::new(1.4, 0.0, 10.0)).unwrap();
        assert!((px.x - 305.5).abs() < 1e-12, "x right");
    }

    #[test]
    fn bad_files_name_what_is_wrong() {
        let base = |k: &str, r: &str, extra: &str| {
            format!(
                r#"{{"width": 64, "height": 64, "K": {k}, "world_from_camera": {{"rotation": {r}, "translation": [0, 0, 0]}}{extra}}}"#
            )
        };
        let id = "[[1, 0, 0], [0, 1, 0], [0, 0, 1]]";
        let k = "[[50, 0, 32], [0, 50, 32], [0, 0, 1]]";
        let cases = [
            (base(k, "[[1, 0, 0], [0, 2, 0], [0, 0, 1]]", ""), "not orthonormal"),
            (base(k, "[[1, 0, 0], [0, 1, 0], [0, 0, -1]]", ""), "reflection"),
            (base("[[50, 0, 32], [1, 50, 32], [0, 0, 1]]", id, ""), "upper triangular"),
            (base("[[-50, 0, 32], [0, 50, 32], [0, 0, 1]]", id, ""), "positive"),
            (base("[[50, 0, 32], [0, 50, 32], [0, 0, 2]]", id, ""), "K[2][2]"),
            (base(k, id, r#", "distortion": [0.1, 0.2]"#), "distortion"),
            (base(k, id, r#", "colour": 3"#), "colour"),
            (r#"{"width": 64}"#.to_string(), "missing field"),
            ("not json".to_string(), "expected"),
            (
                r#"{"width": 0, "height": 64, "K": [[50, 0, 32], [0, 50, 32], [0, 0, 1]], "world_from_camera": {"rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "translation": [0, 0, 0]}}"#.to_string(),
                "image size",
            ),
        ];
        for (text, needle) in cases {
            let err = Camera::from_json_str(&text).unwrap_err().to_string();
            assert!(err.contains(needle), "{err:?} should mention {needle:?}");
        }
        let err = Camera::read("/nonexistent/cam.json").unwrap_err().to_string();
        assert!(err.contains("/nonexistent/cam.json"), "{err}");
    }

    #[test]
    fn undistortion_inverts_distortion() {
        let d = Distortion { k1: -0.3, k2: 0.1, p1: 0.002, p2: -0.001, k3: 0.0 };
        for &(x, y) in &[(0.0, 0.0), (0.3, -0.2), (-0.45, 0.35)] {
            let n = Vector2::new(x, y);
            let back = d.undistort(d.distort(n)).unwrap();
            assert!((back - n).norm() < 1e-12);
        }
    }
}
