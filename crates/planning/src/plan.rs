//! Planning the tool's motion along an edge: a tool pose for each edge point (at the stand-off,
//! the tool axis along the surface normal where one is known, else keeping the tool orientation
//! of the observation pose), the paper's eq. 1 reach check and
//! inverse kinematics for each (the timing is [`crate::edge_trajectory`]'s). Pure logic: no bus, no
//! clock.

use crate::tool_axis::Turning;
use edgetrace_robot::ik::{self, IkOptions};
use edgetrace_robot::reach::check_reach;
use edgetrace_robot::robot::RobotModel;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use serde::Deserialize;
use thiserror::Error;

/// The `[trace]` section of the cell file.
#[derive(Debug, Clone, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TraceSettings {
    /// Distance from the tool point back from the edge along the tool axis, metres.
    pub standoff_m: f64,
    /// Tool speed along the edge, m/s (default 20 mm/s).
    pub tool_speed_m_s: f64,
    /// Spacing of trajectory waypoints along the edge, metres.
    pub waypoint_spacing_m: f64,
    /// Longest stretch traced before the edge is observed again, metres.
    pub segment_length_m: f64,
    /// When the edge runs out of view, stop this far short of where it leaves the image, metres.
    pub view_margin_m: f64,
    /// Fraction of each joint's speed limit used for moves between poses.
    pub joint_speed_fraction: f64,
    /// Where the tool goes to look for the edge: T_base_tool, translation (m) and rpy (rad).
    pub observation_tool_pose: edgetrace_cell::Transform,
    /// An observation must contain the tool's current edge point within this distance, metres.
    pub max_relocation_m: f64,
    /// Give up after this many segments (a guard against an edge that never ends).
    pub max_segments: u32,
    /// What the tool axis follows along the edge: `"normal"` (the surface normal observed
    /// there, the default) or `"fixed"` (the observation pose's orientation throughout).
    pub tool_axis: ToolAxis,
    /// Following the normal, the tool axis turns at most this far from the fixed orientation,
    /// degrees (a small arm's reach and wrist limits allow little more), in [0, 90).
    pub max_tilt_deg: f64,
    /// Following the normal, the tool axis is averaged over this length of path, metres (the
    /// fused normals' noise from one waypoint to the next would jerk the wrist), >= 0.
    pub normal_window_m: f64,
    /// The tool axis turns at most this far per metre of path, degrees per metre, > 0.
    pub max_turn_deg_per_m: f64,
    /// A watched service of the cell (camera, detector, arm-driver) whose liveliness token has
    /// been gone this long, the bus confirming it, ends the job with the arm stopped; a link
    /// that drops and comes back sooner is no loss. Seconds, >= 0.
    pub service_lost_after_s: f64,
}

/// What the tool axis follows while tracing (`[trace] tool_axis`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ToolAxis {
    /// Along the surface normal where the detector estimated one, else fixed.
    Normal,
    /// The fixed orientation of [`TraceSettings::observation_tool_pose`].
    Fixed,
}

impl Default for TraceSettings {
    fn default() -> Self {
        Self {
            standoff_m: 0.10,
            tool_speed_m_s: 0.02,
            waypoint_spacing_m: 0.005,
            segment_length_m: 0.12,
            view_margin_m: 0.03,
            joint_speed_fraction: 0.8,
            observation_tool_pose: edgetrace_cell::Transform {
                xyz: [0.40, 0.15, 0.22],
                rpy: [0.0, std::f64::consts::FRAC_PI_2, 0.0],
            },
            max_relocation_m: 0.02,
            max_segments: 100,
            tool_axis: ToolAxis::Normal,
            max_tilt_deg: 10.0,
            normal_window_m: 0.05,
            max_turn_deg_per_m: 30.0,
            service_lost_after_s: 0.1,
        }
    }
}

impl TraceSettings {
    /// The normal the tool axis is to follow (see [`ToolGeometry::solve_along`]), given the one
    /// `observed` and the fixed tool axis: none when `tool_axis` is fixed, else the observed
    /// normal, turned back until the tool axis is within `max_tilt_deg` of the fixed one (the
    /// turn is continuous in the normal, so a smooth normal gives a smooth tool axis). A normal
    /// facing away from the tool is left as it is, for the planner to refuse.
    pub fn tool_normal(
        &self,
        observed: Option<Vector3<f64>>,
        fixed_axis: &Vector3<f64>,
    ) -> Option<Vector3<f64>> {
        let n = observed.filter(|_| self.tool_axis == ToolAxis::Normal)?;
        let wanted = -n;
        let tilt = fixed_axis.angle(&wanted);
        let max_tilt = self.max_tilt_deg.to_radians();
        if tilt <= max_tilt || tilt >= std::f64::consts::FRAC_PI_2 {
            return Some(n);
        }
        let about = fixed_axis.cross(&wanted).try_normalize(1e-12)?;
        let axis = UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_unchecked(about), max_tilt)
            * fixed_axis;
        Some(-axis)
    }

    /// How the tool axis may turn along the path.
    pub fn turning(&self) -> Turning {
        Turning {
            window_m: self.normal_window_m,
            max_turn_rad_per_m: self.max_turn_deg_per_m.to_radians(),
            max_tilt_rad: self.max_tilt_deg.to_radians(),
        }
    }

    /// Checks every field is usable, naming the first that is not.
    pub fn validate(&self) -> Result<(), TraceSettingsError> {
        let positive = [
            ("standoff_m", self.standoff_m),
            ("tool_speed_m_s", self.tool_speed_m_s),
            ("waypoint_spacing_m", self.waypoint_spacing_m),
            ("segment_length_m", self.segment_length_m),
            ("max_relocation_m", self.max_relocation_m),
            ("max_turn_deg_per_m", self.max_turn_deg_per_m),
        ];
        for (field, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(TraceSettingsError::NotPositive { field, value });
            }
        }
        let non_negative = [
            ("view_margin_m", self.view_margin_m),
            ("normal_window_m", self.normal_window_m),
            ("service_lost_after_s", self.service_lost_after_s),
        ];
        for (field, value) in non_negative {
            if !(value.is_finite() && value >= 0.0) {
                return Err(TraceSettingsError::Negative { field, value });
            }
        }
        if !(self.max_tilt_deg >= 0.0 && self.max_tilt_deg < 90.0) {
            return Err(TraceSettingsError::OutOfRange {
                field: "max_tilt_deg",
                range: "[0, 90)",
                value: self.max_tilt_deg,
            });
        }
        if !(self.joint_speed_fraction > 0.0 && self.joint_speed_fraction <= 1.0) {
            return Err(TraceSettingsError::OutOfRange {
                field: "joint_speed_fraction",
                range: "(0, 1]",
                value: self.joint_speed_fraction,
            });
        }
        Ok(())
    }
}

/// A `[trace]` field out of its range, named with the value it has.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum TraceSettingsError {
    #[error("[trace] {field} must be > 0, got {value}")]
    NotPositive { field: &'static str, value: f64 },
    #[error("[trace] {field} must be >= 0, got {value}")]
    Negative { field: &'static str, value: f64 },
    #[error("[trace] {field} must be in {range}, got {value}")]
    OutOfRange {
        field: &'static str,
        range: &'static str,
        value: f64,
    },
}

#[derive(Debug, Error, Clone, PartialEq)]
pub enum PlanError {
    #[error(
        "edge point ({:.3}, {:.3}, {:.3}) m is out of reach: the flange would be {distance_m:.3} m from the shoulder, the arm reaches {reach_m:.3} m",
        point.x, point.y, point.z
    )]
    OutOfReach {
        point: Point3<f64>,
        distance_m: f64,
        reach_m: f64,
    },
    #[error("no joint solution for edge point ({:.3}, {:.3}, {:.3}) m: {reason}", point.x, point.y, point.z)]
    NoSolution { point: Point3<f64>, reason: String },
    #[error("the segment to plan has no points")]
    EmptyPath,
}

/// A surface normal the tool cannot be turned to: it faces away from the tool.
#[derive(Debug, Error, Clone, PartialEq)]
#[error(
    "the surface normal ({:.3}, {:.3}, {:.3}) faces away from the tool",
    normal.x, normal.y, normal.z
)]
pub struct NormalFacesAway {
    /// The normal (unit, base frame).
    pub normal: Vector3<f64>,
}

/// What one cell needs to turn edge points into joint motion.
pub struct ToolGeometry<'a> {
    pub robot: &'a RobotModel,
    /// T_flange_tool: the tool point; the tool axis is its +z, pointing at the surface.
    pub t_flange_tool: Isometry3<f64>,
    /// The tool's orientation in base frame while tracing where no surface normal is known,
    /// and the reference the tool turns from to meet a normal.
    pub tool_rotation: UnitQuaternion<f64>,
    pub standoff_m: f64,
}

impl ToolGeometry<'_> {
    /// The tool orientation for an edge point with surface `normal` (unit, base frame, pointing
    /// out of the material): the tool axis along `-normal`, reached from [`Self::tool_rotation`]
    /// by the smallest rotation, so the tool's roll about its axis follows the fixed
    /// orientation and changes smoothly along an edge. Without a normal (or with a zero or
    /// non-finite one), the fixed orientation.
    ///
    /// A normal facing away from the tool (more than 90° from `-z` of the fixed orientation)
    /// would put the tool behind the surface: an error.
    pub fn tool_rotation_for(
        &self,
        normal: Option<&Vector3<f64>>,
    ) -> Result<UnitQuaternion<f64>, NormalFacesAway> {
        let Some(n) = normal
            .filter(|n| n.iter().all(|v| v.is_finite()))
            .and_then(|n| n.try_normalize(1e-9))
        else {
            return Ok(self.tool_rotation);
        };
        let fixed_axis = self.tool_rotation * Vector3::z();
        let axis = -n;
        if axis.dot(&fixed_axis) <= 0.0 {
            return Err(NormalFacesAway { normal: n });
        }
        let turn = UnitQuaternion::rotation_between(&fixed_axis, &axis)
            .unwrap_or_else(UnitQuaternion::identity);
        Ok(turn * self.tool_rotation)
    }

    /// T_base_flange that puts the tool `standoff_m` short of `edge_point` along a tool axis
    /// with orientation `tool_rotation`.
    pub fn flange_target_along(
        &self,
        edge_point: &Point3<f64>,
        tool_rotation: UnitQuaternion<f64>,
    ) -> Isometry3<f64> {
        let axis = tool_rotation * Vector3::z();
        let tool_point = edge_point - axis * self.standoff_m;
        let t_base_tool =
            Isometry3::from_parts(Translation3::from(tool_point.coords), tool_rotation);
        t_base_tool * self.t_flange_tool.inverse()
    }

    /// T_base_flange that puts the tool `standoff_m` short of `edge_point` along the fixed
    /// tool axis.
    pub fn flange_target(&self, edge_point: &Point3<f64>) -> Isometry3<f64> {
        self.flange_target_along(edge_point, self.tool_rotation)
    }

    /// The edge point the tool points at with joints `q`: tool point plus the stand-off along its axis.
    pub fn edge_point_at(&self, q: &[f64]) -> Option<Point3<f64>> {
        let t_base_tool = self.robot.forward(q).ok()? * self.t_flange_tool;
        let axis = t_base_tool.rotation * Vector3::z();
        Some(Point3::from(t_base_tool.translation.vector) + axis * self.standoff_m)
    }

    /// Reach check (eq. 1) then IK for one edge point, the tool along the fixed axis.
    pub fn solve(&self, edge_point: &Point3<f64>, seed: &[f64]) -> Result<Vec<f64>, PlanError> {
        self.solve_along(edge_point, None, seed)
    }

    /// Reach check (eq. 1) then IK for one edge point, the tool axis along `-normal` when a
    /// normal is given (see [`Self::tool_rotation_for`]), seeded with `seed` (the previous
    /// point's joints: the solution nearest it is taken, so the wrist does not flip).
    pub fn solve_along(
        &self,
        edge_point: &Point3<f64>,
        normal: Option<&Vector3<f64>>,
        seed: &[f64],
    ) -> Result<Vec<f64>, PlanError> {
        let rotation = self
            .tool_rotation_for(normal)
            .map_err(|e| PlanError::NoSolution {
                point: *edge_point,
                reason: e.to_string(),
            })?;
        let target = self.flange_target_along(edge_point, rotation);
        check_reach(self.robot, &Point3::from(target.translation.vector)).map_err(|e| match e {
            edgetrace_robot::reach::ReachError::OutOfReach {
                distance_m,
                reach_m,
            } => PlanError::OutOfReach {
                point: *edge_point,
                distance_m,
                reach_m,
            },
        })?;
        ik::solve(self.robot, &target, seed, &IkOptions::default()).map_err(|e| {
            PlanError::NoSolution {
                point: *edge_point,
                reason: e.to_string(),
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use edgetrace_robot::robot::RobotModel;

    fn geometry(robot: &RobotModel) -> ToolGeometry<'_> {
        let settings = TraceSettings::default();
        ToolGeometry {
            robot,
            t_flange_tool: Isometry3::translation(0.0, 0.0, 0.10),
            tool_rotation: settings.observation_tool_pose.isometry().rotation,
            standoff_m: settings.standoff_m,
        }
    }

    /// A curved edge on a vertical cylinder of radius 0.3 m facing the robot (normals
    /// horizontal, turning through ±0.4 rad), 5 mm apart, rising 50 mm per radian.
    fn cylinder_edge(centre_x: f64, z: f64) -> Vec<(Point3<f64>, Vector3<f64>)> {
        let (radius, n) = (0.3, 48);
        (0..=n)
            .map(|i| {
                let t = -0.4 + 0.8 * f64::from(i) / f64::from(n);
                let normal = Vector3::new(-t.cos(), t.sin(), 0.0);
                let p = Point3::new(centre_x, 0.0, z + 0.05 * t) + normal * radius;
                (p, normal)
            })
            .collect()
    }

    /// Solves every point of `edge` seeded with the previous solution and checks the tool
    /// pose and that no joint jumps (a wrist flip moves a joint by about π).
    fn assert_continuous_along(g: &ToolGeometry, edge: &[(Point3<f64>, Vector3<f64>)]) {
        let mut previous = g.robot.home();
        let mut largest_step: f64 = 0.0;
        for (i, (p, n)) in edge.iter().enumerate() {
            let q = g
                .solve_along(p, Some(n), &previous)
                .unwrap_or_else(|e| panic!("point {i}: {e}"));
            assert!(g.robot.limit_violation(&q).is_none());
            let t_base_tool = g.robot.forward(&q).unwrap() * g.t_flange_tool;
            let axis = t_base_tool.rotation * Vector3::z();
            assert!(
                axis.angle(&-n) < 2e-4,
                "point {i}: tool axis {axis} vs normal {n}"
            );
            let reached = g.edge_point_at(&q).unwrap();
            assert!((reached - p).norm() < 3e-5, "point {i}: {reached} vs {p}");
            if i > 0 {
                largest_step =
                    largest_step.max(edgetrace_robot::ik::max_joint_change(&q, &previous));
            }
            previous = q;
        }
        // 5 mm and under 1° of normal per point: a few degrees of any joint at most.
        assert!(
            largest_step < 0.1,
            "a joint moved {largest_step} rad between points"
        );
    }

    #[test]
    fn the_tool_follows_the_normal_along_a_curved_edge_without_a_wrist_flip() {
        let mover6 = RobotModel::mover6();
        assert_continuous_along(&geometry(&mover6), &cylinder_edge(0.80, 0.22));
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/robots/ur5e.urdf");
        let ur5e = edgetrace_robot::urdf::load(&path).unwrap();
        assert_continuous_along(&geometry(&ur5e), &cylinder_edge(0.95, 0.30));
    }

    #[test]
    fn without_a_normal_the_tool_keeps_its_orientation_and_a_reversed_normal_is_refused() {
        let robot = RobotModel::mover6();
        let g = geometry(&robot);
        assert_eq!(g.tool_rotation_for(None).unwrap(), g.tool_rotation);
        assert_eq!(
            g.tool_rotation_for(Some(&Vector3::zeros())).unwrap(),
            g.tool_rotation
        );
        assert_eq!(
            g.tool_rotation_for(Some(&Vector3::new(f64::NAN, 0.0, 0.0)))
                .unwrap(),
            g.tool_rotation
        );
        // The fixed tool looks along +x; a surface facing -x turns it not at all.
        let facing = g.tool_rotation_for(Some(&-Vector3::x())).unwrap();
        assert!(facing.angle_to(&g.tool_rotation) < 1e-12);
        let p = Point3::new(0.5, 0.0, 0.22);
        let away = g.solve_along(&p, Some(&Vector3::x()), &robot.home());
        assert!(
            matches!(&away, Err(PlanError::NoSolution { reason, .. }) if reason.contains("faces away")),
            "{away:?}"
        );
    }

    #[test]
    fn tool_axis_is_normal_by_default_fixed_on_request_and_nothing_else() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cell.toml");
        let parse = |lines: &str| {
            std::fs::write(&path, format!("[trace]\n{lines}\n")).unwrap();
            edgetrace_cell::section::<TraceSettings>(&path, "trace")
        };
        let fixed_axis = Vector3::x();
        // 5° off the fixed axis: followed as it is; 30° off: turned back to the 10° default.
        let slight = -Vector3::new(1.0, 5f64.to_radians().tan(), 0.0).normalize();
        let steep = -Vector3::new(1.0, 0.0, 30f64.to_radians().tan()).normalize();
        let normal = parse("").unwrap();
        assert_eq!(normal.tool_axis, ToolAxis::Normal);
        assert_eq!(normal.tool_normal(Some(slight), &fixed_axis), Some(slight));
        assert_eq!(normal.tool_normal(None, &fixed_axis), None);
        let capped = normal.tool_normal(Some(steep), &fixed_axis).unwrap();
        assert!(((-capped).angle(&fixed_axis).to_degrees() - 10.0).abs() < 1e-9);
        assert!(
            capped.y.abs() < 1e-12 && capped.z < 0.0,
            "turned towards it: {capped}"
        );
        let fixed = parse("tool_axis = \"fixed\"").unwrap();
        assert_eq!(fixed.tool_axis, ToolAxis::Fixed);
        assert_eq!(fixed.tool_normal(Some(slight), &fixed_axis), None);
        let err = format!("{:#}", parse("tool_axis = \"tilted\"").unwrap_err());
        assert!(
            err.contains("tilted") && err.contains("normal") && err.contains("fixed"),
            "{err}"
        );
        let wide = parse("max_tilt_deg = 90").unwrap().validate().unwrap_err();
        assert!(wide.to_string().contains("max_tilt_deg"), "{wide}");
        let turning = parse("normal_window_m = 0.08\nmax_turn_deg_per_m = 45")
            .unwrap()
            .turning();
        assert_eq!(turning.window_m, 0.08);
        assert!((turning.max_turn_rad_per_m - 45f64.to_radians()).abs() < 1e-12);
        for (line, name) in [
            ("max_turn_deg_per_m = 0", "max_turn_deg_per_m"),
            ("max_turn_deg_per_m = -5", "max_turn_deg_per_m"),
            ("normal_window_m = -0.01", "normal_window_m"),
        ] {
            let err = parse(line).unwrap().validate().unwrap_err().to_string();
            assert!(
                err.contains(name) && err.contains("must be"),
                "{line}: {err}"
            );
        }
    }
}
