//! The scenario file: one TOML file that describes a whole mission run.
//!
//! ```toml
//! name = "default"
//! seed = 1
//! [clock]           scale = 60.0                    # mission seconds per wall second
//! [link]            # see vap_config::link
//! [rover]           start = { x_m, y_m, yaw_deg }, speed_mps, telemetry_period_s, heartbeat_period_s, drive_tilt_limit_deg, perceive_every_m
//! [earth]           upload_at_s, program_id, corridor_half_width_m, [[earth.goals]] at, name, experiment, experiment_s, transmit_bytes, worksite_bytes
//! [orbiter]         heartbeat_period_s, image_at_s, image_size, gsd_m
//! [world]           site_seed, rock_abundance, step_s, sensor_period_s, truth_period_s, drive_hold_s
//! [mission]         timeout_s, linger_s, drain_max_s
//! [teleprogram]     id, [[teleprogram.tasks]] ...    # or: teleprogram_file = "sol-1.toml"
//! ```
//!
//! The mission is either **planned** (`[[earth.goals]]`: the Earth station waits
//! for its map, plans a route network to each goal in turn and uploads the
//! teleprogram it builds) or **given** (`[teleprogram]` or `teleprogram_file`:
//! uploaded unchanged at `earth.upload_at_s`); one of the two, not both. Every
//! other table is optional; unknown fields are refused by name. [`Scenario::from_toml_str`] parses, fills defaults and validates;
//! [`Scenario::to_toml_string`] writes the effective scenario back.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use vap_mapping::routes::RouteParams;
use vap_protocol::Teleprogram;
use vap_protocol::teleprogram::ProgramFile;

use crate::link::LinkConfig;

/// The embedded default scenario.
pub const DEFAULT_SCENARIO: &str = include_str!("../scenarios/default.toml");

/// Why a scenario is refused.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The file could not be read.
    #[error("cannot read scenario {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// Not TOML, or a field of the wrong name or type (the message names it).
    #[error("scenario: {0}")]
    Parse(String),
    /// A field has a value out of range.
    #[error("scenario: {field}: {reason}")]
    Invalid {
        /// Path of the field, e.g. `rover.speed_mps`.
        field: String,
        /// What is wrong.
        reason: String,
    },
}

fn invalid(field: &str, reason: impl Into<String>) -> ScenarioError {
    ScenarioError::Invalid { field: field.to_string(), reason: reason.into() }
}

/// A planar start pose as written in files.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StartPose {
    /// East, metres.
    pub x_m: f64,
    /// North, metres.
    pub y_m: f64,
    /// Heading, degrees counter-clockwise from east.
    #[serde(default)]
    pub yaw_deg: f64,
}

/// `[clock]`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClockSection {
    /// Mission seconds per wall second.
    pub scale: f64,
}

impl Default for ClockSection {
    fn default() -> Self {
        ClockSection { scale: 60.0 }
    }
}

/// `[rover]`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RoverSection {
    /// Where the rover starts.
    pub start: StartPose,
    /// Driving speed, metres per second.
    pub speed_mps: f64,
    /// Mission seconds between telemetry messages.
    pub telemetry_period_s: f64,
    /// Mission seconds between heartbeats.
    pub heartbeat_period_s: f64,
    /// Roll or pitch (from the rover's IMU) beyond which a drive stops, backs off and
    /// the rover goes into its safe mode, degrees (below the chassis' 25 degree tip
    /// limit, above the route planner's 20).
    pub drive_tilt_limit_deg: f64,
    /// The rover stops and looks with its mast every this many metres of a move, and
    /// drives on only over ground it has seen clear; 0: it drives blind (no
    /// perception: the campaign's baseline).
    pub perceive_every_m: f64,
}

impl Default for RoverSection {
    fn default() -> Self {
        RoverSection {
            start: StartPose::default(),
            speed_mps: 0.1,
            telemetry_period_s: 60.0,
            heartbeat_period_s: 300.0,
            drive_tilt_limit_deg: 22.0,
            perceive_every_m: 2.0,
        }
    }
}

/// `[earth]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EarthSection {
    /// Mission time at which the teleprogram is uploaded (or as soon as the link is
    /// up, if later; a planned program as soon as it is planned, if later still).
    pub upload_at_s: f64,
    /// Id of the teleprogram the station plans from `goals`.
    pub program_id: String,
    /// Where the rover should go, in order, and what to do at each (a planned mission).
    pub goals: Vec<Goal>,
    /// `[earth.routes]`: the route planner's limits and weights (`vap_mapping::routes`).
    pub routes: RouteParams,
    /// The planned program carries the orbital map of the routes' corridor, this many
    /// metres either side of them, for the rover to localise against (0: no map).
    pub corridor_half_width_m: f64,
}

impl Default for EarthSection {
    fn default() -> Self {
        EarthSection {
            upload_at_s: 30.0,
            program_id: "sol-1".into(),
            goals: Vec::new(),
            routes: RouteParams::default(),
            corridor_half_width_m: 12.0,
        }
    }
}

/// `[[earth.goals]]`: a place to reach, and the experiment and data to do there.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Goal {
    /// `[x, y]` in the site frame, metres.
    pub at: [f64; 2],
    /// Stem of the ids of this goal's tasks and routes (default `goal-<n>`, from 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// The experiment to run on arrival, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub experiment: Option<String>,
    /// How long the experiment takes, mission seconds.
    #[serde(default = "default_experiment_s")]
    pub experiment_s: f64,
    /// Quota of the experiment's data sent home after it, bytes (0: nothing; needs
    /// an experiment).
    #[serde(default)]
    pub transmit_bytes: u64,
    /// Model the worksite on arrival (a panorama of mast views fused into a DEM and an
    /// ortho-image) and send its files home within this many bytes (0: no model).
    #[serde(default)]
    pub worksite_bytes: u64,
}

fn default_experiment_s() -> f64 {
    120.0
}

impl Goal {
    /// The stem of this goal's ids, `index` counting from 0.
    pub fn stem(&self, index: usize) -> String {
        self.name.clone().unwrap_or_else(|| format!("goal-{}", index + 1))
    }
}

/// `[orbiter]`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OrbiterSection {
    /// Mission seconds between heartbeats.
    pub heartbeat_period_s: f64,
    /// Mission time of the orbiter's image acquisition over the rover's area.
    pub image_at_s: f64,
    /// Side of the (square) orbiter images, pixels.
    pub image_size: u32,
    /// Ground sample distance of the orbiter images, metres per pixel.
    pub gsd_m: f64,
}

impl Default for OrbiterSection {
    fn default() -> Self {
        // 256 px at 0.5 m: a 128 m square around the rover, 64 KiB per view, so
        // that the pair's downlink stays short in a default run.
        OrbiterSection { heartbeat_period_s: 300.0, image_at_s: 60.0, image_size: 256, gsd_m: 0.5 }
    }
}

/// The rock abundances a scenario accepts (`world.rock_abundance`): the simulated
/// site's own range (checked equal to it by the launcher's tests).
pub const ROCK_ABUNDANCE_RANGE: [f64; 2] = [0.01, 0.35];

/// `[world]`: the simulated Mars the rover's hardware drives on (served by orbiter-sim).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WorldSection {
    /// Seed of the simulated site (absent: the scenario's `seed`; the effective scenario fills it in).
    pub site_seed: Option<u64>,
    /// Fraction of the ground covered by rocks, in [`ROCK_ABUNDANCE_RANGE`]
    /// (absent: the site's own rock fields): the simulated site's rocks follow
    /// Golombek and Rapp's size-frequency law at this abundance
    /// (`vap_terrain`'s `RockConfig::abundance`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rock_abundance: Option<f64>,
    /// Physics step of the rover's chassis, mission seconds.
    pub step_s: f64,
    /// Mission seconds between the chassis' sensor readings (odometry, IMU) to the rover.
    pub sensor_period_s: f64,
    /// Mission seconds between truth publications on the evaluation keys.
    pub truth_period_s: f64,
    /// Longest a drive command may hold, mission seconds: the chassis stops on its
    /// own when a command's `hold_s` (capped by this) runs out without a new one
    /// (the rover refreshes its commands well before).
    pub drive_hold_s: f64,
}

impl Default for WorldSection {
    fn default() -> Self {
        WorldSection {
            site_seed: None,
            rock_abundance: None,
            step_s: 0.1,
            sensor_period_s: 0.5,
            truth_period_s: 1.0,
            drive_hold_s: 10.0,
        }
    }
}

impl WorldSection {
    /// The seed of the simulated site of a scenario seeded `scenario_seed`: `site_seed`,
    /// or the scenario's own seed when it is absent (the one rule, for the simulator and
    /// for the launcher's evaluation against the truth).
    pub fn site_seed_for(&self, scenario_seed: u64) -> u64 {
        self.site_seed.unwrap_or(scenario_seed)
    }

    /// Checks the fields; the error is (field, reason).
    pub fn check(&self) -> Result<(), (String, String)> {
        let bad = |f: &str, r: String| Err((format!("world.{f}"), r));
        for (f, v) in [
            ("step_s", self.step_s),
            ("sensor_period_s", self.sensor_period_s),
            ("truth_period_s", self.truth_period_s),
            ("drive_hold_s", self.drive_hold_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(f, format!("must be a finite number > 0 (got {v})"));
            }
        }
        if let Some(a) = self.rock_abundance
            && !(a.is_finite() && (ROCK_ABUNDANCE_RANGE[0]..=ROCK_ABUNDANCE_RANGE[1]).contains(&a))
        {
            return bad(
                "rock_abundance",
                format!("must be in [{}, {}] (got {a})", ROCK_ABUNDANCE_RANGE[0], ROCK_ABUNDANCE_RANGE[1]),
            );
        }
        if self.step_s > 1.0 {
            return bad("step_s", format!("{} s is too coarse for the chassis physics (at most 1)", self.step_s));
        }
        if self.sensor_period_s < self.step_s {
            return bad(
                "sensor_period_s",
                format!("must be at least world.step_s ({} < {})", self.sensor_period_s, self.step_s),
            );
        }
        if self.drive_hold_s < 2.0 * self.sensor_period_s {
            return bad(
                "drive_hold_s",
                format!("must be at least twice world.sensor_period_s (got {})", self.drive_hold_s),
            );
        }
        Ok(())
    }
}

/// `[mission]`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MissionSection {
    /// Give up (and report it) if the program has not completed by this mission time.
    pub timeout_s: f64,
    /// Mission seconds the segments keep running after the outcome reaches
    /// Earth (more telemetry, a last look). The end of the mission is then.
    pub linger_s: f64,
    /// Mission seconds, after the end of the mission, that the launcher waits
    /// for the link to deliver what was sent before the end (the rover and
    /// orbiter-sim are stopped at the end, so nothing new enters the link).
    /// A message still in flight after that is recorded as `in_flight_at_stop`.
    pub drain_max_s: f64,
}

impl Default for MissionSection {
    fn default() -> Self {
        MissionSection { timeout_s: 43200.0, linger_s: 0.0, drain_max_s: 7200.0 }
    }
}

/// `[[restart]]`: fault injection. The launcher kills the segment as a crash
/// would (SIGKILL: no shutdown, no flush) at mission time `at_s` and starts it
/// again `down_s` later with the same configuration on the same run folder,
/// where it goes on from what it stored (the rover's journal, the Earth
/// station's store).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Restart {
    /// `rover` or `earth-station`.
    pub process: String,
    /// Mission time of the kill, seconds.
    pub at_s: f64,
    /// Mission seconds it stays down.
    pub down_s: f64,
}

/// The segments `[[restart]]` may name.
pub const RESTARTABLE: [&str; 2] = ["rover", "earth-station"];

/// The scenario as written in a file.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ScenarioFile {
    #[serde(default = "default_name")]
    name: String,
    #[serde(default = "default_seed")]
    seed: u64,
    #[serde(default)]
    clock: ClockSection,
    #[serde(default)]
    link: LinkConfig,
    #[serde(default)]
    rover: RoverSection,
    #[serde(default)]
    earth: EarthSection,
    #[serde(default)]
    orbiter: OrbiterSection,
    #[serde(default)]
    mission: MissionSection,
    #[serde(default)]
    world: WorldSection,
    #[serde(default)]
    teleprogram: Option<ProgramFile>,
    #[serde(default)]
    teleprogram_file: Option<PathBuf>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    restart: Vec<Restart>,
}

fn default_name() -> String {
    "unnamed".into()
}
fn default_seed() -> u64 {
    1
}

/// A validated scenario with every default filled in.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Scenario {
    /// A name for the run.
    pub name: String,
    /// Seed of every random choice of the run.
    pub seed: u64,
    /// `[clock]`.
    pub clock: ClockSection,
    /// `[link]`.
    pub link: LinkConfig,
    /// `[rover]`.
    pub rover: RoverSection,
    /// `[earth]`.
    pub earth: EarthSection,
    /// `[orbiter]`.
    pub orbiter: OrbiterSection,
    /// `[mission]`.
    pub mission: MissionSection,
    /// `[world]` (its `site_seed` always filled in).
    pub world: WorldSection,
    /// `[[restart]]`: segments the launcher kills and starts again (none by default).
    pub restarts: Vec<Restart>,
    /// The teleprogram the operator wrote (None: a planned mission, `earth.goals`).
    pub teleprogram: Option<Teleprogram>,
}

fn positive(field: &str, v: f64) -> Result<(), ScenarioError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(invalid(field, format!("must be a finite number > 0 (got {v})")))
    }
}

fn non_negative(field: &str, v: f64) -> Result<(), ScenarioError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(invalid(field, format!("must be a finite number >= 0 (got {v})")))
    }
}

impl Scenario {
    /// The embedded default scenario.
    pub fn default_scenario() -> Scenario {
        // The embedded file is checked by a unit test.
        Scenario::from_toml_str(DEFAULT_SCENARIO, None).unwrap_or_else(|e| panic!("embedded default scenario: {e}"))
    }

    /// Reads a scenario file; a relative `teleprogram_file` is relative to the scenario's folder.
    pub fn from_file(path: &Path) -> Result<Scenario, ScenarioError> {
        let text =
            std::fs::read_to_string(path).map_err(|source| ScenarioError::Io { path: path.to_path_buf(), source })?;
        Scenario::from_toml_str(&text, path.parent())
    }

    /// Parses, fills defaults and validates a scenario.
    pub fn from_toml_str(text: &str, base_dir: Option<&Path>) -> Result<Scenario, ScenarioError> {
        let file: ScenarioFile = toml::from_str(text).map_err(|e| ScenarioError::Parse(e.to_string()))?;
        let program_file = match (file.teleprogram, file.teleprogram_file) {
            (Some(p), None) => Some(p),
            (None, Some(rel)) => {
                let path = base_dir.map(|b| b.join(&rel)).unwrap_or(rel);
                let text = std::fs::read_to_string(&path)
                    .map_err(|e| invalid("teleprogram_file", format!("cannot read {}: {e}", path.display())))?;
                Some(
                    toml::from_str(&text)
                        .map_err(|e| invalid("teleprogram_file", format!("{}: {e}", path.display())))?,
                )
            }
            (Some(_), Some(_)) => {
                return Err(invalid("teleprogram", "give [teleprogram] or teleprogram_file, not both"));
            }
            (None, None) => None,
        };
        let teleprogram =
            program_file.map(|p| p.into_program().map_err(|e| invalid("teleprogram", e.to_string()))).transpose()?;
        let s = Scenario {
            name: file.name,
            seed: file.seed,
            clock: file.clock,
            link: file.link,
            rover: file.rover,
            earth: file.earth,
            orbiter: file.orbiter,
            mission: file.mission,
            world: WorldSection { site_seed: Some(file.world.site_seed.unwrap_or(file.seed)), ..file.world },
            restarts: file.restart,
            teleprogram,
        };
        s.validate()?;
        Ok(s)
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        if self.name.is_empty() {
            return Err(invalid("name", "must not be empty"));
        }
        for r in &self.restarts {
            if !RESTARTABLE.contains(&r.process.as_str()) {
                return Err(invalid("restart.process", format!("{:?} is not one of {RESTARTABLE:?}", r.process)));
            }
            positive("restart.at_s", r.at_s)?;
            non_negative("restart.down_s", r.down_s)?;
        }
        positive("clock.scale", self.clock.scale)?;
        if self.clock.scale > 100_000.0 {
            return Err(invalid("clock.scale", format!("{} is above the supported 100000", self.clock.scale)));
        }
        self.link
            .validate()
            .map_err(|e| ScenarioError::Invalid { field: e.field().to_string(), reason: e.to_string() })?;
        let r = &self.rover;
        for (f, v) in [
            ("rover.start.x_m", r.start.x_m),
            ("rover.start.y_m", r.start.y_m),
            ("rover.start.yaw_deg", r.start.yaw_deg),
        ] {
            if !v.is_finite() {
                return Err(invalid(f, format!("must be finite (got {v})")));
            }
        }
        positive("rover.speed_mps", r.speed_mps)?;
        if r.speed_mps > 2.0 {
            return Err(invalid(
                "rover.speed_mps",
                format!("{} m/s is faster than any planetary rover (at most 2)", r.speed_mps),
            ));
        }
        positive("rover.telemetry_period_s", r.telemetry_period_s)?;
        if !(r.drive_tilt_limit_deg.is_finite() && r.drive_tilt_limit_deg > 0.0 && r.drive_tilt_limit_deg < 90.0) {
            return Err(invalid(
                "rover.drive_tilt_limit_deg",
                format!("must be in (0, 90) degrees (got {})", r.drive_tilt_limit_deg),
            ));
        }
        positive("rover.heartbeat_period_s", r.heartbeat_period_s)?;
        non_negative("rover.perceive_every_m", r.perceive_every_m)?;
        if r.perceive_every_m > 0.0 && !(0.3..=5.0).contains(&r.perceive_every_m) {
            return Err(invalid(
                "rover.perceive_every_m",
                format!(
                    "must be 0 (blind) or in [0.3, 5] m: the mast sees 2 to 10 m ahead (got {})",
                    r.perceive_every_m
                ),
            ));
        }
        non_negative("earth.upload_at_s", self.earth.upload_at_s)?;
        non_negative("earth.corridor_half_width_m", self.earth.corridor_half_width_m)?;
        positive("orbiter.heartbeat_period_s", self.orbiter.heartbeat_period_s)?;
        non_negative("orbiter.image_at_s", self.orbiter.image_at_s)?;
        if !(16..=8192).contains(&self.orbiter.image_size) {
            return Err(invalid(
                "orbiter.image_size",
                format!("must be 16..=8192 pixels (got {})", self.orbiter.image_size),
            ));
        }
        positive("orbiter.gsd_m", self.orbiter.gsd_m)?;
        positive("mission.timeout_s", self.mission.timeout_s)?;
        non_negative("mission.linger_s", self.mission.linger_s)?;
        non_negative("mission.drain_max_s", self.mission.drain_max_s)?;
        self.world.check().map_err(|(field, reason)| ScenarioError::Invalid { field, reason })?;
        if self.mission.timeout_s <= self.earth.upload_at_s {
            return Err(invalid("mission.timeout_s", "must be later than earth.upload_at_s"));
        }
        match (&self.teleprogram, self.earth.goals.is_empty()) {
            (Some(p), true) => p.validate().map_err(|e| invalid("teleprogram", e.to_string()))?,
            (None, false) => self.validate_goals()?,
            (Some(_), false) => {
                return Err(invalid("earth.goals", "give goals to plan or a [teleprogram] to upload, not both"));
            }
            (None, true) => {
                return Err(invalid(
                    "teleprogram",
                    "missing: give [[earth.goals]] to plan, or [teleprogram] or teleprogram_file to upload",
                ));
            }
        }
        Ok(())
    }

    fn validate_goals(&self) -> Result<(), ScenarioError> {
        // The teleprogram's id rule, and short enough for the suffixes the planner adds.
        let id_rule = |field: &str, id: &str| {
            vap_protocol::teleprogram::check_id("id", id).map_err(|e| invalid(field, e))?;
            if id.len() > 48 {
                return Err(invalid(field, format!("{id:?} is longer than 48 characters")));
            }
            Ok(())
        };
        id_rule("earth.program_id", &self.earth.program_id)?;
        self.earth.routes.validate().map_err(|e| invalid("earth.routes", e.to_string()))?;
        let mut stems = std::collections::BTreeMap::new();
        for (i, g) in self.earth.goals.iter().enumerate() {
            let field = |f: &str| format!("earth.goals[{i}].{f}");
            if !g.at.iter().all(|c| c.is_finite() && c.abs() <= vap_protocol::teleprogram::MAX_COORDINATE_M) {
                return Err(invalid(&field("at"), format!("{:?} is not a finite point on the site", g.at)));
            }
            let stem = g.stem(i);
            id_rule(&field("name"), &stem)?;
            if let Some(first) = stems.insert(stem.clone(), i) {
                return Err(invalid(&field("name"), format!("{stem:?} is already goal {first}'s name")));
            }
            if let Some(x) = &g.experiment {
                id_rule(&field("experiment"), x)?;
            }
            positive(&field("experiment_s"), g.experiment_s)?;
            if g.experiment_s > vap_protocol::teleprogram::MAX_TASK_DURATION_S {
                return Err(invalid(&field("experiment_s"), "is longer than one sol"));
            }
            for (name, bytes) in [("transmit_bytes", g.transmit_bytes), ("worksite_bytes", g.worksite_bytes)] {
                if bytes > vap_protocol::teleprogram::MAX_TRANSMIT_BYTES {
                    return Err(invalid(&field(name), "is more than one transmit may send"));
                }
            }
            if g.transmit_bytes > 0 && g.experiment.is_none() {
                return Err(invalid(
                    &field("transmit_bytes"),
                    "sends an experiment's data: the goal has no experiment",
                ));
            }
        }
        Ok(())
    }

    /// The effective scenario as TOML (every default written out).
    pub fn to_toml_string(&self) -> String {
        let file = ScenarioFile {
            name: self.name.clone(),
            seed: self.seed,
            clock: self.clock,
            link: self.link.clone(),
            rover: self.rover,
            earth: self.earth.clone(),
            orbiter: self.orbiter,
            mission: self.mission,
            world: self.world,
            teleprogram: self.teleprogram.as_ref().map(ProgramFile::from),
            teleprogram_file: None,
            restart: self.restarts.clone(),
        };
        toml::to_string_pretty(&file).unwrap_or_else(|e| format!("# cannot write the scenario: {e}\n"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_embedded_default_is_valid_and_round_trips() {
        let s = Scenario::default_scenario();
        assert_eq!(s.name, "default");
        assert_eq!(s.teleprogram, None);
        assert_eq!(s.earth.goals.len(), 1);
        let again = Scenario::from_toml_str(&s.to_toml_string(), None).unwrap();
        assert_eq!(s, again);
        // The site seed defaults to the scenario's seed and is written out.
        assert_eq!(s.world.site_seed, Some(s.seed));
        let other = Scenario::from_toml_str(&format!("seed = 9\n[world]\nsite_seed = 4\n{PROGRAM}"), None).unwrap();
        assert_eq!((other.seed, other.world.site_seed), (9, Some(4)));
    }

    fn err(text: &str) -> String {
        Scenario::from_toml_str(text, None).unwrap_err().to_string()
    }

    const PROGRAM: &str = "\n[teleprogram]\nid = \"p\"\n[[teleprogram.tasks]]\ntype = \"wait\"\nduration_s = 5\n";

    #[test]
    fn a_bad_field_is_named() {
        let e = err(&format!("[rover]\nspeed_mps = -1\n{PROGRAM}"));
        assert_eq!(e, "scenario: rover.speed_mps: must be a finite number > 0 (got -1)");
        let e = err(&format!("[rover]\nsped_mps = 1\n{PROGRAM}"));
        assert!(e.contains("sped_mps"), "{e}");
        let e = err(&format!("[clock]\nscale = \"fast\"\n{PROGRAM}"));
        assert!(e.contains("scale"), "{e}");
        let e = err("name = \"x\"\n");
        assert!(e.contains("teleprogram") && e.contains("missing"), "{e}");
        let e = err(&format!("[link.uplink]\nbandwidth_bps = 0\n{PROGRAM}"));
        assert!(e.contains("link.uplink.bandwidth_bps"), "{e}");
        let e = err(&format!("[world]\nstep_s = 0\n{PROGRAM}"));
        assert_eq!(e, "scenario: world.step_s: must be a finite number > 0 (got 0)");
        let e = err(&format!("[world]\nsensor_period_s = 0.05\n{PROGRAM}"));
        assert!(e.starts_with("scenario: world.sensor_period_s: must be at least world.step_s"), "{e}");
        let e = err(&format!("[world]\nrock_abundance = 0.5\n{PROGRAM}"));
        assert_eq!(e, "scenario: world.rock_abundance: must be in [0.01, 0.35] (got 0.5)");
        let ok = Scenario::from_toml_str(&format!("[world]\nrock_abundance = 0.15\n{PROGRAM}"), None).unwrap();
        assert_eq!(ok.world.rock_abundance, Some(0.15));
        let e = err(&format!("[world]\nsite_sed = 3\n{PROGRAM}"));
        assert!(e.contains("site_sed"), "{e}");
        let e = err("[teleprogram]\nid = \"p\"\n[[teleprogram.tasks]]\ntype = \"wait\"\nduration_s = 0\n");
        assert!(e.contains("teleprogram") && e.contains("task 0"), "{e}");
    }

    #[test]
    fn goals_are_planned_and_checked_by_name() {
        let s = Scenario::from_toml_str("[[earth.goals]]\nat = [10.0, 5.0]\nexperiment = \"soil\"\n", None).unwrap();
        assert_eq!(s.teleprogram, None);
        assert_eq!(s.earth.goals[0].stem(0), "goal-1");
        assert_eq!(s.earth.goals[0].experiment_s, 120.0);
        let e = err(&format!("[[earth.goals]]\nat = [1.0, 2.0]\n{PROGRAM}"));
        assert!(e.contains("not both"), "{e}");
        let e = err("[[earth.goals]]\nat = [1.0, nan]\n");
        assert!(e.starts_with("scenario: earth.goals[0].at:"), "{e}");
        let e = err("[[earth.goals]]\nat = [1.0, 2.0]\nname = \"a\"\n[[earth.goals]]\nat = [3.0, 2.0]\nname = \"a\"\n");
        assert!(e.starts_with("scenario: earth.goals[1].name:") && e.contains("goal 0"), "{e}");
        let e = err("[[earth.goals]]\nat = [1.0, 2.0]\nexperiment = \"soil sample\"\n");
        assert!(e.starts_with("scenario: earth.goals[0].experiment:"), "{e}");
        let e = err("[[earth.goals]]\nat = [1.0, 2.0]\nexperiment_s = 0\n");
        assert!(e.starts_with("scenario: earth.goals[0].experiment_s:"), "{e}");
        let e = err("[[earth.goals]]\nat = [1.0, 2.0]\nspeed = 1\n");
        assert!(e.contains("speed"), "{e}");
    }

    #[test]
    fn a_teleprogram_file_is_read_beside_the_scenario() {
        let dir = std::env::temp_dir().join(format!("vap-scenario-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("p.toml"), "id = \"p\"\n[[tasks]]\ntype = \"wait\"\nduration_s = 5\n").unwrap();
        std::fs::write(dir.join("s.toml"), "teleprogram_file = \"p.toml\"\n").unwrap();
        let s = Scenario::from_file(&dir.join("s.toml")).unwrap();
        assert_eq!(s.teleprogram.unwrap().id, "p");
        std::fs::remove_dir_all(&dir).ok();
    }
}
