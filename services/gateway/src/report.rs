//! What a finished job reports: the traced points in world frame, accuracy against the scene's
//! ground truth when the scene has one, and timing. RMS and max are the distances of the traced
//! edge points (tool points less the stand-off) to the true edge; coverage is the fraction of
//! the true edge's length within [`COVERAGE_TOLERANCE_M`] of the traced path. Beside the speed
//! achieved, the bound of the traced path (the fastest its joints allow) and what holds it.

use edgetrace_proto::point_from_vec3;
use edgetrace_proto::v1::{GroundTruth, SpeedBound, TraceResult, Uncertainty};
use nalgebra::Point3;
use serde_json::{Value, json};

/// A true edge point counts as covered when the traced path passes this close, metres.
pub const COVERAGE_TOLERANCE_M: f64 = 0.005;

/// Accuracy of a trace against the truth, or why it cannot be scored (e.g. nothing traced).
pub fn accuracy(
    traced: &[Point3<f64>],
    truth: &GroundTruth,
) -> Result<Value, edgetrace_accuracy::AccuracyError> {
    let truth: Vec<Point3<f64>> = truth.edge_world.iter().map(point_from_vec3).collect();
    let a = edgetrace_accuracy::accuracy(traced, &truth, COVERAGE_TOLERANCE_M)?;
    Ok(json!({
        "rms_mm": a.rms_mm,
        "max_mm": a.max_mm,
        "coverage": a.coverage,
        "points": a.points,
        "coverage_tolerance_mm": COVERAGE_TOLERANCE_M * 1e3,
    }))
}

/// The `result` object of a job.
pub fn result_json(result: &TraceResult, truth: Option<&GroundTruth>) -> Value {
    let traced: Vec<Point3<f64>> = result.traced_world.iter().map(point_from_vec3).collect();
    let accuracy = match truth {
        None => Value::Null,
        Some(truth) => {
            accuracy(&traced, truth).unwrap_or_else(|e| json!({ "error": e.to_string() }))
        }
    };
    json!({
        "success": result.success,
        "reason": result.reason,
        "points": traced.len(),
        "traced_points_world": traced.iter().map(|p| [p.x, p.y, p.z]).collect::<Vec<_>>(),
        "ground_truth_world": truth.map(|t| t.edge_world.iter().map(|p| [p.x, p.y, p.z]).collect::<Vec<_>>()),
        "scene": truth.map(|t| t.scene.clone()),
        "accuracy": accuracy,
        "timing": {
            "time_to_first_motion_s": result.time_to_first_motion_s,
            "time_to_edge_motion_s": result.time_to_edge_motion_s,
            "total_time_s": result.total_time_s,
        },
        "observations": result.observations,
        "rejected_commands": result.rejected_commands,
        "limit_violations": result.limit_violations,
        "tool_speed_mm_s": result.tool_speed_m_s * 1e3,
        "base_moves": result.base_moves,
        "max_tool_tilt_deg": result.max_tool_tilt_deg,
        "mean_tool_axis_off_normal_deg": result.mean_tool_axis_off_normal_deg,
        "still_along_edge_s": result.still_along_edge_s,
        "speed_bound": result.speed_bound.as_ref().map(speed_bound_json),
        "uncertainty": result.uncertainty.as_ref().map(uncertainty_json),
    })
}

/// The job's estimate of its own error (no ground truth needed) and what to check.
fn uncertainty_json(u: &Uncertainty) -> Value {
    json!({
        "estimated_rms_mm": u.estimated_rms_mm,
        "view_rms_mm": u.view_rms_mm,
        "mean_views": u.mean_views,
        "views_term_mm": u.views_term_mm,
        "calibration_mm": u.calibration_mm,
        "warnings": u.warnings,
    })
}

/// The joint-limited bound of the traced path: its time and tool speed, what holds it for how
/// long, and where; and the path's time at the speed asked against the trace's own time along
/// the edge (what looking ahead, the joins and the stops cost).
fn speed_bound_json(bound: &SpeedBound) -> Value {
    json!({
        "trace_s": bound.trace_s,
        "tool_speed_mm_s": bound.tool_speed_m_s * 1e3,
        "asked_trace_s": bound.asked_trace_s,
        "edge_s": bound.edge_s,
        "lost_s": bound.edge_s - bound.asked_trace_s,
        "limits": bound.limits.iter().map(|l| json!({
            "limit": l.limit,
            "time_s": l.time_s,
            "share": if bound.trace_s > 0.0 { l.time_s / bound.trace_s } else { 0.0 },
        })).collect::<Vec<_>>(),
        "stretches": bound.stretches.iter().map(|s| json!({
            "limit": s.limit,
            "from_m": s.from_m,
            "to_m": s.to_m,
        })).collect::<Vec<_>>(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use edgetrace_proto::v1::{LimitShare, LimitStretch, Vec3};

    fn line(offset_z: f64) -> Vec<Vec3> {
        (0..=100)
            .map(|i| Vec3 {
                x: 0.5,
                y: 0.3 - i as f64 * 0.006,
                z: 0.2 + offset_z,
            })
            .collect()
    }

    #[test]
    fn scores_a_trace_against_the_truth() {
        let truth = GroundTruth {
            scene: "line".into(),
            edge_world: line(0.0),
            ..Default::default()
        };
        let result = TraceResult {
            success: true,
            traced_world: line(0.001),
            ..Default::default()
        };
        let json = result_json(&result, Some(&truth));
        let rms = json["accuracy"]["rms_mm"].as_f64().unwrap();
        assert!((rms - 1.0).abs() < 1e-6, "{rms}");
        assert!(json["accuracy"]["coverage"].as_f64().unwrap() > 0.99);
        assert_eq!(json["points"], 101);
        // No normal known: the mean angle off it is null, not zero.
        assert!(json["mean_tool_axis_off_normal_deg"].is_null());
        let tilted = TraceResult {
            max_tool_tilt_deg: 4.5,
            mean_tool_axis_off_normal_deg: Some(0.8),
            ..Default::default()
        };
        let json = result_json(&tilted, None);
        assert_eq!(json["max_tool_tilt_deg"], 4.5);
        assert_eq!(json["mean_tool_axis_off_normal_deg"], 0.8);
    }

    #[test]
    fn the_speed_bound_says_what_holds_it_by_its_share_of_the_time() {
        let bounded = TraceResult {
            speed_bound: Some(SpeedBound {
                trace_s: 8.0,
                tool_speed_m_s: 0.075,
                asked_trace_s: 10.0,
                edge_s: 12.5,
                limits: vec![
                    LimitShare {
                        limit: "joint2 velocity".into(),
                        time_s: 6.0,
                    },
                    LimitShare {
                        limit: "joint5 acceleration".into(),
                        time_s: 2.0,
                    },
                ],
                stretches: vec![LimitStretch {
                    limit: "joint2 velocity".into(),
                    from_m: 0.0,
                    to_m: 0.6,
                }],
            }),
            ..Default::default()
        };
        let json = result_json(&bounded, None);
        let bound = &json["speed_bound"];
        assert_eq!(bound["tool_speed_mm_s"], 75.0);
        assert_eq!(bound["lost_s"], 2.5);
        assert_eq!(bound["limits"][0]["share"], 0.75);
        assert_eq!(bound["limits"][1]["limit"], "joint5 acceleration");
        assert_eq!(bound["stretches"][0]["to_m"], 0.6);
        assert!(result_json(&TraceResult::default(), None)["speed_bound"].is_null());
    }

    #[test]
    fn no_truth_means_no_accuracy_and_an_empty_trace_says_why() {
        let result = TraceResult::default();
        assert!(result_json(&result, None)["accuracy"].is_null());
        let truth = GroundTruth {
            edge_world: line(0.0),
            ..Default::default()
        };
        assert!(result_json(&result, Some(&truth))["accuracy"]["error"].is_string());
    }
}
