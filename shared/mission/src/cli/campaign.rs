//! `vap campaign --missions N --rock-abundance A [--seed S] [--jobs J] [--blind] --out DIR`.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Context as _;

use crate::campaign::{CampaignOptions, GOAL_DISTANCE_M, run_campaign};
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
    /// The goals' distance from the start, metres: MIN,MAX.
    #[arg(long, value_delimiter = ',', default_values_t = GOAL_DISTANCE_M)]
    pub goal_distance: Vec<f64>,
    /// Folder of the segment binaries (default: beside `vap`, built first under `cargo run`).
    #[arg(long)]
    pub bin_dir: Option<PathBuf>,
    /// No progress lines.
    #[arg(long, short)]
    pub quiet: bool,
}

/// Runs `vap campaign`: progress on standard error, the summary's JSON line last on
/// standard output.
pub fn run(args: Args) -> anyhow::Result<()> {
    let [min, max] = args.goal_distance[..] else {
        anyhow::bail!("--goal-distance takes MIN,MAX (got {:?})", args.goal_distance);
    };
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
