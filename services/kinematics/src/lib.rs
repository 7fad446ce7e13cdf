//! Robot kinematics for edgetrace cells: URDF-style serial-chain models
//! ([`robot`]), damped-least-squares inverse kinematics ([`ik`]) and the
//! paper's reachability check ([`reach`]).
//!
//! All lengths are metres, all angles radians, all poses `T_<to>_<from>`
//! isometries; nothing here does I/O.

pub mod ik;
pub mod reach;
pub mod robot;
