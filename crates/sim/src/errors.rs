//! The simulated cell's true world where it differs from what the cell believes: the hand-eye,
//! the colour intrinsics, the depth scale and a smooth depth error over the image, the arm's
//! joint zeros and link lengths, the camera's latency from exposure to arrival and the arm
//! driver's stamping delay. [`ErrorSettings::draw`] draws one such world from a seed, within
//! [`ErrorBounds`], reproducibly; each [`ErrorSource`] can be left out alone, so an error budget
//! can measure each source on its own. The `[sim.errors]` section of a cell file is
//! [`SimSection`]; the simulated services read it and draw the same world from it.
//!
//! Pure logic: nothing here renders, moves or stamps anything; the simulated camera and arm
//! apply the drawn world.

use edgetrace_optics::Intrinsics;
use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// One kind of error between the true cell and the one the services believe.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorSource {
    /// The camera's true mount on the flange.
    HandEye,
    /// The colour camera's true focal lengths and principal point.
    Intrinsics,
    /// The true depth scale and a smooth depth error over the image.
    Depth,
    /// The arm's true joint zeros and link lengths.
    Kinematics,
    /// The camera's frames arrive some time after their exposure.
    Lag,
    /// The arm's states are stamped when the driver receives them, after they were sampled.
    Stamping,
}

impl ErrorSource {
    /// Every source, in the order they are listed.
    pub const ALL: [ErrorSource; 6] = [
        Self::HandEye,
        Self::Intrinsics,
        Self::Depth,
        Self::Kinematics,
        Self::Lag,
        Self::Stamping,
    ];
}

/// How large each error may be drawn. A bound of 0 leaves its error out.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct ErrorBounds {
    /// Hand-eye translation error, m (2 mm).
    pub hand_eye_m: f64,
    /// Hand-eye rotation error, degrees (0.5°).
    pub hand_eye_deg: f64,
    /// Focal length error, a fraction of fx and of fy (0.5 %).
    pub focal_fraction: f64,
    /// Principal point error, pixels in each of ppx, ppy (3 px).
    pub principal_px: f64,
    /// Depth scale error, a fraction of the depth (1.5 %).
    pub depth_scale_fraction: f64,
    /// The smooth depth error over the image, at most this fraction of the depth (0.6 %: 3 mm
    /// at 0.5 m).
    pub depth_field_fraction: f64,
    /// Joint zero offsets, degrees (0.2°).
    pub joint_zero_deg: f64,
    /// Link length errors, m (0.5 mm).
    pub link_length_m: f64,
    /// The camera's mean latency from exposure to arrival is drawn in [lag_min_s, lag_max_s]
    /// (30–90 ms) ...
    pub lag_min_s: f64,
    pub lag_max_s: f64,
    /// ... and each frame's is off it by up to this much (2 ms).
    pub lag_jitter_s: f64,
    /// The arm driver's mean stamping delay is drawn in [stamp_delay_min_s, stamp_delay_max_s]
    /// (2–8 ms) ...
    pub stamp_delay_min_s: f64,
    pub stamp_delay_max_s: f64,
    /// ... and each state's is off it by up to this much (1 ms).
    pub stamp_jitter_s: f64,
}

impl Default for ErrorBounds {
    fn default() -> Self {
        Self {
            hand_eye_m: 0.002,
            hand_eye_deg: 0.5,
            focal_fraction: 0.005,
            principal_px: 3.0,
            depth_scale_fraction: 0.015,
            depth_field_fraction: 0.006,
            joint_zero_deg: 0.2,
            link_length_m: 0.0005,
            lag_min_s: 0.030,
            lag_max_s: 0.090,
            lag_jitter_s: 0.002,
            stamp_delay_min_s: 0.002,
            stamp_delay_max_s: 0.008,
            stamp_jitter_s: 0.001,
        }
    }
}

impl ErrorBounds {
    /// These bounds with every source not in `sources` switched off.
    pub fn only(&self, sources: &[ErrorSource]) -> Self {
        let on = |s: ErrorSource, v: f64| if sources.contains(&s) { v } else { 0.0 };
        use ErrorSource::*;
        Self {
            hand_eye_m: on(HandEye, self.hand_eye_m),
            hand_eye_deg: on(HandEye, self.hand_eye_deg),
            focal_fraction: on(Intrinsics, self.focal_fraction),
            principal_px: on(Intrinsics, self.principal_px),
            depth_scale_fraction: on(Depth, self.depth_scale_fraction),
            depth_field_fraction: on(Depth, self.depth_field_fraction),
            joint_zero_deg: on(Kinematics, self.joint_zero_deg),
            link_length_m: on(Kinematics, self.link_length_m),
            lag_min_s: on(Lag, self.lag_min_s),
            lag_max_s: on(Lag, self.lag_max_s),
            lag_jitter_s: on(Lag, self.lag_jitter_s),
            stamp_delay_min_s: on(Stamping, self.stamp_delay_min_s),
            stamp_delay_max_s: on(Stamping, self.stamp_delay_max_s),
            stamp_jitter_s: on(Stamping, self.stamp_jitter_s),
        }
    }

    /// Checks every bound is finite and ≥ 0, each range is ordered, and no jitter can make a
    /// delay negative.
    pub fn validate(&self) -> Result<(), ErrorsConfigError> {
        let fields = [
            ("hand_eye_m", self.hand_eye_m),
            ("hand_eye_deg", self.hand_eye_deg),
            ("focal_fraction", self.focal_fraction),
            ("principal_px", self.principal_px),
            ("depth_scale_fraction", self.depth_scale_fraction),
            ("depth_field_fraction", self.depth_field_fraction),
            ("joint_zero_deg", self.joint_zero_deg),
            ("link_length_m", self.link_length_m),
            ("lag_min_s", self.lag_min_s),
            ("lag_max_s", self.lag_max_s),
            ("lag_jitter_s", self.lag_jitter_s),
            ("stamp_delay_min_s", self.stamp_delay_min_s),
            ("stamp_delay_max_s", self.stamp_delay_max_s),
            ("stamp_jitter_s", self.stamp_jitter_s),
        ];
        if let Some((name, value)) = fields.iter().find(|(_, v)| !(v.is_finite() && *v >= 0.0)) {
            return Err(ErrorsConfigError::Bound {
                field: name,
                message: format!("must be finite and >= 0, got {value}"),
            });
        }
        if self.focal_fraction >= 0.5 || self.depth_scale_fraction >= 0.5 {
            return Err(ErrorsConfigError::Bound {
                field: "focal_fraction / depth_scale_fraction",
                message: "must be below 0.5".into(),
            });
        }
        for (min, max, jitter, names) in [
            (
                self.lag_min_s,
                self.lag_max_s,
                self.lag_jitter_s,
                ["lag_min_s", "lag_max_s", "lag_jitter_s"],
            ),
            (
                self.stamp_delay_min_s,
                self.stamp_delay_max_s,
                self.stamp_jitter_s,
                ["stamp_delay_min_s", "stamp_delay_max_s", "stamp_jitter_s"],
            ),
        ] {
            if min > max {
                return Err(ErrorsConfigError::Bound {
                    field: names[0],
                    message: format!("{min} is above {} = {max}", names[1]),
                });
            }
            if jitter > min {
                return Err(ErrorsConfigError::Bound {
                    field: names[2],
                    message: format!(
                        "{jitter} is above {} = {min}: a delay would go negative",
                        names[0]
                    ),
                });
            }
        }
        Ok(())
    }
}

/// A `[sim.errors]` section that cannot be used.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ErrorsConfigError {
    #[error("[sim.errors] bounds.{field} {message}")]
    Bound {
        field: &'static str,
        message: String,
    },
}

/// The `[sim.errors]` section: the seed of the true world and what it may differ in.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ErrorSettings {
    /// The world drawn is a function of this seed (and the bounds) alone.
    pub seed: u64,
    /// The sources of error drawn; unset, every one (`ErrorSource::ALL`).
    #[serde(default = "all_sources")]
    pub sources: Vec<ErrorSource>,
    /// `bounds = { ... }`: how large each may be; unset fields keep their defaults.
    #[serde(default)]
    pub bounds: ErrorBounds,
}

fn all_sources() -> Vec<ErrorSource> {
    ErrorSource::ALL.to_vec()
}

impl ErrorSettings {
    /// Default bounds, every source, this seed.
    pub fn seeded(seed: u64) -> Self {
        Self {
            seed,
            sources: all_sources(),
            bounds: ErrorBounds::default(),
        }
    }

    /// Whether `source` is drawn at all.
    pub fn includes(&self, source: ErrorSource) -> bool {
        self.sources.contains(&source)
    }

    /// The true world of an arm with `joints` joints.
    pub fn draw(&self, joints: usize) -> Result<TrueWorld, ErrorsConfigError> {
        let bounds = self.bounds.only(&self.sources);
        bounds.validate()?;
        Ok(TrueWorld::draw(self.seed, &bounds, joints))
    }
}

/// The `[sim]` section of a cell file: settings of the simulated cell that its services share.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimSection {
    /// `[sim.errors]`: the true world differs from the believed one.
    pub errors: Option<ErrorSettings>,
}

/// Number of coefficients of the smooth depth field: 1, x, y, x², xy, y².
const FIELD_TERMS: usize = 6;

/// A cell's true world, relative to what the cell believes.
#[derive(Debug, Clone, PartialEq)]
pub struct TrueWorld {
    pub seed: u64,
    /// T_believed_true of the camera: the true T_flange_camera is the nominal one times this
    /// (the simulated camera takes `[camera.sim] true_t_flange_camera` as the nominal mount, or
    /// else the cell file's belief, which a calibration rewrites: a cell to be calibrated sets
    /// the former, so that its truth stays put).
    pub hand_eye: Isometry3<f64>,
    /// True fx, fy are the believed ones times (1 + these).
    pub focal_errors: [f64; 2],
    /// True ppx, ppy are the believed ones plus these, pixels.
    pub principal_offsets_px: [f64; 2],
    /// The camera measures a depth z as z · (1 + this + the field at the pixel).
    pub depth_scale_error: f64,
    /// The smooth depth error, a fraction of the depth: coefficients of 1, x, y, x², xy, y² in
    /// the image coordinates x = (u − w/2)/(w/2), y = (v − h/2)/(h/2), each within ±1.
    pub depth_field: [f64; FIELD_TERMS],
    /// Added to each reported joint angle to give the true one, rad.
    pub joint_zero_offsets_rad: Vec<f64>,
    /// Added to the length of each joint's origin offset (from the previous joint), m.
    pub link_length_errors_m: Vec<f64>,
    /// The camera's mean latency from exposure to arrival, s.
    pub lag_s: f64,
    lag_jitter_s: f64,
    /// The arm driver's mean delay from sampling a state to stamping it, s.
    pub stamp_delay_s: f64,
    stamp_jitter_s: f64,
}

/// A rotation of `angle` about a uniformly random axis.
fn random_rotation(rng: &mut StdRng, angle: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&random_direction(rng), angle)
}

fn random_direction(rng: &mut StdRng) -> Unit<Vector3<f64>> {
    loop {
        let v = Vector3::new(
            rng.random_range(-1.0..=1.0),
            rng.random_range(-1.0..=1.0),
            rng.random_range(-1.0..=1.0),
        );
        let n = v.norm();
        if n > 1e-3 && n <= 1.0 {
            return Unit::new_unchecked(v / n);
        }
    }
}

/// Uniform in [-bound, bound] (0 when the bound is 0).
fn symmetric(rng: &mut StdRng, bound: f64) -> f64 {
    bound * rng.random_range(-1.0..=1.0)
}

/// Uniform in [min, max].
fn between(rng: &mut StdRng, min: f64, max: f64) -> f64 {
    min + (max - min) * rng.random_range(0.0..=1.0)
}

/// A number in [-1, 1) that depends on `seed`, `stream` and `index` alone (splitmix64).
fn hashed_unit(seed: u64, stream: u64, index: u64) -> f64 {
    let mut z = seed
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(stream.wrapping_mul(0xD1B5_4A32_D192_ED03))
        .wrapping_add(index);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 52) as f64 - 1.0
}

const FRAME_STREAM: u64 = 1;
const STATE_STREAM: u64 = 2;

impl TrueWorld {
    /// The world a seed gives within `bounds` (checked with [`ErrorBounds::validate`] by
    /// [`ErrorSettings::draw`]), for an arm with `joints` joints. The same seed and bounds
    /// always give the same world.
    pub fn draw(seed: u64, bounds: &ErrorBounds, joints: usize) -> Self {
        let mut rng = StdRng::seed_from_u64(seed);
        // Every value is drawn whatever its bound, so switching one source off leaves the
        // others as they were.
        let shift = random_direction(&mut rng).into_inner()
            * bounds.hand_eye_m
            * rng.random_range(0.0..=1.0);
        let turn_angle = bounds.hand_eye_deg.to_radians() * rng.random_range(0.0..=1.0);
        let turn = random_rotation(&mut rng, turn_angle);
        let hand_eye = Isometry3::from_parts(Translation3::from(shift), turn);
        let focal_errors = [
            symmetric(&mut rng, bounds.focal_fraction),
            symmetric(&mut rng, bounds.focal_fraction),
        ];
        let principal_offsets_px = [
            symmetric(&mut rng, bounds.principal_px),
            symmetric(&mut rng, bounds.principal_px),
        ];
        let depth_scale_error = symmetric(&mut rng, bounds.depth_scale_fraction);
        // Each term's basis is within ±1 over the image, so the field is within the bound.
        let depth_field =
            std::array::from_fn(|_| symmetric(&mut rng, bounds.depth_field_fraction) / 6.0);
        let lag_s = between(&mut rng, bounds.lag_min_s, bounds.lag_max_s);
        let stamp_delay_s = between(&mut rng, bounds.stamp_delay_min_s, bounds.stamp_delay_max_s);
        // Last, so that all but the arm's errors are the same whatever its number of joints.
        let joint_zero_offsets_rad = (0..joints)
            .map(|_| symmetric(&mut rng, bounds.joint_zero_deg.to_radians()))
            .collect();
        let link_length_errors_m = (0..joints)
            .map(|_| symmetric(&mut rng, bounds.link_length_m))
            .collect();
        Self {
            seed,
            hand_eye,
            focal_errors,
            principal_offsets_px,
            depth_scale_error,
            depth_field,
            joint_zero_offsets_rad,
            link_length_errors_m,
            lag_s,
            lag_jitter_s: bounds.lag_jitter_s,
            stamp_delay_s,
            stamp_jitter_s: bounds.stamp_jitter_s,
        }
    }

    /// Where the camera really is on the flange, for a `believed` mount.
    pub fn true_t_flange_camera(&self, believed: &Isometry3<f64>) -> Isometry3<f64> {
        believed * self.hand_eye
    }

    /// The camera's true intrinsics, for `believed` ones.
    pub fn true_intrinsics(&self, believed: &Intrinsics) -> Intrinsics {
        Intrinsics {
            fx: believed.fx * (1.0 + self.focal_errors[0]),
            fy: believed.fy * (1.0 + self.focal_errors[1]),
            ppx: believed.ppx + self.principal_offsets_px[0],
            ppy: believed.ppy + self.principal_offsets_px[1],
            ..believed.clone()
        }
    }

    /// The factor a true depth at pixel (u, v) of a `width` × `height` image is measured with.
    pub fn depth_factor(&self, u: f64, v: f64, width: u32, height: u32) -> f64 {
        let (hw, hh) = (f64::from(width) / 2.0, f64::from(height) / 2.0);
        let (x, y) = ((u - hw) / hw, (v - hh) / hh);
        let basis = [1.0, x, y, x * x, x * y, y * y];
        let field: f64 = basis
            .iter()
            .zip(&self.depth_field)
            .map(|(b, c)| b * c)
            .sum();
        1.0 + self.depth_scale_error + field
    }

    /// Turns true depths (row-major, any unit, 0 = no data) into what the camera measures.
    pub fn measure_depth(&self, depth: &mut [u16], width: u32, height: u32) {
        if self.depth_scale_error == 0.0 && self.depth_field.iter().all(|c| *c == 0.0) {
            return;
        }
        for (i, d) in depth.iter_mut().enumerate() {
            if *d == 0 {
                continue;
            }
            let (u, v) = ((i % width as usize) as f64, (i / width as usize) as f64);
            let measured = f64::from(*d) * self.depth_factor(u, v, width, height);
            *d = measured.round().clamp(1.0, f64::from(u16::MAX)) as u16;
        }
    }

    /// The latency of the camera's `frame`-th frame from exposure to arrival, s.
    pub fn frame_lag_s(&self, frame: u64) -> f64 {
        (self.lag_s + self.lag_jitter_s * hashed_unit(self.seed, FRAME_STREAM, frame)).max(0.0)
    }

    /// The delay from sampling to stamping of the arm state numbered `sequence`, s.
    pub fn stamp_delay_of_s(&self, sequence: u64) -> f64 {
        (self.stamp_delay_s + self.stamp_jitter_s * hashed_unit(self.seed, STATE_STREAM, sequence))
            .max(0.0)
    }

    /// The drawn errors in plain figures, for a report.
    pub fn summary(&self) -> ErrorSummary {
        ErrorSummary {
            seed: self.seed,
            hand_eye_mm: self.hand_eye.translation.vector.norm() * 1e3,
            hand_eye_deg: self.hand_eye.rotation.angle().to_degrees(),
            fx_percent: self.focal_errors[0] * 100.0,
            fy_percent: self.focal_errors[1] * 100.0,
            ppx_px: self.principal_offsets_px[0],
            ppy_px: self.principal_offsets_px[1],
            depth_scale_percent: self.depth_scale_error * 100.0,
            depth_field_percent: self.depth_field.map(|c| c * 100.0),
            joint_zero_offsets_deg: self
                .joint_zero_offsets_rad
                .iter()
                .map(|r| r.to_degrees())
                .collect(),
            link_length_errors_mm: self.link_length_errors_m.iter().map(|m| m * 1e3).collect(),
            lag_ms: self.lag_s * 1e3,
            lag_jitter_ms: self.lag_jitter_s * 1e3,
            stamp_delay_ms: self.stamp_delay_s * 1e3,
            stamp_jitter_ms: self.stamp_jitter_s * 1e3,
        }
    }
}

/// [`TrueWorld`] in the units a person reads.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ErrorSummary {
    pub seed: u64,
    pub hand_eye_mm: f64,
    pub hand_eye_deg: f64,
    pub fx_percent: f64,
    pub fy_percent: f64,
    pub ppx_px: f64,
    pub ppy_px: f64,
    pub depth_scale_percent: f64,
    /// Coefficients of 1, x, y, x², xy, y² over the image (x, y in [-1, 1]).
    pub depth_field_percent: [f64; FIELD_TERMS],
    pub joint_zero_offsets_deg: Vec<f64>,
    pub link_length_errors_mm: Vec<f64>,
    pub lag_ms: f64,
    pub lag_jitter_ms: f64,
    pub stamp_delay_ms: f64,
    pub stamp_jitter_ms: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn world(seed: u64) -> TrueWorld {
        ErrorSettings::seeded(seed).draw(6).unwrap()
    }

    #[test]
    fn a_seed_always_draws_the_same_world_and_other_seeds_differ() {
        assert_eq!(world(7), world(7));
        assert_eq!(world(7).frame_lag_s(12), world(7).frame_lag_s(12));
        assert_eq!(world(7).stamp_delay_of_s(3), world(7).stamp_delay_of_s(3));
        let (a, b) = (world(7), world(8));
        assert_ne!(a.hand_eye, b.hand_eye);
        assert_ne!(a.focal_errors, b.focal_errors);
        assert_ne!(a.depth_field, b.depth_field);
        assert_ne!(a.joint_zero_offsets_rad, b.joint_zero_offsets_rad);
        assert_ne!(a.lag_s, b.lag_s);
        assert_ne!(a.stamp_delay_s, b.stamp_delay_s);
        // Frames and states have jitter of their own.
        assert_ne!(a.frame_lag_s(1), a.frame_lag_s(2));
        assert_ne!(a.stamp_delay_of_s(1), a.stamp_delay_of_s(2));
    }

    #[test]
    fn every_error_is_within_its_bound() {
        let bounds = ErrorBounds::default();
        let believed = Intrinsics::d435_848x480();
        let mount = Isometry3::translation(0.05, 0.0, 0.03);
        for seed in 0..200 {
            let w = world(seed);
            let truth = w.true_t_flange_camera(&mount);
            let shift = (truth.translation.vector - mount.translation.vector).norm();
            assert!(shift <= bounds.hand_eye_m + 1e-12, "seed {seed}: {shift}");
            let turn = (mount.rotation.inverse() * truth.rotation).angle();
            assert!(turn <= bounds.hand_eye_deg.to_radians() + 1e-12);
            let k = w.true_intrinsics(&believed);
            assert!((k.fx / believed.fx - 1.0).abs() <= bounds.focal_fraction + 1e-12);
            assert!((k.fy / believed.fy - 1.0).abs() <= bounds.focal_fraction + 1e-12);
            assert!((k.ppx - believed.ppx).abs() <= bounds.principal_px);
            assert!((k.ppy - believed.ppy).abs() <= bounds.principal_px);
            for (u, v) in [(0.0, 0.0), (847.0, 479.0), (424.0, 240.0), (0.0, 479.0)] {
                let f = w.depth_factor(u, v, 848, 480) - 1.0;
                let limit = bounds.depth_scale_fraction + bounds.depth_field_fraction;
                assert!(f.abs() <= limit + 1e-12, "seed {seed}: {f}");
            }
            assert_eq!(w.joint_zero_offsets_rad.len(), 6);
            assert!(
                w.joint_zero_offsets_rad
                    .iter()
                    .all(|o| o.abs() <= bounds.joint_zero_deg.to_radians())
            );
            assert!(
                w.link_length_errors_m
                    .iter()
                    .all(|e| e.abs() <= bounds.link_length_m)
            );
            assert!((bounds.lag_min_s..=bounds.lag_max_s).contains(&w.lag_s));
            let lag = w.frame_lag_s(seed);
            assert!((lag - w.lag_s).abs() <= bounds.lag_jitter_s + 1e-12);
            let delay = w.stamp_delay_of_s(seed);
            assert!(
                (bounds.stamp_delay_min_s..=bounds.stamp_delay_max_s).contains(&w.stamp_delay_s)
            );
            assert!((delay - w.stamp_delay_s).abs() <= bounds.stamp_jitter_s + 1e-12);
        }
    }

    #[test]
    fn a_source_left_out_is_exact_and_leaves_the_others_as_drawn() {
        let all = world(3);
        let lag_only = ErrorSettings {
            sources: vec![ErrorSource::Lag],
            ..ErrorSettings::seeded(3)
        }
        .draw(6)
        .unwrap();
        assert_eq!(lag_only.hand_eye, Isometry3::identity());
        assert_eq!(lag_only.focal_errors, [0.0; 2]);
        assert_eq!(lag_only.principal_offsets_px, [0.0; 2]);
        assert_eq!(lag_only.depth_factor(0.0, 0.0, 848, 480), 1.0);
        assert!(lag_only.joint_zero_offsets_rad.iter().all(|o| *o == 0.0));
        assert!(lag_only.link_length_errors_m.iter().all(|o| *o == 0.0));
        assert_eq!(lag_only.stamp_delay_of_s(5), 0.0);
        assert_eq!(lag_only.lag_s, all.lag_s);
        assert_eq!(lag_only.frame_lag_s(9), all.frame_lag_s(9));
        // A depth image with no depth error passes unchanged.
        let mut depth = vec![500u16, 0, 731, 1200];
        lag_only.measure_depth(&mut depth, 2, 2);
        assert_eq!(depth, vec![500, 0, 731, 1200]);
    }

    #[test]
    fn measured_depth_follows_the_scale_and_the_field() {
        let w = world(11);
        let mut depth = vec![500u16; 848 * 480];
        depth[1] = 0;
        w.measure_depth(&mut depth, 848, 480);
        assert_eq!(depth[1], 0, "no data stays no data");
        let expect = |u: usize, v: usize| 500.0 * w.depth_factor(u as f64, v as f64, 848, 480);
        for (u, v) in [(0, 0), (847, 0), (424, 240), (100, 400)] {
            assert!((f64::from(depth[v * 848 + u]) - expect(u, v)).abs() <= 0.5);
        }
        // The field is smooth: neighbouring pixels differ by far less than a unit at 0.5 m.
        let step = w.depth_factor(101.0, 400.0, 848, 480) - w.depth_factor(100.0, 400.0, 848, 480);
        assert!((step * 500.0).abs() < 0.05, "{step}");
    }

    #[test]
    fn settings_read_from_toml_and_bad_bounds_are_named() {
        let section: SimSection = toml::from_str(
            "[errors]\nseed = 7\nsources = [\"hand_eye\", \"lag\"]\nbounds = { lag_min_s = 0.05 }\n",
        )
        .unwrap();
        let settings = section.errors.unwrap();
        assert_eq!(settings.seed, 7);
        assert!(settings.includes(ErrorSource::Lag) && !settings.includes(ErrorSource::Depth));
        assert_eq!(settings.bounds.lag_min_s, 0.05);
        assert_eq!(settings.bounds.lag_max_s, 0.09);
        let w = settings.draw(6).unwrap();
        assert!((0.05..=0.09).contains(&w.lag_s));

        let err = toml::from_str::<SimSection>("[errors]\nseed = 1\nsources = [\"wind\"]\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("wind"), "{err}");
        let err = toml::from_str::<SimSection>("[errors]\nseed = 1\nbounds = { lag_s = 1 }\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("lag_s"), "{err}");
        let bad = ErrorSettings {
            bounds: ErrorBounds {
                lag_min_s: 0.1,
                lag_max_s: 0.05,
                ..ErrorBounds::default()
            },
            ..ErrorSettings::seeded(1)
        };
        let err = bad.draw(6).unwrap_err().to_string();
        assert!(
            err.contains("lag_min_s") && err.contains("lag_max_s"),
            "{err}"
        );
        let bad = ErrorSettings {
            bounds: ErrorBounds {
                stamp_jitter_s: 0.01,
                ..ErrorBounds::default()
            },
            ..ErrorSettings::seeded(1)
        };
        let err = bad.draw(6).unwrap_err().to_string();
        assert!(err.contains("stamp_jitter_s"), "{err}");
    }
}
