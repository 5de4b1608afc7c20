//! Pinhole cameras with distortion, calibration, trinocular rectification.
//!
//! - [`camera`]: the camera model, its file format and per-pixel rays.
//! - [`calib`]: calibration from known marks (DLT, then Levenberg-Marquardt), the paper's
//!   two-parallel-plane target.
//! - [`rectify`]: binocular and trinocular rectification (the paper's shared reference
//!   vectors and the Ayache-Hansen choice), distortion measures, resampling maps.
//! - [`files`]: the JSON files of the rectification tools: `geometry.json`
//!   ([`GeometryFile`]), calibration marks ([`MarksFile`]), pixels per image
//!   ([`ImagePoints`]).
//! - [`linalg`]: RQ decomposition and projection-matrix decomposition.

/// The linear algebra crate of the public API.
pub use nalgebra;

pub mod calib;
pub mod camera;
pub mod files;
pub mod linalg;
pub mod rectify;

pub use camera::{Camera, CameraError, Distortion, Intrinsics, PixelRays, Ray};
pub use files::{FileError, GeometryFile, ImagePoints, MarksFile};
pub use rectify::{DistortionReport, Rectification, RectifyError, RectifyMap, RectifyMaps, ReferenceChoice};
