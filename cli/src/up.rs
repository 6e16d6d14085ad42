//! `qolo up`: launch, supervise, inject faults, watch, stop cleanly, judge.

use crate::inject::{self, FakeTime, Flood, Rogue, Storm};
use crate::record::Recorder;
use crate::verdict::{self, FaultRecord};
use crate::watch::LoopWatch;
use crate::UpArgs;
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use qolo_mesh::{load_config, now_ns, Mesh};
use qolo_msg::{node, CanToMaster, Posture, SafetyState};
use qolo_sim::scenario::{FaultAction, Scenario};
use std::fs::File;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, Stdio};
use std::time::{Duration, Instant};

/// Start order: the plant first (it stands in for the hardware), the logger before the
/// control processes so that it records their start.
const ORDER: [&str; 6] = [
    node::SIM,
    node::LOGGER,
    node::SENSORS,
    node::INTENT,
    node::SAFETY,
    node::MOTOR,
];
/// Wait before restarting a crashed child.
const RESTART_BACKOFF: Duration = Duration::from_millis(500);
/// The processes that seal or check the control path: only they are handed the key.
const KEY_HOLDERS: [&str; 5] = [
    node::SENSORS,
    node::INTENT,
    node::SAFETY,
    node::MOTOR,
    node::SIM,
];
/// A launcher step that takes this long is stuck (stopping the processes takes at most 3 s).
const STUCK_AFTER: Duration = Duration::from_secs(10);
/// A process counts as up only while its heartbeats, from its own pid, are this fresh.
const HEARTBEAT_FRESH: Duration = Duration::from_secs(1);

struct Proc {
    name: &'static str,
    child: Option<Child>,
    /// When it died, if it is waiting for its restart.
    died_at: Option<Instant>,
    restarts: u32,
    /// When the current incarnation was started.
    spawned_at: Instant,
    /// CPU time of earlier incarnations [clock ticks].
    cpu_ticks_before: u64,
    /// CPU time of the current incarnation when last read [clock ticks].
    cpu_ticks_now: u64,
    stopped: bool,
}

fn fail(msg: impl std::fmt::Display) -> ExitCode {
    eprintln!("qolo up: {msg}");
    ExitCode::from(2)
}

fn bin_dir() -> Result<PathBuf, String> {
    let exe = std::env::current_exe().map_err(|e| format!("cannot find my own binary: {e}"))?;
    exe.parent()
        .map(Path::to_path_buf)
        .ok_or_else(|| "cannot find the directory of my own binary".into())
}

/// CPU time (user + system) of a process [clock ticks], from /proc.
fn cpu_ticks(pid: u32) -> u64 {
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return 0;
    };
    // fields after the parenthesised command name; utime and stime are fields 14 and 15
    let Some(rest) = stat.rsplit(')').next() else {
        return 0;
    };
    let f: Vec<&str> = rest.split_whitespace().collect();
    let get = |i: usize| f.get(i).and_then(|s| s.parse::<u64>().ok()).unwrap_or(0);
    get(11) + get(12)
}

fn clk_tck() -> f64 {
    nix::unistd::sysconf(nix::unistd::SysconfVar::CLK_TCK)
        .ok()
        .flatten()
        .map(|v| v as f64)
        .unwrap_or(100.0)
}

pub fn run(args: UpArgs) -> ExitCode {
    // Everything that can be wrong with the input is refused before anything starts.
    let cfg = match load_config(args.common.config.as_deref()) {
        Ok(c) => c,
        Err(e) => return fail(e),
    };
    let scenario = match args.scenario.as_deref().map(Scenario::load).transpose() {
        Ok(s) => s,
        Err(e) => return fail(e),
    };
    if let Some(d) = args.duration_s {
        if !(d.is_finite() && d > 0.0) {
            return fail(format!(
                "--duration-s must be a positive number of seconds, got {d}"
            ));
        }
    }
    if !(0.0..=3600.0).contains(&args.status_every_s) {
        return fail(format!(
            "--status-every-s must be within [0, 3600] seconds, got {}",
            args.status_every_s
        ));
    }
    let bins = match bin_dir() {
        Ok(b) => b,
        Err(e) => return fail(e),
    };
    for name in ORDER {
        let p = bins.join(format!("qolo-{name}"));
        if !p.exists() {
            return fail(format!(
                "{} is missing: build the workspace first (cargo build --release)",
                p.display()
            ));
        }
    }
    let instance = args.common.instance.clone();
    // One launcher per instance: a second one names the holder and touches nothing.
    let (_lock, iox) = match qolo_mesh::claim_instance(&instance) {
        Ok(c) => c,
        Err(e) => return fail(e),
    };
    // Processes of this instance that no launcher owns (started by hand, or the children of
    // a launcher that just died and are still going): not ours to kill, and not to be mixed in.
    let orphans_gone = Instant::now() + Duration::from_secs(1);
    let orphans = loop {
        let live = qolo_mesh::live_nodes(&iox);
        if live.is_empty() || Instant::now() >= orphans_gone {
            break live;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    if !orphans.is_empty() {
        let who: Vec<String> = orphans
            .iter()
            .map(|(pid, name)| format!("pid {pid} ({name})"))
            .collect();
        return fail(format!(
            "instance {instance:?} has processes no launcher owns: {}; stop them and start again",
            who.join(", ")
        ));
    }
    // Nothing of the instance is alive: start from nothing half-made. The latch store stays,
    // unless a scenario starts a fresh device.
    qolo_mesh::cleanup_dead_nodes(&iox);
    qolo_mesh::remove_instance_leftovers(&instance);
    let fresh = scenario.as_ref().is_some_and(|(s, _)| !s.keep_latches);
    let kept = crate::latches::kept(&instance);
    qolo_mesh::remove_private(&instance, fresh);
    if let Err(e) = qolo_mesh::ensure_instance_dir(&instance) {
        return fail(e);
    }
    // A child killed while creating a segment would leave its next opener waiting for ever.
    if let Err(e) = qolo_mesh::spawn_unsized_segment_sweeper(&instance) {
        return fail(format!("cannot start the shared-memory sweeper: {e}"));
    }
    let inherited = match (&kept, fresh) {
        (Some(k), true) => {
            say!(
                "qolo up: a scenario starts as a fresh device: {} of an earlier run forgotten \
                 (keep_latches = true in the scenario keeps them)",
                k.describe()
            );
            None
        }
        (Some(k), false) => {
            say!(
                "qolo up: {} kept from an earlier run ({}): the supervisor holds them until the \
                 reset input is pressed with neutral intent; `qolo clean --instance {instance} \
                 --latched-faults` forgets them",
                k.describe(),
                qolo_mesh::latch_file(&instance).display()
            );
            Some(k.clone())
        }
        (None, _) => None,
    };
    let run_dir = args.log_dir.join(&instance);
    if let Err(e) = std::fs::create_dir_all(&run_dir) {
        return fail(format!("log dir {}: {e}", run_dir.display()));
    }
    // A scenario that steps the wall clock runs every process with the wall-clock shim
    // preloaded; the monotonic clock is left alone, and the step must change nothing.
    let faketime = match scenario.as_ref().filter(|(s, _)| s.steps_clock()) {
        None => None,
        Some(_) => match FakeTime::new(&run_dir) {
            Ok(f) => Some(f),
            Err(e) => return fail(e),
        },
    };
    // A fresh command key for this power-up, handed only to the key holders.
    let credentials = qolo_mesh::credentials_dir(&instance);
    let key = match qolo_mesh::generate_command_key()
        .and_then(|k| qolo_mesh::write_credentials(&credentials, &k).map(|()| k))
    {
        Ok(k) => k,
        Err(e) => return fail(e),
    };
    // the key goes with us, on every way out
    let _credentials = qolo_mesh::CredentialsGuard(credentials.clone());
    // From here on a step that never returns ends the launcher instead of hanging it.
    let watch = LoopWatch::start(STUCK_AFTER, credentials.clone());
    watch.at("joining the mesh");
    let mesh = match Mesh::join("qolo-up", &instance, &cfg.mesh) {
        Ok(m) => m,
        Err(e) => return fail(e),
    };
    // We create every service, once, and hold it until the end: no child's death removes one.
    watch.at("creating the services");
    let services = match mesh.own_services() {
        Ok(o) => o,
        Err(e) => return fail(e),
    };
    // The recording judges the supervisor's commands only: a rogue's are counted, not judged.
    let mut rec = match Recorder::new(&mesh, &key) {
        Ok(r) => r,
        Err(e) => return fail(e),
    };

    let spawn = |name: &str| -> Result<Child, String> {
        let log = run_dir.join(format!("{name}.log"));
        let out = File::options()
            .create(true)
            .append(true)
            .open(&log)
            .map_err(|e| format!("{}: {e}", log.display()))?;
        let err = out
            .try_clone()
            .map_err(|e| format!("{}: {e}", log.display()))?;
        let mut cmd = Command::new(bins.join(format!("qolo-{name}")));
        // Our children answer to us, not to a service manager that may have started us.
        for k in ["NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID"] {
            cmd.env_remove(k);
        }
        cmd.env("QOLO_INSTANCE", &instance)
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err);
        if KEY_HOLDERS.contains(&name) {
            cmd.env(qolo_mesh::credentials::CREDENTIALS_ENV, &credentials);
        } else {
            cmd.env_remove(qolo_mesh::credentials::CREDENTIALS_ENV);
        }
        qolo_mesh::die_with_parent(&mut cmd);
        match &args.common.config {
            Some(c) => {
                cmd.env("QOLO_CONFIG", c);
            }
            None => {
                cmd.env_remove("QOLO_CONFIG");
            }
        }
        if let Some(ft) = &faketime {
            ft.apply(&mut cmd);
        }
        if args.common.realtime && name != node::SIM {
            cmd.arg("--realtime");
        }
        if name == node::SIM {
            if let Some(s) = &args.scenario {
                cmd.arg("--scenario").arg(s);
            }
            if let Some(t) = &args.truth {
                cmd.arg("--truth").arg(t);
            }
            if let Some(seed) = args.user_seed {
                cmd.arg("--user-seed").arg(seed.to_string());
            }
        }
        if name == node::LOGGER {
            cmd.arg("--out").arg(run_dir.join("run.mcap"));
            if let Some(s) = &args.scenario {
                cmd.arg("--scenario").arg(s);
            }
        }
        cmd.spawn()
            .map_err(|e| format!("starting qolo-{name}: {e}"))
    };

    let started = Instant::now();
    let mut procs: Vec<Proc> = Vec::new();
    let mut order: Vec<&'static str> = ORDER.to_vec();
    if let Some(wanted) = scenario.as_ref().and_then(|(s, _)| s.start_order.as_ref()) {
        // the plant first (it is the hardware), then the scenario's order
        order = std::iter::once(node::SIM)
            .chain(
                wanted
                    .iter()
                    .filter_map(|w| ORDER.iter().copied().find(|n| n == w)),
            )
            .collect();
    }
    let faults = scenario
        .as_ref()
        .map(|(s, _)| s.faults.clone())
        .unwrap_or_default();
    let mut fault_log: Vec<Option<FaultRecord>> = vec![None; faults.len()];
    let mut rogues: Vec<Rogue> = Vec::new();
    for name in order {
        match spawn(name) {
            Ok(child) => procs.push(Proc {
                name,
                child: Some(child),
                died_at: None,
                restarts: 0,
                spawned_at: Instant::now(),
                cpu_ticks_before: 0,
                cpu_ticks_now: 0,
                stopped: false,
            }),
            Err(e) => {
                stop_all(&mut procs);
                return fail(e);
            }
        }
        // The logger records the control processes' start: they wait until it listens (its
        // first heartbeat comes after its subscriptions), as systemd's After= and READY do
        // on the device. A logger that does not come up within 3 s delays nothing further.
        if name == node::LOGGER {
            let waited = Instant::now();
            while waited.elapsed() < Duration::from_secs(3)
                && !procs.last().is_some_and(|p| p.up(&rec))
                && mesh.running()
            {
                std::thread::sleep(Duration::from_millis(5));
                rec.poll();
            }
        }
        // A rogue that is there before any control process: right after the plant.
        if name == node::SIM {
            for (i, f) in faults.iter().enumerate().filter(|(_, f)| f.before_start) {
                match Rogue::new(&mesh, i, f.for_s, false) {
                    Ok(r) => {
                        say!("qolo up: fault {i}: a rogue publishes drive commands before the supervisor starts");
                        rogues.push(r);
                        if let Some(slot) = fault_log.get_mut(i) {
                            *slot = Some(FaultRecord {
                                at_ns: now_ns(),
                                speed_mps: 0.0,
                                refused: None,
                            });
                        }
                    }
                    Err(e) => eprintln!("qolo up: fault {i}: rogue: {e}"),
                }
            }
        }
    }
    say!(
        "qolo up: instance {:?}, {} processes, logs in {}{}",
        instance,
        procs.len(),
        run_dir.display(),
        scenario
            .as_ref()
            .map(|(s, _)| format!(", scenario {}", s.name))
            .unwrap_or_default()
    );

    let tty = std::io::stdout().is_terminal();
    let status_every = Duration::from_secs_f64(args.status_every_s.max(0.01));
    let mut next_status = Instant::now() + status_every;
    let mut storms: Vec<Storm> = Vec::new();
    let mut resume: Vec<(Instant, Pid, &'static str)> = Vec::new();
    // folders planted by plant_at_latch_store faults with for_s: when to remove each
    let mut unplant: Vec<(Instant, PathBuf)> = Vec::new();
    let mut flood: Option<Flood> = None;
    let mut ready_at: Option<Instant> = None;
    let mut ready_timed_out = false;
    let mut done_since: Option<Instant> = None;
    let mut outcome = "stopped by Ctrl-C";
    let limit = args
        .duration_s
        .or(scenario.as_ref().map(|(s, _)| s.duration_s));
    let ready_timeout = Duration::from_secs(20);

    while mesh.running() {
        watch.at("supervising");
        std::thread::sleep(Duration::from_millis(5));
        watch.at("reading the mesh");
        rec.poll();
        watch.at("supervising");
        // Supervise: a child that exits is reported and restarted after a pause.
        for p in procs.iter_mut() {
            if let Some(child) = p.child.as_mut() {
                if let Ok(Some(status)) = child.try_wait() {
                    let pid = child.id();
                    eprintln!(
                        "\nqolo up: {} (pid {pid}) exited: {status}; restarting",
                        p.name
                    );
                    // a reaped child is gone from /proc: keep what it had used
                    p.cpu_ticks_before += p.cpu_ticks_now;
                    p.cpu_ticks_now = 0;
                    p.child = None;
                    p.died_at = Some(Instant::now());
                }
            }
            if p.child.is_none() && p.died_at.is_some_and(|t| t.elapsed() >= RESTART_BACKOFF) {
                // What the dead one held (its ports, its slot of a single-publisher service)
                // is reclaimed by us, the long-lived owner, before its successor needs it.
                watch.at("removing what dead processes held");
                qolo_mesh::cleanup_dead_nodes(&iox);
                watch.at("starting a process");
                match spawn(p.name) {
                    Ok(c) => {
                        p.child = Some(c);
                        p.died_at = None;
                        p.restarts += 1;
                        p.spawned_at = Instant::now();
                        p.stopped = false;
                    }
                    Err(e) => eprintln!("\nqolo up: {e}"),
                }
            }
        }
        let t = rec.last_truth().copied();
        let t_s = t.map(|t| t.t_s).unwrap_or(0.0);
        if ready_at.is_none() && t.is_some_and(|t| t.t_s > 0.0) {
            ready_at = Some(Instant::now());
            say!(
                "qolo up: mesh ready in {:.2} s",
                started.elapsed().as_secs_f64()
            );
        }
        if ready_at.is_none() && started.elapsed() > ready_timeout {
            outcome = "the mesh did not become ready (see the logs)";
            ready_timed_out = true;
            break;
        }
        // Faults: process and mesh faults here; plant faults are the sim's.
        let speed = t.map(|t| verdict::base_speed_mps(&t).abs()).unwrap_or(0.0);
        for (i, f) in faults.iter().enumerate() {
            if f.action.by_sim()
                || f.before_start
                || fault_log.get(i).is_none_or(|r| r.is_some())
                || ready_at.is_none()
                || t_s < f.at_s
                || speed < f.when_speed_above_mps
            {
                continue;
            }
            let at_ns = now_ns();
            let refused = None;
            match f.action {
                FaultAction::Kill | FaultAction::Stop | FaultAction::Cont => {
                    let sig = match f.action {
                        FaultAction::Kill => Signal::SIGKILL,
                        FaultAction::Stop => Signal::SIGSTOP,
                        _ => Signal::SIGCONT,
                    };
                    // Both targets found first, then signalled back to back: a double fault
                    // lands in the same instant, before either's death is noticed.
                    let names = [f.process.as_deref(), f.with_process.as_deref()];
                    let targets: Vec<(usize, u32)> = names
                        .iter()
                        .flatten()
                        .filter_map(|n| {
                            let k = procs.iter().position(|p| p.name == *n)?;
                            procs.get(k)?.child.as_ref().map(|c| (k, c.id()))
                        })
                        .collect();
                    if targets.len() < names.iter().flatten().count() {
                        continue; // one is dead, waiting for its restart: try again later
                    }
                    for (_, pid) in &targets {
                        if let Err(e) = kill(Pid::from_raw(*pid as i32), sig) {
                            eprintln!("\nqolo up: fault {i}: {sig} to pid {pid}: {e}");
                        }
                    }
                    for (k, pid) in targets {
                        let Some(p) = procs.get_mut(k) else { continue };
                        p.stopped = f.action == FaultAction::Stop;
                        if let Some(d) = f.for_s.filter(|_| sig == Signal::SIGSTOP) {
                            resume.push((
                                Instant::now() + Duration::from_secs_f64(d),
                                Pid::from_raw(pid as i32),
                                p.name,
                            ));
                        }
                        if let Some(n) = f.repeat.filter(|n| *n > 1 && sig == Signal::SIGKILL) {
                            storms.push(Storm::new(i, p.name, n, f.delays_ms, pid));
                        }
                    }
                    say!(
                        "\nqolo up: fault {i}: {sig} to {} at t = {t_s:.2} s (base at {speed:.2} m/s)",
                        names.iter().flatten().copied().collect::<Vec<_>>().join(" and ")
                    );
                }
                FaultAction::PlantAtLatchStore => {
                    let at = inject::plant_path(
                        &qolo_mesh::latch_file(&instance),
                        f.store_path.as_deref(),
                    );
                    match inject::plant_folder(&at) {
                        Ok(()) => {
                            if let Some(d) = f.for_s {
                                unplant.push((
                                    Instant::now() + Duration::from_secs_f64(d),
                                    at.clone(),
                                ));
                            }
                            say!(
                                "\nqolo up: fault {i}: a folder planted at {} at t = {t_s:.2} s",
                                at.display()
                            );
                        }
                        Err(e) => {
                            eprintln!("\nqolo up: fault {i}: planting at {}: {e}", at.display());
                            continue;
                        }
                    }
                }
                FaultAction::RogueDrivePublisher => match Rogue::new(&mesh, i, f.for_s, true) {
                    Ok(r) => {
                        say!(
                            "\nqolo up: fault {i}: a rogue publishes drive commands and brake releases at t = {t_s:.2} s"
                        );
                        rogues.push(r);
                    }
                    Err(e) => {
                        eprintln!("\nqolo up: fault {i}: rogue: {e}");
                        continue;
                    }
                },
                FaultAction::CpuLoad => {
                    let n = inject::load_cpus(f.for_s);
                    say!("\nqolo up: fault {i}: {n} busy threads load the CPUs at t = {t_s:.2} s");
                }
                FaultAction::ClockStep => {
                    let step = f.step_s.unwrap_or(0.0);
                    match faketime.as_ref().map(|ft| ft.step(step)) {
                        Some(Ok(total)) => say!(
                            "\nqolo up: fault {i}: wall clock stepped by {step:+} s (now {total:+} s off) at t = {t_s:.2} s"
                        ),
                        Some(Err(e)) => eprintln!("\nqolo up: fault {i}: clock step: {e}"),
                        None => {}
                    }
                }
                FaultAction::CanFlood => match mesh.publisher::<CanToMaster>() {
                    Ok(p) => {
                        let rate = f.rate_hz.unwrap_or(1000.0);
                        let until = f.for_s.map(|d| Instant::now() + Duration::from_secs_f64(d));
                        say!(
                            "\nqolo up: fault {i}: flooding the wheel bus at {rate:.0} frames/s at t = {t_s:.2} s"
                        );
                        flood = Some(Flood::new(p, rate, until));
                    }
                    Err(e) => {
                        eprintln!("\nqolo up: fault {i}: cannot publish on the wheel bus: {e}")
                    }
                },
                _ => continue,
            }
            if let Some(slot) = fault_log.get_mut(i) {
                *slot = Some(FaultRecord {
                    at_ns,
                    speed_mps: speed,
                    refused,
                });
            }
        }
        // A restart storm: each new incarnation is killed a little later into its start-up.
        for st in storms.iter_mut().filter(|st| !st.over()) {
            let Some(p) = procs.iter_mut().find(|p| p.name == st.process) else {
                continue;
            };
            let Some(child) = p.child.as_ref() else {
                continue; // dead, waiting for its restart
            };
            if !st.due(child.id(), p.spawned_at.elapsed()) {
                continue;
            }
            let _ = kill(Pid::from_raw(child.id() as i32), Signal::SIGKILL);
            if st.killed(child.id()) {
                say!(
                    "\nqolo up: fault {}: storm over, {} kills of {}, the last {:.0} ms into its start-up",
                    st.fault,
                    st.kills(),
                    st.process,
                    p.spawned_at.elapsed().as_secs_f64() * 1e3
                );
            }
            // the record is the last kill: recovery is timed from it
            if let Some(Some(r)) = fault_log.get_mut(st.fault) {
                r.at_ns = now_ns();
            }
        }
        watch.at("a fault's rogue publisher");
        for r in rogues.iter_mut() {
            r.pump(&mesh, rec.drive.last());
        }
        watch.at("supervising");
        let now_i = Instant::now();
        for (_, pid, name) in resume.iter().filter(|(when, _, _)| now_i >= *when) {
            let _ = kill(*pid, Signal::SIGCONT);
            say!("\nqolo up: SIGCONT to {name}");
            if let Some(p) = procs.iter_mut().find(|p| p.name == *name) {
                p.stopped = false;
            }
        }
        resume.retain(|(when, _, _)| now_i < *when);
        for (_, at) in unplant.iter().filter(|(when, _)| now_i >= *when) {
            match std::fs::remove_dir_all(at) {
                Ok(()) => say!("\nqolo up: the folder planted at {} removed", at.display()),
                Err(e) => eprintln!(
                    "\nqolo up: removing the folder planted at {}: {e}",
                    at.display()
                ),
            }
        }
        unplant.retain(|(when, _)| now_i < *when);
        if let Some(fl) = flood.as_mut() {
            if !fl.pump() {
                flood = None;
            }
        }
        if Instant::now() >= next_status {
            for p in procs.iter_mut() {
                if let Some(c) = p.child.as_ref() {
                    p.cpu_ticks_now = cpu_ticks(c.id()).max(p.cpu_ticks_now);
                }
            }
        }
        if Instant::now() >= next_status && args.status_every_s > 0.0 {
            next_status = Instant::now() + status_every;
            let line = status_line(&rec, &procs, started);
            if tty {
                say_inline!("\r\x1b[2K{line}");
                let _ = std::io::stdout().flush();
            } else if next_status.duration_since(started).as_millis() % 1000
                < status_every.as_millis().max(1)
            {
                say!("{line}");
            }
        }
        // End of run.
        if scenario.is_some() && t.is_some_and(|t| t.script_done) {
            let since = *done_since.get_or_insert_with(Instant::now);
            if since.elapsed() > Duration::from_secs(1) {
                outcome = "scenario script finished";
                break;
            }
        }
        if let (Some(limit), Some(r)) = (limit, ready_at) {
            if r.elapsed().as_secs_f64() >= limit {
                outcome = "time limit reached";
                break;
            }
        }
    }
    if tty {
        say!();
    }
    watch.at("reading the mesh at the end");
    rec.poll();
    let elapsed = started.elapsed().as_secs_f64();
    let tck = clk_tck();
    let cpu: Vec<(&str, f64)> = procs
        .iter()
        .map(|p| {
            let now = p
                .child
                .as_ref()
                .map(|c| cpu_ticks(c.id()))
                .unwrap_or(0)
                .max(p.cpu_ticks_now);
            let ticks = p.cpu_ticks_before + now;
            (p.name, 100.0 * ticks as f64 / tck / elapsed)
        })
        .collect();
    let restarts: Vec<(&str, u32)> = procs.iter().map(|p| (p.name, p.restarts)).collect();
    for r in &rogues {
        if let Some(Some(f)) = fault_log.get_mut(r.fault) {
            // refused: it sent, and the motor counted commands not sealed by the supervisor
            f.refused = Some(r.sent > 0 && rec.refused_max > 0);
        }
    }
    let report = rec.take_report();
    if let Some((s, _)) = scenario.as_ref() {
        verdict::add_plant_faults(s, &report, &mut fault_log);
    }
    watch.at("stopping the processes");
    stop_all(&mut procs);
    watch.at("closing the mesh");
    drop(rogues);
    drop(rec);
    drop(services);
    drop(mesh);
    watch.at("removing what the processes held");
    let leftover = cleanup(&instance);
    qolo_mesh::remove_instance_leftovers(&instance);
    // the key, and a latch store that holds nothing: a clean end leaves only what matters
    qolo_mesh::remove_credentials(&instance);
    qolo_mesh::remove_wake_words(&instance);
    crate::latches::forget_if_empty(&instance);
    let _ = std::fs::remove_file(qolo_mesh::lock_path(&instance));
    watch.disarm();
    say!(
        "qolo up: {outcome}; all processes stopped{}",
        if leftover > 0 {
            format!(", removed {leftover} stale node(s)")
        } else {
            String::new()
        }
    );

    let summary = verdict::summarise(
        &cfg,
        scenario.as_ref().map(|(s, _)| s),
        &report,
        &verdict::Run {
            faults: &fault_log,
            cpu: &cpu,
            restarts: &restarts,
            mesh_ready: scenario.is_none() || !ready_timed_out,
            outcome,
            inherited: inherited.as_ref(),
            instance: &instance,
        },
    );
    verdict::print(&summary);
    if let Some(path) = &args.json_summary {
        match serde_json::to_string_pretty(&summary) {
            Ok(text) => {
                if let Err(e) = std::fs::write(path, text + "\n") {
                    eprintln!("qolo up: --json-summary {}: {e}", path.display());
                }
            }
            Err(e) => eprintln!("qolo up: summary: {e}"),
        }
    }
    if summary.passed {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    }
}

fn cleanup(instance: &str) -> usize {
    qolo_mesh::instance_config(instance)
        .map(|c| qolo_mesh::cleanup_dead_nodes(&c))
        .unwrap_or(0)
}

/// SIGCONT (for stopped ones), SIGTERM, then SIGKILL after a grace period; reaps everyone.
fn stop_all(procs: &mut [Proc]) {
    for p in procs.iter().rev() {
        if let Some(c) = p.child.as_ref() {
            let pid = Pid::from_raw(c.id() as i32);
            let _ = kill(pid, Signal::SIGCONT);
            let _ = kill(pid, Signal::SIGTERM);
        }
    }
    let deadline = Instant::now() + Duration::from_secs(3);
    for p in procs.iter_mut() {
        if let Some(mut c) = p.child.take() {
            loop {
                match c.try_wait() {
                    Ok(Some(_)) => break,
                    Ok(None) if Instant::now() < deadline => {
                        std::thread::sleep(Duration::from_millis(10))
                    }
                    _ => {
                        eprintln!("qolo up: {} did not stop within 3 s; killed", p.name);
                        let _ = c.kill();
                        let _ = c.wait();
                        break;
                    }
                }
            }
        }
    }
}

/// The live line: only what the mesh itself reports (safety status, wheel feedback,
/// heartbeats), so that it tells the truth on the device too. The sim's truth is for verdicts.
fn status_line(rec: &Recorder, procs: &[Proc], started: Instant) -> String {
    let posture = rec
        .status
        .map(|s| Posture::from_u8(s.posture).name())
        .unwrap_or("?");
    let state = rec
        .status
        .and_then(|s| SafetyState::from_u8(s.state))
        .map(|s| format!("{s:?}"))
        .unwrap_or_else(|| "?".into());
    let mut inhibit: Vec<&str> = rec
        .status
        .map(|s| qolo_safety::inhibit_names(s.inhibit).collect())
        .unwrap_or_default();
    let faults: Vec<&str> = rec
        .status
        .map(|s| qolo_safety::fault_names(s.active_faults | s.latched_faults).collect())
        .unwrap_or_default();
    if !faults.is_empty() {
        // the faults by name instead of the bare "fault_latched"
        inhibit.retain(|n| *n != "fault_latched");
        inhibit.push("FAULT:");
        inhibit.extend(faults);
    }
    let v = rec.wheels.map(|w| w.measured_v_mps).unwrap_or(0.0);
    let down: Vec<String> = procs
        .iter()
        .filter(|p| !p.up(rec))
        .map(|p| {
            let recent = if p.restarts > 0 {
                format!(" x{}", p.restarts)
            } else {
                String::new()
            };
            format!("{} down{recent}", p.name)
        })
        .collect();
    let mut extra = Vec::new();
    if !down.is_empty() {
        extra.push(down.join(", "));
    }
    if rec.refused_max > 0 {
        extra.push(format!("refused {} rogue cmds", rec.refused_max));
    }
    format!(
        "t={:6.2}s {:12} {:9} v={:+.2}m/s odo={:5.2}m procs {}/{}{}{}",
        started.elapsed().as_secs_f64(),
        posture,
        state,
        v,
        rec.odometry_m,
        procs.len() - down.len(),
        procs.len(),
        if inhibit.is_empty() {
            String::new()
        } else {
            format!(" [{}]", inhibit.join(","))
        },
        if extra.is_empty() {
            String::new()
        } else {
            format!(" ({})", extra.join("; "))
        }
    )
}

impl Proc {
    /// Running, not stopped, and heartbeating from this very incarnation: a process that
    /// crash-loops or hangs in its start-up is not up, whatever its pid says.
    fn up(&self, rec: &Recorder) -> bool {
        let Some(child) = self.child.as_ref().filter(|_| !self.stopped) else {
            return false;
        };
        rec.heartbeat_seen
            .get(self.name)
            .is_some_and(|(pid, at)| *pid == child.id() && at.elapsed() <= HEARTBEAT_FRESH)
    }
}
