//! What a trace knows of its cell and never changes during it: the robot, where it stands, its
//! tool, its hand-eye, the trace settings and the stamp of what it sends. The tracer's steps read it beside
//! the [`crate::link::CellLink`] they talk through; it has no I/O and imports nothing of the
//! tracer.

use crate::uncertainty::HandEye;
use edgetrace_bus::Header;
use edgetrace_planning::plan::{ToolGeometry, TraceSettings};
use edgetrace_robot::base::BaseSettings;
use edgetrace_robot::robot::RobotModel;
use nalgebra::Isometry3;

/// A cell as its traces see it.
pub struct TraceContext {
    pub robot: RobotModel,
    pub settings: TraceSettings,
    /// The `[base]` section of a mobile cell.
    pub base: Option<BaseSettings>,
    pub t_world_base: Isometry3<f64>,
    pub t_flange_tool: Isometry3<f64>,
    /// The hand-eye in use and the calibration on record: what a job's estimate of its own
    /// error starts from.
    pub hand_eye: HandEye,
    /// Stamps progress, results and base commands.
    pub header: Header,
}

impl TraceContext {
    /// The tool as the planner sees it: the observation pose's orientation, at the stand-off.
    pub fn geometry(&self) -> ToolGeometry<'_> {
        ToolGeometry {
            robot: &self.robot,
            t_flange_tool: self.t_flange_tool,
            tool_rotation: self.settings.observation_tool_pose.isometry().rotation,
            standoff_m: self.settings.standoff_m,
        }
    }
}
