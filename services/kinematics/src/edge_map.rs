//! The edge as the cell has seen it so far, in the robot base frame: each new observation (taken
//! while the arm moves, each point already in base frame through its frame's capture pose) is
//! fused into one polyline, a running mean where it overlaps what was seen before and an
//! extension where it sees further, so the rest of the path is planned on every observation so
//! far rather than on the latest alone. Pure geometry.

use crate::path;
use nalgebra::Point3;

/// A map vertex takes an observation's point only within this distance, metres.
const GATE_M: f64 = 0.01;
/// A vertex's weight stops growing here, so later observations (nearer, and seen after any
/// drift) keep a say of at least 1 / (1 + MAX_WEIGHT).
const MAX_WEIGHT: f64 = 4.0;

#[derive(Debug, Clone)]
pub struct EdgeMap {
    points: Vec<Point3<f64>>,
    weights: Vec<f64>,
    spacing_m: f64,
}

impl EdgeMap {
    /// A map of one observation (ordered along the edge), resampled every `spacing_m`.
    pub fn new(seen: &[Point3<f64>], spacing_m: f64) -> Self {
        let points = path::resample(seen, spacing_m);
        Self {
            weights: vec![1.0; points.len()],
            points,
            spacing_m,
        }
    }

    pub fn points(&self) -> &[Point3<f64>] {
        &self.points
    }

    /// Fuses an observation: every map vertex it passes within [`GATE_M`] (projecting inside
    /// it, not past its ends) moves to the weighted mean of itself and the observation's
    /// nearest point; the part of the observation beyond the map's end extends the map.
    pub fn fuse(&mut self, seen: &[Point3<f64>]) {
        let seen = path::resample(seen, self.spacing_m);
        if seen.len() < 2 {
            return;
        }
        let last_segment = seen.len() - 2;
        for (p, w) in self.points.iter_mut().zip(self.weights.iter_mut()) {
            let Some((i, f, d)) = path::project(&seen, p) else {
                continue;
            };
            let at_end = (i == 0 && f <= 0.0) || (i == last_segment && f >= 1.0);
            if d > GATE_M || at_end {
                continue;
            }
            let nearest = seen[i] + (seen[i + 1] - seen[i]) * f;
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
            self.weights
                .extend(std::iter::repeat_n(1.0, extension.len() - 1));
        }
    }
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
        let mut map = EdgeMap::new(&first, 0.005);
        let single = rms_error(map.points());
        // Four more views, each 20 mm further along, as while the arm moves.
        for k in 1..=4 {
            let shift = 0.02 * k as f64;
            map.fuse(&observe(0.15 - shift, -0.05 - shift, &mut rng));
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

    #[test]
    fn an_observation_of_something_else_is_not_fused() {
        let mut rng = StdRng::seed_from_u64(3);
        let first = observe(0.10, -0.05, &mut rng);
        let mut map = EdgeMap::new(&first, 0.005);
        let before = map.points().to_vec();
        let elsewhere: Vec<Point3<f64>> = observe(0.10, -0.20, &mut rng)
            .into_iter()
            .map(|p| p + nalgebra::Vector3::new(0.05, 0.0, 0.0))
            .collect();
        map.fuse(&elsewhere);
        assert_eq!(map.points(), before.as_slice());
    }
}
