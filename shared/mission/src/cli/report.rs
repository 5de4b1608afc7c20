//! `vap report RUN_DIR`.

use std::path::PathBuf;

/// `vap report` arguments.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The run folder (written by `vap simulate`).
    pub run_dir: PathBuf,
}

/// Writes `report.html` and its plots into the run folder and says where.
pub fn run(args: Args) -> anyhow::Result<()> {
    let watch = vap_clock::Stopwatch::start();
    let out = crate::report::write_report(&args.run_dir)?;
    for p in &out.plots {
        println!("wrote {}", p.display());
    }
    for s in &out.skipped {
        println!("not plotted: {s}");
    }
    println!("wrote {} in {:.2} s", out.html.display(), watch.elapsed_s());
    Ok(())
}
