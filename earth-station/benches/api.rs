//! The operator API under 50 concurrent viewers, on loopback (issue 14's targets:
//! `GET /api/v1/mission` p99 <= 2 ms; the event stream's added latency p99 <= 5 ms).
//!
//! `cargo bench -p earth-station --bench api [-- VIEWERS SECONDS]` (default 50 viewers, 10 s).
//!
//! The API is served by `earth_station::api::serve` over a real store (SQLite in a
//! temporary folder, holding 5000 records first, as after a long pass) on the
//! tokio runtime the station uses (two workers). Each viewer holds one live
//! event stream (`GET /api/v1/events`) and polls `GET /api/v1/mission` every
//! 100 ms (ten times the console's rate) on its own keep-alive connection; the
//! "station" stores 20 records a second through `Hub::received` (telemetry and
//! link statistics alternately), as its loop does. Measured with the wall clock
//! (`vap_clock::Stopwatch`):
//! - the mission call: from sending the request to the whole body;
//! - the stream's added latency: from the `Hub::received` call (the record
//!   arriving at the station, before it is stored) to its event reaching each
//!   viewer, for every record and viewer;
//! - and, to tell the store's share of that from the stream's, the
//!   `Hub::received` call itself (stored on a blocking thread, serialised once).
//!
//! Bounded: a fixed duration, then every task stops.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use http_body_util::{BodyExt as _, Empty};
use hyper::body::Bytes;
use hyper_util::rt::TokioIo;
use vap_clock::{ManualClock, MissionTime, SharedClock, Stopwatch};
use vap_protocol::{DirectionStats, Envelope, Message, Node, Pose2, RoverState};

use earth_station::api::{self, ApiState, Hub, Tokens, UploadOrder};
use earth_station::store::{FILE_NAME, Store};

const TOKEN: &str = "benchviewertokenbenchviewertokenbench";

fn telemetry(i: u64) -> Message {
    Message::Telemetry {
        world_from_rover: Pose2 { x_m: i as f64 * 0.01, y_m: 0.5, yaw_rad: 0.1 },
        pose_covariance: vap_protocol::PoseCovariance::default(),
        current_task: Some("near-drive".into()),
        state: RoverState::Moving,
        odometry_m: i as f64 * 0.01,
    }
}

fn stats() -> Message {
    let d = DirectionStats { queue_depth: 2, queue_bytes: 400, messages_delivered: 10, ..Default::default() };
    Message::LinkStats { uplink: d, downlink: d, orbiter: d, light_time_s: 300.0, contact: (true, true), malformed: 0 }
}

fn record(i: u64) -> Envelope {
    let body = if i.is_multiple_of(2) { telemetry(i) } else { stats() };
    let node = if i.is_multiple_of(2) { Node::Rover } else { Node::Link };
    Envelope::new(node, i, MissionTime::from_secs_f64(i as f64), body)
}

type Sender = hyper::client::conn::http1::SendRequest<Empty<Bytes>>;

async fn connect(addr: &str) -> Sender {
    let stream = tokio::net::TcpStream::connect(addr).await.expect("the API listens");
    stream.set_nodelay(true).unwrap();
    let (sender, conn) = hyper::client::conn::http1::handshake(TokioIo::new(stream)).await.expect("HTTP/1.1");
    tokio::spawn(conn);
    sender
}

fn get(addr: &str, path: &str) -> hyper::Request<Empty<Bytes>> {
    hyper::Request::get(path)
        .header("host", addr)
        .header("authorization", format!("Bearer {TOKEN}"))
        .body(Empty::new())
        .unwrap()
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn report(what: &str, mut v: Vec<f64>, target_ms: Option<f64>) -> bool {
    v.sort_by(f64::total_cmp);
    let p99 = percentile(&v, 0.99);
    let met = target_ms.is_none_or(|t| p99 <= t);
    let target = match target_ms {
        Some(t) => format!(" (target p99 <= {t} ms: {})", if met { "met" } else { "NOT met" }),
        None => String::new(),
    };
    println!(
        "{what}: {} samples, median {:.3} ms, p90 {:.3} ms, p99 {:.3} ms, max {:.3} ms{target}",
        v.len(),
        percentile(&v, 0.5),
        percentile(&v, 0.9),
        p99,
        v.last().copied().unwrap_or(f64::NAN),
    );
    met
}

fn main() {
    // `cargo bench` passes `--bench`; the rest are ours.
    let args: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with("--")).collect();
    let viewers: usize = args.first().and_then(|a| a.parse().ok()).unwrap_or(50);
    let seconds: f64 = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(10.0);
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    rt.block_on(bench(viewers, seconds));
}

async fn bench(viewers: usize, seconds: f64) {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(&dir.path().join(FILE_NAME)).unwrap();
    let clock: SharedClock = Arc::new(ManualClock::new(MissionTime::from_secs_f64(1000.0)));
    let (tx, _rx) = tokio::sync::mpsc::channel::<UploadOrder>(1);
    let hub = Arc::new(Hub::new(store, clock, dir.path(), tx).unwrap());
    for i in 0..5000 {
        hub.received(&record(i), MissionTime::from_secs_f64(i as f64 + 300.0)).await.unwrap();
    }
    let url = api::serve(ApiState { hub: hub.clone(), tokens: Tokens::new(&"o".repeat(40), TOKEN) }).await.unwrap();
    let addr = url.strip_prefix("http://").unwrap().to_string();
    let watch = Arc::new(Stopwatch::start());
    // When each record was handed to the station (by its sequence number), seconds on `watch`.
    let published: Arc<Mutex<std::collections::BTreeMap<u64, f64>>> = Arc::default();
    let stream_lat: Arc<Mutex<Vec<f64>>> = Arc::default();
    let mission_lat: Arc<Mutex<Vec<f64>>> = Arc::default();
    let end_s = seconds;
    println!(
        "{viewers} viewers for {seconds} s on {url}: each an event stream and GET /api/v1/mission every 100 ms; 20 records/s stored"
    );

    let mut tasks = Vec::new();
    for v in 0..viewers {
        // The event stream.
        let (a, w, published, lat) = (addr.clone(), watch.clone(), published.clone(), stream_lat.clone());
        tasks.push(tokio::spawn(async move {
            let (addr, watch) = (a, w);
            let mut s = connect(&addr).await;
            let res = s.send_request(get(&addr, "/api/v1/events")).await.unwrap();
            assert_eq!(res.status(), 200);
            let mut body = res.into_body();
            let mut buf = String::new();
            while watch.elapsed_s() < end_s + 1.0 {
                let Ok(Some(Ok(frame))) = tokio::time::timeout(Duration::from_millis(500), body.frame()).await else {
                    continue;
                };
                let Ok(data) = frame.into_data() else { continue };
                let now = watch.elapsed_s();
                buf.push_str(&String::from_utf8_lossy(&data));
                while let Some(cut) = buf.find("\n\n") {
                    let event: String = buf.drain(..cut + 2).collect();
                    // The station's records carry their sender's sequence number: the key of `published`.
                    let seq = event
                        .lines()
                        .find_map(|l| l.strip_prefix("data: "))
                        .and_then(|d| serde_json::from_str::<serde_json::Value>(d).ok())
                        .and_then(|r| r["seq"].as_u64());
                    if let Some(t) = seq.and_then(|n| published.lock().unwrap().get(&n).copied()) {
                        lat.lock().unwrap().push((now - t) * 1e3);
                    }
                }
            }
        }));
        // The polling.
        let (a, w, lat) = (addr.clone(), watch.clone(), mission_lat.clone());
        tasks.push(tokio::spawn(async move {
            let (addr, watch) = (a, w);
            let mut s = connect(&addr).await;
            // Spread the viewers over the period.
            tokio::time::sleep(Duration::from_millis((v as u64 * 100) / viewers as u64)).await;
            let mut tick = tokio::time::interval(Duration::from_millis(100));
            while watch.elapsed_s() < end_s {
                tick.tick().await;
                let t0 = watch.elapsed_s();
                let res = s.send_request(get(&addr, "/api/v1/mission")).await.unwrap();
                assert_eq!(res.status(), 200);
                let body = res.into_body().collect().await.unwrap().to_bytes();
                assert!(body.starts_with(b"{\"now_s\""), "{}", String::from_utf8_lossy(&body));
                lat.lock().unwrap().push((watch.elapsed_s() - t0) * 1e3);
            }
        }));
    }
    // The station: 20 records a second.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let mut tick = tokio::time::interval(Duration::from_millis(50));
    let mut i = 5000;
    let mut store_lat = Vec::new();
    while watch.elapsed_s() < end_s {
        tick.tick().await;
        let t0 = watch.elapsed_s();
        published.lock().unwrap().insert(i, t0);
        hub.received(&record(i), MissionTime::from_secs_f64(i as f64 + 300.0)).await.unwrap();
        store_lat.push((watch.elapsed_s() - t0) * 1e3);
        i += 1;
    }
    for t in tasks {
        t.await.unwrap();
    }
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!("load average at the end: {}", load.split_whitespace().take(3).collect::<Vec<_>>().join(" "));
    let a = report("GET /api/v1/mission", std::mem::take(&mut *mission_lat.lock().unwrap()), Some(2.0));
    let b = report("event stream, added latency", std::mem::take(&mut *stream_lat.lock().unwrap()), Some(5.0));
    // No target of its own: the part of the stream's latency spent storing.
    report("storing a record (Hub::received, before the viewers have it)", store_lat, None);
    if !(a && b) {
        println!("a target was not met (figures above)");
    }
}
