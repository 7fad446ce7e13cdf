//! Obtuse edges, where the curve starts (sections 3.3 and 4.2.2): a 1 x 0.5 x 0.5 m cuboid with a
//! semi-cylinder on top, the camera 30 cm above the ground, at 1 m and at 0.75 m from its face,
//! and with the workpiece turned 30°. The line where the flat face starts to curve is detected
//! with D435 depth noise and compared with the true line. The paper was 43 mm off at 1 m, 46 mm
//! at 0.75 m and 20–40 mm at 30°.

use crate::rig::camera_looking;
use crate::{EvalOptions, Row};
use edgetrace_detect::{ObtuseConfig, detect_obtuse};
use edgetrace_optics::Intrinsics;
use edgetrace_sim::{NoiseModel, render_noisy, scene_by_name};
use nalgebra::{Point3, Vector3};

/// Target error in all three setups, millimetres.
pub const TARGET_MM: f64 = 3.0;
/// The camera's height above the ground, metres (the paper's 30 cm).
const CAMERA_HEIGHT_M: f64 = 0.3;
/// Where the workpiece's front face is (scene frame, x), metres.
const FACE_X_M: f64 = 1.0;

/// One setup: its name, the scene, the camera's distance from the face, the paper's figure.
const SETUPS: [(&str, &str, f64, &str); 3] = [
    ("at 1 m", "cuboid-cylinder", 1.0, "43 mm"),
    ("at 0.75 m", "cuboid-cylinder", 0.75, "46 mm"),
    ("turned 30° at 1 m", "cuboid-cylinder-30", 1.0, "20–40 mm"),
];

/// RMS and max distance (mm) of the detected curve start to the true line, and the coverage.
pub fn measure(
    scene: &str,
    distance_m: f64,
    seed: u64,
) -> anyhow::Result<edgetrace_accuracy::Accuracy> {
    let scene = scene_by_name(scene)?;
    let intrinsics = Intrinsics::d435_848x480();
    let pose = camera_looking(
        Point3::new(FACE_X_M - distance_m, 0.0, CAMERA_HEIGHT_M),
        Vector3::x(),
    );
    let frame = render_noisy(&scene, &intrinsics, &pose, &NoiseModel::d435(), seed);
    let view = crate::rig::view(&frame);
    let edge = detect_obtuse(&view, &intrinsics, &ObtuseConfig::default())?;
    let world: Vec<Point3<f64>> = edge.points_camera.iter().map(|p| pose * p).collect();
    let truth = scene
        .ground_truth()
        .ok_or_else(|| anyhow::anyhow!("{} has no ground truth", scene.name()))?;
    Ok(edgetrace_accuracy::accuracy(&world, truth, 0.005)?)
}

pub fn run(options: &EvalOptions, progress: &dyn Fn(&str)) -> anyhow::Result<Vec<Row>> {
    let setups = if options.quick {
        &SETUPS[..1]
    } else {
        &SETUPS[..]
    };
    let mut rows = Vec::new();
    for (i, (name, scene, distance, paper)) in setups.iter().enumerate() {
        progress(&format!("obtuse edge {name}"));
        let (ours, pass) = match measure(scene, *distance, i as u64 + 1) {
            Ok(a) => (
                format!(
                    "RMS {:.2} mm, max {:.2} mm, {} points",
                    a.rms_mm, a.max_mm, a.points
                ),
                a.rms_mm <= TARGET_MM,
            ),
            Err(e) => (format!("failed: {e}"), false),
        };
        rows.push(Row {
            experiment: format!("Obtuse edge: where the curve starts, {name} (4.2.2)"),
            paper: (*paper).into(),
            ours,
            target: format!("≤ {TARGET_MM} mm"),
            pass,
        });
    }
    Ok(rows)
}
