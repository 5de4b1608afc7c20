//! The route network as it travels with a teleprogram.
//!
//! The Earth station plans, on its map, a *network* of routes between the rover
//! and a goal (several alternatives that share their start and their end and
//! join at branch points); the rover follows one of them and may switch to
//! another when its own eyes find the way blocked. This is the network's one
//! form, on Earth and on board: what the planner returns, what the teleprogram
//! file holds and what crosses the uplink.
//!
//! Conventions:
//! - Coordinates are in the **site frame** (x east, y north, metres from the site
//!   origin), **quantised to centimetres** (`_cm`, `i32`): the orbital map's posts
//!   are about a metre apart, so a centimetre loses nothing, and postcard writes an
//!   `i32` as a zigzag varint (3 bytes for anything within 1 km of the origin).
//! - A route is a polyline from its first point to its last; the rover drives it
//!   in that order. Routes are listed best first (lowest planning cost).
//! - A **branch point** is a vertex that two or more routes share, where the
//!   rover can leave one route for another; it names the routes that meet there.
//! - An alternative of a route ends where the route ends (same last point): it is
//!   another way to the same goal.

use serde::{Deserialize, Serialize};

use crate::teleprogram::{MAX_COORDINATE_M, check_id};

/// Most routes in one network.
pub const MAX_ROUTES: usize = 256;
/// Most points in one route.
pub const MAX_ROUTE_POINTS: usize = 10_000;
/// Most branch points in one network.
pub const MAX_BRANCH_POINTS: usize = 1024;

/// Centimetres per metre, the quantisation of every coordinate.
pub const CM_PER_M: f64 = 100.0;

/// A site-frame coordinate in metres, rounded to the nearest centimetre.
/// Callers validate the range first ([`MAX_COORDINATE_M`] fits an `i32` in cm).
pub fn quantise_m(v_m: f64) -> i32 {
    (v_m * CM_PER_M).round() as i32
}

/// A point in metres from its centimetre form.
pub fn point_m(p_cm: [i32; 2]) -> [f64; 2] {
    [f64::from(p_cm[0]) / CM_PER_M, f64::from(p_cm[1]) / CM_PER_M]
}

/// A point in centimetres from metres (see [`quantise_m`]).
pub fn point_cm(p_m: [f64; 2]) -> [i32; 2] {
    [quantise_m(p_m[0]), quantise_m(p_m[1])]
}

/// A network of routes.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RouteNetwork {
    /// The routes, best first.
    pub routes: Vec<Route>,
    /// Where routes meet.
    pub branch_points: Vec<BranchPoint>,
}

/// One route: a polyline in the site frame.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Route {
    /// Identifier, unique in the network (letters, digits, `-`, `_`, `.`, `:`).
    pub id: String,
    /// The vertices in driving order, centimetres.
    pub points_cm: Vec<[i32; 2]>,
}

/// A vertex shared by routes.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct BranchPoint {
    /// Identifier, unique among the branch points.
    pub id: String,
    /// Where, centimetres.
    pub at_cm: [i32; 2],
    /// The routes that pass there (each has a vertex at `at_cm`), at least two.
    pub routes: Vec<String>,
}

impl Route {
    /// The vertices in metres.
    pub fn points_m(&self) -> Vec<[f64; 2]> {
        self.points_cm.iter().map(|&p| point_m(p)).collect()
    }

    /// Length of the polyline, metres.
    pub fn length_m(&self) -> f64 {
        self.points_m().windows(2).map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1])).sum()
    }
}

impl RouteNetwork {
    /// The route with this id.
    pub fn route(&self, id: &str) -> Option<&Route> {
        self.routes.iter().find(|r| r.id == id)
    }

    /// Size of the network on the wire, bytes (its postcard form, as it travels
    /// inside a teleprogram upload).
    pub fn wire_bytes(&self) -> usize {
        postcard::to_allocvec(self).map(|v| v.len()).unwrap_or(0)
    }

    /// Checks every rule; the reason of the first violation names the route or
    /// branch point.
    pub fn validate(&self) -> Result<(), String> {
        if self.routes.is_empty() {
            return Err("the route network has no route".into());
        }
        if self.routes.len() > MAX_ROUTES {
            return Err(format!("the route network has {} routes (at most {MAX_ROUTES})", self.routes.len()));
        }
        if self.branch_points.len() > MAX_BRANCH_POINTS {
            return Err(format!(
                "the route network has {} branch points (at most {MAX_BRANCH_POINTS})",
                self.branch_points.len()
            ));
        }
        let max_cm = quantise_m(MAX_COORDINATE_M);
        let mut ids = std::collections::BTreeSet::new();
        for (i, r) in self.routes.iter().enumerate() {
            check_id(&format!("route {i} id"), &r.id)?;
            if !ids.insert(r.id.as_str()) {
                return Err(format!("route id {:?} is used twice", r.id));
            }
            if r.points_cm.len() < 2 {
                return Err(format!("route {:?} has {} point(s) (at least 2)", r.id, r.points_cm.len()));
            }
            if r.points_cm.len() > MAX_ROUTE_POINTS {
                return Err(format!("route {:?} has {} points (at most {MAX_ROUTE_POINTS})", r.id, r.points_cm.len()));
            }
            if let Some((k, p)) = r.points_cm.iter().enumerate().find(|(_, p)| p.iter().any(|c| c.abs() > max_cm)) {
                return Err(format!(
                    "route {:?} point {k} {:?} is more than {MAX_COORDINATE_M} m from the site origin",
                    r.id,
                    point_m(*p)
                ));
            }
        }
        let mut bp_ids = std::collections::BTreeSet::new();
        for b in &self.branch_points {
            check_id("branch point id", &b.id)?;
            if !bp_ids.insert(b.id.as_str()) {
                return Err(format!("branch point id {:?} is used twice", b.id));
            }
            if b.routes.len() < 2 {
                return Err(format!("branch point {:?} joins {} route(s) (at least 2)", b.id, b.routes.len()));
            }
            for rid in &b.routes {
                let Some(r) = self.route(rid) else {
                    return Err(format!(
                        "branch point {:?} names route {rid:?}, which the network does not hold",
                        b.id
                    ));
                };
                if !r.points_cm.contains(&b.at_cm) {
                    return Err(format!(
                        "branch point {:?} at {:?} is not a vertex of route {rid:?}",
                        b.id,
                        point_m(b.at_cm)
                    ));
                }
            }
        }
        Ok(())
    }

    /// Appends another network (e.g. the next leg's), refusing an id used in both.
    pub fn extend(&mut self, other: RouteNetwork) -> Result<(), String> {
        for r in &other.routes {
            if self.route(&r.id).is_some() {
                return Err(format!("route id {:?} is in both networks", r.id));
            }
        }
        for b in &other.branch_points {
            if self.branch_points.iter().any(|x| x.id == b.id) {
                return Err(format!("branch point id {:?} is in both networks", b.id));
            }
        }
        self.routes.extend(other.routes);
        self.branch_points.extend(other.branch_points);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn route(id: &str, pts: &[[i32; 2]]) -> Route {
        Route { id: id.into(), points_cm: pts.to_vec() }
    }

    fn two_routes() -> RouteNetwork {
        RouteNetwork {
            routes: vec![route("r0", &[[0, 0], [300, 400], [600, 0]]), route("r1", &[[0, 0], [300, -400], [600, 0]])],
            branch_points: vec![BranchPoint { id: "b0".into(), at_cm: [0, 0], routes: vec!["r0".into(), "r1".into()] }],
        }
    }

    #[test]
    fn lengths_are_in_metres() {
        // 3-4-5 triangles: two legs of 5 m.
        assert!((two_routes().routes[0].length_m() - 10.0).abs() < 1e-12);
    }

    #[test]
    fn quantisation_rounds_to_the_centimetre() {
        assert_eq!(point_cm([1.234, -1.235]), [123, -124]);
        assert_eq!(point_m([123, -124]), [1.23, -1.24]);
    }

    #[test]
    fn a_good_network_validates_and_is_small() {
        let n = two_routes();
        n.validate().unwrap();
        // Per route: id (1+2) + count (1) + 3 points x 2 coords of 1-2 bytes;
        // per branch point: id, 2 coords, 2 names.
        assert!(n.wire_bytes() < 60, "{}", n.wire_bytes());
    }

    #[test]
    fn each_rule_is_named() {
        let mut n = two_routes();
        n.routes[1].id = "r0".into();
        assert!(n.validate().unwrap_err().contains("\"r0\" is used twice"));
        let mut n = two_routes();
        n.routes[0].points_cm.truncate(1);
        assert!(n.validate().unwrap_err().contains("has 1 point(s)"));
        let mut n = two_routes();
        n.branch_points[0].routes[1] = "r9".into();
        assert!(n.validate().unwrap_err().contains("names route \"r9\""));
        let mut n = two_routes();
        n.branch_points[0].at_cm = [1, 1];
        assert!(n.validate().unwrap_err().contains("not a vertex of route"));
        let mut n = two_routes();
        n.routes[0].points_cm[1] = [i32::MAX, 0];
        assert!(n.validate().unwrap_err().contains("point 1"));
        assert!(RouteNetwork::default().validate().unwrap_err().contains("no route"));
    }

    #[test]
    fn extend_refuses_a_shared_id() {
        let mut a = two_routes();
        assert!(a.extend(two_routes()).unwrap_err().contains("\"r0\""));
        let mut b = two_routes();
        for r in &mut b.routes {
            r.id = format!("leg2-{}", r.id);
        }
        b.branch_points[0].id = "leg2-b0".into();
        b.branch_points[0].routes = vec!["leg2-r0".into(), "leg2-r1".into()];
        a.extend(b).unwrap();
        a.validate().unwrap();
        assert_eq!(a.routes.len(), 4);
    }
}
