//! Replays a recorded RealSense folder in a loop: `color_NNN.png` (8-bit RGB),
//! `depth_NNN.png` (16-bit, in the recording's depth units) and an `intrinsics.json` with both
//! streams' intrinsics, the depth scale and the depth-to-colour extrinsics, as written for
//! `data/realsense-d435-office`. Depth is aligned to colour when the folder is loaded, so every
//! error (missing or malformed file) shows up at start-up and capturing cannot fail.
//!
//! Frames follow the depth files in index order; each takes the colour image with the same
//! index, or the latest earlier one when the colour stream has fewer frames (as in a recording
//! whose colour ran slower than its depth).
//!
//! A folder may also say where the camera was at each frame (`poses.json`, T_base_camera per
//! depth frame, as [`write_folder`] writes it from frames a cell published). Such a replay
//! follows the arm: each capture is the recorded frame taken nearest to where the camera is now,
//! stamped with the pose it was taken from, so a cell traces a recorded scene as it traced the
//! live one, with no rendering. A folder whose depth is already aligned (the same intrinsics for
//! both streams, identity extrinsics) is played as stored.

use crate::align::{Extrinsics, align_depth_to_color};
use crate::source::{Capture, FrameSource};
use anyhow::{Context, bail, ensure};
use edgetrace_optics::{DistortionModel, Intrinsics};
use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion};
use opencv::core::{CV_8U, CV_16U, Mat, ToInputArray, Vec3b, Vector};
use opencv::imgcodecs;
use opencv::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The recording's camera model file inside the folder.
pub const INTRINSICS_FILE: &str = "intrinsics.json";
/// Where the camera was at each frame, when the folder knows it.
pub const POSES_FILE: &str = "poses.json";

#[derive(Debug, Serialize, Deserialize)]
struct RecordingFile {
    streams: Streams,
    depth_scale_m_per_unit: f64,
    extrinsics_depth_to_color: ExtrinsicsFile,
}

#[derive(Debug, Serialize, Deserialize)]
struct Streams {
    depth: StreamFile,
    color: StreamFile,
}

#[derive(Debug, Serialize, Deserialize)]
struct StreamFile {
    format: String,
    width: u32,
    height: u32,
    fx: f64,
    fy: f64,
    ppx: f64,
    ppy: f64,
    model: String,
    coeffs: [f64; 5],
}

#[derive(Debug, Serialize, Deserialize)]
struct ExtrinsicsFile {
    rotation_col_major: [f64; 9],
    translation_m: [f64; 3],
}

/// `poses.json`: T_base_camera of each depth frame, in index order.
#[derive(Debug, Serialize, Deserialize)]
struct PosesFile {
    t_base_camera: Vec<PoseEntry>,
}

#[derive(Debug, Serialize, Deserialize)]
struct PoseEntry {
    /// Metres.
    xyz: [f64; 3],
    /// The rotation as a unit quaternion (x, y, z, w).
    quaternion_xyzw: [f64; 4],
}

impl PoseEntry {
    fn of(pose: &Isometry3<f64>) -> Self {
        let t = pose.translation.vector;
        let q = pose.rotation.coords;
        Self {
            xyz: [t.x, t.y, t.z],
            quaternion_xyzw: [q.x, q.y, q.z, q.w],
        }
    }

    fn isometry(&self) -> anyhow::Result<Isometry3<f64>> {
        let [x, y, z, w] = self.quaternion_xyzw;
        let norm = (x * x + y * y + z * z + w * w).sqrt();
        ensure!(
            self.xyz.iter().all(|v| v.is_finite()) && (norm - 1.0).abs() < 1e-3,
            "a pose is not finite or its quaternion is not of unit length ({norm})"
        );
        let [px, py, pz] = self.xyz;
        Ok(Isometry3::from_parts(
            Translation3::new(px, py, pz),
            UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
        ))
    }
}

/// `distortion.<name>`, as [`parse_model`] reads it.
fn model_name(model: DistortionModel) -> &'static str {
    match model {
        DistortionModel::None => "distortion.none",
        DistortionModel::BrownConrady => "distortion.brown_conrady",
        DistortionModel::InverseBrownConrady => "distortion.inverse_brown_conrady",
    }
}

/// What `intrinsics.json` says about the recording.
#[derive(Debug, Clone)]
pub struct Recording {
    pub depth: Intrinsics,
    pub color: Intrinsics,
    /// Metres per depth unit.
    pub depth_scale_m: f64,
    /// Depth-to-colour extrinsics: map depth-camera points into the colour camera frame.
    pub depth_to_color: Extrinsics,
}

/// `distortion.brown_conrady` (pyrealsense2's spelling) or `brown_conrady`.
fn parse_model(name: &str) -> anyhow::Result<DistortionModel> {
    match name.strip_prefix("distortion.").unwrap_or(name) {
        "none" => Ok(DistortionModel::None),
        "brown_conrady" => Ok(DistortionModel::BrownConrady),
        "inverse_brown_conrady" => Ok(DistortionModel::InverseBrownConrady),
        other => {
            bail!("model {other:?} is not supported (none, brown_conrady, inverse_brown_conrady)")
        }
    }
}

fn stream_intrinsics(stream: &StreamFile, name: &str, format: &str) -> anyhow::Result<Intrinsics> {
    ensure!(
        stream
            .format
            .strip_prefix("format.")
            .unwrap_or(&stream.format)
            == format,
        "streams.{name}.format is {:?}, expected \"format.{format}\"",
        stream.format
    );
    let k = Intrinsics {
        width: stream.width,
        height: stream.height,
        fx: stream.fx,
        fy: stream.fy,
        ppx: stream.ppx,
        ppy: stream.ppy,
        model: parse_model(&stream.model).with_context(|| format!("streams.{name}.model"))?,
        coeffs: stream.coeffs,
    };
    k.validate().with_context(|| format!("streams.{name}"))?;
    Ok(k)
}

impl Recording {
    /// Reads and checks `<dir>/intrinsics.json`.
    pub fn load(dir: &Path) -> anyhow::Result<Self> {
        let path = dir.join(INTRINSICS_FILE);
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("{}: cannot read", path.display()))?;
        let parse = || -> anyhow::Result<Self> {
            let file: RecordingFile = serde_json::from_str(&text)?;
            let scale = file.depth_scale_m_per_unit;
            ensure!(
                scale.is_finite() && scale > 0.0,
                "depth_scale_m_per_unit must be finite and positive, got {scale}"
            );
            let ext = &file.extrinsics_depth_to_color;
            ensure!(
                ext.rotation_col_major
                    .iter()
                    .chain(&ext.translation_m)
                    .all(|v| v.is_finite()),
                "extrinsics_depth_to_color holds a value that is not finite"
            );
            Ok(Self {
                depth: stream_intrinsics(&file.streams.depth, "depth", "z16")?,
                color: stream_intrinsics(&file.streams.color, "color", "rgb8")?,
                depth_scale_m: scale,
                // librealsense's values are f32, written out in full.
                depth_to_color: Extrinsics {
                    rotation: ext.rotation_col_major.map(|v| v as f32),
                    translation: ext.translation_m.map(|v| v as f32),
                },
            })
        };
        parse().with_context(|| format!("{}", path.display()))
    }
}

/// Reads a PNG as stored (no conversion), naming the file on failure.
fn read_png(path: &Path) -> anyhow::Result<Mat> {
    ensure!(path.is_file(), "{}: missing file", path.display());
    let name = path
        .to_str()
        .with_context(|| format!("{}: path is not UTF-8", path.display()))?;
    let mat = imgcodecs::imread(name, imgcodecs::IMREAD_UNCHANGED)
        .with_context(|| format!("{}: cannot decode", path.display()))?;
    ensure!(!mat.empty(), "{}: not a readable image", path.display());
    Ok(mat)
}

fn check_size(mat: &Mat, path: &Path, k: &Intrinsics, stream: &str) -> anyhow::Result<()> {
    let (w, h) = (mat.cols(), mat.rows());
    ensure!(
        i64::from(w) == i64::from(k.width) && i64::from(h) == i64::from(k.height),
        "{}: image is {w}x{h} but {INTRINSICS_FILE} gives the {stream} stream {}x{}",
        path.display(),
        k.width,
        k.height
    );
    Ok(())
}

fn describe_type(mat: &Mat) -> String {
    let bits = match mat.depth() {
        CV_8U => "8-bit".to_string(),
        CV_16U => "16-bit".to_string(),
        other => format!("OpenCV depth {other}"),
    };
    format!("{bits} {}-channel", mat.channels())
}

/// A 16-bit single-channel PNG of the depth stream's size, row-major.
pub fn load_depth_png(path: &Path, k: &Intrinsics) -> anyhow::Result<Vec<u16>> {
    let mat = read_png(path)?;
    ensure!(
        mat.depth() == CV_16U && mat.channels() == 1,
        "{}: depth must be a 16-bit single-channel PNG, got {}",
        path.display(),
        describe_type(&mat)
    );
    check_size(&mat, path, k, "depth")?;
    Ok(mat
        .data_typed::<u16>()
        .with_context(|| format!("{}: pixel data", path.display()))?
        .to_vec())
}

/// An 8-bit 3-channel PNG of the colour stream's size, as row-major RGB8.
pub fn load_color_png(path: &Path, k: &Intrinsics) -> anyhow::Result<Vec<u8>> {
    let mat = read_png(path)?;
    ensure!(
        mat.depth() == CV_8U && mat.channels() == 3,
        "{}: colour must be an 8-bit RGB PNG, got {}",
        path.display(),
        describe_type(&mat)
    );
    check_size(&mat, path, k, "colour")?;
    let bgr = mat
        .data_bytes()
        .with_context(|| format!("{}: pixel data", path.display()))?;
    Ok(bgr
        .chunks_exact(3)
        .flat_map(|p| [p[2], p[1], p[0]])
        .collect())
}

/// Indices `NNN` of the `<prefix>NNN.png` files in `dir`, sorted.
fn frame_indices(dir: &Path, prefix: &str) -> anyhow::Result<Vec<u32>> {
    let entries =
        std::fs::read_dir(dir).with_context(|| format!("{}: cannot list", dir.display()))?;
    let mut indices = Vec::new();
    for entry in entries {
        let name = entry
            .with_context(|| format!("{}: cannot list", dir.display()))?
            .file_name();
        let index = name
            .to_str()
            .and_then(|n| n.strip_prefix(prefix)?.strip_suffix(".png"))
            .and_then(|digits| digits.parse::<u32>().ok());
        indices.extend(index);
    }
    indices.sort_unstable();
    Ok(indices)
}

fn frame_path(dir: &Path, prefix: &str, index: u32) -> PathBuf {
    dir.join(format!("{prefix}{index:03}.png"))
}

/// Reads `<dir>/poses.json` if there is one: a pose for each of the `frames` depth frames.
fn load_poses(dir: &Path, frames: usize) -> anyhow::Result<Option<Vec<Isometry3<f64>>>> {
    let path = dir.join(POSES_FILE);
    if !path.exists() {
        return Ok(None);
    }
    let parse = || -> anyhow::Result<Vec<Isometry3<f64>>> {
        let text = std::fs::read_to_string(&path)?;
        let file: PosesFile = serde_json::from_str(&text)?;
        ensure!(
            file.t_base_camera.len() == frames,
            "has {} poses for {frames} depth frames",
            file.t_base_camera.len()
        );
        file.t_base_camera
            .iter()
            .enumerate()
            .map(|(i, p)| p.isometry().with_context(|| format!("t_base_camera[{i}]")))
            .collect()
    };
    parse()
        .with_context(|| format!("{}", path.display()))
        .map(Some)
}

/// How many metres of camera travel one radian of camera turn counts as, when finding the
/// recorded frame nearest to a pose: a 10 mm step weighs as a 5.7° turn.
const METRES_PER_RADIAN: f64 = 0.1;

/// The index of the pose in `poses` nearest to `at` (translation plus weighted rotation angle).
pub fn nearest_pose(poses: &[Isometry3<f64>], at: &Isometry3<f64>) -> Option<usize> {
    let distance = |p: &Isometry3<f64>| {
        (p.translation.vector - at.translation.vector).norm()
            + METRES_PER_RADIAN * p.rotation.angle_to(&at.rotation)
    };
    (0..poses.len()).min_by(|&a, &b| distance(&poses[a]).total_cmp(&distance(&poses[b])))
}

fn write_png(path: &Path, image: &impl ToInputArray, params: &Vector<i32>) -> anyhow::Result<()> {
    let name = path.to_str().context("path is not UTF-8")?;
    ensure!(
        imgcodecs::imwrite(name, image, params)?,
        "{}: OpenCV could not write it",
        path.display()
    );
    Ok(())
}

/// One frame for [`write_folder`]: RGB8 and depth aligned to it, row-major, and where the camera
/// was.
pub struct RecordedFrame {
    pub color_rgb: Vec<u8>,
    pub depth: Vec<u16>,
    pub t_base_camera: Option<Isometry3<f64>>,
}

/// Writes `frames` (all of intrinsics `k`, depth in `depth_scale_m` units) as a folder
/// [`ReplaySource`] plays: `color_NNN.png`, `depth_NNN.png`, `intrinsics.json` (the depth is
/// already aligned: one camera model for both streams, identity extrinsics) and, when every
/// frame has a pose, `poses.json`.
pub fn write_folder(
    dir: &Path,
    k: &Intrinsics,
    depth_scale_m: f64,
    frames: &[RecordedFrame],
) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let stream = |format: &str| StreamFile {
        format: format.into(),
        width: k.width,
        height: k.height,
        fx: k.fx,
        fy: k.fy,
        ppx: k.ppx,
        ppy: k.ppy,
        model: model_name(k.model).into(),
        coeffs: k.coeffs,
    };
    let file = RecordingFile {
        streams: Streams {
            depth: stream("format.z16"),
            color: stream("format.rgb8"),
        },
        depth_scale_m_per_unit: depth_scale_m,
        extrinsics_depth_to_color: ExtrinsicsFile {
            rotation_col_major: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            translation_m: [0.0; 3],
        },
    };
    let json = dir.join(INTRINSICS_FILE);
    std::fs::write(&json, serde_json::to_string_pretty(&file)?)
        .with_context(|| format!("writing {}", json.display()))?;
    let (rows, cols) = (k.height as i32, k.width as i32);
    // Fast PNG compression: the folder is read back once, at start-up.
    let params = Vector::from_slice(&[imgcodecs::IMWRITE_PNG_COMPRESSION, 1]);
    for (i, frame) in frames.iter().enumerate() {
        let index = i as u32;
        let bgr: Vec<u8> = frame
            .color_rgb
            .chunks_exact(3)
            .flat_map(|p| [p[2], p[1], p[0]])
            .collect();
        let color = Mat::new_rows_cols_with_bytes::<Vec3b>(rows, cols, &bgr)?;
        write_png(&frame_path(dir, "color_", index), &color, &params)?;
        let depth = Mat::new_rows_cols_with_data(rows, cols, &frame.depth)?;
        write_png(&frame_path(dir, "depth_", index), &depth, &params)?;
    }
    let poses: Option<Vec<PoseEntry>> = frames
        .iter()
        .map(|f| f.t_base_camera.as_ref().map(PoseEntry::of))
        .collect();
    if let Some(t_base_camera) = poses {
        let path = dir.join(POSES_FILE);
        std::fs::write(&path, serde_json::to_string(&PosesFile { t_base_camera })?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

/// A recorded folder played in a loop, or following the camera's pose when the folder has
/// poses; see the module documentation.
pub struct ReplaySource {
    dir: PathBuf,
    recording: Recording,
    frames: Vec<Capture>,
    poses: Option<Vec<Isometry3<f64>>>,
    next: usize,
}

impl ReplaySource {
    /// Loads every frame of `dir`, aligning depth to colour.
    pub fn open(dir: &Path) -> anyhow::Result<Self> {
        let recording = Recording::load(dir)?;
        let depth_indices = frame_indices(dir, "depth_")?;
        let color_indices = frame_indices(dir, "color_")?;
        ensure!(
            !depth_indices.is_empty(),
            "{}: no depth_NNN.png frames",
            dir.display()
        );
        // Depth recorded aligned already: one camera model, no offset between the streams.
        let aligned =
            recording.depth == recording.color && recording.depth_to_color == Extrinsics::IDENTITY;
        let mut frames = Vec::with_capacity(depth_indices.len());
        for &index in &depth_indices {
            let color_index = color_indices
                .iter()
                .rev()
                .find(|&&c| c <= index)
                .copied()
                // Name the file the first depth frame would pair with.
                .unwrap_or(index);
            let color_rgb =
                load_color_png(&frame_path(dir, "color_", color_index), &recording.color)?;
            let raw = load_depth_png(&frame_path(dir, "depth_", index), &recording.depth)?;
            let depth = if aligned {
                raw
            } else {
                align_depth_to_color(
                    &raw,
                    &recording.depth,
                    &recording.color,
                    &recording.depth_to_color,
                    recording.depth_scale_m,
                )
            };
            frames.push(Capture::new(color_rgb, &depth));
        }
        let poses = load_poses(dir, frames.len())?;
        Ok(Self {
            dir: dir.to_path_buf(),
            recording,
            frames,
            poses,
            next: 0,
        })
    }

    /// The recording's camera model.
    pub fn recording(&self) -> &Recording {
        &self.recording
    }

    /// How many frames one loop plays.
    pub fn frame_count(&self) -> usize {
        self.frames.len()
    }

    /// Whether the folder says where each frame was taken (then captures follow the camera).
    pub fn has_poses(&self) -> bool {
        self.poses.is_some()
    }
}

impl FrameSource for ReplaySource {
    fn intrinsics(&self) -> &Intrinsics {
        &self.recording.color
    }
    fn depth_scale_m(&self) -> f64 {
        self.recording.depth_scale_m
    }
    fn describe(&self) -> String {
        format!("replay:{}", self.dir.display())
    }
    fn ground_truth(&self) -> Option<(&str, &[Point3<f64>])> {
        None
    }
    fn capture(&mut self, _t_world_camera: &Isometry3<f64>) -> anyhow::Result<Capture> {
        let frame = self.frames[self.next].clone();
        self.next = (self.next + 1) % self.frames.len();
        Ok(frame)
    }
    fn capture_at(
        &mut self,
        t_world_camera: &Isometry3<f64>,
        t_base_camera: &Isometry3<f64>,
    ) -> anyhow::Result<(Capture, Option<Isometry3<f64>>)> {
        let Some(poses) = &self.poses else {
            return Ok((self.capture(t_world_camera)?, None));
        };
        let nearest = nearest_pose(poses, t_base_camera).expect("a replay has frames");
        Ok((self.frames[nearest].clone(), Some(poses[nearest])))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::core::{CV_8UC1, CV_16UC1, Scalar, Vector};

    fn office() -> PathBuf {
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/realsense-d435-office")
    }

    fn nonzero_fraction(depth: &[u16]) -> f64 {
        depth.iter().filter(|&&d| d != 0).count() as f64 / depth.len() as f64
    }

    /// A temp folder holding copies of the named files of the office recording.
    fn partial_copy(files: &[&str]) -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        for f in files {
            std::fs::copy(office().join(f), dir.path().join(f)).unwrap();
        }
        dir
    }

    fn write_png(path: &Path, width: i32, height: i32, typ: i32) {
        let mat = Mat::new_rows_cols_with_default(height, width, typ, Scalar::all(700.0)).unwrap();
        assert!(imgcodecs::imwrite(path.to_str().unwrap(), &mat, &Vector::new()).unwrap());
    }

    fn open_err(dir: &Path) -> String {
        let err = ReplaySource::open(dir)
            .err()
            .expect("bad recording accepted");
        format!("{err:#}")
    }

    #[test]
    fn office_recording_plays_in_a_loop_with_depth_aligned_to_colour() {
        let mut source = ReplaySource::open(&office()).unwrap();
        let k = source.intrinsics().clone();
        assert_eq!((k.width, k.height), (640, 480));
        assert!((k.fx - 613.2036743164062).abs() < 1e-9);
        assert!((source.depth_scale_m() - 0.001).abs() < 1e-9);
        assert!(source.ground_truth().is_none());
        assert!(source.describe().starts_with("replay:"));
        assert_eq!(source.frame_count(), 2);

        let pose = Isometry3::identity();
        let frames: Vec<Capture> = (0..3).map(|_| source.capture(&pose).unwrap()).collect();
        for f in &frames {
            assert_eq!(f.color_rgb.len(), 640 * 480 * 3);
            assert_eq!(f.depth().len(), 640 * 480);
        }
        assert_eq!(frames[0].depth(), frames[2].depth(), "replay does not loop");
        assert_ne!(frames[0].depth(), frames[1].depth());
        // Both depth frames pair with the one colour frame.
        assert_eq!(frames[0].color_rgb, frames[1].color_rgb);

        let raw =
            load_depth_png(&office().join("depth_000.png"), &source.recording().depth).unwrap();
        let (raw_fraction, aligned_fraction) =
            (nonzero_fraction(&raw), nonzero_fraction(&frames[0].depth()));
        println!(
            "office depth_000: raw depth non-zero on {:.1}% of depth pixels, aligned on {:.1}% \
             of colour pixels",
            100.0 * raw_fraction,
            100.0 * aligned_fraction
        );
        assert!(
            aligned_fraction > 0.8,
            "aligned depth covers {aligned_fraction}"
        );
    }

    #[test]
    fn aligned_depth_is_the_raw_depth_moved_by_the_extrinsics() {
        let mut source = ReplaySource::open(&office()).unwrap();
        let recording = source.recording().clone();
        let raw = load_depth_png(&office().join("depth_000.png"), &recording.depth).unwrap();
        let aligned = source.capture(&Isometry3::identity()).unwrap().depth();

        // The extrinsics as stored, applied the way rs2_transform_point_to_point does.
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(office().join(INTRINSICS_FILE)).unwrap())
                .unwrap();
        let ext = &json["extrinsics_depth_to_color"];
        let r: Vec<f64> = (0..9)
            .map(|i| ext["rotation_col_major"][i].as_f64().unwrap())
            .collect();
        let t: Vec<f64> = (0..3)
            .map(|i| ext["translation_m"][i].as_f64().unwrap())
            .collect();

        let (mut checked, mut close, mut worst) = (0, 0, 0.0_f64);
        for v in (10..470).step_by(20) {
            for u in (10..630).step_by(20) {
                let d = raw[v * 640 + u];
                if d == 0 {
                    continue;
                }
                let p = recording
                    .depth
                    .deproject([u as f64, v as f64], f64::from(d) * 0.001);
                let q = Point3::new(
                    r[0] * p.x + r[3] * p.y + r[6] * p.z + t[0],
                    r[1] * p.x + r[4] * p.y + r[7] * p.z + t[1],
                    r[2] * p.x + r[5] * p.y + r[8] * p.z + t[2],
                );
                let [x, y] = recording.color.project(&q).unwrap();
                let (x, y) = (x.round(), y.round());
                if !(0.0..640.0).contains(&x) || !(0.0..480.0).contains(&y) {
                    continue;
                }
                let (x, y) = (x as usize, y as usize);
                // The aligned value is the depth pixel's own (librealsense's convention), or a
                // nearer neighbour's that landed on the same colour pixel (footprints overlap
                // by about a pixel: on a slanted wall a few mm nearer).
                let error_mm = f64::from(d) - f64::from(aligned[y * 640 + x]);
                checked += 1;
                if (0.0..=10.0).contains(&error_mm) {
                    close += 1;
                } else {
                    println!(
                        "depth ({u}, {v}) {d} mm -> colour ({x}, {y}), aligned {}",
                        aligned[y * 640 + x]
                    );
                }
                worst = worst.max(error_mm.abs());
            }
        }
        println!("{close} of {checked} samples within 10 mm nearer; worst {worst:.1} mm");
        assert!(checked > 300, "only {checked} samples");
        assert!(
            close as f64 >= 0.95 * checked as f64,
            "{close} of {checked} within 10 mm nearer"
        );
    }

    fn pose(x: f64, yaw: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(x, 0.2, 0.3),
            UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
        )
    }

    #[test]
    fn the_nearest_pose_weighs_turns_against_steps() {
        let poses = [pose(0.0, 0.0), pose(0.02, 0.0), pose(0.01, 0.5)];
        assert_eq!(nearest_pose(&poses, &pose(0.004, 0.0)), Some(0));
        assert_eq!(nearest_pose(&poses, &pose(0.016, 0.0)), Some(1));
        // 10 mm from the first two, but turned as the third is.
        assert_eq!(nearest_pose(&poses, &pose(0.01, 0.45)), Some(2));
        assert_eq!(nearest_pose(&[], &pose(0.0, 0.0)), None);
    }

    #[test]
    fn a_written_folder_with_poses_plays_the_frame_taken_nearest_with_its_pose() {
        let k = Intrinsics::d435_at(64, 48);
        let frames: Vec<RecordedFrame> = (0..3u16)
            .map(|i| RecordedFrame {
                color_rgb: (0..64 * 48 * 3)
                    .map(|p| (p as u16 * (i + 1)) as u8)
                    .collect(),
                depth: (0..64 * 48)
                    .map(|p| 300 + i * 100 + (p % 7) as u16)
                    .collect(),
                t_base_camera: Some(pose(0.05 * f64::from(i), 0.0)),
            })
            .collect();
        let dir = tempfile::tempdir().unwrap();
        write_folder(dir.path(), &k, 0.001, &frames).unwrap();
        let mut source = ReplaySource::open(dir.path()).unwrap();
        assert!(source.has_poses());
        assert_eq!(source.intrinsics(), &k);
        // Played as stored: already aligned, colour back in RGB order.
        let (capture, taken) = source
            .capture_at(&Isometry3::identity(), &pose(0.09, 0.1))
            .unwrap();
        assert_eq!(capture.depth(), frames[2].depth);
        assert_eq!(capture.color_rgb, frames[2].color_rgb);
        let taken = taken.expect("the recorded pose");
        assert!((taken.translation.vector - pose(0.1, 0.0).translation.vector).norm() < 1e-12);
        let (capture, _) = source
            .capture_at(&Isometry3::identity(), &pose(0.0, 0.0))
            .unwrap();
        assert_eq!(capture.depth(), frames[0].depth);

        // A pose file that does not match the frames is an error naming it.
        std::fs::write(
            dir.path().join(POSES_FILE),
            r#"{"t_base_camera": [{"xyz": [0, 0, 0], "quaternion_xyzw": [0, 0, 0, 1]}]}"#,
        )
        .unwrap();
        let e = open_err(dir.path());
        assert!(
            e.contains("poses.json") && e.contains("1 poses for 3 depth frames"),
            "{e}"
        );
        std::fs::write(
            dir.path().join(POSES_FILE),
            r#"{"t_base_camera": [{"xyz": [0, 0, 0], "quaternion_xyzw": [0, 0, 0, 2]},
                {"xyz": [0, 0, 0], "quaternion_xyzw": [0, 0, 0, 1]},
                {"xyz": [0, 0, 0], "quaternion_xyzw": [0, 0, 0, 1]}]}"#,
        )
        .unwrap();
        let e = open_err(dir.path());
        assert!(
            e.contains("t_base_camera[0]") && e.contains("unit length"),
            "{e}"
        );
    }

    #[test]
    fn missing_files_are_named() {
        let no_json = partial_copy(&["color_000.png", "depth_000.png"]);
        let e = open_err(no_json.path());
        assert!(
            e.contains("intrinsics.json") && e.contains("cannot read"),
            "{e}"
        );

        let no_color = partial_copy(&["intrinsics.json", "depth_000.png"]);
        let e = open_err(no_color.path());
        assert!(e.contains("color_000.png: missing file"), "{e}");

        let no_depth = partial_copy(&["intrinsics.json", "color_000.png"]);
        let e = open_err(no_depth.path());
        assert!(e.contains("no depth_NNN.png frames"), "{e}");
    }

    #[test]
    fn bad_depth_pngs_are_rejected() {
        let dir = partial_copy(&["intrinsics.json", "color_000.png"]);
        let depth = dir.path().join("depth_000.png");
        write_png(&depth, 640, 480, CV_8UC1);
        let e = open_err(dir.path());
        assert!(
            e.contains("depth_000.png")
                && e.contains("16-bit single-channel")
                && e.contains("got 8-bit 1-channel"),
            "{e}"
        );

        write_png(&depth, 320, 240, CV_16UC1);
        let e = open_err(dir.path());
        assert!(
            e.contains("depth_000.png") && e.contains("320x240") && e.contains("640x480"),
            "{e}"
        );
    }

    #[test]
    fn bad_json_fields_are_named() {
        let original = std::fs::read_to_string(office().join(INTRINSICS_FILE)).unwrap();
        let dir = partial_copy(&["color_000.png", "depth_000.png"]);
        let cases = [
            (
                original.replacen("\"fx\"", "\"focal\"", 1),
                "missing field `fx`",
            ),
            (
                original.replacen("\"ppy\": 242.18734741210938", "\"ppy\": \"242\"", 1),
                "invalid type",
            ),
            (
                original.replacen("distortion.brown_conrady", "distortion.ftheta", 1),
                "streams.depth.model",
            ),
            (
                original.replacen("format.rgb8", "format.yuyv", 1),
                "streams.color.format",
            ),
            (
                original.replacen("0.0010000000474974513", "0.0", 1),
                "depth_scale_m_per_unit",
            ),
        ];
        for (text, expected) in cases {
            assert_ne!(text, original);
            std::fs::write(dir.path().join(INTRINSICS_FILE), text).unwrap();
            let e = open_err(dir.path());
            assert!(e.contains("intrinsics.json") && e.contains(expected), "{e}");
        }
    }
}
