//! Issue 5's bar, end to end: `edgetrace demo --scenario spar-3000-fleet --json` — three
//! simulated Mover6 cells on mobile bases (12 processes and the gateway, Zenoh peers on
//! loopback, D435 depth noise) trace the 3 m `spar-3000` edge in one fleet job — succeeds with
//! the stitched edge covering the true edge (coverage >= 0.98) at RMS <= 2 mm and no gaps, each
//! cell having traced its part.

mod common;

use serde_json::Value;
use std::process::Command;

#[test]
fn three_cells_trace_the_3_m_spar_in_one_job_within_the_bars() {
    let out = tempfile::tempdir().unwrap();
    let run = Command::new(common::BIN)
        .args(["demo", "--scenario", "spar-3000-fleet", "--json", "--out"])
        .arg(out.path())
        .output()
        .expect("running edgetrace demo");
    let stderr = String::from_utf8_lossy(&run.stderr);
    let stdout = String::from_utf8_lossy(&run.stdout);
    let result: Value = serde_json::from_str(stdout.trim())
        .unwrap_or_else(|e| panic!("--json prints one JSON object ({e}): {stdout}\n{stderr}"));
    assert!(run.status.success(), "demo failed: {result}");
    assert_eq!(result["state"], "succeeded", "{result}");
    let coverage = result["accuracy"]["coverage"].as_f64().unwrap();
    let rms = result["accuracy"]["rms_mm"].as_f64().unwrap();
    // What each cell's kinematics said of its base moves, for a failure to be read without the
    // logs (the temporary directory goes with the test).
    let moves = base_move_lines(out.path());
    assert!(coverage >= 0.98, "coverage {coverage}: {result}\n{moves}");
    assert!(rms <= 2.0, "rms {rms} mm: {result}\n{moves}");
    assert_eq!(result["gaps"], serde_json::json!([]), "{result}");
    let cells = result["cells"].as_array().unwrap();
    let names: Vec<&str> = cells.iter().map(|c| c["cell"].as_str().unwrap()).collect();
    assert_eq!(names, ["cell-1", "cell-2", "cell-3"], "{result}");
    for cell in cells {
        assert_eq!(cell["state"], "succeeded", "{result}");
        assert!(
            cell["accuracy"]["coverage"].as_f64().unwrap() >= 0.95,
            "{result}\n{moves}"
        );
    }
    // The parts run end to end along the spar, each overlapping the next.
    for pair in cells.windows(2) {
        assert!(
            pair[0]["to_m"].as_f64() > pair[1]["from_m"].as_f64(),
            "{result}"
        );
    }
    assert_eq!(result["limit_violations"], 0, "{result}");
}

/// The lines of each cell's kinematics log about base moves, re-acquisition and warnings.
fn base_move_lines(out: &std::path::Path) -> String {
    let mut lines = Vec::new();
    for cell in ["cell-1", "cell-2", "cell-3"] {
        let log = out.join(format!("logs/{cell}-kinematics.log"));
        let text = std::fs::read_to_string(&log).unwrap_or_default();
        lines.extend(
            text.lines()
                .filter(|l| l.contains("base") || l.contains("odometry") || l.contains("WARN"))
                .map(|l| format!("{cell}: {l}")),
        );
    }
    lines.join("\n")
}
