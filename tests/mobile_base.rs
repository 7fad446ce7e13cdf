//! Issue 4's bar, end to end: `edgetrace demo --scenario spar-1500-mobile --json` — a Mover6 on a
//! simulated mobile base (odometry drift on), D435 depth noise on, separate processes over Zenoh,
//! a job over HTTP — traces the 1.5 m spar in one job: RMS <= 2 mm and coverage >= 0.95 against
//! the ground truth, an average tool speed >= 15 mm/s along the edge, no command refused for a
//! limit, and the base moved at least once (the spar is past the arm's reach from one place),
//! with the tool axis following the surface normal.

mod common;

use serde_json::Value;
use std::process::Command;

#[test]
fn a_mobile_mover6_traces_the_1500_mm_spar_within_the_bars() {
    let out = tempfile::tempdir().unwrap();
    let run = Command::new(common::BIN)
        .args(["demo", "--scenario", "spar-1500-mobile", "--json", "--out"])
        .arg(out.path())
        .output()
        .expect("running edgetrace demo");
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "demo failed: {stderr}");
    let stdout = String::from_utf8(run.stdout).unwrap();
    let result: Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(result["state"], "succeeded", "{result}");
    let rms = result["accuracy"]["rms_mm"].as_f64().unwrap();
    let coverage = result["accuracy"]["coverage"].as_f64().unwrap();
    let speed = result["tool_speed_mm_s"].as_f64().unwrap();
    assert!(rms <= 2.0, "rms {rms} mm");
    assert!(coverage >= 0.95, "coverage {coverage}");
    assert!(speed >= 15.0, "average tool speed {speed} mm/s");
    assert!(speed <= 20.0 * 1.02, "faster than set: {speed} mm/s");
    assert_eq!(result["limit_violations"], 0, "{result}");
    assert_eq!(result["rejected_commands"], 0, "{result}");
    assert!(result["base_moves"].as_u64().unwrap() >= 1, "{result}");
    // The tool axis follows the spar's normals (the detector's, fused): it turns from the fixed
    // orientation (which holds it to within IK's tolerance, far under 0.1°), never past the
    // 10° cap, and stays near the normals it follows.
    let tilt = result["max_tool_tilt_deg"].as_f64().unwrap();
    assert!(tilt > 0.1 && tilt <= 10.5, "largest tilt {tilt}°");
    let off = result["mean_tool_axis_off_normal_deg"].as_f64().unwrap();
    assert!(off < 1.0, "tool axis {off}° off the normal on average");
}

#[test]
fn an_unknown_scenario_is_refused_with_the_valid_ones() {
    let run = Command::new(common::BIN)
        .args(["demo", "--scenario", "spar-9000", "--json"])
        .output()
        .expect("running edgetrace demo");
    assert!(!run.status.success());
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        stderr.contains("spar-9000") && stderr.contains("spar-1500-mobile"),
        "{stderr}"
    );
}
