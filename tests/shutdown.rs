//! A service stopped the way `docker stop` stops it: SIGTERM to the kinematics process in the
//! middle of a trace (a real gateway and a simulated cell, separate processes, Zenoh peers on
//! loopback). The arm stops at once, the job ends `failed` saying the kinematics shut down, and
//! the process exits 0: a shutdown, not a crash.

mod common;

use common::*;
use std::time::{Duration, Instant};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_to_the_kinematics_stops_the_arm_and_fails_the_job_saying_so() {
    let mut traced = MidTrace::start("cell-1").await;
    let pid = traced.service("kinematics").id();
    let sent = Instant::now();
    let killed = std::process::Command::new("kill")
        .args(["-TERM", &pid.to_string()])
        .status()
        .unwrap();
    assert!(killed.success());

    let still_after = traced.arm_still_after(sent, Duration::from_secs(5)).await;
    // The job: failed within 2 s, saying why.
    let (job, ended_after, reason) = traced.job_end(sent).await;
    assert_eq!(job["state"], "failed", "{job}");
    assert!(reason.contains("kinematics service shut down"), "{reason}");
    // The process shut down cleanly.
    let exit = loop {
        if let Some(status) = traced.service("kinematics").try_wait().unwrap() {
            break status;
        }
        assert!(
            sent.elapsed() < Duration::from_secs(10),
            "the kinematics did not exit"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    assert!(exit.success(), "the kinematics exited with {exit}");
    eprintln!(
        "SIGTERM to the kinematics: arm still after {:.0} ms, job {} after {:.2} s: {reason}",
        still_after.as_secs_f64() * 1e3,
        job["state"],
        ended_after.as_secs_f64()
    );
    assert!(
        still_after <= Duration::from_millis(100),
        "the arm took {still_after:?} to stop"
    );
    assert!(
        ended_after <= Duration::from_secs(2),
        "the job took {ended_after:?} to end"
    );
}
