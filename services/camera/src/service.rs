//! The camera service's bus loop. It follows the arm (`arm/state`) to know where the
//! eye-in-hand camera is, captures at the configured rate, and publishes `camera/frame`
//! stamped with T_base_camera at capture, `camera/info` every second, and serves the scene's
//! ground truth on `camera/ground_truth` when the source knows it.

use crate::replay::ReplaySource;
use crate::source::{FrameSource, SimSource};
use anyhow::Context;
use edgetrace_bus::{Bus, Header, Shutdown, keys};
use edgetrace_optics::{DistortionModel, Intrinsics};
use edgetrace_proto::v1::{self, CameraInfo, GroundTruth, RgbdFrame};
use edgetrace_proto::{isometry_from_pose, pose_from_isometry, vec3_from_point};
use edgetrace_sim::{Checkerboard, ColorNoise, NoiseModel};
use nalgebra::Isometry3;
use serde::Deserialize;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// The `[camera]` section of the cell file.
#[derive(Debug, Clone, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraConfig {
    /// "sim", "replay" (a recorded folder, see `replay_dir`) or "realsense" (a live D435, or the
    /// `.bag` recording `bag`, through librealsense2; the `realsense` cargo feature, on by
    /// default).
    pub source: String,
    /// Scene for the simulated source.
    pub scene: String,
    /// Where the simulated scene stands in the world (T_world_scene).
    pub t_world_scene: edgetrace_cell::Transform,
    /// Sensor noise of the simulated source: "none" or "d435" (depth noise as the D435's:
    /// RMS z² · 0.08 / (f · 50 mm), no depth at occluding edges and grazing angles).
    pub noise: String,
    /// Frames per second to publish (a replay loops through its frames at this rate).
    pub rate_hz: f64,
    /// Image size of the simulated and the live source; a replay or a bag has its recording's
    /// size.
    pub width: u32,
    pub height: u32,
    /// Frames per second the live RealSense streams depth at (a D435 offers 6, 15, 30, 60 and
    /// 90 at 848x480); frames are published at `rate_hz`.
    pub fps: u32,
    /// Frames per second of the live RealSense's colour stream; unset, `fps` (a D435's colour
    /// camera streams 848x480 at up to 60, so depth at 90 needs this at 30 or 60).
    pub color_fps: Option<u32>,
    /// Folder the "replay" source plays (color_NNN.png, depth_NNN.png, intrinsics.json); a
    /// relative path is taken from the cell file's folder.
    pub replay_dir: PathBuf,
    /// Serial number of the RealSense to open; empty: the first one found.
    pub serial: String,
    /// A RealSense recording (`.bag`) for the "realsense" source to play instead of a live
    /// device, through librealsense's playback device, in a loop and not in real time; a
    /// relative path is taken from the cell file's folder. Empty: a live device.
    pub bag: PathBuf,
    /// `[camera.sim]`: simulation-only truths the cell itself does not know.
    pub sim: SimTruth,
}

/// The `[camera.sim]` section: what the simulated camera really is where it may differ from what
/// the cell believes, so a wrong belief (and its calibration) can be simulated, and what the
/// simulated world holds besides the scene.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimTruth {
    /// Where the camera really sits on the flange. Frames are rendered from it but stamped with
    /// the cell's `[robot] t_flange_camera`; unset, the two are the same.
    pub true_t_flange_camera: Option<edgetrace_cell::Transform>,
    /// A checkerboard calibration target standing in the world beside the scene.
    pub board: Option<SimBoard>,
    /// Colour noise of the simulated RGB sensor: "none" (the default) or "d435" (blur and
    /// Gaussian noise of the D435's colour camera, see `ColorNoise::d435_rgb`).
    pub color_noise: String,
}

impl Default for SimTruth {
    fn default() -> Self {
        Self {
            true_t_flange_camera: None,
            board: None,
            color_noise: "none".into(),
        }
    }
}

/// `[camera.sim] board`: a printed checkerboard with `cols` × `rows` inner corners and squares of
/// `square_m`, its frame (origin at the first inner corner, x along a row, z into the print) at
/// `t_world_board`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimBoard {
    pub cols: u32,
    pub rows: u32,
    pub square_m: f64,
    pub t_world_board: edgetrace_cell::Transform,
}

impl CameraConfig {
    /// The hand-eye transform the frames are rendered from: the simulated truth if set, else
    /// the cell's `believed` one. Setting a truth for a source that is not simulated is an error.
    pub fn rendered_t_flange_camera(
        &self,
        believed: &edgetrace_cell::Transform,
    ) -> anyhow::Result<Isometry3<f64>> {
        match &self.sim.true_t_flange_camera {
            None => Ok(believed.isometry()),
            Some(truth) if self.source == "sim" => Ok(truth.isometry()),
            Some(_) => anyhow::bail!(
                "[camera.sim] true_t_flange_camera applies to the \"sim\" source only, not {:?}",
                self.source
            ),
        }
    }
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            source: "sim".into(),
            scene: "aerostructure-600".into(),
            t_world_scene: edgetrace_cell::Transform::default(),
            noise: "none".into(),
            rate_hz: 30.0,
            width: 848,
            height: 480,
            fps: 30,
            color_fps: None,
            replay_dir: PathBuf::new(),
            serial: String::new(),
            bag: PathBuf::new(),
            sim: SimTruth::default(),
        }
    }
}

fn wire_model(model: DistortionModel) -> v1::DistortionModel {
    match model {
        DistortionModel::None => v1::DistortionModel::None,
        DistortionModel::BrownConrady => v1::DistortionModel::BrownConrady,
        DistortionModel::InverseBrownConrady => v1::DistortionModel::InverseBrownConrady,
    }
}

fn camera_info(source: &dyn FrameSource, header: &Header) -> CameraInfo {
    let k: &Intrinsics = source.intrinsics();
    CameraInfo {
        header: Some(header.now()),
        width: k.width,
        height: k.height,
        fx: k.fx,
        fy: k.fy,
        ppx: k.ppx,
        ppy: k.ppy,
        model: wire_model(k.model) as i32,
        coeffs: k.coeffs.to_vec(),
        depth_scale_m: source.depth_scale_m(),
        source: source.describe(),
    }
}

/// Sources this build can open.
const SOURCES: &str = if cfg!(feature = "realsense") {
    "\"sim\", \"replay\", \"realsense\""
} else {
    "\"sim\", \"replay\""
};

/// Opens the configured source; relative paths are taken from `config_dir`.
fn open_source(config: &CameraConfig, config_dir: &Path) -> anyhow::Result<Box<dyn FrameSource>> {
    anyhow::ensure!(
        config.rate_hz > 0.0 && config.rate_hz <= 90.0,
        "[camera] rate_hz must be within (0, 90], got {}",
        config.rate_hz
    );
    match config.source.as_str() {
        "sim" => {
            let scene = edgetrace_sim::scene_by_name(&config.scene)
                .map_err(|e| anyhow::anyhow!("[camera] scene: {e}"))?;
            let intrinsics = Intrinsics::d435_at(config.width, config.height);
            intrinsics
                .validate()
                .map_err(|e| anyhow::anyhow!("[camera] width/height: {e}"))?;
            let noise = match config.noise.as_str() {
                "none" => NoiseModel::none(),
                "d435" => NoiseModel::d435(),
                other => anyhow::bail!(
                    "[camera] noise {other:?} is not a noise model; valid: \"none\", \"d435\""
                ),
            };
            let noise = match config.sim.color_noise.as_str() {
                "none" => noise,
                "d435" => noise.with_color_noise(ColorNoise::d435_rgb()),
                other => anyhow::bail!(
                    "[camera.sim] color_noise {other:?} is not a noise model; valid: \"none\", \"d435\""
                ),
            };
            let board = match &config.sim.board {
                None => None,
                Some(b) => {
                    let board = Checkerboard::new(b.cols, b.rows, b.square_m)
                        .map_err(|e| anyhow::anyhow!("[camera.sim] board: {e}"))?;
                    Some((board, b.t_world_board.isometry()))
                }
            };
            Ok(Box::new(SimSource::new(
                scene,
                board,
                intrinsics,
                config.t_world_scene.isometry(),
                noise,
            )))
        }
        "replay" => {
            anyhow::ensure!(
                !config.replay_dir.as_os_str().is_empty(),
                "[camera] source \"replay\" needs replay_dir"
            );
            let dir = config_dir.join(&config.replay_dir);
            let source = ReplaySource::open(&dir).context("[camera] replay_dir")?;
            Ok(Box::new(source))
        }
        #[cfg(feature = "realsense")]
        "realsense" => {
            use crate::realsense::{Input, RealSenseSource};
            let bag = config_dir.join(&config.bag);
            let input = if config.bag.as_os_str().is_empty() {
                Input::Live {
                    serial: (!config.serial.is_empty()).then_some(config.serial.as_str()),
                    width: config.width,
                    height: config.height,
                    fps: config.fps,
                    color_fps: config.color_fps.unwrap_or(config.fps),
                }
            } else {
                anyhow::ensure!(
                    config.serial.is_empty(),
                    "[camera] bag and serial exclude each other: a recording plays the device \
                     it was recorded from"
                );
                Input::Bag(&bag)
            };
            let source = RealSenseSource::open(input).context("[camera] realsense")?;
            Ok(Box::new(source))
        }
        #[cfg(not(feature = "realsense"))]
        "realsense" => anyhow::bail!(
            "[camera] source \"realsense\" needs edgetrace-camera's `realsense` cargo feature \
             (on by default, left out of this build); valid here: {SOURCES}"
        ),
        other => anyhow::bail!("[camera] unknown source {other:?}; valid: {SOURCES}"),
    }
}

/// What the camera service runs with: its frame source, its rate and where the camera sits.
pub struct Camera {
    pub source: Box<dyn FrameSource>,
    pub rate_hz: f64,
    /// Where the cell believes its base is (a simulated mobile base's arm state moves it).
    pub t_world_base: Isometry3<f64>,
    /// Where the cell believes the camera is on the flange: frames are stamped with it.
    pub t_flange_camera: Isometry3<f64>,
    /// Where a simulated camera really is on the flange: frames are rendered from it.
    pub t_flange_camera_rendered: Isometry3<f64>,
}

impl Camera {
    /// The camera a cell file describes, its source opened.
    pub fn load(config_path: &Path, common: &edgetrace_cell::CellCommon) -> anyhow::Result<Self> {
        let config: CameraConfig = edgetrace_cell::section(config_path, "camera")?;
        let config_dir = config_path.parent().unwrap_or(Path::new("."));
        Ok(Self {
            source: open_source(&config, config_dir)?,
            rate_hz: config.rate_hz,
            t_world_base: common.robot.t_world_base.isometry(),
            t_flange_camera: common.robot.t_flange_camera.isometry(),
            t_flange_camera_rendered: config
                .rendered_t_flange_camera(&common.robot.t_flange_camera)?,
        })
    }
}

/// Runs the service until SIGTERM or Ctrl-C; once it is up, `ready` learns where it listens.
pub async fn run(config_path: &Path, ready: &edgetrace_bus::ReadyFile) -> anyhow::Result<()> {
    let common = edgetrace_cell::load_common(config_path)?;
    let camera = Camera::load(config_path, &common)?;
    let shutdown = Shutdown::on_signals()?;
    let bus = Bus::open(&common.bus, &common.cell).await?;
    ready.report(&bus, None).await?;
    serve(bus, camera, shutdown).await
}

/// Publishes the cell's frames and camera info on `bus` until `shutdown` fires, then closes the
/// session.
pub async fn serve(bus: Bus, camera: Camera, shutdown: Shutdown) -> anyhow::Result<()> {
    let Camera {
        source,
        rate_hz,
        mut t_world_base,
        t_flange_camera,
        t_flange_camera_rendered,
    } = camera;
    let alive = bus.announce("camera").await?;
    let cell = bus.cell().clone();
    let arm_state = bus.subscribe_latest(keys::arm_state(&cell)).await?;
    let frames = bus.publisher_frames(keys::camera_frame(&cell)).await?;
    let info = bus.publisher_latest(keys::camera_info(&cell)).await?;
    let frame_header = Header::new(&cell);
    let info_header = Header::new(&cell);
    let source = Arc::new(Mutex::new(source));

    serve_ground_truth(&bus, source.clone(), t_world_base).await?;
    tracing::info!(%cell, source = %source.lock().unwrap().describe(), "camera running");

    let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / rate_hz));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut info_tick = tokio::time::interval(Duration::from_secs(1));
    let mut flange: Option<Isometry3<f64>> = None;
    loop {
        tokio::select! {
            _ = shutdown.requested() => break,
            state = arm_state.recv() => {
                let state = state.context("arm state subscription")?;
                if let Some(pose) = state.sim_t_world_base.as_ref().and_then(isometry_from_pose) {
                    t_world_base = pose;
                }
                match state.t_base_flange.as_ref().and_then(isometry_from_pose) {
                    Some(pose) => flange = Some(pose),
                    None => tracing::warn!("arm state without a valid flange pose ignored"),
                }
            }
            _ = info_tick.tick() => {
                let message = camera_info(source.lock().unwrap().as_ref(), &info_header);
                if let Err(e) = info.put(&message).await {
                    tracing::warn!("publishing the camera info: {e}");
                }
            }
            _ = tick.tick() => {
                // No frame until the arm says where the camera is: a frame with a wrong pose
                // would map every pixel to the wrong place.
                let Some(t_base_flange) = flange else { continue };
                let t_base_camera = t_base_flange * t_flange_camera;
                // Rendered from where the camera really is, stamped with where the cell believes.
                let t_world_camera_rendered =
                    t_world_base * t_base_flange * t_flange_camera_rendered;
                let stamp = edgetrace_bus::clock::now_ns();
                let source = source.clone();
                let rendering = tokio::task::spawn_blocking(move || {
                    let mut source = source.lock().unwrap();
                    let capture = source.capture_at(&t_world_camera_rendered, &t_base_camera);
                    let k = source.intrinsics();
                    capture.map(|c| (c, k.width, k.height, source.depth_scale_m()))
                });
                // A frame takes a while to render or arrive; a shutdown meanwhile drops the
                // token at once, rather than a frame later, so the cell stops its arm sooner.
                let capture = tokio::select! {
                    _ = shutdown.requested() => break,
                    capture = rendering => capture?,
                };
                // A recording with poses says where its frame was really taken.
                let ((capture, taken_at), width, height, depth_scale_m) = match capture {
                    Ok(capture) => capture,
                    Err(e) => {
                        tracing::warn!("no frame: {e:#}");
                        continue;
                    }
                };
                let frame = RgbdFrame {
                    header: Some(frame_header.next(stamp)),
                    width,
                    height,
                    color_rgb8: capture.color_rgb,
                    depth_u16le: capture.depth_u16le,
                    depth_scale_m,
                    t_base_camera: Some(pose_from_isometry(&taken_at.unwrap_or(t_base_camera))),
                };
                if let Err(e) = frames.put(&frame).await {
                    tracing::warn!("publishing a frame: {e}");
                }
            }
        }
    }
    drop(alive);
    bus.close().await;
    Ok(())
}

/// Answers ground-truth queries (simulated sources only).
async fn serve_ground_truth(
    bus: &Bus,
    source: Arc<Mutex<Box<dyn FrameSource>>>,
    t_world_base: Isometry3<f64>,
) -> anyhow::Result<()> {
    let reply = {
        let source = source.lock().unwrap();
        let Some((scene, edge)) = source.ground_truth() else {
            return Ok(());
        };
        GroundTruth {
            header: Some(Header::new(bus.cell()).now()),
            scene: scene.to_string(),
            edge_world: edge.iter().map(vec3_from_point).collect(),
            t_world_base: Some(pose_from_isometry(&t_world_base)),
        }
    };
    let queryable = bus.queryable(keys::ground_truth(bus.cell())).await?;
    tokio::spawn(async move {
        loop {
            match queryable.recv().await {
                Ok(query) => {
                    if let Err(e) = query.reply(&reply).await {
                        tracing::warn!("ground truth reply: {e}");
                    }
                }
                Err(e) => {
                    tracing::warn!("ground truth queryable closed: {e}");
                    return;
                }
            }
        }
    });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(source: &str) -> CameraConfig {
        CameraConfig {
            source: source.into(),
            ..CameraConfig::default()
        }
    }

    fn open_err(config: &CameraConfig) -> String {
        let err = open_source(config, Path::new("."))
            .err()
            .expect("bad config accepted");
        format!("{err:#}")
    }

    #[test]
    fn replay_dir_is_taken_from_the_config_folder() {
        let config = CameraConfig {
            replay_dir: "../../../shared/data/realsense-d435-office".into(),
            ..config("replay")
        };
        let source = open_source(&config, Path::new(env!("CARGO_MANIFEST_DIR"))).unwrap();
        assert!(source.describe().starts_with("replay:"));
        let info = camera_info(source.as_ref(), &Header::new("test"));
        assert_eq!((info.width, info.height), (640, 480));
        assert_eq!(info.model, v1::DistortionModel::BrownConrady as i32);
    }

    #[cfg(feature = "realsense")]
    #[test]
    fn a_bag_is_taken_from_the_config_folder_and_excludes_a_serial() {
        crate::realsense::in_own_process(
            module_path!(),
            "a_bag_is_taken_from_the_config_folder_and_excludes_a_serial",
            || {
                let config = CameraConfig {
                    bag:
                        "../../../shared/data/realsense-d435-office/single_depth_color_640x480.bag"
                            .into(),
                    ..config("realsense")
                };
                let source = open_source(&config, Path::new(env!("CARGO_MANIFEST_DIR"))).unwrap();
                assert!(source.describe().starts_with("realsense-bag:"));
                let info = camera_info(source.as_ref(), &Header::new("test"));
                assert_eq!((info.width, info.height), (640, 480));
                let both = CameraConfig {
                    serial: "728612070259".into(),
                    ..config
                };
                let e = open_err(&both);
                assert!(e.contains("bag and serial exclude each other"), "{e}");
            },
        );
    }

    #[test]
    fn simulated_truth_replaces_the_believed_hand_eye_for_rendering_only() {
        let believed = edgetrace_cell::Transform {
            xyz: [0.05, 0.0, 0.0],
            rpy: [0.0, 0.0, -1.5],
        };
        let truth = edgetrace_cell::Transform {
            xyz: [0.06, 0.01, 0.0],
            rpy: [0.02, 0.0, -1.5],
        };
        let unset = config("sim");
        assert_eq!(
            unset.rendered_t_flange_camera(&believed).unwrap(),
            believed.isometry()
        );
        let set = CameraConfig {
            sim: SimTruth {
                true_t_flange_camera: Some(truth),
                ..SimTruth::default()
            },
            ..config("sim")
        };
        assert_eq!(
            set.rendered_t_flange_camera(&believed).unwrap(),
            truth.isometry()
        );
        let replay = CameraConfig {
            source: "replay".into(),
            ..set
        };
        let e = replay.rendered_t_flange_camera(&believed).unwrap_err();
        assert!(e.to_string().contains("[camera.sim]"), "{e}");
    }

    #[test]
    fn a_simulated_board_is_seen_and_bad_board_or_noise_settings_are_explained() {
        let board = SimBoard {
            cols: 9,
            rows: 6,
            square_m: 0.02,
            // Facing the camera 0.3 m ahead of it, the board's middle on its view axis.
            t_world_board: edgetrace_cell::Transform {
                xyz: [-0.08, -0.05, 0.3],
                rpy: [0.0; 3],
            },
        };
        let with = |board: SimBoard, color_noise: &str| CameraConfig {
            width: 424,
            height: 240,
            sim: SimTruth {
                board: Some(board),
                color_noise: color_noise.into(),
                ..SimTruth::default()
            },
            ..config("sim")
        };
        let mut source = open_source(&with(board.clone(), "d435"), Path::new(".")).unwrap();
        let frame = source.capture(&Isometry3::identity()).unwrap();
        let middle = 3 * (120 * 424 + 212);
        // The board's middle lies on a line between squares: the two either side of it differ.
        let at = |du: isize, dv: isize| {
            f64::from(frame.color_rgb[(middle as isize + 3 * (dv * 424 + du)) as usize])
        };
        assert!((at(-4, -4) - at(4, -4)).abs() > 100.0);
        assert!((299..=301).contains(&frame.depth()[120 * 424 + 212]));
        let e = open_err(&with(board.clone(), "loud"));
        assert!(
            e.contains("[camera.sim] color_noise") && e.contains("\"loud\""),
            "{e}"
        );
        let e = open_err(&with(SimBoard { cols: 8, ..board }, "none"));
        assert!(
            e.contains("[camera.sim] board") && e.contains("8 x 6"),
            "{e}"
        );
    }

    #[test]
    fn unusable_sources_are_explained() {
        assert!(open_err(&config("replay")).contains("needs replay_dir"));
        let missing = CameraConfig {
            replay_dir: "/nonexistent/recording".into(),
            ..config("replay")
        };
        let e = open_err(&missing);
        assert!(
            e.contains("[camera] replay_dir") && e.contains("/nonexistent/recording"),
            "{e}"
        );
        let e = open_err(&config("kinect"));
        assert!(e.contains("\"kinect\"") && e.contains("\"replay\""), "{e}");
        #[cfg(not(feature = "realsense"))]
        assert!(open_err(&config("realsense")).contains("`realsense` cargo feature"));
    }
}
