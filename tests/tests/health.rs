//! `qolo health` attached to a running mesh: healthy while it runs, and a `kill -9` of any
//! one process named within a second. `qolo echo` and `qolo hz` decode and time a topic.

mod common;
mod stall;
use common::*;
use stall::{Failed, StallMeter};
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
fn health_sees_a_healthy_mesh_and_names_a_killed_process_in_its_next_look() {
    let _one_at_a_time = MESH.lock().unwrap_or_else(|e| e.into_inner());
    let meter = StallMeter::start();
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
    // every topic flows, and none above its rate (no extra cycles); how far below 400 Hz a
    // loaded machine falls is a figure (`qolo bench`), not behaviour
    for t in last["topics"].as_array().unwrap() {
        let hz = t["rate_hz"].as_f64().unwrap();
        assert!(0.0 < hz && hz < 440.0, "{t}");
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
    assert!(0.0 < hz && hz < 440.0, "{text}");
    let out = qolo(&["echo", "--instance", &inst, "qolo/no/such/topic"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("unknown topic"),
        "{out:?}"
    );
    // kill -9 each process in turn: named dead by the look right after the kill, and alive
    // again after its restart. A look (start `qolo health`, attach, listen 0.2 s, judge) takes
    // 0.4 s here and 0.9 s beside a busy loop: that is the machine's. So the kill's look may
    // take at most a healthy look's time, measured just before, plus 0.5 s (a heartbeat older
    // than three periods, 0.3 s, is a dead node's; and a process gone from iceoryx2's live
    // nodes is dead at once); a kill during which the machine stalled for more than 0.5 s is
    // not measured and is done once more. The launcher is held (SIGSTOP) from the kill until
    // `qolo health` has looked: it restarts a child 500 ms after its death, and a slow look
    // would see the new process, not the dead one.
    for node in ["sensors", "intent", "safety", "logger", "sim", "motor"] {
        let what = format!("{node} killed: named dead by the next look, back within 10 s");
        meter.judge(&what, Duration::from_millis(500), || {
            let t = Instant::now();
            let _ = try_health(&inst, "0.2");
            let look = t.elapsed();
            let pid = pid_of(node, &inst)
                .ok_or_else(|| Failed::Unreached(format!("no {node} running to kill")))?;
            let launcher = up.id().to_string();
            let _ = Command::new("kill").args(["-STOP", &launcher]).status();
            let _ = Command::new("kill").args(["-9", &pid.to_string()]).status();
            let killed = Instant::now();
            let looked = try_health(&inst, "0.2");
            let took = killed.elapsed();
            let _ = Command::new("kill").args(["-CONT", &launcher]).status();
            let (healthy, v) = looked.expect("qolo health: the instance is not running");
            let named = v["problems"]
                .as_array()
                .unwrap()
                .iter()
                .any(|p| p.as_str().unwrap().starts_with(&format!("{node}: dead")));
            // named dead only while it is dead: one started again (a new pid, alive) before
            // `qolo health` looked was never seen dead (the launcher restarts it after 500 ms)
            let again = v["nodes"].as_array().unwrap().iter().find(|n| {
                n["node"] == node && n["alive"] == true && n["pid"].as_u64() != Some(u64::from(pid))
            });
            if let (false, Some(n)) = (named, again) {
                return Err(Failed::Unreached(format!(
                    "{node} was back (pid {}) before qolo health looked, {took:?} after the kill",
                    n["pid"]
                )));
            }
            if healthy || !named || took >= look + Duration::from_millis(500) {
                return Err(Failed::Check(format!(
                    "after {took:?} (a healthy look took {look:?}): {v}"
                )));
            }
            println!(
                "{node}: named dead {} ms after kill -9 (a healthy look took {} ms)",
                took.as_millis(),
                look.as_millis()
            );
            let back = Instant::now();
            loop {
                let (_, v) = health(&inst, "0.5");
                if all_alive(&v) {
                    return Ok(());
                }
                if back.elapsed() >= Duration::from_secs(10) {
                    return Err(Failed::Check(format!("not back: {v}")));
                }
            }
        });
    }
    let _ = Command::new("kill")
        .args(["-INT", &up.id().to_string()])
        .status();
    let _ = up.wait();
    let _ = std::fs::remove_dir_all(&dir);
    forget_instance(&inst);
}
