//! Bad input, end to end, against real processes: invalid job requests get a 4xx naming the
//! field; garbage on every Zenoh key of a cell is survived (and malformed arm commands are
//! refused and counted); a cell whose target is out of reach fails the job with the reason
//! before its arm moves; and afterwards the cell still traces.

mod common;

use common::*;
use edgetrace_bus::keys;
use edgetrace_proto::v1::{
    self, ArmCommand, JointTrajectory, TrajectoryPoint, arm_command::Command,
};
use prost::Message;
use std::time::Duration;

/// A cell whose observation pose is 0.9 m in front of the base: the flange would be far
/// beyond the Mover6's 0.54 m reach.
fn far_cell(zenoh: &str) -> CellFile {
    CellFile::sim("cell-far", &[zenoh.to_string()])
        .set("camera", "rate_hz", 5.0)
        .set(
            "trace",
            "observation_tool_pose",
            pose([0.9, 0.0, 0.3], [0.0, std::f64::consts::FRAC_PI_2, 0.0]),
        )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_input_is_refused_survived_and_reported() {
    let served = tokio::task::spawn_blocking(serve_demo).await.unwrap();
    let base = served.gateway.clone();

    // Invalid job requests: 4xx with a JSON error naming the field.
    let (status, body) = post_job(&base, "{not json").await;
    assert_eq!(status, 400, "{body}");
    assert!(body["error"].as_str().unwrap().contains("JSON"));
    let (status, body) = post_job(&base, r#"{"mode": "acute"}"#).await;
    assert_eq!(
        (status, body["field"].as_str()),
        (400, Some("cell")),
        "{body}"
    );
    let (status, body) = post_job(&base, r#"{"cell": "cell-1", "mode": "sideways"}"#).await;
    assert_eq!(
        (status, body["field"].as_str()),
        (422, Some("mode")),
        "{body}"
    );
    let (status, body) = post_job(&base, r#"{"cell": "no-such-cell"}"#).await;
    assert_eq!(
        (status, body["field"].as_str()),
        (404, Some("cell")),
        "{body}"
    );
    assert!(
        body["error"].as_str().unwrap().contains("cell-1"),
        "lists the known cells: {body}"
    );
    let huge = format!(r#"{{"cell": "cell-1", "pad": "{}"}}"#, "x".repeat(100_000));
    let (status, body) = post_job(&base, &huge).await;
    assert_eq!(status, 413, "{body}");
    assert!(body["error"].is_string(), "{body}");
    let missing = http()
        .get(format!("{base}/v1/jobs/nope"))
        .send()
        .await
        .unwrap();
    assert_eq!(missing.status().as_u16(), 404);

    // Garbage on every key of the cell, and commands the arm must refuse.
    let session = zenoh_session(&served.zenoh).await;
    let cell = "cell-1";
    let cell_id: edgetrace_bus::CellId = cell.parse().unwrap();
    let before = latest_arm_state(&session, cell).await;
    let garbage = vec![0xffu8; 64];
    for key in [
        keys::camera_info(&cell_id).to_string(),
        keys::camera_frame(&cell_id).to_string(),
        keys::detector_edge(&cell_id).to_string(),
        keys::arm_state(&cell_id).to_string(),
        keys::arm_command(&cell_id).to_string(),
        keys::arm_estop(&cell_id).to_string(),
        keys::trace_progress(&cell_id).to_string(),
        keys::trace_result(&cell_id).to_string(),
    ] {
        session.put(key.clone(), garbage.clone()).await.unwrap();
    }
    for key in [
        keys::trace_start(&cell_id).to_string(),
        keys::trace_cancel(&cell_id).to_string(),
        keys::ground_truth(&cell_id).to_string(),
    ] {
        let reply = first_reply(&session, &key, garbage.clone()).await;
        assert!(
            reply.result().is_err(),
            "garbage on {key} was answered as if valid"
        );
    }
    let mut beyond = before.positions.clone();
    beyond[1] = 3.0; // far past joint 2's +60 degree limit
    for (id, positions) in [(900, vec![0.0; 3]), (901, beyond)] {
        let command = ArmCommand {
            header: None,
            command: Some(Command::Trajectory(JointTrajectory {
                trajectory_id: id,
                points: vec![TrajectoryPoint {
                    positions,
                    time_from_start_s: 5.0,
                }],
                ..Default::default()
            })),
        };
        session
            .put(
                keys::arm_command(&cell_id).to_string(),
                command.encode_to_vec(),
            )
            .await
            .unwrap();
    }
    let after = wait_for_arm_state(&session, cell, "both refusals counted", |s| {
        s.rejected_commands >= before.rejected_commands + 2
    })
    .await;
    assert_eq!(
        after.rejected_commands,
        before.rejected_commands + 2,
        "refusals counted"
    );
    assert_eq!(after.status, v1::ArmStatus::Fault as i32);
    assert!(
        after.message.contains("outside its limits"),
        "{}",
        after.message
    );
    for (a, b) in after.positions.iter().zip(&before.positions) {
        assert!((a - b).abs() < 1e-9, "a refused command moved the arm");
    }

    // A cell whose target is out of reach: the job fails with the reason, the arm never moves.
    let far = tempfile::tempdir().unwrap();
    let config = far_cell(&served.zenoh).write_in(far.path());
    let _far_cell = start_cell(&config, far.path());
    wait_for_cell(&base, "cell-far", Duration::from_secs(60)).await;
    let parked = latest_arm_state(&session, "cell-far").await;
    let (status, job) = post_job(&base, r#"{"cell": "cell-far", "mode": "acute"}"#).await;
    assert_eq!(status, 201, "{job}");
    let job = wait_for_job(&base, job["id"].as_str().unwrap(), Duration::from_secs(60)).await;
    assert_eq!(job["state"], "failed", "{job}");
    let error = job["error"].as_str().unwrap();
    assert!(error.contains("out of reach"), "{error}");
    let still = latest_arm_state(&session, "cell-far").await;
    assert_eq!(
        still.positions, parked.positions,
        "the arm moved for an unreachable target"
    );
    assert_eq!(
        still.trajectory_id, parked.trajectory_id,
        "a trajectory was sent"
    );
    drop(_far_cell);

    // Through all of that the cell kept working: it traces again.
    let (status, job) = post_job(&base, r#"{"cell": "cell-1"}"#).await;
    assert_eq!(status, 201, "{job}");
    let job = wait_for_job(&base, job["id"].as_str().unwrap(), Duration::from_secs(180)).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    assert!(job["result"]["accuracy"]["rms_mm"].as_f64().unwrap() <= 2.0);
    assert!(job["result"]["rejected_commands"].as_u64().unwrap() >= 2);
    let jobs = get_json(&base, "/v1/jobs").await;
    assert_eq!(
        jobs["jobs"].as_array().unwrap().len(),
        3,
        "demo job, far job, this job"
    );
}
