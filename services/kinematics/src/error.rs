//! Why a trace ends without success: [`TraceError`], one variant per cause, so cancellation,
//! shutdown and a service going away are told apart by type, never by comparing strings. Its
//! message is the job's failure reason.

use crate::link::OutputError;
use edgetrace_arm_client::ArmError;
use edgetrace_planning::plan::PlanError;
use edgetrace_robot::ik::IkError;
use edgetrace_robot::reach::ReachError;
use std::time::Duration;

/// Why a trace failed.
#[derive(Debug, Clone, thiserror::Error)]
pub enum TraceError {
    /// The job was cancelled (`trace/cancel`).
    #[error("cancelled")]
    Cancelled,
    /// The kinematics service is shutting down (SIGTERM or Ctrl-C).
    #[error("the kinematics service shut down (SIGTERM or Ctrl-C) mid-trace; the arm was stopped")]
    ShutDown,
    /// A service of the cell dropped its liveliness token mid-trace.
    #[error("the {0} went away mid-trace (its liveliness token is gone); the arm was stopped")]
    ServiceGone(String),
    /// The trace task panicked.
    #[error("the trace task failed: {0}")]
    Panicked(String),
    /// The detector sent nothing usable in time: the error it last reported, if any.
    #[error(
        "no edge observation from the detector within {timeout_s} s{}",
        last_reported(last.as_deref())
    )]
    NoObservation {
        timeout_s: u64,
        last: Option<String>,
    },
    /// The detector kept reporting that it sees no edge: the reason it last gave.
    #[error("no edge in view: {reason}")]
    NoEdgeInView { reason: String },
    /// The detector could not be asked for the job's method.
    #[error("the detector did not take the {method} method: {source}")]
    DetectorMethod {
        method: &'static str,
        source: OutputError,
    },
    /// The detector refused the job's method: its reason.
    #[error("the detector did not take the {method} method: refused: {reason}")]
    MethodRefused {
        method: &'static str,
        reason: String,
    },
    /// The arm-driver refused or halted a motion, or could not be reached.
    #[error(transparent)]
    Arm(#[from] ArmError),
    /// The arm-driver reports another number of joints than the robot model has.
    #[error("the arm driver reports {reported} joints, the {robot} has {dof}")]
    JointCount {
        reported: usize,
        robot: String,
        dof: usize,
    },
    /// The base-driver refused a move, or it did not arrive.
    #[error("base: {0}")]
    Base(#[source] BaseError),
    /// A motion could not be planned where it had to be.
    #[error(transparent)]
    Plan(#[from] PlanError),
    /// The trace could not go on (the edge lost, out of reach, ...).
    #[error(transparent)]
    Stuck(Stuck),
}

/// How a [`TraceError::NoObservation`] message ends: the error the detector last reported.
fn last_reported(last: Option<&str>) -> String {
    last.map(|e| format!(" (last: {e})")).unwrap_or_default()
}

/// Why a mobile base did not move as the trace needed.
#[derive(Debug, Clone, thiserror::Error)]
pub enum BaseError {
    /// The cell has no `[base]` section or no base state feed.
    #[error("this cell has no mobile base")]
    NoBase,
    /// The base driver sent no state within the timeout.
    #[error("no base state from the base driver within {} s", timeout.as_secs())]
    NoStateWithin { timeout: Duration },
    /// No base state has arrived yet.
    #[error("no base state")]
    NoState,
    /// The base state feed closed.
    #[error("base state channel closed")]
    StateClosed,
    /// A base state came without odometry.
    #[error("base state without odometry")]
    NoOdometry,
    /// Move `move_id` could not be sent: the output's error.
    #[error("sending move {move_id}: {source}")]
    Send { move_id: u64, source: OutputError },
    /// Move `move_id` was not done within `limit`.
    #[error("move {move_id} did not finish within {:.0} s", limit.as_secs_f64())]
    Unfinished { move_id: u64, limit: Duration },
    /// The base driver refused move `move_id`: its message.
    #[error("{message}")]
    Refused { move_id: u64, message: String },
}

/// Why a trace could not go on, with where it stood.
#[derive(Debug, Clone, thiserror::Error)]
pub enum Stuck {
    /// The observation pose fails eq. 1.
    #[error("observation pose is out of reach (eq. 1): {0}")]
    ObservationOutOfReach(#[source] ReachError),
    /// No joint solution for the observation pose.
    #[error("observation pose: {0}")]
    ObservationPose(#[source] IkError),
    /// The detector's edge, smoothed and resampled, has fewer than two points (`points`).
    #[error("the detector's edge has fewer than two points")]
    TooFewPoints { points: usize },
    /// None of the edge in view lies in the trace's region.
    #[error("none of the region's edge is in view")]
    RegionNotInView,
    /// The edge seen has no points to go on from.
    #[error("empty edge")]
    EmptyEdge,
    /// The nearest edge seen is `off_m` metres from where the tool is.
    #[error(
        "lost the edge: the nearest edge seen is {:.1} mm from where the tool is",
        off_m * 1e3
    )]
    LostEdge { off_m: f64 },
    /// The edge is out of reach from the observation pose and the cell has no base to move.
    #[error(
        "the edge was found out of reach before any motion along it (eq. 1 and IK checked from \
         the observation pose; this cell has no mobile base): {0}"
    )]
    OutOfReachAtStart(#[source] PlanError),
    /// The tool stopped short of the edge's end after `traced_m` metres, for `source`, and there
    /// is no base to move.
    #[error("stopped after {:.0} mm: {source}", traced_m * 1e3)]
    CutShort { traced_m: f64, source: PlanError },
    /// The edge is still out of reach after `base_moves` base moves, the most allowed.
    #[error("the edge is still out of reach after {base_moves} base moves: {source}")]
    StillOutOfReach { base_moves: u32, source: PlanError },
    /// The edge did not end within the trace's `segments` segments.
    #[error("the edge did not end within {segments} segments")]
    EdgeNeverEnded { segments: u32 },
    /// The detector's observation feed closed.
    #[error("the detector's observations stopped coming")]
    ObservationsStopped,
    /// No forward kinematics at the splice, `at_s` seconds on the running trajectory's clock.
    #[error("no forward kinematics at the splice")]
    NoSpliceKinematics { at_s: f64 },
}

/// Why a running trace is being ended from outside.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Halt {
    /// The job was cancelled (`trace/cancel`).
    Cancelled,
    /// The kinematics service is shutting down.
    ShutDown,
    /// A service the trace needs went away (its name).
    Gone(String),
}

impl Halt {
    /// The trace's failure.
    pub fn error(&self) -> TraceError {
        match self {
            Halt::Cancelled => TraceError::Cancelled,
            Halt::ShutDown => TraceError::ShutDown,
            Halt::Gone(service) => TraceError::ServiceGone(service.clone()),
        }
    }

    /// What the arm driver is told when it stops the arm.
    pub fn stop_reason(&self) -> String {
        match self {
            Halt::Cancelled => "job cancelled".into(),
            Halt::ShutDown => "kinematics shutting down".into(),
            Halt::Gone(service) => format!("the {service} went away"),
        }
    }
}
