//! What a running trace accumulates ([`Progress`]: the traced edge, timings, counts) and how it
//! is reported: `trace/progress` at least every [`PROGRESS_PERIOD`] while the tool moves along
//! the edge, and the job's [`TraceResult`] at its end.

use crate::context::TraceContext;
use crate::error::TraceError;
use crate::link::CellLink;
use crate::uncertainty::{self, Seen};
use edgetrace_planning::speed_bound::{self, TracedStretch};
use edgetrace_planning::tool_axis::AxisAngles;
use edgetrace_planning::{edge_trajectory, path};
use edgetrace_proto::v1::{
    ArmState, LimitShare, LimitStretch, SpeedBound, TracePhase, TraceProgress, TraceResult,
};
use edgetrace_proto::{pose_from_isometry, vec3_from_point};
use edgetrace_robot::path_timing::{PathLimits, TimingError};
use nalgebra::{Isometry3, Point3};
use std::time::{Duration, Instant};

/// While the tool moves along the edge, progress is published at least this often.
pub const PROGRESS_PERIOD: Duration = Duration::from_millis(500);
/// Traced points closer than this to the previous one are not recorded, metres.
const MIN_RECORD_SPACING_M: f64 = 0.0005;
/// Between two arm states along the edge the tool counts as moving when it went at least this
/// fast, m/s.
const MOVING_M_S: f64 = 0.001;

/// Everything a running trace accumulates.
pub struct Progress {
    pub job: String,
    pub started: Instant,
    /// When progress was last published.
    pub last_report: Instant,
    /// The edge's length as far as it is known: traced so far and seen ahead, metres.
    pub known_length_m: f64,
    pub first_motion: Option<Instant>,
    /// When the tool first moved along the edge: detection and planning are done by then.
    pub edge_motion: Option<Instant>,
    /// The traced edge, world frame (through the base pose estimated when each was recorded).
    pub traced_world: Vec<Point3<f64>>,
    pub observations: u32,
    /// The best estimate of T_world_base: the fixed placement, or odometry with the corrections
    /// from re-acquiring the edge after each base move.
    pub t_world_base: Isometry3<f64>,
    /// Time the tool spent moving along the edge, and when it last stopped doing so (None after
    /// a base move, whose time does not count).
    pub edge_time: Duration,
    pub last_edge_end: Option<Instant>,
    /// Arm refusals for a limit when the trace started.
    pub violations_before: u64,
    pub base_moves: u32,
    /// The tool axis's angles at the arm states seen while moving along the edge.
    pub tool_axis: AxisAngles,
    /// The traced edge (base frame) with the joints at each point, a stretch per base pose: what
    /// the trace's speed bound is computed from.
    pub traced_joints: Vec<TracedStretch>,
    /// Time along the edge the tool moved, and the last arm state along it (when, and the edge
    /// point, base frame).
    pub moving_along: Duration,
    last_along: Option<(Instant, Point3<f64>)>,
    /// The edge maps the trace is done with: how far apart their views were.
    pub seen: Seen,
}

impl Progress {
    /// A trace of `job` starting now, with the arm as it is (`arm`) and the base at `t_world_base`.
    pub fn start(job: &str, arm: Option<&ArmState>, t_world_base: Isometry3<f64>) -> Self {
        Self {
            job: job.to_string(),
            started: Instant::now(),
            last_report: Instant::now(),
            known_length_m: 0.0,
            first_motion: None,
            edge_motion: None,
            traced_world: Vec::new(),
            observations: 0,
            t_world_base,
            edge_time: Duration::ZERO,
            last_edge_end: None,
            violations_before: arm.map_or(0, limit_refusals),
            base_moves: 0,
            tool_axis: AxisAngles::default(),
            traced_joints: vec![Vec::new()],
            moving_along: Duration::ZERO,
            last_along: None,
            seen: Seen::default(),
        }
    }

    /// Length traced so far, metres.
    pub fn traced_m(&self) -> f64 {
        path::length(&self.traced_world)
    }

    /// Records the arm along the edge: the tool pointing at `p` (base frame) with `joints`, at
    /// `at`. The point is kept (in world frame, and with the joints for the speed bound) unless
    /// it is too near the last one kept; the time since the last state counts as moving when
    /// the tool went at least [`MOVING_M_S`].
    pub fn record(&mut self, p: Point3<f64>, joints: &[f64], at: Instant) {
        if let Some((then, q)) = self.last_along {
            let dt = at.saturating_duration_since(then);
            if dt > Duration::ZERO && (p - q).norm() / dt.as_secs_f64() >= MOVING_M_S {
                self.moving_along += dt;
            }
        }
        self.last_along = Some((at, p));
        let world = self.t_world_base * p;
        let far_enough = self
            .traced_world
            .last()
            .is_none_or(|last| (world - last).norm() >= MIN_RECORD_SPACING_M);
        if far_enough {
            self.traced_world.push(world);
            if let Some(stretch) = self.traced_joints.last_mut() {
                stretch.push((p, joints.to_vec()));
            }
        }
    }

    /// The base moved: what is traced next is a stretch of its own for the speed bound, and
    /// the time of the move is not time along the edge.
    pub fn base_moved(&mut self) {
        self.traced_joints.push(Vec::new());
        self.last_along = None;
        self.last_edge_end = None;
    }

    /// The speed bound of what was traced, and its time at the speed asked (unset when too
    /// little was traced, or it cannot be timed).
    fn speed_bound(&self, cx: &TraceContext) -> Option<SpeedBound> {
        let warn = |e: &TimingError| tracing::warn!("no speed bound for the trace: {e}");
        let bound = speed_bound::speed_bound(&cx.robot, &self.traced_joints)
            .inspect_err(warn)
            .ok()??;
        let speed = cx.settings.tool_speed_m_s;
        let asked = PathLimits {
            max_speed: Some(speed),
            max_acceleration: Some(edge_trajectory::tool_acceleration(speed)),
            ..PathLimits::joints_only()
        };
        let asked_trace_s = speed_bound::trace_time(&cx.robot, &self.traced_joints, &asked)
            .inspect_err(warn)
            .ok()?;
        Some(SpeedBound {
            asked_trace_s,
            edge_s: self.edge_time.as_secs_f64(),
            trace_s: bound.trace_s,
            tool_speed_m_s: bound.tool_speed_m_s,
            limits: bound
                .limits
                .into_iter()
                .map(|(limit, time_s)| LimitShare { limit, time_s })
                .collect(),
            stretches: bound
                .stretches
                .into_iter()
                .map(|(limit, from_m, to_m)| LimitStretch {
                    limit,
                    from_m,
                    to_m,
                })
                .collect(),
        })
    }

    /// Whether progress is due again.
    pub fn report_due(&self) -> bool {
        self.last_report.elapsed() >= PROGRESS_PERIOD
    }

    /// The job's result: `outcome` with what was traced, its timing, and the refusals the arm
    /// counted during it (`arm`: its state at the end).
    pub fn result(
        &self,
        cx: &TraceContext,
        outcome: Result<(), TraceError>,
        arm: Option<&ArmState>,
    ) -> TraceResult {
        let rejected = arm.map_or(0, |s| s.rejected_commands);
        let violations = arm.map_or(0, |s| {
            limit_refusals(s).saturating_sub(self.violations_before)
        });
        let edge_time = self.edge_time.as_secs_f64();
        let since_start = |t: Option<Instant>| t.map_or(0.0, |t| (t - self.started).as_secs_f64());
        TraceResult {
            header: Some(cx.header.now()),
            job_id: self.job.clone(),
            success: outcome.is_ok(),
            reason: outcome.err().map(|e| e.to_string()).unwrap_or_default(),
            traced_world: self.traced_world.iter().map(vec3_from_point).collect(),
            t_world_base: Some(pose_from_isometry(&self.t_world_base)),
            time_to_first_motion_s: since_start(self.first_motion),
            time_to_edge_motion_s: since_start(self.edge_motion),
            total_time_s: self.started.elapsed().as_secs_f64(),
            observations: self.observations,
            rejected_commands: rejected,
            limit_violations: violations,
            tool_speed_m_s: if edge_time > 0.0 {
                self.traced_m() / edge_time
            } else {
                0.0
            },
            base_moves: self.base_moves,
            max_tool_tilt_deg: self.tool_axis.largest_turn_deg(),
            mean_tool_axis_off_normal_deg: self.tool_axis.mean_off_normal_deg(),
            speed_bound: self.speed_bound(cx),
            still_along_edge_s: (edge_time - self.moving_along.as_secs_f64()).max(0.0),
            uncertainty: (!self.traced_world.is_empty())
                .then(|| uncertainty::estimate(&self.seen, &cx.hand_eye)),
        }
    }
}

/// Commands the arm driver refused for a position, velocity or acceleration limit.
fn limit_refusals(state: &ArmState) -> u64 {
    state.rejected_position + state.rejected_velocity + state.rejected_acceleration
}

/// Publishes that the trace is finishing (`why`): all of what was traced.
pub async fn finishing(cx: &TraceContext, link: &CellLink, progress: &mut Progress, why: &str) {
    let traced = progress.traced_m();
    publish(cx, link, TracePhase::Finishing, progress, traced, why).await;
}

/// Publishes the trace's progress: what is traced of the `known_length` (metres) so far.
pub async fn publish(
    cx: &TraceContext,
    link: &CellLink,
    phase: TracePhase,
    progress: &mut Progress,
    known_length: f64,
    message: &str,
) {
    let traced = progress.traced_m();
    let fraction = if known_length > 0.0 {
        (traced / known_length).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let report = TraceProgress {
        header: Some(cx.header.now()),
        job_id: progress.job.clone(),
        phase: phase as i32,
        traced_length_m: traced,
        fraction: if phase == TracePhase::Finishing {
            1.0
        } else {
            fraction
        },
        observations: progress.observations,
        message: message.to_string(),
    };
    progress.last_report = Instant::now();
    if let Err(e) = link.outputs.progress(report).await {
        tracing::warn!("publishing progress: {e}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scripted::{self, Script};

    #[test]
    fn points_closer_than_the_spacing_are_not_recorded_and_the_length_adds_up() {
        let mut progress = Progress::start("job-1", None, Isometry3::identity());
        for i in 0..=100 {
            // 0.12 mm apart: only every fifth is 0.5 mm or more from the last recorded.
            progress.record(
                Point3::new(0.0, f64::from(i) * 1.2e-4, 0.0),
                &[0.0; 6],
                Instant::now(),
            );
        }
        assert_eq!(progress.traced_world.len(), 21);
        assert!((progress.traced_m() - 0.012).abs() < 1e-12);
    }

    #[test]
    fn moving_time_counts_only_the_tool_in_motion_and_a_base_move_starts_a_new_stretch() {
        let mut progress = Progress::start("job-1", None, Isometry3::identity());
        let t0 = Instant::now();
        let at = |ms: u64| t0 + Duration::from_millis(ms);
        // 1 mm every 10 ms for 100 ms, then still for a second, then on again for 50 ms.
        for i in 0..=10_u32 {
            progress.record(
                Point3::new(0.0, f64::from(i) * 1e-3, 0.0),
                &[0.0; 6],
                at(10 * u64::from(i)),
            );
        }
        progress.record(Point3::new(0.0, 0.01, 0.0), &[0.0; 6], at(1100));
        for i in 1..=5_u32 {
            progress.record(
                Point3::new(0.0, 0.01 + f64::from(i) * 1e-3, 0.0),
                &[0.0; 6],
                at(1100 + 10 * u64::from(i)),
            );
        }
        assert_eq!(progress.moving_along, Duration::from_millis(150));
        assert_eq!(progress.traced_joints.len(), 1);
        assert_eq!(progress.traced_joints[0].len(), 16);
        // After a base move, the next points are a stretch of their own, and the time of the
        // move is not counted as moving.
        progress.base_moved();
        progress.record(Point3::new(0.3, 0.0, 0.0), &[0.0; 6], at(5000));
        progress.record(Point3::new(0.3, 0.001, 0.0), &[0.0; 6], at(5010));
        assert_eq!(progress.traced_joints.len(), 2);
        assert_eq!(progress.traced_joints[1].len(), 2);
        assert_eq!(progress.moving_along, Duration::from_millis(160));
    }

    #[tokio::test]
    async fn progress_is_a_fraction_of_the_known_length_and_all_of_it_when_finishing() {
        let cell = scripted::cell(Script::default());
        let (cx, link) = (&cell.context, &cell.link);
        let mut progress = Progress::start("job-1", None, Isometry3::identity());
        let now = Instant::now();
        progress.record(Point3::origin(), &[0.0; 6], now);
        progress.record(Point3::new(0.0, 0.1, 0.0), &[0.0; 6], now);
        publish(cx, link, TracePhase::Tracing, &mut progress, 0.4, "tracing").await;
        publish(
            cx,
            link,
            TracePhase::Tracing,
            &mut progress,
            0.05,
            "seen less than traced",
        )
        .await;
        publish(
            cx,
            link,
            TracePhase::Tracing,
            &mut progress,
            0.0,
            "nothing known",
        )
        .await;
        publish(
            cx,
            link,
            TracePhase::Finishing,
            &mut progress,
            0.4,
            "edge ended",
        )
        .await;
        let fractions: Vec<f64> = cell
            .seen
            .lock()
            .progress
            .iter()
            .map(|p| p.fraction)
            .collect();
        assert_eq!(fractions, [0.25, 1.0, 0.0, 1.0]);
        assert!(
            cell.seen
                .lock()
                .progress
                .iter()
                .all(|p| p.job_id == "job-1")
        );
    }

    #[test]
    fn the_result_counts_only_the_limit_refusals_made_during_the_trace() {
        let cx = scripted::context();
        let before = ArmState {
            rejected_velocity: 2,
            rejected_commands: 3,
            ..Default::default()
        };
        let mut progress = Progress::start("job-1", Some(&before), Isometry3::identity());
        let now = Instant::now();
        progress.record(Point3::origin(), &[0.0; 6], now);
        progress.record(Point3::new(0.05, 0.0, 0.0), &[0.0; 6], now);
        progress.edge_time = Duration::from_secs(2);
        let after = ArmState {
            rejected_velocity: 3,
            rejected_acceleration: 1,
            rejected_commands: 5,
            ..Default::default()
        };
        let failed = progress.result(&cx, Err(TraceError::Cancelled), Some(&after));
        assert!(!failed.success);
        assert_eq!(failed.reason, TraceError::Cancelled.to_string());
        assert_eq!(failed.limit_violations, 2);
        assert_eq!(failed.rejected_commands, 5);
        assert!((failed.tool_speed_m_s - 0.025).abs() < 1e-12);
        assert_eq!(failed.traced_world.len(), 2);
        let done = progress.result(&cx, Ok(()), None);
        assert!(done.success && done.reason.is_empty());
    }
}
