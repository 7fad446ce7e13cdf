//! A trace's estimate of its own error, from what the cell can see (a real cell has no ground
//! truth), two terms in quadrature:
//! - how far apart its views of the same stretch of edge were (the edge maps' agreement), of
//!   which the traced edge keeps the share 1/√views that averaging leaves;
//! - what the hand-eye calibration in use leaves: its residual on record (the board's pose
//!   spread across the views, which the arm's kinematic errors and the camera's own make) times
//!   [`CALIBRATION_FACTOR`]. The residual is a spread over views; the error the calibration
//!   hands every view alike is larger, and a view cannot see it.
//!
//! The warnings say what the user should check: a hand-eye in use that is not the one
//! calibrated (the file edited since), or no calibration on record. A camera knocked on its
//! mount after calibration is not seen: the views' poses turn too little along an edge (a few
//! degrees) for a shifted camera to make them disagree.
//! Pure logic.

use edgetrace_cell::{HandEyeCalibration, Transform};
use edgetrace_planning::edge_map::{EdgeMap, ViewAgreement};
use edgetrace_proto::v1::Uncertainty;
use nalgebra::Isometry3;

/// The hand-eye in use this far from the one on record (translation, mm, or rotation, °) is
/// an edited calibration: the file's two keys are written together by `calibrate --write`.
pub const EDITED_MM: f64 = 0.5;
pub const EDITED_DEG: f64 = 0.2;
/// The calibration's share of the error, per mm of its residual: fitted on five realistic
/// cells (`edgetrace demo --realistic --seed 1..5`: the hand-eye's true error was 2.0–3.6 times
/// its residual) and checked on five more (docs/calibration.md, "How sure a job is").
pub const CALIBRATION_FACTOR: f64 = 2.2;

/// The hand-eye the cell traces with, and the calibration on record.
#[derive(Debug, Clone, Copy)]
pub struct HandEye {
    pub in_use: Isometry3<f64>,
    pub calibrated: Option<HandEyeCalibration>,
}

impl HandEye {
    pub fn new(in_use: &Transform, calibrated: Option<HandEyeCalibration>) -> Self {
        Self {
            in_use: in_use.isometry(),
            calibrated,
        }
    }
}

/// What a trace saw of the edge, over every edge map it built (one per base pose).
#[derive(Debug, Clone, Copy, Default)]
pub struct Seen {
    agreement: ViewAgreement,
    /// The maps' vertices and the sum of their weights (views fused into each, capped).
    vertices: usize,
    weights: f64,
}

impl Seen {
    /// Counts in a map the trace is done with (a base move starts a new one; the last at the end).
    pub fn fold(&mut self, map: &EdgeMap) {
        self.agreement.merge(map.agreement());
        self.vertices += map.points().len();
        self.weights += map.vertex_views();
    }

    fn mean_views(&self) -> f64 {
        if self.vertices == 0 {
            1.0
        } else {
            self.weights / self.vertices as f64
        }
    }
}

/// The trace's estimate of its own error and what to check.
pub fn estimate(seen: &Seen, hand_eye: &HandEye) -> Uncertainty {
    let mut warnings = Vec::new();
    let view_rms_mm = seen.agreement.view_rms_m().map(|m| m * 1e3);
    let mean_views = seen.mean_views();
    let views_term_mm = view_rms_mm.map_or(0.0, |v| v / mean_views.sqrt());
    let calibration_mm = match &hand_eye.calibrated {
        None => {
            warnings.push(
                "no hand-eye calibration on record ([robot] calibrated_hand_eye): the estimate \
                 counts only how far apart the views were; run `edgetrace calibrate --write`"
                    .to_string(),
            );
            None
        }
        Some(record) => {
            let calibrated = record.transform().isometry();
            let mm =
                (hand_eye.in_use.translation.vector - calibrated.translation.vector).norm() * 1e3;
            let deg = hand_eye
                .in_use
                .rotation
                .angle_to(&calibrated.rotation)
                .to_degrees();
            if mm > EDITED_MM || deg > EDITED_DEG {
                warnings.push(format!(
                    "the hand-eye in use ([robot] t_flange_camera) is {mm:.2} mm and {deg:.2}° \
                     from the one calibrated ([robot] calibrated_hand_eye): the estimate holds \
                     for the calibrated one only; run `edgetrace calibrate --write` again"
                ));
            }
            Some(record.residual_mm * CALIBRATION_FACTOR)
        }
    };
    let estimated_rms_mm = (views_term_mm.powi(2) + calibration_mm.unwrap_or(0.0).powi(2)).sqrt();
    Uncertainty {
        estimated_rms_mm,
        view_rms_mm,
        mean_views,
        views_term_mm,
        calibration_mm,
        warnings,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use edgetrace_planning::edge_map::SurfaceNormals;
    use nalgebra::Point3;

    const IN_USE: Transform = Transform {
        xyz: [0.05, 0.0, 0.02],
        rpy: [0.0, 0.0, -std::f64::consts::FRAC_PI_2],
    };

    fn record(xyz: [f64; 3], residual_mm: f64) -> HandEyeCalibration {
        HandEyeCalibration {
            xyz,
            rpy: IN_USE.rpy,
            residual_mm,
            residual_deg: 0.05,
            views: 12,
        }
    }

    /// An edge seen `views` times, each view off across it by `offset(k)` metres.
    fn seen(views: usize, offset: impl Fn(usize) -> f64) -> Seen {
        let view = |k: usize| -> Vec<Point3<f64>> {
            (0..=100)
                .map(|i| Point3::new(0.5 + offset(k), 0.1 - 0.002 * i as f64, 0.2))
                .collect()
        };
        let mut map = EdgeMap::new(&view(0), &SurfaceNormals::default(), 0.005);
        for k in 1..views {
            map.fuse(&view(k), &SurfaceNormals::default());
        }
        let mut seen = Seen::default();
        seen.fold(&map);
        seen
    }

    #[test]
    fn agreeing_views_and_a_calibration_on_record_give_its_residual_and_no_warning() {
        let u = estimate(
            &seen(4, |_| 0.0),
            &HandEye::new(&IN_USE, Some(record(IN_USE.xyz, 0.4))),
        );
        let calibration = 0.4 * CALIBRATION_FACTOR;
        assert!((u.estimated_rms_mm - calibration).abs() < 1e-9, "{u:?}");
        assert_eq!(u.calibration_mm, Some(calibration));
        assert!(u.view_rms_mm.unwrap() < 1e-9);
        assert!(u.mean_views > 3.0, "{u:?}");
        assert!(u.warnings.is_empty(), "{:?}", u.warnings);
    }

    #[test]
    fn views_apart_add_their_share_in_quadrature() {
        let hand_eye = HandEye::new(&IN_USE, Some(record(IN_USE.xyz, 0.3)));
        // Views alternately 0.4 mm either side of the edge: one view is about 0.45 mm off the
        // mean of those before it.
        let apart = estimate(
            &seen(4, |k| if k % 2 == 0 { 4e-4 } else { -4e-4 }),
            &hand_eye,
        );
        let view = apart.view_rms_mm.unwrap();
        assert!((0.35..0.55).contains(&view), "{apart:?}");
        assert!((apart.views_term_mm - view / apart.mean_views.sqrt()).abs() < 1e-9);
        let calibration = 0.3 * CALIBRATION_FACTOR;
        let expected = (apart.views_term_mm.powi(2) + calibration.powi(2)).sqrt();
        assert!(
            (apart.estimated_rms_mm - expected).abs() < 1e-9,
            "{apart:?}"
        );
        assert!(apart.warnings.is_empty(), "{:?}", apart.warnings);
    }

    #[test]
    fn an_edited_hand_eye_and_a_missing_record_are_warned_of() {
        let edited = estimate(
            &seen(3, |_| 0.0),
            &HandEye::new(&IN_USE, Some(record([0.053, 0.0, 0.02], 0.3))),
        );
        assert_eq!(edited.warnings.len(), 1, "{:?}", edited.warnings);
        assert!(
            edited.warnings[0].contains("3.00 mm"),
            "{:?}",
            edited.warnings
        );
        let none = estimate(&seen(3, |_| 0.0), &HandEye::new(&IN_USE, None));
        assert_eq!(none.calibration_mm, None);
        assert_eq!(none.warnings.len(), 1);
        assert!(none.warnings[0].contains("no hand-eye calibration on record"));
    }
}
