//! Our deprojection against librealsense's own `rs2_deproject_pixel_to_point`, for each
//! distortion model we implement (none, brown_conrady, inverse_brown_conrady): a grid of pixels
//! over the whole frame, including its corners, at three depths, with D435-like distortion
//! coefficients. librealsense itself runs in the [`Reference`] the caller supplies (the CLI
//! runs its Python binding, pyrealsense2); it computes in single precision, so the two agree to
//! a few 1e-8 m, and the target is 1e-6 m.

use crate::{EvalOptions, Row};
use edgetrace_optics::{DistortionModel, Intrinsics};
use serde::Serialize;

/// Largest accepted difference in any coordinate, metres.
pub const TOLERANCE_M: f64 = 1e-6;
/// Depths at which every pixel is deprojected, metres.
const DEPTHS_M: [f64; 3] = [0.3, 1.0, 3.0];
/// Grid points across and down the frame (corners included).
const GRID: (u32, u32) = (9, 7);

/// One deprojection: the camera, a pixel (librealsense pixel coordinates) and a depth.
#[derive(Debug, Clone, Serialize)]
pub struct Case {
    /// librealsense's name of the model: "none", "brown_conrady" or "inverse_brown_conrady".
    pub model: &'static str,
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub ppx: f64,
    pub ppy: f64,
    pub coeffs: [f64; 5],
    pub pixel: [f64; 2],
    pub depth_m: f64,
}

/// librealsense's deprojection of each case, in order (camera-frame metres).
pub type Reference<'a> = &'a dyn Fn(&[Case]) -> anyhow::Result<Vec<[f64; 3]>>;

/// librealsense's name for `model`.
pub fn model_name(model: DistortionModel) -> &'static str {
    match model {
        DistortionModel::None => "none",
        DistortionModel::BrownConrady => "brown_conrady",
        DistortionModel::InverseBrownConrady => "inverse_brown_conrady",
    }
}

/// The cameras compared: the D435 colour camera at 848x480 with each model; the distorted
/// ones with coefficients of the size a D435's colour lens has.
pub fn cameras() -> Vec<Intrinsics> {
    let base = Intrinsics::d435_848x480();
    vec![
        Intrinsics {
            model: DistortionModel::None,
            coeffs: [0.0; 5],
            ..base
        },
        Intrinsics {
            model: DistortionModel::BrownConrady,
            coeffs: [0.12, -0.25, 0.001, -0.0005, 0.1],
            ..base
        },
        Intrinsics {
            model: DistortionModel::InverseBrownConrady,
            coeffs: [-0.055, 0.065, 0.0008, 0.0009, -0.021],
            ..base
        },
    ]
}

/// Every case for `camera`: the grid of pixels at each depth.
pub fn cases(camera: &Intrinsics) -> Vec<Case> {
    let (nu, nv) = GRID;
    let mut out = Vec::new();
    for depth_m in DEPTHS_M {
        for j in 0..nv {
            for i in 0..nu {
                let u = f64::from(camera.width - 1) * f64::from(i) / f64::from(nu - 1);
                let v = f64::from(camera.height - 1) * f64::from(j) / f64::from(nv - 1);
                out.push(Case {
                    model: model_name(camera.model),
                    width: camera.width,
                    height: camera.height,
                    fx: camera.fx,
                    fy: camera.fy,
                    ppx: camera.ppx,
                    ppy: camera.ppy,
                    coeffs: camera.coeffs,
                    pixel: [u, v],
                    depth_m,
                });
            }
        }
    }
    out
}

/// Largest coordinate difference (m) between our deprojection of `cases` on `camera` and
/// `reference`'s; an error when the reference gave a different number of points.
pub fn max_difference(
    camera: &Intrinsics,
    cases: &[Case],
    reference: &[[f64; 3]],
) -> anyhow::Result<f64> {
    anyhow::ensure!(
        cases.len() == reference.len(),
        "librealsense returned {} points for {} pixels",
        reference.len(),
        cases.len()
    );
    Ok(cases
        .iter()
        .zip(reference)
        .map(|(case, theirs)| {
            let ours = camera.deproject(case.pixel, case.depth_m);
            (0..3)
                .map(|k| (ours[k] - theirs[k]).abs())
                .fold(0.0, f64::max)
        })
        .fold(0.0, f64::max))
}

/// The row: for each model, the largest difference from librealsense. Without a reference the
/// row fails and says why.
pub fn run(options: &EvalOptions, progress: &dyn Fn(&str)) -> anyhow::Result<Vec<Row>> {
    progress("deprojection against librealsense's rs2_deproject_pixel_to_point");
    let mut row = Row {
        experiment: "Deprojection equals librealsense's rs2_deproject_pixel_to_point".into(),
        paper: "librealsense itself".into(),
        ours: String::new(),
        target: format!("≤ {TOLERANCE_M:.0e} m for none, brown_conrady, inverse_brown_conrady"),
        pass: false,
    };
    let Some(reference) = options.librealsense else {
        row.ours = "not measured: no librealsense reference was given".into();
        return Ok(vec![row]);
    };
    let mut parts = Vec::new();
    let mut pass = true;
    for camera in cameras() {
        let cases = cases(&camera);
        let measured =
            reference(&cases).and_then(|theirs| max_difference(&camera, &cases, &theirs));
        match measured {
            Ok(diff) => {
                pass &= diff <= TOLERANCE_M;
                parts.push(format!("{} {diff:.1e} m", model_name(camera.model)));
            }
            Err(e) => {
                row.ours = format!("not measured: {e:#}");
                return Ok(vec![row]);
            }
        }
    }
    let count = cases(&cameras()[0]).len();
    row.ours = format!(
        "largest difference: {} ({count} pixels and depths each)",
        parts.join(", ")
    );
    row.pass = pass;
    Ok(vec![row])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cases_cover_the_frame_corners_at_every_depth() {
        let camera = &cameras()[1];
        let cases = cases(camera);
        assert_eq!(cases.len(), 9 * 7 * DEPTHS_M.len());
        for corner in [[0.0, 0.0], [847.0, 0.0], [0.0, 479.0], [847.0, 479.0]] {
            assert_eq!(
                cases.iter().filter(|c| c.pixel == corner).count(),
                DEPTHS_M.len()
            );
        }
        assert!(cases.iter().all(|c| c.model == "brown_conrady"));
    }

    #[test]
    fn a_reference_that_differs_is_measured_and_a_short_one_refused() {
        let camera = &cameras()[2];
        let cases = cases(camera);
        let mut theirs: Vec<[f64; 3]> = cases
            .iter()
            .map(|c| camera.deproject(c.pixel, c.depth_m).coords.into())
            .collect();
        assert_eq!(max_difference(camera, &cases, &theirs).unwrap(), 0.0);
        theirs[5][1] += 3e-6;
        let diff = max_difference(camera, &cases, &theirs).unwrap();
        assert!((diff - 3e-6).abs() < 1e-12, "{diff}");
        theirs.pop();
        assert!(max_difference(camera, &cases, &theirs).is_err());
    }

    #[test]
    fn without_a_reference_the_row_fails_and_says_why() {
        let options = EvalOptions {
            quick: true,
            out: std::env::temp_dir(),
            tracer: None,
            librealsense: None,
        };
        let rows = run(&options, &|_| {}).unwrap();
        assert!(!rows[0].pass);
        assert!(
            rows[0].ours.contains("no librealsense reference"),
            "{:?}",
            rows[0]
        );
    }
}
