//! The calibration routine against scripted services on a real Zenoh session: a driver that
//! refuses every move makes the routine stop with the driver's reason; a move the driver's
//! watchdog stopped is sent again; a camera that never answers, or sends no frame, is named
//! with the key the routine waited on.

use edgetrace_bus::{Bus, BusConfig, Header, keys};
use edgetrace_calibration::routine;
use edgetrace_proto::v1::{ArmState, ArmStatus, CameraInfo, DistortionModel, arm_command::Command};
use edgetrace_robot::robot::RobotModel;
use parking_lot::Mutex;
use std::net::TcpListener;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

/// What the scripted driver answers a trajectory with.
const REASON: &str = "joint 2 speed 1.40 rad/s over its limit 1.05";

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn cell_file(dir: &Path, cell: &str, port: u16) -> std::path::PathBuf {
    let path = dir.join(format!("{cell}.toml"));
    std::fs::write(
        &path,
        format!(
            r#"cell = "{cell}"
[bus]
connect = ["tcp/127.0.0.1:{port}"]
listen = ["tcp/127.0.0.1:0"]
[robot]
model = "mover6"
t_flange_tool = {{ xyz = [0.0, 0.0, 0.10] }}
t_flange_camera = {{ xyz = [0.05, 0.0, 0.0], rpy = [0.0, 0.0, -1.5707963267948966] }}
[calibration]
timeout_s = 3.0
"#
        ),
    )
    .unwrap();
    path
}

/// How the scripted driver answers trajectories.
#[derive(Clone, Copy, PartialEq)]
enum Driver {
    /// Refuses every one.
    Refuses,
    /// Reports the first one stopped by its watchdog, and every later one done at once.
    StopsTheFirst,
}

/// A driver that publishes the Mover6 at home and answers trajectories as `driver` says, and
/// (if `camera`) a camera that publishes its intrinsics but never a frame.
async fn scripted_cell(cell: &str, port: u16, driver: Driver, camera: bool) -> Bus {
    let config = BusConfig {
        listen: vec![format!("tcp/127.0.0.1:{port}")],
        ..BusConfig::default()
    };
    let cell: edgetrace_bus::CellId = cell.parse().unwrap();
    let bus = Bus::open(&config, &cell).await.unwrap();
    let states = bus.publisher_latest(keys::arm_state(&cell)).await.unwrap();
    let commands = bus.subscribe(keys::arm_command(&cell)).await.unwrap();
    let infos = bus
        .publisher_latest(keys::camera_info(&cell))
        .await
        .unwrap();
    // The last trajectory and how many there were.
    let last = Arc::new(Mutex::new(None::<(u64, usize)>));
    let seen = last.clone();
    tokio::spawn(async move {
        while let Ok(command) = commands.recv().await {
            if let Some(Command::Trajectory(t)) = command.command {
                let mut seen = seen.lock();
                let count = seen.map_or(0, |(_, n)| n) + 1;
                *seen = Some((t.trajectory_id, count));
            }
        }
    });
    let header = Header::new(&cell);
    tokio::spawn(async move {
        let home = RobotModel::mover6().home();
        let mut tick = tokio::time::interval(Duration::from_millis(20));
        loop {
            tick.tick().await;
            let (status, id, message) = match (*last.lock(), driver) {
                (None, _) => (ArmStatus::Idle, 0, String::new()),
                (Some((id, _)), Driver::Refuses) => (
                    ArmStatus::Fault,
                    id,
                    format!("rejected trajectory {id}: {REASON}"),
                ),
                (Some((id, 1)), Driver::StopsTheFirst) => (
                    ArmStatus::Watchdog,
                    id,
                    format!("watchdog: no command for 0.540 s during trajectory {id}"),
                ),
                (Some((id, _)), Driver::StopsTheFirst) => (ArmStatus::Idle, id, String::new()),
            };
            let state = ArmState {
                header: Some(header.now()),
                positions: home.clone(),
                velocities: vec![0.0; home.len()],
                status: status as i32,
                trajectory_id: id,
                message,
                ..ArmState::default()
            };
            if states.put(&state).await.is_err() {
                return;
            }
            if camera {
                let info = CameraInfo {
                    header: Some(header.now()),
                    width: 848,
                    height: 480,
                    fx: 426.8,
                    fy: 426.8,
                    ppx: 421.4,
                    ppy: 240.9,
                    model: DistortionModel::BrownConrady as i32,
                    coeffs: vec![0.0; 5],
                    depth_scale_m: 0.001,
                    source: "scripted".into(),
                };
                if infos.put(&info).await.is_err() {
                    return;
                }
            }
        }
    });
    bus
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_refused_move_and_a_silent_camera_are_explained() {
    let dir = tempfile::tempdir().unwrap();

    let port = free_port();
    let _cell = scripted_cell("refusing", port, Driver::Refuses, true).await;
    let config = cell_file(dir.path(), "refusing", port);
    let e = routine::calibrate(&config, 10, &mut |_| {})
        .await
        .unwrap_err();
    let e = format!("{e:#}");
    assert!(
        e.contains("refused the move to view 1") && e.contains(REASON),
        "{e}"
    );

    let port = free_port();
    let _cell = scripted_cell("blind", port, Driver::Refuses, false).await;
    let config = cell_file(dir.path(), "blind", port);
    let e = routine::calibrate(&config, 10, &mut |_| {})
        .await
        .unwrap_err();
    let e = format!("{e:#}");
    assert!(
        e.contains("edgetrace/cell/blind/camera/info") && e.contains("the camera of cell"),
        "{e}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_move_stopped_by_the_watchdog_is_sent_again_and_a_camera_without_frames_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let _cell = scripted_cell("stopping", port, Driver::StopsTheFirst, true).await;
    let config = cell_file(dir.path(), "stopping", port);
    let mut steps = Vec::new();
    let e = routine::calibrate(&config, 10, &mut |p| steps.push(format!("{p:?}")))
        .await
        .unwrap_err();
    let e = format!("{e:#}");
    assert!(
        e.contains("view 1: no frame after the arm settled")
            && e.contains("edgetrace/cell/stopping/camera/frame"),
        "{e}"
    );
    assert!(
        steps[1].starts_with("Retrying { goal: \"view 1\"")
            && steps[2].starts_with("Reached { view: 1"),
        "{steps:?}"
    );
}
