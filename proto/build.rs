//! Compiles `proto/pour/v1/*.proto` with protox (pure Rust, so no `protoc` is
//! needed on the machine) and writes both the prost types and the encoded
//! `FileDescriptorSet`, which the crate embeds for MCAP schemas and clients.

use std::path::PathBuf;

const FILES: &[&str] = &[
    "pour/v1/sensors.proto",
    "pour/v1/estimate.proto",
    "pour/v1/container.proto",
    "pour/v1/control.proto",
    "pour/v1/cell.proto",
];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=proto");
    let out_dir = PathBuf::from(std::env::var("OUT_DIR")?);
    let descriptors = protox::compile(FILES, ["proto"])?;
    let encoded = prost::Message::encode_to_vec(&descriptors);
    std::fs::write(out_dir.join("pour_v1_descriptor.bin"), encoded)?;
    prost_build::Config::new()
        .enable_type_names()
        // Deterministic encoding of maps (reproducible datasets).
        .btree_map(["."])
        .compile_fds(descriptors)?;
    Ok(())
}
