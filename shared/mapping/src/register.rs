//! Where the rover is on the orbital map: registration of its local elevation map
//! against the orbital DEM (an absolute fix of x, y and yaw).
//!
//! The rover places what its mast sees from its pose estimate, so an error of the
//! estimate shifts (and turns) its whole local map against the ground. The fix
//! finds the shift: the planar transform `q = R(yaw) (p - c) + c + t` about the
//! rover's estimated position `c` that best lays the local map on the orbital
//! one, and the rover's true position is then `c + t`, its heading the estimate's
//! plus `yaw`.
//!
//! 1. **Samples.** The local map (5 cm posts, NaN unknown) is averaged into blocks
//!    of [`RegisterParams::sample_m`] (a block needs [`RegisterParams::min_block_known`]
//!    of its posts known): the orbital map (1 m posts from 0.5 m pixels) cannot see
//!    what is smaller, and the blocks are many fewer points.
//! 2. **Cost.** For a transform, each sample's residual is its height less the
//!    orbital map's height at the transformed position (bilinear on the coarse grid,
//!    bicubic on the fine one: `vap_dem::Dem::sample_cubic`; samples off the
//!    orbital map or next to an unknown post are left out); the median residual is
//!    the vertical offset (the rover's height drifts and the two maps have
//!    different datums), taken off; the cost is the mean Huber loss of what is left
//!    ([`RegisterParams::huber_m`]), so that a rock or a hole in one map and not the
//!    other weighs little. Only the samples that stay on known orbital posts over the
//!    whole search are used (a set that changed with the transform would favour the
//!    transforms that push the worst samples off the map). Fewer than
//!    [`RegisterParams::min_samples`] of them: no fix.
//! 3. **Search.** Every translation on a grid of [`RegisterParams::coarse_step_m`]
//!    within [`RegisterParams::search_m`] of the estimate and every heading offset
//!    within [`RegisterParams::yaw_search_deg`] by [`RegisterParams::yaw_step_deg`];
//!    then a finer grid ([`RegisterParams::fine_step_m`]) around the best, and a
//!    Newton step on the cost's quadratic fit for a position between posts.
//! 4. **Checks.** The fix is refused rather than taken wrong:
//!    - at the edge of the search window (the minimum may lie beyond);
//!    - **ambiguous**: another local minimum of the coarse cost, at least
//!      [`RegisterParams::ambiguity_radius_m`] away, costs less than
//!      `1 + min_distinctness` times the best;
//!    - **flat**: the covariance from the cost's curvature (below) is wider than
//!      [`RegisterParams::max_sigma_m`] along its worst direction (flat ground, a
//!      single long slope, a straight ridge: nothing to hold the map in place).
//! 5. **Covariance.** Near its minimum the cost is `C0 + 1/2 d^T H d`; for a
//!    least-squares fit of `n` independent residuals of variance `s^2 = 2 C0` the
//!    estimate's covariance is `s^2 / n * H^-1`. The orbital map's errors are not
//!    independent from sample to sample (its correlation window spans metres), so
//!    `n` is the number of independent patches the samples cover, their area over
//!    [`RegisterParams::error_correlation_m`] squared. `H` is the finite-difference
//!    Hessian of the cost over x, y and yaw at the fine step.
//!
//! Plain code for the Earth station and the rover alike; no network, never the
//! simulator's truth.

use nalgebra::{Matrix3, Vector3};
use vap_dem::Dem;

/// How a fix is searched for and judged.
#[derive(Clone, Debug, PartialEq)]
pub struct RegisterParams {
    /// Side of the blocks the local map is averaged into, metres.
    pub sample_m: f64,
    /// A block is a sample when at least this fraction of its posts is known.
    pub min_block_known: f64,
    /// Half side of the square of translations searched, metres.
    pub search_m: f64,
    /// Step of the coarse translation grid, metres.
    pub coarse_step_m: f64,
    /// Step of the fine translation grid, metres.
    pub fine_step_m: f64,
    /// Heading offsets searched either side, degrees (0: translation only).
    pub yaw_search_deg: f64,
    /// Step of the heading offsets, degrees.
    pub yaw_step_deg: f64,
    /// Residuals beyond this weigh linearly, not quadratically (Huber), metres.
    pub huber_m: f64,
    /// The fewest samples for a fix.
    pub min_samples: usize,
    /// The smallest fraction of the samples that must fall on known orbital posts.
    pub min_overlap: f64,
    /// Another minimum this far from the best or farther is a rival, metres.
    pub ambiguity_radius_m: f64,
    /// A rival must cost at least this fraction more than the best.
    pub min_distinctness: f64,
    /// A fix whose position sigma (worst direction) is above this is refused, metres.
    pub max_sigma_m: f64,
    /// Correlation length of the orbital map's errors, metres.
    pub error_correlation_m: f64,
    /// Step of the finite differences of the cost's curvature, metres: wide enough that
    /// the orbital map's noise between its posts does not pass for relief.
    pub curvature_step_m: f64,
    /// The same for the heading, degrees.
    pub curvature_step_deg: f64,
}

impl Default for RegisterParams {
    fn default() -> Self {
        RegisterParams {
            sample_m: 0.25,
            min_block_known: 0.5,
            search_m: 2.0,
            coarse_step_m: 0.2,
            fine_step_m: 0.05,
            yaw_search_deg: 1.5,
            yaw_step_deg: 0.5,
            huber_m: 0.2,
            min_samples: 200,
            min_overlap: 0.8,
            ambiguity_radius_m: 0.8,
            min_distinctness: 0.25,
            max_sigma_m: 0.3,
            error_correlation_m: 1.5,
            curvature_step_m: 0.4,
            curvature_step_deg: 0.5,
        }
    }
}

impl RegisterParams {
    /// Checks the parameters, naming the first one out of range.
    pub fn validate(&self) -> Result<(), RegisterError> {
        let positive = [
            ("sample_m", self.sample_m),
            ("search_m", self.search_m),
            ("coarse_step_m", self.coarse_step_m),
            ("fine_step_m", self.fine_step_m),
            ("yaw_step_deg", self.yaw_step_deg),
            ("huber_m", self.huber_m),
            ("ambiguity_radius_m", self.ambiguity_radius_m),
            ("max_sigma_m", self.max_sigma_m),
            ("error_correlation_m", self.error_correlation_m),
            ("curvature_step_m", self.curvature_step_m),
            ("curvature_step_deg", self.curvature_step_deg),
        ];
        for (name, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(RegisterError::BadParameter { name, value, expected: "finite and > 0" });
            }
        }
        for (name, value) in [
            ("min_block_known", self.min_block_known),
            ("min_overlap", self.min_overlap),
            ("yaw_search_deg", self.yaw_search_deg / 90.0),
        ] {
            if !(0.0..=1.0).contains(&value) {
                return Err(RegisterError::BadParameter {
                    name,
                    value,
                    expected: "in [0, 1] (yaw_search_deg: [0, 90])",
                });
            }
        }
        if !(self.min_distinctness.is_finite() && self.min_distinctness >= 0.0) {
            return Err(RegisterError::BadParameter {
                name: "min_distinctness",
                value: self.min_distinctness,
                expected: "finite and >= 0",
            });
        }
        if self.fine_step_m > self.coarse_step_m {
            return Err(RegisterError::BadParameter {
                name: "fine_step_m",
                value: self.fine_step_m,
                expected: "at most coarse_step_m",
            });
        }
        Ok(())
    }
}

/// A fix: the transform that lays the local map on the orbital one.
#[derive(Clone, Debug, PartialEq)]
pub struct Registration {
    /// The translation `t`, metres: the rover is at its estimate plus this.
    pub offset_m: [f64; 2],
    /// The heading offset, radians: the rover's heading is its estimate's plus this.
    pub yaw_rad: f64,
    /// The local map's heights less the orbital map's (median), metres.
    pub vertical_m: f64,
    /// Robust RMS of the residuals at the fix, metres (`sqrt(2 C0)`).
    pub residual_m: f64,
    /// Samples used.
    pub samples: usize,
    /// The cost at the fix.
    pub cost: f64,
    /// The best rival's cost over the fix's, less one (infinite: no rival).
    pub distinctness: f64,
    /// Covariance of (x, y, yaw) of the fix.
    pub covariance: Matrix3<f64>,
    /// Position sigma along the worst direction, metres.
    pub sigma_m: f64,
}

/// Why no fix was made.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum RegisterError {
    /// A parameter out of range.
    #[error("registration parameter {name} = {value}: expected {expected}")]
    BadParameter {
        /// Which.
        name: &'static str,
        /// Its value.
        value: f64,
        /// What it should be.
        expected: &'static str,
    },
    /// The local map is not a grid the registration can sample.
    #[error("the local map's spacing {spacing_m} m does not divide the sample size {sample_m} m")]
    Spacing {
        /// The local map's spacing.
        spacing_m: f64,
        /// The sample size.
        sample_m: f64,
    },
    /// Too little of the local map is known, or too little of it falls on the orbital map.
    #[error("too few samples: {samples} of the local map ({on_map} on the orbital map), {needed} needed")]
    TooFewSamples {
        /// Samples of the local map.
        samples: usize,
        /// Of them on known orbital posts at the estimate.
        on_map: usize,
        /// Needed.
        needed: usize,
    },
    /// The best transform is on the search window's edge.
    #[error("the best match is at the edge of the {search_m:.1} m search ({offset_m:?}): the fix may lie beyond")]
    AtEdge {
        /// Half side of the search.
        search_m: f64,
        /// Where the best was.
        offset_m: [f64; 2],
    },
    /// Another, distant transform matches almost as well.
    #[error(
        "ambiguous: a match {distance_m:.2} m from the best costs only {distinctness:.2} more (at least {needed:.2} needed)"
    )]
    Ambiguous {
        /// How far the rival is from the best.
        distance_m: f64,
        /// Its cost over the best's, less one.
        distinctness: f64,
        /// The least accepted.
        needed: f64,
    },
    /// The cost's curvature is too weak to hold the fix.
    #[error("flat: the fix's sigma {sigma_m:.2} m is above {max_m:.2} m (ground with too little relief)")]
    Flat {
        /// The sigma along the worst direction.
        sigma_m: f64,
        /// The largest accepted.
        max_m: f64,
    },
}

/// One sample of the local map: its position relative to the rotation centre and its height.
#[derive(Clone, Copy, Debug)]
struct Sample {
    dx: f64,
    dy: f64,
    z: f64,
}

/// The local map averaged into blocks of about `sample_m`.
fn samples(local: &Dem, centre_m: [f64; 2], params: &RegisterParams) -> Result<Vec<Sample>, RegisterError> {
    let s = local.spacing();
    let k = (params.sample_m / s).round();
    if k < 1.0 || (k * s - params.sample_m).abs() > 0.01 * params.sample_m {
        return Err(RegisterError::Spacing { spacing_m: s, sample_m: params.sample_m });
    }
    let k = k as usize;
    let need = ((params.min_block_known * (k * k) as f64).ceil() as usize).max(1);
    let mut out = Vec::new();
    for br in 0..local.height() / k {
        for bc in 0..local.width() / k {
            let (mut n, mut sx, mut sy, mut sz) = (0usize, 0.0, 0.0, 0.0);
            for r in br * k..(br + 1) * k {
                for c in bc * k..(bc + 1) * k {
                    let z = local.get(c, r).unwrap_or(f32::NAN);
                    if z.is_finite() {
                        let (x, y) = local.post_xy(c, r);
                        (n, sx, sy, sz) = (n + 1, sx + x, sy + y, sz + f64::from(z));
                    }
                }
            }
            if n >= need {
                let nf = n as f64;
                out.push(Sample { dx: sx / nf - centre_m[0], dy: sy / nf - centre_m[1], z: sz / nf });
            }
        }
    }
    Ok(out)
}

/// The cost of one transform and its vertical offset, with the samples on the map.
struct Evaluator<'a> {
    samples: &'a [Sample],
    orbital: &'a Dem,
    centre_m: [f64; 2],
    huber_m: f64,
    needed: usize,
    /// The orbital map's bicubic heights (`Dem::sample_cubic`) rather than bilinear.
    cubic: bool,
}

impl Evaluator<'_> {
    /// (cost, vertical offset, samples used); None with too few on the map.
    fn cost(&self, t: [f64; 2], yaw: f64, scratch: &mut Vec<f64>) -> Option<(f64, f64, usize)> {
        let (c, s) = (yaw.cos(), yaw.sin());
        scratch.clear();
        for p in self.samples {
            let x = self.centre_m[0] + c * p.dx - s * p.dy + t[0];
            let y = self.centre_m[1] + s * p.dx + c * p.dy + t[1];
            let o = if self.cubic { self.orbital.sample_cubic(x, y) } else { self.orbital.sample(x, y) };
            if let Some(o) = o {
                scratch.push(p.z - o);
            }
        }
        let n = scratch.len();
        if n < self.needed {
            return None;
        }
        let mid = n / 2;
        let median = *scratch.select_nth_unstable_by(mid, f64::total_cmp).1;
        let d = self.huber_m;
        let sum: f64 = scratch
            .iter()
            .map(|r| {
                let e = (r - median).abs();
                if e <= d { 0.5 * e * e } else { d * (e - 0.5 * d) }
            })
            .sum();
        Some((sum / n as f64, median, n))
    }
}

/// Registers `local` (the rover's elevation map, site frame as the rover placed it)
/// against `orbital`, turning about `centre_m` (the rover's estimated position):
/// the module documentation says how, and when it refuses.
pub fn register(
    local: &Dem,
    orbital: &Dem,
    centre_m: [f64; 2],
    params: &RegisterParams,
) -> Result<Registration, RegisterError> {
    params.validate()?;
    let all = samples(local, centre_m, params)?;
    // Only the samples that stay on the orbital map over the whole search: a cost over a
    // set of samples that changes with the transform would favour the transforms that
    // push the worst samples off the map.
    let ny = (params.yaw_search_deg / params.yaw_step_deg).round() as i64;
    let yaw_max = (ny as f64 * params.yaw_step_deg).to_radians();
    let reach = params.search_m;
    let samples: Vec<Sample> = all
        .iter()
        .copied()
        .filter(|p| {
            let corners = [-reach, 0.0, reach];
            corners.iter().all(|&tx| {
                corners.iter().all(|&ty| {
                    [-yaw_max, 0.0, yaw_max].iter().all(|&yaw| {
                        let (c, s) = (yaw.cos(), yaw.sin());
                        let x = centre_m[0] + c * p.dx - s * p.dy + tx;
                        let y = centre_m[1] + s * p.dx + c * p.dy + ty;
                        orbital.sample(x, y).is_some()
                    })
                })
            })
        })
        .collect();
    let needed_on_map = ((params.min_overlap * samples.len() as f64).ceil() as usize).max(params.min_samples);
    let ev = Evaluator {
        samples: &samples,
        orbital,
        centre_m,
        huber_m: params.huber_m,
        needed: needed_on_map,
        cubic: false,
    };
    let mut scratch = Vec::with_capacity(samples.len());
    let too_few = |scratch: &mut Vec<f64>| {
        let on_map = {
            ev.cost([0.0, 0.0], 0.0, scratch);
            scratch.len()
        };
        RegisterError::TooFewSamples { samples: all.len(), on_map, needed: needed_on_map }
    };
    if samples.len() < params.min_samples {
        return Err(too_few(&mut scratch));
    }
    // The coarse grid: for each translation, the best heading.
    let n = (params.search_m / params.coarse_step_m).round() as i64;
    let step = params.coarse_step_m;
    let yaws: Vec<f64> = (-ny..=ny).map(|k| (k as f64 * params.yaw_step_deg).to_radians()).collect();
    let side = (2 * n + 1) as usize;
    let mut grid = vec![f64::INFINITY; side * side];
    let mut grid_yaw = vec![0.0; side * side];
    for j in -n..=n {
        for i in -n..=n {
            let t = [i as f64 * step, j as f64 * step];
            let idx = ((j + n) as usize) * side + (i + n) as usize;
            for &yaw in &yaws {
                if let Some((c, _, _)) = ev.cost(t, yaw, &mut scratch)
                    && c < grid[idx]
                {
                    grid[idx] = c;
                    grid_yaw[idx] = yaw;
                }
            }
        }
    }
    let best = (0..grid.len()).filter(|&k| grid[k].is_finite()).min_by(|&a, &b| grid[a].total_cmp(&grid[b]));
    let Some(best) = best else { return Err(too_few(&mut scratch)) };
    let (bi, bj) = ((best % side) as i64 - n, (best / side) as i64 - n);
    let coarse_t = [bi as f64 * step, bj as f64 * step];
    if bi.abs() == n || bj.abs() == n {
        return Err(RegisterError::AtEdge { search_m: params.search_m, offset_m: coarse_t });
    }
    // Rivals: local minima of the coarse grid (over the 8 neighbours) far from the best.
    let mut rival: Option<(f64, f64)> = None;
    for j in 0..side {
        for i in 0..side {
            let c = grid[j * side + i];
            if !c.is_finite() {
                continue;
            }
            let (ti, tj) = ((i as i64 - n) as f64 * step, (j as i64 - n) as f64 * step);
            let d = (ti - coarse_t[0]).hypot(tj - coarse_t[1]);
            if d < params.ambiguity_radius_m {
                continue;
            }
            let is_min = (-1i64..=1).all(|dj| {
                (-1i64..=1).all(|di| {
                    let (ii, jj) = (i as i64 + di, j as i64 + dj);
                    if (di, dj) == (0, 0) || ii < 0 || jj < 0 || ii >= side as i64 || jj >= side as i64 {
                        return true;
                    }
                    grid[jj as usize * side + ii as usize] >= c
                })
            });
            if is_min && rival.is_none_or(|(rc, _)| c < rc) {
                rival = Some((c, d));
            }
        }
    }
    let c0 = grid[best];
    let distinctness = rival.map_or(f64::INFINITY, |(rc, _)| rc / c0.max(1e-12) - 1.0);
    if let Some((_, d)) = rival
        && distinctness < params.min_distinctness
    {
        return Err(RegisterError::Ambiguous { distance_m: d, distinctness, needed: params.min_distinctness });
    }
    // The fine grid around the best, headings at a finer step too, on the orbital map's
    // bicubic surface: bilinear heights cut the corners of curved ground, which on a 1 m
    // map biased a noise-free fix by 0.1 m (`the_fine_search_is_not_biased_by_the_interpolation`).
    let ev = Evaluator { cubic: true, ..ev };
    let h = params.fine_step_m;
    let m = (step / h).round() as i64;
    let hy = (params.yaw_step_deg / 4.0).to_radians();
    let my = if ny == 0 { 0 } else { 4 };
    let mut fine_best = (f64::INFINITY, coarse_t, grid_yaw[best]);
    for j in -m..=m {
        for i in -m..=m {
            for k in -my..=my {
                let t = [coarse_t[0] + i as f64 * h, coarse_t[1] + j as f64 * h];
                let yaw = grid_yaw[best] + k as f64 * hy;
                if let Some((c, _, _)) = ev.cost(t, yaw, &mut scratch)
                    && c < fine_best.0
                {
                    fine_best = (c, t, yaw);
                }
            }
        }
    }
    let (_, t, yaw) = fine_best;
    // The Hessian over (x, y, yaw) by central differences.
    let (hc, hcy) = (params.curvature_step_m, params.curvature_step_deg.to_radians());
    let steps = [hc, hc, if ny == 0 { 0.0 } else { hcy }];
    let at = |d: [f64; 3], scratch: &mut Vec<f64>| {
        ev.cost([t[0] + d[0], t[1] + d[1]], yaw + d[2], scratch).map(|c| c.0).unwrap_or(f64::INFINITY)
    };
    let centre = at([0.0; 3], &mut scratch);
    let dims = if ny == 0 { 2 } else { 3 };
    let mut hess = Matrix3::zeros();
    let mut grad = Vector3::zeros();
    for a in 0..dims {
        let mut e = [0.0; 3];
        e[a] = steps[a];
        let (plus, minus) = (at(e, &mut scratch), at(e.map(|v| -v), &mut scratch));
        grad[a] = (plus - minus) / (2.0 * steps[a]);
        hess[(a, a)] = (plus - 2.0 * centre + minus) / (steps[a] * steps[a]);
        for b in a + 1..dims {
            let mut pp = [0.0; 3];
            pp[a] = steps[a];
            pp[b] = steps[b];
            let mut pm = pp;
            pm[b] = -steps[b];
            let mut mp = pp;
            mp[a] = -steps[a];
            let mm = [-pp[0], -pp[1], -pp[2]];
            let v = (at(pp, &mut scratch) - at(pm, &mut scratch) - at(mp, &mut scratch) + at(mm, &mut scratch))
                / (4.0 * steps[a] * steps[b]);
            hess[(a, b)] = v;
            hess[(b, a)] = v;
        }
    }
    if dims == 2 {
        hess[(2, 2)] = 1.0;
    }
    let flat = |sigma_m: f64| RegisterError::Flat { sigma_m, max_m: params.max_sigma_m };
    let Some(inv) = hess.try_inverse() else { return Err(flat(f64::INFINITY)) };
    // Newton's step to the quadratic's minimum, kept within one fine step.
    let newton = -(inv * grad);
    let fine = [h, h, hy];
    let mut d = [0.0; 3];
    for a in 0..dims {
        d[a] = if newton[a].is_finite() { newton[a].clamp(-fine[a], fine[a]) } else { 0.0 };
    }
    let (t, yaw) = ([t[0] + d[0], t[1] + d[1]], yaw + d[2]);
    let (cost, vertical_m, used) = ev.cost(t, yaw, &mut scratch).unwrap_or((centre, 0.0, 0));
    let area = used as f64 * params.sample_m * params.sample_m;
    let independent = (area / params.error_correlation_m.powi(2)).max(1.0);
    let variance = 2.0 * cost.min(centre);
    let mut covariance = inv * (variance / independent);
    if dims == 2 {
        covariance[(2, 2)] = 0.0;
    }
    covariance = 0.5 * (covariance + covariance.transpose());
    let (a, b, c) = (covariance[(0, 0)], covariance[(0, 1)], covariance[(1, 1)]);
    let lambda_max = 0.5 * (a + c) + (0.25 * (a - c).powi(2) + b * b).sqrt();
    let lambda_min = 0.5 * (a + c) - (0.25 * (a - c).powi(2) + b * b).sqrt();
    let sigma_m = if lambda_min > 0.0 && lambda_max.is_finite() { lambda_max.sqrt() } else { f64::INFINITY };
    // NaN fails both tests: a covariance that is not a number is no fix.
    let tight = sigma_m <= params.max_sigma_m;
    let yaw_known = dims == 2 || covariance[(2, 2)] > 0.0;
    if !tight || !yaw_known {
        return Err(flat(sigma_m));
    }
    Ok(Registration {
        offset_m: t,
        yaw_rad: yaw,
        vertical_m,
        residual_m: variance.sqrt(),
        samples: used,
        cost: cost.min(centre),
        distinctness,
        covariance,
        sigma_m,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rolling ground with bumps of a few metres: relief the orbital map resolves.
    fn ground(x: f64, y: f64) -> f64 {
        0.4 * (0.9 * x + 0.3).sin() * (0.7 * y - 0.2).cos()
            + 0.25 * (0.45 * x - 1.1 * y).sin()
            + 0.3 * (-((x - 3.0).powi(2) + (y + 2.0).powi(2)) / 4.0).exp()
            + 0.02 * x
    }

    /// A deterministic noise in [-1, 1] from a post's indices.
    fn noise(i: usize, j: usize) -> f64 {
        let mut h = (i as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ (j as u64).wrapping_mul(0xc2b2_ae3d_27d4_eb4f);
        h ^= h >> 29;
        h = h.wrapping_mul(0xbf58_476d_1ce4_e5b9);
        h ^= h >> 32;
        (h % 2001) as f64 / 1000.0 - 1.0
    }

    /// The orbital map: the ground at 1 m posts over 60 m, with `sigma` of noise.
    fn orbital(f: impl Fn(f64, f64) -> f64, sigma: f64) -> Dem {
        // Uniform noise of half-width 1.7 sigma has a standard deviation of sigma.
        Dem::from_fn(-30.0, -30.0, 1.0, 61, 61, |x, y| {
            let (i, j) = ((x + 30.0) as usize, (y + 30.0) as usize);
            (f(x, y) + sigma * 1.7 * noise(i, j)) as f32
        })
        .unwrap()
    }

    /// What the rover at true `(x, y, yaw)` sees (a wedge 1.5 to 9 m ahead, 70 degrees
    /// wide, at 5 cm), placed from an estimate off by `err` (dx, dy, dyaw), 1 m above the
    /// orbital datum.
    fn local(f: impl Fn(f64, f64) -> f64, truth: [f64; 3], err: [f64; 3]) -> (Dem, [f64; 2]) {
        let est = [truth[0] + err[0], truth[1] + err[1], truth[2] + err[2]];
        let (cell, half) = (0.05, 11.0);
        let side = (2.0 * half / cell) as usize + 1;
        let (x0, y0) = ((est[0] / cell).round() * cell - half, (est[1] / cell).round() * cell - half);
        let dem = Dem::from_fn(x0, y0, cell, side, side, |x, y| {
            // This post, in the rover's frame as the estimate has it, is truly at:
            let (dx, dy) = (x - est[0], y - est[1]);
            let (fwd, left) = (dx * est[2].cos() + dy * est[2].sin(), -dx * est[2].sin() + dy * est[2].cos());
            let r = fwd.hypot(left);
            if !(1.5..=9.0).contains(&r) || left.atan2(fwd).abs() > 35f64.to_radians() {
                return f32::NAN;
            }
            let (tx, ty) = (
                truth[0] + fwd * truth[2].cos() - left * truth[2].sin(),
                truth[1] + fwd * truth[2].sin() + left * truth[2].cos(),
            );
            (f(tx, ty) + 1.0) as f32
        })
        .unwrap();
        (dem, [est[0], est[1]])
    }

    #[test]
    fn the_fix_undoes_the_estimate_s_error_on_rolling_ground() {
        // 6 cm of noise on every orbital post (the Earth station's map is 5 cm off at
        // the median, docs/mapping.md).
        let orb = orbital(ground, 0.06);
        let p = RegisterParams::default();
        for (truth, err) in [
            ([0.0, 0.0, 0.3], [0.6, -0.4, 0.0]),
            ([5.0, -4.0, 2.0], [-1.1, 0.5, 0.01]),
            ([-6.0, 7.0, -1.2], [0.0, 0.0, -0.015]),
        ] {
            let (dem, c) = local(ground, truth, err);
            let fix = register(&dem, &orb, c, &p).unwrap();
            let (fx, fy) = (c[0] + fix.offset_m[0], c[1] + fix.offset_m[1]);
            let e = (fx - truth[0]).hypot(fy - truth[1]);
            // 50 m2 seen through a 1 m map whose bilinear surface cuts the bumps' tops
            // by a few centimetres: within 3 sigmas (the covariance is honest), and 0.3 m.
            assert!(e < 0.3 && e < 3.0 * fix.sigma_m, "error {e:.3} m of {fix:?} for {truth:?} off by {err:?}");
            let yaw_sigma = fix.covariance[(2, 2)].sqrt();
            assert!((fix.yaw_rad + err[2]).abs() < 3.0 * yaw_sigma, "{} vs {} ({yaw_sigma})", fix.yaw_rad, -err[2]);
            assert!((fix.vertical_m - 1.0).abs() < 0.05, "{}", fix.vertical_m);
            assert!(fix.sigma_m < p.max_sigma_m && fix.sigma_m > 0.0, "{fix:?}");
            assert!(fix.samples >= p.min_samples);
        }
    }

    #[test]
    fn flat_or_featureless_ground_is_refused_not_fixed() {
        let flat = |x: f64, _y: f64| 0.01 * x;
        let orb = orbital(flat, 0.1);
        let (dem, c) = local(flat, [0.0, 0.0, 0.0], [0.5, 0.5, 0.0]);
        let e = register(&dem, &orb, c, &RegisterParams::default()).unwrap_err();
        assert!(
            matches!(e, RegisterError::Flat { .. } | RegisterError::Ambiguous { .. } | RegisterError::AtEdge { .. }),
            "{e}"
        );
        // A straight ridge holds the map across it, not along it.
        let ridge = |x: f64, _y: f64| 0.5 * (0.8 * x).sin();
        let orb = orbital(ridge, 0.05);
        let (dem, c) = local(ridge, [0.0, 0.0, 0.0], [0.3, 0.8, 0.0]);
        let e = register(&dem, &orb, c, &RegisterParams::default()).unwrap_err();
        assert!(
            matches!(e, RegisterError::Flat { .. } | RegisterError::Ambiguous { .. } | RegisterError::AtEdge { .. }),
            "{e}"
        );
    }

    #[test]
    fn repeating_ground_is_ambiguous() {
        // Bumps every 4 m both ways (and every 2 m along the diagonals): a shift by a
        // period matches as well as none.
        let h = 0.5 * std::f64::consts::PI;
        let egg = |x: f64, y: f64| 0.4 * (h * x).sin() * (h * y).sin();
        let orb = orbital(egg, 0.0);
        let (dem, c) = local(egg, [0.3, 0.2, 0.0], [0.2, -0.1, 0.0]);
        let p = RegisterParams { search_m: 3.0, ..RegisterParams::default() };
        let r = register(&dem, &orb, c, &p);
        let Err(e) = r else { panic!("{r:?}") };
        assert!(matches!(e, RegisterError::Ambiguous { .. } | RegisterError::Flat { .. }), "{e}");
    }

    #[test]
    fn holes_and_bad_input_are_said() {
        let orb = orbital(ground, 0.1);
        // An orbital map with a hole under the whole view: too few samples on it.
        let mut holed = orb.clone();
        for r in 25..45 {
            for c in 25..45 {
                holed.set(c, r, f32::NAN);
            }
        }
        let (dem, c) = local(ground, [5.0, 5.0, 0.0], [0.2, 0.2, 0.0]);
        let e = register(&dem, &holed, c, &RegisterParams::default()).unwrap_err();
        assert!(matches!(e, RegisterError::TooFewSamples { .. }), "{e}");
        assert!(e.to_string().contains("too few samples"), "{e}");
        // Nothing seen.
        let empty = Dem::from_fn(0.0, 0.0, 0.05, 100, 100, |_, _| f32::NAN).unwrap();
        assert!(matches!(
            register(&empty, &orb, [0.0, 0.0], &RegisterParams::default()),
            Err(RegisterError::TooFewSamples { samples: 0, .. })
        ));
        // A true offset beyond the search is never taken for one inside it.
        let (dem, c) = local(ground, [0.0, 0.0, 0.3], [2.6, 0.0, 0.0]);
        let p = RegisterParams { search_m: 1.0, ..RegisterParams::default() };
        if let Ok(fix) = register(&dem, &orb, c, &p) {
            panic!("a fix inside a 1 m search for a 2.6 m error: {fix:?}");
        }
        let bad = RegisterParams { huber_m: 0.0, ..RegisterParams::default() };
        let e = register(&dem, &orb, c, &bad).unwrap_err();
        assert!(e.to_string().contains("huber_m"), "{e}");
        let odd = RegisterParams { sample_m: 0.27, ..RegisterParams::default() };
        assert!(matches!(register(&dem, &orb, c, &odd), Err(RegisterError::Spacing { .. })));
    }

    /// A simulated site (vap-terrain's relief, craters and rocks): the orbital map its
    /// heights at 1 m posts with 5 cm of noise, the rover's view its heights at 5 cm,
    /// placed from estimates off by up to 0.7 m and 1 degree. Every fix taken is within
    /// three of its sigmas of the truth, and within 0.3 m when its sigma is under 0.1 m.
    #[test]
    fn fixes_on_a_generated_site_are_right_or_refused() {
        let site = vap_terrain::Site::new(vap_terrain::SiteConfig::for_run(7, Some(0.05))).unwrap();
        let truth = vap_terrain::export::truth_dem_region(&site, -40.0, -40.0, 1.0, 81, 81).unwrap();
        let mut orb = truth.clone();
        for (k, z) in orb.heights_mut().iter_mut().enumerate() {
            *z += (0.05 * 1.7 * noise(k % 81, k / 81)) as f32;
        }
        let f = |x: f64, y: f64| site.height(x, y);
        let p = RegisterParams::default();
        let (mut taken, mut refused) = (0, 0);
        for k in 0..10 {
            let a = k as f64 * 0.7;
            let t = [15.0 * a.cos(), 15.0 * a.sin(), a + 1.0];
            let err = [0.7 * (1.3 * a).sin(), -0.6 * (0.9 * a).cos(), 1f64.to_radians() * (2.1 * a).sin()];
            let (dem, c) = local(f, t, err);
            match register(&dem, &orb, c, &p) {
                Ok(fix) => {
                    taken += 1;
                    let e = (c[0] + fix.offset_m[0] - t[0]).hypot(c[1] + fix.offset_m[1] - t[1]);
                    assert!(e < 3.0 * fix.sigma_m, "stop {k}: error {e:.3} m, {fix:?}");
                    assert!(fix.sigma_m >= 0.1 || e < 0.3, "stop {k}: error {e:.3} m, {fix:?}");
                    eprintln!("stop {k}: error {e:.3} m, sigma {:.3} m", fix.sigma_m);
                }
                Err(e) => {
                    eprintln!("stop {k}: refused: {e}");
                    refused += 1;
                }
            }
        }
        assert!(taken >= 5, "{taken} fixes taken, {refused} refused");
    }

    /// Noise-free curved ground, a 1 m orbital map of it and a local map placed from an
    /// estimate off by a known error: the fix undoes the error to within 0.05 m whatever
    /// the error. With bilinear heights on the fine grid it was off by 0.14 m (a constant
    /// 0.1 m along the ground's weakly curved direction, with a sigma of 0.03 m).
    #[test]
    fn the_fine_search_is_not_biased_by_the_interpolation() {
        let f = |x: f64, y: f64| 0.5 * (x / 3.0).sin() * (y / 2.5).cos() + 0.3 * ((x + y) / 1.7).sin();
        let orbital: Vec<f32> =
            (0..61 * 61).map(|k| f((k % 61) as f64 - 30.0, (k / 61) as f64 - 30.0) as f32).collect();
        let orbital = Dem::from_heights(-30.0, -30.0, 1.0, 61, 61, orbital).unwrap();
        for err in [[0.4, -0.3], [0.0, 0.0], [-0.3, 0.5]] {
            let estimate = [2.0 + err[0], 1.0 + err[1]];
            let (ox, oy) = (estimate[0] - 4.0, estimate[1] - 4.0);
            let local: Vec<f32> = (0..161 * 161)
                .map(|k| f(ox + 0.05 * (k % 161) as f64 - err[0], oy + 0.05 * (k / 161) as f64 - err[1]) as f32)
                .collect();
            let local = Dem::from_heights(ox, oy, 0.05, 161, 161, local).unwrap();
            let fix = register(&local, &orbital, estimate, &RegisterParams::default()).unwrap();
            let miss = (fix.offset_m[0] + err[0]).hypot(fix.offset_m[1] + err[1]);
            assert!(miss < 0.05, "error {err:?}: offset {:?}, {miss:.3} m off", fix.offset_m);
        }
    }
}
