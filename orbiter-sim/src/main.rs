//! `orbiter-sim --config orbiter-sim.toml`: the simulated Mars as a process.

/// The system allocator with huge pages on large blocks (see `vap_alloc`).
#[global_allocator]
static ALLOCATOR: vap_alloc::HugePages = vap_alloc::HugePages;

use anyhow::Context as _;
use clap::Parser;
use vap_config::{OrbiterConfig, SegmentConfig};

#[derive(Debug, Parser)]
#[command(name = "orbiter-sim", about = "The simulated Mars: orbiter imaging and the rover's hardware")]
struct Args {
    /// The simulator's configuration (written by `vap simulate`).
    #[arg(long)]
    config: std::path::PathBuf,
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> anyhow::Result<()> {
    vap_net::init_logging();
    let args = Args::parse();
    let config = OrbiterConfig::from_file(&args.config).context("reading the orbiter-sim configuration")?;
    orbiter_sim::run(config).await
}
