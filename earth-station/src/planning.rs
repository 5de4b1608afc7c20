//! Planning the teleprogram on the site map: from the rover's start to each goal
//! in turn, a route network on the orbital DEM and its layers
//! (`vap_mapping::routes`), and from them the task-level program: for each goal a
//! `follow_route` along the best route with the others as its alternatives, then
//! the goal's experiment and the transmission of its data. No network here: the
//! station runs [`plan_program`] on a blocking thread and writes what it made
//! with [`write_products`].
//!
//! Before anything leaves Earth the program is validated as the rover will
//! validate it, and [`check_uplink`] refuses one the uplink could not deliver
//! before the mission's deadline (bandwidth, contact windows and light time of
//! the link as the operator knows it).

use std::path::Path;

use vap_clock::MissionTime;
use vap_config::link::{Direction, LinkConfig};
use vap_config::scenario::EarthSection;
use vap_link::model::{Priority, delivery_if_alone};
use vap_mapping::routes::{self, PlannedNetwork, RouteParams};
use vap_mapping::site_map::SiteMap;
use vap_protocol::route::RouteNetwork;
use vap_protocol::{Envelope, Message, Node, Task, TaskAction, Teleprogram, TeleprogramError};

/// Why no program could be planned.
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    /// No route to a goal (off the map, on an obstacle, unreachable: the planner says which).
    #[error("goal {index} ({name}) at ({x:.1}, {y:.1}) m: {source}", x = at[0], y = at[1])]
    Goal {
        /// The goal's index in `earth.goals`.
        index: usize,
        /// Its name (the stem of its ids).
        name: String,
        /// Where it is.
        at: [f64; 2],
        /// The planner's reason.
        source: routes::RouteError,
    },
    /// The legs' networks could not be joined (an id used twice).
    #[error("joining the route networks: {0}")]
    Network(String),
    /// The program is not valid (the rover would refuse it).
    #[error("the planned program is invalid: {0}")]
    Invalid(#[from] TeleprogramError),
    /// The uplink cannot deliver it in time.
    #[error(
        "the upload of {bytes} bytes (route network {network_bytes} bytes) {when}, after the mission's deadline at {deadline}"
    )]
    TooLateForTheUplink {
        /// Size of the upload on the link.
        bytes: usize,
        /// Size of its route network.
        network_bytes: usize,
        /// When it would arrive (or that it never would).
        when: String,
        /// The mission's deadline.
        deadline: MissionTime,
    },
    /// The program could not be encoded for the link.
    #[error("encoding the upload: {0}")]
    Encode(String),
    /// The link model refused the link configuration.
    #[error("the link configuration: {0}")]
    Link(String),
}

/// What [`plan_program`] made.
#[derive(Debug, Clone)]
pub struct PlannedProgram {
    /// The program, validated.
    pub program: Teleprogram,
    /// The network of each leg, in goal order (leg `i` ends at goal `i`).
    pub legs: Vec<PlannedNetwork>,
}

/// Plans a route network from `start_m` to each goal in turn and the program along it.
pub fn plan_program(
    map: &SiteMap,
    start_m: [f64; 2],
    earth: &EarthSection,
    params: &RouteParams,
) -> Result<PlannedProgram, PlanError> {
    let mut from = start_m;
    let mut network = RouteNetwork::default();
    let mut tasks = Vec::new();
    let mut legs = Vec::with_capacity(earth.goals.len());
    for (index, goal) in earth.goals.iter().enumerate() {
        let stem = goal.stem(index);
        let planned = routes::plan_network(&map.dem, &map.layers, params, from, goal.at, &format!("{stem}-"))
            .map_err(|source| PlanError::Goal { index, name: stem.clone(), at: goal.at, source })?;
        let ids: Vec<String> = planned.network.routes.iter().map(|r| r.id.clone()).collect();
        tasks.push(Task {
            id: format!("{stem}-drive"),
            action: TaskAction::FollowRoute { route: ids[0].clone(), alternatives: ids[1..].to_vec() },
        });
        if let Some(name) = &goal.experiment {
            tasks.push(Task {
                id: format!("{stem}-{name}"),
                action: TaskAction::Experiment { name: name.clone(), duration_s: goal.experiment_s },
            });
        }
        if goal.transmit_bytes > 0 {
            let product = goal.experiment.clone().unwrap_or_else(|| stem.clone());
            tasks.push(Task {
                id: format!("{stem}-send"),
                action: TaskAction::Transmit { product, bytes: goal.transmit_bytes },
            });
        }
        network.extend(planned.network.clone()).map_err(PlanError::Network)?;
        // The next leg starts where this one ends, as the rover will be.
        if let Some(end) = planned.network.routes[0].points_cm.last() {
            from = vap_protocol::route::point_m(*end);
        }
        legs.push(planned);
    }
    let program = Teleprogram { id: earth.program_id.clone(), tasks, network: Some(network) };
    program.validate()?;
    Ok(PlannedProgram { program, legs })
}

/// What the uplink check found.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct UplinkCheck {
    /// Size of the upload message on the link, bytes.
    pub upload_bytes: usize,
    /// Size of its route network on the link, bytes.
    pub network_bytes: usize,
    /// When it would reach the rover if sent at the given time, alone on the link.
    pub arrives_at: MissionTime,
}

/// Refuses a program the uplink could not deliver before `deadline` if sent at `sent`.
pub fn check_uplink(
    program: &Teleprogram,
    link: &LinkConfig,
    sent: MissionTime,
    deadline: MissionTime,
) -> Result<UplinkCheck, PlanError> {
    // The largest header the station could put on it (the sequence number is a varint).
    let env =
        Envelope::new(Node::EarthStation, u64::MAX, sent, Message::TeleprogramUpload { program: program.clone() });
    let upload_bytes = vap_protocol::encode(&env).map_err(|e| PlanError::Encode(e.to_string()))?.len();
    let network_bytes = program.network.as_ref().map_or(0, RouteNetwork::wire_bytes);
    let at = delivery_if_alone(link, Direction::Uplink, Priority::Command, sent, upload_bytes as u64)
        .map_err(|e| PlanError::Link(e.to_string()))?;
    match at {
        Some(arrives_at) if arrives_at <= deadline => Ok(UplinkCheck { upload_bytes, network_bytes, arrives_at }),
        other => Err(PlanError::TooLateForTheUplink {
            bytes: upload_bytes,
            network_bytes,
            when: match other {
                Some(t) => format!("would reach the rover at {t}"),
                None => "could never be carried by the uplink (larger than its queue, or no window left)".into(),
            },
            deadline,
        }),
    }
}

/// Writes `routes.geojson`, `routes.png` (on the hillshade) and `teleprogram.toml`
/// into `dir`; returns the file names.
pub fn write_products(dir: &Path, map: &SiteMap, planned: &PlannedProgram) -> anyhow::Result<Vec<String>> {
    use anyhow::Context as _;
    routes::write_legs_geojson(&planned.legs, &dir.join("routes.geojson")).context("writing routes.geojson")?;
    routes::draw_legs_png(&map.dem, &planned.legs, &dir.join("routes.png")).context("writing routes.png")?;
    let toml = dir.join("teleprogram.toml");
    std::fs::write(&toml, planned.program.to_toml_string()).with_context(|| format!("writing {}", toml.display()))?;
    Ok(vec!["routes.geojson".into(), "routes.png".into(), "teleprogram.toml".into()])
}
