//! `earth-records.jsonl`: what the Earth station sent and received, its site
//! map's progress, and how the mission ended, one record a line.

use serde::{Deserialize, Serialize};
use vap_clock::MissionTime;
use vap_mapping::site_map::SiteMapReport;
use vap_protocol::{AckOutcome, Envelope, ImageMeta, Message, MessageKind, Node, Reliable, TaskEventKind};

/// How the mission ended, seen from Earth (the `OUTCOME` line and the `end` record).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "outcome", rename_all = "snake_case")]
pub enum Outcome {
    /// The program's completion reached Earth.
    Completed {
        /// Tasks completed.
        completed: u32,
        /// Tasks failed.
        failed: u32,
    },
    /// The rover refused the program.
    Rejected {
        /// Why.
        reason: String,
    },
    /// The program could not be planned (no map, a goal off the map or unreachable,
    /// a program the uplink could not carry in time): nothing was uploaded.
    PlanningFailed {
        /// Why.
        reason: String,
    },
    /// Nothing conclusive before the mission's timeout.
    Timeout,
    /// Stopped from outside.
    Stopped,
    /// The launcher was interrupted (Ctrl-C) before the outcome was known
    /// (the launcher's, never the station's).
    Interrupted,
}

/// A message body as recorded: the message itself, but for bulk payloads
/// (images, data products), of which only the size is kept.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Body {
    /// An orbiter image: its metadata and its pixel count.
    ImageProduct {
        /// What the image is.
        meta: ImageMeta,
        /// Bytes of pixels it carried.
        pixel_bytes: u64,
    },
    /// A data product: what it is and its size.
    DataProduct {
        /// Product identifier.
        product_id: String,
        /// What it contains.
        description: String,
        /// The file's name.
        file_name: String,
        /// Its media type.
        media_type: String,
        /// Its priority within the product.
        priority: u8,
        /// Bytes of data it carried.
        data_bytes: u64,
    },
    /// Any other message, whole.
    #[serde(untagged)]
    Message(Message),
}

impl Body {
    /// The recorded form of `m`.
    pub fn of(m: &Message) -> Body {
        match m {
            Message::ImageProduct { meta, pixels } => {
                Body::ImageProduct { meta: meta.clone(), pixel_bytes: pixels.len() as u64 }
            }
            Message::DataProduct { product_id, description, file_name, media_type, priority, data } => {
                Body::DataProduct {
                    product_id: product_id.clone(),
                    description: description.clone(),
                    file_name: file_name.clone(),
                    media_type: media_type.clone(),
                    priority: *priority,
                    data_bytes: data.len() as u64,
                }
            }
            other => Body::Message(other.clone()),
        }
    }

    /// The message, if it was recorded whole.
    pub fn message(&self) -> Option<&Message> {
        match self {
            Body::Message(m) => Some(m),
            _ => None,
        }
    }
}

/// What became of the site map on Earth.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "status", content = "detail", rename_all = "snake_case")]
pub enum MapEvent {
    /// The orbiter's pair arrived whole: building the map.
    PairReceived {
        /// The two views' product ids.
        views: Vec<String>,
    },
    /// The map is in the run folder.
    Ready(Box<SiteMapReport>),
    /// It could not be built.
    Failed {
        /// Why.
        error: String,
    },
}

/// What became of the Earth station's planning of the program.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "status", content = "detail", rename_all = "snake_case")]
pub enum PlanEvent {
    /// Planned: the program, its legs' routes, the uplink check, the files written
    /// (the planner's own JSON, `earth-station`'s `plan`).
    Ready(serde_json::Value),
    /// No program could be planned: nothing is uploaded.
    Failed {
        /// Why.
        error: String,
    },
}

/// The state of the site map at the end of the mission.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MapState {
    /// No orbiter pair arrived.
    Missing,
    /// Being built.
    Building,
    /// Built.
    Ready,
    /// Could not be built.
    Failed,
}

impl MapState {
    /// `"missing"`, `"building"`, `"ready"` or `"failed"`.
    pub fn name(self) -> &'static str {
        match self {
            MapState::Missing => "missing",
            MapState::Building => "building",
            MapState::Ready => "ready",
            MapState::Failed => "failed",
        }
    }
}

/// One line of `earth-records.jsonl`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum EarthRecord {
    /// A message this station sent.
    Sent {
        /// Its kind.
        kind: MessageKind,
        /// Its sequence number.
        seq: u64,
        /// Its sender (this station).
        sender: Node,
        /// Mission time of sending, seconds.
        sent_s: f64,
        /// The reliable transport's header, if it travels reliably.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        reliable: Option<Reliable>,
        /// What it said.
        body: Body,
    },
    /// A message that arrived.
    Received {
        /// Its kind.
        kind: MessageKind,
        /// Its sender's sequence number.
        seq: u64,
        /// Its sender.
        sender: Node,
        /// Mission time of sending (its header), seconds.
        sent_s: f64,
        /// Mission time of arrival on Earth, seconds.
        received_s: f64,
        /// The reliable transport's header, if it travels reliably.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        reliable: Option<Reliable>,
        /// A copy of a reliable message delivered before (dropped by the transport:
        /// not stored, not acted on again).
        #[serde(default, skip_serializing_if = "std::ops::Not::not")]
        duplicate: bool,
        /// What it said.
        body: Body,
    },
    /// A payload that did not decode.
    Malformed {
        /// The key it came on.
        key: String,
        /// Why it did not decode.
        error: String,
        /// Mission time of arrival, seconds.
        received_s: f64,
    },
    /// The site map's progress.
    Map {
        /// When, mission seconds.
        at_s: f64,
        /// What happened.
        #[serde(flatten)]
        map: MapEvent,
    },
    /// The planning's outcome.
    Plan {
        /// When, mission seconds.
        at_s: f64,
        /// What happened.
        #[serde(flatten)]
        plan: PlanEvent,
    },
    /// The last line: how it ended.
    End {
        /// The outcome.
        result: Outcome,
        /// The site map's state.
        map: MapState,
        /// Payloads refused as malformed.
        malformed: u64,
        /// When, mission seconds.
        at_s: f64,
    },
}

impl crate::Record for EarthRecord {
    const WHAT: &'static str = "Earth station";
}

impl EarthRecord {
    /// The record of a message sent.
    pub fn sent(env: &Envelope) -> EarthRecord {
        EarthRecord::Sent {
            kind: env.kind,
            seq: env.seq,
            sender: env.sender,
            sent_s: env.sent.as_secs_f64(),
            reliable: env.reliable,
            body: Body::of(&env.body),
        }
    }

    /// The record of a message that arrived at `arrived`.
    pub fn received(env: &Envelope, arrived: MissionTime) -> EarthRecord {
        EarthRecord::Received {
            kind: env.kind,
            seq: env.seq,
            sender: env.sender,
            sent_s: env.sent.as_secs_f64(),
            received_s: arrived.as_secs_f64(),
            reliable: env.reliable,
            duplicate: false,
            body: Body::of(&env.body),
        }
    }

    /// The record of a copy of a reliable message delivered before, arrived at `arrived`.
    pub fn duplicate(env: &Envelope, arrived: MissionTime) -> EarthRecord {
        match EarthRecord::received(env, arrived) {
            EarthRecord::Received { kind, seq, sender, sent_s, received_s, reliable, body, .. } => {
                EarthRecord::Received { kind, seq, sender, sent_s, received_s, reliable, duplicate: true, body }
            }
            other => other,
        }
    }

    /// The message kind, for records of messages.
    pub fn kind(&self) -> Option<MessageKind> {
        match self {
            EarthRecord::Sent { kind, .. } | EarthRecord::Received { kind, .. } => Some(*kind),
            _ => None,
        }
    }

    /// The recorded body, for records of messages.
    pub fn body(&self) -> Option<&Body> {
        match self {
            EarthRecord::Sent { body, .. } | EarthRecord::Received { body, .. } => Some(body),
            _ => None,
        }
    }

    /// When it happened on Earth (arrival, sending, or the record's time), mission seconds.
    pub fn at_s(&self) -> f64 {
        match self {
            EarthRecord::Sent { sent_s, .. } => *sent_s,
            EarthRecord::Received { received_s, .. } | EarthRecord::Malformed { received_s, .. } => *received_s,
            EarthRecord::Map { at_s, .. } | EarthRecord::Plan { at_s, .. } | EarthRecord::End { at_s, .. } => *at_s,
        }
    }
}

/// One line of text for the mission's events: the teleprogram's upload, its
/// acknowledgement, task events, products; None for periodic traffic
/// (telemetry, heartbeats, statistics, hardware).
pub fn describe_message(m: &Message) -> Option<String> {
    Some(match m {
        Message::TeleprogramUpload { program, sequence, .. } => {
            format!("teleprogram {} uploaded ({} tasks, signed, sequence {sequence})", program.id, program.tasks.len())
        }
        Message::TeleprogramAck { program_id, outcome: AckOutcome::Accepted, .. } => {
            format!("teleprogram {program_id} accepted on board")
        }
        Message::TeleprogramAck { program_id, outcome: AckOutcome::Rejected { task_index, reason }, .. } => {
            match task_index {
                Some(i) => format!("teleprogram {program_id} rejected on board: task {i}: {reason}"),
                None => format!("teleprogram {program_id} rejected on board: {reason}"),
            }
        }
        Message::TaskEvent { program_id, task_id, event, .. } => {
            let what = match event {
                TaskEventKind::Started => "started".to_string(),
                TaskEventKind::Completed => "completed".to_string(),
                TaskEventKind::Failed { reason } => format!("failed: {reason}"),
                TaskEventKind::Rerouted { from_route, to_route, via_m, reason } => format!(
                    "rerouted on board from {from_route} to {to_route} at ({:.1}, {:.1}): {reason}",
                    via_m[0], via_m[1]
                ),
                TaskEventKind::Perceived { at_m, views, clear_m, blocked_by, compute_ms, known_posts } => format!(
                    "looked at ({:.1}, {:.1}) with {views} capture(s) in {compute_ms:.0} ms: clear {clear_m:.1} m, {known_posts} posts known{}",
                    at_m[0],
                    at_m[1],
                    blocked_by.as_ref().map(|b| format!(", blocked by {b}")).unwrap_or_default()
                ),
                TaskEventKind::Detoured { at_m, blocked_at_m, by, rejoin_m, length_m } => format!(
                    "detoured on board at ({:.1}, {:.1}) round {by} at ({:.1}, {:.1}): {length_m:.1} m to ({:.1}, {:.1})",
                    at_m[0], at_m[1], blocked_at_m[0], blocked_at_m[1], rejoin_m[0], rejoin_m[1]
                ),
                TaskEventKind::Modelled { product, captures, known_fraction, files, bytes, compute_ms } => format!(
                    "modelled the worksite as {product}: {captures} captures, {:.0} % known, {files} files of {bytes} bytes, {compute_ms:.0} ms",
                    100.0 * known_fraction
                ),
                TaskEventKind::Transmitted { product, files, bytes, withheld } => format!(
                    "sent {product}: {files} files, {bytes} bytes{}",
                    if withheld.is_empty() {
                        String::new()
                    } else {
                        format!("; over the quota, kept on board: {}", withheld.join(", "))
                    }
                ),
                TaskEventKind::Localised { at_m, dead_reckoning_m, sigma_m, fix, odometry, .. } => format!(
                    "localised at ({:.2}, {:.2}) +- {sigma_m:.2} m (dead reckoning ({:.2}, {:.2})): {odometry}; {fix}",
                    at_m[0], at_m[1], dead_reckoning_m[0], dead_reckoning_m[1]
                ),
                TaskEventKind::ProgramCompleted { completed, failed } => {
                    format!("completed ({completed} tasks completed, {failed} failed)")
                }
            };
            if task_id.is_empty() { format!("program {program_id} {what}") } else { format!("task {task_id} {what}") }
        }
        Message::ImageProduct { meta, pixels } => {
            format!("orbiter image {} ({}x{}, {} bytes)", meta.product_id, meta.width, meta.height, pixels.len())
        }
        Message::DataProduct { product_id, description, media_type, data, .. } => {
            format!("data product {product_id} ({description}, {media_type}, {} bytes)", data.len())
        }
        _ => return None,
    })
}

/// Whether an event is bad news (a rejection, a failed task).
pub fn is_warning(m: &Message) -> bool {
    matches!(
        m,
        Message::TeleprogramAck { outcome: AckOutcome::Rejected { .. }, .. }
            | Message::TaskEvent { event: TaskEventKind::Failed { .. }, .. }
    ) || matches!(m, Message::TaskEvent { event: TaskEventKind::ProgramCompleted { failed, .. }, .. } if *failed > 0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Record as _;

    fn roundtrip(r: &EarthRecord) -> serde_json::Value {
        let line = serde_json::to_string(r).unwrap();
        let back: EarthRecord = serde_json::from_str(&line).unwrap_or_else(|e| panic!("{e}: {line}"));
        assert_eq!(&back, r, "{line}");
        serde_json::from_str(&line).unwrap()
    }

    #[test]
    fn every_record_reads_back_as_written_in_the_documented_shape() {
        let t = MissionTime::from_secs_f64(12.5);
        let ack = Envelope::new(
            Node::Rover,
            4,
            t,
            Message::TeleprogramAck { program_id: "p".into(), sequence: 1, outcome: AckOutcome::Accepted },
        );
        let v = roundtrip(&EarthRecord::received(&ack, MissionTime::from_secs_f64(20.0)));
        assert_eq!(
            (v["event"].as_str(), v["kind"].as_str(), v["sender"].as_str()),
            (Some("received"), Some("teleprogram_ack"), Some("rover"))
        );
        assert_eq!(v["body"]["TeleprogramAck"]["outcome"], "Accepted");
        let program = vap_protocol::Teleprogram::from_toml_str(
            "id = \"p\"\n[[tasks]]\ntype = \"wait\"\nduration_s = 5\n[[tasks]]\ntype = \"move_to\"\nto = [1.0, 2.0]\n",
        )
        .unwrap();
        let up = Envelope::new(
            Node::EarthStation,
            0,
            t,
            Message::TeleprogramUpload { program, sequence: 1, signature: vec![0; 64] },
        );
        roundtrip(&EarthRecord::sent(&up));
        let image = Message::ImageProduct {
            meta: ImageMeta {
                product_id: "o".into(),
                view: 1,
                width: 2,
                height: 2,
                gsd_m: 0.5,
                acquired: t,
                camera_json: String::new(),
            },
            pixels: vec![0; 4],
        };
        let v = roundtrip(&EarthRecord::received(&Envelope::new(Node::OrbiterSim, 1, t, image), t));
        assert_eq!(v["body"]["ImageProduct"]["pixel_bytes"], 4);
        let v = roundtrip(&EarthRecord::Map { at_s: 3.0, map: MapEvent::PairReceived { views: vec!["a".into()] } });
        assert_eq!((v["status"].as_str(), v["detail"]["views"][0].as_str()), (Some("pair_received"), Some("a")));
        roundtrip(&EarthRecord::Map { at_s: 3.0, map: MapEvent::Failed { error: "no".into() } });
        let v = roundtrip(&EarthRecord::Plan {
            at_s: 4.0,
            plan: PlanEvent::Ready(serde_json::json!({ "program": "p", "tasks": 3 })),
        });
        assert_eq!(
            (v["event"].as_str(), v["status"].as_str(), v["detail"]["tasks"].as_u64()),
            (Some("plan"), Some("ready"), Some(3))
        );
        roundtrip(&EarthRecord::Plan { at_s: 4.0, plan: PlanEvent::Failed { error: "off the map".into() } });
        roundtrip(&EarthRecord::End {
            result: Outcome::PlanningFailed { reason: "x".into() },
            map: MapState::Failed,
            malformed: 0,
            at_s: 9.0,
        });
        let v = roundtrip(&EarthRecord::End {
            result: Outcome::Completed { completed: 3, failed: 0 },
            map: MapState::Ready,
            malformed: 0,
            at_s: 9.0,
        });
        assert_eq!((v["result"]["outcome"].as_str(), v["map"].as_str()), (Some("completed"), Some("ready")));
        roundtrip(&EarthRecord::Malformed { key: "vap/down/x".into(), error: "bad".into(), received_s: 1.0 });
        assert_eq!(EarthRecord::WHAT, "Earth station");
    }

    #[test]
    fn events_read_as_one_line_of_text() {
        let ev = |task_id: &str, event| Message::TaskEvent {
            program_id: "p".into(),
            task_id: task_id.into(),
            task_index: 0,
            event,
        };
        assert_eq!(describe_message(&ev("drive", TaskEventKind::Started)).unwrap(), "task drive started");
        let done = ev("", TaskEventKind::ProgramCompleted { completed: 2, failed: 1 });
        assert_eq!(describe_message(&done).unwrap(), "program p completed (2 tasks completed, 1 failed)");
        assert!(is_warning(&done) && !is_warning(&ev("x", TaskEventKind::Completed)));
        assert!(describe_message(&Message::Heartbeat { node: Node::Rover, started: MissionTime(0) }).is_none());
    }
}
