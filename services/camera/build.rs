//! Build script: how binaries that link librealsense2 (the `realsense` feature) find it at run
//! time. realsense-sys links `realsense2` as pkg-config describes it; this script adds what the
//! linker of the final binaries needs beyond that:
//!
//! - an rpath to each library folder the `.pc` names, so the binaries run without
//!   LD_LIBRARY_PATH (nothing for a system install in the linker's default folders);
//! - for the shim over the pyrealsense2 wheel (scripts/librealsense-shim.sh; its `.pc` sets
//!   `edgetrace_shim`), the libpython the wheel's module needs, linked without `--as-needed`:
//!   no symbol of the binary itself comes from libpython, so the linker would otherwise drop it
//!   and the module would fail to load (a plain link leaves its Python symbols unresolved).
//!
//! The flags apply to this crate's own tests here and are handed to dependents that link it
//! through the `links` metadata (`DEP_EDGETRACE_REALSENSE_LINK_ARGS`, separated by `\x1f`); the
//! `edgetrace` binary's build script applies them there.

use std::process::Command;

/// `pkg-config <args> realsense2`, its output trimmed; `None` when pkg-config fails.
fn pkg_config(args: &[&str]) -> Option<String> {
    let program = std::env::var("PKG_CONFIG").unwrap_or_else(|_| "pkg-config".into());
    let output = Command::new(program)
        .args(args)
        .arg("realsense2")
        .output()
        .ok()?;
    output
        .status
        .success()
        .then(|| String::from_utf8_lossy(&output.stdout).trim().to_string())
}

fn main() {
    println!("cargo::rerun-if-changed=build.rs");
    for var in ["PKG_CONFIG", "PKG_CONFIG_PATH", "PKG_CONFIG_LIBDIR"] {
        println!("cargo::rerun-if-env-changed={var}");
    }
    if std::env::var_os("CARGO_FEATURE_REALSENSE").is_none() {
        return;
    }
    let Some(pc_dir) = pkg_config(&["--variable=pcfiledir"]) else {
        panic!(
            "librealsense2 not found: pkg-config knows no `realsense2`. Run \
             scripts/install-deps.sh (`make demo` and `make test` do): it uses a system \
             librealsense2 where there is one and otherwise makes a realsense2.pc shim over the \
             pyrealsense2 wheel. Or build edgetrace-camera without its `realsense` feature."
        );
    };
    println!("cargo::rerun-if-changed={pc_dir}/realsense2.pc");

    let lib_dirs: Vec<String> = pkg_config(&["--libs-only-L"])
        .unwrap_or_default()
        .split_whitespace()
        .filter_map(|flag| flag.strip_prefix("-L"))
        .map(str::to_string)
        .collect();
    let mut args: Vec<String> = lib_dirs.iter().map(|d| format!("-Wl,-rpath,{d}")).collect();
    if pkg_config(&["--variable=edgetrace_shim"]).is_some_and(|v| !v.is_empty()) {
        let python = pkg_config(&["--variable=python_link"])
            .filter(|v| !v.is_empty())
            .expect(
                "the realsense2.pc shim names no python_link: run scripts/install-deps.sh again",
            );
        args.push("-Wl,--no-as-needed".into());
        args.extend(lib_dirs.iter().map(|d| format!("-L{d}")));
        args.push(format!("-l{python}"));
        args.push("-Wl,--as-needed".into());
    }
    for arg in &args {
        println!("cargo::rustc-link-arg={arg}");
    }
    println!("cargo::metadata=link_args={}", args.join("\x1f"));
}
