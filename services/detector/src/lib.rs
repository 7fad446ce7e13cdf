//! Acute-edge detection for edgetrace (Clift et al. 2022, section 2.3.1).
//!
//! A colour + depth frame goes through auto-thresholded Canny, the edge is followed from the
//! left-most edge pixel into an ordered polyline (skipping a workpiece's vertical side, stopping
//! at a sharp corner), and every polyline pixel is deprojected with the nearest-to-camera valid
//! depth around it into a 3D point in the camera optical frame.
//!
//! Everything but [`service`] (the bus loop) is a pure function on image buffers.

pub mod acute;
pub mod canny;
pub mod config;
mod depth;
pub mod error;
pub mod frame;
pub mod service;
mod trace;

pub use acute::{AcuteEdge, detect_acute};
pub use canny::auto_canny_thresholds;
pub use config::DetectorConfig;
pub use error::DetectError;
pub use frame::ImageView;
