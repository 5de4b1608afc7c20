//! Building the site map from the orbiter's pair, off the async runtime (the
//! caller runs [`build`] on a blocking thread): decode the two views and their
//! camera models, then `vap_mapping::site_map::build_site_map` into the run folder.

use std::path::Path;

use anyhow::Context as _;
use vap_geometry::Camera;
use vap_mapping::site_map::{SiteMap, build_site_map};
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

#[cfg(test)]
mod tests {
    use super::*;
    use vap_clock::MissionTime;
    use vap_protocol::ImageMeta;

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
