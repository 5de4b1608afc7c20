//! The messages of the mission.

use serde::{Deserialize, Serialize};
use vap_clock::MissionTime;

use crate::Node;
use crate::hardware::{DriveCommand, HardwareFault, ImuReading, Pose3, WheelOdometry};
use crate::teleprogram::Teleprogram;

/// The kind of a [`Message`], carried in the envelope header.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MessageKind {
    /// [`Message::TeleprogramUpload`].
    TeleprogramUpload,
    /// [`Message::TeleprogramAck`].
    TeleprogramAck,
    /// [`Message::Telemetry`].
    Telemetry,
    /// [`Message::TaskEvent`].
    TaskEvent,
    /// [`Message::ImageProduct`].
    ImageProduct,
    /// [`Message::DataProduct`].
    DataProduct,
    /// [`Message::Heartbeat`].
    Heartbeat,
    /// [`Message::LinkStats`].
    LinkStats,
    /// [`Message::Drive`].
    Drive,
    /// [`Message::CaptureRequest`].
    CaptureRequest,
    /// [`Message::CameraImage`].
    CameraImage,
    /// [`Message::Sensors`].
    Sensors,
    /// [`Message::TruthPose`].
    TruthPose,
    /// [`Message::TruthSite`].
    TruthSite,
    /// [`Message::TransportAck`].
    TransportAck,
}

impl MessageKind {
    /// Every kind.
    pub const ALL: [MessageKind; 15] = [
        MessageKind::TeleprogramUpload,
        MessageKind::TeleprogramAck,
        MessageKind::Telemetry,
        MessageKind::TaskEvent,
        MessageKind::ImageProduct,
        MessageKind::DataProduct,
        MessageKind::Heartbeat,
        MessageKind::LinkStats,
        MessageKind::Drive,
        MessageKind::CaptureRequest,
        MessageKind::CameraImage,
        MessageKind::Sensors,
        MessageKind::TruthPose,
        MessageKind::TruthSite,
        MessageKind::TransportAck,
    ];

    /// The snake_case name used in keys, logs and `summary.json`.
    pub fn name(self) -> &'static str {
        match self {
            MessageKind::TeleprogramUpload => "teleprogram_upload",
            MessageKind::TeleprogramAck => "teleprogram_ack",
            MessageKind::Telemetry => "telemetry",
            MessageKind::TaskEvent => "task_event",
            MessageKind::ImageProduct => "image_product",
            MessageKind::DataProduct => "data_product",
            MessageKind::Heartbeat => "heartbeat",
            MessageKind::LinkStats => "link_stats",
            MessageKind::Drive => "drive",
            MessageKind::CaptureRequest => "capture_request",
            MessageKind::CameraImage => "camera_image",
            MessageKind::Sensors => "sensors",
            MessageKind::TruthPose => "truth_pose",
            MessageKind::TruthSite => "truth_site",
            MessageKind::TransportAck => "transport_ack",
        }
    }

    /// Link priority: higher goes first. Commands and their acknowledgements
    /// before events, events before telemetry, telemetry before bulk data.
    pub fn priority(self) -> Priority {
        match self {
            MessageKind::TeleprogramUpload
            | MessageKind::TeleprogramAck
            | MessageKind::Drive
            | MessageKind::CaptureRequest
            | MessageKind::TransportAck => Priority::Command,
            MessageKind::TaskEvent | MessageKind::Heartbeat => Priority::Event,
            MessageKind::Telemetry
            | MessageKind::LinkStats
            | MessageKind::Sensors
            | MessageKind::TruthPose
            | MessageKind::TruthSite => Priority::Telemetry,
            MessageKind::ImageProduct | MessageKind::DataProduct | MessageKind::CameraImage => Priority::Bulk,
        }
    }
}

/// Link priority classes, lowest first: the one priority of a message, for the
/// link's queues (`vap_link::model`) and the reliable transport's streams alike.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Priority {
    /// Images, worksite models, science data.
    Bulk = 0,
    /// Periodic state.
    Telemetry = 1,
    /// Task events and heartbeats.
    Event = 2,
    /// Teleprograms and their acknowledgements.
    Command = 3,
}

impl Priority {
    /// Every priority, highest (first to go) first.
    pub const ALL: [Priority; 4] = [Priority::Command, Priority::Event, Priority::Telemetry, Priority::Bulk];

    /// Its place in [`Priority::ALL`]: 0 for the highest.
    pub fn rank(self) -> usize {
        Priority::Command as usize - self as usize
    }
}

/// A planar pose in the site (world) frame: x east, y north, yaw counter-clockwise from east.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose2 {
    /// East, metres.
    pub x_m: f64,
    /// North, metres.
    pub y_m: f64,
    /// Heading, radians, counter-clockwise from east.
    pub yaw_rad: f64,
}

/// The covariance of a planar pose estimate ([`Pose2`]'s x, y and yaw): the symmetric
/// 3 x 3 matrix by its upper triangle.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseCovariance {
    /// Variance of x, square metres.
    pub xx_m2: f64,
    /// Covariance of x and y, square metres.
    pub xy_m2: f64,
    /// Variance of y, square metres.
    pub yy_m2: f64,
    /// Covariance of x and yaw, metre radians.
    pub x_yaw_m_rad: f64,
    /// Covariance of y and yaw, metre radians.
    pub y_yaw_m_rad: f64,
    /// Variance of yaw, square radians.
    pub yaw_yaw_rad2: f64,
}

impl PoseCovariance {
    /// The standard deviation of the position along its worst direction, metres (the
    /// square root of the x-y block's larger eigenvalue).
    pub fn sigma_max_m(&self) -> f64 {
        let (a, b, c) = (self.xx_m2, self.xy_m2, self.yy_m2);
        let mean = 0.5 * (a + c);
        let half_gap = (0.25 * (a - c).powi(2) + b * b).sqrt();
        (mean + half_gap).max(0.0).sqrt()
    }
}

/// What became of the absolute fix of one stop ([`TaskEventKind::Localised`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum FixOutcome {
    /// No fix was tried: the rover has no map to localise against.
    NoMap,
    /// The fix was taken into the estimate.
    Applied {
        /// How the fix was made (e.g. `dem-registration`).
        method: String,
        /// What the fix moved the estimate by, site frame, metres.
        correction_m: [f64; 2],
        /// What it turned the estimate by, degrees.
        correction_yaw_deg: f64,
        /// The robust RMS of the height residuals at the fix, metres.
        residual_m: f64,
        /// The fix's own position uncertainty (worst direction, one sigma), metres.
        sigma_m: f64,
    },
    /// The fix was refused: the estimate keeps dead reckoning, its uncertainty growing.
    Refused {
        /// How the fix was tried.
        method: String,
        /// Why it was refused (flat ground, ambiguous, too few posts, too far from the
        /// estimate, ...).
        reason: String,
    },
}

impl std::fmt::Display for FixOutcome {
    /// In words, for event tables and logs.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FixOutcome::NoMap => f.write_str("no fix (no map on board)"),
            FixOutcome::Applied { method, correction_m, correction_yaw_deg, residual_m, sigma_m } => write!(
                f,
                "{method} fix applied: moved ({:.2}, {:.2}) m, turned {correction_yaw_deg:.2} deg, residual {residual_m:.3} m, sigma {sigma_m:.2} m",
                correction_m[0], correction_m[1]
            ),
            FixOutcome::Refused { method, reason } => write!(f, "{method} fix refused: {reason}"),
        }
    }
}

/// What the rover is doing.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RoverState {
    /// No teleprogram, or finished.
    Idle,
    /// Driving along a route.
    Moving,
    /// Waiting.
    Waiting,
    /// Running a worksite experiment.
    Experimenting,
    /// Sending data home.
    Transmitting,
    /// Stopped on a fault; waits for Earth.
    Fault,
    /// Modelling the worksite (a panorama of mast captures).
    Modelling,
}

/// The acknowledgement of a teleprogram upload.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum AckOutcome {
    /// Validated on board and queued for execution.
    Accepted,
    /// Refused before anything was executed.
    Rejected {
        /// The index of the offending task, if the problem is in a task.
        task_index: Option<u32>,
        /// Why.
        reason: String,
    },
}

/// What happened to a task.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum TaskEventKind {
    /// The task began.
    Started,
    /// The task finished as asked.
    Completed,
    /// The task could not be done.
    Failed {
        /// Why.
        reason: String,
    },
    /// A `follow_route` left its route for an alternative of the network, on board
    /// (a decision the rover reports home).
    Rerouted {
        /// The route it left.
        from_route: String,
        /// The route it now follows.
        to_route: String,
        /// Where it turned back to join it: the branch point, metres.
        via_m: [f64; 2],
        /// What blocked the route it left.
        reason: String,
    },
    /// The rover stopped and looked along the stretch ahead with its mast (a perception
    /// cycle on board).
    Perceived {
        /// Where it stood (its estimate), metres.
        at_m: [f64; 2],
        /// Captures taken (each of the three cameras).
        views: u32,
        /// How far ahead along its path it saw clear ground, metres.
        clear_m: f64,
        /// What it saw blocking the path, if anything, in words.
        blocked_by: Option<String>,
        /// The processor time of the look on board, milliseconds.
        compute_ms: f64,
        /// Known 5 cm posts of its fused local map after the look: the density of
        /// what it has seen (protocol v11).
        known_posts: u32,
    },
    /// The rover left its path round what it saw blocking it, on a detour it planned
    /// on its own map, and rejoins the path beyond it.
    Detoured {
        /// Where it stood when it decided, metres.
        at_m: [f64; 2],
        /// Where the path was blocked, metres.
        blocked_at_m: [f64; 2],
        /// By what, in words.
        by: String,
        /// Where the detour rejoins the path, metres.
        rejoin_m: [f64; 2],
        /// The detour's length, metres.
        length_m: f64,
    },
    /// A `model_worksite` made its product.
    Modelled {
        /// The product.
        product: String,
        /// Captures fused.
        captures: u32,
        /// Fraction of the modelled square with a height.
        known_fraction: f64,
        /// Files made.
        files: u32,
        /// Their bytes.
        bytes: u64,
        /// On-board computation, milliseconds (captures not counted).
        compute_ms: f64,
    },
    /// A `transmit` sent a product's files within its quota.
    Transmitted {
        /// The product.
        product: String,
        /// Files sent.
        files: u32,
        /// Their bytes.
        bytes: u64,
        /// Files left on board: too big for what was left of the quota.
        withheld: Vec<String>,
    },
    /// Where the rover thinks it is at a stop, after the stop's absolute fix (or its
    /// refusal): one event per stop (look) of a seeing rover.
    Localised {
        /// The mission time of the stop (its estimate is of that instant).
        stopped: MissionTime,
        /// The estimate (dead reckoning fused with the fixes), site frame, metres.
        at_m: [f64; 2],
        /// Its heading, degrees counter-clockwise from east.
        yaw_deg: f64,
        /// Where dead reckoning alone puts the rover, site frame, metres.
        dead_reckoning_m: [f64; 2],
        /// The estimate's position uncertainty (worst direction, one sigma), metres.
        sigma_m: f64,
        /// The fix of this stop.
        fix: FixOutcome,
        /// The visual odometry of this stop (its first capture registered on the local
        /// map of the stops before, method `visual-odometry`), taken in before the fix
        /// (protocol v12).
        odometry: FixOutcome,
    },
    /// Every task of the program has been run (the last event of a program).
    ProgramCompleted {
        /// How many tasks completed.
        completed: u32,
        /// How many failed.
        failed: u32,
    },
}

/// Counters of one link direction.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DirectionStats {
    /// Messages accepted into the queue.
    pub messages_in: u64,
    /// Bytes accepted into the queue.
    pub bytes_in: u64,
    /// Messages delivered on the far side.
    pub messages_delivered: u64,
    /// Bytes delivered on the far side.
    pub bytes_delivered: u64,
    /// Messages dropped (queue full, configured loss, undecodable).
    pub dropped: u64,
    /// Messages waiting or in transmission.
    pub queue_depth: u64,
    /// Bytes waiting or in transmission.
    pub queue_bytes: u64,
}

/// Metadata of an orbiter image.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ImageMeta {
    /// Product identifier.
    pub product_id: String,
    /// Which orbiter view (1 near nadir, 2 off nadir).
    pub view: u8,
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Ground sample distance, metres per pixel.
    pub gsd_m: f64,
    /// Mission time of acquisition.
    pub acquired: MissionTime,
    /// The view's camera model in the project's camera-file JSON (`vap_geometry::Camera`,
    /// world frame: the site's), empty when unknown.
    pub camera_json: String,
}

/// A message of the mission.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Message {
    /// Earth to rover: a task-level teleprogram, signed ([`crate::signing`]).
    TeleprogramUpload {
        /// The program.
        program: Teleprogram,
        /// The upload's sequence number: strictly greater than every earlier upload's.
        sequence: u64,
        /// The operator key's ed25519 signature of [`crate::signing::signed_bytes`]
        /// (64 bytes).
        signature: Vec<u8>,
    },
    /// Rover to Earth: the teleprogram was accepted or rejected.
    TeleprogramAck {
        /// The program's id.
        program_id: String,
        /// The sequence number of the upload acknowledged (what its sender claimed,
        /// when the upload was refused for its signature).
        sequence: u64,
        /// Accepted, or rejected with the reason.
        outcome: AckOutcome,
    },
    /// Rover to Earth: periodic state.
    Telemetry {
        /// Pose estimate in the site frame.
        world_from_rover: Pose2,
        /// The estimate's covariance.
        pose_covariance: PoseCovariance,
        /// The task being executed, if any.
        current_task: Option<String>,
        /// What the rover is doing.
        state: RoverState,
        /// Distance driven since start, metres.
        odometry_m: f64,
    },
    /// Rover to Earth: a task began, ended, or the program finished.
    TaskEvent {
        /// The program's id.
        program_id: String,
        /// The task's id (empty for program-level events).
        task_id: String,
        /// The task's index in the program.
        task_index: u32,
        /// What happened.
        event: TaskEventKind,
    },
    /// Orbiter to Earth: an image product.
    ImageProduct {
        /// What the image is.
        meta: ImageMeta,
        /// 8-bit grey pixels, row-major (`width` x `height`; empty when only announced).
        pixels: Vec<u8>,
    },
    /// Rover to Earth: one file of a product sent by a `transmit` task.
    DataProduct {
        /// Product identifier: `<program>/<task>/<file_name>`.
        product_id: String,
        /// What it contains (free text, e.g. `"worksite DEM (GeoTIFF)"`).
        description: String,
        /// The file's name, as Earth writes it (no folder).
        file_name: String,
        /// Its media type, e.g. `image/tiff`.
        media_type: String,
        /// Its priority within the product (0 first).
        priority: u8,
        /// The file's bytes.
        data: Vec<u8>,
    },
    /// Any node: I am alive.
    Heartbeat {
        /// Which node.
        node: Node,
        /// Mission time at which that node started.
        started: MissionTime,
    },
    /// Link to both networks: link statistics.
    LinkStats {
        /// Earth to Mars.
        uplink: DirectionStats,
        /// Mars to Earth.
        downlink: DirectionStats,
        /// Mars to Earth over the orbiter's own relay link (orbiter products).
        orbiter: DirectionStats,
        /// One-way light time now, seconds.
        light_time_s: f64,
        /// Whether the contact window is open now, per direction (uplink, downlink).
        contact: (bool, bool),
        /// Payloads on carried keys that could not be decoded.
        malformed: u64,
    },
    /// Rover to its locomotion (Mars network, [`crate::keys::HW_DRIVE`]): drive.
    Drive {
        /// The command (replaces the previous one).
        command: DriveCommand,
    },
    /// Rover to its mast (Mars network, [`crate::keys::HW_CAPTURE`]): point the
    /// pan-tilt head, then capture the three cameras.
    CaptureRequest {
        /// Chosen by the rover; echoed in the images.
        request_id: u64,
        /// Pan, degrees, left positive.
        pan_deg: f64,
        /// Tilt, degrees, down positive.
        tilt_deg: f64,
        /// Side of the square images, pixels.
        size_px: u32,
    },
    /// Mast to rover (Mars network, [`crate::keys::HW_IMAGE`]): one camera's image of a capture.
    CameraImage {
        /// The request's id.
        request_id: u64,
        /// Which mast camera: 1 (reference), 2 (one baseline to its right), 3 (one baseline above it).
        camera: u8,
        /// Width, pixels.
        width: u32,
        /// Height, pixels.
        height: u32,
        /// Pan of the head at capture, degrees.
        pan_deg: f64,
        /// Tilt of the head at capture, degrees.
        tilt_deg: f64,
        /// 8-bit grey pixels, row-major.
        pixels: Vec<u8>,
    },
    /// Chassis to rover (Mars network, [`crate::keys::HW_SENSORS`]): what the
    /// rover's own sensors measured over the last period.
    Sensors {
        /// Mission seconds covered by this reading (the IMU is averaged over them).
        period_s: f64,
        /// The wheel encoders' odometry since power-on.
        wheels: WheelOdometry,
        /// The IMU.
        imu: ImuReading,
        /// The command being executed (zero when stopped or held out).
        command: DriveCommand,
        /// The mast head's (pan, tilt), degrees.
        mast_deg: (f64, f64),
        /// Set while the chassis is stopped on a fault.
        fault: Option<HardwareFault>,
    },
    /// Simulator to evaluation (Mars network, [`crate::keys::EVAL_POSE`] only): the
    /// rover's true pose. Never read by the rover.
    TruthPose {
        /// The true pose, site frame.
        world_from_rover: Pose3,
        /// The wheel slip of the last step.
        slip: f64,
        /// The distance the rover truly travelled since power-on, metres.
        travelled_m: f64,
        /// Set while the chassis is stopped on a fault.
        fault: Option<HardwareFault>,
    },
    /// Simulator to evaluation (Mars network, [`crate::keys::EVAL_SITE`] only): the site.
    TruthSite {
        /// The site's seed.
        seed: u64,
        /// Side of the square site, metres.
        size_m: f64,
        /// The whole site configuration, JSON (the terrain crate's `SiteConfig`).
        config_json: String,
    },
    /// Either end of the reliable transport to the other (`vap-transport`),
    /// best effort itself: what it has of each of the other's streams.
    TransportAck {
        /// One entry per stream it has received anything on, by priority.
        streams: Vec<StreamAck>,
    },
}

/// The reliable transport's header on a message that must arrive: its stream
/// (one per priority class and sender) and its number in it, from 1.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct Reliable {
    /// The stream: the message's priority class.
    pub stream: Priority,
    /// Its number in the stream, from 1, never reused by that sender.
    pub seq: u64,
}

/// What a receiver holds of one of the sender's streams.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct StreamAck {
    /// The stream.
    pub stream: Priority,
    /// Every message numbered up to this one (0: none) has been delivered.
    pub through: u64,
    /// Messages beyond `through` held for delivery (waiting for a gap), ascending.
    pub beyond: Vec<u64>,
}

impl Message {
    /// The kind of this message.
    pub fn kind(&self) -> MessageKind {
        match self {
            Message::TeleprogramUpload { .. } => MessageKind::TeleprogramUpload,
            Message::TeleprogramAck { .. } => MessageKind::TeleprogramAck,
            Message::Telemetry { .. } => MessageKind::Telemetry,
            Message::TaskEvent { .. } => MessageKind::TaskEvent,
            Message::ImageProduct { .. } => MessageKind::ImageProduct,
            Message::DataProduct { .. } => MessageKind::DataProduct,
            Message::Heartbeat { .. } => MessageKind::Heartbeat,
            Message::LinkStats { .. } => MessageKind::LinkStats,
            Message::Drive { .. } => MessageKind::Drive,
            Message::CaptureRequest { .. } => MessageKind::CaptureRequest,
            Message::CameraImage { .. } => MessageKind::CameraImage,
            Message::Sensors { .. } => MessageKind::Sensors,
            Message::TruthPose { .. } => MessageKind::TruthPose,
            Message::TruthSite { .. } => MessageKind::TruthSite,
            Message::TransportAck { .. } => MessageKind::TransportAck,
        }
    }
}
