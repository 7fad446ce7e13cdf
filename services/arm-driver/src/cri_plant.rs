//! The CRI plant: an igus Robot Control (a CPR Mover6) over TCP, through
//! [`edgetrace_cri::CriClient`]. Its task connects, resets and enables the robot, and follows
//! each plan by velocity jogging ([`CriClient::track`]: a splice replaces the reference the
//! robot follows while it moves). The measured joints come from the robot's STATUS, and so does
//! whether it can move: its emergency stop (reported as a stop), an error or a blocking
//! kinematics state (faults), each with the robot's message. A dropped connection ends the
//! motion with the reason and the task reconnects every [`RECONNECT_PERIOD`]; on reconnecting
//! it resets and enables the robot again. Within one connection it never resets the robot by
//! itself: after an emergency stop or an error, the arm stays faulted until the arm-driver is
//! restarted (so re-enabling the drives is someone's decision).

use crate::plant::{Order, Remote, Trouble};
use crate::supervisor::{Fault, Feedback, Plan};
use edgetrace_cri::control::Trajectory;
use edgetrace_cri::protocol::Mode;
use edgetrace_cri::{CriClient, CriConfig, CriError, FollowReport, Link, Reference, RobotStatus};
use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, watch};

/// How long after a failed or lost connection the task tries again.
pub const RECONNECT_PERIOD: Duration = Duration::from_secs(1);
/// How long a TCP connect may take.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(3);
/// Joints that moved less than this between two STATUS frames stand still, radians (STATUS
/// gives 0.0001°, 1.7e-6 rad).
const STILL_RAD: f64 = 1e-6;
/// How long after settling the arm may take to stand still before its motion counts as ended
/// anyway.
const STILL_TIMEOUT: Duration = Duration::from_secs(1);

/// Starts the task driving the robot at `host:port`; `clock` is the driver's time 0.
pub fn spawn(host: String, port: u16, config: CriConfig, clock: Instant) -> Remote {
    Remote::spawn(move |orders, out| run(host, port, config, clock, orders, out))
}

/// Keeps the feedback the driver reads: the measured joints once known, and the rest.
struct Reporter {
    out: watch::Sender<Option<Feedback>>,
    /// The last STATUS's arrival and joints, for the velocities.
    last: Option<(Instant, [f64; 6])>,
    /// The last two STATUS frames had the same joints.
    still: bool,
    trouble: Trouble,
}

impl Reporter {
    fn status(&mut self, status: &RobotStatus) {
        let velocities = match self.last {
            Some((at, q)) if status.received_at > at => {
                let dt = (status.received_at - at).as_secs_f64();
                (0..6).map(|j| (status.joints[j] - q[j]) / dt).collect()
            }
            Some(_) => match &*self.out.borrow() {
                Some(f) => f.velocities.clone(),
                None => vec![0.0; 6],
            },
            None => vec![0.0; 6],
        };
        self.still = self
            .last
            .is_some_and(|(_, q)| (0..6).all(|j| (status.joints[j] - q[j]).abs() < STILL_RAD));
        self.last = Some((status.received_at, status.joints));
        let unavailable = match status.fault() {
            Some(e) => Some(fault_of(&e)),
            None if status.mode != Mode::Joint => {
                Some(fault_of(&CriError::WrongMode(status.mode.clone())))
            }
            None => None,
        };
        self.trouble.note(unavailable.as_ref());
        let positions = status.joints.to_vec();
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

    /// The arm cannot move (the link is down, the STATUS stale). Before the joints are known
    /// there is no feedback to carry it: it is logged.
    fn unavailable(&mut self, fault: Fault) {
        self.trouble.note(Some(&fault));
        self.last = None;
        self.still = false;
        self.out.send_modify(|f| {
            if let Some(f) = f {
                f.unavailable = Some(fault);
                f.velocities.iter_mut().for_each(|v| *v = 0.0);
            }
        });
    }

    fn ended(&mut self, generation: u64, outcome: Result<(), Fault>) {
        self.out.send_modify(|f| {
            if let Some(f) = f {
                f.ended = Some((generation, outcome));
            }
        });
    }
}

/// What stops the robot, as the supervisor sees it: an emergency stop is a stop, the rest
/// faults.
fn fault_of(e: &CriError) -> Fault {
    match e {
        CriError::EmergencyStop => Fault::stopped(e.to_string()),
        _ => Fault::failed(e.to_string()),
    }
}

enum Exit {
    Shutdown,
    Lost(String),
}

async fn run(
    host: String,
    port: u16,
    config: CriConfig,
    clock: Instant,
    mut orders: mpsc::UnboundedReceiver<Order>,
    out: watch::Sender<Option<Feedback>>,
) {
    let mut report = Reporter {
        out,
        last: None,
        still: false,
        trouble: Trouble::default(),
    };
    let address = format!("{host}:{port}");
    loop {
        let connected = tokio::time::timeout(
            CONNECT_TIMEOUT,
            CriClient::connect(&host, port, config.clone()),
        )
        .await
        .unwrap_or_else(|_| {
            Err(CriError::ConnectionLost(format!(
                "connecting to the robot at {address}: no answer within {CONNECT_TIMEOUT:?}"
            )))
        });
        match connected {
            Ok(client) => {
                tracing::info!(robot = %address, "connected over CRI");
                match client.init().await {
                    Ok(_) => tracing::info!(robot = %address, "reset, enabled, in joint mode"),
                    Err(e) => tracing::warn!(robot = %address, "the robot did not get ready: {e}"),
                }
                match serve(&client, clock, &mut orders, &mut report).await {
                    Exit::Shutdown => return,
                    Exit::Lost(reason) => {
                        report.unavailable(fault_of(&CriError::ConnectionLost(reason)));
                    }
                }
            }
            Err(e) => report.unavailable(fault_of(&e)),
        }
        if !offline(&mut orders, &mut report, RECONNECT_PERIOD).await {
            return;
        }
    }
}

/// Waits `period` without a robot, answering orders; false when told to shut down.
async fn offline(
    orders: &mut mpsc::UnboundedReceiver<Order>,
    report: &mut Reporter,
    period: Duration,
) -> bool {
    let until = tokio::time::Instant::now() + period;
    loop {
        tokio::select! {
            _ = tokio::time::sleep_until(until) => return true,
            order = orders.recv() => match order {
                Some(Order::Follow(plan)) => {
                    let why = report
                        .trouble
                        .latest()
                        .cloned()
                        .unwrap_or_else(|| Fault::failed("not connected to the robot"));
                    report.ended(plan.generation, Err(why));
                }
                Some(Order::Hold) => {}
                Some(Order::Shutdown(ack)) => {
                    let _ = ack.send(());
                    return false;
                }
                None => return false,
            },
        }
    }
}

type Tracking<'a> = Pin<Box<dyn Future<Output = Result<FollowReport, CriError>> + Send + 'a>>;

/// Serves orders on one connection until it is lost or the driver shuts down.
async fn serve(
    client: &CriClient,
    clock: Instant,
    orders: &mut mpsc::UnboundedReceiver<Order>,
    report: &mut Reporter,
) -> Exit {
    let mut status = client.status();
    let mut link = client.link();
    let max_speed = client.config().max_speed_rad_s();
    let status_timeout = client.config().status_timeout;
    let mut check = tokio::time::interval(status_timeout / 2);
    // The running motion and, while it runs, its plan's generation and reference.
    let mut motion: Tracking = Box::pin(std::future::pending());
    let mut tracking: Option<(u64, watch::Sender<Reference>)> = None;
    // A motion that settled, until the arm stands still: its generation and deadline. Its end
    // is reported only then, so the joints the driver reports at rest stay where they are and
    // the next trajectory, planned from them, starts exactly there.
    let mut settling: Option<(u64, Instant)> = None;
    let current = status.borrow_and_update().clone();
    if let Some(s) = current {
        report.status(&s);
    }
    loop {
        tokio::select! {
            changed = status.changed() => {
                if changed.is_err() {
                    // The reader ends after marking the link lost, with the reason.
                    let reason = match &*link.borrow() {
                        Link::Lost(reason) => reason.clone(),
                        Link::Up => "the client's reader ended".into(),
                    };
                    return lost(reason, tracking.map(|t| t.0).or(settling.map(|s| s.0)), report);
                }
                let current = status.borrow_and_update().clone();
                if let Some(s) = current {
                    report.status(&s);
                }
                if report.still
                    && let Some((generation, _)) = settling.take()
                {
                    report.ended(generation, Ok(()));
                }
            }
            changed = link.changed() => {
                let state = link.borrow_and_update().clone();
                let reason = match (changed, state) {
                    (_, Link::Lost(reason)) => reason,
                    (Err(_), Link::Up) => "the client's link watch ended".into(),
                    (Ok(()), Link::Up) => continue,
                };
                return lost(reason, tracking.map(|t| t.0).or(settling.map(|s| s.0)), report);
            }
            _ = check.tick() => {
                let age = status.borrow().as_ref().map(|s| s.received_at.elapsed());
                if let Some(age) = age.filter(|age| *age > status_timeout) {
                    report.unavailable(fault_of(&CriError::StatusTimeout(age)));
                }
                if let Some((generation, deadline)) = settling
                    && Instant::now() > deadline
                {
                    tracing::warn!("the arm did not stand still within {STILL_TIMEOUT:?} of settling");
                    settling = None;
                    report.ended(generation, Ok(()));
                }
            }
            result = &mut motion, if tracking.is_some() => {
                let (generation, _) = tracking.take().expect("checked by the guard");
                motion = Box::pin(std::future::pending());
                match result {
                    Ok(r) => {
                        tracing::debug!(
                            generation,
                            max_tracking_error_deg = r.max_tracking_error_rad.to_degrees(),
                            final_error_deg = r.final_error_rad.to_degrees(),
                            "settled"
                        );
                        settling = Some((generation, Instant::now() + STILL_TIMEOUT));
                    }
                    // Asked for: the supervisor knows.
                    Err(CriError::Stopped) => {}
                    Err(e) => {
                        tracing::warn!(generation, "the motion failed: {e}");
                        report.ended(generation, Err(fault_of(&e)));
                    }
                }
            }
            order = orders.recv() => match order {
                Some(Order::Follow(plan)) => match reference(&plan, clock, &max_speed) {
                    Ok(r) if tracking.is_none() => {
                        settling = None;
                        let (tx, rx) = watch::channel(r);
                        motion = Box::pin(client.track(rx));
                        tracking = Some((plan.generation, tx));
                    }
                    Ok(r) => {
                        if let Some((generation, tx)) = &mut tracking {
                            *generation = plan.generation;
                            tx.send_replace(r);
                        }
                    }
                    Err(e) => report.ended(plan.generation, Err(fault_of(&e))),
                },
                Some(Order::Hold) => {
                    stop(client).await;
                    tracking = None;
                    settling = None;
                    motion = Box::pin(std::future::pending());
                }
                Some(Order::Shutdown(ack)) => {
                    stop_and_confirm(client, &mut status, report).await;
                    let _ = ack.send(());
                    return Exit::Shutdown;
                }
                None => {
                    stop_and_confirm(client, &mut status, report).await;
                    return Exit::Shutdown;
                }
            },
        }
    }
}

/// The link is gone: the motion of `generation`, if one ran, ends with the reason.
fn lost(reason: String, generation: Option<u64>, report: &mut Reporter) -> Exit {
    if let Some(generation) = generation {
        let e = CriError::ConnectionLost(reason.clone());
        report.ended(generation, Err(fault_of(&e)));
    }
    Exit::Lost(reason)
}

/// Stops the robot and waits (up to [`STILL_TIMEOUT`]) for its STATUS to show it stands still.
async fn stop_and_confirm(
    client: &CriClient,
    status: &mut watch::Receiver<Option<RobotStatus>>,
    report: &mut Reporter,
) {
    stop(client).await;
    report.still = false;
    let confirmed = tokio::time::timeout(STILL_TIMEOUT, async {
        while !report.still {
            if status.changed().await.is_err() {
                return;
            }
            let current = status.borrow_and_update().clone();
            if let Some(s) = current {
                report.status(&s);
            }
        }
    })
    .await;
    match confirmed {
        Ok(()) if report.still => tracing::info!("the robot stands still"),
        _ => tracing::warn!("the robot did not show it stands still within {STILL_TIMEOUT:?}"),
    }
}

async fn stop(client: &CriClient) {
    if let Err(e) = client.stop().await {
        tracing::warn!("sending the stop to the robot: {e}");
    }
}

/// The plan as the client follows it: its points on the client's clock.
fn reference(
    plan: &Arc<Plan>,
    clock: Instant,
    max_speed: &[f64; 6],
) -> Result<Reference, CriError> {
    Ok(Reference {
        origin: clock + Duration::from_secs_f64(plan.origin_s.max(0.0)),
        trajectory: Trajectory::new(&plan.points, max_speed)?,
    })
}
