//! Deterministic standard normal draws for the noise models: a seed per block of rows (so
//! blocks fill in parallel and the result does not depend on the number of threads), and
//! Gaussian values from a table of standard normal quantiles indexed by 16 random bits (four
//! draws per 64-bit random number): the distribution is exact to 4e-5 σ except that tails
//! beyond ±4.3 σ are cut off.

use rand::rngs::SmallRng;
use rand::{RngCore, SeedableRng};

/// Random bits per Gaussian draw; the quantile table has 2^this entries.
const NORMAL_BITS: u32 = 16;

/// The RNG seed of noise block `index` (a SplitMix64 step, so nearby seeds and blocks give
/// unrelated streams).
pub(crate) fn block_seed(seed: u64, index: usize) -> u64 {
    let mut z = seed.wrapping_add(
        (index as u64)
            .wrapping_add(1)
            .wrapping_mul(0x9E37_79B9_7F4A_7C15),
    );
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Standard normal draws from a seeded RNG through the quantile table.
pub(crate) struct Gaussian {
    rng: SmallRng,
    table: &'static [f64],
    bits: u64,
    left: u32,
}

impl Gaussian {
    pub(crate) fn new(seed: u64) -> Self {
        Self {
            rng: SmallRng::seed_from_u64(seed),
            table: normal_quantiles(),
            bits: 0,
            left: 0,
        }
    }

    pub(crate) fn draw(&mut self) -> f64 {
        if self.left == 0 {
            self.bits = self.rng.next_u64();
            self.left = u64::BITS / NORMAL_BITS;
        }
        let index = (self.bits & ((1 << NORMAL_BITS) - 1)) as usize;
        self.bits >>= NORMAL_BITS;
        self.left -= 1;
        self.table[index]
    }
}

/// Standard normal quantiles at the probability midpoints of 2^NORMAL_BITS equally likely
/// bins, from a trapezoid-rule CDF on a fine grid; built once.
pub(crate) fn normal_quantiles() -> &'static [f64] {
    static TABLE: std::sync::OnceLock<Vec<f64>> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        const LIMIT: f64 = 6.0;
        const STEP: f64 = 1e-4;
        let n = 1usize << NORMAL_BITS;
        let pdf = |x: f64| (-0.5 * x * x).exp() / (2.0 * std::f64::consts::PI).sqrt();
        let mut table = Vec::with_capacity(n);
        let (mut x, mut cdf) = (-LIMIT, 0.0);
        for i in 0..n {
            let target = (i as f64 + 0.5) / n as f64;
            loop {
                let next = cdf + 0.5 * STEP * (pdf(x) + pdf(x + STEP));
                if next >= target {
                    table.push(x + STEP * (target - cdf) / (next - cdf));
                    break;
                }
                (x, cdf) = (x + STEP, next);
            }
        }
        table
    })
}
