//! The tool along an edge, timed: as fast along the edge as every joint's velocity and
//! acceleration limits allow there, up to the tool speed asked ([`TimedPath`]: slower only where
//! a joint binds), sampled every [`SAMPLE_S`] with inverse kinematics at each sample, the tool
//! axis along the surface normals where they are followed ([`crate::tool_axis`]), and checked
//! within every joint's limits ([`edgetrace_robot::trajectory::check`]); continuations that
//! start from a running motion at its speed, and where the tool axis points along a plan. Pure
//! logic: no bus, no clock.

use crate::plan::{PlanError, ToolGeometry};
use crate::tool_axis::{AxisAngles, AxisProfile, Kept, Turning};
use edgetrace_robot::ik::{self, IkOptions};
use edgetrace_robot::path_timing::{PathLimits, TimedPath};
use edgetrace_robot::robot::RobotModel;
use edgetrace_robot::trajectory::{PathProfile, SAMPLE_S, StartState, Timed, check};
use nalgebra::{Point3, Vector3};

/// Least acceleration of the tool along the edge at the start and end of a stretch, m/s².
pub const TOOL_ACCELERATION_M_S2: f64 = 0.05;
/// Longest time the tool takes to reach its speed along the edge (and to stop from it),
/// seconds: faster tools accelerate harder, so the ramps do not dominate a stretch (at a fixed
/// 0.05 m/s² a tool asked for 0.1 m/s took 2 s and 0.1 m to get there, and a 0.2 m stretch
/// never got past it).
pub const TOOL_RAMP_S: f64 = 0.25;

/// The tool's acceleration along the edge at `speed`, m/s²: [`TOOL_ACCELERATION_M_S2`], or
/// steeper so the ramp takes at most [`TOOL_RAMP_S`].
pub fn tool_acceleration(speed: f64) -> f64 {
    TOOL_ACCELERATION_M_S2.max(speed / TOOL_RAMP_S)
}
/// Fractions of every joint's limits a stretch is timed within, tried in turn until its sampled
/// trajectory passes the limit check (the timing on its grid is a hair off the samples')...
const JOINT_FRACTIONS: [f64; 3] = [0.95, 0.85, 0.7];
/// ...and then, at the last of them, halvings of the tool speed asked: the joints can bend
/// between grid points (noisy normals followed exactly turn the wrist at every 5 mm vertex),
/// where only a slower tool keeps them within their limits.
const SPEED_HALVINGS: i32 = 8;
/// Spacing of the grid a stretch is timed on, metres: the joints' derivatives along the edge
/// come from IK solutions this far apart (closer, the IK's convergence noise shows in the
/// second derivative).
const TIMING_GRID_M: f64 = 0.005;
/// Where the tool axis follows a surface normal, it keeps every joint at least this far inside
/// its limits (radians) when another tilt within the cap does: the edge seen by the next
/// observation moves by a millimetre or two, and the Mover6's shoulder (joint 2) gains about
/// 0.4° per millimetre of edge at the far end of the `mdf-curved` sheet.
pub const LIMIT_MARGIN_RAD: f64 = 0.034_906_585_039_886_59; // 2°
/// Steps of tilt tried when looking for a tool axis with that margin, radians.
const TILT_STEP_RAD: f64 = 0.017_453_292_519_943_295; // 1°
/// Rounds of checking the tool axis along a path against the joint limits and keeping it
/// where it comes too near one.
const MARGIN_ROUNDS: usize = 4;

/// A cone of tool axes: its axis (unit) and half-angle, radians.
type Cone = (Vector3<f64>, f64);

/// The surface normal the tool axis follows at an edge point (base frame), or `None` to keep
/// the fixed orientation there: see [`ToolGeometry::solve_along`].
pub type NormalAt<'a> = &'a dyn Fn(&Point3<f64>) -> Option<Vector3<f64>>;

/// The tool along an edge, timed.
#[derive(Debug, Clone)]
pub struct EdgeTrajectory {
    /// Starts at the first edge point (where the approach left the arm).
    pub points: Timed,
    /// Joints at the first edge point.
    pub start: Vec<f64>,
    /// The highest tool speed along it, m/s: the set speed unless the joints bind all along.
    pub cruise_m_s: f64,
    /// Length of edge covered, metres.
    pub length_m: f64,
    /// Why the trajectory ends before the end of the path asked for, if it does.
    pub cut_short: Option<PlanError>,
}

/// Plans the tool along `path` (edge points in base frame, a few mm apart) from `seed` joints,
/// the tool axis along `normal_at` each point where it gives a normal, averaged and turning no
/// faster than `turning` allows ([`AxisProfile`]): the reachable prefix of the path (eq. 1 and
/// IK at every point), then timed from rest as fast as the joints allow up to `speed`
/// ([`timed_along`]), sampled every [`SAMPLE_S`] with IK at each sample seeded from the
/// previous one (no wrist flips). Where the axis is kept clear of a joint limit
/// ([`axis_profile`]) and that plan does not cover the path, the normals followed as they are
/// are tried too, and whichever covers more is taken.
pub fn along_edge(
    geometry: &ToolGeometry,
    seed: &[f64],
    path: &[Point3<f64>],
    normal_at: NormalAt,
    turning: &Turning,
    speed: f64,
) -> Result<EdgeTrajectory, PlanError> {
    path.first().ok_or(PlanError::EmptyPath)?;
    let (axes, kept) = axis_profile(geometry, path, normal_at, turning, None, seed);
    let plan = along_edge_on(geometry, seed, path, &axes, speed);
    if !kept {
        return plan;
    }
    further(plan, || {
        let blind = blind_profile(geometry, path, normal_at, turning, None);
        along_edge_on(geometry, seed, path, &blind, speed)
    })
}

/// [`along_edge`] with the tool axis along `axes`.
fn along_edge_on(
    geometry: &ToolGeometry,
    seed: &[f64],
    path: &[Point3<f64>],
    axes: &AxisProfile,
    speed: f64,
) -> Result<EdgeTrajectory, PlanError> {
    let first = path.first().ok_or(PlanError::EmptyPath)?;
    let start = geometry.solve_along(first, Some(&-axes.at(0.0)), seed)?;
    let (reachable, cut_short) = reachable_prefix(geometry, &start, path, axes);
    let rest = vec![0.0; start.len()];
    let from_rest = StartState {
        positions: &start,
        velocities: &rest,
        interval_s: 0.0,
    };
    let timed = timed_along(geometry, from_rest, &reachable, axes, speed)?;
    Ok(EdgeTrajectory {
        points: timed.points,
        start,
        cruise_m_s: timed.peak_m_s,
        length_m: timed.length_m,
        cut_short,
    })
}

/// A stretch's samples, timed.
struct Timing {
    points: Timed,
    peak_m_s: f64,
    length_m: f64,
}

/// Times `path` (reachable at every point, the tool axis along `axes`) from `start` as fast as
/// the joints allow up to `speed`, at the tool's speed along the edge at `start` (0 from rest),
/// to rest at its end: timed on a grid within the first of [`JOINT_FRACTIONS`] of the joints'
/// limits, then of [`SPEED_HALVINGS`] of `speed`, whose samples pass the limit check.
fn timed_along(
    geometry: &ToolGeometry,
    start: StartState,
    path: &[Point3<f64>],
    axes: &AxisProfile,
    speed: f64,
) -> Result<Timing, PlanError> {
    let first = path.first().ok_or(PlanError::EmptyPath)?;
    let length_m = crate::path::length(path);
    if path.len() < 2 || length_m < 1e-9 {
        return Ok(Timing {
            points: vec![(SAMPLE_S, start.positions.to_vec())],
            peak_m_s: 0.0,
            length_m,
        });
    }
    let (grid_s, grid_q) = timing_grid(geometry, start.positions, path, axes)?;
    let start_speed = tool_speed(geometry, &start);
    let mut failure = String::new();
    let last_fraction = JOINT_FRACTIONS[JOINT_FRACTIONS.len() - 1];
    let tries = JOINT_FRACTIONS
        .iter()
        .map(|f| (*f, speed))
        .chain((1..=SPEED_HALVINGS).map(|k| (last_fraction, speed / 2f64.powi(k))));
    let mut slowest = speed;
    for (fraction, cap) in tries {
        slowest = cap;
        let limits = PathLimits {
            max_speed: Some(cap.max(start_speed)),
            max_acceleration: Some(tool_acceleration(cap)),
            joint_fraction: fraction,
            start_speed,
        };
        let profile = match TimedPath::new(geometry.robot, &grid_s, &grid_q, &limits) {
            Ok(profile) => profile,
            Err(e) => {
                failure = e.to_string();
                continue;
            }
        };
        let points = sample_path(geometry, start.positions, path, axes, &profile)?;
        match check(geometry.robot, start, &points, 1.0) {
            Ok(()) => {
                return Ok(Timing {
                    points,
                    peak_m_s: profile.peak_speed(),
                    length_m,
                });
            }
            Err(e) => failure = e.to_string(),
        }
    }
    Err(PlanError::NoSolution {
        point: *first,
        reason: format!(
            "the arm cannot follow this edge within its joint limits even at {:.1} mm/s \
             (entering at {:.1} mm/s): {failure}",
            slowest * 1e3,
            start_speed * 1e3
        ),
    })
}

/// The joints along `path` on a grid of about [`TIMING_GRID_M`] from `start` (at its first
/// point): arc lengths and IK solutions, each seeded from the one before.
fn timing_grid(
    geometry: &ToolGeometry,
    start: &[f64],
    path: &[Point3<f64>],
    axes: &AxisProfile,
) -> Result<(Vec<f64>, Vec<Vec<f64>>), PlanError> {
    let cumulative = crate::path::arc_lengths(path);
    let total = cumulative[cumulative.len() - 1];
    let n = ((total / TIMING_GRID_M).ceil() as usize).max(2);
    let mut s = vec![0.0];
    let mut q = vec![start.to_vec()];
    for i in 1..=n {
        let at = total * i as f64 / n as f64;
        let point = crate::path::point_at_length(path, &cumulative, at);
        let solved = geometry.solve_along(&point, Some(&-axes.at(at)), &q[i - 1])?;
        s.push(at);
        q.push(solved);
    }
    Ok((s, q))
}

/// How fast the edge point the tool points at moves with the arm at `start`, m/s.
fn tool_speed(geometry: &ToolGeometry, start: &StartState) -> f64 {
    const DT_S: f64 = 1e-3;
    if start.velocities.iter().all(|v| *v == 0.0) {
        return 0.0;
    }
    let ahead: Vec<f64> = start
        .positions
        .iter()
        .zip(start.velocities)
        .map(|(q, v)| q + v * DT_S)
        .collect();
    match (
        geometry.edge_point_at(start.positions),
        geometry.edge_point_at(&ahead),
    ) {
        (Some(a), Some(b)) => (b - a).norm() / DT_S,
        _ => 0.0,
    }
}

/// Plans the tool on along `path` without stopping: the arm is at `start` with the tool at
/// `path[0]` already moving along the path at `speed`; it holds the speed and comes to rest at
/// the end of the reachable prefix. The tool axis starts from the one the arm holds at the
/// join and turns from there towards `normal_at`'s (see [`along_edge`]). Fails (so the caller
/// lets the current motion end instead) when the continuation would break a limit at the join
/// or after it. As [`along_edge`], the normals followed as they are are tried too where the
/// axis kept clear of a joint limit does not cover the path.
pub fn continue_along_edge(
    geometry: &ToolGeometry,
    start: StartState,
    path: &[Point3<f64>],
    normal_at: NormalAt,
    turning: &Turning,
    speed: f64,
) -> Result<EdgeTrajectory, PlanError> {
    let first = path.first().ok_or(PlanError::EmptyPath)?;
    let held = geometry
        .robot
        .forward(start.positions)
        .map_err(|e| PlanError::NoSolution {
            point: *first,
            reason: format!("the joints at the join: {e}"),
        })?;
    let held_axis = (held * geometry.t_flange_tool).rotation * Vector3::z();
    let (axes, kept) = axis_profile(
        geometry,
        path,
        normal_at,
        turning,
        Some(held_axis),
        start.positions,
    );
    let plan = continue_on(geometry, start, path, &axes, speed);
    if !kept {
        return plan;
    }
    further(plan, || {
        let blind = blind_profile(geometry, path, normal_at, turning, Some(held_axis));
        continue_on(geometry, start, path, &blind, speed)
    })
}

/// [`continue_along_edge`] with the tool axis along `axes`.
fn continue_on(
    geometry: &ToolGeometry,
    start: StartState,
    path: &[Point3<f64>],
    axes: &AxisProfile,
    speed: f64,
) -> Result<EdgeTrajectory, PlanError> {
    let first = path.first().ok_or(PlanError::EmptyPath)?;
    let (reachable, cut_short) = reachable_prefix(geometry, start.positions, path, axes);
    let timed = timed_along(geometry, start, &reachable, axes, speed).map_err(|e| match e {
        PlanError::NoSolution { reason, .. } => PlanError::NoSolution {
            point: *first,
            reason: format!("continuing at up to {:.1} mm/s: {reason}", speed * 1e3),
        },
        other => other,
    })?;
    Ok(EdgeTrajectory {
        points: timed.points,
        start: start.positions.to_vec(),
        cruise_m_s: timed.peak_m_s,
        length_m: timed.length_m,
        cut_short,
    })
}

/// [`along_edge`] with the tool axis along `normal_at`, unless the fixed orientation covers
/// more of `path` (a tilted tool can leave a small arm's reach or wrist limits sooner).
pub fn along_edge_or_fixed(
    geometry: &ToolGeometry,
    seed: &[f64],
    path: &[Point3<f64>],
    normal_at: NormalAt,
    turning: &Turning,
    speed: f64,
) -> Result<EdgeTrajectory, PlanError> {
    further(
        along_edge(geometry, seed, path, normal_at, turning, speed),
        || along_edge(geometry, seed, path, &|_| None, turning, speed),
    )
}

/// [`continue_along_edge`] with the tool axis along `normal_at`, unless turning back to the
/// fixed orientation (from the axis held at the join, within `turning`) covers more of `path`.
///
/// A continuation either way cut short at a point the arm reaches with another tool axis (the
/// fixed one, or a tilt within the cap clear of the joint limits) fails instead: the axis held
/// at the join cannot turn in time there, but a stretch planned from rest, where the running
/// one ends, chooses its axis afresh and gets past it. (Cut short, the trace would stop at
/// that point: a fixed cell fails the job there.)
pub fn continue_along_edge_or_fixed(
    geometry: &ToolGeometry,
    start: StartState,
    path: &[Point3<f64>],
    normal_at: NormalAt,
    turning: &Turning,
    speed: f64,
) -> Result<EdgeTrajectory, PlanError> {
    let plan = further(
        continue_along_edge(geometry, start, path, normal_at, turning, speed),
        || continue_along_edge(geometry, start, path, &|_| None, turning, speed),
    )?;
    let Some(cut) = &plan.cut_short else {
        return Ok(plan);
    };
    let (point, reason) = match cut {
        PlanError::NoSolution { point, reason } => (point, reason.clone()),
        PlanError::OutOfReach { point, .. } => (point, cut.to_string()),
        PlanError::EmptyPath => return Ok(plan),
    };
    let last = plan.points.last().map_or(start.positions, |(_, q)| q);
    if reachable_otherwise(geometry, point, normal_at, last, turning.max_tilt_rad) {
        return Err(PlanError::NoSolution {
            point: *point,
            reason: format!(
                "{reason}, and the tool axis held at the join cannot turn in time for another \
                 that reaches it: the stretch ends and the next starts from rest"
            ),
        });
    }
    Ok(plan)
}

/// Whether the arm reaches `edge_point` from about `seed` with the fixed tool axis, or with a
/// tilt within `max_tilt` of it clear of the joint limits (see [`clearer_tilts`]).
fn reachable_otherwise(
    geometry: &ToolGeometry,
    edge_point: &Point3<f64>,
    normal_at: NormalAt,
    seed: &[f64],
    max_tilt: f64,
) -> bool {
    if geometry.solve(edge_point, seed).is_ok() {
        return true;
    }
    let fixed = geometry.tool_rotation * Vector3::z();
    let wanted = wanted_axis(geometry, normal_at, edge_point);
    // From the joints where the continuation stops, a few millimetres back.
    let options = IkOptions {
        restarts: 0,
        ..IkOptions::default()
    };
    clearer_tilts(
        geometry,
        edge_point,
        &wanted,
        &fixed,
        f64::NEG_INFINITY,
        seed,
        &options,
        max_tilt,
    )
    .is_some()
}

/// `preferred` if it covers its whole path, else whichever of it and `fallback` covers more.
fn further(
    preferred: Result<EdgeTrajectory, PlanError>,
    fallback: impl FnOnce() -> Result<EdgeTrajectory, PlanError>,
) -> Result<EdgeTrajectory, PlanError> {
    if matches!(&preferred, Ok(plan) if plan.cut_short.is_none()) {
        return preferred;
    }
    match (preferred, fallback()) {
        (Ok(p), Ok(f)) if f.length_m > p.length_m + 1e-9 => Ok(f),
        (Ok(p), _) => Ok(p),
        (Err(_), Ok(f)) => Ok(f),
        (Err(e), Err(_)) => Err(e),
    }
}

/// The tool axis along `path` (not empty): along `-normal_at` where it gives a normal, else the
/// fixed axis, averaged and rate-limited by `turning`, from `held` when the motion so far fixes
/// it; and kept clear of the joint limits. Followed blindly, the capped normals can walk the arm
/// into a limit the fixed axis stays clear of: at the far end of the curved MDF sheet the
/// normals are 35° off the fixed axis and the cap turns the tool 10° towards them; each degree
/// of that costs the Mover6's shoulder (joint 2) about 1.3° of its 60° limit, where the fixed
/// axis leaves it 7.3° at (0.591, -0.287, 0.25) m and 0.5° at the sheet's end. At the rate
/// limit the axis cannot turn back once that end comes into view. So the IK solution of every
/// point (seeded along the path from `seed`) is checked: where a normal is followed and a
/// joint comes within [`LIMIT_MARGIN_RAD`] of its limit, the tilts that keep the margin (see
/// [`clearer_tilts`]; else the one with the most) are kept there, and the profile turns into
/// them early enough ([`AxisProfile::keeping`]); checked again until nothing changes. Whether
/// anything was kept.
fn axis_profile(
    geometry: &ToolGeometry,
    path: &[Point3<f64>],
    normal_at: NormalAt,
    turning: &Turning,
    held: Option<Vector3<f64>>,
    seed: &[f64],
) -> (AxisProfile, bool) {
    let wanted = |p: &Point3<f64>| wanted_axis(geometry, normal_at, p);
    let cumulative = crate::path::arc_lengths(path);
    let mut keep: Vec<Kept> = Vec::new();
    // Points already searched for a clearer tilt.
    let mut searched: Vec<bool> = vec![false; path.len()];
    for _ in 0..MARGIN_ROUNDS {
        let profile = AxisProfile::keeping(path, &wanted, held, turning, &keep)
            .expect("the path is not empty");
        let mut added = false;
        let mut previous = seed.to_vec();
        for (i, (p, s)) in path.iter().zip(&cumulative).enumerate() {
            // A continuation's first axis is the one the arm holds.
            if i == 0 && held.is_some() {
                continue;
            }
            let options = if i == 0 {
                IkOptions::default()
            } else {
                IkOptions {
                    restarts: 0,
                    ..IkOptions::default()
                }
            };
            let axis = profile.at(*s);
            let solved = solve_axis(geometry, p, &axis, &previous, &options);
            let margin = solved
                .as_ref()
                .map_or(f64::NEG_INFINITY, |q| limit_margin(geometry.robot, q));
            let normal_followed = normal_at(p).is_some();
            if searched[i] || !normal_followed || margin >= LIMIT_MARGIN_RAD {
                if let Some(q) = solved {
                    previous = q;
                }
                continue;
            }
            searched[i] = true;
            match clearer_tilts(
                geometry,
                p,
                &wanted(p),
                &axis,
                margin,
                &previous,
                &options,
                turning.max_tilt_rad,
            ) {
                Some(((centre, radius_rad), q)) => {
                    keep.push(Kept {
                        at_m: *s,
                        centre,
                        radius_rad,
                    });
                    added = true;
                    previous = q;
                }
                None => {
                    if let Some(q) = solved {
                        previous = q;
                    }
                }
            }
        }
        if !added {
            return (profile, !keep.is_empty());
        }
    }
    let profile =
        AxisProfile::keeping(path, &wanted, held, turning, &keep).expect("the path is not empty");
    (profile, true)
}

/// The tool axis wanted at `p`: along `-normal_at`, or the fixed axis where it gives none.
fn wanted_axis(geometry: &ToolGeometry, normal_at: NormalAt, p: &Point3<f64>) -> Vector3<f64> {
    normal_at(p)
        .and_then(|n| n.try_normalize(1e-9))
        .map_or(geometry.tool_rotation * Vector3::z(), |n| -n)
}

/// The tool axis along `path` (not empty) following `normal_at` as [`axis_profile`] does, but
/// blind to the joint limits.
fn blind_profile(
    geometry: &ToolGeometry,
    path: &[Point3<f64>],
    normal_at: NormalAt,
    turning: &Turning,
    held: Option<Vector3<f64>>,
) -> AxisProfile {
    let wanted = |p: &Point3<f64>| wanted_axis(geometry, normal_at, p);
    AxisProfile::new(path, &wanted, held, turning).expect("the path is not empty")
}

/// IK for the tool at the stand-off from `edge_point` along `axis` (no eq. 1 error detail: the
/// reach is checked by the IK too), seeded with `seed`.
fn solve_axis(
    geometry: &ToolGeometry,
    edge_point: &Point3<f64>,
    axis: &Vector3<f64>,
    seed: &[f64],
    options: &IkOptions,
) -> Option<Vec<f64>> {
    let rotation = geometry.tool_rotation_for(Some(&-axis)).ok()?;
    let target = geometry.flange_target_along(edge_point, rotation);
    ik::solve(geometry.robot, &target, seed, options).ok()
}

/// How far the nearest joint of `q` is inside its limits, radians (negative outside).
fn limit_margin(robot: &RobotModel, q: &[f64]) -> f64 {
    robot
        .joints
        .iter()
        .zip(q)
        .map(|(j, v)| (v - j.lower).min(j.upper - v))
        .fold(f64::INFINITY, f64::min)
}

/// The tool axes for `edge_point` clearer of the joint limits than `axis` (whose joints are
/// `margin` inside them, or unsolvable), as a cone: tilts from the fixed axis in the plane of
/// the fixed axis and `wanted` (or `axis`, when `wanted` is the fixed axis), within `max_tilt`
/// either side, tried every [`TILT_STEP_RAD`] from `axis`'s outwards; the nearest that keeps
/// [`LIMIT_MARGIN_RAD`] and the tilts on past it that still do (the cone spans them), else the
/// one with the most margin alone if it has more than `margin`. With the joints of the nearest.
#[allow(clippy::too_many_arguments)]
fn clearer_tilts(
    geometry: &ToolGeometry,
    edge_point: &Point3<f64>,
    wanted: &Vector3<f64>,
    axis: &Vector3<f64>,
    margin: f64,
    seed: &[f64],
    options: &IkOptions,
    max_tilt: f64,
) -> Option<(Cone, Vec<f64>)> {
    let fixed = (geometry.tool_rotation * Vector3::z()).normalize();
    let across = |v: &Vector3<f64>| (v - fixed * fixed.dot(v)).try_normalize(1e-3);
    let towards = across(wanted).or_else(|| across(axis))?;
    let about = nalgebra::Unit::new_normalize(fixed.cross(&towards));
    let tilted = |tilt: f64| nalgebra::UnitQuaternion::from_axis_angle(&about, tilt) * fixed;
    let within = |tilt: f64| tilt.abs() <= max_tilt + 1e-12;
    let from = axis.dot(&towards).atan2(axis.dot(&fixed));
    let clear = |tilt: f64, seed: &[f64]| {
        let q = solve_axis(geometry, edge_point, &tilted(tilt), seed, options)?;
        let m = limit_margin(geometry.robot, &q);
        Some((m, q))
    };
    let steps = (2.0 * max_tilt / TILT_STEP_RAD).ceil() as i32 + 1;
    let mut best: Option<(f64, f64, Vec<f64>)> = None;
    for k in 1..=steps {
        for direction in [-1.0, 1.0] {
            let tilt = from + direction * f64::from(k) * TILT_STEP_RAD;
            if !within(tilt) {
                continue;
            }
            let Some((m, q)) = clear(tilt, seed) else {
                continue;
            };
            if m >= LIMIT_MARGIN_RAD {
                // On past it while the margin holds.
                let mut last = tilt;
                let mut q_last = q.clone();
                loop {
                    let next = last + direction * TILT_STEP_RAD;
                    if !within(next) {
                        break;
                    }
                    match clear(next, &q_last) {
                        Some((m, q)) if m >= LIMIT_MARGIN_RAD => {
                            last = next;
                            q_last = q;
                        }
                        _ => break,
                    }
                }
                let middle = (tilt + last) / 2.0;
                return Some(((tilted(middle), (last - tilt).abs() / 2.0), q));
            }
            if best.as_ref().is_none_or(|(b, _, _)| m > *b) {
                best = Some((m, tilt, q));
            }
        }
    }
    best.filter(|(m, _, _)| *m > margin)
        .map(|(_, tilt, q)| ((tilted(tilt), 0.0), q))
}

/// The points of `path` from its first up to the first one eq. 1 or IK rejects, and why.
fn reachable_prefix(
    geometry: &ToolGeometry,
    start: &[f64],
    path: &[Point3<f64>],
    axes: &AxisProfile,
) -> (Vec<Point3<f64>>, Option<PlanError>) {
    let mut reachable = vec![path[0]];
    let mut previous = start.to_vec();
    for (p, s) in path.iter().zip(crate::path::arc_lengths(path)).skip(1) {
        match geometry.solve_along(p, Some(&-axes.at(s)), &previous) {
            Ok(q) => {
                previous = q;
                reachable.push(*p);
            }
            Err(e) => return (reachable, Some(e)),
        }
    }
    (reachable, None)
}

fn sample_path(
    geometry: &ToolGeometry,
    start: &[f64],
    path: &[Point3<f64>],
    axes: &AxisProfile,
    profile: &impl PathProfile,
) -> Result<Timed, PlanError> {
    let cumulative = crate::path::arc_lengths(path);
    if profile.duration() <= 0.0 || path.len() < 2 {
        return Ok(vec![(SAMPLE_S, start.to_vec())]);
    }
    let total = cumulative[cumulative.len() - 1];
    let mut previous = start.to_vec();
    let mut out = Vec::new();
    for t in profile.sample_times() {
        let s = profile.position(t);
        let point = crate::path::point_at_length(path, &cumulative, s.clamp(0.0, total));
        let q = geometry.solve_along(&point, Some(&-axes.at(s)), &previous)?;
        out.push((t, q.clone()));
        previous = q;
    }
    Ok(out)
}

/// Where the tool axis points along a planned trajectory, in degrees: the largest angle it
/// turns from the fixed orientation, and the mean angle between it and `-normal` at the samples
/// where `normal_at` gives a normal for the edge point the tool points at (none if it never
/// does).
pub fn tool_axis_angles(
    geometry: &ToolGeometry,
    points: &Timed,
    normal_at: NormalAt,
) -> (f64, Option<f64>) {
    let fixed = geometry.tool_rotation * Vector3::z();
    let mut angles = AxisAngles::default();
    for (_, q) in points {
        if let Some((axis, edge_point)) = tool_axis_at(geometry, q) {
            angles.record(&axis, &fixed, normal_at(&edge_point).as_ref());
        }
    }
    (angles.largest_turn_deg(), angles.mean_off_normal_deg())
}

/// The tool axis with joints `q` and the edge point it points at (the stand-off along it).
pub fn tool_axis_at(geometry: &ToolGeometry, q: &[f64]) -> Option<(Vector3<f64>, Point3<f64>)> {
    let t_base_tool = geometry.robot.forward(q).ok()? * geometry.t_flange_tool;
    let axis = t_base_tool.rotation * Vector3::z();
    let edge_point = Point3::from(t_base_tool.translation.vector) + axis * geometry.standoff_m;
    Some((axis, edge_point))
}

/// `path` moved to start at `from` (where the tool is), the shift fading out linearly over the
/// first `blend_m` metres, so a continuation planned on a fresh observation (which sees the edge
/// a little off the one the tool follows) joins the motion without a sideways jump.
pub fn join_path(path: &[Point3<f64>], from: &Point3<f64>, blend_m: f64) -> Vec<Point3<f64>> {
    let Some(first) = path.first() else {
        return Vec::new();
    };
    let shift = from - first;
    let mut along = 0.0;
    let mut previous = *first;
    path.iter()
        .map(|p| {
            along += (p - previous).norm();
            previous = *p;
            p + shift * (1.0 - along / blend_m).max(0.0)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::edge_map::{EdgeMap, SurfaceNormals};
    use crate::plan::TraceSettings;
    use edgetrace_robot::trajectory::state_at;
    use nalgebra::Isometry3;

    /// The tool axis exactly along the normals given (no averaging, no rate limit).
    const EXACT: Turning = Turning {
        window_m: 0.0,
        max_turn_rad_per_m: 1e3,
        max_tilt_rad: 0.174_532_925_199_432_95,
    };

    fn rest(q: &[f64]) -> StartState<'_> {
        StartState {
            positions: q,
            velocities: &[0.0; 6],
            interval_s: 0.0,
        }
    }

    fn geometry(robot: &RobotModel) -> ToolGeometry<'_> {
        let settings = TraceSettings::default();
        ToolGeometry {
            robot,
            t_flange_tool: Isometry3::translation(0.0, 0.0, 0.10),
            tool_rotation: settings.observation_tool_pose.isometry().rotation,
            standoff_m: settings.standoff_m,
        }
    }

    fn tool_speeds(g: &ToolGeometry, points: &Timed) -> Vec<f64> {
        points
            .windows(2)
            .map(|w| {
                let a = g.edge_point_at(&w[0].1).unwrap();
                let b = g.edge_point_at(&w[1].1).unwrap();
                (b - a).norm() / (w[1].0 - w[0].0)
            })
            .collect()
    }

    /// Plans `path` at `speed` with the tool axis along `normal_at` and checks the limits, the
    /// steady speed, the end point, the tool axis at every sample (along the normal given for
    /// the edge point it points at, or the fixed axis where none is) and that no joint jumps.
    fn check_edge(path: &[Point3<f64>], normal_at: NormalAt, speed: f64) {
        let robot = RobotModel::mover6();
        let g = geometry(&robot);
        let plan = along_edge(&g, &robot.home(), path, normal_at, &EXACT, speed).unwrap();
        assert!(plan.cut_short.is_none(), "{:?}", plan.cut_short);
        assert!(
            (plan.cruise_m_s - speed).abs() < 1e-9,
            "{} m/s",
            plan.cruise_m_s
        );
        let (v, a) =
            edgetrace_robot::trajectory::sampled_limit_ratios(&robot, &plan.start, &plan.points);
        assert!(v <= 1.0, "velocity at {v:.3} of its limit");
        assert!(a <= 1.0, "acceleration at {a:.3} of its limit");
        // Between the ramps (0.25 s each at 20 mm/s), the tool holds the set speed within 5 %.
        let ramp_samples = (speed / tool_acceleration(speed) / SAMPLE_S).ceil() as usize + 1;
        let speeds = tool_speeds(&g, &plan.points);
        let steady = &speeds[ramp_samples..speeds.len() - ramp_samples];
        assert!(steady.len() > 50);
        for s in steady {
            assert!(
                (s - speed).abs() < 0.05 * speed,
                "tool at {:.2} mm/s",
                s * 1e3
            );
        }
        // And it ends on the path's last point.
        let end = g.edge_point_at(&plan.points.last().unwrap().1).unwrap();
        assert!((end - path.last().unwrap()).norm() < 1e-4);
        let fixed_axis = g.tool_rotation * Vector3::z();
        let mut previous = plan.start.clone();
        for (t, q) in &plan.points {
            let axis = (robot.forward(q).unwrap() * g.t_flange_tool).rotation * Vector3::z();
            let edge_point = g.edge_point_at(q).unwrap();
            let wanted = normal_at(&edge_point).map_or(fixed_axis, |n| -n);
            assert!(
                axis.angle(&wanted) < 1e-3,
                "at {t:.2} s the tool axis is {:.3}° off",
                axis.angle(&wanted).to_degrees()
            );
            let step = edgetrace_robot::ik::max_joint_change(q, &previous);
            assert!(step < 0.02, "a joint jumps {step:.3} rad at {t:.2} s");
            previous = q.clone();
        }
    }

    /// A bump 25 mm high and 50 mm wide, as on the aerostructure's top edge.
    fn bump() -> Vec<Point3<f64>> {
        let path: Vec<Point3<f64>> = (0..=60)
            .map(|i| {
                let y = 0.15 - i as f64 * 0.005;
                let z = 0.21 + 0.025 * (-((y - 0.0) / 0.05).powi(2)).exp();
                Point3::new(0.50, y, z)
            })
            .collect();
        crate::path::resample(&path, 0.005)
    }

    #[test]
    fn a_straight_edge_is_traced_at_a_steady_speed_within_limits() {
        let path: Vec<Point3<f64>> = (0..=40)
            .map(|i| Point3::new(0.50, 0.10 - i as f64 * 0.005, 0.20 + 0.0008 * i as f64))
            .collect();
        check_edge(&path, &|_| None, 0.02);
    }

    #[test]
    fn a_curved_edge_is_traced_at_a_steady_speed_within_limits() {
        check_edge(&bump(), &|_| None, 0.02);
    }

    #[test]
    fn the_tool_axis_follows_turning_normals_along_a_curved_edge_within_limits() {
        // Out of the material towards the arm (-x), turning by up to 8.5° about z along the
        // edge (the Mover6's wrist allows little more here) and tilting by up to 8.5° up and
        // down with the bump.
        let normal =
            |p: &Point3<f64>| Some(Vector3::new(-1.0, p.y, -0.15 * (p.y / 0.05).sin()).normalize());
        check_edge(&bump(), &normal, 0.02);
        let robot = RobotModel::mover6();
        let g = geometry(&robot);
        let plan = along_edge(&g, &robot.home(), &bump(), &normal, &EXACT, 0.02).unwrap();
        let (turn, off) = tool_axis_angles(&g, &plan.points, &normal);
        let steepest = bump()
            .iter()
            .map(|p| normal(p).unwrap().angle(&-Vector3::x()).to_degrees())
            .fold(0.0, f64::max);
        assert!(
            (turn - steepest).abs() < 0.2,
            "turned {turn:.2}° of {steepest:.2}°"
        );
        assert!(off.unwrap() < 0.05, "{off:?}°");
        let fixed = along_edge(&g, &robot.home(), &bump(), &|_| None, &EXACT, 0.02).unwrap();
        let (turn, off) = tool_axis_angles(&g, &fixed.points, &normal);
        assert!(turn < 1e-3, "turned {turn:.2}°");
        assert!(off.unwrap() > 2.0, "{off:?}°");
        assert_eq!(tool_axis_angles(&g, &fixed.points, &|_| None).1, None);
        // Where the normals followed leave the wrist's limits sooner, the fixed orientation
        // covers the whole edge and is taken; where they do not, they are followed.
        let steep = |p: &Point3<f64>| {
            Some(Vector3::new(-1.0, 2.0 * p.y, -0.2 * (p.y / 0.05).sin()).normalize())
        };
        let cut = along_edge(&g, &robot.home(), &bump(), &steep, &EXACT, 0.02).unwrap();
        assert!(cut.cut_short.is_some());
        let taken = along_edge_or_fixed(&g, &robot.home(), &bump(), &steep, &EXACT, 0.02).unwrap();
        assert!(taken.cut_short.is_none() && taken.length_m > cut.length_m);
        assert!(tool_axis_angles(&g, &taken.points, &steep).0 < 1e-3);
        let followed =
            along_edge_or_fixed(&g, &robot.home(), &bump(), &normal, &EXACT, 0.02).unwrap();
        assert!((tool_axis_angles(&g, &followed.points, &normal).0 - steepest).abs() < 0.2);
    }

    /// A spar-like top edge (a 30 mm bump) with the face's normal -x as the detector sees it:
    /// every 1 mm point's normal off by up to ±`noise_deg` in each direction, fused into an edge
    /// map (which averages them over 15 mm) and capped as the service does.
    fn noisy_spar(noise_deg: f64, tilt_deg: f64, seed: u64) -> (Vec<Point3<f64>>, EdgeMap) {
        use rand::{Rng, SeedableRng, rngs::StdRng};
        let mut rng = StdRng::seed_from_u64(seed);
        let points: Vec<Point3<f64>> = (0..=240)
            .map(|i| {
                let y = 0.12 - i as f64 * 0.001;
                Point3::new(0.50, y, 0.21 + 0.03 * (-(y / 0.05).powi(2)).exp())
            })
            .collect();
        let face = -Vector3::new(1.0, tilt_deg.to_radians().tan(), 0.0).normalize();
        let a = noise_deg.to_radians();
        let normals: Vec<Vector3<f64>> = points
            .iter()
            .map(|_| {
                let mut wobble = || {
                    if a > 0.0 {
                        rng.random_range(-a..a)
                    } else {
                        0.0
                    }
                };
                let wobble = Vector3::new(0.0, wobble(), wobble());
                (face + wobble).normalize()
            })
            .collect();
        let map = EdgeMap::new(&points, &SurfaceNormals::new(&points, &normals), 0.005);
        (map.points().to_vec(), map)
    }

    #[test]
    fn noisy_normals_are_followed_at_the_set_speed_once_averaged() {
        // What broke the Mover6's wrist on the spar: the fused normals still wobble by a
        // fraction of a degree from one 5 mm vertex to the next, and following them exactly
        // bends the tool axis at every vertex; wrist joint 4 then breaks its acceleration limit
        // and the speed is halved until it does not.
        let robot = RobotModel::mover6();
        let g = geometry(&robot);
        let settings = TraceSettings::default();
        let fixed_axis = g.tool_rotation * Vector3::z();
        let (path, map) = noisy_spar(3.5, 0.0, 3);
        let normal_at = |p: &Point3<f64>| settings.tool_normal(map.normal_at(p), &fixed_axis);
        let exact = along_edge(&g, &robot.home(), &path, &normal_at, &EXACT, 0.02).unwrap();
        assert!(exact.cruise_m_s < 0.02, "{} m/s", exact.cruise_m_s);
        let turning = settings.turning();
        let plan = along_edge(&g, &robot.home(), &path, &normal_at, &turning, 0.02).unwrap();
        assert!(plan.cut_short.is_none());
        assert!(
            (plan.cruise_m_s - 0.02).abs() < 1e-9,
            "{} m/s",
            plan.cruise_m_s
        );
        let (v, a) =
            edgetrace_robot::trajectory::sampled_limit_ratios(&robot, &plan.start, &plan.points);
        assert!(v <= 1.0 && a <= 1.0, "velocity {v:.3}, acceleration {a:.3}");
        // The tool axis stays near the true normal (-x), nearer than the map's own normals.
        let truth = |_: &Point3<f64>| Some(-Vector3::x());
        let (turn, off) = tool_axis_angles(&g, &plan.points, &truth);
        let (_, map_off) = tool_axis_angles(&g, &exact.points, &truth);
        assert!(
            turn < 1.5 && off.unwrap() < map_off.unwrap(),
            "turned {turn:.2}°, {off:?}° off the face (the map: {map_off:?}°)"
        );
    }

    #[test]
    fn a_splice_onto_a_tilted_observation_turns_from_the_axis_held_at_the_join() {
        // The running stretch follows a face seen 3° round; the fresh observation at the splice
        // sees it square. Taking the new normal at once would turn the tool by 3° in one
        // sample: refused. Turning from the held axis at the rate limit keeps every limit.
        let robot = RobotModel::mover6();
        let g = geometry(&robot);
        let settings = TraceSettings::default();
        let turning = settings.turning();
        let fixed_axis = g.tool_rotation * Vector3::z();
        let (path, tilted) = noisy_spar(0.0, 3.0, 1);
        let at_tilt = |p: &Point3<f64>| settings.tool_normal(tilted.normal_at(p), &fixed_axis);
        let first = along_edge(&g, &robot.home(), &path, &at_tilt, &turning, 0.02).unwrap();
        let at = 2.0;
        let (q_at, v_at, interval_s) = state_at(&first.start, &first.points, at);
        let (held, here) = tool_axis_at(&g, &q_at).unwrap();
        let start = StartState {
            positions: &q_at,
            velocities: &v_at,
            interval_s,
        };
        let (_, square) = noisy_spar(0.0, 0.0, 1);
        let ahead = crate::path::ahead_of(&path, &here).unwrap().0;
        let at_square = |p: &Point3<f64>| settings.tool_normal(square.normal_at(p), &fixed_axis);
        assert!(continue_along_edge(&g, start, &ahead, &at_square, &EXACT, 0.02).is_err());
        let next = continue_along_edge(&g, start, &ahead, &at_square, &turning, 0.02).unwrap();
        let joined =
            edgetrace_robot::trajectory::spliced(&first.points, at, q_at.clone(), &next.points);
        let (v, a) =
            edgetrace_robot::trajectory::sampled_limit_ratios(&robot, &first.start, &joined);
        assert!(v <= 1.0 && a <= 1.0, "velocity {v:.3}, acceleration {a:.3}");
        let (first_axis, _) = tool_axis_at(&g, &next.points[0].1).unwrap();
        assert!(first_axis.angle(&held).to_degrees() < 0.05);
        // By the end it has turned to the square face.
        let (last_axis, _) = tool_axis_at(&g, &next.points.last().unwrap().1).unwrap();
        assert!(last_axis.angle(&Vector3::x()).to_degrees() < 0.5);
    }

    #[test]
    fn a_continuation_spliced_mid_stretch_keeps_the_speed_and_the_limits() {
        // At 20 mm/s the joints never bind; at 100 mm/s they do along the bump.
        for (speed, at) in [(0.02, 2.0), (0.1, 0.6), (0.1, 0.9)] {
            continuation_spliced_at(speed, at);
        }
    }

    fn continuation_spliced_at(speed: f64, at: f64) {
        let robot = RobotModel::mover6();
        let g = geometry(&robot);
        let edge: Vec<Point3<f64>> = (0..=60)
            .map(|i| {
                let y = 0.15 - i as f64 * 0.005;
                Point3::new(0.50, y, 0.21 + 0.02 * (-(y / 0.04).powi(2)).exp())
            })
            .collect();
        let first = along_edge(&g, &robot.home(), &edge[..=24], &|_| None, &EXACT, speed).unwrap();
        // Splice `at` in, continuing along the whole edge from the point the tool is at then.
        let (q_at, v_at, interval_s) = state_at(&first.start, &first.points, at);
        let here = g.edge_point_at(&q_at).unwrap();
        let (ahead, off) = crate::path::ahead_of(&edge, &here).unwrap();
        assert!(off < 1e-3, "{off}");
        let start = StartState {
            positions: &q_at,
            velocities: &v_at,
            interval_s,
        };
        let next = continue_along_edge(&g, start, &ahead, &|_| None, &EXACT, speed)
            .unwrap_or_else(|e| panic!("at {speed} m/s, spliced {at} s in: {e}"));
        let joined =
            edgetrace_robot::trajectory::spliced(&first.points, at, q_at.clone(), &next.points);
        let (v, a) =
            edgetrace_robot::trajectory::sampled_limit_ratios(&robot, &first.start, &joined);
        assert!(
            v <= 1.0 && a <= 1.0,
            "velocity {v:.3}, acceleration {a:.3} of the limits"
        );
        // No slow-down across the join: from the end of the first ramp until the final one, the
        // set speed where no joint binds (at 20 mm/s, all along), never faster, and no step in
        // speed at the join.
        let speeds = tool_speeds(&g, &joined);
        let ramp_samples = (speed / tool_acceleration(speed) / SAMPLE_S).ceil() as usize + 1;
        let steady = &speeds[ramp_samples..speeds.len() - ramp_samples];
        let binds = speed > 0.05;
        for s in steady {
            assert!(
                *s < 1.05 * speed && (binds || *s > 0.95 * speed),
                "tool at {:.2} mm/s",
                s * 1e3
            );
        }
        let join = joined.partition_point(|(t, _)| *t <= at);
        let (before, after) = (speeds[join - 2], speeds[join]);
        assert!(
            (after - before).abs() < 0.05 * before,
            "{:.2} mm/s before the join, {:.2} after",
            before * 1e3,
            after * 1e3
        );
        let end = g.edge_point_at(&joined.last().unwrap().1).unwrap();
        assert!((end - edge.last().unwrap()).norm() < 1e-4);
    }

    /// The curved MDF sheet of `mdf-curved` (crates/sim/src/catalog.rs) in the Mover6's base
    /// frame, as the edge map holds it: its outer top edge, an arc of radius 0.5 m about
    /// (1.0, 0, 0.25) m convex towards the arm, from y = `from_y` to `to_y` (the sheet spans
    /// ±0.3 m), about 5 mm apart, with its outward normals (35° off the fixed tool axis, +x, at
    /// y = -0.287 m).
    fn mdf_sheet(from_y: f64, to_y: f64) -> (Vec<Point3<f64>>, EdgeMap) {
        let (centre, radius) = (Point3::new(1.0, 0.0, 0.25), 0.5_f64);
        let phi = |y: f64| std::f64::consts::PI - (y / radius).asin();
        let (from, to) = (phi(from_y), phi(to_y));
        let n = ((to - from) * radius / 0.005).round() as usize;
        let normals: Vec<Vector3<f64>> = (0..=n)
            .map(|i| {
                let phi = from + (to - from) * i as f64 / n as f64;
                Vector3::new(phi.cos(), phi.sin(), 0.0)
            })
            .collect();
        let points: Vec<Point3<f64>> = normals.iter().map(|n| centre + n * radius).collect();
        let map = EdgeMap::new(&points, &SurfaceNormals::new(&points, &normals), 0.005);
        (map.points().to_vec(), map)
    }

    /// The Mover6 at the observation pose the demo looks from.
    fn looking(g: &ToolGeometry) -> Vec<f64> {
        let look =
            TraceSettings::default().observation_tool_pose.isometry() * g.t_flange_tool.inverse();
        edgetrace_robot::ik::solve(g.robot, &look, &g.robot.home(), &Default::default()).unwrap()
    }

    /// The whole sheet traced as the kinematics service plans it (its `tracer` and `splice`,
    /// 200 mm stretches, 30 mm view margin): the first stretch from rest at the observation
    /// pose; each continuation planned from an observation made `latency_s` after the running
    /// stretch has 2.5 s left, which sees `view_m` of edge beyond the point the tool is at then,
    /// and spliced 0.5 s later (none if that leaves under 0.8 s of the running stretch, or if
    /// planning fails: the stretch ends at rest and the next is planned from there). The
    /// largest turn of the tool from the fixed axis, degrees, or why the trace stopped short.
    fn trace_mdf_sheet(to_y: f64, view_m: f64, latency_s: f64) -> Result<f64, String> {
        let robot = RobotModel::mover6();
        let g = geometry(&robot);
        let settings = TraceSettings::default();
        let (segment, margin, speed) = (0.2, settings.view_margin_m, settings.tool_speed_m_s);
        let turning = settings.turning();
        let fixed_axis = g.tool_rotation * Vector3::z();
        let (edge, map) = mdf_sheet(0.3, to_y);
        let normal_at = |p: &Point3<f64>| settings.tool_normal(map.normal_at(p), &fixed_axis);
        let total = crate::path::length(&edge);
        let arc = crate::path::arc_lengths(&edge);
        let along = |q: &[f64]| {
            let (i, f, _) = crate::path::project(&edge, &g.edge_point_at(q).unwrap()).unwrap();
            arc[i] + f * (arc[i + 1] - arc[i])
        };
        // The stretch planned from `here` with the edge seen up to `seen_to` along it, and
        // whether it runs to the sheet's end.
        let stretch_from = |here: &Point3<f64>, seen_to: f64| {
            let seen_to = seen_to.min(total);
            let ends_at_border = seen_to < total - 1e-9;
            let seen = crate::path::truncate(&edge, seen_to);
            let ahead = join_path(&crate::path::ahead_of(&seen, here).unwrap().0, here, 0.03);
            let remaining = crate::path::length(&ahead);
            let usable = if ends_at_border {
                remaining - margin
            } else {
                remaining
            };
            let stretch =
                crate::path::resample(&crate::path::truncate(&ahead, usable.min(segment)), 0.005);
            (stretch, !ends_at_border && usable <= segment, usable)
        };
        let mut q = looking(&g);
        let mut here = edge[0];
        let mut largest_turn: f64 = 0.0;
        // The observation pose looks at the sheet 155 mm along it.
        let mut seen_to = 0.155 + view_m;
        for _ in 0..20 {
            let (stretch, mut last, _) = stretch_from(&here, seen_to);
            let mut running = along_edge_or_fixed(&g, &q, &stretch, &normal_at, &turning, speed)
                .map_err(|e| format!("from rest: {e}"))?;
            loop {
                largest_turn = largest_turn.max(tool_axis_angles(&g, &running.points, &|_| None).0);
                let end_q = &running.points.last().unwrap().1;
                if let Some(e) = &running.cut_short {
                    return Err(format!("stopped after {:.0} mm: {e}", along(end_q) * 1e3));
                }
                if last {
                    assert!(along(end_q) > total - 1e-3, "ends at the sheet's end");
                    return Ok(largest_turn);
                }
                let end = running.points.last().unwrap().0;
                let observed = (end - 2.5).max(0.0) + latency_s;
                let at = observed + 0.5;
                if at > end - 0.8 {
                    break;
                }
                let (q_at, v_at, interval_s) = state_at(&running.start, &running.points, at);
                let (q_seen, _, _) = state_at(&running.start, &running.points, observed);
                seen_to = seen_to.max(along(&q_seen) + view_m);
                let (stretch, next_last, usable) =
                    stretch_from(&g.edge_point_at(&q_at).unwrap(), seen_to);
                if usable < 0.03 {
                    break;
                }
                let start = StartState {
                    positions: &q_at,
                    velocities: &v_at,
                    interval_s,
                };
                let speed = running.cruise_m_s;
                let Ok(next) =
                    continue_along_edge_or_fixed(&g, start, &stretch, &normal_at, &turning, speed)
                else {
                    break;
                };
                let points = edgetrace_robot::trajectory::spliced(
                    &running.points,
                    at,
                    q_at.clone(),
                    &next.points,
                );
                running = EdgeTrajectory {
                    points,
                    start: running.start.clone(),
                    ..next
                };
                last = next_last;
            }
            // Ended at rest: observe from there and plan on.
            q = running.points.last().unwrap().1.clone();
            here = g.edge_point_at(&q).unwrap();
            seen_to = seen_to.max(along(&q) + view_m);
        }
        Err("too many stretches".into())
    }

    #[test]
    fn the_curved_mdf_sheet_is_traced_to_its_far_end_however_the_stretches_fall() {
        // Issue 10: one full eval's mdf-curved row failed "stopped after 620 mm: no joint
        // solution for edge point (0.591, -0.287, 0.250) m: joint 2 at 62.32 deg is outside its
        // limits [-50.00, 60.00] deg" where other runs traced the sheet. Which observation each
        // continuation is planned from (the detector's latency, how far the camera sees ahead,
        // where the detected edge ends) decides how far the tool axis has turned towards the
        // normals when the sheet's far end comes into view; followed blindly, it is then too
        // late to turn back, and joint 2 leaves its limit 4 to 19 mm before the end. Planned
        // blindly, 10 of these 32 traces stopped so; with the sheet seen to y = -0.29 m, 0.2 m
        // ahead and 0.5 s late, the last continuation (from 180 mm before the end, the tool 1°
        // off the fixed axis) turned on towards the 10° cap and stopped after 622 mm at
        // (0.590, -0.287, 0.250) m, joint 2 at 61.69°.
        let max_tilt = TraceSettings::default().max_tilt_deg;
        for to_y in [-0.29, -0.3] {
            for view_m in [0.10, 0.13, 0.16, 0.20] {
                for latency_s in [0.1, 0.5, 0.9, 1.3] {
                    match trace_mdf_sheet(to_y, view_m, latency_s) {
                        Ok(turn) => assert!(turn <= max_tilt + 1e-3, "turned {turn:.2}°"),
                        Err(e) => panic!(
                            "sheet to y = {to_y} m, {view_m} m seen ahead, observed {latency_s} s \
                             late: {e}"
                        ),
                    }
                }
            }
        }
    }

    #[test]
    fn near_a_joint_limit_the_tool_tilts_off_the_normal_in_time_to_keep_clear_of_it() {
        // From rest 120 mm before the far end of the MDF sheet, the normals capped to 10°.
        // Followed as they are (averaged, turning at 30°/m), joint 2 leaves its limit before
        // the end. Kept clear of it, the tool starts turned towards the normals and turns off
        // them, past the fixed axis, in time to keep joint 2 2° inside its limit to the end
        // (the fixed axis leaves it 0.5° there).
        let robot = RobotModel::mover6();
        let g = geometry(&robot);
        let settings = TraceSettings::default();
        let turning = settings.turning();
        let fixed_axis = g.tool_rotation * Vector3::z();
        let (edge, map) = mdf_sheet(-0.2, -0.3);
        let normal_at = |p: &Point3<f64>| settings.tool_normal(map.normal_at(p), &fixed_axis);
        let q = looking(&g);
        let wanted = |p: &Point3<f64>| normal_at(p).map_or(fixed_axis, |n| -n);
        let blind = AxisProfile::new(&edge, &wanted, None, &turning).unwrap();
        let start = g.solve_along(&edge[0], Some(&-blind.at(0.0)), &q).unwrap();
        let (_, cut) = reachable_prefix(&g, &start, &edge, &blind);
        assert!(
            matches!(&cut, Some(PlanError::NoSolution { reason, .. }) if reason.contains("joint 2")),
            "{cut:?}"
        );
        let plan = along_edge(&g, &q, &edge, &normal_at, &turning, 0.02).unwrap();
        assert!(plan.cut_short.is_none(), "{:?}", plan.cut_short);
        assert!(
            (plan.cruise_m_s - 0.02).abs() < 1e-9,
            "{} m/s",
            plan.cruise_m_s
        );
        let upper = robot.joints[1].upper;
        let mut previous: Option<(Vector3<f64>, Point3<f64>)> = None;
        let mut tilts = Vec::new();
        for (_, q) in &plan.points {
            assert!(
                upper - q[1] >= LIMIT_MARGIN_RAD - 2e-3,
                "joint 2 {:.2}° inside its limit",
                (upper - q[1]).to_degrees()
            );
            let (axis, p) = tool_axis_at(&g, q).unwrap();
            if let Some((a, b)) = previous {
                let s = (p - b).norm();
                assert!(axis.angle(&a) <= turning.max_turn_rad_per_m * s * 1.05 + 1e-5);
            }
            previous = Some((axis, p));
            tilts.push(axis.y.atan2(axis.x).to_degrees());
        }
        let (first, last) = (tilts[0], *tilts.last().unwrap());
        assert!(first > 1.0, "starts towards the normals: {first:.2}°");
        assert!(last < -0.5, "ends turned off them: {last:.2}°");
        let fixed = along_edge(&g, &q, &edge, &|_| None, &turning, 0.02).unwrap();
        let q_end = &fixed.points.last().unwrap().1;
        assert!((upper - q_end[1]).to_degrees() < 1.0);
    }

    #[test]
    fn a_continuation_that_cannot_turn_in_time_ends_and_the_next_starts_from_rest() {
        // The running stretch holds the tool 10° towards the normals (as after a stretch
        // planned from rest there) about 95 mm before the far end of the MDF sheet; at 30°/m
        // it turns back 3° by the end, where 3° leaves joint 2 outside its limit. Cut short
        // there, the trace would stop short of the end (a fixed cell fails the job): the
        // continuation fails instead, so the running stretch ends at rest, and the stretch
        // planned from there reaches the end.
        let robot = RobotModel::mover6();
        let g = geometry(&robot);
        let settings = TraceSettings::default();
        let turning = settings.turning();
        let fixed_axis = g.tool_rotation * Vector3::z();
        let (edge, map) = mdf_sheet(-0.2, -0.3);
        let normal_at = |p: &Point3<f64>| settings.tool_normal(map.normal_at(p), &fixed_axis);
        let first = along_edge(&g, &looking(&g), &edge[..=10], &normal_at, &EXACT, 0.02).unwrap();
        let at = 1.5;
        let (q_at, v_at, interval_s) = state_at(&first.start, &first.points, at);
        let (held, here) = tool_axis_at(&g, &q_at).unwrap();
        assert!((held.angle(&fixed_axis).to_degrees() - 10.0).abs() < 0.1);
        let start = StartState {
            positions: &q_at,
            velocities: &v_at,
            interval_s,
        };
        let ahead = crate::path::ahead_of(&edge, &here).unwrap().0;
        let blind = continue_along_edge(&g, start, &ahead, &normal_at, &turning, 0.02).unwrap();
        assert!(
            matches!(&blind.cut_short, Some(PlanError::NoSolution { reason, .. })
                if reason.contains("joint 2")),
            "{:?}",
            blind.cut_short
        );
        let next = continue_along_edge_or_fixed(&g, start, &ahead, &normal_at, &turning, 0.02);
        assert!(
            matches!(&next, Err(PlanError::NoSolution { reason, .. })
                if reason.contains("joint 2") && reason.contains("starts from rest")),
            "{next:?}"
        );
        let rest_at = first.points.last().unwrap().1.clone();
        let from = g.edge_point_at(&rest_at).unwrap();
        let ahead = crate::path::ahead_of(&edge, &from).unwrap().0;
        let plan = along_edge_or_fixed(&g, &rest_at, &ahead, &normal_at, &turning, 0.02).unwrap();
        assert!(plan.cut_short.is_none(), "{:?}", plan.cut_short);
        let end = g.edge_point_at(&plan.points.last().unwrap().1).unwrap();
        assert!((end - edge.last().unwrap()).norm() < 1e-4);
    }

    #[test]
    fn a_joined_path_starts_at_the_tool_and_meets_the_new_edge_after_the_blend() {
        let path: Vec<Point3<f64>> = (0..=20)
            .map(|i| Point3::new(0.5, -0.005 * i as f64, 0.2))
            .collect();
        let tool = Point3::new(0.501, 0.0, 0.2005);
        let joined = join_path(&path, &tool, 0.03);
        assert_eq!(joined[0], tool);
        assert!((joined[3] - path[3]).norm() < 0.6e-3 && (joined[3] - path[3]).norm() > 0.4e-3);
        assert_eq!(&joined[6..], &path[6..]);
    }

    #[test]
    fn an_unreachable_point_cuts_the_trajectory_where_the_arm_can_still_stop() {
        let robot = RobotModel::mover6();
        let g = geometry(&robot);
        let mut path: Vec<Point3<f64>> = (0..=20)
            .map(|i| Point3::new(0.50, 0.05 - i as f64 * 0.005, 0.22))
            .collect();
        path.push(Point3::new(1.5, -0.06, 0.22));
        assert!(matches!(
            along_edge(&g, &robot.home(), &path[20..], &|_| None, &EXACT, 0.02),
            Ok(EdgeTrajectory {
                cut_short: Some(PlanError::OutOfReach { .. }),
                ..
            })
        ));
        assert!(matches!(
            along_edge(&g, &robot.home(), &path[21..], &|_| None, &EXACT, 0.02),
            Err(PlanError::OutOfReach { .. })
        ));
        let plan = along_edge(&g, &robot.home(), &path, &|_| None, &EXACT, 0.02).unwrap();
        assert!(matches!(plan.cut_short, Some(PlanError::OutOfReach { .. })));
        let end = g.edge_point_at(&plan.points.last().unwrap().1).unwrap();
        assert!((end - path[20]).norm() < 1e-4);
        assert!(check(&robot, rest(&plan.start), &plan.points, 1.0).is_ok());
    }
}
