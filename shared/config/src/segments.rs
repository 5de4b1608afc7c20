//! The configuration each process of a run receives (written by `vap simulate`
//! into the run folder as `config/<segment>.toml`, read by the process's `main`).

use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use vap_clock::ClockConfig;
use vap_protocol::Teleprogram;
use vap_protocol::signing::{OperatorKey, OperatorPublicKey};

use crate::link::LinkConfig;
use crate::net::NetConfig;
use crate::scenario::{EarthSection, OrbiterSection, RoverSection, StartPose, WorldSection};

/// Why a segment configuration file is refused.
#[derive(Debug, thiserror::Error)]
pub enum SegmentConfigError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// Not valid for this segment.
    #[error("{path}: {reason}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong (names the field).
        reason: String,
    },
}

/// A segment configuration: read from TOML, validated.
pub trait SegmentConfig: Serialize + DeserializeOwned {
    /// Checks the fields; the error names the field.
    fn validate(&self) -> Result<(), String>;

    /// Reads and validates a configuration file.
    fn from_file(path: &Path) -> Result<Self, SegmentConfigError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| SegmentConfigError::Io { path: path.to_path_buf(), source })?;
        let invalid = |reason: String| SegmentConfigError::Invalid { path: path.to_path_buf(), reason };
        let config: Self = toml::from_str(&text).map_err(|e| invalid(e.to_string()))?;
        config.validate().map_err(invalid)?;
        Ok(config)
    }

    /// Writes the configuration as TOML.
    fn to_toml_string(&self) -> Result<String, String> {
        toml::to_string_pretty(self).map_err(|e| e.to_string())
    }
}

/// What every process has.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Common {
    /// The run's mission clock.
    pub clock: ClockConfig,
    /// The run's seed.
    pub seed: u64,
    /// Where the process writes its records.
    pub run_dir: PathBuf,
}

impl Common {
    fn validate(&self) -> Result<(), String> {
        self.clock.validate().map_err(|e| e.to_string())
    }
}

/// `config/rover.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoverConfig {
    /// Clock, seed, run folder.
    pub common: Common,
    /// The Mars network.
    pub net: NetConfig,
    /// Start pose, speed, telemetry rate.
    pub rover: RoverSection,
    /// The run's operator public key (64 hexadecimal digits): the rover runs only
    /// uploads signed with its secret ([`vap_protocol::signing`]).
    pub operator_public_key: String,
    /// The rover's mast cameras (`vap_mapping::mast`'s `mast-cameras.json`, from the
    /// pre-mission calibration); needed when `rover.perceive_every_m` > 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mast_cameras: Option<std::path::PathBuf>,
}

impl RoverConfig {
    /// The operator public key.
    pub fn operator_key(&self) -> Result<OperatorPublicKey, String> {
        OperatorPublicKey::from_hex(&self.operator_public_key).map_err(|e| format!("operator_public_key: {e}"))
    }
}

impl SegmentConfig for RoverConfig {
    fn validate(&self) -> Result<(), String> {
        self.common.validate()?;
        self.net.validate("net")?;
        let every = self.rover.perceive_every_m;
        if !(every.is_finite() && every >= 0.0) {
            return Err(format!("rover.perceive_every_m must be a finite number >= 0 (0: blind), got {every}"));
        }
        if every > 0.0 && self.mast_cameras.is_none() {
            return Err(format!(
                "rover.perceive_every_m is {every} but mast_cameras is not set: the rover cannot see without its cameras"
            ));
        }
        self.operator_key().map(|_| ())
    }
}

/// `config/earth-station.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EarthConfig {
    /// Clock, seed, run folder.
    pub common: Common,
    /// The Earth network.
    pub net: NetConfig,
    /// The teleprogram to upload unchanged (None: plan one from `earth.goals`).
    pub teleprogram: Option<Teleprogram>,
    /// The station's section: upload time, the goals to plan for.
    pub earth: EarthSection,
    /// Where the rover starts (where a planned program's first route begins).
    pub rover_start: StartPose,
    /// The link, as the operator knows it (bandwidth, windows, light time): an
    /// upload that could not reach the rover before the deadline is refused.
    pub link: LinkConfig,
    /// Mission time at which to give up waiting for completion (the outcome is then `timeout`).
    pub timeout_s: f64,
    /// The run's operator secret key (64 hexadecimal digits): it signs every upload.
    pub operator_key: String,
    /// The operator web API.
    pub api: ApiSection,
    /// Operator mode (`vap simulate --operator`): no automatic upload; the station
    /// builds its map and waits for an operator to plan and upload through the API.
    #[serde(default)]
    pub operator_mode: bool,
}

/// The Earth station's web API: the run's bearer tokens (generated per run by the launcher).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ApiSection {
    /// Reads and writes (stores and uploads teleprograms).
    pub operator_token: String,
    /// Reads only.
    pub viewer_token: String,
}

/// Shortest token accepted, characters.
pub const MIN_TOKEN_LEN: usize = 32;

impl ApiSection {
    fn validate(&self) -> Result<(), String> {
        for (field, t) in [("api.operator_token", &self.operator_token), ("api.viewer_token", &self.viewer_token)] {
            if t.len() < MIN_TOKEN_LEN || !t.chars().all(|c| c.is_ascii_alphanumeric()) {
                return Err(format!("{field} must be at least {MIN_TOKEN_LEN} letters or digits"));
            }
        }
        if self.operator_token == self.viewer_token {
            return Err("api.viewer_token must differ from api.operator_token".into());
        }
        Ok(())
    }
}

impl EarthConfig {
    /// The operator secret key.
    pub fn operator_key(&self) -> Result<OperatorKey, String> {
        OperatorKey::from_hex(&self.operator_key).map_err(|e| format!("operator_key: {e}"))
    }
}

impl SegmentConfig for EarthConfig {
    fn validate(&self) -> Result<(), String> {
        self.common.validate()?;
        self.net.validate("net")?;
        self.operator_key()?;
        self.api.validate()?;
        self.link.validate().map_err(|e| e.to_string())?;
        match (&self.teleprogram, self.earth.goals.is_empty()) {
            (Some(p), _) => p.validate().map_err(|e| format!("teleprogram: {e}")),
            (None, false) => Ok(()),
            // The operator plans through the API.
            (None, true) if self.operator_mode => Ok(()),
            (None, true) => Err("no teleprogram and no goals to plan one for".into()),
        }
    }
}

/// `config/orbiter-sim.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OrbiterConfig {
    /// Clock, seed, run folder.
    pub common: Common,
    /// The Mars network.
    pub net: NetConfig,
    /// Orbiter settings.
    pub orbiter: OrbiterSection,
    /// The simulated site and the rover's chassis.
    pub world: WorldSection,
    /// Where the rover's chassis starts (the rover's own section: start pose).
    pub rover: RoverSection,
}

impl SegmentConfig for OrbiterConfig {
    fn validate(&self) -> Result<(), String> {
        self.common.validate()?;
        self.net.validate("net")?;
        self.world.check().map_err(|(field, reason)| format!("{field}: {reason}"))
    }
}

/// `config/link.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkProcessConfig {
    /// Clock, seed, run folder.
    pub common: Common,
    /// The link's session on the Earth network.
    pub earth: NetConfig,
    /// The link's session on the Mars network.
    pub mars: NetConfig,
    /// Light time, bandwidth, windows, impairments.
    pub link: LinkConfig,
    /// Mission seconds between statistics publications.
    pub stats_period_s: f64,
}

impl SegmentConfig for LinkProcessConfig {
    fn validate(&self) -> Result<(), String> {
        self.common.validate()?;
        self.earth.validate("earth")?;
        self.mars.validate("mars")?;
        self.link.validate().map_err(|e| e.to_string())?;
        if !(self.stats_period_s.is_finite() && self.stats_period_s > 0.0) {
            return Err(format!("stats_period_s must be > 0 (got {})", self.stats_period_s));
        }
        Ok(())
    }
}

/// `config/vap-recorder.toml`: the recorder, an observer of both networks
/// (evaluation infrastructure, not a segment).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecorderConfig {
    /// Clock, seed, run folder (where `mission.mcap` goes).
    pub common: Common,
    /// Its session on the Earth network.
    pub earth: NetConfig,
    /// Its session on the Mars network.
    pub mars: NetConfig,
    /// Mission seconds between two writes of the chunk being filled to the file
    /// (what a recording killed mid-run loses at most).
    pub flush_period_s: f64,
}

impl SegmentConfig for RecorderConfig {
    fn validate(&self) -> Result<(), String> {
        self.common.validate()?;
        self.earth.validate("earth")?;
        self.mars.validate("mars")?;
        if !(self.flush_period_s.is_finite() && self.flush_period_s > 0.0) {
            return Err(format!("flush_period_s must be > 0 (got {})", self.flush_period_s));
        }
        Ok(())
    }
}
