//! The operator web API: [`app`] builds the router over the shared [`Hub`],
//! so tests drive it without a port (`tower::ServiceExt::oneshot`); the Earth
//! station serves it on a loopback port during the mission
//! (`docs/operator-api.md`).
//!
//! Every route is in the OpenAPI document (`GET /api/openapi.json`) by
//! construction: the router is built from the handlers' `utoipa::path`
//! annotations (`utoipa_axum::routes!`). Everything but that document needs a
//! bearer token ([`auth`]); errors are problem documents ([`problem`]); request
//! bodies are limited to [`MAX_BODY_BYTES`]. Mission times come from the
//! mission clock, never the wall clock.

// A problem document is built once per failed request and returned by value
// straight into a response: boxing it would buy nothing.
#![allow(clippy::result_large_err)]

pub mod auth;
pub mod hub;
pub mod plan;
pub mod problem;

use std::convert::Infallible;
use std::sync::Arc;

use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::{DefaultBodyLimit, Path, Query, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::{Extension, Json};
use futures_util::Stream;
use serde::{Deserialize, Serialize};
use tokio_stream::StreamExt as _;
use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
use utoipa::{IntoParams, Modify, OpenApi, ToSchema};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;
use vap_protocol::teleprogram::ProgramFile;
use vap_protocol::{DirectionStats, Message, RoverState};

pub use auth::Tokens;
use auth::{Operator, Viewer};
pub use hub::{Hub, Latest, MissionContext, Stored, UploadError, UploadOrder};
use problem::Problem;

use crate::store::{MapFile, ProductInfo, ProgramRow, ProgramSource, Record};

/// Largest request body, bytes (a teleprogram of the largest size the protocol allows is far smaller).
pub const MAX_BODY_BYTES: usize = 256 * 1024;
/// Most records one history call returns.
pub const MAX_HISTORY: u32 = 10_000;

/// What every handler sees.
#[derive(Clone, Debug)]
pub struct ApiState {
    /// The store, the live feed, the clock, the run folder.
    pub hub: Arc<Hub>,
    /// The run's tokens.
    pub tokens: Tokens,
}

#[derive(OpenApi)]
#[openapi(
    info(title = "VAP Earth station", description = "The operator station's API: mission state, map, teleprograms, events, products."),
    modifiers(&BearerAuth),
    components(schemas(Problem))
)]
struct ApiDoc;

struct BearerAuth;

impl Modify for BearerAuth {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        let components = openapi.components.get_or_insert_with(Default::default);
        components.add_security_scheme(
            "bearer",
            SecurityScheme::Http(HttpBuilder::new().scheme(HttpAuthScheme::Bearer).build()),
        );
    }
}

/// The API over `state`.
pub fn app(state: ApiState) -> axum::Router {
    let (router, doc) = OpenApiRouter::with_openapi(ApiDoc::openapi())
        .routes(routes!(console))
        .routes(routes!(openapi_json))
        .routes(routes!(get_mission))
        .routes(routes!(list_programs, create_program))
        .routes(routes!(get_program))
        .routes(routes!(upload_program))
        .routes(routes!(plan::plan))
        .routes(routes!(events))
        .routes(routes!(events_history))
        .routes(routes!(list_products))
        .routes(routes!(get_product))
        .routes(routes!(list_map_files))
        .routes(routes!(get_map_file))
        .split_for_parts();
    router
        .fallback(|| async { Problem::not_found("no such route") })
        .method_not_allowed_fallback(|| async {
            Problem::new(StatusCode::METHOD_NOT_ALLOWED, "this route does not take that method")
        })
        .layer(Extension(Arc::new(doc)))
        .layer(DefaultBodyLimit::max(MAX_BODY_BYTES))
        .with_state(state)
}

/// Serves the API on a loopback port the OS gives; returns its URL (`http://127.0.0.1:<port>`).
pub async fn serve(state: ApiState) -> std::io::Result<String> {
    let listener = tokio::net::TcpListener::bind((std::net::Ipv4Addr::LOCALHOST, 0)).await?;
    let url = format!("http://{}", listener.local_addr()?);
    tokio::spawn(async move {
        if let Err(e) = axum::serve(listener, app(state)).await {
            tracing::error!(error = %e, "the API server stopped");
        }
    });
    Ok(url)
}

/// The operator's console: one page of plain HTML, CSS and JavaScript, embedded in
/// the binary, that reads and drives this API with the token the operator pastes
/// or gives in the URL fragment (`/#token=...`).
pub const CONSOLE_HTML: &str = include_str!("console.html");

/// The operator's console (an HTML page; no token needed to load it, every call it makes needs one).
#[utoipa::path(get, path = "/", tag = "meta",
    responses((status = 200, description = "The console page", content_type = "text/html", body = String)))]
async fn console() -> axum::response::Html<&'static str> {
    axum::response::Html(CONSOLE_HTML)
}

/// The OpenAPI 3 document (no token needed).
#[utoipa::path(get, path = "/api/openapi.json", tag = "meta",
    responses((status = 200, description = "The OpenAPI document", content_type = "application/json", body = Object)))]
async fn openapi_json(Extension(doc): Extension<Arc<utoipa::openapi::OpenApi>>) -> Json<utoipa::openapi::OpenApi> {
    Json((*doc).clone())
}

/// A planar pose, site frame.
#[derive(Clone, Debug, PartialEq, Serialize, ToSchema)]
pub struct PoseView {
    /// East, metres.
    pub x_m: f64,
    /// North, metres.
    pub y_m: f64,
    /// Heading, degrees counter-clockwise from east.
    pub yaw_deg: f64,
}

/// The rover as its latest telemetry says.
#[derive(Clone, Debug, PartialEq, Serialize, ToSchema)]
pub struct RoverView {
    /// What it is doing (`idle`, `moving`, `waiting`, `experimenting`, `transmitting`, `modelling`, `fault`).
    pub state: String,
    /// Its own pose estimate.
    pub pose: PoseView,
    /// The task it is executing.
    pub current_task: Option<String>,
    /// Distance driven, metres.
    pub odometry_m: f64,
    /// Mission time the telemetry was sent, seconds.
    pub sent_s: f64,
    /// Mission time it arrived, seconds.
    pub received_s: f64,
}

/// One direction of the link.
#[derive(Clone, Debug, PartialEq, Serialize, ToSchema)]
pub struct DirectionView {
    /// Messages waiting or in transmission.
    pub queue_depth: u64,
    /// Bytes waiting or in transmission.
    pub queue_bytes: u64,
    /// Messages delivered.
    pub messages_delivered: u64,
    /// Messages dropped.
    pub dropped: u64,
    /// Whether its contact window is open (the orbiter relay: always reported open).
    pub contact: bool,
}

impl DirectionView {
    fn of(s: &DirectionStats, contact: bool) -> DirectionView {
        DirectionView {
            queue_depth: s.queue_depth,
            queue_bytes: s.queue_bytes,
            messages_delivered: s.messages_delivered,
            dropped: s.dropped,
            contact,
        }
    }
}

impl RoverView {
    /// The rover as a telemetry record says (none: not telemetry).
    pub fn of(r: &Record) -> Option<RoverView> {
        match Message::deserialize(&r.body) {
            Ok(Message::Telemetry { world_from_rover: p, current_task, state, odometry_m, .. }) => Some(RoverView {
                state: state_name(state).into(),
                pose: PoseView { x_m: p.x_m, y_m: p.y_m, yaw_deg: p.yaw_rad.to_degrees() },
                current_task,
                odometry_m,
                sent_s: r.sent_s,
                received_s: r.received_s,
            }),
            _ => None,
        }
    }
}

/// The link as its latest statistics say.
#[derive(Clone, Debug, PartialEq, Serialize, ToSchema)]
pub struct LinkView {
    /// One-way light time, seconds.
    pub light_time_s: f64,
    /// Earth to Mars.
    pub uplink: DirectionView,
    /// Mars to Earth.
    pub downlink: DirectionView,
    /// The orbiter's relay to Earth.
    pub orbiter: DirectionView,
    /// Payloads the link could not decode.
    pub malformed: u64,
    /// Mission time the statistics were published, seconds.
    pub sent_s: f64,
}

impl LinkView {
    /// The link as a statistics record says (none: not link statistics).
    pub fn of(r: &Record) -> Option<LinkView> {
        match Message::deserialize(&r.body) {
            Ok(Message::LinkStats { uplink, downlink, orbiter, light_time_s, contact, malformed }) => Some(LinkView {
                light_time_s,
                uplink: DirectionView::of(&uplink, contact.0),
                downlink: DirectionView::of(&downlink, contact.1),
                orbiter: DirectionView::of(&orbiter, true),
                malformed,
                sent_s: r.sent_s,
            }),
            _ => None,
        }
    }
}

/// A direction's contact window (from the link's configuration, the schedule the link runs by).
#[derive(Clone, Debug, PartialEq, Serialize, ToSchema)]
pub struct WindowView {
    /// Whether it is open now.
    pub open_now: bool,
    /// When it opens (or opened, when open now), mission seconds.
    pub open_s: f64,
    /// When it closes, mission seconds (none: never, a direction with no windows).
    pub close_s: Option<f64>,
}

/// The contact window of each direction: the one open now, or else the next (none: no window is left).
#[derive(Clone, Debug, PartialEq, Serialize, ToSchema)]
pub struct ContactView {
    /// Earth to Mars.
    pub uplink: Option<WindowView>,
    /// Mars to Earth.
    pub downlink: Option<WindowView>,
    /// The orbiter's relay to Earth.
    pub orbiter: Option<WindowView>,
}

impl ContactView {
    /// The windows of `link` at `now`.
    pub fn at(link: &vap_config::link::LinkConfig, now: vap_clock::MissionTime) -> ContactView {
        let of = |d: &vap_config::link::DirectionConfig| {
            vap_link::model::contact_window(d, now).map(|w| WindowView {
                open_now: w.is_open(now),
                open_s: w.open.as_secs_f64(),
                close_s: w.close.map(|c| c.as_secs_f64()),
            })
        };
        ContactView { uplink: of(&link.uplink), downlink: of(&link.downlink), orbiter: of(&link.orbiter) }
    }
}

/// Where the site map's grid lies (the DEM, its layers and the hillshade share it).
#[derive(Clone, Debug, PartialEq, Serialize, ToSchema)]
pub struct MapGridView {
    /// Site-frame x of the south-west post, metres.
    pub origin_x_m: f64,
    /// Site-frame y of the south-west post, metres.
    pub origin_y_m: f64,
    /// Post spacing, metres.
    pub spacing_m: f64,
    /// Posts per row (the hillshade's width in pixels).
    pub width: u64,
    /// Rows (the hillshade's height in pixels; its first row is the northern one).
    pub height: u64,
}

/// The mission's state.
#[derive(Clone, Debug, PartialEq, Serialize, ToSchema)]
pub struct MissionView {
    /// Mission time now, seconds.
    pub now_s: f64,
    /// One-way light time, seconds (from the latest link statistics).
    pub light_time_s: Option<f64>,
    /// The rover (none before its first telemetry).
    pub rover: Option<RoverView>,
    /// The link (none before its first statistics).
    pub link: Option<LinkView>,
    /// The contact windows: the one open now or the next, per direction.
    pub contact: ContactView,
    /// Where the rover started (the site frame's origin of its traverse).
    pub rover_start: PoseView,
    /// The site map's grid, once it is built.
    pub map: Option<MapGridView>,
    /// Mission time at which the mission times out, seconds.
    pub deadline_s: f64,
    /// The scenario's goals (a starting point for the operator's plan), each as a
    /// scenario's `[[earth.goals]]`: `at`, `name`, `experiment`, `experiment_s`, `transmit_bytes`, `worksite_bytes`.
    #[schema(value_type = Vec<Object>)]
    pub goals: Vec<vap_config::scenario::Goal>,
    /// Records stored.
    pub records: u64,
}

/// Mission time, light time, the rover's state and pose estimate, the link and its next contact windows.
#[utoipa::path(get, path = "/api/v1/mission", tag = "mission", security(("bearer" = [])),
    responses((status = 200, body = MissionView), (status = 401, body = Problem, content_type = "application/problem+json")))]
async fn get_mission(_: Viewer, State(s): State<ApiState>) -> Json<MissionView> {
    let now = s.hub.now();
    // Kept by the hub as records are stored: no SQLite per request.
    let latest = s.hub.latest();
    let (rover, link) = (latest.rover.map(|(_, v)| v), latest.link.map(|(_, v)| v));
    let mission = s.hub.mission();
    let start = mission.rover_start;
    let map = s.hub.site_map().map(|m| {
        let (origin_x_m, origin_y_m) = m.dem.origin();
        MapGridView {
            origin_x_m,
            origin_y_m,
            spacing_m: m.dem.spacing(),
            width: m.dem.width() as u64,
            height: m.dem.height() as u64,
        }
    });
    Json(MissionView {
        now_s: now.as_secs_f64(),
        light_time_s: link.as_ref().map(|l| l.light_time_s),
        rover,
        link,
        contact: ContactView::at(&mission.link, now),
        rover_start: PoseView { x_m: start.x_m, y_m: start.y_m, yaw_deg: start.yaw_deg },
        map,
        deadline_s: mission.deadline.as_secs_f64(),
        goals: mission.earth.goals.clone(),
        records: latest.records,
    })
}

fn state_name(s: RoverState) -> &'static str {
    match s {
        RoverState::Idle => "idle",
        RoverState::Moving => "moving",
        RoverState::Waiting => "waiting",
        RoverState::Experimenting => "experimenting",
        RoverState::Transmitting => "transmitting",
        RoverState::Fault => "fault",
        RoverState::Modelling => "modelling",
    }
}

/// Every stored teleprogram and its status.
#[utoipa::path(get, path = "/api/v1/teleprograms", tag = "teleprograms", security(("bearer" = [])),
    responses((status = 200, body = [ProgramRow]), (status = 401, body = Problem, content_type = "application/problem+json")))]
async fn list_programs(_: Viewer, State(s): State<ApiState>) -> Result<Json<Vec<ProgramRow>>, Problem> {
    Ok(Json(s.hub.blocking(|st| st.programs()).await?))
}

/// Validates and stores a teleprogram (the teleprogram file's form, in JSON).
#[utoipa::path(post, path = "/api/v1/teleprograms", tag = "teleprograms", security(("bearer" = [])),
    request_body(content = Object, content_type = "application/json",
        description = "The teleprogram file's form: `id`, `tasks` (each with `type`), optional `network`"),
    responses(
        (status = 201, description = "Stored", body = ProgramRow),
        (status = 400, description = "Not JSON", body = Problem, content_type = "application/problem+json"),
        (status = 401, body = Problem, content_type = "application/problem+json"),
        (status = 403, body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "The id is taken", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "Body too large", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Not application/json", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Invalid: names the task index and the field", body = Problem, content_type = "application/problem+json")))]
async fn create_program(
    _: Operator,
    State(s): State<ApiState>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Result<(StatusCode, Json<ProgramRow>), Problem> {
    let body = json_body(&headers, body)?;
    let program = parse_program(&body)?;
    let now = s.hub.now();
    let row = s.hub.blocking(move |st| st.insert_program(&program, ProgramSource::Operator, now)).await?;
    tracing::info!(program = %row.id, "teleprogram stored through the API");
    Ok((StatusCode::CREATED, Json(row)))
}

/// The teleprogram file's form, read strictly and validated: a problem names
/// what is wrong (the JSON pointer of a bad member, the task index of an invalid task).
pub fn parse_program(body: &[u8]) -> Result<vap_protocol::Teleprogram, Problem> {
    let file: ProgramFile = parse_strict(body)?;
    let invalid = |e: vap_protocol::TeleprogramError| {
        let pointer = e.task_index.map(|i| format!("/tasks/{i}")).unwrap_or_default();
        Problem {
            task_index: e.task_index,
            task_id: e.task_id.clone(),
            ..Problem::new(StatusCode::UNPROCESSABLE_ENTITY, e.to_string()).at(pointer)
        }
    };
    let program = file.into_program().map_err(invalid)?;
    program.validate().map_err(invalid)?;
    Ok(program)
}

/// A JSON body read strictly (unknown members refused by the types): malformed
/// JSON is a 400, a member of the wrong type or unknown a 422, each naming the
/// JSON pointer of what is wrong.
pub fn parse_strict<T: serde::de::DeserializeOwned>(body: &[u8]) -> Result<T, Problem> {
    let mut de = serde_json::Deserializer::from_slice(body);
    let value: T = match serde_path_to_error::deserialize(&mut de) {
        Ok(v) => v,
        Err(e) => {
            let pointer = pointer_of(e.path());
            let inner = e.into_inner();
            let detail = format!("{}: {inner}", if pointer.is_empty() { "/" } else { pointer.as_str() });
            let problem = match inner.classify() {
                serde_json::error::Category::Data => Problem::new(StatusCode::UNPROCESSABLE_ENTITY, detail),
                _ => Problem::bad_request(format!("malformed JSON: {detail}")),
            };
            return Err(problem.at(pointer));
        }
    };
    de.end().map_err(|e| Problem::bad_request(format!("malformed JSON: {e}")))?;
    Ok(value)
}

/// The request body, which must be `application/json` (415 otherwise).
fn json_body(headers: &HeaderMap, body: Result<Bytes, BytesRejection>) -> Result<Bytes, Problem> {
    let body = body.map_err(|e| Problem::new(e.status(), e.body_text()))?;
    let json_type = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.split(';').next().is_some_and(|t| t.trim().eq_ignore_ascii_case("application/json")));
    if !json_type {
        return Err(Problem::new(StatusCode::UNSUPPORTED_MEDIA_TYPE, "the body must be application/json"));
    }
    Ok(body)
}

fn pointer_of(path: &serde_path_to_error::Path) -> String {
    use serde_path_to_error::Segment;
    let mut out = String::new();
    for seg in path.iter() {
        match seg {
            Segment::Seq { index } => out.push_str(&format!("/{index}")),
            Segment::Map { key } => out.push_str(&format!("/{}", key.replace('~', "~0").replace('/', "~1"))),
            Segment::Enum { .. } | Segment::Unknown => {}
        }
    }
    out
}

/// A stored teleprogram: its status (stored, uploaded, acknowledged, rejected with the reason, completed) with mission times.
#[utoipa::path(get, path = "/api/v1/teleprograms/{id}", tag = "teleprograms", security(("bearer" = [])),
    params(("id" = String, Path, description = "The program's id")),
    responses((status = 200, body = ProgramRow), (status = 401, body = Problem, content_type = "application/problem+json"),
        (status = 404, body = Problem, content_type = "application/problem+json")))]
async fn get_program(
    _: Viewer,
    State(s): State<ApiState>,
    Path(id): Path<String>,
) -> Result<Json<ProgramRow>, Problem> {
    let key = id.clone();
    let row = s.hub.blocking(move |st| st.program(&key)).await?;
    row.map(Json).ok_or_else(|| Problem::not_found(format!("no teleprogram {id:?} is stored")))
}

/// Signs (the run's operator key, the next sequence number) and uploads a stored teleprogram.
#[utoipa::path(post, path = "/api/v1/teleprograms/{id}/upload", tag = "teleprograms", security(("bearer" = [])),
    params(("id" = String, Path, description = "The program's id")),
    responses((status = 202, description = "Signed and sent up", body = ProgramRow),
        (status = 401, body = Problem, content_type = "application/problem+json"),
        (status = 403, body = Problem, content_type = "application/problem+json"),
        (status = 404, body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "Already uploaded", body = Problem, content_type = "application/problem+json")))]
async fn upload_program(
    _: Operator,
    State(s): State<ApiState>,
    Path(id): Path<String>,
) -> Result<(StatusCode, Json<ProgramRow>), Problem> {
    match s.hub.upload(&id).await {
        Ok(row) => Ok((StatusCode::ACCEPTED, Json(row))),
        Err(e @ UploadError::NotFound(_)) => Err(Problem::not_found(e.to_string())),
        Err(e @ UploadError::NotStored { .. }) => Err(Problem::new(StatusCode::CONFLICT, e.to_string())),
        Err(e @ UploadError::Failed(_)) => Err(Problem::internal(e)),
    }
}

/// Which records.
#[derive(Clone, Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct HistoryQuery {
    /// Only records after this number.
    #[param(minimum = 0)]
    pub after: Option<u64>,
    /// At most this many (default and most 10000).
    #[param(minimum = 1, maximum = 10000)]
    pub limit: Option<u32>,
    /// Only this kind (`telemetry`, `task_event`, `teleprogram_ack`, `link_stats`, ...).
    pub kind: Option<String>,
}

/// The records (telemetry, task events, acknowledgements, link statistics, products), oldest first, with mission times of sending and arrival.
#[utoipa::path(get, path = "/api/v1/events/history", tag = "events", security(("bearer" = [])), params(HistoryQuery),
    responses((status = 200, body = [Record]), (status = 400, body = Problem, content_type = "application/problem+json"),
        (status = 401, body = Problem, content_type = "application/problem+json")))]
async fn events_history(
    _: Viewer,
    State(s): State<ApiState>,
    q: Result<Query<HistoryQuery>, axum::extract::rejection::QueryRejection>,
) -> Result<Json<Vec<Record>>, Problem> {
    let Query(q) = q.map_err(|e| Problem::bad_request(e.body_text()))?;
    let limit = q.limit.unwrap_or(MAX_HISTORY);
    if !(1..=MAX_HISTORY).contains(&limit) {
        return Err(Problem::bad_request(format!("limit must be between 1 and {MAX_HISTORY} (got {limit})")));
    }
    let (after, kind) = (q.after.unwrap_or(0), q.kind);
    Ok(Json(s.hub.blocking(move |st| st.records(after, limit, kind.as_deref())).await?))
}

/// The live stream (Server-Sent Events) of every record as it arrives: event
/// name its kind, id its number, data the record (JSON). With `Last-Event-ID`
/// the records after it come first, from the store.
#[utoipa::path(get, path = "/api/v1/events", tag = "events", security(("bearer" = [])),
    params(("Last-Event-ID" = Option<u64>, Header, description = "Resume after this record")),
    responses((status = 200, description = "text/event-stream of records", content_type = "text/event-stream", body = Record),
        (status = 400, body = Problem, content_type = "application/problem+json"),
        (status = 401, body = Problem, content_type = "application/problem+json")))]
async fn events(
    _: Viewer,
    State(s): State<ApiState>,
    headers: HeaderMap,
) -> Result<Sse<impl Stream<Item = Result<Event, Infallible>>>, Problem> {
    let after = match headers.get("last-event-id") {
        None => None,
        Some(v) => Some(
            v.to_str()
                .ok()
                .and_then(|v| v.trim().parse::<u64>().ok())
                .ok_or_else(|| Problem::bad_request("Last-Event-ID must be a record number"))?,
        ),
    };
    // Subscribe first, then read the store: nothing falls between the two.
    let live = s.hub.subscribe();
    let history: Vec<Arc<Stored>> = match after {
        Some(n) => {
            s.hub
                .blocking(move |st| {
                    st.records(n, MAX_HISTORY, None).map(|h| h.into_iter().map(|r| Arc::new(Stored::new(r))).collect())
                })
                .await?
        }
        None => Vec::new(),
    };
    let seen = history.last().map(|r| r.record.n).or(after).unwrap_or(0);
    // A viewer too slow for the live backlog loses its stream (and resumes with Last-Event-ID).
    let live =
        tokio_stream::wrappers::BroadcastStream::new(live).map_while(Result::ok).filter(move |r| r.record.n > seen);
    let stream = tokio_stream::iter(history).chain(live).map(|r| Ok(sse_event(&r)));
    Ok(Sse::new(stream).keep_alive(KeepAlive::default()))
}

/// A record's event: serialised once (by the hub) for every viewer.
fn sse_event(r: &Stored) -> Event {
    Event::default().id(r.record.n.to_string()).event(&r.record.kind).data(&r.json)
}

/// Every product that came down (orbiter images, the rover's data), without its bytes.
#[utoipa::path(get, path = "/api/v1/products", tag = "products", security(("bearer" = [])),
    responses((status = 200, body = [ProductInfo]), (status = 401, body = Problem, content_type = "application/problem+json")))]
async fn list_products(_: Viewer, State(s): State<ApiState>) -> Result<Json<Vec<ProductInfo>>, Problem> {
    Ok(Json(s.hub.blocking(|st| st.products()).await?))
}

/// A product's bytes (an image's grey pixels, row-major; the rover's data as sent).
#[utoipa::path(get, path = "/api/v1/products/{id}", tag = "products", security(("bearer" = [])),
    params(("id" = String, Path, description = "The product's id (percent-encode a `/` as %2F)")),
    responses((status = 200, content_type = "application/octet-stream", body = Vec<u8>),
        (status = 401, body = Problem, content_type = "application/problem+json"),
        (status = 404, body = Problem, content_type = "application/problem+json")))]
async fn get_product(_: Viewer, State(s): State<ApiState>, Path(id): Path<String>) -> Result<Response, Problem> {
    let key = id.clone();
    let Some((_kind, bytes)) = s.hub.blocking(move |st| st.product(&key)).await? else {
        return Err(Problem::not_found(format!("no product {id:?} came down")));
    };
    Ok(([(header::CONTENT_TYPE, HeaderValue::from_static("application/octet-stream"))], bytes).into_response())
}

/// The site map's files (DEM GeoTIFF, hillshade and layer PNGs, landmarks JSON, routes GeoJSON when present); empty before the map is built.
#[utoipa::path(get, path = "/api/v1/map", tag = "map", security(("bearer" = [])),
    responses((status = 200, body = [MapFile]), (status = 401, body = Problem, content_type = "application/problem+json")))]
async fn list_map_files(_: Viewer, State(s): State<ApiState>) -> Result<Json<Vec<MapFile>>, Problem> {
    Ok(Json(s.hub.blocking(|st| st.map_files()).await?))
}

/// One file of the site map, from the run folder.
#[utoipa::path(get, path = "/api/v1/map/{name}", tag = "map", security(("bearer" = [])),
    params(("name" = String, Path, description = "A name from the list (percent-encode a `/` as %2F: `layers%2Fslope.png`)")),
    responses((status = 200, description = "The file, with its media type", content_type = "application/octet-stream", body = Vec<u8>),
        (status = 400, description = "Not a name inside the run folder", body = Problem, content_type = "application/problem+json"),
        (status = 401, body = Problem, content_type = "application/problem+json"),
        (status = 404, body = Problem, content_type = "application/problem+json")))]
async fn get_map_file(_: Viewer, State(s): State<ApiState>, Path(name): Path<String>) -> Result<Response, Problem> {
    let path = map_path(s.hub.run_dir(), &name)?;
    let listed = s.hub.blocking(|st| st.map_files()).await?.into_iter().find(|f| f.name == name);
    let Some(file) = listed else {
        return Err(Problem::not_found(format!("{name:?} is not a file of the site map")));
    };
    let bytes = tokio::fs::read(&path).await.map_err(|e| Problem::internal(format!("reading {name}: {e}")))?;
    let content_type =
        HeaderValue::from_str(&file.content_type).unwrap_or(HeaderValue::from_static("application/octet-stream"));
    Ok(([(header::CONTENT_TYPE, content_type)], bytes).into_response())
}

/// The path of a map file: a relative name of plain components, resolving
/// (links followed) inside the run folder; anything else is a 400 naming it.
pub fn map_path(run_dir: &std::path::Path, name: &str) -> Result<std::path::PathBuf, Problem> {
    use std::path::Component;
    let escapes = || Problem::bad_request(format!("{name:?} is not a file name inside the run folder"));
    let rel = std::path::Path::new(name);
    if name.is_empty() || name.contains('\\') || !rel.components().all(|c| matches!(c, Component::Normal(_))) {
        return Err(escapes());
    }
    let path = run_dir.join(rel);
    // Links are resolved: a link out of the run folder escapes too.
    if let (Ok(real), Ok(root)) = (std::fs::canonicalize(&path), std::fs::canonicalize(run_dir))
        && !real.starts_with(&root)
    {
        return Err(escapes());
    }
    Ok(path)
}

#[cfg(test)]
mod tests;
