//! Benchmark of the link emulator's zenoh bridge: throughput and added latency.
//!
//! The bridge runs in this process (`bridge::run_with_clock`, the code the
//! `vap-link` process runs) between two real zenoh sessions on loopback, one on
//! each network, with zero configured light time and no bandwidth limit (and,
//! for the latency runs, also with a configured 100 ms light time). It compares
//! against the targets of issue 2: at least 20,000 small messages per second
//! forwarded, and less than 5 ms added at the 99th percentile beyond the
//! configured delay.
//!
//! Run: `cargo bench -p vap-link --bench bridge`.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use vap_clock::{ClockConfig, MissionTime, ScaledClock, SharedClock, Stopwatch};
use vap_config::link::{Bandwidth, LightTimeConfig, LinkConfig};
use vap_config::net::NetConfig;
use vap_config::{Common, LinkProcessConfig};
use vap_net::Outbox;
use vap_protocol::keys::{self, Direction};
use vap_protocol::{Message, MessageKind, Node};

struct Rig {
    earth: vap_net::Session,
    mars: vap_net::Session,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    bridge: tokio::task::JoinHandle<anyhow::Result<()>>,
    _dir: tempfile::TempDir,
}

async fn rig(delay_s: f64) -> Rig {
    let dir = tempfile::tempdir().unwrap();
    // The two sessions listen on ports the OS gives; the bridge connects to them.
    let any = || NetConfig { listen: vec![NetConfig::ANY_LOOPBACK_PORT.into()], connect: vec![] };
    let earth = vap_net::open(&any()).await.unwrap();
    let mars = vap_net::open(&any()).await.unwrap();
    let mut link = LinkConfig {
        allow_unphysical_light_time: true,
        light_time: LightTimeConfig::Constant { seconds: delay_s },
        ..LinkConfig::default()
    };
    for d in [&mut link.uplink, &mut link.downlink] {
        d.bandwidth_bps = Bandwidth::Unlimited;
        d.queue_capacity_messages = 10_000_000;
        d.queue_capacity_bytes = 1 << 34;
    }
    let clock_cfg = ClockConfig::starting_now(1.0, 0.0);
    let config = LinkProcessConfig {
        common: Common { clock: clock_cfg, seed: 1, run_dir: dir.path().to_path_buf() },
        earth: NetConfig { listen: any().listen, connect: vap_net::listening(&earth).await },
        mars: NetConfig { listen: any().listen, connect: vap_net::listening(&mars).await },
        link,
        stats_period_s: 0.5,
    };
    let clock: SharedClock = Arc::new(ScaledClock::new(clock_cfg).unwrap());
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let bridge = tokio::spawn(vap_link::bridge::run_with_clock(config, clock, async move {
        let _ = rx.await;
    }));
    assert!(vap_net::wait_for(&earth, keys::LINK_STATS, Duration::from_secs(20)).await.unwrap());
    assert!(vap_net::wait_for(&mars, keys::LINK_STATS, Duration::from_secs(20)).await.unwrap());
    Rig { earth, mars, stop: Some(tx), bridge, _dir: dir }
}

/// Sends `n` heartbeats uplink, `pace` apart (zero: as fast as possible); returns
/// the wall time from the first send to the last arrival, and each message's latency.
async fn run(rig: &Rig, n: usize, pace: Duration) -> (f64, Vec<f64>) {
    let watch = Stopwatch::start();
    let sent_at = Arc::new(Mutex::new(vec![f64::NAN; n]));
    let arrived = Arc::new(Mutex::new(Vec::with_capacity(n)));
    let (done_tx, mut done_rx) = tokio::sync::mpsc::unbounded_channel::<()>();
    let (s2, a2) = (sent_at.clone(), arrived.clone());
    let _sub = rig
        .mars
        .declare_subscriber(keys::carried_key(Direction::Uplink, MessageKind::Heartbeat))
        .callback(move |sample| {
            let t = watch.elapsed_s();
            if let Ok(env) = vap_protocol::decode(&sample.payload().to_bytes()) {
                let sent = s2.lock().unwrap()[env.seq as usize];
                let mut a = a2.lock().unwrap();
                a.push(t - sent);
                if a.len() == n {
                    let _ = done_tx.send(());
                }
            }
        })
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let clock: SharedClock = Arc::new(vap_clock::ManualClock::new(MissionTime(0)));
    let out = Outbox::new(rig.earth.clone(), Node::EarthStation, clock);
    let key = keys::carried_key(Direction::Uplink, MessageKind::Heartbeat);
    let start = watch.elapsed_s();
    for i in 0..n {
        sent_at.lock().unwrap()[i] = watch.elapsed_s();
        out.send(&key, Message::Heartbeat { node: Node::EarthStation, started: MissionTime(0) }).await.unwrap();
        if !pace.is_zero() {
            tokio::time::sleep(pace).await;
        }
    }
    tokio::time::timeout(Duration::from_secs(120), done_rx.recv()).await.expect("all messages forwarded");
    let elapsed = watch.elapsed_s() - start;
    let lat = arrived.lock().unwrap().clone();
    (elapsed, lat)
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() as f64 - 1.0) * p).round() as usize]
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    if std::env::args().any(|a| a == "--list") {
        return; // `cargo test --benches` lists benchmarks; there is nothing to list here.
    }
    println!("vap-link bridge benchmark (in-process bridge, two zenoh sessions on loopback, 2-core machine)");
    println!("targets (issue 2): >= 20000 small msg/s forwarded; < 5 ms added at p99 beyond the configured delay");

    let rig0 = rig(0.0).await;
    let n = 50_000;
    let (elapsed, _) = run(&rig0, n, Duration::ZERO).await;
    let rate = n as f64 / elapsed;
    println!(
        "throughput: {n} heartbeats ({} bytes each) in {elapsed:.3} s = {rate:.0} msg/s  [target >= 20000: {}]",
        vap_protocol::encode(&vap_protocol::Envelope::new(
            Node::EarthStation,
            0,
            MissionTime(0),
            Message::Heartbeat { node: Node::EarthStation, started: MissionTime(0) }
        ))
        .unwrap()
        .len(),
        if rate >= 20_000.0 { "met" } else { "NOT met" }
    );

    for (rig, delay) in [(rig0, 0.0), (rig(0.1).await, 0.1)] {
        let (_, mut lat) = run(&rig, 2000, Duration::from_micros(500)).await;
        let added: Vec<f64> = lat.iter_mut().map(|l| (*l - delay) * 1e3).collect();
        let mut a = added.clone();
        let (p50, p99, max) = (percentile(&mut a, 0.5), percentile(&mut a, 0.99), percentile(&mut a, 1.0));
        println!(
            "latency at 2000 msg/s, configured delay {:.0} ms: added p50 {p50:.3} ms, p99 {p99:.3} ms, max {max:.3} ms  [target p99 < 5 ms: {}]",
            delay * 1e3,
            if p99 < 5.0 { "met" } else { "NOT met" }
        );
        let mut rig = rig;
        if let Some(s) = rig.stop.take() {
            let _ = s.send(());
        }
        let _ = (&mut rig.bridge).await;
    }
}
