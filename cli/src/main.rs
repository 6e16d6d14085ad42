//! `qolo`: the developer's entry point to the mesh.
#![forbid(unsafe_code)]

/// `println!` that never panics: with stdout closed (`qolo up | head`) a panic would leave
/// the children running; the supervision must go on and stop them cleanly.
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($arg)*);
    }};
}

/// `print!` that never panics (see `say!`).
macro_rules! say_inline {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = write!(std::io::stdout(), $($arg)*);
    }};
}

mod inject;
mod launch;
mod observe;
mod tools;

use launch::{latches, up};
use observe::{health, plot, replay};
use tools::{bench, calibrate, sweep};

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    version,
    about = "Qolo control software: launch the mesh, run scenarios, watch its health"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Start every process (sim backends unless the config names hardware), supervise them
    /// (a crashed child is reported and restarted) and show a live status line. Ctrl-C stops
    /// everything cleanly. With --scenario, runs it to its end and exits 0 if its assertions held.
    Up(UpArgs),
    /// Remove shared memory left behind by crashed processes of an instance (refused while a
    /// launcher runs it).
    Clean {
        #[command(flatten)]
        common: qolo_mesh::CommonArgs,
        /// Also forget the supervisor's latched faults, as a restart of the machine would.
        /// An operator's decision after checking the device: no launcher ever does this.
        #[arg(long)]
        latched_faults: bool,
    },
    /// Calibrate the torso band for one user: guides through five postures (relaxed, lean
    /// forward, left, right, both ends) while qolo-sensors runs, shows the zero offsets, gains
    /// and region bounds, and writes them to calibration.file. Anything wrong leaves the old
    /// file in place and says which posture to repeat.
    Calibrate(calibrate::CalibrateArgs),
    /// Own the instance on the device (qolo-mesh.service): make the command key once per
    /// boot, create and hold every service, and tell systemd it is ready. The control
    /// processes run as their own units around it.
    Mesh(launch::mesh::MeshArgs),
    /// Attach to a running instance and judge its health: every node alive (heartbeat and
    /// iceoryx2 node), rates, jitter, latencies, the safety state and latched faults, the
    /// wheels and the CAN bus, and the machine under it (doctor). Exit 0 only when healthy.
    Health(health::HealthArgs),
    /// Print every sample of a topic as one JSON line (codes as names), until Ctrl-C.
    Echo(health::EchoArgs),
    /// Measure a topic's rate and intervals from its samples' own stamps.
    Hz(health::HzArgs),
    /// Re-run the intent and safety cores on a recording and compare their outputs with the
    /// recorded ones, sample by sample (--check): a regression test for any change of control
    /// logic or config. Exit 0 when they agree.
    Replay(replay::ReplayArgs),
    /// Draw a recording as one picture (SVG): posture and switches, torso pressure map,
    /// intent, wheel speeds, safety state and faults, the base's path.
    Plot(plot::PlotArgs),
    /// The paper's usability question on the plant's mechanics: for a grid of user masses and
    /// heights with 2 and 3 gas springs, who can stand up and sit down; then users drawn from
    /// the study's distributions, their transition times beside the paper's. Tables and a
    /// picture (SVG).
    Sweep(sweep::SweepArgs),
    /// Measure the 400 Hz chain: latency per hop from the torso sample to the CAN frame,
    /// CAN frame jitter and gaps, CPU and context switches per cycle, peak RSS; beside it in
    /// the same run its floors (bare iceoryx2 hops, the cores in one process) and a peer
    /// (Unix sockets), and the targets as ratios. Takes about 5 x --duration-s.
    Bench(bench::BenchArgs),
    /// List the shipped scenarios.
    Scenarios,
    /// Validate a config file and say what is wrong, without starting anything.
    CheckConfig {
        #[command(flatten)]
        common: qolo_mesh::CommonArgs,
    },
}

/// Options of `qolo up`.
#[derive(Debug, Clone, clap::Args)]
pub struct UpArgs {
    #[command(flatten)]
    pub common: qolo_mesh::CommonArgs,
    /// Scenario to run: a shipped name (see `qolo scenarios`) or a TOML file.
    #[arg(long)]
    pub scenario: Option<String>,
    /// Write the run's summary as JSON (passed, and each assertion with its measured value).
    #[arg(long)]
    pub json_summary: Option<PathBuf>,
    /// Ground-truth trace of the sim as CSV (passed through to qolo-sim).
    #[arg(long)]
    pub truth: Option<PathBuf>,
    /// Stop after this many seconds (default: the scenario's end, or Ctrl-C).
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// The user the sim carries, over the scenario's and the config's: 0 the paper's mean
    /// user, any other value a draw from the study's distributions (passed to qolo-sim).
    #[arg(long)]
    pub user_seed: Option<u64>,
    /// Directory of the processes' logs and the MCAP recording.
    #[arg(long, default_value = "logs")]
    pub log_dir: PathBuf,
    /// Print the status line this often [s], 0 to 3600; 0 turns it off.
    #[arg(long, default_value_t = 0.25)]
    pub status_every_s: f64,
}

/// `qolo clean`: only while no launcher owns the instance, and only what nobody alive uses.
fn clean(instance: &str, latched_faults: bool) -> ExitCode {
    let _lock = match qolo_mesh::InstanceLock::acquire(instance) {
        Ok(l) => l,
        Err(e) => {
            eprintln!("qolo clean: {e}");
            return ExitCode::from(2);
        }
    };
    let cfg = match qolo_mesh::instance_config(instance) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("qolo clean: {e}");
            return ExitCode::from(2);
        }
    };
    let dead = qolo_mesh::cleanup_dead_nodes(&cfg);
    let files = qolo_mesh::remove_instance_leftovers(instance);
    say!("qolo clean: instance {instance:?}: resources of {dead} dead node(s) and {files} file(s) removed");
    let live = qolo_mesh::live_nodes(&cfg);
    if !live.is_empty() {
        let who: Vec<String> = live.iter().map(|(p, n)| format!("pid {p} ({n})")).collect();
        say!("qolo clean: still alive, left alone: {}", who.join(", "));
    }
    if !live.is_empty() {
        // the living keep their key and their store
        return ExitCode::SUCCESS;
    }
    let kept = latches::kept(instance);
    let removed = qolo_mesh::remove_private(instance, latched_faults);
    if removed > 0 {
        say!("qolo clean: instance {instance:?}: {removed} private file(s) removed (the key among them, if one was left)");
    }
    match (kept, latched_faults) {
        (Some(k), true) => say!("qolo clean: forgotten: {}", k.describe()),
        (None, true) => say!("qolo clean: no latched faults were kept"),
        (Some(k), false) => say!(
            "qolo clean: kept: {} in {} (the supervisor holds them until reset; \
             --latched-faults forgets them)",
            k.describe(),
            qolo_mesh::latch_file(instance).display()
        ),
        (None, false) => latches::forget_if_empty(instance),
    }
    if latches::kept(instance).is_none() {
        // nothing of the instance is left: the lock goes too (we hold it while it goes)
        let _ = std::fs::remove_file(qolo_mesh::lock_path(instance));
    }
    ExitCode::SUCCESS
}

fn main() -> ExitCode {
    let cli: Cli = qolo_mesh::parse_args();
    // iceoryx2 speaks at warn about using its built-in config; keep it to errors.
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    match cli.cmd {
        Cmd::Up(args) => up::run(args),
        Cmd::Mesh(args) => {
            qolo_mesh::init_tracing("mesh");
            launch::mesh::run(args)
        }
        Cmd::Calibrate(args) => calibrate::run(args),
        Cmd::Health(args) => health::health(args),
        Cmd::Echo(args) => health::echo(args),
        Cmd::Hz(args) => health::hz(args),
        Cmd::Replay(args) => replay::run(args),
        Cmd::Plot(args) => plot::run(args),
        Cmd::Sweep(args) => sweep::run(args),
        Cmd::Bench(args) => bench::run(args),
        Cmd::Clean {
            common,
            latched_faults,
        } => clean(&common.instance, latched_faults),
        Cmd::CheckConfig { common } => match qolo_mesh::load_config(common.config.as_deref()) {
            Ok(_) => {
                let what = common
                    .config
                    .map(|p| p.display().to_string())
                    .unwrap_or_else(|| "built-in defaults".into());
                println!("qolo check-config: {what}: valid");
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("qolo check-config: {e}");
                ExitCode::from(2)
            }
        },
        Cmd::Scenarios => {
            use std::io::Write;
            let names = qolo_sim::scenario::shipped();
            let w = names.iter().map(String::len).max().unwrap_or(0);
            let mut out = std::io::stdout().lock();
            for name in names {
                let line = match qolo_sim::scenario::Scenario::load(&name) {
                    Ok((s, _)) => writeln!(out, "{name:w$}  {}", s.description),
                    Err(e) => writeln!(out, "{name:w$}  (broken: {e})"),
                };
                // a closed pipe (`qolo scenarios | head`) ends the listing, not the process
                if line.is_err() {
                    break;
                }
            }
            ExitCode::SUCCESS
        }
    }
}
