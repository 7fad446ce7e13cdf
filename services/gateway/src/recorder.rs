//! Records a job's cell traffic into `<recordings dir>/<job id>.mcap` while the job runs
//! ([`edgetrace_recording`] does the file). The recorder lives in the gateway because the
//! gateway already knows when each job starts and ends and which cell it runs on; the file is
//! complete (summary and footer written) before the job's end is stored, so a job that has
//! ended has a recording that can be downloaded at once.
//!
//! One async task picks what is kept of what the cell publishes and hands it to a writer
//! thread (PNG encoding and zstd compression stay off the runtime). It keeps every progress
//! report, command and result, the arm's (and a base's) newest state at [`ARM_STATE_HZ`], each
//! frame the detector found an edge in at most once per `frame_interval_s` (with its
//! observation), and the other observations at [`OBSERVATION_HZ`]. States and frames come
//! latest-only and are taken (and decoded) only when due: the task takes the newest frame when
//! an observation arrives and a frame is due, about one a second instead of thirty, since the
//! frame an observation was found in is nearly always the newest when it arrives.

use edgetrace_bus::{Bus, CellId, keys};
use edgetrace_proto::v1::{
    ArmCommand, ArmState, BaseState, CameraInfo, EdgeObservation, Pose, RgbdFrame, TraceProgress,
    TraceResult,
};
use edgetrace_proto::{isometry_from_pose, pose_from_isometry};
use edgetrace_recording::{FrameMatcher, RateLimit, RecordingWriter, frames};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, SystemTime, UNIX_EPOCH};
use tokio::sync::oneshot;
use tokio::time::MissedTickBehavior;

/// How often the arm state is kept.
pub const ARM_STATE_HZ: f64 = 10.0;
/// How often an observation whose frame is not kept is kept.
pub const OBSERVATION_HZ: f64 = 2.0;
/// Frames taken and not yet matched to an observation, remembered.
const FRAMES_REMEMBERED: usize = 2;

/// Where recordings go and how densely frames are kept.
#[derive(Debug, Clone)]
pub struct RecordingSettings {
    pub dir: PathBuf,
    /// At most one frame per this many seconds of capture time.
    pub frame_interval_s: f64,
}

impl RecordingSettings {
    /// The recording of job `id`.
    pub fn path_of(&self, id: &str) -> PathBuf {
        self.dir.join(format!("{id}.mcap"))
    }
}

/// One message from the cell, with when it arrived.
enum Entry {
    Info(CameraInfo),
    /// An observation, with the frame it was found in when that frame is to be kept.
    Edge(EdgeObservation, Option<RgbdFrame>),
    Arm(ArmState),
    Command(ArmCommand),
    Base(BaseState),
    Progress(TraceProgress),
    Result(TraceResult),
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

fn stamp(header: Option<&edgetrace_proto::v1::Header>, fallback: u64) -> u64 {
    header.map_or(fallback, |h| h.stamp_ns)
}

/// Why a recording could not start or be completed.
#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    #[error("{}: {source}", dir.display())]
    Dir {
        dir: PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    File(#[from] edgetrace_recording::RecordingError),
    #[error(transparent)]
    Bus(#[from] edgetrace_bus::BusError),
    #[error("starting the recording thread: {0}")]
    Thread(#[source] std::io::Error),
    #[error("the recording thread panicked")]
    ThreadPanicked,
    #[error("waiting for the recording thread: {0}")]
    Join(#[from] tokio::task::JoinError),
    #[error("{}: not completed within 30 s", .0.display())]
    Unfinished(PathBuf),
}

/// A recording in progress.
pub struct Recorder {
    path: PathBuf,
    stop: oneshot::Sender<()>,
    task: tokio::task::JoinHandle<Result<u64, RecorderError>>,
}

impl Recorder {
    /// Subscribes to `cell`'s keys and starts writing `path`. `t_world_base`, when known, is
    /// written as the world → base transform at the start.
    pub async fn start(
        bus: &Bus,
        cell: &CellId,
        job_id: &str,
        path: PathBuf,
        frame_interval_s: f64,
        t_world_base: Option<Pose>,
    ) -> Result<Self, RecorderError> {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(|source| RecorderError::Dir {
                dir: dir.to_path_buf(),
                source,
            })?;
        }
        let mut about = BTreeMap::new();
        about.insert("cell".to_string(), cell.to_string());
        about.insert("job_id".to_string(), job_id.to_string());
        about.insert("started_ns".to_string(), now_ns().to_string());
        let mut writer = RecordingWriter::create(&path, &about)?;
        if let Some(pose) = &t_world_base {
            let t = now_ns();
            writer.transform(frames::WORLD, frames::BASE, pose, t, t)?;
        }
        let info = bus.subscribe::<CameraInfo>(keys::camera_info(cell)).await?;
        let frames = bus
            .subscribe_latest::<RgbdFrame>(keys::camera_frame(cell))
            .await?;
        let edge = bus
            .subscribe::<EdgeObservation>(keys::detector_edge(cell))
            .await?;
        let arm = bus
            .subscribe_latest::<ArmState>(keys::arm_state(cell))
            .await?;
        let command = bus.subscribe::<ArmCommand>(keys::arm_command(cell)).await?;
        let base = bus
            .subscribe_latest::<BaseState>(keys::base_state(cell))
            .await?;
        let progress = bus
            .subscribe::<TraceProgress>(keys::trace_progress(cell))
            .await?;
        let result = bus
            .subscribe::<TraceResult>(keys::trace_result(cell))
            .await?;
        let (send, receive) = mpsc::channel::<(u64, Entry)>();
        let interval_ns = (frame_interval_s.max(0.0) * 1e9) as u64;
        let cell = cell.clone();
        let thread = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || write_all(writer, &cell, receive))
            .map_err(RecorderError::Thread)?;
        let (stop, mut stopped) = oneshot::channel();
        let task = tokio::spawn(async move {
            let mut matcher = FrameMatcher::new(FRAMES_REMEMBERED, interval_ns);
            let mut observation_rate = RateLimit::new((1e9 / OBSERVATION_HZ) as u64);
            // The arm's and the base's states come latest-only and are taken when due: the
            // other nine in ten are never decoded or handed to the writer.
            let mut states_due = tokio::time::interval(Duration::from_secs_f64(1.0 / ARM_STATE_HZ));
            states_due.set_missed_tick_behavior(MissedTickBehavior::Skip);
            'recording: loop {
                let entries: Result<Vec<Entry>, _> = tokio::select! {
                    _ = &mut stopped => break,
                    m = info.recv() => m.map(|m| vec![Entry::Info(m)]),
                    m = edge.recv() => m.and_then(|observation| {
                        if matcher.wants_frame(&observation)
                            && let Some(frame) = frames.take_newest()?
                        {
                            matcher.frame(frame);
                        }
                        let frame = matcher.observation(&observation);
                        // Kept with its frame, or else at OBSERVATION_HZ.
                        let t = stamp(observation.header.as_ref(), now_ns());
                        let kept = frame.is_some() || observation_rate.admit(t);
                        Ok(kept.then(|| Entry::Edge(observation, frame)).into_iter().collect())
                    }),
                    _ = states_due.tick() => arm.take_newest().and_then(|arm_state| {
                        let base_state = base.take_newest()?;
                        Ok(arm_state
                            .map(Entry::Arm)
                            .into_iter()
                            .chain(base_state.map(Entry::Base))
                            .collect())
                    }),
                    m = command.recv() => m.map(|m| vec![Entry::Command(m)]),
                    m = progress.recv() => m.map(|m| vec![Entry::Progress(m)]),
                    m = result.recv() => m.map(|m| vec![Entry::Result(m)]),
                };
                match entries {
                    Ok(entries) => {
                        for entry in entries {
                            if send.send((now_ns(), entry)).is_err() {
                                break 'recording; // the writer gave up; its error is reported below
                            }
                        }
                    }
                    Err(e) => {
                        tracing::warn!("recorder: {e}");
                        break;
                    }
                }
            }
            drop(send);
            tokio::task::spawn_blocking(move || {
                thread.join().unwrap_or(Err(RecorderError::ThreadPanicked))
            })
            .await?
        });
        Ok(Self { path, stop, task })
    }

    /// Stops recording and completes the file; its size in bytes.
    pub async fn finish(self) -> Result<u64, RecorderError> {
        let _ = self.stop.send(());
        match tokio::time::timeout(Duration::from_secs(30), self.task).await {
            Ok(Ok(done)) => done,
            Ok(Err(e)) => Err(e.into()),
            Err(_) => Err(RecorderError::Unfinished(self.path)),
        }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// The writer thread: writes what the task kept (see the module documentation).
fn write_all(
    mut w: RecordingWriter,
    cell: &CellId,
    entries: mpsc::Receiver<(u64, Entry)>,
) -> Result<u64, RecorderError> {
    let mut t_base_flange: Option<Pose> = None;
    let mut world_base_sent = false;
    for (log, entry) in entries {
        let written = match entry {
            Entry::Info(info) => w.camera_info(keys::camera_info(cell).as_str(), &info, log),
            Entry::Edge(observation, frame) => (|| {
                let key = keys::detector_edge(cell);
                let t = stamp(observation.header.as_ref(), log);
                if let Some(frame) = frame {
                    w.frame(keys::camera_frame(cell).as_str(), &frame, log)?;
                    if let Some(pose) =
                        flange_camera(t_base_flange.as_ref(), frame.t_base_camera.as_ref())
                    {
                        w.transform(frames::FLANGE, frames::CAMERA, &pose, log, t)?;
                    }
                }
                w.edge(key.as_str(), &observation, log)
            })(),
            Entry::Arm(state) => (|| {
                let t = stamp(state.header.as_ref(), log);
                w.project(
                    keys::arm_state(cell).as_str(),
                    "edgetrace.v1.ArmState",
                    &state,
                    log,
                    t,
                )?;
                if let Some(pose) = &state.t_base_flange {
                    w.transform(frames::BASE, frames::FLANGE, pose, log, t)?;
                    t_base_flange = Some(*pose);
                }
                if let Some(pose) = &state.sim_t_world_base {
                    w.transform(frames::WORLD, frames::BASE, pose, log, t)?;
                    world_base_sent = true;
                }
                Ok(())
            })(),
            Entry::Command(command) => {
                let t = stamp(command.header.as_ref(), log);
                w.project(
                    keys::arm_command(cell).as_str(),
                    "edgetrace.v1.ArmCommand",
                    &command,
                    log,
                    t,
                )
            }
            Entry::Base(state) => {
                let t = stamp(state.header.as_ref(), log);
                w.project(
                    keys::base_state(cell).as_str(),
                    "edgetrace.v1.BaseState",
                    &state,
                    log,
                    t,
                )
            }
            Entry::Progress(progress) => {
                let t = stamp(progress.header.as_ref(), log);
                w.project(
                    keys::trace_progress(cell).as_str(),
                    "edgetrace.v1.TraceProgress",
                    &progress,
                    log,
                    t,
                )
            }
            Entry::Result(result) => {
                // The result's T_world_base is the cell's own estimate; a simulated mobile
                // base's truth, when it was heard, stays the world → base transform.
                let result = if world_base_sent {
                    TraceResult {
                        t_world_base: None,
                        ..result
                    }
                } else {
                    result
                };
                w.result(keys::trace_result(cell).as_str(), &result, log)
            }
        };
        written?;
    }
    Ok(w.finish()?)
}

/// T_flange_camera from the arm's latest T_base_flange and a frame's T_base_camera.
fn flange_camera(t_base_flange: Option<&Pose>, t_base_camera: Option<&Pose>) -> Option<Pose> {
    let flange = isometry_from_pose(t_base_flange?)?;
    let camera = isometry_from_pose(t_base_camera?)?;
    Some(pose_from_isometry(&(flange.inverse() * camera)))
}
