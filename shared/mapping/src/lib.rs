//! Maps from images, for the Earth station and the rover alike: no network,
//! no async runtime, never the simulator's truth.
//!
//! - [`orbital`]: the DEM from the orbiter's stereo pair and its two camera models;
//! - [`layers`]: slope, roughness, step height, traversability on any DEM;
//! - [`landmarks`]: crater rims and rocks with descriptors a rover can match;
//! - [`local`]: the rover's own map from its mast views: local elevation map, hazards,
//!   fusion of successive views, the check of a route stretch against it;
//! - [`mast`]: the rover's model of its mast (calibrated cameras on the pan-tilt head),
//!   the `mast-cameras.json` file;
//! - [`corridor`]: the orbital map of the route corridor as it travels to the rover
//!   (cut, quantised, coded, deflated) and read back on board;
//! - [`detour`]: a local detour on the hazard map around a blockage and back onto the
//!   route;
//! - [`routes`]: the route network from the rover to a goal, its GeoJSON and picture,
//!   and the assessment of any route on any DEM;
//! - [`register`]: where the rover is on the orbital map, by registering its local
//!   elevation map against the orbital DEM (an absolute fix of x, y and yaw);
//! - [`site_map`]: all of them from the orbiter's pair into one folder, as the Earth
//!   station builds its map in a mission.

pub mod corridor;
pub mod detour;
pub mod landmarks;
pub mod layers;
pub mod local;
pub mod mast;
pub mod orbital;
pub mod register;
pub mod routes;
pub mod site_map;
pub mod worksite;
