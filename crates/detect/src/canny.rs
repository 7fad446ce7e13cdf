//! Auto-thresholded Canny (Rosebrock 2015) in integer arithmetic, on buffers kept across
//! frames: grey and blur in one pass ([`crate::smooth`]), the smoothed image's median, then
//! Canny.
//!
//! Canny is OpenCV's (`Canny(image, low, high, 3, L2gradient = false)`) computed the same way:
//! 3x3 Sobel gradients with replicated borders, magnitude |dx| + |dy|, non-maximum
//! suppression along the gradient quantised to four directions with OpenCV's fixed-point
//! tan(22.5°) test (magnitudes outside the image count as zero), then hysteresis: pixels
//! above the upper threshold seed edges that grow by a stack through 8-connected pixels above
//! the lower one. Sobel, magnitude and suppression run row by row over three rolling rows, so
//! only the edge map itself is image-sized.

use opencv::core;

use crate::smooth::Smoother;
use crate::{DetectError, DetectorConfig, ImageView};

/// Auto-Canny thresholds from the image median `median` and `sigma`:
/// `lower = max(0, (1 - sigma) * median)`, `upper = min(255, (1 + sigma) * median)`.
pub fn auto_canny_thresholds(median: f64, sigma: f64) -> (f64, f64) {
    let lower = ((1.0 - sigma) * median).max(0.0);
    let upper = ((1.0 + sigma) * median).min(255.0);
    (lower, upper)
}

/// Limits OpenCV's own functions in this process to `threads` threads. The detector no
/// longer calls OpenCV per frame; image decoding and calibration still do.
pub fn set_opencv_threads(threads: i32) -> Result<(), DetectError> {
    core::set_num_threads(threads)?;
    Ok(())
}

/// Median of 8-bit values (for an even count the mean of the two middle values, as numpy's
/// median); `None` when there are none. A binary search on the count of values at most t:
/// about nine vectorised passes over the image, several times faster than a histogram's one
/// dependent increment per pixel.
pub(crate) fn median(values: &[u8]) -> Option<f64> {
    let n = values.len();
    if n == 0 {
        return None;
    }
    // The smallest t >= from with more than `rank` values at most t.
    let value_at = |rank: usize, from: u8| {
        let (mut lo, mut hi) = (from, u8::MAX);
        while lo < hi {
            let mid = lo + (hi - lo) / 2;
            if count_at_most(values, mid) > rank {
                hi = mid;
            } else {
                lo = mid + 1;
            }
        }
        lo
    };
    let lower = value_at((n - 1) / 2, 0);
    let upper = if n % 2 == 1 || count_at_most(values, lower) > n / 2 {
        lower
    } else {
        value_at(n / 2, lower)
    };
    Some((f64::from(lower) + f64::from(upper)) / 2.0)
}

/// How many of `values` are at most `t`.
fn count_at_most(values: &[u8], t: u8) -> usize {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked just above.
        return unsafe { count_at_most_avx2(values, t) };
    }
    count_at_most_any(values, t)
}

/// [`count_at_most_any`] compiled for AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn count_at_most_avx2(values: &[u8], t: u8) -> usize {
    count_at_most_any(values, t)
}

/// Counts in byte lanes, added up before they can wrap.
#[inline(always)]
fn count_at_most_any(values: &[u8], t: u8) -> usize {
    const LANES: usize = 64;
    let mut blocks = values.chunks_exact(LANES);
    let (mut total, mut counts, mut pending) = (0, [0u8; LANES], 0);
    for block in &mut blocks {
        let block: &[u8; LANES] = block.try_into().expect("LANES bytes");
        for (c, &v) in counts.iter_mut().zip(block) {
            *c += u8::from(v <= t);
        }
        pending += 1;
        if pending == u8::MAX {
            total += counts.iter().map(|&c| usize::from(c)).sum::<usize>();
            (counts, pending) = ([0; LANES], 0);
        }
    }
    total += counts.iter().map(|&c| usize::from(c)).sum::<usize>();
    total + blocks.remainder().iter().filter(|&&v| v <= t).count()
}

/// tan(22.5°) with 15 fractional bits, as OpenCV's Canny.
const TG22: i32 = 13573;

/// Edge-map states while Canny runs (the padded map), and the edge value of the output.
const NOT_EDGE: u8 = 0;
const WEAK: u8 = 1;
const EDGE: u8 = 2;
/// An edge pixel in the returned map (others are 0), as OpenCV's Canny.
pub const EDGE_VALUE: u8 = 255;

/// Pixels whose magnitudes are screened at once for the lower threshold (bits of a u32).
const SCREEN: usize = 16;

/// An edge map and the thresholds that made it.
#[derive(Debug)]
pub struct CannyEdges<'a> {
    /// Row-major, one byte per pixel: [`EDGE_VALUE`] on an edge, 0 elsewhere.
    pub edges: &'a [u8],
    /// The (lower, upper) thresholds used.
    pub thresholds: (f64, f64),
}

/// Auto-Canny with its buffers: one per thread or per camera, reused for every frame (a
/// steady stream of same-sized frames allocates nothing after the first).
#[derive(Default)]
pub struct AutoCanny {
    smoother: Smoother,
    canny: Canny,
}

impl AutoCanny {
    /// Auto-Canny on `image`'s colour: grey, a `cfg.blur_kernel` Gaussian, thresholds from the
    /// median with `cfg.canny_sigma`, Canny.
    pub fn detect(
        &mut self,
        image: &ImageView,
        cfg: &DetectorConfig,
    ) -> Result<CannyEdges<'_>, DetectError> {
        image.validate()?;
        cfg.validate()?;
        let (width, height) = (image.width as usize, image.height as usize);
        let smoothed =
            self.smoother
                .smooth(image.color_rgb, width, height, cfg.blur_kernel as usize);
        let median = median(smoothed)
            .ok_or_else(|| DetectError::BadFrame("empty grey image".to_string()))?;
        let thresholds = auto_canny_thresholds(median, cfg.canny_sigma);
        // Magnitudes are integers: `m > t` is `m > floor(t)`, as OpenCV floors them.
        let (low, high) = (thresholds.0.floor() as i16, thresholds.1.floor() as i16);
        let edges = self
            .canny
            .edges(smoothed, width, height, low.min(high), low.max(high));
        Ok(CannyEdges { edges, thresholds })
    }
}

/// Canny's buffers.
#[derive(Default)]
struct Canny {
    /// Three rolling rows of gradient magnitude, each with a zero column on either side.
    magnitude: [Vec<i16>; 3],
    /// The horizontal and vertical gradients of the same three rows.
    dx: [Vec<i16>; 3],
    dy: [Vec<i16>; 3],
    /// Zero magnitudes: the row above the first and below the last.
    zeros: Vec<i16>,
    /// One row of the Sobel kernels' vertical parts ([1 2 1] and [-1 0 1]), with a replicated
    /// border column on either side.
    column_sum: Vec<i16>,
    column_diff: Vec<i16>,
    /// `(width + 2) x (height + 2)`: [`NOT_EDGE`], [`WEAK`] or [`EDGE`], with a border of
    /// [`NOT_EDGE`] so that neighbours never leave it.
    map: Vec<u8>,
    stack: Vec<usize>,
    edges: Vec<u8>,
}

impl Canny {
    /// Canny on the `width` x `height` image `smoothed` with integer thresholds `low <= high`.
    fn edges(
        &mut self,
        smoothed: &[u8],
        width: usize,
        height: usize,
        low: i16,
        high: i16,
    ) -> &[u8] {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2, checked just above.
            return unsafe { self.edges_avx2(smoothed, width, height, low, high) };
        }
        self.edges_any(smoothed, width, height, low, high)
    }

    /// [`Self::edges_any`] compiled for AVX2: twice the lanes of x86-64's baseline SSE2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn edges_avx2(
        &mut self,
        smoothed: &[u8],
        width: usize,
        height: usize,
        low: i16,
        high: i16,
    ) -> &[u8] {
        self.edges_any(smoothed, width, height, low, high)
    }

    #[inline(always)]
    fn edges_any(
        &mut self,
        smoothed: &[u8],
        width: usize,
        height: usize,
        low: i16,
        high: i16,
    ) -> &[u8] {
        let padded = width + 2;
        for row in [&mut self.magnitude, &mut self.dx, &mut self.dy] {
            for r in row.iter_mut() {
                r.resize(padded, 0);
            }
        }
        self.zeros.resize(padded, 0);
        self.column_sum.resize(padded, 0);
        self.column_diff.resize(padded, 0);
        self.map.clear();
        self.map.resize(padded * (height + 2), NOT_EDGE);
        self.stack.clear();
        let row = |y: usize| &smoothed[y * width..(y + 1) * width];
        // Row y's gradients go to slot y % 3; row y - 1 is suppressed once row y is known.
        for y in 0..=height {
            if y < height {
                let slot = y % 3;
                sobel_row(
                    [
                        row(y.saturating_sub(1)),
                        row(y),
                        row((y + 1).min(height - 1)),
                    ],
                    &mut self.column_sum,
                    &mut self.column_diff,
                    &mut self.dx[slot][..width],
                    &mut self.dy[slot][..width],
                    &mut self.magnitude[slot],
                );
            }
            if y == 0 {
                continue;
            }
            let v = y - 1;
            let above = if v == 0 {
                &self.zeros
            } else {
                &self.magnitude[(v - 1) % 3]
            };
            let below = if y == height {
                &self.zeros
            } else {
                &self.magnitude[y % 3]
            };
            let slot = v % 3;
            let map_row = (v + 1) * padded + 1;
            suppress_row(
                Rows {
                    above,
                    at: &self.magnitude[slot],
                    below,
                    dx: &self.dx[slot][..width],
                    dy: &self.dy[slot][..width],
                },
                low,
                high,
                &mut self.map[map_row..map_row + width],
                |x| map_row + x,
                &mut self.stack,
            );
        }
        hysteresis(&mut self.map, padded, &mut self.stack);
        self.edges.resize(width * height, 0);
        for (out, map) in self
            .edges
            .chunks_exact_mut(width)
            .zip(self.map[padded..].chunks_exact(padded))
        {
            for (o, &m) in out.iter_mut().zip(&map[1..=width]) {
                *o = if m == EDGE { EDGE_VALUE } else { 0 };
            }
        }
        &self.edges
    }
}

/// One row's Sobel gradients from the rows above, at and below it (replicated at the image's
/// top and bottom by the caller, at its sides here): dx, dy and `magnitude[x + 1]` =
/// |dx| + |dy| (the padding columns stay zero).
// One column index over several equal-length rows vectorises and reads better than a
// six-way zip.
#[allow(clippy::needless_range_loop)]
#[inline(always)]
fn sobel_row(
    rows: [&[u8]; 3],
    column_sum: &mut [i16],
    column_diff: &mut [i16],
    dx: &mut [i16],
    dy: &mut [i16],
    magnitude: &mut [i16],
) {
    let [a, b, c] = rows;
    let n = dx.len();
    let (sum, diff) = (&mut column_sum[1..=n], &mut column_diff[1..=n]);
    for x in 0..n {
        let (a, b, c) = (i16::from(a[x]), i16::from(b[x]), i16::from(c[x]));
        sum[x] = a + 2 * b + c;
        diff[x] = c - a;
    }
    column_sum[0] = column_sum[1];
    column_sum[n + 1] = column_sum[n];
    column_diff[0] = column_diff[1];
    column_diff[n + 1] = column_diff[n];
    let (sl, sr) = (&column_sum[..n], &column_sum[2..n + 2]);
    let (dl, dc, dr) = (
        &column_diff[..n],
        &column_diff[1..=n],
        &column_diff[2..n + 2],
    );
    let dy = &mut dy[..n];
    let mag = &mut magnitude[1..=n];
    for x in 0..n {
        let gx = sr[x] - sl[x];
        let gy = dl[x] + 2 * dc[x] + dr[x];
        dx[x] = gx;
        dy[x] = gy;
        mag[x] = gx.abs() + gy.abs();
    }
}

/// The magnitudes (padded) of a row and its neighbours, and the row's gradients.
struct Rows<'a> {
    above: &'a [i16],
    at: &'a [i16],
    below: &'a [i16],
    dx: &'a [i16],
    dy: &'a [i16],
}

/// Non-maximum suppression and the two thresholds on one row: `map[x]` becomes [`WEAK`] or
/// [`EDGE`] (its index `index(x)` pushed) where the magnitude is above `low` and a local
/// maximum across the edge; the other pixels are left [`NOT_EDGE`].
#[inline(always)]
fn suppress_row(
    rows: Rows,
    low: i16,
    high: i16,
    map: &mut [u8],
    index: impl Fn(usize) -> usize,
    stack: &mut Vec<usize>,
) {
    let width = map.len();
    let at = &rows.at[1..=width];
    for (block, chunk) in at.chunks(SCREEN).enumerate() {
        let mut above = mask_above(chunk, low);
        while above != 0 {
            let k = above.trailing_zeros() as usize;
            above &= above - 1;
            let x = block * SCREEN + k;
            let m = chunk[k];
            let (gx, gy) = (i32::from(rows.dx[x]), i32::from(rows.dy[x]));
            let xs = gx.abs();
            let ys = gy.abs() << 15;
            let tg22x = xs * TG22;
            // Padded columns: pixel x is at x + 1.
            let maximum = if ys < tg22x {
                m > rows.at[x] && m >= rows.at[x + 2]
            } else if ys > tg22x + (xs << 16) {
                m > rows.above[x + 1] && m >= rows.below[x + 1]
            } else {
                let (before, after) = if (gx ^ gy) < 0 {
                    (x + 2, x)
                } else {
                    (x, x + 2)
                };
                m > rows.above[before] && m > rows.below[after]
            };
            if maximum {
                if m > high {
                    map[x] = EDGE;
                    stack.push(index(x));
                } else {
                    map[x] = WEAK;
                }
            }
        }
    }
}

/// Bit k set where `values[k]` is above `low` (at most [`SCREEN`] values): compares and a
/// mask over a whole block, without a branch per pixel.
#[inline(always)]
fn mask_above(values: &[i16], low: i16) -> u32 {
    let bits = |mask: u32, (k, &m): (usize, &i16)| mask | (u32::from(m > low) << k);
    match <&[i16; SCREEN]>::try_from(values) {
        Ok(block) => block.iter().enumerate().fold(0, bits),
        Err(_) => values.iter().enumerate().fold(0, bits),
    }
}

/// Grows the edges from the seeds on `stack` through 8-connected [`WEAK`] pixels of the
/// padded `map` (`padded` columns).
#[inline(always)]
fn hysteresis(map: &mut [u8], padded: usize, stack: &mut Vec<usize>) {
    let neighbours = [
        -(padded as isize) - 1,
        -(padded as isize),
        -(padded as isize) + 1,
        -1,
        1,
        padded as isize - 1,
        padded as isize,
        padded as isize + 1,
    ];
    while let Some(i) = stack.pop() {
        for d in neighbours {
            let j = i.wrapping_add_signed(d);
            if map[j] == WEAK {
                map[j] = EDGE;
                stack.push(j);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thresholds_follow_the_formula() {
        let (lo, hi) = auto_canny_thresholds(100.0, 0.33);
        assert!((lo - 67.0).abs() < 1e-9, "{lo}");
        assert!((hi - 133.0).abs() < 1e-9, "{hi}");
        let (lo, hi) = auto_canny_thresholds(0.0, 0.33);
        assert_eq!((lo, hi), (0.0, 0.0));
    }

    #[test]
    fn thresholds_clamp() {
        // Upper clamps at 255: 1.33 * 230 = 305.9.
        let (lo, hi) = auto_canny_thresholds(230.0, 0.33);
        assert!((lo - 154.1).abs() < 1e-9, "{lo}");
        assert_eq!(hi, 255.0);
        // Lower clamps at 0 when sigma > 1.
        let (lo, hi) = auto_canny_thresholds(100.0, 1.5);
        assert_eq!(lo, 0.0);
        assert_eq!(hi, 250.0);
    }

    #[test]
    fn median_matches_sorting() {
        let mut state = 12345u32;
        for len in [1usize, 2, 3, 10, 101, 1000, 20_000, 20_001] {
            let values: Vec<u8> = (0..len)
                .map(|_| {
                    state = state.wrapping_mul(1_103_515_245).wrapping_add(12345);
                    (state >> 16) as u8
                })
                .collect();
            let mut sorted = values.clone();
            sorted.sort_unstable();
            let expected = if len % 2 == 1 {
                sorted[len / 2] as f64
            } else {
                (sorted[len / 2 - 1] as f64 + sorted[len / 2] as f64) / 2.0
            };
            assert_eq!(median(&values), Some(expected), "len {len}");
        }
        assert_eq!(median(&[]), None);
        assert_eq!(median(&[10, 200]), Some(105.0));
        assert_eq!(median(&[255; 9000]), Some(255.0));
        assert_eq!(median(&[0, 0, 255, 255]), Some(127.5));
    }

    /// Canny with fixed thresholds on a grey image.
    fn canny(grey: &[u8], w: usize, h: usize, low: i16, high: i16) -> Vec<u8> {
        Canny::default().edges(grey, w, h, low, high).to_vec()
    }

    #[test]
    fn a_step_gives_one_thin_edge_on_its_brighter_side() {
        // Dark left half, bright right half: |dx| = 4 * 100 on columns 9 and 10; suppression
        // keeps the left one of the equal pair (m > left, m >= right).
        let (w, h) = (20, 8);
        let grey: Vec<u8> = (0..w * h)
            .map(|i| if i % w >= 10 { 150 } else { 50 })
            .collect();
        let edges = canny(&grey, w, h, 50, 100);
        for y in 0..h {
            let row: Vec<usize> = (0..w).filter(|&x| edges[y * w + x] != 0).collect();
            assert_eq!(row, vec![9], "row {y}");
        }
        assert!(edges.iter().all(|&e| e == 0 || e == EDGE_VALUE));
        // Above the upper threshold nowhere: no seed, no edge.
        assert!(canny(&grey, w, h, 50, 400).iter().all(|&e| e == 0));
    }

    #[test]
    fn weak_pixels_survive_only_when_connected_to_a_strong_one() {
        // A band (rows 6..12) whose brightness fades from left to right on a dark image: its
        // top edge has magnitude about 4 * (100 - 2x), strong only for x < 14 but above the lower
        // threshold to about x = 37, and is followed that far. A patch of 30 (rows 20.., columns
        // 25..35, magnitude 240 at most) is above the lower threshold only: dropped.
        let (w, h) = (40, 30);
        let grey: Vec<u8> = (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                match y {
                    6..12 => 100 - 2 * x as u8,
                    20.. if (25..35).contains(&x) => 30,
                    _ => 0,
                }
            })
            .collect();
        let edges = canny(&grey, w, h, 100, 300);
        // The edge is on row 5 or 6 (wherever suppression puts it); seeds reach x = 13 at most.
        let followed = (0..w)
            .filter(|&x| edges[5 * w + x] != 0 || edges[6 * w + x] != 0)
            .count();
        assert!(followed >= 36, "{followed} columns");
        let patch = (14..h)
            .flat_map(|y| (0..w).map(move |x| y * w + x))
            .filter(|&i| edges[i] != 0)
            .count();
        assert_eq!(patch, 0, "a weak edge without a strong one is dropped");
    }

    #[test]
    fn a_flat_or_tiny_image_has_no_edges() {
        assert!(canny(&[7u8; 30], 6, 5, 0, 0).iter().all(|&e| e == 0));
        assert_eq!(canny(&[0, 255], 2, 1, 10, 20).len(), 2);
        assert_eq!(canny(&[9], 1, 1, 0, 0), vec![0]);
    }
}
