//! End-to-end tests live in tests/; this crate holds only what their harnesses share.

use std::io::Write;

/// Where the harnesses list their "not measured" reruns: `target/not-measured.txt` of the
/// workspace. cargo shows a passing test's output only when it fails, so `.ci/run` prints
/// this file after the tests: every rerun is listed, passed or not.
pub fn not_measured_log() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/not-measured.txt")
}

/// Says a "not measured: <why>; running it once more" line: on stderr, and appended to
/// [`not_measured_log`] (a line each; nothing fails if the file cannot be written).
pub fn say_not_measured(line: &str) {
    eprintln!("{line}");
    let path = not_measured_log();
    if let Some(dir) = path.parent() {
        let _ = std::fs::create_dir_all(dir);
    }
    if let Ok(mut f) = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
    {
        let _ = writeln!(f, "{line}");
    }
}
