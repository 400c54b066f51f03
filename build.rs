//! Builds the host-side FMI logger shim (csrc/logger.c): a C-variadic function, which stable Rust
//! cannot define, used by the FMU importer in `src/host`.
fn main() {
    println!("cargo:rerun-if-changed=csrc/logger.c");
    cc::Build::new()
        .file("csrc/logger.c")
        .warnings(true)
        .compile("homeostat_logger");
}
