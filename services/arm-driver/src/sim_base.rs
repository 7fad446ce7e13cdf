//! A simulated planar mobile base under the arm: it drives to a goal in a straight line while
//! turning to the goal's heading, on one trapezoidal profile within its speed and acceleration
//! limits. Its odometry integrates the motion it was asked for; the true pose follows that
//! motion distorted by random scale, sideways and heading errors drawn per move, so odometry
//! drifts from the truth as a wheeled base's does. Time is passed in (seconds), as for the arm.

use edgetrace_robot::base::{BaseSettings, Pose2};
use edgetrace_robot::trajectory::{PathProfile, Trapezoid};
use rand::{Rng, SeedableRng, rngs::StdRng};
use thiserror::Error;

/// Why a base command was refused; the base keeps doing what it was doing.
#[derive(Debug, Error, PartialEq)]
pub enum BaseRejection {
    #[error("move id must be > 0")]
    ZeroId,
    #[error("the goal is not finite")]
    NotFinite,
    #[error("the goal is {distance_m:.3} m away, over the longest move {limit_m:.3} m")]
    TooFar { distance_m: f64, limit_m: f64 },
    #[error("the base is already executing move {0}")]
    Busy(u64),
}

struct Move {
    id: u64,
    started_at: f64,
    profile: Trapezoid,
    odometry_from: Pose2,
    truth_from: Pose2,
    /// The commanded motion in the odometry frame: (dx, dy, dθ).
    commanded: [f64; 3],
    /// The motion the base really makes, in the frame of its true starting pose.
    actual_local: [f64; 3],
}

pub struct SimBase {
    settings: BaseSettings,
    odometry: Pose2,
    truth: Pose2,
    active: Option<Move>,
    last_move_id: u64,
    /// The last move refused (0 = none).
    rejected_move_id: u64,
    rejected: u64,
    travelled_m: f64,
    message: String,
    rng: StdRng,
}

impl SimBase {
    /// A base at `start` (odometry and truth agree there).
    pub fn new(settings: BaseSettings, start: Pose2) -> Self {
        let rng = StdRng::seed_from_u64(settings.seed);
        Self {
            settings,
            odometry: start,
            truth: start,
            active: None,
            last_move_id: 0,
            rejected_move_id: 0,
            rejected: 0,
            travelled_m: 0.0,
            message: String::new(),
            rng,
        }
    }

    pub fn odometry(&self) -> Pose2 {
        self.odometry
    }
    /// The true pose: for the simulator's renderer only.
    pub fn truth(&self) -> Pose2 {
        self.truth
    }
    pub fn is_moving(&self) -> bool {
        self.active.is_some()
    }
    pub fn move_id(&self) -> u64 {
        self.last_move_id
    }
    /// The last move refused (0 = none); [`Self::message`] says why.
    pub fn rejected_move_id(&self) -> u64 {
        self.rejected_move_id
    }
    pub fn rejected(&self) -> u64 {
        self.rejected
    }
    pub fn travelled_m(&self) -> f64 {
        self.travelled_m
    }
    pub fn message(&self) -> &str {
        &self.message
    }

    /// Starts a move to `goal` (odometry frame) or refuses it, counting the refusal.
    pub fn start(&mut self, id: u64, goal: Pose2, now: f64) -> Result<(), BaseRejection> {
        let checked = self.validate(id, &goal);
        if let Err(e) = checked {
            self.rejected += 1;
            self.rejected_move_id = id;
            self.message = format!("move {id} refused: {e}");
            return Err(e);
        }
        let s = &self.settings;
        let dx = goal.x - self.odometry.x;
        let dy = goal.y - self.odometry.y;
        let turn = wrap(goal.theta - self.odometry.theta);
        let distance = dx.hypot(dy);
        // One profile over the fraction 0..1 of the move, limited by the slower of driving and
        // turning.
        let scale = |limit: f64, amount: f64| {
            if amount > 0.0 {
                limit / amount
            } else {
                f64::INFINITY
            }
        };
        let cruise = scale(s.max_speed_m_s, distance).min(scale(s.max_yaw_rate_rad_s, turn.abs()));
        let acceleration = scale(s.max_acceleration_m_s2, distance)
            .min(scale(s.max_yaw_acceleration_rad_s2, turn.abs()));
        let profile = if cruise.is_finite() {
            Trapezoid::new(1.0, cruise, acceleration)
        } else {
            Trapezoid::new(0.0, 1.0, 1.0)
        };
        // The true motion: the commanded one in the base's own frame, scaled, pushed sideways
        // and turned by this move's errors.
        let (sin, cos) = self.odometry.theta.sin_cos();
        let (lx, ly) = (cos * dx + sin * dy, -sin * dx + cos * dy);
        let scale_error = s.odometry_scale_sigma * gaussian(&mut self.rng);
        let lateral = s.odometry_lateral_sigma * gaussian(&mut self.rng) * distance;
        let heading = s.odometry_heading_sigma_rad_per_m * gaussian(&mut self.rng) * distance;
        let (ux, uy) = if distance > 0.0 {
            (lx / distance, ly / distance)
        } else {
            (0.0, 0.0)
        };
        let actual_local = [
            lx * (1.0 + scale_error) - uy * lateral,
            ly * (1.0 + scale_error) + ux * lateral,
            turn + heading,
        ];
        self.active = Some(Move {
            id,
            started_at: now,
            profile,
            odometry_from: self.odometry,
            truth_from: self.truth,
            commanded: [dx, dy, turn],
            actual_local,
        });
        self.last_move_id = id;
        self.message.clear();
        Ok(())
    }

    fn validate(&self, id: u64, goal: &Pose2) -> Result<(), BaseRejection> {
        if id == 0 {
            return Err(BaseRejection::ZeroId);
        }
        if !(goal.x.is_finite() && goal.y.is_finite() && goal.theta.is_finite()) {
            return Err(BaseRejection::NotFinite);
        }
        if let Some(m) = &self.active {
            return Err(BaseRejection::Busy(m.id));
        }
        let distance = (goal.x - self.odometry.x).hypot(goal.y - self.odometry.y);
        if distance > self.settings.max_move_m {
            return Err(BaseRejection::TooFar {
                distance_m: distance,
                limit_m: self.settings.max_move_m,
            });
        }
        Ok(())
    }

    /// Ends the move in progress where the base is now (an e-stop; the simulated base stops
    /// dead, where a real one brakes).
    pub fn halt(&mut self) {
        if let Some(m) = self.active.take() {
            self.message = format!("move {} halted by an e-stop", m.id);
        }
    }

    /// Advances the base to time `now`.
    pub fn step(&mut self, now: f64) {
        let Some(m) = &self.active else { return };
        let t = now - m.started_at;
        let done = t >= m.profile.duration();
        let f = if done { 1.0 } else { m.profile.position(t) };
        let [dx, dy, dt] = m.commanded;
        let odometry = Pose2 {
            x: m.odometry_from.x + f * dx,
            y: m.odometry_from.y + f * dy,
            theta: wrap(m.odometry_from.theta + f * dt),
        };
        let [lx, ly, lt] = m.actual_local;
        let (sin, cos) = m.truth_from.theta.sin_cos();
        let truth = Pose2 {
            x: m.truth_from.x + f * (cos * lx - sin * ly),
            y: m.truth_from.y + f * (sin * lx + cos * ly),
            theta: wrap(m.truth_from.theta + f * lt),
        };
        self.travelled_m += (odometry.x - self.odometry.x).hypot(odometry.y - self.odometry.y);
        self.odometry = odometry;
        self.truth = truth;
        if done {
            self.active = None;
        }
    }
}

/// An angle in (-π, π].
fn wrap(a: f64) -> f64 {
    let r = a.rem_euclid(std::f64::consts::TAU);
    if r > std::f64::consts::PI {
        r - std::f64::consts::TAU
    } else {
        r
    }
}

/// A standard normal draw (Box-Muller).
fn gaussian(rng: &mut impl Rng) -> f64 {
    let u1: f64 = rng.random_range(f64::EPSILON..1.0);
    let u2: f64 = rng.random_range(0.0..1.0);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run_to_end(base: &mut SimBase, from: f64) -> Vec<(f64, Pose2)> {
        let mut samples = Vec::new();
        let mut t = from;
        while base.is_moving() {
            t += 0.01;
            base.step(t);
            samples.push((t, base.odometry()));
            assert!(t < from + 100.0, "the move never ended");
        }
        samples
    }

    #[test]
    fn drives_to_the_goal_within_its_limits() {
        let settings = BaseSettings::default();
        let mut base = SimBase::new(settings.clone(), Pose2::default());
        let goal = Pose2 {
            x: 0.1,
            y: -0.5,
            theta: 0.2,
        };
        base.start(1, goal, 0.0).unwrap();
        let samples = run_to_end(&mut base, 0.0);
        let end = base.odometry();
        assert!((end.x - goal.x).abs() < 1e-12 && (end.y - goal.y).abs() < 1e-12);
        assert!((end.theta - goal.theta).abs() < 1e-12);
        let speeds: Vec<f64> = samples
            .windows(2)
            .map(|w| (w[1].1.x - w[0].1.x).hypot(w[1].1.y - w[0].1.y) / 0.01)
            .collect();
        let top = speeds.iter().cloned().fold(0.0, f64::max);
        assert!(top <= settings.max_speed_m_s * 1.001, "{top}");
        assert!(top > settings.max_speed_m_s * 0.9, "{top}");
        for w in speeds.windows(2) {
            let a = (w[1] - w[0]).abs() / 0.01;
            assert!(a <= settings.max_acceleration_m_s2 * 1.01, "{a}");
        }
        assert!((base.travelled_m() - goal.x.hypot(goal.y)).abs() < 1e-9);
    }

    #[test]
    fn a_halt_ends_the_move_where_the_base_is() {
        let mut base = SimBase::new(BaseSettings::default(), Pose2::default());
        let goal = Pose2 {
            x: 0.5,
            ..Pose2::default()
        };
        base.start(7, goal, 0.0).unwrap();
        base.step(1.0);
        let there = base.odometry();
        assert!(there.x > 0.0 && there.x < goal.x, "{there:?}");
        base.halt();
        base.step(5.0);
        assert!(!base.is_moving());
        assert_eq!(base.odometry().x, there.x);
        assert!(base.message().contains("halted"), "{}", base.message());
    }

    #[test]
    fn odometry_drifts_from_the_truth_by_about_its_noise() {
        let settings = BaseSettings::default();
        let mut errors = Vec::new();
        for seed in 0..40 {
            let mut base = SimBase::new(
                BaseSettings {
                    seed,
                    ..settings.clone()
                },
                Pose2::default(),
            );
            base.start(
                1,
                Pose2 {
                    x: 0.0,
                    y: -0.5,
                    theta: 0.0,
                },
                0.0,
            )
            .unwrap();
            run_to_end(&mut base, 0.0);
            let (o, t) = (base.odometry(), base.truth());
            errors.push((o.x - t.x).hypot(o.y - t.y));
        }
        let rms = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
        // Scale 1 % and sideways 0.5 % of 0.5 m: about 5.6 mm RMS.
        assert!(
            (0.003..0.009).contains(&rms),
            "odometry error {:.2} mm RMS",
            rms * 1e3
        );
        let noiseless = BaseSettings {
            odometry_scale_sigma: 0.0,
            odometry_lateral_sigma: 0.0,
            odometry_heading_sigma_rad_per_m: 0.0,
            ..settings
        };
        let mut base = SimBase::new(noiseless, Pose2::default());
        base.start(
            1,
            Pose2 {
                x: 0.3,
                y: 0.2,
                theta: -0.5,
            },
            0.0,
        )
        .unwrap();
        run_to_end(&mut base, 0.0);
        let (o, t) = (base.odometry(), base.truth());
        assert!(
            (o.x - t.x).abs() < 1e-12
                && (o.y - t.y).abs() < 1e-12
                && (o.theta - t.theta).abs() < 1e-12
        );
    }

    #[test]
    fn refuses_and_counts_bad_moves() {
        let mut base = SimBase::new(BaseSettings::default(), Pose2::default());
        let far = Pose2 {
            x: 3.0,
            y: 0.0,
            theta: 0.0,
        };
        assert!(matches!(
            base.start(1, far, 0.0),
            Err(BaseRejection::TooFar { .. })
        ));
        assert_eq!(
            base.start(0, Pose2::default(), 0.0),
            Err(BaseRejection::ZeroId)
        );
        let nan = Pose2 {
            x: f64::NAN,
            ..Default::default()
        };
        assert_eq!(base.start(2, nan, 0.0), Err(BaseRejection::NotFinite));
        base.start(
            3,
            Pose2 {
                x: 0.2,
                y: 0.0,
                theta: 0.0,
            },
            0.0,
        )
        .unwrap();
        assert_eq!(
            base.start(4, Pose2::default(), 0.1),
            Err(BaseRejection::Busy(3))
        );
        assert_eq!(base.rejected(), 4);
        assert_eq!(base.rejected_move_id(), 4, "the last refusal is named");
        assert_eq!(
            base.move_id(),
            3,
            "the move in progress is still the one reported"
        );
        assert!(base.is_moving(), "a refusal stopped the move in progress");
    }
}
