//! The camera service's bus loop. It follows the arm (`arm/state`) to know where the
//! eye-in-hand camera is, captures at the configured rate, and publishes `camera/frame`
//! stamped with its exposure instant (its arrival less `[camera] time_offset_s`) and with
//! T_base_camera there (the arm's flange poses interpolated at it, [`crate::pose_history`]),
//! `camera/info` every second, hands what a ROS 2 viewer shows to [`crate::ros2_view`] when
//! `[ros2] publish` asks, and serves the scene's ground truth on `camera/ground_truth`
//! when the source knows it. A simulated camera in a cell with `[sim.errors]` renders the true
//! world at each frame's true exposure ([`crate::sim_truth`]).

use crate::pose_history::{Coverage, PoseHistory};
use crate::replay::ReplaySource;
use crate::ros2_view::{ArmPose, CameraView, FlangeMounts};
use crate::sim_truth::TrueCamera;
use crate::source::{FrameSource, SimSource};
use anyhow::Context;
use edgetrace_bus::{Bus, Header, Shutdown, keys};
use edgetrace_optics::{DistortionModel, Intrinsics};
use edgetrace_proto::v1::{self, ArmState, CameraInfo, GroundTruth, RgbdFrame};
use edgetrace_proto::{isometry_from_pose, pose_from_isometry, vec3_from_point};
use edgetrace_robot::RobotModel;
use edgetrace_ros2::view::ViewSection;
use edgetrace_sim::errors::{ErrorSource, SimSection, TrueWorld};
use edgetrace_sim::{Checkerboard, ColorNoise, NoiseModel};
use nalgebra::Isometry3;
use parking_lot::Mutex;
use serde::Deserialize;
use std::path::{Path, PathBuf};
use std::sync::Arc;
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
    /// Sensor noise of the simulated source: "none", "d435" (depth noise as the D435's:
    /// RMS z² · 0.08 / (f · 50 mm), no depth at occluding edges and grazing angles) or
    /// "d435-stereo" (the D435's depth as its stereo matcher makes it: correlated disparity
    /// noise, disparity levels, shadow bands, mixed pixels and holes; `NoiseModel::d435_stereo`).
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
    /// The camera's latency from a frame's exposure to its arrival here, s (0..1; measured on
    /// the cell, e.g. 0.06–0.07 for a D435's depth). Each frame is stamped with its exposure
    /// instant, its arrival less this, and T_base_camera is the arm's pose interpolated at that
    /// instant from the arm's states. 0 (the default): the frame is stamped at its arrival with
    /// the arm's latest pose.
    pub time_offset_s: f64,
    /// How much longer than true the source reads depth (measured on the cell by `edgetrace
    /// calibrate`; 0.012: 1.2 % long). Frames and the camera info carry the source's depth
    /// units divided by 1 + this, so every depth read from them is corrected. 0 by default.
    pub depth_scale_error: f64,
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
            time_offset_s: 0.0,
            depth_scale_error: 0.0,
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

fn camera_info(source: &dyn FrameSource, depth_scale_m: f64, header: &Header) -> CameraInfo {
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
        depth_scale_m,
        source: source.describe(),
    }
}

/// Sources this build can open.
const SOURCES: &str = if cfg!(feature = "realsense") {
    "\"sim\", \"replay\", \"realsense\""
} else {
    "\"sim\", \"replay\""
};

/// Opens the configured source; relative paths are taken from `config_dir`. A simulated source
/// in a `truth` that differs from the believed world renders that truth.
fn open_source(
    config: &CameraConfig,
    config_dir: &Path,
    truth: Option<&TrueWorld>,
) -> anyhow::Result<Box<dyn FrameSource>> {
    anyhow::ensure!(
        config.rate_hz > 0.0 && config.rate_hz <= 90.0,
        "[camera] rate_hz must be within (0, 90], got {}",
        config.rate_hz
    );
    anyhow::ensure!(
        truth.is_none() || config.source == "sim",
        "[sim.errors] applies to the simulated camera (source = \"sim\") only, not {:?}",
        config.source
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
                "d435-stereo" => NoiseModel::d435_stereo(),
                other => anyhow::bail!(
                    "[camera] noise {other:?} is not a noise model; valid: \"none\", \"d435\", \
                     \"d435-stereo\""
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
            let source = SimSource::new(
                scene,
                board,
                intrinsics,
                config.t_world_scene.isometry(),
                noise,
            );
            Ok(Box::new(match truth {
                Some(world) => source.with_truth(world.clone()),
                None => source,
            }))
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
    /// `[camera] time_offset_s`: the believed latency from exposure to arrival, s.
    pub time_offset_s: f64,
    /// `[camera] depth_scale_error`: the source's depth units are divided by 1 + this.
    pub depth_scale_error: f64,
    /// A simulated camera in a true world that differs from the believed one
    /// (`[sim.errors]`): where it truly is at each exposure.
    pub truth: Option<TrueCamera>,
    /// `[ros2]`: the cell on a ROS 2 graph ([`crate::ros2_view`]).
    pub ros2: ViewSection,
    /// `[robot] t_flange_tool`, for `/tf`.
    pub t_flange_tool: Isometry3<f64>,
}

impl Camera {
    /// The camera a cell file describes, its source opened.
    pub fn load(config_path: &Path, common: &edgetrace_cell::CellCommon) -> anyhow::Result<Self> {
        let config: CameraConfig = edgetrace_cell::section(config_path, "camera")?;
        let sim: SimSection = edgetrace_cell::section(config_path, "sim")?;
        let ros2: ViewSection = edgetrace_cell::section(config_path, "ros2")?;
        let t_flange_tool = common.robot.t_flange_tool.isometry();
        let config_dir = config_path.parent().unwrap_or(Path::new("."));
        anyhow::ensure!(
            config.time_offset_s.is_finite() && (0.0..=1.0).contains(&config.time_offset_s),
            "[camera] time_offset_s must be within [0, 1] s, got {}",
            config.time_offset_s
        );
        anyhow::ensure!(
            config.depth_scale_error.is_finite() && config.depth_scale_error.abs() < 0.2,
            "[camera] depth_scale_error must be within (-0.2, 0.2), got {}",
            config.depth_scale_error
        );
        let t_flange_camera_rendered =
            config.rendered_t_flange_camera(&common.robot.t_flange_camera)?;
        let Some(errors) = sim.errors else {
            return Ok(Self {
                source: open_source(&config, config_dir, None)?,
                rate_hz: config.rate_hz,
                t_world_base: common.robot.t_world_base.isometry(),
                t_flange_camera: common.robot.t_flange_camera.isometry(),
                t_flange_camera_rendered,
                time_offset_s: config.time_offset_s,
                depth_scale_error: config.depth_scale_error,
                truth: None,
                ros2,
                t_flange_tool,
            });
        };
        let robot = RobotModel::load(common.robot.source())?;
        let world = errors.draw(robot.dof())?;
        let true_arm = if errors.includes(ErrorSource::Kinematics) {
            Some(robot.perturbed(&world.joint_zero_offsets_rad, &world.link_length_errors_m)?)
        } else {
            None
        };
        let t_flange_camera_rendered = world.true_t_flange_camera(&t_flange_camera_rendered);
        tracing::info!(errors = ?world.summary(), "the simulated camera renders a true world drawn from [sim.errors]");
        Ok(Self {
            source: open_source(&config, config_dir, Some(&world))?,
            rate_hz: config.rate_hz,
            t_world_base: common.robot.t_world_base.isometry(),
            t_flange_camera: common.robot.t_flange_camera.isometry(),
            t_flange_camera_rendered,
            time_offset_s: config.time_offset_s,
            depth_scale_error: config.depth_scale_error,
            truth: Some(TrueCamera::new(world, true_arm, t_flange_camera_rendered)),
            ros2,
            t_flange_tool,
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

/// What the camera knows of the arm from its states: where the base is, the latest flange
/// pose, the flange poses by their stamps, and a simulated camera's true world.
struct ArmView {
    t_world_base: Isometry3<f64>,
    flange: Option<Isometry3<f64>>,
    /// Kept only when frames are stamped at their exposure (`time_offset_s` > 0).
    history: Option<PoseHistory>,
    truth: Option<TrueCamera>,
}

impl ArmView {
    fn receive(&mut self, state: &ArmState) {
        if let Some(pose) = state.sim_t_world_base.as_ref().and_then(isometry_from_pose) {
            self.t_world_base = pose;
        }
        match state.t_base_flange.as_ref().and_then(isometry_from_pose) {
            Some(pose) => {
                self.flange = Some(pose);
                if let (Some(history), Some(header)) = (&mut self.history, &state.header) {
                    history.push(header.stamp_ns, pose);
                }
            }
            None => tracing::warn!("arm state without a valid flange pose ignored"),
        }
        if let Some(truth) = &mut self.truth {
            truth.receive(state);
        }
    }
}

/// Where the camera loop takes the arm's states from. Only the newest matters when frames are
/// stamped at their arrival with the latest pose (the default): the latest-only subscription
/// itself, read between frames. Interpolating at past exposures, or following a simulated true
/// world, needs every state: a task of its own takes them while a frame renders.
enum StateFeed {
    Newest(edgetrace_bus::Latest<ArmState>),
    Every {
        states: tokio::sync::mpsc::UnboundedReceiver<anyhow::Result<ArmState>>,
        follow: tokio::task::AbortHandle,
    },
}

impl StateFeed {
    fn new(subscription: edgetrace_bus::Latest<ArmState>, every: bool) -> Self {
        if !every {
            return Self::Newest(subscription);
        }
        let (sender, states) = tokio::sync::mpsc::unbounded_channel();
        let follow = tokio::spawn(async move {
            loop {
                let state = subscription.recv().await.context("arm state subscription");
                let failed = state.is_err();
                if sender.send(state).is_err() || failed {
                    return;
                }
            }
        })
        .abort_handle();
        Self::Every { states, follow }
    }

    /// The next state.
    async fn next(&mut self) -> anyhow::Result<ArmState> {
        match self {
            Self::Newest(subscription) => {
                subscription.recv().await.context("arm state subscription")
            }
            Self::Every { states, .. } => states
                .recv()
                .await
                .unwrap_or_else(|| Err(anyhow::anyhow!("the arm state subscription ended"))),
        }
    }

    /// Gives `arm` the states that came in while a frame rendered (none are kept by the newest
    /// feed: its next state is the newest).
    fn drain(&mut self, arm: &mut ArmView) -> anyhow::Result<()> {
        if let Self::Every { states, .. } = self {
            while let Ok(state) = states.try_recv() {
                arm.receive(&state?);
            }
        }
        Ok(())
    }
}

impl Drop for StateFeed {
    fn drop(&mut self) {
        if let Self::Every { follow, .. } = self {
            follow.abort();
        }
    }
}

/// How many frames in a row may panic while they are captured before the service gives up.
const MAX_PANICS_IN_A_ROW: u32 = 10;

/// How much arm-state history the camera keeps beyond its time offset, ns.
const HISTORY_MARGIN_NS: u64 = 2_000_000_000;

/// Publishes the cell's frames and camera info on `bus` until `shutdown` fires, then closes the
/// session.
pub async fn serve(bus: Bus, camera: Camera, shutdown: Shutdown) -> anyhow::Result<()> {
    let Camera {
        source,
        rate_hz,
        t_world_base,
        t_flange_camera,
        t_flange_camera_rendered,
        time_offset_s,
        depth_scale_error,
        truth,
        ros2,
        t_flange_tool,
    } = camera;
    let depth_correction = 1.0 / (1.0 + depth_scale_error);
    let time_offset_ns = (time_offset_s * 1e9).round() as u64;
    let alive = bus.announce("camera").await?;
    let cell = bus.cell().clone();
    let arm_state = bus.subscribe_latest(keys::arm_state(&cell)).await?;
    let frames = bus.publisher_frames(keys::camera_frame(&cell)).await?;
    let info = bus.publisher_latest(keys::camera_info(&cell)).await?;
    let frame_header = Header::new(&cell);
    let info_header = Header::new(&cell);
    let source = Arc::new(Mutex::new(source));
    let mounts = FlangeMounts {
        t_flange_camera,
        t_flange_tool,
    };
    let mut view = CameraView::start(&ros2, &cell.to_string(), mounts)?;

    serve_ground_truth(&bus, source.clone(), t_world_base).await?;
    tracing::info!(%cell, source = %source.lock().describe(), time_offset_s, "camera running");

    let mut arm = ArmView {
        t_world_base,
        flange: None,
        history: (time_offset_ns > 0).then(|| PoseHistory::new(time_offset_ns + HISTORY_MARGIN_NS)),
        truth,
    };
    let mut states = StateFeed::new(arm_state, arm.history.is_some() || arm.truth.is_some());
    let mut uncovered: u64 = 0;
    let mut panics_in_a_row: u32 = 0;

    let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / rate_hz));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut info_tick = tokio::time::interval(Duration::from_secs(1));
    let result = loop {
        tokio::select! {
            _ = shutdown.requested() => break Ok(()),
            state = states.next() => {
                match state {
                    Ok(state) => {
                        arm.receive(&state);
                        if let (Some(view), Some(t_base_flange)) = (&mut view, arm.flange) {
                            let stamp_ns = state
                                .header
                                .map_or_else(edgetrace_bus::clock::now_ns, |h| h.stamp_ns);
                            view.offer_arm(ArmPose {
                                stamp_ns,
                                t_world_base: arm.t_world_base,
                                t_base_flange,
                            });
                        }
                    }
                    Err(e) => break Err(e),
                }
            }
            _ = info_tick.tick() => {
                let message = {
                    let source = source.lock();
                    let depth_scale_m = source.depth_scale_m() * depth_correction;
                    camera_info(source.as_ref(), depth_scale_m, &info_header)
                };
                if let Err(e) = info.put(&message).await {
                    tracing::warn!("publishing the camera info: {e}");
                }
                if let Some(view) = &view {
                    view.offer_info(&message);
                }
            }
            _ = tick.tick() => {
                // The states that came in meanwhile first, so the latest pose is the latest.
                if let Err(e) = states.drain(&mut arm) {
                    break Err(e);
                }
                // No frame until the arm says where the camera is: a frame with a wrong pose
                // would map every pixel to the wrong place.
                let Some(latest_flange) = arm.flange else { continue };
                let arrival = edgetrace_bus::clock::now_ns();
                // Stamped with its exposure and the arm's pose then.
                let (stamp, t_base_flange) = match &arm.history {
                    None => (arrival, latest_flange),
                    Some(history) => {
                        let exposure = arrival.saturating_sub(time_offset_ns);
                        let (pose, coverage) =
                            history.at(exposure).unwrap_or((latest_flange, Coverage::AfterNewest));
                        if coverage != Coverage::Within {
                            uncovered += 1;
                            if uncovered == 1 {
                                tracing::warn!(
                                    ?coverage,
                                    "the arm's states do not cover a frame's exposure \
                                     ({time_offset_s} s before its arrival): stamped with the \
                                     nearest state's pose (counted; reported at shutdown)"
                                );
                            }
                        }
                        (exposure, pose)
                    }
                };
                let t_base_camera = t_base_flange * t_flange_camera;
                // Rendered from where the camera really is, stamped with where the cell believes.
                let t_world_camera_rendered = match &mut arm.truth {
                    None => arm.t_world_base * latest_flange * t_flange_camera_rendered,
                    Some(truth) => match truth.exposure_pose(arrival, &arm.t_world_base) {
                        Some((pose, _)) => pose,
                        None => continue,
                    },
                };
                let source = source.clone();
                let rendering = tokio::task::spawn_blocking(move || {
                    let mut source = source.lock();
                    let capture = source.capture_at(&t_world_camera_rendered, &t_base_camera);
                    let k = source.intrinsics();
                    capture.map(|c| (c, k.width, k.height, source.depth_scale_m()))
                });
                // A frame takes a while to render or arrive; a shutdown meanwhile drops the
                // token at once, rather than a frame later, so the cell stops its arm sooner.
                let capture = tokio::select! {
                    _ = shutdown.requested() => break Ok(()),
                    capture = rendering => capture,
                };
                // A frame whose rendering or read panicked is skipped (the source's lock does
                // not poison); the service ends only when frames keep panicking.
                let capture = match capture {
                    Ok(capture) => {
                        panics_in_a_row = 0;
                        capture
                    }
                    Err(e) if e.is_panic() && panics_in_a_row + 1 < MAX_PANICS_IN_A_ROW => {
                        panics_in_a_row += 1;
                        tracing::error!("capturing a frame failed ({e}): frame skipped");
                        continue;
                    }
                    Err(e) => {
                        break Err(anyhow::anyhow!(
                            "capturing a frame failed {MAX_PANICS_IN_A_ROW} times in a row, the last: {e}"
                        ));
                    }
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
                    depth_scale_m: depth_scale_m * depth_correction,
                    t_base_camera: Some(pose_from_isometry(&taken_at.unwrap_or(t_base_camera))),
                };
                if let Err(e) = frames.put(&frame).await {
                    tracing::warn!("publishing a frame: {e}");
                }
                if let Some(view) = &mut view {
                    view.offer_frame(&frame);
                }
            }
        }
    };
    if uncovered > 0 {
        tracing::warn!(
            "{uncovered} frames were stamped with the nearest arm state's pose: the states did not cover their exposure"
        );
    }
    drop(states);
    drop(alive);
    bus.close().await;
    result
}

/// Answers ground-truth queries (simulated sources only).
async fn serve_ground_truth(
    bus: &Bus,
    source: Arc<Mutex<Box<dyn FrameSource>>>,
    t_world_base: Isometry3<f64>,
) -> anyhow::Result<()> {
    let reply = {
        let source = source.lock();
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
        let err = open_source(config, Path::new("."), None)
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
        let source = open_source(&config, Path::new(env!("CARGO_MANIFEST_DIR")), None).unwrap();
        assert!(source.describe().starts_with("replay:"));
        let info = camera_info(
            source.as_ref(),
            source.depth_scale_m(),
            &Header::new("test"),
        );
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
                let source =
                    open_source(&config, Path::new(env!("CARGO_MANIFEST_DIR")), None).unwrap();
                assert!(source.describe().starts_with("realsense-bag:"));
                let info = camera_info(
                    source.as_ref(),
                    source.depth_scale_m(),
                    &Header::new("test"),
                );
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
        let mut source = open_source(&with(board.clone(), "d435"), Path::new("."), None).unwrap();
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

    /// Loads the camera of a cell file with these `[camera]` lines and further sections.
    fn load(camera: &str, sections: &str) -> anyhow::Result<Camera> {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cell.toml");
        let text = format!(
            "cell = \"c\"\n[robot]\nt_flange_camera = {{ xyz = [0.05, 0.0, 0.0] }}\n\
             t_flange_tool = {{ xyz = [0.0, 0.0, 0.1] }}\n[camera]\nwidth = 424\nheight = 240\n\
             {camera}\n{sections}"
        );
        std::fs::write(&path, text).unwrap();
        let common = edgetrace_cell::load_common(&path)?;
        Camera::load(&path, &common)
    }

    #[test]
    fn sim_errors_make_the_simulated_camera_render_a_true_world_it_does_not_report() {
        // A board 0.3 m ahead of a camera at the world origin.
        let board = "[camera.sim]\nboard = { cols = 9, rows = 6, square_m = 0.02, \
                     t_world_board = { xyz = [-0.08, -0.05, 0.3] } }\n";
        let plain = load("", board).unwrap();
        assert!(plain.truth.is_none());
        assert_eq!(plain.time_offset_s, 0.0);
        assert_eq!(plain.t_flange_camera_rendered, plain.t_flange_camera);

        let mut real = load(
            "time_offset_s = 0.06",
            &format!("{board}[sim.errors]\nseed = 3\n"),
        )
        .unwrap();
        assert!(real.truth.is_some());
        assert_eq!(real.time_offset_s, 0.06);
        let shift = (real.t_flange_camera_rendered.translation.vector
            - real.t_flange_camera.translation.vector)
            .norm();
        assert!(shift > 0.0 && shift <= 0.002, "{shift}");
        // The cell is told the believed intrinsics and depth scale ...
        let believed = Intrinsics::d435_at(424, 240);
        assert_eq!(real.source.intrinsics(), &believed);
        assert_eq!(real.source.depth_scale_m(), 0.001);
        // ... while the frames are rendered through the true ones and measured with the true
        // depth scale.
        let mut plain = plain;
        let pose = Isometry3::identity();
        let (a, b) = (
            plain.source.capture(&pose).unwrap().depth(),
            real.source.capture(&pose).unwrap().depth(),
        );
        let middle = 120 * 424 + 212;
        assert!((299..=301).contains(&a[middle]), "{}", a[middle]);
        let scale = real
            .truth
            .as_ref()
            .map(|t| t.world().depth_factor(212.0, 120.0, 424, 240));
        let expected = 300.0 * scale.unwrap();
        assert!(
            (f64::from(b[middle]) - expected).abs() <= 1.5,
            "{} vs {expected}",
            b[middle]
        );
        // The image moved too: the true principal point and focal lengths differ.
        assert_ne!(
            plain.source.capture(&pose).unwrap().color_rgb,
            real.source.capture(&pose).unwrap().color_rgb
        );
    }

    #[test]
    fn sim_errors_or_a_bad_time_offset_are_refused_with_the_reason() {
        let replay = "source = \"replay\"\nreplay_dir = \"/nonexistent\"";
        let e = load(replay, "[sim.errors]\nseed = 3\n")
            .err()
            .expect("accepted")
            .to_string();
        assert!(
            e.contains("[sim.errors]") && e.contains("\"replay\""),
            "{e}"
        );
        let e = load("time_offset_s = -0.1", "")
            .err()
            .expect("accepted")
            .to_string();
        assert!(e.contains("time_offset_s"), "{e}");
        let e = format!(
            "{:#}",
            load("", "[sim.errors]\nseed = 3\nsources = [\"wind\"]\n")
                .err()
                .expect("accepted")
        );
        assert!(e.contains("[sim]") && e.contains("wind"), "{e}");
    }

    /// A source whose first `panics` captures panic, as a bug in a renderer or a device's
    /// wrapper would; then a flat grey frame.
    struct PanickingSource {
        intrinsics: Intrinsics,
        panics: usize,
    }

    impl FrameSource for PanickingSource {
        fn intrinsics(&self) -> &Intrinsics {
            &self.intrinsics
        }

        fn depth_scale_m(&self) -> f64 {
            0.001
        }

        fn describe(&self) -> String {
            "panicking".into()
        }

        fn ground_truth(&self) -> Option<(&str, &[nalgebra::Point3<f64>])> {
            None
        }

        fn capture(&mut self, _: &Isometry3<f64>) -> anyhow::Result<crate::source::Capture> {
            if self.panics > 0 {
                self.panics -= 1;
                panic!("a bug in the source");
            }
            let pixels = (self.intrinsics.width * self.intrinsics.height) as usize;
            Ok(crate::source::Capture::new(
                vec![128; pixels * 3],
                &vec![500; pixels],
            ))
        }
    }

    #[tokio::test(flavor = "multi_thread")]
    async fn a_capture_that_panics_skips_its_frame_and_the_next_is_published_with_corrected_depth()
    {
        let cell: edgetrace_bus::CellId = "cell-1".parse().unwrap();
        let camera_bus = Bus::open(&edgetrace_bus::BusConfig::default(), &cell)
            .await
            .unwrap();
        let arm_config = edgetrace_bus::BusConfig {
            connect: camera_bus.listening().await,
            ..Default::default()
        };
        let arm_bus = Bus::open(&arm_config, &cell).await.unwrap();
        let frames = arm_bus
            .subscribe_latest::<RgbdFrame>(keys::camera_frame(&cell))
            .await
            .unwrap();
        let states = arm_bus
            .publisher_latest(keys::arm_state(&cell))
            .await
            .unwrap();
        let camera = Camera {
            source: Box::new(PanickingSource {
                intrinsics: Intrinsics::d435_at(64, 48),
                panics: 3,
            }),
            rate_hz: 30.0,
            t_world_base: Isometry3::identity(),
            t_flange_camera: Isometry3::identity(),
            t_flange_camera_rendered: Isometry3::identity(),
            time_offset_s: 0.0,
            depth_scale_error: 0.25,
            truth: None,
            ros2: ViewSection::default(),
            t_flange_tool: Isometry3::identity(),
        };
        let shutdown = Shutdown::new();
        let serving = tokio::spawn(serve(camera_bus, camera, shutdown.clone()));
        // The camera captures once it knows where the arm is: tell it until a frame comes.
        let state = ArmState {
            t_base_flange: Some(pose_from_isometry(&Isometry3::identity())),
            ..Default::default()
        };
        let deadline = tokio::time::Instant::now() + Duration::from_secs(20);
        let frame = loop {
            assert!(
                tokio::time::Instant::now() < deadline && !serving.is_finished(),
                "no frame after the panicking captures; the camera ended: {}",
                serving.is_finished()
            );
            states.put(&state).await.unwrap();
            if let Ok(frame) = tokio::time::timeout(Duration::from_millis(200), frames.recv()).await
            {
                break frame.unwrap();
            }
        };
        assert_eq!((frame.width, frame.height), (64, 48));
        // The source's 1 mm units, read 25 % long ([camera] depth_scale_error = 0.25).
        assert!(
            (frame.depth_scale_m - 0.0008).abs() < 1e-12,
            "{}",
            frame.depth_scale_m
        );
        shutdown.request();
        serving.await.unwrap().unwrap();
        arm_bus.close().await;
    }
}
