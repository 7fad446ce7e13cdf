//! The intrinsics record (librealsense's `rs2_intrinsics`), the D435 defaults and validation.

use crate::OpticsError;

/// Lens distortion model, named as librealsense's `rs2_distortion`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DistortionModel {
    /// Ideal pinhole: coefficients are ignored.
    None,
    /// `RS2_DISTORTION_BROWN_CONRADY`: closed-form projection, iterative deprojection.
    BrownConrady,
    /// `RS2_DISTORTION_INVERSE_BROWN_CONRADY`: treated as librealsense 2.56 does (see
    /// [`Intrinsics::project`] and [`Intrinsics::deproject`]).
    InverseBrownConrady,
}

/// Pinhole intrinsics in librealsense pixel coordinates: the centre of pixel `(i, j)` is at
/// `(i, j)`. `coeffs` are `[k1, k2, p1, p2, k3]`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub ppx: f64,
    pub ppy: f64,
    pub model: DistortionModel,
    pub coeffs: [f64; 5],
}

const D435_WIDTH: u32 = 848;
const D435_HEIGHT: u32 = 480;

impl Intrinsics {
    /// D435 depth-like 848x480 camera: fx = fy = 426.8, ppx = 421.4, ppy = 240.9,
    /// brown_conrady, zero coeffs (FACTS.md).
    pub fn d435_848x480() -> Self {
        Self {
            width: D435_WIDTH,
            height: D435_HEIGHT,
            fx: 426.8,
            fy: 426.8,
            ppx: 421.4,
            ppy: 240.9,
            model: DistortionModel::BrownConrady,
            coeffs: [0.0; 5],
        }
    }

    /// Same camera scaled to another resolution (fx, fy, ppx, ppy scale with width/height).
    pub fn d435_at(width: u32, height: u32) -> Self {
        let base = Self::d435_848x480();
        let sx = f64::from(width) / f64::from(D435_WIDTH);
        let sy = f64::from(height) / f64::from(D435_HEIGHT);
        Self {
            width,
            height,
            fx: base.fx * sx,
            fy: base.fy * sy,
            ppx: base.ppx * sx,
            ppy: base.ppy * sy,
            ..base
        }
    }

    /// Checks finite positive focal lengths, non-zero size, principal point inside the image
    /// (`0 <= ppx < width`, `0 <= ppy < height`), finite coeffs.
    pub fn validate(&self) -> Result<(), OpticsError> {
        if self.width == 0 || self.height == 0 {
            return Err(OpticsError::EmptyImage {
                width: self.width,
                height: self.height,
            });
        }
        let focal_ok = |f: f64| f.is_finite() && f > 0.0;
        if !focal_ok(self.fx) || !focal_ok(self.fy) {
            return Err(OpticsError::InvalidFocalLength {
                fx: self.fx,
                fy: self.fy,
            });
        }
        let inside = |p: f64, size: u32| p >= 0.0 && p < f64::from(size);
        if !inside(self.ppx, self.width) || !inside(self.ppy, self.height) {
            return Err(OpticsError::PrincipalPointOutsideImage {
                ppx: self.ppx,
                ppy: self.ppy,
                width: self.width,
                height: self.height,
            });
        }
        if let Some((index, &value)) = self.coeffs.iter().enumerate().find(|(_, c)| !c.is_finite())
        {
            return Err(OpticsError::NonFiniteCoefficient { index, value });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn d435_defaults_are_valid() {
        let k = Intrinsics::d435_848x480();
        assert_eq!((k.width, k.height), (848, 480));
        assert_eq!((k.fx, k.fy, k.ppx, k.ppy), (426.8, 426.8, 421.4, 240.9));
        assert_eq!(k.model, DistortionModel::BrownConrady);
        k.validate().unwrap();
    }

    #[test]
    fn d435_at_scales_with_resolution() {
        let k = Intrinsics::d435_at(424, 240);
        assert_eq!((k.width, k.height), (424, 240));
        assert!((k.fx - 213.4).abs() < 1e-12 && (k.fy - 213.4).abs() < 1e-12);
        assert!((k.ppx - 210.7).abs() < 1e-12 && (k.ppy - 120.45).abs() < 1e-12);
        k.validate().unwrap();
        assert_eq!(Intrinsics::d435_at(848, 480), Intrinsics::d435_848x480());
    }

    #[test]
    fn validate_rejects_bad_intrinsics() {
        let good = Intrinsics::d435_848x480();
        type Expect = fn(&OpticsError) -> bool;
        let cases: Vec<(Intrinsics, Expect)> = vec![
            (
                Intrinsics {
                    width: 0,
                    ..good.clone()
                },
                |e| matches!(e, OpticsError::EmptyImage { .. }),
            ),
            (
                Intrinsics {
                    height: 0,
                    ..good.clone()
                },
                |e| matches!(e, OpticsError::EmptyImage { .. }),
            ),
            (
                Intrinsics {
                    fx: 0.0,
                    ..good.clone()
                },
                |e| matches!(e, OpticsError::InvalidFocalLength { .. }),
            ),
            (
                Intrinsics {
                    fy: -1.0,
                    ..good.clone()
                },
                |e| matches!(e, OpticsError::InvalidFocalLength { .. }),
            ),
            (
                Intrinsics {
                    fx: f64::NAN,
                    ..good.clone()
                },
                |e| matches!(e, OpticsError::InvalidFocalLength { .. }),
            ),
            (
                Intrinsics {
                    fy: f64::INFINITY,
                    ..good.clone()
                },
                |e| matches!(e, OpticsError::InvalidFocalLength { .. }),
            ),
            (
                Intrinsics {
                    ppx: 848.0,
                    ..good.clone()
                },
                |e| matches!(e, OpticsError::PrincipalPointOutsideImage { .. }),
            ),
            (
                Intrinsics {
                    ppy: -0.1,
                    ..good.clone()
                },
                |e| matches!(e, OpticsError::PrincipalPointOutsideImage { .. }),
            ),
            (
                Intrinsics {
                    ppx: f64::NAN,
                    ..good.clone()
                },
                |e| matches!(e, OpticsError::PrincipalPointOutsideImage { .. }),
            ),
            (
                Intrinsics {
                    coeffs: [0.0, 0.0, 0.0, f64::NAN, 0.0],
                    ..good.clone()
                },
                |e| matches!(e, OpticsError::NonFiniteCoefficient { index: 3, .. }),
            ),
        ];
        for (k, expected) in cases {
            let err = k.validate().expect_err("bad intrinsics accepted");
            assert!(expected(&err), "unexpected error {err:?} for {k:?}");
            assert!(!err.to_string().is_empty());
        }
    }

    #[test]
    fn model_serialises_in_snake_case() {
        let json = serde_json::to_string(&DistortionModel::InverseBrownConrady).unwrap();
        assert_eq!(json, "\"inverse_brown_conrady\"");
        let k = Intrinsics::d435_848x480();
        let back: Intrinsics = serde_json::from_str(&serde_json::to_string(&k).unwrap()).unwrap();
        assert_eq!(back, k);
    }
}
