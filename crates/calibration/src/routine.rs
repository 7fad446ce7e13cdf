//! The hand-eye calibration routine on a running cell, over the bus, as on a real cell: it
//! drives the arm through the arm-driver's own command key (`arm/command`, joint trajectories
//! kept alive as the kinematics service does), waits on `arm/state` until the arm has stopped
//! at each planned view, takes the first `camera/frame` captured after that (checking the pose
//! the camera stamped on it is the settled one), locates the board in it and calibrates from
//! the views ([`crate::poses`], [`crate::detect`], [`crate::handeye`] hold the logic). The
//! depth over the board in those still views gives the depth scale ([`crate::depth_scale`]);
//! then the arm turns its last joint from the last view and back ([`poses::sweep_end`]) while
//! every frame and every arm state is recorded, and the board's apparent motion gives the
//! camera's time offset ([`crate::latency`]).
//!
//! The flange pose of a view is forward kinematics of the joints the arm reported while still,
//! before and after the capture; the routine never sees where the camera really is.

use crate::depth_scale::{self, DepthImage, DepthScale, DepthScaleError, DepthView};
use crate::detect::{DetectError, locate_board};
use crate::handeye::{self, HandEye, View};
use crate::latency::{self, ArmSample, LatencyError, Sighting, TimeOffset};
use crate::poses::{self, Target};
use crate::settings::{CalibrationConfig, CameraBelief};
use anyhow::Context;
use edgetrace_arm_client::{ArmClient, ArmError};
use edgetrace_bus::{Bus, CellId, Latest, clock, keys};
use edgetrace_optics::Intrinsics;
use edgetrace_proto::isometry_from_pose;
use edgetrace_proto::v1::{ArmState, ArmStatus, CameraInfo, RgbdFrame};
use edgetrace_robot::robot::RobotModel;
use edgetrace_robot::trajectory;
use nalgebra::Isometry3;
use std::future::Future;
use std::path::Path;
use std::time::{Duration, Instant};

/// Views planned by default.
pub const DEFAULT_VIEWS: usize = 15;
/// A move the driver's watchdog stopped (keep-alives late, e.g. on a loaded machine) is sent
/// again from where the arm stopped, this many times.
const WATCHDOG_RETRIES: usize = 2;
/// A joint moving less than this (rad) between two arm states counts as still ...
const STILL_RAD: f64 = 1e-5;
/// ... and reporting a speed under this (rad/s).
const STILL_RAD_S: f64 = 1e-4;
/// A frame is of the settled arm if the camera pose stamped on it is within this of the
/// settled flange pose times the cell's hand-eye transform (m, rad).
const SAME_POSE_M: f64 = 1e-4;
const SAME_POSE_RAD: f64 = 1e-4;

/// What the routine is doing, for a progress display.
#[derive(Debug)]
pub enum Progress {
    /// The arm-driver and the camera answered; `views` poses are planned.
    Planned { views: usize },
    /// View `view` (from 1) of `of`: the arm stopped there.
    Reached { view: usize, of: usize },
    /// The driver's watchdog stopped the move to `goal` ("view 3", "the start pose"); it is
    /// sent again.
    Retrying { goal: String, reason: String },
    /// Every view is taken and the arm is back where it was when the routine started.
    Returned,
    /// The board was found in view `view`, `distance_m` from the camera.
    Found {
        view: usize,
        of: usize,
        distance_m: f64,
    },
    /// The board was not found in view `view`.
    NotFound {
        view: usize,
        of: usize,
        error: String,
    },
    /// The arm sweeps from the last view, turning its wrist, every frame and state recorded.
    Sweeping,
    /// The sweep is done: `frames` frames recorded, the board found in `found`.
    Swept { frames: usize, found: usize },
}

/// A view (from 1) the board was not found in.
#[derive(Debug)]
pub struct Missed {
    pub view: usize,
    pub error: DetectError,
}

/// What a calibration found.
#[derive(Debug)]
pub struct Report {
    pub hand_eye: HandEye,
    /// The transform the cell file held.
    pub believed: Isometry3<f64>,
    pub views_planned: usize,
    /// The views the board was found in, which the calibration used.
    pub views: Vec<View>,
    pub missed: Vec<Missed>,
    /// What the cell file believed of the camera's timing and depth.
    pub camera: CameraBelief,
    /// How much later than their stamps the frames were exposed, from the sweep.
    pub time_offset: Result<TimeOffset, LatencyError>,
    /// How much longer than true the depth reads, from the still views.
    pub depth_scale: Result<DepthScale, DepthScaleError>,
}

impl Report {
    /// The `[camera] time_offset_s` the sweep implies, if it measured one.
    pub fn calibrated_time_offset_s(&self) -> Option<f64> {
        let found = self.time_offset.as_ref().ok()?;
        Some(self.camera.time_offset_with(found.offset_s))
    }

    /// The `[camera] depth_scale_error` the still views imply, if they measured one.
    pub fn calibrated_depth_scale_error(&self) -> Option<f64> {
        let found = self.depth_scale.as_ref().ok()?;
        Some(self.camera.depth_scale_error_with(found.error))
    }
}

/// A still view the board was found in, with its frame's depth.
struct StillView {
    view: View,
    frame: RgbdFrame,
}

/// What the sweep recorded: every arm state, as its flange pose, and every frame.
struct Recording {
    arm: Vec<ArmSample>,
    frames: Vec<RgbdFrame>,
}

/// The cell's services as the routine talks to them.
struct Cell {
    bus: Bus,
    name: CellId,
    robot: RobotModel,
    believed: Isometry3<f64>,
    arm: ArmClient,
    settings: CalibrationConfig,
}

/// Calibrates the cell of `config` from `views` views of its board, reporting progress.
pub async fn calibrate(
    config: &Path,
    views: usize,
    progress: &mut dyn FnMut(Progress),
) -> anyhow::Result<Report> {
    anyhow::ensure!(
        views >= handeye::MIN_VIEWS,
        "{views} views asked for; hand-eye calibration needs at least {}",
        handeye::MIN_VIEWS
    );
    let common = edgetrace_cell::load_common(config)?;
    let settings: CalibrationConfig = edgetrace_cell::section(config, "calibration")?;
    let camera: CameraBelief = edgetrace_cell::section(config, "camera")?;
    let target = settings.target()?;
    let robot = RobotModel::load(common.robot.source()).context("[robot]")?;
    let bus = Bus::open(&common.bus, &common.cell).await?;
    let name = common.cell.clone();
    let infos = bus
        .subscribe_latest::<CameraInfo>(keys::camera_info(&name))
        .await?;
    let cell = Cell {
        arm: ArmClient::on_bus(&bus).await?,
        robot,
        believed: common.robot.t_flange_camera.isometry(),
        settings,
        name,
        bus,
    };
    let timeout = cell.settings.timeout();
    let state = cell.state().await?;
    anyhow::ensure!(
        state.positions.len() == cell.robot.dof(),
        "the arm-driver reports {} joints, the {} has {}",
        state.positions.len(),
        cell.robot.name,
        cell.robot.dof()
    );
    let info = within(
        timeout,
        infos.recv(),
        keys::camera_info(&cell.name).as_str(),
        "camera",
        &cell.name,
    )
    .await?;
    let intrinsics = edgetrace_detect::intrinsics_from_info(&info)
        .map_err(|e| anyhow::anyhow!("{}: {e}", keys::camera_info(&cell.name)))?;

    let plan = poses::plan_views(&cell.robot, &intrinsics, &cell.believed, &target, views)?;
    let plan = poses::visiting_order(&cell.robot, &state.positions, plan);
    progress(Progress::Planned { views: plan.len() });
    let of = plan.len();
    let mut found = Vec::new();
    let mut missed = Vec::new();
    for (i, q) in plan.iter().enumerate() {
        let view = i + 1;
        cell.move_retrying(q, &format!("view {view}"), progress)
            .await?;
        let (settled_ns, joints) = cell.settle(view).await?;
        progress(Progress::Reached { view, of });
        let t_base_flange = cell.robot.forward(&joints)?;
        let frame = cell.frame_after(settled_ns, &t_base_flange, view).await?;
        let after = cell.state().await?;
        anyhow::ensure!(
            moved_by(&after.positions, &joints) < STILL_RAD,
            "the arm moved while view {view} was captured (arm state on {})",
            keys::arm_state(&cell.name)
        );
        match locate(&frame, &intrinsics, &target).await? {
            Ok(t_camera_board) => {
                progress(Progress::Found {
                    view,
                    of,
                    distance_m: t_camera_board.translation.vector.norm(),
                });
                found.push(StillView {
                    view: View {
                        t_base_flange,
                        t_camera_board,
                    },
                    frame,
                });
            }
            Err(error) => {
                progress(Progress::NotFound {
                    view,
                    of,
                    error: error.to_string(),
                });
                missed.push(Missed { view, error });
            }
        }
    }
    let recording = match plan.last().and_then(|last| {
        poses::sweep_end(&cell.robot, &intrinsics, &cell.believed, &target, last)
            .map(|end| (last, end))
    }) {
        Some((last, end)) => {
            progress(Progress::Sweeping);
            Some(cell.sweep(&end, last, progress).await?)
        }
        None => None,
    };
    cell.move_retrying(&state.positions, "the start pose", progress)
        .await?;
    progress(Progress::Returned);
    let views: Vec<View> = found.iter().map(|f| f.view).collect();
    let hand_eye = handeye::calibrate(&views).with_context(|| not_found_in(&missed, of))?;
    let best = hand_eye.best();
    let depth_views: Vec<DepthView> = found
        .iter()
        .map(|f| DepthView {
            t_base_camera: f.view.t_base_flange * best.t_flange_camera,
            t_camera_board: f.view.t_camera_board,
            depth: DepthImage {
                width: f.frame.width,
                height: f.frame.height,
                scale_m: f.frame.depth_scale_m,
                depth_u16le: &f.frame.depth_u16le,
            },
        })
        .collect();
    let depth_scale =
        depth_scale::estimate(&depth_views, &intrinsics, &target.board, &best.t_base_board);
    let time_offset = match recording {
        Some(recording) => {
            let mut sightings = Vec::new();
            for frame in &recording.frames {
                if let Ok(t_camera_board) = locate(frame, &intrinsics, &target).await? {
                    let stamp_ns = frame.header.as_ref().map_or(0, |h| h.stamp_ns);
                    sightings.push(Sighting {
                        stamp_ns,
                        t_camera_board,
                    });
                }
            }
            progress(Progress::Swept {
                frames: recording.frames.len(),
                found: sightings.len(),
            });
            latency::estimate(
                &recording.arm,
                &sightings,
                &best.t_flange_camera,
                &target.board.corners(),
            )
        }
        None => Err(LatencyError::NoSweep),
    };
    Ok(Report {
        believed: cell.believed,
        views_planned: of,
        views,
        missed,
        camera,
        time_offset,
        depth_scale,
        hand_eye,
    })
}

/// "board found in k of n views (view 3: ...; view 7: ...)".
fn not_found_in(missed: &[Missed], of: usize) -> String {
    let detail: Vec<String> = missed
        .iter()
        .map(|m| format!("view {}: {}", m.view, m.error))
        .collect();
    format!(
        "board found in {} of {of} views{}",
        of - missed.len(),
        if detail.is_empty() {
            String::new()
        } else {
            format!(" (not in {})", detail.join("; "))
        }
    )
}

/// Locates the board off the async threads (OpenCV takes a few milliseconds).
async fn locate(
    frame: &RgbdFrame,
    intrinsics: &Intrinsics,
    target: &Target,
) -> anyhow::Result<Result<Isometry3<f64>, DetectError>> {
    let (rgb, k, board) = (
        frame.color_rgb8.clone(),
        intrinsics.clone(),
        target.board.clone(),
    );
    Ok(tokio::task::spawn_blocking(move || locate_board(&rgb, &k, &board)).await?)
}

/// How a move ended, when it did not fail.
enum Moved {
    Reached,
    /// The driver's watchdog stopped it, with the driver's message.
    Watchdog(String),
}

/// The largest joint difference (rad).
fn moved_by(a: &[f64], b: &[f64]) -> f64 {
    if a.len() != b.len() {
        return f64::INFINITY;
    }
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// Awaits a message, or says which service did not answer on which key.
async fn within<M>(
    timeout: Duration,
    message: impl Future<Output = Result<M, edgetrace_bus::BusError>>,
    key: &str,
    service: &str,
    cell: &str,
) -> anyhow::Result<M> {
    match tokio::time::timeout(timeout, message).await {
        Ok(m) => Ok(m?),
        Err(_) => anyhow::bail!(
            "nothing on {key} within {:.0} s: is the {service} of cell {cell:?} running?",
            timeout.as_secs_f64()
        ),
    }
}

impl Cell {
    /// The next arm state.
    async fn state(&self) -> anyhow::Result<ArmState> {
        let timeout = self.settings.timeout();
        match self.arm.next_state(timeout).await {
            Err(ArmError::NoState(_)) => anyhow::bail!(
                "nothing on {} within {:.0} s: is the arm-driver of cell {:?} running?",
                keys::arm_state(&self.name),
                timeout.as_secs_f64(),
                self.name
            ),
            state => Ok(state?),
        }
    }

    /// Moves to `q` (`goal` names it in errors and progress), sending the move again when the
    /// driver's watchdog stopped it, [`WATCHDOG_RETRIES`] times at most.
    async fn move_retrying(
        &self,
        q: &[f64],
        goal: &str,
        progress: &mut dyn FnMut(Progress),
    ) -> anyhow::Result<()> {
        let mut retries = 0;
        while let Moved::Watchdog(reason) = self.move_to(q, goal).await? {
            anyhow::ensure!(
                retries < WATCHDOG_RETRIES,
                "the arm stopped on the way to {goal}: {reason} ({} times)",
                retries + 1
            );
            retries += 1;
            progress(Progress::Retrying {
                goal: goal.to_string(),
                reason,
            });
        }
        Ok(())
    }

    /// Sends a joint move to `q` and follows it until the driver reports it done.
    async fn move_to(&self, q: &[f64], goal: &str) -> anyhow::Result<Moved> {
        let start = self.state().await?.positions;
        let points =
            trajectory::joint_move(&self.robot, &start, q, self.settings.joint_speed_fraction);
        let duration = points.last().map_or(0.0, |p| p.0);
        match self.arm.run(&points, self.settings.timeout()).await {
            Ok(_) => Ok(Moved::Reached),
            Err(ArmError::Halted {
                status: ArmStatus::Watchdog,
                message,
            }) => Ok(Moved::Watchdog(message)),
            Err(ArmError::Halted {
                status: ArmStatus::Fault,
                message,
            }) => anyhow::bail!("the arm-driver refused the move to {goal}: {message}"),
            Err(ArmError::Halted { message, .. }) => {
                anyhow::bail!("the arm stopped on the way to {goal}: {message}")
            }
            Err(ArmError::Overran(_)) => anyhow::bail!(
                "the arm did not report reaching {goal} on {} within {:.0} s of the move's \
                 {duration:.1} s",
                keys::arm_state(&self.name),
                self.settings.timeout_s
            ),
            Err(e) => Err(e.into()),
        }
    }

    /// Waits until the arm has been still for `settle_s`; returns the stamp from which it is
    /// known still and its joints.
    async fn settle(&self, view: usize) -> anyhow::Result<(u64, Vec<f64>)> {
        let deadline = Instant::now() + self.settings.timeout();
        let mut still_since: Option<(u64, Vec<f64>)> = None;
        loop {
            anyhow::ensure!(
                Instant::now() < deadline,
                "the arm did not come to rest at view {view} within {:.0} s",
                self.settings.timeout_s
            );
            let state = self.state().await?;
            let stamp = state.header.as_ref().map_or(0, |h| h.stamp_ns);
            let idle = matches!(ArmStatus::try_from(state.status), Ok(ArmStatus::Idle))
                && state.velocities.iter().all(|v| v.abs() < STILL_RAD_S);
            match &still_since {
                Some((since, q)) if idle && moved_by(&state.positions, q) < STILL_RAD => {
                    if clock::seconds_between(*since, stamp) >= self.settings.settle_s {
                        return Ok((stamp, q.clone()));
                    }
                }
                _ if idle => still_since = Some((stamp, state.positions)),
                _ => still_since = None,
            }
        }
    }

    /// Sweeps the arm from `from` (where it is) to `to` and back, recording every arm state and
    /// every frame meanwhile, and the states for [`latency::SEARCH_S`] before and after, so that
    /// every frame can be matched to the arm at any offset the search tries.
    async fn sweep(
        &self,
        to: &[f64],
        from: &[f64],
        progress: &mut dyn FnMut(Progress),
    ) -> anyhow::Result<Recording> {
        let margin_ns = (latency::SEARCH_S * 1e9) as u64 + 10_000_000;
        let states = self
            .bus
            .subscribe::<ArmState>(keys::arm_state(&self.name))
            .await?;
        let frames = self
            .bus
            .subscribe::<RgbdFrame>(keys::camera_frame(&self.name))
            .await?;
        let timeout = self.settings.timeout();
        let state_key = keys::arm_state(&self.name);
        let next_state = || {
            within(
                timeout,
                states.recv(),
                state_key.as_str(),
                "arm-driver",
                &self.name,
            )
        };
        let mut arm = Vec::new();
        // Keeps a state; returns its stamp.
        let mut record = |state: ArmState| -> anyhow::Result<u64> {
            let stamp_ns = state.header.as_ref().map_or(0, |h| h.stamp_ns);
            arm.push(ArmSample {
                stamp_ns,
                t_base_flange: self.robot.forward(&state.positions)?,
            });
            Ok(stamp_ns)
        };
        // The states before the arm moves.
        let started = record(next_state().await?)?;
        while record(next_state().await?)? < started + margin_ns {}
        // The sweep, there and back; frames are recorded while the arm moves.
        let moving = async {
            self.move_retrying(to, "the sweep's far end", progress)
                .await?;
            self.move_retrying(from, "the sweep's start", progress)
                .await
        };
        tokio::pin!(moving);
        let mut seen = Vec::new();
        loop {
            tokio::select! {
                moved = &mut moving => {
                    moved?;
                    break;
                }
                state = states.recv() => {
                    record(state?)?;
                }
                frame = frames.recv() => seen.push(frame?),
            }
        }
        // The states after, past the last frame's stamp.
        let last_frame = seen
            .iter()
            .filter_map(|f| f.header.as_ref().map(|h| h.stamp_ns))
            .max()
            .unwrap_or(0);
        while record(next_state().await?)? < last_frame + margin_ns {}
        arm.sort_by_key(|s| s.stamp_ns);
        Ok(Recording { arm, frames: seen })
    }

    /// The first frame captured after `settled_ns` whose stamped camera pose is the settled
    /// arm's (the camera follows `arm/state` too, and may not have heard the arm stop yet).
    /// Frames are subscribed to only here: a megabyte or two each, fifteen or more a second,
    /// they would load the bus and this process for nothing while the arm moves.
    async fn frame_after(
        &self,
        settled_ns: u64,
        t_base_flange: &Isometry3<f64>,
        view: usize,
    ) -> anyhow::Result<RgbdFrame> {
        let expected = t_base_flange * self.believed;
        let deadline = Instant::now() + self.settings.timeout();
        let key = keys::camera_frame(&self.name);
        let frames: Latest<RgbdFrame> = self.bus.subscribe_latest(key.clone()).await?;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let frame = within(left, frames.recv(), key.as_str(), "camera", &self.name)
                .await
                .with_context(|| format!("view {view}: no frame after the arm settled"))?;
            let stamp = frame.header.as_ref().map_or(0, |h| h.stamp_ns);
            let pose = frame.t_base_camera.as_ref().and_then(isometry_from_pose);
            let same = pose.is_some_and(|p| {
                (p.translation.vector - expected.translation.vector).norm() < SAME_POSE_M
                    && p.rotation.angle_to(&expected.rotation) < SAME_POSE_RAD
            });
            if stamp > settled_ns && same {
                return Ok(frame);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn views_without_the_board_are_named() {
        let missed = vec![
            Missed {
                view: 3,
                error: DetectError::NotFound { cols: 9, rows: 6 },
            },
            Missed {
                view: 7,
                error: DetectError::BadFit { rms_px: 1.5 },
            },
        ];
        let text = not_found_in(&missed, 12);
        assert!(text.starts_with("board found in 10 of 12 views"), "{text}");
        assert!(
            text.contains("view 3: the 9 x 6") && text.contains("view 7:"),
            "{text}"
        );
        assert_eq!(not_found_in(&[], 12), "board found in 12 of 12 views");
    }

    #[test]
    fn joint_differences_are_the_largest_one() {
        assert_eq!(moved_by(&[0.0, 1.0], &[0.5, 1.25]), 0.5);
        assert!(moved_by(&[0.0], &[0.0, 0.0]).is_infinite());
    }
}
