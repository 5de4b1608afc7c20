//! `vap simulate [--operator] [SCENARIO] [--out DIR]`.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Context as _;
use vap_config::Scenario;

use crate::simulate::{SimulateOptions, Verdict, human_summary, locate_binaries, simulate};

/// `vap simulate` arguments.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario file (TOML). Without it, the embedded default scenario.
    pub scenario: Option<PathBuf>,
    /// Run folder (default: a new folder under `runs/`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Folder of the segment binaries (default: beside `vap`, built first under `cargo run`).
    #[arg(long)]
    pub bin_dir: Option<PathBuf>,
    /// Print the effective scenario and exit.
    #[arg(long)]
    pub print_scenario: bool,
    /// No progress lines.
    #[arg(long, short)]
    pub quiet: bool,
    /// Operator mode: no automatic upload; writes DIR/operator.json (url, tokens), prints
    /// the console's URL and waits (up to the scenario's timeout) for an operator to plan
    /// and upload through the API or the console.
    #[arg(long)]
    pub operator: bool,
    /// Do not record both networks into `mission.mcap` (no `vap-recorder`): to measure what recording costs.
    #[arg(long)]
    pub no_record: bool,
}

/// Runs `vap simulate`. Returns the exit status: 0 when the program completed
/// with no failed task and every process exited cleanly, 2 when the mission did
/// not succeed (rejected, timed out, interrupted, tasks failed), 3 when a
/// process failed (see [`crate::simulate::Verdict`]).
pub fn run(args: Args) -> anyhow::Result<i32> {
    let scenario = match &args.scenario {
        Some(p) => Scenario::from_file(p)?,
        None => Scenario::default_scenario(),
    };
    if args.print_scenario {
        print!("{}", scenario.to_toml_string());
        return Ok(0);
    }
    let out = match args.out {
        Some(o) => o,
        None => {
            let stamp = vap_clock::unix_now_us() / 1_000_000;
            PathBuf::from("runs").join(format!("{}-{stamp}", scenario.name))
        }
    };
    let bin_dir = match args.bin_dir {
        Some(d) => d,
        None => locate_binaries(!args.quiet)?,
    };
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst)).context("installing the Ctrl-C handler")?;
    if !args.quiet {
        eprintln!(
            "vap simulate: mission {:?}, light time {}, clock x{}, run folder {}",
            scenario.name,
            describe_light_time(&scenario),
            scenario.clock.scale,
            out.display()
        );
    }
    let opts = SimulateOptions {
        scenario,
        out,
        bin_dir,
        progress: !args.quiet,
        ready_timeout_s: 60.0,
        record: !args.no_record,
        operator: args.operator,
    };
    let result = simulate(&opts, stop.clone())?;
    print!("{}", human_summary(&result));
    if stop.load(Ordering::SeqCst) {
        anyhow::bail!("interrupted (the run folder holds what was recorded until then)");
    }
    let verdict = result.verdict();
    match &verdict {
        Verdict::Success => {}
        Verdict::MissionFailed(why) => eprintln!("vap simulate: the mission did not succeed: {why}"),
        Verdict::ProcessFailed(why) => eprintln!("vap simulate: a process failed: {why}"),
    }
    Ok(verdict.exit_code())
}

fn describe_light_time(s: &Scenario) -> String {
    match &s.link.light_time {
        vap_config::link::LightTimeConfig::Constant { seconds } => format!("{seconds:.0} s"),
        other => format!("{other:?}"),
    }
}
