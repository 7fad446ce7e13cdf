//! Full-pose inverse kinematics by damped least squares.
//!
//! Each iteration takes the 6-D pose error (position, and orientation as a
//! rotation vector, both in the base frame) and the geometric Jacobian from
//! [`RobotModel`]'s joint frames, and steps `Δq = Jᵀ (J Jᵀ + λ I)⁻¹ e` with
//! `λ = μ (½|e|² + λ₀)`: error-dependent damping (Sugihara 2011) that turns
//! into Gauss–Newton near the solution. Orientation rows are weighted by
//! [`ORIENTATION_WEIGHT_M`] so metres and radians are comparable. A step that
//! does not lower the error is retried with ten times the damping μ (the
//! Levenberg–Marquardt rule); no joint moves more than [`MAX_STEP_RAD`] per
//! step; every step is clamped into the joint limits, and joints pinned at a
//! limit and pushed outward are dropped from that step. After the seed, up to
//! [`IkOptions::restarts`] deterministic pseudo-random seeds within the
//! limits are tried.

use nalgebra::{Isometry3, Matrix6, Matrix6xX, Point3, Vector6};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use thiserror::Error;

use crate::reach::{ReachError, check_reach};
use crate::robot::RobotModel;

/// Metres per radian when position and orientation errors are combined.
pub const ORIENTATION_WEIGHT_M: f64 = 0.1;
/// Largest change of any joint in one step (rad).
pub const MAX_STEP_RAD: f64 = 0.4;
/// Seed of the restart generator, so solves are repeatable.
const RESTART_SEED: u64 = 0x6564_6765_7472_6163;
/// Damping floor λ₀ (m²).
const DAMPING_BIAS: f64 = 1e-6;
/// Damping multiplier μ beyond which a descent is considered stuck.
const MAX_DAMPING_MULTIPLIER: f64 = 1e6;

/// Tolerances and effort of [`solve`].
#[derive(Debug, Clone, PartialEq)]
pub struct IkOptions {
    /// Largest accepted flange position error (m).
    pub position_tolerance_m: f64,
    /// Largest accepted flange orientation error (rad).
    pub orientation_tolerance_rad: f64,
    /// Iterations per start (the seed, and each restart).
    pub max_iterations: usize,
    /// Extra pseudo-random starts within the limits, tried when the seed's
    /// descent fails; the generator is seeded with a constant.
    pub restarts: usize,
}

impl Default for IkOptions {
    fn default() -> Self {
        Self {
            position_tolerance_m: 1e-5,
            orientation_tolerance_rad: 1e-4,
            max_iterations: 100,
            restarts: 8,
        }
    }
}

/// Why [`solve`] found no configuration.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum IkError {
    /// Wrong seed length, non-finite seed or target, or invalid options.
    #[error("bad IK input: {0}")]
    BadInput(String),
    /// The flange target is farther from the shoulder than the arm reaches.
    #[error("target is {distance_m:.4} m from the shoulder, beyond the reach of {reach_m:.4} m")]
    Unreachable {
        /// Shoulder-to-target distance (m).
        distance_m: f64,
        /// The arm's maximum reach (m).
        reach_m: f64,
    },
    /// No start converged within the limits; the closest attempt's errors.
    #[error(
        "no solution within limits (best: {best_position_error_m:.3e} m, {best_orientation_error_rad:.3e} rad)"
    )]
    NoSolution {
        /// Flange position error of the best attempt (m).
        best_position_error_m: f64,
        /// Flange orientation error of the best attempt (rad).
        best_orientation_error_rad: f64,
    },
}

/// Joint angles that put the flange at `target` (`T_base_flange`) within the
/// tolerances and the joint limits.
///
/// The descent starts from `seed` (clamped into the limits). If it converges,
/// that solution is returned: a local descent stays on the seed's branch,
/// which keeps consecutive solves of a path continuous. Otherwise every
/// restart is tried and the converged solution nearest to `seed` (Euclidean
/// joint-space distance) is returned.
pub fn solve(
    robot: &RobotModel,
    target: &Isometry3<f64>,
    seed: &[f64],
    opts: &IkOptions,
) -> Result<Vec<f64>, IkError> {
    robot
        .check_len(seed)
        .map_err(|e| IkError::BadInput(format!("seed: {e}")))?;
    let finite_target = target.translation.vector.iter().all(|v| v.is_finite())
        && target.rotation.coords.iter().all(|v| v.is_finite());
    if !finite_target {
        return Err(IkError::BadInput("target is not finite".to_owned()));
    }
    let tolerances_ok = [opts.position_tolerance_m, opts.orientation_tolerance_rad]
        .iter()
        .all(|t| t.is_finite() && *t > 0.0);
    if !tolerances_ok || opts.max_iterations == 0 {
        return Err(IkError::BadInput(format!("options: {opts:?}")));
    }
    check_reach(robot, &Point3::from(target.translation.vector)).map_err(
        |ReachError::OutOfReach {
             distance_m,
             reach_m,
         }| IkError::Unreachable {
            distance_m,
            reach_m,
        },
    )?;

    let mut descent = Descent::new(robot, target, opts);
    let mut start = seed.to_vec();
    robot.clamp_to_limits(&mut start);
    if let Some(q) = descent.run(start) {
        return Ok(q);
    }
    let mut rng = StdRng::seed_from_u64(RESTART_SEED);
    let mut nearest: Option<(f64, Vec<f64>)> = None;
    for _ in 0..opts.restarts {
        let start = robot
            .joints
            .iter()
            .map(|j| rng.random_range(j.lower..=j.upper))
            .collect();
        if let Some(q) = descent.run(start) {
            let d = joint_distance(&q, seed);
            if nearest.as_ref().is_none_or(|(best, _)| d < *best) {
                nearest = Some((d, q));
            }
        }
    }
    nearest.map(|(_, q)| q).ok_or(IkError::NoSolution {
        best_position_error_m: descent.best.position_m,
        best_orientation_error_rad: descent.best.orientation_rad,
    })
}

/// Euclidean distance between two joint vectors (rad).
pub fn joint_distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// Flange pose error of one configuration.
#[derive(Debug, Clone, Copy)]
struct PoseError {
    /// `[Δp; w·Δθ]` in the base frame, `w` = [`ORIENTATION_WEIGHT_M`].
    weighted: Vector6<f64>,
    position_m: f64,
    orientation_rad: f64,
}

impl PoseError {
    fn new(target: &Isometry3<f64>, current: &Isometry3<f64>) -> Self {
        let dp = target.translation.vector - current.translation.vector;
        let dtheta = (target.rotation * current.rotation.inverse()).scaled_axis();
        let mut weighted = Vector6::zeros();
        weighted.fixed_rows_mut::<3>(0).copy_from(&dp);
        weighted
            .fixed_rows_mut::<3>(3)
            .copy_from(&(dtheta * ORIENTATION_WEIGHT_M));
        Self {
            weighted,
            position_m: dp.norm(),
            orientation_rad: dtheta.norm(),
        }
    }

    fn cost(&self) -> f64 {
        0.5 * self.weighted.norm_squared()
    }
}

/// One damped-least-squares descent, with buffers reused across starts.
struct Descent<'a> {
    robot: &'a RobotModel,
    target: &'a Isometry3<f64>,
    opts: &'a IkOptions,
    frames: Vec<Isometry3<f64>>,
    /// Weighted geometric Jacobian at the descent's current configuration.
    jacobian: Matrix6xX<f64>,
    /// The Jacobian with the columns of joints left out of a step zeroed.
    active: Matrix6xX<f64>,
    /// The lowest-cost error seen in any start.
    best: PoseError,
}

impl<'a> Descent<'a> {
    fn new(robot: &'a RobotModel, target: &'a Isometry3<f64>, opts: &'a IkOptions) -> Self {
        Self {
            robot,
            target,
            opts,
            frames: Vec::with_capacity(robot.dof() + 1),
            jacobian: Matrix6xX::zeros(robot.dof()),
            active: Matrix6xX::zeros(robot.dof()),
            best: PoseError {
                weighted: Vector6::repeat(f64::INFINITY),
                position_m: f64::INFINITY,
                orientation_rad: f64::INFINITY,
            },
        }
    }

    fn converged(&self, e: &PoseError) -> bool {
        e.position_m <= self.opts.position_tolerance_m
            && e.orientation_rad <= self.opts.orientation_tolerance_rad
    }

    /// Pose error at `q`; fills `frames` for the Jacobian.
    fn evaluate(&mut self, q: &[f64]) -> PoseError {
        let flange = self.robot.joint_frames_into(q, &mut self.frames);
        let e = PoseError::new(self.target, &flange);
        if e.cost() < self.best.cost() {
            self.best = e;
        }
        e
    }

    /// Geometric Jacobian (orientation rows weighted) at the configuration
    /// last passed to [`Self::evaluate`].
    fn fill_jacobian(&mut self) {
        let flange = self.frames[self.robot.dof()] * self.robot.t_last_flange;
        let p = flange.translation.vector;
        for (i, joint) in self.robot.joints.iter().enumerate() {
            let frame = &self.frames[i + 1];
            let z = frame.rotation * joint.axis.into_inner();
            let v = z.cross(&(p - frame.translation.vector));
            let mut col = self.jacobian.column_mut(i);
            col.fixed_rows_mut::<3>(0).copy_from(&v);
            col.fixed_rows_mut::<3>(3)
                .copy_from(&(z * ORIENTATION_WEIGHT_M));
        }
    }

    /// Damped step for error `e` and damping `lambda`, with the joints pinned
    /// at a limit and pushed outward left out; `None` if singular.
    fn step(&mut self, q: &[f64], e: &PoseError, lambda: f64) -> Option<Vec<f64>> {
        self.active.copy_from(&self.jacobian);
        let mut dq = self.damped_step(e, lambda)?;
        let mut dropped = false;
        for (i, joint) in self.robot.joints.iter().enumerate() {
            let pushed_out =
                (q[i] <= joint.lower && dq[i] < 0.0) || (q[i] >= joint.upper && dq[i] > 0.0);
            if pushed_out {
                self.active.column_mut(i).fill(0.0);
                dropped = true;
            }
        }
        if dropped {
            dq = self.damped_step(e, lambda)?;
        }
        let largest = dq.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        let scale = if largest > MAX_STEP_RAD {
            MAX_STEP_RAD / largest
        } else {
            1.0
        };
        let mut next: Vec<f64> = q.iter().zip(&dq).map(|(qi, d)| qi + scale * d).collect();
        self.robot.clamp_to_limits(&mut next);
        Some(next)
    }

    fn damped_step(&self, e: &PoseError, lambda: f64) -> Option<Vec<f64>> {
        let j = &self.active;
        let a: Matrix6<f64> = j * j.transpose() + Matrix6::identity() * lambda;
        let y = a.cholesky()?.solve(&e.weighted);
        Some((j.transpose() * y).iter().copied().collect())
    }

    /// Descends from `q` (within limits); the converged configuration, if any.
    fn run(&mut self, mut q: Vec<f64>) -> Option<Vec<f64>> {
        let mut e = self.evaluate(&q);
        self.fill_jacobian();
        let mut mu = 1.0;
        for _ in 0..self.opts.max_iterations {
            if self.converged(&e) {
                return Some(q);
            }
            let lambda = mu * (e.cost() + DAMPING_BIAS);
            if let Some(next) = self.step(&q, &e, lambda) {
                let en = self.evaluate(&next);
                if en.cost() < e.cost() {
                    q = next;
                    e = en;
                    self.fill_jacobian();
                    mu = (mu * 0.1).max(1.0);
                    continue;
                }
            }
            mu *= 10.0;
            if mu > MAX_DAMPING_MULTIPLIER {
                return None;
            }
        }
        self.converged(&e).then_some(q)
    }
}

#[cfg(test)]
mod scratch {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    #[test]
    fn explore() {
        let robot = RobotModel::mover6();
        let mut rng = StdRng::seed_from_u64(1);
        for r in [8, 32] {
        let opts = IkOptions { restarts: r, ..IkOptions::default() };
        let mut fails = 0;
        let n = 2000;
        for _ in 0..n {
            let q: Vec<f64> = robot.joints.iter().map(|j| rng.random_range(j.lower..=j.upper)).collect();
            let t = robot.forward(&q).unwrap();
            let seed: Vec<f64> = robot.joints.iter().map(|j| rng.random_range(j.lower..=j.upper)).collect();
            if solve(&robot, &t, &seed, &opts).is_err() { fails += 1; }
        }
        println!("far r={r}: {fails}/{n} fail");
        }
        let opts = IkOptions::default();
        let rot = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::FRAC_PI_2);
        for x in [0.40] {
            for iz in [0, 4] {
                let z = 0.17 + 0.025 * iz as f64;
                let mut prev = robot.home();
                for iy in 0..13 {
                    let y = -0.30 + 0.05 * iy as f64;
                    let t = Isometry3::from_parts(Translation3::new(x - 0.10, y, z), rot);
                    let q = solve(&robot, &t, &prev, &opts).unwrap();
                    println!("y {y:.2} z {z:.3}: {:?} d {:.3}", q.iter().map(|v| v.to_degrees().round()).collect::<Vec<_>>(), joint_distance(&q, &prev));
                    prev = q;
                }
            }
        }
    }
}
