//! Runs jobs on their cells over the bus. A dispatcher starts each queued job when its cell is
//! free (a busy cell queues work), asks the cell's kinematics service to start the trace, records
//! its progress, and when the result arrives scores it against the scene's ground truth and
//! stores it. A job may be cancelled (through the cell's trace/cancel key) and a cell's arm, or
//! every arm, stopped at once (e-stop).
//!
//! After a gateway restart, jobs the store still has running are re-attached: the runner listens
//! to the cell again, and a job it hears progress or the result of carries on. One whose cell is
//! gone, or says nothing of it within [`REATTACH_WINDOW`], fails with that reason.
//!
//! The parts of a fleet job are cell jobs like any other, started with the stretch of the edge
//! their cell is to trace; each dispatcher round also brings every fleet job up to date with its
//! parts ([`crate::fleet_jobs`]).

use crate::fleet_jobs::{self, point_of};
use crate::recorder::{Recorder, RecordingSettings};
use crate::report;
use crate::store::{Job, JobState, JobStore};
use edgetrace_bus::{Bus, keys};
use edgetrace_proto::v1::{
    Ack, ArmCommand, CellInfo, GroundTruth, Header, Stop, TraceCancel, TraceProgress, TraceResult,
    TraceStart, arm_command::Command,
};
use serde_json::{Value, json};
use std::collections::{HashMap, HashSet};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::{Notify, watch};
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
        keys::validate_name("cell", cell)?;
        self.bus
            .query(keys::cell_info(cell), &Header::default(), INFO_TIMEOUT)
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

    /// Publishes an arm Stop on `cell`'s arm command key.
    pub async fn stop_arm(&self, cell: &str, reason: &str) -> Result<(), RunnerError> {
        keys::validate_name("cell", cell)?;
        let publisher = self
            .bus
            .publisher::<ArmCommand>(keys::arm_command(cell))
            .await?;
        let command = ArmCommand {
            header: Some(edgetrace_bus::Header::new(self.bus.cell()).now()),
            command: Some(Command::Stop(Stop {
                reason: reason.to_string(),
            })),
        };
        Ok(publisher.put(&command).await?)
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
        // Subscribe before starting, so no report is missed.
        let progress = match self
            .bus
            .subscribe::<TraceProgress>(keys::trace_progress(&job.cell))
            .await
        {
            Ok(s) => s,
            Err(e) => return Some(bus_error(e)),
        };
        let results = match self
            .bus
            .subscribe::<TraceResult>(keys::trace_result(&job.cell))
            .await
        {
            Ok(s) => s,
            Err(e) => return Some(bus_error(e)),
        };
        let mut evidence_deadline = None;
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
                evidence_deadline = Some(Instant::now() + REATTACH_WINDOW);
            }
        }
        let trace_deadline = Instant::now() + TRACE_TIMEOUT;
        let mut cancel_deadline = None;
        let mut cancel_reason: Option<String> = None;
        let result = loop {
            tokio::select! {
                report = progress.recv() => {
                    let report = match report { Ok(r) => r, Err(e) => return Some(bus_error(e)) };
                    if report.job_id == job.id {
                        evidence_deadline = None;
                        let value = json!({
                            "phase": report.phase,
                            "fraction": report.fraction,
                            "traced_length_m": report.traced_length_m,
                            "observations": report.observations,
                            "message": report.message,
                        });
                        if let Err(e) = self.store.set_progress(&job.id, &value) {
                            tracing::error!(job = %job.id, "storing progress: {e}");
                        }
                    }
                }
                result = results.recv() => {
                    let result = match result { Ok(r) => r, Err(e) => return Some(bus_error(e)) };
                    if result.job_id == job.id {
                        break result;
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
                _ = until(evidence_deadline) => {
                    return Some(Ended::failed(format!(
                        "the gateway restarted while this job was running, and cell {} reported nothing of it within {} s: it may have finished or stopped unobserved",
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
                _ = tokio::time::sleep_until(trace_deadline) => {
                    return Some(Ended::failed(format!("no result from cell {} within {} s", job.cell, TRACE_TIMEOUT.as_secs())));
                }
            }
        };
        Some(self.conclude(job, result, cancel_reason).await)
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
            mode: job.mode.clone(),
            region_start_world: region("start"),
            region_end_world: region("end"),
        };
        let reply: Ack = self
            .bus
            .query(keys::trace_start(&job.cell), &request, REQUEST_TIMEOUT)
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
        let reply: Result<Ack, _> = self
            .bus
            .query(keys::trace_cancel(&job.cell), &request, REQUEST_TIMEOUT)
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
        let truth: Option<GroundTruth> = self
            .bus
            .query(
                keys::ground_truth(&job.cell),
                &Header::default(),
                Duration::from_secs(2),
            )
            .await
            .ok();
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
