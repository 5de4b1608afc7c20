//! Scenario and per-segment configuration, validated with field-named errors.

pub mod link;
pub mod net;
