//! The edge as the cell has seen it so far, in the robot base frame: each new observation (taken
//! while the arm moves, each point already in base frame through its frame's capture pose) is
//! fused into one polyline, a running mean where it overlaps what was seen before and an
//! extension where it sees further, so the rest of the path is planned on every observation so
//! far rather than on the latest alone. Each vertex also carries the surface normal there (the
//! detector's normals near it, averaged, and fused across observations like the points), which
//! the tool axis follows. Pure geometry.

use crate::path;
use nalgebra::{Point3, Vector3};

/// A map vertex takes an observation's point only within this distance, metres.
const GATE_M: f64 = 0.01;
/// A vertex's weight stops growing here, so later observations (nearer, and seen after any
/// drift) keep a say of at least 1 / (1 + MAX_WEIGHT).
const MAX_WEIGHT: f64 = 4.0;
/// A vertex's normal is the mean of the observed normals within this distance of it, metres:
/// normals turn slowly along an edge, and the mean keeps the wrist from following their noise.
pub const NORMAL_RADIUS_M: f64 = 0.015;

/// The surface normals one observation gives: at each observed edge point (base frame), the
/// unit normal pointing out of the material. Empty when the detector could not estimate them.
#[derive(Debug, Clone, Default)]
pub struct SurfaceNormals {
    points: Vec<Point3<f64>>,
    normals: Vec<Vector3<f64>>,
}

impl SurfaceNormals {
    /// Normals at `points`; none at all unless there is one finite, non-zero normal per point
    /// (the detector sends an empty list when it has none).
    pub fn new(points: &[Point3<f64>], normals: &[Vector3<f64>]) -> Self {
        let usable = points.len() == normals.len()
            && normals
                .iter()
                .all(|n| n.iter().all(|v| v.is_finite()) && n.norm() > 1e-9);
        if !usable {
            return Self::default();
        }
        Self {
            points: points.to_vec(),
            normals: normals.iter().map(|n| n.normalize()).collect(),
        }
    }

    /// The normalised mean of the normals observed within [`NORMAL_RADIUS_M`] of `p`, if any.
    pub fn near(&self, p: &Point3<f64>) -> Option<Vector3<f64>> {
        let sum: Vector3<f64> = self
            .points
            .iter()
            .zip(&self.normals)
            .filter(|(q, _)| (*q - p).norm_squared() <= NORMAL_RADIUS_M * NORMAL_RADIUS_M)
            .map(|(_, n)| n)
            .sum();
        sum.try_normalize(1e-6)
    }
}

/// How far apart the views of the same stretch of edge were: over every vertex an observation
/// was fused into, the squared distance from the vertex (the mean of the `w` views before) to
/// the observation, scaled by w / (w + 1) so that each term estimates one view's own variance
/// (a mean of w views with independent errors of variance σ² is σ² (1 + 1/w) from the next).
/// View-dependent errors (noise, a calibration that is off where the views' poses differ, a
/// camera lag while the arm moves) show in it; what every view shares (a constant offset)
/// does not.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ViewAgreement {
    sum_sq_m2: f64,
    fused: u64,
}

impl ViewAgreement {
    /// One view's RMS error about the mean of the views, metres; None before a second view.
    pub fn view_rms_m(&self) -> Option<f64> {
        (self.fused > 0).then(|| (self.sum_sq_m2 / self.fused as f64).sqrt())
    }

    /// Vertex fusions counted.
    pub fn fused(&self) -> u64 {
        self.fused
    }

    /// Both counts together (a trace's maps across base moves).
    pub fn merge(&mut self, other: &ViewAgreement) {
        self.sum_sq_m2 += other.sum_sq_m2;
        self.fused += other.fused;
    }

    fn add(&mut self, distance_m: f64, weight: f64) {
        self.sum_sq_m2 += distance_m * distance_m * weight / (weight + 1.0);
        self.fused += 1;
    }
}

#[derive(Debug, Clone)]
pub struct EdgeMap {
    points: Vec<Point3<f64>>,
    /// Unit surface normal at each vertex, where one has been observed.
    normals: Vec<Option<Vector3<f64>>>,
    weights: Vec<f64>,
    spacing_m: f64,
    agreement: ViewAgreement,
}

impl EdgeMap {
    /// A map of one observation (ordered along the edge), resampled every `spacing_m`, with
    /// the surface normals `normals` gives near its vertices.
    pub fn new(seen: &[Point3<f64>], normals: &SurfaceNormals, spacing_m: f64) -> Self {
        let points = path::resample(seen, spacing_m);
        Self {
            weights: vec![1.0; points.len()],
            normals: points.iter().map(|p| normals.near(p)).collect(),
            points,
            spacing_m,
            agreement: ViewAgreement::default(),
        }
    }

    /// How far apart the fused views were.
    pub fn agreement(&self) -> &ViewAgreement {
        &self.agreement
    }

    /// The views fused into its vertices, summed over them (each vertex's counted up to the cap
    /// on weights).
    pub fn vertex_views(&self) -> f64 {
        self.weights.iter().sum()
    }

    pub fn points(&self) -> &[Point3<f64>] {
        &self.points
    }

    /// The surface normal where `p` projects onto the map: interpolated between the two
    /// vertices either side (renormalised), the one that has a normal if only one does, and
    /// where neither does the normal of the nearest vertex along the map that has one (normals
    /// turn slowly, and snapping back to the fixed orientation would jerk the wrist). `None`
    /// only when no vertex has a normal.
    pub fn normal_at(&self, p: &Point3<f64>) -> Option<Vector3<f64>> {
        if self.points.len() == 1 {
            return self.normals[0];
        }
        let (i, f, _) = path::project(&self.points, p)?;
        match (self.normals[i], self.normals[i + 1]) {
            (Some(a), Some(b)) => (a * (1.0 - f) + b * f).try_normalize(1e-6).or(Some(a)),
            (None, None) => {
                let before = self.normals[..i].iter().rposition(Option::is_some);
                let after = self.normals[i + 2..].iter().position(Option::is_some);
                let nearest = match (before, after) {
                    (Some(b), Some(a)) if a + 2 <= i - b => i + 2 + a,
                    (Some(b), _) => b,
                    (None, Some(a)) => i + 2 + a,
                    (None, None) => return None,
                };
                self.normals[nearest]
            }
            (a, b) => a.or(b),
        }
    }

    /// Fuses an observation: every map vertex it passes within [`GATE_M`] (projecting inside
    /// it, not past its ends) moves to the weighted mean of itself and the observation's
    /// nearest point, and its normal to the weighted mean of its own and the one `normals`
    /// gives there (how far it was counts in [`EdgeMap::agreement`]); the part of the
    /// observation beyond the map's end extends the map.
    pub fn fuse(&mut self, seen: &[Point3<f64>], normals: &SurfaceNormals) {
        let seen = path::resample(seen, self.spacing_m);
        if seen.len() < 2 {
            return;
        }
        let last_segment = seen.len() - 2;
        // A vertex outside the observation's bounds grown by the gate is farther than the gate
        // from all of it: the map behind the tool is passed over without projecting it.
        let (low, high) = bounds(&seen);
        let gate = Vector3::repeat(GATE_M);
        let (low, high) = (low - gate, high + gate);
        let vertices = self
            .points
            .iter_mut()
            .zip(self.normals.iter_mut())
            .zip(self.weights.iter_mut());
        for ((p, n), w) in vertices {
            if (0..3).any(|k| p[k] < low[k] || p[k] > high[k]) {
                continue;
            }
            let Some((i, f, d)) = path::project(&seen, p) else {
                continue;
            };
            let at_end = (i == 0 && f <= 0.0) || (i == last_segment && f >= 1.0);
            if d > GATE_M || at_end {
                continue;
            }
            let nearest = seen[i] + (seen[i + 1] - seen[i]) * f;
            self.agreement.add(d, *w);
            *n = match (*n, normals.near(&nearest)) {
                (Some(old), Some(new)) => (old * *w + new).try_normalize(1e-6).or(Some(new)),
                (old, new) => old.or(new),
            };
            *p = Point3::from((p.coords * *w + nearest.coords) / (*w + 1.0));
            *w = (*w + 1.0).min(MAX_WEIGHT);
        }
        let end = *self.points.last().expect("a map has points");
        if let Some((beyond, d)) = path::ahead_of(&seen, &end)
            && d <= GATE_M
            && path::length(&beyond) > self.spacing_m
        {
            let extension = path::resample(&beyond, self.spacing_m);
            self.points.extend_from_slice(&extension[1..]);
            self.normals
                .extend(extension[1..].iter().map(|p| normals.near(p)));
            self.weights
                .extend(std::iter::repeat_n(1.0, extension.len() - 1));
        }
    }
}

/// The least and greatest coordinates of `points` (not empty).
fn bounds(points: &[Point3<f64>]) -> (Point3<f64>, Point3<f64>) {
    points
        .iter()
        .fold((points[0], points[0]), |(low, high), p| {
            (low.inf(p), high.sup(p))
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng, rngs::StdRng};

    fn truth(y: f64) -> Point3<f64> {
        Point3::new(0.5, y, 0.2 + 0.03 * (-(y / 0.05).powi(2)).exp())
    }

    /// The edge from `from_y` to `to_y` as one noisy observation: every point off by up to
    /// ±1 mm in x and z, 1 mm apart.
    fn observe(from_y: f64, to_y: f64, rng: &mut StdRng) -> Vec<Point3<f64>> {
        let n = ((from_y - to_y) / 0.001).round() as usize;
        (0..=n)
            .map(|i| {
                let p = truth(from_y - (from_y - to_y) * i as f64 / n as f64);
                p + nalgebra::Vector3::new(
                    rng.random_range(-1e-3..1e-3),
                    0.0,
                    rng.random_range(-1e-3..1e-3),
                )
            })
            .collect()
    }

    fn rms_error(points: &[Point3<f64>]) -> f64 {
        let e: f64 = points
            .iter()
            .map(|p| {
                let t = truth(p.y);
                (p.x - t.x).powi(2) + (p.z - t.z).powi(2)
            })
            .sum();
        (e / points.len() as f64).sqrt()
    }

    #[test]
    fn fusing_overlapping_observations_averages_their_noise_and_extends_the_map() {
        let mut rng = StdRng::seed_from_u64(7);
        let first = observe(0.15, -0.05, &mut rng);
        let mut map = EdgeMap::new(&first, &SurfaceNormals::default(), 0.005);
        let single = rms_error(map.points());
        // Four more views, each 20 mm further along, as while the arm moves.
        for k in 1..=4 {
            let shift = 0.02 * k as f64;
            map.fuse(
                &observe(0.15 - shift, -0.05 - shift, &mut rng),
                &SurfaceNormals::default(),
            );
        }
        let ends = map.points().last().unwrap();
        assert!((ends.y + 0.13).abs() < 0.006, "map ends at y = {}", ends.y);
        // Where all five views overlap (y from 0.07 down to -0.05), the error has fallen.
        let overlap: Vec<Point3<f64>> = map
            .points()
            .iter()
            .filter(|p| (-0.05..=0.07).contains(&p.y))
            .cloned()
            .collect();
        let fused = rms_error(&overlap);
        assert!(
            fused < 0.7 * single,
            "fused {fused:.2e} vs single {single:.2e}"
        );
        // No gaps and no repeated points across the extensions.
        for w in map.points().windows(2) {
            let d = (w[1] - w[0]).norm();
            assert!(d > 1e-4 && d < 0.008, "{d}");
        }
    }

    /// Five views of the same stretch, each shifted by `offset(k)` in x on top of its noise;
    /// the map's agreement after fusing them.
    fn agreement_of(offset: impl Fn(usize) -> f64, rng: &mut StdRng) -> ViewAgreement {
        let shifted = |k: usize, rng: &mut StdRng| -> Vec<Point3<f64>> {
            observe(0.10, -0.05, rng)
                .into_iter()
                .map(|p| p + Vector3::new(offset(k), 0.0, 0.0))
                .collect()
        };
        let mut map = EdgeMap::new(&shifted(0, rng), &SurfaceNormals::default(), 0.005);
        for k in 1..5 {
            map.fuse(&shifted(k, rng), &SurfaceNormals::default());
        }
        *map.agreement()
    }

    #[test]
    fn the_views_disagree_by_their_own_errors_not_by_what_they_share() {
        let mut rng = StdRng::seed_from_u64(11);
        // Noise alone: ±1 mm uniform in x and z is 0.82 mm RMS across the edge per point,
        // less where resampling blends neighbours.
        let noise = agreement_of(|_| 0.0, &mut rng);
        let noise_mm = noise.view_rms_m().unwrap() * 1e3;
        assert!((0.3..0.9).contains(&noise_mm), "{noise_mm}");
        assert!(noise.fused() > 100);
        // An offset every view shares is not seen.
        let shared = agreement_of(|_| 0.002, &mut rng).view_rms_m().unwrap() * 1e3;
        assert!((shared - noise_mm).abs() < 0.2, "{shared} vs {noise_mm}");
        // Views 2 mm apart (alternately ±1 mm) are: one view is about 1 mm off the mean.
        let apart = agreement_of(|k| if k % 2 == 0 { 0.001 } else { -0.001 }, &mut rng);
        let apart_mm = apart.view_rms_m().unwrap() * 1e3;
        assert!(
            apart_mm > (noise_mm * noise_mm + 0.6).sqrt(),
            "{apart_mm} vs noise {noise_mm}"
        );
        let mut both = noise;
        both.merge(&apart);
        assert_eq!(both.fused(), noise.fused() + apart.fused());
        assert!(ViewAgreement::default().view_rms_m().is_none());
    }

    #[test]
    fn an_observation_of_something_else_is_not_fused() {
        let mut rng = StdRng::seed_from_u64(3);
        let first = observe(0.10, -0.05, &mut rng);
        let mut map = EdgeMap::new(&first, &SurfaceNormals::default(), 0.005);
        let before = map.points().to_vec();
        let elsewhere: Vec<Point3<f64>> = observe(0.10, -0.20, &mut rng)
            .into_iter()
            .map(|p| p + nalgebra::Vector3::new(0.05, 0.0, 0.0))
            .collect();
        map.fuse(&elsewhere, &SurfaceNormals::default());
        assert_eq!(map.points(), before.as_slice());
    }

    /// The true surface normal at height-ordinate `y`: out of the material towards -x, turning
    /// about z by up to ±17° along the edge.
    fn true_normal(y: f64) -> Vector3<f64> {
        Vector3::new(-1.0, 2.0 * y, 0.0).normalize()
    }

    /// Normals of an observation, each off its true direction by noise of about 6°.
    fn noisy_normals(points: &[Point3<f64>], rng: &mut StdRng) -> Vec<Vector3<f64>> {
        points
            .iter()
            .map(|p| {
                let noise = Vector3::new(
                    rng.random_range(-0.1..0.1),
                    rng.random_range(-0.1..0.1),
                    rng.random_range(-0.1..0.1),
                );
                (true_normal(p.y) + noise).normalize()
            })
            .collect()
    }

    #[test]
    fn the_map_carries_smoothed_normals_through_fusion_and_extension() {
        let mut rng = StdRng::seed_from_u64(11);
        let first = observe(0.15, -0.05, &mut rng);
        let normals = SurfaceNormals::new(&first, &noisy_normals(&first, &mut rng));
        let mut map = EdgeMap::new(&first, &normals, 0.005);
        for k in 1..=3 {
            let shift = 0.03 * k as f64;
            let seen = observe(0.15 - shift, -0.05 - shift, &mut rng);
            let normals = SurfaceNormals::new(&seen, &noisy_normals(&seen, &mut rng));
            map.fuse(&seen, &normals);
        }
        assert!(map.points().last().unwrap().y < -0.13);
        // Every vertex, extensions included, and every point between them has a normal close
        // to the truth: the noise (about 6° per observed normal) is averaged out.
        let mut worst: f64 = 0.0;
        for w in map.points().windows(2) {
            for p in [w[0], Point3::from((w[0].coords + w[1].coords) / 2.0)] {
                let n = map.normal_at(&p).expect("a normal everywhere");
                assert!((n.norm() - 1.0).abs() < 1e-9);
                worst = worst.max(n.angle(&true_normal(p.y)));
            }
        }
        assert!(
            worst < 2f64.to_radians(),
            "worst {:.2}°",
            worst.to_degrees()
        );
    }

    #[test]
    fn without_usable_normals_the_map_has_none_and_later_ones_fill_in() {
        let mut rng = StdRng::seed_from_u64(5);
        let first = observe(0.10, -0.05, &mut rng);
        // A list of the wrong length, or with a zero normal, is no normals at all.
        let short = SurfaceNormals::new(&first, &[Vector3::x()]);
        let mut zeros = noisy_normals(&first, &mut rng);
        zeros[3] = Vector3::zeros();
        let zero = SurfaceNormals::new(&first, &zeros);
        for normals in [short, zero] {
            let map = EdgeMap::new(&first, &normals, 0.005);
            assert!(map.normal_at(&first[20]).is_none());
        }
        let mut map = EdgeMap::new(&first, &SurfaceNormals::default(), 0.005);
        let again = observe(0.10, -0.05, &mut rng);
        map.fuse(
            &again,
            &SurfaceNormals::new(&again, &noisy_normals(&again, &mut rng)),
        );
        let p = map.points()[10];
        assert!(map.normal_at(&p).unwrap().angle(&true_normal(p.y)) < 3f64.to_radians());
        // An extension seen without normals holds the last normal known before it.
        let end = *map.points().last().unwrap();
        let last_known = map.normal_at(&end).unwrap();
        map.fuse(&observe(0.0, -0.15, &mut rng), &SurfaceNormals::default());
        let far = *map.points().last().unwrap();
        assert!(far.y < -0.14);
        assert!(map.normal_at(&far).unwrap().angle(&last_known) < 1e-12);
    }
}
