//! Maps from images, for the Earth station and the rover alike: no network,
//! no async runtime, never the simulator's truth.
//!
//! - [`orbital`]: the DEM from the orbiter's stereo pair and its two camera models;
//! - [`layers`]: slope, roughness, step height, traversability on any DEM;
//! - [`landmarks`]: crater rims and rocks with descriptors a rover can match.

pub mod landmarks;
pub mod layers;
pub mod orbital;
