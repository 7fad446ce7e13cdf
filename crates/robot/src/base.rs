//! A mobile base under the arm, as its driver and its commander both see it: the `[base]`
//! section of the cell file (limits, the simulated odometry's noise, where a move brings the
//! edge) and planar poses. Pure data.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::Deserialize;
use thiserror::Error;

/// The `[base]` section of the cell file; a cell without one has a fixed base.
#[derive(Debug, Clone, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BaseSettings {
    /// Speed limit of the base, m/s.
    pub max_speed_m_s: f64,
    /// Acceleration limit of the base, m/s².
    pub max_acceleration_m_s2: f64,
    /// Turning-rate limit, rad/s.
    pub max_yaw_rate_rad_s: f64,
    /// Turning-acceleration limit, rad/s².
    pub max_yaw_acceleration_rad_s2: f64,
    /// Longest single move the base accepts, metres.
    pub max_move_m: f64,
    /// Odometry noise of the simulated base, per move: standard deviation of the distance
    /// scale error (fraction), of the sideways drift (fraction of the distance), and of the
    /// heading drift (rad per metre driven).
    pub odometry_scale_sigma: f64,
    pub odometry_lateral_sigma: f64,
    pub odometry_heading_sigma_rad_per_m: f64,
    /// Seed of the simulated odometry noise.
    pub seed: u64,
    /// Where a base move brings the edge point the trace left off, in the arm's base frame
    /// (x, y), metres: far enough to one side that most of the arm's reach lies ahead.
    pub reacquire_at_xy: [f64; 2],
    /// Give up after this many base moves in one trace.
    pub max_moves: u32,
}

impl Default for BaseSettings {
    fn default() -> Self {
        Self {
            max_speed_m_s: 0.10,
            max_acceleration_m_s2: 0.20,
            max_yaw_rate_rad_s: 0.30,
            max_yaw_acceleration_rad_s2: 0.60,
            max_move_m: 2.0,
            odometry_scale_sigma: 0.01,
            odometry_lateral_sigma: 0.005,
            odometry_heading_sigma_rad_per_m: 0.002,
            seed: 1,
            reacquire_at_xy: [0.50, 0.25],
            max_moves: 10,
        }
    }
}

impl BaseSettings {
    /// Checks every field is usable, naming the first that is not.
    pub fn validate(&self) -> Result<(), BaseSettingsError> {
        let positive = [
            ("max_speed_m_s", self.max_speed_m_s),
            ("max_acceleration_m_s2", self.max_acceleration_m_s2),
            ("max_yaw_rate_rad_s", self.max_yaw_rate_rad_s),
            (
                "max_yaw_acceleration_rad_s2",
                self.max_yaw_acceleration_rad_s2,
            ),
            ("max_move_m", self.max_move_m),
        ];
        for (field, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(BaseSettingsError::NotPositive { field, value });
            }
        }
        let noise = [
            ("odometry_scale_sigma", self.odometry_scale_sigma),
            ("odometry_lateral_sigma", self.odometry_lateral_sigma),
            (
                "odometry_heading_sigma_rad_per_m",
                self.odometry_heading_sigma_rad_per_m,
            ),
        ];
        for (field, value) in noise {
            if !(value.is_finite() && value >= 0.0) {
                return Err(BaseSettingsError::Negative { field, value });
            }
        }
        if self.reacquire_at_xy.iter().any(|v| !v.is_finite()) {
            return Err(BaseSettingsError::NotFinite {
                field: "reacquire_at_xy",
            });
        }
        Ok(())
    }
}

/// A `[base]` field out of its range, named with the value it has.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum BaseSettingsError {
    #[error("[base] {field} must be > 0, got {value}")]
    NotPositive { field: &'static str, value: f64 },
    #[error("[base] {field} must be >= 0, got {value}")]
    Negative { field: &'static str, value: f64 },
    #[error("[base] {field} must be finite")]
    NotFinite { field: &'static str },
}

/// A planar pose: position (m) and heading (rad about +z).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Pose2 {
    pub x: f64,
    pub y: f64,
    pub theta: f64,
}

impl Pose2 {
    /// The planar part of a 3-D pose (its yaw; roll and pitch are dropped).
    pub fn from_isometry(t: &Isometry3<f64>) -> Self {
        let (_, _, yaw) = t.rotation.euler_angles();
        Self {
            x: t.translation.x,
            y: t.translation.y,
            theta: yaw,
        }
    }

    /// The 3-D pose at height `z`.
    pub fn isometry(&self, z: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(self.x, self.y, z),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), self.theta),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_name_a_bad_field() {
        let bad = BaseSettings {
            max_speed_m_s: 0.0,
            ..Default::default()
        };
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("max_speed_m_s"), "{e}");
        let bad = BaseSettings {
            odometry_scale_sigma: -0.1,
            ..Default::default()
        };
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("odometry_scale_sigma"), "{e}");
        assert!(BaseSettings::default().validate().is_ok());
    }
}
