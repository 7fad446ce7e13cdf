//! A job's recording end to end: `edgetrace demo --json` (gateway and a simulated cell as
//! separate processes over Zenoh, the job over HTTP) downloads the job's recording from
//! `GET /v1/jobs/{id}/recording.mcap` and names it in `recording`; `edgetrace replay` runs the
//! detector on the recorded frames and reproduces the recorded observations; the Python MCAP
//! reader (mcap + mcap-protobuf-support, from the venv scripts/install-python-tools.sh makes)
//! decodes every message of every channel; and a cut or foreign file is a clear error.

mod common;

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

/// One demo run shared by the tests of this binary: its folder and its JSON.
fn demo() -> &'static (tempfile::TempDir, Value) {
    static DEMO: OnceLock<(tempfile::TempDir, Value)> = OnceLock::new();
    DEMO.get_or_init(|| {
        let out = tempfile::tempdir().unwrap();
        let run = Command::new(common::BIN)
            .args(["demo", "--json", "--out"])
            .arg(out.path())
            .output()
            .expect("running edgetrace demo");
        let stderr = String::from_utf8_lossy(&run.stderr);
        assert!(run.status.success(), "demo failed: {stderr}");
        let stdout = String::from_utf8(run.stdout).unwrap();
        let result: Value = serde_json::from_str(stdout.trim()).unwrap();
        (out, result)
    })
}

fn recording() -> PathBuf {
    let (out, result) = demo();
    let path = PathBuf::from(
        result["recording"]
            .as_str()
            .unwrap_or_else(|| panic!("demo --json names no recording: {result}")),
    );
    assert!(path.starts_with(out.path()), "{}", path.display());
    path
}

fn replay(file: &Path) -> (Option<i32>, String, String) {
    let run = Command::new(common::BIN)
        .args(["replay", "--json"])
        .arg(file)
        .output()
        .expect("running edgetrace replay");
    (
        run.status.code(),
        String::from_utf8(run.stdout).unwrap(),
        String::from_utf8(run.stderr).unwrap(),
    )
}

#[test]
fn a_demo_jobs_recording_replays_and_reproduces() {
    let path = recording();
    let (code, stdout, stderr) = replay(&path);
    assert_eq!(code, Some(0), "replay failed: {stdout} {stderr}");
    let report: Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(report["reproduced"], true, "{report}");
    assert!(report["compared"].as_u64().unwrap() >= 3, "{report}");
    assert!(report["max_pixel_offset_px"].as_f64().unwrap() <= 0.5);
    assert!(report["max_point_offset_mm"].as_f64().unwrap() <= 1.0);
    assert_eq!(report["job_id"], demo().1["job_id"], "{report}");
}

/// Reads the file with the Python MCAP reader, decoding every message with
/// mcap-protobuf-support; prints per topic the schema, the count, and a field or two.
const READ_WITH_PYTHON: &str = r#"
import collections, json, sys
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

counts = collections.Counter()
schemas, samples = {}, {}
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f, decoder_factories=[DecoderFactory()])
    summary = reader.get_summary()
    channels = sorted(c.topic for c in summary.channels.values())
    for schema, channel, message, decoded in reader.iter_decoded_messages():
        counts[channel.topic] += 1
        schemas[channel.topic] = schema.name
        if schema.name == "foxglove.RawImage":
            samples[channel.topic] = [decoded.encoding, decoded.width, decoded.height, len(decoded.data)]
        elif schema.name == "foxglove.CompressedImage":
            samples[channel.topic] = [decoded.format, decoded.data[:4].hex()]
        elif schema.name == "foxglove.FrameTransform":
            samples.setdefault(channel.topic, set()).add(decoded.parent_frame_id + ">" + decoded.child_frame_id)
        elif schema.name == "edgetrace.v1.EdgeObservation":
            samples[channel.topic] = max(samples.get(channel.topic, 0), len(decoded.points_camera))
for k, v in samples.items():
    if isinstance(v, set):
        samples[k] = sorted(v)
print(json.dumps({"channels": channels, "counts": counts, "schemas": schemas, "samples": samples}))
"#;

fn venv_python() -> PathBuf {
    let venv = std::env::var_os("EDGETRACE_VENV")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(std::env::var("HOME").unwrap()).join(".cache/edgetrace/venv")
        });
    let python = venv.join("bin/python3");
    assert!(
        python.exists(),
        "no venv at {}: run scripts/install-python-tools.sh",
        venv.display()
    );
    python
}

#[test]
fn the_recording_opens_with_the_python_mcap_reader_every_channel_decoding() {
    let path = recording();
    let run = Command::new(venv_python())
        .args(["-c", READ_WITH_PYTHON])
        .arg(&path)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "the Python reader failed: {stderr}");
    let read: Value = serde_json::from_slice(&run.stdout).unwrap();
    let channels = read["channels"].as_array().unwrap();
    for channel in channels {
        let topic = channel.as_str().unwrap();
        assert!(
            read["counts"][topic].as_u64().unwrap_or(0) > 0,
            "channel {topic} decoded no message: {read}"
        );
    }
    let cell = demo().1["cells"][0]["cell"]
        .as_str()
        .unwrap_or("cell-1")
        .to_string();
    let key = |k: &str| format!("edgetrace/cell/{cell}/{k}");
    let schemas = &read["schemas"];
    for (topic, schema) in [
        (key("camera/frame"), "edgetrace.v1.RgbdFrame"),
        (key("camera/info"), "edgetrace.v1.CameraInfo"),
        (key("detector/edge"), "edgetrace.v1.EdgeObservation"),
        (key("arm/state"), "edgetrace.v1.ArmState"),
        (key("trace/progress"), "edgetrace.v1.TraceProgress"),
        (key("trace/result"), "edgetrace.v1.TraceResult"),
        ("/camera/color".into(), "foxglove.CompressedImage"),
        ("/camera/depth".into(), "foxglove.RawImage"),
        ("/camera/calibration".into(), "foxglove.CameraCalibration"),
        ("/tf".into(), "foxglove.FrameTransform"),
        ("/scene/edge".into(), "foxglove.SceneUpdate"),
        ("/scene/path".into(), "foxglove.SceneUpdate"),
    ] {
        assert_eq!(schemas[&topic], schema, "{topic}: {read}");
    }
    let samples = &read["samples"];
    assert_eq!(samples["/camera/depth"][0], "16UC1", "{samples}");
    assert_eq!(samples["/camera/color"][0], "png", "{samples}");
    assert_eq!(
        samples["/camera/color"][1], "89504e47",
        "PNG signature: {samples}"
    );
    let tf: Vec<&str> = samples["/tf"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    for link in ["world>base", "base>flange", "flange>camera"] {
        assert!(tf.contains(&link), "{link} missing from {tf:?}");
    }
    assert!(
        samples[key("detector/edge")].as_u64().unwrap() > 10,
        "{samples}"
    );
}

#[test]
fn a_cut_or_foreign_recording_is_a_clear_error() {
    let path = recording();
    let bytes = std::fs::read(&path).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let (code, _, stderr) = replay(&cut);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(
        stderr.contains("cut.mcap") && stderr.contains("truncated"),
        "{stderr}"
    );
    let foreign = dir.path().join("notes.mcap");
    std::fs::write(&foreign, b"these are not the frames you are looking for").unwrap();
    let (code, _, stderr) = replay(&foreign);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(stderr.contains("not a readable MCAP recording"), "{stderr}");
    let missing = dir.path().join("missing.mcap");
    let (code, _, stderr) = replay(&missing);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(stderr.contains("missing.mcap"), "{stderr}");
}
