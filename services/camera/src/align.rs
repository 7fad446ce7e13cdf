//! Aligns a depth image to a colour image of the same rig as librealsense's `align` block does
//! for depth on x86-64 (its SSE path, `src/proc/sse/sse-align.cpp`, which Intel's packages and
//! the pyrealsense2 wheel run), so that a recording replayed from PNG gives the frames a
//! RealSense gives through librealsense. The arithmetic is librealsense's, in f32 and in its
//! order:
//!
//! - each depth pixel's top-left corner, and its bottom-right one when the colour image has the
//!   finer angular resolution, is deprojected with the depth intrinsics (only an inverse
//!   Brown-Conrady model is applied there), moved by the depth-to-colour extrinsics and
//!   projected with the colour intrinsics without their distortion (librealsense applies only
//!   a modified Brown-Conrady model there), then rounded as `(int)(x + 0.5)`;
//! - the colour pixels from corner to corner, those inside the image, get the depth pixel's
//!   value, the nearest where several land (so a footprint grows by about a pixel); colour
//!   pixels none reaches get 0 (no data).
//!
//! Like librealsense, the value is the depth camera's z, not the colour camera's (they differ by
//! the extrinsics' small rotation).

use edgetrace_optics::{DistortionModel, Intrinsics};

/// Depth-to-colour extrinsics as librealsense's `rs2_extrinsics` holds them: f32, `rotation`
/// column-major (`rs2_transform_point_to_point` computes `to[0] = r[0] x + r[3] y + r[6] z +
/// t[0]`), `translation` in metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Extrinsics {
    pub rotation: [f32; 9],
    pub translation: [f32; 3],
}

impl Extrinsics {
    /// The two streams are one camera.
    pub const IDENTITY: Self = Self {
        rotation: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        translation: [0.0; 3],
    };
}

/// librealsense's `rs2_fov`, as pixels per degree across and down.
fn pixels_per_degree(k: &Intrinsics) -> (f32, f32) {
    let (w, h) = (k.width as f32, k.height as f32);
    let (fx, fy, ppx, ppy) = (k.fx as f32, k.fy as f32, k.ppx as f32, k.ppy as f32);
    let fov_x = ((ppx + 0.5).atan2(fx) + (w - (ppx + 0.5)).atan2(fx)) * 57.295_78;
    let fov_y = ((ppy + 0.5).atan2(fy) + (h - (ppy + 0.5)).atan2(fy)) * 57.295_78;
    (w / fov_x, h / fov_y)
}

/// `_mm_cvttps_epi32`: truncation toward zero; NaN and values out of range give `i32::MIN`.
fn truncate(x: f32) -> i32 {
    if x.is_nan() || !(-2_147_483_648.0..2_147_483_648.0).contains(&x) {
        i32::MIN
    } else {
        x as i32
    }
}

/// Depth (in `depth_scale_m` units, row-major, `depth_k` sized) re-sampled onto the colour image
/// (`color_k` sized), in the same units, 0 where there is none.
pub fn align_depth_to_color(
    depth: &[u16],
    depth_k: &Intrinsics,
    color_k: &Intrinsics,
    depth_to_color: &Extrinsics,
    depth_scale_m: f64,
) -> Vec<u16> {
    let dw = depth_k.width as usize;
    let (cw, ch) = (color_k.width as i32, color_k.height as i32);
    let (dfx, dfy, dppx, dppy) = (
        depth_k.fx as f32,
        depth_k.fy as f32,
        depth_k.ppx as f32,
        depth_k.ppy as f32,
    );
    let dc = depth_k.coeffs.map(|c| c as f32);
    let (cfx, cfy, cppx, cppy) = (
        color_k.fx as f32,
        color_k.fy as f32,
        color_k.ppx as f32,
        color_k.ppy as f32,
    );
    let (r, t) = (&depth_to_color.rotation, &depth_to_color.translation);
    let scale = depth_scale_m as f32;
    // The colour pixel a corner of depth pixel `index` at `offset` (-0.5 or 0.5) lands on.
    let corner = |index: usize, offset: f32, d: u16| -> (i32, i32) {
        let pixel = ((index % dw) as f32 + offset, (index / dw) as f32 + offset);
        let (mut x, mut y) = ((pixel.0 - dppx) / dfx, (pixel.1 - dppy) / dfy);
        if depth_k.model == DistortionModel::InverseBrownConrady {
            let r2 = x * x + y * y;
            let f = 1.0 + dc[0] * r2 + dc[1] * r2 * r2 + dc[4] * r2 * r2 * r2;
            let ux = x * f + 2.0 * dc[2] * x * y + dc[3] * (r2 + 2.0 * x * x);
            let uy = y * f + 2.0 * dc[3] * x * y + dc[2] * (r2 + 2.0 * y * y);
            (x, y) = (ux, uy);
        }
        let z = f32::from(d) * scale;
        let (px, py) = (z * x, z * y);
        let cx = r[0] * px + (r[3] * py + (r[6] * z + t[0]));
        let cy = r[1] * px + (r[4] * py + (r[7] * z + t[1]));
        let cz = r[2] * px + (r[5] * py + (r[8] * z + t[2]));
        let (u, v) = ((cx / cz) * cfx + cppx, (cy / cz) * cfy + cppy);
        (truncate(u + 0.5), truncate(v + 0.5))
    };
    let (depth_ppd, color_ppd) = (pixels_per_degree(depth_k), pixels_per_degree(color_k));
    let special = matches!(
        (
            (depth_k.width, depth_k.height),
            (color_k.width, color_k.height)
        ),
        ((640, 240), (320, 180)) | ((640, 480), (640, 360))
    );
    let both_corners = depth_ppd.0 < color_ppd.0 || depth_ppd.1 < color_ppd.1 || special;

    let mut aligned = vec![0_u16; (cw.max(0) * ch.max(0)) as usize];
    for (i, &d) in depth.iter().enumerate() {
        if d == 0 {
            continue;
        }
        let (x0, y0) = corner(i, -0.5, d);
        let (x1, y1) = if both_corners {
            corner(i, 0.5, d)
        } else {
            (x0, y0)
        };
        for y in y0.max(0)..=y1.min(ch - 1) {
            for x in x0.max(0)..=x1.min(cw - 1) {
                let cell = &mut aligned[(y * cw + x) as usize];
                *cell = if *cell == 0 { d } else { (*cell).min(d) };
            }
        }
    }
    aligned
}

#[cfg(test)]
mod tests {
    use super::*;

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

    /// The same camera with its principal point a quarter pixel right and down, so that no
    /// footprint corner lands where rounding is a matter of the last bit.
    fn quarter_pixel_off(k: &Intrinsics) -> Intrinsics {
        Intrinsics {
            ppx: k.ppx + 0.25,
            ppy: k.ppy + 0.25,
            ..k.clone()
        }
    }

    const IDENTITY: [f32; 9] = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];

    fn moved(translation: [f32; 3]) -> Extrinsics {
        Extrinsics {
            rotation: IDENTITY,
            translation,
        }
    }

    /// A camera of `width` x `height` with focal length `f` and principal point `(ppx, ppy)`.
    fn camera_at(width: u32, height: u32, f: f64, ppx: f64, ppy: f64) -> Intrinsics {
        Intrinsics {
            ppx,
            ppy,
            ..camera(width, height, f)
        }
    }

    #[test]
    fn a_coarser_colour_image_takes_the_top_left_corner_a_finer_one_both() {
        let k = camera(64, 48, 50.0);
        let flat = vec![800_u16; 64 * 48];
        let step: Vec<u16> = (0..64 * 48)
            .map(|i| if i % 64 < 32 { 800 } else { 1200 })
            .collect();
        let none = moved([0.0; 3]);

        // Half the resolution: depth pixel u's top-left corner lands at u / 2 - 0.15, so colour
        // pixel x gets depth pixels 2x and 2x + 1, the nearer of them.
        let coarse = camera_at(32, 24, 25.0, 16.1, 12.1);
        assert_eq!(
            align_depth_to_color(&flat, &k, &coarse, &none, 0.001),
            vec![800_u16; 32 * 24]
        );
        let aligned = align_depth_to_color(&step, &k, &coarse, &none, 0.001);
        for x in 0..32 {
            assert_eq!(aligned[12 * 32 + x], if x < 16 { 800 } else { 1200 }, "{x}");
        }

        // Twice the resolution: the corners of depth pixel u land at 2u - 0.9 and 2u + 1.1,
        // colour columns 2u - 1 ..= 2u + 1, so the near side of the step takes column 63 too.
        let fine = camera_at(128, 96, 100.0, 64.1, 48.1);
        assert_eq!(
            align_depth_to_color(&flat, &k, &fine, &none, 0.001),
            vec![800_u16; 128 * 96]
        );
        let aligned = align_depth_to_color(&step, &k, &fine, &none, 0.001);
        for x in 0..128 {
            assert_eq!(
                aligned[48 * 128 + x],
                if x <= 63 { 800 } else { 1200 },
                "{x}"
            );
        }
    }

    #[test]
    fn coarse_depth_fills_a_finer_colour_image_and_shifts_with_the_baseline() {
        // A wall 1 m away seen by a depth camera with half the colour camera's resolution; the
        // colour camera sits 0.2 m to the right, so the wall moves 20 px left in colour.
        let depth_k = camera(80, 60, 50.0);
        let color_k = quarter_pixel_off(&camera(160, 120, 100.0));
        let depth = vec![1000_u16; 80 * 60];
        let aligned =
            align_depth_to_color(&depth, &depth_k, &color_k, &moved([-0.2, 0.0, 0.0]), 0.001);
        for y in 0..120 {
            for x in 0..160 {
                let d = aligned[y * 160 + x];
                // Depth pixel u's corners land at 2u - 20.75 and 2u - 18.75: columns
                // 2u - 21 ..= 2u - 19, clipped at the left border, the last (u = 79) ending at
                // column 139; rows likewise cover the image.
                if x <= 139 {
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
        let fine = quarter_pixel_off(&camera(40, 30, 60.0));
        let mut depth = vec![2000_u16; 40 * 30];
        depth[15 * 40 + 20] = 500;
        // Seen from 0.1 m to the left, near points move 12 colour pixels, far ones 3.
        let aligned = align_depth_to_color(&depth, &k, &fine, &moved([0.1, 0.0, 0.0]), 0.001);
        // The near pixel's corners land at (31.25, 14.25) and (33.25, 16.25): colour
        // (31..=33, 14..=16), over the far pixels there.
        let near: Vec<(usize, usize)> = (0..40 * 30)
            .filter(|&i| aligned[i] == 500)
            .map(|i| (i % 40, i / 40))
            .collect();
        let expected: Vec<(usize, usize)> = (14..=16)
            .flat_map(|y| (31..=33).map(move |x| (x, y)))
            .collect();
        assert_eq!(near, expected);
        assert!(aligned.iter().all(|&d| d == 0 || d == 500 || d == 2000));
    }

    #[test]
    fn the_rotation_is_read_column_major() {
        // 90 degrees about the optical axis, column-major: (x, y) goes to (-y, x). A pixel right
        // of the centre lands below it in colour.
        let k = camera(41, 41, 40.0);
        let coarse = camera_at(41, 41, 30.0, 20.6, 20.6);
        let mut depth = vec![0_u16; 41 * 41];
        depth[20 * 41 + 28] = 1000;
        let turned = Extrinsics {
            rotation: [0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0],
            translation: [0.0; 3],
        };
        let aligned = align_depth_to_color(&depth, &k, &coarse, &turned, 0.001);
        let hit: Vec<(usize, usize)> = (0..41 * 41)
            .filter(|&i| aligned[i] != 0)
            .map(|i| (i % 41, i / 41))
            .collect();
        // The top-left corner (27.5, 19.5) is 7 px right of and 1 px above the principal point
        // (20.5, 20.5); turned, 1 px right of and 7 px below it, which the coarser colour camera
        // sees at (21.35, 25.85), rounded (21, 26). Read row-major it would be (20, 15).
        assert_eq!(hit, vec![(21, 26)]);
    }
}
