//! Rays and ray hits shared by the shapes and the renderer.

use nalgebra::{Point3, Vector3};

/// A ray `origin + t * dir`; `dir` need not be unit length (the renderer uses camera-frame
/// `(x, y, 1)` directions so that `t` is the camera-frame depth).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Ray {
    pub origin: Point3<f64>,
    pub dir: Vector3<f64>,
}

impl Ray {
    pub fn at(&self, t: f64) -> Point3<f64> {
        self.origin + self.dir * t
    }
}

/// The nearest intersection with a surface: ray parameter and unit outward normal.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Hit {
    pub t: f64,
    pub normal: Vector3<f64>,
}

/// Hits closer than this ray parameter are ignored (self-intersection guard).
pub(crate) const T_MIN: f64 = 1e-9;
