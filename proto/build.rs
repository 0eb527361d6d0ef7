//! Generates the message and service code from `proto/hippo.proto`, with the protoc binary that the
//! `protoc-bin-vendored` crate ships (no system protoc needed), plus a file descriptor set for gRPC
//! reflection.
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let protoc = protoc_bin_vendored::protoc_bin_path()?;
    // SAFETY (edition 2024 marks set_var unsafe): build scripts are single-threaded.
    unsafe { std::env::set_var("PROTOC", protoc) };
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    tonic_prost_build::configure()
        .file_descriptor_set_path(out.join("hippo_descriptor.bin"))
        .compile_protos(&["proto/hippo.proto"], &["proto"])?;
    println!("cargo::rerun-if-changed=proto/hippo.proto");
    Ok(())
}
