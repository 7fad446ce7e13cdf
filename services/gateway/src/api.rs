//! The REST API: routes, shared state, and the job endpoints. Every error is a JSON body (see
//! [`crate::error`]); request bodies are limited to [`MAX_BODY_BYTES`]; mutating requests need
//! the write token when one is configured, and reads the read token when one is, each request's
//! client address counting its wrong tokens ([`crate::auth`]). The routes, their bodies and
//! errors are described by the OpenAPI document at `/openapi.json` ([`crate::docs`]).

use crate::auth::{self, Auth};
use crate::error::{self, ApiError, ErrorBody, bad_path, require_json};
use crate::fleet::Fleet;
use crate::runner::Runner;
use crate::store::{Job, JobState, JobStore};
use crate::{cells, docs, events, export};
use axum::body::Bytes;
use axum::extract::rejection::{BytesRejection, PathRejection};
use axum::extract::{DefaultBodyLimit, Path, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router, middleware};
use serde::Serialize;
use serde_json::Value;
use std::sync::Arc;
use std::time::Duration;
use utoipa::ToSchema;

/// Largest request body accepted, bytes.
pub const MAX_BODY_BYTES: usize = 64 * 1024;
/// Services a cell needs alive to take a job.
pub const CELL_SERVICES: &[&str] = &["arm-driver", "camera", "detector", "kinematics"];
/// How long a cancel request waits for the job to end before answering 202.
const CANCEL_WAIT: Duration = Duration::from_secs(20);

#[derive(Clone)]
pub struct AppState {
    pub store: Arc<JobStore>,
    pub runner: Runner,
    pub fleet: Fleet,
}

pub fn router(state: AppState, auth: Auth) -> Router {
    Router::new()
        .route("/v1/jobs", get(list_jobs).post(create_job))
        .route("/v1/jobs/{id}", get(get_job))
        .route("/v1/jobs/{id}/cancel", post(cancel_job))
        .route("/v1/jobs/{id}/events", get(events::job_events))
        .route("/v1/jobs/{id}/result.csv", get(result_csv))
        .route("/v1/jobs/{id}/result.ply", get(result_ply))
        .route("/v1/jobs/{id}/recording.mcap", get(recording_mcap))
        .route("/v1/cells", get(cells::list_cells))
        .route("/v1/cells/{id}/estop", post(cells::estop_cell))
        .route("/v1/estop", post(cells::estop_fleet))
        .route("/metrics", get(cells::metrics))
        .route("/openapi.json", get(docs::openapi_json))
        .route("/docs", get(docs::docs_page))
        .merge(crate::dashboard::routes())
        .fallback(error::not_found)
        .method_not_allowed_fallback(error::method_not_allowed)
        .layer(middleware::from_fn_with_state(auth, auth::require_token))
        .layer(DefaultBodyLimit::max(MAX_BODY_BYTES))
        .with_state(state)
}

/// The trace modes a job may ask for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum TraceMode {
    /// An acute (sharp) edge, found in the colour image.
    Acute,
    /// An obtuse edge, where a flat face starts to curve, found in depth.
    Obtuse,
}

impl TraceMode {
    pub const ALL: [TraceMode; 2] = [Self::Acute, Self::Obtuse];

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Acute => "acute",
            Self::Obtuse => "obtuse",
        }
    }
}

/// A job request: `POST /v1/jobs`. Either one cell and no region (the cell traces the edge it
/// sees), or a region and the cells to split it among: `cell` (one; "any" for every ready
/// cell) or `cells` (a list).
#[derive(Debug, PartialEq, ToSchema)]
#[schema(example = json!({"cell": "cell-1", "mode": "acute"}))]
pub struct JobRequest {
    /// The cell to trace on: 1-64 characters from a-z, A-Z, 0-9, '-' and '_'. With a region,
    /// "any" splits the edge among every ready cell.
    #[schema(pattern = "^[A-Za-z0-9_-]{1,64}$", min_length = 1, max_length = 64)]
    pub cell: Option<String>,
    /// With a region instead of `cell`: the cells to split the edge among.
    #[schema(min_items = 1, max_items = 64)]
    pub cells: Option<Vec<String>>,
    /// The edge's approximate start and end, world frame: the job is split among the cells by
    /// reach and its parts stitched into one edge.
    pub region: Option<Region>,
    /// The trace mode; "acute" when left out.
    #[schema(required = false)]
    pub mode: TraceMode,
}

/// The part of the workpiece a fleet job traces: the edge's approximate start and end points,
/// world frame, metres.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
#[schema(example = json!({"start": [0.0, -1.5, 0.1], "end": [0.0, 1.5, 0.1]}))]
pub struct Region {
    #[schema(min_items = 3, max_items = 3)]
    pub start: Vec<f64>,
    #[schema(min_items = 3, max_items = 3)]
    pub end: Vec<f64>,
}

/// Where a region job runs.
#[derive(Debug, Clone, PartialEq)]
pub enum Cells {
    /// Every cell ready now.
    Any,
    /// These cells.
    Listed(Vec<String>),
}

impl JobRequest {
    /// For a region job: the region and where it runs.
    pub fn fleet(&self) -> Option<(&Region, Cells)> {
        let region = self.region.as_ref()?;
        let cells = match (&self.cell, &self.cells) {
            (Some(any), None) if any == ANY_CELL => Cells::Any,
            (Some(cell), None) => Cells::Listed(vec![cell.clone()]),
            (_, Some(list)) => Cells::Listed(list.clone()),
            (None, None) => Cells::Any,
        };
        Some((region, cells))
    }
}

/// In `cell` with a region: every ready cell.
pub const ANY_CELL: &str = "any";

/// A region's corner: three finite numbers.
fn parse_point(value: &Value, what: &str) -> Result<Vec<f64>, String> {
    let numbers: Option<Vec<f64>> = value
        .as_array()
        .filter(|a| a.len() == 3)
        .and_then(|a| a.iter().map(Value::as_f64).collect());
    match numbers {
        Some(p) if p.iter().all(|x| x.is_finite()) => Ok(p),
        _ => Err(format!(
            "region.{what} must be [x, y, z]: three finite numbers, metres"
        )),
    }
}

fn parse_region(value: &Value) -> Result<Region, String> {
    let object = value
        .as_object()
        .ok_or("region must be an object {\"start\": [x, y, z], \"end\": [x, y, z]}")?;
    if let Some(unknown) = object
        .keys()
        .find(|k| !["start", "end"].contains(&k.as_str()))
    {
        return Err(format!(
            "unknown field region.{unknown}; a region has \"start\" and \"end\""
        ));
    }
    let corner = |what: &str| -> Result<Vec<f64>, String> {
        parse_point(
            object
                .get(what)
                .ok_or_else(|| format!("region.{what} is required"))?,
            what,
        )
    };
    Ok(Region {
        start: corner("start")?,
        end: corner("end")?,
    })
}

/// All jobs, newest first.
#[derive(Serialize, ToSchema)]
pub struct JobList {
    pub jobs: Vec<Job>,
}

/// Checks a job request body, naming the first field at fault.
pub fn parse_job_request(body: &[u8]) -> Result<JobRequest, ApiError> {
    let bad = |field, message: String| ApiError::field(StatusCode::BAD_REQUEST, field, message);
    let value: Value = serde_json::from_slice(body).map_err(|e| {
        ApiError::new(
            StatusCode::BAD_REQUEST,
            format!("body is not valid JSON: {e}"),
        )
    })?;
    let object = value
        .as_object()
        .ok_or_else(|| ApiError::new(StatusCode::BAD_REQUEST, "body must be a JSON object"))?;
    if let Some(unknown) = object
        .keys()
        .find(|k| !["cell", "cells", "region", "mode"].contains(&k.as_str()))
    {
        return Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            format!(
                "unknown field {unknown:?}; a job has \"cell\" or \"cells\", \"region\" and \"mode\""
            ),
        ));
    }
    let region = object
        .get("region")
        .map(parse_region)
        .transpose()
        .map_err(|e| bad("region", e))?;
    let cell = match object.get("cell") {
        Some(Value::String(cell)) => Some(cell.clone()),
        Some(_) => return Err(bad("cell", "cell must be a string".into())),
        None => None,
    };
    let cells = match object.get("cells") {
        None => None,
        Some(Value::Array(list)) if !list.is_empty() && list.len() <= 64 => Some(
            list.iter()
                .map(|c| match c {
                    Value::String(c) => edgetrace_bus::keys::validate_name("cell", c)
                        .map(|()| c.clone())
                        .map_err(|e| bad("cells", e.to_string())),
                    _ => Err(bad("cells", "cells must be a list of cell names".into())),
                })
                .collect::<Result<Vec<String>, ApiError>>()?,
        ),
        Some(_) => {
            return Err(bad(
                "cells",
                "cells must be a list of 1 to 64 cell names".into(),
            ));
        }
    };
    match (&cell, &cells, &region) {
        (Some(_), Some(_), _) => {
            return Err(bad("cells", "give either cell or cells, not both".into()));
        }
        (_, Some(_), None) => {
            return Err(bad(
                "region",
                "a job over cells needs a region: {\"start\": [x, y, z], \"end\": [x, y, z]}"
                    .into(),
            ));
        }
        (None, None, None) => return Err(bad("cell", "cell is required".into())),
        _ => {}
    }
    if let Some(cell) = &cell {
        edgetrace_bus::keys::validate_name("cell", cell).map_err(|e| bad("cell", e.to_string()))?;
    }
    let mode = match object.get("mode") {
        None => TraceMode::Acute,
        Some(Value::String(mode)) => TraceMode::ALL
            .into_iter()
            .find(|m| m.as_str() == mode)
            .ok_or_else(|| {
                let supported: Vec<&str> = TraceMode::ALL.iter().map(|m| m.as_str()).collect();
                ApiError::field(
                    StatusCode::UNPROCESSABLE_ENTITY,
                    "mode",
                    format!(
                        "mode {mode:?} is not supported; supported: {}",
                        supported.join(", ")
                    ),
                )
            })?,
        Some(_) => return Err(bad("mode", "mode must be a string".into())),
    };
    Ok(JobRequest {
        cell,
        cells,
        region,
        mode,
    })
}

/// The id in a path (a job or cell), or a JSON error naming it.
pub fn path_id(path: Result<Path<String>, PathRejection>) -> Result<String, ApiError> {
    path.map(|Path(id)| id).map_err(|e| bad_path("id", e))
}

/// A cell's name in a path, or a 400 naming `id` when it is not a valid cell name.
pub fn cell_path_id(
    path: Result<Path<String>, PathRejection>,
) -> Result<edgetrace_bus::CellId, ApiError> {
    path_id(path)?
        .parse()
        .map_err(|e: edgetrace_bus::keys::InvalidName| {
            ApiError::field(StatusCode::BAD_REQUEST, "id", e.to_string())
        })
}

/// The stored job, or a 404 naming the id.
pub fn find_job(state: &AppState, id: &str) -> Result<Job, ApiError> {
    state
        .store
        .get(id)
        .map_err(ApiError::internal)?
        .ok_or_else(|| ApiError::field(StatusCode::NOT_FOUND, "id", format!("no job {id:?}")))
}

/// Submit a trace job to a cell, or a region to split among cells. The job is queued; it runs
/// when the cell is free (a fleet job: each part when its cell is free).
#[utoipa::path(
    post, path = "/v1/jobs", tag = "jobs",
    request_body = JobRequest,
    security(("bearer" = [])),
    responses(
        (status = 201, description = "The job, queued", body = Job),
        (status = 400, description = "The body is not a valid job request", body = ErrorBody),
        (status = 401, description = "Missing or wrong bearer token", body = ErrorBody),
        (status = 404, description = "No such cell on the bus", body = ErrorBody),
        (status = 409, description = "The cell is missing services, or does not say where it stands", body = ErrorBody),
        (status = 413, description = "The body is too large", body = ErrorBody),
        (status = 415, description = "The body is not declared as JSON", body = ErrorBody),
        (status = 422, description = "An unsupported mode, or a region the cells cannot reach", body = ErrorBody),
    )
)]
pub async fn create_job(
    State(state): State<AppState>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Result<Response, ApiError> {
    let body = body?;
    require_json(&headers)?;
    let request = parse_job_request(&body)?;
    if let Some((region, cells)) = request.fleet() {
        let job = crate::fleet_plan::create(&state, region, &cells, request.mode.as_str()).await?;
        state.runner.wake();
        return Ok((StatusCode::CREATED, Json(job)).into_response());
    }
    let cell = request.cell.clone().unwrap_or_default();
    let cells = state.runner.cells().await.map_err(ApiError::internal)?;
    ready_services(&cells, &cell)?;
    let job = state
        .store
        .create(&cell, request.mode.as_str())
        .map_err(ApiError::internal)?;
    state.runner.wake();
    Ok((StatusCode::CREATED, Json(job)).into_response())
}

/// Checks `cell` is on the bus with every service a job needs: 404 or 409 naming it if not.
pub fn ready_services(cells: &[(String, Vec<String>)], cell: &str) -> Result<(), ApiError> {
    let Some((_, services)) = cells.iter().find(|(c, _)| *c == cell) else {
        let known: Vec<&str> = cells.iter().map(|(c, _)| c.as_str()).collect();
        return Err(ApiError::field(
            StatusCode::NOT_FOUND,
            "cell",
            format!(
                "unknown cell {cell:?}; cells on the bus: [{}]",
                known.join(", ")
            ),
        ));
    };
    let missing: Vec<&str> = CELL_SERVICES
        .iter()
        .copied()
        .filter(|s| !services.iter().any(|have| have == s))
        .collect();
    if !missing.is_empty() {
        return Err(ApiError::field(
            StatusCode::CONFLICT,
            "cell",
            format!("cell {cell:?} is missing services: {}", missing.join(", ")),
        ));
    }
    Ok(())
}

/// One job: state, progress, and the result once it ended.
#[utoipa::path(
    get, path = "/v1/jobs/{id}", tag = "jobs",
    params(("id" = String, Path, description = "The job id")),
    responses(
        (status = 200, description = "The job", body = Job),
        (status = 404, description = "No such job", body = ErrorBody),
    )
)]
pub async fn get_job(
    State(state): State<AppState>,
    path: Result<Path<String>, PathRejection>,
) -> Result<Json<Job>, ApiError> {
    let id = path_id(path)?;
    Ok(Json(find_job(&state, &id)?))
}

/// All jobs, newest first.
#[utoipa::path(
    get, path = "/v1/jobs", tag = "jobs",
    responses((status = 200, description = "All jobs", body = JobList))
)]
pub async fn list_jobs(State(state): State<AppState>) -> Result<Json<JobList>, ApiError> {
    let jobs = state.store.list().map_err(ApiError::internal)?;
    Ok(Json(JobList { jobs }))
}

/// Waits up to [`CANCEL_WAIT`] for job `id` to end; false if it did not in time.
async fn wait_for_end(
    events: &mut tokio::sync::broadcast::Receiver<crate::store::JobEvent>,
    id: &str,
) -> bool {
    tokio::time::timeout(CANCEL_WAIT, async {
        while let Ok(event) = events.recv().await {
            if let crate::store::JobEvent::State { job_id, state, .. } = event
                && job_id == id
                && state.is_terminal()
            {
                return;
            }
        }
    })
    .await
    .is_ok()
}

/// Cancel a job. A queued job is cancelled at once; a running one is stopped through its cell
/// (the arm stops) and ends `cancelled` with what it traced so far. A fleet job cancels every
/// part, on every cell.
#[utoipa::path(
    post, path = "/v1/jobs/{id}/cancel", tag = "jobs",
    params(("id" = String, Path, description = "The job id")),
    security(("bearer" = [])),
    responses(
        (status = 200, description = "The job, cancelled", body = Job),
        (status = 202, description = "The cancel was sent; the job has not ended yet", body = Job),
        (status = 401, description = "Missing or wrong bearer token", body = ErrorBody),
        (status = 404, description = "No such job", body = ErrorBody),
        (status = 409, description = "The job already ended", body = ErrorBody),
    )
)]
pub async fn cancel_job(
    State(state): State<AppState>,
    path: Result<Path<String>, PathRejection>,
) -> Result<Response, ApiError> {
    let id = path_id(path)?;
    let mut events = state.store.subscribe();
    let job = find_job(&state, &id)?;
    let reason = "cancelled by request";
    match job.state {
        s if s.is_terminal() => {
            return Err(ApiError::field(
                StatusCode::CONFLICT,
                "id",
                format!("job {id} already ended ({})", s.as_str()),
            ));
        }
        // A fleet job, even one still marked queued while its parts already run: every part is
        // cancelled; the fleet job ends when they have.
        _ if job.kind == "fleet" => {
            state
                .runner
                .cancel_fleet(&job, reason)
                .map_err(ApiError::internal)?;
            wait_for_end(&mut events, &id).await;
        }
        JobState::Queued
            if state
                .store
                .transition(&id, JobState::Queued, JobState::Cancelled, Some(reason))
                .map_err(ApiError::internal)? => {}
        // Running (or started just now): the runner stops it through the cell.
        _ => {
            if state.runner.cancel(&id, reason) && !wait_for_end(&mut events, &id).await {
                return Ok((StatusCode::ACCEPTED, Json(find_job(&state, &id)?)).into_response());
            }
        }
    }
    let job = find_job(&state, &id)?;
    if !job.state.is_terminal() {
        return Ok((StatusCode::ACCEPTED, Json(job)).into_response());
    }
    if job.state != JobState::Cancelled {
        return Err(ApiError::field(
            StatusCode::CONFLICT,
            "id",
            format!("job {id} already ended ({})", job.state.as_str()),
        ));
    }
    Ok(Json(job).into_response())
}

/// A job's traced points as a download: `content_type`, rendered by `render`; a 409 while the
/// job has no result.
fn download(
    state: &AppState,
    path: Result<Path<String>, PathRejection>,
    content_type: &'static str,
    render: fn(&[[f64; 3]]) -> String,
) -> Result<Response, ApiError> {
    let id = path_id(path)?;
    let job = find_job(state, &id)?;
    let points = export::traced_points(job.result.as_ref()).map_err(|e| {
        ApiError::field(
            StatusCode::CONFLICT,
            "id",
            format!("job {id} ({}): {e}", job.state.as_str()),
        )
    })?;
    Ok(([(header::CONTENT_TYPE, content_type)], render(&points)).into_response())
}

/// The traced points of a job as CSV: `x_m,y_m,z_m`, world frame, in trace order.
#[utoipa::path(
    get, path = "/v1/jobs/{id}/result.csv", tag = "results",
    params(("id" = String, Path, description = "The job id")),
    responses(
        (status = 200, description = "The traced points", content_type = "text/csv", body = String),
        (status = 404, description = "No such job", body = ErrorBody),
        (status = 409, description = "The job has no result yet", body = ErrorBody),
    )
)]
pub async fn result_csv(
    State(state): State<AppState>,
    path: Result<Path<String>, PathRejection>,
) -> Result<Response, ApiError> {
    download(&state, path, "text/csv; charset=utf-8", export::to_csv)
}

/// The traced points of a job as an ASCII PLY point cloud, world frame.
#[utoipa::path(
    get, path = "/v1/jobs/{id}/result.ply", tag = "results",
    params(("id" = String, Path, description = "The job id")),
    responses(
        (status = 200, description = "The traced points", content_type = "application/x-ply", body = String),
        (status = 404, description = "No such job", body = ErrorBody),
        (status = 409, description = "The job has no result yet", body = ErrorBody),
    )
)]
pub async fn result_ply(
    State(state): State<AppState>,
    path: Result<Path<String>, PathRejection>,
) -> Result<Response, ApiError> {
    download(&state, path, "application/x-ply", export::to_ply)
}

/// The job's recording: the cell's traffic while it ran, as MCAP (open it in Foxglove, or
/// replay it with `edgetrace replay`). 409 while the job is queued or running (the file is
/// completed when the job ends); 404 when there is none (recording off, or a fleet job: each
/// part has its own).
#[utoipa::path(
    get, path = "/v1/jobs/{id}/recording.mcap", tag = "results",
    params(("id" = String, Path, description = "The job id")),
    responses(
        (status = 200, description = "The MCAP recording", content_type = "application/octet-stream", body = Vec<u8>),
        (status = 404, description = "No such job, or it has no recording", body = ErrorBody),
        (status = 409, description = "The job has not ended: its recording is not complete", body = ErrorBody),
    )
)]
pub async fn recording_mcap(
    State(state): State<AppState>,
    path: Result<Path<String>, PathRejection>,
) -> Result<Response, ApiError> {
    let id = path_id(path)?;
    let job = find_job(&state, &id)?;
    let none = |why: &str| {
        ApiError::field(
            StatusCode::NOT_FOUND,
            "id",
            format!("job {id} has no recording: {why}"),
        )
    };
    let Some(settings) = state.runner.recording() else {
        return Err(none(
            "this gateway does not record jobs ([recording] enabled = false)",
        ));
    };
    if !job.state.is_terminal() {
        return Err(ApiError::field(
            StatusCode::CONFLICT,
            "id",
            format!(
                "job {id} is {}: its recording is complete once it ends",
                job.state.as_str()
            ),
        ));
    }
    let file = settings.path_of(&id);
    let bytes = match tokio::fs::read(&file).await {
        Ok(bytes) => bytes,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(none(
                "none was written (a fleet job's parts each have their own)",
            ));
        }
        Err(e) => return Err(ApiError::internal(format!("{}: {e}", file.display()))),
    };
    Ok((
        [
            (header::CONTENT_TYPE, "application/octet-stream".to_string()),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"{id}.mcap\""),
            ),
        ],
        bytes,
    )
        .into_response())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn error_of(body: &str) -> (StatusCode, Option<&'static str>, String) {
        let e = parse_job_request(body.as_bytes()).unwrap_err();
        (e.status(), e.field_name(), e.message().to_string())
    }

    #[test]
    fn accepts_a_good_request_and_defaults_the_mode() {
        assert_eq!(
            parse_job_request(br#"{"cell": "cell-1"}"#).unwrap(),
            JobRequest {
                cell: Some("cell-1".into()),
                cells: None,
                region: None,
                mode: TraceMode::Acute
            }
        );
        assert_eq!(
            parse_job_request(br#"{"cell": "c", "mode": "obtuse"}"#)
                .unwrap()
                .mode,
            TraceMode::Obtuse
        );
    }

    #[test]
    fn a_region_job_names_its_cells_a_list_or_any() {
        let region = r#""region": {"start": [0, -1.5, 0.1], "end": [0, 1.5, 0.1]}"#;
        let parse = |body: String| parse_job_request(body.as_bytes()).unwrap();
        let any = parse(format!(r#"{{"cell": "any", {region}}}"#));
        let (r, cells) = any.fleet().unwrap();
        assert_eq!(cells, Cells::Any);
        assert_eq!((r.start.clone(), r.end[1]), (vec![0.0, -1.5, 0.1], 1.5));
        let listed = parse(format!(r#"{{"cells": ["a", "b"], {region}}}"#));
        assert_eq!(
            listed.fleet().unwrap().1,
            Cells::Listed(vec!["a".into(), "b".into()])
        );
        let one = parse(format!(r#"{{"cell": "a", {region}}}"#));
        assert_eq!(one.fleet().unwrap().1, Cells::Listed(vec!["a".into()]));
        assert_eq!(
            parse(format!(r#"{{{region}}}"#)).fleet().unwrap().1,
            Cells::Any
        );
        // Without a region, a cell job as before, even on a cell called "any".
        assert!(parse(r#"{"cell": "any"}"#.into()).fleet().is_none());
    }

    #[test]
    fn bad_region_requests_name_the_field() {
        let region = r#""region": {"start": [0, 0, 0], "end": [1, 0, 0]}"#;
        assert_eq!(error_of(r#"{"cells": ["a"]}"#).1, Some("region"));
        assert_eq!(
            error_of(&format!(r#"{{"cell": "a", "cells": ["b"], {region}}}"#)).1,
            Some("cells")
        );
        assert_eq!(
            error_of(&format!(r#"{{"cells": [], {region}}}"#)).1,
            Some("cells")
        );
        assert_eq!(
            error_of(&format!(r#"{{"cells": ["a/b"], {region}}}"#)).1,
            Some("cells")
        );
        assert_eq!(
            error_of(&format!(r#"{{"cells": "a", {region}}}"#)).1,
            Some("cells")
        );
        for bad in [
            r#"{"cell": "a", "region": [0, 0, 0]}"#,
            r#"{"cell": "a", "region": {"start": [0, 0], "end": [1, 0, 0]}}"#,
            r#"{"cell": "a", "region": {"start": [0, 0, "x"], "end": [1, 0, 0]}}"#,
            r#"{"cell": "a", "region": {"start": [0, 0, 0]}}"#,
            r#"{"cell": "a", "region": {"start": [0, 0, 0], "end": [1, 0, 0], "via": 1}}"#,
        ] {
            let (status, field, message) = error_of(bad);
            assert_eq!(
                (status, field),
                (StatusCode::BAD_REQUEST, Some("region")),
                "{bad}"
            );
            assert!(message.contains("region"), "{message}");
        }
    }

    #[test]
    fn bad_requests_name_the_field() {
        assert_eq!(error_of(r#"{"mode": "acute"}"#).1, Some("cell"));
        assert_eq!(error_of(r#"{"cell": 3}"#).1, Some("cell"));
        assert_eq!(error_of(r#"{"cell": "a/b"}"#).1, Some("cell"));
        let (status, field, _) = error_of(r#"{"cell": "c", "mode": "sideways"}"#);
        assert_eq!(
            (status, field),
            (StatusCode::UNPROCESSABLE_ENTITY, Some("mode"))
        );
        assert_eq!(error_of(r#"{"cell": "c", "mode": 1}"#).1, Some("mode"));
        let (status, _, message) = error_of(r#"{"cell": "c", "speed": 1}"#);
        assert_eq!(status, StatusCode::BAD_REQUEST);
        assert!(message.contains("speed"));
        assert!(error_of("{not json").2.contains("not valid JSON"));
        assert!(error_of("[1]").2.contains("object"));
    }
}
