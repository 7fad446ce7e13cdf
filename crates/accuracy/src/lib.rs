//! How every trace is judged: the distance of the traced points to the true edge (RMS and max)
//! and coverage, the fraction of the true edge's length the trace follows. Pure geometry, so the
//! gateway scores jobs without linking the simulator.

mod error;
mod polyline;
mod score;

pub use error::AccuracyError;
pub use polyline::distance_to_polyline;
pub use score::{Accuracy, accuracy};
