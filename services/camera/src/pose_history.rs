//! A short history of timed samples (the arm's flange poses by their states' stamps) and the
//! value at any instant within it: interpolated between the two samples around the instant
//! (translation lerped, rotation slerped), or the nearest sample, said so, when the history
//! does not reach it. The camera stamps each frame with the pose at its exposure instant from
//! it. Pure logic.

use nalgebra::Isometry3;
use std::collections::VecDeque;

/// A value that can be blended between two samples.
pub trait Blend: Clone {
    /// The value a fraction `s` ∈ [0, 1] of the way from `self` to `other`.
    fn blend(&self, other: &Self, s: f64) -> Self;
}

impl Blend for Isometry3<f64> {
    fn blend(&self, other: &Self, s: f64) -> Self {
        // Slerp is undefined only between opposite rotations, which two states of a moving arm
        // a few milliseconds apart never are; the nearer one stands in then.
        self.try_lerp_slerp(other, s, 1e-12)
            .unwrap_or(if s < 0.5 { *self } else { *other })
    }
}

/// How an instant was covered.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Coverage {
    /// Between two samples (or on one).
    Within,
    /// Before the oldest sample: the oldest stands in.
    BeforeOldest,
    /// After the newest sample: the newest stands in.
    AfterNewest,
}

/// Samples by stamp (ns), oldest first, spanning at most `span_ns` back from the newest.
#[derive(Debug, Clone)]
pub struct History<T> {
    samples: VecDeque<(u64, T)>,
    span_ns: u64,
}

impl<T: Blend> History<T> {
    /// An empty history keeping `span_ns` of samples.
    pub fn new(span_ns: u64) -> Self {
        Self {
            samples: VecDeque::new(),
            span_ns,
        }
    }

    /// Adds a sample in stamp order (one arriving late goes where it belongs; one with the
    /// stamp of another replaces it) and forgets those older than the span.
    pub fn push(&mut self, stamp_ns: u64, value: T) {
        let at = self.samples.partition_point(|(t, _)| *t < stamp_ns);
        match self.samples.get_mut(at) {
            Some((t, v)) if *t == stamp_ns => *v = value,
            _ => self.samples.insert(at, (stamp_ns, value)),
        }
        let newest = self.samples.back().map_or(0, |(t, _)| *t);
        while self
            .samples
            .front()
            .is_some_and(|(t, _)| newest - t > self.span_ns)
        {
            self.samples.pop_front();
        }
    }

    /// The value at `instant_ns` and how it was covered; `None` while the history is empty.
    pub fn at(&self, instant_ns: u64) -> Option<(T, Coverage)> {
        let (oldest, newest) = (self.samples.front()?, self.samples.back()?);
        if instant_ns < oldest.0 {
            return Some((oldest.1.clone(), Coverage::BeforeOldest));
        }
        if instant_ns > newest.0 {
            return Some((newest.1.clone(), Coverage::AfterNewest));
        }
        // The first sample at or after the instant; the one before it, if any, is before it.
        let after = self.samples.partition_point(|(t, _)| *t < instant_ns);
        let (t1, v1) = &self.samples[after];
        if *t1 == instant_ns || after == 0 {
            return Some((v1.clone(), Coverage::Within));
        }
        let (t0, v0) = &self.samples[after - 1];
        let s = (instant_ns - t0) as f64 / (t1 - t0) as f64;
        Some((v0.blend(v1, s), Coverage::Within))
    }

    /// The newest sample's value.
    pub fn newest(&self) -> Option<&T> {
        self.samples.back().map(|(_, v)| v)
    }
}

/// The flange poses of the arm by their states' stamps.
pub type PoseHistory = History<Isometry3<f64>>;

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    const MS: u64 = 1_000_000;

    /// A known motion: along x at 0.1 m/s and about z at 0.5 rad/s, from t = 1 s.
    fn pose(t_ns: u64) -> Isometry3<f64> {
        let t = (t_ns as f64 - 1e9) * 1e-9;
        Isometry3::from_parts(
            Vector3::new(0.1 * t, 0.2, 0.3).into(),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.5 * t),
        )
    }

    fn close(a: &Isometry3<f64>, b: &Isometry3<f64>) -> bool {
        (a.translation.vector - b.translation.vector).norm() < 1e-12
            && a.rotation.angle_to(&b.rotation) < 1e-12
    }

    fn history(stamps: &[u64]) -> PoseHistory {
        let mut h = PoseHistory::new(1_000 * MS);
        for &t in stamps {
            h.push(t, pose(t));
        }
        h
    }

    #[test]
    fn interpolation_is_exact_on_a_steady_motion() {
        let h = history(
            &(0..20)
                .map(|i| 1_000 * MS + i * 10 * MS)
                .collect::<Vec<_>>(),
        );
        for instant in [1_000 * MS, 1_003 * MS, 1_047_500_000, 1_190 * MS] {
            let (p, coverage) = h.at(instant).unwrap();
            assert_eq!(coverage, Coverage::Within);
            assert!(close(&p, &pose(instant)), "at {instant}");
        }
        // Halfway between two samples is neither of them.
        let (p, _) = h.at(1_005 * MS).unwrap();
        assert!(!close(&p, &pose(1_000 * MS)) && !close(&p, &pose(1_010 * MS)));
    }

    #[test]
    fn an_instant_outside_the_history_takes_the_nearest_and_says_so() {
        assert!(PoseHistory::new(MS).at(5).is_none());
        let h = history(&[1_000 * MS, 1_010 * MS, 1_020 * MS]);
        let (p, coverage) = h.at(900 * MS).unwrap();
        assert_eq!(coverage, Coverage::BeforeOldest);
        assert!(close(&p, &pose(1_000 * MS)));
        let (p, coverage) = h.at(1_500 * MS).unwrap();
        assert_eq!(coverage, Coverage::AfterNewest);
        assert!(close(&p, &pose(1_020 * MS)));
        assert!(close(h.newest().unwrap(), &pose(1_020 * MS)));
    }

    #[test]
    fn late_and_repeated_samples_go_in_stamp_order_and_old_ones_are_forgotten() {
        let h = history(&[1_000 * MS, 1_020 * MS, 1_010 * MS, 1_030 * MS]);
        let (p, coverage) = h.at(1_015 * MS).unwrap();
        assert_eq!(coverage, Coverage::Within);
        assert!(close(&p, &pose(1_015 * MS)));
        assert!(close(h.newest().unwrap(), &pose(1_030 * MS)));

        let mut h = history(&[1_000 * MS, 1_010 * MS]);
        h.push(1_010 * MS, pose(2_000 * MS));
        assert!(close(&h.at(1_010 * MS).unwrap().0, &pose(2_000 * MS)));

        let mut h = PoseHistory::new(100 * MS);
        for t in [1_000 * MS, 1_050 * MS, 1_120 * MS] {
            h.push(t, pose(t));
        }
        assert_eq!(h.at(1_010 * MS).unwrap().1, Coverage::BeforeOldest);
        assert_eq!(h.at(1_060 * MS).unwrap().1, Coverage::Within);
    }

    #[test]
    fn rotations_take_the_short_way_round() {
        let a = Isometry3::rotation(Vector3::z() * 3.0);
        let b = Isometry3::rotation(Vector3::z() * -3.0);
        let mid = a.blend(&b, 0.5);
        // The short way from 3 rad to -3 rad passes through π, not 0.
        assert!((mid.rotation.angle() - std::f64::consts::PI).abs() < 1e-9);
    }
}
