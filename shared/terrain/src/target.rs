//! The paper's calibration target in the simulated lab: "a plane sighting marks in
//! two parallel positions", seen by the mast's cameras as built.
//!
//! The plate is a white board with a grid of black discs, standing upright in front
//! of the rover (the lab's fixture puts the rover and the plate at known places);
//! it is seen in two positions, the second [`CalibrationTarget::offset_m`] closer to
//! the mast along its normal. Target frame (the frame the calibrated cameras come
//! out in, as `vap_geometry::calib::TwoPlaneTarget`'s): mark `(i, j)` at `(i s, j s,
//! 0)` in the first position and `(i s, j s, offset)` in the second, x to the right
//! as the mast sees the plate, y up, z towards the mast.
//!
//! [`render_target`] renders one camera's view of one position: each pixel
//! averages `supersample^2` rays met with the plate's plane (exact, anti-aliased
//! edges: what a real lens and sensor integrate), the lab wall behind, and seeded
//! sensor noise, quantised to 8 bits. The renderer only makes the images; the
//! marks are found in them by image processing (`vap_vision::marks`).

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::SeedableRng as _;
use rand_distr::{Distribution as _, Normal};
use rayon::prelude::*;
use vap_geometry::Camera;

/// The two-plane target and where the lab puts it.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationTarget {
    /// Marks along the plate's x (to the right).
    pub columns: usize,
    /// Marks along the plate's y (up).
    pub rows: usize,
    /// Distance between neighbouring marks, metres.
    pub spacing_m: f64,
    /// Radius of the black discs, metres.
    pub mark_radius_m: f64,
    /// The plate's border beyond the outer marks' centres, metres.
    pub border_m: f64,
    /// How far the second position is from the first, towards the mast, metres.
    pub offset_m: f64,
    /// `body_from_target`: the first position in the rover's body frame (x forward,
    /// y left, z up), as the lab's fixture places it.
    pub body_from_target: Isometry3<f64>,
}

impl CalibrationTarget {
    /// An 11 x 11 grid of 4 cm discs 10 cm apart, facing a rover whose mast head is
    /// at `head_body_m` with cameras in an L of `baseline_m` (right and up from camera
    /// 1 at the head), centred on the three cameras, `distance_m` ahead of the head,
    /// the second position 0.3 m closer.
    pub fn facing_mast(head_body_m: [f64; 3], baseline_m: f64, distance_m: f64) -> Self {
        let (columns, rows, spacing_m) = (11, 11, 0.1);
        let half = 0.5 * (columns - 1) as f64 * spacing_m;
        // The cameras' centroid, seen from the front: camera 2 right (-y), camera 3 up.
        let [hx, hy, hz] = head_body_m;
        let (cy, cz) = (hy - baseline_m / 3.0, hz + baseline_m / 3.0);
        // Target x = body -y (right), y = body z (up), z = body -x (towards the mast).
        let r = Matrix3::from_columns(&[-Vector3::y(), Vector3::z(), -Vector3::x()]);
        let t = Vector3::new(hx + distance_m, cy + half, cz - half);
        let body_from_target = Isometry3::from_parts(
            Translation3::from(t),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)),
        );
        CalibrationTarget {
            columns,
            rows,
            spacing_m,
            mark_radius_m: 0.02,
            border_m: 0.1,
            offset_m: 0.5,
            body_from_target,
        }
    }

    /// `body_from_target` of position `position` (0 or 1).
    pub fn body_from_position(&self, position: usize) -> Isometry3<f64> {
        let z = if position == 0 { 0.0 } else { self.offset_m };
        self.body_from_target * Translation3::new(0.0, 0.0, z)
    }

    /// The marks' centres of one position in the target frame, row by row (j, then i).
    pub fn marks(&self, position: usize) -> Vec<Point3<f64>> {
        let z = if position == 0 { 0.0 } else { self.offset_m };
        (0..self.rows)
            .flat_map(|j| (0..self.columns).map(move |i| (i, j)))
            .map(|(i, j)| Point3::new(i as f64 * self.spacing_m, j as f64 * self.spacing_m, z))
            .collect()
    }

    /// Reflectance at plate coordinates (x, y), metres: plate, mark or (None) off the plate.
    fn plate_albedo(&self, x: f64, y: f64) -> Option<f64> {
        let (w, h) = ((self.columns - 1) as f64 * self.spacing_m, (self.rows - 1) as f64 * self.spacing_m);
        if x < -self.border_m || y < -self.border_m || x > w + self.border_m || y > h + self.border_m {
            return None;
        }
        let (i, j) = ((x / self.spacing_m).round(), (y / self.spacing_m).round());
        let inside_grid = (0.0..self.columns as f64).contains(&i) && (0.0..self.rows as f64).contains(&j);
        let d = (x - i * self.spacing_m).hypot(y - j * self.spacing_m);
        Some(if inside_grid && d <= self.mark_radius_m { MARK_ALBEDO } else { PLATE_ALBEDO })
    }
}

const PLATE_ALBEDO: f64 = 0.9;
const MARK_ALBEDO: f64 = 0.08;
const WALL_ALBEDO: f64 = 0.35;

/// How the target is imaged.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetRender {
    /// Rays per pixel along each axis.
    pub supersample: usize,
    /// Grey level of albedo 1.
    pub gain: f64,
    /// Sensor noise, grey levels (1 sigma).
    pub noise_sigma: f64,
    /// Seed of the noise.
    pub seed: u64,
}

impl Default for TargetRender {
    fn default() -> Self {
        TargetRender { supersample: 4, gain: 250.0, noise_sigma: 1.0, seed: 1 }
    }
}

/// One camera's 8-bit image (row-major, `width * height`) of the target in
/// `position`, the camera given in the rover's body frame.
pub fn render_target(body_camera: &Camera, target: &CalibrationTarget, position: usize, how: &TargetRender) -> Vec<u8> {
    let (w, h) = (body_camera.width() as usize, body_camera.height() as usize);
    let target_from_body = target.body_from_position(position).inverse();
    let origin = target_from_body * body_camera.centre_world();
    let n = how.supersample.max(1);
    let normal = Normal::new(0.0, how.noise_sigma.max(0.0)).unwrap_or_else(|_| unreachable!("a finite sigma"));
    let mut out = vec![0u8; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(v, row)| {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(how.seed ^ ((position as u64) << 32) ^ v as u64);
        for (u, px) in row.iter_mut().enumerate() {
            let mut sum = 0.0;
            for sy in 0..n {
                for sx in 0..n {
                    let (fu, fv) =
                        (u as f64 - 0.5 + (sx as f64 + 0.5) / n as f64, v as f64 - 0.5 + (sy as f64 + 0.5) / n as f64);
                    let d = target_from_body.rotation * body_camera.ray_direction_world(fu, fv);
                    // The plate's plane z = 0 in this position's frame, in front of the camera.
                    let t = -origin.z / d.z;
                    let albedo = if d.z < 0.0 && t > 0.0 {
                        let p = origin + t * d;
                        target.plate_albedo(p.x, p.y).unwrap_or(WALL_ALBEDO)
                    } else {
                        WALL_ALBEDO
                    };
                    sum += albedo;
                }
            }
            let grey = how.gain * sum / (n * n) as f64 + normal.sample(&mut rng);
            *px = grey.round().clamp(0.0, 255.0) as u8;
        }
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::{MastConfig, PanTilt};
    use vap_protocol::hardware::Pose3;

    #[test]
    fn every_mark_of_both_positions_is_in_every_mast_camera_and_the_discs_are_dark() {
        let mast = MastConfig::default();
        let target = CalibrationTarget::facing_mast(mast.head_body_m, mast.baseline_m, 3.5);
        let cams = mast.cameras(&Pose3::default(), PanTilt { pan_deg: 0.0, tilt_deg: 0.0 }).unwrap();
        for (k, cam) in cams.iter().enumerate() {
            for position in 0..2 {
                let img = render_target(cam, &target, position, &TargetRender::default());
                let body_from = target.body_from_position(position);
                for (m, mark) in target.marks(0).iter().enumerate() {
                    let p = cam.project(&(body_from * mark)).expect("in front");
                    assert!(
                        cam.contains(p) && p.x > 8.0 && p.y > 8.0 && p.x < 503.0 && p.y < 503.0,
                        "camera {} mark {m}: {p}",
                        k + 1
                    );
                    let grey = img[p.y.round() as usize * 512 + p.x.round() as usize];
                    assert!(grey < 60, "camera {} position {position} mark {m}: {grey}", k + 1);
                }
            }
        }
        // The second position is closer: the white plate covers more of the image.
        let near = render_target(&cams[0], &target, 1, &TargetRender::default());
        let far = render_target(&cams[0], &target, 0, &TargetRender::default());
        let plate = |img: &[u8]| img.iter().filter(|&&g| g > 180).count();
        assert!(plate(&near) > plate(&far), "{} vs {}", plate(&near), plate(&far));
    }
}
