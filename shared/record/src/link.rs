//! `link-records.jsonl`: one record per message that reached the link, written
//! by `vap-link` when its fate is known (delivered, dropped, or still in flight
//! when the link stops).

use serde::{Deserialize, Serialize};
use vap_protocol::keys::Direction;
use vap_protocol::{MessageKind, Node};

/// The two channels Mars has to Earth: the rover's own link (both
/// directions) and the orbiter's relay link (downlink of the orbiter's products).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Channel {
    /// Earth <-> rover (the scenario's `uplink` and `downlink`).
    Rover,
    /// Orbiter -> Earth (the scenario's `orbiter`).
    Orbiter,
}

impl Channel {
    /// `"rover"` or `"orbiter"`.
    pub fn name(self) -> &'static str {
        match self {
            Channel::Rover => "rover",
            Channel::Orbiter => "orbiter",
        }
    }
}

/// What a record is about: a message of a kind, or a payload that did not
/// decode (`"malformed"` in the file, the kind's name otherwise).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum LinkKind {
    /// A message of this kind.
    Message(MessageKind),
    /// A payload that was not a message the key carries.
    Malformed,
}

impl LinkKind {
    /// The message kind, if it was one.
    pub fn message(self) -> Option<MessageKind> {
        match self {
            LinkKind::Message(k) => Some(k),
            LinkKind::Malformed => None,
        }
    }

    /// `"malformed"` or the kind's name.
    pub fn name(self) -> &'static str {
        match self {
            LinkKind::Message(k) => k.name(),
            LinkKind::Malformed => "malformed",
        }
    }
}

impl From<LinkKind> for String {
    fn from(k: LinkKind) -> String {
        k.name().to_string()
    }
}

impl TryFrom<String> for LinkKind {
    type Error = String;
    fn try_from(s: String) -> Result<LinkKind, String> {
        if s == "malformed" {
            return Ok(LinkKind::Malformed);
        }
        MessageKind::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .map(LinkKind::Message)
            .ok_or_else(|| format!("unknown message kind {s:?}"))
    }
}

/// Why a message was not delivered.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum Undelivered {
    /// The queue had no room for it (`queue_full`).
    QueueFull,
    /// Larger than the queue's whole capacity (`too_large`).
    TooLarge,
    /// Configured random loss in transit (`loss`).
    Loss,
    /// Not a message the key carries (`malformed: <why>`).
    Malformed(String),
    /// Still queued or in flight when the link stopped (`in_flight_at_stop`).
    InFlightAtStop,
}

impl Undelivered {
    /// The reason's class, without the detail of a malformed payload (for counts).
    pub fn class(&self) -> &'static str {
        match self {
            Undelivered::QueueFull => "queue_full",
            Undelivered::TooLarge => "too_large",
            Undelivered::Loss => "loss",
            Undelivered::Malformed(_) => "malformed",
            Undelivered::InFlightAtStop => "in_flight_at_stop",
        }
    }
}

impl std::fmt::Display for Undelivered {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Undelivered::Malformed(why) => write!(f, "malformed: {why}"),
            other => f.write_str(other.class()),
        }
    }
}

impl From<Undelivered> for String {
    fn from(u: Undelivered) -> String {
        u.to_string()
    }
}

impl TryFrom<String> for Undelivered {
    type Error = String;
    fn try_from(s: String) -> Result<Undelivered, String> {
        Ok(match s.as_str() {
            "queue_full" => Undelivered::QueueFull,
            "too_large" => Undelivered::TooLarge,
            "loss" => Undelivered::Loss,
            "in_flight_at_stop" => Undelivered::InFlightAtStop,
            _ => match s.strip_prefix("malformed: ") {
                Some(why) => Undelivered::Malformed(why.to_string()),
                None => return Err(format!("unknown reason {s:?}")),
            },
        })
    }
}

/// One line of `link-records.jsonl`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkRecord {
    /// `uplink` or `downlink`.
    pub direction: Direction,
    /// `rover` (the rover's link) or `orbiter` (the orbiter's relay).
    pub channel: Channel,
    /// The message kind (`malformed` for payloads that did not decode).
    pub kind: LinkKind,
    /// The sender's sequence number.
    pub seq: Option<u64>,
    /// The sender.
    pub sender: Option<Node>,
    /// Size on the link, bytes.
    pub bytes: u64,
    /// One-way light time when it was sent, seconds.
    pub light_time_s: f64,
    /// Mission time of sending (the envelope's header), seconds.
    pub sent_s: Option<f64>,
    /// Mission time the link took it, seconds.
    pub accepted_s: f64,
    /// Transmission start, seconds (null when never transmitted).
    pub tx_start_s: Option<f64>,
    /// End of transmission, seconds.
    pub tx_end_s: Option<f64>,
    /// Mission time of delivery on the far side (null when dropped or undelivered):
    /// for the downlink, when the link handed it to the Earth network.
    pub delivered_s: Option<f64>,
    /// Downlink only: seconds it waited at the ground station for the Earth
    /// station (absent from the file when it did not wait; see
    /// `vap_protocol::keys::EARTH_STATION_PRESENT`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub held_s: Option<f64>,
    /// Null, or why it was not delivered.
    pub dropped: Option<Undelivered>,
    /// A duplicate copy made by a configured impairment.
    pub duplicate: bool,
}

impl crate::Record for LinkRecord {
    const WHAT: &'static str = "link";
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kinds_and_reasons_are_the_strings_of_the_file() {
        for k in MessageKind::ALL {
            let s = serde_json::to_string(&LinkKind::Message(k)).unwrap();
            assert_eq!(s, format!("\"{}\"", k.name()));
            assert_eq!(serde_json::from_str::<LinkKind>(&s).unwrap(), LinkKind::Message(k));
        }
        assert_eq!(serde_json::to_string(&LinkKind::Malformed).unwrap(), "\"malformed\"");
        for u in [
            Undelivered::QueueFull,
            Undelivered::TooLarge,
            Undelivered::Loss,
            Undelivered::InFlightAtStop,
            Undelivered::Malformed("trailing bytes".into()),
        ] {
            let s = serde_json::to_string(&u).unwrap();
            assert_eq!(serde_json::from_str::<Undelivered>(&s).unwrap(), u, "{s}");
        }
        assert_eq!(serde_json::to_string(&Undelivered::Malformed("x".into())).unwrap(), "\"malformed: x\"");
        assert!(serde_json::from_str::<Undelivered>("\"lost\"").is_err());
        assert!(serde_json::from_str::<LinkKind>("\"telepathy\"").is_err());
        assert_eq!(serde_json::to_string(&Channel::Orbiter).unwrap(), "\"orbiter\"");
    }
}
