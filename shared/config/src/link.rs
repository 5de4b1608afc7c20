//! The link emulator configuration: light time, bandwidth, queues, contact
//! windows and seeded impairments, as written in the `[link]` table of a
//! scenario file.
//!
//! All times in the file are plain `f64` **mission seconds** (instants since the
//! mission epoch, durations in seconds); the link model (`vap_link::model`)
//! converts them to whole-microsecond [`vap_clock::MissionTime`]s.
//!
//! ```toml
//! [link]
//! allow_unphysical_light_time = false   # default; true permits 0..3 min and > 22.3 min
//!
//! [link.light_time]                     # default: constant 180 s
//! kind = "schedule"                     # or: kind = "constant", seconds = 480.0
//! interpolation = "linear"              # or "step"
//! points = [[0.0, 480.0], [86400.0, 486.0]]   # [mission_time_s, light_time_s]
//!
//! [link.uplink]                         # Earth to Mars
//! bandwidth_bps = 2000.0                # bits per second, or "unlimited"
//! queue_capacity_bytes = 67108864
//! queue_capacity_messages = 100000
//! loss_probability = 0.0
//! duplicate_probability = 0.0
//! reorder_probability = 0.0
//! reorder_max_delay_s = 5.0
//!
//! [link.downlink]                       # Mars to Earth
//! bandwidth_bps = 32000.0
//! contact = { windows = [[0.0, 3600.0], [7200.0, 10800.0]], period_s = 88775.0 }
//!
//! [link.orbiter]                        # Mars to Earth, the orbiter's own products
//! bandwidth_bps = 2000000.0             # its relay link: same fields as a direction
//! ```
//!
//! Every table and field is optional (defaults below); unknown fields are
//! refused. [`LinkConfig::validate`] names the offending field by its path from
//! `link`, e.g. `link.uplink.bandwidth_bps must be > 0 (got 0)`.

use serde::{Deserialize, Serialize};

/// Shortest real one-way Earth-Mars light time, seconds (3.0 min, near closest approach).
pub const MIN_PHYSICAL_LIGHT_TIME_S: f64 = 180.0;
/// Longest real one-way Earth-Mars light time, seconds (22.3 min, near superior conjunction).
pub const MAX_PHYSICAL_LIGHT_TIME_S: f64 = 1338.0;

/// A direction of the link (the protocol's: one type for the keys, the model and the records).
pub use vap_protocol::keys::Direction;

/// The `[link]` table of a scenario.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkConfig {
    /// One-way light time (the same both ways). Default: constant 180 s.
    #[serde(default)]
    pub light_time: LightTimeConfig,
    /// Permit light times outside the real 3.0 to 22.3 minute range (any value
    /// >= 0, including zero delay), for tests and benchmarks. Default: false.
    #[serde(default)]
    pub allow_unphysical_light_time: bool,
    /// Earth to Mars. Default: [`DirectionConfig::default_uplink`].
    #[serde(default = "DirectionConfig::default_uplink")]
    pub uplink: DirectionConfig,
    /// Mars to Earth. Default: [`DirectionConfig::default_downlink`].
    #[serde(default = "DirectionConfig::default_downlink")]
    pub downlink: DirectionConfig,
    /// Mars to Earth for the orbiter's own products (its stereo images): the
    /// orbiter's relay link, with its own transmitter, bandwidth, queue and
    /// windows, and the same light time. Default: [`DirectionConfig::default_orbiter`].
    #[serde(default = "DirectionConfig::default_orbiter")]
    pub orbiter: DirectionConfig,
}

impl Default for LinkConfig {
    fn default() -> Self {
        LinkConfig {
            light_time: LightTimeConfig::default(),
            allow_unphysical_light_time: false,
            uplink: DirectionConfig::default_uplink(),
            downlink: DirectionConfig::default_downlink(),
            orbiter: DirectionConfig::default_orbiter(),
        }
    }
}

/// The one-way light time over mission time.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum LightTimeConfig {
    /// The same light time at every mission time.
    Constant {
        /// One-way light time, seconds.
        seconds: f64,
    },
    /// A schedule of `[mission_time_s, light_time_s]` points, strictly
    /// increasing in mission time. Before the first point the first value
    /// holds, after the last point the last value holds; in between the
    /// light time follows `interpolation`.
    Schedule {
        /// How the light time goes from one point to the next. Default: linear.
        #[serde(default)]
        interpolation: Interpolation,
        /// `[mission_time_s, light_time_s]` pairs.
        points: Vec<(f64, f64)>,
    },
}

impl Default for LightTimeConfig {
    fn default() -> Self {
        LightTimeConfig::Constant { seconds: MIN_PHYSICAL_LIGHT_TIME_S }
    }
}

/// Interpolation between the points of a light-time schedule.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Interpolation {
    /// Piecewise-linear between consecutive points (the real light time varies smoothly).
    #[default]
    Linear,
    /// Each point's value holds from its mission time until the next point.
    Step,
}

/// A direction's bandwidth: bits per second, or no limit.
///
/// In the file: a number (`bandwidth_bps = 32000.0`) or the string
/// `"unlimited"` (transmission takes no time).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Bandwidth {
    /// Bits per second (validated > 0 and finite).
    BitsPerSecond(f64),
    /// No serialisation delay.
    Unlimited,
}

impl Serialize for Bandwidth {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match *self {
            Bandwidth::BitsPerSecond(bps) => s.serialize_f64(bps),
            Bandwidth::Unlimited => s.serialize_str("unlimited"),
        }
    }
}

impl<'de> Deserialize<'de> for Bandwidth {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = Bandwidth;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("bits per second (a number > 0) or \"unlimited\"")
            }
            fn visit_f64<E: serde::de::Error>(self, v: f64) -> Result<Bandwidth, E> {
                Ok(Bandwidth::BitsPerSecond(v))
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<Bandwidth, E> {
                Ok(Bandwidth::BitsPerSecond(v as f64))
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<Bandwidth, E> {
                Ok(Bandwidth::BitsPerSecond(v as f64))
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<Bandwidth, E> {
                if v == "unlimited" {
                    Ok(Bandwidth::Unlimited)
                } else {
                    Err(E::invalid_value(serde::de::Unexpected::Str(v), &self))
                }
            }
        }
        d.deserialize_any(V)
    }
}

/// When a direction can transmit.
///
/// `windows` are `[open_s, close_s)` intervals of mission time, sorted and not
/// overlapping (one may close where the next opens). Without `period_s` they
/// happen once; after the last one closes the direction never transmits again.
/// With `period_s` every window lies within `[0, period_s]` and the pattern
/// repeats every `period_s` seconds from the mission epoch (in both
/// directions of time), e.g. one pass per sol with `period_s = 88775.0`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContactConfig {
    /// `[open_s, close_s)` pairs, mission seconds.
    pub windows: Vec<(f64, f64)>,
    /// Repeat the windows with this period, seconds.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub period_s: Option<f64>,
}

/// One direction of the link.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DirectionConfig {
    /// Transmission rate. A frame of `n` bytes takes `n * 8 / bandwidth_bps` seconds.
    pub bandwidth_bps: Bandwidth,
    /// Most bytes waiting for transmission (the frame being transmitted has
    /// left the queue). Default 64 MiB.
    #[serde(default = "default_queue_bytes")]
    pub queue_capacity_bytes: u64,
    /// Most frames waiting for transmission. Default 100 000.
    #[serde(default = "default_queue_messages")]
    pub queue_capacity_messages: u64,
    /// Contact windows; absent: always open.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub contact: Option<ContactConfig>,
    /// Probability that a frame is lost in transit (it still uses its
    /// transmission time). Default 0.
    #[serde(default)]
    pub loss_probability: f64,
    /// Probability that a delivered frame is delivered twice. Default 0.
    #[serde(default)]
    pub duplicate_probability: f64,
    /// Probability that a frame is held back by an extra delay drawn uniformly
    /// in `(0, reorder_max_delay_s]`, so later frames may overtake it. Default 0.
    #[serde(default)]
    pub reorder_probability: f64,
    /// Largest extra delay of a reordered frame, seconds. Default 5.
    #[serde(default = "default_reorder_max_delay_s")]
    pub reorder_max_delay_s: f64,
}

fn default_queue_bytes() -> u64 {
    64 * 1024 * 1024
}
fn default_queue_messages() -> u64 {
    100_000
}
fn default_reorder_max_delay_s() -> f64 {
    5.0
}

impl DirectionConfig {
    /// A direction with the given bandwidth and every other field at its default.
    pub fn with_bandwidth(bandwidth_bps: Bandwidth) -> Self {
        DirectionConfig {
            bandwidth_bps,
            queue_capacity_bytes: default_queue_bytes(),
            queue_capacity_messages: default_queue_messages(),
            contact: None,
            loss_probability: 0.0,
            duplicate_probability: 0.0,
            reorder_probability: 0.0,
            reorder_max_delay_s: default_reorder_max_delay_s(),
        }
    }
    /// The orbiter relay's default: 2 Mbit/s (an orbiter's own high-gain link), always open.
    pub fn default_orbiter() -> Self {
        Self::with_bandwidth(Bandwidth::BitsPerSecond(2_000_000.0))
    }

    /// Default uplink: 2 kbit/s (the order of a direct-from-Earth command uplink), always open.
    pub fn default_uplink() -> Self {
        Self::with_bandwidth(Bandwidth::BitsPerSecond(2_000.0))
    }
    /// Default downlink: 32 kbit/s, always open.
    pub fn default_downlink() -> Self {
        Self::with_bandwidth(Bandwidth::BitsPerSecond(32_000.0))
    }
}

/// Why a link configuration is refused. Every variant names the field by its
/// path from `link` (`link.downlink.contact.windows[1]`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LinkConfigError {
    /// A value that must be a finite number above zero.
    #[error("{field} must be > 0 (got {value})")]
    NotPositive {
        /// Field path.
        field: String,
        /// The value found.
        value: f64,
    },
    /// A value outside its range (or not finite).
    #[error("{field} must be a finite number within [{min}, {max}] (got {value})")]
    OutOfRange {
        /// Field path.
        field: String,
        /// The value found.
        value: f64,
        /// Smallest allowed.
        min: f64,
        /// Largest allowed.
        max: f64,
    },
    /// A light time outside the real range, without the opt-out.
    #[error(
        "{field} = {value} s is outside the real one-way light time range \
         [{MIN_PHYSICAL_LIGHT_TIME_S}, {MAX_PHYSICAL_LIGHT_TIME_S}] s (3.0 to 22.3 min); \
         set link.allow_unphysical_light_time = true to allow it"
    )]
    UnphysicalLightTime {
        /// Field path.
        field: String,
        /// The value found, seconds.
        value: f64,
    },
    /// Any other problem with a field.
    #[error("{field} {problem}")]
    Invalid {
        /// Field path.
        field: String,
        /// What is wrong.
        problem: String,
    },
}

impl LinkConfigError {
    /// The path of the offending field, from `link`.
    pub fn field(&self) -> &str {
        match self {
            LinkConfigError::NotPositive { field, .. }
            | LinkConfigError::OutOfRange { field, .. }
            | LinkConfigError::UnphysicalLightTime { field, .. }
            | LinkConfigError::Invalid { field, .. } => field,
        }
    }
}

impl LinkConfig {
    /// The configuration of one direction.
    pub fn direction(&self, d: Direction) -> &DirectionConfig {
        match d {
            Direction::Uplink => &self.uplink,
            Direction::Downlink => &self.downlink,
        }
    }

    /// Checks every field; the first problem found is returned.
    pub fn validate(&self) -> Result<(), LinkConfigError> {
        self.validate_light_time()?;
        for d in Direction::ALL {
            self.direction(d).validate(&format!("link.{}", d.name()))?;
        }
        self.orbiter.validate("link.orbiter")?;
        Ok(())
    }

    fn check_light_time(&self, field: String, value: f64) -> Result<(), LinkConfigError> {
        if !value.is_finite() || value < 0.0 {
            return Err(LinkConfigError::OutOfRange { field, value, min: 0.0, max: f64::MAX });
        }
        if !self.allow_unphysical_light_time
            && !(MIN_PHYSICAL_LIGHT_TIME_S..=MAX_PHYSICAL_LIGHT_TIME_S).contains(&value)
        {
            return Err(LinkConfigError::UnphysicalLightTime { field, value });
        }
        Ok(())
    }

    fn validate_light_time(&self) -> Result<(), LinkConfigError> {
        match &self.light_time {
            LightTimeConfig::Constant { seconds } => self.check_light_time("link.light_time.seconds".into(), *seconds),
            LightTimeConfig::Schedule { points, .. } => {
                if points.is_empty() {
                    return Err(LinkConfigError::Invalid {
                        field: "link.light_time.points".into(),
                        problem: "must hold at least one [mission_time_s, light_time_s] point".into(),
                    });
                }
                for (i, &(t, lt)) in points.iter().enumerate() {
                    if !t.is_finite() {
                        return Err(LinkConfigError::Invalid {
                            field: format!("link.light_time.points[{i}][0]"),
                            problem: format!("mission time must be finite (got {t})"),
                        });
                    }
                    if i > 0 && t <= points[i - 1].0 {
                        return Err(LinkConfigError::Invalid {
                            field: format!("link.light_time.points[{i}][0]"),
                            problem: format!(
                                "mission times must be strictly increasing (got {t} after {})",
                                points[i - 1].0
                            ),
                        });
                    }
                    self.check_light_time(format!("link.light_time.points[{i}][1]"), lt)?;
                }
                Ok(())
            }
        }
    }
}

impl DirectionConfig {
    /// Checks the fields, naming them under `prefix` (e.g. `link.uplink`).
    pub fn validate(&self, prefix: &str) -> Result<(), LinkConfigError> {
        if let Bandwidth::BitsPerSecond(bps) = self.bandwidth_bps
            && !(bps.is_finite() && bps > 0.0)
        {
            return Err(LinkConfigError::NotPositive { field: format!("{prefix}.bandwidth_bps"), value: bps });
        }
        if self.queue_capacity_bytes == 0 {
            return Err(LinkConfigError::NotPositive { field: format!("{prefix}.queue_capacity_bytes"), value: 0.0 });
        }
        if self.queue_capacity_messages == 0 {
            return Err(LinkConfigError::NotPositive {
                field: format!("{prefix}.queue_capacity_messages"),
                value: 0.0,
            });
        }
        for (name, p) in [
            ("loss_probability", self.loss_probability),
            ("duplicate_probability", self.duplicate_probability),
            ("reorder_probability", self.reorder_probability),
        ] {
            if !(0.0..=1.0).contains(&p) {
                return Err(LinkConfigError::OutOfRange {
                    field: format!("{prefix}.{name}"),
                    value: p,
                    min: 0.0,
                    max: 1.0,
                });
            }
        }
        let d = self.reorder_max_delay_s;
        if !(d.is_finite() && d > 0.0) {
            return Err(LinkConfigError::NotPositive { field: format!("{prefix}.reorder_max_delay_s"), value: d });
        }
        if let Some(c) = &self.contact {
            c.validate(&format!("{prefix}.contact"))?;
        }
        Ok(())
    }
}

impl ContactConfig {
    /// Checks the windows, naming them under `prefix` (e.g. `link.uplink.contact`).
    pub fn validate(&self, prefix: &str) -> Result<(), LinkConfigError> {
        if let Some(p) = self.period_s
            && !(p.is_finite() && p > 0.0)
        {
            return Err(LinkConfigError::NotPositive { field: format!("{prefix}.period_s"), value: p });
        }
        if self.windows.is_empty() {
            return Err(LinkConfigError::Invalid {
                field: format!("{prefix}.windows"),
                problem: "must hold at least one [open_s, close_s) window (omit `contact` for always open)".into(),
            });
        }
        for (i, &(open, close)) in self.windows.iter().enumerate() {
            let field = format!("{prefix}.windows[{i}]");
            if !(open.is_finite() && close.is_finite()) {
                return Err(LinkConfigError::Invalid {
                    field,
                    problem: format!("must hold finite times (got [{open}, {close}])"),
                });
            }
            if open >= close {
                return Err(LinkConfigError::Invalid {
                    field,
                    problem: format!("must open before it closes (got [{open}, {close}])"),
                });
            }
            if i > 0 && open < self.windows[i - 1].1 {
                return Err(LinkConfigError::Invalid {
                    field,
                    problem: format!(
                        "must open at or after the previous window closes (opens {open}, previous closes {})",
                        self.windows[i - 1].1
                    ),
                });
            }
            if let Some(p) = self.period_s
                && (open < 0.0 || close > p)
            {
                return Err(LinkConfigError::Invalid {
                    field,
                    problem: format!("must lie within [0, period_s = {p}] (got [{open}, {close}])"),
                });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Result<LinkConfig, toml::de::Error> {
        toml::from_str(s)
    }

    #[test]
    fn empty_table_gives_defaults() {
        let c = parse("").unwrap();
        assert_eq!(c, LinkConfig::default());
        c.validate().unwrap();
        assert_eq!(c.light_time, LightTimeConfig::Constant { seconds: 180.0 });
        assert_eq!(c.uplink.bandwidth_bps, Bandwidth::BitsPerSecond(2000.0));
        assert_eq!(c.downlink.bandwidth_bps, Bandwidth::BitsPerSecond(32000.0));
        assert_eq!(c.downlink.loss_probability, 0.0);
        assert!(c.uplink.contact.is_none());
    }

    #[test]
    fn full_file_parses() {
        let c = parse(
            r#"
            allow_unphysical_light_time = true
            [light_time]
            kind = "schedule"
            interpolation = "step"
            points = [[0.0, 0.0], [100, 10.5]]
            [uplink]
            bandwidth_bps = "unlimited"
            queue_capacity_messages = 3
            [downlink]
            bandwidth_bps = 32000
            loss_probability = 0.25
            contact = { windows = [[0.0, 10.0], [20.0, 30.0]], period_s = 60.0 }
            "#,
        )
        .unwrap();
        c.validate().unwrap();
        assert_eq!(
            c.light_time,
            LightTimeConfig::Schedule { interpolation: Interpolation::Step, points: vec![(0.0, 0.0), (100.0, 10.5)] }
        );
        assert_eq!(c.uplink.bandwidth_bps, Bandwidth::Unlimited);
        assert_eq!(c.uplink.queue_capacity_messages, 3);
        assert_eq!(c.uplink.queue_capacity_bytes, 64 * 1024 * 1024);
        assert_eq!(c.downlink.bandwidth_bps, Bandwidth::BitsPerSecond(32000.0));
        assert_eq!(c.downlink.contact.as_ref().unwrap().period_s, Some(60.0));
    }

    #[test]
    fn toml_round_trip() {
        let mut c = LinkConfig {
            light_time: LightTimeConfig::Schedule {
                interpolation: Interpolation::Linear,
                points: vec![(0.0, 400.0), (3600.0, 410.25)],
            },
            ..LinkConfig::default()
        };
        c.uplink.bandwidth_bps = Bandwidth::Unlimited;
        c.downlink.contact = Some(ContactConfig { windows: vec![(10.0, 20.0), (30.0, 45.5)], period_s: Some(100.0) });
        c.downlink.reorder_probability = 0.125;
        c.uplink.contact = Some(ContactConfig { windows: vec![(0.0, 5.0)], period_s: None });
        c.validate().unwrap();
        let text = toml::to_string(&c).unwrap();
        let back: LinkConfig = toml::from_str(&text).unwrap();
        assert_eq!(back, c, "round trip through:\n{text}");
        // And the defaults, fully written out.
        let d = LinkConfig::default();
        assert_eq!(toml::from_str::<LinkConfig>(&toml::to_string(&d).unwrap()).unwrap(), d);
    }

    #[test]
    fn unknown_fields_are_refused() {
        let e = parse("[uplink]\nbandwidth_bps = 10\nbandwith = 3\n").unwrap_err();
        assert!(e.to_string().contains("bandwith"), "{e}");
        let e = parse("light_tme = 3\n").unwrap_err();
        assert!(e.to_string().contains("light_tme"), "{e}");
        let e = parse("[light_time]\nkind = \"constant\"\nseconds = 200.0\npoints = []\n").unwrap_err();
        assert!(e.to_string().contains("points"), "{e}");
        let e = parse("[light_time]\nkind = \"sinusoid\"\n").unwrap_err();
        assert!(e.to_string().contains("sinusoid"), "{e}");
        let e = parse("[downlink]\nbandwidth_bps = \"fast\"\n").unwrap_err();
        assert!(e.to_string().contains("unlimited"), "{e}");
    }

    fn err(s: &str) -> LinkConfigError {
        parse(s).unwrap().validate().unwrap_err()
    }

    #[test]
    fn validation_errors_name_the_field() {
        let e = err("[uplink]\nbandwidth_bps = 0\n");
        assert_eq!(e.field(), "link.uplink.bandwidth_bps");
        assert_eq!(e.to_string(), "link.uplink.bandwidth_bps must be > 0 (got 0)");

        assert_eq!(
            err("[downlink]\nbandwidth_bps = 1\nqueue_capacity_bytes = 0\n").field(),
            "link.downlink.queue_capacity_bytes"
        );
        assert_eq!(
            err("[uplink]\nbandwidth_bps = 1\nqueue_capacity_messages = 0\n").field(),
            "link.uplink.queue_capacity_messages"
        );
        assert_eq!(
            err("[downlink]\nbandwidth_bps = 1\nloss_probability = 1.5\n").field(),
            "link.downlink.loss_probability"
        );
        assert_eq!(
            err("[downlink]\nbandwidth_bps = 1\nduplicate_probability = -0.1\n").field(),
            "link.downlink.duplicate_probability"
        );
        assert_eq!(
            err("[uplink]\nbandwidth_bps = 1\nreorder_probability = nan\n").field(),
            "link.uplink.reorder_probability"
        );
        assert_eq!(
            err("[uplink]\nbandwidth_bps = 1\nreorder_max_delay_s = 0.0\n").field(),
            "link.uplink.reorder_max_delay_s"
        );

        let e = err("[light_time]\nkind = \"constant\"\nseconds = 0.0\n");
        assert_eq!(e.field(), "link.light_time.seconds");
        assert!(e.to_string().contains("allow_unphysical_light_time"), "{e}");
        assert_eq!(err("[light_time]\nkind = \"constant\"\nseconds = 1400.0\n").field(), "link.light_time.seconds");
        // The opt-out allows zero, never a negative light time.
        parse("allow_unphysical_light_time = true\n[light_time]\nkind = \"constant\"\nseconds = 0.0\n")
            .unwrap()
            .validate()
            .unwrap();
        assert_eq!(
            err("allow_unphysical_light_time = true\n[light_time]\nkind = \"constant\"\nseconds = -1.0\n").field(),
            "link.light_time.seconds"
        );

        assert_eq!(err("[light_time]\nkind = \"schedule\"\npoints = []\n").field(), "link.light_time.points");
        assert_eq!(
            err("[light_time]\nkind = \"schedule\"\npoints = [[0.0, 200.0], [0.0, 300.0]]\n").field(),
            "link.light_time.points[1][0]"
        );
        assert_eq!(
            err("[light_time]\nkind = \"schedule\"\npoints = [[0.0, 200.0], [10.0, 30.0]]\n").field(),
            "link.light_time.points[1][1]"
        );

        let c = "[downlink]\nbandwidth_bps = 1\n[downlink.contact]\n";
        assert_eq!(err(&format!("{c}windows = []\n")).field(), "link.downlink.contact.windows");
        assert_eq!(
            err(&format!("{c}windows = [[0.0, 10.0], [5.0, 20.0]]\n")).field(),
            "link.downlink.contact.windows[1]"
        );
        assert_eq!(err(&format!("{c}windows = [[10.0, 10.0]]\n")).field(), "link.downlink.contact.windows[0]");
        assert_eq!(
            err(&format!("{c}windows = [[0.0, 10.0]]\nperiod_s = 0.0\n")).field(),
            "link.downlink.contact.period_s"
        );
        assert_eq!(
            err(&format!("{c}windows = [[0.0, 10.0], [20.0, 70.0]]\nperiod_s = 60.0\n")).field(),
            "link.downlink.contact.windows[1]"
        );
    }
}
