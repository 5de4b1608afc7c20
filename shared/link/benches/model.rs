//! Link model throughput, without zenoh.
//!
//! Compares against: the model must handle well over 100,000 small frames per
//! second, so that the zenoh bridge (issue 2) can forward >= 20,000 messages/s
//! with the model taking a small share of each message's budget.
//!
//! `cargo bench -p vap-link --bench model`

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use vap_clock::MissionTime;
use vap_config::link::{Bandwidth, ContactConfig, DirectionConfig, LightTimeConfig, LinkConfig};
use vap_link::model::{Direction, Frame, LinkModel, Priority};

const N: u64 = 10_000;
const SIZE: u64 = 100;

fn link(light_time_s: f64, bandwidth: Bandwidth) -> LinkConfig {
    LinkConfig {
        light_time: LightTimeConfig::Constant { seconds: light_time_s },
        allow_unphysical_light_time: true,
        uplink: DirectionConfig::with_bandwidth(bandwidth),
        downlink: DirectionConfig::with_bandwidth(bandwidth),
        orbiter: DirectionConfig::default_orbiter(),
    }
}

fn frame(i: u64) -> Frame<u64> {
    let direction = if i.is_multiple_of(2) { Direction::Uplink } else { Direction::Downlink };
    Frame {
        direction,
        priority: Priority::ALL[(i % Priority::ALL.len() as u64) as usize],
        size_bytes: SIZE,
        payload: i,
    }
}

/// Drains the model the way the bridge does: to `next_event`, poll, repeat.
fn drain(m: &mut LinkModel<u64>) -> u64 {
    let mut n = 0;
    let mut out = Vec::new();
    while let Some(t) = m.next_event() {
        out.clear();
        m.poll_into(t, &mut out);
        n += out.len() as u64;
    }
    n
}

fn bench(c: &mut Criterion) {
    println!(
        "link model: {N} frames of {SIZE} B per iteration; target > 100,000 frames/s \
         (the bridge must forward >= 20,000 messages/s)"
    );
    let mut g = c.benchmark_group("link_model");
    g.throughput(Throughput::Elements(N));

    // The bridge's hot path with zero delay and no bandwidth limit: each frame
    // is submitted and delivered at once.
    let zero = link(0.0, Bandwidth::Unlimited);
    g.bench_function("zero_delay_submit_then_poll", |b| {
        b.iter(|| {
            let mut m: LinkModel<u64> = LinkModel::new(&zero, 1).unwrap();
            let mut out = Vec::new();
            let mut n = 0;
            for i in 0..N {
                let t = MissionTime(i as i64 * 50);
                m.submit(t, frame(i));
                out.clear();
                m.poll_into(t, &mut out);
                n += out.len();
            }
            assert_eq!(n as u64, N);
            black_box(n)
        })
    });

    // A 10-minute light time at 10 Mbit/s: frames pile up in flight (a
    // 10,000-entry delivery heap), then are drained event by event.
    let far = link(600.0, Bandwidth::BitsPerSecond(1e7));
    g.bench_function("light_time_in_flight_then_drain", |b| {
        b.iter(|| {
            let mut m: LinkModel<u64> = LinkModel::new(&far, 1).unwrap();
            for i in 0..N {
                m.submit(MissionTime(i as i64 * 100), frame(i));
            }
            assert_eq!(drain(&mut m), N);
        })
    });

    // A blackout: all frames wait in the priority queues (mixed priorities),
    // then leave at 1 Mbit/s when the window opens.
    let mut dark = link(600.0, Bandwidth::BitsPerSecond(1e6));
    for d in [&mut dark.uplink, &mut dark.downlink] {
        d.contact = Some(ContactConfig { windows: vec![(1000.0, 1e9)], period_s: None });
    }
    g.bench_function("blackout_queue_then_release", |b| {
        b.iter(|| {
            let mut m: LinkModel<u64> = LinkModel::new(&dark, 1).unwrap();
            for i in 0..N {
                m.submit(MissionTime(i as i64 * 1000), frame(i));
            }
            assert_eq!(drain(&mut m), N);
        })
    });

    // Seeded impairments on: loss, duplication, reordering draws per frame.
    let mut lossy = link(600.0, Bandwidth::BitsPerSecond(1e7));
    for d in [&mut lossy.uplink, &mut lossy.downlink] {
        d.loss_probability = 0.01;
        d.duplicate_probability = 0.01;
        d.reorder_probability = 0.05;
    }
    g.bench_function("impairments_in_flight_then_drain", |b| {
        b.iter(|| {
            let mut m: LinkModel<u64> = LinkModel::new(&lossy, 1).unwrap();
            for i in 0..N {
                m.submit(MissionTime(i as i64 * 100), frame(i));
            }
            black_box(drain(&mut m))
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
