//! The worksite model: the paper's "worksite modelling", a panorama of mast captures
//! fused into a DEM and an ortho-image of the ground around the rover, and the files
//! the rover sends home from it.
//!
//! Conventions (the site frame of [`crate::local`]: x east, y north, z up, metres):
//! - [`Worksite`] holds a square window of posts every `cell_m`, centred on the
//!   lattice post nearest the rover, of half side `half_size_m`. Each capture's points
//!   ([`crate::local::capture_samples`]) add to the post of their cell: count, sum of
//!   heights, sum of grey levels. Nothing is interpolated: a post no point fell in stays
//!   unknown (NaN in the DEM, transparent in the ortho-image).
//! - The DEM ([`Worksite::dem`]) is each post's mean height; the ortho-image
//!   ([`Worksite::ortho_la`]) each post's mean grey level seen from above, **north up**
//!   (row 0 the northern row, column 0 the western one), with an alpha channel, 0 where
//!   the post is unknown.
//! - [`Worksite::products`] makes the files: `<stem>-dem.tif` (float GeoTIFF, NaN =
//!   nodata, priority 0: the model itself), `<stem>-ortho.png` (grey + alpha, priority
//!   1), and each capture's reference view as `<stem>-view-<k>.jpg` (JPEG, priority 2).
//!   A `transmit` sends them in that order of priority within its byte quota.
//! - The panorama's views: [`panorama_pans_deg`] spreads `views` pan angles evenly
//!   round the mast (0 = the rover's heading, positive to the left, as the mast's pan).

use vap_dem::Dem;
use vap_vision::GrayImage;

use crate::local::{CaptureSamples, LocalError};

/// One file of a product, as the rover holds it and sends it home.
#[derive(Debug, Clone, PartialEq)]
pub struct ProductFile {
    /// The file's name (no folder), e.g. `worksite-dem.tif`.
    pub file_name: String,
    /// Its media type, e.g. `image/tiff`.
    pub media_type: String,
    /// 0 first: a `transmit` sends lower numbers first.
    pub priority: u8,
    /// The file's bytes.
    pub bytes: Vec<u8>,
}

/// The worksite model being built: per post, the count, the sum of heights and of grey levels.
#[derive(Debug, Clone)]
pub struct Worksite {
    cell_m: f64,
    col0: i64,
    row0: i64,
    side: usize,
    count: Vec<u32>,
    sum_z: Vec<f64>,
    sum_grey: Vec<f64>,
    views: Vec<GrayImage>,
}

impl Worksite {
    /// An empty model of posts every `cell_m` over a square of half side `half_size_m`
    /// centred on the lattice post nearest `centre_m`.
    pub fn new(centre_m: [f64; 2], half_size_m: f64, cell_m: f64) -> Result<Self, LocalError> {
        for (name, value) in [("cell_m", cell_m), ("half_size_m", half_size_m)] {
            if !(value.is_finite() && value > 0.0) {
                return Err(LocalError::BadParameter { name, value, expected: "finite and > 0" });
            }
        }
        if half_size_m / cell_m > 2000.0 {
            return Err(LocalError::BadParameter {
                name: "half_size_m",
                value: half_size_m,
                expected: "at most 2000 posts from the centre",
            });
        }
        for v in centre_m {
            if !v.is_finite() {
                return Err(LocalError::BadParameter { name: "centre_m", value: v, expected: "finite" });
            }
        }
        let half = (half_size_m / cell_m).round().max(1.0) as i64;
        let side = (2 * half + 1) as usize;
        let n = side * side;
        Ok(Worksite {
            cell_m,
            col0: (centre_m[0] / cell_m).round() as i64 - half,
            row0: (centre_m[1] / cell_m).round() as i64 - half,
            side,
            count: vec![0; n],
            sum_z: vec![0.0; n],
            sum_grey: vec![0.0; n],
            views: Vec::new(),
        })
    }

    /// Posts per side.
    pub fn side(&self) -> usize {
        self.side
    }

    /// Adds one capture: its points with their grey levels (as
    /// [`crate::local::capture_samples`] gives them), and its reference view (kept for
    /// the products). Returns how many points fell inside the window.
    pub fn add_capture(&mut self, samples: &CaptureSamples, reference_view: &GrayImage) -> usize {
        self.add_points(&samples.points_m, &samples.grey, reference_view)
    }

    /// [`Worksite::add_capture`] from the points and their grey levels (paired in order).
    pub fn add_points(&mut self, points_m: &[[f64; 3]], grey: &[u8], reference_view: &GrayImage) -> usize {
        let s = self.side as i64;
        let mut added = 0;
        for (p, g) in points_m.iter().zip(grey) {
            if !(p[0].is_finite() && p[1].is_finite() && p[2].is_finite()) {
                continue;
            }
            let c = (p[0] / self.cell_m).round() as i64 - self.col0;
            let r = (p[1] / self.cell_m).round() as i64 - self.row0;
            if c < 0 || r < 0 || c >= s || r >= s {
                continue;
            }
            let i = (r * s + c) as usize;
            self.count[i] += 1;
            self.sum_z[i] += p[2];
            self.sum_grey[i] += f64::from(*g);
            added += 1;
        }
        self.views.push(reference_view.clone());
        added
    }

    /// Captures added so far.
    pub fn captures(&self) -> usize {
        self.views.len()
    }

    /// The fraction of posts with at least one point.
    pub fn known_fraction(&self) -> f64 {
        self.count.iter().filter(|&&n| n > 0).count() as f64 / self.count.len() as f64
    }

    /// The DEM: each post's mean height, NaN where unknown (row 0 the southern row, as
    /// every [`Dem`]).
    pub fn dem(&self) -> Dem {
        let v = (0..self.count.len())
            .map(|i| if self.count[i] == 0 { f32::NAN } else { (self.sum_z[i] / self.count[i] as f64) as f32 })
            .collect();
        let (x0, y0) = (self.col0 as f64 * self.cell_m, self.row0 as f64 * self.cell_m);
        Dem::from_heights(x0, y0, self.cell_m, self.side, self.side, v).expect("a validated window is a valid grid")
    }

    /// The ortho-image as grey and alpha bytes, north up: (width, height, bytes).
    pub fn ortho_la(&self) -> (usize, usize, Vec<u8>) {
        let s = self.side;
        let mut la = Vec::with_capacity(s * s * 2);
        for out_row in 0..s {
            let r = s - 1 - out_row;
            for c in 0..s {
                let i = r * s + c;
                if self.count[i] == 0 {
                    la.extend_from_slice(&[0, 0]);
                } else {
                    la.extend_from_slice(&[(self.sum_grey[i] / self.count[i] as f64).round() as u8, 255]);
                }
            }
        }
        (s, s, la)
    }

    /// The files of the model, `stem` their common prefix (see the module documentation).
    pub fn products(&self, stem: &str) -> Result<Vec<ProductFile>, LocalError> {
        let mut tiff = std::io::Cursor::new(Vec::new());
        self.dem().write_geotiff_to(&mut tiff)?;
        let (w, h, la) = self.ortho_la();
        let ortho = vap_vision::io::encode_gray_alpha_png(w, h, &la)?;
        let mut files = vec![
            ProductFile {
                file_name: format!("{stem}-dem.tif"),
                media_type: "image/tiff".into(),
                priority: 0,
                bytes: tiff.into_inner(),
            },
            ProductFile {
                file_name: format!("{stem}-ortho.png"),
                media_type: "image/png".into(),
                priority: 1,
                bytes: ortho,
            },
        ];
        for (k, view) in self.views.iter().enumerate() {
            let bytes = vap_vision::io::encode_jpeg(view, 85)?;
            files.push(ProductFile {
                file_name: format!("{stem}-view-{}.jpg", k + 1),
                media_type: "image/jpeg".into(),
                priority: 2,
                bytes,
            });
        }
        Ok(files)
    }
}

/// `views` pan angles, degrees, evenly round the mast from 0 (the rover's heading),
/// wrapped to (-180, 180].
pub fn panorama_pans_deg(views: usize) -> Vec<f64> {
    (0..views)
        .map(|k| {
            let a = 360.0 * k as f64 / views as f64;
            if a > 180.0 { a - 360.0 } else { a }
        })
        .collect()
}

/// The files a `transmit` sends within `quota_bytes`: in order of priority (then of the
/// list), each file whole or not at all; a file too big for what is left is skipped and
/// smaller ones after it may still go. Returns (sent, withheld) as indices into `files`.
pub fn within_quota(files: &[ProductFile], quota_bytes: u64) -> (Vec<usize>, Vec<usize>) {
    let mut order: Vec<usize> = (0..files.len()).collect();
    order.sort_by_key(|&i| (files[i].priority, i));
    let (mut sent, mut withheld, mut left) = (Vec::new(), Vec::new(), quota_bytes);
    for i in order {
        let n = files[i].bytes.len() as u64;
        if n <= left {
            left -= n;
            sent.push(i);
        } else {
            withheld.push(i);
        }
    }
    (sent, withheld)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn posts_average_their_points_and_the_ortho_is_north_up_with_unknown_transparent() {
        // 3x3 posts every 1 m centred on (10, 20): x 9..=11, y 19..=21.
        let mut w = Worksite::new([10.2, 19.9], 1.0, 1.0).unwrap();
        assert_eq!(w.side(), 3);
        let view = GrayImage { width: 2, height: 2, data: vec![1, 2, 3, 4] };
        let pts = vec![[9.0, 21.0, 1.0], [9.1, 20.9, 2.0], [11.0, 19.0, 5.0], [30.0, 0.0, 9.0], [f64::NAN, 20.0, 0.0]];
        assert_eq!(w.add_points(&pts, &[100, 200, 50, 7, 7], &view), 3);
        let dem = w.dem();
        assert_eq!(dem.origin(), (9.0, 19.0));
        assert_eq!(dem.get(0, 2), Some(1.5), "north-west post: the mean of 1 and 2");
        assert_eq!(dem.get(2, 0), Some(5.0));
        assert!(dem.get(1, 1).unwrap().is_nan());
        let (ww, hh, la) = w.ortho_la();
        assert_eq!((ww, hh), (3, 3));
        assert_eq!(&la[0..2], &[150, 255], "row 0 of the picture is the northern row");
        assert_eq!(&la[2 * 8..2 * 8 + 2], &[50, 255], "south-east corner last");
        assert_eq!(&la[2 * 4..2 * 4 + 2], &[0, 0], "the centre is unknown: transparent");
        assert!((w.known_fraction() - 2.0 / 9.0).abs() < 1e-12);
        let files = w.products("ws").unwrap();
        let names: Vec<&str> = files.iter().map(|f| f.file_name.as_str()).collect();
        assert_eq!(names, ["ws-dem.tif", "ws-ortho.png", "ws-view-1.jpg"]);
        let back = Dem::read_geotiff_from(std::io::Cursor::new(&files[0].bytes)).unwrap();
        assert_eq!(back.get(0, 2), Some(1.5));
        assert_eq!(vap_vision::io::decode_gray(&files[1].bytes).unwrap().data[0], 150);
    }

    #[test]
    fn a_quota_takes_whole_files_by_priority() {
        let f = |name: &str, priority: u8, n: usize| ProductFile {
            file_name: name.into(),
            media_type: "x".into(),
            priority,
            bytes: vec![0; n],
        };
        let files = [f("view", 2, 30), f("dem", 0, 50), f("ortho", 1, 40), f("view2", 2, 5)];
        assert_eq!(within_quota(&files, 100), (vec![1, 2, 3], vec![0]), "dem 50 + ortho 40 + the 5 that still fits");
        assert_eq!(within_quota(&files, 1000), (vec![1, 2, 0, 3], vec![]));
        assert_eq!(within_quota(&files, 0), (vec![], vec![1, 2, 0, 3]));
    }

    #[test]
    fn panorama_angles_go_round_evenly() {
        assert_eq!(panorama_pans_deg(4), vec![0.0, 90.0, 180.0, -90.0]);
        assert_eq!(panorama_pans_deg(1), vec![0.0]);
    }

    #[test]
    fn bad_windows_are_refused() {
        assert!(Worksite::new([0.0, 0.0], 0.0, 0.05).is_err());
        assert!(Worksite::new([0.0, 0.0], 4.0, f64::NAN).is_err());
        assert!(Worksite::new([f64::INFINITY, 0.0], 4.0, 0.05).is_err());
        assert!(Worksite::new([0.0, 0.0], 1e6, 0.05).is_err());
    }
}
