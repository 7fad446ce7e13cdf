//! An office corner like the one in the real D435 frames of the shared data folder
//! (`realsense-d435-office`), for comparing simulated depth with real depth: a back wall at
//! 1.78 m filling the image's left half, a side wall receding from 1.33 m at the corner to
//! 0.3 m at the image's right border, a gap beyond the corner showing a far wall at 2.6 m, a
//! post at 0.7 m and a box at 1.4 m in front of the back wall, seen by a camera looking
//! straight at the back wall. Described in the camera's optical frame (x right, y down, z
//! forward, metres); the scene itself is in the usual world frame (z up).

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::scene::{Scene, Surface};
use crate::shapes::Shape;

/// World axes of the camera's optical axes: x right = world −y, y down = world −z, z forward
/// = world +x.
fn optical_axes() -> Matrix3<f64> {
    Matrix3::from_columns(&[-Vector3::y(), -Vector3::z(), Vector3::x()])
}

/// The camera pose the scene is built for: at the world origin, looking along world +x.
pub fn office_camera() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(optical_axes())),
    )
}

/// A box given in the camera frame: centre, half extents along the camera axes turned by
/// `yaw` (radians) about the camera's y axis.
fn camera_box(centre: [f64; 3], half: [f64; 3], yaw: f64, albedo: f64) -> Surface {
    let axes = optical_axes();
    let turn = Rotation3::from_axis_angle(&Vector3::y_axis(), yaw).into_inner();
    let rotation = axes * turn;
    let pose = Isometry3::from_parts(
        Translation3::from(axes * Vector3::from(centre)),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rotation)),
    );
    Surface {
        shape: Shape::oriented_box(&pose, Vector3::from(half)),
        albedo: [albedo; 3],
    }
}

/// The office corner (see the module comment), for [`office_camera`].
pub fn office_scene() -> Scene {
    // The side wall runs from the corner (x 0.09, z 1.33) towards the camera's right.
    let (corner_x, corner_z) = (0.09_f64, 1.33_f64);
    let along = Vector3::new(0.21, 0.0, -0.93).normalize();
    let length = 1.25;
    let centre = Vector3::new(corner_x, 0.0, corner_z) + along * (length / 2.0);
    let yaw = along.x.atan2(along.z);
    let surfaces = vec![
        // Far wall beyond the corner.
        camera_box([0.0, 0.0, 2.65], [5.0, 5.0, 0.05], 0.0, 150.0),
        // Back wall, right edge at the image centre.
        camera_box([-1.5, 0.0, 1.80], [1.5, 3.0, 0.02], 0.0, 200.0),
        // Side wall: local z along the wall, local x its thickness.
        camera_box(
            [centre.x, 0.0, centre.z],
            [0.02, 3.0, length / 2.0],
            yaw,
            180.0,
        ),
        // A post in front of the back wall, from the image's upper third down.
        camera_box([-0.075, 1.4, 0.72], [0.025, 1.55, 0.02], 0.0, 90.0),
        // A box on the floor in front of the back wall.
        camera_box([-0.175, 1.0, 1.5], [0.155, 0.5, 0.1], 0.0, 120.0),
    ];
    Scene::flat_lit("office-corner", surfaces)
}
