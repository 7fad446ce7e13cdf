//! What makes a trace impossible to score.

/// Why [`crate::accuracy`] cannot score a trace.
#[derive(Debug, thiserror::Error)]
pub enum AccuracyError {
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
}
