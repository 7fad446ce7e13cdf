//! The deployment files under `deploy/config/` load with the loaders the services use, and every
//! config file `docker-compose.yml` names exists.

use edgetrace_arm_driver::service::ArmConfig;
use edgetrace_bus::BusConfig;
use edgetrace_camera::service::CameraConfig;
use edgetrace_detector::service::DetectorSection;
use edgetrace_gateway::config::GatewayConfig;
use edgetrace_planning::plan::TraceSettings;
use edgetrace_robot::base::BaseSettings;
use std::path::{Path, PathBuf};

/// Where the compose file mounts `deploy/config/`.
const MOUNT: &str = "/etc/edgetrace/";

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn config_dir() -> PathBuf {
    root().join("deploy/config")
}

/// The files in `deploy/config/` whose names start with `prefix` and end with `suffix`.
fn config_files(prefix: &str, suffix: &str) -> Vec<PathBuf> {
    let dir = config_dir();
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("reading {}: {e}", dir.display()))
        .map(|entry| entry.unwrap().path())
        .filter(|path| {
            path.file_name()
                .and_then(|name| name.to_str())
                .is_some_and(|name| name.starts_with(prefix) && name.ends_with(suffix))
        })
        .collect();
    files.sort();
    files
}

/// Builds the Zenoh config the services would open their session with, unless `ZENOH_CONFIG`
/// is set (it would replace the file's fields, so there would be nothing of the file to check).
fn check_zenoh(bus: &BusConfig, path: &Path) {
    if std::env::var_os("ZENOH_CONFIG").is_some_and(|v| !v.is_empty()) {
        return;
    }
    if let Err(e) = bus.to_zenoh() {
        panic!("{}: the Zenoh session config: {e}", path.display());
    }
}

#[test]
fn cell_files_load() {
    let files = config_files("cell-", ".toml");
    assert!(
        files.len() >= 2,
        "expected cell-*.toml files, found {files:?}"
    );
    let mut cells = Vec::new();
    for path in &files {
        let path = path.as_path();
        let common = edgetrace_cell::load_common(path).unwrap_or_else(|e| panic!("{e}"));
        check_zenoh(&common.bus, path);

        let camera: CameraConfig =
            edgetrace_cell::section(path, "camera").unwrap_or_else(|e| panic!("{e}"));
        assert!(
            camera.rate_hz > 0.0 && camera.rate_hz <= 90.0,
            "{}: [camera] rate_hz {}",
            path.display(),
            camera.rate_hz
        );
        if camera.source == "sim"
            && let Err(e) = edgetrace_sim::scene_by_name(&camera.scene)
        {
            panic!("{}: [camera] scene: {e}", path.display());
        }

        let detector: DetectorSection =
            edgetrace_cell::section(path, "detector").unwrap_or_else(|e| panic!("{e}"));
        if let Err(e) = detector.acute.validate() {
            panic!("{}: [detector] {e}", path.display());
        }
        if let Err(e) = detector.obtuse.validate() {
            panic!("{}: [detector.obtuse] {e}", path.display());
        }

        let trace: TraceSettings =
            edgetrace_cell::section(path, "trace").unwrap_or_else(|e| panic!("{e}"));
        if let Err(e) = trace.validate() {
            panic!("{}: {e}", path.display());
        }

        let base: Option<BaseSettings> =
            edgetrace_cell::section(path, "base").unwrap_or_else(|e| panic!("{e}"));
        if let Some(Err(e)) = base.map(|b| b.validate()) {
            panic!("{}: {e}", path.display());
        }

        // The camera and arm ranges are the ones their services check at start.
        let arm: ArmConfig = edgetrace_cell::section(path, "arm").unwrap_or_else(|e| panic!("{e}"));
        assert!(
            (50.0..=1000.0).contains(&arm.rate_hz) && arm.watchdog_s > 0.0,
            "{}: [arm] rate_hz {} / watchdog_s {}",
            path.display(),
            arm.rate_hz,
            arm.watchdog_s
        );

        // The file name says which cell it is.
        let stem = path.file_stem().unwrap().to_str().unwrap();
        assert_eq!(common.cell, stem, "{}: cell id", path.display());
        cells.push(common.cell);
    }
    cells.sort();
    cells.dedup();
    assert_eq!(
        cells.len(),
        files.len(),
        "cell ids are not unique: {cells:?}"
    );
}

#[test]
fn gateway_file_loads() {
    let path = config_dir().join("gateway.toml");
    let config = GatewayConfig::load(&path).unwrap_or_else(|e| panic!("{e:#}"));
    check_zenoh(&config.bus, &path);
}

#[test]
fn router_file_loads() {
    let path = config_dir().join("zenohd.json5");
    let bus = BusConfig {
        zenoh_config_file: Some(path.display().to_string()),
        ..BusConfig::default()
    };
    check_zenoh(&bus, &path);
}

#[test]
fn compose_references_existing_configs() {
    let path = root().join("docker-compose.yml");
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    let mut referenced = Vec::new();
    for line in text.lines() {
        // Comments are not configuration.
        let line = line.split(" #").next().unwrap_or_default();
        if line.trim_start().starts_with('#') {
            continue;
        }
        for (at, _) in line.match_indices(MOUNT) {
            let name: String = line[at + MOUNT.len()..]
                .chars()
                .take_while(|c| c.is_ascii_alphanumeric() || "._-".contains(*c))
                .collect();
            // `/etc/edgetrace:ro` and the like name the directory, not a file.
            if !name.is_empty() {
                referenced.push(name);
            }
        }
    }
    assert!(
        !referenced.is_empty(),
        "{} references no {MOUNT} files",
        path.display()
    );
    let missing: Vec<&String> = referenced
        .iter()
        .filter(|name| !config_dir().join(name).is_file())
        .collect();
    assert!(
        missing.is_empty(),
        "{} references files missing from deploy/config/: {missing:?}",
        path.display()
    );
}
