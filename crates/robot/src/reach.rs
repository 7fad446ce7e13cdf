//! The reachability check of Clift et al. 2022, eq. (1): the Euclidean
//! distance `D` from the robot to a target, compared with the arm's reach.
//!
//! The paper adds the camera-to-base offset `o_t` to a camera-frame point;
//! here the target is already in the base frame (that offset applied), and
//! the distance is taken from the arm's [`RobotModel::shoulder`], the point
//! its reach is measured from.

use nalgebra::Point3;
use thiserror::Error;

use crate::robot::RobotModel;

/// Why a target fails the reachability check.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum ReachError {
    /// The target is farther from the shoulder than the arm reaches (or its
    /// distance is not a number).
    #[error("target is {distance_m:.4} m from the shoulder, beyond the reach of {reach_m:.4} m")]
    OutOfReach {
        /// Distance `D` from the shoulder to the target (m).
        distance_m: f64,
        /// The arm's [`RobotModel::max_reach`] (m).
        reach_m: f64,
    },
}

/// Eq. (1): `D = |target - shoulder|`; `Ok(D)` when `D <= max_reach`,
/// otherwise [`ReachError::OutOfReach`] (also for non-finite targets).
/// Passing is necessary, not sufficient: joint limits and orientation are
/// the inverse kinematics' business.
pub fn check_reach(
    robot: &RobotModel,
    flange_target_in_base: &Point3<f64>,
) -> Result<f64, ReachError> {
    let distance_m = (flange_target_in_base - robot.shoulder()).norm();
    let reach_m = robot.max_reach();
    if distance_m <= reach_m {
        Ok(distance_m)
    } else {
        Err(ReachError::OutOfReach {
            distance_m,
            reach_m,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn both_sides_of_the_boundary() {
        let robot = RobotModel::mover6();
        let reach = robot.max_reach();
        let dir = Vector3::new(1.0, 2.0, -0.5).normalize();
        let inside = robot.shoulder() + dir * (reach - 1e-6);
        let outside = robot.shoulder() + dir * (reach + 1e-6);
        let d = check_reach(&robot, &inside).unwrap();
        assert!((d - (reach - 1e-6)).abs() < 1e-12);
        match check_reach(&robot, &outside) {
            Err(ReachError::OutOfReach {
                distance_m,
                reach_m,
            }) => {
                assert!((distance_m - (reach + 1e-6)).abs() < 1e-12);
                assert_eq!(reach_m, reach);
            }
            other => panic!("expected OutOfReach, got {other:?}"),
        }
    }

    #[test]
    fn shoulder_itself_and_nan_target() {
        let robot = RobotModel::mover6();
        assert_eq!(check_reach(&robot, &robot.shoulder()), Ok(0.0));
        let nan = Point3::new(f64::NAN, 0.0, 0.0);
        assert!(check_reach(&robot, &nan).is_err());
    }

    #[test]
    fn paper_distance_is_measured_from_the_shoulder() {
        // The paper's workpiece at 500 mm in front of the base, at shoulder
        // height, is within the Mover6's reach; 600 mm is not.
        let robot = RobotModel::mover6();
        let z = robot.shoulder().z;
        assert_eq!(check_reach(&robot, &Point3::new(0.5, 0.0, z)), Ok(0.5));
        assert!(check_reach(&robot, &Point3::new(0.6, 0.0, z)).is_err());
    }
}
