//! The arm-driver with `[arm] driver = "ros2"`, end to end against the stand-in ROS 2 arm
//! (tests/standins/ros2_arm.py: a joint_trajectory_controller and joint_state_broadcaster on
//! rmw_zenoh's wire, eclipse-zenoh and rosbags from the venv): `edgetrace demo --driver ros2`
//! traces the 600 mm aerostructure within the bars; the arm's link dropping mid-trace fails the
//! job naming /joint_states with the arm still, its return lets the next job move the arm, and
//! SIGTERM to the arm-driver holds the arm, takes our node off the ROS 2 graph and exits 0.
//!
//! And the driver in each topology its users deploy, the stand-in's nodes as rmw_zenoh's are
//! (peers that connect to the router and listen on localhost), behind the real Zenoh router
//! configured as rmw_zenohd's default config has it (no brokering between peers):
//! - edgetrace on the robot's computer, a peer of the robot's router;
//! - edgetrace on another host (the robot in a network namespace of its own,
//!   [`standins::RobotHost`]), a client of the robot's router; the same in peer mode, which
//!   cannot work, saying so in one line; and the robot's router down, said in one line too;
//! - edgetrace behind a router of its own, bridged to the robot's.
//!
//! Each topology traces the 600 mm aerostructure within the stand-in drivers' bars.

mod common;
mod standins;

use common::*;
use edgetrace_proto::v1::ArmStatus;
use standins::*;
use std::ops::ControlFlow;
use std::path::Path;
use std::process::{Child, Stdio};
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

/// Starts a gateway and the cell (its arm-driver's `[arm]` section `arm`), traces once, and
/// checks the job against the bars; `topology` names it in the printed line.
fn trace_and_check(dir: &tempfile::TempDir, arm: &str, topology: &str) {
    runtime().block_on(async {
        let gateway = start_local_gateway(dir.path());
        let config = dir.path().join(format!("{CELL}.toml"));
        std::fs::write(
            &config,
            CellFile::sim(CELL, std::slice::from_ref(&gateway.zenoh)).to_toml() + arm,
        )
        .unwrap();
        let job = trace_once(&gateway.base, CELL, &config, dir, topology).await;
        assert_eq!(job["state"], "succeeded", "{topology}: {job}");
        let accuracy = &job["result"]["accuracy"];
        let rms = accuracy["rms_mm"].as_f64().unwrap();
        let coverage = accuracy["coverage"].as_f64().unwrap();
        println!(
            "{topology}: RMS {rms:.3} mm, max {:.3} mm, coverage {coverage:.3}",
            accuracy["max_mm"].as_f64().unwrap()
        );
        assert!(rms <= 0.5, "{topology}: RMS {rms} mm");
        assert!(coverage >= 0.99, "{topology}: coverage {coverage}");
    });
}

#[test]
fn on_the_robots_computer_a_peer_of_its_router_traces() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let (_router, router) = start_router_here(dir.path(), "robot-zenohd", &[]);
    let _arm = StandIn::ros2_on_router(dir.path(), &router, None);
    trace_and_check(
        &dir,
        &ros2_arm_section_in_mode(&router, "peer"),
        "on the robot's computer, peer",
    );
}

#[test]
fn on_another_host_a_client_of_the_robots_router_traces() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let robot = RobotComputer::start(dir.path());
    // No mode in the file: the default is the one that works from another host.
    trace_and_check(
        &dir,
        &ros2_arm_section(&robot.host.router_endpoint()),
        "on another host, client",
    );
}

/// The arm-driver of a cell whose `[arm]` section is `arm`, alone (nothing else of the cell),
/// logging to `{dir}/arm-driver.log`; the process and its ready file's path.
fn arm_driver_alone(dir: &Path, arm: &str) -> (Child, std::path::PathBuf) {
    let config = dir.join(format!("{CELL}.toml"));
    std::fs::write(&config, CellFile::sim(CELL, &[]).to_toml() + arm).unwrap();
    let ready = dir.join("arm-driver.ready.json");
    let (stdout, stderr) = into_log(&dir.join("arm-driver.log"));
    let child = std::process::Command::new(BIN)
        .args(["arm-driver", "--config"])
        .arg(&config)
        .arg("--ready-file")
        .arg(&ready)
        .stdin(Stdio::null())
        .stdout(stdout)
        .stderr(stderr)
        .spawn()
        .unwrap();
    (child, ready)
}

/// The arm-driver's line saying the arm is not reached (within 30 s), after checking that it
/// names each of `parts` and that the arm-driver has not come up.
fn not_reached_line(dir: &Path, ready: &Path, parts: &[&str]) -> String {
    let log = dir.join("arm-driver.log");
    let line = runtime().block_on(wait_for(
        "the arm-driver's line saying the arm is not reached",
        Duration::from_secs(30),
        Duration::from_millis(100),
        async || {
            let text = std::fs::read_to_string(&log).unwrap_or_default();
            match text
                .lines()
                .find(|l| l.contains("no joint state from the ROS 2 arm"))
            {
                Some(line) => ControlFlow::Break(line.to_string()),
                None => ControlFlow::Continue(text),
            }
        },
    ));
    for part in parts {
        assert!(line.contains(part), "{part:?} missing: {line}");
    }
    assert!(
        !ready.exists(),
        "the arm-driver came up without the arm: {line}"
    );
    line
}

#[test]
fn on_another_host_peer_mode_says_in_one_line_what_to_check() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let robot = RobotComputer::start(dir.path());
    let endpoint = robot.host.router_endpoint();
    let (driver, ready) =
        arm_driver_alone(dir.path(), &ros2_arm_section_in_mode(&endpoint, "peer"));
    let _driver = Children(vec![driver]);
    let line = not_reached_line(
        dir.path(),
        &ready,
        &[
            &endpoint,
            "as a peer",
            "/joint_states",
            "mode = \"client\"",
            "1 router(s)",
        ],
    );
    println!("peer mode from another host: {line}");
}

#[test]
fn a_robot_whose_router_is_down_is_named_in_one_line_and_sigterm_still_ends_the_driver() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let robot = RobotHost::new();
    let endpoint = robot.router_endpoint();
    let (mut driver, ready) = arm_driver_alone(dir.path(), &ros2_arm_section(&endpoint));
    let line = not_reached_line(
        dir.path(),
        &ready,
        &[&endpoint, "as a client", "/joint_states", "does not open"],
    );
    println!("the robot's router down: {line}");
    assert_eq!(
        terminate(&mut driver),
        Some(0),
        "the arm-driver's exit code"
    );
}

#[test]
fn behind_a_router_of_its_own_bridged_to_the_robots_traces() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let robot = RobotComputer::start(dir.path());
    let (_own_router, own) =
        start_router_here(dir.path(), "cell-zenohd", &[robot.host.router_endpoint()]);
    trace_and_check(
        &dir,
        &ros2_arm_section_in_mode(&own, "client"),
        "behind a router of its own, client",
    );
}

#[test]
fn the_router_log_reports_its_port() {
    let log = "INFO zenohd: Initial conf: {\"listen\":{\"endpoints\":[\"tcp/127.0.0.1:0\"]}}\nINFO zenoh::net::runtime::orchestrator: Zenoh can be reached at: tcp/127.0.0.1:40093\n";
    assert_eq!(
        listening_endpoint(log).as_deref(),
        Some("tcp/127.0.0.1:40093")
    );
    assert_eq!(listening_endpoint("listen tcp/127.0.0.1:0"), None);
}
