//! `edgetrace eval`: runs the paper's experiments, shows progress, prints the table (Markdown, or
//! the rows as JSON with `--json`) and writes plots. Exits non-zero if any row fails.

use std::path::PathBuf;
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
    let options = edgetrace_eval::EvalOptions {
        quick: args.quick,
        out: args.out.clone(),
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
