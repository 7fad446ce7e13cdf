//! The cell's trace loop on the bus. It serves `trace/start` and `trace/cancel`, and for a job:
//! moves the camera to the observation pose, takes the edge the detector sees, moves the tool
//! along it segment by segment, observes again from each new pose (the camera sees further as it
//! moves), and ends when the edge ends in view, reporting `trace/progress` on the way and one
//! `trace/result`.

use crate::path;
use crate::plan::{self, PlanError, Segment, ToolGeometry, TraceSettings};
use crate::robot::RobotModel;
use anyhow::Context;
use edgetrace_bus::{Bus, Header, Latest, Publisher, clock, keys};
use edgetrace_proto::v1::{
    Ack, ArmCommand, ArmState, ArmStatus, DetectorMethod, EdgeObservation, JointTrajectory,
    KeepAlive, Stop, TraceCancel, TraceProgress, TraceResult, TraceStart, TrajectoryPoint,
    arm_command::Command,
};
use edgetrace_proto::{point_from_vec3, pose_from_isometry, vec3_from_point};
use nalgebra::{Isometry3, Point3};
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};
use tokio::sync::{Mutex, watch};

/// Trace modes: the detector method that finds the edge.
const MODES: &[&str] = &["acute", "obtuse"];
/// How long to wait for the detector to report on a fresh frame.
const OBSERVATION_TIMEOUT: Duration = Duration::from_secs(5);
/// Observations with an error tolerated in a row before the trace gives up.
const OBSERVATION_RETRIES: usize = 5;
/// Keep-alives sent to the arm driver while a motion runs.
const KEEP_ALIVE_PERIOD: Duration = Duration::from_millis(100);
/// Traced points closer than this to the previous one are not recorded, metres.
const MIN_RECORD_SPACING_M: f64 = 0.0005;
/// Smoothing of the pixel staircase: neighbours averaged each side.
const SMOOTHING_HALF_WINDOW: usize = 4;

struct Cell {
    bus: Bus,
    robot: RobotModel,
    settings: TraceSettings,
    t_world_base: Isometry3<f64>,
    t_flange_tool: Isometry3<f64>,
    arm_state: watch::Receiver<Option<ArmState>>,
    edges: Latest<EdgeObservation>,
    commands: Publisher<ArmCommand>,
    progress: Publisher<TraceProgress>,
    header: Header,
    next_trajectory: AtomicU64,
}

/// The job running on this cell, if any, and the switch that cancels it.
type Running = Arc<Mutex<Option<(String, watch::Sender<bool>)>>>;

pub async fn run(config_path: &Path) -> anyhow::Result<()> {
    let common = edgetrace_cell::load_common(config_path)?;
    let settings: TraceSettings = edgetrace_cell::section(config_path, "trace")?;
    settings.validate().map_err(anyhow::Error::msg)?;
    let robot = RobotModel::for_cell(&common.robot)?;
    let bus = Bus::open(&common.bus, &common.cell).await?;
    let _alive = bus.announce("kinematics").await?;
    let cell_id = common.cell.clone();

    let states = bus.subscribe::<ArmState>(keys::arm_state(&cell_id)).await?;
    let (state_tx, arm_state) = watch::channel(None);
    tokio::spawn(async move {
        while let Ok(state) = states.recv().await {
            state_tx.send_replace(Some(state));
        }
    });
    let cell = Arc::new(Cell {
        bus: bus.clone(),
        robot,
        settings,
        t_world_base: common.robot.t_world_base.isometry(),
        t_flange_tool: common.robot.t_flange_tool.isometry(),
        arm_state,
        edges: bus
            .subscribe_latest::<EdgeObservation>(keys::detector_edge(&cell_id))
            .await?,
        commands: bus.publisher(keys::arm_command(&cell_id)).await?,
        progress: bus.publisher(keys::trace_progress(&cell_id)).await?,
        header: Header::new(&cell_id),
        next_trajectory: AtomicU64::new(1),
    });
    let results: Arc<Publisher<TraceResult>> =
        Arc::new(bus.publisher(keys::trace_result(&cell_id)).await?);
    let start = bus.queryable(keys::trace_start(&cell_id)).await?;
    let cancel = bus.queryable(keys::trace_cancel(&cell_id)).await?;
    let running: Running = Arc::new(Mutex::new(None));
    tracing::info!(cell = %cell_id, robot = %cell.robot.name, "kinematics running");

    loop {
        tokio::select! {
            query = start.recv::<TraceStart>() => {
                let query = query.context("trace/start queryable")?;
                let reply = accept(&cell, &running, &results, query.request.clone()).await;
                query.reply(&reply).await?;
            }
            query = cancel.recv::<TraceCancel>() => {
                let query = query.context("trace/cancel queryable")?;
                let guard = running.lock().await;
                let reply = match guard.as_ref() {
                    Some((job, switch)) if *job == query.request.job_id => {
                        switch.send_replace(true);
                        Ack { accepted: true, reason: String::new() }
                    }
                    _ => Ack {
                        accepted: false,
                        reason: format!("job {} is not running on this cell", query.request.job_id),
                    },
                };
                drop(guard);
                query.reply(&reply).await?;
            }
        }
    }
}

async fn accept(
    cell: &Arc<Cell>,
    running: &Running,
    results: &Arc<Publisher<TraceResult>>,
    request: TraceStart,
) -> Ack {
    let refuse = |reason: String| Ack {
        accepted: false,
        reason,
    };
    if request.job_id.is_empty() {
        return refuse("job_id is empty".into());
    }
    if !MODES.contains(&request.mode.as_str()) {
        return refuse(format!(
            "mode {:?} is not supported by this cell; supported: {}",
            request.mode,
            MODES.join(", ")
        ));
    }
    let mut guard = running.lock().await;
    if let Some((job, _)) = guard.as_ref() {
        return refuse(format!("cell is busy with job {job}"));
    }
    let (switch, cancelled) = watch::channel(false);
    *guard = Some((request.job_id.clone(), switch));
    drop(guard);
    let (cell, running, results) = (cell.clone(), running.clone(), results.clone());
    tokio::spawn(async move {
        let result = trace(&cell, &request.job_id, &request.mode, cancelled).await;
        if !result.success {
            tracing::warn!(job = %request.job_id, "trace failed: {}", result.reason);
        }
        if let Err(e) = results.put(&result).await {
            tracing::error!("publishing the trace result: {e}");
        }
        *running.lock().await = None;
    });
    Ack {
        accepted: true,
        reason: String::new(),
    }
}

/// Everything a running trace accumulates.
struct Progress {
    started: Instant,
    first_motion: Option<Instant>,
    /// When the tool first moved along the edge: detection and planning are done by then.
    edge_motion: Option<Instant>,
    traced_base: Vec<Point3<f64>>,
    observations: u32,
}

async fn trace(
    cell: &Cell,
    job: &str,
    mode: &str,
    cancelled: watch::Receiver<bool>,
) -> TraceResult {
    let mut progress = Progress {
        started: Instant::now(),
        first_motion: None,
        edge_motion: None,
        traced_base: Vec::new(),
        observations: 0,
    };
    let outcome = run_trace(cell, job, mode, &cancelled, &mut progress).await;
    let rejected = cell
        .arm_state
        .borrow()
        .as_ref()
        .map_or(0, |s| s.rejected_commands);
    let elapsed = progress.started.elapsed().as_secs_f64();
    TraceResult {
        header: Some(cell.header.now()),
        job_id: job.to_string(),
        success: outcome.is_ok(),
        reason: outcome.err().unwrap_or_default(),
        traced_world: progress
            .traced_base
            .iter()
            .map(|p| vec3_from_point(&(cell.t_world_base * p)))
            .collect(),
        t_world_base: Some(pose_from_isometry(&cell.t_world_base)),
        time_to_first_motion_s: progress
            .first_motion
            .map_or(0.0, |t| (t - progress.started).as_secs_f64()),
        time_to_edge_motion_s: progress
            .edge_motion
            .map_or(0.0, |t| (t - progress.started).as_secs_f64()),
        total_time_s: elapsed,
        observations: progress.observations,
        rejected_commands: rejected,
    }
}

async fn run_trace(
    cell: &Cell,
    job: &str,
    mode: &str,
    cancelled: &watch::Receiver<bool>,
    progress: &mut Progress,
) -> Result<(), String> {
    let settings = &cell.settings;
    let geometry = ToolGeometry {
        robot: &cell.robot,
        t_flange_tool: cell.t_flange_tool,
        tool_rotation: settings.observation_tool_pose.isometry().rotation,
        standoff_m: settings.standoff_m,
    };
    let mut q = current_joints(cell).await?;
    let method: Ack = cell
        .bus
        .query(
            keys::detector_method(cell.bus.cell()),
            &DetectorMethod {
                method: mode.to_string(),
            },
            Duration::from_secs(5),
        )
        .await
        .map_err(|e| format!("the detector did not take the {mode} method: {e}"))?;
    if !method.accepted {
        return Err(format!(
            "the detector refused the {mode} method: {}",
            method.reason
        ));
    }

    // 1. The observation pose, checked for reach before the arm moves at all.
    let t_base_tool = settings.observation_tool_pose.isometry();
    let look = t_base_tool * cell.t_flange_tool.inverse();
    crate::reach::check_reach(&cell.robot, &Point3::from(look.translation.vector))
        .map_err(|e| format!("observation pose is out of reach (eq. 1): {e}"))?;
    let q_look = crate::ik::solve(&cell.robot, &look, &q, &Default::default())
        .map_err(|e| format!("observation pose: {e}"))?;
    let duration =
        plan::joint_move_time(&cell.robot, &q, &q_look, settings.joint_speed_fraction).max(0.3);
    publish_progress(
        cell,
        job,
        "moving",
        progress,
        0.0,
        "to the observation pose",
    )
    .await;
    q = execute(
        cell,
        &[(duration, q_look)],
        cancelled,
        progress,
        false,
        &geometry,
    )
    .await?;

    // 2. Observe, trace a segment, observe again, until the edge ends in view.
    let mut here: Option<Point3<f64>> = None;
    for _ in 0..settings.max_segments {
        let observation = observe(cell, mode, clock::now_ns(), cancelled).await?;
        progress.observations += 1;
        tracing::info!(
            points = observation.points_base.len(),
            first = ?observation.pixels.first().map(|p| (p.u, p.v)),
            last = ?observation.pixels.last().map(|p| (p.u, p.v)),
            starts_at_border = observation.starts_at_border,
            ends_at_border = observation.ends_at_border,
            frame = observation.header.as_ref().map_or(0, |h| h.sequence),
            "observation"
        );
        let seen: Vec<Point3<f64>> = observation
            .points_base
            .iter()
            .map(point_from_vec3)
            .collect();
        let seen = path::resample(
            &path::smooth(&seen, SMOOTHING_HALF_WINDOW),
            settings.waypoint_spacing_m,
        );
        if seen.len() < 2 {
            return Err("the detector's edge has fewer than two points".into());
        }
        let ahead = match &here {
            None => seen,
            Some(point) => {
                let (ahead, off) = path::ahead_of(&seen, point).ok_or("empty edge")?;
                if off > settings.max_relocation_m {
                    return Err(format!(
                        "lost the edge: the nearest edge seen is {:.1} mm from where the tool is",
                        off * 1e3
                    ));
                }
                ahead
            }
        };
        let remaining = path::length(&ahead);
        let mut usable = if observation.ends_at_border {
            remaining - settings.view_margin_m
        } else {
            remaining
        };
        if usable < settings.waypoint_spacing_m {
            if !observation.ends_at_border || remaining < settings.waypoint_spacing_m {
                let total = path::length(&progress.traced_base);
                publish_progress(cell, job, "finishing", progress, total, "edge ended").await;
                return Ok(());
            }
            // Near the view's edge: step on to the end of what is seen so the camera sees further.
            usable = remaining;
        }
        let stretch = path::resample(
            &path::truncate(&ahead, usable.min(settings.segment_length_m)),
            settings.waypoint_spacing_m,
        );
        let segment = plan::plan_segment(&geometry, &q, &stretch, settings)
            .map_err(|e: PlanError| e.to_string())?;
        let traced = path::length(&progress.traced_base);
        publish_progress(cell, job, "moving", progress, traced + remaining, "tracing").await;
        let Segment {
            approach,
            along,
            cut_short,
        } = segment;
        q = execute(cell, &[approach], cancelled, progress, false, &geometry).await?;
        progress.edge_motion.get_or_insert_with(Instant::now);
        if !along.is_empty() {
            q = execute(cell, &along, cancelled, progress, true, &geometry).await?;
        }
        here = geometry.edge_point_at(&q);
        if let Some(reason) = cut_short {
            return Err(format!("stopped after {:.0} mm: {reason}", traced * 1e3));
        }
    }
    Err(format!(
        "the edge did not end within {} segments",
        settings.max_segments
    ))
}

async fn current_joints(cell: &Cell) -> Result<Vec<f64>, String> {
    let mut state = cell.arm_state.clone();
    let found = tokio::time::timeout(Duration::from_secs(5), state.wait_for(|s| s.is_some()))
        .await
        .map_err(|_| "no arm state from the arm driver within 5 s".to_string())?
        .map_err(|_| "arm state channel closed".to_string())?;
    let positions = found
        .as_ref()
        .map(|s| s.positions.clone())
        .unwrap_or_default();
    if positions.len() != cell.robot.dof() {
        return Err(format!(
            "the arm driver reports {} joints, the {} has {}",
            positions.len(),
            cell.robot.name,
            cell.robot.dof()
        ));
    }
    Ok(positions)
}

/// The first edge observation by `method` of a frame captured after `after_ns`.
async fn observe(
    cell: &Cell,
    method: &str,
    after_ns: u64,
    cancelled: &watch::Receiver<bool>,
) -> Result<EdgeObservation, String> {
    let deadline = Instant::now() + OBSERVATION_TIMEOUT;
    let mut errors = Vec::new();
    loop {
        if *cancelled.borrow() {
            return Err("cancelled".into());
        }
        let left = deadline.saturating_duration_since(Instant::now());
        let observation = tokio::time::timeout(left, cell.edges.recv())
            .await
            .map_err(|_| {
                format!(
                    "no edge observation from the detector within {} s{}",
                    OBSERVATION_TIMEOUT.as_secs(),
                    errors
                        .last()
                        .map(|e| format!(" (last: {e})"))
                        .unwrap_or_default()
                )
            })?
            .map_err(|e| e.to_string())?;
        let stamp = observation.header.as_ref().map_or(0, |h| h.stamp_ns);
        if stamp <= after_ns || observation.method != method {
            continue;
        }
        if observation.error.is_empty() && observation.points_base.len() >= 2 {
            return Ok(observation);
        }
        errors.push(observation.error.clone());
        if errors.len() >= OBSERVATION_RETRIES {
            return Err(format!("no edge in view: {}", observation.error));
        }
    }
}

/// Sends a trajectory and follows it to its end, keeping the driver's watchdog fed. With
/// `record`, the edge points the tool passes are appended to the trace.
async fn execute(
    cell: &Cell,
    points: &[(f64, Vec<f64>)],
    cancelled: &watch::Receiver<bool>,
    progress: &mut Progress,
    record: bool,
    geometry: &ToolGeometry<'_>,
) -> Result<Vec<f64>, String> {
    let id = cell.next_trajectory.fetch_add(1, Ordering::Relaxed);
    let trajectory = JointTrajectory {
        trajectory_id: id,
        points: points
            .iter()
            .map(|(t, q)| TrajectoryPoint {
                positions: q.clone(),
                time_from_start_s: *t,
            })
            .collect(),
    };
    send(cell, Command::Trajectory(trajectory)).await?;
    progress.first_motion.get_or_insert_with(Instant::now);
    let duration = points.last().map_or(0.0, |p| p.0);
    let deadline = Instant::now() + Duration::from_secs_f64(duration + 5.0);
    let mut states = cell.arm_state.clone();
    let mut cancelled = cancelled.clone();
    let mut keep_alive = tokio::time::interval(KEEP_ALIVE_PERIOD);
    loop {
        tokio::select! {
            changed = states.changed() => {
                changed.map_err(|_| "arm state channel closed".to_string())?;
                let Some(state) = states.borrow_and_update().clone() else { continue };
                if state.trajectory_id != id {
                    continue;
                }
                let status = ArmStatus::try_from(state.status).unwrap_or(ArmStatus::Unspecified);
                if record
                    && matches!(status, ArmStatus::Moving | ArmStatus::Idle)
                    && let Some(p) = geometry.edge_point_at(&state.positions)
                {
                    let far_enough = progress
                        .traced_base
                        .last()
                        .is_none_or(|last| (p - last).norm() >= MIN_RECORD_SPACING_M);
                    if far_enough {
                        progress.traced_base.push(p);
                    }
                }
                match status {
                    ArmStatus::Idle => return Ok(state.positions),
                    ArmStatus::Fault | ArmStatus::Watchdog | ArmStatus::Stopped => {
                        return Err(format!("arm: {}", state.message));
                    }
                    _ => {}
                }
            }
            _ = keep_alive.tick() => {
                send(cell, Command::KeepAlive(KeepAlive { trajectory_id: id })).await?;
            }
            _ = cancelled.changed() => {
                send(cell, Command::Stop(Stop { reason: "job cancelled".into() })).await?;
                return Err("cancelled".into());
            }
            _ = tokio::time::sleep_until(deadline.into()) => {
                send(cell, Command::Stop(Stop { reason: "motion overran".into() })).await?;
                return Err(format!("trajectory {id} did not finish within {:.1} s", duration + 5.0));
            }
        }
    }
}

async fn send(cell: &Cell, command: Command) -> Result<(), String> {
    cell.commands
        .put(&ArmCommand {
            header: Some(cell.header.now()),
            command: Some(command),
        })
        .await
        .map_err(|e| e.to_string())
}

async fn publish_progress(
    cell: &Cell,
    job: &str,
    phase: &str,
    progress: &Progress,
    known_length: f64,
    message: &str,
) {
    let traced = path::length(&progress.traced_base);
    let fraction = if known_length > 0.0 {
        (traced / known_length).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let message = TraceProgress {
        header: Some(cell.header.now()),
        job_id: job.to_string(),
        phase: phase.to_string(),
        traced_length_m: traced,
        fraction: if phase == "finishing" { 1.0 } else { fraction },
        observations: progress.observations,
        message: message.to_string(),
    };
    if let Err(e) = cell.progress.put(&message).await {
        tracing::warn!("publishing progress: {e}");
    }
}
