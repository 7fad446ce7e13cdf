//! The project's messages as Foxglove's well-known schemas: colour as a PNG
//! `CompressedImage`, depth as a 16UC1 `RawImage`, intrinsics as a `CameraCalibration`, poses as
//! `FrameTransform`s, and the detected edge and the traced path as line strips in a
//! `SceneUpdate`. Pure conversions.

use crate::frames;
use crate::schemas::{
    CameraCalibration, Color, CompressedImage, FrameTransform, KeyValuePair, LinePrimitive, Point3,
    Quaternion, RawImage, SceneEntity, SceneUpdate, Vector3, line_primitive,
};
use edgetrace_proto::v1::{self, CameraInfo, EdgeObservation, Pose, RgbdFrame, TraceResult};

/// A protobuf timestamp from nanoseconds since the Unix epoch.
pub fn timestamp(stamp_ns: u64) -> prost_types::Timestamp {
    prost_types::Timestamp {
        seconds: (stamp_ns / 1_000_000_000) as i64,
        nanos: (stamp_ns % 1_000_000_000) as i32,
    }
}

fn stamp_of(header: Option<&v1::Header>) -> u64 {
    header.map_or(0, |h| h.stamp_ns)
}

/// Why a frame's colour does not become a PNG.
#[derive(Debug, thiserror::Error)]
pub enum ColorImageError {
    /// The colour buffer does not hold `width` x `height` RGB8 pixels.
    #[error("colour has {actual} bytes, {width}x{height} RGB8 needs {expected}")]
    WrongSize {
        actual: usize,
        width: u32,
        height: u32,
        expected: usize,
    },
    #[error(transparent)]
    Encode(#[from] png::EncodingError),
}

/// The colour image of `frame` as a PNG `CompressedImage` in the camera frame.
pub fn color_image(frame: &RgbdFrame) -> Result<CompressedImage, ColorImageError> {
    let expected = frame.width as usize * frame.height as usize * 3;
    if frame.color_rgb8.len() != expected {
        return Err(ColorImageError::WrongSize {
            actual: frame.color_rgb8.len(),
            width: frame.width,
            height: frame.height,
            expected,
        });
    }
    let mut data = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut data, frame.width, frame.height);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        encoder.set_compression(png::Compression::Fast);
        let mut writer = encoder.write_header()?;
        writer.write_image_data(&frame.color_rgb8)?;
    }
    Ok(CompressedImage {
        timestamp: Some(timestamp(stamp_of(frame.header.as_ref()))),
        data,
        format: "png".into(),
        frame_id: frames::CAMERA.into(),
    })
}

/// The depth of `frame` (aligned to colour) as a 16UC1 `RawImage`, in the frame's depth units.
pub fn depth_image(frame: &RgbdFrame) -> RawImage {
    RawImage {
        timestamp: Some(timestamp(stamp_of(frame.header.as_ref()))),
        width: frame.width,
        height: frame.height,
        encoding: "16UC1".into(),
        step: frame.width * 2,
        data: frame.depth_u16le.to_vec(),
        frame_id: frames::CAMERA.into(),
    }
}

/// The colour stream's intrinsics as a `CameraCalibration` (`plumb_bob` for Brown-Conrady,
/// with librealsense's k1, k2, p1, p2, k3).
pub fn calibration(info: &CameraInfo) -> CameraCalibration {
    let model = match v1::DistortionModel::try_from(info.model) {
        Ok(v1::DistortionModel::None) => "",
        Ok(v1::DistortionModel::InverseBrownConrady) => "inverse_brown_conrady",
        _ => "plumb_bob",
    };
    let (fx, fy, cx, cy) = (info.fx, info.fy, info.ppx, info.ppy);
    CameraCalibration {
        timestamp: Some(timestamp(stamp_of(info.header.as_ref()))),
        width: info.width,
        height: info.height,
        distortion_model: model.into(),
        d: info.coeffs.clone(),
        k: vec![fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
        r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: vec![fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        frame_id: frames::CAMERA.into(),
    }
}

/// `T_parent_child` as a `FrameTransform`.
pub fn transform(parent: &str, child: &str, pose: &Pose, stamp_ns: u64) -> FrameTransform {
    let t = pose.translation.unwrap_or_default();
    FrameTransform {
        timestamp: Some(timestamp(stamp_ns)),
        parent_frame_id: parent.into(),
        child_frame_id: child.into(),
        translation: Some(Vector3 {
            x: t.x,
            y: t.y,
            z: t.z,
        }),
        rotation: Some(Quaternion {
            x: pose.qx,
            y: pose.qy,
            z: pose.qz,
            w: pose.qw,
        }),
    }
}

fn line_entity(
    id: &str,
    frame_id: &str,
    stamp_ns: u64,
    points: &[v1::Vec3],
    color: Color,
    metadata: Vec<KeyValuePair>,
) -> SceneEntity {
    SceneEntity {
        timestamp: Some(timestamp(stamp_ns)),
        frame_id: frame_id.into(),
        id: id.into(),
        lifetime: None,
        frame_locked: false,
        metadata,
        lines: vec![LinePrimitive {
            r#type: line_primitive::Type::LineStrip as i32,
            pose: None,
            thickness: 3.0,
            scale_invariant: true,
            points: points
                .iter()
                .map(|p| Point3 {
                    x: p.x,
                    y: p.y,
                    z: p.z,
                })
                .collect(),
            color: Some(color),
            colors: Vec::new(),
            indices: Vec::new(),
        }],
    }
}

fn pair(key: &str, value: impl ToString) -> KeyValuePair {
    KeyValuePair {
        key: key.into(),
        value: value.to_string(),
    }
}

/// The edge an observation found, as a red line strip in the base frame (replacing the last).
pub fn edge_scene(observation: &EdgeObservation) -> SceneUpdate {
    let header = observation.header.as_ref();
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![line_entity(
            "edge",
            frames::BASE,
            stamp_of(header),
            &observation.points_base,
            Color {
                r: 1.0,
                g: 0.1,
                b: 0.1,
                a: 1.0,
            },
            vec![
                pair("method", observation.method().name()),
                pair("frame_sequence", header.map_or(0, |h| h.sequence)),
                pair("points", observation.points_base.len()),
                pair("error", &observation.error),
            ],
        )],
    }
}

/// The traced path of a result, as a green line strip in the world frame.
pub fn path_scene(result: &TraceResult) -> SceneUpdate {
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![line_entity(
            "traced_path",
            frames::WORLD,
            stamp_of(result.header.as_ref()),
            &result.traced_world,
            Color {
                r: 0.1,
                g: 0.9,
                b: 0.2,
                a: 1.0,
            },
            vec![
                pair("job_id", &result.job_id),
                pair("success", result.success),
                pair("reason", &result.reason),
            ],
        )],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_becomes_a_png_and_a_16uc1_image() {
        let frame = RgbdFrame {
            width: 2,
            height: 1,
            color_rgb8: vec![255, 0, 0, 0, 255, 0].into(),
            depth_u16le: vec![1, 0, 2, 0].into(),
            ..Default::default()
        };
        let color = color_image(&frame).unwrap();
        assert_eq!(color.format, "png");
        assert!(color.data.starts_with(b"\x89PNG"));
        let depth = depth_image(&frame);
        assert_eq!((depth.encoding.as_str(), depth.step), ("16UC1", 4));
        let short = RgbdFrame {
            color_rgb8: vec![0; 3].into(),
            ..frame
        };
        let e = color_image(&short).unwrap_err().to_string();
        assert!(e.contains("needs 6"), "{e}");
    }

    #[test]
    fn calibration_has_the_pinhole_matrices() {
        let info = CameraInfo {
            width: 640,
            height: 480,
            fx: 600.0,
            fy: 601.0,
            ppx: 320.0,
            ppy: 240.0,
            model: v1::DistortionModel::BrownConrady as i32,
            coeffs: vec![0.0; 5],
            ..Default::default()
        };
        let c = calibration(&info);
        assert_eq!(c.distortion_model, "plumb_bob");
        assert_eq!(c.k[0], 600.0);
        assert_eq!(c.k[5], 240.0);
        assert_eq!(c.p.len(), 12);
    }

    #[test]
    fn a_pose_keeps_its_quaternion_components() {
        let pose = Pose {
            translation: Some(v1::Vec3 {
                x: 1.0,
                y: 2.0,
                z: 3.0,
            }),
            qw: 0.5,
            qx: 0.5,
            qy: 0.5,
            qz: 0.5,
        };
        let t = transform("base", "camera", &pose, 1_500_000_000);
        assert_eq!(t.rotation.unwrap().w, 0.5);
        assert_eq!(t.translation.unwrap().z, 3.0);
        assert_eq!(t.timestamp.unwrap().nanos, 500_000_000);
    }
}
