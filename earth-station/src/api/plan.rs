//! The planning call: goals in, a teleprogram along the route network out
//! (`POST /api/v1/plan`), planned on the site map by the same code as the
//! automatic plan ([`crate::planning`]), on a blocking thread. It stores
//! nothing: the operator checks the program and stores it
//! (`POST /api/v1/teleprograms`), then uploads it.

use axum::Json;
use axum::body::Bytes;
use axum::extract::State;
use axum::extract::rejection::BytesRejection;
use axum::http::{HeaderMap, StatusCode};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;
use vap_config::scenario::{EarthSection, Goal};
use vap_protocol::Message;
use vap_protocol::teleprogram::ProgramFile;

use super::auth::Operator;
use super::problem::Problem;
use super::{ApiState, json_body, parse_strict};
use crate::planning::{self, PlanError};

/// What to plan: the goals, in order.
#[derive(Clone, Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PlanRequest {
    /// The program's id (default: the scenario's `earth.program_id`).
    pub id: Option<String>,
    /// Where the rover should go, in order, each as a scenario's `[[earth.goals]]`:
    /// `at` (`[x, y]`, metres, site frame), and optional `name`, `experiment`,
    /// `experiment_s`, `transmit_bytes`, `worksite_bytes`.
    #[schema(value_type = Vec<Object>)]
    pub goals: Vec<Goal>,
    /// Where the first route starts, `[x, y]` metres (default: the rover's latest
    /// pose estimate, or its start before any telemetry).
    pub from: Option<[f64; 2]>,
}

/// A planned program, not stored.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct PlanView {
    /// The program in the teleprogram file's form (`POST` it to `/api/v1/teleprograms` to store it).
    #[schema(value_type = Object)]
    pub program: ProgramFile,
    /// Where its first route starts, `[x, y]` metres.
    pub from: [f64; 2],
    /// Its route network, leg by leg (GeoJSON `FeatureCollection`, site frame, metres).
    #[schema(value_type = Object)]
    pub routes: serde_json::Value,
    /// The upload's size on the link, bytes.
    pub upload_bytes: u64,
    /// Its route network's size on the link, bytes.
    pub network_bytes: u64,
    /// When it would reach the rover if uploaded now, alone on the uplink, mission seconds.
    pub arrives_s: f64,
}

/// Plans a teleprogram along the route network to the goals on the site map (stores nothing).
#[utoipa::path(post, path = "/api/v1/plan", tag = "teleprograms", security(("bearer" = [])),
    request_body(content = PlanRequest, content_type = "application/json"),
    responses(
        (status = 200, description = "Planned (not stored)", body = PlanView),
        (status = 400, description = "Not JSON", body = Problem, content_type = "application/problem+json"),
        (status = 401, body = Problem, content_type = "application/problem+json"),
        (status = 403, body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "The site map is not built yet", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "Body too large", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Not application/json", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "No route to a goal (`pointer` names it), an invalid program, or one the uplink cannot deliver before the deadline", body = Problem, content_type = "application/problem+json")))]
pub(super) async fn plan(
    _: Operator,
    State(s): State<ApiState>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Result<Json<PlanView>, Problem> {
    let body = json_body(&headers, body)?;
    let req: PlanRequest = parse_strict(&body)?;
    let unprocessable = |d: String| Problem::new(StatusCode::UNPROCESSABLE_ENTITY, d);
    if req.goals.is_empty() {
        return Err(unprocessable("goals: at least one goal is needed".into()).at("/goals"));
    }
    for (i, g) in req.goals.iter().enumerate() {
        let numbers = [g.at[0], g.at[1], g.experiment_s].into_iter().all(f64::is_finite) && g.experiment_s >= 0.0;
        if !numbers {
            return Err(unprocessable(format!("goals/{i}: `at` and `experiment_s` must be finite, experiment_s >= 0"))
                .at(format!("/goals/{i}")));
        }
    }
    let Some(map) = s.hub.site_map() else {
        return Err(Problem::new(
            StatusCode::CONFLICT,
            "the site map is not built yet (the orbiter's pair has not come down whole): nothing to plan on",
        ));
    };
    let mission = s.hub.mission().clone();
    let from = match req.from {
        Some(at) if at.iter().all(|v| v.is_finite()) => at,
        Some(_) => return Err(unprocessable("from: must be finite".into()).at("/from")),
        None => {
            let latest = s.hub.blocking(|st| st.latest("telemetry")).await?;
            match latest.map(|r| serde_json::from_value::<Message>(r.body)) {
                Some(Ok(Message::Telemetry { world_from_rover: p, .. })) => [p.x_m, p.y_m],
                _ => [mission.rover_start.x_m, mission.rover_start.y_m],
            }
        }
    };
    let earth = EarthSection {
        program_id: req.id.clone().unwrap_or_else(|| mission.earth.program_id.clone()),
        goals: req.goals,
        ..mission.earth.clone()
    };
    let now = s.hub.now();
    let planned = tokio::task::spawn_blocking(move || {
        let planned = planning::plan_program(&map.dem, &map.layers, from, &earth, &earth.routes)?;
        let uplink = planning::check_uplink(&planned.program, &mission.link, now, mission.deadline)?;
        Ok::<_, PlanError>((planned, uplink))
    })
    .await
    .map_err(Problem::internal)?;
    let (planned, uplink) = planned.map_err(|e| match &e {
        PlanError::Goal { index, .. } => unprocessable(e.to_string()).at(format!("/goals/{index}")),
        PlanError::Encode(_) | PlanError::Link(_) => Problem::internal(e),
        _ => unprocessable(e.to_string()),
    })?;
    let routes =
        serde_json::to_value(vap_mapping::routes::legs_to_geojson(&planned.legs)).map_err(Problem::internal)?;
    tracing::info!(program = %planned.program.id, tasks = planned.program.tasks.len(), "teleprogram planned through the API");
    Ok(Json(PlanView {
        program: ProgramFile::from(&planned.program),
        from,
        routes,
        upload_bytes: uplink.upload_bytes as u64,
        network_bytes: uplink.network_bytes as u64,
        arrives_s: uplink.arrives_at.as_secs_f64(),
    }))
}
