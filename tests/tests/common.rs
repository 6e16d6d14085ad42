#![allow(dead_code)] // each test file uses a different subset of these helpers
//! Helpers: find the workspace's binaries, run them, give each run its own mesh instance.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::Mutex;

/// Meshes run one at a time: each is six processes on a two-core machine, and a second mesh
/// beside it would only measure the machine, not the software.
pub static MESH: Mutex<()> = Mutex::new(());

/// target/<profile>/, where cargo put the binaries.
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test binary path");
    let dir = exe.parent().and_then(Path::parent).expect("target dir");
    for name in [
        "qolo",
        "qolo-sim",
        "qolo-sensors",
        "qolo-intent",
        "qolo-safety",
        "qolo-motor",
        "qolo-logger",
    ] {
        assert!(
            dir.join(name).exists(),
            "{} missing: run `cargo build --workspace --bins` before `cargo test`",
            dir.join(name).display()
        );
    }
    dir.to_path_buf()
}

/// The workspace root.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_path_buf()
}

/// A mesh instance name unique to this test run.
pub fn instance(tag: &str) -> String {
    format!("t{}-{tag}", std::process::id())
}

/// Runs a binary of the workspace.
pub fn run(bin: &str, args: &[&str]) -> Output {
    let mut cmd = Command::new(bin_dir().join(bin));
    cmd.args(args).current_dir(root()).env_remove("QOLO_CONFIG");
    // a test that dies takes its mesh with it
    qolo_mesh::die_with_parent(&mut cmd);
    cmd.output().expect("start binary")
}

/// Files this instance left in /dev/shm.
pub fn shm_leftovers(instance: &str) -> Vec<String> {
    let prefix = format!("iox2_{instance}_");
    std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with(&prefix))
                .collect()
        })
        .unwrap_or_default()
}
