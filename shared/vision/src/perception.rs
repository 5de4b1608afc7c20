//! The perception pipeline from raw views: what `vap rectify` runs on files and the rover
//! runs on board, on images and cameras in memory.
//!
//! - [`rectify_views`]: two or three raw views (a camera and its grey image each) rectified
//!   together ([`Rectification::from_cameras`], [`RectifyMaps`]): the rectified images,
//!   their valid-pixel masks, the maps, the geometry file.
//! - [`rectify_and_match_trinocular`]: three raw views rectified with the paper's shared
//!   reference vectors, then matched 1-2 along rows and 1-3 along columns and fused
//!   ([`match_trinocular`]), inside the valid pixels of rectified image 1.
//! - [`rectified_truth`]: a true depth of raw image 1 brought into rectified image 1, to
//!   score a depth map against.

use vap_geometry::nalgebra::Point2;
use vap_geometry::{Camera, GeometryFile, Rectification, RectifyMaps, ReferenceChoice};

use crate::error::VisionError;
use crate::image::{FloatMap, GrayImage};
use crate::trinocular::{TrinocularDepth, TrinocularParams, match_trinocular};

/// Raw views rectified together; everything in camera order.
#[derive(Debug, Clone)]
pub struct RectifiedViews {
    /// The rectification of the rig.
    pub rectification: Rectification,
    /// Its resampling maps.
    pub maps: RectifyMaps,
    /// The rectified images (all of the rectified size).
    pub images: Vec<GrayImage>,
    /// Their valid-pixel masks: 255 where the rectified pixel has a source in the raw
    /// image, 0 elsewhere (the image is 0 there).
    pub masks: Vec<GrayImage>,
}

impl RectifiedViews {
    /// What `geometry.json` holds for these views ([`GeometryFile::new`]).
    pub fn geometry_file(&self) -> Result<GeometryFile, VisionError> {
        Ok(GeometryFile::new(&self.rectification, &self.maps)?)
    }
}

/// Rectifies two raw views (binocular) or three (trinocular with `choice`): image `i` is
/// seen by camera `i`, one image per camera, each of its camera's size.
pub fn rectify_views(
    cameras: &[Camera],
    images: &[GrayImage],
    choice: ReferenceChoice,
) -> Result<RectifiedViews, VisionError> {
    if cameras.len() != images.len() {
        return Err(VisionError::ViewCount { cameras: cameras.len(), images: images.len() });
    }
    for (i, (c, img)) in cameras.iter().zip(images).enumerate() {
        let (width, height) = (c.width() as usize, c.height() as usize);
        if (img.width, img.height) != (width, height) {
            return Err(VisionError::SizeMismatch {
                what: format!("image {} (seen by camera {})", i + 1, i + 1),
                a_width: img.width,
                a_height: img.height,
                b_width: width,
                b_height: height,
            });
        }
    }
    let rectification = Rectification::from_cameras(cameras, choice)?;
    let maps = RectifyMaps::new(&rectification)?;
    let srcs: Vec<&[u8]> = images.iter().map(|i| i.data.as_slice()).collect();
    let (w, h) = (rectification.width() as usize, rectification.height() as usize);
    let images =
        maps.remap_u8(&srcs)?.into_iter().map(|d| GrayImage::from_vec(w, h, d)).collect::<Result<Vec<_>, _>>()?;
    let masks = maps.maps.iter().map(|m| GrayImage::from_vec(w, h, m.mask().to_vec())).collect::<Result<_, _>>()?;
    Ok(RectifiedViews { rectification, maps, images, masks })
}

/// Three raw views rectified and matched: the views and the depths.
#[derive(Debug, Clone)]
pub struct TrinocularViews {
    /// The views rectified with the shared reference vectors.
    pub views: RectifiedViews,
    /// The depths, in camera 1's rectified frame.
    pub depth: TrinocularDepth,
}

/// Rectifies three raw views with the paper's shared reference vectors (camera 2 beside
/// camera 1, camera 3 above or below it) and matches them ([`match_trinocular`], only
/// inside the valid pixels of rectified image 1).
pub fn rectify_and_match_trinocular(
    cameras: &[Camera; 3],
    images: &[GrayImage; 3],
    params: &TrinocularParams,
) -> Result<TrinocularViews, VisionError> {
    let views = rectify_views(cameras, images, ReferenceChoice::Shared)?;
    let [i1, i2, i3] = [&views.images[0], &views.images[1], &views.images[2]];
    let geometry = views.rectification.geometry();
    let depth = match_trinocular([i1, i2, i3], Some(&views.masks[0]), &geometry, params)?;
    Ok(TrinocularViews { views, depth })
}

/// The true depth of raw image 1 (along its optical axis, NaN, infinite or non-positive =
/// unknown) brought into rectified image 1: for each rectified pixel, the raw pixel it
/// samples, the truth there (nearest pixel), the 3D point on that ray, and its depth along
/// the rectification normal. NaN where there is none.
pub fn rectified_truth(rect: &Rectification, raw_depth: &FloatMap) -> Result<FloatMap, VisionError> {
    let cam = rect.original(1)?;
    let (width, height) = (cam.width() as usize, cam.height() as usize);
    if (raw_depth.width, raw_depth.height) != (width, height) {
        return Err(VisionError::SizeMismatch {
            what: "the true depth of raw image 1 (camera 1's size)".into(),
            a_width: raw_depth.width,
            a_height: raw_depth.height,
            b_width: width,
            b_height: height,
        });
    }
    let (w, h) = (rect.width() as usize, rect.height() as usize);
    let (c1, n) = (cam.centre_world(), rect.normal());
    let mut out = FloatMap::filled(w, h, f32::NAN);
    for y in 0..h {
        for x in 0..w {
            let Some(s) = rect.source_pixel(1, Point2::new(x as f64, y as f64))? else { continue };
            let (u, v) = (s.x.round(), s.y.round());
            if u < 0.0 || v < 0.0 || u >= raw_depth.width as f64 || v >= raw_depth.height as f64 {
                continue;
            }
            let z = raw_depth.get(u as usize, v as usize);
            if !(z.is_finite() && z > 0.0) {
                continue;
            }
            if let Some(p) = cam.unproject_at_depth(s, z as f64) {
                out.set(x, y, n.dot(&(p - c1)) as f32);
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trinocular::OcclusionScene;
    use vap_geometry::rectify::l_rig;

    #[test]
    fn an_ideal_rig_rectifies_to_itself() {
        let cams = l_rig(64, 80.0, 0.4).unwrap();
        let images: Vec<GrayImage> =
            (0..3).map(|i| GrayImage::from_fn(64, 64, |x, y| ((x * 7 + y * 13 + i * 5) % 251) as u8)).collect();
        let views = rectify_views(&cams, &images, ReferenceChoice::Shared).unwrap();
        assert_eq!(views.images, images);
        assert!(views.masks.iter().all(|m| m.data.iter().all(|&v| v == 255)));
        let file = views.geometry_file().unwrap();
        assert!((file.geometry.baseline_12_m - 0.4).abs() < 1e-12);
        assert!((file.geometry.baseline_13_m.unwrap() - 0.4).abs() < 1e-12);
        assert!((file.geometry.focal_px - 80.0).abs() < 1e-12);
        // Two views: binocular.
        let two = rectify_views(&cams[..2], &images[..2], ReferenceChoice::Shared).unwrap();
        assert_eq!((two.images.len(), two.geometry_file().unwrap().geometry.baseline_13_m), (2, None));
    }

    #[test]
    fn bad_views_are_named() {
        let cams = l_rig(64, 80.0, 0.4).unwrap();
        let images = vec![GrayImage::filled(64, 64, 9); 3];
        let e = rectify_views(&cams, &images[..2], ReferenceChoice::Shared).unwrap_err();
        assert!(e.to_string().contains("3 cameras but 2 images: give one image per camera"), "{e}");
        let mut wrong = images.clone();
        wrong[1] = GrayImage::filled(32, 64, 9);
        let e = rectify_views(&cams, &wrong, ReferenceChoice::Shared).unwrap_err();
        assert!(e.to_string().contains("image 2 (seen by camera 2) is 32x64 but 64x64"), "{e}");
        let e = rectify_views(&cams[..1], &images[..1], ReferenceChoice::Shared).unwrap_err();
        assert!(e.to_string().contains("need 2 or 3 cameras, got 1"), "{e}");
    }

    #[test]
    fn truth_follows_the_rectification() {
        use vap_geometry::nalgebra::{Isometry3, UnitQuaternion, Vector3};
        let scene = OcclusionScene { size: 64, focal_px: 80.0, ..Default::default() };
        let (_, depth) = scene.render();
        let cams = l_rig(64, 80.0, 0.4).unwrap();
        // Ideal rig: the rectification is the identity and so is the truth.
        let rect = Rectification::from_cameras(&cams, ReferenceChoice::Shared).unwrap();
        let t = rectified_truth(&rect, &depth).unwrap();
        for (a, b) in t.data.iter().zip(&depth.data) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
        // Camera 1 turned by 5 degrees about its y axis: the rectified depth of a pixel is
        // the depth along the rectified normal of the 3D point it samples.
        let turned = cams[0].with_pose(Isometry3::from_parts(
            cams[0].world_from_camera().translation,
            UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0873, 0.0)),
        ));
        let rig = [turned.clone(), cams[1].clone(), cams[2].clone()];
        let rect = Rectification::from_cameras(&rig, ReferenceChoice::Shared).unwrap();
        let flat = FloatMap::filled(64, 64, 5.0);
        let t = rectified_truth(&rect, &flat).unwrap();
        let p = Point2::new(32.0, 32.0);
        let s = rect.source_pixel(1, p).unwrap().unwrap();
        let x = turned.unproject_at_depth(s, 5.0).unwrap();
        let want = rect.normal().dot(&(x - turned.centre_world())) as f32;
        assert!((t.get(32, 32) - want).abs() < 0.05, "{} vs {want}", t.get(32, 32));
        let e = rectified_truth(&rect, &FloatMap::filled(8, 8, 1.0)).unwrap_err();
        assert!(e.to_string().contains("true depth of raw image 1"), "{e}");
    }

    #[test]
    fn real_navcam_frame_through_a_tilted_distorted_rig() {
        use vap_geometry::nalgebra::{Isometry3, UnitQuaternion, Vector3};
        let Some(dir) = crate::data::stereo_data_or_skip() else { return };
        let path = dir.join("msl_navcam_sol1431/NLB_524534514EDR_F0562034NCAM00280M_.jpeg");
        let raw = crate::io::read_gray(&path).unwrap();
        assert_eq!((raw.width, raw.height), (1024, 1024));
        let cams = l_rig(1024, 1562.0, 0.4).unwrap();
        let tilts =
            [Vector3::new(0.01, 0.03, -0.01), Vector3::new(-0.02, -0.04, 0.02), Vector3::new(0.03, 0.02, 0.015)];
        let d = vap_geometry::Distortion { k1: -0.08, k2: 0.01, p1: 0.0005, p2: -0.0003, k3: 0.0 };
        let cams: Vec<Camera> = cams
            .iter()
            .zip(tilts)
            .map(|(c, t)| {
                let pose =
                    Isometry3::from_parts(c.world_from_camera().translation, UnitQuaternion::from_scaled_axis(t));
                Camera::new(1024, 1024, *c.intrinsics(), pose, Some(d)).unwrap()
            })
            .collect();
        let views = rectify_views(&cams, &[raw.clone(), raw.clone(), raw.clone()], ReferenceChoice::Shared).unwrap();
        let (rect, maps) = (&views.rectification, &views.maps);
        let at = |x: usize, y: usize| raw.data[y * 1024 + x] as f64;
        let (mut checked, mut worst) = (0usize, 0.0f64);
        for (i, img) in views.images.iter().enumerate() {
            let mask = &views.masks[i].data;
            let valid = maps.maps[i].valid_count() as f64 / (1024.0 * 1024.0);
            assert!(valid > 0.85, "image {}: {valid} valid", i + 1);
            for y in (0..1024).step_by(5) {
                for x in (0..1024).step_by(3) {
                    if mask[y * 1024 + x] == 0 {
                        continue;
                    }
                    let s = rect.source_pixel(i + 1, Point2::new(x as f64, y as f64)).unwrap().unwrap();
                    let (ix, iy) = ((s.x as usize).min(1022), (s.y as usize).min(1022));
                    let (fx, fy) = (s.x - ix as f64, s.y - iy as f64);
                    let top = at(ix, iy) * (1.0 - fx) + at(ix + 1, iy) * fx;
                    let bottom = at(ix, iy + 1) * (1.0 - fx) + at(ix + 1, iy + 1) * fx;
                    let want = top * (1.0 - fy) + bottom * fy;
                    worst = worst.max((img.data[y * 1024 + x] as f64 - want).abs());
                    checked += 1;
                }
            }
        }
        println!(
            "Navcam frame: {checked} rectified pixels checked, worst difference from exact bilinear {worst:.2} grey levels"
        );
        assert!(worst <= 2.0, "{worst}");
    }

    #[test]
    fn trinocular_from_raw_views() {
        let scene = OcclusionScene::standard();
        let (images, truth) = scene.render();
        let cams = l_rig(scene.size as u32, scene.focal_px, scene.baseline_m).unwrap();
        let params = TrinocularParams { min_depth_m: 2.0, max_depth_m: 20.0, ..TrinocularParams::default() };
        let out = rectify_and_match_trinocular(&cams, &images, &params).unwrap();
        let s = out.depth.stats;
        assert!(s.density_fused > s.density_12 + 0.02, "{s:?}");
        assert!((out.depth.depth.get(128, 128) - 3.0).abs() < 0.05, "{}", out.depth.depth.get(128, 128));
        // The ideal rig's rectification is the identity: the same depths as matching the
        // rendered (already rectified) views directly.
        let direct = match_trinocular([&images[0], &images[1], &images[2]], None, &scene.geometry(), &params).unwrap();
        let (a, b) = (out.depth.stats, direct.stats);
        assert!((a.density_fused - b.density_fused).abs() < 1e-3 && (a.both - b.both).abs() < 1e-3, "{a:?} vs {b:?}");
        let t = rectified_truth(&out.views.rectification, &truth).unwrap();
        assert_eq!(t.data.iter().filter(|v| v.is_nan()).count(), 0);
    }
}
