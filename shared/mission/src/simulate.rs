//! `vap simulate`: runs a whole mission as separate OS processes.
//!
//! From one scenario, the launcher allocates loopback ports for the two zenoh
//! networks, writes each process's configuration into the run folder, starts
//! the link emulator, orbiter-sim, the rover and the Earth station (each waits
//! for the one before to say `READY`), follows the mission until the Earth
//! station ends it (completion received, rejection, or timeout), stops every
//! process cleanly (SIGTERM, then SIGKILL after a grace period; Ctrl-C does the
//! same), and writes `summary.json`.
//!
//! Run folder:
//! - `scenario.toml`: the effective scenario, every default filled in;
//! - `config/<process>.toml`: what each process was given;
//! - `logs/<process>.log`: each process's log (stderr) and `logs/<process>.out` (stdout);
//! - `link-records.jsonl`, `earth-records.jsonl`: the raw records;
//! - `summary.json`: `scenario`, `link` (one record per message that crossed
//!   or tried to cross the link), `earth` (what Earth saw), `outcome`, `processes`.

use std::collections::BTreeMap;
use std::io::{BufRead as _, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::Duration;

use anyhow::{Context as _, bail};
use serde_json::{Value, json};
use vap_clock::{Clock as _, ClockConfig, ScaledClock, Stopwatch};
use vap_config::net::NetConfig;
use vap_config::{Common, EarthConfig, LinkProcessConfig, OrbiterConfig, RoverConfig, Scenario, SegmentConfig};

/// The processes of a run, in start order.
pub const PROCESSES: [&str; 4] = ["vap-link", "orbiter-sim", "rover", "earth-station"];

/// How to run a simulation.
#[derive(Clone, Debug)]
pub struct SimulateOptions {
    /// The scenario.
    pub scenario: Scenario,
    /// The run folder (created; must be empty or absent).
    pub out: PathBuf,
    /// Where the process binaries are.
    pub bin_dir: PathBuf,
    /// Print progress lines.
    pub progress: bool,
    /// Wall seconds to wait for each process to say READY.
    pub ready_timeout_s: f64,
}

/// What a run produced.
#[derive(Clone, Debug)]
pub struct RunResult {
    /// The run folder.
    pub out: PathBuf,
    /// The contents of `summary.json`.
    pub summary: Value,
}

struct Running {
    name: &'static str,
    child: Child,
    stdout_lines: mpsc::Receiver<String>,
}

/// A free loopback TCP port (bound then released; the OS does not hand it out again at once).
fn free_port() -> anyhow::Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").context("finding a free loopback port")?;
    Ok(l.local_addr()?.port())
}

/// Finds the process binaries: beside this executable, building them first
/// with cargo when `vap` itself was started by `cargo run`.
pub fn locate_binaries(progress: bool) -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe().context("locating the vap executable")?;
    let dir = exe.parent().context("the vap executable has no folder")?.to_path_buf();
    if let Ok(cargo) = std::env::var("CARGO") {
        let release = dir.file_name().is_some_and(|n| n == "release");
        let mut cmd = Command::new(cargo);
        cmd.arg("build");
        if release {
            cmd.arg("--release");
        }
        for p in ["rover", "earth-station", "orbiter-sim", "vap-link"] {
            cmd.args(["-p", p]);
        }
        if progress {
            eprintln!("vap simulate: building the segment binaries ({cmd:?})");
        }
        let status = cmd.status().context("running cargo to build the segment binaries")?;
        if !status.success() {
            bail!("building the segment binaries failed ({status})");
        }
    }
    for p in PROCESSES {
        if !dir.join(p).is_file() {
            bail!(
                "{} not found beside vap in {}: build them with `cargo build --release -p rover -p earth-station -p orbiter-sim -p vap-link`, or run `cargo run --release -p vap -- simulate`",
                p,
                dir.display()
            );
        }
    }
    Ok(dir)
}

fn spawn(name: &'static str, bin_dir: &Path, config: &Path, logs: &Path) -> anyhow::Result<Running> {
    let log = std::fs::File::create(logs.join(format!("{name}.log")))?;
    let mut cmd = Command::new(bin_dir.join(name));
    cmd.arg("--config").arg(config).stdin(Stdio::null()).stdout(Stdio::piped()).stderr(log);
    if std::env::var_os("RUST_LOG").is_none() {
        cmd.env("RUST_LOG", "info,zenoh=warn");
    }
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::process::CommandExt as _;
        // SAFETY: prctl is async-signal-safe; it only asks the kernel to send SIGTERM
        // to the child if the launcher dies, so no process is ever orphaned.
        unsafe {
            cmd.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                Ok(())
            });
        }
    }
    let mut child = cmd.spawn().with_context(|| format!("starting {}", bin_dir.join(name).display()))?;
    let stdout = child.stdout.take().context("child stdout")?;
    let (tx, rx) = mpsc::channel();
    let out_path = logs.join(format!("{name}.out"));
    std::thread::spawn(move || {
        let mut out = std::fs::File::create(out_path).ok();
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if let Some(f) = out.as_mut() {
                use std::io::Write as _;
                let _ = writeln!(f, "{line}");
            }
            if tx.send(line).is_err() {
                // Nobody listens any more; keep draining so the child never blocks.
            }
        }
    });
    Ok(Running { name, child, stdout_lines: rx })
}

fn wait_ready(r: &mut Running, timeout: Duration, stop: &AtomicBool) -> anyhow::Result<()> {
    let watch = Stopwatch::start();
    loop {
        if stop.load(Ordering::SeqCst) {
            bail!("interrupted while waiting for {}", r.name);
        }
        match r.stdout_lines.recv_timeout(Duration::from_millis(100)) {
            Ok(line) if line.starts_with("READY") => return Ok(()),
            Ok(_) => {}
            Err(mpsc::RecvTimeoutError::Timeout) => {
                if let Some(status) = r.child.try_wait()? {
                    bail!("{} exited before it was ready ({status}); see logs/{}.log", r.name, r.name);
                }
                if watch.elapsed() > timeout {
                    bail!("{} was not ready within {:.0} s; see logs/{}.log", r.name, timeout.as_secs_f64(), r.name);
                }
            }
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                bail!("{} closed its output before it was ready; see logs/{}.log", r.name, r.name)
            }
        }
    }
}

fn terminate(r: &mut Running, grace: Duration) -> anyhow::Result<Option<i32>> {
    if r.child.try_wait()?.is_none() {
        // SAFETY: kill(2) on our own child's pid; no memory is touched.
        unsafe {
            libc::kill(r.child.id() as i32, libc::SIGTERM);
        }
        let watch = Stopwatch::start();
        while r.child.try_wait()?.is_none() {
            if watch.elapsed() > grace {
                tracing::warn!(process = r.name, "did not stop on SIGTERM: killing it");
                r.child.kill()?;
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    Ok(r.child.wait()?.code())
}

fn read_jsonl(path: &Path) -> anyhow::Result<Vec<Value>> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
    };
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .enumerate()
        .map(|(i, l)| serde_json::from_str(l).with_context(|| format!("{}: line {}", path.display(), i + 1)))
        .collect()
}

/// Runs the mission. `stop` is raised by Ctrl-C.
pub fn simulate(opts: &SimulateOptions, stop: Arc<AtomicBool>) -> anyhow::Result<RunResult> {
    let s = &opts.scenario;
    if opts.out.exists() && std::fs::read_dir(&opts.out)?.next().is_some() {
        bail!("run folder {} exists and is not empty", opts.out.display());
    }
    let logs = opts.out.join("logs");
    let cfg_dir = opts.out.join("config");
    std::fs::create_dir_all(&logs).with_context(|| format!("creating {}", logs.display()))?;
    std::fs::create_dir_all(&cfg_dir)?;
    let run_dir = std::fs::canonicalize(&opts.out)?;
    std::fs::write(run_dir.join("scenario.toml"), s.to_toml_string())?;

    let ports: Vec<u16> = (0..5).map(|_| free_port()).collect::<anyhow::Result<_>>()?;
    let ep = |i: usize| NetConfig::loopback(ports[i]);
    let (earth_station, link_earth, rover, orbiter, link_mars) = (0, 1, 2, 3, 4);
    let member = |me: usize, network: &[usize]| NetConfig {
        listen: vec![ep(me)],
        connect: network.iter().filter(|&&o| o != me).map(|&o| ep(o)).collect(),
    };
    let earth_net = [earth_station, link_earth];
    let mars_net = [rover, orbiter, link_mars];

    let clock = ClockConfig::starting_now(s.clock.scale, 0.0);
    let common = Common { clock, seed: s.seed, run_dir: run_dir.clone() };
    let link_cfg = LinkProcessConfig {
        common: common.clone(),
        earth: member(link_earth, &earth_net),
        mars: member(link_mars, &mars_net),
        link: s.link.clone(),
        stats_period_s: s.rover.telemetry_period_s.min(10.0),
    };
    let orbiter_cfg = OrbiterConfig {
        common: common.clone(),
        net: member(orbiter, &mars_net),
        orbiter: s.orbiter,
        world: s.world,
        rover: s.rover,
    };
    let rover_cfg = RoverConfig { common: common.clone(), net: member(rover, &mars_net), rover: s.rover };
    let earth_cfg = EarthConfig {
        common,
        net: member(earth_station, &earth_net),
        teleprogram: s.teleprogram.clone(),
        upload_at_s: s.earth.upload_at_s,
        timeout_s: s.mission.timeout_s,
        linger_s: s.mission.linger_s,
    };
    let write = |name: &str, text: Result<String, String>| -> anyhow::Result<PathBuf> {
        let p = cfg_dir.join(format!("{name}.toml"));
        std::fs::write(&p, text.map_err(|e| anyhow::anyhow!("writing the {name} configuration: {e}"))?)?;
        Ok(std::fs::canonicalize(p)?)
    };
    let configs = [
        write("vap-link", link_cfg.to_toml_string())?,
        write("orbiter-sim", orbiter_cfg.to_toml_string())?,
        write("rover", rover_cfg.to_toml_string())?,
        write("earth-station", earth_cfg.to_toml_string())?,
    ];

    let mission_clock = ScaledClock::new(clock)?;
    let wall = Stopwatch::start();
    let mut running: Vec<Running> = Vec::new();
    // Start all four at once (each waits for the link on its own network), then
    // wait for every READY line, in start order.
    let started = (|| -> anyhow::Result<()> {
        for (name, cfg) in PROCESSES.into_iter().zip(&configs) {
            running.push(spawn(name, &opts.bin_dir, cfg, &logs)?);
        }
        for r in running.iter_mut() {
            wait_ready(r, Duration::from_secs_f64(opts.ready_timeout_s), &stop)?;
            if opts.progress {
                eprintln!("  {:>14}  {} ready", mission_clock.now().to_string(), r.name);
            }
        }
        Ok(())
    })();

    let mut outcome = Value::Null;
    if started.is_ok() {
        // Follow the mission until the Earth station ends it.
        let mut last_progress = Stopwatch::start();
        let earth_records = run_dir.join("earth-records.jsonl");
        let earth = running.last_mut().context("no earth-station")?;
        loop {
            if stop.load(Ordering::SeqCst) {
                eprintln!("vap simulate: interrupted: stopping every process");
                outcome = json!({ "outcome": "interrupted" });
                break;
            }
            while let Ok(line) = earth.stdout_lines.try_recv() {
                if let Some(o) = line.strip_prefix("OUTCOME ") {
                    outcome = serde_json::from_str(o).unwrap_or(Value::String(o.to_string()));
                }
            }
            if earth.child.try_wait()?.is_some() {
                // Take the last lines.
                std::thread::sleep(Duration::from_millis(50));
                while let Ok(line) = earth.stdout_lines.try_recv() {
                    if let Some(o) = line.strip_prefix("OUTCOME ") {
                        outcome = serde_json::from_str(o).unwrap_or(Value::String(o.to_string()));
                    }
                }
                break;
            }
            if opts.progress && last_progress.elapsed() > Duration::from_secs(2) {
                last_progress = Stopwatch::start();
                let recs = read_jsonl(&earth_records).unwrap_or_default();
                let last = recs.iter().rev().find(|r| {
                    r["kind"] == "task_event" || r["kind"] == "teleprogram_ack" || r["kind"] == "teleprogram_upload"
                });
                let what = last.map(describe_record).unwrap_or_else(|| "waiting for the upload".into());
                eprintln!("  {:>14}  {} records on Earth; last: {what}", mission_clock.now().to_string(), recs.len());
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    // Stop in reverse order, the link last, so that nothing in flight is unaccounted for.
    let mut exits = BTreeMap::new();
    for r in running.iter_mut().rev() {
        let code = terminate(r, Duration::from_secs(10))?;
        exits.insert(r.name, code);
    }
    started?;

    let link: Vec<Value> = read_jsonl(&run_dir.join("link-records.jsonl"))?;
    let earth: Vec<Value> = read_jsonl(&run_dir.join("earth-records.jsonl"))?;
    let summary = json!({
        "scenario": s,
        "outcome": outcome,
        "wall_s": wall.elapsed_s(),
        "mission_end_s": mission_clock.now().as_secs_f64(),
        "processes": exits,
        "link": link,
        "earth": earth,
    });
    let path = run_dir.join("summary.json");
    std::fs::write(&path, serde_json::to_string_pretty(&summary)?)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(RunResult { out: run_dir, summary })
}

fn describe_record(r: &Value) -> String {
    let t = r["received_s"].as_f64().or(r["sent_s"].as_f64()).unwrap_or(0.0);
    let body = &r["body"];
    let what = match r["kind"].as_str() {
        Some("task_event") => {
            let ev = &body["TaskEvent"];
            format!("task {} {}", ev["task_id"].as_str().unwrap_or(""), event_name(&ev["event"]))
        }
        Some("teleprogram_ack") => format!("acknowledgement {}", event_name(&body["TeleprogramAck"]["outcome"])),
        Some("teleprogram_upload") => "teleprogram uploaded".to_string(),
        Some(k) => k.to_string(),
        None => "?".into(),
    };
    format!("{what} (T+{t:.0} s)")
}

fn event_name(v: &Value) -> String {
    match v {
        Value::String(s) => s.clone(),
        Value::Object(m) => m.keys().next().cloned().unwrap_or_default(),
        _ => String::new(),
    }
}

/// The short human summary printed at the end of a run.
pub fn human_summary(r: &RunResult) -> String {
    let s = &r.summary;
    let mut out = String::new();
    let link = s["link"].as_array().cloned().unwrap_or_default();
    let count = |dir: &str| link.iter().filter(|l| l["direction"] == dir).count();
    let delivered = |dir: &str| link.iter().filter(|l| l["direction"] == dir && !l["delivered_s"].is_null()).count();
    let bytes =
        |dir: &str| link.iter().filter(|l| l["direction"] == dir).filter_map(|l| l["bytes"].as_u64()).sum::<u64>();
    out.push_str(&format!(
        "mission {:?} (seed {})\n",
        s["scenario"]["name"].as_str().unwrap_or("?"),
        s["scenario"]["seed"]
    ));
    out.push_str(&format!("  outcome: {}\n", s["outcome"]));
    out.push_str(&format!(
        "  mission time {:.0} s in {:.1} s of wall time\n",
        s["mission_end_s"].as_f64().unwrap_or(0.0),
        s["wall_s"].as_f64().unwrap_or(0.0)
    ));
    for dir in ["uplink", "downlink"] {
        out.push_str(&format!(
            "  {dir:>8}: {} messages ({} bytes), {} delivered\n",
            count(dir),
            bytes(dir),
            delivered(dir)
        ));
    }
    let dropped: Vec<_> = link.iter().filter(|l| !l["dropped"].is_null()).collect();
    if !dropped.is_empty() {
        out.push_str(&format!("  not delivered: {}\n", dropped.len()));
    }
    if let Some(up) = link.iter().find(|l| l["kind"] == "teleprogram_upload" && !l["delivered_s"].is_null()) {
        out.push_str(&format!(
            "  teleprogram: sent T+{:.1} s, on board T+{:.1} s (light time {:.0} s)\n",
            up["sent_s"].as_f64().unwrap_or(0.0),
            up["delivered_s"].as_f64().unwrap_or(0.0),
            up["light_time_s"].as_f64().unwrap_or(0.0)
        ));
    }
    out.push_str(&format!("  run folder: {}\n", r.out.display()));
    out
}
