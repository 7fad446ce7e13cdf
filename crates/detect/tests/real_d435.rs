//! `detect_acute` on a real D435 recording (librealsense test data), as a smoke test.
//!
//! Depth and colour there are not aligned; the colour intrinsics and the depth image as-is are
//! used only to check that the detector runs on real data and returns a plausible polyline.

use std::path::PathBuf;

use edgetrace_detect::{DetectorConfig, ImageView, detect_acute};
use edgetrace_optics::{DistortionModel, Intrinsics};
use opencv::core::{CV_8UC3, CV_16UC1, Mat};
use opencv::prelude::*;
use opencv::{imgcodecs, imgproc};

fn data_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/realsense-d435-office")
}

fn color_intrinsics(json: &serde_json::Value) -> Intrinsics {
    let c = &json["streams"]["color"];
    let f = |k: &str| c[k].as_f64().unwrap();
    let coeffs: Vec<f64> = c["coeffs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert_eq!(c["model"], "distortion.brown_conrady");
    Intrinsics {
        width: c["width"].as_u64().unwrap() as u32,
        height: c["height"].as_u64().unwrap() as u32,
        fx: f("fx"),
        fy: f("fy"),
        ppx: f("ppx"),
        ppy: f("ppy"),
        model: DistortionModel::BrownConrady,
        coeffs: coeffs.try_into().unwrap(),
    }
}

#[test]
fn runs_on_the_real_recording() {
    let dir = data_dir();
    if !dir.join("color_000.png").exists() {
        println!("skipping: real D435 data not found at {}", dir.display());
        return;
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("intrinsics.json")).unwrap())
            .unwrap();
    let intr = color_intrinsics(&json);
    let scale = json["depth_scale_m_per_unit"].as_f64().unwrap();

    let read = |name: &str| {
        imgcodecs::imread(
            dir.join(name).to_str().unwrap(),
            imgcodecs::IMREAD_UNCHANGED,
        )
        .unwrap()
    };
    let bgr = read("color_000.png");
    assert_eq!(bgr.typ(), CV_8UC3);
    let mut rgb = Mat::default();
    imgproc::cvt_color(&bgr, &mut rgb, imgproc::COLOR_BGR2RGB, 0).unwrap();
    let depth = read("depth_000.png");
    assert_eq!(depth.typ(), CV_16UC1);
    assert_eq!((rgb.cols(), rgb.rows()), (depth.cols(), depth.rows()));

    let view = ImageView {
        width: rgb.cols() as u32,
        height: rgb.rows() as u32,
        color_rgb: rgb.data_bytes().unwrap(),
        depth: depth.data_typed::<u16>().unwrap(),
        depth_scale_m: scale,
    };
    let cfg = DetectorConfig::default();
    let edge = detect_acute(&view, &intr, &cfg).unwrap();
    println!(
        "real D435: {} pixels ({} dropped), thresholds {:?}, first {:?} last {:?}, borders {} {}",
        edge.pixels.len(),
        edge.dropped_pixels,
        edge.canny_thresholds,
        edge.pixels.first(),
        edge.pixels.last(),
        edge.starts_at_border,
        edge.ends_at_border
    );
    assert!(edge.pixels.len() + edge.dropped_pixels >= cfg.min_edge_pixels);
    assert_eq!(edge.pixels.len(), edge.points_camera.len());
    let (lo, hi) = edge.canny_thresholds;
    assert!(0.0 < lo && lo < hi && hi <= 255.0);
    for (px, p) in edge.pixels.iter().zip(&edge.points_camera) {
        assert!(px[0] < view.width && px[1] < view.height);
        // An office scene: points between 0.1 m and 20 m in front of the camera.
        assert!(p.z > 0.1 && p.z < 20.0, "{p:?}");
    }
    // The polyline is 8-connected apart from bridged gaps of at most 2 px (3 px steps),
    // before dropping depth-less pixels; after dropping, consecutive pixels still advance.
    for w in edge.pixels.windows(2) {
        assert_ne!(w[0], w[1]);
    }
}
