//! Where the arm goes to look at the board: diverse camera poses on a cap in front of the
//! board (distance, tilt from the board's normal, roll about the view axis all varied), each
//! aimed at the board's middle through the cell's believed hand-eye transform, kept only if
//! inverse kinematics reaches it within the joint limits and the whole board (with a margin for
//! a wrong belief) projects inside the image; the order to visit them in; and the wrist turn the
//! time-offset sweep makes from the last view.

use edgetrace_optics::Intrinsics;
use edgetrace_robot::ik::{self, IkOptions};
use edgetrace_robot::robot::RobotModel;
use edgetrace_sim::Checkerboard;
use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng, rngs::StdRng};
use thiserror::Error;

/// Camera distance from the board's middle (m).
const DISTANCE_M: (f64, f64) = (0.30, 0.40);
/// Largest tilt of the view axis from the board's normal (rad).
const MAX_TILT_RAD: f64 = 0.45;
/// Largest roll about the view axis (rad).
const MAX_ROLL_RAD: f64 = 0.6;
/// Every board corner must project at least this far inside the image (pixels), so a
/// hand-eye belief a few degrees wrong still sees the whole board.
const IMAGE_MARGIN_PX: f64 = 50.0;
/// Candidates drawn per view asked for before giving up.
const CANDIDATES_PER_VIEW: usize = 30;
/// Generator seed: the same cell always gets the same views.
const SEED: u64 = 2024;

/// The fixed board and where it is in the robot's base frame.
#[derive(Debug, Clone)]
pub struct Target {
    pub board: Checkerboard,
    pub t_base_board: Isometry3<f64>,
}

impl Target {
    /// The middle of the board's corners, base frame.
    pub fn middle(&self) -> Point3<f64> {
        let corners = self.board.corners();
        let sum = corners.iter().map(|p| p.coords).sum::<Vector3<f64>>();
        self.t_base_board * Point3::from(sum / corners.len() as f64)
    }
}

#[derive(Debug, Error, PartialEq)]
#[error(
    "only {found} of {wanted} views are reachable with the board in full view \
     ({tried} candidate poses tried)"
)]
pub struct TooFewPoses {
    pub found: usize,
    pub wanted: usize,
    pub tried: usize,
}

/// Joint configurations for `count` diverse views of the target, in visiting order.
pub fn plan_views(
    robot: &RobotModel,
    intrinsics: &Intrinsics,
    t_flange_camera: &Isometry3<f64>,
    target: &Target,
    count: usize,
) -> Result<Vec<Vec<f64>>, TooFewPoses> {
    let mut rng = StdRng::seed_from_u64(SEED);
    let middle = target.middle();
    let board_rotation = target.t_base_board.rotation;
    // The board's normal towards the camera side (the print faces -z of the board frame).
    let normal = board_rotation * -Vector3::z();
    let board_down = board_rotation * Vector3::y();
    let options = IkOptions::default();
    let mut seed = robot.home();
    let mut views = Vec::new();
    let tries = count * CANDIDATES_PER_VIEW;
    for _ in 0..tries {
        if views.len() == count {
            break;
        }
        let distance = rng.random_range(DISTANCE_M.0..=DISTANCE_M.1);
        let tilt = MAX_TILT_RAD * rng.random::<f64>().sqrt();
        let azimuth = rng.random_range(0.0..std::f64::consts::TAU);
        let roll = rng.random_range(-MAX_ROLL_RAD..=MAX_ROLL_RAD);
        let t_base_camera = look_at(&middle, &normal, &board_down, distance, tilt, azimuth, roll);
        if !board_in_view(
            intrinsics,
            &(t_base_camera.inverse() * target.t_base_board),
            target,
        ) {
            continue;
        }
        let t_base_flange = t_base_camera * t_flange_camera.inverse();
        if let Ok(q) = ik::solve(robot, &t_base_flange, &seed, &options) {
            seed.clone_from(&q);
            views.push(q);
        }
    }
    if views.len() < count {
        return Err(TooFewPoses {
            found: views.len(),
            wanted: count,
            tried: tries,
        });
    }
    Ok(views)
}

/// The views reordered for a short tour from `start`, the time between two joint
/// configurations taken as the slowest joint's travel at its speed limit: nearest next view
/// first, then improved by reversing stretches of the tour (2-opt) while that shortens it.
pub fn visiting_order(robot: &RobotModel, start: &[f64], views: Vec<Vec<f64>>) -> Vec<Vec<f64>> {
    let time = |a: &[f64], b: &[f64]| {
        robot
            .joints
            .iter()
            .zip(a.iter().zip(b))
            .map(|(j, (x, y))| (x - y).abs() / j.max_velocity)
            .fold(0.0, f64::max)
    };
    let mut left = views;
    // tour[0] is the start; the views follow.
    let mut tour = vec![start.to_vec()];
    while !left.is_empty() {
        let at = tour.last().expect("the start");
        let next = (0..left.len())
            .min_by(|&a, &b| time(at, &left[a]).total_cmp(&time(at, &left[b])))
            .expect("views left");
        tour.push(left.swap_remove(next));
    }
    let n = tour.len();
    let mut improved = true;
    while improved {
        improved = false;
        for i in 1..n {
            for j in i + 1..n {
                // Reversing tour[i..=j] replaces the legs (i-1, i) and (j, j+1).
                let after = |k: usize| tour.get(k + 1);
                let before_cost = time(&tour[i - 1], &tour[i])
                    + after(j).map_or(0.0, |next| time(&tour[j], next));
                let after_cost = time(&tour[i - 1], &tour[j])
                    + after(j).map_or(0.0, |next| time(&tour[i], next));
                if after_cost < before_cost - 1e-9 {
                    tour[i..=j].reverse();
                    improved = true;
                }
            }
        }
    }
    tour.remove(0);
    tour
}

/// A camera pose `distance` from `middle`, its view axis tilted `tilt` from `-normal` towards
/// `azimuth`, image down along `down` before the `roll` about the view axis.
fn look_at(
    middle: &Point3<f64>,
    normal: &Vector3<f64>,
    down: &Vector3<f64>,
    distance: f64,
    tilt: f64,
    azimuth: f64,
    roll: f64,
) -> Isometry3<f64> {
    let across = down.cross(normal).normalize();
    let sideways = across * azimuth.cos() + down * azimuth.sin();
    let back = (normal * tilt.cos() + sideways * tilt.sin()).normalize();
    let position = middle + back * distance;
    let z = -back;
    let x = down.cross(&z).normalize();
    let y = z.cross(&x);
    let aim = Rotation3::from_basis_unchecked(&[x, y, z]);
    let rotation = UnitQuaternion::from_rotation_matrix(&aim)
        * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), roll);
    Isometry3::from_parts(Translation3::from(position.coords), rotation)
}

/// Whether every corner, and the square beyond each outer corner, projects inside the image
/// with the margin.
/// How far the last joint turns for the time-offset sweep, largest first (rad).
const SWEEP_RAD: [f64; 4] = [0.6, 0.45, 0.3, 0.2];
/// Points along the sweep at which the board is checked to be in view.
const SWEEP_CHECKS: usize = 10;

/// Where the time-offset sweep turns to from the view `from`: the last joint turned by the
/// largest of [`SWEEP_RAD`], either way, that keeps it within its limits and the whole board in
/// view all along (through the believed hand-eye); `None` if none does.
pub fn sweep_end(
    robot: &RobotModel,
    intrinsics: &Intrinsics,
    t_flange_camera: &Isometry3<f64>,
    target: &Target,
    from: &[f64],
) -> Option<Vec<f64>> {
    let last = from.len().checked_sub(1)?;
    let turned = |turn: f64| {
        let mut q = from.to_vec();
        q[last] += turn;
        q
    };
    let sees_board = |q: &[f64]| {
        robot.forward(q).is_ok_and(|flange| {
            let t_camera_board = (flange * t_flange_camera).inverse() * target.t_base_board;
            board_in_view(intrinsics, &t_camera_board, target)
        })
    };
    SWEEP_RAD
        .iter()
        .flat_map(|&angle| [angle, -angle])
        .find(|&turn| {
            robot.limit_violation(&turned(turn)).is_none()
                && (1..=SWEEP_CHECKS)
                    .all(|i| sees_board(&turned(turn * i as f64 / SWEEP_CHECKS as f64)))
        })
        .map(turned)
}

fn board_in_view(
    intrinsics: &Intrinsics,
    t_camera_board: &Isometry3<f64>,
    target: &Target,
) -> bool {
    let s = target.board.square_m();
    let (w, h) = (f64::from(intrinsics.width), f64::from(intrinsics.height));
    let (cols, rows) = (
        f64::from(target.board.cols()),
        f64::from(target.board.rows()),
    );
    let outline = [
        Point3::new(-s, -s, 0.0),
        Point3::new(cols * s, -s, 0.0),
        Point3::new(-s, rows * s, 0.0),
        Point3::new(cols * s, rows * s, 0.0),
    ];
    outline.iter().all(|p| {
        let p = t_camera_board * p;
        p.z > 0.0
            && intrinsics.project(&p).is_some_and(|[u, v]| {
                (IMAGE_MARGIN_PX..w - IMAGE_MARGIN_PX).contains(&u)
                    && (IMAGE_MARGIN_PX..h - IMAGE_MARGIN_PX).contains(&v)
            })
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tour_visits_every_view_once_and_is_no_longer_than_the_planned_order() {
        let robot = RobotModel::mover6();
        let start = robot.home();
        let mut rng = StdRng::seed_from_u64(3);
        let views: Vec<Vec<f64>> = (0..12)
            .map(|_| {
                robot
                    .joints
                    .iter()
                    .map(|j| rng.random_range(j.lower..=j.upper))
                    .collect()
            })
            .collect();
        let tour = visiting_order(&robot, &start, views.clone());
        assert_eq!(tour.len(), views.len());
        assert!(views.iter().all(|v| tour.contains(v)));
        let length = |order: &[Vec<f64>]| {
            let mut at = start.clone();
            let mut total = 0.0;
            for q in order {
                total += robot
                    .joints
                    .iter()
                    .zip(at.iter().zip(q))
                    .map(|(j, (x, y))| (x - y).abs() / j.max_velocity)
                    .fold(0.0, f64::max);
                at.clone_from(q);
            }
            total
        };
        assert!(
            length(&tour) < length(&views),
            "{} vs {}",
            length(&tour),
            length(&views)
        );
    }

    #[test]
    fn look_at_points_the_view_axis_at_the_middle() {
        let middle = Point3::new(0.6, 0.0, 0.25);
        let normal = -Vector3::x();
        let down = -Vector3::z();
        let pose = look_at(&middle, &normal, &down, 0.35, 0.3, 1.0, 0.2);
        let seen = pose.inverse_transform_point(&middle);
        assert!(seen.x.abs() < 1e-12 && seen.y.abs() < 1e-12);
        assert!((seen.z - 0.35).abs() < 1e-12);
        // Tilt is the angle between the view axis and the board's normal.
        let axis = pose.rotation * Vector3::z();
        assert!((axis.angle(&-normal) - 0.3).abs() < 1e-12);
    }
}
