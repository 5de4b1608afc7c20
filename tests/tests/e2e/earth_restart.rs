//! The Earth station as a real process, with the test standing in for the
//! link, the rover and the orbiter's relay on the Earth network: killed with
//! SIGKILL mid-mission and started again on the same run folder, it has lost
//! nothing it stored or that was acknowledged, its API answers the same, it
//! plans on the site map it had built (reloaded from the run folder, with no
//! new orbiter pair), it does not upload its program again, and its next upload
//! takes the next sequence number.

use std::io::{BufRead as _, Read as _, Write as _};
use std::time::Duration;

use serde_json::Value;
use vap_clock::{ClockConfig, ScaledClock, SharedClock};
use vap_config::net::NetConfig;
use vap_config::{ApiSection, Common, EarthConfig, Scenario, SegmentConfig};
use vap_net::{Inbox, Outbox};
use vap_protocol::keys::{self, Direction};
use vap_protocol::signing::{OperatorKey, UploadGate};
use vap_protocol::{AckOutcome, Message, MessageKind, Node, Pose2, RoverState, Task, TaskAction, Teleprogram};

/// One HTTP/1.1 request on loopback; (status, body).
pub(super) fn http(base: &str, method: &str, path: &str, token: &str) -> (u16, String) {
    let addr = base.strip_prefix("http://").expect("an http URL");
    let mut s = std::net::TcpStream::connect(addr).expect("the API listens");
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    let req = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nAuthorization: Bearer {token}\r\nContent-Type: application/json\r\nContent-Length: 0\r\nConnection: close\r\n\r\n"
    );
    s.write_all(req.as_bytes()).unwrap();
    let mut out = String::new();
    s.read_to_string(&mut out).unwrap();
    let (head, body) = out.split_once("\r\n\r\n").expect("a response");
    let status = head.split(' ').nth(1).and_then(|c| c.parse().ok()).expect("a status");
    (status, body.to_string())
}

pub(super) fn post_json(base: &str, path: &str, token: &str, body: &str) -> (u16, String) {
    let addr = base.strip_prefix("http://").unwrap();
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    let req = format!(
        "POST {path} HTTP/1.1\r\nHost: {addr}\r\nAuthorization: Bearer {token}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    );
    s.write_all(req.as_bytes()).unwrap();
    let mut out = String::new();
    s.read_to_string(&mut out).unwrap();
    let (head, body) = out.split_once("\r\n\r\n").unwrap();
    (head.split(' ').nth(1).unwrap().parse().unwrap(), body.to_string())
}

pub(super) struct Station {
    pub(super) child: std::process::Child,
    pub(super) url: String,
}

pub(super) fn start(cfg: &std::path::Path, log: &std::path::Path) -> Station {
    let mut child = std::process::Command::new(vap_tests::bin_dir().join("earth-station"))
        .arg("--config")
        .arg(cfg)
        .stdout(std::process::Stdio::piped())
        .stderr(std::fs::OpenOptions::new().create(true).append(true).open(log).unwrap())
        .spawn()
        .unwrap();
    let mut lines = std::io::BufReader::new(child.stdout.take().unwrap()).lines();
    let url = loop {
        let line = lines.next().expect("an API line before the output ends").unwrap();
        if let vap_config::ProcessLine::Api(url) = vap_config::ProcessLine::parse(&line) {
            break url;
        }
    };
    // Keep reading so the station never blocks on a full pipe.
    std::thread::spawn(move || for _ in lines.map_while(Result::ok) {});
    Station { child, url }
}

/// Polls `f` (up to 30 s) until it says yes.
async fn until(what: &str, f: impl FnMut() -> bool) {
    until_within(what, 30, f).await
}

/// Polls `f` (up to `limit_s` s) until it says yes.
async fn until_within(what: &str, limit_s: u64, mut f: impl FnMut() -> bool) {
    for _ in 0..limit_s * 10 {
        if f() {
            return;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    panic!("{what}: not within {limit_s} s");
}

/// Whether the station's mission state shows a site map.
fn has_map(url: &str, token: &str) -> bool {
    let (_, m) = http(url, "GET", "/api/v1/mission", token);
    serde_json::from_str::<Value>(&m).is_ok_and(|m| !m["map"].is_null())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_earth_station_killed_and_restarted_loses_nothing_and_answers_the_same() {
    let dir = vap_tests::scratch("earth-restart");
    let any = || NetConfig { listen: vec![NetConfig::ANY_LOOPBACK_PORT.into()], connect: vec![] };
    let earth = vap_net::open(&any()).await.unwrap();
    let key = OperatorKey::from_secret_bytes([3; 32]);
    let clock_cfg = ClockConfig::starting_now(1.0, 0.0);
    let clock: SharedClock = std::sync::Arc::new(ScaledClock::new(clock_cfg).unwrap());
    let scenario = Scenario::default_scenario();
    let program = Teleprogram {
        id: "auto".into(),
        tasks: vec![Task { id: "w".into(), action: TaskAction::Wait { duration_s: 5.0 } }],
        network: None,
        map: None,
    };
    let (operator, viewer) = ("a".repeat(40), "b".repeat(40));
    let mut section = scenario.earth.clone();
    section.upload_at_s = 0.0;
    let config = EarthConfig {
        common: Common { clock: clock_cfg, seed: 5, run_dir: dir.path().to_path_buf() },
        net: NetConfig { listen: any().listen, connect: vap_net::listening(&earth).await },
        teleprogram: Some(program),
        earth: section,
        rover_start: scenario.rover.start,
        link: scenario.link.clone(),
        timeout_s: 10_000.0,
        operator_key: key.secret_hex(),
        api: ApiSection { operator_token: operator.clone(), viewer_token: viewer.clone() },
        operator_mode: false,
    };
    let cfg_path = dir.path().join("earth-station.toml");
    std::fs::write(&cfg_path, config.to_toml_string().unwrap()).unwrap();
    let log = dir.path().join("earth-station.log");

    // The test is the link (statistics) and the rover (acknowledgements, telemetry).
    let stats = super::play_link(&earth, clock.clone(), 3000);
    let mut uplink = Inbox::subscribe(&earth, keys::UPLINK_ALL, keys::carried_kinds(Direction::Uplink)).await.unwrap();
    let rover = Outbox::new(earth.clone(), Node::Rover, clock.clone());
    let down = |k| keys::carried_key(Direction::Downlink, k);
    let mut gate = UploadGate::new(key.public());
    let mut next_upload = async || -> (String, u64) {
        loop {
            let got = tokio::time::timeout(Duration::from_secs(30), uplink.recv()).await.expect("an upload in time");
            let (_, env) = got.unwrap().unwrap();
            if let Message::TeleprogramUpload { program, sequence, signature } = env.body {
                gate.admit(&program, sequence, &signature).expect("signed with the run's key, a fresh sequence");
                return (program.id, sequence);
            }
        }
    };
    let ack = |id: &str, sequence: u64| Message::TeleprogramAck {
        program_id: id.into(),
        sequence,
        outcome: AckOutcome::Accepted,
    };

    let first = start(&cfg_path, &log);
    // The automatic upload, then one through the API.
    assert_eq!(next_upload().await, ("auto".into(), 1));
    rover.send(&down(MessageKind::TeleprogramAck), ack("auto", 1)).await.unwrap();
    let body = r#"{"id":"op-1","tasks":[{"type":"wait","duration_s":3}]}"#;
    assert_eq!(post_json(&first.url, "/api/v1/teleprograms", &operator, body).0, 201);
    assert_eq!(http(&first.url, "POST", "/api/v1/teleprograms/op-1/upload", &operator).0, 202);
    assert_eq!(next_upload().await, ("op-1".into(), 2));
    rover.send(&down(MessageKind::TeleprogramAck), ack("op-1", 2)).await.unwrap();
    let telemetry = Message::Telemetry {
        world_from_rover: Pose2 { x_m: 1.5, y_m: -2.0, yaw_rad: 0.25 },
        pose_covariance: vap_protocol::PoseCovariance::default(),
        current_task: Some("w".into()),
        state: RoverState::Waiting,
        odometry_m: 0.0,
    };
    rover.send(&down(MessageKind::Telemetry), telemetry).await.unwrap();
    // The orbiter's pair, as orbiter-sim renders it, comes down the relay: the station builds its map.
    let site = orbiter_sim::hardware::site_for(&scenario.world, 5).unwrap();
    let start_xy = (scenario.rover.start.x_m, scenario.rover.start.y_m);
    let pair =
        orbiter_sim::hardware::orbiter_pair(&site, &scenario.orbiter, start_xy, "orbiter-5", clock.now()).unwrap();
    let orbiter = Outbox::new(earth.clone(), Node::OrbiterSim, clock.clone());
    for view in pair {
        orbiter.send(&down(MessageKind::ImageProduct), view).await.unwrap();
    }
    let url = first.url.clone();
    until_within("the site map built", 240, || has_map(&url, &viewer)).await;
    let goals = r#"{"id":"replan","goals":[{"at":[6.0,2.0],"name":"near"}],"from":[0.0,0.0]}"#;
    let (status, planned_before) = post_json(&first.url, "/api/v1/plan", &operator, goals);
    assert_eq!(status, 200, "{planned_before}");
    // A third program stored, never uploaded.
    let body3 = r#"{"id":"op-2","tasks":[{"type":"wait","duration_s":3}]}"#;
    assert_eq!(post_json(&first.url, "/api/v1/teleprograms", &operator, body3).0, 201);
    let url = first.url.clone();
    until("both acknowledgements and the telemetry stored", || {
        let (_, b) = http(&url, "GET", "/api/v1/teleprograms", &viewer);
        let (_, m) = http(&url, "GET", "/api/v1/mission", &viewer);
        b.matches("\"acknowledged\"").count() == 2 && m.contains("\"waiting\"")
    })
    .await;
    let reads = [
        "/api/v1/teleprograms",
        "/api/v1/teleprograms/auto",
        "/api/v1/teleprograms/op-1",
        "/api/v1/teleprograms/op-2",
        "/api/v1/events/history?kind=teleprogram_ack",
        "/api/v1/events/history?kind=telemetry",
    ];
    let before: Vec<(u16, String)> = reads.iter().map(|p| http(&first.url, "GET", p, &viewer)).collect();
    let rover_before: Value =
        serde_json::from_str::<Value>(&http(&first.url, "GET", "/api/v1/mission", &viewer).1).unwrap()["rover"].clone();

    // SIGKILL: no shutdown, no flush.
    let mut first = first;
    first.child.kill().unwrap();
    first.child.wait().unwrap();
    let second = start(&cfg_path, &log);
    let after: Vec<(u16, String)> = reads.iter().map(|p| http(&second.url, "GET", p, &viewer)).collect();
    for ((path, b), a) in reads.iter().zip(&before).zip(&after) {
        assert_eq!(a, b, "{path} answers differently after the restart");
        assert_eq!(a.0, 200, "{path}");
    }
    let rover_after = serde_json::from_str::<Value>(&http(&second.url, "GET", "/api/v1/mission", &viewer).1).unwrap();
    assert_eq!(rover_after["rover"], rover_before);
    // The site map it had built is back (no new pair came): it plans as before.
    let url = second.url.clone();
    until_within("the site map reloaded after the restart", 60, || has_map(&url, &viewer)).await;
    let (status, planned_after) = post_json(&second.url, "/api/v1/plan", &operator, goals);
    assert_eq!(status, 200, "the planning call after the restart: {planned_after}");
    let (before, after): (Value, Value) =
        (serde_json::from_str(&planned_before).unwrap(), serde_json::from_str(&planned_after).unwrap());
    assert_eq!(after["program"], before["program"], "the same program on the reloaded map");
    assert_eq!(after["routes"], before["routes"]);
    // The automatic program is not uploaded again; the next upload is number 3.
    assert_eq!(http(&second.url, "POST", "/api/v1/teleprograms/op-2/upload", &operator).0, 202);
    assert_eq!(next_upload().await, ("op-2".into(), 3), "nothing else went up after the restart");

    stats.abort();
    let mut second = second;
    // SAFETY: kill(2) on our own child's pid.
    unsafe { libc::kill(second.child.id() as i32, libc::SIGTERM) };
    second.child.wait().unwrap();
    let log = std::fs::read_to_string(&log).unwrap();
    assert!(log.contains("already uploaded before this station started"), "{log}");
    assert!(log.contains("site map reloaded"), "{log}");
}
