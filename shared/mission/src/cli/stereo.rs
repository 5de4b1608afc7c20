//! `vap stereo`: match a rectified pair, evaluate against ground truth, sweep the paper's
//! parameters (its Figure 7), benchmark the matcher.

use std::path::{Path, PathBuf};

use crate::plot::register_plot_font;
use anyhow::{Context, Result, bail};
use vap_vision::eval::{EvalParams, evaluate, read_truth};
use vap_vision::sweep::{SweepRow, sweep, to_csv};
use vap_vision::{Criterion, Direction, FloatMap, GrayImage, MatchParams, colour, io, match_pair};

/// `vap stereo` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Match a rectified pair: writes the disparity map (PFM, NaN = not correlated) and
    /// optionally a coloured PNG (not correlated in black, as the paper's Figure 8).
    Match(MatchArgs),
    /// Score a disparity map against ground truth; prints JSON.
    Eval(EvalArgs),
    /// Windows 3..19 for the four criteria against ground truth: CSV and two plots
    /// shaped like the paper's Figure 7.
    Sweep(SweepArgs),
    /// Time the matcher in-process on a generated textured pair; the last line is JSON.
    Bench(BenchArgs),
    /// Trinocular matching (1-2 along rows, 1-3 along columns, fused depth): the same as
    /// `vap rectify trinocular`.
    Trinocular(crate::cli::rectify::TrinocularArgs),
}

/// Matching options shared by `match` and `sweep`.
#[derive(Debug, Clone, clap::Args)]
pub struct MatchOpts {
    /// Disparity range `MIN:MAX` (inclusive), e.g. `0:59`; `N` alone means `0:N-1`.
    #[arg(long, default_value = "0:63")]
    pub disparities: String,
    /// Left-right validation tolerance in pixels.
    #[arg(long, default_value_t = 1.0)]
    pub tolerance: f32,
    /// Skip the left-right validation.
    #[arg(long)]
    pub no_validation: bool,
    /// Integer disparities only (no parabolic sub-pixel fit).
    #[arg(long)]
    pub no_subpixel: bool,
    /// Vertical epipolar lines (image 1 with image 3): `(x, y)` matches `(x, y - d)`.
    #[arg(long)]
    pub vertical: bool,
    /// Optional: reject windows whose grey-level standard deviation is below this.
    #[arg(long)]
    pub min_texture: Option<f32>,
    /// Optional: uniqueness ratio (e.g. 0.1): reject when a rival more than 1 px away
    /// has a cost within this ratio of the best.
    #[arg(long)]
    pub uniqueness: Option<f32>,
    /// Worker threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
}

/// `vap stereo match`.
#[derive(Debug, clap::Args)]
pub struct MatchArgs {
    /// Image 1 (the reference; PNG, PGM/PPM or JPEG; colour is made grey).
    pub left: PathBuf,
    /// Image 2.
    pub right: PathBuf,
    /// Criterion: c1|nssd, c2|ncc, c3|znssd, c4|zncc.
    #[arg(long, default_value = "c4")]
    pub criterion: String,
    /// Window side (odd, 3 to 19).
    #[arg(long, default_value_t = 7)]
    pub window: usize,
    #[command(flatten)]
    pub opts: MatchOpts,
    /// Output disparity map (PFM).
    #[arg(long)]
    pub out: PathBuf,
    /// Also write a coloured PNG of the disparity.
    #[arg(long)]
    pub png: Option<PathBuf>,
    /// Also write the score (confidence) map (PFM).
    #[arg(long)]
    pub score: Option<PathBuf>,
}

/// Ground truth options shared by `eval` and `sweep`.
#[derive(Debug, Clone, clap::Args)]
pub struct TruthOpts {
    /// Ground-truth disparity: PFM (in pixels), or an 8-bit image whose value / scale is
    /// the disparity (0 = unknown).
    #[arg(long)]
    pub truth: PathBuf,
    /// Divisor of the 8-bit truth values (Tsukuba 16, Venus 8, Teddy and Cones 4).
    #[arg(long, default_value_t = 1.0)]
    pub truth_scale: f32,
    /// Only pixels non-zero in this image are scored (e.g. the non-occluded mask).
    #[arg(long)]
    pub mask: Option<PathBuf>,
    /// Pixels closer than this to an edge are not scored.
    #[arg(long, default_value_t = 12)]
    pub border: usize,
    /// Number of reference points for the paper's measure.
    #[arg(long, default_value_t = 200)]
    pub k: usize,
    /// Seed of the reference-point draw.
    #[arg(long, default_value_t = 1992)]
    pub seed: u64,
}

/// `vap stereo eval`.
#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// The disparity map (PFM) to score.
    #[arg(long)]
    pub disparity: PathBuf,
    #[command(flatten)]
    pub truth: TruthOpts,
}

/// `vap stereo sweep`.
#[derive(Debug, clap::Args)]
pub struct SweepArgs {
    /// Image 1.
    pub left: PathBuf,
    /// Image 2.
    pub right: PathBuf,
    #[command(flatten)]
    pub truth: TruthOpts,
    #[command(flatten)]
    pub opts: MatchOpts,
    /// Window sizes, comma-separated.
    #[arg(long, default_value = "3,5,7,9,11,13,15,17,19", value_delimiter = ',')]
    pub windows: Vec<usize>,
    /// Output folder (CSV and plots).
    #[arg(long, default_value = "sweep")]
    pub out_dir: PathBuf,
    /// Scene name for the file names and the plot titles.
    #[arg(long, default_value = "scene")]
    pub name: String,
}

/// `vap stereo bench`.
#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// Image size WIDTHxHEIGHT.
    #[arg(long, default_value = "256x256")]
    pub size: String,
    /// Number of disparities (0..N-1).
    #[arg(long, default_value_t = 20)]
    pub disparities: usize,
    /// Window side.
    #[arg(long, default_value_t = 7)]
    pub window: usize,
    /// Criterion.
    #[arg(long, default_value = "c4")]
    pub criterion: String,
    /// Worker threads (0 = all cores).
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// Timed runs.
    #[arg(long, default_value_t = 50)]
    pub runs: usize,
    /// Untimed warm-up runs.
    #[arg(long, default_value_t = 5)]
    pub warmup: usize,
    /// Skip the left-right validation.
    #[arg(long)]
    pub no_validation: bool,
    /// Skip the sub-pixel fit.
    #[arg(long)]
    pub no_subpixel: bool,
    /// Match these images instead of the generated pair (left then right).
    #[arg(long, num_args = 2)]
    pub images: Option<Vec<PathBuf>>,
    /// Write the pair being matched as `left.png` and `right.png` in this folder (so that
    /// another matcher can run on identical inputs).
    #[arg(long)]
    pub save_pair: Option<PathBuf>,
}

/// Runs a `vap stereo` subcommand.
pub fn run(command: Command) -> Result<()> {
    match command {
        Command::Match(a) => run_match(a),
        Command::Eval(a) => run_eval(a),
        Command::Sweep(a) => run_sweep(a),
        Command::Bench(a) => run_bench(a),
        Command::Trinocular(a) => crate::cli::rectify::trinocular(&a),
    }
}

/// Parses `MIN:MAX` or `N` (= `0:N-1`).
pub fn parse_range(s: &str) -> Result<(i32, i32)> {
    let bad = || format!("disparity range {s:?}: expected MIN:MAX (e.g. 0:59) or a count N");
    if let Some((a, b)) = s.split_once(':') {
        let a: i32 = a.trim().parse().with_context(bad)?;
        let b: i32 = b.trim().parse().with_context(bad)?;
        if b < a {
            bail!("empty disparity range {a}:{b} (MIN must not exceed MAX)");
        }
        Ok((a, b))
    } else {
        let n: i32 = s.trim().parse().with_context(bad)?;
        if n < 1 {
            bail!("empty disparity range: {n} disparities");
        }
        Ok((0, n - 1))
    }
}

fn params_from(criterion: &str, window: usize, o: &MatchOpts) -> Result<MatchParams> {
    let (min_disparity, max_disparity) = parse_range(&o.disparities)?;
    Ok(MatchParams {
        criterion: criterion.parse()?,
        window,
        min_disparity,
        max_disparity,
        tolerance: (!o.no_validation).then_some(o.tolerance),
        subpixel: !o.no_subpixel,
        direction: if o.vertical { Direction::Vertical } else { Direction::Horizontal },
        min_texture: o.min_texture,
        uniqueness: o.uniqueness,
        threads: o.threads,
    })
}

fn read_pair(left: &Path, right: &Path) -> Result<(GrayImage, GrayImage)> {
    let l = io::read_gray(left).context("reading image 1")?;
    let r = io::read_gray(right).context("reading image 2")?;
    Ok((l, r))
}

/// Writes the disparity in false colour over `lo..hi`, not correlated in black.
pub fn write_disparity_png(path: &Path, d: &FloatMap, lo: f32, hi: f32) -> Result<()> {
    let rgb = colour::colourise(d, lo, hi);
    io::write_rgb_png(path, d.width, d.height, &rgb)?;
    Ok(())
}

fn run_match(a: MatchArgs) -> Result<()> {
    let p = params_from(&a.criterion, a.window, &a.opts)?;
    let (l, r) = read_pair(&a.left, &a.right)?;
    let d = match_pair(&l, &r, &p)?;
    io::write_pfm(&a.out, &d.disparity)?;
    if let Some(png) = &a.png {
        write_disparity_png(png, &d.disparity, p.min_disparity as f32, p.max_disparity as f32)?;
    }
    if let Some(s) = &a.score {
        io::write_pfm(s, &d.score)?;
    }
    let summary = serde_json::json!({
        "width": l.width, "height": l.height,
        "criterion": p.criterion.to_string(), "window": p.window,
        "min_disparity": p.min_disparity, "max_disparity": p.max_disparity,
        "tolerance": p.tolerance, "subpixel": p.subpixel,
        "density_percent": d.density_percent(),
        "out": a.out,
    });
    println!("{summary}");
    Ok(())
}

fn load_truth(t: &TruthOpts) -> Result<(FloatMap, EvalParams)> {
    let truth = read_truth(&t.truth, t.truth_scale).context("reading the ground truth")?;
    let mask = t.mask.as_ref().map(|m| io::read_gray(m).context("reading the mask")).transpose()?;
    Ok((truth, EvalParams { border: t.border, mask, reference_points: t.k, seed: t.seed }))
}

fn run_eval(a: EvalArgs) -> Result<()> {
    let d = io::read_pfm(&a.disparity).context("reading the disparity map")?;
    let (truth, ep) = load_truth(&a.truth)?;
    let e = evaluate(&d, &truth, &ep)?;
    println!("{}", serde_json::to_string(&e)?);
    Ok(())
}

fn run_sweep(a: SweepArgs) -> Result<()> {
    let base = params_from("c4", 7, &a.opts)?;
    let (l, r) = read_pair(&a.left, &a.right)?;
    let (truth, ep) = load_truth(&a.truth)?;
    std::fs::create_dir_all(&a.out_dir).with_context(|| format!("creating {}", a.out_dir.display()))?;
    let rows = sweep(&l, &r, &truth, &base, &ep, (&Criterion::ALL, &a.windows), |i, n, row| {
        eprintln!(
            "[{i}/{n}] C{} {:>2}x{:<2} density {:5.1} %  bad-1 {:5.2} %  K: {:5.1} % correlated, mean error {:.3} px",
            row.criterion,
            row.window,
            row.window,
            row.density_percent,
            row.bad1_percent,
            row.k_correlated_percent,
            row.k_mean_error
        );
    })?;
    let csv = a.out_dir.join(format!("stereo-{}-sweep.csv", a.name));
    std::fs::write(&csv, to_csv(&rows)).with_context(|| format!("writing {}", csv.display()))?;
    let p1 = a.out_dir.join(format!("stereo-{}-correlated.png", a.name));
    let p2 = a.out_dir.join(format!("stereo-{}-error.png", a.name));
    plot(&p1, &rows, &format!("{}: % correlated (K={} points)", a.name, ep.reference_points), "% correlated", |r| {
        r.k_correlated_percent
    })?;
    plot(
        &p2,
        &rows,
        &format!("{}: mean disparity error (K={} points)", a.name, ep.reference_points),
        "mean error (px)",
        |r| r.k_mean_error,
    )?;
    println!("{}", serde_json::json!({"csv": csv, "plots": [p1, p2], "rows": rows}));
    Ok(())
}

const CURVE_COLOURS: [plotters::style::RGBColor; 4] = [
    plotters::style::RGBColor(200, 60, 40),
    plotters::style::RGBColor(40, 110, 200),
    plotters::style::RGBColor(40, 160, 70),
    plotters::style::RGBColor(150, 60, 170),
];

/// One curve per criterion of `value` against window size, like the paper's Figure 7.
fn plot(path: &Path, rows: &[SweepRow], title: &str, ylabel: &str, value: impl Fn(&SweepRow) -> f64) -> Result<()> {
    register_plot_font()?;
    draw(path, rows, title, ylabel, &value).map_err(|e| anyhow::anyhow!("drawing {}: {e}", path.display()))
}

fn draw(
    path: &Path,
    rows: &[SweepRow],
    title: &str,
    ylabel: &str,
    value: &dyn Fn(&SweepRow) -> f64,
) -> std::result::Result<(), Box<dyn std::error::Error>> {
    use plotters::prelude::*;
    let finite: Vec<f64> = rows.iter().map(value).filter(|v| v.is_finite()).collect();
    let lo = finite.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = finite.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let (lo, hi) = if lo.is_finite() && hi > lo {
        let pad = 0.08 * (hi - lo);
        (lo - pad, hi + pad)
    } else {
        (0.0, 1.0)
    };
    let wmin = rows.iter().map(|r| r.window).min().unwrap_or(3) as f64;
    let wmax = rows.iter().map(|r| r.window).max().unwrap_or(19) as f64;
    let root = BitMapBackend::new(path, (800, 520)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut builder = ChartBuilder::on(&root);
    builder.margin(20).caption(title, ("sans-serif", 22)).x_label_area_size(45).y_label_area_size(65);
    let mut chart = builder.build_cartesian_2d((wmin - 0.5)..(wmax + 0.5), lo..hi)?;
    let mut mesh = chart.configure_mesh();
    mesh.light_line_style(RGBColor(235, 235, 235));
    let window_label = |v: &f64| {
        let w = v.round() as i64;
        if (v - w as f64).abs() < 0.01 && w % 2 == 1 { format!("{w}x{w}") } else { String::new() }
    };
    mesh.x_desc("window size (pixels)")
        .y_desc(ylabel)
        .x_labels(((wmax - wmin) + 2.0) as usize)
        .x_label_formatter(&window_label);
    mesh.draw()?;
    for (i, c) in Criterion::ALL.iter().enumerate() {
        let colour = CURVE_COLOURS[i];
        let pts: Vec<(f64, f64)> = rows
            .iter()
            .filter(|r| r.criterion == c.number() && value(r).is_finite())
            .map(|r| (r.window as f64, value(r)))
            .collect();
        chart
            .draw_series(LineSeries::new(pts.clone(), colour.stroke_width(2)))?
            .label(format!("C{} {}", c.number(), c.name()))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2)));
        chart.draw_series(pts.iter().map(|&p| Circle::new(p, 4, colour.filled())))?;
    }
    chart.configure_series_labels().background_style(WHITE.mix(0.85)).border_style(BLACK).draw()?;
    root.present()?;
    Ok(())
}

// Wall time is what a benchmark measures (vap_clock's Stopwatch, for benchmarks only).
fn time_runs(l: &GrayImage, r: &GrayImage, p: &MatchParams, warmup: usize, runs: usize) -> Result<(Vec<f64>, f64)> {
    let mut density = 0.0;
    for _ in 0..warmup {
        density = match_pair(l, r, p)?.density_percent();
    }
    let mut times = Vec::with_capacity(runs);
    for i in 0..runs {
        let t0 = vap_clock::Stopwatch::start();
        let d = match_pair(l, r, p)?;
        times.push(t0.elapsed_s() * 1e3);
        density = d.density_percent();
        if runs >= 10 && (i + 1) % (runs / 5).max(1) == 0 {
            eprintln!("  run {}/{}: {:.3} ms", i + 1, runs, times[i]);
        }
    }
    Ok((times, density))
}

pub(crate) fn peak_rss_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

fn run_bench(a: BenchArgs) -> Result<()> {
    let (w, h) = a
        .size
        .split_once('x')
        .and_then(|(w, h)| Some((w.parse::<usize>().ok()?, h.parse::<usize>().ok()?)))
        .with_context(|| format!("size {:?}: expected WIDTHxHEIGHT, e.g. 256x256", a.size))?;
    if a.disparities == 0 || a.runs == 0 {
        bail!("--disparities and --runs must be at least 1");
    }
    let p = MatchParams {
        criterion: a.criterion.parse()?,
        window: a.window,
        min_disparity: 0,
        max_disparity: a.disparities as i32 - 1,
        tolerance: (!a.no_validation).then_some(1.0),
        subpixel: !a.no_subpixel,
        threads: a.threads,
        ..MatchParams::default()
    };
    let (l, r) = match &a.images {
        Some(v) => read_pair(&v[0], &v[1])?,
        None => vap_vision::synthetic::textured_pair(w, h, a.disparities),
    };
    if let Some(dir) = &a.save_pair {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        io::write_png(dir.join("left.png"), &l)?;
        io::write_png(dir.join("right.png"), &r)?;
    }
    eprintln!(
        "vap stereo bench: {}x{}, {} disparities, {w0}x{w0}, {}, {} thread(s), validation {}, sub-pixel {}, SIMD {}",
        l.width,
        l.height,
        a.disparities,
        p.criterion,
        a.threads,
        p.tolerance.is_some(),
        p.subpixel,
        vap_vision::simd_name(),
        w0 = a.window
    );
    eprintln!("  compare: the paper (1992) took 48 s on a SPARC and 6 s on four DSPs for 256x256");
    let (mut times, density) = time_runs(&l, &r, &p, a.warmup, a.runs)?;
    times.sort_by(f64::total_cmp);
    let median = if times.len() % 2 == 1 {
        times[times.len() / 2]
    } else {
        0.5 * (times[times.len() / 2 - 1] + times[times.len() / 2])
    };
    let mean = times.iter().sum::<f64>() / times.len() as f64;
    let mpix_d = (l.width * l.height * a.disparities) as f64 / (median * 1e-3) / 1e6;
    eprintln!(
        "  median {median:.3} ms, min {:.3}, max {:.3} ({mpix_d:.0} M pixel-disparities/s); density {density:.1} %",
        times[0],
        times[times.len() - 1]
    );
    let json = serde_json::json!({
        "bench": "vap stereo bench",
        "width": l.width, "height": l.height, "disparities": a.disparities, "window": a.window,
        "criterion": p.criterion.to_string(), "threads": a.threads,
        "validation": p.tolerance.is_some(), "subpixel": p.subpixel, "simd": vap_vision::simd_name(),
        "runs": a.runs, "median_ms": median, "min_ms": times[0], "max_ms": times[times.len() - 1],
        "mean_ms": mean, "mpixel_disparities_per_s": mpix_d, "density_percent": density,
        "peak_rss_mb": peak_rss_mb(),
        "paper_sparc_ms": 48000.0, "paper_4dsp_ms": 6000.0,
    });
    println!("{json}");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_parse() {
        assert_eq!(parse_range("0:59").unwrap(), (0, 59));
        assert_eq!(parse_range("-3:4").unwrap(), (-3, 4));
        assert_eq!(parse_range("20").unwrap(), (0, 19));
        assert!(parse_range("5:4").unwrap_err().to_string().contains("empty"));
        assert!(parse_range("0").is_err());
        assert!(parse_range("a:b").is_err());
    }

    /// The paper's method over disparities 0..11, one thread.
    fn paper_opts() -> MatchOpts {
        MatchOpts {
            disparities: "0:11".into(),
            tolerance: 1.0,
            no_validation: false,
            no_subpixel: false,
            vertical: false,
            min_texture: None,
            uniqueness: None,
            threads: 1,
        }
    }

    #[test]
    fn match_eval_sweep_round_trip() {
        let dir = std::env::temp_dir().join(format!("vap-stereo-cli-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (l, r) = vap_vision::synthetic::textured_pair(96, 64, 12);
        let (lp, rp) = (dir.join("l.png"), dir.join("r.png"));
        io::write_png(&lp, &l).unwrap();
        io::write_png(&rp, &r).unwrap();
        let out = dir.join("d.pfm");
        run(Command::Match(MatchArgs {
            left: lp.clone(),
            right: rp.clone(),
            criterion: "zncc".into(),
            window: 5,
            opts: paper_opts(),
            out: out.clone(),
            png: Some(dir.join("d.png")),
            score: None,
        }))
        .unwrap();
        let d = io::read_pfm(&out).unwrap();
        assert_eq!((d.width, d.height), (96, 64));
        assert!(io::read_gray(dir.join("d.png")).is_ok());
        // Bad input: a clear error, not a panic.
        let e = run(Command::Match(MatchArgs {
            left: lp,
            right: dir.join("missing.png"),
            criterion: "c9".into(),
            window: 5,
            opts: paper_opts(),
            out: out.clone(),
            png: None,
            score: None,
        }));
        assert!(format!("{:#}", e.unwrap_err()).contains("c9"));
        // Eval against the map itself: everything validated is exact.
        run(Command::Eval(EvalArgs { disparity: out.clone(), truth: truth_opts(&out) })).unwrap();
        // Sweep: CSV and the two plots, readable as images.
        let sweep_dir = dir.join("sweep");
        run(Command::Sweep(SweepArgs {
            left: dir.join("l.png"),
            right: dir.join("r.png"),
            truth: truth_opts(&out),
            opts: paper_opts(),
            windows: vec![3, 5],
            out_dir: sweep_dir.clone(),
            name: "gen".into(),
        }))
        .unwrap();
        let csv = std::fs::read_to_string(sweep_dir.join("stereo-gen-sweep.csv")).unwrap();
        assert_eq!(csv.lines().count(), 1 + 4 * 2);
        for plot in ["stereo-gen-correlated.png", "stereo-gen-error.png"] {
            let img = io::read_gray(sweep_dir.join(plot)).unwrap();
            assert_eq!((img.width, img.height), (800, 520));
            assert!(img.data.iter().any(|&v| v < 128), "{plot} is blank");
            // The title is drawn in the band above the chart (20 px margin, 22 px text),
            // where nothing else is: dark pixels there are its glyphs.
            let title_ink = img.data[20 * 800..44 * 800].iter().filter(|&&v| v < 100).count();
            assert!(title_ink > 200, "{plot}: no title text ({title_ink} dark pixels)");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    fn truth_opts(truth: &Path) -> TruthOpts {
        TruthOpts { truth: truth.to_path_buf(), truth_scale: 1.0, mask: None, border: 4, k: 50, seed: 7 }
    }
}
