//! `edgetrace eval`: runs the paper's experiments, shows progress, prints the table (Markdown, or
//! the rows as JSON with `--json`) and writes plots. Exits non-zero if any row fails.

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
    let options = edgetrace_eval::EvalOptions {
        quick: args.quick,
        out: args.out.clone(),
        tracer: Some(&tracer),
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
