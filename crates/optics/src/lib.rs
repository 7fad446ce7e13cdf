//! Camera optics for edgetrace: pinhole intrinsics with the distortion models and the
//! projection/deprojection conventions of librealsense (`rs2_project_point_to_pixel`,
//! `rs2_deproject_pixel_to_point`), so simulated and real RealSense frames map pixels to
//! points the same way.

mod distortion;
mod error;
mod intrinsics;
mod projection;

pub use error::OpticsError;
pub use intrinsics::{DistortionModel, Intrinsics};
