//! The detector's error type.

/// Why [`crate::detect_acute`] returned no edge.
#[derive(Debug, thiserror::Error)]
pub enum DetectError {
    /// The frame (or the intrinsics given with it) is unusable; the message names the problem.
    #[error("bad frame: {0}")]
    BadFrame(String),
    /// A [`crate::DetectorConfig`] value is out of range; the message names the field.
    #[error("bad detector config: {0}")]
    BadConfig(String),
    /// No traced edge reached `min_edge_pixels` pixels with depth.
    #[error("no acute edge found (no traced edge reached the minimum length with valid depth)")]
    NoEdge,
    /// OpenCV failed.
    #[error("OpenCV error: {0}")]
    Opencv(#[from] opencv::Error),
}
