//! `qolo-safety`: the only process allowed to command motion. Wakes on every intent; without
//! one it wakes when the last intent goes stale, so a silent upstream is caught within a period.

// Heartbeats carry the allocation count: the steady loop must make none.
qolo_mesh::count_allocations!();

use clap::Parser;
use linux_embedded_hal::gpio_cdev;
use qolo_config::Backend;
use qolo_mesh::{
    now_ns, run_loop, CommonArgs, Cycle, HeartbeatTx, LoopStats, Mesh, MeshError, NodeLoop, Pacer,
    Pub, Sub,
};
use qolo_msg::{node, DriveCommand, Header, Intent, SafetyStatus, SimBrake, Switches, WheelState};
use qolo_safety::brake::ReleaseLine;
use qolo_safety::store::{Keeper, Plan, Record};
use qolo_safety::{fault_names, inhibit_names, Inputs, Supervisor};
use std::fmt;
use std::process::ExitCode;

#[derive(Parser)]
#[command(version, about = "Qolo safety supervisor: gates every drive command")]
struct Cli {
    #[command(flatten)]
    common: CommonArgs,
}

/// The brake-release output line.
enum BrakeLine {
    /// The plant's brake line over `qolo/sim/brake`.
    Sim(Box<Pub<SimBrake>>),
    /// The board's release line: a rising edge per cycle while released (`qolo_safety::brake`).
    Gpio(CdevRelease),
}

/// Why the brake-release line could not be set.
#[derive(Debug)]
enum BrakeError {
    /// The plant's brake line (sim backend): its publish failed.
    Sim(MeshError),
    /// The GPIO release line: what the line said.
    Gpio(ReleaseLineError),
}

impl fmt::Display for BrakeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BrakeError::Sim(e) => write!(f, "{e}"),
            BrakeError::Gpio(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for BrakeError {}

impl BrakeLine {
    fn set(&mut self, release: bool, now: u64) -> Result<(), BrakeError> {
        match self {
            BrakeLine::Sim(p) => p
                .publish_quiet(
                    SimBrake {
                        release,
                        ..SimBrake::default()
                    },
                    now,
                )
                .map(|_| ())
                .map_err(BrakeError::Sim),
            BrakeLine::Gpio(line) => {
                qolo_safety::brake::drive(line, release).map_err(BrakeError::Gpio)
            }
        }
    }
}

/// What ended the supervisor's loop before it was asked to stop. Each is returned only after
/// the safe exit ran (brakes engaged, a disabled drive command).
#[derive(Debug)]
enum LoopError {
    /// The drive command could not be published.
    Drive(MeshError),
    /// The brake-release line could not be set: never assume the brakes are released.
    Brake(BrakeError),
    /// The safety status could not be published.
    Status(MeshError),
}

impl fmt::Display for LoopError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LoopError::Drive(e) | LoopError::Status(e) => write!(f, "{e}"),
            LoopError::Brake(e) => write!(
                f,
                "brake release line: {e}; drives disabled, supervisor stopping"
            ),
        }
    }
}

impl std::error::Error for LoopError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            LoopError::Drive(e) | LoopError::Status(e) => Some(e),
            LoopError::Brake(e) => Some(e),
        }
    }
}

/// The release output on the GPIO character device, requested low (brakes engaged). When the
/// process ends, however it ends, the kernel frees the line and the edges stop.
struct CdevRelease(gpio_cdev::LineHandle);

impl CdevRelease {
    fn open(cfg: &qolo_config::BrakeLineConfig) -> Result<CdevRelease, String> {
        let what = format!(
            "safety.brake_line: {} line {}",
            cfg.gpiochip, cfg.release_line
        );
        let mut chip = gpio_cdev::Chip::new(&cfg.gpiochip).map_err(|e| {
            format!(
                "{what}: {e}: is the board's GPIO driver loaded, and may the qolo group use it?"
            )
        })?;
        let handle = chip
            .get_line(cfg.release_line)
            .and_then(|l| l.request(gpio_cdev::LineRequestFlags::OUTPUT, 0, "qolo-brake-release"))
            .map_err(|e| {
                format!(
                    "{what}: {e}: check the offset with gpioinfo and that nothing else holds it"
                )
            })?;
        Ok(CdevRelease(handle))
    }
}

/// Setting the GPIO release line failed.
#[derive(Debug)]
struct ReleaseLineError(gpio_cdev::Error);

impl fmt::Display for ReleaseLineError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "setting the release line: {}", self.0)
    }
}

impl ReleaseLine for CdevRelease {
    type Error = ReleaseLineError;
    fn set_level(&mut self, high: bool) -> Result<(), ReleaseLineError> {
        self.0.set_value(u8::from(high)).map_err(ReleaseLineError)
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    qolo_mesh::service_main("qolo-safety", node::SAFETY, &cli.common, run)
}

fn run(cfg: &qolo_config::Config, instance: &str) -> Result<(), Box<dyn std::error::Error>> {
    // Without the key no command of ours would move anything, and no input of ours could
    // be told from a rogue's: say so and stop.
    let key = qolo_mesh::load_command_key()?;
    let mesh = Mesh::join(node::SAFETY, instance, &cfg.mesh)?;
    let brake = match cfg.safety.brake {
        Backend::Sim => BrakeLine::Sim(Box::new(mesh.sealed_publisher::<SimBrake>(&key)?)),
        Backend::Hardware => BrakeLine::Gpio(CdevRelease::open(&cfg.safety.brake_line)?),
    };
    // Our commands are sealed with the key: another publisher on the drive command (a rogue,
    // a leftover) moves nothing, and cannot keep us out while a slot is free.
    let drive = mesh
        .sealed_publisher::<DriveCommand>(&key)
        .map_err(|e| format!("cannot command the wheels: {e}"))?;
    // The status admits one publisher: a second supervisor stops here.
    let status = mesh.sealed_publisher::<SafetyStatus>(&key).map_err(|e| {
        format!("cannot publish the safety status: {e} (is another supervisor running?)")
    })?;
    // Only our producers' sealed samples are inputs: a rogue's count as nothing (stale).
    let intent_rx = mesh.sealed_subscriber::<Intent>(4, true, &key)?;
    let switches_rx = mesh.sealed_subscriber::<Switches>(4, false, &key)?;
    let wheels_rx = mesh.sealed_subscriber::<WheelState>(4, false, &key)?;
    let mut heartbeat = HeartbeatTx::new(&mesh, cfg.mesh.heartbeat_hz)?;
    let mut sup = Supervisor::new(cfg.safety.clone());
    // Our memory across restarts: what a previous run of this supervisor latched, and whether
    // it ended engaged (then whatever was in flight is unknown: a fault it never saw among it).
    let store = LatchStore::new(instance);
    let mut inputs = Inputs::default();
    let keeper = match store.read() {
        Ok(None) => Keeper::new(None),
        Ok(Some(rec)) => {
            sup.restore_latched(rec.latched);
            inputs.store.predecessor_engaged = rec.engaged;
            let names: Vec<_> = fault_names(sup.latched_faults()).collect();
            if !names.is_empty() || rec.engaged {
                tracing::warn!(
                    "latch store {}: latched [{}]{}: press reset with neutral intent to clear",
                    store.describe(),
                    names.join(", "),
                    if rec.engaged {
                        "; the supervisor before us ended engaged (supervisor_lost_engaged)"
                    } else {
                        ""
                    }
                );
            }
            Keeper::new(Some(rec))
        }
        Err(e) => {
            // fail closed: unknown is the worst case, and it must become known before anything
            tracing::error!(
                "latch store: {e}: what the supervisor before us left is unknown; motion is \
                 withheld until the store can be written and reset is pressed"
            );
            inputs.store.predecessor_engaged = true;
            inputs.store.not_kept = true;
            Keeper::new(None)
        }
    };
    let period = cfg.mesh.period_ns();
    let mut node = SafetyNode {
        brake,
        drive,
        status,
        intent_rx,
        switches_rx,
        wheels_rx,
        sup,
        store,
        keeper,
        inputs,
        period,
        stale_ns: (cfg.safety.stale_ms * 1e6) as u64,
        pacer: Pacer::new(period, now_ns()),
        waiting: false,
        last_why: (u32::MAX, u32::MAX, u32::MAX),
        last_at_rest: true,
    };
    tracing::info!("safety running, brakes engaged");
    Ok(run_loop(&mut node, &mut heartbeat, &|| mesh.running())?)
}

/// The supervisor between its inputs and the wheels' command and brakes.
struct SafetyNode {
    brake: BrakeLine,
    drive: Pub<DriveCommand>,
    status: Pub<SafetyStatus>,
    intent_rx: Sub<Intent>,
    switches_rx: Sub<Switches>,
    wheels_rx: Sub<WheelState>,
    sup: Supervisor,
    store: LatchStore,
    keeper: Keeper,
    inputs: Inputs,
    period: u64,
    stale_ns: u64,
    pacer: Pacer,
    /// This cycle was woken by an intent (not a fill-in).
    waiting: bool,
    /// The inhibit, active and latched words last logged.
    last_why: (u32, u32, u32),
    /// The last cycle commanded no motion.
    last_at_rest: bool,
}

impl NodeLoop for SafetyNode {
    type Error = LoopError;

    fn wait(&mut self, running: &dyn Fn() -> bool) {
        // Next cycle: on the next intent (but not within half a period of a fill-in: a late
        // intent takes the next slot, see `Pacer`), a period and a half after the last cycle
        // (a fill-in), or the moment the newest intent goes stale, whichever comes first.
        let mut deadline = self.pacer.idle_deadline_ns(self.period * 3 / 2);
        if let Some(i) = self.inputs.intent {
            let stale_at = i.header.stamp_ns + self.stale_ns + 1_000;
            if stale_at > now_ns() {
                deadline = deadline.min(stale_at);
            }
        }
        // Every sample in hand is the newest; a change of state (a flag, a switch, a drive)
        // is judged at once, never held for pacing.
        let (mut waiting, mut urgent) = (false, false);
        loop {
            let wake = self.pacer.wake_ns(deadline, waiting);
            self.intent_rx.wait_until(wake);
            // The core judges seq and epoch itself: a restarted publisher is its business.
            let intent = self.intent_rx.latest().map(|rx| rx.msg);
            waiting |= intent.is_some();
            urgent |= self.inputs.take(
                intent,
                self.switches_rx.latest().map(|rx| rx.msg),
                self.wheels_rx.latest().map(|rx| rx.msg),
            );
            if self.pacer.due(now_ns(), deadline, waiting, urgent) || !running() {
                break;
            }
        }
        self.waiting = waiting;
    }

    /// `start` after receiving: every sample in hand is then at most as new as it.
    fn cycle(&mut self, start: u64, stats: &mut LoopStats) -> Result<Cycle, LoopError> {
        let inputs = &self.inputs;
        let mut out = self.sup.step(inputs, start);
        // what the cycle saw of the store, for the status (a replay's input)
        let mut latch_store = inputs.store.bits();
        // Engaging is recorded before it is acted on: a restart must find it.
        let plan = self.keeper.plan(out.record(), start);
        if let Plan::Before(rec) = plan {
            if !keep(&self.store, &mut self.keeper, rec, start) {
                out = out.withheld();
                self.keeper.withheld();
                latch_store |= qolo_msg::LATCH_STORE_WITHHELD;
            }
        }
        let stamp = now_ns();
        // No error leaves the loop but through the safe exit: it engages the brakes and
        // disables the drives before the error is returned.
        self.drive
            .publish(out.drive_command(), stamp)
            .map_err(LoopError::Drive)?;
        // Never assume the brakes are released: stop the drives and go (the keep-alive stops
        // with us, and the brakes engage on the board's own timer).
        self.brake
            .set(out.brake_release, stamp)
            .map_err(LoopError::Brake)?;
        let inputs = &self.inputs;
        let seq_and_epoch = |h: Option<&Header>| h.map_or((0, 0), |h| (h.seq, h.epoch));
        let seen = [
            seq_and_epoch(inputs.switches.as_ref().map(|m| &m.header)),
            seq_and_epoch(inputs.intent.as_ref().map(|m| &m.header)),
            seq_and_epoch(inputs.wheels.as_ref().map(|m| &m.header)),
        ];
        let status = SafetyStatus {
            header: Header::default(),
            state: out.state as u8,
            posture: out.posture as u8,
            inhibit: out.inhibit,
            active_faults: out.active_faults,
            latched_faults: out.latched_faults,
            cycle_ns: start,
            input_seq: seen.map(|s| s.0),
            input_epoch: seen.map(|s| s.1),
            latch_store,
            ..SafetyStatus::default()
        };
        self.status
            .publish_quiet(status, stamp)
            .map_err(LoopError::Status)?;
        // Anything else after the output went out: a stop never waits for a file.
        if let Plan::After(rec) = plan {
            keep(&self.store, &mut self.keeper, rec, start);
        }
        self.keeper.update_view(&mut self.inputs.store);
        self.say_why(&out, start);
        if out.origin_ns != 0 {
            stats.latency.record(stamp.saturating_sub(out.origin_ns));
        }
        if start > self.pacer.last_ns() + 2 * self.period {
            stats.deadline_misses += 1;
        }
        self.last_at_rest = out.v_mps == 0.0 && out.omega_radps == 0.0;
        self.pacer.started(start, self.waiting);
        Ok(Cycle::Ran)
    }

    /// Last word before exit, however the loop ended: no motion, brakes engaged. The stop
    /// goes first when the brake line is what failed (the brakes then engage on the board's
    /// timer).
    fn exit(&mut self, failure: Option<&LoopError>) {
        if matches!(failure, Some(LoopError::Brake(_))) {
            let _ = self.drive.publish(DriveCommand::default(), now_ns());
        }
        let _ = self.brake.set(false, now_ns());
        let _ = self.drive.publish(DriveCommand::default(), now_ns());
        // Asked to stop at rest: nothing was in flight, the next supervisor need not hold it.
        // A stop cut short (moving) stays recorded as engaged.
        if failure.is_none() && self.last_at_rest {
            let rec = Record {
                latched: self.sup.latched_faults(),
                engaged: false,
            };
            keep(&self.store, &mut self.keeper, rec, now_ns());
        }
        tracing::info!("safety stopped, brakes engaged");
    }
}

impl SafetyNode {
    /// Logs what withholds motion each time it changes, with the inputs' ages.
    fn say_why(&mut self, out: &qolo_safety::Output, start: u64) {
        let why_now = (out.inhibit, out.active_faults, out.latched_faults);
        if why_now == self.last_why {
            return;
        }
        let why: Vec<_> = inhibit_names(out.inhibit).collect();
        let active: Vec<_> = fault_names(out.active_faults).collect();
        let latched: Vec<_> = fault_names(out.latched_faults).collect();
        let age_ms = |stamp: Option<u64>| {
            stamp
                .map(|s| format!("{:.1}", start.saturating_sub(s) as f64 * 1e-6))
                .unwrap_or_else(|| "-".into())
        };
        let inputs = &self.inputs;
        let line = format!(
            "inhibit [{}], faults active [{}] latched [{}] (input ages ms: switches {}, intent {}, wheels {})",
            why.join(", "),
            active.join(", "),
            latched.join(", "),
            age_ms(inputs.switches.map(|s| s.header.stamp_ns)),
            age_ms(inputs.intent.map(|s| s.header.stamp_ns)),
            age_ms(inputs.wheels.map(|s| s.header.stamp_ns)),
        );
        if out.active_faults & !self.last_why.1 != 0 {
            tracing::warn!(state = ?out.state, "{line}");
        } else {
            tracing::info!(state = ?out.state, "{line}");
        }
        self.last_why = why_now;
    }
}

/// The latch store: a file in the instance's private folder (`qolo_mesh::instance`).
struct LatchStore {
    instance: String,
    path: std::path::PathBuf,
}

impl LatchStore {
    fn new(instance: &str) -> LatchStore {
        LatchStore {
            instance: instance.to_string(),
            path: qolo_mesh::latch_file(instance),
        }
    }

    fn describe(&self) -> String {
        self.path.display().to_string()
    }

    /// `Ok(None)`: no store yet (a fresh device). An error: a store we cannot trust.
    fn read(&self) -> Result<Option<Record>, String> {
        qolo_mesh::ensure_instance_dir(&self.instance)?;
        match qolo_mesh::read_private(&self.path) {
            Ok(None) => Ok(None),
            Ok(Some(text)) => Record::parse(&text)
                .map(Some)
                .map_err(|e| format!("{}: {e}", self.describe())),
            Err(e) => Err(format!("{}: {e}", self.describe())),
        }
    }

    fn write(&self, rec: Record) -> Result<(), String> {
        // checked on every write: the folder may have been removed or replaced meanwhile
        qolo_mesh::ensure_instance_dir(&self.instance)?;
        qolo_mesh::write_atomic(&self.path, rec.to_text().as_bytes())
            .map_err(|e| format!("{}: {e}", self.describe()))
    }
}

/// Writes `rec`, tells the keeper, and says why once when the store stops working (and once
/// when it works again). True if it was written.
fn keep(store: &LatchStore, keeper: &mut Keeper, rec: Record, now: u64) -> bool {
    let was_failing = keeper.failing();
    match store.write(rec) {
        Ok(()) => {
            keeper.written(rec, true, now);
            if was_failing {
                tracing::warn!("latch store {} works again", store.describe());
            }
            true
        }
        Err(e) => {
            if keeper.written(rec, false, now) {
                tracing::error!(
                    "cannot keep latched faults: {e}; motion is withheld (latch_not_kept) and \
                     the store is tried again every second"
                );
            }
            false
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_brake_line_failure_says_the_drives_were_disabled() {
        let e = super::LoopError::Brake(super::BrakeError::Sim(qolo_mesh::MeshError(
            "publish qolo/sim/brake: gone".into(),
        )));
        assert_eq!(
            e.to_string(),
            "brake release line: publish qolo/sim/brake: gone; drives disabled, supervisor \
             stopping"
        );
        let e = super::LoopError::Status(qolo_mesh::MeshError("full".into()));
        assert_eq!(e.to_string(), "full");
    }
}
