//! The link model: light time, bandwidth, bounded priority queues, contact
//! windows and seeded impairments, driven by mission time only.
//!
//! [`LinkModel`] is a plain value: the caller tells it the mission time on each
//! call ([`LinkModel::submit`], [`LinkModel::poll`]) and asks when something
//! next happens ([`LinkModel::next_event`]). It never reads a clock, so it is
//! tested with plain numbers and the zenoh bridge drives it from the mission
//! clock.
//!
//! # Semantics
//!
//! Times are whole microseconds ([`MissionTime`]); the configuration's `f64`
//! seconds are rounded to the nearest microsecond.
//!
//! **Submitting.** [`LinkModel::submit`]`(now, frame)` hands a frame to the
//! transmitter of `frame.direction` at mission time `now` (its *sent* time).
//! Each frame gets a [`FrameId`] (0, 1, 2, ... in submit order, both
//! directions together). The frame is refused, with the reason returned and
//! counted in [`LinkStats`], when
//! - it is larger than the queue's byte capacity ([`DropReason::TooLarge`]);
//! - the queue already holds `queue_capacity_messages` frames, or adding it
//!   would exceed `queue_capacity_bytes` ([`DropReason::QueueFull`]; tail drop:
//!   the new frame is refused, frames already queued are kept).
//!
//! An accepted frame may then be marked lost ([`DropReason::Loss`], with
//! `loss_probability`): `submit` reports it dropped at once, but the frame is
//! still queued and transmitted (it occupies the queue and the transmitter:
//! the loss happens in space, not on board) and is simply never delivered.
//!
//! **Queueing and transmission.** Each direction has one transmitter that
//! sends frames one at a time. Waiting frames sit in the direction's bounded
//! queue (the frame being transmitted has left it). When the transmitter is
//! free and its contact window is open, it takes the highest-priority waiting
//! frame ([`Priority::Command`] before [`Priority::Event`] before
//! [`Priority::Telemetry`] before [`Priority::Bulk`]: the protocol's
//! [`Priority`], one queue each), first-in first-out within a priority. Transmitting
//! `n` bytes takes `n * 8 / bandwidth_bps` seconds of *open* time, rounded up
//! to the microsecond (zero with `"unlimited"`).
//!
//! **Contact windows.** The transmitter only transmits inside `[open, close)`
//! windows. Frames submitted during a blackout wait in the queue and leave, by
//! priority and then in order, when the next window opens. A transmission that
//! reaches the end of a window *pauses* and resumes where it stopped when the
//! next window opens, as a file transfer resumes over successive passes
//! (CFDP-style store and forward): a frame longer than any window still gets
//! through. A transmission that has started is not pre-empted: a command
//! submitted while a bulk frame is paused goes after it. If the windows run
//! out (a finite list) before a waiting frame can start, or before a started
//! transmission can end, that frame and every frame behind it stay queued for
//! good, counted in the queue depth ([`DirectionStats::stalled`]).
//!
//! **Delivery.** A frame whose last bit leaves at `tx_end` is delivered at
//! `tx_end + light_time(tx_end)`, the light time *at the end of transmission*
//! ([`Timing::light_time`]). It is also never delivered before
//! `sent + light_time(sent)` ([`Timing::light_time_at_sent`]): with a physical
//! schedule (light time never falling faster than one second per second) the
//! first bound is always the later one; the second guards step schedules that
//! fall. So with a free transmitter, an open window and a constant light time
//! `L`, a frame sent at `t` arrives at exactly `t + L + n * 8 / rate`.
//! A reordered frame (`reorder_probability`) is further held back by an extra
//! delay drawn uniformly in `(0, reorder_max_delay_s]` ([`Timing::extra_delay`]),
//! so frames sent after it may arrive first. A duplicated frame
//! (`duplicate_probability`) is delivered twice at the same instant, the copy
//! second and marked [`Delivery::duplicate`]; the copy uses no bandwidth.
//!
//! **Light time.** Constant, or a schedule of `(mission_time, light_time)`
//! points: piecewise-linear between points (or a step function, each value
//! holding until the next point, with `interpolation = "step"`), the first
//! value before the first point, the last value after the last point.
//!
//! **Polling.** [`LinkModel::poll`]`(now)` returns every frame delivered at or
//! before `now` not returned yet, in delivery order (ties: transmission order,
//! uplink and downlink merged). [`LinkModel::next_event`] is the next mission
//! time at which the model's state changes: the next delivery, or the next time
//! a transmitter takes a waiting frame (a `poll` then may return nothing but
//! schedules that frame's delivery). The bridge sleeps until
//! `next_event`, or until a new frame arrives, whichever comes first.
//!
//! **Time going backwards.** The model keeps the latest `now` it has been
//! given. A `submit` with an earlier `now` is taken as happening at that latest
//! time (its [`Timing::sent`] is the clamped time, and it is counted in
//! [`DirectionStats::late_submits`]); a `poll` with an earlier `now` polls at
//! the latest time. So the model's own history is never rewritten, and a frame
//! is still never delivered before its light time after it was really sent.
//!
//! **Impairments** (loss, duplication, reordering) happen only when their
//! probability is above zero: a zero probability draws no random number. Each
//! direction draws from its own ChaCha8 stream of the run's seed, in that
//! direction's submit order, so a run is reproducible for a seed whatever the
//! timing of `poll` calls.
//!
//! **Cost.** `submit` and the delivery of a frame are O(log n) (a queue per
//! priority, one delivery heap, binary searches in the light-time schedule
//! and the windows): no per-frame scans.

use std::cmp::{Ordering, Reverse};
use std::collections::{BinaryHeap, VecDeque};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use vap_clock::{MissionDuration, MissionTime};
pub use vap_config::link::Direction;
use vap_config::link::{
    Bandwidth, ContactConfig, DirectionConfig, Interpolation, LightTimeConfig, LinkConfig, LinkConfigError,
};

/// Transmission priority: the protocol's one [`vap_protocol::Priority`] (a
/// message's is [`vap_protocol::MessageKind::priority`]); higher goes first.
pub use vap_protocol::Priority;

/// The model's name for a submitted frame: 0, 1, 2, ... in submit order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
pub struct FrameId(pub u64);

/// A frame handed to the link.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame<P> {
    /// Which way it goes.
    pub direction: Direction,
    /// Its place in the queue.
    pub priority: Priority,
    /// Its size on the link, bytes: what bandwidth and queue capacity count.
    pub size_bytes: u64,
    /// What the caller gets back on delivery (opaque to the model).
    pub payload: P,
}

/// Why a frame was not (or will not be) delivered.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DropReason {
    /// The queue had no room (messages or bytes) for it.
    QueueFull,
    /// It is larger than the queue's whole byte capacity.
    TooLarge,
    /// Seeded random loss in transit (it was still transmitted).
    Loss,
}

impl DropReason {
    /// `"queue_full"`, `"too_large"` or `"loss"`.
    pub fn name(self) -> &'static str {
        match self {
            DropReason::QueueFull => "queue_full",
            DropReason::TooLarge => "too_large",
            DropReason::Loss => "loss",
        }
    }
}

impl std::fmt::Display for DropReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// What became of a submitted frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SubmitOutcome {
    /// Queued for transmission; a [`Delivery`] with this id will follow.
    Queued(FrameId),
    /// Will never be delivered.
    Dropped {
        /// The frame's id.
        id: FrameId,
        /// Why.
        reason: DropReason,
    },
}

impl SubmitOutcome {
    /// The frame's id.
    pub fn id(&self) -> FrameId {
        match *self {
            SubmitOutcome::Queued(id) | SubmitOutcome::Dropped { id, .. } => id,
        }
    }
    /// The drop reason, if dropped.
    pub fn dropped(&self) -> Option<DropReason> {
        match *self {
            SubmitOutcome::Queued(_) => None,
            SubmitOutcome::Dropped { reason, .. } => Some(reason),
        }
    }
}

/// When things happened to a delivered frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct Timing {
    /// Handed to the link (after clamping, see the module docs).
    pub sent: MissionTime,
    /// Its first bit left.
    pub tx_start: MissionTime,
    /// Its last bit left (pauses in blackouts included).
    pub tx_end: MissionTime,
    /// The one-way light time at `sent`.
    pub light_time_at_sent: MissionDuration,
    /// The one-way light time at `tx_end`: the one applied.
    pub light_time: MissionDuration,
    /// Extra delay of a reordered frame (zero otherwise).
    pub extra_delay: MissionDuration,
    /// Arrived: `max(tx_end + light_time, sent + light_time_at_sent) + extra_delay`.
    pub delivered: MissionTime,
}

/// A frame arriving at the far end.
#[derive(Clone, Debug, PartialEq)]
pub struct Delivery<P> {
    /// The frame's id (a duplicate has its original's id).
    pub id: FrameId,
    /// Which way it went.
    pub direction: Direction,
    /// Its priority.
    pub priority: Priority,
    /// Its size, bytes.
    pub size_bytes: u64,
    /// The caller's payload.
    pub payload: P,
    /// Its timings.
    pub timing: Timing,
    /// This is the extra copy of a duplicated frame.
    pub duplicate: bool,
}

/// A count of frames and their bytes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Tally {
    /// Frames.
    pub messages: u64,
    /// Bytes.
    pub bytes: u64,
}

impl Tally {
    fn add(&mut self, bytes: u64) {
        self.messages += 1;
        self.bytes += bytes;
    }
    fn remove(&mut self, bytes: u64) {
        self.messages -= 1;
        self.bytes -= bytes;
    }
}

impl std::ops::Add for Tally {
    type Output = Tally;
    fn add(self, o: Tally) -> Tally {
        Tally { messages: self.messages + o.messages, bytes: self.bytes + o.bytes }
    }
}

/// Counters of one direction, as of the latest time given to the model.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct DirectionStats {
    /// Every frame submitted (accepted or not).
    pub submitted: Tally,
    /// Frames delivered (returned by `poll`), duplicates not counted.
    pub delivered: Tally,
    /// Extra copies delivered.
    pub duplicated: Tally,
    /// Frames held back by a reordering delay.
    pub reordered: Tally,
    /// Refused: queue full.
    pub dropped_queue_full: Tally,
    /// Refused: larger than the queue.
    pub dropped_too_large: Tally,
    /// Lost in transit.
    pub dropped_loss: Tally,
    /// Waiting for transmission now (the queue depth; lost frames included).
    pub queued: Tally,
    /// In transmission or in flight, not yet returned by `poll` (copies included).
    pub in_flight: Tally,
    /// Submits whose `now` was earlier than the latest time seen (clamped).
    pub late_submits: u64,
    /// Frames are waiting and none will ever leave: the windows ran out (a
    /// finite list) before they, or a started transmission, could get through.
    pub stalled: bool,
}

impl DirectionStats {
    /// Every drop, whatever the reason.
    pub fn dropped(&self) -> Tally {
        self.dropped_queue_full + self.dropped_too_large + self.dropped_loss
    }
}

/// The link's counters, as of [`LinkStats::at`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct LinkStats {
    /// The latest mission time given to the model (`None` before the first call).
    pub at: Option<MissionTime>,
    /// The one-way light time at `at` (at the epoch before the first call).
    pub light_time: MissionDuration,
    /// Earth to Mars.
    pub uplink: DirectionStats,
    /// Mars to Earth.
    pub downlink: DirectionStats,
}

impl LinkStats {
    /// One direction's counters.
    pub fn direction(&self, d: Direction) -> &DirectionStats {
        match d {
            Direction::Uplink => &self.uplink,
            Direction::Downlink => &self.downlink,
        }
    }
}

/// The one-way light time over mission time, in microseconds.
#[derive(Clone, Debug, PartialEq)]
pub struct LightTime {
    /// `(mission time, light time)` points, strictly increasing in time (one point: constant).
    points: Vec<(i64, i64)>,
    step: bool,
}

impl LightTime {
    /// From a configuration (assumed validated: see [`LinkConfig::validate`]).
    pub fn from_config(c: &LightTimeConfig) -> Self {
        match c {
            LightTimeConfig::Constant { seconds } => {
                LightTime { points: vec![(0, MissionDuration::from_secs_f64(*seconds).0)], step: true }
            }
            LightTimeConfig::Schedule { interpolation, points } => {
                let mut pts: Vec<(i64, i64)> = Vec::with_capacity(points.len());
                for &(t, lt) in points {
                    let p = (MissionTime::from_secs_f64(t).0, MissionDuration::from_secs_f64(lt).0);
                    // Two points closer than a microsecond: the later one wins.
                    match pts.last_mut() {
                        Some(last) if last.0 >= p.0 => *last = (last.0, p.1),
                        _ => pts.push(p),
                    }
                }
                LightTime { points: pts, step: *interpolation == Interpolation::Step }
            }
        }
    }

    /// The light time at mission time `t`.
    pub fn at(&self, t: MissionTime) -> MissionDuration {
        let t = t.0;
        let i = self.points.partition_point(|p| p.0 <= t);
        if i == 0 {
            return MissionDuration(self.points[0].1);
        }
        let (t0, v0) = self.points[i - 1];
        if i == self.points.len() || self.step {
            return MissionDuration(v0);
        }
        let (t1, v1) = self.points[i];
        // t0 <= t < t1: exact integer interpolation.
        let v = v0 as i128 + (v1 - v0) as i128 * (t - t0) as i128 / (t1 - t0) as i128;
        MissionDuration(v as i64)
    }
}

/// When a transmitter may transmit, in microseconds.
#[derive(Clone, Debug, PartialEq)]
enum Contact {
    Always,
    Windows {
        /// `[open, close)`, sorted, not overlapping.
        windows: Vec<(i64, i64)>,
        /// Repeat period and the open time per period.
        period: Option<(i64, i64)>,
    },
}

impl Contact {
    fn from_config(c: Option<&ContactConfig>) -> Self {
        let Some(c) = c else { return Contact::Always };
        let windows: Vec<(i64, i64)> = c
            .windows
            .iter()
            .map(|&(o, cl)| (MissionTime::from_secs_f64(o).0, MissionTime::from_secs_f64(cl).0))
            .filter(|w| w.0 < w.1)
            .collect();
        let period = c.period_s.map(|p| {
            let p = MissionDuration::from_secs_f64(p).0.max(1);
            (p, windows.iter().map(|w| w.1 - w.0).sum::<i64>())
        });
        if windows.is_empty() {
            // Only sub-microsecond windows: never open.
            return Contact::Windows { windows, period: None };
        }
        Contact::Windows { windows, period }
    }

    /// The first window whose close is after `t`, as absolute `(open, close)`.
    fn window_after(&self, t: i64) -> Option<(i64, i64)> {
        match self {
            Contact::Always => Some((t, i64::MAX)),
            Contact::Windows { windows, period: None } => {
                let i = windows.partition_point(|w| w.1 <= t);
                windows.get(i).copied()
            }
            Contact::Windows { windows, period: Some((p, _)) } => {
                let base = t.div_euclid(*p) * p;
                let r = t - base;
                let i = windows.partition_point(|w| w.1 <= r);
                let (o, c, base) = match windows.get(i) {
                    Some(&(o, c)) => (o, c, base),
                    None => (windows[0].0, windows[0].1, base.saturating_add(*p)),
                };
                Some((base.saturating_add(o), base.saturating_add(c)))
            }
        }
    }

    /// The first instant at or after `t` at which the window is open.
    fn next_open(&self, t: i64) -> Option<i64> {
        self.window_after(t).map(|(o, _)| o.max(t))
    }

    /// When a transmission of `dur` open microseconds starting at the open
    /// instant `start` ends (pausing outside windows); `None` if the windows
    /// run out first.
    fn transmit_end(&self, start: i64, dur: i64) -> Option<i64> {
        let mut t = start;
        let mut rem = dur;
        loop {
            if let Contact::Windows { period: Some((p, open_per_period)), .. } = self
                && *open_per_period > 0
                && rem > 2 * open_per_period
            {
                // Skip whole periods: each holds exactly `open_per_period` of open time.
                let k = rem / open_per_period - 1;
                t = t.saturating_add(k.saturating_mul(*p));
                rem -= k * open_per_period;
            }
            let (o, c) = self.window_after(t)?;
            let s = o.max(t);
            if rem <= c.saturating_sub(s) {
                return Some(s + rem);
            }
            if c <= s {
                // The end of representable time: it never ends.
                return None;
            }
            rem -= c - s;
            t = c;
        }
    }
}

/// Why a model cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LinkModelError {
    /// The configuration is invalid.
    #[error(transparent)]
    Config(#[from] LinkConfigError),
}

#[derive(Debug)]
struct Queued<P> {
    id: FrameId,
    size: u64,
    sent: i64,
    /// `None`: lost in transit.
    payload: Option<P>,
    duplicate: bool,
    extra: i64,
}

#[derive(Debug)]
struct DirectionState<P> {
    dir: Direction,
    /// Bits per second (`None`: unlimited).
    bps: Option<f64>,
    cap_bytes: u64,
    cap_messages: u64,
    contact: Contact,
    loss: f64,
    duplicate: f64,
    reorder: f64,
    reorder_max_us: i64,
    rng: ChaCha8Rng,
    queues: [VecDeque<Queued<P>>; Priority::ALL.len()],
    /// The transmitter is free from this instant (`i64::MAX`: never again).
    free_at: i64,
    stats: DirectionStats,
}

impl<P> DirectionState<P> {
    fn new(dir: Direction, c: &DirectionConfig, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(1 + dir.index() as u64);
        DirectionState {
            dir,
            bps: match c.bandwidth_bps {
                Bandwidth::BitsPerSecond(bps) => Some(bps),
                Bandwidth::Unlimited => None,
            },
            cap_bytes: c.queue_capacity_bytes,
            cap_messages: c.queue_capacity_messages,
            contact: Contact::from_config(c.contact.as_ref()),
            loss: c.loss_probability,
            duplicate: c.duplicate_probability,
            reorder: c.reorder_probability,
            reorder_max_us: MissionDuration::from_secs_f64(c.reorder_max_delay_s).0.max(1),
            rng,
            queues: Priority::ALL.map(|_| VecDeque::new()),
            free_at: i64::MIN,
            stats: DirectionStats::default(),
        }
    }

    /// Transmission time of `size` bytes, `size * 8 / bps` seconds in
    /// microseconds, rounded up: exact for a whole number of bits per second;
    /// otherwise in `f64`, with a relative 1e-14 slack so that floating-point
    /// noise does not round an exact value up.
    fn tx_duration(&self, size: u64) -> i64 {
        let Some(bps) = self.bps else { return 0 };
        let d = if bps.fract() == 0.0 && bps < 2f64.powi(53) {
            (size as u128 * 8_000_000).div_ceil(bps as u128)
        } else {
            let x = size as f64 * 8e6 / bps;
            (x - 1e-14 * x).ceil() as u128
        };
        d.min(i64::MAX as u128) as i64
    }

    fn stats(&self) -> DirectionStats {
        DirectionStats { stalled: !self.is_empty() && self.next_decision().is_none(), ..self.stats }
    }

    fn is_empty(&self) -> bool {
        self.stats.queued.messages == 0
    }

    /// When the transmitter next takes a waiting frame (`None`: no frame
    /// waits, or never).
    fn next_decision(&self) -> Option<i64> {
        if self.is_empty() || self.free_at == i64::MAX {
            return None;
        }
        self.contact.next_open(self.free_at)
    }
}

/// A scheduled delivery, ordered by (delivery time, scheduling order).
#[derive(Debug)]
struct Pending<P> {
    key: (i64, u64),
    delivery: Delivery<P>,
}

impl<P> PartialEq for Pending<P> {
    fn eq(&self, o: &Self) -> bool {
        self.key == o.key
    }
}
impl<P> Eq for Pending<P> {}
impl<P> PartialOrd for Pending<P> {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl<P> Ord for Pending<P> {
    fn cmp(&self, o: &Self) -> Ordering {
        self.key.cmp(&o.key)
    }
}

/// The Earth-Mars link: both directions, one light time. See the module docs
/// for the exact semantics.
#[derive(Debug)]
pub struct LinkModel<P = Vec<u8>> {
    light: LightTime,
    dirs: [DirectionState<P>; 2],
    pending: BinaryHeap<Reverse<Pending<P>>>,
    /// The latest time given (`i64::MIN` before the first call).
    now: i64,
    next_id: u64,
    next_order: u64,
}

impl<P: Clone> LinkModel<P> {
    /// A model of the link `config` (validated here), with impairments drawn from `seed`.
    pub fn new(config: &LinkConfig, seed: u64) -> Result<Self, LinkModelError> {
        config.validate()?;
        Ok(LinkModel {
            light: LightTime::from_config(&config.light_time),
            dirs: [
                DirectionState::new(Direction::Uplink, &config.uplink, seed),
                DirectionState::new(Direction::Downlink, &config.downlink, seed),
            ],
            pending: BinaryHeap::new(),
            now: i64::MIN,
            next_id: 0,
            next_order: 0,
        })
    }

    /// Whether `direction`'s contact window is open at `t`.
    pub fn contact_open(&self, direction: Direction, t: MissionTime) -> bool {
        self.dirs[direction.index()].contact.window_after(t.0).is_some_and(|(open, close)| open <= t.0 && t.0 < close)
    }

    /// The one-way light time at `t`.
    pub fn light_time_at(&self, t: MissionTime) -> MissionDuration {
        self.light.at(t)
    }

    /// Hands `frame` to its direction's transmitter at mission time `now`.
    pub fn submit(&mut self, now: MissionTime, frame: Frame<P>) -> SubmitOutcome {
        let late = now.0 < self.now;
        let now = self.observe(now);
        let d = frame.direction.index();
        // Transmissions due up to `now` take the frames already waiting first
        // (both directions, so that the counters are as of `now`).
        self.advance_dir(0, now);
        self.advance_dir(1, now);
        let id = FrameId(self.next_id);
        self.next_id += 1;
        let st = &mut self.dirs[d];
        let size = frame.size_bytes;
        st.stats.submitted.add(size);
        if late {
            st.stats.late_submits += 1;
        }
        if size > st.cap_bytes {
            st.stats.dropped_too_large.add(size);
            return SubmitOutcome::Dropped { id, reason: DropReason::TooLarge };
        }
        if st.stats.queued.messages >= st.cap_messages || st.stats.queued.bytes + size > st.cap_bytes {
            st.stats.dropped_queue_full.add(size);
            return SubmitOutcome::Dropped { id, reason: DropReason::QueueFull };
        }
        let lost = st.loss > 0.0 && st.rng.random::<f64>() < st.loss;
        let duplicate = !lost && st.duplicate > 0.0 && st.rng.random::<f64>() < st.duplicate;
        let extra = if !lost && st.reorder > 0.0 && st.rng.random::<f64>() < st.reorder {
            st.stats.reordered.add(size);
            st.rng.random_range(1..=st.reorder_max_us)
        } else {
            0
        };
        if st.is_empty() {
            // An idle transmitter cannot have started this frame before it was sent.
            st.free_at = st.free_at.max(now);
        }
        st.stats.queued.add(size);
        st.queues[frame.priority.rank()].push_back(Queued {
            id,
            size,
            sent: now,
            payload: if lost { None } else { Some(frame.payload) },
            duplicate,
            extra,
        });
        self.advance_dir(d, now);
        if lost {
            self.dirs[d].stats.dropped_loss.add(size);
            SubmitOutcome::Dropped { id, reason: DropReason::Loss }
        } else {
            SubmitOutcome::Queued(id)
        }
    }

    /// Every frame delivered at or before `now` not returned yet, in delivery order.
    pub fn poll(&mut self, now: MissionTime) -> Vec<Delivery<P>> {
        let mut out = Vec::new();
        self.poll_into(now, &mut out);
        out
    }

    /// [`LinkModel::poll`], appending to `out` (saves an allocation per call).
    pub fn poll_into(&mut self, now: MissionTime, out: &mut Vec<Delivery<P>>) {
        let now = self.observe(now);
        self.advance_dir(0, now);
        self.advance_dir(1, now);
        while let Some(Reverse(top)) = self.pending.peek() {
            if top.key.0 > now {
                break;
            }
            let Some(Reverse(p)) = self.pending.pop() else { break };
            let st = &mut self.dirs[p.delivery.direction.index()].stats;
            st.in_flight.remove(p.delivery.size_bytes);
            if p.delivery.duplicate {
                st.duplicated.add(p.delivery.size_bytes);
            } else {
                st.delivered.add(p.delivery.size_bytes);
            }
            out.push(p.delivery);
        }
    }

    /// The next mission time at which something happens: a delivery, or a
    /// transmitter taking a waiting frame. `None`: nothing will happen until a
    /// new frame is submitted.
    pub fn next_event(&self) -> Option<MissionTime> {
        let deliveries = self.pending.peek().map(|Reverse(p)| p.key.0);
        let decisions = self.dirs.iter().filter_map(|d| d.next_decision());
        deliveries.into_iter().chain(decisions).min().map(MissionTime)
    }

    /// The counters, as of the latest time given.
    pub fn stats(&self) -> LinkStats {
        let at = (self.now != i64::MIN).then_some(MissionTime(self.now));
        LinkStats {
            at,
            light_time: self.light.at(at.unwrap_or(MissionTime::EPOCH)),
            uplink: self.dirs[0].stats(),
            downlink: self.dirs[1].stats(),
        }
    }

    fn observe(&mut self, now: MissionTime) -> i64 {
        self.now = self.now.max(now.0);
        self.now
    }

    /// Makes every transmission decision of direction `d` due at or before `now`.
    fn advance_dir(&mut self, d: usize, now: i64) {
        loop {
            let st = &mut self.dirs[d];
            let Some(start) = st.next_decision() else { return };
            if start > now {
                return;
            }
            let Some(q) = st.queues.iter().position(|q| !q.is_empty()) else { return };
            let size = st.queues[q][0].size;
            let Some(end) = st.contact.transmit_end(start, st.tx_duration(size)) else {
                // The windows run out before this frame could finish: it and
                // everything behind it wait for good.
                st.free_at = i64::MAX;
                return;
            };
            let Some(f) = st.queues[q].pop_front() else { return };
            debug_assert!(f.sent <= start, "a frame was taken before it was sent");
            st.stats.queued.remove(f.size);
            st.free_at = end;
            let Some(payload) = f.payload else { continue };
            let light_time = self.light.at(MissionTime(end));
            let light_time_at_sent = self.light.at(MissionTime(f.sent));
            let base = end.saturating_add(light_time.0).max(f.sent.saturating_add(light_time_at_sent.0));
            let delivered = base.saturating_add(f.extra);
            let delivery = Delivery {
                id: f.id,
                direction: st.dir,
                priority: Priority::ALL[q],
                size_bytes: f.size,
                payload,
                timing: Timing {
                    sent: MissionTime(f.sent),
                    tx_start: MissionTime(start),
                    tx_end: MissionTime(end),
                    light_time_at_sent,
                    light_time,
                    extra_delay: MissionDuration(f.extra),
                    delivered: MissionTime(delivered),
                },
                duplicate: false,
            };
            if f.duplicate {
                st.stats.in_flight.add(f.size);
                let copy = Delivery { duplicate: true, ..delivery.clone() };
                self.pending.push(Reverse(Pending { key: (delivered, self.next_order + 1), delivery: copy }));
            }
            let st = &mut self.dirs[d];
            st.stats.in_flight.add(f.size);
            self.pending.push(Reverse(Pending { key: (delivered, self.next_order), delivery }));
            self.next_order += 2;
        }
    }
}

/// When a frame of `size_bytes`, handed to `direction`'s transmitter at `sent` with
/// `priority`, would be delivered if it were alone on the link and nothing were lost:
/// the bandwidth, the contact windows and the light time of `config`, with no
/// impairments and no other traffic. What an operator checks before an upload
/// ("does this reach the rover before the mission's deadline?"). `Ok(None)`: the
/// frame is larger than the queue could ever hold.
pub fn delivery_if_alone(
    config: &LinkConfig,
    direction: Direction,
    priority: Priority,
    sent: MissionTime,
    size_bytes: u64,
) -> Result<Option<MissionTime>, LinkModelError> {
    let mut quiet = config.clone();
    for d in [&mut quiet.uplink, &mut quiet.downlink] {
        d.loss_probability = 0.0;
        d.duplicate_probability = 0.0;
        d.reorder_probability = 0.0;
    }
    let mut model = LinkModel::<()>::new(&quiet, 0)?;
    if model.submit(sent, Frame { direction, priority, size_bytes, payload: () }).dropped().is_some() {
        return Ok(None);
    }
    // Every event moves the frame on (taken by the transmitter, then delivered);
    // a contact window schedule always opens again, so this ends.
    while let Some(t) = model.next_event() {
        if let Some(d) = model.poll(t).into_iter().next() {
            return Ok(Some(d.timing.delivered));
        }
    }
    Ok(None)
}

/// A direction's contact window at `t`: the one open at `t`, or else the next
/// one to open; `None` when no window is left (windows that happen once, all
/// closed). `close` is `None` for a direction with no windows (always open).
/// The same schedule the link model transmits by, read from the same
/// configuration: what an operator's console shows as the next contact.
pub fn contact_window(direction: &DirectionConfig, t: MissionTime) -> Option<ContactWindow> {
    if direction.contact.is_none() {
        return Some(ContactWindow { open: t, close: None });
    }
    let (open, close) = Contact::from_config(direction.contact.as_ref()).window_after(t.0)?;
    Some(ContactWindow { open: MissionTime(open), close: (close < i64::MAX).then_some(MissionTime(close)) })
}

/// A contact window, as [`contact_window`] gives it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct ContactWindow {
    /// When it opens (or opened, if it is open at `t`; `t` itself for a direction always open).
    pub open: MissionTime,
    /// When it closes (`None`: never).
    pub close: Option<MissionTime>,
}

impl ContactWindow {
    /// Whether it is open at `t`.
    pub fn is_open(&self, t: MissionTime) -> bool {
        self.open <= t && self.close.is_none_or(|c| t < c)
    }
}

#[cfg(test)]
mod tests;
