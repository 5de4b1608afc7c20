//! The link-delay scenario suite: whole missions through the launcher (real
//! processes, their own loopback ports, a scaled mission clock) over links
//! that delay, lose, duplicate, reorder, black out, overflow, and segments
//! killed and started again. Each scenario asserts, from the run's records and
//! from what each end stored (the Earth station's store, the rover's journal):
//!
//! - every command executed exactly once: the upload delivered to the rover
//!   once, acknowledged (accepted) by it once, each task started at most once
//!   (a rover that executed an upload twice would number a second
//!   acknowledgement and a second `Started`, which Earth would store);
//! - nothing acknowledged lost: every message one end acknowledged is in the
//!   other's store, once (and, given the scenario's linger, everything sent
//!   arrived);
//! - the mission completes, or ends in a reported safe state (the rover
//!   restarted mid-task fails that task with the reason and stops);
//! - `operator.json` and `endpoints.json` name the API the Earth station served
//!   last (a restarted station's new port).
//!
//! Each test prints one `LINK-SUITE |` row for docs/link.md.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use serde_json::Value;
use vap::simulate::{RunResult, SimulateOptions, simulate};
use vap_config::Scenario;
use vap_protocol::{Envelope, Message, Priority, TaskEventKind};
use vap_transport::{Endpoint, TransportConfig};

/// How a scenario is built: the link and what happens to the segments.
struct Case {
    name: String,
    seed: u64,
    /// Mission seconds per wall second.
    scale: f64,
    /// `[link.light_time]` (TOML body).
    light_time: String,
    /// Lines for `[link.uplink]` and `[link.downlink]` besides the bandwidth.
    uplink: String,
    downlink: String,
    uplink_bps: f64,
    downlink_bps: f64,
    /// Extra top-level TOML (e.g. `[[restart]]`).
    extra: String,
    /// The program's tasks (TOML).
    tasks: String,
    /// Mission seconds the segments run on after the outcome.
    linger_s: f64,
}

const TASKS: &str = r#"
[[teleprogram.tasks]]
type = "experiment"
id = "soil"
name = "soil"
duration_s = 60
[[teleprogram.tasks]]
type = "transmit"
id = "tx"
product = "soil"
bytes = 2000
[[teleprogram.tasks]]
type = "wait"
id = "w2"
duration_s = 30
"#;

impl Case {
    fn new(name: &str, scale: f64, light_s: f64) -> Case {
        Case {
            name: name.into(),
            seed: 1,
            scale,
            light_time: format!("kind = \"constant\"\nseconds = {light_s}"),
            uplink: String::new(),
            downlink: String::new(),
            uplink_bps: 2000.0,
            downlink_bps: 32000.0,
            extra: String::new(),
            tasks: TASKS.into(),
            // Long enough for the last acknowledgements to cross, lost ones sent again.
            linger_s: 6.0 * light_s + 400.0,
        }
    }

    fn toml(&self) -> String {
        format!(
            r#"
name = "{name}"
seed = {seed}
{extra}
[clock]
scale = {scale}
[link.light_time]
{light_time}
[link.uplink]
bandwidth_bps = {uplink_bps}
{uplink}
[link.downlink]
bandwidth_bps = {downlink_bps}
{downlink}
[link.orbiter]
bandwidth_bps = 2000000.0
# No orbiter pair: these missions are about the rover's link (no map to build).
loss_probability = 1.0
[world]
step_s = 1.0
sensor_period_s = 2.0
truth_period_s = 20.0
drive_hold_s = 10.0
[rover]
telemetry_period_s = 120
heartbeat_period_s = 600
[orbiter]
heartbeat_period_s = 1200
image_at_s = 1
[earth]
upload_at_s = 10
[mission]
timeout_s = 60000
linger_s = {linger_s}
drain_max_s = 20000
[teleprogram]
id = "suite"
{tasks}
"#,
            name = self.name,
            seed = self.seed,
            extra = self.extra,
            scale = self.scale,
            light_time = self.light_time,
            uplink_bps = self.uplink_bps,
            uplink = self.uplink,
            downlink_bps = self.downlink_bps,
            downlink = self.downlink,
            linger_s = self.linger_s,
            tasks = self.tasks,
        )
    }

    fn run(&self) -> (tempfile::TempDir, RunResult) {
        let scenario = Scenario::from_toml_str(&self.toml(), None).expect("suite scenario");
        let dir = vap_tests::scratch(&format!("suite-{}-{}", self.name, self.seed));
        let opts = SimulateOptions {
            scenario,
            out: dir.path().join("run"),
            bin_dir: vap_tests::bin_dir(),
            progress: false,
            ready_timeout_s: 60.0,
            record: false,
            operator: false,
        };
        let result = simulate(&opts, Arc::new(AtomicBool::new(false))).expect("simulation");
        (dir, result)
    }
}

/// What the checks found, for the table.
#[derive(Debug)]
struct Found {
    outcome: Value,
    started: BTreeMap<u32, usize>,
    events: Vec<(u32, TaskEventKind)>,
    retransmitted: (u64, u64),
    drops: BTreeMap<String, usize>,
}

fn kind_of(stream: Priority) -> &'static [&'static str] {
    match stream {
        Priority::Command => &["teleprogram_ack"],
        Priority::Event => &["task_event"],
        Priority::Bulk => &["data_product"],
        Priority::Telemetry => &[],
    }
}

/// The suite's assertions on one run (see the module's documentation).
fn check(case: &Case, r: &RunResult) -> Found {
    let s = r.to_json();
    let run = &r.out;
    assert!(s["failure"].is_null(), "{}: a process failed: {}", case.name, s["failure"]);
    // operator.json and endpoints.json name the API the Earth station served last
    // (a restarted station serves it on a new port).
    let out = std::fs::read_to_string(run.join("logs/earth-station.out")).expect("the Earth station's output");
    let apis: Vec<String> = out
        .lines()
        .filter_map(|l| match vap_config::ProcessLine::parse(l) {
            vap_config::ProcessLine::Api(url) => Some(url),
            _ => None,
        })
        .collect();
    let restarts = case.extra.matches("process = \"earth-station\"").count();
    assert_eq!(apis.len(), 1 + restarts, "{}: one API line per start: {apis:?}", case.name);
    let read = |name: &str| -> Value {
        serde_json::from_str(&std::fs::read_to_string(run.join(name)).unwrap_or_else(|e| panic!("{name}: {e}")))
            .unwrap()
    };
    assert_eq!(read("operator.json")["url"], apis[apis.len() - 1], "{}: operator.json", case.name);
    assert_eq!(read("endpoints.json")["api"]["earth-station"], serde_json::json!([apis[apis.len() - 1]]));
    let store = earth_station::store::Store::open(&run.join(earth_station::store::FILE_NAME)).expect("the Earth store");
    let earth: Endpoint<Envelope> = Endpoint::from_state_bytes(
        TransportConfig::default(),
        &store.journal(earth_station::TRANSPORT_JOURNAL).unwrap().expect("the Earth station's transport state"),
    )
    .unwrap();
    let rover = rover::onboard::OnBoard::open(run, TransportConfig::default()).expect("the rover's journal");

    // The upload: one, numbered 1 on Earth's command stream, delivered once on board.
    let programs = store.programs().unwrap();
    assert_eq!(programs.len(), 1, "{programs:?}");
    assert_eq!(programs[0].sequence, Some(1), "one signed upload");
    assert_eq!(earth.sent_through(Priority::Command), 1, "the upload is the only reliable uplink message");
    assert_eq!(rover.transport.delivered_through(Priority::Command), 1, "the upload reached the rover, once");
    assert_eq!(rover.memory.last_upload, Some(1), "the rover's gate remembers it");
    assert_eq!(earth.unacknowledged_count(), 0, "the rover acknowledged the upload");

    // Nothing acknowledged lost, everything sent arrived: each of the rover's streams
    // is on Earth up to its last number, and each message stored once.
    let records = store.records(0, 100_000, None).unwrap();
    for stream in [Priority::Command, Priority::Event, Priority::Bulk] {
        let sent = rover.transport.sent_through(stream);
        let acknowledged_max =
            (1..=sent).filter(|n| !rover.transport.unacknowledged(stream).any(|(k, _)| k == *n)).max().unwrap_or(0);
        let delivered = earth.delivered_through(stream);
        assert!(
            delivered >= acknowledged_max,
            "{stream:?}: acknowledged up to {acknowledged_max}, Earth has {delivered}"
        );
        assert_eq!(delivered, sent, "{}: {stream:?}: the rover sent {sent}, Earth has {delivered}", case.name);
        let stored = records.iter().filter(|r| kind_of(stream).contains(&r.kind.as_str())).count() as u64;
        assert_eq!(stored, sent, "{stream:?}: each message stored once");
    }

    // Executed exactly once: one acknowledgement (accepted), each task started at most once.
    let acks: Vec<&Value> = records.iter().filter(|r| r.kind == "teleprogram_ack").map(|r| &r.body).collect();
    assert_eq!(acks.len(), 1, "{acks:?}");
    assert_eq!(acks[0]["TeleprogramAck"]["outcome"], "Accepted", "{}", acks[0]);
    let mut started = BTreeMap::new();
    let mut events = Vec::new();
    for rec in records.iter().filter(|r| r.kind == "task_event") {
        let m: Message = serde_json::from_value(rec.body.clone()).expect("a task event");
        let Message::TaskEvent { task_index, event, .. } = m else { panic!("{m:?}") };
        if event == TaskEventKind::Started {
            *started.entry(task_index).or_insert(0usize) += 1;
        }
        events.push((task_index, event));
    }
    assert!(started.values().all(|&n| n == 1), "{}: a task started twice: {started:?}", case.name);
    let completions: Vec<_> =
        events.iter().filter(|(_, e)| matches!(e, TaskEventKind::ProgramCompleted { .. })).collect();
    assert_eq!(completions.len(), 1, "one completion: {events:?}");

    let mut drops = BTreeMap::new();
    for l in s["link"].as_array().unwrap() {
        // The rover's own link (the orbiter's relay loses its pair on purpose here).
        if let Some(d) = l["dropped"].as_str().filter(|_| l["channel"] == "rover") {
            *drops.entry(d.to_string()).or_insert(0) += 1;
        }
    }
    let (es, rs) = (earth.stats(), rover.transport.stats());
    let found = Found {
        outcome: s["outcome"].clone(),
        started,
        events,
        retransmitted: (es.retransmitted, rs.retransmitted),
        drops,
    };
    eprintln!(
        "LINK-SUITE | {} | {} | {} | {} | {} | {} up, {} down | {} on board, {} on Earth | {:?} | {:.0} | {:.1} |",
        case.name,
        case.seed,
        s["outcome"],
        acks.len(),
        found.started.len(),
        es.retransmitted,
        rs.retransmitted,
        rs.duplicates,
        es.duplicates,
        found.drops,
        f(&s["mission_end_s"]),
        f(&s["wall_s"]),
    );
    found
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

fn completed_all(case: &Case, found: &Found) {
    assert_eq!(
        found.outcome,
        serde_json::json!({ "outcome": "completed", "completed": 3, "failed": 0 }),
        "{}: {:?}",
        case.name,
        found.events
    );
    assert_eq!(found.started.len(), 3, "every task started: {:?}", found.started);
}

/// Runs the cases at once (each its own processes and ports) and checks each.
fn run_all(cases: Vec<Case>, then: fn(&Case, &Found)) {
    let runs: Vec<_> = cases
        .into_iter()
        .map(|c| {
            std::thread::spawn(move || {
                let (dir, r) = c.run();
                let found = check(&c, &r);
                then(&c, &found);
                drop(dir);
            })
        })
        .collect();
    let mut failed = Vec::new();
    for h in runs {
        if let Err(e) = h.join() {
            failed.push(e);
        }
    }
    if let Some(e) = failed.pop() {
        std::panic::resume_unwind(e);
    }
}

#[test]
fn light_times_of_3_and_22_3_minutes_deliver_every_command_once() {
    run_all(vec![Case::new("light-3min", 100.0, 180.0), Case::new("light-22.3min", 400.0, 1338.0)], completed_all);
}

#[test]
fn under_10_percent_loss_5_percent_duplication_and_reordering_both_ways_at_22_3_minutes_every_seed_executes_once() {
    let impair =
        "loss_probability = 0.1\nduplicate_probability = 0.05\nreorder_probability = 0.05\nreorder_max_delay_s = 120.0";
    let cases = (1..=3)
        .map(|seed| Case {
            seed,
            uplink: impair.into(),
            downlink: impair.into(),
            linger_s: 8.0 * 1338.0,
            ..Case::new("lossy-22.3min", 400.0, 1338.0)
        })
        .collect();
    run_all(cases, completed_all);
}

#[test]
fn a_blackout_starting_mid_upload_and_a_light_time_changing_during_the_pass() {
    // At 200 bit/s the upload takes over 15 s to leave: the window closes 5 s into it
    // and opens again 600 s later (the link resumes the frame; the station sends it again).
    let blackout = Case {
        uplink_bps: 200.0,
        uplink: "contact = { windows = [[0.0, 15.0], [615.0, 1.0e9]] }".into(),
        ..Case::new("blackout-mid-upload", 100.0, 180.0)
    };
    // From 3 to 20 minutes over the pass, with losses so that timeouts matter.
    let changing = Case {
        light_time: "kind = \"schedule\"\ninterpolation = \"linear\"\npoints = [[0.0, 180.0], [3000.0, 1200.0]]".into(),
        uplink: "loss_probability = 0.1".into(),
        downlink: "loss_probability = 0.1".into(),
        linger_s: 8.0 * 1200.0,
        ..Case::new("light-time-changing", 300.0, 180.0)
    };
    run_all(vec![blackout, changing], |case, found| {
        completed_all(case, found);
        if case.name == "blackout-mid-upload" {
            assert!(found.retransmitted.0 >= 1, "the upload was sent again during the blackout: {found:?}");
        }
    });
}

#[test]
fn a_queue_overflow_on_the_downlink_is_made_up_by_retransmission() {
    // Two messages of room on a slow downlink (an event takes some 7 s to leave at
    // 100 bit/s): when a task ends the rover sends a burst (its completion, the next
    // task's start, the data, ...) and the link drops what does not fit.
    let case = Case {
        downlink_bps: 100.0,
        downlink: "queue_capacity_messages = 2".into(),
        tasks: TASKS.replace("bytes = 2000", "bytes = 100"),
        linger_s: 12.0 * 180.0 + 400.0,
        ..Case::new("queue-overflow", 100.0, 180.0)
    };
    run_all(vec![case], |case, found| {
        completed_all(case, found);
        let dropped = found.drops.get("queue_full").copied().unwrap_or(0);
        assert!(dropped >= 1, "the queue overflowed: {:?}", found.drops);
        assert!(found.retransmitted.1 >= 1, "the rover sent again what was dropped: {found:?}");
    });
}

#[test]
fn the_rover_killed_mid_task_ends_in_a_reported_safe_state_and_the_earth_station_killed_loses_nothing() {
    // The rover: killed during the first task (a 2500 s wait; the kill at 1200 s
    // leaves room for a slow start of the processes under load), down 60 s.
    let rover = Case {
        tasks: TASKS.replace("duration_s = 60", "duration_s = 2500"),
        extra: "[[restart]]\nprocess = \"rover\"\nat_s = 1200\ndown_s = 60".into(),
        ..Case::new("rover-restart", 100.0, 180.0)
    };
    // The Earth station: killed after its upload went, while the rover's acknowledgement
    // and events come down (what arrives while it is down, the rover sends again), down 300 s.
    let earth = Case {
        extra: "[[restart]]\nprocess = \"earth-station\"\nat_s = 450\ndown_s = 300".into(),
        ..Case::new("earth-restart", 100.0, 180.0)
    };
    run_all(vec![rover, earth], |case, found| {
        if case.name == "earth-restart" {
            completed_all(case, found);
            return;
        }
        // The safe state, reported: the interrupted task failed with the reason, no
        // later task ran, the program completed with the counts.
        assert_eq!(found.outcome, serde_json::json!({ "outcome": "completed", "completed": 0, "failed": 1 }));
        let failed: Vec<_> = found.events.iter().filter(|(_, e)| matches!(e, TaskEventKind::Failed { .. })).collect();
        assert!(
            matches!(failed.as_slice(), [(0, TaskEventKind::Failed { reason })] if reason.contains("rover restarted")),
            "{:?}",
            found.events
        );
        assert_eq!(found.started.keys().copied().collect::<Vec<_>>(), [0], "only the first task ever started");
    });
}
