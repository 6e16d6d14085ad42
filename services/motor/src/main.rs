//! `qolo-motor`: wheel loop on the CAN bus. Wakes on every drive command; without one it keeps
//! the bus cycle going at the control period and its own watchdog ramps the wheels to zero.

// Heartbeats carry the allocation count: the steady loop must make none.
qolo_mesh::count_allocations!();

use clap::Parser;
use qolo_config::Backend;
use qolo_mesh::{
    now_ns, run_loop, CommonArgs, Cycle, HeartbeatTx, LoopStats, Mesh, NodeLoop, Pacer, Pub, Sub,
};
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
    let (bus, interface): (Box<dyn CanBus>, &str) = match cfg.motor.backend {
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
    let candump = match &candump_path {
        Some(p) => Some(Candump::new(
            std::fs::File::create(p)
                .map_err(|e| format!("--candump {}: cannot create: {e}", p.display()))?,
            interface,
        )),
        None => None,
    };
    let period = cfg.mesh.period_ns();
    let mut node = MotorNode {
        bus,
        candump,
        drive_rx: mesh.sealed_subscriber::<DriveCommand>(4, true, &key)?,
        wheels_tx: mesh.sealed_publisher::<WheelState>(&key)?,
        driver: Driver::new(cfg.motor.clone()),
        cmd: None,
        period,
        pacer: Pacer::new(period, now_ns()),
        waiting: false,
        refused: (0, 0),
        measured_origin: 0,
        bus_error: None,
        last_flush: now_ns(),
        refused_logged: (0, 0),
        refused_logged_at: 0,
        drives_up: false,
        leave_limit_ns: (qolo_motor::motion::leave_limit_s(&cfg.motor) * 1e9) as u64,
    };
    let mut heartbeat = HeartbeatTx::new(&mesh, cfg.mesh.heartbeat_hz)?;
    tracing::info!(profile = ?cfg.motor.profile, "motor running");
    Ok(run_loop(&mut node, &mut heartbeat, &|| mesh.running())?)
}

/// The wheel loop between the drive command and the bus.
struct MotorNode {
    bus: Box<dyn CanBus>,
    candump: Option<Candump<std::fs::File>>,
    drive_rx: Sub<DriveCommand>,
    wheels_tx: Pub<WheelState>,
    driver: Driver,
    /// The newest command the supervisor sealed.
    cmd: Option<DriveCommand>,
    period: u64,
    pacer: Pacer,
    /// This cycle was started by a command (not a fill-in).
    waiting: bool,
    /// Commands refused so far: (forged, played back).
    refused: (u32, u32),
    /// The torso sample whose latency was last recorded.
    measured_origin: u64,
    /// The last bus error said (each is said once until another comes).
    bus_error: Option<BusError>,
    last_flush: u64,
    refused_logged: (u32, u32),
    refused_logged_at: u64,
    /// Both drives have answered in their configured state: the heartbeat says "starting"
    /// until then (the sim starts a scenario's clock on it, `qolo health` shows it).
    drives_up: bool,
    leave_limit_ns: u64,
}

impl NodeLoop for MotorNode {
    type Error = qolo_mesh::MeshError;

    fn wait(&mut self, running: &dyn Fn() -> bool) {
        let now = now_ns();
        let fresh = self.driver.command_fresh(self.cmd.as_ref(), now);
        // With a live supervisor, its command paces the loop; it sends one at least every
        // period and a half (its own fill-in), so ours waits a quarter period longer: a fill-in
        // timer of the same length would race the supervisor's and add a cycle, and one of
        // two periods would leave a gap the drives count. Without a supervisor, the loop runs
        // at the period on its own.
        let idle = if fresh {
            self.period * 7 / 4
        } else {
            self.period
        };
        let mut deadline = self.pacer.idle_deadline_ns(idle);
        // and at the latest when the command in hand goes stale: the watchdog's ramp starts
        // then, not a fill-in later.
        if let Some(at) = self
            .driver
            .command_stale_at_ns(self.cmd.as_ref())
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
            let wake = self.pacer.wake_ns(deadline, waiting);
            self.drive_rx.wait_until(wake);
            if let Some(rx) = self.drive_rx.latest() {
                if rx.restarted {
                    tracing::warn!("drive command publisher restarted");
                }
                urgent |= self.cmd.is_none_or(|c| {
                    c.mode != rx.msg.mode || c.brake_release != rx.msg.brake_release
                });
                self.cmd = Some(rx.msg);
                waiting = true;
            }
            if self.pacer.due(now_ns(), deadline, waiting, urgent) || !running() {
                break;
            }
        }
        self.waiting = waiting;
        self.refused = self.drive_rx.refused();
        self.say_refused(now);
    }

    /// `start` after receiving: the command in hand is then never from the future.
    fn cycle(&mut self, start: u64, stats: &mut LoopStats) -> Result<Cycle, Self::Error> {
        let wall = self.candump.as_ref().map(|_| wall_ns()).unwrap_or(0);
        self.receive(start, wall);
        let (frames, mut state) = self.driver.step(self.cmd.as_ref(), start);
        // `frames` borrows the driver: its reports are read after the sends below.
        state.refused_commands = self.refused.0.saturating_add(self.refused.1);
        let mut results = [const { Ok::<(), BusError>(()) }; 12];
        for (f, r) in frames.iter().zip(results.iter_mut()) {
            *r = self.bus.send(f);
            if let (Some(d), Ok(())) = (self.candump.as_mut(), &r) {
                d.sent(wall, f);
            }
        }
        let n = frames.len();
        for r in results.iter().take(n) {
            if let Err(e) = r {
                if self.bus_error.as_ref() != Some(e) {
                    tracing::warn!("send: {e}");
                    self.bus_error = Some(e.clone());
                }
            }
            self.driver.sent(r);
        }
        while let Some(report) = self.driver.take_report() {
            tracing::error!("{report}");
        }
        let sent = now_ns();
        self.drives_up = self.drives_up
            || state
                .wheel
                .iter()
                .all(|w| !w.stale && w.drive_state != qolo_msg::DriveState::Unknown as u8);
        // A failed publish ends the loop, not the process: the wheels are still brought to
        // rest and the drives disabled by the exit.
        self.wheels_tx.publish_quiet(state, sent)?;
        if let Some(c) = self
            .cmd
            .filter(|c| c.header.origin_ns != 0 && c.header.origin_ns != self.measured_origin)
        {
            // once per torso sample: a supervisor stopping on stale input repeats the old origin
            stats
                .latency
                .record(sent.saturating_sub(c.header.origin_ns));
            self.measured_origin = c.header.origin_ns;
        }
        if start > self.pacer.last_ns() + 2 * self.period {
            stats.deadline_misses += 1;
        }
        self.pacer.started(start, self.waiting);
        if let Some(d) = self.candump.as_mut() {
            if start.saturating_sub(self.last_flush) > 200_000_000 {
                self.last_flush = start;
                if let Some(e) = d.flush() {
                    tracing::error!("candump trace stopped: {e}");
                }
            }
        }
        Ok(Cycle::Ran)
    }

    fn state(&self) -> NodeState {
        if self.drives_up {
            NodeState::Running
        } else {
            NodeState::Starting
        }
    }

    /// However the loop ended: the wheels to rest, the drives disabled.
    fn exit(&mut self, _: Option<&Self::Error>) {
        leave(
            &mut self.driver,
            self.bus.as_mut(),
            self.candump.as_mut(),
            self.period,
            self.leave_limit_ns,
        );
        if let Some(e) = self.candump.as_mut().and_then(|d| d.flush()) {
            tracing::error!("candump trace incomplete: {e}");
        }
        tracing::info!("motor stopped");
    }
}

impl MotorNode {
    /// A bounded drain of the bus: a flooded bus cannot starve the cycle.
    fn receive(&mut self, start: u64, wall: u64) {
        for _ in 0..256 {
            match self.bus.try_recv() {
                Ok(Some(rx)) => {
                    if let Some(d) = self.candump.as_mut() {
                        d.record(wall, &rx);
                    }
                    self.driver.receive(&rx, start);
                }
                Ok(None) => break,
                Err(e) => {
                    if self.bus_error.as_ref() != Some(&e) {
                        tracing::warn!("receive: {e}");
                        self.bus_error = Some(e);
                    }
                    break;
                }
            }
        }
    }

    /// Says, at most once a second, how many commands were refused since last said.
    fn say_refused(&mut self, now: u64) {
        let (forged, replayed) = self.refused;
        if (forged, replayed) != self.refused_logged
            && now.saturating_sub(self.refused_logged_at) >= 1_000_000_000
        {
            tracing::warn!(
                forged = forged.saturating_sub(self.refused_logged.0),
                replayed = replayed.saturating_sub(self.refused_logged.1),
                "refused drive commands not sealed by the supervisor (or played back): another \
                 process publishes on {}; none of them moved a wheel",
                <DriveCommand as qolo_msg::Topic>::SERVICE
            );
            self.refused_logged = (forged, replayed);
            self.refused_logged_at = now;
        }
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
