//! The robot model a cell file names: one built into edgetrace (by name), or a URDF file
//! loaded by [`crate::urdf`].

use crate::robot::RobotModel;
use thiserror::Error;

/// Where a robot model comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RobotSource<'a> {
    /// A model built into edgetrace, by name.
    Builtin(&'a str),
    /// A URDF file.
    Urdf(&'a std::path::Path),
}

/// Why a cell's robot model cannot be had.
#[derive(Debug, Error)]
pub enum RobotError {
    /// A model name that is not built in.
    #[error("unknown robot model {0:?}; built in: \"mover6\" (or give `urdf = \"<file>\"`)")]
    Unknown(String),
    /// A URDF that cannot be loaded.
    #[error(transparent)]
    Urdf(#[from] crate::urdf::UrdfError),
}

impl RobotModel {
    /// A built-in model by name (the `model` field of a cell's `[robot]` section).
    pub fn by_name(name: &str) -> Result<Self, RobotError> {
        match name {
            "mover6" => Ok(Self::mover6()),
            other => Err(RobotError::Unknown(other.to_string())),
        }
    }

    /// The model a cell's `[robot]` section names: its URDF, or a built-in model.
    pub fn load(source: RobotSource) -> Result<Self, RobotError> {
        match source {
            RobotSource::Builtin(name) => Self::by_name(name),
            RobotSource::Urdf(path) => Ok(crate::urdf::load(path)?),
        }
    }
}
