//! The arm link of a trace: sending a trajectory and following it on `arm/state` to its end,
//! kept alive by the arm client's own task. Along the edge it records the edge point the tool
//! points at, reports progress and, before the running trajectory ends, has the next stretch
//! planned from a fresh observation and spliced on ([`crate::splice`]), so the tool keeps its
//! speed from one stretch to the next.

use crate::error::TraceError;
use crate::observe::HaltSwitch;
use crate::progress::{self, Progress};
use crate::splice::{self, Extension};
use crate::tracer::Tracer;
use edgetrace_arm_client::ArmError;
use edgetrace_bus::clock;
use edgetrace_planning::edge_map::EdgeMap;
use edgetrace_planning::edge_trajectory;
use edgetrace_planning::plan::{PlanError, ToolGeometry};
use edgetrace_planning::region::Region;
use edgetrace_proto::v1::{ArmStatus, JointTrajectory, TraceMode, TracePhase};
use edgetrace_robot::trajectory::Timed;
use nalgebra::Vector3;
use std::future::Future;
use std::pin::Pin;
use std::time::{Duration, Instant};

/// A motion that has not ended this long after its planned end is stopped, seconds.
const OVERRUN_GRACE_S: f64 = 5.0;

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
    /// The tool speed held along the edge, m/s.
    pub cruise_m_s: f64,
    /// Why the latest plan stops before the edge does (reach), if it does: it is not extended.
    pub cut_short: Option<PlanError>,
    /// The edge seen so far from this base pose; each observation while moving is fused in.
    pub map: EdgeMap,
    /// The region the trace is limited to, base frame, if it is.
    pub region: Option<Region>,
}

/// How a motion along the edge ended: the joints, why it stopped short, if it did, and the edge
/// map with the observations made on the way.
pub struct AlongEnd {
    pub joints: Vec<f64>,
    pub cut_short: Option<PlanError>,
    pub map: Option<EdgeMap>,
}

/// A continuation being planned, if one is.
type Planning<'a> =
    Pin<Box<dyn Future<Output = Result<Option<Extension>, TraceError>> + Send + 'a>>;

/// Sends a joint move from where the arm is and follows it to its end.
pub async fn execute(
    tracer: &Tracer,
    points: &Timed,
    halt: &HaltSwitch,
    progress: &mut Progress,
    geometry: &ToolGeometry<'_>,
) -> Result<Vec<f64>, TraceError> {
    let start = tracer.current_joints().await?;
    follow(
        tracer,
        start,
        points.clone(),
        None,
        halt,
        progress,
        geometry,
    )
    .await
    .map(|end| end.joints)
}

/// Sends a trajectory and follows it to its end. Along the edge (`along`), it records the edge
/// points the tool passes and, before the running trajectory ends, observes ahead and splices
/// the continuation onto it.
pub async fn follow(
    tracer: &Tracer,
    start: Vec<f64>,
    points: Timed,
    mut along: Option<Along>,
    halt: &HaltSwitch,
    progress: &mut Progress,
    geometry: &ToolGeometry<'_>,
) -> Result<AlongEnd, TraceError> {
    let arm = &tracer.link.arm;
    if let Some(h) = halt.borrow().clone() {
        return Err(h.error());
    }
    let id = arm.next_id();
    arm.send_trajectory(
        JointTrajectory {
            trajectory_id: id,
            points: edgetrace_proto::trajectory_points(&points),
            continues_trajectory_id: 0,
            splice_at_s: 0.0,
        },
        clock::now_ns(),
    )
    .await?;
    let alive = arm.keep_alive(&[id]);
    progress.first_motion.get_or_insert_with(Instant::now);
    let mut running = InMotion { id, start, points };
    // The trajectory a splice was sent for, until the driver shows it took the splice.
    let mut superseded: Option<(InMotion, Option<Along>)> = None;
    let mut tried = 0;
    let mut extension: Planning<'_> = Box::pin(std::future::pending());
    let mut extending = false;
    let overrun =
        |r: &InMotion| Instant::now() + Duration::from_secs_f64(r.end_s() + OVERRUN_GRACE_S);
    let mut deadline = overrun(&running);
    let mut states = arm.states();
    let mut halted = halt.clone();
    loop {
        tokio::select! {
            changed = states.changed() => {
                changed.map_err(|_| ArmError::Closed)?;
                let Some(state) = states.borrow_and_update().clone() else { continue };
                if state.trajectory_id == running.id {
                    if superseded.take().is_some() {
                        alive.set(&[running.id]);
                    }
                } else if superseded.as_ref().is_none_or(|(r, _)| r.id != state.trajectory_id) {
                    continue;
                }
                let status = ArmStatus::try_from(state.status).unwrap_or(ArmStatus::Unspecified);
                if let Some(a) = &along
                    && matches!(status, ArmStatus::Moving | ArmStatus::Idle)
                    && let Some((axis, p)) = edge_trajectory::tool_axis_at(geometry, &state.positions)
                {
                    let fixed = geometry.tool_rotation * Vector3::z();
                    progress.tool_axis.record(&axis, &fixed, a.map.normal_at(&p).as_ref());
                    progress.record(progress.t_world_base * p);
                    if progress.report_due() {
                        let known = progress.known_length_m;
                        progress::publish(tracer, TracePhase::Tracing, progress, known, "tracing").await;
                    }
                }
                match edgetrace_arm_client::ended(&state) {
                    Some(Ok(())) => {
                        // Ended on the superseded trajectory: the driver refused the splice.
                        let ended = match superseded.take() {
                            Some((_, a)) if state.trajectory_id != running.id => a,
                            _ => along.clone(),
                        };
                        let map = along.map(|a| a.map);
                        return Ok(AlongEnd {
                            joints: state.positions,
                            cut_short: ended.and_then(|a| a.cut_short),
                            map,
                        });
                    }
                    Some(Err(e)) => return Err(e.into()),
                    None => {}
                }
                let left = running.end_s() - state.trajectory_time_s;
                if let Some(a) = &along
                    && !extending
                    && superseded.is_none()
                    && tried != running.id
                    && state.trajectory_id == running.id
                    && a.cut_short.is_none()
                    && left < splice::EXTEND_BEFORE_END_S
                {
                    tried = running.id;
                    extending = true;
                    extension = Box::pin(splice::extend(
                        tracer,
                        geometry,
                        running.clone(),
                        a.clone(),
                        halt.clone(),
                    ));
                }
            }
            result = &mut extension, if extending => {
                extending = false;
                match result {
                    Ok(Some(next)) => {
                        progress.observations += 1;
                        progress.known_length_m = progress.traced_m()
                            + next.along.cruise_m_s * splice::lead_s(next.along.cruise_m_s)
                            + next.seen_ahead_m;
                        deadline = overrun(&next.running);
                        alive.set(&[next.running.id, running.id]);
                        let old = std::mem::replace(&mut running, next.running);
                        let old_along = along.replace(next.along);
                        superseded = Some((old, old_along));
                    }
                    // Nothing new in view yet: try again on the next frame while there is time.
                    Ok(None) => tried = 0,
                    Err(e) => tracing::warn!("no continuation: {e}; the stretch ends"),
                }
            }
            Ok(()) = halted.changed() => {
                let Some(h) = halted.borrow_and_update().clone() else { continue };
                arm.stop(&h.stop_reason()).await?;
                return Err(h.error());
            }
            _ = tokio::time::sleep_until(deadline.into()) => {
                arm.stop("motion overran").await?;
                return Err(ArmError::Overran(running.id).into());
            }
        }
    }
}
