//! The route network: safe routes on a DEM and its layers, from the rover to a goal,
//! with alternatives joined at branch points (no network, no truth).
//!
//! **Frame.** Every coordinate is in the local **site frame**: x east, y north,
//! metres from the site origin (the DEM's frame, [`vap_dem`]). The network itself is
//! the protocol's [`RouteNetwork`] (centimetres, as it travels with a teleprogram).
//!
//! **The graph.** The DEM's posts, 8-connected, inside an ellipse around the start
//! and the goal (the sum of the distances to both at most `max_stretch` times the
//! best route's length, grown until it holds the best route's stretch or the whole
//! map). Each post carries the footprint measures of [`crate::layers`] (the
//! least-squares plane of the rover's footprint, its roughness and step).
//!
//! **Hard limits.** A post is blocked when its footprint is unknown or a hazard
//! ([`TraversabilityParams::classify`]: step over the clearance, 3 x roughness over
//! the clearance, slope over the rover's tilt limit), or when it lies within
//! `keep_out_m` of such a post (a Euclidean distance transform; the keep-out is lifted
//! within `keep_out_m` + one spacing of the start and the goal so the rover can leave a
//! rock it stands by). An edge (and later every segment of the simplified polyline) is
//! blocked when, at a post it crosses, the footprint plane's **pitch along the heading**
//! or **roll across it** exceeds `max_pitch_deg` or `max_roll_deg`.
//!
//! **Cost.** Per metre: `1 + tilt_weight t^2 + roughness_weight q + hazard_weight n`,
//! with `t` the larger of pitch and roll as a fraction of its limit (tangents), `q` the
//! larger of `3 roughness / clearance` and `step / clearance`, and `n` the nearness
//! to an obstacle, 1 at the keep-out distance falling linearly to 0 at
//! `keep_out_m + hazard_decay_m`. An edge costs its length times the mean of its two
//! posts' costs per metre.
//!
//! **Alternatives** (via-node routes): one Dijkstra tree from the start and one from
//! the goal over the ellipse; the route through a post v is the start tree's path to v
//! then the goal tree's path from v. The best route goes through the optimal post
//! nearest the middle; the others are the cheapest via routes that are simple, at most
//! `max_stretch` times the shortest route's length, and whose length within
//! `overlap_distance_m` of each chosen route is at most `max_overlap` of the shorter
//! of the two. All routes come from the same two trees, so they share their first
//! and last stretches exactly and part at **branch points**: the posts where the set
//! of routes sharing the way changes (divergence, merge, crossing; the goal is not
//! one). Fewer than `alternatives` routes come back when the terrain does not allow
//! them; [`SearchStats`] says why.
//!
//! **Ranking.** The routes are ranked by the cost of their final (centimetre)
//! polylines: `r0` is the cheapest.
//!
//! **Simplification.** Each stretch between branch points (shared stretches once) is
//! pulled straight: a grid vertex is dropped when the straight segment that replaces
//! it stays within `simplify_tolerance_m` of the grid path, crosses only passable
//! posts within the limits for its own heading, and costs no more than the grid path
//! it replaces. The first point is the start and the last the goal, exactly.
//!
//! The GeoJSON form and the picture are in [`output`]; [`assess_route`] measures any
//! polyline on any DEM.

pub mod assess;
mod network;
pub mod output;
mod search;

use serde::{Deserialize, Serialize};
use vap_dem::Dem;
use vap_protocol::route::RouteNetwork;

use crate::layers::{InputError, Layers, TraversabilityParams};

pub use assess::{RouteAssessment, assess_route};
pub use output::{draw_legs_png, draw_routes_png, legs_to_geojson, write_geojson, write_legs_geojson};

/// Most routes one network may ask for.
pub const MAX_ALTERNATIVES: usize = 32;

/// Planning parameters. Every field has a default (see [`RouteParams::default`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RouteParams {
    /// Largest pitch along the heading, degrees (default 20; at most the rover's
    /// `max_pitch_deg`).
    pub max_pitch_deg: f64,
    /// Largest roll across the heading, degrees (default 20; at most the rover's
    /// `max_roll_deg`).
    pub max_roll_deg: f64,
    /// Margin kept from hazard and unknown posts, metres (default 1.0).
    pub keep_out_m: f64,
    /// Routes wanted in the network, the best one included (default 3).
    pub alternatives: usize,
    /// Longest route as a multiple of the shortest (default 1.3).
    pub max_stretch: f64,
    /// Largest share of the shorter of two routes that may run near the other
    /// (default 0.5).
    pub max_overlap: f64,
    /// Two routes overlap where they are closer than this, metres (default 3.0).
    pub overlap_distance_m: f64,
    /// Weight of the tilt risk (default 1.0).
    pub tilt_weight: f64,
    /// Weight of the roughness and step risk (default 1.0).
    pub roughness_weight: f64,
    /// Weight of the nearness to hazards (default 1.0).
    pub hazard_weight: f64,
    /// Distance beyond the keep-out over which the hazard nearness falls to 0, metres
    /// (default 3.0).
    pub hazard_decay_m: f64,
    /// Largest distance of the simplified polyline from the grid path, metres
    /// (default 2.0).
    pub simplify_tolerance_m: f64,
    /// The rover (footprint, clearance, its own tilt limits). The layers must have been
    /// computed for the same rover.
    pub rover: TraversabilityParams,
}

impl Default for RouteParams {
    fn default() -> Self {
        Self {
            max_pitch_deg: 20.0,
            max_roll_deg: 20.0,
            keep_out_m: 1.0,
            alternatives: 3,
            max_stretch: 1.3,
            max_overlap: 0.5,
            overlap_distance_m: 3.0,
            tilt_weight: 1.0,
            roughness_weight: 1.0,
            hazard_weight: 1.0,
            hazard_decay_m: 3.0,
            simplify_tolerance_m: 2.0,
            rover: TraversabilityParams::default(),
        }
    }
}

fn bad(name: &'static str, value: f64, expected: String) -> RouteError {
    RouteError::BadParameter { name, value, expected }
}

impl RouteParams {
    /// Checks every field, naming the first bad one.
    pub fn validate(&self) -> Result<(), RouteError> {
        self.rover.validate()?;
        for (name, v, lim) in [
            ("max_pitch_deg", self.max_pitch_deg, self.rover.max_pitch_deg),
            ("max_roll_deg", self.max_roll_deg, self.rover.max_roll_deg),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= lim) {
                return Err(bad(name, v, format!("in (0, {lim}] degrees (the rover's own limit)")));
            }
        }
        let finite_at_least = |name: &'static str, v: f64, lo: f64| {
            if v.is_finite() && v >= lo { Ok(()) } else { Err(bad(name, v, format!("a finite number >= {lo}"))) }
        };
        finite_at_least("keep_out_m", self.keep_out_m, 0.0)?;
        finite_at_least("max_stretch", self.max_stretch, 1.0)?;
        finite_at_least("overlap_distance_m", self.overlap_distance_m, 0.0)?;
        finite_at_least("tilt_weight", self.tilt_weight, 0.0)?;
        finite_at_least("roughness_weight", self.roughness_weight, 0.0)?;
        finite_at_least("hazard_weight", self.hazard_weight, 0.0)?;
        finite_at_least("simplify_tolerance_m", self.simplify_tolerance_m, 0.0)?;
        if !(self.max_overlap.is_finite() && (0.0..=1.0).contains(&self.max_overlap)) {
            return Err(bad("max_overlap", self.max_overlap, "in [0, 1]".into()));
        }
        if !(self.hazard_decay_m.is_finite() && self.hazard_decay_m > 0.0) {
            return Err(bad("hazard_decay_m", self.hazard_decay_m, "a finite number > 0".into()));
        }
        if !(1..=MAX_ALTERNATIVES).contains(&self.alternatives) {
            return Err(bad("alternatives", self.alternatives as f64, format!("in 1..={MAX_ALTERNATIVES}")));
        }
        Ok(())
    }
}

/// Start or goal.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Endpoint {
    /// The start.
    Start,
    /// The goal.
    Goal,
}

impl std::fmt::Display for Endpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Start => "start",
            Self::Goal => "goal",
        })
    }
}

/// Edges the search could not take, by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct BlockedEdges {
    /// Pitch along the edge over the limit.
    pub pitch: usize,
    /// Roll across the edge over the limit.
    pub roll: usize,
    /// Into a post whose step exceeds the clearance.
    pub step: usize,
    /// Into a post too rough for the clearance.
    pub roughness: usize,
    /// Into a post steeper than the rover's tilt limit in every heading.
    pub slope: usize,
    /// Into an unknown post (no data, or the map's edge).
    pub unknown: usize,
    /// Into a post within the keep-out margin of a hazard or unknown post.
    pub keep_out: usize,
}

impl BlockedEdges {
    fn count(&mut self, b: search::Block) {
        use search::Block as B;
        match b {
            B::Unknown => self.unknown += 1,
            B::Step => self.step += 1,
            B::Roughness => self.roughness += 1,
            B::Slope => self.slope += 1,
            B::KeepOut => self.keep_out += 1,
            B::Free | B::Outside => {}
        }
    }
}

impl std::fmt::Display for BlockedEdges {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "pitch {}, roll {}, step {}, roughness {}, slope {}, unknown {}, hazard keep-out {}",
            self.pitch, self.roll, self.step, self.roughness, self.slope, self.unknown, self.keep_out
        )
    }
}

/// Why no network could be planned, or an input is bad.
#[derive(Debug, thiserror::Error)]
pub enum RouteError {
    /// A planning parameter is out of range.
    #[error("route parameter {name} must be {expected}, got {value}")]
    BadParameter {
        /// The parameter.
        name: &'static str,
        /// Its value.
        value: f64,
        /// What it must be.
        expected: String,
    },
    /// A rover parameter is out of range.
    #[error("rover: {0}")]
    Rover(#[from] InputError),
    /// The layers are not those of this DEM and rover.
    #[error("the layers do not match: {0}")]
    LayersMismatch(String),
    /// A point is not finite or outside the map.
    #[error(
        "the {which} ({:.2}, {:.2}) is outside the map (x {:.1} to {:.1}, y {:.1} to {:.1} m)",
        at_m[0], at_m[1], extent_m[0], extent_m[2], extent_m[1], extent_m[3]
    )]
    OutsideMap {
        /// Start or goal.
        which: Endpoint,
        /// The point, metres.
        at_m: [f64; 2],
        /// The map's x_min, y_min, x_max, y_max, metres.
        extent_m: [f64; 4],
    },
    /// The start or the goal is on a hazard or unknown post.
    #[error("the {which} ({:.2}, {:.2}) is on an obstacle: {reason}", at_m[0], at_m[1])]
    OnObstacle {
        /// Start or goal.
        which: Endpoint,
        /// The point, metres.
        at_m: [f64; 2],
        /// What the map says there.
        reason: String,
    },
    /// Start and goal fall on the same post.
    #[error("the start and the goal ({:.2}, {:.2}) fall on the same post of the map", at_m[0], at_m[1])]
    SamePost {
        /// The start, metres.
        at_m: [f64; 2],
    },
    /// No route within the limits: where the reachable terrain stopped and why.
    #[error("{0}")]
    Unreachable(Box<Frontier>),
    /// The id prefix would make ids the protocol refuses.
    #[error("id prefix {0:?} must be at most 48 letters, digits, '-', '_', '.' or ':'")]
    BadIdPrefix(String),
    /// The planner made a network the protocol refuses (a bug: please report it).
    #[error("{0}")]
    Invalid(String),
    /// A polyline to assess is unusable.
    #[error("route to assess: {0}")]
    BadRoute(String),
    /// A file could not be written.
    #[error("writing {path}: {reason}")]
    Write {
        /// The file.
        path: String,
        /// Why.
        reason: String,
    },
}

/// Where the search from the start stopped when no route reaches the goal.
#[derive(Debug, Clone, Serialize, thiserror::Error)]
#[error(
    "no route from ({:.1}, {:.1}) to ({:.1}, {:.1}) within the limits ({limits}): the reachable terrain \
     stops at ({:.1}, {:.1}), {frontier_to_goal_m:.1} m from the goal ({reached_posts} posts reached); \
     blocked edges: {blocked}",
    from_m[0], from_m[1], to_m[0], to_m[1], frontier_m[0], frontier_m[1]
)]
pub struct Frontier {
    /// The start, metres.
    pub from_m: [f64; 2],
    /// The goal, metres.
    pub to_m: [f64; 2],
    /// The reachable post nearest the goal, metres.
    pub frontier_m: [f64; 2],
    /// Its distance to the goal, metres.
    pub frontier_to_goal_m: f64,
    /// Posts reached from the start.
    pub reached_posts: usize,
    /// Edges met and refused, by reason.
    pub blocked: BlockedEdges,
    /// The limits in force, in words.
    pub limits: String,
}

/// One planned route, measured on the planning DEM.
#[derive(Debug, Clone, Serialize)]
pub struct RouteReport {
    /// Its id in the network.
    pub id: String,
    /// Length of the polyline, metres.
    pub length_m: f64,
    /// Planning cost of the polyline (metres plus weighted risk).
    pub cost: f64,
    /// Largest footprint pitch along it, degrees ([`assess_route`] on the planning DEM).
    pub max_pitch_deg: f64,
    /// Largest footprint roll along it, degrees.
    pub max_roll_deg: f64,
    /// Largest step under the footprint, metres.
    pub max_step_m: f64,
    /// Largest footprint roughness, metres.
    pub max_roughness_m: f64,
    /// Whether the assessment on the planning DEM finds no limit broken.
    pub limits_met: bool,
    /// Length over the shortest route's.
    pub stretch: f64,
    /// Largest share of this route or another (the shorter) that runs within
    /// `overlap_distance_m` of the other.
    pub max_overlap_fraction: f64,
    /// Vertices of the polyline.
    pub points: usize,
    /// Nearest the polyline comes to a hazard or unknown post of the map, metres.
    pub min_hazard_distance_m: f64,
}

/// What the search did.
#[derive(Debug, Clone, Default, Serialize)]
pub struct SearchStats {
    /// Searches run (the ellipse grows when the best route needs it).
    pub rounds: usize,
    /// Posts in the last search window.
    pub window_posts: usize,
    /// Posts settled by the two trees of the last round.
    pub settled_posts: usize,
    /// Via posts considered, and routes built from them.
    pub candidates: usize,
    /// Via routes built and checked.
    pub paths_built: usize,
    /// Routes asked for.
    pub alternatives_wanted: usize,
    /// Routes found.
    pub alternatives_found: usize,
    /// Why fewer routes than asked for came back.
    pub shortfall: Option<String>,
    /// Length of the best grid path, metres.
    pub best_grid_length_m: f64,
}

/// The planned network and what was measured on it.
#[derive(Debug, Clone, Serialize)]
pub struct PlannedNetwork {
    /// The network (centimetres), validated.
    pub network: RouteNetwork,
    /// One report per route, in the network's order (best first).
    pub routes: Vec<RouteReport>,
    /// The start and goal asked for, metres.
    pub from_m: [f64; 2],
    /// The goal, metres.
    pub to_m: [f64; 2],
    /// The search.
    pub stats: SearchStats,
}

/// Plans a network of routes from `from_m` to `to_m` on `dem` and its `layers`.
/// Route ids are `{id_prefix}r{i}` (0 the best), branch points `{id_prefix}b{j}`.
///
/// Errors: bad parameters or layers (named), a start or goal outside the map or on an
/// obstacle, no route within the limits (where the reachable terrain stopped and why).
pub fn plan_network(
    dem: &Dem,
    layers: &Layers,
    params: &RouteParams,
    from_m: [f64; 2],
    to_m: [f64; 2],
    id_prefix: &str,
) -> Result<PlannedNetwork, RouteError> {
    network::plan(dem, layers, params, from_m, to_m, id_prefix)
}

#[cfg(test)]
mod tests;
