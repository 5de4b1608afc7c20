//! `vap simulate`: runs a whole mission as separate OS processes.
//!
//! From one scenario, the launcher writes each process's configuration into
//! the run folder and starts the processes in turn, each listening on a port
//! the OS gives it (port 0) and reporting it on a `LISTENING` line, so that
//! two runs on one machine can never meet:
//! 1. the link emulator, alone on both networks (then the recorder, unless off);
//! 2. orbiter-sim (connecting to the link's Mars listener);
//! 3. the rover, connecting to the link and to orbiter-sim on Mars;
//! 4. once the rover is ready (subscribed to the uplink), the Earth station
//!    (connecting to the link's Earth listener): an upload due early can never
//!    reach a rover not yet listening; and what comes down before the station
//!    is there (the orbiter's pair) waits for it at the link (its presence
//!    token, `vap_protocol::keys::EARTH_STATION_PRESENT`);
//!
//! then it waits for every `READY` line and follows the mission:
//! - the Earth station prints `OUTCOME <json>` once the outcome is known
//!   (completion or rejection received, or the mission's timeout);
//! - `mission.linger_s` later the mission ends: the launcher stops the rover
//!   and orbiter-sim, so nothing new enters the link;
//! - the link reports `IN_FLIGHT <n>`; the launcher waits until it has
//!   delivered everything (at most `mission.drain_max_s` of mission time), then
//!   stops the Earth station and the link. Nothing sent before the end is
//!   missing from the record, unless the drain limit cut it (then it is
//!   recorded as `in_flight_at_stop`);
//! - a process that exits before its time stops the mission at once, named in
//!   the summary's `failure`; Ctrl-C stops everything (SIGTERM, then SIGKILL
//!   after a grace period);
//! - a `[[restart]]` of the scenario (fault injection) kills the segment it
//!   names with SIGKILL at its mission time and starts it again `down_s`
//!   later with the same configuration, its log and output appended to; the
//!   restarted process listens on new ports: `operator.json` is written again
//!   with a restarted Earth station's new API URL as soon as it prints it, and
//!   `endpoints.json` once the process is ready.
//!
//! Run folder:
//! - `scenario.toml`: the effective scenario, every default filled in;
//! - `config/<process>.toml`: what each process was given;
//! - `calibration/`: the rover's mast calibrated on the two-plane target before
//!   the mission ([`crate::mast_calibration`]: images, marks, camera files, errors);
//! - `endpoints.json`: where each process of each network listens (for outside
//!   observers), written once every process has reported it (and again when a
//!   restarted one is ready), with the Earth station's web API under `api`;
//! - `operator.json`: the API's `url`, `operator_token` and `viewer_token`
//!   (fresh for every run, like the operator key in the Earth station's and the
//!   rover's configuration), written once every process is ready; in operator
//!   mode ([`SimulateOptions::operator`]) nothing goes up until an operator
//!   uploads through the API or its console at that `url`;
//! - `logs/<process>.log`: each process's log (stderr) and `logs/<process>.out` (stdout);
//! - `link-records.jsonl`, `earth-records.jsonl`: the raw records;
//! - `summary.json`: `scenario`, `outcome`, `failure`, `end`, `link` (one
//!   record per message that crossed or tried to cross the link), `earth`
//!   (what Earth saw), `processes`, `endpoints`.

use std::collections::BTreeMap;
use std::io::{BufRead as _, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::Duration;

use anyhow::{Context as _, bail};
use serde_json::Value;
use vap_clock::{Clock as _, ClockConfig, MissionTime, ScaledClock, Stopwatch};
use vap_config::net::NetConfig;
use vap_config::{
    ApiSection, Common, EarthConfig, LinkProcessConfig, OrbiterConfig, ProcessLine, RecorderConfig, RoverConfig,
    Scenario, SegmentConfig,
};
use vap_record::{
    EarthRecord, EndInfo, Evaluation, LinkRecord, MapEvent, MapState, Outcome, PlanEvent, Summary, read_jsonl,
};

/// The processes of a run, in start order: the link, the recorder (an observer
/// of both networks, unless the run is not recorded), then the segments. Each
/// is the binary of the workspace package of the same name.
pub const PROCESSES: [&str; 5] = ["vap-link", "vap-recorder", "orbiter-sim", "rover", "earth-station"];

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
    /// Record both networks into `mission.mcap` (start `vap-recorder`).
    pub record: bool,
    /// Operator mode: no automatic upload; the Earth station waits (up to the
    /// scenario's timeout) for an operator to plan and upload through its API
    /// and console (`operator.json` says where, with the tokens).
    pub operator: bool,
}

/// What a run produced.
#[derive(Clone, Debug)]
pub struct RunResult {
    /// The run folder.
    pub out: PathBuf,
    /// What `summary.json` holds.
    pub summary: Summary,
    /// What `evaluation.json` holds (the run's products against the truth).
    pub evaluation: Evaluation,
}

/// How a run went, for the exit status of `vap simulate`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// The program completed with no failed task, and every process exited 0.
    Success,
    /// The processes ran to the end, but the mission did not succeed (rejected,
    /// timed out, interrupted, or tasks failed).
    MissionFailed(String),
    /// A process failed: exited early, or with a non-zero status.
    ProcessFailed(String),
}

impl Verdict {
    /// The exit status of `vap simulate`: 0, 2 (mission) or 3 (process).
    pub fn exit_code(&self) -> i32 {
        match self {
            Verdict::Success => 0,
            Verdict::MissionFailed(_) => 2,
            Verdict::ProcessFailed(_) => 3,
        }
    }
}

impl RunResult {
    /// How the run went.
    pub fn verdict(&self) -> Verdict {
        verdict_of(&self.summary)
    }

    /// The summary as JSON (`summary.json`), with the evaluation under `evaluation`.
    pub fn to_json(&self) -> Value {
        let mut v = self.summary.to_json();
        v["evaluation"] = serde_json::to_value(&self.evaluation).unwrap_or(Value::Null);
        v
    }
}

/// The verdict of a run's summary.
pub fn verdict_of(summary: &Summary) -> Verdict {
    if let Some(f) = &summary.failure {
        return Verdict::ProcessFailed(f.clone());
    }
    let bad: Vec<String> = summary
        .processes
        .iter()
        .filter(|(_, code)| **code != Some(0))
        .map(|(name, code)| match code {
            Some(c) => format!("{name} exited with status {c}"),
            None => format!("{name} was killed by a signal"),
        })
        .collect();
    if !bad.is_empty() {
        return Verdict::ProcessFailed(bad.join(", "));
    }
    match &summary.outcome {
        Some(Outcome::Completed { failed: 0, .. }) => Verdict::Success,
        Some(Outcome::Completed { failed, .. }) => Verdict::MissionFailed(format!("{failed} task(s) failed")),
        Some(other) => Verdict::MissionFailed(format!("outcome {}", outcome_text(other))),
        None => Verdict::MissionFailed("no outcome".into()),
    }
}

/// An outcome as its JSON (the `OUTCOME` line's form).
fn outcome_text(o: &Outcome) -> String {
    serde_json::to_string(o).unwrap_or_else(|_| format!("{o:?}"))
}

struct Running {
    name: &'static str,
    /// Its configuration file (a restart starts it again with the same).
    config: PathBuf,
    child: Child,
    stdout_lines: mpsc::Receiver<String>,
    /// The endpoints it reported, by network.
    listening: BTreeMap<String, Vec<String>>,
    /// The web API's URL it reported (the Earth station's `API` line).
    api: Vec<String>,
    ready: bool,
    /// Lines read while waiting for something else, to be looked at later.
    backlog: Vec<ProcessLine>,
}

/// The cargo command that builds the segment binaries (`--release` when
/// `release`), with the same `--locked`ness, target folder and manifest as the
/// cargo that is running us, so that it reuses what that build compiled.
pub fn segments_build_command(cargo: &std::ffi::OsStr, release: bool) -> Command {
    let mut cmd = Command::new(cargo);
    cmd.arg("build");
    if release {
        cmd.arg("--release");
    }
    for p in PROCESSES {
        cmd.args(["-p", p]);
    }
    // Run from the workspace (the manifest this crate was built from), so that
    // `cargo run --manifest-path .../Cargo.toml` from elsewhere builds the same
    // workspace into the same target folder.
    cmd.arg("--manifest-path").arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("../../Cargo.toml"));
    cmd
}

/// Finds the process binaries: beside this executable, building them first
/// with cargo when `vap` itself was started by `cargo run`.
pub fn locate_binaries(progress: bool) -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe().context("locating the vap executable")?;
    let dir = exe.parent().context("the vap executable has no folder")?.to_path_buf();
    if let Some(cargo) = std::env::var_os("CARGO") {
        let release = dir.file_name().is_some_and(|n| n == "release");
        let mut cmd = segments_build_command(&cargo, release);
        // The same target folder as the build that made us: `target/<profile>/vap`.
        if let Some(target) = dir.parent() {
            cmd.env("CARGO_TARGET_DIR", target);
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
                "{} not found beside vap in {}: build them with `cargo build --release -p rover -p earth-station -p orbiter-sim -p vap-link -p vap-recorder`, or run `cargo run --release -p vap -- simulate`",
                p,
                dir.display()
            );
        }
    }
    Ok(dir)
}

/// Opens a log file to append to (a restarted process goes on with its logs).
fn append_to(path: &Path) -> std::io::Result<std::fs::File> {
    std::fs::OpenOptions::new().create(true).append(true).open(path)
}

fn spawn(name: &'static str, bin_dir: &Path, config: &Path, logs: &Path) -> anyhow::Result<Running> {
    let log = append_to(&logs.join(format!("{name}.log")))?;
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
        let mut out = append_to(&out_path).ok();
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
    Ok(Running {
        name,
        config: config.to_path_buf(),
        child,
        stdout_lines: rx,
        listening: BTreeMap::new(),
        api: Vec::new(),
        ready: false,
        backlog: Vec::new(),
    })
}

impl Running {
    /// Reads lines until `done` says so, keeping the `LISTENING` and `READY`
    /// facts and putting every other line in the backlog. Fails if the process
    /// exits, closes its output, the launcher is interrupted, or `timeout` passes.
    fn wait_until(
        &mut self,
        what: &str,
        timeout: Duration,
        stop: &AtomicBool,
        done: impl Fn(&Running) -> bool,
    ) -> anyhow::Result<()> {
        let watch = Stopwatch::start();
        while !done(self) {
            if stop.load(Ordering::SeqCst) {
                bail!("interrupted while waiting for {} to be {what}", self.name);
            }
            match self.stdout_lines.recv_timeout(Duration::from_millis(100)) {
                Ok(line) => self.take_line(line),
                Err(mpsc::RecvTimeoutError::Timeout) => {
                    if let Some(status) = self.child.try_wait()? {
                        bail!("{} exited before it was {what} ({status}); see logs/{}.log", self.name, self.name);
                    }
                    if watch.elapsed() > timeout {
                        bail!(
                            "{} was not {what} within {:.0} s; see logs/{}.log",
                            self.name,
                            timeout.as_secs_f64(),
                            self.name
                        );
                    }
                }
                Err(mpsc::RecvTimeoutError::Disconnected) => {
                    bail!("{} closed its output before it was {what}; see logs/{}.log", self.name, self.name)
                }
            }
        }
        Ok(())
    }

    fn take_line(&mut self, line: String) {
        match ProcessLine::parse(&line) {
            ProcessLine::Listening { network, endpoints } => {
                self.listening.insert(network, endpoints);
            }
            ProcessLine::Ready { .. } => self.ready = true,
            ProcessLine::Api(url) => self.api = vec![url],
            other => self.backlog.push(other),
        }
    }

    /// Every line that arrived since the last call (backlog first).
    fn lines(&mut self) -> Vec<ProcessLine> {
        let mut out = std::mem::take(&mut self.backlog);
        while let Ok(line) = self.stdout_lines.try_recv() {
            self.take_line(line);
            out.append(&mut self.backlog);
        }
        out
    }

    fn endpoints(&self, network: &str) -> anyhow::Result<Vec<String>> {
        self.listening.get(network).cloned().with_context(|| format!("{} reported no {network} listener", self.name))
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

/// Where the mission is, as the launcher follows it.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Phase {
    /// Waiting for the Earth station's outcome.
    Running,
    /// The outcome is known; the segments run until the end of the mission.
    Lingering { end: MissionTime },
    /// The rover and orbiter-sim are stopped; the link delivers what it holds.
    Draining { end: MissionTime, limit: MissionTime },
}

/// Wall seconds between two writes of the recorder's chunk to `mission.mcap`
/// (at most what a recording killed mid-run loses).
const RECORDER_FLUSH_WALL_S: f64 = 2.0;

/// Wall time given to a message already handed over (by a process that just
/// stopped, or by the link to the Earth station) to cross the loopback.
const SETTLE: Duration = Duration::from_millis(300);

fn write_config(cfg_dir: &Path, name: &str, text: Result<String, String>) -> anyhow::Result<PathBuf> {
    let p = cfg_dir.join(format!("{name}.toml"));
    std::fs::write(&p, text.map_err(|e| anyhow::anyhow!("writing the {name} configuration: {e}"))?)
        .with_context(|| format!("writing {}", p.display()))?;
    Ok(std::fs::canonicalize(p)?)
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
    // The pre-mission set-up: the rover's mast calibrated on the two-plane target.
    let calibration = crate::mast_calibration::calibrate_for_run(&run_dir)?;
    if opts.progress {
        eprintln!("  {}", calibration.describe());
    }
    // What the rover knows of its mast: the calibrated cameras on the head of its design.
    let mast_cameras = run_dir.join("mast-cameras.json");
    vap_mapping::mast::MastCameras::from_rover_frame(
        "calibration",
        vap_terrain::MastConfig::default().head_body_m,
        &calibration.rover_from_camera(),
    )?
    .write(&mast_cameras)?;

    let any_port = || vec![NetConfig::ANY_LOOPBACK_PORT.to_string()];
    let clock = ClockConfig::starting_now(s.clock.scale, 0.0);
    let common = Common { clock, seed: s.seed, run_dir: run_dir.clone() };
    let secrets = RunSecrets::generate();
    let ready_timeout = Duration::from_secs_f64(opts.ready_timeout_s);
    let mission_clock = ScaledClock::new(clock)?;
    let wall = Stopwatch::start();
    let mut running: Vec<Running> = Vec::new();

    // Start in turn: each process's connect list names listeners already bound.
    let started = (|| -> anyhow::Result<()> {
        let link_cfg = LinkProcessConfig {
            common: common.clone(),
            earth: NetConfig { listen: any_port(), connect: vec![] },
            mars: NetConfig { listen: any_port(), connect: vec![] },
            link: s.link.clone(),
            stats_period_s: s.rover.telemetry_period_s.min(10.0),
        };
        let path = write_config(&cfg_dir, "vap-link", link_cfg.to_toml_string())?;
        running.push(spawn("vap-link", &opts.bin_dir, &path, &logs)?);
        running[0].wait_until("listening", ready_timeout, &stop, |r| r.listening.len() == 2)?;
        let (link_earth, link_mars) = (running[0].endpoints("earth")?, running[0].endpoints("mars")?);
        if opts.record {
            // The recorder first, so that it hears the segments from their start; it
            // connects to the link on each network and finds the others by gossip. It
            // listens on nothing: no segment ever connects to it (nor waits for it).
            let recorder_cfg = RecorderConfig {
                common: common.clone(),
                earth: NetConfig { listen: vec![], connect: link_earth.clone() },
                mars: NetConfig { listen: vec![], connect: link_mars.clone() },
                flush_period_s: RECORDER_FLUSH_WALL_S * s.clock.scale,
            };
            let path = write_config(&cfg_dir, "vap-recorder", recorder_cfg.to_toml_string())?;
            running.push(spawn("vap-recorder", &opts.bin_dir, &path, &logs)?);
            running[1].wait_until("ready", ready_timeout, &stop, |r| r.ready)?;
        }

        let orbiter_cfg = OrbiterConfig {
            common: common.clone(),
            net: NetConfig { listen: any_port(), connect: link_mars.clone() },
            orbiter: s.orbiter,
            world: s.world,
            rover: s.rover,
        };
        let path = write_config(&cfg_dir, "orbiter-sim", orbiter_cfg.to_toml_string())?;
        running.push(spawn("orbiter-sim", &opts.bin_dir, &path, &logs)?);
        let earth_cfg = EarthConfig {
            common: common.clone(),
            net: NetConfig { listen: any_port(), connect: link_earth },
            teleprogram: s.teleprogram.clone(),
            earth: s.earth.clone(),
            rover_start: s.rover.start,
            link: s.link.clone(),
            timeout_s: s.mission.timeout_s,
            operator_key: secrets.key.secret_hex(),
            api: secrets.api.clone(),
            operator_mode: opts.operator,
        };
        let earth_path = write_config(&cfg_dir, "earth-station", earth_cfg.to_toml_string())?;
        let orbiter = running.len() - 1;
        running[orbiter].wait_until("listening", ready_timeout, &stop, |r| r.listening.contains_key("mars"))?;
        let mut rover_connect = link_mars;
        rover_connect.extend(running[orbiter].endpoints("mars")?);
        let rover_cfg = RoverConfig {
            common: common.clone(),
            net: NetConfig { listen: any_port(), connect: rover_connect },
            rover: s.rover,
            operator_public_key: secrets.key.public().to_hex(),
            mast_cameras: Some(mast_cameras.clone()),
        };
        let path = write_config(&cfg_dir, "rover", rover_cfg.to_toml_string())?;
        running.push(spawn("rover", &opts.bin_dir, &path, &logs)?);
        // The rover is subscribed to the uplink before the Earth station can send
        // anything up: an upload due early would otherwise reach a rover not yet there.
        let rover = running.len() - 1;
        running[rover].wait_until("ready", ready_timeout, &stop, |r| r.ready)?;
        running.push(spawn("earth-station", &opts.bin_dir, &earth_path, &logs)?);
        // Every segment listens; the recorder, already ready, listens on nothing.
        for r in running.iter_mut() {
            r.wait_until("listening", ready_timeout, &stop, |r| !r.listening.is_empty() || r.ready)?;
        }
        write_endpoints(&run_dir, &running)?;
        for r in running.iter_mut() {
            r.wait_until("ready", ready_timeout, &stop, |r| r.ready)?;
            if opts.progress {
                eprintln!("  {:>14}  {} ready", mission_clock.now().to_string(), r.name);
            }
        }
        let earth = running.iter().find(|r| r.name == "earth-station").context("the earth station runs")?;
        let url = earth.api.first().context("earth-station reported no API line")?;
        write_operator_file(&run_dir, url, &secrets.api)?;
        if opts.progress {
            eprintln!("  {:>14}  operator API at {url} (tokens in operator.json)", mission_clock.now().to_string());
        }
        if opts.progress && opts.operator {
            eprintln!(
                "  {:>14}  operator mode: nothing goes up until you upload; the console: {}\n  {:>14}  (waiting up to the mission's timeout, T+{:.0} s)",
                mission_clock.now().to_string(),
                console_url(url, &secrets.api.operator_token),
                "",
                s.mission.timeout_s
            );
        }
        Ok(())
    })();

    let mut outcome: Option<Outcome> = None;
    // A process that could not start, or exited early, fails the run: said in the summary.
    let mut failure: Option<String> = started.as_ref().err().map(|e| format!("{e:#}"));
    let mut end_info: Option<EndInfo> = None;
    // Exit codes of the processes stopped during the mission (the Mars side, at its end).
    let mut exits: BTreeMap<&'static str, Option<i32>> = BTreeMap::new();
    if started.is_ok() {
        let index = |name: &str| running.iter().position(|r| r.name == name).expect("every process is running");
        let (link, orbiter, rover, earth) =
            (index("vap-link"), index("orbiter-sim"), index("rover"), index("earth-station"));
        let mut phase = Phase::Running;
        let mut in_flight: Option<u64> = None;
        let mut last_progress = Stopwatch::start();
        let mut settle_since: Option<Stopwatch> = None;
        let earth_records = run_dir.join(vap_record::EARTH_RECORDS);
        let outcome_deadline = Duration::from_secs_f64(30.0);
        let mut outcome_overdue: Option<Stopwatch> = None;
        // The scenario's restarts, by time: killed (and when it comes back) or not yet.
        let mut restarts: Vec<(&vap_config::scenario::Restart, Option<MissionTime>)> =
            s.restarts.iter().map(|r| (r, None)).collect();
        restarts.sort_by(|a, b| a.0.at_s.total_cmp(&b.0.at_s));
        let mut down: Vec<&'static str> = Vec::new();
        loop {
            if stop.load(Ordering::SeqCst) {
                eprintln!("vap simulate: interrupted: stopping every process");
                if outcome.is_none() {
                    outcome = Some(Outcome::Interrupted);
                }
                break;
            }
            let mut unreadable = None;
            for line in running[earth].lines() {
                if let ProcessLine::Outcome(o) = line {
                    match serde_json::from_str::<Outcome>(&o) {
                        Ok(parsed) => outcome = Some(parsed),
                        Err(e) => {
                            unreadable =
                                Some(format!("earth-station printed an outcome that does not parse ({e}): {o}"));
                            continue;
                        }
                    }
                    if phase == Phase::Running {
                        let end = mission_clock.now() + vap_clock::MissionDuration::from_secs_f64(s.mission.linger_s);
                        phase = Phase::Lingering { end };
                        if opts.progress {
                            eprintln!("  {:>14}  outcome on Earth: {o}", mission_clock.now().to_string());
                        }
                    }
                }
            }
            for line in running[link].lines() {
                if let ProcessLine::InFlight(n) = line {
                    in_flight = Some(n);
                }
            }
            if let Some(f) = unreadable {
                failure = Some(f);
                break;
            }
            // Fault injection: kill, and start again once its time down has passed.
            if !matches!(phase, Phase::Draining { .. }) {
                let now = mission_clock.now();
                for (restart, back_at) in restarts.iter_mut() {
                    let i = if restart.process == "rover" { rover } else { earth };
                    match *back_at {
                        None if now.as_secs_f64() >= restart.at_s => {
                            running[i].child.kill()?;
                            running[i].child.wait()?;
                            down.push(running[i].name);
                            *back_at = Some(now + vap_clock::MissionDuration::from_secs_f64(restart.down_s));
                            if opts.progress {
                                eprintln!(
                                    "  {:>14}  {} killed (SIGKILL), as a crash would",
                                    now.to_string(),
                                    restart.process
                                );
                            }
                        }
                        Some(at) if now >= at && down.contains(&running[i].name) => {
                            let name = running[i].name;
                            let config = running[i].config.clone();
                            running[i] = spawn(name, &opts.bin_dir, &config, &logs)?;
                            restarted_on_new_ports(&mut running, i, &run_dir, &secrets.api, ready_timeout, &stop)?;
                            down.retain(|n| *n != name);
                            if opts.progress {
                                eprintln!("  {:>14}  {name} started again and ready", mission_clock.now().to_string());
                            }
                        }
                        _ => {}
                    }
                }
            }
            // A process that exits before the launcher stops it fails the mission.
            let mut early = None;
            for r in running.iter_mut() {
                if exits.contains_key(r.name) || down.contains(&r.name) {
                    continue;
                }
                if let Some(status) = r.child.try_wait()? {
                    early = Some(format!("{} exited early ({status}); see logs/{}.log", r.name, r.name));
                    break;
                }
            }
            if let Some(f) = early {
                if opts.progress {
                    eprintln!("vap simulate: {f}: stopping the mission");
                }
                failure = Some(f);
                break;
            }
            let now = mission_clock.now();
            match phase {
                Phase::Running => {
                    // The Earth station announces a timeout itself at `timeout_s`; past that it is overdue.
                    if now.as_secs_f64() > s.mission.timeout_s {
                        let watch = outcome_overdue.get_or_insert_with(Stopwatch::start);
                        if watch.elapsed() > outcome_deadline {
                            failure = Some("earth-station reported no outcome by the mission's timeout".into());
                            break;
                        }
                    }
                }
                Phase::Lingering { end } if now >= end => {
                    // The end of the mission: nothing new enters the link from now on.
                    for i in [rover, orbiter] {
                        let code = terminate(&mut running[i], Duration::from_secs(10))?;
                        exits.insert(running[i].name, code);
                    }
                    let limit = end + vap_clock::MissionDuration::from_secs_f64(s.mission.drain_max_s);
                    phase = Phase::Draining { end, limit };
                    settle_since = Some(Stopwatch::start());
                    if opts.progress {
                        eprintln!(
                            "  {:>14}  end of mission: rover and orbiter-sim stopped, draining the link",
                            now.to_string()
                        );
                    }
                }
                Phase::Lingering { .. } => {}
                Phase::Draining { end, limit } => {
                    let settled = settle_since.as_ref().is_some_and(|w| w.elapsed() > SETTLE);
                    let drained = settled && in_flight == Some(0);
                    if drained || now >= limit {
                        // Let the last deliveries reach the Earth station's recorder.
                        std::thread::sleep(SETTLE);
                        end_info = Some(EndInfo {
                            mission_end_s: end.as_secs_f64(),
                            drained,
                            drain_s: (now - end).as_secs_f64(),
                            in_flight_at_stop: in_flight,
                        });
                        break;
                    }
                }
            }
            if opts.progress && last_progress.elapsed() > Duration::from_secs(2) {
                last_progress = Stopwatch::start();
                // The file may end in a line being written: then no progress line this time.
                let recs = read_jsonl::<EarthRecord>(&earth_records).unwrap_or_default();
                let what =
                    recs.iter().rev().find_map(describe_record).unwrap_or_else(|| "waiting for the upload".into());
                let draining = match (phase, in_flight) {
                    (Phase::Draining { .. }, Some(n)) => format!("; {n} messages still on the link"),
                    _ => String::new(),
                };
                eprintln!("  {:>14}  {} records on Earth; last: {what}{draining}", now.to_string(), recs.len());
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    // Stop what is left in reverse start order, the link last, so that nothing
    // in flight is unaccounted for.
    for r in running.iter_mut().rev() {
        if exits.contains_key(r.name) {
            continue;
        }
        let code = terminate(r, Duration::from_secs(10))?;
        exits.insert(r.name, code);
    }
    if let Some(f) = &failure {
        tracing::warn!(failure = %f, "the run failed");
    }

    let endpoints = endpoints_by_network(&running)
        .into_iter()
        .map(|(network, eps)| (network.to_string(), eps.into_iter().map(|(p, e)| (p.to_string(), e.clone())).collect()))
        .collect();
    let link: Vec<LinkRecord> = read_jsonl(&run_dir.join(vap_record::LINK_RECORDS))?;
    let earth: Vec<EarthRecord> = read_jsonl(&run_dir.join(vap_record::EARTH_RECORDS))?;
    let summary = Summary {
        scenario: s.clone(),
        outcome,
        failure,
        end: end_info,
        wall_s: wall.elapsed_s(),
        mission_end_s: mission_clock.now().as_secs_f64(),
        processes: exits.into_iter().map(|(p, c)| (p.to_string(), c)).collect(),
        endpoints,
        recorded: opts.record,
        link,
        earth,
    };
    let path = run_dir.join(vap_record::SUMMARY);
    std::fs::write(&path, serde_json::to_string_pretty(&summary)?)
        .with_context(|| format!("writing {}", path.display()))?;
    // Against the truth, outside every segment.
    let evaluation = crate::evaluation::evaluate_run(s, &run_dir)
        .and_then(|v| serde_json::from_value::<Evaluation>(v).context("the evaluation's own record"))
        .unwrap_or_else(|e| Evaluation { error: Some(format!("{e:#}")), ..Evaluation::default() });
    let path = run_dir.join(Evaluation::FILE);
    std::fs::write(&path, serde_json::to_string_pretty(&evaluation)?)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(RunResult { out: run_dir, summary, evaluation })
}

/// Where every process listens: `{ "<network>": { "<process>": ["tcp/127.0.0.1:port", ...] } }`
/// (the form of `endpoints.json` and of the summary's `endpoints`).
fn endpoints_by_network(running: &[Running]) -> BTreeMap<&str, BTreeMap<&'static str, &Vec<String>>> {
    let mut by_network: BTreeMap<&str, BTreeMap<&'static str, &Vec<String>>> = BTreeMap::new();
    for r in running {
        for (network, eps) in &r.listening {
            by_network.entry(network.as_str()).or_default().insert(r.name, eps);
        }
        if !r.api.is_empty() {
            by_network.entry("api").or_default().insert(r.name, &r.api);
        }
    }
    by_network
}

/// The run's secrets, fresh from the operating system's randomness for every
/// run: the operator key (the Earth station signs with it, the rover is given
/// its public half) and the API's two bearer tokens.
struct RunSecrets {
    key: vap_protocol::signing::OperatorKey,
    api: ApiSection,
}

impl RunSecrets {
    fn generate() -> RunSecrets {
        let token = || hex_string(&rand::random::<[u8; 32]>());
        RunSecrets {
            key: vap_protocol::signing::OperatorKey::from_secret_bytes(rand::random()),
            api: ApiSection { operator_token: token(), viewer_token: token() },
        }
    }
}

fn hex_string(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The console's address with the operator's token in its fragment (a fragment
/// never leaves the browser: the page reads it and sends it as a bearer token).
pub fn console_url(api_url: &str, operator_token: &str) -> String {
    format!("{api_url}/#token={operator_token}")
}

/// A process of the run started again (a `[[restart]]`) listens on new ports:
/// waits until it is ready, rewriting `operator.json` as soon as a restarted
/// Earth station prints its new API line, then `endpoints.json`.
fn restarted_on_new_ports(
    running: &mut [Running],
    i: usize,
    run_dir: &Path,
    api: &ApiSection,
    timeout: Duration,
    stop: &AtomicBool,
) -> anyhow::Result<()> {
    if running[i].name == "earth-station" {
        running[i].wait_until("serving its API", timeout, stop, |r| !r.api.is_empty())?;
        let url = running[i].api[0].clone();
        write_operator_file(run_dir, &url, api)?;
    }
    running[i].wait_until("ready", timeout, stop, |r| r.ready)?;
    write_endpoints(run_dir, running)
}

/// `operator.json`: the API's URL and the run's two tokens (readable by its owner
/// only), written whole (through a temporary file) so a reader never sees half of
/// it; a restarted Earth station's new URL replaces the first.
fn write_operator_file(run_dir: &Path, url: &str, api: &ApiSection) -> anyhow::Result<()> {
    let path = run_dir.join("operator.json");
    let tmp = run_dir.join("operator.json.tmp");
    let text = serde_json::to_string_pretty(&serde_json::json!({
        "url": url,
        "operator_token": api.operator_token,
        "viewer_token": api.viewer_token,
    }))?;
    // A temporary file left by a launcher killed mid-write is not reused: made afresh, mode 0600.
    match std::fs::remove_file(&tmp) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
            return Err(e).with_context(|| format!("removing {}", tmp.display()));
        }
        _ => {}
    }
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create_new(true);
    #[cfg(unix)]
    std::os::unix::fs::OpenOptionsExt::mode(&mut options, 0o600);
    use std::io::Write as _;
    options
        .open(&tmp)
        .and_then(|mut f| f.write_all(text.as_bytes()))
        .and_then(|()| std::fs::rename(&tmp, &path))
        .with_context(|| format!("writing {}", path.display()))
}

/// `endpoints.json` ([`endpoints_by_network`]), written whole (through a temporary
/// file) so a reader never sees half of it.
fn write_endpoints(run_dir: &Path, running: &[Running]) -> anyhow::Result<()> {
    let tmp = run_dir.join("endpoints.json.tmp");
    std::fs::write(&tmp, serde_json::to_string_pretty(&endpoints_by_network(running))?)?;
    std::fs::rename(&tmp, run_dir.join("endpoints.json")).context("writing endpoints.json")?;
    Ok(())
}

/// The progress line's account of an Earth record: the teleprogram's upload,
/// its acknowledgement and task events (None for the rest).
fn describe_record(r: &EarthRecord) -> Option<String> {
    let relevant = matches!(
        r.kind(),
        Some(
            vap_protocol::MessageKind::TaskEvent
                | vap_protocol::MessageKind::TeleprogramAck
                | vap_protocol::MessageKind::TeleprogramUpload
        )
    );
    let what = vap_record::earth::describe_message(r.body()?.message()?).filter(|_| relevant)?;
    Some(format!("{what} (T+{:.0} s)", r.at_s()))
}

/// The short human summary printed at the end of a run.
pub fn human_summary(r: &RunResult) -> String {
    let s = &r.summary;
    let mut out = String::new();
    let link = &s.link;
    let direction = |d: &'static str| link.iter().filter(move |l| l.direction.name() == d);
    out.push_str(&format!("mission {:?} (seed {})\n", s.scenario.name, s.scenario.seed));
    let outcome = s.outcome.as_ref().map_or_else(|| "none".to_string(), outcome_text);
    out.push_str(&format!("  outcome: {outcome}\n"));
    out.push_str(&format!("  mission time {:.0} s in {:.1} s of wall time\n", s.mission_end_s, s.wall_s));
    for dir in ["uplink", "downlink"] {
        out.push_str(&format!(
            "  {dir:>8}: {} messages ({} bytes), {} delivered\n",
            direction(dir).count(),
            direction(dir).map(|l| l.bytes).sum::<u64>(),
            direction(dir).filter(|l| l.delivered_s.is_some()).count()
        ));
    }
    let mut not_delivered: BTreeMap<&str, usize> = BTreeMap::new();
    for reason in link.iter().filter_map(|l| l.dropped.as_ref()) {
        *not_delivered.entry(reason.class()).or_default() += 1;
    }
    if !not_delivered.is_empty() {
        let reasons: Vec<String> = not_delivered.iter().map(|(r, n)| format!("{n} {r}")).collect();
        out.push_str(&format!("  not delivered: {}\n", reasons.join(", ")));
    }
    if let Some(end) = &s.end {
        let how = if end.drained {
            "everything sent had arrived".to_string()
        } else {
            let left = end.in_flight_at_stop.map_or_else(|| "?".to_string(), |n| n.to_string());
            format!("stopped at drain_max_s with {left} still on the link")
        };
        out.push_str(&format!(
            "  end of mission T+{:.0} s; link drained {:.0} s later: {how}\n",
            end.mission_end_s, end.drain_s
        ));
    }
    if let Some(EarthRecord::End { map, .. }) = s.earth_end() {
        let last_map = s.earth.iter().rev().find_map(|e| match e {
            EarthRecord::Map { at_s, map } => Some((*at_s, map)),
            _ => None,
        });
        let line = match (map, last_map) {
            (MapState::Ready, Some((at_s, MapEvent::Ready(d)))) => format!(
                "ready T+{at_s:.0} s: DEM {}x{} posts at {:.2} m, {:.1} % known, {} craters, {} rocks",
                d.posts[0],
                d.posts[1],
                d.dem.spacing_m,
                100.0 * d.known_fraction,
                d.craters,
                d.rocks
            ),
            (MapState::Failed, Some((_, MapEvent::Failed { error }))) => format!("FAILED: {error}"),
            (state, _) => state.name().to_string(),
        };
        out.push_str(&format!("  map on Earth: {line}\n"));
    }
    if let Some(e) = &r.evaluation.map {
        out.push_str(&format!(
            "  map against the truth: RMSE {:.3} m, median |error| {:.3} m, p95 {:.3} m, bias {:+.3} m, {:.1} % valid\n",
            e.rmse_m,
            e.median_abs_m,
            e.p95_abs_m,
            e.bias_m,
            100.0 * e.valid_fraction
        ));
    }
    if let Some((at_s, plan)) = s.earth.iter().rev().find_map(|e| match e {
        EarthRecord::Plan { at_s, plan } => Some((*at_s, plan)),
        _ => None,
    }) {
        let line = match plan {
            // The planner's own JSON (earth-station's `plan`).
            PlanEvent::Ready(d) => {
                let routes: Vec<String> = d["legs"]
                    .as_array()
                    .into_iter()
                    .flatten()
                    .flat_map(|l| l.as_array().cloned().unwrap_or_default())
                    .map(|r| {
                        format!("{} {:.1} m", r["id"].as_str().unwrap_or("?"), r["length_m"].as_f64().unwrap_or(0.0))
                    })
                    .collect();
                format!(
                    "planned T+{at_s:.0} s: {} tasks, routes {}; upload {} bytes (network {}, corridor map {}), on board at T+{:.0} s",
                    d["tasks"],
                    routes.join(", "),
                    d["uplink"]["upload_bytes"],
                    d["uplink"]["network_bytes"],
                    d["uplink"]["map_bytes"],
                    d["uplink"]["arrives_at"].as_f64().unwrap_or(f64::NAN) / 1e6
                )
            }
            PlanEvent::Failed { error } => format!("FAILED: {error}"),
        };
        out.push_str(&format!("  program on Earth: {line}\n"));
    }
    if let Some(l) = &r.evaluation.localisation {
        let m = |k: &str| l[k].as_f64().map_or("-".to_string(), |v| format!("{v:.2}"));
        out.push_str(&format!(
            "  localisation on the truth: {} stops ({} fixes applied, {} refused; visual odometry at {}), error p50 {} / p95 {} / max {} m; dead reckoning alone p95 {} / max {} m\n",
            l["stops"],
            l["fixes_applied"],
            l["fixes_refused"],
            l["odometry_applied"],
            m("loc_error_m_p50"),
            m("loc_error_m_p95"),
            m("loc_error_m_max"),
            m("dr_error_m_p95"),
            m("dr_error_m_max")
        ));
    }
    for r in &r.evaluation.routes {
        let t = &r["truth"];
        out.push_str(&format!(
            "  route {} on the truth ({} m posts): pitch {:.1} deg, roll {:.1} deg, step {:.2} m, bump {:.2} m, {:.1} % over a limit\n",
            r["id"].as_str().unwrap_or("?"),
            t["spacing_m"],
            t["max_pitch_deg"].as_f64().unwrap_or(f64::NAN),
            t["max_roll_deg"].as_f64().unwrap_or(f64::NAN),
            t["max_step_m"].as_f64().unwrap_or(f64::NAN),
            t["max_bump_m"].as_f64().unwrap_or(f64::NAN),
            100.0 * t["over_any_fraction"].as_f64().unwrap_or(f64::NAN)
        ));
    }
    for g in &r.evaluation.goals {
        out.push_str(&format!(
            "  goal {} {}: truly {} m from it at the closest\n",
            g["name"].as_str().unwrap_or("?"),
            if g["reached"] == true { "reached" } else { "NOT reached" },
            g["closest_m"].as_f64().map_or("?".into(), |d| format!("{d:.2}"))
        ));
    }
    if let Some(why) = &r.evaluation.error {
        out.push_str(&format!("  evaluation failed: {why}\n"));
    }
    if let Some(f) = &s.failure {
        out.push_str(&format!("  FAILURE: {f}\n"));
    }
    let upload = vap_record::LinkKind::Message(vap_protocol::MessageKind::TeleprogramUpload);
    if let Some(up) = link.iter().find(|l| l.kind == upload && l.delivered_s.is_some()) {
        out.push_str(&format!(
            "  teleprogram: sent T+{:.1} s, on board T+{:.1} s (light time {:.0} s)\n",
            up.sent_s.unwrap_or(0.0),
            up.delivered_s.unwrap_or(0.0),
            up.light_time_s
        ));
    }
    if s.recorded {
        out.push_str(&format!("  recording: {}\n", r.out.join(vap_record::MISSION_MCAP).display()));
    }
    out.push_str(&format!("  run folder: {}\n", r.out.display()));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn summary(outcome: Option<Outcome>, processes: &[(&str, Option<i32>)], failure: Option<&str>) -> Summary {
        Summary {
            scenario: Scenario::default_scenario(),
            outcome,
            failure: failure.map(str::to_string),
            end: None,
            wall_s: 1.0,
            mission_end_s: 1.0,
            processes: processes.iter().map(|(p, c)| (p.to_string(), *c)).collect(),
            endpoints: BTreeMap::new(),
            recorded: false,
            link: Vec::new(),
            earth: Vec::new(),
        }
    }

    #[test]
    fn the_verdict_says_success_only_for_a_clean_complete_run() {
        let clean = [("vap-link", Some(0)), ("orbiter-sim", Some(0)), ("rover", Some(0)), ("earth-station", Some(0))];
        let done = Some(Outcome::Completed { completed: 3, failed: 0 });
        assert_eq!(verdict_of(&summary(done.clone(), &clean, None)), Verdict::Success);
        assert_eq!(verdict_of(&summary(done.clone(), &clean, None)).exit_code(), 0);

        let failed_task = Some(Outcome::Completed { completed: 2, failed: 1 });
        let v = verdict_of(&summary(failed_task, &clean, None));
        assert_eq!(v, Verdict::MissionFailed("1 task(s) failed".into()));
        assert_eq!(v.exit_code(), 2);
        for o in
            [Some(Outcome::Timeout), Some(Outcome::Rejected { reason: "x".into() }), Some(Outcome::Interrupted), None]
        {
            assert_eq!(verdict_of(&summary(o.clone(), &clean, None)).exit_code(), 2, "{o:?}");
        }

        let mut crashed = clean;
        crashed[2].1 = None;
        let v = verdict_of(&summary(done.clone(), &crashed, None));
        assert_eq!(v, Verdict::ProcessFailed("rover was killed by a signal".into()));
        assert_eq!(v.exit_code(), 3);
        let v = verdict_of(&summary(done, &clean, Some("rover exited early (signal: 9)")));
        assert_eq!(v, Verdict::ProcessFailed("rover exited early (signal: 9)".into()));
    }
}
