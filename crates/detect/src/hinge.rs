//! Sub-sample location of where a profile leaves a line: a least-squares fit of the hinged
//! quadratic `r(t) = c + a · max(0, t − t0)²` to samples `(t, r)`.
//!
//! A cylinder tangent to a plane leaves it quadratically, `r ≈ (t − t0)² / 2R`, so fitting
//! this model to every sample around the start, instead of thresholding one, locates `t0` to a
//! fraction of the sample spacing even when the noise is larger than the residual near `t0`.
//! For a given `t0` the model is linear in `(c, a)`; suffix sums of powers of `t` make each
//! evaluation O(log n), so all sample intervals are scanned and the best refined.

/// Sub-steps evaluated inside each sample interval during the scan.
const SCAN_SUBSTEPS: usize = 4;
/// Golden-section iterations of the refinement around the best scanned `t0`.
const REFINE_ITERATIONS: usize = 40;

/// A fitted hinge.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Hinge {
    /// Where the profile leaves the line.
    pub t0: f64,
    /// Curvature coefficient: `1 / 2R` for a tangent circle of radius `R`.
    pub a: f64,
    /// Residual of the line (flat part).
    pub c: f64,
    /// Samples beyond `t0`.
    pub beyond: usize,
}

/// Suffix sums of `τ^m` (m = 0..4) and `τ^m r` (m = 0..2) over samples `k..`.
struct Sums {
    /// Centred abscissae, increasing.
    tau: Vec<f64>,
    /// `s[k][m]` = Σ_{j ≥ k} τ_j^m.
    s: Vec<[f64; 5]>,
    /// `rs[k][m]` = Σ_{j ≥ k} τ_j^m r_j.
    rs: Vec<[f64; 3]>,
    sum_r: f64,
    sum_rr: f64,
}

impl Sums {
    fn new(tau: Vec<f64>, r: &[f64]) -> Self {
        let n = tau.len();
        let mut s = vec![[0.0; 5]; n + 1];
        let mut rs = vec![[0.0; 3]; n + 1];
        for j in (0..n).rev() {
            let (t, rj) = (tau[j], r[j]);
            let pow = [1.0, t, t * t, t * t * t, t * t * t * t];
            for m in 0..5 {
                s[j][m] = s[j + 1][m] + pow[m];
            }
            for m in 0..3 {
                rs[j][m] = rs[j + 1][m] + pow[m] * rj;
            }
        }
        Self {
            tau,
            s,
            rs,
            sum_r: r.iter().sum(),
            sum_rr: r.iter().map(|x| x * x).sum(),
        }
    }

    /// Least-squares (c, a), or c alone for a given curvature `fixed_a`, the sum of squared
    /// errors and the count beyond `t0` (centred).
    fn solve(&self, t0: f64, fixed_a: Option<f64>) -> Option<(f64, f64, f64, usize)> {
        let k = self.tau.partition_point(|&t| t <= t0);
        let (s, rs) = (&self.s[k], &self.rs[k]);
        let (t1, t2, t3, t4) = (t0, t0 * t0, t0 * t0 * t0, t0 * t0 * t0 * t0);
        let sx = s[2] - 2.0 * t1 * s[1] + t2 * s[0];
        let sxx = s[4] - 4.0 * t1 * s[3] + 6.0 * t2 * s[2] - 4.0 * t3 * s[1] + t4 * s[0];
        let sxr = rs[2] - 2.0 * t1 * rs[1] + t2 * rs[0];
        let n = self.tau.len() as f64;
        let beyond = self.tau.len() - k;
        if let Some(a) = fixed_a {
            let c = (self.sum_r - a * sx) / n;
            let sse = self.sum_rr - 2.0 * c * self.sum_r - 2.0 * a * sxr
                + n * c * c
                + 2.0 * c * a * sx
                + a * a * sxx;
            return Some((c, a, sse, beyond));
        }
        let det = n * sxx - sx * sx;
        if det.is_nan() || det <= 1e-12 * n * sxx.abs().max(f64::MIN_POSITIVE) {
            return None;
        }
        let c = (sxx * self.sum_r - sx * sxr) / det;
        let a = (n * sxr - sx * self.sum_r) / det;
        let sse = self.sum_rr - c * self.sum_r - a * sxr;
        Some((c, a, sse, beyond))
    }
}

/// Fits the hinge to samples with increasing `t`, with `t0` constrained so that at least
/// `min_before` samples lie before it and `min_beyond` beyond it; with `fixed_a` the curvature
/// is given and only `t0` and `c` are fitted. `None` when there are too few samples or the fit
/// is degenerate.
pub(crate) fn fit_hinge(
    t: &[f64],
    r: &[f64],
    min_before: usize,
    min_beyond: usize,
    fixed_a: Option<f64>,
) -> Option<Hinge> {
    let n = t.len();
    let (min_before, min_beyond) = (min_before.max(1), min_beyond.max(2));
    if n != r.len() || n < min_before + min_beyond {
        return None;
    }
    let mean = t.iter().sum::<f64>() / n as f64;
    let sums = Sums::new(t.iter().map(|x| x - mean).collect(), r);
    let tau = &sums.tau;
    let sse = |t0: f64| {
        sums.solve(t0, fixed_a)
            .map_or(f64::INFINITY, |(_, _, e, _)| e)
    };
    // t0 in [tau[lo], tau[hi]) keeps min_before samples at or before and min_beyond after.
    let (lo, hi) = (min_before - 1, n - min_beyond);
    let mut best = (f64::INFINITY, tau[lo]);
    for k in lo..hi {
        for step in 0..SCAN_SUBSTEPS {
            let t0 = tau[k] + (tau[k + 1] - tau[k]) * step as f64 / SCAN_SUBSTEPS as f64;
            let e = sse(t0);
            if e < best.0 {
                best = (e, t0);
            }
        }
    }
    if !best.0.is_finite() {
        return None;
    }
    // Golden-section search within one scan step either side.
    let k = tau.partition_point(|&x| x <= best.1).clamp(1, n - 1);
    let h = (tau[k] - tau[k - 1]) / SCAN_SUBSTEPS as f64;
    let (mut a, mut b) = ((best.1 - h).max(tau[lo]), (best.1 + h).min(tau[hi]));
    let g = (5f64.sqrt() - 1.0) / 2.0;
    for _ in 0..REFINE_ITERATIONS {
        let (x1, x2) = (b - g * (b - a), a + g * (b - a));
        if sse(x1) <= sse(x2) {
            b = x2;
        } else {
            a = x1;
        }
    }
    let mid = (a + b) / 2.0;
    let t0 = if sse(mid) <= best.0 { mid } else { best.1 };
    let (c, a, _, beyond) = sums.solve(t0, fixed_a)?;
    Some(Hinge {
        t0: t0 + mean,
        a,
        c,
        beyond,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_hinge_is_recovered_between_samples() {
        let t: Vec<f64> = (0..100).map(|i| i as f64 * 0.002).collect();
        let t0 = 0.1234;
        let r: Vec<f64> = t
            .iter()
            .map(|&x| 0.001 + 2.0 * (x - t0).max(0.0).powi(2))
            .collect();
        let h = fit_hinge(&t, &r, 5, 5, None).unwrap();
        assert!((h.t0 - t0).abs() < 1e-6, "{h:?}");
        assert!(
            (h.a - 2.0).abs() < 1e-6 && (h.c - 0.001).abs() < 1e-9,
            "{h:?}"
        );
        assert_eq!(h.beyond, t.iter().filter(|&&x| x > h.t0).count());
        let fixed = fit_hinge(&t, &r, 5, 5, Some(2.0)).unwrap();
        assert!((fixed.t0 - t0).abs() < 1e-6 && fixed.a == 2.0, "{fixed:?}");
    }

    #[test]
    fn noisy_hinge_is_located_well_below_the_threshold_crossing() {
        // Circle of R = 0.25 m leaving the line at 0.1 m, 3.7 mm deterministic pseudo-noise:
        // a 10 mm threshold would fire about 70 mm late.
        let t: Vec<f64> = (0..120).map(|i| i as f64 * 0.0015).collect();
        let mut state = 99u64;
        let r: Vec<f64> = t
            .iter()
            .map(|&x| {
                state = state
                    .wrapping_mul(6_364_136_223_846_793_005)
                    .wrapping_add(1);
                let noise = ((state >> 33) as f64 / (1u64 << 31) as f64 - 0.5) * 0.0037 * 3.46;
                let s = (x - 0.1).max(0.0);
                0.25 - (0.25f64 * 0.25 - s * s).sqrt() + noise
            })
            .collect();
        let h = fit_hinge(&t, &r, 5, 5, None).unwrap();
        assert!((h.t0 - 0.1).abs() < 0.02, "{h:?}");
        assert!(h.a > 0.0);
    }

    #[test]
    fn too_few_samples_give_none() {
        assert!(fit_hinge(&[0.0, 1.0, 2.0], &[0.0, 0.0, 1.0], 2, 2, None).is_none());
        assert!(fit_hinge(&[0.0, 1.0], &[0.0], 1, 1, None).is_none());
    }
}
