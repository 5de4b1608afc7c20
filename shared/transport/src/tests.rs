//! The spec's cases computed by hand, and a lossy channel simulated by a property test.

use proptest::prelude::*;

use super::*;

fn s(t: f64) -> MissionTime {
    MissionTime::from_secs_f64(t)
}

fn cfg() -> TransportConfig {
    TransportConfig { margin_s: 10.0, max_doublings: 2, window: 4 }
}

fn ack(stream: Priority, through: u64, beyond: &[u64]) -> StreamAck {
    StreamAck { stream, through, beyond: beyond.to_vec() }
}

#[test]
fn the_timeout_is_a_round_trip_plus_the_margin_doubled_up_to_the_limit() {
    let mut e: Endpoint<&str> = Endpoint::new(cfg());
    assert_eq!(e.timeout(0, 0), MissionDuration::from_secs(10), "no light time known yet: the margin alone");
    e.set_light_time(100.0);
    // 2 * 100 + 10 = 210 s, then 420, 840, and 840 from then on (two doublings).
    let t: Vec<i64> = (0..5).map(|k| e.timeout(k, 0).as_micros() / 1_000_000).collect();
    assert_eq!(t, [210, 420, 840, 840, 840]);
    e.set_light_time(f64::NAN);
    e.set_light_time(-1.0);
    assert_eq!(e.timeout(0, 0), MissionDuration::from_secs(210), "a nonsense light time is ignored");
    // At 2000 bit/s, 500 bytes take 2 s to leave: 212 s, then 424 s.
    e.set_rate_bps(Some(2000.0));
    assert_eq!(
        (e.timeout(0, 500), e.timeout(1, 500)),
        (MissionDuration::from_secs(212), MissionDuration::from_secs(424))
    );
    e.set_rate_bps(Some(0.0));
    assert_eq!(e.timeout(0, 500), MissionDuration::from_secs(210), "no usable rate: no serialisation time");
}

#[test]
fn a_message_is_numbered_sent_again_when_due_and_forgotten_once_acknowledged() {
    let mut e = Endpoint::new(cfg());
    e.set_light_time(100.0);
    assert_eq!(e.send(s(5.0), Priority::Command, "up-1", 0), Ok(Reliable { stream: Priority::Command, seq: 1 }));
    assert_eq!(e.send(s(6.0), Priority::Command, "up-2", 0).unwrap().seq, 2);
    assert_eq!(e.send(s(6.0), Priority::Event, "ev-1", 0).unwrap().seq, 1, "each stream numbers from 1");
    // First due at 5 + 210 = 215.
    assert_eq!(e.next_deadline(), Some(s(215.0)));
    assert!(e.due(s(214.9)).is_empty());
    let again = e.due(s(215.0));
    assert_eq!(again, vec![(Reliable { stream: Priority::Command, seq: 1 }, "up-1")]);
    // Due again 420 s later; the other two at 216.
    assert_eq!(e.next_deadline(), Some(s(216.0)));
    // At 216 the events stream comes after the commands.
    let again: Vec<_> = e.due(s(216.0)).into_iter().map(|(r, p)| (r.stream, r.seq, p)).collect();
    assert_eq!(again, [(Priority::Command, 2, "up-2"), (Priority::Event, 1, "ev-1")]);
    assert_eq!(e.next_deadline(), Some(s(215.0 + 420.0)));
    // The far end has 1 and 2 of the commands: only the event is left.
    assert_eq!(e.acknowledged(&[ack(Priority::Command, 2, &[])]), 2);
    assert_eq!(e.acknowledged(&[ack(Priority::Command, 2, &[])]), 0, "an old acknowledgement again changes nothing");
    assert_eq!(e.unacknowledged_count(), 1);
    assert_eq!(e.next_deadline(), Some(s(216.0 + 420.0)));
    // Its third sending waits 840 s, and so does every later one.
    assert_eq!(e.due(s(636.0)).len(), 1);
    assert_eq!(e.next_deadline(), Some(s(636.0 + 840.0)));
    assert_eq!(e.due(s(1476.0)).len(), 1);
    assert_eq!(e.next_deadline(), Some(s(1476.0 + 840.0)));
    assert_eq!(e.acknowledged(&[ack(Priority::Event, 0, &[1]), ack(Priority::Bulk, 9, &[])]), 1);
    assert_eq!(e.next_deadline(), None);
    let st = e.stats();
    assert_eq!((st.sent, st.retransmitted, st.acknowledged), (3, 5, 3));
}

#[test]
fn a_full_stream_refuses_more_until_acknowledged() {
    let mut e = Endpoint::new(cfg());
    for i in 1..=4 {
        assert_eq!(e.send(s(0.0), Priority::Bulk, i, 0).unwrap().seq, i);
    }
    assert_eq!(
        e.send(s(0.0), Priority::Bulk, 5, 0),
        Err(TransportError::WindowFull { stream: Priority::Bulk, window: 4 })
    );
    assert!(e.send(s(0.0), Priority::Command, 5, 0).is_ok(), "another stream has its own window");
    e.acknowledged(&[ack(Priority::Bulk, 0, &[3])]);
    assert_eq!(e.send(s(0.0), Priority::Bulk, 5, 0).unwrap().seq, 5, "numbers are never reused");
}

#[test]
fn the_receiver_delivers_in_order_once_and_holds_what_comes_early() {
    let mut r: Endpoint<u64> = Endpoint::new(cfg());
    let c = |seq| Reliable { stream: Priority::Command, seq };
    assert_eq!(r.take_ack(), None, "nothing arrived: nothing to acknowledge");
    assert_eq!(r.receive(c(2), 2), Received::Held);
    assert_eq!(r.take_ack(), Some(vec![ack(Priority::Command, 0, &[2])]));
    assert_eq!(r.take_ack(), None, "once");
    assert_eq!(r.receive(c(2), 2), Received::Duplicate, "a copy of one held");
    assert_eq!(r.receive(c(3), 3), Received::Held);
    assert_eq!(r.receive(c(1), 1), Received::Delivered(vec![(c(1), 1), (c(2), 2), (c(3), 3)]));
    assert_eq!(r.receive(c(1), 1), Received::Duplicate, "a retransmission of one delivered");
    assert_eq!(r.take_ack(), Some(vec![ack(Priority::Command, 3, &[])]), "owed after a duplicate too");
    // Window 4: 4..=7 may be held, 8 is too far ahead.
    assert_eq!(r.receive(c(8), 8), Received::OutOfWindow);
    assert_eq!(r.receive(c(7), 7), Received::Held);
    // Another stream does not wait for this one's gap.
    let ev = Reliable { stream: Priority::Event, seq: 1 };
    assert_eq!(r.receive(ev, 10), Received::Delivered(vec![(ev, 10)]));
    assert_eq!(r.take_ack(), Some(vec![ack(Priority::Command, 3, &[7]), ack(Priority::Event, 1, &[])]));
    assert_eq!((r.delivered_through(Priority::Command), r.delivered_through(Priority::Bulk)), (3, 0));
    let st = r.stats();
    assert_eq!((st.delivered, st.duplicates, st.out_of_window), (4, 2, 1));
}

#[test]
fn the_state_read_back_goes_on_where_it_was() {
    let mut e = Endpoint::new(cfg());
    e.set_light_time(100.0);
    e.send(s(1.0), Priority::Command, "a".to_string(), 0).unwrap();
    e.receive(Reliable { stream: Priority::Event, seq: 2 }, "held".to_string());
    let mut back: Endpoint<String> = Endpoint::from_state_bytes(cfg(), &e.state_bytes()).unwrap();
    assert_eq!(back.timeout(0, 0), MissionDuration::from_secs(210), "the light time is remembered");
    assert_eq!(back.send(s(2.0), Priority::Command, "b".into(), 0).unwrap().seq, 2, "numbering goes on");
    assert_eq!(back.next_deadline(), Some(s(211.0)), "the first one is due when it was");
    assert_eq!(
        back.receive(Reliable { stream: Priority::Event, seq: 1 }, "first".into()),
        Received::Delivered(vec![
            (Reliable { stream: Priority::Event, seq: 1 }, "first".into()),
            (Reliable { stream: Priority::Event, seq: 2 }, "held".into())
        ])
    );
    assert!(Endpoint::<String>::from_state_bytes(cfg(), &[0xff, 0xff, 0xff]).is_err());
}

/// What a lossy link does to one direction: each copy lost with some
/// probability, duplicated, delayed by light time plus a random extra.
#[derive(Clone, Debug)]
struct Channel {
    light_s: f64,
    in_flight: Vec<(f64, Reliable, u32)>,
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn over_a_lossy_duplicating_reordering_link_every_message_arrives_once_and_in_order(
        draws in prop::collection::vec(0u32..1000, 4000),
        n in 1u32..40,
        light_s in 1.0f64..1400.0,
    ) {
        let mut draws = draws.into_iter().cycle();
        let mut draw = move || draws.next().unwrap_or(0);
        let config = TransportConfig { margin_s: 5.0, max_doublings: 3, window: 64 };
        let (mut tx, mut rx): (Endpoint<u32>, Endpoint<u32>) = (Endpoint::new(config), Endpoint::new(config));
        tx.set_light_time(light_s);
        rx.set_light_time(light_s);
        let mut up = Channel { light_s, in_flight: Vec::new() };
        let mut down: Vec<(f64, Vec<StreamAck>)> = Vec::new();
        let mut got = Vec::new();
        // 10 % loss, 5 % duplication, 5 % reordering (an extra delay of up to 30 s), both ways.
        let put = |ch: &mut Channel, now: f64, r: Reliable, p: u32, draw: &mut dyn FnMut() -> u32| {
            if draw() < 100 { return; }
            let extra = if draw() < 50 { f64::from(draw()) * 0.03 } else { 0.0 };
            ch.in_flight.push((now + ch.light_s + extra, r, p));
            if draw() < 50 { ch.in_flight.push((now + ch.light_s + extra, r, p)); }
        };
        let mut now = 0.0;
        for i in 0..n {
            let stream = if i % 3 == 0 { Priority::Command } else { Priority::Event };
            let r = tx.send(s(now), stream, i, 0).unwrap();
            put(&mut up, now, r, i, &mut draw);
            now += 1.0;
        }
        let mut steps = 0;
        while tx.unacknowledged_count() > 0 {
            steps += 1;
            prop_assert!(steps < 100_000, "no progress");
            now += 1.0;
            for (r, p) in tx.due(s(now)) {
                put(&mut up, now, r, p, &mut draw);
            }
            let (arrived, later): (Vec<_>, Vec<_>) = up.in_flight.drain(..).partition(|(t, _, _)| *t <= now);
            up.in_flight = later;
            for (_, r, p) in arrived {
                if let Received::Delivered(ms) = rx.receive(r, p) {
                    got.extend(ms.into_iter().map(|(r, p)| (r.stream, p)));
                }
            }
            if let Some(a) = rx.take_ack() && draw() >= 100 {
                down.push((now + light_s, a));
            }
            let (acks, later): (Vec<_>, Vec<_>) = down.drain(..).partition(|(t, _)| *t <= now);
            down = later;
            for (_, a) in acks {
                tx.acknowledged(&a);
            }
        }
        // Everything acknowledged was delivered, once each, each stream in the order sent.
        for stream in [Priority::Command, Priority::Event] {
            let sent: Vec<u32> = (0..n).filter(|i| (i % 3 == 0) == (stream == Priority::Command)).collect();
            let delivered: Vec<u32> = got.iter().filter(|(s, _)| *s == stream).map(|(_, p)| *p).collect();
            prop_assert_eq!(delivered, sent);
        }
    }
}
