use super::*;
use proptest::prelude::*;

fn secs(s: f64) -> MissionTime {
    MissionTime::from_secs_f64(s)
}
fn dur(s: f64) -> MissionDuration {
    MissionDuration::from_secs_f64(s)
}

/// A link with zero light time allowed, the given light time, both directions
/// unlimited and always open.
fn config(light_time_s: f64) -> LinkConfig {
    LinkConfig {
        light_time: LightTimeConfig::Constant { seconds: light_time_s },
        allow_unphysical_light_time: true,
        uplink: DirectionConfig::with_bandwidth(Bandwidth::Unlimited),
        downlink: DirectionConfig::with_bandwidth(Bandwidth::Unlimited),
        orbiter: DirectionConfig::default_orbiter(),
    }
}

fn model(c: &LinkConfig) -> LinkModel<u64> {
    LinkModel::new(c, 7).unwrap()
}

fn frame(direction: Direction, priority: Priority, size_bytes: u64, tag: u64) -> Frame<u64> {
    Frame { direction, priority, size_bytes, payload: tag }
}

fn up(size: u64, tag: u64) -> Frame<u64> {
    frame(Direction::Uplink, Priority::Telemetry, size, tag)
}

/// Drives the model like the bridge does: sleeps to `next_event`, polls, and
/// checks each delivery comes exactly at its delivery time.
fn drain(m: &mut LinkModel<u64>) -> Vec<Delivery<u64>> {
    let mut all = Vec::new();
    let mut guard = 0;
    let mut before = m.stats().at.unwrap_or(MissionTime(i64::MIN));
    while let Some(t) = m.next_event() {
        let got = m.poll(t);
        // `poll` at a time earlier than the latest seen polls at the latest.
        let at = m.stats().at.unwrap();
        assert_eq!(at, t.max(before));
        for d in &got {
            assert!(d.timing.delivered <= at, "delivered early: {d:?} at {at:?}");
            assert!(d.timing.delivered > before || guard == 0, "delivered late: {d:?} at {at:?}");
        }
        before = at;
        all.extend(got);
        guard += 1;
        assert!(guard < 1_000_000, "next_event does not progress");
    }
    all
}

fn tags(ds: &[Delivery<u64>]) -> Vec<u64> {
    ds.iter().map(|d| d.payload).collect()
}

#[test]
fn constant_light_time_delivers_exactly_one_light_time_later() {
    let mut m = model(&config(480.0));
    assert_eq!(m.submit(secs(10.0), up(100, 1)), SubmitOutcome::Queued(FrameId(0)));
    assert_eq!(m.next_event(), Some(secs(490.0)));
    assert!(m.poll(secs(489.999_999)).is_empty());
    let d = m.poll(secs(490.0));
    assert_eq!(d.len(), 1);
    let t = d[0].timing;
    assert_eq!((t.sent, t.tx_start, t.tx_end, t.delivered), (secs(10.0), secs(10.0), secs(10.0), secs(490.0)));
    assert_eq!((t.light_time, t.light_time_at_sent, t.extra_delay), (dur(480.0), dur(480.0), MissionDuration::ZERO));
    assert_eq!(d[0].id, FrameId(0));
    assert!(!d[0].duplicate);
    assert_eq!(m.next_event(), None);
    let s = m.stats();
    assert_eq!(s.uplink.submitted, Tally { messages: 1, bytes: 100 });
    assert_eq!(s.uplink.delivered, Tally { messages: 1, bytes: 100 });
    assert_eq!(s.uplink.in_flight, Tally::default());
    assert_eq!(s.downlink, DirectionStats::default());
    assert_eq!(s.light_time, dur(480.0));
    assert_eq!(s.at, Some(secs(490.0)));
}

#[test]
fn bandwidth_serialisation_adds_size_times_8_over_rate() {
    let mut c = config(600.0);
    c.downlink.bandwidth_bps = Bandwidth::BitsPerSecond(32_000.0);
    let mut m = model(&c);
    // The issue's figure: a 1 MB image at 32 kbit/s takes 250 s.
    m.submit(secs(100.0), frame(Direction::Downlink, Priority::Bulk, 1_000_000, 1));
    // A second frame sent meanwhile waits for the transmitter: 4000 B = 1 s.
    m.submit(secs(150.0), frame(Direction::Downlink, Priority::Bulk, 4_000, 2));
    let d = drain(&mut m);
    assert_eq!(tags(&d), [1, 2]);
    assert_eq!(d[0].timing.tx_end, secs(350.0));
    assert_eq!(d[0].timing.delivered, secs(100.0 + 250.0 + 600.0));
    assert_eq!(d[1].timing.tx_start, secs(350.0));
    assert_eq!(d[1].timing.tx_end, secs(351.0));
    assert_eq!(d[1].timing.delivered, secs(951.0));
    // A transmitter idle again starts at once: 1 byte at 3 bit/s = 2.666667 s, rounded up.
    let mut c = config(0.0);
    c.uplink.bandwidth_bps = Bandwidth::BitsPerSecond(3.0);
    let mut m = model(&c);
    m.submit(secs(1.0), up(1, 0));
    assert_eq!(drain(&mut m)[0].timing.delivered, MissionTime(1_000_000 + 2_666_667));
}

#[test]
fn blackout_holds_frames_and_releases_them_in_order() {
    let mut c = config(300.0);
    c.downlink.bandwidth_bps = Bandwidth::BitsPerSecond(8_000.0); // 1000 B/s
    c.downlink.contact = Some(ContactConfig { windows: vec![(0.0, 10.0), (100.0, 200.0)], period_s: None });
    let mut m = model(&c);
    for (i, t) in [20.0, 30.0, 40.0, 50.0].into_iter().enumerate() {
        m.submit(secs(t), frame(Direction::Downlink, Priority::Telemetry, 1_000, i as u64));
    }
    assert_eq!(m.stats().downlink.queued.messages, 4);
    // Nothing leaves before the window opens at 100 s.
    assert_eq!(m.next_event(), Some(secs(100.0)));
    assert!(m.poll(secs(399.0)).is_empty());
    let d = drain(&mut m);
    assert_eq!(tags(&d), [0, 1, 2, 3]);
    for (i, x) in d.iter().enumerate() {
        assert_eq!(x.timing.tx_start, secs(100.0 + i as f64));
        assert_eq!(x.timing.delivered, secs(401.0 + i as f64));
    }
}

#[test]
fn a_transmission_pauses_at_window_close_and_resumes_in_the_next() {
    let mut c = config(200.0);
    c.uplink.bandwidth_bps = Bandwidth::BitsPerSecond(8.0); // 1 B/s
    c.uplink.contact = Some(ContactConfig { windows: vec![(0.0, 10.0), (20.0, 30.0), (40.0, 50.0)], period_s: None });
    let mut m = model(&c);
    // 25 s of transmission from 2 s: 8 s in the first window, 10 in the second, 7 in the third.
    m.submit(secs(2.0), up(25, 1));
    let d = drain(&mut m);
    assert_eq!((d[0].timing.tx_start, d[0].timing.tx_end), (secs(2.0), secs(47.0)));
    assert_eq!(d[0].timing.delivered, secs(247.0));
    // Sent exactly at a close ([open, close) is half-open): waits for the next window.
    let mut m = model(&c);
    m.submit(secs(10.0), up(1, 2));
    assert_eq!(drain(&mut m)[0].timing.tx_start, secs(20.0));
}

#[test]
fn contact_open_follows_the_windows() {
    let mut c = config(0.0);
    c.downlink.contact = Some(ContactConfig { windows: vec![(10.0, 20.0), (30.0, 40.0)], period_s: Some(100.0) });
    c.uplink.contact = Some(ContactConfig { windows: vec![(10.0, 20.0)], period_s: None });
    let m = model(&c);
    let open = |d, t| m.contact_open(d, secs(t));
    let down: Vec<bool> =
        [0.0, 10.0, 19.999_999, 20.0, 35.0, 40.0, 110.0, 140.0, -70.0].map(|t| open(Direction::Downlink, t)).into();
    assert_eq!(down, [false, true, true, false, true, false, true, false, true]);
    let up: Vec<bool> = [5.0, 10.0, 20.0, 110.0].map(|t| open(Direction::Uplink, t)).into();
    assert_eq!(up, [false, true, false, false]);
    assert!(model(&config(0.0)).contact_open(Direction::Uplink, secs(-1e9)));
}

#[test]
fn the_contact_window_is_the_open_one_or_the_next_and_agrees_with_the_model() {
    let mut c = config(0.0);
    c.downlink.contact = Some(ContactConfig { windows: vec![(10.0, 20.0), (30.0, 40.0)], period_s: Some(100.0) });
    c.uplink.contact = Some(ContactConfig { windows: vec![(10.0, 20.0)], period_s: None });
    let m = model(&c);
    let w = |d: &DirectionConfig, t| contact_window(d, secs(t)).map(|w| (w.open, w.close));
    assert_eq!(w(&c.downlink, 0.0), Some((secs(10.0), Some(secs(20.0)))));
    assert_eq!(w(&c.downlink, 15.0), Some((secs(10.0), Some(secs(20.0)))));
    assert_eq!(w(&c.downlink, 20.0), Some((secs(30.0), Some(secs(40.0)))));
    assert_eq!(w(&c.downlink, 45.0), Some((secs(110.0), Some(secs(120.0)))));
    assert_eq!(w(&c.uplink, 5.0), Some((secs(10.0), Some(secs(20.0)))));
    assert_eq!(w(&c.uplink, 20.0), None, "a window that happens once, closed: none left");
    // No windows: always open, from now, never closing.
    assert_eq!(w(&config(0.0).uplink, 7.0), Some((secs(7.0), None)));
    for t in [0.0, 10.0, 19.999_999, 20.0, 35.0, 40.0, 110.0, 140.0, -70.0] {
        let open = contact_window(&c.downlink, secs(t)).is_some_and(|w| w.is_open(secs(t)));
        assert_eq!(open, m.contact_open(Direction::Downlink, secs(t)), "t = {t}");
    }
}

#[test]
fn periodic_windows_repeat() {
    let mut c = config(0.0);
    c.uplink.bandwidth_bps = Bandwidth::BitsPerSecond(8.0); // 1 B/s
    c.uplink.contact = Some(ContactConfig { windows: vec![(10.0, 20.0)], period_s: Some(100.0) });
    let mut m = model(&c);
    m.submit(secs(25.0), up(1, 0)); // next window: [110, 120)
    m.submit(secs(1_000_015.0), up(5, 1)); // inside [1_000_010, 1_000_020)
    m.submit(secs(-95.0), up(1, 2)); // earlier than the latest time: clamped to 1_000_015
    let d = drain(&mut m);
    assert_eq!(d[0].timing.tx_start, secs(110.0));
    assert_eq!((d[1].timing.tx_start, d[1].timing.tx_end), (secs(1_000_015.0), secs(1_000_020.0)));
    assert_eq!((d[2].timing.sent, d[2].timing.tx_start), (secs(1_000_015.0), secs(1_000_110.0)));
    // 2500 s of transmission at 10 s per period: 250 periods, ending at the close of the 250th window.
    let mut m = model(&c);
    m.submit(secs(10.0), up(2_500, 3));
    assert_eq!(drain(&mut m)[0].timing.tx_end, secs(24_920.0));
    // Negative mission times follow the same pattern.
    let mut m = model(&c);
    m.submit(secs(-150.0), up(1, 4));
    assert_eq!(drain(&mut m)[0].timing.tx_start, secs(-90.0));
}

#[test]
fn commands_go_before_events_before_telemetry_before_bulk_data_fifo_within_a_priority() {
    let mut c = config(0.0);
    c.uplink.bandwidth_bps = Bandwidth::BitsPerSecond(8.0); // 1 B/s
    let mut m = model(&c);
    let f = |p, tag| frame(Direction::Uplink, p, 10, tag);
    m.submit(secs(0.0), f(Priority::Bulk, 0)); // transmits 0..10 s at once
    m.submit(secs(1.0), f(Priority::Bulk, 1));
    m.submit(secs(2.0), f(Priority::Telemetry, 2));
    m.submit(secs(3.0), f(Priority::Bulk, 3));
    m.submit(secs(3.5), f(Priority::Event, 7));
    m.submit(secs(4.0), f(Priority::Command, 4));
    m.submit(secs(5.0), f(Priority::Telemetry, 5));
    m.submit(secs(6.0), f(Priority::Command, 6));
    let d = drain(&mut m);
    assert_eq!(tags(&d), [0, 4, 6, 7, 2, 5, 1, 3]);
    assert_eq!(d[1].priority, Priority::Command);
    assert_eq!(d[3].priority, Priority::Event);
    let starts: Vec<f64> = d.iter().map(|x| x.timing.tx_start.as_secs_f64()).collect();
    assert_eq!(starts, [0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0]);
}

#[test]
fn a_full_queue_counts_its_drops() {
    let mut c = config(0.0);
    c.uplink.bandwidth_bps = Bandwidth::BitsPerSecond(8.0);
    c.uplink.queue_capacity_messages = 3;
    c.uplink.queue_capacity_bytes = 250;
    c.uplink.contact = Some(ContactConfig { windows: vec![(1000.0, 2000.0)], period_s: None });
    let mut m = model(&c);
    let outcomes: Vec<_> = [100, 100, 100, 40, 10, 10, 300]
        .into_iter()
        .enumerate()
        .map(|(i, n)| m.submit(secs(i as f64), up(n, i as u64)).dropped())
        .collect();
    use DropReason::*;
    assert_eq!(outcomes, [None, None, Some(QueueFull), None, Some(QueueFull), Some(QueueFull), Some(TooLarge)]);
    let s = m.stats().uplink;
    assert_eq!(s.submitted, Tally { messages: 7, bytes: 660 });
    assert_eq!(s.queued, Tally { messages: 3, bytes: 240 });
    assert_eq!(s.dropped_queue_full, Tally { messages: 3, bytes: 120 });
    assert_eq!(s.dropped_too_large, Tally { messages: 1, bytes: 300 });
    assert_eq!(s.dropped(), Tally { messages: 4, bytes: 420 });
    // Once the window opens the queue drains and takes frames again.
    assert_eq!(tags(&drain(&mut m)), [0, 1, 3]);
    assert_eq!(m.submit(secs(1500.0), up(250, 9)).dropped(), None);
    assert_eq!(m.stats().uplink.delivered.messages, 3);
}

#[test]
fn piecewise_light_time_schedule() {
    let mut c = config(0.0);
    c.light_time = LightTimeConfig::Schedule {
        interpolation: Interpolation::Linear,
        points: vec![(1000.0, 200.0), (2000.0, 400.0), (3000.0, 300.0)],
    };
    c.allow_unphysical_light_time = false;
    let m = model(&c);
    let at = |t: f64| m.light_time_at(secs(t)).as_secs_f64();
    assert_eq!(at(0.0), 200.0); // before the first point: the first value
    assert_eq!(at(1000.0), 200.0);
    assert_eq!(at(1500.0), 300.0);
    assert_eq!(at(1750.5), 350.1);
    assert_eq!(at(2500.0), 350.0);
    assert_eq!(at(9999.0), 300.0); // after the last point: the last value

    // Delivery applies the light time at the end of transmission.
    c.uplink.bandwidth_bps = Bandwidth::BitsPerSecond(8.0); // 1 B/s
    let mut m = model(&c);
    m.submit(secs(1400.0), up(100, 0)); // ends at 1500 s, where the light time is 300 s
    let d = drain(&mut m);
    assert_eq!(d[0].timing.light_time_at_sent, dur(280.0));
    assert_eq!(d[0].timing.light_time, dur(300.0));
    assert_eq!(d[0].timing.delivered, secs(1800.0));

    // Step: each value holds until the next point.
    c.light_time = LightTimeConfig::Schedule {
        interpolation: Interpolation::Step,
        points: vec![(1000.0, 200.0), (2000.0, 400.0), (3000.0, 300.0)],
    };
    let mut m = model(&c);
    assert_eq!(m.light_time_at(secs(1_999.999_999)), dur(200.0));
    assert_eq!(m.light_time_at(secs(2000.0)), dur(400.0));
    // A falling step between sending and the end of transmission: the frame
    // still takes at least the light time at sending.
    m.submit(secs(2950.0), up(50, 1)); // ends at 3000 s, where the light time falls to 300 s
    let d = drain(&mut m);
    assert_eq!(d[0].timing.light_time, dur(300.0));
    assert_eq!(d[0].timing.delivered, secs(2950.0 + 400.0));
}

fn impaired(loss: f64, dup: f64, reorder: f64) -> LinkConfig {
    let mut c = config(1.0);
    c.downlink.bandwidth_bps = Bandwidth::BitsPerSecond(1e6);
    c.downlink.loss_probability = loss;
    c.downlink.duplicate_probability = dup;
    c.downlink.reorder_probability = reorder;
    c.downlink.reorder_max_delay_s = 2.0;
    c
}

/// Sends 2000 frames one every 10 ms and returns what each submit said and what arrived.
/// What each submit said, what arrived (tag, duplicate, when), the final counters.
type Run = (Vec<Option<DropReason>>, Vec<(u64, bool, MissionTime)>, LinkStats);

fn run(c: &LinkConfig, seed: u64) -> Run {
    let mut m: LinkModel<u64> = LinkModel::new(c, seed).unwrap();
    let mut outcomes = Vec::new();
    let mut got = Vec::new();
    for i in 0..2000u64 {
        let o = m.submit(MissionTime(i as i64 * 10_000), frame(Direction::Downlink, Priority::Telemetry, 100, i));
        outcomes.push(o.dropped());
        // Poll at irregular times: the outcome must not depend on them.
        if i % 7 == (seed % 7) {
            got.extend(m.poll(MissionTime(i as i64 * 10_000)));
        }
    }
    got.extend(drain(&mut m));
    let got = got.into_iter().map(|d| (d.payload, d.duplicate, d.timing.delivered)).collect();
    (outcomes, got, m.stats())
}

#[test]
fn impairments_happen_only_when_configured() {
    let (outcomes, got, s) = run(&impaired(0.0, 0.0, 0.0), 1);
    assert!(outcomes.iter().all(Option::is_none));
    assert_eq!(got.iter().map(|g| g.0).collect::<Vec<_>>(), (0..2000).collect::<Vec<_>>());
    assert!(got.iter().all(|g| !g.1));
    assert_eq!(s.downlink.dropped(), Tally::default());
    assert_eq!((s.downlink.duplicated, s.downlink.reordered), (Tally::default(), Tally::default()));
    // The same run with another seed is identical: no random draw happens.
    assert_eq!(run(&impaired(0.0, 0.0, 0.0), 2).1, got);
}

#[test]
fn impairments_are_seeded_and_deterministic() {
    let c = impaired(0.1, 0.05, 0.2);
    let a = run(&c, 42);
    assert_eq!(run(&c, 42), a, "same seed, same run");
    assert_ne!(run(&c, 43).0, a.0, "another seed, another run");
    let (outcomes, got, s) = a;
    let lost = outcomes.iter().filter(|o| **o == Some(DropReason::Loss)).count();
    assert!((140..=260).contains(&lost), "lost {lost} of 2000 at p = 0.1");
    assert_eq!(s.downlink.dropped_loss.messages, lost as u64);
    let dups = got.iter().filter(|g| g.1).count() as u64;
    assert!((50..=150).contains(&dups), "duplicated {dups} of ~1800 at p = 0.05");
    assert_eq!(s.downlink.duplicated.messages, dups);
    // Lost frames never arrive; every other frame arrives once, plus its copy.
    for (i, o) in outcomes.iter().enumerate() {
        let n = got.iter().filter(|g| g.0 == i as u64 && !g.1).count();
        assert_eq!(n, usize::from(o.is_none()), "frame {i}");
    }
    // Reordering: some frames arrive after frames sent later.
    let order: Vec<u64> = got.iter().filter(|g| !g.1).map(|g| g.0).collect();
    let inversions = order.windows(2).filter(|w| w[0] > w[1]).count();
    assert!(inversions > 100, "{inversions} inversions at p = 0.2");
    assert!(s.downlink.reordered.messages > 250);
    // The uplink drew nothing.
    assert_eq!(s.uplink, DirectionStats::default());
}

#[test]
fn submits_earlier_than_the_latest_time_are_clamped() {
    let mut m = model(&config(100.0));
    m.submit(secs(50.0), up(1, 0));
    m.poll(secs(60.0));
    m.submit(secs(40.0), up(1, 1));
    let d = drain(&mut m);
    assert_eq!(d[1].timing.sent, secs(60.0));
    assert_eq!(d[1].timing.delivered, secs(160.0));
    assert_eq!(m.stats().uplink.late_submits, 1);
    // A late poll is a poll at the latest time.
    assert!(m.poll(secs(0.0)).is_empty());
    assert_eq!(m.stats().at, Some(secs(160.0)));
}

#[test]
fn when_the_windows_run_out_the_direction_stalls() {
    let mut c = config(0.0);
    c.uplink.bandwidth_bps = Bandwidth::BitsPerSecond(8.0);
    c.uplink.contact = Some(ContactConfig { windows: vec![(0.0, 10.0)], period_s: None });
    let mut m = model(&c);
    m.submit(secs(0.0), up(5, 0));
    m.submit(secs(1.0), up(20, 1)); // would need 20 s from 5 s: cannot finish
    m.submit(secs(2.0), up(1, 2));
    assert_eq!(tags(&drain(&mut m)), [0]);
    let s = m.stats().uplink;
    assert!(s.stalled);
    assert_eq!(s.queued, Tally { messages: 2, bytes: 21 });
    assert_eq!(m.next_event(), None);
    // After the last window, frames are still queued (and counted), never sent.
    m.submit(secs(50.0), up(1, 3));
    assert_eq!(m.stats().uplink.queued.messages, 3);
}

#[test]
fn both_directions_are_independent_and_merged_in_delivery_order() {
    let mut c = config(300.0);
    c.uplink.bandwidth_bps = Bandwidth::BitsPerSecond(8.0);
    let mut m = model(&c);
    m.submit(secs(0.0), up(10, 0)); // transmitted 0..10 s, delivered at 310 s
    m.submit(secs(0.0), up(10, 2)); // waits, transmitted 10..20 s, delivered at 320 s
    assert_eq!(m.stats().uplink.queued.messages, 1);
    m.submit(secs(11.0), frame(Direction::Downlink, Priority::Telemetry, 10, 1)); // at 311 s
    // The counters of both directions are as of the latest time.
    assert_eq!(m.stats().uplink.queued.messages, 0);
    assert_eq!(m.stats().uplink.in_flight, Tally { messages: 2, bytes: 20 });
    let d = drain(&mut m);
    assert_eq!(tags(&d), [0, 1, 2]);
    let d = &d[1..];
    assert_eq!(d[0].direction, Direction::Downlink);
    assert_eq!(m.stats().uplink.delivered.messages, 2);
    assert_eq!(m.stats().downlink.delivered.messages, 1);
}

#[test]
fn model_takes_a_scenario_toml_link_table() {
    let c: LinkConfig = toml::from_str(
        r#"
        [light_time]
        kind = "constant"
        seconds = 720.0
        [downlink]
        bandwidth_bps = 32000
        contact = { windows = [[600.0, 1200.0]], period_s = 88775.0 }
        "#,
    )
    .unwrap();
    let mut m: LinkModel = LinkModel::new(&c, 0).unwrap();
    let image = vec![0u8; 100_000];
    m.submit(
        secs(0.0),
        Frame { direction: Direction::Downlink, priority: Priority::Bulk, size_bytes: 100_000, payload: image },
    );
    let d = m.poll(secs(1e6));
    assert_eq!(d.len(), 1);
    assert_eq!(d[0].payload.len(), 100_000);
    assert_eq!(d[0].timing.delivered, secs(600.0 + 25.0 + 720.0));
    // A bad configuration is refused with the field named.
    let mut bad = c.clone();
    bad.uplink.bandwidth_bps = Bandwidth::BitsPerSecond(-1.0);
    let e = LinkModel::<u64>::new(&bad, 0).unwrap_err();
    assert_eq!(e.to_string(), "link.uplink.bandwidth_bps must be > 0 (got -1)");
}

/// A random link: light-time schedule, bandwidth, windows; and random traffic.
/// Submits as (mission time µs, priority index, size, downlink?).
type Traffic = Vec<(u32, u8, u32, bool)>;

fn arb_case() -> impl Strategy<Value = (LinkConfig, Traffic, Vec<u32>)> {
    let light = prop_oneof![
        (0.0..2000.0f64).prop_map(|s| LightTimeConfig::Constant { seconds: s }),
        (prop::collection::vec((1.0..500.0f64, 0.0..2000.0f64), 1..6), any::<bool>()).prop_map(|(pts, step)| {
            let mut t = -100.0;
            let points = pts
                .into_iter()
                .map(|(dt, lt)| {
                    t += dt;
                    (t, lt)
                })
                .collect();
            let interpolation = if step { Interpolation::Step } else { Interpolation::Linear };
            LightTimeConfig::Schedule { interpolation, points }
        }),
    ];
    let bandwidth = prop_oneof![Just(Bandwidth::Unlimited), (1.0..1e7f64).prop_map(Bandwidth::BitsPerSecond),];
    let contact = prop_oneof![
        Just(None),
        (prop::collection::vec((0.0..50.0f64, 0.5..50.0f64), 1..5), any::<bool>()).prop_map(|(ws, periodic)| {
            let mut t = 0.0;
            let windows: Vec<(f64, f64)> = ws
                .into_iter()
                .map(|(gap, len)| {
                    let w = (t + gap, t + gap + len);
                    t = w.1;
                    w
                })
                .collect();
            Some(ContactConfig { windows, period_s: periodic.then_some(t + 10.0) })
        }),
    ];
    let traffic =
        prop::collection::vec((0u32..20_000_000, 0u8..Priority::ALL.len() as u8, 0u32..200_000, any::<bool>()), 1..60);
    let polls = prop::collection::vec(0u32..30_000_000, 0..20);
    (light, bandwidth.clone(), bandwidth, contact.clone(), contact, traffic, polls).prop_map(
        |(light_time, bu, bd, cu, cd, traffic, polls)| {
            let mut c = config(0.0);
            c.light_time = light_time;
            c.uplink.bandwidth_bps = bu;
            c.downlink.bandwidth_bps = bd;
            c.uplink.contact = cu;
            c.downlink.contact = cd;
            (c, traffic, polls)
        },
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(500))]

    /// Delivery is never before the light time after sending, nor before the
    /// transmission (size x 8 / rate of open time) has ended; poll timing does
    /// not change anything; frames of one priority and direction keep their
    /// order; every frame arrives when the windows never run out.
    #[test]
    fn delivery_never_before_light_time((c, traffic, polls) in arb_case()) {
        let send = |polls: &[u32]| {
            let mut m: LinkModel<u64> = LinkModel::new(&c, 3).unwrap();
            let mut traffic = traffic.clone();
            traffic.sort_by_key(|t| t.0);
            let mut polls = polls.to_vec();
            polls.sort();
            let mut polls = polls.into_iter().peekable();
            let mut got = Vec::new();
            for (i, &(t_us, p, size, down)) in traffic.iter().enumerate() {
                while let Some(&pt) = polls.peek() && pt <= t_us {
                    got.extend(m.poll(MissionTime(pt as i64)));
                    polls.next();
                }
                let dir = if down { Direction::Downlink } else { Direction::Uplink };
                let o = m.submit(MissionTime(t_us as i64), frame(dir, Priority::ALL[p as usize], size as u64, i as u64));
                assert_eq!(o, SubmitOutcome::Queued(FrameId(i as u64)));
            }
            got.extend(drain(&mut m));
            (got, m.stats())
        };
        let (got, stats) = send(&[]);
        prop_assert_eq!(&send(&polls).0, &got, "poll timing changed the deliveries");
        // Nothing is lost: what did not arrive waits, in a direction that stalled.
        let waiting = stats.uplink.queued.messages + stats.downlink.queued.messages;
        prop_assert_eq!(got.len() as u64 + waiting, traffic.len() as u64);
        for dir in Direction::ALL {
            let s = stats.direction(dir);
            prop_assert_eq!(s.stalled, s.queued.messages > 0);
            prop_assert_eq!(s.in_flight, Tally::default());
        }
        let m: LinkModel<u64> = LinkModel::new(&c, 3).unwrap();
        for d in &got {
            let t = d.timing;
            let lt_sent = m.light_time_at(t.sent);
            prop_assert!(t.delivered >= t.sent + lt_sent, "before the light time: {:?}", d);
            prop_assert_eq!(lt_sent, t.light_time_at_sent);
            prop_assert_eq!(m.light_time_at(t.tx_end), t.light_time);
            prop_assert!(t.delivered >= t.tx_end + t.light_time);
            prop_assert!(t.sent <= t.tx_start && t.tx_start <= t.tx_end);
            let bw = c.direction(d.direction).bandwidth_bps;
            if let Bandwidth::BitsPerSecond(bps) = bw {
                let tx = d.size_bytes as f64 * 8.0 / bps;
                prop_assert!((t.tx_end - t.tx_start).as_secs_f64() >= tx - 1e-6, "serialised too fast: {:?}", d);
                if c.direction(d.direction).contact.is_none() {
                    prop_assert!(((t.tx_end - t.tx_start).as_secs_f64() - tx).abs() <= 1e-6 + 1e-9 * tx);
                }
            } else {
                prop_assert_eq!(t.tx_start, t.tx_end);
            }
        }
        // Delivery order is time order.
        prop_assert!(got.windows(2).all(|w| w[0].timing.delivered <= w[1].timing.delivered));
        // One transmitter per direction: transmissions never overlap.
        for dir in Direction::ALL {
            let mut tx: Vec<_> = got.iter().filter(|d| d.direction == dir).map(|d| (d.timing.tx_start, d.timing.tx_end, d.size_bytes)).collect();
            tx.sort();
            prop_assert!(tx.windows(2).all(|w| w[0].1 <= w[1].0), "overlapping transmissions: {:?}", tx);
            // FIFO within a priority: transmission order is submit order.
            for p in Priority::ALL {
                let ids: Vec<_> = {
                    let mut v: Vec<_> = got.iter().filter(|d| d.direction == dir && d.priority == p).map(|d| (d.timing.tx_start, d.timing.tx_end, d.id)).collect();
                    v.sort();
                    v.into_iter().map(|x| x.2).collect()
                };
                prop_assert!(ids.windows(2).all(|w| w[0] < w[1]), "FIFO broken: {:?}", ids);
            }
        }
    }
}

#[test]
fn an_upload_alone_arrives_after_its_transmission_in_the_windows_and_the_light_time() {
    // 2000 bit/s, windows [0, 10) and [20, 30) s, light time 100 s; 4000 bytes
    // = 32000 bits = 16 s of transmission: 10 s in the first window (from 0), the
    // last 6 s from 20 s, so the last bit leaves at 26 s and arrives at 126 s.
    let mut c = config(100.0);
    c.uplink = DirectionConfig::with_bandwidth(Bandwidth::BitsPerSecond(2000.0));
    c.uplink.contact = Some(ContactConfig { windows: vec![(0.0, 10.0), (20.0, 30.0)], period_s: None });
    c.uplink.loss_probability = 1.0; // impairments are ignored
    let at = delivery_if_alone(&c, Direction::Uplink, Priority::Command, secs(0.0), 4000).unwrap();
    assert_eq!(at, Some(secs(126.0)));
    // After the last window closes it never leaves.
    assert_eq!(delivery_if_alone(&c, Direction::Uplink, Priority::Command, secs(35.0), 10).unwrap(), None);
    // Larger than the queue could ever hold.
    let too_big = c.uplink.queue_capacity_bytes + 1;
    assert_eq!(delivery_if_alone(&c, Direction::Uplink, Priority::Command, secs(0.0), too_big).unwrap(), None);
}
