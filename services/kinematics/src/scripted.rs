//! A scripted in-process cell for the tracer's unit tests: an arm that runs the trajectories it
//! is sent (splices, stops, a fault when told to), a detector that sees a straight edge from
//! wherever the tool points, and outputs collected in memory. No bus.

use crate::context::TraceContext;
use crate::link::{CellLink, OutputError, OutputFuture, Outputs};
use edgetrace_arm_client::ArmClient;
use edgetrace_bus::Header;
use edgetrace_planning::plan::TraceSettings;
use edgetrace_proto::v1::{
    Ack, ArmCommand, ArmState, ArmStatus, BaseCommand, EdgeObservation, TraceMode, TraceProgress,
    arm_command::Command,
};
use edgetrace_proto::{timed_points, vec3_from_point};
use edgetrace_robot::robot::RobotModel;
use edgetrace_robot::trajectory::{Timed, state_at};
use nalgebra::{Isometry3, Point3};
use parking_lot::Mutex;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, watch};

/// The straight edge the detector sees, base frame: 0.15 m in the plane the observation pose's
/// tool points at.
pub const EDGE_START: [f64; 3] = [0.50, 0.13, 0.22];
pub const EDGE_END: [f64; 3] = [0.50, -0.02, 0.22];
/// What the camera sees of the edge around the point the tool points at, metres along it.
const VIEW_BEHIND_M: f64 = 0.03;
const VIEW_AHEAD_M: f64 = 0.12;
/// How often the scripted arm reports its state and the scripted detector an observation.
const ARM_PERIOD: Duration = Duration::from_millis(10);
const DETECTOR_PERIOD: Duration = Duration::from_millis(30);

/// How the scripted cell misbehaves.
#[derive(Clone, Default)]
pub struct Script {
    /// The detector says nothing at all.
    pub silent_detector: bool,
    /// The detector reports this error on every frame instead of an edge.
    pub detector_error: Option<&'static str>,
    /// The detector refuses the job's method, saying this.
    pub refuse_method: Option<&'static str>,
    /// The arm faults with this message once it has moved along the edge this long, seconds.
    pub fault_on_edge_after_s: Option<(f64, &'static str)>,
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
pub struct Seen {
    pub commands: Vec<ArmCommand>,
    pub progress: Vec<TraceProgress>,
}

impl Seen {
    /// The trajectories the arm was sent.
    pub fn trajectories(&self) -> usize {
        self.commands
            .iter()
            .filter(|c| matches!(c.command, Some(Command::Trajectory(_))))
            .count()
    }
}

struct Collect {
    seen: Arc<Mutex<Seen>>,
    refuse_method: Option<&'static str>,
}

impl Outputs for Collect {
    fn progress(&self, progress: TraceProgress) -> OutputFuture<'_, ()> {
        self.seen.lock().progress.push(progress);
        Box::pin(std::future::ready(Ok(())))
    }

    fn detector_method(&self, _: TraceMode) -> OutputFuture<'_, Ack> {
        Box::pin(std::future::ready(Ok(Ack {
            accepted: self.refuse_method.is_none(),
            reason: self.refuse_method.unwrap_or_default().to_string(),
        })))
    }

    fn base_command(&self, _: BaseCommand) -> OutputFuture<'_, ()> {
        Box::pin(std::future::ready(Err(OutputError::NoBase)))
    }
}

pub fn edge_point(s: f64) -> Point3<f64> {
    let (a, b) = (Point3::from(EDGE_START), Point3::from(EDGE_END));
    a + (b - a).normalize() * s
}

pub fn edge_length() -> f64 {
    (Point3::from(EDGE_END) - Point3::from(EDGE_START)).norm()
}

/// Distance of `p` from the edge, metres.
pub fn off_edge(p: &Point3<f64>) -> f64 {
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
pub fn tool_point(robot: &RobotModel, q: &[f64]) -> Point3<f64> {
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
    error: Option<&'static str>,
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
        if let Some(error) = error {
            edges.send_replace(Some(EdgeObservation {
                header: Some(header.now()),
                method: TraceMode::Acute as i32,
                error: error.to_string(),
                ..Default::default()
            }));
            continue;
        }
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

/// A scripted cell: what a trace knows of it, the link to it and what it saw of the tracer.
pub struct Scripted {
    pub context: TraceContext,
    pub link: CellLink,
    pub seen: Arc<Mutex<Seen>>,
}

impl Scripted {
    /// The arm's latest status.
    pub fn arm_status(&self) -> ArmStatus {
        let state = self.link.arm.latest().unwrap();
        ArmStatus::try_from(state.status).unwrap()
    }

    /// Waits until the tracer has reported at least `metres` traced.
    pub async fn traced_at_least(&self, metres: f64) {
        let deadline = Instant::now() + Duration::from_secs(30);
        while !self
            .seen
            .lock()
            .progress
            .iter()
            .any(|p| p.traced_length_m >= metres)
        {
            assert!(Instant::now() < deadline, "nothing traced within 30 s");
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }

    /// Waits until the arm's state has `status`.
    pub async fn arm_reaches(&self, status: ArmStatus) {
        let deadline = Instant::now() + Duration::from_secs(2);
        while self.arm_status() != status {
            assert!(
                Instant::now() < deadline,
                "the arm did not reach {status:?}"
            );
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }
}

/// What a trace knows of the scripted cell.
pub fn context() -> TraceContext {
    TraceContext {
        robot: RobotModel::mover6(),
        settings: TraceSettings {
            tool_speed_m_s: 0.05,
            ..TraceSettings::default()
        },
        base: None,
        t_world_base: Isometry3::identity(),
        t_flange_tool: tool(),
        hand_eye: crate::uncertainty::HandEye {
            in_use: Isometry3::identity(),
            calibrated: None,
        },
        header: Header::new("scripted"),
    }
}

/// A scripted cell misbehaving as `script` says; its tasks end with the test's runtime.
pub fn cell(script: Script) -> Scripted {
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
        tokio::spawn(detector(
            robot.clone(),
            arm_states.clone(),
            edges_tx,
            script.detector_error,
        ));
    } else {
        // Open, but silent.
        tokio::spawn(async move {
            let _open = edges_tx;
            std::future::pending::<()>().await
        });
    }
    let outputs = Collect {
        seen: seen.clone(),
        refuse_method: script.refuse_method,
    };
    Scripted {
        context: context(),
        link: CellLink::new(
            ArmClient::new(Arc::new(commands), arm_states, Header::new("scripted")),
            edges,
            None,
            Arc::new(outputs),
        ),
        seen,
    }
}
