//! Operator mode (`vap simulate --operator`): the whole mission as real
//! processes, with nothing uploaded until an operator plans, stores and uploads
//! through the Earth station's API, or through its console in headless
//! Chromium; the acknowledgement arrives one light time after the rover sent
//! it, and the mission completes. Meanwhile an outside zenoh client (Python's
//! `eclipse-zenoh`, in a venv the test makes) watches the Earth station's JSON
//! mirror (`vap/earth/watch/**`) from the Earth endpoint in `endpoints.json`.
//!
//! Without Chromium, node/npm or PyPI the part that needs them fails when `CI`
//! is set and otherwise says what is missing and skips.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use serde_json::{Value, json};
use vap::simulate::{RunResult, SimulateOptions, Verdict, simulate};
use vap_clock::Stopwatch;
use vap_config::Scenario;

use super::earth_restart::{http, post_json};

const SCALE: f64 = 50.0;
const LIGHT_S: f64 = 60.0;

/// A short planned site: the orbiter's pair early, one goal a few metres away.
fn scenario(name: &str) -> Scenario {
    let toml = format!(
        r#"
name = "{name}"
[clock]
scale = {SCALE}
[link]
allow_unphysical_light_time = true
[link.light_time]
kind = "constant"
seconds = {LIGHT_S}
[orbiter]
image_at_s = 5
[rover]
telemetry_period_s = 10
[[earth.goals]]
at = [6.0, 2.0]
name = "near"
[mission]
timeout_s = 20000
"#
    );
    Scenario::from_toml_str(&toml, None).expect("test scenario")
}

/// A mission started in operator mode on a thread, and what its run folder says.
struct Mission {
    dir: tempfile::TempDir,
    run: std::thread::JoinHandle<anyhow::Result<RunResult>>,
    url: String,
    operator: String,
    /// The Earth station's own Earth-network listeners (`endpoints.json`).
    earth_endpoints: Vec<String>,
}

/// Waits (wall time, bounded) for `f` to give something.
fn wait_for<T>(what: &str, limit_s: f64, mut f: impl FnMut() -> Option<T>) -> T {
    let watch = Stopwatch::start();
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(watch.elapsed_s() < limit_s, "{what}: not within {limit_s} s");
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn start(name: &str) -> Mission {
    let dir = vap_tests::scratch(name);
    let opts = SimulateOptions {
        scenario: scenario(name),
        out: dir.path().join("run"),
        bin_dir: vap_tests::bin_dir(),
        progress: false,
        ready_timeout_s: 60.0,
        record: false,
        operator: true,
    };
    let run = std::thread::spawn(move || simulate(&opts, Arc::new(AtomicBool::new(false))));
    let read = |p: &Path| std::fs::read_to_string(p).ok().and_then(|t| serde_json::from_str::<Value>(&t).ok());
    let op = wait_for("operator.json", 120.0, || read(&dir.path().join("run/operator.json")));
    let endpoints =
        read(&dir.path().join("run/endpoints.json")).expect("endpoints.json is written before operator.json");
    let earth_endpoints: Vec<String> =
        serde_json::from_value(endpoints["earth"]["earth-station"].clone()).expect("the station's Earth listeners");
    Mission {
        dir,
        run,
        url: op["url"].as_str().unwrap().to_string(),
        operator: op["operator_token"].as_str().unwrap().to_string(),
        earth_endpoints,
    }
}

impl Mission {
    fn get(&self, path: &str) -> Value {
        let (status, body) = http(&self.url, "GET", path, &self.operator);
        assert_eq!(status, 200, "GET {path}: {body}");
        serde_json::from_str(&body).unwrap()
    }

    /// Waits for the site map (the planning call needs it).
    fn wait_for_the_map(&self) -> Value {
        wait_for("the site map", 120.0, || Some(self.get("/api/v1/mission")).filter(|m| !m["map"].is_null()))
    }

    /// Waits for the mission to end; its result.
    fn finish(self) -> (tempfile::TempDir, RunResult) {
        let result = self.run.join().expect("the launcher thread").expect("the simulation");
        (self.dir, result)
    }
}

/// The program's acknowledgement crossed one light time home, after its upload crossed one out.
fn assert_light_times(program: &Value) {
    let f = |k: &str| program[k].as_f64().unwrap_or_else(|| panic!("{k} in {program}"));
    // Half a second of wall time: this mission's rover looks and localises at every
    // stop, and on a loaded 2-core machine (the suite runs in parallel) the link's
    // delivery was seen up to 0.47 s of wall time late (23.7 s of mission time).
    let tol = 0.5 * SCALE;
    let (uploaded, ack_sent, ack_received) = (f("uploaded_s"), f("ack_sent_s"), f("ack_received_s"));
    assert!(
        ack_sent >= uploaded + LIGHT_S,
        "ack sent {ack_sent} before the upload could arrive ({uploaded} + {LIGHT_S})"
    );
    assert!(
        ack_received >= ack_sent + LIGHT_S && ack_received <= ack_sent + LIGHT_S + tol,
        "ack sent {ack_sent}, received {ack_received}: not one light time ({LIGHT_S} s)"
    );
}

/// Exactly one upload went up (the operator's), the mission completed, every process exited 0.
fn assert_completed_by_the_operator(result: &RunResult, program_id: &str) {
    assert_eq!(result.verdict(), Verdict::Success, "{:?} {:?}", result.summary.outcome, result.summary.failure);
    let s = result.to_json();
    let ups: Vec<&Value> = s["link"].as_array().unwrap().iter().filter(|r| r["kind"] == "teleprogram_upload").collect();
    assert_eq!(ups.len(), 1, "only the operator's upload: {ups:?}");
    let plan = s["earth"].as_array().unwrap().iter().find(|e| e["event"] == "plan");
    assert!(plan.is_none(), "operator mode: no automatic plan ({plan:?})");
    let ack = s["earth"].as_array().unwrap().iter().find(|r| r["kind"] == "teleprogram_ack").expect("the ack");
    assert_eq!(ack["body"]["TeleprogramAck"]["program_id"], program_id);
}

/// The outside watcher: a Python zenoh peer on the Earth network printing every
/// mirrored record as a JSON line until its standard input closes.
const WATCHER: &str = r#"
import json, sys, threading, zenoh
conf = zenoh.Config()
conf.insert_json5("mode", '"peer"')
conf.insert_json5("connect/endpoints", json.dumps(sys.argv[1:]))
conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
conf.insert_json5("scouting/multicast/enabled", "false")
lock = threading.Lock()
def seen(sample):
    line = json.dumps({"key": str(sample.key_expr), "record": json.loads(sample.payload.to_bytes())})
    with lock:
        print(line, flush=True)
with zenoh.open(conf) as session:
    sub = session.declare_subscriber("vap/earth/watch/**", seen)
    print("WATCHING", flush=True)
    sys.stdin.read()
"#;

struct Watcher {
    child: std::process::Child,
    out: std::sync::mpsc::Receiver<String>,
}

/// Starts the watcher, or says why it cannot be (skip, or fail under CI).
fn watcher(endpoints: &[String], dir: &Path) -> Option<Watcher> {
    let python = match vap_tests::python_with_zenoh() {
        Ok(p) => p,
        Err(e) if std::env::var_os("CI").is_some() => panic!("the watch test needs eclipse-zenoh from PyPI: {e}"),
        Err(e) => {
            eprintln!("SKIPPED (the outside watcher): eclipse-zenoh from PyPI in a venv could not be had: {e}");
            return None;
        }
    };
    let script = dir.join("watch.py");
    std::fs::write(&script, WATCHER).unwrap();
    let mut child = std::process::Command::new(python)
        .arg(&script)
        .args(endpoints)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::fs::File::create(dir.join("watch.log")).unwrap())
        .spawn()
        .expect("starting the watcher");
    let stdout = child.stdout.take().unwrap();
    let (tx, out) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        use std::io::BufRead as _;
        for line in std::io::BufReader::new(stdout).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let first = out.recv_timeout(Duration::from_secs(30)).expect("the watcher starts");
    assert_eq!(first, "WATCHING");
    Some(Watcher { child, out })
}

impl Watcher {
    /// Stops it; every record it saw.
    fn stop(mut self) -> Vec<Value> {
        drop(self.child.stdin.take());
        let _ = self.child.wait();
        self.out.try_iter().map(|l| serde_json::from_str(&l).expect("a JSON line")).collect()
    }
}

#[test]
fn an_operator_plans_and_uploads_through_the_api_and_an_outside_zenoh_client_watches() {
    let m = start("operator-api");
    let watch = watcher(&m.earth_endpoints, m.dir.path());
    let mission = m.wait_for_the_map();
    assert_eq!(mission["map"]["spacing_m"].as_f64().map(|s| s > 0.0), Some(true), "{mission}");
    // Operator mode: the map is built, and nothing was planned or uploaded by the station.
    assert_eq!(m.get("/api/v1/teleprograms"), json!([]), "nothing stored before the operator");

    let goals = json!({ "id": "op-1", "goals": [ { "at": [6.0, 2.0], "name": "near" } ] });
    let (status, planned) = post_json(&m.url, "/api/v1/plan", &m.operator, &goals.to_string());
    assert_eq!(status, 200, "{planned}");
    let planned: Value = serde_json::from_str(&planned).unwrap();
    assert_eq!(planned["program"]["id"], "op-1");
    assert!(planned["routes"]["features"].as_array().is_some_and(|f| !f.is_empty()), "{planned}");
    assert!(planned["arrives_s"].as_f64().unwrap() >= mission["now_s"].as_f64().unwrap() + LIGHT_S);
    let (status, stored) = post_json(&m.url, "/api/v1/teleprograms", &m.operator, &planned["program"].to_string());
    assert_eq!(status, 201, "{stored}");
    let (status, up) = http(&m.url, "POST", "/api/v1/teleprograms/op-1/upload", &m.operator);
    assert_eq!(status, 202, "{up}");

    let done = wait_for("the program's completion", 300.0, || {
        Some(m.get("/api/v1/teleprograms/op-1")).filter(|p| p["status"] == "completed")
    });
    assert_light_times(&done);
    assert_eq!((done["tasks_completed"].as_u64(), done["tasks_failed"].as_u64()), (Some(1), Some(0)), "{done}");
    let history = m.get("/api/v1/events/history");
    let (dir, result) = m.finish();
    assert_completed_by_the_operator(&result, "op-1");

    let Some(watch) = watch else { return };
    let seen = watch.stop();
    let _keep = dir;
    let kinds: std::collections::BTreeSet<&str> = seen.iter().map(|s| s["record"]["kind"].as_str().unwrap()).collect();
    for kind in ["telemetry", "task_event", "teleprogram_ack", "link_stats"] {
        assert!(kinds.contains(kind), "the watcher saw no {kind}: {kinds:?}");
    }
    // Each is on its kind's key, and is the record the API has under the same number.
    let by_n: std::collections::BTreeMap<u64, &Value> =
        history.as_array().unwrap().iter().map(|r| (r["n"].as_u64().unwrap(), r)).collect();
    let mut matched = 0;
    for s in &seen {
        let r = &s["record"];
        assert_eq!(s["key"].as_str().unwrap(), format!("vap/earth/watch/{}", r["kind"].as_str().unwrap()));
        if let Some(h) = by_n.get(&r["n"].as_u64().unwrap()) {
            assert_eq!(*h, r, "the mirror and the API differ");
            matched += 1;
        }
    }
    assert!(matched >= 4, "{matched} mirrored records found in the API's history");
    let ack = seen.iter().find(|s| s["record"]["kind"] == "teleprogram_ack").unwrap();
    assert!(ack["record"]["received_s"].as_f64().unwrap() >= ack["record"]["sent_s"].as_f64().unwrap() + LIGHT_S);
}

/// The browser script (playwright-core driving Debian's Chromium): loads the
/// console with the operator's token in the fragment, waits for the map, plans
/// to the goal through the form, checks and stores, uploads, waits for the
/// acknowledgement on the page, saves a screenshot and prints the program's
/// status as the page's own API call gives it.
const BROWSER: &str = include_str!("console.js");

#[test]
fn the_console_in_headless_chromium_plans_checks_and_uploads_and_sees_the_ack_one_light_time_later() {
    let (chromium, playwright) = match vap_tests::chromium_and_playwright() {
        Ok(v) => v,
        Err(e) if std::env::var_os("CI").is_some() => {
            panic!("the browser test needs Chromium and playwright-core: {e}")
        }
        Err(e) => {
            eprintln!("SKIPPED: the browser test needs {e}");
            return;
        }
    };
    let m = start("operator-console");
    let script = m.dir.path().join("console.js");
    std::fs::File::create(&script).unwrap().write_all(BROWSER.as_bytes()).unwrap();
    let screenshot: PathBuf = vap_tests::bin_dir().parent().unwrap().join("e2e-console.png");
    let _ = std::fs::remove_file(&screenshot);
    let out = std::process::Command::new("node")
        .arg(&script)
        .env("PLAYWRIGHT_CORE", &playwright)
        .env("CHROMIUM", &chromium)
        .env("PROFILE", m.dir.path().join("chromium-profile"))
        .env("CONSOLE", vap::simulate::console_url(&m.url, &m.operator))
        .env("SCREENSHOT", &screenshot)
        .output()
        .expect("running node");
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(out.status.success(), "the browser script failed: {text}\n{}", String::from_utf8_lossy(&out.stderr));
    let report: Value = serde_json::from_str(text.lines().last().unwrap_or("")).expect("the script's report");
    assert_eq!(report["errors"], json!([]), "errors on the page");
    let status = &report["status"];
    assert!(status["status"] == "acknowledged" || status["status"] == "completed", "{status}");
    assert_light_times(status);
    let shown = report["shown"].as_str().unwrap();
    assert!(shown.contains("ack received on Earth") && shown.contains("console-1"), "{shown}");
    let png = std::fs::read(&screenshot).expect("the screenshot");
    assert!(png.starts_with(b"\x89PNG") && png.len() > 20_000, "{} bytes", png.len());
    eprintln!("the console's screenshot: {}", screenshot.display());
    let (_dir, result) = m.finish();
    assert_completed_by_the_operator(&result, "console-1");
}
