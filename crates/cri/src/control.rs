//! Trajectory following by velocity jogging, as pure functions: a time-parameterised joint
//! trajectory (validated against the joint speed limits), the position estimate that makes up
//! for a status's age, and the control law that turns reference and estimate into `ALIVEJOG`
//! percentages: feed-forward velocity plus a proportional position correction, clamped to the
//! joints' speed limits (100 % jog is a joint's maximum speed, scaled by the robot's override).

use thiserror::Error;

/// Joints of the arm (A1..A6).
pub const JOINTS: usize = 6;

/// Allowance over a joint's speed limit for rounding in the trajectory's timing.
const SPEED_TOLERANCE: f64 = 1.01;

/// Why a trajectory was refused.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum TrajectoryError {
    #[error("the trajectory has no points")]
    Empty,
    #[error("point {point} has {got} joint values, the arm has {JOINTS}")]
    WrongLength { point: usize, got: usize },
    #[error("point {point} is not finite")]
    NotFinite { point: usize },
    #[error("point {point}: time {time:.4} s is negative or does not increase")]
    TimeNotIncreasing { point: usize, time: f64 },
    #[error(
        "segment to point {point}: joint {joint} at {speed_deg_s:.1} °/s, over its limit of {limit_deg_s:.1} °/s"
    )]
    TooFast {
        point: usize,
        joint: usize,
        speed_deg_s: f64,
        limit_deg_s: f64,
    },
}

/// Joint positions (radians) against time from the start (seconds), linearly interpolated;
/// before the first point it holds the first, after the last the last.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    points: Vec<(f64, [f64; JOINTS])>,
}

impl Trajectory {
    /// Validates `(t_s, joints_rad)` points: six finite values each, times from 0 strictly
    /// increasing, no segment faster than `max_speed_rad_s` (1 % allowance).
    pub fn new(
        points: &[(f64, Vec<f64>)],
        max_speed_rad_s: &[f64; JOINTS],
    ) -> Result<Self, TrajectoryError> {
        if points.is_empty() {
            return Err(TrajectoryError::Empty);
        }
        let mut out: Vec<(f64, [f64; JOINTS])> = Vec::with_capacity(points.len());
        for (point, (time, joints)) in points.iter().enumerate() {
            let q: [f64; JOINTS] =
                joints
                    .as_slice()
                    .try_into()
                    .map_err(|_| TrajectoryError::WrongLength {
                        point,
                        got: joints.len(),
                    })?;
            if !time.is_finite() || q.iter().any(|v| !v.is_finite()) {
                return Err(TrajectoryError::NotFinite { point });
            }
            let previous_time = out.last().map(|p| p.0);
            if *time < 0.0 || previous_time.is_some_and(|t| *time <= t) {
                return Err(TrajectoryError::TimeNotIncreasing { point, time: *time });
            }
            if let Some((t0, q0)) = out.last() {
                let dt = time - t0;
                for joint in 0..JOINTS {
                    let speed = (q[joint] - q0[joint]).abs() / dt;
                    if speed > max_speed_rad_s[joint] * SPEED_TOLERANCE {
                        return Err(TrajectoryError::TooFast {
                            point,
                            joint: joint + 1,
                            speed_deg_s: speed.to_degrees(),
                            limit_deg_s: max_speed_rad_s[joint].to_degrees(),
                        });
                    }
                }
            }
            out.push((*time, q));
        }
        Ok(Self { points: out })
    }

    /// Where the trajectory begins.
    pub fn start(&self) -> &[f64; JOINTS] {
        &self.points[0].1
    }

    /// Where it ends.
    pub fn end(&self) -> &[f64; JOINTS] {
        &self.points[self.points.len() - 1].1
    }

    /// The time of its last point, seconds.
    pub fn duration(&self) -> f64 {
        self.points[self.points.len() - 1].0
    }

    /// The reference position at `t` seconds.
    pub fn position(&self, t: f64) -> [f64; JOINTS] {
        let i = self.points.partition_point(|(time, _)| *time <= t);
        if i == 0 {
            return self.points[0].1;
        }
        if i == self.points.len() {
            return *self.end();
        }
        let (t0, q0) = &self.points[i - 1];
        let (t1, q1) = &self.points[i];
        let s = (t - t0) / (t1 - t0);
        std::array::from_fn(|j| q0[j] + s * (q1[j] - q0[j]))
    }

    /// The mean velocity over `[t, t + dt]`: the feed-forward for a jog held for `dt`.
    pub fn velocity_over(&self, t: f64, dt: f64) -> [f64; JOINTS] {
        let a = self.position(t);
        let b = self.position(t + dt);
        std::array::from_fn(|j| (b[j] - a[j]) / dt)
    }
}

/// The joint velocity (rad/s) a jog of `percent` gives: percent of each joint's maximum speed,
/// scaled by the robot's override (percent).
pub fn jog_velocity(
    percent: &[f64; JOINTS],
    max_speed_rad_s: &[f64; JOINTS],
    override_percent: f64,
) -> [f64; JOINTS] {
    std::array::from_fn(|j| percent[j] / 100.0 * max_speed_rad_s[j] * override_percent / 100.0)
}

/// Where the arm is now, from a status `age_s` old, if it kept the velocity last commanded.
pub fn estimate_position(
    measured: &[f64; JOINTS],
    commanded_velocity: &[f64; JOINTS],
    age_s: f64,
) -> [f64; JOINTS] {
    std::array::from_fn(|j| measured[j] + commanded_velocity[j] * age_s)
}

/// The control law: jog percentages for each joint,
/// `(v_ff + kp · (reference − estimate)) / (v_max · override/100) · 100`, clamped to ±100 %.
/// An override of 0 (the robot will not move) gives zero jog.
pub fn jog_command(
    reference: &[f64; JOINTS],
    feed_forward: &[f64; JOINTS],
    estimate: &[f64; JOINTS],
    max_speed_rad_s: &[f64; JOINTS],
    override_percent: f64,
    kp_per_s: f64,
) -> [f64; JOINTS] {
    std::array::from_fn(|j| {
        let full_scale = max_speed_rad_s[j] * override_percent / 100.0;
        if full_scale <= 0.0 {
            return 0.0;
        }
        let velocity = feed_forward[j] + kp_per_s * (reference[j] - estimate[j]);
        (velocity / full_scale * 100.0).clamp(-100.0, 100.0)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mover6_speeds() -> [f64; JOINTS] {
        [30.0f64, 30.0, 30.0, 30.0, 40.0, 100.0].map(f64::to_radians)
    }

    #[test]
    fn trajectory_interpolates_and_holds_its_ends() {
        let v = mover6_speeds();
        let t = Trajectory::new(
            &[
                (0.5, vec![0.0; 6]),
                (1.5, vec![0.1, -0.2, 0.3, 0.0, 0.0, 1.0]),
            ],
            &v,
        )
        .unwrap();
        assert_eq!(t.position(0.0), [0.0; 6]);
        let mid = t.position(1.0);
        assert!((mid[0] - 0.05).abs() < 1e-12 && (mid[5] - 0.5).abs() < 1e-12);
        assert_eq!(t.position(9.0), *t.end());
        assert_eq!(t.duration(), 1.5);
        let ff = t.velocity_over(1.0, 0.05);
        assert!((ff[1] + 0.2).abs() < 1e-9);
        // Straddling the end, the mean velocity falls off; past it, zero.
        assert!((t.velocity_over(1.475, 0.05)[5] - 0.5).abs() < 1e-9);
        assert_eq!(t.velocity_over(2.0, 0.05), [0.0; 6]);
    }

    #[test]
    fn trajectory_refusals_name_the_point() {
        let v = mover6_speeds();
        assert_eq!(Trajectory::new(&[], &v), Err(TrajectoryError::Empty));
        assert_eq!(
            Trajectory::new(&[(0.0, vec![0.0; 5])], &v),
            Err(TrajectoryError::WrongLength { point: 0, got: 5 })
        );
        assert_eq!(
            Trajectory::new(&[(0.0, vec![f64::NAN; 6])], &v),
            Err(TrajectoryError::NotFinite { point: 0 })
        );
        assert_eq!(
            Trajectory::new(&[(1.0, vec![0.0; 6]), (1.0, vec![0.0; 6])], &v),
            Err(TrajectoryError::TimeNotIncreasing {
                point: 1,
                time: 1.0
            })
        );
        // 40 °/s on joint 1 (limit 30).
        let err = Trajectory::new(
            &[
                (0.0, vec![0.0; 6]),
                (1.0, vec![40f64.to_radians(), 0.0, 0.0, 0.0, 0.0, 0.0]),
            ],
            &v,
        )
        .unwrap_err();
        assert!(
            matches!(err, TrajectoryError::TooFast { point: 1, joint: 1, speed_deg_s, .. } if (speed_deg_s - 40.0).abs() < 1e-9),
            "{err}"
        );
    }

    #[test]
    fn feed_forward_alone_on_the_reference() {
        let v = mover6_speeds();
        // 15 °/s on joint 1 is 50 % of 30 °/s; 50 °/s on joint 6 is 50 % of 100.
        let ff = [15f64.to_radians(), 0.0, 0.0, 0.0, 0.0, 50f64.to_radians()];
        let jog = jog_command(&[0.2; 6], &ff, &[0.2; 6], &v, 100.0, 4.0);
        assert!((jog[0] - 50.0).abs() < 1e-9 && (jog[5] - 50.0).abs() < 1e-9);
        assert_eq!(jog[1], 0.0);
        // At 50 % override the same velocity needs twice the jog.
        let jog = jog_command(&[0.2; 6], &ff, &[0.2; 6], &v, 50.0, 4.0);
        assert!((jog[0] - 100.0).abs() < 1e-9);
        assert_eq!(
            jog_command(&[0.2; 6], &ff, &[0.0; 6], &v, 0.0, 4.0),
            [0.0; 6]
        );
    }

    #[test]
    fn position_error_corrects_proportionally_and_clamps() {
        let v = mover6_speeds();
        let mut reference = [0.0; 6];
        reference[1] = 1f64.to_radians(); // 1° behind: 4 °/s of 30 °/s.
        reference[2] = -90f64.to_radians(); // far ahead the other way: clamped.
        let jog = jog_command(&reference, &[0.0; 6], &[0.0; 6], &v, 100.0, 4.0);
        assert!((jog[1] - 4.0 / 30.0 * 100.0).abs() < 1e-9);
        assert_eq!(jog[2], -100.0);
        assert_eq!(jog[0], 0.0);
    }

    #[test]
    fn jog_velocity_inverts_the_law_and_estimate_extrapolates() {
        let v = mover6_speeds();
        let ff = [0.1, -0.2, 0.3, 0.0, 0.5, 1.0];
        let jog = jog_command(&[0.0; 6], &ff, &[0.0; 6], &v, 80.0, 4.0);
        let back = jog_velocity(&jog, &v, 80.0);
        for j in 0..JOINTS {
            assert!((back[j] - ff[j]).abs() < 1e-12);
        }
        let est = estimate_position(&[1.0; 6], &back, 0.1);
        assert!((est[1] - 0.98).abs() < 1e-12);
    }

    /// The law closes the loop on a simulated arm whose status arrives one period old: the
    /// estimate makes up for the age, so a ramp is tracked and the end reached.
    #[test]
    fn closed_loop_tracks_a_ramp_from_stale_status() {
        let v = mover6_speeds();
        let dt = 0.05;
        let end = [0.3, -0.2, 0.25, -0.4, 0.5, 1.2];
        let t = Trajectory::new(&[(0.0, vec![0.0; 6]), (2.0, end.to_vec())], &v).unwrap();
        let mut q = [0.0; 6];
        let mut status = q;
        let mut commanded = [0.0; 6];
        let mut max_err: f64 = 0.0;
        for step in 0..60 {
            let time = step as f64 * dt;
            let reference = t.position(time);
            for j in 0..JOINTS {
                max_err = max_err.max((reference[j] - q[j]).abs());
            }
            let estimate = estimate_position(&status, &commanded, dt);
            let ff = t.velocity_over(time, dt);
            let jog = jog_command(&reference, &ff, &estimate, &v, 100.0, 4.0);
            status = q;
            commanded = jog_velocity(&jog, &v, 100.0);
            for j in 0..JOINTS {
                q[j] += commanded[j] * dt;
            }
        }
        for j in 0..JOINTS {
            assert!((q[j] - end[j]).abs() < 1e-6, "joint {j}: {}", q[j]);
        }
        assert!(
            max_err.to_degrees() < 0.01,
            "max error {}°",
            max_err.to_degrees()
        );
    }
}
