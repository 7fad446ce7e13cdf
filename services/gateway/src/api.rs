//! The REST API. Every error is a JSON body `{"error": "...", "field": "..."}` naming what was
//! wrong; request bodies are limited in size.
//!
//! - `POST /v1/jobs` `{"cell": "cell-1", "mode": "acute"}` → 201 with the job
//! - `GET /v1/jobs/{id}` → the job: state, progress, result
//! - `GET /v1/jobs` → all jobs, newest first
//! - `GET /v1/cells` → cells on the bus, from their liveliness tokens

use crate::runner::Runner;
use crate::store::JobStore;
use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::{DefaultBodyLimit, Path, State};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use serde_json::{Value, json};
use std::sync::Arc;

/// Largest request body accepted, bytes.
pub const MAX_BODY_BYTES: usize = 64 * 1024;
/// Trace modes a job may ask for.
pub const MODES: &[&str] = &["acute", "obtuse"];
/// Services a cell needs alive to take a job.
pub const CELL_SERVICES: &[&str] = &["arm-driver", "camera", "detector", "kinematics"];

#[derive(Clone)]
pub struct AppState {
    pub store: Arc<JobStore>,
    pub runner: Runner,
}

/// An error response.
#[derive(Debug)]
pub struct ApiError {
    status: StatusCode,
    message: String,
    field: Option<&'static str>,
}

impl ApiError {
    fn new(status: StatusCode, message: impl Into<String>) -> Self {
        Self {
            status,
            message: message.into(),
            field: None,
        }
    }
    fn field(status: StatusCode, field: &'static str, message: impl Into<String>) -> Self {
        Self {
            status,
            message: message.into(),
            field: Some(field),
        }
    }
    fn internal(e: impl std::fmt::Display) -> Self {
        Self::new(StatusCode::INTERNAL_SERVER_ERROR, e.to_string())
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let body = match self.field {
            Some(field) => json!({ "error": self.message, "field": field }),
            None => json!({ "error": self.message }),
        };
        (self.status, Json(body)).into_response()
    }
}

pub fn router(state: AppState) -> Router {
    Router::new()
        .route("/v1/jobs", get(list_jobs).post(create_job))
        .route("/v1/jobs/{id}", get(get_job))
        .route("/v1/cells", get(list_cells))
        .fallback(|| async { ApiError::new(StatusCode::NOT_FOUND, "no such endpoint") })
        .layer(DefaultBodyLimit::max(MAX_BODY_BYTES))
        .with_state(state)
}

/// A validated job request.
#[derive(Debug, PartialEq)]
pub struct JobRequest {
    pub cell: String,
    pub mode: String,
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
        .find(|k| !["cell", "mode"].contains(&k.as_str()))
    {
        return Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            format!("unknown field {unknown:?}; a job has \"cell\" and \"mode\""),
        ));
    }
    let cell = match object.get("cell") {
        Some(Value::String(cell)) => cell.clone(),
        Some(_) => return Err(bad("cell", "cell must be a string".into())),
        None => return Err(bad("cell", "cell is required".into())),
    };
    edgetrace_bus::keys::validate_name("cell", &cell).map_err(|e| bad("cell", e.to_string()))?;
    let mode = match object.get("mode") {
        None => "acute".to_string(),
        Some(Value::String(mode)) if MODES.contains(&mode.as_str()) => mode.clone(),
        Some(Value::String(mode)) => {
            return Err(ApiError::field(
                StatusCode::UNPROCESSABLE_ENTITY,
                "mode",
                format!(
                    "mode {mode:?} is not supported; supported: {}",
                    MODES.join(", ")
                ),
            ));
        }
        Some(_) => return Err(bad("mode", "mode must be a string".into())),
    };
    Ok(JobRequest { cell, mode })
}

async fn create_job(
    State(state): State<AppState>,
    body: Result<Bytes, BytesRejection>,
) -> Result<Response, ApiError> {
    let body = body.map_err(|e| ApiError::new(e.status(), e.body_text()))?;
    let request = parse_job_request(&body)?;
    let cells = state.runner.cells().await.map_err(ApiError::internal)?;
    let Some((_, services)) = cells.iter().find(|(cell, _)| *cell == request.cell) else {
        let known: Vec<&str> = cells.iter().map(|(c, _)| c.as_str()).collect();
        return Err(ApiError::field(
            StatusCode::NOT_FOUND,
            "cell",
            format!(
                "unknown cell {:?}; cells on the bus: [{}]",
                request.cell,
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
            format!(
                "cell {:?} is missing services: {}",
                request.cell,
                missing.join(", ")
            ),
        ));
    }
    let job = state
        .store
        .create(&request.cell, &request.mode)
        .map_err(ApiError::internal)?;
    state.runner.wake();
    Ok((StatusCode::CREATED, Json(job)).into_response())
}

async fn get_job(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    match state.store.get(&id).map_err(ApiError::internal)? {
        Some(job) => Ok(Json(job).into_response()),
        None => Err(ApiError::field(
            StatusCode::NOT_FOUND,
            "id",
            format!("no job {id:?}"),
        )),
    }
}

async fn list_jobs(State(state): State<AppState>) -> Result<Response, ApiError> {
    Ok(Json(json!({ "jobs": state.store.list().map_err(ApiError::internal)? })).into_response())
}

async fn list_cells(State(state): State<AppState>) -> Result<Response, ApiError> {
    let cells = state.runner.cells().await.map_err(ApiError::internal)?;
    let cells: Vec<Value> = cells
        .into_iter()
        .map(|(cell, services)| {
            let ready = CELL_SERVICES
                .iter()
                .all(|s| services.iter().any(|have| have == s));
            json!({ "id": cell, "services": services, "ready": ready })
        })
        .collect();
    Ok(Json(json!({ "cells": cells })).into_response())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn error_of(body: &str) -> (StatusCode, Option<&'static str>, String) {
        let e = parse_job_request(body.as_bytes()).unwrap_err();
        (e.status, e.field, e.message)
    }

    #[test]
    fn accepts_a_good_request_and_defaults_the_mode() {
        assert_eq!(
            parse_job_request(br#"{"cell": "cell-1"}"#).unwrap(),
            JobRequest {
                cell: "cell-1".into(),
                mode: "acute".into()
            }
        );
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
