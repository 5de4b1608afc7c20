//! The JSON files of the rectification tools besides the camera file ([`crate::camera`]),
//! read and written exactly as `docs/rectification.md` documents them:
//!
//! - [`GeometryFile`] (`geometry.json`, written next to rectified images): the rectified
//!   geometry ([`RectifiedGeometry`], flattened), the distortion of each rectified image
//!   and the fraction of its pixels that are valid.
//! - [`MarksFile`] (calibration marks): `{"width": W, "height": H, "world": [[x, y, z],
//!   ...], "pixels": [[u, v], ...]}`, world positions in metres, one observed pixel per mark;
//!   unknown fields are refused.
//! - [`ImagePoints`] (raw or rectified pixels per image): `{"image1": [[x, y], ...],
//!   "image2": [...], "image3": [...]}`, any subset of the images, keys in order.
//!
//! Every error names the file and what is wrong with it ([`FileError`]).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::{Point2, Point3};
use serde::{Deserialize, Serialize};

use crate::calib::{CalibError, Calibration, DistortionModel, calibrate, reprojection_error};
use crate::camera::Camera;
use crate::rectify::{DistortionMeasure, Rectification, RectifiedGeometry, RectifyError, RectifyMaps};

/// A file of this module that cannot be read, parsed or written.
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    /// The file could not be read.
    #[error("reading {what} file {path}: {error}")]
    Read {
        /// Which kind of file (`marks`, `points`, `geometry`).
        what: &'static str,
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        error: std::io::Error,
    },
    /// The file could not be written.
    #[error("writing {path}: {error}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        error: std::io::Error,
    },
    /// The file is not JSON of the documented shape.
    #[error("{what} file {path}: expected {expected}: {error}")]
    Json {
        /// Which kind of file.
        what: &'static str,
        /// The file.
        path: PathBuf,
        /// The documented shape.
        expected: &'static str,
        /// The parse error (with line and column).
        error: serde_json::Error,
    },
}

fn read_json<T: serde::de::DeserializeOwned>(
    path: &Path,
    what: &'static str,
    expected: &'static str,
) -> Result<T, FileError> {
    let text = std::fs::read_to_string(path).map_err(|error| FileError::Read { what, path: path.into(), error })?;
    serde_json::from_str(&text).map_err(|error| FileError::Json { what, path: path.into(), expected, error })
}

/// `geometry.json`: what `vap rectify` writes next to the rectified images.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GeometryFile {
    /// The rectified geometry.
    #[serde(flatten)]
    pub geometry: RectifiedGeometry,
    /// Distortion of each rectified image, in camera order.
    pub distortion: Vec<DistortionMeasure>,
    /// Valid pixels of each rectified image (those with a source in the raw image),
    /// fraction of all its pixels, in camera order.
    pub valid_fraction: Vec<f64>,
}

impl GeometryFile {
    const EXPECTED: &'static str = "the rectified geometry with \"distortion\" and \"valid_fraction\" per image";

    /// The file of a rectified rig and its resampling maps.
    pub fn new(rect: &Rectification, maps: &RectifyMaps) -> Result<Self, RectifyError> {
        let pixels = rect.width() as f64 * rect.height() as f64;
        let distortion = (1..=rect.len()).map(|i| rect.distortion(i)).collect::<Result<_, _>>()?;
        let valid_fraction = maps.maps.iter().map(|m| m.valid_count() as f64 / pixels).collect();
        Ok(Self { geometry: rect.geometry(), distortion, valid_fraction })
    }

    /// The file's text: pretty-printed JSON and a final newline.
    pub fn to_json_string(&self) -> String {
        serde_json::to_string_pretty(self).expect("a geometry file is plain data") + "\n"
    }

    /// Reads a geometry file.
    pub fn read(path: impl AsRef<Path>) -> Result<Self, FileError> {
        read_json(path.as_ref(), "geometry", Self::EXPECTED)
    }

    /// Writes the file ([`GeometryFile::to_json_string`]).
    pub fn write(&self, path: impl AsRef<Path>) -> Result<(), FileError> {
        let path = path.as_ref();
        std::fs::write(path, self.to_json_string()).map_err(|error| FileError::Write { path: path.into(), error })
    }
}

/// A calibration marks file: known marks and the pixels where one camera sees them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MarksFile {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Known mark positions (world frame), metres.
    pub world: Vec<[f64; 3]>,
    /// Observed pixels, one per mark.
    pub pixels: Vec<[f64; 2]>,
}

impl MarksFile {
    const EXPECTED: &'static str = "{\"width\", \"height\", \"world\": [[x, y, z], ...], \"pixels\": [[u, v], ...]}";

    /// Reads a marks file.
    pub fn read(path: impl AsRef<Path>) -> Result<Self, FileError> {
        read_json(path.as_ref(), "marks", Self::EXPECTED)
    }

    /// The marks' world positions, metres.
    pub fn world_points(&self) -> Vec<Point3<f64>> {
        self.world.iter().map(|p| Point3::new(p[0], p[1], p[2])).collect()
    }

    /// The observed pixels.
    pub fn image_points(&self) -> Vec<Point2<f64>> {
        self.pixels.iter().map(|p| Point2::new(p[0], p[1])).collect()
    }

    /// Calibrates the camera that saw the marks ([`calibrate`]: DLT, then
    /// Levenberg-Marquardt over all parameters, with `model`'s distortion).
    pub fn calibrate(&self, model: DistortionModel) -> Result<Calibration, CalibError> {
        calibrate(&self.world_points(), &self.image_points(), self.width, self.height, model)
    }

    /// RMS and largest reprojection error of `camera` on these marks, pixels
    /// ([`reprojection_error`]); the marks must pair one to one with the pixels.
    pub fn reprojection_error(&self, camera: &Camera) -> Result<(f64, f64), CalibError> {
        if self.world.len() != self.pixels.len() {
            return Err(CalibError::LengthMismatch { world: self.world.len(), pixels: self.pixels.len() });
        }
        Ok(reprojection_error(camera, &self.world_points(), &self.image_points()))
    }
}

/// Pixels per image of a rig: key `imageN` (image `N`, 1-based), value the pixels `[x, y]`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct ImagePoints(pub BTreeMap<String, Vec<[f64; 2]>>);

impl ImagePoints {
    const EXPECTED: &'static str = "{\"image1\": [[x, y], ...], ...}";

    /// Reads a points file.
    pub fn read(path: impl AsRef<Path>) -> Result<Self, FileError> {
        read_json(path.as_ref(), "points", Self::EXPECTED)
    }

    /// The points as pretty-printed JSON (no final newline).
    pub fn to_json_string(&self) -> String {
        serde_json::to_string_pretty(self).expect("image points are plain data")
    }

    /// The same points in the rectified images ([`Rectification::rectify_pixel`]). Fails on
    /// a key that names no image of the rig, or on the first point that cannot be
    /// rectified (named by key and index).
    pub fn rectified(&self, rect: &Rectification) -> Result<Self, RectifyError> {
        let count = rect.len();
        let mut out = BTreeMap::new();
        for (key, pts) in &self.0 {
            let camera = key
                .strip_prefix("image")
                .and_then(|n| n.parse::<usize>().ok())
                .filter(|n| (1..=count).contains(n))
                .ok_or_else(|| RectifyError::UnknownImageKey { key: key.clone(), count })?;
            let mapped =
                pts.iter()
                    .enumerate()
                    .map(|(index, p)| {
                        let q = rect.rectify_pixel(camera, Point2::new(p[0], p[1])).map_err(|e| {
                            RectifyError::Point { key: key.clone(), index, x: p[0], y: p[1], error: Box::new(e) }
                        })?;
                        Ok([q.x, q.y])
                    })
                    .collect::<Result<Vec<_>, RectifyError>>()?;
            out.insert(key.clone(), mapped);
        }
        Ok(Self(out))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rectify::{ReferenceChoice, l_rig};

    #[test]
    fn geometry_file_round_trips_and_describes_the_rig() {
        let dir = tempfile::tempdir().unwrap();
        let cams = l_rig(64, 80.0, 0.4).unwrap();
        let rect = Rectification::from_cameras(&cams, ReferenceChoice::Shared).unwrap();
        let maps = RectifyMaps::new(&rect).unwrap();
        let file = GeometryFile::new(&rect, &maps).unwrap();
        // An ideal L rig is already rectified: every pixel is valid, nothing is distorted.
        assert_eq!(file.valid_fraction, vec![1.0; 3]);
        assert!(file.distortion.iter().all(|d| d.skew_deg < 1e-9 && !d.mirrored), "{:?}", file.distortion);
        let path = dir.path().join("geometry.json");
        file.write(&path).unwrap();
        assert!(std::fs::read_to_string(&path).unwrap().ends_with("}\n"));
        assert_eq!(GeometryFile::read(&path).unwrap(), file);
        let e = GeometryFile::read(dir.path().join("missing.json")).unwrap_err();
        assert!(e.to_string().contains("reading geometry file"), "{e}");
    }

    #[test]
    fn image_points_are_rectified_and_bad_keys_named() {
        let cams = l_rig(64, 80.0, 0.4).unwrap();
        let rect = Rectification::from_cameras(&cams, ReferenceChoice::Shared).unwrap();
        let pts: ImagePoints =
            serde_json::from_str(r#"{"image1": [[10, 20], [30.5, 40]], "image3": [[1, 2]]}"#).unwrap();
        let out = pts.rectified(&rect).unwrap();
        // The ideal rig's rectification is the identity.
        assert_eq!(out.0.len(), 2);
        assert!((out.0["image1"][1][0] - 30.5).abs() < 1e-9 && (out.0["image3"][0][1] - 2.0).abs() < 1e-9);
        let bad: ImagePoints = serde_json::from_str(r#"{"image4": [[1, 2]]}"#).unwrap();
        let e = bad.rectified(&rect).unwrap_err();
        assert!(e.to_string().contains("\"image4\" (expected image1..image3)"), "{e}");
        let two = Rectification::from_cameras(&cams[..2], ReferenceChoice::Shared).unwrap();
        let e = pts.rectified(&two).unwrap_err();
        assert!(e.to_string().contains("image1..image2"), "{e}");
    }

    #[test]
    fn marks_file_calibrates_and_checks() {
        let dir = tempfile::tempdir().unwrap();
        let truth = &l_rig(512, 781.25, 0.4).unwrap()[1];
        let (mut world, mut pixels) = (Vec::new(), Vec::new());
        for k in 0..2 {
            for j in 0..8 {
                for i in 0..8 {
                    let x = Point3::new(-0.6 + 0.2 * i as f64, -0.6 + 0.17 * j as f64, 3.0 + k as f64);
                    let p = truth.project(&x).unwrap();
                    world.push([x.x, x.y, x.z]);
                    pixels.push([p.x, p.y]);
                }
            }
        }
        let path = dir.path().join("marks.json");
        std::fs::write(&path, serde_json::to_string(&MarksFile { width: 512, height: 512, world, pixels }).unwrap())
            .unwrap();
        let marks = MarksFile::read(&path).unwrap();
        let cal = marks.calibrate(DistortionModel::None).unwrap();
        assert!((cal.camera.centre_world() - truth.centre_world()).norm() < 1e-6);
        let (rms, max) = marks.reprojection_error(&cal.camera).unwrap();
        assert!(rms < 1e-6 && max < 1e-5, "{rms} {max}");
        let short = MarksFile { pixels: vec![], ..marks };
        let e = short.reprojection_error(&cal.camera).unwrap_err();
        assert!(e.to_string().contains("128 world points but 0 pixels"), "{e}");
        std::fs::write(&path, r#"{"width": 512, "height": 512, "world": [], "pixels": [], "extra": 1}"#).unwrap();
        let e = MarksFile::read(&path).unwrap_err();
        assert!(e.to_string().contains("marks file") && e.to_string().contains("extra"), "{e}");
    }
}
