//! The calibration routine for a simulated cell, offline in one process: the cell file gives
//! the robot, the camera's image size and the believed hand-eye transform, and its
//! `[camera.sim] true_t_flange_camera` where the camera really is. The arm is sent (through
//! inverse kinematics) to diverse poses looking at a checkerboard fixed in front of it; each view
//! is rendered from the TRUE hand-eye transform and the flange pose forward kinematics gives,
//! exactly as the simulated camera service renders its frames; the board is located in each
//! image and the hand-eye transform calibrated from the views. The truth is used for rendering
//! and for reporting the error only, never by the calibration.

use crate::detect::{DetectError, locate_board};
use crate::handeye::{self, HandEye, View};
use crate::poses::{self, Target};
use anyhow::Context;
use edgetrace_camera::service::CameraConfig;
use edgetrace_kinematics::robot::RobotModel;
use edgetrace_optics::Intrinsics;
use edgetrace_sim::{Checkerboard, render_checkerboard};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use std::path::Path;

/// Inner corners of the simulated board and its square size (m).
const BOARD: (u32, u32, f64) = (9, 6, 0.02);
/// Where the middle of the board's corners stands in the robot's base frame (m): in front of
/// the robot, where a workpiece would be, upright and facing it.
const BOARD_MIDDLE: [f64; 3] = [0.62, 0.0, 0.25];
/// Views planned by default.
pub const DEFAULT_VIEWS: usize = 15;

/// The fixed board of the simulated calibration.
pub fn default_target() -> Target {
    let (cols, rows, square) = BOARD;
    let board = Checkerboard::new(cols, rows, square).expect("valid built-in board");
    // Board x along base -y, y down (base -z), the printed face towards the robot (-x).
    let axes = Matrix3::from_columns(&[-Vector3::y(), -Vector3::z(), Vector3::x()]);
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(axes));
    let half = Vector3::new(
        f64::from(cols - 1) * square / 2.0,
        f64::from(rows - 1) * square / 2.0,
        0.0,
    );
    let origin = Vector3::from(BOARD_MIDDLE) - rotation * half;
    Target {
        board,
        t_base_board: Isometry3::from_parts(Translation3::from(origin), rotation),
    }
}

/// A view the board was not found in.
#[derive(Debug)]
pub struct Missed {
    pub view: usize,
    pub error: DetectError,
}

/// What a simulated calibration found.
#[derive(Debug)]
pub struct Report {
    pub hand_eye: HandEye,
    /// The transform the cell file held.
    pub believed: Isometry3<f64>,
    /// The transform the simulated camera really has.
    pub truth: Isometry3<f64>,
    pub views_planned: usize,
    /// The views the board was found in, which the calibration used.
    pub views: Vec<View>,
    pub missed: Vec<Missed>,
}

/// The simulated cell's parts the routine needs.
pub struct SimCell {
    pub robot: RobotModel,
    pub intrinsics: Intrinsics,
    pub believed: Isometry3<f64>,
    pub truth: Isometry3<f64>,
}

impl SimCell {
    /// Reads a cell file; its camera must be simulated.
    pub fn load(config: &Path) -> anyhow::Result<Self> {
        let common = edgetrace_cell::load_common(config)?;
        let camera: CameraConfig = edgetrace_cell::section(config, "camera")?;
        anyhow::ensure!(
            camera.source == "sim",
            "{}: calibrating needs a simulated camera ([camera] source = \"sim\"), not {:?}",
            config.display(),
            camera.source
        );
        let intrinsics = Intrinsics::d435_at(camera.width, camera.height);
        intrinsics
            .validate()
            .map_err(|e| anyhow::anyhow!("[camera] width/height: {e}"))?;
        let truth = camera.rendered_t_flange_camera(&common.robot.t_flange_camera)?;
        let robot = RobotModel::for_cell(&common.robot).context("[robot]")?;
        Ok(Self {
            robot,
            intrinsics,
            believed: common.robot.t_flange_camera.isometry(),
            truth,
        })
    }

    /// What the camera sees at joint configuration `q`: the flange pose the arm reports, and
    /// the board's pose found in the image rendered from the true camera pose.
    pub fn view(&self, target: &Target, q: &[f64]) -> anyhow::Result<Result<View, DetectError>> {
        let t_base_flange = self.robot.forward(q)?;
        let t_board_camera = target.t_base_board.inverse() * t_base_flange * self.truth;
        let image = render_checkerboard(&target.board, &self.intrinsics, &t_board_camera);
        Ok(
            locate_board(&image, &self.intrinsics, &target.board).map(|t_camera_board| View {
                t_base_flange,
                t_camera_board,
            }),
        )
    }
}

/// Plans `views` poses, captures each, and calibrates from the views the board was found in.
pub fn calibrate_cell(config: &Path, views: usize) -> anyhow::Result<Report> {
    anyhow::ensure!(
        views >= handeye::MIN_VIEWS,
        "{views} views asked for; hand-eye calibration needs at least {}",
        handeye::MIN_VIEWS
    );
    let cell = SimCell::load(config)?;
    let target = default_target();
    let plan = poses::plan_views(
        &cell.robot,
        &cell.intrinsics,
        &cell.believed,
        &target,
        views,
    )?;
    let mut found = Vec::new();
    let mut missed = Vec::new();
    for (i, q) in plan.iter().enumerate() {
        match cell.view(&target, q)? {
            Ok(view) => found.push(view),
            Err(error) => missed.push(Missed { view: i, error }),
        }
    }
    let hand_eye = handeye::calibrate(&found).with_context(|| {
        let detail: Vec<String> = missed
            .iter()
            .map(|m| format!("view {}: {}", m.view, m.error))
            .collect();
        format!(
            "board found in {} of {} views{}",
            found.len(),
            plan.len(),
            if detail.is_empty() {
                String::new()
            } else {
                format!(" ({})", detail.join("; "))
            }
        )
    })?;
    Ok(Report {
        hand_eye,
        believed: cell.believed,
        truth: cell.truth,
        views_planned: plan.len(),
        views: found,
        missed,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const CELL: &str = r#"
cell = "cell-1"
[robot]
model = "mover6"
t_flange_tool = { xyz = [0.0, 0.0, 0.10] }
t_flange_camera = { xyz = [0.065, 0.0, 0.0], rpy = [0.0, 0.0, -1.5707963267948966] }
[camera]
source = "sim"
[camera.sim]
true_t_flange_camera = { xyz = [0.05, 0.004, -0.002], rpy = [0.02, -0.03, -1.53] }
"#;

    #[test]
    fn calibrates_a_wrong_belief_to_the_truth() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cell.toml");
        std::fs::write(&path, CELL).unwrap();
        let report = calibrate_cell(&path, 12).unwrap();
        assert_eq!(report.views_planned, 12);
        assert!(report.views.len() >= handeye::MIN_VIEWS);
        let best = report.hand_eye.best();
        let dt = (best.t_flange_camera.translation.vector - report.truth.translation.vector).norm();
        let dr = best
            .t_flange_camera
            .rotation
            .angle_to(&report.truth.rotation);
        assert!(dt < 1e-3, "{} mm", dt * 1e3);
        assert!(dr.to_degrees() < 0.1, "{}°", dr.to_degrees());
        // The belief was 15 mm off: the board it implies is spread far more widely.
        let believed = handeye::board_spread(&report.views, &report.believed).1;
        assert!(
            believed.translation_mm > 10.0 * best.residual.translation_mm,
            "{believed:?} vs {:?}",
            best.residual
        );
    }

    #[test]
    fn cameras_that_are_not_simulated_and_too_few_views_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cell.toml");
        std::fs::write(
            &path,
            CELL.replace("source = \"sim\"", "source = \"replay\"\nreplay_dir = \"x\"")
                .replace("[camera.sim]\ntrue_t_flange_camera = { xyz = [0.05, 0.004, -0.002], rpy = [0.02, -0.03, -1.53] }\n", ""),
        )
        .unwrap();
        let e = format!("{:#}", calibrate_cell(&path, 12).unwrap_err());
        assert!(e.contains("simulated camera"), "{e}");
        let e = format!("{:#}", calibrate_cell(&path, 4).unwrap_err());
        assert!(e.contains("at least 10"), "{e}");
    }
}
