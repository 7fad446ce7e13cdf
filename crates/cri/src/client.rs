//! An async CRI client over TCP (tokio): [`CriClient::connect`] starts a reader task that
//! parses the robot's frames into the latest [`RobotStatus`] (a `tokio::sync::watch`) and a
//! keep-alive task that sends a zero `ALIVEJOG` every period while no motion runs;
//! [`CriClient::init`] sends Connect, Reset, Enable and MotionTypeJoint and waits until the
//! robot is ready; [`CriClient::follow`] follows a time-parameterised joint trajectory by
//! sending `ALIVEJOG` velocities every period (see [`crate::control`]) and holds still at its
//! end, and [`CriClient::track`] does the same for a reference the caller may replace while the
//! arm moves (a splice); [`CriClient::stop`] sends a zero jog and `CMD Move Stop` at once. A dropped connection,
//! a stale status, an emergency stop, a robot error or a blocking kinematics state ends a
//! motion with a [`CriError`] naming it.

use crate::control::{self, JOINTS, Trajectory, TrajectoryError};
use crate::protocol::{self, Command, Counter, ErrorState, FrameSplitter, KinState, Message, Mode};
use parking_lot::Mutex;
use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use thiserror::Error;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio::net::tcp::{OwnedReadHalf, OwnedWriteHalf};
use tokio::sync::{oneshot, watch};
use tokio::task::JoinHandle;
use tokio::time::{MissedTickBehavior, interval, timeout};
use tracing::{debug, warn};

/// How the client drives the robot.
#[derive(Debug, Clone, PartialEq)]
pub struct CriConfig {
    /// Each joint's maximum speed, °/s: what a 100 % jog means. The Mover6's (CPRog
    /// `CPR_Mover6.xml`): 30, 30, 30, 30, 40, 100.
    pub max_speed_deg_s: [f64; JOINTS],
    /// Added to the robot's joint angles to give the model's (`model = robot + offset`), °.
    pub joint_offsets_deg: [f64; JOINTS],
    /// The control and keep-alive period (20 Hz).
    pub period: Duration,
    /// Proportional gain on the position error, 1/s.
    pub kp_per_s: f64,
    /// How long a command may wait for its CMDACK or CMDERROR.
    pub ack_timeout: Duration,
    /// How long [`CriClient::init`] waits for the robot to be ready after Enable.
    pub ready_timeout: Duration,
    /// A motion fails when the newest STATUS is older than this.
    pub status_timeout: Duration,
    /// A write to the socket taking longer than this counts as a lost connection.
    pub write_timeout: Duration,
    /// A motion fails when a joint lags its reference by more than this, °.
    pub max_tracking_error_deg: f64,
    /// A motion is done when every joint is this close to the trajectory's end, °.
    pub settle_tolerance_deg: f64,
    /// How long after the trajectory's end a motion may take to settle.
    pub settle_timeout: Duration,
    /// A trajectory must start this close to where the arm is, °.
    pub start_tolerance_deg: f64,
    /// Send `CMD SetActive true` in [`CriClient::init`] (newer Robot Control versions give
    /// motion control to one client at a time).
    pub request_active_control: bool,
}

impl Default for CriConfig {
    fn default() -> Self {
        Self {
            max_speed_deg_s: [30.0, 30.0, 30.0, 30.0, 40.0, 100.0],
            joint_offsets_deg: [0.0; JOINTS],
            period: Duration::from_millis(50),
            kp_per_s: 4.0,
            ack_timeout: Duration::from_secs(2),
            ready_timeout: Duration::from_secs(5),
            status_timeout: Duration::from_millis(500),
            write_timeout: Duration::from_secs(1),
            max_tracking_error_deg: 5.0,
            settle_tolerance_deg: 0.1,
            settle_timeout: Duration::from_secs(2),
            start_tolerance_deg: 2.0,
            request_active_control: false,
        }
    }
}

impl CriConfig {
    /// [`CriConfig::max_speed_deg_s`] in rad/s: the limits a [`Trajectory`] is checked against.
    pub fn max_speed_rad_s(&self) -> [f64; JOINTS] {
        self.max_speed_deg_s.map(f64::to_radians)
    }
}

/// The robot's latest state, from its STATUS frames (a segment a frame lacks keeps its last
/// value). Published once a STATUS has carried joint positions.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotStatus {
    /// Measured joint positions (POSJOINTCURRENT), model radians.
    pub joints: [f64; JOINTS],
    /// The controller's set-points (POSJOINTSETPOINT), model radians.
    pub setpoint: [f64; JOINTS],
    /// `Other("unknown")` until a MODE segment arrives.
    pub mode: Mode,
    pub estop_active: bool,
    pub main_relay: bool,
    pub error: ErrorState,
    pub kinstate: KinState,
    pub override_percent: f64,
    /// When this STATUS arrived.
    pub received_at: Instant,
    /// STATUS frames received on this connection.
    pub frames: u64,
}

impl RobotStatus {
    /// What stops the robot from moving, if anything: an emergency stop, an error, a blocking
    /// kinematics state (in that order).
    pub fn fault(&self) -> Option<CriError> {
        if self.estop_active {
            Some(CriError::EmergencyStop)
        } else if self.error.is_error() {
            Some(CriError::RobotError(self.error.describe()))
        } else if self.kinstate.blocks_motion() {
            Some(CriError::Kinematics(self.kinstate))
        } else {
            None
        }
    }

    fn merge(
        previous: Option<&RobotStatus>,
        status: &protocol::Status,
        offsets_deg: &[f64; JOINTS],
        received_at: Instant,
    ) -> Option<RobotStatus> {
        let to_model = |deg: &Vec<f64>| -> [f64; JOINTS] {
            std::array::from_fn(|j| (deg[j] + offsets_deg[j]).to_radians())
        };
        let joints = match (&status.joints_current_deg, previous) {
            (Some(deg), _) => to_model(deg),
            (None, Some(p)) => p.joints,
            (None, None) => return None,
        };
        let estop = status.estop;
        Some(RobotStatus {
            joints,
            setpoint: status
                .joints_setpoint_deg
                .as_ref()
                .map(to_model)
                .or(previous.map(|p| p.setpoint))
                .unwrap_or(joints),
            mode: status
                .mode
                .clone()
                .or(previous.map(|p| p.mode.clone()))
                .unwrap_or(Mode::Other("unknown".into())),
            estop_active: estop
                .map(|e| e.active())
                .or(previous.map(|p| p.estop_active))
                .unwrap_or(false),
            main_relay: estop
                .map(|e| e.main_relay())
                .or(previous.map(|p| p.main_relay))
                .unwrap_or(false),
            error: status
                .error
                .clone()
                .or(previous.map(|p| p.error.clone()))
                .unwrap_or_default(),
            kinstate: status
                .kinstate
                .or(previous.map(|p| p.kinstate))
                .unwrap_or_default(),
            override_percent: status
                .override_percent
                .or(previous.map(|p| p.override_percent))
                .unwrap_or(100.0),
            received_at,
            frames: previous.map_or(0, |p| p.frames) + 1,
        })
    }
}

/// The state of the TCP link.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Link {
    Up,
    /// Lost, and why (the first reason seen).
    Lost(String),
}

/// What went wrong.
#[derive(Debug, Error)]
pub enum CriError {
    #[error("connecting to the robot at {addr}: {source}")]
    Connect {
        addr: String,
        source: std::io::Error,
    },
    #[error("connection to the robot lost: {0}")]
    ConnectionLost(String),
    #[error("no STATUS from the robot for {0:?}")]
    StatusTimeout(Duration),
    #[error("the robot's emergency stop is active")]
    EmergencyStop,
    #[error("the robot reports an error: {0}")]
    RobotError(String),
    #[error("the robot's kinematics state blocks motion: {0}")]
    Kinematics(KinState),
    #[error("the robot is in {0} mode, joint mode is needed")]
    WrongMode(Mode),
    #[error("the robot refused `{command}`: {reason}")]
    CommandRefused { command: String, reason: String },
    #[error("no answer to `{command}` within {timeout:?}")]
    AckTimeout { command: String, timeout: Duration },
    #[error("invalid trajectory: {0}")]
    Trajectory(#[from] TrajectoryError),
    #[error(
        "the trajectory starts {offset_deg:.2}° from the arm on joint {joint} (allowed {allowed_deg}°)"
    )]
    StartTooFar {
        joint: usize,
        offset_deg: f64,
        allowed_deg: f64,
    },
    #[error("joint {joint} is {error_deg:.2}° off its reference (allowed {allowed_deg}°)")]
    Tracking {
        joint: usize,
        error_deg: f64,
        allowed_deg: f64,
    },
    #[error(
        "the arm did not settle within {timeout:?} of the trajectory's end: {error_deg:.3}° off"
    )]
    NotSettled { timeout: Duration, error_deg: f64 },
    #[error("another motion is running")]
    Busy,
    #[error("the motion was stopped")]
    Stopped,
}

/// How a followed trajectory went.
#[derive(Debug, Clone, PartialEq)]
pub struct FollowReport {
    /// Largest difference between a measured position and the reference at the time it was
    /// received, over all joints and the whole motion, radians.
    pub max_tracking_error_rad: f64,
    /// The joint (1-based) where it occurred.
    pub max_tracking_error_joint: usize,
    /// Largest difference from the trajectory's end when it settled, radians.
    pub final_error_rad: f64,
    /// From the first jog to settling.
    pub duration: Duration,
    /// `ALIVEJOG` frames the motion sent.
    pub jogs_sent: u64,
}

/// What [`CriClient::track`] follows: a trajectory (model radians against seconds) on a clock
/// that starts at `origin`.
#[derive(Debug, Clone, PartialEq)]
pub struct Reference {
    pub origin: Instant,
    pub trajectory: Trajectory,
}

struct Writer {
    half: OwnedWriteHalf,
    counter: Counter,
    /// Bumped by every stop; a motion started under another value may no longer jog.
    stop_epoch: u64,
}

/// A CMDERROR: the robot refused a command, for this reason.
#[derive(Debug, Error)]
#[error("{0}")]
struct Refusal(String);

type Pending = HashMap<u16, oneshot::Sender<Result<(), Refusal>>>;

struct Shared {
    writer: tokio::sync::Mutex<Writer>,
    pending: Mutex<Pending>,
    motion_active: AtomicBool,
    link: watch::Sender<Link>,
    write_timeout: Duration,
}

impl Shared {
    /// Marks the link lost (keeping the first reason) and returns the reason it was lost for.
    fn lose(&self, reason: String) -> String {
        self.link.send_if_modified(|link| {
            if *link == Link::Up {
                *link = Link::Lost(reason.clone());
                true
            } else {
                false
            }
        });
        match &*self.link.borrow() {
            Link::Lost(first) => first.clone(),
            Link::Up => reason,
        }
    }

    fn lost_reason(&self) -> Option<String> {
        match &*self.link.borrow() {
            Link::Lost(reason) => Some(reason.clone()),
            Link::Up => None,
        }
    }

    /// Writes the bodies as consecutive frames in one write, with the writer held.
    async fn write_locked(&self, w: &mut Writer, bodies: &[(u16, String)]) -> Result<(), CriError> {
        if let Some(reason) = self.lost_reason() {
            return Err(CriError::ConnectionLost(reason));
        }
        let bytes: String = bodies.iter().map(|(n, b)| protocol::frame(*n, b)).collect();
        let reason = match timeout(self.write_timeout, w.half.write_all(bytes.as_bytes())).await {
            Ok(Ok(())) => return Ok(()),
            Ok(Err(e)) => format!("writing to the robot: {e}"),
            Err(_) => format!("writing to the robot took over {:?}", self.write_timeout),
        };
        Err(CriError::ConnectionLost(self.lose(reason)))
    }

    /// Sends one `ALIVEJOG`; with `epoch`, only if no stop came since that epoch.
    async fn send_jog(&self, percent: &[f64; JOINTS], epoch: Option<u64>) -> Result<(), CriError> {
        let mut w = self.writer.lock().await;
        if epoch.is_some_and(|e| e != w.stop_epoch) {
            return Err(CriError::Stopped);
        }
        let n = w.counter.next_value();
        self.write_locked(&mut w, &[(n, protocol::alive_jog(percent))])
            .await
    }
}

/// Clears the motion flag when a motion ends, however it ends (the keep-alive then sends zero
/// jog within a period even if the motion's future was dropped).
struct MotionGuard<'a>(&'a AtomicBool);

impl<'a> MotionGuard<'a> {
    fn take(flag: &'a AtomicBool) -> Result<Self, CriError> {
        flag.compare_exchange(false, true, Ordering::AcqRel, Ordering::Acquire)
            .map(|_| Self(flag))
            .map_err(|_| CriError::Busy)
    }
}

impl Drop for MotionGuard<'_> {
    fn drop(&mut self) {
        self.0.store(false, Ordering::Release);
    }
}

/// A connection to one robot controller. Dropping it ends its tasks and closes the socket.
pub struct CriClient {
    shared: Arc<Shared>,
    status: watch::Receiver<Option<RobotStatus>>,
    link: watch::Receiver<Link>,
    tasks: Vec<JoinHandle<()>>,
    config: CriConfig,
    peer: SocketAddr,
}

impl Drop for CriClient {
    fn drop(&mut self) {
        for task in &self.tasks {
            task.abort();
        }
    }
}

impl CriClient {
    /// Connects to the controller at `host:port` ([`protocol::DEFAULT_PORT`] is 3920) and starts
    /// the reader and keep-alive tasks.
    pub async fn connect(host: &str, port: u16, config: CriConfig) -> Result<Self, CriError> {
        let addr = format!("{host}:{port}");
        let stream = TcpStream::connect(&addr)
            .await
            .map_err(|source| CriError::Connect {
                addr: addr.clone(),
                source,
            })?;
        let peer = stream.peer_addr().map_err(|source| CriError::Connect {
            addr: addr.clone(),
            source,
        })?;
        // Small frames at 20 Hz: no Nagle delay.
        stream
            .set_nodelay(true)
            .map_err(|source| CriError::Connect { addr, source })?;
        let (read, write) = stream.into_split();
        let (link_tx, link) = watch::channel(Link::Up);
        let (status_tx, status) = watch::channel(None);
        let shared = Arc::new(Shared {
            writer: tokio::sync::Mutex::new(Writer {
                half: write,
                counter: Counter::default(),
                stop_epoch: 0,
            }),
            pending: Mutex::new(HashMap::new()),
            motion_active: AtomicBool::new(false),
            link: link_tx,
            write_timeout: config.write_timeout,
        });
        let reader = tokio::spawn(read_loop(
            read,
            shared.clone(),
            status_tx,
            config.joint_offsets_deg,
        ));
        let keep_alive = tokio::spawn(keep_alive(shared.clone(), config.period));
        Ok(Self {
            shared,
            status,
            link,
            tasks: vec![reader, keep_alive],
            config,
            peer,
        })
    }

    /// The robot's address.
    pub fn peer(&self) -> SocketAddr {
        self.peer
    }

    /// The configuration in use.
    pub fn config(&self) -> &CriConfig {
        &self.config
    }

    /// The latest status (`None` until the first STATUS with joint positions).
    pub fn status(&self) -> watch::Receiver<Option<RobotStatus>> {
        self.status.clone()
    }

    /// The link's state.
    pub fn link(&self) -> watch::Receiver<Link> {
        self.link.clone()
    }

    /// Sends a command and waits for its CMDACK (or CMDERROR, a refusal).
    pub async fn command(&self, command: Command) -> Result<(), CriError> {
        let body = command.body();
        let (tx, rx) = oneshot::channel();
        let n = {
            let mut w = self.shared.writer.lock().await;
            let n = w.counter.next_value();
            self.shared.pending.lock().insert(n, tx);
            if let Err(e) = self.shared.write_locked(&mut w, &[(n, body.clone())]).await {
                self.shared.pending.lock().remove(&n);
                return Err(e);
            }
            n
        };
        debug!(counter = n, command = %body, "sent");
        match timeout(self.config.ack_timeout, rx).await {
            Ok(Ok(Ok(()))) => Ok(()),
            Ok(Ok(Err(Refusal(reason)))) => Err(CriError::CommandRefused {
                command: body,
                reason,
            }),
            Ok(Err(_)) => Err(CriError::ConnectionLost(
                self.shared
                    .lost_reason()
                    .unwrap_or_else(|| "the reader stopped".into()),
            )),
            Err(_) => {
                self.shared.pending.lock().remove(&n);
                Err(CriError::AckTimeout {
                    command: body,
                    timeout: self.config.ack_timeout,
                })
            }
        }
    }

    /// Readies the robot for motion: Connect, SetActive (if configured), Reset, Enable,
    /// MotionTypeJoint, each acknowledged; then waits until a STATUS shows no fault and joint
    /// mode. Fails with the refusal, or with the fault still present at the deadline.
    pub async fn init(&self) -> Result<RobotStatus, CriError> {
        self.command(Command::Connect).await?;
        if self.config.request_active_control {
            self.command(Command::SetActive(true)).await?;
        }
        self.command(Command::Reset).await?;
        self.command(Command::Enable).await?;
        self.command(Command::MotionTypeJoint).await?;
        self.wait_ready().await
    }

    /// Switches the motors off.
    pub async fn disable(&self) -> Result<(), CriError> {
        self.command(Command::Disable).await
    }

    /// Stops at once: a zero jog and `CMD Move Stop` in one write; a running
    /// [`follow`](Self::follow) ends with [`CriError::Stopped`] and sends no further jog.
    /// Does not wait for the Move Stop's answer.
    pub async fn stop(&self) -> Result<(), CriError> {
        let mut w = self.shared.writer.lock().await;
        w.stop_epoch += 1;
        let jog = w.counter.next_value();
        let stop = w.counter.next_value();
        self.shared
            .write_locked(
                &mut w,
                &[
                    (jog, protocol::alive_jog(&[0.0; JOINTS])),
                    (stop, Command::MoveStop.body()),
                ],
            )
            .await
    }

    /// Follows `(t_s, joints_rad)` points from now, by velocity jogging every period, and holds
    /// still at the end once every joint is within the settle tolerance. The trajectory must be
    /// within the joint speed limits and start where the arm is.
    pub async fn follow(&self, points: &[(f64, Vec<f64>)]) -> Result<FollowReport, CriError> {
        let trajectory = Trajectory::new(points, &self.config.max_speed_rad_s())?;
        // The sender stays alive until the motion ends: nothing replaces the reference.
        let (_reference, rx) = watch::channel(Reference {
            origin: Instant::now(),
            trajectory,
        });
        self.track(rx).await
    }

    /// Follows the newest [`Reference`] in `reference` by velocity jogging every period, as
    /// [`follow`](Self::follow) does one trajectory: the caller may replace it while the arm
    /// moves (a splice, or a new trajectory from where the reference is), and the motion ends
    /// once the newest reference's end has passed and every joint is within the settle
    /// tolerance of it. Where the reference is now must be within the start tolerance of the
    /// arm when the motion begins.
    pub async fn track(
        &self,
        reference: watch::Receiver<Reference>,
    ) -> Result<FollowReport, CriError> {
        let epoch = self.shared.writer.lock().await.stop_epoch;
        let status = self.ready_now()?;
        let here = {
            let r = reference.borrow();
            r.trajectory.position(
                Instant::now()
                    .saturating_duration_since(r.origin)
                    .as_secs_f64(),
            )
        };
        for (j, (r, q)) in here.iter().zip(&status.joints).enumerate() {
            let offset = (r - q).abs().to_degrees();
            if offset > self.config.start_tolerance_deg {
                return Err(CriError::StartTooFar {
                    joint: j + 1,
                    offset_deg: offset,
                    allowed_deg: self.config.start_tolerance_deg,
                });
            }
        }
        let _guard = MotionGuard::take(&self.shared.motion_active)?;
        let result = self.run(&reference, epoch).await;
        if !matches!(
            result,
            Err(CriError::Stopped) | Err(CriError::ConnectionLost(_))
        ) {
            // Hold still now rather than at the keep-alive's next tick.
            if let Err(e) = self.shared.send_jog(&[0.0; JOINTS], None).await {
                warn!("sending the zero jog after a motion: {e}");
            }
        }
        result
    }

    async fn run(
        &self,
        reference: &watch::Receiver<Reference>,
        epoch: u64,
    ) -> Result<FollowReport, CriError> {
        let config = &self.config;
        let max_speed = config.max_speed_rad_s();
        let dt = config.period.as_secs_f64();
        let mut status_rx = self.status.clone();
        let mut link_rx = self.link.clone();
        let mut tick = interval(config.period);
        tick.set_missed_tick_behavior(MissedTickBehavior::Delay);
        let started = Instant::now();
        let mut commanded = [0.0; JOINTS];
        let mut max_error: (f64, usize) = (0.0, 1);
        let mut last_checked_frame = 0;
        let mut jogs_sent = 0;
        loop {
            let jog_now = tokio::select! {
                _ = tick.tick() => true,
                changed = status_rx.changed() => {
                    if changed.is_err() {
                        return Err(self.lost());
                    }
                    false
                }
                changed = link_rx.changed() => {
                    if changed.is_err() {
                        return Err(self.lost());
                    }
                    false
                }
            };
            if let Link::Lost(reason) = &*link_rx.borrow() {
                return Err(CriError::ConnectionLost(reason.clone()));
            }
            let Some(status) = status_rx.borrow().clone() else {
                return Err(CriError::StatusTimeout(started.elapsed()));
            };
            let now = Instant::now();
            let age = now.saturating_duration_since(status.received_at);
            if age > config.status_timeout {
                return Err(CriError::StatusTimeout(age));
            }
            if let Some(fault) = status.fault() {
                return Err(fault);
            }
            if status.mode != Mode::Joint {
                return Err(CriError::WrongMode(status.mode));
            }
            // A copy: the borrow must not be held across the jog's write.
            let Reference { origin, trajectory } = reference.borrow().clone();
            if status.frames != last_checked_frame {
                last_checked_frame = status.frames;
                let measured_at = status
                    .received_at
                    .saturating_duration_since(origin)
                    .as_secs_f64();
                let expected = trajectory.position(measured_at);
                for (j, (r, q)) in expected.iter().zip(&status.joints).enumerate() {
                    let error = (r - q).abs();
                    if error > max_error.0 {
                        max_error = (error, j + 1);
                    }
                    if error.to_degrees() > config.max_tracking_error_deg {
                        return Err(CriError::Tracking {
                            joint: j + 1,
                            error_deg: error.to_degrees(),
                            allowed_deg: config.max_tracking_error_deg,
                        });
                    }
                }
            }
            if !jog_now {
                continue;
            }
            let t = now.saturating_duration_since(origin).as_secs_f64();
            let estimate =
                control::estimate_position(&status.joints, &commanded, age.as_secs_f64());
            if t >= trajectory.duration() {
                let end = trajectory.end();
                let off = (0..JOINTS)
                    .map(|j| (end[j] - status.joints[j]).abs())
                    .fold(0.0, f64::max);
                if off.to_degrees() <= config.settle_tolerance_deg {
                    return Ok(FollowReport {
                        max_tracking_error_rad: max_error.0,
                        max_tracking_error_joint: max_error.1,
                        final_error_rad: off,
                        duration: started.elapsed(),
                        jogs_sent,
                    });
                }
                if t > trajectory.duration() + config.settle_timeout.as_secs_f64() {
                    return Err(CriError::NotSettled {
                        timeout: config.settle_timeout,
                        error_deg: off.to_degrees(),
                    });
                }
            }
            let jog = control::jog_command(
                &trajectory.position(t),
                &trajectory.velocity_over(t, dt),
                &estimate,
                &max_speed,
                status.override_percent,
                config.kp_per_s,
            );
            self.shared.send_jog(&jog, Some(epoch)).await?;
            jogs_sent += 1;
            commanded = control::jog_velocity(&jog, &max_speed, status.override_percent);
        }
    }

    fn lost(&self) -> CriError {
        CriError::ConnectionLost(
            self.shared
                .lost_reason()
                .unwrap_or_else(|| "the reader stopped".into()),
        )
    }

    /// The current status if the robot can move now.
    fn ready_now(&self) -> Result<RobotStatus, CriError> {
        if let Some(reason) = self.shared.lost_reason() {
            return Err(CriError::ConnectionLost(reason));
        }
        let status = self
            .status
            .borrow()
            .clone()
            .ok_or(CriError::StatusTimeout(self.config.status_timeout))?;
        let age = status.received_at.elapsed();
        if age > self.config.status_timeout {
            return Err(CriError::StatusTimeout(age));
        }
        if let Some(fault) = status.fault() {
            return Err(fault);
        }
        if status.mode != Mode::Joint {
            return Err(CriError::WrongMode(status.mode));
        }
        Ok(status)
    }

    async fn wait_ready(&self) -> Result<RobotStatus, CriError> {
        let deadline = tokio::time::Instant::now() + self.config.ready_timeout;
        let mut rx = self.status.clone();
        loop {
            let result = self.ready_now();
            let retry = matches!(
                result,
                Err(CriError::StatusTimeout(_))
                    | Err(CriError::EmergencyStop)
                    | Err(CriError::RobotError(_))
                    | Err(CriError::Kinematics(_))
                    | Err(CriError::WrongMode(_))
            );
            if !retry || tokio::time::Instant::now() >= deadline {
                return result;
            }
            match tokio::time::timeout_at(deadline, rx.changed()).await {
                Ok(Ok(())) | Err(_) => {}
                Ok(Err(_)) => return Err(self.lost()),
            }
        }
    }
}

async fn read_loop(
    mut half: OwnedReadHalf,
    shared: Arc<Shared>,
    status_tx: watch::Sender<Option<RobotStatus>>,
    offsets_deg: [f64; JOINTS],
) {
    let mut splitter = FrameSplitter::default();
    let mut buffer = vec![0u8; 16 * 1024];
    let reason = loop {
        match half.read(&mut buffer).await {
            Ok(0) => break "the robot closed the connection".to_string(),
            Ok(n) => splitter.push(&buffer[..n]),
            Err(e) => break format!("reading from the robot: {e}"),
        }
        while let Some(text) = splitter.next_frame() {
            match protocol::parse_frame(&text) {
                Ok(frame) => handle(frame.message, &shared, &status_tx, &offsets_deg),
                Err(e) => warn!("unparsable frame from the robot ({e}): {text:.200}"),
            }
        }
    };
    let reason = shared.lose(reason);
    debug!("reader ends: {reason}");
    // Waiting commands see their sender dropped and report the lost link.
    shared.pending.lock().clear();
}

fn handle(
    message: Message,
    shared: &Shared,
    status_tx: &watch::Sender<Option<RobotStatus>>,
    offsets_deg: &[f64; JOINTS],
) {
    match message {
        Message::Status(status) => {
            let now = Instant::now();
            status_tx.send_if_modified(|latest| {
                match RobotStatus::merge(latest.as_ref(), &status, offsets_deg, now) {
                    Some(merged) => {
                        *latest = Some(merged);
                        true
                    }
                    None => false,
                }
            });
        }
        Message::CmdAck { counter } => answer(shared, counter, Ok(())),
        Message::CmdError {
            counter: Some(counter),
            reason,
        } => answer(shared, counter, Err(Refusal(reason))),
        Message::CmdError {
            counter: None,
            reason,
        } => warn!("CMDERROR without a counter: {reason}"),
        Message::ExecError(reason) => warn!("EXECERROR: {reason}"),
        Message::ExecAck | Message::ExecEnd => debug!("{message:?}"),
        Message::Unknown { kind, body } => debug!("{kind}: {body:.200}"),
    }
}

fn answer(shared: &Shared, counter: u16, result: Result<(), Refusal>) {
    if let Some(tx) = shared.pending.lock().remove(&counter) {
        // The command may have timed out and gone.
        let _ = tx.send(result);
    }
}

async fn keep_alive(shared: Arc<Shared>, period: Duration) {
    let mut tick = interval(period);
    tick.set_missed_tick_behavior(MissedTickBehavior::Delay);
    loop {
        tick.tick().await;
        if shared.motion_active.load(Ordering::Acquire) {
            continue;
        }
        if let Err(e) = shared.send_jog(&[0.0; JOINTS], None).await {
            debug!("keep-alive ends: {e}");
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::{AxisErrors, Estop};

    fn raw(current_deg: Option<Vec<f64>>) -> protocol::Status {
        protocol::Status {
            joints_current_deg: current_deg,
            ..Default::default()
        }
    }

    #[test]
    fn status_needs_positions_then_merges_segments() {
        let now = Instant::now();
        let offsets = [0.0, 0.0, 90.0, 0.0, 0.0, 0.0];
        assert!(RobotStatus::merge(None, &raw(None), &offsets, now).is_none());
        let first = RobotStatus::merge(
            None,
            &raw(Some(vec![10.0, 0.0, -90.0, 0.0, 0.0, 0.0, 0.0])),
            &offsets,
            now,
        )
        .unwrap();
        assert!((first.joints[0] - 10f64.to_radians()).abs() < 1e-12);
        assert_eq!(first.joints[2], 0.0);
        assert_eq!(first.mode, Mode::Other("unknown".into()));
        assert!(first.fault().is_none());
        let update = protocol::Status {
            mode: Some(Mode::Joint),
            estop: Some(Estop(0)),
            error: Some(ErrorState {
                summary: "NoError".into(),
                axes: vec![AxisErrors(0); 6],
            }),
            ..Default::default()
        };
        let second = RobotStatus::merge(Some(&first), &update, &offsets, now).unwrap();
        assert_eq!(second.joints, first.joints);
        assert_eq!(second.mode, Mode::Joint);
        assert_eq!(second.frames, 2);
        assert!(matches!(second.fault(), Some(CriError::EmergencyStop)));
        let error = protocol::Status {
            estop: Some(Estop(3)),
            error: Some(ErrorState {
                summary: "Lag".into(),
                axes: vec![AxisErrors(0), AxisErrors(16)],
            }),
            ..Default::default()
        };
        let third = RobotStatus::merge(Some(&second), &error, &offsets, now).unwrap();
        let fault = third.fault().unwrap();
        assert_eq!(
            fault.to_string(),
            "the robot reports an error: Lag (A2: position lag)"
        );
        let kin = protocol::Status {
            error: Some(ErrorState::default()),
            kinstate: Some(KinState(14)),
            ..Default::default()
        };
        let fourth = RobotStatus::merge(Some(&third), &kin, &offsets, now).unwrap();
        assert!(matches!(
            fourth.fault(),
            Some(CriError::Kinematics(KinState(14)))
        ));
    }

    #[test]
    fn default_config_is_the_mover6_at_20_hz() {
        let c = CriConfig::default();
        assert_eq!(c.max_speed_deg_s, [30.0, 30.0, 30.0, 30.0, 40.0, 100.0]);
        assert_eq!(c.period, Duration::from_millis(50));
        assert!((c.max_speed_rad_s()[5] - 100f64.to_radians()).abs() < 1e-12);
    }
}
