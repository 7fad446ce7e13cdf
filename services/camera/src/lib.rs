//! The camera service: publishes CameraInfo and RGB-D frames, each stamped with the camera's
//! pose at capture, at a configured rate. [`source`] holds the frame source trait and the
//! simulator, [`replay`] plays a recorded RealSense folder (aligning its depth to colour with
//! [`align`]), `realsense` (cargo feature `realsense`, on by default) streams a live D435 or
//! plays a recorded `.bag` through librealsense2 (with `rs2`, the few librealsense objects
//! realsense-rust does not expose); [`service`] is the bus loop.

pub mod align;
#[cfg(feature = "realsense")]
pub mod realsense;
pub mod replay;
#[cfg(feature = "realsense")]
mod rs2;
pub mod service;
pub mod source;
