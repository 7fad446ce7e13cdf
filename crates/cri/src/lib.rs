//! A driver for arms run by igus Robot Control (the CPR Mover6 among them) over CRI, the
//! controller's ASCII protocol on TCP: [`protocol`] is the wire format (logic only),
//! [`control`] the trajectory-following law (pure functions), [`client`] the async client that
//! connects, readies the robot, follows joint trajectories by velocity jogging and stops.
//!
//! Firmware features relied on: CRI V17 framing and counters, `CMD Connect|Reset|Enable|
//! MotionTypeJoint|Move Stop` answered by `CMDACK`/`CMDERROR`, `ALIVEJOG` velocity jogging in
//! joint mode with the controller's jog watchdog, and STATUS with `MODE`, `POSJOINTCURRENT`,
//! `ESTOP`, `ERROR`, `KINSTATE` and `OVERRIDE`. `Move Joint` can be built but is not used to
//! follow trajectories: iRC_ROS found streaming joint goals unreliable and firmware dependent.

pub mod client;
pub mod control;
pub mod protocol;

pub use client::{CriClient, CriConfig, CriError, FollowReport, Link, Reference, RobotStatus};
pub use protocol::DEFAULT_PORT;
