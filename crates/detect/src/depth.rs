//! Depth lookup for edge pixels and their deprojection.
//!
//! A silhouette edge pixel may lie on the background side of the boundary or on a hole
//! (depth 0), so a pixel takes the depth of the nearest-to-camera surface in a small window
//! around it: the occluding, foreground side. Not the single nearest value, which with sensor
//! noise is biased towards the camera (the low tail of many samples), but the median of the
//! values within [`FOREGROUND_BAND`] of the nearest.

use crate::marks::Marks;

use nalgebra::Point3;

/// A row-major depth image in sensor units (0 = no data).
pub(crate) struct DepthMap<'a> {
    pub width: usize,
    pub height: usize,
    pub data: &'a [u16],
}

/// Depths within this fraction of the nearest one in a window belong to the same, foreground
/// surface (a D435's noise is well under 1 % of the depth at working range).
pub(crate) const FOREGROUND_BAND: f64 = 0.03;

impl DepthMap<'_> {
    /// Depth of the foreground surface within the square window of `radius` around (u, v): the
    /// median of the non-zero depths within [`FOREGROUND_BAND`] of the smallest one. `values`
    /// is scratch space, reused from pixel to pixel.
    pub fn foreground_depth(
        &self,
        u: usize,
        v: usize,
        radius: usize,
        values: &mut Vec<u16>,
    ) -> Option<u16> {
        let (u0, u1) = (u.saturating_sub(radius), (u + radius).min(self.width - 1));
        let (v0, v1) = (v.saturating_sub(radius), (v + radius).min(self.height - 1));
        values.clear();
        let mut nearest = u16::MAX;
        for y in v0..=v1 {
            for &d in &self.data[y * self.width + u0..=y * self.width + u1] {
                if d != 0 {
                    nearest = nearest.min(d);
                    values.push(d);
                }
            }
        }
        if values.is_empty() {
            return None;
        }
        let limit = nearest as f64 * (1.0 + FOREGROUND_BAND);
        values.retain(|&d| d as f64 <= limit);
        let middle = values.len() / 2;
        Some(*values.select_nth_unstable(middle).1)
    }
}

/// Nearest and farthest non-zero depth within the square window of `radius` around (u, v),
/// and whether the window also holds pixels without depth.
fn window_range(depth: &DepthMap, u: usize, v: usize, radius: usize) -> (Option<(u16, u16)>, bool) {
    let (u0, u1) = (u.saturating_sub(radius), (u + radius).min(depth.width - 1));
    let (v0, v1) = (v.saturating_sub(radius), (v + radius).min(depth.height - 1));
    let (mut lo, mut hi, mut holes) = (u16::MAX, 0u16, false);
    for y in v0..=v1 {
        for &d in &depth.data[y * depth.width + u0..=y * depth.width + u1] {
            if d == 0 {
                holes = true;
            } else {
                lo = lo.min(d);
                hi = hi.max(d);
            }
        }
    }
    ((hi > 0).then_some((lo, hi)), holes)
}

/// What [`NearEdges`] has decided about a pixel (0, no mark: undecided).
const KEPT: u8 = 1;
const DROPPED: u8 = 2;
/// Kept, with no depth at all in its window.
const KEPT_WITHOUT_DEPTH: u8 = 3;

/// Which edge pixels are the workpiece's, decided lazily: edge following asks about a few
/// hundred pixels of a frame's tens of thousands of edge pixels, so only those get their depth
/// window looked at, once each.
///
/// An edge pixel is dropped when its foreground depth (see [`DepthMap::foreground_depth`]) is
/// beyond `max_depth` sensor units; pixels with no depth at all stay: a hole must not cut an
/// edge in two (they are dropped, and counted, when deprojected). With `silhouette_jump` =
/// Some(frac), edge pixels with depth are also dropped unless their window is at an occluding
/// boundary: its farthest depth exceeds the nearest by more than `frac` of the nearest, or it
/// mixes depth and holes.
pub(crate) struct NearEdges<'a> {
    pub depth: &'a DepthMap<'a>,
    pub radius: usize,
    pub max_depth: u16,
    pub silhouette_jump: Option<f64>,
    /// Per pixel: unmarked (undecided), [`KEPT`], [`KEPT_WITHOUT_DEPTH`] or [`DROPPED`]; for
    /// `width * height` pixels, cleared to begin with.
    pub decided: &'a Marks,
}

impl NearEdges<'_> {
    /// Whether the edge pixel at index `i` (row-major) is kept.
    pub fn keeps(&self, i: usize) -> bool {
        self.decision(i) != DROPPED
    }

    /// Whether the edge pixel `i` is kept and has a valid depth within the window. An edge
    /// starts only at such a pixel: where there is no depth at all (the D435's invalid band
    /// along the left border, a large hole) an edge could be anything, even far beyond
    /// `max_depth`.
    pub fn keeps_with_depth(&self, i: usize) -> bool {
        self.decision(i) == KEPT
    }

    /// The pixel's mark, decided (and marked) the first time it is asked for.
    fn decision(&self, i: usize) -> u8 {
        match self.decided.get(i) {
            0 => {
                let decided = self.decide(i);
                self.decided.set(i, decided);
                decided
            }
            decided => decided,
        }
    }

    fn decide(&self, i: usize) -> u8 {
        let w = self.depth.width;
        let (range, holes) = window_range(self.depth, i % w, i / w, self.radius);
        let Some((lo, hi)) = range else {
            return KEPT_WITHOUT_DEPTH;
        };
        let occluding = |frac: f64| holes || f64::from(hi) > f64::from(lo) * (1.0 + frac);
        if lo <= self.max_depth && self.silhouette_jump.is_none_or(occluding) {
            KEPT
        } else {
            DROPPED
        }
    }
}

/// Marks in `edges` the occluding depth boundaries: the near pixel of every pair of
/// 4-neighbours whose depths differ by more than `frac` of the nearer (within `max_depth`).
/// The workpiece's outline is such a boundary even where its colour matches the background.
/// The marked pixels are kept as they are, whatever [`NearEdges`] would say: `decided` is set
/// to kept for them.
pub(crate) fn add_occluding_boundaries(
    edges: &mut [u8],
    decided: &Marks,
    depth: &DepthMap,
    frac: f64,
    max_depth: u16,
) {
    let (w, h) = (depth.width, depth.height);
    let jump = |near: u16, far: u16| {
        near != 0 && near <= max_depth && f64::from(far) > f64::from(near) * (1.0 + frac)
    };
    let mut mark = |i: usize| {
        edges[i] = 255;
        decided.set(i, KEPT);
    };
    for v in 0..h {
        let row = &depth.data[v * w..(v + 1) * w];
        let below = (v + 1 < h).then(|| &depth.data[(v + 1) * w..(v + 2) * w]);
        for u in 0..w {
            let i = v * w + u;
            let d = row[u];
            if d == 0 {
                continue;
            }
            let right = (u + 1 < w).then(|| (i + 1, row[u + 1]));
            let down = below.map(|b| (i + w, b[u]));
            for (j, n) in [right, down].into_iter().flatten() {
                if n == 0 {
                    continue;
                }
                if jump(d, n) {
                    mark(i);
                } else if jump(n, d) {
                    mark(j);
                }
            }
        }
    }
}

/// Pixels that got a depth, their points, and how many pixels had none.
pub(crate) struct Deprojected {
    pub pixels: Vec<[u32; 2]>,
    pub points: Vec<Point3<f64>>,
    pub dropped: usize,
}

/// Deprojects each pixel with its foreground depth (`depth * scale` metres) through
/// `deproject(pixel, depth_m)`; pixels without a valid depth in the window are dropped.
pub(crate) fn deproject_polyline(
    pixels: &[[u32; 2]],
    depth: &DepthMap,
    radius: usize,
    scale: f64,
    deproject: impl Fn([f64; 2], f64) -> Point3<f64>,
) -> Deprojected {
    let mut out = Deprojected {
        pixels: Vec::with_capacity(pixels.len()),
        points: Vec::with_capacity(pixels.len()),
        dropped: 0,
    };
    let mut values = Vec::with_capacity((2 * radius + 1).pow(2));
    for &[u, v] in pixels {
        match depth.foreground_depth(u as usize, v as usize, radius, &mut values) {
            Some(d) => {
                out.pixels.push([u, v]);
                out.points
                    .push(deproject([u as f64, v as f64], d as f64 * scale));
            }
            None => out.dropped += 1,
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const W: usize = 40;
    const H: usize = 30;

    /// Plain pinhole, independent of the optics crate.
    fn pinhole(p: [f64; 2], z: f64) -> Point3<f64> {
        Point3::new((p[0] - 20.0) / 100.0 * z, (p[1] - 15.0) / 100.0 * z, z)
    }

    /// Foreground plane at 500 units for v < 15, background at 900 below.
    fn step_depth() -> Vec<u16> {
        (0..W * H)
            .map(|i| if i / W < 15 { 500 } else { 900 })
            .collect()
    }

    /// Every pixel of `edges` that [`NearEdges`] keeps (255), the others 0.
    fn near_edges(
        edges: &[u8],
        depth: &DepthMap,
        radius: usize,
        max_depth: u16,
        silhouette_jump: Option<f64>,
    ) -> Vec<u8> {
        let mut decided = Marks::default();
        decided.clear(edges.len());
        let near = NearEdges {
            depth,
            radius,
            max_depth,
            silhouette_jump,
            decided: &decided,
        };
        (0..edges.len())
            .map(|i| {
                if edges[i] != 0 && near.keeps(i) {
                    255
                } else {
                    0
                }
            })
            .collect()
    }

    #[test]
    fn noisy_foreground_depth_is_not_pulled_towards_the_camera() {
        // A face at 700 units with +-4 units of alternating noise, a background at 1500 beside it.
        let (w, h) = (9, 9);
        let data: Vec<u16> = (0..w * h)
            .map(|i| {
                let (u, v) = (i % w, i / w);
                if u >= 6 {
                    1500
                } else if (u + v) % 2 == 0 {
                    696
                } else {
                    704
                }
            })
            .collect();
        let map = DepthMap {
            width: w,
            height: h,
            data: &data,
        };
        let d = map.foreground_depth(5, 4, 3, &mut Vec::new()).unwrap();
        assert!(
            (696..=704).contains(&d) && d != 696,
            "{d}: the nearest sample, not the surface"
        );
    }

    #[test]
    fn background_side_pixels_take_the_foreground_depth() {
        let data = step_depth();
        let map = DepthMap {
            width: W,
            height: H,
            data: &data,
        };
        // Two rows below the boundary, on the background: the window reaches the foreground.
        assert_eq!(map.foreground_depth(10, 16, 3, &mut Vec::new()), Some(500));
        // Too far for the window: background depth.
        assert_eq!(map.foreground_depth(10, 19, 3, &mut Vec::new()), Some(900));
        let out = deproject_polyline(&[[10, 16]], &map, 3, 0.001, pinhole);
        assert_eq!(out.dropped, 0);
        let p = out.points[0];
        assert!((p.z - 0.5).abs() < 1e-12);
        assert!((p.x - (10.0 - 20.0) / 100.0 * 0.5).abs() < 1e-12);
        assert!((p.y - (16.0 - 15.0) / 100.0 * 0.5).abs() < 1e-12);
    }

    #[test]
    fn hole_at_the_edge_takes_nearby_foreground_depth() {
        let mut data = step_depth();
        // A 3x3 hole centred on (20, 14), the foreground side of the boundary.
        for v in 13..=15 {
            for u in 19..=21 {
                data[v * W + u] = 0;
            }
        }
        let map = DepthMap {
            width: W,
            height: H,
            data: &data,
        };
        assert_eq!(map.foreground_depth(20, 14, 0, &mut Vec::new()), None);
        assert_eq!(map.foreground_depth(20, 14, 3, &mut Vec::new()), Some(500));
        let out = deproject_polyline(&[[20, 14]], &map, 3, 0.001, pinhole);
        assert_eq!(out.pixels, vec![[20, 14]]);
        assert!((out.points[0].z - 0.5).abs() < 1e-12);
    }

    #[test]
    fn far_edges_are_removed_and_near_ones_kept() {
        // Left half at 500 units, right half at 3000 units; edges in both halves and at a hole.
        let (w, h) = (20, 4);
        let mut data = vec![500u16; w * h];
        for v in 0..h {
            for u in 10..w {
                data[v * w + u] = 3000;
            }
        }
        data[w + 2] = 0;
        for v in 0..h {
            data[v * w + 7] = 0; // a column with no depth at all
        }
        let depth = DepthMap {
            width: w,
            height: h,
            data: &data,
        };
        let mut edges = vec![0u8; w * h];
        for i in [w + 2, w + 5, w + 7, w + 15, 2 * w + 18] {
            edges[i] = 255;
        }
        let near = near_edges(&edges, &depth, 1, 1500, None);
        assert_eq!(near[w + 2], 255, "a hole next to near depth is kept");
        assert_eq!(near[w + 5], 255);
        assert_eq!(near[w + 7], 255, "a pixel with no depth around it is kept");
        assert_eq!(near[w + 15], 0);
        assert_eq!(near[2 * w + 18], 0);
        assert_eq!(near.iter().filter(|&&e| e != 0).count(), 3);
    }

    #[test]
    fn all_zero_window_drops_the_pixel() {
        let mut data = step_depth();
        for v in 0..10 {
            for u in 0..10 {
                data[v * W + u] = 0;
            }
        }
        let map = DepthMap {
            width: W,
            height: H,
            data: &data,
        };
        // (3, 3) with radius 3 sees only the hole; (8, 3) reaches u = 10.
        let out = deproject_polyline(&[[3, 3], [8, 3], [0, 0]], &map, 3, 0.001, pinhole);
        assert_eq!(out.dropped, 2);
        assert_eq!(out.pixels, vec![[8, 3]]);
        assert_eq!(out.points.len(), 1);
    }

    #[test]
    fn window_is_clipped_at_the_image_corner() {
        let data = step_depth();
        let map = DepthMap {
            width: W,
            height: H,
            data: &data,
        };
        assert_eq!(
            map.foreground_depth(W - 1, H - 1, 5, &mut Vec::new()),
            Some(900)
        );
        assert_eq!(map.foreground_depth(0, 0, 100, &mut Vec::new()), Some(500));
    }

    #[test]
    fn occluding_boundaries_mark_the_near_side_of_a_jump() {
        // Near face (500) on the left, far wall (1500) on the right, a hole in the far part.
        let (w, h) = (6, 2);
        let data = vec![
            500, 500, 500, 1500, 0, 1500, 500, 500, 500, 1500, 1500, 1500,
        ];
        let depth = DepthMap {
            width: w,
            height: h,
            data: &data,
        };
        let mut edges = vec![0u8; w * h];
        let mut decided = Marks::default();
        decided.clear(w * h);
        add_occluding_boundaries(&mut edges, &decided, &depth, 0.1, 1000);
        let marked: Vec<usize> = (0..w * h).filter(|&i| edges[i] != 0).collect();
        assert_eq!(
            marked,
            vec![2, w + 2],
            "only the near pixel next to the jump"
        );
        let kept: Vec<usize> = (0..w * h).filter(|&i| decided.get(i) == KEPT).collect();
        assert_eq!(kept, marked, "and they are kept whatever their window");
        // Beyond max_depth nothing counts as a workpiece boundary.
        let mut edges = vec![0u8; w * h];
        add_occluding_boundaries(&mut edges, &decided, &depth, 0.1, 400);
        assert!(edges.iter().all(|&e| e == 0));
    }

    #[test]
    fn silhouette_keeps_jumps_and_holes_but_not_creases() {
        // Columns 0..10 at 500 rising to 540 across 10..20 (a crease at u = 10), then a jump
        // to 2000 at u = 20, and a hole at u = 30..32.
        let (w, h) = (40, 5);
        let data: Vec<u16> = (0..w * h)
            .map(|i| match i % w {
                u if u < 10 => 500,
                u if u < 20 => 500 + 4 * (u as u16 - 10),
                u if (30..32).contains(&u) => 0,
                _ => 2000,
            })
            .collect();
        let depth = DepthMap {
            width: w,
            height: h,
            data: &data,
        };
        let mut edges = vec![0u8; w * h];
        for u in [10, 19, 20, 30] {
            edges[2 * w + u] = 255;
        }
        let near = near_edges(&edges, &depth, 2, 5000, Some(0.1));
        assert_eq!(near[2 * w + 10], 0, "crease");
        assert_eq!(near[2 * w + 19], 255, "near side of the jump");
        assert_eq!(near[2 * w + 20], 255, "far side of the jump");
        assert_eq!(near[2 * w + 30], 255, "next to a hole");
        assert_eq!(near_edges(&edges, &depth, 2, 5000, None), edges);
    }
}
