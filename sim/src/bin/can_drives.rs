//! `qolo-can-drives`: the two simulated wheel drives on a real SocketCAN interface, without
//! the mesh: the other end of `qolo-can-exercise` in the vcan test (tests/uml/). Steps the
//! drives in real time at 400 Hz and writes what the bus showed them as JSON lines: every
//! SYNC interval, targets, state changes, and how long they took to stop once the master
//! fell silent.

use clap::Parser;
use qolo_config::{CanProfile, MotorConfig, SimConfig};
use qolo_sim::drive::WheelDrive;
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
    /// When this file appears, the left drive faults (once).
    #[arg(long)]
    fault_trigger: Option<std::path::PathBuf>,
    /// The drives stop when the master's RPDOs and SYNC are silent this long [ms]
    /// (sim.drive_timeout_ms).
    #[arg(long, default_value_t = 50.0)]
    timeout_ms: f64,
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
    let mut drives = [WheelDrive::new(&motor, 0), WheelDrive::new(&motor, 1)];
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
    let mut engaged = [false; 2];
    let mut timed_out = [false; 2];
    let mut stopped_after_timeout = [false; 2];
    let mut last_targets = std::collections::HashMap::new();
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
            let targets = match (cia402::decode(&f), yamaha_jw::decode(&f)) {
                (Some(cia402::Message::Rpdo1 { node, target, .. }), _) => {
                    Some((i64::from(node), i64::from(target)))
                }
                (_, Some(yamaha_jw::Message::Command { left, right })) => {
                    Some((i64::from(left), i64::from(right)))
                }
                _ => None,
            };
            if let Some((a, b)) = targets {
                // per node (CiA 402: a is the node) or per command (JW: left, right)
                let key = if f.extended { 0 } else { a };
                if last_targets.insert(key, (a, b)) != Some((a, b)) {
                    log(format!(
                        r#"{{"t_s":{t_s:.4},"event":"target","a":{a},"b":{b}}}"#
                    ));
                }
            }
            for d in drives.iter_mut() {
                d.on_frame(&f, now_ns, &motor, &mut answers);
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
            d.step(dt_s.min(0.01), now_ns, false, &sim, &motor, &mut answers);
            if d.engaged() != engaged[i] {
                engaged[i] = d.engaged();
                log(format!(
                    r#"{{"t_s":{t_s:.4},"event":"engaged","wheel":{i},"engaged":{},"speed_mps":{:.4}}}"#,
                    engaged[i],
                    d.speed_mps()
                ));
            }
            if d.timed_out() && !timed_out[i] {
                let silent_ms = last_master_ns
                    .map(|t| (now_ns - t) as f64 * 1e-6)
                    .unwrap_or(-1.0);
                let heartbeat_ms = d.heartbeat_age_ms(now_ns).unwrap_or(-1.0);
                log(format!(
                    r#"{{"t_s":{t_s:.4},"event":"timed_out","wheel":{i},"master_silent_ms":{silent_ms:.2},"heartbeat_age_ms":{heartbeat_ms:.2},"speed_mps":{:.4}}}"#,
                    d.speed_mps()
                ));
                stopped_after_timeout[i] = false;
            }
            timed_out[i] = d.timed_out();
            if timed_out[i] && !stopped_after_timeout[i] && d.speed_mps() == 0.0 {
                stopped_after_timeout[i] = true;
                let silent_ms = last_master_ns
                    .map(|t| (now_ns - t) as f64 * 1e-6)
                    .unwrap_or(-1.0);
                log(format!(
                    r#"{{"t_s":{t_s:.4},"event":"standstill","wheel":{i},"master_silent_ms":{silent_ms:.2}}}"#
                ));
            }
        }
        for f in &answers {
            if bus.send(f).is_err() {
                send_errors += 1;
            }
        }
        deadline += period;
        let now = Instant::now();
        if deadline > now {
            std::thread::sleep(deadline - now);
        } else {
            deadline = now;
        }
    }
}
