//! The job endpoints: submit, list, read and cancel jobs, and download what a job traced and
//! recorded. Every error is a JSON body (see [`crate::error`]); the routes are
//! [`crate::routes`], and the OpenAPI document describes them ([`crate::docs`]).

use crate::cells::ready_services;
use crate::error::{ApiError, ErrorBody, path_id, require_json};
use crate::export;
use crate::fleet_plan::{self, FleetPlanError};
use crate::job::JobKind;
use crate::request::{JobRequest, Placement, parse_job_request};
use crate::state::AppState;
use crate::store::{Job, JobState};
use axum::Json;
use axum::body::Bytes;
use axum::extract::rejection::{BytesRejection, PathRejection};
use axum::extract::{Path, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use std::time::Duration;
use utoipa::ToSchema;

/// How long a cancel request waits for the job to end before answering 202.
const CANCEL_WAIT: Duration = Duration::from_secs(20);

/// All jobs, newest first.
#[derive(Serialize, ToSchema)]
pub struct JobList {
    pub jobs: Vec<Job>,
}

impl From<FleetPlanError> for ApiError {
    /// What the client can mend names its field (409 for cells not ready, 422 for a region they
    /// cannot cover); the gateway's own failures are internal errors.
    fn from(e: FleetPlanError) -> Self {
        let (status, field) = match e {
            FleetPlanError::NotReady(not_ready) => return not_ready.into(),
            FleetPlanError::NoReadyCell => (StatusCode::CONFLICT, "cell"),
            FleetPlanError::NoInfo(_) => (StatusCode::CONFLICT, "cells"),
            FleetPlanError::Unreached(_) => (StatusCode::UNPROCESSABLE_ENTITY, "cells"),
            FleetPlanError::Split(_) => (StatusCode::UNPROCESSABLE_ENTITY, "region"),
            FleetPlanError::Liveliness(_) | FleetPlanError::Ask(_) | FleetPlanError::Store(_) => {
                return ApiError::internal(e);
            }
        };
        ApiError::field(status, field, e.to_string())
    }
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
    let spec = parse_job_request(&body)?;
    let job = match &spec.placement {
        Placement::Fleet { region, cells } => {
            fleet_plan::create(&state.runner, &state.store, region, cells, spec.mode).await?
        }
        Placement::Cell(cell) => {
            let cells = state.runner.cells().await.map_err(ApiError::internal)?;
            ready_services(&cells, cell)?;
            state
                .store
                .create(cell, spec.mode)
                .map_err(ApiError::internal)?
        }
    };
    state.runner.wake();
    Ok((StatusCode::CREATED, Json(job)).into_response())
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
    Ok(Json(state.job(&id)?))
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
    let job = state.job(&id)?;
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
        _ if job.kind() == JobKind::Fleet => {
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
                return Ok((StatusCode::ACCEPTED, Json(state.job(&id)?)).into_response());
            }
        }
    }
    let job = state.job(&id)?;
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
    let job = state.job(&id)?;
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
    let job = state.job(&id)?;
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
