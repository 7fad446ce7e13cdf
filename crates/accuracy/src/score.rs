//! Trace accuracy against a ground-truth edge: RMS and max distance of the traced points to
//! the true polyline, and coverage, the fraction of the true edge's length the trace follows.

use nalgebra::Point3;

use crate::AccuracyError;
use crate::polyline::{distance_to_polyline, within_polyline};

/// Coverage is measured on pieces of the true curve at most this long (m).
const COVERAGE_PIECE: f64 = 0.000_25;

/// How well a traced path matches the true edge.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Accuracy {
    /// Root mean square distance of the traced points to the true polyline (mm).
    pub rms_mm: f64,
    /// Largest such distance (mm).
    pub max_mm: f64,
    /// Fraction (0..=1) of the true curve's length within the tolerance of the traced path.
    pub coverage: f64,
    /// Number of traced points.
    pub points: usize,
}

/// rms/max: distance of each traced point to the true polyline (point-to-segment). coverage:
/// fraction of the true curve's length whose points lie within `coverage_tolerance_m` of the
/// traced path (the traced points joined as a polyline). Empty traced or truth, a NaN or
/// infinite point, or a negative or non-finite tolerance is an error.
pub fn accuracy(
    traced: &[Point3<f64>],
    truth: &[Point3<f64>],
    coverage_tolerance_m: f64,
) -> Result<Accuracy, AccuracyError> {
    if traced.is_empty() {
        return Err(AccuracyError::EmptyTrace);
    }
    if truth.is_empty() {
        return Err(AccuracyError::EmptyTruth);
    }
    if !(coverage_tolerance_m.is_finite() && coverage_tolerance_m >= 0.0) {
        return Err(AccuracyError::InvalidTolerance(coverage_tolerance_m));
    }
    check_finite("traced", traced)?;
    check_finite("true", truth)?;

    let (sum2, max) = traced
        .iter()
        .map(|p| distance_to_polyline(p, truth))
        .fold((0.0, 0.0_f64), |(s, m), d| (s + d * d, m.max(d)));
    Ok(Accuracy {
        rms_mm: (sum2 / traced.len() as f64).sqrt() * 1000.0,
        max_mm: max * 1000.0,
        coverage: coverage(traced, truth, coverage_tolerance_m),
        points: traced.len(),
    })
}

fn check_finite(which: &'static str, points: &[Point3<f64>]) -> Result<(), AccuracyError> {
    match points
        .iter()
        .position(|p| !p.coords.iter().all(|c| c.is_finite()))
    {
        Some(index) => Err(AccuracyError::NonFinitePoint { which, index }),
        None => Ok(()),
    }
}

/// Length-weighted fraction of `truth` within `tol` of the `traced` polyline, judged at the
/// midpoints of short pieces. A zero-length truth is covered if its point is within `tol`.
fn coverage(traced: &[Point3<f64>], truth: &[Point3<f64>], tol: f64) -> f64 {
    let mut hint = 0;
    let (mut covered, mut total) = (0.0, 0.0);
    for w in truth.windows(2) {
        let (a, b) = (w[0], w[1]);
        let len = (b - a).norm();
        if len == 0.0 {
            continue;
        }
        let pieces = (len / COVERAGE_PIECE).ceil() as usize;
        let piece_len = len / pieces as f64;
        for i in 0..pieces {
            let mid = a + (b - a) * ((i as f64 + 0.5) / pieces as f64);
            if within_polyline(&mid, traced, tol, &mut hint) {
                covered += piece_len;
            }
        }
        total += len;
    }
    if total > 0.0 {
        // Summing piece lengths can exceed the total by rounding.
        (covered / total).min(1.0)
    } else if within_polyline(&truth[0], traced, tol, &mut hint) {
        1.0
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    /// A 600 mm edge in the plane x = 0, sampled every millimetre: 300 mm along y, then a
    /// right-angle bend and 300 mm along z.
    fn truth() -> Vec<Point3<f64>> {
        (0..=600)
            .map(|i| {
                let s = f64::from(i) * 0.001;
                if s <= 0.3 {
                    Point3::new(0.0, s, 0.0)
                } else {
                    Point3::new(0.0, 0.3, s - 0.3)
                }
            })
            .collect()
    }

    #[test]
    fn exact_copy_is_perfect() {
        let t = truth();
        let a = accuracy(&t, &t, 0.005).unwrap();
        assert!(a.rms_mm < 1e-9 && a.max_mm < 1e-9);
        assert!((a.coverage - 1.0).abs() < 1e-12);
        assert_eq!(a.points, t.len());
    }

    #[test]
    fn offset_copy_measures_the_offset() {
        let t = truth();
        // The edge lies in the plane x = 0, so a 2 mm shift along x is 2 mm off it.
        let shifted: Vec<_> = t
            .iter()
            .map(|p| p + Vector3::new(-0.002, 0.0, 0.0))
            .collect();
        let a = accuracy(&shifted, &t, 0.005).unwrap();
        assert!(
            (a.rms_mm - 2.0).abs() < 1e-9 && (a.max_mm - 2.0).abs() < 1e-9,
            "{a:?}"
        );
        assert!((a.coverage - 1.0).abs() < 1e-12);
        let a = accuracy(&shifted, &t, 0.001).unwrap();
        assert_eq!(a.coverage, 0.0);
    }

    #[test]
    fn half_the_truth_covers_half() {
        let t = truth();
        let half = &t[..=t.len() / 2];
        let a = accuracy(half, &t, 0.001).unwrap();
        assert!((a.coverage - 0.5).abs() < 0.005, "{a:?}");
        assert!(a.rms_mm < 1e-9);
    }

    #[test]
    fn single_points_work() {
        let t = [Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 0.0, 0.0)];
        let a = accuracy(&[Point3::new(0.5, 0.003, 0.0)], &t, 0.01).unwrap();
        assert!((a.rms_mm - 3.0).abs() < 1e-9 && (a.coverage - 0.02).abs() < 1e-3);
        let a = accuracy(&t, &t[..1], 0.0).unwrap();
        assert_eq!(a.coverage, 1.0);
        assert!((a.max_mm - 1000.0).abs() < 1e-9);
    }

    #[test]
    fn bad_inputs_are_errors() {
        let t = truth();
        assert!(matches!(
            accuracy(&[], &t, 0.005),
            Err(AccuracyError::EmptyTrace)
        ));
        assert!(matches!(
            accuracy(&t, &[], 0.005),
            Err(AccuracyError::EmptyTruth)
        ));
        assert!(matches!(
            accuracy(&t, &t, -1.0),
            Err(AccuracyError::InvalidTolerance(_))
        ));
        assert!(matches!(
            accuracy(&t, &t, f64::NAN),
            Err(AccuracyError::InvalidTolerance(_))
        ));
        let mut bad = t.clone();
        bad[7].z = f64::NAN;
        assert!(matches!(
            accuracy(&bad, &t, 0.005),
            Err(AccuracyError::NonFinitePoint {
                which: "traced",
                index: 7
            })
        ));
    }
}
