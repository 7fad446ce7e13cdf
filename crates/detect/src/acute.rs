//! Acute-edge detection on one RGB-D frame: auto-Canny, edge following, deprojection.

use std::cell::RefCell;

use edgetrace_optics::Intrinsics;
use nalgebra::Point3;

use crate::canny::{AutoCanny, CannyEdges};
use crate::depth::{DepthMap, NearEdges, add_occluding_boundaries, deproject_polyline};
use crate::marks::Marks;
use crate::trace::{EdgeMap, trace_acute};
use crate::{DetectError, DetectorConfig, ImageView};

/// One traced acute edge.
#[derive(Debug, Clone, PartialEq)]
pub struct AcuteEdge {
    /// Ordered polyline (u, v), left to right along the edge; only pixels that got a depth.
    pub pixels: Vec<[u32; 2]>,
    /// The deprojected `pixels`, same length, camera optical frame, metres.
    pub points_camera: Vec<Point3<f64>>,
    /// Traced edge pixels with no valid depth in the hole window (not in `pixels`).
    pub dropped_pixels: usize,
    /// The traced edge's first pixel is within `border_margin_px` of the image border: the
    /// edge continues beyond the view.
    pub starts_at_border: bool,
    /// The traced edge's last pixel is within `border_margin_px` of the image border.
    pub ends_at_border: bool,
    /// The (lower, upper) Canny thresholds used.
    pub canny_thresholds: (f64, f64),
}

/// Finds the acute edge in `image` with this thread's [`AcuteDetector`] (see
/// [`AcuteDetector::detect`]).
pub fn detect_acute(
    image: &ImageView,
    intrinsics: &Intrinsics,
    cfg: &DetectorConfig,
) -> Result<AcuteEdge, DetectError> {
    thread_local! {
        static DETECTOR: RefCell<AcuteDetector> = RefCell::new(AcuteDetector::default());
    }
    DETECTOR.with(|detector| detector.borrow_mut().detect(image, intrinsics, cfg))
}

/// The acute-edge detector with its buffers, reused from frame to frame: a steady stream of
/// same-sized frames allocates no image memory after the first and clears none of it.
#[derive(Default)]
pub struct AcuteDetector {
    canny: AutoCanny,
    /// Edge following's visited pixels.
    visited: Marks,
    /// The depth filter's decisions.
    decided: Marks,
    /// Canny's edges and the occluding boundaries (with `silhouette_only`).
    with_boundaries: Vec<u8>,
}

impl AcuteDetector {
    /// Finds the acute edge in `image`: the edge starting at the left-most Canny edge pixel
    /// within `cfg.max_depth_m` (and, with `cfg.silhouette_only`, near an occluding depth
    /// boundary, so that a crease between two visible faces is not taken for the outline),
    /// followed to a sharp corner or its end, each pixel deprojected with the
    /// nearest-to-camera valid depth within `cfg.hole_window`.
    ///
    /// Errors: [`DetectError::BadFrame`] / [`DetectError::BadConfig`] for unusable input,
    /// [`DetectError::NoEdge`] when no traced edge has `cfg.min_edge_pixels` pixels or none of
    /// its pixels has depth.
    pub fn detect(
        &mut self,
        image: &ImageView,
        intrinsics: &Intrinsics,
        cfg: &DetectorConfig,
    ) -> Result<AcuteEdge, DetectError> {
        cfg.validate()?;
        image.validate_with(intrinsics)?;
        let (width, height) = (image.width as usize, image.height as usize);
        let depth = DepthMap {
            width,
            height,
            data: image.depth,
        };
        let max_depth = (cfg.max_depth_m / image.depth_scale_m).min(u16::MAX as f64) as u16;
        let CannyEdges {
            edges,
            thresholds: canny_thresholds,
        } = self.canny.detect(image, cfg)?;
        let silhouette = cfg.silhouette_only.then_some(cfg.silhouette_jump_frac);
        self.decided.clear(width * height);
        // With silhouettes, the occluding boundaries are edges too (on a copy of Canny's map).
        let data = match silhouette {
            Some(frac) => {
                self.with_boundaries.clear();
                self.with_boundaries.extend_from_slice(edges);
                add_occluding_boundaries(
                    &mut self.with_boundaries,
                    &self.decided,
                    &depth,
                    frac,
                    max_depth,
                );
                &self.with_boundaries[..]
            }
            None => edges,
        };
        let near = NearEdges {
            depth: &depth,
            radius: cfg.hole_window as usize,
            max_depth,
            silhouette_jump: silhouette,
            decided: &self.decided,
        };
        let map = EdgeMap {
            width,
            height,
            data,
            keep: &|i| near.keeps(i),
            start: &|i| near.keeps_with_depth(i),
        };
        let traced = trace_acute(
            &map,
            &mut self.visited,
            cfg.corner_angle_deg,
            cfg.min_edge_pixels,
        )
        .ok_or(DetectError::NoEdge)?;
        let at_border = |p: &[u32; 2]| {
            let m = cfg.border_margin_px as u64;
            let (u, v) = (p[0] as u64, p[1] as u64);
            u <= m || v <= m || u + m + 1 >= width as u64 || v + m + 1 >= height as u64
        };
        // An edge whose end meets a band without depth that reaches the image's side (the
        // D435's invalid left border) runs on out of sight, as at the border itself.
        let radius = cfg.hole_window as usize;
        let blind_to_side = |p: &[u32; 2], leftwards: bool| {
            let (u, v) = (p[0] as usize, p[1] as usize);
            let row = &image.depth[v * width..(v + 1) * width];
            let band = if leftwards {
                &row[..u.saturating_sub(radius)]
            } else {
                &row[(u + radius + 1).min(width)..]
            };
            !band.is_empty() && band.iter().all(|d| *d == 0)
        };
        let starts_at_border = traced
            .first()
            .is_some_and(|p| at_border(p) || blind_to_side(p, true));
        let ends_at_border = traced
            .last()
            .is_some_and(|p| at_border(p) || blind_to_side(p, false));
        let out = deproject_polyline(
            &traced,
            &depth,
            cfg.hole_window as usize,
            image.depth_scale_m,
            |pixel, depth_m| intrinsics.deproject(pixel, depth_m),
        );
        if out.pixels.is_empty() {
            return Err(DetectError::NoEdge);
        }
        Ok(AcuteEdge {
            pixels: out.pixels,
            points_camera: out.points,
            dropped_pixels: out.dropped,
            starts_at_border,
            ends_at_border,
            canny_thresholds,
        })
    }
}
