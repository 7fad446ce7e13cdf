//! Base moves of a mobile cell: where the base stands (odometry with the corrections so far),
//! driving it so the edge point the trace left off lands where the arm has most of its reach
//! ahead, and re-acquiring the edge after a move by registering the fresh observation to the
//! traced end, which corrects the odometry.

use crate::context::TraceContext;
use crate::error::{BaseError, Stuck, TraceError};
use crate::link::CellLink;
use crate::motion;
use crate::observe::HaltSwitch;
use crate::progress::{self, Progress};
use edgetrace_planning::mobile::{self, Correction};
use edgetrace_planning::path;
use edgetrace_planning::plan::PlanError;
use edgetrace_proto::v1::{BaseCommand, BaseState, BaseStatus, PlanarPose, TracePhase};
use edgetrace_robot::base::{BaseSettings, Pose2};
use edgetrace_robot::trajectory;
use nalgebra::{Isometry3, Point3};
use std::time::Duration;
use tokio::sync::watch;

/// Length of the traced end a re-acquired edge is registered to, metres.
const REGISTRATION_TAIL_M: f64 = 0.2;
/// After a base move the tool points this far back along the traced edge from where it left off,
/// metres, so the camera sees the traced end near the middle of its view.
const REACQUIRE_BEHIND_M: f64 = 0.08;
/// How long to wait for the base's first state.
const BASE_STATE_TIMEOUT: Duration = Duration::from_secs(5);

/// The cell's base: its settings and its state feed.
fn base<'a>(
    cx: &'a TraceContext,
    link: &'a CellLink,
) -> Result<(&'a BaseSettings, &'a watch::Receiver<Option<BaseState>>), TraceError> {
    match (&cx.base, &link.base_state) {
        (Some(settings), Some(state)) => Ok((settings, state)),
        _ => Err(TraceError::Base(BaseError::NoBase)),
    }
}

/// The odometry of a base state.
fn odometry(state: &BaseState) -> Result<Pose2, TraceError> {
    let o = state
        .odometry
        .as_ref()
        .ok_or(TraceError::Base(BaseError::NoOdometry))?;
    Ok(Pose2 {
        x: o.x,
        y: o.y,
        theta: o.theta,
    })
}

/// T_world_base from the base's odometry and the corrections so far.
pub async fn estimate(
    cx: &TraceContext,
    link: &CellLink,
    correction: &Correction,
) -> Result<Isometry3<f64>, TraceError> {
    let (_, state) = base(cx, link)?;
    let mut state = state.clone();
    let found = tokio::time::timeout(BASE_STATE_TIMEOUT, state.wait_for(|s| s.is_some()))
        .await
        .map_err(|_| {
            TraceError::Base(BaseError::NoStateWithin {
                timeout: BASE_STATE_TIMEOUT,
            })
        })?
        .map_err(|_| TraceError::Base(BaseError::StateClosed))?;
    let pose = match found.as_ref() {
        Some(s) => odometry(s)?,
        None => return Err(TraceError::Base(BaseError::NoState)),
    };
    Ok(correction * pose.isometry(cx.t_world_base.translation.z))
}

/// Where the trace left the edge for a base move (base frame), and why.
pub struct LeftOff<'a> {
    pub at: Point3<f64>,
    pub why: &'a PlanError,
}

/// Drives the base so that where the trace left off lands where the arm has most of its reach
/// ahead, with the tool pointing at where it will be (`q_look` if it cannot), and waits for the
/// base to arrive; the arm's joints after.
pub async fn move_base(
    cx: &TraceContext,
    link: &CellLink,
    q: &[f64],
    q_look: &[f64],
    left_off: LeftOff<'_>,
    halt: &HaltSwitch,
    progress: &mut Progress,
) -> Result<Vec<f64>, TraceError> {
    let LeftOff { at: left_off, why } = left_off;
    let left_off = &left_off;
    let (settings, states) = base(cx, link)?;
    if progress.base_moves >= settings.max_moves {
        return Err(TraceError::Stuck(Stuck::StillOutOfReach {
            base_moves: progress.base_moves,
            source: why.clone(),
        }));
    }
    progress.base_moved();
    let traced = progress.traced_m();
    tracing::info!(%why, "moving the base along the workpiece");
    let known = traced + cx.settings.segment_length_m;
    progress::publish(
        cx,
        link,
        TracePhase::MovingBase,
        progress,
        known,
        "moving the base",
    )
    .await;
    let geometry = cx.geometry();
    // Point the tool at where the traced edge a little before the left-off point will be after
    // the move: the camera then sees the traced end near the middle of its view, as it saw the
    // edge just ahead of the tool while tracing it (the detector's depth bias varies across the
    // image, and the match should not pick that up as odometry error).
    let [x, y] = settings.reacquire_at_xy;
    let behind = progress
        .traced_world
        .iter()
        .rev()
        .find(|p| {
            (*p - progress.traced_world[progress.traced_world.len() - 1]).norm()
                >= REACQUIRE_BEHIND_M
        })
        .map_or(*left_off, |p| progress.t_world_base.inverse() * p);
    let aim = Point3::new(x, y, left_off.z) + (behind - left_off);
    let target = geometry.solve(&aim, q).unwrap_or_else(|_| q_look.to_vec());
    let to_target = trajectory::joint_move(&cx.robot, q, &target, cx.settings.joint_speed_fraction);
    let q = motion::execute(cx, link, &to_target, halt, progress).await?;
    let state = states
        .borrow()
        .clone()
        .ok_or(TraceError::Base(BaseError::NoState))?;
    let from = odometry(&state)?;
    let goal = mobile::base_goal(&from, left_off, settings.reacquire_at_xy);
    let id = link.next_base_move_id();
    let distance = (goal.x - from.x).hypot(goal.y - from.y);
    link.outputs
        .base_command(BaseCommand {
            header: Some(cx.header.now()),
            move_id: id,
            goal: Some(PlanarPose {
                x: goal.x,
                y: goal.y,
                theta: goal.theta,
            }),
        })
        .await
        .map_err(|source| {
            TraceError::Base(BaseError::Send {
                move_id: id,
                source,
            })
        })?;
    let limit = Duration::from_secs_f64(
        10.0 + 2.0 * distance / settings.max_speed_m_s
            + 2.0 * settings.max_speed_m_s / settings.max_acceleration_m_s2,
    );
    let mut states = states.clone();
    let arrived = tokio::time::timeout(
        limit,
        states.wait_for(|s| {
            s.as_ref().is_some_and(|s| {
                s.rejected_move_id == id
                    || (s.move_id == id && BaseStatus::try_from(s.status) == Ok(BaseStatus::Idle))
            })
        }),
    )
    .await
    .map_err(|_| TraceError::Base(BaseError::Unfinished { move_id: id, limit }))?
    .map_err(|_| TraceError::Base(BaseError::StateClosed))?
    .clone()
    .ok_or(TraceError::Base(BaseError::NoState))?;
    if arrived.rejected_move_id == id {
        return Err(TraceError::Base(BaseError::Refused {
            move_id: id,
            message: arrived.message,
        }));
    }
    if let Some(h) = halt.borrow().clone() {
        return Err(h.error());
    }
    progress.base_moves += 1;
    tracing::info!(
        id,
        distance_m = distance,
        traced_mm = traced * 1e3,
        "base moved; re-acquiring the edge"
    );
    Ok(q)
}

/// After a base move: registers the edge seen now (base frame) to the traced end, corrects the
/// base pose estimate with the match, and returns where the trace left off in the new base frame
/// (None when nothing was traced before the move).
pub async fn reacquire_edge(
    cx: &TraceContext,
    link: &CellLink,
    seen: &[Point3<f64>],
    correction: &mut Correction,
    progress: &mut Progress,
) -> Result<Option<Point3<f64>>, TraceError> {
    let estimate = estimate(cx, link, correction).await?;
    progress.t_world_base = estimate;
    let traced = &progress.traced_world;
    let Some(end) = traced.last() else {
        return Ok(None);
    };
    let seen_world: Vec<Point3<f64>> = seen.iter().map(|p| estimate * p).collect();
    let tail_from = traced
        .iter()
        .rposition(|p| (p - end).norm() > REGISTRATION_TAIL_M)
        .unwrap_or(0);
    let tail = path::resample(&traced[tail_from..], 0.002);
    match mobile::register(&seen_world, &tail) {
        Some(fix) => {
            let shift = fix.translation.vector * 1e3;
            tracing::info!(
                x_mm = shift.x,
                y_mm = shift.y,
                "odometry corrected from the re-acquired edge"
            );
            *correction = fix * *correction;
        }
        None => {
            tracing::warn!("the re-acquired edge does not overlap the traced end; odometry kept")
        }
    }
    let end = *end;
    progress.t_world_base = self::estimate(cx, link, correction).await?;
    Ok(Some(progress.t_world_base.inverse() * end))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scripted::{self, Script};

    #[test]
    fn a_base_state_without_odometry_says_so() {
        let state = BaseState::default();
        assert!(matches!(
            odometry(&state),
            Err(TraceError::Base(BaseError::NoOdometry))
        ));
        let state = BaseState {
            odometry: Some(PlanarPose {
                x: 1.0,
                y: 2.0,
                theta: 0.5,
            }),
            ..Default::default()
        };
        let pose = odometry(&state).unwrap();
        assert_eq!((pose.x, pose.y, pose.theta), (1.0, 2.0, 0.5));
    }

    #[tokio::test]
    async fn a_cell_without_a_base_cannot_move_one() {
        let cell = scripted::cell(Script::default());
        let error = estimate(&cell.context, &cell.link, &Correction::identity())
            .await
            .unwrap_err();
        assert!(
            matches!(error, TraceError::Base(BaseError::NoBase)),
            "{error}"
        );
        let (_switch, halt) = watch::channel(None);
        let mut progress = Progress::start("job-1", None, Isometry3::identity());
        let why = PlanError::NoSolution {
            point: Point3::new(0.9, 0.0, 0.2),
            reason: "out of reach".into(),
        };
        let q = cell.context.robot.home();
        let left_off = LeftOff {
            at: Point3::new(0.5, 0.0, 0.2),
            why: &why,
        };
        let error = move_base(
            &cell.context,
            &cell.link,
            &q,
            &q,
            left_off,
            &halt,
            &mut progress,
        )
        .await
        .unwrap_err();
        assert!(
            matches!(error, TraceError::Base(BaseError::NoBase)),
            "{error}"
        );
        assert_eq!(cell.seen.lock().trajectories(), 0, "the arm did not move");
    }
}
