//! Points to posts: a least-squares plane per post cell, with count and spread layers.

use rayon::prelude::*;
use vap_dem::{Dem, DemError};

use nalgebra::Point3;

#[cfg(test)]
use super::GroundPoint;

/// The DEM and its layers on one grid.
#[derive(Debug, Clone)]
pub(super) struct Grids {
    pub dem: Dem,
    pub count: Dem,
    pub spread: Dem,
}

/// Sums of one post cell, in coordinates relative to the post.
#[derive(Debug, Clone, Copy, Default)]
struct Cell {
    n: f64,
    x: f64,
    y: f64,
    z: f64,
    xx: f64,
    xy: f64,
    yy: f64,
    xz: f64,
    yz: f64,
    zz: f64,
}

impl Cell {
    fn add(&mut self, x: f64, y: f64, z: f64) {
        self.n += 1.0;
        self.x += x;
        self.y += y;
        self.z += z;
        self.xx += x * x;
        self.xy += x * y;
        self.yy += y * y;
        self.xz += x * z;
        self.yz += y * z;
        self.zz += z * z;
    }

    /// Height of the least-squares plane at the post (x = y = 0); the mean when fewer
    /// than 3 points or when they are (nearly) collinear.
    fn height(&self) -> f64 {
        let mean = self.z / self.n;
        if self.n < 3.0 {
            return mean;
        }
        // Conditioning of the in-plane spread, relative to the cell's own scale.
        let (cx, cy) = (self.x / self.n, self.y / self.n);
        let (vxx, vxy, vyy) = (self.xx / self.n - cx * cx, self.xy / self.n - cx * cy, self.yy / self.n - cy * cy);
        let det = vxx * vyy - vxy * vxy;
        let scale = (vxx + vyy).max(1e-300);
        if det < 1e-3 * scale * scale {
            return mean;
        }
        // The plane's height at the post from the centred normal equations: with `x`, `y`
        // about the points' centroid the slopes solve a 2x2 system, and the height is the
        // mean less the slopes times the centroid.
        let (vxz, vyz) = (self.xz / self.n - cx * mean, self.yz / self.n - cy * mean);
        let b = (vyy * vxz - vxy * vyz) / det;
        let c = (vxx * vyz - vxy * vxz) / det;
        let a = mean - b * cx - c * cy;
        if a.is_finite() { a } else { mean }
    }

    fn spread(&self) -> f64 {
        if self.n < 2.0 {
            return f64::NAN;
        }
        let mean = self.z / self.n;
        (self.zz / self.n - mean * mean).max(0.0).sqrt()
    }
}

/// Points per chunk of the bucketing by band (fixed, so the result never depends on the
/// threads).
const CHUNK: usize = 1 << 16;
/// Post rows of one band: the band's sums (80 bytes a post) stay in cache.
const BAND_ROWS: usize = 16;

/// Rasterises points at `spacing`: posts at integer multiples of the spacing covering the
/// points' extent; each point goes to the post whose cell (`+- spacing / 2`) holds it.
#[cfg(test)]
pub(super) fn rasterise(points: &[GroundPoint], spacing: f64) -> Result<Grids, DemError> {
    rasterise_with(points.len(), |k| points[k].position, spacing)
}

/// [`rasterise`] of `n` points given by `position(k)`, `k < n` (called three times a
/// point: the caller may compute rather than store them). The points are bucketed by band
/// of [`BAND_ROWS`] post rows, in their order (a stable counting sort per chunk of
/// points), then each band sums its points into its posts, in parallel: every post sums
/// its points in the points' order, the same sums whatever the threads.
pub(super) fn rasterise_with(
    n: usize,
    position: impl Fn(usize) -> Point3<f64> + Sync,
    spacing: f64,
) -> Result<Grids, DemError> {
    if n == 0 {
        return Err(DemError::EmptyGrid { width: 0, height: 0 });
    }
    let (x0, y0, x1, y1) = (0..n)
        .into_par_iter()
        .map(|k| {
            let p = position(k);
            (p.x, p.y, p.x, p.y)
        })
        .reduce(
            || (f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY),
            |a, b| (a.0.min(b.0), a.1.min(b.1), a.2.max(b.2), a.3.max(b.3)),
        );
    let (c0, r0) = ((x0 / spacing).round() as i64, (y0 / spacing).round() as i64);
    let (c1, r1) = ((x1 / spacing).round() as i64, (y1 / spacing).round() as i64);
    let (w, h) = ((c1 - c0 + 1) as usize, (r1 - r0 + 1) as usize);
    let (ox, oy) = (c0 as f64 * spacing, r0 as f64 * spacing);
    // Heights relative to a reference, for the sums' precision.
    let z_ref = position(0).z;
    let cell_of = |p: &Point3<f64>| {
        let c = (super::round_to_i64(p.x / spacing) - c0) as usize;
        let r = (super::round_to_i64(p.y / spacing) - r0) as usize;
        r * w + c
    };
    let cells: Vec<u32> = (0..n).into_par_iter().map(|k| cell_of(&position(k)) as u32).collect();
    let band_posts = w * BAND_ROWS;
    let bands = h.div_ceil(BAND_ROWS);
    let band_of = |cell: u32| cell as usize / band_posts;
    // Each chunk's points per band, then the points' indices band after band, each band's
    // in the points' order: chunk after chunk, each chunk's in order.
    let counts: Vec<Vec<usize>> = cells
        .par_chunks(CHUNK)
        .map(|cs| {
            let mut count = vec![0usize; bands];
            for &c in cs {
                count[band_of(c)] += 1;
            }
            count
        })
        .collect();
    let mut order = vec![0u32; n];
    let mut band_start = vec![0usize; bands + 1];
    let mut parts: Vec<Vec<&mut [u32]>> = (0..counts.len()).map(|_| Vec::with_capacity(bands)).collect();
    let mut rest = &mut order[..];
    for b in 0..bands {
        let mut at = band_start[b];
        for (j, count) in counts.iter().enumerate() {
            let (part, tail) = std::mem::take(&mut rest).split_at_mut(count[b]);
            parts[j].push(part);
            rest = tail;
            at += count[b];
        }
        band_start[b + 1] = at;
    }
    parts.into_par_iter().enumerate().for_each(|(j, mut slices)| {
        let mut next = vec![0usize; bands];
        for (k, &c) in cells[j * CHUNK..].iter().take(CHUNK).enumerate() {
            let b = band_of(c);
            slices[b][next[b]] = (j * CHUNK + k) as u32;
            next[b] += 1;
        }
    });
    drop(counts);
    let mut heights = vec![f32::NAN; w * h];
    let mut count = vec![0.0f32; w * h];
    let mut spread = vec![f32::NAN; w * h];
    heights
        .par_chunks_mut(band_posts)
        .zip(count.par_chunks_mut(band_posts))
        .zip(spread.par_chunks_mut(band_posts))
        .enumerate()
        .for_each(|(b, ((hb, nb), sb))| {
            let first = b * band_posts;
            let mut sums = vec![Cell::default(); hb.len()];
            for &k in &order[band_start[b]..band_start[b + 1]] {
                let k = k as usize;
                let i = cells[k] as usize;
                let (px, py) = (ox + (i % w) as f64 * spacing, oy + (i / w) as f64 * spacing);
                let p = position(k);
                sums[i - first].add(p.x - px, p.y - py, p.z - z_ref);
            }
            for (i, cell) in sums.iter().enumerate() {
                if cell.n > 0.0 {
                    hb[i] = (cell.height() + z_ref) as f32;
                    nb[i] = cell.n as f32;
                    sb[i] = cell.spread() as f32;
                }
            }
        });
    let dem = Dem::from_heights(ox, oy, spacing, w, h, heights)?;
    let count = Dem::from_heights(ox, oy, spacing, w, h, count)?;
    let spread = Dem::from_heights(ox, oy, spacing, w, h, spread)?;
    Ok(Grids { dem, count, spread })
}

/// A copy of `dem` with every NaN post filled by repeated averaging of its known
/// neighbours (8-connected), from the edges of the gaps inwards. A separate layer: the
/// DEM's own NaN posts are never filled.
pub fn fill_gaps(dem: &Dem) -> Dem {
    fill_gaps_near(dem, usize::MAX)
}

/// [`fill_gaps`] for at most `passes` rounds: only the NaN posts within `passes` posts
/// (8-connected) of a known one are filled; wider gaps keep their middle unknown.
pub fn fill_gaps_near(dem: &Dem, passes: usize) -> Dem {
    let mut out = dem.clone();
    let (w, h) = (dem.width(), dem.height());
    for _ in 0..passes {
        let z = out.heights().to_vec();
        let mut changed = false;
        for r in 0..h {
            for c in 0..w {
                if !z[r * w + c].is_nan() {
                    continue;
                }
                let (mut s, mut n) = (0.0f64, 0u32);
                for dr in -1i64..=1 {
                    for dc in -1i64..=1 {
                        let (rr, cc) = (r as i64 + dr, c as i64 + dc);
                        if rr >= 0 && cc >= 0 && (rr as usize) < h && (cc as usize) < w {
                            let v = z[rr as usize * w + cc as usize];
                            if !v.is_nan() {
                                s += v as f64;
                                n += 1;
                            }
                        }
                    }
                }
                if n > 0 {
                    out.heights_mut()[r * w + c] = (s / n as f64) as f32;
                    changed = true;
                }
            }
        }
        if !changed {
            break;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pt(x: f64, y: f64, z: f64) -> GroundPoint {
        GroundPoint { position: Point3::new(x, y, z), gap_m: 0.0 }
    }

    #[test]
    fn a_plane_is_recovered_at_the_post_even_from_off_centre_points() {
        // z = 10 + 0.5 x - 0.25 y, points only in the north-east quarter of each 1 m cell.
        let f = |x: f64, y: f64| 10.0 + 0.5 * x - 0.25 * y;
        let mut pts = Vec::new();
        for i in 0..8 {
            for j in 0..8 {
                for (dx, dy) in [(0.1, 0.1), (0.4, 0.15), (0.2, 0.45)] {
                    let (x, y) = (i as f64 + dx, j as f64 + dy);
                    pts.push(pt(x, y, f(x, y)));
                }
            }
        }
        let g = rasterise(&pts, 1.0).unwrap();
        assert_eq!((g.dem.width(), g.dem.height()), (8, 8));
        assert_eq!(g.dem.origin(), (0.0, 0.0));
        for r in 0..8 {
            for c in 0..8 {
                let (x, y) = g.dem.post_xy(c, r);
                let z = g.dem.get(c, r).unwrap() as f64;
                assert!((z - f(x, y)).abs() < 1e-4, "post ({c}, {r}): {z} vs {}", f(x, y));
                assert_eq!(g.count.get(c, r), Some(3.0));
                // The mean of the three points would be off by the plane at their centroid.
                assert!(g.spread.get(c, r).unwrap() > 0.0);
            }
        }
    }

    #[test]
    fn counts_spread_and_unknown_posts() {
        // Two points in post (0, 0) at heights 1 and 3: mean 2, spread 1; post (2, 0) empty.
        let pts = [pt(0.1, 0.0, 1.0), pt(-0.1, 0.0, 3.0), pt(4.0, 0.0, 7.0)];
        let g = rasterise(&pts, 2.0).unwrap();
        assert_eq!((g.dem.width(), g.dem.height()), (3, 1));
        assert_eq!(g.dem.get(0, 0), Some(2.0));
        assert_eq!(g.spread.get(0, 0), Some(1.0));
        assert_eq!(g.count.get(0, 0), Some(2.0));
        assert!(g.dem.get(1, 0).unwrap().is_nan());
        assert_eq!(g.count.get(1, 0), Some(0.0));
        assert!(g.spread.get(2, 0).unwrap().is_nan(), "one point has no spread");
        let filled = fill_gaps(&g.dem);
        assert_eq!(filled.get(1, 0), Some(4.5), "mean of its neighbours 2 and 7");
        assert!(g.dem.get(1, 0).unwrap().is_nan(), "the DEM itself is not filled");
    }
}
