//! A cell service dying mid-trace, as SIGKILL leaves it (a real gateway and a simulated cell,
//! separate processes, Zenoh peers on loopback): the kinematics sees the detector's liveliness
//! token go, stops the arm at once and ends the job `failed` naming the detector; and the cell
//! answers `trace/status` with that job's result, as a gateway that missed it would ask.

mod common;

use common::*;
use edgetrace_proto::v1::{Header, TraceStatus};
use prost::Message;
use std::time::{Duration, Instant};

const CELL: &str = "cell-1";

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigkill_of_the_detector_stops_the_arm_and_fails_the_job_naming_it() {
    let mut traced = MidTrace::start(CELL).await;
    let killed = Instant::now();
    traced.service("detector").kill().unwrap();

    let still_after = traced
        .arm_still_after(killed, Duration::from_secs(10))
        .await;
    let (job, ended_after, reason) = traced.job_end(killed).await;
    assert_eq!(job["state"], "failed", "{job}");
    assert!(reason.contains("detector"), "{reason}");
    eprintln!(
        "SIGKILL of the detector: arm still after {:.0} ms, job {} after {:.2} s: {reason}",
        still_after.as_secs_f64() * 1e3,
        job["state"],
        ended_after.as_secs_f64()
    );
    assert!(
        still_after <= Duration::from_millis(250),
        "the arm took {still_after:?} to stop"
    );
    assert!(
        ended_after <= Duration::from_secs(2),
        "the job took {ended_after:?} to end"
    );

    // The cell keeps the result for a gateway that missed it.
    let cell: edgetrace_bus::CellId = CELL.parse().unwrap();
    let reply = first_reply(
        &traced.session,
        &edgetrace_bus::keys::trace_status(&cell).to_string(),
        Header::default().encode_to_vec(),
    )
    .await;
    let status = TraceStatus::decode(&*reply.result().unwrap().payload().to_bytes()).unwrap();
    assert_eq!(status.cell_id, CELL);
    assert_eq!(status.running_job_id, "", "the cell is free");
    let id = &traced.job;
    let result = status
        .recent_results
        .iter()
        .find(|r| r.job_id == *id)
        .unwrap_or_else(|| panic!("job {id} is not among {:?}", status.recent_results));
    assert!(!result.success);
    assert!(result.reason.contains("detector"), "{}", result.reason);
}
