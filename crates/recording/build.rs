//! Generates the Foxglove schema types from `proto/foxglove`, with their descriptor set (the
//! schema each Foxglove channel of a recording carries).

fn main() -> std::io::Result<()> {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../proto");
    let file = root.join("foxglove/foxglove.proto");
    // `proto/foxglove` also holds the two well-known types the schemas use, so protoc needs no
    // well-known-type includes of its own.
    let include = root.join("foxglove");
    for rel in [
        "foxglove.proto",
        "google/protobuf/timestamp.proto",
        "google/protobuf/duration.proto",
    ] {
        println!("cargo:rerun-if-changed={}", include.join(rel).display());
    }
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR").expect("cargo sets OUT_DIR"));
    prost_build::Config::new()
        .file_descriptor_set_path(out.join("foxglove.bin"))
        .compile_protos(&[file], &[root, include])
}
