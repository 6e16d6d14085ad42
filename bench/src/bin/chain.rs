//! `qolo-bench-chain`: the floors and the peer that `qolo bench` prints beside the real mesh.
//!
//! Four processes stand in for the control chain: a **source** (the sensors' place) ticks on
//! absolute CLOCK_MONOTONIC deadlines (`clock_nanosleep(TIMER_ABSTIME)`, skipping a missed
//! period as `qolo_mesh::Tick` does), stamps a torso-sized message and publishes it; **relay1**
//! (intent) and **relay2** (safety) each sleep until woken, read their input, and publish the
//! next message (intent-sized, then drive-command-sized), stamped with their own publish time
//! and carrying the origin stamp and the previous stage's stamp; the **sink** (motor) records
//! the origin, both relays' stamps and its own receive time. That is three event-woken hops,
//! and no work beyond reading every word of the input: what is measured is the transport
//! alone. Message sizes are those of `qolo_msg::TorsoSample`, `Intent` and `DriveCommand`
//! (264, 88 and 72 bytes at 10 channels); at 32 and 64 channels the torso message grows as
//! the `TorsoSample` layout would (an i32 code, two f64 and a u8 fault per channel: 728 and
//! 1400 bytes).
//!
//! Transports (`--transport`):
//!
//! - `iceoryx2` (chain `iceoryx2-bare`): iceoryx2 0.10 used directly, not through qolo-mesh:
//!   one `[u64]` publish-subscribe service and one event service per hop, with the QoS of the
//!   mesh's control topics. A stage loans a sample, writes the message in place in shared
//!   memory (`loan_slice_uninit` + `write_from_fn`: zero-copy), sends and notifies; the next
//!   stage sleeps in `Listener::blocking_wait` and reads the sample where it lies. This is the
//!   floor: the least three zero-copy event hops cost on this machine, which the design holds
//!   the mesh's p50 to (DESIGN.md 10: within 1.5x). What the mesh spends beyond it is its own:
//!   the seals, the copy out of the sample, freshness checks, its way of waiting, the cores.
//! - `iceoryx2-ppoll`: the same ports, but every waiting stage waits as `qolo_mesh::Sub::wait`
//!   does: `ppoll()` on the listener's file descriptor with a timeout, then `try_wait`. The
//!   mesh waits that way for precise timeouts (the listener's own timed wait is a socket
//!   receive timeout, rounded to jiffies); this shows what that choice costs, or saves,
//!   beside the native wait. An iceoryx2 0.10 event is a one-byte datagram on a Unix socket
//!   (`sendto` by the notifier). Its native blocking wait makes seven system calls a wake-up
//!   (strace): it sets the socket blocking and re-arms its receive timeout before the
//!   `recvfrom` (fcntl x2, setsockopt), then sets it non-blocking again and empties it
//!   (fcntl x2, a `recvfrom` that fails EAGAIN). The ppoll path makes two: `ppoll`, then one
//!   non-blocking `recvfrom` of the byte.
//! - `uds`: the peer: the same four processes and the same message bytes over Unix domain
//!   `SOCK_SEQPACKET` socket pairs that the parent makes and hands to each child; a stage
//!   sends without blocking and the next one sleeps in `recv()`. One system call a side and
//!   two copies through the kernel: what a plain kernel-IPC design of the chain would cost.
//!   If the iceoryx2 floor is not clearly below it, zero-copy buys nothing at these sizes.
//!
//! The report (`qolo_bench::ChainReport`, one JSON object on stdout): end-to-end latency from
//! the source's stamp to the sink's receive; per hop, the previous stage's publish stamp to
//! the next stage's publish stamp (or the sink's receive), so a hop holds the send and the
//! wake-up of the first and the read and the write of the second; output jitter and gaps
//! from the sink's receive times; per process the CPU time and context switches per measured
//! cycle, from /proc snapshots the parent takes after the warm-up and at the end of the
//! window. Only cycles whose source stamp lies in the window count; records are matched to the
//! source's cycles by origin stamp, so a lost or repeated message is counted as such.
//!
//! The parent re-executes itself with a hidden `--role` for each child (the sink first, so
//! each service exists before its second user opens it), waits for each to say it is ready,
//! hands all of them the schedule on their stdin and reads the source's stamps and the sink's
//! records from their stdout. The children run in a process group of their own and die with
//! the parent (PR_SET_PDEATHSIG); on an error or a signal the parent kills them. Each run
//! uses an iceoryx2 instance of its own (`bchain-PID-N`: a file prefix in /dev/shm) and
//! removes whatever is left of it at the end, and of runs that were killed before.
//! `--fifo-priority N` makes every child SCHED_FIFO N (each says on stderr if refused; the
//! report then says 0).

// The bare chain is raw system calls by design (the pre-exec hook, inherited descriptors,
// socketpair, sigaction, the scheduler): each unsafe block says why it holds (SAFETY). This
// benchmark binary alone allows them; the workspace denies unsafe code everywhere else.
#![allow(unsafe_code)]

use clap::Parser;

#[path = "../chain/mod.rs"]
mod chain;

use chain::parent::{self, Launcher, RunConfig, RunError};
use chain::roles::{self, ChildArgs, Role, Transport};

/// Measures a bare chain of four processes: iceoryx2 hops or Unix sockets.
#[derive(Debug, Clone, Parser)]
#[command(name = "qolo-bench-chain", version)]
struct Cli {
    /// How the chain is carried.
    #[arg(long, value_enum)]
    transport: Transport,
    /// Control rate [Hz], 10 to 2000.
    #[arg(long, default_value_t = 400.0)]
    rate_hz: f64,
    /// Torso channels: 10, 32 or 64.
    #[arg(long, default_value_t = 10)]
    channels: usize,
    /// Measured time [s], over 0 and up to 3600.
    #[arg(long, default_value_t = 10.0)]
    duration_s: f64,
    /// Time run before measuring [s], 0 to 600.
    #[arg(long, default_value_t = 1.0)]
    warmup_s: f64,
    /// SCHED_FIFO priority of every process of the chain, 1 to 99 (0: normal scheduling).
    #[arg(long, default_value_t = 0)]
    fifo_priority: i32,
    /// iceoryx2 instance to run in (1 to 32 letters, digits or '-'); default: one of the
    /// run's own.
    #[arg(long)]
    instance: Option<String>,
    /// The role of a child (set by the parent).
    #[arg(long, value_enum, hide = true)]
    role: Option<Role>,
    /// A child's inherited socket to read (set by the parent).
    #[arg(long, hide = true)]
    in_fd: Option<i32>,
    /// A child's inherited socket to write (set by the parent).
    #[arg(long, hide = true)]
    out_fd: Option<i32>,
}

impl Cli {
    /// Checks the ranges; a one-line reason if out of them.
    fn validate(&self) -> Result<(), String> {
        if !(10.0..=2000.0).contains(&self.rate_hz) {
            return Err(format!("--rate-hz {} is outside 10..=2000", self.rate_hz));
        }
        if !chain::wire::CHANNEL_CHOICES.contains(&self.channels) {
            return Err(format!(
                "--channels {} must be one of 10, 32, 64",
                self.channels
            ));
        }
        let duration_ok = self.duration_s > 0.0 && self.duration_s <= 3600.0;
        if !duration_ok {
            return Err(format!(
                "--duration-s {} must be over 0 and at most 3600",
                self.duration_s
            ));
        }
        if !(0.0..=600.0).contains(&self.warmup_s) {
            return Err(format!("--warmup-s {} must be 0 to 600", self.warmup_s));
        }
        if !(0..=99).contains(&self.fifo_priority) {
            return Err(format!(
                "--fifo-priority {} must be 0 (normal scheduling) to 99",
                self.fifo_priority
            ));
        }
        if let Some(i) = &self.instance {
            qolo_mesh::validate_instance(i).map_err(|e| format!("--instance: {e}"))?;
        }
        if self.role.is_some() && self.instance.is_none() {
            return Err("--role needs --instance".into());
        }
        Ok(())
    }
}

/// clap's message on one line: its lines up to the first blank one, joined.
fn one_line(message: &str) -> String {
    message
        .lines()
        .map(str::trim)
        .take_while(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join(" ")
}

/// Parses `argv`, or says why not on one line and exits 2 (help and version: 0).
fn parse(argv: impl IntoIterator<Item = String>) -> Cli {
    let cli = match Cli::try_parse_from(argv) {
        Ok(cli) => cli,
        Err(e) => {
            use clap::error::ErrorKind;
            if matches!(e.kind(), ErrorKind::DisplayHelp | ErrorKind::DisplayVersion) {
                let _ = e.print();
                std::process::exit(0);
            }
            eprintln!("{}", one_line(&e.to_string()));
            std::process::exit(2);
        }
    };
    if let Err(e) = cli.validate() {
        eprintln!("error: {e}");
        std::process::exit(2);
    }
    cli
}

/// Runs a child for `--role`.
fn child(cli: &Cli, role: Role) -> i32 {
    roles::child_main(&ChildArgs {
        role,
        transport: cli.transport,
        rate_hz: cli.rate_hz,
        channels: cli.channels,
        instance: cli.instance.clone().unwrap_or_default(),
        fifo_priority: cli.fifo_priority,
        in_fd: cli.in_fd,
        out_fd: cli.out_fd,
    })
}

fn run_config(cli: &Cli) -> RunConfig {
    RunConfig {
        transport: cli.transport,
        rate_hz: cli.rate_hz,
        channels: cli.channels,
        duration_s: cli.duration_s,
        warmup_s: cli.warmup_s,
        fifo_priority: cli.fifo_priority,
        instance: cli.instance.clone(),
    }
}

extern "C" fn on_signal(_: libc::c_int) {
    parent::INTERRUPTED.store(true, std::sync::atomic::Ordering::SeqCst);
}

/// SIGINT, SIGTERM and SIGHUP stop the run (the children are killed, the files removed).
fn install_signal_handlers() -> Result<(), String> {
    use nix::sys::signal::{sigaction, SaFlags, SigAction, SigHandler, SigSet, Signal};
    let action = SigAction::new(
        SigHandler::Handler(on_signal),
        SaFlags::empty(),
        SigSet::empty(),
    );
    for sig in [Signal::SIGINT, Signal::SIGTERM, Signal::SIGHUP] {
        // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
        unsafe { sigaction(sig, &action) }
            .map_err(|e| format!("installing the {sig} handler: {e}"))?;
    }
    Ok(())
}

fn main() {
    let cli = parse(std::env::args());
    if let Some(role) = cli.role {
        std::process::exit(child(&cli, role));
    }
    let report = install_signal_handlers()
        .and_then(|_| Launcher::this_exe())
        .map_err(RunError::Failed)
        .and_then(|launcher| parent::run(&run_config(&cli), &launcher));
    match report {
        Ok(report) => match serde_json::to_string(&report) {
            Ok(json) => println!("{json}"),
            Err(e) => {
                eprintln!("qolo-bench-chain: writing the report: {e}");
                std::process::exit(1);
            }
        },
        Err(RunError::Interrupted) => {
            eprintln!("qolo-bench-chain: interrupted; the chain was stopped");
            std::process::exit(130);
        }
        Err(RunError::Failed(e)) => {
            eprintln!("qolo-bench-chain: {e}");
            std::process::exit(1);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Where a child of a test run finds its arguments.
    const CHILD_ARGS: &str = "QOLO_BENCH_CHAIN_TEST_CHILD";

    /// The children of a test run are this test binary, running this test alone: as a child
    /// (its arguments in the environment) it plays its role and exits; otherwise it passes.
    #[test]
    fn child_entry() {
        if let Ok(args) = std::env::var(CHILD_ARGS) {
            let argv = std::iter::once("qolo-bench-chain".to_string())
                .chain(args.split('\u{1f}').map(str::to_string));
            let cli = parse(argv);
            let code = cli.role.map(|role| child(&cli, role)).unwrap_or(2);
            std::process::exit(code);
        }
    }

    fn test_launcher() -> Launcher {
        Launcher {
            exe: std::env::current_exe().unwrap(),
            prefix: [
                "tests::child_entry",
                "--exact",
                "--nocapture",
                "--test-threads=1",
                "--quiet",
            ]
            .map(String::from)
            .to_vec(),
            args_env: Some(CHILD_ARGS.into()),
        }
    }

    #[test]
    fn each_transport_carries_a_second_at_400_hz_end_to_end() {
        for transport in [
            Transport::Iceoryx2,
            Transport::Iceoryx2Ppoll,
            Transport::Iceoryx2Futex,
            Transport::Iceoryx2Semaphore,
            Transport::Uds,
        ] {
            let cfg = RunConfig {
                transport,
                rate_hz: 400.0,
                channels: 10,
                duration_s: 1.0,
                warmup_s: 0.2,
                fifo_priority: 0,
                instance: None,
            };
            let r = match parent::run(&cfg, &test_launcher()) {
                Ok(r) => r,
                Err(e) => panic!("{}: {e:?}", transport.name()),
            };
            let name = transport.name();
            assert_eq!(r.chain, transport.chain());
            // that samples went end to end, and the report is whole; how many cycles fit in
            // the second, which share got through and how fast are the machine's figures
            // (`qolo bench`, BENCHMARKS.md): a stall of the VM moves them
            assert!(r.cycles > 0, "{name}: no cycle measured");
            assert!(
                0 < r.delivered && r.delivered <= r.cycles,
                "{name}: {} of {} delivered",
                r.delivered,
                r.cycles
            );
            let e = &r.end_to_end;
            assert!(0.0 < e.p50_us && e.p50_us <= e.p99_us, "{name}: {e:?}");
            assert_eq!(r.hops.len(), 3);
            assert_eq!(r.processes.len(), 4);
            assert!(r.processes.iter().all(|p| p.peak_rss_kib > 0));
        }
        // nothing of the runs' instances is left
        let me = format!("iox2_bchain-{}-", std::process::id());
        let left: Vec<String> = std::fs::read_dir("/dev/shm")
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with(&me))
            .collect();
        assert!(left.is_empty(), "left in /dev/shm: {left:?}");
    }

    #[test]
    fn message_sizes_are_the_contracts() {
        use chain::wire;
        assert_eq!(
            wire::torso_bytes(10),
            std::mem::size_of::<qolo_msg::TorsoSample>()
        );
        assert_eq!(wire::words(10), [264 / 8, 88 / 8, 72 / 8]);
        assert_eq!(wire::torso_bytes(32), 728);
        assert_eq!(wire::torso_bytes(64), 1400);
    }

    #[test]
    fn bad_arguments_are_refused() {
        let cli = |args: &[&str]| {
            Cli::try_parse_from(
                ["qolo-bench-chain", "--transport", "uds"]
                    .iter()
                    .chain(args),
            )
            .unwrap()
            .validate()
        };
        assert!(cli(&[]).is_ok());
        assert!(cli(&["--rate-hz", "9"]).is_err());
        assert!(cli(&["--rate-hz", "2001"]).is_err());
        assert!(cli(&["--rate-hz", "NaN"]).is_err());
        assert!(cli(&["--channels", "16"]).is_err());
        assert!(cli(&["--duration-s", "0"]).is_err());
        assert!(cli(&["--duration-s", "3601"]).is_err());
        assert!(cli(&["--fifo-priority", "100"]).is_err());
        assert!(cli(&["--instance", "a_b"]).is_err());
        let e = Cli::try_parse_from(["qolo-bench-chain", "--transport", "tcp"]).unwrap_err();
        let line = one_line(&e.to_string());
        assert!(!line.contains('\n') && line.contains("tcp"), "{line}");
    }
}
