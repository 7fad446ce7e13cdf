//! The part of every arm driver that does not depend on the arm: it accepts a trajectory only
//! after checking it against the robot's position, velocity and acceleration limits (a refusal
//! is counted by reason), splices continuations onto the running trajectory, keeps the
//! trajectory's clock, runs the keep-alive watchdog and stops on command. What it accepts it
//! hands to the plant (see [`crate::plant`]) as a [`Plan`]: the whole timeline of the motion,
//! on the driver's clock. The plant moves the joints and reports back ([`Feedback`]); a motion
//! ends when the plant has settled at the plan's end, or when the plant faults.
//! Time is passed in (seconds on a monotonic clock), so the logic is testable without waiting.

use edgetrace_robot::robot::RobotModel;
use edgetrace_robot::trajectory::{self, LimitError, StartState};
use std::sync::Arc;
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
    /// The arm cannot move now (an emergency stop, a robot error, a lost link).
    #[error("the arm cannot move: {0}")]
    Unavailable(String),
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
    /// By a Stop command, or by the robot itself (its emergency stop).
    Stopped,
    Watchdog,
    /// The last trajectory was refused while the arm stood still; it stays where it is.
    Refused,
    /// The plant failed during the motion (a robot error, a lost link); see the message.
    Fault,
}

/// How bad a plant's trouble is: the robot was stopped (its emergency stop), or it failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultKind {
    Stopped,
    Fault,
}

/// Why the plant cannot move, or why it gave up a plan.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Fault {
    pub kind: FaultKind,
    pub message: String,
}

impl Fault {
    pub fn failed(message: impl Into<String>) -> Self {
        Self {
            kind: FaultKind::Fault,
            message: message.into(),
        }
    }

    pub fn stopped(message: impl Into<String>) -> Self {
        Self {
            kind: FaultKind::Stopped,
            message: message.into(),
        }
    }

    /// How the arm's state shows it.
    fn status(&self) -> (Motion, String) {
        match self.kind {
            FaultKind::Stopped => (Motion::Stopped, format!("stopped: {}", self.message)),
            FaultKind::Fault => (Motion::Fault, self.message.clone()),
        }
    }
}

/// What the plant is told to follow: the whole motion, from where it started.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// Every plan handed out gets the next number, from 1; a splice makes a new plan.
    pub generation: u64,
    /// The plan's time 0, seconds on the driver's clock.
    pub origin_s: f64,
    /// (time from the origin, joints), the first at time 0 where the motion started; linear in
    /// joint space between them, at rest after the last.
    pub points: Vec<(f64, Vec<f64>)>,
}

impl Plan {
    /// The time of the last point.
    pub fn duration(&self) -> f64 {
        self.points.last().map_or(0.0, |p| p.0)
    }

    /// Where the plan ends.
    pub fn end(&self) -> &[f64] {
        self.points.last().map_or(&[], |p| p.1.as_slice())
    }

    /// Joints and joint velocities `t` seconds from the origin (at rest past either end).
    pub fn sample(&self, t: f64) -> (Vec<f64>, Vec<f64>) {
        let i = self.points.partition_point(|(time, _)| *time <= t);
        if i == 0 || i == self.points.len() {
            let q = if i == 0 {
                &self.points[0].1
            } else {
                &self.points[i - 1].1
            };
            return (q.clone(), vec![0.0; q.len()]);
        }
        let (t0, q0) = &self.points[i - 1];
        let (t1, q1) = &self.points[i];
        let s = (t - t0) / (t1 - t0);
        q0.iter()
            .zip(q1)
            .map(|(a, b)| (a + s * (b - a), (b - a) / (t1 - t0)))
            .unzip()
    }
}

/// What the plant reports: the measured joints, whether it can move, and how its last plan
/// ended.
#[derive(Debug, Clone, PartialEq)]
pub struct Feedback {
    /// Measured joint positions, radians.
    pub positions: Vec<f64>,
    /// Measured (or derived) joint velocities, rad/s.
    pub velocities: Vec<f64>,
    /// Why the arm cannot move now, if it cannot.
    pub unavailable: Option<Fault>,
    /// The last plan the plant finished or gave up, and how: `Ok` once it settled at the end.
    pub ended: Option<(u64, Result<(), Fault>)>,
}

impl Feedback {
    /// An arm at rest at `positions`, able to move.
    pub fn at_rest(positions: Vec<f64>) -> Self {
        let n = positions.len();
        Self {
            positions,
            velocities: vec![0.0; n],
            unavailable: None,
            ended: None,
        }
    }
}

struct Active {
    id: u64,
    plan: Arc<Plan>,
}

/// Accepts, checks, splices and times trajectories for one arm; see the module doc.
pub struct Supervisor {
    robot: RobotModel,
    /// Where the motion is meant to be now (at rest: where the plant measured the arm).
    reference: Vec<f64>,
    reference_velocities: Vec<f64>,
    motion: Motion,
    active: Option<Active>,
    generation: u64,
    last_trajectory_id: u64,
    last_command_at: f64,
    watchdog_s: f64,
    refusals: Refusals,
    message: String,
    unavailable: Option<Fault>,
    /// The last motion was ended by the plant's trouble: once the plant can move again, the arm
    /// is idle (the trouble is over), not still in the fault.
    halted_by_plant: bool,
}

/// Allowance over a joint's velocity and acceleration limits for rounding in the commander's
/// timing.
const LIMIT_TOLERANCE: f64 = 1.02;

impl Supervisor {
    /// An arm at rest at `initial`.
    pub fn new(robot: RobotModel, initial: Vec<f64>, watchdog_s: f64) -> Self {
        let n = robot.dof();
        Self {
            robot,
            reference: initial,
            reference_velocities: vec![0.0; n],
            motion: Motion::Idle,
            active: None,
            generation: 0,
            last_trajectory_id: 0,
            last_command_at: 0.0,
            watchdog_s,
            refusals: Refusals::default(),
            message: String::new(),
            unavailable: None,
            halted_by_plant: false,
        }
    }

    pub fn robot(&self) -> &RobotModel {
        &self.robot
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
        self.active.as_ref().map_or(0.0, |a| now - a.plan.origin_s)
    }

    /// The status to publish and its message: the motion's, except that an arm the plant
    /// cannot move shows the plant's trouble unless it is moving (it is not for long).
    pub fn status(&self) -> (Motion, String) {
        match &self.unavailable {
            Some(fault) if self.motion != Motion::Moving => fault.status(),
            _ => (self.motion, self.message.clone()),
        }
    }

    /// Starts a trajectory (replacing any motion in progress) or refuses it, counting the
    /// refusal. Returns the plan for the plant.
    pub fn start(
        &mut self,
        id: u64,
        points: &[(f64, Vec<f64>)],
        now: f64,
    ) -> Result<Arc<Plan>, Rejection> {
        match self.validate(id, points) {
            Ok(()) => {
                let mut all = vec![(0.0, self.reference.clone())];
                all.extend(points.iter().cloned());
                let plan = self.begin(id, now, all);
                self.last_command_at = now;
                self.motion = Motion::Moving;
                self.message.clear();
                self.halted_by_plant = false;
                Ok(plan)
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

    fn begin(&mut self, id: u64, origin_s: f64, points: Vec<(f64, Vec<f64>)>) -> Arc<Plan> {
        self.generation += 1;
        let plan = Arc::new(Plan {
            generation: self.generation,
            origin_s,
            points,
        });
        self.active = Some(Active {
            id,
            plan: plan.clone(),
        });
        self.last_trajectory_id = id;
        plan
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
        if let Some(fault) = &self.unavailable {
            return Err(Rejection::Unavailable(fault.message.clone()));
        }
        Ok(())
    }

    /// Checks a new trajectory: its form, then its limits from where the motion is (a
    /// trajectory replacing a motion starts from the motion's current velocity).
    fn validate(&self, id: u64, points: &[(f64, Vec<f64>)]) -> Result<(), Rejection> {
        self.validate_form(id, points)?;
        let start = StartState {
            positions: &self.reference,
            velocities: &self.reference_velocities,
            interval_s: 0.0,
        };
        trajectory::check(&self.robot, start, points, LIMIT_TOLERANCE)?;
        Ok(())
    }

    /// Replaces the rest of the running trajectory `continues` from `at` seconds on its clock
    /// with `points` (times counted from the splice), or refuses, counting the refusal. The
    /// motion keeps its clock and takes the new id. Limits are checked across the join, so a
    /// continuation at speed is accepted where a fresh start from rest would not be. Returns
    /// the spliced plan for the plant.
    pub fn splice(
        &mut self,
        id: u64,
        continues: u64,
        at: f64,
        points: &[(f64, Vec<f64>)],
        now: f64,
    ) -> Result<Arc<Plan>, Rejection> {
        match self.validate_splice(id, continues, at, points, now) {
            Ok(q_at) => {
                let active = self.active.as_ref().expect("validated: a motion runs");
                let origin = active.plan.origin_s;
                let mut all: Vec<_> = active
                    .plan
                    .points
                    .iter()
                    .filter(|(t, _)| *t < at)
                    .cloned()
                    .collect();
                all.push((at, q_at));
                all.extend(points.iter().map(|(t, q)| (at + t, q.clone())));
                let plan = self.begin(id, origin, all);
                self.last_command_at = now;
                Ok(plan)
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
        let elapsed = now - active.plan.origin_s;
        let end = active.plan.duration();
        if !(at.is_finite() && at > elapsed && at < end) {
            return Err(Rejection::SpliceOutside { at, elapsed, end });
        }
        let (first, rest) = active.plan.points.split_first().expect("a plan has points");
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

    /// Stops at once, where the arm is; the plant must be told to hold.
    pub fn stop(&mut self, reason: &str) {
        self.halt(Motion::Stopped, format!("stopped: {reason}"));
    }

    fn halt(&mut self, motion: Motion, message: String) {
        self.halted_by_plant = false;
        self.active = None;
        self.motion = motion;
        self.reference_velocities.iter_mut().for_each(|v| *v = 0.0);
        self.message = message;
    }

    /// Runs the watchdog and advances the reference to `now`. True when the watchdog stopped
    /// the motion: the plant must be told to hold.
    pub fn tick(&mut self, now: f64) -> bool {
        let Some(active) = &self.active else {
            return false;
        };
        if now - self.last_command_at > self.watchdog_s {
            let message = format!(
                "watchdog: no command for {:.3} s during trajectory {}",
                now - self.last_command_at,
                self.last_trajectory_id
            );
            self.halt(Motion::Watchdog, message);
            return true;
        }
        (self.reference, self.reference_velocities) =
            active.plan.sample(now - active.plan.origin_s);
        false
    }

    /// Takes the plant's report: a motion ends when the plant settled at its plan's end, and
    /// fails when the plant gave the plan up or cannot move. True when a motion failed: the
    /// plant must be told to hold. A motion the plant's trouble ended leaves the arm idle once
    /// the trouble is over (a link back up). At rest, the reference is where the plant
    /// measured the arm.
    pub fn observe(&mut self, feedback: &Feedback) -> bool {
        let was_unavailable =
            std::mem::replace(&mut self.unavailable, feedback.unavailable.clone());
        if was_unavailable.is_some() && self.unavailable.is_none() && self.halted_by_plant {
            self.halted_by_plant = false;
            self.motion = Motion::Idle;
            self.message.clear();
        }
        let mut failed = false;
        if let Some(active) = &self.active {
            let ended = feedback
                .ended
                .as_ref()
                .filter(|(generation, _)| *generation == active.plan.generation)
                .map(|(_, outcome)| outcome.clone());
            match (ended.as_ref(), feedback.unavailable.as_ref()) {
                (Some(Ok(())), None) => {
                    self.active = None;
                    self.motion = Motion::Idle;
                }
                (Some(Err(fault)), _) | (_, Some(fault)) => {
                    let (motion, message) = fault.status();
                    self.halt(motion, message);
                    self.halted_by_plant = true;
                    failed = true;
                }
                (None, None) => {}
            }
        }
        if self.active.is_none() {
            self.reference.clone_from(&feedback.positions);
            self.reference_velocities.iter_mut().for_each(|v| *v = 0.0);
        }
        failed
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::SimPlant;

    /// The supervisor with the simulated plant, stepped as the service steps them.
    struct Rig {
        supervisor: Supervisor,
        plant: SimPlant,
    }

    impl Rig {
        fn new() -> Self {
            let robot = RobotModel::mover6();
            let home = robot.home();
            Self {
                supervisor: Supervisor::new(robot, home.clone(), 0.5),
                plant: SimPlant::new(home),
            }
        }
        fn start(
            &mut self,
            id: u64,
            points: &[(f64, Vec<f64>)],
            now: f64,
        ) -> Result<(), Rejection> {
            let plan = self.supervisor.start(id, points, now)?;
            self.plant.follow(plan);
            Ok(())
        }
        fn splice(
            &mut self,
            id: u64,
            continues: u64,
            at: f64,
            points: &[(f64, Vec<f64>)],
            now: f64,
        ) -> Result<(), Rejection> {
            let plan = self.supervisor.splice(id, continues, at, points, now)?;
            self.plant.follow(plan);
            Ok(())
        }
        fn stop(&mut self, reason: &str) {
            self.supervisor.stop(reason);
            self.plant.hold();
        }
        fn step(&mut self, now: f64) {
            if self.supervisor.tick(now) {
                self.plant.hold();
            }
            self.plant.step(now);
            if self.supervisor.observe(self.plant.feedback()) {
                self.plant.hold();
            }
        }
        fn positions(&self) -> &[f64] {
            &self.plant.feedback().positions
        }
        fn velocities(&self) -> &[f64] {
            &self.plant.feedback().velocities
        }
        fn motion(&self) -> Motion {
            self.supervisor.status().0
        }
        fn robot(&self) -> &RobotModel {
            self.supervisor.robot()
        }
    }

    #[test]
    fn follows_a_trajectory_and_ends_idle_at_its_last_point() {
        let mut arm = Rig::new();
        let mut target = arm.positions().to_vec();
        target[0] += 0.2;
        arm.start(1, &[(1.0, target.clone())], 10.0).unwrap();
        arm.step(10.5);
        assert_eq!(arm.motion(), Motion::Moving);
        assert!((arm.positions()[0] - (target[0] - 0.1)).abs() < 1e-9);
        assert!((arm.velocities()[0] - 0.2).abs() < 1e-9);
        arm.supervisor.keep_alive(1, 10.8);
        arm.step(11.2);
        assert_eq!(arm.motion(), Motion::Idle);
        assert_eq!(arm.positions(), target.as_slice());
    }

    #[test]
    fn refuses_and_counts_each_limit_violation_by_reason() {
        let mut arm = Rig::new();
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
            arm.supervisor.refusals(),
            Refusals {
                total: 5,
                position: 1,
                velocity: 1,
                acceleration: 1
            }
        );
        arm.step(0.1);
        assert_eq!(
            arm.positions(),
            start.as_slice(),
            "a refused command moved the arm"
        );
        assert_eq!(arm.motion(), Motion::Refused);
    }

    #[test]
    fn a_planned_joint_move_is_accepted_but_replacing_a_motion_with_a_start_from_rest_is_not() {
        let mut arm = Rig::new();
        let mut target = arm.positions().to_vec();
        target[0] += 0.5;
        let plan = trajectory::joint_move(arm.robot(), arm.positions(), &target, 0.8);
        arm.start(1, &plan, 0.0).unwrap();
        arm.supervisor.keep_alive(1, 0.4 * plan.last().unwrap().0);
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
            arm.supervisor.keep_alive(1, end * i as f64 / 20.0);
            arm.step(end * i as f64 / 20.0);
        }
        arm.step(end + 0.01);
        assert_eq!(arm.motion(), Motion::Idle);
        assert_eq!(arm.positions(), target.as_slice());
    }

    #[test]
    fn a_splice_continues_a_motion_without_stopping_and_a_bad_one_is_refused() {
        let mut arm = Rig::new();
        let from = arm.positions().to_vec();
        let mut target = from.clone();
        target[0] += 0.3;
        let first = trajectory::joint_move(arm.robot(), &from, &target, 0.5);
        arm.start(1, &first, 0.0).unwrap();
        arm.supervisor.keep_alive(1, 0.5);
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
        assert_eq!(arm.supervisor.refusals().total, 3);
        assert_eq!(arm.supervisor.refusals().acceleration, 1);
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
        assert_eq!(arm.supervisor.trajectory_id(), 5);
        let mut now = 0.5;
        let mut slowest = f64::INFINITY;
        while arm.motion() == Motion::Moving {
            now += 0.01;
            arm.supervisor.keep_alive(5, now);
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
        let mut arm = Rig::new();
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
        let mut arm = Rig::new();
        let mut target = arm.positions().to_vec();
        target[2] -= 0.3;
        arm.start(9, &[(2.0, target)], 0.0).unwrap();
        arm.step(0.3);
        arm.stop("operator");
        let here = arm.positions().to_vec();
        arm.step(0.4);
        assert_eq!(arm.motion(), Motion::Stopped);
        assert_eq!(arm.positions(), here.as_slice());
        assert_eq!(arm.supervisor.status().1, "stopped: operator");
    }

    fn moving_supervisor() -> (Supervisor, Arc<Plan>, Vec<f64>) {
        let robot = RobotModel::mover6();
        let home = robot.home();
        let mut supervisor = Supervisor::new(robot, home.clone(), 0.5);
        let mut target = home.clone();
        target[0] += 0.2;
        let plan = supervisor.start(1, &[(1.0, target.clone())], 0.0).unwrap();
        (supervisor, plan, target)
    }

    /// A real arm lags: the motion ends when the plant says it settled, not when the clock
    /// passes the plan's end; at rest the reference is where the arm was measured.
    #[test]
    fn a_motion_ends_when_the_plant_settles_and_rest_follows_the_measurement() {
        let (mut supervisor, plan, target) = moving_supervisor();
        let mut lagging = target.clone();
        lagging[0] -= 0.001;
        supervisor.keep_alive(1, 1.05);
        assert!(!supervisor.tick(1.1));
        assert!(!supervisor.observe(&Feedback::at_rest(lagging.clone())));
        assert_eq!(supervisor.status().0, Motion::Moving);
        let mut settled = Feedback::at_rest(target.clone());
        settled.positions[0] -= 1e-4;
        settled.ended = Some((plan.generation, Ok(())));
        assert!(!supervisor.observe(&settled));
        assert_eq!(supervisor.status().0, Motion::Idle);
        assert_eq!(supervisor.reference, settled.positions);
        // The next motion starts from the measured joints: a move planned from them passes.
        let mut next = settled.positions.clone();
        next[0] += 0.1;
        let plan = supervisor.start(2, &[(1.0, next)], 2.0).unwrap();
        assert_eq!(plan.points[0].1, settled.positions);
        assert_eq!(plan.generation, 2);
    }

    #[test]
    fn a_plant_fault_ends_the_motion_with_its_message_and_refuses_the_next() {
        let (mut supervisor, plan, _) = moving_supervisor();
        let here = supervisor.reference.clone();
        let mut estop = Feedback::at_rest(here.clone());
        estop.unavailable = Some(Fault::stopped("the robot's emergency stop is active"));
        assert!(supervisor.observe(&estop), "the plant is told to hold");
        let estopped = (
            Motion::Stopped,
            "stopped: the robot's emergency stop is active".to_string(),
        );
        assert_eq!(supervisor.status(), estopped);
        let e = supervisor
            .start(2, &[(1.0, here.clone())], 1.0)
            .unwrap_err();
        assert_eq!(
            e,
            Rejection::Unavailable("the robot's emergency stop is active".into())
        );
        assert_eq!(supervisor.refusals().total, 1);
        assert_eq!(supervisor.motion(), Motion::Refused);
        // While the robot cannot move, that is what the state says, whatever came after.
        supervisor.stop("operator");
        assert_eq!(supervisor.status(), estopped);
        // Cleared: it moves again. A plan the plant gives up fails the motion.
        assert!(!supervisor.observe(&Feedback::at_rest(here.clone())));
        assert_eq!(
            supervisor.status().0,
            Motion::Stopped,
            "a stop was asked for since"
        );
        let next = supervisor.start(3, &[(1.0, here.clone())], 2.0).unwrap();
        assert!(next.generation > plan.generation);
        let mut lost = Feedback::at_rest(here.clone());
        lost.ended = Some((plan.generation, Err(Fault::failed("an older plan"))));
        assert!(!supervisor.observe(&lost), "an older plan's end is ignored");
        lost.ended = Some((
            next.generation,
            Err(Fault::failed("connection to the robot lost")),
        ));
        assert!(supervisor.observe(&lost));
        assert_eq!(
            supervisor.status(),
            (Motion::Fault, "connection to the robot lost".to_string())
        );
        // The link goes down and comes back: the arm is idle again, the fault over.
        let mut down = Feedback::at_rest(here.clone());
        down.unavailable = Some(Fault::failed("connection to the robot lost"));
        supervisor.observe(&down);
        assert_eq!(supervisor.status().0, Motion::Fault);
        supervisor.observe(&Feedback::at_rest(here.clone()));
        assert_eq!(supervisor.status(), (Motion::Idle, String::new()));
        // An idle arm the plant cannot move shows why.
        let robot = RobotModel::mover6();
        let home = robot.home();
        let mut idle = Supervisor::new(robot, home.clone(), 0.5);
        let mut error = Feedback::at_rest(home);
        error.unavailable = Some(Fault::failed("the robot reports an error: Lag"));
        assert!(!idle.observe(&error));
        assert_eq!(
            idle.status(),
            (Motion::Fault, "the robot reports an error: Lag".to_string())
        );
    }

    #[test]
    fn a_splice_keeps_the_clock_and_the_points_before_it() {
        let (mut supervisor, plan, target) = moving_supervisor();
        supervisor.keep_alive(1, 0.4);
        supervisor.tick(0.4);
        let (q_at, v_at, _) = trajectory::state_at(&plan.points[0].1, &plan.points[1..], 0.6);
        let mut on = q_at.clone();
        on[0] += v_at[0] * 0.5;
        let spliced = supervisor
            .splice(2, 1, 0.6, &[(0.5, on.clone())], 0.4)
            .unwrap();
        assert_eq!(spliced.origin_s, plan.origin_s);
        assert_eq!(spliced.points.len(), 3);
        assert_eq!(spliced.points[1], (0.6, q_at));
        assert_eq!(spliced.points[2], (1.1, on));
        assert_ne!(spliced.end(), target.as_slice());
        assert!((spliced.duration() - 1.1).abs() < 1e-12);
    }
}
