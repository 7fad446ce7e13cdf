//! The simulator's stereo depth model (`NoiseModel::d435_stereo()`) against a real D435: the
//! statistics of `edgetrace_sim::depth_stats` on the two real depth frames of the shared data
//! folder (`realsense-d435-office`, beside the clone as `../shared`) and on two frames rendered
//! with the model from an office-like scene (`edgetrace_sim::office`) through the real frames'
//! intrinsics. Prints the comparison table and fails when a compared statistic differs by more
//! than 30 % between the two.
//!
//! Run with `cargo test --release -p edgetrace --test d435_depth_stats -- --nocapture`.
//!
//! Two frames of one static scene settle the temporal noise, its correlation, the disparity
//! levels, the bands at steps and the fill, but not everything:
//! * the bow: its RMS over the back wall is compared, but which part of it repeats from frame
//!   to frame (the correlation of two frames' block residuals) and its extremes rest on one
//!   pair of frames and a few dozen blocks, so they are printed, not compared. A few dozen
//!   frames of the same wall (and of a second wall, or the same one after a restart) would
//!   separate the camera's fixed bow from the per-frame part and settle both;
//! * the level spacing near 0.6 m is below the 1 mm output step, so it is printed only;
//! * the shadow band's widths depend on the scene's depth steps, which the simulated office
//!   only resembles; the ratio to the geometric shadow is the scene-independent figure, and
//!   more scenes (steps at other depths) would settle its spread.

use std::path::{Path, PathBuf};

use edgetrace_camera::replay::load_depth_png;
use edgetrace_optics::{DistortionModel, Intrinsics};
use edgetrace_sim::depth_stats::{
    DepthImage, Region, fill, level_spacing_mm, noise_correlation, plane_bow, step_crossings,
    step_stats, temporal_sigma_mm,
};
use edgetrace_sim::office::{office_camera, office_scene};
use edgetrace_sim::{NoiseModel, render_noisy};

/// Largest accepted relative difference between real and simulated statistics.
const TOLERANCE: f64 = 0.30;
/// The D435's stereo baseline (m).
const BASELINE_M: f64 = 0.050;
/// Depth bins (m) of the temporal noise.
const SIGMA_BINS: [(f64, f64); 4] = [(0.40, 0.46), (0.56, 0.64), (0.78, 0.90), (1.6, 1.8)];
/// The back wall in both images (pixels, depth range m) for its bow.
const WALL: Region = Region {
    u0: 40,
    u1: 232,
    v0: 0,
    v1: 352,
};
const WALL_DEPTH_M: (f64, f64) = (1.5, 2.0);

/// The real recording's folder; fails the test saying where it was looked for.
fn office_data() -> PathBuf {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/realsense-d435-office");
    assert!(
        dir.join("depth_000.png").is_file(),
        "the real D435 frames are missing: no depth_000.png in {} (the shared data folder must \
         sit beside the clone as ../shared)",
        dir.display()
    );
    dir
}

/// The depth stream's intrinsics from `intrinsics.json`.
fn depth_intrinsics(dir: &Path) -> Intrinsics {
    let text = std::fs::read_to_string(dir.join("intrinsics.json")).unwrap();
    let json: serde_json::Value = serde_json::from_str(&text).unwrap();
    let depth = &json["streams"]["depth"];
    let number = |key: &str| {
        depth[key]
            .as_f64()
            .unwrap_or_else(|| panic!("no depth {key}"))
    };
    Intrinsics {
        width: number("width") as u32,
        height: number("height") as u32,
        fx: number("fx"),
        fy: number("fy"),
        ppx: number("ppx"),
        ppy: number("ppy"),
        model: DistortionModel::None,
        coeffs: [0.0; 5],
    }
}

/// One statistic: its name, its value on the real and the simulated frames, and whether it
/// is compared (false: printed only, see the module comment).
struct Row {
    name: String,
    real: Option<f64>,
    sim: Option<f64>,
    compared: bool,
}

fn row(name: impl Into<String>, real: Option<f64>, sim: Option<f64>, compared: bool) -> Row {
    Row {
        name: name.into(),
        real,
        sim,
        compared,
    }
}

/// One figure read off the step statistics.
type StepFigure = fn(&edgetrace_sim::depth_stats::StepStats) -> f64;

/// Every statistic of the table for two frames (`fx` in pixels).
fn statistics(a: &DepthImage, b: &DepthImage, fx: f64) -> Vec<(String, Option<f64>, bool)> {
    let mut out = Vec::new();
    for (lo, hi) in SIGMA_BINS {
        out.push((
            format!("temporal σ {lo:.2}-{hi:.2} m (mm)"),
            temporal_sigma_mm(a, b, lo, hi),
            true,
        ));
    }
    let correlation = noise_correlation(a, b, 0.8, 2.0, 40);
    out.push((
        "1/e length along rows (px)".into(),
        correlation.map(|c| c.row_length_px),
        true,
    ));
    out.push((
        "1/e length along columns (px)".into(),
        correlation.map(|c| c.column_length_px),
        true,
    ));
    out.push((
        "lag-1 autocorrelation, rows".into(),
        correlation.map(|c| c.row_lag1),
        true,
    ));
    out.push((
        "lag-1 autocorrelation, columns".into(),
        correlation.map(|c| c.column_lag1),
        true,
    ));
    for (lo, hi, compared) in [(1.7, 1.8, true), (1.35, 1.45, true), (0.55, 0.65, false)] {
        out.push((
            format!("depth level spacing {lo:.2}-{hi:.2} m (mm)"),
            level_spacing_mm(&[*a, *b], lo, hi),
            compared,
        ));
    }
    let steps = step_stats(&step_crossings(a, fx * BASELINE_M));
    let step_rows: [(&str, StepFigure); 6] = [
        ("shadow band, median (px)", |s| s.shadow_median_px),
        ("shadow band, 90th percentile (px)", |s| s.shadow_p90_px),
        ("shadow band / geometric shadow", |s| s.shadow_ratio),
        ("other side band, median (px)", |s| s.other_median_px),
        ("crossings with mixed pixels", |s| s.mixed_fraction),
        ("mixed pixels where any (px)", |s| s.mixed_mean_px),
    ];
    for (name, get) in step_rows {
        out.push((name.into(), steps.as_ref().map(get), true));
    }
    let fills = [fill(a), fill(b)];
    out.push((
        "valid fraction".into(),
        Some(fills.iter().map(|f| f.valid_fraction).sum::<f64>() / 2.0),
        true,
    ));
    out.push((
        "left border band (px)".into(),
        Some(fills.iter().map(|f| f.left_border_px).sum::<f64>() / 2.0),
        true,
    ));
    let bow = plane_bow(a, b, WALL, WALL_DEPTH_M.0, WALL_DEPTH_M.1, 32);
    out.push(("back wall bow RMS (mm)".into(), bow.map(|b| b.rms_mm), true));
    out.push((
        "back wall bow min (mm)".into(),
        bow.map(|b| b.min_mm),
        false,
    ));
    out.push((
        "back wall bow max (mm)".into(),
        bow.map(|b| b.max_mm),
        false,
    ));
    out.push((
        "bow repeating frame to frame".into(),
        bow.map(|b| b.repeat_fraction),
        false,
    ));
    out
}

/// The first two frames as images.
fn pair(width: usize, frames: &[Vec<u16>]) -> (DepthImage<'_>, DepthImage<'_>) {
    (
        DepthImage::new(width, &frames[0]),
        DepthImage::new(width, &frames[1]),
    )
}

#[test]
fn simulated_d435_depth_has_the_real_d435_statistics() {
    let dir = office_data();
    let k = depth_intrinsics(&dir);
    let width = k.width as usize;
    let real: Vec<Vec<u16>> = ["depth_000.png", "depth_001.png"]
        .iter()
        .map(|name| load_depth_png(&dir.join(name), &k).unwrap())
        .collect();
    let model = NoiseModel::d435_stereo();
    let (scene, pose) = (office_scene(), office_camera());
    let sim: Vec<Vec<u16>> = [1, 2]
        .iter()
        .map(|&seed| render_noisy(&scene, &k, &pose, &model, seed).depth_mm)
        .collect();
    let (ra, rb) = pair(width, &real);
    let (sa, sb) = pair(width, &sim);
    let rows: Vec<Row> = statistics(&ra, &rb, k.fx)
        .into_iter()
        .zip(statistics(&sa, &sb, k.fx))
        .map(|((name, real, compared), (_, sim, _))| row(name, real, sim, compared))
        .collect();

    let show = |x: Option<f64>| x.map_or_else(|| "-".to_owned(), |x| format!("{x:.3}"));
    println!(
        "{:<40} {:>10} {:>10} {:>8}",
        "statistic", "real", "sim", "sim/real"
    );
    let mut failures = Vec::new();
    for r in &rows {
        let ratio = r.real.zip(r.sim).map(|(real, sim)| sim / real);
        let mark = if r.compared { "" } else { "  (not compared)" };
        println!(
            "{:<40} {:>10} {:>10} {:>8}{mark}",
            r.name,
            show(r.real),
            show(r.sim),
            show(ratio)
        );
        if !r.compared {
            continue;
        }
        match ratio {
            Some(q) if (q - 1.0).abs() <= TOLERANCE => {}
            _ => failures.push(r.name.clone()),
        }
    }
    assert!(
        failures.is_empty(),
        "statistics more than {:.0} % apart (or missing): {failures:?}",
        TOLERANCE * 100.0
    );
}
