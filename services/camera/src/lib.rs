//! The camera service: publishes CameraInfo and RGB-D frames, each stamped with the camera's
//! pose at capture, at a configured rate. [`source`] holds the frame sources (the simulator
//! today); [`service`] is the bus loop.

pub mod service;
pub mod source;
