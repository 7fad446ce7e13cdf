//! Reads a recording back: checks it is a complete MCAP file (a missing footer means it was cut
//! short), decodes every message of the project's channels by its schema, and counts the
//! messages of every channel.

use crate::RecordingError;
use crate::write::METADATA_NAME;
use edgetrace_proto::v1::{CameraInfo, EdgeObservation, RgbdFrame, TraceResult};
use prost::Message;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One channel of a recording.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelSummary {
    pub topic: String,
    pub schema: String,
    pub messages: usize,
}

/// The largest chunk (uncompressed) a recording may hold: far above what the writer makes
/// (chunks close at about a megabyte, plus one frame), low enough that a damaged size field
/// cannot make the reader allocate without bound.
const MAX_CHUNK_BYTES: u64 = 256 << 20;

/// What is wrong with the data section's records.
#[derive(Debug, thiserror::Error)]
enum RecordsError {
    #[error("record at byte {at} is cut short")]
    RecordCutShort { at: usize },
    #[error("record at byte {at} (opcode {op:#04x}) claims {len} bytes, past the end of the file")]
    PastTheEnd { at: usize, op: u8, len: u64 },
    #[error("chunk at byte {at} is cut short")]
    ChunkCutShort { at: usize },
    #[error("chunk at byte {at} claims {uncompressed} bytes uncompressed: damaged")]
    ChunkTooLarge { at: usize, uncompressed: u64 },
    #[error("chunk at byte {at}: {problem}")]
    Chunk { at: usize, problem: ChunkError },
    #[error("the data section has no end record")]
    NoDataEnd,
}

/// What is wrong with one chunk's body.
#[derive(Debug, thiserror::Error)]
enum ChunkError {
    #[error("cut short")]
    CutShort,
    #[error("does not decompress: {0}")]
    Decompress(std::io::Error),
    #[error("compression {0:?} is not one edgetrace writes")]
    Compression(String),
    #[error("decompresses to {actual} bytes, not the {stated} it states")]
    WrongSize { actual: usize, stated: u64 },
    #[error("CRC mismatch: damaged")]
    Crc,
}

/// Walks the data section's records (opcode, length) and checks each lies within the file and
/// each chunk's uncompressed size is plausible, before anything is decompressed.
fn check_records(bytes: &[u8]) -> Result<(), RecordsError> {
    const CHUNK: u8 = 0x06;
    const DATA_END: u8 = 0x0F;
    let mut at = mcap::MAGIC.len();
    let end = bytes.len() - mcap::MAGIC.len();
    while at < end {
        let op = bytes[at];
        let len_bytes: [u8; 8] = bytes
            .get(at + 1..at + 9)
            .and_then(|b| b.try_into().ok())
            .ok_or(RecordsError::RecordCutShort { at })?;
        let len = u64::from_le_bytes(len_bytes);
        let body = at as u64 + 9;
        if body.checked_add(len).is_none_or(|e| e > end as u64) {
            return Err(RecordsError::PastTheEnd { at, op, len });
        }
        if op == CHUNK {
            // message_start_time, message_end_time, uncompressed_size: u64 each.
            let size_at = body as usize + 16;
            let uncompressed = bytes
                .get(size_at..size_at + 8)
                .and_then(|b| b.try_into().ok())
                .map(u64::from_le_bytes)
                .ok_or(RecordsError::ChunkCutShort { at })?;
            if uncompressed > MAX_CHUNK_BYTES {
                return Err(RecordsError::ChunkTooLarge { at, uncompressed });
            }
            check_chunk(&bytes[body as usize..(body + len) as usize], uncompressed)
                .map_err(|problem| RecordsError::Chunk { at, problem })?;
        }
        if op == DATA_END {
            return Ok(());
        }
        at = (body + len) as usize;
    }
    Err(RecordsError::NoDataEnd)
}

/// Decompresses one chunk's records into a buffer bounded by its stated size and checks its
/// CRC, so damage shows up as an error here rather than as garbage lengths further on.
fn check_chunk(body: &[u8], uncompressed: u64) -> Result<(), ChunkError> {
    let u32_at = |i: usize| -> Result<u32, ChunkError> {
        Ok(u32::from_le_bytes(
            body.get(i..i + 4)
                .ok_or(ChunkError::CutShort)?
                .try_into()
                .unwrap(),
        ))
    };
    let crc = u32_at(24)?;
    let name_len = u32_at(28)? as usize;
    let name = body.get(32..32 + name_len).ok_or(ChunkError::CutShort)?;
    let records_at = 32 + name_len + 8;
    let records = body.get(records_at..).ok_or(ChunkError::CutShort)?;
    let data = match name {
        b"" => records.to_vec(),
        b"zstd" => zstd::bulk::decompress(records, uncompressed as usize)
            .map_err(ChunkError::Decompress)?,
        other => {
            return Err(ChunkError::Compression(
                String::from_utf8_lossy(other).into_owned(),
            ));
        }
    };
    if data.len() as u64 != uncompressed {
        return Err(ChunkError::WrongSize {
            actual: data.len(),
            stated: uncompressed,
        });
    }
    if crc != 0 && crc32fast::hash(&data) != crc {
        return Err(ChunkError::Crc);
    }
    Ok(())
}

/// What a recording holds, decoded.
#[derive(Debug, Default)]
pub struct Recording {
    pub path: PathBuf,
    /// The `edgetrace` metadata record (cell, job id).
    pub about: BTreeMap<String, String>,
    pub channels: Vec<ChannelSummary>,
    pub camera_info: Vec<CameraInfo>,
    pub frames: Vec<RgbdFrame>,
    pub observations: Vec<EdgeObservation>,
    pub results: Vec<TraceResult>,
    /// Log times of the first and last message, ns.
    pub span_ns: Option<(u64, u64)>,
}

impl Recording {
    /// Reads the file at `path`.
    pub fn open(path: &Path) -> Result<Self, RecordingError> {
        let bytes = std::fs::read(path).map_err(|source| RecordingError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(path, &bytes)
    }

    /// Reads a recording held in memory; `path` names it in errors.
    pub fn parse(path: &Path, bytes: &[u8]) -> Result<Self, RecordingError> {
        let not_mcap = |reason: String| RecordingError::NotMcap {
            path: path.to_path_buf(),
            reason,
        };
        if !bytes.starts_with(mcap::MAGIC) {
            return Err(not_mcap(
                "it does not start with the MCAP magic bytes".into(),
            ));
        }
        if !bytes.ends_with(mcap::MAGIC) {
            return Err(not_mcap(
                "it does not end with the MCAP magic bytes: the file is truncated (the recording was cut short or is still being written)".into(),
            ));
        }
        let summary = mcap::Summary::read(bytes)
            .map_err(|e| not_mcap(format!("its summary section is unreadable: {e}")))?
            .ok_or_else(|| not_mcap("it has no summary section".into()))?;
        let mut recording = Recording {
            path: path.to_path_buf(),
            ..Default::default()
        };
        for index in &summary.metadata_indexes {
            if index.name == METADATA_NAME {
                let metadata = mcap::read::metadata(bytes, index)
                    .map_err(|e| not_mcap(format!("its metadata is unreadable: {e}")))?;
                recording.about = metadata.metadata;
            }
        }
        check_records(bytes).map_err(|e| not_mcap(e.to_string()))?;
        let mut counts: BTreeMap<(String, String), usize> = BTreeMap::new();
        let options = mcap::read::Options::ValidateChunkCrcs.into();
        let stream = mcap::MessageStream::new_with_options(bytes, options)
            .map_err(|e| not_mcap(format!("its records do not parse: {e}")))?;
        for (index, message) in stream.enumerate() {
            let message =
                message.map_err(|e| not_mcap(format!("record of message {index}: {e}")))?;
            let schema = message
                .channel
                .schema
                .as_ref()
                .map_or(String::new(), |s| s.name.clone());
            let topic = message.channel.topic.clone();
            let decode_error = |reason: String| RecordingError::Decode {
                path: path.to_path_buf(),
                topic: topic.clone(),
                schema: schema.clone(),
                index,
                reason,
            };
            let data: &[u8] = &message.data;
            match schema.as_str() {
                "edgetrace.v1.CameraInfo" => recording
                    .camera_info
                    .push(CameraInfo::decode(data).map_err(|e| decode_error(e.to_string()))?),
                "edgetrace.v1.RgbdFrame" => recording
                    .frames
                    .push(RgbdFrame::decode(data).map_err(|e| decode_error(e.to_string()))?),
                "edgetrace.v1.EdgeObservation" => recording
                    .observations
                    .push(EdgeObservation::decode(data).map_err(|e| decode_error(e.to_string()))?),
                "edgetrace.v1.TraceResult" => recording
                    .results
                    .push(TraceResult::decode(data).map_err(|e| decode_error(e.to_string()))?),
                _ => {}
            }
            let t = message.log_time;
            recording.span_ns = Some(match recording.span_ns {
                None => (t, t),
                Some((a, b)) => (a.min(t), b.max(t)),
            });
            *counts.entry((topic, schema)).or_insert(0) += 1;
        }
        recording.channels = counts
            .into_iter()
            .map(|((topic, schema), messages)| ChannelSummary {
                topic,
                schema,
                messages,
            })
            .collect();
        Ok(recording)
    }

    /// The messages on channels with this schema.
    pub fn count(&self, schema: &str) -> usize {
        self.channels
            .iter()
            .filter(|c| c.schema == schema)
            .map(|c| c.messages)
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::RecordingWriter;
    use edgetrace_proto::v1::{Header, Pixel, Pose, Vec3};

    fn write_sample(path: &Path) -> u64 {
        let mut about = BTreeMap::new();
        about.insert("job_id".to_string(), "j-1".to_string());
        let mut w = RecordingWriter::create(path, &about).unwrap();
        let header = Header {
            cell_id: "cell-1".into(),
            sequence: 7,
            stamp_ns: 1_000,
        };
        w.camera_info(
            "edgetrace/cell/cell-1/camera/info",
            &CameraInfo {
                header: Some(header.clone()),
                width: 2,
                height: 1,
                fx: 1.0,
                fy: 1.0,
                coeffs: vec![0.0; 5],
                ..Default::default()
            },
            1_000,
        )
        .unwrap();
        let frame = RgbdFrame {
            header: Some(header.clone()),
            width: 2,
            height: 1,
            color_rgb8: vec![9; 6].into(),
            depth_u16le: vec![1, 2, 3, 4].into(),
            depth_scale_m: 0.001,
            t_base_camera: Some(Pose {
                qw: 1.0,
                ..Default::default()
            }),
        };
        w.frame("edgetrace/cell/cell-1/camera/frame", &frame, 1_100)
            .unwrap();
        w.edge(
            "edgetrace/cell/cell-1/detector/edge",
            &EdgeObservation {
                header: Some(header),
                method: edgetrace_proto::v1::TraceMode::Acute as i32,
                pixels: vec![Pixel { u: 1, v: 0 }],
                points_camera: vec![Vec3 {
                    x: 0.0,
                    y: 0.0,
                    z: 0.5,
                }],
                ..Default::default()
            },
            1_200,
        )
        .unwrap();
        w.finish().unwrap()
    }

    #[test]
    fn a_recording_reads_back_with_every_channel() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.mcap");
        let size = write_sample(&path);
        assert!(size > 0);
        let r = Recording::open(&path).unwrap();
        assert_eq!(r.about["job_id"], "j-1");
        assert_eq!(r.frames.len(), 1);
        assert_eq!(r.frames[0].depth_u16le, [1u8, 2, 3, 4][..]);
        assert_eq!(r.observations[0].pixels[0].u, 1);
        assert_eq!(r.count("foxglove.CompressedImage"), 1);
        assert_eq!(r.count("foxglove.RawImage"), 1);
        assert_eq!(r.count("foxglove.CameraCalibration"), 1);
        assert_eq!(r.count("foxglove.SceneUpdate"), 1);
        assert_eq!(r.span_ns, Some((1_000, 1_200)));
    }

    #[test]
    fn a_truncated_or_foreign_file_is_a_clear_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.mcap");
        write_sample(&path);
        let bytes = std::fs::read(&path).unwrap();
        let cut = Recording::parse(&path, &bytes[..bytes.len() / 2]).unwrap_err();
        assert!(cut.to_string().contains("truncated"), "{cut}");
        let foreign = Recording::parse(&path, b"PK\x03\x04 not a recording").unwrap_err();
        assert!(foreign.to_string().contains("magic"), "{foreign}");
        let missing = Recording::open(&dir.path().join("nope.mcap")).unwrap_err();
        assert!(missing.to_string().contains("nope.mcap"), "{missing}");
        // Damage in the middle of the data section (before the summary): flip 64 bytes.
        let mut damaged = bytes.clone();
        let summary_start = mcap::read::footer(&bytes).unwrap().summary_start as usize;
        let middle = summary_start / 2;
        for b in &mut damaged[middle..middle + 64] {
            *b = !*b;
        }
        assert!(Recording::parse(&path, &damaged).is_err());
    }
}
