//! `vap passability`: is a campaign mission's ground passable at all by the rover's
//! own criteria? Measured on the simulator's truth, for the same missions as `vap
//! campaign` (the same [`plan_mission`] start and goal for a seed).
//!
//! A campaign that reaches no goal says little until one knows whether the goals
//! could be reached: this measure separates what the rover's eyes and decisions
//! miss from what its criteria of safe ground forbid. For mission `i`:
//!
//! 1. **The map a perfect pair of eyes would build**: the truth's heights
//!    ([`vap_terrain::Site::height`]) at the centre of every cell of the rover's 5 cm
//!    local map grid ([`LocalMap`], the rover's own cell size and alignment), over the
//!    square that holds the start and the goal with [`MARGIN_M`] round them, every
//!    cell known.
//! 2. **The rover's hazard map of it**: coarsened by the rover's factor
//!    ([`PerceptionParams::hazard_factor`], 0.15 m posts) and classed for the rover's
//!    geometry with its clearance less a margin ([`hazard_map`]): for each margin asked
//!    for (the rover's `CLEARANCE_MARGIN_M` of 0.08 m, which its map needs for its
//!    errors; 0 for the chassis' own 0.3 m).
//! 3. **The detour planner's search on it, over the whole square**: the same Dijkstra
//!    ([`vap_mapping::detour::cost_field`]: free and caution posts no steeper than the
//!    route's pitch and roll limits, no corner cutting, caution at three times the
//!    length) from the start's post.
//!
//! The mission is **passable** at a margin when a post within [`REACH_RADIUS_M`] of
//! the goal is reached; `path_m` is the length of the grid path to the nearest such
//! post (8-connected steps: up to 8 % longer than a smoothed path). This is an upper
//! bound on what the rover can do with perfect perception and a global view: the
//! rover plans its detours on the 10 m it sees and follows the Earth's routes, which
//! the orbital map drew without the rocks. The belly-pan check the rover makes on
//! its fine map where the footprint disc says hazard (`check_stretch_with_belly`)
//! is not applied here: the detour planner does not apply it either.
//!
//! Outputs in `DIR`: `passability.csv` (a row per mission), `passability-NN.png`
//! (the hazard map at the first margin: free green, caution yellow, hazard red, the
//! path blue, the start and the goal's reach circle magenta, north up) and
//! `passability.json`, the summary line the command prints last.

use std::path::{Path, PathBuf};

use anyhow::Context as _;
use serde::Serialize;
use vap_clock::Stopwatch;
use vap_mapping::detour::{DetourParams, cost_field};
use vap_mapping::layers::{Traversability, TraversabilityParams};
use vap_mapping::local::{HazardMap, LocalMap, PerceptionParams, hazard_map};
use vap_mapping::routes::RouteParams;
use vap_terrain::{Site, SiteConfig};

use crate::campaign::{MissionPlan, REACH_RADIUS_M, check_rock_abundance, plan_mission_on};

/// Ground round the start and the goal that the square holds, metres.
pub const MARGIN_M: f64 = 8.0;

/// How to measure.
#[derive(Clone, Debug)]
pub struct PassabilityOptions {
    /// How many missions (mission `i` as `vap campaign`'s).
    pub missions: u32,
    /// The sites' rock abundance.
    pub rock_abundance: f64,
    /// Mission `i` is seeded `seed + i`.
    pub seed: u64,
    /// Distance of the goals from the start, metres (min, max).
    pub goal_distance_m: [f64; 2],
    /// The clearance margins to measure at, metres (the first draws the pictures).
    pub clearance_margins_m: Vec<f64>,
    /// The folder (created; must be empty or absent).
    pub out: PathBuf,
    /// Print progress lines.
    pub progress: bool,
}

/// One mission at one clearance margin.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Passage {
    /// The clearance margin, metres.
    pub clearance_margin_m: f64,
    /// A post within [`REACH_RADIUS_M`] of the goal is reached from the start.
    pub passable: bool,
    /// The grid path's length to it, metres (None: not passable).
    pub path_m: Option<f64>,
    /// How far from the goal the reachable ground comes, metres.
    pub closest_m: f64,
    /// Fraction of the square's posts that are hazards.
    pub hazard_fraction: f64,
    /// The class of the start's own post.
    pub start_class: Traversability,
}

/// One mission's row.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MissionPassability {
    /// Where it starts and goes.
    pub plan: MissionPlan,
    /// At each margin, in the options' order.
    pub passages: Vec<Passage>,
    /// Wall seconds for this mission.
    pub wall_s: f64,
}

/// The summary at one margin.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MarginSummary {
    /// The clearance margin, metres.
    pub clearance_margin_m: f64,
    /// Missions whose goal is passable.
    pub passable: u32,
    /// Median of the passable missions' path length over their straight distance.
    pub path_ratio_p50: Option<f64>,
    /// Mean fraction of hazard posts.
    pub hazard_fraction_mean: f64,
}

/// The JSON line `vap passability` prints last.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PassabilitySummary {
    /// Missions measured.
    pub missions: u32,
    /// Missions that could not be planned (no clear ground for a start or a goal).
    pub plan_failures: u32,
    /// The sites' rock abundance.
    pub rock_abundance: f64,
    /// The first mission's seed.
    pub seed: u64,
    /// At each margin.
    pub margins: Vec<MarginSummary>,
    /// Wall seconds.
    pub wall_s: f64,
}

/// The map a perfect pair of eyes would build over the square round `plan`, coarsened
/// to the rover's hazard posts (module documentation, step 1).
pub fn truth_map(site: &Site, plan: &MissionPlan) -> anyhow::Result<vap_dem::Dem> {
    let (s, g) = ([plan.start.x_m, plan.start.y_m], plan.goal);
    let centre = [0.5 * (s[0] + g[0]), 0.5 * (s[1] + g[1])];
    let half = 0.5 * (s[0] - g[0]).abs().max((s[1] - g[1]).abs()) + MARGIN_M;
    let params = PerceptionParams::default();
    let cell = params.cell_m;
    let mut map = LocalMap::new(centre, half, cell).context("the truth's local map")?;
    // One sample at every post of the map (each cell's centre).
    let (x0, y0) = map.dem().origin();
    let n = map.side();
    let dem = vap_terrain::export::truth_dem_region(site, x0, y0, cell, n, n).context("the truth's heights")?;
    let points: Vec<[f64; 3]> = (0..n * n)
        .map(|i| {
            let (x, y) = dem.post_xy(i % n, i / n);
            [x, y, f64::from(dem.heights()[i])]
        })
        .collect();
    map.add_points(&points);
    Ok(map.coarsened(params.hazard_factor).context("coarsening the truth's map")?.dem())
}

/// The rover's hazard map of a [`truth_map`] for its clearance less
/// `clearance_margin_m` (step 2).
pub fn hazards_at(coarse: &vap_dem::Dem, clearance_margin_m: f64) -> anyhow::Result<HazardMap> {
    let rover = TraversabilityParams {
        clearance_m: TraversabilityParams::default().clearance_m - clearance_margin_m,
        ..TraversabilityParams::default()
    };
    anyhow::ensure!(rover.clearance_m > 0.0, "a clearance margin of {clearance_margin_m} m leaves no clearance");
    Ok(hazard_map(coarse, &rover)?)
}

/// [`hazards_at`] of the [`truth_map`] round `plan` (steps 1 and 2).
pub fn truth_hazards(site: &Site, plan: &MissionPlan, clearance_margin_m: f64) -> anyhow::Result<HazardMap> {
    hazards_at(&truth_map(site, plan)?, clearance_margin_m)
}

/// The detour planner's search on `hz` from the start to the goal's reach (step 3):
/// the passage, and the path's posts when passable.
pub fn passage(hz: &HazardMap, plan: &MissionPlan, clearance_margin_m: f64) -> (Passage, Option<Vec<usize>>) {
    let grid = hz.grid();
    let w = grid.width();
    let hazards = hz.class.iter().filter(|&&c| c == Traversability::Hazard).count();
    let mut out = Passage {
        clearance_margin_m,
        passable: false,
        path_m: None,
        closest_m: f64::INFINITY,
        hazard_fraction: hazards as f64 / hz.class.len().max(1) as f64,
        start_class: Traversability::Unknown,
    };
    let Some(start) = hz.class_at_m(plan.start.x_m, plan.start.y_m).1 else { return (out, None) };
    out.start_class = hz.class[start];
    let limits = RouteParams::default();
    let max_slope_deg = limits.max_pitch_deg.min(limits.max_roll_deg);
    let slope = hz.layers.slope_deg.heights();
    let enterable = |i: usize| {
        matches!(hz.class[i], Traversability::Free | Traversability::Caution) && f64::from(slope[i]) <= max_slope_deg
    };
    let field = cost_field(hz, start, enterable, DetourParams::default().caution_cost);
    let mut best: Option<(f64, usize)> = None;
    for (i, &c) in field.cost.iter().enumerate() {
        if c == u64::MAX {
            continue;
        }
        let (x, y) = grid.post_xy(i % w, i / w);
        let d = (x - plan.goal[0]).hypot(y - plan.goal[1]);
        out.closest_m = out.closest_m.min(d);
        if d <= REACH_RADIUS_M && best.is_none_or(|(b, _)| d < b) {
            best = Some((d, i));
        }
    }
    let Some((_, end)) = best else { return (out, None) };
    let Some(chain) = field.path_to(end) else { return (out, None) };
    let length: f64 = chain
        .windows(2)
        .map(|p| {
            let (a, b) = (grid.post_xy(p[0] % w, p[0] / w), grid.post_xy(p[1] % w, p[1] / w));
            (a.0 - b.0).hypot(a.1 - b.1)
        })
        .sum();
    out.passable = true;
    out.path_m = Some(length);
    (out, Some(chain))
}

/// The picture of `hz` with the path and the start and goal (module documentation).
fn write_picture(path: &Path, hz: &HazardMap, plan: &MissionPlan, chain: Option<&[usize]>) -> anyhow::Result<()> {
    let grid = hz.grid();
    let (w, h, mut rgb) = hz.picture_rgb();
    let mut paint = |col: usize, row: usize, colour: [u8; 3]| {
        let y = h - 1 - row;
        rgb[3 * (y * w + col)..3 * (y * w + col) + 3].copy_from_slice(&colour);
    };
    for &i in chain.unwrap_or(&[]) {
        paint(i % w, i / w, [0, 60, 255]);
    }
    for (centre, radius) in [([plan.start.x_m, plan.start.y_m], 0.5), (plan.goal, REACH_RADIUS_M)] {
        for k in 0..360 {
            let a = f64::from(k).to_radians();
            let (c, r) = grid.grid_coords(centre[0] + radius * a.cos(), centre[1] + radius * a.sin());
            let (c, r) = (c.round(), r.round());
            if c >= 0.0 && r >= 0.0 && (c as usize) < w && (r as usize) < h {
                paint(c as usize, r as usize, [255, 0, 255]);
            }
        }
    }
    vap_vision::io::write_rgb_png(path, w, h, &rgb).with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

fn write_table(path: &Path, rows: &[MissionPassability]) -> anyhow::Result<()> {
    use std::fmt::Write as _;
    let mut s = String::from("mission,seed,goal_distance_m");
    if let Some(first) = rows.first() {
        for p in &first.passages {
            let m = p.clearance_margin_m;
            write!(s, ",passable_{m},path_m_{m},closest_m_{m},hazard_fraction_{m},start_class_{m}")?;
        }
    }
    s.push_str(",wall_s\n");
    for r in rows {
        write!(s, "{},{},{:.2}", r.plan.index, r.plan.seed, r.plan.goal_distance_m)?;
        for p in &r.passages {
            let path_m = p.path_m.map_or(String::new(), |v| format!("{v:.2}"));
            write!(s, ",{},{path_m},{:.2},{:.4},{:?}", p.passable, p.closest_m, p.hazard_fraction, p.start_class)?;
        }
        writeln!(s, ",{:.1}", r.wall_s)?;
    }
    std::fs::write(path, s).with_context(|| format!("writing {}", path.display()))
}

/// The summary of `rows` (module documentation).
pub fn summarise(
    rows: &[MissionPassability],
    opts: &PassabilityOptions,
    plan_failures: u32,
    wall_s: f64,
) -> PassabilitySummary {
    let margins = opts
        .clearance_margins_m
        .iter()
        .enumerate()
        .map(|(k, &m)| {
            let at: Vec<&Passage> = rows.iter().map(|r| &r.passages[k]).collect();
            let ratios = rows.iter().filter_map(|r| r.passages[k].path_m.map(|p| p / r.plan.goal_distance_m));
            MarginSummary {
                clearance_margin_m: m,
                passable: at.iter().filter(|p| p.passable).count() as u32,
                path_ratio_p50: crate::evaluation::percentile(ratios, 0.5),
                hazard_fraction_mean: at.iter().map(|p| p.hazard_fraction).sum::<f64>() / at.len().max(1) as f64,
            }
        })
        .collect();
    PassabilitySummary {
        missions: opts.missions,
        plan_failures,
        rock_abundance: opts.rock_abundance,
        seed: opts.seed,
        margins,
        wall_s,
    }
}

/// Measures every mission (module documentation).
pub fn run_passability(opts: &PassabilityOptions) -> anyhow::Result<PassabilitySummary> {
    anyhow::ensure!(opts.missions > 0, "--missions must be at least 1");
    check_rock_abundance(opts.rock_abundance)?;
    anyhow::ensure!(!opts.clearance_margins_m.is_empty(), "at least one clearance margin");
    if opts.out.exists() && std::fs::read_dir(&opts.out)?.next().is_some() {
        anyhow::bail!("folder {} exists and is not empty", opts.out.display());
    }
    std::fs::create_dir_all(&opts.out).with_context(|| format!("creating {}", opts.out.display()))?;
    let wall = Stopwatch::start();
    let (mut rows, mut plan_failures) = (Vec::new(), 0);
    for index in 0..opts.missions {
        let seed = opts.seed + u64::from(index);
        let one = Stopwatch::start();
        let site = Site::new(SiteConfig::for_run(seed, Some(opts.rock_abundance))).context("the mission's site")?;
        let plan = match plan_mission_on(&site, index, seed, opts.goal_distance_m) {
            Ok(p) => p,
            Err(e) => {
                plan_failures += 1;
                if opts.progress {
                    eprintln!("passability: mission-{index:02} (seed {seed}) not planned: {e:#}");
                }
                continue;
            }
        };
        let coarse = truth_map(&site, &plan).with_context(|| format!("mission {index}"))?;
        let mut passages = Vec::new();
        for (k, &m) in opts.clearance_margins_m.iter().enumerate() {
            let hz = hazards_at(&coarse, m).with_context(|| format!("mission {index}"))?;
            let (p, chain) = passage(&hz, &plan, m);
            if k == 0 {
                write_picture(&opts.out.join(format!("passability-{index:02}.png")), &hz, &plan, chain.as_deref())?;
            }
            passages.push(p);
        }
        if opts.progress {
            let words: Vec<String> = passages
                .iter()
                .map(|p| match p.path_m {
                    Some(l) => format!("margin {} m: passable, {l:.1} m", p.clearance_margin_m),
                    None => format!(
                        "margin {} m: blocked, {:.1} m from the goal at best",
                        p.clearance_margin_m, p.closest_m
                    ),
                })
                .collect();
            eprintln!(
                "passability: mission-{index:02} (seed {seed}, goal {:.1} m) {} [{:.1} s]",
                plan.goal_distance_m,
                words.join("; "),
                one.elapsed_s()
            );
        }
        rows.push(MissionPassability { plan, passages, wall_s: one.elapsed_s() });
    }
    write_table(&opts.out.join("passability.csv"), &rows)?;
    let summary = summarise(&rows, opts, plan_failures, wall.elapsed_s());
    let path = opts.out.join("passability.json");
    std::fs::write(&path, serde_json::to_string_pretty(&summary)?)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;
    use vap_config::scenario::StartPose;

    fn plan(start: [f64; 2], goal: [f64; 2]) -> MissionPlan {
        MissionPlan {
            index: 0,
            seed: 1,
            start: StartPose { x_m: start[0], y_m: start[1], yaw_deg: 0.0 },
            goal,
            goal_distance_m: (goal[0] - start[0]).hypot(goal[1] - start[1]),
        }
    }

    /// A flat DEM at 0.15 m from (-10, -10) with a wall of 0.6 m across x = 0 from
    /// y = -10 to `wall_to_y`: a gap above it when it stops short.
    fn walled(wall_to_y: f64) -> HazardMap {
        let (n, cell) = (134, 0.15);
        let mut z = vec![0.0f32; n * n];
        for r in 0..n {
            for c in 0..n {
                let (x, y) = (-10.0 + c as f64 * cell, -10.0 + r as f64 * cell);
                if x.abs() <= 0.3 && y <= wall_to_y {
                    z[r * n + c] = 0.6;
                }
            }
        }
        let dem = vap_dem::Dem::from_heights(-10.0, -10.0, 0.15, n, n, z).unwrap();
        hazard_map(&dem, &TraversabilityParams::default()).unwrap()
    }

    #[test]
    fn a_gap_in_a_wall_is_found_and_a_closed_wall_is_not() {
        let p = plan([-5.0, 0.0], [5.0, 0.0]);
        // A gap from y = 4 up. At least over the wall's end both ways, 2 hypot(5, 4) less
        // the goal's reach; at most the grid path by (0, 6.5) (the gap's middle).
        let (open, chain) = passage(&walled(4.0), &p, 0.0);
        assert!(open.passable, "{open:?}");
        let l = open.path_m.unwrap();
        let least = 2.0 * 5.0f64.hypot(4.0) - REACH_RADIUS_M;
        let octile = 6.5 + (std::f64::consts::SQRT_2 - 1.0) * 5.0;
        assert!(l > least && l < 2.0 * octile, "{l} m, not in ({least}, {})", 2.0 * octile);
        let chain = chain.unwrap();
        let g = walled(4.0);
        assert!(chain.iter().all(|&i| g.class[i] != Traversability::Hazard));
        // Closed to the top edge but for the map's own edge posts (unknown: never entered).
        let (shut, chain) = passage(&walled(20.0), &p, 0.0);
        assert!(!shut.passable && chain.is_none(), "{shut:?}");
        assert!(shut.closest_m > 4.0, "only the near side is reached: {shut:?}");
        assert!(shut.hazard_fraction > 0.05 && shut.hazard_fraction < 0.2, "{shut:?}");
    }

    #[test]
    fn the_truth_map_is_the_rovers_grid_fully_known_and_the_margin_adds_hazards() {
        let site = Site::new(SiteConfig::for_run(3, Some(0.15))).unwrap();
        let p = plan([0.0, 0.0], [6.0, 2.0]);
        let full = truth_hazards(&site, &p, 0.0).unwrap();
        let margin = truth_hazards(&site, &p, 0.08).unwrap();
        let grid = full.grid();
        assert!((grid.spacing() - 0.15).abs() < 1e-12);
        // The square holds start and goal with the margin round them.
        let (ox, oy) = grid.origin();
        assert!(ox <= -MARGIN_M + 0.2 && oy <= -1.0 - MARGIN_M + 0.2, "{:?}", grid.origin());
        // Known everywhere but within the footprint's reach of the square's edge.
        let reach = TraversabilityParams::default().footprint_radius_m(0.15) + 0.15;
        let (w, h) = (grid.width(), grid.height());
        for (i, c) in full.class.iter().enumerate() {
            let (col, row) = (i % w, i / w);
            let edge = 0.15 * col.min(row).min(w - 1 - col).min(h - 1 - row) as f64;
            assert!(*c != Traversability::Unknown || edge <= reach, "unknown {edge} m inside the edge");
        }
        let count = |hz: &HazardMap| hz.class.iter().filter(|&&c| c == Traversability::Hazard).count();
        assert!(count(&margin) > count(&full), "{} against {}", count(&margin), count(&full));
        assert!(count(&full) > 0, "rocks at 0.15 make hazards");
    }
}
