//! Base moves seen from the trace: where to drive a mobile base when the edge leaves the arm's
//! reach, and re-acquiring the edge after a move: registering the fresh observation to the
//! already traced end, which corrects the odometry's drift. Pure logic: no bus, no clock.

use edgetrace_robot::base::Pose2;
use nalgebra::{Isometry3, Matrix2, Matrix3, Point3, Translation3, Vector2, Vector3};

/// The odometry goal that brings `left_off` (an edge point in the arm's base frame now) to
/// `anchor` (x, y in the base frame after the move), keeping the heading.
pub fn base_goal(odometry: &Pose2, left_off: &Point3<f64>, anchor: [f64; 2]) -> Pose2 {
    let (s, c) = odometry.theta.sin_cos();
    let world = |x: f64, y: f64| (c * x - s * y, s * x + c * y);
    let (px, py) = world(left_off.x, left_off.y);
    let (ax, ay) = world(anchor[0], anchor[1]);
    Pose2 {
        x: odometry.x + px - ax,
        y: odometry.y + py - ay,
        theta: odometry.theta,
    }
}

/// Observed points farther than this from the traced edge are not matched, metres.
const MATCH_DISTANCE_M: f64 = 0.015;
/// Fewest matched points for a registration.
const MIN_MATCHES: usize = 10;
/// Iterations of matching and solving.
const ITERATIONS: usize = 12;
/// Ridge on the correction, so a direction the edge cannot constrain (along a straight edge)
/// keeps the odometry's estimate: weight per point.
const RIDGE: f64 = 1e-3;

/// A planar correction of the base pose: `correction * T_world_base(odometry)` is the better
/// estimate.
pub type Correction = Isometry3<f64>;

/// Registers `observed` (edge points in world frame through the odometry's base pose) to
/// `traced` (the edge already traced, world frame): the planar shift (x, y) that lays the
/// overlap of the two on top of each other, by point-to-line ICP with a small ridge. The
/// heading is left to the odometry: its drift is small over one move, while a turn fitted to
/// the short overlap of a noisy observation is not, and would grow into an error along the rest
/// of the edge. Only observed points that project inside the traced polyline count. `None`
/// when the overlap is too small to say.
pub fn register(observed: &[Point3<f64>], traced: &[Point3<f64>]) -> Option<Correction> {
    if traced.len() < 2 {
        return None;
    }
    let mut correction = Isometry3::identity();
    for _ in 0..ITERATIONS {
        let moved: Vec<Point3<f64>> = observed.iter().map(|p| correction * p).collect();
        let matches: Vec<(Point3<f64>, Point3<f64>, Vector3<f64>)> = moved
            .iter()
            .filter_map(|p| interior_match(traced, p).map(|(c, t)| (*p, c, t)))
            .collect();
        if matches.len() < MIN_MATCHES {
            return None;
        }
        let mut a = Matrix2::identity() * RIDGE * matches.len() as f64;
        let mut b = Vector2::zeros();
        for (p, c, t) in &matches {
            let projector = Matrix3::identity() - t * t.transpose();
            let j = projector.fixed_view::<3, 2>(0, 0);
            a += j.transpose() * j;
            b -= j.transpose() * (projector * (p - c));
        }
        let step = a.lu().solve(&b)?;
        correction = Translation3::new(step.x, step.y, 0.0) * correction;
        if step.norm() < 1e-6 {
            break;
        }
    }
    Some(correction)
}

/// The nearest point on `line` to `p` and the unit tangent there, when `p` is within
/// [`MATCH_DISTANCE_M`] and projects strictly inside the polyline (not past either end).
fn interior_match(line: &[Point3<f64>], p: &Point3<f64>) -> Option<(Point3<f64>, Vector3<f64>)> {
    let (segment, fraction, distance) = crate::path::project(line, p)?;
    let last = line.len() - 2;
    let at_end = (segment == 0 && fraction <= 0.0) || (segment == last && fraction >= 1.0);
    if distance > MATCH_DISTANCE_M || at_end {
        return None;
    }
    let d = line[segment + 1] - line[segment];
    let tangent = d.try_normalize(1e-12)?;
    Some((line[segment] + d * fraction, tangent))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A spar-like edge: along -y, its height and depth varying.
    fn edge(from_y: f64, to_y: f64) -> Vec<Point3<f64>> {
        let n = ((from_y - to_y) / 0.002).round() as usize;
        (0..=n)
            .map(|i| {
                let y = from_y - (from_y - to_y) * i as f64 / n as f64;
                Point3::new(
                    0.5 + 0.01 * (3.0 * y).sin(),
                    y,
                    0.2 + 0.03 * (-(y / 0.05).powi(2)).exp() + 0.05 * y,
                )
            })
            .collect()
    }

    #[test]
    fn a_base_goal_brings_the_left_off_point_to_the_anchor() {
        let odometry = Pose2 {
            x: 0.3,
            y: -0.2,
            theta: 0.4,
        };
        let left_off = Point3::new(0.5, -0.3, 0.2);
        let goal = base_goal(&odometry, &left_off, [0.5, 0.25]);
        let world = odometry.isometry(0.0) * left_off;
        let after = goal.isometry(0.0).inverse() * world;
        assert!((after.x - 0.5).abs() < 1e-12 && (after.y - 0.25).abs() < 1e-12);
        assert_eq!(goal.theta, odometry.theta);
    }

    #[test]
    fn registration_undoes_an_odometry_error() {
        let traced = edge(0.10, -0.10);
        // The arm sees the edge from 80 mm before the traced end on, through a base pose that is
        // 3 mm and -4 mm off.
        let error = Isometry3::translation(0.003, -0.004, 0.0);
        let truth = edge(-0.02, -0.30);
        let observed: Vec<Point3<f64>> = truth.iter().map(|p| error * p).collect();
        let correction = register(&observed, &traced).unwrap();
        for (o, t) in observed.iter().zip(&truth) {
            let fixed = correction * o;
            assert!(
                (fixed - t).norm() < 0.0005,
                "{:.2} mm off",
                (fixed - t).norm() * 1e3
            );
        }
    }

    #[test]
    fn no_registration_without_overlap() {
        let traced = edge(0.10, 0.0);
        let observed = edge(-0.05, -0.25);
        assert!(register(&observed, &traced).is_none());
    }
}
