//! Smooth top-edge height profiles: a base height plus a linear ramp plus Gaussian bumps and
//! dips along the horizontal coordinate, so the edge has continuous, varying slope.

/// One Gaussian term `amplitude * exp(-((s - centre) / width)^2 / 2)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Bump {
    pub centre: f64,
    pub width: f64,
    pub amplitude: f64,
}

/// Height `z(s) = base + slope * s + sum of bumps`, all in metres.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct HeightProfile {
    pub base: f64,
    pub slope: f64,
    pub bumps: Vec<Bump>,
}

impl HeightProfile {
    pub fn height(&self, s: f64) -> f64 {
        self.base
            + self.slope * s
            + self
                .bumps
                .iter()
                .map(|b| b.amplitude * gaussian((s - b.centre) / b.width))
                .sum::<f64>()
    }

    /// dz/ds.
    pub fn derivative(&self, s: f64) -> f64 {
        self.slope
            + self
                .bumps
                .iter()
                .map(|b| {
                    let u = (s - b.centre) / b.width;
                    -b.amplitude * u / b.width * gaussian(u)
                })
                .sum::<f64>()
    }

    /// Upper bound of the height over `[lo, hi]`, found by dense sampling plus a margin that
    /// covers what the samples could miss.
    pub fn max_over(&self, lo: f64, hi: f64) -> f64 {
        const SAMPLES: usize = 2000;
        let step = (hi - lo) / SAMPLES as f64;
        let (mut max_h, mut max_slope) = (f64::NEG_INFINITY, 0.0_f64);
        for i in 0..=SAMPLES {
            let s = lo + step * i as f64;
            max_h = max_h.max(self.height(s));
            max_slope = max_slope.max(self.derivative(s).abs());
        }
        max_h + max_slope * step
    }
}

fn gaussian(u: f64) -> f64 {
    (-0.5 * u * u).exp()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn profile() -> HeightProfile {
        HeightProfile {
            base: 0.2,
            slope: 0.05,
            bumps: vec![Bump {
                centre: 0.1,
                width: 0.05,
                amplitude: 0.03,
            }],
        }
    }

    #[test]
    fn derivative_matches_finite_difference() {
        let p = profile();
        for s in [-0.3, -0.05, 0.0, 0.08, 0.1, 0.17, 0.3] {
            let h = 1e-6;
            let fd = (p.height(s + h) - p.height(s - h)) / (2.0 * h);
            assert!((fd - p.derivative(s)).abs() < 1e-7);
        }
    }

    #[test]
    fn max_over_bounds_the_peak() {
        let p = profile();
        let m = p.max_over(-0.3, 0.3);
        let peak = (0..=60000)
            .map(|i| p.height(-0.3 + 0.6 * f64::from(i) / 60000.0))
            .fold(f64::NEG_INFINITY, f64::max);
        assert!(m >= peak && m - peak < 1e-3);
    }
}
