//! What every request handler shares: the job store, the runner and the view of the fleet
//! ([`AppState`]), and the stored job a path names.

use crate::error::ApiError;
use crate::fleet::Fleet;
use crate::runner::Runner;
use crate::store::{Job, JobStore};
use axum::http::StatusCode;
use std::sync::Arc;

#[derive(Clone)]
pub struct AppState {
    pub store: Arc<JobStore>,
    pub runner: Runner,
    pub fleet: Fleet,
}

impl AppState {
    /// The stored job `id`, or a 404 naming the id.
    pub fn job(&self, id: &str) -> Result<Job, ApiError> {
        self.store
            .get(id)
            .map_err(ApiError::internal)?
            .ok_or_else(|| ApiError::field(StatusCode::NOT_FOUND, "id", format!("no job {id:?}")))
    }
}
