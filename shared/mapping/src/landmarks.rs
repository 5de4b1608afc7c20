//! Landmarks on a DEM: crater rims and the largest rocks, each with a position, size,
//! height and a descriptor a rover can match, written as a documented JSON file.
//!
//! - [`craters`]: template fit of a bowl with a raised rim (the crater's centre and
//!   rim-to-rim diameter).
//! - [`rocks`]: isolated local maxima above the local ground.
//!
//! [`find_landmarks`] runs both and gives a [`LandmarkFile`]; its `doc` field (the
//! constant [`LANDMARKS_DOC`]) states every field's meaning in the file itself.
//!
//! **Descriptor**: a normalised radial height profile, rotation invariant (the rover's
//! heading need not be known to match it) and scale-normalised: `descriptor[k]`, for
//! `k = 0..16`, is the mean height over 32 directions at radius
//! `k / 15 * descriptor_radius_m` from the landmark's centre, minus the mean height at
//! `descriptor_radius_m`, divided by the landmark's `size_m`. Means use known heights
//! only; a radius with none is `null`. `descriptor_radius_m` is 2 radii for a crater
//! (the reach of its ejecta) and 3 times `size_m` (at least the rock detector's ground
//! ring) for a rock.

pub mod craters;
pub mod rocks;

use std::path::Path;

use serde::{Deserialize, Serialize};
use vap_dem::Dem;
use vap_geometry::Camera;

use crate::layers::InputError;
pub use craters::{CraterFit, CraterParams, find_craters};
pub use rocks::{RockFit, RockParams, find_rocks};

/// The `format` field of a landmark file.
pub const LANDMARKS_FORMAT: &str = "vap-landmarks";
/// The `version` field of a landmark file this code writes and reads.
pub const LANDMARKS_VERSION: u32 = 1;
/// Samples of the radial descriptor.
pub const DESCRIPTOR_LEN: usize = 16;

/// The `doc` field written in every landmark file.
pub const LANDMARKS_DOC: &str = "Landmarks found on a DEM (vap map landmarks). Frame: the site frame, \
x east, y north, z up, metres. Each landmark: id (c0001.. craters, r0001.. rocks, best first), kind \
(crater | rock), x_m, y_m (crater: centre of the rim; rock: centroid of its part above half its \
height), z_m (DEM height at that point, bilinear; crater: its floor), size_m (crater: rim-to-rim \
diameter; rock: diameter of the disc of its area above half its height, at least one post), \
height_m (crater: rim crest above floor; rock: top above the local ground), score (crater: \
partial correlation of the crater template with the heights given a local plane and isotropic \
quadratic, 0..1; rock: least \
drop at the isolation distance over 8 directions as a fraction of its height, 0.5..1), \
descriptor_radius_m, descriptor (16 values: k = 0..15, the mean DEM height over 32 directions at \
radius k/15 * descriptor_radius_m minus the mean at descriptor_radius_m, divided by size_m; null \
where no height is known; rotation invariant), orbiter_px (when the orbiter pair was given: the \
landmark's pixel (u, v) in each orbiter view, null if outside). dem: the grid searched. params: \
the detectors' settings.";

/// Errors of landmark detection and files.
#[derive(Debug, thiserror::Error)]
pub enum LandmarkError {
    /// Bad DEM or parameter.
    #[error(transparent)]
    Input(#[from] InputError),
    /// The file could not be read or written.
    #[error("landmark file {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is not a landmark file this code reads.
    #[error("landmark file {path}: {detail}")]
    Format {
        /// The file.
        path: String,
        /// What is wrong.
        detail: String,
    },
}

/// What a landmark is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LandmarkKind {
    /// A crater (its rim).
    Crater,
    /// A rock.
    Rock,
}

/// One landmark; see [`LANDMARKS_DOC`] for the fields.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Landmark {
    /// `c0001`.. for craters, `r0001`.. for rocks.
    pub id: String,
    /// Crater or rock.
    pub kind: LandmarkKind,
    /// East, site frame, metres.
    pub x_m: f64,
    /// North, site frame, metres.
    pub y_m: f64,
    /// DEM height at (x, y), metres.
    pub z_m: f64,
    /// Diameter, metres.
    pub size_m: f64,
    /// Relief, metres.
    pub height_m: f64,
    /// Detector confidence.
    pub score: f64,
    /// Outer radius of the descriptor, metres.
    pub descriptor_radius_m: f64,
    /// The normalised radial height profile.
    pub descriptor: Vec<Option<f64>>,
    /// Pixel (u, v) in each orbiter view, when the pair was given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub orbiter_px: Option<Vec<Option<[f64; 2]>>>,
}

/// The grid the landmarks were searched on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DemInfo {
    /// x of the south-west post, metres.
    pub origin_x_m: f64,
    /// y of the south-west post, metres.
    pub origin_y_m: f64,
    /// Post spacing, metres.
    pub spacing_m: f64,
    /// Posts per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
}

/// The detectors' settings.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LandmarkParams {
    /// Crater detector.
    pub craters: CraterParams,
    /// Rock detector.
    pub rocks: RockParams,
}

/// A landmark file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LandmarkFile {
    /// Always [`LANDMARKS_FORMAT`].
    pub format: String,
    /// [`LANDMARKS_VERSION`].
    pub version: u32,
    /// The fields' documentation ([`LANDMARKS_DOC`]).
    pub doc: String,
    /// The grid searched.
    pub dem: DemInfo,
    /// The detectors' settings.
    pub params: LandmarkParams,
    /// Craters first (best score first), then rocks (highest first).
    pub landmarks: Vec<Landmark>,
}

/// The known height of post (col, row), `None` outside the grid or unknown.
pub(crate) fn known_post(dem: &Dem, col: i64, row: i64) -> Option<f64> {
    let (w, h) = (dem.width() as i64, dem.height() as i64);
    if col < 0 || row < 0 || col >= w || row >= h {
        return None;
    }
    let v = dem.heights()[(row * w + col) as usize];
    (!v.is_nan()).then_some(f64::from(v))
}

/// The radial descriptor at (x, y); see the module documentation.
pub fn radial_descriptor(dem: &Dem, x: f64, y: f64, radius_m: f64, size_m: f64) -> Vec<Option<f64>> {
    const DIRECTIONS: usize = 32;
    let ring = |r: f64| -> Option<f64> {
        let (mut sum, mut n) = (0.0, 0);
        for k in 0..DIRECTIONS {
            let a = k as f64 * std::f64::consts::TAU / DIRECTIONS as f64;
            if let Some(z) = dem.sample(x + r * a.cos(), y + r * a.sin()) {
                sum += z;
                n += 1;
            }
        }
        (n > 0).then(|| sum / n as f64)
    };
    let outer = ring(radius_m);
    (0..DESCRIPTOR_LEN)
        .map(|k| {
            let r = k as f64 / (DESCRIPTOR_LEN - 1) as f64 * radius_m;
            Some((ring(r)? - outer?) / size_m)
        })
        .collect()
}

/// Finds the craters and rocks of `dem` and builds the landmark file.
///
/// Errors: bad parameters (named), a DEM with no known post.
pub fn find_landmarks(dem: &Dem, params: &LandmarkParams) -> Result<LandmarkFile, LandmarkError> {
    let craters = find_craters(dem, &params.craters)?;
    let rocks = find_rocks(dem, &params.rocks)?;
    let z_at = |x: f64, y: f64| dem.sample(x, y).unwrap_or(f64::NAN);
    let mut landmarks = Vec::with_capacity(craters.len() + rocks.len());
    for (i, c) in craters.iter().enumerate() {
        let radius = c.diameter_m;
        landmarks.push(Landmark {
            id: format!("c{:04}", i + 1),
            kind: LandmarkKind::Crater,
            x_m: c.x_m,
            y_m: c.y_m,
            z_m: z_at(c.x_m, c.y_m),
            size_m: c.diameter_m,
            height_m: c.relief_m(&params.craters),
            score: c.score,
            descriptor_radius_m: radius,
            descriptor: radial_descriptor(dem, c.x_m, c.y_m, radius, c.diameter_m),
            orbiter_px: None,
        });
    }
    let ring = params.rocks.ring_outer_m.max(4.0 * dem.spacing());
    for (i, r) in rocks.iter().enumerate() {
        let radius = (3.0 * r.size_m).max(ring);
        landmarks.push(Landmark {
            id: format!("r{:04}", i + 1),
            kind: LandmarkKind::Rock,
            x_m: r.x_m,
            y_m: r.y_m,
            z_m: z_at(r.x_m, r.y_m),
            size_m: r.size_m,
            height_m: r.height_m,
            score: r.isolation,
            descriptor_radius_m: radius,
            descriptor: radial_descriptor(dem, r.x_m, r.y_m, radius, r.size_m),
            orbiter_px: None,
        });
    }
    let (ox, oy) = dem.origin();
    Ok(LandmarkFile {
        format: LANDMARKS_FORMAT.to_string(),
        version: LANDMARKS_VERSION,
        doc: LANDMARKS_DOC.to_string(),
        dem: DemInfo {
            origin_x_m: ox,
            origin_y_m: oy,
            spacing_m: dem.spacing(),
            width: dem.width(),
            height: dem.height(),
        },
        params: params.clone(),
        landmarks,
    })
}

impl LandmarkFile {
    /// Sets every landmark's pixel position in each of `cameras` (the orbiter's views);
    /// `None` where a landmark projects outside a view or has no known height.
    pub fn add_image_positions(&mut self, cameras: &[Camera]) {
        for l in &mut self.landmarks {
            let p = nalgebra::Point3::new(l.x_m, l.y_m, l.z_m);
            let px = cameras
                .iter()
                .map(|cam| {
                    let uv = cam.project(&p).filter(|_| l.z_m.is_finite())?;
                    let inside = uv.x >= 0.0 && uv.y >= 0.0 && uv.x < cam.width() as f64 && uv.y < cam.height() as f64;
                    inside.then_some([uv.x, uv.y])
                })
                .collect();
            l.orbiter_px = Some(px);
        }
    }

    /// Landmarks of one kind.
    pub fn of_kind(&self, kind: LandmarkKind) -> impl Iterator<Item = &Landmark> {
        self.landmarks.iter().filter(move |l| l.kind == kind)
    }

    /// Writes the file as pretty JSON.
    pub fn write(&self, path: &Path) -> Result<(), LandmarkError> {
        let text = serde_json::to_string_pretty(self).expect("landmarks serialise") + "\n";
        std::fs::write(path, text).map_err(|source| LandmarkError::Io { path: path.display().to_string(), source })
    }

    /// Reads a landmark file, refusing another format or version.
    pub fn read(path: &Path) -> Result<Self, LandmarkError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| LandmarkError::Io { path: p.clone(), source })?;
        let file: Self = serde_json::from_str(&text)
            .map_err(|e| LandmarkError::Format { path: p.clone(), detail: e.to_string() })?;
        if file.format != LANDMARKS_FORMAT || file.version != LANDMARKS_VERSION {
            return Err(LandmarkError::Format {
                path: p,
                detail: format!(
                    "format {:?} version {} (expected {LANDMARKS_FORMAT:?} version {LANDMARKS_VERSION})",
                    file.format, file.version
                ),
            });
        }
        Ok(file)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One crater of the template's shape (D = 16 m, fresh) and one rock, on a plane.
    fn scene() -> (Dem, CraterParams) {
        let p = CraterParams::default();
        let dem = Dem::from_fn(-40.0, -40.0, 0.5, 161, 161, |x, y| {
            let mut z = 0.04 * x + 0.02 * y;
            z += 16.0 * p.template((x + 10.0).hypot(y - 5.0) / 8.0);
            let q = ((x - 20.0).powi(2) + (y + 20.0).powi(2)) / 1.0;
            if q < 1.0 {
                z += 0.9 * (1.0 - q);
            }
            z as f32
        })
        .unwrap();
        (dem, p)
    }

    #[test]
    fn a_crater_and_a_rock_with_their_descriptors_round_trip() {
        let (dem, p) = scene();
        let file = find_landmarks(&dem, &LandmarkParams::default()).unwrap();
        let craters: Vec<_> = file.of_kind(LandmarkKind::Crater).collect();
        let rocks: Vec<_> = file.of_kind(LandmarkKind::Rock).collect();
        assert_eq!((craters.len(), rocks.len()), (1, 1), "{:?}", file.landmarks);
        let c = craters[0];
        assert_eq!(c.id, "c0001");
        assert!((c.x_m + 10.0).abs() < 0.2 && (c.y_m - 5.0).abs() < 0.2, "{c:?}");
        assert!((c.size_m - 16.0).abs() < 0.5, "{c:?}");
        // Rim crest above floor: 0.18 D = 2.88 m.
        assert!((c.height_m - 0.18 * 16.0).abs() < 0.2, "{c:?}");
        // The descriptor is the template's profile over the plane (a plane's ring mean
        // is its centre height): at the centre (t(0) - t(2)) = -0.15 per unit D, at the
        // rim 0.03.
        assert_eq!(c.descriptor.len(), DESCRIPTOR_LEN);
        let d0 = c.descriptor[0].unwrap();
        assert!((d0 + 0.15).abs() < 0.01, "{d0}");
        let rim = c.descriptor.iter().flatten().cloned().fold(f64::NEG_INFINITY, f64::max);
        assert!((rim - p.rim_ratio).abs() < 0.01, "{rim}");
        let r = rocks[0];
        assert!((r.x_m - 20.0).abs() < 1e-6 && (r.y_m + 20.0).abs() < 1e-6, "{r:?}");
        assert!((r.height_m - 0.9).abs() < 1e-3, "{r:?}");
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("landmarks.json");
        file.write(&path).unwrap();
        let back = LandmarkFile::read(&path).unwrap();
        // serde_json's float printing round-trips to within an ulp or so.
        assert_eq!(
            (&back.format, back.version, &back.dem, &back.params),
            (&file.format, file.version, &file.dem, &file.params)
        );
        assert_eq!(back.landmarks.len(), file.landmarks.len());
        for (a, b) in back.landmarks.iter().zip(&file.landmarks) {
            assert_eq!((&a.id, a.kind), (&b.id, b.kind));
            assert!((a.x_m - b.x_m).abs() < 1e-12 && (a.size_m - b.size_m).abs() < 1e-12);
            assert_eq!(a.descriptor.len(), b.descriptor.len());
        }
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.contains("\"doc\": \"Landmarks found on a DEM"), "{}", &text[..200]);
    }

    #[test]
    fn unknown_heights_leave_null_descriptor_samples_and_bad_files_are_named() {
        let (mut dem, _) = scene();
        // An all-NaN DEM is refused, naming it.
        let empty = Dem::new(0.0, 0.0, 1.0, 50, 50).unwrap();
        let e = find_landmarks(&empty, &LandmarkParams::default()).unwrap_err();
        assert!(e.to_string().contains("no known height"), "{e}");
        // Unknown ring: the outer mean is unknown, so every sample is null.
        for row in 0..dem.height() {
            for col in 0..dem.width() {
                let (x, y) = dem.post_xy(col, row);
                if ((x + 10.0).hypot(y - 5.0) - 16.0).abs() < 1.5 {
                    dem.set(col, row, f32::NAN);
                }
            }
        }
        let d = radial_descriptor(&dem, -10.0, 5.0, 16.0, 16.0);
        assert!(d.iter().all(Option::is_none), "{d:?}");
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("other.json");
        std::fs::write(&path, r#"{"format": "other"}"#).unwrap();
        let e = LandmarkFile::read(&path).unwrap_err();
        assert!(e.to_string().contains("other.json"), "{e}");
        let e = find_landmarks(
            &dem,
            &LandmarkParams { rocks: RockParams { min_height_m: -1.0, ..RockParams::default() }, ..Default::default() },
        )
        .unwrap_err();
        assert!(e.to_string().contains("rocks.min_height_m"), "{e}");
    }
}
