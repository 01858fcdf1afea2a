//! Generates the gRPC code and the reflection descriptor set from `proto/` with protox,
//! a pure-Rust protobuf compiler, so no system `protoc` is needed.

use std::{env, fs, path::PathBuf};

use prost::Message as _;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // The proto files stay at the repository root, where every client generates from.
    // Read at run time: a build script compiled in another checkout (a moved worktree,
    // a copied target directory) must still look in this one.
    let root = format!("{}/../../proto", env::var("CARGO_MANIFEST_DIR")?);
    let proto = format!("{root}/adaspace/v1/action_space.proto");
    println!("cargo:rerun-if-changed={root}");
    let fds = protox::compile([proto], [root])?;
    let out_dir = PathBuf::from(env::var("OUT_DIR")?);
    fs::write(out_dir.join("adaspace_descriptor.bin"), fds.encode_to_vec())?;
    tonic_prost_build::configure().build_client(true).build_server(true).compile_fds(fds)?;
    Ok(())
}
