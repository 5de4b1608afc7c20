//! The rover's hardware as seen on the Mars network (served by orbiter-sim, on
//! board, with no light time), and the evaluation truth.
//!
//! | key | message | from, to |
//! |---|---|---|
//! | [`keys::HW_DRIVE`](crate::keys::HW_DRIVE) | [`Message::Drive`](crate::Message::Drive): speed and turn rate, held for `hold_s` | rover to locomotion |
//! | [`keys::HW_CAPTURE`](crate::keys::HW_CAPTURE) | [`Message::CaptureRequest`](crate::Message::CaptureRequest): point the pan-tilt mast, capture the three cameras | rover to mast |
//! | [`keys::HW_IMAGE`](crate::keys::HW_IMAGE) | [`Message::CameraImage`](crate::Message::CameraImage): one camera's image of a capture | mast to rover |
//! | [`keys::HW_SENSORS`](crate::keys::HW_SENSORS) | [`Message::Sensors`](crate::Message::Sensors): wheel odometry, IMU, mast, fault | chassis to rover, periodic |
//! | [`keys::EVAL_POSE`](crate::keys::EVAL_POSE) | [`Message::TruthPose`](crate::Message::TruthPose): the rover's true 3-D pose | simulator to evaluation only |
//! | [`keys::EVAL_SITE`](crate::keys::EVAL_SITE) | [`Message::TruthSite`](crate::Message::TruthSite): the site's configuration | simulator to evaluation only |
//!
//! Everything a rover may read here is what real hardware would measure: the
//! odometry and the IMU carry noise and bias, and a fault says what tripped
//! (never where the rover or the rock truly is). The truth travels only under
//! `vap/mars/eval/**`, which the rover never subscribes to.

use serde::{Deserialize, Serialize};

/// A drive command: forward speed and turn rate (an arc of radius
/// `speed_mps / turn_rate_radps`; speed 0 turns in place).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DriveCommand {
    /// Forward speed, metres per second (negative: backwards).
    pub speed_mps: f64,
    /// Turn rate, radians per second, counter-clockwise (left) positive.
    pub turn_rate_radps: f64,
    /// Mission seconds the command holds; the locomotion stops if no new
    /// command arrives by then (a watchdog against a silent controller).
    pub hold_s: f64,
}

impl DriveCommand {
    /// Stop.
    pub fn stop() -> Self {
        DriveCommand { speed_mps: 0.0, turn_rate_radps: 0.0, hold_s: 0.0 }
    }

    /// An arc of `radius_m` (left positive; infinite: straight) at `speed_mps`.
    pub fn arc(speed_mps: f64, radius_m: f64, hold_s: f64) -> Self {
        let turn_rate_radps = if radius_m.is_finite() && radius_m != 0.0 { speed_mps / radius_m } else { 0.0 };
        DriveCommand { speed_mps, turn_rate_radps, hold_s }
    }

    /// Whether the command moves the rover.
    pub fn moves(&self) -> bool {
        self.speed_mps != 0.0 || self.turn_rate_radps != 0.0
    }
}

/// Why the chassis stopped itself.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum HardwareFault {
    /// The next pose would tip beyond the chassis limits.
    TipOver {
        /// Roll the move would reach, degrees.
        roll_deg: f64,
        /// Pitch the move would reach, degrees.
        pitch_deg: f64,
    },
    /// A rock under the body is taller than the ground clearance.
    RockStrike {
        /// The rock's height, metres (what the belly sensor measures).
        height_m: f64,
    },
    /// The move would leave the simulated site.
    OutOfSite,
}

impl std::fmt::Display for HardwareFault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            HardwareFault::TipOver { roll_deg, pitch_deg } => {
                write!(f, "tip-over risk (roll {roll_deg:.1} deg, pitch {pitch_deg:.1} deg)")
            }
            HardwareFault::RockStrike { height_m } => {
                write!(f, "rock of {height_m:.2} m under the body, taller than the clearance")
            }
            HardwareFault::OutOfSite => f.write_str("the move would leave the site"),
        }
    }
}

/// An IMU reading in the body frame (x forward, y left, z up), averaged over
/// the sensor period.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ImuReading {
    /// Mean angular rate over the period, rad/s, body axes (with bias and noise).
    pub gyro_radps: [f64; 3],
    /// Mean specific force over the period, m/s^2, body axes (gravity's reaction when still).
    pub accel_mps2: [f64; 3],
}

/// A full pose in the site frame (x east, y north, z up): roll > 0 left side
/// up, pitch > 0 nose up, yaw counter-clockwise from east, radians.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose3 {
    /// East, metres.
    pub x_m: f64,
    /// North, metres.
    pub y_m: f64,
    /// Up, metres.
    pub z_m: f64,
    /// Roll, radians.
    pub roll_rad: f64,
    /// Pitch, radians.
    pub pitch_rad: f64,
    /// Yaw, radians.
    pub yaw_rad: f64,
}
