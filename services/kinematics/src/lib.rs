//! The kinematics service of a cell, on the robot models of `edgetrace-robot`: edge-path
//! geometry ([`path`]), the edge seen so far, fused across observations
//! ([`edge_map`]), motion planning along an edge ([`plan`]),
//! a smooth, rate-limited tool axis along it ([`tool_axis`]),
//! time-parameterised trajectories within velocity and acceleration limits ([`trajectory`]),
//! a mobile base's moves and the re-acquisition of the edge after one ([`mobile`]), a trace
//! limited to a region of the edge ([`region`]) — all pure logic — and the cell's trace loop on the bus ([`service`]),
//! whose frame-to-command latency [`latency`] records from outside.
//!
//! All lengths are metres, all angles radians, all poses `T_<to>_<from>` isometries.

pub mod edge_map;
pub mod latency;
pub mod mobile;
pub mod path;
pub mod plan;
pub mod region;
pub mod service;
pub mod tool_axis;
pub mod trajectory;
