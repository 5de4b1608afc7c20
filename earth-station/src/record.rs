//! What the Earth station records: one JSON line per message sent or received.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use serde::Serialize;
use serde_json::json;
use vap_clock::MissionTime;
use vap_protocol::{Envelope, Message};

/// How the mission ended, seen from Earth.
#[derive(Clone, Debug, PartialEq, Serialize)]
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
}

/// Appends records to `earth-records.jsonl`.
#[derive(Debug)]
pub struct Recorder {
    path: PathBuf,
    out: std::io::BufWriter<std::fs::File>,
}

/// A JSON summary of a message body, without bulk payloads.
pub fn body_summary(m: &Message) -> serde_json::Value {
    match m {
        Message::ImageProduct { meta, pixels } => json!({ "meta": meta, "pixel_bytes": pixels.len() }),
        Message::DataProduct { product_id, description, data } => {
            json!({ "product_id": product_id, "description": description, "data_bytes": data.len() })
        }
        other => serde_json::to_value(other).unwrap_or(serde_json::Value::Null),
    }
}

impl Recorder {
    /// Creates (truncates) the record file.
    pub fn create(path: &Path) -> anyhow::Result<Recorder> {
        let f = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
        Ok(Recorder { path: path.to_path_buf(), out: std::io::BufWriter::new(f) })
    }

    fn write(&mut self, v: serde_json::Value) -> anyhow::Result<()> {
        writeln!(self.out, "{v}")
            .and_then(|_| self.out.flush())
            .with_context(|| format!("writing {}", self.path.display()))
    }

    /// A message this station sent.
    pub fn sent(&mut self, env: &Envelope) -> anyhow::Result<()> {
        self.write(json!({
            "event": "sent", "kind": env.kind.name(), "seq": env.seq, "sender": env.sender.name(),
            "sent_s": env.sent.as_secs_f64(), "body": body_summary(&env.body),
        }))
    }

    /// A message that arrived at `arrived`.
    pub fn received(&mut self, env: &Envelope, arrived: MissionTime) -> anyhow::Result<()> {
        self.write(json!({
            "event": "received", "kind": env.kind.name(), "seq": env.seq, "sender": env.sender.name(),
            "sent_s": env.sent.as_secs_f64(), "received_s": arrived.as_secs_f64(), "body": body_summary(&env.body),
        }))
    }

    /// A payload that did not decode.
    pub fn malformed(&mut self, key: &str, error: &str, arrived: MissionTime) -> anyhow::Result<()> {
        self.write(json!({ "event": "malformed", "key": key, "error": error, "received_s": arrived.as_secs_f64() }))
    }

    /// What became of the site map: `pair_received` (building it), `ready` (with the
    /// pipeline's report) or `failed` (with the reason).
    pub fn map(&mut self, status: &str, at: MissionTime, detail: serde_json::Value) -> anyhow::Result<()> {
        self.write(json!({ "event": "map", "status": status, "at_s": at.as_secs_f64(), "detail": detail }))
    }

    /// A planning record: `ready` (the program, its legs' routes, the uplink check,
    /// the files written) or `failed` (why).
    pub fn plan(&mut self, status: &str, at: MissionTime, detail: serde_json::Value) -> anyhow::Result<()> {
        self.write(json!({ "event": "plan", "status": status, "at_s": at.as_secs_f64(), "detail": detail }))
    }

    /// The last line: how it ended, and the map's state (`ready`, `failed`, `building`,
    /// or `missing`: no orbiter pair arrived).
    pub fn finish(&mut self, outcome: &Outcome, map: &str, malformed: u64, at: MissionTime) -> anyhow::Result<()> {
        self.write(json!({
            "event": "end", "result": outcome, "map": map, "malformed": malformed, "at_s": at.as_secs_f64(),
        }))
    }
}
