//! Camera rigs over the site: the rover's mast (three cameras in an L on a pan-tilt
//! head), the ideal rectified pair, and the orbiter's two views.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use vap_geometry::{Camera, CameraError, Intrinsics};
use vap_protocol::hardware::Pose3;

use crate::noise::CellRng;

/// `world_from_body` of a rover pose: the body axes (x forward, y left, z up)
/// rotated by `Rz(yaw) * Ry(-pitch) * Rx(roll)` (see [`Pose3`]) and placed at
/// the body origin.
pub fn world_from_body(pose: &Pose3) -> Isometry3<f64> {
    let r = Rotation3::from_axis_angle(&Vector3::z_axis(), pose.yaw_rad)
        * Rotation3::from_axis_angle(&Vector3::y_axis(), -pose.pitch_rad)
        * Rotation3::from_axis_angle(&Vector3::x_axis(), pose.roll_rad);
    Isometry3::from_parts(Translation3::new(pose.x_m, pose.y_m, pose.z_m), UnitQuaternion::from_rotation_matrix(&r))
}

/// The mast: where the pan-tilt head sits, and the three cameras in an L on it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MastConfig {
    /// Head position in the body frame (x forward, y left, z up), metres.
    pub head_body_m: [f64; 3],
    /// Distance between cameras 1-2 and 1-3, metres (the paper: 40 cm).
    pub baseline_m: f64,
    /// Focal length, pixels (the paper's 12.5 mm lenses: about 900 px).
    pub focal_px: f64,
    /// Image size, pixels.
    pub width: u32,
    /// Image size, pixels.
    pub height: u32,
    /// Mounting error of each camera (random, fixed per seed), degrees: the mast
    /// cameras are not exactly parallel, which is what rectification corrects.
    pub misalignment_deg: f64,
    /// Seed of the mounting errors.
    pub seed: u64,
}

impl Default for MastConfig {
    fn default() -> Self {
        Self {
            head_body_m: [0.3, 0.2, 1.5],
            baseline_m: 0.4,
            focal_px: 900.0,
            width: 512,
            height: 512,
            misalignment_deg: 0.3,
            seed: 5,
        }
    }
}

/// Pan (about the body's up axis, left positive) and tilt (down positive), degrees.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PanTilt {
    /// Pan, degrees, positive to the left.
    pub pan_deg: f64,
    /// Tilt, degrees, positive looking down.
    pub tilt_deg: f64,
}

impl Default for PanTilt {
    fn default() -> Self {
        Self { pan_deg: 0.0, tilt_deg: 14.0 }
    }
}

/// Camera axes (x right, y down, z forward) in a frame whose x is forward, y left, z up.
fn camera_axes_in_forward_frame() -> Matrix3<f64> {
    Matrix3::from_columns(&[Vector3::new(0.0, -1.0, 0.0), Vector3::new(0.0, 0.0, -1.0), Vector3::new(1.0, 0.0, 0.0)])
}

fn iso(r: Matrix3<f64>, t: Vector3<f64>) -> Isometry3<f64> {
    let rot = Rotation3::from_matrix_unchecked(r);
    Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_rotation_matrix(&rot))
}

impl MastConfig {
    /// The intrinsics: square pixels, principal point at the image centre.
    pub fn intrinsics(&self) -> Intrinsics {
        Intrinsics::new(self.focal_px, 0.5 * (self.width as f64 - 1.0), 0.5 * (self.height as f64 - 1.0))
    }

    /// `world_from_head` with the head's x along the (tilted) viewing direction.
    pub fn world_from_head(&self, body: &Pose3, pt: PanTilt) -> Isometry3<f64> {
        let [hx, hy, hz] = self.head_body_m;
        let head = Isometry3::from_parts(
            Translation3::new(hx, hy, hz),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), pt.pan_deg.to_radians())
                * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), pt.tilt_deg.to_radians()),
        );
        world_from_body(body) * head
    }

    /// The three cameras in an L: camera 1, camera 2 one baseline to its right, camera 3
    /// one baseline above it, each with its small fixed mounting error.
    pub fn cameras(&self, body: &Pose3, pt: PanTilt) -> Result<[Camera; 3], CameraError> {
        let head = self.world_from_head(body, pt);
        let axes = camera_axes_in_forward_frame();
        let b = self.baseline_m;
        // Camera offsets in camera axes: right is +x, up is -y.
        let offsets = [Vector3::zeros(), Vector3::new(b, 0.0, 0.0), Vector3::new(0.0, -b, 0.0)];
        let mut rng = CellRng::new(self.seed, 77, 0, 0);
        let cams: Vec<Camera> = offsets
            .iter()
            .map(|off| {
                let m = self.misalignment_deg.to_radians();
                let err = Rotation3::from_euler_angles(rng.range(-m, m), rng.range(-m, m), rng.range(-m, m));
                let r_head_cam = axes * err.matrix();
                let head_cam = iso(r_head_cam, axes * off);
                Camera::new(self.width, self.height, self.intrinsics(), head * head_cam, None)
            })
            .collect::<Result<_, _>>()?;
        let [c1, c2, c3]: [Camera; 3] =
            cams.try_into().unwrap_or_else(|_| unreachable!("three offsets give three cameras"));
        Ok([c1, c2, c3])
    }

    /// The ideal rectified pair: two exactly parallel cameras, the left one where camera
    /// 1 is (without mounting error) and the right one a baseline along its x axis.
    pub fn ideal_pair(&self, body: &Pose3, pt: PanTilt) -> Result<[Camera; 2], CameraError> {
        let head = self.world_from_head(body, pt);
        let axes = camera_axes_in_forward_frame();
        let left = Camera::new(self.width, self.height, self.intrinsics(), head * iso(axes, Vector3::zeros()), None)?;
        let right = Camera::new(
            self.width,
            self.height,
            self.intrinsics(),
            head * iso(axes, axes * Vector3::new(self.baseline_m, 0.0, 0.0)),
            None,
        )?;
        Ok([left, right])
    }
}

/// The orbiter's camera rig: two pinhole views of a ground target from orbit
/// (the stereo pair). The orbiter-sim process's own configuration is
/// `vap_config::OrbiterConfig`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OrbiterRig {
    /// Distance from the site centre to the camera, metres.
    pub altitude_m: f64,
    /// Ground sample distance at nadir, metres per pixel (0.25 to 1).
    pub gsd_m: f64,
    /// Image side, pixels.
    pub size_px: u32,
    /// Off-nadir angle of view 1 (towards the south), degrees.
    pub view1_off_nadir_deg: f64,
    /// Off-nadir angle of view 2 (towards the north), degrees: the convergence is the sum.
    pub view2_off_nadir_deg: f64,
}

impl Default for OrbiterRig {
    fn default() -> Self {
        Self { altitude_m: 12_000.0, gsd_m: 0.5, size_px: 2048, view1_off_nadir_deg: 1.0, view2_off_nadir_deg: 19.0 }
    }
}

impl OrbiterRig {
    /// The two cameras, both aimed at `target` (the site centre on the ground), images
    /// north-up (camera x east, y south at nadir).
    pub fn cameras(&self, target: [f64; 3]) -> Result<[Camera; 2], CameraError> {
        let f = self.altitude_m / self.gsd_m;
        let c = 0.5 * (self.size_px as f64 - 1.0);
        let k = Intrinsics::new(f, c, c);
        let t = Point3::new(target[0], target[1], target[2]);
        let make = |angle_deg: f64| {
            // View 1 leans south of the target, view 2 north (angles signed so).
            let a = angle_deg.to_radians();
            let centre = t + Vector3::new(0.0, a.sin(), a.cos()) * self.altitude_m;
            let z = (t - centre).normalize();
            let east = Vector3::x();
            let x = (east - z * east.dot(&z)).normalize();
            let y = z.cross(&x);
            Camera::new(self.size_px, self.size_px, k, iso(Matrix3::from_columns(&[x, y, z]), centre.coords), None)
        };
        Ok([make(-self.view1_off_nadir_deg)?, make(self.view2_off_nadir_deg)?])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mast_is_an_l_of_forty_centimetres_looking_forward_and_down() {
        let body = Pose3 { x_m: 10.0, y_m: -3.0, z_m: 2.0, ..Pose3::default() };
        let cfg = MastConfig::default();
        let [c1, c2, c3] = cfg.cameras(&body, PanTilt::default()).unwrap();
        let (p1, p2, p3) = (c1.centre_world(), c2.centre_world(), c3.centre_world());
        assert!(((p2 - p1).norm() - 0.4).abs() < 1e-9);
        assert!(((p3 - p1).norm() - 0.4).abs() < 1e-9);
        assert!((p2 - p1).dot(&(p3 - p1)).abs() < 1e-9, "L: perpendicular");
        // Camera 2 is to the right (south when facing east), camera 3 above.
        assert!(p2.y < p1.y - 0.35 && p3.z > p1.z + 0.35);
        let axis = c1.rotation_world_from_camera().column(2).into_owned();
        assert!(axis.x > 0.95 && axis.z < -0.2 && axis.z > -0.3, "{axis}");
        // Mounting errors make the cameras close to, but not exactly, parallel.
        let a2 = c2.rotation_world_from_camera().column(2).into_owned();
        let angle = axis.angle(&a2).to_degrees();
        assert!(angle > 0.01 && angle < 1.0, "{angle}");
        let [l, r] = cfg.ideal_pair(&body, PanTilt::default()).unwrap();
        assert_eq!(l.rotation_world_from_camera(), r.rotation_world_from_camera());
        let base = r.camera_from_world_point(&l.centre_world());
        assert!((base.x + 0.4).abs() < 1e-9 && base.y.abs() < 1e-9 && base.z.abs() < 1e-9);
    }

    #[test]
    fn world_from_body_raises_the_nose_for_pitch_and_the_left_side_for_roll() {
        let (r, p, y) = (0.2f64, 0.3f64, 0.5f64);
        let pose = Pose3 { x_m: 1.0, y_m: 2.0, z_m: 3.0, roll_rad: r, pitch_rad: p, yaw_rad: y };
        let t = world_from_body(&pose);
        assert!((t * Point3::origin() - Point3::new(1.0, 2.0, 3.0)).norm() < 1e-12);
        // Forward: Rz(y) Ry(-p) x = (cos p cos y, cos p sin y, sin p): the nose up by the pitch.
        let fwd = t.rotation * Vector3::x();
        assert!((fwd - Vector3::new(p.cos() * y.cos(), p.cos() * y.sin(), p.sin())).norm() < 1e-12, "{fwd}");
        // Left: Ry(-p) Rx(r) y = (-sin r sin p, cos r, sin r cos p) before the yaw: the left side up by the roll.
        let left = t.rotation * Vector3::y();
        let l0 = Vector3::new(-r.sin() * p.sin(), r.cos(), r.sin() * p.cos());
        let want = Vector3::new(l0.x * y.cos() - l0.y * y.sin(), l0.x * y.sin() + l0.y * y.cos(), l0.z);
        assert!((left - want).norm() < 1e-12, "{left} vs {want}");
    }

    #[test]
    fn orbiter_views_converge_by_twenty_degrees_at_the_requested_resolution() {
        let cfg = OrbiterRig::default();
        let [a, b] = cfg.cameras([0.0, 0.0, 5.0]).unwrap();
        let za = a.rotation_world_from_camera().column(2).into_owned();
        let zb = b.rotation_world_from_camera().column(2).into_owned();
        assert!((za.angle(&zb).to_degrees() - 20.0).abs() < 1e-6);
        // The target is at the image centre; one pixel is gsd at nadir.
        let p = a.project(&Point3::new(0.0, 0.0, 5.0)).unwrap();
        assert!((p.x - 1023.5).abs() < 1e-6 && (p.y - 1023.5).abs() < 1e-6);
        let q = a.project(&Point3::new(100.0, 0.0, 5.0)).unwrap();
        assert!(((q.x - p.x) / 100.0 - 1.0 / cfg.gsd_m).abs() < 0.01, "{q}");
        // North-up: north is towards the top of the image.
        let n = a.project(&Point3::new(0.0, 100.0, 5.0)).unwrap();
        assert!(n.y < p.y - 150.0);
    }
}
