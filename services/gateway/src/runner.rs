//! Runs jobs on their cells over the bus. A dispatcher starts each queued job when its cell is
//! free (a busy cell queues work), asks the cell's kinematics service to start the trace, records
//! its progress, and when the result arrives scores it against the scene's ground truth and
//! stores it. A job may be cancelled (through the cell's trace/cancel key) and a cell's arm, or
//! every arm, stopped at once (e-stop).
//!
//! The runner watches liveliness ([`Runner::watch_cells`], judged by [`crate::cell_watch`]): when
//! a running job's kinematics goes away while the gateway still reaches the bus, the job fails
//! at once naming it and the cell's arm gets a Stop; when another of the cell's services goes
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

use crate::cell_watch::{self, CellEvent, CellWatch, KINEMATICS, Lookup};
use crate::fleet_jobs::{self, point_of};
use crate::recorder::{Recorder, RecordingSettings};
use crate::report;
use crate::resync::{self, Reconciled};
use crate::store::{Job, JobState, JobStore};
use edgetrace_bus::{Bus, CellId, keys};
use edgetrace_proto::v1::{
    CellInfo, EmergencyStop, Header, TraceCancel, TraceProgress, TraceResult, TraceStart,
    TraceStatus,
};
use serde_json::{Value, json};
use std::collections::{HashMap, HashSet};
use std::sync::{Arc, Mutex};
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
    #[error(transparent)]
    Mode(#[from] edgetrace_proto::UnknownName),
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
    cell: String,
    cancel: watch::Sender<Option<String>>,
}

#[derive(Clone)]
pub struct Runner {
    bus: Bus,
    store: Arc<JobStore>,
    busy_cells: Arc<Mutex<HashSet<String>>>,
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
    async fn start_recording(&self, job: &Job) -> Option<Recorder> {
        let settings = self.recording.as_ref()?;
        let cell: CellId = job.cell.parse().ok()?;
        let t_world_base = self
            .cell_info(&job.cell)
            .await
            .ok()
            .and_then(|i| i.t_world_base);
        match Recorder::start(
            &self.bus,
            &cell,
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
            .unwrap()
            .iter()
            .map(|(job, a)| (a.cell.clone(), job.clone()))
            .collect()
    }

    /// Re-attaches jobs left running by a previous gateway, then starts queued jobs whose cells
    /// are free, forever.
    pub async fn dispatch_forever(self) {
        match self.store.in_state(JobState::Running) {
            Ok(jobs) => {
                for job in jobs {
                    tracing::warn!(job = %job.id, cell = %job.cell, "job was running when the gateway stopped; re-attaching");
                    self.busy_cells.lock().unwrap().insert(job.cell.clone());
                    let runner = self.clone();
                    tokio::spawn(async move { runner.run_job(job, Start::Resume).await });
                }
            }
            Err(e) => tracing::error!("reading running jobs: {e}"),
        }
        loop {
            match self.store.in_state(JobState::Queued) {
                Ok(jobs) => {
                    for job in jobs {
                        let free = self.busy_cells.lock().unwrap().insert(job.cell.clone());
                        if free {
                            let runner = self.clone();
                            tokio::spawn(async move { runner.run_job(job, Start::Fresh).await });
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
    pub async fn cell_info(&self, cell: &str) -> Result<CellInfo, RunnerError> {
        let id: CellId = cell.parse()?;
        self.bus
            .query(&keys::cell_info(&id), &Header::default(), INFO_TIMEOUT)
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
        let active = self.active.lock().unwrap();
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
    pub async fn stop_arm(&self, cell: &str, reason: &str) -> Result<(), RunnerError> {
        let cell: CellId = cell.parse()?;
        let publisher = self.bus.publisher_commands(keys::arm_estop(&cell)).await?;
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
                let sent = runner.stop_arm(&cell, &reason).await;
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

    async fn run_job(&self, job: Job, start: Start) {
        let (cancel, cancelled) = watch::channel(None);
        self.active.lock().unwrap().insert(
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
        self.active.lock().unwrap().remove(&job.id);
        self.busy_cells.lock().unwrap().remove(&job.cell);
        self.wake();
    }

    /// Runs (or resumes) one job to its end; `None` if it was cancelled before it started.
    async fn drive(
        &self,
        job: &Job,
        start: Start,
        mut cancelled: watch::Receiver<Option<String>>,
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
        let bus_error = |e: edgetrace_bus::BusError| Ended::failed(e.to_string());
        let cell: CellId = match job.cell.parse() {
            Ok(cell) => cell,
            Err(e) => return Some(Ended::failed(format!("{e}"))),
        };
        // Subscribe before starting, so no report (and no liveliness verdict) is missed.
        let mut events = self.events.subscribe();
        let progress = match self.bus.subscribe(keys::trace_progress(&cell)).await {
            Ok(s) => s,
            Err(e) => return Some(bus_error(e)),
        };
        let results = match self.bus.subscribe(keys::trace_result(&cell)).await {
            Ok(s) => s,
            Err(e) => return Some(bus_error(e)),
        };
        // Answers to `trace/status` queries, asked after a restart or a lost link.
        let (status_sender, mut statuses) = mpsc::channel(4);
        let mut evidence: Option<(Instant, &str)> = None;
        match start {
            Start::Fresh => {
                if let Err(e) = self.start_trace(job).await {
                    return Some(Ended::failed(e.to_string()));
                }
            }
            Start::Resume => {
                if let Err(reason) = self.kinematics_alive(&job.cell).await {
                    return Some(Ended::failed(format!(
                        "the gateway restarted while this job was running and could not re-attach: {reason}"
                    )));
                }
                self.ask_status(&cell, status_sender.clone());
                evidence = Some((
                    Instant::now() + REATTACH_WINDOW,
                    "the gateway restarted while this job was running",
                ));
            }
        }
        let trace_deadline = Instant::now() + TRACE_TIMEOUT;
        let mut quiet_deadline = Instant::now() + QUIET_AFTER;
        // Whether the gateway's session reaches the bus, as the cell watch last said.
        let mut link_up = true;
        let mut cancel_deadline = None;
        let mut cancel_reason: Option<String> = None;
        // A cell service other than the kinematics that went away, and until when the cell
        // has to end the job itself.
        let mut service_gone: Option<(String, Instant)> = None;
        let result = loop {
            tokio::select! {
                report = progress.recv() => {
                    let report = match report { Ok(r) => r, Err(e) => return Some(bus_error(e)) };
                    if report.job_id == job.id {
                        evidence = None;
                        quiet_deadline = Instant::now() + QUIET_AFTER;
                        self.store_progress(job, &report);
                    }
                }
                result = results.recv() => {
                    let result = match result { Ok(r) => r, Err(e) => return Some(bus_error(e)) };
                    if result.job_id == job.id {
                        break result;
                    }
                }
                event = events.recv() => match event {
                    Ok(CellEvent::Gone { cell, service }) if cell == job.cell && service == KINEMATICS => {
                        return Some(self.service_went_away(job, &service).await);
                    }
                    Ok(CellEvent::Gone { cell, service }) if cell == job.cell && JOB_SERVICES.contains(&service.as_str()) => {
                        if service_gone.is_none() {
                            service_gone = Some((service, Instant::now() + CELL_GRACE));
                        }
                    }
                    // Back before the grace ran out: a link that blinks (the TLS drops in
                    // docs/deployment.md) is not a loss, and a later loss gets a grace of its own.
                    Ok(CellEvent::Back { cell, service }) if cell == job.cell
                        && service_gone.as_ref().is_some_and(|(gone, _)| *gone == service) => {
                        tracing::warn!(job = %job.id, "cell {}'s {service} is back: the job carries on", job.cell);
                        service_gone = None;
                    }
                    Ok(CellEvent::Resync { cell: resynced }) if resynced == job.cell => {
                        tracing::info!(job = %job.id, %cell, "asking the cell how the job stands");
                        self.ask_status(&cell, status_sender.clone());
                        evidence = Some((
                            Instant::now() + REATTACH_WINDOW,
                            "the gateway lost the bus while this job was running",
                        ));
                    }
                    // The link, not the service: what went with it is not judged, and
                    // silence says nothing until it is back (and a resync asks the cell).
                    Ok(CellEvent::LinkLost { .. }) => {
                        service_gone = None;
                        evidence = None;
                        link_up = false;
                    }
                    Ok(CellEvent::LinkBack) => {
                        link_up = true;
                        quiet_deadline = Instant::now() + QUIET_AFTER;
                    }
                    Ok(_) => {}
                    Err(broadcast::error::RecvError::Lagged(n)) => {
                        tracing::warn!(job = %job.id, "missed {n} liveliness events: asking the cell how the job stands");
                        self.ask_status(&cell, status_sender.clone());
                    }
                    // The runner holds the sender: it does not close while a job is driven.
                    Err(broadcast::error::RecvError::Closed) => {}
                },
                status = statuses.recv() => {
                    // The runner holds a sender too: `None` cannot come.
                    let Some(status) = status else { continue };
                    match status {
                        Ok(status) => match resync::reconcile(&job.id, &status) {
                            Reconciled::Ended(result) => {
                                tracing::info!(job = %job.id, "the cell had ended the job: applying its result");
                                break result;
                            }
                            Reconciled::Running(report) => {
                                evidence = None;
                                quiet_deadline = Instant::now() + QUIET_AFTER;
                                if let Some(report) = report {
                                    self.store_progress(job, &report);
                                }
                            }
                            Reconciled::Unknown { running, recent } => {
                                return Some(Ended::failed(resync::unknown_reason(
                                    &job.cell,
                                    &job.id,
                                    running.as_deref(),
                                    recent,
                                )));
                            }
                        },
                        // No answer: the evidence window decides.
                        Err(e) => tracing::warn!(job = %job.id, "no trace status from cell {}: {e}", job.cell),
                    }
                }
                changed = cancelled.changed(), if cancel_reason.is_none() => {
                    let reason = match changed {
                        Ok(()) => cancelled.borrow().clone(),
                        Err(_) => None,
                    };
                    let Some(reason) = reason else { continue };
                    match self.cancel_trace(job).await {
                        Ok(()) => {}
                        Err(why) => {
                            // The cell is not tracing it (or did not answer): nothing more will come.
                            return Some(Ended {
                                state: JobState::Cancelled,
                                result: None,
                                error: Some(format!("{reason} ({why})")),
                            });
                        }
                    }
                    cancel_reason = Some(reason);
                    cancel_deadline = Some(Instant::now() + CANCEL_GRACE);
                }
                _ = until(service_gone.as_ref().map(|(_, at)| *at)) => {
                    let service = service_gone.take().map(|(s, _)| s).unwrap_or_default();
                    if self.service_alive(&job.cell, &service).await {
                        tracing::warn!(job = %job.id, "cell {}'s {service} is back within {CELL_GRACE:?}: the job carries on", job.cell);
                        continue;
                    }
                    return Some(self.service_went_away(job, &service).await);
                }
                _ = until(evidence.map(|(at, _)| at)) => {
                    let what = evidence.map(|(_, what)| what).unwrap_or_default();
                    return Some(Ended::failed(format!(
                        "{what}, and cell {} reported nothing of it within {} s (no trace status, no progress): it may have finished or stopped unobserved",
                        job.cell,
                        REATTACH_WINDOW.as_secs()
                    )));
                }
                _ = until(cancel_deadline) => {
                    return Some(Ended {
                        state: JobState::Cancelled,
                        result: None,
                        error: Some(format!("{} (the cell sent no result within {} s)", cancel_reason.clone().unwrap_or_default(), CANCEL_GRACE.as_secs())),
                    });
                }
                _ = tokio::time::sleep_until(quiet_deadline) => {
                    quiet_deadline = Instant::now() + QUIET_AFTER;
                    if evidence.is_none() && link_up {
                        tracing::info!(job = %job.id, "cell {} sent nothing for {} s: asking how the job stands", job.cell, QUIET_AFTER.as_secs());
                        self.ask_status(&cell, status_sender.clone());
                        evidence = Some((
                            Instant::now() + REATTACH_WINDOW,
                            "the cell went quiet while this job was running",
                        ));
                    }
                }
                _ = tokio::time::sleep_until(trace_deadline) => {
                    return Some(Ended::failed(format!("no result from cell {} within {} s", job.cell, TRACE_TIMEOUT.as_secs())));
                }
            }
        };
        Some(self.conclude(job, result, cancel_reason).await)
    }

    /// Stores a progress report of `job`.
    fn store_progress(&self, job: &Job, report: &TraceProgress) {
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
    async fn service_went_away(&self, job: &Job, service: &str) -> Ended {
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

    async fn start_trace(&self, job: &Job) -> Result<(), RunnerError> {
        let region = |end: &str| {
            job.plan
                .as_ref()
                .and_then(|p| point_of(&p[end]))
                .map(|p| edgetrace_proto::vec3_from_point(&p))
        };
        let request = TraceStart {
            header: None,
            job_id: job.id.clone(),
            mode: edgetrace_proto::v1::TraceMode::parse(&job.mode)? as i32,
            region_start_world: region("start"),
            region_end_world: region("end"),
        };
        let reply = self
            .bus
            .query(
                &keys::trace_start(&job.cell.parse::<CellId>()?),
                &request,
                REQUEST_TIMEOUT,
            )
            .await
            .map_err(|source| RunnerError::NotTaken {
                cell: job.cell.clone(),
                source,
            })?;
        if reply.accepted {
            Ok(())
        } else {
            Err(RunnerError::Refused {
                cell: job.cell.clone(),
                reason: reply.reason,
            })
        }
    }

    /// Asks the cell to cancel the job's trace; the kinematics service stops the arm. If the cell
    /// does not answer, the arm is stopped directly.
    async fn cancel_trace(&self, job: &Job) -> Result<(), RunnerError> {
        let request = TraceCancel {
            job_id: job.id.clone(),
        };
        let reply = self
            .bus
            .query(
                &keys::trace_cancel(&job.cell.parse::<CellId>()?),
                &request,
                REQUEST_TIMEOUT,
            )
            .await;
        match reply {
            Ok(ack) if ack.accepted => Ok(()),
            Ok(ack) => Err(RunnerError::CancelRefused {
                cell: job.cell.clone(),
                reason: ack.reason,
            }),
            Err(source) => {
                let stopped = self.stop_arm(&job.cell, "job cancelled").await;
                Err(RunnerError::CancelUnanswered {
                    cell: job.cell.clone(),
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
        job: &Job,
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
        let truth = match job.cell.parse::<CellId>() {
            Ok(cell) if self.camera_alive(&cell).await => self
                .bus
                .query(
                    &keys::ground_truth(&cell),
                    &Header::default(),
                    Duration::from_secs(2),
                )
                .await
                .ok(),
            _ => None,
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
