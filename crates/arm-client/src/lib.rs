//! The one client of a cell's arm-driver, used by the tracer (the kinematics service) and by the
//! calibration routine: send a joint trajectory on `arm/command`, keep it alive while it runs,
//! follow `arm/state` until it ends, stop the arm.
//!
//! Keep-alives go out every [`KEEP_ALIVE_PERIOD`] (20 Hz) from a runtime thread of their own,
//! whatever the commander is busy with: the driver's watchdog stops a motion whose commander
//! goes quiet for its `watchdog_s` (0.2 s), and a planner working on the next stretch must not
//! starve it.
//!
//! Commands go to a [`CommandSink`]: the bus (`Publisher<ArmCommand>`) in a service, a channel
//! in a test that scripts the arm.

use edgetrace_bus::{Bus, BusError, Header, Publisher, clock, keys};
use edgetrace_proto::v1::{
    ArmCommand, ArmState, ArmStatus, JointTrajectory, KeepAlive, Stop, arm_command::Command,
};
use edgetrace_robot::trajectory::Timed;
use std::future::Future;
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, watch};

/// How often a running trajectory is kept alive: 20 Hz, four within the driver's 0.2 s watchdog.
pub const KEEP_ALIVE_PERIOD: Duration = Duration::from_millis(50);

/// A future a [`CommandSink`] returns.
pub type SinkFuture<'a> = Pin<Box<dyn Future<Output = Result<(), SinkError>> + Send + 'a>>;

/// Where arm commands go.
pub trait CommandSink: Send + Sync + 'static {
    /// Sends one command; the error says why it could not be sent.
    fn put(&self, command: ArmCommand) -> SinkFuture<'_>;
}

/// Why a [`CommandSink`] could not send a command.
#[derive(Debug, Clone, thiserror::Error)]
pub enum SinkError {
    /// The bus did not publish it on the arm's command key: the bus's error.
    #[error("publishing on the bus: {0}")]
    Publish(#[source] Arc<BusError>),
    /// A test's command channel has lost its receiver.
    #[error("the arm's command channel is closed")]
    ChannelClosed,
}

impl CommandSink for Publisher<ArmCommand> {
    fn put(&self, command: ArmCommand) -> SinkFuture<'_> {
        Box::pin(async move {
            Publisher::put(self, &command)
                .await
                .map_err(|e| SinkError::Publish(Arc::new(e)))
        })
    }
}

/// A test's arm: commands arrive on the channel's receiver.
impl CommandSink for mpsc::UnboundedSender<ArmCommand> {
    fn put(&self, command: ArmCommand) -> SinkFuture<'_> {
        let sent = self.send(command).map_err(|_| SinkError::ChannelClosed);
        Box::pin(std::future::ready(sent))
    }
}

/// What went wrong talking to the arm-driver.
#[derive(Debug, Clone, thiserror::Error)]
pub enum ArmError {
    #[error("sending the arm command: {0}")]
    Send(#[source] SinkError),
    #[error("no arm state from the arm driver within {} s", .0.as_secs())]
    NoState(Duration),
    #[error("the arm state feed closed")]
    Closed,
    /// The driver stopped or refused the motion (watchdog, fault, stop): its status and message.
    #[error("arm: {message}")]
    Halted { status: ArmStatus, message: String },
    /// The arm did not report the trajectory's end in time; it was told to stop.
    #[error("trajectory {0} did not finish in time")]
    Overran(u64),
}

/// A cell's arm-driver as a commander sees it. Cheap to clone.
#[derive(Clone)]
pub struct ArmClient {
    sink: Arc<dyn CommandSink>,
    states: watch::Receiver<Option<ArmState>>,
    header: Arc<Header>,
    next_trajectory: Arc<AtomicU64>,
}

impl ArmClient {
    /// A client sending to `sink` and following `states`; `header` stamps its commands.
    pub fn new(
        sink: Arc<dyn CommandSink>,
        states: watch::Receiver<Option<ArmState>>,
        header: Header,
    ) -> Self {
        Self {
            sink,
            states,
            header: Arc::new(header),
            // Unique across runs of a commander, and never 0 (which the driver refuses).
            next_trajectory: Arc::new(AtomicU64::new(clock::now_ns() / 1000)),
        }
    }

    /// The arm-driver of `bus`'s cell: commands on `arm/command`, states from `arm/state` (every
    /// one, in order; the latest is kept).
    pub async fn on_bus(bus: &Bus) -> Result<Self, BusError> {
        let cell = bus.cell().clone();
        let states = bus.subscribe::<ArmState>(keys::arm_state(&cell)).await?;
        let (tx, rx) = watch::channel(None);
        tokio::spawn(async move {
            while let Ok(state) = states.recv().await {
                tx.send_replace(Some(state));
            }
        });
        let sink: Publisher<ArmCommand> = bus.publisher_commands(keys::arm_command(&cell)).await?;
        Ok(Self::new(Arc::new(sink), rx, Header::new(&cell)))
    }

    /// The arm states as they come, the latest kept.
    pub fn states(&self) -> watch::Receiver<Option<ArmState>> {
        self.states.clone()
    }

    /// The latest arm state, if one came.
    pub fn latest(&self) -> Option<ArmState> {
        self.states.borrow().clone()
    }

    /// The latest arm state, waiting up to `timeout` for the first.
    pub async fn current(&self, timeout: Duration) -> Result<ArmState, ArmError> {
        let mut states = self.states.clone();
        let found = tokio::time::timeout(timeout, states.wait_for(|s| s.is_some()))
            .await
            .map_err(|_| ArmError::NoState(timeout))?
            .map_err(|_| ArmError::Closed)?;
        found.clone().ok_or(ArmError::Closed)
    }

    /// The next arm state after the latest one seen by this call, within `timeout`.
    pub async fn next_state(&self, timeout: Duration) -> Result<ArmState, ArmError> {
        let mut states = self.states.clone();
        states.borrow_and_update();
        tokio::time::timeout(timeout, states.changed())
            .await
            .map_err(|_| ArmError::NoState(timeout))?
            .map_err(|_| ArmError::Closed)?;
        states.borrow().clone().ok_or(ArmError::Closed)
    }

    /// A fresh trajectory id.
    pub fn next_id(&self) -> u64 {
        self.next_trajectory.fetch_add(1, Ordering::Relaxed)
    }

    /// Sends a trajectory planned from data captured at `captured_ns` (its header carries that
    /// stamp, so the frame-to-command latency can be measured).
    pub async fn send_trajectory(
        &self,
        trajectory: JointTrajectory,
        captured_ns: u64,
    ) -> Result<(), ArmError> {
        self.put(Command::Trajectory(trajectory), captured_ns).await
    }

    /// Sends `points` (from where the arm is) as a new trajectory; returns its id.
    pub async fn send(&self, points: &Timed) -> Result<u64, ArmError> {
        let id = self.next_id();
        self.send_trajectory(
            JointTrajectory {
                trajectory_id: id,
                points: edgetrace_proto::trajectory_points(points),
                continues_trajectory_id: 0,
                splice_at_s: 0.0,
            },
            clock::now_ns(),
        )
        .await?;
        Ok(id)
    }

    /// Stops the arm at once, telling the driver why.
    pub async fn stop(&self, reason: &str) -> Result<(), ArmError> {
        self.put(
            Command::Stop(Stop {
                reason: reason.to_string(),
            }),
            clock::now_ns(),
        )
        .await
    }

    /// Starts keeping the trajectories `ids` alive until the returned handle is dropped (or
    /// told other ids). The keep-alives go out from the process's keep-alive runtime (one
    /// thread of its own), so a commander's runtime busy planning cannot hold them up.
    pub fn keep_alive(&self, ids: &[u64]) -> KeepingAlive {
        let (ids, mut wanted) = watch::channel(ids.to_vec());
        let client = self.clone();
        let task = keep_alive_runtime().spawn(async move {
            let mut tick = tokio::time::interval(KEEP_ALIVE_PERIOD);
            tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            loop {
                let scheduled = tick.tick().await;
                let late = scheduled.elapsed();
                if late >= KEEP_ALIVE_PERIOD {
                    tracing::warn!(
                        "keep-alive {:.0} ms late: this process got no core in time",
                        late.as_secs_f64() * 1e3
                    );
                }
                let now: Vec<u64> = wanted.borrow_and_update().clone();
                for id in now {
                    let alive = Command::KeepAlive(KeepAlive { trajectory_id: id });
                    if let Err(e) = client.put(alive, clock::now_ns()).await {
                        tracing::warn!("keep-alive for trajectory {id}: {e}");
                    }
                }
            }
        });
        KeepingAlive { ids, task }
    }

    /// Sends `points` as a new trajectory, keeps it alive and follows it until the driver
    /// reports it ended: at rest (`Idle`), or halted (watchdog, fault, stop). If it has not
    /// ended `grace` after its planned duration, the arm is stopped and the error says so.
    pub async fn run(&self, points: &Timed, grace: Duration) -> Result<ArmState, ArmError> {
        let mut states = self.states.clone();
        states.borrow_and_update();
        let id = self.send(points).await?;
        let _alive = self.keep_alive(&[id]);
        let duration = points.last().map_or(0.0, |p| p.0);
        let deadline = Instant::now() + Duration::from_secs_f64(duration) + grace;
        loop {
            tokio::select! {
                changed = states.changed() => {
                    changed.map_err(|_| ArmError::Closed)?;
                    let Some(state) = states.borrow_and_update().clone() else { continue };
                    if state.trajectory_id != id {
                        continue;
                    }
                    if let Some(end) = ended(&state) {
                        return end.map(|()| state);
                    }
                }
                _ = tokio::time::sleep_until(deadline.into()) => {
                    self.stop("motion overran").await?;
                    return Err(ArmError::Overran(id));
                }
            }
        }
    }

    async fn put(&self, command: Command, captured_ns: u64) -> Result<(), ArmError> {
        self.sink
            .put(ArmCommand {
                header: Some(self.header.next(captured_ns)),
                command: Some(command),
            })
            .await
            .map_err(ArmError::Send)
    }
}

/// Whether `state` ends its trajectory: `Ok` at rest, the error when the driver halted it;
/// `None` while it runs.
pub fn ended(state: &ArmState) -> Option<Result<(), ArmError>> {
    let status = ArmStatus::try_from(state.status).unwrap_or(ArmStatus::Unspecified);
    match status {
        ArmStatus::Idle => Some(Ok(())),
        ArmStatus::Fault | ArmStatus::Watchdog | ArmStatus::Stopped => {
            Some(Err(ArmError::Halted {
                status,
                message: state.message.clone(),
            }))
        }
        _ => None,
    }
}

/// The runtime every keep-alive of this process runs on: one worker thread that does nothing
/// else, made on first use and kept for the life of the process.
fn keep_alive_runtime() -> &'static tokio::runtime::Handle {
    static RUNTIME: OnceLock<tokio::runtime::Runtime> = OnceLock::new();
    RUNTIME
        .get_or_init(|| {
            tokio::runtime::Builder::new_multi_thread()
                .worker_threads(1)
                .thread_name("keep-alive")
                .enable_time()
                .build()
                .expect("starting the keep-alive runtime")
        })
        .handle()
}

/// Keeps trajectories alive while it lives (see [`ArmClient::keep_alive`]).
pub struct KeepingAlive {
    ids: watch::Sender<Vec<u64>>,
    task: tokio::task::JoinHandle<()>,
}

impl KeepingAlive {
    /// Keeps these trajectories alive from the next tick on, instead of the ones before.
    pub fn set(&self, ids: &[u64]) {
        self.ids.send_replace(ids.to_vec());
    }
}

impl Drop for KeepingAlive {
    fn drop(&mut self) {
        self.task.abort();
    }
}
