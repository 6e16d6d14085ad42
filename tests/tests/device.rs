//! The mesh as systemd runs it on the device, with the sim backends: `qolo mesh` owns the
//! instance, each process is started on its own the way its unit starts it (the command key
//! from `$CREDENTIALS_DIRECTORY`, `$NOTIFY_SOCKET`, `$WATCHDOG_USEC`), and this test plays
//! the service manager's side of sd_notify(3): a datagram socket per unit.

mod common;
mod stall;
use common::*;
use stall::{Failed, StallMeter};
use std::os::unix::fs::PermissionsExt;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// One unit: its process and the socket it notifies.
struct Unit {
    name: &'static str,
    child: Child,
    notify: UnixDatagram,
}

impl Drop for Unit {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// At least `min` watchdog kicks from `u` within `within`: a count of a rate, so judged by the
/// one rule (a stall of more than the slack it leaves makes it not measured, and it is counted
/// once more).
fn kicks_at_least(meter: &StallMeter, u: &Unit, within: Duration, min: usize) {
    // at 10 Hz, `within` holds 10 x within kicks; the slack is what the missing ones take
    let slack = within.saturating_sub(Duration::from_millis(100) * min as u32) / 2;
    meter.judge(
        &format!("{}: at least {min} watchdog kicks in {within:?}", u.name),
        slack,
        || {
            let n = kicks(u, within);
            if n >= min {
                Ok(())
            } else {
                Err(Failed::Check(format!("{n} kicks")))
            }
        },
    );
}

/// Datagrams from `u` within `within`, stopping early at `want`.
fn messages(u: &Unit, within: Duration, want: Option<&str>) -> Vec<String> {
    let until = Instant::now() + within;
    let mut got = Vec::new();
    let mut buf = [0u8; 512];
    while Instant::now() < until {
        if let Ok(n) = u.notify.recv(&mut buf) {
            let m = String::from_utf8_lossy(&buf[..n]).into_owned();
            let hit = want.is_some_and(|w| m.contains(w));
            got.push(m);
            if hit {
                break;
            }
        }
    }
    got
}

fn start(dir: &Path, inst: &str, name: &'static str, program: &str, args: &[&str]) -> Unit {
    let sock_path = dir.join(format!("notify-{name}"));
    let _ = std::fs::remove_file(&sock_path);
    let notify = UnixDatagram::bind(&sock_path).unwrap();
    notify
        .set_read_timeout(Some(Duration::from_millis(50)))
        .unwrap();
    let mut cmd = Command::new(bin_dir().join(program));
    cmd.args(args)
        .args(["--config", "deploy/config/vm.toml", "--instance", inst])
        .current_dir(root())
        .env("NOTIFY_SOCKET", &sock_path)
        .env("WATCHDOG_USEC", "1000000")
        .env("CREDENTIALS_DIRECTORY", dir.join("cred"))
        .env_remove("QOLO_CONFIG")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(
            std::fs::File::create(dir.join(format!("{name}.log")))
                .map(Stdio::from)
                .unwrap(),
        );
    qolo_mesh::die_with_parent(&mut cmd);
    let child = cmd.spawn().unwrap();
    Unit {
        name,
        child,
        notify,
    }
}

fn ready(u: &Unit, dir: &Path) {
    let got = messages(u, Duration::from_secs(10), Some("READY=1"));
    assert!(
        got.iter().any(|m| m == "READY=1"),
        "{} never said READY: {got:?}; log: {}",
        u.name,
        std::fs::read_to_string(dir.join(format!("{}.log", u.name))).unwrap_or_default()
    );
}

fn kicks(u: &Unit, within: Duration) -> usize {
    messages(u, within, None)
        .iter()
        .filter(|m| *m == "WATCHDOG=1")
        .count()
}

fn signal(u: &Unit, sig: &str) {
    let ok = Command::new("kill")
        .args([sig, &u.child.id().to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok, "kill {sig} {}", u.name);
}

/// The instance's iceoryx2 files that others (not the services' user or group) may open.
fn open_to_others(inst: &str) -> Vec<String> {
    let prefix = format!("iox2_{inst}_");
    let mut out = Vec::new();
    for dir in [PathBuf::from("/dev/shm"), PathBuf::from("/tmp/iceoryx2")] {
        let mut stack = vec![dir];
        while let Some(d) = stack.pop() {
            let Ok(entries) = std::fs::read_dir(&d) else {
                continue;
            };
            for e in entries.filter_map(|e| e.ok()) {
                let Ok(meta) = e.metadata() else { continue };
                let name = e.file_name().to_string_lossy().into_owned();
                if meta.is_dir() {
                    stack.push(e.path());
                } else if name.starts_with(&prefix) && meta.permissions().mode() & 0o007 != 0 {
                    out.push(format!("{:o} {name}", meta.permissions().mode() & 0o777));
                }
            }
        }
    }
    out
}

/// The threads' stacks of a hung process, if gdb is there to read them.
fn stacks(pid: u32) -> String {
    Command::new("gdb")
        .args([
            "-p",
            &pid.to_string(),
            "-batch",
            "-ex",
            "thread apply all bt",
        ])
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).into_owned())
        .unwrap_or_else(|e| format!("(no gdb: {e})"))
}

#[test]
fn the_mesh_as_systemd_runs_it_ready_watchdog_restart_and_modes() {
    let _one_at_a_time = MESH.lock().unwrap_or_else(|e| e.into_inner());
    let meter = StallMeter::start();
    let inst = instance("device");
    let dir = std::env::temp_dir().join(&inst);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let cred = dir.join("cred");
    let cred_s = cred.to_str().unwrap().to_string();
    let mcap = dir.join("run.mcap");

    // the owner first: READY once it holds every service and the key exists
    let owner = start(&dir, &inst, "mesh", "qolo", &["mesh", "--key-dir", &cred_s]);
    ready(&owner, &dir);
    let key = std::fs::read_to_string(cred.join("qolo-command-key")).unwrap();
    let mode = std::fs::metadata(cred.join("qolo-command-key"))
        .unwrap()
        .permissions()
        .mode();
    assert_eq!(mode & 0o077, 0, "key readable by others: {mode:o}");

    // then the chain, each after the one before said READY (After= with Type=notify)
    let mut units = Vec::new();
    for (name, program, args) in [
        ("sim", "qolo-sim", vec![]),
        (
            "logger",
            "qolo-logger",
            vec!["--out", mcap.to_str().unwrap()],
        ),
        ("sensors", "qolo-sensors", vec![]),
        ("intent", "qolo-intent", vec![]),
        ("safety", "qolo-safety", vec![]),
        ("motor", "qolo-motor", vec![]),
    ] {
        let u = start(&dir, &inst, name, program, &args);
        ready(&u, &dir);
        units.push(u);
    }
    // every loop kicks its watchdog (heartbeat 10 Hz in vm.toml)
    for u in units.iter().chain(std::iter::once(&owner)) {
        kicks_at_least(&meter, u, Duration::from_millis(1500), 5);
    }
    assert_eq!(open_to_others(&inst), Vec::<String>::new());

    // a stopped supervisor stops kicking: systemd's watchdog would fire...
    let safety = units.iter().find(|u| u.name == "safety").unwrap();
    signal(safety, "-STOP");
    let _ = messages(safety, Duration::from_millis(200), None);
    assert_eq!(kicks(safety, Duration::from_millis(1500)), 0);
    // ...while the others kick on: one stopped process takes nobody down
    for u in units.iter().filter(|u| u.name != "safety") {
        kicks_at_least(&meter, u, Duration::from_millis(500), 2);
    }
    signal(safety, "-CONT");
    kicks_at_least(&meter, safety, Duration::from_millis(1500), 5);

    // a killed motor is started again, as Restart=on-failure does, and says READY again
    let k = units.iter().position(|u| u.name == "motor").unwrap();
    signal(&units[k], "-KILL");
    let _ = units[k].child.wait();
    units.remove(k);
    let motor = start(&dir, &inst, "motor", "qolo-motor", &[]);
    ready(&motor, &dir);
    kicks_at_least(&meter, &motor, Duration::from_millis(1500), 5);
    units.push(motor);

    // nobody else may own the instance beside the owner: not a second owner, not qolo up
    for args in [
        vec!["mesh", "--key-dir", cred_s.as_str()],
        vec!["up", "--duration-s", "1"],
    ] {
        let out = output_within(
            Command::new(bin_dir().join("qolo"))
                .args(&args)
                .args(["--instance", &inst])
                .current_dir(root()),
            RUN_LIMIT,
        );
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains("already run by pid"), "{args:?}: {stderr}");
    }

    // the owner dies and comes back: the key the running processes hold stays
    drop(owner);
    let owner = start(&dir, &inst, "mesh", "qolo", &["mesh", "--key-dir", &cred_s]);
    ready(&owner, &dir);
    assert_eq!(
        std::fs::read_to_string(cred.join("qolo-command-key")).unwrap(),
        key
    );
    for u in &units {
        kicks_at_least(&meter, u, Duration::from_millis(500), 2);
    }

    // a clean stop, as systemctl stop qolo.target does: the chain, then the owner
    for u in units.iter_mut().rev() {
        signal(u, "-TERM");
        let t = Instant::now();
        while u.child.try_wait().unwrap().is_none() {
            if t.elapsed() > Duration::from_secs(5) {
                panic!("{} ignores SIGTERM: {}", u.name, stacks(u.child.id()));
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    drop(units);
    drop(owner);
    let _ = std::fs::remove_dir_all(&dir);
    forget_instance(&inst);
    qolo_mesh::remove_instance_leftovers(&inst);
}
