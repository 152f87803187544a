//! Compiles proto/petrel/v1/*.proto with protox (no protoc needed) and
//! prost-build, and keeps the compiled FileDescriptorSet (`petrel.fds` in
//! OUT_DIR) for recordings: an MCAP channel's protobuf schema is that set.
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).to_path_buf();
    let file = root.join("petrel/v1/petrel.proto");
    println!("cargo:rerun-if-changed={}", file.display());
    let fds = protox::compile([&file], [&root])?;
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(out.join("petrel.fds"), prost::Message::encode_to_vec(&fds))?;
    prost_build::Config::new().compile_fds(fds)?;
    Ok(())
}
