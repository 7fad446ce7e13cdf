//! The named scenes, each in a cell with a floor and a dark back wall; the robot base sits at
//! the world origin facing +x. The paper's (Clift et al. 2022) workpieces: the 600 mm plywood
//! aerostructure and a 1 m x 0.5 m panel; the 1 m simulated aerostructure of its noise
//! experiments (section 3.2); the cuboid with a semi-cylinder on top of its obtuse-edge
//! experiments (section 3.3), square on and turned 30°; and the concave Perspex cutout and
//! the curved MDF sheet of its tracing experiments (section 3.4). Beyond the paper: the 1 x 0.5 m
//! workpiece as a 0.3 m deep box whose side faces show from off-centre views (its section 4.2.1
//! misses), and a small block with a rounded front-top edge for end-to-end obtuse tracing.

use std::f64::consts::{FRAC_PI_2, PI};

use nalgebra::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};

use crate::SimError;
use crate::profile::{Bump, HeightProfile};
use crate::scene::{Scene, Surface};
use crate::shading::{Albedo, Lighting};
use crate::shapes::Shape;

const AEROSTRUCTURE: &str = "aerostructure-600";
const PANEL: &str = "panel-1000x500";
const AEROSTRUCTURE_1000: &str = "aerostructure-1000";
const CUBOID_CYLINDER: &str = "cuboid-cylinder";
const CUBOID_CYLINDER_30: &str = "cuboid-cylinder-30";
const PERSPEX: &str = "perspex-400";
const MDF: &str = "mdf-curved";
const BOX: &str = "box-1000x500x300";
const ROUNDED_BLOCK: &str = "rounded-block-500";
const SPAR: &str = "spar-1500";
const SPAR_3000: &str = "spar-3000";
const NAMES: &[&str] = &[
    AEROSTRUCTURE,
    PANEL,
    AEROSTRUCTURE_1000,
    CUBOID_CYLINDER,
    CUBOID_CYLINDER_30,
    PERSPEX,
    MDF,
    BOX,
    ROUNDED_BLOCK,
    SPAR,
    SPAR_3000,
];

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

/// 1 m aerostructure: half span in y (front face, thickness and bottom as the 600 mm one).
const AERO_1000_HALF_SPAN: f64 = 0.50;
/// 1.5 m spar, longer than a Mover6 reaches from one place: half span in y (front face,
/// thickness and bottom as the aerostructure's).
const SPAR_HALF_SPAN: f64 = 0.75;
/// 3 m spar, for a fleet of cells: half span in y.
const SPAR_3000_HALF_SPAN: f64 = 1.5;

/// Cuboid with a semi-cylinder: front face plane (square-on), width, depth and height of the
/// cuboid; the cylinder's radius is half the depth.
const CC_FRONT_X: f64 = 1.0;
const CC_HALF_WIDTH: f64 = 0.5;
const CC_DEPTH: f64 = 0.5;
const CC_HEIGHT: f64 = 0.5;
const CC_ALBEDO: Albedo = [185.0, 185.0, 190.0];
/// The turned variant's yaw about the vertical through the front face's centre (degrees).
const CC_TURN_DEG: f64 = 30.0;

/// Perspex cutout: half span, heights of the top edge at the ends and in the middle (the dip
/// is Gaussian, so the ends sit within 1 mm of `PERSPEX_END_TOP`), width of the dip.
const PERSPEX_HALF_SPAN: f64 = 0.20;
const PERSPEX_END_TOP: f64 = 0.25;
const PERSPEX_MID_TOP: f64 = 0.20;
const PERSPEX_DIP_WIDTH: f64 = 0.07;
const PERSPEX_ALBEDO: Albedo = [175.0, 190.0, 205.0];

/// Curved MDF sheet: a vertical cylindrical shell convex towards the robot; nearest point,
/// outer radius, thickness, half chord along y, height of the (flat) top edge.
const MDF_NEAREST_X: f64 = 0.50;
const MDF_RADIUS: f64 = 0.50;
const MDF_THICKNESS: f64 = 0.006;
const MDF_HALF_CHORD: f64 = 0.30;
const MDF_TOP: f64 = 0.25;
const MDF_ALBEDO: Albedo = [165.0, 125.0, 90.0];

/// Box workpiece: front face plane, depth along +x, half width, height. Its faces differ in
/// shade through the lighting (top brightest, the -y side darkest).
const BOX_FRONT_X: f64 = 0.60;
const BOX_DEPTH: f64 = 0.30;
const BOX_HALF_WIDTH: f64 = 0.50;
const BOX_HEIGHT: f64 = 0.50;
const BOX_ALBEDO: Albedo = [215.0, 205.0, 185.0];

/// Rounded block: front face plane, half width, height of the flat front, radius of the
/// quarter-cylinder rounding the front-top edge, back face plane.
const RB_FRONT_X: f64 = 0.50;
const RB_HALF_WIDTH: f64 = 0.25;
const RB_FLAT_TOP: f64 = 0.20;
const RB_RADIUS: f64 = 0.06;
const RB_BACK_X: f64 = 0.80;
const RB_ALBEDO: Albedo = [190.0, 180.0, 170.0];

/// Valid scene names; the first is the default.
pub fn scene_names() -> &'static [&'static str] {
    NAMES
}

/// Builds the named scene: "aerostructure-600" (the default), "panel-1000x500",
/// "aerostructure-1000", "cuboid-cylinder", "cuboid-cylinder-30", "perspex-400",
/// "mdf-curved", "box-1000x500x300", "rounded-block-500", "spar-1500" or "spar-3000".
pub fn scene_by_name(name: &str) -> Result<Scene, SimError> {
    match name {
        AEROSTRUCTURE => Ok(aerostructure()),
        PANEL => Ok(panel()),
        AEROSTRUCTURE_1000 => Ok(aerostructure_1000()),
        CUBOID_CYLINDER => Ok(cuboid_cylinder(CUBOID_CYLINDER, 0.0)),
        CUBOID_CYLINDER_30 => Ok(cuboid_cylinder(
            CUBOID_CYLINDER_30,
            CC_TURN_DEG.to_radians(),
        )),
        PERSPEX => Ok(perspex()),
        MDF => Ok(mdf_curved()),
        BOX => Ok(solid_box()),
        ROUNDED_BLOCK => Ok(rounded_block()),
        SPAR => Ok(spar()),
        SPAR_3000 => Ok(spar_3000()),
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
    standing_plate(
        AEROSTRUCTURE,
        AERO_HALF_SPAN,
        aerostructure_top(),
        PLYWOOD_ALBEDO,
        &[0.2, -0.2],
    )
}

/// The 1 m aerostructure's top edge, 0.15..0.25 m: a ramp up towards -y, two bumps and two
/// dips of different widths, slopes under 35 degrees.
fn aerostructure_1000_top() -> HeightProfile {
    let bump = |centre, width, amplitude| Bump {
        centre,
        width,
        amplitude,
    };
    HeightProfile {
        base: 0.20,
        slope: -0.04,
        bumps: vec![
            bump(0.30, 0.06, 0.05),
            bump(0.08, 0.06, -0.04),
            bump(-0.14, 0.045, 0.035),
            bump(-0.35, 0.05, -0.045),
        ],
    }
}

fn aerostructure_1000() -> Scene {
    standing_plate(
        AEROSTRUCTURE_1000,
        AERO_1000_HALF_SPAN,
        aerostructure_1000_top(),
        PLYWOOD_ALBEDO,
        &[0.4, 0.0, -0.4],
    )
}

/// The 1.5 m spar's top edge, about 0.16..0.25 m: a gentle ramp down towards -y with bumps and
/// dips of different widths every 0.25 to 0.3 m, slopes under 30 degrees.
fn spar_top() -> HeightProfile {
    let bump = |centre, width, amplitude| Bump {
        centre,
        width,
        amplitude,
    };
    HeightProfile {
        base: 0.205,
        slope: 0.025,
        bumps: vec![
            bump(0.55, 0.06, 0.035),
            bump(0.28, 0.05, -0.03),
            bump(0.02, 0.07, 0.04),
            bump(-0.26, 0.05, -0.03),
            bump(-0.52, 0.06, 0.035),
        ],
    }
}

fn spar() -> Scene {
    standing_plate(
        SPAR,
        SPAR_HALF_SPAN,
        spar_top(),
        PLYWOOD_ALBEDO,
        &[0.6, 0.15, -0.3, -0.6],
    )
}

/// The 3 m spar's top edge, about 0.16..0.25 m: a gentle ramp down towards -y with bumps and
/// dips of different widths every 0.25 to 0.35 m, slopes under 30 degrees.
fn spar_3000_top() -> HeightProfile {
    let bump = |centre, width, amplitude| Bump {
        centre,
        width,
        amplitude,
    };
    HeightProfile {
        base: 0.205,
        slope: 0.012,
        bumps: vec![
            bump(1.30, 0.06, 0.035),
            bump(1.00, 0.05, -0.03),
            bump(0.70, 0.07, 0.04),
            bump(0.40, 0.05, -0.025),
            bump(0.10, 0.06, 0.03),
            bump(-0.22, 0.05, -0.03),
            bump(-0.55, 0.07, 0.035),
            bump(-0.85, 0.05, -0.03),
            bump(-1.15, 0.06, 0.035),
        ],
    }
}

fn spar_3000() -> Scene {
    standing_plate(
        SPAR_3000,
        SPAR_3000_HALF_SPAN,
        spar_3000_top(),
        PLYWOOD_ALBEDO,
        &[1.35, 0.75, 0.15, -0.45, -1.05, -1.35],
    )
}

/// The Perspex cutout's concave top edge: a smooth Gaussian dip from 0.25 m at the ends to
/// 0.20 m in the middle.
fn perspex_top() -> HeightProfile {
    HeightProfile {
        base: PERSPEX_END_TOP,
        slope: 0.0,
        bumps: vec![Bump {
            centre: 0.0,
            width: PERSPEX_DIP_WIDTH,
            amplitude: PERSPEX_MID_TOP - PERSPEX_END_TOP,
        }],
    }
}

fn perspex() -> Scene {
    standing_plate(
        PERSPEX,
        PERSPEX_HALF_SPAN,
        perspex_top(),
        PERSPEX_ALBEDO,
        &[0.15, -0.15],
    )
}

/// A 3 mm plate with front face x = 0.5, y in ±`half_span`, from z = 0.05 up to `top(y)`,
/// on small supports at the given y; its true edge is the front top edge.
fn standing_plate(
    name: &str,
    half_span: f64,
    top: HeightProfile,
    albedo: Albedo,
    support_ys: &[f64],
) -> Scene {
    let truth = sample_line(half_span, -half_span, |y| {
        Point3::new(AERO_FRONT_X, y, top.height(y))
    });
    let plate = Shape::profiled_plate(
        &Isometry3::translation(AERO_FRONT_X, 0.0, 0.0),
        AERO_THICKNESS,
        [-half_span, half_span],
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
    surfaces.push(Surface {
        shape: plate,
        albedo,
    });
    surfaces.extend(support_ys.iter().map(|&y| support(y)));
    Scene {
        name: name.to_owned(),
        surfaces,
        lighting: lighting(),
        ground_truth: Some(truth),
    }
}

/// Where the cuboid-cylinder workpiece stands: its own frame has the origin at the bottom
/// centre of the front face, x into the piece, z up; turned by `yaw` about the vertical.
fn cuboid_cylinder_pose(yaw: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(CC_FRONT_X, 0.0, 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
    )
}

/// The 1 x 0.5 x 0.5 m cuboid with a semi-cylinder (radius 0.25, axis along the width at the
/// top, mid-depth) on top; the true edge is where the front face starts to curve, the line at
/// the cuboid's top front, from +y to -y (before the yaw).
fn cuboid_cylinder(name: &str, yaw: f64) -> Scene {
    let piece = cuboid_cylinder_pose(yaw);
    let radius = CC_DEPTH / 2.0;
    let cuboid = Shape::oriented_box(
        &(piece * Isometry3::translation(radius, 0.0, CC_HEIGHT / 2.0)),
        Vector3::new(radius, CC_HALF_WIDTH, CC_HEIGHT / 2.0),
    );
    // Sector axis (local z) along the width; local y up, so azimuths 0..π are the upper half.
    let axis = Isometry3::from_parts(
        Translation3::new(radius, 0.0, CC_HEIGHT),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), FRAC_PI_2),
    );
    let cylinder = Shape::sector(
        &(piece * axis),
        [0.0, radius],
        0.0,
        PI,
        [-CC_HALF_WIDTH, CC_HALF_WIDTH],
    );
    let truth = sample_line(CC_HALF_WIDTH, -CC_HALF_WIDTH, |y| {
        piece * Point3::new(0.0, y, CC_HEIGHT)
    });
    let mut surfaces = room();
    surfaces.extend([cuboid, cylinder].map(|shape| Surface {
        shape,
        albedo: CC_ALBEDO,
    }));
    Scene {
        name: name.to_owned(),
        surfaces,
        lighting: lighting(),
        ground_truth: Some(truth),
    }
}

/// The MDF sheet bent round a vertical axis at x = 0.5 + radius, convex towards the robot,
/// standing on the floor; the true edge is its outer top edge, a circular arc from +y to -y.
fn mdf_curved() -> Scene {
    let centre_x = MDF_NEAREST_X + MDF_RADIUS;
    let half_angle = (MDF_HALF_CHORD / MDF_RADIUS).asin();
    let sheet = Shape::sector(
        &Isometry3::translation(centre_x, 0.0, 0.0),
        [MDF_RADIUS - MDF_THICKNESS, MDF_RADIUS],
        PI - half_angle,
        2.0 * half_angle,
        [0.0, MDF_TOP],
    );
    let n = (2.0 * half_angle * MDF_RADIUS / TRUTH_STEP).ceil() as usize;
    let truth = (0..=n)
        .map(|i| {
            let phi = PI - half_angle + 2.0 * half_angle * i as f64 / n as f64;
            Point3::new(
                centre_x + MDF_RADIUS * phi.cos(),
                MDF_RADIUS * phi.sin(),
                MDF_TOP,
            )
        })
        .collect();
    let mut surfaces = room();
    surfaces.push(Surface {
        shape: sheet,
        albedo: MDF_ALBEDO,
    });
    Scene {
        name: MDF.to_owned(),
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

/// The 1 x 0.5 m workpiece as a solid box 0.3 m deep: front face x = 0.6, y in ±0.5, z 0..0.5,
/// back at x = 0.9; the true edge is the front top edge, from +y to -y.
fn solid_box() -> Scene {
    let truth = sample_line(BOX_HALF_WIDTH, -BOX_HALF_WIDTH, |y| {
        Point3::new(BOX_FRONT_X, y, BOX_HEIGHT)
    });
    let solid = axis_box(
        [BOX_FRONT_X, -BOX_HALF_WIDTH, 0.0],
        [BOX_FRONT_X + BOX_DEPTH, BOX_HALF_WIDTH, BOX_HEIGHT],
    );
    let mut surfaces = room();
    surfaces.push(Surface {
        shape: solid,
        albedo: BOX_ALBEDO,
    });
    Scene {
        name: BOX.to_owned(),
        surfaces,
        lighting: lighting(),
        ground_truth: Some(truth),
    }
}

/// A block 0.5 m wide: flat front face x = 0.5 from the floor up to z = 0.2, a quarter-cylinder
/// of radius 0.06 (axis along y at x = 0.56, z = 0.2) rounding it into the flat top z = 0.26,
/// back at x = 0.8; the true edge is where the front face starts to curve, from +y to -y.
fn rounded_block() -> Scene {
    let truth = sample_line(RB_HALF_WIDTH, -RB_HALF_WIDTH, |y| {
        Point3::new(RB_FRONT_X, y, RB_FLAT_TOP)
    });
    let axis_x = RB_FRONT_X + RB_RADIUS;
    let lower = axis_box(
        [RB_FRONT_X, -RB_HALF_WIDTH, 0.0],
        [RB_BACK_X, RB_HALF_WIDTH, RB_FLAT_TOP],
    );
    let upper = axis_box(
        [axis_x, -RB_HALF_WIDTH, RB_FLAT_TOP],
        [RB_BACK_X, RB_HALF_WIDTH, RB_FLAT_TOP + RB_RADIUS],
    );
    // Sector axis (local z) along -y; local x = world x, local y = world z, so azimuths π/2..π
    // run from the top (+z) round to the front (-x).
    let axis = Isometry3::from_parts(
        Translation3::new(axis_x, 0.0, RB_FLAT_TOP),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), FRAC_PI_2),
    );
    let rounding = Shape::sector(
        &axis,
        [0.0, RB_RADIUS],
        FRAC_PI_2,
        FRAC_PI_2,
        [-RB_HALF_WIDTH, RB_HALF_WIDTH],
    );
    let mut surfaces = room();
    surfaces.extend([lower, upper, rounding].map(|shape| Surface {
        shape,
        albedo: RB_ALBEDO,
    }));
    Scene {
        name: ROUNDED_BLOCK.to_owned(),
        surfaces,
        lighting: lighting(),
        ground_truth: Some(truth),
    }
}

/// A small, 0.5 mm thin square target facing -x with its front face centred on `centre`, alone
/// in space (no floor, no wall: every pixel with depth is the target, the background is black).
/// For deprojection experiments.
pub fn target_scene(centre: Point3<f64>, side_m: f64) -> Scene {
    let h = side_m / 2.0;
    let target = axis_box(
        [centre.x, centre.y - h, centre.z - h],
        [centre.x + 0.0005, centre.y + h, centre.z + h],
    );
    Scene {
        name: "target".to_owned(),
        surfaces: vec![Surface {
            shape: target,
            albedo: PANEL_ALBEDO,
        }],
        lighting: lighting(),
        ground_truth: None,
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
        assert_eq!(scene_names().len(), 11);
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

    use crate::render::{RenderedFrame, render};
    use edgetrace_optics::Intrinsics;
    use nalgebra::{Matrix3, Rotation3};

    /// Camera at `position` looking along world +x (image right = -y, down = -z), then turned
    /// by `yaw` about world z.
    fn looking_along_x(position: Point3<f64>, yaw: f64) -> Isometry3<f64> {
        let axes = Matrix3::from_columns(&[-Vector3::y(), -Vector3::z(), Vector3::x()]);
        let r = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw)
            * Rotation3::from_matrix_unchecked(axes);
        Isometry3::from_parts(
            Translation3::from(position.coords),
            UnitQuaternion::from_rotation_matrix(&r),
        )
    }

    fn depth_at(f: &RenderedFrame, u: usize, v: usize) -> u16 {
        f.depth_mm[v * f.width as usize + u]
    }

    /// World direction (camera-frame z = 1) of the ray through pixel (u, v).
    fn ray_dir(k: &Intrinsics, pose: &Isometry3<f64>, u: f64, v: f64) -> Vector3<f64> {
        pose.rotation * k.deproject([u, v], 1.0).coords
    }

    /// World point seen at pixel (u, v) of frame `f`.
    fn seen(
        k: &Intrinsics,
        pose: &Isometry3<f64>,
        f: &RenderedFrame,
        u: usize,
        v: usize,
    ) -> Point3<f64> {
        let d = f64::from(depth_at(f, u, v)) / 1000.0;
        pose * k.deproject([u as f64, v as f64], d)
    }

    /// Ray parameter (= camera depth) where `origin + t dir` meets the plane.
    fn plane_t(
        origin: &Point3<f64>,
        dir: &Vector3<f64>,
        point: &Point3<f64>,
        normal: &Vector3<f64>,
    ) -> f64 {
        normal.dot(&(point - origin)) / normal.dot(dir)
    }

    /// Checks the truth's ordering, sampling and length (between `len.0` and `len.1`).
    fn check_truth(truth: &[Point3<f64>], len: (f64, f64)) {
        assert!(
            truth
                .windows(2)
                .all(|w| w[1].y < w[0].y && (w[1] - w[0]).norm() <= 0.001)
        );
        let l = polyline_length(truth);
        assert!(l >= len.0 && l <= len.1, "length {l}");
    }

    /// The centre pixel's depth is `expected(origin, dir)` (m) within 1 mm.
    fn check_centre_depth(
        name: &str,
        pose: &Isometry3<f64>,
        expected: impl Fn(&Point3<f64>, &Vector3<f64>) -> f64,
    ) {
        let k = Intrinsics::d435_848x480();
        let f = render(&scene_by_name(name).unwrap(), &k, pose);
        let origin = Point3::from(pose.translation.vector);
        let t = expected(&origin, &ray_dir(&k, pose, 424.0, 240.0));
        let d = f64::from(depth_at(&f, 424, 240));
        assert!((d - t * 1000.0).abs() <= 1.0, "{name}: {d} mm vs {t} m");
    }

    /// Along the projected truth, the depth jumps from far (above) to near (below) within
    /// 1.5 px of the edge, and the colour changes there too; returns the points checked.
    fn check_acute_edge(name: &str, pose: &Isometry3<f64>) -> usize {
        let k = Intrinsics::d435_848x480();
        let scene = scene_by_name(name).unwrap();
        let f = render(&scene, &k, pose);
        let mut checked = 0;
        let truth = scene.ground_truth().unwrap();
        // Away from the workpiece's ends, where the edge turns down.
        for p in truth[10..truth.len() - 10].iter().step_by(25) {
            let [ue, ve] = k.project(&pose.inverse_transform_point(p)).unwrap();
            let (u, v) = (ue.round() as usize, ve.round() as usize);
            if !(2..846).contains(&u) || !(6..474).contains(&v) {
                continue;
            }
            let near = f64::from(depth_at(&f, u, v + 4));
            let far = f64::from(depth_at(&f, u, v - 4));
            assert!(far > near + 300.0, "{name} at {u},{v}: {far} vs {near}");
            let first_near = (v - 4..=v + 4)
                .find(|&r| f64::from(depth_at(&f, u, r)) < (far + near) / 2.0)
                .unwrap();
            assert!(
                (first_near as f64 - ve).abs() <= 1.5,
                "{name}: {first_near} vs {ve}"
            );
            let c = |r: usize| f.color_rgb[3 * (r * 848 + u)];
            assert!(c(v - 4).abs_diff(c(v + 4)) > 20, "{name} at {u},{v}");
            checked += 1;
        }
        checked
    }

    #[test]
    fn aerostructure_1000_truth_and_render() {
        let truth = scene_by_name(AEROSTRUCTURE_1000)
            .unwrap()
            .ground_truth()
            .unwrap()
            .to_vec();
        check_truth(&truth, (1.0, 1.1));
        assert_eq!(truth[0].y, 0.5);
        assert!((truth[truth.len() - 1].y + 0.5).abs() < 1e-12);
        assert!(
            truth
                .iter()
                .all(|p| p.x == 0.5 && (0.15..=0.25).contains(&p.z))
        );
        let (lo, hi) = truth
            .iter()
            .fold((1.0_f64, 0.0_f64), |(l, h), p| (l.min(p.z), h.max(p.z)));
        assert!(lo < 0.165 && hi > 0.235, "top edge spans {lo}..{hi}");
        let max_slope = truth
            .windows(2)
            .map(|w| ((w[1].z - w[0].z) / (w[1].y - w[0].y)).abs())
            .fold(0.0, f64::max);
        assert!(max_slope < 35_f64.to_radians().tan(), "slope {max_slope}");
        let pose = looking_along_x(Point3::new(0.2, 0.02, 0.15), 0.1);
        check_centre_depth(AEROSTRUCTURE_1000, &pose, |o, d| {
            plane_t(o, d, &Point3::new(0.5, 0.0, 0.0), &Vector3::x())
        });
        let mut checked = 0;
        for y in [0.3, 0.0, -0.3] {
            checked += check_acute_edge(
                AEROSTRUCTURE_1000,
                &looking_along_x(Point3::new(0.2, y, 0.15), 0.0),
            );
        }
        assert!(checked > 40, "{checked}");
    }

    /// A spar `length_m` long along y, centred on y = 0: its truth spans it with a spatially
    /// varying but gentle top edge, and the edge is found from each camera position `ys`.
    fn check_spar(name: &str, length_m: f64, ys: [f64; 4]) {
        let truth = scene_by_name(name)
            .unwrap()
            .ground_truth()
            .unwrap()
            .to_vec();
        check_truth(&truth, (length_m, 1.1 * length_m));
        assert_eq!(truth[0].y, length_m / 2.0);
        assert!((truth[truth.len() - 1].y + length_m / 2.0).abs() < 1e-12);
        let (lo, hi) = truth
            .iter()
            .fold((1.0_f64, 0.0_f64), |(l, h), p| (l.min(p.z), h.max(p.z)));
        assert!(
            lo > 0.15 && hi < 0.26 && hi - lo > 0.06,
            "top edge spans {lo}..{hi}"
        );
        let max_slope = truth
            .windows(2)
            .map(|w| ((w[1].z - w[0].z) / (w[1].y - w[0].y)).abs())
            .fold(0.0, f64::max);
        assert!(max_slope < 30_f64.to_radians().tan(), "slope {max_slope}");
        let mut checked = 0;
        for y in ys {
            checked += check_acute_edge(name, &looking_along_x(Point3::new(0.2, y, 0.15), 0.0));
        }
        assert!(checked > 50, "{checked}");
    }

    #[test]
    fn spar_truth_and_render() {
        check_spar(SPAR, 1.5, [0.6, 0.2, -0.2, -0.6]);
    }

    #[test]
    fn spar_3000_truth_and_render() {
        check_spar(SPAR_3000, 3.0, [1.3, 0.5, -0.4, -1.2]);
    }

    #[test]
    fn perspex_truth_and_render() {
        let truth = scene_by_name(PERSPEX)
            .unwrap()
            .ground_truth()
            .unwrap()
            .to_vec();
        check_truth(&truth, (0.4, 0.45));
        let (first, last) = (truth[0], truth[truth.len() - 1]);
        assert!(first.y == 0.2 && (last.y + 0.2).abs() < 1e-12);
        assert!((first.z - 0.25).abs() < 0.001 && (last.z - 0.25).abs() < 0.001);
        assert!((truth[truth.len() / 2].z - 0.20).abs() < 1e-12);
        // Concave: falls to the middle, then rises.
        let mid = truth.len() / 2;
        assert!(truth[..=mid].windows(2).all(|w| w[1].z < w[0].z));
        assert!(truth[mid..].windows(2).all(|w| w[1].z > w[0].z));
        let pose = looking_along_x(Point3::new(0.2, 0.0, 0.12), -0.1);
        check_centre_depth(PERSPEX, &pose, |o, d| {
            plane_t(o, d, &Point3::new(0.5, 0.0, 0.0), &Vector3::x())
        });
        let checked = check_acute_edge(PERSPEX, &looking_along_x(Point3::new(0.2, 0.0, 0.2), 0.0));
        assert!(checked > 12, "{checked}");
    }

    #[test]
    fn mdf_truth_and_render() {
        let truth = scene_by_name(MDF).unwrap().ground_truth().unwrap().to_vec();
        let arc = 2.0 * 0.6_f64.asin() * 0.5;
        check_truth(&truth, (arc - 1e-6, arc + 1e-6));
        let centre = Point3::new(1.0, 0.0, 0.25);
        assert!(
            truth
                .iter()
                .all(|p| p.z == 0.25 && ((p - centre).norm() - 0.5).abs() < 1e-12)
        );
        assert!((truth[0].y - 0.3).abs() < 1e-12 && (truth[0].x - 0.6).abs() < 1e-12);
        assert!((truth[truth.len() / 2].x - 0.5).abs() < 1e-9);
        let pose = looking_along_x(Point3::new(0.2, 0.03, 0.15), -0.1);
        check_centre_depth(MDF, &pose, |o, d| {
            // |(o + t d - c).xy| = 0.5, nearer root.
            let (ox, oy) = (o.x - 1.0, o.y);
            let a = d.x * d.x + d.y * d.y;
            let b = ox * d.x + oy * d.y;
            let c = ox * ox + oy * oy - 0.25;
            (-b - (b * b - a * c).sqrt()) / a
        });
        let checked = check_acute_edge(MDF, &looking_along_x(Point3::new(0.2, 0.0, 0.2), 0.0));
        assert!(checked > 15, "{checked}");
    }

    #[test]
    fn cuboid_cylinder_truth_depth_and_curve_start() {
        for (name, yaw) in [
            (CUBOID_CYLINDER, 0.0),
            (CUBOID_CYLINDER_30, 30_f64.to_radians()),
        ] {
            let scene = scene_by_name(name).unwrap();
            let truth = scene.ground_truth().unwrap();
            check_truth(truth, (1.0 - 1e-9, 1.0 + 1e-9));
            let piece = cuboid_cylinder_pose(yaw);
            let (s, c) = yaw.sin_cos();
            assert!((truth[0] - Point3::new(1.0 - 0.5 * s, 0.5 * c, 0.5)).norm() < 1e-12);
            assert!(
                (truth[truth.len() - 1] - Point3::new(1.0 + 0.5 * s, -0.5 * c, 0.5)).norm() < 1e-12
            );
            // Camera 0.5 m in front of the face centre, 0.3 m up, square to the face (the
            // paper's setup).
            let pose = looking_along_x(piece * Point3::new(-0.5, 0.05, 0.3), yaw);
            let normal = piece.rotation * -Vector3::x();
            let front = piece * Point3::origin();
            check_centre_depth(name, &pose, |o, d| plane_t(o, d, &front, &normal));
            // Below the truth the front face is flat; 40 px above it has curved away.
            let k = Intrinsics::d435_848x480();
            let f = render(&scene, &k, &pose);
            let off_plane = |p: Point3<f64>| normal.dot(&(front - p));
            let mut checked = 0;
            for p in truth[20..truth.len() - 20].iter().step_by(25) {
                let [ue, ve] = k.project(&pose.inverse_transform_point(p)).unwrap();
                let (u, v) = (ue.round() as usize, ve.round() as usize);
                if !(2..846).contains(&u) || !(45..470).contains(&v) {
                    continue;
                }
                let below = off_plane(seen(&k, &pose, &f, u, v + 5));
                let near = off_plane(seen(&k, &pose, &f, u, v - 2));
                assert!(
                    below.abs() < 0.001 && near.abs() < 0.001,
                    "{name} at {u},{v}: {below} {near}"
                );
                let above = off_plane(seen(&k, &pose, &f, u, v - 40));
                assert!(above > 0.003, "{name} at {u},{v}: {above}");
                checked += 1;
            }
            assert!(checked > 20, "{name}: {checked}");
        }
    }
    #[test]
    fn box_truth_render_and_side_faces() {
        let scene = scene_by_name(BOX).unwrap();
        let truth = scene.ground_truth().unwrap();
        check_truth(truth, (1.0 - 1e-9, 1.0 + 1e-9));
        assert_eq!(truth[0], Point3::new(0.6, 0.5, 0.5));
        assert_eq!(truth[truth.len() - 1], Point3::new(0.6, -0.5, 0.5));
        // From in front, below the top: the front face's depth, the edge's jump.
        let pose = looking_along_x(Point3::new(0.0, 0.05, 0.3), 0.1);
        check_centre_depth(BOX, &pose, |o, d| {
            plane_t(o, d, &Point3::new(0.6, 0.0, 0.0), &Vector3::x())
        });
        let checked = check_acute_edge(BOX, &looking_along_x(Point3::new(0.0, 0.0, 0.35), 0.0));
        assert!(checked > 40, "{checked}");
        // From off to +y, below the top: the +y side face is seen beside the front, 0.3 m deep,
        // in a different shade.
        let k = Intrinsics::d435_848x480();
        let pose = looking_along_x(Point3::new(0.0, 0.9, 0.35), 0.0);
        let f = render(&scene, &k, &pose);
        let pixel = |p: Point3<f64>| {
            let [u, v] = k.project(&pose.inverse_transform_point(&p)).unwrap();
            (u.round() as usize, v.round() as usize)
        };
        let (us, vs) = pixel(Point3::new(0.75, 0.5, 0.25));
        let side = seen(&k, &pose, &f, us, vs);
        assert!(
            (side.y - 0.5).abs() < 0.002 && (side.x - 0.75).abs() < 0.01,
            "{side}"
        );
        let (uf, vf) = pixel(Point3::new(0.6, 0.4, 0.25));
        let front = seen(&k, &pose, &f, uf, vf);
        assert!((front.x - 0.6).abs() < 0.002, "{front}");
        let c = |u: usize, v: usize| f.color_rgb[3 * (v * 848 + u)];
        assert!(c(us, vs).abs_diff(c(uf, vf)) > 20);
        // The top face, seen from above, is lit differently from the front.
        let pose = looking_along_x(Point3::new(-0.6, 0.0, 0.9), 0.0);
        let f = render(&scene, &k, &pose);
        let (ut, vt) = {
            let [u, v] = k
                .project(&pose.inverse_transform_point(&Point3::new(0.75, 0.0, 0.5)))
                .unwrap();
            (u.round() as usize, v.round() as usize)
        };
        assert!((seen(&k, &pose, &f, ut, vt).z - 0.5).abs() < 0.002);
        let (ub, vb) = {
            let [u, v] = k
                .project(&pose.inverse_transform_point(&Point3::new(0.6, 0.0, 0.3)))
                .unwrap();
            (u.round() as usize, v.round() as usize)
        };
        assert!((seen(&k, &pose, &f, ub, vb).x - 0.6).abs() < 0.002);
        let c = |u: usize, v: usize| f.color_rgb[3 * (v * 848 + u)];
        assert!(c(ut, vt).abs_diff(c(ub, vb)) > 20);
    }

    #[test]
    fn rounded_block_truth_and_curve_start() {
        let scene = scene_by_name(ROUNDED_BLOCK).unwrap();
        let truth = scene.ground_truth().unwrap();
        check_truth(truth, (0.5 - 1e-9, 0.5 + 1e-9));
        assert_eq!(truth[0], Point3::new(0.5, 0.25, 0.2));
        assert_eq!(truth[truth.len() - 1], Point3::new(0.5, -0.25, 0.2));
        let pose = looking_along_x(Point3::new(0.1, 0.0, 0.2), 0.0);
        check_centre_depth(ROUNDED_BLOCK, &pose, |o, d| {
            plane_t(o, d, &Point3::new(0.5, 0.0, 0.0), &Vector3::x())
        });
        // Seen points: flat front below the truth, on the quarter-cylinder above it (on the
        // circle about the axis), flat top beyond it.
        let k = Intrinsics::d435_848x480();
        let pose = looking_along_x(Point3::new(0.1, 0.05, 0.35), 0.0);
        let f = render(&scene, &k, &pose);
        let at = |p: Point3<f64>| {
            let [u, v] = k.project(&pose.inverse_transform_point(&p)).unwrap();
            seen(&k, &pose, &f, u.round() as usize, v.round() as usize)
        };
        let below = at(Point3::new(0.5, 0.0, 0.15));
        assert!((below.x - 0.5).abs() < 0.002, "{below}");
        let a = 60_f64.to_radians();
        let on_arc = at(Point3::new(
            0.56 - 0.06 * a.cos(),
            0.0,
            0.2 + 0.06 * a.sin(),
        ));
        let r = ((on_arc.x - 0.56).powi(2) + (on_arc.z - 0.2).powi(2)).sqrt();
        assert!(
            (r - 0.06).abs() < 0.002 && on_arc.x > 0.5 && on_arc.z > 0.2,
            "{on_arc}"
        );
        let top = at(Point3::new(0.7, 0.0, 0.26));
        assert!((top.z - 0.26).abs() < 0.002, "{top}");
    }
}
