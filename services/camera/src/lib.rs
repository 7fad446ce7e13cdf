//! The camera service: publishes CameraInfo and RGB-D frames, each stamped with the camera's
//! pose at capture, at a configured rate. [`source`] holds the frame source trait and the
//! simulator, [`replay`] plays a recorded RealSense folder (aligning its depth to colour with
//! [`align`]), `realsense` (cargo feature `realsense`, on by default) streams a live D435 or
//! plays a recorded `.bag` through librealsense2 (with `rs2`, the few librealsense objects
//! realsense-rust does not expose); [`service`] is the bus loop, stamping each frame with the
//! arm's pose at its exposure from [`pose_history`]; [`sim_truth`] is where a simulated camera
//! in a cell with `[sim.errors]` truly is at each exposure; [`ros2_view`] shows the camera's part
//! of the cell on a ROS 2 graph (`[ros2] publish`).

pub mod align;
pub mod pose_history;
#[cfg(feature = "realsense")]
pub mod realsense;
pub mod replay;
pub mod ros2_view;
#[cfg(feature = "realsense")]
mod rs2;
pub mod service;
pub mod sim_truth;
pub mod source;
