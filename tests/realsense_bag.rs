//! The camera's `realsense` source on the real D435 recording, end to end: `edgetrace camera`
//! plays `single_depth_color_640x480.bag` through librealsense's playback device (non-real-time,
//! depth aligned to colour by librealsense's `align` block) and this test, over a Zenoh
//! session, checks that the published `camera/info` is the recording's colour camera as
//! `intrinsics.json` gives it, and that the acute detector finds in the published frames the
//! edge it finds in the same frames replayed from PNG (the `replay` source, which aligns depth
//! with its own port of librealsense's arithmetic). Then the errors that need no hardware: no
//! device, a wrong serial, a file that is not a recording.
//!
//! The recording is in the shared data folder, beside the clone as `../shared`.

mod common;

use common::{BIN, Children, arm_state_key, start_service, zenoh_of, zenoh_session};
use edgetrace_bus::{Endpoints, keys};
use edgetrace_camera::replay::ReplaySource;
use edgetrace_camera::source::FrameSource;
use edgetrace_detect::{AcuteEdge, DetectorConfig, ImageView, detect_acute};
use edgetrace_proto::v1::{self, ArmState, CameraInfo, RgbdFrame};
use nalgebra::Isometry3;
use prost::Message;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

const BAG: &str = "single_depth_color_640x480.bag";
const CELL: &str = "bag-cell";

/// The recording's folder; fails the test saying where it was looked for.
fn office() -> PathBuf {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/realsense-d435-office");
    assert!(
        dir.join(BAG).is_file(),
        "the D435 recording is missing: no {BAG} in {} (the shared data folder must sit beside \
         the clone as ../shared)",
        dir.display()
    );
    dir
}

/// A cell file whose camera is the `realsense` source with these `[camera]` keys.
fn cell_file(dir: &Path, name: &str, camera: &str) -> PathBuf {
    let path = dir.join(format!("{name}.toml"));
    let text = format!(
        r#"cell = "{CELL}"
[bus]
listen = ["tcp/127.0.0.1:0"]
[robot]
t_flange_tool = {{ xyz = [0.0, 0.0, 0.10] }}
t_flange_camera = {{ xyz = [0.05, 0.0, 0.0], rpy = [0.0, 0.0, -1.5707963267948966] }}
[camera]
source = "realsense"
rate_hz = 10.0
{camera}
"#
    );
    std::fs::write(&path, text).unwrap();
    path
}

/// Waits (with a deadline) for the next message on `key`.
async fn next<M: Message + Default>(session: &zenoh::Session, key: String) -> M {
    let subscriber = session.declare_subscriber(key.clone()).await.unwrap();
    let sample = tokio::time::timeout(Duration::from_secs(30), subscriber.recv_async())
        .await
        .unwrap_or_else(|_| panic!("nothing on {key} within 30 s"))
        .unwrap();
    M::decode(&*sample.payload().to_bytes()).unwrap()
}

/// A JSON stream of intrinsics.json as (width, height, [fx, fy, ppx, ppy], coeffs).
fn json_stream(stream: &serde_json::Value) -> (u32, u32, [f64; 4], Vec<f64>) {
    let f = |k: &str| stream[k].as_f64().unwrap();
    let coeffs = stream["coeffs"].as_array().unwrap();
    (
        stream["width"].as_u64().unwrap() as u32,
        stream["height"].as_u64().unwrap() as u32,
        [f("fx"), f("fy"), f("ppx"), f("ppy")],
        coeffs.iter().map(|c| c.as_f64().unwrap()).collect(),
    )
}

/// The replay source on the PNGs of the frames the bag's pipeline delivers: its one colour
/// frame with its second depth frame (the first finds no colour frame to be synchronised with
/// and is not delivered), depth aligned by edgetrace's own `align` module.
fn replay_of_the_played_frames(office: &Path) -> (ReplaySource, tempfile::TempDir) {
    let folder = tempfile::tempdir().unwrap();
    for file in ["intrinsics.json", "color_000.png", "depth_001.png"] {
        std::fs::copy(office.join(file), folder.path().join(file)).unwrap();
    }
    (ReplaySource::open(folder.path()).unwrap(), folder)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_bag_plays_through_the_camera_service_with_its_intrinsics_and_edge() {
    let office = office();
    let dir = tempfile::tempdir().unwrap();
    let bag = office.join(BAG);
    let config = cell_file(
        dir.path(),
        "bag",
        &format!("bag = {:?}", bag.display().to_string()),
    );
    let (camera, endpoints) = start_service("camera", &config, &dir.path().join("camera.log"));
    let _camera = Children(vec![camera]);
    let session = zenoh_session(&zenoh_of(&endpoints)).await;

    // camera/info: the recording's colour camera and depth units.
    let info: CameraInfo = next(
        &session,
        keys::camera_info(&CELL.parse::<edgetrace_bus::CellId>().unwrap()).to_string(),
    )
    .await;
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(office.join("intrinsics.json")).unwrap())
            .unwrap();
    let (width, height, [fx, fy, ppx, ppy], coeffs) = json_stream(&json["streams"]["color"]);
    assert_eq!(
        json["streams"]["color"]["model"],
        "distortion.brown_conrady"
    );
    assert_eq!((info.width, info.height), (width, height));
    assert_eq!(info.model, v1::DistortionModel::BrownConrady as i32);
    let published = [info.fx, info.fy, info.ppx, info.ppy];
    let recorded = [fx, fy, ppx, ppy];
    let scale = json["depth_scale_m_per_unit"].as_f64().unwrap();
    // librealsense's values are f32; intrinsics.json wrote them out in full.
    let as_f32 = |v: &[f64]| v.iter().map(|x| *x as f32).collect::<Vec<f32>>();
    assert_eq!(as_f32(&published), as_f32(&recorded), "{info:?}");
    assert_eq!(as_f32(&info.coeffs), as_f32(&coeffs), "{info:?}");
    assert_eq!(info.depth_scale_m as f32, scale as f32, "{info:?}");
    let largest = published
        .iter()
        .zip(&recorded)
        .chain(info.coeffs.iter().zip(&coeffs))
        .chain([(&info.depth_scale_m, &scale)])
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    println!(
        "camera/info from {}: {}x{} fx {} fy {} ppx {} ppy {} {:?} coeffs {:?}, depth scale {} \
         m; largest difference from intrinsics.json {largest:e}",
        info.source,
        info.width,
        info.height,
        info.fx,
        info.fy,
        info.ppx,
        info.ppy,
        v1::DistortionModel::try_from(info.model).unwrap(),
        info.coeffs,
        info.depth_scale_m
    );
    assert!(info.source.starts_with("realsense-bag:"), "{}", info.source);

    // Frames come once the arm says where the camera is: stand in for the arm driver.
    let arm = session.clone();
    let stand_in = tokio::spawn(async move {
        let state = ArmState {
            t_base_flange: Some(edgetrace_proto::pose_from_isometry(&Isometry3::identity())),
            ..ArmState::default()
        };
        let mut tick = tokio::time::interval(Duration::from_millis(50));
        loop {
            tick.tick().await;
            arm.put(arm_state_key(CELL), state.encode_to_vec())
                .await
                .unwrap();
        }
    });
    let frame: RgbdFrame = next(
        &session,
        keys::camera_frame(&CELL.parse::<edgetrace_bus::CellId>().unwrap()).to_string(),
    )
    .await;
    stand_in.abort();
    assert_eq!((frame.width, frame.height), (width, height));
    let depth = edgetrace_proto::depth_values(&frame.depth_u16le);
    let k = edgetrace_detect::intrinsics_from_info(&info).unwrap();
    let config = DetectorConfig::default();
    let detect = |color_rgb: &[u8], depth: &[u16], k, depth_scale_m| {
        let view = ImageView {
            width,
            height,
            color_rgb,
            depth,
            depth_scale_m,
        };
        detect_acute(&view, k, &config).unwrap()
    };
    let played = detect(&frame.color_rgb8, &depth, &k, frame.depth_scale_m);
    let (mut replay, _folder) = replay_of_the_played_frames(&office);
    let capture = replay.capture(&Isometry3::identity()).unwrap();
    let r = replay.intrinsics();
    assert_eq!(
        as_f32(&[r.fx, r.fy, r.ppx, r.ppy]),
        as_f32(&[k.fx, k.fy, k.ppx, k.ppy])
    );
    let replayed = detect(
        &capture.color_rgb,
        &capture.depth(),
        replay.intrinsics(),
        replay.depth_scale_m(),
    );

    // Every pixel of either edge within 1 px of the other's, and the points of the pixels both
    // have within 1 mm.
    let farthest = |a: &AcuteEdge, b: &AcuteEdge| {
        a.pixels
            .iter()
            .map(|p| {
                b.pixels
                    .iter()
                    .map(|q| {
                        let (du, dv) = (p[0] as f64 - q[0] as f64, p[1] as f64 - q[1] as f64);
                        (du * du + dv * dv).sqrt()
                    })
                    .fold(f64::INFINITY, f64::min)
            })
            .fold(0.0, f64::max)
    };
    let pixel_diff = farthest(&played, &replayed).max(farthest(&replayed, &played));
    let shared: Vec<f64> = played
        .pixels
        .iter()
        .zip(&played.points_camera)
        .filter_map(|(p, a)| {
            let i = replayed.pixels.iter().position(|q| q == p)?;
            Some((a - replayed.points_camera[i]).norm() * 1000.0)
        })
        .collect();
    let point_diff = shared.iter().copied().fold(0.0, f64::max);
    let mean_diff = shared.iter().sum::<f64>() / shared.len().max(1) as f64;
    println!(
        "edge from the bag: {} pixels, from {} to {}; from the PNG replay: {} pixels, from {} to \
         {}; pixels at most {pixel_diff:.2} px apart; {} pixels in both, their points at most \
         {point_diff:.3} mm apart (mean {mean_diff:.3} mm)",
        played.pixels.len(),
        fmt_px(played.pixels.first()),
        fmt_px(played.pixels.last()),
        replayed.pixels.len(),
        fmt_px(replayed.pixels.first()),
        fmt_px(replayed.pixels.last()),
        shared.len()
    );
    assert!(played.pixels.len() >= config.min_edge_pixels, "{played:?}");
    assert!(pixel_diff <= 1.0, "edge pixels {pixel_diff} px apart");
    assert!(
        shared.len() * 10 >= played.pixels.len().max(replayed.pixels.len()) * 9,
        "only {} of {} / {} pixels in both edges",
        shared.len(),
        played.pixels.len(),
        replayed.pixels.len()
    );
    assert!(point_diff <= 1.0, "edge points {point_diff} mm apart");
}

fn fmt_px(p: Option<&[u32; 2]>) -> String {
    p.map_or_else(|| "-".into(), |p| format!("({}, {})", p[0], p[1]))
}

/// Runs `edgetrace camera` on `config` until it exits; `None` if it came up instead (then it is
/// stopped), else its exit code and what it printed.
fn run_camera(config: &Path, dir: &Path) -> Option<(Option<i32>, String)> {
    let ready = dir.join(format!(
        "{}.ready.json",
        config.file_stem().unwrap().to_string_lossy()
    ));
    let log = ready.with_extension("log");
    let mut child = Command::new(BIN)
        .args(["camera", "--config"])
        .arg(config)
        .arg("--ready-file")
        .arg(&ready)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    let mut status = None;
    let up = Endpoints::wait_for(&ready, Duration::from_secs(30), || {
        match child.try_wait().unwrap() {
            Some(s) => {
                status = Some(s);
                Err("exited".into())
            }
            None => Ok(()),
        }
    });
    if up.is_ok() {
        let _ = child.kill();
        let _ = child.wait();
        return None;
    }
    let status = status.unwrap_or_else(|| panic!("the camera neither came up nor exited: {up:?}"));
    Some((status.code(), std::fs::read_to_string(&log).unwrap()))
}

#[test]
fn a_missing_device_a_wrong_serial_and_a_file_that_is_no_recording_are_named() {
    let office = office();
    let dir = tempfile::tempdir().unwrap();

    let not_a_bag = office.join("intrinsics.json");
    let config = cell_file(
        dir.path(),
        "not-a-bag",
        &format!("bag = {:?}", not_a_bag.display().to_string()),
    );
    let (code, log) = run_camera(&config, dir.path()).expect("a JSON file played as a bag");
    assert_eq!(code, Some(2), "{log}");
    let expected = format!("{} is not a RealSense recording", not_a_bag.display());
    assert!(
        log.contains(&expected) && log.contains("#ROSBAG V2.0"),
        "{log}"
    );
    println!("not a bag: {}", log.trim());

    let live = cell_file(dir.path(), "no-device", "");
    let Some((code, log)) = run_camera(&live, dir.path()) else {
        println!("a RealSense is connected: the no-device cases do not apply");
        return;
    };
    assert_eq!(code, Some(2), "{log}");
    assert!(
        log.contains("[camera] realsense: no RealSense device connected"),
        "{log}"
    );
    println!("no device: {}", log.trim());

    let serial = cell_file(dir.path(), "wrong-serial", "serial = \"000000000000\"");
    let (code, log) = run_camera(&serial, dir.path()).expect("a camera with a made-up serial");
    assert_eq!(code, Some(2), "{log}");
    assert!(
        log.contains("no RealSense device with serial \"000000000000\": none is connected"),
        "{log}"
    );
    println!("wrong serial: {}", log.trim());
}
