//! The mission clock: one scaled clock shared by every process of a run.
//!
//! Mission time is counted in whole microseconds from the mission epoch
//! ([`MissionTime`]). A run's processes all receive the same [`ClockConfig`]
//! (the wall-clock instant, in Unix microseconds, at which mission time was
//! `start`, and the time scale), so they agree on mission time without talking
//! to each other: at 100x, a 20-minute light time takes 12 s of wall time.
//!
//! Nothing else in the workspace reads the wall clock: code takes a
//! `&dyn Clock` (or a concrete clock) and asks it. Tests use [`ManualClock`],
//! which only moves when told to.
//!
//! Invariant: this is the only crate that calls `SystemTime::now` /
//! `Instant::now` (enforced by `clippy.toml`'s `disallowed-methods`).

use std::fmt;
use std::ops::{Add, AddAssign, Sub};
use std::sync::Arc;
use std::sync::atomic::{AtomicI64, Ordering};

use serde::{Deserialize, Serialize};

mod stopwatch;
pub use stopwatch::Stopwatch;

/// A duration of mission time, in microseconds (may be negative).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct MissionDuration(pub i64);

impl MissionDuration {
    /// Zero.
    pub const ZERO: MissionDuration = MissionDuration(0);

    /// From seconds (rounded to the nearest microsecond).
    pub fn from_secs_f64(s: f64) -> Self {
        MissionDuration((s * 1e6).round() as i64)
    }
    /// From whole milliseconds.
    pub const fn from_millis(ms: i64) -> Self {
        MissionDuration(ms * 1000)
    }
    /// From whole seconds.
    pub const fn from_secs(s: i64) -> Self {
        MissionDuration(s * 1_000_000)
    }
    /// In seconds.
    pub fn as_secs_f64(self) -> f64 {
        self.0 as f64 / 1e6
    }
    /// In microseconds.
    pub const fn as_micros(self) -> i64 {
        self.0
    }
}

impl Add for MissionDuration {
    type Output = MissionDuration;
    fn add(self, rhs: Self) -> Self {
        MissionDuration(self.0 + rhs.0)
    }
}

/// An instant of mission time: microseconds since the mission epoch.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct MissionTime(pub i64);

impl MissionTime {
    /// The mission epoch.
    pub const EPOCH: MissionTime = MissionTime(0);

    /// From seconds since the epoch (rounded to the nearest microsecond).
    pub fn from_secs_f64(s: f64) -> Self {
        MissionTime((s * 1e6).round() as i64)
    }
    /// Seconds since the epoch.
    pub fn as_secs_f64(self) -> f64 {
        self.0 as f64 / 1e6
    }
    /// Microseconds since the epoch.
    pub const fn as_micros(self) -> i64 {
        self.0
    }
    /// `self - earlier`, saturating at zero.
    pub fn saturating_since(self, earlier: MissionTime) -> MissionDuration {
        MissionDuration((self.0 - earlier.0).max(0))
    }
}

impl Add<MissionDuration> for MissionTime {
    type Output = MissionTime;
    fn add(self, rhs: MissionDuration) -> MissionTime {
        MissionTime(self.0 + rhs.0)
    }
}

impl AddAssign<MissionDuration> for MissionTime {
    fn add_assign(&mut self, rhs: MissionDuration) {
        self.0 += rhs.0;
    }
}

impl Sub for MissionTime {
    type Output = MissionDuration;
    fn sub(self, rhs: MissionTime) -> MissionDuration {
        MissionDuration(self.0 - rhs.0)
    }
}

impl fmt::Display for MissionTime {
    /// `T+HH:MM:SS.mmm` (negative times as `T-...`).
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let sign = if self.0 < 0 { '-' } else { '+' };
        let us = self.0.unsigned_abs();
        let ms = (us / 1000) % 1000;
        let s = us / 1_000_000;
        write!(f, "T{sign}{:02}:{:02}:{:02}.{ms:03}", s / 3600, (s / 60) % 60, s % 60)
    }
}

/// What every process of a run needs to agree on mission time.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClockConfig {
    /// Wall-clock instant (Unix time, microseconds) at which mission time was `start`.
    pub epoch_unix_us: i64,
    /// Mission time at `epoch_unix_us`.
    #[serde(default)]
    pub start: MissionTime,
    /// Mission seconds per wall second (1.0 = real time; 100.0 = a 20-minute light time in 12 s).
    pub scale: f64,
}

/// Why a clock configuration is refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ClockError {
    /// The time scale is not a finite number above zero.
    #[error("clock.scale must be a finite number > 0 (got {0})")]
    BadScale(f64),
}

impl ClockConfig {
    /// Checks the configuration.
    pub fn validate(&self) -> Result<(), ClockError> {
        if !(self.scale.is_finite() && self.scale > 0.0) {
            return Err(ClockError::BadScale(self.scale));
        }
        Ok(())
    }

    /// A configuration whose mission epoch is the current wall-clock instant
    /// plus `lead` wall seconds (so that processes started now share it).
    pub fn starting_now(scale: f64, lead_wall_s: f64) -> Self {
        ClockConfig { epoch_unix_us: unix_now_us() + (lead_wall_s * 1e6) as i64, start: MissionTime::EPOCH, scale }
    }
}

/// A source of mission time.
pub trait Clock: Send + Sync + fmt::Debug {
    /// The current mission time.
    fn now(&self) -> MissionTime;
    /// How many mission seconds pass per wall second.
    fn scale(&self) -> f64;
    /// The wall-clock duration until mission time `t` (zero if it has passed).
    fn wall_until(&self, t: MissionTime) -> std::time::Duration {
        let dt = (t - self.now()).as_secs_f64() / self.scale();
        if dt > 0.0 { std::time::Duration::from_secs_f64(dt) } else { std::time::Duration::ZERO }
    }
}

/// A clock shared as a trait object.
pub type SharedClock = Arc<dyn Clock>;

/// The wall-clock-driven mission clock of a run.
#[derive(Clone, Debug)]
pub struct ScaledClock {
    config: ClockConfig,
}

impl ScaledClock {
    /// A clock following `config`.
    pub fn new(config: ClockConfig) -> Result<Self, ClockError> {
        config.validate()?;
        Ok(ScaledClock { config })
    }
    /// The configuration it follows.
    pub fn config(&self) -> ClockConfig {
        self.config
    }
}

impl Clock for ScaledClock {
    fn now(&self) -> MissionTime {
        let wall_us = unix_now_us() - self.config.epoch_unix_us;
        let mission_us = (wall_us as f64 * self.config.scale).round() as i64;
        MissionTime(self.config.start.0 + mission_us)
    }
    fn scale(&self) -> f64 {
        self.config.scale
    }
}

/// A clock that moves only when told to: for tests and replays.
#[derive(Debug, Default)]
pub struct ManualClock {
    now_us: AtomicI64,
}

impl ManualClock {
    /// A manual clock at `t`.
    pub fn new(t: MissionTime) -> Self {
        ManualClock { now_us: AtomicI64::new(t.0) }
    }
    /// Sets the time.
    pub fn set(&self, t: MissionTime) {
        self.now_us.store(t.0, Ordering::SeqCst);
    }
    /// Moves the time forward by `d`.
    pub fn advance(&self, d: MissionDuration) {
        self.now_us.fetch_add(d.0, Ordering::SeqCst);
    }
}

impl Clock for ManualClock {
    fn now(&self) -> MissionTime {
        MissionTime(self.now_us.load(Ordering::SeqCst))
    }
    fn scale(&self) -> f64 {
        1.0
    }
}

/// A periodic deadline on mission time: telemetry, heartbeats, statistics.
///
/// The first occurrence is at `first`; after each one the next is the first
/// multiple of `period` after `first` that lies strictly after the time it was
/// taken at, so a loop that wakes late skips the missed occurrences instead of
/// firing them in a burst. A period of zero or less fires at every call.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Periodic {
    next: MissionTime,
    period: MissionDuration,
}

impl Periodic {
    /// Occurrences at `first`, `first + period`, ...
    pub fn new(first: MissionTime, period: MissionDuration) -> Self {
        Periodic { next: first, period }
    }

    /// The next occurrence.
    pub fn next(&self) -> MissionTime {
        self.next
    }

    /// Whether an occurrence is due at `now`; if so, moves past `now`.
    pub fn take(&mut self, now: MissionTime) -> bool {
        if now < self.next {
            return false;
        }
        if self.period.0 <= 0 {
            return true;
        }
        let missed = (now - self.next).0 / self.period.0 + 1;
        self.next += MissionDuration(missed * self.period.0);
        true
    }
}

/// Unix time in microseconds: the one wall-clock read of the workspace.
#[allow(clippy::disallowed_methods)]
pub fn unix_now_us() -> i64 {
    match std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH) {
        Ok(d) => d.as_micros() as i64,
        Err(e) => -(e.duration().as_micros() as i64),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn display_formats_mission_time() {
        assert_eq!(MissionTime::from_secs_f64(3723.5).to_string(), "T+01:02:03.500");
        assert_eq!(MissionTime::from_secs_f64(-1.0).to_string(), "T-00:00:01.000");
    }

    #[test]
    fn scaled_clock_runs_at_its_scale() {
        let cfg = ClockConfig { epoch_unix_us: unix_now_us() - 2_000_000, start: MissionTime::EPOCH, scale: 100.0 };
        let c = ScaledClock::new(cfg).unwrap();
        let t = c.now().as_secs_f64();
        // Two wall seconds ago at 100x: about 200 mission seconds (allow for a slow machine).
        assert!((200.0..260.0).contains(&t), "mission time {t}");
    }

    #[test]
    fn bad_scale_is_refused() {
        let cfg = ClockConfig { epoch_unix_us: 0, start: MissionTime::EPOCH, scale: 0.0 };
        assert_eq!(ScaledClock::new(cfg).unwrap_err(), ClockError::BadScale(0.0));
        assert!(ClockConfig { scale: f64::NAN, ..cfg }.validate().is_err());
    }

    #[test]
    fn manual_clock_moves_only_when_told() {
        let c = ManualClock::new(MissionTime::from_secs_f64(10.0));
        assert_eq!(c.now(), MissionTime::from_secs_f64(10.0));
        c.advance(MissionDuration::from_secs(5));
        assert_eq!(c.now().as_secs_f64(), 15.0);
        assert_eq!(c.wall_until(MissionTime::from_secs_f64(20.0)), std::time::Duration::from_secs(5));
    }

    #[test]
    fn periodic_fires_once_per_period_and_skips_missed_occurrences() {
        let s = MissionTime::from_secs_f64;
        let mut p = Periodic::new(s(10.0), MissionDuration::from_secs(60));
        assert!(!p.take(s(9.9)));
        assert!(p.take(s(10.0)));
        assert_eq!(p.next(), s(70.0));
        assert!(!p.take(s(69.0)));
        // Woken 2.5 periods late: one occurrence, the next is after now.
        assert!(p.take(s(200.0)));
        assert_eq!(p.next(), s(250.0));
        assert!(!p.take(s(200.0)));
        let mut every = Periodic::new(s(0.0), MissionDuration::ZERO);
        assert!(every.take(s(1.0)) && every.take(s(1.0)));
    }

    proptest::proptest! {
        #[test]
        fn time_arithmetic_round_trips(a in -1_000_000_000i64..1_000_000_000, d in -1_000_000_000i64..1_000_000_000) {
            let t = MissionTime(a) + MissionDuration(d);
            proptest::prop_assert_eq!(t - MissionTime(a), MissionDuration(d));
        }
    }
}
