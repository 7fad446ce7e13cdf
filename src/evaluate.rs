//! `edgetrace eval`: runs the paper's experiments, shows progress, prints the table (Markdown, or
//! the rows as JSON with `--json`) and writes plots. Exits non-zero if any row fails.

use edgetrace_eval::librealsense::Case;
use edgetrace_eval::physical::TraceOutcome;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

#[derive(clap::Args)]
pub struct EvalArgs {
    /// A subset small enough for CI.
    #[arg(long)]
    quick: bool,
    /// Print the rows as JSON on stdout (progress goes to stderr).
    #[arg(long)]
    json: bool,
    /// Where the plots go.
    #[arg(long, default_value = "out/eval")]
    out: PathBuf,
}

pub fn run(args: EvalArgs) -> anyhow::Result<bool> {
    let started = Instant::now();
    let tracer = |scene: &str| trace_end_to_end(scene, &args.out);
    let librealsense = |cases: &[Case]| librealsense_deprojections(cases);
    let options = edgetrace_eval::EvalOptions {
        quick: args.quick,
        out: args.out.clone(),
        tracer: Some(&tracer),
        librealsense: Some(&librealsense),
    };
    let progress = |step: &str| eprintln!("[{:6.1} s] {step}", started.elapsed().as_secs_f64());
    let rows = edgetrace_eval::run_all(&options, &progress)?;
    if args.json {
        println!("{}", serde_json::to_string(&rows)?);
    } else {
        print!("{}", edgetrace_eval::markdown(&rows));
        println!("plots: {}", args.out.display());
    }
    Ok(rows.iter().all(|r| r.pass))
}

/// Reads cases as JSON on stdin, prints librealsense's deprojection of each as JSON.
const RS2_DEPROJECT_PY: &str = r#"
import json, sys
import pyrealsense2 as rs
points = []
for case in json.load(sys.stdin):
    k = rs.intrinsics()
    k.width, k.height = case["width"], case["height"]
    k.fx, k.fy, k.ppx, k.ppy = case["fx"], case["fy"], case["ppx"], case["ppy"]
    k.model = getattr(rs.distortion, case["model"])
    k.coeffs = case["coeffs"]
    points.append(rs.rs2_deproject_pixel_to_point(k, case["pixel"], case["depth_m"]))
json.dump(points, sys.stdout)
"#;

/// The Python that has pyrealsense2: `EDGETRACE_PYTHON` as it is, else the venv's (see
/// [`crate::venv`]), given pyrealsense2 from PyPI the first time it lacks it.
fn python_with_pyrealsense2() -> anyhow::Result<PathBuf> {
    if let Some(python) = std::env::var_os("EDGETRACE_PYTHON") {
        return Ok(python.into());
    }
    crate::venv::python_with(&crate::venv::Requirement {
        purpose: "the librealsense reference",
        check: "import pyrealsense2",
        packages: &["pyrealsense2"],
    })
}

/// librealsense's `rs2_deproject_pixel_to_point` for each case, through pyrealsense2.
fn librealsense_deprojections(cases: &[Case]) -> anyhow::Result<Vec<[f64; 3]>> {
    use std::io::Write;
    let python = python_with_pyrealsense2()?;
    let mut child = Command::new(&python)
        .args(["-c", RS2_DEPROJECT_PY])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| anyhow::anyhow!("cannot run {}: {e}", python.display()))?;
    let input = serde_json::to_vec(cases)?;
    child
        .stdin
        .take()
        .expect("stdin is piped")
        .write_all(&input)?;
    let run = child.wait_with_output()?;
    if !run.status.success() {
        let stderr = String::from_utf8_lossy(&run.stderr);
        let last = stderr.lines().last().unwrap_or("no message");
        anyhow::bail!("{} with pyrealsense2 failed: {last}", python.display());
    }
    Ok(serde_json::from_slice(&run.stdout)?)
}

/// A whole simulated cell tracing `scene` with depth noise: `edgetrace demo` as a child process,
/// its result read from `--json`. Its plot and logs go to `out/trace-<scene>/`.
fn trace_end_to_end(scene: &str, out: &Path) -> anyhow::Result<TraceOutcome> {
    let dir = out.join(format!("trace-{scene}"));
    let run = Command::new(std::env::current_exe()?)
        .args(["demo", "--json", "--depth-noise", "--scene", scene, "--out"])
        .arg(&dir)
        .stdin(Stdio::null())
        .stderr(Stdio::null())
        .output()?;
    let result: Value = serde_json::from_slice(&run.stdout).map_err(|e| {
        anyhow::anyhow!(
            "the demo printed no result ({e}); see {}",
            dir.join("logs").display()
        )
    })?;
    let accuracy = &result["accuracy"];
    Ok(TraceOutcome {
        succeeded: result["state"] == "succeeded",
        rms_mm: accuracy["rms_mm"].as_f64(),
        max_mm: accuracy["max_mm"].as_f64(),
        coverage: accuracy["coverage"].as_f64(),
        error: result["error"].as_str().map(str::to_string),
    })
}
