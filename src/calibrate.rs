//! `edgetrace calibrate`: calibration of a running cell's camera over the bus (its arm-driver
//! and camera must be up): the hand-eye transform, the depth scale and the camera's time offset
//! to the arm. Prints each view as it is taken, then one row per hand-eye method (and one for
//! the cell file's belief) with its residual (the spread of the board pose each answer implies
//! across the views), then the time offset and the depth scale, each with its uncertainty. For a
//! simulated camera whose truth the cell file holds (`[camera.sim] true_t_flange_camera`, or the
//! world `[sim.errors]` draws) each row also gives its error against that truth. With `--write`
//! the results go into the cell file's `[robot] t_flange_camera` (recorded with its residual in
//! `calibrated_hand_eye`) and `[camera] time_offset_s` and `depth_scale_error` (after a
//! backup).

use edgetrace_calibration::cell_file::{self, Agreement, Calibration};
use edgetrace_calibration::handeye::{self, Residual};
use edgetrace_calibration::routine::{self, Progress, Report};
use edgetrace_camera::service::CameraConfig;
use edgetrace_robot::RobotModel;
use edgetrace_sim::errors::SimSection;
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
    print!("{}", table(&report, truth.t_flange_camera.as_ref()));
    print!("{}", camera_table(&report, &truth));
    if args.write {
        for line in write(&args.config, &report)? {
            println!("{line}");
        }
    }
    Ok(true)
}

/// Writes the report's results into the cell file `config` (after a backup); returns what it
/// wrote, a line each.
pub fn write(config: &Path, report: &Report) -> anyhow::Result<Vec<String>> {
    let mut lines = Vec::new();
    let mut camera = Vec::new();
    if let Some(offset) = report.calibrated_time_offset_s() {
        if offset < 0.0 {
            lines.push(format!(
                "the frames are stamped {:.1} ms after the arm's states of their exposure, which \
                 [camera] time_offset_s cannot express (a frame is not stamped after its \
                 arrival): it is set to 0",
                -offset * 1e3
            ));
        }
        camera.push(("time_offset_s", offset.max(0.0)));
    }
    if let Some(error) = report.calibrated_depth_scale_error() {
        camera.push(("depth_scale_error", error));
    }
    let best = report.hand_eye.best();
    let calibration = Calibration {
        t_flange_camera: best.t_flange_camera,
        agreement: Some(Agreement {
            residual_mm: best.residual.translation_mm,
            residual_deg: best.residual.rotation_deg,
            views: u32::try_from(report.views.len()).unwrap_or(u32::MAX),
        }),
        camera,
    };
    let backup = cell_file::write_calibration(config, &calibration)?;
    let t = cell_file::transform_of(&best.t_flange_camera);
    let list = |v: [f64; 3]| format!("[{:.6}, {:.6}, {:.6}]", v[0], v[1], v[2]);
    lines.push(format!(
        "wrote [robot] t_flange_camera = {{ xyz = {}, rpy = {} }} ({}) to {} (backup: {})",
        list(t.xyz),
        list(t.rpy),
        best.method.name(),
        config.display(),
        backup.display()
    ));
    for (key, value) in &calibration.camera {
        lines.push(format!("wrote [camera] {key} = {value:.6}"));
    }
    Ok(lines)
}

/// The report in figures for a JSON line: each result with its uncertainty and, for a simulated
/// cell whose truth `config` holds, its error against that truth.
pub fn summary(config: &Path, report: &Report) -> anyhow::Result<serde_json::Value> {
    let truth = simulated_truth(config)?;
    let best = report.hand_eye.best();
    let hand_eye_error = truth.t_flange_camera.map(|t| {
        serde_json::json!({
            "mm": (best.t_flange_camera.translation.vector - t.translation.vector).norm() * 1e3,
            "deg": best.t_flange_camera.rotation.angle_to(&t.rotation).to_degrees(),
        })
    });
    let minus = |a: Option<f64>, b: Option<f64>| a.zip(b).map(|(a, b)| a - b);
    Ok(serde_json::json!({
        "views": report.views.len(),
        "hand_eye": {
            "method": best.method.name(),
            "t_flange_camera": cell_file::transform_of(&best.t_flange_camera),
            "residual_mm": best.residual.translation_mm,
            "residual_deg": best.residual.rotation_deg,
            "error_vs_truth": hand_eye_error,
        },
        "time_offset_s": report.calibrated_time_offset_s(),
        "time_offset_sigma_s": report.time_offset.as_ref().ok().map(|t| t.sigma_s),
        "time_offset_error_s": minus(report.calibrated_time_offset_s(), truth.time_offset_s),
        "time_offset_not_measured": report.time_offset.as_ref().err().map(ToString::to_string),
        "depth_scale_error": report.calibrated_depth_scale_error(),
        "depth_scale_sigma": report.depth_scale.as_ref().ok().map(|d| d.sigma),
        "depth_scale_error_vs_truth": minus(
            report.calibrated_depth_scale_error(),
            truth.depth_scale_error
        ),
        "depth_scale_not_measured": report.depth_scale.as_ref().err().map(ToString::to_string),
    }))
}

/// What a simulated cell truly is, where its file says: for the report's error columns only.
#[derive(Default)]
struct Truth {
    t_flange_camera: Option<Isometry3<f64>>,
    /// The offset that maps a frame's arrival onto the arm's stamps: the camera's mean lag
    /// less the arm driver's mean stamping delay (s). Without a drawn lag it is 0, though the
    /// simulated camera then renders the latest arm state it has received, a few ms old: the
    /// calibration measures that (4–5 ms here) and the error column shows it.
    time_offset_s: Option<f64>,
    /// The depth factor at the image's middle, less one.
    depth_scale_error: Option<f64>,
}

fn simulated_truth(config: &Path) -> anyhow::Result<Truth> {
    let camera: CameraConfig = edgetrace_cell::section(config, "camera")?;
    if camera.source != "sim" {
        return Ok(Truth::default());
    }
    let common = edgetrace_cell::load_common(config)?;
    let rendered = camera.rendered_t_flange_camera(&common.robot.t_flange_camera)?;
    let nominal = Truth {
        t_flange_camera: camera.sim.true_t_flange_camera.as_ref().map(|_| rendered),
        time_offset_s: Some(0.0),
        depth_scale_error: Some(0.0),
    };
    let sim: SimSection = edgetrace_cell::section(config, "sim")?;
    let Some(errors) = sim.errors else {
        return Ok(nominal);
    };
    let robot = RobotModel::load(common.robot.source())?;
    let world = errors.draw(robot.dof())?;
    let (w, h) = (camera.width, camera.height);
    Ok(Truth {
        t_flange_camera: Some(world.true_t_flange_camera(&rendered)),
        time_offset_s: Some(world.lag_s - world.stamp_delay_s),
        depth_scale_error: Some(
            world.depth_factor(f64::from(w) / 2.0, f64::from(h) / 2.0, w, h) - 1.0,
        ),
    })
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
        Progress::Sweeping => {
            print!("turning the wrist from the last view and back, recording... ")
        }
        Progress::Swept { frames, found } => {
            println!("{frames} frames recorded in the sweep, the board found in {found}")
        }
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

/// The time offset and the depth scale: what the cell file said, what was measured, its
/// uncertainty, and the error against a simulated truth.
fn camera_table(report: &Report, truth: &Truth) -> String {
    let mut out = String::from(
        "\n| camera | cell file (before) | calibrated | uncertainty (1σ) | truth | error vs truth | |\n\
         |---|---|---|---|---|---|---|\n",
    );
    out += &camera_row(
        "time_offset_s, ms",
        (1e3, 2),
        report.camera.time_offset_s,
        report.calibrated_time_offset_s(),
        truth.time_offset_s,
        report.time_offset.as_ref().map(|t| {
            (
                t.sigma_s,
                format!(
                    "{} frames of the sweep; the board's spread {:.2} mm at the old offset, \
                     {:.2} mm at the new",
                    t.sightings, t.spread_at_zero_mm, t.spread_mm
                ),
            )
        }),
    );
    out += &camera_row(
        "depth_scale_error, %",
        (1e2, 3),
        report.camera.depth_scale_error,
        report.calibrated_depth_scale_error(),
        truth.depth_scale_error,
        report.depth_scale.as_ref().map(|d| {
            (
                d.sigma,
                format!(
                    "{} still views; the measured distances' residual about the fit {:.2} mm",
                    d.views, d.residual_mm
                ),
            )
        }),
    );
    out += "\nthe arm's own kinematic errors (joint zeros, link lengths) are not calibrated here: \
            what they leave shows in the hand-eye residual above\n";
    out
}

/// One row of [`camera_table`]: values shown times `unit` to `digits` places; `measured` is
/// the uncertainty and a note, or why the value was not measured.
fn camera_row(
    name: &str,
    (unit, digits): (f64, usize),
    before: f64,
    after: Option<f64>,
    truth: Option<f64>,
    measured: Result<(f64, String), &impl std::fmt::Display>,
) -> String {
    let show = |v: Option<f64>| v.map_or("—".to_string(), |v| format!("{:.digits$}", v * unit));
    let error = after.zip(truth).map(|(v, t)| v - t);
    let (sigma, note) = match measured {
        Ok((sigma, note)) => (show(Some(sigma)), note),
        Err(e) => ("—".into(), format!("not measured: {e}")),
    };
    format!(
        "| {name} | {} | {} | {sigma} | {} | {} | {note} |\n",
        show(Some(before)),
        show(after),
        show(truth),
        show(error)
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
