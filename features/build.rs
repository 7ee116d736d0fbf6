//! Compiles the vendored ONNX schema with protox (no `protoc` needed): model
//! files are checked against the contract, and written by the exporter,
//! without a Python toolchain.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=proto");
    let fds = protox::compile(["onnx/onnx.proto"], ["proto"])?;
    prost_build::Config::new().compile_fds(fds)?;
    Ok(())
}
