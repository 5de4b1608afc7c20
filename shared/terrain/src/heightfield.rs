//! Baked height fields: a tile of the site sampled on a regular grid at one post spacing,
//! with its materials and a max-mip pyramid, and an exact ray intersection with its
//! bilinear surface.
//!
//! The renderer's surface *is* the bilinear interpolation of the baked posts, and the
//! ray-patch intersection is solved exactly (a quadratic per cell), so depth maps and
//! disparities are exact for the surface that was shaded. At 2 cm posts near the rover
//! the baked surface matches [`Site::height`] to well under a centimetre.

use rayon::prelude::*;

use crate::site::{Site, Surface};

/// A baked tile of the site.
#[derive(Debug, Clone)]
pub struct HeightField {
    x0: f64,
    y0: f64,
    spacing: f64,
    nx: usize,
    ny: usize,
    h: Vec<f32>,
    albedo: Vec<f32>,
    texture: Vec<f32>,
    class: Vec<u8>,
    /// Max-mip pyramid, all levels in one buffer: level 0 holds the max height per cell
    /// ((nx-1) x (ny-1)), level k per 2^k x 2^k cells; level k starts at `mip_offset[k]`
    /// and has rows of `mip_dims[k].0` blocks.
    mip: Vec<f32>,
    mip_offset: Vec<usize>,
    mip_dims: Vec<(usize, usize)>,
    /// Per level: (offset into `mip`, blocks per row), for the ray traversal.
    mip_index: Vec<(usize, usize)>,
}

/// The post-spacing below which a feature is left out of a bake: features smaller than
/// about two posts cannot be represented.
fn resolvable(size: f64, spacing: f64) -> bool {
    size >= 2.0 * spacing
}

impl HeightField {
    /// Bakes the square tile of `n x n` posts centred on (cx, cy) at `spacing` metres.
    pub fn bake_centred(site: &Site, cx: f64, cy: f64, spacing: f64, n: usize) -> Self {
        let half = 0.5 * (n - 1) as f64 * spacing;
        // Snap to the lattice so that tiles baked at nearby centres share their posts.
        let x0 = ((cx - half) / spacing).round() * spacing;
        let y0 = ((cy - half) / spacing).round() * spacing;
        Self::bake(site, x0, y0, spacing, n, n)
    }

    /// Bakes `nx x ny` posts from (x0, y0) (south-west post) at `spacing` metres.
    pub fn bake(site: &Site, x0: f64, y0: f64, spacing: f64, nx: usize, ny: usize) -> Self {
        assert!(nx >= 2 && ny >= 2 && spacing > 0.0, "bake: bad grid");
        let (x1, y1) = (x0 + (nx - 1) as f64 * spacing, y0 + (ny - 1) as f64 * spacing);
        let min_wl = 2.0 * spacing;
        let mut craters = Vec::new();
        site.craters_in(x0, y0, x1, y1, |c| {
            if resolvable(c.diameter, spacing) {
                craters.push(c);
            }
        });
        let mut rocks = Vec::new();
        site.rocks_in_above(x0, y0, x1, y1, spacing, |r| {
            if resolvable(2.0 * r.radius, spacing) {
                rocks.push(r);
            }
        });
        // The ground under each rock's centre, exact (rocks sit on the true ground).
        let rock_base: Vec<f64> = rocks.par_iter().map(|r| site.ground(r.x, r.y)).collect();
        let rock_albedo: Vec<f32> = rocks.iter().map(|r| r.albedo as f32).collect();
        let rock_texture = site.config().albedo.rock_texture as f32;

        let n = nx * ny;
        let mut h = vec![0f32; n];
        let mut albedo = vec![0f32; n];
        let mut texture = vec![0f32; n];
        let mut class = vec![0u8; n];
        h.par_chunks_mut(nx)
            .zip(albedo.par_chunks_mut(nx))
            .zip(texture.par_chunks_mut(nx))
            .zip(class.par_chunks_mut(nx))
            .enumerate()
            .for_each(|(j, (((hr, ar), tr), cr))| {
                let y = y0 + j as f64 * spacing;
                let mut row = vec![0f64; nx];
                let mut on_rock = vec![false; nx];
                let mut sand = vec![0f64; nx];
                for (i, z) in row.iter_mut().enumerate() {
                    let x = x0 + i as f64 * spacing;
                    *z = site.relief(x, y, min_wl);
                    let (m, s) = site.ground_material_and_sand(x, y);
                    sand[i] = s;
                    ar[i] = m.albedo as f32;
                    tr[i] = m.texture as f32;
                    cr[i] = m.surface as u8;
                }
                for c in craters.iter().filter(|c| (y - c.y).abs() < c.influence()) {
                    let reach = (c.influence().powi(2) - (y - c.y).powi(2)).sqrt();
                    let (i0, i1) = index_range(c.x - reach, c.x + reach, x0, spacing, nx);
                    for (i, z) in row.iter_mut().enumerate().take(i1).skip(i0) {
                        let x = x0 + i as f64 * spacing;
                        *z += c.profile((x - c.x).hypot(y - c.y));
                    }
                }
                for (k, r) in rocks.iter().enumerate() {
                    let b = r.bound();
                    if (y - r.y).abs() >= b {
                        continue;
                    }
                    let (i0, i1) = index_range(r.x - b, r.x + b, x0, spacing, nx);
                    for i in i0..i1 {
                        let x = x0 + i as f64 * spacing;
                        if let Some(rel) = r.relative_height(x, y) {
                            let z = rock_base[k] + rel;
                            if z > row[i] {
                                row[i] = z;
                                on_rock[i] = true;
                                ar[i] = rock_albedo[k];
                                tr[i] = rock_texture;
                                cr[i] = Surface::Rock as u8;
                            }
                        }
                    }
                }
                for i in 0..nx {
                    let x = x0 + i as f64 * spacing;
                    let rough = site.roughness(x, y, min_wl);
                    let f = if rough != 0.0 { Site::roughness_factor(on_rock[i], sand[i]) } else { 0.0 };
                    hr[i] = (row[i] + f * rough) as f32;
                }
            });
        let mut field = Self {
            x0,
            y0,
            spacing,
            nx,
            ny,
            h,
            albedo,
            texture,
            class,
            mip: Vec::new(),
            mip_offset: Vec::new(),
            mip_dims: Vec::new(),
            mip_index: Vec::new(),
        };
        field.build_mip();
        field
    }

    fn build_mip(&mut self) {
        let (cw, ch) = (self.nx - 1, self.ny - 1);
        let mut level0 = vec![0f32; cw * ch];
        level0.par_chunks_mut(cw).enumerate().for_each(|(j, row)| {
            for (i, m) in row.iter_mut().enumerate() {
                let a = self.h[j * self.nx + i];
                let b = self.h[j * self.nx + i + 1];
                let c = self.h[(j + 1) * self.nx + i];
                let d = self.h[(j + 1) * self.nx + i + 1];
                *m = a.max(b).max(c).max(d);
            }
        });
        let mut levels = vec![level0];
        self.mip_dims = vec![(cw, ch)];
        loop {
            let (w, h) = *self.mip_dims.last().unwrap_or(&(1, 1));
            if w == 1 && h == 1 {
                break;
            }
            let (nw, nh) = (w.div_ceil(2), h.div_ceil(2));
            let prev = levels.last().map(Vec::as_slice).unwrap_or(&[]);
            let mut next = vec![f32::NEG_INFINITY; nw * nh];
            for j in 0..h {
                for i in 0..w {
                    let k = (j / 2) * nw + i / 2;
                    next[k] = next[k].max(prev[j * w + i]);
                }
            }
            levels.push(next);
            self.mip_dims.push((nw, nh));
        }
        self.mip_offset = levels
            .iter()
            .scan(0, |acc, l| {
                let o = *acc;
                *acc += l.len();
                Some(o)
            })
            .collect();
        self.mip = levels.concat();
        self.mip_index = self.mip_offset.iter().zip(&self.mip_dims).map(|(&o, &(w, _))| (o, w)).collect();
    }

    /// Post spacing, metres.
    pub fn spacing(&self) -> f64 {
        self.spacing
    }
    /// Posts per row and rows.
    pub fn size(&self) -> (usize, usize) {
        (self.nx, self.ny)
    }
    /// (x, y) of the south-west post.
    pub fn origin(&self) -> (f64, f64) {
        (self.x0, self.y0)
    }
    /// Highest point of the tile.
    pub fn max_height(&self) -> f64 {
        self.mip.last().map_or(f64::NEG_INFINITY, |&m| m as f64)
    }
    /// The baked heights, row-major, row 0 southern.
    pub fn heights(&self) -> &[f32] {
        &self.h
    }
    /// Bytes held by this tile (heights, materials, mip pyramid).
    pub fn memory_bytes(&self) -> usize {
        self.h.capacity() * 4
            + self.albedo.capacity() * 4
            + self.texture.capacity() * 4
            + self.class.capacity()
            + self.mip.capacity() * 4
    }
    /// Whether (x, y) lies inside the tile (within its outer posts).
    pub fn contains(&self, x: f64, y: f64) -> bool {
        let (gx, gy) = ((x - self.x0) / self.spacing, (y - self.y0) / self.spacing);
        gx >= 0.0 && gy >= 0.0 && gx <= (self.nx - 1) as f64 && gy <= (self.ny - 1) as f64
    }

    #[inline]
    fn cell_of(&self, x: f64, y: f64) -> (usize, usize, f64, f64) {
        let gx = ((x - self.x0) / self.spacing).clamp(0.0, (self.nx - 1) as f64);
        let gy = ((y - self.y0) / self.spacing).clamp(0.0, (self.ny - 1) as f64);
        let i = (gx as usize).min(self.nx - 2);
        let j = (gy as usize).min(self.ny - 2);
        (i, j, gx - i as f64, gy - j as f64)
    }

    #[inline]
    fn bilerp(v: &[f32], nx: usize, i: usize, j: usize, u: f64, w: f64) -> f64 {
        let a = v[j * nx + i] as f64;
        let b = v[j * nx + i + 1] as f64;
        let c = v[(j + 1) * nx + i] as f64;
        let d = v[(j + 1) * nx + i + 1] as f64;
        a * (1.0 - u) * (1.0 - w) + b * u * (1.0 - w) + c * (1.0 - u) * w + d * u * w
    }

    /// Height of the baked (bilinear) surface at (x, y), clamped to the tile.
    pub fn height_at(&self, x: f64, y: f64) -> f64 {
        let (i, j, u, w) = self.cell_of(x, y);
        Self::bilerp(&self.h, self.nx, i, j, u, w)
    }

    #[inline]
    fn post_gradient(&self, i: usize, j: usize) -> (f64, f64) {
        let il = i.saturating_sub(1);
        let ir = (i + 1).min(self.nx - 1);
        let jd = j.saturating_sub(1);
        let ju = (j + 1).min(self.ny - 1);
        let gx = (self.h[j * self.nx + ir] - self.h[j * self.nx + il]) as f64 / ((ir - il) as f64 * self.spacing);
        let gy = (self.h[ju * self.nx + i] - self.h[jd * self.nx + i]) as f64 / ((ju - jd) as f64 * self.spacing);
        (gx, gy)
    }

    /// Smooth surface normal at (x, y): bilinear interpolation of the post gradients.
    pub fn normal_at(&self, x: f64, y: f64) -> [f64; 3] {
        let (i, j, u, w) = self.cell_of(x, y);
        self.normal_in_cell(i, j, u, w)
    }

    /// Normal, base albedo, texture amplitude and surface class at (x, y): what
    /// [`Self::normal_at`] and [`Self::material_at`] give, locating the cell once.
    pub fn normal_and_material_at(&self, x: f64, y: f64) -> ([f64; 3], (f64, f64, Surface)) {
        let (i, j, u, w) = self.cell_of(x, y);
        (self.normal_in_cell(i, j, u, w), self.material_in_cell(i, j, u, w))
    }

    #[inline]
    fn normal_in_cell(&self, i: usize, j: usize, u: f64, w: f64) -> [f64; 3] {
        let g00 = self.post_gradient(i, j);
        let g10 = self.post_gradient(i + 1, j);
        let g01 = self.post_gradient(i, j + 1);
        let g11 = self.post_gradient(i + 1, j + 1);
        let mix = |a: f64, b: f64, c: f64, d: f64| {
            a * (1.0 - u) * (1.0 - w) + b * u * (1.0 - w) + c * (1.0 - u) * w + d * u * w
        };
        let gx = mix(g00.0, g10.0, g01.0, g11.0);
        let gy = mix(g00.1, g10.1, g01.1, g11.1);
        let n = (gx * gx + gy * gy + 1.0).sqrt();
        [-gx / n, -gy / n, 1.0 / n]
    }

    /// Base albedo, texture amplitude and surface class at (x, y).
    pub fn material_at(&self, x: f64, y: f64) -> (f64, f64, Surface) {
        let (i, j, u, w) = self.cell_of(x, y);
        self.material_in_cell(i, j, u, w)
    }

    #[inline]
    fn material_in_cell(&self, i: usize, j: usize, u: f64, w: f64) -> (f64, f64, Surface) {
        let a = Self::bilerp(&self.albedo, self.nx, i, j, u, w);
        let t = Self::bilerp(&self.texture, self.nx, i, j, u, w);
        let (ci, cj) = (i + usize::from(u >= 0.5), j + usize::from(w >= 0.5));
        let class = match self.class[cj * self.nx + ci] {
            2 => Surface::Rock,
            3 => Surface::Sand,
            _ => Surface::Regolith,
        };
        (a, t, class)
    }

    /// The ray parameter interval over which `o + t d` is above the tile's footprint.
    pub fn clip(&self, o: [f64; 3], d: [f64; 3]) -> Option<(f64, f64)> {
        let mut t0 = f64::NEG_INFINITY;
        let mut t1 = f64::INFINITY;
        let lo = [self.x0, self.y0];
        let hi = [self.x0 + (self.nx - 1) as f64 * self.spacing, self.y0 + (self.ny - 1) as f64 * self.spacing];
        for a in 0..2 {
            if d[a].abs() < 1e-300 {
                if o[a] < lo[a] || o[a] > hi[a] {
                    return None;
                }
            } else {
                let (ta, tb) = ((lo[a] - o[a]) / d[a], (hi[a] - o[a]) / d[a]);
                t0 = t0.max(ta.min(tb));
                t1 = t1.min(ta.max(tb));
            }
        }
        (t0 <= t1).then_some((t0, t1))
    }

    /// First intersection of the ray `o + t d`, `t` in `[t_min, t_max]`, with the
    /// bilinear surface. A ray starting below the surface hits at `t_min` when it is more
    /// than `inside_tolerance` metres below; otherwise it must first come out.
    pub fn intersect(&self, o: [f64; 3], d: [f64; 3], t_min: f64, t_max: f64, inside_tolerance: f64) -> Option<f64> {
        let clip = self.clip(o, d)?;
        self.intersect_clipped(o, d, t_min, t_max, inside_tolerance, clip)
    }

    /// [`Self::intersect`] given the ray's [`Self::clip`] interval (computed once by the caller).
    fn intersect_clipped(
        &self,
        o: [f64; 3],
        d: [f64; 3],
        t_min: f64,
        t_max: f64,
        inside_tolerance: f64,
        (c0, c1): (f64, f64),
    ) -> Option<f64> {
        let mut t = t_min.max(c0).max(0.0);
        let mut t_end = t_max.min(c1);
        // Above the highest point for the rest of the way: clip.
        let zmax = self.max_height();
        if d[2] > 0.0 {
            t_end = t_end.min((zmax - o[2]) / d[2]);
        } else if d[2] < 0.0 && o[2] > zmax {
            t = t.max((zmax - o[2]) / d[2]);
        } else if d[2] == 0.0 && o[2] > zmax {
            return None;
        }
        if t > t_end {
            return None;
        }
        let s = self.spacing;
        let (gox, goy) = ((o[0] - self.x0) / s, (o[1] - self.y0) / s);
        let (gdx, gdy) = (d[0] / s, d[1] / s);
        let (cw, ch) = self.mip_dims[0];
        let bias_x = 1e-9 * gdx.signum();
        let bias_y = 1e-9 * gdy.signum();
        let top = self.mip_dims.len() - 1;
        let (index, mip) = (&self.mip_index[..=top], &self.mip[..]);
        let mut level = top;
        let mut first = true;
        let (inv_x, inv_y) = (1.0 / gdx, 1.0 / gdy);
        let step_x = usize::from(gdx > 0.0);
        let step_y = usize::from(gdy > 0.0);
        // The block just skipped: after a skip, climb while the new position's ancestors
        // differ from the skipped block's (those blocks were never tested), instead of
        // climbing back into a block already known to need descending.
        let mut skipped: Option<(usize, usize)> = None;
        loop {
            if t > t_end {
                return None;
            }
            let px = gox + gdx * t;
            let py = goy + gdy * t;
            let cx = ((px + bias_x).max(0.0) as usize).min(cw - 1);
            let cy = ((py + bias_y).max(0.0) as usize).min(ch - 1);
            if let Some((sbx, sby)) = skipped.take() {
                let (mut ox, mut oy) = (sbx, sby);
                while level < top && ((cx >> (level + 1)) != (ox >> 1) || (cy >> (level + 1)) != (oy >> 1)) {
                    level += 1;
                    ox >>= 1;
                    oy >>= 1;
                }
            }
            // Descend cheaply while the ray's current point is below the block's maximum:
            // the block cannot be skipped (no exit to compute).
            let z_now = o[2] + d[2] * t;
            // The levels tried at this point of the ray (t, and so the cell, fixed).
            loop {
                while level > 0 {
                    let (mo, mw) = index[level];
                    if z_now > mip[mo + (cy >> level) * mw + (cx >> level)] as f64 {
                        break;
                    }
                    level -= 1;
                }
                let size = (1usize << level) as f64;
                let (bx, by) = (cx >> level, cy >> level);
                let tx = if gdx != 0.0 { ((bx + step_x) as f64 * size - gox) * inv_x } else { f64::INFINITY };
                let ty = if gdy != 0.0 { ((by + step_y) as f64 * size - goy) * inv_y } else { f64::INFINITY };
                let mut t_exit = tx.min(ty).min(t_end);
                if t_exit <= t {
                    t_exit = t + 1e-9 * (1.0 + t.abs());
                }
                let (mo, mw) = index[level];
                let zblock = mip[mo + by * mw + bx] as f64;
                let z_low = z_now.min(o[2] + d[2] * t_exit);
                // A ray below the surface is never above the block's maximum, so skipping
                // is safe even for a start inside the ground.
                if z_low > zblock {
                    t = t_exit;
                    skipped = Some((bx, by));
                    break;
                }
                if level > 0 {
                    level -= 1;
                    continue;
                }
                if let Some(th) = self.cell_hit(
                    cx,
                    cy,
                    [px, py, z_now],
                    [gdx, gdy, d[2]],
                    t_exit - t,
                    if first { inside_tolerance } else { f64::INFINITY },
                ) {
                    return Some(t + th);
                }
                first = false;
                t = t_exit;
                break;
            }
        }
    }

    /// Intersection of a segment starting at grid point `p` (grid x, y; world z) with
    /// direction `g` (grid units per t; world z per t), length `len` in t, with the
    /// bilinear patch of cell (i, j). Returns the parameter offset of the first entry.
    #[inline]
    fn cell_hit(&self, i: usize, j: usize, p: [f64; 3], g: [f64; 3], len: f64, inside_tolerance: f64) -> Option<f64> {
        let nx = self.nx;
        let z00 = self.h[j * nx + i] as f64;
        let z10 = self.h[j * nx + i + 1] as f64;
        let z01 = self.h[(j + 1) * nx + i] as f64;
        let z11 = self.h[(j + 1) * nx + i + 1] as f64;
        let a = z10 - z00;
        let b = z01 - z00;
        let c = z00 - z10 - z01 + z11;
        let u0 = p[0] - i as f64;
        let v0 = p[1] - j as f64;
        // f(s) = z(s) - h(u(s), v(s)) = qa s^2 + qb s + qc.
        let qc = p[2] - (z00 + a * u0 + b * v0 + c * u0 * v0);
        let qb = g[2] - a * g[0] - b * g[1] - c * (u0 * g[1] + v0 * g[0]);
        let qa = -c * g[0] * g[1];
        if qc <= 0.0 && qc <= -inside_tolerance {
            return Some(0.0);
        }
        let mut roots = [f64::NAN; 2];
        let scale = qb.abs() + qc.abs() + 1e-300;
        if qa.abs() * len < 1e-12 * scale {
            if qb != 0.0 {
                roots[0] = -qc / qb;
            }
        } else {
            let disc = qb * qb - 4.0 * qa * qc;
            if disc < 0.0 {
                return None;
            }
            let sq = disc.sqrt();
            // Numerically stable pair.
            let q = -0.5 * (qb + qb.signum() * sq);
            let (r1, r2) = if q != 0.0 { (q / qa, qc / q) } else { (0.0, 0.0) };
            roots = [r1.min(r2), r1.max(r2)];
        }
        let mut above = qc > 0.0;
        for r in roots {
            if !(r.is_finite() && r >= 0.0 && r <= len) {
                continue;
            }
            // Sign just after the root.
            let after = r + 1e-9 * (1.0 + len);
            let f_after = (qa * after + qb) * after + qc;
            let now_above = f_after > 0.0;
            if above && !now_above {
                return Some(r);
            }
            above = now_above;
        }
        None
    }
}

fn index_range(xa: f64, xb: f64, x0: f64, spacing: f64, n: usize) -> (usize, usize) {
    let i0 = ((xa - x0) / spacing).ceil().max(0.0) as usize;
    let i1 = (((xb - x0) / spacing).floor() + 1.0).clamp(0.0, n as f64) as usize;
    (i0.min(n), i1)
}

/// Tiles baked at several spacings, finest first, each inside the next.
#[derive(Debug, Clone)]
pub struct Terrain {
    levels: Vec<HeightField>,
    /// Per level: the highest point of that level and all coarser ones (a rising ray
    /// above it can hit nothing more).
    max_from: Vec<f64>,
}

/// A ray's hit on a [`Terrain`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TerrainHit {
    /// Ray parameter.
    pub t: f64,
    /// Index of the level that was hit (0 = finest).
    pub level: usize,
}

impl Terrain {
    /// A terrain from levels ordered finest first.
    pub fn new(levels: Vec<HeightField>) -> Self {
        let mut max_from: Vec<f64> = levels
            .iter()
            .rev()
            .scan(f64::NEG_INFINITY, |m, f| {
                *m = m.max(f.max_height());
                Some(*m)
            })
            .collect();
        max_from.reverse();
        Self { levels, max_from }
    }
    /// The levels, finest first.
    pub fn levels(&self) -> &[HeightField] {
        &self.levels
    }
    /// Bytes held by all levels.
    pub fn memory_bytes(&self) -> usize {
        self.levels.iter().map(HeightField::memory_bytes).sum()
    }

    /// First hit of the ray: each level is traced over the part of the ray that the finer
    /// levels did not cover (for viewpoints inside the finest tile, as on the mast).
    /// `start_tolerance` applies where the ray starts; `transition_tolerance` where it
    /// passes from one level to the next (coarser) one, whose surface differs a little:
    /// a ray found below the new level's surface by less than that is not a hit there
    /// (0 for camera rays, a few centimetres for shadow rays).
    pub fn trace(
        &self,
        o: [f64; 3],
        d: [f64; 3],
        t_min: f64,
        t_max: f64,
        start_tolerance: f64,
        transition_tolerance: f64,
    ) -> Option<TerrainHit> {
        let mut t_done = t_min;
        let mut started = false;
        for (level, f) in self.levels.iter().enumerate() {
            if d[2] > 0.0 && o[2] + d[2] * t_done.max(0.0) > self.max_from[level] {
                // Rising and above everything left to trace.
                break;
            }
            let Some((a, b)) = f.clip(o, d) else {
                continue;
            };
            let start = a.max(t_done);
            let end = b.min(t_max);
            if start <= end {
                let tol = if started { transition_tolerance } else { start_tolerance };
                if let Some(t) = f.intersect_clipped(o, d, start, end, tol, (a, b)) {
                    return Some(TerrainHit { t, level });
                }
                started = true;
            }
            t_done = t_done.max(b);
            if t_done >= t_max {
                break;
            }
        }
        None
    }

    /// The level holding a point (finest that contains it).
    pub fn level_at(&self, x: f64, y: f64) -> Option<&HeightField> {
        self.levels.iter().find(|f| f.contains(x, y))
    }
}
