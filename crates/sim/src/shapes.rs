//! Scene primitives and their ray intersections: an infinite plane, an oriented box, a
//! profiled plate (a thin plate whose top edge height follows a [`HeightProfile`]) and a
//! cylindrical sector (a solid or a curved sheet cut from a cylinder: half-cylinders, bent
//! boards).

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
/// Slack (m, rad) when testing whether a candidate hit lies on a sector's boundary.
const SECTOR_EPS: f64 = 1e-9;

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
    /// Solid in local coordinates (mapped to the world by `placement`) between the cylinders of
    /// radius `radii[0]` (0 for a solid cylinder) and `radii[1]` about the local z axis, at
    /// azimuths `start..start + span` (radians from local +x towards +y, span <= 2π) and
    /// heights `z_range`.
    Sector {
        placement: Placement,
        radii: [f64; 2],
        start: f64,
        span: f64,
        z_range: [f64; 2],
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

    /// The sector primitive; see [`Shape::Sector`].
    pub fn sector(
        pose: &Isometry3<f64>,
        radii: [f64; 2],
        start: f64,
        span: f64,
        z_range: [f64; 2],
    ) -> Self {
        let r = radii[1];
        Shape::Sector {
            placement: Placement::new(
                pose,
                &Vector3::new(-r, -r, z_range[0]),
                &Vector3::new(r, r, z_range[1]),
            ),
            radii,
            start,
            span,
            z_range,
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
            Shape::Sector {
                placement,
                radii,
                start,
                span,
                z_range,
            } => {
                if !placement.may_hit(ray) {
                    return None;
                }
                let local = placement.ray_to_local(ray);
                let sector = SectorBounds {
                    radii: *radii,
                    start: *start,
                    span: *span,
                    z_range: *z_range,
                };
                Some(placement.hit_to_world(sector.intersect(&local)?))
            }
        }
    }
}

/// A sector's bounds in its local frame.
struct SectorBounds {
    radii: [f64; 2],
    start: f64,
    span: f64,
    z_range: [f64; 2],
}

impl SectorBounds {
    fn in_azimuth(&self, x: f64, y: f64) -> bool {
        let rel = (y.atan2(x) - self.start).rem_euclid(std::f64::consts::TAU);
        rel <= self.span + SECTOR_EPS || rel >= std::f64::consts::TAU - SECTOR_EPS
    }

    fn in_radius(&self, x: f64, y: f64) -> bool {
        let r2 = x * x + y * y;
        let (lo, hi) = (self.radii[0] - SECTOR_EPS, self.radii[1] + SECTOR_EPS);
        r2 >= lo.max(0.0).powi(2) && r2 <= hi * hi
    }

    fn in_height(&self, z: f64) -> bool {
        z >= self.z_range[0] - SECTOR_EPS && z <= self.z_range[1] + SECTOR_EPS
    }

    /// Nearest boundary crossing: the ray's entry into the solid from outside. Each bounding
    /// surface (outer and inner cylinder, bottom and top, the two end half-planes) is tried
    /// and a crossing counts if it lies within the other bounds.
    fn intersect(&self, ray: &Ray) -> Option<Hit> {
        let (o, d) = (ray.origin, ray.dir);
        let mut best: Option<Hit> = None;
        let mut consider = |t: f64, normal: Vector3<f64>| {
            if t > T_MIN && best.is_none_or(|b| t < b.t) {
                best = Some(Hit { t, normal });
            }
        };
        // Cylinders: |(o + t d).xy| = r; outward normal away from the axis on the outer one,
        // towards it on the inner one.
        let a = d.x * d.x + d.y * d.y;
        if a > 0.0 {
            for (r, sign) in [(self.radii[1], 1.0), (self.radii[0], -1.0)] {
                if r <= 0.0 {
                    continue;
                }
                let b = o.x * d.x + o.y * d.y;
                let c = o.x * o.x + o.y * o.y - r * r;
                let disc = b * b - a * c;
                if disc < 0.0 {
                    continue;
                }
                let root = disc.sqrt();
                for t in [(-b - root) / a, (-b + root) / a] {
                    let p = ray.at(t);
                    if self.in_height(p.z) && self.in_azimuth(p.x, p.y) {
                        consider(t, Vector3::new(p.x, p.y, 0.0) * (sign / r));
                    }
                }
            }
        }
        // Bottom and top.
        if d.z != 0.0 {
            for (z, nz) in [(self.z_range[0], -1.0), (self.z_range[1], 1.0)] {
                let t = (z - o.z) / d.z;
                let p = ray.at(t);
                if self.in_radius(p.x, p.y) && self.in_azimuth(p.x, p.y) {
                    consider(t, Vector3::new(0.0, 0.0, nz));
                }
            }
        }
        // End half-planes at the first and last azimuth, unless the sector is a full turn.
        if self.span < std::f64::consts::TAU {
            for (phi, side) in [(self.start, -1.0), (self.start + self.span, 1.0)] {
                let (dir_x, dir_y) = (phi.cos(), phi.sin());
                // Plane through the axis, normal (-sin, cos): +side points out of the solid.
                let (nx, ny) = (-dir_y, dir_x);
                let denom = nx * d.x + ny * d.y;
                if denom == 0.0 {
                    continue;
                }
                let t = -(nx * o.x + ny * o.y) / denom;
                let p = ray.at(t);
                let along = p.x * dir_x + p.y * dir_y;
                if along >= self.radii[0] - SECTOR_EPS
                    && along <= self.radii[1] + SECTOR_EPS
                    && self.in_height(p.z)
                {
                    consider(t, Vector3::new(nx, ny, 0.0) * side);
                }
            }
        }
        best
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
    use std::f64::consts::{FRAC_PI_2, PI};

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

    #[test]
    fn half_cylinder_curved_and_flat_faces() {
        // Axis along world y at (1, 0, 0.5) (local z -> world -y, local y -> world z), the
        // half above z = 0.5.
        let pose = Isometry3::from_parts(
            Translation3::new(1.0, 0.0, 0.5),
            nalgebra::UnitQuaternion::from_axis_angle(&Vector3::x_axis(), FRAC_PI_2),
        );
        let c = Shape::sector(&pose, [0.0, 0.25], 0.0, PI, [-0.5, 0.5]);
        // Horizontal ray at height 0.5 + 0.15 meets the curve at x = 1 - 0.2.
        let hit = c
            .intersect(&ray([0.0, 0.1, 0.65], [1.0, 0.0, 0.0]))
            .unwrap();
        assert!((hit.t - 0.8).abs() < 1e-12);
        assert!((hit.normal - Vector3::new(-0.8, 0.0, 0.6)).norm() < 1e-12);
        // From below: the flat face z = 0.5.
        let hit = c.intersect(&ray([1.1, 0.0, 0.0], [0.0, 0.0, 1.0])).unwrap();
        assert!((hit.t - 0.5).abs() < 1e-12 && (hit.normal + Vector3::z()).norm() < 1e-12);
        // Below the flat face, past the end cap and over the top: misses.
        assert!(
            c.intersect(&ray([0.0, 0.0, 0.45], [1.0, 0.0, 0.0]))
                .is_none()
        );
        assert!(
            c.intersect(&ray([0.0, 0.6, 0.6], [1.0, 0.0, 0.0]))
                .is_none()
        );
        assert!(
            c.intersect(&ray([0.0, 0.0, 0.76], [1.0, 0.0, 0.0]))
                .is_none()
        );
        // Along the axis direction: the end cap at y = 0.5.
        let hit = c
            .intersect(&ray([1.0, 2.0, 0.6], [0.0, -1.0, 0.0]))
            .unwrap();
        assert!((hit.t - 1.5).abs() < 1e-12 && (hit.normal - Vector3::y()).norm() < 1e-12);
    }

    #[test]
    fn curved_sheet_outer_inner_and_ends() {
        // A 10 mm sheet on radius 1 around (2, 0), azimuths 180° ± 30°, z 0..0.3.
        let sheet = Shape::sector(
            &Isometry3::translation(2.0, 0.0, 0.0),
            [0.99, 1.0],
            PI - PI / 6.0,
            PI / 3.0,
            [0.0, 0.3],
        );
        let hit = sheet
            .intersect(&ray([0.0, 0.0, 0.1], [1.0, 0.0, 0.0]))
            .unwrap();
        assert!((hit.t - 1.0).abs() < 1e-12 && (hit.normal + Vector3::x()).norm() < 1e-12);
        // From the axis outwards the inner face is met first, its normal towards the axis.
        let hit = sheet
            .intersect(&ray([2.0, 0.0, 0.1], [-1.0, 0.0, 0.0]))
            .unwrap();
        assert!((hit.t - 0.99).abs() < 1e-12 && (hit.normal - Vector3::x()).norm() < 1e-12);
        // Beyond the 30° ends and above the top: misses.
        assert!(
            sheet
                .intersect(&ray([0.0, 0.6, 0.1], [1.0, 0.0, 0.0]))
                .is_none()
        );
        assert!(
            sheet
                .intersect(&ray([0.0, 0.0, 0.31], [1.0, 0.0, 0.0]))
                .is_none()
        );
        // Down onto the top edge.
        let hit = sheet
            .intersect(&ray([1.005, 0.0, 1.0], [0.0, 0.0, -1.0]))
            .unwrap();
        assert!((hit.t - 0.7).abs() < 1e-12 && (hit.normal - Vector3::z()).norm() < 1e-12);
        // Along the sheet's end plane at 150°, seen edge-on from outside: the end face.
        let (s, c) = (PI / 6.0).sin_cos();
        let end = Point3::new(2.0 - 0.995 * c, 0.995 * s, 0.1);
        let tangent = Vector3::new(-s, -c, 0.0);
        let hit = sheet
            .intersect(&Ray {
                origin: end - tangent * 0.5,
                dir: tangent,
            })
            .unwrap();
        assert!((hit.t - 0.5).abs() < 1e-9 && (hit.normal + tangent).norm() < 1e-9);
    }
}
