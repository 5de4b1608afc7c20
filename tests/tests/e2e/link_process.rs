//! The link emulator as a real process: malformed payloads on carried keys are
//! counted and logged, and the link keeps forwarding.

use std::time::Duration;

use vap_clock::{ClockConfig, ManualClock, MissionTime, SharedClock};
use vap_config::net::NetConfig;
use vap_config::{Common, LinkProcessConfig, SegmentConfig};
use vap_net::{Inbox, Outbox};
use vap_protocol::keys::{self, Direction};
use vap_protocol::{Message, MessageKind, Node};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_payloads_are_counted_and_the_link_keeps_running() {
    let dir = vap_tests::scratch("malformed");
    // The test's two sessions listen on ports the OS gives; the link connects to them.
    let any = || NetConfig { listen: vec![NetConfig::ANY_LOOPBACK_PORT.into()], connect: vec![] };
    let earth_s = vap_net::open(&any()).await.unwrap();
    let mars_s = vap_net::open(&any()).await.unwrap();
    let link = vap_config::link::LinkConfig {
        allow_unphysical_light_time: true,
        light_time: vap_config::link::LightTimeConfig::Constant { seconds: 0.0 },
        ..Default::default()
    };
    let config = LinkProcessConfig {
        common: Common { clock: ClockConfig::starting_now(1.0, 0.0), seed: 3, run_dir: dir.path().to_path_buf() },
        earth: NetConfig { listen: any().listen, connect: vap_net::listening(&earth_s).await },
        mars: NetConfig { listen: any().listen, connect: vap_net::listening(&mars_s).await },
        link,
        stats_period_s: 0.2,
    };
    let cfg_path = dir.path().join("link.toml");
    std::fs::write(&cfg_path, config.to_toml_string().unwrap()).unwrap();
    let mut child = std::process::Command::new(vap_tests::bin_dir().join("vap-link"))
        .arg("--config")
        .arg(&cfg_path)
        .stdout(std::process::Stdio::null())
        .stderr(std::fs::File::create(dir.path().join("link.log")).unwrap())
        .spawn()
        .unwrap();

    let mut on_mars =
        Inbox::subscribe(&mars_s, keys::UPLINK_ALL, keys::carried_kinds(Direction::Uplink)).await.unwrap();
    let mut stats = Inbox::subscribe(&earth_s, keys::LINK_STATS, &[MessageKind::LinkStats]).await.unwrap();
    assert!(vap_net::wait_for(&earth_s, keys::LINK_STATS, Duration::from_secs(30)).await.unwrap());
    assert!(vap_net::wait_for(&mars_s, keys::LINK_STATS, Duration::from_secs(30)).await.unwrap());

    let key = keys::carried_key(Direction::Uplink, MessageKind::TeleprogramUpload);
    // Garbage, a truncated envelope, and a valid message of a kind the key does not carry.
    let clock: SharedClock = std::sync::Arc::new(ManualClock::new(MissionTime(5)));
    let hb = vap_protocol::Envelope::new(
        Node::EarthStation,
        0,
        MissionTime(5),
        Message::Heartbeat { node: Node::EarthStation, started: MissionTime(0) },
    );
    let hb_bytes = vap_protocol::encode(&hb).unwrap();
    for bad in [vec![0xff, 0x00, 0x13], hb_bytes[..hb_bytes.len() - 2].to_vec(), hb_bytes.clone()] {
        vap_net::put_bytes(&earth_s, &key, MessageKind::TeleprogramUpload, bad).await.unwrap();
    }
    // Then a good heartbeat on its own key: it must still get through.
    let out = Outbox::new(earth_s.clone(), Node::EarthStation, clock);
    out.send(
        &keys::carried_key(Direction::Uplink, MessageKind::Heartbeat),
        Message::Heartbeat { node: Node::EarthStation, started: MissionTime(0) },
    )
    .await
    .unwrap();
    let got = tokio::time::timeout(Duration::from_secs(20), on_mars.recv()).await.expect("forwarded in time").unwrap();
    let (_, env) = got.expect("a valid envelope");
    assert_eq!(env.kind, MessageKind::Heartbeat);
    assert_eq!(env.sender, Node::EarthStation);

    // The statistics count the three malformed payloads.
    let counted = tokio::time::timeout(Duration::from_secs(20), async {
        loop {
            if let Some(Ok((_, env))) = stats.recv().await
                && let Message::LinkStats { malformed, .. } = env.body
                && malformed >= 3
            {
                return malformed;
            }
        }
    })
    .await
    .expect("stats with the malformed count");
    assert_eq!(counted, 3);
    assert!(child.try_wait().unwrap().is_none(), "the link process must keep running");
    // SAFETY: kill(2) on our own child's pid.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let status = child.wait().unwrap();
    assert!(status.success() || status.code().is_none(), "{status}");
    let log = std::fs::read_to_string(dir.path().join("link.log")).unwrap();
    assert!(log.contains("malformed payload"), "the link logs what it refused:\n{log}");
    let records = std::fs::read_to_string(dir.path().join("link-records.jsonl")).unwrap();
    assert_eq!(records.lines().filter(|l| l.contains("\"malformed: ")).count(), 3, "{records}");
}
