use super::*;
use nalgebra::{Matrix3, Vector3};
use vap_geometry::Intrinsics;
use vap_geometry::camera::pose_from_rotation_and_centre;

/// An orbiter-like camera 12 km from the origin, `deg` north of nadir, looking at it.
fn camera(deg: f64, size: u32) -> Camera {
    let a = deg.to_radians();
    let c = Point3::new(0.0, a.sin(), a.cos()) * 12_000.0;
    let z = (Point3::origin() - c).normalize();
    let x = Vector3::x();
    let r = Matrix3::from_columns(&[x, z.cross(&x), z]);
    let half = 0.5 * (size as f64 - 1.0);
    Camera::new(size, size, Intrinsics::new(24_000.0, half, half), pose_from_rotation_and_centre(&r, &c).unwrap(), None)
        .unwrap()
}

#[test]
fn rays_meet_at_the_point_both_cameras_see() {
    let (c1, c2) = (camera(-1.0, 64), camera(19.0, 64));
    let x = Point3::new(3.0, -7.0, 12.5);
    let p = triangulate(&c1, c1.project(&x).unwrap(), &c2, c2.project(&x).unwrap()).unwrap();
    assert!((p.position - x).norm() < 1e-6 && p.gap_m < 1e-6, "{p:?}");
    // One pixel across the epipolar line in image 2 (the baseline runs north-south, so
    // the raw images' epipolar lines are their columns): the rays miss each other by
    // about a ground pixel (0.5 m at 12 km with f = 24000 px).
    let q = c2.project(&x).unwrap() + nalgebra::Vector2::new(1.0, 0.0);
    let p = triangulate(&c1, c1.project(&x).unwrap(), &c2, q).unwrap();
    assert!(p.gap_m > 0.4 && p.gap_m < 0.55, "{}", p.gap_m);
    assert!((convergence_deg(&c1, &c2) - 20.0).abs() < 1e-9);
    assert!(target_height_m(&c1, &c2).unwrap().abs() < 1e-4);
}

#[test]
fn the_window_follows_the_foreshortening() {
    // A quarter pixel at the window's edge: delta = 0.055 (the orbiter's) gives 9x9.
    assert_eq!(window_for_foreshortening(0.055), 9);
    assert_eq!(window_for_foreshortening(0.25 / 3.0), 7);
    assert_eq!(window_for_foreshortening(0.0), 11);
    assert_eq!(window_for_foreshortening(1.0), 5);
}

#[test]
fn quantiles_by_nearest_rank() {
    let mut v = vec![4.0, 1.0, 3.0, 2.0, 5.0];
    assert_eq!(quantile(&mut v, 0.5), 3.0);
    assert_eq!(quantile(&mut v, 0.75), 4.0);
    assert!(quantile(&mut [], 0.5).is_nan());
}

/// The histogram selection gives the same value as sorting, over the kept finite values
/// (negative ones, ties, several histogram chunks).
#[test]
fn quantile_where_agrees_with_the_sort() {
    let n = 700_000;
    let values: Vec<f32> = (0..n)
        .map(|i| match i % 13 {
            0 => f32::NAN,
            1 => -((i % 1000) as f32) * 0.37,
            _ => ((i * 7919) % 100_003) as f32 * 1e-4,
        })
        .collect();
    let keep = |i: usize| i % 5 != 2;
    for q in [0.0, 0.1, 0.5, 0.75, 0.999, 1.0] {
        let mut sorted: Vec<f64> =
            (0..n).filter(|&i| keep(i) && values[i].is_finite()).map(|i| f64::from(values[i])).collect();
        assert_eq!(quantile_where(&values, keep, q), quantile(&mut sorted, q), "q = {q}");
    }
    assert!(quantile_where(&values, |_| false, 0.5).is_nan());
    assert!(quantile_where(&[], |_| true, 0.5).is_nan());
    let kept = indices_where(n, |i| values[i].is_finite() && keep(i));
    let expected: Vec<u32> = (0..n).filter(|&i| values[i].is_finite() && keep(i)).map(|i| i as u32).collect();
    assert_eq!(kept, expected);
}

#[test]
fn rounding_to_integers_as_round_does() {
    for v in [0.0, -0.0, 0.5, -0.5, 1.5, 2.5, -2.5, 0.49999999999999994, -0.49999999999999994, 3.7, -3.7, 1e15 + 0.5] {
        assert_eq!(round_to_i64(v), v.round() as i64, "{v}");
    }
    assert_eq!(round_to_i64(f64::NAN), 0);
}

#[test]
fn windows_touching_the_outside_are_refused() {
    let mut mask = vec![255u8; 8 * 6];
    mask[2 * 8 + 5] = 0;
    let ok = window_inside(&mask, 8, 6, 3);
    assert!(ok[2 * 8 + 2] && !ok[2 * 8 + 4] && !ok[3 * 8 + 6] && !ok[0], "{ok:?}");
}

/// Against each window checked pixel by pixel, on a ragged mask.
#[test]
fn window_inside_agrees_with_a_pixel_by_pixel_check() {
    let (w, h) = (61, 47);
    let mask: Vec<u8> =
        (0..w * h).map(|i| if (i * 37 + i / w * 11) % 97 < 3 || i % w > 55 { 0 } else { 255 }).collect();
    for win in [3, 9, 11] {
        let ok = window_inside(&mask, w, h, win);
        let r = win / 2;
        for y in 0..h {
            for x in 0..w {
                let inside = x >= r
                    && y >= r
                    && x + r < w
                    && y + r < h
                    && (y - r..=y + r).all(|yy| (x - r..=x + r).all(|xx| mask[yy * w + xx] != 0));
                assert_eq!(ok[y * w + x], inside, "window {win} at ({x}, {y})");
            }
        }
    }
}

#[test]
fn bad_inputs_are_named() {
    let (c1, c2) = (camera(-1.0, 64), camera(19.0, 64));
    let img = GrayImage::filled(64, 64, 100);
    let small = GrayImage::filled(32, 64, 100);
    let p = OrbitalParams::new(-10.0, 10.0);
    let run = |i1: &GrayImage, i2: &GrayImage, a: &Camera, b: &Camera, p: &OrbitalParams| {
        build_dem([i1, i2], [a, b], p, &mut |_| {}).unwrap_err().to_string()
    };
    let e = run(&img, &small, &c1, &c2, &p);
    assert!(e.contains("image 2 is 32x64 pixels but its camera is 64x64"), "{e}");
    let e = run(&img, &img, &c1, &c2, &OrbitalParams { spacing_m: Some(0.0), ..p.clone() });
    assert!(e.contains("spacing"), "{e}");
    let e = run(&img, &img, &c1, &c2, &OrbitalParams::new(5.0, 5.0));
    assert!(e.contains("height range"), "{e}");
    // A 64-pixel view (32 m) 19 deg north sees ground 4 km from the nadir view's.
    let far = {
        let a = 19f64.to_radians();
        let c = Point3::new(0.0, 4000.0 + a.sin() * 12_000.0, a.cos() * 12_000.0);
        let t = Point3::new(0.0, 4000.0, 0.0);
        let z = (t - c).normalize();
        let x = Vector3::x();
        let r = Matrix3::from_columns(&[x, z.cross(&x), z]);
        Camera::new(64, 64, *c1.intrinsics(), pose_from_rotation_and_centre(&r, &c).unwrap(), None).unwrap()
    };
    let e = run(&img, &img, &c1, &far, &p);
    assert!(e.contains("do not overlap"), "{e}");
    // Textureless images: nothing is matched, the DEM would be all NaN.
    let e = run(&img, &img, &c1, &c2, &p);
    assert!(e.contains("no height could be measured"), "{e}");
}

/// Image 2 of a pair whose disparity is a plane, flattened by that plane, shows image 1
/// where image 1 is (disparity 0), and a disparity found against it converts back.
#[test]
fn flattening_by_the_mid_plane_puts_its_ground_at_disparity_zero() {
    let plane = MidPlane { a: 7.5, b: 0.05, c: -0.01 };
    let texture = |x: f64, y: f64| 128.0 + 60.0 * (0.37 * x + 0.11 * y).sin() + 30.0 * (0.13 * x - 0.29 * y).cos();
    let (w, h) = (120, 40);
    let i1 = GrayImage::from_fn(w, h, |x, y| texture(x as f64, y as f64).round() as u8);
    // Image 2 at x2 shows what image 1 shows at x1, with x2 = x1 - (a + b x1 + c y).
    let i2 = GrayImage::from_fn(w, h, |x2, y| {
        let (x2, y) = (x2 as f64, y as f64);
        texture((x2 + plane.a + plane.c * y) / (1.0 - plane.b), y).round() as u8
    });
    let flat = plane.flatten(&i2);
    let mut worst = 0i32;
    for y in 0..h {
        for x in 20..w - 20 {
            worst = worst.max((i32::from(flat.get(x, y)) - i32::from(i1.get(x, y))).abs());
        }
    }
    assert!(worst <= 6, "grey levels differ by up to {worst}");
    let (x, y) = (50.0, 12.0);
    let d = plane.a + plane.b * x + plane.c * y;
    assert!((plane.unflatten(x, y, 0.0) - d).abs() < 1e-12);
    assert!((plane.flat_x(plane.source_x(33.3, y), y) - 33.3).abs() < 1e-12);
}
