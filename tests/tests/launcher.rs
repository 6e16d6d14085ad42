//! One launcher per instance, children that die with it, names and bounds refused before
//! anything is created: the defects of issue 11, each as it was found.

mod common;
use common::*;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

/// Pids of the processes whose parent is `pid`.
fn children_of(pid: u32) -> Vec<u32> {
    std::fs::read_dir("/proc")
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().to_str()?.parse::<u32>().ok())
        .filter(|p| {
            std::fs::read_to_string(format!("/proc/{p}/stat"))
                .ok()
                .and_then(|s| {
                    let rest = s.rsplit(')').next()?.to_string();
                    rest.split_whitespace().nth(1)?.parse::<u32>().ok()
                })
                == Some(pid)
        })
        .collect()
}

fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .map(|s| {
            !s.rsplit(')')
                .next()
                .unwrap_or("")
                .trim_start()
                .starts_with('Z')
        })
        .unwrap_or(false)
}

fn latch_path(inst: &str) -> PathBuf {
    qolo_mesh::latch_file(inst)
}

/// The latch store's record of a drive fault latched at rest (the format of
/// `qolo_safety::store`, written here by hand).
const DRIVE_FAULT_AT_REST: &str = "qolo-latch-store 1\nlatched 64\nengaged 0\n";

fn forget(inst: &str, dir: &Path) {
    qolo_mesh::remove_private(inst, true);
    let _ = std::fs::remove_file(qolo_mesh::lock_path(inst));
    let _ = std::fs::remove_dir_all(dir);
}

/// A second launcher on a running instance names the first, exits 2 and touches nothing:
/// not its log folder, not the latched faults, not the running mesh. (Before: it exited 0
/// after 45 crashed children and deleted the latched-fault file.) And the first launcher
/// neither clears the latched faults at start nor at its end.
#[test]
fn a_second_launcher_names_the_first_and_touches_nothing() {
    let _one_at_a_time = MESH.lock().unwrap_or_else(|e| e.into_inner());
    let inst = instance("second");
    let dir = std::env::temp_dir().join(&inst);
    forget(&inst, &dir);
    // a drive fault latched by an earlier run of this instance (bit 6: drive_fault)
    qolo_mesh::ensure_instance_dir(&inst).unwrap();
    std::fs::write(latch_path(&inst), DRIVE_FAULT_AT_REST).unwrap();
    let (mut first, rx) = launch(&inst, &dir.join("first"), "6");
    let lines = wait_for(&rx, "mesh ready", Duration::from_secs(20));
    assert!(
        lines
            .iter()
            .any(|l| l.contains("latched faults [drive_fault] kept")),
        "{lines:?}"
    );
    let second_dir = dir.join("second");
    let out = output_within(
        Command::new(bin_dir().join("qolo"))
            .args([
                "up",
                "--config",
                "deploy/config/vm.toml",
                "--duration-s",
                "3",
            ])
            .args(["--instance", &inst, "--log-dir"])
            .arg(&second_dir)
            .current_dir(root()),
        RUN_LIMIT,
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains(&format!("already run by pid {}", first.id())),
        "{stderr}"
    );
    assert_eq!(stderr.trim().lines().count(), 1, "one line: {stderr}");
    assert!(
        !second_dir.exists(),
        "the second launcher created its log folder"
    );
    assert_eq!(
        std::fs::read_to_string(latch_path(&inst)).unwrap(),
        DRIVE_FAULT_AT_REST
    );
    // the first mesh ran on undisturbed: no child of it restarted
    let status = first.wait().unwrap();
    let rest: Vec<String> = rx.try_iter().collect();
    assert!(status.success(), "{rest:?}");
    let stderr_first = std::io::read_to_string(first.stderr.take().unwrap()).unwrap();
    assert!(!stderr_first.contains("restarting"), "{stderr_first}");
    // still latched after the first launcher's clean end: only a reset or a reboot clears it
    assert_eq!(
        std::fs::read_to_string(latch_path(&inst)).unwrap(),
        DRIVE_FAULT_AT_REST
    );
    let supervisor_log =
        std::fs::read_to_string(dir.join("first").join(&inst).join("safety.log")).unwrap();
    assert!(
        supervisor_log.contains("latched [drive_fault]: press reset"),
        "{supervisor_log}"
    );
    forget(&inst, &dir);
}

/// `kill -9` of the launcher takes its children with it (before: all six ran on,
/// unsupervised), and the instance can be launched again at once.
#[test]
fn children_die_with_a_killed_launcher() {
    let _one_at_a_time = MESH.lock().unwrap_or_else(|e| e.into_inner());
    let inst = instance("killed");
    let dir = std::env::temp_dir().join(&inst);
    forget(&inst, &dir);
    let (mut up, rx) = launch(&inst, &dir, "60");
    wait_for(&rx, "mesh ready", Duration::from_secs(20));
    let kids = children_of(up.id());
    assert_eq!(kids.len(), 6, "{kids:?}");
    let killed_at = Instant::now();
    up.kill().unwrap();
    up.wait().unwrap();
    let until = killed_at + Duration::from_secs(2);
    while kids.iter().any(|&k| alive(k)) && Instant::now() < until {
        std::thread::sleep(Duration::from_millis(10));
    }
    let left: Vec<u32> = kids.iter().copied().filter(|&k| alive(k)).collect();
    assert!(
        left.is_empty(),
        "still running after the launcher died: {left:?}"
    );
    eprintln!(
        "children gone {:.0} ms after the launcher's SIGKILL",
        killed_at.elapsed().as_secs_f64() * 1e3
    );
    // a new launcher takes the instance over: the lock died with its holder
    let (mut again, rx) = launch(&inst, &dir, "2");
    wait_for(&rx, "mesh ready", Duration::from_secs(20));
    assert!(again.wait().unwrap().success());
    assert_eq!(shm_leftovers(&inst), Vec::<String>::new());
    forget(&inst, &dir);
}

/// A name that would become a path outside the log folder, or match another instance's
/// files, is refused by every program before anything is created (before: `--instance
/// ../escape` made a folder outside the log directory).
#[test]
fn bad_instance_names_are_refused_before_anything_is_created() {
    let base = std::env::temp_dir().join(instance("names"));
    let logs = base.join("logs");
    let _ = std::fs::remove_dir_all(&base);
    std::fs::create_dir_all(&logs).unwrap();
    let long = "x".repeat(33);
    for bad in [
        "../escape",
        "a/b",
        "",
        "-x",
        "a_b",
        "a b",
        long.as_str(),
        "ünï",
    ] {
        let out = output_within(
            Command::new(bin_dir().join("qolo"))
                .args([
                    "up",
                    "--duration-s",
                    "1",
                    &format!("--instance={bad}"),
                    "--log-dir",
                ])
                .arg(&logs)
                .current_dir(root()),
            RUN_LIMIT,
        );
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{bad:?}: {stderr}");
        assert!(stderr.contains("instance"), "{bad:?}: {stderr}");
        for program in ["qolo-safety", "qolo-motor", "qolo-sim", "qolo-logger"] {
            let out = output_within(
                Command::new(bin_dir().join(program))
                    .arg(format!("--instance={bad}"))
                    .current_dir(root()),
                RUN_LIMIT,
            );
            let stderr = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(2), "{program} {bad:?}: {stderr}");
            assert!(
                stderr.contains("instance name"),
                "{program} {bad:?}: {stderr}"
            );
        }
    }
    assert!(!base.join("escape").exists());
    assert_eq!(
        std::fs::read_dir(&logs).unwrap().count(),
        0,
        "something was created"
    );
    let _ = std::fs::remove_dir_all(&base);
}

/// Bounds that make a verdict meaningless, or overflow the judge's arithmetic, are refused
/// with one line naming the field, before the mesh starts (before: accepted, and the
/// verdicts passed vacuously).
#[test]
fn bad_scenario_bounds_are_refused_before_the_mesh_starts() {
    let base = std::env::temp_dir().join(instance("bounds"));
    let _ = std::fs::remove_dir_all(&base);
    std::fs::create_dir_all(&base).unwrap();
    let head =
        "name = 'x'\nduration_s = 10\n[[fault]]\nat_s = 1\naction = 'kill'\nprocess = 'intent'\n";
    let cases = [
        (
            "kind = 'at_rest_after_fault'\nwithin_ms = nan",
            "assert[0].within_ms",
        ),
        (
            "kind = 'at_rest_after_fault'\nwithin_ms = -5",
            "assert[0].within_ms",
        ),
        (
            "kind = 'decelerates_after_fault'\nwithin_ms = inf",
            "assert[0].within_ms",
        ),
        (
            "kind = 'stops_by_ramp'\ndetect_ms = 10\ndecel_mps2 = 0\nmargin_ms = 10",
            "assert[0].decel_mps2",
        ),
        (
            "kind = 'stops_by_ramp'\ndetect_ms = 1e300\nmargin_ms = 10",
            "assert[0].detect_ms",
        ),
        (
            "kind = 'stays_at_rest_after_fault'\nfor_s = 1e300",
            "assert[0].for_s",
        ),
        (
            "kind = 'no_allocations_between'\nfrom_s = 1\nto_s = 2\nprocesses = ['logger']",
            "assert[0].processes",
        ),
        (
            "kind = 'no_allocations_between'\nfrom_s = 3\nto_s = 2\nprocesses = ['safety']",
            "assert[0].to_s",
        ),
        (
            "kind = 'at_rest_after_stale'\nstream = 'intent'\nmargin_ms = -1",
            "assert[0].margin_ms",
        ),
        (
            "kind = 'moving_at_fault'\nmin_mps = nan",
            "assert[0].min_mps",
        ),
    ];
    for (k, (assert, field)) in cases.iter().enumerate() {
        let file = base.join(format!("bad{k}.toml"));
        std::fs::write(&file, format!("{head}[[assert]]\n{assert}\n")).unwrap();
        let logs = base.join(format!("logs{k}"));
        let out = output_within(
            Command::new(bin_dir().join("qolo"))
                .args(["up", "--instance", &instance("bounds"), "--scenario"])
                .arg(&file)
                .arg("--log-dir")
                .arg(&logs)
                .current_dir(root()),
            RUN_LIMIT,
        );
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{assert}: {stderr}");
        assert!(stderr.contains(field), "{assert}: {stderr}");
        assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
        assert!(!logs.exists(), "{assert}: the mesh was started");
    }
    let _ = std::fs::remove_dir_all(&base);
}

/// Numbers on the command line are checked like those in files: one line, exit 2, nothing
/// started (before: `--status-every-s 1e300` panicked converting it to a duration).
#[test]
fn bad_command_line_numbers_are_refused() {
    let base = std::env::temp_dir().join(instance("args"));
    let _ = std::fs::remove_dir_all(&base);
    for (flag, value) in [
        ("--status-every-s", "1e300"),
        ("--status-every-s", "nan"),
        ("--status-every-s", "-1"),
        ("--duration-s", "nan"),
        ("--duration-s", "0"),
        ("--duration-s", "-1"),
        ("--duration-s", "inf"),
    ] {
        let out = output_within(
            Command::new(bin_dir().join("qolo"))
                .args([
                    "up",
                    "--instance",
                    &instance("args"),
                    &format!("{flag}={value}"),
                ])
                .arg("--log-dir")
                .arg(&base)
                .current_dir(root()),
            RUN_LIMIT,
        );
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{flag} {value}: {stderr}");
        assert!(stderr.contains(flag), "{flag} {value}: {stderr}");
        assert!(!stderr.contains("panicked"), "{stderr}");
        assert!(!base.exists(), "{flag} {value}: the mesh was started");
    }
}
