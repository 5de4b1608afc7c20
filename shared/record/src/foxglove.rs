//! The mission's messages as Foxglove's well-known schemas, JSON encoded
//! (`foxglove.PoseInFrame`, `foxglove.RawImage`, `foxglove.CameraCalibration`,
//! `foxglove.Grid`, `foxglove.Log`), plus the link's statistics as
//! `vap.LinkStats`. Plain conversions, no I/O: the recorder writes them into
//! `mission.mcap` and the report reads them back.
//!
//! Frames: `site` is the site frame (x east, y north, z up, metres); an image's
//! frame is its camera's (`orbiter/view1`, `rover/mast/camera1`, ...). Byte
//! fields are base64 strings, as Foxglove's JSON encoding wants them.
//! Timestamps are mission time (seconds and nanoseconds since the mission epoch).

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use vap_clock::MissionTime;
use vap_protocol::hardware::Pose3;
use vap_protocol::{DirectionStats, Message, Pose2};

/// The site frame's id.
pub const SITE_FRAME: &str = "site";

/// A Foxglove message type: its schema name and JSON schema.
pub trait FoxgloveSchema: Serialize {
    /// The schema's name (`foxglove.PoseInFrame`, ...).
    const NAME: &'static str;
    /// The JSON schema of the type.
    fn json_schema() -> Value;
}

/// A timestamp: seconds and nanoseconds (mission time; the epoch is the mission's).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Time {
    /// Whole seconds.
    pub sec: u32,
    /// Nanoseconds, below one second.
    pub nsec: u32,
}

impl Time {
    /// Mission time as a timestamp (times before the epoch are the epoch).
    pub fn of(t: MissionTime) -> Time {
        let ns = log_time_ns(t);
        Time { sec: (ns / 1_000_000_000).min(u64::from(u32::MAX)) as u32, nsec: (ns % 1_000_000_000) as u32 }
    }

    /// Back to mission time.
    pub fn mission_time(self) -> MissionTime {
        MissionTime(i64::from(self.sec) * 1_000_000 + i64::from(self.nsec / 1000))
    }
}

/// MCAP log and publish times: mission time in nanoseconds since the mission
/// epoch (its microseconds times 1000; before the epoch is 0).
pub fn log_time_ns(t: MissionTime) -> u64 {
    u64::try_from(t.0).unwrap_or(0).saturating_mul(1000)
}

/// A point or a vector, metres.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// A 2D vector.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector2 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
}

/// A rotation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

impl Quaternion {
    /// No rotation.
    pub const IDENTITY: Quaternion = Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 };
}

/// A position and an orientation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Position.
    pub position: Vector3,
    /// Orientation.
    pub orientation: Quaternion,
}

/// `foxglove.PoseInFrame`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseInFrame {
    /// When.
    pub timestamp: Time,
    /// The frame the pose is in.
    pub frame_id: String,
    /// The pose.
    pub pose: Pose,
}

/// `foxglove.RawImage`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RawImage {
    /// When it was taken.
    pub timestamp: Time,
    /// The camera's frame.
    pub frame_id: String,
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// `mono8`.
    pub encoding: String,
    /// Bytes per row.
    pub step: u32,
    /// The pixels, row-major.
    #[serde(with = "base64_bytes")]
    pub data: Vec<u8>,
}

/// `foxglove.CameraCalibration`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[allow(non_snake_case)]
pub struct CameraCalibration {
    /// When.
    pub timestamp: Time,
    /// The camera's frame.
    pub frame_id: String,
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// `plumb_bob` (k1, k2, p1, p2, k3).
    pub distortion_model: String,
    /// Distortion coefficients.
    pub D: Vec<f64>,
    /// Intrinsics, 3x3 row-major.
    pub K: [f64; 9],
    /// Rectification, 3x3 row-major (the identity: a single camera).
    pub R: [f64; 9],
    /// Projection, 3x4 row-major (`[K | 0]`).
    pub P: [f64; 12],
}

/// A field of a packed grid cell.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PackedElementField {
    /// Its name.
    pub name: String,
    /// Byte offset in the cell.
    pub offset: u32,
    /// Foxglove's numeric type (7: FLOAT32).
    #[serde(rename = "type")]
    pub numeric_type: u8,
}

/// Foxglove's `FLOAT32` numeric type.
pub const FLOAT32: u8 = 7;

/// `foxglove.Grid`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Grid {
    /// When.
    pub timestamp: Time,
    /// The frame the grid is in.
    pub frame_id: String,
    /// The grid's corner (the south-west corner of the first cell).
    pub pose: Pose,
    /// Cells per row.
    pub column_count: u32,
    /// Cell size, metres.
    pub cell_size: Vector2,
    /// Bytes per row.
    pub row_stride: u32,
    /// Bytes per cell.
    pub cell_stride: u32,
    /// The cell's fields.
    pub fields: Vec<PackedElementField>,
    /// The cells, row-major, row 0 the southern row (+y from the corner).
    #[serde(with = "base64_bytes")]
    pub data: Vec<u8>,
}

/// `foxglove.Log` levels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum LogLevel {
    /// 2.
    Info,
    /// 3.
    Warning,
    /// 4.
    Error,
}

impl LogLevel {
    /// Foxglove's number for it.
    pub fn value(self) -> u8 {
        match self {
            LogLevel::Info => 2,
            LogLevel::Warning => 3,
            LogLevel::Error => 4,
        }
    }
}

/// `foxglove.Log`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Log {
    /// When.
    pub timestamp: Time,
    /// Foxglove's level (2 info, 3 warning, 4 error).
    pub level: u8,
    /// The text.
    pub message: String,
    /// Who logged it (the node).
    pub name: String,
    /// Source file (empty).
    pub file: String,
    /// Source line (0).
    pub line: u32,
}

/// `vap.LinkStats`: the link's statistics ([`Message::LinkStats`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LinkStats {
    /// When the link sent them.
    pub timestamp: Time,
    /// Earth to Mars.
    pub uplink: DirectionStats,
    /// Mars to Earth, the rover's own link.
    pub downlink: DirectionStats,
    /// Mars to Earth, the orbiter's relay.
    pub orbiter: DirectionStats,
    /// One-way light time, seconds.
    pub light_time_s: f64,
    /// Uplink contact open.
    pub uplink_contact: bool,
    /// Downlink contact open.
    pub downlink_contact: bool,
    /// Payloads refused as malformed so far.
    pub malformed: u64,
}

fn time_schema() -> Value {
    json!({ "type": "object", "title": "time", "properties": {
        "sec": { "type": "integer", "minimum": 0 },
        "nsec": { "type": "integer", "minimum": 0, "maximum": 999_999_999 } } })
}

fn numbers(names: &[&str]) -> Value {
    let props: serde_json::Map<String, Value> =
        names.iter().map(|n| (n.to_string(), json!({ "type": "number" }))).collect();
    Value::Object(props)
}

fn pose_schema() -> Value {
    json!({ "type": "object", "title": "foxglove.Pose", "properties": {
        "position": { "type": "object", "title": "foxglove.Vector3", "properties": numbers(&["x", "y", "z"]) },
        "orientation": { "type": "object", "title": "foxglove.Quaternion", "properties": numbers(&["x", "y", "z", "w"]) } } })
}

fn object(title: &str, properties: Value) -> Value {
    json!({ "title": title, "type": "object", "properties": properties })
}

fn bytes_schema() -> Value {
    json!({ "type": "string", "contentEncoding": "base64" })
}

fn number_array(n: usize) -> Value {
    json!({ "type": "array", "items": { "type": "number" }, "minItems": n, "maxItems": n })
}

impl FoxgloveSchema for PoseInFrame {
    const NAME: &'static str = "foxglove.PoseInFrame";
    fn json_schema() -> Value {
        object(
            Self::NAME,
            json!({ "timestamp": time_schema(), "frame_id": { "type": "string" }, "pose": pose_schema() }),
        )
    }
}

impl FoxgloveSchema for RawImage {
    const NAME: &'static str = "foxglove.RawImage";
    fn json_schema() -> Value {
        object(
            Self::NAME,
            json!({ "timestamp": time_schema(), "frame_id": { "type": "string" },
                "width": { "type": "integer", "minimum": 0 }, "height": { "type": "integer", "minimum": 0 },
                "encoding": { "type": "string" }, "step": { "type": "integer", "minimum": 0 }, "data": bytes_schema() }),
        )
    }
}

impl FoxgloveSchema for CameraCalibration {
    const NAME: &'static str = "foxglove.CameraCalibration";
    fn json_schema() -> Value {
        object(
            Self::NAME,
            json!({ "timestamp": time_schema(), "frame_id": { "type": "string" },
                "width": { "type": "integer", "minimum": 0 }, "height": { "type": "integer", "minimum": 0 },
                "distortion_model": { "type": "string" }, "D": { "type": "array", "items": { "type": "number" } },
                "K": number_array(9), "R": number_array(9), "P": number_array(12) }),
        )
    }
}

impl FoxgloveSchema for Grid {
    const NAME: &'static str = "foxglove.Grid";
    fn json_schema() -> Value {
        let types: Vec<Value> =
            ["UNKNOWN", "UINT8", "INT8", "UINT16", "INT16", "UINT32", "INT32", "FLOAT32", "FLOAT64"]
                .iter()
                .enumerate()
                .map(|(i, t)| json!({ "title": t, "const": i }))
                .collect();
        let field = object(
            "foxglove.PackedElementField",
            json!({ "name": { "type": "string" }, "offset": { "type": "integer", "minimum": 0 },
                "type": { "title": "foxglove.NumericType", "oneOf": types } }),
        );
        object(
            Self::NAME,
            json!({ "timestamp": time_schema(), "frame_id": { "type": "string" }, "pose": pose_schema(),
                "column_count": { "type": "integer", "minimum": 0 },
                "cell_size": { "type": "object", "title": "foxglove.Vector2", "properties": numbers(&["x", "y"]) },
                "row_stride": { "type": "integer", "minimum": 0 }, "cell_stride": { "type": "integer", "minimum": 0 },
                "fields": { "type": "array", "items": field }, "data": bytes_schema() }),
        )
    }
}

impl FoxgloveSchema for Log {
    const NAME: &'static str = "foxglove.Log";
    fn json_schema() -> Value {
        let levels: Vec<Value> = ["UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL"]
            .iter()
            .enumerate()
            .map(|(i, t)| json!({ "title": t, "const": i }))
            .collect();
        object(
            Self::NAME,
            json!({ "timestamp": time_schema(), "level": { "title": "foxglove.LogLevel", "oneOf": levels },
                "message": { "type": "string" }, "name": { "type": "string" }, "file": { "type": "string" },
                "line": { "type": "integer", "minimum": 0 } }),
        )
    }
}

impl FoxgloveSchema for LinkStats {
    const NAME: &'static str = "vap.LinkStats";
    fn json_schema() -> Value {
        let direction = object(
            "vap.DirectionStats",
            json!({ "messages_in": { "type": "integer" }, "bytes_in": { "type": "integer" },
                "messages_delivered": { "type": "integer" }, "bytes_delivered": { "type": "integer" },
                "dropped": { "type": "integer" }, "queue_depth": { "type": "integer" }, "queue_bytes": { "type": "integer" } }),
        );
        object(
            Self::NAME,
            json!({ "timestamp": time_schema(), "uplink": direction, "downlink": direction, "orbiter": direction,
                "light_time_s": { "type": "number" }, "uplink_contact": { "type": "boolean" },
                "downlink_contact": { "type": "boolean" }, "malformed": { "type": "integer" } }),
        )
    }
}

/// The rover's planar pose estimate (its telemetry) in the site frame; z is 0
/// (the estimate is planar).
pub fn pose_estimate(world_from_rover: &Pose2, t: MissionTime) -> PoseInFrame {
    let q = nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.0, world_from_rover.yaw_rad);
    PoseInFrame {
        timestamp: Time::of(t),
        frame_id: SITE_FRAME.into(),
        pose: Pose {
            position: Vector3 { x: world_from_rover.x_m, y: world_from_rover.y_m, z: 0.0 },
            orientation: quaternion(&q),
        },
    }
}

/// The rover's true pose in the site frame (pitch positive nose up, as
/// `vap_terrain::world_from_body`: `Rz(yaw) Ry(-pitch) Rx(roll)`).
pub fn pose_truth(world_from_rover: &Pose3, t: MissionTime) -> PoseInFrame {
    let p = world_from_rover;
    let q = nalgebra::UnitQuaternion::from_euler_angles(p.roll_rad, -p.pitch_rad, p.yaw_rad);
    PoseInFrame {
        timestamp: Time::of(t),
        frame_id: SITE_FRAME.into(),
        pose: Pose { position: Vector3 { x: p.x_m, y: p.y_m, z: p.z_m }, orientation: quaternion(&q) },
    }
}

fn quaternion(q: &nalgebra::UnitQuaternion<f64>) -> Quaternion {
    Quaternion { x: q.i, y: q.j, z: q.k, w: q.w }
}

/// An 8-bit grey image.
pub fn mono8(frame_id: &str, width: u32, height: u32, pixels: &[u8], t: MissionTime) -> RawImage {
    RawImage {
        timestamp: Time::of(t),
        frame_id: frame_id.into(),
        width,
        height,
        encoding: "mono8".into(),
        step: width,
        data: pixels.to_vec(),
    }
}

/// A camera model's calibration (`plumb_bob`; no distortion is all zeros).
pub fn calibration(camera: &vap_geometry::Camera, frame_id: &str, t: MissionTime) -> CameraCalibration {
    let k = camera.intrinsics();
    let d = camera.distortion().map_or([0.0; 5], |d| [d.k1, d.k2, d.p1, d.p2, d.k3]);
    CameraCalibration {
        timestamp: Time::of(t),
        frame_id: frame_id.into(),
        width: camera.width(),
        height: camera.height(),
        distortion_model: "plumb_bob".into(),
        D: d.to_vec(),
        K: [k.fx, k.skew, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0],
        R: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        P: [k.fx, k.skew, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    }
}

/// A DEM as a grid of `height_m` (FLOAT32, NaN where unknown), in the site frame.
pub fn dem_grid(dem: &vap_dem::Dem, t: MissionTime) -> Grid {
    let (x0, y0) = dem.origin();
    let s = dem.spacing();
    let data: Vec<u8> = dem.heights().iter().flat_map(|h| h.to_le_bytes()).collect();
    Grid {
        timestamp: Time::of(t),
        frame_id: SITE_FRAME.into(),
        // Each post is the centre of its cell.
        pose: Pose {
            position: Vector3 { x: x0 - s / 2.0, y: y0 - s / 2.0, z: 0.0 },
            orientation: Quaternion::IDENTITY,
        },
        column_count: dem.width() as u32,
        cell_size: Vector2 { x: s, y: s },
        row_stride: 4 * dem.width() as u32,
        cell_stride: 4,
        fields: vec![PackedElementField { name: "height_m".into(), offset: 0, numeric_type: FLOAT32 }],
        data,
    }
}

/// A log line.
pub fn log(level: LogLevel, name: &str, message: String, t: MissionTime) -> Log {
    Log { timestamp: Time::of(t), level: level.value(), message, name: name.into(), file: String::new(), line: 0 }
}

/// The link's statistics message as `vap.LinkStats` (None for another message).
pub fn link_stats(m: &Message, t: MissionTime) -> Option<LinkStats> {
    let Message::LinkStats { uplink, downlink, orbiter, light_time_s, contact, malformed } = m else {
        return None;
    };
    Some(LinkStats {
        timestamp: Time::of(t),
        uplink: *uplink,
        downlink: *downlink,
        orbiter: *orbiter,
        light_time_s: *light_time_s,
        uplink_contact: contact.0,
        downlink_contact: contact.1,
        malformed: *malformed,
    })
}

/// Serde for bytes as a base64 string.
mod base64_bytes {
    use base64::Engine as _;
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(bytes: &[u8], s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&base64::engine::general_purpose::STANDARD.encode(bytes))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<u8>, D::Error> {
        let text = String::deserialize(d)?;
        base64::engine::general_purpose::STANDARD.decode(text).map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fields(schema: &Value) -> Vec<String> {
        let mut f: Vec<String> = schema["properties"].as_object().unwrap().keys().cloned().collect();
        f.sort();
        f
    }

    fn keys_of<T: Serialize>(v: &T) -> Vec<String> {
        let mut f: Vec<String> = serde_json::to_value(v).unwrap().as_object().unwrap().keys().cloned().collect();
        f.sort();
        f
    }

    #[test]
    fn mission_time_is_the_timestamp_and_the_log_time_in_nanoseconds() {
        let t = MissionTime(12_345_678);
        assert_eq!(Time::of(t), Time { sec: 12, nsec: 345_678_000 });
        assert_eq!(Time::of(t).mission_time(), t);
        assert_eq!(log_time_ns(t), 12_345_678_000);
        assert_eq!(log_time_ns(MissionTime(-5)), 0);
    }

    #[test]
    fn every_message_has_the_fields_its_schema_names() {
        let t = MissionTime(1_000_000);
        let truth = Pose3 { x_m: 1.0, y_m: 2.0, z_m: 3.0, roll_rad: 0.0, pitch_rad: 0.0, yaw_rad: 0.0 };
        assert_eq!(keys_of(&pose_truth(&truth, t)), fields(&PoseInFrame::json_schema()));
        assert_eq!(keys_of(&mono8("c", 2, 1, &[1, 2], t)), fields(&RawImage::json_schema()));
        assert_eq!(keys_of(&log(LogLevel::Info, "rover", "x".into(), t)), fields(&Log::json_schema()));
        let dem = vap_dem::Dem::from_heights(10.0, 20.0, 0.5, 2, 2, vec![1.0, 2.0, f32::NAN, 4.0]).unwrap();
        assert_eq!(keys_of(&dem_grid(&dem, t)), fields(&Grid::json_schema()));
        let stats = Message::LinkStats {
            uplink: DirectionStats::default(),
            downlink: DirectionStats::default(),
            orbiter: DirectionStats::default(),
            light_time_s: 3.0,
            contact: (true, false),
            malformed: 0,
        };
        assert_eq!(keys_of(&link_stats(&stats, t).unwrap()), fields(&LinkStats::json_schema()));
        let cam = vap_geometry::Camera::from_json_str(
            r#"{"width": 64, "height": 48, "K": [[100, 0, 32], [0, 100, 24], [0, 0, 1]],
                "world_from_camera": {"rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "translation": [0, 0, 10]},
                "distortion": [0.1, 0.0, 0.0, 0.0, 0.0]}"#,
        )
        .unwrap();
        let c = calibration(&cam, "orbiter/view1", t);
        assert_eq!(keys_of(&c), fields(&CameraCalibration::json_schema()));
        assert_eq!((c.width, c.height, c.K[0], c.K[2], c.K[5], c.P[10], c.D[0]), (64, 48, 100.0, 32.0, 24.0, 1.0, 0.1));
        assert!(link_stats(&Message::Heartbeat { node: vap_protocol::Node::Rover, started: t }, t).is_none());
    }

    #[test]
    fn poses_images_and_grids_convert_with_their_frames_and_bytes() {
        let t = MissionTime(2_500_000);
        let est = pose_estimate(&Pose2 { x_m: 1.0, y_m: -2.0, yaw_rad: std::f64::consts::FRAC_PI_2 }, t);
        assert_eq!(est.frame_id, SITE_FRAME);
        let o = est.pose.orientation;
        assert!((o.z - std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-12 && (o.w - o.z).abs() < 1e-12, "{o:?}");
        // Nose up by 0.1 rad: a rotation about -y in the site frame when heading east.
        let truth = Pose3 { x_m: 0.0, y_m: 0.0, z_m: 1.5, roll_rad: 0.0, pitch_rad: 0.1, yaw_rad: 0.0 };
        let q = pose_truth(&truth, t).pose.orientation;
        assert!((q.y + (0.05f64).sin()).abs() < 1e-12, "{q:?}");
        let img = mono8("rover/mast/camera1", 3, 2, &[0, 1, 2, 3, 4, 5], t);
        let json = serde_json::to_value(&img).unwrap();
        assert_eq!(json["data"], "AAECAwQF");
        assert_eq!(serde_json::from_value::<RawImage>(json).unwrap(), img);
        let dem = vap_dem::Dem::from_heights(10.0, 20.0, 0.5, 2, 2, vec![1.0, 2.0, f32::NAN, 4.0]).unwrap();
        let g = dem_grid(&dem, t);
        assert_eq!((g.pose.position.x, g.pose.position.y), (9.75, 19.75));
        assert_eq!((g.column_count, g.row_stride, g.data.len()), (2, 8, 16));
        assert_eq!(f32::from_le_bytes(g.data[4..8].try_into().unwrap()), 2.0);
        assert!(f32::from_le_bytes(g.data[8..12].try_into().unwrap()).is_nan());
    }
}
