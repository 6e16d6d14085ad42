//! `qolo health` attached to a running mesh: healthy while it runs, and a `kill -9` of any
//! one process named within a second. `qolo echo` and `qolo hz` decode and time a topic.

mod common;
use common::*;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn qolo(args: &[&str]) -> std::process::Output {
    run("qolo", args)
}

/// `qolo health --json`: None while the instance is not running yet (exit 2).
fn try_health(inst: &str, window_s: &str) -> Option<(bool, serde_json::Value)> {
    let out = qolo(&[
        "health",
        "--config",
        "deploy/config/vm.toml",
        "--instance",
        inst,
        "--json",
        "--window-s",
        window_s,
    ]);
    let code = out.status.code();
    if code == Some(2) {
        return None;
    }
    assert!(
        matches!(code, Some(0) | Some(1)),
        "qolo health: {code:?} {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stdout)));
    Some((code == Some(0), v))
}

fn health(inst: &str, window_s: &str) -> (bool, serde_json::Value) {
    try_health(inst, window_s).expect("qolo health: the instance is not running")
}

fn all_alive(v: &serde_json::Value) -> bool {
    v["nodes"]
        .as_array()
        .is_some_and(|n| n.len() == 6 && n.iter().all(|n| n["alive"] == true))
}

#[test]
fn health_sees_a_healthy_mesh_and_names_a_killed_process_within_a_second() {
    let _one_at_a_time = MESH.lock().unwrap_or_else(|e| e.into_inner());
    let inst = instance("health");
    let dir = std::env::temp_dir().join(&inst);
    let _ = std::fs::remove_dir_all(&dir);
    // not running yet: exit 2 and say how to start it
    let out = qolo(&["health", "--instance", &inst, "--json"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("is not running"),
        "{out:?}"
    );
    let mut cmd = Command::new(bin_dir().join("qolo"));
    cmd.args([
        "up",
        "--config",
        "deploy/config/vm.toml",
        "--instance",
        &inst,
        "--duration-s",
        "60",
        "--status-every-s",
        "0",
        "--log-dir",
    ])
    .arg(&dir)
    .current_dir(root())
    .stdout(Stdio::null())
    .stderr(Stdio::null());
    qolo_mesh::die_with_parent(&mut cmd);
    let mut up = cmd.spawn().unwrap();
    // healthy within 10 s of the start
    let t0 = Instant::now();
    let mut last = serde_json::Value::Null;
    while t0.elapsed() < Duration::from_secs(10) {
        // qolo up may not hold its instance yet
        let Some((healthy, v)) = try_health(&inst, "1") else {
            std::thread::sleep(Duration::from_millis(100));
            continue;
        };
        if healthy {
            last = v;
            break;
        }
        last = v;
        std::thread::sleep(Duration::from_millis(200));
    }
    assert_eq!(last["healthy"], true, "{last}");
    assert!(all_alive(&last), "{last}");
    for t in last["topics"].as_array().unwrap() {
        assert!((t["rate_hz"].as_f64().unwrap() - 400.0).abs() < 40.0, "{t}");
    }
    assert_eq!(last["safety"]["posture"], "seated", "{last}");
    // echo decodes, hz times
    let out = qolo(&[
        "echo",
        "--instance",
        &inst,
        "--config",
        "deploy/config/vm.toml",
        "qolo/safety/status",
        "--count",
        "3",
    ]);
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 3, "{out:?}");
    assert!(
        lines
            .iter()
            .all(|l| l["state"].is_string() && l["inhibit"].is_array()),
        "{lines:?}"
    );
    let out = qolo(&[
        "hz",
        "--instance",
        &inst,
        "--config",
        "deploy/config/vm.toml",
        "/qolo/sensors/torso",
        "--count",
        "1",
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    let hz: f64 = text
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(0.0);
    assert!((hz - 400.0).abs() < 40.0, "{text}");
    let out = qolo(&["echo", "--instance", &inst, "qolo/no/such/topic"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("unknown topic"),
        "{out:?}"
    );
    // kill -9 each process in turn: named dead within 1 s, and alive again after its restart
    for node in ["sensors", "intent", "safety", "logger", "sim", "motor"] {
        let pid = pid_of(node, &inst).unwrap_or_else(|| panic!("no {node}"));
        let _ = Command::new("kill").args(["-9", &pid.to_string()]).status();
        let killed = Instant::now();
        let (healthy, v) = health(&inst, "0.3");
        let took = killed.elapsed();
        let named = v["problems"]
            .as_array()
            .unwrap()
            .iter()
            .any(|p| p.as_str().unwrap().starts_with(&format!("{node}: dead")));
        assert!(!healthy && named, "{node} killed: {v}");
        assert!(
            took < Duration::from_secs(1),
            "{node}: named after {took:?}"
        );
        println!("{node}: named dead {} ms after kill -9", took.as_millis());
        let back = Instant::now();
        loop {
            let (_, v) = health(&inst, "0.5");
            if all_alive(&v) {
                break;
            }
            assert!(
                back.elapsed() < Duration::from_secs(10),
                "{node} not back: {v}"
            );
        }
    }
    let _ = Command::new("kill")
        .args(["-INT", &up.id().to_string()])
        .status();
    let _ = up.wait();
    let _ = std::fs::remove_dir_all(&dir);
    forget_instance(&inst);
}
