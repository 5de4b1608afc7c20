//! The rover drives through its simulated hardware, across real processes.
//!
//! The test joins the Mars network as an evaluation observer (it may read the
//! truth on `vap/mars/eval/**`; the rover may not): it connects to every Mars
//! listener of the run, found in the run folder's `endpoints.json`, and records the truth poses and the rover's telemetry (its dead-reckoned
//! estimate) as they are published on Mars, before any light time.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use serde_json::Value;
use vap::simulate::{SimulateOptions, simulate};
use vap_clock::{ScaledClock, SharedClock};
use vap_config::net::NetConfig;
use vap_config::{OrbiterConfig, Scenario, SegmentConfig};
use vap_net::{Inbox, Outbox};
use vap_protocol::hardware::{BodyAlong, HardwareFault, Pose3};
use vap_protocol::keys::{self, Direction};
use vap_protocol::{Message, MessageKind, Node, Pose2, RoverState};
use vap_terrain::vehicle::RoverGeometry;

/// A truth pose as published, with its mission time of sending.
#[derive(Debug, Clone)]
struct Truth {
    at_s: f64,
    pose: Pose3,
    travelled_m: f64,
    fault: Option<HardwareFault>,
}

/// Rover telemetry as published on Mars.
#[derive(Debug, Clone)]
struct Estimate {
    at_s: f64,
    pose: Pose2,
    state: RoverState,
}

#[derive(Debug, Default)]
struct Observed {
    truths: Vec<Truth>,
    telemetry: Vec<Estimate>,
    /// Mast images answering the test's capture request: (request id, camera, width, height, pixel bytes, grey spread).
    images: Vec<(u64, u8, u32, u32, usize, u8)>,
}

/// The capture request the drive test sends on the rover's hardware key once the rover rests after its drive.
const CAPTURE: (u64, f64, f64, u32) = (42, 20.0, 14.0, 128);

/// The run's Mars listeners (`endpoints.json`, written by the launcher once every process listens).
fn wait_for_mars_endpoints(run: &Path) -> Vec<String> {
    let path = run.join("endpoints.json");
    for _ in 0..2400 {
        if let Ok(text) = std::fs::read_to_string(&path) {
            let v: Value = serde_json::from_str(&text).expect("endpoints.json is JSON");
            let mars = v["mars"].as_object().expect("a mars network");
            return mars
                .values()
                .flat_map(|eps| eps.as_array().unwrap().iter())
                .map(|e| e.as_str().unwrap().into())
                .collect();
        }
        std::thread::sleep(Duration::from_millis(25));
    }
    panic!("{} did not appear", path.display());
}

/// Runs a scenario while observing the Mars network.
fn run_observed(name: &str, scenario_toml: &str, capture: bool) -> (tempfile::TempDir, Value, Observed) {
    let scenario = Scenario::from_toml_str(scenario_toml, None).expect("test scenario");
    let dir = vap_tests::scratch(name);
    let out = dir.path().join("run");
    let opts = SimulateOptions {
        scenario,
        out: out.clone(),
        bin_dir: vap_tests::bin_dir(),
        progress: false,
        ready_timeout_s: 60.0,
        // These runs observe the Mars network themselves, at 100x and more: no recorder
        // beside them (one process fewer on the shared cores; recording.rs checks it).
        record: false,
        operator: false,
    };
    let mission = std::thread::spawn(move || simulate(&opts, Arc::new(AtomicBool::new(false))));
    let mars_endpoints = wait_for_mars_endpoints(&out);
    let orbiter = OrbiterConfig::from_file(&out.join("config").join("orbiter-sim.toml")).expect("orbiter-sim's config");
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    let observed = rt.block_on(async {
        let net = NetConfig { listen: vec![], connect: mars_endpoints };
        let session = vap_net::open(&net).await.expect("joining the Mars network");
        let mut truth = Inbox::subscribe(&session, keys::EVAL_POSE, &[MessageKind::TruthPose]).await.unwrap();
        let telemetry_key = keys::carried_key(Direction::Downlink, MessageKind::Telemetry);
        let mut telemetry = Inbox::subscribe(&session, &telemetry_key, &[MessageKind::Telemetry]).await.unwrap();
        let mut images = Inbox::subscribe(&session, keys::HW_IMAGE, &[MessageKind::CameraImage]).await.unwrap();
        // The test asks the mast for a capture on the rover's behalf (the hardware serves whoever asks on board).
        let clock: SharedClock = Arc::new(ScaledClock::new(orbiter.common.clock).unwrap());
        let outbox = Outbox::new(session.clone(), Node::Rover, clock);
        let mut asked = !capture;
        let mut seen = Observed::default();
        while !mission.is_finished() {
            tokio::select! {
                Some(Ok((_, env))) = truth.recv() => {
                    if let Message::TruthPose { world_from_rover, travelled_m, fault, .. } = env.body {
                        seen.truths.push(Truth { at_s: env.sent.as_secs_f64(), pose: world_from_rover, travelled_m, fault });
                    }
                }
                Some(Ok((_, env))) = images.recv() => {
                    if let Message::CameraImage { request_id, camera, width, height, pixels, .. } = env.body {
                        let spread = pixels.iter().max().unwrap_or(&0) - pixels.iter().min().unwrap_or(&0);
                        seen.images.push((request_id, camera, width, height, pixels.len(), spread));
                    }
                }
                Some(Ok((_, env))) = telemetry.recv() => {
                    if let Message::Telemetry { world_from_rover, state, .. } = env.body {
                        seen.telemetry.push(Estimate { at_s: env.sent.as_secs_f64(), pose: world_from_rover, state });
                        // Once the drive is over: the render takes a core for a while, which
                        // at 100x would starve the chassis' loop during the drive.
                        if !asked && state == RoverState::Waiting {
                            asked = true;
                            let (request_id, pan_deg, tilt_deg, size_px) = CAPTURE;
                            let body = Message::CaptureRequest { request_id, pan_deg, tilt_deg, size_px };
                            outbox.send(keys::HW_CAPTURE, body).await.unwrap();
                        }
                    }
                }
                _ = tokio::time::sleep(Duration::from_millis(20)) => {}
            }
        }
        session.close().await.ok();
        seen
    });
    let summary = mission.join().expect("the mission thread").expect("simulation").to_json();
    (dir, summary, observed)
}

/// The truth published closest to mission time `t`.
fn truth_at(o: &Observed, t: f64) -> &Truth {
    o.truths.iter().min_by(|a, b| (a.at_s - t).abs().total_cmp(&(b.at_s - t).abs())).expect("some truth observed")
}

fn task_events(summary: &Value) -> Vec<Value> {
    summary["earth"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["kind"] == "task_event" && r["event"] == "received")
        .map(|r| r["body"]["TaskEvent"].clone())
        .collect()
}

#[test]
fn the_rover_drives_through_its_hardware_and_its_estimate_ends_near_the_truth() {
    let (_dir, s, o) = run_observed(
        "hw-drive",
        r#"
name = "hw-drive"
seed = 1
# 25x, not the 100x of the rock tests below: the chassis steps at 0.1 s on the
# procedural terrain (about a millisecond a step in the test build), and at 100x on
# two shared cores it falls behind in bursts of mission seconds, which the steering
# then sees as seconds of latency (CI: the last waypoint circled until its deadline).
[clock]
scale = 25
[link.light_time]
kind = "constant"
seconds = 180
[rover]
speed_mps = 0.15
telemetry_period_s = 10
# Dead reckoning through the hardware, driving blind (the eyes are tested below).
perceive_every_m = 0.0
[earth]
upload_at_s = 5
[orbiter]
image_at_s = 20
image_size = 64
[teleprogram]
id = "hw"
[[teleprogram.tasks]]
id = "drive"
type = "move_to"
waypoints = [[6.0, 0.0], [9.0, 3.0]]
[[teleprogram.tasks]]
id = "rest"
type = "wait"
duration_s = 60
"#,
        true,
    );
    assert_eq!(s["outcome"]["outcome"], "completed", "{}", s["outcome"]);
    assert_eq!(s["outcome"]["failed"], 0, "{}", s["outcome"]);
    // Every process stopped on its SIGTERM (none had to be killed), sensor traffic notwithstanding.
    for (name, code) in s["processes"].as_object().unwrap() {
        assert_eq!(code.as_i64(), Some(0), "{name} exit code {code}");
    }
    assert!(o.truths.len() > 50, "{} truths observed", o.truths.len());
    // The last estimate, sent while resting at the end of the drive, against the truth then.
    let last = o.telemetry.iter().rev().find(|e| e.state == RoverState::Waiting).expect("telemetry while resting");
    let truth = truth_at(&o, last.at_s);
    assert!((truth.at_s - last.at_s).abs() <= 2.0, "truth at {} vs telemetry at {}", truth.at_s, last.at_s);
    let err = (last.pose.x_m - truth.pose.x_m).hypot(last.pose.y_m - truth.pose.y_m);
    let travelled = truth.travelled_m;
    eprintln!(
        "hw-drive: travelled {travelled:.2} m; truth ({:.2}, {:.2}), estimate ({:.2}, {:.2}): error {err:.3} m",
        truth.pose.x_m, truth.pose.y_m, last.pose.x_m, last.pose.y_m
    );
    // The estimate says it reached the last waypoint; the truth is within the slip of it.
    assert!((last.pose.x_m - 9.0).hypot(last.pose.y_m - 3.0) <= 0.15, "{:?}", last.pose);
    assert!(travelled > 9.0 && travelled < 11.0, "{travelled}");
    assert!(err <= 0.05 * travelled + 0.1, "dead-reckoning error {err:.3} m after {travelled:.2} m");
    assert!(truth.fault.is_none());
    // The mast answered the capture request with its three cameras.
    let (request, _, _, size) = CAPTURE;
    let mut cams: Vec<u8> = o.images.iter().map(|i| i.1).collect();
    cams.sort();
    assert_eq!(cams, [1, 2, 3], "{:?}", o.images);
    for &(id, camera, w, h, bytes, spread) in &o.images {
        assert_eq!((id, w, h, bytes), (request, size, size, (size * size) as usize), "camera {camera}");
        assert!(spread > 40, "camera {camera}: a terrain view, not a flat image (spread {spread})");
    }
    // The orbiter's pair went to Earth with its pixels.
    let images: Vec<&Value> = s["earth"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["kind"] == "image_product" && r["event"] == "received")
        .collect();
    assert_eq!(images.len(), 2, "both orbiter views on Earth");
    for im in images {
        assert_eq!(im["body"]["ImageProduct"]["pixel_bytes"], 64 * 64, "{im}");
    }
}

/// A tall rock on the terrain crate's default site with a clear, level approach
/// from the west.
struct RockApproach {
    /// Start, site frame, metres: west of the rock, facing east.
    start_m: (f64, f64),
    /// The rock's centre, site frame, metres.
    rock_m: (f64, f64),
    /// The rock's height and the radius of its bounding circle, metres.
    height_m: f64,
    bound_m: f64,
    /// The site's seed.
    site_seed: u64,
}

impl RockApproach {
    /// The scenario of a drive from the start 8 m east, past the rock's place: a given
    /// program (`program_id`: the drive, then `more_tasks`), the `rover_lines` added to
    /// its `[rover]`.
    fn scenario(&self, name: &str, program_id: &str, rover_lines: &str, more_tasks: &str) -> String {
        let ((x, y), site_seed) = (self.start_m, self.site_seed);
        format!(
            r#"
name = "{name}"
[clock]
scale = 100
[link.light_time]
kind = "constant"
seconds = 180
[rover]
start = {{ x_m = {x}, y_m = {y}, yaw_deg = 0.0 }}
speed_mps = 0.15
telemetry_period_s = 10
{rover_lines}
[earth]
upload_at_s = 5
[mission]
linger_s = 60
[world]
site_seed = {site_seed}
[teleprogram]
id = "{program_id}"
[[teleprogram.tasks]]
id = "drive"
type = "move_to"
to = [{}, {y}]
{more_tasks}"#,
            x + 8.0
        )
    }
}

fn tall_rock_approach() -> RockApproach {
    let site = vap::cli::world::load_site(None).expect("the default site");
    let mut candidates = Vec::new();
    site.rocks_in(-200.0, -200.0, 200.0, 200.0, |r| {
        if r.height > 0.6 {
            candidates.push((r.x, r.y, r.height, r.radius, r.bound()));
        }
    });
    candidates.sort_by(|a, b| a.0.hypot(a.1).total_cmp(&b.0.hypot(b.1)));
    for (rx, ry, height, radius, bound) in candidates {
        let (x, y) = (rx - radius - 3.0, ry);
        // Nothing taller than a pebble within 2 m of the start or along the first 2 m,
        // and level ground under the wheels.
        let mut clear = true;
        site.rocks_in(x - 2.0, y - 2.0, x + 4.0, y + 2.0, |r| {
            if r.height > 0.2 && (r.x, r.y) != (rx, ry) {
                clear = false;
            }
        });
        let slope = (site.height(x + 0.6, y) - site.height(x - 0.6, y))
            .abs()
            .max((site.height(x, y + 0.5) - site.height(x, y - 0.5)).abs());
        if clear && slope < 0.15 {
            return RockApproach {
                start_m: (x, y),
                rock_m: (rx, ry),
                height_m: height,
                bound_m: bound,
                site_seed: site.config().seed,
            };
        }
    }
    panic!("no tall rock with a clear approach on the default site");
}

#[test]
fn a_drive_into_a_tall_rock_raises_a_fault_event_and_stops_the_rover_short_of_it() {
    let approach = tall_rock_approach();
    let ((x, y), (rock_x, rock_y), height, site_seed) =
        (approach.start_m, approach.rock_m, approach.height_m, approach.site_seed);
    // Blind, and the rover's own tilt limit off: the chassis' own check is what this test is about.
    let rover = "drive_tilt_limit_deg = 89.0\nperceive_every_m = 0.0";
    let tasks = "[[teleprogram.tasks]]\nid = \"rest\"\ntype = \"wait\"\nduration_s = 30\n";
    let (_dir, s, o) = run_observed("hw-rock", &approach.scenario("hw-rock", "into-the-rock", rover, tasks), false);
    eprintln!("hw-rock: rock of {height:.2} m ahead of ({x:.2}, {y:.2}) on site {site_seed}");
    assert_eq!(s["outcome"]["outcome"], "completed", "{}", s["outcome"]);
    assert_eq!((s["outcome"]["completed"].as_u64(), s["outcome"]["failed"].as_u64()), (Some(0), Some(1)));
    let events = task_events(&s);
    let failed =
        events.iter().find(|e| e["task_id"] == "drive" && e["event"]["Failed"].is_object()).expect("a failure");
    let reason = failed["event"]["Failed"]["reason"].as_str().unwrap();
    // The wheels may climb the rock's flank and tip before the belly meets it: either
    // stops the rover (the scenario turns the rover's own tilt limit off: this is the
    // chassis pressed on; the limit is tested on the same physics in orbiter-sim).
    assert!(
        reason.starts_with("hardware fault: belly contact at the front")
            || reason.starts_with("hardware fault: tip-over"),
        "{reason}"
    );
    assert!(!reason.contains(&format!("{height:.2}")), "the rock's height leaked to the rover: {reason}");
    eprintln!("hw-rock: {reason}");
    assert!(!events.iter().any(|e| e["task_id"] == "rest"), "nothing runs after the fault: {events:?}");
    // The truth: the belly met the rock driving ahead (or the nose tipped up its flank),
    // and the rover stays where it stopped, short of the rock.
    let faulted: Vec<&Truth> = o.truths.iter().filter(|t| t.fault.is_some()).collect();
    assert!(faulted.len() >= 5, "{} truths with the fault", faulted.len());
    assert!(
        matches!(
            faulted[0].fault,
            Some(HardwareFault::BellyContact { along: BodyAlong::Front, commanded_speed_mps, .. })
                if commanded_speed_mps > 0.0
        ) || matches!(faulted[0].fault, Some(HardwareFault::TipOver { pitch_deg, .. }) if pitch_deg.abs() > 25.0),
        "{:?}",
        faulted[0].fault
    );
    let stopped = faulted[0].pose;
    for t in &faulted {
        assert_eq!(t.pose, stopped, "the rover moved after its fault");
    }
    assert!(stopped.x_m > x + 0.5, "the rover drove towards the rock: {stopped:?}");
    // Still facing the drive direction (east), so the body's forward axis is that direction.
    assert!(stopped.yaw_rad.abs() < 0.1, "{stopped:?}");
    // The rock's centre in the stopped rover's body frame (x forward, y left): ahead of
    // the belly pan's front edge (so neither under the rover nor behind it), within the
    // track (the rock is in the path, which is why the rover stopped), and no farther
    // ahead than the rock's footprint reaches past that edge (it stopped on meeting it).
    let g = RoverGeometry::default();
    let front_edge_m = 0.5 * g.wheelbase_m + g.wheel_radius_m;
    let (s, c) = stopped.yaw_rad.sin_cos();
    let (dx, dy) = (rock_x - stopped.x_m, rock_y - stopped.y_m);
    let (ahead_m, left_m) = (dx * c + dy * s, -dx * s + dy * c);
    eprintln!("hw-rock: stopped with the rock's centre {ahead_m:.3} m ahead, {left_m:.3} m left");
    assert!(ahead_m > front_edge_m, "the rock is under or behind the rover: {ahead_m:.3} m ahead, {stopped:?}");
    assert!(left_m.abs() < 0.5 * g.track_m, "the rock is beside the rover's path: {left_m:.3} m");
    assert!(ahead_m < front_edge_m + approach.bound_m, "stopped before reaching the rock: {ahead_m:.3} m ahead");

    // Telemetry reports the fault state.
    assert_eq!(o.telemetry.last().map(|e| e.state), Some(RoverState::Fault));
}

/// The same rock on the way of a rover that sees: it looks before it drives, sees the
/// rock and never touches it (it goes round on a detour or stops short in its safe mode
/// and says so).
#[test]
fn a_tall_rock_on_the_way_is_seen_and_never_touched() {
    let approach = tall_rock_approach();
    let scenario = approach.scenario("hw-seen-rock", "past-the-rock", "perceive_every_m = 2.0", "");
    let (_dir, s, o) = run_observed("hw-seen-rock", &scenario, false);
    assert_eq!(s["outcome"]["outcome"], "completed", "{}", s["outcome"]);
    let events = task_events(&s);
    let perceived: Vec<&Value> = events.iter().filter(|e| e["event"]["Perceived"].is_object()).collect();
    assert!(!perceived.is_empty(), "the rover never looked: {events:?}");
    assert!(
        perceived.iter().any(|e| e["event"]["Perceived"]["blocked_by"].is_string()),
        "the rover never saw the rock: {perceived:?}"
    );
    let faulted: Vec<&Truth> = o.truths.iter().filter(|t| t.fault.is_some()).collect();
    assert!(faulted.is_empty(), "the chassis met the rock: {:?}", faulted.first());
    let decision = events.iter().find_map(|e| {
        e["event"]["Detoured"]["by"]
            .as_str()
            .map(|by| format!("detoured round {by}"))
            .or_else(|| e["event"]["Failed"]["reason"].as_str().map(str::to_string))
    });
    let decision = decision.unwrap_or_else(|| "drove past it".into());
    eprintln!("hw-seen-rock: {} looks; {decision}", perceived.len());
    assert!(!decision.contains("hardware fault"), "the rover pressed on into the rock: {decision}");
}
