//! The orbital DEM: heights from the orbiter's stereo pair and its two camera models.
//!
//! The pipeline ([`build_dem`]), each step with the project's own types:
//!
//! 1. **Checks.** Each image has its camera's size; the views overlap (some ground of
//!    image 1, at mid height of the searched range, is inside image 2).
//! 2. **Rectification** ([`Rectification::binocular_centred_on_each`]): the plane parallel
//!    to the baseline, each image centred on its own centre (both views converge on the
//!    target from 12 km: centred on average they would both leave the frame). Rows of the
//!    two rectified images are epipolar lines.
//! 3. **Search range and window, from the cameras and the height range.** Rectified
//!    image-1 pixels on a 33x33 grid are cast to the ground at the lowest and highest
//!    height searched and projected into rectified image 2: the disparities span the
//!    search range (plus one pixel each way). The same grid at mid height gives the
//!    foreshortening `delta`, the largest change of disparity per pixel of a horizontal
//!    ground (the rectified plane is tilted from the ground, and so are slopes); the
//!    window is the largest odd `w` with `delta * (w - 1) / 2 <= 0.25 px` (a quarter
//!    pixel of misregistration at the window's edge), within 5..=11.
//! 4. **Correlation** ([`vap_vision::match_pair`]): C4 (ZNCC) by default, the paper's
//!    left-right validation at 1 px, parabolic sub-pixel, against image 2 resampled along
//!    its rows so that mid-height ground has disparity 0 (`MidPlane`: the tilt of the
//!    rectified plane leaves the search, and the disparities convert back exactly). The
//!    search covers the disparities a match at half resolution over the whole height
//!    range validated (`present_disparities`: the site's relief rather than the height
//!    range). Pixels whose window (in either image) touches the outside of the rectified
//!    footprint are dropped.
//! 5. **Refinement** ([`Refinement::Affine`], the default): least-squares matching of
//!    each window with an affine warp of image 2 and a gain and offset (see [`lsm`]),
//!    which knows that the window is foreshortened. The affine warp takes the
//!    foreshortening that limited the correlation window, so the refinement affords a wider
//!    one, which averages more texture (sand): Gaussian weights of standard deviation the
//!    correlation window's half-width (4 px after 9x9), truncated at two of them (17x17).
//!    Measured on the 512x512 test pair at 1 m posts (default sun / low sun, RMSE and
//!    median): uniform 9x9 0.126 / - and 0.061 / -; uniform 13x13 0.114 / 0.114 and
//!    0.054 / 0.058; Gaussian 4 px in 17x17 0.110 / 0.110 and 0.051 / 0.055; Gaussian 5.5 px
//!    in 17x17 0.114 / 0.115; Gaussian 6 px in 21x21 0.124 / 0.125 (figures of the
//!    per-window Gauss-Newton; the dense solution of all windows at once that replaced it
//!    gives 0.108 / 0.109 and 0.051 / 0.056 with the 17x17 Gaussian). It also measures the
//!    shift across the epipolar line, which the ray gap then shows. [`Refinement::Parabola`] keeps the
//!    matcher's parabola (rays then meet exactly: the gap is zero up to rounding).
//! 6. **Triangulation**: the rays of both rectified pixels (rectified cameras,
//!    [`Rectification::rectified_camera`]), their closest points' midpoint, and the gap
//!    between them (metres) kept as a quality measure (positions kept as `f32` offsets
//!    from a ground point at the image centre).
//! 7. **Outliers**: points whose ray gap exceeds `gap_factor` (3) times the gap's 75th
//!    percentile (with a floor of 1 % of a ground pixel, below which rays are as good as
//!    coplanar), then small isolated components of the disparity map (4-connected,
//!    neighbours within 1 px of disparity) of fewer than `min_component_px` pixels
//!    (default: one window's area).
//! 8. **Rasterisation** into a [`Dem`] at `spacing_m` (default 2 x the ground sample
//!    distance), posts at integer multiples of the spacing: each post takes the points in
//!    its cell (`+- spacing / 2`), fits a plane `z = a + b dx + c dy` by least squares
//!    and keeps `a`, its height at the post (the mean when fewer than 3 points or a
//!    degenerate spread); the layers `count` (points per post) and `spread_m` (standard
//!    deviation of the points' heights) sit beside it. Posts without points stay NaN;
//!    the optional [`OrbitalDem::filled`] layer is a separate grid, never the DEM.
//!
//! Frames: the site frame of the camera files (x east, y north, z up, metres). Heights
//! are the z of the triangulated points.

pub mod eval;
pub mod lsm;
mod raster;

use nalgebra::{Point2, Point3, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use vap_dem::{Dem, DemError};
use vap_geometry::{Camera, Rectification, RectifyError, RectifyMaps};
use vap_vision::speckle::remove_small_components;
use vap_vision::{Criterion, Direction, FloatMap, GrayImage, MatchParams, VisionError};

pub use raster::{fill_gaps, fill_gaps_near};

/// Errors of the orbital DEM pipeline, each naming the problem.
#[derive(Debug, thiserror::Error)]
pub enum OrbitalError {
    /// An image does not have its camera's size.
    #[error("image {view} is {width}x{height} pixels but its camera is {camera_width}x{camera_height}")]
    ImageSize {
        /// 1 or 2.
        view: usize,
        /// Image width.
        width: usize,
        /// Image height.
        height: usize,
        /// Camera width.
        camera_width: u32,
        /// Camera height.
        camera_height: u32,
    },
    /// The two views see no common ground.
    #[error(
        "the views do not overlap: none of image 1's ground at {height_m:.1} m (mid height of the search) is inside image 2"
    )]
    NoOverlap {
        /// The height tested.
        height_m: f64,
    },
    /// A parameter is out of range.
    #[error("{name}: {reason}")]
    Parameter {
        /// The parameter.
        name: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// Rectification failed.
    #[error("rectification: {0}")]
    Rectify(#[from] RectifyError),
    /// Matching failed.
    #[error("matching: {0}")]
    Vision(#[from] VisionError),
    /// A grid could not be built.
    #[error("DEM: {0}")]
    Dem(#[from] DemError),
    /// A camera file is missing or malformed.
    #[error("{0}")]
    Camera(#[from] vap_geometry::CameraError),
    /// An image file is missing or cannot be decoded.
    #[error("image file {path}: {reason}")]
    Image {
        /// The file.
        path: String,
        /// What went wrong.
        reason: String,
    },
    /// Nothing survived: the DEM would be all NaN.
    #[error("no height could be measured: {0}")]
    Empty(String),
}

fn parameter(name: &'static str, reason: impl Into<String>) -> OrbitalError {
    OrbitalError::Parameter { name, reason: reason.into() }
}

/// How the correlator's disparities are refined.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Refinement {
    /// The matcher's parabola through the best score and its neighbours.
    Parabola,
    /// Least-squares matching with an affine warp of image 2 (see [`lsm`]).
    Affine,
}

/// Parameters of [`build_dem`]; `OrbitalParams::new(min, max)` has the defaults.
#[derive(Debug, Clone, PartialEq)]
pub struct OrbitalParams {
    /// Lowest ground height searched, metres (site frame z).
    pub min_height_m: f64,
    /// Highest ground height searched, metres.
    pub max_height_m: f64,
    /// DEM post spacing, metres; `None`: twice the ground sample distance.
    pub spacing_m: Option<f64>,
    /// Correlation criterion (C4 by default).
    pub criterion: Criterion,
    /// Window side; `None`: derived from the foreshortening (module documentation).
    pub window: Option<usize>,
    /// Standard deviation of the least-squares refinement's Gaussian weights, pixels (0:
    /// uniform); `None`: the correlation window's half-width.
    pub refine_sigma_px: Option<f64>,
    /// Window side of the least-squares refinement; `None`: the Gaussian truncated at two
    /// standard deviations, `2 round(2 sigma) + 1`.
    pub refine_window: Option<usize>,
    /// Gauss-Newton iterations of the least-squares refinement, 1 to
    /// [`lsm::MAX_ITERATIONS`] (default [`lsm::ITERATIONS`]).
    pub refine_iterations: usize,
    /// Left-right validation tolerance, pixels.
    pub tolerance_px: f32,
    /// Sub-pixel refinement.
    pub refinement: Refinement,
    /// Points whose ray gap exceeds this many times the gap's 75th percentile are dropped.
    pub gap_factor: f64,
    /// Components of the disparity map smaller than this are dropped; `None`: the window's
    /// area.
    pub min_component_px: Option<usize>,
    /// Also compute the [`OrbitalDem::filled`] layer.
    pub fill: bool,
    /// Worker threads for the correlator (0: all).
    pub threads: usize,
}

impl OrbitalParams {
    /// The defaults for a height range.
    pub fn new(min_height_m: f64, max_height_m: f64) -> Self {
        Self {
            min_height_m,
            max_height_m,
            spacing_m: None,
            criterion: Criterion::C4Zncc,
            window: None,
            refine_sigma_px: None,
            refine_window: None,
            refine_iterations: lsm::ITERATIONS,
            tolerance_px: 1.0,
            refinement: Refinement::Affine,
            gap_factor: 3.0,
            min_component_px: None,
            fill: false,
            threads: 0,
        }
    }
}

/// What the pipeline chose and how many pixels each step kept.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OrbitalReport {
    /// Ground sample distance of rectified image 1 at its centre, metres.
    pub gsd_m: f64,
    /// Convergence angle of the optical axes, degrees.
    pub convergence_deg: f64,
    /// Post spacing used, metres.
    pub spacing_m: f64,
    /// Window side used by the correlator.
    pub window: usize,
    /// Window side used by the least-squares refinement.
    pub refine_window: usize,
    /// Gaussian weights' standard deviation of the refinement, pixels.
    pub refine_sigma_px: f64,
    /// Gauss-Newton iterations of the refinement (0 in reports written before it: 2).
    #[serde(default)]
    pub refine_iterations: usize,
    /// Foreshortening of horizontal ground, pixels of disparity per pixel.
    pub foreshortening: f64,
    /// Disparity range of the height range over the image (matcher convention,
    /// `a2 = a1 - d`).
    pub disparities: [i32; 2],
    /// Disparity range the correlator searched at each pixel, about the disparity of
    /// mid-height ground (image 2 resampled along its rows so that this ground has
    /// disparity 0: the tilt of the rectified plane is taken out of the search); `[0, 0]`
    /// in reports written before it.
    #[serde(default)]
    pub searched_disparities: [i32; 2],
    /// Pixels of rectified image 1 inside both footprints (windows included).
    pub footprint_px: usize,
    /// Pixels validated by the correlator (within the footprint).
    pub matched_px: usize,
    /// Pixels kept by the refinement (converged, inside the images).
    pub refined_px: usize,
    /// Ray-gap threshold, metres.
    pub gap_threshold_m: f64,
    /// Pixels dropped by the ray gap.
    pub gap_rejected_px: usize,
    /// Pixels dropped as small isolated components.
    pub speckle_rejected_px: usize,
    /// Points rasterised.
    pub points: usize,
    /// Median ray gap of the kept points, metres.
    pub median_gap_m: f64,
    /// DEM posts with a height.
    pub known_posts: usize,
    /// DEM posts.
    pub posts: usize,
}

/// The orbital DEM and its layers (all on the same grid).
#[derive(Debug, Clone)]
pub struct OrbitalDem {
    /// Heights, metres; NaN where no point fell.
    pub dem: Dem,
    /// Points per post (0 where none).
    pub count: Dem,
    /// Standard deviation of the points' heights per post, metres (NaN below 2 points).
    pub spread_m: Dem,
    /// With [`OrbitalParams::fill`]: the DEM with its gaps filled by [`fill_gaps`]
    /// (marked as filled: a separate layer, never the DEM itself).
    pub filled: Option<Dem>,
    /// What was chosen and kept.
    pub report: OrbitalReport,
}

/// One triangulated point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundPoint {
    /// Site frame, metres.
    pub position: Point3<f64>,
    /// Distance between the two rays, metres.
    pub gap_m: f64,
}

/// Progress of the long steps, for a caller that wants to show it.
pub type Progress<'a> = &'a mut dyn FnMut(&str);

/// Ground point of a ray on the horizontal plane `z = h`.
fn ray_at_height(cam: &Camera, pixel: Point2<f64>, h: f64) -> Option<Point3<f64>> {
    let ray = cam.unproject(pixel)?;
    if ray.direction.z.abs() < 1e-12 {
        return None;
    }
    let t = (h - ray.origin.z) / ray.direction.z;
    (t > 0.0).then(|| ray.at(t))
}

/// Midpoint of the closest points of two rays and their distance.
pub fn triangulate(c1: &Camera, p1: Point2<f64>, c2: &Camera, p2: Point2<f64>) -> Option<GroundPoint> {
    let (r1, r2) = (c1.unproject(p1)?, c2.unproject(p2)?);
    midpoint(r1.origin, r1.direction, r2.origin, r2.direction)
}

/// Midpoint and gap of the rays `o1 + s d1`, `o2 + t d2` (`s, t > 0`; directions of any
/// length).
fn midpoint(o1: Point3<f64>, d1: Vector3<f64>, o2: Point3<f64>, d2: Vector3<f64>) -> Option<GroundPoint> {
    let w0 = o1 - o2;
    let (a, b, c) = (d1.dot(&d1), d1.dot(&d2), d2.dot(&d2));
    let denom = a * c - b * b;
    if denom.abs() < 1e-15 * a * c {
        return None;
    }
    let (d, e) = (d1.dot(&w0), d2.dot(&w0));
    let s = (b * e - c * d) / denom;
    let t = (a * e - b * d) / denom;
    if s <= 0.0 || t <= 0.0 {
        return None;
    }
    let (q1, q2) = (o1 + d1 * s, o2 + d2 * t);
    Some(GroundPoint { position: Point3::from((q1.coords + q2.coords) * 0.5), gap_m: (q1 - q2).norm() })
}

/// The search geometry of a rectified pair: disparity range, foreshortening, and the
/// disparity of horizontal ground at mid height as a plane of the pixel.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Search {
    /// The disparities of the height range (matcher convention), over the whole image.
    disparities: [i32; 2],
    foreshortening: f64,
    /// Mid-height ground's disparity, `a + b x + c y` (least squares over the grid).
    plane: MidPlane,
    /// The disparities searched once image 2 is resampled by [`MidPlane`]
    /// (`plane.flatten`): what is left of the height range per pixel.
    flat_disparities: [i32; 2],
}

/// The disparity of horizontal ground at the middle of the searched heights, a plane of
/// rectified image 1's pixel: `d(x, y) = a + b x + c y`. The rectified plane is tilted
/// from the ground (9 deg on the orbiter's pair), so that disparity alone spans about
/// 110 px over a 2048 px image. Image 2 resampled along its rows at
/// `x2 = (1 - b) x' - a - c y` ([`MidPlane::flatten`]) puts that ground at disparity 0
/// everywhere: the correlator then searches the height range only, and its disparities
/// `d'` convert back exactly ([`MidPlane::unflatten`]). Rows stay epipolar lines.
#[derive(Debug, Clone, Copy, PartialEq)]
struct MidPlane {
    a: f64,
    b: f64,
    c: f64,
}

impl MidPlane {
    /// Least-squares plane through `(x, y, d)` samples; `None` when degenerate.
    fn fit(samples: &[(f64, f64, f64)]) -> Option<Self> {
        let mut ata = nalgebra::Matrix3::<f64>::zeros();
        let mut atb = nalgebra::Vector3::<f64>::zeros();
        for &(x, y, d) in samples {
            let row = nalgebra::Vector3::new(1.0, x, y);
            ata += row * row.transpose();
            atb += row * d;
        }
        let s = ata.lu().solve(&atb)?;
        (s.iter().all(|v| v.is_finite()) && s[1] < 0.5).then(|| Self { a: s[0], b: s[1], c: s[2] })
    }

    /// Column of image 2 that column `x'` of the flattened image shows on row `y`.
    fn source_x(&self, xf: f64, y: f64) -> f64 {
        (1.0 - self.b) * xf - self.a - self.c * y
    }

    /// Column of the flattened image showing column `x2` of image 2 on row `y`.
    fn flat_x(&self, x2: f64, y: f64) -> f64 {
        (x2 + self.a + self.c * y) / (1.0 - self.b)
    }

    /// Image 2 resampled along its rows (linear interpolation) so that mid-height ground
    /// has disparity 0; 0 outside image 2.
    fn flatten(&self, r2: &GrayImage) -> GrayImage {
        let (w, h) = (r2.width, r2.height);
        if w < 2 {
            return r2.clone();
        }
        let mut out = vec![0u8; w * h];
        out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
            let src = &r2.data[y * w..(y + 1) * w];
            for (x, o) in row.iter_mut().enumerate() {
                let xs = self.source_x(x as f64, y as f64);
                if xs >= 0.0 && xs <= (w - 1) as f64 {
                    let i = (xs as usize).min(w - 2);
                    let f = (xs - i as f64) as f32;
                    let v = f32::from(src[i]) * (1.0 - f) + f32::from(src[i + 1]) * f;
                    *o = (v + 0.5) as u8;
                }
            }
        });
        GrayImage { width: w, height: h, data: out }
    }

    /// The disparity in image 2 of a disparity `df` found against the flattened image at
    /// pixel `(x, y)` of image 1: `x - x2` with `x2 = source_x(x - df, y)`.
    fn unflatten(&self, x: f64, y: f64, df: f64) -> f64 {
        x - self.source_x(x - df, y)
    }
}

fn search_geometry(rect: &Rectification, rc1: &Camera, mask1: &[u8], lo: f64, hi: f64) -> Option<Search> {
    let (w, h) = (rect.width() as usize, rect.height() as usize);
    let n = 33;
    let mid = 0.5 * (lo + hi);
    let project = |p: Point2<f64>, z: f64| -> Option<Point2<f64>> {
        let g = ray_at_height(rc1, p, z)?;
        rect.project(2, &g).ok()
    };
    let disparity = |p: Point2<f64>, z: f64| project(p, z).map(|q| p.x - q.x);
    let (mut dmin, mut dmax, mut delta) = (f64::INFINITY, f64::NEG_INFINITY, 0.0f64);
    let mut grid = Vec::new();
    let mut mids = Vec::new();
    for j in 0..n {
        for i in 0..n {
            let x = ((w - 1) * i / (n - 1)) as f64;
            let y = ((h - 1) * j / (n - 1)) as f64;
            if mask1[y as usize * w + x as usize] == 0 {
                continue;
            }
            let p = Point2::new(x, y);
            grid.push(p);
            for z in [lo, hi] {
                if let Some(d) = disparity(p, z) {
                    dmin = dmin.min(d);
                    dmax = dmax.max(d);
                }
            }
            if let (Some(d0), Some(dx), Some(dy)) =
                (disparity(p, mid), disparity(Point2::new(x + 1.0, y), mid), disparity(Point2::new(x, y + 1.0), mid))
            {
                delta = delta.max((dx - d0).abs()).max((dy - d0).abs());
                mids.push((x, y, d0));
            }
        }
    }
    let plane = MidPlane::fit(&mids)?;
    // The flattened search: `d' = x - flat_x(x2, y)` over the grid at both heights.
    let (mut fmin, mut fmax) = (f64::INFINITY, f64::NEG_INFINITY);
    for &p in &grid {
        for z in [lo, hi] {
            if let Some(q) = project(p, z) {
                let df = p.x - plane.flat_x(q.x, p.y);
                fmin = fmin.min(df);
                fmax = fmax.max(df);
            }
        }
    }
    if !(dmin <= dmax && fmin <= fmax) {
        return None;
    }
    Some(Search {
        disparities: [dmin.floor() as i32 - 1, dmax.ceil() as i32 + 1],
        foreshortening: delta,
        plane,
        flat_disparities: [fmin.floor() as i32 - 1, fmax.ceil() as i32 + 1],
    })
}

/// Share of the half-resolution matches left out at each end of their disparities (a
/// few mismatches spread over the whole range).
const PRESENT_TAIL: f64 = 2e-4;
/// Pixels of disparity added each side of the half-resolution range (its integer
/// disparities are 2 px apart at full resolution).
const PRESENT_MARGIN_PX: i32 = 4;
/// Half-resolution pixels of disparity added each side of the quarter-resolution range
/// (its integers are 2 apart, and its window smooths the relief twice as much).
const QUARTER_MARGIN_PX: i32 = 4;

/// The disparities present in the pair (about mid-height ground, within `range`): the
/// pair matched at half resolution, its validated disparities but the [`PRESENT_TAIL`] at
/// each end, doubled, plus [`PRESENT_MARGIN_PX`]. The full-resolution search then covers
/// the heights the site has rather than the whole height range. The half-resolution
/// search itself covers what a match at quarter resolution over all of `range` found the
/// same way (plus [`QUARTER_MARGIN_PX`]): an eighth of the work of the half resolution
/// over `range`, which the half resolution then searches over about a third of it. `range`
/// itself when the half-resolution images are smaller than two windows or too few of
/// their pixels match (the half-resolution range likewise for the quarter).
fn present_disparities(
    r1: &GrayImage,
    flat2: &GrayImage,
    window: usize,
    range: [i32; 2],
    params: &OrbitalParams,
) -> Result<[i32; 2], OrbitalError> {
    let (h1, h2) = (r1.halved(), flat2.halved());
    let halve = |[a, b]: [i32; 2]| [a.div_euclid(2) - 1, (b + 1).div_euclid(2) + 1];
    let half = halve(range);
    let half = match validated_disparities(&h1.halved(), &h2.halved(), window, halve(half), params)? {
        Some([a, b]) => [(2 * a - QUARTER_MARGIN_PX).max(half[0]), (2 * b + QUARTER_MARGIN_PX).min(half[1])],
        None => half,
    };
    Ok(match validated_disparities(&h1, &h2, window, half, params)? {
        Some([a, b]) => [(2 * a - PRESENT_MARGIN_PX).max(range[0]), (2 * b + PRESENT_MARGIN_PX).min(range[1])],
        None => range,
    })
}

/// The validated disparities of a pair searched over `[lo, hi]`, but the [`PRESENT_TAIL`]
/// at each end; `None` when the images are smaller than two windows or fewer than 1 % of
/// their pixels match.
fn validated_disparities(
    i1: &GrayImage,
    i2: &GrayImage,
    window: usize,
    [lo, hi]: [i32; 2],
    params: &OrbitalParams,
) -> Result<Option<[i32; 2]>, OrbitalError> {
    if i1.width < 2 * window || i1.height < 2 * window {
        return Ok(None);
    }
    let mp = MatchParams {
        criterion: params.criterion,
        window,
        min_disparity: lo,
        max_disparity: hi,
        tolerance: Some(params.tolerance_px),
        subpixel: false,
        direction: Direction::Horizontal,
        threads: params.threads,
        ..MatchParams::default()
    };
    let m = vap_vision::match_pair(i1, i2, &mp)?;
    let mut hist = vec![0usize; (hi - lo + 1) as usize];
    for d in m.disparity.data.iter().filter(|d| d.is_finite()) {
        hist[((d.round() as i32 - lo).clamp(0, hi - lo)) as usize] += 1;
    }
    let total: usize = hist.iter().sum();
    if total * 100 < i1.width * i1.height {
        return Ok(None);
    }
    let cut = (PRESENT_TAIL * total as f64) as usize;
    fn end<'a>(bins: impl Iterator<Item = (usize, &'a usize)>, cut: usize) -> i32 {
        let mut sum = 0;
        bins.into_iter()
            .find(|(_, n)| {
                sum += **n;
                sum > cut
            })
            .map_or(0, |(k, _)| k as i32)
    }
    Ok(Some([lo + end(hist.iter().enumerate(), cut), lo + end(hist.iter().enumerate().rev(), cut)]))
}

/// The window for a foreshortening: the largest odd side with a quarter pixel of
/// misregistration at its edge, within 5..=11.
pub fn window_for_foreshortening(delta: f64) -> usize {
    let half = if delta > 0.0 { (0.25 / delta).floor().min(5.0) as usize } else { 5 };
    2 * half.clamp(2, 5) + 1
}

/// `ok[i]` is true when the `w x w` window centred on pixel `i` lies where `mask` is
/// non-zero (and inside the image). Rows in parallel: each row's count of outside pixels
/// over `w` columns, then the sum of `w` such rows.
fn window_inside(mask: &[u8], width: usize, height: usize, w: usize) -> Vec<bool> {
    let r = w / 2;
    let mut ok = vec![false; width * height];
    if width < 2 * r + 1 || height < 2 * r + 1 {
        return ok;
    }
    let mut along = vec![0u16; width * height];
    along.par_chunks_mut(width).zip(mask.par_chunks(width)).for_each(|(out, m)| {
        let bad = |x: usize| u16::from(m[x] == 0);
        let mut run: u16 = (0..2 * r + 1).map(bad).sum();
        out[r] = run;
        for (x, o) in out.iter_mut().enumerate().take(width - r).skip(r + 1) {
            run = run + bad(x + r) - bad(x - r - 1);
            *o = run;
        }
    });
    ok.par_chunks_mut(width).enumerate().for_each(|(y, o)| {
        if y < r || y + r >= height {
            return;
        }
        let mut sum = along[(y - r) * width..(y - r + 1) * width].to_vec();
        for row in along[(y - r + 1) * width..(y + r + 1) * width].chunks_exact(width) {
            for (s, &a) in sum.iter_mut().zip(row) {
                *s += a;
            }
        }
        for x in r..width - r {
            o[x] = sum[x] == 0;
        }
    });
    ok
}

/// Value at a quantile `q` in `[0, 1]` of unsorted values (nearest rank); NaN when empty.
pub fn quantile(values: &mut [f64], q: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    let k = ((values.len() - 1) as f64 * q.clamp(0.0, 1.0)).round() as usize;
    let (_, v, _) = values.select_nth_unstable_by(k, |a, b| a.total_cmp(b));
    *v
}

/// The nearest-rank quantile `q` of the finite `values[i]` whose `keep(i)` holds: the
/// value [`quantile`] gives of them, without copying them. A parallel histogram of the
/// values' order-preserving bits (their upper 16) finds the bin holding that rank, whose
/// few values are then selected. NaN when none.
pub fn quantile_where(values: &[f32], keep: impl Fn(usize) -> bool + Sync, q: f64) -> f64 {
    const BINS: usize = 1 << 16;
    const CHUNK: usize = 1 << 18;
    // Unsigned keys in the order of `f32::total_cmp`.
    let key = |v: f32| {
        let b = v.to_bits();
        if b >> 31 == 1 { !b } else { b | 1 << 31 }
    };
    let taken = |i: usize| values[i].is_finite() && keep(i);
    let hist = values
        .par_chunks(CHUNK)
        .enumerate()
        .map(|(c, chunk)| {
            let mut hist = vec![0u32; BINS];
            for (k, &v) in chunk.iter().enumerate() {
                if taken(c * CHUNK + k) {
                    hist[(key(v) >> 16) as usize] += 1;
                }
            }
            hist
        })
        .reduce_with(|mut a, b| {
            a.iter_mut().zip(&b).for_each(|(a, b)| *a += b);
            a
        });
    let Some(hist) = hist else { return f64::NAN };
    let n: usize = hist.iter().map(|&c| c as usize).sum();
    if n == 0 {
        return f64::NAN;
    }
    let mut rank = ((n - 1) as f64 * q.clamp(0.0, 1.0)).round() as usize;
    let mut bin = 0;
    while rank >= hist[bin] as usize {
        rank -= hist[bin] as usize;
        bin += 1;
    }
    let mut inside: Vec<f64> = (0..values.len())
        .into_par_iter()
        .filter(|&i| taken(i) && (key(values[i]) >> 16) as usize == bin)
        .map(|i| f64::from(values[i]))
        .collect();
    let (_, v, _) = inside.select_nth_unstable_by(rank, |a, b| a.total_cmp(b));
    *v
}

/// The indices `i < n` where `pred(i)` holds, in order (in parallel: each chunk counts its
/// own, then writes them at its place).
fn indices_where(n: usize, pred: impl Fn(usize) -> bool + Sync) -> Vec<u32> {
    const CHUNK: usize = 1 << 16;
    let range = |c: usize| c * CHUNK..((c + 1) * CHUNK).min(n);
    let counts: Vec<usize> =
        (0..n.div_ceil(CHUNK)).into_par_iter().map(|c| range(c).filter(|&i| pred(i)).count()).collect();
    let mut out = vec![0u32; counts.iter().sum()];
    let mut parts = Vec::with_capacity(counts.len());
    let mut rest = &mut out[..];
    for &k in &counts {
        let (part, tail) = rest.split_at_mut(k);
        parts.push(part);
        rest = tail;
    }
    parts.into_par_iter().enumerate().for_each(|(c, part)| {
        for (slot, i) in part.iter_mut().zip(range(c).filter(|&i| pred(i))) {
            *slot = i as u32;
        }
    });
    out
}

/// `v.round()` (halves away from zero) as an integer, without the library call that
/// `round` is on the baseline x86-64 target (no SSE4.1): `v - trunc(v)` is exact. NaN
/// gives 0; values beyond `i64` saturate.
#[inline]
pub(crate) fn round_to_i64(v: f64) -> i64 {
    let t = v as i64;
    let f = v - t as f64;
    t + i64::from(f >= 0.5) - i64::from(f <= -0.5)
}

/// Angle between the optical axes, degrees.
pub fn convergence_deg(c1: &Camera, c2: &Camera) -> f64 {
    let a = c1.rotation_world_from_camera().column(2).into_owned();
    let b = c2.rotation_world_from_camera().column(2).into_owned();
    a.angle(&b).to_degrees()
}

/// Checks an image against its camera.
fn check_size(view: usize, img: &GrayImage, cam: &Camera) -> Result<(), OrbitalError> {
    if (img.width, img.height) != (cam.width() as usize, cam.height() as usize)
        || img.data.len() != img.width * img.height
    {
        return Err(OrbitalError::ImageSize {
            view,
            width: img.width,
            height: img.height,
            camera_width: cam.width(),
            camera_height: cam.height(),
        });
    }
    Ok(())
}

/// Fails unless some ground of image 1 at height `h` is inside image 2.
fn check_overlap(c1: &Camera, c2: &Camera, h: f64) -> Result<(), OrbitalError> {
    let n = 17;
    let (w, hh) = (c1.width() as f64, c1.height() as f64);
    let seen = (0..n * n).any(|k| {
        let p = Point2::new((w - 1.0) * (k % n) as f64 / (n - 1) as f64, (hh - 1.0) * (k / n) as f64 / (n - 1) as f64);
        ray_at_height(c1, p, h).and_then(|g| c2.project(&g)).is_some_and(|q| c2.contains(q))
    });
    if seen { Ok(()) } else { Err(OrbitalError::NoOverlap { height_m: h }) }
}

/// The DEM from a pair of images and their cameras: see the module documentation.
pub fn build_dem(
    images: [&GrayImage; 2],
    cameras: [&Camera; 2],
    params: &OrbitalParams,
    progress: Progress<'_>,
) -> Result<OrbitalDem, OrbitalError> {
    let [i1, i2] = images;
    let [c1, c2] = cameras;
    check_size(1, i1, c1)?;
    check_size(2, i2, c2)?;
    let (lo, hi) = (params.min_height_m, params.max_height_m);
    if !(lo.is_finite() && hi.is_finite() && hi > lo) {
        return Err(parameter("height range", format!("{lo}..{hi} m must be finite and increasing")));
    }
    if let Some(s) = params.spacing_m
        && !(s.is_finite() && s > 0.0)
    {
        return Err(parameter("spacing", format!("{s} m must be a finite number > 0")));
    }
    if !(params.gap_factor.is_finite() && params.gap_factor > 0.0) {
        return Err(parameter("gap factor", format!("{} must be > 0", params.gap_factor)));
    }
    check_overlap(c1, c2, 0.5 * (lo + hi))?;

    progress("rectifying");
    let rect = Rectification::binocular_centred_on_each(c1, c2)?;
    let (rc1, rc2) = (rect.rectified_camera(1)?, rect.rectified_camera(2)?);
    let maps = RectifyMaps::new(&rect)?;
    let mut rectified = maps.remap_u8(&[&i1.data, &i2.data])?;
    let (w, h) = (rect.width() as usize, rect.height() as usize);
    let r2 = GrayImage::from_vec(w, h, rectified.pop().unwrap_or_default())?;
    let r1 = GrayImage::from_vec(w, h, rectified.pop().unwrap_or_default())?;
    let (mask1, mask2) = (maps.maps[0].mask(), maps.maps[1].mask());

    let search =
        search_geometry(&rect, &rc1, mask1, lo, hi).ok_or(OrbitalError::NoOverlap { height_m: 0.5 * (lo + hi) })?;
    let window = params.window.unwrap_or_else(|| window_for_foreshortening(search.foreshortening));
    let refine_sigma_px = params.refine_sigma_px.unwrap_or(0.5 * (window as f64 - 1.0));
    if !(refine_sigma_px.is_finite() && refine_sigma_px >= 0.0) {
        return Err(parameter("refine sigma", format!("{refine_sigma_px} px must be a finite number >= 0")));
    }
    let refine_window = params.refine_window.unwrap_or(2 * (2.0 * refine_sigma_px).round() as usize + 1);
    if !(refine_window % 2 == 1 && (3..=31).contains(&refine_window)) {
        return Err(parameter("refine window", format!("{refine_window} must be odd, 3 to 31")));
    }
    if !(1..=lsm::MAX_ITERATIONS).contains(&params.refine_iterations) {
        return Err(parameter(
            "refine iterations",
            format!("{} must be 1 to {}", params.refine_iterations, lsm::MAX_ITERATIONS),
        ));
    }
    let centre = Point2::new(0.5 * (w as f64 - 1.0), 0.5 * (h as f64 - 1.0));
    let gsd_m = match (
        ray_at_height(&rc1, centre, 0.5 * (lo + hi)),
        ray_at_height(&rc1, centre + nalgebra::Vector2::new(1.0, 0.0), 0.5 * (lo + hi)),
    ) {
        (Some(a), Some(b)) => (b - a).norm(),
        _ => return Err(OrbitalError::NoOverlap { height_m: 0.5 * (lo + hi) }),
    };
    let spacing_m = params.spacing_m.unwrap_or(2.0 * gsd_m);

    let flat2 = search.plane.flatten(&r2);
    let [g0, g1] = search.flat_disparities;
    progress(&format!("matching at half resolution, disparities {g0}..={g1} about mid-height ground"));
    let [f0, f1] = present_disparities(&r1, &flat2, window, search.flat_disparities, params)?;
    progress(&format!(
        "matching {w}x{h}, C{} {window}x{window}, disparities {f0}..={f1} about mid-height ground (the height range: {}..={} over the image)",
        params.criterion.number(),
        search.disparities[0],
        search.disparities[1],
    ));
    let mp = MatchParams {
        criterion: params.criterion,
        window,
        min_disparity: f0,
        max_disparity: f1,
        tolerance: Some(params.tolerance_px),
        subpixel: true,
        direction: Direction::Horizontal,
        threads: params.threads,
        ..MatchParams::default()
    };
    let matched = vap_vision::match_pair(&r1, &flat2, &mp)?;
    drop(flat2);
    let mut disp = matched.disparity;
    disp.data.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        for (x, d) in row.iter_mut().enumerate() {
            if d.is_finite() {
                *d = search.plane.unflatten(x as f64, y as f64, f64::from(*d)) as f32;
            }
        }
    });
    let (in1, in2) = rayon::join(|| window_inside(mask1, w, h, window), || window_inside(mask2, w, h, window));
    // Where image 2's window would sit for ground at mid height.
    let dm_flat = 0.5 * f64::from(f0 + f1);
    let (footprint_px, matched_px) = disp
        .data
        .par_chunks_mut(w)
        .enumerate()
        .map(|(y, row)| {
            let (mut foot_n, mut kept_n) = (0usize, 0usize);
            for (x, d) in row.iter_mut().enumerate() {
                let i = y * w + x;
                let dm = search.plane.unflatten(x as f64, y as f64, dm_flat) as f32;
                let x2 = round_to_i64(f64::from(x as f32 - dm));
                let foot = in1[i] && x2 >= 0 && (x2 as usize) < w && in2[y * w + x2 as usize];
                foot_n += usize::from(foot);
                let x2 = round_to_i64(f64::from(x as f32 - *d));
                let keep = in1[i] && d.is_finite() && x2 >= 0 && (x2 as usize) < w && in2[y * w + x2 as usize];
                if keep {
                    kept_n += 1;
                } else {
                    *d = f32::NAN;
                }
            }
            (foot_n, kept_n)
        })
        .reduce(|| (0, 0), |a, b| (a.0 + b.0, a.1 + b.1));

    // Refinement: the shift along (dx) and across (dy) the epipolar line.
    let mut dy = FloatMap::filled(w, h, 0.0f32);
    if params.refinement == Refinement::Affine {
        progress("least-squares refinement");
        let mut report = |f: f64| progress(&format!("least-squares refinement {:3.0} %", 100.0 * f));
        let sigma = refine_sigma_px as f32;
        lsm::refine(&r1, &r2, &mut disp, &mut dy, refine_window, sigma, params.refine_iterations, mask2, &mut report);
    }
    let refined_px = disp.count_finite();

    progress("triangulating");
    // The rectified cameras have no distortion: their rays are affine in the pixel.
    let (rays1, rays2) = (rc1.pixel_rays(), rc2.pixel_rays());
    // Each pixel's point, its position as `f32` offsets from a ground point at the image
    // centre (a tenth of a millimetre at a kilometre) and its gap: 16 bytes a pixel.
    let origin = ray_at_height(&rc1, centre, 0.5 * (lo + hi)).unwrap_or(rays1.origin);
    // By rows, in parallel (the pixel's column and row counted, never divided out).
    let mut gaps = vec![f32::NAN; w * h];
    let mut offsets = vec![[f32::NAN; 3]; w * h];
    gaps.par_chunks_mut(w)
        .zip(offsets.par_chunks_mut(w))
        .zip(disp.data.par_chunks(w).zip(dy.data.par_chunks(w)))
        .enumerate()
        .for_each(|(y, ((gap_row, offset_row), (d_row, b_row)))| {
            let y = y as f64;
            for (x, (((g, o), &d), &b)) in gap_row.iter_mut().zip(offset_row).zip(d_row).zip(b_row).enumerate() {
                if !d.is_finite() {
                    continue;
                }
                let x = x as f64;
                let d2 = rays2.direction(x - f64::from(d), y + f64::from(b));
                if let Some(p) = midpoint(rays1.origin, rays1.direction(x, y), rays2.origin, d2) {
                    let v = p.position - origin;
                    (*g, *o) = (p.gap_m as f32, [v.x as f32, v.y as f32, v.z as f32]);
                }
            }
        });
    let p75 = quantile_where(&gaps, |_| true, 0.75);
    let gap_threshold_m = (params.gap_factor * p75).max(0.01 * gsd_m);
    let gap_rejected_px: usize = disp
        .data
        .par_iter_mut()
        .zip(&gaps)
        .map(|(d, &g)| {
            if g.is_finite() && f64::from(g) <= gap_threshold_m {
                0
            } else {
                let rejected = usize::from(g.is_finite());
                *d = f32::NAN;
                rejected
            }
        })
        .sum();
    let min_component = params.min_component_px.unwrap_or(window * window);
    let speckle_rejected_px = remove_small_components(&mut disp, min_component);
    let kept = indices_where(w * h, |i| disp.data[i].is_finite());
    if kept.is_empty() {
        return Err(OrbitalError::Empty(format!(
            "of {footprint_px} footprint pixels, {matched_px} matched, {refined_px} refined, none survived the outlier removal"
        )));
    }
    let median_gap_m = quantile_where(&gaps, |i| disp.data[i].is_finite(), 0.5);
    drop(gaps);

    progress(&format!("rasterising {} points at {spacing_m:.3} m", kept.len()));
    let position = |k: usize| {
        let [x, y, z] = offsets[kept[k] as usize];
        origin + Vector3::new(f64::from(x), f64::from(y), f64::from(z))
    };
    let grids = raster::rasterise_with(kept.len(), position, spacing_m)?;
    let known_posts = grids.dem.known_count();
    if known_posts == 0 {
        return Err(OrbitalError::Empty("every post is NaN".into()));
    }
    let filled = params.fill.then(|| fill_gaps(&grids.dem));
    let posts = grids.dem.width() * grids.dem.height();
    Ok(OrbitalDem {
        dem: grids.dem,
        count: grids.count,
        spread_m: grids.spread,
        filled,
        report: OrbitalReport {
            gsd_m,
            convergence_deg: convergence_deg(c1, c2),
            spacing_m,
            window,
            refine_window,
            refine_sigma_px,
            refine_iterations: params.refine_iterations,
            foreshortening: search.foreshortening,
            disparities: search.disparities,
            searched_disparities: [f0, f1],
            footprint_px,
            matched_px,
            refined_px,
            gap_threshold_m,
            gap_rejected_px,
            speckle_rejected_px,
            points: kept.len(),
            median_gap_m,
            known_posts,
            posts,
        },
    })
}

/// Reads what `vap world render --view orbiter --out DIR` writes: `orbiter1.png`,
/// `orbiter2.png` and their cameras `orbiter1.json`, `orbiter2.json`.
pub fn read_pair_dir(dir: &std::path::Path) -> Result<([GrayImage; 2], [Camera; 2]), OrbitalError> {
    let image = |n: usize| {
        let path = dir.join(format!("orbiter{n}.png"));
        vap_vision::io::read_gray(&path)
            .map_err(|e| OrbitalError::Image { path: path.display().to_string(), reason: e.to_string() })
    };
    let camera = |n: usize| Camera::read(dir.join(format!("orbiter{n}.json")));
    Ok(([image(1)?, image(2)?], [camera(1)?, camera(2)?]))
}

/// The height where the two optical axes pass closest (the target both views aim at).
pub fn target_height_m(c1: &Camera, c2: &Camera) -> Option<f64> {
    let centre = |c: &Camera| Point2::new(0.5 * (c.width() as f64 - 1.0), 0.5 * (c.height() as f64 - 1.0));
    triangulate(c1, centre(c1), c2, centre(c2)).map(|p| p.position.z)
}

#[cfg(test)]
mod tests;
