//! Finding a calibration target's marks in an image: dark discs on a light
//! plate, in a regular grid (the paper's two-plane target).
//!
//! [`detect_discs`]: a global threshold between the dark and light classes (Otsu),
//! the dark 4-connected components of a plausible area that do not touch the
//! image's edge, and each one's sub-pixel centre: the centroid of its darkness
//! `max(0, plate - grey)` over its box grown by two pixels (the edge pixels, partly
//! covered, count for what they cover), `plate` the light class's mean.
//!
//! [`order_grid`]: which disc is which mark. The grid's four corner discs are the
//! extreme ones along `u + v` and `u - v` (the image upright, the plate seen from the
//! front); the homography from their grid positions predicts every mark, each takes
//! the nearest disc within a third of the grid's spacing, and a second homography
//! from all of them assigns again. Grid `(i, j)`: `i` to the right, `j` up in the
//! image, the order `j * columns + i` (`vap_geometry::calib::TwoPlaneTarget`'s).

use vap_geometry::nalgebra::{DMatrix, Matrix3, Point2, Vector3};

use crate::image::GrayImage;

/// A dark disc found in an image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Disc {
    /// Sub-pixel centre, pixels (the centre of the top-left pixel is (0, 0)).
    pub centre: Point2<f64>,
    /// Pixels below the threshold.
    pub area_px: usize,
}

/// Why a target's marks could not be found.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MarksError {
    /// The image has no two grey classes to separate.
    #[error("the image has no contrast to find marks in")]
    NoContrast,
    /// Not as many discs as marks.
    #[error("found {found} dark discs, the target has {expected} marks")]
    Count {
        /// Discs found.
        found: usize,
        /// Marks of the grid.
        expected: usize,
    },
    /// A mark had no disc near where the grid puts it, or two marks took one disc.
    #[error("mark ({i}, {j}) of the grid has no disc of its own near where the grid predicts it")]
    Unmatched {
        /// Column.
        i: usize,
        /// Row.
        j: usize,
    },
    /// The corner discs give no homography (degenerate grid).
    #[error("the grid's corner discs are degenerate")]
    Degenerate,
}

/// Otsu's threshold of a grey image: the level that best separates two classes.
fn otsu(img: &GrayImage) -> Option<u8> {
    let mut hist = [0u64; 256];
    for &g in &img.data {
        hist[g as usize] += 1;
    }
    let total = img.data.len() as f64;
    let sum_all: f64 = hist.iter().enumerate().map(|(g, &n)| g as f64 * n as f64).sum();
    let (mut w0, mut sum0, mut best, mut best_t) = (0.0, 0.0, 0.0, None);
    for (t, &count) in hist.iter().enumerate().take(255) {
        w0 += count as f64;
        sum0 += t as f64 * count as f64;
        let w1 = total - w0;
        if w0 == 0.0 || w1 == 0.0 {
            continue;
        }
        let (m0, m1) = (sum0 / w0, (sum_all - sum0) / w1);
        let between = w0 * w1 * (m0 - m1) * (m0 - m1);
        if between > best {
            best = between;
            best_t = Some(t as u8);
        }
    }
    best_t
}

/// The dark discs of `img` whose area is within `area_px` (see the module documentation).
pub fn detect_discs(img: &GrayImage, area_px: [usize; 2]) -> Result<Vec<Disc>, MarksError> {
    let (w, h) = (img.width, img.height);
    let t = otsu(img).ok_or(MarksError::NoContrast)?;
    let light: Vec<f64> = img.data.iter().filter(|&&g| g > t).map(|&g| g as f64).collect();
    if light.is_empty() {
        return Err(MarksError::NoContrast);
    }
    let plate = light.iter().sum::<f64>() / light.len() as f64;
    let mut label = vec![false; w * h];
    let mut out = Vec::new();
    let mut stack = Vec::new();
    for start in 0..w * h {
        if label[start] || img.data[start] > t {
            continue;
        }
        // Flood the component.
        label[start] = true;
        stack.push(start);
        let (mut n, mut edge) = (0usize, false);
        let (mut x0, mut y0, mut x1, mut y1) = (w, h, 0, 0);
        while let Some(p) = stack.pop() {
            let (x, y) = (p % w, p / w);
            n += 1;
            (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
            edge |= x == 0 || y == 0 || x == w - 1 || y == h - 1;
            let mut visit = |q: usize| {
                if !label[q] && img.data[q] <= t {
                    label[q] = true;
                    stack.push(q);
                }
            };
            if x > 0 {
                visit(p - 1);
            }
            if x + 1 < w {
                visit(p + 1);
            }
            if y > 0 {
                visit(p - w);
            }
            if y + 1 < h {
                visit(p + w);
            }
        }
        if edge || n < area_px[0] || n > area_px[1] {
            continue;
        }
        // Darkness-weighted centroid over the grown box.
        let (gx0, gy0) = (x0.saturating_sub(2), y0.saturating_sub(2));
        let (gx1, gy1) = ((x1 + 2).min(w - 1), (y1 + 2).min(h - 1));
        let (mut sw, mut sx, mut sy) = (0.0, 0.0, 0.0);
        for y in gy0..=gy1 {
            for x in gx0..=gx1 {
                let d = (plate - img.get(x, y) as f64).max(0.0);
                sw += d;
                sx += d * x as f64;
                sy += d * y as f64;
            }
        }
        if sw > 0.0 {
            out.push(Disc { centre: Point2::new(sx / sw, sy / sw), area_px: n });
        }
    }
    Ok(out)
}

/// The homography taking grid positions to pixels, from matched pairs (normalised DLT).
fn homography(grid: &[Point2<f64>], pixels: &[Point2<f64>]) -> Option<Matrix3<f64>> {
    let norm = |pts: &[Point2<f64>]| {
        let n = pts.len() as f64;
        let (mx, my) = (pts.iter().map(|p| p.x).sum::<f64>() / n, pts.iter().map(|p| p.y).sum::<f64>() / n);
        let d = pts.iter().map(|p| (p.x - mx).hypot(p.y - my)).sum::<f64>() / n;
        let s = if d > 0.0 { std::f64::consts::SQRT_2 / d } else { 1.0 };
        Matrix3::new(s, 0.0, -s * mx, 0.0, s, -s * my, 0.0, 0.0, 1.0)
    };
    let (ta, tb) = (norm(grid), norm(pixels));
    let mut a = DMatrix::<f64>::zeros(2 * grid.len().max(5), 9);
    for (k, (g, p)) in grid.iter().zip(pixels).enumerate() {
        let g = ta * Vector3::new(g.x, g.y, 1.0);
        let p = tb * Vector3::new(p.x, p.y, 1.0);
        let (x, y, u, v) = (g.x, g.y, p.x, p.y);
        let rows = [[-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u], [0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v]];
        for (r, row) in rows.iter().enumerate() {
            for (c, val) in row.iter().enumerate() {
                a[(2 * k + r, c)] = *val;
            }
        }
    }
    let svd = a.svd(false, true);
    let vt = svd.v_t?;
    let (i, _) = svd.singular_values.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1))?;
    let hrow = vt.row(i);
    let hn = Matrix3::new(hrow[0], hrow[1], hrow[2], hrow[3], hrow[4], hrow[5], hrow[6], hrow[7], hrow[8]);
    let h = tb.try_inverse()? * hn * ta;
    (h[(2, 2)].abs() > 1e-12).then(|| h / h[(2, 2)])
}

fn apply(h: &Matrix3<f64>, p: Point2<f64>) -> Point2<f64> {
    let q = h * Vector3::new(p.x, p.y, 1.0);
    Point2::new(q.x / q.z, q.y / q.z)
}

/// Assigns each mark of a `columns x rows` grid its disc (see the module
/// documentation); the pixels in the order `j * columns + i`.
pub fn order_grid(discs: &[Disc], columns: usize, rows: usize) -> Result<Vec<Point2<f64>>, MarksError> {
    let n = columns * rows;
    if discs.len() != n {
        return Err(MarksError::Count { found: discs.len(), expected: n });
    }
    let key = |f: fn(&Point2<f64>) -> f64| {
        discs.iter().map(|d| d.centre).min_by(|a, b| f(a).total_cmp(&f(b))).ok_or(MarksError::Degenerate)
    };
    // Image v grows downwards, grid j upwards.
    let bottom_left = key(|p| p.x - p.y)?;
    let top_right = key(|p| p.y - p.x)?;
    let top_left = key(|p| p.x + p.y)?;
    let bottom_right = key(|p| -(p.x + p.y))?;
    let (ci, cj) = ((columns - 1) as f64, (rows - 1) as f64);
    let corners = [Point2::new(0.0, 0.0), Point2::new(ci, cj), Point2::new(0.0, cj), Point2::new(ci, 0.0)];
    let mut h =
        homography(&corners, &[bottom_left, top_right, top_left, bottom_right]).ok_or(MarksError::Degenerate)?;
    let grid: Vec<Point2<f64>> =
        (0..rows).flat_map(|j| (0..columns).map(move |i| Point2::new(i as f64, j as f64))).collect();
    let mut assigned = Vec::new();
    for _pass in 0..2 {
        assigned.clear();
        let mut taken = vec![false; discs.len()];
        for (k, g) in grid.iter().enumerate() {
            let want = apply(&h, *g);
            // A third of the local spacing (from the neighbour the homography predicts).
            let step = (apply(&h, Point2::new(g.x + 1.0, g.y)) - want).norm();
            let (best, dist) = discs
                .iter()
                .enumerate()
                .map(|(d, disc)| (d, (disc.centre - want).norm()))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .ok_or(MarksError::Degenerate)?;
            if dist > step / 3.0 || taken[best] {
                return Err(MarksError::Unmatched { i: k % columns, j: k / columns });
            }
            taken[best] = true;
            assigned.push(discs[best].centre);
        }
        h = homography(&grid, &assigned).ok_or(MarksError::Degenerate)?;
    }
    Ok(assigned)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An anti-aliased grid of dark discs on a light plate, slightly rotated.
    fn synthetic(columns: usize, rows: usize) -> (GrayImage, Vec<Point2<f64>>) {
        let (w, h) = (320usize, 300usize);
        let (angle, spacing, radius) = (0.05f64, 24.0, 6.0);
        let centre_of = |i: usize, j: usize| {
            let (x, y) =
                ((i as f64 - 0.5 * (columns - 1) as f64) * spacing, -(j as f64 - 0.5 * (rows - 1) as f64) * spacing);
            Point2::new(160.3 + x * angle.cos() - y * angle.sin(), 150.7 + x * angle.sin() + y * angle.cos())
        };
        let centres: Vec<Point2<f64>> =
            (0..rows).flat_map(|j| (0..columns).map(move |i| (i, j))).map(|(i, j)| centre_of(i, j)).collect();
        let img = GrayImage::from_fn(w, h, |x, y| {
            let mut cover = 0.0;
            for sy in 0..4 {
                for sx in 0..4 {
                    let p = Point2::new(x as f64 - 0.375 + 0.25 * sx as f64, y as f64 - 0.375 + 0.25 * sy as f64);
                    if centres.iter().any(|c| (c - p).norm() <= radius) {
                        cover += 1.0 / 16.0;
                    }
                }
            }
            (220.0 - 190.0 * cover) as u8
        });
        (img, centres)
    }

    #[test]
    fn discs_are_found_to_a_small_fraction_of_a_pixel_and_put_in_grid_order() {
        let (img, truth) = synthetic(9, 7);
        let discs = detect_discs(&img, [20, 400]).unwrap();
        let ordered = order_grid(&discs, 9, 7).unwrap();
        let worst = ordered.iter().zip(&truth).map(|(a, b)| (a - b).norm()).fold(0.0, f64::max);
        println!("worst centre error {worst:.4} px");
        assert!(worst < 0.05, "{worst}");
        // Mark (0, 0) is bottom left, (8, 0) to its right, (0, 1) above it.
        assert!(ordered[1].x > ordered[0].x + 20.0 && ordered[9].y < ordered[0].y - 20.0);
        // A grid of the wrong size, a blank image: clear errors.
        assert_eq!(order_grid(&discs, 9, 6).unwrap_err(), MarksError::Count { found: 63, expected: 54 });
        assert_eq!(detect_discs(&GrayImage::filled(10, 10, 128), [1, 10]).unwrap_err(), MarksError::NoContrast);
    }
}
