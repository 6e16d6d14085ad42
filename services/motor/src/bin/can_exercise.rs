//! `qolo-can-exercise`: the motor driver's CAN layer (the `Driver` core on a real SocketCAN
//! interface) run through a fixed plan of drive commands, without the mesh: for the vcan test
//! in User-Mode Linux (tests/uml/), where iceoryx2 does not run. Writes one JSON line per
//! event (drive state changes, bus state changes, plan phases) and flushes each at once, so
//! that a SIGKILL loses nothing.

use clap::Parser;
use qolo_config::{CanProfile, MotorConfig};
use qolo_motor::{CanBus, Driver};
use qolo_msg::{DriveCommand, DriveMode, DriveState, Header};
use qolo_wheelbus::socketcan_bus::SocketCanBus;
use std::io::Write;
use std::process::ExitCode;
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(about = "Run the motor driver's CAN layer on a SocketCAN interface through a fixed plan")]
struct Cli {
    /// SocketCAN interface.
    #[arg(long, default_value = "vcan0")]
    iface: String,
    /// Wheel bus profile: cia402 or yamaha-jw.
    #[arg(long, default_value = "cia402")]
    profile: CanProfile,
    /// The plan: `full` (enable, drive, quick stop, fault reset, drive until killed) or
    /// `cruise` (enable, then drive until killed).
    #[arg(long, default_value = "full")]
    plan: String,
    /// Event log (JSON lines).
    #[arg(long)]
    out: std::path::PathBuf,
    /// File created at the plan's fault time: the simulated drives inject a fault on it.
    #[arg(long)]
    fault_trigger: Option<std::path::PathBuf>,
    /// Consumer heartbeat time written into the drives [ms] (motor.drive_consumer_ms).
    #[arg(long, default_value_t = 50.0)]
    consumer_ms: f64,
}

/// (until [s], mode, v [m/s], phase name)
type Step = (f64, DriveMode, f64, &'static str);

const FULL: &[Step] = &[
    (1.5, DriveMode::Drive, 0.0, "enable"),
    (2.5, DriveMode::Drive, 0.5, "drive"),
    (3.0, DriveMode::QuickStop, 0.0, "quick_stop"),
    (3.5, DriveMode::Disabled, 0.0, "disable"),
    (4.0, DriveMode::Drive, 0.0, "re_enable"),
    (5.0, DriveMode::Drive, 0.0, "fault"),
    (5.5, DriveMode::Disabled, 0.0, "fault_reset"),
    (f64::INFINITY, DriveMode::Drive, 0.3, "cruise"),
];
const CRUISE: &[Step] = &[
    (1.5, DriveMode::Drive, 0.0, "enable"),
    (f64::INFINITY, DriveMode::Drive, 0.3, "cruise"),
];

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(&cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("qolo-can-exercise: {e}");
            ExitCode::from(2)
        }
    }
}

fn run(cli: &Cli) -> Result<(), String> {
    let plan = match cli.plan.as_str() {
        "full" => FULL,
        "cruise" => CRUISE,
        p => return Err(format!("--plan {p:?}: expected full or cruise")),
    };
    let cfg = MotorConfig {
        profile: cli.profile,
        drive_consumer_ms: cli.consumer_ms,
        ..MotorConfig::default()
    };
    let mut bus = SocketCanBus::open(&cli.iface)?;
    let mut out =
        std::fs::File::create(&cli.out).map_err(|e| format!("--out {}: {e}", cli.out.display()))?;
    let mut log = |line: String| {
        let _ = writeln!(out, "{line}");
    };
    let mut driver = Driver::new(cfg);
    let start = Instant::now();
    let period = Duration::from_micros(2500);
    let mut deadline = start;
    let mut last_states = [(u8::MAX, u16::MAX); 2];
    let mut last_bus = 0u8;
    let mut last_phase = "";
    let mut triggered = false;
    let mut sent_ok = 0u64;
    let mut sent_failed = 0u64;
    let mut last_cycle: Option<Instant> = None;
    // Late cycles since `late_since`, and the longest gap among them.
    let mut late = (0u32, Duration::ZERO);
    let mut late_since = start;
    let mut last_wheels_log = start;
    // SIGTERM or ctrl-c: leave as the service does, ramping down and disabling the drives.
    let running = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(true));
    {
        let running = running.clone();
        ctrlc::set_handler(move || running.store(false, std::sync::atomic::Ordering::SeqCst))
            .map_err(|e| format!("cannot handle SIGTERM: {e}"))?;
    }
    while running.load(std::sync::atomic::Ordering::SeqCst) {
        let now = Instant::now();
        let t_s = now.duration_since(start).as_secs_f64();
        // The master's own silences (the scheduler or the VM held it): a drive that times
        // out during one is right to. Summed up once a second: a write per late cycle would
        // make the next one later still (writes to hostfs are slow in the guest).
        if let Some(gap) = last_cycle.map(|l| now.duration_since(l)) {
            if gap > 4 * period {
                late.0 += 1;
                late.1 = late.1.max(gap);
            }
        }
        if late.0 > 0 && now.duration_since(late_since) >= Duration::from_secs(1) {
            log(format!(
                r#"{{"t_s":{t_s:.4},"event":"late","count":{},"gap_ms":{:.2}}}"#,
                late.0,
                late.1.as_secs_f64() * 1e3
            ));
            late = (0, Duration::ZERO);
            late_since = now;
        }
        last_cycle = Some(now);
        let now_ns = now.duration_since(start).as_nanos() as u64 + 1_000_000_000;
        let (mode, v, phase) = plan
            .iter()
            .find(|s| t_s < s.0)
            .map(|s| (s.1, s.2, s.3))
            .unwrap_or((DriveMode::Disabled, 0.0, "end"));
        if phase != last_phase {
            log(format!(
                r#"{{"t_s":{t_s:.4},"event":"phase","phase":"{phase}"}}"#
            ));
            last_phase = phase;
        }
        if phase == "fault" && !triggered {
            if let Some(p) = &cli.fault_trigger {
                let _ = std::fs::write(p, b"left\n");
            }
            triggered = true;
        }
        while let Ok(Some(rx)) = bus.try_recv() {
            driver.receive(&rx, now_ns);
        }
        let cmd = DriveCommand {
            header: Header {
                stamp_ns: now_ns,
                ..Header::default()
            },
            v_mps: v,
            omega_radps: 0.0,
            mode: mode as u8,
            brake_release: true,
            // the driver core behind the gate: this exercise is the supervisor itself
            ..DriveCommand::default()
        };
        let (frames, ws) = driver.step(Some(&cmd), now_ns);
        let frames = frames.to_vec();
        for f in &frames {
            let r = bus.send(f);
            if r.is_ok() {
                sent_ok += 1;
            } else {
                sent_failed += 1;
            }
            driver.sent(&r);
        }
        for (i, w) in ws.wheel.iter().enumerate() {
            if (w.drive_state, w.emcy_code) != last_states[i] {
                let name = format!("{:?}", DriveState::from_u8(w.drive_state));
                log(format!(
                    r#"{{"t_s":{t_s:.4},"event":"drive_state","wheel":{i},"state":"{name}","fault":{},"emcy":{}}}"#,
                    w.fault, w.emcy_code
                ));
                last_states[i] = (w.drive_state, w.emcy_code);
            }
        }
        while let Some(report) = driver.take_report() {
            eprintln!("qolo-can-exercise: {report}");
            log(format!(
                r#"{{"t_s":{t_s:.4},"event":"report","text":{report:?}}}"#
            ));
        }
        if now.duration_since(last_wheels_log) >= Duration::from_millis(250) {
            log(format!(
                r#"{{"t_s":{t_s:.4},"event":"wheels","commanded_mps":[{:.4},{:.4}],"measured_mps":[{:.4},{:.4}]}}"#,
                ws.wheel[0].commanded_mps,
                ws.wheel[1].commanded_mps,
                ws.wheel[0].measured_mps,
                ws.wheel[1].measured_mps
            ));
            last_wheels_log = now;
        }
        if ws.bus_state != last_bus {
            log(format!(
                r#"{{"t_s":{t_s:.4},"event":"bus_state","bus_state":{},"tx_errors":{},"sent_ok":{sent_ok},"sent_failed":{sent_failed}}}"#,
                ws.bus_state, ws.tx_errors
            ));
            last_bus = ws.bus_state;
        }
        pace(&mut deadline, period);
    }
    leave(
        &mut driver,
        &mut bus,
        start,
        &mut deadline,
        period,
        &mut log,
    )
}

/// Leaving as the service does: the wheels ramped down and the drives disabled, confirmed
/// within 4 s.
fn leave(
    driver: &mut Driver,
    bus: &mut SocketCanBus,
    start: Instant,
    deadline: &mut Instant,
    period: Duration,
    log: &mut impl FnMut(String),
) -> Result<(), String> {
    let t_s = start.elapsed().as_secs_f64();
    log(format!(r#"{{"t_s":{t_s:.4},"event":"leaving"}}"#));
    let leave_start = Instant::now();
    loop {
        let now = Instant::now();
        let now_ns = now.duration_since(start).as_nanos() as u64 + 1_000_000_000;
        while let Ok(Some(rx)) = bus.try_recv() {
            driver.receive(&rx, now_ns);
        }
        let (frames, done) = driver.shutdown_step(now_ns);
        for f in frames {
            let _ = bus.send(f);
        }
        let t_s = start.elapsed().as_secs_f64();
        if done {
            log(format!(r#"{{"t_s":{t_s:.4},"event":"left"}}"#));
            return Ok(());
        }
        if now.duration_since(leave_start) > Duration::from_secs(4) {
            log(format!(
                r#"{{"t_s":{t_s:.4},"event":"left","timeout":true}}"#
            ));
            return Err("the drives did not confirm they are disabled within 4 s".into());
        }
        pace(deadline, period);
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
