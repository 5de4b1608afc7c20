//! The launcher's record of a run: `summary.json`.

use std::collections::BTreeMap;

use std::path::Path;

use serde::{Deserialize, Serialize};
use vap_config::Scenario;
use vap_mapping::orbital::eval::DemErrors;

use crate::RecordError;

use crate::{EarthRecord, LinkRecord, Outcome};

/// How the end of the mission went: the link's drain.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct EndInfo {
    /// The end of the mission (the rover and orbiter-sim stopped), mission seconds.
    pub mission_end_s: f64,
    /// Whether everything sent had arrived when the Earth station stopped.
    pub drained: bool,
    /// Mission seconds from the end to the stop of the Earth station.
    pub drain_s: f64,
    /// What the link still held then (None if it never said).
    pub in_flight_at_stop: Option<u64>,
}

/// `evaluation.json`: a run's products against the simulator's truth, scored
/// by the launcher after the run (no segment sees the truth).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Evaluation {
    /// The Earth station's DEM against the true heights at its posts (None: no score).
    pub map: Option<DemErrors>,
    /// Why there is no map score (the run made no `dem.tif`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub map_missing: Option<String>,
    /// The site's seed the truth was regenerated from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub site_seed: Option<u64>,
    /// Each planned route assessed on the truth (the launcher's `evaluation::route_on_truth`
    /// JSON: `id`, `length_m`, `truth`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub routes: Vec<serde_json::Value>,
    /// Each goal against the true track (`name`, `reached`, `closest_m`, ...).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub goals: Vec<serde_json::Value>,
    /// The rover's position error at its stops (the launcher's
    /// `evaluation::LocalisationErrors` JSON: `stops`, `loc_error_m_p95`, ...).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub localisation: Option<serde_json::Value>,
    /// Why the evaluation itself failed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

impl Evaluation {
    /// The file name in a run folder.
    pub const FILE: &'static str = "evaluation.json";

    /// Reads `evaluation.json` strictly (None when the file is absent).
    pub fn read(path: &Path) -> Result<Option<Evaluation>, RecordError> {
        let text = match std::fs::read_to_string(path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(source) => return Err(RecordError::Io { path: path.to_path_buf(), source }),
        };
        serde_json::from_str(&text).map(Some).map_err(|source| RecordError::File {
            path: path.to_path_buf(),
            what: "run evaluation",
            source,
        })
    }
}

/// `summary.json`: the scenario, how the run went, and the raw records.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    /// The effective scenario.
    pub scenario: Scenario,
    /// The outcome the Earth station announced (None: it announced none).
    pub outcome: Option<Outcome>,
    /// Why the run failed as a run (a process could not start or exited early).
    pub failure: Option<String>,
    /// The end of the mission and the drain (None when it never got there).
    pub end: Option<EndInfo>,
    /// Wall seconds of the run.
    pub wall_s: f64,
    /// Mission time at the end of the run, seconds.
    pub mission_end_s: f64,
    /// Each process's exit status (None: killed by a signal).
    pub processes: BTreeMap<String, Option<i32>>,
    /// Where each process of each network listened: network, process, endpoints.
    pub endpoints: BTreeMap<String, BTreeMap<String, Vec<String>>>,
    /// Whether `mission.mcap` was recorded (`vap-recorder` ran).
    pub recorded: bool,
    /// The link's records (`link-records.jsonl`).
    pub link: Vec<LinkRecord>,
    /// The Earth station's records (`earth-records.jsonl`).
    pub earth: Vec<EarthRecord>,
}

impl Summary {
    /// The summary as JSON (the form of `summary.json`).
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::to_value(self).unwrap_or(serde_json::Value::Null)
    }

    /// The Earth station's last record, if it wrote one.
    pub fn earth_end(&self) -> Option<&EarthRecord> {
        self.earth.iter().rev().find(|r| matches!(r, EarthRecord::End { .. }))
    }
}
