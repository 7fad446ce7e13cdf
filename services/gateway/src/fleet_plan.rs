//! Planning a fleet job when it is submitted: which cells take part (those asked for, or every
//! ready cell), what each says of itself on `cell/info` (where its shoulder stands in world, its
//! edge reach, whether its base is mobile and how far it travels), the split of the region among
//! them by reach ([`crate::split`]), and the fleet job with one queued part per cell, written
//! to the store at once.

use crate::cells::{CELL_SERVICES, NotReady, ready_services};
use crate::job::TraceMode;
use crate::request::{Cells, Region};
use crate::runner::{Runner, RunnerError};
use crate::split::{self, CellReach, SplitError};
use crate::store::{Job, JobStore, NewPart};
use edgetrace_bus::CellId;
use edgetrace_proto::point_from_vec3;
use nalgebra::Point3;
use serde_json::json;

/// Why a fleet job could not be planned.
#[derive(Debug, thiserror::Error)]
pub enum FleetPlanError {
    /// The gateway could not ask the bus which cells are alive.
    #[error("asking the bus which cells are alive: {0}")]
    Liveliness(#[source] RunnerError),
    /// A cell asked for cannot take a job.
    #[error(transparent)]
    NotReady(#[from] NotReady),
    #[error("no cell on the bus is ready to take a job")]
    NoReadyCell,
    /// A cell asked for did not say where it stands.
    #[error(transparent)]
    NoInfo(RunnerError),
    /// Cells asked for that reach none of the region, by name.
    #[error("cells {0} reach no part of the region")]
    Unreached(String),
    /// The region cannot be split among the cells.
    #[error(transparent)]
    Split(#[from] SplitError),
    /// The task asking a cell for its info failed.
    #[error("asking a cell where it stands: {0}")]
    Ask(#[from] tokio::task::JoinError),
    #[error("storing the fleet job: {0}")]
    Store(#[source] anyhow::Error),
}

/// Neighbouring parts run on past their cut by this much, metres, so their edges overlap.
pub const OVERLAP_M: f64 = 0.03;

fn point(p: &[f64]) -> Point3<f64> {
    Point3::new(p[0], p[1], p[2])
}

/// Plans the job over `cells` for `region` and stores it with its parts.
pub async fn create(
    runner: &Runner,
    store: &JobStore,
    region: &Region,
    cells: &Cells,
    mode: TraceMode,
) -> Result<Job, FleetPlanError> {
    let alive = runner.cells().await.map_err(FleetPlanError::Liveliness)?;
    let candidates: Vec<CellId> = match cells {
        // Names from liveliness: cells' own.
        Cells::Any => alive
            .iter()
            .filter(|(_, services)| {
                CELL_SERVICES
                    .iter()
                    .all(|s| services.iter().any(|u| u == s))
            })
            .filter_map(|(cell, _)| cell.parse().ok())
            .collect(),
        Cells::Listed(list) => {
            for cell in list {
                ready_services(&alive, cell)?;
            }
            let mut list = list.clone();
            list.sort();
            list.dedup();
            list
        }
    };
    if candidates.is_empty() {
        return Err(FleetPlanError::NoReadyCell);
    }
    let mut asks = tokio::task::JoinSet::new();
    for cell in &candidates {
        let (runner, cell) = (runner.clone(), cell.clone());
        asks.spawn(async move {
            let info = runner.cell_info(&cell).await;
            (cell, info)
        });
    }
    let mut reaches = Vec::new();
    while let Some(answer) = asks.join_next().await {
        let (cell, info) = answer?;
        match info {
            Ok(info) => reaches.push(CellReach {
                cell: cell.to_string(),
                shoulder: info
                    .shoulder_world
                    .as_ref()
                    .map(point_from_vec3)
                    .unwrap_or_else(Point3::origin),
                edge_reach_m: info.edge_reach_m,
                travel_m: if info.mobile { info.travel_m } else { 0.0 },
            }),
            // Any: a cell that does not answer is left out; asked for by name: an error.
            Err(e) if matches!(cells, Cells::Listed(_)) => return Err(FleetPlanError::NoInfo(e)),
            Err(e) => tracing::warn!("{e}; left out of the fleet job"),
        }
    }
    reaches.sort_by(|a, b| a.cell.cmp(&b.cell));
    let (start, end) = (point(&region.start), point(&region.end));
    if matches!(cells, Cells::Listed(_)) {
        let unreached = split::unreached(&start, &end, &reaches);
        if !unreached.is_empty() {
            return Err(FleetPlanError::Unreached(unreached.join(", ")));
        }
    }
    let plan = split::split(&start, &end, &reaches, OVERLAP_M)?;
    // Each part's cell is one of the candidates, by name.
    let parts: Vec<NewPart> = plan
        .parts
        .iter()
        .filter_map(|p| {
            let cell = candidates.iter().find(|c| **c == *p.cell)?;
            Some(NewPart {
                cell: cell.clone(),
                plan: json!({
                    "start": [p.start.x, p.start.y, p.start.z],
                    "end": [p.end.x, p.end.y, p.end.z],
                    "from_m": p.from_m,
                    "to_m": p.to_m,
                }),
            })
        })
        .collect();
    let fleet_plan = json!({
        "region": {"start": region.start, "end": region.end},
        "requested": match cells {
            Cells::Any => json!("any"),
            Cells::Listed(list) => json!(list),
        },
        "length_m": plan.length_m,
        "overlap_m": OVERLAP_M,
        "planned_gaps": plan.gaps.iter().map(|g| json!({"from_m": g.from_m, "to_m": g.to_m})).collect::<Vec<_>>(),
    });
    store
        .create_fleet(mode, &fleet_plan, &parts)
        .map_err(FleetPlanError::Store)
}
