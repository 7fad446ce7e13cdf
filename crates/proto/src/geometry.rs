//! Conversions between wire geometry (`Vec3`, `Pose`) and nalgebra types.

use crate::v1::{Pose, Vec3};
use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion};

pub fn vec3_from_point(p: &Point3<f64>) -> Vec3 {
    Vec3 {
        x: p.x,
        y: p.y,
        z: p.z,
    }
}

pub fn point_from_vec3(v: &Vec3) -> Point3<f64> {
    Point3::new(v.x, v.y, v.z)
}

pub fn pose_from_isometry(t: &Isometry3<f64>) -> Pose {
    let q = t.rotation.quaternion();
    Pose {
        translation: Some(Vec3 {
            x: t.translation.x,
            y: t.translation.y,
            z: t.translation.z,
        }),
        qw: q.w,
        qx: q.i,
        qy: q.j,
        qz: q.k,
    }
}

/// The pose as an isometry; `None` if the translation is missing or the quaternion is not finite
/// or has zero length (a malformed message).
pub fn isometry_from_pose(p: &Pose) -> Option<Isometry3<f64>> {
    let t = p.translation.as_ref()?;
    let q = Quaternion::new(p.qw, p.qx, p.qy, p.qz);
    let values = [t.x, t.y, t.z, p.qw, p.qx, p.qy, p.qz];
    if values.iter().any(|v| !v.is_finite()) || q.norm() < 1e-9 {
        return None;
    }
    Some(Isometry3::from_parts(
        Translation3::new(t.x, t.y, t.z),
        UnitQuaternion::from_quaternion(q),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn pose_round_trip() {
        let t = Isometry3::new(Vector3::new(0.1, -0.2, 0.3), Vector3::new(0.4, 0.5, -0.6));
        let back = isometry_from_pose(&pose_from_isometry(&t)).unwrap();
        assert!((back.to_homogeneous() - t.to_homogeneous()).norm() < 1e-12);
    }

    #[test]
    fn malformed_pose_is_rejected() {
        let mut p = pose_from_isometry(&Isometry3::identity());
        p.qw = 0.0;
        assert!(isometry_from_pose(&p).is_none());
        let mut p = pose_from_isometry(&Isometry3::identity());
        p.translation = None;
        assert!(isometry_from_pose(&p).is_none());
        let mut p = pose_from_isometry(&Isometry3::identity());
        p.qx = f64::NAN;
        assert!(isometry_from_pose(&p).is_none());
    }
}
