//! The ROS 2 arm-driver in each topology its users deploy, against the stand-in ROS 2 arm
//! (tests/standins/ros2_arm.py) whose nodes are as rmw_zenoh's are (peers that connect to the
//! router and listen on localhost), behind the real Zenoh router configured as rmw_zenohd's
//! default config has it (no brokering between peers):
//!
//! - edgetrace on the robot's computer, a peer of the robot's router;
//! - edgetrace on another host (the robot in a network namespace of its own), a client of the
//!   robot's router; and the same host in peer mode, which cannot work, saying so in one line;
//! - edgetrace behind a router of its own, bridged to the robot's.
//!
//! Each traces the 600 mm aerostructure within the stand-in drivers' bars (RMS ≤ 0.5 mm).

mod common;
mod standins;

use common::*;
use standins::*;
use std::path::Path;
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

const CELL: &str = "cell-1";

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

/// A real router on this host with rmw_zenohd's default config, but on a port the system
/// picks (tcp/127.0.0.1:0), connecting to `connect`; the process and its endpoint.
fn start_router_here(dir: &Path, name: &str, connect: &[String]) -> (Children, String) {
    let config = dir.join(format!("{name}.json5"));
    let text = rmw_zenohd_default_config(connect)
        .replace(&format!("tcp/[::]:{RMW_ZENOHD_PORT}"), "tcp/127.0.0.1:0");
    std::fs::write(&config, text).unwrap();
    let log = dir.join(format!("{name}.log"));
    let child = std::process::Command::new(zenohd())
        .arg("-c")
        .arg(&config)
        .env("RUST_LOG", "info")
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(&log).unwrap())
        .stderr(Stdio::from(
            std::fs::File::options().append(true).open(&log).unwrap(),
        ))
        .spawn()
        .expect("starting zenohd");
    reported_endpoint(&log, child)
}

/// The tcp endpoint zenohd's log says it listens on, within 30 s.
fn reported_endpoint(log: &Path, mut child: Child) -> (Children, String) {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let text = std::fs::read_to_string(log).unwrap_or_default();
        if let Some(endpoint) = listening_endpoint(&text) {
            return (Children(vec![child]), endpoint);
        }
        if let Some(status) = child.try_wait().unwrap() {
            panic!("zenohd exited ({status}): {text}");
        }
        assert!(
            Instant::now() < deadline,
            "zenohd did not say where it listens within 30 s: {text}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The endpoint of zenohd's "Zenoh can be reached at: tcp/127.0.0.1:<port>" line in `log`.
fn listening_endpoint(log: &str) -> Option<String> {
    const REACHED: &str = "can be reached at: tcp/127.0.0.1:";
    log.match_indices(REACHED).find_map(|(at, prefix)| {
        let digits: String = log[at + prefix.len()..]
            .chars()
            .take_while(char::is_ascii_digit)
            .collect();
        let port: u16 = digits.parse().ok()?;
        Some(format!("tcp/127.0.0.1:{port}"))
    })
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
    let robot = RobotHost::new();
    let _router = Children(vec![
        robot.start_router(dir.path(), &dir.path().join("robot-zenohd.log")),
    ]);
    let local = format!("tcp/127.0.0.1:{RMW_ZENOHD_PORT}");
    let _arm = StandIn::ros2_on_router(dir.path(), &local, Some(&robot));
    // No mode in the file: the default is the one that works from another host.
    trace_and_check(
        &dir,
        &ros2_arm_section(&robot.router_endpoint()),
        "on another host, client",
    );
}

/// The arm-driver of a cell whose `[arm]` section is `arm`, alone (nothing else of the cell),
/// logging to `{dir}/arm-driver.log`; the process and its ready file's path.
fn arm_driver_alone(dir: &Path, arm: &str) -> (Child, std::path::PathBuf) {
    let config = dir.join(format!("{CELL}.toml"));
    std::fs::write(&config, CellFile::sim(CELL, &[]).to_toml() + arm).unwrap();
    let log = dir.join("arm-driver.log");
    let ready = dir.join("arm-driver.ready.json");
    let child = std::process::Command::new(BIN)
        .args(["arm-driver", "--config"])
        .arg(&config)
        .arg("--ready-file")
        .arg(&ready)
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(&log).unwrap())
        .stderr(Stdio::from(
            std::fs::File::options().append(true).open(&log).unwrap(),
        ))
        .spawn()
        .unwrap();
    (child, ready)
}

/// The arm-driver's line saying the arm is not reached (within 30 s), after checking that it
/// names each of `parts` and that the arm-driver has not come up.
fn not_reached_line(dir: &Path, ready: &Path, parts: &[&str]) -> String {
    let log = dir.join("arm-driver.log");
    let deadline = Instant::now() + Duration::from_secs(30);
    let line = loop {
        let text = std::fs::read_to_string(&log).unwrap_or_default();
        if let Some(line) = text
            .lines()
            .find(|l| l.contains("no joint state from the ROS 2 arm"))
        {
            break line.to_string();
        }
        assert!(
            Instant::now() < deadline,
            "no line saying the arm is not reached within 30 s: {text}"
        );
        std::thread::sleep(Duration::from_millis(100));
    };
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
    let robot = RobotHost::new();
    let _router = Children(vec![
        robot.start_router(dir.path(), &dir.path().join("robot-zenohd.log")),
    ]);
    let local = format!("tcp/127.0.0.1:{RMW_ZENOHD_PORT}");
    let _arm = StandIn::ros2_on_router(dir.path(), &local, Some(&robot));
    let endpoint = robot.router_endpoint();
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
    let robot = RobotHost::new();
    let _robot_router = Children(vec![
        robot.start_router(dir.path(), &dir.path().join("robot-zenohd.log")),
    ]);
    let local = format!("tcp/127.0.0.1:{RMW_ZENOHD_PORT}");
    let _arm = StandIn::ros2_on_router(dir.path(), &local, Some(&robot));
    let (_own_router, own) =
        start_router_here(dir.path(), "cell-zenohd", &[robot.router_endpoint()]);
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
