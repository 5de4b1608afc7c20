//! Maps from images, for the Earth station and the rover alike: no network,
//! no async runtime, never the simulator's truth.
//!
//! Planned modules (issue 10): `orbital` (the DEM from the orbiter's stereo
//! pair and its two camera models), `layers` (slope, roughness, step height,
//! traversability on any DEM) and `landmarks` (crater rims and rocks with
//! descriptors a rover can match).

pub mod landmarks;
pub mod layers;
