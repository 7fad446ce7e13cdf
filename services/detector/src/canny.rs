//! Auto-thresholded Canny (Rosebrock 2015): grey, optional Gaussian blur, median, Canny.
//!
//! The OpenCV matrices are kept per thread and reused, so a steady stream of same-sized frames
//! allocates no image memory after the first one; the colour input is wrapped, not copied.

use std::cell::RefCell;

use opencv::core::{self, Mat, Size, Vec3b};
use opencv::imgproc;
use opencv::prelude::*;

use crate::{DetectError, DetectorConfig, ImageView};

/// Auto-Canny thresholds from the image median `median` and `sigma`:
/// `lower = max(0, (1 - sigma) * median)`, `upper = min(255, (1 + sigma) * median)`.
pub fn auto_canny_thresholds(median: f64, sigma: f64) -> (f64, f64) {
    let lower = ((1.0 - sigma) * median).max(0.0);
    let upper = ((1.0 + sigma) * median).min(255.0);
    (lower, upper)
}

/// Runs OpenCV's image functions (grey, blur, Canny) on at most `threads` threads; 1 measures
/// the detector's cost on one core.
pub fn set_opencv_threads(threads: i32) -> Result<(), DetectError> {
    core::set_num_threads(threads)?;
    Ok(())
}

/// Median of 8-bit values given as a 256-bin histogram; for an even count the mean of the two
/// middle values (as numpy's median). `None` when the histogram is empty.
pub(crate) fn median_from_histogram(hist: &[u64; 256]) -> Option<f64> {
    let n: u64 = hist.iter().sum();
    if n == 0 {
        return None;
    }
    let value_at = |rank: u64| {
        let mut seen = 0u64;
        for (value, &count) in hist.iter().enumerate() {
            seen += count;
            if seen > rank {
                return value as f64;
            }
        }
        255.0
    };
    Some((value_at((n - 1) / 2) + value_at(n / 2)) / 2.0)
}

/// 256-bin histogram. Four interleaved sub-histograms break the store-to-load dependency
/// that a run of equal values causes with a single table (about 8x faster on flat images).
fn histogram(bytes: &[u8]) -> [u64; 256] {
    let mut hist = [0u64; 256];
    // Blocks small enough that the u32 sub-counts cannot overflow.
    for block in bytes.chunks(1 << 30) {
        let mut sub = [[0u32; 256]; 4];
        let mut quads = block.chunks_exact(4);
        for q in &mut quads {
            sub[0][q[0] as usize] += 1;
            sub[1][q[1] as usize] += 1;
            sub[2][q[2] as usize] += 1;
            sub[3][q[3] as usize] += 1;
        }
        for &b in quads.remainder() {
            sub[0][b as usize] += 1;
        }
        for (i, h) in hist.iter_mut().enumerate() {
            *h += sub.iter().map(|s| u64::from(s[i])).sum::<u64>();
        }
    }
    hist
}

#[derive(Default)]
struct Scratch {
    grey: Mat,
    blurred: Mat,
    edges: Mat,
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
}

/// Runs auto-Canny on a validated frame and hands the edge map (row-major, 0 or 255, one byte
/// per pixel) and the thresholds used to `f`.
pub(crate) fn with_edge_map<R>(
    image: &ImageView,
    cfg: &DetectorConfig,
    f: impl FnOnce(&[u8], (f64, f64)) -> R,
) -> Result<R, DetectError> {
    // Sizes were checked to fit in i32 by ImageView::validate.
    let (rows, cols) = (image.height as i32, image.width as i32);
    let color = Mat::new_rows_cols_with_bytes::<Vec3b>(rows, cols, image.color_rgb)?;
    SCRATCH.with(|cell| {
        let mut guard = cell.borrow_mut();
        let s = &mut *guard;
        imgproc::cvt_color(&color, &mut s.grey, imgproc::COLOR_RGB2GRAY, 0)?;
        let smoothed = if cfg.blur_kernel > 0 {
            let k = cfg.blur_kernel;
            imgproc::gaussian_blur(
                &s.grey,
                &mut s.blurred,
                Size::new(k, k),
                0.0,
                0.0,
                core::BORDER_DEFAULT,
            )?;
            &s.blurred
        } else {
            &s.grey
        };
        let median = median_from_histogram(&histogram(smoothed.data_bytes()?))
            .ok_or_else(|| DetectError::BadFrame("empty grey image".to_string()))?;
        let thresholds = auto_canny_thresholds(median, cfg.canny_sigma);
        imgproc::canny(smoothed, &mut s.edges, thresholds.0, thresholds.1, 3, false)?;
        Ok(f(s.edges.data_bytes()?, thresholds))
    })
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
    fn histogram_median_matches_sorting() {
        let mut state = 12345u32;
        for len in [1usize, 2, 3, 10, 101, 1000] {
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
            let got = median_from_histogram(&histogram(&values)).unwrap();
            assert_eq!(got, expected, "len {len}");
        }
        assert_eq!(median_from_histogram(&[0; 256]), None);
        assert_eq!(median_from_histogram(&histogram(&[10, 200])), Some(105.0));
    }
}
