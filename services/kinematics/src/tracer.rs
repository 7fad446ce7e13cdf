//! The tracer: one trace on a cell, start to end, as its phases. [`prepare`] checks the arm and
//! the detector's method; [`approach`] moves the camera to the observation pose (checked for
//! reach before the arm moves at all); then, stretch by stretch, [`look`] takes the edge the
//! detector sees ahead of the tool and [`stretch`] moves the tool along it ([`crate::motion`],
//! spliced on the way by [`crate::splice`]), until the edge ends in view. A cell with a mobile
//! base drives it along the workpiece when the edge leaves the arm's reach
//! ([`crate::base_moves`]). A trace limited to a region (a fleet job's part) begins and ends
//! where the region does. Each phase reads the [`TraceContext`] and talks through the
//! [`CellLink`]; what passes from one stretch to the next is a [`Walk`].

use crate::base_moves::{self, LeftOff};
use crate::context::TraceContext;
use crate::error::{Stuck, TraceError};
use crate::link::CellLink;
use crate::motion;
use crate::observe::{self, HaltSwitch};
use crate::progress::{self, Progress};
use crate::splice::{self, Along, SMOOTHING_HALF_WINDOW};
use edgetrace_bus::clock;
use edgetrace_planning::edge_map::{EdgeMap, SurfaceNormals};
use edgetrace_planning::edge_trajectory::{self, EdgeTrajectory};
use edgetrace_planning::mobile::Correction;
use edgetrace_planning::path;
use edgetrace_planning::plan::PlanError;
use edgetrace_planning::region::Region;
use edgetrace_proto::v1::{TraceMode, TracePhase, TraceResult};
use edgetrace_robot::trajectory;
use nalgebra::{Point3, Vector3};
use std::time::Instant;

/// Over how long a stretch eases out the difference between where the approach was planned to
/// end and where the arm stopped ([`trajectory::started_from`]).
const START_BLEND_S: f64 = 0.5;

/// A cell a trace runs on: what it knows of the cell and the link it talks through.
pub struct Tracer {
    pub context: TraceContext,
    pub link: CellLink,
}

/// Runs the trace of `job` to its end and returns its result; `halt` ends it from outside.
pub async fn trace(
    cx: &TraceContext,
    link: &CellLink,
    job: &str,
    mode: TraceMode,
    region: Option<Region>,
    halt: HaltSwitch,
) -> TraceResult {
    let mut progress = Progress::start(job, link.arm.latest().as_ref(), cx.t_world_base);
    let outcome = match run(cx, link, mode, region, &halt, &mut progress).await {
        // Halted from outside: that is why, whatever the step that noticed it said.
        Err(e) => Err(halt.borrow().as_ref().map_or(e, |h| h.error())),
        ok => ok,
    };
    progress.result(cx, outcome, link.arm.latest().as_ref())
}

/// The phases in order.
async fn run(
    cx: &TraceContext,
    link: &CellLink,
    mode: TraceMode,
    region: Option<Region>,
    halt: &HaltSwitch,
    progress: &mut Progress,
) -> Result<(), TraceError> {
    let q = prepare(cx, link, mode, progress).await?;
    let mut walk = approach(cx, link, q, halt, progress).await?;
    let walked = walk_along(cx, link, mode, region, halt, progress, &mut walk).await;
    if let Some(map) = &walk.map {
        progress.seen.fold(map);
    }
    walked
}

/// Along the edge, a stretch after each look, until it ends.
async fn walk_along(
    cx: &TraceContext,
    link: &CellLink,
    mode: TraceMode,
    region: Option<Region>,
    halt: &HaltSwitch,
    progress: &mut Progress,
    walk: &mut Walk,
) -> Result<(), TraceError> {
    for _ in 0..cx.settings.max_segments {
        let ahead = match look(cx, link, mode, region.as_ref(), halt, progress, walk).await? {
            View::Ahead(ahead) => ahead,
            View::RegionEnded => return Ok(()),
        };
        if stretch(cx, link, mode, ahead, halt, progress, walk).await? == Stretch::Ended {
            return Ok(());
        }
    }
    Err(TraceError::Stuck(Stuck::EdgeNeverEnded {
        segments: cx.settings.max_segments,
    }))
}

/// What a trace carries from one stretch to the next.
struct Walk {
    /// The arm's joints now.
    q: Vec<f64>,
    /// The observation pose's joints.
    q_look: Vec<f64>,
    /// Where the tool left the edge, base frame; None before the first stretch.
    here: Option<Point3<f64>>,
    /// The base has moved: the next observation is registered to the traced end.
    reacquire: bool,
    /// The edge seen from this base pose so far.
    map: Option<EdgeMap>,
    /// The corrections of a mobile base's odometry so far.
    correction: Correction,
}

/// What [`look`] found.
enum View {
    Ahead(Ahead),
    /// The trace's region ends where the tool is: the trace is done.
    RegionEnded,
}

/// The edge seen ahead of the tool, base frame.
struct Ahead {
    points: Vec<Point3<f64>>,
    /// It runs out of the view there (rather than ending in it).
    ends_at_border: bool,
    /// The detector's normals of the latest observation.
    normals: SurfaceNormals,
    /// The trace's region in the base frame, if it has one.
    region_base: Option<Region>,
}

/// How a stretch ended.
#[derive(Debug, PartialEq)]
enum Stretch {
    /// Go on: observe again from here.
    Next,
    /// The edge ended in view: the trace is done.
    Ended,
}

/// Before the arm moves: its joints, the detector told the job's method (and accepting it), and
/// where a mobile base stands.
async fn prepare(
    cx: &TraceContext,
    link: &CellLink,
    mode: TraceMode,
    progress: &mut Progress,
) -> Result<Vec<f64>, TraceError> {
    let q = motion::current_joints(cx, link).await?;
    let method =
        link.outputs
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
    if cx.base.is_some() {
        progress.t_world_base = base_moves::estimate(cx, link, &Correction::identity()).await?;
    }
    Ok(q)
}

/// Moves the camera from `q` to the observation pose, checked for reach before the arm moves.
async fn approach(
    cx: &TraceContext,
    link: &CellLink,
    q: Vec<f64>,
    halt: &HaltSwitch,
    progress: &mut Progress,
) -> Result<Walk, TraceError> {
    let look = cx.settings.observation_tool_pose.isometry() * cx.t_flange_tool.inverse();
    edgetrace_robot::reach::check_reach(&cx.robot, &Point3::from(look.translation.vector))
        .map_err(|e| TraceError::Stuck(Stuck::ObservationOutOfReach(e)))?;
    let q_look = edgetrace_robot::ik::solve(&cx.robot, &look, &q, &Default::default())
        .map_err(|e| TraceError::Stuck(Stuck::ObservationPose(e)))?;
    progress::publish(
        cx,
        link,
        TracePhase::Approaching,
        progress,
        0.0,
        "to the observation pose",
    )
    .await;
    let to_look = trajectory::joint_move(&cx.robot, &q, &q_look, cx.settings.joint_speed_fraction);
    tracing::info!(
        move_s = to_look.last().map_or(0.0, |p| p.0),
        "to the observation pose"
    );
    let q = motion::execute(cx, link, &to_look, halt, progress).await?;
    Ok(Walk {
        q,
        q_look,
        here: None,
        reacquire: false,
        map: None,
        correction: Correction::identity(),
    })
}

/// Observes from where the tool is, fuses the edge into the walk's map (registering it to the
/// traced end after a base move), limits it to the region and returns what lies ahead of the
/// tool.
async fn look(
    cx: &TraceContext,
    link: &CellLink,
    mode: TraceMode,
    region: Option<&Region>,
    halt: &HaltSwitch,
    progress: &mut Progress,
    walk: &mut Walk,
) -> Result<View, TraceError> {
    let settings = &cx.settings;
    let observation = observe::observe(link, mode, clock::now_ns(), halt).await?;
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
    if walk.reacquire {
        walk.reacquire = false;
        walk.here =
            base_moves::reacquire_edge(cx, link, &seen, &mut walk.correction, progress).await?;
        // The base frame has moved: the next map starts afresh.
        if let Some(map) = walk.map.take() {
            progress.seen.fold(&map);
        }
    }
    let seen = match walk.map.as_mut() {
        Some(m) => {
            m.fuse(&seen, &normals);
            m.points().to_vec()
        }
        None => walk
            .map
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
    if seen.len() < 2 {
        if ends_here && !progress.traced_world.is_empty() {
            progress::finishing(cx, link, progress, "region ended").await;
            return Ok(View::RegionEnded);
        }
        return Err(TraceError::Stuck(Stuck::RegionNotInView));
    }
    let points = match &walk.here {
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
    Ok(View::Ahead(Ahead {
        points,
        ends_at_border: observation.ends_at_border && !ends_here,
        normals,
        region_base,
    }))
}

/// The stretch to trace of what is seen ahead: up to a segment, short of the view's border by
/// the margin (or to the border when that is all there is, so the camera sees further); None
/// when the edge ends here.
fn stretch_ahead(cx: &TraceContext, ahead: &Ahead) -> Option<Vec<Point3<f64>>> {
    let settings = &cx.settings;
    let remaining = path::length(&ahead.points);
    let mut usable = if ahead.ends_at_border {
        remaining - settings.view_margin_m
    } else {
        remaining
    };
    if usable < settings.waypoint_spacing_m {
        if !ahead.ends_at_border || remaining < settings.waypoint_spacing_m {
            return None;
        }
        usable = remaining;
    }
    Some(path::resample(
        &path::truncate(&ahead.points, usable.min(settings.segment_length_m)),
        settings.waypoint_spacing_m,
    ))
}

/// Eq. 1 and IK for every point of `stretch` before the arm moves, the tool axis following the
/// walk's fused normals where the settings turn it.
fn plan_stretch(
    cx: &TraceContext,
    walk: &Walk,
    stretch: &[Point3<f64>],
) -> Result<EdgeTrajectory, PlanError> {
    let settings = &cx.settings;
    let geometry = cx.geometry();
    let fixed_axis = geometry.tool_rotation * Vector3::z();
    let normal_at =
        |p: &Point3<f64>| settings.tool_normal(walk.map.as_ref()?.normal_at(p), &fixed_axis);
    edge_trajectory::along_edge_or_fixed(
        &geometry,
        &walk.q,
        stretch,
        &normal_at,
        &settings.turning(),
        settings.tool_speed_m_s,
    )
}

/// Traces the edge `ahead`: plans the stretch, moves the tool to its start and along it
/// (extended by splices while it moves), and when the plan or the motion stops short of the
/// arm's reach, moves a mobile base on.
async fn stretch(
    cx: &TraceContext,
    link: &CellLink,
    mode: TraceMode,
    ahead: Ahead,
    halt: &HaltSwitch,
    progress: &mut Progress,
    walk: &mut Walk,
) -> Result<Stretch, TraceError> {
    let settings = &cx.settings;
    let geometry = cx.geometry();
    let Some(points) = stretch_ahead(cx, &ahead) else {
        progress::finishing(cx, link, progress, "edge ended").await;
        return Ok(Stretch::Ended);
    };
    let plan = match plan_stretch(cx, walk, &points) {
        Ok(plan) => plan,
        Err(e @ (PlanError::OutOfReach { .. } | PlanError::NoSolution { .. }))
            if cx.base.is_some() =>
        {
            let at = walk.here.unwrap_or(points[0]);
            move_base(cx, link, LeftOff { at, why: &e }, halt, progress, walk).await?;
            return Ok(Stretch::Next);
        }
        Err(e) if progress.traced_world.is_empty() => {
            return Err(TraceError::Stuck(Stuck::OutOfReachAtStart(e)));
        }
        Err(e) => return Err(e.into()),
    };
    let observed = |p: &Point3<f64>| ahead.normals.near(p);
    let (turn, off) = edge_trajectory::tool_axis_angles(&geometry, &plan.points, &observed);
    tracing::info!(
        turn_deg = turn,
        off_observed_deg = off,
        "tool axis along the stretch"
    );
    progress.known_length_m = progress.traced_m() + path::length(&ahead.points);
    let known = progress.known_length_m;
    progress::publish(cx, link, TracePhase::Tracing, progress, known, "tracing").await;
    let to_start = trajectory::joint_move(
        &cx.robot,
        &walk.q,
        &plan.start,
        settings.joint_speed_fraction,
    );
    tracing::info!(
        move_s = to_start.last().map_or(0.0, |p| p.0),
        from = ?walk.q,
        to = ?plan.start,
        "to the stretch's start"
    );
    walk.q = motion::execute(cx, link, &to_start, halt, progress).await?;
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
            plan_s: splice::FIRST_PLAN_S,
            cut_short: plan.cut_short.clone(),
            map: walk.map.take().expect("a map exists once an edge is seen"),
            region: ahead.region_base,
        };
        // The stretch was planned from the approach's end; a real arm stops a hair off it (its
        // controller's final error), and the driver checks from where it stands.
        let points = trajectory::started_from(&plan.points, &plan.start, &walk.q, START_BLEND_S);
        let end = motion::follow(
            cx,
            link,
            walk.q.clone(),
            points,
            Some(along),
            halt,
            progress,
        )
        .await?;
        walk.q = end.joints;
        walk.map = end.map;
        cut_short = end.cut_short;
        progress.edge_time += begun.elapsed();
        progress.last_edge_end = Some(Instant::now());
    }
    walk.here = geometry.edge_point_at(&walk.q);
    if let Some(reason) = cut_short {
        match (&cx.base, walk.here) {
            (Some(_), Some(at)) => {
                move_base(cx, link, LeftOff { at, why: &reason }, halt, progress, walk).await?;
            }
            _ => {
                return Err(TraceError::Stuck(Stuck::CutShort {
                    traced_m: progress.traced_m(),
                    source: reason,
                }));
            }
        }
    }
    Ok(Stretch::Next)
}

/// Moves the base on from where the walk left the edge; the next observation re-acquires it.
async fn move_base(
    cx: &TraceContext,
    link: &CellLink,
    left_off: LeftOff<'_>,
    halt: &HaltSwitch,
    progress: &mut Progress,
    walk: &mut Walk,
) -> Result<(), TraceError> {
    walk.q =
        base_moves::move_base(cx, link, &walk.q, &walk.q_look, left_off, halt, progress).await?;
    walk.reacquire = true;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::Halt;
    use crate::scripted::{self, EDGE_END, EDGE_START, Script, Scripted, off_edge};
    use edgetrace_proto::point_from_vec3;
    use edgetrace_proto::v1::ArmStatus;
    use edgetrace_proto::v1::arm_command::Command;
    use std::sync::Arc;
    use std::time::Duration;
    use tokio::sync::watch;

    fn progress(cell: &Scripted) -> Progress {
        Progress::start(
            "job-1",
            cell.link.arm.latest().as_ref(),
            cell.context.t_world_base,
        )
    }

    /// The cell with its arm at the observation pose.
    async fn at_the_observation_pose(
        cell: &Scripted,
        halt: &HaltSwitch,
        progress: &mut Progress,
    ) -> Walk {
        let (cx, link) = (&cell.context, &cell.link);
        let q = prepare(cx, link, TraceMode::Acute, progress).await.unwrap();
        approach(cx, link, q, halt, progress).await.unwrap()
    }

    /// The first look of a trace on a cell scripted by `script`, limited to `region`: the
    /// view and the walk after it.
    async fn first_look(
        script: Script,
        region: Option<&Region>,
    ) -> (Result<View, TraceError>, Walk, Progress) {
        let (_switch, halt) = watch::channel(None);
        let cell = scripted::cell(script);
        let mut progress = progress(&cell);
        let mut walk = at_the_observation_pose(&cell, &halt, &mut progress).await;
        let (cx, link) = (&cell.context, &cell.link);
        let view = look(
            cx,
            link,
            TraceMode::Acute,
            region,
            &halt,
            &mut progress,
            &mut walk,
        )
        .await;
        (view, walk, progress)
    }

    /// Runs a whole trace on `cell`; `halt` ends it from outside.
    async fn trace_on(cell: &Scripted, halt: HaltSwitch) -> TraceResult {
        tokio::time::timeout(
            Duration::from_secs(60),
            trace(
                &cell.context,
                &cell.link,
                "job-1",
                TraceMode::Acute,
                None,
                halt,
            ),
        )
        .await
        .expect("the trace did not end within 60 s")
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_method_the_detector_refuses_fails_before_the_arm_moves() {
        let cell = scripted::cell(Script {
            refuse_method: Some("the acute detector needs depth"),
            ..Script::default()
        });
        let mut progress = progress(&cell);
        let error = prepare(&cell.context, &cell.link, TraceMode::Acute, &mut progress)
            .await
            .unwrap_err();
        assert!(
            matches!(&error, TraceError::MethodRefused { reason, .. } if reason.contains("needs depth")),
            "{error}"
        );
        assert_eq!(cell.seen.lock().trajectories(), 0);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn the_approach_moves_the_camera_to_the_observation_pose() {
        let (_switch, halt) = watch::channel(None);
        let cell = scripted::cell(Script::default());
        let mut progress = progress(&cell);
        let walk = at_the_observation_pose(&cell, &halt, &mut progress).await;
        let off = walk
            .q
            .iter()
            .zip(&walk.q_look)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(
            off < 1e-6,
            "the arm stopped {off} rad off the observation pose"
        );
        assert!(walk.here.is_none() && walk.map.is_none() && !walk.reacquire);
        let seen = cell.seen.lock();
        assert_eq!(seen.trajectories(), 1);
        assert_eq!(
            seen.progress.first().map(|p| p.phase),
            Some(TracePhase::Approaching as i32)
        );
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn an_observation_pose_out_of_reach_fails_before_the_arm_moves() {
        let (_switch, halt) = watch::channel(None);
        let mut cell = scripted::cell(Script::default());
        cell.context.settings.observation_tool_pose.xyz = [1.5, 0.0, 0.2];
        let mut progress = progress(&cell);
        let q = motion::current_joints(&cell.context, &cell.link)
            .await
            .unwrap();
        let error = approach(&cell.context, &cell.link, q, &halt, &mut progress)
            .await
            .err()
            .expect("out of reach");
        assert!(
            matches!(error, TraceError::Stuck(Stuck::ObservationOutOfReach(_))),
            "{error}"
        );
        assert_eq!(cell.seen.lock().trajectories(), 0);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_look_from_the_observation_pose_sees_the_edge_from_its_start() {
        let (view, walk, progress) = first_look(Script::default(), None).await;
        let View::Ahead(ahead) = view.unwrap() else {
            panic!("no edge ahead")
        };
        let first = ahead.points[0];
        assert!(
            (first - Point3::from(EDGE_START)).norm() < 5e-3,
            "the edge seen starts {:.1} mm from its start",
            (first - Point3::from(EDGE_START)).norm() * 1e3
        );
        let worst = ahead.points.iter().map(off_edge).fold(0.0, f64::max);
        assert!(
            worst < 1e-3,
            "a seen point is {:.2} mm off the edge",
            worst * 1e3
        );
        assert!(ahead.ends_at_border, "the edge goes on out of the view");
        assert!(walk.map.is_some(), "the edge is in the walk's map");
        assert_eq!(progress.observations, 1);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_look_whose_region_is_out_of_view_fails_saying_so() {
        let far = Region {
            start: Point3::new(0.5, -0.6, 0.22),
            end: Point3::new(0.5, -0.8, 0.22),
        };
        let (view, _, _) = first_look(Script::default(), Some(&far)).await;
        let error = view.err().expect("the region is not in view");
        assert!(
            matches!(error, TraceError::Stuck(Stuck::RegionNotInView)),
            "{error}"
        );
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_look_at_frames_the_detector_finds_no_edge_in_fails_with_its_reason() {
        let script = Script {
            detector_error: Some("the depth frame has holes"),
            ..Script::default()
        };
        let (view, _, _) = first_look(script, None).await;
        let error = view.err().expect("no edge");
        assert!(
            matches!(&error, TraceError::NoEdgeInView { reason } if reason == "the depth frame has holes"),
            "{error}"
        );
    }

    /// What is seen ahead: a straight edge of `length` metres along y.
    fn ahead(length: f64, ends_at_border: bool) -> Ahead {
        let points: Vec<Point3<f64>> = (0..=100)
            .map(|i| Point3::new(0.5, length * f64::from(i) / 100.0, 0.2))
            .collect();
        Ahead {
            normals: SurfaceNormals::new(&points, &[]),
            points,
            ends_at_border,
            region_base: None,
        }
    }

    #[test]
    fn the_stretch_ahead_keeps_off_the_views_border_and_ends_with_the_edge() {
        let cell_settings = edgetrace_planning::plan::TraceSettings::default();
        let cx = TraceContext {
            robot: edgetrace_robot::robot::RobotModel::mover6(),
            settings: cell_settings.clone(),
            base: None,
            t_world_base: nalgebra::Isometry3::identity(),
            t_flange_tool: nalgebra::Isometry3::identity(),
            hand_eye: crate::uncertainty::HandEye {
                in_use: nalgebra::Isometry3::identity(),
                calibrated: None,
            },
            header: edgetrace_bus::Header::new("test"),
        };
        let s = &cell_settings;
        let length = |p: Vec<Point3<f64>>| path::length(&p);
        // Running out of view: short of the border by the margin.
        let at_border = length(stretch_ahead(&cx, &ahead(0.08, true)).unwrap());
        assert!(
            (at_border - (0.08 - s.view_margin_m)).abs() < 1e-9,
            "{at_border}"
        );
        // Ending in view: to its end, at most a segment.
        let in_view = length(stretch_ahead(&cx, &ahead(0.05, false)).unwrap());
        assert!(
            (in_view - 0.05_f64.min(s.segment_length_m)).abs() < 1e-9,
            "{in_view}"
        );
        let long = length(stretch_ahead(&cx, &ahead(2.0, false)).unwrap());
        assert!((long - s.segment_length_m).abs() < 1e-9, "{long}");
        // Within the margin of the border: on to the end of what is seen.
        let near = s.view_margin_m * 0.9;
        let near_border = length(stretch_ahead(&cx, &ahead(near, true)).unwrap());
        assert!((near_border - near).abs() < 1e-9, "{near_border}");
        // Nothing left in view: the edge has ended.
        let tiny = s.waypoint_spacing_m * 0.5;
        assert!(stretch_ahead(&cx, &ahead(tiny, false)).is_none());
        assert!(stretch_ahead(&cx, &ahead(tiny, true)).is_none());
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn stretches_trace_the_edge_to_its_end_and_the_last_one_says_so() {
        let (_switch, halt) = watch::channel(None);
        let cell = scripted::cell(Script::default());
        let (cx, link) = (&cell.context, &cell.link);
        let mut progress = progress(&cell);
        let mut walk = at_the_observation_pose(&cell, &halt, &mut progress).await;
        let mut stretches = 0;
        loop {
            let View::Ahead(ahead) = look(
                cx,
                link,
                TraceMode::Acute,
                None,
                &halt,
                &mut progress,
                &mut walk,
            )
            .await
            .unwrap() else {
                panic!("no region was given")
            };
            match stretch(
                cx,
                link,
                TraceMode::Acute,
                ahead,
                &halt,
                &mut progress,
                &mut walk,
            )
            .await
            .unwrap()
            {
                Stretch::Next => stretches += 1,
                Stretch::Ended => break,
            }
            let here = walk.here.expect("the tool is on the edge");
            assert!(
                off_edge(&here) < 1e-3,
                "{:.2} mm off",
                off_edge(&here) * 1e3
            );
            assert!(stretches < 10, "the edge never ended");
        }
        assert!(stretches >= 1);
        let end = walk.here.unwrap();
        assert!(
            (end - Point3::from(EDGE_END)).norm() < 0.01,
            "ended {:.1} mm from the edge's end",
            (end - Point3::from(EDGE_END)).norm() * 1e3
        );
        assert_eq!(
            cell.seen
                .lock()
                .progress
                .last()
                .map(|p| (p.phase, p.fraction)),
            Some((TracePhase::Finishing as i32, 1.0))
        );
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_trace_follows_a_scripted_straight_edge_to_its_end() {
        let (_switch, halt) = watch::channel(None);
        let cell = scripted::cell(Script::default());
        let result = trace_on(&cell, halt).await;
        assert!(result.success, "{}", result.reason);
        let traced: Vec<Point3<f64>> = result.traced_world.iter().map(point_from_vec3).collect();
        let worst = traced.iter().map(off_edge).fold(0.0, f64::max);
        assert!(
            worst < 1e-3,
            "a traced point is {:.2} mm off the edge",
            worst * 1e3
        );
        let end = traced.last().expect("points traced");
        assert!(
            (end - Point3::from(EDGE_END)).norm() < 0.01,
            "the trace ended {:.1} mm short of the edge's end",
            (end - Point3::from(EDGE_END)).norm() * 1e3
        );
        assert!(result.observations >= 2);
        // Kept alive at 20 Hz or more while it moved: count the keep-alives against the time moving.
        let seen = cell.seen.lock();
        let keep_alives = seen
            .commands
            .iter()
            .filter(|c| matches!(c.command, Some(Command::KeepAlive(_))))
            .count();
        let moving_s = result.total_time_s - result.time_to_first_motion_s;
        assert!(
            keep_alives as f64 >= 0.8 * 20.0 * moving_s,
            "{keep_alives} keep-alives in {moving_s:.1} s"
        );
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn no_observation_fails_the_trace_naming_the_detector() {
        let (_switch, halt) = watch::channel(None);
        let cell = scripted::cell(Script {
            silent_detector: true,
            ..Script::default()
        });
        let result = trace_on(&cell, halt).await;
        assert!(!result.success);
        assert!(
            result
                .reason
                .contains("no edge observation from the detector"),
            "{}",
            result.reason
        );
        assert!(result.traced_world.is_empty());
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn an_arm_fault_mid_trace_fails_it_naming_the_fault() {
        let (_switch, halt) = watch::channel(None);
        let cell = scripted::cell(Script {
            fault_on_edge_after_s: Some((0.5, "joint 3: motor over temperature")),
            ..Script::default()
        });
        let result = trace_on(&cell, halt).await;
        assert!(!result.success);
        assert!(
            result.reason.contains("joint 3: motor over temperature"),
            "{}",
            result.reason
        );
        assert!(!result.traced_world.is_empty(), "it faulted along the edge");
        assert_eq!(cell.arm_status(), ArmStatus::Fault);
    }

    /// Halts a trace once it is along the edge; the arm is stopped and the job ends saying why.
    async fn halted_mid_trace(halt_with: Halt, reason: &str) {
        let cell = Arc::new(scripted::cell(Script::default()));
        let (switch, halt) = watch::channel(None);
        let tracing = {
            let cell = cell.clone();
            tokio::spawn(async move { trace_on(&cell, halt).await })
        };
        cell.traced_at_least(0.02).await;
        switch.send_replace(Some(halt_with));
        let result = tracing.await.unwrap();
        assert!(!result.success);
        assert!(result.reason.contains(reason), "{}", result.reason);
        // The arm has stopped where it was, not run to the stretch's end.
        cell.arm_reaches(ArmStatus::Stopped).await;
        let stops = cell
            .seen
            .lock()
            .commands
            .iter()
            .filter(|c| matches!(c.command, Some(Command::Stop(_))))
            .count();
        assert_eq!(stops, 1, "the arm is told to stop once");
        let traced = result.traced_world.last().map(point_from_vec3).unwrap();
        assert!((traced - Point3::from(EDGE_END)).norm() > 0.02);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_cancelled_trace_ends_cancelled_with_the_arm_stopped() {
        halted_mid_trace(Halt::Cancelled, "cancelled").await;
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_service_going_away_mid_trace_ends_it_naming_the_service() {
        halted_mid_trace(Halt::Gone("detector".into()), "the detector went away").await;
    }
}
