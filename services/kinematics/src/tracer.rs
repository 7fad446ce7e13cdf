//! The tracer: one trace on a cell, start to end. It moves the camera to the observation pose
//! (checked for reach before the arm moves at all), takes the edge the detector sees, moves the
//! tool along it stretch by stretch ([`crate::motion`], spliced on the way by
//! [`crate::splice`]), observes again from each new pose and ends when the edge ends in view.
//! A cell with a mobile base drives it along the workpiece when the edge leaves the arm's reach
//! ([`crate::base_moves`]). A trace limited to a region (a fleet job's part) begins and ends
//! where the region does. All I/O goes through the [`CellLink`].

use crate::base_moves;
use crate::error::{Stuck, TraceError};
use crate::link::CellLink;
use crate::motion::{self, Along};
use crate::observe::{self, HaltSwitch};
use crate::progress::{self, Progress};
use crate::splice::SMOOTHING_HALF_WINDOW;
use edgetrace_bus::{Header, clock};
use edgetrace_planning::edge_map::EdgeMap;
use edgetrace_planning::mobile::Correction;
use edgetrace_planning::plan::{PlanError, ToolGeometry, TraceSettings};
use edgetrace_planning::region::Region;
use edgetrace_planning::{edge_trajectory, path};
use edgetrace_proto::v1::{TraceMode, TracePhase, TraceResult};
use edgetrace_robot::base::BaseSettings;
use edgetrace_robot::robot::RobotModel;
use edgetrace_robot::trajectory;
use nalgebra::{Isometry3, Point3, Vector3};
use std::sync::atomic::AtomicU64;
use std::time::{Duration, Instant};

/// Over how long a stretch eases out the difference between where the approach was planned to
/// end and where the arm stopped ([`trajectory::started_from`]).
const START_BLEND_S: f64 = 0.5;

/// How long to wait for the arm's first state.
const ARM_STATE_TIMEOUT: Duration = Duration::from_secs(5);

/// A cell as its traces see it: the robot, where it stands, the trace settings and the link to
/// the cell's other services.
pub struct Tracer {
    pub link: CellLink,
    pub robot: RobotModel,
    pub settings: TraceSettings,
    /// The `[base]` section of a mobile cell.
    pub base: Option<BaseSettings>,
    pub t_world_base: Isometry3<f64>,
    pub t_flange_tool: Isometry3<f64>,
    /// Stamps progress, results and base commands.
    pub header: Header,
    pub next_base_move: AtomicU64,
}

impl Tracer {
    /// The tool as the planner sees it: the observation pose's orientation, at the stand-off.
    pub fn geometry(&self) -> ToolGeometry<'_> {
        ToolGeometry {
            robot: &self.robot,
            t_flange_tool: self.t_flange_tool,
            tool_rotation: self.settings.observation_tool_pose.isometry().rotation,
            standoff_m: self.settings.standoff_m,
        }
    }

    /// The arm's joints now, checked against the robot model.
    pub async fn current_joints(&self) -> Result<Vec<f64>, TraceError> {
        let state = self.link.arm.current(ARM_STATE_TIMEOUT).await?;
        if state.positions.len() != self.robot.dof() {
            return Err(TraceError::JointCount {
                reported: state.positions.len(),
                robot: self.robot.name.clone(),
                dof: self.robot.dof(),
            });
        }
        Ok(state.positions)
    }
}

/// Runs the trace of `job` to its end and returns its result; `halt` ends it from outside.
pub async fn trace(
    tracer: &Tracer,
    job: &str,
    mode: TraceMode,
    region: Option<Region>,
    halt: HaltSwitch,
) -> TraceResult {
    let mut progress = Progress::start(job, tracer.link.arm.latest().as_ref(), tracer.t_world_base);
    let outcome = match run(tracer, mode, region, &halt, &mut progress).await {
        // Halted from outside: that is why, whatever the step that noticed it said.
        Err(e) => Err(halt.borrow().as_ref().map_or(e, |h| h.error())),
        ok => ok,
    };
    progress.result(tracer, outcome, tracer.link.arm.latest().as_ref())
}

async fn run(
    tracer: &Tracer,
    mode: TraceMode,
    region: Option<Region>,
    halt: &HaltSwitch,
    progress: &mut Progress,
) -> Result<(), TraceError> {
    let settings = &tracer.settings;
    let geometry = tracer.geometry();
    let mut q = tracer.current_joints().await?;
    let method = tracer
        .link
        .outputs
        .detector_method(mode)
        .await
        .map_err(|source| TraceError::DetectorMethod {
            method: mode.name(),
            source,
        })?;
    if !method.accepted {
        return Err(TraceError::MethodRefused {
            method: mode.name(),
            reason: method.reason,
        });
    }
    let mut correction = Correction::identity();
    if tracer.base.is_some() {
        progress.t_world_base = base_moves::estimate(tracer, &correction).await?;
    }

    // 1. The observation pose, checked for reach before the arm moves at all.
    let t_base_tool = settings.observation_tool_pose.isometry();
    let look = t_base_tool * tracer.t_flange_tool.inverse();
    edgetrace_robot::reach::check_reach(&tracer.robot, &Point3::from(look.translation.vector))
        .map_err(|e| TraceError::Stuck(Stuck::ObservationOutOfReach(e)))?;
    let q_look = edgetrace_robot::ik::solve(&tracer.robot, &look, &q, &Default::default())
        .map_err(|e| TraceError::Stuck(Stuck::ObservationPose(e)))?;
    progress::publish(
        tracer,
        TracePhase::Approaching,
        progress,
        0.0,
        "to the observation pose",
    )
    .await;
    let to_look = trajectory::joint_move(&tracer.robot, &q, &q_look, settings.joint_speed_fraction);
    q = motion::execute(tracer, &to_look, halt, progress, &geometry).await?;

    // 2. Observe, trace a segment, observe again, until the edge ends in view. When the edge
    //    leaves the arm's reach, a mobile base moves and the edge is re-acquired.
    let mut here: Option<Point3<f64>> = None;
    let mut reacquire = false;
    let mut map: Option<EdgeMap> = None;
    for _ in 0..settings.max_segments {
        let observation = observe::observe(tracer, mode, clock::now_ns(), halt).await?;
        progress.observations += 1;
        tracing::info!(
            points = observation.points_base.len(),
            first = ?observation.pixels.first().map(|p| (p.u, p.v)),
            last = ?observation.pixels.last().map(|p| (p.u, p.v)),
            starts_at_border = observation.starts_at_border,
            ends_at_border = observation.ends_at_border,
            normals = observation.normals_base.len(),
            frame = observation.header.as_ref().map_or(0, |h| h.sequence),
            "observation"
        );
        let seen = observe::points(&observation);
        let normals = observe::normals(&observation, &seen);
        let seen = path::resample(
            &path::smooth(&seen, SMOOTHING_HALF_WINDOW),
            settings.waypoint_spacing_m,
        );
        if seen.len() < 2 {
            return Err(TraceError::Stuck(Stuck::TooFewPoints {
                points: seen.len(),
            }));
        }
        if reacquire {
            reacquire = false;
            here = base_moves::reacquire_edge(tracer, &seen, &mut correction, progress).await?;
            map = None; // the base frame has moved
        }
        let seen = match map.as_mut() {
            Some(m) => {
                m.fuse(&seen, &normals);
                m.points().to_vec()
            }
            None => map
                .insert(EdgeMap::new(&seen, &normals, settings.waypoint_spacing_m))
                .points()
                .to_vec(),
        };
        // A region: begin at its start (until something is traced), end at its end.
        let region_base = region.map(|r| r.transformed(&progress.t_world_base.inverse()));
        let (seen, ends_here) = match &region_base {
            Some(r) => {
                let clipped = r.clip(&seen, progress.traced_world.is_empty());
                (clipped.points, clipped.ends_here)
            }
            None => (seen, false),
        };
        let ends_at_border = observation.ends_at_border && !ends_here;
        if seen.len() < 2 {
            if ends_here && !progress.traced_world.is_empty() {
                let total = progress.traced_m();
                progress::publish(
                    tracer,
                    TracePhase::Finishing,
                    progress,
                    total,
                    "region ended",
                )
                .await;
                return Ok(());
            }
            return Err(TraceError::Stuck(Stuck::RegionNotInView));
        }
        let ahead = match &here {
            None => seen,
            Some(point) => {
                let (ahead, off) =
                    path::ahead_of(&seen, point).ok_or(TraceError::Stuck(Stuck::EmptyEdge))?;
                if off > settings.max_relocation_m {
                    return Err(TraceError::Stuck(Stuck::LostEdge { off_m: off }));
                }
                ahead
            }
        };
        let remaining = path::length(&ahead);
        let mut usable = if ends_at_border {
            remaining - settings.view_margin_m
        } else {
            remaining
        };
        if usable < settings.waypoint_spacing_m {
            if !ends_at_border || remaining < settings.waypoint_spacing_m {
                let total = progress.traced_m();
                progress::publish(tracer, TracePhase::Finishing, progress, total, "edge ended")
                    .await;
                return Ok(());
            }
            // Near the view's edge: step on to the end of what is seen so the camera sees further.
            usable = remaining;
        }
        let stretch = path::resample(
            &path::truncate(&ahead, usable.min(settings.segment_length_m)),
            settings.waypoint_spacing_m,
        );
        let traced = progress.traced_m();
        // Eq. 1 and IK for every point of the stretch before it moves.
        let fixed_axis = geometry.tool_rotation * Vector3::z();
        let normal_at =
            |p: &Point3<f64>| settings.tool_normal(map.as_ref()?.normal_at(p), &fixed_axis);
        let plan = match edge_trajectory::along_edge_or_fixed(
            &geometry,
            &q,
            &stretch,
            &normal_at,
            &settings.turning(),
            settings.tool_speed_m_s,
        ) {
            Ok(plan) => plan,
            Err(e @ (PlanError::OutOfReach { .. } | PlanError::NoSolution { .. }))
                if tracer.base.is_some() =>
            {
                let left_off = here.unwrap_or(stretch[0]);
                q = base_moves::move_base(tracer, &q, &q_look, &left_off, &e, halt, progress)
                    .await?;
                reacquire = true;
                continue;
            }
            Err(e) if progress.traced_world.is_empty() => {
                return Err(TraceError::Stuck(Stuck::OutOfReachAtStart(e)));
            }
            Err(e) => return Err(e.into()),
        };
        let observed = |p: &Point3<f64>| normals.near(p);
        let (turn, off) = edge_trajectory::tool_axis_angles(&geometry, &plan.points, &observed);
        tracing::info!(
            turn_deg = turn,
            off_observed_deg = off,
            "tool axis along the stretch"
        );
        progress.known_length_m = traced + remaining;
        let known = progress.known_length_m;
        progress::publish(tracer, TracePhase::Tracing, progress, known, "tracing").await;
        let approach = trajectory::joint_move(
            &tracer.robot,
            &q,
            &plan.start,
            settings.joint_speed_fraction,
        );
        q = motion::execute(tracer, &approach, halt, progress, &geometry).await?;
        progress.edge_motion.get_or_insert_with(Instant::now);
        let mut cut_short = plan.cut_short.clone();
        if !plan.points.is_empty() {
            let begun = Instant::now();
            if let Some(end) = progress.last_edge_end {
                progress.edge_time += begun - end;
            }
            let along = Along {
                mode,
                cruise_m_s: plan.cruise_m_s,
                cut_short: plan.cut_short.clone(),
                map: map.take().expect("a map exists once an edge is seen"),
                region: region_base,
            };
            // The stretch was planned from the approach's end; a real arm stops a hair off
            // it (its controller's final error), and the driver checks from where it stands.
            let points = trajectory::started_from(&plan.points, &plan.start, &q, START_BLEND_S);
            let end = motion::follow(
                tracer,
                q.clone(),
                points,
                Some(along),
                halt,
                progress,
                &geometry,
            )
            .await?;
            q = end.joints;
            cut_short = end.cut_short;
            map = end.map;
            progress.edge_time += begun.elapsed();
            progress.last_edge_end = Some(Instant::now());
        }
        here = geometry.edge_point_at(&q);
        if let Some(reason) = cut_short {
            match (&tracer.base, here) {
                (Some(_), Some(left_off)) => {
                    q = base_moves::move_base(
                        tracer, &q, &q_look, &left_off, &reason, halt, progress,
                    )
                    .await?;
                    reacquire = true;
                }
                _ => {
                    return Err(TraceError::Stuck(Stuck::CutShort {
                        traced_m: progress.traced_m(),
                        source: reason,
                    }));
                }
            }
        }
    }
    Err(TraceError::Stuck(Stuck::EdgeNeverEnded {
        segments: settings.max_segments,
    }))
}
