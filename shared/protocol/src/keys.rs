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
//! | `vap/mars/hw/drive` | Mars only: [`Drive`](crate::Message::Drive), rover to locomotion | no |
//! | `vap/mars/hw/capture` | Mars only: [`CaptureRequest`](crate::Message::CaptureRequest), rover to mast | no |
//! | `vap/mars/hw/image` | Mars only: [`CameraImage`](crate::Message::CameraImage), mast to rover | no |
//! | `vap/mars/hw/sensors` | Mars only: [`Sensors`](crate::Message::Sensors) (odometry, IMU, mast, fault), chassis to rover | no |
//! | `vap/mars/eval/**` | Mars only: ground truth for evaluation; **the rover never subscribes to it** | no |
//! | `vap/mars/eval/pose` | Mars only: [`TruthPose`](crate::Message::TruthPose), the rover's true pose | no |
//! | `vap/mars/eval/site` | Mars only: [`TruthSite`](crate::Message::TruthSite), the site | no |
//! | `vap/earth/**` | Earth only | no |
//! | `vap/earth/watch/<kind>` | Earth only: the Earth station's **JSON mirror** for outside watchers ([`WATCH_ALL`]) | no |
//! | `vap/earth/present/earth-station` | Earth only: a zenoh **liveliness token**, the Earth station's presence ([`EARTH_STATION_PRESENT`]) | no |
//!
//! The Earth station declares [`EARTH_STATION_PRESENT`] once it is subscribed
//! to the downlink, and holds it while it runs. The link hands a downlink
//! delivery to the Earth network only while that token is alive, and keeps the
//! rest in order until it is (a ground station keeps what it received for the
//! operations centre): nothing that arrives from Mars before the Earth station
//! has started, or while it is down for a restart, is lost.
//!
//! Invariant: the rover's code never subscribes to a key expression that
//! [`intersects`] [`EVAL_ALL`] (the rover crate declares its subscriptions in
//! one list, and a test checks it), and the rover crate does not depend on the
//! simulator (`vap-terrain`, `orbiter-sim`). The rover knows where it is only
//! from its own sensors.
//!
//! `vap/up/transport_ack` and `vap/down/transport_ack` carry the reliable
//! transport's acknowledgements ([`TransportAck`](crate::Message::TransportAck)):
//! the Earth station's of the rover's streams up, the rover's of the Earth
//! station's down. Which messages travel with a [`Reliable`](crate::Reliable)
//! header: the teleprogram upload up; the acknowledgement, task events and data
//! products down (`vap-transport` says why); telemetry and heartbeats stay best effort.
//!
//! **Watching a mission from outside** (`docs/watch.md`): any zenoh client that
//! connects to the Earth network (an endpoint of `endpoints.json` under `earth`)
//! and subscribes to [`WATCH_ALL`] receives, as UTF-8 JSON (not an envelope: no
//! postcard, nothing to decode but JSON), every record the Earth station stores,
//! as it stores it, on `vap/earth/watch/<kind>` (`telemetry`, `task_event`,
//! `teleprogram_ack`, `link_stats`, `heartbeat`, `image_product`,
//! `data_product`): the same object as the API's `/api/v1/events` (`n`, `kind`,
//! `sender`, `seq`, `sent_s`, `received_s`, `body`, bulk bytes summarised by
//! their length). Best effort: a watcher too slow for the stream misses samples
//! (the station never waits for one); the API's history has every record.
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
/// Root of the Earth station's JSON mirror for outside watchers (Earth network only).
pub const WATCH_ROOT: &str = "vap/earth/watch";
/// Every key of the Earth station's JSON mirror (see the module documentation).
pub const WATCH_ALL: &str = "vap/earth/watch/**";

/// The Earth station's liveliness token on the Earth network (see the module documentation).
pub const EARTH_STATION_PRESENT: &str = "vap/earth/present/earth-station";

/// The mirror's key for records of `kind` (a [`MessageKind::name`]): `vap/earth/watch/<kind>`.
pub fn watch_key(kind: &str) -> String {
    format!("{WATCH_ROOT}/{kind}")
}

/// Root of the rover hardware keys (Mars network only).
pub const MARS_HARDWARE: &str = "vap/mars/hw";
/// Root of the evaluation (ground truth) keys (Mars network only).
pub const MARS_EVAL: &str = "vap/mars/eval";
/// Every evaluation (ground truth) key.
pub const EVAL_ALL: &str = "vap/mars/eval/**";
/// Drive commands, rover to locomotion.
pub const HW_DRIVE: &str = "vap/mars/hw/drive";
/// Capture requests, rover to mast.
pub const HW_CAPTURE: &str = "vap/mars/hw/capture";
/// Camera images, mast to rover.
pub const HW_IMAGE: &str = "vap/mars/hw/image";
/// Odometry, IMU, mast state and faults, chassis to rover.
pub const HW_SENSORS: &str = "vap/mars/hw/sensors";
/// The rover's true pose (evaluation only).
pub const EVAL_POSE: &str = "vap/mars/eval/pose";
/// The site (evaluation only).
pub const EVAL_SITE: &str = "vap/mars/eval/site";

/// The one kind each hardware or evaluation key carries.
pub fn local_key_kind(key: &str) -> Option<MessageKind> {
    match key {
        HW_DRIVE => Some(MessageKind::Drive),
        HW_CAPTURE => Some(MessageKind::CaptureRequest),
        HW_IMAGE => Some(MessageKind::CameraImage),
        HW_SENSORS => Some(MessageKind::Sensors),
        EVAL_POSE => Some(MessageKind::TruthPose),
        EVAL_SITE => Some(MessageKind::TruthSite),
        _ => None,
    }
}

/// Whether two key expressions can match a common key (zenoh's chunk rules:
/// `*` is one chunk, `**` any number of chunks, including none; `$*` inside
/// a chunk is treated as `*`, which errs on the side of intersecting).
pub fn intersects(a: &str, b: &str) -> bool {
    fn chunk_match(x: &str, y: &str) -> bool {
        x == y || x == "*" || y == "*" || x.contains("$*") || y.contains("$*")
    }
    fn go(a: &[&str], b: &[&str]) -> bool {
        match (a.first(), b.first()) {
            (None, None) => true,
            (Some(&"**"), _) => go(&a[1..], b) || (!b.is_empty() && go(a, &b[1..])),
            (_, Some(&"**")) => go(a, &b[1..]) || (!a.is_empty() && go(&a[1..], b)),
            (Some(x), Some(y)) => chunk_match(x, y) && go(&a[1..], &b[1..]),
            _ => false,
        }
    }
    let a: Vec<&str> = a.split('/').collect();
    let b: Vec<&str> = b.split('/').collect();
    go(&a, &b)
}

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
        Direction::Uplink => &[MessageKind::TeleprogramUpload, MessageKind::Heartbeat, MessageKind::TransportAck],
        Direction::Downlink => &[
            MessageKind::TeleprogramAck,
            MessageKind::TransportAck,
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
    fn key_expressions_intersect_by_zenoh_chunk_rules() {
        assert!(intersects(EVAL_ALL, EVAL_POSE));
        assert!(intersects("vap/**", EVAL_ALL));
        assert!(intersects("**", EVAL_ALL));
        assert!(intersects("vap/mars/*/pose", EVAL_ALL));
        assert!(intersects("vap/mars/eval", EVAL_ALL), "** matches zero chunks");
        assert!(!intersects(HW_SENSORS, EVAL_ALL));
        assert!(!intersects("vap/mars/hw/**", EVAL_ALL));
        assert!(!intersects(UPLINK_ALL, EVAL_ALL));
        assert!(!intersects(LINK_STATS, EVAL_ALL));
        assert!(!intersects("vap/mars/*", EVAL_POSE));
        assert!(intersects("vap/mars/*", MARS_EVAL));
    }

    #[test]
    fn hardware_and_eval_keys_are_local_and_carry_one_kind() {
        for key in [HW_DRIVE, HW_CAPTURE, HW_IMAGE, HW_SENSORS, EVAL_POSE, EVAL_SITE] {
            assert_eq!(parse_carried_key(key), None, "{key}");
            assert!(local_key_kind(key).is_some(), "{key}");
            assert_eq!(key.starts_with("vap/mars/eval/"), intersects(key, EVAL_ALL), "{key}");
        }
        for d in Direction::ALL {
            for &k in carried_kinds(d) {
                assert!(!matches!(k, MessageKind::TruthPose | MessageKind::TruthSite), "truth never crosses the link");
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

    #[test]
    fn the_watch_mirror_is_earth_only_and_never_carried() {
        let key = watch_key(MessageKind::Telemetry.name());
        assert_eq!(key, "vap/earth/watch/telemetry");
        assert!(intersects(&key, WATCH_ALL));
        assert_eq!(parse_carried_key(&key), None);
        for carried in [UPLINK_ALL, DOWNLINK_ALL, LINK_STATS, EVAL_ALL] {
            assert!(!intersects(WATCH_ALL, carried), "{carried}");
        }
    }
}
