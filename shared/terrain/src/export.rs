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

/// [`truth_dem`] evaluated in `bands` bands of rows (at least one, at most one per row),
/// south to north, calling `progress` with the fraction of rows done after each band: the
/// same posts, for a caller that reports progress on a large grid.
pub fn truth_dem_in_bands(
    site: &Site,
    spacing: f64,
    bands: usize,
    mut progress: impl FnMut(f64),
) -> Result<Dem, DemError> {
    let (origin, n) = whole_site(site, spacing)?;
    let mut dem = Dem::new(origin, origin, spacing, n, n)?;
    let bands = bands.clamp(1, n);
    let mut row = 0;
    for b in 0..bands {
        let rows = (n - row) / (bands - b);
        let part = truth_dem_region(site, origin, origin + row as f64 * spacing, spacing, n, rows)?;
        dem.heights_mut()[row * n..(row + rows) * n].copy_from_slice(part.heights());
        row += rows;
        progress(row as f64 / n as f64);
    }
    Ok(dem)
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::SiteConfig;

    #[test]
    fn banded_truth_dem_is_the_whole_export_post_for_post() {
        let config = SiteConfig::from_toml_str("seed = 3\nsize_m = 128\n[craters]\nmax_diameter_m = 40\n").unwrap();
        let site = Site::new(config).unwrap();
        let whole = truth_dem(&site, 4.0).unwrap();
        for bands in [0, 1, 7, 20, 1000] {
            let mut done = Vec::new();
            let banded = truth_dem_in_bands(&site, 4.0, bands, |f| done.push(f)).unwrap();
            assert_eq!(banded, whole, "{bands} bands");
            assert_eq!(done.len(), bands.clamp(1, whole.height()), "{bands} bands");
            assert!(done.windows(2).all(|w| w[0] < w[1]) && done.last() == Some(&1.0), "{done:?}");
        }
        assert!(truth_dem_in_bands(&site, 0.0, 20, |_| {}).is_err());
    }
}
