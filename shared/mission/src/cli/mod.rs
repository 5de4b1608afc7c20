//! One module per `vap` subcommand. Each exposes a clap `Args`/`Subcommand` type and
//! a `run` function returning `anyhow::Result<()>`.

pub mod campaign;
pub mod map;
pub mod map_layers;
pub mod map_routes;
pub mod passability;
pub mod perceive;
pub mod rectify;
pub mod report;
pub mod simulate;
pub mod stereo;
pub mod world;
