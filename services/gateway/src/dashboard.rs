//! The dashboard: a self-contained web page at `GET /` (HTML, CSS and JS embedded in the
//! binary, nothing fetched from elsewhere) that shows the fleet, the jobs, the running job's
//! live progress, the traced edge against ground truth and the camera's last frame; it starts
//! jobs through the REST API with a bearer token kept in the browser's session storage. Also the
//! one endpoint the page needs beyond the API: `GET /v1/cells/{id}/snapshot.png`, the cell's
//! latest camera frame with the edge the detector found in it drawn over it
//! ([`crate::snapshot`]).

use crate::error::{ApiError, ErrorBody, cell_path_id};
use crate::snapshot;
use crate::state::AppState;
use axum::Router;
use axum::extract::rejection::PathRejection;
use axum::extract::{Path, State};
use axum::http::{StatusCode, header};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::get;
use edgetrace_bus::keys;
use edgetrace_proto::v1::{EdgeObservation, RgbdFrame, TraceMode};
use std::collections::VecDeque;
use std::time::Duration;

const PAGE: &str = include_str!("../assets/dashboard.html");
const SCRIPT: &str = include_str!("../assets/dashboard.js");
const STYLE: &str = include_str!("../assets/dashboard.css");

/// How long a snapshot waits for a frame and the detector's edge in it.
const SNAPSHOT_WAIT: Duration = Duration::from_secs(3);
/// Frames kept while waiting for the edge found in one of them.
const RECENT_FRAMES: usize = 8;

/// The dashboard's routes, merged into the API's router.
pub fn routes() -> Router<AppState> {
    Router::new()
        .route("/", get(page))
        .route("/dashboard.js", get(script))
        .route("/dashboard.css", get(style))
        .route("/v1/cells/{id}/snapshot.png", get(cell_snapshot))
}

/// Where the page lists the trace modes: filled from [`TraceMode::ALL`], so a new mode is on
/// the page once the proto has it.
const MODES_MARK: &str = "<!--trace modes-->";

/// The page with its mode options, the first (acute) selected.
fn page_html() -> String {
    let options: String = TraceMode::ALL
        .iter()
        .map(|mode| format!("<option>{}</option>", mode.name()))
        .collect();
    PAGE.replace(MODES_MARK, &options)
}

async fn page() -> Html<&'static str> {
    static HTML: std::sync::LazyLock<String> = std::sync::LazyLock::new(page_html);
    Html(HTML.as_str())
}

async fn script() -> Response {
    (
        [(header::CONTENT_TYPE, "text/javascript; charset=utf-8")],
        SCRIPT,
    )
        .into_response()
}

async fn style() -> Response {
    ([(header::CONTENT_TYPE, "text/css; charset=utf-8")], STYLE).into_response()
}

/// The cell's latest camera frame as a PNG, with the edge the detector found in it drawn in
/// magenta. The `x-edgetrace-edge-pixels` header says how many edge pixels were drawn (0 when
/// the detector found none in the frame or did not answer in time).
#[utoipa::path(
    get, path = "/v1/cells/{id}/snapshot.png", tag = "cells",
    params(("id" = String, Path, description = "The cell id")),
    responses(
        (status = 200, description = "The frame with the detected edge", content_type = "image/png", body = String),
        (status = 400, description = "Not a valid cell name", body = ErrorBody),
        (status = 404, description = "No such cell heard from", body = ErrorBody),
        (status = 502, description = "The frame could not be rendered", body = ErrorBody),
        (status = 504, description = "No camera frame arrived in time", body = ErrorBody),
    )
)]
pub async fn cell_snapshot(
    State(state): State<AppState>,
    path: Result<Path<String>, PathRejection>,
) -> Result<Response, ApiError> {
    let cell = cell_path_id(path)?;
    if !state.fleet.cells().contains(&cell.to_string()) {
        return Err(ApiError::field(
            StatusCode::NOT_FOUND,
            "id",
            format!(
                "no cell {cell:?} heard from; cells: [{}]",
                state.fleet.cells().join(", ")
            ),
        ));
    }
    let (frame, edge) = frame_and_edge(&state, &cell).await?;
    let png = snapshot::render_png(&frame, edge.as_ref())
        .map_err(|e| ApiError::new(StatusCode::BAD_GATEWAY, format!("cell {cell}: {e}")))?;
    let drawn = edge.map_or(0, |e| e.pixels.len());
    Ok((
        [
            (header::CONTENT_TYPE, "image/png".to_string()),
            (header::CACHE_CONTROL, "no-store".to_string()),
            (
                header::HeaderName::from_static("x-edgetrace-edge-pixels"),
                drawn.to_string(),
            ),
        ],
        png,
    )
        .into_response())
}

/// A frame of the cell and the edge observation of that same frame (matched by sequence); the
/// newest frame alone when the detector does not report on any of them in time.
async fn frame_and_edge(
    state: &AppState,
    cell: &edgetrace_bus::CellId,
) -> Result<(RgbdFrame, Option<EdgeObservation>), ApiError> {
    let bus = state.runner.bus();
    let unavailable =
        |e: edgetrace_bus::BusError| ApiError::new(StatusCode::BAD_GATEWAY, e.to_string());
    let frames = bus
        .subscribe_latest::<RgbdFrame>(keys::camera_frame(cell))
        .await
        .map_err(unavailable)?;
    let edges = bus
        .subscribe::<EdgeObservation>(keys::detector_edge(cell))
        .await
        .map_err(unavailable)?;
    let mut recent: VecDeque<RgbdFrame> = VecDeque::new();
    let sequence =
        |header: &Option<edgetrace_proto::v1::Header>| header.as_ref().map(|h| h.sequence);
    let matched = tokio::time::timeout(SNAPSHOT_WAIT, async {
        loop {
            tokio::select! {
                frame = frames.recv() => {
                    let Ok(frame) = frame else { return None };
                    recent.push_back(frame);
                    if recent.len() > RECENT_FRAMES {
                        recent.pop_front();
                    }
                }
                edge = edges.recv() => {
                    let Ok(edge) = edge else { return None };
                    let seq = sequence(&edge.header);
                    if let Some(frame) = recent.iter().find(|f| sequence(&f.header) == seq) {
                        return Some((frame.clone(), edge));
                    }
                }
            }
        }
    })
    .await;
    match matched {
        Ok(Some((frame, edge))) => Ok((frame, Some(edge))),
        _ => recent.pop_back().map(|f| (f, None)).ok_or_else(|| {
            ApiError::field(
                StatusCode::GATEWAY_TIMEOUT,
                "id",
                format!(
                    "no camera frame from cell {cell} within {} s",
                    SNAPSHOT_WAIT.as_secs()
                ),
            )
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_page_offers_every_trace_mode_and_keeps_no_mark() {
        let html = page_html();
        for mode in TraceMode::ALL {
            assert!(html.contains(&format!("<option>{}</option>", mode.name())));
        }
        assert!(!html.contains(MODES_MARK));
    }
}
