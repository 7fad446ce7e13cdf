//! The paper's Table 4, cases 1 and 2, end to end over real processes: there the Mover6 drove
//! to detected features it could not reach and missed them by over 10 cm without saying so.
//! Here the 600 mm aerostructure stands out of the arm's reach, straight ahead (case 1) and
//! ahead and off to the side (case 2). A cell on a fixed base finds this from its observation
//! pose, before any motion along the edge, and fails the job saying so; the same cell on a
//! mobile base drives its base first and then traces the edge within the accuracy bars; and a
//! base move the base driver refuses fails the job at once with the driver's reason.

mod common;

use common::*;
use edgetrace_proto::isometry_from_pose;
use edgetrace_proto::v1::ArmState;
use nalgebra::Vector3;
use std::path::Path;
use std::time::{Duration, Instant};

/// The demo cell's observation tool pose (base frame), which every cell here keeps.
const OBSERVATION_TOOL_XYZ: [f64; 3] = [0.40, 0.15, 0.22];
/// Tool offset along the flange's z axis, metres.
const TOOL_M: f64 = 0.10;

/// A simulated Mover6 cell with its base at `base_xy` (world) looking at the aerostructure
/// (front face at world x = 0.5 m, y from -0.3 to +0.3 m), D435 depth noise on, and a `[base]`
/// with `base` set (or none, for a fixed base).
fn cell_file(cell: &str, zenoh: &str, base_xy: [f64; 2], base: Option<(&str, f64)>) -> CellFile {
    let file = CellFile::sim(cell, &[zenoh.to_string()])
        .base_at(base_xy[0], base_xy[1])
        .set("robot", "t_flange_tool", pose([0.0, 0.0, TOOL_M], [0.0; 3]))
        .set("camera", "noise", "d435");
    match base {
        Some((key, value)) => file.set("base", key, value),
        None => file,
    }
}

/// Case 1: the base 0.35 m behind the demo cell's place, so the edge is 0.85 m ahead of it and
/// every point of it out of the Mover6's 0.54 m reach.
const CASE_1_BASE: [f64; 2] = [-0.35, 0.0];
/// Case 2: behind and 0.35 m to the side: the edge is ahead and to the right, out of reach.
const CASE_2_BASE: [f64; 2] = [-0.30, 0.35];
const MOBILE: Option<(&str, f64)> = Some(("max_speed_m_s", 0.15));
/// A base whose driver accepts moves of 5 cm at most: the move the cell needs is refused.
const SHORT_MOVES: Option<(&str, f64)> = Some(("max_move_m", 0.05));

struct Cell {
    _services: Children,
    _dir: tempfile::TempDir,
}

fn start_cell(name: &str, zenoh: &str, base_xy: [f64; 2], base: Option<(&str, f64)>) -> Cell {
    let dir = tempfile::tempdir().unwrap();
    let config = cell_file(name, zenoh, base_xy, base).write_in(dir.path());
    Cell {
        _services: common::start_cell(&config, dir.path()),
        _dir: dir,
    }
}

async fn run_job(gateway: &str, cell: &str) -> serde_json::Value {
    wait_for_cell(gateway, cell, Duration::from_secs(60)).await;
    let (status, job) = post_job(gateway, &format!(r#"{{"cell": "{cell}"}}"#)).await;
    assert_eq!(status, 201, "{job}");
    wait_for_job(
        gateway,
        job["id"].as_str().unwrap(),
        Duration::from_secs(240),
    )
    .await
}

/// The tool point of an arm state, base frame.
fn tool_point(state: &ArmState) -> Vector3<f64> {
    let pose = state
        .t_base_flange
        .as_ref()
        .expect("arm state with a flange pose");
    let flange = isometry_from_pose(pose).expect("a valid flange pose");
    flange.translation.vector + flange.rotation * Vector3::z() * TOOL_M
}

fn assert_traced_within_bars(job: &serde_json::Value, case: &str) {
    assert_eq!(job["state"], "succeeded", "{case}: {job}");
    let result = &job["result"];
    let rms = result["accuracy"]["rms_mm"].as_f64().unwrap();
    let coverage = result["accuracy"]["coverage"].as_f64().unwrap();
    assert!(rms <= 2.0, "{case}: RMS {rms} mm");
    assert!(coverage >= 0.95, "{case}: coverage {coverage}");
    assert!(
        result["base_moves"].as_u64().unwrap() >= 1,
        "{case}: the base never moved: {result}"
    );
    assert_eq!(result["limit_violations"], 0, "{case}: {result}");
    eprintln!(
        "{case}: RMS {rms:.2} mm, coverage {coverage:.3}, {} base moves",
        result["base_moves"]
    );
}

fn gateway(dir: &Path) -> Gateway {
    let config = dir.join("gateway.toml");
    let store = dir.join("jobs.db");
    std::fs::write(&config, gateway_config(&store, &[], None)).unwrap();
    start_gateway(&config, &dir.join("gateway.log"), &[])
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn edges_out_of_reach_are_refused_before_motion_or_reached_by_moving_the_base() {
    let dir = tempfile::tempdir().unwrap();
    let Gateway {
        process: _gateway,
        base,
        zenoh,
    } = gateway(dir.path());
    let session = zenoh_session(&zenoh).await;

    // Case 1 on a fixed base: refused from the observation pose, the arm goes no further.
    {
        let _cell = start_cell("case1-fixed", &zenoh, CASE_1_BASE, None);
        let job = run_job(&base, "case1-fixed").await;
        assert_eq!(job["state"], "failed", "{job}");
        let error = job["error"].as_str().unwrap();
        assert!(
            error.contains("out of reach before any motion") && error.contains("no mobile base"),
            "{error}"
        );
        let tool = tool_point(&latest_arm_state(&session, "case1-fixed").await);
        let observation = Vector3::from(OBSERVATION_TOOL_XYZ);
        assert!(
            (tool - observation).norm() < 0.002,
            "the arm left the observation pose for an unreachable edge: tool at {tool:?}"
        );
    }

    // Cases 1 and 2 on a mobile base: the base moves first, then the edge is traced.
    for (name, at) in [("case1-mobile", CASE_1_BASE), ("case2-mobile", CASE_2_BASE)] {
        let _cell = start_cell(name, &zenoh, at, MOBILE);
        let job = run_job(&base, name).await;
        assert_traced_within_bars(&job, name);
    }

    // A base move the driver refuses: the job fails at once with the driver's reason, not
    // after the move's timeout.
    {
        let _cell = start_cell("case1-short", &zenoh, CASE_1_BASE, SHORT_MOVES);
        wait_for_cell(&base, "case1-short", Duration::from_secs(60)).await;
        let started = Instant::now();
        let job = run_job(&base, "case1-short").await;
        assert_eq!(job["state"], "failed", "{job}");
        let error = job["error"].as_str().unwrap();
        assert!(
            error.contains("base: move ")
                && error.contains(" refused: the goal is")
                && error.contains("longest move 0.050 m"),
            "{error}"
        );
        eprintln!(
            "refused base move: failed after {:.1} s: {error}",
            started.elapsed().as_secs_f64()
        );
    }
}
