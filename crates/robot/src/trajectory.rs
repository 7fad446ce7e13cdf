//! Time-parameterised joint trajectories within every joint's position, velocity and
//! acceleration limits: the format the arm driver executes ([`Timed`]), a synchronised
//! trapezoidal joint move between two configurations ([`joint_move`], on a [`Trapezoid`]), the
//! state at a time along a trajectory ([`state_at`]), and the limit check ([`check`]) used by
//! the planner on its own output and by the arm driver on every command it receives. Pure
//! logic: no bus, no clock.

use crate::robot::{JointSpec, RobotModel};

/// A joint without a stated acceleration limit may reach its speed limit in this time, seconds.
pub const TIME_TO_FULL_SPEED_S: f64 = 0.5;
/// Time between the samples of a planned trajectory, seconds.
pub const SAMPLE_S: f64 = 0.04;
/// Fractions of the velocity and acceleration limits the planner uses, leaving margin for the
/// sampling of the profile.
const VELOCITY_FRACTION: f64 = 0.95;
const ACCELERATION_FRACTION: f64 = 0.85;

/// (time from the trajectory's start, joints): the format the arm driver executes, starting
/// from where the arm is at time 0 (not included).
pub type Timed = Vec<(f64, Vec<f64>)>;

/// The acceleration limit of a joint, rad/s²: URDF has none, so it is derived from the speed
/// limit ([`TIME_TO_FULL_SPEED_S`]).
pub fn max_acceleration(joint: &JointSpec) -> f64 {
    joint.max_velocity / TIME_TO_FULL_SPEED_S
}

/// Which limit a trajectory breaks, and where.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LimitError {
    #[error(
        "point {point}: joint {joint} at {value:.4} rad is outside its limits [{lower:.4}, {upper:.4}]"
    )]
    Position {
        point: usize,
        joint: usize,
        value: f64,
        lower: f64,
        upper: f64,
    },
    #[error(
        "point {point}: joint {joint} would move at {value:.4} rad/s, over its limit {limit:.4} rad/s"
    )]
    Velocity {
        point: usize,
        joint: usize,
        value: f64,
        limit: f64,
    },
    #[error(
        "point {point}: joint {joint} would accelerate at {value:.4} rad/s², over its limit {limit:.4} rad/s²"
    )]
    Acceleration {
        point: usize,
        joint: usize,
        value: f64,
        limit: f64,
    },
}

/// Where a trajectory starts: joints, and the velocity of the interval that leads there with
/// that interval's duration (zero velocity and duration from rest).
#[derive(Debug, Clone, Copy)]
pub struct StartState<'a> {
    pub positions: &'a [f64],
    pub velocities: &'a [f64],
    pub interval_s: f64,
}

/// Checks a trajectory that starts at `start` and moves through `points` (linear interpolation
/// between them, at rest after the last), allowing `tolerance` (e.g. 1.02) over each limit.
/// Velocities are those of each interval; accelerations the change between intervals over the
/// mean of their durations (rest has no duration), so a trapezoid sampled finely reads at its
/// true acceleration. Times must increase and lengths match (the caller checks).
pub fn check(
    robot: &RobotModel,
    start: StartState,
    points: &[(f64, Vec<f64>)],
    tolerance: f64,
) -> Result<(), LimitError> {
    let mut previous_q = start.positions;
    let mut previous_t = 0.0;
    let mut previous_v = start.velocities.to_vec();
    let mut previous_dt = start.interval_s;
    let rest = vec![0.0; robot.dof()];
    for (point, (t, q)) in points.iter().enumerate() {
        if let Some(v) = robot.limit_violation(q) {
            return Err(LimitError::Position {
                point,
                joint: v.joint,
                value: v.value,
                lower: v.lower,
                upper: v.upper,
            });
        }
        let dt = t - previous_t;
        let v: Vec<f64> = q
            .iter()
            .zip(previous_q)
            .map(|(b, a)| (b - a) / dt)
            .collect();
        check_step(
            robot,
            point,
            &previous_v,
            &v,
            (previous_dt + dt) / 2.0,
            tolerance,
        )?;
        previous_q = q;
        previous_t = *t;
        previous_v = v;
        previous_dt = dt;
    }
    check_step(
        robot,
        points.len(),
        &previous_v,
        &rest,
        previous_dt / 2.0,
        tolerance,
    )
}

fn check_step(
    robot: &RobotModel,
    point: usize,
    before: &[f64],
    after: &[f64],
    dt: f64,
    tolerance: f64,
) -> Result<(), LimitError> {
    for (joint, spec) in robot.joints.iter().enumerate() {
        let speed = after[joint].abs();
        if speed > spec.max_velocity * tolerance {
            return Err(LimitError::Velocity {
                point,
                joint,
                value: speed,
                limit: spec.max_velocity,
            });
        }
        let change = (after[joint] - before[joint]).abs();
        let limit = max_acceleration(spec);
        if change > 0.0 && (dt <= 0.0 || change / dt > limit * tolerance) {
            return Err(LimitError::Acceleration {
                point,
                joint,
                value: if dt > 0.0 { change / dt } else { f64::INFINITY },
                limit,
            });
        }
    }
    Ok(())
}

/// A trapezoidal profile over `length`: from rest (or already at speed, for a trajectory that
/// continues a motion), accelerate at `acceleration` to at most `cruise`, hold it, decelerate
/// to rest at the end.
#[derive(Debug, Clone, Copy)]
pub struct Trapezoid {
    length: f64,
    peak: f64,
    acceleration: f64,
    from_rest: bool,
}

impl Trapezoid {
    /// From rest to rest.
    pub fn new(length: f64, cruise: f64, acceleration: f64) -> Self {
        Self {
            length,
            peak: cruise.min((length * acceleration).sqrt()),
            acceleration,
            from_rest: true,
        }
    }

    /// Starting at `speed` (no ramp up), to rest; `speed` must be reachable from rest within
    /// the length: the end ramp is steeper when the length is too short.
    pub fn at_speed(length: f64, speed: f64, acceleration: f64) -> Self {
        Self {
            length,
            peak: speed,
            acceleration: acceleration.max(speed * speed / (2.0 * length)),
            from_rest: false,
        }
    }

    /// The speed held between the ramps (lower than asked when the length is too short).
    pub fn peak(&self) -> f64 {
        self.peak
    }

    fn ramp_time(&self) -> f64 {
        self.peak / self.acceleration
    }

    fn ramps(&self) -> f64 {
        if self.from_rest { 2.0 } else { 1.0 }
    }

    /// Speed at time `t`.
    pub fn speed(&self, t: f64) -> f64 {
        let total = self.duration();
        if t >= total {
            return 0.0;
        }
        let ramp = self.ramp_time();
        if self.from_rest && t < ramp {
            self.acceleration * t.max(0.0)
        } else if t <= total - ramp {
            self.peak
        } else {
            self.acceleration * (total - t)
        }
    }
}

/// Distance along a path against time: 0 at time 0, the path's length from its end on. A
/// [`Trapezoid`], or a path timed within its joints' limits
/// ([`crate::path_timing::TimedPath`]).
pub trait PathProfile {
    /// When the path's end is reached, seconds.
    fn duration(&self) -> f64;

    /// Distance covered at time `t`.
    fn position(&self, t: f64) -> f64;

    /// The profile's sample times: every [`SAMPLE_S`] after 0, and its end.
    fn sample_times(&self) -> Vec<f64> {
        let total = self.duration();
        let n = (total / SAMPLE_S).ceil().max(1.0) as usize;
        (1..=n).map(|i| total * i as f64 / n as f64).collect()
    }
}

impl PathProfile for Trapezoid {
    fn duration(&self) -> f64 {
        if self.length <= 0.0 || self.peak <= 0.0 {
            return 0.0;
        }
        let ramp = self.ramp_time();
        let ramp_length = 0.5 * self.peak * ramp * self.ramps();
        self.ramps() * ramp + (self.length - ramp_length).max(0.0) / self.peak
    }

    fn position(&self, t: f64) -> f64 {
        let total = self.duration();
        if t <= 0.0 || total == 0.0 {
            return 0.0;
        }
        if t >= total {
            return self.length;
        }
        let ramp = self.ramp_time();
        let a = self.acceleration;
        let (cruise_from, covered) = if self.from_rest {
            (ramp, 0.5 * a * ramp * ramp)
        } else {
            (0.0, 0.0)
        };
        if t < cruise_from {
            0.5 * a * t * t
        } else if t <= total - ramp {
            covered + self.peak * (t - cruise_from)
        } else {
            let left = total - t;
            self.length - 0.5 * a * left * left
        }
    }
}

/// From `from` to `to` in a straight line through joint space on one [`Trapezoid`]: the joints
/// start and arrive together, within `fraction` of every joint's velocity and acceleration limits.
pub fn joint_move(robot: &RobotModel, from: &[f64], to: &[f64], fraction: f64) -> Timed {
    let mut cruise = f64::INFINITY;
    let mut acceleration = f64::INFINITY;
    for (j, (a, b)) in robot.joints.iter().zip(from.iter().zip(to)) {
        let d = (b - a).abs();
        if d > 0.0 {
            cruise = cruise.min(j.max_velocity * fraction * VELOCITY_FRACTION / d);
            acceleration =
                acceleration.min(max_acceleration(j) * fraction * ACCELERATION_FRACTION / d);
        }
    }
    if !cruise.is_finite() {
        return vec![(SAMPLE_S, to.to_vec())];
    }
    let profile = Trapezoid::new(1.0, cruise, acceleration);
    profile
        .sample_times()
        .into_iter()
        .map(|t| {
            let s = profile.position(t);
            (
                t,
                from.iter().zip(to).map(|(a, b)| a + s * (b - a)).collect(),
            )
        })
        .collect()
}

/// `points`, planned to start at rest at `planned`, moved to start at `actual` instead: the
/// offset is carried in full at the start and eased out (smoothstep, no jump in velocity or
/// acceleration) over the first `blend_s` seconds. An arm that stopped a hair short of where
/// its next trajectory was planned from (a real controller's final error) then starts that
/// trajectory where it stands, which a driver checking from its measured joints accepts.
pub fn started_from(
    points: &[(f64, Vec<f64>)],
    planned: &[f64],
    actual: &[f64],
    blend_s: f64,
) -> Timed {
    let offset: Vec<f64> = actual.iter().zip(planned).map(|(a, p)| a - p).collect();
    points
        .iter()
        .map(|(t, q)| {
            let s = (t / blend_s).clamp(0.0, 1.0);
            let carried = 1.0 - s * s * (3.0 - 2.0 * s);
            let q = q
                .iter()
                .zip(&offset)
                .map(|(q, o)| q + o * carried)
                .collect();
            (*t, q)
        })
        .collect()
}

/// `points` up to time `at`, then `q_at` at `at`, then `next` (timed from `at`): a trajectory
/// spliced at `at` into the one that continues it.
pub fn spliced(
    points: &[(f64, Vec<f64>)],
    at: f64,
    q_at: Vec<f64>,
    next: &[(f64, Vec<f64>)],
) -> Timed {
    let mut joined: Timed = points.iter().filter(|p| p.0 < at).cloned().collect();
    joined.push((at, q_at));
    joined.extend(next.iter().map(|(t, q)| (at + t, q.clone())));
    joined
}

/// Joints at time `t` of a trajectory starting at `start` (linear interpolation, as the driver
/// executes it), with the velocity of the interval `t` falls in and that interval's duration.
pub fn state_at(start: &[f64], points: &[(f64, Vec<f64>)], t: f64) -> (Vec<f64>, Vec<f64>, f64) {
    let mut previous = (0.0, start);
    for (time, q) in points {
        if t < *time {
            let dt = time - previous.0;
            let f = (t - previous.0) / dt;
            let at = previous
                .1
                .iter()
                .zip(q)
                .map(|(a, b)| a + f * (b - a))
                .collect();
            let v = previous
                .1
                .iter()
                .zip(q)
                .map(|(a, b)| (b - a) / dt)
                .collect();
            return (at, v, dt);
        }
        previous = (*time, q);
    }
    (previous.1.to_vec(), vec![0.0; start.len()], 0.0)
}

/// The largest joint velocity and acceleration along a trajectory, as fractions of their
/// limits, by finite differences of it sampled at 1 ms (linear interpolation, as the driver
/// executes it): a check independent of [`check`], for tests of planners.
pub fn sampled_limit_ratios(robot: &RobotModel, start: &[f64], points: &Timed) -> (f64, f64) {
    let mut all = vec![(0.0, start.to_vec())];
    all.extend(points.iter().cloned());
    let end = all.last().unwrap().0;
    let at = |t: f64| -> Vec<f64> {
        let i = all
            .partition_point(|(ti, _)| *ti <= t)
            .clamp(1, all.len() - 1);
        let (t0, q0) = &all[i - 1];
        let (t1, q1) = &all[i];
        let s = ((t - t0) / (t1 - t0)).clamp(0.0, 1.0);
        q0.iter().zip(q1).map(|(a, b)| a + s * (b - a)).collect()
    };
    // Velocity ratio to the limit from 1 ms differences; acceleration ratio from velocities
    // averaged over one sample period, which is how long the driver holds a velocity.
    let h = 0.001;
    let (mut v_ratio, mut a_ratio) = (0.0_f64, 0.0_f64);
    let mut t = 0.0;
    let window = SAMPLE_S;
    while t + h <= end + window {
        let (q0, q1) = (at(t), at(t + h));
        let w0 = at(t - window / 2.0);
        let w1 = at(t + window / 2.0);
        let w2 = at(t + 1.5 * window);
        for (j, spec) in robot.joints.iter().enumerate() {
            v_ratio = v_ratio.max(((q1[j] - q0[j]) / h).abs() / spec.max_velocity);
            let v_a = (w1[j] - w0[j]) / window;
            let v_b = (w2[j] - w1[j]) / window;
            a_ratio = a_ratio.max(((v_b - v_a) / window).abs() / max_acceleration(spec));
        }
        t += h;
    }
    (v_ratio, a_ratio)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rest(q: &[f64]) -> StartState<'_> {
        StartState {
            positions: q,
            velocities: &[0.0; 6],
            interval_s: 0.0,
        }
    }

    #[test]
    fn a_joint_move_keeps_every_joint_within_its_limits_and_arrives() {
        let robot = RobotModel::mover6();
        let from = robot.home();
        let mut to = from.clone();
        to[0] += 0.8;
        to[2] -= 0.3;
        to[5] += 1.5;
        let points = joint_move(&robot, &from, &to, 0.8);
        assert_eq!(points.last().unwrap().1, to);
        let (v, a) = sampled_limit_ratios(&robot, &from, &points);
        assert!(v <= 0.8, "velocity at {v:.3} of its limit");
        assert!(a <= 0.8, "acceleration at {a:.3} of its limit");
        assert!(check(&robot, rest(&from), &points, 1.0).is_ok());
    }

    #[test]
    fn check_names_the_broken_limit() {
        let robot = RobotModel::mover6();
        let from = robot.home();
        let mut beyond = from.clone();
        beyond[1] = robot.joints[1].upper + 0.01;
        assert!(matches!(
            check(&robot, rest(&from), &[(30.0, beyond)], 1.0),
            Err(LimitError::Position { joint: 1, .. })
        ));
        let mut fast = from.clone();
        fast[0] += 1.0; // 1 rad in 0.1 s, far over 30 deg/s
        assert!(matches!(
            check(&robot, rest(&from), &[(0.1, fast)], 1.0),
            Err(LimitError::Velocity { joint: 0, .. })
        ));
        // Within the speed limit but from rest to 0.5 rad/s in 0.02 s: 50 rad/s².
        let mut jerk = from.clone();
        jerk[0] += 0.01;
        let mut on = jerk.clone();
        on[0] += 0.2;
        assert!(matches!(
            check(&robot, rest(&from), &[(0.02, jerk), (0.42, on)], 1.0),
            Err(LimitError::Acceleration {
                joint: 0,
                point: 0,
                ..
            })
        ));
    }

    #[test]
    fn a_trajectory_started_from_where_the_arm_stopped_passes_where_the_planned_start_fails() {
        let robot = RobotModel::mover6();
        let planned = vec![0.1, 0.2, 0.3, 0.0, 0.4, 0.0];
        let mut goal = planned.clone();
        goal[2] += 0.2;
        let stretch = joint_move(&robot, &planned, &goal, 0.9);
        // The arm stopped 0.9 mrad short on joint 2, as a CRI controller's final error did.
        let mut actual = planned.clone();
        actual[2] -= 0.0009;
        assert!(check(&robot, rest(&actual), &stretch, 1.02).is_err());
        let moved = started_from(&stretch, &planned, &actual, 0.5);
        check(&robot, rest(&actual), &moved, 1.02).unwrap();
        // Past the blend, the trajectory is the one planned.
        let (end, end_planned) = (moved.last().unwrap(), stretch.last().unwrap());
        assert_eq!(end, end_planned);
        let first_s = moved[0].0;
        let carried = (moved[0].1[2] - stretch[0].1[2]) / -0.0009;
        assert!(carried > 0.9 && first_s < 0.1, "{carried} at {first_s} s");
    }
}
