//! `qolo up`: launch, supervise, inject faults, watch, stop cleanly, judge.
//!
//! [`run`] is four steps: the input checked ([`check_input`]), the start-up
//! ([`Launch::start`]), the supervise loop ([`Launch::supervise`]: the process I/O around
//! [`Supervise::step`], which decides what each pass does from what the pass saw) and the end
//! ([`Launch::finish`]). The fault injectors are in [`crate::inject`].

use crate::inject::{self, FakeTime, Flood, Rogue, Storm};
use crate::launch::record::Recorder;
use crate::launch::stall_watchdog::LoopWatch;
use crate::launch::verdict::{self, FaultRecord};
use crate::UpArgs;
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use qolo_mesh::{load_config, now_ns, Mesh};
use qolo_msg::{node, CanToMaster, Posture, SafetyState};
use qolo_sim::scenario::{Fault, FaultAction, Scenario};
use std::fs::File;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, ExitStatus, Stdio};
use std::rc::Rc;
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
/// A mesh whose sim time has not started this long after the start did not come up.
const READY_TIMEOUT: Duration = Duration::from_secs(20);
/// A scenario ends this long after its script is done (the last effects recorded).
const SCRIPT_DONE_GRACE: Duration = Duration::from_secs(1);
/// The wait of one pass of the supervise loop.
const PASS_SLEEP: Duration = Duration::from_millis(5);

const OUTCOME_CTRL_C: &str = "stopped by Ctrl-C";
const OUTCOME_NOT_READY: &str = "the mesh did not become ready (see the logs)";
const OUTCOME_SCRIPT_DONE: &str = "scenario script finished";
const OUTCOME_TIME_LIMIT: &str = "time limit reached";

pub fn run(args: UpArgs) -> ExitCode {
    let input = match check_input(&args) {
        Ok(i) => i,
        Err(e) => return fail(e),
    };
    let mut launch = match Launch::start(&args, input) {
        Ok(l) => l,
        Err(e) => return fail(e),
    };
    let end = launch.supervise();
    launch.finish(end)
}

/// The input, checked.
struct Input {
    cfg: qolo_config::Config,
    scenario: Option<Scenario>,
    /// Where the processes' binaries are.
    bins: PathBuf,
}

/// Everything that can be wrong with the input is refused before anything starts: the error
/// is the one line `qolo up` prints.
fn check_input(args: &UpArgs) -> Result<Input, String> {
    let cfg = load_config(args.common.config.as_deref()).map_err(|e| e.to_string())?;
    let scenario = args.scenario.as_deref().map(Scenario::load).transpose()?;
    if let Some(d) = args.duration_s {
        if !(d.is_finite() && d > 0.0) {
            return Err(format!(
                "--duration-s must be a positive number of seconds, got {d}"
            ));
        }
    }
    if !(0.0..=3600.0).contains(&args.status_every_s) {
        return Err(format!(
            "--status-every-s must be within [0, 3600] seconds, got {}",
            args.status_every_s
        ));
    }
    let bins = bin_dir()?;
    for name in ORDER {
        let p = bins.join(format!("qolo-{name}"));
        if !p.exists() {
            return Err(format!(
                "{} is missing: build the workspace first (cargo build --release)",
                p.display()
            ));
        }
    }
    Ok(Input {
        cfg,
        scenario: scenario.map(|(s, _)| s),
        bins,
    })
}

/// One launcher per instance: a second one names the holder and touches nothing. Processes
/// of this instance that no launcher owns (started by hand, or the children of a launcher
/// that just died and are still going) are not ours to kill, and not to be mixed in.
fn claim(instance: &str) -> Result<(qolo_mesh::InstanceLock, iceoryx2::config::Config), String> {
    let (lock, iox) = qolo_mesh::claim_instance(instance)?;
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
        return Err(format!(
            "instance {instance:?} has processes no launcher owns: {}; stop them and start again",
            who.join(", ")
        ));
    }
    Ok((lock, iox))
}

/// Nothing of the instance is alive: start from nothing half-made. The latch store stays,
/// unless a scenario starts a fresh device; what it kept is returned.
fn prepare_instance(
    instance: &str,
    iox: &iceoryx2::config::Config,
    scenario: Option<&Scenario>,
) -> Result<Option<crate::launch::latches::Kept>, String> {
    qolo_mesh::cleanup_dead_nodes(iox);
    qolo_mesh::remove_instance_leftovers(instance);
    let fresh = scenario.is_some_and(|s| !s.keep_latches);
    let kept = crate::launch::latches::kept(instance);
    qolo_mesh::remove_private(instance, fresh);
    qolo_mesh::ensure_instance_dir(instance)?;
    // A child killed while creating a segment would leave its next opener waiting for ever.
    if let Err(e) = qolo_mesh::spawn_unsized_segment_sweeper(instance) {
        return Err(format!("cannot start the shared-memory sweeper: {e}"));
    }
    Ok(match (&kept, fresh) {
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
                qolo_mesh::latch_file(instance).display()
            );
            Some(k.clone())
        }
        (None, _) => None,
    })
}

/// The injectors under way.
#[derive(Default)]
struct Injected {
    rogues: Vec<Rogue>,
    storms: Vec<Storm>,
    /// Processes stopped by a stop fault with for_s: when to resume each.
    resume: Vec<(Instant, (Pid, &'static str))>,
    /// Folders planted by plant_at_latch_store faults with for_s: when to remove each.
    unplant: Vec<(Instant, PathBuf)>,
    flood: Option<Flood>,
}

/// The items of `list` that are due at `now`, in order; the others stay.
fn take_due<T>(list: &mut Vec<(Instant, T)>, now: Instant) -> Vec<T> {
    let (due, later) = std::mem::take(list)
        .into_iter()
        .partition::<Vec<_>, _>(|(when, _)| now >= *when);
    *list = later;
    due.into_iter().map(|(_, x)| x).collect()
}

/// A launched mesh: what `qolo up` holds from its start-up to its end. The fields drop in
/// their order, the guards of the key and of the instance last.
struct Launch<'a> {
    args: &'a UpArgs,
    inj: Injected,
    procs: Vec<Proc>,
    rec: Recorder,
    services: qolo_mesh::ServiceOwner,
    mesh: Mesh,
    watch: LoopWatch,
    faults: Rc<[Fault]>,
    fault_log: Vec<Option<FaultRecord>>,
    started: Instant,
    faketime: Option<FakeTime>,
    run_dir: PathBuf,
    inherited: Option<crate::launch::latches::Kept>,
    credentials: PathBuf,
    _credentials: qolo_mesh::CredentialsGuard,
    cfg: qolo_config::Config,
    scenario: Option<Scenario>,
    bins: PathBuf,
    instance: String,
    iox: iceoryx2::config::Config,
    _lock: qolo_mesh::InstanceLock,
}

/// How the supervise loop ended.
struct End {
    outcome: &'static str,
    ready_timed_out: bool,
    tty: bool,
}

impl<'a> Launch<'a> {
    /// Claims the instance, refuses orphans, hands out a fresh key, joins the mesh, owns its
    /// services and starts the processes.
    fn start(args: &'a UpArgs, input: Input) -> Result<Launch<'a>, String> {
        let Input {
            cfg,
            scenario,
            bins,
        } = input;
        let instance = args.common.instance.clone();
        let (lock, iox) = claim(&instance)?;
        let inherited = prepare_instance(&instance, &iox, scenario.as_ref())?;
        let run_dir = args.log_dir.join(&instance);
        std::fs::create_dir_all(&run_dir)
            .map_err(|e| format!("log dir {}: {e}", run_dir.display()))?;
        // A scenario that steps the wall clock runs every process with the wall-clock shim
        // preloaded; the monotonic clock is left alone, and the step must change nothing.
        let faketime = match scenario.as_ref().filter(|s| s.steps_clock()) {
            None => None,
            Some(_) => Some(FakeTime::new(&run_dir)?),
        };
        // A fresh command key for this power-up, handed only to the key holders.
        let credentials = qolo_mesh::credentials_dir(&instance);
        let key = qolo_mesh::generate_command_key()
            .and_then(|k| qolo_mesh::write_credentials(&credentials, &k).map(|()| k))
            .map_err(|e| e.to_string())?;
        // the key goes with us, on every way out
        let credentials_guard = qolo_mesh::CredentialsGuard(credentials.clone());
        // From here on a step that never returns ends the launcher instead of hanging it.
        let watch = LoopWatch::start(STUCK_AFTER, credentials.clone());
        watch.at("joining the mesh");
        let mesh = Mesh::join("qolo-up", &instance, &cfg.mesh).map_err(|e| e.to_string())?;
        // We create every service, once, and hold it until the end: no child's death removes
        // one.
        watch.at("creating the services");
        let services = mesh.own_services().map_err(|e| e.to_string())?;
        // The recording judges the supervisor's commands only: a rogue's are counted, not
        // judged.
        let rec = Recorder::new(&mesh, &key).map_err(|e| e.to_string())?;
        let faults: Rc<[Fault]> = scenario
            .as_ref()
            .map(|s| s.faults.clone())
            .unwrap_or_default()
            .into();
        let mut launch = Launch {
            args,
            inj: Injected::default(),
            procs: Vec::new(),
            rec,
            services,
            mesh,
            watch,
            fault_log: vec![None; faults.len()],
            faults,
            started: Instant::now(),
            faketime,
            run_dir,
            inherited,
            credentials,
            _credentials: credentials_guard,
            cfg,
            scenario,
            bins,
            instance,
            iox,
            _lock: lock,
        };
        if let Err(e) = launch.spawn_all() {
            stop_all(&mut launch.procs);
            return Err(e);
        }
        say!(
            "qolo up: instance {:?}, {} processes, logs in {}{}",
            launch.instance,
            launch.procs.len(),
            launch.run_dir.display(),
            launch
                .scenario
                .as_ref()
                .map(|s| format!(", scenario {}", s.name))
                .unwrap_or_default()
        );
        Ok(launch)
    }

    /// Starts the processes in their order (the scenario's, if it has one), the logger
    /// listening before the control processes start, the rogues that are there before the
    /// supervisor right after the plant.
    fn spawn_all(&mut self) -> Result<(), String> {
        let mut order: Vec<&'static str> = ORDER.to_vec();
        if let Some(wanted) = self.scenario.as_ref().and_then(|s| s.start_order.as_ref()) {
            // the plant first (it is the hardware), then the scenario's order
            order = std::iter::once(node::SIM)
                .chain(
                    wanted
                        .iter()
                        .filter_map(|w| ORDER.iter().copied().find(|n| n == w)),
                )
                .collect();
        }
        for name in order {
            let child = self.spawn(name)?;
            self.procs.push(Proc {
                name,
                child: Some(child),
                restarts: 0,
                spawned_at: Instant::now(),
                cpu_ticks_before: 0,
                cpu_ticks_now: 0,
                stopped: false,
            });
            // The logger records the control processes' start: they wait until it listens
            // (its first heartbeat comes after its subscriptions), as systemd's After= and
            // READY do on the device. A logger that does not come up within 3 s delays
            // nothing further.
            if name == node::LOGGER {
                let waited = Instant::now();
                while waited.elapsed() < Duration::from_secs(3)
                    && !self.procs.last().is_some_and(|p| p.up(&self.rec))
                    && self.mesh.running()
                {
                    std::thread::sleep(Duration::from_millis(5));
                    self.rec.poll();
                }
            }
            // A rogue that is there before any control process: right after the plant.
            if name == node::SIM {
                self.start_early_rogues();
            }
        }
        Ok(())
    }

    fn start_early_rogues(&mut self) {
        let faults = Rc::clone(&self.faults);
        for (i, f) in faults.iter().enumerate().filter(|(_, f)| f.before_start) {
            match Rogue::new(&self.mesh, i, f.for_s, false) {
                Ok(r) => {
                    say!("qolo up: fault {i}: a rogue publishes drive commands before the supervisor starts");
                    self.inj.rogues.push(r);
                    if let Some(slot) = self.fault_log.get_mut(i) {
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

    /// Starts one process, its output appended to its log.
    fn spawn(&self, name: &str) -> Result<Child, String> {
        let args = self.args;
        let log = self.run_dir.join(format!("{name}.log"));
        let out = File::options()
            .create(true)
            .append(true)
            .open(&log)
            .map_err(|e| format!("{}: {e}", log.display()))?;
        let err = out
            .try_clone()
            .map_err(|e| format!("{}: {e}", log.display()))?;
        let mut cmd = Command::new(self.bins.join(format!("qolo-{name}")));
        // Our children answer to us, not to a service manager that may have started us.
        for k in ["NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID"] {
            cmd.env_remove(k);
        }
        cmd.env("QOLO_INSTANCE", &self.instance)
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err);
        if KEY_HOLDERS.contains(&name) {
            cmd.env(qolo_mesh::credentials::CREDENTIALS_ENV, &self.credentials);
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
        if let Some(ft) = &self.faketime {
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
            cmd.arg("--out").arg(self.run_dir.join("run.mcap"));
            if let Some(s) = &args.scenario {
                cmd.arg("--scenario").arg(s);
            }
        }
        cmd.spawn()
            .map_err(|e| format!("starting qolo-{name}: {e}"))
    }

    /// The supervise loop: each pass waits, reads the mesh, sees which children exited, and
    /// does what [`Supervise::step`] decides, until it decides that the run is over.
    fn supervise(&mut self) -> End {
        let tty = std::io::stdout().is_terminal();
        let limit_s = self
            .args
            .duration_s
            .or(self.scenario.as_ref().map(|s| s.duration_s));
        let mut sup = Supervise::new(
            self.started,
            Instant::now(),
            Plan {
                children: self.procs.len(),
                scenario: self.scenario.is_some(),
                limit_s,
                status_every_s: self.args.status_every_s,
                tty,
            },
        );
        loop {
            // SIGINT or SIGTERM (Ctrl-C) ends the loop before the pass's wait
            let running = self.mesh.running();
            let mut exited = Vec::new();
            if running {
                self.watch.at("supervising");
                std::thread::sleep(PASS_SLEEP);
                self.watch.at("reading the mesh");
                self.rec.poll();
                self.watch.at("supervising");
                exited = self.exited_children();
            }
            let seen = Seen {
                now: Instant::now(),
                running,
                exited,
                truth: self.rec.last_truth().map(|t| (t.t_s, t.script_done)),
            };
            for act in sup.step(&seen) {
                match act {
                    Act::Exited(k, status) => self.reap(k, status),
                    Act::Restart(k) => {
                        if self.restart(k) {
                            sup.restarted(k);
                        }
                    }
                    Act::Ready(after) => {
                        say!("qolo up: mesh ready in {:.2} s", after.as_secs_f64())
                    }
                    Act::FireFaults => self.fire_due_faults(),
                    Act::Pump => self.pump_injectors(),
                    Act::ReadCpu => self.read_cpu(),
                    Act::Status { inline } => self.print_status(inline),
                    Act::Stop(outcome) => {
                        return End {
                            outcome,
                            ready_timed_out: sup.ready_timed_out(),
                            tty,
                        }
                    }
                }
            }
        }
    }

    /// The children that have exited (reaped by the wait, not yet by us), with their status.
    fn exited_children(&mut self) -> Vec<(usize, ExitStatus)> {
        let mut exited = Vec::new();
        for (k, p) in self.procs.iter_mut().enumerate() {
            if let Some(Ok(Some(status))) = p.child.as_mut().map(|c| c.try_wait()) {
                exited.push((k, status));
            }
        }
        exited
    }

    /// A child exited: reported, and its CPU time kept.
    fn reap(&mut self, k: usize, status: ExitStatus) {
        let Some(p) = self.procs.get_mut(k) else {
            return;
        };
        let Some(child) = p.child.take() else {
            return;
        };
        let pid = child.id();
        eprintln!(
            "\nqolo up: {} (pid {pid}) exited: {status}; restarting",
            p.name
        );
        // a reaped child is gone from /proc: keep what it had used
        p.cpu_ticks_before += p.cpu_ticks_now;
        p.cpu_ticks_now = 0;
    }

    /// Starts child `k` again; false if it could not be started (tried again next pass).
    fn restart(&mut self, k: usize) -> bool {
        let Some(name) = self.procs.get(k).map(|p| p.name) else {
            return false;
        };
        // What the dead one held (its ports, its slot of a single-publisher service) is
        // reclaimed by us, the long-lived owner, before its successor needs it.
        self.watch.at("removing what dead processes held");
        qolo_mesh::cleanup_dead_nodes(&self.iox);
        self.watch.at("starting a process");
        match self.spawn(name) {
            Ok(c) => {
                if let Some(p) = self.procs.get_mut(k) {
                    p.child = Some(c);
                    p.restarts += 1;
                    p.spawned_at = Instant::now();
                    p.stopped = false;
                }
                true
            }
            Err(e) => {
                eprintln!("\nqolo up: {e}");
                false
            }
        }
    }

    /// The CPU time of the current incarnations, read from /proc.
    fn read_cpu(&mut self) {
        for p in self.procs.iter_mut() {
            if let Some(c) = p.child.as_ref() {
                p.cpu_ticks_now = cpu_ticks(c.id()).max(p.cpu_ticks_now);
            }
        }
    }

    fn print_status(&self, inline: bool) {
        let line = status_line(&self.rec, &self.procs, self.started);
        if inline {
            say_inline!("\r\x1b[2K{line}");
            let _ = std::io::stdout().flush();
        } else {
            say!("{line}");
        }
    }

    /// The injectors under way: storms, rogues, resumes, folders to remove, the flood.
    fn pump_injectors(&mut self) {
        self.pump_storms();
        self.watch.at("a fault's rogue publisher");
        for r in self.inj.rogues.iter_mut() {
            r.pump(&self.mesh, self.rec.drive.last());
        }
        self.watch.at("supervising");
        let now = Instant::now();
        for (pid, name) in take_due(&mut self.inj.resume, now) {
            let _ = kill(pid, Signal::SIGCONT);
            say!("\nqolo up: SIGCONT to {name}");
            if let Some(p) = self.procs.iter_mut().find(|p| p.name == name) {
                p.stopped = false;
            }
        }
        for at in take_due(&mut self.inj.unplant, now) {
            match std::fs::remove_dir_all(&at) {
                Ok(()) => say!("\nqolo up: the folder planted at {} removed", at.display()),
                Err(e) => eprintln!(
                    "\nqolo up: removing the folder planted at {}: {e}",
                    at.display()
                ),
            }
        }
        if let Some(fl) = self.inj.flood.as_mut() {
            if !fl.pump() {
                self.inj.flood = None;
            }
        }
    }

    /// Each process or mesh fault not yet injected whose time (and speed) has come (plant
    /// faults are the sim's).
    fn fire_due_faults(&mut self) {
        let t = self.rec.last_truth().copied();
        let t_s = t.map(|t| t.t_s).unwrap_or(0.0);
        let speed = t.map(|t| verdict::base_speed_mps(&t).abs()).unwrap_or(0.0);
        let faults = Rc::clone(&self.faults);
        for (i, f) in faults.iter().enumerate() {
            if f.action.by_sim()
                || f.before_start
                || self.fault_log.get(i).is_none_or(|r| r.is_some())
                || t_s < f.at_s
                || speed < f.when_speed_above_mps
            {
                continue;
            }
            let at_ns = now_ns();
            let fired = match f.action {
                FaultAction::Kill | FaultAction::Stop | FaultAction::Cont => {
                    self.fire_signal(i, f, t_s, speed)
                }
                FaultAction::PlantAtLatchStore => self.fire_plant(i, f, t_s),
                FaultAction::RogueDrivePublisher => {
                    match Rogue::new(&self.mesh, i, f.for_s, true) {
                        Ok(r) => {
                            say!(
                                "\nqolo up: fault {i}: a rogue publishes drive commands and brake releases at t = {t_s:.2} s"
                            );
                            self.inj.rogues.push(r);
                            true
                        }
                        Err(e) => {
                            eprintln!("\nqolo up: fault {i}: rogue: {e}");
                            false
                        }
                    }
                }
                FaultAction::CpuLoad => {
                    let n = inject::load_cpus(f.for_s);
                    say!("\nqolo up: fault {i}: {n} busy threads load the CPUs at t = {t_s:.2} s");
                    true
                }
                FaultAction::ClockStep => {
                    let step = f.step_s.unwrap_or(0.0);
                    match self.faketime.as_ref().map(|ft| ft.step(step)) {
                        Some(Ok(total)) => say!(
                            "\nqolo up: fault {i}: wall clock stepped by {step:+} s (now {total:+} s off) at t = {t_s:.2} s"
                        ),
                        Some(Err(e)) => eprintln!("\nqolo up: fault {i}: clock step: {e}"),
                        None => {}
                    }
                    true
                }
                FaultAction::CanFlood => {
                    self.fire_flood(i, f, t_s);
                    true
                }
                _ => false,
            };
            if !fired {
                continue;
            }
            if let Some(slot) = self.fault_log.get_mut(i) {
                *slot = Some(FaultRecord {
                    at_ns,
                    speed_mps: speed,
                    refused: None,
                });
            }
        }
    }

    /// A kill, stop or cont fault: both targets found first, then signalled back to back (a
    /// double fault lands in the same instant, before either's death is noticed). False if
    /// a target is dead, waiting for its restart: tried again later.
    fn fire_signal(&mut self, i: usize, f: &Fault, t_s: f64, speed: f64) -> bool {
        let sig = match f.action {
            FaultAction::Kill => Signal::SIGKILL,
            FaultAction::Stop => Signal::SIGSTOP,
            _ => Signal::SIGCONT,
        };
        let names = [f.process.as_deref(), f.with_process.as_deref()];
        let targets: Vec<(usize, u32)> = names
            .iter()
            .flatten()
            .filter_map(|n| {
                let k = self.procs.iter().position(|p| p.name == *n)?;
                self.procs.get(k)?.child.as_ref().map(|c| (k, c.id()))
            })
            .collect();
        if targets.len() < names.iter().flatten().count() {
            return false;
        }
        for (_, pid) in &targets {
            if let Err(e) = kill(Pid::from_raw(*pid as i32), sig) {
                eprintln!("\nqolo up: fault {i}: {sig} to pid {pid}: {e}");
            }
        }
        for (k, pid) in targets {
            let Some(p) = self.procs.get_mut(k) else {
                continue;
            };
            p.stopped = f.action == FaultAction::Stop;
            if let Some(d) = f.for_s.filter(|_| sig == Signal::SIGSTOP) {
                self.inj.resume.push((
                    Instant::now() + Duration::from_secs_f64(d),
                    (Pid::from_raw(pid as i32), p.name),
                ));
            }
            if let Some(n) = f.repeat.filter(|n| *n > 1 && sig == Signal::SIGKILL) {
                self.inj
                    .storms
                    .push(Storm::new(i, p.name, n, f.delays_ms, pid));
            }
        }
        say!(
            "\nqolo up: fault {i}: {sig} to {} at t = {t_s:.2} s (base at {speed:.2} m/s)",
            names
                .iter()
                .flatten()
                .copied()
                .collect::<Vec<_>>()
                .join(" and ")
        );
        true
    }

    /// A folder planted at the latch store or its temporary file; false if it failed.
    fn fire_plant(&mut self, i: usize, f: &Fault, t_s: f64) -> bool {
        let at = inject::plant_path(
            &qolo_mesh::latch_file(&self.instance),
            f.store_path.as_deref(),
        );
        match inject::plant_folder(&at) {
            Ok(()) => {
                if let Some(d) = f.for_s {
                    self.inj
                        .unplant
                        .push((Instant::now() + Duration::from_secs_f64(d), at.clone()));
                }
                say!(
                    "\nqolo up: fault {i}: a folder planted at {} at t = {t_s:.2} s",
                    at.display()
                );
                true
            }
            Err(e) => {
                eprintln!("\nqolo up: fault {i}: planting at {}: {e}", at.display());
                false
            }
        }
    }

    /// Junk on the wheel bus, at rate_hz (1000 if unset), for for_s (for ever if unset).
    fn fire_flood(&mut self, i: usize, f: &Fault, t_s: f64) {
        match self.mesh.publisher::<CanToMaster>() {
            Ok(p) => {
                let rate = f.rate_hz.unwrap_or(1000.0);
                let until = f.for_s.map(|d| Instant::now() + Duration::from_secs_f64(d));
                say!(
                    "\nqolo up: fault {i}: flooding the wheel bus at {rate:.0} frames/s at t = {t_s:.2} s"
                );
                self.inj.flood = Some(Flood::new(p, rate, until));
            }
            Err(e) => {
                eprintln!("\nqolo up: fault {i}: cannot publish on the wheel bus: {e}")
            }
        }
    }

    /// A restart storm: each new incarnation is killed a little later into its start-up.
    fn pump_storms(&mut self) {
        for st in self.inj.storms.iter_mut().filter(|st| !st.over()) {
            let Some(p) = self.procs.iter_mut().find(|p| p.name == st.process) else {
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
            if let Some(Some(r)) = self.fault_log.get_mut(st.fault) {
                r.at_ns = now_ns();
            }
        }
    }

    /// Stops everything, removes what the run held, prints the verdict; the exit code is the
    /// verdict's.
    fn finish(self, end: End) -> ExitCode {
        let Launch {
            args,
            inj,
            mut procs,
            mut rec,
            services,
            mesh,
            watch,
            mut fault_log,
            started,
            inherited,
            cfg,
            scenario,
            instance,
            ..
        } = self;
        if end.tty {
            say!();
        }
        watch.at("reading the mesh at the end");
        rec.poll();
        let cpu = cpu_shares(&procs, started.elapsed().as_secs_f64());
        let restarts: Vec<(&str, u32)> = procs.iter().map(|p| (p.name, p.restarts)).collect();
        for r in &inj.rogues {
            if let Some(Some(f)) = fault_log.get_mut(r.fault) {
                // refused: it sent, and the motor counted commands not sealed by the supervisor
                f.refused = Some(r.sent > 0 && rec.refused_max > 0);
            }
        }
        let report = rec.take_report();
        if let Some(s) = scenario.as_ref() {
            verdict::add_plant_faults(s, &report, &mut fault_log);
        }
        watch.at("stopping the processes");
        stop_all(&mut procs);
        watch.at("closing the mesh");
        drop(inj.rogues);
        drop(rec);
        drop(services);
        drop(mesh);
        watch.at("removing what the processes held");
        let leftover = cleanup(&instance);
        qolo_mesh::remove_instance_leftovers(&instance);
        // the key, and a latch store that holds nothing: a clean end leaves only what matters
        qolo_mesh::remove_credentials(&instance);
        qolo_mesh::remove_wake_words(&instance);
        crate::launch::latches::forget_if_empty(&instance);
        let _ = std::fs::remove_file(qolo_mesh::lock_path(&instance));
        watch.disarm();
        say!(
            "qolo up: {}; all processes stopped{}",
            end.outcome,
            if leftover > 0 {
                format!(", removed {leftover} stale node(s)")
            } else {
                String::new()
            }
        );
        let summary = verdict::summarise(
            &cfg,
            scenario.as_ref(),
            &report,
            &verdict::Run {
                faults: &fault_log,
                cpu: &cpu,
                restarts: &restarts,
                mesh_ready: scenario.is_none() || !end.ready_timed_out,
                outcome: end.outcome,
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
}

/// The CPU each process used over the run [% of one core], all its incarnations.
fn cpu_shares(procs: &[Proc], elapsed_s: f64) -> Vec<(&'static str, f64)> {
    let tck = clk_tck();
    procs
        .iter()
        .map(|p| {
            let now = p
                .child
                .as_ref()
                .map(|c| cpu_ticks(c.id()))
                .unwrap_or(0)
                .max(p.cpu_ticks_now);
            let ticks = p.cpu_ticks_before + now;
            (p.name, 100.0 * ticks as f64 / tck / elapsed_s)
        })
        .collect()
}

/// What the supervise loop is told at its start.
struct Plan {
    /// How many children it supervises (they are numbered in their start order).
    children: usize,
    /// A scenario runs: its script's end ends the run.
    scenario: bool,
    /// --duration-s, else the scenario's duration [s], counted from the mesh's readiness.
    limit_s: Option<f64>,
    /// --status-every-s: 0 prints no status line.
    status_every_s: f64,
    /// Stdout is a terminal: the status line is rewritten in place.
    tty: bool,
}

/// What one pass of the supervise loop saw.
struct Seen {
    now: Instant,
    /// The mesh runs: false once SIGINT or SIGTERM (Ctrl-C) came.
    running: bool,
    /// The children that exited since the last pass, by number, with their status.
    exited: Vec<(usize, ExitStatus)>,
    /// The sim's newest truth, if any: its time [s] and whether its script is done.
    truth: Option<(f64, bool)>,
}

/// What a pass of the supervise loop does, in this order.
#[derive(Debug, PartialEq)]
enum Act {
    /// Child `k` exited: report it (it is restarted after [`RESTART_BACKOFF`]).
    Exited(usize, ExitStatus),
    /// Start child `k` again; [`Supervise::restarted`] once it is started, else it is asked
    /// for again on the next pass.
    Restart(usize),
    /// The mesh is ready (the sim's time runs), this long after the start.
    Ready(Duration),
    /// Inject the process and mesh faults that are due (only once the mesh is ready).
    FireFaults,
    /// Pump the injectors under way.
    Pump,
    /// Read the children's CPU time.
    ReadCpu,
    /// Print the status line: rewritten in place (a terminal) or as a line of its own.
    Status { inline: bool },
    /// The run is over, for this reason (the last act of a pass).
    Stop(&'static str),
}

/// The supervise loop's decisions, apart from the process I/O: a crashed child restarted
/// after [`RESTART_BACKOFF`] (every time, for as long as the run lasts), the mesh's readiness
/// and its time-out, the status line's times, and the end of the run (Ctrl-C, the mesh not
/// ready within [`READY_TIMEOUT`], the scenario's script done for [`SCRIPT_DONE_GRACE`], the
/// time limit counted from the readiness).
struct Supervise {
    started: Instant,
    plan: Plan,
    status_every: Duration,
    /// When each child died, while it waits for its restart.
    died_at: Vec<Option<Instant>>,
    next_status: Instant,
    ready_at: Option<Instant>,
    done_since: Option<Instant>,
    ready_timed_out: bool,
}

impl Supervise {
    /// `started`: when the launcher started its children; `now`: when the loop starts.
    fn new(started: Instant, now: Instant, plan: Plan) -> Supervise {
        let status_every = Duration::from_secs_f64(plan.status_every_s.max(0.01));
        Supervise {
            started,
            died_at: vec![None; plan.children],
            plan,
            status_every,
            next_status: now + status_every,
            ready_at: None,
            done_since: None,
            ready_timed_out: false,
        }
    }

    /// Child `k` was started again.
    fn restarted(&mut self, k: usize) {
        if let Some(d) = self.died_at.get_mut(k) {
            *d = None;
        }
    }

    /// The run ended because the mesh did not become ready.
    fn ready_timed_out(&self) -> bool {
        self.ready_timed_out
    }

    /// What this pass does, from what it saw.
    fn step(&mut self, seen: &Seen) -> Vec<Act> {
        let now = seen.now;
        if !seen.running {
            return vec![Act::Stop(OUTCOME_CTRL_C)];
        }
        let mut acts = Vec::new();
        // a child that exits is reported and restarted after a pause
        for (k, died_at) in self.died_at.iter_mut().enumerate() {
            if let Some((_, status)) = seen.exited.iter().find(|(e, _)| *e == k) {
                acts.push(Act::Exited(k, *status));
                *died_at = Some(now);
            }
            if died_at.is_some_and(|t| now.saturating_duration_since(t) >= RESTART_BACKOFF) {
                acts.push(Act::Restart(k));
            }
        }
        let since_start = now.saturating_duration_since(self.started);
        if self.ready_at.is_none() && seen.truth.is_some_and(|(t_s, _)| t_s > 0.0) {
            self.ready_at = Some(now);
            acts.push(Act::Ready(since_start));
        }
        if self.ready_at.is_none() && since_start > READY_TIMEOUT {
            self.ready_timed_out = true;
            acts.push(Act::Stop(OUTCOME_NOT_READY));
            return acts;
        }
        if self.ready_at.is_some() {
            acts.push(Act::FireFaults);
        }
        acts.push(Act::Pump);
        if now >= self.next_status {
            acts.push(Act::ReadCpu);
            if self.plan.status_every_s > 0.0 {
                self.next_status = now + self.status_every;
                // without a terminal, one line a second
                let shown = self.plan.tty
                    || self.next_status.duration_since(self.started).as_millis() % 1000
                        < self.status_every.as_millis().max(1);
                if shown {
                    acts.push(Act::Status {
                        inline: self.plan.tty,
                    });
                }
            }
        }
        if self.plan.scenario && seen.truth.is_some_and(|(_, done)| done) {
            let since = *self.done_since.get_or_insert(now);
            if now.saturating_duration_since(since) > SCRIPT_DONE_GRACE {
                acts.push(Act::Stop(OUTCOME_SCRIPT_DONE));
                return acts;
            }
        }
        if let (Some(limit), Some(r)) = (self.plan.limit_s, self.ready_at) {
            if now.saturating_duration_since(r).as_secs_f64() >= limit {
                acts.push(Act::Stop(OUTCOME_TIME_LIMIT));
            }
        }
        acts
    }
}

/// A child process of the launcher, and what is known of its incarnations.
struct Proc {
    name: &'static str,
    child: Option<Child>,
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

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::process::ExitStatusExt;

    const MS: Duration = Duration::from_millis(1);

    fn plan() -> Plan {
        Plan {
            children: 6,
            scenario: true,
            limit_s: None,
            status_every_s: 0.0,
            tty: false,
        }
    }

    fn pass(now: Instant, exited: &[(usize, ExitStatus)], truth: Option<(f64, bool)>) -> Seen {
        Seen {
            now,
            running: true,
            exited: exited.to_vec(),
            truth,
        }
    }

    fn crashed() -> ExitStatus {
        ExitStatus::from_raw(9) // killed by SIGKILL
    }

    fn restarts(acts: &[Act]) -> Vec<usize> {
        acts.iter()
            .filter_map(|a| match a {
                Act::Restart(k) => Some(*k),
                _ => None,
            })
            .collect()
    }

    fn stop(acts: &[Act]) -> Option<&'static str> {
        match acts.last() {
            Some(Act::Stop(why)) => Some(why),
            _ => None,
        }
    }

    /// The time the sim says (running, its script not done).
    const RUNNING: Option<(f64, bool)> = Some((1.0, false));

    #[test]
    fn a_crashed_child_is_reported_then_restarted_after_the_backoff() {
        let t0 = Instant::now();
        let mut sup = Supervise::new(t0, t0, plan());
        let exit = ExitStatus::from_raw(1 << 8); // exit code 1
        let acts = sup.step(&pass(t0 + 10 * MS, &[(2, exit)], RUNNING));
        assert_eq!(acts[0], Act::Exited(2, exit));
        assert!(restarts(&acts).is_empty(), "not at once: {acts:?}");
        let died = t0 + 10 * MS;
        assert!(restarts(&sup.step(&pass(died + 499 * MS, &[], RUNNING))).is_empty());
        assert_eq!(
            restarts(&sup.step(&pass(died + RESTART_BACKOFF, &[], RUNNING))),
            [2]
        );
        // a start that failed is tried again on the next pass
        assert_eq!(
            restarts(&sup.step(&pass(died + 505 * MS, &[], RUNNING))),
            [2]
        );
        sup.restarted(2);
        let acts = sup.step(&pass(died + 510 * MS, &[], RUNNING));
        assert!(restarts(&acts).is_empty());
        assert!(!acts.iter().any(|a| matches!(a, Act::Exited(..))));
    }

    #[test]
    fn a_child_that_crashes_again_and_again_is_restarted_every_time_after_the_same_backoff() {
        let t0 = Instant::now();
        let mut sup = Supervise::new(t0, t0, plan());
        let mut now = t0;
        for _ in 0..20 {
            // it dies 10 ms into each incarnation
            now += 10 * MS;
            let acts = sup.step(&pass(now, &[(4, crashed())], RUNNING));
            assert_eq!(acts[0], Act::Exited(4, crashed()));
            assert!(restarts(&acts).is_empty());
            let died = now;
            while restarts(&sup.step(&pass(now, &[], RUNNING))).is_empty() {
                now += 5 * MS;
                assert!(now <= died + RESTART_BACKOFF, "restarted late");
            }
            assert_eq!(now, died + RESTART_BACKOFF, "the backoff does not grow");
            sup.restarted(4);
        }
        // nobody gives up on it, and nothing else happens to the run
        assert_eq!(stop(&sup.step(&pass(now, &[], RUNNING))), None);
    }

    #[test]
    fn children_that_exit_together_are_all_restarted_in_their_order() {
        let t0 = Instant::now();
        let mut sup = Supervise::new(t0, t0, plan());
        let acts = sup.step(&pass(t0, &[(5, crashed()), (1, crashed())], RUNNING));
        assert_eq!(
            acts[..2],
            [Act::Exited(1, crashed()), Act::Exited(5, crashed())]
        );
        assert_eq!(
            restarts(&sup.step(&pass(t0 + RESTART_BACKOFF, &[], RUNNING))),
            [1, 5]
        );
    }

    #[test]
    fn without_a_backoff_passed_nothing_is_restarted_and_the_others_run_on() {
        let t0 = Instant::now();
        let mut sup = Supervise::new(t0, t0, plan());
        let acts = sup.step(&pass(t0 + MS, &[], RUNNING));
        assert!(restarts(&acts).is_empty());
        assert_eq!(acts, [Act::Ready(MS), Act::FireFaults, Act::Pump]);
    }

    #[test]
    fn ctrl_c_stops_the_run_before_anything_else() {
        let t0 = Instant::now();
        let mut sup = Supervise::new(t0, t0, plan());
        sup.step(&pass(t0 + MS, &[], RUNNING));
        let mut seen = pass(t0 + 2 * MS, &[(0, crashed())], RUNNING);
        seen.running = false;
        assert_eq!(sup.step(&seen), [Act::Stop(OUTCOME_CTRL_C)]);
        assert!(!sup.ready_timed_out());
    }

    #[test]
    fn the_mesh_is_ready_once_the_sim_time_runs_and_only_then_faults_fire() {
        let t0 = Instant::now();
        let mut sup = Supervise::new(t0, t0, plan());
        // no truth yet, then a truth at t = 0: injectors pumped, no faults
        assert_eq!(sup.step(&pass(t0 + MS, &[], None)), [Act::Pump]);
        assert_eq!(
            sup.step(&pass(t0 + 2 * MS, &[], Some((0.0, false)))),
            [Act::Pump]
        );
        let acts = sup.step(&pass(t0 + 3 * MS, &[], Some((0.01, false))));
        assert_eq!(acts, [Act::Ready(3 * MS), Act::FireFaults, Act::Pump]);
        // said once
        let acts = sup.step(&pass(t0 + 4 * MS, &[], Some((0.02, false))));
        assert_eq!(acts, [Act::FireFaults, Act::Pump]);
    }

    #[test]
    fn a_mesh_not_ready_within_the_timeout_ends_the_run() {
        let t0 = Instant::now();
        let mut sup = Supervise::new(t0, t0, plan());
        assert_eq!(stop(&sup.step(&pass(t0 + READY_TIMEOUT, &[], None))), None);
        let acts = sup.step(&pass(t0 + READY_TIMEOUT + MS, &[(3, crashed())], None));
        // the pass's exits are still reported; no fault, no injector, then the end
        assert_eq!(
            acts,
            [Act::Exited(3, crashed()), Act::Stop(OUTCOME_NOT_READY)]
        );
        assert!(sup.ready_timed_out());
    }

    #[test]
    fn the_duration_is_counted_from_the_readiness() {
        let t0 = Instant::now();
        let plan = Plan {
            limit_s: Some(5.0),
            ..plan()
        };
        let mut sup = Supervise::new(t0, t0, plan);
        let ready = t0 + Duration::from_secs(2);
        sup.step(&pass(ready, &[], RUNNING));
        let almost = ready + Duration::from_millis(4999);
        assert_eq!(stop(&sup.step(&pass(almost, &[], RUNNING))), None);
        let acts = sup.step(&pass(ready + Duration::from_secs(5), &[], RUNNING));
        assert_eq!(stop(&acts), Some(OUTCOME_TIME_LIMIT));
        assert!(!sup.ready_timed_out());
    }

    #[test]
    fn no_time_limit_before_the_mesh_is_ready() {
        let t0 = Instant::now();
        let plan = Plan {
            limit_s: Some(1.0),
            ..plan()
        };
        let mut sup = Supervise::new(t0, t0, plan);
        let acts = sup.step(&pass(t0 + Duration::from_secs(10), &[], None));
        assert_eq!(stop(&acts), None);
    }

    #[test]
    fn a_scenario_ends_a_second_after_its_script_is_done() {
        let t0 = Instant::now();
        let mut sup = Supervise::new(t0, t0, plan());
        sup.step(&pass(t0 + MS, &[], RUNNING));
        let done = t0 + Duration::from_secs(3);
        assert_eq!(stop(&sup.step(&pass(done, &[], Some((3.0, true))))), None);
        let at = done + SCRIPT_DONE_GRACE;
        assert_eq!(stop(&sup.step(&pass(at, &[], Some((4.0, true))))), None);
        let acts = sup.step(&pass(at + MS, &[], Some((4.0, true))));
        assert_eq!(stop(&acts), Some(OUTCOME_SCRIPT_DONE));
    }

    #[test]
    fn without_a_scenario_a_done_script_ends_nothing() {
        let t0 = Instant::now();
        let plan = Plan {
            scenario: false,
            ..plan()
        };
        let mut sup = Supervise::new(t0, t0, plan);
        for s in 1..10 {
            let now = t0 + Duration::from_secs(s);
            assert_eq!(stop(&sup.step(&pass(now, &[], Some((1.0, true))))), None);
        }
    }

    /// The times of the passes (every 5 ms over `secs`) that print the status line.
    fn status_times(tty: bool, every_s: f64, secs: u64) -> (Vec<(u128, bool)>, usize) {
        let t0 = Instant::now();
        let plan = Plan {
            status_every_s: every_s,
            tty,
            ..plan()
        };
        let mut sup = Supervise::new(t0, t0, plan);
        let (mut shown, mut cpu_reads) = (Vec::new(), 0);
        for ms in (5..=secs * 1000).step_by(5) {
            for a in sup.step(&pass(t0 + ms as u32 * MS, &[], RUNNING)) {
                match a {
                    Act::Status { inline } => shown.push((u128::from(ms), inline)),
                    Act::ReadCpu => cpu_reads += 1,
                    _ => {}
                }
            }
        }
        (shown, cpu_reads)
    }

    #[test]
    fn the_status_line_is_rewritten_on_a_terminal_and_once_a_second_otherwise() {
        let (shown, cpu_reads) = status_times(true, 0.25, 1);
        assert_eq!(shown, [(250, true), (500, true), (750, true), (1000, true)]);
        assert_eq!(cpu_reads, 4);
        let (shown, _) = status_times(false, 0.25, 3);
        assert_eq!(shown, [(750, false), (1750, false), (2750, false)]);
    }

    #[test]
    fn no_status_line_at_zero_but_the_cpu_is_read_every_pass() {
        let (shown, cpu_reads) = status_times(true, 0.0, 1);
        assert!(shown.is_empty());
        // from 10 ms on (the status period's floor), every pass
        assert_eq!(cpu_reads, (10..=1000).step_by(5).count());
    }

    #[test]
    fn due_items_are_taken_in_order_and_the_others_kept() {
        let t0 = Instant::now();
        let mut list = vec![(t0 + 3 * MS, 'a'), (t0 + MS, 'b'), (t0 + 5 * MS, 'c')];
        assert_eq!(take_due(&mut list, t0), []);
        assert_eq!(take_due(&mut list, t0 + 3 * MS), ['a', 'b']);
        assert_eq!(list, [(t0 + 5 * MS, 'c')]);
        assert_eq!(take_due(&mut list, t0 + 9 * MS), ['c']);
        assert!(list.is_empty());
    }
}
