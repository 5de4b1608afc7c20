//! Maps from images, for the Earth station and the rover alike: no network,
//! no async runtime, never the simulator's truth.
//!
//! - [`orbital`]: the DEM from the orbiter's stereo pair and its two camera models;
//! - [`layers`]: slope, roughness, step height, traversability on any DEM;
//! - [`landmarks`]: crater rims and rocks with descriptors a rover can match;
//! - [`site_map`]: all of them from the orbiter's pair into one folder, as the Earth
//!   station builds its map in a mission.

pub mod landmarks;
pub mod layers;
pub mod orbital;
pub mod site_map;
