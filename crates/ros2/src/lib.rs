//! Drives a ROS 2 arm that has a `joint_trajectory_controller`, speaking rmw_zenoh's wire
//! natively over Zenoh: the arm's ROS 2 stack (with `RMW_IMPLEMENTATION=rmw_zenoh_cpp`) sees
//! this client as an ordinary node with a publisher and a subscription.
//!
//! - [`cdr`]: the CDR bytes of `JointTrajectory` and `JointState`;
//! - [`keys`]: rmw_zenoh's key expressions, type hashes, liveliness tokens and attachment;
//! - [`arm`]: the async client on a `zenoh::Session`.
//!
//! The session is the caller's: for a real arm, a peer that connects to the arm's
//! `rmw_zenohd` router (`tcp/<host>:7447` by default) with gossip scouting on, as rmw_zenoh's
//! own peers do ([`arm::peer_config`] is that configuration).

pub mod arm;
pub mod cdr;
pub mod keys;

pub use arm::{ArmConfig, ArmError, ArmState, Ros2Arm};
pub use keys::Distro;
