//! The simulated camera rig of the experiments: where the camera stands and what it sees.

use edgetrace_detect::ImageView;
use edgetrace_sim::RenderedFrame;
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// T_world_camera for a camera at `position` looking along `forward` (horizontal), image-down
/// = world -z: the D435 optical frame (x right, y down, z forward).
pub fn camera_looking(position: Point3<f64>, forward: Vector3<f64>) -> Isometry3<f64> {
    let z = forward.normalize();
    let y = -Vector3::z();
    let x = y.cross(&z);
    let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    Isometry3::from_parts(
        Translation3::from(position.coords),
        UnitQuaternion::from_rotation_matrix(&rotation),
    )
}

/// A rendered frame as the detector's input (the simulator's depth is in millimetres).
pub fn view(frame: &RenderedFrame) -> ImageView<'_> {
    ImageView {
        width: frame.width,
        height: frame.height,
        color_rgb: &frame.color_rgb,
        depth: &frame.depth_mm,
        depth_scale_m: 0.001,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn looking_along_x_puts_image_right_at_minus_y() {
        let t = camera_looking(Point3::new(0.0, 0.0, 0.5), Vector3::x());
        assert!((t.rotation * Vector3::x() - (-Vector3::y())).norm() < 1e-12);
        assert!((t.rotation * Vector3::y() - (-Vector3::z())).norm() < 1e-12);
        assert!((t.rotation * Vector3::z() - Vector3::x()).norm() < 1e-12);
        assert!((t * Point3::origin() - Point3::new(0.0, 0.0, 0.5)).norm() < 1e-12);
    }
}
