//! Runs jobs on their cells over the bus. A dispatcher starts each queued job when its cell is
//! free (a busy cell queues work), asks the cell's kinematics service to start the trace, records
//! its progress, and when the result arrives scores it against the scene's ground truth and
//! stores it. A job may be cancelled (through the cell's trace/cancel key) and a cell's arm, or
//! every arm, stopped at once (e-stop).
//!
//! The runner watches liveliness ([`Runner::watch_cells`], judged by [`crate::cell_watch`]): when
//! a running job's kinematics goes away while the gateway still reaches the bus, the cell's arm
//! gets a Stop at once and the job fails naming it (unless the result the kinematics sent before
//! it went arrives within [`RESULT_AFTER_KINEMATICS`]); when another of the cell's services goes
//! (the camera, detector or arm-driver), the cell has [`CELL_GRACE`] to end the job itself, then
//! the gateway fails it naming that service, cancels the trace and stops the arm. When the
//! gateway's own link is lost, jobs run on; once it is back, each running job's cell is asked
//! for its `trace/status` ([`crate::resync`]): a result the gateway missed is applied as if it
//! had arrived, a job still traced carries on, and one the cell no longer knows fails with that
//! reason.
//!
//! After a gateway restart, jobs the store still has running are re-attached the same way: the
//! runner listens to the cell again and asks its status; a job it hears progress or the result
//! of carries on. One whose cell is gone, or says nothing of it within [`REATTACH_WINDOW`], fails
//! with that reason.
//!
//! The parts of a fleet job are cell jobs like any other, started with the stretch of the edge
//! their cell is to trace; each dispatcher round also brings every fleet job up to date with its
//! parts ([`crate::fleet_jobs`]).

mod drive;

use crate::cell_watch::{self, CellEvent, CellWatch, KINEMATICS, Lookup};
use crate::fleet_jobs::{self, point_of};
use crate::job::TraceMode;
use crate::recorder::{Recorder, RecordingSettings};
use crate::report;
use crate::store::{Job, JobState, JobStore};
use drive::Drive;
use edgetrace_bus::{Bus, CellId, keys};
use edgetrace_proto::v1::{
    CellInfo, EmergencyStop, Header, TraceCancel, TraceProgress, TraceResult, TraceStart,
    TraceStatus,
};
use nalgebra::Point3;
use parking_lot::Mutex;
use serde_json::{Value, json};
use std::collections::{HashMap, HashSet};
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{Notify, broadcast, mpsc, watch};
use tokio::time::Instant;

/// How long a cell may take to answer a start or cancel request.
const REQUEST_TIMEOUT: Duration = Duration::from_secs(5);
/// How long a cell may take to say what it is (`cell/info`).
const INFO_TIMEOUT: Duration = Duration::from_secs(2);
/// How long a trace may run before the gateway gives up on it.
const TRACE_TIMEOUT: Duration = Duration::from_secs(30 * 60);
/// How long the liveliness query for the fleet waits for answers.
const LIVELINESS_TIMEOUT: Duration = Duration::from_millis(500);
/// After a restart, how long a running job's cell has to show it is still tracing it. The
/// kinematics service reports progress twice a second while the tool moves, and at least once
/// per segment otherwise (a few seconds).
pub const REATTACH_WINDOW: Duration = Duration::from_secs(15);
/// After a cancel, how long the cell has to send the (partial) result.
const CANCEL_GRACE: Duration = Duration::from_secs(10);
/// After a cell's camera, detector or arm-driver went away mid-job, how long the cell (its
/// kinematics) has to end the job itself before the gateway does.
pub const CELL_GRACE: Duration = Duration::from_secs(1);
/// After a cell's kinematics went away mid-job, how long the gateway still takes the result it
/// sent before it went: the result and the token's removal travel apart through a router, and
/// the removal has been seen first (a SIGTERM'd kinematics publishes its "shut down" result,
/// then closes its session). The arm stop is sent at once regardless.
const RESULT_AFTER_KINEMATICS: Duration = Duration::from_millis(500);
/// How many times a liveliness look-up nothing answered is asked again, and how soon.
const LOOKUP_TRIES: u32 = 5;
const LOOKUP_RETRY: Duration = Duration::from_millis(100);
/// How often the runner checks that its session still reaches the bus.
const LINK_POLL: Duration = Duration::from_millis(100);
/// How long one `trace/status` query waits, and for how long a resync keeps asking (the cell's
/// kinematics may still be reconnecting after a router restart).
const STATUS_TIMEOUT: Duration = Duration::from_secs(2);
const RESYNC_WINDOW: Duration = Duration::from_secs(15);
/// A running job's cell that has sent nothing for this long while the gateway reaches the bus
/// is asked how the job stands: a result lost on the way (published while the router
/// restarted, before the gateway's subscription was back) would otherwise leave the job
/// `running` until [`TRACE_TIMEOUT`].
const QUIET_AFTER: Duration = Duration::from_secs(5);
/// The cell services whose going away ends a job (the gateway's and a calibration's do not).
const JOB_SERVICES: &[&str] = &["arm-driver", "camera", "detector", KINEMATICS];

/// What went wrong between the gateway and a cell.
#[derive(Debug, thiserror::Error)]
pub enum RunnerError {
    #[error(transparent)]
    Bus(#[from] edgetrace_bus::BusError),
    #[error(transparent)]
    Name(#[from] keys::InvalidName),
    #[error("cell {cell} did not say where it stands: {source}")]
    NoInfo {
        cell: String,
        source: edgetrace_bus::BusError,
    },
    #[error("cell {cell} did not take the job: {source}")]
    NotTaken {
        cell: String,
        source: edgetrace_bus::BusError,
    },
    #[error("cell {cell} refused the job: {reason}")]
    Refused { cell: String, reason: String },
    #[error("cell {cell}: {reason}")]
    CancelRefused { cell: String, reason: String },
    #[error("cell {cell} did not answer the cancel ({source}); arm stop {stop}")]
    CancelUnanswered {
        cell: String,
        source: edgetrace_bus::BusError,
        /// "sent", or why sending the stop failed.
        stop: String,
    },
    #[error("cell {cell}'s kinematics service is not on the bus")]
    KinematicsGone { cell: String },
}

/// A cell job as the runner drives it, read once from its stored [`Job`]: its id, its cell, its
/// mode, and for a part of a fleet job the stretch of the edge it traces (world frame).
#[derive(Debug, Clone, PartialEq)]
pub struct CellJob {
    pub id: String,
    pub cell: CellId,
    pub mode: TraceMode,
    pub region_start: Option<Point3<f64>>,
    pub region_end: Option<Point3<f64>>,
}

impl CellJob {
    /// The cell job `job` is; `None` for a fleet job, which runs through its parts.
    pub fn of(job: &Job) -> Option<Self> {
        let corner = |end: &str| job.plan.as_ref().and_then(|p| point_of(&p[end]));
        Some(Self {
            id: job.id.clone(),
            cell: job.target.cell()?.clone(),
            mode: job.mode,
            region_start: corner("start"),
            region_end: corner("end"),
        })
    }
}

/// How a job's run begins: started now, or picked up again after a gateway restart.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Start {
    Fresh,
    Resume,
}

/// How a job ended: the state, its result if the cell sent one, and why (if not succeeded).
struct Ended {
    state: JobState,
    result: Option<Value>,
    error: Option<String>,
}

impl Ended {
    fn failed(reason: String) -> Self {
        Self {
            state: JobState::Failed,
            result: None,
            error: Some(reason),
        }
    }
}

/// A job being driven: its cell, and the switch that asks it to cancel (with the reason).
struct Active {
    cell: CellId,
    cancel: watch::Sender<Option<String>>,
}

#[derive(Clone)]
pub struct Runner {
    bus: Bus,
    store: Arc<JobStore>,
    busy_cells: Arc<Mutex<HashSet<CellId>>>,
    active: Arc<Mutex<HashMap<String, Active>>>,
    wake: Arc<Notify>,
    recording: Option<RecordingSettings>,
    /// What [`Runner::watch_cells`] makes of liveliness, for every job being driven.
    events: broadcast::Sender<CellEvent>,
}

/// Waits until `deadline`, or forever without one.
async fn until(deadline: Option<Instant>) {
    match deadline {
        Some(deadline) => tokio::time::sleep_until(deadline).await,
        None => std::future::pending().await,
    }
}

impl Runner {
    pub fn new(bus: Bus, store: Arc<JobStore>) -> Self {
        Self {
            bus,
            store,
            busy_cells: Arc::new(Mutex::new(HashSet::new())),
            active: Arc::new(Mutex::new(HashMap::new())),
            wake: Arc::new(Notify::new()),
            recording: None,
            events: broadcast::channel(256).0,
        }
    }

    /// Watches every cell's liveliness and the session's link, forever, telling the jobs being
    /// driven what it makes of them ([`crate::cell_watch`]).
    pub async fn watch_cells(self) {
        let alive = match self.bus.watch_alive().await {
            Ok(alive) => alive,
            Err(e) => {
                tracing::error!("not watching the cells' liveliness: {e}");
                return;
            }
        };
        let mut watch = CellWatch::new();
        let mut poll = tokio::time::interval(LINK_POLL);
        poll.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        loop {
            let events = tokio::select! {
                change = alive.recv() => match change {
                    Ok(c) => watch.token(&c.cell, &c.service, c.alive, std::time::Instant::now()),
                    Err(e) => {
                        tracing::error!("the liveliness watch ended: {e}");
                        return;
                    }
                },
                _ = poll.tick() => {
                    let linked = self.bus.linked().await;
                    watch.tick(linked, std::time::Instant::now())
                }
            };
            for event in events {
                match &event {
                    CellEvent::Gone { cell, service } => {
                        // Confirmed with the router before it is told: a token's delete has been
                        // seen while the router still had it.
                        let (runner, event) = (self.clone(), event.clone());
                        let (cell, service) = (cell.clone(), service.clone());
                        tokio::spawn(async move {
                            if runner.service_alive(&cell, &service).await {
                                tracing::warn!(%cell, %service, "the service's token went and is there again: not gone");
                            } else {
                                tracing::warn!(%cell, %service, "service went away");
                                let _ = runner.events.send(event);
                            }
                        });
                        continue;
                    }
                    CellEvent::LinkLost { why } => tracing::warn!(
                        "the gateway's link to the bus is lost ({why}): running jobs carry on, resynced when it is back"
                    ),
                    CellEvent::LinkBack => {
                        tracing::info!("the gateway's link to the bus is back: resyncing")
                    }
                    CellEvent::Back { cell, service } => {
                        tracing::info!(%cell, %service, "the service is back")
                    }
                    CellEvent::Resync { .. } => {}
                }
                // No receiver: no job is being driven.
                let _ = self.events.send(event);
            }
        }
    }

    /// Records each job's cell traffic as set out ([`crate::recorder`]); `None`: no recordings.
    pub fn with_recording(mut self, recording: Option<RecordingSettings>) -> Self {
        self.recording = recording;
        self
    }

    /// Where recordings go, when jobs are recorded.
    pub fn recording(&self) -> Option<&RecordingSettings> {
        self.recording.as_ref()
    }

    /// Starts recording `job`'s cell, if recordings are on. A recording that cannot start is
    /// logged and the job runs without one.
    async fn start_recording(&self, job: &CellJob) -> Option<Recorder> {
        let settings = self.recording.as_ref()?;
        let t_world_base = self
            .cell_info(&job.cell)
            .await
            .ok()
            .and_then(|i| i.t_world_base);
        match Recorder::start(
            &self.bus,
            &job.cell,
            &job.id,
            settings.path_of(&job.id),
            settings.frame_interval_s,
            t_world_base,
        )
        .await
        {
            Ok(recorder) => Some(recorder),
            Err(e) => {
                tracing::error!(job = %job.id, "not recording: {e}");
                None
            }
        }
    }

    /// Tells the dispatcher a job was queued.
    pub fn wake(&self) {
        self.wake.notify_one();
    }

    /// The bus, for what the API reads off it directly (e.g. decode error counts).
    pub fn bus(&self) -> &Bus {
        &self.bus
    }

    /// Cells on the bus and the services each has alive.
    pub async fn cells(&self) -> Result<Vec<(String, Vec<String>)>, RunnerError> {
        let alive = self.bus.alive_services(LIVELINESS_TIMEOUT).await?;
        let mut cells: Vec<(String, Vec<String>)> = Vec::new();
        for (cell, service) in alive {
            match cells.last_mut() {
                Some((last, services)) if *last == cell => services.push(service),
                _ => cells.push((cell, vec![service])),
            }
        }
        Ok(cells)
    }

    /// Whether `cell`'s camera, which serves the ground truth, holds its token: a job that
    /// failed because the camera went away is not scored, rather than ended only once a query
    /// to a camera that cannot answer has timed out.
    async fn camera_alive(&self, cell: &CellId) -> bool {
        self.cells().await.is_ok_and(|answer| {
            cell_watch::look_up(cell.as_str(), "camera", &answer) == Lookup::Alive
        })
    }

    /// The job currently driven on each cell.
    pub fn current_jobs(&self) -> HashMap<String, String> {
        self.active
            .lock()
            .iter()
            .map(|(job, a)| (a.cell.to_string(), job.clone()))
            .collect()
    }

    /// Re-attaches jobs left running by a previous gateway, then starts queued jobs whose cells
    /// are free, forever.
    pub async fn dispatch_forever(self) {
        match self.store.in_state(JobState::Running) {
            Ok(jobs) => {
                for job in jobs.iter().filter_map(CellJob::of) {
                    tracing::warn!(job = %job.id, cell = %job.cell, "job was running when the gateway stopped; re-attaching");
                    self.busy_cells.lock().insert(job.cell.clone());
                    self.launch(job, Start::Resume);
                }
            }
            Err(e) => tracing::error!("reading running jobs: {e}"),
        }
        loop {
            match self.store.in_state(JobState::Queued) {
                Ok(jobs) => {
                    for job in jobs.iter().filter_map(CellJob::of) {
                        let free = self.busy_cells.lock().insert(job.cell.clone());
                        if free {
                            self.launch(job, Start::Fresh);
                        }
                    }
                }
                Err(e) => tracing::error!("reading queued jobs: {e}"),
            }
            if let Err(e) = self.follow_fleet_jobs() {
                tracing::error!("following fleet jobs: {e}");
            }
            let _ = tokio::time::timeout(Duration::from_millis(500), self.wake.notified()).await;
        }
    }

    /// What `cell` says it is and where it stands.
    pub async fn cell_info(&self, cell: &CellId) -> Result<CellInfo, RunnerError> {
        self.bus
            .query(&keys::cell_info(cell), &Header::default(), INFO_TIMEOUT)
            .await
            .map_err(|source| RunnerError::NoInfo {
                cell: cell.to_string(),
                source,
            })
    }

    /// Brings every unfinished fleet job up to date with its parts: running once one runs,
    /// their progress, the rest cancelled once one was, and the stitched result once all ended.
    fn follow_fleet_jobs(&self) -> anyhow::Result<()> {
        for job in self.store.unfinished_fleet_jobs()? {
            let parts = self.store.parts(&job.id)?;
            for part in fleet_jobs::to_cancel(&parts) {
                self.cancel_part(part, "another part of the fleet job was cancelled")?;
            }
            match fleet_jobs::next_state(job.state, &parts) {
                Some(JobState::Running) => {
                    self.store
                        .transition(&job.id, JobState::Queued, JobState::Running, None)?;
                }
                Some(end) => {
                    let plan = job.plan.clone().unwrap_or_default();
                    let result = fleet_jobs::result(&plan, &parts);
                    let error = (end != JobState::Succeeded)
                        .then(|| result["reason"].as_str().unwrap_or_default().to_string());
                    self.store
                        .set_progress(&job.id, &fleet_jobs::progress(&parts))?;
                    self.store
                        .finish(&job.id, end, Some(&result), error.as_deref())?;
                    continue;
                }
                None => {}
            }
            let progress = fleet_jobs::progress(&parts);
            if job.progress.as_ref() != Some(&progress) {
                self.store.set_progress(&job.id, &progress)?;
            }
        }
        Ok(())
    }

    /// Cancels one cell job: at once if queued, through its cell if running.
    fn cancel_part(&self, part: &Job, reason: &str) -> anyhow::Result<()> {
        if !self.store.transition(
            &part.id,
            JobState::Queued,
            JobState::Cancelled,
            Some(reason),
        )? {
            self.cancel(&part.id, reason);
        }
        Ok(())
    }

    /// Cancels every part of fleet job `job` that has not ended.
    pub fn cancel_fleet(&self, job: &Job, reason: &str) -> anyhow::Result<()> {
        for part in self.store.parts(&job.id)? {
            if !part.state.is_terminal() {
                self.cancel_part(&part, reason)?;
            }
        }
        self.wake();
        Ok(())
    }

    /// Asks a running job to cancel; false if the gateway is not driving it.
    pub fn cancel(&self, job_id: &str, reason: &str) -> bool {
        let active = self.active.lock();
        match active.get(job_id) {
            Some(a) => {
                a.cancel.send_if_modified(|r| {
                    let first = r.is_none();
                    if first {
                        *r = Some(reason.to_string());
                    }
                    first
                });
                true
            }
            None => false,
        }
    }

    /// Publishes an e-stop on `cell`'s e-stop key (the only arm key the gateway may put).
    pub async fn stop_arm(&self, cell: &CellId, reason: &str) -> Result<(), RunnerError> {
        let publisher = self.bus.publisher_commands(keys::arm_estop(cell)).await?;
        let stop = EmergencyStop {
            header: Some(edgetrace_bus::Header::new(self.bus.cell()).now()),
            reason: reason.to_string(),
        };
        Ok(publisher.put(&stop).await?)
    }

    /// Stops the arms of `cells` at once (all stops sent concurrently), then cancels the jobs
    /// running on them. Returns the cells whose stop could not be sent (with why) and the jobs
    /// cancelled.
    pub async fn estop(
        &self,
        cells: &[String],
        reason: &str,
    ) -> (Vec<(String, String)>, Vec<String>) {
        let mut sends = tokio::task::JoinSet::new();
        for cell in cells {
            let (runner, cell, reason) = (self.clone(), cell.clone(), reason.to_string());
            sends.spawn(async move {
                // The names come from liveliness and the messages heard: cells' own.
                let sent = match cell.parse::<CellId>() {
                    Ok(id) => runner.stop_arm(&id, &reason).await,
                    Err(e) => Err(RunnerError::Name(e)),
                };
                (cell, sent)
            });
        }
        let mut failed = Vec::new();
        while let Some(joined) = sends.join_next().await {
            match joined {
                Ok((_, Ok(()))) => {}
                Ok((cell, Err(e))) => failed.push((cell, e.to_string())),
                Err(e) => failed.push(("?".into(), e.to_string())),
            }
        }
        let jobs: Vec<String> = self
            .current_jobs()
            .into_iter()
            .filter(|(cell, _)| cells.contains(cell))
            .map(|(_, job)| job)
            .collect();
        let cancelled = jobs
            .into_iter()
            .filter(|job| self.cancel(job, reason))
            .collect();
        (failed, cancelled)
    }

    /// Drives `job` on a task of its own, watched by [`Runner::supervise`].
    fn launch(&self, job: CellJob, start: Start) {
        let task = tokio::spawn({
            let (runner, job) = (self.clone(), job.clone());
            async move { runner.run_job(job, start).await }
        });
        let runner = self.clone();
        tokio::spawn(async move { runner.supervise(job, task).await });
    }

    /// Waits for the task driving `job` to end. One that panicked (a bug in the gateway) did
    /// not end the job: the job fails saying it was an internal error, the cell is asked to
    /// cancel its trace, and the cell is freed for the next job.
    async fn supervise(&self, job: CellJob, task: tokio::task::JoinHandle<()>) {
        // tokio's error says whether the task panicked (with its message) or was cancelled.
        let Err(e) = task.await else { return };
        let reason = format!(
            "internal error in the gateway: the task driving this job ended ({e}); the job's trace on cell {} was cancelled",
            job.cell
        );
        tracing::error!(job = %job.id, "{reason}");
        let mut was_running = false;
        for from in [JobState::Running, JobState::Queued] {
            match self
                .store
                .transition(&job.id, from, JobState::Failed, Some(&reason))
            {
                Ok(true) => {
                    was_running = from == JobState::Running;
                    break;
                }
                Ok(false) => {}
                Err(e) => tracing::error!(job = %job.id, "storing the job's failure: {e}"),
            }
        }
        self.active.lock().remove(&job.id);
        self.busy_cells.lock().remove(&job.cell);
        self.wake();
        if was_running && let Err(e) = self.cancel_trace(&job).await {
            tracing::warn!(job = %job.id, "cancelling the trace of a job whose task panicked: {e}");
        }
    }

    async fn run_job(&self, job: CellJob, start: Start) {
        let (cancel, cancelled) = watch::channel(None);
        self.active.lock().insert(
            job.id.clone(),
            Active {
                cell: job.cell.clone(),
                cancel,
            },
        );
        let recorder = self.start_recording(&job).await;
        let ended = self.drive(&job, start, cancelled).await;
        // The recording is complete before the job's end is stored: an ended job's file can be
        // downloaded at once.
        if let Some(recorder) = recorder {
            let path = recorder.path().display().to_string();
            match recorder.finish().await {
                Ok(bytes) => tracing::info!(job = %job.id, "recorded {path} ({bytes} bytes)"),
                Err(e) => tracing::error!(job = %job.id, "recording {path}: {e}"),
            }
        }
        if let Some(ended) = ended {
            let stored = self.store.finish(
                &job.id,
                ended.state,
                ended.result.as_ref(),
                ended.error.as_deref(),
            );
            if let Err(e) = stored {
                tracing::error!(job = %job.id, "storing the job's end: {e}");
            }
        }
        self.active.lock().remove(&job.id);
        self.busy_cells.lock().remove(&job.cell);
        self.wake();
    }

    /// Runs (or resumes) one job to its end; `None` if it was cancelled before it started.
    async fn drive(
        &self,
        job: &CellJob,
        start: Start,
        cancelled: watch::Receiver<Option<String>>,
    ) -> Option<Ended> {
        if start == Start::Fresh {
            match self
                .store
                .transition(&job.id, JobState::Queued, JobState::Running, None)
            {
                Ok(true) => {}
                Ok(false) => return None,
                Err(e) => return Some(Ended::failed(format!("job store: {e}"))),
            }
        }
        let drive = match Drive::begin(self, job, start, cancelled).await {
            Ok(drive) => drive,
            Err(ended) => return Some(ended),
        };
        Some(match drive.until_ended().await {
            (Ok(result), cancel_reason) => self.conclude(job, result, cancel_reason).await,
            (Err(ended), _) => ended,
        })
    }

    /// Stores a progress report of `job`.
    fn store_progress(&self, job: &CellJob, report: &TraceProgress) {
        let value = json!({
            "phase": report.phase().name(),
            "fraction": report.fraction,
            "traced_length_m": report.traced_length_m,
            "observations": report.observations,
            "message": report.message,
        });
        if let Err(e) = self.store.set_progress(&job.id, &value) {
            tracing::error!(job = %job.id, "storing progress: {e}");
        }
    }

    /// Asks `cell` for its `trace/status` in the background, again and again for
    /// [`RESYNC_WINDOW`] until it answers; the answer (or the last error) goes to `answer`.
    fn ask_status(&self, cell: &CellId, answer: mpsc::Sender<Result<TraceStatus, RunnerError>>) {
        let (bus, cell) = (self.bus.clone(), cell.clone());
        tokio::spawn(async move {
            let deadline = Instant::now() + RESYNC_WINDOW;
            let asked = loop {
                let asked: Result<TraceStatus, _> = bus
                    .query(
                        &keys::trace_status(&cell),
                        &Header::default(),
                        STATUS_TIMEOUT,
                    )
                    .await;
                match asked {
                    Ok(status) => break Ok(status),
                    Err(e) if Instant::now() >= deadline => break Err(RunnerError::Bus(e)),
                    // Not (yet) answered: the cell may still be reconnecting.
                    Err(_) => tokio::time::sleep(Duration::from_millis(500)).await,
                }
            };
            let _ = answer.send(asked).await;
        });
    }

    /// Ends `job` because its cell's `service` went away while the gateway reached the bus: the
    /// arm is stopped (and, if the kinematics is still there, the trace cancelled) without
    /// waiting for either.
    async fn service_went_away(&self, job: &CellJob, service: &str) -> Ended {
        let cell = job.cell.clone();
        let reason = if service == KINEMATICS {
            format!(
                "cell {cell}'s kinematics service went away mid-job (its liveliness token vanished while the gateway still reached the bus); arm stop sent"
            )
        } else {
            format!(
                "cell {cell}'s {service} service went away mid-job (its liveliness token vanished while the gateway still reached the bus) and the cell did not end the job within {} s; trace cancelled, arm stop sent",
                CELL_GRACE.as_secs_f64()
            )
        };
        tracing::warn!(job = %job.id, "{reason}");
        let runner = self.clone();
        let stop_reason = format!("{service} of cell {cell} went away");
        let (job, cancel) = (job.clone(), service != KINEMATICS);
        tokio::spawn(async move {
            if let Err(e) = runner.stop_arm(&job.cell, &stop_reason).await {
                tracing::error!(job = %job.id, "stopping the arm of cell {}: {e}", job.cell);
            }
            if cancel && let Err(e) = runner.cancel_trace(&job).await {
                tracing::warn!(job = %job.id, "cancelling the trace: {e}");
            }
        });
        Ended::failed(reason)
    }

    async fn start_trace(&self, job: &CellJob) -> Result<(), RunnerError> {
        let request = TraceStart {
            header: None,
            job_id: job.id.clone(),
            mode: job.mode as i32,
            region_start_world: job
                .region_start
                .as_ref()
                .map(edgetrace_proto::vec3_from_point),
            region_end_world: job
                .region_end
                .as_ref()
                .map(edgetrace_proto::vec3_from_point),
        };
        let reply = self
            .bus
            .query(&keys::trace_start(&job.cell), &request, REQUEST_TIMEOUT)
            .await
            .map_err(|source| RunnerError::NotTaken {
                cell: job.cell.to_string(),
                source,
            })?;
        if reply.accepted {
            Ok(())
        } else {
            Err(RunnerError::Refused {
                cell: job.cell.to_string(),
                reason: reply.reason,
            })
        }
    }

    /// Asks the cell to cancel the job's trace; the kinematics service stops the arm. If the cell
    /// does not answer, the arm is stopped directly.
    async fn cancel_trace(&self, job: &CellJob) -> Result<(), RunnerError> {
        let request = TraceCancel {
            job_id: job.id.clone(),
        };
        let reply = self
            .bus
            .query(&keys::trace_cancel(&job.cell), &request, REQUEST_TIMEOUT)
            .await;
        match reply {
            Ok(ack) if ack.accepted => Ok(()),
            Ok(ack) => Err(RunnerError::CancelRefused {
                cell: job.cell.to_string(),
                reason: ack.reason,
            }),
            Err(source) => {
                let stopped = self.stop_arm(&job.cell, "job cancelled").await;
                Err(RunnerError::CancelUnanswered {
                    cell: job.cell.to_string(),
                    source,
                    stop: match stopped {
                        Ok(()) => "sent".to_string(),
                        Err(e) => format!("failed: {e}"),
                    },
                })
            }
        }
    }

    /// Whether `service`'s token on `cell` is on the bus now, as the router answers a
    /// liveliness query ([`cell_watch::look_up`]); a look-up nothing answers is asked again, up
    /// to [`LOOKUP_TRIES`] times, and then counts as the token being there (the gateway's own
    /// link is in doubt, not the service).
    async fn service_alive(&self, cell: &str, service: &str) -> bool {
        for _ in 0..LOOKUP_TRIES {
            let answer = self.cells().await.unwrap_or_default();
            match cell_watch::look_up(cell, service, &answer) {
                Lookup::Alive => return true,
                Lookup::Gone => return false,
                Lookup::NoAnswer => tokio::time::sleep(LOOKUP_RETRY).await,
            }
        }
        tracing::warn!(%cell, %service, "no liveliness answer from the router: the service is not judged gone");
        true
    }

    async fn kinematics_alive(&self, cell: &str) -> Result<(), RunnerError> {
        let cells = self.cells().await?;
        let alive = cells
            .iter()
            .any(|(c, services)| c == cell && services.iter().any(|s| s == "kinematics"));
        if alive {
            Ok(())
        } else {
            Err(RunnerError::KinematicsGone {
                cell: cell.to_string(),
            })
        }
    }

    /// Scores a result that arrived and decides the job's end.
    async fn conclude(
        &self,
        job: &CellJob,
        result: TraceResult,
        cancel_reason: Option<String>,
    ) -> Ended {
        // The last progress report may arrive after the result: record the end as final.
        let last = self
            .store
            .get(&job.id)
            .ok()
            .flatten()
            .and_then(|j| j.progress);
        let mut done = last.unwrap_or_else(|| json!({}));
        done["phase"] = json!(
            match end_state(cancel_reason.clone(), result.success, String::new()).0 {
                JobState::Cancelled => "cancelled",
                JobState::Succeeded => "done",
                _ => "failed",
            }
        );
        if result.success {
            done["fraction"] = json!(1.0);
        }
        done["observations"] = json!(result.observations);
        if let Err(e) = self.store.set_progress(&job.id, &done) {
            tracing::error!(job = %job.id, "storing progress: {e}");
        }
        let truth = if self.camera_alive(&job.cell).await {
            self.bus
                .query(
                    &keys::ground_truth(&job.cell),
                    &Header::default(),
                    Duration::from_secs(2),
                )
                .await
                .ok()
        } else {
            None
        };
        let value = report::result_json(&result, truth.as_ref());
        let (state, error) = end_state(cancel_reason, result.success, result.reason);
        Ended {
            state,
            result: Some(value),
            error,
        }
    }
}

/// A job's end once its cell's result arrived: a cancel requested before wins over the cell's
/// own outcome (the cell reports a cancelled trace as a failure).
fn end_state(
    cancel_reason: Option<String>,
    success: bool,
    failure_reason: String,
) -> (JobState, Option<String>) {
    match cancel_reason {
        Some(reason) => (JobState::Cancelled, Some(reason)),
        None if success => (JobState::Succeeded, None),
        None => (JobState::Failed, Some(failure_reason)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::JobEvent;

    #[tokio::test(flavor = "multi_thread")]
    async fn a_job_task_that_panics_fails_its_job_and_frees_its_cell() {
        let dir = tempfile::tempdir().unwrap();
        let store = Arc::new(JobStore::open(&dir.path().join("jobs.db")).unwrap());
        let bus = Bus::open(&Default::default(), &crate::GATEWAY.parse().unwrap())
            .await
            .unwrap();
        let runner = Runner::new(bus, store.clone());
        // A job as the dispatcher leaves it while its task drives it.
        let stored = store
            .create(&"cell-1".parse().unwrap(), TraceMode::Acute)
            .unwrap();
        let job = CellJob::of(&stored).unwrap();
        assert!(
            store
                .transition(&job.id, JobState::Queued, JobState::Running, None)
                .unwrap()
        );
        runner.busy_cells.lock().insert(job.cell.clone());
        let (cancel, _) = watch::channel(None);
        runner.active.lock().insert(
            job.id.clone(),
            Active {
                cell: job.cell.clone(),
                cancel,
            },
        );
        let mut events = store.subscribe();
        let task = tokio::spawn(async { panic!("a bug while driving the job") });
        tokio::spawn({
            let (runner, job) = (runner.clone(), job.clone());
            async move { runner.supervise(job, task).await }
        });
        // The job's failure is stored before the cell is freed: wait for it, then look.
        let failed = tokio::time::timeout(Duration::from_secs(10), async {
            loop {
                match events.recv().await.unwrap() {
                    JobEvent::State {
                        job_id,
                        state,
                        error,
                    } if job_id == job.id => {
                        break (state, error);
                    }
                    _ => {}
                }
            }
        })
        .await
        .expect("the job did not end within 10 s of its task's panic");
        assert_eq!(failed.0, JobState::Failed);
        let error = failed.1.unwrap();
        assert!(error.contains("internal error"), "{error}");
        assert!(error.contains("a bug while driving the job"), "{error}");
        let stored = store.get(&job.id).unwrap().unwrap();
        assert_eq!(stored.state, JobState::Failed);
        let freed = tokio::time::timeout(Duration::from_secs(10), async {
            while runner.busy_cells.lock().contains(&job.cell) {
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
        })
        .await;
        assert!(freed.is_ok(), "cell-1 is still busy");
        assert!(runner.current_jobs().is_empty());
    }

    #[test]
    fn a_requested_cancel_decides_the_end_over_the_cells_outcome() {
        assert_eq!(
            end_state(Some("e-stop of cell c".into()), false, "cancelled".into()),
            (JobState::Cancelled, Some("e-stop of cell c".into()))
        );
        assert_eq!(
            end_state(None, true, String::new()),
            (JobState::Succeeded, None)
        );
        assert_eq!(
            end_state(None, false, "lost the edge".into()),
            (JobState::Failed, Some("lost the edge".into()))
        );
    }
}
