//! The arm driver's bus loop: commands in on `arm/command`, state out on `arm/state` at
//! `[arm] rate_hz`; the [`Supervisor`] checks, splices and times the trajectories and the
//! [`Plant`] the cell file names (`[arm] driver`) moves the joints. For a cell with a `[base]`
//! section, also the simulated mobile base: `base/command` in, `base/state` out. On SIGTERM or
//! Ctrl-C it stops the arm, publishes a last state, closes the session and returns.

use crate::command_gaps::CommandGaps;
use crate::config::{Backend, Driver};
use crate::plant::{Plant, SimPlant};
use crate::sim_base::SimBase;
use crate::supervisor::{Motion, Supervisor};
use crate::{cri_plant, ros2_plant};
use anyhow::Context;
use edgetrace_bus::{Bus, Header, Shutdown, clock, keys};
use edgetrace_proto::pose_from_isometry;
use edgetrace_proto::v1::{
    ArmCommand, ArmState, ArmStatus, BaseCommand, BaseState, BaseStatus, EmergencyStop,
    arm_command::Command,
};
use edgetrace_robot::base::{BaseSettings, Pose2};
use edgetrace_robot::robot::RobotModel;
use edgetrace_sim::errors::{ErrorSource, SimSection, TrueWorld};
use std::path::Path;
use std::time::{Duration, Instant};

/// The `[arm]` section, where tests/deploy_configs.rs looks for it.
pub use crate::config::ArmConfig;

/// What the arm-driver runs with, read from the cell file.
pub struct ArmDriver {
    pub robot: RobotModel,
    pub arm: ArmConfig,
    /// A simulated mobile base, for a cell with a `[base]` section.
    pub base: Option<BaseSettings>,
    pub t_world_base: nalgebra::Isometry3<f64>,
    /// The simulated arm in a true world (`[sim.errors]` with the "stamping" source): its
    /// states are stamped when a driver would receive them, after they were sampled.
    pub stamping: Option<TrueWorld>,
}

impl ArmDriver {
    pub fn load(config_path: &Path, common: &edgetrace_cell::CellCommon) -> anyhow::Result<Self> {
        let arm: ArmConfig = edgetrace_cell::section(config_path, "arm")?;
        let base: Option<BaseSettings> = edgetrace_cell::section(config_path, "base")?;
        if let Some(s) = &base {
            s.validate()?;
        }
        let robot = RobotModel::load(common.robot.source())?;
        let sim: SimSection = edgetrace_cell::section(config_path, "sim")?;
        let stamping = match sim.errors {
            Some(errors) if errors.includes(ErrorSource::Stamping) => {
                anyhow::ensure!(
                    arm.driver == Driver::Sim,
                    "[sim.errors] source \"stamping\" applies to the simulated arm (driver = \"sim\") \
                     only, not \"{}\": a real arm's driver stamps its states itself",
                    format!("{:?}", arm.driver).to_lowercase()
                );
                Some(errors.draw(robot.dof())?)
            }
            _ => None,
        };
        Ok(Self {
            robot,
            arm,
            base,
            t_world_base: common.robot.t_world_base.isometry(),
            stamping,
        })
    }
}

/// Runs the service until SIGTERM or Ctrl-C; once it is up, `ready` learns where it listens.
pub async fn run(config_path: &Path, ready: &edgetrace_bus::ReadyFile) -> anyhow::Result<()> {
    let shutdown = Shutdown::on_signals().context("listening for SIGTERM and SIGINT")?;
    let common = edgetrace_cell::load_common(config_path)?;
    let driver = ArmDriver::load(config_path, &common)?;
    let bus = Bus::open(&common.bus, &common.cell).await?;
    serve(bus, driver, shutdown, ready).await
}

/// Drives the cell's arm (and simulated base) from `bus` until `shutdown` fires; then stops
/// the arm, publishes a last state and closes the session. `ready` learns where the session
/// listens once the plant has reported the arm's joints.
pub async fn serve(
    bus: Bus,
    driver: ArmDriver,
    shutdown: Shutdown,
    ready: &edgetrace_bus::ReadyFile,
) -> anyhow::Result<()> {
    let ArmDriver {
        robot,
        arm: config,
        base: base_settings,
        t_world_base,
        stamping,
    } = driver;
    let backend = config.backend(&robot, |name| std::env::var(name).ok())?;
    let base_height = t_world_base.translation.z;
    let mut base = base_settings.map(|s| SimBase::new(s, Pose2::from_isometry(&t_world_base)));

    let clock = Instant::now();
    let (mut plant, driver) = match backend {
        Backend::Sim { initial } => (Plant::Sim(SimPlant::new(initial)), "simulated".to_string()),
        Backend::Cri { host, port, config } => {
            let driver = format!("CRI robot at {host}:{port}");
            (
                Plant::Remote(cri_plant::spawn(host, port, config, clock)),
                driver,
            )
        }
        Backend::Ros2 {
            arm,
            session,
            goal_tolerance_rad,
        } => {
            let driver = format!(
                "ROS 2 arm on {} ({})",
                arm.trajectory_topic(),
                session.describe()
            );
            (
                Plant::Remote(ros2_plant::spawn(arm, session, goal_tolerance_rad, clock)),
                driver,
            )
        }
    };
    // Up only once it knows where the arm is.
    tracing::info!("waiting for the first joint positions from the {driver}");
    tokio::select! {
        measured = plant.measured() => measured?,
        _ = shutdown.requested() => {
            plant.shutdown().await;
            bus.close().await;
            return Ok(());
        }
    }
    let initial = plant.feedback().positions.clone();
    anyhow::ensure!(
        initial.len() == robot.dof(),
        "the {driver} reports {} joints, the {} has {}",
        initial.len(),
        robot.name,
        robot.dof()
    );
    if let Some(v) = robot.limit_violation(&initial) {
        tracing::warn!(
            "the {driver} reports joints outside the model's limits ({v}): check the joint offsets and signs"
        );
    }
    let mut arm = Supervisor::new(robot, initial, config.watchdog_s);

    let alive = bus.announce("arm-driver").await?;
    ready.report(&bus, None).await?;
    let cell = bus.cell().clone();
    let commands = bus.subscribe(keys::arm_command(&cell)).await?;
    let estops = bus.subscribe(keys::arm_estop(&cell)).await?;
    let state_out = bus.publisher_latest(keys::arm_state(&cell)).await?;
    let base_commands = bus.subscribe(keys::base_command(&cell)).await?;
    let base_out = bus.publisher_latest(keys::base_state(&cell)).await?;
    let header = Header::new(&cell);
    let base_header = Header::new(&cell);
    tracing::info!(
        %cell,
        mobile_base = base.is_some(),
        "arm driver ({driver}, {}) running",
        arm.robot().name
    );

    let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / config.rate_hz));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut gaps = CommandGaps::default();
    loop {
        // Biased, commands before the tick: after a stall of this process (a loaded host) the
        // keep-alives that arrived meanwhile count before the watchdog judges the silence.
        tokio::select! {
            biased;
            _ = shutdown.requested() => break,
            command = commands.recv() => {
                let command = command.context("arm command subscription")?;
                let moving = arm.status().0 == Motion::Moving;
                note_arrival(&mut gaps, &command, moving);
                apply(&mut arm, &mut plant, command, clock.elapsed().as_secs_f64());
            }
            estop = estops.recv() => {
                let estop: EmergencyStop = estop.context("e-stop subscription")?;
                emergency_stop(&mut arm, &mut plant, base.as_mut(), &estop.reason);
            }
            command = base_commands.recv() => {
                let command = command.context("base command subscription")?;
                apply_base(base.as_mut(), command, clock.elapsed().as_secs_f64());
            }
            scheduled = tick.tick() => {
                let now = clock.elapsed().as_secs_f64();
                if step(&mut arm, &mut plant, now) {
                    let last = gaps.since_last(clock::now_ns()).map_or_else(
                        || "no command had arrived".to_string(),
                        |(ms, sequence)| format!("the last command (number {sequence}) arrived {ms:.0} ms ago"),
                    );
                    tracing::warn!(
                        "{}: {last}; this tick ran {:.0} ms after its time",
                        arm.status().1,
                        scheduled.elapsed().as_secs_f64() * 1e3
                    );
                }
                if let Some(base) = base.as_mut() {
                    let was_moving = base.is_moving();
                    base.step(now);
                    if was_moving && !base.is_moving() {
                        let (o, t) = (base.odometry(), base.truth());
                        tracing::info!(
                            odometry = ?o,
                            truth = ?t,
                            drift_mm = (o.x - t.x).hypot(o.y - t.y) * 1e3,
                            heading_drift_deg = (o.theta - t.theta).to_degrees(),
                            "base move {} ended",
                            base.move_id()
                        );
                    }
                    if let Err(e) = base_out.put(&base_message(base, &base_header)).await {
                        tracing::warn!("publishing the base state: {e}");
                    }
                }
                let truth = base.as_ref().map(|b| b.truth().isometry(base_height));
                if let Err(e) = state_out.put(&state_message(&arm, &plant, truth, now, &header, stamping.as_ref())?).await {
                    tracing::warn!("publishing the arm state: {e}");
                }
            }
        }
    }

    // Shutting down: the arm stops before anything else lets go.
    tracing::info!("stopping the arm before shutting down");
    arm.stop("the arm-driver is shutting down");
    plant.shutdown().await;
    let now = clock.elapsed().as_secs_f64();
    plant.step(now);
    arm.observe(plant.feedback());
    let truth = base.as_ref().map(|b| b.truth().isometry(base_height));
    state_out
        .put(&state_message(
            &arm,
            &plant,
            truth,
            now,
            &header,
            stamping.as_ref(),
        )?)
        .await?;
    drop(alive);
    bus.close().await;
    tracing::info!("arm driver stopped");
    Ok(())
}

/// One tick: the watchdog, the plant's motion and its report. True when the watchdog fired.
fn step(arm: &mut Supervisor, plant: &mut Plant, now: f64) -> bool {
    let watchdog = arm.tick(now);
    if watchdog {
        plant.hold();
    }
    plant.step(now);
    if arm.observe(plant.feedback()) {
        plant.hold();
    }
    watchdog
}

/// Notes a command of the arm's commander; logs the long silence it ends during a motion (the
/// silence before a new motion is no one's fault), saying where it came from.
fn note_arrival(gaps: &mut CommandGaps, command: &ArmCommand, moving: bool) {
    let stamped_when_sent = match command.command {
        Some(Command::KeepAlive(_)) => true,
        Some(Command::Trajectory(_)) => false,
        // The gateway's stops are numbered by the gateway, apart from the commander's.
        Some(Command::Stop(_)) | None => return,
    };
    let Some(header) = &command.header else {
        return;
    };
    if let Some(gap) = gaps.arrived(header, clock::now_ns(), stamped_when_sent)
        && moving
    {
        tracing::warn!("{gap}");
    }
}

fn apply(arm: &mut Supervisor, plant: &mut Plant, command: ArmCommand, now: f64) {
    match command.command {
        Some(Command::Trajectory(t)) => {
            let points = edgetrace_proto::timed_points(t.points);
            let outcome = if t.continues_trajectory_id == 0 {
                arm.start(t.trajectory_id, &points, now)
            } else {
                arm.splice(
                    t.trajectory_id,
                    t.continues_trajectory_id,
                    t.splice_at_s,
                    &points,
                    now,
                )
            };
            match outcome {
                Ok(plan) => {
                    tracing::debug!(id = t.trajectory_id, n = points.len(), "trajectory started");
                    plant.follow(plan);
                }
                Err(e) => tracing::warn!("rejected trajectory {}: {e}", t.trajectory_id),
            }
        }
        Some(Command::KeepAlive(k)) => arm.keep_alive(k.trajectory_id, now),
        Some(Command::Stop(s)) => {
            tracing::info!("stop: {}", s.reason);
            arm.stop(&s.reason);
            plant.hold();
        }
        None => tracing::warn!("arm command with no command in it ignored"),
    }
}

/// The gateway's e-stop: whatever the arm (and the base) was doing, it stops now.
fn emergency_stop(
    arm: &mut Supervisor,
    plant: &mut Plant,
    base: Option<&mut SimBase>,
    reason: &str,
) {
    tracing::warn!("e-stop: {reason}");
    arm.stop(&format!("e-stop: {reason}"));
    plant.hold();
    if let Some(base) = base {
        base.halt();
    }
}

fn apply_base(base: Option<&mut SimBase>, command: BaseCommand, now: f64) {
    let Some(base) = base else {
        tracing::warn!("base command ignored: this cell has no mobile base");
        return;
    };
    let goal = command.goal.map_or(
        Pose2 {
            x: f64::NAN,
            y: f64::NAN,
            theta: f64::NAN,
        },
        |g| Pose2 {
            x: g.x,
            y: g.y,
            theta: g.theta,
        },
    );
    match base.start(command.move_id, goal, now) {
        Ok(()) => tracing::info!(id = command.move_id, ?goal, "base move started"),
        Err(e) => tracing::warn!("rejected base move {}: {e}", command.move_id),
    }
}

fn base_message(base: &SimBase, header: &Header) -> BaseState {
    let o = base.odometry();
    let status = if base.is_moving() {
        BaseStatus::Moving
    } else if base.message().is_empty() {
        BaseStatus::Idle
    } else {
        BaseStatus::Fault
    };
    BaseState {
        header: Some(header.now()),
        odometry: Some(edgetrace_proto::v1::PlanarPose {
            x: o.x,
            y: o.y,
            theta: o.theta,
        }),
        status: status as i32,
        move_id: base.move_id(),
        message: base.message().to_string(),
        rejected_commands: base.rejected(),
        travelled_m: base.travelled_m(),
        rejected_move_id: base.rejected_move_id(),
    }
}

fn state_message(
    arm: &Supervisor,
    plant: &Plant,
    t_world_base: Option<nalgebra::Isometry3<f64>>,
    now: f64,
    header: &Header,
    stamping: Option<&TrueWorld>,
) -> anyhow::Result<ArmState> {
    let measured = plant.feedback();
    let flange = arm.robot().forward(&measured.positions)?;
    let (motion, message) = arm.status();
    let status = match motion {
        Motion::Idle => ArmStatus::Idle,
        Motion::Moving => ArmStatus::Moving,
        Motion::Stopped => ArmStatus::Stopped,
        Motion::Watchdog => ArmStatus::Watchdog,
        Motion::Refused | Motion::Fault => ArmStatus::Fault,
    };
    let refusals = arm.refusals();
    let header = match stamping {
        None => header.now(),
        Some(world) => crate::sim_stamping::at_reception(header.now(), world),
    };
    Ok(ArmState {
        header: Some(header),
        positions: measured.positions.clone(),
        velocities: measured.velocities.clone(),
        t_base_flange: Some(pose_from_isometry(&flange)),
        status: status as i32,
        trajectory_id: arm.trajectory_id(),
        message,
        rejected_commands: refusals.total,
        rejected_position: refusals.position,
        rejected_velocity: refusals.velocity,
        rejected_acceleration: refusals.acceleration,
        trajectory_time_s: arm.trajectory_time(now),
        sim_t_world_base: t_world_base.as_ref().map(pose_from_isometry),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn load(sections: &str) -> anyhow::Result<ArmDriver> {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cell.toml");
        let text = format!(
            "cell = \"c\"\n[robot]\nt_flange_camera = {{ xyz = [0.0, 0.0, 0.0] }}\n\
             t_flange_tool = {{ xyz = [0.0, 0.0, 0.1] }}\n{sections}"
        );
        std::fs::write(&path, text).unwrap();
        let common = edgetrace_cell::load_common(&path)?;
        ArmDriver::load(&path, &common)
    }

    #[test]
    fn a_simulated_arm_stamps_late_only_in_a_cell_with_sim_errors_that_say_so() {
        assert!(load("").unwrap().stamping.is_none());
        let driver = load("[sim.errors]\nseed = 7\n").unwrap();
        let world = driver.stamping.expect("stamping drawn");
        assert!(world.stamp_delay_s > 0.0);
        let lag_only = load("[sim.errors]\nseed = 7\nsources = [\"lag\"]\n").unwrap();
        assert!(lag_only.stamping.is_none());

        let cri = "[arm]\ndriver = \"cri\"\n[arm.cri]\nhost = \"10.0.0.5\"\n";
        let err = load(&format!("{cri}[sim.errors]\nseed = 7\n"))
            .err()
            .expect("accepted")
            .to_string();
        assert!(
            err.contains("[sim.errors]") && err.contains("\"cri\"") && err.contains("stamping"),
            "{err}"
        );
        assert!(
            load(&format!(
                "{cri}[sim.errors]\nseed = 7\nsources = [\"lag\"]\n"
            ))
            .is_ok()
        );
        let err = load("[sim.errors]\nseed = 7\nsourcs = []\n")
            .err()
            .expect("accepted")
            .to_string();
        assert!(err.contains("[sim]") && err.contains("sourcs"), "{err}");
    }
}
