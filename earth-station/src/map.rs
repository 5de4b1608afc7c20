//! Building the site map from the orbiter's pair, off the async runtime (the
//! caller runs [`build`] on a blocking thread): decode the two views and their
//! camera models, then `vap_mapping::site_map::build_site_map` into the run folder.
//! A restarted station [`reload`]s the map it had built from the run folder.

use std::path::Path;

use anyhow::Context as _;
#[cfg(test)]
use vap_dem::Dem;
use vap_geometry::Camera;
use vap_mapping::site_map::{SiteMap, SiteMapReport, build_site_map, reload_site_map};
use vap_vision::GrayImage;

use crate::core::OrbiterPair;

/// Decodes the pair and builds the site map into `dir`; a view that does not match
/// its camera, or a camera that does not parse, is an error naming the view.
pub fn build(pair: &OrbiterPair, dir: &Path) -> anyhow::Result<SiteMap> {
    let mut images = Vec::with_capacity(2);
    let mut cameras = Vec::with_capacity(2);
    for (meta, pixels) in &pair.views {
        let view = format!("orbiter view {} ({})", meta.view, meta.product_id);
        let image = GrayImage::from_vec(meta.width as usize, meta.height as usize, pixels.clone())
            .with_context(|| format!("{view}: {} pixel bytes for {}x{}", pixels.len(), meta.width, meta.height))?;
        anyhow::ensure!(!meta.camera_json.is_empty(), "{view} carries no camera model");
        let camera = Camera::from_json_str(&meta.camera_json).with_context(|| format!("{view}: its camera model"))?;
        images.push(image);
        cameras.push(camera);
    }
    let mut progress = |step: &str| tracing::info!(step, "site map");
    Ok(build_site_map([&images[0], &images[1]], [&cameras[0], &cameras[1]], dir, &mut progress)?)
}

/// The site map a station built before it restarted, from the run folder `dir`
/// and the build's `report` (as the store kept it): `vap_mapping::site_map::reload_site_map`
/// (the DEM read back, its layers computed again as the build did).
pub fn reload(dir: &Path, report: SiteMapReport) -> anyhow::Result<SiteMap> {
    reload_site_map(dir, report).context("reloading the site map")
}

/// A build's report for a site map over `dem` (tests: what `build_site_map` says of a DEM).
#[cfg(test)]
pub(crate) fn report_of(dem: &Dem) -> SiteMapReport {
    let dem_report = serde_json::json!({
        "gsd_m": 0.5, "convergence_deg": 20.0, "spacing_m": dem.spacing(), "window": 9, "refine_window": 11,
        "refine_sigma_px": 2.0, "foreshortening": 0.0, "disparities": [-10, 10], "footprint_px": 1,
        "matched_px": 1, "refined_px": 1, "gap_threshold_m": 0.5, "gap_rejected_px": 0,
        "speckle_rejected_px": 0, "points": 1, "median_gap_m": 0.1, "known_posts": dem.known_count(),
        "posts": dem.width() * dem.height()
    });
    SiteMapReport {
        dem: serde_json::from_value(dem_report).unwrap(),
        heights_m: [-80.0, 80.0],
        posts: [dem.width(), dem.height()],
        known_fraction: dem.known_count() as f64 / (dem.width() * dem.height()) as f64,
        traversability: Default::default(),
        craters: 0,
        rocks: 0,
        files: vec!["dem.tif".into()],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vap_clock::MissionTime;
    use vap_config::scenario::{EarthSection, Goal};
    use vap_mapping::layers::{TraversabilityParams, compute_layers};
    use vap_protocol::ImageMeta;

    /// 60 m x 40 m of gentle relief at 0.5 m posts, a hole of unknown posts in it.
    fn built_map(dir: &Path) -> SiteMap {
        let mut dem =
            Dem::from_fn(-10.0, -20.0, 0.5, 121, 81, |x, y| (0.02 * x + 0.3 * (0.2 * y).sin()) as f32).unwrap();
        for c in 90..95 {
            dem.set(c, 10, f32::NAN);
        }
        dem.write_geotiff(&dir.join("dem.tif")).unwrap();
        let layers = compute_layers(&dem, &TraversabilityParams::default()).unwrap();
        SiteMap { report: report_of(&dem), dem, layers }
    }

    /// The same grid and the same values, bit for bit (NaN, unknown, equal to NaN).
    fn same(a: &Dem, b: &Dem) -> bool {
        let bits = |d: &Dem| d.heights().iter().map(|h| h.to_bits()).collect::<Vec<_>>();
        (a.origin(), a.spacing(), a.width(), a.height()) == (b.origin(), b.spacing(), b.width(), b.height())
            && bits(a) == bits(b)
    }

    #[test]
    fn a_reloaded_site_map_is_the_one_built_and_plans_the_same_program() {
        let dir = tempfile::tempdir().unwrap();
        let built = built_map(dir.path());
        let again = reload(dir.path(), built.report.clone()).unwrap();
        assert!(same(&again.dem, &built.dem), "the very heights (unknown ones too), origin and spacing");
        assert!(built.dem.heights().iter().any(|h| h.is_nan()), "the test's DEM has unknown posts");
        assert_eq!(again.layers.traversability, built.layers.traversability);
        for (a, b) in [
            (&again.layers.slope_deg, &built.layers.slope_deg),
            (&again.layers.roughness_m, &built.layers.roughness_m),
            (&again.layers.step_m, &built.layers.step_m),
            (&again.layers.gradient[0], &built.layers.gradient[0]),
            (&again.layers.gradient[1], &built.layers.gradient[1]),
        ] {
            assert!(same(a, b), "a layer differs");
        }
        assert_eq!(again.report, built.report);
        let goals = vec![Goal {
            at: [30.0, 5.0],
            name: Some("a".into()),
            experiment: None,
            experiment_s: 60.0,
            transmit_bytes: 0,
            worksite_bytes: 0,
        }];
        let earth = EarthSection { goals, ..EarthSection::default() };
        let plan = |m: &SiteMap| {
            crate::planning::plan_program(&m.dem, &m.layers, [0.0, 0.0], &earth, &earth.routes).unwrap().program
        };
        assert_eq!(plan(&again), plan(&built));
    }

    #[test]
    fn a_missing_or_different_dem_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let built = built_map(dir.path());
        let mut report = built.report.clone();
        report.posts = [120, 81];
        let e = reload(dir.path(), report).unwrap_err();
        assert!(format!("{e:#}").contains("dem.tif has 121x81 posts") && format!("{e:#}").contains("120x81"), "{e:#}");
        std::fs::remove_file(dir.path().join("dem.tif")).unwrap();
        let e = reload(dir.path(), built.report).unwrap_err();
        assert!(format!("{e:#}").contains("dem.tif"), "{e:#}");
    }

    fn view(view: u8, width: u32, camera_json: &str) -> (ImageMeta, Vec<u8>) {
        let meta = ImageMeta {
            product_id: format!("orbiter-1-view{view}"),
            view,
            width,
            height: 4,
            gsd_m: 0.5,
            acquired: MissionTime(0),
            camera_json: camera_json.into(),
        };
        (meta, vec![0; 16])
    }

    #[test]
    fn a_damaged_pair_is_an_error_naming_the_view() {
        let dir = std::env::temp_dir();
        let e = build(&OrbiterPair { views: [view(1, 5, ""), view(2, 4, "")] }, &dir).unwrap_err();
        assert!(format!("{e:#}").contains("orbiter view 1"), "{e:#}");
        let e = build(&OrbiterPair { views: [view(1, 4, ""), view(2, 4, "")] }, &dir).unwrap_err();
        assert!(format!("{e:#}").contains("orbiter view 1") && format!("{e:#}").contains("no camera"), "{e:#}");
        let e = build(&OrbiterPair { views: [view(1, 4, "{}"), view(2, 4, "{}")] }, &dir).unwrap_err();
        assert!(format!("{e:#}").contains("its camera model"), "{e:#}");
    }
}
