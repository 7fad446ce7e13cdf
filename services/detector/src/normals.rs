//! Surface normals beside edge points, from the depth image: around every few edge pixels the
//! foreground points of a small window are deprojected and the dominant plane among them is
//! found by RANSAC (a box's edge has two faces beside it; the larger one in the window wins),
//! then the normals are averaged along the edge. The robot's tool axis follows them.

use nalgebra::{Point3, Vector3};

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

/// RANSAC inlier distance at depth `z` (m): a millimetre floor plus the stereo noise, which
/// grows with z² (about 2.7 mm RMS at 1 m for a D435).
fn inlier_m(z: f64) -> f64 {
    0.002 + 0.006 * z * z
}

/// One unit normal per edge point, in the camera frame, pointing out of the material (towards
/// the camera); `None` when fewer than half of the sampled edge pixels had a plane beside them.
/// `pixels` and `points` are the deprojected edge, same length.
pub(crate) fn surface_normals(
    pixels: &[[u32; 2]],
    points: &[Point3<f64>],
    depth: &DepthMap,
    scale: f64,
    deproject: impl Fn([f64; 2], f64) -> Point3<f64>,
) -> Option<Vec<Vector3<f64>>> {
    let mut rng = SplitMix64::new(0x006e_6f72_6d61_6c73);
    let sampled: Vec<(usize, Option<Vector3<f64>>)> = (0..pixels.len())
        .step_by(SAMPLE_STRIDE)
        .map(|i| {
            let normal = normal_at(pixels[i], &points[i], depth, scale, &deproject, &mut rng);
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

    #[test]
    fn the_face_beside_an_edge_gives_its_normal_towards_the_camera() {
        let tilt = 25f64.to_radians();
        let data = tilted_face(0.6, tilt, 50);
        let depth = DepthMap {
            width: W,
            height: H,
            data: &data,
        };
        let pixels: Vec<[u32; 2]> = (20..100).map(|u| [u, 50]).collect();
        let points: Vec<Point3<f64>> = pixels
            .iter()
            .map(|p| {
                let z = f64::from(data[p[1] as usize * W + p[0] as usize]) / 1000.0;
                pinhole([f64::from(p[0]), f64::from(p[1])], z)
            })
            .collect();
        let normals = surface_normals(&pixels, &points, &depth, 0.001, pinhole).unwrap();
        assert_eq!(normals.len(), pixels.len());
        let truth = Vector3::new(0.0, -tilt.sin(), -tilt.cos());
        for n in &normals {
            assert!((n.norm() - 1.0).abs() < 1e-9);
            let angle = n.dot(&truth).clamp(-1.0, 1.0).acos().to_degrees();
            assert!(angle < 2.0, "normal {n:?} is {angle:.2}° off");
        }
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
        assert!(surface_normals(&pixels, &points, &depth, 0.001, pinhole).is_none());
    }
}
