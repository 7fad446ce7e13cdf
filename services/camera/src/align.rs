//! Aligns a depth image to a colour image of the same rig, as librealsense's `align` block does
//! for depth: every depth pixel is deprojected with the depth intrinsics, moved into the colour
//! camera frame by the depth-to-colour extrinsics, and splatted over the colour pixels its
//! footprint covers. Where several depth pixels land on one colour pixel the nearest wins;
//! colour pixels no depth pixel reaches get 0 (no data).

use edgetrace_optics::Intrinsics;
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// Builds T_color_depth from librealsense's `rs2_extrinsics` (depth to colour): `rotation` is
/// stored column-major (`rs2_transform_point_to_point` computes
/// `to[0] = r[0] x + r[3] y + r[6] z + t[0]`), `translation` in metres.
pub fn extrinsics_from_rs2(
    rotation_col_major: &[f64; 9],
    translation_m: &[f64; 3],
) -> Isometry3<f64> {
    let r = Matrix3::from_column_slice(rotation_col_major);
    // The SDK's rotations are orthonormal only to f32 precision; re-orthonormalise.
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&r));
    Isometry3::from_parts(Translation3::from(Vector3::from(*translation_m)), rotation)
}

/// Depth (in `depth_scale_m` units, row-major, `depth_k` sized) re-sampled onto the colour image
/// (`color_k` sized). The result holds the colour-frame z of the nearest surface, in the same
/// units, 0 where there is none.
pub fn align_depth_to_color(
    depth: &[u16],
    depth_k: &Intrinsics,
    color_k: &Intrinsics,
    t_color_depth: &Isometry3<f64>,
    depth_scale_m: f64,
) -> Vec<u16> {
    let (dw, cw) = (depth_k.width as usize, color_k.width as usize);
    let mut aligned = vec![u16::MAX; cw * color_k.height as usize];
    let to_color_pixel = |u: f64, v: f64, z_m: f64| -> Option<([f64; 2], f64)> {
        let p: Point3<f64> = t_color_depth * depth_k.deproject([u, v], z_m);
        color_k.project(&p).map(|px| (px, p.z))
    };
    for (i, &d) in depth.iter().enumerate() {
        if d == 0 {
            continue;
        }
        let (u, v) = ((i % dw) as f64, (i / dw) as f64);
        let z_m = f64::from(d) * depth_scale_m;
        // The depth pixel covers [u - 0.5, u + 0.5] x [v - 0.5, v + 0.5]: project both corners so
        // a coarser depth image leaves no holes in a finer colour image.
        let (Some((a, za)), Some((b, zb))) = (
            to_color_pixel(u - 0.5, v - 0.5, z_m),
            to_color_pixel(u + 0.5, v + 0.5, z_m),
        ) else {
            continue;
        };
        let z_units = (0.5 * (za + zb) / depth_scale_m).round();
        if !(1.0..f64::from(u16::MAX)).contains(&z_units) {
            continue;
        }
        let z_units = z_units as u16;
        let (Some(xs), Some(ys)) = (
            covered(a[0], b[0], color_k.width),
            covered(a[1], b[1], color_k.height),
        ) else {
            continue;
        };
        for y in ys {
            for cell in &mut aligned[y * cw + xs.start()..=y * cw + xs.end()] {
                *cell = (*cell).min(z_units);
            }
        }
    }
    for d in &mut aligned {
        if *d == u16::MAX {
            *d = 0;
        }
    }
    aligned
}

/// Pixel indices whose centres lie in the half-open span from coordinate `a` to `b` (either
/// order), clipped to `0..size`; `None` when the span misses every centre. Half-open spans of
/// neighbouring depth pixels tile the image without overlapping, so a colour pixel takes its
/// depth from one depth pixel, unlike librealsense's rounding, which dilates by a pixel.
fn covered(a: f64, b: f64, size: u32) -> Option<std::ops::RangeInclusive<usize>> {
    let first = a.min(b).ceil().max(0.0);
    let last = (a.max(b).ceil() - 1.0).min(f64::from(size) - 1.0);
    (first <= last).then_some(first as usize..=last as usize)
}

#[cfg(test)]
mod tests {
    use super::*;
    use edgetrace_optics::DistortionModel;

    fn camera(width: u32, height: u32, f: f64) -> Intrinsics {
        Intrinsics {
            width,
            height,
            fx: f,
            fy: f,
            ppx: f64::from(width) / 2.0,
            ppy: f64::from(height) / 2.0,
            model: DistortionModel::BrownConrady,
            coeffs: [0.0; 5],
        }
    }

    #[test]
    fn rotation_is_read_column_major() {
        // 90 degrees about z: x goes to y. Column-major, as rs2_extrinsics stores it.
        let r = [0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        let t = extrinsics_from_rs2(&r, &[0.1, 0.2, 0.3]);
        let p = Point3::new(1.0, 2.0, 3.0);
        // rs2_transform_point_to_point, written out.
        let expected = Point3::new(
            r[0] * p.x + r[3] * p.y + r[6] * p.z + 0.1,
            r[1] * p.x + r[4] * p.y + r[7] * p.z + 0.2,
            r[2] * p.x + r[5] * p.y + r[8] * p.z + 0.3,
        );
        assert!((t * p - expected).norm() < 1e-12, "{} vs {expected}", t * p);
    }

    #[test]
    fn identity_alignment_keeps_depth() {
        let k = camera(64, 48, 50.0);
        let depth: Vec<u16> = (0..64 * 48).map(|i| 800 + (i % 7) as u16).collect();
        let aligned = align_depth_to_color(&depth, &k, &k, &Isometry3::identity(), 0.001);
        assert_eq!(aligned, depth);
    }

    #[test]
    fn coarse_depth_fills_a_finer_colour_image_and_shifts_with_the_baseline() {
        // A wall 1 m away seen by a depth camera with half the colour camera's resolution; the
        // colour camera sits 0.2 m to the right, so the wall moves 20 px left in colour.
        let depth_k = camera(80, 60, 50.0);
        let color_k = camera(160, 120, 100.0);
        let depth = vec![1000_u16; 80 * 60];
        let t = extrinsics_from_rs2(
            &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            &[-0.2, 0.0, 0.0],
        );
        let aligned = align_depth_to_color(&depth, &depth_k, &color_k, &t, 0.001);
        for y in 0..120 {
            for x in 0..160 {
                let d = aligned[y * 160 + x];
                // Depth pixel (u, v) lands on colour (2 u - 20, 2 v): the wall spans
                // [-21, 139) x [-1, 119).
                if x <= 138 && y <= 118 {
                    assert_eq!(d, 1000, "hole at ({x}, {y})");
                } else {
                    assert_eq!(d, 0, "depth beyond the wall at ({x}, {y})");
                }
            }
        }
    }

    #[test]
    fn nearest_surface_wins() {
        let k = camera(40, 30, 30.0);
        let mut depth = vec![2000_u16; 40 * 30];
        depth[15 * 40 + 20] = 500;
        // Seen from 0.2 m to the left, near points move 12 colour pixels, far ones 3.
        let t = extrinsics_from_rs2(
            &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            &[0.2, 0.0, 0.0],
        );
        let aligned = align_depth_to_color(&depth, &k, &k, &t, 0.001);
        // The near pixel lands on colour (32, 15), where far pixel (29, 15) lands too.
        assert_eq!(aligned[15 * 40 + 32], 500);
        assert_eq!(aligned.iter().filter(|&&d| d == 500).count(), 1);
        assert!(aligned.iter().all(|&d| d == 0 || d == 500 || d == 2000));
    }
}
