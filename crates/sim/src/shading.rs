//! Lambertian shading: one directional light plus ambient, so faces with different normals get
//! different brightness.

use nalgebra::{Unit, Vector3};

/// Diffuse surface colour, linear 0..255 per channel.
pub(crate) type Albedo = [f64; 3];

/// A directional light and an ambient term.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Lighting {
    /// Unit vector from surfaces towards the light.
    pub to_light: Unit<Vector3<f64>>,
    pub ambient: f64,
    pub diffuse: f64,
}

impl Lighting {
    /// Colour of a surface with this albedo and unit normal.
    pub fn shade(&self, albedo: &Albedo, normal: &Vector3<f64>) -> [f64; 3] {
        let k = self.ambient + self.diffuse * normal.dot(&self.to_light).max(0.0);
        albedo.map(|a| a * k)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn facing_the_light_is_brighter() {
        let l = Lighting {
            to_light: Unit::new_normalize(Vector3::new(0.0, 0.0, 1.0)),
            ambient: 0.3,
            diffuse: 0.7,
        };
        let up = l.shade(&[100.0; 3], &Vector3::z());
        let side = l.shade(&[100.0; 3], &Vector3::x());
        assert!((up[0] - 100.0).abs() < 1e-12 && (side[0] - 30.0).abs() < 1e-12);
    }
}
