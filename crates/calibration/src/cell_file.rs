//! Writing a calibration into the cell file: only `[robot] t_flange_camera` (and its record,
//! `calibrated_hand_eye`) and the `[camera]` keys measured (`time_offset_s`,
//! `depth_scale_error`) are rewritten (with `toml_edit`, so comments, order and every other key
//! stay as they were),
//! after the file is copied to `<file>.bak`; the new text goes to a temporary file beside it and
//! is renamed over the original, so a crash never leaves half a file.

use edgetrace_cell::Transform;
use nalgebra::Isometry3;
use std::path::{Path, PathBuf};
use thiserror::Error;
use toml_edit::{Array, DocumentMut, InlineTable, Item, Value};

#[derive(Debug, Error)]
pub enum CellFileError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not TOML: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}: has no [robot] section to write t_flange_camera into")]
    NoRobotSection { path: PathBuf },
    #[error("{path}: {name} is not a table")]
    NotATable { path: PathBuf, name: &'static str },
}

/// The cell file's `Transform` (xyz in m, URDF roll-pitch-yaw in rad) of a pose.
pub fn transform_of(pose: &Isometry3<f64>) -> Transform {
    let (roll, pitch, yaw) = pose.rotation.euler_angles();
    let t = pose.translation.vector;
    Transform {
        xyz: [t.x, t.y, t.z],
        rpy: [roll, pitch, yaw],
    }
}

/// How well the board's views agreed on a hand-eye transform: what `[robot]
/// calibrated_hand_eye` records beside the transform.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Agreement {
    pub residual_mm: f64,
    pub residual_deg: f64,
    pub views: u32,
}

/// What a calibration writes into a cell file.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    /// `[robot] t_flange_camera`.
    pub t_flange_camera: Isometry3<f64>,
    /// `[robot] calibrated_hand_eye`: the same transform, with how well the views agreed on it.
    pub agreement: Option<Agreement>,
    /// `[camera]` keys and their values (those not measured are left as they are).
    pub camera: Vec<(&'static str, f64)>,
}

/// Sets `key` of `table` to `value`, keeping the old value's whitespace and comments.
fn set(table: &mut dyn toml_edit::TableLike, key: &str, value: Value) {
    match table.get_mut(key) {
        Some(Item::Value(old)) => {
            let decor = old.decor().clone();
            *old = value;
            *old.decor_mut() = decor;
        }
        _ => {
            table.insert(key, Item::Value(value));
        }
    }
}

/// The file's text with the calibration's keys set, everything else unchanged.
pub fn with_calibration(
    text: &str,
    path: &Path,
    calibration: &Calibration,
) -> Result<String, CellFileError> {
    let mut doc: DocumentMut =
        text.parse()
            .map_err(|e: toml_edit::TomlError| CellFileError::Parse {
                path: path.to_path_buf(),
                message: e.to_string(),
            })?;
    let robot = doc
        .get_mut("robot")
        .and_then(Item::as_table_like_mut)
        .ok_or_else(|| CellFileError::NoRobotSection {
            path: path.to_path_buf(),
        })?;
    let Transform { xyz, rpy } = transform_of(&calibration.t_flange_camera);
    let array = |v: [f64; 3]| {
        // Micrometres and microradians are plenty; the rest is noise.
        Value::Array(v.iter().map(|x| (x * 1e6).round() / 1e6).collect::<Array>())
    };
    let mut table = InlineTable::new();
    table.insert("xyz", array(xyz));
    table.insert("rpy", array(rpy));
    if let Some(agreement) = &calibration.agreement {
        let mut record = table.clone();
        // A micrometre and a thousandth of a degree are plenty.
        let rounded = |x: f64| Value::from((x * 1e3).round() / 1e3);
        record.insert("residual_mm", rounded(agreement.residual_mm));
        record.insert("residual_deg", rounded(agreement.residual_deg));
        record.insert("views", Value::from(i64::from(agreement.views)));
        set(robot, "calibrated_hand_eye", Value::InlineTable(record));
    }
    set(robot, "t_flange_camera", Value::InlineTable(table));
    if !calibration.camera.is_empty() {
        let camera = doc
            .entry("camera")
            .or_insert_with(toml_edit::table)
            .as_table_like_mut()
            .ok_or_else(|| CellFileError::NotATable {
                path: path.to_path_buf(),
                name: "camera",
            })?;
        for (key, value) in &calibration.camera {
            // Microseconds and parts per million are plenty.
            set(camera, key, Value::from((value * 1e6).round() / 1e6));
        }
    }
    Ok(doc.to_string())
}

/// Writes the calibration into the file; returns the backup's path.
pub fn write_calibration(path: &Path, calibration: &Calibration) -> Result<PathBuf, CellFileError> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| CellFileError::Io { path, source }
    };
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    let updated = with_calibration(&text, path, calibration)?;
    let mut backup = path.as_os_str().to_owned();
    backup.push(".bak");
    let backup = PathBuf::from(backup);
    std::fs::copy(path, &backup).map_err(io(&backup))?;
    let mut temporary = path.as_os_str().to_owned();
    temporary.push(".tmp");
    let temporary = PathBuf::from(temporary);
    std::fs::write(&temporary, updated).map_err(io(&temporary))?;
    std::fs::rename(&temporary, path).map_err(io(path))?;
    Ok(backup)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    const CELL: &str = r#"# A cell.
cell = "cell-1"

[robot]
model = "mover6"
# The tool.
t_flange_tool = { xyz = [0.0, 0.0, 0.10] }
# The camera: 50 mm below the tool axis.
t_flange_camera = { xyz = [0.05, 0.0, 0.0], rpy = [0.0, 0.0, -1.5707963267948966] } # guessed

[camera]
source = "sim"
"#;

    fn pose() -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(0.0512, -0.0031, 0.0007),
            UnitQuaternion::from_euler_angles(0.01, -0.02, -1.55),
        )
    }

    fn hand_eye_only() -> Calibration {
        Calibration {
            t_flange_camera: pose(),
            agreement: None,
            camera: Vec::new(),
        }
    }

    #[test]
    fn the_hand_eye_is_recorded_with_its_residual_and_reads_back() {
        let calibration = Calibration {
            agreement: Some(Agreement {
                residual_mm: 0.4321,
                residual_deg: 0.0567,
                views: 12,
            }),
            ..hand_eye_only()
        };
        let out = with_calibration(CELL, Path::new("cell.toml"), &calibration).unwrap();
        let f = tempfile::NamedTempFile::new().unwrap();
        std::fs::write(f.path(), &out).unwrap();
        let robot = edgetrace_cell::load_common(f.path()).unwrap().robot;
        let record = robot.calibrated_hand_eye.expect("recorded");
        assert_eq!((record.residual_mm, record.residual_deg), (0.432, 0.057));
        assert_eq!(record.views, 12);
        assert_eq!(record.transform(), robot.t_flange_camera);
        // Calibrated again: the record is replaced, not repeated.
        let again = with_calibration(&out, Path::new("cell.toml"), &calibration).unwrap();
        assert_eq!(again.matches("calibrated_hand_eye").count(), 1, "{again}");
    }

    #[test]
    fn rewrites_only_the_hand_eye_key() {
        let out = with_calibration(CELL, Path::new("cell.toml"), &hand_eye_only()).unwrap();
        // Every other line, comments included, is unchanged.
        let old: Vec<&str> = CELL.lines().collect();
        let new: Vec<&str> = out.lines().collect();
        assert_eq!(old.len(), new.len());
        let changed: Vec<usize> = (0..old.len()).filter(|&i| old[i] != new[i]).collect();
        assert_eq!(changed.len(), 1, "{out}");
        assert!(new[changed[0]].starts_with("t_flange_camera = {"), "{out}");
        assert!(new[changed[0]].ends_with("# guessed"), "{out}");
        // And it reads back as the pose, through the loader the services use.
        let f = tempfile::NamedTempFile::new().unwrap();
        std::fs::write(f.path(), &out).unwrap();
        let back = edgetrace_cell::load_common(f.path()).unwrap();
        let read = back.robot.t_flange_camera.isometry();
        assert!((read.translation.vector - pose().translation.vector).norm() < 1e-6);
        assert!(read.rotation.angle_to(&pose().rotation) < 1e-5);
    }

    #[test]
    fn the_camera_keys_are_added_or_replaced() {
        let calibration = Calibration {
            camera: vec![
                ("time_offset_s", 0.0612345678),
                ("depth_scale_error", -0.0123),
            ],
            ..hand_eye_only()
        };
        let out = with_calibration(CELL, Path::new("cell.toml"), &calibration).unwrap();
        let table: toml::Table = out.parse().unwrap();
        assert_eq!(table["camera"]["time_offset_s"].as_float(), Some(0.061235));
        assert_eq!(
            table["camera"]["depth_scale_error"].as_float(),
            Some(-0.0123)
        );
        assert_eq!(table["camera"]["source"].as_str(), Some("sim"));
        let again = Calibration {
            camera: vec![("time_offset_s", 0.05)],
            ..hand_eye_only()
        };
        let out = with_calibration(&out, Path::new("cell.toml"), &again).unwrap();
        let table: toml::Table = out.parse().unwrap();
        assert_eq!(table["camera"]["time_offset_s"].as_float(), Some(0.05));
        assert_eq!(
            table["camera"]["depth_scale_error"].as_float(),
            Some(-0.0123)
        );
        // A file without [camera] gets one.
        let bare = "[robot]\nmodel = \"mover6\"\n";
        let out = with_calibration(bare, Path::new("cell.toml"), &again).unwrap();
        let table: toml::Table = out.parse().unwrap();
        assert_eq!(table["camera"]["time_offset_s"].as_float(), Some(0.05));
    }

    #[test]
    fn writes_after_a_backup() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cell-1.toml");
        std::fs::write(&path, CELL).unwrap();
        let backup = write_calibration(&path, &hand_eye_only()).unwrap();
        assert_eq!(std::fs::read_to_string(&backup).unwrap(), CELL);
        let written = std::fs::read_to_string(&path).unwrap();
        assert_ne!(written, CELL);
        assert!(written.contains("# The camera: 50 mm below the tool axis."));
        assert!(!dir.path().join("cell-1.toml.tmp").exists());
    }

    #[test]
    fn bad_files_are_explained() {
        let p = Path::new("x.toml");
        let e = with_calibration("cell = \"c\"\n", p, &hand_eye_only()).unwrap_err();
        assert!(e.to_string().contains("no [robot] section"), "{e}");
        let e = with_calibration("[robot\n", p, &hand_eye_only()).unwrap_err();
        assert!(e.to_string().contains("not TOML"), "{e}");
        let e = with_calibration(
            "camera = 1\n[robot]\n",
            p,
            &Calibration {
                camera: vec![("time_offset_s", 0.05)],
                ..hand_eye_only()
            },
        )
        .unwrap_err();
        assert!(e.to_string().contains("camera is not a table"), "{e}");
        let e =
            write_calibration(Path::new("/nonexistent/cell.toml"), &hand_eye_only()).unwrap_err();
        assert!(e.to_string().contains("/nonexistent/cell.toml"), "{e}");
    }
}
