//! Edge detection for edgetrace (Clift et al. 2022, sections 2.3.1 and 2.3.2).
//!
//! Acute edges:
//! A colour + depth frame goes through auto-thresholded Canny ([`canny`]: OpenCV's method in
//! our own integer code, grey and blur fused in one pass), the edge is followed from the
//! left-most edge pixel into an ordered polyline (skipping a workpiece's vertical side,
//! stopping at a sharp corner), and every polyline pixel is deprojected with the
//! nearest-to-camera valid depth around it into a 3D point in the camera optical frame.
//! Optionally only edge pixels at occluding depth boundaries are kept, so the outline wins
//! over creases between faces.
//!
//! Obtuse edges ([`obtuse`]): where a robustly fitted flat face starts to curve, located per
//! column by a hinged-quadratic fit and smoothed across columns.
//!
//! Beside each edge point, the surface normal of the dominant face next to it ([`normals`]).
//!
//! One frame to one `EdgeObservation` ([`observe`]): the edge of the method asked for, mapped
//! into the base frame, with its normals; the camera's wire intrinsics checked
//! ([`intrinsics_from_info`]).
//!
//! Everything here is a pure function on image buffers and messages (the detectors' structs
//! only keep buffers from frame to frame); the bus loop is the detector service's
//! (`services/detector`).

pub mod acute;
mod camera_info;
pub mod canny;
pub mod config;
mod depth;
pub mod error;
pub mod frame;
mod hinge;
mod marks;
mod normals;
mod observe;
pub mod obtuse;
mod plane;
mod smooth;
mod trace;

pub use acute::{AcuteDetector, AcuteEdge, detect_acute};
pub use camera_info::{CameraInfoError, intrinsics_from_info};
pub use canny::{AutoCanny, CannyEdges, auto_canny_thresholds, set_opencv_threads};
pub use config::{DetectorConfig, DetectorSection};
/// The camera model the detectors take, from edgetrace-optics.
pub use edgetrace_optics::Intrinsics;
pub use error::DetectError;
pub use frame::ImageView;
pub use normals::NormalCache;
pub use observe::{Method, ObserveError, observe};
pub use obtuse::{ObtuseConfig, ObtuseEdge, detect_obtuse};
