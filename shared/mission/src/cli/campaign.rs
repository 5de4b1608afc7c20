//! `vap campaign --missions N --rock-abundance A [--seed S] [--jobs J] [--blind]
//! [--goal-distance MIN:MAX] --out DIR`.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Context as _;

use crate::campaign::{CampaignOptions, run_campaign};
use crate::simulate::locate_binaries;

/// `vap campaign` arguments.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// How many missions.
    #[arg(long)]
    pub missions: u32,
    /// The sites' rock abundance: the fraction of the ground covered by rocks (0.01 to 0.35).
    #[arg(long)]
    pub rock_abundance: f64,
    /// Mission i is seeded SEED + i (its site too).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Missions run at once.
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Perception off: the blind baseline.
    #[arg(long)]
    pub blind: bool,
    /// The campaign's folder (created; must be empty or absent).
    #[arg(long)]
    pub out: PathBuf,
    /// The goals' distance from the start, metres: MIN:MAX (e.g. 100:300 for the long
    /// routes of localisation; MIN,MAX is read too).
    #[arg(long, value_parser = parse_distance_range, default_value = "40:80")]
    pub goal_distance: [f64; 2],
    /// Folder of the segment binaries (default: beside `vap`, built first under `cargo run`).
    #[arg(long)]
    pub bin_dir: Option<PathBuf>,
    /// No progress lines.
    #[arg(long, short)]
    pub quiet: bool,
}

/// `MIN:MAX` (or `MIN,MAX`) metres, 0 < MIN <= MAX, both finite.
pub fn parse_distance_range(s: &str) -> Result<[f64; 2], String> {
    let (a, b) = s
        .split_once(':')
        .or_else(|| s.split_once(','))
        .ok_or_else(|| format!("expected MIN:MAX in metres (e.g. 100:300), got {s:?}"))?;
    let num = |v: &str, what: &str| {
        v.trim().parse::<f64>().map_err(|e| format!("the {what} distance {v:?} in {s:?} is not a number: {e}"))
    };
    let (min, max) = (num(a, "minimum")?, num(b, "maximum")?);
    if !(min.is_finite() && max.is_finite() && 0.0 < min && min <= max) {
        return Err(format!("the goal distance must be 0 < MIN <= MAX metres, got {min}:{max}"));
    }
    Ok([min, max])
}

/// Runs `vap campaign`: progress on standard error, the summary's JSON line last on
/// standard output.
pub fn run(args: Args) -> anyhow::Result<()> {
    let [min, max] = args.goal_distance;
    let bin_dir = match args.bin_dir {
        Some(d) => d,
        None => locate_binaries(!args.quiet)?,
    };
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst)).context("installing the Ctrl-C handler")?;
    let opts = CampaignOptions {
        missions: args.missions,
        rock_abundance: args.rock_abundance,
        seed: args.seed,
        jobs: args.jobs,
        blind: args.blind,
        out: args.out,
        bin_dir,
        goal_distance_m: [min, max],
        progress: !args.quiet,
    };
    if !args.quiet {
        eprintln!(
            "vap campaign: {} missions, rock abundance {}, seeds {}..{}, {} at once{}, folder {}",
            opts.missions,
            opts.rock_abundance,
            opts.seed,
            opts.seed + opts.missions as u64 - 1,
            opts.jobs,
            if opts.blind { ", blind" } else { "" },
            opts.out.display()
        );
    }
    let result = run_campaign(&opts, stop.clone())?;
    println!("{}", serde_json::to_string(&result.summary)?);
    if stop.load(Ordering::SeqCst) {
        anyhow::bail!("interrupted (the campaign's folder holds the missions that ran)");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::campaign::GOAL_DISTANCE_M;
    use clap::Parser as _;

    #[derive(clap::Parser)]
    struct Cli {
        #[command(flatten)]
        args: Args,
    }

    #[test]
    fn the_goal_distance_is_min_colon_max_metres() {
        assert_eq!(parse_distance_range("100:300"), Ok([100.0, 300.0]));
        assert_eq!(parse_distance_range("40,80"), Ok([40.0, 80.0]));
        assert_eq!(parse_distance_range(" 50 : 50 "), Ok([50.0, 50.0]));
        for bad in ["300:100", "0:10", "-5:10", "abc", "10:x", "10:inf", "10"] {
            let e = parse_distance_range(bad).unwrap_err();
            assert!(e.contains("MIN") || e.contains("not a number"), "{bad}: {e}");
        }
        let parse = |extra: &[&str]| {
            let base = ["vap", "--missions", "2", "--rock-abundance", "0.1", "--out", "x"];
            Cli::try_parse_from(base.iter().chain(extra))
        };
        assert_eq!(parse(&[]).unwrap().args.goal_distance, GOAL_DISTANCE_M);
        assert_eq!(parse(&["--goal-distance", "100:300"]).unwrap().args.goal_distance, [100.0, 300.0]);
        let e = parse(&["--goal-distance", "3:1"]).err().unwrap().to_string();
        assert!(e.contains("0 < MIN <= MAX"), "{e}");
    }
}
