//! The arm link of a trace: sending a trajectory and following it on `arm/state` to its end,
//! kept alive by the arm client's own task. Along the edge it records the edge point the tool
//! points at, reports progress and, before the running trajectory ends, has the next stretch
//! planned from a fresh observation and spliced on ([`crate::splice`]), so the tool keeps its
//! speed from one stretch to the next.

use crate::context::TraceContext;
use crate::error::TraceError;
use crate::link::CellLink;
use crate::observe::HaltSwitch;
use crate::progress::{self, Progress};
use crate::splice::{self, Along, Extension, InMotion};
use edgetrace_arm_client::ArmError;
use edgetrace_bus::clock;
use edgetrace_planning::edge_map::EdgeMap;
use edgetrace_planning::edge_trajectory;
use edgetrace_planning::plan::PlanError;
use edgetrace_proto::v1::{ArmStatus, JointTrajectory, TracePhase};
use edgetrace_robot::trajectory::Timed;
use nalgebra::Vector3;
use std::future::Future;
use std::pin::Pin;
use std::time::{Duration, Instant};

/// A motion that has not ended this long after its planned end is stopped, seconds.
const OVERRUN_GRACE_S: f64 = 5.0;
/// How long to wait for the arm's first state.
const ARM_STATE_TIMEOUT: Duration = Duration::from_secs(5);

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

/// The arm's joints now, checked against the robot model.
pub async fn current_joints(cx: &TraceContext, link: &CellLink) -> Result<Vec<f64>, TraceError> {
    let state = link.arm.current(ARM_STATE_TIMEOUT).await?;
    if state.positions.len() != cx.robot.dof() {
        return Err(TraceError::JointCount {
            reported: state.positions.len(),
            robot: cx.robot.name.clone(),
            dof: cx.robot.dof(),
        });
    }
    Ok(state.positions)
}

/// Sends a joint move from where the arm is and follows it to its end.
pub async fn execute(
    cx: &TraceContext,
    link: &CellLink,
    points: &Timed,
    halt: &HaltSwitch,
    progress: &mut Progress,
) -> Result<Vec<f64>, TraceError> {
    let start = current_joints(cx, link).await?;
    follow(cx, link, start, points.clone(), None, halt, progress)
        .await
        .map(|end| end.joints)
}

/// Sends a trajectory and follows it to its end. Along the edge (`along`), it records the edge
/// points the tool passes and, before the running trajectory ends, observes ahead and splices
/// the continuation onto it.
pub async fn follow(
    cx: &TraceContext,
    link: &CellLink,
    start: Vec<f64>,
    points: Timed,
    mut along: Option<Along>,
    halt: &HaltSwitch,
    progress: &mut Progress,
) -> Result<AlongEnd, TraceError> {
    let arm = &link.arm;
    let geometry = cx.geometry();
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
                    && let Some((axis, p)) = edge_trajectory::tool_axis_at(&geometry, &state.positions)
                {
                    let fixed = geometry.tool_rotation * Vector3::z();
                    progress.tool_axis.record(&axis, &fixed, a.map.normal_at(&p).as_ref());
                    progress.record(p, &state.positions, Instant::now());
                    if progress.report_due() {
                        let known = progress.known_length_m;
                        progress::publish(cx, link, TracePhase::Tracing, progress, known, "tracing").await;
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
                        cx,
                        link,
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
                            + next.along.cruise_m_s
                                * splice::lead_s(next.along.cruise_m_s, next.along.plan_s)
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::Halt;
    use crate::scripted::{self, Script};
    use edgetrace_robot::trajectory;
    use tokio::sync::watch;

    /// A move of the first joint by 0.2 rad from where the arm is: its target and its points.
    async fn turn_the_base_joint(cx: &TraceContext, link: &CellLink) -> (Vec<f64>, Timed) {
        let from = current_joints(cx, link).await.unwrap();
        let mut to = from.clone();
        to[0] += 0.2;
        let points = trajectory::joint_move(&cx.robot, &from, &to, 1.0);
        (to, points)
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_joint_move_is_followed_to_its_end() {
        let cell = scripted::cell(Script::default());
        let (cx, link) = (&cell.context, &cell.link);
        let (_switch, halt) = watch::channel(None);
        let mut progress = Progress::start("job-1", None, cx.t_world_base);
        let (to, points) = turn_the_base_joint(cx, link).await;
        let end = execute(cx, link, &points, &halt, &mut progress)
            .await
            .unwrap();
        let off = end
            .iter()
            .zip(&to)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(off < 1e-9, "ended {off} rad off the target");
        assert!(progress.first_motion.is_some());
        assert!(
            progress.traced_world.is_empty(),
            "a joint move traces nothing"
        );
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_motion_halted_before_it_starts_is_never_sent_and_says_why() {
        let cell = scripted::cell(Script::default());
        let (cx, link) = (&cell.context, &cell.link);
        let (_switch, halt) = watch::channel(Some(Halt::Cancelled));
        let mut progress = Progress::start("job-1", None, cx.t_world_base);
        let (_, points) = turn_the_base_joint(cx, link).await;
        let error = execute(cx, link, &points, &halt, &mut progress)
            .await
            .unwrap_err();
        assert!(matches!(error, TraceError::Cancelled), "{error}");
        assert_eq!(
            cell.seen.lock().trajectories(),
            0,
            "halted before it was sent"
        );
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn an_arm_fault_ends_the_motion_with_the_arms_message() {
        let cell = scripted::cell(Script {
            fault_on_edge_after_s: Some((0.1, "joint 2: encoder lost")),
            ..Script::default()
        });
        let (cx, link) = (&cell.context, &cell.link);
        let (_switch, halt) = watch::channel(None);
        let mut progress = Progress::start("job-1", None, cx.t_world_base);
        // The scripted arm faults on the edge: put the tool on it first.
        let from = current_joints(cx, link).await.unwrap();
        let geometry = cx.geometry();
        let on_edge = geometry
            .solve(&nalgebra::Point3::from(scripted::EDGE_START), &from)
            .unwrap();
        let to_edge = trajectory::joint_move(&cx.robot, &from, &on_edge, 1.0);
        execute(cx, link, &to_edge, &halt, &mut progress)
            .await
            .unwrap();
        let mut away = on_edge.clone();
        away[0] += 0.2;
        let points = trajectory::joint_move(&cx.robot, &on_edge, &away, 0.2);
        let error = execute(cx, link, &points, &halt, &mut progress)
            .await
            .unwrap_err();
        assert!(
            error.to_string().contains("joint 2: encoder lost"),
            "{error}"
        );
    }
}
