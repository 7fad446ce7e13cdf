//! Turning an observed edge into the path the tool follows: smoothing the pixel staircase,
//! resampling at a fixed spacing, finding where along the edge the tool is now, and choosing
//! the next segment to trace. Pure geometry in the robot base frame.

use nalgebra::{Point3, Vector3};

/// Length of a polyline, metres.
pub fn length(points: &[Point3<f64>]) -> f64 {
    points.windows(2).map(|w| (w[1] - w[0]).norm()).sum()
}

/// Arc length from `points[0]` to each of its points.
pub fn arc_lengths(points: &[Point3<f64>]) -> Vec<f64> {
    std::iter::once(0.0)
        .chain(points.windows(2).scan(0.0, |s, w| {
            *s += (w[1] - w[0]).norm();
            Some(*s)
        }))
        .take(points.len())
        .collect()
}

/// The point at arc length `s` along `points`, whose arc lengths `cumulative` are
/// [`arc_lengths`]`(points)`; beyond either end, on along the end segment's direction.
pub fn point_at_length(points: &[Point3<f64>], cumulative: &[f64], s: f64) -> Point3<f64> {
    if points.len() < 2 {
        return points[0];
    }
    let i = cumulative
        .partition_point(|c| *c <= s)
        .clamp(1, points.len() - 1);
    let span = cumulative[i] - cumulative[i - 1];
    if span <= 0.0 {
        return points[i];
    }
    points[i - 1] + (points[i] - points[i - 1]) * ((s - cumulative[i - 1]) / span)
}

/// Moving average over `half_window` neighbours each side, to remove the one-pixel staircase of
/// an edge traced pixel by pixel. The end points are kept where they are.
pub fn smooth(points: &[Point3<f64>], half_window: usize) -> Vec<Point3<f64>> {
    let n = points.len();
    (0..n)
        .map(|i| {
            let k = half_window.min(i).min(n - 1 - i);
            let sum: Vector3<f64> = points[i - k..=i + k].iter().map(|p| p.coords).sum();
            Point3::from(sum / (2 * k + 1) as f64)
        })
        .collect()
}

/// Points every `spacing` metres of arc length along the polyline, first and last included.
pub fn resample(points: &[Point3<f64>], spacing: f64) -> Vec<Point3<f64>> {
    let Some(&first) = points.first() else {
        return Vec::new();
    };
    let mut out = vec![first];
    let mut carried = 0.0;
    for w in points.windows(2) {
        let step = (w[1] - w[0]).norm();
        let mut at = spacing - carried;
        while at <= step {
            out.push(w[0] + (w[1] - w[0]) * (at / step));
            at += spacing;
        }
        carried = step - (at - spacing);
    }
    let last = *points.last().expect("not empty");
    if (last - *out.last().expect("not empty")).norm() > 1e-4 * spacing {
        out.push(last);
    }
    out
}

/// Where `point` projects onto the polyline: (segment index, fraction along it, distance).
pub fn project(points: &[Point3<f64>], point: &Point3<f64>) -> Option<(usize, f64, f64)> {
    let mut best: Option<(usize, f64, f64)> = None;
    for (i, w) in points.windows(2).enumerate() {
        let d = w[1] - w[0];
        let len2 = d.norm_squared();
        let s = if len2 > 0.0 {
            ((point - w[0]).dot(&d) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let dist = (point - (w[0] + d * s)).norm();
        if best.is_none_or(|b| dist < b.2) {
            best = Some((i, s, dist));
        }
    }
    best
}

/// The polyline from the projection of `from` onward (the part of the edge not traced yet).
pub fn ahead_of(points: &[Point3<f64>], from: &Point3<f64>) -> Option<(Vec<Point3<f64>>, f64)> {
    let (i, s, dist) = project(points, from)?;
    let start = points[i] + (points[i + 1] - points[i]) * s;
    let mut rest = vec![start];
    rest.extend_from_slice(&points[i + 1..]);
    Some((rest, dist))
}

/// The first `max_length` metres of a polyline.
pub fn truncate(points: &[Point3<f64>], max_length: f64) -> Vec<Point3<f64>> {
    let mut out = Vec::new();
    let mut travelled = 0.0;
    for (i, p) in points.iter().enumerate() {
        if i == 0 {
            out.push(*p);
            continue;
        }
        let step = (p - points[i - 1]).norm();
        if travelled + step >= max_length {
            let s = (max_length - travelled) / step;
            out.push(points[i - 1] + (p - points[i - 1]) * s);
            return out;
        }
        travelled += step;
        out.push(*p);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(n: usize, step: f64) -> Vec<Point3<f64>> {
        (0..n)
            .map(|i| Point3::new(0.4, -(i as f64) * step, 0.2))
            .collect()
    }

    #[test]
    fn points_at_arc_lengths_inside_and_beyond_the_ends() {
        // An L: 0.1 m along -y, then 0.2 m along +z.
        let l = [
            Point3::new(0.4, 0.0, 0.2),
            Point3::new(0.4, -0.1, 0.2),
            Point3::new(0.4, -0.1, 0.4),
        ];
        let cumulative = arc_lengths(&l);
        assert_eq!(cumulative.len(), 3);
        assert!((cumulative[2] - 0.3).abs() < 1e-12);
        let at = |s: f64| point_at_length(&l, &cumulative, s);
        assert!((at(0.05) - Point3::new(0.4, -0.05, 0.2)).norm() < 1e-12);
        assert!((at(0.2) - Point3::new(0.4, -0.1, 0.3)).norm() < 1e-12);
        // Beyond the ends: on along the first and the last segment.
        assert!((at(-0.02) - Point3::new(0.4, 0.02, 0.2)).norm() < 1e-12);
        assert!((at(0.35) - Point3::new(0.4, -0.1, 0.45)).norm() < 1e-12);
        assert!(arc_lengths(&[]).is_empty());
        assert_eq!(point_at_length(&l[..1], &[0.0], 0.7), l[0]);
    }

    #[test]
    fn resample_keeps_spacing_and_ends() {
        let pts = line(101, 0.001); // 100 mm
        let r = resample(&pts, 0.005);
        assert_eq!(r.len(), 21);
        assert!((r[1] - r[0]).norm() - 0.005 < 1e-12);
        assert!((r[20] - pts[100]).norm() < 1e-12);
        let r = resample(&pts, 0.003);
        assert!((r.last().unwrap() - pts[100]).norm() < 1e-12);
        for w in r.windows(2) {
            assert!((w[1] - w[0]).norm() <= 0.003 + 1e-12);
        }
    }

    #[test]
    fn smoothing_removes_a_staircase_but_not_a_line() {
        let stair: Vec<_> = (0..50)
            .map(|i| Point3::new(0.0, i as f64 * 0.001, ((i / 2) % 2) as f64 * 0.0005))
            .collect();
        let s = smooth(&stair, 4);
        let spread = s[10..40].iter().map(|p| p.z).fold(0.0f64, f64::max)
            - s[10..40].iter().map(|p| p.z).fold(1.0f64, f64::min);
        assert!(spread < 0.0002, "staircase left: {spread}");
        let l = line(20, 0.001);
        for (a, b) in smooth(&l, 3).iter().zip(&l) {
            assert!((a - b).norm() < 1e-12);
        }
    }

    #[test]
    fn ahead_and_truncate() {
        let pts = line(101, 0.001);
        let here = Point3::new(0.41, -0.0305, 0.2);
        let (rest, dist) = ahead_of(&pts, &here).unwrap();
        assert!((dist - 0.01).abs() < 1e-9);
        assert!((length(&rest) - 0.0695).abs() < 1e-9);
        let t = truncate(&rest, 0.02);
        assert!((length(&t) - 0.02).abs() < 1e-9);
        assert!((length(&truncate(&rest, 1.0)) - length(&rest)).abs() < 1e-12);
    }
}
