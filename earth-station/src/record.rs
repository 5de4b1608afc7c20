//! What the Earth station records: one line of `earth-records.jsonl` per
//! message sent or received, the site map's progress, and the end
//! ([`vap_record::EarthRecord`], written by the one JSONL writer).

use std::path::Path;

use vap_clock::MissionTime;
use vap_protocol::Envelope;
use vap_record::{EarthRecord, JsonlWriter, MapEvent, MapState, PlanEvent, RecordError};

pub use vap_record::Outcome;

/// Appends records to `earth-records.jsonl`, each written through at once
/// (the launcher follows the file during the run).
#[derive(Debug)]
pub struct Recorder {
    out: JsonlWriter<EarthRecord>,
}

impl Recorder {
    /// Opens the record file to append to it (a restarted station goes on with
    /// the same file; a new run folder starts it).
    pub fn open(path: &Path) -> Result<Recorder, RecordError> {
        Ok(Recorder { out: JsonlWriter::append(path)? })
    }

    fn write(&mut self, r: &EarthRecord) -> Result<(), RecordError> {
        self.out.write(r)?;
        self.out.flush()
    }

    /// A message this station sent.
    pub fn sent(&mut self, env: &Envelope) -> Result<(), RecordError> {
        self.write(&EarthRecord::sent(env))
    }

    /// A message that arrived at `arrived`.
    pub fn received(&mut self, env: &Envelope, arrived: MissionTime) -> Result<(), RecordError> {
        self.write(&EarthRecord::received(env, arrived))
    }

    /// A copy of a reliable message delivered before (dropped by the transport).
    pub fn duplicate(&mut self, env: &Envelope, arrived: MissionTime) -> Result<(), RecordError> {
        self.write(&EarthRecord::duplicate(env, arrived))
    }

    /// A payload that did not decode.
    pub fn malformed(&mut self, key: &str, error: &str, arrived: MissionTime) -> Result<(), RecordError> {
        self.write(&EarthRecord::Malformed { key: key.into(), error: error.into(), received_s: arrived.as_secs_f64() })
    }

    /// What became of the site map.
    pub fn map(&mut self, map: MapEvent, at: MissionTime) -> Result<(), RecordError> {
        self.write(&EarthRecord::Map { at_s: at.as_secs_f64(), map })
    }

    /// What became of the planning.
    pub fn plan(&mut self, plan: PlanEvent, at: MissionTime) -> Result<(), RecordError> {
        self.write(&EarthRecord::Plan { at_s: at.as_secs_f64(), plan })
    }

    /// The last line: how it ended, and the map's state.
    pub fn finish(
        &mut self,
        result: &Outcome,
        map: MapState,
        malformed: u64,
        at: MissionTime,
    ) -> Result<(), RecordError> {
        self.write(&EarthRecord::End { result: result.clone(), map, malformed, at_s: at.as_secs_f64() })
    }
}
