//! Stitching the world-frame edges a fleet job's cells traced into one ordered polyline. Each
//! trace is placed along the job's line (start to end) by projecting its points onto it, and
//! turned to run from start to end if it was traced the other way. Neighbouring traces that
//! overlap are cut in the middle of their overlap, so no stretch appears twice; wherever two
//! consecutive points of the result are farther apart than the gap tolerance, that stretch is a
//! gap, reported with its ends and length.

use nalgebra::{Point3, Vector3};

/// A stretch of the stitched edge with no traced points.
#[derive(Debug, Clone, PartialEq)]
pub struct Gap {
    /// The last traced point before it and the first after it, world frame.
    pub from: Point3<f64>,
    pub to: Point3<f64>,
    pub length_m: f64,
}

#[derive(Debug, Clone, PartialEq, Default)]
pub struct Stitched {
    pub points: Vec<Point3<f64>>,
    pub gaps: Vec<Gap>,
}

/// Where each point lies along the line from `start` in direction `u`.
fn along(points: &[Point3<f64>], start: &Point3<f64>, u: &Vector3<f64>) -> Vec<f64> {
    points.iter().map(|p| (p - start).dot(u)).collect()
}

/// Stitches `traces` (any order, each an ordered polyline) along the line from `start` to
/// `end`. Consecutive result points farther apart than `gap_tolerance_m` make a gap.
pub fn stitch(
    start: &Point3<f64>,
    end: &Point3<f64>,
    traces: &[Vec<Point3<f64>>],
    gap_tolerance_m: f64,
) -> Stitched {
    let length = (end - start).norm();
    if length <= 0.0 {
        return Stitched::default();
    }
    let u = (end - start) / length;
    // Each trace with its positions along the line, running from start to end.
    let mut placed: Vec<(Vec<Point3<f64>>, Vec<f64>)> = traces
        .iter()
        .filter(|t| !t.is_empty())
        .map(|t| {
            let mut points = t.clone();
            let mut s = along(&points, start, &u);
            if s[s.len() - 1] < s[0] {
                points.reverse();
                s.reverse();
            }
            (points, s)
        })
        .collect();
    placed.sort_by(|a, b| a.1[0].total_cmp(&b.1[0]));

    let mut points: Vec<Point3<f64>> = Vec::new();
    let mut s_out: Vec<f64> = Vec::new();
    for (trace, s) in placed {
        let begins = s[0];
        let ends_before = s_out.last().copied();
        let keep_from = match ends_before {
            Some(before) if begins < before => {
                let cut = (begins + before) / 2.0;
                while s_out.last().is_some_and(|&x| x >= cut) {
                    s_out.pop();
                    points.pop();
                }
                cut
            }
            _ => f64::NEG_INFINITY,
        };
        for (p, x) in trace.into_iter().zip(s) {
            if x >= keep_from {
                points.push(p);
                s_out.push(x);
            }
        }
    }
    let gaps = points
        .windows(2)
        .filter_map(|w| {
            let length_m = (w[1] - w[0]).norm();
            (length_m > gap_tolerance_m).then(|| Gap {
                from: w[0],
                to: w[1],
                length_m,
            })
        })
        .collect();
    Stitched { points, gaps }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Points on a gently curving edge from x = `from` to `to`, 1 mm apart.
    fn edge(from: f64, to: f64) -> Vec<Point3<f64>> {
        let n = ((to - from) / 0.001).round() as usize;
        (0..=n)
            .map(|i| {
                let x = from + (to - from) * i as f64 / n as f64;
                Point3::new(x, 0.05 * (x * 2.0).sin(), 0.2)
            })
            .collect()
    }

    const START: Point3<f64> = Point3::new(0.0, 0.0, 0.2);
    const END: Point3<f64> = Point3::new(3.0, 0.0, 0.2);

    fn ordered(points: &[Point3<f64>]) -> bool {
        points.windows(2).all(|w| w[1].x > w[0].x)
    }

    #[test]
    fn overlapping_traces_in_any_order_and_direction_become_one_ordered_edge() {
        let mut middle = edge(0.95, 2.05);
        middle.reverse();
        let traces = vec![edge(1.95, 3.0), middle, edge(0.0, 1.05)];
        let stitched = stitch(&START, &END, &traces, 0.005);
        assert!(ordered(&stitched.points));
        assert!(stitched.gaps.is_empty(), "{:?}", stitched.gaps);
        // Overlaps merged: as many points as one 3 m trace at 1 mm, give or take the cuts.
        assert!(
            (stitched.points.len() as i64 - 3001).abs() <= 3,
            "{}",
            stitched.points.len()
        );
        assert!((stitched.points[0] - edge(0.0, 0.1)[0]).norm() < 1e-12);
        assert!((stitched.points.last().unwrap().x - 3.0).abs() < 1e-12);
    }

    #[test]
    fn a_stretch_nobody_traced_is_a_gap_with_its_extent() {
        let traces = vec![edge(0.0, 1.0), edge(1.2, 3.0)];
        let stitched = stitch(&START, &END, &traces, 0.005);
        assert_eq!(stitched.gaps.len(), 1);
        let gap = &stitched.gaps[0];
        assert!((gap.from.x - 1.0).abs() < 1e-9 && (gap.to.x - 1.2).abs() < 1e-9);
        assert!((gap.length_m - (gap.to - gap.from).norm()).abs() < 1e-12);
        assert!(gap.length_m > 0.2);
        assert!(ordered(&stitched.points));
    }

    #[test]
    fn no_traces_stitch_to_nothing() {
        let stitched = stitch(&START, &END, &[vec![], vec![]], 0.005);
        assert!(stitched.points.is_empty() && stitched.gaps.is_empty());
    }
}
