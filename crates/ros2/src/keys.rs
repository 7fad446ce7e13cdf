//! rmw_zenoh's names on the Zenoh wire: a topic's data key expression, the liveliness tokens by
//! which ROS 2 tools discover nodes, publishers and subscriptions, the gid of an entity, and the
//! attachment every message carries.
//!
//! Checked against ros2/rmw_zenoh (the C++ RMW that ROS 2 ships) and written anew here:
//! - `rmw_zenoh_cpp/src/detail/liveliness_utils.cpp` at commit
//!   3411fdec149fe0c932f24d4d79ef908eb81d7482: `TopicInfo` builds the data key
//!   `<domain>/<topic with leading and trailing '/' stripped>/<type>/<type hash>`; `Entity`
//!   builds the token `@ros2_lv/<domain>/<zid>/<nid>/<eid>/<NN|MP|MS|SS|SC>/<enclave>/<namespace>/<node>`
//!   and, for anything but a node, `/<topic>/<type>/<type hash>/<qos>`, with every `/` inside a
//!   name replaced by `%` (`mangle_name`); `qos_to_keyexpr` writes
//!   `<reliability>:<durability>:<history>,<depth>:<deadline s>,<ns>:<lifespan s>,<ns>:<liveliness>,<lease s>,<ns>`
//!   leaving empty every value equal to rmw_zenoh's default; the gid is XXH3-128 of the token
//!   string (`simplified_XXH3_128bits`), low 64 bits then high 64 bits, little-endian.
//! - `rmw_zenoh_cpp/src/detail/qos.cpp` at 1322545421bb9f937c9e91bb0d1edceb2d52186f: the
//!   defaults are KEEP_LAST, depth 42, RELIABLE, VOLATILE, infinite deadline, lifespan and lease,
//!   AUTOMATIC liveliness.
//! - `rmw_zenoh_cpp/src/detail/rmw_node_data.cpp` and `rmw_context_impl_s.cpp` (snapshot of the
//!   `rolling` branch at bfc065f8c80cc3bc4d1963dc44ac5a472460903a): a node's token has its own
//!   entity id as both nid and eid; entity ids come from one counter per context, from 0.
//! - `rmw_zenoh_cpp/src/detail/attachment_helpers.cpp` at
//!   534747dca92adf15e1b1b975123037ca278db5ba with `rmw_publisher_data.cpp` at
//!   3e19ec730c529035a648aec80c0ae0a056943b8c: the attachment is a zenoh-ext serialisation of
//!   `int64 sequence_number` (from 1), `int64 source_timestamp` (system time, ns) and
//!   `std::array<uint8_t, 16> source_gid`. zenoh-cpp (`include/zenoh/api/ext/serialization.hxx`)
//!   and zenoh-ext (`zenoh-ext/src/serialization.rs`) both write an array as a LEB128 length and
//!   its elements, so the attachment is 8 + 8 + 1 + 16 = 33 bytes. This format is rmw_zenoh_cpp
//!   0.2.4 and later on Jazzy (changelog: "Change serialization format in attachment_helpers.cpp
//!   (#605)", 2025-04-20; Humble got it in 0.1.2, #606); older releases sent key/value pairs.
//! - `docs/design.md` of ros2/rmw_zenoh (current text, sections on topic names, the graph cache
//!   and publishers) states the same key and token formats with examples (`::,10:,:,:,,` for
//!   depth 10) and the attachment as 8 + 8 + 1 (gid length, 16) + 16 bytes little-endian.
//! - ZettaScaleLabs/ros-z at 9bb63050e74ff0a27559534255f0508a19491d08 (a Rust implementation
//!   of the same wire): `crates/ros-z-protocol/src/format/rmw_zenoh.rs` and
//!   `crates/ros-z/src/attachment.rs` agree on all of the above.
//!
//! The type hashes are REP-2011 RIHS01 hashes for ROS 2 Jazzy. They were computed with
//! rosbags 0.11.9 (`Typestore.hash_rihs01` on its ROS2_JAZZY store), which reproduces the
//! JointState hash seen in real rmw_zenoh traffic on `/joint_states` (the viewer's four types the
//! same way); the unit test below recomputes the arm's two from the message definitions with rosidl's algorithm
//! (ros2/rosidl `rosidl_generator_type_description/__init__.py`, `calculate_type_hash`).
//! Humble has no type hashes: rmw_zenoh puts `TypeHashNotSupported` there.

use thiserror::Error;

/// The ROS 2 release of the arm's stack: it decides the type-hash chunk of every key.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Distro {
    /// ROS 2 Humble: no type hashes (`TypeHashNotSupported`).
    Humble,
    /// ROS 2 Jazzy: RIHS01 type hashes.
    #[default]
    Jazzy,
}

/// What Humble's rmw_zenoh puts where a type hash goes.
pub const TYPE_HASH_NOT_SUPPORTED: &str = "TypeHashNotSupported";

/// A ROS 2 message type as rmw_zenoh names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MessageType {
    /// The ROS name, e.g. `sensor_msgs/msg/JointState`.
    pub ros_name: &'static str,
    /// The DDS type name rmw_zenoh uses in keys, e.g. `sensor_msgs::msg::dds_::JointState_`.
    pub dds_name: &'static str,
    /// The RIHS01 hash on Jazzy.
    pub rihs01_jazzy: &'static str,
}

impl MessageType {
    /// The type-hash chunk for `distro`.
    pub fn type_hash(&self, distro: Distro) -> &'static str {
        match distro {
            Distro::Humble => TYPE_HASH_NOT_SUPPORTED,
            Distro::Jazzy => self.rihs01_jazzy,
        }
    }
}

/// `trajectory_msgs/msg/JointTrajectory`.
pub const JOINT_TRAJECTORY: MessageType = MessageType {
    ros_name: "trajectory_msgs/msg/JointTrajectory",
    dds_name: "trajectory_msgs::msg::dds_::JointTrajectory_",
    rihs01_jazzy: "RIHS01_179b33eba59d676f6d967ac71fe35e7ca2f64b2f3928f4a018cec115e213796e",
};

/// `sensor_msgs/msg/JointState`.
pub const JOINT_STATE: MessageType = MessageType {
    ros_name: "sensor_msgs/msg/JointState",
    dds_name: "sensor_msgs::msg::dds_::JointState_",
    rihs01_jazzy: "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e",
};

/// `tf2_msgs/msg/TFMessage` (`/tf`).
pub const TF_MESSAGE: MessageType = MessageType {
    ros_name: "tf2_msgs/msg/TFMessage",
    dds_name: "tf2_msgs::msg::dds_::TFMessage_",
    rihs01_jazzy: "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
};

/// `nav_msgs/msg/Path`.
pub const PATH: MessageType = MessageType {
    ros_name: "nav_msgs/msg/Path",
    dds_name: "nav_msgs::msg::dds_::Path_",
    rihs01_jazzy: "RIHS01_1957a5bb3cee5da65c4e52e52b65a93df227efce4c20f8458b36e73066ca334b",
};

/// `sensor_msgs/msg/Image`.
pub const IMAGE: MessageType = MessageType {
    ros_name: "sensor_msgs/msg/Image",
    dds_name: "sensor_msgs::msg::dds_::Image_",
    rihs01_jazzy: "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47",
};

/// `sensor_msgs/msg/CameraInfo`.
pub const CAMERA_INFO: MessageType = MessageType {
    ros_name: "sensor_msgs/msg/CameraInfo",
    dds_name: "sensor_msgs::msg::dds_::CameraInfo_",
    rihs01_jazzy: "RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275",
};

/// A name that cannot be a ROS 2 topic, node or namespace.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error(
    "{what} {name:?} is not a valid ROS 2 name (absolute, '/'-separated tokens of letters, digits and '_', no token starting with a digit)"
)]
pub struct InvalidName {
    pub what: &'static str,
    pub name: String,
}

/// Checks a fully qualified ROS 2 name such as `/joint_trajectory_controller/joint_trajectory`
/// (or `/` alone for the root namespace when `allow_root`).
pub fn validate_name(what: &'static str, name: &str, allow_root: bool) -> Result<(), InvalidName> {
    let bad = || InvalidName {
        what,
        name: name.to_string(),
    };
    if allow_root && name == "/" {
        return Ok(());
    }
    let rest = name.strip_prefix('/').ok_or_else(bad)?;
    for token in rest.split('/') {
        let first = token.chars().next().ok_or_else(bad)?;
        if first.is_ascii_digit() || !token.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
            return Err(bad());
        }
    }
    Ok(())
}

/// rmw_zenoh's `mangle_name`: every `/` becomes `%`, so a name is one key chunk.
pub fn mangle(name: &str) -> String {
    name.replace('/', "%")
}

/// The key expression a topic's messages are put on, e.g.
/// `0/joint_states/sensor_msgs::msg::dds_::JointState_/RIHS01_a13e…`.
pub fn topic_key(domain_id: u32, topic: &str, ty: &MessageType, distro: Distro) -> String {
    let topic = topic.strip_prefix('/').unwrap_or(topic);
    let topic = topic.strip_suffix('/').unwrap_or(topic);
    format!(
        "{domain_id}/{topic}/{}/{}",
        ty.dds_name,
        ty.type_hash(distro)
    )
}

/// Reliability as rmw encodes it (`rmw_qos_reliability_policy_e`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reliability {
    Reliable = 1,
    BestEffort = 2,
}

/// Durability as rmw encodes it (`rmw_qos_durability_policy_e`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Durability {
    TransientLocal = 1,
    Volatile = 2,
}

/// The QoS of an endpoint as its liveliness token states it. Deadline, lifespan and
/// liveliness are always rmw_zenoh's defaults (infinite, automatic) here.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    pub reliability: Reliability,
    pub durability: Durability,
    /// KEEP_LAST depth.
    pub depth: u32,
}

impl Qos {
    /// rclcpp's default for publishers and subscriptions: reliable, volatile, keep last 10.
    pub const DEFAULT: Qos = Qos {
        reliability: Reliability::Reliable,
        durability: Durability::Volatile,
        depth: 10,
    };

    /// The token's QoS chunk, e.g. `::,10:,:,:,,` for [`Qos::DEFAULT`].
    pub fn encode(&self) -> String {
        let reliability = match self.reliability {
            Reliability::Reliable => String::new(),
            r => (r as u8).to_string(),
        };
        let durability = match self.durability {
            Durability::Volatile => String::new(),
            d => (d as u8).to_string(),
        };
        // History KEEP_LAST is the default (empty); depth 42 is rmw_zenoh's default.
        let depth = if self.depth == 42 {
            String::new()
        } else {
            self.depth.to_string()
        };
        format!("{reliability}:{durability}:,{depth}:,:,:,,")
    }
}

/// The node an entity belongs to, as its tokens name it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeIdentity {
    pub domain_id: u32,
    /// The Zenoh session's id as Zenoh prints it (`Session::zid().to_string()`).
    pub zid: String,
    /// The node's entity id within its session.
    pub node_id: u64,
    /// The security enclave, `/` by default.
    pub enclave: String,
    /// The node's namespace, `/` for the root.
    pub namespace: String,
    pub name: String,
}

/// What kind of entity a token announces.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EntityKind {
    /// "NN"
    Node,
    /// "MP"
    Publisher,
    /// "MS"
    Subscription,
}

impl EntityKind {
    fn code(self) -> &'static str {
        match self {
            EntityKind::Node => "NN",
            EntityKind::Publisher => "MP",
            EntityKind::Subscription => "MS",
        }
    }
}

/// The admin space rmw_zenoh's liveliness tokens live under.
pub const ADMIN_SPACE: &str = "@ros2_lv";

fn node_prefix(node: &NodeIdentity, entity_id: u64, kind: EntityKind) -> String {
    format!(
        "{ADMIN_SPACE}/{}/{}/{}/{entity_id}/{}/{}/{}/{}",
        node.domain_id,
        node.zid,
        node.node_id,
        kind.code(),
        mangle(&node.enclave),
        mangle(&node.namespace),
        mangle(&node.name),
    )
}

/// The node's own token, e.g. `@ros2_lv/0/<zid>/0/0/NN/%/%/edgetrace_arm`.
pub fn node_token(node: &NodeIdentity) -> String {
    node_prefix(node, node.node_id, EntityKind::Node)
}

/// A topic endpoint of the node and what it carries.
#[derive(Debug, Clone, Copy)]
pub struct Endpoint<'a> {
    pub entity_id: u64,
    pub kind: EntityKind,
    /// The fully qualified topic, e.g. `/joint_states`.
    pub topic: &'a str,
    pub ty: &'a MessageType,
    pub qos: Qos,
}

/// A publisher's or subscription's token, e.g.
/// `@ros2_lv/0/<zid>/0/1/MP/%/%/edgetrace_arm/%joint_trajectory_controller%joint_trajectory/trajectory_msgs::msg::dds_::JointTrajectory_/RIHS01_…/::,10:,:,:,,`.
pub fn endpoint_token(node: &NodeIdentity, endpoint: &Endpoint<'_>, distro: Distro) -> String {
    format!(
        "{}/{}/{}/{}/{}",
        node_prefix(node, endpoint.entity_id, endpoint.kind),
        mangle(endpoint.topic),
        mangle(endpoint.ty.dds_name),
        mangle(endpoint.ty.type_hash(distro)),
        endpoint.qos.encode(),
    )
}

/// A liveliness key expression matching every subscription, in any node and session, to
/// `topic` with type `ty` (any type hash): what a joint_trajectory_controller declares.
pub fn subscriptions_of(domain_id: u32, topic: &str, ty: &MessageType) -> String {
    format!(
        "{ADMIN_SPACE}/{domain_id}/*/*/*/{}/*/*/*/{}/{}/*/*",
        EntityKind::Subscription.code(),
        mangle(topic),
        mangle(ty.dds_name),
    )
}

/// rmw_zenoh's gid of the entity that declared `token`: XXH3-128 of the token, low 64 bits
/// then high 64 bits, little-endian.
pub fn gid(token: &str) -> [u8; 16] {
    xxhash_rust::xxh3::xxh3_128(token.as_bytes()).to_le_bytes()
}

/// The attachment on every message rmw_zenoh publishes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Attachment {
    /// Per publisher, from 1.
    pub sequence_number: i64,
    /// When it was published: system time, ns since the Unix epoch.
    pub source_timestamp: i64,
    /// The publisher's gid.
    pub source_gid: [u8; 16],
}

/// Why an attachment did not decode.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error(
    "attachment of {len} bytes is not i64, i64, [u8; 16] in zenoh-ext serialisation (33 bytes)"
)]
pub struct BadAttachment {
    pub len: usize,
}

impl Attachment {
    const LEN: usize = 8 + 8 + 1 + 16;

    /// zenoh-ext serialisation: two little-endian i64, then the gid as a sequence (LEB128
    /// length 16 = one byte 0x10) of 16 bytes.
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(Self::LEN);
        out.extend_from_slice(&self.sequence_number.to_le_bytes());
        out.extend_from_slice(&self.source_timestamp.to_le_bytes());
        out.push(16);
        out.extend_from_slice(&self.source_gid);
        out
    }

    pub fn decode(bytes: &[u8]) -> Result<Self, BadAttachment> {
        let bad = BadAttachment { len: bytes.len() };
        if bytes.len() != Self::LEN || bytes[16] != 16 {
            return Err(bad);
        }
        let i64_at = |at: usize| {
            let mut a = [0u8; 8];
            a.copy_from_slice(&bytes[at..at + 8]);
            i64::from_le_bytes(a)
        };
        let mut source_gid = [0u8; 16];
        source_gid.copy_from_slice(&bytes[17..]);
        Ok(Self {
            sequence_number: i64_at(0),
            source_timestamp: i64_at(8),
            source_gid,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sha2::{Digest, Sha256};

    fn node() -> NodeIdentity {
        NodeIdentity {
            domain_id: 0,
            zid: "1234567890abcdef1234567890abcdef".into(),
            node_id: 0,
            enclave: "/".into(),
            namespace: "/".into(),
            name: "edgetrace_arm".into(),
        }
    }

    #[test]
    fn topic_keys() {
        assert_eq!(
            topic_key(0, "/joint_states", &JOINT_STATE, Distro::Jazzy),
            "0/joint_states/sensor_msgs::msg::dds_::JointState_/RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
        );
        assert_eq!(
            topic_key(
                7,
                "/joint_trajectory_controller/joint_trajectory/",
                &JOINT_TRAJECTORY,
                Distro::Humble
            ),
            "7/joint_trajectory_controller/joint_trajectory/trajectory_msgs::msg::dds_::JointTrajectory_/TypeHashNotSupported"
        );
    }

    #[test]
    fn tokens_follow_rmw_zenoh() {
        let n = node();
        assert_eq!(
            node_token(&n),
            "@ros2_lv/0/1234567890abcdef1234567890abcdef/0/0/NN/%/%/edgetrace_arm"
        );
        let ns = NodeIdentity {
            namespace: "/cell_1/arm".into(),
            ..n.clone()
        };
        assert_eq!(
            node_token(&ns),
            "@ros2_lv/0/1234567890abcdef1234567890abcdef/0/0/NN/%/%cell_1%arm/edgetrace_arm"
        );
        let publisher = Endpoint {
            entity_id: 1,
            kind: EntityKind::Publisher,
            topic: "/joint_trajectory_controller/joint_trajectory",
            ty: &JOINT_TRAJECTORY,
            qos: Qos::DEFAULT,
        };
        assert_eq!(
            endpoint_token(&n, &publisher, Distro::Jazzy),
            "@ros2_lv/0/1234567890abcdef1234567890abcdef/0/1/MP/%/%/edgetrace_arm/%joint_trajectory_controller%joint_trajectory/trajectory_msgs::msg::dds_::JointTrajectory_/RIHS01_179b33eba59d676f6d967ac71fe35e7ca2f64b2f3928f4a018cec115e213796e/::,10:,:,:,,"
        );
        let sub = Endpoint {
            entity_id: 2,
            kind: EntityKind::Subscription,
            topic: "/joint_states",
            ty: &JOINT_STATE,
            qos: Qos {
                reliability: Reliability::BestEffort,
                durability: Durability::TransientLocal,
                depth: 42,
            },
        };
        assert_eq!(
            endpoint_token(&n, &sub, Distro::Humble),
            "@ros2_lv/0/1234567890abcdef1234567890abcdef/0/2/MS/%/%/edgetrace_arm/%joint_states/sensor_msgs::msg::dds_::JointState_/TypeHashNotSupported/2:1:,:,:,:,,"
        );
        // Every token is a valid Zenoh key expression.
        for k in [
            node_token(&n),
            endpoint_token(&n, &publisher, Distro::Jazzy),
            endpoint_token(&n, &sub, Distro::Humble),
            subscriptions_of(0, publisher.topic, &JOINT_TRAJECTORY),
        ] {
            zenoh::key_expr::KeyExpr::try_from(k.as_str()).unwrap();
        }
    }

    #[test]
    fn names_are_checked() {
        for ok in ["/joint_states", "/a/b_2/_c"] {
            validate_name("topic", ok, false).unwrap();
        }
        validate_name("namespace", "/", true).unwrap();
        for bad in [
            "",
            "/",
            "joint_states",
            "/a//b",
            "/a/",
            "/2a",
            "/a-b",
            "/a b",
            "/*",
        ] {
            assert!(validate_name("topic", bad, false).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn attachment_layout() {
        let a = Attachment {
            sequence_number: 5,
            source_timestamp: 7,
            source_gid: std::array::from_fn(|i| i as u8),
        };
        let bytes = a.encode();
        // The bytes eclipse-zenoh 1.10.2's zenoh.ext.z_serialize gives for
        // (Int64(5), Int64(7), bytes(range(16))).
        let expected = "0500000000000000070000000000000010000102030405060708090a0b0c0d0e0f";
        let hex: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(hex, expected);
        assert_eq!(Attachment::decode(&bytes), Ok(a));
        assert!(Attachment::decode(&bytes[..32]).is_err());
        let mut wrong_len = bytes.clone();
        wrong_len[16] = 15;
        assert!(Attachment::decode(&wrong_len).is_err());
    }

    #[test]
    fn gid_is_xxh3_128_of_the_token() {
        // XXH3-128 of the empty input is 99aa06d3014798d86001c324468d497f (xxHash's own test
        // vector); stored low half first, little-endian.
        let g = gid("");
        assert_eq!(u128::from_le_bytes(g), 0x99aa06d3014798d86001c324468d497f);
        assert_ne!(gid("a"), gid("b"));
    }

    // --- RIHS01, recomputed from the message definitions (REP-2011, rosidl's algorithm) ---

    /// (name, type_id, nested type name) per field; type ids from
    /// type_description_interfaces/msg/FieldType.msg.
    type Fields = &'static [(&'static str, u8, &'static str)];

    const INT32: u8 = 6;
    const UINT32: u8 = 7;
    const NESTED: u8 = 1;
    const STRING: u8 = 17;
    const NESTED_SEQ: u8 = 145;
    const DOUBLE_SEQ: u8 = 155;
    const STRING_SEQ: u8 = 161;

    const TIME: (&str, Fields) = (
        "builtin_interfaces/msg/Time",
        &[("sec", INT32, ""), ("nanosec", UINT32, "")],
    );
    const DURATION: (&str, Fields) = (
        "builtin_interfaces/msg/Duration",
        &[("sec", INT32, ""), ("nanosec", UINT32, "")],
    );
    const HEADER: (&str, Fields) = (
        "std_msgs/msg/Header",
        &[
            ("stamp", NESTED, "builtin_interfaces/msg/Time"),
            ("frame_id", STRING, ""),
        ],
    );
    const POINT: (&str, Fields) = (
        "trajectory_msgs/msg/JointTrajectoryPoint",
        &[
            ("positions", DOUBLE_SEQ, ""),
            ("velocities", DOUBLE_SEQ, ""),
            ("accelerations", DOUBLE_SEQ, ""),
            ("effort", DOUBLE_SEQ, ""),
            ("time_from_start", NESTED, "builtin_interfaces/msg/Duration"),
        ],
    );

    fn describe((type_name, fields): (&str, Fields)) -> serde_json::Value {
        let fields: Vec<serde_json::Value> = fields
            .iter()
            .map(|(name, type_id, nested)| {
                serde_json::json!({
                    "name": name,
                    "type": {
                        "type_id": type_id,
                        "capacity": 0,
                        "string_capacity": 0,
                        "nested_type_name": nested,
                    }
                })
            })
            .collect();
        serde_json::json!({ "type_name": type_name, "fields": fields })
    }

    /// Python's `json.dumps(separators=(', ', ': '))` of the full description (top type, then
    /// the referenced types sorted by name), SHA-256, hex.
    fn rihs01(top: (&str, Fields), mut referenced: Vec<(&str, Fields)>) -> String {
        referenced.sort_by_key(|(name, _)| *name);
        let doc = serde_json::json!({
            "type_description": describe(top),
            "referenced_type_descriptions":
                referenced.into_iter().map(describe).collect::<Vec<_>>(),
        });
        let mut text = String::new();
        python_json(&doc, &mut text);
        let digest = Sha256::digest(text.as_bytes());
        let hex: String = digest.iter().map(|b| format!("{b:02x}")).collect();
        format!("RIHS01_{hex}")
    }

    /// Writes `v` as Python's json.dumps does with `separators=(', ', ': ')`, keeping key order
    /// (serde_json's `preserve_order` is not on, so objects are written field by field here).
    fn python_json(v: &serde_json::Value, out: &mut String) {
        use serde_json::Value;
        match v {
            Value::Object(map) => {
                // serde_json without preserve_order sorts keys; rosidl's order is restored.
                let order = [
                    "type_description",
                    "referenced_type_descriptions",
                    "type_name",
                    "fields",
                    "name",
                    "type",
                    "type_id",
                    "capacity",
                    "string_capacity",
                    "nested_type_name",
                ];
                out.push('{');
                let mut first = true;
                for key in order.iter().filter(|k| map.contains_key(**k)) {
                    if !first {
                        out.push_str(", ");
                    }
                    first = false;
                    out.push_str(&Value::String((*key).into()).to_string());
                    out.push_str(": ");
                    python_json(&map[*key], out);
                }
                assert_eq!(
                    map.len(),
                    order.iter().filter(|k| map.contains_key(**k)).count()
                );
                out.push('}');
            }
            Value::Array(items) => {
                out.push('[');
                for (i, item) in items.iter().enumerate() {
                    if i > 0 {
                        out.push_str(", ");
                    }
                    python_json(item, out);
                }
                out.push(']');
            }
            other => out.push_str(&other.to_string()),
        }
    }

    #[test]
    fn type_hashes_match_rosidl_algorithm() {
        let joint_state = (
            "sensor_msgs/msg/JointState",
            &[
                ("header", NESTED, "std_msgs/msg/Header"),
                ("name", STRING_SEQ, ""),
                ("position", DOUBLE_SEQ, ""),
                ("velocity", DOUBLE_SEQ, ""),
                ("effort", DOUBLE_SEQ, ""),
            ][..],
        );
        assert_eq!(
            rihs01(joint_state, vec![HEADER, TIME]),
            JOINT_STATE.rihs01_jazzy
        );
        let trajectory = (
            "trajectory_msgs/msg/JointTrajectory",
            &[
                ("header", NESTED, "std_msgs/msg/Header"),
                ("joint_names", STRING_SEQ, ""),
                (
                    "points",
                    NESTED_SEQ,
                    "trajectory_msgs/msg/JointTrajectoryPoint",
                ),
            ][..],
        );
        assert_eq!(
            rihs01(trajectory, vec![POINT, HEADER, TIME, DURATION]),
            JOINT_TRAJECTORY.rihs01_jazzy
        );
        // And std_msgs/msg/String, whose hash is in the examples of rmw_zenoh's docs/design.md.
        let string = ("std_msgs/msg/String", &[("data", STRING, "")][..]);
        assert_eq!(
            rihs01(string, vec![]),
            "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
        );
    }
}
