//! Fusing several frames of a still camera into one: the per-pixel mean colour and the median of
//! the valid depths, which divides zero-mean noise by about the square root of the frame count.
//! And the noise level of a frame, measured, so the detector's smoothing can be matched to it.

use edgetrace_sim::RenderedFrame;

/// The fused frame. All frames must have the same size; there must be at least one.
pub fn fuse(frames: &[RenderedFrame]) -> RenderedFrame {
    let first = &frames[0];
    let n = frames.len();
    let color_rgb = (0..first.color_rgb.len())
        .map(|i| {
            let sum: u32 = frames.iter().map(|f| f.color_rgb[i] as u32).sum();
            ((sum as f64 / n as f64).round()) as u8
        })
        .collect();
    let mut depths = Vec::with_capacity(n);
    let depth_mm = (0..first.depth_mm.len())
        .map(|i| {
            depths.clear();
            depths.extend(frames.iter().map(|f| f.depth_mm[i]).filter(|&d| d != 0));
            if depths.len() * 2 <= n {
                return 0; // mostly holes: a hole
            }
            let middle = depths.len() / 2;
            *depths.select_nth_unstable(middle).1
        })
        .collect();
    RenderedFrame {
        width: first.width,
        height: first.height,
        color_rgb,
        depth_mm,
    }
}

/// Standard deviation of the colour noise, in grey levels, from two frames of the same view:
/// their difference has twice the noise variance. Saturated pixels (0 or 255) are left out.
pub fn colour_noise_sigma(a: &RenderedFrame, b: &RenderedFrame) -> f64 {
    let (mut sum, mut sum2, mut n) = (0.0, 0.0, 0.0);
    for (&x, &y) in a.color_rgb.iter().zip(&b.color_rgb) {
        if x == 0 || x == 255 || y == 0 || y == 255 {
            continue;
        }
        let d = x as f64 - y as f64;
        sum += d;
        sum2 += d * d;
        n += 1.0;
    }
    if n < 2.0 {
        return 0.0;
    }
    let variance = (sum2 - sum * sum / n) / (n - 1.0);
    (variance / 2.0).max(0.0).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(color: u8, depth: u16) -> RenderedFrame {
        RenderedFrame {
            width: 2,
            height: 1,
            color_rgb: vec![color; 6],
            depth_mm: vec![depth, 0],
        }
    }

    #[test]
    fn fusion_averages_colour_and_takes_the_median_valid_depth() {
        let fused = fuse(&[frame(10, 500), frame(20, 0), frame(30, 520), frame(40, 900)]);
        assert_eq!(fused.color_rgb[0], 25);
        assert_eq!(
            fused.depth_mm[0], 520,
            "median of 500, 520, 900; the hole ignored"
        );
        assert_eq!(
            fused.depth_mm[1], 0,
            "a pixel that is a hole in every frame stays one"
        );
    }

    #[test]
    fn noise_sigma_is_measured_from_two_frames() {
        // Alternating +-5 around 100 in one frame and the opposite in the other: difference +-10,
        // variance 100, so sigma = sqrt(100 / 2).
        let a = RenderedFrame {
            width: 4,
            height: 1,
            color_rgb: vec![105, 95, 105, 95, 105, 95, 105, 95, 105, 95, 105, 95],
            depth_mm: vec![0; 4],
        };
        let b = RenderedFrame {
            color_rgb: a.color_rgb.iter().map(|&c| 200 - c).collect(),
            ..a.clone()
        };
        let sigma = colour_noise_sigma(&a, &b);
        assert!((sigma - 50f64.sqrt()).abs() < 0.5, "{sigma}");
    }
}
