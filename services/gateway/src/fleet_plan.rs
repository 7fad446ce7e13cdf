//! Planning a fleet job when it is submitted: which cells take part (those asked for, or every
//! ready cell), what each says of itself on `cell/info` (where its shoulder stands in world, its
//! edge reach, whether its base is mobile and how far it travels), the split of the region among
//! them by reach ([`crate::split`]), and the fleet job with one queued part per cell, written
//! to the store at once.

use crate::api::{AppState, CELL_SERVICES, Cells, Region, ready_services};
use crate::error::ApiError;
use crate::split::{self, CellReach};
use crate::store::{Job, NewPart};
use axum::http::StatusCode;
use edgetrace_proto::point_from_vec3;
use nalgebra::Point3;
use serde_json::json;

/// Neighbouring parts run on past their cut by this much, metres, so their edges overlap.
pub const OVERLAP_M: f64 = 0.03;

fn point(p: &[f64]) -> Point3<f64> {
    Point3::new(p[0], p[1], p[2])
}

/// Plans the job over `cells` for `region` and stores it with its parts.
pub async fn create(
    state: &AppState,
    region: &Region,
    cells: &Cells,
    mode: &str,
) -> Result<Job, ApiError> {
    let alive = state.runner.cells().await.map_err(ApiError::internal)?;
    let candidates: Vec<String> = match cells {
        Cells::Any => alive
            .iter()
            .filter(|(_, services)| {
                CELL_SERVICES
                    .iter()
                    .all(|s| services.iter().any(|u| u == s))
            })
            .map(|(cell, _)| cell.clone())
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
        return Err(ApiError::field(
            StatusCode::CONFLICT,
            "cell",
            "no cell on the bus is ready to take a job",
        ));
    }
    let mut asks = tokio::task::JoinSet::new();
    for cell in &candidates {
        let (runner, cell) = (state.runner.clone(), cell.clone());
        asks.spawn(async move { (cell.clone(), runner.cell_info(&cell).await) });
    }
    let mut reaches = Vec::new();
    while let Some(answer) = asks.join_next().await {
        let (cell, info) = answer.map_err(ApiError::internal)?;
        match info {
            Ok(info) => reaches.push(CellReach {
                cell,
                shoulder: info
                    .shoulder_world
                    .as_ref()
                    .map(point_from_vec3)
                    .unwrap_or_else(Point3::origin),
                edge_reach_m: info.edge_reach_m,
                travel_m: if info.mobile { info.travel_m } else { 0.0 },
            }),
            // Any: a cell that does not answer is left out; asked for by name: an error.
            Err(e) if matches!(cells, Cells::Listed(_)) => {
                return Err(ApiError::field(
                    StatusCode::CONFLICT,
                    "cells",
                    e.to_string(),
                ));
            }
            Err(e) => tracing::warn!("{e}; left out of the fleet job"),
        }
    }
    reaches.sort_by(|a, b| a.cell.cmp(&b.cell));
    let (start, end) = (point(&region.start), point(&region.end));
    let unprocessable =
        |field, e: String| ApiError::field(StatusCode::UNPROCESSABLE_ENTITY, field, e);
    if matches!(cells, Cells::Listed(_)) {
        let unreached = split::unreached(&start, &end, &reaches);
        if !unreached.is_empty() {
            return Err(unprocessable(
                "cells",
                format!("cells {} reach no part of the region", unreached.join(", ")),
            ));
        }
    }
    let plan = split::split(&start, &end, &reaches, OVERLAP_M)
        .map_err(|e| unprocessable("region", e.to_string()))?;
    let parts: Vec<NewPart> = plan
        .parts
        .iter()
        .map(|p| NewPart {
            cell: p.cell.clone(),
            plan: json!({
                "start": [p.start.x, p.start.y, p.start.z],
                "end": [p.end.x, p.end.y, p.end.z],
                "from_m": p.from_m,
                "to_m": p.to_m,
            }),
        })
        .collect();
    let label: Vec<&str> = parts.iter().map(|p| p.cell.as_str()).collect();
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
    state
        .store
        .create_fleet(&label.join(","), mode, &fleet_plan, &parts)
        .map_err(ApiError::internal)
}
