//! Drives a ROS 2 arm that has a `joint_trajectory_controller`, speaking rmw_zenoh's wire
//! natively over Zenoh: the arm's ROS 2 stack (with `RMW_IMPLEMENTATION=rmw_zenoh_cpp`) sees
//! this client as an ordinary node with a publisher and a subscription.
//!
//! - [`cdr`]: the CDR bytes of `JointTrajectory` and `JointState`;
//! - [`keys`]: rmw_zenoh's key expressions, type hashes, liveliness tokens and attachment;
//! - [`arm`]: the async client on a `zenoh::Session`;
//! - [`view`] and [`view_msgs`]: the cell shown on the ROS 2 graph for RViz or Foxglove (`/tf`,
//!   the edge and the traced path, the images), and those messages' CDR bytes;
//! - [`session`]: that session's config for a real arm: client (through the arm's
//!   `rmw_zenohd`, from any host) or peer, with rmw_zenoh's environment variables.

pub mod arm;
pub mod cdr;
pub mod keys;
pub mod session;
pub mod view;
pub mod view_msgs;

pub use arm::{ArmConfig, ArmError, ArmState, Ros2Arm};
pub use keys::Distro;
