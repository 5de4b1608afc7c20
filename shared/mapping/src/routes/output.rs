//! The network as files: GeoJSON and a picture on the hillshade.
//!
//! **GeoJSON** ([`write_geojson`]): one `FeatureCollection` in the local **site frame**
//! (x east, y north, metres from the site origin; not longitude and latitude: the
//! collection says so in its `vap_frame` member). Features:
//! - each route, best first: a `LineString` with properties `kind: "route"`, `id`,
//!   `rank` (0 the best), `length_m`, `cost`, `max_pitch_deg`, `max_roll_deg`,
//!   `max_step_m`, `limits_met`;
//! - each branch point: a `Point` with `kind: "branch_point"`, `id` and `routes` (the
//!   ids of the routes that meet there);
//! - the start and the goal: `Point`s with `kind: "start"` and `kind: "goal"`.
//!
//! Coordinates are the network's centimetres written as metres.
//!
//! **Picture** ([`draw_routes_png`]): the DEM's hillshade
//! ([`crate::site_map::hillshade_rgb`], north up, one pixel per post, or a block of
//! k x k pixels per post on a map smaller than [`MIN_PICTURE_PX`]), the alternatives
//! in white, the best route in magenta over them, branch points as yellow squares, the
//! start as a green and the goal as a red square.

use std::path::Path;

use geojson::{Feature, FeatureCollection, Geometry, JsonObject, JsonValue};
use vap_dem::Dem;
use vap_protocol::route::point_m;

use super::{PlannedNetwork, RouteError};

/// A picture smaller than this (pixels, its larger side) is enlarged by a whole factor.
pub const MIN_PICTURE_PX: usize = 600;

/// The frame the GeoJSON coordinates are in.
pub const GEOJSON_FRAME: &str = "VAP local site frame: x east, y north, metres from the site origin";

fn feature(geometry: Geometry, props: JsonObject) -> Feature {
    Feature { geometry: Some(geometry), properties: Some(props), ..Feature::default() }
}

/// The network as a GeoJSON `FeatureCollection` (see the module documentation).
pub fn to_geojson(planned: &PlannedNetwork) -> FeatureCollection {
    legs_to_geojson(std::slice::from_ref(planned))
}

/// The networks of successive legs (leg `i` from goal `i - 1` to goal `i`) as one
/// `FeatureCollection`: each leg's features as [`to_geojson`] makes them, each with a
/// `leg` property (0 the first).
pub fn legs_to_geojson(legs: &[PlannedNetwork]) -> FeatureCollection {
    let mut features = Vec::new();
    for (leg, planned) in legs.iter().enumerate() {
        for mut f in leg_features(planned) {
            if let Some(p) = f.properties.as_mut() {
                p.insert("leg".into(), leg.into());
            }
            features.push(f);
        }
    }
    let mut fc = FeatureCollection::new(features);
    let mut members = JsonObject::new();
    members.insert("vap_frame".into(), GEOJSON_FRAME.into());
    fc.foreign_members = Some(members);
    fc
}

fn leg_features(planned: &PlannedNetwork) -> Vec<Feature> {
    let mut features = Vec::new();
    for (rank, (r, rep)) in planned.network.routes.iter().zip(&planned.routes).enumerate() {
        let mut p = JsonObject::new();
        p.insert("kind".into(), "route".into());
        p.insert("id".into(), r.id.clone().into());
        p.insert("rank".into(), rank.into());
        p.insert("length_m".into(), rep.length_m.into());
        p.insert("cost".into(), rep.cost.into());
        p.insert("max_pitch_deg".into(), rep.max_pitch_deg.into());
        p.insert("max_roll_deg".into(), rep.max_roll_deg.into());
        p.insert("max_step_m".into(), rep.max_step_m.into());
        p.insert("limits_met".into(), rep.limits_met.into());
        features.push(feature(Geometry::new_line_string(r.points_cm.iter().map(|&q| point_m(q))), p));
    }
    for b in &planned.network.branch_points {
        let mut p = JsonObject::new();
        p.insert("kind".into(), "branch_point".into());
        p.insert("id".into(), b.id.clone().into());
        p.insert("routes".into(), JsonValue::from(b.routes.clone()));
        features.push(feature(Geometry::new_point(point_m(b.at_cm)), p));
    }
    if let Some(r0) = planned.network.routes.first() {
        for (kind, at) in [("start", r0.points_cm[0]), ("goal", r0.points_cm[r0.points_cm.len() - 1])] {
            let mut p = JsonObject::new();
            p.insert("kind".into(), kind.into());
            features.push(feature(Geometry::new_point(point_m(at)), p));
        }
    }
    features
}

/// Writes the network as GeoJSON (see the module documentation).
pub fn write_geojson(planned: &PlannedNetwork, path: &Path) -> Result<(), RouteError> {
    write_legs_geojson(std::slice::from_ref(planned), path)
}

/// Writes the legs' networks as one GeoJSON file ([`legs_to_geojson`]).
pub fn write_legs_geojson(legs: &[PlannedNetwork], path: &Path) -> Result<(), RouteError> {
    let text = legs_to_geojson(legs).to_string();
    std::fs::write(path, text)
        .map_err(|e| RouteError::Write { path: path.display().to_string(), reason: e.to_string() })
}

/// Draws the network on the DEM's hillshade and writes it as PNG (see the module
/// documentation).
pub fn draw_routes_png(dem: &Dem, planned: &PlannedNetwork, path: &Path) -> Result<(), RouteError> {
    draw_legs_png(dem, std::slice::from_ref(planned), path)
}

/// Draws the legs' networks on one picture, each as [`draw_routes_png`] draws one.
pub fn draw_legs_png(dem: &Dem, legs: &[PlannedNetwork], path: &Path) -> Result<(), RouteError> {
    let (w0, h0, shade) = crate::site_map::hillshade_rgb(dem);
    // A small map is enlarged (each post a k x k block) so the routes can be seen.
    let k = (MIN_PICTURE_PX / w0.max(h0).max(1)).max(1);
    let (w, h) = (w0 * k, h0 * k);
    let mut rgb = vec![0u8; w * h * 3];
    for y in 0..h {
        for x in 0..w {
            let (i, o) = (((y / k) * w0 + x / k) * 3, (y * w + x) * 3);
            rgb[o..o + 3].copy_from_slice(&shade[i..i + 3]);
        }
    }
    let s = dem.spacing() / k as f64;
    let (ox, oy) = dem.origin();
    // Pixel (column, row from the top) of a site point (post centres at block centres).
    let half = 0.5 * (k as f64 - 1.0);
    let px = |p: [f64; 2]| ((p[0] - ox) / s + half, (h as f64 - 1.0 - half) - (p[1] - oy) / s);
    let dot = |rgb: &mut [u8], (x, y): (f64, f64), radius: i64, colour: [u8; 3]| {
        let (cx, cy) = (x.round() as i64, y.round() as i64);
        for dy in -radius..=radius {
            for dx in -radius..=radius {
                let (u, v) = (cx + dx, cy + dy);
                if u >= 0 && v >= 0 && (u as usize) < w && (v as usize) < h {
                    let k = (v as usize * w + u as usize) * 3;
                    rgb[k..k + 3].copy_from_slice(&colour);
                }
            }
        }
    };
    let line = |rgb: &mut [u8], a: (f64, f64), b: (f64, f64), radius: i64, colour: [u8; 3]| {
        let n = ((b.0 - a.0).abs().max((b.1 - a.1).abs()) * 2.0).ceil().max(1.0) as usize;
        for k in 0..=n {
            let f = k as f64 / n as f64;
            dot(rgb, (a.0 + f * (b.0 - a.0), a.1 + f * (b.1 - a.1)), radius, colour);
        }
    };
    let big = if w.max(h) >= 600 { 1 } else { 0 };
    for planned in legs {
        for (i, r) in planned.network.routes.iter().enumerate().rev() {
            let (radius, colour) = if i == 0 { (big + 1, [230, 40, 230]) } else { (big, [245, 245, 245]) };
            for seg in r.points_cm.windows(2) {
                line(&mut rgb, px(point_m(seg[0])), px(point_m(seg[1])), radius, colour);
            }
        }
    }
    for planned in legs {
        for b in &planned.network.branch_points {
            dot(&mut rgb, px(point_m(b.at_cm)), 2 + big, [250, 220, 30]);
        }
        if let Some(r0) = planned.network.routes.first() {
            dot(&mut rgb, px(point_m(r0.points_cm[0])), 3 + big, [40, 220, 60]);
            dot(&mut rgb, px(point_m(r0.points_cm[r0.points_cm.len() - 1])), 3 + big, [230, 30, 30]);
        }
    }
    vap_vision::io::write_rgb_png(path, w, h, &rgb)
        .map_err(|e| RouteError::Write { path: path.display().to_string(), reason: e.to_string() })
}
