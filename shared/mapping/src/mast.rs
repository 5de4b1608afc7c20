//! The rover's model of its own mast: three calibrated cameras on a pan-tilt head, as
//! the rover knows them (from the pre-mission calibration, never from the simulator).
//!
//! # Frames
//!
//! - **Rover frame**: the body axes of [`vap_protocol::hardware::Pose3`] (x forward,
//!   y left, z up, origin on the ground between the wheels).
//! - **Head frame**: the pan-tilt head at `head_rover_m`, turned by the pan about the
//!   rover's z (left positive) then by the tilt about the turned y (looking down
//!   positive): [`crate::local::rover_from_head`], the simulator's convention.
//! - Each camera is kept as `head_from_camera`: where it sits on the head, which does
//!   not move with pan and tilt. [`MastCameras::rover_from_camera`] composes it with the
//!   head's pose for a capture's pan and tilt.
//!
//! # The file (`mast-cameras.json`, format [`FORMAT`])
//!
//! ```json
//! {"format": "vap-mast-cameras/1", "source": "calibration",
//!  "head_rover_m": [0.3, 0.2, 1.5],
//!  "cameras": [CAMERA, CAMERA, CAMERA]}
//! ```
//!
//! `cameras` are camera 1 (the reference), 2 (one baseline to its right) and 3 (one
//! baseline above it), each a camera file of `vap_geometry` whose pose is
//! `head_from_camera`. `source` says where they come from (`calibration`: the
//! launcher's calibration on the two-plane target). Unknown fields are refused; three
//! cameras of one image size are required.

use std::path::Path;

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};
use vap_geometry::Camera;

use crate::local::rover_from_head;

/// The format tag of a mast camera file.
pub const FORMAT: &str = "vap-mast-cameras/1";

/// Errors of a mast camera file.
#[derive(Debug, thiserror::Error)]
pub enum MastError {
    /// The file could not be read or written.
    #[error("mast cameras {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The error.
        source: std::io::Error,
    },
    /// The file is not a valid mast camera file.
    #[error("mast cameras {path}: {reason}")]
    Invalid {
        /// The file (or `<memory>`).
        path: String,
        /// What is wrong.
        reason: String,
    },
}

/// The rover's mast: its head's position and its three cameras on the head.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MastCameras {
    /// [`FORMAT`].
    pub format: String,
    /// Where the cameras come from (`calibration`).
    pub source: String,
    /// The pan-tilt head's pivot in the rover frame, metres (the mast's design).
    pub head_rover_m: [f64; 3],
    /// Cameras 1, 2, 3, each posed as `head_from_camera`.
    pub cameras: [Camera; 3],
}

impl MastCameras {
    /// From cameras posed in the rover frame at pan = tilt = 0 (what the calibration
    /// gives, `rover_from_camera`) and the head's pivot.
    pub fn from_rover_frame(
        source: &str,
        head_rover_m: [f64; 3],
        rover_from_camera: &[Camera],
    ) -> Result<Self, MastError> {
        let invalid = |reason: String| MastError::Invalid { path: "<memory>".into(), reason };
        let [c1, c2, c3] = rover_from_camera else {
            return Err(invalid(format!("{} camera(s), three needed", rover_from_camera.len())));
        };
        let head_from_rover = rover_from_head(head_rover_m, 0.0, 0.0).inverse();
        let on_head = |c: &Camera| c.with_pose(head_from_rover * c.world_from_camera());
        let mast = MastCameras {
            format: FORMAT.into(),
            source: source.into(),
            head_rover_m,
            cameras: [on_head(c1), on_head(c2), on_head(c3)],
        };
        mast.validate().map_err(invalid)?;
        Ok(mast)
    }

    fn validate(&self) -> Result<(), String> {
        if self.format != FORMAT {
            return Err(format!("format {:?}, expected {FORMAT:?}", self.format));
        }
        if !self.head_rover_m.iter().all(|v| v.is_finite()) {
            return Err(format!("head_rover_m {:?} is not finite", self.head_rover_m));
        }
        let size = self.image_size_px();
        for (k, c) in self.cameras.iter().enumerate() {
            if (c.width(), c.height()) != size {
                return Err(format!(
                    "camera {} is {}x{} px, camera 1 {}x{}: the three must match",
                    k + 1,
                    c.width(),
                    c.height(),
                    size.0,
                    size.1
                ));
            }
        }
        Ok(())
    }

    /// Image size of the cameras, pixels (width, height).
    pub fn image_size_px(&self) -> (u32, u32) {
        (self.cameras[0].width(), self.cameras[0].height())
    }

    /// The three cameras posed in the rover frame for a capture at `pan_deg` and
    /// `tilt_deg` (`rover_from_head(pan, tilt) * head_from_camera`).
    pub fn rover_from_camera(&self, pan_deg: f64, tilt_deg: f64) -> [Camera; 3] {
        let rover_from_head: Isometry3<f64> = rover_from_head(self.head_rover_m, pan_deg, tilt_deg);
        std::array::from_fn(|k| self.cameras[k].with_pose(rover_from_head * self.cameras[k].world_from_camera()))
    }

    /// Parses a mast camera file's text (`path` names it in errors).
    pub fn parse(text: &str, path: &str) -> Result<Self, MastError> {
        let mast: MastCameras =
            serde_json::from_str(text).map_err(|e| MastError::Invalid { path: path.into(), reason: e.to_string() })?;
        mast.validate().map_err(|reason| MastError::Invalid { path: path.into(), reason })?;
        Ok(mast)
    }

    /// Reads a mast camera file.
    pub fn read(path: impl AsRef<Path>) -> Result<Self, MastError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path)
            .map_err(|source| MastError::Io { path: path.display().to_string(), source })?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Writes the file.
    pub fn write(&self, path: impl AsRef<Path>) -> Result<(), MastError> {
        let path = path.as_ref();
        let io = |source| MastError::Io { path: path.display().to_string(), source };
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| MastError::Invalid { path: path.display().to_string(), reason: e.to_string() })?;
        std::fs::write(path, text + "\n").map_err(io)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};
    use vap_geometry::Intrinsics;

    fn camera(x: f64, y: f64, z: f64, size: u32) -> Camera {
        // Looking along the rover's x: camera z forward, x right (-y), y down (-z).
        let r = nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::new(
            0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0,
        ));
        let pose = Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_rotation_matrix(&r));
        Camera::new(size, size, Intrinsics::new(900.0, 256.0, 256.0), pose, None).unwrap()
    }

    fn rig() -> Vec<Camera> {
        vec![camera(0.3, 0.2, 1.5, 512), camera(0.3, -0.2, 1.5, 512), camera(0.3, 0.2, 1.9, 512)]
    }

    #[test]
    fn at_pan_and_tilt_zero_the_cameras_are_where_the_calibration_put_them() {
        let mast = MastCameras::from_rover_frame("calibration", [0.3, 0.2, 1.5], &rig()).unwrap();
        for (k, c) in mast.rover_from_camera(0.0, 0.0).iter().enumerate() {
            let d = c.centre_world() - rig()[k].centre_world();
            assert!(d.norm() < 1e-12, "camera {}: {d:?}", k + 1);
        }
        // Camera 1 sits on the pivot: the head frame's origin.
        assert!(mast.cameras[0].centre_world().coords.norm() < 1e-12);
    }

    #[test]
    fn pan_turns_the_cameras_about_the_pivot_and_tilt_looks_down() {
        let mast = MastCameras::from_rover_frame("calibration", [0.3, 0.2, 1.5], &rig()).unwrap();
        // Camera 2 is 0.4 m to the right of the pivot; panned 90 degrees left it is 0.4 m ahead.
        let c2 = mast.rover_from_camera(90.0, 0.0)[1].centre_world();
        assert!((c2 - nalgebra::Point3::new(0.7, 0.2, 1.5)).norm() < 1e-9, "{c2:?}");
        // Tilted 30 degrees down, camera 1's optical axis points 30 degrees below the horizon.
        let axis = mast.rover_from_camera(0.0, 30.0)[0].rotation_world_from_camera() * Vector3::z();
        assert!((axis.z - (-30f64.to_radians().sin())).abs() < 1e-12, "{axis:?}");
        assert!(axis.y.abs() < 1e-12);
    }

    #[test]
    fn the_file_round_trips_and_bad_files_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("mast-cameras.json");
        let mast = MastCameras::from_rover_frame("calibration", [0.3, 0.2, 1.5], &rig()).unwrap();
        mast.write(&path).unwrap();
        let back = MastCameras::read(&path).unwrap();
        for k in 0..3 {
            let d = back.cameras[k].centre_world() - mast.cameras[k].centre_world();
            assert!(d.norm() < 1e-12);
        }
        assert_eq!(back.image_size_px(), (512, 512));
        let text = std::fs::read_to_string(&path).unwrap();
        let e = MastCameras::parse(&text.replace(FORMAT, "vap-mast-cameras/0"), "m.json").unwrap_err();
        assert!(e.to_string().contains("m.json") && e.to_string().contains("format"), "{e}");
        let mut odd = rig();
        odd[2] = camera(0.3, 0.2, 1.9, 256);
        let e = MastCameras::from_rover_frame("calibration", [0.3, 0.2, 1.5], &odd).unwrap_err();
        assert!(e.to_string().contains("camera 3 is 256x256"), "{e}");
        let e = MastCameras::from_rover_frame("calibration", [0.3, 0.2, 1.5], &rig()[..2]).unwrap_err();
        assert!(e.to_string().contains("2 camera(s)"), "{e}");
        assert!(MastCameras::read(dir.path().join("none.json")).unwrap_err().to_string().contains("none.json"));
    }
}
