//! Errors of the simulator's public functions.

/// What went wrong in a simulator call.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// No scene has this name.
    #[error("unknown scene {name:?}; valid scenes: {valid}")]
    UnknownScene { name: String, valid: String },
    /// Accuracy needs at least one traced point.
    #[error("the traced path has no points")]
    EmptyTrace,
    /// Accuracy needs a ground truth with at least one point.
    #[error("the ground truth has no points")]
    EmptyTruth,
    /// The coverage tolerance must be finite and non-negative.
    #[error("coverage tolerance must be finite and >= 0 m, got {0}")]
    InvalidTolerance(f64),
    /// A traced or true point has a NaN or infinite coordinate.
    #[error("{which} point {index} is not finite")]
    NonFinitePoint { which: &'static str, index: usize },
    /// A calibration target that cannot be built.
    #[error("checkerboard: {0}")]
    BadTarget(String),
}
