//! The arm driver's bus loop: commands in on `arm/command`, state out on `arm/state`; for a cell
//! with a `[base]` section, also the simulated mobile base: `base/command` in, `base/state` out.

use crate::sim_arm::{Motion, SimArm};
use crate::sim_base::SimBase;
use anyhow::Context;
use edgetrace_bus::{Bus, Header, keys};
use edgetrace_kinematics::mobile::{BaseSettings, Pose2};
use edgetrace_kinematics::robot::RobotModel;
use edgetrace_proto::pose_from_isometry;
use edgetrace_proto::v1::{
    ArmCommand, ArmState, ArmStatus, BaseCommand, BaseState, BaseStatus, arm_command::Command,
};
use serde::Deserialize;
use std::path::Path;
use std::time::{Duration, Instant};

/// The `[arm]` section of the cell file.
#[derive(Debug, Clone, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ArmConfig {
    /// How often the state is published and the simulation stepped, Hz (>= 50).
    pub rate_hz: f64,
    /// A motion stops when no command for it arrives for this long, seconds.
    pub watchdog_s: f64,
    /// Where the simulated arm starts, degrees; the robot's home if absent.
    pub initial_joints_deg: Option<Vec<f64>>,
}

impl Default for ArmConfig {
    fn default() -> Self {
        Self {
            rate_hz: 100.0,
            watchdog_s: 0.5,
            initial_joints_deg: None,
        }
    }
}

/// Runs the service until the process is stopped; once it is up, `ready` learns where it listens.
pub async fn run(config_path: &Path, ready: &edgetrace_bus::ReadyFile) -> anyhow::Result<()> {
    let common = edgetrace_cell::load_common(config_path)?;
    let config: ArmConfig = edgetrace_cell::section(config_path, "arm")?;
    anyhow::ensure!(
        config.rate_hz >= 50.0 && config.rate_hz <= 1000.0,
        "[arm] rate_hz must be within 50..1000, got {}",
        config.rate_hz
    );
    anyhow::ensure!(
        config.watchdog_s > 0.0,
        "[arm] watchdog_s must be > 0, got {}",
        config.watchdog_s
    );
    let robot = RobotModel::for_cell(&common.robot)?;
    let initial = match &config.initial_joints_deg {
        Some(deg) => deg.iter().map(|d| d.to_radians()).collect(),
        None => robot.home(),
    };
    if let Some(v) = robot.limit_violation(&initial) {
        anyhow::bail!("[arm] initial_joints_deg: {v}");
    }
    anyhow::ensure!(
        initial.len() == robot.dof(),
        "[arm] initial_joints_deg needs {} values",
        robot.dof()
    );
    let mut arm = SimArm::new(robot, initial, config.watchdog_s);
    let base_settings: Option<BaseSettings> = edgetrace_cell::section(config_path, "base")?;
    if let Some(s) = &base_settings {
        s.validate().map_err(anyhow::Error::msg)?;
    }
    let t_world_base = common.robot.t_world_base.isometry();
    let base_height = t_world_base.translation.z;
    let mut base = base_settings.map(|s| SimBase::new(s, Pose2::from_isometry(&t_world_base)));

    let bus = Bus::open(&common.bus, &common.cell).await?;
    let _alive = bus.announce("arm-driver").await?;
    ready.report(&bus, None).await?;
    let commands = bus
        .subscribe::<ArmCommand>(keys::arm_command(&common.cell))
        .await?;
    let state_out = bus
        .publisher_latest::<ArmState>(keys::arm_state(&common.cell))
        .await?;
    let base_commands = bus
        .subscribe::<BaseCommand>(keys::base_command(&common.cell))
        .await?;
    let base_out = bus
        .publisher_latest::<BaseState>(keys::base_state(&common.cell))
        .await?;
    let header = Header::new(&common.cell);
    let base_header = Header::new(&common.cell);
    tracing::info!(
        cell = %common.cell,
        mobile_base = base.is_some(),
        "arm driver (simulated {}) running",
        arm.robot().name
    );

    let clock = Instant::now();
    let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / config.rate_hz));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    loop {
        tokio::select! {
            command = commands.recv() => {
                let command = command.context("arm command subscription")?;
                apply(&mut arm, command, clock.elapsed().as_secs_f64());
            }
            command = base_commands.recv() => {
                let command = command.context("base command subscription")?;
                apply_base(base.as_mut(), command, clock.elapsed().as_secs_f64());
            }
            _ = tick.tick() => {
                let now = clock.elapsed().as_secs_f64();
                arm.step(now);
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
                    base_out.put(&base_message(base, &base_header)).await?;
                }
                let truth = base.as_ref().map(|b| b.truth().isometry(base_height));
                state_out.put(&state_message(&arm, truth, now, &header)?).await?;
            }
        }
    }
}

fn apply(arm: &mut SimArm, command: ArmCommand, now: f64) {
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
                Ok(()) => {
                    tracing::debug!(id = t.trajectory_id, n = points.len(), "trajectory started")
                }
                Err(e) => tracing::warn!("rejected trajectory {}: {e}", t.trajectory_id),
            }
        }
        Some(Command::KeepAlive(k)) => arm.keep_alive(k.trajectory_id, now),
        Some(Command::Stop(s)) => {
            tracing::info!("stop: {}", s.reason);
            arm.stop(&s.reason);
        }
        None => tracing::warn!("arm command with no command in it ignored"),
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
    arm: &SimArm,
    t_world_base: Option<nalgebra::Isometry3<f64>>,
    now: f64,
    header: &Header,
) -> anyhow::Result<ArmState> {
    let flange = arm.robot().forward(arm.positions())?;
    let status = match arm.motion() {
        Motion::Idle => ArmStatus::Idle,
        Motion::Moving => ArmStatus::Moving,
        Motion::Stopped => ArmStatus::Stopped,
        Motion::Watchdog => ArmStatus::Watchdog,
        Motion::Refused => ArmStatus::Fault,
    };
    Ok(ArmState {
        header: Some(header.now()),
        positions: arm.positions().to_vec(),
        velocities: arm.velocities().to_vec(),
        t_base_flange: Some(pose_from_isometry(&flange)),
        status: status as i32,
        trajectory_id: arm.trajectory_id(),
        message: arm.message().to_string(),
        rejected_commands: arm.refusals().total,
        rejected_position: arm.refusals().position,
        rejected_velocity: arm.refusals().velocity,
        rejected_acceleration: arm.refusals().acceleration,
        trajectory_time_s: arm.trajectory_time(now),
        sim_t_world_base: t_world_base.as_ref().map(pose_from_isometry),
    })
}
