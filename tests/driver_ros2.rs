//! The arm-driver with `[arm] driver = "ros2"`, end to end against the stand-in ROS 2 arm
//! (tests/standins/ros2_arm.py: a joint_trajectory_controller and joint_state_broadcaster on
//! rmw_zenoh's wire, eclipse-zenoh and rosbags from the venv): `edgetrace demo --driver ros2`
//! traces the 600 mm aerostructure within the bars; the arm's link dropping mid-trace fails the
//! job naming /joint_states with the arm still, its return lets the next job move the arm, and
//! SIGTERM to the arm-driver holds the arm, takes our node off the ROS 2 graph and exits 0.

mod common;
mod standins;

use common::*;
use edgetrace_proto::v1::ArmStatus;
use standins::*;
use std::time::{Duration, Instant};

const CELL: &str = "cell-1";

#[test]
fn demo_traces_the_aerostructure_with_the_ros2_standin_within_the_bars() {
    let _serial = serial();
    let result = demo_json(&["--driver", "ros2"]);
    assert_demo_bars("ros2", &result);
}

#[test]
fn dropped_link_mid_trace_fails_the_job_naming_joint_states_and_sigterm_holds_the_arm() {
    let _serial = serial();
    runtime().block_on(async {
        let dir = tempfile::tempdir().unwrap();
        let mut arm = StandIn::ros2(dir.path());
        let gateway = start_local_gateway(dir.path());
        let cell_file = dir.path().join(format!("{CELL}.toml"));
        std::fs::write(
            &cell_file,
            CellFile::sim(CELL, std::slice::from_ref(&gateway.zenoh)).to_toml()
                + &ros2_arm_section(&arm.first),
        )
        .unwrap();
        let mut services = Children(
            CELL_SERVICES
                .iter()
                .map(|s| start_service(s, &cell_file, &dir.path().join(format!("{s}.log"))).0)
                .collect(),
        );
        let base = gateway.base.clone();
        wait_for_cell(&base, CELL, Duration::from_secs(120)).await;
        let session = zenoh_session(&gateway.zenoh).await;
        let trace_a_little = async || start_tracing(&base, CELL, 0.02).await;
        let id = trace_a_little().await;

        let dropped = Instant::now();
        arm.send("drop");
        arm.expect("dropped", Duration::from_secs(10));
        let job = wait_for_job(&base, &id, Duration::from_secs(30)).await;
        let failed_after = dropped.elapsed();
        assert_eq!(job["state"], "failed", "{job}");
        let reason = job["error"].as_str().unwrap_or_default().to_string();
        assert!(reason.contains("/joint_states"), "{reason}");
        let state = wait_for_arm_state(&session, CELL, "the lost joint states", |s| {
            s.status == ArmStatus::Fault as i32 && s.message.contains("/joint_states")
        })
        .await;
        assert_arm_still(&session, CELL).await;
        println!(
            "dropped link: job failed {:.2} s after the drop: {reason}; arm state \"{}\"",
            failed_after.as_secs_f64(),
            state.message
        );
        assert!(failed_after < Duration::from_secs(5), "{failed_after:?}");

        // The arm comes back: its joint states again, the arm idle, and a new job moves it.
        arm.send("back");
        arm.expect("back", Duration::from_secs(10));
        wait_for_arm_state(&session, CELL, "idle with the arm back", |s| {
            s.status == ArmStatus::Idle as i32
        })
        .await;
        let again = trace_a_little().await;
        println!(
            "arm back: the next job traces {:.1} s after the drop",
            dropped.elapsed().as_secs_f64()
        );

        // SIGTERM to the arm-driver mid-motion: it holds the arm where it was (one point,
        // its trajectory 1 on the controller's topic), leaves the graph, exits 0.
        let states = session
            .declare_subscriber(arm_state_key(CELL))
            .with(zenoh::handlers::RingChannel::new(1))
            .await
            .unwrap();
        let driver = CELL_SERVICES
            .iter()
            .position(|s| *s == "arm-driver")
            .unwrap();
        arm.drain();
        let code = terminate(&mut services.0[driver]);
        assert_eq!(code, Some(0), "the arm-driver's exit code");
        let held = arm.expect("trajectory 1 ", Duration::from_secs(5));
        let last = states
            .try_recv()
            .unwrap()
            .expect("arm states up to the exit");
        let last =
            <edgetrace_proto::v1::ArmState as prost::Message>::decode(&*last.payload().to_bytes())
                .unwrap();
        assert_eq!(last.status, ArmStatus::Stopped as i32, "{last:?}");
        assert!(last.message.contains("shutting down"), "{}", last.message);
        arm.send("graph");
        let graph = arm.expect("graph ", Duration::from_secs(10));
        assert!(!graph.contains("edgetrace_arm_driver"), "{graph}");
        let job = wait_for_job(&base, &again, Duration::from_secs(30)).await;
        assert_eq!(job["state"], "failed", "{job}");
        println!(
            "SIGTERM: exit 0, the stand-in took the hold ({held}), last arm state \"{}\"; job: {}",
            last.message, job["error"]
        );
    });
}
