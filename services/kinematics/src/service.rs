//! The cell's trace loop on the bus. It serves `trace/start` and `trace/cancel`, and for a job:
//! moves the camera to the observation pose, takes the edge the detector sees, moves the tool
//! along it segment by segment on trajectories within every joint's velocity and acceleration
//! limits, observes again from each new pose (the camera sees further as it moves), and ends when
//! the edge ends in view, reporting `trace/progress` on the way and one `trace/result`. A cell
//! with a mobile base drives it along the workpiece when the edge leaves the arm's reach, then
//! re-acquires the edge where the trace left off, correcting the odometry from the match.
//! A trace limited to a region (a fleet job's part) begins and ends where the region does
//! ([`crate::region`]). It also answers `cell/info`: the robot, where it stands, its reach.

use crate::edge_map::{EdgeMap, SurfaceNormals};
use crate::mobile::{self, BaseSettings, Correction, Pose2};
use crate::path;
use crate::plan::{PlanError, ToolGeometry, TraceSettings};
use crate::region::Region;
use crate::tool_axis::AxisAngles;
use crate::trajectory;
use anyhow::Context;
use edgetrace_bus::{Bus, Header, Latest, Publisher, Shutdown, clock, keys};
use edgetrace_proto::v1::{
    Ack, ArmCommand, ArmState, ArmStatus, BaseCommand, BaseState, BaseStatus, CellInfo,
    DetectorMethod, EdgeObservation, JointTrajectory, KeepAlive, PlanarPose, Stop, TraceCancel,
    TraceProgress, TraceResult, TraceStart, arm_command::Command,
};
use edgetrace_proto::{point_from_vec3, pose_from_isometry, vec3_from_point};
use edgetrace_robot::robot::RobotModel;
use nalgebra::{Isometry3, Point3, Vector3};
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
/// While the tool moves along the edge, progress is published at least this often.
const PROGRESS_PERIOD: Duration = Duration::from_millis(500);
/// Traced points closer than this to the previous one are not recorded, metres.
const MIN_RECORD_SPACING_M: f64 = 0.0005;
/// Smoothing of the pixel staircase: neighbours averaged each side.
const SMOOTHING_HALF_WINDOW: usize = 4;
/// Length of the traced end a re-acquired edge is registered to, metres.
const REGISTRATION_TAIL_M: f64 = 0.2;
/// After a base move the tool points this far back along the traced edge from where it left off,
/// metres, so the camera sees the traced end near the middle of its view.
const REACQUIRE_BEHIND_M: f64 = 0.08;
/// A motion along the edge is extended when less than this is left of it, seconds.
const EXTEND_BEFORE_END_S: f64 = 2.5;
/// How far ahead of the arm's clock a continuation is spliced, seconds: time for the
/// observation, the plan and the command to arrive ([`splice_lead_s`]): at most this...
const MAX_SPLICE_LEAD_S: f64 = 0.5;
/// ...but no more than the time the tool takes for this distance, metres: what the camera sees
/// ahead of the tool (about 0.1 m) must hold the lead, the running trajectory's stop ramp and
/// [`SPLICE_MARGIN_S`] at the tool's speed (at 0.1 m/s, 0.5 s of lead left no room)...
const SPLICE_LEAD_M: f64 = 0.03;
/// ...and never less than this, seconds (a loaded host takes about this long to plan).
const MIN_SPLICE_LEAD_S: f64 = 0.3;
/// A splice must come this long before the running trajectory's stop ramp begins, seconds.
const SPLICE_MARGIN_S: f64 = 0.1;
/// A continuation shorter than this is not worth splicing, metres.
const MIN_CONTINUATION_M: f64 = 0.03;
/// Over this length the continuation's path moves from the tool onto the newly seen edge, metres.
const JOIN_BLEND_M: f64 = 0.03;

/// A cell's mobile base: its settings, its latest state and its command publisher.
struct Base {
    settings: BaseSettings,
    state: watch::Receiver<Option<BaseState>>,
    commands: Publisher<BaseCommand>,
    next_move: AtomicU64,
}

struct Cell {
    bus: Bus,
    base: Option<Base>,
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

/// Why a running trace is being ended from outside.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Halt {
    /// The job was cancelled (`trace/cancel`).
    Cancelled,
    /// The kinematics service is shutting down (SIGTERM or Ctrl-C).
    ShutDown,
}

impl Halt {
    /// The trace's failure reason.
    fn reason(self) -> String {
        match self {
            Halt::Cancelled => "cancelled".into(),
            Halt::ShutDown => {
                "the kinematics service shut down (SIGTERM or Ctrl-C) mid-trace; the arm was stopped"
                    .into()
            }
        }
    }

    /// What the arm driver is told when it stops the arm.
    fn stop_reason(self) -> &'static str {
        match self {
            Halt::Cancelled => "job cancelled",
            Halt::ShutDown => "kinematics shutting down",
        }
    }
}

/// Ends a running trace from outside; `None` while it may run on.
type HaltSwitch = watch::Receiver<Option<Halt>>;

/// The job running on this cell, if any, and the switch that ends it.
type Running = Arc<Mutex<Option<(String, watch::Sender<Option<Halt>>)>>>;

/// After a shutdown request, how long the running trace has to stop the arm and publish its
/// result before the service exits anyway.
const SHUTDOWN_GRACE: Duration = Duration::from_secs(3);

/// Runs the service until the process is stopped; once it is up, `ready` learns where it listens.
pub async fn run(config_path: &Path, ready: &edgetrace_bus::ReadyFile) -> anyhow::Result<()> {
    let common = edgetrace_cell::load_common(config_path)?;
    let settings: TraceSettings = edgetrace_cell::section(config_path, "trace")?;
    settings.validate().map_err(anyhow::Error::msg)?;
    let robot = RobotModel::load(common.robot.source())?;
    let base_settings: Option<BaseSettings> = edgetrace_cell::section(config_path, "base")?;
    if let Some(s) = &base_settings {
        s.validate().map_err(anyhow::Error::msg)?;
    }
    let bus = Bus::open(&common.bus, &common.cell).await?;
    let _alive = bus.announce("kinematics").await?;
    ready.report(&bus, None).await?;
    let cell_id = common.cell.clone();
    let base = match base_settings {
        None => None,
        Some(settings) => {
            let states = bus
                .subscribe::<BaseState>(keys::base_state(&cell_id))
                .await?;
            let (tx, state) = watch::channel(None);
            tokio::spawn(async move {
                while let Ok(s) = states.recv().await {
                    tx.send_replace(Some(s));
                }
            });
            Some(Base {
                settings,
                state,
                commands: bus.publisher(keys::base_command(&cell_id)).await?,
                next_move: AtomicU64::new(1),
            })
        }
    };

    let states = bus.subscribe::<ArmState>(keys::arm_state(&cell_id)).await?;
    let (state_tx, arm_state) = watch::channel(None);
    tokio::spawn(async move {
        while let Ok(state) = states.recv().await {
            state_tx.send_replace(Some(state));
        }
    });
    let cell = Arc::new(Cell {
        bus: bus.clone(),
        base,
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
    let info = bus.queryable(keys::cell_info(&cell_id)).await?;
    let running: Running = Arc::new(Mutex::new(None));
    tracing::info!(cell = %cell_id, robot = %cell.robot.name, "kinematics running");
    let shutdown = Shutdown::on_signals()?;

    loop {
        tokio::select! {
            _ = shutdown.requested() => break,
            query = start.recv::<TraceStart>() => {
                let query = query.context("trace/start queryable")?;
                let reply = accept(&cell, &running, &results, query.request.clone()).await;
                query.reply(&reply).await?;
            }
            query = info.recv::<edgetrace_proto::v1::Header>() => {
                let query = query.context("cell/info queryable")?;
                let reply = cell_info(&cell).await;
                query.reply(&reply).await?;
            }
            query = cancel.recv::<TraceCancel>() => {
                let query = query.context("trace/cancel queryable")?;
                let guard = running.lock().await;
                let reply = match guard.as_ref() {
                    Some((job, switch)) if *job == query.request.job_id => {
                        switch.send_replace(Some(Halt::Cancelled));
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
    halt_running_trace(&cell, &running).await;
    bus.close().await;
    Ok(())
}

/// On shutdown: the running trace, if any, is ended — the arm stopped at once and the job's
/// result published saying the service shut down — within [`SHUTDOWN_GRACE`].
async fn halt_running_trace(cell: &Cell, running: &Running) {
    let job = running.lock().await.as_ref().map(|(job, switch)| {
        switch.send_replace(Some(Halt::ShutDown));
        job.clone()
    });
    let Some(job) = job else { return };
    tracing::warn!(%job, "shutting down mid-trace: stopping the arm");
    let stop = Command::Stop(Stop {
        reason: Halt::ShutDown.stop_reason().into(),
    });
    if let Err(e) = send(cell, stop).await {
        tracing::error!("stopping the arm on shutdown: {e}");
    }
    let deadline = Instant::now() + SHUTDOWN_GRACE;
    while running.lock().await.is_some() {
        if Instant::now() >= deadline {
            tracing::error!(%job, "the trace did not end within {SHUTDOWN_GRACE:?} of the shutdown");
            return;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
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
    let (switch, cancelled) = watch::channel(None);
    *guard = Some((request.job_id.clone(), switch));
    drop(guard);
    let (cell, running, results) = (cell.clone(), running.clone(), results.clone());
    // The trace runs in a task of its own, supervised: if it panics, the job still ends
    // (failed, saying so), the arm is stopped and the cell is freed for the next job.
    let job_id = request.job_id.clone();
    let traced = {
        let cell = cell.clone();
        tokio::spawn(async move {
            let region = match (&request.region_start_world, &request.region_end_world) {
                (Some(start), Some(end)) => Some(Region {
                    start: point_from_vec3(start),
                    end: point_from_vec3(end),
                }),
                _ => None,
            };
            trace(&cell, &request.job_id, &request.mode, region, cancelled).await
        })
    };
    tokio::spawn(async move {
        let result = match traced.await {
            Ok(result) => result,
            Err(e) => {
                let reason = format!("the trace task failed: {e}");
                tracing::error!(job = %job_id, "{reason}");
                let _ = send(
                    &cell,
                    Command::Stop(Stop {
                        reason: reason.clone(),
                    }),
                )
                .await;
                TraceResult {
                    header: Some(cell.header.now()),
                    job_id: job_id.clone(),
                    success: false,
                    reason,
                    ..Default::default()
                }
            }
        };
        if !result.success {
            tracing::warn!(job = %job_id, "trace failed: {}", result.reason);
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
    job: String,
    started: Instant,
    /// When progress was last published.
    last_report: Instant,
    /// The edge's length as far as it is known: traced so far and seen ahead, metres.
    known_length_m: f64,
    first_motion: Option<Instant>,
    /// When the tool first moved along the edge: detection and planning are done by then.
    edge_motion: Option<Instant>,
    /// The traced edge, world frame (through the base pose estimated when each was recorded).
    traced_world: Vec<Point3<f64>>,
    observations: u32,
    /// The best estimate of T_world_base: the fixed placement, or odometry with the corrections
    /// from re-acquiring the edge after each base move.
    t_world_base: Isometry3<f64>,
    /// Time the tool spent moving along the edge, and when it last stopped doing so (None after
    /// a base move, whose time does not count).
    edge_time: Duration,
    last_edge_end: Option<Instant>,
    /// Arm refusals for a limit when the trace started.
    violations_before: u64,
    base_moves: u32,
    /// The tool axis's angles at the arm states seen while moving along the edge.
    tool_axis: AxisAngles,
}

/// Commands the arm driver refused for a position, velocity or acceleration limit.
fn limit_refusals(state: &ArmState) -> u64 {
    state.rejected_position + state.rejected_velocity + state.rejected_acceleration
}

/// What the cell tells the fleet: its robot, T_world_base (the latest estimate for a mobile
/// base), the sphere edge points must lie in (world frame; the tool pointing as at the
/// observation pose), and how far a mobile base travels.
async fn cell_info(cell: &Cell) -> CellInfo {
    let t_world_base = match &cell.base {
        Some(_) => base_estimate(cell, &Correction::identity())
            .await
            .unwrap_or(cell.t_world_base),
        None => cell.t_world_base,
    };
    let tool_axis =
        cell.settings.observation_tool_pose.isometry().rotation * nalgebra::Vector3::z();
    let (centre, reach) = crate::region::edge_reach(
        &cell.robot,
        &cell.t_flange_tool,
        cell.settings.standoff_m,
        &tool_axis,
    );
    CellInfo {
        cell_id: cell.bus.cell().to_string(),
        robot_model: cell.robot.name.clone(),
        t_world_base: Some(pose_from_isometry(&t_world_base)),
        shoulder_world: Some(vec3_from_point(&(t_world_base * centre))),
        edge_reach_m: reach,
        mobile: cell.base.is_some(),
        travel_m: cell.base.as_ref().map_or(0.0, |b| {
            b.settings.max_move_m * f64::from(b.settings.max_moves)
        }),
    }
}

async fn trace(
    cell: &Cell,
    job: &str,
    mode: &str,
    region: Option<Region>,
    cancelled: HaltSwitch,
) -> TraceResult {
    let arm = cell.arm_state.borrow().clone();
    let mut progress = Progress {
        job: job.to_string(),
        started: Instant::now(),
        last_report: Instant::now(),
        known_length_m: 0.0,
        first_motion: None,
        edge_motion: None,
        traced_world: Vec::new(),
        observations: 0,
        t_world_base: cell.t_world_base,
        edge_time: Duration::ZERO,
        last_edge_end: None,
        violations_before: arm.as_ref().map_or(0, limit_refusals),
        base_moves: 0,
        tool_axis: AxisAngles::default(),
    };
    let outcome = match run_trace(cell, mode, region, &cancelled, &mut progress).await {
        // Halted from outside: that is why, whatever the step that noticed it said.
        Err(_) if cancelled.borrow().is_some() => {
            Err(cancelled.borrow().expect("checked").reason())
        }
        outcome => outcome,
    };
    let arm = cell.arm_state.borrow().clone();
    let rejected = arm.as_ref().map_or(0, |s| s.rejected_commands);
    let violations = arm.as_ref().map_or(0, |s| {
        limit_refusals(s).saturating_sub(progress.violations_before)
    });
    let elapsed = progress.started.elapsed().as_secs_f64();
    let edge_time = progress.edge_time.as_secs_f64();
    TraceResult {
        header: Some(cell.header.now()),
        job_id: job.to_string(),
        success: outcome.is_ok(),
        reason: outcome.err().unwrap_or_default(),
        traced_world: progress.traced_world.iter().map(vec3_from_point).collect(),
        t_world_base: Some(pose_from_isometry(&progress.t_world_base)),
        time_to_first_motion_s: progress
            .first_motion
            .map_or(0.0, |t| (t - progress.started).as_secs_f64()),
        time_to_edge_motion_s: progress
            .edge_motion
            .map_or(0.0, |t| (t - progress.started).as_secs_f64()),
        total_time_s: elapsed,
        observations: progress.observations,
        rejected_commands: rejected,
        limit_violations: violations,
        tool_speed_m_s: if edge_time > 0.0 {
            path::length(&progress.traced_world) / edge_time
        } else {
            0.0
        },
        base_moves: progress.base_moves,
        max_tool_tilt_deg: progress.tool_axis.largest_turn_deg(),
        mean_tool_axis_off_normal_deg: progress.tool_axis.mean_off_normal_deg(),
    }
}

async fn run_trace(
    cell: &Cell,
    mode: &str,
    region: Option<Region>,
    cancelled: &HaltSwitch,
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
    let mut correction = Correction::identity();
    if cell.base.is_some() {
        progress.t_world_base = base_estimate(cell, &correction).await?;
    }

    // 1. The observation pose, checked for reach before the arm moves at all.
    let t_base_tool = settings.observation_tool_pose.isometry();
    let look = t_base_tool * cell.t_flange_tool.inverse();
    edgetrace_robot::reach::check_reach(&cell.robot, &Point3::from(look.translation.vector))
        .map_err(|e| format!("observation pose is out of reach (eq. 1): {e}"))?;
    let q_look = edgetrace_robot::ik::solve(&cell.robot, &look, &q, &Default::default())
        .map_err(|e| format!("observation pose: {e}"))?;
    publish_progress(cell, "moving", progress, 0.0, "to the observation pose").await;
    let to_look = trajectory::joint_move(&cell.robot, &q, &q_look, settings.joint_speed_fraction);
    q = execute(cell, &to_look, cancelled, progress, &geometry).await?;

    // 2. Observe, trace a segment, observe again, until the edge ends in view. When the edge
    //    leaves the arm's reach, a mobile base moves and the edge is re-acquired.
    let mut here: Option<Point3<f64>> = None;
    let mut reacquire = false;
    let mut map: Option<EdgeMap> = None;
    for _ in 0..settings.max_segments {
        let observation = observe(cell, mode, clock::now_ns(), cancelled).await?;
        progress.observations += 1;
        tracing::info!(
            points = observation.points_base.len(),
            first = ?observation.pixels.first().map(|p| (p.u, p.v)),
            last = ?observation.pixels.last().map(|p| (p.u, p.v)),
            starts_at_border = observation.starts_at_border,
            ends_at_border = observation.ends_at_border,
            normals = observation.normals_base.len(),
            frame = observation.header.as_ref().map_or(0, |h| h.sequence),
            "observation"
        );
        let seen: Vec<Point3<f64>> = observation
            .points_base
            .iter()
            .map(point_from_vec3)
            .collect();
        let normals = observed_normals(&observation, &seen);
        let seen = path::resample(
            &path::smooth(&seen, SMOOTHING_HALF_WINDOW),
            settings.waypoint_spacing_m,
        );
        if seen.len() < 2 {
            return Err("the detector's edge has fewer than two points".into());
        }
        if reacquire {
            reacquire = false;
            here = reacquire_edge(cell, &seen, &mut correction, progress).await?;
            map = None; // the base frame has moved
        }
        let seen = match map.as_mut() {
            Some(m) => {
                m.fuse(&seen, &normals);
                m.points().to_vec()
            }
            None => map
                .insert(EdgeMap::new(&seen, &normals, settings.waypoint_spacing_m))
                .points()
                .to_vec(),
        };
        // A region: begin at its start (until something is traced), end at its end.
        let region_base = region.map(|r| r.transformed(&progress.t_world_base.inverse()));
        let (seen, ends_here) = match &region_base {
            Some(r) => {
                let clipped = r.clip(&seen, progress.traced_world.is_empty());
                (clipped.points, clipped.ends_here)
            }
            None => (seen, false),
        };
        let ends_at_border = observation.ends_at_border && !ends_here;
        if seen.len() < 2 {
            if ends_here && !progress.traced_world.is_empty() {
                let total = path::length(&progress.traced_world);
                publish_progress(cell, "finishing", progress, total, "region ended").await;
                return Ok(());
            }
            return Err("none of the region's edge is in view".into());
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
        let mut usable = if ends_at_border {
            remaining - settings.view_margin_m
        } else {
            remaining
        };
        if usable < settings.waypoint_spacing_m {
            if !ends_at_border || remaining < settings.waypoint_spacing_m {
                let total = path::length(&progress.traced_world);
                publish_progress(cell, "finishing", progress, total, "edge ended").await;
                return Ok(());
            }
            // Near the view's edge: step on to the end of what is seen so the camera sees further.
            usable = remaining;
        }
        let stretch = path::resample(
            &path::truncate(&ahead, usable.min(settings.segment_length_m)),
            settings.waypoint_spacing_m,
        );
        let traced = path::length(&progress.traced_world);
        // Eq. 1 and IK for every point of the stretch before it moves.
        let fixed_axis = geometry.tool_rotation * Vector3::z();
        let normal_at =
            |p: &Point3<f64>| settings.tool_normal(map.as_ref()?.normal_at(p), &fixed_axis);
        let speed = settings.tool_speed_m_s;
        let plan = match trajectory::along_edge_or_fixed(
            &geometry,
            &q,
            &stretch,
            &normal_at,
            &settings.turning(),
            speed,
        ) {
            Ok(plan) => plan,
            Err(e @ (PlanError::OutOfReach { .. } | PlanError::NoSolution { .. }))
                if cell.base.is_some() =>
            {
                let left_off = here.unwrap_or(stretch[0]);
                q = move_base(cell, &q, &q_look, &left_off, &e, cancelled, progress).await?;
                reacquire = true;
                continue;
            }
            Err(e) if progress.traced_world.is_empty() => {
                return Err(format!(
                    "the edge was found out of reach before any motion along it (eq. 1 and IK \
                     checked from the observation pose; this cell has no mobile base): {e}"
                ));
            }
            Err(e) => return Err(e.to_string()),
        };
        let observed = |p: &Point3<f64>| normals.near(p);
        let (turn, off) = trajectory::tool_axis_angles(&geometry, &plan.points, &observed);
        tracing::info!(
            turn_deg = turn,
            off_observed_deg = off,
            "tool axis along the stretch"
        );
        progress.known_length_m = traced + remaining;
        let known = progress.known_length_m;
        publish_progress(cell, "moving", progress, known, "tracing").await;
        let approach =
            trajectory::joint_move(&cell.robot, &q, &plan.start, settings.joint_speed_fraction);
        q = execute(cell, &approach, cancelled, progress, &geometry).await?;
        progress.edge_motion.get_or_insert_with(Instant::now);
        let mut cut_short = plan.cut_short.clone();
        if !plan.points.is_empty() {
            let begun = Instant::now();
            if let Some(end) = progress.last_edge_end {
                progress.edge_time += begun - end;
            }
            let along = Along {
                mode: mode.to_string(),
                cruise_m_s: plan.cruise_m_s,
                cut_short: plan.cut_short.clone(),
                map: map.take().expect("a map exists once an edge is seen"),
                region: region_base,
            };
            let end = follow(
                cell,
                plan.start.clone(),
                plan.points,
                Some(along),
                cancelled,
                progress,
                &geometry,
            )
            .await?;
            q = end.joints;
            cut_short = end.cut_short;
            map = end.map;
            progress.edge_time += begun.elapsed();
            progress.last_edge_end = Some(Instant::now());
        }
        here = geometry.edge_point_at(&q);
        if let Some(reason) = cut_short {
            let traced = path::length(&progress.traced_world);
            match (&cell.base, here) {
                (Some(_), Some(left_off)) => {
                    q = move_base(cell, &q, &q_look, &left_off, &reason, cancelled, progress)
                        .await?;
                    reacquire = true;
                }
                _ => return Err(format!("stopped after {:.0} mm: {reason}", traced * 1e3)),
            }
        }
    }
    Err(format!(
        "the edge did not end within {} segments",
        settings.max_segments
    ))
}

/// T_world_base from the base's odometry and the corrections so far.
async fn base_estimate(cell: &Cell, correction: &Correction) -> Result<Isometry3<f64>, String> {
    let base = cell.base.as_ref().ok_or("this cell has no mobile base")?;
    let mut state = base.state.clone();
    let found = tokio::time::timeout(Duration::from_secs(5), state.wait_for(|s| s.is_some()))
        .await
        .map_err(|_| "no base state from the base driver within 5 s".to_string())?
        .map_err(|_| "base state channel closed".to_string())?;
    let odometry = found
        .as_ref()
        .and_then(|s| s.odometry.as_ref())
        .ok_or("base state without odometry")?;
    let pose = Pose2 {
        x: odometry.x,
        y: odometry.y,
        theta: odometry.theta,
    };
    Ok(correction * pose.isometry(cell.t_world_base.translation.z))
}

/// Drives the base so that `left_off` (base frame) lands where the arm has most of its reach
/// ahead, with the tool pointing at where it will be, and waits for the base to arrive.
#[allow(clippy::too_many_arguments)]
async fn move_base(
    cell: &Cell,
    q: &[f64],
    q_look: &[f64],
    left_off: &Point3<f64>,
    why: &PlanError,
    cancelled: &HaltSwitch,
    progress: &mut Progress,
) -> Result<Vec<f64>, String> {
    let base = cell.base.as_ref().ok_or("this cell has no mobile base")?;
    if progress.base_moves >= base.settings.max_moves {
        return Err(format!(
            "the edge is still out of reach after {} base moves: {why}",
            progress.base_moves
        ));
    }
    progress.last_edge_end = None;
    let traced = path::length(&progress.traced_world);
    tracing::info!(%why, "moving the base along the workpiece");
    let known = traced + cell.settings.segment_length_m;
    publish_progress(cell, "moving", progress, known, "moving the base").await;
    let geometry = ToolGeometry {
        robot: &cell.robot,
        t_flange_tool: cell.t_flange_tool,
        tool_rotation: cell.settings.observation_tool_pose.isometry().rotation,
        standoff_m: cell.settings.standoff_m,
    };
    // Point the tool at where the traced edge a little before the left-off point will be after
    // the move: the camera then sees the traced end near the middle of its view, as it saw the
    // edge just ahead of the tool while tracing it (the detector's depth bias varies across the
    // image, and the match should not pick that up as odometry error).
    let [x, y] = base.settings.reacquire_at_xy;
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
    let to_target =
        trajectory::joint_move(&cell.robot, q, &target, cell.settings.joint_speed_fraction);
    let q = execute(cell, &to_target, cancelled, progress, &geometry).await?;
    let state = base.state.borrow().clone().ok_or("no base state")?;
    let odometry = state.odometry.ok_or("base state without odometry")?;
    let goal = mobile::base_goal(
        &Pose2 {
            x: odometry.x,
            y: odometry.y,
            theta: odometry.theta,
        },
        left_off,
        base.settings.reacquire_at_xy,
    );
    let id = base.next_move.fetch_add(1, Ordering::Relaxed);
    let distance = (goal.x - odometry.x).hypot(goal.y - odometry.y);
    base.commands
        .put(&BaseCommand {
            header: Some(cell.header.now()),
            move_id: id,
            goal: Some(PlanarPose {
                x: goal.x,
                y: goal.y,
                theta: goal.theta,
            }),
        })
        .await
        .map_err(|e| e.to_string())?;
    let limit = Duration::from_secs_f64(
        10.0 + 2.0 * distance / base.settings.max_speed_m_s
            + 2.0 * base.settings.max_speed_m_s / base.settings.max_acceleration_m_s2,
    );
    let mut states = base.state.clone();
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
    .map_err(|_| {
        format!(
            "base move {id} did not finish within {:.0} s",
            limit.as_secs_f64()
        )
    })?
    .map_err(|_| "base state channel closed".to_string())?
    .clone()
    .ok_or("no base state")?;
    if arrived.rejected_move_id == id {
        return Err(format!("base: {}", arrived.message));
    }
    if let Some(halt) = *cancelled.borrow() {
        return Err(halt.reason());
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
async fn reacquire_edge(
    cell: &Cell,
    seen: &[Point3<f64>],
    correction: &mut Correction,
    progress: &mut Progress,
) -> Result<Option<Point3<f64>>, String> {
    let estimate = base_estimate(cell, correction).await?;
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
    progress.t_world_base = base_estimate(cell, correction).await?;
    Ok(Some(progress.t_world_base.inverse() * end))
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

/// The detector's surface normals at the observed edge points `seen` (none if it sent none).
fn observed_normals(observation: &EdgeObservation, seen: &[Point3<f64>]) -> SurfaceNormals {
    let normals: Vec<Vector3<f64>> = observation
        .normals_base
        .iter()
        .map(|n| point_from_vec3(n).coords)
        .collect();
    SurfaceNormals::new(seen, &normals)
}

/// The first edge observation by `method` of a frame captured after `after_ns`.
async fn observe(
    cell: &Cell,
    method: &str,
    after_ns: u64,
    cancelled: &HaltSwitch,
) -> Result<EdgeObservation, String> {
    let deadline = Instant::now() + OBSERVATION_TIMEOUT;
    let mut errors = Vec::new();
    loop {
        if let Some(halt) = *cancelled.borrow() {
            return Err(halt.reason());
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

/// A trajectory the arm runs, as the commander knows it.
#[derive(Clone)]
struct InMotion {
    id: u64,
    /// Joints at time 0 of its clock, and its points on that clock.
    start: Vec<f64>,
    points: trajectory::Timed,
}

/// What a motion along the edge needs beyond its trajectory, to record the trace and to extend
/// the motion while it runs.
#[derive(Clone)]
struct Along {
    mode: String,
    /// The tool speed held along the edge, m/s.
    cruise_m_s: f64,
    /// Why the latest plan stops before the edge does (reach), if it does: it is not extended.
    cut_short: Option<PlanError>,
    /// The edge seen so far from this base pose; each observation while moving is fused in.
    map: EdgeMap,
    /// The region the trace is limited to, base frame, if it is.
    region: Option<Region>,
}

/// A continuation spliced onto the running trajectory.
struct Extension {
    running: InMotion,
    along: Along,
    /// The edge seen ahead of the splice point, metres.
    seen_ahead_m: f64,
}

/// How a motion along the edge ended: the joints, why it stopped short, if it did, and the edge
/// map with the observations made on the way.
struct AlongEnd {
    joints: Vec<f64>,
    cut_short: Option<PlanError>,
    map: Option<EdgeMap>,
}

/// Sends a joint move and follows it to its end, keeping the driver's watchdog fed.
async fn execute(
    cell: &Cell,
    points: &[(f64, Vec<f64>)],
    cancelled: &HaltSwitch,
    progress: &mut Progress,
    geometry: &ToolGeometry<'_>,
) -> Result<Vec<f64>, String> {
    let start = current_joints(cell).await?;
    follow(
        cell,
        start,
        points.to_vec(),
        None,
        cancelled,
        progress,
        geometry,
    )
    .await
    .map(|end| end.joints)
}

/// Sends a trajectory and follows it to its end, keeping the driver's watchdog fed. Along the
/// edge (`along`), it records the edge points the tool passes and, before the running trajectory
/// ends, observes ahead and splices the continuation onto it, so the tool keeps its speed from
/// one stretch to the next.
async fn follow(
    cell: &Cell,
    start: Vec<f64>,
    points: trajectory::Timed,
    mut along: Option<Along>,
    cancelled: &HaltSwitch,
    progress: &mut Progress,
    geometry: &ToolGeometry<'_>,
) -> Result<AlongEnd, String> {
    let id = cell.next_trajectory.fetch_add(1, Ordering::Relaxed);
    send(
        cell,
        Command::Trajectory(JointTrajectory {
            trajectory_id: id,
            points: edgetrace_proto::trajectory_points(&points),
            continues_trajectory_id: 0,
            splice_at_s: 0.0,
        }),
    )
    .await?;
    progress.first_motion.get_or_insert_with(Instant::now);
    let mut running = InMotion { id, start, points };
    // The trajectory a splice was sent for, until the driver shows it took the splice.
    let mut superseded: Option<(InMotion, Option<Along>)> = None;
    let mut tried = 0;
    let mut extension: std::pin::Pin<
        Box<dyn std::future::Future<Output = Result<Option<Extension>, String>> + Send + '_>,
    > = Box::pin(std::future::pending());
    let mut extending = false;
    let end_of = |r: &InMotion| r.points.last().map_or(0.0, |p| p.0);
    let mut deadline = Instant::now() + Duration::from_secs_f64(end_of(&running) + 5.0);
    let mut states = cell.arm_state.clone();
    let mut cancel = cancelled.clone();
    let mut keep_alive = tokio::time::interval(KEEP_ALIVE_PERIOD);
    loop {
        tokio::select! {
            changed = states.changed() => {
                changed.map_err(|_| "arm state channel closed".to_string())?;
                let Some(state) = states.borrow_and_update().clone() else { continue };
                if state.trajectory_id == running.id {
                    superseded = None;
                } else if superseded.as_ref().is_none_or(|(r, _)| r.id != state.trajectory_id) {
                    continue;
                }
                let status = ArmStatus::try_from(state.status).unwrap_or(ArmStatus::Unspecified);
                if let Some(a) = &along
                    && matches!(status, ArmStatus::Moving | ArmStatus::Idle)
                    && let Some((axis, p)) = trajectory::tool_axis_at(geometry, &state.positions)
                {
                    let fixed = geometry.tool_rotation * Vector3::z();
                    progress.tool_axis.record(&axis, &fixed, a.map.normal_at(&p).as_ref());
                    let p = progress.t_world_base * p;
                    let far_enough = progress
                        .traced_world
                        .last()
                        .is_none_or(|last| (p - last).norm() >= MIN_RECORD_SPACING_M);
                    if far_enough {
                        progress.traced_world.push(p);
                    }
                    if progress.last_report.elapsed() >= PROGRESS_PERIOD {
                        let known = progress.known_length_m;
                        publish_progress(cell, "moving", progress, known, "tracing").await;
                    }
                }
                match status {
                    ArmStatus::Idle => {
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
                    ArmStatus::Fault | ArmStatus::Watchdog | ArmStatus::Stopped => {
                        return Err(format!("arm: {}", state.message));
                    }
                    _ => {}
                }
                let left = end_of(&running) - state.trajectory_time_s;
                if let Some(a) = &along
                    && !extending
                    && superseded.is_none()
                    && tried != running.id
                    && state.trajectory_id == running.id
                    && a.cut_short.is_none()
                    && left < EXTEND_BEFORE_END_S
                {
                    tried = running.id;
                    extending = true;
                    extension = Box::pin(extend(
                        cell,
                        geometry,
                        running.clone(),
                        a.clone(),
                        cancelled.clone(),
                    ));
                }
            }
            result = &mut extension, if extending => {
                extending = false;
                match result {
                    Ok(Some(next)) => {
                        progress.observations += 1;
                        progress.known_length_m = path::length(&progress.traced_world)
                            + next.along.cruise_m_s * splice_lead_s(next.along.cruise_m_s)
                            + next.seen_ahead_m;
                        deadline = Instant::now() + Duration::from_secs_f64(end_of(&next.running) + 5.0);
                        let old = std::mem::replace(&mut running, next.running);
                        let old_along = along.replace(next.along);
                        superseded = Some((old, old_along));
                    }
                    // Nothing new in view yet: try again on the next frame while there is time.
                    Ok(None) => tried = 0,
                    Err(e) => tracing::warn!("no continuation: {e}; the stretch ends"),
                }
            }
            _ = keep_alive.tick() => {
                send(cell, Command::KeepAlive(KeepAlive { trajectory_id: running.id })).await?;
                if let Some((old, _)) = &superseded {
                    send(cell, Command::KeepAlive(KeepAlive { trajectory_id: old.id })).await?;
                }
            }
            Ok(()) = cancel.changed() => {
                let Some(halt) = *cancel.borrow_and_update() else { continue };
                send(cell, Command::Stop(Stop { reason: halt.stop_reason().into() })).await?;
                return Err(halt.reason());
            }
            _ = tokio::time::sleep_until(deadline.into()) => {
                send(cell, Command::Stop(Stop { reason: "motion overran".into() })).await?;
                return Err(format!("trajectory {} did not finish in time", running.id));
            }
        }
    }
}

/// How far ahead of the arm's clock a continuation at `speed` (m/s) is spliced, seconds.
fn splice_lead_s(speed: f64) -> f64 {
    (SPLICE_LEAD_M / speed).clamp(MIN_SPLICE_LEAD_S, MAX_SPLICE_LEAD_S)
}

/// Observes ahead while the tool moves and splices the next stretch onto `running`
/// [`splice_lead_s`] ahead of the arm; `None` when there is nothing to continue with (the edge
/// ends, the view is lost, the continuation would break a limit), so the running stretch ends.
async fn extend(
    cell: &Cell,
    geometry: &ToolGeometry<'_>,
    running: InMotion,
    along: Along,
    cancelled: HaltSwitch,
) -> Result<Option<Extension>, String> {
    let settings = &cell.settings;
    let started = Instant::now();
    let observation = observe(cell, &along.mode, clock::now_ns(), &cancelled).await?;
    let seen: Vec<Point3<f64>> = observation
        .points_base
        .iter()
        .map(point_from_vec3)
        .collect();
    let normals = observed_normals(&observation, &seen);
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
    let t_now = cell
        .arm_state
        .borrow()
        .as_ref()
        .filter(|s| s.trajectory_id == running.id)
        .map(|s| s.trajectory_time_s);
    let (Some(t_now), true) = (t_now, seen.len() >= 2) else {
        return Ok(None);
    };
    let at = t_now + splice_lead_s(along.cruise_m_s);
    let stop_ramp_s = along.cruise_m_s / trajectory::tool_acceleration(along.cruise_m_s);
    let Some((end_s, end_q)) = running.points.last() else {
        return Ok(None);
    };
    if at > end_s - stop_ramp_s - SPLICE_MARGIN_S {
        return Ok(None);
    }
    let (q_at, v_at, interval_s) = trajectory::state_at(&running.start, &running.points, at);
    let here = geometry
        .edge_point_at(&q_at)
        .ok_or("no forward kinematics at the splice")?;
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
    let ahead = trajectory::join_path(&ahead, &here, JOIN_BLEND_M);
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
    let start = trajectory::StartState {
        positions: &q_at,
        velocities: &v_at,
        interval_s,
    };
    let fixed_axis = geometry.tool_rotation * Vector3::z();
    let normal_at = |p: &Point3<f64>| settings.tool_normal(map.normal_at(p), &fixed_axis);
    let speed = along.cruise_m_s;
    let plan = match trajectory::continue_along_edge_or_fixed(
        geometry,
        start,
        &stretch,
        &normal_at,
        &settings.turning(),
        speed,
    ) {
        Ok(plan) => plan,
        Err(e) => {
            tracing::info!("the stretch ends without a continuation: {e}");
            return Ok(None);
        }
    };
    let id = cell.next_trajectory.fetch_add(1, Ordering::Relaxed);
    send_planned(
        cell,
        Command::Trajectory(JointTrajectory {
            trajectory_id: id,
            points: edgetrace_proto::trajectory_points(&plan.points),
            continues_trajectory_id: running.id,
            splice_at_s: at,
        }),
        captured_ns(&observation),
    )
    .await?;
    let mut points: trajectory::Timed = running
        .points
        .iter()
        .filter(|p| p.0 < at)
        .cloned()
        .collect();
    points.push((at, q_at));
    points.extend(plan.points.iter().map(|(t, q)| (at + t, q.clone())));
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
            cut_short: plan.cut_short,
            map,
            ..along
        },
        seen_ahead_m: remaining,
    }))
}

async fn send(cell: &Cell, command: Command) -> Result<(), String> {
    send_planned(cell, command, clock::now_ns()).await
}

/// Sends a command planned from the frame captured at `captured_ns`: its header carries that
/// stamp (the data it was made from), so the frame-to-command latency can be measured.
async fn send_planned(cell: &Cell, command: Command, captured_ns: u64) -> Result<(), String> {
    cell.commands
        .put(&ArmCommand {
            header: Some(cell.header.next(captured_ns)),
            command: Some(command),
        })
        .await
        .map_err(|e| e.to_string())
}

/// The capture stamp of the frame an observation was made from.
fn captured_ns(observation: &EdgeObservation) -> u64 {
    observation.header.as_ref().map_or(0, |h| h.stamp_ns)
}

/// Publishes the trace's progress: what is traced of the `known_length` (metres) so far.
async fn publish_progress(
    cell: &Cell,
    phase: &str,
    progress: &mut Progress,
    known_length: f64,
    message: &str,
) {
    let traced = path::length(&progress.traced_world);
    let fraction = if known_length > 0.0 {
        (traced / known_length).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let message = TraceProgress {
        header: Some(cell.header.now()),
        job_id: progress.job.clone(),
        phase: phase.to_string(),
        traced_length_m: traced,
        fraction: if phase == "finishing" { 1.0 } else { fraction },
        observations: progress.observations,
        message: message.to_string(),
    };
    progress.last_report = Instant::now();
    if let Err(e) = cell.progress.put(&message).await {
        tracing::warn!("publishing progress: {e}");
    }
}
