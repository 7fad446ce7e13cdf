//! A scene: surfaces with albedos, the lighting, and the workpiece's true edge.

use nalgebra::Point3;

use crate::ray::{Hit, Ray};
use crate::shading::{Albedo, Lighting};
use crate::shapes::Shape;

/// One primitive with its colour.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Surface {
    pub shape: Shape,
    pub albedo: Albedo,
}

/// A simulated cell's surroundings and workpiece, world frame (z up, metres).
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    pub(crate) name: String,
    pub(crate) surfaces: Vec<Surface>,
    pub(crate) lighting: Lighting,
    pub(crate) ground_truth: Option<Vec<Point3<f64>>>,
}

impl Scene {
    /// A scene of `surfaces` under flat light (ambient only: every surface shows its albedo),
    /// with no true edge.
    pub(crate) fn flat_lit(name: &str, surfaces: Vec<Surface>) -> Self {
        Self {
            name: name.to_owned(),
            surfaces,
            lighting: Lighting {
                to_light: nalgebra::Vector3::z_axis(),
                ambient: 1.0,
                diffuse: 0.0,
            },
            ground_truth: None,
        }
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    /// The true edge the job should trace, world frame, ordered in trace direction, sampled
    /// every <= 1 mm. None for scenes without one.
    pub fn ground_truth(&self) -> Option<&[Point3<f64>]> {
        self.ground_truth.as_deref()
    }

    /// Nearest surface hit by the ray: its index in `surfaces` and the hit.
    pub(crate) fn trace(&self, ray: &Ray) -> Option<(usize, Hit)> {
        self.surfaces
            .iter()
            .enumerate()
            .filter_map(|(i, s)| s.shape.intersect(ray).map(|h| (i, h)))
            .min_by(|a, b| a.1.t.total_cmp(&b.1.t))
    }

    /// Shaded colour of a hit on surface `index`.
    pub(crate) fn shade(&self, index: usize, hit: &Hit) -> [f64; 3] {
        self.lighting
            .shade(&self.surfaces[index].albedo, &hit.normal)
    }
}
