//! Writes a recording: channels are made on first use (topic + schema), every message is
//! protobuf, chunks are zstd-compressed. [`RecordingWriter::finish`] writes the summary; a file
//! whose writer was not finished has no footer and reads back as truncated.

use crate::schemas::{CameraCalibration, CompressedImage, FrameTransform, RawImage, SceneUpdate};
use crate::{FOXGLOVE_DESCRIPTOR_SET, RecordingError, foxglove, frames, topics};
use edgetrace_proto::v1::{CameraInfo, EdgeObservation, Pose, RgbdFrame, TraceResult};
use mcap::records::{MessageHeader, Metadata};
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// The name of the metadata record that says what the recording is of.
pub const METADATA_NAME: &str = "edgetrace";

/// An open recording.
pub struct RecordingWriter {
    path: PathBuf,
    mcap: mcap::Writer<BufWriter<File>>,
    channels: HashMap<String, u16>,
    sequences: HashMap<u16, u32>,
}

impl RecordingWriter {
    /// Creates (or replaces) the file at `path`, with `about` (e.g. cell and job id) as its
    /// `edgetrace` metadata record.
    pub fn create(path: &Path, about: &BTreeMap<String, String>) -> Result<Self, RecordingError> {
        let file = File::create(path).map_err(|source| RecordingError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mcap = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .profile("")
            .library(concat!("edgetrace-recording ", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(file))
            .map_err(|e| RecordingError::Write {
                path: path.to_path_buf(),
                reason: e.to_string(),
            })?;
        let mut writer = Self {
            path: path.to_path_buf(),
            mcap,
            channels: HashMap::new(),
            sequences: HashMap::new(),
        };
        let metadata = Metadata {
            name: METADATA_NAME.into(),
            metadata: about.clone(),
        };
        writer
            .mcap
            .write_metadata(&metadata)
            .map_err(|e| writer.error(e))?;
        Ok(writer)
    }

    fn error(&self, e: impl std::fmt::Display) -> RecordingError {
        RecordingError::Write {
            path: self.path.clone(),
            reason: e.to_string(),
        }
    }

    fn channel(
        &mut self,
        topic: &str,
        schema: &str,
        descriptor_set: &[u8],
    ) -> Result<u16, RecordingError> {
        if let Some(&id) = self.channels.get(topic) {
            return Ok(id);
        }
        let schema_id = self
            .mcap
            .add_schema(schema, "protobuf", descriptor_set)
            .map_err(|e| self.error(e))?;
        let id = self
            .mcap
            .add_channel(schema_id, topic, "protobuf", &BTreeMap::new())
            .map_err(|e| self.error(e))?;
        self.channels.insert(topic.to_string(), id);
        Ok(id)
    }

    fn put(
        &mut self,
        topic: &str,
        schema: &str,
        descriptor_set: &[u8],
        message: &impl prost::Message,
        log_ns: u64,
        publish_ns: u64,
    ) -> Result<(), RecordingError> {
        let channel_id = self.channel(topic, schema, descriptor_set)?;
        let sequence = self.sequences.entry(channel_id).or_insert(0);
        *sequence += 1;
        let header = MessageHeader {
            channel_id,
            sequence: *sequence,
            log_time: log_ns,
            publish_time: publish_ns,
        };
        self.mcap
            .write_to_known_channel(&header, &message.encode_to_vec())
            .map_err(|e| self.error(e))
    }

    /// One of the project's messages on its bus key; `schema` is its full name, e.g.
    /// `edgetrace.v1.ArmState`. `log_ns` is when it was received, `stamp_ns` its capture stamp.
    pub fn project(
        &mut self,
        key: &str,
        schema: &str,
        message: &impl prost::Message,
        log_ns: u64,
        stamp_ns: u64,
    ) -> Result<(), RecordingError> {
        self.put(
            key,
            schema,
            edgetrace_proto::FILE_DESCRIPTOR_SET,
            message,
            log_ns,
            stamp_ns,
        )
    }

    fn foxglove(
        &mut self,
        topic: &str,
        schema: &str,
        message: &impl prost::Message,
        log_ns: u64,
        stamp_ns: u64,
    ) -> Result<(), RecordingError> {
        self.put(
            topic,
            schema,
            FOXGLOVE_DESCRIPTOR_SET,
            message,
            log_ns,
            stamp_ns,
        )
    }

    /// The colour stream's intrinsics, on `key` and as a `CameraCalibration`.
    pub fn camera_info(
        &mut self,
        key: &str,
        info: &CameraInfo,
        log_ns: u64,
    ) -> Result<(), RecordingError> {
        let stamp = info.header.as_ref().map_or(log_ns, |h| h.stamp_ns);
        self.project(key, "edgetrace.v1.CameraInfo", info, log_ns, stamp)?;
        let calibration: CameraCalibration = foxglove::calibration(info);
        self.foxglove(
            topics::CALIBRATION,
            "foxglove.CameraCalibration",
            &calibration,
            log_ns,
            stamp,
        )
    }

    /// A frame, on `key` as it came (what replay runs the detector on), and as a PNG colour
    /// image and a 16UC1 depth image.
    pub fn frame(
        &mut self,
        key: &str,
        frame: &RgbdFrame,
        log_ns: u64,
    ) -> Result<(), RecordingError> {
        let stamp = frame.header.as_ref().map_or(log_ns, |h| h.stamp_ns);
        self.project(key, "edgetrace.v1.RgbdFrame", frame, log_ns, stamp)?;
        let color: CompressedImage = foxglove::color_image(frame).map_err(|e| self.error(e))?;
        self.foxglove(
            topics::COLOR,
            "foxglove.CompressedImage",
            &color,
            log_ns,
            stamp,
        )?;
        let depth: RawImage = foxglove::depth_image(frame);
        self.foxglove(topics::DEPTH, "foxglove.RawImage", &depth, log_ns, stamp)
    }

    /// An edge observation, on `key` and as the edge line in the scene.
    pub fn edge(
        &mut self,
        key: &str,
        observation: &EdgeObservation,
        log_ns: u64,
    ) -> Result<(), RecordingError> {
        let stamp = observation.header.as_ref().map_or(log_ns, |h| h.stamp_ns);
        self.project(
            key,
            "edgetrace.v1.EdgeObservation",
            observation,
            log_ns,
            stamp,
        )?;
        let scene: SceneUpdate = foxglove::edge_scene(observation);
        self.foxglove(topics::EDGE, "foxglove.SceneUpdate", &scene, log_ns, stamp)
    }

    /// `T_parent_child` at `stamp_ns` on the transform topic.
    pub fn transform(
        &mut self,
        parent: &str,
        child: &str,
        pose: &Pose,
        log_ns: u64,
        stamp_ns: u64,
    ) -> Result<(), RecordingError> {
        let t: FrameTransform = foxglove::transform(parent, child, pose, stamp_ns);
        self.foxglove(topics::TF, "foxglove.FrameTransform", &t, log_ns, stamp_ns)
    }

    /// The trace's result, on `key`, as the traced path in the scene and (when it has it) the
    /// world → base transform.
    pub fn result(
        &mut self,
        key: &str,
        result: &TraceResult,
        log_ns: u64,
    ) -> Result<(), RecordingError> {
        let stamp = result.header.as_ref().map_or(log_ns, |h| h.stamp_ns);
        self.project(key, "edgetrace.v1.TraceResult", result, log_ns, stamp)?;
        if let Some(pose) = &result.t_world_base {
            self.transform(frames::WORLD, frames::BASE, pose, log_ns, stamp)?;
        }
        let scene = foxglove::path_scene(result);
        self.foxglove(topics::PATH, "foxglove.SceneUpdate", &scene, log_ns, stamp)
    }

    /// Writes the summary and footer, flushes the file and returns its size in bytes.
    pub fn finish(self) -> Result<u64, RecordingError> {
        let Self { path, mut mcap, .. } = self;
        let finished = mcap.finish();
        // Dropping the writer flushes the buffered file.
        drop(mcap);
        finished.map_err(|e| RecordingError::Write {
            path: path.clone(),
            reason: e.to_string(),
        })?;
        std::fs::metadata(&path)
            .map(|m| m.len())
            .map_err(|source| RecordingError::Io { path, source })
    }

    /// Where the file is.
    pub fn path(&self) -> &Path {
        &self.path
    }
}
