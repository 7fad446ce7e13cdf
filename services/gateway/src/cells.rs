//! The fleet endpoints: each cell's health (services up or down from Zenoh liveliness, the age
//! of each service's last message, the current job) and what it says of itself on `cell/info`
//! (robot model, base pose in world, fixed or mobile, reach), e-stops for one cell or the whole fleet,
//! and the Prometheus metrics.

use crate::error::{ApiError, ErrorBody, cell_path_id};
use crate::state::AppState;
use crate::store::JobState;
use axum::Json;
use axum::extract::rejection::PathRejection;
use axum::extract::{Path, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use std::collections::BTreeSet;
use std::time::Instant;
use utoipa::ToSchema;

/// Services a cell needs alive to take a job.
pub const CELL_SERVICES: &[&str] = &["arm-driver", "camera", "detector", "kinematics"];

/// Why a cell cannot take a job.
#[derive(Debug, thiserror::Error)]
pub enum NotReady {
    #[error("unknown cell {cell:?}; cells on the bus: [{known}]")]
    Unknown { cell: String, known: String },
    #[error("cell {cell:?} is missing services: {missing}")]
    Missing { cell: String, missing: String },
}

impl From<NotReady> for ApiError {
    /// 404 for a cell not on the bus, 409 for one missing services; either names `cell`.
    fn from(e: NotReady) -> Self {
        let status = match e {
            NotReady::Unknown { .. } => StatusCode::NOT_FOUND,
            NotReady::Missing { .. } => StatusCode::CONFLICT,
        };
        ApiError::field(status, "cell", e.to_string())
    }
}

/// Checks `cell` is among `cells` (each with the services it has alive) with every service a
/// job needs.
pub fn ready_services(cells: &[(String, Vec<String>)], cell: &str) -> Result<(), NotReady> {
    let Some((_, services)) = cells.iter().find(|(c, _)| *c == cell) else {
        let known: Vec<&str> = cells.iter().map(|(c, _)| c.as_str()).collect();
        return Err(NotReady::Unknown {
            cell: cell.to_string(),
            known: known.join(", "),
        });
    };
    let missing: Vec<&str> = CELL_SERVICES
        .iter()
        .copied()
        .filter(|s| !services.iter().any(|have| have == s))
        .collect();
    if missing.is_empty() {
        Ok(())
    } else {
        Err(NotReady::Missing {
            cell: cell.to_string(),
            missing: missing.join(", "),
        })
    }
}

/// One service of a cell.
#[derive(Serialize, ToSchema)]
pub struct ServiceHealth {
    /// "camera", "detector", "kinematics", "arm-driver", ...
    pub name: String,
    /// Whether its liveliness token is on the bus.
    pub up: bool,
    /// Seconds since its last message reached the gateway; null if none has since the gateway
    /// started (kinematics only sends while a job runs).
    pub last_message_age_s: Option<f64>,
}

/// What a cell says of itself: its robot, where it stands, how far it reaches.
#[derive(Serialize, ToSchema)]
pub struct CellDescription {
    /// The robot model, e.g. "mover6".
    pub robot_model: String,
    /// T_world_base: translation (metres) and rotation as a unit quaternion [w, x, y, z].
    pub base_translation: [f64; 3],
    pub base_rotation_wxyz: [f64; 4],
    /// Where the arm's reach is measured from, world frame, metres.
    pub shoulder: [f64; 3],
    /// How far from the shoulder an edge point can be traced, metres.
    pub edge_reach_m: f64,
    /// The base drives along the workpiece when the edge leaves reach.
    pub mobile: bool,
    /// How far a mobile base may travel in one trace, metres (0 when fixed).
    pub travel_m: f64,
}

impl From<edgetrace_proto::v1::CellInfo> for CellDescription {
    fn from(info: edgetrace_proto::v1::CellInfo) -> Self {
        let xyz = |v: Option<&edgetrace_proto::v1::Vec3>| v.map_or([0.0; 3], |v| [v.x, v.y, v.z]);
        let pose = info.t_world_base.unwrap_or_default();
        Self {
            robot_model: info.robot_model,
            base_translation: xyz(pose.translation.as_ref()),
            base_rotation_wxyz: [pose.qw, pose.qx, pose.qy, pose.qz],
            shoulder: xyz(info.shoulder_world.as_ref()),
            edge_reach_m: info.edge_reach_m,
            mobile: info.mobile,
            travel_m: info.travel_m,
        }
    }
}

/// One cell's health.
#[derive(Serialize, ToSchema)]
pub struct CellHealth {
    pub id: String,
    /// Every service a cell needs is up: it can take a job.
    pub ready: bool,
    pub services: Vec<ServiceHealth>,
    /// The job running on the cell, if any.
    pub current_job: Option<String>,
    /// Jobs waiting for the cell.
    pub queued_jobs: u64,
    /// What the cell says of itself; null when its kinematics service does not answer.
    pub info: Option<CellDescription>,
}

#[derive(Serialize, ToSchema)]
pub struct CellList {
    pub cells: Vec<CellHealth>,
}

/// What an e-stop did.
#[derive(Serialize, ToSchema)]
pub struct EstopReport {
    /// Cells an arm Stop was sent to.
    pub stopped: Vec<String>,
    /// Cells the Stop could not be sent to, with why.
    pub failed: Vec<EstopFailure>,
    /// Jobs cancelled because their cell was stopped.
    pub cancelled_jobs: Vec<String>,
}

#[derive(Serialize, ToSchema)]
pub struct EstopFailure {
    pub cell: String,
    pub error: String,
}

/// The cells on the bus and their health.
#[utoipa::path(
    get, path = "/v1/cells", tag = "cells",
    responses((status = 200, description = "Every cell on the bus or heard from", body = CellList))
)]
pub async fn list_cells(State(state): State<AppState>) -> Result<Json<CellList>, ApiError> {
    let alive = state.runner.cells().await.map_err(ApiError::internal)?;
    let current = state.runner.current_jobs();
    let queued = state
        .store
        .in_state(JobState::Queued)
        .map_err(ApiError::internal)?;
    let now = Instant::now();
    // The cells liveliness knows (tokens only a cell's own services may declare) and those
    // running a job: a data message never makes a cell.
    let ids: BTreeSet<String> = alive
        .iter()
        .map(|(c, _)| c.clone())
        .chain(current.keys().cloned())
        .collect();
    let mut asks = tokio::task::JoinSet::new();
    for id in &ids {
        let (runner, id) = (state.runner.clone(), id.clone());
        asks.spawn(async move {
            // Names from liveliness and the runner: cells' own.
            let info = match id.parse() {
                Ok(cell) => runner.cell_info(&cell).await.ok(),
                Err(_) => None,
            };
            (id, info)
        });
    }
    let mut infos = std::collections::HashMap::new();
    while let Some(Ok((id, info))) = asks.join_next().await {
        infos.insert(id, info);
    }
    let cells = ids
        .into_iter()
        .map(|id| {
            let up: Vec<&String> = alive
                .iter()
                .filter(|(c, _)| *c == id)
                .flat_map(|(_, s)| s)
                .collect();
            let names: BTreeSet<String> = CELL_SERVICES
                .iter()
                .map(|s| s.to_string())
                .chain(up.iter().map(|s| s.to_string()))
                .collect();
            let services = names
                .into_iter()
                .map(|name| ServiceHealth {
                    up: up.contains(&&name),
                    last_message_age_s: state
                        .fleet
                        .last_message_age(&id, &name, now)
                        .map(|d| d.as_secs_f64()),
                    name,
                })
                .collect();
            CellHealth {
                ready: CELL_SERVICES.iter().all(|s| up.iter().any(|u| u == s)),
                services,
                current_job: current.get(&id).cloned(),
                queued_jobs: queued
                    .iter()
                    .filter(|j| j.target.cell().is_some_and(|c| id == *c))
                    .count() as u64,
                info: infos.remove(&id).flatten().map(CellDescription::from),
                id,
            }
        })
        .collect();
    Ok(Json(CellList { cells }))
}

fn report(
    cells: &[String],
    failed: Vec<(String, String)>,
    cancelled_jobs: Vec<String>,
) -> EstopReport {
    EstopReport {
        stopped: cells
            .iter()
            .filter(|c| !failed.iter().any(|(f, _)| f == *c))
            .cloned()
            .collect(),
        failed: failed
            .into_iter()
            .map(|(cell, error)| EstopFailure { cell, error })
            .collect(),
        cancelled_jobs,
    }
}

/// Stop one cell's arm at once, and cancel its running job.
#[utoipa::path(
    post, path = "/v1/cells/{id}/estop", tag = "cells",
    params(("id" = String, Path, description = "The cell id")),
    security(("bearer" = [])),
    responses(
        (status = 200, description = "The stop was sent", body = EstopReport),
        (status = 400, description = "Not a valid cell name", body = ErrorBody),
        (status = 401, description = "Missing or wrong bearer token", body = ErrorBody),
    )
)]
pub async fn estop_cell(
    State(state): State<AppState>,
    path: Result<Path<String>, PathRejection>,
) -> Result<Json<EstopReport>, ApiError> {
    let cell = cell_path_id(path)?;
    let cells = vec![cell.to_string()];
    let (failed, cancelled) = state
        .runner
        .estop(&cells, &format!("e-stop of cell {cell}"))
        .await;
    Ok(Json(report(&cells, failed, cancelled)))
}

/// Stop every known cell's arm at once (fleet-wide e-stop), and cancel their running jobs.
#[utoipa::path(
    post, path = "/v1/estop", tag = "cells",
    security(("bearer" = [])),
    responses(
        (status = 200, description = "Stops were sent", body = EstopReport),
        (status = 401, description = "Missing or wrong bearer token", body = ErrorBody),
    )
)]
pub async fn estop_fleet(State(state): State<AppState>) -> Result<Json<EstopReport>, ApiError> {
    let reason = "fleet-wide e-stop";
    // First every cell known without asking the bus (heard from, or running a job): no wait.
    let mut known: BTreeSet<String> = state.fleet.cells().into_iter().collect();
    known.extend(state.runner.current_jobs().into_keys());
    let first: Vec<String> = known.iter().cloned().collect();
    let (mut failed, mut cancelled) = state.runner.estop(&first, reason).await;
    // Then any cell only liveliness knows of.
    let alive = state.runner.cells().await.unwrap_or_default();
    let rest: Vec<String> = alive
        .into_iter()
        .map(|(c, _)| c)
        .filter(|c| !known.contains(c))
        .collect();
    if !rest.is_empty() {
        let (f, c) = state.runner.estop(&rest, reason).await;
        failed.extend(f);
        cancelled.extend(c);
    }
    let all: Vec<String> = first.into_iter().chain(rest).collect();
    Ok(Json(report(&all, failed, cancelled)))
}

/// Prometheus metrics in the text exposition format.
#[utoipa::path(
    get, path = "/metrics", tag = "operations",
    responses((status = 200, description = "The metrics", content_type = "text/plain", body = String))
)]
pub async fn metrics(State(state): State<AppState>) -> Result<Response, ApiError> {
    let jobs = state.store.count_by_state().map_err(ApiError::internal)?;
    let rates = state.fleet.frame_rates(Instant::now());
    let text = state
        .fleet
        .metrics()
        .render(&jobs, &rates, state.runner.bus().decode_errors());
    Ok((
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        text,
    )
        .into_response())
}
