//! Hand-eye calibration from views: each view pairs the flange pose the arm reports
//! (T_base_flange) with the board pose the camera saw (T_camera_board). OpenCV's
//! `calibrateHandEye` solves AX = XB for X = T_flange_camera with the Tsai, Park and Daniilidis
//! methods. Each estimate's residual is the spread of the board pose it implies in the base
//! frame, T_base_board = T_base_flange · X · T_camera_board, across the views: the board is fixed,
//! so with the right X every view puts it in the same place. The estimate with the smallest
//! residual wins.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use opencv::calib3d::{self, HandEyeCalibrationMethod};
use opencv::core::{Mat, Vector};
use opencv::prelude::*;
use thiserror::Error;

/// Fewest views accepted.
pub const MIN_VIEWS: usize = 10;
/// Two views count as a rotation (for the motion check) if the flange turns at least this much
/// between them (degrees).
const MIN_ROTATION_DEG: f64 = 5.0;
/// The rotation axes of the motions must differ by at least this much somewhere (degrees).
const MIN_AXIS_SPREAD_DEG: f64 = 10.0;
/// In the residual used to pick the best method, 1° of rotation spread weighs as much as
/// this many millimetres of translation spread (0.1° at half a metre is about 1 mm).
const MM_PER_DEGREE: f64 = 10.0;

/// One view of the fixed board.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    pub t_base_flange: Isometry3<f64>,
    pub t_camera_board: Isometry3<f64>,
}

/// The hand-eye methods tried.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    Tsai,
    Park,
    Daniilidis,
}

impl Method {
    pub const ALL: [Method; 3] = [Method::Tsai, Method::Park, Method::Daniilidis];

    pub fn name(self) -> &'static str {
        match self {
            Method::Tsai => "Tsai",
            Method::Park => "Park",
            Method::Daniilidis => "Daniilidis",
        }
    }

    fn opencv(self) -> HandEyeCalibrationMethod {
        match self {
            Method::Tsai => HandEyeCalibrationMethod::CALIB_HAND_EYE_TSAI,
            Method::Park => HandEyeCalibrationMethod::CALIB_HAND_EYE_PARK,
            Method::Daniilidis => HandEyeCalibrationMethod::CALIB_HAND_EYE_DANIILIDIS,
        }
    }
}

/// Spread of the implied board pose across the views: RMS distance of each view's board
/// origin from their mean (mm) and RMS angle of each view's board rotation from their mean (°).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Residual {
    pub translation_mm: f64,
    pub rotation_deg: f64,
}

impl Residual {
    /// The single figure estimates are ranked by.
    pub fn score(&self) -> f64 {
        self.translation_mm + MM_PER_DEGREE * self.rotation_deg
    }
}

/// One method's answer.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    pub method: Method,
    pub t_flange_camera: Isometry3<f64>,
    /// The board pose it implies (the mean over the views).
    pub t_base_board: Isometry3<f64>,
    pub residual: Residual,
}

/// Every method's estimate; `best` indexes the one with the smallest residual.
#[derive(Debug, Clone, PartialEq)]
pub struct HandEye {
    pub estimates: Vec<Estimate>,
    pub best: usize,
}

impl HandEye {
    pub fn best(&self) -> &Estimate {
        &self.estimates[self.best]
    }
}

#[derive(Debug, Error)]
pub enum HandEyeError {
    #[error("{got} views of the board; hand-eye calibration needs at least {need}")]
    TooFewViews { got: usize, need: usize },
    #[error("degenerate motion: {0}")]
    Degenerate(String),
    #[error("no method gave a usable answer")]
    NoEstimate,
    #[error("opencv: {0}")]
    Opencv(#[from] opencv::Error),
}

/// Calibrates T_flange_camera from the views with every method.
pub fn calibrate(views: &[View]) -> Result<HandEye, HandEyeError> {
    if views.len() < MIN_VIEWS {
        return Err(HandEyeError::TooFewViews {
            got: views.len(),
            need: MIN_VIEWS,
        });
    }
    check_motion(views)?;
    let mut inputs: [Vector<Mat>; 4] = Default::default();
    for view in views {
        for (pose, (r, t)) in [view.t_base_flange, view.t_camera_board]
            .iter()
            .zip([(0, 1), (2, 3)])
        {
            let (rotation, translation) = to_mats(pose)?;
            inputs[r].push(rotation);
            inputs[t].push(translation);
        }
    }
    let mut estimates = Vec::new();
    for method in Method::ALL {
        let (mut r, mut t) = (Mat::default(), Mat::default());
        calib3d::calibrate_hand_eye(
            &inputs[0],
            &inputs[1],
            &inputs[2],
            &inputs[3],
            &mut r,
            &mut t,
            method.opencv(),
        )?;
        let Some(x) = from_mats(&r, &t)? else {
            continue;
        };
        let (t_base_board, residual) = board_spread(views, &x);
        estimates.push(Estimate {
            method,
            t_flange_camera: x,
            t_base_board,
            residual,
        });
    }
    let best = estimates
        .iter()
        .enumerate()
        .filter(|(_, e)| e.residual.score().is_finite())
        .min_by(|a, b| a.1.residual.score().total_cmp(&b.1.residual.score()))
        .map(|(i, _)| i)
        .ok_or(HandEyeError::NoEstimate)?;
    Ok(HandEye { estimates, best })
}

/// The mean board pose a hand-eye transform implies, and the spread about it.
pub fn board_spread(
    views: &[View],
    t_flange_camera: &Isometry3<f64>,
) -> (Isometry3<f64>, Residual) {
    let boards: Vec<Isometry3<f64>> = views
        .iter()
        .map(|v| v.t_base_flange * t_flange_camera * v.t_camera_board)
        .collect();
    let n = boards.len() as f64;
    let mean_t = boards
        .iter()
        .map(|b| b.translation.vector)
        .sum::<Vector3<f64>>()
        / n;
    // Quaternion mean, each one on the first one's hemisphere.
    let first = boards[0].rotation.coords;
    let sum = boards
        .iter()
        .map(|b| {
            let q = b.rotation.coords;
            if q.dot(&first) < 0.0 { -q } else { q }
        })
        .sum::<nalgebra::Vector4<f64>>();
    let mean_r = UnitQuaternion::from_quaternion(nalgebra::Quaternion::from(sum));
    let rms = |sq: f64| (sq / n).sqrt();
    let residual = Residual {
        translation_mm: rms(boards
            .iter()
            .map(|b| (b.translation.vector - mean_t).norm_squared())
            .sum())
            * 1e3,
        rotation_deg: rms(boards
            .iter()
            .map(|b| b.rotation.angle_to(&mean_r).powi(2))
            .sum())
        .to_degrees(),
    };
    (
        Isometry3::from_parts(Translation3::from(mean_t), mean_r),
        residual,
    )
}

/// Hand-eye calibration needs the flange to rotate between views about at least two
/// different axes; pure translations, or rotations about one axis only, leave X undetermined.
pub fn check_motion(views: &[View]) -> Result<(), HandEyeError> {
    let mut axes: Vec<Vector3<f64>> = Vec::new();
    for (i, a) in views.iter().enumerate() {
        for b in &views[i + 1..] {
            let motion = a.t_base_flange.rotation.inverse() * b.t_base_flange.rotation;
            if motion.angle().to_degrees() >= MIN_ROTATION_DEG
                && let Some(axis) = motion.axis()
            {
                axes.push(axis.into_inner());
            }
        }
    }
    if axes.is_empty() {
        return Err(HandEyeError::Degenerate(format!(
            "the flange turns less than {MIN_ROTATION_DEG}° between any two views"
        )));
    }
    let min_sine = MIN_AXIS_SPREAD_DEG.to_radians().sin();
    let spread = axes
        .iter()
        .any(|a| axes.iter().any(|b| a.cross(b).norm() >= min_sine));
    if !spread {
        return Err(HandEyeError::Degenerate(format!(
            "every rotation between views is about nearly the same axis (within \
             {MIN_AXIS_SPREAD_DEG}°); turn the flange about at least two different axes"
        )));
    }
    Ok(())
}

fn to_mats(pose: &Isometry3<f64>) -> Result<(Mat, Mat), opencv::Error> {
    let r = pose.rotation.to_rotation_matrix();
    let rows: Vec<[f64; 3]> = (0..3).map(|i| [r[(i, 0)], r[(i, 1)], r[(i, 2)]]).collect();
    let t = pose.translation.vector;
    Ok((
        Mat::from_slice_2d(&rows)?,
        Mat::from_slice_2d(&[[t.x], [t.y], [t.z]])?,
    ))
}

/// The transform OpenCV returned; `None` if it is not a finite rotation and translation.
fn from_mats(r: &Mat, t: &Mat) -> Result<Option<Isometry3<f64>>, opencv::Error> {
    let mut m = Matrix3::zeros();
    for i in 0..3 {
        for j in 0..3 {
            m[(i, j)] = *r.at_2d::<f64>(i as i32, j as i32)?;
        }
    }
    let v = Vector3::new(*t.at::<f64>(0)?, *t.at::<f64>(1)?, *t.at::<f64>(2)?);
    if !(m.iter().all(|x| x.is_finite()) && v.iter().all(|x| x.is_finite())) {
        return Ok(None);
    }
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&m));
    Ok(Some(Isometry3::from_parts(Translation3::from(v), rotation)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng, rngs::StdRng};

    fn truth() -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(0.05, 0.003, -0.01),
            UnitQuaternion::from_euler_angles(0.01, -0.02, -1.55),
        )
    }

    fn board() -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(0.65, 0.1, 0.2),
            UnitQuaternion::from_euler_angles(-1.6, 0.0, 1.5),
        )
    }

    /// Views from random flange poses; board poses exact, or with `noise_m` / `noise_rad`
    /// Gaussian-ish perturbation (uniform, for simplicity).
    fn views(n: usize, noise_m: f64, noise_rad: f64, rng: &mut StdRng) -> Vec<View> {
        (0..n)
            .map(|_| {
                let mut u = |s: f64| rng.random_range(-s..=s);
                let t_base_flange = Isometry3::from_parts(
                    Translation3::new(0.3 + u(0.1), u(0.15), 0.3 + u(0.1)),
                    UnitQuaternion::from_euler_angles(u(0.5), 1.5 + u(0.5), u(0.6)),
                );
                let exact = (t_base_flange * truth()).inverse() * board();
                let error = Isometry3::from_parts(
                    Translation3::new(u(noise_m), u(noise_m), u(noise_m)),
                    UnitQuaternion::from_euler_angles(u(noise_rad), u(noise_rad), u(noise_rad)),
                );
                View {
                    t_base_flange,
                    t_camera_board: error * exact,
                }
            })
            .collect()
    }

    fn errors(x: &Isometry3<f64>) -> (f64, f64) {
        (
            (x.translation.vector - truth().translation.vector).norm() * 1e3,
            x.rotation.angle_to(&truth().rotation).to_degrees(),
        )
    }

    #[test]
    fn every_method_recovers_the_truth_from_exact_views() {
        let mut rng = StdRng::seed_from_u64(1);
        let result = calibrate(&views(12, 0.0, 0.0, &mut rng)).unwrap();
        assert_eq!(result.estimates.len(), 3);
        for e in &result.estimates {
            let (dt, dr) = errors(&e.t_flange_camera);
            assert!(
                dt < 0.01 && dr < 0.001,
                "{}: {dt} mm {dr}°",
                e.method.name()
            );
            assert!(e.residual.translation_mm < 0.01, "{:?}", e.residual);
            assert!((e.t_base_board.translation.vector - board().translation.vector).norm() < 1e-5);
        }
    }

    #[test]
    fn noisy_views_give_the_truth_within_a_millimetre_and_a_tenth_of_a_degree() {
        // Board poses off by up to 0.3 mm and 0.03° per axis, as a fitted PnP pose is.
        let mut rng = StdRng::seed_from_u64(2);
        let v = views(15, 0.3e-3, 0.03f64.to_radians(), &mut rng);
        let result = calibrate(&v).unwrap();
        let (dt, dr) = errors(&result.best().t_flange_camera);
        assert!(dt < 1.0 && dr < 0.1, "{dt} mm {dr}°");
        // The residual sees the noise, and a wrong X shows up far larger.
        let r = result.best().residual;
        assert!(r.translation_mm > 0.0 && r.translation_mm < 2.0, "{r:?}");
        let wrong = truth() * Translation3::new(0.015, 0.0, 0.0);
        let (_, wrong_r) = board_spread(&v, &wrong);
        assert!(
            wrong_r.translation_mm > 5.0 * r.translation_mm,
            "{wrong_r:?} vs {r:?}"
        );
    }

    #[test]
    fn too_few_views_and_degenerate_motions_are_refused() {
        let mut rng = StdRng::seed_from_u64(3);
        let few = views(MIN_VIEWS - 1, 0.0, 0.0, &mut rng);
        assert!(matches!(
            calibrate(&few),
            Err(HandEyeError::TooFewViews { got, need: MIN_VIEWS }) if got == MIN_VIEWS - 1
        ));
        // Translations only.
        let base = views(1, 0.0, 0.0, &mut rng)[0];
        let shifted: Vec<View> = (0..12)
            .map(|i| {
                let t_base_flange =
                    Translation3::new(0.01 * f64::from(i), 0.0, 0.0) * base.t_base_flange;
                View {
                    t_base_flange,
                    t_camera_board: (t_base_flange * truth()).inverse() * board(),
                }
            })
            .collect();
        let e = calibrate(&shifted).unwrap_err();
        assert!(e.to_string().contains("turns less than"), "{e}");
        // Rotations about one axis only.
        let turned: Vec<View> = (0..12)
            .map(|i| {
                let turn = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.1 * f64::from(i));
                let t_base_flange = base.t_base_flange * turn;
                View {
                    t_base_flange,
                    t_camera_board: (t_base_flange * truth()).inverse() * board(),
                }
            })
            .collect();
        let e = calibrate(&turned).unwrap_err();
        assert!(e.to_string().contains("same axis"), "{e}");
    }
}
