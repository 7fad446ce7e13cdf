//! A simulated arm: joint positions that follow a validated trajectory, linearly interpolated
//! in joint space, never faster than each joint's speed limit nor outside its position limits.
//! Time is passed in (seconds on a monotonic clock), so the logic is testable without waiting.

use edgetrace_kinematics::robot::RobotModel;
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
    #[error(
        "point {point}: joint {joint} at {value:.4} rad is outside its limits [{lower:.4}, {upper:.4}]"
    )]
    OutOfLimits {
        point: usize,
        joint: usize,
        value: f64,
        lower: f64,
        upper: f64,
    },
    #[error("point {point}: time_from_start {time:.4} s does not increase")]
    TimeNotIncreasing { point: usize, time: f64 },
    #[error(
        "point {point}: joint {joint} would move at {speed:.4} rad/s, over its limit {limit:.4} rad/s"
    )]
    TooFast {
        point: usize,
        joint: usize,
        speed: f64,
        limit: f64,
    },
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
    rejected: u64,
    message: String,
}

/// Allowance over a joint's speed limit for rounding in the commander's timing.
const SPEED_TOLERANCE: f64 = 1.02;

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
            rejected: 0,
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
    pub fn rejected(&self) -> u64 {
        self.rejected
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
                self.rejected += 1;
                self.last_trajectory_id = id;
                if self.motion != Motion::Moving {
                    self.motion = Motion::Refused;
                }
                self.message = format!("rejected trajectory {id}: {rejection}");
                Err(rejection)
            }
        }
    }

    fn validate(&self, id: u64, points: &[(f64, Vec<f64>)]) -> Result<(), Rejection> {
        if id == 0 {
            return Err(Rejection::ZeroId);
        }
        if points.is_empty() {
            return Err(Rejection::Empty(id));
        }
        let mut previous = (0.0, self.positions.as_slice());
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
            if let Some(v) = self.robot.limit_violation(q) {
                return Err(Rejection::OutOfLimits {
                    point,
                    joint: v.joint,
                    value: v.value,
                    lower: v.lower,
                    upper: v.upper,
                });
            }
            let dt = time - previous.0;
            if dt <= 0.0 {
                return Err(Rejection::TimeNotIncreasing { point, time: *time });
            }
            for (joint, spec) in self.robot.joints.iter().enumerate() {
                let speed = (q[joint] - previous.1[joint]).abs() / dt;
                if speed > spec.max_velocity * SPEED_TOLERANCE {
                    return Err(Rejection::TooFast {
                        point,
                        joint,
                        speed,
                        limit: spec.max_velocity,
                    });
                }
            }
            previous = (*time, q);
        }
        Ok(())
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
    fn refuses_and_counts_limit_and_speed_violations() {
        let mut arm = arm();
        let start = arm.positions().to_vec();
        let mut beyond = start.clone();
        beyond[1] = arm.robot().joints[1].upper + 0.01;
        assert!(matches!(
            arm.start(1, &[(10.0, beyond)], 0.0),
            Err(Rejection::OutOfLimits { joint: 1, .. })
        ));
        let mut fast = start.clone();
        fast[0] += 1.0; // 1 rad in 0.1 s, far over 30 deg/s
        assert!(matches!(
            arm.start(2, &[(0.1, fast)], 0.0),
            Err(Rejection::TooFast { joint: 0, .. })
        ));
        assert!(matches!(
            arm.start(3, &[(1.0, vec![0.0; 3])], 0.0),
            Err(Rejection::WrongLength { .. })
        ));
        assert!(matches!(
            arm.start(4, &[(1.0, start.clone()), (1.0, start.clone())], 0.0),
            Err(Rejection::TimeNotIncreasing { point: 1, .. })
        ));
        assert_eq!(arm.rejected(), 4);
        assert_eq!(
            arm.positions(),
            start.as_slice(),
            "a refused command moved the arm"
        );
        assert_eq!(arm.motion(), Motion::Refused);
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
