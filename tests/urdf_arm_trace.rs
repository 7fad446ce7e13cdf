//! Issue 4 part 1, end to end: the path is not Mover6-specific. `edgetrace demo --robot ur5e
//! --depth-noise --json` loads the UR5e from `deploy/robots/ur5e.urdf` (its joint position and
//! speed limits with it) and traces the 600 mm aerostructure edge through the same processes and
//! bus: it succeeds within the accuracy bars, at the set tool speed, with no command the arm
//! driver refused.

mod common;

use serde_json::Value;
use std::process::Command;

#[test]
fn the_ur5e_from_its_urdf_traces_the_aerostructure_within_the_bars() {
    let out = tempfile::tempdir().unwrap();
    let run = Command::new(common::BIN)
        .args([
            "demo",
            "--robot",
            "ur5e",
            "--depth-noise",
            "--json",
            "--out",
        ])
        .arg(out.path())
        .output()
        .expect("running edgetrace demo");
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "demo failed: {stderr}");
    let result: Value = serde_json::from_slice(&run.stdout).unwrap();
    assert_eq!(result["state"], "succeeded", "{result}");
    let accuracy = &result["accuracy"];
    let rms = accuracy["rms_mm"].as_f64().unwrap();
    let max = accuracy["max_mm"].as_f64().unwrap();
    let coverage = accuracy["coverage"].as_f64().unwrap();
    assert!(rms <= 1.0, "rms {rms} mm");
    assert!(max <= 3.0, "max {max} mm");
    assert!(coverage >= 0.95, "coverage {coverage}");
    let speed = result["tool_speed_mm_s"].as_f64().unwrap();
    assert!(speed >= 15.0, "tool speed {speed} mm/s");
    assert_eq!(result["limit_violations"], 0, "{result}");
    assert_eq!(result["rejected_commands"], 0, "{result}");
    eprintln!("ur5e: rms {rms:.3} mm, max {max:.3} mm, coverage {coverage:.3}, {speed:.1} mm/s");
}
