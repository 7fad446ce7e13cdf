//! Point-to-pixel projection and pixel-to-point deprojection, following librealsense 2.56's
//! `rs2_project_point_to_pixel` and `rs2_deproject_pixel_to_point` (in f64 instead of f32).

use nalgebra::Point3;

use crate::distortion::{
    distort_plain, distort_scaled, is_zero, undistort_plain, undistort_scaled,
};
use crate::{DistortionModel, Intrinsics};

impl Intrinsics {
    /// rs2_project_point_to_pixel: camera-frame point (m; x right, y down, z forward) to pixel
    /// coordinates; `None` if z <= 0 (or not a number).
    ///
    /// `BrownConrady` applies the closed-form forward distortion with tangential terms from the
    /// undistorted point; `InverseBrownConrady` applies the closed-form forward distortion with
    /// tangential terms from the radially scaled point, as librealsense does.
    pub fn project(&self, point: &Point3<f64>) -> Option<[f64; 2]> {
        if point.z.is_nan() || point.z <= 0.0 {
            return None;
        }
        let (x, y) = (point.x / point.z, point.y / point.z);
        let (x, y) = match self.model {
            DistortionModel::None => (x, y),
            DistortionModel::BrownConrady => distort_plain(&self.coeffs, x, y),
            DistortionModel::InverseBrownConrady => distort_scaled(&self.coeffs, x, y),
        };
        Some([x * self.fx + self.ppx, y * self.fy + self.ppy])
    }

    /// rs2_deproject_pixel_to_point: pixel (u, v) in librealsense pixel coordinates (integer
    /// pixel index = that coordinate, no +0.5) and depth in metres -> camera-frame point
    /// `(depth x, depth y, depth)`.
    ///
    /// Both Brown-Conrady models run librealsense's 10 fixed-point iterations inverting the
    /// forward map that [`Intrinsics::project`] uses; all-zero coefficients skip them.
    pub fn deproject(&self, pixel: [f64; 2], depth_m: f64) -> Point3<f64> {
        let x = (pixel[0] - self.ppx) / self.fx;
        let y = (pixel[1] - self.ppy) / self.fy;
        let (x, y) = if is_zero(&self.coeffs) {
            (x, y)
        } else {
            match self.model {
                DistortionModel::None => (x, y),
                DistortionModel::BrownConrady => undistort_plain(&self.coeffs, x, y),
                DistortionModel::InverseBrownConrady => undistort_scaled(&self.coeffs, x, y),
            }
        };
        Point3::new(depth_m * x, depth_m * y, depth_m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const COEFFS: [f64; 5] = [0.1, -0.05, 0.001, -0.0005, 0.01];

    fn camera(model: DistortionModel, coeffs: [f64; 5]) -> Intrinsics {
        Intrinsics {
            model,
            coeffs,
            ..Intrinsics::d435_848x480()
        }
    }

    /// Pixels on a grid covering the whole image, corners included.
    fn image_grid(k: &Intrinsics) -> Vec<[f64; 2]> {
        let (w, h) = (f64::from(k.width - 1), f64::from(k.height - 1));
        (0..=16)
            .flat_map(|i| (0..=12).map(move |j| [w * f64::from(i) / 16.0, h * f64::from(j) / 12.0]))
            .collect()
    }

    fn pixel_error(a: [f64; 2], b: [f64; 2]) -> f64 {
        (a[0] - b[0]).hypot(a[1] - b[1])
    }

    /// Worst pixel error of project(deproject(pixel)) over the image, at several depths.
    fn worst_round_trip(k: &Intrinsics) -> f64 {
        let mut worst = 0.0_f64;
        for px in image_grid(k) {
            for depth in [0.2, 0.5, 3.0] {
                let p = k.deproject(px, depth);
                assert!((p.z - depth).abs() < 1e-15);
                let back = k.project(&p).unwrap();
                worst = worst.max(pixel_error(back, px));
            }
        }
        worst
    }

    #[test]
    fn round_trip_without_distortion_is_exact() {
        let k = camera(DistortionModel::None, COEFFS);
        assert!(worst_round_trip(&k) < 1e-9);
        let k = camera(DistortionModel::BrownConrady, [0.0; 5]);
        assert!(worst_round_trip(&k) < 1e-9);
    }

    /// Ten fixed-point iterations leave a residual that grows towards the corners (r^2 about
    /// 1.3 for the D435). With these coefficients it is ~3e-11 px in f64 (measured);
    /// librealsense, in f32, is limited to ~1e-4 px by rounding instead.
    #[test]
    fn round_trip_brown_conrady_across_image() {
        let k = camera(DistortionModel::BrownConrady, COEFFS);
        let worst = worst_round_trip(&k);
        assert!(worst < 1e-6, "worst round trip error {worst} px");
        let centre = k.project(&k.deproject([421.4, 240.9], 1.0)).unwrap();
        assert!(pixel_error(centre, [421.4, 240.9]) < 1e-9);
    }

    #[test]
    fn round_trip_inverse_brown_conrady_across_image() {
        let k = camera(DistortionModel::InverseBrownConrady, COEFFS);
        let worst = worst_round_trip(&k);
        assert!(worst < 1e-6, "worst round trip error {worst} px");
    }

    #[test]
    fn round_trip_is_tight_in_the_central_region() {
        for model in [
            DistortionModel::BrownConrady,
            DistortionModel::InverseBrownConrady,
        ] {
            let k = camera(model, COEFFS);
            for px in [[300.0, 200.0], [520.0, 300.0], [421.0, 150.0]] {
                let back = k.project(&k.deproject(px, 0.7)).unwrap();
                assert!(pixel_error(back, px) < 1e-6, "{model:?} {px:?} -> {back:?}");
            }
        }
    }

    #[test]
    fn project_rejects_points_behind_or_on_the_camera_plane() {
        let k = Intrinsics::d435_848x480();
        assert_eq!(k.project(&Point3::new(0.1, 0.1, 0.0)), None);
        assert_eq!(k.project(&Point3::new(0.1, 0.1, -1.0)), None);
        assert_eq!(k.project(&Point3::new(0.1, 0.1, f64::NAN)), None);
    }

    #[test]
    fn pinhole_known_values() {
        let k = camera(DistortionModel::None, COEFFS);
        let px = k.project(&Point3::new(0.1, -0.05, 0.5)).unwrap();
        assert!(pixel_error(px, [421.4 + 426.8 * 0.2, 240.9 - 426.8 * 0.1]) < 1e-9);
        let p = k.deproject([421.4 + 42.68, 240.9], 2.0);
        assert!((p - Point3::new(0.2, 0.0, 2.0)).norm() < 1e-12);
    }

    #[test]
    fn brown_conrady_known_value() {
        let k = camera(DistortionModel::BrownConrady, COEFFS);
        let [k1, k2, p1, p2, k3] = COEFFS;
        let (x, y) = (0.3_f64, -0.2_f64);
        let r2 = x * x + y * y;
        let f = 1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2;
        // Tangential terms from the undistorted x, y.
        let xd = x * f + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
        let yd = y * f + 2.0 * p2 * x * y + p1 * (r2 + 2.0 * y * y);
        let expected = [426.8 * xd + 421.4, 426.8 * yd + 240.9];
        let got = k.project(&Point3::new(0.3, -0.2, 1.0)).unwrap();
        assert!(pixel_error(got, expected) < 1e-9, "{got:?} vs {expected:?}");
        // Same ray at another depth lands on the same pixel.
        let got = k.project(&Point3::new(0.6, -0.4, 2.0)).unwrap();
        assert!(pixel_error(got, expected) < 1e-9);
        // By hand: r2 = 0.13, f = 1.01217697, xd = 0.303378091, yd = -0.202165394.
        assert!((xd - 0.303_378_091).abs() < 1e-9 && (yd + 0.202_165_394).abs() < 1e-9);
        // Deprojecting that pixel recovers the ray.
        let p = k.deproject(expected, 1.0);
        assert!((p - Point3::new(0.3, -0.2, 1.0)).norm() < 1e-6);
    }

    #[test]
    fn inverse_brown_conrady_known_value() {
        let k = camera(DistortionModel::InverseBrownConrady, COEFFS);
        let [k1, k2, p1, p2, k3] = COEFFS;
        let (x, y) = (0.3_f64, -0.2_f64);
        let r2 = x * x + y * y;
        let f = 1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2;
        // Radial first, then tangential terms from the radially scaled point (r2 unchanged).
        let (xs, ys) = (x * f, y * f);
        let xd = xs + 2.0 * p1 * xs * ys + p2 * (r2 + 2.0 * xs * xs);
        let yd = ys + 2.0 * p2 * xs * ys + p1 * (r2 + 2.0 * ys * ys);
        let expected = [426.8 * xd + 421.4, 426.8 * yd + 240.9];
        let got = k.project(&Point3::new(0.3, -0.2, 1.0)).unwrap();
        assert!(pixel_error(got, expected) < 1e-9, "{got:?} vs {expected:?}");
        // By hand: xd = 0.3033729455, yd = -0.2021619637.
        assert!((xd - 0.303_372_945_5).abs() < 1e-9 && (yd + 0.202_161_963_7).abs() < 1e-9);
        // The two variants differ in the tangential term (by about 5e-6 here).
        let plain = camera(DistortionModel::BrownConrady, COEFFS)
            .project(&Point3::new(0.3, -0.2, 1.0))
            .unwrap();
        assert!(pixel_error(plain, got) > 1e-4);
        let p = k.deproject(expected, 1.0);
        assert!((p - Point3::new(0.3, -0.2, 1.0)).norm() < 1e-6);
    }

    #[test]
    fn tiny_coefficients_are_ignored_on_deprojection_like_librealsense() {
        let k = camera(DistortionModel::BrownConrady, [1e-9; 5]);
        let p = k.deproject([800.0, 10.0], 1.0);
        let x = (800.0 - 421.4) / 426.8;
        let y = (10.0 - 240.9) / 426.8;
        assert_eq!(p, Point3::new(x, y, 1.0));
    }
}
