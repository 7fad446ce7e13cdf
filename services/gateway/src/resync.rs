//! What a cell's `trace/status` says of a job the gateway has as running, once the gateway may
//! have missed the cell's messages (its link was lost, the router restarted, the gateway itself
//! restarted): the job ended and here is its result, it is still being traced, or the cell no
//! longer knows it. Pure logic; the runner queries and applies it.

use edgetrace_proto::v1::{TraceProgress, TraceResult, TraceStatus};

/// A job as its cell's status tells it.
#[derive(Debug, Clone, PartialEq)]
pub enum Reconciled {
    /// The cell finished it: its result (the gateway scores and stores it as usual; boxed, as
    /// a result is far larger than the other answers).
    Ended(Box<TraceResult>),
    /// The cell is tracing it still; its latest progress, if it sent one.
    Running(Option<TraceProgress>),
    /// The cell is not tracing it and it is not among the cell's recent results.
    Unknown {
        /// The job the cell is tracing instead, if any.
        running: Option<String>,
        /// How many recent results the cell keeps (and told).
        recent: usize,
    },
}

/// Where `job_id` stands by `status`. A result for it wins over its being named as running
/// (it ended since).
pub fn reconcile(job_id: &str, status: &TraceStatus) -> Reconciled {
    if let Some(result) = status
        .recent_results
        .iter()
        .rev()
        .find(|r| r.job_id == job_id)
    {
        return Reconciled::Ended(Box::new(result.clone()));
    }
    if status.running_job_id == job_id {
        return Reconciled::Running(status.progress.clone());
    }
    Reconciled::Unknown {
        running: (!status.running_job_id.is_empty()).then(|| status.running_job_id.clone()),
        recent: status.recent_results.len(),
    }
}

/// Why a job the cell does not know failed, for the job's error.
pub fn unknown_reason(cell: &str, job_id: &str, running: Option<&str>, recent: usize) -> String {
    let doing = match running {
        Some(other) => format!("it is tracing job {other}"),
        None => "it is tracing nothing".to_string(),
    };
    format!(
        "cell {cell} no longer knows job {job_id}: {doing}, and the job is not among its last {recent} results (it may have restarted since)"
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn result(job: &str, success: bool) -> TraceResult {
        TraceResult {
            job_id: job.into(),
            success,
            ..Default::default()
        }
    }

    #[test]
    fn a_result_the_gateway_missed_is_found_among_the_recent_ones() {
        let status = TraceStatus {
            cell_id: "cell-1".into(),
            running_job_id: "j3".into(),
            progress: None,
            recent_results: vec![result("j1", true), result("j2", false)],
        };
        assert_eq!(
            reconcile("j2", &status),
            Reconciled::Ended(Box::new(result("j2", false)))
        );
        assert_eq!(reconcile("j3", &status), Reconciled::Running(None));
        assert_eq!(
            reconcile("j0", &status),
            Reconciled::Unknown {
                running: Some("j3".into()),
                recent: 2
            }
        );
    }

    #[test]
    fn a_result_wins_over_a_stale_running_id_and_the_reason_says_what_the_cell_does() {
        let progress = TraceProgress {
            job_id: "j1".into(),
            fraction: 0.4,
            ..Default::default()
        };
        let mut status = TraceStatus {
            cell_id: "c".into(),
            running_job_id: "j1".into(),
            progress: Some(progress.clone()),
            recent_results: vec![],
        };
        assert_eq!(
            reconcile("j1", &status),
            Reconciled::Running(Some(progress))
        );
        status.recent_results.push(result("j1", true));
        assert_eq!(
            reconcile("j1", &status),
            Reconciled::Ended(Box::new(result("j1", true)))
        );
        let why = unknown_reason("c", "j9", None, 16);
        assert!(
            why.contains("no longer knows job j9") && why.contains("last 16 results"),
            "{why}"
        );
    }
}
