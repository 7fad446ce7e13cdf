//! Why a trace ends without success: [`TraceError`], one variant per cause, so cancellation,
//! shutdown and a service going away are told apart by type, never by comparing strings. Its
//! message is the job's failure reason.

use edgetrace_arm_client::ArmError;
use edgetrace_planning::plan::PlanError;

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
    /// The detector sent nothing usable in time.
    #[error("no edge observation from the detector within {timeout_s} s{last}")]
    NoObservation { timeout_s: u64, last: String },
    /// The detector kept reporting that it sees no edge.
    #[error("no edge in view: {0}")]
    NoEdgeInView(String),
    /// The detector did not take the job's method.
    #[error("the detector did not take the {method} method: {reason}")]
    DetectorMethod {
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
    Base(String),
    /// A motion could not be planned where it had to be.
    #[error(transparent)]
    Plan(#[from] PlanError),
    /// The trace could not go on, for the reason given (the edge lost, out of reach, ...).
    #[error("{0}")]
    Stuck(String),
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
