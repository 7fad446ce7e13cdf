//! The ROS 2 plant: an arm behind a `joint_trajectory_controller`, reached over rmw_zenoh's
//! wire with [`edgetrace_ros2::Ros2Arm`] on a Zenoh session of its own (the ROS 2 side, not the
//! cell's bus). Each accepted plan is published on the controller's topic as a
//! `JointTrajectory` of what is left of it from now (positions only, so the controller
//! interpolates linearly, as the plan does); a splice publishes the remainder of the spliced
//! plan, which replaces the running trajectory. The measured joints come from `/joint_states`;
//! a motion has ended once every joint is within the goal tolerance of the plan's end. No joint
//! state for the state timeout, or no controller subscribed for as long, is a fault naming the
//! topic; a stop publishes a hold where the arm was last measured.
//!
//! A joint_trajectory_controller runs what it was sent to its end: if the link to it is lost
//! mid-motion, the stop cannot reach it either.

use crate::plant::{Order, Remote, Trouble};
use crate::supervisor::{Fault, Feedback, Plan};
use edgetrace_ros2::cdr::JointTrajectoryPoint;
use edgetrace_ros2::session::SessionSettings;
use edgetrace_ros2::{ArmConfig, ArmError, Ros2Arm};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, watch};

/// Points closer ahead than this are left out of a trajectory sent now.
const MIN_LEAD_S: f64 = 0.005;
/// How long after a plan's end the joints may take to come within the goal tolerance.
const SETTLE_TIMEOUT: Duration = Duration::from_secs(2);
/// A first joint state later than this is logged.
const FIRST_STATE_WARNING: Duration = Duration::from_secs(5);
/// At shutdown, how long the arm may take to show it holds.
const HOLD_CONFIRMATION: Duration = Duration::from_secs(1);

/// Starts the task driving the arm through the ROS 2 graph that `session` reaches; `clock` is
/// the driver's time 0.
pub fn spawn(
    arm: ArmConfig,
    session: SessionSettings,
    goal_tolerance_rad: f64,
    clock: Instant,
) -> Remote {
    Remote::spawn(move |mut orders, out| async move {
        let zenoh = match open_or_shut_down(&session, &arm, clock, &mut orders).await {
            None => return,
            Some(Ok(s)) => s,
            Some(Err(e)) => {
                tracing::error!(
                    "cannot open the ROS 2 side's session ({}): {e}",
                    session.describe()
                );
                return refuse_all(orders).await;
            }
        };
        match Ros2Arm::open(&zenoh, arm).await {
            Ok(arm) => {
                let mut plant = Ros2Plant {
                    arm,
                    session,
                    out,
                    clock,
                    goal_tolerance_rad,
                    current: None,
                    last: None,
                    controller_absent_since: Some(Instant::now()),
                    trouble: Trouble::default(),
                };
                plant.run(orders).await;
                plant.arm.close().await;
            }
            Err(e) => {
                tracing::error!("cannot declare the ROS 2 arm client: {e}");
                refuse_all(orders).await;
            }
        }
        if let Err(e) = zenoh.close().await {
            tracing::warn!("closing the ROS 2 side's session: {e}");
        }
    })
}

/// Opens the session, an attempt at a time on a blocking thread (zenoh's open blocks), until
/// it opens; says in one line, once, when it has not [`FIRST_STATE_WARNING`] after the
/// driver's start (`started`). `None` when a shutdown came first (answered); an error only for
/// a config zenoh refuses.
async fn open_or_shut_down(
    session: &SessionSettings,
    arm: &ArmConfig,
    started: Instant,
    orders: &mut mpsc::UnboundedReceiver<Order>,
) -> Option<Result<zenoh::Session, String>> {
    let config = match session.config() {
        Ok(config) => config,
        Err(e) => return Some(Err(e.to_string())),
    };
    let mut warned = false;
    loop {
        let config = config.clone();
        let attempt = tokio::task::spawn_blocking(move || zenoh::Wait::wait(zenoh::open(config)));
        tokio::pin!(attempt);
        let opened = loop {
            tokio::select! {
                opened = &mut attempt => break opened,
                order = orders.recv() => match order {
                    Some(Order::Shutdown(ack)) => {
                        let _ = ack.send(());
                        return None;
                    }
                    Some(_) => {}
                    None => return None,
                },
            }
        };
        match opened {
            Ok(Ok(zenoh)) => return Some(Ok(zenoh)),
            Ok(Err(e)) if !warned && started.elapsed() >= FIRST_STATE_WARNING => {
                warned = true;
                tracing::warn!(
                    "{}; the session does not open: {e}",
                    unreachable(session, arm, started.elapsed())
                );
            }
            Ok(Err(e)) => tracing::debug!("the ROS 2 side's session did not open: {e}"),
            Err(e) => return Some(Err(format!("the open's thread: {e}"))),
        }
    }
}

/// The start of the line that says the arm's ROS 2 side is not reached: what was waited on,
/// through which endpoint and mode, and what to check.
fn unreachable(session: &SessionSettings, arm: &ArmConfig, waited: Duration) -> String {
    format!(
        "no joint state from the ROS 2 arm {:.0} s after starting: waited on {} (domain {}, {:?}) as a {}: {}",
        waited.as_secs_f64(),
        arm.joint_states_topic,
        arm.domain_id,
        arm.distro,
        session.describe(),
        session.what_to_check()
    )
}

/// Without an arm: nothing is measured, so the driver never starts; answers a shutdown.
async fn refuse_all(mut orders: mpsc::UnboundedReceiver<Order>) {
    while let Some(order) = orders.recv().await {
        if let Order::Shutdown(ack) = order {
            let _ = ack.send(());
            return;
        }
    }
}

struct Ros2Plant {
    arm: Ros2Arm,
    session: SessionSettings,
    out: watch::Sender<Option<Feedback>>,
    clock: Instant,
    goal_tolerance_rad: f64,
    /// The plan being followed, until it ends.
    current: Option<Arc<Plan>>,
    /// The last joint state's arrival and positions, for velocities it lacks.
    last: Option<(tokio::time::Instant, Vec<f64>)>,
    controller_absent_since: Option<Instant>,
    trouble: Trouble,
}

impl Ros2Plant {
    async fn run(&mut self, mut orders: mpsc::UnboundedReceiver<Order>) {
        let mut states = self.arm.states();
        let mut present = self.arm.controller_present();
        let period = (self.arm.config().state_timeout / 4).max(Duration::from_millis(20));
        let mut check = tokio::time::interval(period);
        let started = self.clock;
        let mut warned = false;
        loop {
            tokio::select! {
                changed = states.changed() => {
                    if changed.is_err() {
                        tracing::error!("the joint state subscription ended");
                        return;
                    }
                    let state = states.borrow_and_update().clone();
                    if let Some(state) = state {
                        self.measured(state);
                    }
                }
                changed = present.changed() => {
                    if changed.is_err() {
                        return;
                    }
                    let now_present = *present.borrow_and_update();
                    self.controller_absent_since = match (now_present, self.controller_absent_since) {
                        (true, _) => None,
                        (false, Some(since)) => Some(since),
                        (false, None) => Some(Instant::now()),
                    };
                }
                _ = check.tick() => {
                    self.check();
                    if !warned && self.out.borrow().is_none() && started.elapsed() > FIRST_STATE_WARNING {
                        warned = true;
                        let info = self.arm.session().info();
                        let routers = info.routers_zid().await.count();
                        let peers = info.peers_zid().await.count();
                        tracing::warn!(
                            "{}; the session is linked to {routers} router(s) and {peers} peer(s)",
                            unreachable(&self.session, self.arm.config(), started.elapsed()),
                        );
                    }
                }
                order = orders.recv() => match order {
                    Some(Order::Follow(plan)) => self.follow(plan).await,
                    Some(Order::Hold) => {
                        self.hold().await;
                    }
                    Some(Order::Shutdown(ack)) => {
                        self.hold_and_confirm().await;
                        let _ = ack.send(());
                        return;
                    }
                    None => {
                        self.hold_and_confirm().await;
                        return;
                    }
                },
            }
        }
    }

    fn now_s(&self) -> f64 {
        self.clock.elapsed().as_secs_f64()
    }

    /// A joint state arrived.
    fn measured(&mut self, state: edgetrace_ros2::ArmState) {
        let velocities = match (&state.velocities, &self.last) {
            (Some(v), _) => v.clone(),
            (None, Some((at, q))) if state.received > *at => {
                let dt = (state.received - *at).as_secs_f64();
                state
                    .positions
                    .iter()
                    .zip(q)
                    .map(|(p, q)| (p - q) / dt)
                    .collect()
            }
            (None, _) => vec![0.0; state.positions.len()],
        };
        self.last = Some((state.received, state.positions.clone()));
        let unavailable = self.condition();
        self.trouble.note(unavailable.as_ref());
        let positions = state.positions;
        if let Some(plan) = &self.current
            && self.now_s() >= plan.origin_s + plan.duration()
            && largest_difference(&positions, plan.end()) <= self.goal_tolerance_rad
        {
            let generation = plan.generation;
            self.current = None;
            self.out.send_modify(|f| {
                if let Some(f) = f {
                    f.ended = Some((generation, Ok(())));
                }
            });
        }
        self.out.send_modify(|f| match f {
            Some(f) => {
                f.positions = positions;
                f.velocities = velocities;
                f.unavailable = unavailable;
            }
            None => {
                *f = Some(Feedback {
                    positions,
                    velocities,
                    unavailable,
                    ended: None,
                })
            }
        });
    }

    /// Why the arm cannot move now: its joint states stopped, or no controller listens.
    fn condition(&self) -> Option<Fault> {
        if let Err(e) = self.arm.latest() {
            return Some(Fault::failed(e.to_string()));
        }
        let timeout = self.arm.config().state_timeout;
        match self.controller_absent_since {
            Some(since) if since.elapsed() > timeout => Some(Fault::failed(format!(
                "no joint_trajectory_controller subscribes to {} (for {:.1} s): is {} loaded and active?",
                self.arm.config().trajectory_topic(),
                since.elapsed().as_secs_f64(),
                self.arm.config().controller
            ))),
            _ => None,
        }
    }

    /// Periodically: the arm's condition, and whether the running plan settled in time.
    fn check(&mut self) {
        let unavailable = self.condition();
        if self.out.borrow().is_some() {
            self.trouble.note(unavailable.as_ref());
        }
        let mut ended = None;
        if let Some(plan) = &self.current {
            let overdue =
                self.now_s() > plan.origin_s + plan.duration() + SETTLE_TIMEOUT.as_secs_f64();
            if let Some(fault) = &unavailable {
                ended = Some((plan.generation, Err(fault.clone())));
            } else if overdue {
                let off = self
                    .out
                    .borrow()
                    .as_ref()
                    .map_or(f64::NAN, |f| largest_difference(&f.positions, plan.end()));
                ended = Some((
                    plan.generation,
                    Err(Fault::failed(format!(
                        "the joints did not reach the trajectory's end within {SETTLE_TIMEOUT:?} of it: {:.3}° off (goal tolerance {:.3}°)",
                        off.to_degrees(),
                        self.goal_tolerance_rad.to_degrees()
                    ))),
                ));
            }
        }
        if ended.is_some() {
            self.current = None;
        }
        self.out.send_modify(|f| {
            if let Some(f) = f {
                if unavailable.is_some() {
                    f.velocities.iter_mut().for_each(|v| *v = 0.0);
                }
                f.unavailable = unavailable;
                if let Some(ended) = ended {
                    f.ended = Some(ended);
                }
            }
        });
    }

    async fn follow(&mut self, plan: Arc<Plan>) {
        let points = remainder(&plan, self.now_s() - plan.origin_s);
        match self.arm.send(points).await {
            Ok(()) => self.current = Some(plan),
            Err(e) => {
                tracing::warn!("cannot send trajectory {}: {e}", plan.generation);
                self.current = None;
                self.out.send_modify(|f| {
                    if let Some(f) = f {
                        f.ended = Some((plan.generation, Err(Fault::failed(e.to_string()))));
                    }
                });
            }
        }
    }

    /// Stops the arm where it was last measured; the positions it is to hold, if it could be
    /// told.
    async fn hold(&mut self) -> Option<Vec<f64>> {
        self.current = None;
        match self.arm.stop().await {
            Ok(hold) => {
                tracing::debug!(?hold, "holding");
                Some(hold)
            }
            Err(e @ ArmError::NoJointStates { .. }) => {
                tracing::warn!("cannot stop the arm, it is not reaching us: {e}");
                None
            }
            Err(e) => {
                tracing::warn!("cannot stop the arm: {e}");
                None
            }
        }
    }

    /// Stops the arm and waits until its joint states show it holds there (a Zenoh put is not
    /// acknowledged: this is how the driver knows the stop arrived before it lets go).
    async fn hold_and_confirm(&mut self) {
        let Some(hold) = self.hold().await else {
            return;
        };
        match self
            .arm
            .wait_at(&hold, self.goal_tolerance_rad, HOLD_CONFIRMATION)
            .await
        {
            Ok(_) => tracing::info!("the arm holds"),
            Err(e) => tracing::warn!("the arm did not show it holds: {e}"),
        }
    }
}

fn largest_difference(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// What is left of `plan` `t` seconds after its origin, as trajectory points timed from now;
/// past its end, its last point a moment from now.
fn remainder(plan: &Plan, t: f64) -> Vec<JointTrajectoryPoint> {
    let point = |q: &[f64], after_s: f64| JointTrajectoryPoint {
        positions: q.to_vec(),
        time_from_start: Duration::from_secs_f64(after_s).into(),
        ..Default::default()
    };
    let mut points: Vec<_> = plan
        .points
        .iter()
        .filter(|(time, _)| *time > t + MIN_LEAD_S)
        .map(|(time, q)| point(q, time - t))
        .collect();
    if points.is_empty() {
        points.push(point(plan.end(), MIN_LEAD_S));
    }
    points
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_remainder_is_timed_from_now_and_ends_at_the_plan_end() {
        let plan = Plan {
            generation: 1,
            origin_s: 10.0,
            points: vec![
                (0.0, vec![0.0]),
                (1.0, vec![1.0]),
                (2.0, vec![2.0]),
                (3.0, vec![2.5]),
            ],
        };
        let from_start = remainder(&plan, 0.0);
        assert_eq!(from_start.len(), 3);
        assert!((from_start[0].time_from_start.as_secs_f64() - 1.0).abs() < 1e-9);
        let later = remainder(&plan, 1.5);
        assert_eq!(later.len(), 2);
        assert_eq!(later[0].positions, vec![2.0]);
        assert!((later[0].time_from_start.as_secs_f64() - 0.5).abs() < 1e-9);
        assert!((later[1].time_from_start.as_secs_f64() - 1.5).abs() < 1e-9);
        // A point just ahead is left to the interpolation towards the next.
        assert_eq!(remainder(&plan, 1.998).len(), 1);
        let past = remainder(&plan, 5.0);
        assert_eq!(past.len(), 1);
        assert_eq!(past[0].positions, vec![2.5]);
    }
}
