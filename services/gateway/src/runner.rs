//! Runs jobs on their cells over the bus. A dispatcher starts each queued job when its cell is
//! free (a busy cell queues work), asks the cell's kinematics service to start the trace, records
//! its progress, and when the result arrives scores it against the scene's ground truth and
//! stores it.

use crate::report;
use crate::store::{Job, JobState, JobStore};
use edgetrace_bus::{Bus, keys};
use edgetrace_proto::v1::{Ack, GroundTruth, Header, TraceProgress, TraceResult, TraceStart};
use serde_json::json;
use std::collections::HashSet;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::Notify;

/// How long a cell may take to accept a trace.
const START_TIMEOUT: Duration = Duration::from_secs(5);
/// How long a trace may run before the gateway gives up on it.
const TRACE_TIMEOUT: Duration = Duration::from_secs(30 * 60);
/// How long the liveliness query for the fleet waits for answers.
const LIVELINESS_TIMEOUT: Duration = Duration::from_millis(500);

#[derive(Clone)]
pub struct Runner {
    bus: Bus,
    store: Arc<JobStore>,
    busy_cells: Arc<Mutex<HashSet<String>>>,
    wake: Arc<Notify>,
}

impl Runner {
    pub fn new(bus: Bus, store: Arc<JobStore>) -> Self {
        Self {
            bus,
            store,
            busy_cells: Arc::new(Mutex::new(HashSet::new())),
            wake: Arc::new(Notify::new()),
        }
    }

    /// Tells the dispatcher a job was queued.
    pub fn wake(&self) {
        self.wake.notify_one();
    }

    /// Cells on the bus and the services each has alive.
    pub async fn cells(&self) -> Result<Vec<(String, Vec<String>)>, String> {
        let alive = self
            .bus
            .alive_services(LIVELINESS_TIMEOUT)
            .await
            .map_err(|e| e.to_string())?;
        let mut cells: Vec<(String, Vec<String>)> = Vec::new();
        for (cell, service) in alive {
            match cells.last_mut() {
                Some((last, services)) if *last == cell => services.push(service),
                _ => cells.push((cell, vec![service])),
            }
        }
        Ok(cells)
    }

    /// Starts queued jobs whose cells are free, forever.
    pub async fn dispatch_forever(self) {
        loop {
            match self.store.queued() {
                Ok(jobs) => {
                    for job in jobs {
                        let free = self.busy_cells.lock().unwrap().insert(job.cell.clone());
                        if free {
                            let runner = self.clone();
                            tokio::spawn(async move { runner.run_job(job).await });
                        }
                    }
                }
                Err(e) => tracing::error!("reading queued jobs: {e}"),
            }
            let _ = tokio::time::timeout(Duration::from_millis(500), self.wake.notified()).await;
        }
    }

    async fn run_job(&self, job: Job) {
        let outcome = self.trace(&job).await;
        let stored = match outcome {
            Ok((state, result, error)) => {
                self.store.finish(&job.id, state, &result, error.as_deref())
            }
            Err(reason) => self
                .store
                .set_state(&job.id, JobState::Failed, Some(&reason)),
        };
        if let Err(e) = stored {
            tracing::error!(job = %job.id, "storing the job's end: {e}");
        }
        self.busy_cells.lock().unwrap().remove(&job.cell);
        self.wake();
    }

    async fn trace(
        &self,
        job: &Job,
    ) -> Result<(JobState, serde_json::Value, Option<String>), String> {
        let store_error = |e: anyhow::Error| format!("job store: {e}");
        self.store
            .set_state(&job.id, JobState::Running, None)
            .map_err(store_error)?;
        let bus_error = |e: edgetrace_bus::BusError| e.to_string();
        // Subscribe before starting, so no report is missed.
        let progress = self
            .bus
            .subscribe::<TraceProgress>(keys::trace_progress(&job.cell))
            .await
            .map_err(bus_error)?;
        let results = self
            .bus
            .subscribe::<TraceResult>(keys::trace_result(&job.cell))
            .await
            .map_err(bus_error)?;
        let request = TraceStart {
            header: None,
            job_id: job.id.clone(),
            mode: job.mode.clone(),
        };
        let reply: Ack = self
            .bus
            .query(keys::trace_start(&job.cell), &request, START_TIMEOUT)
            .await
            .map_err(|e| format!("cell {} did not take the job: {e}", job.cell))?;
        if !reply.accepted {
            return Err(format!(
                "cell {} refused the job: {}",
                job.cell, reply.reason
            ));
        }
        let deadline = tokio::time::Instant::now() + TRACE_TIMEOUT;
        let result = loop {
            tokio::select! {
                report = progress.recv() => {
                    let report = report.map_err(bus_error)?;
                    if report.job_id == job.id {
                        let value = json!({
                            "phase": report.phase,
                            "fraction": report.fraction,
                            "traced_length_m": report.traced_length_m,
                            "observations": report.observations,
                            "message": report.message,
                        });
                        self.store.set_progress(&job.id, &value).map_err(store_error)?;
                    }
                }
                result = results.recv() => {
                    let result = result.map_err(bus_error)?;
                    if result.job_id == job.id {
                        break result;
                    }
                }
                _ = tokio::time::sleep_until(deadline) => {
                    return Err(format!("no result from cell {} within {} s", job.cell, TRACE_TIMEOUT.as_secs()));
                }
            }
        };
        // The last progress report may arrive after the result: record the end as final.
        let last = self
            .store
            .get(&job.id)
            .map_err(store_error)?
            .and_then(|j| j.progress);
        let mut done = last.unwrap_or_else(|| json!({}));
        done["phase"] = json!(if result.success { "done" } else { "failed" });
        if result.success {
            done["fraction"] = json!(1.0);
        }
        done["observations"] = json!(result.observations);
        self.store
            .set_progress(&job.id, &done)
            .map_err(store_error)?;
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
        Ok(if result.success {
            (JobState::Succeeded, value, None)
        } else {
            (JobState::Failed, value, Some(result.reason))
        })
    }
}
