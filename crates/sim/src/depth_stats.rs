//! Statistics of depth images that tell a real D435's depth from a simple noise model: the
//! temporal noise per depth, its spatial correlation, the disparity quantisation, the invalid
//! bands and mixed pixels at depth steps, the fill and the slow bow of a plane. Pure functions
//! over 16-bit millimetre depth images (0 = no depth), computed the same way on real and
//! simulated frames so the two can be compared (see `tests/d435_depth_stats.rs`).
//!
//! Most estimators take two frames of the same static scene: their difference removes the
//! scene and whatever error repeats from frame to frame, leaving the temporal noise.

/// A row-major depth image in millimetres, 0 where there is no depth.
#[derive(Debug, Clone, Copy)]
pub struct DepthImage<'a> {
    pub width: usize,
    pub height: usize,
    pub depth_mm: &'a [u16],
}

impl<'a> DepthImage<'a> {
    /// The image of `depth_mm` rows of `width` pixels (a partial last row is ignored).
    pub fn new(width: usize, depth_mm: &'a [u16]) -> Self {
        let height = depth_mm.len().checked_div(width).unwrap_or(0);
        Self {
            width,
            height,
            depth_mm,
        }
    }

    fn at(&self, u: usize, v: usize) -> u16 {
        self.depth_mm[v * self.width + u]
    }

    /// Whether the pixel and its four neighbours all have depth within `SMOOTH_REL` of it.
    fn smooth(&self, u: usize, v: usize) -> bool {
        if u == 0 || v == 0 || u + 1 >= self.width || v + 1 >= self.height {
            return false;
        }
        let z = f64::from(self.at(u, v));
        z > 0.0
            && [(u - 1, v), (u + 1, v), (u, v - 1), (u, v + 1)]
                .iter()
                .all(|&(a, b)| (f64::from(self.at(a, b)) - z).abs() <= SMOOTH_REL * z)
    }
}

/// Neighbours within this fraction of a pixel's depth count as the same smooth surface.
const SMOOTH_REL: f64 = 0.03;
/// Values beyond this many robust σ from the median are outliers (flying pixels, steps).
const OUTLIER_SIGMAS: f64 = 5.0;
/// The MAD of a normal distribution times this is its σ.
const MAD_TO_SIGMA: f64 = 1.4826;
/// Fewest samples for a figure to be given.
const MIN_SAMPLES: usize = 200;

fn median(values: &mut [f64]) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    values.sort_by(f64::total_cmp);
    let n = values.len();
    Some(if n % 2 == 1 {
        values[n / 2]
    } else {
        0.5 * (values[n / 2 - 1] + values[n / 2])
    })
}

/// The `q`-quantile (0..1) by nearest rank of sorted `values`.
fn quantile(sorted: &[f64], q: f64) -> f64 {
    let i = ((sorted.len() as f64 - 1.0) * q).round() as usize;
    sorted[i]
}

/// The values within `OUTLIER_SIGMAS` robust σ of their median (at least `floor` from it).
fn without_outliers(values: &[f64], floor: f64) -> Vec<f64> {
    let mut sorted = values.to_vec();
    let Some(m) = median(&mut sorted) else {
        return Vec::new();
    };
    let mut dev: Vec<f64> = values.iter().map(|x| (x - m).abs()).collect();
    let mad = median(&mut dev).unwrap_or(0.0);
    let limit = (OUTLIER_SIGMAS * MAD_TO_SIGMA * mad).max(floor);
    values
        .iter()
        .copied()
        .filter(|x| (x - m).abs() <= limit)
        .collect()
}

fn std_dev(values: &[f64]) -> f64 {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    (values.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt()
}

/// Pixels smooth in both frames (see `SMOOTH_REL`) whose mean depth lies in `lo_mm..hi_mm`,
/// as (index, mean depth mm, difference a − b mm).
fn smooth_pairs(a: &DepthImage, b: &DepthImage, lo_mm: f64, hi_mm: f64) -> Vec<(usize, f64, f64)> {
    let mut out = Vec::new();
    for v in 0..a.height.min(b.height) {
        for u in 0..a.width.min(b.width) {
            if !(a.smooth(u, v) && b.smooth(u, v)) {
                continue;
            }
            let (za, zb) = (f64::from(a.at(u, v)), f64::from(b.at(u, v)));
            let z = 0.5 * (za + zb);
            if (lo_mm..hi_mm).contains(&z) {
                out.push((v * a.width + u, z, za - zb));
            }
        }
    }
    out
}

/// Temporal depth noise σ (mm) of the pixels whose depth lies in `lo_m..hi_m`: the standard
/// deviation of the two frames' difference over √2, on pixels smooth in both frames, outliers
/// beyond 5 robust σ (at least 3 mm) left out. None with fewer than 200 such pixels.
pub fn temporal_sigma_mm(a: &DepthImage, b: &DepthImage, lo_m: f64, hi_m: f64) -> Option<f64> {
    let diffs: Vec<f64> = smooth_pairs(a, b, lo_m * 1000.0, hi_m * 1000.0)
        .into_iter()
        .map(|(_, _, d)| d)
        .collect();
    let kept = without_outliers(&diffs, 3.0);
    (kept.len() >= MIN_SAMPLES).then(|| std_dev(&kept) / std::f64::consts::SQRT_2)
}

/// Spatial correlation of the temporal noise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseCorrelation {
    /// Lag (pixels) at which the autocorrelation along rows falls to 1/e, interpolated.
    pub row_length_px: f64,
    /// The same along columns.
    pub column_length_px: f64,
    /// Autocorrelation at a lag of one pixel along rows and along columns.
    pub row_lag1: f64,
    pub column_lag1: f64,
}

/// Autocorrelation of the two frames' difference in disparity units ((a − b) / z²) on pixels
/// smooth in both frames with depth in `lo_m..hi_m` (outliers beyond 5 robust σ left out,
/// mean removed), along rows and columns up to `max_lag` pixels. None when fewer than 200
/// pixels qualify or a correlation does not fall to 1/e within `max_lag`.
pub fn noise_correlation(
    a: &DepthImage,
    b: &DepthImage,
    lo_m: f64,
    hi_m: f64,
    max_lag: usize,
) -> Option<NoiseCorrelation> {
    let pairs = smooth_pairs(a, b, lo_m * 1000.0, hi_m * 1000.0);
    let scaled: Vec<f64> = pairs.iter().map(|&(_, z, d)| d / (z * z)).collect();
    let kept = without_outliers(&scaled, 0.0);
    if kept.len() < MIN_SAMPLES {
        return None;
    }
    let (lo, hi) = (
        kept.iter().copied().fold(f64::INFINITY, f64::min),
        kept.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    );
    let mean = kept.iter().sum::<f64>() / kept.len() as f64;
    let mut field = vec![f64::NAN; a.width * a.height];
    for (&(i, _, _), &x) in pairs.iter().zip(&scaled) {
        if (lo..=hi).contains(&x) {
            field[i] = x - mean;
        }
    }
    let correlation = |lag: usize, along_rows: bool| {
        let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
        for v in 0..a.height {
            for u in 0..a.width {
                let (u2, v2) = if along_rows {
                    (u + lag, v)
                } else {
                    (u, v + lag)
                };
                if u2 >= a.width || v2 >= a.height {
                    continue;
                }
                let (x, y) = (field[v * a.width + u], field[v2 * a.width + u2]);
                if x.is_nan() || y.is_nan() {
                    continue;
                }
                sxy += x * y;
                sxx += x * x;
                syy += y * y;
            }
        }
        sxy / (sxx * syy).sqrt()
    };
    let length = |along_rows: bool| -> Option<(f64, f64)> {
        let target = (-1.0_f64).exp();
        let mut previous = 1.0;
        let lag1 = correlation(1, along_rows);
        for lag in 1..=max_lag {
            let r = if lag == 1 {
                lag1
            } else {
                correlation(lag, along_rows)
            };
            if r < target {
                let t = (previous - target) / (previous - r);
                return Some((lag as f64 - 1.0 + t, lag1));
            }
            previous = r;
        }
        None
    };
    let (row_length_px, row_lag1) = length(true)?;
    let (column_length_px, column_lag1) = length(false)?;
    Some(NoiseCorrelation {
        row_length_px,
        column_length_px,
        row_lag1,
        column_lag1,
    })
}

/// The spacing (mm) of the depth values the frames take in `lo_m..hi_m`: the median gap
/// between consecutive millimetre values that occur at least 3 times. A stereo camera's
/// quantised disparity leaves depth on discrete levels z²/(fx·b)·Δd apart; continuous noise
/// gives 1 mm (every millimetre occurs). None with fewer than 200 pixels in the range.
pub fn level_spacing_mm(frames: &[DepthImage], lo_m: f64, hi_m: f64) -> Option<f64> {
    let (lo, hi) = (
        (lo_m * 1000.0).round() as u16,
        (hi_m * 1000.0).round() as u16,
    );
    let mut counts = vec![0u32; usize::from(hi.saturating_sub(lo)) + 1];
    let mut total = 0;
    for f in frames {
        for &d in f.depth_mm.iter().filter(|&&d| (lo..=hi).contains(&d)) {
            counts[usize::from(d - lo)] += 1;
            total += 1;
        }
    }
    if total < MIN_SAMPLES {
        return None;
    }
    let occupied: Vec<usize> = (0..counts.len()).filter(|&i| counts[i] >= 3).collect();
    let mut gaps: Vec<f64> = occupied.windows(2).map(|w| (w[1] - w[0]) as f64).collect();
    median(&mut gaps)
}

/// Which side of a near object a depth step along a row is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepSide {
    /// Far on the left, near on the right: the stereo shadow of a left-imager D435.
    Shadow,
    /// Near on the left, far on the right.
    Other,
}

/// One crossing of a depth step along an image row, between the last smooth pixel before it
/// and the first smooth pixel after it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepCrossing {
    pub row: usize,
    pub side: StepSide,
    /// Pixels without depth in between.
    pub invalid_px: usize,
    /// Pixels in between whose depth lies between the two sides (10 % of the step in from
    /// either end).
    pub mixed_px: usize,
    /// The stereo shadow's width fx·b·(1/z_near − 1/z_far) (pixels).
    pub geometric_shadow_px: f64,
}

/// Steps smaller than this fraction of the far depth (and `STEP_MIN_MM`) are not crossings.
const STEP_REL: f64 = 0.08;
const STEP_MIN_MM: f64 = 50.0;
/// Smooth pixels farther apart than this along a row do not bound one crossing.
const STEP_MAX_GAP_PX: usize = 60;

/// The depth steps crossed along every row: consecutive smooth pixels (see `SMOOTH_REL`) at
/// most 60 px apart whose depths differ by more than 8 % of the farther (and 50 mm).
/// `fx_baseline_px_m` is fx (pixels) times the stereo baseline (m).
pub fn step_crossings(image: &DepthImage, fx_baseline_px_m: f64) -> Vec<StepCrossing> {
    let mut out = Vec::new();
    for v in 0..image.height {
        let mut last: Option<usize> = None;
        for u in 0..image.width {
            if !image.smooth(u, v) {
                continue;
            }
            if let Some(u1) = last
                && u - u1 <= STEP_MAX_GAP_PX
            {
                let (z1, z2) = (f64::from(image.at(u1, v)), f64::from(image.at(u, v)));
                let (near, far) = (z1.min(z2), z1.max(z2));
                if far - near > (STEP_REL * far).max(STEP_MIN_MM) {
                    let margin = 0.1 * (far - near);
                    let between = (u1 + 1..u).map(|k| f64::from(image.at(k, v)));
                    let invalid_px = between.clone().filter(|&z| z == 0.0).count();
                    let mixed_px = between
                        .filter(|&z| z > near + margin && z < far - margin)
                        .count();
                    out.push(StepCrossing {
                        row: v,
                        side: if z1 > z2 {
                            StepSide::Shadow
                        } else {
                            StepSide::Other
                        },
                        invalid_px,
                        mixed_px,
                        geometric_shadow_px: fx_baseline_px_m * 1000.0 * (1.0 / near - 1.0 / far),
                    });
                }
            }
            last = Some(u);
        }
    }
    out
}

/// Summary of [`step_crossings`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepStats {
    /// Crossings on the shadow side and on the other side.
    pub shadow_count: usize,
    pub other_count: usize,
    /// Median and 90th percentile of the invalid pixels at shadow-side crossings.
    pub shadow_median_px: f64,
    pub shadow_p90_px: f64,
    /// Median of invalid pixels over the geometric shadow width at shadow-side crossings.
    pub shadow_ratio: f64,
    /// Median of the invalid pixels at other-side crossings.
    pub other_median_px: f64,
    /// Fraction of all crossings with at least one mixed pixel.
    pub mixed_fraction: f64,
    /// Mean number of mixed pixels at the crossings that have any.
    pub mixed_mean_px: f64,
}

/// Summarises crossings; None unless there are at least 10 on each side.
pub fn step_stats(crossings: &[StepCrossing]) -> Option<StepStats> {
    let side =
        |s: StepSide| -> Vec<&StepCrossing> { crossings.iter().filter(|c| c.side == s).collect() };
    let (shadow, other) = (side(StepSide::Shadow), side(StepSide::Other));
    if shadow.len() < 10 || other.len() < 10 {
        return None;
    }
    let mut widths: Vec<f64> = shadow.iter().map(|c| c.invalid_px as f64).collect();
    let shadow_median_px = median(&mut widths)?;
    let shadow_p90_px = quantile(&widths, 0.9);
    let mut ratios: Vec<f64> = shadow
        .iter()
        .map(|c| c.invalid_px as f64 / c.geometric_shadow_px)
        .collect();
    let mut other_widths: Vec<f64> = other.iter().map(|c| c.invalid_px as f64).collect();
    let mixed: Vec<f64> = crossings
        .iter()
        .filter(|c| c.mixed_px > 0)
        .map(|c| c.mixed_px as f64)
        .collect();
    Some(StepStats {
        shadow_count: shadow.len(),
        other_count: other.len(),
        shadow_median_px,
        shadow_p90_px,
        shadow_ratio: median(&mut ratios)?,
        other_median_px: median(&mut other_widths)?,
        mixed_fraction: mixed.len() as f64 / crossings.len() as f64,
        mixed_mean_px: if mixed.is_empty() {
            0.0
        } else {
            mixed.iter().sum::<f64>() / mixed.len() as f64
        },
    })
}

/// How much of an image has depth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fill {
    /// Fraction of all pixels with depth.
    pub valid_fraction: f64,
    /// Median over rows of the run of pixels without depth at the row's left end.
    pub left_border_px: f64,
}

pub fn fill(image: &DepthImage) -> Fill {
    let valid = image.depth_mm.iter().filter(|&&d| d > 0).count();
    let mut runs: Vec<f64> = (0..image.height)
        .map(|v| {
            let row = &image.depth_mm[v * image.width..(v + 1) * image.width];
            row.iter().take_while(|&&d| d == 0).count() as f64
        })
        .collect();
    Fill {
        valid_fraction: valid as f64 / image.depth_mm.len().max(1) as f64,
        left_border_px: median(&mut runs).unwrap_or(0.0),
    }
}

/// The slow error over a plane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bow {
    /// RMS, least and greatest of the block means of the two frames' mean residual (mm).
    pub rms_mm: f64,
    pub min_mm: f64,
    pub max_mm: f64,
    /// Correlation of the two frames' block residuals: the share of the bow that repeats.
    pub repeat_fraction: f64,
}

/// A rectangle of pixels, `u0..u1` × `v0..v1`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Region {
    pub u0: usize,
    pub u1: usize,
    pub v0: usize,
    pub v1: usize,
}

/// The bow of a planar surface seen in `region` with depth in `lo_m..hi_m`: a plane fitted to
/// the mean of both frames (1/z is linear in the pixel coordinates on a plane; fitted by least
/// squares, then again without residuals beyond 3 σ), the residuals averaged over blocks of
/// `block` × `block` pixels that are at least half covered. None with fewer than 4 blocks.
pub fn plane_bow(
    a: &DepthImage,
    b: &DepthImage,
    region: Region,
    lo_m: f64,
    hi_m: f64,
    block: usize,
) -> Option<Bow> {
    let (lo, hi) = (lo_m * 1000.0, hi_m * 1000.0);
    let mut samples = Vec::new();
    for v in region.v0..region.v1.min(a.height) {
        for u in region.u0..region.u1.min(a.width) {
            let (za, zb) = (f64::from(a.at(u, v)), f64::from(b.at(u, v)));
            let z = 0.5 * (za + zb);
            if za > 0.0 && zb > 0.0 && (lo..hi).contains(&z) {
                samples.push((u, v, za, zb));
            }
        }
    }
    let fit = |s: &[(usize, usize, f64, f64)]| -> Option<nalgebra::Vector3<f64>> {
        let mut ata = nalgebra::Matrix3::zeros();
        let mut atb = nalgebra::Vector3::zeros();
        for &(u, v, za, zb) in s {
            let row = nalgebra::Vector3::new(u as f64, v as f64, 1.0);
            ata += row * row.transpose();
            atb += row * (2000.0 / (za + zb));
        }
        ata.lu().solve(&atb)
    };
    let plane = |p: &nalgebra::Vector3<f64>, u: usize, v: usize| {
        1000.0 / (p.x * u as f64 + p.y * v as f64 + p.z)
    };
    let first = fit(&samples)?;
    let residuals: Vec<f64> = samples
        .iter()
        .map(|&(u, v, za, zb)| 0.5 * (za + zb) - plane(&first, u, v))
        .collect();
    let limit = 3.0 * std_dev(&residuals);
    let kept: Vec<_> = samples
        .iter()
        .zip(&residuals)
        .filter(|(_, r)| r.abs() <= limit)
        .map(|(s, _)| *s)
        .collect();
    let p = fit(&kept)?;
    let blocks_u = (region.u1 - region.u0).div_ceil(block);
    let blocks_v = (region.v1 - region.v0).div_ceil(block);
    let mut sums = vec![(0.0, 0.0, 0usize); blocks_u * blocks_v];
    for &(u, v, za, zb) in &kept {
        let z = plane(&p, u, v);
        let k = ((v - region.v0) / block) * blocks_u + (u - region.u0) / block;
        sums[k].0 += za - z;
        sums[k].1 += zb - z;
        sums[k].2 += 1;
    }
    let blocks: Vec<(f64, f64)> = sums
        .iter()
        .filter(|s| s.2 * 2 >= block * block)
        .map(|s| (s.0 / s.2 as f64, s.1 / s.2 as f64))
        .collect();
    if blocks.len() < 4 {
        return None;
    }
    let means: Vec<f64> = blocks.iter().map(|(x, y)| 0.5 * (x + y)).collect();
    let n = blocks.len() as f64;
    let (ma, mb) = (
        blocks.iter().map(|b| b.0).sum::<f64>() / n,
        blocks.iter().map(|b| b.1).sum::<f64>() / n,
    );
    let cov: f64 = blocks.iter().map(|b| (b.0 - ma) * (b.1 - mb)).sum();
    let var_a: f64 = blocks.iter().map(|b| (b.0 - ma).powi(2)).sum();
    let var_b: f64 = blocks.iter().map(|b| (b.1 - mb).powi(2)).sum();
    Some(Bow {
        rms_mm: (means.iter().map(|m| m * m).sum::<f64>() / n).sqrt(),
        min_mm: means.iter().copied().fold(f64::INFINITY, f64::min),
        max_mm: means.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        repeat_fraction: cov / (var_a * var_b).sqrt(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::SmallRng;
    use rand::{Rng, SeedableRng};

    /// A standard normal draw (Box-Muller).
    fn gauss(rng: &mut SmallRng) -> f64 {
        let (a, b): (f64, f64) = (rng.random(), rng.random());
        (-2.0 * (1.0 - a).ln()).sqrt() * (std::f64::consts::TAU * b).cos()
    }

    fn noisy_plane(w: usize, h: usize, z: f64, sigma: f64, seed: u64) -> Vec<u16> {
        let mut rng = SmallRng::seed_from_u64(seed);
        (0..w * h)
            .map(|_| (z + sigma * gauss(&mut rng)).round() as u16)
            .collect()
    }

    #[test]
    fn temporal_sigma_of_independent_noise() {
        let (a, b) = (
            noisy_plane(200, 100, 1000.0, 5.0, 1),
            noisy_plane(200, 100, 1000.0, 5.0, 2),
        );
        let (a, b) = (DepthImage::new(200, &a), DepthImage::new(200, &b));
        let s = temporal_sigma_mm(&a, &b, 0.9, 1.1).unwrap();
        // Rounding adds 1/12 mm² to each frame.
        let expected = (25.0_f64 + 1.0 / 12.0).sqrt();
        assert!((s / expected - 1.0).abs() < 0.03, "{s}");
        assert_eq!(temporal_sigma_mm(&a, &b, 1.5, 2.0), None);
    }

    #[test]
    fn correlation_of_noise_correlated_along_rows() {
        // AR(1) along rows with ρ(k) = exp(-k / 5): 1/e at 5 px; independent rows. Small
        // enough against the depth that every pixel counts as smooth.
        let (w, h) = (300, 200);
        let rho = (-0.2_f64).exp();
        let mut rng = SmallRng::seed_from_u64(3);
        let mut a = Vec::with_capacity(w * h);
        for _ in 0..h {
            let mut x = gauss(&mut rng);
            for _ in 0..w {
                a.push((2000.0 + 5.0 * x).round() as u16);
                x = rho * x + (1.0 - rho * rho).sqrt() * gauss(&mut rng);
            }
        }
        let b = vec![2000u16; w * h];
        let c = noise_correlation(
            &DepthImage::new(w, &a),
            &DepthImage::new(w, &b),
            1.9,
            2.1,
            30,
        )
        .unwrap();
        assert!((c.row_length_px - 5.0).abs() < 0.5, "{c:?}");
        assert!((c.row_lag1 - rho).abs() < 0.03, "{c:?}");
        assert!(
            c.column_length_px < 1.0 && c.column_lag1.abs() < 0.05,
            "{c:?}"
        );
    }

    #[test]
    fn level_spacing_sees_disparity_quantisation() {
        let fxb = 390.43 * 0.05;
        let mut rng = SmallRng::seed_from_u64(4);
        let quantised: Vec<u16> = (0..40_000)
            .map(|_| {
                let d = fxb / (1.75 + 0.05 * gauss(&mut rng));
                let d = (d * 32.0).round() / 32.0;
                (fxb / d * 1000.0).round() as u16
            })
            .collect();
        let spacing = level_spacing_mm(&[DepthImage::new(200, &quantised)], 1.7, 1.8).unwrap();
        assert_eq!(spacing, 5.0);
        let continuous = noisy_plane(200, 200, 1750.0, 50.0, 5);
        let spacing = level_spacing_mm(&[DepthImage::new(200, &continuous)], 1.7, 1.8).unwrap();
        assert_eq!(spacing, 1.0);
    }

    /// Rows: far 2000 mm, two mixed pixels, 8 without depth, near 1000 mm from column 50 to
    /// 99, one pixel without depth, far again.
    fn stepped(width: usize, height: usize) -> Vec<u16> {
        let row: Vec<u16> = (0..width)
            .map(|u| match u {
                40 | 41 => 1500,
                42..50 => 0,
                50..100 => 1000,
                100 => 0,
                _ => 2000,
            })
            .collect();
        row.repeat(height)
    }

    #[test]
    fn step_crossings_count_bands_and_mixed_pixels() {
        let img = stepped(160, 22);
        let fxb = 390.43 * 0.05;
        let crossings = step_crossings(&DepthImage::new(160, &img), fxb);
        // The first and last rows are not smooth.
        assert_eq!(crossings.len(), 40);
        let shadow = crossings
            .iter()
            .find(|c| c.side == StepSide::Shadow)
            .unwrap();
        assert_eq!((shadow.invalid_px, shadow.mixed_px), (8, 2));
        assert!((shadow.geometric_shadow_px - fxb * 0.5).abs() < 1e-9);
        let other = crossings
            .iter()
            .find(|c| c.side == StepSide::Other)
            .unwrap();
        assert_eq!((other.invalid_px, other.mixed_px), (1, 0));
        let s = step_stats(&crossings).unwrap();
        assert_eq!((s.shadow_count, s.other_count), (20, 20));
        assert_eq!((s.shadow_median_px, s.other_median_px), (8.0, 1.0));
        assert!((s.shadow_ratio - 8.0 / (fxb * 0.5)).abs() < 1e-9);
        assert_eq!((s.mixed_fraction, s.mixed_mean_px), (0.5, 2.0));
        assert_eq!(step_stats(&crossings[..10]), None);
    }

    #[test]
    fn fill_counts_valid_pixels_and_the_left_border() {
        let row: Vec<u16> = (0..100).map(|u| if u < 10 { 0 } else { 1500 }).collect();
        let f = fill(&DepthImage::new(100, &row.repeat(30)));
        assert_eq!((f.valid_fraction, f.left_border_px), (0.9, 10.0));
    }

    #[test]
    fn plane_bow_is_zero_on_a_plane_and_sees_a_bump() {
        let (w, h) = (128, 128);
        let plane = |u: usize, v: usize| 1000.0 / (0.5 + 0.001 * u as f64 + 0.0005 * v as f64);
        let bump = |u: usize, v: usize| {
            let (x, y) = (u as f64 / 64.0 - 1.0, v as f64 / 64.0 - 1.0);
            20.0 * (x * x + y * y - 2.0 / 3.0)
        };
        let image = |sign: f64| -> Vec<u16> {
            (0..w * h)
                .map(|i| (plane(i % w, i / w) + sign * bump(i % w, i / w)).round() as u16)
                .collect()
        };
        let region = Region {
            u0: 0,
            u1: w,
            v0: 0,
            v1: h,
        };
        let flat = image(0.0);
        let flat = DepthImage::new(w, &flat);
        let b = plane_bow(&flat, &flat, region, 1.0, 3.0, 16).unwrap();
        assert!(b.rms_mm < 0.3, "{b:?}");
        let (up, down) = (image(1.0), image(-1.0));
        let (up, down) = (DepthImage::new(w, &up), DepthImage::new(w, &down));
        let b = plane_bow(&up, &up, region, 1.0, 3.0, 16).unwrap();
        // The bump's RMS over the square is 20·√(8/45) ≈ 8.4 mm (a little less over block
        // means), from −13 to +27 mm.
        assert!((b.rms_mm - 8.2).abs() < 0.4, "{b:?}");
        assert!(b.min_mm < -8.0 && b.max_mm > 15.0, "{b:?}");
        assert!(b.repeat_fraction > 0.99, "{b:?}");
        let b = plane_bow(&up, &down, region, 1.0, 3.0, 16).unwrap();
        assert!(b.repeat_fraction < -0.99 && b.rms_mm < 0.3, "{b:?}");
    }
}
