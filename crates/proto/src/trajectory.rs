//! Joint trajectories between their wire form (`TrajectoryPoint`s) and the `(time from start
//! s, joint positions rad)` pairs the planner and the simulated arm work with.

use crate::v1::TrajectoryPoint;

/// The wire points of a timed joint trajectory.
pub fn trajectory_points(timed: &[(f64, Vec<f64>)]) -> Vec<TrajectoryPoint> {
    timed
        .iter()
        .map(|(t, q)| TrajectoryPoint {
            positions: q.clone(),
            time_from_start_s: *t,
        })
        .collect()
}

/// The timed joint positions of wire points.
pub fn timed_points(points: Vec<TrajectoryPoint>) -> Vec<(f64, Vec<f64>)> {
    points
        .into_iter()
        .map(|p| (p.time_from_start_s, p.positions))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip() {
        let timed = vec![(0.0, vec![0.1, -0.2]), (0.04, vec![0.11, -0.19])];
        assert_eq!(timed_points(trajectory_points(&timed)), timed);
    }
}
