//! The API driven without a port (`tower::ServiceExt::oneshot`), over a real store.

use std::sync::Arc;

use axum::body::Body;
use axum::http::{Request, StatusCode, header};
use serde_json::{Value, json};
use tower::ServiceExt as _;
use vap_clock::{ManualClock, MissionTime, SharedClock};
use vap_protocol::signing::{OperatorKey, UploadGate};
use vap_protocol::{AckOutcome, Envelope, Message, Node, Pose2, RoverState};

use super::*;
use crate::store::{FILE_NAME, Store};

const OPERATOR: &str = "operatortokenoperatortokenoperatortoken";
const VIEWER: &str = "viewertokenviewertokenviewertokenviewer";

struct Fixture {
    dir: tempfile::TempDir,
    hub: Arc<Hub>,
    clock: Arc<ManualClock>,
    /// What the fake loop signed, for the tests to check.
    sent: tokio::sync::mpsc::UnboundedReceiver<Message>,
}

/// A hub over a store in `dir`, with a stand-in for the station's loop that
/// signs uploads as `uplink::upload` does, without a network.
fn fixture_in(dir: tempfile::TempDir, mission: MissionContext) -> Fixture {
    let clock = Arc::new(ManualClock::new(MissionTime::from_secs_f64(10.0)));
    let shared: SharedClock = clock.clone();
    let store = Store::open(&dir.path().join(FILE_NAME)).unwrap();
    let (tx, mut rx) = tokio::sync::mpsc::channel::<UploadOrder>(4);
    let hub = Arc::new(Hub::new(store, shared, dir.path(), tx).unwrap().with_mission(mission));
    let (sent_tx, sent) = tokio::sync::mpsc::unbounded_channel();
    let loop_hub = hub.clone();
    tokio::spawn(async move {
        let key = OperatorKey::from_secret_bytes([5; 32]);
        while let Some(order) = rx.recv().await {
            let begun = loop_hub.store().begin_upload(&order.id, loop_hub.now());
            let answer = match begun {
                Ok(Some((program, seq))) => {
                    let _ = sent_tx.send(key.upload(program, seq));
                    Ok(loop_hub.store().program(&order.id).unwrap().unwrap())
                }
                Ok(None) => Err(UploadError::NotFound(order.id.clone())),
                Err(_) => Err(UploadError::NotStored { id: order.id.clone(), status: "uploaded".into() }),
            };
            let _ = order.reply.send(answer);
        }
    });
    Fixture { dir, hub, clock, sent }
}

fn fixture() -> Fixture {
    fixture_in(tempfile::tempdir().unwrap(), MissionContext::default())
}

impl Fixture {
    fn app(&self) -> axum::Router {
        app(ApiState { hub: self.hub.clone(), tokens: Tokens::new(OPERATOR, VIEWER) })
    }

    async fn call(
        &self,
        method: &str,
        uri: &str,
        token: Option<&str>,
        body: Option<Value>,
    ) -> (StatusCode, String, Value) {
        let mut req = Request::builder().method(method).uri(uri);
        if let Some(t) = token {
            req = req.header(header::AUTHORIZATION, format!("Bearer {t}"));
        }
        let body = match body {
            Some(v) => {
                req = req.header(header::CONTENT_TYPE, "application/json");
                Body::from(v.to_string())
            }
            None => Body::empty(),
        };
        self.send(req.body(body).unwrap()).await
    }

    async fn send(&self, req: Request<Body>) -> (StatusCode, String, Value) {
        let res = self.app().oneshot(req).await.unwrap();
        let status = res.status();
        let ct = res.headers().get(header::CONTENT_TYPE).map(|v| v.to_str().unwrap().to_string()).unwrap_or_default();
        let bytes = axum::body::to_bytes(res.into_body(), 1 << 24).await.unwrap();
        let v = serde_json::from_slice(&bytes).unwrap_or(Value::String(String::from_utf8_lossy(&bytes).into()));
        (status, ct, v)
    }
}

fn good_program(id: &str) -> Value {
    json!({ "id": id, "tasks": [ { "type": "wait", "duration_s": 30 }, { "id": "go", "type": "move_to", "to": [3.0, 4.0] } ] })
}

fn from_rover(seq: u64, sent_s: f64, body: Message) -> Envelope {
    Envelope::new(Node::Rover, seq, MissionTime::from_secs_f64(sent_s), body)
}

#[tokio::test]
async fn the_openapi_document_covers_every_route_and_needs_no_token() {
    let f = fixture();
    let (status, _, doc) = f.call("GET", "/api/openapi.json", None, None).await;
    assert_eq!(status, StatusCode::OK);
    assert!(doc["openapi"].as_str().unwrap().starts_with("3."), "{doc}");
    let paths: Vec<&str> = doc["paths"].as_object().unwrap().keys().map(String::as_str).collect();
    for p in [
        "/api/openapi.json",
        "/api/v1/mission",
        "/api/v1/teleprograms",
        "/api/v1/teleprograms/{id}",
        "/api/v1/teleprograms/{id}/upload",
        "/api/v1/plan",
        "/api/v1/events",
        "/api/v1/events/history",
        "/api/v1/products",
        "/api/v1/products/{id}",
        "/api/v1/map",
        "/api/v1/map/{name}",
    ] {
        assert!(paths.contains(&p), "{p} missing from {paths:?}");
    }
    assert_eq!(doc["components"]["securitySchemes"]["bearer"]["scheme"], "bearer");
    // Every documented operation is routed: none answers "no such route".
    for (path, ops) in doc["paths"].as_object().unwrap() {
        for method in ops.as_object().unwrap().keys() {
            let uri = path.replace("{id}", "x").replace("{name}", "x");
            let req = Request::builder()
                .method(method.to_uppercase().as_str())
                .uri(&uri)
                .header(header::AUTHORIZATION, format!("Bearer {VIEWER}"))
                .body(Body::empty())
                .unwrap();
            // Only the head: the event stream never ends.
            let res = f.app().oneshot(req).await.unwrap();
            let routed = res.status() != StatusCode::NOT_FOUND || path.contains('{');
            assert!(routed, "{method} {path}: {}", res.status());
            assert_ne!(res.status(), StatusCode::METHOD_NOT_ALLOWED, "{method} {path}");
        }
    }
}

#[tokio::test]
async fn reads_need_a_token_and_writes_the_operator_token() {
    let f = fixture();
    let (status, ct, v) = f.call("POST", "/api/v1/teleprograms", None, Some(good_program("p"))).await;
    assert_eq!((status, ct.as_str()), (StatusCode::UNAUTHORIZED, problem::PROBLEM_JSON));
    assert!(v["detail"].as_str().unwrap().contains("Authorization"), "{v}");
    let (status, _, v) = f.call("POST", "/api/v1/teleprograms", Some(VIEWER), Some(good_program("p"))).await;
    assert_eq!(status, StatusCode::FORBIDDEN, "{v}");
    let (status, _, _) = f.call("POST", "/api/v1/teleprograms", Some("wrong"), Some(good_program("p"))).await;
    assert_eq!(status, StatusCode::UNAUTHORIZED);
    let (status, _, _) = f.call("POST", "/api/v1/teleprograms/p/upload", Some(VIEWER), None).await;
    assert_eq!(status, StatusCode::FORBIDDEN);
    assert!(f.hub.store().programs().unwrap().is_empty(), "nothing stored by a refused write");
    let (status, _, _) = f.call("GET", "/api/v1/mission", None, None).await;
    assert_eq!(status, StatusCode::UNAUTHORIZED);
    let res = f.app().oneshot(Request::builder().uri("/api/v1/mission").body(Body::empty()).unwrap()).await.unwrap();
    assert_eq!(res.headers()[header::WWW_AUTHENTICATE], "Bearer");
    for token in [VIEWER, OPERATOR] {
        let (status, _, _) = f.call("GET", "/api/v1/mission", Some(token), None).await;
        assert_eq!(status, StatusCode::OK);
    }
    let (status, _, v) = f.call("POST", "/api/v1/teleprograms", Some(OPERATOR), Some(good_program("p"))).await;
    assert_eq!(status, StatusCode::CREATED, "{v}");
    assert_eq!(
        (v["id"].as_str(), v["status"].as_str(), v["stored_s"].as_f64()),
        (Some("p"), Some("stored"), Some(10.0))
    );
}

#[tokio::test]
async fn bad_teleprograms_are_problems_naming_what_is_wrong_and_nothing_is_stored() {
    let f = fixture();
    let post = |body: Value| f.call("POST", "/api/v1/teleprograms", Some(OPERATOR), Some(body));
    // Validation: the task index, its id and the field.
    let (status, ct, v) =
        post(json!({ "id": "p", "tasks": [ { "type": "wait", "duration_s": 1 }, { "id": "w", "type": "wait", "duration_s": -1 } ] }))
            .await;
    assert_eq!((status, ct.as_str()), (StatusCode::UNPROCESSABLE_ENTITY, problem::PROBLEM_JSON));
    assert_eq!(
        (v["task_index"].as_u64(), v["task_id"].as_str(), v["pointer"].as_str()),
        (Some(1), Some("w"), Some("/tasks/1"))
    );
    assert!(v["detail"].as_str().unwrap().contains("duration_s"), "{v}");
    // An unknown field, a wrong type: named with their place.
    let (status, _, v) = post(json!({ "id": "p", "tasks": [], "colour": "red" })).await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    assert!(v["detail"].as_str().unwrap().contains("colour"), "{v}");
    let (status, _, v) = post(json!({ "id": "p", "tasks": [ { "type": "wait", "duration_s": "long" } ] })).await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    assert!(v["pointer"].as_str().unwrap().starts_with("/tasks/0"), "{v}");
    // A route that does not exist.
    let (status, _, v) = post(json!({ "id": "p", "tasks": [ { "type": "follow_route", "route": "r9" } ],
        "network": { "routes": [ { "id": "r1", "points": [[0.0, 0.0], [5.0, 0.0]] } ] } }))
    .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    assert!(v["detail"].as_str().unwrap().contains("\"r9\" is not in the program's network"), "{v}");
    // Malformed JSON, trailing bytes, the wrong media type, an oversized body.
    let raw = |body: &'static str, ct: &str| {
        Request::builder()
            .method("POST")
            .uri("/api/v1/teleprograms")
            .header(header::AUTHORIZATION, format!("Bearer {OPERATOR}"))
            .header(header::CONTENT_TYPE, ct)
            .body(Body::from(body))
            .unwrap()
    };
    let (status, _, v) = f.send(raw("{\"id\": ", "application/json")).await;
    assert_eq!(status, StatusCode::BAD_REQUEST, "{v}");
    let (status, _, _) =
        f.send(raw("{\"id\":\"p\",\"tasks\":[{\"type\":\"wait\",\"duration_s\":1}]} x", "application/json")).await;
    assert_eq!(status, StatusCode::BAD_REQUEST);
    let (status, _, _) = f.send(raw("id = \"p\"", "application/toml")).await;
    assert_eq!(status, StatusCode::UNSUPPORTED_MEDIA_TYPE);
    let big = json!({ "id": "p", "tasks": [ { "type": "move_to", "waypoints": vec![[1.0, 2.0]; 40_000] } ] });
    let (status, ct, v) = post(big).await;
    assert_eq!((status, ct.as_str()), (StatusCode::PAYLOAD_TOO_LARGE, problem::PROBLEM_JSON), "{v}");
    assert!(f.hub.store().programs().unwrap().is_empty(), "nothing stored half-way");
    // A duplicate id is a conflict; unknown routes and ids are problems too.
    assert_eq!(post(good_program("p")).await.0, StatusCode::CREATED);
    let (status, _, v) = post(good_program("p")).await;
    assert_eq!(status, StatusCode::CONFLICT, "{v}");
    let (status, ct, _) = f.call("GET", "/api/v1/nothing", Some(VIEWER), None).await;
    assert_eq!((status, ct.as_str()), (StatusCode::NOT_FOUND, problem::PROBLEM_JSON));
    let (status, _, _) = f.call("GET", "/api/v1/teleprograms/q", Some(VIEWER), None).await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    let (status, _, _) = f.call("GET", "/api/v1/events/history?limit=0", Some(VIEWER), None).await;
    assert_eq!(status, StatusCode::BAD_REQUEST);
}

#[tokio::test]
async fn an_upload_is_signed_with_a_fresh_sequence_and_its_status_follows_the_rover() {
    let mut f = fixture();
    let post = f.call("POST", "/api/v1/teleprograms", Some(OPERATOR), Some(good_program("a"))).await;
    assert_eq!(post.0, StatusCode::CREATED);
    f.clock.set(MissionTime::from_secs_f64(20.0));
    let (status, _, v) = f.call("POST", "/api/v1/teleprograms/a/upload", Some(OPERATOR), None).await;
    assert_eq!(status, StatusCode::ACCEPTED, "{v}");
    assert_eq!(
        (v["status"].as_str(), v["sequence"].as_u64(), v["uploaded_s"].as_f64()),
        (Some("uploaded"), Some(1), Some(20.0))
    );
    let Message::TeleprogramUpload { program, sequence, signature } = f.sent.recv().await.unwrap() else { panic!() };
    let mut gate = UploadGate::new(OperatorKey::from_secret_bytes([5; 32]).public());
    assert!(gate.admit(&program, sequence, &signature).is_ok());
    let (status, _, _) = f.call("POST", "/api/v1/teleprograms/a/upload", Some(OPERATOR), None).await;
    assert_eq!(status, StatusCode::CONFLICT, "an upload is never repeated");
    let (status, _, _) = f.call("POST", "/api/v1/teleprograms/zz/upload", Some(OPERATOR), None).await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    // The rover's acknowledgement, then its completion.
    let ack = Message::TeleprogramAck { program_id: "a".into(), sequence: 1, outcome: AckOutcome::Accepted };
    f.hub.received(&from_rover(0, 30.0, ack), MissionTime::from_secs_f64(32.0)).await.unwrap();
    let (_, _, v) = f.call("GET", "/api/v1/teleprograms/a", Some(VIEWER), None).await;
    assert_eq!(
        (v["status"].as_str(), v["ack_sent_s"].as_f64(), v["ack_received_s"].as_f64()),
        (Some("acknowledged"), Some(30.0), Some(32.0))
    );
    // A second program refused on board: the reason is its status.
    f.call("POST", "/api/v1/teleprograms", Some(OPERATOR), Some(good_program("b"))).await;
    f.call("POST", "/api/v1/teleprograms/b/upload", Some(OPERATOR), None).await;
    let reason = "replay refused: sequence number 2 is not greater than 5, the last accepted";
    let nack = Message::TeleprogramAck {
        program_id: "b".into(),
        sequence: 2,
        outcome: AckOutcome::Rejected { task_index: None, reason: reason.into() },
    };
    f.hub.received(&from_rover(1, 40.0, nack), MissionTime::from_secs_f64(41.0)).await.unwrap();
    let (_, _, v) = f.call("GET", "/api/v1/teleprograms/b", Some(VIEWER), None).await;
    assert_eq!(
        (v["status"].as_str(), v["reason"].as_str(), v["sequence"].as_u64()),
        (Some("rejected"), Some(reason), Some(2))
    );
}

fn telemetry(x_m: f64) -> Message {
    Message::Telemetry {
        world_from_rover: Pose2 { x_m, y_m: 2.0, yaw_rad: std::f64::consts::FRAC_PI_2 },
        pose_covariance: vap_protocol::PoseCovariance::default(),
        current_task: Some("go".into()),
        state: RoverState::Moving,
        odometry_m: 4.5,
    }
}

fn link_stats() -> Envelope {
    let body = Message::LinkStats {
        uplink: Default::default(),
        downlink: vap_protocol::DirectionStats { queue_depth: 3, ..Default::default() },
        orbiter: Default::default(),
        light_time_s: 5.5,
        contact: (true, false),
        malformed: 0,
    };
    Envelope::new(Node::Link, 0, MissionTime::from_secs_f64(49.0), body)
}

#[tokio::test]
async fn the_mission_state_comes_from_the_latest_telemetry_and_link_statistics() {
    let f = fixture();
    let (_, _, v) = f.call("GET", "/api/v1/mission", Some(VIEWER), None).await;
    assert_eq!((v["now_s"].as_f64(), &v["rover"], &v["link"]), (Some(10.0), &Value::Null, &Value::Null));
    f.hub.received(&from_rover(0, 40.0, telemetry(1.0)), MissionTime::from_secs_f64(45.5)).await.unwrap();
    f.hub.received(&from_rover(1, 44.0, telemetry(3.0)), MissionTime::from_secs_f64(49.5)).await.unwrap();
    f.hub.received(&link_stats(), MissionTime::from_secs_f64(49.0)).await.unwrap();
    let (_, _, v) = f.call("GET", "/api/v1/mission", Some(VIEWER), None).await;
    assert_eq!(v["light_time_s"], 5.5);
    assert_eq!(v["rover"]["pose"]["x_m"], 3.0);
    assert!((v["rover"]["pose"]["yaw_deg"].as_f64().unwrap() - 90.0).abs() < 1e-9);
    assert_eq!(
        (v["rover"]["state"].as_str(), v["rover"]["sent_s"].as_f64(), v["rover"]["received_s"].as_f64()),
        (Some("moving"), Some(44.0), Some(49.5))
    );
    assert_eq!(
        (v["link"]["downlink"]["queue_depth"].as_u64(), v["link"]["downlink"]["contact"].as_bool()),
        (Some(3), Some(false))
    );
    assert_eq!(v["records"], 3);
}

#[tokio::test]
async fn the_live_stream_carries_each_record_with_its_mission_times_and_resumes_from_the_store() {
    let f = fixture();
    f.hub.received(&from_rover(0, 40.0, telemetry(1.0)), MissionTime::from_secs_f64(45.5)).await.unwrap();
    let req = Request::builder()
        .uri("/api/v1/events")
        .header(header::AUTHORIZATION, format!("Bearer {VIEWER}"))
        .header("last-event-id", "0")
        .body(Body::empty())
        .unwrap();
    let res = f.app().oneshot(req).await.unwrap();
    assert_eq!(res.headers()[header::CONTENT_TYPE], "text/event-stream");
    let mut body = res.into_body().into_data_stream();
    let mut text = String::new();
    let mut next =
        async || String::from_utf8(futures_util::StreamExt::next(&mut body).await.unwrap().unwrap().to_vec()).unwrap();
    // The stored record first (resumed after 0), then a live one.
    text.push_str(&next().await);
    f.hub.received(&link_stats(), MissionTime::from_secs_f64(50.0)).await.unwrap();
    while !text.contains("id: 2") {
        text.push_str(&tokio::time::timeout(std::time::Duration::from_secs(5), next()).await.unwrap());
    }
    assert!(text.contains("event: telemetry\ndata: ") && text.contains("id: 1"), "{text}");
    assert!(text.contains("\"sent_s\":40.0") && text.contains("\"received_s\":45.5"), "{text}");
    assert!(text.contains("event: link_stats") && text.contains("\"received_s\":50.0"), "{text}");
    let (_, _, v) = f.call("GET", "/api/v1/events/history?after=1", Some(VIEWER), None).await;
    assert_eq!(v.as_array().unwrap().len(), 1);
    assert_eq!(v[0]["kind"], "link_stats");
}

/// A site map build's report that lists `files`.
fn report_listing(files: &[&str]) -> vap_mapping::site_map::SiteMapReport {
    let dem = vap_dem::Dem::from_fn(0.0, 0.0, 1.0, 3, 3, |x, _| x as f32).unwrap();
    vap_mapping::site_map::SiteMapReport {
        files: files.iter().map(|f| f.to_string()).collect(),
        ..crate::map::report_of(&dem)
    }
}

#[tokio::test]
async fn map_files_are_served_from_the_run_folder_and_no_path_escapes_it() {
    let f = fixture();
    let (_, _, v) = f.call("GET", "/api/v1/map", Some(VIEWER), None).await;
    assert_eq!(v, json!([]));
    std::fs::write(f.dir.path().join("hillshade.png"), b"\x89PNG fake").unwrap();
    std::fs::create_dir(f.dir.path().join("layers")).unwrap();
    std::fs::write(f.dir.path().join("layers/slope.png"), b"png").unwrap();
    std::fs::write(f.dir.path().join("routes.geojson"), b"{}").unwrap();
    std::fs::write(f.dir.path().join("secret.txt"), b"no").unwrap();
    f.hub.map_ready(&report_listing(&["hillshade.png", "layers/", "missing.tif"])).await.unwrap();
    let (_, _, v) = f.call("GET", "/api/v1/map", Some(VIEWER), None).await;
    let names: Vec<&str> = v.as_array().unwrap().iter().map(|f| f["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["hillshade.png", "layers/slope.png", "routes.geojson"]);
    // The planned routes come later, added to the list; a program file is no map file.
    std::fs::write(f.dir.path().join("routes.png"), b"png").unwrap();
    std::fs::write(f.dir.path().join("teleprogram.toml"), b"id = 1").unwrap();
    f.hub.add_map_files(&["routes.png".into(), "teleprogram.toml".into()]).await.unwrap();
    let (_, _, v) = f.call("GET", "/api/v1/map", Some(VIEWER), None).await;
    let names: Vec<&str> = v.as_array().unwrap().iter().map(|f| f["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["hillshade.png", "layers/slope.png", "routes.geojson", "routes.png"]);
    let (status, ct, _) = f.call("GET", "/api/v1/map/layers%2Fslope.png", Some(VIEWER), None).await;
    assert_eq!((status, ct.as_str()), (StatusCode::OK, "image/png"));
    let (_, ct, _) = f.call("GET", "/api/v1/map/routes.geojson", Some(VIEWER), None).await;
    assert_eq!(ct, "application/geo+json");
    for bad in ["..%2F..%2Fetc%2Fpasswd", "%2Fetc%2Fpasswd", "layers%2F..%2F..%2Fx", "a%5Cb"] {
        let (status, ct, v) = f.call("GET", &format!("/api/v1/map/{bad}"), Some(VIEWER), None).await;
        assert_eq!((status, ct.as_str()), (StatusCode::BAD_REQUEST, problem::PROBLEM_JSON), "{bad}: {v}");
    }
    // A file of the run folder that is not the map's is not served.
    let (status, _, _) = f.call("GET", "/api/v1/map/secret.txt", Some(VIEWER), None).await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    // A link out of the run folder escapes too.
    #[cfg(unix)]
    {
        std::os::unix::fs::symlink("/etc", f.dir.path().join("etc")).unwrap();
        let (status, _, _) = f.call("GET", "/api/v1/map/etc%2Fpasswd", Some(VIEWER), None).await;
        assert_eq!(status, StatusCode::BAD_REQUEST);
    }
}

#[tokio::test]
async fn after_a_restart_without_a_clean_stop_the_api_answers_the_same() {
    let f = fixture();
    f.call("POST", "/api/v1/teleprograms", Some(OPERATOR), Some(good_program("a"))).await;
    f.call("POST", "/api/v1/teleprograms/a/upload", Some(OPERATOR), None).await;
    f.call("POST", "/api/v1/teleprograms", Some(OPERATOR), Some(good_program("b"))).await;
    let ack = Message::TeleprogramAck { program_id: "a".into(), sequence: 1, outcome: AckOutcome::Accepted };
    f.hub.received(&from_rover(0, 30.0, ack), MissionTime::from_secs_f64(32.0)).await.unwrap();
    f.hub.received(&from_rover(1, 33.0, telemetry(2.0)), MissionTime::from_secs_f64(35.0)).await.unwrap();
    let data = Message::DataProduct {
        product_id: "a/t1/soil.json".into(),
        description: "soil: soil.json".into(),
        file_name: "soil.json".into(),
        media_type: "application/json".into(),
        priority: 0,
        data: vec![7; 100],
    };
    f.hub.received(&from_rover(2, 34.0, data), MissionTime::from_secs_f64(36.0)).await.unwrap();
    f.hub.received(&link_stats(), MissionTime::from_secs_f64(49.0)).await.unwrap();
    std::fs::write(f.dir.path().join("dem.tif"), b"tiff").unwrap();
    f.hub.map_ready(&report_listing(&["dem.tif"])).await.unwrap();
    let reads = [
        "/api/v1/teleprograms",
        "/api/v1/teleprograms/a",
        "/api/v1/teleprograms/b",
        "/api/v1/events/history",
        "/api/v1/products",
        "/api/v1/products/a%2Ft1%2Fsoil.json",
        "/api/v1/map",
        "/api/v1/map/dem.tif",
    ];
    let mut before = Vec::new();
    for uri in reads {
        before.push(f.call("GET", uri, Some(VIEWER), None).await);
    }
    let (_, _, mission_before) = f.call("GET", "/api/v1/mission", Some(VIEWER), None).await;
    // The station dies: nothing is closed or flushed.
    let Fixture { dir, hub, .. } = f;
    std::mem::forget(hub);
    let g = fixture_in(dir, MissionContext::default());
    for (uri, answer) in reads.iter().zip(before) {
        assert_eq!(g.call("GET", uri, Some(VIEWER), None).await, answer, "{uri}");
    }
    let (_, _, mission_after) = g.call("GET", "/api/v1/mission", Some(VIEWER), None).await;
    assert_eq!(mission_after, mission_before);
    // The next upload takes the next sequence number: none is ever reused.
    let (_, _, v) = g.call("POST", "/api/v1/teleprograms/b/upload", Some(OPERATOR), None).await;
    assert_eq!(v["sequence"], 2);
}

#[tokio::test]
async fn the_mission_state_gives_each_direction_its_open_or_next_contact_window_from_the_link_configuration() {
    let mut link = vap_config::link::LinkConfig::default();
    link.downlink.contact =
        Some(vap_config::link::ContactConfig { windows: vec![(0.0, 5.0), (20.0, 30.0)], period_s: Some(100.0) });
    link.uplink.contact = Some(vap_config::link::ContactConfig { windows: vec![(0.0, 5.0)], period_s: None });
    let mission = MissionContext { link, deadline: MissionTime::from_secs_f64(900.0), ..MissionContext::default() };
    let f = fixture_in(tempfile::tempdir().unwrap(), mission);
    // Mission time 10 s: the downlink's next window is [20, 30); the uplink's one window is over.
    let (_, _, v) = f.call("GET", "/api/v1/mission", Some(VIEWER), None).await;
    assert_eq!(v["contact"]["downlink"], json!({ "open_now": false, "open_s": 20.0, "close_s": 30.0 }), "{v}");
    assert_eq!(v["contact"]["uplink"], Value::Null, "no window left: {v}");
    assert_eq!(v["contact"]["orbiter"], json!({ "open_now": true, "open_s": 10.0, "close_s": null }), "{v}");
    assert_eq!(v["deadline_s"], 900.0);
    assert_eq!(v["map"], Value::Null, "no map before it is built");
    f.clock.set(MissionTime::from_secs_f64(125.0));
    let (_, _, v) = f.call("GET", "/api/v1/mission", Some(VIEWER), None).await;
    assert_eq!(v["contact"]["downlink"], json!({ "open_now": true, "open_s": 120.0, "close_s": 130.0 }), "{v}");
}

#[tokio::test]
async fn planning_needs_the_operator_the_site_map_and_a_goal() {
    let f = fixture();
    let goals = json!({ "goals": [ { "at": [5.0, 0.0] } ] });
    let (status, _, _) = f.call("POST", "/api/v1/plan", Some(VIEWER), Some(goals.clone())).await;
    assert_eq!(status, StatusCode::FORBIDDEN);
    let (status, _, v) = f.call("POST", "/api/v1/plan", Some(OPERATOR), Some(goals)).await;
    assert_eq!(status, StatusCode::CONFLICT, "{v}");
    assert!(v["detail"].as_str().unwrap().contains("site map is not built"), "{v}");
    let (status, _, v) = f.call("POST", "/api/v1/plan", Some(OPERATOR), Some(json!({ "goals": [] }))).await;
    assert_eq!((status, v["pointer"].as_str()), (StatusCode::UNPROCESSABLE_ENTITY, Some("/goals")), "{v}");
    let bad = json!({ "goals": [ { "at": [5.0, 0.0], "colour": "red" } ] });
    let (status, _, v) = f.call("POST", "/api/v1/plan", Some(OPERATOR), Some(bad)).await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{v}");
    assert!(
        v["pointer"].as_str().unwrap().starts_with("/goals/0") && v["detail"].as_str().unwrap().contains("colour"),
        "{v}"
    );
    assert!(f.hub.store().programs().unwrap().is_empty(), "planning stores nothing");
}
