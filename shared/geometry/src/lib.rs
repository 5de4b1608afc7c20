//! Pinhole cameras with distortion, calibration, trinocular rectification.
//!
//! - [`camera`]: the camera model, its file format and per-pixel rays.

pub mod camera;

pub use camera::{Camera, CameraError, Distortion, Intrinsics, PixelRays, Ray};
