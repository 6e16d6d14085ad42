//! Builds the wall-clock shim (`shim/wallclock_step.c`) as a shared object that `qolo up`
//! embeds and preloads into the processes of `clock_step` scenarios.

use std::path::PathBuf;
use std::process::Command;

fn main() {
    let src = "shim/wallclock_step.c";
    println!("cargo:rerun-if-changed={src}");
    let out = PathBuf::from(std::env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"))
        .join("libqolo_wallclock.so");
    let compiler = cc::Build::new().get_compiler();
    let status = Command::new(compiler.path())
        .args(["-shared", "-fPIC", "-O2", "-Wall", "-o"])
        .arg(&out)
        .arg(src)
        .arg("-ldl")
        .status()
        .unwrap_or_else(|e| panic!("cannot run the C compiler {:?}: {e}", compiler.path()));
    assert!(status.success(), "building {src} failed");
}
