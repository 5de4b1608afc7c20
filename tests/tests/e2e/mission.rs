//! End-to-end mission and link-delay scenarios across real processes and zenoh.
//!
//! Every test starts the four processes (`vap-link`, `orbiter-sim`, `rover`,
//! `earth-station`) from a scenario, on loopback ports of its own, with a
//! scaled mission clock, and checks the timings in the run's records.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use serde_json::Value;
use vap::simulate::{SimulateOptions, simulate};
use vap_config::Scenario;

fn run(name: &str, scenario_toml: &str) -> (tempfile::TempDir, Value) {
    let scenario = Scenario::from_toml_str(scenario_toml, None).expect("test scenario");
    let dir = vap_tests::scratch(name);
    let opts = SimulateOptions {
        scenario,
        out: dir.path().join("run"),
        bin_dir: vap_tests::bin_dir(),
        progress: false,
        ready_timeout_s: 60.0,
    };
    let result = simulate(&opts, Arc::new(AtomicBool::new(false))).expect("simulation");
    (dir, result.summary)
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
    let (_dir, s) = run(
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
    assert!(
        ack_sent >= delivered - tol && ack_sent <= delivered + tol,
        "ack sent {ack_sent}, upload on board {delivered}"
    );
    let earth_ack =
        s["earth"].as_array().unwrap().iter().find(|r| r["kind"] == "teleprogram_ack").expect("ack on Earth");
    let ack_received = f(&earth_ack["received_s"]);
    assert!(ack_received >= ack_sent + light, "ack received {ack_received} before {ack_sent} + {light}");
    assert!(ack_received <= ack_sent + light + tol, "ack received {ack_received}, sent {ack_sent}");
    assert_eq!(earth_ack["body"]["TeleprogramAck"]["outcome"], "Accepted");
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
    // Nothing lost: with no configured loss, every message either arrived or was still in flight at the stop.
    for r in s["link"].as_array().unwrap() {
        match r["dropped"].as_str() {
            None => assert!(r["delivered_s"].is_number(), "{r}"),
            Some("in_flight_at_stop") => {}
            Some(other) => panic!("message dropped ({other}): {r}"),
        }
    }
    // And what the link delivered while the Earth station was still listening, Earth received
    // (a delivery in the last moments before the station's stop may race with it).
    let earth = s["earth"].as_array().unwrap();
    let end = earth.iter().find(|r| r["event"] == "end").map(|r| f(&r["at_s"])).expect("the station's end record");
    let delivered_down: Vec<(u64, String)> = s["link"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["direction"] == "downlink" && r["delivered_s"].is_number())
        .filter(|r| f(&r["delivered_s"]) < end - tolerance_s(SCALE))
        .map(|r| (r["seq"].as_u64().unwrap(), r["sender"].as_str().unwrap().to_string()))
        .collect();
    assert!(delivered_down.len() >= 10, "{delivered_down:?}");
    let received: std::collections::BTreeSet<(u64, String)> = earth
        .iter()
        .filter(|r| r["event"] == "received")
        .map(|r| (r["seq"].as_u64().unwrap(), r["sender"].as_str().unwrap().to_string()))
        .collect();
    for m in &delivered_down {
        assert!(received.contains(m), "delivered by the link but not received on Earth: {m:?}");
    }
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
