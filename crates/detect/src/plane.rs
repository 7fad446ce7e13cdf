//! Robust plane fitting for the obtuse detector: RANSAC on a point subsample, least-squares
//! refits on the inliers, and the small deterministic random generator RANSAC draws from.

use nalgebra::{Matrix3, Point3, Vector3};

/// A plane `normal · p = offset` with a unit normal pointing away from the camera (the camera,
/// at the origin, is on the negative side, so `offset > 0` unless the plane passes through it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Plane {
    pub normal: Vector3<f64>,
    pub offset: f64,
}

impl Plane {
    /// Oriented so that the camera (origin) is on the negative side.
    fn oriented(normal: Vector3<f64>, offset: f64) -> Self {
        if offset < 0.0 {
            Self {
                normal: -normal,
                offset: -offset,
            }
        } else {
            Self { normal, offset }
        }
    }

    /// Signed distance of `p`: positive beyond the plane (away from the camera).
    pub fn residual(&self, p: &Point3<f64>) -> f64 {
        self.normal.dot(&p.coords) - self.offset
    }

    /// Where the camera ray through the origin with direction `ray` meets the plane, if in front.
    pub fn intersect_ray(&self, ray: &Vector3<f64>) -> Option<Point3<f64>> {
        let denom = self.normal.dot(ray);
        let t = self.offset / denom;
        (denom.abs() > 1e-12 && t.is_finite() && t > 0.0).then(|| Point3::from(ray * t))
    }
}

/// SplitMix64: a tiny seeded generator, enough to draw RANSAC samples reproducibly.
pub(crate) struct SplitMix64(u64);

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform index in `0..n` (`n > 0`).
    pub fn below(&mut self, n: usize) -> usize {
        ((self.next_u64() >> 11) as f64 / (1u64 << 53) as f64 * n as f64) as usize % n
    }
}

/// Plane through three points, `None` when they are (nearly) collinear.
fn plane_through(a: &Point3<f64>, b: &Point3<f64>, c: &Point3<f64>) -> Option<Plane> {
    let n = (b - a).cross(&(c - a));
    let norm = n.norm();
    let scale = (b - a).norm() * (c - a).norm();
    if !(norm > 1e-6 * scale && norm > 0.0) {
        return None;
    }
    let n = n / norm;
    Some(Plane::oriented(n, n.dot(&a.coords)))
}

/// Least-squares plane (total least squares: centroid and smallest-eigenvalue direction).
pub(crate) fn fit_least_squares<'a>(
    points: impl Iterator<Item = &'a Point3<f64>> + Clone,
) -> Option<Plane> {
    let (mut sum, mut n) = (Vector3::zeros(), 0usize);
    for p in points.clone() {
        sum += p.coords;
        n += 1;
    }
    if n < 3 {
        return None;
    }
    let centroid = sum / n as f64;
    let mut cov = Matrix3::zeros();
    for p in points {
        let d = p.coords - centroid;
        cov += d * d.transpose();
    }
    let eigen = cov.symmetric_eigen();
    let (k, _) = eigen
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))?;
    let normal = eigen.eigenvectors.column(k).into_owned();
    Some(Plane::oriented(normal, normal.dot(&centroid)))
}

/// Points counted between checks of whether a candidate can still win.
const COUNT_BLOCK: usize = 32;

/// How many of `points` lie within `inlier_m` of `plane`, if at least `needed`; `None` as soon
/// as the points left cannot bring the count there (a candidate that cannot beat the best
/// plane is not counted to the end).
fn inliers_reaching(
    points: &[Point3<f64>],
    plane: &Plane,
    inlier_m: f64,
    needed: usize,
) -> Option<usize> {
    let mut count = 0;
    for (i, block) in points.chunks(COUNT_BLOCK).enumerate() {
        let left = points.len() - i * COUNT_BLOCK;
        if count + left < needed {
            return None;
        }
        count += block
            .iter()
            .filter(|p| plane.residual(p).abs() < inlier_m)
            .count();
    }
    (count >= needed).then_some(count)
}

/// RANSAC: `iterations` planes through three points drawn from `seeds` (indices into
/// `points`), each scored by its inliers (within `inlier_m`) among all `points`; the best is
/// refitted twice by least squares on its inliers.
pub(crate) fn ransac(
    points: &[Point3<f64>],
    seeds: &[usize],
    inlier_m: f64,
    iterations: u32,
    rng: &mut SplitMix64,
) -> Option<Plane> {
    if seeds.len() < 3 {
        return None;
    }
    let mut best: Option<(usize, Plane)> = None;
    for _ in 0..iterations {
        let pick = |rng: &mut SplitMix64| &points[seeds[rng.below(seeds.len())]];
        let (a, b, c) = (pick(rng), pick(rng), pick(rng));
        let Some(plane) = plane_through(a, b, c) else {
            continue;
        };
        let beat = best.map(|(n, _)| n + 1).unwrap_or(0);
        if let Some(count) = inliers_reaching(points, &plane, inlier_m, beat) {
            best = Some((count, plane));
        }
    }
    let (_, mut plane) = best?;
    for _ in 0..2 {
        let inlying = points.iter().filter(|p| plane.residual(p).abs() < inlier_m);
        plane = fit_least_squares(inlying)?;
    }
    Some(plane)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tilted_plane_points(rng: &mut SplitMix64) -> Vec<Point3<f64>> {
        // z = 1 + 0.3 x - 0.2 y, with 20% outliers far behind it.
        (0..400)
            .map(|i| {
                let x = (i % 20) as f64 * 0.05 - 0.5;
                let y = (i / 20) as f64 * 0.05 - 0.5;
                let z = 1.0 + 0.3 * x - 0.2 * y;
                if rng.below(5) == 0 {
                    Point3::new(x, y, z + 0.5)
                } else {
                    Point3::new(x, y, z)
                }
            })
            .collect()
    }

    #[test]
    fn ransac_recovers_a_tilted_plane_among_outliers() {
        let mut rng = SplitMix64::new(7);
        let points = tilted_plane_points(&mut rng);
        let seeds: Vec<usize> = (0..points.len()).collect();
        let plane = ransac(&points, &seeds, 0.01, 100, &mut rng).unwrap();
        let expected = Vector3::new(-0.3, 0.2, 1.0).normalize();
        assert!((plane.normal - expected).norm() < 1e-9, "{plane:?}");
        assert!((plane.offset - expected.z).abs() < 1e-9, "{plane:?}");
        assert!(plane.residual(&Point3::origin()) < 0.0);
    }

    #[test]
    fn a_count_stops_once_it_cannot_reach_what_is_needed() {
        let points: Vec<Point3<f64>> = (0..100)
            .map(|i| Point3::new(i as f64, 0.0, if i < 40 { 1.0 } else { 3.0 }))
            .collect();
        let plane = Plane::oriented(Vector3::z(), 1.0);
        assert_eq!(inliers_reaching(&points, &plane, 0.01, 0), Some(40));
        assert_eq!(inliers_reaching(&points, &plane, 0.01, 40), Some(40));
        assert_eq!(inliers_reaching(&points, &plane, 0.01, 41), None);
        assert_eq!(inliers_reaching(&points[..10], &plane, 0.01, 11), None);
    }

    #[test]
    fn ray_meets_the_plane_in_front_only() {
        let plane = Plane::oriented(Vector3::new(0.0, 0.0, -1.0), -2.0);
        assert_eq!(plane.normal, Vector3::new(0.0, 0.0, 1.0));
        let hit = plane.intersect_ray(&Vector3::new(0.5, 0.0, 1.0)).unwrap();
        assert!((hit - Point3::new(1.0, 0.0, 2.0)).norm() < 1e-12);
        assert!(plane.intersect_ray(&Vector3::new(0.0, 0.0, -1.0)).is_none());
        assert!(plane.intersect_ray(&Vector3::new(1.0, 0.0, 0.0)).is_none());
    }

    #[test]
    fn degenerate_samples_give_no_plane() {
        let line: Vec<Point3<f64>> = (0..10).map(|i| Point3::new(i as f64, 0.0, 1.0)).collect();
        assert!(plane_through(&line[0], &line[3], &line[7]).is_none());
        assert!(fit_least_squares(line[..2].iter()).is_none());
        let mut rng = SplitMix64::new(1);
        assert!(ransac(&line, &[0, 1], 0.01, 10, &mut rng).is_none());
    }

    #[test]
    fn draws_cover_the_range() {
        let mut rng = SplitMix64::new(3);
        let mut seen = [false; 7];
        for _ in 0..200 {
            seen[rng.below(7)] = true;
        }
        assert!(seen.iter().all(|&s| s));
    }
}
