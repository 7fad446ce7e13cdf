//! A trace limited to a region: the part of the edge a fleet job gave this cell, from a start
//! point to an end point (the gateway sends them in world frame; the trace loop brings them into
//! the arm's base frame). The seen edge is turned to run from start to end, the stretch before
//! the start is dropped while nothing has been traced yet, and the stretch past the end is cut
//! off, so the trace begins where its part begins and ends where its part ends. Also what the
//! cell tells the fleet of its reach.

use edgetrace_robot::robot::RobotModel;
use nalgebra::{Isometry3, Point3, Vector3};

/// A part of the edge, in the frame the points it cuts are in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Region {
    pub start: Point3<f64>,
    pub end: Point3<f64>,
}

/// A seen edge cut to a region.
#[derive(Debug, Clone, PartialEq)]
pub struct Clipped {
    pub points: Vec<Point3<f64>>,
    /// The region's end lies within the seen edge: the trace ends there.
    pub ends_here: bool,
}

impl Region {
    /// The region in another frame: `t` maps this frame's points into it.
    pub fn transformed(&self, t: &Isometry3<f64>) -> Self {
        Self {
            start: t * self.start,
            end: t * self.end,
        }
    }

    fn along(&self) -> Option<(Vector3<f64>, f64)> {
        let d = self.end - self.start;
        let length = d.norm();
        (length > 1e-9).then(|| (d / length, length))
    }

    /// Cuts `seen` (an ordered polyline) to the region. `from_start`: drop what lies before the
    /// region's start (the trace has not begun); otherwise only the end is cut. The cut points are
    /// interpolated where the edge crosses the planes through start and end square to the region.
    pub fn clip(&self, seen: &[Point3<f64>], from_start: bool) -> Clipped {
        let Some((u, length)) = self.along() else {
            return Clipped {
                points: seen.to_vec(),
                ends_here: false,
            };
        };
        let s = |p: &Point3<f64>| (p - self.start).dot(&u);
        let mut points = seen.to_vec();
        if points.len() >= 2 && s(&points[points.len() - 1]) < s(&points[0]) {
            points.reverse();
        }
        let lo = if from_start { 0.0 } else { f64::NEG_INFINITY };
        let mut out = Vec::with_capacity(points.len());
        let mut ends_here = false;
        for (i, p) in points.iter().enumerate() {
            let sp = s(p);
            if i > 0 {
                let q = &points[i - 1];
                let sq = s(q);
                // Entering the region across its start: begin at the crossing.
                if sq < lo && sp >= lo {
                    out.push(q + (p - q) * ((lo - sq) / (sp - sq)));
                }
                // Leaving it across its end: end at the crossing.
                if sq <= length && sp > length {
                    if sq >= lo {
                        out.push(q + (p - q) * ((length - sq) / (sp - sq)));
                    }
                    ends_here = true;
                    break;
                }
            }
            if sp > length {
                ends_here = true;
                break;
            }
            if sp >= lo {
                out.push(*p);
            }
        }
        out.dedup_by(|a, b| (*a - *b).norm() < 1e-9);
        Clipped {
            points: out,
            ends_here,
        }
    }
}

/// The sphere edge points must lie in for the arm to trace them, base frame: the flange must be
/// within the arm's reach of its shoulder, and while tracing it stands back from the edge point
/// by the tool's length plus the stand-off against the tool axis (`tool_axis`, base frame, the
/// direction the tool points at the observation pose). So the sphere is the shoulder's reach
/// moved along the tool axis by that distance.
pub fn edge_reach(
    robot: &RobotModel,
    t_flange_tool: &Isometry3<f64>,
    standoff_m: f64,
    tool_axis: &Vector3<f64>,
) -> (Point3<f64>, f64) {
    let back = t_flange_tool.translation.vector.norm() + standoff_m;
    (
        robot.shoulder() + tool_axis.normalize() * back,
        robot.max_reach(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(from: f64, to: f64) -> Vec<Point3<f64>> {
        (0..=100)
            .map(|i| Point3::new(from + (to - from) * i as f64 / 100.0, 0.01, 0.0))
            .collect()
    }

    const REGION: Region = Region {
        start: Point3::new(0.2, 0.0, 0.0),
        end: Point3::new(0.6, 0.0, 0.0),
    };

    #[test]
    fn the_trace_begins_at_the_start_and_ends_at_the_end() {
        let c = REGION.clip(&line(0.0, 1.0), true);
        assert!(c.ends_here);
        assert!((c.points[0] - Point3::new(0.2, 0.01, 0.0)).norm() < 1e-12);
        assert!((c.points.last().unwrap() - Point3::new(0.6, 0.01, 0.0)).norm() < 1e-12);
        assert!(
            c.points
                .iter()
                .all(|p| p.x >= 0.2 - 1e-12 && p.x <= 0.6 + 1e-12)
        );
    }

    #[test]
    fn an_edge_seen_the_other_way_is_turned_towards_the_end() {
        let c = REGION.clip(&line(1.0, 0.0), true);
        assert!(c.points.windows(2).all(|w| w[1].x > w[0].x));
        assert!((c.points[0].x - 0.2).abs() < 1e-12 && c.ends_here);
    }

    #[test]
    fn once_begun_only_the_end_is_cut_and_an_edge_short_of_it_runs_on() {
        let c = REGION.clip(&line(0.0, 0.5), false);
        assert!((c.points[0].x - 0.0).abs() < 1e-12);
        assert!(!c.ends_here);
        assert_eq!(c.points.len(), 101);
        // Past the end already: nothing left to trace, and the trace ends.
        let c = REGION.clip(&line(0.7, 0.9), false);
        assert!(c.points.is_empty() && c.ends_here);
    }

    #[test]
    fn a_degenerate_region_leaves_the_edge_as_it_is() {
        let region = Region {
            start: REGION.start,
            end: REGION.start,
        };
        assert_eq!(region.clip(&line(0.0, 1.0), true).points, line(0.0, 1.0));
    }

    #[test]
    fn edge_points_in_the_reach_sphere_are_reachable_and_those_past_it_are_not() {
        // The Mover6 tracing along +x with a 0.1 m tool at 0.1 m stand-off: an edge point in the
        // sphere puts the flange within reach of the shoulder (eq. 1), one past it does not.
        let robot = RobotModel::mover6();
        let tool = Isometry3::translation(0.0, 0.0, 0.10);
        let axis = Vector3::x();
        let (centre, radius) = edge_reach(&robot, &tool, 0.10, &axis);
        let flange_for = |edge: Point3<f64>| edge - axis * 0.20;
        let inside = centre + Vector3::new(0.2, 0.3, 0.1).normalize() * (radius - 1e-3);
        let outside = centre + Vector3::new(0.2, 0.3, 0.1).normalize() * (radius + 1e-3);
        assert!(edgetrace_robot::reach::check_reach(&robot, &flange_for(inside)).is_ok());
        assert!(edgetrace_robot::reach::check_reach(&robot, &flange_for(outside)).is_err());
    }
}
