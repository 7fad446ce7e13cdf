//! A simulated arm: joint positions that follow a validated trajectory, linearly interpolated
//! in joint space, never outside a joint's position limits nor over its velocity or acceleration
//! limit (a command that would be is refused and counted by reason).
//! Time is passed in (seconds on a monotonic clock), so the logic is testable without waiting.

use edgetrace_kinematics::robot::RobotModel;
use edgetrace_kinematics::trajectory::{self, LimitError, StartState};
use thiserror::Error;

/// Why a trajectory was refused. The arm keeps its current state when it refuses one.
#[derive(Debug, Error, PartialEq)]
pub enum Rejection {
    #[error("trajectory {0} has no points")]
    Empty(u64),
    #[error("trajectory id must be > 0")]
    ZeroId,
    #[error("point {point} has {got} joint values, the robot has {expected}")]
    WrongLength {
        point: usize,
        got: usize,
        expected: usize,
    },
    #[error("point {point} is not finite")]
    NotFinite { point: usize },
    #[error("point {point}: time_from_start {time:.4} s does not increase")]
    TimeNotIncreasing { point: usize, time: f64 },
    #[error("trajectory {0} to continue is not the one running")]
    NotRunning(u64),
    #[error(
        "splice at {at:.3} s is not ahead of the arm ({elapsed:.3} s) and before the end ({end:.3} s)"
    )]
    SpliceOutside { at: f64, elapsed: f64, end: f64 },
    /// It would break a position, velocity or acceleration limit.
    #[error(transparent)]
    Limit(#[from] LimitError),
}

/// Refusals since the driver started, by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Refusals {
    /// Every refused command.
    pub total: u64,
    /// Refused for a joint position outside its limits.
    pub position: u64,
    /// Refused for a joint speed over its limit.
    pub velocity: u64,
    /// Refused for a joint acceleration over its limit.
    pub acceleration: u64,
}

impl Refusals {
    fn count(&mut self, rejection: &Rejection) {
        self.total += 1;
        match rejection {
            Rejection::Limit(LimitError::Position { .. }) => self.position += 1,
            Rejection::Limit(LimitError::Velocity { .. }) => self.velocity += 1,
            Rejection::Limit(LimitError::Acceleration { .. }) => self.acceleration += 1,
            _ => {}
        }
    }
}

/// What the arm is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Motion {
    Idle,
    Moving,
    Stopped,
    Watchdog,
    /// The last trajectory was refused while the arm stood still; it stays where it is.
    Refused,
}

struct Active {
    id: u64,
    started_at: f64,
    /// (time from start, positions), beginning with the position the motion started from.
    points: Vec<(f64, Vec<f64>)>,
}

pub struct SimArm {
    robot: RobotModel,
    positions: Vec<f64>,
    velocities: Vec<f64>,
    motion: Motion,
    active: Option<Active>,
    last_trajectory_id: u64,
    last_command_at: f64,
    watchdog_s: f64,
    refusals: Refusals,
    message: String,
}

/// Allowance over a joint's velocity and acceleration limits for rounding in the commander's
/// timing.
const LIMIT_TOLERANCE: f64 = 1.02;

impl SimArm {
    pub fn new(robot: RobotModel, initial: Vec<f64>, watchdog_s: f64) -> Self {
        let n = robot.dof();
        Self {
            robot,
            positions: initial,
            velocities: vec![0.0; n],
            motion: Motion::Idle,
            active: None,
            last_trajectory_id: 0,
            last_command_at: 0.0,
            watchdog_s,
            refusals: Refusals::default(),
            message: String::new(),
        }
    }

    pub fn robot(&self) -> &RobotModel {
        &self.robot
    }
    pub fn positions(&self) -> &[f64] {
        &self.positions
    }
    pub fn velocities(&self) -> &[f64] {
        &self.velocities
    }
    pub fn motion(&self) -> Motion {
        self.motion
    }
    pub fn trajectory_id(&self) -> u64 {
        self.last_trajectory_id
    }
    pub fn refusals(&self) -> Refusals {
        self.refusals
    }
    /// Seconds into the trajectory being executed (0 when none is).
    pub fn trajectory_time(&self, now: f64) -> f64 {
        self.active.as_ref().map_or(0.0, |a| now - a.started_at)
    }
    pub fn message(&self) -> &str {
        &self.message
    }

    /// Starts a trajectory (replacing any motion in progress) or refuses it, counting the refusal.
    pub fn start(
        &mut self,
        id: u64,
        points: &[(f64, Vec<f64>)],
        now: f64,
    ) -> Result<(), Rejection> {
        match self.validate(id, points) {
            Ok(()) => {
                let mut all = vec![(0.0, self.positions.clone())];
                all.extend(points.iter().cloned());
                self.active = Some(Active {
                    id,
                    started_at: now,
                    points: all,
                });
                self.last_trajectory_id = id;
                self.last_command_at = now;
                self.motion = Motion::Moving;
                self.message.clear();
                Ok(())
            }
            Err(rejection) => {
                self.refusals.count(&rejection);
                self.last_trajectory_id = id;
                if self.motion != Motion::Moving {
                    self.motion = Motion::Refused;
                }
                self.message = format!("rejected trajectory {id}: {rejection}");
                Err(rejection)
            }
        }
    }

    fn validate_form(&self, id: u64, points: &[(f64, Vec<f64>)]) -> Result<(), Rejection> {
        if id == 0 {
            return Err(Rejection::ZeroId);
        }
        if points.is_empty() {
            return Err(Rejection::Empty(id));
        }
        let mut previous_time = 0.0;
        for (point, (time, q)) in points.iter().enumerate() {
            if q.len() != self.robot.dof() {
                return Err(Rejection::WrongLength {
                    point,
                    got: q.len(),
                    expected: self.robot.dof(),
                });
            }
            if !time.is_finite() || q.iter().any(|v| !v.is_finite()) {
                return Err(Rejection::NotFinite { point });
            }
            if *time <= previous_time {
                return Err(Rejection::TimeNotIncreasing { point, time: *time });
            }
            previous_time = *time;
        }
        Ok(())
    }

    /// Checks a new trajectory: its form, then its limits from the arm's current state (a
    /// trajectory replacing a motion starts from the arm's current velocity).
    fn validate(&self, id: u64, points: &[(f64, Vec<f64>)]) -> Result<(), Rejection> {
        self.validate_form(id, points)?;
        let start = StartState {
            positions: &self.positions,
            velocities: &self.velocities,
            interval_s: 0.0,
        };
        trajectory::check(&self.robot, start, points, LIMIT_TOLERANCE)?;
        Ok(())
    }

    /// Replaces the rest of the running trajectory `continues` from `at` seconds on its clock
    /// with `points` (times counted from the splice), or refuses, counting the refusal. The
    /// motion keeps its clock and takes the new id. Limits are checked across the join, so a
    /// continuation at speed is accepted where a fresh start from rest would not be.
    pub fn splice(
        &mut self,
        id: u64,
        continues: u64,
        at: f64,
        points: &[(f64, Vec<f64>)],
        now: f64,
    ) -> Result<(), Rejection> {
        match self.validate_splice(id, continues, at, points, now) {
            Ok(q_at) => {
                let active = self.active.as_mut().expect("validated: a motion runs");
                active.points.retain(|(t, _)| *t < at);
                active.points.push((at, q_at));
                active
                    .points
                    .extend(points.iter().map(|(t, q)| (at + t, q.clone())));
                active.id = id;
                self.last_trajectory_id = id;
                self.last_command_at = now;
                Ok(())
            }
            Err(rejection) => {
                self.refusals.count(&rejection);
                self.message = format!("rejected trajectory {id}: {rejection}");
                Err(rejection)
            }
        }
    }

    fn validate_splice(
        &self,
        id: u64,
        continues: u64,
        at: f64,
        points: &[(f64, Vec<f64>)],
        now: f64,
    ) -> Result<Vec<f64>, Rejection> {
        self.validate_form(id, points)?;
        let Some(active) = self.active.as_ref().filter(|a| a.id == continues) else {
            return Err(Rejection::NotRunning(continues));
        };
        let elapsed = now - active.started_at;
        let end = active.points.last().map_or(0.0, |p| p.0);
        if !(at.is_finite() && at > elapsed && at < end) {
            return Err(Rejection::SpliceOutside { at, elapsed, end });
        }
        let (first, rest) = active.points.split_first().expect("a motion has points");
        let (q_at, v_at, interval_s) = trajectory::state_at(&first.1, rest, at);
        let start = StartState {
            positions: &q_at,
            velocities: &v_at,
            interval_s,
        };
        trajectory::check(&self.robot, start, points, LIMIT_TOLERANCE)?;
        Ok(q_at)
    }

    /// A keep-alive from the commander of trajectory `id`.
    pub fn keep_alive(&mut self, id: u64, now: f64) {
        if self.active.as_ref().is_some_and(|a| a.id == id) {
            self.last_command_at = now;
        }
    }

    /// Stops at once, where the arm is.
    pub fn stop(&mut self, reason: &str) {
        self.active = None;
        self.motion = Motion::Stopped;
        self.velocities.iter_mut().for_each(|v| *v = 0.0);
        self.message = format!("stopped: {reason}");
    }

    /// Advances the arm to time `now`.
    pub fn step(&mut self, now: f64) {
        let Some(active) = &self.active else {
            self.velocities.iter_mut().for_each(|v| *v = 0.0);
            return;
        };
        if now - self.last_command_at > self.watchdog_s {
            self.active = None;
            self.motion = Motion::Watchdog;
            self.velocities.iter_mut().for_each(|v| *v = 0.0);
            self.message = format!(
                "watchdog: no command for {:.3} s during trajectory {}",
                now - self.last_command_at,
                self.last_trajectory_id
            );
            return;
        }
        let t = now - active.started_at;
        let points = &active.points;
        let (last_time, last_q) = points.last().expect("a motion has points");
        if t >= *last_time {
            self.positions = last_q.clone();
            self.velocities.iter_mut().for_each(|v| *v = 0.0);
            self.active = None;
            self.motion = Motion::Idle;
            return;
        }
        let i = points.partition_point(|(time, _)| *time <= t);
        let (t0, q0) = &points[i - 1];
        let (t1, q1) = &points[i];
        let s = (t - t0) / (t1 - t0);
        for j in 0..self.positions.len() {
            self.positions[j] = q0[j] + s * (q1[j] - q0[j]);
            self.velocities[j] = (q1[j] - q0[j]) / (t1 - t0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn arm() -> SimArm {
        let robot = RobotModel::mover6();
        let home = robot.home();
        SimArm::new(robot, home, 0.5)
    }

    #[test]
    fn follows_a_trajectory_and_ends_idle_at_its_last_point() {
        let mut arm = arm();
        let mut target = arm.positions().to_vec();
        target[0] += 0.2;
        arm.start(1, &[(1.0, target.clone())], 10.0).unwrap();
        arm.step(10.5);
        assert_eq!(arm.motion(), Motion::Moving);
        assert!((arm.positions()[0] - (target[0] - 0.1)).abs() < 1e-9);
        assert!((arm.velocities()[0] - 0.2).abs() < 1e-9);
        arm.keep_alive(1, 10.8);
        arm.step(11.2);
        assert_eq!(arm.motion(), Motion::Idle);
        assert_eq!(arm.positions(), target.as_slice());
    }

    #[test]
    fn refuses_and_counts_each_limit_violation_by_reason() {
        let mut arm = arm();
        let start = arm.positions().to_vec();
        let mut beyond = start.clone();
        beyond[1] = arm.robot().joints[1].upper + 0.01;
        assert!(matches!(
            arm.start(1, &[(10.0, beyond)], 0.0),
            Err(Rejection::Limit(LimitError::Position { joint: 1, .. }))
        ));
        let mut fast = start.clone();
        fast[0] += 1.0; // 1 rad in 0.1 s, far over 30 deg/s
        assert!(matches!(
            arm.start(2, &[(0.1, fast)], 0.0),
            Err(Rejection::Limit(LimitError::Velocity { joint: 0, .. }))
        ));
        // Under the speed limit, but from rest to 0.45 rad/s within 20 ms.
        let mut sudden = start.clone();
        sudden[2] += 0.009;
        let mut on = sudden.clone();
        on[2] += 0.18;
        assert!(matches!(
            arm.start(3, &[(0.02, sudden), (0.42, on)], 0.0),
            Err(Rejection::Limit(LimitError::Acceleration { joint: 2, .. }))
        ));
        assert!(matches!(
            arm.start(4, &[(1.0, vec![0.0; 3])], 0.0),
            Err(Rejection::WrongLength { .. })
        ));
        assert!(matches!(
            arm.start(5, &[(1.0, start.clone()), (1.0, start.clone())], 0.0),
            Err(Rejection::TimeNotIncreasing { point: 1, .. })
        ));
        assert_eq!(
            arm.refusals(),
            Refusals {
                total: 5,
                position: 1,
                velocity: 1,
                acceleration: 1
            }
        );
        assert_eq!(
            arm.positions(),
            start.as_slice(),
            "a refused command moved the arm"
        );
        assert_eq!(arm.motion(), Motion::Refused);
    }

    #[test]
    fn a_planned_joint_move_is_accepted_but_replacing_a_motion_with_a_start_from_rest_is_not() {
        let mut arm = arm();
        let mut target = arm.positions().to_vec();
        target[0] += 0.5;
        let plan = trajectory::joint_move(arm.robot(), arm.positions(), &target, 0.8);
        arm.start(1, &plan, 0.0).unwrap();
        arm.keep_alive(1, 0.4 * plan.last().unwrap().0);
        arm.step(0.4 * plan.last().unwrap().0);
        assert!(arm.velocities()[0] > 0.1);
        // The same plan again from here would demand an instant stop of joint 1.
        let again = trajectory::joint_move(arm.robot(), arm.positions(), &target, 0.8);
        assert!(matches!(
            arm.start(2, &again, 0.4 * plan.last().unwrap().0),
            Err(Rejection::Limit(LimitError::Acceleration { joint: 0, .. }))
        ));
        assert_eq!(arm.motion(), Motion::Moving, "a refusal stopped the motion");
        let end = plan.last().unwrap().0;
        for i in 1..=20 {
            arm.keep_alive(1, end * i as f64 / 20.0);
            arm.step(end * i as f64 / 20.0);
        }
        arm.step(end + 0.01);
        assert_eq!(arm.motion(), Motion::Idle);
        assert_eq!(arm.positions(), target.as_slice());
    }

    #[test]
    fn a_splice_continues_a_motion_without_stopping_and_a_bad_one_is_refused() {
        let mut arm = arm();
        let from = arm.positions().to_vec();
        let mut target = from.clone();
        target[0] += 0.3;
        let first = trajectory::joint_move(arm.robot(), &from, &target, 0.5);
        arm.start(1, &first, 0.0).unwrap();
        arm.keep_alive(1, 0.5);
        arm.step(0.5);
        let late = [(1.0, target.clone())];
        assert!(matches!(
            arm.splice(2, 1, 0.2, &late, 0.5),
            Err(Rejection::SpliceOutside { .. })
        ));
        assert_eq!(
            arm.splice(3, 9, 1.0, &late, 0.5),
            Err(Rejection::NotRunning(9))
        );
        // Stopping dead at the join breaks the acceleration limit.
        let (q_at, v_at, _) = trajectory::state_at(&from, &first, 1.0);
        assert!(matches!(
            arm.splice(
                4,
                1,
                1.0,
                &[(0.04, q_at.clone()), (2.0, target.clone())],
                0.5
            ),
            Err(Rejection::Limit(LimitError::Acceleration { joint: 0, .. }))
        ));
        assert_eq!(arm.refusals().total, 3);
        assert_eq!(arm.refusals().acceleration, 1);
        // Holding the speed the arm has at the splice for a second, then a ramp down, is taken.
        let speed = v_at[0];
        assert!(speed > 0.05, "{speed}");
        let a = trajectory::max_acceleration(&arm.robot().joints[0]) * 0.5;
        let (mut q, mut v, mut t) = (q_at.clone(), speed, 0.0);
        let mut on = Vec::new();
        while v > 0.0 {
            if t >= 1.0 {
                v = (v - a * 0.04).max(0.0);
            }
            q[0] += v * 0.04;
            t += 0.04;
            on.push((t, q.clone()));
        }
        arm.splice(5, 1, 1.0, &on, 0.5).unwrap();
        assert_eq!(arm.trajectory_id(), 5);
        let mut now = 0.5;
        let mut slowest = f64::INFINITY;
        while arm.motion() == Motion::Moving {
            now += 0.01;
            arm.keep_alive(5, now);
            arm.step(now);
            if (0.9..1.9).contains(&now) {
                slowest = slowest.min(arm.velocities()[0]);
            }
        }
        assert!(
            slowest > 0.9 * speed,
            "slowed to {slowest} rad/s at the join"
        );
        assert!((arm.positions()[0] - q[0]).abs() < 1e-9);
        assert_eq!(arm.motion(), Motion::Idle);
    }

    #[test]
    fn watchdog_stops_a_motion_whose_commands_stop() {
        let mut arm = arm();
        let mut target = arm.positions().to_vec();
        target[0] += 0.4;
        arm.start(7, &[(2.0, target)], 0.0).unwrap();
        arm.step(0.4);
        let before = arm.positions().to_vec();
        arm.step(0.6); // no keep-alive since t = 0
        assert_eq!(arm.motion(), Motion::Watchdog);
        assert_eq!(arm.positions(), before.as_slice());
        arm.step(1.0);
        assert_eq!(
            arm.positions(),
            before.as_slice(),
            "moved after the watchdog fired"
        );
    }

    #[test]
    fn stop_halts_where_the_arm_is() {
        let mut arm = arm();
        let mut target = arm.positions().to_vec();
        target[2] -= 0.3;
        arm.start(9, &[(2.0, target)], 0.0).unwrap();
        arm.step(0.3);
        arm.stop("operator");
        let here = arm.positions().to_vec();
        arm.step(0.4);
        assert_eq!(arm.motion(), Motion::Stopped);
        assert_eq!(arm.positions(), here.as_slice());
    }
}
