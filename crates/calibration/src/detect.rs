//! Where the checkerboard is in one colour image: OpenCV `findChessboardCorners` and
//! `cornerSubPix`, the board's 180° ambiguity resolved by the colour of the square outside the
//! first corner, then `solvePnP` for T_camera_board with the cell's intrinsics. The corners are
//! deprojected through the cell's own lens model first (and PnP runs on normalised image
//! coordinates), so every distortion model librealsense knows is handled the same way as
//! everywhere else in the cell.

use edgetrace_optics::Intrinsics;
use edgetrace_sim::Checkerboard;
use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use opencv::core::{self, Mat, Point2d, Point2f, Point3d, Size, TermCriteria, Vec3b, Vector};
use opencv::prelude::*;
use opencv::{calib3d, imgproc};
use thiserror::Error;

/// Largest accepted RMS reprojection error of the fitted board pose (pixels).
const MAX_REPROJECTION_PX: f64 = 1.0;
/// Half size of the `cornerSubPix` search window (pixels).
const SUBPIX_HALF_WINDOW: i32 = 5;

#[derive(Debug, Error)]
pub enum DetectError {
    #[error("image is {got} bytes, expected {expected} ({width} x {height} RGB8)")]
    BadImage {
        got: usize,
        expected: usize,
        width: u32,
        height: u32,
    },
    #[error("the {cols} x {rows} checkerboard is not (fully) in the image")]
    NotFound { cols: u32, rows: u32 },
    #[error("the board pose does not fit its corners: RMS reprojection {rms_px:.2} px")]
    BadFit { rms_px: f64 },
    #[error("opencv: {0}")]
    Opencv(#[from] opencv::Error),
}

/// The board's pose in the camera frame, T_camera_board, from one RGB8 image.
pub fn locate_board(
    rgb: &[u8],
    intrinsics: &Intrinsics,
    board: &Checkerboard,
) -> Result<Isometry3<f64>, DetectError> {
    let (width, height) = (intrinsics.width, intrinsics.height);
    let expected = width as usize * height as usize * 3;
    if rgb.len() != expected {
        return Err(DetectError::BadImage {
            got: rgb.len(),
            expected,
            width,
            height,
        });
    }
    let colour = Mat::new_rows_cols_with_bytes::<Vec3b>(height as i32, width as i32, rgb)?;
    let mut grey = Mat::default();
    imgproc::cvt_color(&colour, &mut grey, imgproc::COLOR_RGB2GRAY, 0)?;

    let mut corners = Vector::<Point2f>::new();
    let pattern = Size::new(board.cols() as i32, board.rows() as i32);
    let flags = calib3d::CALIB_CB_ADAPTIVE_THRESH | calib3d::CALIB_CB_NORMALIZE_IMAGE;
    let not_found = DetectError::NotFound {
        cols: board.cols(),
        rows: board.rows(),
    };
    if !calib3d::find_chessboard_corners(&grey, pattern, &mut corners, flags)? {
        return Err(not_found);
    }
    let criteria = TermCriteria::new(core::TermCriteria_COUNT + core::TermCriteria_EPS, 50, 1e-4)?;
    imgproc::corner_sub_pix(
        &grey,
        &mut corners,
        Size::new(SUBPIX_HALF_WINDOW, SUBPIX_HALF_WINDOW),
        Size::new(-1, -1),
        criteria,
    )?;
    let mut pixels: Vec<[f64; 2]> = corners
        .iter()
        .map(|p| [f64::from(p.x), f64::from(p.y)])
        .collect();

    let mut pose = fit_pose(&pixels, intrinsics, board)?;
    // Corner 0 has a black square diagonally outside it; if the image shows white there,
    // OpenCV numbered the corners from the other end.
    let s = board.square_m();
    let outside_first = grey_at(
        &grey,
        intrinsics,
        &pose,
        Point3::new(-s / 2.0, -s / 2.0, 0.0),
    );
    let beside_first = grey_at(
        &grey,
        intrinsics,
        &pose,
        Point3::new(s / 2.0, -s / 2.0, 0.0),
    );
    match (outside_first, beside_first) {
        (Some(black), Some(white)) if black > white => {
            pixels.reverse();
            pose = fit_pose(&pixels, intrinsics, board)?;
        }
        (Some(_), Some(_)) => {}
        _ => return Err(not_found),
    }
    Ok(pose)
}

/// solvePnP on the deprojected corners; checks the RMS reprojection error in pixels.
fn fit_pose(
    pixels: &[[f64; 2]],
    intrinsics: &Intrinsics,
    board: &Checkerboard,
) -> Result<Isometry3<f64>, DetectError> {
    let object: Vector<Point3d> = board
        .corners()
        .iter()
        .map(|p| Point3d::new(p.x, p.y, p.z))
        .collect();
    let normalised: Vector<Point2d> = pixels
        .iter()
        .map(|&px| {
            let ray = intrinsics.deproject(px, 1.0);
            Point2d::new(ray.x, ray.y)
        })
        .collect();
    let identity = Mat::from_slice_2d(&[[1.0f64, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])?;
    let (mut rvec, mut tvec) = (Mat::default(), Mat::default());
    let solved = calib3d::solve_pnp(
        &object,
        &normalised,
        &identity,
        &Mat::default(),
        &mut rvec,
        &mut tvec,
        false,
        calib3d::SOLVEPNP_ITERATIVE,
    )?;
    let vector = |m: &Mat| -> Result<Vector3<f64>, DetectError> {
        Ok(Vector3::new(
            *m.at::<f64>(0)?,
            *m.at::<f64>(1)?,
            *m.at::<f64>(2)?,
        ))
    };
    let pose = Isometry3::from_parts(
        Translation3::from(vector(&tvec)?),
        UnitQuaternion::from_rotation_matrix(&Rotation3::new(vector(&rvec)?)),
    );
    let mut sum = 0.0;
    for (corner, px) in board.corners().iter().zip(pixels) {
        let Some([u, v]) = intrinsics.project(&(pose * corner)) else {
            return Err(DetectError::BadFit {
                rms_px: f64::INFINITY,
            });
        };
        sum += (u - px[0]).powi(2) + (v - px[1]).powi(2);
    }
    let rms_px = (sum / pixels.len() as f64).sqrt();
    if !solved || !rms_px.is_finite() || rms_px > MAX_REPROJECTION_PX {
        return Err(DetectError::BadFit { rms_px });
    }
    Ok(pose)
}

/// Grey level where a board point appears, if inside the image.
fn grey_at(
    grey: &Mat,
    intrinsics: &Intrinsics,
    t_camera_board: &Isometry3<f64>,
    point: Point3<f64>,
) -> Option<u8> {
    let [u, v] = intrinsics.project(&(t_camera_board * point))?;
    let (u, v) = (u.round(), v.round());
    let inside =
        u >= 0.0 && v >= 0.0 && u < f64::from(intrinsics.width) && v < f64::from(intrinsics.height);
    inside
        .then(|| grey.at_2d::<u8>(v as i32, u as i32).ok().copied())
        .flatten()
}

#[cfg(test)]
mod tests {
    use super::*;
    use edgetrace_sim::render_checkerboard;

    fn board() -> Checkerboard {
        Checkerboard::new(9, 6, 0.025).unwrap()
    }

    /// T_board_camera: 0.35 m in front of the board's middle, looking at it, turned by `roll`
    /// about the view axis, tilted by `tilt` about the board's y.
    fn view(roll: f64, tilt: f64) -> Isometry3<f64> {
        let centre = Vector3::new(0.1, 0.0625, 0.0);
        let r = UnitQuaternion::from_euler_angles(0.0, tilt, 0.0)
            * UnitQuaternion::from_euler_angles(0.0, 0.0, roll);
        Isometry3::from_parts(
            Translation3::from(centre - r * Vector3::new(0.0, 0.0, 0.35)),
            r,
        )
    }

    #[test]
    fn finds_the_true_pose_from_any_roll() {
        let k = Intrinsics::d435_848x480();
        // Rolls past 90° would number the corners from the other end without the colour check.
        for (roll, tilt) in [
            (0.0, 0.0),
            (0.5, 0.3),
            (2.8, -0.35),
            (-2.0, 0.2),
            (3.1, 0.0),
        ] {
            let t_board_camera = view(roll, tilt);
            let image = render_checkerboard(&board(), &k, &t_board_camera);
            let found = locate_board(&image, &k, &board()).unwrap();
            let truth = t_board_camera.inverse();
            let dt = (found.translation.vector - truth.translation.vector).norm();
            let dr = found.rotation.angle_to(&truth.rotation).to_degrees();
            assert!(dt < 0.5e-3, "roll {roll}: {:.3} mm", dt * 1e3);
            // A square-on view pins the board's tilt least well (0.2° here); tilted ones do
            // better, and hand-eye calibration averages over many.
            assert!(dr < 0.25, "roll {roll}: {dr:.3} deg");
        }
    }

    #[test]
    fn the_d435_colour_noise_in_a_scene_costs_little_accuracy() {
        use edgetrace_sim::{ColorNoise, NoiseModel, render_noisy_with_board, scene_by_name};
        let k = Intrinsics::d435_848x480();
        let scene = scene_by_name("aerostructure-600").unwrap();
        // The camera 0.3 m up, looking along world +x at the plate, the board before it.
        let axes = nalgebra::Matrix3::from_columns(&[-Vector3::y(), -Vector3::z(), Vector3::x()]);
        let t_world_camera = Isometry3::from_parts(
            Translation3::new(0.1, 0.0, 0.3),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(axes)),
        );
        let noise = NoiseModel::d435().with_color_noise(ColorNoise::d435_rgb());
        for (seed, (roll, tilt)) in [(1, (0.4, 0.3)), (2, (-2.5, -0.2)), (3, (1.2, 0.1))] {
            let t_board_camera = view(roll, tilt);
            let t_world_board = t_world_camera * t_board_camera.inverse();
            let b = board();
            let frame = render_noisy_with_board(
                &scene,
                Some((&b, &t_world_board)),
                &k,
                &t_world_camera,
                &noise,
                seed,
            );
            let found = locate_board(&frame.color_rgb, &k, &b).unwrap();
            let truth = t_board_camera.inverse();
            let dt = (found.translation.vector - truth.translation.vector).norm();
            let dr = found.rotation.angle_to(&truth.rotation).to_degrees();
            assert!(dt < 1e-3 && dr < 0.25, "{:.3} mm {dr:.3} deg", dt * 1e3);
        }
    }

    #[test]
    fn no_board_and_bad_images_are_errors() {
        let k = Intrinsics::d435_at(424, 240);
        // Looking away from the board.
        let away = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, -0.3),
            UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
        );
        let image = render_checkerboard(&board(), &k, &away);
        assert!(matches!(
            locate_board(&image, &k, &board()),
            Err(DetectError::NotFound { .. })
        ));
        // Half the board out of view.
        let shifted = view(0.0, 0.0) * Translation3::new(0.25, 0.0, 0.0);
        let image = render_checkerboard(&board(), &k, &shifted);
        assert!(matches!(
            locate_board(&image, &k, &board()),
            Err(DetectError::NotFound { .. })
        ));
        let e = locate_board(&[0u8; 10], &k, &board()).unwrap_err();
        assert!(matches!(e, DetectError::BadImage { got: 10, .. }), "{e}");
    }
}
