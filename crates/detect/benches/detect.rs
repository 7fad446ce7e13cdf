//! Per-frame cost of `detect_acute` and `detect_obtuse` on one core: simulated
//! aerostructure-600 frames at 640x480, 848x480 and 1280x720, and the real D435 office frame
//! (640x480) when its data directory is present. And the detector's auto-Canny (grey, blur,
//! median, Canny) against the same steps in OpenCV, which it replaced.

use std::path::PathBuf;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use edgetrace_detect::{
    AutoCanny, DetectError, DetectorConfig, ImageView, ObtuseConfig, auto_canny_thresholds,
    detect_acute, detect_obtuse,
};
use edgetrace_optics::{DistortionModel, Intrinsics};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use opencv::core::{self, Mat, Size, Vec3b};
use opencv::prelude::*;
use opencv::{imgcodecs, imgproc};

/// An owned frame and its intrinsics.
struct Owned {
    name: String,
    intrinsics: Intrinsics,
    color: Vec<u8>,
    depth: Vec<u16>,
    scale: f64,
}

impl Owned {
    fn view(&self) -> ImageView<'_> {
        ImageView {
            width: self.intrinsics.width,
            height: self.intrinsics.height,
            color_rgb: &self.color,
            depth: &self.depth,
            depth_scale_m: self.scale,
        }
    }
}

/// Camera at (0.30, 0.15, 0.17) looking along world +x at the panel's top edge: optical z =
/// world +x, optical x = world -y, optical y = world -z.
fn camera_pose() -> Isometry3<f64> {
    let r = Matrix3::from_columns(&[-Vector3::y(), -Vector3::z(), Vector3::x()]);
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Isometry3::from_parts(Translation3::new(0.30, 0.15, 0.17), rotation)
}

fn simulated(w: u32, h: u32) -> Owned {
    let scene = edgetrace_sim::scene_by_name("aerostructure-600").expect("known scene");
    let intrinsics = Intrinsics::d435_at(w, h);
    let frame = edgetrace_sim::render(&scene, &intrinsics, &camera_pose());
    Owned {
        name: format!("sim {w}x{h}"),
        intrinsics,
        color: frame.color_rgb,
        depth: frame.depth_mm,
        scale: 0.001,
    }
}

fn real() -> Option<Owned> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/realsense-d435-office");
    if !dir.join("color_000.png").exists() {
        println!(
            "skipping the real D435 frame: not found at {}",
            dir.display()
        );
        return None;
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("intrinsics.json")).ok()?).ok()?;
    let c = &json["streams"]["color"];
    let f = |k: &str| c[k].as_f64();
    let coeffs: Vec<f64> = c["coeffs"]
        .as_array()?
        .iter()
        .filter_map(|x| x.as_f64())
        .collect();
    let intrinsics = Intrinsics {
        width: c["width"].as_u64()? as u32,
        height: c["height"].as_u64()? as u32,
        fx: f("fx")?,
        fy: f("fy")?,
        ppx: f("ppx")?,
        ppy: f("ppy")?,
        model: DistortionModel::BrownConrady,
        coeffs: coeffs.try_into().ok()?,
    };
    let read =
        |name: &str| imgcodecs::imread(dir.join(name).to_str()?, imgcodecs::IMREAD_UNCHANGED).ok();
    let bgr = read("color_000.png")?;
    let mut rgb = Mat::default();
    imgproc::cvt_color(&bgr, &mut rgb, imgproc::COLOR_BGR2RGB, 0).ok()?;
    let depth = read("depth_000.png")?;
    Some(Owned {
        name: "real D435 640x480".into(),
        intrinsics,
        color: rgb.data_bytes().ok()?.to_vec(),
        depth: depth.data_typed::<u16>().ok()?.to_vec(),
        scale: json["depth_scale_m_per_unit"].as_f64()?,
    })
}

/// OpenCV's grey, 3x3 Gaussian blur, median (from a histogram) and Canny: what the detector
/// ran before its own auto-Canny.
fn opencv_auto_canny(frame: &Owned, grey: &mut Mat, blurred: &mut Mat, edges: &mut Mat) {
    let (w, h) = (
        frame.intrinsics.width as i32,
        frame.intrinsics.height as i32,
    );
    let color = Mat::new_rows_cols_with_bytes::<Vec3b>(h, w, &frame.color).expect("frame");
    imgproc::cvt_color(&color, grey, imgproc::COLOR_RGB2GRAY, 0).expect("grey");
    imgproc::gaussian_blur(
        grey,
        blurred,
        Size::new(3, 3),
        0.0,
        0.0,
        core::BORDER_DEFAULT,
    )
    .expect("blur");
    let mut hist = [0usize; 256];
    for &v in blurred.data_bytes().expect("bytes") {
        hist[v as usize] += 1;
    }
    let half = (w * h) as usize / 2;
    let median = hist
        .iter()
        .scan(0, |seen, &n| {
            *seen += n;
            Some(*seen)
        })
        .position(|seen| seen > half)
        .unwrap_or(255);
    let (lo, hi) = auto_canny_thresholds(median as f64, 0.33);
    imgproc::canny(blurred, edges, lo, hi, 3, false).expect("canny");
}

fn bench(c: &mut Criterion) {
    // One core: the figure of merit is per-frame throughput on a single core.
    opencv::core::set_num_threads(1).expect("OpenCV threads");
    let mut frames: Vec<Owned> = [(640, 480), (848, 480), (1280, 720)]
        .into_iter()
        .map(|(w, h)| simulated(w, h))
        .collect();
    frames.extend(real());
    let acute = DetectorConfig::default();
    let silhouette = DetectorConfig {
        silhouette_only: true,
        ..Default::default()
    };
    let obtuse = ObtuseConfig::default();
    let mut group = c.benchmark_group("detect");
    group.throughput(Throughput::Elements(1));
    for frame in &frames {
        let view = frame.view();
        let k = &frame.intrinsics;
        let outcome = |r: Result<usize, DetectError>| {
            r.map_or_else(|e| e.to_string(), |n| format!("{n} points"))
        };
        println!(
            "{}: acute {}, silhouette {}, obtuse {}",
            frame.name,
            outcome(detect_acute(&view, k, &acute).map(|e| e.pixels.len())),
            outcome(detect_acute(&view, k, &silhouette).map(|e| e.pixels.len())),
            outcome(detect_obtuse(&view, k, &obtuse).map(|e| e.pixels.len())),
        );
        group.bench_function(format!("acute/{}", frame.name), |b| {
            b.iter(|| detect_acute(&view, k, &acute))
        });
        group.bench_function(format!("acute-silhouette/{}", frame.name), |b| {
            b.iter(|| detect_acute(&view, k, &silhouette))
        });
        group.bench_function(format!("obtuse/{}", frame.name), |b| {
            b.iter(|| detect_obtuse(&view, k, &obtuse))
        });
    }
    group.finish();
    let mut group = c.benchmark_group("auto-canny");
    group.throughput(Throughput::Elements(1));
    let mut ours = AutoCanny::default();
    let (mut grey, mut blurred, mut edges) = (Mat::default(), Mat::default(), Mat::default());
    for frame in &frames {
        let view = frame.view();
        group.bench_function(format!("edgetrace/{}", frame.name), |b| {
            b.iter(|| ours.detect(&view, &acute).map(|e| e.thresholds))
        });
        group.bench_function(format!("opencv/{}", frame.name), |b| {
            b.iter(|| opencv_auto_canny(frame, &mut grey, &mut blurred, &mut edges))
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
