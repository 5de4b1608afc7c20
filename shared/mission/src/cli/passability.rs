//! `vap passability --missions N --rock-abundance A [--seed S] [--goal-distance MIN:MAX]
//! [--clearance-margins M,...] --out DIR`.

use std::path::PathBuf;

use crate::cli::campaign::parse_distance_range;
use crate::passability::{PassabilityOptions, run_passability};

/// `vap passability` arguments.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// How many missions (mission i as `vap campaign`'s with the same seed).
    #[arg(long)]
    pub missions: u32,
    /// The sites' rock abundance (0.01 to 0.35).
    #[arg(long)]
    pub rock_abundance: f64,
    /// Mission i is seeded SEED + i (its site too).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The goals' distance from the start, metres: MIN:MAX.
    #[arg(long, value_parser = parse_distance_range, default_value = "40:80")]
    pub goal_distance: [f64; 2],
    /// The clearance margins to measure at, metres, comma-separated (0.08: the rover's
    /// `CLEARANCE_MARGIN_M`; 0: the chassis' own clearance). The first draws the pictures.
    #[arg(long, value_delimiter = ',', default_value = "0.08,0")]
    pub clearance_margins: Vec<f64>,
    /// The folder (created; must be empty or absent).
    #[arg(long)]
    pub out: PathBuf,
    /// No progress lines.
    #[arg(long, short)]
    pub quiet: bool,
}

/// Runs `vap passability`: progress on standard error, the summary's JSON line last.
pub fn run(args: Args) -> anyhow::Result<()> {
    for &m in &args.clearance_margins {
        anyhow::ensure!(m.is_finite() && m >= 0.0, "a clearance margin must be a finite number >= 0 m (got {m})");
    }
    let opts = PassabilityOptions {
        missions: args.missions,
        rock_abundance: args.rock_abundance,
        seed: args.seed,
        goal_distance_m: args.goal_distance,
        clearance_margins_m: args.clearance_margins,
        out: args.out,
        progress: !args.quiet,
    };
    let summary = run_passability(&opts)?;
    println!("{}", serde_json::to_string(&summary)?);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser as _;

    #[derive(clap::Parser)]
    struct Cli {
        #[command(flatten)]
        args: Args,
    }

    #[test]
    fn the_margins_default_to_the_rovers_and_none_and_bad_ones_are_refused() {
        let parse = |extra: &[&str]| {
            let base = ["vap", "--missions", "2", "--out", "x"];
            Cli::try_parse_from(base.iter().chain(extra))
        };
        let rocks = ["--rock-abundance", "0.1"];
        assert_eq!(parse(&rocks).unwrap().args.clearance_margins, vec![0.08, 0.0]);
        let a = parse(&[rocks[0], rocks[1], "--clearance-margins", "0.05"]).unwrap().args;
        assert_eq!(a.clearance_margins, vec![0.05]);
        let a = parse(&[rocks[0], rocks[1], "--clearance-margins=-0.1"]).unwrap().args;
        let e = run(a).unwrap_err().to_string();
        assert!(e.contains("clearance margin") && e.contains("-0.1"), "{e}");
        let a = parse(&["--rock-abundance", "0.9"]).unwrap().args;
        assert!(run(a).unwrap_err().to_string().contains("--rock-abundance"));
    }
}
