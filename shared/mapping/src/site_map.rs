//! The map of the site from the orbiter's stereo pair, as the Earth station
//! builds it in a mission: the orbital DEM ([`crate::orbital`]), its hillshade,
//! its map layers ([`crate::layers`]) and its landmarks ([`crate::landmarks`]),
//! written into one folder:
//!
//! | file | what |
//! |---|---|
//! | `dem.tif` | heights, 32-bit float GeoTIFF, NaN where no point fell (never filled) |
//! | `dem-count.tif`, `dem-spread.tif` | points per post, spread of their heights (m) |
//! | `hillshade.png` | the DEM shaded from the north-west, tinted by height, north up, unknown black |
//! | `layers/` | slope, roughness, step, traversability (GeoTIFF and PNG, [`crate::layers::LAYER_FILES`]) |
//! | `landmarks.json` | craters and rocks with descriptors and their pixels in both views |
//!
//! The search's height range is [`default_heights`]: around the height where the
//! two optical axes meet, wide enough for the relief of a site.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use vap_dem::Dem;
use vap_geometry::Camera;
use vap_vision::GrayImage;

use crate::landmarks::{LandmarkKind, LandmarkParams, find_landmarks};
use crate::layers::{ClassCounts, Layers, TraversabilityParams, compute_layers};
use crate::orbital::{self, OrbitalParams, OrbitalReport};

/// Half the height range searched by default around the height where the optical axes
/// meet, metres: the default site's relief spans about 120 m over 1 km.
pub const DEFAULT_HALF_HEIGHT_RANGE_M: f64 = 80.0;

/// Why the site map could not be made.
#[derive(Debug, thiserror::Error)]
pub enum SiteMapError {
    /// The views' camera models do not aim at a common ground.
    #[error("the optical axes of the two views do not meet in front of the cameras")]
    NoTarget,
    /// The DEM could not be built.
    #[error("orbital DEM: {0}")]
    Dem(#[from] orbital::OrbitalError),
    /// The layers could not be computed or written.
    #[error("map layers: {0}")]
    Layers(#[from] crate::layers::LayerError),
    /// The landmarks could not be found or written.
    #[error("landmarks: {0}")]
    Landmarks(#[from] crate::landmarks::LandmarkError),
    /// A file could not be written.
    #[error("writing {path}: {reason}")]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// A map built before could not be read back.
    #[error("reading {path}: {reason}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// The DEM on disk is not the one the map was built with.
    #[error("{} has {}x{} posts, the map was built with {}x{}", path.display(), posts[0], posts[1], built[0], built[1])]
    Changed {
        /// The file.
        path: PathBuf,
        /// Its posts (width, height).
        posts: [usize; 2],
        /// The posts the map was built with.
        built: [usize; 2],
    },
}

/// What [`build_site_map`] made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SiteMapReport {
    /// The DEM pipeline's choices and counts.
    pub dem: OrbitalReport,
    /// The height range searched, metres.
    pub heights_m: [f64; 2],
    /// DEM size, posts.
    pub posts: [usize; 2],
    /// Share of the posts with a height.
    pub known_fraction: f64,
    /// Posts of each traversability class.
    pub traversability: ClassCounts,
    /// Craters found.
    pub craters: usize,
    /// Rocks found.
    pub rocks: usize,
    /// The files written, relative to the folder.
    pub files: Vec<String>,
}

/// The default height range of the search: [`DEFAULT_HALF_HEIGHT_RANGE_M`] either side
/// of the height where the optical axes meet (None when they do not meet in front).
pub fn default_heights(c1: &Camera, c2: &Camera) -> Option<[f64; 2]> {
    orbital::target_height_m(c1, c2).map(|t| [t - DEFAULT_HALF_HEIGHT_RANGE_M, t + DEFAULT_HALF_HEIGHT_RANGE_M])
}

/// The hillshade of a DEM as RGB (north up, row 0 the northern row; unknown posts
/// black): light from the north-west at 45 degrees, tinted by height from low (blue) to
/// high (red). The gradient at a post is the central difference, one-sided beside an
/// unknown post (flat when both neighbours are unknown), so a hole does not grow.
/// Returns (width, height, pixels).
pub fn hillshade_rgb(dem: &Dem) -> (usize, usize, Vec<u8>) {
    let (w, h) = (dem.width(), dem.height());
    let (lo, hi) = dem.min_max().unwrap_or((0.0, 1.0));
    let span = (hi - lo).max(1e-3);
    let s = dem.spacing();
    let light = [-0.5f64, 0.5, std::f64::consts::FRAC_1_SQRT_2];
    let mut rgb = vec![0u8; w * h * 3];
    for row in 0..h {
        // Picture rows run north to south.
        let img_row = h - 1 - row;
        for col in 0..w {
            let z = |c: usize, r: usize| dem.get(c.min(w - 1), r.min(h - 1)).unwrap_or(f32::NAN) as f64;
            let here = z(col, row);
            if here.is_nan() {
                continue;
            }
            // A neighbour that is unknown (or off the grid) is replaced by this post.
            let side = |c: usize, r: usize, steps: usize| {
                let v = z(c, r);
                if v.is_finite() { (v, steps) } else { (here, 0) }
            };
            let slope = |(a, da): (f64, usize), (b, db): (f64, usize)| {
                if da + db == 0 { 0.0 } else { (b - a) / ((da + db) as f64 * s) }
            };
            let gx = slope(
                side(col.saturating_sub(1), row, usize::from(col > 0)),
                side(col + 1, row, usize::from(col + 1 < w)),
            );
            let gy = slope(
                side(col, row.saturating_sub(1), usize::from(row > 0)),
                side(col, row + 1, usize::from(row + 1 < h)),
            );
            let n = (gx * gx + gy * gy + 1.0).sqrt();
            let shade = ((-gx * light[0] - gy * light[1] + light[2]) / n).clamp(0.0, 1.0);
            let k = (img_row * w + col) * 3;
            let tint = vap_vision::colour::rainbow(((here as f32 - lo) / span).clamp(0.0, 1.0));
            for c in 0..3 {
                rgb[k + c] = ((0.35 + 0.65 * shade) * tint[c] as f64).round().clamp(0.0, 255.0) as u8;
            }
        }
    }
    (w, h, rgb)
}

/// The site map in memory, as [`build_site_map`] wrote it: what the Earth station plans on.
#[derive(Debug, Clone)]
pub struct SiteMap {
    /// The orbital DEM (`dem.tif`).
    pub dem: Dem,
    /// Its layers (`layers/`), for the default rover.
    pub layers: Layers,
    /// What was made.
    pub report: SiteMapReport,
}

/// Builds the site map from the orbiter's two views and their camera models and writes
/// it into `dir` (created). `progress` hears each long step.
pub fn build_site_map(
    images: [&GrayImage; 2],
    cameras: [&Camera; 2],
    dir: &Path,
    progress: orbital::Progress<'_>,
) -> Result<SiteMap, SiteMapError> {
    let [c1, c2] = cameras;
    let heights_m = default_heights(c1, c2).ok_or(SiteMapError::NoTarget)?;
    let params = OrbitalParams::new(heights_m[0], heights_m[1]);
    let out = orbital::build_dem(images, cameras, &params, &mut *progress)?;
    let write_err = |path: &Path, e: &dyn std::fmt::Display| SiteMapError::Write {
        path: path.to_path_buf(),
        reason: e.to_string(),
    };
    std::fs::create_dir_all(dir).map_err(|e| write_err(dir, &e))?;
    let mut files = Vec::new();
    for (name, layer) in [("dem.tif", &out.dem), ("dem-count.tif", &out.count), ("dem-spread.tif", &out.spread_m)] {
        let path = dir.join(name);
        layer.write_geotiff(&path).map_err(|e| write_err(&path, &e))?;
        files.push(name.to_string());
    }
    let shade = dir.join("hillshade.png");
    let (w, h, rgb) = hillshade_rgb(&out.dem);
    vap_vision::io::write_rgb_png(&shade, w, h, &rgb).map_err(|e| write_err(&shade, &e))?;
    files.push("hillshade.png".into());

    progress("map layers");
    let layers = site_map_layers(&out.dem)?;
    layers.write(&dir.join("layers"))?;
    files.push("layers/".into());
    progress("landmarks");
    let mut landmarks = find_landmarks(&out.dem, &LandmarkParams::default())?;
    landmarks.add_image_positions(&[c1.clone(), c2.clone()]);
    landmarks.write(&dir.join("landmarks.json"))?;
    files.push("landmarks.json".into());

    let posts = out.dem.width() * out.dem.height();
    let report = SiteMapReport {
        heights_m,
        posts: [out.dem.width(), out.dem.height()],
        known_fraction: out.dem.known_count() as f64 / posts.max(1) as f64,
        traversability: layers.counts(),
        craters: landmarks.of_kind(LandmarkKind::Crater).count(),
        rocks: landmarks.of_kind(LandmarkKind::Rock).count(),
        dem: out.report,
        files,
    };
    Ok(SiteMap { dem: out.dem, layers, report })
}

/// The layers of a site map's DEM, as [`build_site_map`] computes them (for the
/// default rover).
pub fn site_map_layers(dem: &Dem) -> Result<Layers, crate::layers::LayerError> {
    compute_layers(dem, &TraversabilityParams::default())
}

/// A site map [`build_site_map`] wrote into `dir` before, read back with the build's
/// `report` (as the caller kept it): the DEM from its GeoTIFF (`dem.tif`, 32-bit
/// floats: the very heights that were planned on) and its layers computed again by
/// [`site_map_layers`]. A DEM missing, unreadable or not of the reported size is an
/// error naming the file.
pub fn reload_site_map(dir: &Path, report: SiteMapReport) -> Result<SiteMap, SiteMapError> {
    let path = dir.join("dem.tif");
    let read_err = |reason: String| SiteMapError::Read { path: path.clone(), reason };
    let dem = Dem::read_geotiff(&path).map_err(|e| read_err(e.to_string()))?;
    let posts = [dem.width(), dem.height()];
    if posts != report.posts {
        return Err(SiteMapError::Changed { path, posts, built: report.posts });
    }
    let layers = site_map_layers(&dem)?;
    Ok(SiteMap { dem, layers, report })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_hillshade_is_north_up_and_leaves_unknown_posts_black() {
        // Two rows: the southern row (row 0) known, the northern one unknown.
        let dem = Dem::from_heights(0.0, 0.0, 1.0, 3, 2, vec![1.0, 2.0, 3.0, f32::NAN, f32::NAN, f32::NAN]).unwrap();
        let (w, h, rgb) = hillshade_rgb(&dem);
        assert_eq!((w, h, rgb.len()), (3, 2, 18));
        // Picture row 0 is the north: unknown, black.
        assert!(rgb[..9].iter().all(|&v| v == 0), "{rgb:?}");
        // Picture row 1 is the south: known, lit.
        assert!(rgb[9..].chunks(3).all(|p| p.iter().any(|&v| v > 0)), "{rgb:?}");
    }
}
