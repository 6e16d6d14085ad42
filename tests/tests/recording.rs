//! A recording read by the official Python `mcap` package and checked by the `jsonschema`
//! package (implementations this project did not write): 60 s of a run, with the logger
//! killed (`kill -9`) two thirds of the way through.

mod common;
mod stall;
use common::*;
use stall::{Failed, StallMeter};
use std::time::{Duration, Instant};

/// Topics at the control rate.
const CONTROL: [&str; 7] = [
    "/qolo/sensors/torso",
    "/qolo/sensors/switches",
    "/qolo/intent/velocity",
    "/qolo/safety/drive",
    "/qolo/safety/status",
    "/qolo/motor/wheels",
    "/qolo/sim/truth",
];
const RATE_HZ: f64 = 400.0;
/// Six nodes at 10 Hz.
const HEARTBEATS_HZ: f64 = 60.0;

fn wall_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64
}

/// Every channel is there with a schema that describes every field, every message valid
/// against it, none lost, and no topic above its rate over the file's own time span.
fn check_file(r: &serde_json::Value, what: &str) {
    let span_s =
        (r["last_log_ns"].as_u64().unwrap() - r["first_log_ns"].as_u64().unwrap()) as f64 / 1e9;
    let topics = CONTROL
        .iter()
        .map(|t| (*t, RATE_HZ))
        .chain([("/qolo/health/heartbeat", HEARTBEATS_HZ)]);
    for (topic, hz) in topics {
        let c = &r["channels"][topic];
        let n = c["messages"].as_u64().unwrap_or(0);
        assert!(
            c["schema_fields"].as_u64().unwrap_or(0) >= 5,
            "{what} {topic}: {c}"
        );
        assert_eq!(
            c["schema_undescribed"],
            serde_json::json!([]),
            "{what} {topic}"
        );
        assert_eq!(c["decoded"].as_u64(), Some(n), "{what} {topic}");
        assert_eq!(c["invalid"], 0, "{what} {topic}: {c}");
        assert_eq!(c["lost"], 0, "{what} {topic}: {c}");
        // Above the rate by 5 % at most: nothing may run extra cycles or record twice (a
        // stall cannot raise a rate: the plant skips a tick it missed by a whole period rather
        // than bursting, `qolo_mesh::Tick`). How far below it a loaded machine falls is a
        // figure, not behaviour (`qolo bench`, BENCHMARKS.md): a lost sample is caught by
        // `lost` above, from the publishers' seq, and the topic must be recorded at all.
        let rate = n as f64 / span_s;
        assert!(
            n > 0 && rate / hz < 1.05,
            "{what} {topic}: {n} messages in {span_s:.1} s = {rate:.1} Hz, not at most {hz} Hz"
        );
    }
    // the logger saw no gap either, and wrote none
    assert!(
        r["channels"]["/qolo/logger/loss"]["messages"]
            .as_u64()
            .unwrap_or(0)
            == 0,
        "{what}: {r}"
    );
}

#[test]
fn a_minute_recorded_read_by_the_official_reader_with_a_killed_logger_in_it() {
    let _one_at_a_time = MESH.lock().unwrap_or_else(|e| e.into_inner());
    let meter = StallMeter::start();
    // How much of the minute each file covers, and the hole between them, are times (the
    // start-up, the kill, the logger's restart): a run during which the machine stalled over
    // 1 s (each bound leaves 1 s or more) is not measured and is run once more.
    meter.judge(
        "a minute recorded: the files' spans and the logger's restart gap",
        Duration::from_secs(1),
        a_minute_recorded,
    );
}

fn a_minute_recorded() -> Result<(), Failed> {
    let inst = instance("record");
    let dir = std::env::temp_dir().join(&inst);
    forget_instance(&inst);
    let _ = std::fs::remove_dir_all(&dir);
    let before_ns = wall_ns();
    let killer = {
        let inst = inst.clone();
        std::thread::spawn(move || {
            // two thirds in, once the mesh is up: the logger dies without a word
            let t0 = Instant::now();
            while t0.elapsed() < Duration::from_secs(60) {
                std::thread::sleep(Duration::from_millis(200));
                if t0.elapsed() > Duration::from_secs(40) {
                    if let Some(pid) = pid_of("logger", &inst) {
                        let _ = std::process::Command::new("kill")
                            .args(["-9", &pid.to_string()])
                            .status();
                        return Some(pid);
                    }
                }
            }
            None
        })
    };
    let out = run(
        "qolo",
        &[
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
            dir.to_str().unwrap(),
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        killer.join().unwrap().is_some(),
        "the logger was never found to kill"
    );
    let after_ns = wall_ns();
    let killed = mcap_stream(&dir.join(&inst).join("run.mcap"));
    let next = mcap_stream(&dir.join(&inst).join("run.1.mcap"));
    // the killed logger's file: no footer, read up to its last whole chunk
    assert!(
        killed["ended"].as_str().unwrap().starts_with("cut") || killed["ended"] == "no footer",
        "{killed}"
    );
    assert_eq!(next["ended"], "footer", "{next}");
    check_file(&killed, "killed logger's file");
    check_file(&next, "restarted logger's file");
    // times on the wall clock of this run (not 1970, not the monotonic clock's boot time)
    for r in [&killed, &next] {
        let (first, last) = (
            r["first_log_ns"].as_u64().unwrap(),
            r["last_log_ns"].as_u64().unwrap(),
        );
        assert!(
            first >= before_ns && last <= after_ns,
            "{first}..{last} not in {before_ns}..{after_ns}"
        );
    }
    // the two files cover the minute: the killed file about 40 s, and what fell between the
    // two loggers is the restart pause (500 ms) and the start-up, under 1.5 s
    let span = |r: &serde_json::Value| {
        (r["last_log_ns"].as_u64().unwrap() - r["first_log_ns"].as_u64().unwrap()) as f64 / 1e9
    };
    let gap_s = (next["first_log_ns"].as_u64().unwrap() - killed["last_log_ns"].as_u64().unwrap())
        as f64
        / 1e9;
    if !(span(&killed) > 38.0 && span(&killed) + span(&next) > 57.0 && gap_s < 1.5) {
        let _ = std::fs::remove_dir_all(&dir);
        forget_instance(&inst);
        return Err(Failed::Check(format!(
            "{} s + {} s, {gap_s} s between the two files",
            span(&killed),
            span(&next)
        )));
    }
    // the run's metadata, in both files
    for r in [&killed, &next] {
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
    }
    println!("killed file: {killed}\nrestarted file: {next}\ngap {gap_s:.3} s");
    // the intent and safety cores, re-run on the killed logger's file, agree with it sample by
    // sample; with gestures that start at a tenth of the drive pressure they do not (the user
    // sits still: the seated pressure, about 83, now starts one)
    let killed_file = dir.join(&inst).join("run.mcap");
    let out = run(
        "qolo",
        &["replay", "--check", killed_file.to_str().unwrap()],
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (compared, total) = replay_counts(&text, "safety");
    assert!(compared * 100 >= total * 95, "{text}");
    let changed = dir.join("threshold.toml");
    let mut cfg = std::fs::read_to_string(root().join("deploy/config/vm.toml")).unwrap();
    cfg.push_str("\n[intent]\nthreshold_on = 60.0\nthreshold_off = 50.0\n");
    std::fs::write(&changed, cfg).unwrap();
    let out = run(
        "qolo",
        &[
            "replay",
            "--check",
            killed_file.to_str().unwrap(),
            "--config",
            changed.to_str().unwrap(),
        ],
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{text}");
    assert!(
        text.lines()
            .any(|l| l.contains("intent:") && l.contains("DIFFERENT")),
        "{text}"
    );
    println!("{text}");
    // a file cut anywhere, or with flipped bytes, is read as far as it is whole, and never
    // makes `qolo replay` or `qolo plot` crash
    let whole = std::fs::read(dir.join(&inst).join("run.1.mcap")).unwrap();
    let bad = dir.join("bad.mcap");
    let mut cases: Vec<Vec<u8>> = [0, 7, 8, 100, 5_000, 100_000, whole.len() / 2]
        .iter()
        .map(|&n| whole[..n.min(whole.len())].to_vec())
        .collect();
    let mut flipped = whole.clone();
    for k in (1000..flipped.len()).step_by(flipped.len() / 97) {
        flipped[k] ^= 0xA5;
    }
    cases.push(flipped);
    for (k, bytes) in cases.iter().enumerate() {
        std::fs::write(&bad, bytes).unwrap();
        for cmd in [&["replay", "--check"][..], &["plot"][..]] {
            let mut args = cmd.to_vec();
            args.push(bad.to_str().unwrap());
            let out = run("qolo", &args);
            let err = String::from_utf8_lossy(&out.stderr);
            assert!(
                matches!(out.status.code(), Some(0..=3)) && !err.contains("panicked"),
                "case {k} ({} bytes), qolo {cmd:?}: {:?} {err}",
                bytes.len(),
                out.status
            );
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    forget_instance(&inst);
    Ok(())
}

/// Rotation every 2 s, retention of 3 MB (a file holds 2.7 MB here), and the log directory
/// replaced by a file for 3 s
/// (a full disk or a lost mount looks the same to the logger): the logger pauses, says so,
/// keeps the control path and its own process running, and resumes in a new file that says
/// what was not recorded. Every file it closed is whole.
#[test]
fn rotation_retention_and_a_vanished_directory() {
    let _one_at_a_time = MESH.lock().unwrap_or_else(|e| e.into_inner());
    let inst = instance("rotate");
    let dir = std::env::temp_dir().join(&inst);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("rotate.toml");
    let mut text = std::fs::read_to_string(root().join("deploy/config/vm.toml")).unwrap();
    text.push_str("\n[logger]\nrotate_s = 2.0\nkeep_mb = 3\n");
    std::fs::write(&cfg, text).unwrap();
    let run_dir = dir.join(&inst);
    let moved = dir.join("moved");
    let vandal = {
        let (run_dir, moved) = (run_dir.clone(), moved.clone());
        std::thread::spawn(move || {
            // once the third file is open: the second rotation has pruned the first
            let t0 = Instant::now();
            while !run_dir.join("run.2.mcap").exists() && t0.elapsed() < Duration::from_secs(15) {
                std::thread::sleep(Duration::from_millis(20));
            }
            std::fs::rename(&run_dir, &moved).unwrap();
            std::fs::write(&run_dir, b"not a directory").unwrap();
            std::thread::sleep(Duration::from_secs(3));
            std::fs::remove_file(&run_dir).unwrap();
        })
    };
    let out = run(
        "qolo",
        &[
            "up",
            "--config",
            cfg.to_str().unwrap(),
            "--instance",
            &inst,
            "--duration-s",
            "10.5",
            "--status-every-s",
            "0",
            "--log-dir",
            dir.to_str().unwrap(),
        ],
    );
    vandal.join().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        !stdout.contains("restarted"),
        "a process restarted: {stdout}"
    );
    let mcaps = |d: &std::path::Path| {
        let mut v: Vec<_> = std::fs::read_dir(d)
            .unwrap()
            .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
            .filter(|n| n.ends_with(".mcap"))
            .collect();
        // by segment index: run.mcap, run.1.mcap, run.2.mcap, ...
        v.sort_by_key(|n| {
            n.split('.')
                .nth(1)
                .and_then(|k| k.parse::<u32>().ok())
                .unwrap_or(0)
        });
        v
    };
    // before: run.mcap (0-2 s) was removed to keep 3 MB; run.1 and run.2 closed whole
    let before = mcaps(&moved);
    assert_eq!(before, ["run.1.mcap", "run.2.mcap"], "{before:?}");
    for f in &before {
        let r = mcap_stream(&moved.join(f));
        assert_eq!(r["ended"], "footer", "{f}: {r}");
        check_rate(&r, f);
    }
    // the pause and the resumption, said once each in the logger's log
    let log = std::fs::read_to_string(moved.join("logger.log")).unwrap();
    assert_eq!(log.matches("recording paused").count(), 1, "{log}");
    assert_eq!(log.matches("recording resumed").count(), 1, "{log}");
    // after: new files in the recreated directory, their names going on from where they were
    // (run.3, run.4, ...), the first saying what was not recorded
    let after = mcaps(&run_dir);
    assert!(after.len() >= 2 && after[0] == "run.3.mcap", "{after:?}");
    let first = mcap_stream(&run_dir.join(&after[0]));
    assert!(
        first["channels"]["/qolo/logger/loss"]["messages"]
            .as_u64()
            .unwrap_or(0)
            >= 8,
        "{first}"
    );
    assert_eq!(first["ended"], "footer");
    check_rate(&first, "run.mcap after");
    let _ = std::fs::remove_dir_all(&dir);
    forget_instance(&inst);
}

/// The control topics recorded, not above their rate over the file's own span (how far below
/// is the machine's figure), none invalid or lost within it.
fn check_rate(r: &serde_json::Value, what: &str) {
    let span_s =
        (r["last_log_ns"].as_u64().unwrap() - r["first_log_ns"].as_u64().unwrap()) as f64 / 1e9;
    for topic in CONTROL {
        let c = &r["channels"][topic];
        let n = c["messages"].as_u64().unwrap_or(0);
        let rate = n as f64 / span_s;
        assert!(
            n > 0 && rate / RATE_HZ < 1.1,
            "{what} {topic}: {rate:.1} Hz over {span_s:.2} s"
        );
        assert_eq!(
            (c["invalid"].as_u64(), c["lost"].as_u64()),
            (Some(0), Some(0)),
            "{what} {topic}: {c}"
        );
    }
}
