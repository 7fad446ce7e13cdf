//! A client for a ROS 2 arm driven by a `joint_trajectory_controller`, on a Zenoh session that
//! reaches the arm's rmw_zenoh peers (directly, or through their `rmw_zenohd` router).
//!
//! It is a ROS 2 node as rmw_zenoh sees one: it declares the node's liveliness token and one per
//! endpoint, so `ros2 node list` shows it and `ros2 topic list`/`info` show its publisher on
//! `/<controller>/joint_trajectory` and its subscription on `/joint_states`. It publishes
//! `trajectory_msgs/msg/JointTrajectory` with rmw_zenoh's attachment, keeps the newest
//! `/joint_states` reordered to the configured joint names in a [`tokio::sync::watch`], and
//! watches the controller's subscription token so a caller can tell whether anything listens.
//!
//! [`Ros2Arm::stop`] publishes a one-point trajectory that holds the joints where they were last
//! measured, reached after [`ArmConfig::stop_ramp`] with zero velocity. An empty-points
//! trajectory also stops a joint_trajectory_controller (it cancels the goal and holds
//! position), but how an empty message is treated has changed between ros2_controllers
//! releases, and the position it then holds is the controller's choice, unknown to the caller.
//! An explicit hold point means the same to every release, and the caller gets back the exact
//! positions the arm is told to hold.

use crate::cdr::{self, Header, JointState, JointTrajectory, JointTrajectoryPoint};
use crate::keys::{
    self, Attachment, Distro, Endpoint, EntityKind, InvalidName, JOINT_STATE, JOINT_TRAJECTORY,
    NodeIdentity, Qos,
};
use parking_lot::Mutex;
use std::collections::{HashMap, HashSet};
use std::sync::Arc;
use std::sync::atomic::{AtomicI64, AtomicU64, Ordering};
use std::time::{Duration, SystemTime, UNIX_EPOCH};
use thiserror::Error;
use tokio::sync::watch;
use tokio::time::Instant;
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;

/// Which arm, controller and joints, and how this node is named on the ROS 2 graph.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmConfig {
    /// `ROS_DOMAIN_ID` of the arm's stack.
    pub domain_id: u32,
    /// The ROS 2 release of the arm's stack (it decides the type-hash part of every key).
    pub distro: Distro,
    /// This client's node name on the graph.
    pub node_name: String,
    /// This client's node namespace, `/` for the root.
    pub namespace: String,
    /// The controller's name, with its namespace if it has one, e.g.
    /// `joint_trajectory_controller` or `ur/scaled_joint_trajectory_controller`; trajectories
    /// go to `/<controller>/joint_trajectory`.
    pub controller: String,
    /// The topic the joint_state_broadcaster publishes on.
    pub joint_states_topic: String,
    /// The arm's joints, in the order this client's positions use.
    pub joint_names: Vec<String>,
    /// How long without a joint state before the arm counts as gone.
    pub state_timeout: Duration,
    /// How long [`Ros2Arm::stop`] gives the controller to settle on the hold point.
    pub stop_ramp: Duration,
}

impl ArmConfig {
    /// A Jazzy arm on domain 0 with the usual topic names; this node is `/edgetrace_arm`.
    pub fn new(controller: &str, joint_names: &[&str]) -> Self {
        Self {
            domain_id: 0,
            distro: Distro::Jazzy,
            node_name: "edgetrace_arm".into(),
            namespace: "/".into(),
            controller: controller.into(),
            joint_states_topic: "/joint_states".into(),
            joint_names: joint_names.iter().map(|s| s.to_string()).collect(),
            state_timeout: Duration::from_millis(500),
            stop_ramp: Duration::from_millis(100),
        }
    }

    /// `/<controller>/joint_trajectory`.
    pub fn trajectory_topic(&self) -> String {
        format!("/{}/joint_trajectory", self.controller.trim_matches('/'))
    }

    /// Checks every name before anything is declared, so a bad config fails naming its field.
    pub fn validate(&self) -> Result<(), ArmError> {
        keys::validate_name("node namespace", &self.namespace, true)?;
        if self.node_name.contains('/') {
            return Err(ArmError::Config(format!(
                "node name {:?} contains '/': put the namespace in `namespace`",
                self.node_name
            )));
        }
        keys::validate_name("node name", &format!("/{}", self.node_name), false)?;
        keys::validate_name("controller topic", &self.trajectory_topic(), false)?;
        keys::validate_name("joint states topic", &self.joint_states_topic, false)?;
        if self.joint_names.is_empty() {
            return Err(ArmError::Config("joint_names is empty".into()));
        }
        let mut seen = HashSet::new();
        for name in &self.joint_names {
            if name.is_empty() || !seen.insert(name) {
                return Err(ArmError::Config(format!(
                    "joint name {name:?} is empty or listed twice"
                )));
            }
        }
        if self.state_timeout.is_zero() {
            return Err(ArmError::Config("state_timeout must be > 0".into()));
        }
        Ok(())
    }
}

/// The arm's newest joint state, in the configured joint order.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmState {
    /// Radians (or metres for prismatic joints), one per configured joint.
    pub positions: Vec<f64>,
    /// When the message carried a velocity for every joint.
    pub velocities: Option<Vec<f64>>,
    /// The message's header stamp.
    pub stamp: cdr::Time,
    /// The publisher's sequence number from rmw_zenoh's attachment, if it had one.
    pub sequence_number: Option<i64>,
    /// When this client received it.
    pub received: Instant,
}

#[derive(Debug, Error)]
pub enum ArmError {
    #[error(transparent)]
    Name(#[from] InvalidName),
    #[error("arm config: {0}")]
    Config(String),
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// The arm's joint_state_broadcaster is silent: the arm, its stack or the link is down.
    #[error(
        "no sensor_msgs/msg/JointState on {topic} with all joints for {waited:?}: the arm's ROS 2 stack is not reaching us"
    )]
    NoJointStates { topic: String, waited: Duration },
    #[error("the joints did not reach the goal within {waited:?}; last positions {last:?}")]
    NotReached { waited: Duration, last: Vec<f64> },
    #[error("invalid trajectory: {0}")]
    InvalidTrajectory(String),
    #[error("the joint state subscription was closed")]
    Closed,
}

fn zerr(e: impl std::fmt::Display) -> ArmError {
    ArmError::Zenoh(e.to_string())
}

/// Entity ids for this process's nodes and endpoints. rmw_zenoh numbers them per session from
/// 0; one counter for the whole process keeps them unique in every session too.
static NEXT_ENTITY_ID: AtomicU64 = AtomicU64::new(0);

fn next_entity_id() -> u64 {
    NEXT_ENTITY_ID.fetch_add(1, Ordering::Relaxed)
}

/// The system clock now, ns since the Unix epoch: an attachment's source timestamp.
pub(crate) fn now_unix_ns() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| i64::try_from(d.as_nanos()).unwrap_or(i64::MAX))
        .unwrap_or(0)
}

/// Keeps the watch's state from one joint state message, if it names every configured joint.
fn to_arm_state(
    message: &JointState,
    joints: &[String],
    sequence_number: Option<i64>,
) -> Option<ArmState> {
    let index: HashMap<&str, usize> = message
        .name
        .iter()
        .enumerate()
        .map(|(i, n)| (n.as_str(), i))
        .collect();
    let order: Vec<usize> = joints
        .iter()
        .map(|j| index.get(j.as_str()).copied())
        .collect::<Option<_>>()?;
    let pick = |values: &[f64]| -> Option<Vec<f64>> {
        order.iter().map(|&i| values.get(i).copied()).collect()
    };
    Some(ArmState {
        positions: pick(&message.position)?,
        velocities: pick(&message.velocity),
        stamp: message.header.stamp,
        sequence_number,
        received: Instant::now(),
    })
}

/// A ROS 2 arm reached over rmw_zenoh's wire. It holds a handle on the session, which stays
/// open while the client lives; dropping the client (or [`Ros2Arm::close`]) undeclares its
/// endpoints and tokens, not the session.
pub struct Ros2Arm {
    session: zenoh::Session,
    config: ArmConfig,
    trajectory_key: String,
    publisher: zenoh::pubsub::Publisher<'static>,
    gid: [u8; 16],
    sequence: AtomicI64,
    states: watch::Receiver<Option<ArmState>>,
    controller_present: watch::Receiver<bool>,
    _joint_states: zenoh::pubsub::Subscriber<()>,
    _controller_tokens: zenoh::pubsub::Subscriber<()>,
    tokens: Vec<(String, zenoh::liveliness::LivelinessToken)>,
}

impl Ros2Arm {
    /// Declares the node, its publisher and subscription on `session` and starts following
    /// the arm's joint states. Fails naming the config field before declaring anything.
    pub async fn open(session: &zenoh::Session, config: ArmConfig) -> Result<Self, ArmError> {
        config.validate()?;
        let node = NodeIdentity {
            domain_id: config.domain_id,
            zid: session.zid().to_string(),
            node_id: next_entity_id(),
            enclave: "/".into(),
            namespace: config.namespace.clone(),
            name: config.node_name.clone(),
        };
        let trajectory_topic = config.trajectory_topic();
        let publisher_token = keys::endpoint_token(
            &node,
            &Endpoint {
                entity_id: next_entity_id(),
                kind: EntityKind::Publisher,
                topic: &trajectory_topic,
                ty: &JOINT_TRAJECTORY,
                qos: Qos::DEFAULT,
            },
            config.distro,
        );
        let subscription_token = keys::endpoint_token(
            &node,
            &Endpoint {
                entity_id: next_entity_id(),
                kind: EntityKind::Subscription,
                topic: &config.joint_states_topic,
                ty: &JOINT_STATE,
                qos: Qos::DEFAULT,
            },
            config.distro,
        );
        let trajectory_key = keys::topic_key(
            config.domain_id,
            &trajectory_topic,
            &JOINT_TRAJECTORY,
            config.distro,
        );
        let state_key = keys::topic_key(
            config.domain_id,
            &config.joint_states_topic,
            &JOINT_STATE,
            config.distro,
        );

        // A trajectory, and above all a stop, must not be dropped under congestion.
        let publisher = session
            .declare_publisher(trajectory_key.clone())
            .congestion_control(CongestionControl::Block)
            .await
            .map_err(zerr)?;

        let (state_tx, states) = watch::channel(None);
        let joints = config.joint_names.clone();
        let topic = config.joint_states_topic.clone();
        let joint_states = session
            .declare_subscriber(state_key)
            .callback(move |sample| {
                let payload = sample.payload().to_bytes();
                let message = match JointState::from_cdr(&payload) {
                    Ok(m) => m,
                    Err(e) => {
                        tracing::warn!(%topic, "dropped a joint state that does not decode: {e}");
                        return;
                    }
                };
                let sequence_number = sample
                    .attachment()
                    .and_then(|a| Attachment::decode(&a.to_bytes()).ok())
                    .map(|a| a.sequence_number);
                match to_arm_state(&message, &joints, sequence_number) {
                    Some(state) => {
                        state_tx.send_replace(Some(state));
                    }
                    None => tracing::debug!(
                        %topic,
                        names = ?message.name,
                        "joint state lacks a configured joint or its position"
                    ),
                }
            })
            .await
            .map_err(zerr)?;

        let (present_tx, controller_present) = watch::channel(false);
        let live = Arc::new(Mutex::new(HashSet::new()));
        let controller_tokens = session
            .liveliness()
            .declare_subscriber(keys::subscriptions_of(
                config.domain_id,
                &trajectory_topic,
                &JOINT_TRAJECTORY,
            ))
            .history(true)
            .callback(move |sample| {
                let mut live = live.lock();
                let key = sample.key_expr().as_str().to_string();
                match sample.kind() {
                    SampleKind::Put => live.insert(key),
                    SampleKind::Delete => live.remove(&key),
                };
                present_tx.send_replace(!live.is_empty());
            })
            .await
            .map_err(zerr)?;

        let gid = keys::gid(&publisher_token);
        let mut tokens = Vec::new();
        for key in [keys::node_token(&node), publisher_token, subscription_token] {
            let token = session
                .liveliness()
                .declare_token(key.clone())
                .await
                .map_err(zerr)?;
            tokens.push((key, token));
        }
        tracing::info!(
            node = %config.node_name,
            trajectory = %trajectory_key,
            "ROS 2 arm client up"
        );
        Ok(Self {
            session: session.clone(),
            config,
            trajectory_key,
            publisher,
            gid,
            sequence: AtomicI64::new(1),
            states,
            controller_present,
            _joint_states: joint_states,
            _controller_tokens: controller_tokens,
            tokens,
        })
    }

    /// The session the client is on.
    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    pub fn config(&self) -> &ArmConfig {
        &self.config
    }

    /// The key expression trajectories are put on.
    pub fn trajectory_key(&self) -> &str {
        &self.trajectory_key
    }

    /// The liveliness tokens this client holds: its node, its publisher, its subscription.
    pub fn liveliness_tokens(&self) -> impl Iterator<Item = &str> {
        self.tokens.iter().map(|(k, _)| k.as_str())
    }

    /// The newest joint state (None until the first arrives).
    pub fn states(&self) -> watch::Receiver<Option<ArmState>> {
        self.states.clone()
    }

    /// Whether some node (the controller) has a subscription on the trajectory topic.
    pub fn controller_present(&self) -> watch::Receiver<bool> {
        self.controller_present.clone()
    }

    /// The newest joint state if it is younger than [`ArmConfig::state_timeout`].
    pub fn latest(&self) -> Result<ArmState, ArmError> {
        match &*self.states.borrow() {
            Some(s) if s.received.elapsed() < self.config.state_timeout => Ok(s.clone()),
            Some(s) => Err(self.silent(s.received.elapsed())),
            None => Err(self.silent(self.config.state_timeout)),
        }
    }

    fn silent(&self, waited: Duration) -> ArmError {
        ArmError::NoJointStates {
            topic: self.config.joint_states_topic.clone(),
            waited,
        }
    }

    /// The next joint state to arrive after this call, or [`ArmError::NoJointStates`] when
    /// none does within `timeout`.
    pub async fn next_state(&self, timeout: Duration) -> Result<ArmState, ArmError> {
        let mut rx = self.states.clone();
        rx.borrow_and_update();
        match tokio::time::timeout(timeout, rx.changed()).await {
            Err(_) => Err(self.silent(timeout)),
            Ok(Err(_)) => Err(ArmError::Closed),
            Ok(Ok(())) => rx.borrow().clone().ok_or(ArmError::Closed),
        }
    }

    /// Waits until a joint state satisfies `done`. Fails with [`ArmError::NoJointStates`] as
    /// soon as the states stop for [`ArmConfig::state_timeout`], and with
    /// [`ArmError::NotReached`] when `deadline` passes first.
    pub async fn wait_until(
        &self,
        deadline: Duration,
        mut done: impl FnMut(&ArmState) -> bool,
    ) -> Result<ArmState, ArmError> {
        let end = Instant::now() + deadline;
        let mut last = Vec::new();
        loop {
            let left = end.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(ArmError::NotReached {
                    waited: deadline,
                    last,
                });
            }
            match self.next_state(left.min(self.config.state_timeout)).await {
                Ok(state) if done(&state) => return Ok(state),
                Ok(state) => last = state.positions,
                Err(ArmError::NoJointStates { .. }) if Instant::now() >= end => {
                    return Err(ArmError::NotReached {
                        waited: deadline,
                        last,
                    });
                }
                Err(e) => return Err(e),
            }
        }
    }

    /// Waits until every joint is within `tolerance` of `goal` (same units, configured order).
    pub async fn wait_at(
        &self,
        goal: &[f64],
        tolerance: f64,
        deadline: Duration,
    ) -> Result<ArmState, ArmError> {
        self.wait_until(deadline, |s| {
            s.positions
                .iter()
                .zip(goal)
                .all(|(p, g)| (p - g).abs() <= tolerance)
        })
        .await
    }

    /// Publishes a trajectory for the configured joints (header stamp 0: the controller starts
    /// it on arrival). Points are checked first: one value per joint in `positions` (and in
    /// `velocities`, `accelerations`, `effort` when given), finite, `time_from_start` strictly
    /// increasing. An empty `points` is refused: use [`Ros2Arm::stop`].
    pub async fn send(&self, points: Vec<JointTrajectoryPoint>) -> Result<(), ArmError> {
        self.check(&points)?;
        let message = JointTrajectory {
            header: Header::default(),
            joint_names: self.config.joint_names.clone(),
            points,
        };
        let attachment = Attachment {
            sequence_number: self.sequence.fetch_add(1, Ordering::Relaxed),
            source_timestamp: now_unix_ns(),
            source_gid: self.gid,
        };
        self.publisher
            .put(message.to_cdr())
            .attachment(attachment.encode())
            .await
            .map_err(zerr)
    }

    fn check(&self, points: &[JointTrajectoryPoint]) -> Result<(), ArmError> {
        let n = self.config.joint_names.len();
        let bad = |m: String| -> Result<(), ArmError> { Err(ArmError::InvalidTrajectory(m)) };
        if points.is_empty() {
            return bad("no points (to stop, use stop())".into());
        }
        let mut previous = -1.0;
        for (i, p) in points.iter().enumerate() {
            if p.positions.len() != n {
                return bad(format!(
                    "point {i} has {} positions for {n} joints",
                    p.positions.len()
                ));
            }
            for (what, values) in [
                ("velocities", &p.velocities),
                ("accelerations", &p.accelerations),
                ("effort", &p.effort),
            ] {
                if !values.is_empty() && values.len() != n {
                    return bad(format!(
                        "point {i} has {} {what} for {n} joints",
                        values.len()
                    ));
                }
            }
            let all = [&p.positions, &p.velocities, &p.accelerations, &p.effort];
            if all.iter().any(|v| v.iter().any(|x| !x.is_finite())) {
                return bad(format!("point {i} has a value that is not finite"));
            }
            let t = p.time_from_start.as_secs_f64();
            if t <= previous || p.time_from_start.sec < 0 {
                return bad(format!(
                    "point {i}: time_from_start {t:.3} s does not increase"
                ));
            }
            previous = t;
        }
        Ok(())
    }

    /// Moves to `positions` (configured order), arriving at rest after `duration`.
    pub async fn move_to(&self, positions: &[f64], duration: Duration) -> Result<(), ArmError> {
        self.send(vec![JointTrajectoryPoint {
            positions: positions.to_vec(),
            velocities: vec![0.0; positions.len()],
            time_from_start: duration.into(),
            ..Default::default()
        }])
        .await
    }

    /// Stops the arm where it was last measured: publishes one point there, at rest, after
    /// [`ArmConfig::stop_ramp`], and returns the positions it holds. Fails with
    /// [`ArmError::NoJointStates`] when there is no fresh joint state to hold.
    pub async fn stop(&self) -> Result<Vec<f64>, ArmError> {
        let hold = self.latest()?.positions;
        self.move_to(&hold, self.config.stop_ramp).await?;
        Ok(hold)
    }

    /// Undeclares the tokens, the subscription and the publisher.
    pub async fn close(self) {
        for (key, token) in self.tokens {
            if let Err(e) = token.undeclare().await {
                tracing::warn!(%key, "undeclaring a liveliness token: {e}");
            }
        }
        if let Err(e) = self.publisher.undeclare().await {
            tracing::warn!("undeclaring the trajectory publisher: {e}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn message() -> JointState {
        JointState {
            name: vec!["b".into(), "gripper".into(), "a".into()],
            position: vec![2.0, 9.0, 1.0],
            velocity: vec![0.2, 0.9, 0.1],
            ..Default::default()
        }
    }

    #[test]
    fn joint_states_are_reordered_to_the_config() {
        let joints = vec!["a".to_string(), "b".to_string()];
        let s = to_arm_state(&message(), &joints, Some(4)).unwrap();
        assert_eq!(s.positions, vec![1.0, 2.0]);
        assert_eq!(s.velocities, Some(vec![0.1, 0.2]));
        assert_eq!(s.sequence_number, Some(4));
        // No velocities in the message: positions still count.
        let mut m = message();
        m.velocity.clear();
        assert_eq!(to_arm_state(&m, &joints, None).unwrap().velocities, None);
        // A configured joint missing, or a position missing: not a state of this arm.
        let missing = vec!["a".to_string(), "c".to_string()];
        assert!(to_arm_state(&message(), &missing, None).is_none());
        m.position.truncate(1);
        assert!(to_arm_state(&m, &joints, None).is_none());
    }

    #[test]
    fn config_is_checked() {
        let ok = ArmConfig::new("joint_trajectory_controller", &["j1", "j2"]);
        ok.validate().unwrap();
        assert_eq!(
            ok.trajectory_topic(),
            "/joint_trajectory_controller/joint_trajectory"
        );
        let ns = ArmConfig::new("/ur/scaled_joint_trajectory_controller/", &["j1"]);
        assert_eq!(
            ns.trajectory_topic(),
            "/ur/scaled_joint_trajectory_controller/joint_trajectory"
        );
        let mut bad = ok.clone();
        bad.controller = "joint trajectory".into();
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("controller topic"), "{e}");
        let mut bad = ok.clone();
        bad.joint_names = vec!["j1".into(), "j1".into()];
        assert!(matches!(bad.validate(), Err(ArmError::Config(_))));
        let mut bad = ok;
        bad.joint_names.clear();
        assert!(matches!(bad.validate(), Err(ArmError::Config(_))));
    }
}
