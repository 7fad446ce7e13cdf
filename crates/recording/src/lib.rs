//! A job's recording: one MCAP file (zstd-compressed chunks) holding the cell's traffic during a
//! trace. The project's own messages are kept on their bus keys as topics, each channel's schema
//! the protobuf `FileDescriptorSet` of `proto/edgetrace/v1`; beside them the same moments in
//! Foxglove's well-known schemas (`foxglove.CompressedImage` colour, `foxglove.RawImage` 16UC1
//! depth, `foxglove.CameraCalibration`, `foxglove.FrameTransform` for world → base → flange →
//! camera, `foxglove.SceneUpdate` for the detected edge and the traced path), so Foxglove shows a
//! recording with no set-up.
//!
//! [`write`] builds a file, [`read`] reads one back (a bad or truncated file is a
//! [`RecordingError`] naming the file and what is wrong), [`foxglove`] converts the project's
//! messages to Foxglove's, and [`decimate`] picks which frames and states are kept. No I/O beyond
//! the recording file itself.

pub mod decimate;
pub mod foxglove;
pub mod read;
pub mod write;

pub use decimate::{FrameMatcher, RateLimit};
pub use read::{ChannelSummary, Recording};
pub use write::RecordingWriter;

use std::path::PathBuf;

/// The Foxglove schema types generated from `proto/foxglove/foxglove.proto`.
pub mod schemas {
    include!(concat!(env!("OUT_DIR"), "/foxglove.rs"));
}

/// The `FileDescriptorSet` of `proto/foxglove` (with `google/protobuf` imports): the schema of
/// every Foxglove channel.
pub const FOXGLOVE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/foxglove.bin"));

/// The topics of the Foxglove channels (the project's channels are on their bus keys).
pub mod topics {
    /// Colour images, `foxglove.CompressedImage` (PNG).
    pub const COLOR: &str = "/camera/color";
    /// Depth aligned to colour, `foxglove.RawImage` 16UC1.
    pub const DEPTH: &str = "/camera/depth";
    /// `foxglove.CameraCalibration` of the colour stream.
    pub const CALIBRATION: &str = "/camera/calibration";
    /// `foxglove.FrameTransform`: world → base → flange → camera.
    pub const TF: &str = "/tf";
    /// `foxglove.SceneUpdate`: the edge each recorded observation found (base frame).
    pub const EDGE: &str = "/scene/edge";
    /// `foxglove.SceneUpdate`: the traced path (world frame).
    pub const PATH: &str = "/scene/path";
}

/// The names of the reference frames in the recording.
pub mod frames {
    pub const WORLD: &str = "world";
    pub const BASE: &str = "base";
    pub const FLANGE: &str = "flange";
    pub const CAMERA: &str = "camera";
}

/// What can go wrong writing or reading a recording.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not a readable MCAP recording ({reason})")]
    NotMcap { path: PathBuf, reason: String },
    #[error("{path}: message {index} on {topic} does not decode as {schema}: {reason}")]
    Decode {
        path: PathBuf,
        topic: String,
        schema: String,
        index: usize,
        reason: String,
    },
    #[error("writing {path}: {reason}")]
    Write { path: PathBuf, reason: String },
}
