//! The joint-limited bound of a traced path: how fast the tool could have gone along the path it
//! took (its positions and tool axes, as the arm's joints traced them) within every joint's
//! velocity and acceleration limits, from rest to rest, with no tool speed asked; and which
//! limit holds it where. What a job achieved is measured against it. Pure logic: no bus, no
//! clock.

use edgetrace_robot::RobotModel;
use edgetrace_robot::path_timing::{Limit, PathLimits, TimedPath, TimingError};
use edgetrace_robot::trajectory::PathProfile;
use nalgebra::Point3;

/// The traced path is timed on a grid this fine, metres (see `TIMING_GRID_M` in
/// [`crate::edge_trajectory`]).
const GRID_M: f64 = 0.005;

/// One continuous stretch of a trace (between base moves): the edge points the tool passed
/// (base frame) with the joints at each.
pub type TracedStretch = Vec<(Point3<f64>, Vec<f64>)>;

/// The bound of a traced path.
#[derive(Debug, Clone, PartialEq)]
pub struct SpeedBound {
    /// The fastest time along the whole path, seconds.
    pub trace_s: f64,
    /// Its length over that time, m/s.
    pub tool_speed_m_s: f64,
    /// The time each limit holds, seconds, largest first.
    pub limits: Vec<(String, f64)>,
    /// Where each limit holds: (limit, from, to), metres along the whole path, in order.
    pub stretches: Vec<(String, f64, f64)>,
}

/// The bound of `traced` (its stretches in order) on `robot`; `None` when nothing long enough
/// to time was traced, an error when a stretch cannot be timed (its joints jump).
pub fn speed_bound(
    robot: &RobotModel,
    traced: &[TracedStretch],
) -> Result<Option<SpeedBound>, TimingError> {
    let mut trace_s = 0.0;
    let mut along = 0.0;
    let mut by_limit: Vec<(Limit, f64)> = Vec::new();
    let mut stretches: Vec<(Limit, f64, f64)> = Vec::new();
    for (length, timed) in timed_stretches(robot, traced, &PathLimits::joints_only())? {
        trace_s += timed.duration();
        for (limit, t) in timed.time_by_limit() {
            match by_limit.iter_mut().find(|(l, _)| *l == limit) {
                Some((_, total)) => *total += t,
                None => by_limit.push((limit, t)),
            }
        }
        stretches.extend(
            timed
                .stretches()
                .into_iter()
                .map(|(l, from, to)| (l, along + from, along + to)),
        );
        along += length;
    }
    if trace_s <= 0.0 {
        return Ok(None);
    }
    by_limit.sort_by(|a, b| b.1.total_cmp(&a.1));
    Ok(Some(SpeedBound {
        trace_s,
        tool_speed_m_s: along / trace_s,
        limits: by_limit
            .into_iter()
            .map(|(l, t)| (l.describe(robot), t))
            .collect(),
        stretches: stretches
            .into_iter()
            .map(|(l, from, to)| (l.describe(robot), from, to))
            .collect(),
    }))
}

/// The fastest time along `traced` within `limits` (each stretch from rest to rest), seconds:
/// with the tool speed and acceleration a job asked, what it would have taken with the edge
/// known ahead all along and no stop.
pub fn trace_time(
    robot: &RobotModel,
    traced: &[TracedStretch],
    limits: &PathLimits,
) -> Result<f64, TimingError> {
    Ok(timed_stretches(robot, traced, limits)?
        .iter()
        .map(|(_, timed)| timed.duration())
        .sum())
}

/// Each stretch of `traced` long enough to time, timed within `limits`, with its length.
fn timed_stretches(
    robot: &RobotModel,
    traced: &[TracedStretch],
    limits: &PathLimits,
) -> Result<Vec<(f64, TimedPath)>, TimingError> {
    traced
        .iter()
        .filter_map(grid)
        .map(|(s, q)| Ok((s[s.len() - 1], TimedPath::new(robot, &s, &q, limits)?)))
        .collect()
}

/// The stretch's joints on a grid of about [`GRID_M`] along its arc length, interpolated
/// linearly between the samples; `None` when it is shorter than one grid step.
fn grid(stretch: &TracedStretch) -> Option<(Vec<f64>, Vec<Vec<f64>>)> {
    let points: Vec<Point3<f64>> = stretch.iter().map(|(p, _)| *p).collect();
    let cumulative = crate::path::arc_lengths(&points);
    let total = *cumulative.last()?;
    if total < GRID_M {
        return None;
    }
    let n = (total / GRID_M).ceil() as usize;
    let mut s = Vec::with_capacity(n + 1);
    let mut q = Vec::with_capacity(n + 1);
    for i in 0..=n {
        let at = total * i as f64 / n as f64;
        let k = cumulative
            .partition_point(|c| *c <= at)
            .clamp(1, cumulative.len() - 1);
        let (s0, s1) = (cumulative[k - 1], cumulative[k]);
        let f = if s1 > s0 { (at - s0) / (s1 - s0) } else { 0.0 };
        let (q0, q1) = (&stretch[k - 1].1, &stretch[k].1);
        s.push(at);
        q.push(q0.iter().zip(q1).map(|(a, b)| a + f * (b - a)).collect());
    }
    Some((s, q))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::{ToolGeometry, TraceSettings};
    use nalgebra::Isometry3;

    /// A straight edge the Mover6 traces with the fixed tool axis, sampled every 0.5 mm, from
    /// `from_y` to `to_y` at x = 0.5 m, z = 0.2 m.
    fn traced_line(robot: &RobotModel, from_y: f64, to_y: f64) -> TracedStretch {
        let settings = TraceSettings::default();
        let geometry = ToolGeometry {
            robot,
            t_flange_tool: Isometry3::translation(0.0, 0.0, 0.10),
            tool_rotation: settings.observation_tool_pose.isometry().rotation,
            standoff_m: settings.standoff_m,
        };
        let mut seed = robot.home();
        let n = ((to_y - from_y).abs() / 0.0005).round() as usize;
        (0..=n)
            .map(|i| {
                let y = from_y + (to_y - from_y) * i as f64 / n as f64;
                let p = Point3::new(0.5, y, 0.2);
                seed = geometry.solve(&p, &seed).unwrap();
                (p, seed.clone())
            })
            .collect()
    }

    #[test]
    fn the_bound_of_a_traced_line_is_a_joint_limited_speed_and_names_its_limits() {
        let robot = RobotModel::mover6();
        let line = traced_line(&robot, 0.1, -0.1);
        let bound = speed_bound(&robot, &[line]).unwrap().unwrap();
        // Far faster than the tool speeds asked (20–50 mm/s), but within what 30°/s joints
        // 0.5 m out can do.
        assert!(
            bound.tool_speed_m_s > 0.08 && bound.tool_speed_m_s < 0.5,
            "{} m/s",
            bound.tool_speed_m_s
        );
        assert!(!bound.limits.is_empty() && bound.limits[0].1 > 0.0);
        let held: f64 = bound.limits.iter().map(|(_, t)| t).sum();
        assert!((held - bound.trace_s).abs() < 1e-9);
        assert!(bound.stretches.first().unwrap().1 == 0.0);
        let end = bound.stretches.last().unwrap().2;
        assert!((end - 0.2).abs() < 1e-6, "{end}");
        assert!(bound.limits.iter().all(|(l, _)| l.starts_with("joint")));
        // Two stretches (a base move between) take the time of each, one after the other.
        let (a, b) = (
            traced_line(&robot, 0.1, 0.0),
            traced_line(&robot, 0.0, -0.1),
        );
        let split = speed_bound(&robot, &[a.clone(), b.clone()])
            .unwrap()
            .unwrap();
        let each = |s: TracedStretch| speed_bound(&robot, &[s]).unwrap().unwrap().trace_s;
        assert!((split.trace_s - each(a) - each(b)).abs() < 1e-9);
        assert!(
            split.trace_s > bound.trace_s,
            "a stop in the middle costs time"
        );
    }

    #[test]
    fn a_tool_speed_asked_below_the_bound_takes_the_length_over_that_speed_and_its_ramps() {
        let robot = RobotModel::mover6();
        let line = traced_line(&robot, 0.1, -0.1);
        let asked = PathLimits {
            max_speed: Some(0.02),
            max_acceleration: Some(0.08),
            ..PathLimits::joints_only()
        };
        let slow = trace_time(&robot, std::slice::from_ref(&line), &asked).unwrap();
        // 0.2 m at 20 mm/s, and half of each 0.25 s ramp.
        assert!((slow - 10.25).abs() < 0.05, "{slow} s");
        let fastest = speed_bound(&robot, &[line]).unwrap().unwrap().trace_s;
        assert!(fastest < slow / 3.0, "{fastest} s");
    }

    #[test]
    fn nothing_traced_has_no_bound() {
        let robot = RobotModel::mover6();
        assert_eq!(speed_bound(&robot, &[]), Ok(None));
        let short = vec![(Point3::origin(), robot.home())];
        assert_eq!(speed_bound(&robot, &[short]), Ok(None));
    }
}
