//! Grey conversion and Gaussian blur in one pass over the colour frame, into buffers reused
//! from frame to frame.
//!
//! The arithmetic is OpenCV 4's fixed point, so the result is OpenCV's to the grey level:
//! grey = (9798 R + 19235 G + 3735 B + 2^14) >> 15 (`COLOR_RGB2GRAY`), and the blur is
//! separable with 8-bit fixed-point taps summing to 256, rounded once at the end, borders
//! reflected without repeating the edge pixel (`BORDER_REFLECT_101`). Kernels of 3, 5 and 7
//! taps are OpenCV's exact binomial-like tables; wider ones are Gaussians of OpenCV's default
//! sigma, quantised here (OpenCV's own quantisation may differ by one in a tap).

/// OpenCV's RGB to grey weights (`RY15`, `GY15`, `BY15`), 15 fractional bits.
const GREY_WEIGHTS: [u32; 3] = [9798, 19235, 3735];
const GREY_SHIFT: u32 = 15;

/// The blur's taps, 8 fractional bits (sum 256).
fn blur_taps(kernel: usize) -> Vec<u32> {
    match kernel {
        3 => vec![64, 128, 64],
        5 => vec![16, 64, 96, 64, 16],
        7 => vec![8, 28, 56, 72, 56, 28, 8],
        k => {
            // OpenCV's sigma for a kernel size with sigma 0.
            let sigma = 0.3 * ((k as f64 - 1.0) * 0.5 - 1.0) + 0.8;
            let r = (k / 2) as f64;
            let g: Vec<f64> = (0..k)
                .map(|i| (-(i as f64 - r).powi(2) / (2.0 * sigma * sigma)).exp())
                .collect();
            let total: f64 = g.iter().sum();
            let mut taps: Vec<u32> = g
                .iter()
                .map(|x| (x / total * 256.0).round() as u32)
                .collect();
            let sum: u32 = taps.iter().sum();
            // The rounding error goes to the centre tap, so the taps sum to exactly one.
            taps[k / 2] = (taps[k / 2] + 256).saturating_sub(sum);
            taps
        }
    }
}

/// `i` reflected into `0..n` without repeating the border pixel (OpenCV's BORDER_REFLECT_101).
fn reflect_101(mut i: i64, n: usize) -> usize {
    let n = n as i64;
    if n == 1 {
        return 0;
    }
    while i < 0 || i >= n {
        i = if i < 0 { -i } else { 2 * n - 2 - i };
    }
    i as usize
}

/// One row of RGB8 to grey.
#[inline(always)]
fn grey_row(rgb: &[u8], grey: &mut [u8]) {
    let [wr, wg, wb] = GREY_WEIGHTS;
    for (g, p) in grey.iter_mut().zip(rgb.chunks_exact(3)) {
        let sum = wr * u32::from(p[0]) + wg * u32::from(p[1]) + wb * u32::from(p[2]);
        *g = ((sum + (1 << (GREY_SHIFT - 1))) >> GREY_SHIFT) as u8;
    }
}

/// Buffers of the grey and blurred images, kept across frames.
#[derive(Default)]
pub(crate) struct Smoother {
    grey: Vec<u8>,
    blurred: Vec<u8>,
    /// One row of vertical sums, with the reflected border columns on both sides.
    vertical: Vec<u16>,
    taps: Vec<u32>,
    kernel: usize,
}

impl Smoother {
    /// Grey conversion of the `width` x `height` RGB8 frame `rgb`, blurred with a `kernel` x
    /// `kernel` Gaussian (0 or 1: no blur); returns the smoothed image (row-major, one byte per
    /// pixel). Sizes must be non-zero and `rgb` `width * height * 3` long.
    pub fn smooth(&mut self, rgb: &[u8], width: usize, height: usize, kernel: usize) -> &[u8] {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2, checked just above.
            return unsafe { self.smooth_avx2(rgb, width, height, kernel) };
        }
        self.smooth_any(rgb, width, height, kernel)
    }

    /// [`Self::smooth_any`] compiled for AVX2: twice the lanes of x86-64's baseline SSE2, and
    /// byte shuffles that make the colour deinterleaving vectorise.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn smooth_avx2(&mut self, rgb: &[u8], width: usize, height: usize, kernel: usize) -> &[u8] {
        self.smooth_any(rgb, width, height, kernel)
    }

    #[inline(always)]
    fn smooth_any(&mut self, rgb: &[u8], width: usize, height: usize, kernel: usize) -> &[u8] {
        let pixels = width * height;
        self.grey.resize(pixels, 0);
        let convert = |grey: &mut [u8], v: usize| {
            grey_row(
                &rgb[v * 3 * width..(v + 1) * 3 * width],
                &mut grey[v * width..(v + 1) * width],
            );
        };
        if kernel <= 1 {
            for v in 0..height {
                convert(&mut self.grey, v);
            }
            return &self.grey;
        }
        if self.kernel != kernel {
            self.taps = blur_taps(kernel);
            self.kernel = kernel;
        }
        let r = kernel / 2;
        self.blurred.resize(pixels, 0);
        self.vertical.resize(width + 2 * r, 0);
        // Grey rows are converted just before the first blurred row that needs them, so each
        // is still in cache when blurred.
        let mut converted = 0;
        for y in 0..height {
            let needed = (y + r + 1).min(height);
            for v in converted..needed {
                convert(&mut self.grey, v);
            }
            converted = needed;
            let grey = &self.grey;
            let source = |j: usize| {
                let v = reflect_101(y as i64 + j as i64 - r as i64, height);
                &grey[v * width..(v + 1) * width]
            };
            let out = &mut self.blurred[y * width..(y + 1) * width];
            if kernel == 3 {
                blur_row_3([source(0), source(1), source(2)], &mut self.vertical, out);
            } else {
                blur_row(&self.taps, &source, &mut self.vertical, out);
            }
        }
        &self.blurred
    }
}

/// Fills the reflected border columns of a row of vertical sums: `r` on each side of the
/// `vertical.len() - 2r` image columns.
#[inline(always)]
fn reflect_columns(vertical: &mut [u16], r: usize) {
    let width = vertical.len() - 2 * r;
    for i in 1..=r {
        vertical[r - i] = vertical[r + reflect_101(-(i as i64), width)];
        vertical[r + width - 1 + i] = vertical[r + reflect_101((width - 1 + i) as i64, width)];
    }
}

/// The 3x3 kernel ([1 2 1] / 4 each way) in 16-bit sums: `((sum of the 9 weighted) + 8) >> 4`.
#[inline(always)]
fn blur_row_3(rows: [&[u8]; 3], vertical: &mut [u16], out: &mut [u8]) {
    let [a, b, c] = rows;
    for (((s, &a), &b), &c) in vertical[1..].iter_mut().zip(a).zip(b).zip(c) {
        *s = u16::from(a) + 2 * u16::from(b) + u16::from(c);
    }
    reflect_columns(vertical, 1);
    for (o, w) in out.iter_mut().zip(vertical.windows(3)) {
        *o = ((w[0] + 2 * w[1] + w[2] + 8) >> 4) as u8;
    }
}

/// Any odd kernel: vertical sums of 8.8 fixed point, horizontal sums of 16.16, rounded.
#[inline(always)]
fn blur_row<'a>(
    taps: &[u32],
    source: &dyn Fn(usize) -> &'a [u8],
    vertical: &mut [u16],
    out: &mut [u8],
) {
    let r = taps.len() / 2;
    let width = out.len();
    let inner = &mut vertical[r..r + width];
    inner.fill(0);
    for (j, &tap) in taps.iter().enumerate() {
        let tap = tap as u16;
        for (s, &g) in inner.iter_mut().zip(source(j)) {
            *s += tap * u16::from(g);
        }
    }
    reflect_columns(vertical, r);
    for (x, o) in out.iter_mut().enumerate() {
        let sum: u32 = taps
            .iter()
            .zip(&vertical[x..x + taps.len()])
            .map(|(&t, &v)| t * u32::from(v))
            .sum();
        *o = ((sum + (1 << 15)) >> 16) as u8;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Direct 2D convolution with reflected borders, for comparison.
    fn blur_direct(grey: &[u8], w: usize, h: usize, k: usize) -> Vec<u8> {
        let taps = blur_taps(k);
        let r = k / 2;
        let mut out = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut sum = 0u64;
                for (j, &tj) in taps.iter().enumerate() {
                    for (i, &ti) in taps.iter().enumerate() {
                        let v = reflect_101(y as i64 + j as i64 - r as i64, h);
                        let u = reflect_101(x as i64 + i as i64 - r as i64, w);
                        sum += u64::from(tj * ti) * u64::from(grey[v * w + u]);
                    }
                }
                out[y * w + x] = ((sum + (1 << 15)) >> 16) as u8;
            }
        }
        out
    }

    fn noise(len: usize, mut state: u32) -> Vec<u8> {
        (0..len)
            .map(|_| {
                state = state.wrapping_mul(1_103_515_245).wrapping_add(12345);
                (state >> 16) as u8
            })
            .collect()
    }

    #[test]
    fn taps_sum_to_one_and_are_symmetric() {
        for k in [3, 5, 7, 9, 11, 15] {
            let taps = blur_taps(k);
            assert_eq!(taps.len(), k);
            assert_eq!(taps.iter().sum::<u32>(), 256, "k {k}");
            assert!(taps.iter().eq(taps.iter().rev()), "k {k}: {taps:?}");
        }
    }

    #[test]
    fn reflection_does_not_repeat_the_border() {
        let n = 5;
        let got: Vec<usize> = (-3..8).map(|i| reflect_101(i, n)).collect();
        assert_eq!(got, vec![3, 2, 1, 0, 1, 2, 3, 4, 3, 2, 1]);
        assert_eq!(reflect_101(-2, 1), 0);
        assert_eq!(reflect_101(-3, 2), 1);
    }

    #[test]
    fn grey_is_the_weighted_sum_rounded() {
        let rgb = [
            255, 255, 255, 0, 0, 0, 255, 0, 0, 0, 255, 0, 0, 0, 255, 10, 20, 30,
        ];
        let mut grey = [0u8; 6];
        grey_row(&rgb, &mut grey);
        // 0.299 * 255 = 76.2, 0.587 * 255 = 149.7, 0.114 * 255 = 29.1,
        // 0.299 * 10 + 0.587 * 20 + 0.114 * 30 = 18.15.
        assert_eq!(grey, [255, 0, 76, 150, 29, 18]);
    }

    #[test]
    fn separable_blur_equals_the_direct_convolution() {
        for (w, h) in [(17, 9), (1, 5), (6, 1), (2, 2), (40, 31)] {
            let rgb = noise(w * h * 3, (w * 31 + h) as u32);
            for k in [0, 1, 3, 5, 7, 9] {
                let mut s = Smoother::default();
                let smoothed = s.smooth(&rgb, w, h, k).to_vec();
                let mut grey = vec![0u8; w * h];
                grey_row(&rgb, &mut grey);
                let expected = if k <= 1 {
                    grey
                } else {
                    blur_direct(&grey, w, h, k)
                };
                assert_eq!(smoothed, expected, "{w}x{h} kernel {k}");
            }
        }
    }

    #[test]
    fn buffers_are_reused_across_sizes_and_kernels() {
        let mut s = Smoother::default();
        let big = noise(30 * 20 * 3, 7);
        let small = noise(8 * 4 * 3, 9);
        let first = s.smooth(&big, 30, 20, 3).to_vec();
        s.smooth(&small, 8, 4, 5);
        assert_eq!(s.smooth(&big, 30, 20, 3), &first[..]);
    }
}
