//! `vap world`.

/// `vap world` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum Command {}

/// Runs a `vap world` subcommand.
pub fn run(command: Command) -> anyhow::Result<()> {
    match command {}
}
