//! `edgetrace detect`: the detector on a user's own files, with no cell. Input is a colour PNG
//! with a 16-bit depth PNG and an `intrinsics.json` (the format of `data/realsense-d435-office`:
//! both streams' intrinsics, depth scale, depth-to-colour extrinsics; depth is aligned to
//! colour), a folder of `color_NNN.png` / `depth_NNN.png` with its `intrinsics.json`, a
//! RealSense `.bag`, or an edgetrace recording (`.mcap`). For each frame it writes the colour
//! image with the edge drawn, the edge's 3D points in the camera optical frame as CSV and PLY,
//! and prints a summary (`--json`: one object).

use anyhow::{Context, bail, ensure};
use edgetrace_camera::align::align_depth_to_color;
use edgetrace_camera::replay::{
    INTRINSICS_FILE, Recording, ReplaySource, load_color_png, load_depth_png,
};
use edgetrace_camera::source::{Capture, FrameSource};
use edgetrace_detect::{DetectorSection, Method, NormalCache, intrinsics_from_info, observe};
use edgetrace_optics::Intrinsics;
use edgetrace_proto::v1::{EdgeObservation, Pose, RgbdFrame, Vec3};
use nalgebra::Isometry3;
use opencv::core::{Mat, Point, Scalar, Vec3b, Vector};
use opencv::{imgcodecs, imgproc};
use serde_json::{Value, json};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct DetectArgs {
    /// A folder (color_NNN.png, depth_NNN.png, intrinsics.json), a RealSense .bag or an
    /// edgetrace recording (.mcap). Leave out to give --color, --depth and --intrinsics.
    input: Option<PathBuf>,
    /// A colour PNG (8-bit RGB).
    #[arg(long, requires_all = ["depth", "intrinsics"], conflicts_with = "input")]
    color: Option<PathBuf>,
    /// A 16-bit depth PNG, in the depth units intrinsics.json gives.
    #[arg(long, requires_all = ["color", "intrinsics"])]
    depth: Option<PathBuf>,
    /// The intrinsics JSON of both streams (as in data/realsense-d435-office).
    #[arg(long, requires_all = ["color", "depth"])]
    intrinsics: Option<PathBuf>,
    /// Which edge to look for: a trace mode's name ("acute", "obtuse").
    #[arg(long, default_value = "acute", value_parser = Method::parse)]
    mode: Method,
    /// A cell file whose `[detector]` section to use (default: the detector's defaults).
    #[arg(long)]
    cell: Option<PathBuf>,
    /// At most this many frames of a .bag (it plays in a loop).
    #[arg(long, default_value_t = 1)]
    bag_frames: usize,
    /// Where the images, CSV and PLY files go.
    #[arg(long, default_value = "out/detect")]
    out: PathBuf,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

/// One frame to detect in, named for the files written.
struct Input {
    name: String,
    frame: RgbdFrame,
    intrinsics: Intrinsics,
}

fn identity_pose() -> Pose {
    Pose {
        translation: Some(Vec3::default()),
        qw: 1.0,
        ..Default::default()
    }
}

fn frame_of(capture: Capture, k: &Intrinsics, depth_scale_m: f64) -> RgbdFrame {
    RgbdFrame {
        header: None,
        width: k.width,
        height: k.height,
        color_rgb8: capture.color_rgb,
        depth_u16le: capture.depth_u16le,
        depth_scale_m,
        // No arm: the camera frame is the base frame.
        t_base_camera: Some(identity_pose()),
    }
}

/// Colour + depth PNGs with the intrinsics file (any name).
fn load_pair(color: &Path, depth: &Path, intrinsics: &Path) -> anyhow::Result<Input> {
    // `Recording::load` reads `<dir>/intrinsics.json`; a file of another name is read from a
    // temporary folder holding a copy.
    let copy;
    let dir = if intrinsics.file_name().is_some_and(|n| n == INTRINSICS_FILE) {
        intrinsics.parent().unwrap_or(Path::new(".")).to_path_buf()
    } else {
        copy = tempfile::tempdir()?;
        std::fs::copy(intrinsics, copy.path().join(INTRINSICS_FILE))
            .with_context(|| format!("{}: cannot read", intrinsics.display()))?;
        copy.path().to_path_buf()
    };
    let recording =
        Recording::load(&dir).with_context(|| format!("--intrinsics {}", intrinsics.display()))?;
    let color_rgb = load_color_png(color, &recording.color)?;
    let raw = load_depth_png(depth, &recording.depth)?;
    let aligned = align_depth_to_color(
        &raw,
        &recording.depth,
        &recording.color,
        &recording.depth_to_color,
        recording.depth_scale_m,
    );
    let name = color
        .file_stem()
        .map_or("frame".into(), |s| s.to_string_lossy().into_owned());
    Ok(Input {
        name,
        frame: frame_of(
            Capture::new(color_rgb, &aligned),
            &recording.color,
            recording.depth_scale_m,
        ),
        intrinsics: recording.color,
    })
}

/// Every frame of a source that captures colour with depth aligned to it.
fn capture_all(
    source: &mut dyn FrameSource,
    count: usize,
    prefix: &str,
) -> anyhow::Result<Vec<Input>> {
    let k = source.intrinsics().clone();
    let scale = source.depth_scale_m();
    (0..count)
        .map(|i| {
            let capture = source.capture(&Isometry3::identity())?;
            Ok(Input {
                name: format!("{prefix}{i:03}"),
                frame: frame_of(capture, &k, scale),
                intrinsics: k.clone(),
            })
        })
        .collect()
}

fn load_inputs(args: &DetectArgs) -> anyhow::Result<Vec<Input>> {
    if let (Some(c), Some(d), Some(k)) = (&args.color, &args.depth, &args.intrinsics) {
        return Ok(vec![load_pair(c, d, k)?]);
    }
    let Some(input) = &args.input else {
        bail!("give a folder, a .bag or a .mcap, or --color, --depth and --intrinsics");
    };
    ensure!(
        input.exists(),
        "{}: no such file or folder",
        input.display()
    );
    if input.is_dir() {
        let mut source = ReplaySource::open(input)?;
        let count = source.frame_count();
        return capture_all(&mut source, count, "frame_");
    }
    match input.extension().and_then(|e| e.to_str()) {
        Some("mcap") => {
            let recording = edgetrace_recording::Recording::open(input)?;
            let info = recording.camera_info.last().with_context(|| {
                format!("{}: the recording holds no camera info", input.display())
            })?;
            let k = intrinsics_from_info(info)
                .map_err(|e| anyhow::anyhow!("{}: {e}", input.display()))?;
            ensure!(
                !recording.frames.is_empty(),
                "{}: the recording holds no frames",
                input.display()
            );
            Ok(recording
                .frames
                .into_iter()
                .map(|frame| Input {
                    name: format!(
                        "frame_{:06}",
                        frame.header.as_ref().map_or(0, |h| h.sequence)
                    ),
                    frame,
                    intrinsics: k.clone(),
                })
                .collect())
        }
        Some("bag") => {
            let mut source = edgetrace_camera::realsense::RealSenseSource::open(
                edgetrace_camera::realsense::Input::Bag(input),
            )?;
            capture_all(&mut source, args.bag_frames.max(1), "bag_")
        }
        _ => bail!(
            "{}: not a folder, a .bag or a .mcap; for a PNG pair give --color, --depth and --intrinsics",
            input.display()
        ),
    }
}

/// The edge's points as CSV: pixel and camera-frame point, metres.
pub fn points_csv(o: &EdgeObservation) -> String {
    let mut s = String::from("u,v,x_m,y_m,z_m\n");
    for (px, p) in o.pixels.iter().zip(&o.points_camera) {
        let _ = writeln!(s, "{},{},{:.6},{:.6},{:.6}", px.u, px.v, p.x, p.y, p.z);
    }
    s
}

/// The edge's camera-frame points as an ASCII PLY point cloud.
pub fn points_ply(o: &EdgeObservation) -> String {
    let mut s = format!(
        "ply\nformat ascii 1.0\ncomment edgetrace detect: edge points, camera optical frame, metres\nelement vertex {}\nproperty double x\nproperty double y\nproperty double z\nend_header\n",
        o.points_camera.len()
    );
    for p in &o.points_camera {
        let _ = writeln!(s, "{:.6} {:.6} {:.6}", p.x, p.y, p.z);
    }
    s
}

/// The colour image with the edge drawn (red polyline, green start, blue end), as BGR for
/// OpenCV to write.
fn draw_edge(frame: &RgbdFrame, o: &EdgeObservation) -> anyhow::Result<Mat> {
    let rgb = Mat::new_rows_cols_with_bytes::<Vec3b>(
        frame.height as i32,
        frame.width as i32,
        &frame.color_rgb8,
    )?;
    let mut bgr = Mat::default();
    imgproc::cvt_color(&rgb, &mut bgr, imgproc::COLOR_RGB2BGR, 0)?;
    let points: Vector<Point> = o
        .pixels
        .iter()
        .map(|p| Point::new(p.u as i32, p.v as i32))
        .collect();
    if points.len() > 1 {
        let mut lines = Vector::<Vector<Point>>::new();
        lines.push(points.clone());
        imgproc::polylines(
            &mut bgr,
            &lines,
            false,
            Scalar::new(0.0, 0.0, 255.0, 0.0),
            2,
            imgproc::LINE_AA,
            0,
        )?;
    }
    if let (Some(first), Some(last)) = (o.pixels.first(), o.pixels.last()) {
        for (p, colour) in [
            (first, Scalar::new(0.0, 200.0, 0.0, 0.0)),
            (last, Scalar::new(255.0, 80.0, 0.0, 0.0)),
        ] {
            imgproc::circle(
                &mut bgr,
                Point::new(p.u as i32, p.v as i32),
                5,
                colour,
                2,
                imgproc::LINE_AA,
                0,
            )?;
        }
    }
    Ok(bgr)
}

fn write(path: &Path, text: &str) -> anyhow::Result<String> {
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
    Ok(path.display().to_string())
}

pub fn run(args: DetectArgs) -> anyhow::Result<bool> {
    let config: DetectorSection = match &args.cell {
        Some(cell) => edgetrace_cell::section(cell, "detector")?,
        None => DetectorSection::default(),
    };
    config.acute.validate()?;
    config.obtuse.validate()?;
    let method = args.mode;
    let inputs = load_inputs(&args)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let mut frames = Vec::new();
    let mut total = 0;
    for input in &inputs {
        // Each input on its own: they need not be frames of one camera in order.
        let mut normals = NormalCache::default();
        let o = observe(
            &input.frame,
            &input.intrinsics,
            &config,
            method,
            &mut normals,
        );
        let image = args.out.join(format!("{}_edge.png", input.name));
        let drawn = draw_edge(&input.frame, &o)?;
        let image_path = image.to_str().context("output path is not UTF-8")?;
        ensure!(
            imgcodecs::imwrite(image_path, &drawn, &Vector::new())?,
            "{}: OpenCV could not write it",
            image.display()
        );
        let csv = write(
            &args.out.join(format!("{}_edge.csv", input.name)),
            &points_csv(&o),
        )?;
        let ply = write(
            &args.out.join(format!("{}_edge.ply", input.name)),
            &points_ply(&o),
        )?;
        total += o.points_camera.len();
        let depths: Vec<f64> = o.points_camera.iter().map(|p| p.z).collect();
        frames.push(json!({
            "name": input.name,
            "points": o.points_camera.len(),
            "dropped_pixels": o.dropped_pixels,
            "starts_at_border": o.starts_at_border,
            "ends_at_border": o.ends_at_border,
            "depth_m": if depths.is_empty() { Value::Null } else { json!({
                "min": depths.iter().copied().fold(f64::INFINITY, f64::min),
                "max": depths.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            })},
            "error": (!o.error.is_empty()).then_some(&o.error),
            "detect_seconds": o.detect_seconds,
            "image": image.display().to_string(),
            "csv": csv,
            "ply": ply,
        }));
    }
    let found = frames.iter().filter(|f| f["error"].is_null()).count();
    if args.json {
        println!(
            "{}",
            json!({
                "mode": method.name(),
                "frames": frames.len(),
                "frames_with_edge": found,
                "points": total,
                "results": frames,
            })
        );
    } else {
        for f in &frames {
            match f["error"].as_str() {
                None => println!(
                    "{}: {} edge points -> {}, {}, {}",
                    f["name"].as_str().unwrap_or_default(),
                    f["points"],
                    f["image"].as_str().unwrap_or_default(),
                    f["csv"].as_str().unwrap_or_default(),
                    f["ply"].as_str().unwrap_or_default()
                ),
                Some(e) => println!("{}: no edge ({e})", f["name"].as_str().unwrap_or_default()),
            }
        }
    }
    Ok(found > 0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use edgetrace_proto::v1::Pixel;

    #[test]
    fn csv_and_ply_hold_every_point() {
        let o = EdgeObservation {
            pixels: vec![Pixel { u: 3, v: 4 }, Pixel { u: 4, v: 4 }],
            points_camera: vec![
                Vec3 {
                    x: 0.1,
                    y: 0.2,
                    z: 1.0,
                },
                Vec3 {
                    x: 0.11,
                    y: 0.2,
                    z: 1.0,
                },
            ],
            ..Default::default()
        };
        let csv = points_csv(&o);
        assert_eq!(csv.lines().count(), 3);
        assert!(csv.contains("3,4,0.100000,0.200000,1.000000"));
        let ply = points_ply(&o);
        assert!(ply.contains("element vertex 2"));
        assert!(ply.trim_end().ends_with("0.110000 0.200000 1.000000"));
    }
}
