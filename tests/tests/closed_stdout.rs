//! `qolo` with its stdout closed (`qolo up | head -1`): no panic, and the mesh still stops
//! cleanly, leaving no process and no shared memory behind.

mod common;
use common::*;
use std::process::{Command, Stdio};

#[test]
fn qolo_up_survives_a_closed_stdout_and_stops_its_children() {
    let _one_at_a_time = MESH.lock().unwrap_or_else(|e| e.into_inner());
    let inst = instance("pipe");
    let dir = std::env::temp_dir().join(&inst);
    let mut child = Command::new(bin_dir().join("qolo"));
    qolo_mesh::die_with_parent(&mut child);
    let mut child = child
        .args([
            "up",
            "--config",
            "deploy/config/vm.toml",
            "--duration-s",
            "2",
        ])
        .args(["--status-every-s", "0.1", "--instance", &inst, "--log-dir"])
        .arg(&dir)
        .current_dir(root())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take()); // the reader goes away at once
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(out.status.success(), "{:?}: {stderr}", out.status);
    assert_eq!(shm_leftovers(&inst), Vec::<String>::new());
    // every child was stopped: no process runs with this instance any more
    let needle = format!("QOLO_INSTANCE={inst}\0");
    let alive: Vec<String> = std::fs::read_dir("/proc")
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| {
            std::fs::read(e.path().join("environ"))
                .map(|env| env.windows(needle.len()).any(|w| w == needle.as_bytes()))
                .unwrap_or(false)
        })
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    assert!(alive.is_empty(), "still running: {alive:?}");
    let _ = std::fs::remove_dir_all(&dir);
    forget_instance(&inst);
}
