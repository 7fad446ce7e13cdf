//! The detector's bus loop: takes the newest frame, finds the edge in it with the method the
//! cell's trace asked for on `detector/method` (acute until asked), and publishes the
//! EdgeObservation with camera-frame and base-frame points and base-frame surface normals. A frame that cannot be used (wrong
//! sizes, no intrinsics yet, a malformed pose) is reported on the same key with `error` set,
//! so the cell's trace loop learns why nothing was seen.

use crate::depth::DepthMap;
use crate::normals::{NormalCache, surface_normals};
use crate::{DetectorConfig, ImageView, ObtuseConfig, detect_acute, detect_obtuse};
use anyhow::Context;
use edgetrace_bus::{Bus, Shutdown, clock, keys};
use edgetrace_optics::{DistortionModel, Intrinsics};
use edgetrace_proto::v1::{self, Ack, CameraInfo, EdgeObservation, Pixel, RgbdFrame};
use edgetrace_proto::{isometry_from_pose, vec3_from_point};
use nalgebra::Point3;
use serde::Deserialize;
use std::path::Path;
use std::time::Instant;

/// The `[detector]` section: the acute method's parameters, and the obtuse method's under
/// `[detector.obtuse]`.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(default)]
pub struct DetectorSection {
    #[serde(flatten)]
    pub acute: DetectorConfig,
    pub obtuse: ObtuseConfig,
}

/// Which edge the detector looks for: the trace mode of the wire.
pub use edgetrace_proto::v1::TraceMode as Method;

/// Intrinsics from the wire, checked.
pub fn intrinsics_from_info(info: &CameraInfo) -> Result<Intrinsics, String> {
    let model = match v1::DistortionModel::try_from(info.model) {
        Ok(v1::DistortionModel::None) => DistortionModel::None,
        Ok(v1::DistortionModel::BrownConrady) => DistortionModel::BrownConrady,
        Ok(v1::DistortionModel::InverseBrownConrady) => DistortionModel::InverseBrownConrady,
        _ => {
            return Err(format!(
                "camera info has an unknown distortion model {}",
                info.model
            ));
        }
    };
    let coeffs: [f64; 5] = info.coeffs.as_slice().try_into().map_err(|_| {
        format!(
            "camera info has {} distortion coefficients, not 5",
            info.coeffs.len()
        )
    })?;
    let intrinsics = Intrinsics {
        width: info.width,
        height: info.height,
        fx: info.fx,
        fy: info.fy,
        ppx: info.ppx,
        ppy: info.ppy,
        model,
        coeffs,
    };
    intrinsics
        .validate()
        .map_err(|e| format!("camera info: {e}"))?;
    Ok(intrinsics)
}

/// Runs the detector's `method` on one frame and maps the edge into the base frame; `normals`
/// keeps the surface planes of the frames before (one cache for one camera's frames in order).
pub fn observe(
    frame: &RgbdFrame,
    intrinsics: &Intrinsics,
    config: &DetectorSection,
    method: Method,
    normals: &mut NormalCache,
) -> EdgeObservation {
    let started = Instant::now();
    let mut observation = EdgeObservation {
        header: frame.header.clone(),
        method: method as i32,
        t_base_camera: frame.t_base_camera,
        ..Default::default()
    };
    let result = (|| -> Result<(), String> {
        let t_base_camera = frame
            .t_base_camera
            .as_ref()
            .and_then(isometry_from_pose)
            .ok_or("frame has no valid camera pose")?;
        if !frame.depth_u16le.len().is_multiple_of(2) {
            return Err(format!(
                "depth has an odd byte count {}",
                frame.depth_u16le.len()
            ));
        }
        let depth = edgetrace_proto::depth_view(&frame.depth_u16le);
        let image = ImageView {
            width: frame.width,
            height: frame.height,
            color_rgb: &frame.color_rgb8,
            depth: &depth,
            depth_scale_m: frame.depth_scale_m,
        };
        let (pixels, points, starts_at_border, ends_at_border, dropped): (Vec<Pixel>, _, _, _, _) =
            match method {
                Method::Acute => {
                    let edge = detect_acute(&image, intrinsics, &config.acute)
                        .map_err(|e| e.to_string())?;
                    let pixels = edge.pixels.iter().map(|&[u, v]| Pixel { u, v }).collect();
                    (
                        pixels,
                        edge.points_camera,
                        edge.starts_at_border,
                        edge.ends_at_border,
                        edge.dropped_pixels,
                    )
                }
                Method::Obtuse => {
                    let edge = detect_obtuse(&image, intrinsics, &config.obtuse)
                        .map_err(|e| e.to_string())?;
                    let pixels = edge
                        .pixels
                        .iter()
                        .map(|&[u, v]| Pixel {
                            u: u.round() as u32,
                            v: v.round() as u32,
                        })
                        .collect();
                    (
                        pixels,
                        edge.points_camera,
                        edge.starts_at_border,
                        edge.ends_at_border,
                        0,
                    )
                }
                Method::Unspecified => return Err("no trace mode given".into()),
            };
        let edge_pixels: Vec<[u32; 2]> = pixels.iter().map(|p| [p.u, p.v]).collect();
        let depth_map = DepthMap {
            width: image.width as usize,
            height: image.height as usize,
            data: image.depth,
        };
        let normals = surface_normals(
            &edge_pixels,
            &points,
            &depth_map,
            image.depth_scale_m,
            |pixel, depth_m| intrinsics.deproject(pixel, depth_m),
            &t_base_camera,
            normals,
        );
        observation.normals_base = normals
            .unwrap_or_default()
            .iter()
            .map(|n| vec3_from_point(&Point3::from(t_base_camera.rotation * n)))
            .collect();
        observation.pixels = pixels;
        observation.points_camera = points.iter().map(vec3_from_point).collect();
        observation.points_base = points
            .iter()
            .map(|p| vec3_from_point(&(t_base_camera * p)))
            .collect();
        observation.starts_at_border = starts_at_border;
        observation.ends_at_border = ends_at_border;
        observation.dropped_pixels = dropped as u32;
        Ok(())
    })();
    if let Err(e) = result {
        observation.error = e;
    }
    observation.detect_seconds = started.elapsed().as_secs_f64();
    observation
}

/// Runs the service until SIGTERM or Ctrl-C; once it is up, `ready` learns where it listens.
pub async fn run(config_path: &Path, ready: &edgetrace_bus::ReadyFile) -> anyhow::Result<()> {
    let common = edgetrace_cell::load_common(config_path)?;
    let config: DetectorSection = edgetrace_cell::section(config_path, "detector")?;
    config.acute.validate()?;
    config.obtuse.validate()?;
    let shutdown = Shutdown::on_signals()?;
    let bus = Bus::open(&common.bus, &common.cell).await?;
    ready.report(&bus, None).await?;
    serve(bus, config, shutdown).await
}

/// Frames of the camera's sequence the detector has not taken: the gaps in the sequence of those
/// it took. A camera that starts again (its sequence goes back) starts a new count of gaps.
#[derive(Debug, Default)]
struct SkippedFrames {
    last: Option<u64>,
    skipped: u64,
}

impl SkippedFrames {
    /// Notes a frame taken (its header); the frames skipped so far.
    fn taken(&mut self, header: Option<&v1::Header>) -> u64 {
        if let Some(sequence) = header.map(|h| h.sequence) {
            if let Some(last) = self.last
                && sequence > last
            {
                self.skipped += sequence - last - 1;
            }
            self.last = Some(sequence);
        }
        self.skipped
    }
}

/// Frames held for the detector while it works, the newest: two, so that two frames that
/// arrive together (the host kept the camera's sender or this reader waiting a frame period)
/// are both detected, while a detector slower than the camera works on the newest but one.
const FRAMES_HELD: usize = 2;

/// Detects edges in the cell's frames on `bus` until `shutdown` fires, then closes the session.
pub async fn serve(bus: Bus, config: DetectorSection, shutdown: Shutdown) -> anyhow::Result<()> {
    let _alive = bus.announce("detector").await?;
    let cell = bus.cell().clone();
    let info = bus.subscribe_latest(keys::camera_info(&cell)).await?;
    let frames = bus
        .subscribe_newest(keys::camera_frame(&cell), FRAMES_HELD)
        .await?;
    let edges = bus.publisher_latest(keys::detector_edge(&cell)).await?;
    let method_queries = bus.queryable(keys::detector_method(&cell)).await?;
    let mut method = Method::Acute;
    tracing::info!(%cell, "detector running");

    let mut intrinsics: Option<Intrinsics> = None;
    let mut normals = NormalCache::default();
    let mut skipped = SkippedFrames::default();
    loop {
        tokio::select! {
            _ = shutdown.requested() => break,
            query = method_queries.recv() => {
                let query = query.context("detector/method queryable")?;
                let reply = match Method::of_wire(query.request.method) {
                    Ok(m) => {
                        method = m;
                        tracing::info!("detecting {} edges", m.name());
                        Ack { accepted: true, reason: String::new() }
                    }
                    Err(e) => Ack { accepted: false, reason: e.to_string() },
                };
                if let Err(e) = query.reply(&reply).await {
                    tracing::warn!("answering detector/method: {e}");
                }
            }
            message = info.recv() => {
                let message = message.context("camera info subscription")?;
                match intrinsics_from_info(&message) {
                    Ok(k) => intrinsics = Some(k),
                    Err(e) => tracing::warn!("{e}"),
                }
            }
            frame = frames.recv() => {
                let frame = frame.context("frame subscription")?;
                let frames_skipped = skipped.taken(frame.header.as_ref());
                let Some(k) = intrinsics.clone() else {
                    tracing::debug!("frame before camera info: skipped");
                    continue;
                };
                let config = config.clone();
                let mut cache = std::mem::take(&mut normals);
                let (mut observation, cache) = tokio::task::spawn_blocking(move || {
                    let observation = observe(&frame, &k, &config, method, &mut cache);
                    (observation, cache)
                })
                .await?;
                normals = cache;
                observation.published_ns = clock::now_ns();
                observation.frames_skipped = frames_skipped;
                if !observation.error.is_empty() {
                    tracing::debug!("no edge: {}", observation.error);
                }
                if let Err(e) = edges.put(&observation).await {
                    tracing::warn!("publishing the edge observation: {e}");
                }
            }
        }
    }
    drop(_alive);
    bus.close().await;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_in_the_sequence_of_frames_taken_are_counted_and_a_restart_is_not_one() {
        let header = |sequence| v1::Header {
            sequence,
            ..Default::default()
        };
        let mut skipped = SkippedFrames::default();
        let counts: Vec<u64> = [5, 6, 8, 9, 12, 2, 3]
            .into_iter()
            .map(|s| skipped.taken(Some(&header(s))))
            .collect();
        assert_eq!(counts, [0, 0, 1, 1, 3, 3, 3]);
        assert_eq!(skipped.taken(None), 3);
    }
}
