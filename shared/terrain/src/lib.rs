//! Seeded Mars site: terrain, albedo, ray-cast rendering with exact ground truth.
//!
//! - [`config`]: the site's parameters (a world scenario) and their validation.
//! - [`site`]: the procedural site: exact height and material at any point.
//! - [`heightfield`]: tiles baked from the site, with exact ray intersection.
//! - [`scene`]: which tiles a mast or orbiter view needs.
//! - [`render`]: the ray caster, shading, shadows, noise, depth and disparity.
//! - [`rig`]: the mast's three cameras, the ideal pair, the orbiter's views, and a
//!   rover pose ([`vap_protocol::hardware::Pose3`]) as a rigid transform.
//! - [`export`]: truth DEM and ortho-image as GeoTIFF grids.
//! - [`target`]: the paper's two-plane calibration target seen by the mast's cameras as built.
//! - [`vehicle`]: the rover on the terrain: contacts, slip, odometry, IMU, safety.
//!
//! Frames: the site frame is x east, y north, z up, metres, origin at the site centre.
//! No networking here: this crate is plain computation. The vehicle's commands and
//! readings are the protocol's own types ([`vap_protocol::hardware`]).

pub mod config;
pub mod export;
pub mod heightfield;
pub mod noise;
pub mod render;
pub mod rig;
pub mod scene;
pub mod site;
pub mod target;
pub mod vehicle;

pub use config::{ConfigError, SiteConfig, SiteFileError};
pub use heightfield::{HeightField, Terrain};
pub use render::{RenderSettings, Rendered, Sun};
pub use rig::{MastConfig, OrbiterRig, PanTilt, world_from_body};
pub use site::Site;
