//! The rover's mast cameras calibrated, not told: the pre-mission calibration of
//! the simulated mast on the paper's two-plane target (issue 12 item 1).
//!
//! As the real rover was calibrated in the lab before it left, the launcher
//! (set-up infrastructure, like the simulator) puts the paper's target (a plate of
//! 11 x 11 black discs 10 cm apart, `vap_terrain::target`) in front of the
//! simulated mast **as built** (`vap_terrain::MastConfig` with its seeded mounting
//! errors, head straight ahead and level) in two parallel positions 3.5 m and
//! 3.0 m ahead of the head, and renders what each of the three cameras sees
//! (`render_target`: anti-aliased, with sensor noise). Then, from the images only:
//! the discs are found and put in grid order by image processing
//! (`vap_vision::marks`), each camera is calibrated from its 242 marks with
//! `vap_geometry`'s DLT and Levenberg-Marquardt (`MarksFile::calibrate`: what
//! `vap rectify calibrate --marks` runs), and its pose is carried from the
//! target's frame to the rover's body frame by the fixture's known
//! `body_from_target`. The as-built cameras are used for nothing but rendering
//! the images and, afterwards, scoring the result.
//!
//! Written into `DIR` (the run folder's `calibration/`): `camera-K-position-P.png`
//! (the rendered images), `marks-K.json` (each camera's marks, target frame, and
//! the pixels found: a `vap rectify calibrate --marks` input), `camera-K.json`
//! (the calibrated camera in the rover's body frame at pan = tilt = 0) and
//! `calibration.json` ([`MastCalibration`]: per camera the reprojection error and
//! the calibrated-against-as-built errors of focal length, principal point,
//! orientation and optical centre).

use std::path::Path;

use anyhow::Context as _;
use serde::Serialize;
use vap_geometry::calib::DistortionModel;
use vap_geometry::{Camera, MarksFile};
use vap_protocol::hardware::Pose3;
use vap_terrain::target::{CalibrationTarget, TargetRender, render_target};
use vap_terrain::{MastConfig, PanTilt};
use vap_vision::image::GrayImage;
use vap_vision::marks::{detect_discs, order_grid};

/// How far ahead of the mast head the target's first position stands, metres.
pub const TARGET_DISTANCE_M: f64 = 3.5;
/// Area of a disc in the images, pixels: a 4 cm disc at 3-3.5 m is about 90-120 px.
const DISC_AREA_PX: [usize; 2] = [30, 600];

/// A calibrated camera against the as-built one.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct AgainstAsBuilt {
    /// Largest focal length error (fx or fy), pixels.
    pub focal_px: f64,
    /// The same relative to the as-built focal length.
    pub focal_fraction: f64,
    /// Principal point error, pixels.
    pub principal_point_px: f64,
    /// Angle between the calibrated and as-built orientations, degrees.
    pub rotation_deg: f64,
    /// Distance between the calibrated and as-built optical centres, millimetres.
    pub centre_mm: f64,
}

/// One camera's calibration.
#[derive(Clone, Debug, Serialize)]
pub struct CameraCalibration {
    /// Camera 1, 2 or 3.
    pub camera: usize,
    /// The calibrated camera, posed in the rover's body frame at pan = tilt = 0.
    #[serde(skip)]
    pub rover_from_camera: Camera,
    /// Marks used (both positions).
    pub marks: usize,
    /// RMS reprojection error of the DLT estimate, pixels.
    pub dlt_rms_px: f64,
    /// RMS reprojection error of the refined camera on its marks, pixels.
    pub rms_px: f64,
    /// Its largest reprojection error, pixels.
    pub max_px: f64,
    /// Against the as-built camera (the simulator's truth, for the record only).
    pub against_as_built: AgainstAsBuilt,
    /// The nominal design (no mounting errors) against the as-built camera: what the
    /// rover would be off by without the calibration.
    pub design_against_as_built: AgainstAsBuilt,
}

/// The mast's calibration (`calibration.json`).
#[derive(Clone, Debug, Serialize)]
pub struct MastCalibration {
    /// The target's first position ahead of the head, metres, and the second's offset.
    pub target_distance_m: f64,
    /// The second position's offset towards the mast, metres.
    pub target_offset_m: f64,
    /// The head's rotation centre in the body frame, metres (the mast's design: one
    /// pointing of the head does not measure it).
    pub head_body_m: [f64; 3],
    /// Cameras 1, 2, 3.
    pub cameras: Vec<CameraCalibration>,
}

fn compare(got: &Camera, want: &Camera) -> AgainstAsBuilt {
    let (k, k0) = (got.intrinsics(), want.intrinsics());
    let focal_px = (k.fx - k0.fx).abs().max((k.fy - k0.fy).abs());
    let d = want.world_from_camera().inverse() * got.world_from_camera();
    AgainstAsBuilt {
        focal_px,
        focal_fraction: focal_px / k0.fx,
        principal_point_px: (k.cx - k0.cx).hypot(k.cy - k0.cy),
        rotation_deg: d.rotation.angle().to_degrees(),
        centre_mm: 1000.0 * (got.centre_world() - want.centre_world()).norm(),
    }
}

/// Calibrates the three cameras of the mast `as_built` (see the module
/// documentation), writing the images, marks, cameras and report into `dir`.
pub fn calibrate_mast(as_built: &MastConfig, dir: &Path) -> anyhow::Result<MastCalibration> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let level = PanTilt { pan_deg: 0.0, tilt_deg: 0.0 };
    let built = as_built.cameras(&Pose3::default(), level).context("the as-built mast")?;
    let design = MastConfig { misalignment_deg: 0.0, ..as_built.clone() }
        .cameras(&Pose3::default(), level)
        .context("the mast's design")?;
    let target = CalibrationTarget::facing_mast(as_built.head_body_m, as_built.baseline_m, TARGET_DISTANCE_M);
    let mut cameras = Vec::new();
    for (k, cam) in built.iter().enumerate() {
        let (w, h) = (cam.width(), cam.height());
        let mut marks = MarksFile { width: w, height: h, world: Vec::new(), pixels: Vec::new() };
        for position in 0..2 {
            let how = TargetRender { seed: as_built.seed ^ ((k as u64 + 1) * 0x9e37_79b9), ..TargetRender::default() };
            let pixels = render_target(cam, &target, position, &how);
            let img = GrayImage::from_vec(w as usize, h as usize, pixels)?;
            let png = dir.join(format!("camera-{}-position-{}.png", k + 1, position + 1));
            vap_vision::io::write_png(&png, &img).with_context(|| format!("writing {}", png.display()))?;
            let discs = detect_discs(&img, DISC_AREA_PX)
                .with_context(|| format!("camera {} position {}: finding the marks", k + 1, position + 1))?;
            let found = order_grid(&discs, target.columns, target.rows)
                .with_context(|| format!("camera {} position {}: the marks' grid", k + 1, position + 1))?;
            marks.world.extend(target.marks(position).iter().map(|p| [p.x, p.y, p.z]));
            marks.pixels.extend(found.iter().map(|p| [p.x, p.y]));
        }
        let path = dir.join(format!("marks-{}.json", k + 1));
        std::fs::write(&path, serde_json::to_string(&marks)?).with_context(|| format!("writing {}", path.display()))?;
        let cal = marks.calibrate(DistortionModel::None).with_context(|| format!("calibrating camera {}", k + 1))?;
        // From the target's frame to the rover's body frame, by the fixture's placement.
        let rover = cal.camera.with_pose(target.body_from_target * cal.camera.world_from_camera());
        let path = dir.join(format!("camera-{}.json", k + 1));
        rover.write(&path).with_context(|| format!("writing {}", path.display()))?;
        cameras.push(CameraCalibration {
            camera: k + 1,
            marks: marks.pixels.len(),
            dlt_rms_px: cal.dlt_rms_px,
            rms_px: cal.rms_px,
            max_px: cal.max_px,
            against_as_built: compare(&rover, cam),
            design_against_as_built: compare(&design[k], cam),
            rover_from_camera: rover,
        });
    }
    let report = MastCalibration {
        target_distance_m: TARGET_DISTANCE_M,
        target_offset_m: target.offset_m,
        head_body_m: as_built.head_body_m,
        cameras,
    };
    let path = dir.join("calibration.json");
    std::fs::write(&path, serde_json::to_string_pretty(&report)?)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(report)
}

/// Side of the square mast images the rover captures (and its cameras are calibrated
/// for), pixels: orbiter-sim renders the mast at the size a capture asks for.
pub const MAST_IMAGE_PX: u32 = 512;

/// The run folder's calibration folder.
pub const CALIBRATION_DIR: &str = "calibration";

/// The pre-mission calibration of a run: the simulated mast as orbiter-sim builds it
/// (`MastConfig::default()` at [`MAST_IMAGE_PX`]) calibrated into `run_dir/calibration/`.
pub fn calibrate_for_run(run_dir: &Path) -> anyhow::Result<MastCalibration> {
    let mast = MastConfig { width: MAST_IMAGE_PX, height: MAST_IMAGE_PX, ..MastConfig::default() };
    calibrate_mast(&mast, &run_dir.join(CALIBRATION_DIR)).context("calibrating the rover's mast before the mission")
}

impl MastCalibration {
    /// The three calibrated cameras, posed in the rover's body frame at pan = tilt = 0.
    pub fn rover_from_camera(&self) -> Vec<Camera> {
        self.cameras.iter().map(|c| c.rover_from_camera.clone()).collect()
    }

    /// One line for the launcher's progress.
    pub fn describe(&self) -> String {
        let worst = |f: fn(&CameraCalibration) -> f64| self.cameras.iter().map(f).fold(0.0, f64::max);
        format!(
            "mast calibrated on the two-plane target: RMS <= {:.3} px; against as built: focal <= {:.3} %, orientation <= {:.4} deg, centre <= {:.2} mm",
            worst(|c| c.rms_px),
            100.0 * worst(|c| c.against_as_built.focal_fraction),
            worst(|c| c.against_as_built.rotation_deg),
            worst(|c| c.against_as_built.centre_mm)
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_calibrated_mast_is_the_as_built_one_to_a_fraction_of_its_mounting_errors() {
        let dir = tempfile::tempdir().unwrap();
        let mast = MastConfig::default();
        let cal = calibrate_mast(&mast, dir.path()).unwrap();
        for c in &cal.cameras {
            let a = &c.against_as_built;
            println!(
                "camera {}: {} marks, RMS {:.3} px (DLT {:.3}, max {:.3}); against as built: focal {:.2} px ({:.3} %), principal point {:.2} px, rotation {:.4} deg, centre {:.2} mm; the design was off by {:.3} deg",
                c.camera,
                c.marks,
                c.rms_px,
                c.dlt_rms_px,
                c.max_px,
                a.focal_px,
                100.0 * a.focal_fraction,
                a.principal_point_px,
                a.rotation_deg,
                a.centre_mm,
                c.design_against_as_built.rotation_deg
            );
            assert_eq!(c.marks, 242);
            assert!(c.rms_px < 0.05 && c.max_px < 0.15, "camera {}: {} / {}", c.camera, c.rms_px, c.max_px);
            assert!(a.focal_fraction < 0.001, "camera {}: {a:?}", c.camera);
            assert!(a.principal_point_px < 0.5, "camera {}: {a:?}", c.camera);
            assert!(a.rotation_deg < 0.01, "camera {}: {a:?}", c.camera);
            assert!(a.centre_mm < 2.0, "camera {}: {a:?}", c.camera);
            // Far closer to the mast as built than the design drawing is.
            assert!(a.rotation_deg < 0.05 * c.design_against_as_built.rotation_deg, "camera {}", c.camera);
        }
        // The files the rover and `vap rectify calibrate` read.
        for k in 1..=3 {
            Camera::read(dir.path().join(format!("camera-{k}.json"))).unwrap();
            let marks = MarksFile::read(dir.path().join(format!("marks-{k}.json"))).unwrap();
            assert_eq!(marks.world.len(), 242);
        }
        assert!(dir.path().join("calibration.json").exists() && dir.path().join("camera-2-position-1.png").exists());
    }
}
