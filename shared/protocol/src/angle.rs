//! Plane angles, radians: the one wrapping rule shared by the rover (its
//! headings and heading errors) and the simulator.

use std::f64::consts::{PI, TAU};

/// `angle_rad` brought into `[-pi, pi)` by whole turns (an angle of exactly
/// `pi` becomes `-pi`). Not finite in, not finite out.
pub fn wrap_pi(angle_rad: f64) -> f64 {
    (angle_rad + PI).rem_euclid(TAU) - PI
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wraps_by_whole_turns_into_minus_pi_to_pi() {
        assert_eq!(wrap_pi(0.0), 0.0);
        assert_eq!(wrap_pi(1.0), 1.0);
        assert_eq!(wrap_pi(-1.0), -1.0);
        // Three quarters of a turn left is a quarter turn right.
        assert!((wrap_pi(1.5 * PI) + 0.5 * PI).abs() < 1e-15);
        assert!((wrap_pi(-1.5 * PI) - 0.5 * PI).abs() < 1e-15);
        // Whole turns vanish.
        assert!((wrap_pi(0.25 + 3.0 * TAU) - 0.25).abs() < 1e-12);
        assert!((wrap_pi(0.25 - 5.0 * TAU) - 0.25).abs() < 1e-12);
        // The half-open interval: pi itself lands on -pi.
        assert_eq!(wrap_pi(PI), -PI);
        assert_eq!(wrap_pi(-PI), -PI);
        for k in -40..=40 {
            let a = k as f64 * 0.37;
            let w = wrap_pi(a);
            assert!((-PI..PI).contains(&w), "{a} -> {w}");
            let turns = (a - w) / TAU;
            assert!((turns - turns.round()).abs() < 1e-12, "{a} -> {w}: not whole turns");
        }
        assert!(wrap_pi(f64::NAN).is_nan());
    }
}
