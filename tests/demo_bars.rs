//! The bar, end to end: `edgetrace demo --json` on the default scene (the 600 mm
//! aerostructure, noise-free) — separate processes over Zenoh, a job over HTTP — succeeds with
//! RMS <= 2 mm, max <= 5 mm and coverage >= 0.9 against the scene's ground truth, at a tool
//! speed near the bound of the path its joints allow.

mod common;

use serde_json::Value;
use std::process::Command;

#[test]
fn demo_json_traces_the_aerostructure_within_the_bars() {
    let out = tempfile::tempdir().unwrap();
    let run = Command::new(common::BIN)
        .args(["demo", "--json", "--out"])
        .arg(out.path())
        .output()
        .expect("running edgetrace demo");
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "demo failed: {stderr}");
    let stdout = String::from_utf8(run.stdout).unwrap();
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), 1, "--json prints one JSON object: {stdout}");
    let result: Value = serde_json::from_str(lines[0]).unwrap();
    assert_eq!(result["state"], "succeeded", "{result}");
    let rms = result["accuracy"]["rms_mm"].as_f64().unwrap();
    let max = result["accuracy"]["max_mm"].as_f64().unwrap();
    let coverage = result["accuracy"]["coverage"].as_f64().unwrap();
    assert!(rms <= 2.0, "rms {rms} mm");
    assert!(max <= 5.0, "max {max} mm");
    assert!(coverage >= 0.9, "coverage {coverage}");
    assert!(result["points"].as_u64().unwrap() > 100);
    assert!(result["timing"]["total_time_s"].as_f64().unwrap() > 0.0);
    assert_eq!(result["rejected_commands"], 0);
    assert_eq!(result["limit_violations"], 0, "{result}");
    // The tool goes as fast along the edge as the joints allow where they bind (the bound of
    // the path it traced), up to the 100 mm/s asked, and never over the bound: about 80 % of
    // it on an idle host, 45 % with one core kept busy (the camera's frames, and so the
    // continuations, come later, and the tool slows for the end of what it has seen). A
    // stretch slowed all along for one binding point, as before, made 25 mm/s.
    let speed = result["tool_speed_mm_s"].as_f64().unwrap();
    let bound = result["bound_tool_speed_mm_s"].as_f64().unwrap();
    assert!(
        speed >= 0.3 * bound && speed <= bound,
        "{speed} mm/s, bound {bound} mm/s"
    );
    assert!(speed >= 35.0, "{speed} mm/s");
    let held = result["bound_limits"][0]["limit"].as_str().unwrap();
    assert!(held.starts_with("joint"), "{result}");
    let png = out.path().join("trace.png");
    let bytes = std::fs::read(&png).expect("the demo writes a PNG");
    assert_eq!(&bytes[1..4], b"PNG");
    assert!(
        stderr.contains("job") && stderr.contains("100%"),
        "progress shown: {stderr}"
    );
}
