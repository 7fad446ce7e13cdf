//! API errors. Every error the gateway answers is a JSON body `{"error": "...", "field": "..."}`
//! saying what was wrong, with the field at fault when there is one: bad input, unknown paths
//! (404), wrong methods (405), wrong content types (415), oversized bodies (413), missing or
//! wrong tokens (401), the read token where the write token is needed (403), too many wrong
//! tokens from one address (429).

use axum::Json;
use axum::extract::Path;
use axum::extract::rejection::{BytesRejection, PathRejection};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use utoipa::ToSchema;

/// Largest request body accepted, bytes; a larger one is answered 413 saying so.
pub const MAX_BODY_BYTES: usize = 64 * 1024;

/// The body of every error response.
#[derive(Debug, Serialize, ToSchema)]
pub struct ErrorBody {
    /// What was wrong.
    pub error: String,
    /// The request field at fault, when there is one (a body field, a path parameter or a
    /// header).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
}

/// An error response.
#[derive(Debug)]
pub struct ApiError {
    status: StatusCode,
    message: String,
    field: Option<&'static str>,
}

impl ApiError {
    pub fn new(status: StatusCode, message: impl Into<String>) -> Self {
        Self {
            status,
            message: message.into(),
            field: None,
        }
    }

    pub fn field(status: StatusCode, field: &'static str, message: impl Into<String>) -> Self {
        Self {
            status,
            message: message.into(),
            field: Some(field),
        }
    }

    /// A failure of the gateway itself (the store, the bus): logged once here with an incident
    /// id, and answered with only that id, so no internal detail reaches the client.
    pub fn internal(e: impl std::fmt::Display) -> Self {
        let incident = uuid::Uuid::new_v4();
        tracing::error!(%incident, "internal error: {e}");
        Self::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            format!("internal error (incident {incident}; the gateway's log has the details)"),
        )
    }

    pub fn status(&self) -> StatusCode {
        self.status
    }

    pub fn message(&self) -> &str {
        &self.message
    }

    pub fn field_name(&self) -> Option<&'static str> {
        self.field
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let body = ErrorBody {
            error: self.message,
            field: self.field.map(str::to_string),
        };
        (self.status, Json(body)).into_response()
    }
}

impl From<BytesRejection> for ApiError {
    /// An unreadable or oversized body (413 beyond the size limit).
    fn from(e: BytesRejection) -> Self {
        let message = if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
            format!(
                "the request body is larger than the limit of {} bytes",
                MAX_BODY_BYTES
            )
        } else {
            e.body_text()
        };
        Self::new(e.status(), message)
    }
}

/// A path parameter that does not decode, e.g. invalid percent-encoding.
pub fn bad_path(field: &'static str, e: PathRejection) -> ApiError {
    ApiError::field(StatusCode::BAD_REQUEST, field, e.body_text())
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

/// Checks the request says its body is JSON.
pub fn require_json(headers: &HeaderMap) -> Result<(), ApiError> {
    let content_type = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("");
    let essence = content_type.split(';').next().unwrap_or("").trim();
    if essence.eq_ignore_ascii_case("application/json") {
        Ok(())
    } else {
        Err(ApiError::field(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "Content-Type",
            format!(
                "the body must be JSON with Content-Type: application/json, got {:?}",
                content_type
            ),
        ))
    }
}

pub async fn not_found() -> ApiError {
    ApiError::new(
        StatusCode::NOT_FOUND,
        "no such endpoint; the API is described at /openapi.json and /docs",
    )
}

pub async fn method_not_allowed() -> ApiError {
    ApiError::new(
        StatusCode::METHOD_NOT_ALLOWED,
        "this method is not allowed on this path; see /openapi.json for the methods it takes",
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_json_bodies_are_accepted() {
        let mut headers = HeaderMap::new();
        let e = require_json(&headers).unwrap_err();
        assert_eq!(
            (e.status(), e.field_name()),
            (StatusCode::UNSUPPORTED_MEDIA_TYPE, Some("Content-Type"))
        );
        headers.insert(header::CONTENT_TYPE, "text/plain".parse().unwrap());
        assert!(
            require_json(&headers)
                .unwrap_err()
                .message()
                .contains("text/plain")
        );
        headers.insert(
            header::CONTENT_TYPE,
            "application/json; charset=utf-8".parse().unwrap(),
        );
        assert!(require_json(&headers).is_ok());
    }

    #[test]
    fn an_internal_error_answers_an_incident_id_not_its_detail() {
        let e = ApiError::internal("disk I/O error at /var/lib/edgetrace/jobs.db");
        assert_eq!(e.status(), StatusCode::INTERNAL_SERVER_ERROR);
        assert!(e.message().contains("incident"), "{}", e.message());
        assert!(!e.message().contains("jobs.db"), "{}", e.message());
    }
}
