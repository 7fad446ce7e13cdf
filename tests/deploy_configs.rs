//! The deployment files under `deploy/config/` load with the loaders the services use, every
//! config file `docker-compose.yml` names exists, and every container is given its own TLS
//! files and no other: the files its config names under `/run/secrets/` are among the secrets
//! compose mounts for it, and those are exactly the CA certificate and its own certificate and
//! key, from `deploy/certs/` (never the CA's key).

use edgetrace_arm_driver::service::ArmConfig;
use edgetrace_bus::BusConfig;
use edgetrace_camera::service::CameraConfig;
use edgetrace_detect::DetectorSection;
use edgetrace_gateway::config::GatewayConfig;
use edgetrace_planning::plan::TraceSettings;
use edgetrace_robot::base::BaseSettings;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Where the compose file mounts `deploy/config/`.
const MOUNT: &str = "/etc/edgetrace/";
/// Where compose mounts a container's secrets (its TLS files), each by its name.
const SECRETS: &str = "/run/secrets/";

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

/// What `docker-compose.yml` says of one service: its command and the secrets it is given.
#[derive(Debug, Default)]
struct ComposeService {
    command: Vec<String>,
    secrets: Vec<String>,
}

/// The parts of `docker-compose.yml` the secrets checks read: each service's `command` and
/// `secrets` (flow lists, `[a, b]`), and the top-level `secrets`' files (`name: {file: path}`).
/// The file keeps to that form so that it can be read without a YAML library; anything else
/// under those keys fails here, naming the line.
#[derive(Debug, Default)]
struct Compose {
    services: BTreeMap<String, ComposeService>,
    secret_files: BTreeMap<String, String>,
}

/// `[a, "b", c]` as its items.
fn flow_list(value: &str, line: &str) -> Vec<String> {
    let inner = value
        .strip_prefix('[')
        .and_then(|v| v.strip_suffix(']'))
        .unwrap_or_else(|| panic!("docker-compose.yml: expected a flow list `[...]`: {line:?}"));
    inner
        .split(',')
        .map(|item| item.trim().trim_matches('"').to_string())
        .filter(|item| !item.is_empty())
        .collect()
}

fn read_compose() -> Compose {
    let path = root().join("docker-compose.yml");
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    let mut compose = Compose::default();
    let (mut section, mut service) = (String::new(), None::<String>);
    for raw in text.lines() {
        let line = raw.split(" #").next().unwrap_or_default().trim_end();
        if line.trim_start().starts_with('#') || line.trim().is_empty() {
            continue;
        }
        let indent = line.len() - line.trim_start().len();
        let Some((key, value)) = line.trim_start().split_once(':') else {
            continue;
        };
        let value = value.trim();
        match (indent, section.as_str()) {
            (0, _) => {
                section = key.to_string();
                service = None;
            }
            (2, "services") => {
                service = Some(key.to_string());
                compose.services.entry(key.to_string()).or_default();
            }
            (4, "services") => {
                let entry = compose.services.get_mut(service.as_ref().unwrap()).unwrap();
                match key {
                    "command" => entry.command = flow_list(value, raw),
                    "secrets" => entry.secrets = flow_list(value, raw),
                    _ => {}
                }
            }
            (2, "secrets") => {
                let file = value
                    .strip_prefix("{file:")
                    .and_then(|v| v.strip_suffix('}'))
                    .unwrap_or_else(|| {
                        panic!("docker-compose.yml: expected `name: {{file: path}}`: {raw:?}")
                    });
                compose
                    .secret_files
                    .insert(key.to_string(), file.trim().to_string());
            }
            _ => {}
        }
    }
    compose
}

/// Every `/run/secrets/...` path a config file names outside its comments (`#` in TOML, `//`
/// in JSON5), `{service}` filled in with `service`.
fn secrets_named(path: &Path, service: &str) -> BTreeSet<String> {
    let text =
        std::fs::read_to_string(path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    let comment = if path.extension().is_some_and(|e| e == "toml") {
        "#"
    } else {
        "//"
    };
    let mut named = BTreeSet::new();
    for line in text.lines() {
        let line = line.split(comment).next().unwrap_or_default();
        for (at, _) in line.match_indices(SECRETS) {
            let name: String = line[at + SECRETS.len()..]
                .chars()
                .take_while(|c| c.is_ascii_alphanumeric() || "._-{}".contains(*c))
                .collect();
            named.insert(name.replace("{service}", service));
        }
    }
    named
}

/// The `[bus.tls]` files a service's loaded config names, `{service}` filled in.
fn bus_tls_files(bus: &BusConfig, service: &str, path: &Path) -> Vec<String> {
    let tls = bus
        .tls
        .as_ref()
        .unwrap_or_else(|| panic!("{}: no [bus.tls]: the stack's bus is TLS", path.display()));
    [&tls.root_ca, &tls.certificate, &tls.private_key]
        .into_iter()
        .map(|file| file.replace("{service}", service))
        .collect()
}

#[test]
fn each_container_gets_its_own_tls_files_and_its_config_names_only_those() {
    let compose = read_compose();
    assert!(
        compose.services.len() >= 3,
        "docker-compose.yml: services not found: {compose:?}"
    );
    let mut used = BTreeSet::new();
    for (name, service) in &compose.services {
        // A container's certificate is named as its service: router, gateway, cell-1-camera.
        let own: BTreeSet<String> = [
            "ca.pem".to_string(),
            format!("{name}.pem"),
            format!("{name}.key"),
        ]
        .into();
        let given: BTreeSet<String> = service.secrets.iter().cloned().collect();
        assert_eq!(given, own, "{name}: the secrets compose gives it");
        used.extend(given);

        // The config file its command names, and the service it runs (`{service}` in paths).
        let config = service
            .command
            .iter()
            .find_map(|arg| arg.strip_prefix(MOUNT))
            .unwrap_or_else(|| {
                panic!(
                    "{name}: its command names no {MOUNT} config: {:?}",
                    service.command
                )
            });
        let path = config_dir().join(config);
        let runs = service.command[0].as_str();
        let mut named = secrets_named(&path, runs);
        if config.ends_with(".toml") {
            let bus = if runs == "gateway" {
                GatewayConfig::load(&path)
                    .unwrap_or_else(|e| panic!("{e:#}"))
                    .bus
            } else {
                edgetrace_cell::load_common(&path)
                    .unwrap_or_else(|e| panic!("{e}"))
                    .bus
            };
            for file in bus_tls_files(&bus, runs, &path) {
                let secret = file.strip_prefix(SECRETS).unwrap_or_else(|| {
                    panic!("{}: [bus.tls] names {file}, which compose does not mount: not under {SECRETS}", path.display())
                });
                named.insert(secret.to_string());
            }
        }
        assert!(
            !named.is_empty(),
            "{}: names no {SECRETS} file ({name} would have no certificate)",
            path.display()
        );
        let missing: Vec<&String> = named.difference(&own).collect();
        assert!(
            missing.is_empty(),
            "{}, as {name}'s config, names {missing:?} under {SECRETS}: compose gives {name} only {own:?}",
            path.display()
        );
    }
    for (secret, file) in &compose.secret_files {
        assert_eq!(
            file,
            &format!("./deploy/certs/{secret}"),
            "docker-compose.yml: secret {secret}'s file"
        );
        assert_ne!(
            secret, "ca.key",
            "docker-compose.yml: the CA's key is a secret"
        );
    }
    let declared: BTreeSet<String> = compose.secret_files.keys().cloned().collect();
    assert_eq!(
        used, declared,
        "docker-compose.yml: the secrets the services use and the ones declared"
    );
}
