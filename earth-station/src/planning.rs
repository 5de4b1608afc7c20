//! Planning the teleprogram on the site map: from the rover's start to each goal
//! in turn, a route network on the orbital DEM and its layers
//! (`vap_mapping::routes`), and from them the task-level program: for each goal a
//! `follow_route` along the best route with the others as its alternatives, then
//! the goal's experiment and the transmission of its record, then (with
//! `worksite_bytes`) the worksite's model ([`WORKSITE_VIEWS`] views,
//! [`WORKSITE_RADIUS_M`]) and the transmission of its files. No network here: the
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
use vap_dem::Dem;
use vap_link::model::{Priority, delivery_if_alone};
use vap_mapping::layers::Layers;
use vap_mapping::routes::{self, PlannedNetwork, RouteParams};
use vap_protocol::route::RouteNetwork;
use vap_protocol::{Envelope, Message, Node, Task, TaskAction, Teleprogram, TeleprogramError};

/// Captures of a planned worksite model: every 30 degrees round the mast (the mast's
/// cameras see about 28 degrees across).
pub const WORKSITE_VIEWS: u32 = 12;
/// Half side of a planned worksite model, metres.
pub const WORKSITE_RADIUS_M: f64 = 4.0;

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
    /// The layers for the scenario's rover could not be computed.
    #[error("map layers for the scenario's rover: {0}")]
    Layers(vap_mapping::layers::LayerError),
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
    /// The corridor's map could not be made.
    #[error("the corridor's map: {0}")]
    Corridor(vap_mapping::corridor::CorridorError),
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
    dem: &Dem,
    map_layers: &Layers,
    start_m: [f64; 2],
    earth: &EarthSection,
    params: &RouteParams,
) -> Result<PlannedProgram, PlanError> {
    // The map's layers are for the default rover; a scenario's own rover gets its own.
    let own;
    let layers = if map_layers.params == params.rover {
        map_layers
    } else {
        own = vap_mapping::layers::compute_layers(dem, &params.rover).map_err(PlanError::Layers)?;
        &own
    };
    let mut from = start_m;
    let mut network = RouteNetwork::default();
    let mut tasks = Vec::new();
    let mut legs = Vec::with_capacity(earth.goals.len());
    for (index, goal) in earth.goals.iter().enumerate() {
        let stem = goal.stem(index);
        let planned = routes::plan_network(dem, layers, params, from, goal.at, &format!("{stem}-"))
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
        if let Some(name) = goal.experiment.as_ref().filter(|_| goal.transmit_bytes > 0) {
            tasks.push(Task {
                id: format!("{stem}-send"),
                action: TaskAction::Transmit { product: name.clone(), bytes: goal.transmit_bytes },
            });
        }
        if goal.worksite_bytes > 0 {
            let product = format!("{stem}-worksite");
            tasks.push(Task {
                id: format!("{stem}-worksite"),
                action: TaskAction::ModelWorksite {
                    product: product.clone(),
                    views: WORKSITE_VIEWS,
                    radius_m: WORKSITE_RADIUS_M,
                },
            });
            tasks.push(Task {
                id: format!("{stem}-send-worksite"),
                action: TaskAction::Transmit { product, bytes: goal.worksite_bytes },
            });
        }
        network.extend(planned.network.clone()).map_err(PlanError::Network)?;
        // The next leg starts where this one ends, as the rover will be.
        if let Some(end) = planned.network.routes[0].points_cm.last() {
            from = vap_protocol::route::point_m(*end);
        }
        legs.push(planned);
    }
    // The orbital map of the corridor, for the rover to localise against.
    let map = if earth.corridor_half_width_m > 0.0 {
        let polylines: Vec<Vec<[f64; 2]>> = network.routes.iter().map(|r| r.points_m()).collect();
        let m = vap_mapping::corridor::corridor_map(
            dem,
            &polylines,
            earth.corridor_half_width_m,
            vap_mapping::corridor::DEFAULT_QUANTUM_M,
        )
        .map_err(PlanError::Corridor)?;
        Some(m)
    } else {
        None
    };
    let program = Teleprogram { id: earth.program_id.clone(), tasks, network: Some(network), map };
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
    /// Size of its corridor map on the link, bytes (0: none).
    pub map_bytes: usize,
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
    // The largest header and upload sequence number the station could put on it (both
    // varints), and its signature.
    let upload = Message::TeleprogramUpload {
        program: program.clone(),
        sequence: u64::MAX,
        signature: vec![0; vap_protocol::signing::SIGNATURE_LEN],
    };
    let env = Envelope::new(Node::EarthStation, u64::MAX, sent, upload);
    let upload_bytes = vap_protocol::encode(&env).map_err(|e| PlanError::Encode(e.to_string()))?.len();
    let network_bytes = program.network.as_ref().map_or(0, RouteNetwork::wire_bytes);
    let map_bytes = program.map.as_ref().map_or(0, vap_protocol::corridor::CorridorMap::wire_bytes);
    let at = delivery_if_alone(link, Direction::Uplink, Priority::Command, sent, upload_bytes as u64)
        .map_err(|e| PlanError::Link(e.to_string()))?;
    match at {
        Some(arrives_at) if arrives_at <= deadline => {
            Ok(UplinkCheck { upload_bytes, network_bytes, map_bytes, arrives_at })
        }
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
pub fn write_products(dir: &Path, dem: &Dem, planned: &PlannedProgram) -> anyhow::Result<Vec<String>> {
    use anyhow::Context as _;
    routes::write_legs_geojson(&planned.legs, &dir.join("routes.geojson")).context("writing routes.geojson")?;
    routes::draw_legs_png(dem, &planned.legs, &dir.join("routes.png")).context("writing routes.png")?;
    let toml = dir.join("teleprogram.toml");
    std::fs::write(&toml, planned.program.to_toml_string()).with_context(|| format!("writing {}", toml.display()))?;
    Ok(vec!["routes.geojson".into(), "routes.png".into(), "teleprogram.toml".into()])
}

#[cfg(test)]
mod tests {
    use super::*;
    use vap_config::scenario::Goal;
    use vap_mapping::layers::{TraversabilityParams, compute_layers};

    /// 60 m x 40 m of gentle slope (2 %, rising to the east) at 0.5 m posts.
    fn map() -> (Dem, Layers) {
        let dem = Dem::from_fn(-10.0, -20.0, 0.5, 121, 81, |x, _| (0.02 * x) as f32).unwrap();
        let layers = compute_layers(&dem, &TraversabilityParams::default()).unwrap();
        (dem, layers)
    }

    fn goal(at: [f64; 2], name: Option<&str>, experiment: Option<&str>, transmit_bytes: u64) -> Goal {
        Goal {
            at,
            name: name.map(str::to_string),
            experiment: experiment.map(str::to_string),
            experiment_s: 60.0,
            transmit_bytes,
            worksite_bytes: 0,
        }
    }

    fn earth(goals: Vec<Goal>) -> EarthSection {
        EarthSection { goals, ..EarthSection::default() }
    }

    #[test]
    fn each_goal_is_a_leg_followed_by_its_experiment_and_its_data() {
        let (dem, layers) = map();
        let modelled = Goal { worksite_bytes: 5000, ..goal([40.0, -10.0], None, None, 0) };
        let e = earth(vec![goal([20.0, 5.0], Some("a"), Some("soil"), 1000), modelled]);
        let p = plan_program(&dem, &layers, [0.0, 0.0], &e, &RouteParams::default()).unwrap();
        let ids: Vec<&str> = p.program.tasks.iter().map(|t| t.id.as_str()).collect();
        assert_eq!(ids, ["a-drive", "a-soil", "a-send", "goal-2-drive", "goal-2-worksite", "goal-2-send-worksite"]);
        assert_eq!(
            p.program.tasks[4].action,
            TaskAction::ModelWorksite { product: "goal-2-worksite".into(), views: 12, radius_m: 4.0 }
        );
        assert_eq!(p.program.tasks[5].action, TaskAction::Transmit { product: "goal-2-worksite".into(), bytes: 5000 });
        let TaskAction::FollowRoute { route, alternatives } = &p.program.tasks[0].action else { panic!() };
        assert_eq!(route, "a-r0");
        assert!(alternatives.iter().all(|a| a.starts_with("a-r")), "{alternatives:?}");
        assert_eq!(p.program.tasks[2].action, TaskAction::Transmit { product: "soil".into(), bytes: 1000 });
        // The second leg starts where the first ends, and ends at its goal.
        let net = p.program.network.as_ref().unwrap();
        let (r0, r1) = (net.route("a-r0").unwrap(), net.route("goal-2-r0").unwrap());
        assert_eq!(r0.points_cm.last(), r1.points_cm.first());
        assert_eq!(r0.points_cm[0], [0, 0]);
        assert_eq!(r1.points_cm.last(), Some(&[4000, -1000]));
        assert_eq!(p.legs.len(), 2);
        p.program.validate().unwrap();
    }

    #[test]
    fn a_goal_off_the_map_is_named() {
        let (dem, layers) = map();
        let e = earth(vec![goal([20.0, 5.0], Some("a"), None, 0), goal([500.0, 0.0], Some("far"), None, 0)]);
        let err = plan_program(&dem, &layers, [0.0, 0.0], &e, &RouteParams::default()).unwrap_err().to_string();
        assert!(err.starts_with("goal 1 (far) at (500.0, 0.0) m:"), "{err}");
    }

    #[test]
    fn an_upload_the_uplink_cannot_deliver_before_the_deadline_is_refused() {
        let (dem, layers) = map();
        let e = earth(vec![goal([40.0, 5.0], None, None, 0)]);
        let p = plan_program(&dem, &layers, [0.0, 0.0], &e, &RouteParams::default()).unwrap();
        let mut link = LinkConfig::default();
        let at = MissionTime::from_secs_f64(100.0);
        let ok = check_uplink(&p.program, &link, at, MissionTime::from_secs_f64(10_000.0)).unwrap();
        // 2000 bit/s and 180 s of light time: bytes x 8 / 2000 s, then the light time.
        let expected = 100.0 + ok.upload_bytes as f64 * 8.0 / 2000.0 + 180.0;
        assert!((ok.arrives_at.as_secs_f64() - expected).abs() < 1e-3, "{ok:?}");
        assert!(ok.network_bytes > 0 && ok.network_bytes < ok.upload_bytes);
        // The corridor's map travels in the upload too, and reads back on board.
        assert!(ok.map_bytes > 0 && ok.network_bytes + ok.map_bytes < ok.upload_bytes, "{ok:?}");
        let corridor = vap_mapping::corridor::read_corridor(p.program.map.as_ref().unwrap()).unwrap();
        assert!(corridor.known_count() > 100 && corridor.known_count() < dem.known_count());
        let none = earth(vec![goal([40.0, 5.0], None, None, 0)]);
        let none = EarthSection { corridor_half_width_m: 0.0, ..none };
        assert_eq!(plan_program(&dem, &layers, [0.0, 0.0], &none, &RouteParams::default()).unwrap().program.map, None);
        // At 1 bit/s it would take over 40 minutes: longer than the mission has left.
        link.uplink.bandwidth_bps = vap_config::link::Bandwidth::BitsPerSecond(1.0);
        let err = check_uplink(&p.program, &link, at, MissionTime::from_secs_f64(1000.0)).unwrap_err().to_string();
        assert!(err.contains("would reach the rover at") && err.contains("after the mission's deadline"), "{err}");
    }
}
