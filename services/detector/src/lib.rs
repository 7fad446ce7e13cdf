//! The detector service of edgetrace: the wiring of [`edgetrace_detect`] to the bus. Its one
//! module, [`service`], reads the cell file's `[detector]` section, takes the camera's frames
//! and intrinsics, answers `detector/method`, and publishes each frame's `EdgeObservation`.

pub mod service;
