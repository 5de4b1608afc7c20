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
//! and where on the body it was felt (never where the rover or an obstacle
//! truly is, nor its size). The truth travels only under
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

/// Why the chassis stopped itself, as its own sensors tell it: never where the
/// rover or an obstacle truly is, nor how tall the obstacle is.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum HardwareFault {
    /// The next pose would tip beyond the chassis limits.
    TipOver {
        /// Roll the move would reach, degrees.
        roll_deg: f64,
        /// Pitch the move would reach, degrees.
        pitch_deg: f64,
    },
    /// The belly pan's contact switches tripped: something under the body
    /// reached higher than the ground clearance. The chassis stopped at once,
    /// before the step that would have pressed on it.
    BellyContact {
        /// Where along the belly pan it was felt (body x: forward).
        along: BodyAlong,
        /// Which side of the belly pan felt it (body y: left).
        side: BodySide,
        /// The forward speed commanded when it was felt, metres per second
        /// (negative: driving backwards).
        commanded_speed_mps: f64,
        /// The turn rate commanded when it was felt, radians per second, left positive.
        commanded_turn_rate_radps: f64,
    },
    /// The move would leave the simulated site.
    OutOfSite,
}

/// A third of the belly pan along the body's x axis (forward).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum BodyAlong {
    /// The front third.
    Front,
    /// The middle third.
    Middle,
    /// The rear third.
    Rear,
}

/// A third of the belly pan across the body's y axis (left).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum BodySide {
    /// The left third.
    Left,
    /// The centre third.
    Centre,
    /// The right third.
    Right,
}

impl std::fmt::Display for BodyAlong {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            BodyAlong::Front => "front",
            BodyAlong::Middle => "middle",
            BodyAlong::Rear => "rear",
        })
    }
}

impl std::fmt::Display for BodySide {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            BodySide::Left => "left",
            BodySide::Centre => "centre",
            BodySide::Right => "right",
        })
    }
}

impl std::fmt::Display for HardwareFault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            HardwareFault::TipOver { roll_deg, pitch_deg } => {
                write!(f, "tip-over risk (roll {roll_deg:.1} deg, pitch {pitch_deg:.1} deg)")
            }
            HardwareFault::BellyContact { along, side, commanded_speed_mps, commanded_turn_rate_radps } => write!(
                f,
                "belly contact at the {along} {side} of the body pan \
                 (commanded {commanded_speed_mps:.2} m/s, {commanded_turn_rate_radps:.2} rad/s)"
            ),
            HardwareFault::OutOfSite => f.write_str("the move would leave the site"),
        }
    }
}

/// The wheel encoders' odometry since power-on.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct WheelOdometry {
    /// Distance the wheels travelled, metres, with the encoders' scale error
    /// (slip included: the wheels turn, the rover does not).
    pub distance_m: f64,
    /// Heading change from the left and right wheels' differential travel,
    /// radians, counter-clockwise (left) positive.
    pub heading_rad: f64,
}

/// An IMU reading in the body frame (x forward, y left, z up), averaged over
/// the period it covers (a physics step, or a sensor period).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ImuReading {
    /// Mean angular rate over the period, rad/s, body axes (with bias and noise):
    /// the rotation vector between the attitudes at the start and the end of
    /// the period, divided by its duration.
    pub gyro_radps: [f64; 3],
    /// Mean specific force over the period, m/s^2, body axes (gravity's reaction when still).
    pub accel_mps2: [f64; 3],
}

/// The rover body's full pose in the site frame (x east, y north, z up):
/// the position of the body origin (on the ground between the wheels) and the
/// attitude of the body axes (x forward, y left, z up). Roll > 0 left side up,
/// pitch > 0 nose up, yaw counter-clockwise from east, radians; the rotation
/// `world_from_body` is `Rz(yaw) * Ry(-pitch) * Rx(roll)`.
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
