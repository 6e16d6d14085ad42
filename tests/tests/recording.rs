//! A recording read by the official Python `mcap` package (an implementation this project did
//! not write): every topic there and decodable, times on the wall clock, and the
//! run's metadata.

mod common;
use common::*;
use std::process::Command;

#[test]
fn the_official_mcap_reader_reads_a_recording_with_wall_clock_times_and_metadata() {
    let _one_at_a_time = MESH.lock().unwrap_or_else(|e| e.into_inner());
    let inst = instance("record");
    let dir = std::env::temp_dir().join(&inst);
    let _ = std::fs::remove_dir_all(&dir);
    let before_ns = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64;
    let out = run(
        "qolo",
        &[
            "up",
            "--config",
            "deploy/config/vm.toml",
            "--instance",
            &inst,
            "--duration-s",
            "4",
            "--status-every-s",
            "0",
            "--log-dir",
            dir.to_str().unwrap(),
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let after_ns = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64;
    let file = dir.join(&inst).join("run.mcap");
    let py = output_within(
        Command::new("python3")
            .arg(root().join("tests/oracle/mcap_check.py"))
            .arg(&file),
        RUN_LIMIT,
    );
    assert!(
        py.status.success(),
        "the official reader failed (pip install mcap zstandard): {}",
        String::from_utf8_lossy(&py.stderr)
    );
    let r: serde_json::Value = serde_json::from_slice(&py.stdout).unwrap();
    // every topic the logger records, each with samples at about the control rate, all JSON
    for topic in [
        "/qolo/sensors/torso",
        "/qolo/sensors/switches",
        "/qolo/intent/velocity",
        "/qolo/safety/drive",
        "/qolo/safety/status",
        "/qolo/motor/wheels",
        "/qolo/sim/truth",
    ] {
        let n = r["channels"][topic]["messages"].as_u64().unwrap_or(0);
        assert!(n > 400, "{topic}: {n} messages in 4 s: {r}");
        assert_eq!(r["channels"][topic]["decoded"].as_u64(), Some(n), "{topic}");
    }
    assert!(
        r["channels"]["/qolo/health/heartbeat"]["messages"]
            .as_u64()
            .unwrap_or(0)
            > 10
    );
    // times on the wall clock of this run (not 1970, not the monotonic clock's boot time)
    let first = r["first_log_ns"].as_u64().unwrap();
    let last = r["last_log_ns"].as_u64().unwrap();
    assert!(
        first >= before_ns && last <= after_ns,
        "{first}..{last} not in {before_ns}..{after_ns}"
    );
    let meta = &r["metadata"]["qolo"];
    assert!(
        meta["wall_clock_offset_ns"]
            .as_str()
            .is_some_and(|s| s.parse::<i64>().is_ok()),
        "{r}"
    );
    assert_eq!(meta["build_version"], env!("CARGO_PKG_VERSION"));
    assert_eq!(meta["instance"], inst.as_str());
    assert!(
        meta["config"]
            .as_str()
            .is_some_and(|c| c.contains("[safety]")),
        "{r}"
    );
    let _ = std::fs::remove_dir_all(&dir);
    forget_instance(&inst);
}
