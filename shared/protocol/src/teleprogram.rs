//! The task-level teleprogram: a typed, validated list of tasks with ids.
//!
//! A teleprogram is written by an operator as a TOML file:
//!
//! ```toml
//! id = "sol-12"
//!
//! [[tasks]]
//! id = "drive-1"
//! type = "move_to"
//! waypoints = [[10.0, 0.0], [12.0, 5.0]]   # or: to = [10.0, 0.0]
//!
//! [[tasks]]
//! id = "soil"
//! type = "experiment"
//! name = "soil-sample"
//! duration_s = 600
//!
//! [[tasks]]
//! type = "wait"          # id defaults to "t<index>"
//! duration_s = 60
//!
//! [[tasks]]
//! id = "send"
//! type = "transmit"
//! product = "soil"       # what to send home: a product on board (an experiment's
//! bytes = 20000          # record, a worksite model); bytes: its quota
//!
//! [[tasks]]
//! id = "worksite"
//! type = "model_worksite"  # a panorama of mast views fused into a DEM and an ortho-image
//! product = "worksite"     # the product it makes, for a later transmit
//! views = 8                # captures round the mast
//! radius_m = 4.0           # half side of the modelled square
//!
//! [[tasks]]
//! id = "send-worksite"
//! type = "transmit"      # sends a product's files, highest priority first,
//! product = "worksite"   # each whole, within `bytes`
//! bytes = 150000
//!
//! [[tasks]]
//! id = "to-crater"
//! type = "follow_route"  # a route of the program's network (below)
//! route = "leg1-r0"
//! alternatives = ["leg1-r1"]   # routes the rover may switch to (same goal)
//!
//! [[network.routes]]     # the route network (crate::route), metres,
//! id = "leg1-r0"         # quantised to centimetres when read
//! points = [[0.0, 0.0], [10.0, 2.0], [20.0, 0.0]]
//! [[network.routes]]
//! id = "leg1-r1"
//! points = [[0.0, 0.0], [10.0, -3.0], [20.0, 0.0]]
//! [[network.branch_points]]
//! id = "leg1-b0"
//! at = [0.0, 0.0]
//! routes = ["leg1-r0", "leg1-r1"]
//! ```
//!
//! It is validated before it leaves Earth and again on board
//! ([`Teleprogram::validate`]): an invalid program is refused whole, with the
//! task index and the reason, and never half-executed. Every route a
//! `follow_route` names, as route or alternative, must be in the program's
//! network, and each alternative must end where its route ends.

use serde::{Deserialize, Serialize};

use crate::corridor::{CorridorMap, CorridorMapFile};
use crate::route::{BranchPoint, Route, RouteNetwork, point_cm, point_m};

/// Longest mission-time duration a single task may ask for: one sol.
pub const MAX_TASK_DURATION_S: f64 = 88_775.0;
/// Largest coordinate magnitude a waypoint may have (site frame, metres).
pub const MAX_COORDINATE_M: f64 = 100_000.0;
/// Most tasks in one program.
pub const MAX_TASKS: usize = 1000;
/// Most waypoints in one `move_to`.
pub const MAX_WAYPOINTS: usize = 1000;
/// Largest `transmit` request, bytes.
pub const MAX_TRANSMIT_BYTES: u64 = 1 << 30;
/// Most captures of one `model_worksite`.
pub const MAX_WORKSITE_VIEWS: u32 = 24;
/// Largest `model_worksite` half side, metres (the mast sees well to about 10 m).
pub const MAX_WORKSITE_RADIUS_M: f64 = 10.0;

/// A teleprogram as it travels and executes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Teleprogram {
    /// Program identifier (letters, digits, `-`, `_`, `.`).
    pub id: String,
    /// The tasks, executed in order.
    pub tasks: Vec<Task>,
    /// The route network the `follow_route` tasks name (none for a program of
    /// bare waypoints).
    pub network: Option<RouteNetwork>,
    /// The orbital map of the routes' corridor, for the rover to localise against
    /// (none: the rover keeps dead reckoning).
    pub map: Option<CorridorMap>,
}

/// One task of a teleprogram.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Task {
    /// Task identifier, unique in the program.
    pub id: String,
    /// What to do.
    pub action: TaskAction,
}

/// What a task does.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum TaskAction {
    /// Drive through the waypoints in order (site frame, metres).
    MoveTo {
        /// `[x, y]` waypoints.
        waypoints: Vec<[f64; 2]>,
    },
    /// Do nothing for a while.
    Wait {
        /// Mission seconds.
        duration_s: f64,
    },
    /// A worksite experiment.
    Experiment {
        /// Which experiment.
        name: String,
        /// Mission seconds.
        duration_s: f64,
    },
    /// Send a product the rover holds home: its files, highest priority first, each
    /// whole, as many as fit in `bytes`.
    Transmit {
        /// Which product (an experiment's name: its record; a worksite model's name).
        product: String,
        /// The quota, bytes.
        bytes: u64,
    },
    /// Model the worksite: a panorama of mast captures round the rover fused into a
    /// DEM and an ortho-image (`vap_mapping::worksite`), held on board as `product`.
    ModelWorksite {
        /// The product it makes.
        product: String,
        /// Captures, evenly round the mast.
        views: u32,
        /// Half side of the modelled square, metres.
        radius_m: f64,
    },
    /// Drive a route of the program's network, from the vertex nearest the rover
    /// to its end.
    FollowRoute {
        /// The route's id.
        route: String,
        /// Routes the rover may switch to when this one is blocked (each ends where
        /// `route` ends), in order of preference.
        alternatives: Vec<String>,
    },
}

impl TaskAction {
    /// The `type` name used in files.
    pub fn type_name(&self) -> &'static str {
        match self {
            TaskAction::MoveTo { .. } => "move_to",
            TaskAction::Wait { .. } => "wait",
            TaskAction::Experiment { .. } => "experiment",
            TaskAction::Transmit { .. } => "transmit",
            TaskAction::ModelWorksite { .. } => "model_worksite",
            TaskAction::FollowRoute { .. } => "follow_route",
        }
    }
}

/// Why a teleprogram is refused.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{}", self.describe())]
pub struct TeleprogramError {
    /// The offending task's index (0-based), when the problem is in a task.
    pub task_index: Option<usize>,
    /// The offending task's id, when known.
    pub task_id: Option<String>,
    /// What is wrong.
    pub reason: String,
}

impl TeleprogramError {
    fn program(reason: impl Into<String>) -> Self {
        TeleprogramError { task_index: None, task_id: None, reason: reason.into() }
    }
    fn task(index: usize, id: &str, reason: impl Into<String>) -> Self {
        TeleprogramError { task_index: Some(index), task_id: Some(id.to_string()), reason: reason.into() }
    }
    fn describe(&self) -> String {
        match (self.task_index, &self.task_id) {
            (Some(i), Some(id)) => format!("task {i} ({id:?}): {}", self.reason),
            (Some(i), None) => format!("task {i}: {}", self.reason),
            _ => format!("teleprogram: {}", self.reason),
        }
    }
}

/// Why a teleprogram file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum TeleprogramFileError {
    /// Not valid TOML, or a field of the wrong type or name.
    #[error("{0}")]
    Parse(String),
    /// Well-formed but invalid.
    #[error(transparent)]
    Invalid(#[from] TeleprogramError),
}

/// The rule of every id of a program: 1-64 letters, digits, `-`, `_`, `.`, `:`; the
/// reason names `what`.
pub fn check_id(what: &str, id: &str) -> Result<(), String> {
    if id.is_empty() {
        return Err(format!("{what} must not be empty"));
    }
    if id.len() > 64 {
        return Err(format!("{what} is longer than 64 characters"));
    }
    if let Some(c) = id.chars().find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.' | ':'))) {
        return Err(format!("{what} {id:?} has the character {c:?} (allowed: letters, digits, - _ . :)"));
    }
    Ok(())
}

fn check_duration(d: f64) -> Result<(), String> {
    if !d.is_finite() || d <= 0.0 {
        return Err(format!("duration_s must be a finite number > 0 (got {d})"));
    }
    if d > MAX_TASK_DURATION_S {
        return Err(format!("duration_s {d} is longer than one sol ({MAX_TASK_DURATION_S} s)"));
    }
    Ok(())
}

impl Teleprogram {
    /// Checks every rule; the first violation is returned.
    pub fn validate(&self) -> Result<(), TeleprogramError> {
        check_id("id", &self.id).map_err(TeleprogramError::program)?;
        if self.tasks.is_empty() {
            return Err(TeleprogramError::program("has no tasks"));
        }
        if self.tasks.len() > MAX_TASKS {
            return Err(TeleprogramError::program(format!("has {} tasks (at most {MAX_TASKS})", self.tasks.len())));
        }
        if let Some(network) = &self.network {
            network.validate().map_err(TeleprogramError::program)?;
        }
        if let Some(map) = &self.map {
            map.validate().map_err(TeleprogramError::program)?;
        }
        let mut seen = std::collections::BTreeMap::new();
        for (i, task) in self.tasks.iter().enumerate() {
            let err = |r: String| TeleprogramError::task(i, &task.id, r);
            check_id("id", &task.id).map_err(err)?;
            if let Some(first) = seen.insert(task.id.as_str(), i) {
                return Err(err(format!("id {:?} is already used by task {first}", task.id)));
            }
            match &task.action {
                TaskAction::MoveTo { waypoints } => {
                    if waypoints.is_empty() {
                        return Err(err("move_to has no waypoint".into()));
                    }
                    if waypoints.len() > MAX_WAYPOINTS {
                        return Err(err(format!(
                            "move_to has {} waypoints (at most {MAX_WAYPOINTS})",
                            waypoints.len()
                        )));
                    }
                    for (w, p) in waypoints.iter().enumerate() {
                        if !p.iter().all(|c| c.is_finite() && c.abs() <= MAX_COORDINATE_M) {
                            return Err(err(format!(
                                "waypoint {w} {p:?} is not a finite point within {MAX_COORDINATE_M} m of the site origin"
                            )));
                        }
                    }
                }
                TaskAction::Wait { duration_s } => check_duration(*duration_s).map_err(err)?,
                TaskAction::Experiment { name, duration_s } => {
                    check_id("experiment name", name).map_err(err)?;
                    check_duration(*duration_s).map_err(err)?;
                }
                TaskAction::Transmit { product, bytes } => {
                    check_id("product", product).map_err(err)?;
                    if *bytes == 0 || *bytes > MAX_TRANSMIT_BYTES {
                        return Err(err(format!("bytes must be between 1 and {MAX_TRANSMIT_BYTES} (got {bytes})")));
                    }
                }
                TaskAction::ModelWorksite { product, views, radius_m } => {
                    check_id("product", product).map_err(err)?;
                    if *views == 0 || *views > MAX_WORKSITE_VIEWS {
                        return Err(err(format!("views must be between 1 and {MAX_WORKSITE_VIEWS} (got {views})")));
                    }
                    if !(radius_m.is_finite() && *radius_m >= 0.5 && *radius_m <= MAX_WORKSITE_RADIUS_M) {
                        return Err(err(format!(
                            "radius_m must be between 0.5 and {MAX_WORKSITE_RADIUS_M} m (got {radius_m})"
                        )));
                    }
                }
                TaskAction::FollowRoute { route, alternatives } => {
                    let Some(network) = &self.network else {
                        return Err(err(format!("follow_route names route {route:?} but the program has no network")));
                    };
                    let Some(main) = network.route(route) else {
                        return Err(err(format!("route {route:?} is not in the program's network")));
                    };
                    let mut named = std::collections::BTreeSet::from([route.as_str()]);
                    for alt in alternatives {
                        let Some(a) = network.route(alt) else {
                            return Err(err(format!("alternative {alt:?} is not in the program's network")));
                        };
                        if !named.insert(alt.as_str()) {
                            return Err(err(format!("route {alt:?} is named twice")));
                        }
                        if a.points_cm.last() != main.points_cm.last() {
                            return Err(err(format!(
                                "alternative {alt:?} ends at {:?}, not where route {route:?} ends ({:?})",
                                a.points_cm.last().map(|&p| point_m(p)),
                                main.points_cm.last().map(|&p| point_m(p))
                            )));
                        }
                    }
                }
            }
        }
        Ok(())
    }

    /// Reads and validates a teleprogram written in TOML.
    pub fn from_toml_str(text: &str) -> Result<Teleprogram, TeleprogramFileError> {
        let file: ProgramFile = toml::from_str(text).map_err(|e| TeleprogramFileError::Parse(e.to_string()))?;
        let program = file.into_program()?;
        program.validate()?;
        Ok(program)
    }

    /// Writes the program as TOML in the file form.
    pub fn to_toml_string(&self) -> String {
        let file = ProgramFile::from(self);
        // Not the pretty form: it writes every point of a route on four lines.
        toml::to_string(&file).unwrap_or_else(|e| format!("# could not write the teleprogram: {e}\n"))
    }
}

/// The file form of a teleprogram (see the module docs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProgramFile {
    /// Program identifier.
    pub id: String,
    /// The tasks.
    pub tasks: Vec<TaskFile>,
    /// The route network, metres.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub network: Option<NetworkFile>,
    /// The corridor's orbital map.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub map: Option<CorridorMapFile>,
}

/// The file form of a route network: metres, quantised to centimetres when read.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetworkFile {
    /// The routes, best first.
    pub routes: Vec<RouteFile>,
    /// Where routes meet.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub branch_points: Vec<BranchPointFile>,
}

/// The file form of a route.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RouteFile {
    /// Route id.
    pub id: String,
    /// `[x, y]` vertices, metres.
    pub points: Vec<[f64; 2]>,
}

/// The file form of a branch point.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BranchPointFile {
    /// Branch point id.
    pub id: String,
    /// `[x, y]`, metres.
    pub at: [f64; 2],
    /// The routes that meet there.
    pub routes: Vec<String>,
}

impl NetworkFile {
    /// The file form of a network.
    pub fn from_network(n: &RouteNetwork) -> NetworkFile {
        NetworkFile {
            routes: n.routes.iter().map(|r| RouteFile { id: r.id.clone(), points: r.points_m() }).collect(),
            branch_points: n
                .branch_points
                .iter()
                .map(|b| BranchPointFile { id: b.id.clone(), at: point_m(b.at_cm), routes: b.routes.clone() })
                .collect(),
        }
    }

    /// The network, every coordinate checked and quantised; does not validate the
    /// network's rules.
    pub fn into_network(self) -> Result<RouteNetwork, TeleprogramError> {
        let on_site = |p: [f64; 2]| p.iter().all(|c| c.is_finite() && c.abs() <= MAX_COORDINATE_M);
        let mut routes = Vec::with_capacity(self.routes.len());
        for r in self.routes {
            if let Some((k, p)) = r.points.iter().enumerate().find(|(_, p)| !on_site(**p)) {
                return Err(TeleprogramError::program(format!(
                    "route {:?} point {k} {p:?} is not a finite point within {MAX_COORDINATE_M} m of the site origin",
                    r.id
                )));
            }
            routes.push(Route { id: r.id, points_cm: r.points.into_iter().map(point_cm).collect() });
        }
        let mut branch_points = Vec::with_capacity(self.branch_points.len());
        for b in self.branch_points {
            if !on_site(b.at) {
                return Err(TeleprogramError::program(format!(
                    "branch point {:?} at {:?} is not a finite point within {MAX_COORDINATE_M} m of the site origin",
                    b.id, b.at
                )));
            }
            branch_points.push(BranchPoint { id: b.id, at_cm: point_cm(b.at), routes: b.routes });
        }
        Ok(RouteNetwork { routes, branch_points })
    }
}

/// The file form of a task.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum TaskFile {
    /// `type = "move_to"`: `to = [x, y]` or `waypoints = [[x, y], ...]`.
    MoveTo {
        /// Task id (default `t<index>`).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        id: Option<String>,
        /// A single waypoint.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        to: Option<[f64; 2]>,
        /// A list of waypoints.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        waypoints: Option<Vec<[f64; 2]>>,
    },
    /// `type = "wait"`.
    Wait {
        /// Task id.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        id: Option<String>,
        /// Mission seconds.
        duration_s: f64,
    },
    /// `type = "experiment"`.
    Experiment {
        /// Task id.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        id: Option<String>,
        /// Which experiment.
        name: String,
        /// Mission seconds.
        duration_s: f64,
    },
    /// `type = "transmit"`.
    Transmit {
        /// Task id.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        id: Option<String>,
        /// Which product.
        product: String,
        /// How many bytes.
        bytes: u64,
    },
    /// `type = "model_worksite"`.
    ModelWorksite {
        /// Task id.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        id: Option<String>,
        /// The product it makes.
        product: String,
        /// Captures round the mast.
        views: u32,
        /// Half side of the modelled square, metres.
        radius_m: f64,
    },
    /// `type = "follow_route"`.
    FollowRoute {
        /// Task id.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        id: Option<String>,
        /// The route's id.
        route: String,
        /// Routes it may switch to.
        #[serde(default, skip_serializing_if = "Vec::is_empty")]
        alternatives: Vec<String>,
    },
}

impl From<&Teleprogram> for ProgramFile {
    fn from(p: &Teleprogram) -> Self {
        ProgramFile {
            id: p.id.clone(),
            tasks: p.tasks.iter().map(TaskFile::from_task).collect(),
            network: p.network.as_ref().map(NetworkFile::from_network),
            map: p.map.as_ref().map(CorridorMapFile::from_map),
        }
    }
}

impl ProgramFile {
    /// Converts to the typed program (ids defaulted); does not validate.
    pub fn into_program(self) -> Result<Teleprogram, TeleprogramError> {
        let mut tasks = Vec::with_capacity(self.tasks.len());
        for (i, t) in self.tasks.into_iter().enumerate() {
            let default_id = || format!("t{i}");
            let (id, action) = match t {
                TaskFile::MoveTo { id, to, waypoints } => {
                    let id = id.unwrap_or_else(default_id);
                    let waypoints = match (to, waypoints) {
                        (Some(p), None) => vec![p],
                        (None, Some(w)) => w,
                        (Some(_), Some(_)) => {
                            return Err(TeleprogramError::task(i, &id, "move_to takes `to` or `waypoints`, not both"));
                        }
                        (None, None) => {
                            return Err(TeleprogramError::task(i, &id, "move_to needs `to = [x, y]` or `waypoints`"));
                        }
                    };
                    (id, TaskAction::MoveTo { waypoints })
                }
                TaskFile::Wait { id, duration_s } => (id.unwrap_or_else(default_id), TaskAction::Wait { duration_s }),
                TaskFile::Experiment { id, name, duration_s } => {
                    (id.unwrap_or_else(default_id), TaskAction::Experiment { name, duration_s })
                }
                TaskFile::Transmit { id, product, bytes } => {
                    (id.unwrap_or_else(default_id), TaskAction::Transmit { product, bytes })
                }
                TaskFile::ModelWorksite { id, product, views, radius_m } => {
                    (id.unwrap_or_else(default_id), TaskAction::ModelWorksite { product, views, radius_m })
                }
                TaskFile::FollowRoute { id, route, alternatives } => {
                    (id.unwrap_or_else(default_id), TaskAction::FollowRoute { route, alternatives })
                }
            };
            tasks.push(Task { id, action });
        }
        let network = self.network.map(NetworkFile::into_network).transpose()?;
        let map = self.map.map(CorridorMapFile::into_map).transpose().map_err(TeleprogramError::program)?;
        Ok(Teleprogram { id: self.id, tasks, network, map })
    }
}

impl TaskFile {
    fn from_task(task: &Task) -> TaskFile {
        let id = Some(task.id.clone());
        match &task.action {
            TaskAction::MoveTo { waypoints } => TaskFile::MoveTo { id, to: None, waypoints: Some(waypoints.clone()) },
            TaskAction::Wait { duration_s } => TaskFile::Wait { id, duration_s: *duration_s },
            TaskAction::Experiment { name, duration_s } => {
                TaskFile::Experiment { id, name: name.clone(), duration_s: *duration_s }
            }
            TaskAction::Transmit { product, bytes } => {
                TaskFile::Transmit { id, product: product.clone(), bytes: *bytes }
            }
            TaskAction::ModelWorksite { product, views, radius_m } => {
                TaskFile::ModelWorksite { id, product: product.clone(), views: *views, radius_m: *radius_m }
            }
            TaskAction::FollowRoute { route, alternatives } => {
                TaskFile::FollowRoute { id, route: route.clone(), alternatives: alternatives.clone() }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
id = "sol-12"
[[tasks]]
id = "drive-1"
type = "move_to"
waypoints = [[10.0, 0.0], [12.0, 5.0]]
[[tasks]]
type = "move_to"
to = [3.0, 4.0]
[[tasks]]
id = "soil"
type = "experiment"
name = "soil-sample"
duration_s = 600
[[tasks]]
type = "wait"
duration_s = 60
[[tasks]]
id = "send"
type = "transmit"
product = "soil"
bytes = 20000
"#;

    #[test]
    fn a_good_file_reads_with_default_ids() {
        let p = Teleprogram::from_toml_str(GOOD).unwrap();
        assert_eq!(p.tasks.len(), 5);
        assert_eq!(p.tasks[1].id, "t1");
        assert_eq!(p.tasks[1].action, TaskAction::MoveTo { waypoints: vec![[3.0, 4.0]] });
        assert_eq!(p.tasks[3].id, "t3");
    }

    #[test]
    fn the_file_form_round_trips() {
        let p = Teleprogram::from_toml_str(GOOD).unwrap();
        let again = Teleprogram::from_toml_str(&p.to_toml_string()).unwrap();
        assert_eq!(p, again);
    }

    fn error_of(text: &str) -> String {
        Teleprogram::from_toml_str(text).unwrap_err().to_string()
    }

    #[test]
    fn errors_name_the_task_and_the_reason() {
        let e = error_of("id = \"p\"\n[[tasks]]\nid = \"a\"\ntype = \"wait\"\nduration_s = -1\n");
        assert_eq!(e, "task 0 (\"a\"): duration_s must be a finite number > 0 (got -1)");
        let e = error_of(
            "id = \"p\"\n[[tasks]]\nid = \"a\"\ntype = \"wait\"\nduration_s = 1\n[[tasks]]\nid = \"a\"\ntype = \"wait\"\nduration_s = 1\n",
        );
        assert_eq!(e, "task 1 (\"a\"): id \"a\" is already used by task 0");
        let e = error_of("id = \"p\"\n[[tasks]]\ntype = \"move_to\"\n");
        assert!(e.contains("task 0") && e.contains("needs `to"), "{e}");
        let e = error_of("id = \"p\"\ntasks = []\n");
        assert_eq!(e, "teleprogram: has no tasks");
        let e = error_of("id = \"p q\"\n[[tasks]]\ntype = \"wait\"\nduration_s = 1\n");
        assert!(e.contains("' '"), "{e}");
    }

    #[test]
    fn unknown_fields_and_types_are_refused_by_name() {
        let e = error_of("id = \"p\"\n[[tasks]]\ntype = \"wait\"\nduration = 1\n");
        assert!(e.contains("duration"), "{e}");
        let e = error_of("id = \"p\"\n[[tasks]]\ntype = \"fly\"\n");
        assert!(e.contains("fly"), "{e}");
    }

    #[test]
    fn waypoints_must_be_finite_and_on_the_site() {
        let p = Teleprogram {
            id: "p".into(),
            tasks: vec![Task { id: "m".into(), action: TaskAction::MoveTo { waypoints: vec![[0.0, f64::NAN]] } }],
            network: None,
            map: None,
        };
        let e = p.validate().unwrap_err();
        assert_eq!(e.task_index, Some(0));
        assert!(e.reason.contains("waypoint 0"), "{}", e.reason);
    }

    const ROUTES: &str = r#"
id = "p"
[[tasks]]
id = "go"
type = "follow_route"
route = "a"
alternatives = ["b"]
[[network.routes]]
id = "a"
points = [[0.0, 0.0], [10.0, 2.0], [20.0, 0.0]]
[[network.routes]]
id = "b"
points = [[0.0, 0.0], [10.0, -3.0], [20.0, 0.0]]
[[network.branch_points]]
id = "s"
at = [0.0, 0.0]
routes = ["a", "b"]
"#;

    #[test]
    fn a_program_with_a_network_reads_quantised_and_round_trips() {
        let p = Teleprogram::from_toml_str(ROUTES).unwrap();
        let n = p.network.as_ref().unwrap();
        assert_eq!(n.routes[1].points_cm, vec![[0, 0], [1000, -300], [2000, 0]]);
        assert_eq!(p.tasks[0].action, TaskAction::FollowRoute { route: "a".into(), alternatives: vec!["b".into()] });
        assert_eq!(Teleprogram::from_toml_str(&p.to_toml_string()).unwrap(), p);
        // With the corridor's map: base64 in the file, bounds checked.
        let map = CorridorMap {
            origin_cm: [-100, 200],
            spacing_cm: 100,
            width: 3,
            height: 2,
            quantum_mm: 20,
            base_mm: 0,
            data: vec![120, 156, 1, 2],
        };
        let with_map = Teleprogram { map: Some(map.clone()), ..p.clone() };
        let text = with_map.to_toml_string();
        assert!(text.contains("[map]") && text.contains("data_base64 = \"eJwBAg==\""), "{text}");
        assert_eq!(Teleprogram::from_toml_str(&text).unwrap(), with_map);
        let empty = Teleprogram { map: Some(CorridorMap { width: 0, ..map }), ..p };
        assert!(empty.validate().unwrap_err().to_string().contains("0 x 2 posts"));
        let e = error_of(&text.replace("eJwBAg==", "???"));
        assert!(e.contains("not base64"), "{e}");
    }

    #[test]
    fn every_route_reference_is_checked() {
        let e = error_of(&ROUTES.replace("route = \"a\"", "route = \"z\""));
        assert_eq!(e, "task 0 (\"go\"): route \"z\" is not in the program's network");
        let e = error_of(&ROUTES.replace("alternatives = [\"b\"]", "alternatives = [\"c\"]"));
        assert_eq!(e, "task 0 (\"go\"): alternative \"c\" is not in the program's network");
        let e = error_of(&ROUTES.replace("alternatives = [\"b\"]", "alternatives = [\"a\"]"));
        assert!(e.contains("\"a\" is named twice"), "{e}");
        let e = error_of(&ROUTES.replace("[10.0, -3.0], [20.0, 0.0]", "[10.0, -3.0], [20.0, 1.0]"));
        assert!(e.contains("alternative \"b\" ends at Some([20.0, 1.0])"), "{e}");
        let no_network = ROUTES.split("[[network.routes]]").next().unwrap();
        let e = error_of(no_network);
        assert!(e.contains("has no network"), "{e}");
        let e = error_of(&ROUTES.replace("routes = [\"a\", \"b\"]", "routes = [\"a\", \"q\"]"));
        assert!(e.starts_with("teleprogram: branch point \"s\" names route \"q\""), "{e}");
        let e = error_of(&ROUTES.replace("[10.0, 2.0]", "[10.0, nan]"));
        assert!(e.contains("route \"a\" point 1"), "{e}");
    }
}
