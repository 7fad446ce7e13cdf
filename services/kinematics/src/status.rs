//! What the cell answers on `trace/status`: the job running now with its latest progress, and
//! the results of the latest traces ([`RECENT_RESULTS`], oldest first), so a gateway that lost
//! the link mid-job learns what it missed. Pure bookkeeping.

use edgetrace_proto::v1::{TraceProgress, TraceResult, TraceStatus};
use std::collections::VecDeque;

/// Results kept for `trace/status`.
pub const RECENT_RESULTS: usize = 16;

/// The cell's traces as `trace/status` reports them.
#[derive(Debug, Default)]
pub struct StatusBook {
    running: Option<(String, Option<TraceProgress>)>,
    recent: VecDeque<TraceResult>,
}

impl StatusBook {
    /// Job `job` started.
    pub fn started(&mut self, job: &str) {
        self.running = Some((job.to_string(), None));
    }

    /// Progress of the running job (progress of another job is ignored).
    pub fn progressed(&mut self, progress: &TraceProgress) {
        if let Some((job, latest)) = &mut self.running
            && *job == progress.job_id
        {
            *latest = Some(progress.clone());
        }
    }

    /// A job ended with `result`: it is no longer running and joins the recent results.
    pub fn ended(&mut self, result: &TraceResult) {
        if self
            .running
            .as_ref()
            .is_some_and(|(job, _)| *job == result.job_id)
        {
            self.running = None;
        }
        if self.recent.len() == RECENT_RESULTS {
            self.recent.pop_front();
        }
        self.recent.push_back(result.clone());
    }

    /// The `trace/status` answer for `cell`.
    pub fn status(&self, cell: &str) -> TraceStatus {
        TraceStatus {
            cell_id: cell.to_string(),
            running_job_id: self
                .running
                .as_ref()
                .map(|(job, _)| job.clone())
                .unwrap_or_default(),
            progress: self.running.as_ref().and_then(|(_, p)| p.clone()),
            recent_results: self.recent.iter().cloned().collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn result(job: &str) -> TraceResult {
        TraceResult {
            job_id: job.into(),
            success: true,
            ..Default::default()
        }
    }

    #[test]
    fn the_running_job_reports_its_latest_progress_until_it_ends() {
        let mut book = StatusBook::default();
        assert_eq!(book.status("c").running_job_id, "");
        book.started("j1");
        for traced in [0.1, 0.2] {
            book.progressed(&TraceProgress {
                job_id: "j1".into(),
                traced_length_m: traced,
                ..Default::default()
            });
        }
        book.progressed(&TraceProgress {
            job_id: "other".into(),
            traced_length_m: 9.0,
            ..Default::default()
        });
        let status = book.status("c");
        assert_eq!(status.running_job_id, "j1");
        assert_eq!(status.progress.unwrap().traced_length_m, 0.2);
        book.ended(&result("j1"));
        let status = book.status("c");
        assert_eq!(status.running_job_id, "");
        assert!(status.progress.is_none());
        assert_eq!(status.recent_results.len(), 1);
    }

    #[test]
    fn only_the_latest_results_are_kept_oldest_first() {
        let mut book = StatusBook::default();
        for i in 0..RECENT_RESULTS + 3 {
            book.ended(&result(&format!("j{i}")));
        }
        let jobs: Vec<String> = book
            .status("c")
            .recent_results
            .into_iter()
            .map(|r| r.job_id)
            .collect();
        let expected: Vec<String> = (3..RECENT_RESULTS + 3).map(|i| format!("j{i}")).collect();
        assert_eq!(jobs, expected);
    }
}
