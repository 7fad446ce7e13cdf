//! The camera's time offset to the arm, from a sweep of the arm past the fixed board: each
//! frame's board pose (PnP) carried into the base frame through the arm's pose at the frame's
//! stamp less a trial offset δ should land on the one fixed board; the δ that makes those board
//! poses agree best is the offset still missing from the frames' stamps. Its uncertainty comes
//! from how sharply the agreement falls off around it. Pure logic: the routine records the
//! sweep.

use nalgebra::{Isometry3, Point3, Vector3};
use thiserror::Error;

/// The offsets tried lie within ± this of zero (s): beyond any USB camera's latency.
pub const SEARCH_S: f64 = 0.25;
/// Step of the coarse search over the offsets (s).
const COARSE_STEP_S: f64 = 0.001;
/// Fewest frames with the board found during the sweep.
pub const MIN_SIGHTINGS: usize = 8;
/// The board's points must move at least this far (m) during the sweep, or no offset shows.
const MIN_SWEEP_M: f64 = 0.02;

/// The arm's flange pose as reported, at the stamp of its state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmSample {
    pub stamp_ns: u64,
    pub t_base_flange: Isometry3<f64>,
}

/// The board as one frame saw it, at the frame's stamp.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sighting {
    pub stamp_ns: u64,
    pub t_camera_board: Isometry3<f64>,
}

/// The time offset found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimeOffset {
    /// What to subtract from a frame's stamp to get the instant the arm was where the frame
    /// shows it (s).
    pub offset_s: f64,
    /// Its standard uncertainty (s).
    pub sigma_s: f64,
    /// RMS spread of the board's points across the sightings at that offset (mm), and at no
    /// offset.
    pub spread_mm: f64,
    pub spread_at_zero_mm: f64,
    /// The sightings used (those the arm's states cover at every offset tried).
    pub sightings: usize,
}

#[derive(Debug, Error, PartialEq)]
pub enum LatencyError {
    #[error(
        "the board was found in {found} frames of the sweep that the arm's states cover ± \
         {SEARCH_S} s around; at least {MIN_SIGHTINGS} are needed"
    )]
    TooFewSightings { found: usize },
    #[error(
        "the board's points moved only {moved_mm:.1} mm in the camera's view during the sweep; \
         at least {} mm are needed for its timing to show",
        MIN_SWEEP_M * 1e3
    )]
    TooLittleMotion { moved_mm: f64 },
    #[error(
        "no sweep: turning the last joint from the last view loses the board or leaves the \
         joint's limits"
    )]
    NoSweep,
    #[error(
        "the best time offset is at the edge of the search (±{SEARCH_S} s): the camera's clock \
         and the arm's are further apart than a camera's latency explains"
    )]
    AtTheEdge,
}

/// The arm's flange pose at `stamp_ns`, interpolated between the two states around it.
fn flange_at(arm: &[ArmSample], stamp_ns: i64) -> Option<Isometry3<f64>> {
    let after = arm.partition_point(|s| (s.stamp_ns as i64) < stamp_ns);
    if after == 0 || after == arm.len() {
        return (after == 0 && arm.first().is_some_and(|s| s.stamp_ns as i64 == stamp_ns))
            .then(|| arm[0].t_base_flange);
    }
    let (a, b) = (&arm[after - 1], &arm[after]);
    let span = (b.stamp_ns - a.stamp_ns) as f64;
    let s = if span > 0.0 {
        (stamp_ns - a.stamp_ns as i64) as f64 / span
    } else {
        0.0
    };
    Some(a.t_base_flange.lerp_slerp(&b.t_base_flange, s))
}

/// The sweep's data with the board's points put into the camera frame once.
struct Sweep<'a> {
    arm: &'a [ArmSample],
    t_flange_camera: Isometry3<f64>,
    /// Per sighting: its stamp and the board's points in the camera frame.
    seen: Vec<(i64, Vec<Point3<f64>>)>,
}

impl Sweep<'_> {
    /// The board's points in the base frame for each sighting, taking the arm at each stamp
    /// less `offset_s`; `None` where the arm's states do not reach.
    fn boards(&self, offset_s: f64) -> Option<Vec<Vec<Point3<f64>>>> {
        let offset_ns = (offset_s * 1e9).round() as i64;
        self.seen
            .iter()
            .map(|(stamp, points)| {
                let t_base_camera = flange_at(self.arm, stamp - offset_ns)? * self.t_flange_camera;
                Some(points.iter().map(|p| t_base_camera * p).collect())
            })
            .collect()
    }

    /// Sum over the sightings and points of the squared distance from each point's mean (m²).
    fn cost(&self, offset_s: f64) -> f64 {
        let Some(boards) = self.boards(offset_s) else {
            return f64::INFINITY;
        };
        let n = boards.len() as f64;
        (0..boards[0].len())
            .map(|k| {
                let mean = boards.iter().map(|b| b[k].coords).sum::<Vector3<f64>>() / n;
                boards
                    .iter()
                    .map(|b| (b[k].coords - mean).norm_squared())
                    .sum::<f64>()
            })
            .sum()
    }
}

/// The time offset that best explains the board's apparent motion during a sweep, with the
/// board's `points` (its frame) and the camera's mount on the flange. `arm` must be in stamp
/// order.
pub fn estimate(
    arm: &[ArmSample],
    sightings: &[Sighting],
    t_flange_camera: &Isometry3<f64>,
    points: &[Point3<f64>],
) -> Result<TimeOffset, LatencyError> {
    let window_ns = (SEARCH_S * 1e9) as i64;
    let covered = |stamp: i64| {
        flange_at(arm, stamp - window_ns).is_some() && flange_at(arm, stamp + window_ns).is_some()
    };
    let seen: Vec<(i64, Vec<Point3<f64>>)> = sightings
        .iter()
        .map(|s| (s.stamp_ns as i64, s))
        .filter(|(stamp, _)| covered(*stamp))
        .map(|(stamp, s)| (stamp, points.iter().map(|p| s.t_camera_board * p).collect()))
        .collect();
    if seen.len() < MIN_SIGHTINGS {
        return Err(LatencyError::TooFewSightings { found: seen.len() });
    }
    // How far the board's points moved in the camera's view: no motion, no timing.
    let first = &seen[0].1;
    let moved = seen
        .iter()
        .flat_map(|(_, points)| points.iter().zip(first).map(|(p, q)| (p - q).norm()))
        .fold(0.0, f64::max);
    if moved < MIN_SWEEP_M {
        return Err(LatencyError::TooLittleMotion {
            moved_mm: moved * 1e3,
        });
    }
    let sweep = Sweep {
        arm,
        t_flange_camera: *t_flange_camera,
        seen,
    };
    let steps = (SEARCH_S / COARSE_STEP_S).round() as i64;
    let trial = |i: i64| i as f64 * COARSE_STEP_S;
    let costs: Vec<f64> = (-steps..=steps).map(|i| sweep.cost(trial(i))).collect();
    let at = (0..costs.len())
        .min_by(|a, b| costs[*a].total_cmp(&costs[*b]))
        .unwrap_or(0);
    if at == 0 || at == costs.len() - 1 {
        return Err(LatencyError::AtTheEdge);
    }
    let best = at as i64 - steps;
    // A parabola through the best step and its neighbours: its vertex and its curvature.
    let (left, mid, right) = (costs[at - 1], costs[at], costs[at + 1]);
    let curvature = (left - 2.0 * mid + right) / (COARSE_STEP_S * COARSE_STEP_S);
    let shift = if curvature > 0.0 {
        0.5 * (left - right) / (left - 2.0 * mid + right) * COARSE_STEP_S
    } else {
        0.0
    };
    let offset_s = trial(best) + shift.clamp(-COARSE_STEP_S, COARSE_STEP_S);
    let at_best = sweep.cost(offset_s).min(mid);
    let n = sweep.seen.len();
    let k = points.len();
    // Least squares: var(δ) = σ² / (½ S''), σ² the residual variance per coordinate. The
    // points of one board move together, so each sighting counts once, not k times.
    let sigma2 = at_best / (3 * k * (n - 1)) as f64;
    let sigma_s = if curvature > 0.0 {
        (sigma2 * k as f64 / (0.5 * curvature)).sqrt()
    } else {
        f64::INFINITY
    };
    let rms_mm = |cost: f64| (cost / (n * k) as f64).sqrt() * 1e3;
    Ok(TimeOffset {
        offset_s,
        sigma_s,
        spread_mm: rms_mm(at_best),
        spread_at_zero_mm: rms_mm(costs[steps as usize]),
        sightings: n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    const MS: u64 = 1_000_000;

    /// A flange sweeping sideways and turning, at true instant `t_ns`.
    fn flange(t_ns: u64) -> Isometry3<f64> {
        let t = t_ns as f64 * 1e-9 - 1.0;
        let x = 0.1 * (2.0 * t).sin();
        Isometry3::from_parts(
            Translation3::new(0.3 + x, 0.0, 0.4),
            UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.3 * (1.5 * t).sin(), 0.0),
        )
    }

    fn mount() -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(0.05, 0.0, 0.02),
            UnitQuaternion::from_euler_angles(0.0, 0.0, -1.2),
        )
    }

    fn board_points() -> Vec<Point3<f64>> {
        vec![
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(0.16, 0.0, 0.0),
            Point3::new(0.0, 0.1, 0.0),
            Point3::new(0.16, 0.1, 0.0),
        ]
    }

    /// Arm states every 4 ms from 0.5 s to 3.5 s, and frames every 66 ms from 1 s to 3 s whose
    /// stamps are `lag_ns` after their exposure, the board's pose seen with noise of `noise_m`.
    fn sweep(lag_ns: u64, noise_m: f64) -> (Vec<ArmSample>, Vec<Sighting>) {
        let board = Isometry3::translation(0.35, -0.05, 0.0);
        let arm = (125..=875)
            .map(|i| ArmSample {
                stamp_ns: i * 4 * MS,
                t_base_flange: flange(i * 4 * MS),
            })
            .collect();
        let mut rng = StdRng::seed_from_u64(3);
        let sightings = (0..30)
            .map(|i| {
                let exposure = 1_000 * MS + i * 66 * MS;
                let seen = (flange(exposure) * mount()).inverse() * board;
                let noise = Vector3::from_fn(|_, _| rng.random_range(-noise_m..=noise_m));
                Sighting {
                    stamp_ns: exposure + lag_ns,
                    t_camera_board: Translation3::from(noise) * seen,
                }
            })
            .collect();
        (arm, sightings)
    }

    #[test]
    fn the_lag_of_the_frames_is_found() {
        for lag_ms in [0, 37, 66] {
            let (arm, sightings) = sweep(lag_ms * MS, 0.0);
            let found = estimate(&arm, &sightings, &mount(), &board_points()).unwrap();
            assert!(
                (found.offset_s * 1e3 - lag_ms as f64).abs() < 0.2,
                "{lag_ms} ms: {found:?}"
            );
            assert_eq!(found.sightings, 30);
            assert!(found.spread_mm < 0.5, "{found:?}");
            if lag_ms > 0 {
                assert!(found.spread_at_zero_mm > 5.0 * found.spread_mm, "{found:?}");
            }
        }
    }

    #[test]
    fn noisy_sightings_give_the_lag_within_its_stated_uncertainty() {
        let (arm, sightings) = sweep(50 * MS, 0.001);
        let found = estimate(&arm, &sightings, &mount(), &board_points()).unwrap();
        let error_s = (found.offset_s - 0.050).abs();
        assert!(
            error_s < 3.0 * found.sigma_s && found.sigma_s < 0.003,
            "{found:?}"
        );
    }

    #[test]
    fn a_sweep_that_cannot_show_the_lag_says_why() {
        let (arm, sightings) = sweep(40 * MS, 0.0);
        let err = estimate(&arm, &sightings[..5], &mount(), &board_points()).unwrap_err();
        assert_eq!(err, LatencyError::TooFewSightings { found: 5 });
        // An arm standing still.
        let still: Vec<ArmSample> = arm
            .iter()
            .map(|s| ArmSample {
                t_base_flange: flange(1_000 * MS),
                ..*s
            })
            .collect();
        let board = Isometry3::translation(0.35, -0.05, 0.0);
        let seen = (flange(1_000 * MS) * mount()).inverse() * board;
        let sightings: Vec<Sighting> = sightings
            .iter()
            .map(|s| Sighting {
                t_camera_board: seen,
                ..*s
            })
            .collect();
        let err = estimate(&still, &sightings, &mount(), &board_points()).unwrap_err();
        assert!(matches!(err, LatencyError::TooLittleMotion { .. }), "{err}");
        // Frames stamped on another clock, 0.3 s off.
        let (arm, sightings) = sweep(300 * MS, 0.0);
        let late: Vec<Sighting> = sightings
            .iter()
            .map(|s| Sighting {
                stamp_ns: s.stamp_ns - 300 * MS + 240 * MS,
                ..*s
            })
            .collect();
        let found = estimate(&arm, &late, &mount(), &board_points()).unwrap();
        assert!((found.offset_s - 0.240).abs() < 1e-3, "{found:?}");
        let err = estimate(&arm, &sightings, &mount(), &board_points());
        assert!(
            matches!(
                err,
                Err(LatencyError::AtTheEdge | LatencyError::TooFewSightings { .. })
            ),
            "{err:?}"
        );
    }

    #[test]
    fn the_arm_is_interpolated_between_its_states() {
        let arm = [
            ArmSample {
                stamp_ns: 10,
                t_base_flange: Isometry3::translation(0.0, 0.0, 0.0),
            },
            ArmSample {
                stamp_ns: 20,
                t_base_flange: Isometry3::translation(1.0, 0.0, 0.0),
            },
        ];
        let at = |t| flange_at(&arm, t).map(|p| p.translation.x);
        assert_eq!(at(15), Some(0.5));
        assert_eq!(at(10), Some(0.0));
        assert_eq!(at(20), Some(1.0));
        assert_eq!(at(9), None);
        assert_eq!(at(21), None);
    }
}
