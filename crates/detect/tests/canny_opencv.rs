//! The detector's own auto-Canny against OpenCV's (`cvtColor`, `GaussianBlur`, the median,
//! `Canny`), which it replaced on the hot path: on the real D435 frame and simulated scenes
//! (with and without colour noise), at least 99 % of either map's edge pixels must have an
//! edge pixel of the other within 1 px, and the thresholds must be OpenCV's.

use std::path::PathBuf;

use edgetrace_detect::{AutoCanny, DetectorConfig, ImageView, auto_canny_thresholds};
use edgetrace_optics::Intrinsics;
use edgetrace_sim::{ColorNoise, NoiseModel};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use opencv::core::{self, Mat, Size, Vec3b};
use opencv::prelude::*;
use opencv::{imgcodecs, imgproc};

/// An owned RGB frame.
struct Frame {
    name: String,
    width: u32,
    height: u32,
    rgb: Vec<u8>,
    depth: Vec<u16>,
}

impl Frame {
    fn view(&self) -> ImageView<'_> {
        ImageView {
            width: self.width,
            height: self.height,
            color_rgb: &self.rgb,
            depth: &self.depth,
            depth_scale_m: 0.001,
        }
    }
}

fn real_frame() -> Option<Frame> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/realsense-d435-office");
    let path = dir.join("color_000.png");
    if !path.exists() {
        println!(
            "skipping the real D435 frame: not found at {}",
            dir.display()
        );
        return None;
    }
    let bgr = imgcodecs::imread(path.to_str()?, imgcodecs::IMREAD_COLOR).ok()?;
    let mut rgb = Mat::default();
    imgproc::cvt_color(&bgr, &mut rgb, imgproc::COLOR_BGR2RGB, 0).ok()?;
    let (width, height) = (rgb.cols() as u32, rgb.rows() as u32);
    Some(Frame {
        name: "real D435".into(),
        width,
        height,
        rgb: rgb.data_bytes().ok()?.to_vec(),
        depth: vec![0; (width * height) as usize],
    })
}

/// A scene from 0.10 m in front of the aerostructure's top edge (the detector bench's view)
/// or from farther back for the others, with or without the D435's colour noise.
fn simulated(scene: &str, width: u32, height: u32, noisy: bool) -> Frame {
    let r = Matrix3::from_columns(&[-Vector3::y(), -Vector3::z(), Vector3::x()]);
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let x = if scene == "aerostructure-600" {
        0.30
    } else {
        -0.2
    };
    let pose = Isometry3::from_parts(Translation3::new(x, 0.15, 0.17), rotation);
    let intrinsics = Intrinsics::d435_at(width, height);
    let noise = if noisy {
        NoiseModel::d435().with_color_noise(ColorNoise::d435_rgb())
    } else {
        NoiseModel::none()
    };
    let scene_model = edgetrace_sim::scene_by_name(scene).expect("known scene");
    let frame = edgetrace_sim::render_noisy(&scene_model, &intrinsics, &pose, &noise, 7);
    Frame {
        name: format!(
            "{scene} {width}x{height}{}",
            if noisy { " noisy" } else { "" }
        ),
        width,
        height,
        rgb: frame.color_rgb,
        depth: frame.depth_mm,
    }
}

/// OpenCV's auto-Canny: the edge map and the thresholds.
fn opencv_auto_canny(frame: &Frame, kernel: i32, sigma: f64) -> (Vec<u8>, (f64, f64)) {
    let color =
        Mat::new_rows_cols_with_bytes::<Vec3b>(frame.height as i32, frame.width as i32, &frame.rgb)
            .unwrap();
    let mut grey = Mat::default();
    imgproc::cvt_color(&color, &mut grey, imgproc::COLOR_RGB2GRAY, 0).unwrap();
    let mut blurred = Mat::default();
    imgproc::gaussian_blur(
        &grey,
        &mut blurred,
        Size::new(kernel, kernel),
        0.0,
        0.0,
        core::BORDER_DEFAULT,
    )
    .unwrap();
    let mut sorted = blurred.data_bytes().unwrap().to_vec();
    sorted.sort_unstable();
    let n = sorted.len();
    let median = (f64::from(sorted[(n - 1) / 2]) + f64::from(sorted[n / 2])) / 2.0;
    let thresholds = auto_canny_thresholds(median, sigma);
    let mut edges = Mat::default();
    imgproc::canny(&blurred, &mut edges, thresholds.0, thresholds.1, 3, false).unwrap();
    (edges.data_bytes().unwrap().to_vec(), thresholds)
}

/// The fraction of `a`'s edge pixels with an edge pixel of `b` within 1 px (8-neighbourhood);
/// 1 when `a` has none.
fn within_one_px(a: &[u8], b: &[u8], w: usize, h: usize) -> f64 {
    let (mut edges, mut matched) = (0usize, 0usize);
    for y in 0..h {
        for x in 0..w {
            if a[y * w + x] == 0 {
                continue;
            }
            edges += 1;
            let near = (y.saturating_sub(1)..=(y + 1).min(h - 1))
                .any(|v| (x.saturating_sub(1)..=(x + 1).min(w - 1)).any(|u| b[v * w + u] != 0));
            matched += usize::from(near);
        }
    }
    if edges == 0 {
        1.0
    } else {
        matched as f64 / edges as f64
    }
}

#[test]
fn edges_agree_with_opencv_within_one_pixel() {
    opencv::core::set_num_threads(1).unwrap();
    let mut frames = vec![
        simulated("aerostructure-600", 848, 480, false),
        simulated("aerostructure-600", 848, 480, true),
        simulated("box-1000x500x300", 640, 480, true),
        simulated("cuboid-cylinder", 1280, 720, false),
    ];
    frames.extend(real_frame());
    let mut ours = AutoCanny::default();
    for frame in &frames {
        let (w, h) = (frame.width as usize, frame.height as usize);
        for kernel in [0, 3, 5, 9] {
            let cfg = DetectorConfig {
                blur_kernel: kernel,
                ..Default::default()
            };
            let (expected, expected_thresholds) =
                opencv_auto_canny(frame, kernel.max(1), cfg.canny_sigma);
            let got = ours.detect(&frame.view(), &cfg).unwrap();
            let count = |m: &[u8]| m.iter().filter(|&&e| e != 0).count();
            let identical = got
                .edges
                .iter()
                .zip(&expected)
                .filter(|&(&a, &b)| a != 0 && b != 0)
                .count();
            let (ours_near, theirs_near) = (
                within_one_px(got.edges, &expected, w, h),
                within_one_px(&expected, got.edges, w, h),
            );
            println!(
                "{} kernel {kernel}: {} edge pixels (OpenCV {}), {identical} identical, \
                 {:.4} / {:.4} within 1 px, thresholds {:?} (OpenCV {:?})",
                frame.name,
                count(got.edges),
                count(&expected),
                ours_near,
                theirs_near,
                got.thresholds,
                expected_thresholds
            );
            if kernel == 3 {
                // The default blur: every frame here has edges, so agreement is not vacuous.
                assert!(
                    count(&expected) > 0,
                    "{}: OpenCV finds no edges",
                    frame.name
                );
            }
            assert!(
                ours_near >= 0.99 && theirs_near >= 0.99,
                "{} kernel {kernel}: {ours_near:.4} of ours and {theirs_near:.4} of OpenCV's \
                 edge pixels have a match within 1 px",
                frame.name
            );
            let (lo, hi) = got.thresholds;
            let (elo, ehi) = expected_thresholds;
            // Kernels of up to 7 taps are OpenCV's exactly, and so is the median; wider ones
            // are quantised separately and may move the median by a grey level.
            let tolerance = if kernel <= 7 { 1e-9 } else { 1.5 };
            assert!(
                (lo - elo).abs() <= tolerance && (hi - ehi).abs() <= tolerance,
                "{} kernel {kernel}: thresholds {:?}, OpenCV {:?}",
                frame.name,
                got.thresholds,
                expected_thresholds
            );
        }
    }
}
