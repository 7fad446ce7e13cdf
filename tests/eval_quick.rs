//! `edgetrace eval --quick --json`, as CI runs it: the rows have the fields the issue names,
//! every row passes, the exit status says so, and the plots are written. It runs with a venv
//! that does not exist yet, as on a machine where only `make demo` ran: the eval sets up its
//! librealsense reference (pyrealsense2) itself.

use serde_json::Value;
use std::process::Command;

#[test]
fn quick_eval_passes_every_row_and_writes_plots() {
    let out = tempfile::tempdir().unwrap();
    let venv = out.path().join("fresh-venv");
    let run = Command::new(env!("CARGO_BIN_EXE_edgetrace"))
        .args(["eval", "--quick", "--json", "--out"])
        .arg(out.path())
        .env("EDGETRACE_VENV", &venv)
        .env_remove("EDGETRACE_PYTHON")
        .output()
        .expect("running edgetrace eval");
    let stderr = String::from_utf8_lossy(&run.stderr);
    let rows: Value =
        serde_json::from_slice(&run.stdout).unwrap_or_else(|e| panic!("{e}: {stderr}"));
    let rows = rows.as_array().expect("a JSON array of rows");
    assert!(rows.len() >= 3, "{rows:?}");
    for row in rows {
        for field in ["experiment", "paper", "ours", "target"] {
            assert!(row[field].is_string(), "{field} missing in {row}");
        }
        assert_eq!(row["pass"], true, "{row}");
    }
    assert!(run.status.success(), "every row passed: {stderr}");
    assert!(
        stderr.contains("noise experiment"),
        "progress shown: {stderr}"
    );
    assert!(
        stderr.contains("setting up the librealsense reference") && venv.join("bin").exists(),
        "the eval set up its own reference: {stderr}"
    );
    for png in [
        "acute-robustness.png",
        "deprojection-1000mm.png",
        "deprojection-600mm.png",
        "noise.png",
    ] {
        let bytes = std::fs::read(out.path().join(png)).unwrap_or_else(|e| panic!("{png}: {e}"));
        assert_eq!(&bytes[1..4], b"PNG", "{png}");
    }
}
