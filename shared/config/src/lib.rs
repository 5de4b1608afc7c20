//! Scenario and per-segment configuration, validated with field-named errors.
//!
//! No zenoh and no tokio here: the launcher (`vap`) and every process read the
//! same types.

pub mod lines;
pub mod link;
pub mod net;
pub mod scenario;
pub mod segments;

pub use lines::ProcessLine;
pub use scenario::{Scenario, ScenarioError, WorldSection};
pub use segments::{
    ApiSection, Common, EarthConfig, LinkProcessConfig, OrbiterConfig, RecorderConfig, RoverConfig, SegmentConfig,
};
