//! The `vap` command: the mission launcher (`vap simulate`), campaigns of
//! missions (`vap campaign`, `campaign`) and the science tools
//! (`vap stereo`, `vap rectify`, `vap world`, `vap map`), the evaluation of a
//! run against the simulator's truth (`evaluation`) and its report (`vap report`, `report`).
//!
//! `main.rs` only parses arguments; every subcommand is a library function here so
//! that tests can drive it without a shell.
//!
//! Invariant: this crate never depends on zenoh or tokio; it starts the
//! networked processes as separate OS processes.

pub mod campaign;
pub mod cli;
pub mod evaluation;
pub mod mast_calibration;
pub mod passability;
pub mod plot;
pub mod report;
pub mod simulate;
