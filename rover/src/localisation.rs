//! The rover's pose estimate: dead reckoning fused with absolute fixes.
//!
//! An extended Kalman filter on the planar pose and the wheels' scale: the state
//! is `[x, y, yaw, k, ax, ay, ayaw]` (site frame, metres and radians; `k` the
//! fraction of the wheels' travel the rover truly makes, 1 less the slip; `a` the
//! **anchor**, a copy of the pose at the last stop, for the visual odometry) with
//! its 7 x 7 covariance.
//!
//! - **Prediction** ([`Localiser::predict`]): each increment of dead reckoning
//!   ([`crate::navigation::DeadReckoning`], odometry and IMU), taken in the rover's
//!   frame at its start, is applied to the estimate scaled by `k`; the covariance
//!   grows with the distance: random walks along track (the slip's variation
//!   beyond `k`), across track and in heading, each a variance per metre driven (so
//!   the growth does not depend on how finely dead reckoning is sampled), heading
//!   noise per radian turned, `k` a random walk per metre.
//!   Standing still nothing grows: the rover does not move.
//! - **Fix** ([`Localiser::fix`]): an absolute measurement of `[x, y, yaw]` with its
//!   covariance (a registration of the rover's local map against the orbital map
//!   on board, `vap_mapping::register`). It is gated first: a fix whose
//!   innovation's Mahalanobis distance is beyond [`LocaliserParams::gate_chi2`]
//!   (far from the estimate, given both uncertainties) is refused, and the
//!   estimate keeps dead reckoning with its growing uncertainty; it never jumps to
//!   an unchecked fix. An accepted fix corrects the pose and, through the
//!   correlation the drive built between position and `k`, the slip: the
//!   wheels' scale is learnt from the fixes' corrections along track.
//! - **Visual odometry** ([`Localiser::relative_fix`]): a measurement of the motion
//!   since the anchor (the rover's fused local map was placed from the estimate of
//!   that stop: registering a new capture on it measures where the rover now stands
//!   in the map's frame). The anchor is a clone of the pose taken at the end of each
//!   stop ([`Localiser::anchor`], stochastic cloning): the state keeps the anchor's
//!   correlation with the pose, so the measurement, `pose - anchor` in the anchor's
//!   frame (the map was placed with the anchor's heading too), weighs only the
//!   uncertainty dead reckoning added since, and still teaches the slip (the scale is
//!   correlated with the motion since the anchor). Gated like a fix.
//!
//! Pure code, no time of its own: the caller feeds it what it measured.

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

/// The state's size: x, y, yaw, k, and the anchor's x, y, yaw.
const N: usize = 7;
type StateVector = SVector<f64, N>;
type StateMatrix = SMatrix<f64, N, N>;
use vap_protocol::angle::wrap_pi;
use vap_protocol::{Pose2, PoseCovariance};

/// How the estimate's uncertainty grows and how fixes are gated.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LocaliserParams {
    /// One sigma of the start's position (given by Earth), metres.
    pub start_sigma_m: f64,
    /// One sigma of the start's heading, radians.
    pub start_sigma_yaw_rad: f64,
    /// The wheels' scale before any fix (1 less the expected slip; 1 by default: the
    /// estimate is dead reckoning's until the fixes teach it the slip).
    pub start_scale: f64,
    /// One sigma of the wheels' scale before any fix.
    pub start_sigma_scale: f64,
    /// Random walk of the along-track error beyond the scale's (the slip's variation
    /// with the ground): one sigma per square root of a metre driven, metres.
    pub along_per_sqrt_m: f64,
    /// Random walk of the cross-track error: one sigma per square root of a metre, metres.
    pub across_per_sqrt_m: f64,
    /// Random walk of the heading: one sigma per square root of a metre, radians.
    pub yaw_per_sqrt_m_rad: f64,
    /// One sigma of the heading error per radian turned.
    pub yaw_per_rad: f64,
    /// Random walk of the wheels' scale: one sigma per square root of a metre.
    pub scale_walk_per_sqrt_m: f64,
    /// The wheels' scale stays within this range (a fix cannot make it absurd).
    pub scale_range: [f64; 2],
    /// A fix whose innovation has a squared Mahalanobis distance above this is refused
    /// (16.27: chi-square with 3 degrees of freedom at 0.999).
    pub gate_chi2: f64,
}

impl Default for LocaliserParams {
    fn default() -> Self {
        LocaliserParams {
            start_sigma_m: 0.05,
            start_sigma_yaw_rad: 0.5f64.to_radians(),
            // 3 % of slip expected on firm, gentle ground; 3 % either side of it.
            start_scale: 0.97,
            start_sigma_scale: 0.03,
            // 3 % of the distance over a 10 m stretch of the same ground: 0.95 m after 100 m.
            along_per_sqrt_m: 0.03 * 10f64.sqrt(),
            // 1 % over 10 m: 0.32 m after 100 m.
            across_per_sqrt_m: 0.01 * 10f64.sqrt(),
            // The gyro: 0.3 degrees after 100 m.
            yaw_per_sqrt_m_rad: 0.03f64.to_radians(),
            yaw_per_rad: 0.01,
            // The slip changes with the ground: 0.03 after 100 m.
            scale_walk_per_sqrt_m: 0.003,
            scale_range: [0.5, 1.05],
            gate_chi2: 16.27,
        }
    }
}

/// An absolute measurement of the pose and its covariance (x, y, yaw).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AbsoluteFix {
    /// The measured pose, site frame.
    pub pose: Pose2,
    /// Its covariance, in the order x, y, yaw (square metres, metre radians, square radians).
    pub covariance: Matrix3<f64>,
}

/// A fix taken in: what it changed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Correction {
    /// What the fix moved the position by, metres.
    pub moved_m: [f64; 2],
    /// What it turned the heading by, radians.
    pub turned_rad: f64,
    /// The squared Mahalanobis distance of its innovation.
    pub chi2: f64,
}

/// Why a fix was not taken in.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum FixRefused {
    /// Too far from the estimate given both uncertainties.
    #[error(
        "{distance_m:.2} m and {yaw_deg:.2} deg from the estimate: Mahalanobis distance squared {chi2:.1} above the gate {gate:.1}"
    )]
    Gate {
        /// The position's innovation, metres.
        distance_m: f64,
        /// The heading's, degrees.
        yaw_deg: f64,
        /// Its squared Mahalanobis distance.
        chi2: f64,
        /// The gate.
        gate: f64,
    },
    /// The fix or its covariance is not finite or not positive definite.
    #[error("the fix is not a valid measurement: {0}")]
    Invalid(&'static str),
}

/// The fused estimate.
#[derive(Clone, Debug, PartialEq)]
pub struct Localiser {
    params: LocaliserParams,
    /// x, y, yaw, k, and the anchor's x, y, yaw.
    state: StateVector,
    covariance: StateMatrix,
    fixes: u32,
    relative_fixes: u32,
}

impl Localiser {
    /// Starts at a known pose (the landing site, given by Earth).
    pub fn new(start: Pose2, params: LocaliserParams) -> Self {
        let s = params.start_sigma_m.powi(2);
        let mut covariance = StateMatrix::zeros();
        covariance[(0, 0)] = s;
        covariance[(1, 1)] = s;
        covariance[(2, 2)] = params.start_sigma_yaw_rad.powi(2);
        covariance[(3, 3)] = params.start_sigma_scale.powi(2);
        let mut state = StateVector::zeros();
        state.fixed_rows_mut::<4>(0).copy_from(&nalgebra::Vector4::new(
            start.x_m,
            start.y_m,
            start.yaw_rad,
            params.start_scale,
        ));
        let mut loc = Localiser { params, state, covariance, fixes: 0, relative_fixes: 0 };
        loc.anchor();
        loc
    }

    /// Takes the pose as the anchor of the visual odometry (at the end of a stop: the
    /// local map is now placed from this estimate).
    pub fn anchor(&mut self) {
        for i in 0..3 {
            self.state[4 + i] = self.state[i];
        }
        // The clone is the pose: its rows and columns are the pose's.
        let mut j = StateMatrix::identity();
        for i in 0..3 {
            j[(4 + i, 4 + i)] = 0.0;
            j[(4 + i, i)] = 1.0;
        }
        self.covariance = j * self.covariance * j.transpose();
        self.symmetrise();
    }

    /// The anchor's pose (the estimate at the last stop's end).
    pub fn anchor_pose(&self) -> Pose2 {
        Pose2 { x_m: self.state[4], y_m: self.state[5], yaw_rad: self.state[6] }
    }

    /// Relative fixes (visual odometry) taken in so far.
    pub fn relative_fixes(&self) -> u32 {
        self.relative_fixes
    }

    /// The covariance of the motion since the anchor, in the anchor's frame (forward,
    /// left, yaw): what dead reckoning added since, not the anchor's own heading error.
    pub fn motion_covariance_matrix(&self) -> Matrix3<f64> {
        let (_, h) = self.relative_h();
        h * self.covariance * h.transpose()
    }

    /// The motion since the anchor's position sigma along its worst direction, metres.
    pub fn motion_sigma_m(&self) -> f64 {
        let c = self.motion_covariance_matrix();
        let (a, b, d) = (c[(0, 0)], c[(0, 1)], c[(1, 1)]);
        let half_tr = 0.5 * (a + d);
        (half_tr + (0.25 * (a - d).powi(2) + b * b).sqrt()).max(0.0).sqrt()
    }

    /// The rotation from the site frame into the anchor's frame (x forward, y left).
    fn anchor_from_site(&self) -> Matrix3<f64> {
        let (s, c) = self.state[6].sin_cos();
        Matrix3::new(c, s, 0.0, -s, c, 0.0, 0.0, 0.0, 1.0)
    }

    /// The motion since the anchor in the anchor's frame, `h(x) = [R(ayaw)^T (p - a),
    /// yaw - ayaw]`, and its Jacobian. The map the visual odometry registers on was
    /// placed from the anchor's estimate, heading included: the motion it measures is
    /// the leg in that frame, which the anchor's own heading error does not change. (A
    /// measurement of `p - a` in the site frame would read every sideways error of the
    /// registration as a heading error of the anchor: 0.01 m over a 2 m leg is 0.3
    /// degrees, and over a campaign's mission the estimate's heading wandered 1.3
    /// degrees where the gyro's stayed within 0.18, docs/localisation.md.)
    fn relative_h(&self) -> (Vector3<f64>, SMatrix<f64, 3, N>) {
        let x = &self.state;
        let (dx, dy) = (x[0] - x[4], x[1] - x[5]);
        let (s, c) = x[6].sin_cos();
        let hx = Vector3::new(c * dx + s * dy, -s * dx + c * dy, wrap_pi(x[2] - x[6]));
        let mut h = SMatrix::<f64, 3, N>::zeros();
        h[(0, 0)] = c;
        h[(0, 1)] = s;
        h[(0, 4)] = -c;
        h[(0, 5)] = -s;
        h[(0, 6)] = hx[1];
        h[(1, 0)] = -s;
        h[(1, 1)] = c;
        h[(1, 4)] = s;
        h[(1, 5)] = -c;
        h[(1, 6)] = -hx[0];
        h[(2, 2)] = 1.0;
        h[(2, 6)] = -1.0;
        (hx, h)
    }

    /// The pose, `h(x) = [x, y, yaw]`, and its Jacobian.
    fn absolute_h(&self) -> (Vector3<f64>, SMatrix<f64, 3, N>) {
        let h = SMatrix::<f64, 3, N>::identity();
        (h * self.state, h)
    }

    /// The estimated pose.
    pub fn pose(&self) -> Pose2 {
        Pose2 { x_m: self.state[0], y_m: self.state[1], yaw_rad: self.state[2] }
    }

    /// The wheels' estimated scale (1 less the slip).
    pub fn scale(&self) -> f64 {
        self.state[3]
    }

    /// Fixes taken in so far.
    pub fn fixes(&self) -> u32 {
        self.fixes
    }

    /// The pose's covariance (x, y, yaw).
    pub fn pose_covariance_matrix(&self) -> Matrix3<f64> {
        self.covariance.fixed_view::<3, 3>(0, 0).into_owned()
    }

    /// The pose's covariance as the protocol carries it.
    pub fn pose_covariance(&self) -> PoseCovariance {
        let p = &self.covariance;
        PoseCovariance {
            xx_m2: p[(0, 0)],
            xy_m2: p[(0, 1)],
            yy_m2: p[(1, 1)],
            x_yaw_m_rad: p[(0, 2)],
            y_yaw_m_rad: p[(1, 2)],
            yaw_yaw_rad2: p[(2, 2)],
        }
    }

    /// The position's standard deviation along its worst direction, metres.
    pub fn sigma_m(&self) -> f64 {
        self.pose_covariance().sigma_max_m()
    }

    /// Applies the dead-reckoning increment from `before` to `after` (two successive
    /// poses of dead reckoning alone): its motion in the rover's frame at `before`,
    /// scaled by the wheels' scale, turned by its heading change.
    pub fn predict(&mut self, before: Pose2, after: Pose2) {
        let (dx, dy) = (after.x_m - before.x_m, after.y_m - before.y_m);
        let (c0, s0) = (before.yaw_rad.cos(), before.yaw_rad.sin());
        // The increment in the rover's frame at its start (forward, left).
        let (fwd, left) = (c0 * dx + s0 * dy, -s0 * dx + c0 * dy);
        let dyaw = wrap_pi(after.yaw_rad - before.yaw_rad);
        if !(fwd.is_finite() && left.is_finite() && dyaw.is_finite()) {
            return;
        }
        let d = fwd.hypot(left);
        if d == 0.0 && dyaw == 0.0 {
            return;
        }
        let (yaw, k) = (self.state[2], self.state[3]);
        let (c, s) = (yaw.cos(), yaw.sin());
        let (wx, wy) = (c * fwd - s * left, s * fwd + c * left);
        self.state[0] += k * wx;
        self.state[1] += k * wy;
        self.state[2] = wrap_pi(yaw + dyaw);
        // Jacobian of the state after with respect to the state before.
        let mut f = StateMatrix::identity();
        f[(0, 2)] = -k * wy;
        f[(1, 2)] = k * wx;
        f[(0, 3)] = wx;
        f[(1, 3)] = wy;
        // Noise in the rover's frame (along, across), then the heading and the scale.
        let p = &self.params;
        let (sa, sc) = (p.along_per_sqrt_m.powi(2) * d, p.across_per_sqrt_m.powi(2) * d);
        let rot = nalgebra::Matrix2::new(c, -s, s, c);
        let q_xy = rot * nalgebra::Matrix2::new(sa, 0.0, 0.0, sc) * rot.transpose();
        let mut q = StateMatrix::zeros();
        q.fixed_view_mut::<2, 2>(0, 0).copy_from(&q_xy);
        q[(2, 2)] = p.yaw_per_sqrt_m_rad.powi(2) * d + (p.yaw_per_rad * dyaw).powi(2);
        q[(3, 3)] = p.scale_walk_per_sqrt_m.powi(2) * d;
        self.covariance = f * self.covariance * f.transpose() + q;
        self.symmetrise();
    }

    /// The innovation of a measurement `z` of `h x` with covariance `r` (heading wrapped),
    /// the inverse of its covariance, and its squared Mahalanobis distance.
    fn innovation(
        &self,
        z: Vector3<f64>,
        r: &Matrix3<f64>,
        hx: Vector3<f64>,
        h: &SMatrix<f64, 3, N>,
    ) -> Result<(Vector3<f64>, Matrix3<f64>, f64), FixRefused> {
        if !z.iter().all(|v| v.is_finite()) || !r.iter().all(|v| v.is_finite()) {
            return Err(FixRefused::Invalid("not finite"));
        }
        let y = Vector3::new(z[0] - hx[0], z[1] - hx[1], wrap_pi(z[2] - hx[2]));
        let s = h * self.covariance * h.transpose() + r;
        let s_inv = s.try_inverse().ok_or(FixRefused::Invalid("singular covariance"))?;
        let chi2 = (y.transpose() * s_inv * y)[0];
        if !(chi2.is_finite() && chi2 >= 0.0) {
            return Err(FixRefused::Invalid("covariance not positive definite"));
        }
        Ok((y, s_inv, chi2))
    }

    fn gate(&self, y: &Vector3<f64>, chi2: f64) -> Result<f64, FixRefused> {
        if chi2 > self.params.gate_chi2 {
            return Err(FixRefused::Gate {
                distance_m: y[0].hypot(y[1]),
                yaw_deg: y[2].to_degrees(),
                chi2,
                gate: self.params.gate_chi2,
            });
        }
        Ok(chi2)
    }

    fn absolute_z(fix: &AbsoluteFix) -> Vector3<f64> {
        Vector3::new(fix.pose.x_m, fix.pose.y_m, fix.pose.yaw_rad)
    }

    /// Whether `fix` would pass the gate, and its squared Mahalanobis distance.
    pub fn check(&self, fix: &AbsoluteFix) -> Result<f64, FixRefused> {
        let (hx, h) = self.absolute_h();
        let (y, _, chi2) = self.innovation(Self::absolute_z(fix), &fix.covariance, hx, &h)?;
        self.gate(&y, chi2)
    }

    /// Takes in an absolute fix of the pose if it passes the gate ([`Self::check`]);
    /// a refused fix changes nothing.
    pub fn fix(&mut self, fix: &AbsoluteFix) -> Result<Correction, FixRefused> {
        let (hx, h) = self.absolute_h();
        let c = self.update(Self::absolute_z(fix), &fix.covariance, hx, &h)?;
        self.fixes += 1;
        Ok(c)
    }

    /// The measurement of the motion since the anchor that `fix` gives, in the anchor's
    /// frame, with its covariance: `fix.pose` is where the rover stands in the frame of
    /// the map placed from the anchor's estimate, `fix.covariance` in the site's axes.
    fn relative_z(&self, fix: &AbsoluteFix) -> (Vector3<f64>, Matrix3<f64>) {
        let a = self.anchor_pose();
        let rot = self.anchor_from_site();
        let d = Vector3::new(fix.pose.x_m - a.x_m, fix.pose.y_m - a.y_m, 0.0);
        let z = rot * d;
        let z = Vector3::new(z[0], z[1], wrap_pi(fix.pose.yaw_rad - a.yaw_rad));
        (z, rot * fix.covariance * rot.transpose())
    }

    /// Whether the visual odometry's `fix` would pass the gate ([`Self::relative_fix`]).
    pub fn check_relative(&self, fix: &AbsoluteFix) -> Result<f64, FixRefused> {
        let (z, r) = self.relative_z(fix);
        let (hx, h) = self.relative_h();
        let (y, _, chi2) = self.innovation(z, &r, hx, &h)?;
        self.gate(&y, chi2)
    }

    /// Takes in the visual odometry's measurement if it passes the gate: `fix.pose` is
    /// the rover's pose in the frame of the local map, which was placed from the
    /// anchor's estimate, and `fix.covariance` the registration's (module
    /// documentation). A refused one changes nothing.
    pub fn relative_fix(&mut self, fix: &AbsoluteFix) -> Result<Correction, FixRefused> {
        let (z, r) = self.relative_z(fix);
        let (hx, h) = self.relative_h();
        let c = self.update(z, &r, hx, &h)?;
        self.relative_fixes += 1;
        Ok(c)
    }

    fn update(
        &mut self,
        z: Vector3<f64>,
        r: &Matrix3<f64>,
        hx: Vector3<f64>,
        h: &SMatrix<f64, 3, N>,
    ) -> Result<Correction, FixRefused> {
        let (y, s_inv, chi2) = self.innovation(z, r, hx, h)?;
        self.gate(&y, chi2)?;
        let gain = self.covariance * h.transpose() * s_inv;
        let before = self.pose();
        self.state += gain * y;
        self.state[2] = wrap_pi(self.state[2]);
        self.state[6] = wrap_pi(self.state[6]);
        let [lo, hi] = self.params.scale_range;
        self.state[3] = self.state[3].clamp(lo, hi);
        // Joseph form keeps the covariance positive: (I - KH) P (I - KH)^T + K R K^T.
        let ikh = StateMatrix::identity() - gain * h;
        self.covariance = ikh * self.covariance * ikh.transpose() + gain * r * gain.transpose();
        self.symmetrise();
        let after = self.pose();
        Ok(Correction {
            moved_m: [after.x_m - before.x_m, after.y_m - before.y_m],
            turned_rad: wrap_pi(after.yaw_rad - before.yaw_rad),
            chi2,
        })
    }

    fn symmetrise(&mut self) {
        self.covariance = 0.5 * (self.covariance + self.covariance.transpose());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(x_m: f64, y_m: f64, yaw_rad: f64) -> Pose2 {
        Pose2 { x_m, y_m, yaw_rad }
    }

    /// Drives the localiser `n` steps of `step_m` straight along its heading as dead
    /// reckoning saw them.
    fn drive(loc: &mut Localiser, dr: &mut Pose2, n: usize, step_m: f64) {
        for _ in 0..n {
            let before = *dr;
            dr.x_m += step_m * dr.yaw_rad.cos();
            dr.y_m += step_m * dr.yaw_rad.sin();
            loc.predict(before, *dr);
        }
    }

    #[test]
    fn dead_reckoning_alone_is_followed_scaled_and_its_uncertainty_grows_with_distance() {
        let params = LocaliserParams { start_scale: 1.0, ..LocaliserParams::default() };
        let mut loc = Localiser::new(pose(1.0, 2.0, 0.0), params);
        let mut dr = pose(0.0, 0.0, 0.0);
        let s0 = loc.sigma_m();
        drive(&mut loc, &mut dr, 100, 0.1);
        assert!((loc.pose().x_m - 11.0).abs() < 1e-9 && (loc.pose().y_m - 2.0).abs() < 1e-9, "{:?}", loc.pose());
        let s10 = loc.sigma_m();
        drive(&mut loc, &mut dr, 100, 0.1);
        let s20 = loc.sigma_m();
        assert!(s0 < s10 && s10 < s20, "{s0} {s10} {s20}");
        // Standing still (no increment) changes nothing.
        let before = loc.clone();
        loc.predict(dr, dr);
        assert_eq!(loc, before);
        // A quarter turn in place, then straight: the increment is taken in the rover's frame.
        let turned = Pose2 { yaw_rad: std::f64::consts::FRAC_PI_2, ..dr };
        loc.predict(dr, turned);
        let mut dr = turned;
        drive(&mut loc, &mut dr, 10, 0.1);
        assert!((loc.pose().x_m - 21.0).abs() < 1e-9 && (loc.pose().y_m - 3.0).abs() < 1e-9, "{:?}", loc.pose());
        // A localiser whose start differs from dead reckoning's turns the increments with it.
        let mut rotated = Localiser::new(pose(0.0, 0.0, std::f64::consts::FRAC_PI_2), params);
        let mut dr = pose(5.0, 5.0, 0.0);
        drive(&mut rotated, &mut dr, 10, 0.1);
        assert!(rotated.pose().x_m.abs() < 1e-9 && (rotated.pose().y_m - 1.0).abs() < 1e-9, "{:?}", rotated.pose());
    }

    #[test]
    fn fixes_correct_the_pose_and_teach_the_slip() {
        // The wheels overstate the travel by 10 % (slip 0.1, beyond the 3 % expected):
        // after 100 m of odometry the rover truly made 90 m. Fixes with 5 cm of
        // noise-free error every 5 m.
        let mut loc = Localiser::new(pose(0.0, 0.0, 0.0), LocaliserParams::default());
        let mut dr = pose(0.0, 0.0, 0.0);
        let r = Matrix3::from_diagonal(&Vector3::new(0.05f64.powi(2), 0.05f64.powi(2), 0.2f64.to_radians().powi(2)));
        let mut truth_x = 0.0;
        for _ in 0..20 {
            drive(&mut loc, &mut dr, 50, 0.1);
            truth_x += 5.0 * 0.9;
            let c = loc.fix(&AbsoluteFix { pose: pose(truth_x, 0.0, 0.0), covariance: r }).unwrap();
            assert!(c.chi2 <= LocaliserParams::default().gate_chi2);
        }
        assert!((loc.pose().x_m - truth_x).abs() < 0.05, "{:?} vs {truth_x}", loc.pose());
        assert!((loc.scale() - 0.9).abs() < 0.02, "the slip was learnt: scale {}", loc.scale());
        assert!(loc.sigma_m() < 0.06, "{}", loc.sigma_m());
        assert_eq!(loc.fixes(), 20);
        // Then 10 m without a fix: the learnt scale keeps dead reckoning close.
        drive(&mut loc, &mut dr, 100, 0.1);
        truth_x += 9.0;
        assert!((loc.pose().x_m - truth_x).abs() < 0.25, "{} vs {truth_x}", loc.pose().x_m);
    }

    #[test]
    fn the_growth_does_not_depend_on_how_finely_dead_reckoning_is_sampled() {
        let mut fine = Localiser::new(pose(0.0, 0.0, 0.0), LocaliserParams::default());
        let mut coarse = fine.clone();
        let (mut a, mut b) = (pose(0.0, 0.0, 0.0), pose(0.0, 0.0, 0.0));
        drive(&mut fine, &mut a, 1000, 0.01);
        drive(&mut coarse, &mut b, 10, 1.0);
        let (f, c) = (fine.pose_covariance_matrix(), coarse.pose_covariance_matrix());
        // The same within 1 % (seen 0.3 %): only the scale's random walk, added after each
        // increment, is integrated more finely by the finer sampling.
        assert!((f - c).norm() < 0.01 * c.norm(), "{f} {c}");
        // Over 100 m without a fix: the along-track sigma is, in quadrature, the scale's
        // 3 % of the distance (3 m), its walk's (0.003 per root metre: 1.7 m), the
        // random walk's 0.95 m and the start's 5 cm: 3.6 m.
        let mut long = Localiser::new(pose(0.0, 0.0, 0.0), LocaliserParams::default());
        let mut dr = pose(0.0, 0.0, 0.0);
        drive(&mut long, &mut dr, 100, 1.0);
        let along = long.pose_covariance().xx_m2.sqrt();
        let k_part2 = 100f64.powi(2) * 0.03f64.powi(2) + 0.003f64.powi(2) * 100f64.powi(3) / 3.0;
        let expected = (0.05f64.powi(2) + k_part2 + 0.009 * 100.0).sqrt();
        assert!((along - expected).abs() < 0.1, "{along} vs about {expected}");
    }

    #[test]
    fn visual_odometry_measures_the_motion_since_the_anchor_and_teaches_the_slip() {
        // 10 % of slip; the map placed from the estimate at each stop (the anchor) is
        // where the ground truly is relative to that estimate, so registering on it
        // measures the true motion since: the estimate at the anchor plus the true motion.
        let mut loc = Localiser::new(pose(0.0, 0.0, 0.0), LocaliserParams::default());
        let mut dr = pose(0.0, 0.0, 0.0);
        let r = Matrix3::from_diagonal(&Vector3::new(0.02f64.powi(2), 0.02f64.powi(2), 0.1f64.to_radians().powi(2)));
        let mut truth_x = 0.0;
        let mut err_at_anchor = loc.pose().x_m - truth_x;
        for _ in 0..50 {
            drive(&mut loc, &mut dr, 20, 0.1);
            truth_x += 2.0 * 0.9;
            let a = loc.anchor_pose();
            // The leg's uncertainty alone, not the whole estimate's.
            assert!(loc.motion_sigma_m() < loc.sigma_m() + 1e-12);
            let measured = pose(a.x_m + (truth_x - (a.x_m - err_at_anchor)), a.y_m, a.yaw_rad);
            loc.relative_fix(&AbsoluteFix { pose: measured, covariance: r }).unwrap();
            loc.anchor();
            err_at_anchor = loc.pose().x_m - truth_x;
        }
        assert_eq!((loc.relative_fixes(), loc.fixes()), (50, 0));
        assert!((loc.scale() - 0.9).abs() < 0.01, "the slip was learnt: scale {}", loc.scale());
        // 90 m of true travel: dead reckoning alone is 10 m off; the odometry keeps the
        // error to the first leg's (before the scale was learnt) and the legs' noise.
        assert!((loc.pose().x_m - truth_x).abs() < 0.3, "{} vs {truth_x}", loc.pose().x_m);
        // Relative fixes alone never make the absolute position certain: the estimate's
        // uncertainty still grows (its first leg and the start's sigma remain).
        assert!(loc.sigma_m() > 0.05, "{}", loc.sigma_m());
        // A measurement far from the motion dead reckoning saw is refused, nothing changed.
        drive(&mut loc, &mut dr, 20, 0.1);
        let before = loc.clone();
        let a = loc.anchor_pose();
        let far = pose(a.x_m + 4.0, a.y_m, a.yaw_rad);
        assert!(matches!(loc.relative_fix(&AbsoluteFix { pose: far, covariance: r }), Err(FixRefused::Gate { .. })));
        assert_eq!(loc, before);
    }

    #[test]
    fn the_visual_odometrys_sideways_noise_does_not_turn_the_heading() {
        // A straight drive along x; the map of each stop is placed from the estimate,
        // heading included, so the registration measures the true leg in the anchor's
        // frame, here with 1 cm of seeded sideways noise per leg. The heading is the
        // gyro's alone: dead reckoning's heading is exact, and so must the estimate's stay.
        let mut loc = Localiser::new(pose(0.0, 0.0, 0.0), LocaliserParams::default());
        let mut dr = pose(0.0, 0.0, 0.0);
        let r = Matrix3::from_diagonal(&Vector3::new(0.01f64.powi(2), 0.01f64.powi(2), 0.1745f64.powi(2)));
        let mut seed = 7u64;
        let mut noise = || {
            // A uniform draw in [-1, 1] from a 64-bit LCG (Knuth's constants).
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        };
        let mut worst_deg: f64 = 0.0;
        for _ in 0..100 {
            drive(&mut loc, &mut dr, 20, 0.1);
            let a = loc.anchor_pose();
            let (s, c) = a.yaw_rad.sin_cos();
            // The true leg, 2 m ahead less 3 % of slip, and 1.7 cm of noise at most sideways.
            let (fwd, left) = (1.94, 0.017 * noise());
            let measured = pose(a.x_m + c * fwd - s * left, a.y_m + s * fwd + c * left, loc.pose().yaw_rad);
            loc.relative_fix(&AbsoluteFix { pose: measured, covariance: r }).unwrap();
            loc.anchor();
            worst_deg = worst_deg.max(loc.pose().yaw_rad.to_degrees().abs());
        }
        // Measured: 0.002 degrees at worst; the measurement of 25 Dec morning (pose -
        // anchor in the site frame) turned it by up to 0.137 degrees.
        println!("the heading wandered {worst_deg:.4} degrees at worst");
        assert!(worst_deg < 0.02, "the heading wandered {worst_deg:.3} degrees");
        assert!((loc.scale() - 0.97).abs() < 0.01, "scale {}", loc.scale());
    }

    #[test]
    fn a_fix_far_from_the_estimate_is_refused_and_changes_nothing() {
        let mut loc = Localiser::new(pose(0.0, 0.0, 0.0), LocaliserParams::default());
        let mut dr = pose(0.0, 0.0, 0.0);
        drive(&mut loc, &mut dr, 50, 0.1);
        let r = Matrix3::from_diagonal(&Vector3::new(0.01, 0.01, 1e-4));
        let before = loc.clone();
        let e = loc.fix(&AbsoluteFix { pose: pose(loc.pose().x_m + 3.0, 0.0, 0.0), covariance: r }).unwrap_err();
        assert!(matches!(e, FixRefused::Gate { .. }), "{e}");
        assert!(e.to_string().contains("from the estimate"), "{e}");
        assert_eq!(loc, before);
        let bad = AbsoluteFix { pose: pose(f64::NAN, 0.0, 0.0), covariance: r };
        assert!(matches!(loc.fix(&bad), Err(FixRefused::Invalid(_))));
        assert_eq!(loc, before);
        // The same offset is accepted once the estimate is uncertain enough (after a long drive).
        drive(&mut loc, &mut dr, 2000, 0.1);
        let c = loc.fix(&AbsoluteFix { pose: pose(loc.pose().x_m + 3.0, 0.0, 0.0), covariance: r }).unwrap();
        assert!(c.moved_m[0] > 2.5, "{c:?}");
    }

    #[test]
    fn the_covariance_is_reported_as_the_protocol_carries_it() {
        let mut loc = Localiser::new(pose(0.0, 0.0, std::f64::consts::FRAC_PI_4), LocaliserParams::default());
        let mut dr = pose(0.0, 0.0, 0.0);
        drive(&mut loc, &mut dr, 100, 0.1);
        let c = loc.pose_covariance();
        // Along track (north-east) grows most: x and y are correlated.
        assert!(c.xy_m2 > 0.0 && c.xx_m2 > 0.0 && c.yy_m2 > 0.0, "{c:?}");
        assert!((c.sigma_max_m() - loc.sigma_m()).abs() < 1e-12);
        assert!(c.sigma_max_m() >= c.xx_m2.sqrt() && c.sigma_max_m() >= c.yy_m2.sqrt());
    }
}
