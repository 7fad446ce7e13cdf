//! A service stopped the way `docker stop` stops it: SIGTERM to the kinematics process in the
//! middle of a trace (a real gateway and a simulated cell, separate processes, Zenoh peers on
//! loopback). The arm stops at once, the job ends `failed` saying the kinematics shut down, and
//! the process exits 0: a shutdown, not a crash.

mod common;

use common::*;
use edgetrace_proto::v1::{ArmState, ArmStatus};
use prost::Message;
use std::time::{Duration, Instant};

const CELL: &str = "cell-1";

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_to_the_kinematics_stops_the_arm_and_fails_the_job_saying_so() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("gateway.toml");
    std::fs::write(
        &config,
        gateway_config(&dir.path().join("jobs.db"), &[], None),
    )
    .unwrap();
    let gateway = start_gateway(&config, &dir.path().join("gateway.log"), &[]);
    let (mut cell, _) = start_sim_cell(dir.path(), CELL, std::slice::from_ref(&gateway.zenoh));
    let base = gateway.base.clone();
    wait_for_cell(&base, CELL, Duration::from_secs(120)).await;
    let session = zenoh_session(&gateway.zenoh).await;

    let (status, job) = post_job(&base, &format!(r#"{{"cell": "{CELL}"}}"#)).await;
    assert_eq!(status, 201, "{job}");
    let id = job["id"].as_str().unwrap().to_string();
    wait_until_tracing(&base, &id).await;
    // Well into the motion along the edge.
    wait_for_job_state(&base, &id, Duration::from_secs(60), |j| {
        j["progress"]["traced_length_m"].as_f64() > Some(0.05)
    })
    .await;
    let states = session
        .declare_subscriber(edgetrace_bus::keys::arm_state(CELL))
        .await
        .unwrap();
    let kinematics = CELL_SERVICES
        .iter()
        .position(|s| *s == "kinematics")
        .unwrap();
    let pid = cell.0[kinematics].id();
    let sent = Instant::now();
    let killed = std::process::Command::new("kill")
        .args(["-TERM", &pid.to_string()])
        .status()
        .unwrap();
    assert!(killed.success());

    // The arm: the first state that is not moving, then still from there on.
    let deadline = sent + Duration::from_secs(5);
    let (still_after, held) = loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let sample = tokio::time::timeout(left, states.recv_async())
            .await
            .expect("the arm still moved 5 s after the SIGTERM")
            .unwrap();
        let state = ArmState::decode(&*sample.payload().to_bytes()).unwrap();
        if state.status != ArmStatus::Moving as i32 {
            break (sent.elapsed(), state);
        }
    };
    let later = arm_states(&session, CELL, 20).await;
    for state in &later {
        assert_ne!(
            state.status,
            ArmStatus::Moving as i32,
            "the arm moved again"
        );
        for (a, b) in held.positions.iter().zip(&state.positions) {
            assert!((a - b).abs() < 1e-3, "a joint moved after the stop");
        }
    }

    // The job: failed within 2 s, saying why.
    let job = wait_for_job(&base, &id, Duration::from_secs(10)).await;
    let ended_after = sent.elapsed();
    assert_eq!(job["state"], "failed", "{job}");
    let reason = job["error"].as_str().unwrap();
    assert!(reason.contains("kinematics service shut down"), "{reason}");
    // The process shut down cleanly.
    let exit = loop {
        if let Some(status) = cell.0[kinematics].try_wait().unwrap() {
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
