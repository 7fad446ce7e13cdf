//! Unit tests of the trace loop against a scripted in-process cell: an arm that runs the
//! trajectories it is sent (splices, stops, a fault when told to), a detector that sees a
//! straight edge from wherever the tool points, and outputs collected in memory. No bus.

use crate::error::Halt;
use crate::link::{CellLink, OutputError, OutputFuture, Outputs};
use crate::tracer::{self, Tracer};
use edgetrace_arm_client::ArmClient;
use edgetrace_bus::Header;
use edgetrace_planning::plan::TraceSettings;
use edgetrace_proto::v1::{
    Ack, ArmCommand, ArmState, ArmStatus, BaseCommand, EdgeObservation, TraceMode, TraceProgress,
    TraceResult, arm_command::Command,
};
use edgetrace_proto::{point_from_vec3, timed_points, vec3_from_point};
use edgetrace_robot::robot::RobotModel;
use edgetrace_robot::trajectory::{Timed, state_at};
use nalgebra::{Isometry3, Point3};
use parking_lot::Mutex;
use std::sync::Arc;
use std::sync::atomic::AtomicU64;
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, watch};

/// The straight edge the detector sees, base frame: 0.15 m in the plane the observation pose's
/// tool points at.
const EDGE_START: [f64; 3] = [0.50, 0.13, 0.22];
const EDGE_END: [f64; 3] = [0.50, -0.02, 0.22];
/// What the camera sees of the edge around the point the tool points at, metres along it.
const VIEW_BEHIND_M: f64 = 0.03;
const VIEW_AHEAD_M: f64 = 0.12;
/// How often the scripted arm reports its state and the scripted detector an observation.
const ARM_PERIOD: Duration = Duration::from_millis(10);
const DETECTOR_PERIOD: Duration = Duration::from_millis(30);

/// How the scripted cell misbehaves.
#[derive(Clone, Default)]
struct Script {
    /// The detector says nothing at all.
    silent_detector: bool,
    /// The arm faults with this message once it has moved along the edge this long, seconds.
    fault_on_edge_after_s: Option<(f64, &'static str)>,
}

/// The trajectory the scripted arm runs: its clock started at `began`.
struct Run {
    id: u64,
    start: Vec<f64>,
    points: Timed,
    began: Instant,
    along_edge: bool,
}

/// What the scripted cell saw of the tracer.
#[derive(Default)]
struct Seen {
    commands: Vec<ArmCommand>,
    progress: Vec<TraceProgress>,
}

struct Collect(Arc<Mutex<Seen>>);

impl Outputs for Collect {
    fn progress(&self, progress: TraceProgress) -> OutputFuture<'_, ()> {
        self.0.lock().progress.push(progress);
        Box::pin(std::future::ready(Ok(())))
    }

    fn detector_method(&self, _: TraceMode) -> OutputFuture<'_, Ack> {
        Box::pin(std::future::ready(Ok(Ack {
            accepted: true,
            reason: String::new(),
        })))
    }

    fn base_command(&self, _: BaseCommand) -> OutputFuture<'_, ()> {
        Box::pin(std::future::ready(Err(OutputError::NoBase)))
    }
}

fn edge_point(s: f64) -> Point3<f64> {
    let (a, b) = (Point3::from(EDGE_START), Point3::from(EDGE_END));
    a + (b - a).normalize() * s
}

fn edge_length() -> f64 {
    (Point3::from(EDGE_END) - Point3::from(EDGE_START)).norm()
}

/// Distance of `p` from the edge, metres.
fn off_edge(p: &Point3<f64>) -> f64 {
    let a = Point3::from(EDGE_START);
    let d = (Point3::from(EDGE_END) - a).normalize();
    (p - edge_point((p - a).dot(&d).clamp(0.0, edge_length()))).norm()
}

/// The scripted arm: runs trajectories by linear interpolation on their clock (a continuation
/// replaces the tail from its splice time on), stops on Stop, faults when scripted to.
async fn arm(
    robot: RobotModel,
    mut commands: mpsc::UnboundedReceiver<ArmCommand>,
    states: watch::Sender<Option<ArmState>>,
    script: Script,
    seen: Arc<Mutex<Seen>>,
) {
    let header = Header::new("scripted");
    let mut joints = robot.home();
    let mut run: Option<Run> = None;
    let (mut status, mut message, mut id) = (ArmStatus::Idle, String::new(), 0);
    let mut tick = tokio::time::interval(ARM_PERIOD);
    loop {
        tick.tick().await;
        while let Ok(command) = commands.try_recv() {
            seen.lock().commands.push(command.clone());
            match command.command {
                Some(Command::Trajectory(t)) if t.continues_trajectory_id == 0 => {
                    run = Some(Run {
                        id: t.trajectory_id,
                        start: joints.clone(),
                        points: timed_points(t.points),
                        began: Instant::now(),
                        along_edge: run.as_ref().is_some_and(|r| r.along_edge)
                            || off_edge(&tool_point(&robot, &joints)) < 1e-3,
                    });
                    (status, id) = (ArmStatus::Moving, t.trajectory_id);
                }
                Some(Command::Trajectory(t)) => {
                    if let Some(r) = run.as_mut()
                        && r.id == t.continues_trajectory_id
                        && r.began.elapsed().as_secs_f64() < t.splice_at_s
                    {
                        let at = t.splice_at_s;
                        let (q_at, _, _) = state_at(&r.start, &r.points, at);
                        r.points.retain(|p| p.0 < at);
                        r.points.push((at, q_at));
                        r.points
                            .extend(timed_points(t.points).into_iter().map(|(s, q)| (at + s, q)));
                        r.id = t.trajectory_id;
                        id = t.trajectory_id;
                    }
                }
                Some(Command::Stop(s)) => {
                    run = None;
                    (status, message) = (ArmStatus::Stopped, s.reason);
                }
                _ => {}
            }
        }
        let mut time = 0.0;
        if let Some(r) = &run {
            time = r.began.elapsed().as_secs_f64();
            joints = state_at(&r.start, &r.points, time).0;
            let end = r.points.last().map_or(0.0, |p| p.0);
            if let Some((after, fault)) = script.fault_on_edge_after_s
                && r.along_edge
                && time > after
            {
                (status, message) = (ArmStatus::Fault, fault.to_string());
                run = None;
            } else if time >= end {
                status = ArmStatus::Idle;
                run = None;
            }
        }
        states.send_replace(Some(ArmState {
            header: Some(header.now()),
            positions: joints.clone(),
            velocities: vec![0.0; joints.len()],
            status: status as i32,
            trajectory_id: id,
            message: message.clone(),
            trajectory_time_s: time,
            ..Default::default()
        }));
    }
}

/// The edge point the tool points at with joints `q` (the default tool, at the stand-off).
fn tool_point(robot: &RobotModel, q: &[f64]) -> Point3<f64> {
    let settings = TraceSettings::default();
    let t_base_tool = robot.forward(q).unwrap() * tool();
    let axis = t_base_tool.rotation * nalgebra::Vector3::z();
    Point3::from(t_base_tool.translation.vector) + axis * settings.standoff_m
}

fn tool() -> Isometry3<f64> {
    Isometry3::translation(0.0, 0.0, 0.10)
}

/// The scripted detector: the stretch of the edge around where the tool points (from the
/// edge's start while the tool points off it), every few frames, stamped now.
async fn detector(
    robot: RobotModel,
    arm: watch::Receiver<Option<ArmState>>,
    edges: watch::Sender<Option<EdgeObservation>>,
) {
    let header = Header::new("scripted");
    let length = edge_length();
    let mut tick = tokio::time::interval(DETECTOR_PERIOD);
    loop {
        tick.tick().await;
        let Some(q) = arm.borrow().as_ref().map(|s| s.positions.clone()) else {
            continue;
        };
        let p = tool_point(&robot, &q);
        let d = (Point3::from(EDGE_END) - Point3::from(EDGE_START)).normalize();
        let s = if off_edge(&p) < 5e-3 {
            (p - Point3::from(EDGE_START)).dot(&d).clamp(0.0, length)
        } else {
            0.0
        };
        let (from, to) = ((s - VIEW_BEHIND_M).max(0.0), (s + VIEW_AHEAD_M).min(length));
        let n = ((to - from) / 0.002).ceil() as usize;
        let points = (0..=n)
            .map(|i| vec3_from_point(&edge_point(from + (to - from) * i as f64 / n as f64)))
            .collect();
        edges.send_replace(Some(EdgeObservation {
            header: Some(header.now()),
            method: TraceMode::Acute as i32,
            points_base: points,
            starts_at_border: from > 0.0,
            ends_at_border: to < length,
            ..Default::default()
        }));
    }
}

/// A scripted cell with a tracer on it; its tasks end with the test's runtime.
fn cell(script: Script) -> (Arc<Tracer>, Arc<Mutex<Seen>>) {
    let robot = RobotModel::mover6();
    let (commands, arm_commands) = mpsc::unbounded_channel();
    let (states, arm_states) = watch::channel(None);
    let (edges_tx, edges) = watch::channel(None);
    let seen = Arc::new(Mutex::new(Seen::default()));
    tokio::spawn(arm(
        robot.clone(),
        arm_commands,
        states,
        script.clone(),
        seen.clone(),
    ));
    if !script.silent_detector {
        tokio::spawn(detector(robot.clone(), arm_states.clone(), edges_tx));
    } else {
        // Open, but silent.
        tokio::spawn(async move {
            let _open = edges_tx;
            std::future::pending::<()>().await
        });
    }
    let settings = TraceSettings {
        tool_speed_m_s: 0.05,
        ..TraceSettings::default()
    };
    let tracer = Tracer {
        link: CellLink {
            arm: ArmClient::new(Arc::new(commands), arm_states, Header::new("scripted")),
            edges,
            base_state: None,
            outputs: Arc::new(Collect(seen.clone())),
        },
        robot,
        settings,
        base: None,
        t_world_base: Isometry3::identity(),
        t_flange_tool: tool(),
        header: Header::new("scripted"),
        next_base_move: AtomicU64::new(1),
    };
    (Arc::new(tracer), seen)
}

/// Runs a trace on `tracer`; `halt` ends it from outside.
async fn trace(tracer: &Tracer, halt: watch::Receiver<Option<Halt>>) -> TraceResult {
    tokio::time::timeout(
        Duration::from_secs(60),
        tracer::trace(tracer, "job-1", TraceMode::Acute, None, halt),
    )
    .await
    .expect("the trace did not end within 60 s")
}

/// Waits until the tracer has reported at least `metres` traced.
async fn traced_at_least(seen: &Mutex<Seen>, metres: f64) {
    let deadline = Instant::now() + Duration::from_secs(30);
    while !seen
        .lock()
        .progress
        .iter()
        .any(|p| p.traced_length_m >= metres)
    {
        assert!(Instant::now() < deadline, "nothing traced within 30 s");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

fn last_state_status(tracer: &Tracer) -> ArmStatus {
    let state = tracer.link.arm.latest().unwrap();
    ArmStatus::try_from(state.status).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_trace_follows_a_scripted_straight_edge_to_its_end() {
    let (tracer, seen) = cell(Script::default());
    let (_switch, halt) = watch::channel(None);
    let result = trace(&tracer, halt).await;
    assert!(result.success, "{}", result.reason);
    let traced: Vec<Point3<f64>> = result.traced_world.iter().map(point_from_vec3).collect();
    let worst = traced.iter().map(off_edge).fold(0.0, f64::max);
    assert!(
        worst < 1e-3,
        "a traced point is {:.2} mm off the edge",
        worst * 1e3
    );
    let end = traced.last().expect("points traced");
    assert!(
        (end - Point3::from(EDGE_END)).norm() < 0.01,
        "the trace ended {:.1} mm short of the edge's end",
        (end - Point3::from(EDGE_END)).norm() * 1e3
    );
    assert!(result.observations >= 2);
    // Kept alive at 20 Hz or more while it moved: count the keep-alives against the time moving.
    let seen = seen.lock();
    let keep_alives = seen
        .commands
        .iter()
        .filter(|c| matches!(c.command, Some(Command::KeepAlive(_))))
        .count();
    let moving_s = result.total_time_s - result.time_to_first_motion_s;
    assert!(
        keep_alives as f64 >= 0.8 * 20.0 * moving_s,
        "{keep_alives} keep-alives in {moving_s:.1} s"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn no_observation_fails_the_trace_naming_the_detector() {
    let (tracer, _) = cell(Script {
        silent_detector: true,
        ..Script::default()
    });
    let (_switch, halt) = watch::channel(None);
    let result = trace(&tracer, halt).await;
    assert!(!result.success);
    assert!(
        result
            .reason
            .contains("no edge observation from the detector"),
        "{}",
        result.reason
    );
    assert!(result.traced_world.is_empty());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_arm_fault_mid_trace_fails_it_naming_the_fault() {
    let (tracer, _) = cell(Script {
        fault_on_edge_after_s: Some((0.5, "joint 3: motor over temperature")),
        ..Script::default()
    });
    let (_switch, halt) = watch::channel(None);
    let result = trace(&tracer, halt).await;
    assert!(!result.success);
    assert!(
        result.reason.contains("joint 3: motor over temperature"),
        "{}",
        result.reason
    );
    assert!(!result.traced_world.is_empty(), "it faulted along the edge");
    assert_eq!(last_state_status(&tracer), ArmStatus::Fault);
}

/// Halts a trace once it is along the edge; the arm is stopped and the job ends saying why.
async fn halted_mid_trace(halt_with: Halt, reason: &str) {
    let (tracer, seen) = cell(Script::default());
    let (switch, halt) = watch::channel(None);
    let running = {
        let tracer = tracer.clone();
        tokio::spawn(async move { trace(&tracer, halt).await })
    };
    traced_at_least(&seen, 0.02).await;
    switch.send_replace(Some(halt_with));
    let result = running.await.unwrap();
    assert!(!result.success);
    assert!(result.reason.contains(reason), "{}", result.reason);
    // The arm has stopped where it was, not run to the stretch's end.
    let deadline = Instant::now() + Duration::from_secs(2);
    while last_state_status(&tracer) != ArmStatus::Stopped {
        assert!(Instant::now() < deadline, "the arm did not stop");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let stops = seen
        .lock()
        .commands
        .iter()
        .filter(|c| matches!(c.command, Some(Command::Stop(_))))
        .count();
    assert_eq!(stops, 1, "the arm is told to stop once");
    let traced = result.traced_world.last().map(point_from_vec3).unwrap();
    assert!((traced - Point3::from(EDGE_END)).norm() > 0.02);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_cancelled_trace_ends_cancelled_with_the_arm_stopped() {
    halted_mid_trace(Halt::Cancelled, "cancelled").await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_service_going_away_mid_trace_ends_it_naming_the_service() {
    halted_mid_trace(Halt::Gone("detector".into()), "the detector went away").await;
}
