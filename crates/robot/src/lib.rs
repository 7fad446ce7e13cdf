//! The arm as geometry and motion: serial-chain models ([`robot`]; built in or loaded from a
//! URDF by [`urdf`], as a cell names it: [`source`]), damped-least-squares inverse kinematics
//! ([`ik`]), the paper's reachability check ([`reach`]), time-parameterised joint trajectories
//! and their limit check ([`trajectory`]), the fastest timing of a path within the joints'
//! limits ([`path_timing`]), and a mobile base's settings and planar poses ([`base`]). Pure
//! logic, shared by the tracer, the arm-driver and calibration.
//!
//! All lengths are metres, all angles radians, all poses `T_<to>_<from>` isometries.

pub mod base;
pub mod ik;
pub mod path_timing;
pub mod reach;
pub mod robot;
pub mod source;
pub mod trajectory;
pub mod urdf;

pub use robot::RobotModel;
pub use source::RobotSource;
