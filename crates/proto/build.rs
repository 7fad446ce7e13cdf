//! Generates the message types from the single source of truth in `proto/edgetrace/v1`.

fn main() -> std::io::Result<()> {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../proto");
    let files: Vec<_> = ["common", "camera", "detector", "arm", "trace"]
        .iter()
        .map(|name| root.join(format!("edgetrace/v1/{name}.proto")))
        .collect();
    for file in &files {
        println!("cargo:rerun-if-changed={}", file.display());
    }
    // The descriptor set (with imports) is what an MCAP recording carries as each channel's
    // protobuf schema.
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR").expect("cargo sets OUT_DIR"));
    prost_build::Config::new()
        .file_descriptor_set_path(out.join("edgetrace.v1.bin"))
        // A frame's images decode as `Bytes` (one copy out of the received buffer instead of
        // two for a `Vec<u8>`: megabytes a frame) and clone for free.
        .bytes([".edgetrace.v1.RgbdFrame"])
        .compile_protos(&files, &[root])
}
