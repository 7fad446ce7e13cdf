//! The named scenes: the paper's plywood aerostructure and its 1 m x 0.5 m panel, each in a
//! cell with a floor and a dark back wall. The robot base sits at the world origin facing +x.

use nalgebra::{Isometry3, Point3, Translation3, Unit, Vector3};

use crate::SimError;
use crate::profile::{Bump, HeightProfile};
use crate::scene::{Scene, Surface};
use crate::shading::{Albedo, Lighting};
use crate::shapes::Shape;

const AEROSTRUCTURE: &str = "aerostructure-600";
const PANEL: &str = "panel-1000x500";
const NAMES: &[&str] = &[AEROSTRUCTURE, PANEL];

/// Ground-truth sampling interval (m).
const TRUTH_STEP: f64 = 0.0005;

const FLOOR_ALBEDO: Albedo = [110.0, 110.0, 110.0];
const WALL_ALBEDO: Albedo = [60.0, 70.0, 80.0];
const WALL_X: f64 = 2.0;
const PLYWOOD_ALBEDO: Albedo = [200.0, 170.0, 120.0];
const SUPPORT_ALBEDO: Albedo = [80.0, 80.0, 85.0];
const PANEL_ALBEDO: Albedo = [225.0, 220.0, 210.0];

/// Aerostructure: front face plane, thickness, span in y, bottom height.
const AERO_FRONT_X: f64 = 0.50;
const AERO_THICKNESS: f64 = 0.003;
const AERO_HALF_SPAN: f64 = 0.30;
const AERO_BOTTOM: f64 = 0.05;

/// Panel: front face plane, thickness, half width, height.
const PANEL_FRONT_X: f64 = 0.60;
const PANEL_THICKNESS: f64 = 0.02;
const PANEL_HALF_WIDTH: f64 = 0.50;
const PANEL_HEIGHT: f64 = 0.50;

/// Valid scene names; the first is the default.
pub fn scene_names() -> &'static [&'static str] {
    NAMES
}

/// Builds the named scene ("aerostructure-600", the default, or "panel-1000x500").
pub fn scene_by_name(name: &str) -> Result<Scene, SimError> {
    match name {
        AEROSTRUCTURE => Ok(aerostructure()),
        PANEL => Ok(panel()),
        _ => Err(SimError::UnknownScene {
            name: name.to_owned(),
            valid: NAMES.join(", "),
        }),
    }
}

/// The aerostructure's top edge: a gentle ramp, a bump near y = +0.12 and a dip near
/// y = -0.10; heights about 0.19..0.245 m, slopes under 20 degrees.
fn aerostructure_top() -> HeightProfile {
    HeightProfile {
        base: 0.215,
        slope: 0.04,
        bumps: vec![
            Bump {
                centre: 0.12,
                width: 0.05,
                amplitude: 0.025,
            },
            Bump {
                centre: -0.10,
                width: 0.045,
                amplitude: -0.02,
            },
        ],
    }
}

fn aerostructure() -> Scene {
    let top = aerostructure_top();
    let truth = sample_line(AERO_HALF_SPAN, -AERO_HALF_SPAN, |y| {
        Point3::new(AERO_FRONT_X, y, top.height(y))
    });
    let plate = Shape::profiled_plate(
        &Isometry3::translation(AERO_FRONT_X, 0.0, 0.0),
        AERO_THICKNESS,
        [-AERO_HALF_SPAN, AERO_HALF_SPAN],
        AERO_BOTTOM,
        top,
    );
    let support = |y: f64| Surface {
        shape: axis_box(
            [AERO_FRONT_X - 0.01, y - 0.02, 0.0],
            [AERO_FRONT_X + 0.03, y + 0.02, AERO_BOTTOM],
        ),
        albedo: SUPPORT_ALBEDO,
    };
    let mut surfaces = room();
    surfaces.extend([
        Surface {
            shape: plate,
            albedo: PLYWOOD_ALBEDO,
        },
        support(0.2),
        support(-0.2),
    ]);
    Scene {
        name: AEROSTRUCTURE.to_owned(),
        surfaces,
        lighting: lighting(),
        ground_truth: Some(truth),
    }
}

fn panel() -> Scene {
    let truth = sample_line(PANEL_HALF_WIDTH, -PANEL_HALF_WIDTH, |y| {
        Point3::new(PANEL_FRONT_X, y, PANEL_HEIGHT)
    });
    let panel = axis_box(
        [PANEL_FRONT_X, -PANEL_HALF_WIDTH, 0.0],
        [
            PANEL_FRONT_X + PANEL_THICKNESS,
            PANEL_HALF_WIDTH,
            PANEL_HEIGHT,
        ],
    );
    let mut surfaces = room();
    surfaces.push(Surface {
        shape: panel,
        albedo: PANEL_ALBEDO,
    });
    Scene {
        name: PANEL.to_owned(),
        surfaces,
        lighting: lighting(),
        ground_truth: Some(truth),
    }
}

/// Floor z = 0 and the back wall x = 2 m facing the robot.
fn room() -> Vec<Surface> {
    vec![
        Surface {
            shape: Shape::Plane {
                point: Point3::origin(),
                normal: Vector3::z_axis(),
            },
            albedo: FLOOR_ALBEDO,
        },
        Surface {
            shape: Shape::Plane {
                point: Point3::new(WALL_X, 0.0, 0.0),
                normal: -Vector3::x_axis(),
            },
            albedo: WALL_ALBEDO,
        },
    ]
}

/// Light from behind and above the robot, so fronts, tops and the floor differ in brightness.
fn lighting() -> Lighting {
    Lighting {
        to_light: Unit::new_normalize(Vector3::new(-0.6, 0.25, 1.0)),
        ambient: 0.35,
        diffuse: 0.65,
    }
}

/// World-axis-aligned box between two corners.
fn axis_box(min: [f64; 3], max: [f64; 3]) -> Shape {
    let (min, max) = (Vector3::from(min), Vector3::from(max));
    let centre = (min + max) / 2.0;
    Shape::oriented_box(&Translation3::from(centre).into(), (max - min) / 2.0)
}

/// Points `edge(y)` for y from `from` to `to`, every `TRUTH_STEP` or slightly less.
fn sample_line(from: f64, to: f64, edge: impl Fn(f64) -> Point3<f64>) -> Vec<Point3<f64>> {
    let n = ((to - from).abs() / TRUTH_STEP).ceil() as usize;
    (0..=n)
        .map(|i| edge(from + (to - from) * i as f64 / n as f64))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn polyline_length(p: &[Point3<f64>]) -> f64 {
        p.windows(2).map(|w| (w[1] - w[0]).norm()).sum()
    }

    #[test]
    fn names_resolve_and_unknown_lists_valid_ones() {
        for name in scene_names() {
            assert_eq!(scene_by_name(name).unwrap().name(), *name);
        }
        assert_eq!(scene_names()[0], "aerostructure-600");
        let err = scene_by_name("nope").unwrap_err();
        assert!(matches!(err, SimError::UnknownScene { .. }));
        let msg = err.to_string();
        assert!(msg.contains("aerostructure-600") && msg.contains("panel-1000x500"));
    }

    #[test]
    fn aerostructure_truth_runs_left_to_right_along_the_top() {
        let scene = scene_by_name(AEROSTRUCTURE).unwrap();
        let truth = scene.ground_truth().unwrap();
        assert_eq!(truth.len(), 1201);
        assert_eq!(truth[0].y, 0.3);
        assert!((truth[truth.len() - 1].y + 0.3).abs() < 1e-12);
        assert!(
            truth
                .windows(2)
                .all(|w| w[1].y < w[0].y && (w[1] - w[0]).norm() <= 0.001)
        );
        assert!(
            truth
                .iter()
                .all(|p| p.x == 0.5 && (0.185..0.25).contains(&p.z))
        );
        let (lo, hi) = truth
            .iter()
            .fold((1.0_f64, 0.0_f64), |(l, h), p| (l.min(p.z), h.max(p.z)));
        assert!(lo < 0.195 && hi > 0.24, "top edge spans {lo}..{hi}");
        let max_slope = truth
            .windows(2)
            .map(|w| ((w[1].z - w[0].z) / (w[1].y - w[0].y)).abs())
            .fold(0.0, f64::max);
        assert!(max_slope < 30_f64.to_radians().tan(), "slope {max_slope}");
        let len = polyline_length(truth);
        assert!(len > 0.6 && len < 0.62, "length {len}");
    }

    #[test]
    fn panel_truth_is_its_straight_top_edge() {
        let scene = scene_by_name(PANEL).unwrap();
        let truth = scene.ground_truth().unwrap();
        assert_eq!(truth.len(), 2001);
        assert_eq!(truth[0], Point3::new(0.6, 0.5, 0.5));
        assert_eq!(truth[2000], Point3::new(0.6, -0.5, 0.5));
        assert!(truth.windows(2).all(|w| w[1].y < w[0].y));
        assert!((polyline_length(truth) - 1.0).abs() < 1e-9);
    }
}
