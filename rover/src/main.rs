//! `rover --config rover.toml`: the on-board Robot Control System as a process.

/// The system allocator with huge pages on large blocks (see `vap_alloc`).
#[global_allocator]
static ALLOCATOR: vap_alloc::HugePages = vap_alloc::HugePages;

use anyhow::Context as _;
use clap::Parser;
use vap_config::{RoverConfig, SegmentConfig};

#[derive(Debug, Parser)]
#[command(name = "rover", about = "The VAP rover's on-board Robot Control System")]
struct Args {
    /// The rover's configuration (written by `vap simulate`).
    #[arg(long)]
    config: std::path::PathBuf,
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> anyhow::Result<()> {
    vap_net::init_logging();
    let args = Args::parse();
    let config = RoverConfig::from_file(&args.config).context("reading the rover configuration")?;
    rover::run(config).await
}
