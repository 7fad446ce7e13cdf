//! One job driven to its end, by phase: [`Drive::begin`] subscribes to the cell's reports and
//! starts the trace (or re-attaches after a gateway restart); then, until the job ends,
//! [`Drive::next`] waits for whatever comes first — a progress report, the result, a liveliness
//! verdict, a status answer, a cancel, a deadline — and [`Drive::handle`] decides what it means.

use super::{
    CANCEL_GRACE, CELL_GRACE, CellJob, Ended, JOB_SERVICES, QUIET_AFTER, REATTACH_WINDOW,
    RESULT_AFTER_KINEMATICS, Runner, RunnerError, Start, TRACE_TIMEOUT, until,
};
use crate::cell_watch::{CellEvent, KINEMATICS};
use crate::resync::{self, Reconciled};
use crate::store::JobState;
use edgetrace_bus::{BusError, Every, keys};
use edgetrace_proto::v1::{TraceProgress, TraceResult, TraceStatus};
use tokio::sync::{broadcast, mpsc, watch};
use tokio::time::Instant;

/// How a drive ends: the cell's result (to be scored), or the job's end without one.
pub(super) type Outcome = Result<TraceResult, Ended>;

/// What came first while the job ran.
enum Heard {
    Progress(Result<TraceProgress, BusError>),
    /// Boxed: a result is many times the size of the rest.
    Result(Box<Result<TraceResult, BusError>>),
    Cell(Result<CellEvent, broadcast::error::RecvError>),
    Status(Option<Result<TraceStatus, RunnerError>>),
    /// A cancel was asked for, with its reason.
    Cancel(Option<String>),
    Deadline(Deadline),
}

/// The deadlines a running job has.
enum Deadline {
    /// The grace of a cell whose camera, detector or arm-driver went away.
    ServiceGrace,
    /// The time a result the cell's kinematics sent before it went away has to arrive.
    KinematicsResult,
    /// The window in which the cell has to show it still traces the job.
    Evidence,
    /// The time the cell has to send its result after a cancel.
    CancelGrace,
    /// The cell sent nothing for [`QUIET_AFTER`].
    Quiet,
    /// The whole trace's, [`TRACE_TIMEOUT`].
    Trace,
}

/// A job being driven: what it listens to, and what it waits for until when.
pub(super) struct Drive<'a> {
    runner: &'a Runner,
    job: &'a CellJob,
    events: broadcast::Receiver<CellEvent>,
    progress: Every<TraceProgress>,
    results: Every<TraceResult>,
    /// Answers to `trace/status` queries, asked after a restart or a lost link.
    status_sender: mpsc::Sender<Result<TraceStatus, RunnerError>>,
    statuses: mpsc::Receiver<Result<TraceStatus, RunnerError>>,
    cancelled: watch::Receiver<Option<String>>,
    /// Until when the cell has to show it still traces the job, and why it was asked.
    evidence: Option<(Instant, &'static str)>,
    trace_deadline: Instant,
    quiet_deadline: Instant,
    /// Whether the gateway's session reaches the bus, as the cell watch last said.
    link_up: bool,
    /// The cancel asked for, and until when the cell has to send its (partial) result.
    cancel: Option<(String, Instant)>,
    /// A cell service other than the kinematics that went away, and until when the cell has to
    /// end the job itself.
    service_gone: Option<(String, Instant)>,
    /// The cell's kinematics went away (the arm stop is sent): how the job ends unless the
    /// result it sent before it went arrives by then.
    kinematics_gone: Option<(Ended, Instant)>,
}

impl<'a> Drive<'a> {
    /// Subscribes to the job's cell (before starting, so no report and no liveliness verdict is
    /// missed), then starts the trace, or after a restart asks the cell how the job stands.
    pub(super) async fn begin(
        runner: &'a Runner,
        job: &'a CellJob,
        start: Start,
        cancelled: watch::Receiver<Option<String>>,
    ) -> Result<Self, Ended> {
        let bus_error = |e: BusError| Ended::failed(e.to_string());
        let events = runner.events.subscribe();
        let progress = runner
            .bus
            .subscribe(keys::trace_progress(&job.cell))
            .await
            .map_err(bus_error)?;
        let results = runner
            .bus
            .subscribe(keys::trace_result(&job.cell))
            .await
            .map_err(bus_error)?;
        let (status_sender, statuses) = mpsc::channel(4);
        let mut drive = Self {
            runner,
            job,
            events,
            progress,
            results,
            status_sender,
            statuses,
            cancelled,
            evidence: None,
            trace_deadline: Instant::now() + TRACE_TIMEOUT,
            quiet_deadline: Instant::now() + QUIET_AFTER,
            link_up: true,
            cancel: None,
            service_gone: None,
            kinematics_gone: None,
        };
        match start {
            Start::Fresh => runner
                .start_trace(job)
                .await
                .map_err(|e| Ended::failed(e.to_string()))?,
            Start::Resume => {
                if let Err(reason) = runner.kinematics_alive(&job.cell).await {
                    return Err(Ended::failed(format!(
                        "the gateway restarted while this job was running and could not re-attach: {reason}"
                    )));
                }
                drive.ask_status(Some("the gateway restarted while this job was running"));
            }
        }
        drive.trace_deadline = Instant::now() + TRACE_TIMEOUT;
        drive.quiet_deadline = Instant::now() + QUIET_AFTER;
        Ok(drive)
    }

    /// Follows the job until it ends; also the reason of a cancel asked for meanwhile.
    pub(super) async fn until_ended(mut self) -> (Outcome, Option<String>) {
        let outcome = loop {
            let heard = self.next().await;
            if let Some(outcome) = self.handle(heard).await {
                break outcome;
            }
        };
        (outcome, self.cancel.map(|(reason, _)| reason))
    }

    /// Whatever comes first.
    async fn next(&mut self) -> Heard {
        tokio::select! {
            report = self.progress.recv() => Heard::Progress(report),
            result = self.results.recv() => Heard::Result(Box::new(result)),
            event = self.events.recv() => Heard::Cell(event),
            status = self.statuses.recv() => Heard::Status(status),
            changed = self.cancelled.changed(), if self.cancel.is_none() => Heard::Cancel(match changed {
                Ok(()) => self.cancelled.borrow().clone(),
                Err(_) => None,
            }),
            _ = until(self.service_gone.as_ref().map(|(_, at)| *at)) => Heard::Deadline(Deadline::ServiceGrace),
            _ = until(self.kinematics_gone.as_ref().map(|(_, at)| *at)) => Heard::Deadline(Deadline::KinematicsResult),
            _ = until(self.evidence.map(|(at, _)| at)) => Heard::Deadline(Deadline::Evidence),
            _ = until(self.cancel.as_ref().map(|(_, at)| *at)) => Heard::Deadline(Deadline::CancelGrace),
            _ = tokio::time::sleep_until(self.quiet_deadline) => Heard::Deadline(Deadline::Quiet),
            _ = tokio::time::sleep_until(self.trace_deadline) => Heard::Deadline(Deadline::Trace),
        }
    }

    /// What `heard` means for the job: `None` while it carries on.
    async fn handle(&mut self, heard: Heard) -> Option<Outcome> {
        let job = self.job;
        match heard {
            Heard::Progress(Err(e)) => Some(Err(Ended::failed(e.to_string()))),
            Heard::Progress(Ok(report)) => {
                if report.job_id == job.id {
                    self.heard_from_cell();
                    self.runner.store_progress(job, &report);
                }
                None
            }
            Heard::Result(result) => match *result {
                Err(e) => Some(Err(Ended::failed(e.to_string()))),
                Ok(result) => (result.job_id == job.id).then_some(Ok(result)),
            },
            Heard::Cell(event) => self.on_cell_event(event).await,
            Heard::Status(status) => self.on_status(status?),
            Heard::Cancel(reason) => self.on_cancel(reason?).await,
            Heard::Deadline(deadline) => self.on_deadline(deadline).await,
        }
    }

    /// The cell said something of the job: it is still traced.
    fn heard_from_cell(&mut self) {
        self.evidence = None;
        self.quiet_deadline = Instant::now() + QUIET_AFTER;
    }

    /// Asks the cell for its `trace/status`; with `why`, the cell has [`REATTACH_WINDOW`] to
    /// show it still traces the job.
    fn ask_status(&mut self, why: Option<&'static str>) {
        self.runner
            .ask_status(&self.job.cell, self.status_sender.clone());
        if let Some(why) = why {
            self.evidence = Some((Instant::now() + REATTACH_WINDOW, why));
        }
    }

    async fn on_cell_event(
        &mut self,
        event: Result<CellEvent, broadcast::error::RecvError>,
    ) -> Option<Outcome> {
        let job = self.job;
        match event {
            // The arm is stopped at once; the job's end waits a moment for the result the
            // kinematics may have sent just before it went (a SIGTERM's "shut down").
            Ok(CellEvent::Gone { cell, service }) if cell == job.cell && service == KINEMATICS => {
                if self.kinematics_gone.is_none() {
                    let ended = self.runner.service_went_away(job, &service).await;
                    self.kinematics_gone = Some((ended, Instant::now() + RESULT_AFTER_KINEMATICS));
                }
            }
            Ok(CellEvent::Gone { cell, service })
                if cell == job.cell && JOB_SERVICES.contains(&service.as_str()) =>
            {
                if self.service_gone.is_none() {
                    self.service_gone = Some((service, Instant::now() + CELL_GRACE));
                }
            }
            // Back before the grace ran out: a link that blinks (the TLS drops in
            // docs/deployment.md) is not a loss, and a later loss gets a grace of its own.
            Ok(CellEvent::Back { cell, service })
                if cell == job.cell
                    && self
                        .service_gone
                        .as_ref()
                        .is_some_and(|(gone, _)| *gone == service) =>
            {
                tracing::warn!(job = %job.id, "cell {}'s {service} is back: the job carries on", job.cell);
                self.service_gone = None;
            }
            Ok(CellEvent::Resync { cell }) if cell == job.cell => {
                tracing::info!(job = %job.id, cell = %job.cell, "asking the cell how the job stands");
                self.ask_status(Some("the gateway lost the bus while this job was running"));
            }
            // The link, not the service: what went with it is not judged, and silence says
            // nothing until it is back (and a resync asks the cell).
            Ok(CellEvent::LinkLost { .. }) => {
                self.service_gone = None;
                self.evidence = None;
                self.link_up = false;
            }
            Ok(CellEvent::LinkBack) => {
                self.link_up = true;
                self.quiet_deadline = Instant::now() + QUIET_AFTER;
            }
            Ok(_) => {}
            Err(broadcast::error::RecvError::Lagged(n)) => {
                tracing::warn!(job = %job.id, "missed {n} liveliness events: asking the cell how the job stands");
                self.ask_status(None);
            }
            // The runner holds the sender: it does not close while a job is driven.
            Err(broadcast::error::RecvError::Closed) => {}
        }
        None
    }

    /// The cell's answer to a `trace/status` query (the drive holds a sender too: the channel
    /// does not close).
    fn on_status(&mut self, status: Result<TraceStatus, RunnerError>) -> Option<Outcome> {
        let job = self.job;
        match status {
            Ok(status) => match resync::reconcile(&job.id, &status) {
                Reconciled::Ended(result) => {
                    tracing::info!(job = %job.id, "the cell had ended the job: applying its result");
                    return Some(Ok(*result));
                }
                Reconciled::Running(report) => {
                    self.heard_from_cell();
                    if let Some(report) = report {
                        self.runner.store_progress(job, &report);
                    }
                }
                Reconciled::Unknown { running, recent } => {
                    return Some(Err(Ended::failed(resync::unknown_reason(
                        &job.cell,
                        &job.id,
                        running.as_deref(),
                        recent,
                    ))));
                }
            },
            // No answer: the evidence window decides.
            Err(e) => {
                tracing::warn!(job = %job.id, "no trace status from cell {}: {e}", job.cell)
            }
        }
        None
    }

    /// A cancel asked for `reason`: the cell is asked to stop and has [`CANCEL_GRACE`] to send
    /// its partial result.
    async fn on_cancel(&mut self, reason: String) -> Option<Outcome> {
        if let Err(why) = self.runner.cancel_trace(self.job).await {
            // The cell is not tracing it (or did not answer): nothing more will come.
            return Some(Err(Ended {
                state: JobState::Cancelled,
                result: None,
                error: Some(format!("{reason} ({why})")),
            }));
        }
        self.cancel = Some((reason, Instant::now() + CANCEL_GRACE));
        None
    }

    async fn on_deadline(&mut self, deadline: Deadline) -> Option<Outcome> {
        let job = self.job;
        match deadline {
            Deadline::KinematicsResult => {
                let (ended, _) = self.kinematics_gone.take()?;
                Some(Err(ended))
            }
            Deadline::ServiceGrace => {
                let service = self.service_gone.take().map(|(s, _)| s).unwrap_or_default();
                if self.runner.service_alive(&job.cell, &service).await {
                    tracing::warn!(job = %job.id, "cell {}'s {service} is back within {CELL_GRACE:?}: the job carries on", job.cell);
                    return None;
                }
                Some(Err(self.runner.service_went_away(job, &service).await))
            }
            Deadline::Evidence => {
                let what = self.evidence.map(|(_, what)| what).unwrap_or_default();
                Some(Err(Ended::failed(format!(
                    "{what}, and cell {} reported nothing of it within {} s (no trace status, no progress): it may have finished or stopped unobserved",
                    job.cell,
                    REATTACH_WINDOW.as_secs()
                ))))
            }
            Deadline::CancelGrace => {
                let reason = self.cancel.take().map(|(r, _)| r).unwrap_or_default();
                Some(Err(Ended {
                    state: JobState::Cancelled,
                    result: None,
                    error: Some(format!(
                        "{reason} (the cell sent no result within {} s)",
                        CANCEL_GRACE.as_secs()
                    )),
                }))
            }
            Deadline::Quiet => {
                self.quiet_deadline = Instant::now() + QUIET_AFTER;
                if self.evidence.is_none() && self.link_up {
                    tracing::info!(job = %job.id, "cell {} sent nothing for {} s: asking how the job stands", job.cell, QUIET_AFTER.as_secs());
                    self.ask_status(Some("the cell went quiet while this job was running"));
                }
                None
            }
            Deadline::Trace => Some(Err(Ended::failed(format!(
                "no result from cell {} within {} s",
                job.cell,
                TRACE_TIMEOUT.as_secs()
            )))),
        }
    }
}
