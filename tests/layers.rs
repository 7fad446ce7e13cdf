//! The crate layers of ARCHITECTURE.md, kept: every workspace package has its layer in
//! [`LAYERS`] (the table of ARCHITECTURE.md, top first), and no package depends on one of a
//! lower layer. Packages of one layer may depend on each other. Inside each package, no module
//! names (`crate::…`) a module that names it back, directly or round a longer circle.
//!
//! Normal and build dependencies count. Dev-dependencies do not: they build only a package's
//! own tests and benches, never what depends on the package, so a library's end-to-end test
//! may start a service (none does today). The workspace comes from `cargo metadata
//! --no-deps`; a dependency is a workspace package's when it has a path and a workspace
//! package's name.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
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

/// The workspace's `cargo metadata --no-deps`.
fn metadata() -> Value {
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
    serde_json::from_slice(&output.stdout).expect("cargo metadata's JSON")
}

/// The modules of a crate's code that `text` (one file's code) names: each `crate::x`, and each
/// first name of a `crate::{x, y::z}` group. Its tests (from the first `#[cfg(test)]` on) and
/// comments are left out: they may name what they like.
fn named_modules(text: &str) -> BTreeSet<String> {
    let code = text.split("#[cfg(test)]").next().unwrap_or_default();
    let code: String = code
        .lines()
        .map(|line| line.split("//").next().unwrap_or_default())
        .collect::<Vec<_>>()
        .join("\n");
    let ident = |s: &str| -> String {
        s.trim_start()
            .chars()
            .take_while(|c| c.is_alphanumeric() || *c == '_')
            .collect()
    };
    let mut named = BTreeSet::new();
    for (at, _) in code.match_indices("crate::") {
        let rest = &code[at + "crate::".len()..];
        if let Some(group) = rest.strip_prefix('{') {
            // The first name of each path at the group's own depth.
            let (mut depth, mut start) = (0usize, true);
            for (i, c) in group.char_indices() {
                match c {
                    '{' => depth += 1,
                    '}' if depth == 0 => break,
                    '}' => depth -= 1,
                    ',' if depth == 0 => start = true,
                    c if start && !c.is_whitespace() => {
                        start = false;
                        named.insert(ident(&group[i..]));
                    }
                    _ => {}
                }
            }
        } else {
            named.insert(ident(rest));
        }
    }
    named.retain(|m| !m.is_empty() && m != "self");
    named
}

/// Every top-level module of the crate whose root is in `src`, and the modules it names.
fn module_graph(src: &Path) -> BTreeMap<String, BTreeSet<String>> {
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    let mut dirs = vec![src.to_path_buf()];
    while let Some(dir) = dirs.pop() {
        for entry in std::fs::read_dir(&dir).expect("reading a source directory") {
            let path = entry.expect("a directory entry").path();
            if path.is_dir() {
                dirs.push(path);
                continue;
            }
            if path.extension().is_none_or(|e| e != "rs") {
                continue;
            }
            let relative = path.strip_prefix(src).expect("under the source root");
            let first = relative.components().next().expect("a file name");
            let module = Path::new(first.as_os_str())
                .file_stem()
                .expect("a file stem")
                .to_string_lossy()
                .into_owned();
            if module == "lib" || module == "main" {
                continue;
            }
            let text = std::fs::read_to_string(&path).expect("reading a source file");
            let named = graph.entry(module.clone()).or_default();
            named.extend(named_modules(&text).into_iter().filter(|m| *m != module));
        }
    }
    graph
}

/// The module circles of `graph`, each as the path round it (`a → b → a`), each circle once.
fn circles(graph: &BTreeMap<String, BTreeSet<String>>) -> Vec<String> {
    let mut found: BTreeMap<BTreeSet<String>, String> = BTreeMap::new();
    for start in graph.keys() {
        // Depth-first from `start`, keeping the path, until it comes back.
        let mut stack = vec![(start.clone(), vec![start.clone()])];
        let mut visited = BTreeSet::new();
        while let Some((module, path)) = stack.pop() {
            for next in graph.get(&module).into_iter().flatten() {
                if next == start {
                    let members: BTreeSet<String> = path.iter().cloned().collect();
                    found
                        .entry(members)
                        .or_insert_with(|| format!("{} → {start}", path.join(" → ")));
                } else if graph.contains_key(next) && visited.insert(next.clone()) {
                    let mut longer = path.clone();
                    longer.push(next.clone());
                    stack.push((next.clone(), longer));
                }
            }
        }
    }
    found.into_values().collect()
}

/// The directory of each workspace package's library or binary root.
fn source_roots(metadata: &Value) -> Vec<(String, PathBuf)> {
    let mut roots = Vec::new();
    for package in metadata["packages"].as_array().expect("packages") {
        for target in package["targets"].as_array().expect("targets") {
            let kinds = target["kind"].as_array().expect("target kinds");
            if !kinds.iter().any(|k| k == "lib" || k == "bin") {
                continue;
            }
            let root = Path::new(target["src_path"].as_str().expect("a source path"));
            let dir = root
                .parent()
                .expect("a root file's directory")
                .to_path_buf();
            let name = package["name"].as_str().unwrap_or_default().to_string();
            if !roots.iter().any(|(_, d)| *d == dir) {
                roots.push((name, dir));
            }
        }
    }
    roots
}

#[test]
fn no_module_of_a_crate_names_a_module_that_names_it_back() {
    let roots = source_roots(&metadata());
    assert!(roots.len() > 10, "only {} crate roots", roots.len());
    let mut found = Vec::new();
    for (package, src) in &roots {
        for circle in circles(&module_graph(src)) {
            found.push(format!("{package}: {circle}"));
        }
    }
    assert!(
        found.is_empty(),
        "module circles (each module names the next, `crate::…`, outside its tests):\n  {}",
        found.join("\n  ")
    );
}

#[test]
fn the_circle_check_follows_groups_and_longer_circles_and_skips_tests_and_comments() {
    let named = named_modules(
        "use crate::a::X;\nuse crate::{b::{self, Y}, c};\n// crate::d\nlet _ = crate::e::f();\n\
         #[cfg(test)]\nmod tests { use crate::g; }",
    );
    assert_eq!(
        named,
        BTreeSet::from(["a", "b", "c", "e"].map(String::from))
    );
    let graph = |edges: &[(&str, &[&str])]| -> BTreeMap<String, BTreeSet<String>> {
        edges
            .iter()
            .map(|(m, to)| (m.to_string(), to.iter().map(|t| t.to_string()).collect()))
            .collect()
    };
    assert_eq!(
        circles(&graph(&[
            ("tracer", &["motion", "error"]),
            ("motion", &["splice"]),
            ("splice", &["tracer"]),
            ("error", &[]),
        ])),
        ["motion → splice → tracer → motion"]
    );
    assert!(circles(&graph(&[("tracer", &["motion"]), ("motion", &["error"])])).is_empty());
}

#[test]
fn every_workspace_crate_depends_only_on_its_own_layer_or_the_layers_above() {
    let metadata = metadata();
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
