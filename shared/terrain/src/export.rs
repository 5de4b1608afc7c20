//! Truth exports: the site's DEM and ortho-image on a regular grid.

use rayon::prelude::*;
use vap_dem::{Dem, DemError};

use crate::site::Site;

/// Posts of a grid covering the site at `spacing`, centred on the site origin.
fn grid(site: &Site, spacing: f64) -> (f64, usize) {
    let n = (site.config().size_m / spacing).floor() as usize + 1;
    let origin = -0.5 * (n - 1) as f64 * spacing;
    (origin, n)
}

/// A grid of `nx x ny` posts from (x0, y0) at `spacing`, each post `f(x, y)`.
fn evaluate(
    x0: f64,
    y0: f64,
    spacing: f64,
    nx: usize,
    ny: usize,
    f: impl Fn(f64, f64) -> f64 + Sync,
) -> Result<Dem, DemError> {
    let mut dem = Dem::new(x0, y0, spacing, nx, ny)?;
    dem.heights_mut().par_chunks_mut(nx).enumerate().for_each(|(j, row)| {
        let y = y0 + j as f64 * spacing;
        for (i, z) in row.iter_mut().enumerate() {
            *z = f(x0 + i as f64 * spacing, y) as f32;
        }
    });
    Ok(dem)
}

fn whole_site(site: &Site, spacing: f64) -> Result<(f64, usize), DemError> {
    if !(spacing.is_finite() && spacing > 0.0) {
        return Err(DemError::BadSpacing(spacing));
    }
    Ok(grid(site, spacing))
}

/// The exact height ([`Site::height`]) at every post of a grid over the site.
pub fn truth_dem(site: &Site, spacing: f64) -> Result<Dem, DemError> {
    let (o, n) = whole_site(site, spacing)?;
    truth_dem_region(site, o, o, spacing, n, n)
}

/// The exact height at every post of a grid of `nx x ny` posts from (x0, y0).
pub fn truth_dem_region(site: &Site, x0: f64, y0: f64, spacing: f64, nx: usize, ny: usize) -> Result<Dem, DemError> {
    evaluate(x0, y0, spacing, nx, ny, |x, y| site.height(x, y))
}

/// The albedo at every post of a grid over the site, texture finer than the post
/// spacing left out (an ortho-image of reflectance, 0..1).
pub fn ortho_albedo(site: &Site, spacing: f64) -> Result<Dem, DemError> {
    let (o, n) = whole_site(site, spacing)?;
    ortho_albedo_region(site, o, o, spacing, n, n)
}

/// The albedo at every post of a grid of `nx x ny` posts from (x0, y0).
pub fn ortho_albedo_region(site: &Site, x0: f64, y0: f64, spacing: f64, nx: usize, ny: usize) -> Result<Dem, DemError> {
    evaluate(x0, y0, spacing, nx, ny, |x, y| {
        let m = site.material(x, y);
        m.albedo * site.texture(x, y, m.texture, spacing)
    })
}
