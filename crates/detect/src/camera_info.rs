//! The camera's intrinsics as they arrive on the wire (`CameraInfo`), checked into the
//! [`Intrinsics`] the detectors take.

use edgetrace_optics::{DistortionModel, Intrinsics, OpticsError};
use edgetrace_proto::v1::{self, CameraInfo};

/// Why a `CameraInfo` gives no usable intrinsics.
#[derive(Debug, thiserror::Error)]
pub enum CameraInfoError {
    /// The distortion model is none of the wire's known values.
    #[error("camera info has an unknown distortion model {0}")]
    UnknownModel(i32),
    /// Not the five Brown-Conrady coefficients `[k1, k2, p1, p2, k3]`.
    #[error("camera info has {0} distortion coefficients, not 5")]
    Coefficients(usize),
    /// The intrinsics are out of range (an empty image, a focal length that is not positive…).
    #[error("camera info: {0}")]
    Invalid(#[from] OpticsError),
}

/// Intrinsics from the wire, checked.
pub fn intrinsics_from_info(info: &CameraInfo) -> Result<Intrinsics, CameraInfoError> {
    let model = match v1::DistortionModel::try_from(info.model) {
        Ok(v1::DistortionModel::None) => DistortionModel::None,
        Ok(v1::DistortionModel::BrownConrady) => DistortionModel::BrownConrady,
        Ok(v1::DistortionModel::InverseBrownConrady) => DistortionModel::InverseBrownConrady,
        _ => return Err(CameraInfoError::UnknownModel(info.model)),
    };
    let coeffs: [f64; 5] = info
        .coeffs
        .as_slice()
        .try_into()
        .map_err(|_| CameraInfoError::Coefficients(info.coeffs.len()))?;
    let intrinsics = Intrinsics {
        width: info.width,
        height: info.height,
        fx: info.fx,
        fy: info.fy,
        ppx: info.ppx,
        ppy: info.ppy,
        model,
        coeffs,
    };
    intrinsics.validate()?;
    Ok(intrinsics)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The D435 848x480 intrinsics with distortion, as the camera sends them.
    fn d435_info() -> CameraInfo {
        CameraInfo {
            width: 848,
            height: 480,
            fx: 426.8,
            fy: 427.1,
            ppx: 421.4,
            ppy: 240.9,
            model: v1::DistortionModel::InverseBrownConrady as i32,
            coeffs: vec![0.1, -0.2, 0.001, 0.002, 0.03],
            ..Default::default()
        }
    }

    #[test]
    fn every_field_of_good_camera_info_is_taken() {
        let k = intrinsics_from_info(&d435_info()).unwrap();
        assert_eq!(
            k,
            Intrinsics {
                width: 848,
                height: 480,
                fx: 426.8,
                fy: 427.1,
                ppx: 421.4,
                ppy: 240.9,
                model: DistortionModel::InverseBrownConrady,
                coeffs: [0.1, -0.2, 0.001, 0.002, 0.03],
            }
        );
    }

    #[test]
    fn an_unknown_model_a_wrong_coefficient_count_and_an_empty_image_are_refused() {
        let unknown = CameraInfo {
            model: 99,
            ..d435_info()
        };
        assert!(matches!(
            intrinsics_from_info(&unknown),
            Err(CameraInfoError::UnknownModel(99))
        ));
        let four = CameraInfo {
            coeffs: vec![0.0; 4],
            ..d435_info()
        };
        assert_eq!(
            intrinsics_from_info(&four).unwrap_err().to_string(),
            "camera info has 4 distortion coefficients, not 5"
        );
        let empty = CameraInfo {
            width: 0,
            ..d435_info()
        };
        assert!(matches!(
            intrinsics_from_info(&empty),
            Err(CameraInfoError::Invalid(_))
        ));
    }
}
