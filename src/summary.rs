//! Text shown to a person: the progress line and the result table of a job.

use serde_json::Value;

fn number(v: &Value, digits: usize) -> String {
    v.as_f64().map_or("-".into(), |x| format!("{x:.digits$}"))
}

/// One line: state, a bar, the phase and how much is traced.
pub fn progress_line(job: &Value) -> String {
    let progress = &job["progress"];
    let fraction = progress["fraction"].as_f64().unwrap_or(0.0).clamp(0.0, 1.0);
    let filled = (fraction * 20.0).round() as usize;
    format!(
        "{:<9} [{}{}] {:>3.0}%  {}  traced {} m, {} observations",
        job["state"].as_str().unwrap_or("?"),
        "#".repeat(filled),
        ".".repeat(20 - filled),
        fraction * 100.0,
        progress["phase"].as_str().unwrap_or("waiting"),
        number(&progress["traced_length_m"], 3),
        progress["observations"].as_u64().unwrap_or(0),
    )
}

/// The limit that holds a speed bound longest, with its share of the bound's time.
fn binding(bound: &Value) -> String {
    let top = &bound["limits"][0];
    match (top["limit"].as_str(), top["share"].as_f64()) {
        (Some(limit), Some(share)) => format!("{limit} ({:.0} % of the time)", share * 100.0),
        _ => "-".into(),
    }
}

/// The result table.
pub fn table(job: &Value, wall_time_s: f64) -> String {
    let result = &job["result"];
    let accuracy = &result["accuracy"];
    let rows = [
        ("job", job["id"].as_str().unwrap_or("-").to_string()),
        ("state", job["state"].as_str().unwrap_or("-").to_string()),
        ("error", job["error"].as_str().unwrap_or("-").to_string()),
        ("scene", result["scene"].as_str().unwrap_or("-").to_string()),
        ("points traced", number(&result["points"], 0)),
        ("RMS error (mm)", number(&accuracy["rms_mm"], 2)),
        (
            "RMS error the job estimates of itself (mm)",
            number(&result["uncertainty"]["estimated_rms_mm"], 2),
        ),
        ("max error (mm)", number(&accuracy["max_mm"], 2)),
        ("coverage (within 5 mm)", number(&accuracy["coverage"], 3)),
        (
            "time to first motion (s)",
            number(&result["timing"]["time_to_first_motion_s"], 2),
        ),
        (
            "time to first motion along the edge (s)",
            number(&result["timing"]["time_to_edge_motion_s"], 2),
        ),
        (
            "trace time (s)",
            number(&result["timing"]["total_time_s"], 1),
        ),
        (
            "tool speed along the edge (mm/s)",
            number(&result["tool_speed_mm_s"], 1),
        ),
        (
            "joint-limited bound of the traced path (mm/s)",
            number(&result["speed_bound"]["tool_speed_mm_s"], 1),
        ),
        ("what holds the bound most", binding(&result["speed_bound"])),
        (
            "standing still along the edge (s)",
            number(&result["still_along_edge_s"], 2),
        ),
        ("demo wall time (s)", format!("{wall_time_s:.1}")),
        ("observations", number(&result["observations"], 0)),
        (
            "rejected arm commands",
            number(&result["rejected_commands"], 0),
        ),
        (
            "largest tool tilt from the fixed axis (deg)",
            number(&result["max_tool_tilt_deg"], 2),
        ),
        (
            "tool axis off the surface normal, mean (deg)",
            number(&result["mean_tool_axis_off_normal_deg"], 2),
        ),
    ];
    let mut out = String::from("| measure | value |\n|---|---|\n");
    for (name, value) in rows {
        out.push_str(&format!("| {name} | {value} |\n"));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn table_shows_accuracy_and_dashes_for_missing_values() {
        let job = json!({
            "id": "j", "state": "succeeded",
            "result": {"points": 12, "accuracy": {"rms_mm": 0.512, "max_mm": 1.5, "coverage": 0.97},
                       "timing": {"time_to_first_motion_s": 0.2, "total_time_s": 30.0},
                       "max_tool_tilt_deg": 3.456, "mean_tool_axis_off_normal_deg": null,
                       "tool_speed_mm_s": 77.3,
                       "speed_bound": {"tool_speed_mm_s": 95.3, "limits": [
                           {"limit": "joint4 velocity", "share": 0.414, "time_s": 2.4}]}}
        });
        let t = table(&job, 41.0);
        assert!(t.contains("| RMS error (mm) | 0.51 |"), "{t}");
        assert!(t.contains("| coverage (within 5 mm) | 0.970 |"), "{t}");
        assert!(t.contains("| error | - |"), "{t}");
        assert!(
            t.contains("| largest tool tilt from the fixed axis (deg) | 3.46 |"),
            "{t}"
        );
        assert!(
            t.contains("| tool axis off the surface normal, mean (deg) | - |"),
            "{t}"
        );
        assert!(
            t.contains("| joint-limited bound of the traced path (mm/s) | 95.3 |"),
            "{t}"
        );
        assert!(
            t.contains("| what holds the bound most | joint4 velocity (41 % of the time) |"),
            "{t}"
        );
        let unbounded = table(&json!({"result": {}}), 1.0);
        assert!(
            unbounded.contains("| what holds the bound most | - |"),
            "{unbounded}"
        );
        let line = progress_line(
            &json!({"state": "running", "progress": {"fraction": 0.5, "phase": "tracing"}}),
        );
        assert!(line.contains("##########.........."), "{line}");
        assert!(line.contains(" 50%"), "{line}");
    }
}
