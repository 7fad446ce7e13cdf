//! Hand-eye calibration end to end, over real processes: a simulated cell whose file holds a
//! wrong hand-eye guess (15 mm and 3° off the camera's true mount) traces the aerostructure edge
//! badly; `edgetrace calibrate --write`, driving the cell's own arm-driver and camera processes
//! over Zenoh (a checkerboard standing beside the robot, the D435's colour noise on), fixes the
//! file; the same cell, restarted from the fixed file, then traces within the accuracy bars
//! (RMS <= 2 mm, coverage >= 0.9). And a calibration with no cell answering says which service
//! it waited for on which key.

mod common;

use common::{
    BIN, calibrate_and_write, gateway_config, latest_arm_state, path_in, start_for_calibration,
    start_gateway, trace_once, zenoh_session,
};
use serde_json::Value;
use std::process::Command;

const CELL: &str = "cell-he";
/// Views the calibration takes (hand-eye calibration needs at least 10).
const VIEWS: usize = 12;
/// Where the camera really is (the demo cell's mount).
const TRUE_HAND_EYE: &str = "{ xyz = [0.05, 0.0, 0.0], rpy = [0.0, 0.0, -1.5707963267948966] }";
/// The guess: 10.6 mm along flange x and y (15 mm in all) and 3° of pitch off the truth.
const GUESS: &str =
    "{ xyz = [0.0606, 0.0106, 0.0], rpy = [0.0, 0.05235987755982988, -1.5707963267948966] }";

fn cell_config(gateway_zenoh: &str) -> String {
    format!(
        r#"# A simulated Mover6 whose camera mount is only guessed.
cell = "{CELL}"

[bus]
connect = ["{gateway_zenoh}"]
listen = ["tcp/127.0.0.1:0"]

[robot]
model = "mover6"
t_flange_tool = {{ xyz = [0.0, 0.0, 0.10] }}
# The hand-eye guess.
t_flange_camera = {GUESS}

[camera]
source = "sim"
scene = "aerostructure-600"
rate_hz = 15

[camera.sim]
true_t_flange_camera = {TRUE_HAND_EYE}
color_noise = "d435"
# Where the board really stands: 5 mm and 1° off where [calibration] believes (its default,
# {{ xyz = [-0.08, 0.62, 0.30], rpy = [-1.5707963267948966, 0.0, 0.0] }}).
board = {{ cols = 9, rows = 6, square_m = 0.02, t_world_board = {{ xyz = [-0.075, 0.62, 0.30], rpy = [-1.5533430342749532, 0.0, 0.0] }} }}

[trace]
standoff_m = 0.10
tool_speed_m_s = 0.04

# The board is where [calibration] expects it by default; the moves between views use the
# joints' full limits.
[calibration]
joint_speed_fraction = 1.0
"#
    )
}

/// The best method's error against the simulated truth (mm, °) from calibrate's table.
fn best_error(stdout: &str) -> (f64, f64) {
    let row = stdout
        .lines()
        .find(|l| l.starts_with('|') && l.contains("| best |"))
        .unwrap_or_else(|| panic!("no best row in {stdout}"));
    let cells: Vec<&str> = row.split('|').map(str::trim).collect();
    (cells[2].parse().unwrap(), cells[3].parse().unwrap())
}

/// Whether a finished job meets the accuracy bars.
fn within_bars(job: &Value) -> bool {
    let accuracy = &job["result"]["accuracy"];
    job["state"] == "succeeded"
        && accuracy["rms_mm"].as_f64().is_some_and(|rms| rms <= 2.0)
        && accuracy["coverage"].as_f64().is_some_and(|c| c >= 0.9)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_wrong_hand_eye_guess_traces_badly_until_calibrated() {
    let dir = tempfile::tempdir().unwrap();
    let gateway_file = path_in(&dir, "gateway.toml");
    let store = path_in(&dir, "jobs.sqlite");
    std::fs::write(&gateway_file, gateway_config(&store, &[], None)).unwrap();
    let gateway = start_gateway(&gateway_file, &path_in(&dir, "gateway.log"), &[]);
    let config = path_in(&dir, "cell-he.toml");
    std::fs::write(&config, cell_config(&gateway.zenoh)).unwrap();
    let base = gateway.base.clone();

    let before = trace_once(&base, CELL, &config, &dir, "before").await;
    eprintln!(
        "before calibration: {} {}",
        before["state"], before["result"]["accuracy"]
    );
    assert!(
        !within_bars(&before),
        "a 15 mm / 3° hand-eye error went unnoticed: {before}"
    );

    // The calibration drives the cell's own arm-driver and camera over the bus.
    let calibrating = start_for_calibration(&config, &dir);
    let session = zenoh_session(&gateway.zenoh).await;
    let start = latest_arm_state(&session, CELL).await.positions;
    let started = std::time::Instant::now();
    let stdout = calibrate_and_write(&config, VIEWS);
    eprintln!("calibrate took {:.1} s", started.elapsed().as_secs_f64());
    let end = latest_arm_state(&session, CELL).await.positions;
    drop(calibrating);
    for view in 1..=VIEWS {
        let line = format!("view {view} of {VIEWS}: pose reached, settled");
        assert!(
            stdout
                .lines()
                .any(|l| l.starts_with(&line) && l.contains("board found")),
            "no {line:?} with the board found in {stdout}"
        );
    }
    assert!(stdout.contains("back at the start pose"), "{stdout}");
    for (joint, (a, b)) in start.iter().zip(&end).enumerate() {
        assert!(
            (a - b).abs() < 1e-3,
            "joint {} ended at {b} rad, not back at {a}",
            joint + 1
        );
    }
    let (dt_mm, dr_deg) = best_error(&stdout);
    assert!(dt_mm < 1.0 && dr_deg < 0.1, "{stdout}");
    let written = std::fs::read_to_string(&config).unwrap();
    assert!(
        !written.contains(GUESS),
        "the guess was not replaced: {written}"
    );
    assert!(
        written.contains("# The hand-eye guess."),
        "comments kept: {written}"
    );
    let backup = std::fs::read_to_string(path_in(&dir, "cell-he.toml.bak")).unwrap();
    assert!(backup.contains(GUESS));

    eprintln!("{stdout}");
    let after = trace_once(&base, CELL, &config, &dir, "after").await;
    eprintln!(
        "after calibration: {} {}",
        after["state"], after["result"]["accuracy"]
    );
    assert!(within_bars(&after), "still off after calibration: {after}");

    // How sure each job was: before, no calibration on record; after, the record and no
    // warning; then the file's hand-eye moved 3 mm off the one calibrated, by hand, and the
    // job says so (its error grows with it).
    assert!(
        warnings(&before)
            .iter()
            .any(|w| w.contains("no hand-eye calibration on record")),
        "{before}"
    );
    assert!(warnings(&after).is_empty(), "{after}");
    let calibrated = edgetrace_cell::load_common(&config).unwrap().robot;
    let record = calibrated
        .calibrated_hand_eye
        .expect("calibrate --write records the hand-eye");
    assert_eq!(record.transform(), calibrated.t_flange_camera);
    assert_eq!(record.views as usize, VIEWS);
    let in_use = calibrated.t_flange_camera.isometry();
    let edited = edgetrace_calibration::cell_file::Calibration {
        t_flange_camera: nalgebra::Translation3::new(0.003, 0.0, 0.0) * in_use,
        agreement: None,
        camera: Vec::new(),
    };
    edgetrace_calibration::cell_file::write_calibration(&config, &edited).unwrap();
    let broken = trace_once(&base, CELL, &config, &dir, "broken").await;
    eprintln!(
        "hand-eye 3 mm off the calibrated: {} {} {}",
        broken["state"], broken["result"]["accuracy"], broken["result"]["uncertainty"]
    );
    assert!(
        warnings(&broken)
            .iter()
            .any(|w| w.contains("is 3.00 mm and 0.00° from the one calibrated")),
        "{broken}"
    );
}

/// The warnings a finished job's estimate of its own error gave.
fn warnings(job: &Value) -> Vec<String> {
    job["result"]["uncertainty"]["warnings"]
        .as_array()
        .unwrap_or_else(|| panic!("no uncertainty in {job}"))
        .iter()
        .map(|w| w.as_str().unwrap().to_string())
        .collect()
}

#[test]
fn calibrating_a_cell_that_is_not_running_names_the_silent_service() {
    let dir = tempfile::tempdir().unwrap();
    let config = path_in(&dir, "cell-he.toml");
    std::fs::write(
        &config,
        format!(
            "cell = \"{CELL}\"\n[bus]\nlisten = [\"tcp/127.0.0.1:0\"]\n[robot]\nmodel = \"mover6\"\n\
             t_flange_tool = {{ xyz = [0.0, 0.0, 0.10] }}\nt_flange_camera = {GUESS}\n[calibration]\ntimeout_s = 1.0\n"
        ),
    )
    .unwrap();
    let run = Command::new(BIN)
        .args(["calibrate", "--config"])
        .arg(&config)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success());
    assert!(
        stderr.contains(&format!("edgetrace/cell/{CELL}/arm/state"))
            && stderr.contains("arm-driver"),
        "{stderr}"
    );
    let run = Command::new(BIN)
        .args(["calibrate", "--views", "5", "--config"])
        .arg(&config)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        !run.status.success() && stderr.contains("at least 10"),
        "{stderr}"
    );
}
