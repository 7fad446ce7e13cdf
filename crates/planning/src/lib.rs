//! Trace planning, all pure logic (no bus, no clock), for the tracer in the kinematics service:
//! edge-path geometry ([`path`]), the edge seen so far, fused across observations
//! ([`edge_map`]), tool poses and inverse kinematics along an edge and the `[trace]` settings
//! ([`plan`]), a smooth, rate-limited tool axis ([`tool_axis`]), the tool along an edge timed
//! within every joint's limits ([`edge_trajectory`]), a trace limited to a region of the edge
//! ([`region`]), the fastest a traced path could have been traced ([`speed_bound`]), and
//! where to drive a mobile base and how to re-acquire the edge after a move ([`mobile`]). Joint trajectories and their limit check are `edgetrace_robot::trajectory`'s.
//!
//! All lengths are metres, all angles radians, all poses `T_<to>_<from>` isometries.

pub mod edge_map;
pub mod edge_trajectory;
pub mod mobile;
pub mod path;
pub mod plan;
pub mod region;
pub mod speed_bound;
pub mod tool_axis;
