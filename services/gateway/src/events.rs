//! Live progress of a job as Server-Sent Events: `state` events (the job's state and error),
//! `progress` events (each progress report of the cell), and, last, one `result` event with the
//! whole job as `GET /v1/jobs/{id}` shows it, after which the stream ends. A job that already
//! ended gets its state and result at once.

use crate::error::{ApiError, ErrorBody, path_id};
use crate::state::AppState;
use crate::store::{Job, JobEvent};
use axum::extract::rejection::PathRejection;
use axum::extract::{Path, State};
use axum::response::sse::{Event, KeepAlive, Sse};
use std::convert::Infallible;
use tokio::sync::{broadcast, mpsc};
use tokio_stream::Stream;
use tokio_stream::wrappers::ReceiverStream;
use utoipa::openapi::RefOr;
use utoipa::openapi::schema::{ObjectBuilder, Schema, Type};

/// One event of the stream, as OpenAPI before 3.2 describes a `text/event-stream`: per event.
/// `event` is its name; `data` is JSON (a state change, a progress report, or the whole job).
pub enum JobStreamEvent {}

impl utoipa::PartialSchema for JobStreamEvent {
    fn schema() -> RefOr<Schema> {
        ObjectBuilder::new()
            .property(
                "event",
                ObjectBuilder::new()
                    .schema_type(Type::String)
                    .enum_values(Some(["state", "progress", "result"])),
            )
            .property(
                "data",
                ObjectBuilder::new().schema_type(Type::String).description(Some(
                    "JSON: {kind: \"state\", job_id, state, error}, {kind: \"progress\", job_id, progress}, or the Job",
                )),
            )
            .required("event")
            .required("data")
            .into()
    }
}

impl utoipa::ToSchema for JobStreamEvent {}

fn state_event(job: &Job) -> Event {
    event(
        "state",
        &JobEvent::State {
            job_id: job.id.clone(),
            state: job.state,
            error: job.error.clone(),
        },
    )
}

fn event(name: &str, data: &impl serde::Serialize) -> Event {
    Event::default()
        .event(name)
        .json_data(data)
        .unwrap_or_else(|e| Event::default().event("error").data(e.to_string()))
}

/// The events of one job until it ends.
#[utoipa::path(
    get, path = "/v1/jobs/{id}/events", tag = "jobs",
    params(("id" = String, Path, description = "The job id")),
    responses(
        (status = 200, description = "A text/event-stream of `state`, `progress` and, last, `result` events", content_type = "text/event-stream", body = JobStreamEvent),
        (status = 404, description = "No such job", body = ErrorBody),
    )
)]
pub async fn job_events(
    State(state): State<AppState>,
    path: Result<Path<String>, PathRejection>,
) -> Result<Sse<impl Stream<Item = Result<Event, Infallible>>>, ApiError> {
    let id = path_id(path)?;
    // Subscribe before reading the job, so no change between the two is missed.
    let mut changes = state.store.subscribe();
    let job = state.job(&id)?;
    let (tx, rx) = mpsc::channel::<Result<Event, Infallible>>(64);
    tokio::spawn(async move {
        let store = state.store;
        let mut ended = job.state.is_terminal();
        if tx.send(Ok(state_event(&job))).await.is_err() {
            return;
        }
        while !ended {
            let next = match changes.recv().await {
                Ok(change) if change.job_id() == id => change,
                Ok(_) => continue,
                // Fell behind: the store has the truth.
                Err(broadcast::error::RecvError::Lagged(_)) => match store.get(&id) {
                    Ok(Some(job)) if job.state.is_terminal() => break,
                    Ok(Some(job)) => JobEvent::State {
                        job_id: job.id,
                        state: job.state,
                        error: job.error,
                    },
                    _ => return,
                },
                Err(broadcast::error::RecvError::Closed) => return,
            };
            let name = match &next {
                JobEvent::State { state, .. } => {
                    ended = state.is_terminal();
                    "state"
                }
                JobEvent::Progress { .. } => "progress",
            };
            if tx.send(Ok(event(name, &next))).await.is_err() {
                return; // the client went away
            }
        }
        if let Ok(Some(job)) = store.get(&id) {
            let _ = tx.send(Ok(event("result", &job))).await;
        }
    });
    Ok(Sse::new(ReceiverStream::new(rx)).keep_alive(KeepAlive::default()))
}
