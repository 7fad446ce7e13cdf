//! Scene primitives and their ray intersections: an infinite plane, an oriented box and a
//! profiled plate (a thin plate whose top edge height follows a [`HeightProfile`]).

use nalgebra::{Isometry3, Matrix3, Point3, Unit, Vector3};

use crate::profile::HeightProfile;
use crate::ray::{Hit, Ray, T_MIN};

/// Steps of at most this length (m, in the plate's y-z plane) when searching a ray for the
/// plate's curved top surface.
const TOP_SEARCH_STEP: f64 = 0.002;
/// Upper bound on search steps per ray.
const TOP_SEARCH_MAX_STEPS: usize = 4096;
/// Bisection iterations refining a top-surface hit (2 mm / 2^24 is far below 1 µm).
const TOP_BISECTIONS: usize = 24;

/// A solid or surface the renderer can hit.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Shape {
    /// Infinite plane through `point`; `normal` is the side that gets shaded.
    Plane {
        point: Point3<f64>,
        normal: Unit<Vector3<f64>>,
    },
    /// Box centred on its placement's origin with the given half extents along its local axes.
    OrientedBox {
        placement: Placement,
        half_extents: Vector3<f64>,
    },
    /// Plate in local coordinates (mapped to the world by `placement`): front face x = 0 (facing
    /// -x), back face x = `thickness`, y over `y_range`, from z = `bottom` up to z = `top(y)`.
    /// `top_max` bounds `top` over `y_range`.
    ProfiledPlate {
        placement: Placement,
        thickness: f64,
        y_range: [f64; 2],
        bottom: f64,
        top: HeightProfile,
        top_max: f64,
    },
}

/// A rigid placement kept as a rotation matrix (cheaper per ray than a quaternion), with a
/// world-space bounding sphere of the local box `min..max` for a division-free early reject.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Placement {
    rotation: Matrix3<f64>,
    translation: Vector3<f64>,
    bound_centre: Point3<f64>,
    bound_radius2: f64,
}

impl Placement {
    fn new(pose: &Isometry3<f64>, min: &Vector3<f64>, max: &Vector3<f64>) -> Self {
        let centre = Point3::from((min + max) / 2.0);
        Self {
            rotation: pose.rotation.to_rotation_matrix().into_inner(),
            translation: pose.translation.vector,
            bound_centre: pose * centre,
            bound_radius2: ((max - min) / 2.0).norm_squared() * (1.0 + 1e-9),
        }
    }

    /// False only if the ray (t > 0) certainly misses the bounding sphere.
    fn may_hit(&self, ray: &Ray) -> bool {
        let oc = self.bound_centre - ray.origin;
        let b = oc.dot(&ray.dir);
        let c = oc.norm_squared() - self.bound_radius2;
        (b >= 0.0 || c <= 0.0) && b * b >= ray.dir.norm_squared() * c
    }

    fn ray_to_local(&self, ray: &Ray) -> Ray {
        Ray {
            origin: Point3::from(
                self.rotation
                    .tr_mul(&(ray.origin.coords - self.translation)),
            ),
            dir: self.rotation.tr_mul(&ray.dir),
        }
    }

    fn hit_to_world(&self, hit: Hit) -> Hit {
        Hit {
            t: hit.t,
            normal: self.rotation * hit.normal,
        }
    }
}

impl Shape {
    /// A box centred on `pose`'s origin.
    pub fn oriented_box(pose: &Isometry3<f64>, half_extents: Vector3<f64>) -> Self {
        Shape::OrientedBox {
            placement: Placement::new(pose, &-half_extents, &half_extents),
            half_extents,
        }
    }

    /// The plate primitive, with its height bound precomputed. `y_range` is `[low, high]`.
    pub fn profiled_plate(
        pose: &Isometry3<f64>,
        thickness: f64,
        y_range: [f64; 2],
        bottom: f64,
        top: HeightProfile,
    ) -> Self {
        let top_max = top.max_over(y_range[0], y_range[1]);
        let min = Vector3::new(0.0, y_range[0], bottom);
        let max = Vector3::new(thickness, y_range[1], top_max);
        Shape::ProfiledPlate {
            placement: Placement::new(pose, &min, &max),
            thickness,
            y_range,
            bottom,
            top,
            top_max,
        }
    }

    /// Nearest hit with `t > T_MIN`, if any.
    pub fn intersect(&self, ray: &Ray) -> Option<Hit> {
        match self {
            Shape::Plane { point, normal } => intersect_plane(ray, point, normal),
            Shape::OrientedBox {
                placement,
                half_extents,
            } => {
                if !placement.may_hit(ray) {
                    return None;
                }
                let local = placement.ray_to_local(ray);
                let (t, _, normal) = slab(&local, &(-half_extents), half_extents)?;
                Some(placement.hit_to_world(Hit { t, normal }))
            }
            Shape::ProfiledPlate {
                placement,
                thickness,
                y_range,
                bottom,
                top,
                top_max,
            } => {
                if !placement.may_hit(ray) {
                    return None;
                }
                let local = placement.ray_to_local(ray);
                let min = Vector3::new(0.0, y_range[0], *bottom);
                let max = Vector3::new(*thickness, y_range[1], *top_max);
                let hit = intersect_plate(&local, &min, &max, top)?;
                Some(placement.hit_to_world(hit))
            }
        }
    }
}

fn intersect_plane(ray: &Ray, point: &Point3<f64>, normal: &Unit<Vector3<f64>>) -> Option<Hit> {
    let denom = normal.dot(&ray.dir);
    if denom.abs() < 1e-15 {
        return None;
    }
    let t = normal.dot(&(point - ray.origin)) / denom;
    (t > T_MIN).then_some(Hit {
        t,
        normal: normal.into_inner(),
    })
}

/// Ray against an axis-aligned box: `(t_first, t_last, normal of the face at t_first)` with
/// `t_first` clamped to `T_MIN`; `None` if the box is missed or behind.
fn slab(ray: &Ray, min: &Vector3<f64>, max: &Vector3<f64>) -> Option<(f64, f64, Vector3<f64>)> {
    let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
    let mut normal = Vector3::zeros();
    for axis in 0..3 {
        let (o, d) = (ray.origin[axis], ray.dir[axis]);
        if d == 0.0 {
            if o < min[axis] || o > max[axis] {
                return None;
            }
            continue;
        }
        let inv = 1.0 / d;
        let (a, b) = ((min[axis] - o) * inv, (max[axis] - o) * inv);
        let (near, far) = if a < b { (a, b) } else { (b, a) };
        if near > t0 {
            t0 = near;
            normal = Vector3::zeros();
            normal[axis] = -d.signum();
        }
        t1 = t1.min(far);
    }
    let t0 = t0.max(T_MIN);
    (t0 <= t1).then_some((t0, t1, normal))
}

/// Ray against the plate (box `min..max` cut by the top profile), in plate coordinates.
fn intersect_plate(
    ray: &Ray,
    min: &Vector3<f64>,
    max: &Vector3<f64>,
    top: &HeightProfile,
) -> Option<Hit> {
    let (t0, t1, entry_normal) = slab(ray, min, max)?;
    let solid = |t: f64| {
        let p = ray.at(t);
        p.z <= top.height(p.y)
    };
    if solid(t0) {
        return Some(Hit {
            t: t0,
            normal: entry_normal,
        });
    }
    let span = ray.dir.yz().norm() * (t1 - t0);
    let steps = ((span / TOP_SEARCH_STEP).ceil() as usize).clamp(1, TOP_SEARCH_MAX_STEPS);
    let dt = (t1 - t0) / steps as f64;
    let mut before = t0;
    for i in 1..=steps {
        let after = t0 + dt * i as f64;
        if solid(after) {
            let (mut lo, mut hi) = (before, after);
            for _ in 0..TOP_BISECTIONS {
                let mid = 0.5 * (lo + hi);
                if solid(mid) {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            let y = ray.at(hi).y;
            let normal = Vector3::new(0.0, -top.derivative(y), 1.0).normalize();
            return Some(Hit { t: hi, normal });
        }
        before = after;
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::profile::Bump;
    use nalgebra::Translation3;

    fn ray(o: [f64; 3], d: [f64; 3]) -> Ray {
        Ray {
            origin: Point3::from(o),
            dir: Vector3::from(d),
        }
    }

    fn plate() -> Shape {
        Shape::profiled_plate(
            &Isometry3::from_parts(Translation3::new(0.5, 0.0, 0.0), Default::default()),
            0.003,
            [-0.3, 0.3],
            0.05,
            HeightProfile {
                base: 0.2,
                slope: 0.1,
                bumps: vec![Bump {
                    centre: 0.0,
                    width: 0.05,
                    amplitude: 0.02,
                }],
            },
        )
    }

    #[test]
    fn plane_hit_and_miss() {
        let floor = Shape::Plane {
            point: Point3::origin(),
            normal: Vector3::z_axis(),
        };
        let hit = floor
            .intersect(&ray([0.0, 0.0, 2.0], [0.0, 0.0, -0.5]))
            .unwrap();
        assert!((hit.t - 4.0).abs() < 1e-12 && hit.normal == Vector3::z());
        assert!(
            floor
                .intersect(&ray([0.0, 0.0, 2.0], [0.0, 0.0, 1.0]))
                .is_none()
        );
        assert!(
            floor
                .intersect(&ray([0.0, 0.0, 2.0], [1.0, 0.0, 0.0]))
                .is_none()
        );
    }

    #[test]
    fn oriented_box_faces() {
        let rot = nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.3);
        let b = Shape::oriented_box(
            &Isometry3::from_parts(Translation3::new(1.0, 0.0, 0.0), rot),
            Vector3::new(0.1, 0.2, 0.3),
        );
        let hit = b
            .intersect(&ray([1.0, 0.0, 1.0], [0.0, 0.0, -1.0]))
            .unwrap();
        assert!((hit.t - 0.7).abs() < 1e-12 && (hit.normal - Vector3::z()).norm() < 1e-12);
        let hit = b.intersect(&ray([0.0, 0.0, 0.0], [1.0, 0.0, 0.0])).unwrap();
        assert!((hit.t - (1.0 - 0.1 / 0.3_f64.cos())).abs() < 1e-12);
        assert!((hit.normal - rot * -Vector3::x()).norm() < 1e-12);
        assert!(
            b.intersect(&ray([0.0, 0.0, 0.5], [1.0, 0.0, 0.0]))
                .is_none()
        );
    }

    #[test]
    fn plate_front_face_below_the_top_and_miss_above() {
        let p = plate();
        let hit = p.intersect(&ray([0.0, 0.1, 0.2], [1.0, 0.0, 0.0])).unwrap();
        assert!((hit.t - 0.5).abs() < 1e-12 && hit.normal == -Vector3::x());
        // Top at y = 0.1 is 0.2 + 0.01 + 0.02 e^-2 = 0.2127.
        assert!(
            p.intersect(&ray([0.0, 0.1, 0.215], [1.0, 0.0, 0.0]))
                .is_none()
        );
        assert!(
            p.intersect(&ray([0.0, 0.1, 0.212], [1.0, 0.0, 0.0]))
                .is_some()
        );
        assert!(
            p.intersect(&ray([0.0, 0.31, 0.1], [1.0, 0.0, 0.0]))
                .is_none()
        );
        assert!(
            p.intersect(&ray([0.0, 0.1, 0.04], [1.0, 0.0, 0.0]))
                .is_none()
        );
    }

    #[test]
    fn plate_top_surface_from_above() {
        let p = plate();
        let hit = p
            .intersect(&ray([0.5015, 0.0, 1.0], [0.0, 0.0, -1.0]))
            .unwrap();
        assert!((hit.t - (1.0 - 0.22)).abs() < 1e-9);
        // At y = 0 the bump's slope cancels nothing: dz/dy = 0.1.
        let expected = Vector3::new(0.0, -0.1, 1.0).normalize();
        assert!((hit.normal - expected).norm() < 1e-9);
    }
}
