//! Cell files for the tests, built in code rather than pasted as TOML: [`CellFile::sim`] is the
//! simulated Mover6 cell every end-to-end test starts from, and each test changes only what
//! it is about (`.set("camera", "noise", "d435")`, `.base_at(x, y)`, a `[base]` section).

use std::path::{Path, PathBuf};
use toml::{Table, Value};

/// The D435's mount on the Mover6's flange in the simulated cells: 5 cm out, turned -90° about z.
const T_FLANGE_CAMERA_XYZ: [f64; 3] = [0.05, 0.0, 0.0];
const T_FLANGE_CAMERA_RPY: [f64; 3] = [0.0, 0.0, -std::f64::consts::FRAC_PI_2];

/// A cell file being built: a TOML document with the cell's sections.
#[derive(Clone, Debug)]
pub struct CellFile {
    doc: Table,
}

/// A pose as the cell file writes it: `{ xyz = [..], rpy = [..] }`.
pub fn pose(xyz: [f64; 3], rpy: [f64; 3]) -> Value {
    let mut table = Table::new();
    table.insert("xyz".into(), Value::from(xyz.to_vec()));
    table.insert("rpy".into(), Value::from(rpy.to_vec()));
    Value::Table(table)
}

impl CellFile {
    /// A simulated Mover6 cell tracing the 600 mm aerostructure edge at 40 mm/s, 10 cm off it,
    /// its camera at 10 Hz; each service listens on a port of its own and connects to `connect`.
    pub fn sim(cell: &str, connect: &[String]) -> Self {
        let file = Self { doc: Table::new() };
        file.set_top("cell", cell)
            .set("bus", "connect", connect.to_vec())
            .set("bus", "listen", vec!["tcp/127.0.0.1:0".to_string()])
            .set("robot", "model", "mover6")
            .set("robot", "t_flange_tool", pose([0.0, 0.0, 0.10], [0.0; 3]))
            .set(
                "robot",
                "t_flange_camera",
                pose(T_FLANGE_CAMERA_XYZ, T_FLANGE_CAMERA_RPY),
            )
            .set("camera", "source", "sim")
            .set("camera", "scene", "aerostructure-600")
            .set("camera", "rate_hz", 10.0)
            .set("trace", "standoff_m", 0.10)
            .set("trace", "tool_speed_m_s", 0.04)
    }

    /// Sets a top-level key (`cell`).
    pub fn set_top(mut self, key: &str, value: impl Into<Value>) -> Self {
        self.doc.insert(key.into(), value.into());
        self
    }

    /// Sets `key` in `[section]`, making the section if there is none.
    pub fn set(mut self, section: &str, key: &str, value: impl Into<Value>) -> Self {
        let table = self
            .doc
            .entry(section)
            .or_insert_with(|| Value::Table(Table::new()));
        table
            .as_table_mut()
            .unwrap_or_else(|| panic!("{section} is not a section"))
            .insert(key.into(), value.into());
        self
    }

    /// Puts the arm's base at (`x`, `y`) on the floor, world frame.
    pub fn base_at(self, x: f64, y: f64) -> Self {
        self.set("robot", "t_world_base", pose([x, y, 0.0], [0.0; 3]))
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(&self.doc).expect("a cell file is plain TOML")
    }

    /// Writes the file as `{dir}/{cell}.toml` and returns its path.
    pub fn write_in(&self, dir: &Path) -> PathBuf {
        let cell = self.doc["cell"]
            .as_str()
            .expect("a cell file names its cell");
        let path = dir.join(format!("{cell}.toml"));
        std::fs::write(&path, self.to_toml()).unwrap();
        path
    }
}
