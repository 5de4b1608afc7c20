//! A local detour on the rover's hazard map: around what blocks a stretch of route and
//! back onto it, never over a hazard, never over ground the rover has not seen, never
//! steeper than the route's limits.
//!
//! # The search ([`plan_detour`])
//!
//! On the hazard map's posts ([`HazardMap`], 8-connected, a diagonal step only
//! between two enterable posts), Dijkstra from the post of
//! the rover's position. A post may be entered when its class is free or caution and
//! its footprint plane is no steeper than the smaller of the route's pitch and roll
//! limits (then no heading meets more; a caution post costs `1 + caution_cost` times
//! its length); hazard and unknown posts
//! never, except the unknown posts within `standing_m` of the start: the ground the rover
//! stands on and just ahead of it, which the mast cannot see (its nearest view starts
//! about a metre ahead). The **rejoin** candidates are the stretch's samples (every
//! post spacing) at least `past_m` beyond the blockage along the stretch, and the
//! enterable posts within `side_m` of them and not behind them (the ground right behind a rock is hidden
//! from the rover: it may go beside the route first and look again from there); a
//! candidate's cost is the path's cost to it plus the stretch's length after its sample
//! plus `aside_cost` times its distance from the sample, so rejoining later costs what
//! the route would have cost. The cheapest candidate wins.
//!
//! The grid path is shortened by string pulling (a vertex is dropped when the straight
//! line from the last kept one to the next passes only on enterable posts, sampled every
//! quarter post, a tie between posts counting both) and the result is checked as a stretch ([`check_stretch`] with the route's
//! pitch and roll limits, the standing area excepted): a detour that any check refuses is
//! not offered. `None` means no way round inside the map.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use serde::Serialize;

use crate::layers::Traversability;
use crate::local::{HazardMap, LocalError, check_stretch, polyline_length_m};
use crate::routes::RouteParams;

/// Parameters of a detour.
#[derive(Debug, Clone, PartialEq)]
pub struct DetourParams {
    /// Unknown ground within this distance of the start may be crossed (the ground
    /// under and just ahead of the rover), metres.
    pub standing_m: f64,
    /// Rejoin the stretch at least this far beyond the blockage, metres.
    pub past_m: f64,
    /// Extra cost per metre on a caution post, as a fraction of its length.
    pub caution_cost: f64,
    /// The detour may end this far beside the route (when the route beyond the blockage
    /// is hidden), metres.
    pub side_m: f64,
    /// Cost of ending beside the route, per metre aside.
    pub aside_cost: f64,
}

impl Default for DetourParams {
    fn default() -> Self {
        DetourParams { standing_m: 1.2, past_m: 0.9, caution_cost: 2.0, side_m: 1.5, aside_cost: 3.0 }
    }
}

/// A detour found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Detour {
    /// The detour's vertices from the start (excluded) to its end (included): the
    /// rejoin point on the stretch, or a point beside it. Site frame, metres.
    pub points_m: Vec<[f64; 2]>,
    /// Its length from the start, metres.
    pub length_m: f64,
    /// Distance along the stretch of the rejoin point (the stretch's sample the end is
    /// at or beside), metres.
    pub rejoin_along_m: f64,
    /// Index of the stretch's segment that sample lies on (segment `i` joins
    /// vertices `i` and `i + 1`): the path goes on from the vertex after it.
    pub rejoin_segment: usize,
}

/// Samples of a polyline every `step` metres: (point, distance along, segment index).
fn samples(points_m: &[[f64; 2]], step: f64) -> Vec<([f64; 2], f64, usize)> {
    let mut out = Vec::new();
    let mut along0 = 0.0;
    for (s, seg) in points_m.windows(2).enumerate() {
        let (p, q) = (seg[0], seg[1]);
        let l = (q[0] - p[0]).hypot(q[1] - p[1]);
        if l == 0.0 {
            continue;
        }
        let n = (l / step).ceil() as usize;
        for k in usize::from(!out.is_empty())..=n {
            let f = k as f64 / n as f64;
            out.push(([p[0] + f * (q[0] - p[0]), p[1] + f * (q[1] - p[1])], along0 + f * l, s));
        }
        along0 += l;
    }
    out
}

/// The cheapest paths from one post of a hazard map ([`cost_field`]).
#[derive(Debug, Clone)]
pub struct CostField {
    /// Cost of the cheapest path to each post from the start, micrometres of
    /// weighted length (`u64::MAX`: not reached).
    pub cost: Vec<u64>,
    /// The post each cheapest path comes from (`usize::MAX` at the start and where
    /// not reached).
    pub from: Vec<usize>,
}

impl CostField {
    /// The posts of the cheapest path from the start to `post`, start first; `None`
    /// when `post` was not reached.
    pub fn path_to(&self, post: usize) -> Option<Vec<usize>> {
        if self.cost.get(post).is_none_or(|&c| c == u64::MAX) {
            return None;
        }
        let mut chain = vec![post];
        while let Some(&i) = chain.last()
            && self.from[i] != usize::MAX
        {
            chain.push(self.from[i]);
        }
        chain.reverse();
        Some(chain)
    }
}

/// Dijkstra on the posts of `hazards` from post `start` (row-major index), 8-connected,
/// over the posts `enterable` accepts, a diagonal step only between two enterable
/// posts (no corner cutting), a caution post costing `1 + caution_cost` times its
/// length: the search of [`plan_detour`] (module documentation), also the one
/// the campaign's passability measure runs on a map of the truth. Costs are integers
/// (micrometres), so ties break the same way on every run.
pub fn cost_field(
    hazards: &HazardMap,
    start: usize,
    enterable: impl Fn(usize) -> bool,
    caution_cost: f64,
) -> CostField {
    let grid = hazards.grid();
    let (w, h, cell) = (grid.width(), grid.height(), grid.spacing());
    let mut cost = vec![u64::MAX; w * h];
    let mut from = vec![usize::MAX; w * h];
    let mut heap = BinaryHeap::new();
    cost[start] = 0;
    heap.push(Reverse((0u64, start)));
    while let Some(Reverse((c, i))) = heap.pop() {
        if c > cost[i] {
            continue;
        }
        let (col, row) = ((i % w) as isize, (i / w) as isize);
        for (dc, dr) in [(-1, -1), (0, -1), (1, -1), (-1, 0), (1, 0), (-1, 1), (0, 1), (1, 1)] {
            let (nc, nr) = (col + dc, row + dr);
            if nc < 0 || nr < 0 || nc as usize >= w || nr as usize >= h {
                continue;
            }
            let j = nr as usize * w + nc as usize;
            // No corner cutting: a diagonal step needs both posts beside it.
            let beside = |c: isize, r: isize| enterable(r as usize * w + c as usize);
            if !enterable(j) || (dc != 0 && dr != 0 && !(beside(col + dc, row) && beside(col, row + dr))) {
                continue;
            }
            let len = if dc != 0 && dr != 0 { std::f64::consts::SQRT_2 * cell } else { cell };
            let weight = if hazards.class[j] == Traversability::Caution { 1.0 + caution_cost } else { 1.0 };
            let nc = c + (len * weight * 1e6).round() as u64;
            if nc < cost[j] {
                cost[j] = nc;
                from[j] = i;
                heap.push(Reverse((nc, j)));
            }
        }
    }
    CostField { cost, from }
}

/// Plans a detour from `points_m[0]` (the rover) around a blockage at `blocked_along_m`
/// along the stretch `points_m`, on `hazards` (see the module documentation).
pub fn plan_detour(
    points_m: &[[f64; 2]],
    blocked_along_m: f64,
    hazards: &HazardMap,
    limits: &RouteParams,
    params: &DetourParams,
) -> Result<Option<Detour>, LocalError> {
    if points_m.len() < 2 || !points_m.iter().flatten().all(|v| v.is_finite()) {
        return Err(LocalError::BadStretch(format!(
            "a detour needs a finite stretch of 2 points or more: {points_m:?}"
        )));
    }
    let grid = hazards.grid();
    let (w, h, cell) = (grid.width(), grid.height(), grid.spacing());
    let index = |x: f64, y: f64| -> Option<usize> {
        let (c, r) = grid.grid_coords(x, y);
        let (c, r) = (c.round(), r.round());
        (c >= 0.0 && r >= 0.0 && (c as usize) < w && (r as usize) < h).then(|| r as usize * w + c as usize)
    };
    let position = |i: usize| {
        let (x, y) = grid.post_xy(i % w, i / w);
        [x, y]
    };
    let start_m = points_m[0];
    let Some(start) = index(start_m[0], start_m[1]) else { return Ok(None) };
    let standing = |i: usize| {
        let [x, y] = position(i);
        (x - start_m[0]).hypot(y - start_m[1]) <= params.standing_m
    };
    // The footprint plane's steepest tilt bounds its pitch and roll along any heading.
    let max_slope_deg = limits.max_pitch_deg.min(limits.max_roll_deg);
    let slope = hazards.layers.slope_deg.heights();
    let enterable = |i: usize| match hazards.class[i] {
        Traversability::Free | Traversability::Caution => f64::from(slope[i]) <= max_slope_deg,
        Traversability::Unknown => standing(i),
        Traversability::Hazard => false,
    };
    let field = cost_field(hazards, start, enterable, params.caution_cost);
    let total = polyline_length_m(points_m);
    let mut best: Option<(u64, usize, f64, usize, [f64; 2])> = None;
    let reach = (params.side_m / cell).ceil() as isize;
    for (p, along, seg) in samples(points_m, cell) {
        if along < blocked_along_m + params.past_m {
            continue;
        }
        let Some(i) = index(p[0], p[1]) else { continue };
        let (col, row) = ((i % w) as isize, (i / w) as isize);
        let (a, b) = (points_m[seg], points_m[seg + 1]);
        let l = (b[0] - a[0]).hypot(b[1] - a[1]);
        let dir = [(b[0] - a[0]) / l, (b[1] - a[1]) / l];
        // The sample itself, or a post beside it (the ground behind a rock is hidden:
        // the detour may end beside the route, and the next look goes on from there).
        for dr in -reach..=reach {
            for dc in -reach..=reach {
                let (c, r) = (col + dc, row + dr);
                if c < 0 || r < 0 || c as usize >= w || r as usize >= h {
                    continue;
                }
                let j = r as usize * w + c as usize;
                let aside = cell * (dc as f64).hypot(dr as f64);
                let q = position(j);
                let behind = (q[0] - p[0]) * dir[0] + (q[1] - p[1]) * dir[1] < -1e-9;
                // A detour leads somewhere: never back to the post the rover stands on,
                // which a stretch that comes back past it (a re-route's way to its branch
                // point) offers at no cost.
                if j == start
                    || aside > params.side_m
                    || behind
                    || field.cost[j] == u64::MAX
                    || !matches!(hazards.class[j], Traversability::Free | Traversability::Caution)
                    || f64::from(slope[j]) > max_slope_deg
                {
                    continue;
                }
                let end = if dc == 0 && dr == 0 { p } else { position(j) };
                let c = field.cost[j] + ((total - along + params.aside_cost * aside) * 1e6).round() as u64;
                if best.is_none_or(|b| c < b.0) {
                    best = Some((c, j, along, seg, end));
                }
            }
        }
    }
    let Some((_, goal, rejoin_along_m, rejoin_segment, rejoin_m)) = best else { return Ok(None) };
    let chain = field.path_to(goal).expect("the rejoin was reached");
    // String pulling over enterable posts.
    // Every post a sample could round to (ties both ways) must be enterable.
    let clear = |a: [f64; 2], b: [f64; 2]| {
        let n = ((b[0] - a[0]).hypot(b[1] - a[1]) / (0.25 * cell)).ceil().max(1.0) as usize;
        let e = 0.02 * cell;
        (0..=n).all(|k| {
            let f = k as f64 / n as f64;
            let (x, y) = (a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]));
            [(-e, -e), (-e, e), (e, -e), (e, e)].iter().all(|(dx, dy)| index(x + dx, y + dy).is_some_and(enterable))
        })
    };
    let mut pts: Vec<[f64; 2]> = chain.iter().map(|&i| position(i)).collect();
    if pts.len() < 2 {
        return Ok(None);
    }
    pts[0] = start_m;
    *pts.last_mut().expect("the chain holds the goal") = rejoin_m;
    let mut kept = vec![pts[0]];
    let mut k = 0;
    while k + 1 < pts.len() {
        let mut far = k + 1;
        while far + 1 < pts.len() && clear(pts[k], pts[far + 1]) {
            far += 1;
        }
        kept.push(pts[far]);
        k = far;
    }
    // The whole detour against the limits, the standing area excepted.
    let length_m = polyline_length_m(&kept);
    let check = check_stretch(&kept, hazards, None, limits)?;
    if let Some(b) = &check.blocked
        && !(index(b.at_m[0], b.at_m[1]).is_some_and(standing)
            && hazards.class_at_m(b.at_m[0], b.at_m[1]).0 == Traversability::Unknown)
    {
        return Ok(None);
    }
    kept.remove(0);
    Ok(Some(Detour { points_m: kept, length_m, rejoin_along_m, rejoin_segment }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layers::TraversabilityParams;
    use crate::local::hazard_map;
    use vap_dem::Dem;

    /// A flat 12 x 12 m DEM at 0.15 m with a 0.6 m box rock of `side` metres centred on `rock`.
    fn flat_with_rock(rock: [f64; 2], side: f64) -> HazardMap {
        let (n, cell) = (81, 0.15);
        let mut z = vec![0.0f32; n * n];
        for r in 0..n {
            for c in 0..n {
                let (x, y) = (-6.0 + c as f64 * cell, -6.0 + r as f64 * cell);
                if (x - rock[0]).abs() <= side / 2.0 && (y - rock[1]).abs() <= side / 2.0 {
                    z[r * n + c] = 0.6;
                }
            }
        }
        let dem = Dem::from_heights(-6.0, -6.0, cell, n, n, z).unwrap();
        hazard_map(&dem, &TraversabilityParams::default()).unwrap()
    }

    /// A stretch that comes back past the rover and leaves at 22 degrees off the grid (a
    /// re-route's way to its branch point and on along the alternative), blocked just
    /// ahead: the rover's own post, passed again further along, costs nothing to reach
    /// and was the best rejoin (the grid's 8-connected paths are longer than the route
    /// that way), a detour of one point on which the look failed with "route stretch: 1
    /// point(s), at least 2 needed" (missions 0 and 14 of the 0.15 campaign,
    /// docs/autonomy.md). Never the rejoin now.
    #[test]
    fn a_detour_never_rejoins_where_the_rover_stands() {
        let hz = flat_with_rock([1.2, 0.0], 0.6);
        let line = [[0.0, 0.0], [0.6, 0.0], [0.0, 0.0], [-3.0, -1.24]];
        let check = check_stretch(&line, &hz, None, &RouteParams::default()).unwrap();
        let blocked = check.blocked.expect("the rock blocks the line");
        let d = plan_detour(&line, blocked.along_m, &hz, &RouteParams::default(), &DetourParams::default())
            .expect("a detour or none, never an error");
        if let Some(d) = d {
            let end = *d.points_m.last().unwrap();
            assert!(end[0].hypot(end[1]) > 0.15, "a detour back to the rover: {d:?}");
        }
    }

    #[test]
    fn a_rock_on_the_line_is_passed_on_one_side_and_the_line_rejoined_beyond_it() {
        let hz = flat_with_rock([2.0, 0.0], 0.6);
        let line = [[-1.0, 0.0], [5.0, 0.0]];
        let check = check_stretch(&line, &hz, None, &RouteParams::default()).unwrap();
        let blocked = check.blocked.expect("the rock blocks the line");
        let d = plan_detour(&line, blocked.along_m, &hz, &RouteParams::default(), &DetourParams::default())
            .unwrap()
            .expect("a way round");
        // The rejoin point is on the line, beyond the blockage.
        let end = *d.points_m.last().unwrap();
        assert!(end[1].abs() < 1e-9 && end[0] > blocked.at_m[0] + 0.85, "{d:?}");
        assert_eq!(d.rejoin_segment, 0);
        // Every vertex and every point between them keeps the rover's footprint off the rock:
        // at least the footprint radius plus half the rock's side from its centre, within a post.
        let mut path = vec![line[0]];
        path.extend(&d.points_m);
        for seg in path.windows(2) {
            for k in 0..=50 {
                let f = k as f64 / 50.0;
                let p = [seg[0][0] + f * (seg[1][0] - seg[0][0]), seg[0][1] + f * (seg[1][1] - seg[0][1])];
                let (class, _) = hz.class_at_m(p[0], p[1]);
                assert!(matches!(class, Traversability::Free | Traversability::Caution), "{p:?} is {class:?}");
            }
        }
        // Not much longer than the line: round a 0.6 m rock with a 0.78 m footprint.
        let straight = end[0] - line[0][0];
        assert!(d.length_m < straight + 1.5, "{} m against {straight} m", d.length_m);
        assert!(check_stretch(&path, &hz, None, &RouteParams::default()).unwrap().blocked.is_none());
    }

    #[test]
    fn a_wall_across_the_map_leaves_no_way_round() {
        let hz = flat_with_rock([2.0, 0.0], 30.0_f64.min(11.9));
        let line = [[-4.0, 0.0], [5.0, 0.0]];
        let check = check_stretch(&line, &hz, None, &RouteParams::default()).unwrap();
        let b = check.blocked.unwrap();
        assert_eq!(
            plan_detour(&line, b.along_m, &hz, &RouteParams::default(), &DetourParams::default()).unwrap(),
            None
        );
    }

    #[test]
    fn unseen_ground_is_never_crossed_beyond_the_standing_area() {
        // Known flat ground only in a corridor along the line; the rock fills the corridor.
        let (n, cell) = (81, 0.15);
        let mut z = vec![f32::NAN; n * n];
        for r in 0..n {
            for c in 0..n {
                let (x, y) = (-6.0 + c as f64 * cell, -6.0 + r as f64 * cell);
                if y.abs() <= 1.0 {
                    z[r * n + c] = if (x - 2.0).abs() <= 0.3 && y.abs() <= 1.0 { 0.6 } else { 0.0 };
                }
            }
        }
        let dem = Dem::from_heights(-6.0, -6.0, cell, n, n, z).unwrap();
        let hz = hazard_map(&dem, &TraversabilityParams::default()).unwrap();
        let line = [[-1.0, 0.0], [5.0, 0.0]];
        assert_eq!(plan_detour(&line, 2.0, &hz, &RouteParams::default(), &DetourParams::default()).unwrap(), None);
        assert!(plan_detour(&[[0.0, 0.0]], 2.0, &hz, &RouteParams::default(), &DetourParams::default()).is_err());
    }
}
