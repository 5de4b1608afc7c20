//! `vap`: parses the command line and calls the library.

/// The system allocator with huge pages on large blocks (see `vap_alloc`).
#[global_allocator]
static ALLOCATOR: vap_alloc::HugePages = vap_alloc::HugePages;

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(
    name = "vap",
    version,
    about = "VAP mission system: simulate missions, stereo, rectification, the simulated Mars"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run a whole mission: orbiter-sim, earth-station, the link emulator and the rover as processes.
    Simulate(vap::cli::simulate::Args),
    /// Many seeded missions through the launcher, scored against the truth (JSON line last).
    Campaign(vap::cli::campaign::Args),
    /// Whether a campaign's goals are passable by the rover's own criteria on a perfect map of the truth (JSON line last).
    Passability(vap::cli::passability::Args),
    /// A run's report: report.html with plots (the map and track, the link timeline, localisation).
    Report(vap::cli::report::Args),
    /// Stereovision by correlation: match, evaluate, sweep, benchmark.
    #[command(subcommand)]
    Stereo(vap::cli::stereo::Command),
    /// Camera rectification (binocular and trinocular).
    Rectify(vap::cli::rectify::Args),
    /// The simulated Mars: render views, export the truth DEM.
    #[command(subcommand)]
    World(vap::cli::world::Command),
    /// Maps from the orbiter's images: the orbital DEM, its evaluation against a truth DEM.
    #[command(subcommand)]
    Map(vap::cli::map::Command),
    /// The rover's perception of one mast capture: local elevation map and hazard map.
    Perceive(vap::cli::perceive::Args),
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Simulate(a) => {
            let code = vap::cli::simulate::run(a)?;
            if code != 0 {
                std::process::exit(code);
            }
            Ok(())
        }
        Command::Campaign(a) => vap::cli::campaign::run(a),
        Command::Passability(a) => vap::cli::passability::run(a),
        Command::Report(a) => vap::cli::report::run(a),
        Command::Stereo(c) => vap::cli::stereo::run(c),
        Command::Rectify(a) => vap::cli::rectify::run(a),
        Command::World(c) => vap::cli::world::run(c),
        Command::Map(c) => vap::cli::map::run(c),
        Command::Perceive(a) => vap::cli::perceive::run(&a),
    }
}
