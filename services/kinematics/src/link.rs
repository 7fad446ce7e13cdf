//! The tracer's I/O, behind one seam: everything a trace reads from and sends to the rest of the
//! cell. The service wires it to the bus ([`crate::service`]); the loop's unit tests wire it to
//! a scripted in-process cell. Inputs are `watch` channels holding the latest message; outputs
//! go through [`Outputs`].

use edgetrace_arm_client::ArmClient;
use edgetrace_bus::BusError;
use edgetrace_proto::v1::{Ack, BaseCommand, BaseState, EdgeObservation, TraceMode, TraceProgress};
use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use tokio::sync::watch;

/// A future an [`Outputs`] method returns.
pub type OutputFuture<'a, T> = Pin<Box<dyn Future<Output = Result<T, OutputError>> + Send + 'a>>;

/// Why an [`Outputs`] method could not send what it was given.
#[derive(Debug, Clone, thiserror::Error)]
pub enum OutputError {
    /// Publishing on `key` failed: the bus's error.
    #[error("publishing on {key}: {source}")]
    Publish { key: String, source: Arc<BusError> },
    /// The query on `key` failed or went unanswered: the bus's error.
    #[error("querying {key}: {source}")]
    Query { key: String, source: Arc<BusError> },
    /// A base command on a cell without a mobile base.
    #[error("this cell has no mobile base")]
    NoBase,
}

/// What a trace sends besides arm commands.
pub trait Outputs: Send + Sync + 'static {
    /// Publishes the job's progress (a failure is logged by the implementation, never fatal).
    fn progress(&self, progress: TraceProgress) -> OutputFuture<'_, ()>;
    /// Tells the detector which method the job needs; its answer.
    fn detector_method(&self, mode: TraceMode) -> OutputFuture<'_, Ack>;
    /// Sends a move to the mobile base.
    fn base_command(&self, command: BaseCommand) -> OutputFuture<'_, ()>;
}

/// The cell as the tracer reaches it.
#[derive(Clone)]
pub struct CellLink {
    pub arm: ArmClient,
    /// The detector's latest edge observation.
    pub edges: watch::Receiver<Option<EdgeObservation>>,
    /// The mobile base's latest state, on a cell with one.
    pub base_state: Option<watch::Receiver<Option<BaseState>>>,
    pub outputs: Arc<dyn Outputs>,
    /// The id the next base move gets.
    next_base_move: Arc<AtomicU64>,
}

impl CellLink {
    /// A link to a cell's arm, detector and outputs, and to its mobile base's state if it has one.
    pub fn new(
        arm: ArmClient,
        edges: watch::Receiver<Option<EdgeObservation>>,
        base_state: Option<watch::Receiver<Option<BaseState>>>,
        outputs: Arc<dyn Outputs>,
    ) -> Self {
        CellLink {
            arm,
            edges,
            base_state,
            outputs,
            // Unique across runs of the service: a restarted kinematics must not send a move id
            // the base already reports as done.
            next_base_move: Arc::new(AtomicU64::new(edgetrace_bus::clock::now_ns() / 1000)),
        }
    }

    /// A fresh base move id.
    pub fn next_base_move_id(&self) -> u64 {
        self.next_base_move.fetch_add(1, Ordering::Relaxed)
    }
}
