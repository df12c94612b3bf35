//! Puts `memory.x` where the linker finds it and rebuilds when it or the
//! reference data change.
use std::{env, fs, path::PathBuf};

fn main() {
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("OUT_DIR"));
    fs::copy("memory.x", out.join("memory.x")).expect("copy memory.x");
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rerun-if-changed=memory.x");
    println!("cargo:rerun-if-changed=data/planar.bin");
    println!("cargo:rerun-if-changed=data/justin.bin");
    println!("cargo:rerun-if-changed=data/panda.bin");
    if env::var_os("CARGO_FEATURE_DEFMT").is_some() {
        // defmt's linker script (the interned strings of the log frames).
        println!("cargo:rustc-link-arg=-Tdefmt.x");
    }
}
