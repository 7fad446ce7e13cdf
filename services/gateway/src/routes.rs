//! The gateway's router: every route of the API, the dashboard's, the JSON fallbacks, the
//! bearer-token check and the body size limit, over the shared [`AppState`]. Request bodies are
//! limited to [`MAX_BODY_BYTES`]; mutating requests need the write token when one is configured,
//! and reads the read token when one is, each request's client address counting its wrong tokens
//! ([`crate::auth`]).

use crate::auth::{self, Auth};
use crate::error::{self, MAX_BODY_BYTES};
use crate::state::AppState;
use crate::{api, cells, dashboard, docs, events};
use axum::extract::DefaultBodyLimit;
use axum::routing::{get, post};
use axum::{Router, middleware};

pub fn router(state: AppState, auth: Auth) -> Router {
    Router::new()
        .route("/v1/jobs", get(api::list_jobs).post(api::create_job))
        .route("/v1/jobs/{id}", get(api::get_job))
        .route("/v1/jobs/{id}/cancel", post(api::cancel_job))
        .route("/v1/jobs/{id}/events", get(events::job_events))
        .route("/v1/jobs/{id}/result.csv", get(api::result_csv))
        .route("/v1/jobs/{id}/result.ply", get(api::result_ply))
        .route("/v1/jobs/{id}/recording.mcap", get(api::recording_mcap))
        .route("/v1/cells", get(cells::list_cells))
        .route("/v1/cells/{id}/estop", post(cells::estop_cell))
        .route("/v1/estop", post(cells::estop_fleet))
        .route("/metrics", get(cells::metrics))
        .route("/openapi.json", get(docs::openapi_json))
        .route("/docs", get(docs::docs_page))
        .merge(dashboard::routes())
        .fallback(error::not_found)
        .method_not_allowed_fallback(error::method_not_allowed)
        .layer(middleware::from_fn_with_state(auth, auth::require_token))
        .layer(DefaultBodyLimit::max(MAX_BODY_BYTES))
        .with_state(state)
}
