//! `vap-link --config link.toml`: the Earth-Mars link emulator as a process.

use anyhow::Context as _;
use clap::Parser;
use vap_config::{LinkProcessConfig, SegmentConfig};

#[derive(Debug, Parser)]
#[command(name = "vap-link", about = "The Earth-Mars link emulator: light time, bandwidth, contact windows, loss")]
struct Args {
    /// The link's configuration (written by `vap simulate`).
    #[arg(long)]
    config: std::path::PathBuf,
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> anyhow::Result<()> {
    vap_net::init_logging();
    let args = Args::parse();
    let config = LinkProcessConfig::from_file(&args.config).context("reading the link configuration")?;
    vap_link::bridge::run(config).await
}
