//! Errors of the simulator's public functions.

/// What went wrong in a simulator call.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// No scene has this name.
    #[error("unknown scene {name:?}; valid scenes: {valid}")]
    UnknownScene { name: String, valid: String },
    /// A calibration target that cannot be built.
    #[error("checkerboard: {0}")]
    BadTarget(String),
}
