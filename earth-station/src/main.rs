//! `earth-station --config earth-station.toml`: the operator station as a process.

/// The system allocator with huge pages on large blocks (see `vap_alloc`).
#[global_allocator]
static ALLOCATOR: vap_alloc::HugePages = vap_alloc::HugePages;

use anyhow::Context as _;
use clap::Parser;
use vap_config::{EarthConfig, SegmentConfig};

#[derive(Debug, Parser)]
#[command(name = "earth-station", about = "The VAP Earth operator station")]
struct Args {
    /// The station's configuration (written by `vap simulate`).
    #[arg(long)]
    config: std::path::PathBuf,
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> anyhow::Result<()> {
    vap_net::init_logging();
    let args = Args::parse();
    let config = EarthConfig::from_file(&args.config).context("reading the earth-station configuration")?;
    let outcome = earth_station::run(config).await?;
    tracing::info!(?outcome, "earth-station stopped");
    Ok(())
}
