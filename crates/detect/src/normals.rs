//! Surface normals beside edge points, from the depth image: around every few edge pixels the
//! foreground points of a small window are deprojected and the dominant plane among them is
//! found by RANSAC (a box's edge has two faces beside it; the larger one in the window wins),
//! then the normals are averaged along the edge. The robot's tool axis follows them.
//!
//! Most of a frame's edge was in the frame before (the camera moves a millimetre or so a
//! frame while it traces), and a surface's normal does not depend on where it is seen from: a
//! [`NormalCache`] keeps the planes found in the last [`REUSE_FRAMES`] frames by where they lie
//! in the arm's base frame, one per [`CACHE_CELL_M`] cube, and a sample that falls in a cube
//! with a plane takes it instead of fitting its own. That is also one plane per cube within a
//! frame. Which plane is dominant beside an edge does depend on the view, though (from above,
//! the top face of a plate; from the front, its front face): a plane found from a camera pose
//! more than [`REUSE_CAMERA_M`] or [`REUSE_CAMERA_RAD`] from the current one is not reused, so
//! the frames of a fast move (the approach to the observation pose) leave nothing behind.

use nalgebra::{Isometry3, Point3, Vector3};
use std::collections::HashMap;

use crate::depth::{DepthMap, FOREGROUND_BAND};
use crate::plane::{SplitMix64, ransac};

/// Half-size of the window around an edge pixel whose points are fitted (px).
const WINDOW_RADIUS: i64 = 14;
/// Every how many window pixels (in u and v) a point is taken.
const WINDOW_STEP: usize = 2;
/// Every how many edge pixels a plane is fitted.
const SAMPLE_STRIDE: usize = 4;
/// Window points farther than this from the edge point are not on its faces (m).
const NEIGHBOURHOOD_M: f64 = 0.04;
/// A plane needs this many points.
const MIN_POINTS: usize = 12;
/// RANSAC draws per plane.
const RANSAC_ITERATIONS: u32 = 24;
/// Normals within this many edge pixels either side are averaged.
const SMOOTH_HALF_WIDTH: usize = 20;

/// The side of the cubes of the base frame a [`NormalCache`] keeps one plane for (m).
pub const CACHE_CELL_M: f64 = 0.004;
/// For how many frames a plane found in one is reused (half a second at 30 fps). The cache
/// goes by the arm's base frame: a mobile base that moves the arm past the workpiece makes its
/// planes wrong until they age out, while the tracer waits for the move to end anyway.
pub const REUSE_FRAMES: u64 = 15;

/// A plane is reused only while the camera is within this distance of where it was found (m)...
pub const REUSE_CAMERA_M: f64 = 0.05;
/// ...and its optical axis within this angle of the one it was found with (rad, 3°).
pub const REUSE_CAMERA_RAD: f64 = 3.0 * std::f64::consts::PI / 180.0;

/// A plane found beside an edge: its base-frame normal, the frame it was found in and the
/// camera it was found from (base frame).
#[derive(Debug, Clone, Copy)]
struct Found {
    normal: Vector3<f64>,
    frame: u64,
    camera: Point3<f64>,
    axis: Vector3<f64>,
}

/// The planes of the last [`REUSE_FRAMES`] frames found from near the current camera pose, by
/// the base-frame cube they lie in.
#[derive(Debug, Default)]
pub struct NormalCache {
    planes: HashMap<[i64; 3], Found>,
    frame: u64,
    /// Samples that reused a plane, and samples in all, since the cache was made.
    pub reused: u64,
    pub sampled: u64,
}

impl NormalCache {
    /// Starts the next frame, taken from `t_base_camera`: planes older than [`REUSE_FRAMES`]
    /// or found from a camera pose too far from this one are dropped.
    fn next_frame(&mut self, t_base_camera: &Isometry3<f64>) {
        self.frame += 1;
        let oldest = self.frame.saturating_sub(REUSE_FRAMES);
        let (camera, axis) = Self::camera(t_base_camera);
        self.planes.retain(|_, found| {
            found.frame > oldest
                && (found.camera - camera).norm() <= REUSE_CAMERA_M
                && found.axis.angle(&axis) <= REUSE_CAMERA_RAD
        });
    }

    /// The camera's position and optical axis, base frame.
    fn camera(t_base_camera: &Isometry3<f64>) -> (Point3<f64>, Vector3<f64>) {
        (
            Point3::from(t_base_camera.translation.vector),
            t_base_camera.rotation * Vector3::z(),
        )
    }

    fn cube(p: &Point3<f64>) -> [i64; 3] {
        [p.x, p.y, p.z].map(|c| (c / CACHE_CELL_M).floor() as i64)
    }
}

/// RANSAC inlier distance at depth `z` (m): a millimetre floor plus the stereo noise, which
/// grows with z² (about 2.7 mm RMS at 1 m for a D435).
fn inlier_m(z: f64) -> f64 {
    0.002 + 0.006 * z * z
}

/// One unit normal per edge point, in the camera frame, pointing out of the material (towards
/// the camera); `None` when fewer than half of the sampled edge pixels had a plane beside them.
/// `pixels` and `points` are the deprojected edge, same length; `t_base_camera` places them in
/// the base frame, where `cache` keeps and gives the planes.
pub(crate) fn surface_normals(
    pixels: &[[u32; 2]],
    points: &[Point3<f64>],
    depth: &DepthMap,
    scale: f64,
    deproject: impl Fn([f64; 2], f64) -> Point3<f64>,
    t_base_camera: &Isometry3<f64>,
    cache: &mut NormalCache,
) -> Option<Vec<Vector3<f64>>> {
    let mut rng = SplitMix64::new(0x006e_6f72_6d61_6c73);
    cache.next_frame(t_base_camera);
    let rotation = t_base_camera.rotation;
    let (camera, axis) = NormalCache::camera(t_base_camera);
    let sampled: Vec<(usize, Option<Vector3<f64>>)> = (0..pixels.len())
        .step_by(SAMPLE_STRIDE)
        .map(|i| {
            cache.sampled += 1;
            let cube = NormalCache::cube(&(t_base_camera * points[i]));
            if let Some(found) = cache.planes.get(&cube) {
                cache.reused += 1;
                return (i, Some(rotation.inverse_transform_vector(&found.normal)));
            }
            let normal = normal_at(pixels[i], &points[i], depth, scale, &deproject, &mut rng);
            if let Some(n) = normal {
                let found = Found {
                    normal: rotation * n,
                    frame: cache.frame,
                    camera,
                    axis,
                };
                cache.planes.insert(cube, found);
            }
            (i, normal)
        })
        .collect();
    let found = sampled.iter().filter(|(_, n)| n.is_some()).count();
    if sampled.is_empty() || 2 * found < sampled.len() {
        return None;
    }
    // `sampled` is in edge order: the samples within the window are one range of it.
    let first_at = |j: usize| sampled.partition_point(|(k, _)| *k < j);
    Some(
        (0..pixels.len())
            .map(|i| {
                let lo = first_at(i.saturating_sub(SMOOTH_HALF_WIDTH));
                let hi = first_at(i + SMOOTH_HALF_WIDTH + 1);
                let sum: Vector3<f64> = sampled[lo..hi].iter().filter_map(|(_, n)| *n).sum();
                // Every edge pixel has a sample within SAMPLE_STRIDE, but it may have failed:
                // then the nearest successful one stands in.
                let sum = if sum.norm() > 0.0 {
                    sum
                } else {
                    nearest_found(&sampled, i)
                };
                sum.normalize()
            })
            .collect(),
    )
}

fn nearest_found(sampled: &[(usize, Option<Vector3<f64>>)], i: usize) -> Vector3<f64> {
    sampled
        .iter()
        .filter_map(|(j, n)| n.map(|n| (j.abs_diff(i), n)))
        .min_by_key(|(d, _)| *d)
        .map(|(_, n)| n)
        .expect("at least one sample has a normal")
}

/// The normal of the dominant plane among the foreground points around `pixel`.
fn normal_at(
    pixel: [u32; 2],
    point: &Point3<f64>,
    depth: &DepthMap,
    scale: f64,
    deproject: impl Fn([f64; 2], f64) -> Point3<f64>,
    rng: &mut SplitMix64,
) -> Option<Vector3<f64>> {
    let z = point.z;
    let band = z * FOREGROUND_BAND;
    let (u0, v0) = (i64::from(pixel[0]), i64::from(pixel[1]));
    let mut near = Vec::new();
    for v in (v0 - WINDOW_RADIUS..=v0 + WINDOW_RADIUS).step_by(WINDOW_STEP) {
        for u in (u0 - WINDOW_RADIUS..=u0 + WINDOW_RADIUS).step_by(WINDOW_STEP) {
            if u < 0 || v < 0 || u as usize >= depth.width || v as usize >= depth.height {
                continue;
            }
            let d = depth.data[v as usize * depth.width + u as usize];
            let d_m = f64::from(d) * scale;
            if d == 0 || (d_m - z).abs() > band {
                continue;
            }
            let p = deproject([u as f64, v as f64], d_m);
            if (p - point).norm() <= NEIGHBOURHOOD_M {
                near.push(p);
            }
        }
    }
    if near.len() < MIN_POINTS {
        return None;
    }
    let seeds: Vec<usize> = (0..near.len()).collect();
    let plane = ransac(&near, &seeds, inlier_m(z), RANSAC_ITERATIONS, rng)?;
    // The plane's normal points away from the camera; out of the material is the other way.
    Some(-plane.normal)
}

#[cfg(test)]
mod tests {
    use super::*;

    const W: usize = 120;
    const H: usize = 100;
    const F: f64 = 300.0;

    fn pinhole(p: [f64; 2], z: f64) -> Point3<f64> {
        Point3::new((p[0] - 60.0) / F * z, (p[1] - 50.0) / F * z, z)
    }

    /// Depth (mm) of a plane through (0, 0, z0) with normal (0, -sin a, -cos a) (tilted about
    /// the camera's x axis) above image row `edge_v`, and a far wall below it.
    fn tilted_face(z0: f64, tilt: f64, edge_v: usize) -> Vec<u16> {
        let n = Vector3::new(0.0, -tilt.sin(), -tilt.cos());
        let mut data = vec![0u16; W * H];
        for v in 0..H {
            for u in 0..W {
                let ray = Vector3::new((u as f64 - 60.0) / F, (v as f64 - 50.0) / F, 1.0);
                let z = if v <= edge_v {
                    // n · (t ray) = n · (0, 0, z0)
                    n.z * z0 / n.dot(&ray)
                } else {
                    2.5
                };
                data[v * W + u] = (z * 1000.0).round() as u16;
            }
        }
        data
    }

    /// The edge along image row 50 of `data`, deprojected.
    fn edge_along_row_50(data: &[u16]) -> (Vec<[u32; 2]>, Vec<Point3<f64>>) {
        let pixels: Vec<[u32; 2]> = (20..100).map(|u| [u, 50]).collect();
        let points = pixels
            .iter()
            .map(|p| {
                let z = f64::from(data[p[1] as usize * W + p[0] as usize]) / 1000.0;
                pinhole([f64::from(p[0]), f64::from(p[1])], z)
            })
            .collect();
        (pixels, points)
    }

    /// A face tilted 25° above image row 50 at 0.6 m, the far wall below, and its edge.
    struct Face {
        tilt: f64,
        data: Vec<u16>,
        pixels: Vec<[u32; 2]>,
        points: Vec<Point3<f64>>,
    }

    impl Face {
        fn new() -> Self {
            let tilt = 25f64.to_radians();
            let data = tilted_face(0.6, tilt, 50);
            let (pixels, points) = edge_along_row_50(&data);
            Self {
                tilt,
                data,
                pixels,
                points,
            }
        }

        fn depth(&self) -> DepthMap<'_> {
            DepthMap {
                width: W,
                height: H,
                data: &self.data,
            }
        }
    }

    #[test]
    fn the_face_beside_an_edge_gives_its_normal_towards_the_camera() {
        let face = Face::new();
        let (tilt, depth, pixels, points) = (face.tilt, face.depth(), &face.pixels, &face.points);
        let mut cache = NormalCache::default();
        let identity = Isometry3::identity();
        let normals = surface_normals(
            pixels, points, &depth, 0.001, pinhole, &identity, &mut cache,
        )
        .unwrap();
        assert_eq!(normals.len(), pixels.len());
        let truth = Vector3::new(0.0, -tilt.sin(), -tilt.cos());
        for n in &normals {
            assert!((n.norm() - 1.0).abs() < 1e-9);
            let angle = n.dot(&truth).clamp(-1.0, 1.0).acos().to_degrees();
            assert!(angle < 2.0, "normal {n:?} is {angle:.2}° off");
        }
    }

    #[test]
    fn planes_are_reused_across_frames_in_the_base_frame_until_they_age_out() {
        let face = Face::new();
        let (tilt, depth, pixels, points) = (face.tilt, face.depth(), &face.pixels, &face.points);
        // A camera turned about the base's z axis: reused planes come back in its frame.
        let pose = Isometry3::new(Vector3::new(0.3, -0.1, 0.5), Vector3::z() * 0.7);
        let truth = Vector3::new(0.0, -tilt.sin(), -tilt.cos());
        let mut cache = NormalCache::default();
        let normals = |cache: &mut NormalCache| {
            surface_normals(pixels, points, &depth, 0.001, pinhole, &pose, cache).unwrap()
        };
        let first = normals(&mut cache);
        let fitted = cache.sampled - cache.reused;
        assert!(fitted > 0);
        let second = normals(&mut cache);
        assert_eq!(
            cache.sampled - cache.reused,
            fitted,
            "the second frame fits nothing"
        );
        for (a, b) in first.iter().zip(&second) {
            assert!((a - b).norm() < 1e-9);
            let angle = b.dot(&truth).clamp(-1.0, 1.0).acos().to_degrees();
            assert!(angle < 2.0, "reused normal {b:?} is {angle:.2}° off");
        }
        // Frames without this edge age its planes out.
        for _ in 0..REUSE_FRAMES {
            surface_normals(&[], &[], &depth, 0.001, pinhole, &pose, &mut cache);
        }
        normals(&mut cache);
        assert_eq!(cache.sampled - cache.reused, 2 * fitted, "fitted afresh");
    }

    #[test]
    fn planes_found_from_a_camera_far_from_this_one_are_fitted_afresh() {
        let face = Face::new();
        let (depth, pixels, points) = (face.depth(), &face.pixels, &face.points);
        let pose = Isometry3::new(Vector3::new(0.3, -0.1, 0.5), Vector3::z() * 0.7);
        // The same base-frame edge seen from the camera moved by `moved` (its own frame).
        let fitted_from = |moved: Isometry3<f64>| {
            let mut cache = NormalCache::default();
            surface_normals(pixels, points, &depth, 0.001, pinhole, &pose, &mut cache);
            let fitted = cache.sampled - cache.reused;
            let seen: Vec<Point3<f64>> = points.iter().map(|p| moved.inverse() * p).collect();
            let there = pose * moved;
            surface_normals(pixels, &seen, &depth, 0.001, pinhole, &there, &mut cache);
            (cache.sampled - cache.reused - fitted, fitted)
        };
        let (near, _) = fitted_from(Isometry3::translation(0.01, 0.0, 0.0));
        assert_eq!(near, 0, "1 cm along: every plane is reused");
        let (far, fitted) = fitted_from(Isometry3::translation(0.06, 0.0, 0.0));
        assert_eq!(far, fitted, "6 cm along: every plane is fitted afresh");
        let turned = Isometry3::rotation(Vector3::x() * 4f64.to_radians());
        let (turned, fitted) = fitted_from(turned);
        assert_eq!(turned, fitted, "turned 4°: every plane is fitted afresh");
    }

    #[test]
    fn an_edge_over_holes_has_no_normals() {
        let data = vec![0u16; W * H];
        let depth = DepthMap {
            width: W,
            height: H,
            data: &data,
        };
        let pixels: Vec<[u32; 2]> = (20..100).map(|u| [u, 50]).collect();
        let points: Vec<Point3<f64>> = pixels.iter().map(|_| Point3::new(0.0, 0.0, 0.6)).collect();
        let mut cache = NormalCache::default();
        let identity = Isometry3::identity();
        assert!(
            surface_normals(
                &pixels, &points, &depth, 0.001, pinhole, &identity, &mut cache
            )
            .is_none()
        );
    }
}
