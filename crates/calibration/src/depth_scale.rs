//! The depth camera's scale error, from the still views of the fixed board: in each view the
//! depth measured over the board's inner corners, taken along the board's normal, is k times the
//! camera's distance to the board's plane, which the hand-eye calibration gives (the board's
//! plane from its mean pose over the views, the camera from the arm's kinematics). k is fitted
//! over the views by least squares through the origin.
//!
//! The board's distance comes from PnP, which scales with the focal length: a focal length
//! 0.5 % off shows as a depth scale 0.5 % off, which then keeps depth and image consistent. A
//! line through (camera position along the normal, measured distance) would not depend on the
//! PnP distance, but its slope rests on distance differences of a few centimetres, and the
//! depth's smooth error over the image (0.1 % shifts from view to view as the board moves in
//! the image) biased it by 0.5 % in simulation; the ratio to the whole distance does not
//! magnify them. Pure logic.

use edgetrace_optics::Intrinsics;
use edgetrace_sim::Checkerboard;
use nalgebra::{Isometry3, Point3, Unit, Vector3};
use thiserror::Error;

/// Fewest views with depth on the board.
pub const MIN_VIEWS: usize = 3;
/// Fewest valid depth pixels over the board in a view for it to count.
const MIN_PIXELS: usize = 200;
/// Every this many pixels along rows and columns are read.
const PIXEL_STEP: usize = 2;
/// Pixels further than this many robust standard deviations from a view's median are left out.
const OUTLIER_SIGMAS: f64 = 3.0;

/// A depth image as a frame carries it.
#[derive(Debug, Clone, Copy)]
pub struct DepthImage<'a> {
    pub width: u32,
    pub height: u32,
    /// Metres per unit.
    pub scale_m: f64,
    /// Little-endian u16 per pixel, row-major; 0 is no data.
    pub depth_u16le: &'a [u8],
}

impl DepthImage<'_> {
    fn at(&self, u: usize, v: usize) -> Option<f64> {
        let i = 2 * (v * self.width as usize + u);
        let raw = u16::from_le_bytes([*self.depth_u16le.get(i)?, *self.depth_u16le.get(i + 1)?]);
        (raw > 0).then(|| f64::from(raw) * self.scale_m)
    }
}

/// One still view for the depth scale.
#[derive(Debug, Clone, Copy)]
pub struct DepthView<'a> {
    /// Where the camera was: the flange's forward kinematics times the calibrated hand-eye.
    pub t_base_camera: Isometry3<f64>,
    /// The board as PnP saw it (only to pick the pixels that lie on it).
    pub t_camera_board: Isometry3<f64>,
    pub depth: DepthImage<'a>,
}

/// The depth scale found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthScale {
    /// Measured depth over true depth, less one (0.012: the camera reads 1.2 % long).
    pub error: f64,
    /// Its standard uncertainty.
    pub sigma: f64,
    /// RMS of the views' measured distances about k times the calibrated ones (mm).
    pub residual_mm: f64,
    pub views: usize,
}

#[derive(Debug, Error, PartialEq)]
pub enum DepthScaleError {
    #[error("the image's depth is {got} bytes, expected {expected}")]
    BadDepth { got: usize, expected: usize },
    #[error("depth over the board in {found} views; at least {MIN_VIEWS} are needed")]
    TooFewViews { found: usize },
}

/// The measured distance from the camera to the board's plane along `normal` (base frame),
/// from the depth over the board's inner corners; `None` with too few valid pixels.
fn measured_distance(
    view: &DepthView,
    intrinsics: &Intrinsics,
    board: &Checkerboard,
    normal: &Unit<Vector3<f64>>,
) -> Option<f64> {
    let normal_in_camera = view.t_base_camera.rotation.inverse() * normal.into_inner();
    let board_origin = view.t_camera_board.translation.vector;
    let board_normal = view.t_camera_board.rotation * Vector3::z();
    let to_board = view.t_camera_board.inverse();
    let (x_max, y_max) = (
        f64::from(board.cols() - 1) * board.square_m(),
        f64::from(board.rows() - 1) * board.square_m(),
    );
    // The pixels around the board's inner corners.
    let projected: Vec<[f64; 2]> = [(0.0, 0.0), (x_max, 0.0), (0.0, y_max), (x_max, y_max)]
        .iter()
        .filter_map(|&(x, y)| intrinsics.project(&(view.t_camera_board * Point3::new(x, y, 0.0))))
        .collect();
    if projected.len() < 4 {
        return None;
    }
    let range = |axis: usize, size: u32| {
        let lo = projected
            .iter()
            .map(|p| p[axis])
            .fold(f64::INFINITY, f64::min);
        let hi = projected
            .iter()
            .map(|p| p[axis])
            .fold(f64::NEG_INFINITY, f64::max);
        (lo.floor().max(0.0) as usize)..(hi.ceil().min(f64::from(size) - 1.0).max(0.0) as usize)
    };
    let mut along: Vec<f64> = Vec::new();
    for v in range(1, view.depth.height).step_by(PIXEL_STEP) {
        for u in range(0, view.depth.width).step_by(PIXEL_STEP) {
            let Some(z) = view.depth.at(u, v) else {
                continue;
            };
            let ray = intrinsics.deproject([u as f64, v as f64], 1.0).coords;
            let facing = board_normal.dot(&ray);
            if facing.abs() < 1e-6 {
                continue;
            }
            let on_board =
                to_board * Point3::from(ray * (board_normal.dot(&board_origin) / facing));
            if (0.0..=x_max).contains(&on_board.x) && (0.0..=y_max).contains(&on_board.y) {
                along.push(z * normal_in_camera.dot(&ray));
            }
        }
    }
    if along.len() < MIN_PIXELS {
        return None;
    }
    robust_mean(&mut along)
}

/// The mean of the values within [`OUTLIER_SIGMAS`] robust deviations of their median.
fn robust_mean(values: &mut [f64]) -> Option<f64> {
    let median = |v: &mut [f64]| {
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied()
    };
    let middle = median(values)?;
    let mut deviations: Vec<f64> = values.iter().map(|v| (v - middle).abs()).collect();
    let limit = OUTLIER_SIGMAS * 1.4826 * median(&mut deviations)?;
    let kept: Vec<f64> = values
        .iter()
        .copied()
        .filter(|v| (v - middle).abs() <= limit.max(1e-9))
        .collect();
    (!kept.is_empty()).then(|| kept.iter().sum::<f64>() / kept.len() as f64)
}

/// The depth scale error from still views of `board`, which stands at `t_base_board` (the
/// hand-eye calibration's mean board pose; its print faces −z).
pub fn estimate(
    views: &[DepthView],
    intrinsics: &Intrinsics,
    board: &Checkerboard,
    t_base_board: &Isometry3<f64>,
) -> Result<DepthScale, DepthScaleError> {
    let normal = Unit::new_normalize(t_base_board.rotation * -Vector3::z());
    let plane = normal.dot(&t_base_board.translation.vector);
    // Per view: the calibrated distance to the plane along the normal (signed: the camera is on
    // the normal's side, so negative) and the measured one.
    let mut points: Vec<(f64, f64)> = Vec::new();
    for view in views {
        let expected = 2 * view.depth.width as usize * view.depth.height as usize;
        if view.depth.depth_u16le.len() != expected {
            return Err(DepthScaleError::BadDepth {
                got: view.depth.depth_u16le.len(),
                expected,
            });
        }
        if let Some(h) = measured_distance(view, intrinsics, board, &normal) {
            points.push((
                plane - normal.dot(&view.t_base_camera.translation.vector),
                h,
            ));
        }
    }
    let n = points.len();
    if n < MIN_VIEWS {
        return Err(DepthScaleError::TooFewViews { found: n });
    }
    let sgg: f64 = points.iter().map(|(g, _)| g * g).sum();
    let k = points.iter().map(|(g, h)| g * h).sum::<f64>() / sgg;
    let squares: f64 = points.iter().map(|(g, h)| (h - k * g).powi(2)).sum();
    Ok(DepthScale {
        error: k - 1.0,
        sigma: (squares / (n - 1) as f64 / sgg).sqrt(),
        residual_mm: (squares / n as f64).sqrt() * 1e3,
        views: n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn board() -> Checkerboard {
        Checkerboard::new(9, 6, 0.02).unwrap()
    }

    /// The board standing in the base frame: its face (−z of its frame) towards −y.
    fn t_base_board() -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(-0.08, 0.62, 0.30),
            UnitQuaternion::from_euler_angles(-std::f64::consts::FRAC_PI_2, 0.0, 0.0),
        )
    }

    /// A camera `distance` in front of the board's middle, tilted by `tilt` about its own x.
    fn camera(distance: f64, tilt: f64) -> Isometry3<f64> {
        let board = t_base_board();
        let middle = board * Point3::new(0.08, 0.05, 0.0);
        let facing = board.rotation * UnitQuaternion::from_euler_angles(tilt, 0.0, 0.0);
        let back = facing * Vector3::z() * distance;
        Isometry3::from_parts(Translation3::from(middle.coords - back), facing)
    }

    /// The depth image of the board from `t_base_camera`, each depth times `1 + error`
    /// (a plane through the board, everything else no data).
    fn render(k: &Intrinsics, t_base_camera: &Isometry3<f64>, error: f64) -> Vec<u8> {
        let t_camera_board = t_base_camera.inverse() * t_base_board();
        let n = t_camera_board.rotation * Vector3::z();
        let d = n.dot(&t_camera_board.translation.vector);
        let mut bytes = Vec::with_capacity(2 * (k.width * k.height) as usize);
        for v in 0..k.height {
            for u in 0..k.width {
                let ray = k.deproject([f64::from(u), f64::from(v)], 1.0).coords;
                let z = d / n.dot(&ray) * (1.0 + error);
                let raw = if z > 0.0 { (z * 1e4).round() as u16 } else { 0 };
                bytes.extend_from_slice(&raw.to_le_bytes());
            }
        }
        bytes
    }

    fn views_at(
        k: &Intrinsics,
        error: f64,
        poses: &[(f64, f64)],
    ) -> Vec<(Isometry3<f64>, Vec<u8>)> {
        poses
            .iter()
            .map(|&(distance, tilt)| {
                let pose = camera(distance, tilt);
                (pose, render(k, &pose, error))
            })
            .collect()
    }

    /// The estimate from `views` with the board believed at `believed`.
    fn estimate_believing(
        k: &Intrinsics,
        views: &[(Isometry3<f64>, Vec<u8>)],
        believed: &Isometry3<f64>,
    ) -> Result<DepthScale, DepthScaleError> {
        let views: Vec<DepthView> = views
            .iter()
            .map(|(pose, bytes)| DepthView {
                t_base_camera: *pose,
                t_camera_board: pose.inverse() * believed,
                depth: DepthImage {
                    width: k.width,
                    height: k.height,
                    scale_m: 1e-4,
                    depth_u16le: bytes,
                },
            })
            .collect();
        estimate(&views, k, &board(), believed)
    }

    fn estimate_from(
        k: &Intrinsics,
        views: &[(Isometry3<f64>, Vec<u8>)],
    ) -> Result<DepthScale, DepthScaleError> {
        estimate_believing(k, views, &t_base_board())
    }

    const POSES: [(f64, f64); 5] = [
        (0.30, 0.0),
        (0.34, 0.2),
        (0.38, -0.15),
        (0.32, 0.3),
        (0.40, 0.1),
    ];

    #[test]
    fn a_depth_that_reads_long_or_short_is_measured() {
        let k = Intrinsics::d435_848x480();
        for error in [0.0, 0.012, -0.008] {
            let found = estimate_from(&k, &views_at(&k, error, &POSES)).unwrap();
            assert!((found.error - error).abs() < 2e-4, "{error}: {found:?}");
            assert_eq!(found.views, 5);
            assert!(found.residual_mm < 0.1, "{found:?}");
        }
    }

    #[test]
    fn a_board_believed_off_in_its_own_plane_makes_no_difference() {
        // The depth is of the true board; the pixels are picked and the plane taken from a
        // board belief 4 mm along its rows and 0.02° turned, as a hand-eye calibration leaves
        // it.
        let k = Intrinsics::d435_848x480();
        let views = views_at(&k, 0.01, &POSES);
        let off = Isometry3::from_parts(
            Translation3::new(0.004, 0.0, 0.0),
            UnitQuaternion::from_euler_angles(0.0003, 0.0, 0.0),
        );
        let found = estimate_believing(&k, &views, &(t_base_board() * off)).unwrap();
        assert!((found.error - 0.01).abs() < 2e-4, "{found:?}");
    }

    #[test]
    fn views_that_cannot_show_the_scale_say_why() {
        let k = Intrinsics::d435_848x480();
        let views = views_at(&k, 0.0, &POSES[..2]);
        let err = estimate_from(&k, &views).unwrap_err();
        assert_eq!(err, DepthScaleError::TooFewViews { found: 2 });
        let mut short = views_at(&k, 0.0, &POSES);
        short[0].1.pop();
        let err = estimate_from(&k, &short).unwrap_err();
        assert!(matches!(err, DepthScaleError::BadDepth { .. }), "{err}");
    }

    #[test]
    fn the_robust_mean_leaves_out_flying_pixels() {
        let mut values = vec![1.0, 1.01, 0.99, 1.0, 1.02, 0.98, 5.0];
        let mean = robust_mean(&mut values).unwrap();
        assert!((mean - 1.0).abs() < 1e-9, "{mean}");
    }
}
