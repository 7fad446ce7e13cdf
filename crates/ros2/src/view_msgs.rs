//! The CDR bytes of the messages a ROS user's RViz or Foxglove shows a cell with:
//! `tf2_msgs/msg/TFMessage` (`/tf`), `nav_msgs/msg/Path` (the detected edge and the traced
//! path), `sensor_msgs/msg/Image` and `sensor_msgs/msg/CameraInfo`. Encoding only: edgetrace
//! publishes these and reads none. The layout rules are [`crate::cdr`]'s; the bytes are checked
//! against rosbags' deserialiser for the real definitions in `tests/ros2_view.rs`.

use crate::cdr::{Header, Time, Writer};

impl Time {
    /// A stamp from nanoseconds since the Unix epoch (edgetrace's `Header.stamp_ns`).
    pub fn from_unix_ns(ns: u64) -> Self {
        Self {
            sec: i32::try_from(ns / 1_000_000_000).unwrap_or(i32::MAX),
            nanosec: u32::try_from(ns % 1_000_000_000).expect("below 10^9"),
        }
    }

    /// The system clock now.
    pub fn now() -> Self {
        Self::from_unix_ns(u64::try_from(crate::arm::now_unix_ns()).unwrap_or(0))
    }
}

/// `geometry_msgs/msg/Pose` (and, the same bytes, a `Transform`'s translation and rotation):
/// position in metres, orientation as a unit quaternion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub position: [f64; 3],
    /// x, y, z, w (ROS's order).
    pub orientation: [f64; 4],
}

impl Pose {
    pub const IDENTITY: Pose = Pose {
        position: [0.0; 3],
        orientation: [0.0, 0.0, 0.0, 1.0],
    };

    /// An isometry's translation and rotation.
    pub fn of(pose: &nalgebra::Isometry3<f64>) -> Self {
        let t = pose.translation.vector;
        let q = pose.rotation.quaternion();
        Self {
            position: [t.x, t.y, t.z],
            orientation: [q.i, q.j, q.k, q.w],
        }
    }

    /// A point with no rotation (a path's vertex).
    pub fn at(p: &nalgebra::Point3<f64>) -> Self {
        Self {
            position: [p.x, p.y, p.z],
            ..Self::IDENTITY
        }
    }

    fn write(&self, w: &mut Writer) {
        w.f64_array(&self.position);
        w.f64_array(&self.orientation);
    }
}

/// `geometry_msgs/msg/TransformStamped`: `child_frame_id`'s pose in `header.frame_id`.
#[derive(Debug, Clone, PartialEq)]
pub struct TransformStamped {
    pub header: Header,
    pub child_frame_id: String,
    pub transform: Pose,
}

/// `tf2_msgs/msg/TFMessage`.
pub fn tf_message(transforms: &[TransformStamped]) -> Vec<u8> {
    let mut w = Writer::new();
    w.u32(u32::try_from(transforms.len()).expect("a handful of frames"));
    for t in transforms {
        w.header(&t.header);
        w.string(&t.child_frame_id);
        t.transform.write(&mut w);
    }
    w.finish()
}

/// `nav_msgs/msg/Path`: `poses` in `header.frame_id`, each stamped as the path is.
pub fn path(header: &Header, poses: &[Pose]) -> Vec<u8> {
    let mut w = Writer::new();
    w.header(header);
    w.u32(u32::try_from(poses.len()).expect("a path of fewer than 2^32 poses"));
    for pose in poses {
        w.header(header);
        pose.write(&mut w);
    }
    w.finish()
}

/// `sensor_msgs/msg/Image`, little-endian rows of `step` bytes.
#[derive(Debug, Clone, PartialEq)]
pub struct Image<'a> {
    pub header: Header,
    pub width: u32,
    pub height: u32,
    /// `rgb8`, `16UC1` (depth in millimetres) or `32FC1` (depth in metres), as REP 118 has them.
    pub encoding: &'static str,
    pub step: u32,
    pub data: &'a [u8],
}

impl Image<'_> {
    pub fn to_cdr(&self) -> Vec<u8> {
        let mut w = Writer::new();
        w.header(&self.header);
        w.u32(self.height);
        w.u32(self.width);
        w.string(self.encoding);
        w.u8(0);
        w.u32(self.step);
        w.bytes(self.data);
        w.finish()
    }
}

/// `sensor_msgs/msg/CameraInfo` of an unrectified pinhole camera with `plumb_bob` (Brown-Conrady
/// k1, k2, p1, p2, k3) distortion, or none: no binning, no region of interest.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraInfo {
    pub header: Header,
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// k1, k2, p1, p2, k3; empty for an undistorted image.
    pub distortion: Vec<f64>,
}

impl CameraInfo {
    pub fn to_cdr(&self) -> Vec<u8> {
        let mut w = Writer::new();
        w.header(&self.header);
        w.u32(self.height);
        w.u32(self.width);
        w.string(if self.distortion.is_empty() {
            ""
        } else {
            "plumb_bob"
        });
        w.f64s(&self.distortion);
        let (fx, fy, cx, cy) = (self.fx, self.fy, self.cx, self.cy);
        w.f64_array(&[fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]);
        w.f64_array(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
        w.f64_array(&[fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]);
        w.u32(0);
        w.u32(0);
        // roi: x_offset, y_offset, height, width, do_rectify
        for _ in 0..4 {
            w.u32(0);
        }
        w.u8(0);
        w.finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header() -> Header {
        Header {
            stamp: Time { sec: 7, nanosec: 9 },
            frame_id: "base".into(),
        }
    }

    #[test]
    fn a_stamp_splits_nanoseconds_into_seconds_and_the_rest() {
        let t = Time::from_unix_ns(1_766_000_000_123_456_789);
        assert_eq!((t.sec, t.nanosec), (1_766_000_000, 123_456_789));
        assert_eq!(t.as_nanos(), 1_766_000_000_123_456_789);
    }

    #[test]
    fn a_transform_is_its_header_child_and_seven_aligned_doubles() {
        let bytes = tf_message(&[TransformStamped {
            header: header(),
            child_frame_id: "flange".into(),
            transform: Pose::IDENTITY,
        }]);
        // header 4 | count 4 | stamp 8 | "base\0" 4+5 -> 25, "flange\0" 4+7 at 28 -> 39, pad to
        // 40, then 7 doubles.
        assert_eq!(bytes.len(), 4 + 40 + 7 * 8);
        assert_eq!(&bytes[4..8], &1u32.to_le_bytes());
        assert_eq!(&bytes[bytes.len() - 8..], &1.0f64.to_le_bytes());
    }

    #[test]
    fn an_image_ends_with_its_bytes_and_camera_info_with_an_empty_roi() {
        let data = [1u8, 2, 3, 4, 5, 6];
        let image = Image {
            header: header(),
            width: 2,
            height: 1,
            encoding: "rgb8",
            step: 6,
            data: &data,
        }
        .to_cdr();
        assert_eq!(&image[image.len() - 6..], &data);
        let info = CameraInfo {
            header: header(),
            width: 848,
            height: 480,
            fx: 600.0,
            fy: 600.0,
            cx: 424.0,
            cy: 240.0,
            distortion: vec![0.0; 5],
        }
        .to_cdr();
        assert_eq!(&info[info.len() - 17..], &[0u8; 17]);
    }
}
