//! Round trips of every message type, and the strictness of `decode`.

use proptest::prelude::*;
use proptest::strategy::ValueTree;
use vap_clock::MissionTime;

use super::*;

fn finite() -> impl Strategy<Value = f64> {
    -1.0e6..1.0e6f64
}

fn ident() -> impl Strategy<Value = String> {
    "[a-z][a-z0-9_-]{0,12}"
}

fn node() -> impl Strategy<Value = Node> {
    prop::sample::select(Node::ALL.to_vec())
}

fn pose() -> impl Strategy<Value = Pose2> {
    (finite(), finite(), finite()).prop_map(|(x_m, y_m, yaw_rad)| Pose2 { x_m, y_m, yaw_rad })
}

fn action() -> impl Strategy<Value = TaskAction> {
    prop_oneof![
        prop::collection::vec((finite(), finite()).prop_map(|(a, b)| [a, b]), 1..5)
            .prop_map(|waypoints| TaskAction::MoveTo { waypoints }),
        (1.0..1000.0f64).prop_map(|duration_s| TaskAction::Wait { duration_s }),
        (ident(), 1.0..1000.0f64).prop_map(|(name, duration_s)| TaskAction::Experiment { name, duration_s }),
        (ident(), 1..1_000_000u64).prop_map(|(product, bytes)| TaskAction::Transmit { product, bytes }),
        (ident(), prop::collection::vec(ident(), 0..3))
            .prop_map(|(route, alternatives)| TaskAction::FollowRoute { route, alternatives }),
    ]
}

fn point_cm() -> impl Strategy<Value = [i32; 2]> {
    prop::array::uniform2(-10_000_000..10_000_000i32)
}

fn network() -> impl Strategy<Value = route::RouteNetwork> {
    (
        prop::collection::vec((ident(), prop::collection::vec(point_cm(), 2..40)), 1..6),
        prop::collection::vec((ident(), point_cm(), prop::collection::vec(ident(), 2..4)), 0..4),
    )
        .prop_map(|(routes, bps)| route::RouteNetwork {
            routes: routes.into_iter().map(|(id, points_cm)| route::Route { id, points_cm }).collect(),
            branch_points: bps
                .into_iter()
                .map(|(id, at_cm, routes)| route::BranchPoint { id, at_cm, routes })
                .collect(),
        })
}

fn program() -> impl Strategy<Value = Teleprogram> {
    (ident(), prop::collection::vec(action(), 1..6), prop::option::of(network()), prop::option::of(corridor()))
        .prop_map(|(id, actions, network, map)| Teleprogram {
            id,
            tasks: actions.into_iter().enumerate().map(|(i, action)| Task { id: format!("t{i}"), action }).collect(),
            network,
            map,
        })
}

fn corridor() -> impl Strategy<Value = corridor::CorridorMap> {
    (
        any::<[i32; 2]>(),
        1..500u32,
        1..300u32,
        1..300u32,
        1..100u32,
        any::<i32>(),
        prop::collection::vec(any::<u8>(), 1..200),
    )
        .prop_map(|(origin_cm, spacing_cm, width, height, quantum_mm, base_mm, data)| corridor::CorridorMap {
            origin_cm,
            spacing_cm,
            width,
            height,
            quantum_mm,
            base_mm,
            data,
        })
}

fn stats() -> impl Strategy<Value = DirectionStats> {
    prop::array::uniform7(any::<u64>()).prop_map(|a| DirectionStats {
        messages_in: a[0],
        bytes_in: a[1],
        messages_delivered: a[2],
        bytes_delivered: a[3],
        dropped: a[4],
        queue_depth: a[5],
        queue_bytes: a[6],
    })
}

fn state() -> impl Strategy<Value = RoverState> {
    prop::sample::select(vec![
        RoverState::Idle,
        RoverState::Moving,
        RoverState::Waiting,
        RoverState::Experimenting,
        RoverState::Modelling,
        RoverState::Transmitting,
        RoverState::Fault,
    ])
}

fn message() -> impl Strategy<Value = Message> {
    prop_oneof![
        (program(), any::<u64>(), proptest::collection::vec(any::<u8>(), 0..80))
            .prop_map(|(program, sequence, signature)| Message::TeleprogramUpload { program, sequence, signature }),
        (ident(), any::<u64>(), prop::option::of((prop::option::of(0..100u32), ".{0,40}"))).prop_map(
            |(program_id, sequence, rej)| {
                let outcome = match rej {
                    None => AckOutcome::Accepted,
                    Some((task_index, reason)) => AckOutcome::Rejected { task_index, reason },
                };
                Message::TeleprogramAck { program_id, sequence, outcome }
            }
        ),
        (pose(), prop::option::of(ident()), state(), finite(), finite()).prop_map(
            |(world_from_rover, current_task, state, odometry_m, v)| Message::Telemetry {
                world_from_rover,
                pose_covariance: PoseCovariance {
                    xx_m2: v.abs(),
                    xy_m2: 0.1 * v,
                    yy_m2: 2.0 * v.abs(),
                    x_yaw_m_rad: -0.01 * v,
                    y_yaw_m_rad: 0.0,
                    yaw_yaw_rad2: 1e-4,
                },
                current_task,
                state,
                odometry_m
            }
        ),
        (ident(), ident(), any::<u32>(), 0..12u8, ".{0,20}", any::<u32>(), any::<u32>()).prop_map(
            |(program_id, task_id, task_index, which, reason, completed, failed)| {
                let event = match which {
                    0 => TaskEventKind::Started,
                    1 => TaskEventKind::Completed,
                    2 => TaskEventKind::Failed { reason },
                    3 => TaskEventKind::Rerouted {
                        from_route: task_id.clone(),
                        to_route: program_id.clone(),
                        via_m: [f64::from(completed % 1000), -f64::from(failed % 1000)],
                        reason,
                    },
                    4 => TaskEventKind::Perceived {
                        at_m: [f64::from(completed % 1000), 0.5],
                        views: failed % 4,
                        clear_m: 3.5,
                        blocked_by: (failed % 2 == 0).then(|| reason.clone()),
                        compute_ms: f64::from(completed % 500),
                        known_posts: completed % 20_000,
                    },
                    5 => TaskEventKind::Detoured {
                        at_m: [1.0, -2.0],
                        blocked_at_m: [f64::from(completed % 1000), 0.0],
                        by: reason,
                        rejoin_m: [3.0, 4.0],
                        length_m: 2.5,
                    },
                    6 => TaskEventKind::Modelled {
                        product: task_id.clone(),
                        captures: failed % 16,
                        known_fraction: 0.75,
                        files: completed % 10,
                        bytes: u64::from(completed),
                        compute_ms: 12.5,
                    },
                    7 => TaskEventKind::Transmitted {
                        product: task_id.clone(),
                        files: completed % 10,
                        bytes: u64::from(failed),
                        withheld: vec![reason],
                    },
                    8..=10 => TaskEventKind::Localised {
                        stopped: MissionTime(i64::from(completed)),
                        at_m: [f64::from(completed % 1000), -3.0],
                        yaw_deg: f64::from(failed % 360),
                        dead_reckoning_m: [1.5, f64::from(failed % 1000)],
                        sigma_m: 0.2,
                        fix: match which {
                            8 => FixOutcome::NoMap,
                            9 => FixOutcome::Applied {
                                method: "dem-registration".into(),
                                correction_m: [0.25, -0.5],
                                correction_yaw_deg: 0.4,
                                residual_m: 0.12,
                                sigma_m: 0.1,
                            },
                            _ => FixOutcome::Refused { method: "dem-registration".into(), reason: reason.clone() },
                        },
                        odometry: match which {
                            9 => FixOutcome::Refused { method: "visual-odometry".into(), reason },
                            _ => FixOutcome::Applied {
                                method: "visual-odometry".into(),
                                correction_m: [0.05, -0.02],
                                correction_yaw_deg: 0.1,
                                residual_m: 0.02,
                                sigma_m: 0.01,
                            },
                        },
                    },
                    _ => TaskEventKind::ProgramCompleted { completed, failed },
                };
                Message::TaskEvent { program_id, task_id, task_index, event }
            }
        ),
        (
            ident(),
            1..3u8,
            0..4096u32,
            0..4096u32,
            0.1..2.0f64,
            any::<i64>(),
            prop::collection::vec(any::<u8>(), 0..300),
            ".{0,40}"
        )
            .prop_map(|(product_id, view, width, height, gsd_m, t, pixels, camera_json)| {
                Message::ImageProduct {
                    meta: ImageMeta { product_id, view, width, height, gsd_m, acquired: MissionTime(t), camera_json },
                    pixels,
                }
            }),
        (ident(), ".{0,30}", ident(), ".{0,12}", any::<u8>(), prop::collection::vec(any::<u8>(), 0..300)).prop_map(
            |(product_id, description, file_name, media_type, priority, data)| Message::DataProduct {
                product_id,
                description,
                file_name,
                media_type,
                priority,
                data
            }
        ),
        (node(), any::<i64>()).prop_map(|(node, t)| Message::Heartbeat { node, started: MissionTime(t) }),
        prop::collection::vec((priority(), any::<u64>(), prop::collection::vec(any::<u64>(), 0..5)), 0..4).prop_map(
            |streams| Message::TransportAck {
                streams: streams
                    .into_iter()
                    .map(|(stream, through, beyond)| StreamAck { stream, through, beyond })
                    .collect()
            }
        ),
        (stats(), stats(), stats(), 0.0..2000.0f64, any::<(bool, bool)>(), any::<u64>()).prop_map(
            |(uplink, downlink, orbiter, light_time_s, contact, malformed)| {
                Message::LinkStats { uplink, downlink, orbiter, light_time_s, contact, malformed }
            }
        ),
    ]
}

fn drive() -> impl Strategy<Value = hardware::DriveCommand> {
    (-2.0..2.0f64, -1.0..1.0f64, 0.0..100.0f64)
        .prop_map(|(speed_mps, turn_rate_radps, hold_s)| hardware::DriveCommand { speed_mps, turn_rate_radps, hold_s })
}

fn fault() -> impl Strategy<Value = Option<hardware::HardwareFault>> {
    prop::option::of(prop_oneof![
        (finite(), finite()).prop_map(|(roll_deg, pitch_deg)| hardware::HardwareFault::TipOver { roll_deg, pitch_deg }),
        (0..3usize, 0..3usize, finite(), finite()).prop_map(
            |(a, b, commanded_speed_mps, commanded_turn_rate_radps)| {
                hardware::HardwareFault::BellyContact {
                    along: [hardware::BodyAlong::Front, hardware::BodyAlong::Middle, hardware::BodyAlong::Rear][a],
                    side: [hardware::BodySide::Left, hardware::BodySide::Centre, hardware::BodySide::Right][b],
                    commanded_speed_mps,
                    commanded_turn_rate_radps,
                }
            }
        ),
        Just(hardware::HardwareFault::OutOfSite),
    ])
}

fn vec3() -> impl Strategy<Value = [f64; 3]> {
    prop::array::uniform3(finite())
}

fn hardware_message() -> impl Strategy<Value = Message> {
    prop_oneof![
        drive().prop_map(|command| Message::Drive { command }),
        (any::<u64>(), finite(), finite(), 16..4096u32).prop_map(|(request_id, pan_deg, tilt_deg, size_px)| {
            Message::CaptureRequest { request_id, pan_deg, tilt_deg, size_px }
        }),
        (any::<u64>(), 1..4u8, 0..4096u32, 0..4096u32, finite(), finite(), prop::collection::vec(any::<u8>(), 0..300))
            .prop_map(|(request_id, camera, width, height, pan_deg, tilt_deg, pixels)| Message::CameraImage {
                request_id,
                camera,
                width,
                height,
                pan_deg,
                tilt_deg,
                pixels
            }),
        (0.0..10.0f64, finite(), finite(), vec3(), vec3(), drive(), (finite(), finite()), fault()).prop_map(
            |(period_s, distance_m, heading_rad, gyro_radps, accel_mps2, command, mast_deg, fault)| {
                Message::Sensors {
                    period_s,
                    wheels: hardware::WheelOdometry { distance_m, heading_rad },
                    imu: hardware::ImuReading { gyro_radps, accel_mps2 },
                    command,
                    mast_deg,
                    fault,
                }
            }
        ),
        (vec3(), vec3(), 0.0..1.0f64, finite(), fault()).prop_map(|(p, a, slip, travelled_m, fault)| {
            Message::TruthPose {
                world_from_rover: hardware::Pose3 {
                    x_m: p[0],
                    y_m: p[1],
                    z_m: p[2],
                    roll_rad: a[0],
                    pitch_rad: a[1],
                    yaw_rad: a[2],
                },
                slip,
                travelled_m,
                fault,
            }
        }),
        (any::<u64>(), 64.0..20000.0f64, ".{0,60}").prop_map(|(seed, size_m, config_json)| Message::TruthSite {
            seed,
            size_m,
            config_json
        }),
    ]
}

fn any_message() -> impl Strategy<Value = Message> {
    prop_oneof![8 => message(), 6 => hardware_message()]
}

fn priority() -> impl Strategy<Value = Priority> {
    prop_oneof![Just(Priority::Bulk), Just(Priority::Telemetry), Just(Priority::Event), Just(Priority::Command)]
}

fn envelope() -> impl Strategy<Value = Envelope> {
    (node(), any::<u64>(), any::<i64>(), any_message(), prop::option::of((priority(), any::<u64>()))).prop_map(
        |(sender, seq, t, body, reliable)| {
            let env = Envelope::new(sender, seq, MissionTime(t), body);
            match reliable {
                Some((stream, seq)) => env.with_reliable(Reliable { stream, seq }),
                None => env,
            }
        },
    )
}

proptest! {
    #[test]
    fn every_message_round_trips(env in envelope()) {
        let bytes = encode(&env).unwrap();
        prop_assert_eq!(decode(&bytes).unwrap(), env.clone());
        let (kind, seq, sender, sent) = peek_header(&bytes).unwrap();
        prop_assert_eq!((kind, seq, sender, sent), (env.kind, env.seq, env.sender, env.sent));
    }

    #[test]
    fn trailing_bytes_are_refused(env in envelope(), extra in prop::collection::vec(any::<u8>(), 1..8)) {
        let mut bytes = encode(&env).unwrap();
        bytes.extend(&extra);
        prop_assert_eq!(decode(&bytes), Err(DecodeError::TrailingBytes(extra.len())));
    }

    #[test]
    fn truncated_payloads_are_refused(env in envelope(), cut in 1..64usize) {
        let bytes = encode(&env).unwrap();
        let keep = bytes.len().saturating_sub(cut);
        prop_assert!(decode(&bytes[..keep]).is_err());
    }

    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..200)) {
        let _ = decode(&bytes);
    }
}

#[test]
fn every_kind_is_covered_by_the_generator() {
    // The property test above must see every message kind: check the generator.
    let mut runner = proptest::test_runner::TestRunner::deterministic();
    let mut seen = std::collections::BTreeSet::new();
    for _ in 0..2000 {
        let m = any_message().new_tree(&mut runner).unwrap().current();
        seen.insert(m.kind());
    }
    assert_eq!(seen.into_iter().collect::<Vec<_>>(), MessageKind::ALL.to_vec());
}

fn heartbeat() -> Envelope {
    Envelope::new(Node::Rover, 7, MissionTime(42), Message::Heartbeat { node: Node::Rover, started: MissionTime(0) })
}

#[test]
fn another_version_is_refused_before_anything_else() {
    let mut bytes = encode(&heartbeat()).unwrap();
    let other = PROTOCOL_VERSION as u8 + 1;
    bytes[0] = other;
    assert_eq!(
        decode(&bytes),
        Err(DecodeError::UnsupportedVersion { found: u16::from(other), expected: PROTOCOL_VERSION })
    );
    assert_eq!(decode(&[]), Err(DecodeError::Empty));
}

#[test]
fn a_header_that_lies_about_its_kind_is_refused() {
    let mut env = heartbeat();
    env.kind = MessageKind::Telemetry;
    assert!(matches!(encode(&env), Err(EncodeError::KindMismatch { .. })));
    // Forge one by hand: header of a telemetry, body of a heartbeat.
    let good = encode(&heartbeat()).unwrap();
    let mut forged = postcard::to_stdvec(&PROTOCOL_VERSION).unwrap();
    forged.extend(
        postcard::to_stdvec(&Header {
            kind: MessageKind::Telemetry,
            seq: 7,
            sender: Node::Rover,
            sent: MissionTime(42),
            reliable: None,
        })
        .unwrap(),
    );
    forged.extend(postcard::to_stdvec(&heartbeat().body).unwrap());
    assert_ne!(forged, good);
    assert_eq!(
        decode(&forged),
        Err(DecodeError::KindMismatch { declared: MessageKind::Telemetry, actual: MessageKind::Heartbeat })
    );
}

#[test]
fn decode_expect_checks_the_kind() {
    let bytes = encode(&heartbeat()).unwrap();
    assert!(decode_expect(&bytes, &[MessageKind::Heartbeat]).is_ok());
    assert_eq!(
        decode_expect(&bytes, &[MessageKind::Telemetry]),
        Err(DecodeError::UnexpectedKind { found: MessageKind::Heartbeat, expected: vec![MessageKind::Telemetry] })
    );
}

#[test]
fn priorities_are_listed_highest_first_and_ranked_by_their_place() {
    assert!(Priority::ALL.windows(2).all(|w| w[0] > w[1]));
    for (i, p) in Priority::ALL.into_iter().enumerate() {
        assert_eq!(p.rank(), i, "{p:?}");
    }
    assert!(MessageKind::TeleprogramUpload.priority() > MessageKind::TaskEvent.priority());
    assert!(MessageKind::TaskEvent.priority() > MessageKind::Telemetry.priority());
    assert!(MessageKind::Telemetry.priority() > MessageKind::ImageProduct.priority());
}
