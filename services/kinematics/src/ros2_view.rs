//! The kinematics' part of the cell on a ROS 2 graph (`[ros2] publish = true`,
//! [`edgetrace_ros2::view`]): the edge the detector sees now (`/edgetrace/<cell>/edge`, a
//! `nav_msgs/Path` in the base frame) and the path the tool has traced along it in the running
//! or last job (`/edgetrace/<cell>/traced`: the point the tool points at, a stand-off along its
//! axis, as a job's `traced_world` is), each at most [`PATH_HZ`] times a second. It follows
//! the tracer's link's watches of the arm's states and the detector's edge, and the trace's
//! progress on the bus, and never touches the trace.

use anyhow::Context;
use edgetrace_bus::{Bus, keys};
use edgetrace_proto::v1::{ArmState, EdgeObservation, TracePhase, TraceProgress};
use edgetrace_proto::{isometry_from_pose, point_from_vec3};
use edgetrace_ros2::cdr::{Header, Time};
use edgetrace_ros2::keys::PATH;
use edgetrace_ros2::view::{self, ViewNames, ViewNode, ViewSection};
use edgetrace_ros2::view_msgs::{self, Pose};
use nalgebra::{Isometry3, Point3};
use std::time::Duration;
use tokio::sync::watch;

/// The paths' rate at most, per second.
pub const PATH_HZ: f64 = 5.0;
/// A traced point is kept when the tool has moved this far from the last one kept, metres.
const TRACED_SPACING_M: f64 = 0.001;

/// The tool's path in the running or last job: it starts afresh with each job and grows while
/// the job's progress says the tool moves along the edge (tracing, with some length traced: the
/// move to the first stretch's start is not part of it).
#[derive(Debug, Default)]
pub struct TracedPath {
    job_id: String,
    along_edge: bool,
    points: Vec<Point3<f64>>,
}

impl TracedPath {
    pub fn progress(&mut self, progress: &TraceProgress) {
        if progress.job_id != self.job_id {
            self.job_id.clone_from(&progress.job_id);
            self.points.clear();
        }
        self.along_edge =
            progress.phase == TracePhase::Tracing as i32 && progress.traced_length_m > 0.0;
    }

    /// The tool at `tool` (base frame) while along the edge; true when the path grew.
    pub fn tool_at(&mut self, tool: Point3<f64>) -> bool {
        let far_enough = self
            .points
            .last()
            .is_none_or(|last| (tool - last).norm() >= TRACED_SPACING_M);
        let grows = self.along_edge && far_enough;
        if grows {
            self.points.push(tool);
        }
        grows
    }

    pub fn points(&self) -> &[Point3<f64>] {
        &self.points
    }
}

/// What the view follows: the tracer's link's own watches of the arm's states and the
/// detector's edge (no second subscription), and where the tool aims.
pub struct Followed {
    pub states: watch::Receiver<Option<ArmState>>,
    pub edges: watch::Receiver<Option<EdgeObservation>>,
    pub t_flange_tool: Isometry3<f64>,
    /// The tool points this far along its axis at the edge, metres.
    pub standoff_m: f64,
}

/// Starts publishing for the cell of `bus` when `section` says to.
pub async fn start(bus: &Bus, section: &ViewSection, followed: Followed) -> anyhow::Result<()> {
    if !section.publish {
        return Ok(());
    }
    let settings = section.session(|name| std::env::var(name).ok())?;
    let cell = bus.cell().clone();
    let progress = bus
        .subscribe_latest::<TraceProgress>(keys::trace_progress(&cell))
        .await?;
    let names = ViewNames::new(&cell.to_string());
    let (domain_id, distro) = (section.domain_id, section.distro);
    tokio::spawn(async move {
        let run = async {
            let session = view::open_session(&settings).await?;
            let mut node = ViewNode::open(
                &session,
                domain_id,
                distro,
                &names.namespace(),
                &names.node("kinematics"),
            )
            .await?;
            publish(&mut node, &names, followed, progress).await
        };
        let result: anyhow::Result<()> = run.await;
        if let Err(e) = result {
            tracing::error!("the ROS 2 view stopped: {e:#}");
        }
    });
    Ok(())
}

/// The view's loop: the traced path grows with the arm's states; both paths go out on the
/// tick when they changed.
async fn publish(
    node: &mut ViewNode,
    names: &ViewNames,
    mut followed: Followed,
    progress: edgetrace_bus::Latest<TraceProgress>,
) -> anyhow::Result<()> {
    let mut edge_out = node.publisher(&names.topic("edge"), &PATH).await?;
    let mut traced_out = node.publisher(&names.topic("traced"), &PATH).await?;
    let mut traced = TracedPath::default();
    let mut traced_new = false;
    let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / PATH_HZ));
    loop {
        tokio::select! {
            changed = followed.states.changed() => {
                changed.context("the arm's states")?;
                let flange = followed
                    .states
                    .borrow_and_update()
                    .as_ref()
                    .and_then(|s| s.t_base_flange.as_ref().and_then(isometry_from_pose));
                if let Some(flange) = flange {
                    let tool = flange * followed.t_flange_tool;
                    let aimed = tool * Point3::new(0.0, 0.0, followed.standoff_m);
                    traced_new |= traced.tool_at(aimed);
                }
            }
            p = progress.recv() => traced.progress(&p.context("the trace's progress")?),
            _ = tick.tick() => {
                if followed.edges.has_changed().context("the detector's edge")? {
                    let edge = followed.edges.borrow_and_update().clone();
                    if let Some(o) = edge {
                        let points: Vec<Point3<f64>> =
                            o.points_base.iter().map(point_from_vec3).collect();
                        let stamp = o.header.as_ref().map_or(0, |h| h.stamp_ns);
                        edge_out.put(path(names, stamp, &points)).await?;
                    }
                }
                if std::mem::take(&mut traced_new) {
                    let stamp = edgetrace_bus::clock::now_ns();
                    traced_out.put(path(names, stamp, traced.points())).await?;
                }
            }
        }
    }
}

/// A path of `points` in the cell's base frame.
fn path(names: &ViewNames, stamp_ns: u64, points: &[Point3<f64>]) -> Vec<u8> {
    let header = Header {
        stamp: Time::from_unix_ns(stamp_ns),
        frame_id: names.base(),
    };
    let poses: Vec<Pose> = points.iter().map(Pose::at).collect();
    view_msgs::path(&header, &poses)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn progress(job: &str, phase: TracePhase, traced_length_m: f64) -> TraceProgress {
        TraceProgress {
            job_id: job.into(),
            phase: phase as i32,
            traced_length_m,
            ..Default::default()
        }
    }

    #[test]
    fn the_traced_path_grows_only_along_the_edge_and_starts_afresh_each_job() {
        let mut traced = TracedPath::default();
        traced.progress(&progress("a", TracePhase::Approaching, 0.0));
        assert!(!traced.tool_at(Point3::new(0.0, 0.0, 0.0)));
        traced.progress(&progress("a", TracePhase::Tracing, 0.0));
        assert!(
            !traced.tool_at(Point3::new(0.0, 0.0, 0.0)),
            "on the way to the start"
        );
        traced.progress(&progress("a", TracePhase::Tracing, 0.001));
        assert!(traced.tool_at(Point3::new(0.0, 0.0, 0.0)));
        assert!(
            !traced.tool_at(Point3::new(0.0005, 0.0, 0.0)),
            "closer than 1 mm"
        );
        assert!(traced.tool_at(Point3::new(0.002, 0.0, 0.0)));
        traced.progress(&progress("a", TracePhase::Finishing, 0.01));
        assert!(!traced.tool_at(Point3::new(0.01, 0.0, 0.0)));
        assert_eq!(traced.points().len(), 2);
        traced.progress(&progress("b", TracePhase::Approaching, 0.0));
        assert!(traced.points().is_empty());
    }
}
