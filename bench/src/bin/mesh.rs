//! `qolo-bench-mesh`: the mesh itself, measured from outside. Starts `qolo up` on the sim with
//! a user who keeps driving in circles, joins the instance as a monitor (one more subscriber
//! on the four control topics, nobody woken), and matches each torso sample to the intent,
//! drive command and wheel state that carry its stamp as their origin. The wheel state is
//! published right after the cycle's CAN frames were written, so its stamp is "CAN frame
//! written". CPU, context switches and peak RSS of every mesh process come from /proc,
//! sampled after the warm-up and at the end. Prints one JSON object (`MeshRun`).

use clap::Parser;
use qolo_bench::{cost, jitter, snapshot, ChainReport, MeshRun, Percentiles, ProcSnapshot};
use qolo_mesh::{now_ns, Mesh};
use qolo_msg::{DriveCommand, Intent, Topic, TorsoSample, WheelState};
use std::collections::HashMap;
use std::io::{BufRead, IsTerminal};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(about = "Measure the running mesh: latency per hop, CAN frame jitter, CPU per cycle")]
struct Args {
    /// Config of the mesh (its rate is replaced by --rate-hz).
    #[arg(long, default_value = "deploy/config/vm.toml")]
    config: PathBuf,
    /// Control rate [Hz], 50 to 1000 (mesh.rate_hz).
    #[arg(long, default_value_t = 400.0)]
    rate_hz: f64,
    /// Measured time [s], after the warm-up.
    #[arg(long, default_value_t = 30.0)]
    duration_s: f64,
    /// Time after the mesh is ready that is not measured [s] (the drives configure, the
    /// supervisor arms, the user starts driving).
    #[arg(long, default_value_t = 3.0)]
    warmup_s: f64,
    /// Start the processes with --realtime (the config's [realtime] priorities).
    #[arg(long)]
    realtime: bool,
    /// Scenario the sim's user follows (default: the bench's drive in circles).
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Where the run's config, logs and recording go (default: a fresh directory in /tmp).
    #[arg(long)]
    log_dir: Option<PathBuf>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    match run(&args) {
        Ok(r) => match serde_json::to_string(&r) {
            Ok(s) => {
                println!("{s}");
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("qolo-bench-mesh: {e}");
                ExitCode::FAILURE
            }
        },
        Err(e) => {
            eprintln!("qolo-bench-mesh: {e}");
            ExitCode::from(2)
        }
    }
}

fn check(args: &Args) -> Result<(), String> {
    let in_range = |x: f64, lo: f64, hi: f64| x.is_finite() && (lo..=hi).contains(&x);
    if !in_range(args.rate_hz, 50.0, 1000.0) {
        return Err(format!("--rate-hz {}: must be 50 to 1000", args.rate_hz));
    }
    if !in_range(args.duration_s, 1.0, 3600.0) {
        return Err(format!(
            "--duration-s {}: must be 1 to 3600",
            args.duration_s
        ));
    }
    if !in_range(args.warmup_s, 0.0, 60.0) {
        return Err(format!("--warmup-s {}: must be 0 to 60", args.warmup_s));
    }
    Ok(())
}

/// The config at `rate_hz`: the file with mesh.rate_hz replaced, and the brake line's pulse
/// stretched to more than two periods where a slow rate needs it. Validated as `qolo up` will.
fn config_at(path: &Path, rate_hz: f64, out: &Path) -> Result<qolo_config::Config, String> {
    let base = qolo_mesh::load_config(Some(path))?;
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("{}: cannot read: {e}", path.display()))?;
    let mut doc: toml::Table = text
        .parse()
        .map_err(|e| format!("{}: {e}", path.display()))?;
    let table = |doc: &mut toml::Table, key: &str| -> Result<toml::Table, String> {
        match doc.remove(key) {
            None => Ok(toml::Table::new()),
            Some(toml::Value::Table(t)) => Ok(t),
            Some(_) => Err(format!("{}: [{key}] is not a table", path.display())),
        }
    };
    let mut mesh = table(&mut doc, "mesh")?;
    mesh.insert("rate_hz".into(), toml::Value::Float(rate_hz));
    doc.insert("mesh".into(), toml::Value::Table(mesh));
    let period_ms = 1e3 / rate_hz;
    if base.safety.brake_line.pulse_ms <= 2.0 * period_ms {
        let mut safety = table(&mut doc, "safety")?;
        let mut line = table(&mut safety, "brake_line")?;
        line.insert("pulse_ms".into(), toml::Value::Float(2.5 * period_ms));
        safety.insert("brake_line".into(), toml::Value::Table(line));
        doc.insert("safety".into(), toml::Value::Table(safety));
    }
    let text = toml::to_string(&doc).map_err(|e| format!("writing the run's config: {e}"))?;
    std::fs::write(out, text).map_err(|e| format!("{}: cannot write: {e}", out.display()))?;
    qolo_mesh::load_config(Some(out)).map_err(|e| format!("the config at {rate_hz} Hz: {e}"))
}

fn bin_dir() -> Result<PathBuf, String> {
    let exe = std::env::current_exe().map_err(|e| format!("cannot find my own binary: {e}"))?;
    exe.parent()
        .map(Path::to_path_buf)
        .ok_or_else(|| "cannot find the directory of my own binary".into())
}

/// Children of `parent` with their command names (/proc/PID/comm).
fn children(parent: u32) -> Vec<(u32, String)> {
    let mut out = Vec::new();
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return out;
    };
    for e in dir.flatten() {
        let Some(pid) = e.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
            continue;
        };
        let ppid = stat
            .rsplit_once(')')
            .and_then(|(_, rest)| rest.split_whitespace().nth(1))
            .and_then(|p| p.parse::<u32>().ok());
        if ppid == Some(parent) {
            let name = std::fs::read_to_string(format!("/proc/{pid}/comm"))
                .map(|s| s.trim().trim_start_matches("qolo-").to_string())
                .unwrap_or_default();
            out.push((pid, name));
        }
    }
    out.sort();
    out
}

/// Stops `child` with SIGINT (a clean stop of the whole mesh), SIGKILL after 15 s.
fn stop(child: &mut Child) {
    use nix::sys::signal::{kill, Signal};
    let pid = nix::unistd::Pid::from_raw(child.id() as i32);
    let _ = kill(pid, Signal::SIGINT);
    let until = Instant::now() + Duration::from_secs(15);
    while Instant::now() < until {
        if let Ok(Some(_)) = child.try_wait() {
            return;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = child.kill();
    let _ = child.wait();
}

/// Kills the mesh when dropped, then removes what the throwaway instance left in /dev/shm
/// (iceoryx2's files, the launcher's lock, a latched fault): an error on the way out leaves
/// nothing running and nothing behind.
struct Launched(Child, String);

impl Drop for Launched {
    fn drop(&mut self) {
        stop(&mut self.0);
        qolo_mesh::remove_instance_leftovers(&self.1);
        let _ = std::fs::remove_file(qolo_mesh::lock_path(&self.1));
        let _ = qolo_mesh::remove_private(&self.1, true);
    }
}

fn run(args: &Args) -> Result<MeshRun, String> {
    check(args)?;
    let pid = std::process::id();
    let log_dir = args
        .log_dir
        .clone()
        .unwrap_or_else(|| std::env::temp_dir().join(format!("qolo-bench-{pid}")));
    std::fs::create_dir_all(&log_dir)
        .map_err(|e| format!("{}: cannot create: {e}", log_dir.display()))?;
    let config_path = log_dir.join("config.toml");
    let cfg = config_at(&args.config, args.rate_hz, &config_path)?;
    let instance = format!("bench{pid}");
    let (up, ready_s) = launch(args, &config_path, &log_dir, &instance)?;
    eprintln!(
        "qolo-bench-mesh: {} Hz: mesh ready in {:.2} s; warm-up {} s, then {} s measured",
        args.rate_hz, ready_s, args.warmup_s, args.duration_s
    );
    let heard = listen(args, &cfg, &instance, up.0.id())?;
    // our node is gone first, so that nothing of the instance is alive when it is cleaned
    drop(up);
    let (report, unmatched) = report(args, &cfg, heard);
    Ok(MeshRun {
        report,
        ready_s: Some(ready_s),
        unmatched,
        log_dir,
    })
}

/// Starts `qolo up` on the bench's scenario and waits for it to say the mesh is ready;
/// returns it and the time it took [s].
fn launch(
    args: &Args,
    config_path: &Path,
    log_dir: &Path,
    instance: &str,
) -> Result<(Launched, f64), String> {
    let scenario = args.scenario.clone().unwrap_or_else(|| {
        PathBuf::from(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/scenarios/drive-in-circles.toml"
        ))
    });
    let total_s = args.warmup_s + args.duration_s + 30.0;
    let mut cmd = Command::new(bin_dir()?.join("qolo"));
    cmd.arg("up")
        .arg("--config")
        .arg(config_path)
        .args(["--instance", instance])
        .arg("--scenario")
        .arg(&scenario)
        .args(["--duration-s", &format!("{total_s}")])
        .arg("--log-dir")
        .arg(log_dir)
        .args(["--status-every-s", "0"])
        .env_remove("QOLO_CONFIG")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(
            std::fs::File::create(log_dir.join("up.stderr"))
                .map(Stdio::from)
                .unwrap_or_else(|_| Stdio::null()),
        );
    if args.realtime {
        cmd.arg("--realtime");
    }
    qolo_mesh::die_with_parent(&mut cmd);
    let mut child = cmd
        .spawn()
        .map_err(|e| format!("cannot start qolo up: {e}"))?;
    let stdout = child.stdout.take();
    let up = Launched(child, instance.to_string());
    // `qolo up` says when the plant first stepped with every control process running
    let (ready_tx, ready_rx) = mpsc::channel::<f64>();
    if let Some(out) = stdout {
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(out).lines().map_while(Result::ok) {
                if let Some(s) = line
                    .split("mesh ready in ")
                    .nth(1)
                    .and_then(|r| r.split_whitespace().next())
                    .and_then(|s| s.parse::<f64>().ok())
                {
                    let _ = ready_tx.send(s);
                }
            }
        });
    }
    match ready_rx.recv_timeout(Duration::from_secs(30)) {
        Ok(s) => Ok((up, s)),
        Err(_) => Err(format!(
            "the mesh was not ready within 30 s (see {})",
            log_dir.join("up.stderr").display()
        )),
    }
}

/// What the monitor heard: each stage's (origin, stamp) pairs, and the processes' CPU at
/// the start and the end of the measured window.
struct Heard {
    /// The window [ns, CLOCK_MONOTONIC].
    window: (u64, u64),
    torso: Vec<(u64, u64)>,
    intent: Vec<(u64, u64)>,
    drive: Vec<(u64, u64)>,
    wheels: Vec<(u64, u64)>,
    before: Vec<(u32, String, ProcSnapshot)>,
    after: Vec<(u32, String, ProcSnapshot)>,
}

/// Joins the instance as a monitor (one more subscriber on the four control topics, nobody
/// woken) and takes every stage's stamps through the warm-up and the measured window.
fn listen(
    args: &Args,
    cfg: &qolo_config::Config,
    instance: &str,
    up_pid: u32,
) -> Result<Heard, String> {
    let pid = std::process::id();
    let mesh =
        Mesh::join(&format!("bench{pid}"), instance, &cfg.mesh).map_err(|e| e.to_string())?;
    let mut torso_rx = mesh
        .monitor_subscriber::<TorsoSample>(64)
        .map_err(|e| e.to_string())?;
    let mut intent_rx = mesh
        .monitor_subscriber::<Intent>(64)
        .map_err(|e| e.to_string())?;
    let mut drive_rx = mesh
        .monitor_subscriber::<DriveCommand>(64)
        .map_err(|e| e.to_string())?;
    let mut wheels_rx = mesh
        .monitor_subscriber::<WheelState>(64)
        .map_err(|e| e.to_string())?;
    let t0 = now_ns() + (args.warmup_s * 1e9) as u64;
    let t1 = t0 + (args.duration_s * 1e9) as u64;
    let expect = (args.duration_s * args.rate_hz) as usize + 64;
    let mut h = Heard {
        window: (t0, t1),
        torso: Vec::with_capacity(expect),
        intent: Vec::with_capacity(expect),
        drive: Vec::with_capacity(expect),
        wheels: Vec::with_capacity(expect),
        before: Vec::new(),
        after: Vec::new(),
    };
    fn take<T: Topic>(v: &mut Vec<(u64, u64)>, m: &T) {
        v.push((m.header().origin_ns, m.header().stamp_ns));
    }
    let procs = || -> Vec<(u32, String, ProcSnapshot)> {
        children(up_pid)
            .into_iter()
            .filter_map(|(p, n)| snapshot(p).map(|s| (p, n, s)))
            .collect()
    };
    let mut next_progress = now_ns() + 1_000_000_000;
    while mesh.running() {
        std::thread::sleep(Duration::from_millis(4));
        let now = now_ns();
        torso_rx.drain(|m| h.torso.push((m.header.stamp_ns, m.header.stamp_ns)));
        intent_rx.drain(|m| take(&mut h.intent, m));
        drive_rx.drain(|m| take(&mut h.drive, m));
        wheels_rx.drain(|m| take(&mut h.wheels, m));
        if h.before.is_empty() && now >= t0 {
            h.before = procs();
        }
        if now >= t1 {
            h.after = procs();
            break;
        }
        if now >= next_progress {
            // a terminal sees a countdown, a log a line every 10 s
            let tty = std::io::stderr().is_terminal();
            next_progress += if tty { 1_000_000_000 } else { 10_000_000_000 };
            let left = t1.saturating_sub(now) as f64 * 1e-9;
            if tty {
                eprint!("\rqolo-bench-mesh: {left:5.0} s to go ");
            } else {
                eprintln!("qolo-bench-mesh: {left:.0} s to go");
            }
        }
    }
    if std::io::stderr().is_terminal() {
        eprintln!();
    }
    if h.after.is_empty() {
        return Err("interrupted before the end of the run".into());
    }
    Ok(h)
}

/// The figures of the measured window: every stage keeps the torso stamp as the origin, so
/// each sample is matched on it. Returns the report and the samples no stage matched.
fn report(args: &Args, cfg: &qolo_config::Config, h: Heard) -> (ChainReport, u64) {
    let (t0, t1) = h.window;
    let in_window = |t: u64| (t0..t1).contains(&t);
    let first = |v: &[(u64, u64)]| {
        let mut m: HashMap<u64, u64> = HashMap::with_capacity(v.len());
        for (origin, stamp) in v {
            m.entry(*origin).or_insert(*stamp);
        }
        m
    };
    let (intent_at, drive_at, wheels_at) = (first(&h.intent), first(&h.drive), first(&h.wheels));
    let (mut e2e, mut h1, mut h2, mut h3) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut cycles = 0u64;
    let mut unmatched = 0u64;
    for (_, origin) in h.torso.iter().filter(|(_, t)| in_window(*t)) {
        cycles += 1;
        match (
            intent_at.get(origin),
            drive_at.get(origin),
            wheels_at.get(origin),
        ) {
            (Some(i), Some(d), Some(w)) => {
                e2e.push(w.saturating_sub(*origin));
                h1.push(i.saturating_sub(*origin));
                h2.push(d.saturating_sub(*i));
                h3.push(w.saturating_sub(*d));
            }
            _ => unmatched += 1,
        }
    }
    let mut frames: Vec<u64> = h
        .wheels
        .iter()
        .map(|(_, t)| *t)
        .filter(|t| in_window(*t))
        .collect();
    frames.sort_unstable();
    let (output_jitter, gaps) = jitter(&frames, cfg.mesh.period_ns());
    let processes = h
        .before
        .iter()
        .filter_map(|(p, n, b)| {
            h.after
                .iter()
                .find(|(q, _, _)| q == p)
                .map(|(_, _, a)| cost(n, *b, *a, cycles))
        })
        .collect();
    let report = ChainReport {
        chain: "mesh".into(),
        rate_hz: args.rate_hz,
        channels: qolo_msg::CHANNELS,
        fifo_priority: if args.realtime {
            cfg.realtime.priority_of(qolo_msg::node::MOTOR).unwrap_or(0)
        } else {
            0
        },
        duration_s: args.duration_s,
        cycles,
        delivered: e2e.len() as u64,
        end_to_end: Percentiles::of(&mut e2e),
        hops: vec![
            ("sensors->intent".into(), Percentiles::of(&mut h1)),
            ("intent->safety".into(), Percentiles::of(&mut h2)),
            ("safety->motor".into(), Percentiles::of(&mut h3)),
        ],
        output_jitter,
        gaps_over_two_periods: gaps,
        processes,
        ..ChainReport::default()
    }
    .total();
    (report, unmatched)
}
