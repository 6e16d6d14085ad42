//! The parent: starts the four children, tells them when to run, measures them from /proc,
//! collects what the source sent and the sink received, and leaves nothing behind: every
//! child is killed if the run fails or is interrupted, the iceoryx2 files of the run's own
//! instance are removed, and the sockets are anonymous pairs that go with their processes.

use super::analysis::{analyse, Analysis};
use super::roles::{seqpacket_pair, Counts, Role, Schedule, Transport};
use super::wire;
use qolo_bench::{cost, snapshot, ChainReport, ProcSnapshot};
use qolo_mesh::clock::now_ns;
use std::io::{BufRead, BufReader, Read, Write};
use std::os::fd::{AsRawFd, OwnedFd};
use std::path::PathBuf;
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// Set by the parent's SIGINT/SIGTERM/SIGHUP handler: the run stops and cleans up.
pub static INTERRUPTED: AtomicBool = AtomicBool::new(false);

/// How long a child may take from its start to its ready line.
const READY_TIMEOUT: Duration = Duration::from_secs(20);
/// From the last ready line to the source's first deadline [ns]: time for every child to read
/// the schedule and go to sleep in its wait.
const START_DELAY_NS: u64 = 100_000_000;
/// How long after the source's end every child must have handed back its results.
const DONE_TIMEOUT: Duration = Duration::from_secs(10);
/// How long a child that has handed back its results may take to exit.
const EXIT_TIMEOUT: Duration = Duration::from_secs(3);

/// What to run.
#[derive(Debug, Clone)]
pub struct RunConfig {
    /// The transport.
    pub transport: Transport,
    /// Control rate [Hz].
    pub rate_hz: f64,
    /// Torso channels.
    pub channels: usize,
    /// Measured time [s].
    pub duration_s: f64,
    /// Time run before measuring [s].
    pub warmup_s: f64,
    /// SCHED_FIFO priority of every child (0: normal scheduling).
    pub fifo_priority: i32,
    /// iceoryx2 instance; None: one of the run's own (`bchain-PID-N`).
    pub instance: Option<String>,
}

/// How a child is started: this executable with `--role`, or (tests) the test harness
/// running its child entry, given the arguments in an environment variable.
#[derive(Debug, Clone)]
pub struct Launcher {
    /// The executable.
    pub exe: PathBuf,
    /// Arguments before the child's own.
    pub prefix: Vec<String>,
    /// If set, the child's arguments go in this variable (separated by U+001F) instead.
    pub args_env: Option<String>,
}

impl Launcher {
    /// This very executable.
    pub fn this_exe() -> Result<Launcher, String> {
        Ok(Launcher {
            exe: std::env::current_exe().map_err(|e| format!("finding this executable: {e}"))?,
            prefix: Vec::new(),
            args_env: None,
        })
    }

    fn command(&self, args: &[String]) -> Command {
        let mut c = Command::new(&self.exe);
        c.args(&self.prefix);
        match &self.args_env {
            Some(var) => {
                c.env(var, args.join("\u{1f}"));
            }
            None => {
                c.args(args);
            }
        }
        c
    }
}

/// Why a run gave no report.
#[derive(Debug)]
pub enum RunError {
    /// A signal asked us to stop.
    Interrupted,
    /// What went wrong.
    Failed(String),
}

impl From<String> for RunError {
    fn from(s: String) -> RunError {
        RunError::Failed(s)
    }
}

fn interrupted() -> Result<(), RunError> {
    if INTERRUPTED.load(Ordering::SeqCst) {
        Err(RunError::Interrupted)
    } else {
        Ok(())
    }
}

/// What a child's stdout says.
enum Msg {
    /// Its ports are open: the SCHED_FIFO priority it runs at.
    Ready(i32),
    /// Its results and counts.
    Done(Vec<u8>, Counts),
    /// Its stdout closed: it is gone.
    Closed,
}

fn read_child(stdout: ChildStdout, tx: mpsc::Sender<Msg>) {
    let mut r = BufReader::new(stdout);
    let mut line = String::new();
    loop {
        line.clear();
        match r.read_line(&mut line) {
            Ok(0) | Err(_) => break,
            Ok(_) => {}
        }
        if let Some(rest) = line.strip_prefix("ready ") {
            let _ = tx.send(Msg::Ready(rest.trim().parse().unwrap_or(0)));
        } else if let Some(rest) = line.strip_prefix("done ") {
            let Some((n, counts)) = rest.trim().split_once(' ') else {
                break;
            };
            let (Ok(n), Some(counts)) = (n.parse::<usize>(), Counts::parse(counts)) else {
                break;
            };
            let mut bytes = vec![0; n];
            if r.read_exact(&mut bytes).is_err() {
                break;
            }
            let _ = tx.send(Msg::Done(bytes, counts));
        }
        // any other line (a test harness's own) is not ours
    }
    let _ = tx.send(Msg::Closed);
}

struct Member {
    role: Role,
    child: Child,
    stdin: Option<ChildStdin>,
    rx: mpsc::Receiver<Msg>,
    fifo: i32,
}

/// The children of a run. Dropping it kills whoever is still there and removes what the
/// run's iceoryx2 instance left.
struct Fleet {
    members: Vec<Member>,
    iox_instance: Option<String>,
    label: &'static str,
    last_progress: Instant,
}

impl Drop for Fleet {
    fn drop(&mut self) {
        for m in &mut self.members {
            m.stdin.take();
            if matches!(m.child.try_wait(), Ok(None)) {
                let _ = m.child.kill();
            }
            let _ = m.child.wait();
        }
        if let Some(instance) = &self.iox_instance {
            if let Ok(config) = qolo_mesh::instance_config(instance) {
                qolo_mesh::cleanup_dead_nodes(&config);
            }
            // iceoryx2 keeps the instance's global management segment after its last node:
            // removed here as a matter of course; anything else left is worth a line
            let names: Vec<String> = instance_file_names(instance)
                .into_iter()
                .filter(|n| !n.ends_with(".global_mgmt"))
                .collect();
            let n = qolo_mesh::remove_instance_leftovers(instance);
            // the futex chain's wake-up words
            qolo_mesh::remove_private(instance, true);
            if n > 0 && !names.is_empty() {
                eprintln!(
                    "qolo-bench-chain: removed {n} iceoryx2 file(s) instance {instance} left \
                     behind: {}",
                    names.join(", ")
                );
            }
        }
    }
}

impl Fleet {
    fn member(&mut self, role: Role) -> &mut Member {
        let k = self
            .members
            .iter()
            .position(|m| m.role == role)
            .unwrap_or_default();
        &mut self.members[k]
    }

    fn spawn(
        &mut self,
        launcher: &Launcher,
        role: Role,
        args: Vec<String>,
        fds: [Option<OwnedFd>; 2],
    ) -> Result<(), RunError> {
        use std::os::unix::process::CommandExt;
        let mut cmd = launcher.command(&args);
        cmd.stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            // a terminal's Ctrl-C reaches the parent only, which stops the run in order
            .process_group(0);
        qolo_mesh::die_with_parent(&mut cmd);
        let keep = fds
            .each_ref()
            .map(|f| f.as_ref().map_or(-1, |f| f.as_raw_fd()));
        // SAFETY: runs in the child between fork and exec; fcntl is async-signal-safe, and
        // the closure allocates nothing and takes no lock.
        unsafe {
            cmd.pre_exec(move || {
                // the child's own sockets survive the exec; every other stays close-on-exec
                for fd in keep {
                    if fd >= 0 && libc::fcntl(fd, libc::F_SETFD, 0) != 0 {
                        return Err(std::io::Error::last_os_error());
                    }
                }
                Ok(())
            });
        }
        let mut child = cmd
            .spawn()
            .map_err(|e| format!("starting {}: {e}", role.name()))?;
        drop(fds); // the child has its own copies now
        let stdin = child.stdin.take();
        let (tx, rx) = mpsc::channel();
        if let Some(stdout) = child.stdout.take() {
            std::thread::spawn(move || read_child(stdout, tx));
        }
        self.members.push(Member {
            role,
            child,
            stdin,
            rx,
            fifo: 0,
        });
        Ok(())
    }

    /// The next message of `role`, by `deadline`.
    fn next(&mut self, role: Role, deadline: Instant, what: &str) -> Result<Msg, RunError> {
        loop {
            interrupted()?;
            let m = self.member(role);
            match m.rx.recv_timeout(Duration::from_millis(100)) {
                Ok(msg) => return Ok(msg),
                Err(mpsc::RecvTimeoutError::Timeout) if Instant::now() < deadline => {}
                Err(_) => {
                    return Err(RunError::Failed(format!(
                        "{} did not {what} in time",
                        role.name()
                    )))
                }
            }
        }
    }

    /// Sleeps until `until_ns`, watching for signals and for a child that goes; says where
    /// the run is at most once a second.
    fn watch_until(&mut self, until_ns: u64, phase: &str, from_ns: u64) -> Result<(), RunError> {
        loop {
            interrupted()?;
            for m in &mut self.members {
                if let Ok(msg) = m.rx.try_recv() {
                    let why = match msg {
                        Msg::Closed => "exited",
                        _ => "ended",
                    };
                    return Err(RunError::Failed(format!(
                        "{} {why} during the run",
                        m.role.name()
                    )));
                }
            }
            let now = now_ns();
            if now >= until_ns {
                return Ok(());
            }
            if self.last_progress.elapsed() >= Duration::from_secs(1) {
                self.last_progress = Instant::now();
                eprintln!(
                    "qolo-bench-chain: {}: {phase} {:.1} of {:.1} s",
                    self.label,
                    now.saturating_sub(from_ns) as f64 / 1e9,
                    until_ns.saturating_sub(from_ns) as f64 / 1e9
                );
            }
            std::thread::sleep(Duration::from_nanos((until_ns - now).min(100_000_000)));
        }
    }

    /// /proc snapshots of every child, in chain order.
    fn snapshots(&mut self) -> Result<[ProcSnapshot; 4], RunError> {
        let mut out = [ProcSnapshot::default(); 4];
        for role in Role::ALL {
            let pid = self.member(role).child.id();
            out[role.index()] =
                snapshot(pid).ok_or_else(|| format!("{} (pid {pid}) is gone", role.name()))?;
        }
        Ok(out)
    }

    /// Waits for every child to exit by itself; true if all did, with success.
    fn reap(&mut self, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        let mut ok = true;
        for m in &mut self.members {
            m.stdin.take();
            loop {
                match m.child.try_wait() {
                    Ok(Some(status)) => {
                        ok &= status.success();
                        break;
                    }
                    Ok(None) if Instant::now() < deadline => {
                        std::thread::sleep(Duration::from_millis(10))
                    }
                    _ => {
                        ok = false;
                        break;
                    }
                }
            }
        }
        ok
    }
}

/// The names of the files iceoryx2 keeps for `instance` (in /dev/shm and under its root).
fn instance_file_names(instance: &str) -> Vec<String> {
    let prefix = format!("iox2_{instance}_");
    let mut out = Vec::new();
    let mut dirs = vec![PathBuf::from("/dev/shm"), PathBuf::from("/tmp/iceoryx2")];
    while let Some(dir) = dirs.pop() {
        for e in std::fs::read_dir(&dir).into_iter().flatten().flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if e.file_type().is_ok_and(|t| t.is_dir()) && dir.as_os_str() != "/dev/shm" {
                dirs.push(e.path());
            } else if name.starts_with(&prefix) {
                out.push(e.path().display().to_string());
            }
        }
    }
    out
}

static RUNS: AtomicU32 = AtomicU32::new(0);

/// An instance name of this run's own.
fn own_instance() -> String {
    format!(
        "bchain-{}-{}",
        std::process::id(),
        RUNS.fetch_add(1, Ordering::SeqCst)
    )
}

/// Removes what runs killed before they could clean up left in /dev/shm (their own instances,
/// `bchain-PID-N`, whose PID is gone).
fn sweep_stale_instances() {
    let Ok(entries) = std::fs::read_dir("/dev/shm") else {
        return;
    };
    let mut stale = std::collections::BTreeSet::new();
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(rest) = name.strip_prefix("iox2_bchain-") else {
            continue;
        };
        let Some((tail, _)) = rest.split_once('_') else {
            continue;
        };
        let Some(pid) = tail.split('-').next().and_then(|p| p.parse::<u32>().ok()) else {
            continue;
        };
        if !std::path::Path::new(&format!("/proc/{pid}")).exists() {
            stale.insert(format!("bchain-{tail}"));
        }
    }
    for instance in stale {
        let before = instance_file_names(&instance).len();
        if let Ok(config) = qolo_mesh::instance_config(&instance) {
            qolo_mesh::cleanup_dead_nodes(&config);
        }
        qolo_mesh::remove_instance_leftovers(&instance);
        qolo_mesh::remove_private(&instance, true);
        let removed = before.saturating_sub(instance_file_names(&instance).len());
        if removed > 0 {
            eprintln!(
                "qolo-bench-chain: removed the {removed} iceoryx2 file(s) a killed run \
                 ({instance}) left"
            );
        }
    }
}

/// Makes sure no one else uses `instance`, and that it starts from nothing.
fn prepare_instance(instance: &str) -> Result<(), String> {
    let config = qolo_mesh::instance_config(instance).map_err(|e| e.to_string())?;
    qolo_mesh::cleanup_dead_nodes(&config);
    let live = qolo_mesh::live_nodes(&config);
    if !live.is_empty() {
        return Err(format!(
            "instance {instance} is in use by {} live iceoryx2 node(s) (pids {:?}): use another \
             --instance",
            live.len(),
            live.iter().map(|(p, _)| *p).collect::<Vec<_>>()
        ));
    }
    qolo_mesh::remove_instance_leftovers(instance);
    qolo_mesh::remove_private(instance, true);
    Ok(())
}

/// Runs one chain and reports it.
pub fn run(cfg: &RunConfig, launcher: &Launcher) -> Result<ChainReport, RunError> {
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let iox = cfg.transport != Transport::Uds;
    let instance = match &cfg.instance {
        Some(i) => i.clone(),
        None => {
            sweep_stale_instances();
            own_instance()
        }
    };
    qolo_mesh::validate_instance(&instance)?;
    if iox {
        prepare_instance(&instance)?;
    }
    let period_ns = (1e9 / cfg.rate_hz).round() as u64;

    // uds: one socket pair per hop; stage k writes hop k, stage k + 1 reads it
    let mut fds: [[Option<OwnedFd>; 2]; 4] = Default::default();
    if cfg.transport == Transport::Uds {
        for hop in 0..3 {
            let (w, r) = seqpacket_pair().map_err(|e| format!("creating a socket pair: {e}"))?;
            fds[hop][1] = Some(w);
            fds[hop + 1][0] = Some(r);
        }
    }

    let mut fleet = Fleet {
        members: Vec::new(),
        iox_instance: iox.then(|| instance.clone()),
        label: cfg.transport.name(),
        last_progress: Instant::now(),
    };
    // the sink first, then up the chain: a service exists before its second user opens it,
    // and every subscriber is there before the source starts
    for role in Role::ALL.into_iter().rev() {
        let f = std::mem::take(&mut fds[role.index()]);
        let mut args: Vec<String> = vec![
            "--role".into(),
            role.name().into(),
            "--transport".into(),
            cfg.transport.name().into(),
            "--rate-hz".into(),
            cfg.rate_hz.to_string(),
            "--channels".into(),
            cfg.channels.to_string(),
            "--instance".into(),
            instance.clone(),
            "--fifo-priority".into(),
            cfg.fifo_priority.to_string(),
        ];
        for (flag, fd) in ["--in-fd", "--out-fd"].iter().zip(&f) {
            if let Some(fd) = fd {
                args.push(flag.to_string());
                args.push(fd.as_raw_fd().to_string());
            }
        }
        fleet.spawn(launcher, role, args, f)?;
        match fleet.next(role, Instant::now() + READY_TIMEOUT, "get ready")? {
            Msg::Ready(fifo) => fleet.member(role).fifo = fifo,
            _ => {
                return Err(RunError::Failed(format!(
                    "{} exited before it was ready",
                    role.name()
                )))
            }
        }
    }

    let t0 = now_ns() + START_DELAY_NS;
    let warm_end = t0 + (cfg.warmup_s * 1e9).round() as u64;
    let measure_end = warm_end + (cfg.duration_s * 1e9).round() as u64;
    // the source runs on a little past the window, so the window's last cycles reach the sink
    let stop = measure_end + (4 * period_ns).max(50_000_000);
    let s = Schedule {
        t0,
        warm_end,
        measure_end,
        stop,
    };
    for m in &mut fleet.members {
        let sent = m
            .stdin
            .as_mut()
            .map(|w| w.write_all(s.line().as_bytes()).and_then(|_| w.flush()));
        if !matches!(sent, Some(Ok(()))) {
            return Err(RunError::Failed(format!("{} is gone", m.role.name())));
        }
    }
    fleet.watch_until(warm_end, "warm-up", t0)?;
    let before = fleet.snapshots()?;
    fleet.watch_until(measure_end, "measuring", warm_end)?;
    let after = fleet.snapshots()?;

    let deadline =
        Instant::now() + Duration::from_nanos(stop.saturating_sub(now_ns())) + DONE_TIMEOUT;
    let mut results: [(Vec<u8>, Counts); 4] = Default::default();
    for role in Role::ALL {
        match fleet.next(role, deadline, "hand back its results")? {
            Msg::Done(bytes, counts) => results[role.index()] = (bytes, counts),
            _ => {
                return Err(RunError::Failed(format!(
                    "{} exited without its results",
                    role.name()
                )))
            }
        }
    }
    if !fleet.reap(EXIT_TIMEOUT) {
        eprintln!("qolo-bench-chain: a child did not exit cleanly after the run");
    }
    let stamps = wire::from_bytes(&results[Role::Source.index()].0);
    let records = wire::records_from_bytes(&results[Role::Sink.index()].0);
    let a = analyse(&stamps, &records, warm_end, measure_end, period_ns);
    say_counts(cfg.transport, &a, &results);

    let fifo_ok = fleet.members.iter().all(|m| m.fifo == cfg.fifo_priority);
    if cfg.fifo_priority > 0 && !fifo_ok {
        eprintln!(
            "qolo-bench-chain: not every child got SCHED_FIFO {}: reported as normal scheduling",
            cfg.fifo_priority
        );
    }
    let processes = Role::ALL
        .iter()
        .map(|r| cost(r.name(), before[r.index()], after[r.index()], a.cycles))
        .collect();
    let hop_names = ["sensors->intent", "intent->safety", "safety->motor"];
    Ok(ChainReport {
        chain: cfg.transport.chain().to_string(),
        rate_hz: cfg.rate_hz,
        channels: cfg.channels,
        fifo_priority: if fifo_ok { cfg.fifo_priority } else { 0 },
        duration_s: (measure_end - warm_end) as f64 / 1e9,
        cycles: a.cycles,
        delivered: a.delivered,
        end_to_end: a.end_to_end,
        hops: hop_names
            .iter()
            .zip(a.hops)
            .map(|(n, p)| (n.to_string(), p))
            .collect(),
        output_jitter: a.output_jitter,
        gaps_over_two_periods: a.gaps_over_two_periods,
        processes,
        ..ChainReport::default()
    }
    .total())
}

/// One line on stderr of what each stage counted over the whole run (warm-up and tail too).
fn say_counts(t: Transport, a: &Analysis, results: &[(Vec<u8>, Counts); 4]) {
    let c = |r: Role| results[r.index()].1;
    let (src, sink) = (c(Role::Source), c(Role::Sink));
    let mut line = format!(
        "qolo-bench-chain: {}: {} of {} measured cycles delivered{}; source sent {} ({} late, \
         {} refused)",
        t.name(),
        a.delivered,
        a.cycles,
        if a.repeated > 0 {
            format!(" ({} twice)", a.repeated)
        } else {
            String::new()
        },
        src.messages,
        src.late,
        src.dropped
    );
    for r in [Role::Relay1, Role::Relay2] {
        let k = c(r);
        line += &format!(
            "; {} {} in {} wake-ups ({} empty, {} refused)",
            r.name(),
            k.messages,
            k.wakes,
            k.empty_wakes,
            k.dropped
        );
    }
    line += &format!(
        "; sink {} in {} wake-ups ({} empty)",
        sink.messages, sink.wakes, sink.empty_wakes
    );
    eprintln!("{line}");
}
