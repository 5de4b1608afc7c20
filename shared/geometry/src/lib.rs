//! Pinhole cameras with distortion, calibration, trinocular rectification.
//!
//! - [`camera`]: the camera model, its file format and per-pixel rays.
//! - [`calib`]: calibration from known marks (DLT, then Levenberg-Marquardt), the paper's
//!   two-parallel-plane target.

pub mod calib;
pub mod camera;
pub mod linalg;

pub use camera::{Camera, CameraError, Distortion, Intrinsics, PixelRays, Ray};
