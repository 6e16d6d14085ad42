//! `qolo-bench-inproc`: the floor under `qolo bench`. The four cores of the control chain,
//! chained by plain function calls in one process, with no transport between them, so that
//! what the process split costs (iceoryx2, wake-ups, context switches, the seals every stream
//! carries) shows as the difference to the mesh.
//!
//! Each cycle, on absolute monotonic deadlines ([`qolo_mesh::Tick`]) at `--rate-hz`, the
//! cycle runs what the services run and stamps each stage's output the way their `main.rs`
//! stamp their messages:
//!
//! - sensors: the torso band's voltages go into the emulated ADS1256 board (the sensors'
//!   sim backend), the real driver sweeps it, and [`qolo_sensors::Acquisition`] converts,
//!   calibrates and checks the codes and debounces the switch lines. The torso sample is
//!   stamped before the sweep, as the sensors process does: that stamp is the chain's origin.
//! - intent: [`qolo_intent::Mapper::for_mesh`] maps the pressures; stamped when mapped.
//! - safety: [`qolo_safety::Supervisor`] gates the intent with the switches (standing, lever
//!   locked, brake feedback following its own release) and the motor's wheel feedback of the
//!   cycle before, as the process sees them; the drive command is stamped, then sealed with
//!   the command key (`qolo-auth`), as the supervisor's publisher does.
//! - motor: the command passes the motor's seal check ([`qolo_auth::Gate`]), the drives'
//!   answers of the last cycle are received, [`qolo_motor::Driver::step`] makes the cycle's
//!   CAN frames, and they are handed to the bus: stamped "frames out".
//!
//! Two simulated CiA 402 drives (`sim/cia402-drive`, commissioned as the sim commissions
//! them) answer the frames outside the measured path, so the drives are really configured
//! and enabled by the master and real frames flow. The user leans on the band like the
//! sim's user would: relaxed (in contact, below the activation threshold: neutral intent)
//! for the first second and until the supervisor has armed, then a steady forward lean; if
//! a fault ever latches (a stalled VM can starve the wheel feedback), the user relaxes and
//! presses reset, as a user would.
//!
//! Per cycle: end-to-end = origin to frames out; hops as `qolo-bench-mesh` takes them from
//! the stamps (sensors->intent: origin to intent, intent->safety: intent to drive command,
//! safety->motor: drive command to frames out). Output jitter and gaps from the frames' times;
//! CPU per cycle of this one process ("inproc") over the measured cycles from /proc, drives
//! included (their own share is said on stderr). Prints one JSON `qolo_bench::ChainReport`;
//! progress and the verdict (did the supervisor arm, how many cycles commanded motion) go to
//! stderr, and a run in which nothing moved exits 1 without a report.
//!
//! Only the drive command is sealed by default: the motor acts on nothing else.
//! `--seal-all` seals and checks every control-path stream as the mesh does (torso, switches,
//! intent, wheel state), to tell the seals' share of the split from the transport's.

// As in the services: the count says whether the chain's steady cycle allocates.
qolo_mesh::count_allocations!();

use clap::Parser;
use qolo_auth::{CommandKey, Gate, Sealed};
use qolo_bench::{cost, jitter, snapshot, ChainReport, Percentiles, ProcSnapshot};
use qolo_cia402_drive::{Drive, PowerState, WheelModel};
use qolo_config::{CalibrationConfig, CanProfile, Config, SensorsConfig};
use qolo_intent::Mapper;
use qolo_mesh::{now_ns, Tick};
use qolo_motor::{CanFrame, Driver, Received};
use qolo_msg::{
    AdcStatus, DriveCommand, DriveMode, SafetyState, TorsoSample, WheelState, CHANNELS,
};
use qolo_safety::{fault_names, inhibit_names, Inputs, Output, Supervisor};
use qolo_sensors::backend::{EmulatedAdc, TorsoAdc};
use qolo_sensors::{Acquisition, Lines};
use qolo_wheelbus::cia402::{self, Message};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

const PROGRAM: &str = "qolo-bench-inproc";

/// The config used when none is named, if it is there (relative to the working directory).
const VM_CONFIG: &str = "deploy/config/vm.toml";

#[derive(Parser, Debug)]
#[command(
    name = PROGRAM,
    about = "The control chain's cores chained by calls in one process: the floor under `qolo bench`"
)]
struct Cli {
    /// Control rate [Hz].
    #[arg(long, default_value_t = 400.0)]
    rate_hz: f64,
    /// Measured time [s], after the warm-up.
    #[arg(long, default_value_t = 10.0)]
    duration_s: f64,
    /// Time before the measurement [s]: the drives are configured, the supervisor arms, the
    /// user starts leaning.
    #[arg(long, default_value_t = 2.0)]
    warmup_s: f64,
    /// Run at this SCHED_FIFO priority (1..99); a refusal is said and the run goes on.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(i32).range(1..=99))]
    fifo_priority: Option<i32>,
    /// Config file (default: deploy/config/vm.toml if present, else the built-in defaults).
    #[arg(long, value_name = "PATH")]
    config: Option<PathBuf>,
    /// Seal and check every control-path stream as the mesh does, not only the drive command.
    #[arg(long)]
    seal_all: bool,
}

/// What one run is asked to do.
#[derive(Debug, Clone)]
struct Settings {
    rate_hz: f64,
    duration_s: f64,
    warmup_s: f64,
    seal_all: bool,
    /// One progress line per second on stderr.
    progress: bool,
}

/// The checks of the command line that clap does not make; one line each.
fn validate(cli: &Cli) -> Result<(), String> {
    if !(cli.rate_hz.is_finite() && cli.rate_hz >= 1.0 && cli.rate_hz <= 10_000.0) {
        return Err(format!(
            "--rate-hz must be within [1, 10000] Hz, got {}",
            cli.rate_hz
        ));
    }
    if !(cli.duration_s.is_finite() && cli.duration_s > 0.0 && cli.duration_s <= 3600.0) {
        return Err(format!(
            "--duration-s must be above 0 and at most 3600 s, got {}",
            cli.duration_s
        ));
    }
    if !(cli.warmup_s.is_finite() && cli.warmup_s >= 0.0 && cli.warmup_s <= 600.0) {
        return Err(format!(
            "--warmup-s must be within [0, 600] s, got {}",
            cli.warmup_s
        ));
    }
    Ok(())
}

/// The config: the named file, else deploy/config/vm.toml if present, else the defaults.
/// Says which on stderr.
fn load_config(path: Option<&Path>, rate_hz: f64) -> Result<(Config, String), String> {
    let (mut cfg, from) = match path {
        Some(p) => (qolo_mesh::load_config(Some(p))?, p.display().to_string()),
        None if Path::new(VM_CONFIG).exists() => (
            qolo_mesh::load_config(Some(Path::new(VM_CONFIG)))?,
            VM_CONFIG.to_string(),
        ),
        None => (
            qolo_mesh::config::with_user_calibration(Config::default())?,
            "built-in defaults".to_string(),
        ),
    };
    if cfg.motor.profile != CanProfile::Cia402 {
        return Err(format!(
            "config {from}: motor.profile must be cia402: the in-process drives are CiA 402 \
             (sim/cia402-drive)"
        ));
    }
    cfg.mesh.rate_hz = rate_hz;
    Ok((cfg, from))
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            use clap::error::ErrorKind;
            if matches!(e.kind(), ErrorKind::DisplayHelp | ErrorKind::DisplayVersion) {
                use std::io::Write;
                // a closed stdout (piped into head) is no error
                let _ = write!(std::io::stdout(), "{e}");
                return ExitCode::SUCCESS;
            }
            let text = e.to_string();
            let line = text.lines().next().unwrap_or("bad arguments");
            eprintln!(
                "{PROGRAM}: {} (see --help)",
                line.trim_start_matches("error: ")
            );
            return ExitCode::from(2);
        }
    };
    if let Err(e) = validate(&cli) {
        eprintln!("{PROGRAM}: {e}");
        return ExitCode::from(2);
    }
    let (cfg, from) = match load_config(cli.config.as_deref(), cli.rate_hz) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("{PROGRAM}: {e}");
            return ExitCode::from(2);
        }
    };
    eprintln!("{PROGRAM}: config {from}");
    let fifo_priority = match cli.fifo_priority {
        Some(n) => set_fifo(n),
        None => 0,
    };
    let settings = Settings {
        rate_hz: cli.rate_hz,
        duration_s: cli.duration_s,
        warmup_s: cli.warmup_s,
        seal_all: cli.seal_all,
        progress: true,
    };
    let run = match run(&settings, &cfg) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("{PROGRAM}: {e}");
            return ExitCode::FAILURE;
        }
    };
    for line in run.verdict.lines() {
        eprintln!("{PROGRAM}: {line}");
    }
    if let Err(e) = run.verdict.moved() {
        eprintln!("{PROGRAM}: {e}: no report (a floor where nothing moves would be a lie)");
        return ExitCode::FAILURE;
    }
    let report = ChainReport {
        fifo_priority,
        ..run.report
    };
    match serde_json::to_string(&report) {
        Ok(json) => {
            use std::io::Write;
            match writeln!(std::io::stdout(), "{json}") {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("{PROGRAM}: writing the report: {e}");
                    ExitCode::FAILURE
                }
            }
        }
        Err(e) => {
            eprintln!("{PROGRAM}: report: {e}");
            ExitCode::FAILURE
        }
    }
}

/// SCHED_FIFO at `priority` for this process (its only thread), through the services' own
/// real-time set-up (`qolo_mesh::realtime`, as for a node of the chain, without memory
/// locking or CPU pinning). Returns the priority granted, 0 if refused (and says why).
fn set_fifo(priority: i32) -> i32 {
    let rt = qolo_config::RealtimeConfig {
        required: false,
        lock_memory: false,
        cpus: Vec::new(),
        sensors_priority: priority,
        ..qolo_config::RealtimeConfig::default()
    };
    for line in qolo_mesh::realtime::apply(qolo_msg::node::SENSORS, &rt) {
        eprintln!("{PROGRAM}: refused: {line}");
    }
    let (policy, granted) = qolo_mesh::realtime::current();
    if policy == libc::SCHED_FIFO && granted == priority {
        eprintln!("{PROGRAM}: scheduling: SCHED_FIFO priority {granted}");
        granted
    } else {
        eprintln!("{PROGRAM}: scheduling: normal (SCHED_FIFO {priority} refused)");
        0
    }
}

/// What a mesh publisher does to a message before it sends it: the next seq, its epoch and
/// the stamp (origin kept), then the seal if it seals. No transport.
struct Stamper {
    seq: u64,
    epoch: u64,
    seal: Option<CommandKey>,
}

impl Stamper {
    fn new(salt: u64, seal: Option<&CommandKey>) -> Stamper {
        // splitmix64 over the clock, the pid and the stream: distinct per run and per stream
        let mut x = now_ns() ^ (u64::from(std::process::id()) << 32) ^ salt;
        x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        Stamper {
            seq: 0,
            epoch: (x ^ (x >> 31)).max(1),
            seal: seal.cloned(),
        }
    }

    fn publish<T: Sealed>(&mut self, msg: &mut T, stamp_ns: u64) {
        self.seq += 1;
        let h = msg.header_mut();
        h.seq = self.seq;
        h.epoch = self.epoch;
        h.stamp_ns = stamp_ns;
        if let Some(key) = &self.seal {
            key.seal(msg);
        }
    }
}

/// A consumer's seal check (a sealed subscriber's gate), or none: admits everything.
struct Check(Option<Gate>);

impl Check {
    fn admit<T: Sealed>(&mut self, msg: &T) -> bool {
        self.0.as_mut().is_none_or(|g| g.admit(msg).is_ok())
    }

    fn refused(&self) -> u32 {
        self.0
            .as_ref()
            .map_or(0, |g| g.refused().0.saturating_add(g.refused().1))
    }
}

/// Calibrated pressure per channel of a relaxed user: in contact with the band (at or above
/// `safety.contact_pressure`) but below the activation threshold, so the intent is neutral.
const RELAXED: [f64; CHANNELS] = [
    0.0, 200.0, 200.0, 200.0, 200.0, 200.0, 200.0, 200.0, 200.0, 0.0,
];

/// A steady forward lean: the centre cells pressed, symmetric about the middle of the bar
/// (centre of pressure 0: the forward region).
const LEAN: [f64; CHANNELS] = [
    0.0, 200.0, 200.0, 800.0, 1500.0, 1500.0, 800.0, 200.0, 200.0, 0.0,
];

/// Voltage noise on each cell [mV], peak: a band is never still, and a code repeated for
/// `sensors.frozen_after_samples` samples would (rightly) read as a frozen channel.
const NOISE_MV: f64 = 2.0;

/// The plant's side of the hardware: the torso band's voltages, and two CiA 402 drives on
/// the bus. Not part of the measured chain.
struct Plant {
    drives: [Drive; 2],
    rng: u64,
    last_step_ns: Option<u64>,
    period_s: f64,
}

impl Plant {
    fn new(cfg: &Config) -> Plant {
        let drive = |node: u8| {
            let mut d = Drive::new(node, WheelModel::QOLO).with_master_node(cfg.motor.master_node);
            qolo_sim::drive::commission(&mut d, &cfg.sim);
            d
        };
        Plant {
            drives: [drive(cfg.motor.node_left), drive(cfg.motor.node_right)],
            rng: 0x2545_F491_4F6C_DD1D,
            last_step_ns: None,
            period_s: 1.0 / cfg.mesh.rate_hz,
        }
    }

    /// Uniform in [-1, 1] (xorshift64).
    fn noise(&mut self) -> f64 {
        self.rng ^= self.rng << 13;
        self.rng ^= self.rng >> 7;
        self.rng ^= self.rng << 17;
        (self.rng >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    }

    /// The cells' voltages [mV] for the calibrated `pressure`: the calibration run backwards,
    /// plus noise, kept inside what the acquisition reads as a healthy channel.
    fn band_mv(
        &mut self,
        pressure: &[f64; CHANNELS],
        cal: &CalibrationConfig,
        s: &SensorsConfig,
    ) -> [f64; CHANNELS] {
        let mut mv = [0.0; CHANNELS];
        for (i, out) in mv.iter_mut().enumerate() {
            let zero = cal.zero_mv.get(i).copied().unwrap_or(1000.0);
            let gain = cal.gain.get(i).copied().unwrap_or(0.0);
            let p = pressure.get(i).copied().unwrap_or(0.0);
            let u = if gain > 0.0 { zero + p / gain } else { zero };
            let lo = s.open_circuit_below_mv + 2.0 * NOISE_MV;
            let hi = s.rail_above_mv - 2.0 * NOISE_MV;
            *out = u.clamp(lo, hi.max(lo)) + NOISE_MV * self.noise();
        }
        mv
    }

    /// The drives hear `frames` at `now_ns`, run one step, and queue their answers in `rx`
    /// for the motor's next cycle (on the real bus they arrive while the motor sleeps).
    fn bus(
        &mut self,
        frames: &[CanFrame],
        now_ns: u64,
        brake_engaged: bool,
        rx: &mut Vec<CanFrame>,
    ) {
        for f in frames {
            for d in &mut self.drives {
                d.on_frame(f, now_ns, rx);
            }
        }
        let dt_s = match self.last_step_ns {
            Some(t) => (now_ns.saturating_sub(t) as f64 * 1e-9).min(0.05),
            None => self.period_s,
        };
        self.last_step_ns = Some(now_ns);
        for d in &mut self.drives {
            d.step(dt_s, now_ns, brake_engaged, rx);
        }
    }
}

/// What the run saw of the chain doing its job.
#[derive(Debug, Clone, Default)]
struct Verdict {
    /// When the supervisor first armed [s since start].
    armed_at_s: Option<f64>,
    /// When the user first leant [s since start].
    lean_at_s: Option<f64>,
    /// When both drives were first operation enabled [s since start].
    drives_enabled_at_s: Option<f64>,
    /// Arming again after the first time (after a stop and a reset).
    rearmed: u64,
    /// Measured cycles.
    cycles: u64,
    /// Measured cycles in which the supervisor was armed.
    armed_cycles: u64,
    /// Measured cycles whose drive command was a non-zero speed in drive mode.
    motion_cycles: u64,
    /// Measured cycles whose CAN frames carried a non-zero target velocity to the drives.
    moving_target_cycles: u64,
    /// Top wheel speed the drives reported [m/s].
    max_wheel_mps: f64,
    /// The drives' own wheel speeds at the end [m/s].
    final_wheel_mps: [f64; 2],
    /// The supervisor's last output.
    last: Option<Output>,
    /// Samples the seal checks refused (none, unless something is wrong).
    refused: u32,
    /// Heap allocations made by the measured cycles' chain.
    allocations: u64,
    /// Deadlines missed by more than a period in the measured cycles.
    deadline_misses: u64,
    /// Time the simulated drives took per measured cycle [us] (inside the CPU figure).
    drives_us_per_cycle: f64,
    /// Reports of the motor driver (a drive that refused its configuration...).
    motor_reports: Vec<String>,
}

impl Verdict {
    /// The motion check: armed, and the wheels commanded to move in the measured cycles.
    fn moved(&self) -> Result<(), String> {
        if self.armed_at_s.is_none() {
            return Err("the supervisor never armed".into());
        }
        if self.motion_cycles == 0 || self.moving_target_cycles == 0 {
            return Err(format!(
                "no measured cycle commanded motion ({} drive commands, {} CAN targets non-zero)",
                self.motion_cycles, self.moving_target_cycles
            ));
        }
        Ok(())
    }

    /// What to say on stderr.
    fn lines(&self) -> Vec<String> {
        let at = |t: Option<f64>| t.map_or("never".to_string(), |t| format!("at {t:.2} s"));
        let mut v = vec![
            format!(
                "drives operation enabled {}, supervisor armed {}, user leaning {}{}",
                at(self.drives_enabled_at_s),
                at(self.armed_at_s),
                at(self.lean_at_s),
                if self.rearmed > 0 {
                    format!(", re-armed {} time(s) after a stop", self.rearmed)
                } else {
                    String::new()
                }
            ),
            format!(
                "motion: {} of {} measured cycles carried a non-zero drive command, {} sent a \
                 non-zero target to the drives; armed in {}; wheels up to {:.3} m/s, at the end \
                 {:.3}/{:.3} m/s",
                self.motion_cycles,
                self.cycles,
                self.moving_target_cycles,
                self.armed_cycles,
                self.max_wheel_mps,
                self.final_wheel_mps[0],
                self.final_wheel_mps[1]
            ),
            format!(
                "measured cycles: {} heap allocations in the chain, {} deadline(s) missed by \
                 more than a period, {} sample(s) refused by a seal check; the simulated drives \
                 took {:.1} us per cycle of the CPU figure",
                self.allocations, self.deadline_misses, self.refused, self.drives_us_per_cycle
            ),
        ];
        if let Some(o) = &self.last {
            v.push(format!(
                "supervisor at the end: {:?}, inhibit [{}], faults active [{}] latched [{}]",
                o.state,
                inhibit_names(o.inhibit).collect::<Vec<_>>().join(", "),
                fault_names(o.active_faults).collect::<Vec<_>>().join(", "),
                fault_names(o.latched_faults).collect::<Vec<_>>().join(", "),
            ));
        }
        v.extend(self.motor_reports.iter().map(|r| format!("motor: {r}")));
        v
    }
}

/// One run's result.
struct Run {
    report: ChainReport,
    verdict: Verdict,
}

/// The chain for `settings` with `cfg`, warm-up then measurement.
fn run(settings: &Settings, cfg: &Config) -> Result<Run, String> {
    let period_ns = (1e9 / settings.rate_hz).round() as u64;
    let mut chain = Chain::new(settings, cfg)?;
    let mut plant = Plant::new(cfg);

    let expected = (settings.duration_s * settings.rate_hz).ceil() as usize + 64;
    let mut e2e: Vec<u64> = Vec::with_capacity(expected);
    let mut hops: [Vec<u64>; 3] = std::array::from_fn(|_| Vec::with_capacity(expected));
    let mut out_ns: Vec<u64> = Vec::with_capacity(expected);
    let mut v = Verdict::default();
    let mut cycles = 0u64;
    let mut drives_ns = 0u64;
    let mut before: Option<(ProcSnapshot, u64, u64)> = None;
    let mut last_out: Option<Output> = None;
    let mut was_armed = false;
    let pid = std::process::id();

    let t0 = now_ns();
    let warm_end = t0 + (settings.warmup_s * 1e9) as u64;
    let end = warm_end + (settings.duration_s * 1e9) as u64;
    let mut next_progress = t0 + 1_000_000_000;
    let mut tick = Tick::new(period_ns);
    loop {
        let deadline = tick.wait();
        if deadline >= end {
            break;
        }
        let measuring = deadline >= warm_end;
        if measuring && before.is_none() {
            let s = snapshot(pid).ok_or("cannot read /proc/self")?;
            before = Some((s, now_ns(), tick.misses()));
        }
        let since_s = deadline.saturating_sub(t0) as f64 * 1e-9;

        let (band, lines) = user(
            &mut plant,
            cfg,
            last_out.as_ref(),
            since_s,
            deadline,
            &mut v,
        );
        let c = chain.cycle(&band, &lines, &mut v);
        let (out, sent) = (c.out, c.sent);
        // the drives answer, off the measured path
        let d0 = now_ns();
        plant.bus(&chain.bus_tx, sent, !out.brake_release, &mut chain.bus_rx);
        let drives_took = now_ns().saturating_sub(d0);

        // what the cycle did
        v.saw(&out, &plant, since_s, was_armed);
        was_armed = out.state == SafetyState::Armed;
        if measuring {
            cycles += 1;
            drives_ns += drives_took;
            v.allocations += c.allocations;
            // the sample reached the wheels: its origin rode the command into the frames
            if c.intent_stamp != 0 && c.origin_of_frames == c.origin && !chain.bus_tx.is_empty() {
                e2e.push(sent.saturating_sub(c.origin));
                let [h1, h2, h3] = &mut hops;
                h1.push(c.intent_stamp.saturating_sub(c.origin));
                h2.push(c.drive_stamp.saturating_sub(c.intent_stamp));
                h3.push(sent.saturating_sub(c.drive_stamp));
            }
            if !chain.bus_tx.is_empty() {
                out_ns.push(sent);
            }
            v.measured(&out, &chain.bus_tx, &plant);
        }
        last_out = Some(out);

        if settings.progress && deadline >= next_progress {
            next_progress += 1_000_000_000;
            eprintln!(
                "{PROGRAM}: {since_s:4.1} s {} {:?}, command {:.3} m/s, wheels {:.3}/{:.3} m/s",
                if measuring { "measuring" } else { "warm-up  " },
                out.state,
                out.v_mps,
                plant.drives[0].speed_mps(),
                plant.drives[1].speed_mps(),
            );
        }
    }
    let after = snapshot(pid).ok_or("cannot read /proc/self")?;
    let (before, measure_start, misses_before) =
        before.ok_or("the run ended before the measurement began")?;
    let measured_s = now_ns().saturating_sub(measure_start) as f64 * 1e-9;

    v.cycles = cycles;
    v.deadline_misses = tick.misses().saturating_sub(misses_before);
    v.drives_us_per_cycle = drives_ns as f64 / 1e3 / cycles.max(1) as f64;
    v.final_wheel_mps = [plant.drives[0].speed_mps(), plant.drives[1].speed_mps()];
    v.last = last_out;
    v.refused = chain.refused();

    let mut report = chain_report(settings, measured_s, cycles, e2e, hops, &out_ns, period_ns);
    report.processes = vec![cost("inproc", before, after, cycles)];
    let report = report.total();
    Ok(Run { report, verdict: v })
}

/// The user, on what the supervisor did last cycle: relaxed for the first second and until
/// armed, then leaning; after a stop with a latched fault, relaxed, pressing reset now and
/// then. Returns the band's voltages and the switch lines.
fn user(
    plant: &mut Plant,
    cfg: &Config,
    last_out: Option<&Output>,
    since_s: f64,
    deadline: u64,
    v: &mut Verdict,
) -> ([f64; CHANNELS], Lines) {
    let state = last_out.map_or(SafetyState::Inhibited, |o| o.state);
    let lean = since_s >= 1.0 && state == SafetyState::Armed;
    if lean && v.lean_at_s.is_none() {
        v.lean_at_s = Some(since_s);
    }
    let latched = last_out.is_some_and(|o| o.latched_faults != 0);
    let reset =
        latched && state == SafetyState::Inhibited && (deadline / 100_000_000).is_multiple_of(2);
    let band = plant.band_mv(
        if lean { &LEAN } else { &RELAXED },
        &cfg.calibration,
        &cfg.sensors,
    );
    let lines = Lines {
        lever_locked: true,
        standing: true,
        sitting: false,
        reset,
        emergency: false,
        // the brake follows the supervisor's release line
        brake_engaged: !last_out.is_some_and(|o| o.brake_release),
    };
    (band, lines)
}

impl Verdict {
    /// When the supervisor armed (again) and when the drives were first enabled.
    fn saw(&mut self, out: &Output, plant: &Plant, since_s: f64, was_armed: bool) {
        if out.state == SafetyState::Armed {
            if self.armed_at_s.is_none() {
                self.armed_at_s = Some(since_s);
            } else if !was_armed {
                self.rearmed += 1;
            }
        }
        if self.drives_enabled_at_s.is_none()
            && plant
                .drives
                .iter()
                .all(|d| d.state() == PowerState::OperationEnabled)
        {
            self.drives_enabled_at_s = Some(since_s);
        }
    }

    /// What a measured cycle commanded: armed, motion, a moving target on the bus, the
    /// wheels' speed.
    fn measured(&mut self, out: &Output, bus_tx: &[CanFrame], plant: &Plant) {
        if out.state == SafetyState::Armed {
            self.armed_cycles += 1;
        }
        if out.mode == DriveMode::Drive && (out.v_mps != 0.0 || out.omega_radps != 0.0) {
            self.motion_cycles += 1;
        }
        if bus_tx.iter().any(
            |f| matches!(cia402::decode(f), Some(Message::Rpdo1 { target, .. }) if target != 0),
        ) {
            self.moving_target_cycles += 1;
        }
        for d in &plant.drives {
            self.max_wheel_mps = self.max_wheel_mps.max(d.speed_mps().abs());
        }
    }
}

/// The figures of the measured cycles.
fn chain_report(
    settings: &Settings,
    measured_s: f64,
    cycles: u64,
    mut e2e: Vec<u64>,
    mut hops: [Vec<u64>; 3],
    out_ns: &[u64],
    period_ns: u64,
) -> ChainReport {
    let (output_jitter, gaps) = jitter(out_ns, period_ns);
    let [h1, h2, h3] = &mut hops;
    ChainReport {
        chain: "inproc".into(),
        rate_hz: settings.rate_hz,
        channels: CHANNELS,
        fifo_priority: 0,
        duration_s: measured_s,
        cycles,
        delivered: e2e.len() as u64,
        end_to_end: Percentiles::of(&mut e2e),
        hops: vec![
            ("sensors->intent".into(), Percentiles::of(h1)),
            ("intent->safety".into(), Percentiles::of(h2)),
            ("safety->motor".into(), Percentiles::of(h3)),
        ],
        output_jitter,
        gaps_over_two_periods: gaps,
        ..ChainReport::default()
    }
}

/// The four cores and their seals, chained by calls; the bus both ways.
struct Chain {
    // sensors (sim backend): the emulated board read through the real driver
    adc: EmulatedAdc,
    acq: Acquisition,
    torso_tx: Stamper,
    switches_tx: Stamper,
    // intent
    torso_rx: Check,
    mapper: Mapper,
    intent_tx: Stamper,
    // safety
    intent_rx: Check,
    switches_rx: Check,
    wheels_rx: Check,
    sup: Supervisor,
    inputs: Inputs,
    drive_tx: Stamper,
    // motor
    drive_rx: Check,
    driver: Driver,
    wheels_tx: Stamper,
    cmd: Option<DriveCommand>,
    wheels: Option<WheelState>,
    bus_tx: Vec<CanFrame>,
    bus_rx: Vec<CanFrame>,
}

/// What one cycle of the chain did, with its stamps [ns].
struct Stamps {
    out: Output,
    /// The torso sample's stamp: the chain's origin.
    origin: u64,
    /// 0 if the sample was not mapped.
    intent_stamp: u64,
    drive_stamp: u64,
    /// The frames handed to the bus.
    sent: u64,
    /// The origin the wheel state (and so the frames) carried.
    origin_of_frames: u64,
    allocations: u64,
}

impl Chain {
    fn new(settings: &Settings, cfg: &Config) -> Result<Chain, String> {
        let key = qolo_mesh::generate_command_key()?;
        let all = settings.seal_all.then_some(&key);
        let gate = |on: bool| Check(on.then(|| Gate::new(key.clone())));
        let timeout_us = (cfg.sensors.adc_timeout_ms * 1e3) as u32;
        Ok(Chain {
            adc: EmulatedAdc::new(&cfg.sensors.adc, timeout_us)?,
            acq: Acquisition::new(cfg.sensors.clone(), cfg.calibration.clone()),
            torso_tx: Stamper::new(1, all),
            switches_tx: Stamper::new(2, all),
            torso_rx: gate(settings.seal_all),
            mapper: Mapper::for_mesh(cfg),
            intent_tx: Stamper::new(3, all),
            intent_rx: gate(settings.seal_all),
            switches_rx: gate(settings.seal_all),
            wheels_rx: gate(settings.seal_all),
            sup: Supervisor::new(cfg.safety.clone()),
            inputs: Inputs::default(),
            drive_tx: Stamper::new(4, Some(&key)),
            drive_rx: gate(true),
            driver: Driver::new(cfg.motor.clone()),
            wheels_tx: Stamper::new(5, all),
            cmd: None,
            wheels: None,
            bus_tx: Vec::with_capacity(64),
            bus_rx: Vec::with_capacity(256),
        })
    }

    /// Samples the seal checks refused.
    fn refused(&self) -> u32 {
        [
            &self.torso_rx,
            &self.intent_rx,
            &self.switches_rx,
            &self.wheels_rx,
            &self.drive_rx,
        ]
        .iter()
        .map(|c| c.refused())
        .sum()
    }

    /// One cycle from the band's voltages and the lines to the frames on the bus (the
    /// answers of the last cycle received first).
    fn cycle(&mut self, band: &[f64; CHANNELS], lines: &Lines, v: &mut Verdict) -> Stamps {
        let allocations_before = qolo_mesh::alloc::allocations();

        // sensors: stamped when woken, before the sweep (as the sensors process does)
        let origin = now_ns();
        self.adc.set_inputs_mv(band);
        let mut torso = match self.adc.sweep() {
            Ok(codes) => self.acq.torso(&codes),
            Err(_) => TorsoSample {
                adc_status: AdcStatus::Timeout as u8,
                ..TorsoSample::default()
            },
        };
        self.torso_tx.publish(&mut torso, origin);
        let mut switches = self.acq.switches(lines, origin);
        self.switches_tx.publish(&mut switches, origin);

        // intent
        let mut intent_stamp = 0;
        if self.torso_rx.admit(&torso) {
            let m = self
                .mapper
                .step(&torso.pressure, torso.valid_mask, torso.header.stamp_ns);
            let mut intent = m.intent(torso.header.stamp_ns);
            intent_stamp = now_ns();
            self.intent_tx.publish(&mut intent, intent_stamp);
            if self.intent_rx.admit(&intent) {
                self.inputs.intent = Some(intent);
            }
        }

        // safety: the switches of this cycle, the wheel feedback of the last
        if self.switches_rx.admit(&switches) {
            self.inputs.switches = Some(switches);
        }
        if let Some(w) = self.wheels.take() {
            if self.wheels_rx.admit(&w) {
                self.inputs.wheels = Some(w);
            }
        }
        let out = self.sup.step(&self.inputs, now_ns());
        let mut drive = out.drive_command();
        let drive_stamp = now_ns();
        self.drive_tx.publish(&mut drive, drive_stamp);

        // motor: only a command with the supervisor's seal moves a wheel
        if self.drive_rx.admit(&drive) {
            self.cmd = Some(drive);
        }
        let start = now_ns();
        for f in &self.bus_rx {
            self.driver.receive(&Received::Frame(*f), start);
        }
        self.bus_rx.clear();
        let (frames, mut state) = self.driver.step(self.cmd.as_ref(), start);
        self.bus_tx.clear();
        self.bus_tx.extend_from_slice(frames);
        for _ in 0..self.bus_tx.len() {
            self.driver.sent(&Ok(()));
        }
        state.refused_commands = self.drive_rx.refused();
        let sent = now_ns();
        let allocations = qolo_mesh::alloc::allocations().saturating_sub(allocations_before);
        self.wheels_tx.publish(&mut state, sent);
        self.wheels = Some(state);
        while let Some(r) = self.driver.take_report() {
            if v.motor_reports.len() < 8 {
                v.motor_reports.push(r);
            }
        }
        Stamps {
            out,
            origin,
            intent_stamp,
            drive_stamp,
            sent,
            origin_of_frames: self.wheels.map_or(0, |w| w.header.origin_ns),
            allocations,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vm_config() -> Config {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/config/vm.toml");
        load_config(Some(&path), 400.0).unwrap().0
    }

    /// Both runs in one test, one after the other: the CPU figure sums the live threads of
    /// the process, so a test thread ending during another's measurement would take its
    /// time away from it.
    #[test]
    fn a_short_run_arms_commands_motion_and_stays_under_a_millisecond() {
        let s = Settings {
            rate_hz: 400.0,
            duration_s: 2.0,
            warmup_s: 2.0,
            seal_all: false,
            progress: false,
        };
        let r = run(&s, &vm_config()).unwrap();
        let v = &r.verdict;
        v.moved()
            .unwrap_or_else(|e| panic!("{e}: {:#?}", v.lines()));
        assert!(v.armed_at_s.is_some_and(|t| t < 2.0), "{:?}", v.lines());
        // the drives really turn, at what the lean asks (about 0.36 m/s)
        assert!(v.max_wheel_mps > 0.1, "{:?}", v.lines());
        assert_eq!(v.refused, 0);
        assert_eq!(v.last.map(|o| o.latched_faults), Some(0), "{:?}", v.lines());
        let rep = &r.report;
        assert_eq!(rep.chain, "inproc");
        assert_eq!(rep.channels, CHANNELS);
        assert!(rep.cycles >= 700, "{} cycles in 2 s at 400 Hz", rep.cycles);
        assert!(
            rep.delivered + 2 >= rep.cycles,
            "{} of {} delivered",
            rep.delivered,
            rep.cycles
        );
        assert_eq!(rep.hops.len(), 3);
        assert!(
            rep.end_to_end.p50_us > 0.0 && rep.end_to_end.p50_us < 1000.0,
            "{:?}",
            rep.end_to_end
        );
        // the hops tile the end-to-end span: their medians add up to about its median
        let sum: f64 = rep.hops.iter().map(|(_, p)| p.p50_us).sum();
        assert!(
            sum > 0.5 * rep.end_to_end.p50_us && sum < 1.5 * rep.end_to_end.p50_us,
            "{rep:?}"
        );
        assert_eq!(rep.processes.len(), 1);
        assert_eq!(rep.processes[0].name, "inproc");
        // at least the chain's own work, and far below a whole period
        let cpu = rep.cpu_us_per_cycle_total;
        assert!(cpu > 0.5 * rep.end_to_end.p50_us && cpu < 2500.0, "{rep:?}");

        // sealing every stream as the mesh does refuses nothing and still moves
        let r = run(
            &Settings {
                duration_s: 1.0,
                seal_all: true,
                ..s
            },
            &vm_config(),
        )
        .unwrap();
        r.verdict
            .moved()
            .unwrap_or_else(|e| panic!("{e}: {:#?}", r.verdict.lines()));
        assert_eq!(r.verdict.refused, 0);
    }

    #[test]
    fn bad_arguments_are_refused() {
        let parse = |a: &[&str]| {
            Cli::try_parse_from(std::iter::once(PROGRAM).chain(a.iter().copied()))
                .map_err(|e| e.to_string())
                .and_then(|c| validate(&c))
        };
        assert!(parse(&[]).is_ok());
        assert!(parse(&["--rate-hz", "0"]).is_err());
        assert!(parse(&["--rate-hz", "NaN"]).is_err());
        assert!(parse(&["--duration-s", "-1"]).is_err());
        assert!(parse(&["--warmup-s", "x"]).is_err());
        assert!(parse(&["--fifo-priority", "100"]).is_err());
        assert!(parse(&["--fifo-priority", "10", "--seal-all"]).is_ok());
        assert!(parse(&["--bogus"]).is_err());
    }
}
