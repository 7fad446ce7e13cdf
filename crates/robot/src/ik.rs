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
use rand::SeedableRng;
use rand::rngs::StdRng;
use thiserror::Error;

use crate::reach::{ReachError, check_reach};
use crate::robot::{LimitViolation, RobotModel};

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
    /// descent fails; the generator is seeded with a constant. With the
    /// default 32, about 0.1 % of reachable Mover6 poses fail from a random
    /// seed (0 % from a seed within 0.1 rad).
    pub restarts: usize,
}

impl Default for IkOptions {
    fn default() -> Self {
        Self {
            position_tolerance_m: 1e-5,
            orientation_tolerance_rad: 1e-4,
            max_iterations: 100,
            restarts: 32,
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
    /// The arm reaches the pose only outside its joint limits: a descent without
    /// limits converged, to a configuration with this violation.
    #[error("the pose needs a joint outside its limits: {0}")]
    JointLimit(LimitViolation),
    /// No start converged, with or without the limits; the closest attempt's errors.
    #[error(
        "no convergence from {starts} starts (best: {best_position_error_m:.3e} m, {best_orientation_error_rad:.3e} rad)"
    )]
    NoConvergence {
        /// Starts tried (the seed and the restarts).
        starts: usize,
        /// Flange position error of the best attempt (m).
        best_position_error_m: f64,
        /// Flange orientation error of the best attempt (rad).
        best_orientation_error_rad: f64,
    },
}

/// A seed's solution that moves some joint more than this from the seed (rad) may have left
/// the seed's branch: the restarts are tried too, and the nearest solution wins.
const BRANCH_JUMP_RAD: f64 = 0.5;

/// Joint angles that put the flange at `target` (`T_base_flange`) within the
/// tolerances and the joint limits.
///
/// The descent starts from `seed` (clamped into the limits). If it converges
/// close to the seed (no joint moved more than [`BRANCH_JUMP_RAD`]), that
/// solution is returned: a local descent stays on the seed's branch, which
/// keeps consecutive solves of a path continuous. Otherwise every restart is
/// tried and the converged solution nearest to `seed` (Euclidean joint-space
/// distance) is returned. Joints whose range spans more than a turn are
/// wrapped by whole turns towards the seed (within limits) before comparing.
///
/// Failures say why: [`IkError::Unreachable`] (eq. 1), [`IkError::JointLimit`]
/// (solvable only outside the limits), [`IkError::NoConvergence`].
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

    let mut descent = Descent::new(robot, target, opts, true);
    let mut start = seed.to_vec();
    robot.clamp_to_limits(&mut start);
    let mut nearest: Option<(f64, Vec<f64>)> = None;
    let mut consider = |mut q: Vec<f64>| {
        wrap_towards(robot, &mut q, seed);
        let d = joint_distance(&q, seed);
        if nearest.as_ref().is_none_or(|(best, _)| d < *best) {
            nearest = Some((d, q));
        }
    };
    if let Some(q) = descent.run(start.clone()) {
        if max_joint_change(&q, seed) <= BRANCH_JUMP_RAD {
            return Ok(q);
        }
        consider(q);
    }
    let mut rng = StdRng::seed_from_u64(RESTART_SEED);
    for _ in 0..opts.restarts {
        if let Some(q) = descent.run(robot.random_configuration(&mut rng)) {
            consider(q);
        }
    }
    if let Some((_, q)) = nearest {
        return Ok(q);
    }
    // Nothing within the limits: does the pose exist outside them?
    let mut free = Descent::new(robot, target, opts, false);
    let mut rng = StdRng::seed_from_u64(RESTART_SEED);
    let starts = std::iter::once(start)
        .chain((0..opts.restarts.min(8)).map(|_| robot.random_configuration(&mut rng)));
    for start in starts {
        if let Some(q) = free.run(start)
            && let Some(violation) = robot.limit_violation(&q)
        {
            return Err(IkError::JointLimit(violation));
        }
    }
    Err(IkError::NoConvergence {
        starts: opts.restarts + 1,
        best_position_error_m: descent.best.position_m,
        best_orientation_error_rad: descent.best.orientation_rad,
    })
}

/// Shifts each joint of `q` by whole turns towards `reference`: to the nearest value a whole
/// number of turns away that is within limits (or by one turn less, if that one is not).
fn wrap_towards(robot: &RobotModel, q: &mut [f64], reference: &[f64]) {
    use std::f64::consts::TAU;
    for ((j, qi), r) in robot.joints.iter().zip(q.iter_mut()).zip(reference) {
        let turns = ((*r - *qi) / TAU).round();
        if turns == 0.0 {
            continue;
        }
        if let Some(shifted) = [turns, turns - turns.signum()]
            .into_iter()
            .filter(|k| *k != 0.0)
            .map(|k| *qi + k * TAU)
            .find(|v| j.within_limits(*v))
        {
            *qi = shifted;
        }
    }
}

/// Largest change of any one joint between `a` and `b` (rad).
pub fn max_joint_change(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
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
    /// Whether steps are kept within the joint limits.
    limited: bool,
}

impl<'a> Descent<'a> {
    fn new(
        robot: &'a RobotModel,
        target: &'a Isometry3<f64>,
        opts: &'a IkOptions,
        limited: bool,
    ) -> Self {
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
            limited,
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
            let pushed_out = self.limited
                && ((q[i] <= joint.lower && dq[i] < 0.0) || (q[i] >= joint.upper && dq[i] > 0.0));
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
        if self.limited {
            self.robot.clamp_to_limits(&mut next);
        }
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
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    /// Asserts `q` is within limits and puts the flange on `target`.
    fn assert_solves(robot: &RobotModel, target: &Isometry3<f64>, q: &[f64], opts: &IkOptions) {
        assert_eq!(robot.limit_violation(q), None, "{q:?}");
        let reached = robot.forward(q).unwrap();
        let dp = (reached.translation.vector - target.translation.vector).norm();
        let dr = reached.rotation.angle_to(&target.rotation);
        assert!(
            dp <= opts.position_tolerance_m * 1.0001,
            "position error {dp}"
        );
        assert!(
            dr <= opts.orientation_tolerance_rad * 1.0001,
            "orientation error {dr}"
        );
    }

    #[test]
    fn round_trips_from_perturbed_seeds() {
        let robot = RobotModel::mover6();
        let opts = IkOptions::default();
        let mut rng = StdRng::seed_from_u64(11);
        for _ in 0..500 {
            let q = robot.random_configuration(&mut rng);
            let target = robot.forward(&q).unwrap();
            let seed: Vec<f64> = q.iter().map(|v| v + rng.random_range(-0.1..0.1)).collect();
            let sol = solve(&robot, &target, &seed, &opts)
                .unwrap_or_else(|e| panic!("{e} for q = {q:?}"));
            assert_solves(&robot, &target, &sol, &opts);
        }
    }

    fn ur5e() -> RobotModel {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/robots/ur5e.urdf");
        crate::urdf::load(&path).unwrap()
    }

    #[test]
    fn ur5e_round_trips_and_stays_near_the_seed() {
        let robot = ur5e();
        let opts = IkOptions::default();
        let mut rng = StdRng::seed_from_u64(13);
        let mut solved = 0;
        let n = 300;
        for _ in 0..n {
            let q = robot.random_configuration(&mut rng);
            let target = robot.forward(&q).unwrap();
            let seed: Vec<f64> = q.iter().map(|v| v + rng.random_range(-0.1..0.1)).collect();
            // Near a singularity (wrist 2 at 0 or π, arm stretched) a pose may not converge.
            if let Ok(sol) = solve(&robot, &target, &seed, &opts) {
                assert_solves(&robot, &target, &sol, &opts);
                // The seed's own branch, not another solution of the pose (or a turn away).
                assert!(max_joint_change(&sol, &q) < 0.2, "{sol:?} vs {q:?}");
                solved += 1;
            }
        }
        assert!(solved >= n - 3, "only {solved}/{n} solved");
    }

    #[test]
    fn solutions_are_wrapped_by_whole_turns_towards_the_seed_within_limits() {
        use std::f64::consts::TAU;
        // The UR5e's joints turn ±2π: a joint a turn away from the seed comes back.
        let robot = ur5e();
        let seed = [5.0, -1.2, 1.5, -1.9, -1.6, 0.9];
        let mut q = vec![5.1 - TAU, -1.2, 1.5 + TAU, -1.9, -1.6, 0.9];
        wrap_towards(&robot, &mut q, &seed);
        assert!(
            max_joint_change(&q, &[5.1, -1.2, 1.5, -1.9, -1.6, 0.9]) < 1e-12,
            "{q:?}"
        );
        // Two turns would leave the limits: one turn is as near as it gets.
        let mut q = vec![-6.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        wrap_towards(&robot, &mut q, &[6.2, 0.0, 0.0, 0.0, 0.0, 0.0]);
        assert!((q[0] - (TAU - 6.0)).abs() < 1e-12, "{q:?}");
        // The Mover6's joints turn less than a turn: nothing moves.
        let mover6 = RobotModel::mover6();
        let mut q = vec![0.1; 6];
        wrap_towards(&mover6, &mut q, &[0.1 + TAU; 6]);
        assert_eq!(q, vec![0.1; 6]);
    }

    #[test]
    fn far_seeds_mostly_solve_and_solutions_are_valid() {
        let robot = RobotModel::mover6();
        let opts = IkOptions::default();
        let mut rng = StdRng::seed_from_u64(12);
        let n = 200;
        let mut solved = 0;
        for _ in 0..n {
            let target = robot
                .forward(&robot.random_configuration(&mut rng))
                .unwrap();
            let seed = robot.random_configuration(&mut rng);
            if let Ok(sol) = solve(&robot, &target, &seed, &opts) {
                assert_solves(&robot, &target, &sol, &opts);
                solved += 1;
            }
        }
        assert!(solved >= n - 2, "only {solved}/{n} solved");
    }

    #[test]
    fn from_home_to_a_far_pose() {
        let robot = RobotModel::mover6();
        let opts = IkOptions::default();
        let q = [-1.8, 0.8, 0.9, 1.5, -0.9, -1.2];
        let target = robot.forward(&q).unwrap();
        let sol = solve(&robot, &target, &robot.home(), &opts).unwrap();
        assert_solves(&robot, &target, &sol, &opts);
    }

    #[test]
    fn exact_seed_is_returned_and_seed_outside_limits_is_clamped() {
        let robot = RobotModel::mover6();
        let opts = IkOptions::default();
        let q = vec![0.2, 0.1, -0.3, 0.4, 0.5, -0.6];
        let target = robot.forward(&q).unwrap();
        assert_eq!(solve(&robot, &target, &q, &opts).unwrap(), q);
        let sol = solve(&robot, &target, &[10.0; 6], &opts).unwrap();
        assert_solves(&robot, &target, &sol, &opts);
    }

    #[test]
    fn far_target_is_unreachable() {
        let robot = RobotModel::mover6();
        let target = Isometry3::translation(1.0, 0.0, robot.shoulder().z);
        match solve(&robot, &target, &robot.home(), &IkOptions::default()) {
            Err(IkError::Unreachable {
                distance_m,
                reach_m,
            }) => {
                assert!((distance_m - 1.0).abs() < 1e-12);
                assert_eq!(reach_m, robot.max_reach());
            }
            other => panic!("expected Unreachable, got {other:?}"),
        }
    }

    #[test]
    fn a_pose_beyond_the_limits_is_reported_as_a_joint_limit() {
        // 0.3 m in front of the base, flange z pointing back at the base: the
        // position is within reach but the joint limits forbid the pose.
        let robot = RobotModel::mover6();
        let p = Translation3::new(0.30, 0.0, 0.30);
        let back =
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -std::f64::consts::FRAC_PI_2);
        assert!((back * Vector3::z() + Vector3::x()).norm() < 1e-12);
        let target = Isometry3::from_parts(p, back);
        assert!(check_reach(&robot, &Point3::from(p.vector)).is_ok());
        let opts = IkOptions {
            restarts: 100,
            ..IkOptions::default()
        };
        match solve(&robot, &target, &robot.home(), &opts) {
            Err(e @ IkError::JointLimit(v)) => {
                let j = &robot.joints[v.joint];
                assert!(!j.within_limits(v.value), "{v}");
                assert_eq!((v.lower, v.upper), (j.lower, j.upper));
                assert!(e.to_string().contains("outside its limits"), "{e}");
            }
            other => panic!("expected JointLimit, got {other:?}"),
        }
    }

    #[test]
    fn too_few_iterations_is_no_convergence() {
        let robot = RobotModel::mover6();
        let target = robot.forward(&[-1.8, 0.8, 0.9, 1.5, -0.9, -1.2]).unwrap();
        let opts = IkOptions {
            max_iterations: 1,
            restarts: 3,
            ..IkOptions::default()
        };
        match solve(&robot, &target, &robot.home(), &opts) {
            Err(IkError::NoConvergence {
                starts,
                best_position_error_m,
                best_orientation_error_rad,
            }) => {
                assert_eq!(starts, 4);
                assert!(
                    best_position_error_m.is_finite() && best_orientation_error_rad.is_finite()
                );
                assert!(
                    best_position_error_m > opts.position_tolerance_m
                        || best_orientation_error_rad > opts.orientation_tolerance_rad
                );
            }
            other => panic!("expected NoConvergence, got {other:?}"),
        }
    }

    #[test]
    fn bad_input() {
        let robot = RobotModel::mover6();
        let opts = IkOptions::default();
        let target = robot.forward(&robot.home()).unwrap();
        let bad =
            |r: Result<Vec<f64>, IkError>| assert!(matches!(r, Err(IkError::BadInput(_))), "{r:?}");
        bad(solve(&robot, &target, &[0.0; 5], &opts));
        bad(solve(&robot, &target, &[0.0; 7], &opts));
        bad(solve(
            &robot,
            &target,
            &[0.0, 0.0, f64::NAN, 0.0, 0.0, 0.0],
            &opts,
        ));
        let nan_target = Isometry3::translation(f64::NAN, 0.0, 0.3);
        bad(solve(&robot, &nan_target, &robot.home(), &opts));
        let zero_tol = IkOptions {
            position_tolerance_m: 0.0,
            ..IkOptions::default()
        };
        bad(solve(&robot, &target, &robot.home(), &zero_tol));
    }

    /// The default cell: tool 0.10 m along flange z, pointing along base +x
    /// (flange z = +x, flange x = -z), tool point at x = 0.40 m over
    /// y ∈ [-0.30, 0.30] (13 points), z ∈ [0.17, 0.27] (5 rows). Each row is
    /// swept in y from the previous solution (the first from home) and must
    /// stay on one wrist branch, moving no joint more than 25° per 5 cm.
    #[test]
    fn default_cell_grid_is_reachable_with_continuity() {
        let robot = RobotModel::mover6();
        let opts = IkOptions::default();
        let tool = Isometry3::translation(0.0, 0.0, 0.10);
        let along_x =
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::FRAC_PI_2);
        assert!((along_x * Vector3::z() - Vector3::x()).norm() < 1e-12);
        assert!((along_x * Vector3::x() + Vector3::z()).norm() < 1e-12);
        for iz in 0..5 {
            let z = 0.17 + 0.025 * f64::from(iz);
            let mut prev: Option<Vec<f64>> = None;
            for iy in 0..13 {
                let y = -0.30 + 0.05 * f64::from(iy);
                let t_base_tool = Isometry3::from_parts(Translation3::new(0.40, y, z), along_x);
                let target = t_base_tool * tool.inverse();
                let seed = prev.clone().unwrap_or_else(|| robot.home());
                let q = solve(&robot, &target, &seed, &opts)
                    .unwrap_or_else(|e| panic!("tool at (0.40, {y:.2}, {z:.3}): {e}"));
                assert_solves(&robot, &target, &q, &opts);
                let tool_p = (robot.forward(&q).unwrap() * tool).translation.vector;
                assert!((tool_p - Vector3::new(0.40, y, z)).norm() < 1.1e-5);
                // One wrist branch: joint5 bent the same way throughout.
                assert!(q[4] < -0.3, "wrist flip at y {y:.2} z {z:.3}: {q:?}");
                if let Some(p) = &prev {
                    let jump = q
                        .iter()
                        .zip(p)
                        .map(|(a, b)| (a - b).abs())
                        .fold(0.0, f64::max);
                    assert!(
                        jump < 25f64.to_radians(),
                        "jump {jump} rad at y {y:.2} z {z:.3}"
                    );
                }
                prev = Some(q);
            }
        }
    }
}
