//! Small linear-algebra helpers shared by calibration and rectification.

use nalgebra::{Matrix3, Matrix3x4, Point3};

/// RQ decomposition of a 3x3 matrix with positive determinant: `a = t * q`, `t` upper
/// triangular with a positive diagonal, `q` a rotation. `None` when `a` is singular or
/// its determinant is not positive.
pub fn rq3(a: &Matrix3<f64>) -> Option<(Matrix3<f64>, Matrix3<f64>)> {
    let det = a.determinant();
    if !det.is_finite() || det <= 0.0 {
        return None;
    }
    // With the anti-diagonal permutation J: QR of (J a)^T = Q' R' gives
    // a = (J R'^T J) (J Q'^T).
    let j = Matrix3::new(0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0);
    let qr = (j * a).transpose().qr();
    let (q1, r1) = (qr.q(), qr.r());
    let mut t = j * r1.transpose() * j;
    let mut q = j * q1.transpose();
    // Make the diagonal of t positive: t D D q with D = diag(sign).
    for i in 0..3 {
        if t[(i, i)] < 0.0 {
            t.column_mut(i).neg_mut();
            q.row_mut(i).neg_mut();
        }
    }
    // det a > 0 and det t > 0, so det q = +1.
    Some((t, q))
}

/// Decomposes a finite projection matrix `P ~ K R^T [I | -C]` into `K` (normalised so that
/// `K[2][2] = 1`), the rotation world-from-camera `R` and the centre `C`. `None` when the
/// left 3x3 block is singular.
pub fn decompose_projection(p: &Matrix3x4<f64>) -> Option<(Matrix3<f64>, Matrix3<f64>, Point3<f64>)> {
    let mut p = *p;
    let mut a: Matrix3<f64> = p.fixed_view::<3, 3>(0, 0).into_owned();
    if a.determinant() < 0.0 {
        p = -p;
        a = -a;
    }
    let centre = -(a.try_inverse()? * p.column(3));
    let (t, q) = rq3(&a)?;
    let k = t / t[(2, 2)];
    Some((k, q.transpose(), Point3::from(centre)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Vector3};

    #[test]
    fn rq_recovers_triangular_and_rotation() {
        let k = Matrix3::new(800.0, 1.5, 320.0, 0.0, 790.0, 240.0, 0.0, 0.0, 1.0);
        let r = Rotation3::from_scaled_axis(Vector3::new(0.3, -1.2, 0.4)).into_inner();
        let (t, q) = rq3(&(k * r)).unwrap();
        assert!((t - k).norm() < 1e-9, "{t}");
        assert!((q - r).norm() < 1e-12);
        assert!(rq3(&(-k * r)).is_none());
    }
}
