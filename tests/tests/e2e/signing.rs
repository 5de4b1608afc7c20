//! The rover as a real process, with the test standing in for the link on the
//! Mars network: uploads injected straight onto it that are forged (another
//! key), altered (a signed program changed on the way) or replayed (the same
//! signed upload twice) are refused, reported home as rejections naming the
//! reason, and never executed; the operator's signed upload runs.

use std::time::Duration;

use vap_clock::{ClockConfig, ScaledClock, SharedClock};
use vap_config::net::NetConfig;
use vap_config::{Common, RoverConfig, Scenario, SegmentConfig};
use vap_net::{Inbox, Outbox};
use vap_protocol::keys::{self, Direction};
use vap_protocol::signing::OperatorKey;
use vap_protocol::{AckOutcome, Message, MessageKind, Node, Task, TaskAction, TaskEventKind, Teleprogram};

fn program(id: &str, duration_s: f64) -> Teleprogram {
    Teleprogram {
        id: id.into(),
        tasks: vec![Task { id: "w".into(), action: TaskAction::Wait { duration_s } }],
        network: None,
        map: None,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn forged_altered_and_replayed_uploads_are_refused_home_and_never_executed() {
    let dir = vap_tests::scratch("signing");
    let any = || NetConfig { listen: vec![NetConfig::ANY_LOOPBACK_PORT.into()], connect: vec![] };
    let mars = vap_net::open(&any()).await.unwrap();
    let operator = OperatorKey::from_secret_bytes([1; 32]);
    let forger = OperatorKey::from_secret_bytes([2; 32]);
    let clock_cfg = ClockConfig::starting_now(1.0, 0.0);
    let clock: SharedClock = std::sync::Arc::new(ScaledClock::new(clock_cfg).unwrap());
    let config = RoverConfig {
        common: Common { clock: clock_cfg, seed: 4, run_dir: dir.path().to_path_buf() },
        net: NetConfig { listen: any().listen, connect: vap_net::listening(&mars).await },
        // Its programs only wait: no mast to look with.
        rover: vap_config::scenario::RoverSection { perceive_every_m: 0.0, ..Scenario::default_scenario().rover },
        operator_public_key: operator.public().to_hex(),
        mast_cameras: None,
    };
    let cfg_path = dir.path().join("rover.toml");
    std::fs::write(&cfg_path, config.to_toml_string().unwrap()).unwrap();
    let mut child = std::process::Command::new(vap_tests::bin_dir().join("rover"))
        .arg("--config")
        .arg(&cfg_path)
        .stdout(std::process::Stdio::null())
        .stderr(std::fs::File::create(dir.path().join("rover.log")).unwrap())
        .spawn()
        .unwrap();

    let mut down = Inbox::subscribe(&mars, keys::DOWNLINK_ALL, keys::carried_kinds(Direction::Downlink)).await.unwrap();
    // The test is the link: statistics until the rover is up (its first telemetry).
    let stats = super::play_link(&mars, clock.clone(), 600);
    let mut acks: Vec<(String, u64, AckOutcome)> = Vec::new();
    let mut events: Vec<(String, TaskEventKind)> = Vec::new();
    let mut next = async |what: &str| {
        let got = tokio::time::timeout(Duration::from_secs(30), down.recv()).await;
        let env = got.unwrap_or_else(|_| panic!("no {what} within 30 s")).expect("session open").expect("decodes");
        env.1.body
    };
    loop {
        if let Message::Telemetry { .. } = next("telemetry").await {
            break;
        }
    }

    let up = Outbox::new(mars.clone(), Node::EarthStation, clock.clone());
    let key = keys::carried_key(Direction::Uplink, MessageKind::TeleprogramUpload);
    let good = program("good", 1.0);
    let signed = operator.upload(good.clone(), 1);
    let Message::TeleprogramUpload { signature, .. } = &signed else { unreachable!() };
    let injected = [
        // Another key's signature.
        forger.upload(program("forged", 1.0), 1),
        // The operator's signature of `good`, on a program altered on the way.
        Message::TeleprogramUpload { program: program("good-altered", 1.0), sequence: 1, signature: signature.clone() },
        Message::TeleprogramUpload { program: program("good", 50.0), sequence: 1, signature: signature.clone() },
        // The operator's signature, its sequence number altered.
        Message::TeleprogramUpload { program: good.clone(), sequence: 9, signature: signature.clone() },
        // No signature at all.
        Message::TeleprogramUpload { program: program("unsigned", 1.0), sequence: 1, signature: vec![] },
        // The real upload, then the same bytes again, then an older sequence number validly signed.
        signed.clone(),
        signed.clone(),
        operator.upload(program("old", 1.0), 0),
    ];
    let count = injected.len();
    for m in injected {
        up.send(&key, m).await.unwrap();
        // Each answered before the next, so the order of the acknowledgements is the order sent.
        loop {
            match next("an acknowledgement").await {
                Message::TeleprogramAck { program_id, sequence, outcome } => {
                    acks.push((program_id, sequence, outcome));
                    break;
                }
                Message::TaskEvent { program_id, event, .. } => events.push((program_id, event)),
                _ => {}
            }
        }
    }
    assert_eq!(acks.len(), count);
    let reasons: Vec<String> = acks
        .iter()
        .map(|(id, seq, o)| match o {
            AckOutcome::Accepted => format!("{id}@{seq}: accepted"),
            AckOutcome::Rejected { reason, .. } => format!("{id}@{seq}: {reason}"),
        })
        .collect();
    let expected = [
        "forged@1: signature refused",
        "good-altered@1: signature refused",
        "good@1: signature refused",
        "good@9: signature refused",
        "unsigned@1: signature refused: 0 bytes",
        "good@1: accepted",
        "good@1: replay refused: sequence number 1 is not greater than 1",
        "old@0: replay refused: sequence number 0 is not greater than 1",
    ];
    for (got, want) in reasons.iter().zip(expected) {
        assert!(got.starts_with(want), "got {got:?}, expected {want:?}\nall: {reasons:#?}");
    }
    // The good program runs to its end; nothing refused ever started.
    while !events.iter().any(|(_, e)| matches!(e, TaskEventKind::ProgramCompleted { .. })) {
        if let Message::TaskEvent { program_id, event, .. } = next("the good program's completion").await {
            events.push((program_id, event));
        }
    }
    assert!(events.iter().all(|(id, _)| id == "good"), "{events:?}");
    assert_eq!(events.iter().filter(|(_, e)| *e == TaskEventKind::Started).count(), 1, "{events:?}");
    assert!(events.contains(&("good".into(), TaskEventKind::ProgramCompleted { completed: 1, failed: 0 })));

    // Through the reliable transport: a copy of an upload (the same transport number,
    // a retransmission) is dropped before the gate and acknowledged again, not
    // refused as a replay nor run twice; the same signed upload as a new message
    // (a new transport number) is a replay, refused.
    let again = operator.upload(program("again", 1.0), 2);
    let numbered = |seq| vap_protocol::Reliable { stream: vap_protocol::Priority::Command, seq };
    // What the rover answered to each: its acknowledgements of the program, up to the
    // transport's acknowledgement of that arrival (it answers every arrival, once stored).
    let mut answers: Vec<Vec<String>> = Vec::new();
    for (n, what) in [(1, "the upload"), (1, "its copy"), (2, "the replay")] {
        up.send_reliable(&key, again.clone(), numbered(n)).await.unwrap();
        let mut said = Vec::new();
        loop {
            match next(what).await {
                Message::TeleprogramAck { program_id, sequence, outcome } => {
                    said.push(format!("{program_id}@{sequence}: {outcome:?}"));
                }
                Message::TransportAck { streams } => {
                    let through =
                        streams.iter().find(|a| a.stream == vap_protocol::Priority::Command).map(|a| a.through);
                    assert_eq!(through, Some(n), "{what}");
                    break;
                }
                _ => {}
            }
        }
        answers.push(said);
    }
    assert_eq!(answers[0], ["again@2: Accepted"], "{answers:?}");
    assert!(answers[1].is_empty(), "the copy is acknowledged, not run again nor refused: {answers:?}");
    assert!(
        matches!(answers[2].as_slice(), [a] if a.starts_with("again@2: Rejected") && a.contains("replay refused")),
        "{answers:?}"
    );

    stats.abort();
    // SAFETY: kill(2) on our own child's pid.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let status = child.wait().unwrap();
    assert!(status.success() || status.code().is_none(), "{status}");
    let log = std::fs::read_to_string(dir.path().join("rover.log")).unwrap();
    assert!(log.contains("signature refused") && log.contains("replay refused"), "the rover logs its refusals:\n{log}");
}
