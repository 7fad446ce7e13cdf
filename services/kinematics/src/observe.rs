//! Observation: waiting for the detector's edge in a frame captured after a given moment, by the
//! job's method, tolerating a few "no edge" reports; and reading its surface normals.

use crate::error::{Halt, Stuck, TraceError};
use crate::link::CellLink;
use edgetrace_planning::edge_map::SurfaceNormals;
use edgetrace_proto::point_from_vec3;
use edgetrace_proto::v1::{EdgeObservation, TraceMode};
use nalgebra::{Point3, Vector3};
use std::time::{Duration, Instant};
use tokio::sync::watch;

/// How long to wait for the detector to report on a fresh frame.
pub const OBSERVATION_TIMEOUT: Duration = Duration::from_secs(5);
/// Observations with an error tolerated in a row before the trace gives up.
const OBSERVATION_RETRIES: usize = 5;

/// Ends a running trace from outside; `None` while it may run on.
pub type HaltSwitch = watch::Receiver<Option<Halt>>;

/// The first edge observation by `method` of a frame captured after `after_ns`.
pub async fn observe(
    link: &CellLink,
    method: TraceMode,
    after_ns: u64,
    halt: &HaltSwitch,
) -> Result<EdgeObservation, TraceError> {
    let deadline = Instant::now() + OBSERVATION_TIMEOUT;
    let mut errors: Vec<String> = Vec::new();
    let mut edges = link.edges.clone();
    let mut halt = halt.clone();
    loop {
        if let Some(h) = halt.borrow_and_update().clone() {
            return Err(h.error());
        }
        let timed_out = || TraceError::NoObservation {
            timeout_s: OBSERVATION_TIMEOUT.as_secs(),
            last: errors.last().cloned(),
        };
        tokio::select! {
            changed = tokio::time::timeout_at(deadline.into(), edges.changed()) => {
                changed
                    .map_err(|_| timed_out())?
                    .map_err(|_| TraceError::Stuck(Stuck::ObservationsStopped))?;
            }
            // Checked again at the top of the loop.
            Ok(()) = halt.changed() => continue,
        }
        let Some(observation) = edges.borrow_and_update().clone() else {
            continue;
        };
        let stamp = captured_ns(&observation);
        if stamp <= after_ns || observation.method != method as i32 {
            continue;
        }
        if observation.error.is_empty() && observation.points_base.len() >= 2 {
            return Ok(observation);
        }
        errors.push(observation.error.clone());
        if errors.len() >= OBSERVATION_RETRIES {
            return Err(TraceError::NoEdgeInView {
                reason: observation.error,
            });
        }
    }
}

/// The capture stamp of the frame an observation was made from.
pub fn captured_ns(observation: &EdgeObservation) -> u64 {
    observation.header.as_ref().map_or(0, |h| h.stamp_ns)
}

/// The observed edge points, base frame.
pub fn points(observation: &EdgeObservation) -> Vec<Point3<f64>> {
    observation
        .points_base
        .iter()
        .map(point_from_vec3)
        .collect()
}

/// The detector's surface normals at the observed edge points `seen` (none if it sent none).
pub fn normals(observation: &EdgeObservation, seen: &[Point3<f64>]) -> SurfaceNormals {
    let normals: Vec<Vector3<f64>> = observation
        .normals_base
        .iter()
        .map(|n| point_from_vec3(n).coords)
        .collect();
    SurfaceNormals::new(seen, &normals)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scripted::{self, Script};
    use edgetrace_proto::v1::Header as MessageHeader;
    use edgetrace_proto::vec3_from_point;

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn an_observation_is_of_a_frame_captured_after_the_moment_asked() {
        let cell = scripted::cell(Script::default());
        let (_switch, halt) = watch::channel(None);
        let after = edgetrace_bus::clock::now_ns();
        let observation = observe(&cell.link, TraceMode::Acute, after, &halt)
            .await
            .unwrap();
        assert!(captured_ns(&observation) > after);
        assert!(observation.points_base.len() >= 2);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_halt_ends_the_wait_with_its_reason() {
        let cell = scripted::cell(Script {
            silent_detector: true,
            ..Script::default()
        });
        let (switch, halt) = watch::channel(None);
        let waiting = {
            let link = cell.link.clone();
            tokio::spawn(async move { observe(&link, TraceMode::Acute, 0, &halt).await })
        };
        switch.send_replace(Some(Halt::Cancelled));
        let error = tokio::time::timeout(Duration::from_secs(2), waiting)
            .await
            .expect("the halt ended the wait at once")
            .unwrap()
            .unwrap_err();
        assert!(matches!(error, TraceError::Cancelled), "{error}");
    }

    #[test]
    fn normals_are_read_only_when_there_is_one_per_point() {
        let seen = [Point3::new(0.5, 0.0, 0.2), Point3::new(0.5, 0.01, 0.2)];
        let observation = EdgeObservation {
            header: Some(MessageHeader {
                stamp_ns: 42,
                ..Default::default()
            }),
            points_base: seen.iter().map(vec3_from_point).collect(),
            normals_base: vec![vec3_from_point(&Point3::new(-1.0, 0.0, 0.0)); 2],
            ..Default::default()
        };
        assert_eq!(captured_ns(&observation), 42);
        assert_eq!(points(&observation), seen);
        let normal = normals(&observation, &seen).near(&seen[0]).unwrap();
        assert!((normal - Vector3::new(-1.0, 0.0, 0.0)).norm() < 1e-12);
        let one_short = EdgeObservation {
            normals_base: observation.normals_base[..1].to_vec(),
            ..observation
        };
        assert!(normals(&one_short, &seen).near(&seen[0]).is_none());
    }
}
