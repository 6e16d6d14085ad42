#![allow(dead_code)] // each test file uses a different subset of these helpers
//! Helpers: find the workspace's binaries, run them, give each run its own mesh instance.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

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

/// No run of a test takes longer (the longest scenario lasts 80 s, and may run twice).
pub const RUN_LIMIT: Duration = Duration::from_secs(300);

/// Runs a binary of the workspace.
pub fn run(bin: &str, args: &[&str]) -> Output {
    let mut cmd = Command::new(bin_dir().join(bin));
    cmd.args(args).current_dir(root()).env_remove("QOLO_CONFIG");
    // a test that dies takes its mesh with it
    qolo_mesh::die_with_parent(&mut cmd);
    output_within(&mut cmd, RUN_LIMIT)
}

/// `Command::output`, but a run that outlives `limit` is killed and fails its test with what
/// it printed so far: a hung process must fail CI, not stall it.
pub fn output_within(cmd: &mut Command, limit: Duration) -> Output {
    use std::io::Read;
    let mut child = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start binary");
    let reader = |mut pipe: Box<dyn Read + Send>| {
        std::thread::spawn(move || {
            let mut buf = Vec::new();
            let _ = pipe.read_to_end(&mut buf);
            buf
        })
    };
    let out = reader(Box::new(child.stdout.take().expect("piped stdout")));
    let err = reader(Box::new(child.stderr.take().expect("piped stderr")));
    let deadline = Instant::now() + limit;
    let status = loop {
        if let Some(status) = child.try_wait().expect("wait for binary") {
            break status;
        }
        if Instant::now() >= deadline {
            let _ = child.kill();
            let _ = child.wait();
            let stdout = out.join().unwrap_or_default();
            let stderr = err.join().unwrap_or_default();
            panic!(
                "{:?} did not end within {} s; killed. It printed:\n{}\n{}",
                cmd,
                limit.as_secs(),
                String::from_utf8_lossy(&stdout),
                String::from_utf8_lossy(&stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    Output {
        status,
        stdout: out.join().unwrap_or_default(),
        stderr: err.join().unwrap_or_default(),
    }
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

/// What a reboot would clear of an instance once its test is done: its launcher lock and its
/// private folder with the latch store (both stay in /dev/shm by design, until the machine
/// restarts).
pub fn forget_instance(instance: &str) {
    let _ = std::fs::remove_file(qolo_mesh::lock_path(instance));
    qolo_mesh::remove_private(instance, true);
}

/// Everything of `instance` in /dev/shm and under iceoryx2's root folder: what `qolo clean`
/// after `kill -9` of a launcher must leave empty.
pub fn instance_leftovers(instance: &str) -> Vec<String> {
    let mut found = Vec::new();
    let mut dirs = vec![std::path::PathBuf::from("/dev/shm"), "/tmp/iceoryx2".into()];
    while let Some(dir) = dirs.pop() {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for e in entries.filter_map(|e| e.ok()) {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.contains(instance) {
                found.push(e.path().display().to_string());
            } else if dir != std::path::Path::new("/dev/shm")
                && e.file_type().is_ok_and(|t| t.is_dir())
            {
                dirs.push(e.path());
            }
        }
    }
    found
}

/// What the official Python `mcap` stream reader reads of a recording, front to back (as of
/// a file a killed logger left), each message checked against its channel's schema by the
/// `jsonschema` package: see `tests/oracle/mcap_check.py` for the fields.
pub fn mcap_stream(file: &Path) -> serde_json::Value {
    let out = output_within(
        Command::new("python3")
            .arg(root().join("tests/oracle/mcap_check.py"))
            .arg(file),
        RUN_LIMIT,
    );
    assert!(
        out.status.success(),
        "the official reader failed on {} (python3 -m pip install mcap zstandard jsonschema): {}",
        file.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("reader output")
}

/// Pid of the running `qolo-<node>` of `instance`, found by its command name and the
/// instance its launcher gave it.
pub fn pid_of(node: &str, instance: &str) -> Option<u32> {
    let want = format!("QOLO_INSTANCE={instance}");
    std::fs::read_dir("/proc").ok()?.find_map(|e| {
        let pid: u32 = e.ok()?.file_name().to_str()?.parse().ok()?;
        let comm = std::fs::read_to_string(format!("/proc/{pid}/comm")).ok()?;
        let env = std::fs::read(format!("/proc/{pid}/environ")).ok()?;
        (comm.trim() == format!("qolo-{node}")
            && env.split(|&b| b == 0).any(|v| v == want.as_bytes()))
        .then_some(pid)
    })
}

/// (compared, total) from `qolo replay --check`'s line for `core`: "  core: A of B compared, ...".
pub fn replay_counts(stdout: &str, core: &str) -> (u64, u64) {
    let line = stdout
        .lines()
        .find(|l| l.trim_start().starts_with(&format!("{core}:")))
        .unwrap_or_else(|| panic!("no {core} line: {stdout}"));
    let words: Vec<&str> = line.split_whitespace().collect();
    (words[1].parse().unwrap(), words[3].parse().unwrap())
}

/// `qolo up` on `inst` for `secs`, its stdout read line by line on a thread.
pub fn launch(
    inst: &str,
    log_dir: &Path,
    secs: &str,
) -> (Child, std::sync::mpsc::Receiver<String>) {
    let mut cmd = Command::new(bin_dir().join("qolo"));
    cmd.args([
        "up",
        "--config",
        "deploy/config/vm.toml",
        "--duration-s",
        secs,
    ])
    .args(["--status-every-s", "0", "--instance", inst, "--log-dir"])
    .arg(log_dir)
    .current_dir(root())
    .env_remove("QOLO_CONFIG")
    .stdout(Stdio::piped())
    .stderr(Stdio::piped());
    qolo_mesh::die_with_parent(&mut cmd);
    let mut child = cmd.spawn().unwrap();
    let out = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(out).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    (child, rx)
}

/// Waits for a line containing `what`; returns the lines seen.
pub fn wait_for(
    rx: &std::sync::mpsc::Receiver<String>,
    what: &str,
    within: Duration,
) -> Vec<String> {
    let until = Instant::now() + within;
    let mut seen = Vec::new();
    while Instant::now() < until {
        if let Ok(l) = rx.recv_timeout(Duration::from_millis(100)) {
            let hit = l.contains(what);
            seen.push(l);
            if hit {
                return seen;
            }
        }
    }
    panic!("no line with {what:?} within {within:?}: {seen:?}");
}

/// [`launch`], returning once it says the mesh is ready (or after 30 s, or when it ended),
/// with the lines seen so far left in the receiver.
pub fn launch_until_ready(
    inst: &str,
    log_dir: &Path,
    secs: &str,
) -> (std::process::Child, std::sync::mpsc::Receiver<String>) {
    let (child, rx) = launch(inst, log_dir, secs);
    let until = Instant::now() + Duration::from_secs(30);
    while Instant::now() < until {
        match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(l) if l.contains("mesh ready") => break,
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
            _ => {}
        }
    }
    (child, rx)
}

/// `qolo up --scenario SCENARIO` on `inst` (vm.toml), its log, summary (`DIR/summary.json`)
/// and truth trace (`DIR/truth.csv`) in `dir`; returns the process output and the summary
/// (`null` if none was written).
pub fn up_scenario(scenario: &str, inst: &str, dir: &Path) -> (Output, serde_json::Value) {
    let summary = dir.join("summary.json");
    let truth = dir.join("truth.csv");
    let out = run(
        "qolo",
        &[
            "up",
            "--config",
            "deploy/config/vm.toml",
            "--instance",
            inst,
            "--scenario",
            scenario,
            "--json-summary",
            summary.to_str().expect("a UTF-8 temp path"),
            "--truth",
            truth.to_str().expect("a UTF-8 temp path"),
            "--log-dir",
            dir.to_str().expect("a UTF-8 temp path"),
            "--status-every-s",
            "0",
        ],
    );
    let text = std::fs::read_to_string(&summary).unwrap_or_default();
    (out, serde_json::from_str(&text).unwrap_or_default())
}
