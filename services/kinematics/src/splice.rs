//! Splicing: while the tool moves along the edge, a fresh observation is fused into the edge
//! map and the next stretch is planned from where the tool will be a moment later and sent as a
//! continuation of the running trajectory (`continues_trajectory_id`, `splice_at_s`), so the
//! tool does not stop between stretches.

use crate::context::TraceContext;
use crate::error::{Stuck, TraceError};
use crate::link::CellLink;
use crate::observe::{self, HaltSwitch};
use edgetrace_bus::clock;
use edgetrace_planning::edge_map::EdgeMap;
use edgetrace_planning::plan::PlanError;
use edgetrace_planning::region::Region;
use edgetrace_planning::{edge_trajectory, path};
use edgetrace_proto::v1::{JointTrajectory, TraceMode};
use edgetrace_robot::trajectory::{self, StartState, Timed};
use nalgebra::{Point3, Vector3};
use std::time::Instant;

/// A motion along the edge is extended when less than this is left of it, seconds.
pub const EXTEND_BEFORE_END_S: f64 = 2.5;
/// How far ahead of the arm's clock a continuation is spliced, seconds: time for the
/// observation, the plan and the command to arrive ([`lead_s`]): at most this...
const MAX_SPLICE_LEAD_S: f64 = 0.5;
/// ...but no more than the time the tool takes for this distance, metres: what the camera sees
/// ahead of the tool (about 0.1 m) must hold the lead, the running trajectory's stop ramp and
/// [`SPLICE_MARGIN_S`] at the tool's speed (at 0.1 m/s, 0.5 s of lead left no room)...
const SPLICE_LEAD_M: f64 = 0.03;
/// ...and never less than this, seconds, nor than [`PLAN_TIME_FACTOR`] times the slowest recent
/// plan: the splice must reach the arm before the point it is spliced at, and a loaded host
/// plans slower (a continuation took 55–80 ms on an idle 2-core host).
const MIN_SPLICE_LEAD_S: f64 = 0.15;
/// How many times the slowest recent plan the splice lead holds (see [`MIN_SPLICE_LEAD_S`]).
const PLAN_TIME_FACTOR: f64 = 2.5;
/// The slowest recent plan fades by this factor with each continuation planned.
const PLAN_TIME_DECAY: f64 = 0.8;
/// Until a continuation has been planned, a plan is taken to last this long, seconds (a lead
/// of 0.3 s).
pub const FIRST_PLAN_S: f64 = 0.12;
/// A splice must come this long before the running trajectory's stop ramp begins, seconds.
const SPLICE_MARGIN_S: f64 = 0.1;
/// A continuation shorter than this is not worth splicing, metres.
const MIN_CONTINUATION_M: f64 = 0.03;
/// Over this length the continuation's path moves from the tool onto the newly seen edge, metres.
const JOIN_BLEND_M: f64 = 0.03;
/// Smoothing of the pixel staircase: neighbours averaged each side.
pub const SMOOTHING_HALF_WINDOW: usize = 4;

/// A trajectory the arm runs, as the commander knows it.
#[derive(Clone)]
pub struct InMotion {
    pub id: u64,
    /// Joints at time 0 of its clock, and its points on that clock.
    pub start: Vec<f64>,
    pub points: Timed,
}

impl InMotion {
    /// When it ends on its own clock, seconds.
    pub fn end_s(&self) -> f64 {
        self.points.last().map_or(0.0, |p| p.0)
    }
}

/// What a motion along the edge needs beyond its trajectory, to record the trace and to extend
/// the motion while it runs.
#[derive(Clone)]
pub struct Along {
    pub mode: TraceMode,
    /// The highest tool speed of the latest plan along the edge, m/s.
    pub cruise_m_s: f64,
    /// The slowest recent continuation's planning time, fading ([`PLAN_TIME_DECAY`]), seconds.
    pub plan_s: f64,
    /// Why the latest plan stops before the edge does (reach), if it does: it is not extended.
    pub cut_short: Option<PlanError>,
    /// The edge seen so far from this base pose; each observation while moving is fused in.
    pub map: EdgeMap,
    /// The region the trace is limited to, base frame, if it is.
    pub region: Option<Region>,
}

/// A continuation spliced onto the running trajectory.
pub struct Extension {
    pub running: InMotion,
    pub along: Along,
    /// The edge seen ahead of the splice point, metres.
    pub seen_ahead_m: f64,
}

/// How far ahead of the arm's clock a continuation at `speed` (m/s) is spliced, seconds, when
/// planning one has lately taken up to `plan_s`.
pub fn lead_s(speed: f64, plan_s: f64) -> f64 {
    let floor = MIN_SPLICE_LEAD_S
        .max(PLAN_TIME_FACTOR * plan_s)
        .min(MAX_SPLICE_LEAD_S);
    (SPLICE_LEAD_M / speed).clamp(floor, MAX_SPLICE_LEAD_S)
}

/// Observes ahead while the tool moves and splices the next stretch onto `running`
/// [`lead_s`] ahead of the arm; `None` when there is nothing to continue with (the edge ends,
/// the view is lost, the continuation would break a limit), so the running stretch ends.
pub async fn extend(
    cx: &TraceContext,
    link: &CellLink,
    running: InMotion,
    along: Along,
    halt: HaltSwitch,
) -> Result<Option<Extension>, TraceError> {
    let settings = &cx.settings;
    let geometry = cx.geometry();
    let started = Instant::now();
    let observation = observe::observe(link, along.mode, clock::now_ns(), &halt).await?;
    let seen = observe::points(&observation);
    let normals = observe::normals(&observation, &seen);
    let mut map = along.map.clone();
    map.fuse(&path::smooth(&seen, SMOOTHING_HALF_WINDOW), &normals);
    let (seen, ends_here) = match &along.region {
        Some(r) => {
            let clipped = r.clip(map.points(), false);
            (clipped.points, clipped.ends_here)
        }
        None => (map.points().to_vec(), false),
    };
    let ends_at_border = observation.ends_at_border && !ends_here;
    let t_now = link
        .arm
        .latest()
        .filter(|s| s.trajectory_id == running.id)
        .map(|s| s.trajectory_time_s);
    let (Some(t_now), true) = (t_now, seen.len() >= 2) else {
        return Ok(None);
    };
    let at = t_now + lead_s(along.cruise_m_s, along.plan_s);
    let stop_ramp_s = along.cruise_m_s / edge_trajectory::tool_acceleration(along.cruise_m_s);
    let Some((end_s, end_q)) = running.points.last() else {
        return Ok(None);
    };
    if at > end_s - stop_ramp_s - SPLICE_MARGIN_S {
        return Ok(None);
    }
    let (q_at, v_at, interval_s) = trajectory::state_at(&running.start, &running.points, at);
    let here = geometry
        .edge_point_at(&q_at)
        .ok_or(TraceError::Stuck(Stuck::NoSpliceKinematics { at_s: at }))?;
    let Some((ahead, off)) = path::ahead_of(&seen, &here) else {
        return Ok(None);
    };
    if off > settings.max_relocation_m {
        tracing::warn!(
            off_mm = off * 1e3,
            "the edge seen ahead is far from the tool"
        );
        return Ok(None);
    }
    let ahead = edge_trajectory::join_path(&ahead, &here, JOIN_BLEND_M);
    let remaining = path::length(&ahead);
    let usable = if ends_at_border {
        remaining - settings.view_margin_m
    } else {
        remaining
    };
    // Nothing worth splicing unless the edge seen now goes on beyond where the running motion
    // stops (a stretch planned to where the edge seemed to end in view continues when depth
    // noise had cut the detected edge short).
    let beyond = geometry
        .edge_point_at(end_q)
        .and_then(|end| path::ahead_of(&ahead, &end))
        .map_or(remaining, |(rest, _)| path::length(&rest));
    if usable < MIN_CONTINUATION_M || usable - (remaining - beyond) < MIN_CONTINUATION_M {
        return Ok(None);
    }
    let stretch = path::resample(
        &path::truncate(&ahead, usable.min(settings.segment_length_m)),
        settings.waypoint_spacing_m,
    );
    let start = StartState {
        positions: &q_at,
        velocities: &v_at,
        interval_s,
    };
    let fixed_axis = geometry.tool_rotation * Vector3::z();
    let normal_at = |p: &Point3<f64>| settings.tool_normal(map.normal_at(p), &fixed_axis);
    // Planning is CPU-bound for a while: the worker hands its other tasks (the keep-alives, the
    // arm state) to another thread meanwhile.
    let planning = Instant::now();
    let planned = tokio::task::block_in_place(|| {
        edge_trajectory::continue_along_edge_or_fixed(
            &geometry,
            start,
            &stretch,
            &normal_at,
            &settings.turning(),
            settings.tool_speed_m_s,
        )
    });
    let plan_s = planning
        .elapsed()
        .as_secs_f64()
        .max(PLAN_TIME_DECAY * along.plan_s);
    let plan = match planned {
        Ok(plan) => plan,
        Err(e) => {
            tracing::info!("the stretch ends without a continuation: {e}");
            return Ok(None);
        }
    };
    let arm = &link.arm;
    let id = arm.next_id();
    arm.send_trajectory(
        JointTrajectory {
            trajectory_id: id,
            points: edgetrace_proto::trajectory_points(&plan.points),
            continues_trajectory_id: running.id,
            splice_at_s: at,
        },
        observe::captured_ns(&observation),
    )
    .await?;
    let points = trajectory::spliced(&running.points, at, q_at, &plan.points);
    tracing::debug!(
        id,
        at,
        length_m = plan.length_m,
        took_ms = started.elapsed().as_secs_f64() * 1e3,
        "continuation spliced"
    );
    Ok(Some(Extension {
        running: InMotion {
            id,
            start: running.start,
            points,
        },
        along: Along {
            cruise_m_s: plan.cruise_m_s,
            plan_s,
            cut_short: plan.cut_short,
            map,
            ..along
        },
        seen_ahead_m: remaining,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_splice_lead_is_the_distance_seen_ahead_within_its_bounds() {
        // Slow: the longest lead, 0.5 s.
        assert_eq!(lead_s(0.01, 0.05), MAX_SPLICE_LEAD_S);
        // 30 mm at 0.075 m/s: 0.4 s.
        assert!((lead_s(0.075, 0.05) - 0.4).abs() < 1e-12);
        // Fast: the least lead while planning is quick...
        assert_eq!(lead_s(0.5, 0.05), MIN_SPLICE_LEAD_S);
        // ...2.5 times the slowest recent plan when it is not (a loaded host), and 0.3 s before
        // any continuation has been timed.
        assert!((lead_s(0.5, 0.1) - 0.25).abs() < 1e-12);
        assert!((lead_s(0.5, FIRST_PLAN_S) - 0.3).abs() < 1e-12);
        assert_eq!(lead_s(0.5, 1.0), MAX_SPLICE_LEAD_S);
    }

    #[test]
    fn a_motion_ends_at_its_last_point() {
        let motion = InMotion {
            id: 7,
            start: vec![0.0; 6],
            points: vec![(0.5, vec![0.1; 6]), (1.25, vec![0.2; 6])],
        };
        assert_eq!(motion.end_s(), 1.25);
        let empty = InMotion {
            points: Vec::new(),
            ..motion
        };
        assert_eq!(empty.end_s(), 0.0);
    }
}
