//! The camera service: publishes CameraInfo and RGB-D frames, each stamped with the camera's
//! pose at capture, at a configured rate. [`source`] holds the frame source trait and the
//! simulator, [`replay`] plays a recorded RealSense folder (aligning its depth to colour with
//! [`align`]), `realsense` (cargo feature `realsense`) streams a live D435; [`service`] is the
//! bus loop.

pub mod align;
#[cfg(feature = "realsense")]
pub mod realsense;
pub mod replay;
pub mod service;
pub mod source;
