//! The messages of the mission.

use serde::{Deserialize, Serialize};
use vap_clock::MissionTime;

use crate::Node;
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
}

impl MessageKind {
    /// Every kind.
    pub const ALL: [MessageKind; 8] = [
        MessageKind::TeleprogramUpload,
        MessageKind::TeleprogramAck,
        MessageKind::Telemetry,
        MessageKind::TaskEvent,
        MessageKind::ImageProduct,
        MessageKind::DataProduct,
        MessageKind::Heartbeat,
        MessageKind::LinkStats,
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
        }
    }

    /// Link priority: higher goes first. Commands and their acknowledgements
    /// before events, events before telemetry, telemetry before bulk data.
    pub fn priority(self) -> Priority {
        match self {
            MessageKind::TeleprogramUpload | MessageKind::TeleprogramAck => Priority::Command,
            MessageKind::TaskEvent | MessageKind::Heartbeat => Priority::Event,
            MessageKind::Telemetry | MessageKind::LinkStats => Priority::Telemetry,
            MessageKind::ImageProduct | MessageKind::DataProduct => Priority::Bulk,
        }
    }
}

/// Link priority classes, lowest first.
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

/// Metadata of an orbiter image (the pixels follow with the world simulator).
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
}

/// A message of the mission.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Message {
    /// Earth to rover: a task-level teleprogram.
    TeleprogramUpload {
        /// The program.
        program: Teleprogram,
    },
    /// Rover to Earth: the teleprogram was accepted or rejected.
    TeleprogramAck {
        /// The program's id.
        program_id: String,
        /// Accepted, or rejected with the reason.
        outcome: AckOutcome,
    },
    /// Rover to Earth: periodic state.
    Telemetry {
        /// Pose estimate in the site frame.
        world_from_rover: Pose2,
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
        /// 8-bit grey pixels, row-major (empty when only announced).
        pixels: Vec<u8>,
    },
    /// Rover to Earth: science or modelling data sent by a `transmit` task.
    DataProduct {
        /// Product identifier.
        product_id: String,
        /// What it contains (free text, e.g. `"experiment:soil-sample"`).
        description: String,
        /// The data.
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
        /// One-way light time now, seconds.
        light_time_s: f64,
        /// Whether the contact window is open now, per direction (uplink, downlink).
        contact: (bool, bool),
        /// Payloads on carried keys that could not be decoded.
        malformed: u64,
    },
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
        }
    }
}
