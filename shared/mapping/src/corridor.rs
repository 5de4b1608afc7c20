//! The orbital map of the route corridor, for the rover to localise against:
//! made by the Earth station from its DEM and the routes it plans, read on board
//! (`vap_protocol::corridor::CorridorMap` is the form that travels).
//!
//! - **Cut**: the DEM's posts within `half_width_m` of any route (the bounding box of
//!   the routes and that margin); the others become unknown.
//! - **Quantised**: heights to `quantum_m` above the lowest known height (the
//!   Earth station's map is a few centimetres off at the median, docs/mapping.md:
//!   2 cm loses nothing the rover can use).
//! - **Coded**: row-major; an unknown post is the single byte 0, a known one the
//!   varint of the difference `d` of its code with the code of the post before it in
//!   the row (the first of a row, and the first after an unknown post, against 0),
//!   zigzagged away from 0 (`d >= 0` is `2 d + 1`, `d < 0` is `-2 d`).
//! - **Deflated** with `flate2` (zlib, best compression).
//!
//! Reading checks everything: the inflated size is bounded by what the posts can
//! take, every post must be there and nothing else.

use std::io::{Read as _, Write as _};

use flate2::Compression;
use flate2::read::ZlibDecoder;
use flate2::write::ZlibEncoder;
use vap_dem::Dem;
use vap_protocol::corridor::CorridorMap;

/// Default half width of the corridor around the routes, metres: the rover's local
/// map reaches about 10 m ahead and to the sides.
pub const DEFAULT_HALF_WIDTH_M: f64 = 12.0;
/// Default height quantum, metres.
pub const DEFAULT_QUANTUM_M: f64 = 0.02;

/// Why a corridor map could not be made or read.
#[derive(Debug, thiserror::Error)]
pub enum CorridorError {
    /// A parameter out of range.
    #[error("corridor parameter {name} = {value}: expected {expected}")]
    BadParameter {
        /// Which.
        name: &'static str,
        /// Its value.
        value: f64,
        /// What it should be.
        expected: &'static str,
    },
    /// No route, or no known post of the DEM near them.
    #[error("the corridor is empty: {0}")]
    Empty(String),
    /// The map's bounds are wrong.
    #[error("{0}")]
    Bounds(String),
    /// The data does not inflate, or its codes do not fill the posts exactly.
    #[error("the corridor map's data is corrupt: {0}")]
    Corrupt(String),
    /// The grid could not be made.
    #[error(transparent)]
    Dem(#[from] vap_dem::DemError),
}

/// The code of an unknown post.
const UNKNOWN: u64 = 0;

/// A signed difference as an unsigned varint value: 0 is kept for unknown posts, so
/// `d >= 0` is `2 d + 1` and `d < 0` is `-2 d`.
fn zigzag(d: i64) -> u64 {
    if d >= 0 { 2 * d as u64 + 1 } else { 2 * d.unsigned_abs() }
}

fn unzigzag(v: u64) -> i64 {
    if v % 2 == 1 { ((v - 1) / 2) as i64 } else { -((v / 2) as i64) }
}

fn put_varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8 & 0x7f) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

/// Distance from `p` to the segment `a`-`b`, metres.
fn segment_distance(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let l2 = dx * dx + dy * dy;
    let t = if l2 > 0.0 { (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / l2).clamp(0.0, 1.0) } else { 0.0 };
    (p[0] - a[0] - t * dx).hypot(p[1] - a[1] - t * dy)
}

/// The corridor of `routes` (site frame polylines, metres) on `dem`: its posts within
/// `half_width_m` of a route, heights quantised to `quantum_m`, coded and deflated.
pub fn corridor_map(
    dem: &Dem,
    routes: &[Vec<[f64; 2]>],
    half_width_m: f64,
    quantum_m: f64,
) -> Result<CorridorMap, CorridorError> {
    for (name, value) in [("half_width_m", half_width_m), ("quantum_m", quantum_m)] {
        if !(value.is_finite() && value > 0.0) {
            return Err(CorridorError::BadParameter { name, value, expected: "finite and > 0" });
        }
    }
    if quantum_m < 0.001 {
        return Err(CorridorError::BadParameter { name: "quantum_m", value: quantum_m, expected: ">= 0.001" });
    }
    let points: Vec<[f64; 2]> = routes.iter().flatten().copied().collect();
    if points.is_empty() || !points.iter().all(|p| p[0].is_finite() && p[1].is_finite()) {
        return Err(CorridorError::Empty("no route, or a route point that is not finite".into()));
    }
    let s = dem.spacing();
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for p in &points {
        (x0, y0, x1, y1) = (x0.min(p[0]), y0.min(p[1]), x1.max(p[0]), y1.max(p[1]));
    }
    // The DEM's posts in the box, as whole columns and rows of the DEM.
    let (c0, r0) = dem.grid_coords(x0 - half_width_m, y0 - half_width_m);
    let (c1, r1) = dem.grid_coords(x1 + half_width_m, y1 + half_width_m);
    let clamp = |v: f64, n: usize| v.clamp(0.0, n.saturating_sub(1) as f64);
    let (c0, c1) = (clamp(c0.ceil(), dem.width()) as usize, clamp(c1.floor(), dem.width()) as usize);
    let (r0, r1) = (clamp(r0.ceil(), dem.height()) as usize, clamp(r1.floor(), dem.height()) as usize);
    if c1 < c0 || r1 < r0 {
        return Err(CorridorError::Empty("the routes are off the map".into()));
    }
    let (w, h) = (c1 - c0 + 1, r1 - r0 + 1);
    let segments: Vec<([f64; 2], [f64; 2])> = routes
        .iter()
        .flat_map(|r| if r.len() == 1 { vec![(r[0], r[0])] } else { r.windows(2).map(|w| (w[0], w[1])).collect() })
        .collect();
    let mut heights = vec![f32::NAN; w * h];
    for r in 0..h {
        for c in 0..w {
            let z = dem.get(c0 + c, r0 + r).unwrap_or(f32::NAN);
            if !z.is_finite() {
                continue;
            }
            let p = {
                let (x, y) = dem.post_xy(c0 + c, r0 + r);
                [x, y]
            };
            if segments.iter().any(|(a, b)| segment_distance(p, *a, *b) <= half_width_m) {
                heights[r * w + c] = z;
            }
        }
    }
    let lowest = heights.iter().copied().filter(|z| z.is_finite()).fold(f32::INFINITY, f32::min);
    if !lowest.is_finite() {
        return Err(CorridorError::Empty("no known post of the map near the routes".into()));
    }
    let quantum_mm = (quantum_m * 1000.0).round().max(1.0);
    let base_mm = (f64::from(lowest) * 1000.0).floor();
    let mut coded = Vec::with_capacity(w * h);
    for r in 0..h {
        let mut prev: Option<i64> = None;
        for c in 0..w {
            let z = heights[r * w + c];
            if !z.is_finite() {
                coded.push(UNKNOWN as u8);
                prev = None;
                continue;
            }
            let code = ((f64::from(z) * 1000.0 - base_mm) / quantum_mm).round() as i64;
            put_varint(&mut coded, zigzag(code - prev.unwrap_or(0)));
            prev = Some(code);
        }
    }
    let mut enc = ZlibEncoder::new(Vec::new(), Compression::best());
    enc.write_all(&coded).map_err(|e| CorridorError::Corrupt(e.to_string()))?;
    let data = enc.finish().map_err(|e| CorridorError::Corrupt(e.to_string()))?;
    let (ox, oy) = dem.post_xy(c0, r0);
    let map = CorridorMap {
        origin_cm: [(ox * 100.0).round() as i32, (oy * 100.0).round() as i32],
        spacing_cm: (s * 100.0).round() as u32,
        width: w as u32,
        height: h as u32,
        quantum_mm: quantum_mm as u32,
        base_mm: base_mm as i32,
        data,
    };
    map.validate().map_err(CorridorError::Bounds)?;
    Ok(map)
}

/// The DEM of a corridor map (unknown posts NaN); every byte is checked.
pub fn read_corridor(map: &CorridorMap) -> Result<Dem, CorridorError> {
    map.validate().map_err(CorridorError::Bounds)?;
    let (w, h) = (map.width as usize, map.height as usize);
    // A post takes at most 10 bytes (a u64 varint): never inflate more than that.
    let cap = (w * h * 10) as u64;
    let mut coded = Vec::new();
    ZlibDecoder::new(&map.data[..])
        .take(cap + 1)
        .read_to_end(&mut coded)
        .map_err(|e| CorridorError::Corrupt(format!("it does not inflate: {e}")))?;
    if coded.len() as u64 > cap {
        return Err(CorridorError::Corrupt(format!("it inflates beyond the {cap} bytes {w} x {h} posts can take")));
    }
    let mut heights = Vec::with_capacity(w * h);
    let mut at = 0usize;
    for _ in 0..h {
        let mut prev: Option<i64> = None;
        for _ in 0..w {
            let mut v: u64 = 0;
            let mut shift = 0;
            loop {
                let Some(&b) = coded.get(at) else {
                    return Err(CorridorError::Corrupt(format!(
                        "it ends after {} of the {} posts",
                        heights.len(),
                        w * h
                    )));
                };
                at += 1;
                if shift >= 63 && b > 1 {
                    return Err(CorridorError::Corrupt(format!("a varint overflows at byte {at}")));
                }
                v |= u64::from(b & 0x7f) << shift;
                if b & 0x80 == 0 {
                    break;
                }
                shift += 7;
            }
            if v == UNKNOWN {
                heights.push(f32::NAN);
                prev = None;
                continue;
            }
            let code = prev
                .unwrap_or(0)
                .checked_add(unzigzag(v))
                .ok_or_else(|| CorridorError::Corrupt(format!("a height code overflows at byte {at}")))?;
            prev = Some(code);
            let z_mm = f64::from(map.base_mm) + code as f64 * f64::from(map.quantum_mm);
            heights.push((z_mm / 1000.0) as f32);
        }
    }
    if at != coded.len() {
        return Err(CorridorError::Corrupt(format!("{} bytes left after the last post", coded.len() - at)));
    }
    let s = f64::from(map.spacing_cm) / 100.0;
    let (ox, oy) = (f64::from(map.origin_cm[0]) / 100.0, f64::from(map.origin_cm[1]) / 100.0);
    Ok(Dem::from_heights(ox, oy, s, w, h, heights)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dem() -> Dem {
        Dem::from_fn(-50.0, -50.0, 1.0, 101, 101, |x, y| {
            if (x - 10.0).abs() < 2.0 && (y + 3.0).abs() < 2.0 {
                return f32::NAN; // a hole in the map
            }
            (0.5 * (0.2 * x).sin() + 0.3 * (0.15 * y).cos() + 0.01 * x - 2.0) as f32
        })
        .unwrap()
    }

    #[test]
    fn the_corridor_keeps_the_posts_near_the_routes_within_the_quantum() {
        let d = dem();
        let routes = vec![vec![[-30.0, 0.0], [0.0, 0.0], [30.0, 10.0]], vec![[0.0, 0.0], [0.0, -20.0]]];
        let map = corridor_map(&d, &routes, 5.0, 0.02).unwrap();
        let back = read_corridor(&map).unwrap();
        assert_eq!((back.spacing(), back.origin()), (1.0, (-35.0, -25.0)));
        assert_eq!((back.width(), back.height()), (71, 41));
        let (mut near, mut far) = (0, 0);
        for r in 0..back.height() {
            for c in 0..back.width() {
                let (x, y) = back.post_xy(c, r);
                let z = back.get(c, r).unwrap();
                let truth = d
                    .get((x + 50.0).round() as usize, (y + 50.0).round() as usize)
                    .filter(|z| z.is_finite())
                    .map(f64::from);
                let on_route =
                    routes.iter().any(|rt| rt.windows(2).any(|w| segment_distance([x, y], w[0], w[1]) <= 5.0));
                match (on_route, truth) {
                    (true, Some(t)) => {
                        near += 1;
                        assert!((f64::from(z) - t).abs() <= 0.0101, "({x}, {y}): {z} vs {t}");
                    }
                    _ => {
                        far += 1;
                        assert!(z.is_nan(), "({x}, {y}) is off the corridor or unknown: {z}");
                    }
                }
            }
        }
        assert!(near > 500 && far > 500, "{near} {far}");
        // Deflated: far below a 16-bit grid of the box.
        assert!(map.data.len() < near, "{} bytes for {near} posts", map.data.len());
    }

    #[test]
    fn corrupt_or_absurd_maps_are_refused_with_the_reason() {
        let d = dem();
        let routes = vec![vec![[-10.0, 0.0], [10.0, 0.0]]];
        let map = corridor_map(&d, &routes, 3.0, 0.02).unwrap();
        let e = read_corridor(&CorridorMap { data: vec![1, 2, 3], ..map.clone() }).unwrap_err();
        assert!(e.to_string().contains("does not inflate"), "{e}");
        let e = read_corridor(&CorridorMap { height: map.height + 1, ..map.clone() }).unwrap_err();
        assert!(e.to_string().contains("ends after"), "{e}");
        let e = read_corridor(&CorridorMap { height: map.height - 1, ..map.clone() }).unwrap_err();
        assert!(e.to_string().contains("left after the last post"), "{e}");
        // A bomb: a megabyte of zeros deflates to a kilobyte, more than 2 x 2 posts can hold.
        let mut enc = ZlibEncoder::new(Vec::new(), Compression::best());
        enc.write_all(&vec![0u8; 1 << 20]).unwrap();
        let bomb = CorridorMap { width: 2, height: 2, data: enc.finish().unwrap(), ..map.clone() };
        assert!(read_corridor(&bomb).unwrap_err().to_string().contains("inflates beyond"));
        assert!(matches!(corridor_map(&d, &[], 3.0, 0.02), Err(CorridorError::Empty(_))));
        assert!(matches!(corridor_map(&d, &[vec![[500.0, 500.0]]], 3.0, 0.02), Err(CorridorError::Empty(_))));
        assert!(matches!(corridor_map(&d, &routes, 0.0, 0.02), Err(CorridorError::BadParameter { .. })));
        for d in [-3i64, -1, 0, 1, 2, 1000, -1000] {
            assert_eq!(unzigzag(zigzag(d)), d);
            assert_ne!(zigzag(d), UNKNOWN);
        }
    }
}
