//! A polyline measured on any DEM with the rover's footprint: what the rover would meet
//! along it. The planner reports its routes with it on the planning DEM; the launcher
//! calls it on the simulator's truth.
//!
//! Along each segment, samples every quarter of the footprint radius (on *that* DEM:
//! [`TraversabilityParams::footprint_radius_m`] of its spacing), each standing for an
//! equal share of the segment's length. At a sample: the footprint centred on the
//! nearest post ([`FootprintShape::measure`], the layers' own footprint), its plane's
//! pitch along the segment's heading and roll across it, its step, roughness and bump
//! (highest post above the plane). A sample whose footprint is unknown counts as
//! unknown length. Limits: `max_pitch_deg`, `max_roll_deg` of the [`RouteParams`] and
//! the rover's clearance for the step.

use serde::Serialize;
use vap_dem::{Dem, roll_pitch_from_gradient};

use super::{RouteError, RouteParams};
use crate::layers::{FootprintFit, FootprintShape, TraversabilityParams};

/// What a polyline meets on a DEM.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RouteAssessment {
    /// Length of the polyline, metres.
    pub length_m: f64,
    /// Samples taken.
    pub samples: usize,
    /// Largest distance between samples, metres.
    pub sample_step_m: f64,
    /// Footprint radius on this DEM, metres.
    pub footprint_radius_m: f64,
    /// Largest |pitch| along the heading, degrees.
    pub max_pitch_deg: f64,
    /// Largest |roll| across the heading, degrees.
    pub max_roll_deg: f64,
    /// Largest step under the footprint, metres.
    pub max_step_m: f64,
    /// Largest footprint roughness, metres.
    pub max_roughness_m: f64,
    /// Largest height of a post above its footprint's plane, metres.
    pub max_bump_m: f64,
    /// Where the largest pitch, roll and step are, metres.
    pub worst_pitch_at_m: [f64; 2],
    /// Where the largest roll is.
    pub worst_roll_at_m: [f64; 2],
    /// Where the largest step is.
    pub worst_step_at_m: [f64; 2],
    /// Length whose pitch or roll is above its limit, metres.
    pub over_tilt_m: f64,
    /// Length whose step is above the clearance, metres.
    pub over_step_m: f64,
    /// Length whose footprint is unknown, metres.
    pub unknown_m: f64,
    /// Share of the length above the tilt limit.
    pub over_tilt_fraction: f64,
    /// Share of the length above the step limit.
    pub over_step_fraction: f64,
    /// Share of the length above any limit or unknown.
    pub over_any_fraction: f64,
    /// No limit broken, nothing unknown.
    pub limits_met: bool,
}

/// Measures the polyline `points_m` (site frame, metres) on `dem` for `rover`, against
/// the pitch and roll limits of `limits` and the rover's clearance.
///
/// Errors: fewer than two points, a point not finite, bad rover parameters.
pub fn assess_route(
    dem: &Dem,
    points_m: &[[f64; 2]],
    rover: &TraversabilityParams,
    limits: &RouteParams,
) -> Result<RouteAssessment, RouteError> {
    rover.validate()?;
    if points_m.len() < 2 {
        return Err(RouteError::BadRoute(format!("{} point(s), at least 2 needed", points_m.len())));
    }
    if let Some((k, p)) = points_m.iter().enumerate().find(|(_, p)| !(p[0].is_finite() && p[1].is_finite())) {
        return Err(RouteError::BadRoute(format!("point {k} {p:?} is not finite")));
    }
    let shape = FootprintShape::new(rover, dem.spacing());
    let step_m = shape.radius_m() / 4.0;
    let mut a = RouteAssessment { footprint_radius_m: shape.radius_m(), ..RouteAssessment::default() };
    let (w, h) = (dem.width() as i64, dem.height() as i64);
    let mut last: Option<(usize, Option<FootprintFit>)> = None;
    let mut over_any_m = 0.0;
    for seg in points_m.windows(2) {
        let (p, q) = (seg[0], seg[1]);
        let l = (q[0] - p[0]).hypot(q[1] - p[1]);
        if l == 0.0 {
            continue;
        }
        a.length_m += l;
        let yaw = (q[1] - p[1]).atan2(q[0] - p[0]);
        let n = (l / step_m).ceil().max(1.0) as usize;
        let part = l / n as f64;
        a.sample_step_m = a.sample_step_m.max(part);
        for k in 0..n {
            let f = (k as f64 + 0.5) / n as f64;
            let at = [p[0] + f * (q[0] - p[0]), p[1] + f * (q[1] - p[1])];
            a.samples += 1;
            let (gc, gr) = dem.grid_coords(at[0], at[1]);
            let (c, r) = (gc.round() as i64, gr.round() as i64);
            let fit = if c < 0 || r < 0 || c >= w || r >= h {
                None
            } else {
                let i = (r * w + c) as usize;
                match last {
                    Some((j, fit)) if j == i => fit,
                    _ => {
                        let fit = shape.measure(dem, c as usize, r as usize);
                        last = Some((i, fit));
                        fit
                    }
                }
            };
            let Some(fit) = fit else {
                a.unknown_m += part;
                continue;
            };
            let (roll, pitch) = roll_pitch_from_gradient(fit.gradient[0], fit.gradient[1], yaw);
            let (roll, pitch) = (roll.to_degrees().abs(), pitch.to_degrees().abs());
            if pitch > a.max_pitch_deg {
                a.max_pitch_deg = pitch;
                a.worst_pitch_at_m = at;
            }
            if roll > a.max_roll_deg {
                a.max_roll_deg = roll;
                a.worst_roll_at_m = at;
            }
            if fit.step_m > a.max_step_m {
                a.max_step_m = fit.step_m;
                a.worst_step_at_m = at;
            }
            a.max_roughness_m = a.max_roughness_m.max(fit.roughness_m);
            a.max_bump_m = a.max_bump_m.max(fit.bump_m);
            let over_tilt = pitch > limits.max_pitch_deg || roll > limits.max_roll_deg;
            let over_step = fit.step_m > rover.clearance_m;
            if over_tilt {
                a.over_tilt_m += part;
            }
            if over_step {
                a.over_step_m += part;
            }
            if over_tilt || over_step {
                over_any_m += part;
            }
        }
    }
    if a.length_m == 0.0 {
        return Err(RouteError::BadRoute("every point is the same: the polyline has no length".into()));
    }
    let any_m = over_any_m + a.unknown_m;
    a.over_tilt_fraction = a.over_tilt_m / a.length_m;
    a.over_step_fraction = a.over_step_m / a.length_m;
    a.over_any_fraction = any_m / a.length_m;
    a.limits_met = any_m == 0.0;
    Ok(a)
}
