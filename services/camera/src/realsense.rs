//! A live Intel RealSense (D435) through librealsense2 and realsense-rust (cargo feature
//! `realsense`). Colour (RGB8) and depth (Z16) stream at the configured size and rate; the SDK's
//! `align` block maps depth onto the colour image, so the published intrinsics are the colour
//! stream's as the device reports them, and the depth scale is the depth sensor's depth units.

use crate::source::{Capture, FrameSource};
use anyhow::{Context as _, bail, ensure};
use edgetrace_optics::{DistortionModel, Intrinsics};
use nalgebra::{Isometry3, Point3};
use realsense_rust::base::Rs2Intrinsics;
use realsense_rust::config::Config;
use realsense_rust::context::Context;
use realsense_rust::frame::{ColorFrame, DepthFrame, PixelKind};
use realsense_rust::kind::{
    Rs2CameraInfo, Rs2DistortionModel, Rs2Format, Rs2Option, Rs2StreamKind,
};
use realsense_rust::pipeline::{ActivePipeline, InactivePipeline};
use realsense_rust::processing_blocks::align::Align;
use std::collections::HashSet;
use std::ffi::CString;
use std::time::Duration;

/// Longest wait for a frameset from the device.
const FRAME_TIMEOUT: Duration = Duration::from_millis(1000);
/// Longest wait for the align block's output once a frameset is queued.
const ALIGN_TIMEOUT: Duration = Duration::from_millis(500);

/// The align block, movable to the capture thread.
struct AlignBlock(Align);

// SAFETY: `Align` owns an rs2 processing block and frame queue, which librealsense2 creates as
// thread-safe heap objects not bound to the creating thread; realsense-rust only leaves out the
// marker. The source is used from one thread at a time (the service holds it behind a mutex).
unsafe impl Send for AlignBlock {}

/// A connected RealSense streaming colour with depth aligned to it.
pub struct RealSenseSource {
    // Fields drop in order: the align block and the pipeline before the context.
    align: AlignBlock,
    pipeline: ActivePipeline,
    _context: Context,
    intrinsics: Intrinsics,
    depth_scale_m: f64,
    serial: String,
}

/// Maps the SDK's distortion model; one the optics crate does not know is accepted only with
/// all-zero coefficients (then it is the ideal pinhole).
fn model_from_rs2(model: Rs2DistortionModel, coeffs: &[f64; 5]) -> anyhow::Result<DistortionModel> {
    Ok(match model {
        Rs2DistortionModel::None => DistortionModel::None,
        Rs2DistortionModel::BrownConrady => DistortionModel::BrownConrady,
        Rs2DistortionModel::BrownConradyInverse => DistortionModel::InverseBrownConrady,
        _ if coeffs.iter().all(|c| *c == 0.0) => DistortionModel::None,
        other => bail!("colour distortion model {other:?} is not supported (coeffs {coeffs:?})"),
    })
}

/// Maps the SDK's colour intrinsics.
fn intrinsics_from_rs2(k: &Rs2Intrinsics) -> anyhow::Result<Intrinsics> {
    let distortion = k.distortion();
    let coeffs = distortion.coeffs.map(f64::from);
    let model = model_from_rs2(distortion.model, &coeffs)?;
    let intrinsics = Intrinsics {
        width: u32::try_from(k.width())?,
        height: u32::try_from(k.height())?,
        fx: f64::from(k.fx()),
        fy: f64::from(k.fy()),
        ppx: f64::from(k.ppx()),
        ppy: f64::from(k.ppy()),
        model,
        coeffs,
    };
    intrinsics
        .validate()
        .context("colour intrinsics from the device")?;
    Ok(intrinsics)
}

impl RealSenseSource {
    /// Opens the device with `serial` (the first one found when `None`) and starts colour and
    /// depth at `width`x`height` and `rate_hz` rounded to whole frames per second (a D435
    /// offers 6, 15, 30, 60 and 90 depending on the size).
    pub fn open(
        serial: Option<&str>,
        width: u32,
        height: u32,
        rate_hz: f64,
    ) -> anyhow::Result<Self> {
        let context = Context::new()?;
        let devices = context.query_devices(HashSet::new());
        ensure!(!devices.is_empty(), "no RealSense device connected");
        let mut config = Config::new();
        if let Some(serial) = serial {
            let connected: Vec<String> = devices
                .iter()
                .filter_map(|d| d.info(Rs2CameraInfo::SerialNumber))
                .map(|s| s.to_string_lossy().into_owned())
                .collect();
            ensure!(
                connected.iter().any(|s| s == serial),
                "no RealSense with serial {serial:?}; connected: {connected:?}"
            );
            config.enable_device_from_serial(&CString::new(serial)?)?;
        }
        let (w, h) = (width as usize, height as usize);
        let fps = rate_hz.round() as usize;
        config.enable_stream(Rs2StreamKind::Depth, None, w, h, Rs2Format::Z16, fps)?;
        config.enable_stream(Rs2StreamKind::Color, None, w, h, Rs2Format::Rgb8, fps)?;
        let pipeline = InactivePipeline::try_from(&context)?
            .start(Some(config))
            .with_context(|| format!("starting depth Z16 + colour RGB8 {w}x{h} at {fps} fps"))?;

        let profile = pipeline.profile();
        let color = profile
            .streams()
            .iter()
            .find(|s| s.kind() == Rs2StreamKind::Color)
            .context("the started pipeline has no colour stream")?;
        let intrinsics = intrinsics_from_rs2(&color.intrinsics()?)?;
        let device = profile.device();
        let depth_units = device
            .sensors()
            .iter()
            .find_map(|s| s.get_option(Rs2Option::DepthUnits))
            .context("no sensor of the device reports depth units")?;
        let serial = device
            .info(Rs2CameraInfo::SerialNumber)
            .map_or_else(|| "unknown".into(), |s| s.to_string_lossy().into_owned());

        Ok(Self {
            align: AlignBlock(Align::new(Rs2StreamKind::Color, 1)?),
            pipeline,
            _context: context,
            intrinsics,
            depth_scale_m: f64::from(depth_units),
            serial,
        })
    }
}

impl FrameSource for RealSenseSource {
    fn intrinsics(&self) -> &Intrinsics {
        &self.intrinsics
    }
    fn depth_scale_m(&self) -> f64 {
        self.depth_scale_m
    }
    fn describe(&self) -> String {
        format!("realsense:{}", self.serial)
    }
    fn ground_truth(&self) -> Option<(&str, &[Point3<f64>])> {
        None
    }
    fn capture(&mut self, _t_world_camera: &Isometry3<f64>) -> anyhow::Result<Capture> {
        let frames = self.pipeline.wait(Some(FRAME_TIMEOUT))?;
        self.align.0.queue(frames)?;
        let aligned = self.align.0.wait(ALIGN_TIMEOUT)?;
        let color = aligned
            .frames_of_type::<ColorFrame>()
            .into_iter()
            .next()
            .context("aligned frameset without a colour frame")?;
        let depth = aligned
            .frames_of_type::<DepthFrame>()
            .into_iter()
            .next()
            .context("aligned frameset without a depth frame")?;
        let (w, h) = (
            self.intrinsics.width as usize,
            self.intrinsics.height as usize,
        );
        ensure!(
            (color.width(), color.height()) == (w, h) && (depth.width(), depth.height()) == (w, h),
            "frame sizes colour {}x{}, aligned depth {}x{} differ from the colour intrinsics {w}x{h}",
            color.width(),
            color.height(),
            depth.width(),
            depth.height()
        );
        let mut color_rgb = Vec::with_capacity(w * h * 3);
        for pixel in color.iter() {
            let PixelKind::Rgb8 { r, g, b } = pixel else {
                bail!("colour frame is not RGB8: {pixel:?}");
            };
            color_rgb.extend([*r, *g, *b]);
        }
        let mut depth_units = Vec::with_capacity(w * h);
        for pixel in depth.iter() {
            let PixelKind::Z16 { depth } = pixel else {
                bail!("depth frame is not Z16: {pixel:?}");
            };
            depth_units.push(*depth);
        }
        Ok(Capture {
            color_rgb,
            depth: depth_units,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distortion_models_map_or_are_refused() {
        let zero = [0.0; 5];
        let k = [0.1, -0.05, 0.001, 0.0, 0.0];
        let map = |m, c: &[f64; 5]| model_from_rs2(m, c).ok();
        assert_eq!(
            map(Rs2DistortionModel::None, &k),
            Some(DistortionModel::None)
        );
        assert_eq!(
            map(Rs2DistortionModel::BrownConrady, &k),
            Some(DistortionModel::BrownConrady)
        );
        assert_eq!(
            map(Rs2DistortionModel::BrownConradyInverse, &k),
            Some(DistortionModel::InverseBrownConrady)
        );
        assert_eq!(
            map(Rs2DistortionModel::KannalaBrandt, &zero),
            Some(DistortionModel::None)
        );
        assert_eq!(map(Rs2DistortionModel::BrownConradyModified, &k), None);
        assert_eq!(map(Rs2DistortionModel::FThetaFisheye, &k), None);
    }

    /// Talks to librealsense2: without a camera attached, opening says so.
    #[test]
    fn opening_without_a_device_says_so() {
        match RealSenseSource::open(None, 848, 480, 30.0) {
            Ok(source) => assert!(source.describe().starts_with("realsense:")),
            Err(e) => assert_eq!(e.to_string(), "no RealSense device connected"),
        }
    }
}
