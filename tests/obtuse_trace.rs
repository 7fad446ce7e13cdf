//! An obtuse job end to end: `mode = "obtuse"` over REST on a block whose front face rounds
//! into its top, with D435 depth noise. The cell switches its detector to the obtuse method,
//! traces where the flat face starts to curve, and lands within 3 mm of the true line.

use serde_json::Value;
use std::process::Command;

#[test]
fn obtuse_job_traces_where_the_face_starts_to_curve() {
    let out = tempfile::tempdir().unwrap();
    let run = Command::new(env!("CARGO_BIN_EXE_edgetrace"))
        .args([
            "demo",
            "--json",
            "--depth-noise",
            "--mode",
            "obtuse",
            "--scene",
            "rounded-block-500",
            "--out",
        ])
        .arg(out.path())
        .output()
        .expect("running edgetrace demo");
    let stderr = String::from_utf8_lossy(&run.stderr);
    let result: Value =
        serde_json::from_slice(&run.stdout).unwrap_or_else(|e| panic!("{e}: {stderr}"));
    assert_eq!(result["state"], "succeeded", "{result}");
    assert!(run.status.success());
    let rms = result["accuracy"]["rms_mm"].as_f64().unwrap();
    let coverage = result["accuracy"]["coverage"].as_f64().unwrap();
    assert!(rms <= 3.0, "rms {rms} mm");
    assert!(coverage >= 0.9, "coverage {coverage}");
    let detector_log = std::fs::read_to_string(out.path().join("logs/detector.log")).unwrap();
    assert!(
        detector_log.contains("detecting obtuse edges"),
        "{detector_log}"
    );
}
