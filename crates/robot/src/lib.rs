//! The arm as geometry: serial-chain models ([`robot`], built in or loaded from a URDF by
//! [`urdf`]), damped-least-squares inverse kinematics ([`ik`]) and the paper's reachability check
//! ([`reach`]). Pure logic, shared by the tracer, the arm-driver and calibration.
//!
//! All lengths are metres, all angles radians, all poses `T_<to>_<from>` isometries.

pub mod ik;
pub mod reach;
pub mod robot;
pub mod urdf;

pub use robot::{RobotModel, RobotSource};
