//! Build script of the `edgetrace` package: applies to its binary and tests the run-time link
//! flags the camera crate's build script worked out for librealsense2 (an rpath to the library,
//! and for the pyrealsense2 wheel shim the libpython its module needs; see
//! services/camera/build.rs). Nothing when the camera is built without librealsense.

fn main() {
    println!("cargo::rerun-if-changed=build.rs");
    if let Some(args) = std::env::var_os("DEP_EDGETRACE_REALSENSE_LINK_ARGS") {
        for arg in args
            .to_string_lossy()
            .split('\x1f')
            .filter(|a| !a.is_empty())
        {
            println!("cargo::rustc-link-arg={arg}");
        }
    }
}
