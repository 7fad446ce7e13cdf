//! Calibration of a realistic cell end to end, over real processes: the simulated world differs
//! from the cell file's belief by a drawn hand-eye error, a depth scale error with a smooth
//! field, a camera lag of 30–90 ms and arm states stamped late (`[sim.errors]`), with the D435's
//! depth noise (the Gaussian model: the acute detector does not yet cope with the stereo one's
//! invalid band) and colour noise. `edgetrace calibrate --write` must recover the hand-eye to
//! 0.3 mm and 0.1°, the time offset to 3 ms and the depth scale to 0.1 % of the drawn truth (its
//! own table gives the errors), and write them into the cell file; the cell, restarted from it,
//! then traces the aerostructure edge better than before, within 1 mm RMS, and its job's own
//! estimate of its error comes within a factor of two of the true one.

mod common;

use common::{
    calibrate_and_write, gateway_config, path_in, start_for_calibration, start_gateway, trace_once,
};
use serde_json::Value;

const CELL: &str = "cell-real";
/// Views the calibration takes.
const VIEWS: usize = 12;

fn cell_config(gateway_zenoh: &str) -> String {
    format!(
        r#"# A simulated Mover6 whose true world differs from this file.
cell = "{CELL}"

[bus]
connect = ["{gateway_zenoh}"]
listen = ["tcp/127.0.0.1:0"]

[robot]
model = "mover6"
t_flange_tool = {{ xyz = [0.0, 0.0, 0.10] }}
t_flange_camera = {{ xyz = [0.05, 0.0, 0.0], rpy = [0.0, 0.0, -1.5707963267948966] }}

[camera]
source = "sim"
scene = "aerostructure-600"
rate_hz = 15
noise = "d435"

[camera.sim]
color_noise = "d435"
# The hand-eye error is drawn about this true mount, which the calibration's rewrite of
# [robot] t_flange_camera leaves where it is.
true_t_flange_camera = {{ xyz = [0.05, 0.0, 0.0], rpy = [0.0, 0.0, -1.5707963267948966] }}
# The board stands where [calibration] believes it (its default).
board = {{ cols = 9, rows = 6, square_m = 0.02, t_world_board = {{ xyz = [-0.08, 0.62, 0.30], rpy = [-1.5707963267948966, 0.0, 0.0] }} }}

[sim.errors]
seed = 4
sources = ["hand_eye", "depth", "lag", "stamping"]

[trace]
standoff_m = 0.10
tool_speed_m_s = 0.04

[calibration]
joint_speed_fraction = 1.0
"#
    )
}

/// The cells of the first table row of calibrate's output that starts with `start`.
fn row<'a>(stdout: &'a str, start: &str) -> Vec<&'a str> {
    stdout
        .lines()
        .find(|l| l.starts_with(start))
        .unwrap_or_else(|| panic!("no row {start:?} in {stdout}"))
        .split('|')
        .map(str::trim)
        .collect()
}

fn number(cell: &str, stdout: &str) -> f64 {
    cell.parse()
        .unwrap_or_else(|_| panic!("{cell:?} is not a number in {stdout}"))
}

/// A job's RMS error (mm); a job that failed counts as infinitely far off.
fn rms_mm(job: &Value) -> f64 {
    match job["state"].as_str() {
        Some("succeeded") => job["result"]["accuracy"]["rms_mm"].as_f64().unwrap(),
        _ => f64::INFINITY,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn calibration_recovers_the_hand_eye_depth_scale_and_time_offset_of_a_realistic_cell() {
    let dir = tempfile::tempdir().unwrap();
    let gateway_file = path_in(&dir, "gateway.toml");
    std::fs::write(
        &gateway_file,
        gateway_config(&path_in(&dir, "jobs.sqlite"), &[], None),
    )
    .unwrap();
    let gateway = start_gateway(&gateway_file, &path_in(&dir, "gateway.log"), &[]);
    let config = path_in(&dir, "cell-real.toml");
    std::fs::write(&config, cell_config(&gateway.zenoh)).unwrap();
    let base = gateway.base.clone();

    let before = trace_once(&base, CELL, &config, &dir, "before").await;
    eprintln!(
        "before calibration: {} {}",
        before["state"], before["result"]["accuracy"]
    );

    let calibrating = start_for_calibration(&config, &dir);
    let stdout = calibrate_and_write(&config, VIEWS);
    drop(calibrating);
    eprintln!("{stdout}");
    let best: Vec<&str> = stdout
        .lines()
        .find(|l| l.starts_with('|') && l.contains("| best |"))
        .unwrap_or_else(|| panic!("no best hand-eye row in {stdout}"))
        .split('|')
        .map(str::trim)
        .collect();
    let (dt_mm, dr_deg) = (number(best[2], &stdout), number(best[3], &stdout));
    assert!(
        dt_mm <= 0.3 && dr_deg <= 0.1,
        "hand-eye {dt_mm} mm, {dr_deg}°: {stdout}"
    );
    let time = row(&stdout, "| time_offset_s, ms");
    let time_error_ms = number(time[6], &stdout);
    assert!(
        time_error_ms.abs() <= 3.0,
        "time offset off by {time_error_ms} ms"
    );
    let depth = row(&stdout, "| depth_scale_error, %");
    let depth_error_percent = number(depth[6], &stdout);
    assert!(
        depth_error_percent.abs() <= 0.1,
        "depth scale off by {depth_error_percent} %"
    );
    let written: toml::Table = std::fs::read_to_string(&config).unwrap().parse().unwrap();
    let offset_ms = written["camera"]["time_offset_s"].as_float().unwrap() * 1e3;
    assert!(
        (offset_ms - number(time[3], &stdout)).abs() < 0.01,
        "{offset_ms} ms written"
    );
    let scale = written["camera"]["depth_scale_error"].as_float().unwrap() * 1e2;
    assert!(
        (scale - number(depth[3], &stdout)).abs() < 0.001,
        "{scale} % written"
    );

    let after = trace_once(&base, CELL, &config, &dir, "after").await;
    eprintln!(
        "after calibration: {} {}",
        after["state"], after["result"]["accuracy"]
    );
    let (rms_before, rms_after) = (rms_mm(&before), rms_mm(&after));
    assert!(
        rms_after <= 1.0 && rms_after < rms_before,
        "RMS {rms_before:.2} mm before calibration, {rms_after:.2} mm after"
    );
    // The job's own estimate of its error, made without the truth, is within a factor of two
    // of it.
    let estimated = after["result"]["uncertainty"]["estimated_rms_mm"]
        .as_f64()
        .unwrap_or_else(|| panic!("no estimate in {after}"));
    eprintln!("estimated {estimated:.2} mm, true {rms_after:.2} mm");
    assert!(
        (0.5..=2.0).contains(&(estimated / rms_after)),
        "estimated {estimated:.2} mm against the true {rms_after:.2} mm: {}",
        after["result"]["uncertainty"]
    );
}
