//! `edgetrace calibrate`: hand-eye calibration of a running cell's camera over the bus (its
//! arm-driver and camera must be up). Prints each view as it is taken, then one row per method
//! (and one for the cell file's belief): the residual (the spread of the board pose each answer
//! implies across the views) and, for a simulated camera with `[camera.sim]
//! true_t_flange_camera`, the error against that truth; with `--write` the best answer goes
//! into the cell file's `[robot] t_flange_camera` (after a backup).

use edgetrace_calibration::cell_file;
use edgetrace_calibration::handeye::{self, Residual};
use edgetrace_calibration::routine::{self, Progress, Report};
use edgetrace_camera::service::CameraConfig;
use nalgebra::Isometry3;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(clap::Args)]
pub struct CalibrateArgs {
    /// The cell file (its `[bus]` reaches the cell; `[calibration]` describes the board).
    #[arg(long, short)]
    config: PathBuf,
    /// Write the best result into the cell file (the old file is kept as <file>.bak).
    #[arg(long)]
    write: bool,
    /// Views of the board to take.
    #[arg(long, default_value_t = routine::DEFAULT_VIEWS)]
    views: usize,
}

pub async fn run(args: CalibrateArgs) -> anyhow::Result<bool> {
    // Only the report's error row reads the simulated truth; the routine never does.
    let truth = simulated_truth(&args.config)?;
    let mut since = Instant::now();
    let report = routine::calibrate(&args.config, args.views, &mut |p| show(p, &mut since)).await?;
    print!("{}", table(&report, truth.as_ref()));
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

/// Where a simulated camera really is, if the cell file says.
fn simulated_truth(config: &Path) -> anyhow::Result<Option<Isometry3<f64>>> {
    let camera: CameraConfig = edgetrace_cell::section(config, "camera")?;
    Ok(
        match (&camera.source[..], &camera.sim.true_t_flange_camera) {
            ("sim", Some(truth)) => Some(truth.isometry()),
            _ => None,
        },
    )
}

/// One line per step of the routine, with the seconds since the last one.
fn show(progress: Progress, since: &mut Instant) {
    let seconds = since.elapsed().as_secs_f64();
    *since = Instant::now();
    match progress {
        Progress::Planned { views } => {
            println!("{views} views planned (the cell answered in {seconds:.1} s)")
        }
        Progress::Reached { view, of } => {
            print!("view {view} of {of}: pose reached, settled ({seconds:.1} s), ")
        }
        Progress::Found { distance_m, .. } => {
            println!(
                "board found ({:.0} mm away; {seconds:.2} s)",
                distance_m * 1e3
            )
        }
        Progress::Retrying { goal, reason } => {
            println!("to {goal}: the move was stopped ({reason}); sending it again")
        }
        Progress::Returned => println!("back at the start pose ({seconds:.1} s)"),
        Progress::NotFound { error, .. } => println!("board not found: {error} ({seconds:.2} s)"),
    }
    let _ = std::io::stdout().flush();
}

/// Translation (mm) and rotation (°) from `truth` to `pose`, or dashes without a truth.
fn error(pose: &Isometry3<f64>, truth: Option<&Isometry3<f64>>) -> (String, String) {
    match truth {
        Some(truth) => (
            format!(
                "{:.3}",
                (pose.translation.vector - truth.translation.vector).norm() * 1e3
            ),
            format!(
                "{:.3}",
                pose.rotation.angle_to(&truth.rotation).to_degrees()
            ),
        ),
        None => ("—".into(), "—".into()),
    }
}

fn row(
    name: &str,
    pose: &Isometry3<f64>,
    truth: Option<&Isometry3<f64>>,
    r: Residual,
    note: &str,
) -> String {
    let (dt, dr) = error(pose, truth);
    format!(
        "| {name} | {dt} | {dr} | {:.3} | {:.3} | {note} |\n",
        r.translation_mm, r.rotation_deg
    )
}

fn table(report: &Report, truth: Option<&Isometry3<f64>>) -> String {
    let mut out = format!(
        "\nhand-eye calibration: board found in {} of {} views\n\n\
         | method | error vs truth, mm | error vs truth, ° | residual, mm | residual, ° | |\n\
         |---|---|---|---|---|---|\n",
        report.views.len(),
        report.views_planned
    );
    let believed = handeye::board_spread(&report.views, &report.believed).1;
    out += &row("cell file (before)", &report.believed, truth, believed, "");
    for (i, e) in report.hand_eye.estimates.iter().enumerate() {
        let note = if i == report.hand_eye.best {
            "best"
        } else {
            ""
        };
        out += &row(e.method.name(), &e.t_flange_camera, truth, e.residual, note);
    }
    for missed in &report.missed {
        out += &format!("\nview {}: {}", missed.view, missed.error);
    }
    out += "\nresidual: RMS spread of the board pose implied across the views";
    out += if truth.is_some() {
        "; error vs truth: against [camera.sim] true_t_flange_camera\n"
    } else {
        "; no simulated truth to compare with\n"
    };
    out
}
