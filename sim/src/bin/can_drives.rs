//! `qolo-can-drives`: simulated wheel drives on a real SocketCAN interface, without the mesh:
//! the other end of `qolo-can-exercise` in the vcan test (tests/uml/). Steps the drives in
//! real time at 400 Hz and writes what the bus showed them as JSON lines: every SYNC
//! interval, targets, state changes, and how long they took to stop once the master fell
//! silent.
//!
//! CiA 402: one [`Drive`] per `--nodes` entry, at factory defaults but for the RPDO1 deadline
//! (0x1400:5) Qolo's drives are commissioned with (`--timeout-ms`; 0: none, a factory drive).
//! Yamaha JW: the left and right drive (`--nodes` does not apply).

use clap::Parser;
use qolo_cia402_drive::{Drive, PowerState, WheelModel};
use qolo_config::{CanProfile, MotorConfig, SimConfig};
use qolo_sim::drive::{rpdo_deadline_ms, WheelDrive};
use qolo_wheelbus::socketcan_bus::SocketCanBus;
use qolo_wheelbus::{cia402, yamaha_jw, CanBus, CanFrame, Received};
use std::io::Write;
use std::process::ExitCode;
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(about = "Simulated Qolo wheel drives on a SocketCAN interface")]
struct Cli {
    /// SocketCAN interface.
    #[arg(long, default_value = "vcan0")]
    iface: String,
    /// Wheel bus profile: cia402 or yamaha-jw.
    #[arg(long, default_value = "cia402")]
    profile: CanProfile,
    /// Run this long [s].
    #[arg(long, default_value_t = 10.0)]
    duration_s: f64,
    /// Event log (JSON lines).
    #[arg(long)]
    out: std::path::PathBuf,
    /// When this file appears, the first drive (left) faults (once).
    #[arg(long)]
    fault_trigger: Option<std::path::PathBuf>,
    /// CiA 402: while enabled, a drive stops when no RPDO1 came for this long [ms]: its RPDO1
    /// event timer 0x1400:5 (sim.drive_timeout_ms). 0: no deadline, a factory drive.
    #[arg(long, default_value_t = 50.0)]
    timeout_ms: f64,
    /// CiA 402 node ids of the drives, comma-separated (1..=127).
    #[arg(long, value_delimiter = ',', default_value = "1,2", value_parser = clap::value_parser!(u8).range(1..=127))]
    nodes: Vec<u8>,
    /// CiA 402: SDO downloads to INDEX:SUB (e.g. 0x6085:0) are refused with 0x06090030, to
    /// test how a master handles a refused configuration.
    #[arg(long, value_parser = parse_object)]
    abort: Option<(u16, u8)>,
    /// Only this node refuses `--abort` (default: every drive).
    #[arg(long, requires = "abort")]
    abort_node: Option<u8>,
}

/// `INDEX:SUB`, each decimal or 0x-hex.
fn parse_object(s: &str) -> Result<(u16, u8), String> {
    let num = |t: &str| -> Result<u32, String> {
        let t = t.trim();
        match t.strip_prefix("0x").or_else(|| t.strip_prefix("0X")) {
            Some(h) => u32::from_str_radix(h, 16),
            None => t.parse(),
        }
        .map_err(|e| format!("{t:?}: {e}"))
    };
    let (i, sub) = s
        .split_once(':')
        .ok_or_else(|| format!("{s:?}: expected INDEX:SUB, e.g. 0x6085:0"))?;
    let index = u16::try_from(num(i)?).map_err(|_| format!("{i:?}: index over 0xFFFF"))?;
    let sub = u8::try_from(num(sub)?).map_err(|_| format!("{sub:?}: sub-index over 0xFF"))?;
    Ok((index, sub))
}

/// One simulated drive of either profile.
enum Wheel {
    /// A CiA 402 drive.
    Cia402(Box<Drive>),
    /// A Yamaha JW drive (through the plant's wrapper).
    Jw(WheelDrive),
}

impl Wheel {
    fn on_frame(
        &mut self,
        f: &CanFrame,
        now_ns: u64,
        motor: &MotorConfig,
        out: &mut Vec<CanFrame>,
    ) {
        match self {
            Wheel::Cia402(d) => d.on_frame(f, now_ns, out),
            Wheel::Jw(d) => d.on_frame(f, now_ns, motor, out),
        }
    }

    fn step(
        &mut self,
        dt_s: f64,
        now_ns: u64,
        sim: &SimConfig,
        motor: &MotorConfig,
        out: &mut Vec<CanFrame>,
    ) {
        match self {
            Wheel::Cia402(d) => d.step(dt_s, now_ns, false, out),
            Wheel::Jw(d) => d.step(dt_s, now_ns, false, sim, motor, out),
        }
    }

    fn engaged(&self) -> bool {
        match self {
            Wheel::Cia402(d) => d.state() == PowerState::OperationEnabled,
            Wheel::Jw(d) => d.engaged(),
        }
    }

    fn timed_out(&self) -> bool {
        match self {
            Wheel::Cia402(d) => d.timed_out(),
            Wheel::Jw(d) => d.timed_out(),
        }
    }

    fn speed_mps(&self) -> f64 {
        match self {
            Wheel::Cia402(d) => d.speed_mps(),
            Wheel::Jw(d) => d.speed_mps(),
        }
    }

    fn heartbeat_age_ms(&self, now_ns: u64) -> Option<f64> {
        match self {
            Wheel::Cia402(d) => d
                .last_master_heartbeat_ns()
                .map(|t| now_ns.saturating_sub(t) as f64 * 1e-6),
            Wheel::Jw(d) => d.heartbeat_age_ms(now_ns),
        }
    }

    fn inject_fault(&mut self) {
        match self {
            Wheel::Cia402(d) => d.inject_fault(),
            Wheel::Jw(d) => d.inject_fault(),
        }
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(&cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("qolo-can-drives: {e}");
            ExitCode::from(2)
        }
    }
}

fn run(cli: &Cli) -> Result<(), String> {
    let motor = MotorConfig {
        profile: cli.profile,
        ..MotorConfig::default()
    };
    let sim = SimConfig {
        drive_timeout_ms: cli.timeout_ms,
        ..SimConfig::default()
    };
    let mut bus = SocketCanBus::open(&cli.iface)?;
    // SYNC intervals from the kernel's arrival stamps, not from this loop's wake-ups.
    bus.enable_rx_timestamps()?;
    // Buffered: a write per SYNC would cost the slow guest more than the drives themselves.
    let mut out = std::io::BufWriter::with_capacity(
        1 << 20,
        std::fs::File::create(&cli.out).map_err(|e| format!("--out {}: {e}", cli.out.display()))?,
    );
    let mut log = |line: String| {
        let _ = writeln!(out, "{line}");
    };
    let mut drives = make_drives(cli, &motor, &sim);
    // CiA 402 targets are logged per node from the drive's own 0x60FF, whatever the PDO
    // mapping that brought them
    let mut last_target: Vec<Option<i64>> = vec![None; drives.len()];
    let start = Instant::now();
    let period = Duration::from_micros(2500);
    let mut deadline = start;
    let mut last_ns = 0u64;
    let mut last_sync: Option<std::time::SystemTime> = None;
    // The master's heartbeats by kernel arrival time: a long gap here is the master's (or
    // the kernel's), not this loop's.
    let mut last_master_heartbeat: Option<std::time::SystemTime> = None;
    let master_heartbeat_id = 0x700 + u32::from(motor.master_node);
    let mut last_master_ns: Option<u64> = None;
    let mut answers: Vec<CanFrame> = Vec::with_capacity(64);
    let mut faulted = false;
    let mut watch = Watch::new(drives.len());
    let mut last_jw_command = None;
    let mut send_errors = 0u64;
    loop {
        let now = Instant::now();
        let now_ns = now.duration_since(start).as_nanos() as u64 + 1_000_000_000;
        let t_s = now.duration_since(start).as_secs_f64();
        if t_s > cli.duration_s {
            log(format!(
                r#"{{"t_s":{t_s:.4},"event":"end","send_errors":{send_errors}}}"#
            ));
            return out
                .flush()
                .map_err(|e| format!("--out {}: {e}", cli.out.display()));
        }
        answers.clear();
        while let Ok(Some((rx, stamp))) = bus.try_recv_stamped() {
            let Received::Frame(f) = rx else { continue };
            last_master_ns = Some(now_ns);
            if f.id == cia402::SYNC_ID && !f.extended {
                if let (Some(prev), Some(at)) = (last_sync, stamp) {
                    let us = at.duration_since(prev).map(|d| d.as_micros()).unwrap_or(0);
                    log(format!(
                        r#"{{"t_s":{t_s:.4},"event":"sync","interval_us":{us}}}"#
                    ));
                }
                last_sync = stamp.or(last_sync);
            }
            if f.id == master_heartbeat_id && !f.extended {
                if let (Some(prev), Some(at)) = (last_master_heartbeat, stamp) {
                    let ms = at
                        .duration_since(prev)
                        .map(|d| d.as_secs_f64() * 1e3)
                        .unwrap_or(0.0);
                    if ms > 30.0 {
                        log(format!(
                            r#"{{"t_s":{t_s:.4},"event":"heartbeat_gap","arrival_gap_ms":{ms:.2}}}"#
                        ));
                    }
                }
                last_master_heartbeat = stamp.or(last_master_heartbeat);
            }
            if let Some(yamaha_jw::Message::Command { left, right }) = yamaha_jw::decode(&f) {
                // JW: a is the left, b the right command
                let (a, b) = (i64::from(left), i64::from(right));
                if last_jw_command.replace((a, b)) != Some((a, b)) {
                    log(format!(
                        r#"{{"t_s":{t_s:.4},"event":"target","a":{a},"b":{b}}}"#
                    ));
                }
            }
            for (d, last) in drives.iter_mut().zip(last_target.iter_mut()) {
                d.on_frame(&f, now_ns, &motor, &mut answers);
                if let Wheel::Cia402(d) = d {
                    // CiA 402: a is the node, b its target velocity
                    let b = i64::from(d.target_units());
                    let a = d.node();
                    if last.replace(b) != Some(b) {
                        log(format!(
                            r#"{{"t_s":{t_s:.4},"event":"target","a":{a},"b":{b}}}"#
                        ));
                    }
                }
            }
        }
        if !faulted && cli.fault_trigger.as_ref().is_some_and(|p| p.exists()) {
            faulted = true;
            if let Some(d) = drives.first_mut() {
                d.inject_fault();
            }
            log(format!(
                r#"{{"t_s":{t_s:.4},"event":"fault_injected","wheel":0}}"#
            ));
        }
        let dt_s = if last_ns == 0 {
            0.0
        } else {
            (now_ns - last_ns) as f64 * 1e-9
        };
        last_ns = now_ns;
        for (i, d) in drives.iter_mut().enumerate() {
            d.step(dt_s.min(0.01), now_ns, &sim, &motor, &mut answers);
            watch.after_step(i, d, now_ns, t_s, last_master_ns, &mut log);
        }
        for f in &answers {
            if bus.send(f).is_err() {
                send_errors += 1;
            }
        }
        pace(&mut deadline, period);
    }
}

/// The simulated drives of the profile on the configured nodes.
fn make_drives(cli: &Cli, motor: &MotorConfig, sim: &SimConfig) -> Vec<Wheel> {
    match cli.profile {
        CanProfile::Cia402 => cli
            .nodes
            .iter()
            .map(|&node| {
                let mut d = Drive::new(node, WheelModel::QOLO).with_master_node(motor.master_node);
                d.set_tau_s(sim.drive_tau_s);
                d.set_brake_decel_mps2(sim.brake_decel_mps2);
                d.commission_rpdo_deadline_ms(rpdo_deadline_ms(cli.timeout_ms));
                if let Some((index, sub)) = cli.abort {
                    if cli.abort_node.is_none_or(|n| n == node) {
                        d.refuse_download(index, sub);
                    }
                }
                Wheel::Cia402(Box::new(d))
            })
            .collect(),
        CanProfile::YamahaJw => (0..2)
            .map(|i| Wheel::Jw(WheelDrive::new(motor, i)))
            .collect(),
    }
}

/// Sleeps to the next period's deadline; a late loop starts its periods again from now.
fn pace(deadline: &mut Instant, period: Duration) {
    *deadline += period;
    let now = Instant::now();
    if *deadline > now {
        std::thread::sleep(*deadline - now);
    } else {
        *deadline = now;
    }
}

/// What each drive did last cycle, to log its changes once.
struct Watch {
    engaged: Vec<bool>,
    timed_out: Vec<bool>,
    stopped_after_timeout: Vec<bool>,
}

impl Watch {
    fn new(n: usize) -> Watch {
        Watch {
            engaged: vec![false; n],
            timed_out: vec![false; n],
            stopped_after_timeout: vec![false; n],
        }
    }

    /// Logs what changed of drive `i`: engaged or not, its bus timeout, its standstill after it.
    fn after_step(
        &mut self,
        i: usize,
        d: &Wheel,
        now_ns: u64,
        t_s: f64,
        last_master_ns: Option<u64>,
        log: &mut impl FnMut(String),
    ) {
        if d.engaged() != self.engaged[i] {
            self.engaged[i] = d.engaged();
            log(format!(
                r#"{{"t_s":{t_s:.4},"event":"engaged","wheel":{i},"engaged":{},"speed_mps":{:.4}}}"#,
                self.engaged[i],
                d.speed_mps()
            ));
        }
        if d.timed_out() && !self.timed_out[i] {
            let silent_ms = last_master_ns
                .map(|t| (now_ns - t) as f64 * 1e-6)
                .unwrap_or(-1.0);
            let heartbeat_ms = d.heartbeat_age_ms(now_ns).unwrap_or(-1.0);
            log(format!(
                r#"{{"t_s":{t_s:.4},"event":"timed_out","wheel":{i},"master_silent_ms":{silent_ms:.2},"heartbeat_age_ms":{heartbeat_ms:.2},"speed_mps":{:.4}}}"#,
                d.speed_mps()
            ));
            self.stopped_after_timeout[i] = false;
        }
        self.timed_out[i] = d.timed_out();
        if self.timed_out[i] && !self.stopped_after_timeout[i] && d.speed_mps() == 0.0 {
            self.stopped_after_timeout[i] = true;
            let silent_ms = last_master_ns
                .map(|t| (now_ns - t) as f64 * 1e-6)
                .unwrap_or(-1.0);
            log(format!(
                r#"{{"t_s":{t_s:.4},"event":"standstill","wheel":{i},"master_silent_ms":{silent_ms:.2}}}"#
            ));
        }
    }
}
