//! One frame to one observation: the method the trace asked for finds the edge in an
//! `RgbdFrame`, and its pixels, camera-frame points, base-frame points and base-frame surface
//! normals go into an `EdgeObservation`, or the reason there is none into its `error`. What
//! the detector service publishes, and what `edgetrace replay` and `edgetrace detect` run.

use std::time::Instant;

use edgetrace_optics::Intrinsics;
use edgetrace_proto::v1::{EdgeObservation, Pixel, RgbdFrame};
use edgetrace_proto::{isometry_from_pose, vec3_from_point};
use nalgebra::{Isometry3, Point3};

use crate::depth::DepthMap;
use crate::normals::{NormalCache, surface_normals};
use crate::{DetectError, DetectorSection, ImageView, detect_acute, detect_obtuse};

/// Which edge the detector looks for: the trace mode of the wire.
pub use edgetrace_proto::v1::TraceMode as Method;

/// Why a frame gave no edge; its text is the observation's `error`.
#[derive(Debug, thiserror::Error)]
pub enum ObserveError {
    /// The frame's `t_base_camera` is missing or not a rigid pose.
    #[error("frame has no valid camera pose")]
    NoCameraPose,
    /// Depth is packed as little-endian `u16`s, so an odd byte count is a broken frame.
    #[error("depth has an odd byte count {0}")]
    OddDepthBytes(usize),
    /// Neither acute nor obtuse was asked for.
    #[error("no trace mode given")]
    NoMode,
    /// The method found no edge in the frame (or could not run on it).
    #[error(transparent)]
    Detect(#[from] DetectError),
}

/// Runs the detector's `method` on one frame and maps the edge into the base frame; `normals`
/// keeps the surface planes of the frames before (one cache for one camera's frames in order).
pub fn observe(
    frame: &RgbdFrame,
    intrinsics: &Intrinsics,
    config: &DetectorSection,
    method: Method,
    normals: &mut NormalCache,
) -> EdgeObservation {
    let started = Instant::now();
    let mut observation = EdgeObservation {
        header: frame.header.clone(),
        method: method as i32,
        t_base_camera: frame.t_base_camera,
        ..Default::default()
    };
    if let Err(e) = find_edge(frame, intrinsics, config, method, normals, &mut observation) {
        observation.error = e.to_string();
    }
    observation.detect_seconds = started.elapsed().as_secs_f64();
    observation
}

/// An edge as either method finds it, in the wire's pixels.
struct Found {
    pixels: Vec<Pixel>,
    points_camera: Vec<Point3<f64>>,
    starts_at_border: bool,
    ends_at_border: bool,
    dropped_pixels: usize,
}

/// The body of [`observe`]: fills `observation` with the edge found in `frame`.
fn find_edge(
    frame: &RgbdFrame,
    intrinsics: &Intrinsics,
    config: &DetectorSection,
    method: Method,
    normals: &mut NormalCache,
    observation: &mut EdgeObservation,
) -> Result<(), ObserveError> {
    let t_base_camera: Isometry3<f64> = frame
        .t_base_camera
        .as_ref()
        .and_then(isometry_from_pose)
        .ok_or(ObserveError::NoCameraPose)?;
    if !frame.depth_u16le.len().is_multiple_of(2) {
        return Err(ObserveError::OddDepthBytes(frame.depth_u16le.len()));
    }
    let depth = edgetrace_proto::depth_view(&frame.depth_u16le);
    let image = ImageView {
        width: frame.width,
        height: frame.height,
        color_rgb: &frame.color_rgb8,
        depth: &depth,
        depth_scale_m: frame.depth_scale_m,
    };
    let found = detect(&image, intrinsics, config, method)?;
    let edge_pixels: Vec<[u32; 2]> = found.pixels.iter().map(|p| [p.u, p.v]).collect();
    let depth_map = DepthMap {
        width: image.width as usize,
        height: image.height as usize,
        data: image.depth,
    };
    let surface = surface_normals(
        &edge_pixels,
        &found.points_camera,
        &depth_map,
        image.depth_scale_m,
        |pixel, depth_m| intrinsics.deproject(pixel, depth_m),
        &t_base_camera,
        normals,
    );
    observation.normals_base = surface
        .unwrap_or_default()
        .iter()
        .map(|n| vec3_from_point(&Point3::from(t_base_camera.rotation * n)))
        .collect();
    observation.points_camera = found.points_camera.iter().map(vec3_from_point).collect();
    observation.points_base = found
        .points_camera
        .iter()
        .map(|p| vec3_from_point(&(t_base_camera * p)))
        .collect();
    observation.pixels = found.pixels;
    observation.starts_at_border = found.starts_at_border;
    observation.ends_at_border = found.ends_at_border;
    observation.dropped_pixels = found.dropped_pixels as u32;
    Ok(())
}

/// The edge `method` finds in `image`; the obtuse method's sub-pixel columns rounded to pixels.
fn detect(
    image: &ImageView<'_>,
    intrinsics: &Intrinsics,
    config: &DetectorSection,
    method: Method,
) -> Result<Found, ObserveError> {
    match method {
        Method::Acute => {
            let edge = detect_acute(image, intrinsics, &config.acute)?;
            Ok(Found {
                pixels: edge.pixels.iter().map(|&[u, v]| Pixel { u, v }).collect(),
                points_camera: edge.points_camera,
                starts_at_border: edge.starts_at_border,
                ends_at_border: edge.ends_at_border,
                dropped_pixels: edge.dropped_pixels,
            })
        }
        Method::Obtuse => {
            let edge = detect_obtuse(image, intrinsics, &config.obtuse)?;
            Ok(Found {
                pixels: edge
                    .pixels
                    .iter()
                    .map(|&[u, v]| Pixel {
                        u: u.round() as u32,
                        v: v.round() as u32,
                    })
                    .collect(),
                points_camera: edge.points_camera,
                starts_at_border: edge.starts_at_border,
                ends_at_border: edge.ends_at_border,
                dropped_pixels: 0,
            })
        }
        Method::Unspecified => Err(ObserveError::NoMode),
    }
}
