//! The camera service's bus loop. It follows the arm (`arm/state`) to know where the
//! eye-in-hand camera is, captures at the configured rate, and publishes `camera/frame`
//! stamped with T_base_camera at capture, `camera/info` every second, and serves the scene's
//! ground truth on `camera/ground_truth` when the source knows it.

use crate::source::{FrameSource, SimSource};
use anyhow::Context;
use edgetrace_bus::{Bus, Header, keys};
use edgetrace_optics::{DistortionModel, Intrinsics};
use edgetrace_proto::v1::{self, ArmState, CameraInfo, GroundTruth, RgbdFrame};
use edgetrace_proto::{isometry_from_pose, pose_from_isometry, vec3_from_point};
use nalgebra::Isometry3;
use serde::Deserialize;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// The `[camera]` section of the cell file.
#[derive(Debug, Clone, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraConfig {
    /// "sim" (a RealSense backend needs the SDK and a device).
    pub source: String,
    /// Scene for the simulated source.
    pub scene: String,
    /// Where the simulated scene stands in the world (T_world_scene).
    pub t_world_scene: edgetrace_cell::Transform,
    /// Frames per second to publish.
    pub rate_hz: f64,
    pub width: u32,
    pub height: u32,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            source: "sim".into(),
            scene: "aerostructure-600".into(),
            t_world_scene: edgetrace_cell::Transform::default(),
            rate_hz: 30.0,
            width: 848,
            height: 480,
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

fn open_source(config: &CameraConfig) -> anyhow::Result<Box<dyn FrameSource>> {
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
            Ok(Box::new(SimSource::new(
                scene,
                intrinsics,
                config.t_world_scene.isometry(),
            )))
        }
        other => anyhow::bail!(
            "[camera] source {other:?} is not available in this build; valid: \"sim\""
        ),
    }
}

pub async fn run(config_path: &Path) -> anyhow::Result<()> {
    let common = edgetrace_cell::load_common(config_path)?;
    let config: CameraConfig = edgetrace_cell::section(config_path, "camera")?;
    let source = open_source(&config)?;
    let t_world_base = common.robot.t_world_base.isometry();
    let t_flange_camera = common.robot.t_flange_camera.isometry();

    let bus = Bus::open(&common.bus, &common.cell).await?;
    let _alive = bus.announce("camera").await?;
    let arm_state = bus
        .subscribe_latest::<ArmState>(keys::arm_state(&common.cell))
        .await?;
    let frames = bus
        .publisher::<RgbdFrame>(keys::camera_frame(&common.cell))
        .await?;
    let info = bus
        .publisher::<CameraInfo>(keys::camera_info(&common.cell))
        .await?;
    let frame_header = Header::new(&common.cell);
    let info_header = Header::new(&common.cell);
    let source = Arc::new(Mutex::new(source));

    serve_ground_truth(&bus, source.clone(), t_world_base).await?;
    tracing::info!(cell = %common.cell, source = %source.lock().unwrap().describe(), "camera running");

    let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / config.rate_hz));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut info_tick = tokio::time::interval(Duration::from_secs(1));
    let mut flange: Option<Isometry3<f64>> = None;
    loop {
        tokio::select! {
            state = arm_state.recv() => {
                let state = state.context("arm state subscription")?;
                match state.t_base_flange.as_ref().and_then(isometry_from_pose) {
                    Some(pose) => flange = Some(pose),
                    None => tracing::warn!("arm state without a valid flange pose ignored"),
                }
            }
            _ = info_tick.tick() => {
                let message = camera_info(source.lock().unwrap().as_ref(), &info_header);
                info.put(&message).await?;
            }
            _ = tick.tick() => {
                // No frame until the arm says where the camera is: a frame with a wrong pose
                // would map every pixel to the wrong place.
                let Some(t_base_flange) = flange else { continue };
                let t_base_camera = t_base_flange * t_flange_camera;
                let stamp = edgetrace_bus::clock::now_ns();
                let source = source.clone();
                let capture = tokio::task::spawn_blocking(move || {
                    let mut source = source.lock().unwrap();
                    let capture = source.capture(&(t_world_base * t_base_camera));
                    let k = source.intrinsics();
                    (capture, k.width, k.height, source.depth_scale_m())
                })
                .await?;
                let (capture, width, height, depth_scale_m) = capture;
                let frame = RgbdFrame {
                    header: Some(frame_header.next(stamp)),
                    width,
                    height,
                    color_rgb8: capture.color_rgb,
                    depth_u16le: capture.depth.iter().flat_map(|d| d.to_le_bytes()).collect(),
                    depth_scale_m,
                    t_base_camera: Some(pose_from_isometry(&t_base_camera)),
                };
                frames.put(&frame).await?;
            }
        }
    }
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
            match queryable.recv::<v1::Header>().await {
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
