//! The DEM grid type: the simulator's truth export and the map pipeline
//! (`vap-mapping`) use it today; the Earth station and the rover come to it
//! through `vap-mapping` (issues 10-13). It depends on nothing of the project,
//! so every segment can share it.
//!
//! A [`Dem`] is a regular grid of height posts in a local metric site frame
//! (x east, y north, z up, metres). Post `(col, row)` sits at
//! `x = origin_x + col * spacing`, `y = origin_y + row * spacing`: row 0 is the
//! *southern* row, so rows run with +y. Heights are `f32`, with `NaN` meaning
//! unknown (not observed).
//!
//! Heights are sampled bilinearly between posts; slope, roll and pitch come from
//! the bilinear gradient. GeoTIFF I/O writes 32-bit float samples with the
//! GeoTIFF tags (ModelPixelScale, ModelTiepoint, GeoKeyDirectory) and GDAL's
//! nodata tag so that GDAL and QGIS place the grid; the file's first row is the
//! northern one, as GIS tools expect, and [`Dem::read_geotiff`] turns it back.

use std::fs::File;
use std::io::{BufReader, BufWriter, Seek, Write};
use std::path::Path;

use serde::{Deserialize, Serialize};
use tiff::decoder::{Decoder, DecodingResult};
use tiff::encoder::{TiffEncoder, colortype::Gray32Float};
use tiff::tags::Tag;

/// Errors of DEM construction and I/O.
#[derive(Debug, thiserror::Error)]
pub enum DemError {
    /// The post spacing is not a finite positive number.
    #[error("DEM spacing must be finite and > 0, got {0}")]
    BadSpacing(f64),
    /// The origin is not finite.
    #[error("DEM origin must be finite, got ({0}, {1})")]
    BadOrigin(f64, f64),
    /// A grid dimension is zero.
    #[error("DEM size must be at least 1x1 posts, got {width}x{height}")]
    EmptyGrid {
        /// Posts per row.
        width: usize,
        /// Rows.
        height: usize,
    },
    /// The height buffer does not hold width * height values.
    #[error("DEM height buffer holds {got} values, expected {width}x{height} = {}", width * height)]
    SizeMismatch {
        /// Posts per row.
        width: usize,
        /// Rows.
        height: usize,
        /// Values given.
        got: usize,
    },
    /// File I/O failed.
    #[error("DEM file {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The TIFF encoder or decoder failed.
    #[error("GeoTIFF: {0}")]
    Tiff(#[from] tiff::TiffError),
    /// A GeoTIFF tag the reader needs is missing or malformed.
    #[error("GeoTIFF: tag {tag} is missing or malformed ({detail})")]
    BadTag {
        /// The tag name.
        tag: &'static str,
        /// What is wrong.
        detail: String,
    },
    /// The file holds something other than one band of 32-bit floats.
    #[error("GeoTIFF: unsupported sample type {0} (expected one band of 32-bit float)")]
    UnsupportedSamples(String),
}

/// A regular grid of height posts; see the crate documentation for the frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Dem {
    origin_x: f64,
    origin_y: f64,
    spacing: f64,
    width: usize,
    height: usize,
    heights: Vec<f32>,
}

/// GeoKey ids (GeoTIFF 1.1, section 7).
mod geokey {
    pub const GT_MODEL_TYPE: u16 = 1024;
    pub const GT_RASTER_TYPE: u16 = 1025;
    pub const GT_CITATION: u16 = 1026;
    pub const PROJECTED_CS_TYPE: u16 = 3072;
    pub const PROJ_LINEAR_UNITS: u16 = 3076;
    pub const MODEL_TYPE_PROJECTED: u16 = 1;
    pub const RASTER_PIXEL_IS_AREA: u16 = 1;
    pub const USER_DEFINED: u16 = 32767;
    pub const LINEAR_METER: u16 = 9001;
}

/// The citation written in the GeoKeyDirectory: the CRS is the site's local frame.
pub const GEOTIFF_CITATION: &str = "VAP Mars local site frame: x east, y north, metres";

impl Dem {
    /// A grid of `width` x `height` posts, all unknown (NaN).
    pub fn new(origin_x: f64, origin_y: f64, spacing: f64, width: usize, height: usize) -> Result<Self, DemError> {
        Self::from_heights(origin_x, origin_y, spacing, width, height, vec![f32::NAN; width.saturating_mul(height)])
    }

    /// A grid from its heights, row-major with row 0 the southern row.
    pub fn from_heights(
        origin_x: f64,
        origin_y: f64,
        spacing: f64,
        width: usize,
        height: usize,
        heights: Vec<f32>,
    ) -> Result<Self, DemError> {
        if !(spacing.is_finite() && spacing > 0.0) {
            return Err(DemError::BadSpacing(spacing));
        }
        if !(origin_x.is_finite() && origin_y.is_finite()) {
            return Err(DemError::BadOrigin(origin_x, origin_y));
        }
        if width == 0 || height == 0 {
            return Err(DemError::EmptyGrid { width, height });
        }
        if heights.len() != width * height {
            return Err(DemError::SizeMismatch { width, height, got: heights.len() });
        }
        Ok(Self { origin_x, origin_y, spacing, width, height, heights })
    }

    /// A grid filled by evaluating `f(x, y)` at every post.
    pub fn from_fn(
        origin_x: f64,
        origin_y: f64,
        spacing: f64,
        width: usize,
        height: usize,
        mut f: impl FnMut(f64, f64) -> f32,
    ) -> Result<Self, DemError> {
        let mut dem = Self::new(origin_x, origin_y, spacing, width, height)?;
        for row in 0..height {
            for col in 0..width {
                let (x, y) = dem.post_xy(col, row);
                dem.heights[row * width + col] = f(x, y);
            }
        }
        Ok(dem)
    }

    /// Posts per row.
    pub fn width(&self) -> usize {
        self.width
    }
    /// Number of rows.
    pub fn height(&self) -> usize {
        self.height
    }
    /// Post spacing in metres.
    pub fn spacing(&self) -> f64 {
        self.spacing
    }
    /// Site-frame (x, y) of post (0, 0), the south-west post.
    pub fn origin(&self) -> (f64, f64) {
        (self.origin_x, self.origin_y)
    }
    /// The heights, row-major, row 0 southern.
    pub fn heights(&self) -> &[f32] {
        &self.heights
    }
    /// The heights, mutable.
    pub fn heights_mut(&mut self) -> &mut [f32] {
        &mut self.heights
    }
    /// The height of post (col, row), `None` outside the grid (NaN if unknown).
    pub fn get(&self, col: usize, row: usize) -> Option<f32> {
        (col < self.width && row < self.height).then(|| self.heights[row * self.width + col])
    }
    /// Sets the height of post (col, row); returns false outside the grid.
    pub fn set(&mut self, col: usize, row: usize, z: f32) -> bool {
        if col < self.width && row < self.height {
            self.heights[row * self.width + col] = z;
            true
        } else {
            false
        }
    }
    /// Site-frame (x, y) of post (col, row).
    pub fn post_xy(&self, col: usize, row: usize) -> (f64, f64) {
        (self.origin_x + col as f64 * self.spacing, self.origin_y + row as f64 * self.spacing)
    }
    /// Fractional grid coordinates (col, row) of a site point.
    pub fn grid_coords(&self, x: f64, y: f64) -> (f64, f64) {
        ((x - self.origin_x) / self.spacing, (y - self.origin_y) / self.spacing)
    }
    /// Number of known (non-NaN) posts.
    pub fn known_count(&self) -> usize {
        self.heights.iter().filter(|z| !z.is_nan()).count()
    }
    /// Minimum and maximum of the known heights, `None` if all unknown.
    pub fn min_max(&self) -> Option<(f32, f32)> {
        self.heights.iter().filter(|z| !z.is_nan()).fold(None, |acc, &z| match acc {
            None => Some((z, z)),
            Some((lo, hi)) => Some((lo.min(z), hi.max(z))),
        })
    }

    /// The cell holding (x, y) and the position inside it, `None` outside.
    fn cell(&self, x: f64, y: f64) -> Option<(usize, usize, f64, f64)> {
        let (gc, gr) = self.grid_coords(x, y);
        let max_c = (self.width - 1) as f64;
        let max_r = (self.height - 1) as f64;
        if !(gc >= 0.0 && gr >= 0.0 && gc <= max_c && gr <= max_r) {
            return None;
        }
        // On the last post, use the last cell (or the single post of a 1-wide grid).
        let c0 = (gc.floor() as usize).min(self.width.saturating_sub(2));
        let r0 = (gr.floor() as usize).min(self.height.saturating_sub(2));
        Some((c0, r0, gc - c0 as f64, gr - r0 as f64))
    }

    fn corners(&self, c0: usize, r0: usize) -> Option<[f64; 4]> {
        let c1 = (c0 + 1).min(self.width - 1);
        let r1 = (r0 + 1).min(self.height - 1);
        let z = [
            self.heights[r0 * self.width + c0],
            self.heights[r0 * self.width + c1],
            self.heights[r1 * self.width + c0],
            self.heights[r1 * self.width + c1],
        ];
        if z.iter().any(|v| v.is_nan()) {
            return None;
        }
        Some(z.map(f64::from))
    }

    /// Bilinear height at (x, y); `None` outside the grid or next to an unknown post.
    pub fn sample(&self, x: f64, y: f64) -> Option<f64> {
        let (c0, r0, u, v) = self.cell(x, y)?;
        let [z00, z10, z01, z11] = self.corners(c0, r0)?;
        Some(z00 * (1.0 - u) * (1.0 - v) + z10 * u * (1.0 - v) + z01 * (1.0 - u) * v + z11 * u * v)
    }

    /// Bicubic height at (x, y): Keys' cubic convolution (`a = -1/2`, Catmull-Rom) over
    /// the 4 x 4 posts around the point, which reproduces quadratic surfaces exactly where
    /// bilinear interpolation cuts the corners of curved ground (an error of
    /// `h^2 / 8` times the curvature at a cell's middle). The bilinear height where the
    /// 4 x 4 posts are not all known or leave the grid; `None` where that is `None` too.
    pub fn sample_cubic(&self, x: f64, y: f64) -> Option<f64> {
        let (c0, r0, u, v) = self.cell(x, y)?;
        if c0 == 0 || r0 == 0 || c0 + 2 >= self.width || r0 + 2 >= self.height {
            return self.sample(x, y);
        }
        let weights = |t: f64| {
            let (t2, t3) = (t * t, t * t * t);
            [
                0.5 * (-t3 + 2.0 * t2 - t),
                0.5 * (3.0 * t3 - 5.0 * t2 + 2.0),
                0.5 * (-3.0 * t3 + 4.0 * t2 + t),
                0.5 * (t3 - t2),
            ]
        };
        let (wu, wv) = (weights(u), weights(v));
        let mut z = 0.0;
        for (j, wj) in wv.iter().enumerate() {
            let row = (r0 + j - 1) * self.width + c0 - 1;
            let mut along = 0.0;
            for (i, wi) in wu.iter().enumerate() {
                let h = self.heights[row + i];
                if h.is_nan() {
                    return self.sample(x, y);
                }
                along += wi * f64::from(h);
            }
            z += wj * along;
        }
        Some(z)
    }

    /// Gradient (dz/dx, dz/dy) of the bilinear surface at (x, y).
    pub fn gradient(&self, x: f64, y: f64) -> Option<(f64, f64)> {
        let (c0, r0, u, v) = self.cell(x, y)?;
        let [z00, z10, z01, z11] = self.corners(c0, r0)?;
        let dzdu = (z10 - z00) * (1.0 - v) + (z11 - z01) * v;
        let dzdv = (z01 - z00) * (1.0 - u) + (z11 - z10) * u;
        Some((dzdu / self.spacing, dzdv / self.spacing))
    }

    /// Slope angle in degrees at (x, y).
    pub fn slope_deg(&self, x: f64, y: f64) -> Option<f64> {
        let (gx, gy) = self.gradient(x, y)?;
        Some(gx.hypot(gy).atan().to_degrees())
    }

    /// Roll and pitch (radians) of a vehicle at (x, y) heading `yaw` (radians from +x,
    /// counter-clockwise), if it lay on the local surface: pitch > 0 nose up, roll > 0
    /// left side up (a right-handed rotation about the forward axis).
    pub fn roll_pitch(&self, x: f64, y: f64, yaw: f64) -> Option<(f64, f64)> {
        let (gx, gy) = self.gradient(x, y)?;
        Some(roll_pitch_from_gradient(gx, gy, yaw))
    }

    /// Writes the grid as a 32-bit float GeoTIFF file.
    pub fn write_geotiff(&self, path: &Path) -> Result<(), DemError> {
        let io = |source| DemError::Io { path: path.display().to_string(), source };
        let file = File::create(path).map_err(io)?;
        let mut w = BufWriter::new(file);
        self.write_geotiff_to(&mut w)?;
        w.flush().map_err(io)
    }

    /// Writes the grid as a 32-bit float GeoTIFF to any seekable writer.
    pub fn write_geotiff_to<W: Write + Seek>(&self, w: &mut W) -> Result<(), DemError> {
        let mut enc = TiffEncoder::new(w)?;
        let mut image = enc.new_image::<Gray32Float>(self.width as u32, self.height as u32)?;
        let s = self.spacing;
        // Tie the top-left corner of the top-left pixel (the north-west post's cell).
        let top_y = self.origin_y + (self.height - 1) as f64 * s;
        let tiepoint = [0.0, 0.0, 0.0, self.origin_x - s / 2.0, top_y + s / 2.0, 0.0];
        let citation = format!("{GEOTIFF_CITATION}|");
        #[rustfmt::skip]
        let keys: [u16; 24] = [
            1, 1, 0, 5, // directory version 1, key revision 1.0, 5 keys
            geokey::GT_MODEL_TYPE, 0, 1, geokey::MODEL_TYPE_PROJECTED,
            geokey::GT_RASTER_TYPE, 0, 1, geokey::RASTER_PIXEL_IS_AREA,
            geokey::GT_CITATION, Tag::GeoAsciiParamsTag.to_u16(), citation.len() as u16, 0,
            geokey::PROJECTED_CS_TYPE, 0, 1, geokey::USER_DEFINED,
            geokey::PROJ_LINEAR_UNITS, 0, 1, geokey::LINEAR_METER,
        ];
        {
            let dir = image.encoder();
            dir.write_tag(Tag::ModelPixelScaleTag, &[s, s, 0.0][..])?;
            dir.write_tag(Tag::ModelTiepointTag, &tiepoint[..])?;
            dir.write_tag(Tag::GeoKeyDirectoryTag, &keys[..])?;
            dir.write_tag(Tag::GeoAsciiParamsTag, citation.as_str())?;
            dir.write_tag(Tag::GdalNodata, "nan")?;
        }
        image.rows_per_strip(64.min(self.height as u32))?;
        // File rows run north to south.
        let mut flipped = Vec::with_capacity(self.heights.len());
        for row in (0..self.height).rev() {
            flipped.extend_from_slice(&self.heights[row * self.width..(row + 1) * self.width]);
        }
        image.write_data(&flipped)?;
        Ok(())
    }

    /// Reads a single-band 32-bit float GeoTIFF with pixel scale and tiepoint tags
    /// (north-up, no rotation), as written by [`Dem::write_geotiff`] or GDAL.
    pub fn read_geotiff(path: &Path) -> Result<Self, DemError> {
        let file = File::open(path).map_err(|source| DemError::Io { path: path.display().to_string(), source })?;
        Self::read_geotiff_from(BufReader::new(file))
    }

    /// Reads a GeoTIFF DEM from any seekable reader.
    pub fn read_geotiff_from<R: std::io::Read + Seek>(r: R) -> Result<Self, DemError> {
        let mut dec = Decoder::new(r)?;
        let (w, h) = dec.dimensions()?;
        let (width, height) = (w as usize, h as usize);
        let scale = dec
            .find_tag(Tag::ModelPixelScaleTag)?
            .ok_or_else(|| bad_tag("ModelPixelScale", "absent"))?
            .into_f64_vec()?;
        let tie =
            dec.find_tag(Tag::ModelTiepointTag)?.ok_or_else(|| bad_tag("ModelTiepoint", "absent"))?.into_f64_vec()?;
        if scale.len() < 2 {
            return Err(bad_tag("ModelPixelScale", "fewer than 2 values"));
        }
        if tie.len() < 6 {
            return Err(bad_tag("ModelTiepoint", "fewer than 6 values"));
        }
        let (sx, sy) = (scale[0], scale[1]);
        if (sx - sy).abs() > 1e-9 * sx.abs().max(1.0) {
            return Err(bad_tag("ModelPixelScale", format!("non-square pixels {sx} x {sy} are not supported")));
        }
        let pixel_is_point = match dec.find_tag(Tag::GeoKeyDirectoryTag)? {
            Some(v) => {
                let keys = v.into_u16_vec()?;
                keys.chunks_exact(4).skip(1).any(|k| k[0] == geokey::GT_RASTER_TYPE && k[3] == 2)
            }
            None => return Err(bad_tag("GeoKeyDirectory", "absent")),
        };
        let data = match dec.read_image()? {
            DecodingResult::F32(v) => v,
            DecodingResult::F64(v) => v.into_iter().map(|z| z as f32).collect(),
            other => {
                return Err(DemError::UnsupportedSamples(format!("{other:?}").chars().take(12).collect()));
            }
        };
        if data.len() != width * height {
            return Err(DemError::UnsupportedSamples(format!("{} samples for {width}x{height} pixels", data.len())));
        }
        let nodata = dec
            .find_tag(Tag::GdalNodata)?
            .and_then(|v| v.into_string().ok())
            .and_then(|s| s.trim().trim_end_matches('\0').parse::<f32>().ok())
            .filter(|v| !v.is_nan());
        // Post of pixel (i, j) sits at the pixel centre (PixelIsArea) or on the tiepoint.
        let half = if pixel_is_point { 0.0 } else { 0.5 };
        let (ti, tj, tx, ty) = (tie[0], tie[1], tie[3], tie[4]);
        let origin_x = tx + (half - ti) * sx;
        let top_y = ty - (half - tj) * sy;
        let origin_y = top_y - (height as f64 - 1.0) * sy;
        let mut heights = Vec::with_capacity(data.len());
        for row in (0..height).rev() {
            heights.extend(
                data[row * width..(row + 1) * width].iter().map(|&z| if Some(z) == nodata { f32::NAN } else { z }),
            );
        }
        Self::from_heights(origin_x, origin_y, sx, width, height, heights)
    }
}

/// Roll and pitch (radians) of a plane of gradient (gx, gy) for heading `yaw`;
/// see [`Dem::roll_pitch`] for the signs.
pub fn roll_pitch_from_gradient(gx: f64, gy: f64, yaw: f64) -> (f64, f64) {
    let (s, c) = yaw.sin_cos();
    let along = gx * c + gy * s; // dz per metre forward
    let left = -gx * s + gy * c; // dz per metre to the left
    (left.atan(), along.atan())
}

fn bad_tag(tag: &'static str, detail: impl Into<String>) -> DemError {
    DemError::BadTag { tag, detail: detail.into() }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Cursor;

    #[test]
    fn bicubic_heights_reproduce_curved_ground_and_fall_back_to_bilinear() {
        // z = 0.1 x^2 - 0.05 x y + 0.2 y on 1 m posts: cubic convolution reproduces it
        // exactly inside; bilinear is off by h^2 / 8 times the curvature mid-cell.
        let f = |x: f64, y: f64| 0.1 * x * x - 0.05 * x * y + 0.2 * y;
        let mut dem =
            Dem::from_heights(0.0, 0.0, 1.0, 8, 8, (0..64).map(|k| f((k % 8) as f64, (k / 8) as f64) as f32).collect())
                .unwrap();
        for (x, y) in [(3.5, 3.5), (2.25, 4.75), (1.0, 1.0), (4.9, 2.1)] {
            let c = dem.sample_cubic(x, y).unwrap();
            assert!((c - f(x, y)).abs() < 1e-5, "({x}, {y}): {c} against {}", f(x, y));
        }
        let b = dem.sample(3.5, 3.5).unwrap();
        assert!((b - f(3.5, 3.5) - 0.1 * 2.0 / 8.0).abs() < 1e-5, "bilinear: {b}");
        // Next to the edge or to an unknown post: the bilinear height; outside: none.
        assert_eq!(dem.sample_cubic(0.5, 3.5), dem.sample(0.5, 3.5));
        dem.heights_mut()[5 * 8 + 5] = f32::NAN;
        assert_eq!(dem.sample_cubic(4.5, 3.5), dem.sample(4.5, 3.5));
        assert!(dem.sample_cubic(3.5, 3.5).is_some());
        assert_eq!(dem.sample_cubic(-0.5, 3.0), None);
        assert_eq!(dem.sample_cubic(5.5, 4.5), None, "next to the unknown post");
    }

    fn plane() -> Dem {
        // z = 0.1 x + 0.2 y + 3, posts every 0.5 m from (-10, 20).
        Dem::from_fn(-10.0, 20.0, 0.5, 41, 31, |x, y| (0.1 * x + 0.2 * y + 3.0) as f32).unwrap()
    }

    #[test]
    fn bilinear_is_exact_on_a_plane() {
        let d = plane();
        for &(x, y) in &[(-10.0, 20.0), (-3.3, 27.1), (10.0, 35.0), (0.0, 22.25)] {
            let z = d.sample(x, y).unwrap();
            assert!((z - (0.1 * x + 0.2 * y + 3.0)).abs() < 1e-4, "{x},{y}: {z}");
            let (gx, gy) = d.gradient(x, y).unwrap();
            assert!((gx - 0.1).abs() < 1e-4 && (gy - 0.2).abs() < 1e-4);
        }
        assert_eq!(d.sample(-10.01, 25.0), None);
        assert_eq!(d.sample(0.0, 35.01), None);
        let slope = d.slope_deg(0.0, 25.0).unwrap();
        assert!((slope - (0.05f64).sqrt().atan().to_degrees()).abs() < 1e-3);
    }

    #[test]
    fn unknown_posts_poison_only_their_cells() {
        let mut d = plane();
        d.set(10, 10, f32::NAN);
        let (x, y) = d.post_xy(10, 10);
        assert_eq!(d.sample(x + 0.1, y + 0.1), None);
        assert!(d.sample(x + 1.1, y + 1.1).is_some());
        assert_eq!(d.known_count(), 41 * 31 - 1);
    }

    #[test]
    fn roll_and_pitch_signs() {
        // Ground rising to the north (+y): heading north is nose up, heading east
        // has the left (north) side up.
        let (roll, pitch) = roll_pitch_from_gradient(0.0, 0.5, std::f64::consts::FRAC_PI_2);
        assert!((pitch - 0.5f64.atan()).abs() < 1e-12 && roll.abs() < 1e-12);
        let (roll, pitch) = roll_pitch_from_gradient(0.0, 0.5, 0.0);
        assert!((roll - 0.5f64.atan()).abs() < 1e-12 && pitch.abs() < 1e-12);
    }

    #[test]
    fn bad_grids_are_refused_with_the_reason() {
        assert!(matches!(Dem::new(0.0, 0.0, 0.0, 2, 2), Err(DemError::BadSpacing(_))));
        assert!(matches!(Dem::new(0.0, 0.0, 1.0, 0, 2), Err(DemError::EmptyGrid { .. })));
        let e = Dem::from_heights(0.0, 0.0, 1.0, 2, 2, vec![0.0; 3]).unwrap_err();
        assert!(e.to_string().contains("holds 3 values"), "{e}");
    }

    #[test]
    fn geotiff_round_trip_keeps_grid_heights_and_nan() {
        let mut d = plane();
        d.set(3, 4, f32::NAN);
        let mut buf = Cursor::new(Vec::new());
        d.write_geotiff_to(&mut buf).unwrap();
        buf.set_position(0);
        let back = Dem::read_geotiff_from(buf).unwrap();
        assert_eq!(back.width(), d.width());
        assert_eq!(back.height(), d.height());
        assert!((back.spacing() - 0.5).abs() < 1e-12);
        let (ox, oy) = back.origin();
        assert!((ox + 10.0).abs() < 1e-9 && (oy - 20.0).abs() < 1e-9, "{ox} {oy}");
        for (a, b) in d.heights().iter().zip(back.heights()) {
            assert!(a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()));
        }
    }

    #[test]
    fn geotiff_tags_are_present_and_north_up() {
        let d = plane();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("dem.tif");
        d.write_geotiff(&path).unwrap();
        let mut dec = Decoder::new(BufReader::new(File::open(&path).unwrap())).unwrap();
        assert_eq!(dec.get_tag_u16_vec(Tag::SampleFormat).unwrap(), vec![3], "IEEE float");
        assert_eq!(dec.get_tag_u16_vec(Tag::BitsPerSample).unwrap(), vec![32]);
        let scale = dec.get_tag_f64_vec(Tag::ModelPixelScaleTag).unwrap();
        assert_eq!(scale, vec![0.5, 0.5, 0.0]);
        let tie = dec.get_tag_f64_vec(Tag::ModelTiepointTag).unwrap();
        // Top-left corner: west edge -10.25, north edge 20 + 30 * 0.5 + 0.25.
        assert_eq!(tie, vec![0.0, 0.0, 0.0, -10.25, 35.25, 0.0]);
        let keys = dec.get_tag_u16_vec(Tag::GeoKeyDirectoryTag).unwrap();
        assert_eq!(&keys[..4], &[1, 1, 0, 5]);
        assert_eq!(keys.len(), 4 + 4 * 5);
        let ids: Vec<u16> = keys.chunks_exact(4).skip(1).map(|k| k[0]).collect();
        assert_eq!(ids, vec![1024, 1025, 1026, 3072, 3076]);
        let citation = dec.get_tag_ascii_string(Tag::GeoAsciiParamsTag).unwrap();
        assert!(citation.starts_with("VAP Mars"), "{citation}");
        // First file row is the northern one.
        let DecodingResult::F32(data) = dec.read_image().unwrap() else { panic!("not f32") };
        let north_west = d.get(0, d.height() - 1).unwrap();
        assert_eq!(data[0], north_west);
    }

    #[test]
    fn malformed_files_give_errors_not_panics() {
        let e = Dem::read_geotiff_from(Cursor::new(b"not a tiff at all".to_vec())).unwrap_err();
        assert!(matches!(e, DemError::Tiff(_)), "{e}");
        let e = Dem::read_geotiff(Path::new("/nonexistent/dem.tif")).unwrap_err();
        assert!(e.to_string().contains("/nonexistent/dem.tif"));
        // A plain float TIFF without GeoTIFF tags.
        let mut buf = Cursor::new(Vec::new());
        TiffEncoder::new(&mut buf).unwrap().write_image::<Gray32Float>(2, 2, &[0.0; 4]).unwrap();
        buf.set_position(0);
        let e = Dem::read_geotiff_from(buf).unwrap_err();
        assert!(e.to_string().contains("ModelPixelScale"), "{e}");
    }
}
