//! The cell config file. One TOML file describes a cell; every service of the cell reads the
//! common part ([`CellCommon`]: the cell id, the bus, where the robot and its camera and tool
//! are) and its own section with [`section`]. Unknown sections and unknown fields are errors
//! that name the file, the section and the field, so a typo never passes silently.

use edgetrace_bus::BusConfig;
pub use edgetrace_robot::RobotSource;
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// The sections a cell file may have.
pub const SECTIONS: &[&str] = &[
    "cell",
    "bus",
    "robot",
    "camera",
    "detector",
    "trace",
    "arm",
    "base",
    "calibration",
    // `[ros2]`: the cell shown on a ROS 2 graph (`edgetrace_ros2::view::ViewSection`), read by
    // the camera and the kinematics.
    "ros2",
    // `[sim.errors]`: the simulated cell's true world (`edgetrace_sim::errors::SimSection`),
    // read by the simulated camera and arm.
    "sim",
];

#[derive(Debug, Error)]
pub enum CellConfigError {
    #[error("reading {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}: section [{section}]: {message}")]
    Section {
        path: PathBuf,
        section: String,
        message: String,
    },
    #[error("{path}: unknown section [{section}]; valid sections are {valid}")]
    UnknownSection {
        path: PathBuf,
        section: String,
        valid: String,
    },
}

/// A rigid transform written as translation (m) and roll-pitch-yaw (rad, URDF convention:
/// R = Rz(yaw) * Ry(pitch) * Rx(roll)).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct Transform {
    pub xyz: [f64; 3],
    #[serde(default)]
    pub rpy: [f64; 3],
}

impl Transform {
    pub fn isometry(&self) -> Isometry3<f64> {
        let [x, y, z] = self.xyz;
        let [r, p, yaw] = self.rpy;
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_euler_angles(r, p, yaw),
        )
    }
}

/// Where the robot stands and what it carries.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotPlacement {
    /// Built-in robot model name, e.g. "mover6" (the default when neither this nor `urdf` is
    /// given).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
    /// A URDF file describing the arm, relative to the cell file (made absolute by
    /// [`load_common`]). Exclusive with `model`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub urdf: Option<PathBuf>,
    /// T_world_base: the robot base in the fleet's world frame.
    #[serde(default)]
    pub t_world_base: Transform,
    /// T_flange_camera: the camera's optical frame on the flange (hand-eye).
    pub t_flange_camera: Transform,
    /// T_flange_tool: the tool point on the flange; the tool axis is its +z.
    pub t_flange_tool: Transform,
    /// What `edgetrace calibrate --write` last measured of the hand-eye (absent before the
    /// first calibration): each job's estimate of its own error reads it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibrated_hand_eye: Option<HandEyeCalibration>,
}

/// A hand-eye calibration on record: the transform it gave (which `t_flange_camera` is set to,
/// until someone edits one of them) and how well the board's views agreed on it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HandEyeCalibration {
    pub xyz: [f64; 3],
    #[serde(default)]
    pub rpy: [f64; 3],
    /// The spread of the board's pose across the views the transform implies, mm and degrees.
    pub residual_mm: f64,
    pub residual_deg: f64,
    /// The board views it was computed from.
    pub views: u32,
}

impl HandEyeCalibration {
    /// The calibrated T_flange_camera.
    pub fn transform(&self) -> Transform {
        Transform {
            xyz: self.xyz,
            rpy: self.rpy,
        }
    }
}

/// The built-in model used when a cell names none.
pub const DEFAULT_MODEL: &str = "mover6";

impl RobotPlacement {
    /// The robot model to load: the URDF if one is given, else the named (or default) model.
    pub fn source(&self) -> RobotSource<'_> {
        match (&self.urdf, &self.model) {
            (Some(path), _) => RobotSource::Urdf(path),
            (None, Some(name)) => RobotSource::Builtin(name),
            (None, None) => RobotSource::Builtin(DEFAULT_MODEL),
        }
    }
}

/// What every service of the cell shares.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CellCommon {
    /// The cell id, used in every key; checked as the file is read.
    pub cell: edgetrace_bus::CellId,
    #[serde(default)]
    pub bus: BusConfig,
    pub robot: RobotPlacement,
}

fn read_table(path: &Path) -> Result<toml::Table, CellConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| CellConfigError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let table: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| CellConfigError::Parse {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
    if let Some(unknown) = table.keys().find(|k| !SECTIONS.contains(&k.as_str())) {
        return Err(CellConfigError::UnknownSection {
            path: path.to_path_buf(),
            section: unknown.clone(),
            valid: SECTIONS.join(", "),
        });
    }
    Ok(table)
}

fn deserialize<T: DeserializeOwned>(
    path: &Path,
    section: &str,
    value: toml::Value,
) -> Result<T, CellConfigError> {
    value
        .try_into()
        .map_err(|e: toml::de::Error| CellConfigError::Section {
            path: path.to_path_buf(),
            section: section.to_string(),
            message: e.message().to_string(),
        })
}

/// Loads the common part of a cell file and checks the cell id and bus config.
pub fn load_common(path: &Path) -> Result<CellCommon, CellConfigError> {
    let mut table = read_table(path)?;
    table.retain(|k, _| ["cell", "bus", "robot"].contains(&k));
    let mut common: CellCommon = deserialize(path, "cell", toml::Value::Table(table))?;
    let section_error = |section: &str, message: String| CellConfigError::Section {
        path: path.to_path_buf(),
        section: section.to_string(),
        message,
    };
    common
        .bus
        .validate()
        .map_err(|e| section_error("bus", e.to_string()))?;
    if common.robot.model.is_some() && common.robot.urdf.is_some() {
        return Err(section_error(
            "robot",
            "give either `model` or `urdf`, not both".to_string(),
        ));
    }
    if let Some(urdf) = &mut common.robot.urdf
        && urdf.is_relative()
    {
        *urdf = path.parent().unwrap_or(Path::new("")).join(&*urdf);
    }
    Ok(common)
}

/// Loads one service's section; a missing section gives `T::default()`.
pub fn section<T: DeserializeOwned + Default>(
    path: &Path,
    name: &str,
) -> Result<T, CellConfigError> {
    let mut table = read_table(path)?;
    match table.remove(name) {
        Some(value) => deserialize(path, name, value),
        None => Ok(T::default()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    fn file(text: &str) -> tempfile::NamedTempFile {
        let mut f = tempfile::NamedTempFile::new().unwrap();
        f.write_all(text.as_bytes()).unwrap();
        f
    }

    const GOOD: &str = r#"
cell = "cell-1"
[bus]
connect = ["tcp/127.0.0.1:7447"]
[robot]
t_flange_camera = { xyz = [0.0, 0.05, 0.0] }
t_flange_tool = { xyz = [0.0, 0.0, 0.1] }
[arm]
rate_hz = 100.0
"#;

    #[derive(Debug, Default, Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Arm {
        rate_hz: f64,
    }

    #[test]
    fn loads_common_and_sections() {
        let f = file(GOOD);
        let common = load_common(f.path()).unwrap();
        assert_eq!(common.cell, "cell-1");
        assert_eq!(common.robot.source(), RobotSource::Builtin("mover6"));
        assert_eq!(common.bus.connect, vec!["tcp/127.0.0.1:7447".to_string()]);
        let arm: Arm = section(f.path(), "arm").unwrap();
        assert_eq!(arm.rate_hz, 100.0);
    }

    #[test]
    fn errors_name_the_section_and_field() {
        let f = file(&GOOD.replace("rate_hz = 100.0", "rate_hz = 100.0\nrat_hz = 3"));
        let err = section::<Arm>(f.path(), "arm").unwrap_err().to_string();
        assert!(err.contains("[arm]") && err.contains("rat_hz"), "{err}");

        let f = file(&format!("{GOOD}\n[camra]\nx = 1\n"));
        let err = load_common(f.path()).unwrap_err().to_string();
        assert!(err.contains("camra"), "{err}");

        let f = file(&GOOD.replace("cell-1", "cell/1"));
        let err = load_common(f.path()).unwrap_err().to_string();
        assert!(err.contains("cell/1"), "{err}");

        let err = load_common(Path::new("/nonexistent/cell.toml"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("/nonexistent/cell.toml"), "{err}");
    }

    #[test]
    fn robot_from_a_model_name_or_a_urdf_beside_the_cell_file() {
        let f = file(&GOOD.replace("[robot]", "[robot]\nmodel = \"other\""));
        let common = load_common(f.path()).unwrap();
        assert_eq!(common.robot.source(), RobotSource::Builtin("other"));

        let dir = tempfile::tempdir().unwrap();
        let cell = dir.path().join("cell.toml");
        let text = GOOD.replace("[robot]", "[robot]\nurdf = \"robots/arm.urdf\"");
        std::fs::write(&cell, &text).unwrap();
        let common = load_common(&cell).unwrap();
        let expected = dir.path().join("robots/arm.urdf");
        assert_eq!(common.robot.source(), RobotSource::Urdf(&expected));

        let absolute = GOOD.replace("[robot]", "[robot]\nurdf = \"/opt/arm.urdf\"");
        std::fs::write(&cell, absolute).unwrap();
        let common = load_common(&cell).unwrap();
        assert_eq!(
            common.robot.source(),
            RobotSource::Urdf(Path::new("/opt/arm.urdf"))
        );

        let both = text.replace("[robot]", "[robot]\nmodel = \"mover6\"");
        std::fs::write(&cell, both).unwrap();
        let err = load_common(&cell).unwrap_err().to_string();
        assert!(
            err.contains("[robot]") && err.contains("model") && err.contains("urdf"),
            "{err}"
        );
    }

    #[test]
    fn transform_uses_urdf_rpy() {
        let t = Transform {
            xyz: [1.0, 2.0, 3.0],
            rpy: [0.0, 0.0, std::f64::consts::FRAC_PI_2],
        };
        let p = t.isometry() * nalgebra::Point3::new(1.0, 0.0, 0.0);
        assert!((p - nalgebra::Point3::new(1.0, 3.0, 3.0)).norm() < 1e-12);
    }

    #[test]
    fn a_cell_file_names_a_built_in_model_or_a_urdf_beside_it() {
        let dir = tempfile::tempdir().unwrap();
        let cell = dir.path().join("cell.toml");
        let write = |robot_line: &str| {
            let text = format!(
                "cell = \"c\"\n[robot]\n{robot_line}\nt_flange_camera = {{ xyz = [0.0, 0.0, 0.0] }}\nt_flange_tool = {{ xyz = [0.0, 0.0, 0.1] }}\n"
            );
            std::fs::write(&cell, text).unwrap();
            let common = load_common(&cell).unwrap();
            edgetrace_robot::RobotModel::load(common.robot.source())
        };
        assert_eq!(write("").unwrap().name, "CPRMover6");
        let err = write("model = \"ur10\"").unwrap_err().to_string();
        assert!(err.contains("ur10") && err.contains("mover6"), "{err}");

        let shipped =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/robots/ur5e.urdf");
        std::fs::create_dir(dir.path().join("robots")).unwrap();
        std::fs::copy(shipped, dir.path().join("robots/arm.urdf")).unwrap();
        let ur5e = write("urdf = \"robots/arm.urdf\"").unwrap();
        assert_eq!((ur5e.name.as_str(), ur5e.dof()), ("UR5e", 6));
        let err = write("urdf = \"robots/missing.urdf\"")
            .unwrap_err()
            .to_string();
        let missing = dir.path().join("robots/missing.urdf");
        assert!(
            err.contains(&missing.display().to_string()) && err.contains("cannot read"),
            "{err}"
        );
    }
}
