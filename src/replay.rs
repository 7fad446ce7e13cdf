//! `edgetrace replay FILE.mcap`: runs the detector again on the frames a job's recording kept
//! and compares each result with the observation recorded with that frame (the same edge:
//! pixels within 0.5 px, camera-frame points within 1 mm, the same outcome), printing where they
//! differ. A field recording so becomes a regression test of the detector.

use anyhow::{Context, bail};
use edgetrace_detect::{DetectorSection, Method, NormalCache, intrinsics_from_info, observe};
use edgetrace_proto::v1::EdgeObservation;
use edgetrace_recording::Recording;
use serde_json::{Value, json};
use std::path::PathBuf;

/// Largest pixel offset still the same edge.
pub const PIXEL_TOLERANCE_PX: f64 = 0.5;
/// Largest point offset still the same edge, metres.
pub const POINT_TOLERANCE_M: f64 = 0.001;

#[derive(clap::Args)]
pub struct ReplayArgs {
    /// A job's recording (GET /v1/jobs/{id}/recording.mcap, or the gateway's recordings folder).
    file: PathBuf,
    /// The cell file whose `[detector]` section the recorded cell ran with (default: the
    /// detector's defaults, as a cell file without that section).
    #[arg(long)]
    cell: Option<PathBuf>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

/// How one replayed observation compares with the recorded one.
#[derive(Debug, Default, PartialEq)]
pub struct Comparison {
    /// Largest offset between corresponding pixels, px (0 when either has none).
    pub max_pixel_px: f64,
    /// Largest distance between corresponding camera-frame points, metres.
    pub max_point_m: f64,
    /// What differs beyond the tolerances; empty when reproduced.
    pub differences: Vec<String>,
}

/// Compares a replayed observation with the recorded one (pure).
pub fn compare(recorded: &EdgeObservation, replayed: &EdgeObservation) -> Comparison {
    let mut c = Comparison::default();
    if recorded.method != replayed.method {
        c.differences.push(format!(
            "method: recorded {}, replayed {}",
            recorded.method().name(),
            replayed.method().name()
        ));
    }
    if recorded.error != replayed.error {
        c.differences.push(format!(
            "outcome: recorded {:?}, replayed {:?}",
            if recorded.error.is_empty() {
                "edge found"
            } else {
                &recorded.error
            },
            if replayed.error.is_empty() {
                "edge found"
            } else {
                &replayed.error
            },
        ));
    }
    if recorded.pixels.len() != replayed.pixels.len() {
        c.differences.push(format!(
            "edge length: recorded {} pixels, replayed {}",
            recorded.pixels.len(),
            replayed.pixels.len()
        ));
    }
    let mut worst_pixel = None;
    for (i, (a, b)) in recorded.pixels.iter().zip(&replayed.pixels).enumerate() {
        let d = (f64::from(a.u) - f64::from(b.u)).hypot(f64::from(a.v) - f64::from(b.v));
        if d > c.max_pixel_px {
            c.max_pixel_px = d;
            worst_pixel = Some((i, a, b));
        }
    }
    if let Some((i, a, b)) = worst_pixel.filter(|_| c.max_pixel_px > PIXEL_TOLERANCE_PX) {
        c.differences.push(format!(
            "pixel {i}: recorded ({}, {}), replayed ({}, {}): {:.2} px apart",
            a.u, a.v, b.u, b.v, c.max_pixel_px
        ));
    }
    let mut worst_point = None;
    for (i, (a, b)) in recorded
        .points_camera
        .iter()
        .zip(&replayed.points_camera)
        .enumerate()
    {
        let d = ((a.x - b.x).powi(2) + (a.y - b.y).powi(2) + (a.z - b.z).powi(2)).sqrt();
        if d > c.max_point_m {
            c.max_point_m = d;
            worst_point = Some(i);
        }
    }
    if let Some(i) = worst_point.filter(|_| c.max_point_m > POINT_TOLERANCE_M) {
        c.differences.push(format!(
            "point {i}: {:.2} mm apart (camera frame)",
            c.max_point_m * 1e3
        ));
    }
    c
}

pub fn run(args: ReplayArgs) -> anyhow::Result<bool> {
    let recording = Recording::open(&args.file)?;
    let config: DetectorSection = match &args.cell {
        Some(cell) => edgetrace_cell::section(cell, "detector")?,
        None => DetectorSection::default(),
    };
    config.acute.validate()?;
    config.obtuse.validate()?;
    let info = recording.camera_info.last().with_context(|| {
        format!(
            "{}: the recording holds no camera info (edgetrace.v1.CameraInfo): nothing to detect with",
            args.file.display()
        )
    })?;
    let intrinsics =
        intrinsics_from_info(info).map_err(|e| anyhow::anyhow!("{}: {e}", args.file.display()))?;
    if recording.frames.is_empty() {
        bail!(
            "{}: the recording holds no frames (edgetrace.v1.RgbdFrame) to replay",
            args.file.display()
        );
    }
    let mut rows = Vec::new();
    let mut all_reproduced = true;
    let (mut worst_px, mut worst_m) = (0.0f64, 0.0f64);
    // The frames in order through one cache, as the detector took them (the normals are not
    // compared: the recording holds only some of the frames the detector's cache saw).
    let mut normals = NormalCache::default();
    for frame in &recording.frames {
        let sequence = frame.header.as_ref().map_or(0, |h| h.sequence);
        let Some(recorded) = recording
            .observations
            .iter()
            .find(|o| o.header.as_ref().is_some_and(|h| h.sequence == sequence))
        else {
            continue;
        };
        let method = Method::of_wire(recorded.method)
            .map_err(|e| anyhow::anyhow!("{}: frame {sequence}: {e}", args.file.display()))?;
        let replayed = observe(frame, &intrinsics, &config, method, &mut normals);
        let c = compare(recorded, &replayed);
        worst_px = worst_px.max(c.max_pixel_px);
        worst_m = worst_m.max(c.max_point_m);
        all_reproduced &= c.differences.is_empty();
        rows.push(json!({
            "frame_sequence": sequence,
            "method": recorded.method().name(),
            "recorded_points": recorded.points_camera.len(),
            "replayed_points": replayed.points_camera.len(),
            "max_pixel_offset_px": c.max_pixel_px,
            "max_point_offset_mm": c.max_point_m * 1e3,
            "differences": c.differences,
        }));
    }
    if rows.is_empty() {
        bail!(
            "{}: none of its {} frames has its observation recorded: nothing to compare",
            args.file.display(),
            recording.frames.len()
        );
    }
    let reproduced = all_reproduced;
    let differing: Vec<&Value> = rows
        .iter()
        .filter(|r| r["differences"].as_array().is_some_and(|d| !d.is_empty()))
        .collect();
    if args.json {
        let out = json!({
            "file": args.file.display().to_string(),
            "job_id": recording.about.get("job_id"),
            "cell": recording.about.get("cell"),
            "frames_recorded": recording.frames.len(),
            "observations_recorded": recording.observations.len(),
            "compared": rows.len(),
            "reproduced": reproduced,
            "max_pixel_offset_px": worst_px,
            "max_point_offset_mm": worst_m * 1e3,
            "tolerance": {"pixel_px": PIXEL_TOLERANCE_PX, "point_mm": POINT_TOLERANCE_M * 1e3},
            "differing": differing,
        });
        println!("{out}");
    } else {
        println!(
            "{}: {} frames replayed against their recorded observations; largest offsets {:.3} px, {:.3} mm",
            args.file.display(),
            rows.len(),
            worst_px,
            worst_m * 1e3
        );
        for row in &differing {
            for d in row["differences"].as_array().into_iter().flatten() {
                println!(
                    "  frame {}: {}",
                    row["frame_sequence"],
                    d.as_str().unwrap_or_default()
                );
            }
        }
        println!(
            "{}",
            if reproduced {
                "reproduced: every frame's edge is the recorded one"
            } else {
                "NOT reproduced"
            }
        );
    }
    Ok(reproduced)
}

#[cfg(test)]
mod tests {
    use super::*;
    use edgetrace_proto::v1::{Pixel, Vec3};

    fn observation(pixels: &[(u32, u32)], z: f64) -> EdgeObservation {
        EdgeObservation {
            method: edgetrace_proto::v1::TraceMode::Acute as i32,
            pixels: pixels.iter().map(|&(u, v)| Pixel { u, v }).collect(),
            points_camera: pixels
                .iter()
                .map(|&(u, v)| Vec3 {
                    x: f64::from(u) * 1e-3,
                    y: f64::from(v) * 1e-3,
                    z,
                })
                .collect(),
            ..Default::default()
        }
    }

    #[test]
    fn the_same_edge_is_reproduced() {
        let a = observation(&[(1, 2), (2, 2)], 0.5);
        let c = compare(&a, &a.clone());
        assert!(c.differences.is_empty());
        // 0.5 mm deeper: within the point tolerance.
        let b = observation(&[(1, 2), (2, 2)], 0.5005);
        assert!(compare(&a, &b).differences.is_empty());
    }

    #[test]
    fn a_moved_pixel_a_far_point_or_another_outcome_differs() {
        let a = observation(&[(1, 2), (2, 2)], 0.5);
        let moved = observation(&[(1, 2), (2, 3)], 0.5);
        let c = compare(&a, &moved);
        assert!(c.differences.iter().any(|d| d.contains("pixel 1")), "{c:?}");
        let far = observation(&[(1, 2), (2, 2)], 0.502);
        let c = compare(&a, &far);
        assert!(c.differences.iter().any(|d| d.contains("2.00 mm")), "{c:?}");
        let failed = EdgeObservation {
            error: "no edge in view".into(),
            ..Default::default()
        };
        let c = compare(&a, &failed);
        assert!(c.differences.iter().any(|d| d.contains("no edge in view")));
        assert!(c.differences.iter().any(|d| d.contains("edge length")));
    }
}
