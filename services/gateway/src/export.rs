//! A job's traced points as downloadable files: CSV (one `x_m,y_m,z_m` row per point) and ASCII
//! PLY (a vertex list any point-cloud viewer opens). Points are in the world frame, metres, in
//! trace order.

use serde_json::Value;
use std::fmt::Write;

/// Why a job has no points to export.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NoPoints {
    #[error("the job has no result yet")]
    NoResult,
    #[error("the job's result has no traced points")]
    NoTracedPoints,
    #[error("traced point {index} is not [x, y, z]: {point}")]
    BadPoint { index: usize, point: String },
}

/// The traced points of a job's `result`, or why there are none to export.
pub fn traced_points(result: Option<&Value>) -> Result<Vec<[f64; 3]>, NoPoints> {
    let result = result.ok_or(NoPoints::NoResult)?;
    let points = result["traced_points_world"]
        .as_array()
        .ok_or(NoPoints::NoTracedPoints)?;
    points
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let xyz: Option<Vec<f64>> = p
                .as_array()
                .map(|a| a.iter().filter_map(Value::as_f64).collect());
            match xyz.as_deref() {
                Some(&[x, y, z]) => Ok([x, y, z]),
                _ => Err(NoPoints::BadPoint {
                    index: i,
                    point: p.to_string(),
                }),
            }
        })
        .collect()
}

pub fn to_csv(points: &[[f64; 3]]) -> String {
    let mut out = String::from("x_m,y_m,z_m\n");
    for [x, y, z] in points {
        let _ = writeln!(out, "{x},{y},{z}");
    }
    out
}

pub fn to_ply(points: &[[f64; 3]]) -> String {
    let mut out = format!(
        "ply\nformat ascii 1.0\ncomment edgetrace traced edge, world frame, metres\n\
         element vertex {}\nproperty double x\nproperty double y\nproperty double z\nend_header\n",
        points.len()
    );
    for [x, y, z] in points {
        let _ = writeln!(out, "{x} {y} {z}");
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn points_round_trip_through_both_formats() {
        let result = json!({ "traced_points_world": [[0.5, -0.25, 0.125], [0.5, -0.2, 0.13]] });
        let points = traced_points(Some(&result)).unwrap();
        let csv = to_csv(&points);
        let rows: Vec<Vec<f64>> = csv
            .lines()
            .skip(1)
            .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
            .collect();
        assert_eq!(rows, vec![vec![0.5, -0.25, 0.125], vec![0.5, -0.2, 0.13]]);
        let ply = to_ply(&points);
        let (head, body) = ply.split_once("end_header\n").unwrap();
        assert!(head.contains("element vertex 2"));
        let first: Vec<f64> = body
            .lines()
            .next()
            .unwrap()
            .split(' ')
            .map(|v| v.parse().unwrap())
            .collect();
        assert_eq!(first, vec![0.5, -0.25, 0.125]);
    }

    #[test]
    fn a_job_without_points_says_why() {
        assert_eq!(traced_points(None), Err(NoPoints::NoResult));
        assert_eq!(
            traced_points(Some(&json!({}))),
            Err(NoPoints::NoTracedPoints)
        );
        let bad = json!({ "traced_points_world": [[1.0, 2.0]] });
        let e = traced_points(Some(&bad)).unwrap_err().to_string();
        assert!(e.contains("point 0") && e.contains("[1.0,2.0]"), "{e}");
    }
}
