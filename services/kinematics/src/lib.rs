//! The kinematics service: the cell's tracer. A job's trace, start to end, is [`tracer`]; it
//! plans with `edgetrace-planning` (pure logic) and talks to the cell through one seam,
//! [`link::CellLink`], so its loop is unit-tested against a scripted in-process cell.
//!
//! - [`service`]: the wiring: the cell file read once, the link on the bus, the queryables,
//!   shutdown; [`job`]: accepting, supervising, cancelling and ending jobs; [`status`]: what
//!   `trace/status` answers; [`liveness`]: the cell's services watched while a job runs.
//! - [`tracer`]: a trace as its phases; [`motion`]: the arm link (a trajectory followed to its
//!   end); [`splice`]: continuations spliced on while the tool moves; [`base_moves`]: a mobile
//!   base's moves and re-acquiring the edge; [`observe`]: waiting for the detector's edge;
//!   [`progress`]: what a trace accumulates and reports; [`error`]: why a trace fails;
//!   [`context`]: what a trace knows of its cell. They import downwards only: tracer → base
//!   moves → motion → splice → observe, progress → context, link, error.
//! - [`latency`]: the frame-to-command latency, recorded from outside; [`ros2_view`]: the edge
//!   and the traced path on a ROS 2 graph (`[ros2] publish`), from the bus as any reader.
//!
//! All lengths are metres, all angles radians, all poses `T_<to>_<from>` isometries.

pub mod base_moves;
pub mod context;
pub mod error;
pub mod job;
pub mod latency;
pub mod link;
pub mod liveness;
pub mod motion;
pub mod observe;
pub mod progress;
pub mod ros2_view;
#[cfg(test)]
mod scripted;
pub mod service;
pub mod splice;
pub mod status;
pub mod tracer;
pub mod uncertainty;
