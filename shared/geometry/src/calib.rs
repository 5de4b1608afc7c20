//! Camera calibration from known 3D marks: a linear estimate (DLT) refined by
//! Levenberg-Marquardt over all the camera's parameters.
//!
//! The paper calibrates its mast with "a plane sighting marks in two parallel positions":
//! [`TwoPlaneTarget`] is that target (a grid of marks on a plane, seen at two positions
//! along the plane's normal), and [`calibrate`] takes any set of non-coplanar known
//! points with their observed pixels.
//!
//! RMS reprojection error, everywhere in this module, is
//! `sqrt(mean_i |observed_i - projected_i|^2)` with `|.|` the Euclidean norm of the 2D
//! pixel residual (so isotropic noise of sigma per axis gives about `sigma * sqrt(2)`).

use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra::{
    DMatrix, DVector, Dyn, Isometry3, Matrix3, Matrix3x4, Owned, Point2, Point3, Rotation3, Translation3,
    UnitQuaternion, Vector3,
};

use crate::camera::{Camera, CameraError, Distortion, Intrinsics};
use crate::linalg::decompose_projection;

/// Errors from calibration.
#[derive(Debug, thiserror::Error)]
pub enum CalibError {
    /// World points and pixels differ in number.
    #[error("{world} world points but {pixels} pixels: they must pair one to one")]
    LengthMismatch {
        /// Number of world points.
        world: usize,
        /// Number of pixels.
        pixels: usize,
    },
    /// Too few marks for the model.
    #[error("{found} marks, need at least {needed}")]
    TooFewPoints {
        /// Marks given.
        found: usize,
        /// Marks needed.
        needed: usize,
    },
    /// The marks are (nearly) coplanar, which the DLT cannot calibrate from.
    #[error(
        "the marks are coplanar (thickness/extent = {ratio:.2e}): the DLT needs marks off one plane (show the target in two parallel positions)"
    )]
    Coplanar {
        /// Smallest over largest spread of the marks.
        ratio: f64,
    },
    /// A value is not finite.
    #[error("non-finite coordinate in mark {index}")]
    NonFinite {
        /// The mark.
        index: usize,
    },
    /// The linear estimate gave no valid camera.
    #[error("the DLT gave a degenerate projection matrix (marks in a critical configuration?)")]
    Degenerate,
    /// The refined camera is not a valid camera.
    #[error("calibrated camera is invalid: {0}")]
    Camera(#[from] CameraError),
    /// Levenberg-Marquardt stopped on a failure.
    #[error("Levenberg-Marquardt failed: {0}")]
    Refinement(String),
}

/// Which parameters the refinement estimates besides the pinhole and the pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DistortionModel {
    /// Ideal pinhole.
    None,
    /// Radial-tangential `k1 k2 p1 p2 k3`.
    RadialTangential,
}

/// The result of a calibration.
#[derive(Debug, Clone)]
pub struct Calibration {
    /// The refined camera.
    pub camera: Camera,
    /// RMS reprojection error of the DLT estimate on the calibration marks, pixels.
    pub dlt_rms_px: f64,
    /// RMS reprojection error of the refined camera on the calibration marks, pixels.
    pub rms_px: f64,
    /// Largest single reprojection error of the refined camera, pixels.
    pub max_px: f64,
    /// Number of residual evaluations used by Levenberg-Marquardt.
    pub evaluations: usize,
}

/// RMS and largest reprojection error of a camera on marks; marks behind the camera count
/// as `f64::INFINITY`.
pub fn reprojection_error(camera: &Camera, world: &[Point3<f64>], pixels: &[Point2<f64>]) -> (f64, f64) {
    let mut sum = 0.0;
    let mut max: f64 = 0.0;
    for (x, p) in world.iter().zip(pixels) {
        let e = match camera.project(x) {
            Some(q) => (q - p).norm(),
            None => f64::INFINITY,
        };
        sum += e * e;
        max = max.max(e);
    }
    ((sum / world.len().max(1) as f64).sqrt(), max)
}

fn check_input(world: &[Point3<f64>], pixels: &[Point2<f64>]) -> Result<(), CalibError> {
    if world.len() != pixels.len() {
        return Err(CalibError::LengthMismatch { world: world.len(), pixels: pixels.len() });
    }
    if world.len() < 6 {
        return Err(CalibError::TooFewPoints { found: world.len(), needed: 6 });
    }
    for (i, (x, p)) in world.iter().zip(pixels).enumerate() {
        if !x.iter().chain(p.iter()).all(|v| v.is_finite()) {
            return Err(CalibError::NonFinite { index: i });
        }
    }
    // Coplanarity: spread of the marks along their principal axes.
    let n = world.len() as f64;
    let mean = world.iter().fold(Vector3::zeros(), |a, x| a + x.coords) / n;
    let cov = world.iter().fold(Matrix3::zeros(), |a, x| {
        let d = x.coords - mean;
        a + d * d.transpose()
    }) / n;
    let eig = cov.symmetric_eigenvalues();
    let (lo, hi) = (eig.min().max(0.0), eig.max());
    let ratio = if hi > 0.0 { (lo / hi).sqrt() } else { 0.0 };
    if ratio < 1e-6 {
        return Err(CalibError::Coplanar { ratio });
    }
    Ok(())
}

/// Similarity normalisation (Hartley): centroid to the origin, mean distance to `sqrt(dim)`.
fn normalise_2d(p: &[Point2<f64>]) -> Matrix3<f64> {
    let n = p.len() as f64;
    let c = p.iter().fold(nalgebra::Vector2::zeros(), |a, x| a + x.coords) / n;
    let d = p.iter().map(|x| (x.coords - c).norm()).sum::<f64>() / n;
    let s = if d > 0.0 { 2f64.sqrt() / d } else { 1.0 };
    Matrix3::new(s, 0.0, -s * c.x, 0.0, s, -s * c.y, 0.0, 0.0, 1.0)
}

fn normalise_3d(p: &[Point3<f64>]) -> nalgebra::Matrix4<f64> {
    let n = p.len() as f64;
    let c = p.iter().fold(Vector3::zeros(), |a, x| a + x.coords) / n;
    let d = p.iter().map(|x| (x.coords - c).norm()).sum::<f64>() / n;
    let s = if d > 0.0 { 3f64.sqrt() / d } else { 1.0 };
    let mut t = nalgebra::Matrix4::identity() * s;
    t[(3, 3)] = 1.0;
    t.fixed_view_mut::<3, 1>(0, 3).copy_from(&(-s * c));
    t
}

/// The normalised Direct Linear Transform: the 3x4 projection matrix that best maps the
/// world points to the pixels in the algebraic sense (at least 6 non-coplanar marks).
pub fn dlt(world: &[Point3<f64>], pixels: &[Point2<f64>]) -> Result<Matrix3x4<f64>, CalibError> {
    check_input(world, pixels)?;
    let t2 = normalise_2d(pixels);
    let t3 = normalise_3d(world);
    let mut a = DMatrix::<f64>::zeros(2 * world.len(), 12);
    for (i, (x, p)) in world.iter().zip(pixels).enumerate() {
        let xw = t3 * x.to_homogeneous();
        let q = t2 * p.to_homogeneous();
        let (u, v) = (q.x / q.z, q.y / q.z);
        for j in 0..4 {
            a[(2 * i, 4 + j)] = -xw[j];
            a[(2 * i, 8 + j)] = v * xw[j];
            a[(2 * i + 1, j)] = xw[j];
            a[(2 * i + 1, 8 + j)] = -u * xw[j];
        }
    }
    let svd = a.svd(false, true);
    let v_t = svd.v_t.ok_or(CalibError::Degenerate)?;
    let (imin, _) =
        svd.singular_values.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1)).ok_or(CalibError::Degenerate)?;
    let h = v_t.row(imin);
    let pn = Matrix3x4::from_fn(|r, c| h[4 * r + c]);
    let t2_inv = t2.try_inverse().ok_or(CalibError::Degenerate)?;
    let p = t2_inv * pn * t3;
    if p.iter().any(|v| !v.is_finite()) {
        return Err(CalibError::Degenerate);
    }
    Ok(p)
}

/// A camera from a projection matrix (no distortion).
pub fn camera_from_projection(p: &Matrix3x4<f64>, width: u32, height: u32) -> Result<Camera, CalibError> {
    let (k, r, c) = decompose_projection(p).ok_or(CalibError::Degenerate)?;
    let intrinsics = Intrinsics::from_matrix(&Matrix3::new(
        k[(0, 0)],
        k[(0, 1)],
        k[(0, 2)],
        0.0,
        k[(1, 1)],
        k[(1, 2)],
        0.0,
        0.0,
        1.0,
    ))?;
    let pose = crate::camera::pose_from_rotation_and_centre(&r, &c)?;
    Ok(Camera::new(width, height, intrinsics, pose, None)?)
}

/// Parameter vector layout: fx fy cx cy skew | rotation vector (3) | centre (3) | k1 k2 p1 p2 k3.
struct Reprojection<'a> {
    world: &'a [Point3<f64>],
    pixels: &'a [Point2<f64>],
    base_rotation: Rotation3<f64>,
    width: u32,
    height: u32,
    model: DistortionModel,
    params: DVector<f64>,
}

impl Reprojection<'_> {
    fn n_params(model: DistortionModel) -> usize {
        match model {
            DistortionModel::None => 11,
            DistortionModel::RadialTangential => 16,
        }
    }

    fn camera(&self, p: &DVector<f64>) -> Result<Camera, CameraError> {
        let intrinsics = Intrinsics { fx: p[0], fy: p[1], cx: p[2], cy: p[3], skew: p[4] };
        let rot = self.base_rotation * Rotation3::from_scaled_axis(Vector3::new(p[5], p[6], p[7]));
        let pose =
            Isometry3::from_parts(Translation3::new(p[8], p[9], p[10]), UnitQuaternion::from_rotation_matrix(&rot));
        let distortion = match self.model {
            DistortionModel::None => None,
            DistortionModel::RadialTangential => Some(Distortion::from_array([p[11], p[12], p[13], p[14], p[15]])),
        };
        Camera::new(self.width, self.height, intrinsics, pose, distortion)
    }

    fn residuals_at(&self, p: &DVector<f64>) -> Option<DVector<f64>> {
        let cam = self.camera(p).ok()?;
        let mut r = DVector::zeros(2 * self.world.len());
        for (i, (x, obs)) in self.world.iter().zip(self.pixels).enumerate() {
            let q = cam.project(x)?;
            r[2 * i] = q.x - obs.x;
            r[2 * i + 1] = q.y - obs.y;
        }
        Some(r)
    }
}

impl LeastSquaresProblem<f64, Dyn, Dyn> for Reprojection<'_> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    fn set_params(&mut self, x: &DVector<f64>) {
        self.params.copy_from(x);
    }

    fn params(&self) -> DVector<f64> {
        self.params.clone()
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        self.residuals_at(&self.params)
    }

    /// Central differences, with steps scaled to each parameter's magnitude.
    fn jacobian(&self) -> Option<DMatrix<f64>> {
        let n = self.params.len();
        let mut j = DMatrix::zeros(2 * self.world.len(), n);
        let mut p = self.params.clone();
        for k in 0..n {
            let h = 1e-6 * self.params[k].abs().max(1e-2);
            p[k] = self.params[k] + h;
            let plus = self.residuals_at(&p)?;
            p[k] = self.params[k] - h;
            let minus = self.residuals_at(&p)?;
            p[k] = self.params[k];
            j.set_column(k, &((plus - minus) / (2.0 * h)));
        }
        Some(j)
    }
}

/// Calibrates one camera from known world marks and their observed pixels: DLT, then
/// Levenberg-Marquardt over the intrinsics (fx, fy, cx, cy, skew), the pose and, with
/// [`DistortionModel::RadialTangential`], the five distortion coefficients.
pub fn calibrate(
    world: &[Point3<f64>],
    pixels: &[Point2<f64>],
    width: u32,
    height: u32,
    model: DistortionModel,
) -> Result<Calibration, CalibError> {
    if world.len() != pixels.len() {
        return Err(CalibError::LengthMismatch { world: world.len(), pixels: pixels.len() });
    }
    let needed = Reprojection::n_params(model).div_ceil(2);
    if world.len() < needed.max(6) {
        return Err(CalibError::TooFewPoints { found: world.len(), needed: needed.max(6) });
    }
    let p = dlt(world, pixels)?;
    let initial = camera_from_projection(&p, width, height)?;
    let (dlt_rms_px, _) = reprojection_error(&initial, world, pixels);
    let k = initial.intrinsics();
    let c = initial.centre_world();
    let mut params = DVector::zeros(Reprojection::n_params(model));
    params.rows_mut(0, 5).copy_from_slice(&[k.fx, k.fy, k.cx, k.cy, k.skew]);
    params.rows_mut(8, 3).copy_from_slice(&[c.x, c.y, c.z]);
    let problem = Reprojection {
        world,
        pixels,
        base_rotation: initial.world_from_camera().rotation.to_rotation_matrix(),
        width,
        height,
        model,
        params,
    };
    let (problem, report) = LevenbergMarquardt::new().with_patience(200).minimize(problem);
    if !report.termination.was_successful() {
        return Err(CalibError::Refinement(format!("{:?}", report.termination)));
    }
    let camera = problem.camera(&problem.params)?;
    let (rms_px, max_px) = reprojection_error(&camera, world, pixels);
    Ok(Calibration { camera, dlt_rms_px, rms_px, max_px, evaluations: report.number_of_evaluations })
}

/// The paper's calibration target: a plane of marks on a regular grid, seen in two
/// parallel positions. Target frame: marks at `(i * spacing, j * spacing, 0)` in the first
/// position and shifted by `offset` along the plane's normal (+z) in the second. The world
/// frame of the calibrated cameras is the target frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwoPlaneTarget {
    /// Marks along x.
    pub columns: usize,
    /// Marks along y.
    pub rows: usize,
    /// Distance between neighbouring marks, metres.
    pub spacing: f64,
    /// Displacement between the two positions along the normal, metres.
    pub offset: f64,
}

impl TwoPlaneTarget {
    /// The marks of one position (`0` or `1`), row by row.
    pub fn marks(&self, position: usize) -> Vec<Point3<f64>> {
        let z = if position == 0 { 0.0 } else { self.offset };
        let mut out = Vec::with_capacity(self.rows * self.columns);
        for j in 0..self.rows {
            for i in 0..self.columns {
                out.push(Point3::new(i as f64 * self.spacing, j as f64 * self.spacing, z));
            }
        }
        out
    }

    /// The marks of both positions, first then second.
    pub fn all_marks(&self) -> Vec<Point3<f64>> {
        let mut m = self.marks(0);
        m.extend(self.marks(1));
        m
    }

    /// Calibrates a camera from its observations of the marks in both positions (same order
    /// as [`TwoPlaneTarget::marks`]; `None` for a mark not seen).
    pub fn calibrate(
        &self,
        seen_first: &[Option<Point2<f64>>],
        seen_second: &[Option<Point2<f64>>],
        width: u32,
        height: u32,
        model: DistortionModel,
    ) -> Result<Calibration, CalibError> {
        let n = self.rows * self.columns;
        for seen in [seen_first, seen_second] {
            if seen.len() != n {
                return Err(CalibError::LengthMismatch { world: n, pixels: seen.len() });
            }
        }
        let mut world = Vec::new();
        let mut pixels = Vec::new();
        for (marks, seen) in [(self.marks(0), seen_first), (self.marks(1), seen_second)] {
            for (m, s) in marks.into_iter().zip(seen) {
                if let Some(p) = s {
                    world.push(m);
                    pixels.push(*p);
                }
            }
        }
        calibrate(&world, &pixels, width, height, model)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::look_at;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::StandardNormal;

    /// A 12.5 mm lens on a 512x512 CCD of 16 um pixels: f = 781 px, looking at the target
    /// from about 1.6 m.
    fn true_camera(centre: Point3<f64>, distortion: Option<Distortion>) -> Camera {
        let pose = look_at(&centre, &Point3::new(0.5, 0.5, 0.15), &Vector3::new(0.0, 1.0, 0.0)).unwrap();
        Camera::new(512, 512, Intrinsics { fx: 781.25, fy: 778.0, cx: 260.3, cy: 249.1, skew: 0.0 }, pose, distortion)
            .unwrap()
    }

    fn observe(cam: &Camera, marks: &[Point3<f64>], sigma: f64, rng: &mut ChaCha8Rng) -> Vec<Option<Point2<f64>>> {
        marks
            .iter()
            .map(|m| {
                cam.project(m).filter(|p| cam.contains(*p)).map(|p| {
                    p + sigma * nalgebra::Vector2::<f64>::new(rng.sample(StandardNormal), rng.sample(StandardNormal))
                })
            })
            .collect()
    }

    fn held_out_error(truth: &Camera, got: &Camera, rng: &mut ChaCha8Rng) -> (f64, f64, usize) {
        // Random points in the volume in front of the camera, seen in the image.
        let (mut sum_truth, mut sum_noisy, mut n) = (0.0, 0.0, 0usize);
        while n < 300 {
            let x = Point3::new(rng.random_range(-0.2..1.2), rng.random_range(-0.2..1.2), rng.random_range(-0.3..0.6));
            let Some(p) = truth.project(&x).filter(|p| truth.contains(*p)) else {
                continue;
            };
            let q = got.project(&x).unwrap();
            let noisy = p + 0.2 * nalgebra::Vector2::<f64>::new(rng.sample(StandardNormal), rng.sample(StandardNormal));
            sum_truth += (q - p).norm_squared();
            sum_noisy += (q - noisy).norm_squared();
            n += 1;
        }
        ((sum_truth / n as f64).sqrt(), (sum_noisy / n as f64).sqrt(), n)
    }

    #[test]
    fn two_plane_calibration_of_an_l_rig_reprojects_held_out_points() {
        let target = TwoPlaneTarget { columns: 11, rows: 11, spacing: 0.1, offset: 0.3 };
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let centres = [Point3::new(0.5, 0.5, -1.6), Point3::new(0.9, 0.5, -1.6), Point3::new(0.5, 0.1, -1.6)];
        let dist = Distortion { k1: -0.12, k2: 0.03, p1: 0.0008, p2: -0.0005, k3: 0.0 };
        for (i, c) in centres.into_iter().enumerate() {
            let truth = true_camera(c, Some(dist));
            let s0 = observe(&truth, &target.marks(0), 0.2, &mut rng);
            let s1 = observe(&truth, &target.marks(1), 0.2, &mut rng);
            let seen = s0.iter().chain(&s1).filter(|s| s.is_some()).count();
            assert!(seen >= 100, "camera {i}: only {seen} marks in view");
            let cal = target.calibrate(&s0, &s1, 512, 512, DistortionModel::RadialTangential).unwrap();
            let (vs_truth, vs_noisy, n) = held_out_error(&truth, &cal.camera, &mut rng);
            println!(
                "camera {}: {seen} marks, DLT rms {:.3} px, LM rms {:.3} px; {n} held-out points: {vs_truth:.3} px RMS from the true pixels, {vs_noisy:.3} px RMS from 0.2 px-noisy observations",
                i + 1,
                cal.dlt_rms_px,
                cal.rms_px
            );
            // On the calibration marks, the fit reaches the noise (0.2 * sqrt 2 = 0.28 px).
            assert!(cal.rms_px < 0.3, "fit rms {}", cal.rms_px);
            assert!(cal.rms_px < cal.dlt_rms_px);
            assert!(vs_truth < 0.3, "held-out {vs_truth}");
            // Against noisy held-out observations the floor is the noise itself (0.283 px).
            assert!(vs_noisy < 0.2 * 2f64.sqrt() + 0.05, "held-out noisy {vs_noisy}");
            let dc = (cal.camera.centre_world() - truth.centre_world()).norm();
            assert!(dc < 0.01, "centre off by {dc} m");
        }
    }

    #[test]
    fn pinhole_calibration_without_noise_is_exact() {
        let target = TwoPlaneTarget { columns: 8, rows: 8, spacing: 0.14, offset: 0.25 };
        let truth = true_camera(Point3::new(0.3, 0.6, -1.5), None);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let s0 = observe(&truth, &target.marks(0), 0.0, &mut rng);
        let s1 = observe(&truth, &target.marks(1), 0.0, &mut rng);
        let cal = target.calibrate(&s0, &s1, 512, 512, DistortionModel::None).unwrap();
        assert!(cal.dlt_rms_px < 1e-6, "{}", cal.dlt_rms_px);
        assert!(cal.rms_px < 1e-6);
        assert!((cal.camera.intrinsics().fx - 781.25).abs() < 1e-4);
    }

    #[test]
    fn bad_inputs_are_named() {
        let target = TwoPlaneTarget { columns: 5, rows: 5, spacing: 0.1, offset: 0.2 };
        let truth = true_camera(Point3::new(0.5, 0.5, -1.6), None);
        let marks = target.marks(0);
        let px: Vec<_> = marks.iter().map(|m| truth.project(m).unwrap()).collect();
        let err = calibrate(&marks, &px, 512, 512, DistortionModel::None).unwrap_err();
        assert!(matches!(err, CalibError::Coplanar { .. }), "{err}");
        let err = calibrate(&marks, &px[..3], 512, 512, DistortionModel::None).unwrap_err();
        assert!(matches!(err, CalibError::LengthMismatch { .. }), "{err}");
        let err = calibrate(&marks[..4], &px[..4], 512, 512, DistortionModel::None).unwrap_err();
        assert!(matches!(err, CalibError::TooFewPoints { .. }), "{err}");
    }
}
