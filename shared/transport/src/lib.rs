//! Reliable delivery between the Earth station and the rover over the lossy
//! link: a plain state machine driven by mission time (no network, no clock),
//! and the journal that keeps it on disk ([`journal`]).
//!
//! The link emulator stays the lossy channel (loss, duplication, reordering,
//! blackouts, tail drops): reliability lives in the two ends, each holding one
//! [`Endpoint`]. The caller sends what [`Endpoint::send`] and
//! [`Endpoint::due`] give it, hands every message that arrives with a
//! [`Reliable`] header to [`Endpoint::receive`] and every
//! [`Message::TransportAck`](vap_protocol::Message::TransportAck) to
//! [`Endpoint::acknowledged`], sends [`Endpoint::take_ack`] when there is one,
//! and wakes at [`Endpoint::next_deadline`].
//!
//! # Semantics
//!
//! Times are [`MissionTime`] microseconds; the configuration's `f64` seconds
//! are rounded to the nearest microsecond.
//!
//! **Streams.** A sender has one stream per priority class
//! ([`vap_protocol::Priority`]): commands, events, bulk. Messages of a stream
//! are numbered 1, 2, 3, ... ([`Reliable::seq`]); a number is never reused,
//! also across a restart (the state is journalled). The receiver delivers each
//! stream in order and each message once; streams do not wait for each other.
//!
//! **Sending.** [`Endpoint::send`]`(now, stream, payload)` numbers the message,
//! keeps it until it is acknowledged and returns its header; the caller sends
//! it at once. It is refused ([`TransportError::WindowFull`]) when the stream
//! already holds `window` unacknowledged messages: memory is bounded, and the
//! caller learns it (nothing is dropped silently).
//!
//! **Retransmission timeout.** With `L` the one-way light time last given by
//! [`Endpoint::set_light_time`] (the link's statistics say it; it may change
//! during a pass), and `x` the message's serialisation time (`n * 8 / rate`
//! for `n` bytes at the rate given by [`Endpoint::set_rate_bps`]; zero when
//! the endpoint does not know its rate), the `k`-th timeout of a message
//! (`k` = 0 for its first sending) is `(2 L + x + margin) * 2^min(k,
//! max_doublings)`: a round trip, the message's own transmission, the margin
//! for queues and the far end's turnaround (and its acknowledgement), doubled
//! after each retransmission up to a limit so that a long blackout does not
//! fill the link's queue with copies. A message sent at `t` is due again at
//! `t + timeout(0)`. The timeout of a message already sent is not changed by a
//! later light time: if the light time grew meanwhile, the copy that goes too
//! early is a duplicate, which the receiver drops.
//!
//! **Due.** [`Endpoint::due`]`(now)` returns every unacknowledged message due
//! at or before `now`, commands first, then events, then bulk, each stream in
//! order, and makes each due again at `now + timeout(k)` with `k` one more.
//!
//! **Acknowledgements.** [`Endpoint::acknowledged`] takes what the far end
//! holds of each stream ([`StreamAck`]: every number up to `through`, and the
//! numbers in `beyond`) and forgets those messages; numbers it does not hold
//! (already acknowledged, or never sent) are ignored. An acknowledgement is
//! itself best effort: a lost one is made up by the next (the far end answers
//! every arrival, duplicates included).
//!
//! **Receiving.** [`Endpoint::receive`]`(reliable, payload)` on stream `s`
//! with `through` the highest number up to which everything was delivered:
//! - `seq <= through`, or a number already held: [`Received::Duplicate`] (a
//!   retransmission or a copy made by the link; the payload is dropped);
//! - `seq > through + window`: [`Received::OutOfWindow`], not held (memory is
//!   bounded; the sender sends it again later);
//! - otherwise it is held, and every held message from `through + 1` on
//!   without a gap is delivered, in order: [`Received::Delivered`] (possibly
//!   empty: [`Received::Held`], waiting for a gap).
//!
//! Every call, a duplicate included, makes an acknowledgement due:
//! [`Endpoint::take_ack`] returns it once (every stream received on, with
//! `through` and the held numbers), then None until the next arrival.
//!
//! **Exactly once across restarts.** The caller journals the endpoint's state
//! ([`Endpoint::state`], [`journal`]) *after* acting on what was delivered and
//! *before* sending the acknowledgement, in the same transaction as its own
//! effects; so a message acknowledged has been acted on and is remembered, and
//! a message acted on but not journalled (a crash in between) is sent again
//! and found fresh, with the caller's own effects rolled back with it.

pub mod journal;

use std::collections::BTreeMap;

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use vap_clock::{MissionDuration, MissionTime};
pub use vap_protocol::{Priority, Reliable, StreamAck};

/// How an endpoint times and bounds its streams.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TransportConfig {
    /// Added to the round trip in the retransmission timeout, mission seconds.
    pub margin_s: f64,
    /// How many times the timeout doubles at most.
    pub max_doublings: u32,
    /// At most this many unacknowledged messages per outgoing stream, and held
    /// messages beyond a gap per incoming stream.
    pub window: u64,
}

impl Default for TransportConfig {
    fn default() -> Self {
        TransportConfig { margin_s: 60.0, max_doublings: 3, window: 4096 }
    }
}

/// Why a message could not be sent.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum TransportError {
    /// The stream holds `window` unacknowledged messages.
    #[error("the {stream:?} stream holds {window} unacknowledged messages: nothing more until some are acknowledged")]
    WindowFull {
        /// The stream.
        stream: Priority,
        /// Its window.
        window: u64,
    },
}

/// What became of an arrival.
#[derive(Clone, Debug, PartialEq)]
pub enum Received<P> {
    /// These messages, in order (the arrival and any held ones it freed).
    Delivered(Vec<(Reliable, P)>),
    /// Held, waiting for an earlier one.
    Held,
    /// Delivered before or already held: dropped.
    Duplicate,
    /// Too far ahead of the last delivered: dropped, to come again.
    OutOfWindow,
}

/// A message kept until it is acknowledged.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pending<P> {
    /// The message.
    pub payload: P,
    /// When it was first sent.
    pub first_sent: MissionTime,
    /// When it is due again.
    pub due: MissionTime,
    /// How many times it was sent again.
    pub retransmissions: u32,
    /// Its size on the link, bytes (its serialisation time is part of its timeout).
    pub size_bytes: u64,
}

/// One outgoing stream.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct SendStream<P> {
    /// The number of the next message.
    next: u64,
    unacked: BTreeMap<u64, Pending<P>>,
}

/// One incoming stream.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct RecvStream<P> {
    through: u64,
    held: BTreeMap<u64, P>,
}

/// Counters of an endpoint (since it was first created: they are journalled).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct TransportStats {
    /// Messages sent the first time.
    pub sent: u64,
    /// Copies sent again on a timeout.
    pub retransmitted: u64,
    /// Messages acknowledged by the far end.
    pub acknowledged: u64,
    /// Messages delivered to the caller.
    pub delivered: u64,
    /// Arrivals dropped as duplicates.
    pub duplicates: u64,
    /// Arrivals dropped beyond the window.
    pub out_of_window: u64,
}

/// Everything an endpoint knows, as journalled.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EndpointState<P> {
    /// The light time last known (so that a restarted end times its first messages right).
    light_time: MissionDuration,
    send: BTreeMap<Priority, SendStream<P>>,
    recv: BTreeMap<Priority, RecvStream<P>>,
    stats: TransportStats,
}

impl<P> Default for EndpointState<P> {
    fn default() -> Self {
        EndpointState {
            light_time: MissionDuration::ZERO,
            send: BTreeMap::new(),
            recv: BTreeMap::new(),
            stats: TransportStats::default(),
        }
    }
}

/// One end of the reliable transport.
#[derive(Clone, Debug)]
pub struct Endpoint<P> {
    config: TransportConfig,
    rate_bps: Option<f64>,
    state: EndpointState<P>,
    ack_due: bool,
}

/// Why a journalled state does not read back.
#[derive(Debug, thiserror::Error)]
#[error("transport state: {0}")]
pub struct StateError(String);

impl<P: Serialize + DeserializeOwned> Endpoint<P> {
    /// An endpoint that goes on from a journalled state ([`Endpoint::state_bytes`]).
    pub fn from_state_bytes(config: TransportConfig, bytes: &[u8]) -> Result<Self, StateError> {
        let state = postcard::from_bytes(bytes).map_err(|e| StateError(e.to_string()))?;
        Ok(Endpoint { config, rate_bps: None, state, ack_due: false })
    }

    /// The state to journal.
    pub fn state_bytes(&self) -> Vec<u8> {
        // Plain data (maps keyed by integers and enums): postcard never fails on it.
        postcard::to_stdvec(&self.state).unwrap_or_default()
    }
}

impl<P: Clone> Endpoint<P> {
    /// A fresh endpoint (nothing sent or received), with a light time of zero until told.
    pub fn new(config: TransportConfig) -> Self {
        Endpoint { config, rate_bps: None, state: EndpointState::default(), ack_due: false }
    }

    /// The one-way light time now (from the link's statistics).
    pub fn set_light_time(&mut self, light_time_s: f64) {
        if light_time_s.is_finite() && light_time_s >= 0.0 {
            self.state.light_time = MissionDuration::from_secs_f64(light_time_s);
        }
    }

    /// The rate of this end's transmitter, bits per second (None or not finite and positive: unknown).
    pub fn set_rate_bps(&mut self, rate_bps: Option<f64>) {
        self.rate_bps = rate_bps.filter(|r| r.is_finite() && *r > 0.0);
    }

    /// The `k`-th retransmission timeout of a message of `size_bytes`.
    pub fn timeout(&self, k: u32, size_bytes: u64) -> MissionDuration {
        let x = self.rate_bps.map_or(0.0, |r| size_bytes as f64 * 8.0 / r);
        let base = 2 * self.state.light_time.as_micros()
            + MissionDuration::from_secs_f64(self.config.margin_s + x).as_micros();
        MissionDuration(base.saturating_mul(1i64 << k.min(self.config.max_doublings).min(32)))
    }

    /// Numbers `payload` of `size_bytes` on the link on `stream` and keeps it
    /// until acknowledged; the caller sends it now.
    pub fn send(
        &mut self,
        now: MissionTime,
        stream: Priority,
        payload: P,
        size_bytes: u64,
    ) -> Result<Reliable, TransportError> {
        let window = self.config.window;
        let due = now + self.timeout(0, size_bytes);
        let s = self.state.send.entry(stream).or_insert_with(|| SendStream { next: 1, unacked: BTreeMap::new() });
        if s.unacked.len() as u64 >= window {
            return Err(TransportError::WindowFull { stream, window });
        }
        let seq = s.next;
        s.next += 1;
        s.unacked.insert(seq, Pending { payload, first_sent: now, due, retransmissions: 0, size_bytes });
        self.state.stats.sent += 1;
        Ok(Reliable { stream, seq })
    }

    /// Every message due at or before `now`, to send again (commands first, each stream in order).
    pub fn due(&mut self, now: MissionTime) -> Vec<(Reliable, P)> {
        let mut out = Vec::new();
        let due: Vec<(Priority, u64, u32, u64)> = self
            .state
            .send
            .iter()
            .rev()
            .flat_map(|(&stream, s)| {
                s.unacked
                    .iter()
                    .filter(|(_, p)| p.due <= now)
                    .map(move |(&seq, p)| (stream, seq, p.retransmissions, p.size_bytes))
            })
            .collect();
        for (stream, seq, k, size) in due {
            let timeout = self.timeout(k + 1, size);
            if let Some(p) = self.state.send.get_mut(&stream).and_then(|s| s.unacked.get_mut(&seq)) {
                p.retransmissions = k + 1;
                p.due = now + timeout;
                out.push((Reliable { stream, seq }, p.payload.clone()));
            }
        }
        self.state.stats.retransmitted += out.len() as u64;
        out
    }

    /// The far end holds these: forget them. Returns how many were forgotten.
    pub fn acknowledged(&mut self, acks: &[StreamAck]) -> usize {
        let mut n = 0;
        for a in acks {
            let Some(s) = self.state.send.get_mut(&a.stream) else { continue };
            let keep = s.unacked.split_off(&(a.through.saturating_add(1)));
            n += s.unacked.len();
            s.unacked = keep;
            for seq in &a.beyond {
                n += usize::from(s.unacked.remove(seq).is_some());
            }
        }
        self.state.stats.acknowledged += n as u64;
        n
    }

    /// A message that arrived with a reliable header.
    pub fn receive(&mut self, reliable: Reliable, payload: P) -> Received<P> {
        self.ack_due = true;
        let window = self.config.window;
        let r =
            self.state.recv.entry(reliable.stream).or_insert_with(|| RecvStream { through: 0, held: BTreeMap::new() });
        let seq = reliable.seq;
        if seq <= r.through || r.held.contains_key(&seq) {
            self.state.stats.duplicates += 1;
            return Received::Duplicate;
        }
        if seq > r.through.saturating_add(window) {
            self.state.stats.out_of_window += 1;
            return Received::OutOfWindow;
        }
        r.held.insert(seq, payload);
        let mut out = Vec::new();
        while let Some(p) = r.held.remove(&(r.through + 1)) {
            r.through += 1;
            out.push((Reliable { stream: reliable.stream, seq: r.through }, p));
        }
        self.state.stats.delivered += out.len() as u64;
        if out.is_empty() { Received::Held } else { Received::Delivered(out) }
    }

    /// The acknowledgement owed since the last arrival, once.
    pub fn take_ack(&mut self) -> Option<Vec<StreamAck>> {
        if !std::mem::take(&mut self.ack_due) {
            return None;
        }
        Some(
            self.state
                .recv
                .iter()
                .rev()
                .map(|(&stream, r)| StreamAck { stream, through: r.through, beyond: r.held.keys().copied().collect() })
                .collect(),
        )
    }

    /// Whether an acknowledgement is owed.
    pub fn ack_due(&self) -> bool {
        self.ack_due
    }

    /// The earliest time a message is due again (None: nothing unacknowledged).
    pub fn next_deadline(&self) -> Option<MissionTime> {
        self.state.send.values().flat_map(|s| s.unacked.values().map(|p| p.due)).min()
    }

    /// The unacknowledged messages of `stream`, by number.
    pub fn unacknowledged(&self, stream: Priority) -> impl Iterator<Item = (u64, &Pending<P>)> {
        self.state.send.get(&stream).into_iter().flat_map(|s| s.unacked.iter().map(|(&k, v)| (k, v)))
    }

    /// How many messages wait for an acknowledgement, all streams.
    pub fn unacknowledged_count(&self) -> usize {
        self.state.send.values().map(|s| s.unacked.len()).sum()
    }

    /// The last number given on this end's `stream` (0: none yet).
    pub fn sent_through(&self, stream: Priority) -> u64 {
        self.state.send.get(&stream).map_or(0, |s| s.next - 1)
    }

    /// Up to which number everything of the far end's `stream` was delivered.
    pub fn delivered_through(&self, stream: Priority) -> u64 {
        self.state.recv.get(&stream).map_or(0, |r| r.through)
    }

    /// The counters.
    pub fn stats(&self) -> TransportStats {
        self.state.stats
    }
}

#[cfg(test)]
mod tests;
