//! The arm-driver with `[arm] driver = "cri"`, end to end against the stand-in igus Robot
//! Control (tests/standins/cri_robot.py, speaking CRI over TCP): `edgetrace demo --driver cri`
//! traces the 600 mm aerostructure within the bars; the robot's emergency stop mid-trace fails
//! the job naming it with the arm still; a dropped connection mid-trace fails the job with the
//! reason, the driver reconnects and the next job moves the arm; SIGTERM to the arm-driver
//! stops the robot and exits 0.

mod common;
mod standins;

use common::*;
use edgetrace_proto::v1::ArmStatus;
use standins::*;
use std::time::{Duration, Instant};

const CELL: &str = "cell-1";

#[test]
fn demo_traces_the_aerostructure_with_the_cri_standin_within_the_bars() {
    let _serial = serial();
    let result = demo_json(&["--driver", "cri"]);
    assert_demo_bars("cri", &result);
}

/// A gateway and a simulated cell whose arm-driver drives `robot` over CRI, up and ready.
struct Cell {
    _gateway: Gateway,
    services: Children,
    base: String,
    session: zenoh::Session,
}

async fn cell_on(robot: &StandIn, dir: &std::path::Path) -> Cell {
    let gateway = start_local_gateway(dir);
    let cell_file = dir.join(format!("{CELL}.toml"));
    std::fs::write(
        &cell_file,
        CellFile::sim(CELL, std::slice::from_ref(&gateway.zenoh)).to_toml()
            + &cri_arm_section(robot.cri_port()),
    )
    .unwrap();
    let services = CELL_SERVICES
        .iter()
        .map(|s| start_service(s, &cell_file, &dir.join(format!("{s}.log"))).0)
        .collect();
    let base = gateway.base.clone();
    wait_for_cell(&base, CELL, Duration::from_secs(120)).await;
    let session = zenoh_session(&gateway.zenoh).await;
    Cell {
        _gateway: gateway,
        services: Children(services),
        base,
        session,
    }
}

/// Submits a job and waits until the tool is 20 mm along the edge; its id.
async fn trace_a_little(base: &str) -> String {
    start_tracing(base, CELL, 0.02).await
}

#[test]
fn robot_estop_mid_trace_fails_the_job_naming_it_and_the_arm_stays_still() {
    let _serial = serial();
    runtime().block_on(async {
        let dir = tempfile::tempdir().unwrap();
        let mut robot = StandIn::cri(dir.path());
        let cell = cell_on(&robot, dir.path()).await;
        let id = trace_a_little(&cell.base).await;

        let pressed = Instant::now();
        robot.control("estop");
        let job = wait_for_job(&cell.base, &id, Duration::from_secs(30)).await;
        let failed_after = pressed.elapsed();
        assert_eq!(job["state"], "failed", "{job}");
        let reason = job["error"].as_str().unwrap_or_default().to_string();
        assert!(reason.contains("emergency stop"), "{reason}");
        let state = wait_for_arm_state(&cell.session, CELL, "the e-stop", |s| {
            s.status == ArmStatus::Stopped as i32 && s.message.contains("emergency stop")
        })
        .await;
        assert_arm_still(&cell.session, CELL).await;
        // The stand-in itself: its joints stay where the driver last reported them.
        let joints = cri_joints(robot.cri_port(), 10);
        let reported: Vec<f64> = state.positions.iter().map(|q| q.to_degrees()).collect();
        for frame in &joints {
            for (a, b) in frame.iter().zip(&reported) {
                assert!((a - b).abs() < 1e-3, "{frame:?} vs {reported:?}");
            }
        }
        println!(
            "e-stop: job failed {:.2} s after it was pressed: {reason}; arm state {:?} \"{}\"",
            failed_after.as_secs_f64(),
            ArmStatus::try_from(state.status).unwrap(),
            state.message
        );
        assert!(failed_after < Duration::from_secs(5), "{failed_after:?}");
    });
}

#[test]
fn dropped_link_mid_trace_fails_the_job_the_driver_reconnects_and_sigterm_stops_the_robot() {
    let _serial = serial();
    runtime().block_on(async {
        let dir = tempfile::tempdir().unwrap();
        let mut robot = StandIn::cri(dir.path());
        let mut cell = cell_on(&robot, dir.path()).await;
        let id = trace_a_little(&cell.base).await;

        let dropped = Instant::now();
        robot.control("drop");
        let job = wait_for_job(&cell.base, &id, Duration::from_secs(30)).await;
        let failed_after = dropped.elapsed();
        assert_eq!(job["state"], "failed", "{job}");
        let reason = job["error"].as_str().unwrap_or_default().to_string();
        assert!(reason.contains("connection to the robot lost"), "{reason}");
        assert_arm_still(&cell.session, CELL).await;
        println!(
            "dropped link: job failed {:.2} s after the drop: {reason}",
            failed_after.as_secs_f64()
        );

        // The driver reconnects (and resets and enables the robot): the arm is idle again, and
        // a new job moves it.
        wait_for_arm_state(&cell.session, CELL, "idle after reconnecting", |s| {
            s.status == ArmStatus::Idle as i32
        })
        .await;
        let back_after = dropped.elapsed();
        let again = trace_a_little(&cell.base).await;
        let moving = latest_arm_state(&cell.session, CELL).await;
        assert_eq!(moving.status, ArmStatus::Moving as i32, "{moving:?}");
        println!(
            "reconnected: idle {:.2} s after the drop; the next job traces {:.1} s after it",
            back_after.as_secs_f64(),
            dropped.elapsed().as_secs_f64()
        );

        // SIGTERM to the arm-driver mid-motion: it stops the robot, says so, exits 0.
        // Only the newest state is kept: the last one the driver published.
        let states = cell
            .session
            .declare_subscriber(arm_state_key(CELL))
            .with(zenoh::handlers::RingChannel::new(1))
            .await
            .unwrap();
        let driver = CELL_SERVICES
            .iter()
            .position(|s| *s == "arm-driver")
            .unwrap();
        let code = terminate(&mut cell.services.0[driver]);
        assert_eq!(code, Some(0), "the arm-driver's exit code");
        let last = states
            .try_recv()
            .unwrap()
            .expect("arm states up to the exit");
        let last =
            <edgetrace_proto::v1::ArmState as prost::Message>::decode(&*last.payload().to_bytes())
                .unwrap();
        assert_eq!(last.status, ArmStatus::Stopped as i32, "{last:?}");
        assert!(last.message.contains("shutting down"), "{}", last.message);
        let frames = cri_joints(robot.cri_port(), 10);
        let (first, end) = (&frames[0], &frames[frames.len() - 1]);
        for (a, b) in first.iter().zip(end) {
            assert!(
                (a - b).abs() < 1e-3,
                "the robot moves on: {first:?} -> {end:?}"
            );
        }
        let job = wait_for_job(&cell.base, &again, Duration::from_secs(30)).await;
        assert_eq!(job["state"], "failed", "{job}");
        println!(
            "SIGTERM: exit 0, last arm state \"{}\", robot still; job: {}",
            last.message, job["error"]
        );
    });
}
