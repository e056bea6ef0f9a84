//! Compiles `proto/*.proto` with protox (pure Rust, no `protoc`) into one
//! binary FileDescriptorSet (imports included, source info left out) at
//! `$OUT_DIR/grainflow.fds`, embedded by `src/proto.rs`, and generates the
//! Rust message types from the same descriptors with prost-build
//! (`$OUT_DIR/grainflow.rs`, `foxglove.rs`, `google.protobuf.rs`; the
//! `.proto` comments become their doc comments).

use std::path::PathBuf;

fn main() {
    let files = ["grainflow.proto", "foxglove/PointCloud.proto"];
    for f in files {
        println!("cargo:rerun-if-changed=proto/{f}");
    }
    let mut compiler = match protox::Compiler::new(["proto"]) {
        Ok(c) => c,
        Err(e) => panic!("protox: {e}"),
    };
    compiler.include_imports(true).include_source_info(false);
    if let Err(e) = compiler.open_files(files) {
        // A build script reports errors by failing; the message names the file.
        panic!("compiling schemas/proto: {e:?}");
    }
    let out = PathBuf::from(std::env::var_os("OUT_DIR").expect("OUT_DIR is set by cargo"));
    let path = out.join("grainflow.fds");
    std::fs::write(&path, compiler.encode_file_descriptor_set())
        .unwrap_or_else(|e| panic!("writing {}: {e}", path.display()));
    // The code generator gets the comments too (they become doc comments).
    // google.protobuf.Timestamp is generated as well (no prost-types at run
    // time).
    let fds = compiler.include_source_info(true).file_descriptor_set();
    if let Err(e) = prost_build::Config::new()
        .compile_well_known_types()
        .out_dir(&out)
        .compile_fds(fds)
    {
        panic!("generating the protobuf message types: {e}");
    }
}
