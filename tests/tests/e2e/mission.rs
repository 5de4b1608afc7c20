//! End-to-end mission and link-delay scenarios across real processes and zenoh.
//!
//! Every test starts the four processes (`vap-link`, `orbiter-sim`, `rover`,
//! `earth-station`) from a scenario, on loopback ports of its own, with a
//! scaled mission clock, and checks the timings in the run's records.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use serde_json::Value;
use vap::simulate::{RunResult, SimulateOptions, Verdict, simulate};
use vap_config::Scenario;

fn run(name: &str, scenario_toml: &str) -> (tempfile::TempDir, Value) {
    let scenario = Scenario::from_toml_str(scenario_toml, None).expect("test scenario");
    let (dir, result) = run_scenario(name, scenario);
    (dir, result.to_json())
}

fn options(dir: &tempfile::TempDir, scenario: Scenario) -> SimulateOptions {
    SimulateOptions {
        scenario,
        out: dir.path().join("run"),
        bin_dir: vap_tests::bin_dir(),
        progress: false,
        ready_timeout_s: 60.0,
        record: true,
        operator: false,
    }
}

fn run_scenario(name: &str, scenario: Scenario) -> (tempfile::TempDir, RunResult) {
    let dir = vap_tests::scratch(name);
    let result = simulate(&options(&dir, scenario), Arc::new(AtomicBool::new(false))).expect("simulation");
    (dir, result)
}

/// Every message the link took was delivered (no loss is configured), and
/// Earth received every one the link delivered to it.
fn assert_nothing_lost(s: &Value) {
    assert_eq!(s["end"]["drained"], true, "the link did not drain: {}", s["end"]);
    assert_eq!(s["end"]["in_flight_at_stop"], 0, "{}", s["end"]);
    let link = s["link"].as_array().unwrap();
    for r in link {
        assert!(r["dropped"].is_null() && r["delivered_s"].is_number(), "not delivered: {r}");
    }
    let received: std::collections::BTreeSet<(u64, String)> = s["earth"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["event"] == "received")
        .map(|r| (r["seq"].as_u64().unwrap(), r["sender"].as_str().unwrap().to_string()))
        .collect();
    for r in link.iter().filter(|r| r["direction"] == "downlink") {
        let m = (r["seq"].as_u64().unwrap(), r["sender"].as_str().unwrap().to_string());
        assert!(received.contains(&m), "delivered by the link but not received on Earth: {m:?}");
    }
}

#[test]
fn the_embedded_default_mission_twice_at_once_never_meets_the_other_and_loses_nothing() {
    // What the README's first command runs, two at once on one machine.
    let runs: Vec<_> = (0..2)
        .map(|i| std::thread::spawn(move || run_scenario(&format!("default-{i}"), Scenario::default_scenario())))
        .collect();
    let runs: Vec<(tempfile::TempDir, RunResult)> = runs.into_iter().map(|h| h.join().expect("a run")).collect();
    let mut ports = std::collections::BTreeSet::new();
    for (_dir, r) in &runs {
        let s = &r.to_json();
        assert_eq!(r.verdict(), Verdict::Success, "{}", s["outcome"]);
        assert_eq!(s["outcome"], serde_json::json!({ "outcome": "completed", "completed": 5, "failed": 0 }));
        // The products came home as files: the soil sample's record, the worksite's DEM
        // (a GeoTIFF the Earth reads back) and ortho-image, within their quotas.
        let products = r.out.join("products/sol-1");
        let record: Value =
            serde_json::from_slice(&std::fs::read(products.join("rocks-send/soil-sample.json")).unwrap()).unwrap();
        assert_eq!(record["experiment"], "soil-sample", "{record}");
        let site = products.join("rocks-send-worksite");
        let dem = vap_dem::Dem::read_geotiff(&site.join("rocks-worksite-dem.tif")).expect("the worksite DEM");
        assert!(
            dem.known_count() > dem.width() * dem.height() / 3,
            "{} of {} posts",
            dem.known_count(),
            dem.width() * dem.height()
        );
        assert!(site.join("rocks-worksite-ortho.png").exists());
        let sent: u64 = std::fs::read_dir(&site).unwrap().map(|e| e.unwrap().metadata().unwrap().len()).sum();
        assert!(sent <= 200_000, "within the quota: {sent} bytes");
        assert_nothing_lost(s);
        // One upload on each link and one acknowledgement on each Earth: no run heard the other.
        assert_eq!(records(s, "teleprogram_upload").len(), 1);
        let acks = s["earth"].as_array().unwrap().iter().filter(|e| e["kind"] == "teleprogram_ack").count();
        assert_eq!(acks, 1, "Earth received another run's acknowledgement");
        assert!(records(s, "data_product").iter().any(|d| d["delivered_s"].is_number()), "the soil data came home");
        // The Earth station built its map from the orbiter's pair, into the run folder.
        let earth = s["earth"].as_array().unwrap();
        let map = earth.iter().find(|e| e["event"] == "map" && e["status"] == "ready").expect("the site map on Earth");
        assert!(map["detail"]["known_fraction"].as_f64().unwrap() > 0.5, "{map}");
        assert_eq!(earth.iter().find(|e| e["event"] == "end").unwrap()["map"], "ready");
        for f in ["dem.tif", "dem-count.tif", "hillshade.png", "landmarks.json", "layers"] {
            assert!(r.out.join(f).exists(), "{f} missing from the run folder");
        }
        let dem = vap_dem::Dem::read_geotiff(&r.out.join("dem.tif")).unwrap();
        assert!(dem.known_count() > dem.width() * dem.height() / 2);
        // The launcher scored it against the truth (evaluation.json). Measured on the
        // default mission (256 px pair at 0.5 m, 1 m posts): RMSE 0.110 m, median 0.052 m,
        // p95 0.217 m, bias +0.013 m, 98.8 % valid; the bounds leave room, not a pass.
        let e = &s["evaluation"]["map"];
        let on_disk: Value =
            serde_json::from_str(&std::fs::read_to_string(r.out.join("evaluation.json")).unwrap()).unwrap();
        let close = |k: &str| (on_disk["map"][k].as_f64().unwrap() - e[k].as_f64().unwrap()).abs() < 1e-9;
        assert!(
            ["rmse_m", "median_abs_m", "p95_abs_m", "bias_m", "valid_fraction"].iter().all(|k| close(k)),
            "{on_disk}"
        );
        eprintln!("default mission: the map against the truth: {e}");
        assert!(e["rmse_m"].as_f64().unwrap() < 0.2 && e["valid_fraction"].as_f64().unwrap() > 0.95, "{e}");
        assert!(e["bias_m"].as_f64().unwrap().abs() < 0.05 && e["median_abs_m"].as_f64().unwrap() < 0.1, "{e}");
        // A planned mission: the station planned routes on its map and uploaded the
        // program it built along them; every route keeps to the limits on the true
        // terrain (0.1 m), and the rover truly reached the goal.
        let plan = earth.iter().find(|e| e["event"] == "plan").expect("the plan record");
        assert_eq!(plan["status"], "ready", "{plan}");
        for f in ["routes.geojson", "routes.png", "teleprogram.toml"] {
            assert!(r.out.join(f).exists(), "{f} missing from the run folder");
        }
        let up = earth.iter().find(|e| e["kind"] == "teleprogram_upload").unwrap();
        let program = &up["body"]["TeleprogramUpload"]["program"];
        assert!(program["tasks"][0]["action"]["FollowRoute"]["route"].is_string(), "{program}");
        assert!(program["network"]["routes"].as_array().is_some_and(|r| !r.is_empty()), "{program}");
        let routes = s["evaluation"]["routes"].as_array().expect("routes on the truth");
        for route in routes {
            assert_eq!(route["truth"]["over_any_fraction"], 0.0, "{route}");
        }
        let goals = s["evaluation"]["goals"].as_array().expect("goals on the truth");
        assert!(goals.iter().all(|g| g["reached"] == true), "{goals:?}");
        for (process, networks) in s["endpoints"].as_object().unwrap() {
            for eps in networks.as_object().unwrap().values() {
                for e in eps.as_array().unwrap() {
                    assert!(!e.as_str().unwrap().ends_with(":0"), "{process} reported {e}");
                    assert!(ports.insert(e.as_str().unwrap().to_string()), "two listeners on {e}");
                }
            }
        }
    }
    // Five zenoh listeners and the Earth station's API per run.
    assert_eq!(ports.len(), 12, "six listeners per run: {ports:?}");
    assert_eq!(ports.iter().filter(|p| p.starts_with("http://127.0.0.1:")).count(), 2, "{ports:?}");
}

#[test]
fn a_mission_whose_orbiter_pair_is_lost_still_runs_and_says_the_map_is_missing() {
    let (_dir, s) = run(
        "no-map",
        &format!(
            r#"
name = "no-map"
[clock]
scale = {SCALE}
[link]
allow_unphysical_light_time = true
[link.light_time]
kind = "constant"
seconds = 20
[link.orbiter]
bandwidth_bps = 2000000.0
loss_probability = 1.0
[orbiter]
image_at_s = 5
[earth]
upload_at_s = 5
[teleprogram]
id = "nm"
[[teleprogram.tasks]]
type = "wait"
duration_s = 60
"#
        ),
    );
    assert_eq!(s["outcome"]["outcome"], "completed", "{}", s["outcome"]);
    let lost: Vec<_> = records(&s, "image_product");
    assert_eq!(lost.len(), 2, "both orbiter views went down the relay");
    assert!(lost.iter().all(|r| r["dropped"] == "loss" && r["channel"] == "orbiter"), "{lost:?}");
    let earth = s["earth"].as_array().unwrap();
    assert!(earth.iter().all(|e| e["event"] != "map"), "no map record without a pair");
    assert_eq!(earth.iter().find(|e| e["event"] == "end").unwrap()["map"], "missing");
    assert!(s["evaluation"]["map"].is_null() && s["evaluation"]["map_missing"].is_string(), "{}", s["evaluation"]);
}

#[test]
fn a_goal_off_the_map_ends_the_mission_on_earth_before_anything_is_uploaded() {
    let (_dir, s) = run(
        "goal-off-map",
        &format!(
            r#"
name = "goal-off-map"
[clock]
scale = {SCALE}
[link]
allow_unphysical_light_time = true
[link.light_time]
kind = "constant"
seconds = 20
[orbiter]
image_at_s = 5
[[earth.goals]]
at = [500.0, 0.0]
name = "far"
"#
        ),
    );
    assert_eq!(s["outcome"]["outcome"], "planning_failed", "{}", s["outcome"]);
    let reason = s["outcome"]["reason"].as_str().unwrap();
    assert!(reason.starts_with("goal 0 (far) at (500.0, 0.0) m:") && reason.contains("outside"), "{reason}");
    assert!(records(&s, "teleprogram_upload").is_empty(), "nothing goes up");
    let earth = s["earth"].as_array().unwrap();
    let plan = earth.iter().find(|e| e["event"] == "plan").expect("the plan record");
    assert_eq!(plan["status"], "failed", "{plan}");
}

/// The orbiter's pair is best effort (no reliable transport from the orbiter):
/// it comes down while the Earth station is down for a restart, and the link
/// keeps it for the station (its presence token) instead of handing it to an
/// empty network. The restarted station gets it, builds its map on it and
/// plans (here: finds the goal outside the map, which takes the map).
#[test]
fn the_orbiters_pair_arriving_while_the_earth_station_is_down_waits_for_it() {
    let (_dir, s) = run(
        "pair-held",
        r#"
name = "pair-held"
[clock]
scale = 20
[link]
allow_unphysical_light_time = true
[link.light_time]
kind = "constant"
seconds = 20
[orbiter]
image_at_s = 60
[[earth.goals]]
at = [500.0, 0.0]
name = "far"
[[restart]]
process = "earth-station"
at_s = 10
down_s = 100
"#,
    );
    let pair = records(&s, "image_product");
    assert_eq!(pair.len(), 2, "{pair:?}");
    for r in &pair {
        // Due at about T+85 (sent at 60 s, 20 s of light time, the relay's serialisation),
        // handed over when the station was back (T+110 at the earliest).
        assert!(r["dropped"].is_null(), "{r}");
        assert!(f(&r["held_s"]) > 10.0, "kept for the station: {r}");
        assert!(f(&r["delivered_s"]) >= 110.0, "{r}");
    }
    assert_eq!(s["outcome"]["outcome"], "planning_failed", "{}", s["outcome"]);
    let reason = s["outcome"]["reason"].as_str().unwrap();
    assert!(reason.contains("outside the map"), "planned on the map built from the kept pair: {reason}");
}

/// The pid of the process started with `config`, found in /proc by its command line.
fn pid_of(config: &std::path::Path) -> Option<i32> {
    let wanted = config.to_str()?;
    std::fs::read_dir("/proc").ok()?.flatten().find_map(|e| {
        let pid: i32 = e.file_name().to_str()?.parse().ok()?;
        let cmdline = std::fs::read(e.path().join("cmdline")).ok()?;
        cmdline.split(|&b| b == 0).any(|arg| arg == wanted.as_bytes()).then_some(pid)
    })
}

#[cfg(target_os = "linux")]
#[test]
fn a_segment_that_dies_stops_the_mission_at_once_and_is_named() {
    let scenario = Scenario::from_toml_str(
        "name = \"dies\"\n[clock]\nscale = 50\n[mission]\ntimeout_s = 100000\n[teleprogram]\nid = \"w\"\n[[teleprogram.tasks]]\ntype = \"wait\"\nduration_s = 50000\n",
        None,
    )
    .unwrap();
    let dir = vap_tests::scratch("dies");
    let opts = options(&dir, scenario);
    let run = opts.out.clone();
    let mission = std::thread::spawn(move || simulate(&opts, Arc::new(AtomicBool::new(false))));
    // Once the rover is ready, kill it as a crash would.
    let config = loop {
        let out = std::fs::read_to_string(run.join("logs").join("rover.out")).unwrap_or_default();
        if out.lines().any(|l| l.starts_with("READY")) {
            break std::fs::canonicalize(run.join("config").join("rover.toml")).unwrap();
        }
        assert!(!mission.is_finished(), "the mission ended before it started");
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    let pid = pid_of(&config).expect("the rover's process");
    // SAFETY: kill(2) on a process this test's launcher started.
    assert_eq!(unsafe { libc::kill(pid, libc::SIGKILL) }, 0);
    let result = mission.join().unwrap().expect("the launcher reports, not fails");
    let s = &result.to_json();
    let failure = s["failure"].as_str().expect("a failure");
    assert!(failure.starts_with("rover exited early"), "{failure}");
    match result.verdict() {
        Verdict::ProcessFailed(why) => assert!(why.contains("rover"), "{why}"),
        v => panic!("{v:?}"),
    }
    assert_eq!(result.verdict().exit_code(), 3);
    // Stopped long before the 100000 s timeout (50x: 2000 s of wall time).
    assert!(s["mission_end_s"].as_f64().unwrap() < 5000.0, "{}", s["mission_end_s"]);
    for p in ["vap-link", "orbiter-sim", "earth-station"] {
        assert!(s["processes"][p].is_number() || s["processes"][p].is_null(), "{p}: {}", s["processes"][p]);
    }
}

fn records<'a>(summary: &'a Value, kind: &str) -> Vec<&'a Value> {
    summary["link"].as_array().unwrap().iter().filter(|r| r["kind"] == kind).collect()
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

/// Tolerance on mission times measured across processes: the transit through
/// zenoh and the processes' scheduling, a few wall milliseconds, times the
/// clock scale.
fn tolerance_s(scale: f64) -> f64 {
    0.05 * scale
}

const SCALE: f64 = 50.0;

#[test]
fn a_teleprogram_arrives_after_light_time_and_serialisation_and_its_ack_one_light_time_later() {
    let light = 200.0;
    let uplink_bps = 20.0;
    let (dir, s) = run(
        "light-time",
        &format!(
            r#"
name = "light-time"
[clock]
scale = {SCALE}
[link.light_time]
kind = "constant"
seconds = {light}
[link.uplink]
bandwidth_bps = {uplink_bps}
[link.downlink]
bandwidth_bps = "unlimited"
[earth]
upload_at_s = 20
[teleprogram]
id = "lt"
[[teleprogram.tasks]]
type = "wait"
duration_s = 30
"#
        ),
    );
    assert_eq!(s["outcome"]["outcome"], "completed", "{}", s["outcome"]);
    let tol = tolerance_s(SCALE);

    let up = records(&s, "teleprogram_upload");
    assert_eq!(up.len(), 1);
    let up = up[0];
    let bytes = f(&up["bytes"]);
    let serialisation = bytes * 8.0 / uplink_bps;
    assert!(
        serialisation > 2.0 * tolerance_s(SCALE),
        "the test needs a visible serialisation time ({serialisation} s)"
    );
    let (sent, delivered) = (f(&up["sent_s"]), f(&up["delivered_s"]));
    assert_eq!(f(&up["light_time_s"]), light);
    let expected = sent + light + serialisation;
    assert!(delivered >= sent + light, "delivered before one light time: {delivered} < {sent} + {light}");
    assert!((delivered - expected).abs() <= tol, "upload delivered at {delivered}, expected {expected} within {tol}");
    // The link model's own arithmetic is exact: from acceptance, light time plus serialisation.
    let model = f(&up["accepted_s"]) + light + (serialisation * 1e6).ceil() / 1e6;
    assert!((delivered - model).abs() < 2e-6, "model delivery {delivered} vs {model}");

    // The acknowledgement left the rover after the upload arrived and reached Earth one light time later.
    let ack = records(&s, "teleprogram_ack");
    assert_eq!(ack.len(), 1);
    let ack = ack[0];
    let ack_sent = f(&ack["sent_s"]);
    // On board, the upload is checked and journalled (an SQLite commit) before the ack
    // leaves: allow that processing ten times the transit tolerance (0.5 s of wall time),
    // which a loaded 2-core machine needs; the ack still never leaves before the upload.
    assert!(
        ack_sent >= delivered - tol && ack_sent <= delivered + 10.0 * tol,
        "ack sent {ack_sent}, upload on board {delivered}"
    );
    let earth_ack =
        s["earth"].as_array().unwrap().iter().find(|r| r["kind"] == "teleprogram_ack").expect("ack on Earth");
    let ack_received = f(&earth_ack["received_s"]);
    assert!(ack_received >= ack_sent + light, "ack received {ack_received} before {ack_sent} + {light}");
    // The link delivers it exactly one light time after accepting it (an unlimited
    // downlink: no serialisation); from the rover into the link and from the link
    // into Earth's station, each hop within the ten times the transit tolerance a
    // loaded machine may need to schedule the processes (a run on a loaded host:
    // 203 s from sent to received against 200 + 2.5 s).
    let (ack_accepted, ack_delivered) = (f(&ack["accepted_s"]), f(&ack["delivered_s"]));
    assert!(
        (ack_delivered - (ack_accepted + light)).abs() < 2e-6,
        "ack delivered {ack_delivered}, accepted {ack_accepted}"
    );
    assert!(
        ack_accepted >= ack_sent - tol && ack_accepted <= ack_sent + 10.0 * tol,
        "ack accepted by the link {ack_accepted}, sent {ack_sent}"
    );
    assert!(
        ack_received >= ack_delivered - tol && ack_received <= ack_delivered + 10.0 * tol,
        "ack received on Earth {ack_received}, delivered by the link {ack_delivered}"
    );
    assert_eq!(earth_ack["body"]["TeleprogramAck"]["outcome"], "Accepted");
    assert_eq!(earth_ack["body"]["TeleprogramAck"]["sequence"], 1, "the first signed upload of the run");

    // The operator API of the run: its URL in the endpoints, fresh tokens in operator.json.
    let op: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("run/operator.json")).unwrap()).unwrap();
    assert!(op["url"].as_str().unwrap().starts_with("http://127.0.0.1:"), "{op}");
    assert_eq!(s["endpoints"]["api"]["earth-station"][0], op["url"]);
    let (operator, viewer) = (op["operator_token"].as_str().unwrap(), op["viewer_token"].as_str().unwrap());
    assert!(operator.len() == 64 && viewer.len() == 64 && operator != viewer, "{op}");
    assert!(dir.path().join("run/earth-station.sqlite").is_file());
}

#[test]
fn telemetry_sent_during_a_blackout_arrives_after_it_and_nothing_is_lost() {
    let light = 180.0;
    let (open_again, close) = (700.0, 400.0);
    let (_dir, s) = run(
        "blackout",
        &format!(
            r#"
name = "blackout"
[clock]
scale = {SCALE}
[link.light_time]
kind = "constant"
seconds = {light}
[link.downlink]
bandwidth_bps = 64000.0
contact = {{ windows = [[0.0, {close}], [{open_again}, 1.0e9]] }}
[rover]
telemetry_period_s = 40
[earth]
upload_at_s = 10
[mission]
linger_s = 400
[teleprogram]
id = "bo"
[[teleprogram.tasks]]
type = "move_to"
to = [5.0, 0.0]
[[teleprogram.tasks]]
type = "wait"
duration_s = 400
"#
        ),
    );
    assert_eq!(s["outcome"]["outcome"], "completed", "{}", s["outcome"]);
    let telemetry = records(&s, "telemetry");
    let in_blackout: Vec<_> = telemetry.iter().filter(|r| (close..open_again).contains(&f(&r["sent_s"]))).collect();
    assert!(in_blackout.len() >= 5, "expected telemetry sent during the blackout, got {}", in_blackout.len());
    let mut last = f64::MIN;
    for r in &in_blackout {
        let d = f(&r["delivered_s"]);
        assert!(d >= open_again + light, "telemetry sent at {} delivered at {d}, inside the blackout", r["sent_s"]);
        assert!(d > last, "blackout telemetry out of order");
        last = d;
    }
    // Nothing lost: with no configured loss every message the link took arrived (the
    // launcher drains the link before it stops the Earth station), and Earth has each one.
    assert_nothing_lost(&s);
    let delivered_down = records(&s, "telemetry").iter().filter(|r| r["delivered_s"].is_number()).count();
    assert!(delivered_down >= 10, "{delivered_down} telemetry messages delivered");
}

#[test]
fn an_invalid_teleprogram_is_refused_on_earth_before_any_process_starts() {
    let e = Scenario::from_toml_str(
        "[teleprogram]\nid = \"bad\"\n[[teleprogram.tasks]]\ntype = \"move_to\"\nwaypoints = []\n",
        None,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("task 0") && e.contains("no waypoint"), "{e}");
}
