//! The crate layers of ARCHITECTURE.md, kept: every workspace package has its layer in
//! [`LAYERS`] (the table of ARCHITECTURE.md, top first), and no package depends on one of a
//! lower layer. Packages of one layer may depend on each other.
//!
//! Normal and build dependencies count. Dev-dependencies do not: they build only a package's
//! own tests and benches, never what depends on the package, so a library's end-to-end test
//! may start a service (none does today). The workspace comes from `cargo metadata
//! --no-deps`; a dependency is a workspace package's when it has a path and a workspace
//! package's name.

use std::collections::BTreeMap;
use std::process::Command;

use serde_json::Value;

/// The layers, top first, and their packages: ARCHITECTURE.md's table, and the root binary
/// last. The tools (`edgetrace eval`, `edgetrace calibrate`) are libraries under `crates/` and
/// sit above the services, so no crate under `crates/` may depend on a service.
const LAYERS: &[(&str, &[&str])] = &[
    ("vocabulary", &["edgetrace-proto", "edgetrace-bus"]),
    ("geometry", &["edgetrace-optics", "edgetrace-robot"]),
    ("configuration", &["edgetrace-cell"]),
    ("planning", &["edgetrace-planning"]),
    ("arm link", &["edgetrace-arm-client", "edgetrace-accuracy"]),
    ("robot protocols", &["edgetrace-cri", "edgetrace-ros2"]),
    ("simulation", &["edgetrace-sim"]),
    ("recording", &["edgetrace-recording"]),
    ("detection", &["edgetrace-detect"]),
    ("tools", &["edgetrace-eval", "edgetrace-calibration"]),
    (
        "services",
        &[
            "edgetrace-camera",
            "edgetrace-detector",
            "edgetrace-kinematics",
            "edgetrace-arm-driver",
            "edgetrace-gateway",
        ],
    ),
    ("binary", &["edgetrace"]),
];

/// A dependency on another workspace package.
#[derive(Debug, Clone, PartialEq)]
struct Dependency {
    name: String,
    /// `None` for a normal dependency, else cargo's kind: `"dev"` or `"build"`.
    kind: Option<String>,
}

/// One workspace package and its dependencies on workspace packages.
#[derive(Debug, Clone, PartialEq)]
struct Package {
    name: String,
    dependencies: Vec<Dependency>,
}

/// The workspace's packages from `cargo metadata --format-version 1 --no-deps` output.
fn packages(metadata: &Value) -> Vec<Package> {
    let listed = metadata["packages"]
        .as_array()
        .expect("cargo metadata has a packages array");
    let names: Vec<&str> = listed
        .iter()
        .map(|p| p["name"].as_str().expect("a package has a name"))
        .collect();
    listed
        .iter()
        .map(|p| Package {
            name: p["name"].as_str().unwrap_or_default().to_string(),
            dependencies: p["dependencies"]
                .as_array()
                .expect("a package has a dependencies array")
                .iter()
                .filter(|d| d["path"].is_string())
                .filter_map(|d| {
                    let name = d["name"].as_str()?;
                    names.contains(&name).then(|| Dependency {
                        name: name.to_string(),
                        kind: d["kind"].as_str().map(str::to_string),
                    })
                })
                .collect(),
        })
        .collect()
}

/// What breaks the layers, one line each: a package missing from `layers`, a package of
/// `layers` not in the workspace, and a normal or build dependency on a lower layer.
fn violations(packages: &[Package], layers: &[(&str, &[&str])]) -> Vec<String> {
    let layer_of: BTreeMap<&str, (usize, &str)> = layers
        .iter()
        .enumerate()
        .flat_map(|(rank, (layer, names))| names.iter().map(move |n| (*n, (rank, *layer))))
        .collect();
    let mut found = Vec::new();
    for (name, (_, layer)) in &layer_of {
        if !packages.iter().any(|p| p.name == *name) {
            found.push(format!(
                "{name} is in the layer table ({layer}) but not in the workspace"
            ));
        }
    }
    for package in packages {
        let Some(&(rank, layer)) = layer_of.get(package.name.as_str()) else {
            found.push(format!(
                "{} is a workspace package missing from the layer table",
                package.name
            ));
            continue;
        };
        for dependency in &package.dependencies {
            if dependency.kind.as_deref() == Some("dev") {
                continue;
            }
            if let Some(&(dep_rank, dep_layer)) = layer_of.get(dependency.name.as_str())
                && dep_rank > rank
            {
                found.push(format!(
                    "{} ({layer}) depends on {} ({dep_layer}), a lower layer{}",
                    package.name,
                    dependency.name,
                    match dependency.kind.as_deref() {
                        Some("build") => " (build dependency)",
                        _ => "",
                    }
                ));
            }
        }
    }
    found
}

#[test]
fn every_workspace_crate_depends_only_on_its_own_layer_or_the_layers_above() {
    let output = Command::new(env!("CARGO"))
        .args(["metadata", "--format-version", "1", "--no-deps"])
        .arg("--manifest-path")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/Cargo.toml"))
        .output()
        .expect("running cargo metadata");
    assert!(
        output.status.success(),
        "cargo metadata failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let metadata: Value = serde_json::from_slice(&output.stdout).expect("cargo metadata's JSON");
    let packages = packages(&metadata);
    assert!(
        packages.len() > 10,
        "only {} workspace packages",
        packages.len()
    );
    let found = violations(&packages, LAYERS);
    assert!(
        found.is_empty(),
        "the crate layers (ARCHITECTURE.md, tests/layers.rs) are broken:\n  {}",
        found.join("\n  ")
    );
}

#[test]
fn the_check_names_a_dependency_on_a_lower_layer_and_a_crate_missing_from_the_table() {
    let layers: &[(&str, &[&str])] = &[
        ("top", &["lib-a", "lib-b"]),
        ("bottom", &["service", "gone"]),
    ];
    let dependency = |name: &str, kind: Option<&str>| Dependency {
        name: name.to_string(),
        kind: kind.map(str::to_string),
    };
    let packages = [
        Package {
            name: "lib-a".into(),
            dependencies: vec![
                dependency("lib-b", None),
                dependency("service", Some("dev")),
            ],
        },
        Package {
            name: "lib-b".into(),
            dependencies: vec![dependency("service", Some("build"))],
        },
        Package {
            name: "service".into(),
            dependencies: vec![dependency("lib-a", None)],
        },
        Package {
            name: "stray".into(),
            dependencies: vec![],
        },
    ];
    assert_eq!(
        violations(&packages, layers),
        [
            "gone is in the layer table (bottom) but not in the workspace",
            "lib-b (top) depends on service (bottom), a lower layer (build dependency)",
            "stray is a workspace package missing from the layer table",
        ]
    );
}

#[test]
fn only_path_dependencies_on_workspace_packages_are_read_from_the_metadata() {
    let metadata = serde_json::json!({"packages": [
        {"name": "lib", "dependencies": [
            {"name": "service", "kind": "dev", "path": "/w/service"},
            {"name": "serde", "kind": null},
            {"name": "proto", "kind": null, "path": "/w/proto"},
        ]},
        {"name": "proto", "dependencies": []},
        {"name": "service", "dependencies": [
            {"name": "lib", "kind": "build", "path": "/w/lib"},
        ]},
    ]});
    let dep = |kind: Option<&str>, name: &str| Dependency {
        name: name.to_string(),
        kind: kind.map(str::to_string),
    };
    assert_eq!(
        packages(&metadata),
        [
            Package {
                name: "lib".into(),
                dependencies: vec![dep(Some("dev"), "service"), dep(None, "proto")],
            },
            Package {
                name: "proto".into(),
                dependencies: vec![],
            },
            Package {
                name: "service".into(),
                dependencies: vec![dep(Some("build"), "lib")],
            },
        ]
    );
}
