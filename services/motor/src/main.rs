//! `qolo-motor`: wheel loop on the CAN bus. Wakes on every drive command; without one it keeps
//! the bus cycle going at the control period and its own watchdog ramps the wheels to zero.

// Heartbeats carry the allocation count: the steady loop must make none.
qolo_mesh::count_allocations!();

use clap::Parser;
use qolo_config::Backend;
use qolo_mesh::{now_ns, CommonArgs, HeartbeatTx, LoopStats, Mesh, Pacer, Pub, Sub};
use qolo_motor::{BusError, CanBus, CanFrame, Driver, Received};
use qolo_msg::{
    node, CanToDrives, CanToMaster, DriveCommand, Header, NodeState, SimCanFrame, WheelState,
};
use qolo_wheelbus::candump::Candump;
use qolo_wheelbus::socketcan_bus::SocketCanBus;
use std::process::ExitCode;
use std::time::Duration;

#[derive(Parser)]
#[command(
    version,
    about = "Qolo motor driver: kinematics, limits, watchdog and CAN"
)]
struct Cli {
    #[command(flatten)]
    common: CommonArgs,
    /// Write every frame sent and received to FILE in candump log format (overrides the
    /// config key motor.candump).
    #[arg(long, value_name = "FILE")]
    candump: Option<std::path::PathBuf>,
}

/// The sim bus: frames over `qolo/sim/can/*` to the simulated drives.
struct SimBus {
    tx: Pub<CanToDrives>,
    rx: Sub<CanToMaster>,
}

impl CanBus for SimBus {
    fn send(&mut self, f: &CanFrame) -> Result<(), BusError> {
        let msg = CanToDrives(SimCanFrame {
            header: Header::default(),
            id: f.id,
            extended: f.extended,
            len: f.len,
            data: f.data,
        });
        self.tx
            .publish_quiet(msg, now_ns())
            .map(|_| ())
            .map_err(|e| BusError::Other(e.to_string()))
    }

    fn try_recv(&mut self) -> Result<Option<Received>, BusError> {
        let mut out = None;
        // one frame per call; the subscriber keeps the rest queued in order
        self.rx.drain_one(|m: &CanToMaster| {
            out = Some(Received::Frame(CanFrame {
                id: m.0.id,
                extended: m.0.extended,
                len: m.0.len.min(8),
                data: m.0.data,
            }))
        });
        Ok(out)
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let candump = cli.candump.clone();
    qolo_mesh::service_main("qolo-motor", node::MOTOR, &cli.common, |cfg, instance| {
        run(cfg, instance, candump.as_deref())
    })
}

/// Wall-clock time for the trace [ns since the epoch].
fn wall_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

fn run(
    cfg: &qolo_config::Config,
    instance: &str,
    candump_path: Option<&std::path::Path>,
) -> Result<(), Box<dyn std::error::Error>> {
    // Only commands sealed by the supervisor move a wheel; without the key, none would.
    let key = qolo_mesh::load_command_key()?;
    let mesh = Mesh::join(node::MOTOR, instance, &cfg.mesh)?;
    let (mut bus, interface): (Box<dyn CanBus>, &str) = match cfg.motor.backend {
        Backend::Sim => (
            Box::new(SimBus {
                tx: mesh.publisher::<CanToDrives>()?,
                rx: mesh.subscriber::<CanToMaster>(256, false)?,
            }),
            "sim",
        ),
        Backend::Hardware => (
            Box::new(SocketCanBus::open(&cfg.motor.interface)?),
            cfg.motor.interface.as_str(),
        ),
    };
    let candump_path = candump_path
        .map(std::path::Path::to_path_buf)
        .or_else(|| (!cfg.motor.candump.is_empty()).then(|| cfg.motor.candump.clone().into()));
    let mut candump = match &candump_path {
        Some(p) => Some(Candump::new(
            std::fs::File::create(p)
                .map_err(|e| format!("--candump {}: cannot create: {e}", p.display()))?,
            interface,
        )),
        None => None,
    };
    let mut drive_rx = mesh.sealed_subscriber::<DriveCommand>(4, true, &key)?;
    let mut wheels_tx = mesh.sealed_publisher::<WheelState>(&key)?;
    let mut heartbeat = HeartbeatTx::new(&mesh, cfg.mesh.heartbeat_hz)?;
    let mut driver = Driver::new(cfg.motor.clone());
    let mut stats = LoopStats::default();
    let mut cmd: Option<DriveCommand> = None;
    let period = cfg.mesh.period_ns();
    let mut pacer = Pacer::new(period, now_ns());
    let mut measured_origin = 0;
    let mut bus_error: Option<BusError> = None;
    let mut last_flush = now_ns();
    let mut refused_logged = (0u32, 0u32);
    let mut refused_logged_at = 0u64;
    let mut failure = None;
    // The heartbeat says "starting" until both drives have answered in their configured
    // state: the sim starts a scenario's clock on it, `qolo health` shows it.
    let mut drives_up = false;
    tracing::info!(profile = ?cfg.motor.profile, "motor running");
    while mesh.running() {
        let now = now_ns();
        let fresh = driver.command_fresh(cmd.as_ref(), now);
        // With a live supervisor, its command paces the loop; it sends one at least every
        // period and a half (its own fill-in), so ours waits a quarter period longer: a fill-in
        // timer of the same length would race the supervisor's and add a cycle, and one of
        // two periods would leave a gap the drives count. Without a supervisor, the loop runs
        // at the period on its own.
        let mut deadline = pacer.idle_deadline_ns(if fresh { period * 7 / 4 } else { period });
        // and at the latest when the command in hand goes stale: the watchdog's ramp starts
        // then, not a fill-in later.
        if let Some(at) = driver
            .command_stale_at_ns(cmd.as_ref())
            .filter(|at| *at > now)
        {
            deadline = deadline.min(at);
        }
        // Every queued command passes the gate; the newest the supervisor sealed is the one.
        // Only such a command (or our own deadline) starts a cycle: a rogue's notifications
        // wake us, but do not pace the wheel bus. A command within half a period of a fill-in
        // waits for the next slot (the bus stays at the control rate, see `Pacer`), unless it
        // changes the mode or the brakes: a stop goes out at once.
        let (mut waiting, mut urgent) = (false, false);
        loop {
            let wake = pacer.wake_ns(deadline, waiting);
            drive_rx.wait_until(wake);
            if let Some(rx) = drive_rx.latest() {
                if rx.restarted {
                    tracing::warn!("drive command publisher restarted");
                }
                urgent |= cmd.is_none_or(|c| {
                    c.mode != rx.msg.mode || c.brake_release != rx.msg.brake_release
                });
                cmd = Some(rx.msg);
                waiting = true;
            }
            if pacer.due(now_ns(), deadline, waiting, urgent) || !mesh.running() {
                break;
            }
        }
        let (forged, replayed) = drive_rx.refused();
        if (forged, replayed) != refused_logged
            && now.saturating_sub(refused_logged_at) >= 1_000_000_000
        {
            tracing::warn!(
                forged = forged.saturating_sub(refused_logged.0),
                replayed = replayed.saturating_sub(refused_logged.1),
                "refused drive commands not sealed by the supervisor (or played back): another \
                 process publishes on {}; none of them moved a wheel",
                <DriveCommand as qolo_msg::Topic>::SERVICE
            );
            refused_logged = (forged, replayed);
            refused_logged_at = now;
        }
        // `now` after receiving: the command in hand is then never from the future.
        let start = now_ns();
        let wall = candump.as_ref().map(|_| wall_ns()).unwrap_or(0);
        // A bounded drain: a flooded bus cannot starve the cycle.
        for _ in 0..256 {
            match bus.try_recv() {
                Ok(Some(rx)) => {
                    if let Some(d) = candump.as_mut() {
                        d.record(wall, &rx);
                    }
                    driver.receive(&rx, start);
                }
                Ok(None) => break,
                Err(e) => {
                    if bus_error.as_ref() != Some(&e) {
                        tracing::warn!("receive: {e}");
                        bus_error = Some(e);
                    }
                    break;
                }
            }
        }
        let (frames, mut state) = driver.step(cmd.as_ref(), start);
        // `frames` borrows the driver: its reports are read after the sends below.
        state.refused_commands = forged.saturating_add(replayed);
        let mut results = [const { Ok::<(), BusError>(()) }; 12];
        for (f, r) in frames.iter().zip(results.iter_mut()) {
            *r = bus.send(f);
            if let (Some(d), Ok(())) = (candump.as_mut(), &r) {
                d.sent(wall, f);
            }
        }
        let n = frames.len();
        for r in results.iter().take(n) {
            if let Err(e) = r {
                if bus_error.as_ref() != Some(e) {
                    tracing::warn!("send: {e}");
                    bus_error = Some(e.clone());
                }
            }
            driver.sent(r);
        }
        while let Some(report) = driver.take_report() {
            tracing::error!("{report}");
        }
        let sent = now_ns();
        drives_up = drives_up
            || state
                .wheel
                .iter()
                .all(|w| !w.stale && w.drive_state != qolo_msg::DriveState::Unknown as u8);
        // A failed publish ends the loop, not the process: the wheels are still brought to
        // rest and the drives disabled below.
        if let Err(e) = wheels_tx.publish_quiet(state, sent) {
            failure = Some(e);
            break;
        }
        if let Some(c) =
            cmd.filter(|c| c.header.origin_ns != 0 && c.header.origin_ns != measured_origin)
        {
            // once per torso sample: a supervisor stopping on stale input repeats the old origin
            stats
                .latency
                .record(sent.saturating_sub(c.header.origin_ns));
            measured_origin = c.header.origin_ns;
        }
        if start > pacer.last_ns() + 2 * period {
            stats.deadline_misses += 1;
        }
        pacer.started(start, waiting);
        stats.cycle(now_ns().saturating_sub(start));
        if let Some(d) = candump.as_mut() {
            if start.saturating_sub(last_flush) > 200_000_000 {
                last_flush = start;
                if let Some(e) = d.flush() {
                    tracing::error!("candump trace stopped: {e}");
                }
            }
        }
        let state = if drives_up {
            NodeState::Running
        } else {
            NodeState::Starting
        };
        heartbeat.maybe_send(now_ns(), state, &mut stats);
    }
    let limit_ns = (qolo_motor::motion::leave_limit_s(&cfg.motor) * 1e9) as u64;
    leave(
        &mut driver,
        bus.as_mut(),
        candump.as_mut(),
        period,
        limit_ns,
    );
    if let Some(e) = candump.as_mut().and_then(|d| d.flush()) {
        tracing::error!("candump trace incomplete: {e}");
    }
    tracing::info!("motor stopped");
    match failure {
        Some(e) => Err(e.into()),
        None => Ok(()),
    }
}

/// Leaving: the wheels ramp to zero in real time with the drives enabled, then the drives are
/// disabled and let go of, so that none waits for its own timeout to stop.
fn leave<W: std::io::Write>(
    driver: &mut Driver,
    bus: &mut dyn CanBus,
    mut candump: Option<&mut Candump<W>>,
    period: u64,
    limit_ns: u64,
) {
    let start = now_ns();
    let mut next = start;
    loop {
        let now = now_ns();
        let wall = candump.as_ref().map(|_| wall_ns()).unwrap_or(0);
        for _ in 0..256 {
            match bus.try_recv() {
                Ok(Some(rx)) => {
                    if let Some(d) = candump.as_deref_mut() {
                        d.record(wall, &rx);
                    }
                    driver.receive(&rx, now);
                }
                _ => break,
            }
        }
        let (frames, done) = driver.shutdown_step(now);
        for f in frames {
            if bus.send(f).is_ok() {
                if let Some(d) = candump.as_deref_mut() {
                    d.sent(wall, f);
                }
            }
        }
        while let Some(report) = driver.take_report() {
            tracing::error!("{report}");
        }
        if done {
            tracing::info!("wheels stopped and drives disabled");
            return;
        }
        if now.saturating_sub(start) > limit_ns {
            tracing::warn!("leaving before the drives confirmed they are disabled: they stop on their own timeout");
            return;
        }
        next += period;
        std::thread::sleep(Duration::from_nanos(next.saturating_sub(now_ns())));
    }
}
