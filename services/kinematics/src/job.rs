//! The cell's jobs: accepting a `trace/start` (one job at a time), running its trace on a
//! supervised task (a panic still ends the job, failed, with the arm stopped and the cell
//! freed), cancelling or halting it from outside, publishing its one `trace/result` and keeping
//! the book `trace/status` answers from. A job that fails while (or after) this cell's session
//! lost the router says so in its reason: the arm's watchdog, which then stops it, names only
//! the silence.

use crate::error::{Halt, TraceError};
use crate::status::StatusBook;
use crate::tracer::{self, Tracer};
use edgetrace_bus::Publisher;
use edgetrace_planning::region::Region;
use edgetrace_proto::point_from_vec3;
use edgetrace_proto::v1::{Ack, TraceMode, TraceResult, TraceStart};
use parking_lot::Mutex;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::watch;

/// The job running on this cell, if any, and the switch that halts it.
type Running = Option<(String, watch::Sender<Option<Halt>>)>;

/// A failed job's `reason`, with a note when this cell's session was found without the router
/// (`unlinked_at`, the last time) after the job `started`. How long the link was down is not
/// said: the data session notices a router that went only when its lease runs out.
pub fn with_link_loss(reason: &str, unlinked_at: Option<Instant>, started: Instant) -> String {
    match unlinked_at {
        Some(at) if at >= started => format!(
            "{reason} (this cell's kinematics lost its link to the router during the job: what it sent the arm meanwhile went nowhere)"
        ),
        _ => reason.to_string(),
    }
}

/// A cell's jobs. Shared by the service's tasks.
pub struct Jobs {
    tracer: Arc<Tracer>,
    running: Mutex<Running>,
    results: Publisher<TraceResult>,
    book: Arc<Mutex<StatusBook>>,
    /// When this cell's session was last found without a router.
    unlinked_at: Mutex<Option<Instant>>,
}

fn refuse(reason: String) -> Ack {
    Ack {
        accepted: false,
        reason,
    }
}

const ACCEPTED: Ack = Ack {
    accepted: true,
    reason: String::new(),
};

impl Jobs {
    pub fn new(
        tracer: Arc<Tracer>,
        results: Publisher<TraceResult>,
        book: Arc<Mutex<StatusBook>>,
    ) -> Arc<Self> {
        Arc::new(Self {
            tracer,
            running: Mutex::new(None),
            results,
            book,
            unlinked_at: Mutex::new(None),
        })
    }

    /// This cell's session was found without a router at `at` (the liveliness watch looks).
    pub fn unlinked(&self, at: Instant) {
        *self.unlinked_at.lock() = Some(at);
    }

    /// The job running now, if one is.
    pub fn running(&self) -> Option<String> {
        self.lock().as_ref().map(|(job, _)| job.clone())
    }

    fn lock(&self) -> parking_lot::MutexGuard<'_, Running> {
        self.running.lock()
    }

    /// Accepts `request` and starts its trace, or says why not.
    pub fn accept(self: &Arc<Self>, request: TraceStart) -> Ack {
        if request.job_id.is_empty() {
            return refuse("job_id is empty".into());
        }
        let mode = match TraceMode::of_wire(request.mode) {
            Ok(mode) => mode,
            Err(e) => return refuse(format!("this cell cannot trace it: {e}")),
        };
        let (switch, halt) = watch::channel(None);
        {
            let mut running = self.lock();
            if let Some((job, _)) = running.as_ref() {
                return refuse(format!("cell is busy with job {job}"));
            }
            *running = Some((request.job_id.clone(), switch));
        }
        self.book.lock().started(&request.job_id);
        let region = match (&request.region_start_world, &request.region_end_world) {
            (Some(start), Some(end)) => Some(Region {
                start: point_from_vec3(start),
                end: point_from_vec3(end),
            }),
            _ => None,
        };
        let job = request.job_id;
        let traced = {
            let (tracer, job) = (self.tracer.clone(), job.clone());
            tokio::spawn(async move {
                tracer::trace(&tracer.context, &tracer.link, &job, mode, region, halt).await
            })
        };
        let jobs = self.clone();
        let started = Instant::now();
        // The trace runs in a task of its own, supervised: if it panics, the job still ends.
        tokio::spawn(async move {
            let mut result = match traced.await {
                Ok(result) => result,
                Err(e) => {
                    let error = TraceError::Panicked(e.to_string());
                    tracing::error!(%job, "{error}");
                    if let Err(e) = jobs.tracer.link.arm.stop(&error.to_string()).await {
                        tracing::error!("stopping the arm: {e}");
                    }
                    TraceResult {
                        header: Some(jobs.tracer.context.header.now()),
                        job_id: job.clone(),
                        success: false,
                        reason: error.to_string(),
                        ..Default::default()
                    }
                }
            };
            if !result.success {
                let unlinked_at = *jobs.unlinked_at.lock();
                result.reason = with_link_loss(&result.reason, unlinked_at, started);
            }
            jobs.ended(result).await;
        });
        ACCEPTED
    }

    async fn ended(&self, result: TraceResult) {
        if !result.success {
            tracing::warn!(job = %result.job_id, "trace failed: {}", result.reason);
        }
        self.book.lock().ended(&result);
        if let Err(e) = self.results.put(&result).await {
            tracing::error!("publishing the trace result: {e}");
        }
        *self.lock() = None;
    }

    /// Cancels `job` if it is the one running.
    pub fn cancel(&self, job: &str) -> Ack {
        match self.lock().as_ref() {
            Some((running, switch)) if running == job => {
                switch.send_replace(Some(Halt::Cancelled));
                ACCEPTED
            }
            _ => refuse(format!("job {job} is not running on this cell")),
        }
    }

    /// Halts the running job, if any, for `why`: the arm is stopped at once (the trace stops it
    /// too, and ends the job saying why). Returns the job halted.
    pub async fn halt(&self, why: Halt) -> Option<String> {
        let job = self.lock().as_ref().map(|(job, switch)| {
            switch.send_replace(Some(why.clone()));
            job.clone()
        })?;
        tracing::warn!(%job, "halting the trace: {}", why.error());
        if let Err(e) = self.tracer.link.arm.stop(&why.stop_reason()).await {
            tracing::error!("stopping the arm: {e}");
        }
        Some(job)
    }

    /// Waits up to `timeout` for the running job, if any, to end; whether it did.
    pub async fn wait_ended(&self, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        while self.running().is_some() {
            if Instant::now() >= deadline {
                return false;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failed_jobs_reason_tells_of_a_link_loss_during_it_only() {
        let started = Instant::now();
        let watchdog = "arm: watchdog: no command for 0.201 s during trajectory 7";
        assert_eq!(with_link_loss(watchdog, None, started), watchdog);
        let before = started - Duration::from_secs(60);
        assert_eq!(with_link_loss(watchdog, Some(before), started), watchdog);
        let during = started + Duration::from_secs(10);
        let told = with_link_loss(watchdog, Some(during), started);
        assert!(told.starts_with(watchdog), "{told}");
        assert!(
            told.contains("lost its link to the router during the job"),
            "{told}"
        );
    }
}
