//! Point-to-segment and point-to-polyline distances.

use nalgebra::Point3;

/// Distance from `p` to the segment `a..b` (a point if `a == b`).
pub(crate) fn distance_to_segment(p: &Point3<f64>, a: &Point3<f64>, b: &Point3<f64>) -> f64 {
    let ab = b - a;
    let len2 = ab.norm_squared();
    let s = if len2 > 0.0 {
        ((p - a).dot(&ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p - (a + ab * s)).norm()
}

/// Distance from `p` to the polyline through `points` (a single point counts as a polyline).
/// `points` must not be empty.
pub fn distance_to_polyline(p: &Point3<f64>, points: &[Point3<f64>]) -> f64 {
    if let [only] = points {
        return (p - only).norm();
    }
    points
        .windows(2)
        .map(|w| distance_to_segment(p, &w[0], &w[1]))
        .fold(f64::INFINITY, f64::min)
}

/// Whether `p` lies within `tol` of the polyline, trying segment `*hint` first and leaving
/// the matching segment there (consecutive queries along a curve usually match the same one).
pub(crate) fn within_polyline(
    p: &Point3<f64>,
    points: &[Point3<f64>],
    tol: f64,
    hint: &mut usize,
) -> bool {
    if let [only] = points {
        return (p - only).norm() <= tol;
    }
    let segments = points.len() - 1;
    let near = |i: usize| distance_to_segment(p, &points[i], &points[i + 1]) <= tol;
    if *hint < segments && near(*hint) {
        return true;
    }
    match (0..segments).find(|&i| near(i)) {
        Some(i) => {
            *hint = i;
            true
        }
        None => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn segment_distance_cases() {
        let a = Point3::new(0.0, 0.0, 0.0);
        let b = Point3::new(1.0, 0.0, 0.0);
        assert!((distance_to_segment(&Point3::new(0.5, 2.0, 0.0), &a, &b) - 2.0).abs() < 1e-15);
        assert!((distance_to_segment(&Point3::new(-3.0, 4.0, 0.0), &a, &b) - 5.0).abs() < 1e-15);
        assert!((distance_to_segment(&Point3::new(4.0, 0.0, 4.0), &a, &b) - 5.0).abs() < 1e-15);
        assert!((distance_to_segment(&Point3::new(0.0, 1.0, 0.0), &a, &a) - 1.0).abs() < 1e-15);
    }

    #[test]
    fn polyline_distance_and_within() {
        let line = [
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(1.0, 1.0, 0.0),
        ];
        let p = Point3::new(1.5, 0.5, 0.0);
        assert!((distance_to_polyline(&p, &line) - 0.5).abs() < 1e-15);
        let mut hint = 0;
        assert!(within_polyline(&p, &line, 0.5, &mut hint) && hint == 1);
        assert!(!within_polyline(&p, &line, 0.4, &mut hint));
        assert!((distance_to_polyline(&p, &line[..1]) - (2.5_f64).sqrt()).abs() < 1e-15);
    }
}
