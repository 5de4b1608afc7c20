//! The key-expression scheme.
//!
//! Two separate zenoh networks exist in a run: the **Earth network**
//! (earth-station, the link's Earth side) and the **Mars network** (rover,
//! orbiter-sim, the link's Mars side). No zenoh session spans both: the link
//! emulator holds one session on each and carries messages between them.
//!
//! | key | network | carried by the link |
//! |---|---|---|
//! | `vap/up/<kind>` | published on Earth | yes, Earth to Mars (uplink), republished on Mars under the same key |
//! | `vap/down/<kind>` | published on Mars | yes, Mars to Earth (downlink), republished on Earth under the same key |
//! | `vap/link/stats` | both (published by the link on each) | no |
//! | `vap/mars/hw/**` | Mars only: the rover's hardware, served by orbiter-sim with no light time | no |
//! | `vap/mars/eval/**` | Mars only: ground truth for evaluation; the rover never subscribes to it | no |
//! | `vap/earth/**` | Earth only | no |
//!
//! `<kind>` is [`MessageKind::name`]. A payload on a carried key must decode to
//! one of the kinds [`carried_kinds`] allows for that direction; the link counts
//! and logs anything else and keeps running.

use crate::MessageKind;

/// Everything the link carries from Earth to Mars.
pub const UPLINK_ALL: &str = "vap/up/**";
/// Everything the link carries from Mars to Earth.
pub const DOWNLINK_ALL: &str = "vap/down/**";
/// Link statistics, published on both networks.
pub const LINK_STATS: &str = "vap/link/stats";
/// Root of the rover hardware keys (Mars network only).
pub const MARS_HARDWARE: &str = "vap/mars/hw";
/// Root of the evaluation (ground truth) keys (Mars network only).
pub const MARS_EVAL: &str = "vap/mars/eval";

/// A direction across the link.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Direction {
    /// Earth to Mars.
    Uplink,
    /// Mars to Earth.
    Downlink,
}

impl Direction {
    /// Both directions, uplink first.
    pub const ALL: [Direction; 2] = [Direction::Uplink, Direction::Downlink];

    /// 0 for uplink, 1 for downlink (for per-direction arrays).
    pub fn index(self) -> usize {
        match self {
            Direction::Uplink => 0,
            Direction::Downlink => 1,
        }
    }

    /// `"uplink"` or `"downlink"`.
    pub fn name(self) -> &'static str {
        match self {
            Direction::Uplink => "uplink",
            Direction::Downlink => "downlink",
        }
    }
}

impl std::fmt::Display for Direction {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The kinds each direction carries.
pub fn carried_kinds(direction: Direction) -> &'static [MessageKind] {
    match direction {
        Direction::Uplink => &[MessageKind::TeleprogramUpload, MessageKind::Heartbeat],
        Direction::Downlink => &[
            MessageKind::TeleprogramAck,
            MessageKind::Telemetry,
            MessageKind::TaskEvent,
            MessageKind::ImageProduct,
            MessageKind::DataProduct,
            MessageKind::Heartbeat,
        ],
    }
}

/// The key on which a message of `kind` travels in `direction`.
pub fn carried_key(direction: Direction, kind: MessageKind) -> String {
    let root = match direction {
        Direction::Uplink => "vap/up",
        Direction::Downlink => "vap/down",
    };
    format!("{root}/{}", kind.name())
}

/// The direction and kind a carried key names, if it is one.
pub fn parse_carried_key(key: &str) -> Option<(Direction, MessageKind)> {
    let (direction, rest) = if let Some(rest) = key.strip_prefix("vap/up/") {
        (Direction::Uplink, rest)
    } else if let Some(rest) = key.strip_prefix("vap/down/") {
        (Direction::Downlink, rest)
    } else {
        return None;
    };
    let kind = MessageKind::ALL.into_iter().find(|k| k.name() == rest)?;
    carried_kinds(direction).contains(&kind).then_some((direction, kind))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_carried_key_parses_back() {
        for d in [Direction::Uplink, Direction::Downlink] {
            for &k in carried_kinds(d) {
                assert_eq!(parse_carried_key(&carried_key(d, k)), Some((d, k)));
            }
        }
    }

    #[test]
    fn local_and_wrong_direction_keys_are_not_carried() {
        assert_eq!(parse_carried_key("vap/link/stats"), None);
        assert_eq!(parse_carried_key("vap/mars/hw/drive"), None);
        assert_eq!(parse_carried_key("vap/mars/eval/pose"), None);
        // A teleprogram never travels downlink.
        assert_eq!(parse_carried_key("vap/down/teleprogram_upload"), None);
        assert_eq!(parse_carried_key("vap/up/nonsense"), None);
    }
}
