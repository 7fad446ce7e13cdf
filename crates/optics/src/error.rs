//! Errors reported when camera intrinsics are not usable.

/// Why a set of intrinsics was rejected by [`crate::Intrinsics::validate`].
#[derive(Debug, thiserror::Error)]
pub enum OpticsError {
    /// The image has no pixels.
    #[error("image size must be non-zero, got {width}x{height}")]
    EmptyImage { width: u32, height: u32 },
    /// A focal length is zero, negative or not finite.
    #[error("focal lengths must be finite and positive, got fx = {fx}, fy = {fy}")]
    InvalidFocalLength { fx: f64, fy: f64 },
    /// The principal point is not finite or lies outside the image.
    #[error("principal point ({ppx}, {ppy}) lies outside the {width}x{height} image")]
    PrincipalPointOutsideImage {
        ppx: f64,
        ppy: f64,
        width: u32,
        height: u32,
    },
    /// A distortion coefficient is NaN or infinite.
    #[error("distortion coefficient {index} is not finite: {value}")]
    NonFiniteCoefficient { index: usize, value: f64 },
}
