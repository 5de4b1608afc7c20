//! Which message goes on which topic of `mission.mcap`, as what Foxglove
//! message: a plain function of the network, the key and the envelope, no I/O.
//!
//! | topic | schema | from |
//! |---|---|---|
//! | `/mars/rover/pose_estimate` | `foxglove.PoseInFrame` | the rover's telemetry as it leaves the rover (Mars network) |
//! | `/earth/rover/pose_estimate` | `foxglove.PoseInFrame` | the same telemetry as it reaches Earth, one light time later |
//! | `/mars/truth/pose` | `foxglove.PoseInFrame` | the simulator's true pose (`vap/mars/eval/pose`: evaluation data) |
//! | `/mars/rover/mast/camera<n>/image` | `foxglove.RawImage` | the mast cameras' images (`vap/mars/hw/image`) |
//! | `/mars/orbiter/view<n>/image` | `foxglove.RawImage` | the orbiter's images as it sends them |
//! | `/mars/orbiter/view<n>/calibration` | `foxglove.CameraCalibration` | each orbiter view's camera model |
//! | `/mars/events`, `/earth/events` | `foxglove.Log` | teleprogram, acknowledgement, task events, products, on each network |
//! | `/link/stats` | `vap.LinkStats` | the link's statistics (Earth network) |
//! | `/earth/map/dem` | `foxglove.Grid` | the Earth station's DEM (`dem.tif`), once it is written |

use vap_clock::MissionTime;
use vap_protocol::{Envelope, Message, MessageKind, keys};
use vap_record::earth::{describe_message, is_warning};
use vap_record::foxglove::{self, CameraCalibration, LinkStats, Log, LogLevel, PoseInFrame, RawImage};

/// The two networks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Network {
    /// The Earth network.
    Earth,
    /// The Mars network.
    Mars,
}

impl Network {
    /// `"earth"` or `"mars"`, the topics' first part.
    pub fn name(self) -> &'static str {
        match self {
            Network::Earth => "earth",
            Network::Mars => "mars",
        }
    }
}

/// The key expressions the recorder subscribes to on each network (not the
/// hardware's high-rate sensors nor the drive commands).
pub fn subscriptions(network: Network) -> &'static [&'static str] {
    match network {
        Network::Earth => &[keys::UPLINK_ALL, keys::DOWNLINK_ALL, keys::LINK_STATS],
        Network::Mars => &[keys::UPLINK_ALL, keys::DOWNLINK_ALL, keys::EVAL_POSE, keys::HW_IMAGE],
    }
}

/// The DEM's topic.
pub const DEM_TOPIC: &str = "/earth/map/dem";

/// A message to write, with its topic.
#[derive(Clone, Debug, PartialEq)]
pub enum Entry {
    /// A pose.
    Pose(String, PoseInFrame),
    /// An image.
    Image(String, RawImage),
    /// A camera calibration.
    Calibration(String, CameraCalibration),
    /// A log line.
    Log(String, Log),
    /// Link statistics.
    Stats(String, LinkStats),
}

impl Entry {
    /// Its topic.
    pub fn topic(&self) -> &str {
        match self {
            Entry::Pose(t, _)
            | Entry::Image(t, _)
            | Entry::Calibration(t, _)
            | Entry::Log(t, _)
            | Entry::Stats(t, _) => t,
        }
    }
}

/// What an envelope seen on `network` under `key` becomes in the recording
/// (nothing for the traffic it does not record). Stamps are the sender's
/// mission time (`env.sent`; the image's acquisition for the orbiter's).
pub fn entries(network: Network, key: &str, env: &Envelope) -> Vec<Entry> {
    let net = network.name();
    let t = env.sent;
    let mut out = Vec::new();
    match &env.body {
        Message::Telemetry { world_from_rover, .. } => {
            out.push(Entry::Pose(format!("/{net}/rover/pose_estimate"), foxglove::pose_estimate(world_from_rover, t)));
        }
        Message::TruthPose { world_from_rover, .. } if key == keys::EVAL_POSE => {
            out.push(Entry::Pose("/mars/truth/pose".into(), foxglove::pose_truth(world_from_rover, t)));
        }
        Message::CameraImage { camera, width, height, pixels, .. } if network == Network::Mars => {
            let frame = format!("rover/mast/camera{camera}");
            out.push(Entry::Image(format!("/mars/{frame}/image"), foxglove::mono8(&frame, *width, *height, pixels, t)));
        }
        Message::ImageProduct { meta, pixels } if network == Network::Mars && !pixels.is_empty() => {
            let frame = format!("orbiter/view{}", meta.view);
            let at = meta.acquired;
            out.push(Entry::Image(
                format!("/mars/{frame}/image"),
                foxglove::mono8(&frame, meta.width, meta.height, pixels, at),
            ));
            match vap_geometry::Camera::from_json_str(&meta.camera_json) {
                Ok(camera) => out.push(Entry::Calibration(
                    format!("/mars/{frame}/calibration"),
                    foxglove::calibration(&camera, &frame, at),
                )),
                Err(e) => {
                    tracing::warn!(product = %meta.product_id, error = %e, "orbiter image without a usable camera model")
                }
            }
        }
        Message::LinkStats { .. } if network == Network::Earth => {
            out.extend(foxglove::link_stats(&env.body, t).map(|s| Entry::Stats("/link/stats".into(), s)));
        }
        _ => {}
    }
    if env.kind != MessageKind::Telemetry
        && let Some(text) = describe_message(&env.body)
    {
        let level = if is_warning(&env.body) { LogLevel::Warning } else { LogLevel::Info };
        out.push(Entry::Log(format!("/{net}/events"), foxglove::log(level, env.sender.name(), text, t)));
    }
    out
}

/// Log times: when the recorder saw each message (its arrival on that
/// network), never earlier than the one before, so the file is in log-time order.
#[derive(Clone, Copy, Debug, Default)]
pub struct LogClock {
    last: MissionTime,
}

impl LogClock {
    /// The log time of a message seen at `now`.
    pub fn at(&mut self, now: MissionTime) -> MissionTime {
        self.last = self.last.max(now);
        self.last
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vap_protocol::keys::Direction;
    use vap_protocol::{Node, Pose2, RoverState, TaskEventKind};

    fn env(sender: Node, body: Message) -> Envelope {
        Envelope::new(sender, 1, MissionTime::from_secs_f64(10.0), body)
    }

    fn topics(e: &[Entry]) -> Vec<&str> {
        e.iter().map(Entry::topic).collect()
    }

    #[test]
    fn telemetry_is_a_pose_on_each_network_and_truth_its_own_topic() {
        let telemetry = env(
            Node::Rover,
            Message::Telemetry {
                world_from_rover: Pose2 { x_m: 1.0, y_m: 2.0, yaw_rad: 0.0 },
                pose_covariance: vap_protocol::PoseCovariance::default(),
                current_task: None,
                state: RoverState::Idle,
                odometry_m: 0.0,
            },
        );
        let key = keys::carried_key(Direction::Downlink, MessageKind::Telemetry);
        assert_eq!(topics(&entries(Network::Mars, &key, &telemetry)), ["/mars/rover/pose_estimate"]);
        assert_eq!(topics(&entries(Network::Earth, &key, &telemetry)), ["/earth/rover/pose_estimate"]);
        let pose =
            vap_protocol::hardware::Pose3 { x_m: 1.0, y_m: 2.0, z_m: 3.0, roll_rad: 0.0, pitch_rad: 0.0, yaw_rad: 0.0 };
        let truth = env(
            Node::OrbiterSim,
            Message::TruthPose { world_from_rover: pose, slip: 0.0, travelled_m: 0.0, fault: None },
        );
        let e = entries(Network::Mars, keys::EVAL_POSE, &truth);
        assert_eq!(topics(&e), ["/mars/truth/pose"]);
        let Entry::Pose(_, p) = &e[0] else { panic!("{e:?}") };
        assert_eq!((p.pose.position.z, p.timestamp.sec), (3.0, 10));
        // Truth only on its evaluation key.
        assert!(entries(Network::Mars, "vap/down/telemetry", &truth).is_empty());
    }

    #[test]
    fn events_are_logs_and_images_carry_their_calibration() {
        let ev = env(
            Node::Rover,
            Message::TaskEvent {
                program_id: "p".into(),
                task_id: "t".into(),
                task_index: 0,
                event: TaskEventKind::Failed { reason: "stuck".into() },
            },
        );
        let e = entries(Network::Earth, "vap/down/task_event", &ev);
        let Entry::Log(topic, log) = &e[0] else { panic!("{e:?}") };
        assert_eq!(
            (topic.as_str(), log.level, log.message.as_str(), log.name.as_str()),
            ("/earth/events", 3, "task t failed: stuck", "rover")
        );
        let camera = r#"{"width": 4, "height": 2, "K": [[10, 0, 2], [0, 10, 1], [0, 0, 1]],
            "world_from_camera": {"rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "translation": [0, 0, 100]}}"#;
        let meta = vap_protocol::ImageMeta {
            product_id: "o-1".into(),
            view: 2,
            width: 4,
            height: 2,
            gsd_m: 0.5,
            acquired: MissionTime::from_secs_f64(7.0),
            camera_json: camera.into(),
        };
        let image = env(Node::OrbiterSim, Message::ImageProduct { meta, pixels: vec![9; 8] });
        let e = entries(Network::Mars, "vap/down/image_product", &image);
        assert_eq!(topics(&e), ["/mars/orbiter/view2/image", "/mars/orbiter/view2/calibration", "/mars/events"]);
        let Entry::Image(_, img) = &e[0] else { panic!() };
        assert_eq!((img.width, img.step, img.timestamp.sec, img.frame_id.as_str()), (4, 4, 7, "orbiter/view2"));
        // On Earth only its arrival is logged: the pixels are recorded once, at the source.
        assert_eq!(topics(&entries(Network::Earth, "vap/down/image_product", &image)), ["/earth/events"]);
        let hb = env(Node::Rover, Message::Heartbeat { node: Node::Rover, started: MissionTime(0) });
        assert!(entries(Network::Earth, "vap/down/heartbeat", &hb).is_empty());
        let mut clock = LogClock::default();
        assert_eq!((clock.at(MissionTime(9)), clock.at(MissionTime(5))), (MissionTime(9), MissionTime(9)));
    }
}
