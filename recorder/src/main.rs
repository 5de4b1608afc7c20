//! `vap-recorder --config vap-recorder.toml`: records both networks of a
//! mission into `mission.mcap`.

/// The system allocator with huge pages on large blocks (see `vap_alloc`).
#[global_allocator]
static ALLOCATOR: vap_alloc::HugePages = vap_alloc::HugePages;

use anyhow::Context as _;
use clap::Parser;
use vap_config::{RecorderConfig, SegmentConfig};

#[derive(Debug, Parser)]
#[command(name = "vap-recorder", about = "Records both networks of a VAP mission into mission.mcap")]
struct Args {
    /// The recorder's configuration (written by `vap simulate`).
    #[arg(long)]
    config: std::path::PathBuf,
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> anyhow::Result<()> {
    vap_net::init_logging();
    let args = Args::parse();
    let config = RecorderConfig::from_file(&args.config).context("reading the recorder configuration")?;
    vap_recorder::run(config).await
}
