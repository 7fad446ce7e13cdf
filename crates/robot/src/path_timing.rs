//! The fastest timing of a path the arm already knows the joints of: given joint configurations
//! at arc lengths along a tool path, the speed along it at every point that keeps each joint
//! within its velocity and acceleration limits (and, where asked, the tool within a speed and an
//! acceleration along the path), from a given speed at the start to rest at the end.
//!
//! The method is reachability analysis on a grid, as in TOPP-RA (Pham & Pham, "A new approach
//! to time-optimal path parameterization based on reachability analysis", 2018): with the
//! squared path speed `x = ṡ²` and the path acceleration `u = s̈` held over each grid interval,
//! the joints' velocities `q'(s)·ṡ` and accelerations `q'(s)·u + q''(s)·x` are linear in
//! `(x, u)`. A backward pass finds at each grid point the largest `x` from which the end can
//! still be reached at rest; a forward pass then accelerates as hard as each point allows
//! without leaving that set. Each interval remembers which limit held it ([`Limit`]). Pure
//! logic: no bus, no clock.

use crate::robot::RobotModel;
use crate::trajectory::{PathProfile, max_acceleration};

/// Joint derivatives below this (rad per unit of path) do not bound the path's speed.
const NEGLIGIBLE_DERIVATIVE: f64 = 1e-9;
/// A path no joint or cap bounds moves at most this fast, path units per second.
const UNBOUNDED_SPEED: f64 = 1e3;
/// Bisection steps for the largest squared speed at a grid point (2⁻⁴⁸ of its range).
const BISECTIONS: usize = 48;
/// The first and last grid intervals are timed in this many parts: a ramp from rest at a low
/// tool speed is shorter than a grid interval (20 mm/s at 0.08 m/s² takes 2.5 mm), and held to
/// one interval it would take twice as long as it needs.
const END_PARTS: usize = 8;
/// A start speed up to this fraction over what the path allows there is taken as the limit
/// (a speed measured from a sampled trajectory is a hair off the one planned).
const START_SPEED_TOLERANCE: f64 = 1.05;

/// What held the path's speed on an interval.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Limit {
    /// A joint at its velocity limit.
    JointVelocity(usize),
    /// A joint at its acceleration limit, speeding up or braking for what comes.
    JointAcceleration(usize),
    /// The tool at the highest speed asked of it.
    ToolSpeed,
    /// The tool at its acceleration along the path.
    ToolAcceleration,
}

impl Limit {
    /// The limit in words, with joints numbered from 1 as an arm's documentation does.
    pub fn describe(&self, robot: &RobotModel) -> String {
        let joint = |j: usize| {
            robot
                .joints
                .get(j)
                .map_or_else(|| format!("joint {}", j + 1), |spec| spec.name.clone())
        };
        match self {
            Limit::JointVelocity(j) => format!("{} velocity", joint(*j)),
            Limit::JointAcceleration(j) => format!("{} acceleration", joint(*j)),
            Limit::ToolSpeed => "tool speed asked".to_owned(),
            Limit::ToolAcceleration => "tool acceleration".to_owned(),
        }
    }
}

/// The limits a path is timed within.
#[derive(Debug, Clone, Copy)]
pub struct PathLimits {
    /// Highest tool speed along the path, path units per second (`None`: the joints alone).
    pub max_speed: Option<f64>,
    /// Highest tool acceleration along the path, path units per second² (`None`: the joints
    /// alone).
    pub max_acceleration: Option<f64>,
    /// Fraction of every joint's velocity and acceleration limit the timing uses.
    pub joint_fraction: f64,
    /// Speed along the path at its start (0: from rest); it ends at rest.
    pub start_speed: f64,
}

impl PathLimits {
    /// The joints' full limits and nothing else, from rest: the bound of a path.
    pub fn joints_only() -> Self {
        Self {
            max_speed: None,
            max_acceleration: None,
            joint_fraction: 1.0,
            start_speed: 0.0,
        }
    }
}

/// Why a path cannot be timed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TimingError {
    #[error(
        "a path to time needs at least two points with increasing arc length and one joint configuration each"
    )]
    BadPath,
    #[error(
        "the path is entered at {speed:.4}/s but its limits allow at most {allowed:.4}/s there"
    )]
    StartTooFast { speed: f64, allowed: f64 },
    #[error(
        "at {at:.4} along the path no motion keeps the joints within their acceleration limits"
    )]
    Stuck { at: f64 },
}

/// A path timed: its speed at each grid point, the time it gets there, and what held each
/// interval. Within an interval the path acceleration is constant.
#[derive(Debug, Clone)]
pub struct TimedPath {
    s: Vec<f64>,
    speed: Vec<f64>,
    t: Vec<f64>,
    limits: Vec<Limit>,
}

/// The joint path's derivatives along the arc length at each grid point: the first (central)
/// and second, and the steeper of the two one-sided first derivatives (what bounds the speed
/// at a kink, where the central one averages the two sides).
struct Derivatives {
    s: Vec<f64>,
    first: Vec<Vec<f64>>,
    second: Vec<Vec<f64>>,
    steepest: Vec<Vec<f64>>,
}

fn derivatives(s: &[f64], q: &[Vec<f64>]) -> Derivatives {
    let n = s.len();
    let dof = q[0].len();
    let slope = |a: usize, b: usize, j: usize| (q[b][j] - q[a][j]) / (s[b] - s[a]);
    let first = (0..n)
        .map(|i| {
            let (a, b) = (i.saturating_sub(1), (i + 1).min(n - 1));
            (0..dof).map(|j| slope(a, b, j)).collect()
        })
        .collect();
    let steepest = (0..n)
        .map(|i| {
            let (a, b) = (i.saturating_sub(1), (i + 1).min(n - 1));
            (0..dof)
                .map(|j| {
                    let left = if a < i { slope(a, i, j).abs() } else { 0.0 };
                    let right = if i < b { slope(i, b, j).abs() } else { 0.0 };
                    left.max(right)
                })
                .collect()
        })
        .collect();
    let second_inner = |i: usize| -> Vec<f64> {
        (0..dof)
            .map(|j| 2.0 * (slope(i, i + 1, j) - slope(i - 1, i, j)) / (s[i + 1] - s[i - 1]))
            .collect()
    };
    let second = (0..n)
        .map(|i| {
            if n < 3 {
                vec![0.0; dof]
            } else {
                second_inner(i.clamp(1, n - 2))
            }
        })
        .collect();
    Derivatives {
        s: s.to_vec(),
        first,
        second,
        steepest,
    }
}

/// One end of an interval of path accelerations, and the limit that sets it.
type Bound = (f64, Limit);

/// The joints' derivatives at one grid point and the acceleration limits there.
struct GridPoint<'a> {
    first: &'a [f64],
    second: &'a [f64],
    joint_acceleration: &'a [f64],
    tool_acceleration: f64,
}

impl GridPoint<'_> {
    /// The interval of path accelerations at squared speed `x` that keeps every joint and the
    /// tool within their acceleration limits here; `None` when there is none.
    fn accelerations(&self, x: f64) -> Option<(Bound, Bound)> {
        let mut low: Bound = (-self.tool_acceleration, Limit::ToolAcceleration);
        let mut high: Bound = (self.tool_acceleration, Limit::ToolAcceleration);
        for (j, ((d1, d2), a)) in self
            .first
            .iter()
            .zip(self.second)
            .zip(self.joint_acceleration)
            .enumerate()
        {
            let centripetal = d2 * x;
            if d1.abs() < NEGLIGIBLE_DERIVATIVE {
                if centripetal.abs() > *a {
                    return None;
                }
                continue;
            }
            let (mut lo, mut hi) = ((-a - centripetal) / d1, (a - centripetal) / d1);
            if lo > hi {
                std::mem::swap(&mut lo, &mut hi);
            }
            if lo > low.0 {
                low = (lo, Limit::JointAcceleration(j));
            }
            if hi < high.0 {
                high = (hi, Limit::JointAcceleration(j));
            }
        }
        (low.0 <= high.0).then_some((low, high))
    }
}

/// `d` with its first and last intervals each split into [`END_PARTS`], the derivatives
/// interpolated linearly between the grid points.
fn refined_at_ends(d: Derivatives) -> Derivatives {
    let n = d.s.len();
    let mut out = Derivatives {
        s: Vec::new(),
        first: Vec::new(),
        second: Vec::new(),
        steepest: Vec::new(),
    };
    let lerp = |a: &[f64], b: &[f64], f: f64| -> Vec<f64> {
        a.iter().zip(b).map(|(x, y)| x + f * (y - x)).collect()
    };
    for i in 0..n {
        out.s.push(d.s[i]);
        out.first.push(d.first[i].clone());
        out.second.push(d.second[i].clone());
        out.steepest.push(d.steepest[i].clone());
        if i + 1 < n && (i == 0 || i + 2 == n) {
            for part in 1..END_PARTS {
                let f = part as f64 / END_PARTS as f64;
                out.s.push(d.s[i] + f * (d.s[i + 1] - d.s[i]));
                out.first.push(lerp(&d.first[i], &d.first[i + 1], f));
                out.second.push(lerp(&d.second[i], &d.second[i + 1], f));
                out.steepest
                    .push(lerp(&d.steepest[i], &d.steepest[i + 1], f));
            }
        }
    }
    out
}

impl TimedPath {
    /// Times the path through joint configurations `q` at arc lengths `s` (increasing from 0)
    /// within `limits` on `robot`'s joints.
    pub fn new(
        robot: &RobotModel,
        s: &[f64],
        q: &[Vec<f64>],
        limits: &PathLimits,
    ) -> Result<Self, TimingError> {
        let n = s.len();
        if n < 2 || q.len() != n || s.windows(2).any(|w| w[1] <= w[0]) {
            return Err(TimingError::BadPath);
        }
        let dof = robot.dof();
        if q.iter().any(|c| c.len() != dof) {
            return Err(TimingError::BadPath);
        }
        let d = refined_at_ends(derivatives(s, q));
        let s = &d.s;
        let n = s.len();
        let fraction = limits.joint_fraction;
        let joint_velocity: Vec<f64> = robot
            .joints
            .iter()
            .map(|j| j.max_velocity * fraction)
            .collect();
        let joint_acceleration: Vec<f64> = robot
            .joints
            .iter()
            .map(|j| max_acceleration(j) * fraction)
            .collect();
        let tool_acceleration = limits.max_acceleration.unwrap_or(f64::INFINITY);
        let point = |i: usize| GridPoint {
            first: &d.first[i],
            second: &d.second[i],
            joint_acceleration: &joint_acceleration,
            tool_acceleration,
        };
        // The highest squared speed each point's velocity limits allow, and which limit it is.
        let speed_cap: Vec<(f64, Limit)> = (0..n)
            .map(|i| {
                let mut cap = (
                    limits.max_speed.unwrap_or(UNBOUNDED_SPEED).powi(2),
                    Limit::ToolSpeed,
                );
                for (j, (d1, v)) in d.steepest[i].iter().zip(&joint_velocity).enumerate() {
                    if d1.abs() >= NEGLIGIBLE_DERIVATIVE && (v / d1).powi(2) < cap.0 {
                        cap = ((v / d1).powi(2), Limit::JointVelocity(j));
                    }
                }
                cap
            })
            .collect();
        // Backward: the largest squared speed at each point from which the end is reached at rest.
        let mut reachable = vec![0.0; n];
        for i in (0..n - 1).rev() {
            let h = s[i + 1] - s[i];
            let next = reachable[i + 1];
            let feasible = |x: f64| {
                point(i).accelerations(x).is_some_and(|((lo, _), (hi, _))| {
                    lo.max(-x / (2.0 * h)) <= hi.min((next - x) / (2.0 * h))
                })
            };
            let top = speed_cap[i].0;
            reachable[i] = if feasible(top) {
                top
            } else {
                let (mut low, mut high) = (0.0, top);
                for _ in 0..BISECTIONS {
                    let mid = 0.5 * (low + high);
                    if feasible(mid) {
                        low = mid;
                    } else {
                        high = mid;
                    }
                }
                low
            };
        }
        let mut x = limits.start_speed.powi(2);
        if x > reachable[0] {
            if x > reachable[0] * START_SPEED_TOLERANCE.powi(2) {
                return Err(TimingError::StartTooFast {
                    speed: limits.start_speed,
                    allowed: reachable[0].sqrt(),
                });
            }
            x = reachable[0];
        }
        // Forward: as hard as each point allows, staying within what can still stop.
        let mut speed = Vec::with_capacity(n);
        let mut t = Vec::with_capacity(n);
        let mut held = Vec::with_capacity(n - 1);
        let mut now = 0.0;
        for i in 0..n - 1 {
            let h = s[i + 1] - s[i];
            let ((lo, lo_limit), (hi, hi_limit)) = point(i)
                .accelerations(x)
                .ok_or(TimingError::Stuck { at: s[i] })?;
            let braking = (reachable[i + 1] - x) / (2.0 * h);
            let (u, limit) = if braking < hi {
                // Held back by what comes: braking as hard as the point's limits allow.
                (braking.max(lo), lo_limit)
            } else {
                (hi, hi_limit)
            };
            let next = (x + 2.0 * h * u).max(0.0);
            let at_cap = x >= speed_cap[i].0 * 0.98 && next >= speed_cap[i + 1].0 * 0.98;
            held.push(if at_cap { speed_cap[i].1 } else { limit });
            let (v0, v1) = (x.sqrt(), next.sqrt());
            if v0 + v1 <= 0.0 {
                return Err(TimingError::Stuck { at: s[i] });
            }
            speed.push(v0);
            t.push(now);
            now += 2.0 * h / (v0 + v1);
            x = next;
        }
        speed.push(x.sqrt());
        t.push(now);
        Ok(Self {
            s: s.to_vec(),
            speed,
            t,
            limits: held,
        })
    }

    /// The path's length.
    pub fn length(&self) -> f64 {
        self.s[self.s.len() - 1]
    }

    /// The highest speed along the path.
    pub fn peak_speed(&self) -> f64 {
        self.speed.iter().copied().fold(0.0, f64::max)
    }

    /// What held each stretch of the path: (limit, from, to) along it, neighbouring intervals
    /// held by the same limit merged.
    pub fn stretches(&self) -> Vec<(Limit, f64, f64)> {
        let mut out: Vec<(Limit, f64, f64)> = Vec::new();
        for (i, limit) in self.limits.iter().enumerate() {
            match out.last_mut() {
                Some((last, _, to)) if last == limit => *to = self.s[i + 1],
                _ => out.push((*limit, self.s[i], self.s[i + 1])),
            }
        }
        out
    }

    /// Time spent held by each limit, seconds.
    pub fn time_by_limit(&self) -> Vec<(Limit, f64)> {
        let mut out: Vec<(Limit, f64)> = Vec::new();
        for (i, limit) in self.limits.iter().enumerate() {
            let dt = self.t[i + 1] - self.t[i];
            match out.iter_mut().find(|(l, _)| l == limit) {
                Some((_, total)) => *total += dt,
                None => out.push((*limit, dt)),
            }
        }
        out.sort_by(|a, b| b.1.total_cmp(&a.1));
        out
    }
}

impl PathProfile for TimedPath {
    fn duration(&self) -> f64 {
        self.t[self.t.len() - 1]
    }

    fn position(&self, t: f64) -> f64 {
        if t <= 0.0 {
            return 0.0;
        }
        let i = self.t.partition_point(|ti| *ti <= t);
        if i >= self.t.len() {
            return self.length();
        }
        let i = i - 1;
        let (v0, v1) = (self.speed[i], self.speed[i + 1]);
        let h = self.s[i + 1] - self.s[i];
        let u = (v1 * v1 - v0 * v0) / (2.0 * h);
        let tau = t - self.t[i];
        (self.s[i] + v0 * tau + 0.5 * u * tau * tau).min(self.s[i + 1])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trajectory::Trapezoid;

    /// A straight joint-space path: joint 0 moves `rad_per_m` radians per metre of path.
    fn line(
        robot: &RobotModel,
        length: f64,
        rad_per_m: f64,
        n: usize,
    ) -> (Vec<f64>, Vec<Vec<f64>>) {
        let home = robot.home();
        let s: Vec<f64> = (0..n).map(|i| length * i as f64 / (n - 1) as f64).collect();
        let q = s
            .iter()
            .map(|si| {
                let mut c = home.clone();
                c[0] += rad_per_m * si;
                c
            })
            .collect();
        (s, q)
    }

    #[test]
    fn a_straight_path_is_a_trapezoid_at_the_joints_limits() {
        let robot = RobotModel::mover6();
        // Joint 0 turns 2 rad per metre: its 30°/s caps the tool at 0.262 m/s.
        let (s, q) = line(&robot, 0.5, 2.0, 201);
        let timed = TimedPath::new(&robot, &s, &q, &PathLimits::joints_only()).unwrap();
        let joint = &robot.joints[0];
        let cruise = joint.max_velocity / 2.0;
        let acceleration = max_acceleration(joint) / 2.0;
        let expected = Trapezoid::new(0.5, cruise, acceleration);
        assert!((timed.peak_speed() - cruise).abs() < 1e-6 * cruise);
        let (got, want) = (timed.duration(), expected.duration());
        assert!((got - want).abs() < 0.01 * want, "{got} s against {want} s");
        for t in [0.1, 0.5, 1.0, 1.5] {
            let (a, b) = (timed.position(t), expected.position(t));
            assert!((a - b).abs() < 2e-3, "at {t} s: {a} against {b}");
        }
        assert_eq!(timed.position(want * 2.0), 0.5);
        let held: Vec<Limit> = timed.stretches().iter().map(|(l, _, _)| *l).collect();
        assert_eq!(
            held,
            [
                Limit::JointAcceleration(0),
                Limit::JointVelocity(0),
                Limit::JointAcceleration(0)
            ]
        );
    }

    #[test]
    fn the_tool_caps_hold_where_they_are_lower_than_the_joints() {
        let robot = RobotModel::mover6();
        let (s, q) = line(&robot, 0.3, 0.5, 151);
        let limits = PathLimits {
            max_speed: Some(0.05),
            max_acceleration: Some(0.2),
            ..PathLimits::joints_only()
        };
        let timed = TimedPath::new(&robot, &s, &q, &limits).unwrap();
        assert!((timed.peak_speed() - 0.05).abs() < 1e-9);
        let want = Trapezoid::new(0.3, 0.05, 0.2).duration();
        assert!((timed.duration() - want).abs() < 0.01 * want);
        let time = timed.time_by_limit();
        assert_eq!(time[0].0, Limit::ToolSpeed, "{time:?}");
        assert!(time.iter().any(|(l, _)| *l == Limit::ToolAcceleration));
    }

    #[test]
    fn a_path_slows_where_a_joint_turns_faster_and_only_there() {
        let robot = RobotModel::mover6();
        let home = robot.home();
        // Joint 0 turns 0.5 rad/m, then 4 rad/m over the middle 0.1 m, then 0.5 again.
        let s: Vec<f64> = (0..=300).map(|i| f64::from(i) * 0.001).collect();
        let mut angle = 0.0;
        let mut q = Vec::new();
        for (i, si) in s.iter().enumerate() {
            if i > 0 {
                let rate = if (0.1..0.2).contains(si) { 4.0 } else { 0.5 };
                angle += rate * (si - s[i - 1]);
            }
            let mut c = home.clone();
            c[0] += angle;
            q.push(c);
        }
        let timed = TimedPath::new(&robot, &s, &q, &PathLimits::joints_only()).unwrap();
        let v_limit = robot.joints[0].max_velocity;
        let at = |s_m: f64| timed.speed[timed.s.partition_point(|si| *si < s_m - 1e-9)];
        assert!(at(0.15) <= v_limit / 4.0 * 1.001, "{}", at(0.15));
        assert!(at(0.15) >= v_limit / 4.0 * 0.99, "{}", at(0.15));
        assert!(at(0.05) > 2.0 * at(0.15) && at(0.25) > 2.0 * at(0.15));
        // Speeds along the whole path keep joint 0 within its velocity limit.
        for i in 1..s.len() {
            let rate = (q[i][0] - q[i - 1][0]) / (s[i] - s[i - 1]);
            let v = at(s[i]).max(at(s[i - 1])) * rate.abs();
            assert!(v <= v_limit * 1.01, "joint 0 at {v} rad/s at {} m", s[i]);
        }
    }

    #[test]
    fn a_start_too_fast_for_the_path_is_refused_and_one_within_is_kept() {
        let robot = RobotModel::mover6();
        let (s, q) = line(&robot, 0.2, 2.0, 101);
        let cruise = robot.joints[0].max_velocity / 2.0;
        let from = |speed: f64| PathLimits {
            start_speed: speed,
            ..PathLimits::joints_only()
        };
        let moving = TimedPath::new(&robot, &s, &q, &from(cruise * 0.5)).unwrap();
        assert!((moving.speed[0] - cruise * 0.5).abs() < 1e-12);
        assert!(matches!(
            TimedPath::new(&robot, &s, &q, &from(cruise * 1.5)),
            Err(TimingError::StartTooFast { .. })
        ));
        assert_eq!(
            TimedPath::new(&robot, &s[..1], &q[..1], &PathLimits::joints_only()).unwrap_err(),
            TimingError::BadPath
        );
    }
}
