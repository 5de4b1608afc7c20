//! Disparity to depth and to 3D points, for a rectified pair.

use crate::image::FloatMap;

/// The geometry of a rectified pair, in pixels and metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RectifiedRig {
    /// Focal length of the rectified cameras, px.
    pub focal_px: f64,
    /// Distance between the two optical centres, metres.
    pub baseline_m: f64,
    /// Principal point of image 1, px.
    pub cx: f64,
    /// Principal point of image 1, px.
    pub cy: f64,
    /// Difference of the two principal points along the epipolar line (`cx2 - cx1` with
    /// the `x - d` convention; 0 when the rectification makes them equal), px.
    pub disparity_offset: f64,
}

impl RectifiedRig {
    /// Depth (metres along the optical axis) for disparity `d`: `f·B / (d + offset)`;
    /// `None` when the disparity is unknown or not in front of the cameras.
    pub fn depth(&self, d: f32) -> Option<f64> {
        let dd = d as f64 + self.disparity_offset;
        (d.is_finite() && dd > 0.0).then(|| self.focal_px * self.baseline_m / dd)
    }

    /// The point seen at pixel `(x, y)` of image 1 with disparity `d`, in the rectified
    /// image-1 camera frame (x right, y down, z forward), metres.
    pub fn camera_point(&self, x: f64, y: f64, d: f32) -> Option<[f64; 3]> {
        let z = self.depth(d)?;
        Some([(x - self.cx) * z / self.focal_px, (y - self.cy) * z / self.focal_px, z])
    }

    /// A depth map (NaN where the disparity is unknown or not positive).
    pub fn depth_map(&self, disparity: &FloatMap) -> FloatMap {
        FloatMap {
            width: disparity.width,
            height: disparity.height,
            data: disparity.data.iter().map(|&d| self.depth(d).map_or(f32::NAN, |z| z as f32)).collect(),
        }
    }

    /// All known points, with their pixel, in the rectified image-1 camera frame.
    pub fn camera_points(&self, disparity: &FloatMap) -> Vec<([usize; 2], [f64; 3])> {
        let mut out = Vec::new();
        for y in 0..disparity.height {
            for x in 0..disparity.width {
                if let Some(p) = self.camera_point(x as f64, y as f64, disparity.get(x, y)) {
                    out.push(([x, y], p));
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn triangulates() {
        // The paper's rig: 40 cm baseline; with f = 1000 px a point at 6 m has d = 66.7 px.
        let rig = RectifiedRig { focal_px: 1000.0, baseline_m: 0.4, cx: 256.0, cy: 256.0, disparity_offset: 0.0 };
        let d = (1000.0 * 0.4 / 6.0) as f32;
        assert!((rig.depth(d).unwrap() - 6.0).abs() < 1e-5);
        let p = rig.camera_point(356.0, 256.0, d).unwrap();
        assert!((p[0] - 0.6).abs() < 1e-5 && p[1].abs() < 1e-12);
        assert!(rig.depth(f32::NAN).is_none() && rig.depth(0.0).is_none());
        let mut m = FloatMap::filled(3, 2, d);
        m.set(0, 0, f32::NAN);
        assert_eq!(rig.camera_points(&m).len(), 5);
        assert!(rig.depth_map(&m).get(0, 0).is_nan());
    }
}
