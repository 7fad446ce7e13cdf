//! A borrowed colour + depth frame.

use crate::DetectError;
use edgetrace_optics::Intrinsics;

/// One RGB-D frame, borrowed. Colour and depth must be pixel-aligned and the same size.
#[derive(Debug, Clone, Copy)]
pub struct ImageView<'a> {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Row-major RGB8, `width * height * 3` bytes.
    pub color_rgb: &'a [u8],
    /// Row-major depth in sensor units (0 = no data), `width * height` values.
    pub depth: &'a [u16],
    /// Metres per depth unit (0.001 on a D400).
    pub depth_scale_m: f64,
}

impl ImageView<'_> {
    /// [`Self::validate`], and that `intrinsics` are valid and for a frame of this size.
    pub fn validate_with(&self, intrinsics: &Intrinsics) -> Result<(), DetectError> {
        self.validate()?;
        if (intrinsics.width, intrinsics.height) != (self.width, self.height) {
            return Err(DetectError::BadFrame(format!(
                "frame is {}x{} but the intrinsics are for {}x{}",
                self.width, self.height, intrinsics.width, intrinsics.height
            )));
        }
        intrinsics
            .validate()
            .map_err(|e| DetectError::BadFrame(format!("invalid intrinsics: {e}")))
    }

    /// Checks sizes, buffer lengths and the depth scale; the error names what is wrong.
    pub fn validate(&self) -> Result<(), DetectError> {
        let bad = |msg: String| Err(DetectError::BadFrame(msg));
        if self.width == 0 || self.height == 0 {
            return bad(format!(
                "empty frame: size is {}x{}",
                self.width, self.height
            ));
        }
        if i32::try_from(self.width).is_err() || i32::try_from(self.height).is_err() {
            return bad(format!(
                "frame size {}x{} is too large",
                self.width, self.height
            ));
        }
        let pixels = self.width as usize * self.height as usize;
        if self.color_rgb.len() != pixels * 3 {
            return bad(format!(
                "colour buffer has {} bytes, expected {} ({}x{}x3 RGB8)",
                self.color_rgb.len(),
                pixels * 3,
                self.width,
                self.height
            ));
        }
        if self.depth.len() != pixels {
            return bad(format!(
                "depth buffer has {} values, expected {} ({}x{})",
                self.depth.len(),
                pixels,
                self.width,
                self.height
            ));
        }
        if !(self.depth_scale_m.is_finite() && self.depth_scale_m > 0.0) {
            return bad(format!(
                "depth_scale_m {} must be positive and finite",
                self.depth_scale_m
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn msg(view: ImageView) -> String {
        match view.validate() {
            Err(DetectError::BadFrame(m)) => m,
            other => panic!("expected BadFrame, got {other:?}"),
        }
    }

    #[test]
    fn validation_names_the_problem() {
        let color = vec![0u8; 4 * 3 * 3];
        let depth = vec![0u16; 4 * 3];
        let ok = ImageView {
            width: 4,
            height: 3,
            color_rgb: &color,
            depth: &depth,
            depth_scale_m: 0.001,
        };
        ok.validate().unwrap();
        assert!(msg(ImageView { width: 0, ..ok }).contains("empty"));
        assert!(
            msg(ImageView {
                color_rgb: &color[1..],
                ..ok
            })
            .contains("colour buffer has 35 bytes, expected 36")
        );
        assert!(
            msg(ImageView {
                depth: &depth[..11],
                ..ok
            })
            .contains("depth buffer has 11 values, expected 12")
        );
        assert!(
            msg(ImageView {
                depth_scale_m: 0.0,
                ..ok
            })
            .contains("depth_scale_m")
        );
        assert!(
            msg(ImageView {
                depth_scale_m: f64::NAN,
                ..ok
            })
            .contains("depth_scale_m")
        );
    }
}
