//! Deprojection across the frame (the paper's Fig. 13): a small square target is moved over an
//! 11 x 11 grid of ±500 mm at 1 m and at 0.6 m in front of a camera with lens distortion and D435
//! depth noise. In each frame the target is found (its pixels are the ones with depth), its
//! centre deprojected (brightness-weighted centroid, trimmed-mean depth) into the world, and compared
//! with the true centre. The paper found errors up to 50 mm, most under 20 mm.

use crate::plot::{self, GridCell};
use crate::rig::camera_looking;
use crate::{EvalOptions, Row};
use edgetrace_optics::{DistortionModel, Intrinsics};
use edgetrace_sim::{NoiseModel, RenderedFrame, render_noisy, target_scene};
use nalgebra::{Isometry3, Point3, Vector3};

/// Side of the square target, metres.
pub const TARGET_SIDE_M: f64 = 0.04;
/// Target error everywhere in view, millimetres.
pub const TARGET_MM: f64 = 2.0;
/// A target needs this many pixels to be located.
const MIN_PIXELS: usize = 20;
/// Pixels around the target's depth blob whose brightness counts towards its centroid.
const RIM_PX: usize = 2;
/// Camera height above the world origin, metres.
const CAMERA_HEIGHT_M: f64 = 0.6;

/// A D435-like colour camera with realistic lens distortion, so deprojection is exercised
/// through the inverse of a non-trivial model.
pub fn distorted_camera() -> Intrinsics {
    Intrinsics {
        model: DistortionModel::InverseBrownConrady,
        coeffs: [0.12, -0.25, 0.001, -0.0005, 0.1],
        ..Intrinsics::d435_848x480()
    }
}

/// Where the target's centre is, from one frame: the centroid of the target's image, weighted by
/// brightness so the anti-aliased rim gives sub-pixel precision, deprojected at the trimmed mean
/// depth of the target's pixels. `None` if too few pixels or the target touches the border.
pub fn locate_target(
    frame: &RenderedFrame,
    intrinsics: &Intrinsics,
    t_world_camera: &Isometry3<f64>,
) -> Option<Point3<f64>> {
    let (w, h) = (frame.width as usize, frame.height as usize);
    let (mut u0, mut u1, mut v0, mut v1) = (usize::MAX, 0, usize::MAX, 0);
    let mut depths = Vec::new();
    for (i, &d) in frame.depth_mm.iter().enumerate() {
        if d != 0 {
            let (u, v) = (i % w, i / w);
            (u0, u1, v0, v1) = (u0.min(u), u1.max(u), v0.min(v), v1.max(v));
            depths.push(d);
        }
    }
    if depths.len() < MIN_PIXELS
        || u0 < RIM_PX
        || v0 < RIM_PX
        || u1 + RIM_PX >= w
        || v1 + RIM_PX >= h
    {
        return None;
    }
    let (mut su, mut sv, mut sw) = (0.0, 0.0, 0.0);
    for v in v0 - RIM_PX..=v1 + RIM_PX {
        for u in u0 - RIM_PX..=u1 + RIM_PX {
            let i = 3 * (v * w + u);
            let weight: f64 = frame.color_rgb[i..i + 3].iter().map(|&c| c as f64).sum();
            su += weight * u as f64;
            sv += weight * v as f64;
            sw += weight;
        }
    }
    let point = intrinsics.deproject([su / sw, sv / sw], trimmed_mean(&mut depths) * 1e-3);
    Some(t_world_camera * point)
}

/// The mean of the middle half of the values: robust to outliers like a median, and not
/// limited to the 1 mm steps of the depth image.
fn trimmed_mean(values: &mut [u16]) -> f64 {
    values.sort_unstable();
    let quarter = values.len() / 4;
    let middle = &values[quarter..values.len() - quarter];
    middle.iter().map(|&v| v as f64).sum::<f64>() / middle.len() as f64
}

/// The error of every grid position at one distance.
pub fn measure_grid(
    distance_m: f64,
    offsets_m: &[f64],
    intrinsics: &Intrinsics,
    noise: &NoiseModel,
) -> Vec<GridCell> {
    let camera = camera_looking(Point3::new(0.0, 0.0, CAMERA_HEIGHT_M), Vector3::x());
    let mut cells = Vec::new();
    for (row, &vertical) in offsets_m.iter().rev().enumerate() {
        for (column, &lateral) in offsets_m.iter().rev().enumerate() {
            let centre = Point3::new(distance_m, lateral, CAMERA_HEIGHT_M + vertical);
            let scene = target_scene(centre, TARGET_SIDE_M);
            let seed = (row * offsets_m.len() + column) as u64;
            let frame = render_noisy(&scene, intrinsics, &camera, noise, seed);
            let error_mm =
                locate_target(&frame, intrinsics, &camera).map(|p| (p - centre).norm() * 1e3);
            cells.push(GridCell {
                lateral_mm: (lateral * 1e3).round() as i32,
                vertical_mm: (vertical * 1e3).round() as i32,
                error_mm,
            });
        }
    }
    cells
}

pub fn run(options: &EvalOptions, progress: &dyn Fn(&str)) -> anyhow::Result<Vec<Row>> {
    // ±500 mm: 11 x 11 as in the paper, 5 x 5 in the quick run.
    let n = if options.quick { 5 } else { 11 };
    let offsets: Vec<f64> = (0..n).map(|i| -0.5 + i as f64 / (n - 1) as f64).collect();
    let intrinsics = distorted_camera();
    let noise = NoiseModel::d435();
    let mut rows = Vec::new();
    for distance in [1.0, 0.6] {
        progress(&format!(
            "deprojection grid at {distance} m ({} positions)",
            offsets.len().pow(2)
        ));
        let cells = measure_grid(distance, &offsets, &intrinsics, &noise);
        let errors: Vec<f64> = cells.iter().filter_map(|c| c.error_mm).collect();
        let max = errors.iter().copied().fold(0.0, f64::max);
        let png = options
            .out
            .join(format!("deprojection-{:.0}mm.png", distance * 1e3));
        plot::heatmap(
            &cells,
            &format!("deprojection error at {distance} m (mm)"),
            &png,
        )?;
        rows.push(Row {
            experiment: format!("Deprojection across the frame at {distance} m (Fig. 13)"),
            paper: "≤ 50 mm, most ≤ 20 mm".into(),
            ours: format!(
                "max {max:.2} mm, mean {:.2} mm over {} of {} positions in view",
                errors.iter().sum::<f64>() / errors.len().max(1) as f64,
                errors.len(),
                cells.len()
            ),
            target: format!("≤ {TARGET_MM} mm everywhere in view"),
            pass: !errors.is_empty() && max <= TARGET_MM,
        });
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_centred_target_is_located_to_a_millimetre_without_noise() {
        let cells = measure_grid(1.0, &[0.0], &distorted_camera(), &NoiseModel::none());
        let error = cells[0].error_mm.expect("target in view");
        assert!(error < 1.0, "{error} mm");
    }

    #[test]
    fn trimmed_mean_ignores_the_outer_quarters() {
        let mut v = [1000, 1001, 999, 1000, 5000, 0, 1000, 1000];
        assert_eq!(trimmed_mean(&mut v), 1000.0);
    }

    #[test]
    fn a_target_outside_the_view_is_reported_as_such() {
        let cells = measure_grid(0.6, &[0.5], &distorted_camera(), &NoiseModel::none());
        assert_eq!(
            cells[0].error_mm, None,
            "0.5 m up at 0.6 m is outside the 58 degree view"
        );
    }
}
