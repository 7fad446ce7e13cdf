//! Acute detection robustness (section 4.2.1): the 1 x 0.5 m workpiece, here a 0.3 m deep box
//! ("box-1000x500x300"), seen from ten placements 0.6 m ± 0.1 m away, left to right across the
//! frame, with D435 depth noise. A placement passes when (a) the outline is found: at least
//! 90 % of the detected points lie within 5 mm of the box's top outline and the detected
//! polyline covers at least 90 % of the outline in view, and (b) the right first
//! pixel is found: the polyline starts within 3 px of where that outline starts in view. Both
//! checks come from the geometry, not from the detector. The paper got 8 of 10; its two misses
//! were placements where a second face was in view.
//!
//! The camera stands below the box's top (z = 0.35 m against 0.5 m), so the top face is never
//! seen. The top outline is then the front top edge and, for placements beyond an end of the
//! box, the top edge of the side face in view: the silhouette, which is what the issue asks to
//! be found (not the crease between the front and a side face). The workpiece moving is done by
//! moving the camera instead.
//!
//! The detector runs with `silhouette_only`: occluding depth boundaries are added to the colour
//! edges (the outline is found even where a side face is as dark as the wall behind it) and
//! colour edges away from a depth boundary are dropped (a crease between two visible faces,
//! having no depth jump, is never taken for the outline). Its corner angle is 45° instead of
//! 55°: where the outline reaches a side face's far end it turns down that face's back edge by
//! only 50–60° in the image, and 55° let the trace run on round it.

use crate::rig::camera_looking;
use crate::{EvalOptions, Row, plot};
use edgetrace_accuracy::distance_to_polyline;
use edgetrace_detect::{DetectorConfig, detect_acute};
use edgetrace_optics::Intrinsics;
use edgetrace_sim::{NoiseModel, render_noisy, scene_by_name};
use nalgebra::{Isometry3, Point3, Vector3};
use plotters::prelude::*;
use std::path::Path;

/// The scene: the 1 x 0.5 m workpiece as a box whose side faces can be seen.
pub const SCENE: &str = "box-1000x500x300";
/// Placements in the full run.
pub const PLACEMENTS: usize = 10;
/// The camera's height, below the box's top edge (0.5 m), metres.
const CAMERA_Z: f64 = 0.35;
/// The box's front face plane and top edge height, metres.
const FRONT_X: f64 = 0.6;
const TOP_Z: f64 = 0.5;
const HALF_WIDTH: f64 = 0.5;
/// The box's depth behind its front face, metres.
const DEPTH: f64 = 0.3;
/// Camera-to-front-face distances, cycled over the placements (0.6 m ± 0.1 m).
const DISTANCES: [f64; 3] = [0.5, 0.6, 0.7];
/// The camera's lateral positions span ±this (m): the box seen from both sides.
const LATERAL_SPAN: f64 = 0.9;
/// Outline check: this fraction of the detected points within `OUTLINE_TOL_M` of the edge.
pub const OUTLINE_FRACTION: f64 = 0.9;
const OUTLINE_TOL_M: f64 = 0.005;
/// First-pixel check: tolerance in pixels.
pub const FIRST_PIXEL_TOL_PX: f64 = 3.0;
/// Quick run: the left-most, a middle and the right-most placement.
const QUICK: [usize; 3] = [0, 4, 9];

/// Where the camera stands for one placement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement {
    /// 1-based number among the ten.
    pub number: usize,
    /// Distance from the camera to the front face (m).
    pub distance_m: f64,
    /// The camera's lateral position, world y (m).
    pub lateral_m: f64,
}

impl Placement {
    /// Placement `index` (0-based) of the ten: distances cycling 0.5, 0.6, 0.7 m and the camera
    /// moving from y = -0.9 to +0.9 m.
    pub fn nth(index: usize) -> Self {
        Self {
            number: index + 1,
            distance_m: DISTANCES[index % DISTANCES.len()],
            lateral_m: -LATERAL_SPAN + 2.0 * LATERAL_SPAN * index as f64 / (PLACEMENTS - 1) as f64,
        }
    }

    /// T_world_camera.
    pub fn pose(&self) -> Isometry3<f64> {
        camera_looking(
            Point3::new(FRONT_X - self.distance_m, self.lateral_m, CAMERA_Z),
            Vector3::x(),
        )
    }
}

/// How one placement went.
#[derive(Debug, Clone, PartialEq)]
pub struct PlacementResult {
    pub placement: Placement,
    /// Where the top outline starts in view; `None` if it is out of view.
    pub expected_first: Option<[f64; 2]>,
    /// The visible part of the top outline in the image, left end first.
    pub expected_edge: Vec<[f64; 2]>,
    /// The detected polyline (empty when nothing was detected).
    pub detected: Vec<[u32; 2]>,
    /// Distance (px) from the detected first pixel to the expected one.
    pub first_error_px: Option<f64>,
    /// Fraction of the detected points within 5 mm of the top outline.
    pub within_tol: f64,
    /// Fraction of the outline in view that the detected polyline passes within 3 px of.
    pub covered: f64,
    /// The detector's error, if it found nothing.
    pub error: Option<String>,
}

impl PlacementResult {
    /// Outline found and the right first pixel.
    pub fn passed(&self) -> bool {
        self.within_tol >= OUTLINE_FRACTION
            && self.covered >= OUTLINE_FRACTION
            && self.first_error_px.is_some_and(|e| e <= FIRST_PIXEL_TOL_PX)
    }
}

/// The box's top outline as a camera below its top sees it: the front top edge, and the top
/// edge of each side face the camera can see (from beyond that end of the box), ordered left
/// to right in the image (world +y to -y), sampled every millimetre. World frame.
pub fn top_outline(camera_y: f64) -> Vec<Point3<f64>> {
    let corner = |x: f64, y: f64| Point3::new(x, y, TOP_Z);
    let mut corners = Vec::new();
    if camera_y > HALF_WIDTH {
        corners.push(corner(FRONT_X + DEPTH, HALF_WIDTH));
    }
    corners.extend([corner(FRONT_X, HALF_WIDTH), corner(FRONT_X, -HALF_WIDTH)]);
    if camera_y < -HALF_WIDTH {
        corners.push(corner(FRONT_X + DEPTH, -HALF_WIDTH));
    }
    let mut samples = vec![corners[0]];
    for w in corners.windows(2) {
        let n = ((w[1] - w[0]).norm() / 0.001).ceil() as usize;
        samples.extend((1..=n).map(|i| w[0] + (w[1] - w[0]) * (i as f64 / n as f64)));
    }
    samples
}

/// The outline's samples that project into the image, in order: the first is where the
/// outline starts in view.
pub fn visible_outline(
    k: &Intrinsics,
    pose: &Isometry3<f64>,
    outline: &[Point3<f64>],
) -> Vec<[f64; 2]> {
    let in_view = |p: &[f64; 2]| {
        (0.0..=f64::from(k.width - 1)).contains(&p[0])
            && (0.0..=f64::from(k.height - 1)).contains(&p[1])
    };
    outline
        .iter()
        .filter_map(|p| k.project(&pose.inverse_transform_point(p)))
        .filter(in_view)
        .collect()
}

/// Fraction of the expected outline samples that lie within [`FIRST_PIXEL_TOL_PX`] of a
/// detected pixel.
fn covered_fraction(expected: &[[f64; 2]], detected: &[[u32; 2]]) -> f64 {
    if expected.is_empty() {
        return 0.0;
    }
    let near = expected
        .iter()
        .filter(|e| {
            detected.iter().any(|&[u, v]| {
                (f64::from(u) - e[0]).hypot(f64::from(v) - e[1]) <= FIRST_PIXEL_TOL_PX
            })
        })
        .count();
    near as f64 / expected.len() as f64
}

/// The detector configuration the experiment argues for: outline edges only, and a corner
/// wherever the outline turns onto a side face.
pub fn detector_config() -> DetectorConfig {
    DetectorConfig {
        silhouette_only: true,
        corner_angle_deg: 45.0,
        ..DetectorConfig::default()
    }
}

/// Renders one placement with D435 depth noise, detects the acute edge and checks it.
pub fn measure(placement: Placement, seed: u64) -> anyhow::Result<PlacementResult> {
    let scene = scene_by_name(SCENE)?;
    let k = Intrinsics::d435_848x480();
    let pose = placement.pose();
    let frame = render_noisy(&scene, &k, &pose, &NoiseModel::d435(), seed);
    let view = crate::rig::view(&frame);
    let outline = top_outline(placement.lateral_m);
    let expected_edge = visible_outline(&k, &pose, &outline);
    let expected_first = expected_edge.first().copied();
    let mut result = PlacementResult {
        placement,
        expected_first,
        expected_edge,
        detected: Vec::new(),
        first_error_px: None,
        within_tol: 0.0,
        covered: 0.0,
        error: None,
    };
    match detect_acute(&view, &k, &detector_config()) {
        Ok(edge) => {
            let near = edge
                .points_camera
                .iter()
                .filter(|p| distance_to_polyline(&(pose * *p), &outline) <= OUTLINE_TOL_M)
                .count();
            result.within_tol = near as f64 / edge.points_camera.len() as f64;
            result.covered = covered_fraction(&result.expected_edge, &edge.pixels);
            result.first_error_px = match (edge.pixels.first(), expected_first) {
                (Some(&[u, v]), Some([ue, ve])) => {
                    Some((f64::from(u) - ue).hypot(f64::from(v) - ve))
                }
                _ => None,
            };
            result.detected = edge.pixels;
        }
        Err(e) => result.error = Some(e.to_string()),
    }
    Ok(result)
}

/// One panel per acute-robustness placement, in image coordinates (v down): the visible front
/// top edge (green), the detected polyline (blue), the expected first pixel (red circle) and
/// the detected one (blue cross), titled with the outcome.
fn plot_placements(results: &[PlacementResult], png: &Path) -> anyhow::Result<()> {
    plot::ensure_font()?;
    let cols = results.len().clamp(1, 5);
    let rows = results.len().div_ceil(cols).max(1);
    let root =
        BitMapBackend::new(png, (340 * cols as u32, 230 * rows as u32 + 40)).into_drawing_area();
    root.fill(&WHITE)?;
    let (title, body) = root.split_vertically(40);
    title.titled(
        "Acute robustness: expected (red o, green edge) vs detected (blue x, line)",
        ("sans-serif", 20),
    )?;
    for (area, r) in body.split_evenly((rows, cols)).iter().zip(results) {
        let p = r.placement;
        let outcome = match (&r.error, r.first_error_px) {
            (Some(_), _) => "no edge".to_string(),
            (None, Some(e)) => format!(
                "{}: {e:.1} px, {:.0} % on, {:.0} % covered",
                if r.passed() { "ok" } else { "FAIL" },
                100.0 * r.within_tol,
                100.0 * r.covered
            ),
            (None, None) => "FAIL: edge out of view".to_string(),
        };
        let mut chart = ChartBuilder::on(area)
            .caption(
                format!(
                    "#{} {:.1} m, y {:+.1}: {outcome}",
                    p.number, p.distance_m, p.lateral_m
                ),
                ("sans-serif", 14),
            )
            .margin(6)
            .build_cartesian_2d(0.0..848.0, 480.0..0.0)?;
        chart.configure_mesh().disable_mesh().draw()?;
        chart.draw_series(std::iter::once(Rectangle::new(
            [(0.0, 0.0), (847.0, 479.0)],
            BLACK.stroke_width(1),
        )))?;
        chart.draw_series(std::iter::once(PathElement::new(
            r.expected_edge
                .iter()
                .map(|p| (p[0], p[1]))
                .collect::<Vec<_>>(),
            GREEN.stroke_width(5),
        )))?;
        chart.draw_series(std::iter::once(PathElement::new(
            r.detected
                .iter()
                .map(|&[u, v]| (f64::from(u), f64::from(v)))
                .collect::<Vec<_>>(),
            BLUE.stroke_width(2),
        )))?;
        if let Some([u, v]) = r.expected_first {
            chart.draw_series(std::iter::once(Circle::new((u, v), 7, RED.stroke_width(2))))?;
        }
        if let Some(&[u, v]) = r.detected.first() {
            chart.draw_series(std::iter::once(Cross::new(
                (f64::from(u), f64::from(v)),
                6,
                BLUE.stroke_width(2),
            )))?;
        }
    }
    root.present()?;
    Ok(())
}

pub fn run(options: &EvalOptions, progress: &dyn Fn(&str)) -> anyhow::Result<Vec<Row>> {
    let indices: Vec<usize> = if options.quick {
        QUICK.to_vec()
    } else {
        (0..PLACEMENTS).collect()
    };
    let mut results = Vec::new();
    for &i in &indices {
        let placement = Placement::nth(i);
        progress(&format!(
            "acute robustness placement {} of {PLACEMENTS}: {:.1} m away, camera at y = {:+.2} m",
            placement.number, placement.distance_m, placement.lateral_m
        ));
        results.push(measure(placement, i as u64 + 1)?);
    }
    plot_placements(&results, &options.out.join("acute-robustness.png"))?;
    let passed = results.iter().filter(|r| r.passed()).count();
    let failed: Vec<String> = results
        .iter()
        .filter(|r| !r.passed())
        .map(|r| r.placement.number.to_string())
        .collect();
    let worst_px = results
        .iter()
        .filter_map(|r| r.first_error_px)
        .fold(0.0, f64::max);
    let least = results.iter().map(|r| r.within_tol).fold(1.0, f64::min);
    let n = results.len();
    let experiment = if options.quick {
        format!(
            "Acute detection robustness, {n} of {PLACEMENTS} placements (left, middle, right; \
             quick) at 0.6 ± 0.1 m (4.2.1)"
        )
    } else {
        format!("Acute detection robustness, {n} placements at 0.6 ± 0.1 m (4.2.1)")
    };
    Ok(vec![Row {
        experiment,
        paper: "8 of 10".into(),
        ours: format!(
            "{passed} of {n} (outline and first pixel); worst first pixel {worst_px:.1} px, \
             least {:.0} % within 5 mm{}",
            100.0 * least,
            if failed.is_empty() {
                String::new()
            } else {
                format!(" (failed: {})", failed.join(", "))
            }
        ),
        target: format!("{n} of {n} with side faces visible"),
        pass: passed == n,
    }])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn placements_cover_both_sides_and_three_distances() {
        let all: Vec<Placement> = (0..PLACEMENTS).map(Placement::nth).collect();
        assert_eq!(all[0].lateral_m, -0.9);
        assert!((all[9].lateral_m - 0.9).abs() < 1e-12);
        assert!(all.iter().all(|p| (0.5..=0.7).contains(&p.distance_m)));
        assert!(all.windows(2).all(|w| w[1].lateral_m > w[0].lateral_m));
    }

    #[test]
    fn expected_outline_starts_at_the_left_end_the_border_or_a_side_face() {
        let k = Intrinsics::d435_848x480();
        // Straight in front: the front top edge alone, starting at its left end (y = +0.5).
        let centre = Placement {
            number: 0,
            distance_m: 0.6,
            lateral_m: 0.0,
        };
        let outline = top_outline(centre.lateral_m);
        assert!((outline[0] - Point3::new(FRONT_X, HALF_WIDTH, TOP_Z)).norm() < 1e-12);
        let seen = visible_outline(&k, &centre.pose(), &outline);
        assert_eq!(seen.len(), outline.len(), "the whole edge is in view");
        // Far to -y: the left end is out of view, the outline enters at the left border.
        let far = Placement::nth(0);
        let seen = visible_outline(&k, &far.pose(), &top_outline(far.lateral_m));
        assert!(seen[0][0] < 1.0, "{:?}", seen[0]);
        // Beyond +y: the +y side face's top edge comes first, from its far corner.
        let outline = top_outline(0.9);
        assert!((outline[0] - Point3::new(FRONT_X + DEPTH, HALF_WIDTH, TOP_Z)).norm() < 1e-12);
    }

    #[test]
    fn side_face_placement_passes_both_checks() {
        // Camera at y = +0.9, 0.5 m away: the +y side face is seen left of the front, and the
        // outline starts at its far corner.
        let placement = Placement::nth(9);
        assert!(placement.lateral_m > HALF_WIDTH && placement.distance_m == 0.5);
        let result = measure(placement, 10).unwrap();
        assert!(result.error.is_none(), "{:?}", result.error);
        assert!(result.within_tol >= OUTLINE_FRACTION, "{result:?}");
        assert!(result.covered >= OUTLINE_FRACTION, "{result:?}");
        assert!(
            result.first_error_px.unwrap() <= FIRST_PIXEL_TOL_PX,
            "{result:?}"
        );
        assert!(result.passed());
    }
}
