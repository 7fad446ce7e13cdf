//! The kinematics service's wiring: reads the cell file once ([`KinematicsConfig`]), connects
//! the tracer's [`CellLink`] to the bus, serves `trace/start`, `trace/cancel`, `trace/status`
//! and `cell/info`, watches the cell's other services while a job runs ([`crate::liveness`]),
//! shows the edge and the traced path on a ROS 2 graph when asked ([`crate::ros2_view`]),
//! and on shutdown stops the arm, ends the running job and closes the session.

use crate::base_moves;
use crate::context::TraceContext;
use crate::error::Halt;
use crate::job::Jobs;
use crate::link::{CellLink, OutputError, OutputFuture, Outputs};
use crate::liveness;
use crate::ros2_view;
use crate::status::StatusBook;
use crate::tracer::Tracer;
use crate::uncertainty::HandEye;
use anyhow::Context;
use edgetrace_arm_client::ArmClient;
use edgetrace_bus::{Bus, Header, Publisher, Shutdown, keys};
use edgetrace_planning::mobile::Correction;
use edgetrace_planning::plan::TraceSettings;
use edgetrace_planning::region;
use edgetrace_proto::v1::{
    Ack, BaseCommand, BaseState, CellInfo, DetectorMethod, EdgeObservation, TraceMode,
    TraceProgress,
};
use edgetrace_proto::{pose_from_isometry, vec3_from_point};
use edgetrace_robot::base::BaseSettings;
use edgetrace_robot::robot::RobotModel;
use edgetrace_ros2::view::ViewSection;
use nalgebra::{Isometry3, Vector3};
use parking_lot::Mutex;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::watch;

/// After a shutdown request, how long the running trace has to stop the arm and publish its
/// result before the service exits anyway.
const SHUTDOWN_GRACE: Duration = Duration::from_secs(3);
/// How long the detector has to answer a `detector/method` query.
const METHOD_TIMEOUT: Duration = Duration::from_secs(5);

/// What the kinematics service reads from the cell file, once.
pub struct KinematicsConfig {
    pub robot: RobotModel,
    pub settings: TraceSettings,
    /// The `[base]` section of a mobile cell.
    pub base: Option<BaseSettings>,
    pub t_world_base: Isometry3<f64>,
    pub t_flange_tool: Isometry3<f64>,
    /// The hand-eye in use and the calibration on record, for each job's estimate of its error.
    pub hand_eye: HandEye,
    /// `[ros2]`: the cell on a ROS 2 graph ([`crate::ros2_view`]).
    pub ros2: ViewSection,
}

impl KinematicsConfig {
    /// The kinematics' part of the cell file at `path`, checked.
    pub fn load(path: &Path, common: &edgetrace_cell::CellCommon) -> anyhow::Result<Self> {
        let settings: TraceSettings = edgetrace_cell::section(path, "trace")?;
        settings.validate().map_err(anyhow::Error::msg)?;
        let base: Option<BaseSettings> = edgetrace_cell::section(path, "base")?;
        if let Some(s) = &base {
            s.validate().map_err(anyhow::Error::msg)?;
        }
        Ok(Self {
            robot: RobotModel::load(common.robot.source()).context("[robot]")?,
            settings,
            base,
            t_world_base: common.robot.t_world_base.isometry(),
            t_flange_tool: common.robot.t_flange_tool.isometry(),
            hand_eye: HandEye::new(
                &common.robot.t_flange_camera,
                common.robot.calibrated_hand_eye,
            ),
            ros2: edgetrace_cell::section(path, "ros2")?,
        })
    }
}

/// Runs the service until SIGTERM or Ctrl-C; once it is up, `ready` learns where it listens.
pub async fn run(config_path: &Path, ready: &edgetrace_bus::ReadyFile) -> anyhow::Result<()> {
    let common = edgetrace_cell::load_common(config_path)?;
    let config = KinematicsConfig::load(config_path, &common)?;
    let bus = Bus::open(&common.bus, &common.cell).await?;
    ready.report(&bus, None).await?;
    serve(bus, config, Shutdown::on_signals()?).await
}

/// Serves the cell's traces on `bus` until `shutdown` fires; then stops the arm, ends the
/// running job saying so and closes the session.
pub async fn serve(bus: Bus, config: KinematicsConfig, shutdown: Shutdown) -> anyhow::Result<()> {
    let _alive = bus.announce("kinematics").await?;
    let cell = bus.cell().clone();
    let book = Arc::new(Mutex::new(StatusBook::default()));
    let tracer = Arc::new(Tracer {
        link: link_on_bus(&bus, config.base.is_some(), book.clone()).await?,
        context: TraceContext {
            robot: config.robot,
            settings: config.settings,
            base: config.base,
            t_world_base: config.t_world_base,
            t_flange_tool: config.t_flange_tool,
            hand_eye: config.hand_eye,
            header: Header::new(&cell),
        },
    });
    let jobs = Jobs::new(
        tracer.clone(),
        bus.publisher(keys::trace_result(&cell)).await?,
        book.clone(),
    );
    let start = bus.queryable(keys::trace_start(&cell)).await?;
    let cancel = bus.queryable(keys::trace_cancel(&cell)).await?;
    let status = bus.queryable(keys::trace_status(&cell)).await?;
    let info = bus.queryable(keys::cell_info(&cell)).await?;
    let lost_after = Duration::from_secs_f64(tracer.context.settings.service_lost_after_s);
    let followed = ros2_view::Followed {
        states: tracer.link.arm.states(),
        edges: tracer.link.edges.clone(),
        t_flange_tool: tracer.context.t_flange_tool,
        standoff_m: tracer.context.settings.standoff_m,
    };
    ros2_view::start(&bus, &config.ros2, followed).await?;
    let watching = tokio::spawn(liveness::watch(
        bus.clone(),
        jobs.clone(),
        lost_after,
        tracer.link.arm.states(),
        tracer.link.edges.clone(),
    ));
    tracing::info!(%cell, robot = %tracer.context.robot.name, "kinematics running");

    loop {
        tokio::select! {
            _ = shutdown.requested() => break,
            query = start.recv() => {
                let query = query.context("trace/start queryable")?;
                let reply = jobs.accept(query.request.clone());
                if let Err(e) = query.reply(&reply).await {
                    tracing::error!("replying on trace/start: {e}");
                }
            }
            query = cancel.recv() => {
                let query = query.context("trace/cancel queryable")?;
                let reply = jobs.cancel(&query.request.job_id);
                if let Err(e) = query.reply(&reply).await {
                    tracing::error!("replying on trace/cancel: {e}");
                }
            }
            query = status.recv() => {
                let query = query.context("trace/status queryable")?;
                let reply = book.lock().status(&cell);
                if let Err(e) = query.reply(&reply).await {
                    tracing::error!("replying on trace/status: {e}");
                }
            }
            query = info.recv() => {
                let query = query.context("cell/info queryable")?;
                let reply = cell_info(&tracer, &cell).await;
                if let Err(e) = query.reply(&reply).await {
                    tracing::error!("replying on cell/info: {e}");
                }
            }
        }
    }
    watching.abort();
    if let Some(job) = jobs.halt(Halt::ShutDown).await
        && !jobs.wait_ended(SHUTDOWN_GRACE).await
    {
        tracing::error!(%job, "the trace did not end within {SHUTDOWN_GRACE:?} of the shutdown");
    }
    bus.close().await;
    Ok(())
}

/// The tracer's link on the bus: the arm client, the detector's observations (latest only), the
/// base's state, and the outputs.
async fn link_on_bus(
    bus: &Bus,
    mobile: bool,
    book: Arc<Mutex<StatusBook>>,
) -> anyhow::Result<CellLink> {
    let cell = bus.cell().clone();
    let (base_state, base_commands) = if mobile {
        let states = bus.subscribe::<BaseState>(keys::base_state(&cell)).await?;
        let (tx, rx) = watch::channel(None);
        tokio::spawn(async move {
            while let Ok(s) = states.recv().await {
                tx.send_replace(Some(s));
            }
        });
        (
            Some(rx),
            Some(bus.publisher_commands(keys::base_command(&cell)).await?),
        )
    } else {
        (None, None)
    };
    let observations = bus
        .subscribe_latest::<EdgeObservation>(keys::detector_edge(&cell))
        .await?;
    let (tx, edges) = watch::channel(None);
    tokio::spawn(async move {
        while let Ok(o) = observations.recv().await {
            tx.send_replace(Some(o));
        }
    });
    Ok(CellLink::new(
        ArmClient::on_bus(bus).await?,
        edges,
        base_state,
        Arc::new(BusOutputs {
            bus: bus.clone(),
            progress: bus.publisher_latest(keys::trace_progress(&cell)).await?,
            base_commands,
            book,
        }),
    ))
}

/// The tracer's outputs on the bus; progress is also kept for `trace/status`.
struct BusOutputs {
    bus: Bus,
    progress: Publisher<TraceProgress>,
    base_commands: Option<Publisher<BaseCommand>>,
    book: Arc<Mutex<StatusBook>>,
}

impl Outputs for BusOutputs {
    fn progress(&self, progress: TraceProgress) -> OutputFuture<'_, ()> {
        Box::pin(async move {
            self.book.lock().progressed(&progress);
            self.progress
                .put(&progress)
                .await
                .map_err(|e| OutputError::Publish {
                    key: keys::trace_progress(self.bus.cell()).to_string(),
                    source: Arc::new(e),
                })
        })
    }

    fn detector_method(&self, mode: TraceMode) -> OutputFuture<'_, Ack> {
        Box::pin(async move {
            let service = keys::detector_method(self.bus.cell());
            self.bus
                .query(
                    &service,
                    &DetectorMethod {
                        method: mode as i32,
                    },
                    METHOD_TIMEOUT,
                )
                .await
                .map_err(|e| OutputError::Query {
                    key: service.to_string(),
                    source: Arc::new(e),
                })
        })
    }

    fn base_command(&self, command: BaseCommand) -> OutputFuture<'_, ()> {
        Box::pin(async move {
            let commands = self.base_commands.as_ref().ok_or(OutputError::NoBase)?;
            commands
                .put(&command)
                .await
                .map_err(|e| OutputError::Publish {
                    key: keys::base_command(self.bus.cell()).to_string(),
                    source: Arc::new(e),
                })
        })
    }
}

/// What the cell tells the fleet: its robot, T_world_base (the latest estimate for a mobile
/// base), the sphere edge points must lie in (world frame; the tool pointing as at the
/// observation pose), and how far a mobile base travels.
async fn cell_info(tracer: &Tracer, cell: &str) -> CellInfo {
    let cx = &tracer.context;
    let t_world_base = match &cx.base {
        Some(_) => base_moves::estimate(cx, &tracer.link, &Correction::identity())
            .await
            .unwrap_or(cx.t_world_base),
        None => cx.t_world_base,
    };
    let tool_axis = cx.settings.observation_tool_pose.isometry().rotation * Vector3::z();
    let (centre, reach) = region::edge_reach(
        &cx.robot,
        &cx.t_flange_tool,
        cx.settings.standoff_m,
        &tool_axis,
    );
    CellInfo {
        cell_id: cell.to_string(),
        robot_model: cx.robot.name.clone(),
        t_world_base: Some(pose_from_isometry(&t_world_base)),
        shoulder_world: Some(vec3_from_point(&(t_world_base * centre))),
        edge_reach_m: reach,
        mobile: cx.base.is_some(),
        travel_m: cx
            .base
            .as_ref()
            .map_or(0.0, |b| b.max_move_m * f64::from(b.max_moves)),
    }
}
