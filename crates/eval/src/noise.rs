//! Noise robustness (the paper's Table 2, Figs. 14–16): the 1 m aerostructure seen with Gaussian
//! colour noise at 16 levels (mean {0, 4, 8, 18} x variance {0.3, 6, 20, 50}) on top of D435 depth
//! noise, the detected edge compared with the true edge. The paper's error grew to 40 mm and the
//! detection failed at the highest variance.
//!
//! What edgetrace does about it: several frames of the still camera are fused (mean colour,
//! median depth), the colour noise left is measured and the detector's smoothing matched to it,
//! and the depth gate keeps background edges out.

use crate::fusion::{colour_noise_sigma, fuse};
use crate::rig::camera_looking;
use crate::{EvalOptions, Row, plot};
use edgetrace_detect::{DetectorConfig, detect_acute};
use edgetrace_optics::Intrinsics;
use edgetrace_sim::{NoiseModel, Scene, render_noisy, scene_by_name};
use nalgebra::{Point3, Vector3};

/// The paper's Table 2: experiment number = 4 * variance row + mean column + 1.
pub const MEANS: [f64; 4] = [0.0, 4.0, 8.0, 18.0];
pub const VARIANCES: [f64; 4] = [0.3, 6.0, 20.0, 50.0];
/// Target RMS at every level, millimetres.
pub const TARGET_RMS_MM: f64 = 5.0;
/// The detected edge must cover this fraction of the true edge (within 5 mm).
pub const TARGET_COVERAGE: f64 = 0.9;
/// Frames fused per observation.
pub const FRAMES: usize = 8;

/// How one noise level went.
#[derive(Debug, Clone, PartialEq)]
pub struct LevelResult {
    pub experiment: usize,
    pub mean: f64,
    pub variance: f64,
    /// `None` when no edge was found.
    pub accuracy: Option<edgetrace_accuracy::Accuracy>,
    pub blur_kernel: i32,
}

/// Gaussian blur kernel matched to the measured noise: none for a clean image, wider as the
/// noise grows so Canny's thresholds (from the median) stay above the noise gradients.
pub fn blur_for_sigma(sigma: f64) -> i32 {
    match sigma {
        s if s < 0.8 => 3,
        s if s < 2.0 => 5,
        s if s < 4.0 => 7,
        _ => 9,
    }
}

/// The camera of the experiment: 0.75 m in front of the face, so the whole 1 m edge is in view.
fn camera() -> nalgebra::Isometry3<f64> {
    camera_looking(Point3::new(-0.25, 0.0, 0.15), Vector3::x())
}

/// Detects the edge at one noise level and scores it against the truth.
pub fn measure(scene: &Scene, mean: f64, variance: f64, seed: u64) -> anyhow::Result<LevelResult> {
    let intrinsics = Intrinsics::d435_848x480();
    let pose = camera();
    let noise = NoiseModel::d435().with_color(mean, variance);
    let frames: Vec<_> = (0..FRAMES as u64)
        .map(|i| render_noisy(scene, &intrinsics, &pose, &noise, seed * 1000 + i))
        .collect();
    let sigma = colour_noise_sigma(&frames[0], &frames[1]) / (FRAMES as f64).sqrt();
    let fused = fuse(&frames);
    let config = DetectorConfig {
        blur_kernel: blur_for_sigma(sigma),
        ..DetectorConfig::default()
    };
    let view = crate::rig::view(&fused);
    let truth = scene
        .ground_truth()
        .ok_or_else(|| anyhow::anyhow!("{} has no ground truth", scene.name()))?;
    let accuracy = match detect_acute(&view, &intrinsics, &config) {
        Ok(edge) => {
            let world: Vec<Point3<f64>> = edge.points_camera.iter().map(|p| pose * p).collect();
            let smoothed = edgetrace_planning::path::smooth(&world, 4);
            Some(edgetrace_accuracy::accuracy(&smoothed, truth, 0.005)?)
        }
        Err(_) => None,
    };
    Ok(LevelResult {
        experiment: 0,
        mean,
        variance,
        accuracy,
        blur_kernel: config.blur_kernel,
    })
}

pub fn run(options: &EvalOptions, progress: &dyn Fn(&str)) -> anyhow::Result<Vec<Row>> {
    let scene = scene_by_name("aerostructure-1000")?;
    let levels: Vec<(usize, f64, f64)> = VARIANCES
        .iter()
        .enumerate()
        .flat_map(|(r, &v)| {
            MEANS
                .iter()
                .enumerate()
                .map(move |(c, &m)| (4 * r + c + 1, m, v))
        })
        .filter(|(n, _, _)| !options.quick || [1, 16].contains(n))
        .collect();
    let mut results = Vec::new();
    for (n, mean, variance) in levels {
        progress(&format!(
            "noise experiment {n} of 16: mean {mean}, variance {variance}"
        ));
        let mut result = measure(&scene, mean, variance, n as u64)?;
        result.experiment = n;
        results.push(result);
    }
    let bars: Vec<(usize, Option<f64>)> = results
        .iter()
        .map(|r| (r.experiment, r.accuracy.map(|a| a.rms_mm)))
        .collect();
    plot::noise_bars(&bars, &options.out.join("noise.png"))?;
    let ok = |r: &LevelResult| {
        r.accuracy
            .is_some_and(|a| a.rms_mm <= TARGET_RMS_MM && a.coverage >= TARGET_COVERAGE)
    };
    let worst = results
        .iter()
        .filter_map(|r| r.accuracy.map(|a| a.rms_mm))
        .fold(0.0, f64::max);
    let failed: Vec<String> = results
        .iter()
        .filter(|r| !ok(r))
        .map(|r| r.experiment.to_string())
        .collect();
    Ok(vec![Row {
        experiment: format!(
            "Noise robustness, {} of 16 levels (Table 2, Figs. 14–16)",
            results.len()
        ),
        paper: "up to 40 mm; failed at the highest variance".into(),
        ours: format!(
            "{} of {} succeed, worst RMS {worst:.2} mm{}",
            results.len() - failed.len(),
            results.len(),
            if failed.is_empty() {
                String::new()
            } else {
                format!(" (failed: {})", failed.join(", "))
            }
        ),
        target: format!("all succeed, RMS ≤ {TARGET_RMS_MM} mm, coverage ≥ {TARGET_COVERAGE}"),
        pass: failed.is_empty(),
    }])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blur_grows_with_noise() {
        assert_eq!(blur_for_sigma(0.1), 3);
        assert!(blur_for_sigma(1.0) < blur_for_sigma(3.0));
        assert_eq!(blur_for_sigma(10.0), 9);
    }
}
