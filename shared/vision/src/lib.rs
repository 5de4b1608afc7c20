//! Stereovision by correlation (the paper's four criteria), images, rectification.
//!
//! - [`image`]: [`GrayImage`] (8-bit) and [`FloatMap`] (`f32`, NaN = unknown).
//! - [`io`]: reading PNG/PGM/PPM/JPEG as grey, writing PNG, reading and writing PFM.

pub mod error;
pub mod image;
pub mod io;

pub use error::VisionError;
pub use image::{FloatMap, GrayImage};
