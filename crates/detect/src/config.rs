//! Detector tuning parameters.

use serde::Deserialize;

use crate::{DetectError, ObtuseConfig};

/// Parameters of [`crate::detect_acute`]. Missing fields deserialize to the defaults.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default)]
pub struct DetectorConfig {
    /// Auto-Canny sigma: thresholds are (1 ± sigma) · median grey value.
    pub canny_sigma: f64,
    /// Gaussian blur kernel size before Canny: odd and positive, or 0 for no blur.
    pub blur_kernel: i32,
    /// Radius (px, square window) searched for the nearest-to-camera valid depth of a pixel.
    pub hole_window: u32,
    /// A turn sharper than this (degrees, over 8 px windows) ends the traced edge at a corner.
    pub corner_angle_deg: f64,
    /// Traced polylines shorter than this are rejected.
    pub min_edge_pixels: usize,
    /// A polyline end within this many pixels of the image border is flagged as "at border".
    pub border_margin_px: u32,
    /// Edge pixels whose foreground depth is beyond this (metres) are not the workpiece's:
    /// background edges such as a far wall meeting the floor are ignored. Also the depth range
    /// where a D435 is accurate enough to trace by.
    pub max_depth_m: f64,
    /// Keep only edge pixels near an occluding depth boundary: within `hole_window` of them the
    /// farthest valid depth exceeds the nearest by more than `silhouette_jump_frac` of it (or
    /// the window mixes valid depth and holes, which silhouettes often cast). The workpiece's
    /// outline has such a jump; a crease between two of its visible faces does not. The
    /// occluding boundaries themselves are added as edges too, so an outline is found even
    /// where its colour matches the background. Off by default: it needs depth aligned to
    /// colour (the real office recording's is not).
    pub silhouette_only: bool,
    /// Relative depth jump that makes an occluding boundary (see `silhouette_only`).
    pub silhouette_jump_frac: f64,
}

impl Default for DetectorConfig {
    fn default() -> Self {
        Self {
            canny_sigma: 0.33,
            blur_kernel: 3,
            hole_window: 3,
            corner_angle_deg: 55.0,
            min_edge_pixels: 30,
            border_margin_px: 3,
            max_depth_m: 1.5,
            silhouette_only: false,
            silhouette_jump_frac: 0.1,
        }
    }
}

impl DetectorConfig {
    /// Checks every field's range.
    pub fn validate(&self) -> Result<(), DetectError> {
        let bad = |msg: String| Err(DetectError::BadConfig(msg));
        if !(self.canny_sigma.is_finite() && (0.0..=1.0).contains(&self.canny_sigma)) {
            return bad(format!("canny_sigma {} is not in [0, 1]", self.canny_sigma));
        }
        if self.blur_kernel < 0 || (self.blur_kernel > 0 && self.blur_kernel % 2 == 0) {
            return bad(format!(
                "blur_kernel {} must be 0 (no blur) or odd and positive",
                self.blur_kernel
            ));
        }
        if !(self.corner_angle_deg > 0.0 && self.corner_angle_deg <= 180.0) {
            return bad(format!(
                "corner_angle_deg {} is not in (0, 180]",
                self.corner_angle_deg
            ));
        }
        if !(self.max_depth_m.is_finite() && self.max_depth_m > 0.0) {
            return bad(format!("max_depth_m {} must be > 0", self.max_depth_m));
        }
        if !(self.silhouette_jump_frac.is_finite() && self.silhouette_jump_frac > 0.0) {
            return bad(format!(
                "silhouette_jump_frac {} must be > 0",
                self.silhouette_jump_frac
            ));
        }
        if self.min_edge_pixels == 0 {
            return bad("min_edge_pixels must be at least 1".to_string());
        }
        Ok(())
    }
}

/// The cell file's `[detector]` section: the acute method's parameters, and the obtuse
/// method's under `[detector.obtuse]`.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(default)]
pub struct DetectorSection {
    #[serde(flatten)]
    pub acute: DetectorConfig,
    pub obtuse: ObtuseConfig,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_valid() {
        DetectorConfig::default().validate().unwrap();
    }

    #[test]
    fn missing_fields_take_defaults() {
        let cfg: DetectorConfig =
            serde_json::from_str(r#"{"canny_sigma": 0.5, "hole_window": 5}"#).unwrap();
        assert_eq!(
            cfg,
            DetectorConfig {
                canny_sigma: 0.5,
                hole_window: 5,
                ..Default::default()
            }
        );
    }

    #[test]
    fn bad_values_are_named() {
        let cases = [
            (
                DetectorConfig {
                    blur_kernel: 4,
                    ..Default::default()
                },
                "blur_kernel",
            ),
            (
                DetectorConfig {
                    canny_sigma: -0.1,
                    ..Default::default()
                },
                "canny_sigma",
            ),
            (
                DetectorConfig {
                    corner_angle_deg: 0.0,
                    ..Default::default()
                },
                "corner_angle_deg",
            ),
            (
                DetectorConfig {
                    min_edge_pixels: 0,
                    ..Default::default()
                },
                "min_edge_pixels",
            ),
            (
                DetectorConfig {
                    silhouette_jump_frac: 0.0,
                    ..Default::default()
                },
                "silhouette_jump_frac",
            ),
        ];
        for (cfg, field) in cases {
            let msg = cfg.validate().unwrap_err().to_string();
            assert!(msg.contains(field), "{msg}");
        }
    }
}
