//! A cell shown on a ROS 2 graph, for RViz or Foxglove: the `[ros2]` section of the cell file
//! ([`ViewSection`]), the names the cell's frames and topics get there ([`ViewNames`]), and a
//! publishing node on rmw_zenoh's wire ([`ViewNode`], [`TopicPublisher`]): the node's and each
//! publisher's liveliness token, so `ros2 topic list` and Foxglove's ROS 2 connection find
//! them, and rmw_zenoh's attachment on every message.
//!
//! Which service publishes what: the camera `/tf` (world → base → flange → camera, and the
//! tool) from the arm states it stamps frames with, the colour and depth images and their
//! camera info, at most [`ViewSection::image_hz`]; the kinematics the detected edge and the
//! traced path. Each from what it already holds, so nothing extra crosses the cell's bus.

use crate::keys::{self, Attachment, Distro, Endpoint, EntityKind, MessageType, NodeIdentity, Qos};
use crate::session::{Mode, SessionError, SessionSettings};
use serde::Deserialize;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;
use thiserror::Error;

/// The `[ros2]` section of a cell file.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ViewSection {
    /// Publish the cell on the ROS 2 graph (off by default).
    pub publish: bool,
    /// Zenoh endpoints of the ROS 2 side: its `rmw_zenohd` router, e.g. "tcp/10.0.0.2:7447".
    pub connect: Vec<String>,
    /// "client" (default, through the router) or "peer".
    pub mode: Mode,
    /// `ROS_DOMAIN_ID` of the graph (default 0).
    pub domain_id: u32,
    /// "jazzy" (default) or "humble".
    pub distro: Distro,
    /// The images' rate at most, per second (default 5): a viewer needs no more, and each
    /// 848x480 frame is 2 MB on the ROS side's link.
    pub image_hz: f64,
    /// `/tf`'s rate at most, per second (default 30).
    pub tf_hz: f64,
}

impl Default for ViewSection {
    fn default() -> Self {
        Self {
            publish: false,
            connect: Vec::new(),
            mode: Mode::Client,
            domain_id: 0,
            distro: Distro::Jazzy,
            image_hz: 5.0,
            tf_hz: 30.0,
        }
    }
}

#[derive(Debug, Error, PartialEq)]
pub enum ViewError {
    #[error(
        "[ros2] publish = true needs connect: the Zenoh endpoint of the ROS 2 side's rmw_zenohd, e.g. \"tcp/10.0.0.2:7447\""
    )]
    NoEndpoint,
    #[error("[ros2] {field} must be > 0 and finite, got {value}")]
    Rate { field: &'static str, value: f64 },
    #[error("[ros2] {0}")]
    Session(#[from] SessionError),
    #[error("ROS 2 publishing: {0}")]
    Zenoh(String),
    /// A cell id that makes no ROS name (one starting with a digit).
    #[error("[ros2] the cell's {0}")]
    Name(#[from] keys::InvalidName),
}

impl ViewSection {
    /// The session's settings, with rmw_zenoh's environment variables from `env`; checks the
    /// section first.
    pub fn session(
        &self,
        env: impl Fn(&str) -> Option<String>,
    ) -> Result<SessionSettings, ViewError> {
        if self.connect.is_empty() {
            return Err(ViewError::NoEndpoint);
        }
        for (field, value) in [("image_hz", self.image_hz), ("tf_hz", self.tf_hz)] {
            if !(value > 0.0 && value.is_finite()) {
                return Err(ViewError::Rate { field, value });
            }
        }
        Ok(SessionSettings::new(self.mode, self.connect.clone(), env)?)
    }

    pub fn image_period(&self) -> Duration {
        Duration::from_secs_f64(1.0 / self.image_hz)
    }

    pub fn tf_period(&self) -> Duration {
        Duration::from_secs_f64(1.0 / self.tf_hz)
    }
}

/// A cell's frame ids and topic names on the ROS 2 graph. A cell id may hold `-`, which a ROS
/// name may not: it becomes `_` in both (`cell-1` → `/edgetrace/cell_1/edge`,
/// `cell_1/flange`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ViewNames {
    cell: String,
}

impl ViewNames {
    pub fn new(cell: &str) -> Self {
        Self {
            cell: cell.replace('-', "_"),
        }
    }

    /// The fleet's common frame.
    pub fn world(&self) -> String {
        "world".into()
    }

    pub fn base(&self) -> String {
        format!("{}/base", self.cell)
    }

    pub fn flange(&self) -> String {
        format!("{}/flange", self.cell)
    }

    /// The camera's optical frame (x right, y down, z forward), as realsense2_camera names it.
    pub fn camera(&self) -> String {
        format!("{}/camera_color_optical_frame", self.cell)
    }

    pub fn tool(&self) -> String {
        format!("{}/tool", self.cell)
    }

    /// The namespace of the cell's topics, `/edgetrace/<cell>`.
    pub fn namespace(&self) -> String {
        format!("/edgetrace/{}", self.cell)
    }

    /// `/edgetrace/<cell>/<name>`.
    pub fn topic(&self, name: &str) -> String {
        format!("{}/{name}", self.namespace())
    }

    /// The node name of a service of the cell's, in [`ViewNames::namespace`]: `camera` is
    /// `/edgetrace/cell_1/camera` on the graph.
    pub fn node(&self, service: &str) -> String {
        service.replace('-', "_")
    }
}

/// Node and entity ids of this process's view nodes (a process has one; the arm client numbers
/// its own).
static NEXT_ENTITY_ID: AtomicU64 = AtomicU64::new(1000);

fn next_entity_id() -> u64 {
    NEXT_ENTITY_ID.fetch_add(1, Ordering::Relaxed)
}

fn zerr(e: impl std::fmt::Display) -> ViewError {
    ViewError::Zenoh(e.to_string())
}

/// Opens the ROS 2 side's session, an attempt at a time on a blocking thread (zenoh's open
/// blocks until its endpoints answer), until one opens; logs once when the first fails.
pub async fn open_session(settings: &SessionSettings) -> Result<zenoh::Session, ViewError> {
    let config = settings.config()?;
    let mut warned = false;
    loop {
        let attempt = config.clone();
        match tokio::task::spawn_blocking(move || zenoh::Wait::wait(zenoh::open(attempt))).await {
            Ok(Ok(session)) => return Ok(session),
            Ok(Err(e)) if !warned => {
                warned = true;
                tracing::warn!(
                    "the ROS 2 side ({}) is not reached yet, publishing waits for it: {e}",
                    settings.describe()
                );
            }
            Ok(Err(e)) => tracing::debug!("the ROS 2 side's session did not open: {e}"),
            Err(e) => return Err(zerr(format!("the open's thread: {e}"))),
        }
    }
}

/// A ROS 2 node that only publishes. Dropping it takes it and its publishers off the graph.
pub struct ViewNode {
    session: zenoh::Session,
    node: NodeIdentity,
    distro: Distro,
    tokens: Vec<zenoh::liveliness::LivelinessToken>,
}

impl ViewNode {
    /// Declares node `name` in `namespace` on `session`; both must make a valid ROS name.
    pub async fn open(
        session: &zenoh::Session,
        domain_id: u32,
        distro: Distro,
        namespace: &str,
        name: &str,
    ) -> Result<Self, ViewError> {
        keys::validate_name("node", &format!("{namespace}/{name}"), false)?;
        let node = NodeIdentity {
            domain_id,
            zid: session.zid().to_string(),
            node_id: next_entity_id(),
            enclave: "/".into(),
            namespace: namespace.into(),
            name: name.into(),
        };
        let token = session
            .liveliness()
            .declare_token(keys::node_token(&node))
            .await
            .map_err(zerr)?;
        Ok(Self {
            session: session.clone(),
            node,
            distro,
            tokens: vec![token],
        })
    }

    /// A publisher on `topic` (absolute) of `ty`, best effort and keep last 1 as a sensor's is:
    /// a slow viewer gets the newest message, and the cell never waits for it.
    pub async fn publisher(
        &mut self,
        topic: &str,
        ty: &'static MessageType,
    ) -> Result<TopicPublisher, ViewError> {
        let qos = Qos {
            reliability: keys::Reliability::BestEffort,
            durability: keys::Durability::Volatile,
            depth: 1,
        };
        let token_key = keys::endpoint_token(
            &self.node,
            &Endpoint {
                entity_id: next_entity_id(),
                kind: EntityKind::Publisher,
                topic,
                ty,
                qos,
            },
            self.distro,
        );
        let key = keys::topic_key(self.node.domain_id, topic, ty, self.distro);
        let publisher = self
            .session
            .declare_publisher(key)
            .congestion_control(zenoh::qos::CongestionControl::Drop)
            .await
            .map_err(zerr)?;
        let token = self
            .session
            .liveliness()
            .declare_token(token_key.clone())
            .await
            .map_err(zerr)?;
        self.tokens.push(token);
        Ok(TopicPublisher {
            publisher,
            gid: keys::gid(&token_key),
            sequence: 1,
        })
    }
}

/// One topic's publisher: each message goes out with rmw_zenoh's attachment.
pub struct TopicPublisher {
    publisher: zenoh::pubsub::Publisher<'static>,
    gid: [u8; 16],
    sequence: i64,
}

impl TopicPublisher {
    pub async fn put(&mut self, cdr: Vec<u8>) -> Result<(), ViewError> {
        let attachment = Attachment {
            sequence_number: self.sequence,
            source_timestamp: crate::arm::now_unix_ns(),
            source_gid: self.gid,
        };
        self.sequence += 1;
        self.publisher
            .put(cdr)
            .attachment(attachment.encode())
            .await
            .map_err(zerr)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn section(text: &str) -> Result<ViewSection, toml::de::Error> {
        toml::from_str(text)
    }

    #[test]
    fn the_section_defaults_to_off_at_five_images_a_second() {
        let s = section("").unwrap();
        assert!(!s.publish);
        assert_eq!((s.image_hz, s.tf_hz, s.domain_id), (5.0, 30.0, 0));
        assert_eq!(s.distro, Distro::Jazzy);
        assert_eq!(s.mode, Mode::Client);
    }

    #[test]
    fn a_section_without_an_endpoint_or_with_a_bad_rate_is_refused_by_name() {
        let no_env = |_: &str| None;
        let s = section("publish = true").unwrap();
        assert_eq!(s.session(no_env).unwrap_err(), ViewError::NoEndpoint);
        let s =
            section("publish = true\nconnect = [\"tcp/127.0.0.1:7447\"]\nimage_hz = 0").unwrap();
        let e = s.session(no_env).unwrap_err();
        assert_eq!(
            e.to_string(),
            "[ros2] image_hz must be > 0 and finite, got 0"
        );
        assert!(section("publish = true\nrate = 3").is_err());
        assert!(section("mode = \"router\"").is_err());
    }

    #[test]
    fn a_cell_id_with_a_dash_makes_valid_ros_names() {
        let names = ViewNames::new("cell-1");
        assert_eq!(names.topic("edge"), "/edgetrace/cell_1/edge");
        assert_eq!(names.flange(), "cell_1/flange");
        assert_eq!(names.node("arm-driver"), "arm_driver");
        keys::validate_name("topic", &names.topic("color/image_raw"), false).unwrap();
        let node = format!("{}/{}", names.namespace(), names.node("camera"));
        keys::validate_name("node", &node, false).unwrap();
    }
}
