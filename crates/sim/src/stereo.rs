//! A stereo depth model of the Intel RealSense D435, the opt-in alternative to the simple
//! per-pixel Gaussian of [`crate::DepthNoise`]: depth comes from a disparity d = fx·b/z that
//! carries spatially correlated noise and a slow bow, is quantised to 1/32 pixel and turned
//! back into millimetres; the stereo shadow leaves an invalid band to the left of every near
//! object, the matcher mixes the two depths for a few pixels at most steps, the left image
//! border has no match, and small holes are scattered over the rest. Its figures are fitted
//! to two real D435 frames (`tests/d435_depth_stats.rs` compares them).
//!
//! Deterministic from the frame seed: the white noise behind each random field is drawn per
//! block of rows from its own seeded RNG, as the simple model's is, and the per-row choices at
//! steps from an RNG seeded by the row.

use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

use crate::gaussian::{Gaussian, block_seed, normal_quantiles};
use crate::render::{PixelGeometry, is_behind};

/// Rows of white noise drawn from one seeded RNG.
const BLOCK_ROWS: usize = 16;
/// Depths nearer than this share the σ of this depth in the per-frame lookup table.
const MIN_LUT_DEPTH_M: f64 = 0.05;
/// Gaussian kernels are cut at this many σ.
const KERNEL_SIGMAS: f64 = 3.0;
/// Seed offsets of the fields drawn from one frame seed, so they are unrelated.
const HOLE_STREAM: u64 = 0x5bd1_e995;
const STEP_STREAM: u64 = 0x27d4_eb2f;
const BOW_STREAM: u64 = 0x1656_67b1;

/// The stereo model's parameters; see [`StereoNoise::d435`].
#[derive(Debug, Clone, PartialEq)]
pub struct StereoNoise {
    /// RMS of the frame-to-frame disparity noise (pixels) at depths (m): (depth, σ) points in
    /// increasing depth, interpolated linearly, constant beyond the first and last.
    pub subpixel_by_depth: Vec<(f64, f64)>,
    /// Lags (pixels) at which the noise's autocorrelation falls to 1/e along rows and along
    /// columns (the noise is white noise through a separable Gaussian kernel).
    pub row_length_px: f64,
    pub column_length_px: f64,
    /// Disparity quantum (pixels).
    pub disparity_step_px: f64,
    /// RMS (pixels) over the image of the slow disparity bow that belongs to the camera (the
    /// same in every frame, drawn from `camera_seed`) and of the part drawn afresh each frame.
    pub bow_camera_px: f64,
    pub bow_frame_px: f64,
    pub camera_seed: u64,
    /// The invalid band left of a near object is the geometric shadow fx·b·(1/z_near −
    /// 1/z_far) times `shadow_scale`, times a log-normal factor of this σ drawn per crossing.
    pub shadow_scale: f64,
    pub shadow_spread: f64,
    /// Mean width (pixels) of the invalid band on the far side right of a near object: 0, 1
    /// or 2 pixels (for a mean of 1) drawn per crossing.
    pub other_side_px: f64,
    /// Share of the steps along a row that get mixed pixels, and how many they get (a number
    /// drawn evenly from this range): depths between the two sides, on the far side next to
    /// the near object.
    pub mixed_probability: f64,
    pub mixed_px: (u32, u32),
    /// No depth at column u where u − d(u) < this (pixels): the point is out of the right
    /// imager's view, or too near its border for the matching window.
    pub border_margin_px: f64,
    /// Share of the remaining pixels lost to holes, and the holes' size (1/e length of the
    /// field that places them, pixels).
    pub hole_fraction: f64,
    pub hole_length_px: f64,
}

impl StereoNoise {
    /// Fitted to two real D435 frames (640x480, fx 390.4, projector on, an office corner):
    /// temporal noise 0.82 mm at 0.43 m rising to 20 mm at 1.7 m, correlated over about
    /// 10 px along rows and 7 px along columns, depth on 1/32-pixel disparity levels, a shadow
    /// band about 1.5 times the geometric shadow, mixed pixels at most steps, a 23 px invalid
    /// left border at 1.7 m and 93 % of pixels with depth.
    pub fn d435() -> Self {
        Self {
            subpixel_by_depth: vec![(0.43, 0.072), (0.6, 0.067), (0.84, 0.112), (1.7, 0.128)],
            row_length_px: 11.0,
            column_length_px: 7.2,
            disparity_step_px: 1.0 / 32.0,
            bow_camera_px: 0.23,
            bow_frame_px: 0.03,
            camera_seed: 0x0d43_5d43_5d43,
            shadow_scale: 1.15,
            shadow_spread: 0.4,
            other_side_px: 0.5,
            mixed_probability: 0.49,
            mixed_px: (2, 3),
            border_margin_px: 11.5,
            hole_fraction: 0.01,
            hole_length_px: 3.0,
        }
    }

    /// The disparity noise RMS (pixels) at depth `z` (m).
    fn subpixel_at(&self, z: f64) -> f64 {
        let table = &self.subpixel_by_depth;
        let (Some(first), Some(last)) = (table.first(), table.last()) else {
            return 0.0;
        };
        if z <= first.0 {
            return first.1;
        }
        for w in table.windows(2) {
            let ((z0, s0), (z1, s1)) = (w[0], w[1]);
            if z <= z1 {
                return s0 + (s1 - s0) * (z - z0) / (z1 - z0);
            }
        }
        last.1
    }
}

/// What [`stereo_depth`] needs of the camera and frame.
pub(crate) struct StereoFrame<'a> {
    pub geometry: &'a [PixelGeometry],
    /// The noiseless render's depth (0 = none).
    pub depth_mm: &'a [u16],
    pub width: usize,
    /// fx (pixels) times the baseline (m).
    pub fx_baseline: f64,
    /// Pixels seen more obliquely than this cosine give no depth.
    pub min_cos: f64,
}

/// The noisy depth (mm, 0 = none) of a frame under `model`, from the frame's seed.
pub(crate) fn stereo_depth(model: &StereoNoise, frame: &StereoFrame, seed: u64) -> Vec<u16> {
    let width = frame.width;
    let height = frame.depth_mm.len() / width.max(1);
    let n = width * height;
    let mut valid: Vec<bool> = (0..n)
        .map(|i| frame.depth_mm[i] > 0 && frame.geometry[i].cos_incidence >= frame.min_cos)
        .collect();
    let mut disparity: Vec<f64> = (0..n)
        .map(|i| {
            if valid[i] {
                frame.fx_baseline / frame.geometry[i].depth_m
            } else {
                0.0
            }
        })
        .collect();
    for v in 0..height {
        let row = v * width..(v + 1) * width;
        let mut rng = SmallRng::seed_from_u64(block_seed(seed ^ STEP_STREAM, v));
        steps_in_row(
            model,
            &frame.geometry[row.clone()],
            &mut disparity[row.clone()],
            &mut valid[row],
            &mut rng,
        );
    }

    let noise = correlated_field(
        width,
        height,
        model.row_length_px / 2.0,
        model.column_length_px / 2.0,
        seed,
    );
    let holes = correlated_field(
        width,
        height,
        model.hole_length_px / 2.0,
        model.hole_length_px / 2.0,
        seed ^ HOLE_STREAM,
    );
    let table = normal_quantiles();
    let hole_index = ((1.0 - model.hole_fraction.clamp(0.0, 1.0)) * table.len() as f64) as usize;
    let hole_threshold = table.get(hole_index).copied().unwrap_or(f64::INFINITY) as f32;
    let bow = bow_field(width, height, model.bow_camera_px, model.camera_seed).plus(&bow_field(
        width,
        height,
        model.bow_frame_px,
        seed ^ BOW_STREAM,
    ));

    let step = model.disparity_step_px;
    // σ by disparity in steps of 1/8 pixel (the depth table varies slowly).
    let sigma_lut: Vec<f64> = (0..=(8.0 * frame.fx_baseline / MIN_LUT_DEPTH_M) as usize)
        .map(|k| model.subpixel_at(frame.fx_baseline / ((k as f64 + 0.5) / 8.0)))
        .collect();
    let mut out = vec![0u16; n];
    for v in 0..height {
        let bow_row = bow.row(v);
        for u in 0..width {
            let i = v * width + u;
            if !valid[i] || holes[i] > hole_threshold {
                continue;
            }
            let d0 = disparity[i];
            let sigma = sigma_lut[((d0 * 8.0) as usize).min(sigma_lut.len() - 1)];
            let d = d0 + sigma * f64::from(noise[i]) + bow.in_row(&bow_row, u);
            if d <= 0.0 {
                continue;
            }
            // Rounding of positive values by truncation (f64::round is a library call).
            let d = ((d / step + 0.5) as u64) as f64 * step;
            if d <= 0.0 || (u as f64) < model.border_margin_px + d {
                continue;
            }
            out[i] = ((frame.fx_baseline / d * 1000.0 + 0.5) as u64).clamp(1, 65535) as u16;
        }
    }
    out
}

/// Applies the shadow band, the other side's band and the mixed pixels to the steps between
/// horizontal neighbours of one row.
fn steps_in_row(
    model: &StereoNoise,
    geometry: &[PixelGeometry],
    disparity: &mut [f64],
    valid: &mut [bool],
    rng: &mut SmallRng,
) {
    let width = geometry.len();
    let mut normal = Gaussian::new(rng.random());
    let original = disparity.to_vec();
    let mixed_count = |rng: &mut SmallRng| -> usize {
        if rng.random::<f64>() < model.mixed_probability {
            rng.random_range(model.mixed_px.0..=model.mixed_px.1.max(model.mixed_px.0)) as usize
        } else {
            0
        }
    };
    for u in 0..width.saturating_sub(1) {
        let (left, right) = (geometry[u].depth_m, geometry[u + 1].depth_m);
        if !(original[u] > 0.0 && original[u + 1] > 0.0) {
            continue;
        }
        let (d_left, d_right) = (original[u], original[u + 1]);
        if is_behind(right, left) {
            // Near object to the right: its shadow lies on the far surface to the left.
            let shadow = (d_right - d_left)
                * model.shadow_scale
                * (model.shadow_spread * normal.draw()).exp();
            let mixed = mixed_count(rng).min(u + 1);
            for j in 0..mixed {
                let k = u - j;
                disparity[k] = d_right + (d_left - d_right) * (j + 1) as f64 / (mixed + 1) as f64;
            }
            let band = shadow.round() as usize;
            let end = u + 1 - mixed;
            valid[end.saturating_sub(band)..end].fill(false);
        } else if is_behind(left, right) {
            // Near object to the left: a narrow band on the far side to its right.
            let mixed = mixed_count(rng).min(width - u - 1);
            for j in 0..mixed {
                let k = u + 1 + j;
                disparity[k] = d_left + (d_right - d_left) * (j + 1) as f64 / (mixed + 1) as f64;
            }
            let band = (rng.random::<f64>() * 2.0 * model.other_side_px) as usize;
            let start = u + 1 + mixed;
            valid[start..(start + band).min(width)].fill(false);
        }
    }
}

/// Unit-variance Gaussian noise correlated by a separable Gaussian kernel of `sigma_u` ×
/// `sigma_v` pixels, row-major `width` × `height`: filtered on a grid of half the resolution
/// (a quarter of the work) and interpolated bilinearly, which changes the variance between
/// grid points by less than 3 % for kernels of 2 px and more.
fn correlated_field(
    width: usize,
    height: usize,
    sigma_u: f64,
    sigma_v: f64,
    seed: u64,
) -> Vec<f32> {
    let (cw, ch) = (width / 2 + 2, height / 2 + 2);
    let coarse = filtered_white(cw, ch, sigma_u / 2.0, sigma_v / 2.0, seed);
    let mut field = vec![0f32; width * height];
    for (v, out) in field.chunks_mut(width).enumerate() {
        let (cv, fv) = (v / 2, if v % 2 == 1 { 0.5f32 } else { 0.0 });
        let (r0, r1) = (
            &coarse[cv * cw..(cv + 1) * cw],
            &coarse[(cv + 1) * cw..(cv + 2) * cw],
        );
        for (u, o) in out.iter_mut().enumerate() {
            let cu = u / 2;
            let top = r0[cu];
            let bottom = r1[cu];
            let (top, bottom) = if u % 2 == 1 {
                (0.5 * (top + r0[cu + 1]), 0.5 * (bottom + r1[cu + 1]))
            } else {
                (top, bottom)
            };
            *o = top + fv * (bottom - top);
        }
    }
    field
}

/// Unit-variance Gaussian noise correlated by a separable Gaussian kernel of `sigma_u` ×
/// `sigma_v` pixels, row-major `width` × `height` (white noise is drawn on a border of
/// 3 kernel σ round the image, so the field's statistics are the same up to the edges).
fn filtered_white(width: usize, height: usize, sigma_u: f64, sigma_v: f64, seed: u64) -> Vec<f32> {
    let kernel = |sigma: f64| -> Vec<f32> {
        let radius = (KERNEL_SIGMAS * sigma).ceil().max(0.0) as isize;
        let k: Vec<f64> = (-radius..=radius)
            .map(|x| (-0.5 * (x as f64 / sigma.max(1e-9)).powi(2)).exp())
            .collect();
        let norm = k.iter().map(|w| w * w).sum::<f64>().sqrt();
        k.iter().map(|w| (w / norm) as f32).collect()
    };
    let (ku, kv) = (kernel(sigma_u), kernel(sigma_v));
    let padded_w = width + ku.len() - 1;
    let padded_h = height + kv.len() - 1;
    let mut white = vec![0f32; padded_w * padded_h];
    for (b, chunk) in white.chunks_mut(BLOCK_ROWS * padded_w).enumerate() {
        let mut normal = Gaussian::new(block_seed(seed, b));
        chunk.iter_mut().for_each(|x| *x = normal.draw() as f32);
    }
    let mut columns = vec![0f32; padded_w * height];
    for (v, out) in columns.chunks_mut(padded_w).enumerate() {
        for (k, &w) in kv.iter().enumerate() {
            let src = &white[(v + k) * padded_w..(v + k + 1) * padded_w];
            out.iter_mut().zip(src).for_each(|(o, s)| *o += w * s);
        }
    }
    let mut field = vec![0f32; width * height];
    for (out, src) in field.chunks_mut(width).zip(columns.chunks(padded_w)) {
        for (k, &w) in ku.iter().enumerate() {
            out.iter_mut()
                .zip(&src[k..k + width])
                .for_each(|(o, s)| *o += w * s);
        }
    }
    field
}

/// A slow disparity error: a random cubic surface without constant or linear terms (a plane's
/// disparity is linear in the pixel coordinates, so those would only tilt it), scaled to
/// `rms_px` over the image.
struct Bow {
    coefficients: [f64; 7],
    centre: (f64, f64),
    scale: f64,
}

/// The monomials of degree 2 and 3 in x and y.
fn cubic_terms(x: f64, y: f64) -> [f64; 7] {
    [
        x * x,
        x * y,
        y * y,
        x * x * x,
        x * x * y,
        x * y * y,
        y * y * y,
    ]
}

fn bow_field(width: usize, height: usize, rms_px: f64, seed: u64) -> Bow {
    let mut normal = Gaussian::new(block_seed(seed, 0));
    let mut coefficients = [0.0; 7];
    coefficients.iter_mut().for_each(|c| *c = normal.draw());
    let mut bow = Bow {
        coefficients,
        centre: (width as f64 / 2.0, height as f64 / 2.0),
        scale: 2.0 / width.max(1) as f64,
    };
    let samples: Vec<f64> = (0..height)
        .step_by(8)
        .flat_map(|v| (0..width).step_by(8).map(move |u| (u, v)))
        .map(|(u, v)| bow.at(u, v))
        .collect();
    let rms = (samples.iter().map(|b| b * b).sum::<f64>() / samples.len().max(1) as f64).sqrt();
    let gain = if rms > 0.0 { rms_px / rms } else { 0.0 };
    bow.coefficients.iter_mut().for_each(|c| *c *= gain);
    bow
}

impl Bow {
    /// The sum of two bows of the same image.
    fn plus(mut self, other: &Bow) -> Bow {
        self.coefficients
            .iter_mut()
            .zip(&other.coefficients)
            .for_each(|(a, b)| *a += b);
        self
    }

    /// The bow along row `v` as a cubic in x (coefficients of 1, x, x², x³).
    fn row(&self, v: usize) -> [f64; 4] {
        let y = (v as f64 - self.centre.1) * self.scale;
        let c = &self.coefficients;
        [
            c[2] * y * y + c[6] * y * y * y,
            c[1] * y + c[5] * y * y,
            c[0] + c[4] * y,
            c[3],
        ]
    }

    /// The bow at column `u` of a row given by [`Bow::row`].
    fn in_row(&self, row: &[f64; 4], u: usize) -> f64 {
        let x = (u as f64 - self.centre.0) * self.scale;
        row[0] + x * (row[1] + x * (row[2] + x * row[3]))
    }

    fn at(&self, u: usize, v: usize) -> f64 {
        let x = (u as f64 - self.centre.0) * self.scale;
        let y = (v as f64 - self.centre.1) * self.scale;
        cubic_terms(x, y)
            .iter()
            .zip(&self.coefficients)
            .map(|(t, c)| t * c)
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::depth_stats::{DepthImage, level_spacing_mm, temporal_sigma_mm};

    const FXB: f64 = 390.43 * 0.05;

    /// A model without randomness at steps, holes, bows or noise, to see its geometry.
    fn geometric() -> StereoNoise {
        StereoNoise {
            subpixel_by_depth: vec![(1.0, 0.0)],
            bow_camera_px: 0.0,
            bow_frame_px: 0.0,
            shadow_spread: 0.0,
            mixed_probability: 0.0,
            hole_fraction: 0.0,
            ..StereoNoise::d435()
        }
    }

    /// Rows of `width` pixels seeing depth `z(u)` (m) face on.
    fn rows(
        width: usize,
        height: usize,
        z: impl Fn(usize) -> f64,
    ) -> (Vec<PixelGeometry>, Vec<u16>) {
        let geometry: Vec<PixelGeometry> = (0..width * height)
            .map(|i| PixelGeometry {
                depth_m: z(i % width),
                cos_incidence: 1.0,
            })
            .collect();
        let mm = geometry
            .iter()
            .map(|g| (g.depth_m * 1000.0).round() as u16)
            .collect();
        (geometry, mm)
    }

    fn run(
        model: &StereoNoise,
        geometry: &[PixelGeometry],
        mm: &[u16],
        width: usize,
        seed: u64,
    ) -> Vec<u16> {
        let frame = StereoFrame {
            geometry,
            depth_mm: mm,
            width,
            fx_baseline: FXB,
            min_cos: 0.17,
        };
        stereo_depth(model, &frame, seed)
    }

    #[test]
    fn correlated_field_has_unit_variance_and_the_requested_lengths() {
        let (w, h) = (400, 300);
        let f = correlated_field(w, h, 5.0, 3.5, 9);
        let n = f.len() as f64;
        let var = f.iter().map(|&x| f64::from(x).powi(2)).sum::<f64>() / n;
        assert!((var - 1.0).abs() < 0.1, "variance {var}");
        let rho = |du: usize, dv: usize| {
            let mut s = 0.0;
            let mut count = 0.0;
            for v in 0..h - dv {
                for u in 0..w - du {
                    s += f64::from(f[v * w + u]) * f64::from(f[(v + dv) * w + u + du]);
                    count += 1.0;
                }
            }
            s / count / var
        };
        let e = (-1.0_f64).exp();
        assert!((rho(10, 0) - e).abs() < 0.06, "rows {}", rho(10, 0));
        assert!((rho(0, 7) - e).abs() < 0.06, "columns {}", rho(0, 7));
        assert!(rho(30, 0).abs() < 0.1 && rho(0, 21).abs() < 0.1);
    }

    #[test]
    fn shadow_band_lies_left_of_a_near_object_and_scales_with_its_disparity() {
        let width = 200;
        // A wall at 2 m, a near object at 1 m over columns 100..150.
        let (geometry, mm) = rows(
            width,
            20,
            |u| if (100..150).contains(&u) { 1.0 } else { 2.0 },
        );
        let model = geometric();
        let out = run(&model, &geometry, &mm, width, 1);
        let shadow = (FXB * (1.0 / 1.0 - 1.0 / 2.0) * model.shadow_scale).round() as usize;
        // Left border: no match while u - d(u) < the margin.
        let border = (model.border_margin_px + FXB / 2.0).ceil() as usize;
        for row in out.chunks(width) {
            assert!(row[..border].iter().all(|&d| d == 0));
            assert!(row[border..100 - shadow].iter().all(|&d| d > 0));
            assert!(
                row[100 - shadow..100].iter().all(|&d| d == 0),
                "{:?}",
                &row[80..100]
            );
            assert!(row[100..150].iter().all(|&d| (995..=1005).contains(&d)));
            // The other side: at most a pixel.
            let gap = row[150..].iter().take_while(|&&d| d == 0).count();
            assert!(gap <= 1, "{gap}");
            assert!(row[152..].iter().all(|&d| (1980..=2020).contains(&d)));
        }
    }

    #[test]
    fn mixed_pixels_take_depths_between_the_sides() {
        let width = 200;
        let (geometry, mm) = rows(width, 40, |u| if u < 100 { 1.0 } else { 2.0 });
        let model = StereoNoise {
            mixed_probability: 1.0,
            mixed_px: (3, 3),
            ..geometric()
        };
        let out = run(&model, &geometry, &mm, width, 2);
        for row in out.chunks(width) {
            let between: Vec<u16> = row[100..103].to_vec();
            assert!(between.windows(2).all(|p| p[0] < p[1]), "{between:?}");
            assert!(between.iter().all(|&d| d > 1050 && d < 1950), "{between:?}");
        }
    }

    #[test]
    fn depth_lies_on_disparity_levels_with_the_fitted_noise() {
        let width = 400;
        let (geometry, mm) = rows(width, 300, |_| 1.75);
        let model = StereoNoise {
            bow_camera_px: 0.0,
            bow_frame_px: 0.0,
            ..StereoNoise::d435()
        };
        let a = run(&model, &geometry, &mm, width, 3);
        let b = run(&model, &geometry, &mm, width, 4);
        let (a, b) = (DepthImage::new(width, &a), DepthImage::new(width, &b));
        assert_eq!(level_spacing_mm(&[a, b], 1.7, 1.8), Some(5.0));
        let sigma = temporal_sigma_mm(&a, &b, 1.5, 2.0).unwrap();
        let expected = 1.75 * 1.75 / FXB * model.subpixel_at(1.75) * 1000.0;
        assert!(
            (sigma / expected - 1.0).abs() < 0.15,
            "{sigma} vs {expected}"
        );
    }

    #[test]
    fn frames_differ_by_seed_and_the_camera_bow_repeats() {
        let width = 160;
        let (geometry, mm) = rows(width, 120, |_| 1.5);
        let model = StereoNoise::d435();
        let a = run(&model, &geometry, &mm, width, 5);
        assert_eq!(a, run(&model, &geometry, &mm, width, 5));
        assert_ne!(a, run(&model, &geometry, &mm, width, 6));
        // With only the camera's bow, every frame is the same and bowed.
        let bow_only = StereoNoise {
            bow_camera_px: 0.2,
            ..geometric()
        };
        let a = run(&bow_only, &geometry, &mm, width, 5);
        assert_eq!(a, run(&bow_only, &geometry, &mm, width, 6));
        let spread = a.iter().filter(|&&d| d > 0).max().unwrap()
            - a.iter().filter(|&&d| d > 0).min().unwrap();
        assert!(spread > 10, "{spread}");
    }

    #[test]
    fn noise_grows_with_depth_as_fitted() {
        let model = StereoNoise::d435();
        assert_eq!(model.subpixel_at(0.2), model.subpixel_by_depth[0].1);
        assert_eq!(
            model.subpixel_at(5.0),
            model.subpixel_by_depth.last().unwrap().1
        );
        let mid = model.subpixel_at(1.27);
        assert!(mid > model.subpixel_at(0.84) && mid < model.subpixel_at(1.7));
    }
}
