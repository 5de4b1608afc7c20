//! The search grid of the planner: the DEM's posts inside an ellipse around the start
//! and the goal, each post passable or blocked (with its reason), and Dijkstra on its
//! 8-connected graph with heading-dependent edges.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use vap_dem::Dem;

use super::{BlockedEdges, RouteParams};
use crate::layers::{Layers, Traversability};

/// Why a post of the search grid is blocked (0: passable).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub(crate) enum Block {
    Free = 0,
    Unknown = 1,
    Step = 2,
    Roughness = 3,
    Slope = 4,
    KeepOut = 5,
    /// Outside the search ellipse (or its window): growing the search may help.
    Outside = 6,
}

/// The 8 neighbour offsets (dc, dr).
pub(crate) const DIRS: [(i64, i64); 8] = [(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)];

/// The planner's view of the map in a window of posts.
#[derive(Debug)]
pub(crate) struct Grid {
    /// Window origin in DEM posts (may be one post past the map's edge).
    pub c0: i64,
    pub r0: i64,
    /// Window size in posts.
    pub w: usize,
    pub h: usize,
    /// Site frame of DEM post (0, 0) and the spacing.
    pub origin: (f64, f64),
    pub spacing: f64,
    pub block: Vec<Block>,
    pub gx: Vec<f32>,
    pub gy: Vec<f32>,
    /// Heading-independent risk per metre (roughness and step, hazard proximity).
    pub risk: Vec<f32>,
    /// Distance to the nearest obstacle post, metres.
    pub hazard_dist_m: Vec<f32>,
    pub tan_pitch: f64,
    pub tan_roll: f64,
    pub tilt_weight: f64,
    /// Neighbour index offsets and lengths (metres) and unit headings.
    pub step: [isize; 8],
    pub len: [f64; 8],
    pub unit: [(f64, f64); 8],
    /// Whether the ellipse holds every post of the map.
    pub covers_map: bool,
}

/// A shortest-path tree from one root over the window.
#[derive(Debug)]
pub(crate) struct Tree {
    pub cost: Vec<f64>,
    pub len_m: Vec<f32>,
    pub parent: Vec<u32>,
    /// Settled posts in order.
    pub order: Vec<u32>,
    /// A blocked-by-`Outside` edge was met: a larger search could reach further.
    pub cut: bool,
}

pub(crate) const NONE: u32 = u32::MAX;

/// The blocking reason of a known footprint under `params` (obstacles only; keep-out
/// is applied later).
fn obstacle(layers: &Layers, params: &RouteParams, i: usize) -> Block {
    let (slope, rough, step) = (
        f64::from(layers.slope_deg.heights()[i]),
        f64::from(layers.roughness_m.heights()[i]),
        f64::from(layers.step_m.heights()[i]),
    );
    let gx = layers.gradient[0].heights()[i];
    let gy = layers.gradient[1].heights()[i];
    let rover = &params.rover;
    match rover.classify(slope, rough, step) {
        Traversability::Unknown => Block::Unknown,
        _ if gx.is_nan() || gy.is_nan() => Block::Unknown,
        Traversability::Hazard => {
            if step > rover.clearance_m {
                Block::Step
            } else if 3.0 * rough > rover.clearance_m {
                Block::Roughness
            } else {
                Block::Slope
            }
        }
        _ => Block::Free,
    }
}

/// "No obstacle" in the squared distance transform: far beyond any window (posts^2).
const FAR: f64 = 1e12;

/// Exact squared Euclidean distance transform in 1-D (Felzenszwalb & Huttenlocher):
/// `out[q] = min_p (q - p)^2 + f[p]`.
fn edt_1d(f: &[f64], out: &mut [f64], v: &mut [usize], z: &mut [f64]) {
    let n = f.len();
    let mut k = 0usize;
    v[0] = 0;
    z[0] = f64::NEG_INFINITY;
    z[1] = f64::INFINITY;
    for q in 1..n {
        loop {
            let p = v[k];
            let s = ((f[q] + (q * q) as f64) - (f[p] + (p * p) as f64)) / (2.0 * (q as f64 - p as f64));
            if s <= z[k] {
                // z[0] is -inf: k never goes below 0.
                k -= 1;
                continue;
            }
            k += 1;
            v[k] = q;
            z[k] = s;
            z[k + 1] = f64::INFINITY;
            break;
        }
    }
    k = 0;
    for (q, o) in out.iter_mut().enumerate() {
        while z[k + 1] < q as f64 {
            k += 1;
        }
        let p = v[k];
        *o = (q as f64 - p as f64).powi(2) + f[p];
    }
}

/// Distance in posts from each cell of a `w x h` grid to the nearest `true` cell.
pub(crate) fn distance_transform(mask: &[bool], w: usize, h: usize) -> Vec<f64> {
    let n = w.max(h);
    let (mut f, mut out, mut v, mut z) = (vec![0.0; n], vec![0.0; n], vec![0usize; n], vec![0.0; n + 1]);
    let mut d: Vec<f64> = mask.iter().map(|&m| if m { 0.0 } else { FAR }).collect();
    for c in 0..w {
        for r in 0..h {
            f[r] = d[r * w + c];
        }
        edt_1d(&f[..h], &mut out[..h], &mut v[..h], &mut z[..=h]);
        for r in 0..h {
            d[r * w + c] = out[r];
        }
    }
    for r in 0..h {
        f[..w].copy_from_slice(&d[r * w..(r + 1) * w]);
        edt_1d(&f[..w], &mut out[..w], &mut v[..w], &mut z[..=w]);
        d[r * w..(r + 1) * w].copy_from_slice(&out[..w]);
    }
    d.iter_mut().for_each(|x| *x = if *x >= 0.5 * FAR { f64::INFINITY } else { x.sqrt() });
    d
}

/// The ellipse of posts whose distances to the start and the goal sum to at most
/// `reach_m`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Ellipse {
    pub from: [f64; 2],
    pub to: [f64; 2],
    pub reach_m: f64,
}

impl Ellipse {
    fn contains(&self, x: f64, y: f64) -> bool {
        (x - self.from[0]).hypot(y - self.from[1]) + (x - self.to[0]).hypot(y - self.to[1]) <= self.reach_m
    }

    /// Bounding box, metres: (x_min, y_min, x_max, y_max).
    fn bbox(&self) -> [f64; 4] {
        let (dx, dy) = (self.to[0] - self.from[0], self.to[1] - self.from[1]);
        let d = dx.hypot(dy);
        let a = 0.5 * self.reach_m;
        let b = (a * a - 0.25 * d * d).max(0.0).sqrt();
        let (ux, uy) = if d > 0.0 { (dx / d, dy / d) } else { (1.0, 0.0) };
        let hx = (a * a * ux * ux + b * b * uy * uy).sqrt();
        let hy = (a * a * uy * uy + b * b * ux * ux).sqrt();
        let (cx, cy) = (0.5 * (self.from[0] + self.to[0]), 0.5 * (self.from[1] + self.to[1]));
        [cx - hx, cy - hy, cx + hx, cy + hy]
    }
}

impl Grid {
    /// The grid over `ellipse` (clipped to the map, with a one-post frame).
    /// `relax` are points around which the keep-out is lifted (the start and goal),
    /// within `keep_out_m + spacing`.
    pub fn new(dem: &Dem, layers: &Layers, params: &RouteParams, ellipse: &Ellipse, relax: &[[f64; 2]]) -> Self {
        let s = dem.spacing();
        let origin = dem.origin();
        let (mw, mh) = (dem.width() as i64, dem.height() as i64);
        let [x0, y0, x1, y1] = ellipse.bbox();
        let to_c = |x: f64| ((x - origin.0) / s).floor() as i64;
        let to_r = |y: f64| ((y - origin.1) / s).floor() as i64;
        let c0 = to_c(x0).clamp(0, mw - 1) - 1;
        let r0 = to_r(y0).clamp(0, mh - 1) - 1;
        let c1 = (to_c(x1) + 1).clamp(0, mw - 1) + 1;
        let r1 = (to_r(y1) + 1).clamp(0, mh - 1) + 1;
        let (w, h) = ((c1 - c0 + 1) as usize, (r1 - r0 + 1) as usize);
        // Obstacles and their distance over the window plus a margin (keep-out and decay).
        let margin = ((params.keep_out_m + params.hazard_decay_m) / s).ceil() as i64 + 1;
        let (ew, eh) = (w + 2 * margin as usize, h + 2 * margin as usize);
        let mut obstacle_block = vec![Block::Unknown; ew * eh];
        for er in 0..eh {
            let r = r0 - margin + er as i64;
            if r < 0 || r >= mh {
                continue;
            }
            for ec in 0..ew {
                let c = c0 - margin + ec as i64;
                if c < 0 || c >= mw {
                    continue;
                }
                obstacle_block[er * ew + ec] = obstacle(layers, params, (r * mw + c) as usize);
            }
        }
        let mask: Vec<bool> = obstacle_block.iter().map(|&b| b != Block::Free).collect();
        let dist = distance_transform(&mask, ew, eh);
        let n = w * h;
        let (mut block, mut gx, mut gy, mut risk, mut hazard_dist_m) =
            (vec![Block::Outside; n], vec![0f32; n], vec![0f32; n], vec![0f32; n], vec![0f32; n]);
        let rover = &params.rover;
        let relax_m = params.keep_out_m + s;
        for wr in 0..h {
            let r = r0 + wr as i64;
            for wc in 0..w {
                let c = c0 + wc as i64;
                let i = wr * w + wc;
                let on_frame = wr == 0 || wc == 0 || wr == h - 1 || wc == w - 1;
                let (x, y) = (origin.0 + c as f64 * s, origin.1 + r as f64 * s);
                if on_frame || c < 0 || r < 0 || c >= mw || r >= mh || !ellipse.contains(x, y) {
                    block[i] = if c < 0 || r < 0 || c >= mw || r >= mh { Block::Unknown } else { Block::Outside };
                    continue;
                }
                let e = (wr + margin as usize) * ew + wc + margin as usize;
                let d_m = dist[e] * s;
                hazard_dist_m[i] = d_m as f32;
                let ob = obstacle_block[e];
                block[i] = if ob != Block::Free {
                    ob
                } else if d_m <= params.keep_out_m && !relax.iter().any(|p| (x - p[0]).hypot(y - p[1]) <= relax_m) {
                    Block::KeepOut
                } else {
                    Block::Free
                };
                if block[i] != Block::Free {
                    continue;
                }
                let k = (r * mw + c) as usize;
                gx[i] = layers.gradient[0].heights()[k];
                gy[i] = layers.gradient[1].heights()[k];
                let rough = f64::from(layers.roughness_m.heights()[k]);
                let step = f64::from(layers.step_m.heights()[k]);
                let rough_frac = (3.0 * rough / rover.clearance_m).max(step / rover.clearance_m);
                let near = (1.0 - (d_m - params.keep_out_m) / params.hazard_decay_m).clamp(0.0, 1.0);
                risk[i] = (params.roughness_weight * rough_frac + params.hazard_weight * near) as f32;
            }
        }
        // The ellipse (convex) covers the map when it holds the map's four corners.
        let covers_map = [(0, 0), (mw - 1, 0), (0, mh - 1), (mw - 1, mh - 1)]
            .iter()
            .all(|&(c, r)| ellipse.contains(origin.0 + c as f64 * s, origin.1 + r as f64 * s));
        let wi = w as isize;
        let mut step = [0isize; 8];
        let mut len = [0f64; 8];
        let mut unit = [(0f64, 0f64); 8];
        for (k, &(dc, dr)) in DIRS.iter().enumerate() {
            step[k] = dr as isize * wi + dc as isize;
            let l = ((dc * dc + dr * dr) as f64).sqrt();
            len[k] = l * s;
            unit[k] = (dc as f64 / l, dr as f64 / l);
        }
        // A hair inside the limits: the layers hold f32 gradients, the assessment f64.
        let margin_tan = 1.0 - 1e-5;
        Self {
            c0,
            r0,
            w,
            h,
            origin,
            spacing: s,
            block,
            gx,
            gy,
            risk,
            hazard_dist_m,
            tan_pitch: params.max_pitch_deg.to_radians().tan() * margin_tan,
            tan_roll: params.max_roll_deg.to_radians().tan() * margin_tan,
            tilt_weight: params.tilt_weight,
            step,
            len,
            unit,
            covers_map,
        }
    }

    /// Window index of the post nearest (x, y), `None` outside the window.
    pub fn index_of(&self, x: f64, y: f64) -> Option<usize> {
        let c = ((x - self.origin.0) / self.spacing).round() as i64 - self.c0;
        let r = ((y - self.origin.1) / self.spacing).round() as i64 - self.r0;
        (c >= 0 && r >= 0 && (c as usize) < self.w && (r as usize) < self.h).then(|| r as usize * self.w + c as usize)
    }

    /// Site frame of a window post.
    pub fn xy(&self, i: usize) -> [f64; 2] {
        let c = self.c0 + (i % self.w) as i64;
        let r = self.r0 + (i / self.w) as i64;
        [self.origin.0 + c as f64 * self.spacing, self.origin.1 + r as f64 * self.spacing]
    }

    /// Pitch and roll of post `i` for the unit heading (c, s) as fractions of their
    /// limits (tangents): > 1 breaks a limit.
    #[inline]
    pub fn tilt(&self, i: usize, (c, s): (f64, f64)) -> (f64, f64) {
        let (gx, gy) = (f64::from(self.gx[i]), f64::from(self.gy[i]));
        let along = gx * c + gy * s;
        let left = -gx * s + gy * c;
        (along.abs() / self.tan_pitch, left.abs() / self.tan_roll)
    }

    /// Risk per metre at post `i` for the heading.
    #[inline]
    pub fn risk_per_m(&self, i: usize, (p, r): (f64, f64)) -> f64 {
        let t = p.max(r);
        f64::from(self.risk[i]) + self.tilt_weight * t * t
    }

    /// Dijkstra from `root` over the whole window; blocked edges are counted into
    /// `blocked` when given.
    pub fn dijkstra(&self, root: usize, mut blocked: Option<&mut BlockedEdges>) -> Tree {
        let n = self.w * self.h;
        let mut cost = vec![f64::INFINITY; n];
        let mut len_m = vec![f32::INFINITY; n];
        let mut parent = vec![NONE; n];
        let mut done = vec![false; n];
        let mut order = Vec::new();
        let mut cut = false;
        let mut heap = BinaryHeap::new();
        cost[root] = 0.0;
        len_m[root] = 0.0;
        heap.push(Reverse((0u64, root as u32)));
        while let Some(Reverse((bits, u))) = heap.pop() {
            let u = u as usize;
            if done[u] || f64::from_bits(bits) > cost[u] {
                continue;
            }
            done[u] = true;
            order.push(u as u32);
            for k in 0..8 {
                let v = (u as isize + self.step[k]) as usize;
                if done[v] {
                    continue;
                }
                match self.block[v] {
                    Block::Free => {}
                    Block::Outside => {
                        cut = true;
                        continue;
                    }
                    b => {
                        if let Some(c) = blocked.as_deref_mut() {
                            c.count(b);
                        }
                        continue;
                    }
                }
                let dir = self.unit[k];
                let (pu, ru) = self.tilt(u, dir);
                let (pv, rv) = self.tilt(v, dir);
                if pu > 1.0 || pv > 1.0 || ru > 1.0 || rv > 1.0 {
                    if let Some(c) = blocked.as_deref_mut() {
                        if pu > 1.0 || pv > 1.0 {
                            c.pitch += 1;
                        } else {
                            c.roll += 1;
                        }
                    }
                    continue;
                }
                let l = self.len[k];
                let nc = cost[u] + l * (1.0 + 0.5 * (self.risk_per_m(u, (pu, ru)) + self.risk_per_m(v, (pv, rv))));
                if nc < cost[v] {
                    cost[v] = nc;
                    len_m[v] = len_m[u] + l as f32;
                    parent[v] = u as u32;
                    heap.push(Reverse((nc.to_bits(), v as u32)));
                }
            }
        }
        Tree { cost, len_m, parent, order, cut }
    }

    /// The window posts whose nearest-post cells the segment a-b crosses (with a
    /// length > 0), each with the length of the segment inside it; `None` when it
    /// leaves the window.
    pub fn cells(&self, a: [f64; 2], b: [f64; 2], out: &mut Vec<(usize, f64)>) -> bool {
        out.clear();
        // Cell coordinates: post (c, r) owns [c - 0.5, c + 0.5); shift by 0.5.
        let to = |p: [f64; 2]| {
            (
                (p[0] - self.origin.0) / self.spacing - self.c0 as f64 + 0.5,
                (p[1] - self.origin.1) / self.spacing - self.r0 as f64 + 0.5,
            )
        };
        let (ax, ay) = to(a);
        let (bx, by) = to(b);
        let (dx, dy) = (bx - ax, by - ay);
        let total = (b[0] - a[0]).hypot(b[1] - a[1]);
        let (mut cx, mut cy) = (ax.floor() as i64, ay.floor() as i64);
        let (sx, sy) = (if dx > 0.0 { 1 } else { -1 }, if dy > 0.0 { 1 } else { -1 });
        let t_delta_x = if dx != 0.0 { 1.0 / dx.abs() } else { f64::INFINITY };
        let t_delta_y = if dy != 0.0 { 1.0 / dy.abs() } else { f64::INFINITY };
        let mut t_max_x = if dx > 0.0 {
            (cx as f64 + 1.0 - ax) / dx
        } else if dx < 0.0 {
            (ax - cx as f64) / -dx
        } else {
            f64::INFINITY
        };
        let mut t_max_y = if dy > 0.0 {
            (cy as f64 + 1.0 - ay) / dy
        } else if dy < 0.0 {
            (ay - cy as f64) / -dy
        } else {
            f64::INFINITY
        };
        let mut t = 0.0;
        loop {
            let t_next = t_max_x.min(t_max_y).min(1.0);
            if cx < 0 || cy < 0 || cx as usize >= self.w || cy as usize >= self.h {
                return false;
            }
            if t_next - t > 1e-9 {
                out.push((cy as usize * self.w + cx as usize, (t_next - t) * total));
            }
            if t_next >= 1.0 {
                return true;
            }
            t = t_next;
            if t_max_x < t_max_y {
                cx += sx;
                t_max_x += t_delta_x;
            } else {
                cy += sy;
                t_max_y += t_delta_y;
            }
        }
    }

    /// Whether the segment a-b keeps to passable posts within the pitch and roll limits
    /// for its heading; its cost when it does.
    pub fn segment(&self, a: [f64; 2], b: [f64; 2], buf: &mut Vec<(usize, f64)>) -> Option<f64> {
        let l = (b[0] - a[0]).hypot(b[1] - a[1]);
        if l == 0.0 {
            return Some(0.0);
        }
        let dir = ((b[0] - a[0]) / l, (b[1] - a[1]) / l);
        if !self.cells(a, b, buf) {
            return None;
        }
        let mut cost = 0.0;
        for &(i, part) in buf.iter() {
            if self.block[i] != Block::Free {
                return None;
            }
            let (p, r) = self.tilt(i, dir);
            if p > 1.0 || r > 1.0 {
                return None;
            }
            cost += part * (1.0 + self.risk_per_m(i, (p, r)));
        }
        Some(cost)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distance_transform_is_euclidean() {
        let (w, h) = (7, 5);
        let mut mask = vec![false; w * h];
        mask[2 * w + 3] = true;
        let d = distance_transform(&mask, w, h);
        assert_eq!(d[2 * w + 3], 0.0);
        assert!((d[2 * w + 6] - 3.0).abs() < 1e-12);
        assert!((d[4 * w + 5] - 8f64.sqrt()).abs() < 1e-12);
        assert!((d[0] - 13f64.sqrt()).abs() < 1e-12);
        let none = distance_transform(&[false; 6], 3, 2);
        assert!(none.iter().all(|x| x.is_infinite()));
    }
}
