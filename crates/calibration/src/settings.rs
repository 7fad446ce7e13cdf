//! The cell file's `[calibration]` section: the printed checkerboard, roughly where it stands in
//! the robot's base frame (measured by hand: it only aims the views, the calibration does not
//! rely on it), and how the routine drives the arm (speed, settling, timeouts); and what the
//! `[camera]` section believes of the camera's timing and depth scale, which the routine
//! measures against.

use crate::poses::Target;
use edgetrace_sim::Checkerboard;
use serde::Deserialize;
use std::time::Duration;

/// `[calibration]`; every field has a default.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CalibrationConfig {
    /// Inner corners per row and per column, and the square side (m).
    pub cols: u32,
    pub rows: u32,
    pub square_m: f64,
    /// The board's frame (origin at the first inner corner, x along a row of corners, y down
    /// the columns, z into the print) in the robot's base frame.
    pub t_base_board: edgetrace_cell::Transform,
    /// Fraction of every joint's velocity and acceleration limits the moves between views use.
    pub joint_speed_fraction: f64,
    /// The arm counts as settled once its joints have stayed still this long (s).
    pub settle_s: f64,
    /// How long to wait for the arm-driver or the camera to answer (s).
    pub timeout_s: f64,
}

impl Default for CalibrationConfig {
    /// A 9 × 6 board of 20 mm squares beside the robot, 0.62 m along base +y with its corners'
    /// middle 0.25 m up, the print facing the robot: out of the way of a workpiece in front
    /// (+x) and of the camera's view of it.
    fn default() -> Self {
        Self {
            cols: 9,
            rows: 6,
            square_m: 0.02,
            t_base_board: edgetrace_cell::Transform {
                xyz: [-0.08, 0.62, 0.30],
                rpy: [-std::f64::consts::FRAC_PI_2, 0.0, 0.0],
            },
            joint_speed_fraction: 0.8,
            settle_s: 0.3,
            timeout_s: 10.0,
        }
    }
}

impl CalibrationConfig {
    /// The board and its pose, after checking every field.
    pub fn target(&self) -> anyhow::Result<Target> {
        let board = Checkerboard::new(self.cols, self.rows, self.square_m)
            .map_err(|e| anyhow::anyhow!("[calibration] board: {e}"))?;
        anyhow::ensure!(
            self.joint_speed_fraction > 0.0 && self.joint_speed_fraction <= 1.0,
            "[calibration] joint_speed_fraction must be in (0, 1], got {}",
            self.joint_speed_fraction
        );
        anyhow::ensure!(
            self.settle_s >= 0.0 && self.settle_s.is_finite(),
            "[calibration] settle_s must be >= 0, got {}",
            self.settle_s
        );
        anyhow::ensure!(
            self.timeout_s > 0.0 && self.timeout_s.is_finite(),
            "[calibration] timeout_s must be > 0, got {}",
            self.timeout_s
        );
        Ok(Target {
            board,
            t_base_board: self.t_base_board.isometry(),
        })
    }

    pub fn timeout(&self) -> Duration {
        Duration::from_secs_f64(self.timeout_s)
    }
}

/// What `[camera]` says of the camera's time offset and depth scale (the rest of the section is
/// the camera service's).
#[derive(Debug, Clone, Copy, Default, PartialEq, Deserialize)]
#[serde(default)]
pub struct CameraBelief {
    /// The latency from exposure to arrival the frames are stamped with (s).
    pub time_offset_s: f64,
    /// How much longer than true the camera reads depth (0.01: 1 %); frames are corrected by it.
    pub depth_scale_error: f64,
}

impl CameraBelief {
    /// The time offset once frames stamped with this belief are found `residual_s` late.
    pub fn time_offset_with(&self, residual_s: f64) -> f64 {
        self.time_offset_s + residual_s
    }

    /// The depth scale error once depth corrected by this belief is found to read
    /// `residual` long.
    pub fn depth_scale_error_with(&self, residual: f64) -> f64 {
        (1.0 + self.depth_scale_error) * (1.0 + residual) - 1.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::poses;
    use edgetrace_optics::Intrinsics;
    use edgetrace_robot::robot::RobotModel;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

    #[test]
    fn the_default_board_faces_the_robot_and_the_mover6_sees_it_from_many_poses() {
        let target = CalibrationConfig::default().target().unwrap();
        let middle = target.middle();
        assert!((middle - nalgebra::Point3::new(0.0, 0.62, 0.25)).norm() < 1e-9);
        // The print faces the robot: the board's -z points back towards the base.
        let facing = target.t_base_board.rotation * -Vector3::z();
        assert!(facing.dot(&-middle.coords.normalize()) > 0.9, "{facing}");
        let hand_eye = Isometry3::from_parts(
            Translation3::new(0.05, 0.0, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, -std::f64::consts::FRAC_PI_2),
        );
        let views = poses::plan_views(
            &RobotModel::mover6(),
            &Intrinsics::d435_848x480(),
            &hand_eye,
            &target,
            15,
        )
        .unwrap();
        assert_eq!(views.len(), 15);
    }

    #[test]
    fn from_every_planned_view_the_time_offset_sweep_turns_only_the_wrist() {
        let target = CalibrationConfig::default().target().unwrap();
        let hand_eye = Isometry3::from_parts(
            Translation3::new(0.05, 0.0, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, -std::f64::consts::FRAC_PI_2),
        );
        let robot = RobotModel::mover6();
        let intrinsics = Intrinsics::d435_848x480();
        let views = poses::plan_views(&robot, &intrinsics, &hand_eye, &target, 15).unwrap();
        // By 0.2 rad or more, the board in view all along.
        for view in &views {
            let end = poses::sweep_end(&robot, &intrinsics, &hand_eye, &target, view)
                .unwrap_or_else(|| panic!("no sweep from {view:?}"));
            let turned: Vec<f64> = view.iter().zip(&end).map(|(a, b)| (b - a).abs()).collect();
            assert!(
                turned[..5].iter().all(|d| *d == 0.0) && turned[5] >= 0.2,
                "{turned:?}"
            );
        }
    }

    #[test]
    fn bad_settings_are_named() {
        let bad = |c: CalibrationConfig| format!("{:#}", c.target().unwrap_err());
        let e = bad(CalibrationConfig {
            cols: 8,
            ..CalibrationConfig::default()
        });
        assert!(e.contains("[calibration] board"), "{e}");
        let e = bad(CalibrationConfig {
            joint_speed_fraction: 1.5,
            ..CalibrationConfig::default()
        });
        assert!(e.contains("joint_speed_fraction"), "{e}");
        let e = bad(CalibrationConfig {
            timeout_s: 0.0,
            ..CalibrationConfig::default()
        });
        assert!(e.contains("timeout_s"), "{e}");
    }
}
