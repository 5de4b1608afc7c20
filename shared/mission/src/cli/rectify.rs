//! `vap rectify`.

/// `vap rectify` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum Command {}

/// Runs a `vap rectify` subcommand.
pub fn run(command: Command) -> anyhow::Result<()> {
    match command {}
}
