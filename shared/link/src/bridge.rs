//! The zenoh bridge: a thin layer that feeds the [`LinkModel`] from the two
//! networks and publishes what it delivers on the far side.
//!
//! - Earth session: subscribes to `vap/up/**`, republishes downlink deliveries.
//! - Mars session: subscribes to `vap/down/**`, republishes uplink deliveries.
//! - Every payload on a carried key is decoded strictly and must be of a kind
//!   the key carries ([`vap_protocol::keys`]); anything else is counted, logged
//!   and recorded as `malformed`, and the bridge keeps running.
//! - Envelopes are forwarded byte for byte (the sender's header is kept).
//! - One record per carried message goes to `link-records.jsonl` in the run
//!   folder when its fate is known (delivered, dropped, or still in flight
//!   when the bridge stops): nothing disappears without a line.
//! - Statistics ([`Message::LinkStats`]) are published on both networks every
//!   `stats_period_s` mission seconds.
//! - The ground station keeps what it received for the operations centre: a
//!   downlink delivery is handed to the Earth network only while the Earth
//!   station is present (its liveliness token
//!   [`keys::EARTH_STATION_PRESENT`]); until it is (before it has started,
//!   while it is down for a restart) deliveries wait in order, and go out the
//!   moment it is back, their records saying how long they waited (`held_s`).
//!   The Mars side has no such hold: the launcher starts the rover before
//!   anything can go up, and a rover that is down misses what arrives, as a
//!   spacecraft would (the reliable transport sends it again).

use std::sync::Arc;

use anyhow::Context as _;
use vap_clock::{MissionDuration, MissionTime, Periodic, ScaledClock, SharedClock};
use vap_config::LinkProcessConfig;
use vap_net::{Outbox, RawInbox, RawSample, Session};
use vap_protocol::keys::{self, Direction};
use vap_protocol::{DirectionStats, Message, MessageKind, Node};

pub use vap_record::{Channel, LinkRecord};
use vap_record::{JsonlWriter, LinkKind, Undelivered};

use crate::model::{self, DropReason, Frame, LinkModel};

/// What travels through the model with each frame.
#[derive(Clone, Debug)]
pub struct Carried {
    /// The key it was published on (and is republished on).
    pub key: String,
    /// The encoded envelope, untouched.
    pub bytes: Vec<u8>,
    /// Its kind.
    pub kind: MessageKind,
    /// Its sender's sequence number.
    pub seq: u64,
    /// Its sender.
    pub sender: Node,
    /// Mission time of sending, from its header.
    pub sent: MissionTime,
}

/// One channel's model and the records of what is in it.
#[derive(Debug)]
struct ChannelState {
    model: LinkModel<Carried>,
    pending: std::collections::BTreeMap<u64, LinkRecord>,
}

impl ChannelState {
    /// This channel's deliveries due at `now`, with their records. A duplicate
    /// copy (a configured impairment) comes right after its original, in the
    /// same poll, and gets a record of its own marked `duplicate`.
    fn poll_into(&mut self, now: MissionTime, out: &mut Vec<(Direction, Carried, LinkRecord)>) {
        let mut originals: std::collections::BTreeMap<u64, LinkRecord> = Default::default();
        for d in self.model.poll(now) {
            let base = if d.duplicate {
                originals.get(&d.id.0).cloned()
            } else {
                let r = self.pending.remove(&d.id.0);
                if let Some(r) = &r {
                    originals.insert(d.id.0, r.clone());
                }
                r
            };
            let Some(base) = base else {
                tracing::error!(frame = d.id.0, "delivery without a record: not forwarded");
                continue;
            };
            let rec = LinkRecord {
                tx_start_s: Some(d.timing.tx_start.as_secs_f64()),
                tx_end_s: Some(d.timing.tx_end.as_secs_f64()),
                delivered_s: Some(d.timing.delivered.as_secs_f64()),
                held_s: None,
                duplicate: d.duplicate,
                ..base
            };
            out.push((d.direction, d.payload, rec));
        }
    }
}

/// The bridge's state: the models and their bookkeeping, without the network.
#[derive(Debug)]
pub struct Bridge {
    rover: ChannelState,
    orbiter: ChannelState,
    malformed: u64,
    /// Whether the Earth station is there to take downlink deliveries.
    station_present: bool,
    /// Downlink deliveries waiting for the Earth station, in delivery order.
    held: std::collections::VecDeque<(Direction, Carried, LinkRecord)>,
}

impl Bridge {
    /// A bridge over the models of `config`: the rover's link, and the orbiter's
    /// relay (the same light time, `config.orbiter` as its downlink).
    pub fn new(config: &vap_config::link::LinkConfig, seed: u64) -> anyhow::Result<Bridge> {
        let relay = vap_config::link::LinkConfig { downlink: config.orbiter.clone(), ..config.clone() };
        Ok(Bridge {
            rover: ChannelState { model: LinkModel::new(config, seed)?, pending: Default::default() },
            orbiter: ChannelState { model: LinkModel::new(&relay, seed.wrapping_add(1))?, pending: Default::default() },
            malformed: 0,
            station_present: false,
            held: Default::default(),
        })
    }

    /// Which channel carries a message: the orbiter's products go down its relay.
    pub fn channel_of(direction: Direction, sender: Node, kind: MessageKind) -> Channel {
        if direction == Direction::Downlink && sender == Node::OrbiterSim && kind == MessageKind::ImageProduct {
            Channel::Orbiter
        } else {
            Channel::Rover
        }
    }

    fn state(&mut self, c: Channel) -> &mut ChannelState {
        match c {
            Channel::Rover => &mut self.rover,
            Channel::Orbiter => &mut self.orbiter,
        }
    }

    /// A payload arrived on `key` from the side of `direction`. Returns the
    /// records of anything whose fate is known at once (malformed, dropped).
    pub fn accept(&mut self, now: MissionTime, direction: Direction, sample: RawSample) -> Vec<LinkRecord> {
        let lt = self.rover.model.light_time_at(now).as_secs_f64();
        let base = LinkRecord {
            direction,
            channel: Channel::Rover,
            kind: LinkKind::Malformed,
            seq: None,
            sender: None,
            bytes: sample.bytes.len() as u64,
            light_time_s: lt,
            sent_s: None,
            accepted_s: now.as_secs_f64(),
            tx_start_s: None,
            tx_end_s: None,
            delivered_s: None,
            held_s: None,
            dropped: None,
            duplicate: false,
        };
        let kind = match keys::parse_carried_key(&sample.key) {
            Some((d, k)) if d == direction => k,
            _ => {
                self.malformed += 1;
                tracing::warn!(key = %sample.key, "payload on a key the link does not carry that way: not forwarded");
                return vec![LinkRecord {
                    dropped: Some(Undelivered::Malformed(format!("key {} is not carried", sample.key))),
                    ..base
                }];
            }
        };
        let env = match vap_protocol::decode_expect(&sample.bytes, &[kind]) {
            Ok(env) => env,
            Err(e) => {
                self.malformed += 1;
                tracing::warn!(key = %sample.key, bytes = sample.bytes.len(), error = %e, "malformed payload: not forwarded");
                return vec![LinkRecord { dropped: Some(Undelivered::Malformed(e.to_string())), ..base }];
            }
        };
        let channel = Bridge::channel_of(direction, env.sender, kind);
        let record = LinkRecord {
            channel,
            kind: LinkKind::Message(kind),
            seq: Some(env.seq),
            sender: Some(env.sender),
            sent_s: Some(env.sent.as_secs_f64()),
            light_time_s: self.rover.model.light_time_at(env.sent.min(now)).as_secs_f64(),
            ..base
        };
        let size_bytes = sample.bytes.len() as u64;
        let carried =
            Carried { key: sample.key, bytes: sample.bytes, kind, seq: env.seq, sender: env.sender, sent: env.sent };
        let frame = Frame { direction, priority: kind.priority(), size_bytes, payload: carried };
        let state = self.state(channel);
        let outcome = state.model.submit(now, frame);
        match outcome.dropped() {
            Some(reason) => {
                let rec = LinkRecord { dropped: Some(undelivered(reason)), ..record };
                if reason == DropReason::Loss {
                    // Lost in space: it still occupies the transmitter; the record is final now.
                    tracing::debug!(kind = kind.name(), "frame lost (configured loss)");
                } else {
                    tracing::warn!(kind = kind.name(), %reason, "frame dropped by the link");
                }
                vec![rec]
            }
            None => {
                state.pending.insert(outcome.id().0, record);
                Vec::new()
            }
        }
    }

    /// Deliveries due at `now`, with their records. A duplicate copy (a
    /// configured impairment) comes right after its original, in the same
    /// poll, and gets a record of its own marked `duplicate`. Downlink
    /// deliveries are kept back while the Earth station is absent
    /// ([`Bridge::set_station_present`]).
    pub fn poll(&mut self, now: MissionTime) -> Vec<(Direction, Carried, LinkRecord)> {
        let mut out = Vec::new();
        for channel in [Channel::Rover, Channel::Orbiter] {
            self.state(channel).poll_into(now, &mut out);
        }
        // Both channels' deliveries, in delivery order.
        out.sort_by(|a, b| a.2.delivered_s.unwrap_or(0.0).total_cmp(&b.2.delivered_s.unwrap_or(0.0)));
        if self.station_present {
            return out;
        }
        let (down, up): (Vec<_>, Vec<_>) = out.into_iter().partition(|d| d.0 == Direction::Downlink);
        if !down.is_empty() {
            tracing::info!(n = down.len(), "downlink deliveries kept for the Earth station, not there yet");
        }
        self.held.extend(down);
        up
    }

    /// The Earth station came (`true`) or went. When it comes, the downlink
    /// deliveries kept for it are returned, in order, handed over at `now`
    /// (their records' `delivered_s`, with `held_s` the wait).
    pub fn set_station_present(&mut self, present: bool, now: MissionTime) -> Vec<(Direction, Carried, LinkRecord)> {
        self.station_present = present;
        if !present {
            return Vec::new();
        }
        let now_s = now.as_secs_f64();
        std::mem::take(&mut self.held)
            .into_iter()
            .map(|(d, c, rec)| {
                let held_s = (now_s - rec.delivered_s.unwrap_or(now_s)).max(0.0);
                (d, c, LinkRecord { delivered_s: Some(now_s), held_s: Some(held_s), ..rec })
            })
            .collect()
    }

    /// When a model next changes.
    pub fn next_event(&self) -> Option<MissionTime> {
        match (self.rover.model.next_event(), self.orbiter.model.next_event()) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }

    /// Records of everything still queued or in flight (for the bridge's stop).
    pub fn undelivered(&mut self) -> Vec<LinkRecord> {
        let mut left: Vec<LinkRecord> = std::mem::take(&mut self.rover.pending).into_values().collect();
        left.extend(std::mem::take(&mut self.orbiter.pending).into_values());
        // Kept for an Earth station that never came back: arrived at the ground, never handed over.
        left.extend(std::mem::take(&mut self.held).into_iter().map(|(_, _, r)| LinkRecord { delivered_s: None, ..r }));
        left.into_iter().map(|r| LinkRecord { dropped: Some(Undelivered::InFlightAtStop), ..r }).collect()
    }

    /// The statistics message.
    pub fn stats_message(&self, now: MissionTime) -> Message {
        let s = self.rover.model.stats();
        let o = self.orbiter.model.stats();
        let conv = |d: &model::DirectionStats| DirectionStats {
            messages_in: d.submitted.messages,
            bytes_in: d.submitted.bytes,
            messages_delivered: d.delivered.messages,
            bytes_delivered: d.delivered.bytes,
            dropped: d.dropped().messages,
            queue_depth: d.queued.messages + d.in_flight.messages,
            queue_bytes: d.queued.bytes + d.in_flight.bytes,
        };
        Message::LinkStats {
            uplink: conv(&s.uplink),
            downlink: conv(&s.downlink),
            orbiter: conv(&o.downlink),
            light_time_s: self.rover.model.light_time_at(now).as_secs_f64(),
            contact: (
                self.rover.model.contact_open(Direction::Uplink, now),
                self.rover.model.contact_open(Direction::Downlink, now),
            ),
            malformed: self.malformed,
        }
    }

    /// Messages taken and not yet delivered nor dropped (queued, in flight, or
    /// kept for the Earth station), both channels.
    pub fn in_flight(&self) -> usize {
        self.rover.pending.len() + self.orbiter.pending.len() + self.held.len()
    }

    /// Payloads refused as malformed so far.
    pub fn malformed(&self) -> u64 {
        self.malformed
    }
}

/// Publishes a delivery on the far side's network, under the key it came on.
async fn forward(earth: &Session, mars: &Session, direction: Direction, carried: Carried) -> anyhow::Result<()> {
    let target = match direction {
        Direction::Uplink => mars,
        Direction::Downlink => earth,
    };
    vap_net::put_bytes(target, &carried.key, carried.kind, carried.bytes).await?;
    Ok(())
}

/// The record's reason for a frame the model dropped.
fn undelivered(reason: DropReason) -> Undelivered {
    match reason {
        DropReason::QueueFull => Undelivered::QueueFull,
        DropReason::TooLarge => Undelivered::TooLarge,
        DropReason::Loss => Undelivered::Loss,
    }
}

/// Runs the link emulator until asked to stop.
pub async fn run(config: LinkProcessConfig) -> anyhow::Result<()> {
    let clock: SharedClock = Arc::new(ScaledClock::new(config.common.clock).context("link clock")?);
    run_with_clock(config, clock, vap_net::shutdown_signal()).await
}

/// Runs the link emulator on `clock` until `stop` resolves.
pub async fn run_with_clock(
    config: LinkProcessConfig,
    clock: SharedClock,
    stop: impl std::future::Future<Output = ()>,
) -> anyhow::Result<()> {
    let mut bridge = Bridge::new(&config.link, config.common.seed)?;
    let earth = vap_net::join("link", "earth", &config.earth).await.context("link: joining the Earth network")?;
    let mars = vap_net::join("link", "mars", &config.mars).await.context("link: joining the Mars network")?;
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<(Direction, RawSample)>();
    let mut station = vap_net::PresenceWatch::watch(&earth, keys::EARTH_STATION_PRESENT).await?;
    let mut up = RawInbox::subscribe(&earth, keys::UPLINK_ALL).await?;
    let mut down = RawInbox::subscribe(&mars, keys::DOWNLINK_ALL).await?;
    let tx_up = tx.clone();
    tokio::spawn(async move {
        while let Some(s) = up.recv().await {
            if tx_up.send((Direction::Uplink, s)).is_err() {
                break;
            }
        }
    });
    tokio::spawn(async move {
        while let Some(s) = down.recv().await {
            if tx.send((Direction::Downlink, s)).is_err() {
                break;
            }
        }
    });
    let earth_out = Outbox::new(earth.clone(), Node::Link, clock.clone());
    let mars_out = Outbox::new(mars.clone(), Node::Link, clock.clone());
    let mut records = JsonlWriter::<LinkRecord>::create(&config.common.run_dir.join(vap_record::LINK_RECORDS))?;
    let mut stats = Periodic::new(clock.now(), MissionDuration::from_secs_f64(config.stats_period_s));
    vap_net::announce_ready("link", clock.now());
    tokio::pin!(stop);
    // What the launcher reads to know the link has drained: `IN_FLIGHT <n>` on
    // standard output whenever the number of messages taken but not yet
    // delivered (nor dropped) changes.
    let mut reported_in_flight = None;

    loop {
        let now = clock.now();
        if stats.take(now) {
            let m = bridge.stats_message(now);
            earth_out.send(keys::LINK_STATS, m.clone()).await?;
            mars_out.send(keys::LINK_STATS, m).await?;
            records.flush()?;
        }
        for (direction, carried, rec) in bridge.poll(now) {
            forward(&earth, &mars, direction, carried).await?;
            records.write(&rec)?;
        }
        if reported_in_flight != Some(bridge.in_flight()) {
            println!("{}", vap_config::ProcessLine::InFlight(bridge.in_flight() as u64));
            reported_in_flight = Some(bridge.in_flight());
        }
        let wake = bridge.next_event().map_or(stats.next(), |t| t.min(stats.next()));
        tokio::select! {
            biased;
            _ = &mut stop => break,
            present = station.changed() => {
                let Some(present) = present else { break };
                tracing::info!(present, now = %clock.now(), "the Earth station's presence changed");
                for (direction, carried, rec) in bridge.set_station_present(present, clock.now()) {
                    forward(&earth, &mars, direction, carried).await?;
                    records.write(&rec)?;
                }
            }
            sample = rx.recv() => {
                let Some((direction, sample)) = sample else { break };
                for rec in bridge.accept(clock.now(), direction, sample) {
                    records.write(&rec)?;
                }
                // Take everything already waiting in one go (throughput).
                while let Ok((direction, sample)) = rx.try_recv() {
                    for rec in bridge.accept(clock.now(), direction, sample) {
                        records.write(&rec)?;
                    }
                }
            }
            _ = vap_net::sleep_until(clock.as_ref(), wake) => {}
        }
    }
    for rec in bridge.undelivered() {
        records.write(&rec)?;
    }
    records.flush()?;
    tracing::info!(now = %clock.now(), malformed = bridge.malformed(), "link stopping");
    vap_net::leave(earth, "link (Earth)").await?;
    vap_net::leave(mars, "link (Mars)").await?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use vap_config::link::{Bandwidth, LightTimeConfig, LinkConfig};
    use vap_protocol::Envelope;

    fn sample(direction: Direction, kind: MessageKind, body: Message, seq: u64) -> RawSample {
        let env = Envelope::new(Node::Rover, seq, MissionTime::from_secs_f64(1.0), body);
        RawSample { key: keys::carried_key(direction, kind), bytes: vap_protocol::encode(&env).unwrap() }
    }

    fn config() -> LinkConfig {
        let mut c = LinkConfig { light_time: LightTimeConfig::Constant { seconds: 200.0 }, ..LinkConfig::default() };
        c.downlink.bandwidth_bps = Bandwidth::Unlimited;
        c
    }

    fn heartbeat() -> Message {
        Message::Heartbeat { node: Node::Rover, started: MissionTime(0) }
    }

    #[test]
    fn a_duplicate_is_forwarded_and_recorded_as_such() {
        let mut c = config();
        c.downlink.duplicate_probability = 1.0;
        let mut b = Bridge::new(&c, 7).unwrap();
        let t = MissionTime::from_secs_f64(1.0);
        assert!(b.set_station_present(true, t).is_empty());
        assert!(
            b.accept(t, Direction::Downlink, sample(Direction::Downlink, MessageKind::Heartbeat, heartbeat(), 0))
                .is_empty()
        );
        let out = b.poll(MissionTime::from_secs_f64(500.0));
        assert_eq!(out.len(), 2);
        assert!(!out[0].2.duplicate && out[1].2.duplicate);
        assert_eq!(out[0].2.delivered_s, Some(201.0));
        assert!(b.undelivered().is_empty());
    }

    #[test]
    fn orbiter_images_go_down_the_orbiter_relay_and_rover_data_down_the_rover_link() {
        let mut c = config();
        c.downlink.bandwidth_bps = Bandwidth::BitsPerSecond(32_000.0);
        let mut b = Bridge::new(&c, 1).unwrap();
        let t = MissionTime::from_secs_f64(1.0);
        b.set_station_present(true, t);
        let meta = vap_protocol::ImageMeta {
            product_id: "o1".into(),
            view: 1,
            width: 256,
            height: 256,
            gsd_m: 0.5,
            acquired: t,
            camera_json: String::new(),
        };
        let image = Message::ImageProduct { meta, pixels: vec![7; 65_536] };
        let env = Envelope::new(Node::OrbiterSim, 0, t, image);
        let bytes = vap_protocol::encode(&env).unwrap();
        let n = bytes.len() as f64;
        let key = keys::carried_key(Direction::Downlink, MessageKind::ImageProduct);
        assert!(b.accept(t, Direction::Downlink, RawSample { key, bytes }).is_empty());
        let data = Message::DataProduct {
            product_id: "d".into(),
            description: "x".into(),
            file_name: "d.bin".into(),
            media_type: "application/octet-stream".into(),
            priority: 0,
            data: vec![1; 4000],
        };
        b.accept(t, Direction::Downlink, sample(Direction::Downlink, MessageKind::DataProduct, data, 1));
        let out = b.poll(MissionTime::from_secs_f64(10_000.0));
        assert_eq!(out.len(), 2);
        let (image, data) = (&out[0].2, &out[1].2);
        assert_eq!((image.kind.name(), image.channel), ("image_product", Channel::Orbiter));
        assert_eq!((data.kind.name(), data.channel), ("data_product", Channel::Rover));
        // 2 Mbit/s on the relay against 32 kbit/s on the rover's own link.
        let relay = image.delivered_s.unwrap() - 1.0 - 200.0;
        assert!((relay - n * 8.0 / 2.0e6).abs() < 1e-5, "{relay}");
        let direct = data.delivered_s.unwrap() - 1.0 - 200.0;
        assert!(direct > 1.0, "{direct}");
        let Message::LinkStats { orbiter, downlink, .. } = b.stats_message(t) else { unreachable!() };
        assert_eq!((orbiter.messages_delivered, downlink.messages_delivered), (1, 1));
    }

    #[test]
    fn wrong_direction_and_undecodable_payloads_are_recorded_not_forwarded() {
        let mut b = Bridge::new(&config(), 1).unwrap();
        let t = MissionTime::from_secs_f64(1.0);
        // A heartbeat published on the downlink key but arriving from the Earth side.
        let r = b.accept(t, Direction::Uplink, sample(Direction::Downlink, MessageKind::Heartbeat, heartbeat(), 0));
        assert!(
            matches!(&r[0].dropped, Some(Undelivered::Malformed(why)) if why.starts_with("key")),
            "{:?}",
            r[0].dropped
        );
        let mut bad = sample(Direction::Downlink, MessageKind::Heartbeat, heartbeat(), 1);
        bad.bytes.push(0);
        let r = b.accept(t, Direction::Downlink, bad);
        assert!(
            matches!(&r[0].dropped, Some(Undelivered::Malformed(why)) if why.contains("trailing")),
            "{:?}",
            r[0].dropped
        );
        assert_eq!(b.malformed(), 2);
        assert!(b.poll(MissionTime::from_secs_f64(1000.0)).is_empty());
    }

    #[test]
    fn what_is_still_in_flight_at_the_stop_gets_a_record() {
        let mut b = Bridge::new(&config(), 1).unwrap();
        let t = MissionTime::from_secs_f64(1.0);
        b.accept(t, Direction::Downlink, sample(Direction::Downlink, MessageKind::Heartbeat, heartbeat(), 0));
        assert!(b.poll(MissionTime::from_secs_f64(100.0)).is_empty());
        let left = b.undelivered();
        assert_eq!(left.len(), 1);
        assert_eq!(left[0].dropped, Some(Undelivered::InFlightAtStop));
        assert_eq!(left[0].delivered_s, None);
    }

    #[test]
    fn downlink_deliveries_wait_in_order_for_the_earth_station_and_the_uplink_never_does() {
        let mut c = config();
        c.uplink.bandwidth_bps = Bandwidth::Unlimited;
        let mut b = Bridge::new(&c, 1).unwrap();
        let at = MissionTime::from_secs_f64;
        // Light time 200 s, no bandwidth limit: sent at 1 and 2 s, due at 201 and 202 s.
        for (seq, t) in [(0, 1.0), (1, 2.0)] {
            b.accept(at(t), Direction::Downlink, sample(Direction::Downlink, MessageKind::Heartbeat, heartbeat(), seq));
        }
        b.accept(at(2.0), Direction::Uplink, sample(Direction::Uplink, MessageKind::Heartbeat, heartbeat(), 9));
        let out = b.poll(at(300.0));
        assert_eq!(out.len(), 1, "only the uplink goes out while no Earth station is there");
        assert_eq!((out[0].0, out[0].2.delivered_s, out[0].2.held_s), (Direction::Uplink, Some(202.0), None));
        assert_eq!(b.in_flight(), 2, "the two kept count as in flight: the launcher's drain waits for them");
        // The station comes at 350 s: both go, in order, handed over then, 149 and 148 s late.
        let back = b.set_station_present(true, at(350.0));
        let got: Vec<_> = back.iter().map(|d| (d.1.seq, d.2.delivered_s, d.2.held_s)).collect();
        assert_eq!(got, vec![(0, Some(350.0), Some(149.0)), (1, Some(350.0), Some(148.0))]);
        assert_eq!(b.in_flight(), 0);
        // It goes again (a restart): what arrives meanwhile waits; at the stop it is recorded as not handed over.
        b.set_station_present(false, at(400.0));
        b.accept(at(401.0), Direction::Downlink, sample(Direction::Downlink, MessageKind::Heartbeat, heartbeat(), 2));
        assert!(b.poll(at(700.0)).is_empty());
        let left = b.undelivered();
        assert_eq!(left.len(), 1);
        assert_eq!(
            (left[0].seq, left[0].delivered_s, left[0].dropped.clone()),
            (Some(2), None, Some(Undelivered::InFlightAtStop))
        );
        assert_eq!(left[0].tx_end_s, Some(401.0), "it did cross the link");
    }
}
