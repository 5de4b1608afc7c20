//! The ray caster: pinhole cameras over a baked [`Terrain`], Lambertian shading under a
//! sun with cast shadows, a sky, seeded sensor noise, and the exact depth of every pixel.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use vap_geometry::Camera;

use crate::heightfield::Terrain;
use crate::noise::{hash_cell, mix64};
use crate::site::Site;

/// The sun: azimuth clockwise from north (degrees), elevation above the horizon.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sun {
    /// Azimuth, degrees clockwise from north (90 = east).
    pub azimuth_deg: f64,
    /// Elevation above the horizon, degrees.
    pub elevation_deg: f64,
}

impl Default for Sun {
    fn default() -> Self {
        Self { azimuth_deg: 120.0, elevation_deg: 35.0 }
    }
}

impl Sun {
    /// Unit vector towards the sun in the site frame (x east, y north, z up).
    pub fn direction(&self) -> [f64; 3] {
        let (sa, ca) = self.azimuth_deg.to_radians().sin_cos();
        let (se, ce) = self.elevation_deg.to_radians().sin_cos();
        [sa * ce, ca * ce, se]
    }
}

/// Lighting and sensor settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RenderSettings {
    /// The sun.
    pub sun: Sun,
    /// Diffuse sky light relative to the direct sun (Mars' dusty sky: about 0.25).
    pub sky_light: f64,
    /// Grey level per unit radiance (albedo x irradiance) before clipping to 255.
    pub exposure: f64,
    /// Standard deviation of the Gaussian sensor noise, grey levels.
    pub noise_sigma: f64,
    /// Seed of the sensor noise.
    pub noise_seed: u64,
    /// Whether shadows are cast.
    pub shadows: bool,
}

impl Default for RenderSettings {
    fn default() -> Self {
        Self { sun: Sun::default(), sky_light: 0.25, exposure: 560.0, noise_sigma: 1.0, noise_seed: 1, shadows: true }
    }
}

/// Pixel classes of a rendered image (for scoring matchers by surface).
pub mod class {
    /// No terrain: sky (or beyond the baked terrain).
    pub const SKY: u8 = 0;
    /// Regolith.
    pub const REGOLITH: u8 = 1;
    /// Rock.
    pub const ROCK: u8 = 2;
    /// Sand.
    pub const SAND: u8 = 3;
    /// Flag added to the class when the point gets no direct sun (cast or attached shadow).
    pub const SHADOW: u8 = 0x10;
}

/// A rendered view: grey image, depth along the optical axis (NaN where no terrain),
/// and per-pixel surface class (see [`class`]), all row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Rendered {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// 8-bit grey levels.
    pub image: Vec<u8>,
    /// Depth (camera z, metres), NaN for sky.
    pub depth: Vec<f32>,
    /// Surface class plus [`class::SHADOW`] flag.
    pub classes: Vec<u8>,
}

/// Grey level of the sky for a unit direction (brighter towards the horizon).
fn sky_level(d: [f64; 3]) -> f64 {
    if d[2] < 0.0 {
        // Below the horizon but nothing baked there (outside the terrain): black.
        return 0.0;
    }
    150.0 - 70.0 * d[2]
}

/// Zero-mean unit Gaussian from a hash (Box-Muller on two 26-bit uniforms).
#[inline]
fn gaussian(h: u64) -> f64 {
    let u1 = ((h >> 38) as f64 + 0.5) / (1u64 << 26) as f64;
    let u2 = (((h >> 12) & ((1 << 26) - 1)) as f64 + 0.5) / (1u64 << 26) as f64;
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Renders `camera`'s view of the terrain. `stream` separates the noise of different
/// images rendered with the same settings (e.g. the three mast cameras).
pub fn render(site: &Site, terrain: &Terrain, camera: &Camera, settings: &RenderSettings, stream: u64) -> Rendered {
    let (w, h) = (camera.width() as usize, camera.height() as usize);
    let rays = camera.pixel_rays();
    let table = camera.distortion().map(|_| camera.ray_directions_world());
    let origin = [rays.origin.x, rays.origin.y, rays.origin.z];
    let sun = settings.sun.direction();
    let fx = camera.intrinsics().fx;
    let noise_key = mix64(settings.noise_seed ^ mix64(stream.wrapping_add(0x004E_4F49_5345)));
    let mut image = vec![0u8; w * h];
    let mut depth = vec![f32::NAN; w * h];
    let mut classes = vec![class::SKY; w * h];
    image.par_chunks_mut(w).zip(depth.par_chunks_mut(w)).zip(classes.par_chunks_mut(w)).enumerate().for_each(
        |(v, ((img, dep), cls))| {
            for u in 0..w {
                let dir = match &table {
                    Some(t) => match t[v * w + u] {
                        Some(d) => d,
                        None => continue,
                    },
                    None => rays.direction(u as f64, v as f64),
                };
                let d = [dir.x, dir.y, dir.z];
                let norm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                let (grey, c) = match terrain.trace(origin, d, 0.0, f64::INFINITY, 0.0, 0.0) {
                    None => (sky_level([d[0] / norm, d[1] / norm, d[2] / norm]), class::SKY),
                    Some(hit) => {
                        dep[u] = hit.t as f32;
                        let p = [origin[0] + hit.t * d[0], origin[1] + hit.t * d[1], origin[2] + hit.t * d[2]];
                        let field = &terrain.levels()[hit.level];
                        let (n, (base, amp, surface)) = field.normal_and_material_at(p[0], p[1]);
                        // Ground footprint of the pixel: range / focal, stretched by incidence.
                        let cos_view = (-(n[0] * d[0] + n[1] * d[1] + n[2] * d[2]) / norm).clamp(0.2, 1.0);
                        let footprint = hit.t * norm / fx / cos_view;
                        let albedo = base * site.texture(p[0], p[1], amp, footprint);
                        let cos_sun = n[0] * sun[0] + n[1] * sun[1] + n[2] * sun[2];
                        let mut lit = cos_sun > 0.0 && sun[2] > 0.0;
                        if lit && settings.shadows {
                            let lift = 0.003 + 0.3 * field.spacing();
                            let o2 = [p[0] + lift * n[0], p[1] + lift * n[1], p[2] + lift * n[2]];
                            lit = terrain.trace(o2, sun, 0.0, f64::INFINITY, 0.0, 0.05).is_none();
                        }
                        let direct = if lit { cos_sun } else { 0.0 };
                        let sky = settings.sky_light * (0.5 + 0.5 * n[2]);
                        let shadow_flag = if lit { 0 } else { class::SHADOW };
                        (settings.exposure * albedo * (direct + sky), surface as u8 | shadow_flag)
                    }
                };
                cls[u] = c;
                let noise = if settings.noise_sigma > 0.0 {
                    settings.noise_sigma * gaussian(hash_cell(noise_key, 7, u as i64, v as i64))
                } else {
                    0.0
                };
                img[u] = (grey + noise).round().clamp(0.0, 255.0) as u8;
            }
        },
    );
    Rendered { width: w, height: h, image, depth, classes }
}

/// The exact disparity of the left image of an ideal rectified pair whose right camera
/// sits `baseline` metres along the left camera's x axis: `fx * baseline / depth`, NaN
/// where the left pixel sees no terrain or its point is hidden from the right camera
/// (occluded: no true match exists).
pub fn pair_disparity(terrain: &Terrain, left: &Rendered, left_camera: &Camera, right_camera: &Camera) -> Vec<f32> {
    let fx = left_camera.intrinsics().fx;
    let baseline = (right_camera.centre_world() - left_camera.centre_world()).norm();
    let rays = left_camera.pixel_rays();
    let cr = right_camera.centre_world();
    let cr = [cr.x, cr.y, cr.z];
    let w = left.width;
    let mut out = vec![f32::NAN; left.width * left.height];
    out.par_chunks_mut(w).enumerate().for_each(|(v, row)| {
        for (u, o) in row.iter_mut().enumerate() {
            let z = left.depth[v * w + u];
            if !z.is_finite() {
                continue;
            }
            let d = rays.direction(u as f64, v as f64);
            let p = rays.origin + d * z as f64;
            // Visible from the right camera: nothing between it and the point.
            let dr = [p.x - cr[0], p.y - cr[1], p.z - cr[2]];
            let len = (dr[0] * dr[0] + dr[1] * dr[1] + dr[2] * dr[2]).sqrt();
            let margin = (0.003 + 2e-4 * len) / len;
            if terrain.trace(cr, dr, 0.0, 1.0 - margin, 0.0, 0.0).is_some() {
                continue;
            }
            *o = (fx * baseline / z as f64) as f32;
        }
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::SiteConfig;
    use crate::rig::{MastConfig, PanTilt};
    use crate::scene::bake_for_mast;
    use crate::vehicle::{RoverGeometry, settle};

    fn setup(seed: u64) -> (Site, Terrain, Camera) {
        let site = Site::new(SiteConfig { seed, ..SiteConfig::default() }).unwrap();
        let (x, y, yaw) = site.default_rover_pose();
        let terrain = bake_for_mast(&site, x, y);
        let body = settle(&site, x, y, yaw, &RoverGeometry::default());
        let mast = MastConfig { width: 96, height: 96, focal_px: 170.0, ..MastConfig::default() };
        let [c1, _, _] = mast.cameras(&body, PanTilt::default()).unwrap();
        (site, terrain, c1)
    }

    #[test]
    fn renders_are_deterministic_and_depend_on_the_seeds() {
        let (site, terrain, cam) = setup(1992);
        let s = RenderSettings::default();
        let a = render(&site, &terrain, &cam, &s, 1);
        let b = render(&site, &terrain, &cam, &s, 1);
        // Bitwise (depth holds NaN for the sky, which == would not compare).
        assert_eq!(a.image, b.image);
        assert_eq!(a.classes, b.classes);
        let bits = |r: &Rendered| r.depth.iter().map(|z| z.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&a), bits(&b));
        let other_noise = render(&site, &terrain, &cam, &RenderSettings { noise_seed: 2, ..s }, 1);
        assert_ne!(a.image, other_noise.image);
        assert_eq!(a.depth.len(), other_noise.depth.len());
        let (site2, terrain2, cam2) = setup(7);
        let c = render(&site2, &terrain2, &cam2, &s, 1);
        let differ = a.image.iter().zip(&c.image).filter(|(p, q)| p.abs_diff(**q) > 8).count();
        assert!(differ > a.image.len() / 3, "{differ}");
    }

    #[test]
    fn depth_is_exact_on_the_baked_surface_and_sky_has_none() {
        let (site, terrain, cam) = setup(1992);
        let r = render(&site, &terrain, &cam, &RenderSettings::default(), 1);
        let rays = cam.pixel_rays();
        let (mut ground, mut sky, mut off) = (0, 0, 0);
        for v in 0..r.height {
            for u in 0..r.width {
                let z = r.depth[v * r.width + u];
                if !z.is_finite() {
                    sky += 1;
                    assert_eq!(r.classes[v * r.width + u], class::SKY);
                    continue;
                }
                ground += 1;
                let p = rays.origin + rays.direction(u as f64, v as f64) * z as f64;
                let camera_z = cam.camera_from_world_point(&p).z;
                assert!((camera_z - z as f64).abs() < 1e-3 * z as f64, "depth is camera z");
                // On the surface of the level that was hit (f32 depth: ~1e-7 relative),
                // except where a ray enters a coarser tile below its surface: the hit is
                // then the entry point, between the two tiles' surfaces.
                let dz = terrain
                    .levels()
                    .iter()
                    .filter(|f| f.contains(p.x, p.y))
                    .map(|f| (p.z - f.height_at(p.x, p.y)).abs())
                    .fold(f64::INFINITY, f64::min);
                if dz > 2e-6 * z as f64 + 1e-5 {
                    off += 1;
                    assert!(dz < 0.05, "{dz} at depth {z}");
                }
            }
        }
        assert!(ground > 5000 && sky > 500, "{ground} {sky}");
        assert!(off * 100 < ground, "{off} of {ground} pixels off the surface");
    }

    #[test]
    fn the_fine_bake_matches_the_exact_height() {
        let (site, terrain, _) = setup(1992);
        let fine = &terrain.levels()[0];
        let (x0, y0) = fine.origin();
        let mut errs: Vec<f64> = (0..3000)
            .map(|i| {
                let (x, y) = (x0 + 0.5 + (i % 60) as f64 * 0.2513, y0 + 0.5 + (i / 60) as f64 * 0.2931);
                (fine.height_at(x, y) - site.height(x, y)).abs()
            })
            .collect();
        errs.sort_by(f64::total_cmp);
        let (med, p95) = (errs[1500], errs[2850]);
        println!("2 cm bake vs exact height: median {med:.4} m, 95 % {p95:.4} m");
        assert!(med < 0.002 && p95 < 0.01, "{med} {p95}");
    }

    #[test]
    fn low_sun_casts_shadows_and_shadows_can_be_turned_off() {
        let (site, terrain, cam) = setup(1992);
        let s = RenderSettings { sun: Sun { azimuth_deg: 0.0, elevation_deg: 8.0 }, ..RenderSettings::default() };
        let count = |r: &Rendered| r.classes.iter().filter(|c| *c & class::SHADOW != 0).count();
        let lit = render(&site, &terrain, &cam, &s, 1);
        let n = count(&lit);
        assert!(n > 100, "{n}");
        let off = render(&site, &terrain, &cam, &RenderSettings { shadows: false, ..s }, 1);
        assert!(count(&off) < n);
        let dark = lit.image.iter().zip(&lit.classes).filter(|(_, c)| *c & class::SHADOW != 0);
        let bright = lit.image.iter().zip(&lit.classes).filter(|(_, c)| **c != 0 && *c & class::SHADOW == 0);
        let mean = |it: &mut dyn Iterator<Item = (&u8, &u8)>| {
            let v: Vec<f64> = it.map(|(p, _)| *p as f64).collect();
            v.iter().sum::<f64>() / v.len().max(1) as f64
        };
        assert!(mean(&mut { dark }) < 0.7 * mean(&mut { bright }));
    }
}
