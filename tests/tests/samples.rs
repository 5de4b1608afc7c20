//! Small valid files of every decoder of outside input, built by the project's
//! own writers: the starting points of the damaged copies in `decoders.rs` and
//! the seed corpora of the cargo-fuzz targets (`examples/fuzz_seeds.rs`).
// Each user takes what it needs.
#![allow(dead_code)]

use vap_clock::MissionTime;
use vap_protocol::{Envelope, Message, Node, Task, TaskAction, Teleprogram};

/// The embedded default scenario, as TOML.
pub fn default_scenario_toml() -> String {
    vap_config::Scenario::default_scenario().to_toml_string()
}

/// A camera file of the L rig's first camera.
pub fn camera_json() -> String {
    vap_geometry::rectify::l_rig(256, 200.0, 0.3).expect("the L rig")[0].to_json_string()
}

/// A 9x7 DEM GeoTIFF.
pub fn dem_tiff() -> Vec<u8> {
    let dem = vap_dem::Dem::from_fn(0.0, 0.0, 1.0, 9, 7, |x, y| (x * 0.1 + y * 0.2) as f32).unwrap();
    let mut out = std::io::Cursor::new(Vec::new());
    dem.write_geotiff_to(&mut out).unwrap();
    out.into_inner()
}

/// A 5x3 PFM float map.
pub fn pfm() -> Vec<u8> {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.pfm");
    let map = vap_vision::FloatMap::from_vec(5, 3, (0..15).map(|v| v as f32).collect()).unwrap();
    vap_vision::io::write_pfm(&path, &map).unwrap();
    std::fs::read(path).unwrap()
}

/// A 6x4 grey PNG.
pub fn png() -> Vec<u8> {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("g.png");
    let img = vap_vision::GrayImage::from_vec(6, 4, (0..24).collect()).unwrap();
    vap_vision::io::write_png(&path, &img).unwrap();
    std::fs::read(path).unwrap()
}

/// Two lines of `link-records.jsonl` and two of `earth-records.jsonl`.
pub fn records_jsonl() -> (String, String) {
    let link = vap_record::LinkRecord {
        direction: vap_protocol::keys::Direction::Downlink,
        channel: vap_record::Channel::Rover,
        kind: vap_record::LinkKind::Message(vap_protocol::MessageKind::Telemetry),
        seq: Some(3),
        sender: Some(vap_protocol::Node::Rover),
        bytes: 60,
        light_time_s: 300.0,
        sent_s: Some(10.0),
        accepted_s: 10.0,
        tx_start_s: Some(10.0),
        tx_end_s: Some(10.1),
        delivered_s: Some(310.1),
        held_s: None,
        dropped: None,
        duplicate: false,
    };
    let earth = vap_record::EarthRecord::End {
        result: vap_record::Outcome::Completed { completed: 3, failed: 0 },
        map: vap_record::MapState::Ready,
        malformed: 0,
        at_s: 900.0,
    };
    let line = |v: String| format!("{v}\n{v}\n");
    (line(serde_json::to_string(&link).unwrap()), line(serde_json::to_string(&earth).unwrap()))
}

/// A `mission.mcap` of six poses in three chunks.
pub fn recording() -> Vec<u8> {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.mcap");
    let mut w = vap_record::mcap_file::McapWriter::create(&path).unwrap();
    for i in 0..6 {
        let t = MissionTime(i * 1_000_000);
        let pose = vap_protocol::Pose2 { x_m: i as f64, y_m: 0.0, yaw_rad: 0.0 };
        w.write("/mars/rover/pose_estimate", &vap_record::foxglove::pose_estimate(&pose, t), t, t).unwrap();
        if i % 2 == 1 {
            w.flush().unwrap();
        }
    }
    w.finish().unwrap();
    std::fs::read(path).unwrap()
}

/// A `truth-track.csv` of two rows, one with a fault.
pub fn truth_track() -> String {
    let row = |t: f64, fault| vap_record::truth::TruthRow {
        t_s: t,
        x_m: 1.0,
        y_m: -2.0,
        z_m: 0.3,
        roll_deg: 1.0,
        pitch_deg: -2.0,
        yaw_deg: 90.0,
        slip: 0.02,
        travelled_m: t / 10.0,
        fault,
    };
    let rows = [row(1.0, None), row(2.0, Some(vap_record::truth::FaultKind::BellyContact))];
    let lines: Vec<String> = rows.iter().map(|r| r.to_line()).collect();
    format!("{}\n{}\n", vap_record::truth::HEADER, lines.join("\n"))
}

/// A teleprogram with every task type and a route network of two routes
/// meeting at a branch point.
pub fn teleprogram() -> Teleprogram {
    use vap_protocol::route::{BranchPoint, Route, RouteNetwork};
    let network = RouteNetwork {
        routes: vec![
            Route { id: "best".into(), points_cm: vec![[0, 0], [500, 0], [1000, 300]] },
            Route { id: "other".into(), points_cm: vec![[500, 0], [700, -200], [1000, 300]] },
        ],
        branch_points: vec![BranchPoint {
            id: "b0".into(),
            at_cm: [500, 0],
            routes: vec!["best".into(), "other".into()],
        }],
    };
    let task = |id: &str, action| Task { id: id.into(), action };
    Teleprogram {
        id: "sample-1".into(),
        tasks: vec![
            task("go", TaskAction::MoveTo { waypoints: vec![[1.0, 2.0], [3.5, -4.25]] }),
            task("route", TaskAction::FollowRoute { route: "best".into(), alternatives: vec!["other".into()] }),
            task("rest", TaskAction::Wait { duration_s: 30.0 }),
            task("look", TaskAction::Experiment { name: "spectrometer".into(), duration_s: 120.0 }),
            task("send", TaskAction::Transmit { product: "spectrometer".into(), bytes: 4096 }),
        ],
        network: Some(network),
        map: Some(corridor_map()),
    }
}

/// The corridor map of a 12x9 DEM about a route across it, as the Earth station makes it.
pub fn corridor_map() -> vap_protocol::corridor::CorridorMap {
    let dem = vap_dem::Dem::from_fn(0.0, 0.0, 1.0, 12, 9, |x, y| (x * 0.1 + y * 0.2) as f32).unwrap();
    vap_mapping::corridor::corridor_map(&dem, &[vec![[1.0, 1.0], [10.0, 7.0]]], 2.0, 0.02).expect("a corridor map")
}

/// The teleprogram file form of [`teleprogram`].
pub fn teleprogram_toml() -> String {
    teleprogram().to_toml_string()
}

/// Encoded envelopes: a signed upload (with a reliable header), a telemetry, a
/// task event, a transport acknowledgement and a heartbeat.
pub fn envelopes() -> Vec<(&'static str, Vec<u8>)> {
    use vap_protocol::{Priority, Reliable, RoverState, StreamAck, TaskEventKind};
    let key = vap_protocol::signing::OperatorKey::from_secret_bytes([7; 32]);
    let t = MissionTime(12_345_678);
    let upload = Envelope::new(Node::EarthStation, 4, t, key.upload(teleprogram(), 2))
        .with_reliable(Reliable { stream: Priority::Command, seq: 1 });
    let telemetry = Envelope::new(
        Node::Rover,
        9,
        t,
        Message::Telemetry {
            world_from_rover: vap_protocol::Pose2 { x_m: 1.5, y_m: -2.0, yaw_rad: 0.3 },
            pose_covariance: vap_protocol::PoseCovariance {
                xx_m2: 0.04,
                xy_m2: 0.01,
                yy_m2: 0.09,
                x_yaw_m_rad: 0.0,
                y_yaw_m_rad: 0.001,
                yaw_yaw_rad2: 1e-4,
            },
            current_task: Some("go".into()),
            state: RoverState::Moving,
            odometry_m: 12.5,
        },
    );
    let event = Envelope::new(
        Node::Rover,
        10,
        t,
        Message::TaskEvent {
            program_id: "sample-1".into(),
            task_id: "route".into(),
            task_index: 1,
            event: TaskEventKind::Failed { reason: "blocked".into() },
        },
    )
    .with_reliable(Reliable { stream: Priority::Event, seq: 3 });
    let ack = Envelope::new(
        Node::Rover,
        11,
        t,
        Message::TransportAck {
            streams: vec![StreamAck { stream: Priority::Command, through: 1, beyond: vec![3, 4] }],
        },
    );
    let heartbeat =
        Envelope::new(Node::Rover, 12, t, Message::Heartbeat { node: Node::Rover, started: MissionTime(0) });
    [
        ("upload", upload),
        ("telemetry", telemetry),
        ("task-event", event),
        ("transport-ack", ack),
        ("heartbeat", heartbeat),
    ]
    .into_iter()
    .map(|(name, env)| (name, vap_protocol::encode(&env).expect("a sample envelope encodes")))
    .collect()
}
