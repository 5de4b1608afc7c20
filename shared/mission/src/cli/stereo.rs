//! `vap stereo`.

/// `vap stereo` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum Command {}

/// Runs a `vap stereo` subcommand.
pub fn run(command: Command) -> anyhow::Result<()> {
    match command {}
}
