//! The camera's part of the cell on a ROS 2 graph (`[ros2] publish = true`,
//! [`edgetrace_ros2::view`]): `/tf` (world → base → flange, and the flange's camera and tool)
//! from the arm states the camera follows, at most `tf_hz`; the colour image, the depth image
//! aligned to it and the colour camera's info, at most `image_hz`. The camera loop offers what it
//! has ([`CameraView::offer_arm`], [`CameraView::offer_frame`], [`CameraView::offer_info`]); a
//! frame is handed over only when one is due, and a task of its own encodes and publishes, so a
//! slow or absent ROS side never holds a frame of the cell back.

use edgetrace_proto::v1::{CameraInfo, RgbdFrame};
use edgetrace_ros2::cdr::{Header, Time};
use edgetrace_ros2::keys::{CAMERA_INFO, IMAGE, TF_MESSAGE};
use edgetrace_ros2::view::{self, TopicPublisher, ViewNames, ViewNode, ViewSection};
use edgetrace_ros2::view_msgs::{self, Image, Pose, TransformStamped};
use nalgebra::Isometry3;
use std::borrow::Cow;
use std::sync::Arc;
use tokio::sync::watch;
use tokio::time::Instant;

/// Where the arm was at one state: what `/tf` is made of.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmPose {
    pub stamp_ns: u64,
    pub t_world_base: Isometry3<f64>,
    pub t_base_flange: Isometry3<f64>,
}

/// The fixed transforms on the flange.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlangeMounts {
    pub t_flange_camera: Isometry3<f64>,
    pub t_flange_tool: Isometry3<f64>,
}

/// `/tf` for one arm pose: world → base, base → flange, flange → camera, flange → tool.
pub fn transforms(
    names: &ViewNames,
    arm: &ArmPose,
    mounts: &FlangeMounts,
) -> Vec<TransformStamped> {
    let stamp = Time::from_unix_ns(arm.stamp_ns);
    let link = |parent: String, child: String, pose: &Isometry3<f64>| TransformStamped {
        header: Header {
            stamp,
            frame_id: parent,
        },
        child_frame_id: child,
        transform: Pose::of(pose),
    };
    vec![
        link(names.world(), names.base(), &arm.t_world_base),
        link(names.base(), names.flange(), &arm.t_base_flange),
        link(names.flange(), names.camera(), &mounts.t_flange_camera),
        link(names.flange(), names.tool(), &mounts.t_flange_tool),
    ]
}

/// The depth of `frame` as a ROS image: `16UC1` millimetres when its unit is the millimetre
/// (a D435's: the frame's own bytes), else `32FC1` metres.
pub fn depth_image(frame: &RgbdFrame) -> (&'static str, u32, Cow<'_, [u8]>) {
    if (frame.depth_scale_m - 0.001).abs() < 1e-12 {
        return ("16UC1", frame.width * 2, Cow::Borrowed(&frame.depth_u16le));
    }
    let metres: Vec<u8> = frame
        .depth_u16le
        .chunks_exact(2)
        .flat_map(|b| {
            let units = u16::from_le_bytes([b[0], b[1]]);
            // 0 is "no data" in both encodings' conventions (REP 118 also allows NaN).
            ((f64::from(units) * frame.depth_scale_m) as f32).to_le_bytes()
        })
        .collect();
    ("32FC1", frame.width * 4, Cow::Owned(metres))
}

/// A rate limit: due at most once a `period`.
struct Due {
    period: std::time::Duration,
    next: Instant,
}

impl Due {
    fn every(period: std::time::Duration) -> Self {
        Self {
            period,
            next: Instant::now(),
        }
    }

    /// True, and not again for a period, when the period since the last has passed.
    fn now(&mut self) -> bool {
        let now = Instant::now();
        let due = now >= self.next;
        if due {
            self.next = now + self.period;
        }
        due
    }
}

/// The camera loop's side of the view.
pub struct CameraView {
    arm: watch::Sender<Option<ArmPose>>,
    frames: watch::Sender<Option<Arc<RgbdFrame>>>,
    info: watch::Sender<Option<CameraInfo>>,
    image_due: Due,
    tf_due: Due,
}

impl CameraView {
    /// Starts publishing for `cell` as `section` says; `None` when it says not to.
    pub fn start(
        section: &ViewSection,
        cell: &str,
        mounts: FlangeMounts,
    ) -> Result<Option<Self>, view::ViewError> {
        if !section.publish {
            return Ok(None);
        }
        let settings = section.session(|name| std::env::var(name).ok())?;
        let (arm, arm_rx) = watch::channel(None);
        let (frames, frames_rx) = watch::channel(None);
        let (info, info_rx) = watch::channel(None);
        let names = ViewNames::new(cell);
        let (domain_id, distro) = (section.domain_id, section.distro);
        tokio::spawn(async move {
            let session = match view::open_session(&settings).await {
                Ok(session) => session,
                Err(e) => return tracing::error!("no ROS 2 view: {e}"),
            };
            let channels = Channels {
                arm: arm_rx,
                frames: frames_rx,
                info: info_rx,
            };
            if let Err(e) = publish(&session, domain_id, distro, names, mounts, channels).await {
                tracing::error!("the ROS 2 view stopped: {e}");
            }
        });
        Ok(Some(Self {
            arm,
            frames,
            info,
            image_due: Due::every(section.image_period()),
            tf_due: Due::every(section.tf_period()),
        }))
    }

    pub fn offer_arm(&mut self, pose: ArmPose) {
        if self.tf_due.now() {
            self.arm.send_replace(Some(pose));
        }
    }

    /// Hands `frame` to the view when an image is due (its images are shared, not copied).
    pub fn offer_frame(&mut self, frame: &RgbdFrame) {
        if self.image_due.now() {
            self.frames.send_replace(Some(Arc::new(frame.clone())));
        }
    }

    pub fn offer_info(&self, info: &CameraInfo) {
        self.info.send_replace(Some(info.clone()));
    }
}

struct Channels {
    arm: watch::Receiver<Option<ArmPose>>,
    frames: watch::Receiver<Option<Arc<RgbdFrame>>>,
    info: watch::Receiver<Option<CameraInfo>>,
}

/// The publishing task's loop: until the camera loop's side is dropped.
async fn publish(
    session: &zenoh::Session,
    domain_id: u32,
    distro: edgetrace_ros2::Distro,
    names: ViewNames,
    mounts: FlangeMounts,
    mut channels: Channels,
) -> Result<(), view::ViewError> {
    let mut node = ViewNode::open(
        session,
        domain_id,
        distro,
        &names.namespace(),
        &names.node("camera"),
    )
    .await?;
    let mut tf = node.publisher("/tf", &TF_MESSAGE).await?;
    let mut color = node
        .publisher(&names.topic("color/image_raw"), &IMAGE)
        .await?;
    let mut depth = node
        .publisher(&names.topic("aligned_depth_to_color/image_raw"), &IMAGE)
        .await?;
    let mut info = node
        .publisher(&names.topic("color/camera_info"), &CAMERA_INFO)
        .await?;
    tracing::info!(namespace = %names.namespace(), "publishing the cell on the ROS 2 graph");
    loop {
        tokio::select! {
            changed = channels.arm.changed() => {
                if changed.is_err() { return Ok(()) }
                let Some(pose) = *channels.arm.borrow_and_update() else { continue };
                tf.put(view_msgs::tf_message(&transforms(&names, &pose, &mounts))).await?;
            }
            changed = channels.frames.changed() => {
                if changed.is_err() { return Ok(()) }
                let Some(frame) = channels.frames.borrow_and_update().clone() else { continue };
                publish_images(&names, &frame, &mut color, &mut depth).await?;
            }
            changed = channels.info.changed() => {
                if changed.is_err() { return Ok(()) }
                let Some(message) = channels.info.borrow_and_update().clone() else { continue };
                info.put(camera_info(&names, &message).to_cdr()).await?;
            }
        }
    }
}

async fn publish_images(
    names: &ViewNames,
    frame: &RgbdFrame,
    color: &mut TopicPublisher,
    depth: &mut TopicPublisher,
) -> Result<(), view::ViewError> {
    let stamp = Time::from_unix_ns(frame.header.as_ref().map_or(0, |h| h.stamp_ns));
    let header = Header {
        stamp,
        frame_id: names.camera(),
    };
    let colour = Image {
        header: header.clone(),
        width: frame.width,
        height: frame.height,
        encoding: "rgb8",
        step: frame.width * 3,
        data: &frame.color_rgb8,
    };
    color.put(colour.to_cdr()).await?;
    let (encoding, step, data) = depth_image(frame);
    let depth_image = Image {
        header,
        width: frame.width,
        height: frame.height,
        encoding,
        step,
        data: &data,
    };
    depth.put(depth_image.to_cdr()).await
}

/// The colour camera's info on the ROS side; edgetrace's coefficients are librealsense's
/// Brown-Conrady k1, k2, p1, p2, k3, the order of ROS's `plumb_bob`.
fn camera_info(names: &ViewNames, info: &CameraInfo) -> view_msgs::CameraInfo {
    let distorted = info.coeffs.iter().any(|c| *c != 0.0);
    view_msgs::CameraInfo {
        header: Header {
            stamp: Time::now(),
            frame_id: names.camera(),
        },
        width: info.width,
        height: info.height,
        fx: info.fx,
        fy: info.fy,
        cx: info.ppx,
        cy: info.ppy,
        distortion: if distorted {
            info.coeffs.clone()
        } else {
            Vec::new()
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn the_tf_chain_names_the_cells_frames_and_carries_each_link() {
        let names = ViewNames::new("cell-1");
        let flange = Isometry3::from_parts(
            Translation3::new(0.3, 0.1, 0.4),
            UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3),
        );
        let arm = ArmPose {
            stamp_ns: 5_000_000_001,
            t_world_base: Isometry3::translation(1.0, 0.0, 0.0),
            t_base_flange: flange,
        };
        let mounts = FlangeMounts {
            t_flange_camera: Isometry3::translation(0.0, 0.05, 0.02),
            t_flange_tool: Isometry3::translation(0.0, 0.0, 0.1),
        };
        let tf = transforms(&names, &arm, &mounts);
        let links: Vec<(&str, &str)> = tf
            .iter()
            .map(|t| (t.header.frame_id.as_str(), t.child_frame_id.as_str()))
            .collect();
        assert_eq!(
            links,
            [
                ("world", "cell_1/base"),
                ("cell_1/base", "cell_1/flange"),
                ("cell_1/flange", "cell_1/camera_color_optical_frame"),
                ("cell_1/flange", "cell_1/tool")
            ]
        );
        assert_eq!(tf[1].transform, Pose::of(&flange));
        assert_eq!((tf[0].header.stamp.sec, tf[0].header.stamp.nanosec), (5, 1));
    }

    #[test]
    fn depth_in_millimetres_goes_as_it_is_and_any_other_unit_in_metres() {
        let frame = |scale: f64| RgbdFrame {
            width: 2,
            height: 1,
            depth_u16le: [1000u16, 0]
                .iter()
                .flat_map(|d| d.to_le_bytes())
                .collect::<Vec<u8>>()
                .into(),
            depth_scale_m: scale,
            ..Default::default()
        };
        let millimetres = frame(0.001);
        let (encoding, step, data) = depth_image(&millimetres);
        assert_eq!((encoding, step, data.len()), ("16UC1", 4, 4));
        assert!(matches!(data, Cow::Borrowed(_)), "the frame's own bytes");
        let tenths = frame(0.0001);
        let (encoding, step, data) = depth_image(&tenths);
        assert_eq!((encoding, step), ("32FC1", 8));
        assert_eq!(f32::from_le_bytes(data[..4].try_into().unwrap()), 0.1);
        assert_eq!(f32::from_le_bytes(data[4..].try_into().unwrap()), 0.0);
    }
}
