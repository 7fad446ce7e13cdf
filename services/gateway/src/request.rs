//! A job request, `POST /v1/jobs`: its JSON body read once into a typed [`JobSpec`] (cells as
//! [`CellId`], the proto's [`TraceMode`], a cell job or a region to split among cells), every
//! error naming the field at fault. [`JobRequest`] is the body as the OpenAPI document shows it.

use crate::error::ApiError;
use crate::job::{TraceMode, TraceModeName};
use axum::http::StatusCode;
use edgetrace_bus::CellId;
use serde::Serialize;
use serde_json::Value;
use utoipa::ToSchema;

/// In `cell` with a region: every ready cell.
pub const ANY_CELL: &str = "any";

/// A job request: `POST /v1/jobs`. Either one cell and no region (the cell traces the edge it
/// sees), or a region and the cells to split it among: `cell` (one; "any" for every ready
/// cell) or `cells` (a list).
#[derive(ToSchema)]
#[schema(example = json!({"cell": "cell-1", "mode": "acute"}))]
pub struct JobRequest {
    /// The cell to trace on: 1-64 characters from a-z, A-Z, 0-9, '-' and '_'. With a region,
    /// "any" splits the edge among every ready cell.
    #[schema(pattern = "^[A-Za-z0-9_-]{1,64}$", min_length = 1, max_length = 64)]
    pub cell: Option<String>,
    /// With a region instead of `cell`: the cells to split the edge among.
    #[schema(min_items = 1, max_items = 64)]
    pub cells: Option<Vec<String>>,
    /// The edge's approximate start and end, world frame: the job is split among the cells by
    /// reach and its parts stitched into one edge.
    pub region: Option<Region>,
    /// The trace mode; "acute" when left out.
    #[schema(required = false, value_type = TraceModeName)]
    pub mode: TraceMode,
}

/// What a request asks for, checked.
#[derive(Debug, Clone, PartialEq)]
pub struct JobSpec {
    pub mode: TraceMode,
    pub placement: Placement,
}

/// Where a requested job runs.
#[derive(Debug, Clone, PartialEq)]
pub enum Placement {
    /// On this cell, tracing the edge it sees.
    Cell(CellId),
    /// The edge within `region`, split among `cells`.
    Fleet { region: Region, cells: Cells },
}

/// The part of the workpiece a fleet job traces: the edge's approximate start and end points,
/// world frame, metres.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
#[schema(example = json!({"start": [0.0, -1.5, 0.1], "end": [0.0, 1.5, 0.1]}))]
pub struct Region {
    #[schema(min_items = 3, max_items = 3)]
    pub start: Vec<f64>,
    #[schema(min_items = 3, max_items = 3)]
    pub end: Vec<f64>,
}

/// Where a region job runs.
#[derive(Debug, Clone, PartialEq)]
pub enum Cells {
    /// Every cell ready now.
    Any,
    /// These cells.
    Listed(Vec<CellId>),
}

fn bad(field: &'static str, message: impl Into<String>) -> ApiError {
    ApiError::field(StatusCode::BAD_REQUEST, field, message)
}

/// A region's corner: three finite numbers.
fn parse_point(value: &Value, what: &str) -> Result<Vec<f64>, ApiError> {
    let numbers: Option<Vec<f64>> = value
        .as_array()
        .filter(|a| a.len() == 3)
        .and_then(|a| a.iter().map(Value::as_f64).collect());
    match numbers {
        Some(p) if p.iter().all(|x| x.is_finite()) => Ok(p),
        _ => Err(bad(
            "region",
            format!("region.{what} must be [x, y, z]: three finite numbers, metres"),
        )),
    }
}

fn parse_region(value: &Value) -> Result<Region, ApiError> {
    let object = value.as_object().ok_or_else(|| {
        bad(
            "region",
            "region must be an object {\"start\": [x, y, z], \"end\": [x, y, z]}",
        )
    })?;
    if let Some(unknown) = object
        .keys()
        .find(|k| !["start", "end"].contains(&k.as_str()))
    {
        return Err(bad(
            "region",
            format!("unknown field region.{unknown}; a region has \"start\" and \"end\""),
        ));
    }
    let corner = |what: &str| {
        let value = object
            .get(what)
            .ok_or_else(|| bad("region", format!("region.{what} is required")))?;
        parse_point(value, what)
    };
    Ok(Region {
        start: corner("start")?,
        end: corner("end")?,
    })
}

/// A cell's name, or a 400 naming `field`.
fn cell_id(field: &'static str, name: &str) -> Result<CellId, ApiError> {
    name.parse()
        .map_err(|e: edgetrace_bus::keys::InvalidName| bad(field, e.to_string()))
}

fn parse_cells(value: &Value) -> Result<Vec<CellId>, ApiError> {
    match value {
        Value::Array(list) if !list.is_empty() && list.len() <= 64 => list
            .iter()
            .map(|c| match c {
                Value::String(c) => cell_id("cells", c),
                _ => Err(bad("cells", "cells must be a list of cell names")),
            })
            .collect(),
        _ => Err(bad("cells", "cells must be a list of 1 to 64 cell names")),
    }
}

fn parse_mode(value: Option<&Value>) -> Result<TraceMode, ApiError> {
    match value {
        None => Ok(TraceMode::Acute),
        Some(Value::String(mode)) => TraceMode::parse(mode).map_err(|_| {
            let supported: Vec<&str> = TraceMode::ALL.iter().map(|m| m.name()).collect();
            ApiError::field(
                StatusCode::UNPROCESSABLE_ENTITY,
                "mode",
                format!(
                    "mode {mode:?} is not supported; supported: {}",
                    supported.join(", ")
                ),
            )
        }),
        Some(_) => Err(bad("mode", "mode must be a string")),
    }
}

/// Checks a job request body, naming the first field at fault.
pub fn parse_job_request(body: &[u8]) -> Result<JobSpec, ApiError> {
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
        .find(|k| !["cell", "cells", "region", "mode"].contains(&k.as_str()))
    {
        return Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            format!(
                "unknown field {unknown:?}; a job has \"cell\" or \"cells\", \"region\" and \"mode\""
            ),
        ));
    }
    let region = object.get("region").map(parse_region).transpose()?;
    let cell = match object.get("cell") {
        Some(Value::String(cell)) => Some(cell.as_str()),
        Some(_) => return Err(bad("cell", "cell must be a string")),
        None => None,
    };
    let cells = object.get("cells").map(parse_cells).transpose()?;
    let placement = match (cell, cells, region) {
        (Some(_), Some(_), _) => return Err(bad("cells", "give either cell or cells, not both")),
        (_, Some(_), None) => {
            return Err(bad(
                "region",
                "a job over cells needs a region: {\"start\": [x, y, z], \"end\": [x, y, z]}",
            ));
        }
        (None, None, None) => return Err(bad("cell", "cell is required")),
        (Some(cell), None, None) => Placement::Cell(cell_id("cell", cell)?),
        (Some(ANY_CELL), None, Some(region)) | (None, None, Some(region)) => Placement::Fleet {
            region,
            cells: Cells::Any,
        },
        (Some(cell), None, Some(region)) => Placement::Fleet {
            region,
            cells: Cells::Listed(vec![cell_id("cell", cell)?]),
        },
        (None, Some(list), Some(region)) => Placement::Fleet {
            region,
            cells: Cells::Listed(list),
        },
    };
    Ok(JobSpec {
        mode: parse_mode(object.get("mode"))?,
        placement,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn error_of(body: &str) -> (StatusCode, Option<&'static str>, String) {
        let e = parse_job_request(body.as_bytes()).unwrap_err();
        (e.status(), e.field_name(), e.message().to_string())
    }

    fn cell(name: &str) -> CellId {
        name.parse().unwrap()
    }

    #[test]
    fn accepts_a_good_request_and_defaults_the_mode() {
        assert_eq!(
            parse_job_request(br#"{"cell": "cell-1"}"#).unwrap(),
            JobSpec {
                mode: TraceMode::Acute,
                placement: Placement::Cell(cell("cell-1")),
            }
        );
        assert_eq!(
            parse_job_request(br#"{"cell": "c", "mode": "obtuse"}"#)
                .unwrap()
                .mode,
            TraceMode::Obtuse
        );
    }

    #[test]
    fn a_region_job_names_its_cells_a_list_or_any() {
        let region = r#""region": {"start": [0, -1.5, 0.1], "end": [0, 1.5, 0.1]}"#;
        let parse = |body: String| parse_job_request(body.as_bytes()).unwrap().placement;
        let fleet = |placement| match placement {
            Placement::Fleet { region, cells } => (region, cells),
            other => panic!("not a fleet job: {other:?}"),
        };
        let (r, cells) = fleet(parse(format!(r#"{{"cell": "any", {region}}}"#)));
        assert_eq!(cells, Cells::Any);
        assert_eq!((r.start.clone(), r.end[1]), (vec![0.0, -1.5, 0.1], 1.5));
        let listed = fleet(parse(format!(r#"{{"cells": ["a", "b"], {region}}}"#)));
        assert_eq!(listed.1, Cells::Listed(vec![cell("a"), cell("b")]));
        let one = fleet(parse(format!(r#"{{"cell": "a", {region}}}"#)));
        assert_eq!(one.1, Cells::Listed(vec![cell("a")]));
        assert_eq!(fleet(parse(format!(r#"{{{region}}}"#))).1, Cells::Any);
        // Without a region, a cell job as before, even on a cell called "any".
        assert_eq!(
            parse(r#"{"cell": "any"}"#.into()),
            Placement::Cell(cell("any"))
        );
    }

    #[test]
    fn bad_region_requests_name_the_field() {
        let region = r#""region": {"start": [0, 0, 0], "end": [1, 0, 0]}"#;
        assert_eq!(error_of(r#"{"cells": ["a"]}"#).1, Some("region"));
        assert_eq!(
            error_of(&format!(r#"{{"cell": "a", "cells": ["b"], {region}}}"#)).1,
            Some("cells")
        );
        assert_eq!(
            error_of(&format!(r#"{{"cells": [], {region}}}"#)).1,
            Some("cells")
        );
        assert_eq!(
            error_of(&format!(r#"{{"cells": ["a/b"], {region}}}"#)).1,
            Some("cells")
        );
        assert_eq!(
            error_of(&format!(r#"{{"cells": "a", {region}}}"#)).1,
            Some("cells")
        );
        for bad in [
            r#"{"cell": "a", "region": [0, 0, 0]}"#,
            r#"{"cell": "a", "region": {"start": [0, 0], "end": [1, 0, 0]}}"#,
            r#"{"cell": "a", "region": {"start": [0, 0, "x"], "end": [1, 0, 0]}}"#,
            r#"{"cell": "a", "region": {"start": [0, 0, 0]}}"#,
            r#"{"cell": "a", "region": {"start": [0, 0, 0], "end": [1, 0, 0], "via": 1}}"#,
        ] {
            let (status, field, message) = error_of(bad);
            assert_eq!(
                (status, field),
                (StatusCode::BAD_REQUEST, Some("region")),
                "{bad}"
            );
            assert!(message.contains("region"), "{message}");
        }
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
