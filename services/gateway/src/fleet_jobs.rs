//! Following a fleet job through its parts. The parts are ordinary cell jobs the runner
//! dispatches (a busy cell queues its part); this module decides what the fleet job shows from
//! what its parts show: running once a part runs, progress summed over the parts, and when every
//! part has ended, one result: the parts' world-frame edges stitched into one ordered polyline
//! ([`crate::stitch`]), the gaps, accuracy overall against the region's ground truth and per cell
//! against the stretch of its own cell's truth it was given. Cells may share one workpiece or
//! each have their own (end to end, as in the compose stack): the region's truth is the parts'
//! distinct truths joined in order along the region. A part cancelled (by a cancel or an e-stop)
//! cancels the rest. Everything is read from the store each time, so after a gateway restart a
//! fleet job simply carries on.

use crate::report::{self, COVERAGE_TOLERANCE_M};
use crate::stitch;
use crate::store::{Job, JobState};
use nalgebra::Point3;
use serde_json::{Value, json};

/// Consecutive stitched points farther apart than this are a gap, metres: a gap narrower than
/// twice the coverage tolerance still leaves the true edge covered.
pub const GAP_TOLERANCE_M: f64 = 2.0 * COVERAGE_TOLERANCE_M;

/// A point `[x, y, z]` in JSON, if it is one.
pub fn point_of(value: &Value) -> Option<Point3<f64>> {
    let a = value.as_array()?;
    match a.as_slice() {
        [x, y, z] => Some(Point3::new(x.as_f64()?, y.as_f64()?, z.as_f64()?)),
        _ => None,
    }
}

fn points_of(value: &Value) -> Vec<Point3<f64>> {
    value
        .as_array()
        .map(|a| a.iter().filter_map(point_of).collect())
        .unwrap_or_default()
}

fn json_points(points: &[Point3<f64>]) -> Value {
    json!(points.iter().map(|p| [p.x, p.y, p.z]).collect::<Vec<_>>())
}

/// What the fleet job's state should be now that its parts are as they are: `None` while it
/// stays as it is.
pub fn next_state(current: JobState, parts: &[Job]) -> Option<JobState> {
    if parts.iter().all(|p| p.state.is_terminal()) {
        let state = if parts.iter().any(|p| p.state == JobState::Cancelled) {
            JobState::Cancelled
        } else if parts.iter().all(|p| p.state == JobState::Succeeded) {
            JobState::Succeeded
        } else {
            JobState::Failed
        };
        return Some(state);
    }
    (current == JobState::Queued && parts.iter().any(|p| p.state != JobState::Queued))
        .then_some(JobState::Running)
}

/// The parts still to stop because one was cancelled: those not yet ended.
pub fn to_cancel(parts: &[Job]) -> Vec<&Job> {
    if parts.iter().any(|p| p.state == JobState::Cancelled) {
        parts.iter().filter(|p| !p.state.is_terminal()).collect()
    } else {
        Vec::new()
    }
}

/// The fleet job's progress: each part's phase and fraction, and overall the traced length
/// summed and the fraction averaged over the parts (an ended part counts as done).
pub fn progress(parts: &[Job]) -> Value {
    let fraction = |p: &Job| -> f64 {
        if p.state.is_terminal() {
            1.0
        } else {
            p.progress
                .as_ref()
                .and_then(|v| v["fraction"].as_f64())
                .unwrap_or(0.0)
        }
    };
    let traced: f64 = parts
        .iter()
        .filter_map(|p| p.progress.as_ref()?["traced_length_m"].as_f64())
        .sum();
    let running = parts
        .iter()
        .filter(|p| p.state == JobState::Running)
        .count();
    json!({
        "phase": if running > 0 { "tracing" } else { "queued" },
        "fraction": parts.iter().map(fraction).sum::<f64>() / parts.len().max(1) as f64,
        "traced_length_m": traced,
        "message": format!("{running} of {} parts running", parts.len()),
        "parts": parts.iter().map(|p| json!({
            "job": p.id,
            "cell": p.target.label(),
            "state": p.state,
            "fraction": fraction(p),
        })).collect::<Vec<_>>(),
    })
}

/// The part of `truth` between `from_m` and `to_m` along the line from `start` to `end`.
fn truth_between(
    truth: &[Point3<f64>],
    start: &Point3<f64>,
    end: &Point3<f64>,
    from_m: f64,
    to_m: f64,
) -> Vec<Point3<f64>> {
    let u = (end - start).normalize();
    truth
        .iter()
        .filter(|p| {
            let s = (*p - start).dot(&u);
            s >= from_m && s <= to_m
        })
        .copied()
        .collect()
}

/// The true edge of the region from start to end: the parts' distinct truths (an empty one is
/// none), each ordered from start to end, joined in the order they begin along the region.
/// Parts of one workpiece all send the same truth, which counts once.
fn region_truth(
    start: &Point3<f64>,
    end: &Point3<f64>,
    truths: &[Vec<Point3<f64>>],
) -> Option<Vec<Point3<f64>>> {
    let u = (end - start).normalize();
    let along = |p: &Point3<f64>| (p - start).dot(&u);
    let mut distinct: Vec<Vec<Point3<f64>>> = Vec::new();
    for truth in truths {
        let (Some(first), Some(last)) = (truth.first(), truth.last()) else {
            continue;
        };
        let mut truth = truth.clone();
        if along(first) > along(last) {
            truth.reverse();
        }
        if !distinct.contains(&truth) {
            distinct.push(truth);
        }
    }
    distinct.sort_by(|a, b| along(&a[0]).total_cmp(&along(&b[0])));
    (!distinct.is_empty()).then(|| distinct.concat())
}

/// The fleet job's result once every part has ended: the stitched edge, its gaps, accuracy
/// overall and per cell, and the parts' figures summed (or the longest time).
pub fn result(plan: &Value, parts: &[Job]) -> Value {
    let region = &plan["region"];
    let (Some(start), Some(end)) = (point_of(&region["start"]), point_of(&region["end"])) else {
        return json!({"success": false, "reason": "the fleet job's plan has no region"});
    };
    let results: Vec<Option<&Value>> = parts.iter().map(|p| p.result.as_ref()).collect();
    let traces: Vec<Vec<Point3<f64>>> = results
        .iter()
        .map(|r| r.map_or_else(Vec::new, |r| points_of(&r["traced_points_world"])))
        .collect();
    let stitched = stitch::stitch(&start, &end, &traces, GAP_TOLERANCE_M);
    let truths: Vec<Vec<Point3<f64>>> = results
        .iter()
        .map(|r| r.map_or_else(Vec::new, |r| points_of(&r["ground_truth_world"])))
        .collect();
    let truth = region_truth(&start, &end, &truths);
    let score = |traced: &[Point3<f64>], truth: &[Point3<f64>]| -> Value {
        let truth = edgetrace_proto::v1::GroundTruth {
            edge_world: truth.iter().map(edgetrace_proto::vec3_from_point).collect(),
            ..Default::default()
        };
        report::accuracy(traced, &truth).unwrap_or_else(|e| json!({ "error": e.to_string() }))
    };
    // The stitched edge joined as one polyline would cover its gaps with straight lines: its
    // coverage is the sum over the stretches between gaps (their tolerance bands cannot meet
    // across a gap, which is wider than both).
    let score_with_gaps = |truth: &[Point3<f64>]| -> Value {
        let mut overall = score(&stitched.points, truth);
        if overall["coverage"].is_number() {
            let mut runs: Vec<&[Point3<f64>]> = Vec::new();
            let mut from = 0;
            for i in 1..stitched.points.len() {
                if (stitched.points[i] - stitched.points[i - 1]).norm() > GAP_TOLERANCE_M {
                    runs.push(&stitched.points[from..i]);
                    from = i;
                }
            }
            runs.push(&stitched.points[from..]);
            let covered: f64 = runs
                .iter()
                .filter_map(|run| score(run, truth)["coverage"].as_f64())
                .sum();
            overall["coverage"] = json!(covered.min(1.0));
        }
        overall
    };
    let planned: Vec<&Value> = plan["parts"]
        .as_array()
        .map(|a| a.iter().collect())
        .unwrap_or_default();
    let cells: Vec<Value> = parts
        .iter()
        .zip(&traces)
        .zip(&truths)
        .map(|((part, traced), own_truth)| {
            let stretch = planned.iter().find(|p| p["job"] == part.id.as_str());
            let from_m = stretch.and_then(|p| p["from_m"].as_f64());
            let to_m = stretch.and_then(|p| p["to_m"].as_f64());
            // The part's own cell's truth; the region's when its cell sent none.
            let cell_truth = if own_truth.is_empty() {
                truth.as_deref()
            } else {
                Some(own_truth.as_slice())
            };
            let accuracy = match (cell_truth, from_m, to_m) {
                (Some(truth), Some(from), Some(to)) => {
                    score(traced, &truth_between(truth, &start, &end, from, to))
                }
                _ => Value::Null,
            };
            json!({
                "cell": part.target.label(),
                "job": part.id,
                "state": part.state,
                "error": part.error,
                "from_m": from_m,
                "to_m": to_m,
                "points": traced.len(),
                "accuracy": accuracy,
            })
        })
        .collect();
    let sum = |key: &str| -> u64 {
        results
            .iter()
            .flatten()
            .filter_map(|r| r[key].as_u64())
            .sum()
    };
    let longest = |key: &str| -> f64 {
        results
            .iter()
            .flatten()
            .filter_map(|r| r["timing"][key].as_f64())
            .fold(0.0, f64::max)
    };
    let success = parts.iter().all(|p| p.state == JobState::Succeeded);
    json!({
        "success": success,
        "reason": parts.iter().filter_map(|p| p.error.as_ref().map(|e| format!("{}: {e}", p.target.label()))).collect::<Vec<_>>().join("; "),
        "points": stitched.points.len(),
        "traced_points_world": json_points(&stitched.points),
        "ground_truth_world": truth.as_deref().map(json_points),
        "scene": results.iter().flatten().find_map(|r| r["scene"].as_str()),
        "accuracy": match &truth {
            Some(truth) => score_with_gaps(truth),
            None => Value::Null,
        },
        "gaps": stitched.gaps.iter().map(|g| json!({
            "from": [g.from.x, g.from.y, g.from.z],
            "to": [g.to.x, g.to.y, g.to.z],
            "length_m": g.length_m,
        })).collect::<Vec<_>>(),
        "gap_tolerance_mm": GAP_TOLERANCE_M * 1e3,
        "planned_gaps": plan["planned_gaps"].clone(),
        "cells": cells,
        "timing": { "total_time_s": longest("total_time_s") },
        "observations": sum("observations"),
        "limit_violations": sum("limit_violations"),
        "base_moves": sum("base_moves"),
        "max_tool_tilt_deg": results
            .iter()
            .flatten()
            .filter_map(|r| r["max_tool_tilt_deg"].as_f64())
            .fold(0.0, f64::max),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn part(cell: &str, state: JobState, traced: &[[f64; 3]], truth: &[[f64; 3]]) -> Job {
        Job {
            id: format!("job-{cell}"),
            target: crate::job::Target::Cell(cell.parse().unwrap()),
            mode: crate::job::TraceMode::Acute,
            state,
            created_ms: 0,
            updated_ms: 0,
            progress: Some(json!({"fraction": 0.5, "traced_length_m": 0.25})),
            result: Some(json!({
                "traced_points_world": traced,
                "ground_truth_world": truth,
                "observations": 3,
                "timing": {"total_time_s": 10.0},
            })),
            error: None,
            parent: Some("fleet".into()),
            plan: None,
        }
    }

    fn line(from: f64, to: f64, z: f64) -> Vec<[f64; 3]> {
        let n = ((to - from) / 0.002).round() as usize;
        (0..=n)
            .map(|i| [from + (to - from) * i as f64 / n as f64, 0.0, z])
            .collect()
    }

    fn plan() -> Value {
        json!({
            "region": {"start": [0.0, 0.0, 0.0], "end": [2.0, 0.0, 0.0]},
            "parts": [
                {"job": "job-a", "from_m": 0.0, "to_m": 1.05},
                {"job": "job-b", "from_m": 0.95, "to_m": 2.0},
            ],
        })
    }

    #[test]
    fn the_stitched_result_scores_overall_and_per_cell_against_the_truth() {
        let truth = line(0.0, 2.0, 0.0);
        // Cell a traces 1 mm high, cell b 3 mm high, overlapping by 0.1 m.
        let mut parts = [
            part("a", JobState::Succeeded, &line(0.0, 1.05, 0.001), &truth),
            part("b", JobState::Succeeded, &line(0.95, 2.0, 0.003), &truth),
        ];
        for (p, tilt) in parts.iter_mut().zip([1.5, 0.5]) {
            p.result.as_mut().unwrap()["max_tool_tilt_deg"] = json!(tilt);
        }
        let r = result(&plan(), &parts);
        assert_eq!(r["success"], true);
        assert_eq!(r["max_tool_tilt_deg"], 1.5, "the largest of the cells'");
        assert!(r["gaps"].as_array().unwrap().is_empty());
        assert!(r["accuracy"]["coverage"].as_f64().unwrap() > 0.99);
        // Half the stitched points at 1 mm and half at 3 mm: RMS sqrt(5) mm.
        let rms = r["accuracy"]["rms_mm"].as_f64().unwrap();
        assert!((rms - 5f64.sqrt()).abs() < 0.05, "{rms}");
        let a = &r["cells"][0]["accuracy"];
        assert!((a["rms_mm"].as_f64().unwrap() - 1.0).abs() < 1e-6);
        // Coverage per cell is of the stretch it was given, not of the whole edge.
        assert!(a["coverage"].as_f64().unwrap() > 0.99);
        let b = &r["cells"][1]["accuracy"];
        assert!((b["rms_mm"].as_f64().unwrap() - 3.0).abs() < 1e-6);
        assert_eq!(r["observations"], 6);
    }

    #[test]
    fn cells_with_a_workpiece_each_are_scored_against_their_own_truths_joined() {
        // Two workpieces end to end along x, each cell's camera sending only its own truth (the
        // second's running backwards): each cell traces its own workpiece 1 mm high.
        let first = line(0.0, 1.0, 0.0);
        let mut second = line(1.0, 2.0, 0.0);
        second.reverse();
        let parts = [
            part("a", JobState::Succeeded, &line(0.0, 1.0, 0.001), &first),
            part("b", JobState::Succeeded, &line(1.0, 2.0, 0.001), &second),
        ];
        let r = result(&plan(), &parts);
        let rms = r["accuracy"]["rms_mm"].as_f64().unwrap();
        assert!((rms - 1.0).abs() < 1e-6, "overall RMS {rms} mm");
        assert!(r["accuracy"]["coverage"].as_f64().unwrap() > 0.99);
        for cell in 0..2 {
            let a = &r["cells"][cell]["accuracy"];
            assert!(
                (a["rms_mm"].as_f64().unwrap() - 1.0).abs() < 1e-6,
                "cell {cell}: {a}"
            );
            assert!(a["coverage"].as_f64().unwrap() > 0.99, "cell {cell}: {a}");
        }
        assert_eq!(
            r["ground_truth_world"].as_array().unwrap().len(),
            first.len() + second.len()
        );
    }

    #[test]
    fn a_failed_part_leaves_a_gap_and_fails_the_job() {
        let truth = line(0.0, 2.0, 0.0);
        let mut b = part("b", JobState::Failed, &line(1.5, 2.0, 0.0), &truth);
        b.error = Some("lost the edge".into());
        let parts = [
            part("a", JobState::Succeeded, &line(0.0, 1.05, 0.0), &truth),
            b,
        ];
        assert_eq!(
            next_state(JobState::Running, &parts),
            Some(JobState::Failed)
        );
        let r = result(&plan(), &parts);
        assert_eq!(r["success"], false);
        assert!(r["reason"].as_str().unwrap().contains("b: lost the edge"));
        let gap = &r["gaps"][0];
        assert!((gap["length_m"].as_f64().unwrap() - 0.45).abs() < 1e-9);
        assert!(r["accuracy"]["coverage"].as_f64().unwrap() < 0.8);
    }

    #[test]
    fn the_state_follows_the_parts_and_a_cancel_reaches_every_part() {
        let queued = part("a", JobState::Queued, &[], &[]);
        let running = part("b", JobState::Running, &[], &[]);
        let cancelled = part("c", JobState::Cancelled, &[], &[]);
        let done = part("d", JobState::Succeeded, &[], &[]);
        assert_eq!(
            next_state(JobState::Queued, std::slice::from_ref(&queued)),
            None
        );
        assert_eq!(
            next_state(JobState::Queued, &[queued.clone(), running.clone()]),
            Some(JobState::Running)
        );
        assert_eq!(
            next_state(JobState::Running, &[queued.clone(), running.clone()]),
            None
        );
        assert_eq!(
            next_state(JobState::Running, &[cancelled.clone(), done.clone()]),
            Some(JobState::Cancelled)
        );
        let all = [queued, running, cancelled, done];
        let stop: Vec<String> = to_cancel(&all).iter().map(|p| p.target.label()).collect();
        assert_eq!(stop, ["a", "b"]);
        assert!(to_cancel(&all[..2]).is_empty());
        let p = progress(&all);
        assert!((p["fraction"].as_f64().unwrap() - (0.5 + 0.5 + 1.0 + 1.0) / 4.0).abs() < 1e-12);
    }
}
