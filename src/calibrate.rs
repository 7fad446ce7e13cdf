//! `edgetrace calibrate`: hand-eye calibration of a simulated cell's camera. Prints one row per
//! method (and one for the cell file's belief): the error against the simulated truth and the
//! residual (the spread of the board pose each answer implies across the views); with `--write`
//! the best answer goes into the cell file's `[robot] t_flange_camera` (after a backup).

use edgetrace_calibration::cell_file;
use edgetrace_calibration::handeye::{self, Residual};
use edgetrace_calibration::simulated::{self, Report};
use nalgebra::Isometry3;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct CalibrateArgs {
    /// The cell file; its camera must be simulated.
    #[arg(long, short)]
    config: PathBuf,
    /// Write the best result into the cell file (the old file is kept as <file>.bak).
    #[arg(long)]
    write: bool,
    /// Views of the board to take.
    #[arg(long, default_value_t = simulated::DEFAULT_VIEWS)]
    views: usize,
}

pub fn run(args: CalibrateArgs) -> anyhow::Result<bool> {
    let report = simulated::calibrate_cell(&args.config, args.views)?;
    print!("{}", table(&report));
    let best = report.hand_eye.best();
    if args.write {
        let backup = cell_file::write_hand_eye(&args.config, &best.t_flange_camera)?;
        let t = cell_file::transform_of(&best.t_flange_camera);
        let list = |v: [f64; 3]| format!("[{:.6}, {:.6}, {:.6}]", v[0], v[1], v[2]);
        println!(
            "wrote [robot] t_flange_camera = {{ xyz = {}, rpy = {} }} ({}) to {} (backup: {})",
            list(t.xyz),
            list(t.rpy),
            best.method.name(),
            args.config.display(),
            backup.display()
        );
    }
    Ok(true)
}

/// Translation (mm) and rotation (°) from `truth` to `pose`.
fn error(pose: &Isometry3<f64>, truth: &Isometry3<f64>) -> (f64, f64) {
    (
        (pose.translation.vector - truth.translation.vector).norm() * 1e3,
        pose.rotation.angle_to(&truth.rotation).to_degrees(),
    )
}

fn row(
    name: &str,
    pose: &Isometry3<f64>,
    truth: &Isometry3<f64>,
    r: Residual,
    note: &str,
) -> String {
    let (dt, dr) = error(pose, truth);
    format!(
        "| {name} | {dt:.3} | {dr:.3} | {:.3} | {:.3} | {note} |\n",
        r.translation_mm, r.rotation_deg
    )
}

fn table(report: &Report) -> String {
    let mut out = format!(
        "hand-eye calibration: board found in {} of {} views\n\n\
         | method | error vs truth, mm | error vs truth, ° | residual, mm | residual, ° | |\n\
         |---|---|---|---|---|---|\n",
        report.views.len(),
        report.views_planned
    );
    let believed = handeye::board_spread(&report.views, &report.believed).1;
    out += &row(
        "cell file (before)",
        &report.believed,
        &report.truth,
        believed,
        "",
    );
    for (i, e) in report.hand_eye.estimates.iter().enumerate() {
        let note = if i == report.hand_eye.best {
            "best"
        } else {
            ""
        };
        out += &row(
            e.method.name(),
            &e.t_flange_camera,
            &report.truth,
            e.residual,
            note,
        );
    }
    for missed in &report.missed {
        out += &format!("\nview {}: {}", missed.view, missed.error);
    }
    out += "\nresidual: RMS spread of the board pose implied across the views\n";
    out
}
