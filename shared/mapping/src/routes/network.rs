//! From the two search trees to the network: via routes, branch points, the
//! simplified polylines and their reports.

use std::collections::HashMap;

use vap_dem::Dem;
use vap_protocol::route::{BranchPoint, Route, RouteNetwork, point_cm, point_m};

use super::search::{Ellipse, Grid, NONE, Tree, distance_transform};
use super::{BlockedEdges, Endpoint, PlannedNetwork, RouteError, RouteParams, RouteReport, SearchStats, assess_route};
use crate::layers::{Layers, Traversability};

/// Most via routes built and checked before giving up on more alternatives.
const MAX_PATHS_BUILT: usize = 400;

fn check_inputs(dem: &Dem, layers: &Layers, params: &RouteParams, id_prefix: &str) -> Result<(), RouteError> {
    params.validate()?;
    let l = &layers.slope_deg;
    if (l.width(), l.height(), l.origin(), l.spacing()) != (dem.width(), dem.height(), dem.origin(), dem.spacing()) {
        return Err(RouteError::LayersMismatch(format!(
            "layers of {}x{} posts at {} m from {:?}, DEM of {}x{} posts at {} m from {:?}",
            l.width(),
            l.height(),
            l.spacing(),
            l.origin(),
            dem.width(),
            dem.height(),
            dem.spacing(),
            dem.origin()
        )));
    }
    if layers.params != params.rover {
        return Err(RouteError::LayersMismatch(format!(
            "the layers were computed for the rover {:?}, the plan is for {:?}",
            layers.params, params.rover
        )));
    }
    if id_prefix.len() > 48
        || !id_prefix.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.' | ':'))
    {
        return Err(RouteError::BadIdPrefix(id_prefix.to_string()));
    }
    Ok(())
}

/// The map's extent, metres: x_min, y_min, x_max, y_max.
fn extent(dem: &Dem) -> [f64; 4] {
    let (x0, y0) = dem.origin();
    let (x1, y1) = dem.post_xy(dem.width() - 1, dem.height() - 1);
    [x0, y0, x1, y1]
}

/// The DEM post nearest `p` (inside the map).
fn nearest_post(dem: &Dem, p: [f64; 2]) -> (usize, usize) {
    let (c, r) = dem.grid_coords(p[0], p[1]);
    ((c.round() as usize).min(dem.width() - 1), (r.round() as usize).min(dem.height() - 1))
}

fn check_endpoint(dem: &Dem, layers: &Layers, which: Endpoint, p: [f64; 2]) -> Result<(), RouteError> {
    let e = extent(dem);
    if !(p[0].is_finite() && p[1].is_finite() && p[0] >= e[0] && p[0] <= e[2] && p[1] >= e[1] && p[1] <= e[3]) {
        return Err(RouteError::OutsideMap { which, at_m: p, extent_m: e });
    }
    let (c, r) = nearest_post(dem, p);
    let i = r * dem.width() + c;
    let rover = &layers.params;
    let (slope, rough, step) =
        (layers.slope_deg.heights()[i], layers.roughness_m.heights()[i], layers.step_m.heights()[i]);
    let reason = match layers.class_at(c, r) {
        Some(Traversability::Unknown) => Some(
            "the map does not know the rover's footprint there (no data within the footprint, or the map's edge)"
                .to_string(),
        ),
        Some(Traversability::Hazard) => Some(format!(
            "a hazard (slope {slope:.1} deg, limit {:.1}; step {step:.2} m and 3 x roughness {:.2} m, clearance {:.2} m)",
            rover.tilt_limit_deg(),
            3.0 * rough,
            rover.clearance_m
        )),
        _ => None,
    };
    match reason {
        Some(reason) => Err(RouteError::OnObstacle { which, at_m: p, reason }),
        None => Ok(()),
    }
}

pub(crate) fn plan(
    dem: &Dem,
    layers: &Layers,
    params: &RouteParams,
    from_m: [f64; 2],
    to_m: [f64; 2],
    id_prefix: &str,
) -> Result<PlannedNetwork, RouteError> {
    check_inputs(dem, layers, params, id_prefix)?;
    check_endpoint(dem, layers, Endpoint::Start, from_m)?;
    check_endpoint(dem, layers, Endpoint::Goal, to_m)?;
    if nearest_post(dem, from_m) == nearest_post(dem, to_m) {
        return Err(RouteError::SamePost { at_m: from_m });
    }
    let spacing = dem.spacing();
    let d = (to_m[0] - from_m[0]).hypot(to_m[1] - from_m[1]);
    let mut reach = params.max_stretch * 1.1 * d + 10.0 * spacing;
    let mut stats = SearchStats { alternatives_wanted: params.alternatives, ..SearchStats::default() };
    loop {
        stats.rounds += 1;
        let ellipse = Ellipse { from: from_m, to: to_m, reach_m: reach };
        let grid = Grid::new(dem, layers, params, &ellipse, &[from_m, to_m]);
        let s = grid.index_of(from_m[0], from_m[1]).expect("the start is in its ellipse");
        let t = grid.index_of(to_m[0], to_m[1]).expect("the goal is in its ellipse");
        let mut blocked = BlockedEdges::default();
        let fwd = grid.dijkstra(s, Some(&mut blocked));
        stats.window_posts = grid.w * grid.h;
        if fwd.cost[t].is_finite() {
            let l0 = f64::from(fwd.len_m[t]);
            if params.max_stretch * l0 > reach && !grid.covers_map {
                reach = params.max_stretch * l0 * 1.05 + 2.0 * spacing;
                continue;
            }
            let bwd = grid.dijkstra(t, None);
            stats.settled_posts = fwd.order.len() + bwd.order.len();
            return build(dem, &grid, &fwd, &bwd, params, [from_m, to_m], [s, t], id_prefix, stats);
        }
        if !fwd.cut || grid.covers_map {
            let (best, dist) = fwd
                .order
                .iter()
                .map(|&v| {
                    let p = grid.xy(v as usize);
                    (v, (p[0] - to_m[0]).hypot(p[1] - to_m[1]))
                })
                .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)))
                .expect("the start is settled");
            let frontier_m = if best as usize == s { from_m } else { grid.xy(best as usize) };
            return Err(RouteError::Unreachable(Box::new(super::Frontier {
                from_m,
                to_m,
                frontier_m,
                frontier_to_goal_m: dist,
                reached_posts: fwd.order.len(),
                blocked,
                limits: format!(
                    "pitch {} deg, roll {} deg, step and 3 x roughness under {} m, keep-out {} m",
                    params.max_pitch_deg, params.max_roll_deg, params.rover.clearance_m, params.keep_out_m
                ),
            })));
        }
        reach *= 2.0;
    }
}

/// A chosen route on the grid.
struct Chosen {
    nodes: Vec<u32>,
    len_m: f64,
    /// Posts within the overlap distance of it.
    near: Vec<bool>,
    /// Length of each post's start-tree path (resp. goal-tree path) that runs near it.
    near_fwd: Vec<f32>,
    near_bwd: Vec<f32>,
}

fn near_mask(grid: &Grid, nodes: &[u32], distance_m: f64) -> Vec<bool> {
    let mut mask = vec![false; grid.w * grid.h];
    for &v in nodes {
        mask[v as usize] = true;
    }
    let d = distance_transform(&mask, grid.w, grid.h);
    let lim = distance_m / grid.spacing + 1e-9;
    d.iter().map(|&x| x <= lim).collect()
}

/// Along each post's tree path, the length whose both ends are near.
fn near_along(tree: &Tree, near: &[bool]) -> Vec<f32> {
    let mut out = vec![0f32; near.len()];
    for &v in tree.order.iter().skip(1) {
        let v = v as usize;
        let p = tree.parent[v] as usize;
        out[v] = out[p] + if near[v] && near[p] { tree.len_m[v] - tree.len_m[p] } else { 0.0 };
    }
    out
}

/// The via route through `v`: the start tree's path to v, then the goal tree's from v.
fn via_path(fwd: &Tree, bwd: &Tree, v: usize) -> Vec<u32> {
    let mut nodes = Vec::new();
    let mut u = v as u32;
    while u != NONE {
        nodes.push(u);
        u = fwd.parent[u as usize];
    }
    nodes.reverse();
    let mut u = bwd.parent[v];
    while u != NONE {
        nodes.push(u);
        u = bwd.parent[u as usize];
    }
    nodes
}

/// Length of `nodes`' edges whose both ends are near.
fn overlap_m(grid: &Grid, nodes: &[u32], near: &[bool]) -> f64 {
    nodes
        .windows(2)
        .filter(|w| near[w[0] as usize] && near[w[1] as usize])
        .map(|w| {
            let (a, b) = (grid.xy(w[0] as usize), grid.xy(w[1] as usize));
            (a[0] - b[0]).hypot(a[1] - b[1])
        })
        .sum()
}

fn choose(grid: &Grid, fwd: &Tree, bwd: &Tree, params: &RouteParams, stats: &mut SearchStats) -> Vec<Chosen> {
    let total = |v: usize| fwd.cost[v] + bwd.cost[v];
    let len = |v: usize| f64::from(fwd.len_m[v]) + f64::from(bwd.len_m[v]);
    let both = |v: usize| fwd.cost[v].is_finite() && bwd.cost[v].is_finite();
    // The best route: through the optimal post nearest the middle (by cost).
    let c_star = fwd.order.iter().map(|&v| v as usize).filter(|&v| both(v)).map(total).fold(f64::INFINITY, f64::min);
    let v0 = fwd
        .order
        .iter()
        .map(|&v| v as usize)
        .filter(|&v| both(v) && total(v) <= c_star * (1.0 + 1e-9))
        .min_by(|&a, &b| {
            (fwd.cost[a] - bwd.cost[a]).abs().total_cmp(&(fwd.cost[b] - bwd.cost[b]).abs()).then(a.cmp(&b))
        })
        .expect("the goal is reached");
    let mut chosen: Vec<Chosen> = Vec::new();
    let mut on_path = vec![false; grid.w * grid.h];
    let add = |nodes: Vec<u32>, chosen: &mut Vec<Chosen>| {
        let near = near_mask(grid, &nodes, params.overlap_distance_m);
        let near_fwd = near_along(fwd, &near);
        let near_bwd = near_along(bwd, &near);
        let len_m = nodes
            .windows(2)
            .map(|w| {
                let (a, b) = (grid.xy(w[0] as usize), grid.xy(w[1] as usize));
                (a[0] - b[0]).hypot(a[1] - b[1])
            })
            .sum();
        chosen.push(Chosen { nodes, len_m, near, near_fwd, near_bwd });
    };
    add(via_path(fwd, bwd, v0), &mut chosen);
    stats.best_grid_length_m = chosen[0].len_m;
    if params.alternatives == 1 {
        return chosen;
    }
    let quick_ok = |v: usize, chosen: &[Chosen]| {
        let lv = len(v);
        let lmin = chosen.iter().map(|c| c.len_m).fold(f64::INFINITY, f64::min);
        let lmax = chosen.iter().map(|c| c.len_m).fold(0.0, f64::max);
        if lv > params.max_stretch * lmin.min(lv) + 1e-6 || lmax > params.max_stretch * lv + 1e-6 {
            return false;
        }
        chosen.iter().all(|c| f64::from(c.near_fwd[v] + c.near_bwd[v]) <= params.max_overlap * lv.min(c.len_m) + 1e-6)
    };
    let mut cand: Vec<(f64, u32)> = fwd
        .order
        .iter()
        .filter(|&&v| both(v as usize) && quick_ok(v as usize, &chosen))
        .map(|&v| (total(v as usize), v))
        .collect();
    cand.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    stats.candidates = cand.len();
    for &(_, v) in &cand {
        if chosen.len() >= params.alternatives || stats.paths_built >= MAX_PATHS_BUILT {
            break;
        }
        let v = v as usize;
        if !quick_ok(v, &chosen) {
            continue;
        }
        stats.paths_built += 1;
        let nodes = via_path(fwd, bwd, v);
        // Simple: no post twice.
        let mut simple = true;
        for &u in &nodes {
            if std::mem::replace(&mut on_path[u as usize], true) {
                simple = false;
            }
        }
        for &u in &nodes {
            on_path[u as usize] = false;
        }
        if !simple {
            continue;
        }
        // The other way round: each chosen route's length near this one.
        let lv = len(v);
        let near_v = near_mask(grid, &nodes, params.overlap_distance_m);
        if chosen.iter().any(|c| overlap_m(grid, &c.nodes, &near_v) > params.max_overlap * lv.min(c.len_m) + 1e-6) {
            continue;
        }
        add(nodes, &mut chosen);
    }
    chosen
}

/// The routes' straight stretches between branch points, pulled straight.
fn simplify(grid: &Grid, pts: &[[f64; 2]], tol_m: f64, buf: &mut Vec<(usize, f64)>) -> Vec<[f64; 2]> {
    let m = pts.len();
    let mut cum = vec![0.0; m];
    for j in 1..m {
        let (a, b) = (pts[j - 1], pts[j]);
        cum[j] = cum[j - 1] + grid.segment(a, b, buf).unwrap_or((a[0] - b[0]).hypot(a[1] - b[1]));
    }
    let deviation_ok = |i: usize, j: usize| {
        let (a, b) = (pts[i], pts[j]);
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let l2 = dx * dx + dy * dy;
        pts[i + 1..j].iter().all(|p| {
            let t = (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / l2).clamp(0.0, 1.0);
            (p[0] - a[0] - t * dx).hypot(p[1] - a[1] - t * dy) <= tol_m
        })
    };
    let mut out = vec![pts[0]];
    let mut i = 0;
    while i + 1 < m {
        let mut best = i + 1;
        let mut fails = 0;
        for j in i + 2..m {
            if fails >= 6 {
                break;
            }
            let ok =
                deviation_ok(i, j) && grid.segment(pts[i], pts[j], buf).is_some_and(|c| c <= cum[j] - cum[i] + 1e-9);
            if ok {
                best = j;
                fails = 0;
            } else {
                fails += 1;
            }
        }
        out.push(pts[best]);
        i = best;
    }
    out
}

#[allow(clippy::too_many_arguments)]
fn build(
    dem: &Dem,
    grid: &Grid,
    fwd: &Tree,
    bwd: &Tree,
    params: &RouteParams,
    [from_m, to_m]: [[f64; 2]; 2],
    [s, t]: [usize; 2],
    prefix: &str,
    mut stats: SearchStats,
) -> Result<PlannedNetwork, RouteError> {
    let chosen = choose(grid, fwd, bwd, params, &mut stats);
    stats.alternatives_found = chosen.len();
    if chosen.len() < params.alternatives {
        stats.shortfall = Some(format!(
            "{} of {} routes: no other simple route within {} x the shortest length and {} % overlap \
             (routes closer than {} m) in the searched ellipse",
            chosen.len(),
            params.alternatives,
            params.max_stretch,
            100.0 * params.max_overlap,
            params.overlap_distance_m
        ));
    }
    let pos = |v: u32| -> [f64; 2] {
        match v as usize {
            x if x == s => from_m,
            x if x == t => to_m,
            x => grid.xy(x),
        }
    };
    // Where each route has each post.
    let at: Vec<HashMap<u32, usize>> =
        chosen.iter().map(|c| c.nodes.iter().enumerate().map(|(k, &v)| (v, k)).collect()).collect();
    let k = chosen.len();
    let members = |v: u32| -> u64 { (0..k).filter(|&r| at[r].contains_key(&v)).fold(0u64, |m, r| m | 1 << r) };
    let sharing = |a: u32, b: u32| -> u64 {
        (0..k)
            .filter(|&r| matches!((at[r].get(&a), at[r].get(&b)), (Some(&x), Some(&y)) if x.abs_diff(y) == 1))
            .fold(0u64, |m, r| m | 1 << r)
    };
    // Branch points, in the order routes meet them.
    let mut branch: Vec<(u32, u64)> = Vec::new();
    let mut cuts: Vec<Vec<usize>> = Vec::new();
    for c in &chosen {
        let n = c.nodes.len();
        let mut route_cuts = vec![0];
        for j in 0..n - 1 {
            let v = c.nodes[j];
            let m = members(v);
            if m.count_ones() < 2 {
                continue;
            }
            let prev = if j == 0 { m } else { sharing(c.nodes[j - 1], v) };
            let next = sharing(v, c.nodes[j + 1]);
            if prev != m || next != m {
                if j > 0 {
                    route_cuts.push(j);
                }
                if !branch.iter().any(|b| b.0 == v) {
                    branch.push((v, m));
                }
            }
        }
        route_cuts.push(n - 1);
        route_cuts.dedup();
        cuts.push(route_cuts);
    }
    // Simplify each stretch once (shared stretches are the same posts).
    let mut done: HashMap<Vec<u32>, Vec<[f64; 2]>> = HashMap::new();
    let mut buf = Vec::new();
    let mut polylines: Vec<Vec<[f64; 2]>> = Vec::new();
    for (c, route_cuts) in chosen.iter().zip(&cuts) {
        let mut line = vec![pos(c.nodes[0])];
        for w in route_cuts.windows(2) {
            let piece = &c.nodes[w[0]..=w[1]];
            let reversed = piece[0] > piece[piece.len() - 1];
            let key: Vec<u32> = if reversed { piece.iter().rev().copied().collect() } else { piece.to_vec() };
            let simple = done.entry(key.clone()).or_insert_with(|| {
                let pts: Vec<[f64; 2]> = key.iter().map(|&v| pos(v)).collect();
                simplify(grid, &pts, params.simplify_tolerance_m, &mut buf)
            });
            let mut pts = simple.clone();
            if reversed {
                pts.reverse();
            }
            line.extend_from_slice(&pts[1..]);
        }
        polylines.push(line);
    }
    // The quantised polylines the rover gets, their cost, and the routes ranked by it.
    let mut quantised: Vec<Vec<[i32; 2]>> = Vec::new();
    let mut costs = Vec::new();
    let mut min_hazard = Vec::new();
    for line in &polylines {
        let mut points_cm: Vec<[i32; 2]> = line.iter().map(|&p| point_cm(p)).collect();
        points_cm.dedup();
        let pts: Vec<[f64; 2]> = points_cm.iter().map(|&p| point_m(p)).collect();
        let mut cost = 0.0;
        let mut min_hazard_m = f64::INFINITY;
        for w in pts.windows(2) {
            cost += grid.segment(w[0], w[1], &mut buf).unwrap_or_else(|| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]));
            if grid.cells(w[0], w[1], &mut buf) {
                min_hazard_m = buf.iter().map(|&(c, _)| f64::from(grid.hazard_dist_m[c])).fold(min_hazard_m, f64::min);
            }
        }
        quantised.push(points_cm);
        costs.push(cost);
        min_hazard.push(min_hazard_m);
    }
    let mut order: Vec<usize> = (0..k).collect();
    order.sort_by(|&a, &b| costs[a].total_cmp(&costs[b]).then(a.cmp(&b)));
    let mut rank = vec![0; k];
    for (r, &c) in order.iter().enumerate() {
        rank[c] = r;
    }
    let id = |r: usize| format!("{prefix}r{r}");
    let routes = order.iter().map(|&c| Route { id: id(rank[c]), points_cm: quantised[c].clone() }).collect();
    let branch_points = branch
        .iter()
        .enumerate()
        .map(|(j, &(v, m))| {
            let mut ranks: Vec<usize> = (0..k).filter(|c| m & (1 << c) != 0).map(|c| rank[c]).collect();
            ranks.sort_unstable();
            BranchPoint {
                id: format!("{prefix}b{j}"),
                at_cm: point_cm(pos(v)),
                routes: ranks.into_iter().map(id).collect(),
            }
        })
        .collect();
    let network = RouteNetwork { routes, branch_points };
    network.validate().map_err(|e| RouteError::Invalid(format!("the planned network does not validate: {e}")))?;
    // Reports, on the quantised polylines.
    let lengths: Vec<f64> = network.routes.iter().map(Route::length_m).collect();
    let shortest = lengths.iter().copied().fold(f64::INFINITY, f64::min);
    let mut reports = Vec::new();
    for (r, route) in network.routes.iter().enumerate() {
        let i = order[r];
        let pts = route.points_m();
        let a = assess_route(dem, &pts, &params.rover, params)?;
        let (cost, min_hazard_m) = (costs[i], min_hazard[i]);
        let max_overlap_fraction = (0..k)
            .filter(|&j| j != i)
            .map(|j| {
                let (a, b) = (&chosen[i], &chosen[j]);
                let o = overlap_m(grid, &a.nodes, &b.near).max(overlap_m(grid, &b.nodes, &a.near));
                o / a.len_m.min(b.len_m)
            })
            .fold(0.0, f64::max);
        reports.push(RouteReport {
            id: route.id.clone(),
            length_m: lengths[r],
            cost,
            max_pitch_deg: a.max_pitch_deg,
            max_roll_deg: a.max_roll_deg,
            max_step_m: a.max_step_m,
            max_roughness_m: a.max_roughness_m,
            limits_met: a.limits_met,
            stretch: lengths[r] / shortest,
            max_overlap_fraction,
            points: route.points_cm.len(),
            min_hazard_distance_m: min_hazard_m,
        });
    }
    Ok(PlannedNetwork { network, routes: reports, from_m, to_m, stats })
}
