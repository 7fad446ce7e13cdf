//! Edge following on a binary edge map: from the left-most edge pixel to an ordered polyline.
//!
//! Each step takes the unvisited neighbour that best continues the direction of the last few
//! pixels, bridging gaps of up to 2 px through a wider forward search. A turn sharper than the
//! corner angle (measured between two consecutive 8 px windows) ends the edge at the corner. A
//! short, mostly vertical first stretch that ends at a corner is a workpiece's side seen before
//! its top edge: tracing restarts at that corner.

use crate::marks::Marks;

/// Pixels used to estimate the current direction.
const DIR_WINDOW: usize = 5;
/// Length of each of the two windows whose directions are compared for corners.
const CORNER_WINDOW: usize = 8;
/// Largest Chebyshev ring searched when no neighbour continues (ring 3 = a 2 px gap).
const MAX_GAP_RING: i64 = 3;
/// A gap may only be bridged within about ±45° of the current direction.
const GAP_MIN_COS: f64 = 0.7;
/// A direct neighbour may be at most slightly behind perpendicular to the current direction.
const STEP_MIN_COS: f64 = -0.1;
/// Longest spur (px) left behind when an edge dead-ends and continues from an earlier pixel.
const MAX_SPUR: usize = 4;
/// How many start pixels are tried before giving up.
const MAX_START_ATTEMPTS: usize = 8;
/// Direction preferred at a start pixel: right (+u), and up rather than down on a tie.
const START_DIR: [f64; 2] = [0.995_037_190_209_989, -0.099_503_719_020_998_9];

/// A binary edge map, row-major: a pixel is an edge where `data` is non-zero and `keep` says
/// so (a filter asked only about those pixels edge following looks at); an edge starts only
/// at a kept pixel `start` accepts too (it may then run on through pixels only kept).
pub(crate) struct EdgeMap<'a> {
    pub width: usize,
    pub height: usize,
    pub data: &'a [u8],
    pub keep: &'a dyn Fn(usize) -> bool,
    pub start: &'a dyn Fn(usize) -> bool,
}

type Px = [i64; 2];

impl EdgeMap<'_> {
    fn index(&self, p: Px) -> Option<usize> {
        let inside =
            p[0] >= 0 && p[1] >= 0 && (p[0] as usize) < self.width && (p[1] as usize) < self.height;
        inside.then(|| p[1] as usize * self.width + p[0] as usize)
    }

    fn is_free_edge(&self, visited: &Marks, p: Px) -> bool {
        self.index(p)
            .is_some_and(|i| self.data[i] != 0 && visited.get(i) == 0 && (self.keep)(i))
    }
}

struct Segment {
    pixels: Vec<Px>,
}

/// Traces the acute edge: returns the ordered polyline (u, v) or `None` when no traced edge
/// reaches `min_len` pixels within a few start attempts. `visited` is scratch space, cleared
/// here.
pub(crate) fn trace_acute(
    map: &EdgeMap,
    visited: &mut Marks,
    corner_angle_deg: f64,
    min_len: usize,
) -> Option<Vec<[u32; 2]>> {
    let corner_cos = corner_angle_deg.to_radians().cos();
    visited.clear(map.width * map.height);
    let visited = &*visited;
    for _ in 0..MAX_START_ATTEMPTS {
        let start = leftmost_free(map, visited)?;
        let mut seg = follow(map, visited, start, corner_cos);
        if is_side(&seg.pixels) {
            // A workpiece's side seen before its top edge: the edge we trace runs on from its
            // top end (whether a corner was detected there or the side just stops). If nothing
            // runs on, the vertical edge is all there is, and it is the edge.
            let side = std::mem::take(&mut seg.pixels);
            let end = *side.last().expect("a segment holds its start");
            seg = follow(map, visited, end, corner_cos);
            if seg.pixels.len() < min_len {
                reject(map, visited, &seg.pixels);
                seg.pixels = side;
            }
        }
        if seg.pixels.len() >= min_len {
            return Some(
                seg.pixels
                    .iter()
                    .map(|p| [p[0] as u32, p[1] as u32])
                    .collect(),
            );
        }
        reject(map, visited, &seg.pixels);
    }
    None
}

/// The left-most free edge pixel that may start an edge; ties go to the top-most.
fn leftmost_free(map: &EdgeMap, visited: &Marks) -> Option<Px> {
    let mut best: Option<Px> = None;
    for v in 0..map.height {
        let limit = best.map_or(map.width, |b| b[0] as usize);
        let row = v * map.width;
        let found = edge_pixels(&map.data[row..row + limit])
            .find(|&u| visited.get(row + u) == 0 && (map.keep)(row + u) && (map.start)(row + u));
        if let Some(u) = found {
            best = Some([u as i64, v as i64]);
        }
    }
    best
}

/// The positions of the non-zero bytes of `row`, in order, skipping eight zero bytes at a
/// time (most of an edge map is empty).
fn edge_pixels(row: &[u8]) -> impl Iterator<Item = usize> + '_ {
    let words = row.chunks_exact(8);
    let tail = words.remainder();
    let tail_start = row.len() - tail.len();
    words
        .enumerate()
        .filter(|(_, w)| u64::from_ne_bytes((*w).try_into().expect("8 bytes")) != 0)
        .flat_map(|(k, w)| {
            w.iter()
                .enumerate()
                .filter(|&(_, &e)| e != 0)
                .map(move |(i, _)| 8 * k + i)
        })
        .chain(
            tail.iter()
                .enumerate()
                .filter(|&(_, &e)| e != 0)
                .map(move |(i, _)| tail_start + i),
        )
}

/// A mostly vertical stretch: a workpiece's side, never the edge traced (which runs left to
/// right).
fn is_side(pixels: &[Px]) -> bool {
    let extent = |axis: usize| {
        let (lo, hi) = pixels.iter().fold((i64::MAX, i64::MIN), |(lo, hi), p| {
            (lo.min(p[axis]), hi.max(p[axis]))
        });
        hi - lo
    };
    extent(1) > extent(0)
}

/// Marks a rejected stretch and its neighbours so later starts skip it.
fn reject(map: &EdgeMap, visited: &Marks, pixels: &[Px]) {
    for p in pixels {
        for dv in -1..=1 {
            for du in -1..=1 {
                if let Some(i) = map.index([p[0] + du, p[1] + dv]) {
                    visited.set(i, 1);
                }
            }
        }
    }
}

fn follow(map: &EdgeMap, visited: &Marks, start: Px, corner_cos: f64) -> Segment {
    let mut pixels = vec![start];
    if let Some(i) = map.index(start) {
        visited.set(i, 1);
    }
    loop {
        let last = *pixels.last().expect("non-empty");
        let (dir, min_cos) = if pixels.len() == 1 {
            (START_DIR, -1.0)
        } else {
            (direction(&pixels), STEP_MIN_COS)
        };
        let next = match next_pixel(map, visited, last, dir, min_cos) {
            Some(next) => next,
            None => match past_spur(map, visited, &pixels) {
                Some((keep, next)) => {
                    pixels.truncate(keep);
                    next
                }
                None => return Segment { pixels },
            },
        };
        if let Some(i) = map.index(next) {
            visited.set(i, 1);
        }
        pixels.push(next);
        if let Some(k) = corner_index(&pixels, corner_cos) {
            for p in pixels.drain(k + 1..) {
                if let Some(i) = map.index(p) {
                    visited.set(i, 0);
                }
            }
            return Segment { pixels };
        }
    }
}

/// At a dead end, whether the edge went astray into a short spur (Canny leaves them where two
/// edges meet): dropping up to [`MAX_SPUR`] last pixels, does the edge continue from an
/// earlier pixel in that pixel's direction, across a gap of up to 2 px, to beyond where the
/// dead end got? Returns how many pixels to keep and the pixel that continues the edge.
fn past_spur(map: &EdgeMap, visited: &Marks, pixels: &[Px]) -> Option<(usize, Px)> {
    (1..=MAX_SPUR).find_map(|dropped| {
        let keep = pixels.len().checked_sub(dropped)?;
        if keep < 2 {
            return None;
        }
        let kept = &pixels[..keep];
        let at = kept[keep - 1];
        let dir = direction(kept);
        let next = next_pixel(map, visited, at, dir, GAP_MIN_COS)?;
        // A continuation gets farther along than the dead end did; anything else (such as a
        // parallel pixel where a thick edge leaves the image) would lead the trace back.
        let along = |p: Px| (p[0] - at[0]) as f64 * dir[0] + (p[1] - at[1]) as f64 * dir[1];
        let dead_end = *pixels.last().expect("non-empty");
        (along(next) > along(dead_end)).then_some((keep, next))
    })
}

/// Unit direction over the last `DIR_WINDOW` pixels (at least two pixels).
fn direction(pixels: &[Px]) -> [f64; 2] {
    let last = pixels[pixels.len() - 1];
    let first = pixels[pixels.len().saturating_sub(DIR_WINDOW + 1)];
    unit([(last[0] - first[0]) as f64, (last[1] - first[1]) as f64])
}

fn unit(d: [f64; 2]) -> [f64; 2] {
    let n = d[0].hypot(d[1]);
    if n > 0.0 { [d[0] / n, d[1] / n] } else { d }
}

fn next_pixel(map: &EdgeMap, visited: &Marks, at: Px, dir: [f64; 2], min_cos: f64) -> Option<Px> {
    for ring in 1..=MAX_GAP_RING {
        let min_cos = if ring == 1 { min_cos } else { GAP_MIN_COS };
        // (cos, squared distance, pixel)
        let mut best: Option<(f64, i64, Px)> = None;
        for dv in -ring..=ring {
            for du in -ring..=ring {
                if du.abs().max(dv.abs()) != ring {
                    continue;
                }
                let p = [at[0] + du, at[1] + dv];
                if !map.is_free_edge(visited, p) {
                    continue;
                }
                let d2 = du * du + dv * dv;
                let cos = (du as f64 * dir[0] + dv as f64 * dir[1]) / (d2 as f64).sqrt();
                if cos < min_cos {
                    continue;
                }
                let better = match best {
                    None => true,
                    Some((bc, bd, _)) => cos > bc + 1e-9 || ((cos - bc).abs() <= 1e-9 && d2 < bd),
                };
                if better {
                    best = Some((cos, d2, p));
                }
            }
        }
        if let Some((_, _, p)) = best {
            return Some(p);
        }
    }
    None
}

/// When the last two `CORNER_WINDOW` windows turn by more than the corner angle, the index of
/// the corner: the pixel of those windows farthest from their chord.
fn corner_index(pixels: &[Px], corner_cos: f64) -> Option<usize> {
    let n = pixels.len();
    if n < 2 * CORNER_WINDOW + 1 {
        return None;
    }
    let (p0, pm, p1) = (
        pixels[n - 1 - 2 * CORNER_WINDOW],
        pixels[n - 1 - CORNER_WINDOW],
        pixels[n - 1],
    );
    let a = unit([(pm[0] - p0[0]) as f64, (pm[1] - p0[1]) as f64]);
    let b = unit([(p1[0] - pm[0]) as f64, (p1[1] - pm[1]) as f64]);
    if a[0] * b[0] + a[1] * b[1] >= corner_cos {
        return None;
    }
    let chord = [(p1[0] - p0[0]) as f64, (p1[1] - p0[1]) as f64];
    let first = n - 1 - 2 * CORNER_WINDOW;
    let k = (first..n)
        .max_by(|&i, &j| {
            let dist = |k: usize| {
                let q = [(pixels[k][0] - p0[0]) as f64, (pixels[k][1] - p0[1]) as f64];
                (chord[0] * q[1] - chord[1] * q[0]).abs()
            };
            dist(i).total_cmp(&dist(j))
        })
        .unwrap_or(n - 1 - CORNER_WINDOW);
    Some(k)
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Canvas {
        w: usize,
        h: usize,
        data: Vec<u8>,
    }

    impl Canvas {
        fn new(w: usize, h: usize) -> Self {
            Self {
                w,
                h,
                data: vec![0; w * h],
            }
        }
        fn set(&mut self, u: i64, v: i64) {
            if u >= 0 && v >= 0 && (u as usize) < self.w && (v as usize) < self.h {
                self.data[v as usize * self.w + u as usize] = 255;
            }
        }
        /// An 8-connected digital line (Bresenham-like, by rounding).
        fn line(&mut self, a: [i64; 2], b: [i64; 2]) {
            let steps = (b[0] - a[0]).abs().max((b[1] - a[1]).abs());
            for s in 0..=steps {
                let t = if steps == 0 {
                    0.0
                } else {
                    s as f64 / steps as f64
                };
                let u = a[0] as f64 + t * (b[0] - a[0]) as f64;
                let v = a[1] as f64 + t * (b[1] - a[1]) as f64;
                self.set(u.round() as i64, v.round() as i64);
            }
        }
        fn trace(&self) -> Option<Vec<[u32; 2]>> {
            let map = EdgeMap {
                width: self.w,
                height: self.h,
                data: &self.data,
                keep: &|_| true,
                start: &|_| true,
            };
            trace_acute(&map, &mut Marks::default(), 55.0, 30)
        }
    }

    fn assert_monotonic_u(poly: &[[u32; 2]]) {
        for w in poly.windows(2) {
            assert!(w[1][0] >= w[0][0], "not left to right at {:?}", w);
        }
    }

    #[test]
    fn edge_pixels_are_found_past_empty_words_and_in_the_tail() {
        let mut row = vec![0u8; 37];
        for u in [0, 7, 8, 30, 32, 36] {
            row[u] = 255;
        }
        assert_eq!(
            edge_pixels(&row).collect::<Vec<_>>(),
            vec![0, 7, 8, 30, 32, 36]
        );
        assert_eq!(edge_pixels(&row[9..30]).count(), 0);
        assert_eq!(edge_pixels(&row[..3]).collect::<Vec<_>>(), vec![0]);
    }

    #[test]
    fn horizontal_line_spans_the_width_left_to_right() {
        let mut c = Canvas::new(200, 100);
        c.line([0, 40], [199, 40]);
        let poly = c.trace().unwrap();
        assert_eq!(poly.len(), 200);
        assert_eq!(poly[0], [0, 40]);
        assert_eq!(poly[199], [199, 40]);
        assert_monotonic_u(&poly);
    }

    #[test]
    fn start_at_an_apex_prefers_the_upper_branch() {
        // A '<': both branches head right at 45 degrees; the upper one (the top edge) wins.
        let mut c = Canvas::new(200, 200);
        c.line([10, 100], [90, 20]);
        c.line([11, 101], [90, 180]);
        let poly = c.trace().unwrap();
        assert_eq!(poly[0], [10, 100]);
        assert_eq!(*poly.last().unwrap(), [90, 20]);
    }

    #[test]
    fn start_with_two_directions_prefers_right() {
        // An upside-down L: the left-most column is a vertical run whose top pixel is the start.
        let mut c = Canvas::new(200, 100);
        c.line([10, 20], [10, 60]);
        c.line([11, 20], [190, 20]);
        let poly = c.trace().unwrap();
        assert_eq!(poly[0], [10, 20]);
        assert!(poly.iter().all(|p| p[1] == 20), "{poly:?}");
        assert_eq!(*poly.last().unwrap(), [190, 20]);
    }

    #[test]
    fn sloped_line_is_followed_end_to_end() {
        let mut c = Canvas::new(300, 200);
        c.line([5, 150], [295, 30]);
        let poly = c.trace().unwrap();
        assert_eq!(poly[0], [5, 150]);
        assert_eq!(*poly.last().unwrap(), [295, 30]);
        assert_monotonic_u(&poly);
        for p in &poly {
            let expected = 150.0 - (p[0] as f64 - 5.0) * 120.0 / 290.0;
            assert!((p[1] as f64 - expected).abs() <= 1.0, "{p:?}");
        }
    }

    #[test]
    fn gaps_of_one_and_two_pixels_are_bridged_but_not_three() {
        let mut c = Canvas::new(200, 50);
        c.line([0, 25], [59, 25]);
        c.line([61, 25], [119, 25]); // 1 px gap at u = 60
        c.line([122, 25], [199, 25]); // 2 px gap at u = 120, 121
        let poly = c.trace().unwrap();
        assert_eq!(poly[0], [0, 25]);
        assert_eq!(*poly.last().unwrap(), [199, 25]);
        assert_eq!(poly.len(), 197);

        let mut c = Canvas::new(200, 50);
        c.line([0, 25], [59, 25]);
        c.line([63, 25], [199, 25]); // 3 px gap
        let poly = c.trace().unwrap();
        assert_eq!(*poly.last().unwrap(), [59, 25]);
    }

    #[test]
    fn a_spur_at_a_bend_is_left_behind_and_the_edge_followed_on() {
        // Where an edge bends, Canny may leave a 3 px stub leading off it, the bend's next stretch
        // starting two pixels on: the trace follows the stub, dead-ends, and carries on along
        // the bend from before the stub.
        let mut c = Canvas::new(300, 200);
        c.line([0, 50], [100, 50]);
        c.line([100, 51], [100, 53]);
        c.line([102, 51], [250, 110]);
        let poly = c.trace().unwrap();
        assert_eq!(*poly.last().unwrap(), [250, 110]);
        assert!(!poly.contains(&[100, 53]), "the stub's end stays out");
        assert_monotonic_u(&poly);
    }

    #[test]
    fn a_dead_end_without_a_continuation_still_ends_the_edge() {
        let mut c = Canvas::new(300, 200);
        c.line([0, 50], [100, 50]);
        c.line([100, 51], [100, 53]);
        // An unrelated edge 10 px on is not a continuation.
        c.line([110, 50], [250, 50]);
        let poly = c.trace().unwrap();
        assert!(poly.iter().all(|p| p[0] <= 100), "jumped a 10 px gap");
    }

    #[test]
    fn sharp_corner_ends_the_edge_at_the_corner() {
        // Right along v = 30 to u = 100, then straight down: the edge ends at (100, 30).
        let mut c = Canvas::new(200, 200);
        c.line([0, 30], [100, 30]);
        c.line([100, 31], [100, 150]);
        let poly = c.trace().unwrap();
        assert_eq!(*poly.last().unwrap(), [100, 30]);
        assert_eq!(poly.len(), 101);
    }

    #[test]
    fn gentle_bend_is_not_a_corner() {
        // A 30 degree bend stays one edge.
        let mut c = Canvas::new(300, 200);
        c.line([0, 100], [100, 100]);
        let end = [100 + (100.0 * 30f64.to_radians().cos()) as i64, 100 - 50];
        c.line([101, 100], end);
        let poly = c.trace().unwrap();
        assert_eq!(*poly.last().unwrap(), [end[0] as u32, end[1] as u32]);
    }

    #[test]
    fn short_vertical_side_is_skipped_at_its_corner() {
        // A workpiece rising from the bottom border: a slightly tilted left side from (20, 199)
        // up to the corner (30, 120), then its top edge to the top-right corner (250, 110), then
        // its right side down again.
        let mut c = Canvas::new(320, 200);
        c.line([20, 199], [30, 120]);
        c.line([31, 120], [250, 110]);
        c.line([250, 111], [255, 199]);
        let poly = c.trace().unwrap();
        let first = poly[0];
        assert!(
            first[0].abs_diff(30) <= 1 && first[1].abs_diff(120) <= 1,
            "{first:?}"
        );
        let last = *poly.last().unwrap();
        assert!(
            last[0].abs_diff(250) <= 1 && last[1].abs_diff(110) <= 1,
            "{last:?}"
        );
        assert_monotonic_u(&poly);
    }

    #[test]
    fn long_vertical_edge_is_kept() {
        // A lone vertical edge, with nothing running on from its top, is the edge itself.
        let mut c = Canvas::new(100, 200);
        c.line([40, 10], [40, 190]);
        let poly = c.trace().unwrap();
        assert_eq!(poly.len(), 181);
        assert_eq!(poly[0], [40, 10]);
    }

    #[test]
    fn short_fragments_are_skipped_for_the_next_start() {
        let mut c = Canvas::new(200, 100);
        c.line([2, 10], [12, 10]); // 11 px: too short
        c.line([20, 60], [180, 60]);
        let poly = c.trace().unwrap();
        assert_eq!(poly[0], [20, 60]);
        assert_eq!(poly.len(), 161);
    }

    #[test]
    fn empty_map_has_no_edge() {
        assert!(Canvas::new(50, 40).trace().is_none());
    }

    #[test]
    fn sine_curve_is_followed() {
        let mut c = Canvas::new(400, 200);
        let f = |u: f64| 100.0 + 40.0 * (u * std::f64::consts::TAU / 300.0).sin();
        for u in 0..399 {
            c.line(
                [u, f(u as f64).round() as i64],
                [u + 1, f(u as f64 + 1.0).round() as i64],
            );
        }
        let poly = c.trace().unwrap();
        assert_eq!(poly[0][0], 0);
        assert_eq!(poly.last().unwrap()[0], 399);
        assert_monotonic_u(&poly);
        for p in &poly {
            assert!((p[1] as f64 - f(p[0] as f64)).abs() <= 1.0, "{p:?}");
        }
    }
}
