//! A RealSense (D435) through librealsense2 and realsense-rust (cargo feature `realsense`, on by
//! default): a live device, or a recording (`.bag`) played by librealsense's playback device
//! (`enable_device_from_file`), in a loop and not in real time. Colour (RGB8) and depth (Z16)
//! stream together; librealsense's `align` processing block maps depth onto the colour image,
//! so the published intrinsics are the colour stream's as the device (or recording) reports
//! them and the depth scale is its depth sensor's depth units. The depth intrinsics and the
//! depth-to-colour extrinsics are the device's own, read from the started streams (the align
//! block uses the same) and logged.

use crate::align::Extrinsics;
use crate::replay::Recording;
use crate::rs2::{Context, DeviceRequest, Pipeline, StartError, StreamRequest};
use crate::source::{Capture, FrameSource};
use anyhow::{Context as _, bail, ensure};
use edgetrace_optics::{DistortionModel, Intrinsics};
use nalgebra::{Isometry3, Point3};
use realsense_rust::base::Rs2Intrinsics;
use realsense_rust::device::Device;
use realsense_rust::frame::{ColorFrame, CompositeFrame, DepthFrame, FrameEx, ImageFrame};
use realsense_rust::kind::{
    Rs2CameraInfo, Rs2DistortionModel, Rs2Format, Rs2Option, Rs2StreamKind,
};
use realsense_rust::processing_blocks::align::Align;
use std::cmp::Reverse;
use std::collections::{BTreeMap, BTreeSet};
use std::io::Read;
use std::path::Path;
use std::time::{Duration, Instant};

/// Longest wait for a frameset holding both depth and colour from a live camera.
const FRAME_TIMEOUT: Duration = Duration::from_millis(1000);
/// The same from a recording: its reader thread reads and decompresses the file first, and on a
/// loaded host (two cores, a build beside it) a first frameset took over a second.
const PLAYBACK_FRAME_TIMEOUT: Duration = Duration::from_secs(5);
/// Longest wait for the align block's output once a frameset is queued.
const ALIGN_TIMEOUT: Duration = Duration::from_millis(500);
/// The first line of a ROS bag 2.0, the format librealsense records to.
const BAG_MAGIC: &[u8] = b"#ROSBAG V2.0\n";

/// What to open.
#[derive(Debug, Clone, Copy)]
pub enum Input<'a> {
    /// A connected device (`serial`, or the first one found when `None`) streaming depth and
    /// colour at `width`x`height`, depth at `fps` and colour at `color_fps` frames per second.
    Live {
        serial: Option<&'a str>,
        width: u32,
        height: u32,
        fps: u32,
        color_fps: u32,
    },
    /// A recording's depth and colour streams, as recorded.
    Bag(&'a Path),
}

/// The align block, movable to the capture thread.
struct AlignBlock(Align);

// SAFETY: `Align` owns an rs2 processing block and frame queue, which librealsense2 creates as
// thread-safe heap objects not bound to the creating thread; realsense-rust only leaves out the
// marker. The source is used from one thread at a time (the service holds it behind a mutex).
unsafe impl Send for AlignBlock {}

/// A started RealSense (live or played back) delivering colour with depth aligned to it.
pub struct RealSenseSource {
    // Fields drop in order: the align block before the pipeline (which ends the context).
    align: AlignBlock,
    pipeline: Pipeline,
    recording: Recording,
    describe: String,
    frame_timeout: Duration,
}

/// Maps the SDK's distortion model; one the optics crate does not know is accepted only with
/// all-zero coefficients (then it is the ideal pinhole).
fn model_from_rs2(model: Rs2DistortionModel, coeffs: &[f64; 5]) -> anyhow::Result<DistortionModel> {
    Ok(match model {
        Rs2DistortionModel::None => DistortionModel::None,
        Rs2DistortionModel::BrownConrady => DistortionModel::BrownConrady,
        Rs2DistortionModel::BrownConradyInverse => DistortionModel::InverseBrownConrady,
        _ if coeffs.iter().all(|c| *c == 0.0) => DistortionModel::None,
        other => bail!("distortion model {other:?} is not supported (coeffs {coeffs:?})"),
    })
}

/// Maps the SDK's intrinsics of a stream.
fn intrinsics_from_rs2(k: &Rs2Intrinsics, stream: &str) -> anyhow::Result<Intrinsics> {
    let distortion = k.distortion();
    let coeffs = distortion.coeffs.map(f64::from);
    let model = model_from_rs2(distortion.model, &coeffs)
        .with_context(|| format!("{stream} intrinsics from the device"))?;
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
        .with_context(|| format!("{stream} intrinsics from the device"))?;
    Ok(intrinsics)
}

fn info(device: &Device, what: Rs2CameraInfo) -> String {
    device
        .info(what)
        .map_or_else(|| "unknown".into(), |s| s.to_string_lossy().into_owned())
}

/// Which of the connected devices (serial number, name) to open.
fn choose_device(serial: Option<&str>, connected: &[(String, String)]) -> anyhow::Result<usize> {
    let listed = || {
        connected
            .iter()
            .map(|(serial, name)| format!("{serial} ({name})"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    match serial {
        None if connected.is_empty() => bail!("no RealSense device connected"),
        None => Ok(0),
        Some(serial) if connected.is_empty() => {
            bail!("no RealSense device with serial {serial:?}: none is connected")
        }
        Some(serial) => connected
            .iter()
            .position(|(s, _)| s == serial)
            .with_context(|| {
                format!(
                    "no RealSense device with serial {serial:?}; connected: {}",
                    listed()
                )
            }),
    }
}

/// A depth Z16 or colour RGB8 profile a device offers: stream, width, height, frames per
/// second.
type Offer = (Rs2StreamKind, u32, u32, u32);
/// A stream ("depth Z16") with an image size, larger sizes first.
type StreamSize = (&'static str, Reverse<(u32, u32)>);

/// The depth and colour profiles a device offers, as "colour RGB8 848x480 at 30/60 fps, depth
/// Z16 848x480 at 30/90 fps": by stream, larger sizes first.
fn describe_offers(offers: &[Offer]) -> String {
    let mut rates: BTreeMap<StreamSize, BTreeSet<u32>> = BTreeMap::new();
    for &(kind, w, h, fps) in offers {
        let stream = match kind {
            Rs2StreamKind::Depth => "depth Z16",
            Rs2StreamKind::Color => "colour RGB8",
            _ => continue,
        };
        rates
            .entry((stream, Reverse((w, h))))
            .or_default()
            .insert(fps);
    }
    if rates.is_empty() {
        return "no depth Z16 or colour RGB8 profiles".into();
    }
    let parts: Vec<String> = rates
        .into_iter()
        .map(|((stream, Reverse((w, h))), fps)| {
            let fps: Vec<String> = fps.iter().map(u32::to_string).collect();
            format!("{stream} {w}x{h} at {} fps", fps.join("/"))
        })
        .collect();
    parts.join(", ")
}

/// The Z16 depth and RGB8 colour profiles of a device's sensors.
fn offers(device: &Device) -> Vec<Offer> {
    let mut offers = Vec::new();
    for sensor in device.sensors() {
        for profile in sensor.stream_profiles() {
            let wanted = matches!(
                (profile.kind(), profile.format()),
                (Rs2StreamKind::Depth, Rs2Format::Z16) | (Rs2StreamKind::Color, Rs2Format::Rgb8)
            );
            if let (true, Ok(k)) = (wanted, profile.intrinsics()) {
                let fps = u32::try_from(profile.framerate()).unwrap_or(0);
                offers.push((profile.kind(), k.width() as u32, k.height() as u32, fps));
            }
        }
    }
    offers
}

/// Checks that `path` is a ROS bag before librealsense reads it.
fn check_bag(path: &Path) -> anyhow::Result<()> {
    let file =
        std::fs::File::open(path).with_context(|| format!("{}: cannot open", path.display()))?;
    let mut head = Vec::with_capacity(BAG_MAGIC.len());
    file.take(BAG_MAGIC.len() as u64)
        .read_to_end(&mut head)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    ensure!(
        head == BAG_MAGIC,
        "{} is not a RealSense recording: a .bag (ROS bag 2.0) starts with {:?}, this file with \
         {:?}",
        path.display(),
        String::from_utf8_lossy(&BAG_MAGIC[..BAG_MAGIC.len() - 1]),
        String::from_utf8_lossy(&head)
    );
    Ok(())
}

/// The rows of an image frame packed into one buffer of `bytes_per_pixel`-byte pixels, after
/// checking its format.
fn packed<K>(
    frame: &ImageFrame<K>,
    format: Rs2Format,
    bytes_per_pixel: usize,
) -> anyhow::Result<Vec<u8>> {
    let got = frame.stream_profile().format();
    ensure!(got == format, "frame is {got:?}, expected {format:?}");
    let (w, h, stride) = (frame.width(), frame.height(), frame.stride());
    let row = w * bytes_per_pixel;
    ensure!(
        frame.bits_per_pixel() == 8 * bytes_per_pixel
            && stride >= row
            && frame.get_data_size() >= stride * h.saturating_sub(1) + row,
        "{format:?} frame {w}x{h}: {} bits per pixel, stride {stride}, {} bytes",
        frame.bits_per_pixel(),
        frame.get_data_size()
    );
    // SAFETY: librealsense's frame data is `get_data_size` bytes that live as long as the
    // frame, which this borrow keeps.
    let data = unsafe {
        std::slice::from_raw_parts(
            (frame.get_data() as *const std::ffi::c_void).cast::<u8>(),
            frame.get_data_size(),
        )
    };
    Ok(data
        .chunks(stride)
        .take(h)
        .flat_map(|r| &r[..row])
        .copied()
        .collect())
}

fn has_depth_and_color(frames: &CompositeFrame) -> bool {
    !frames.frames_of_type::<DepthFrame>().is_empty()
        && !frames.frames_of_type::<ColorFrame>().is_empty()
}

impl RealSenseSource {
    /// Opens `input` and starts depth Z16 and colour RGB8; errors name what is missing: no
    /// device, no device with the serial, a profile the device lacks, a file that is not a
    /// RealSense recording.
    pub fn open(input: Input) -> anyhow::Result<Self> {
        let context = Context::new()?;
        let stream = |kind, format, width, height, fps| StreamRequest {
            kind,
            format,
            width,
            height,
            fps,
        };
        let (pipeline, profile) = match input {
            Input::Live {
                serial,
                width,
                height,
                fps,
                color_fps,
            } => {
                let devices = context.devices()?;
                let connected: Vec<(String, String)> = devices
                    .iter()
                    .map(|d| {
                        (
                            info(d, Rs2CameraInfo::SerialNumber),
                            info(d, Rs2CameraInfo::Name),
                        )
                    })
                    .collect();
                let chosen = choose_device(serial, &connected)?;
                let (serial, name) = &connected[chosen];
                let streams = [
                    stream(Rs2StreamKind::Depth, Rs2Format::Z16, width, height, fps),
                    stream(
                        Rs2StreamKind::Color,
                        Rs2Format::Rgb8,
                        width,
                        height,
                        color_fps,
                    ),
                ];
                match Pipeline::start(context, DeviceRequest::Serial(serial), &streams) {
                    Ok(started) => started,
                    Err(StartError::Unresolvable(why)) => bail!(
                        "the RealSense {serial} ({name}) has no depth Z16 {width}x{height} at \
                         {fps} fps with colour RGB8 {width}x{height} at {color_fps} fps; it \
                         offers {} ({why:#})",
                        describe_offers(&offers(&devices[chosen]))
                    ),
                    Err(StartError::Failed(e)) => {
                        return Err(e.context(format!("starting the RealSense {serial}")));
                    }
                }
            }
            Input::Bag(path) => {
                check_bag(path)?;
                let streams = [
                    stream(Rs2StreamKind::Depth, Rs2Format::Z16, 0, 0, 0),
                    stream(Rs2StreamKind::Color, Rs2Format::Rgb8, 0, 0, 0),
                ];
                match Pipeline::start(context, DeviceRequest::Bag(path), &streams) {
                    Ok(started) => started,
                    Err(StartError::Unresolvable(why) | StartError::Failed(why)) => {
                        bail!(
                            "{}: librealsense cannot play depth Z16 with colour RGB8 from it: \
                             {why:#}",
                            path.display()
                        )
                    }
                }
            }
        };

        let find = |kind| {
            profile
                .streams()
                .iter()
                .find(|s| s.kind() == kind)
                .with_context(|| format!("the started pipeline has no {kind:?} stream"))
        };
        let (depth, color) = (find(Rs2StreamKind::Depth)?, find(Rs2StreamKind::Color)?);
        let extrinsics = depth
            .extrinsics(color)
            .context("depth-to-colour extrinsics")?;
        let device = profile.device();
        let depth_units = device
            .sensors()
            .iter()
            .find_map(|s| s.get_option(Rs2Option::DepthUnits))
            .context("no sensor of the device reports depth units")?;
        ensure!(
            depth_units.is_finite() && depth_units > 0.0,
            "the device's depth units are {depth_units}"
        );
        let recording = Recording {
            depth: intrinsics_from_rs2(&depth.intrinsics()?, "depth")?,
            color: intrinsics_from_rs2(&color.intrinsics()?, "colour")?,
            depth_scale_m: f64::from(depth_units),
            depth_to_color: Extrinsics {
                rotation: extrinsics.rotation(),
                translation: extrinsics.translation(),
            },
        };
        let serial = info(device, Rs2CameraInfo::SerialNumber);
        let (describe, frame_timeout) = match input {
            Input::Live { .. } => (format!("realsense:{serial}"), FRAME_TIMEOUT),
            Input::Bag(path) => (
                format!("realsense-bag:{} ({serial})", path.display()),
                PLAYBACK_FRAME_TIMEOUT,
            ),
        };
        tracing::info!(
            source = %describe,
            device = %info(device, Rs2CameraInfo::Name),
            color = ?recording.color,
            depth = ?recording.depth,
            depth_to_color = ?recording.depth_to_color,
            depth_scale_m = recording.depth_scale_m,
            "RealSense streaming"
        );
        Ok(Self {
            align: AlignBlock(Align::new(Rs2StreamKind::Color, 1)?),
            pipeline,
            recording,
            describe,
            frame_timeout,
        })
    }

    /// Both streams' intrinsics, the depth scale and the depth-to-colour extrinsics, as the
    /// device reports them.
    pub fn recording(&self) -> &Recording {
        &self.recording
    }
}

impl FrameSource for RealSenseSource {
    fn intrinsics(&self) -> &Intrinsics {
        &self.recording.color
    }
    fn depth_scale_m(&self) -> f64 {
        self.recording.depth_scale_m
    }
    fn describe(&self) -> String {
        self.describe.clone()
    }
    fn ground_truth(&self) -> Option<(&str, &[Point3<f64>])> {
        None
    }
    fn capture(&mut self, _t_world_camera: &Isometry3<f64>) -> anyhow::Result<Capture> {
        // A frameset may hold one stream alone (the streams run at different rates, or the
        // syncer let a frame go unmatched): wait for one with both.
        let deadline = Instant::now() + self.frame_timeout;
        let frames = loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.pipeline.wait(left)? {
                Some(frames) if has_depth_and_color(&frames) => break frames,
                _ if Instant::now() >= deadline => bail!(
                    "no frameset with depth and colour from {} within {:?}",
                    self.describe,
                    self.frame_timeout
                ),
                _ => {}
            }
        };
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
        let k = &self.recording.color;
        let (w, h) = (k.width as usize, k.height as usize);
        ensure!(
            (color.width(), color.height()) == (w, h) && (depth.width(), depth.height()) == (w, h),
            "frame sizes colour {}x{}, aligned depth {}x{} differ from the colour intrinsics {w}x{h}",
            color.width(),
            color.height(),
            depth.width(),
            depth.height()
        );
        let color_rgb = packed(&color, Rs2Format::Rgb8, 3).context("colour frame")?;
        let depth = packed(&depth, Rs2Format::Z16, 2).context("aligned depth frame")?;
        Ok(Capture {
            color_rgb: color_rgb.into(),
            depth_u16le: edgetrace_proto::depth_bytes_from_native(depth),
        })
    }
}

/// Runs `body`, the test `name` of `module` (`module_path!()`), alone in a process of its own,
/// one such process at a time: this re-runs the test binary for just that test. librealsense
/// keeps process-wide threads (its device watcher, a recording's reader) that outlive what a
/// test drops, and with other tests beside them in one process the camera's unit tests failed
/// 17 runs in 150 (SIGSEGV, `malloc_consolidate(): invalid chunk size`, frames lost), still 1
/// in 150 with the SDK's tests taking turns. A service is one process with one source; so is
/// each test of the SDK.
#[cfg(test)]
pub(crate) fn in_own_process(module: &str, name: &str, body: impl FnOnce()) {
    const ALONE: &str = "EDGETRACE_CAMERA_TEST_ALONE";
    static ONE_AT_A_TIME: parking_lot::Mutex<()> = parking_lot::Mutex::new(());
    // The harness names tests without the crate.
    let module = module.split_once("::").map_or(module, |(_, path)| path);
    let test = format!("{module}::{name}");
    if std::env::var(ALONE).as_deref() == Ok(test.as_str()) {
        body();
        return;
    }
    let _turn = ONE_AT_A_TIME.lock();
    let run = std::process::Command::new(std::env::current_exe().unwrap())
        .args([test.as_str(), "--exact", "--nocapture", "--test-threads=1"])
        .env(ALONE, &test)
        .output()
        .unwrap();
    print!("{}", String::from_utf8_lossy(&run.stdout));
    eprint!("{}", String::from_utf8_lossy(&run.stderr));
    let ran = String::from_utf8_lossy(&run.stdout).contains("1 passed");
    assert!(
        run.status.success() && ran,
        "{test}, run alone in its own process: {}",
        run.status
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::ReplaySource;
    use std::path::PathBuf;

    fn office() -> PathBuf {
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/realsense-d435-office")
    }

    fn open_err(input: Input) -> String {
        match RealSenseSource::open(input) {
            Ok(source) => panic!("opened {}", source.describe()),
            Err(e) => format!("{e:#}"),
        }
    }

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

    #[test]
    fn devices_are_chosen_by_serial_or_explained() {
        let d435 = |s: &str| (s.to_string(), "Intel RealSense D435".to_string());
        let two = [d435("111"), d435("222")];
        assert_eq!(choose_device(None, &two).unwrap(), 0);
        assert_eq!(choose_device(Some("222"), &two).unwrap(), 1);
        let err = |serial, connected: &[(String, String)]| {
            choose_device(serial, connected).unwrap_err().to_string()
        };
        assert_eq!(err(None, &[]), "no RealSense device connected");
        assert_eq!(
            err(Some("333"), &[]),
            "no RealSense device with serial \"333\": none is connected"
        );
        assert_eq!(
            err(Some("333"), &two),
            "no RealSense device with serial \"333\"; connected: 111 (Intel RealSense D435), \
             222 (Intel RealSense D435)"
        );
    }

    #[test]
    fn offered_profiles_are_listed_by_stream_and_size() {
        use Rs2StreamKind::{Color, Depth, Infrared};
        let offers = [
            (Depth, 848, 480, 90),
            (Depth, 848, 480, 30),
            (Depth, 1280, 720, 30),
            (Color, 848, 480, 60),
            (Color, 848, 480, 30),
            (Depth, 848, 480, 30),
            (Infrared, 848, 480, 30),
        ];
        assert_eq!(
            describe_offers(&offers),
            "colour RGB8 848x480 at 30/60 fps, depth Z16 1280x720 at 30 fps, depth Z16 848x480 \
             at 30/90 fps"
        );
        assert_eq!(describe_offers(&[]), "no depth Z16 or colour RGB8 profiles");
    }

    /// Talks to librealsense2: without a camera attached, opening says so.
    #[test]
    fn opening_a_live_device_without_one_says_so() {
        in_own_process(
            module_path!(),
            "opening_a_live_device_without_one_says_so",
            || {
                let live = |serial| Input::Live {
                    serial,
                    width: 848,
                    height: 480,
                    fps: 30,
                    color_fps: 30,
                };
                let devices = Context::new().unwrap().devices().unwrap();
                if !devices.is_empty() {
                    println!("a RealSense is connected: the no-device cases do not apply");
                    return;
                }
                assert_eq!(open_err(live(None)), "no RealSense device connected");
                assert_eq!(
                    open_err(live(Some("000000000000"))),
                    "no RealSense device with serial \"000000000000\": none is connected"
                );
            },
        );
    }

    #[test]
    fn the_office_bag_plays_with_the_recorded_camera_model() {
        in_own_process(
            module_path!(),
            "the_office_bag_plays_with_the_recorded_camera_model",
            || {
                let mut source = RealSenseSource::open(Input::Bag(
                    &office().join("single_depth_color_640x480.bag"),
                ))
                .unwrap();
                assert_eq!(
                    source.describe(),
                    format!(
                        "realsense-bag:{} (728612070259)",
                        office().join("single_depth_color_640x480.bag").display()
                    )
                );
                // intrinsics.json was read from the same recording with pyrealsense2. The SDK's values
                // are f32: equal as f32 (serde_json's parse may be an ulp off in f64).
                let expected = Recording::load(&office()).unwrap();
                let got = source.recording().clone();
                let as_f32 = |k: &Intrinsics| {
                    let c = k.coeffs.map(|c| c as f32);
                    let f = [k.fx, k.fy, k.ppx, k.ppy].map(|v| v as f32);
                    (k.width, k.height, k.model, f, c)
                };
                assert_eq!(as_f32(&got.color), as_f32(&expected.color));
                assert_eq!(as_f32(&got.depth), as_f32(&expected.depth));
                assert_eq!(got.depth_scale_m as f32, expected.depth_scale_m as f32);
                assert_eq!(got.depth_to_color, expected.depth_to_color);
                // Non-real-time, looping playback: frames come as fast as they are asked for.
                let started = Instant::now();
                let pose = Isometry3::identity();
                let frames: Vec<Capture> = (0..5).map(|_| source.capture(&pose).unwrap()).collect();
                println!("5 frames in {:?}", started.elapsed());
                for f in &frames {
                    assert_eq!(f.color_rgb.len(), 640 * 480 * 3);
                    assert_eq!(f.depth().len(), 640 * 480);
                }
                // The recording holds two depth frames to its one colour frame; librealsense's
                // syncer pairs the colour frame with either as the loop comes round.
                let depths: BTreeSet<Vec<u16>> = frames.iter().map(Capture::depth).collect();
                assert!(depths.len() <= 2, "{} different depth images", depths.len());
                // The colour frame is the recording's one colour frame, as the replay folder has it.
                let replay = ReplaySource::open(&office()).unwrap();
                let png = crate::replay::load_color_png(
                    &office().join("color_000.png"),
                    &replay.recording().color,
                )
                .unwrap();
                assert_eq!(frames[0].color_rgb, png);
            },
        );
    }

    /// The replay source's own alignment of the PNGs of the frames the bag delivers (its one
    /// colour frame and its second depth frame) against librealsense's align block.
    #[test]
    fn the_replay_aligns_depth_as_librealsense_does() {
        in_own_process(
            module_path!(),
            "the_replay_aligns_depth_as_librealsense_does",
            || {
                let mut bag = RealSenseSource::open(Input::Bag(
                    &office().join("single_depth_color_640x480.bag"),
                ))
                .unwrap();
                let pose = Isometry3::identity();
                let by_librealsense = bag.capture(&pose).unwrap().depth();
                let folder = tempfile::tempdir().unwrap();
                for file in ["intrinsics.json", "color_000.png", "depth_001.png"] {
                    std::fs::copy(office().join(file), folder.path().join(file)).unwrap();
                }
                let by_replay = ReplaySource::open(folder.path())
                    .unwrap()
                    .capture(&pose)
                    .unwrap()
                    .depth();
                let differing: Vec<(usize, u16, u16)> = by_librealsense
                    .iter()
                    .zip(&by_replay)
                    .enumerate()
                    .filter(|(_, (a, b))| a != b)
                    .map(|(i, (a, b))| (i, *a, *b))
                    .collect();
                let covered = by_librealsense.iter().filter(|&&d| d != 0).count();
                println!(
                    "librealsense's aligned depth covers {covered} of {} colour pixels; the replay's \
                 differs on {}: {:?}",
                    640 * 480,
                    differing.len(),
                    &differing[..differing.len().min(20)]
                );
                assert!(
                    covered > 640 * 480 * 8 / 10,
                    "aligned depth covers {covered}"
                );
                // The same arithmetic in the same order: the same image, to the bit.
                assert!(differing.is_empty(), "{} pixels differ", differing.len());
            },
        );
    }

    #[test]
    fn files_that_are_not_recordings_are_refused() {
        in_own_process(
            module_path!(),
            "files_that_are_not_recordings_are_refused",
            || {
                let e = open_err(Input::Bag(&office().join("intrinsics.json")));
                assert!(
                    e.contains("intrinsics.json is not a RealSense recording")
                        && e.contains("\"#ROSBAG V2.0\"")
                        && e.contains("\"{\\n  \\\"source\\\""),
                    "{e}"
                );
                let e = open_err(Input::Bag(Path::new("/nonexistent/office.bag")));
                assert!(e.contains("/nonexistent/office.bag: cannot open"), "{e}");
                // A bag header with nothing after it: librealsense's reason is kept.
                let dir = tempfile::tempdir().unwrap();
                let truncated = dir.path().join("truncated.bag");
                std::fs::write(&truncated, BAG_MAGIC).unwrap();
                let e = open_err(Input::Bag(&truncated));
                assert!(
                    e.contains(
                        "truncated.bag: librealsense cannot play depth Z16 with colour RGB8"
                    ),
                    "{e}"
                );
                println!("{e}");
            },
        );
    }
}
