//! `qolo-sensors`: reads the torso band and the digital inputs at the control rate. With the
//! sim backend, each sample is what the simulated ADC and GPIO would deliver.

// Heartbeats carry the allocation count: the steady loop must make none.
qolo_mesh::count_allocations!();

use clap::Parser;
use qolo_config::{Backend, SensorsConfig};
use qolo_mesh::{
    now_ns, run_loop, CommonArgs, Cycle, HeartbeatTx, LoopStats, Mesh, MeshError, NodeLoop, Pub,
    Sub, Tick,
};
use qolo_msg::{node, AdcStatus, NodeState, SimAdc, SimGpio, Switches, TorsoSample};
use qolo_sensors::backend::{
    CdevLines, EmulatedAdc, HardwareAdc, HardwareSweepFailed, SwitchLines, TorsoAdc,
};
use qolo_sensors::throttle::{repeats, Throttle, ONCE_PER_S};
use qolo_sensors::{Acquisition, Lines};
use std::process::ExitCode;
use std::time::Duration;

#[derive(Parser)]
#[command(
    version,
    about = "Qolo sensor acquisition: torso pressure and digital inputs"
)]
struct Cli {
    #[command(flatten)]
    common: CommonArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    qolo_mesh::service_main("qolo-sensors", node::SENSORS, &cli.common, run)
}

fn run(cfg: &qolo_config::Config, instance: &str) -> Result<(), Box<dyn std::error::Error>> {
    if cfg.sensors.backend == Backend::Hardware {
        return run_hardware(cfg, instance);
    }
    // Our samples are sealed, so that the supervisor can tell them from a rogue's.
    let key = qolo_mesh::load_command_key()?;
    let mesh = Mesh::join(node::SENSORS, instance, &cfg.mesh)?;
    let timeout = Duration::from_nanos((cfg.sensors.adc_timeout_ms * 1e6) as u64);
    let mut node = SimSensors {
        adc: mesh.subscriber::<SimAdc>(4, true)?,
        gpio: mesh.subscriber::<SimGpio>(4, false)?,
        torso_tx: mesh.sealed_publisher::<TorsoSample>(&key)?,
        switches_tx: mesh.sealed_publisher::<Switches>(&key)?,
        acq: Acquisition::new(cfg.sensors.clone(), cfg.calibration.clone()),
        lines: None,
        // The sim's voltages reach the codes through the real driver and an emulated chip.
        emulated: EmulatedAdc::new(&cfg.sensors.adc, timeout.as_micros() as u32)?,
        timeout,
        adc_silent: false,
        sweep_errors: Throttle::new(ONCE_PER_S),
        last_conversion_ns: now_ns(),
    };
    let mut heartbeat = HeartbeatTx::new(&mesh, cfg.mesh.heartbeat_hz)?;
    tracing::info!("sensors running (sim backend)");
    Ok(run_loop(&mut node, &mut heartbeat, &|| mesh.running())?)
}

/// The sim backend: paced by the plant's ADC samples, as the board's data-ready paces us.
struct SimSensors {
    adc: Sub<SimAdc>,
    gpio: Sub<SimGpio>,
    torso_tx: Pub<TorsoSample>,
    switches_tx: Pub<Switches>,
    acq: Acquisition,
    lines: Option<Lines>,
    emulated: EmulatedAdc,
    timeout: Duration,
    adc_silent: bool,
    sweep_errors: Throttle,
    last_conversion_ns: u64,
}

/// A sample with every channel invalid: what a silent or failing ADC gives.
fn adc_timeout() -> TorsoSample {
    TorsoSample {
        adc_status: AdcStatus::Timeout as u8,
        ..TorsoSample::default()
    }
}

impl NodeLoop for SimSensors {
    type Error = MeshError;

    fn wait(&mut self, _: &dyn Fn() -> bool) {
        // The ADC's data-ready paces us: here, the plant's sample event.
        self.adc.wait(self.timeout);
    }

    fn cycle(&mut self, now: u64, _: &mut LoopStats) -> Result<Cycle, MeshError> {
        if let Some(g) = self.gpio.latest() {
            let g = g.msg;
            self.lines = Some(Lines {
                lever_locked: g.lever_locked,
                standing: g.standing,
                sitting: g.sitting,
                reset: g.reset,
                emergency: g.emergency,
                brake_engaged: g.brake_engaged,
            });
        }
        // A wake without a new sample (its event came with an earlier one) is not a timeout:
        // only the age of the last conversion is.
        let sample = self.adc.latest();
        let timeout_ns = self.timeout.as_nanos() as u64;
        if sample.is_none() && now.saturating_sub(self.last_conversion_ns) < timeout_ns {
            return Ok(Cycle::Idle);
        }
        let Some(rx) = sample else {
            // Data-ready timed out: say so with every channel invalid; publish no switches
            // from lines we can no longer vouch for.
            if !self.adc_silent {
                tracing::warn!("ADC silent for {:?}", self.timeout);
                self.adc_silent = true;
            }
            self.torso_tx.publish(adc_timeout(), now)?;
            return Ok(Cycle::Idle);
        };
        self.last_conversion_ns = now;
        if self.adc_silent {
            tracing::info!("ADC delivering again");
            self.adc_silent = false;
        }
        self.emulated.set_inputs_mv(&rx.msg.channel_mv);
        let torso = match self.emulated.sweep() {
            Ok(codes) => {
                let n = self.sweep_errors.clear();
                if n > 0 {
                    tracing::info!("emulated ADC sweeps again ({n} more failed unsaid)");
                }
                self.acq.torso(&codes)
            }
            Err(e) => {
                if let Some(n) = self.sweep_errors.hit(now) {
                    tracing::warn!("{e}{}", repeats(n));
                }
                adc_timeout()
            }
        };
        self.torso_tx.publish(torso, now)?;
        if let Some(l) = self.lines {
            let sw = self.acq.switches(&l, now);
            self.switches_tx.publish_quiet(sw, now)?;
        }
        Ok(Cycle::Ran)
    }

    fn state(&self) -> NodeState {
        NodeState::running_if(!self.adc_silent)
    }

    /// The consumers see our samples go stale, which stops the device within 10 ms.
    fn exit(&mut self, _: Option<&MeshError>) {
        tracing::info!("sensors stopped");
    }
}

/// Why the real board gave no sweep this cycle.
#[derive(Debug)]
enum SweepFault {
    /// The chips are down (their restart failed): nothing was asked.
    NotStarted,
    /// The sweep failed.
    Failed(HardwareSweepFailed),
}

impl std::fmt::Display for SweepFault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SweepFault::NotStarted => f.write_str("ADC not started"),
            SweepFault::Failed(e) => write!(f, "{e}"),
        }
    }
}

/// The real board, paced by the mesh's absolute-deadline tick. A failed sweep publishes every
/// channel invalid (ADC timeout) and restarts the chips once a second until they answer;
/// unreadable lines read as the unsafe state. Repeating errors say themselves once a second.
fn run_hardware(
    cfg: &qolo_config::Config,
    instance: &str,
) -> Result<(), Box<dyn std::error::Error>> {
    let s = &cfg.sensors;
    let timeout_us = (s.adc_timeout_ms * 1e3) as u32;
    let adc = HardwareAdc::open(&s.adc, timeout_us)?;
    adc.warnings().iter().for_each(|w| tracing::warn!("{w}"));
    tracing::info!(
        "sleep overshoot {} us (worst {} us): shorter waits spin on the clock",
        adc.granularity().typical_ns / 1000,
        adc.granularity().worst_ns / 1000
    );
    let lines = CdevLines::open(&s.gpio)?;
    let key = qolo_mesh::load_command_key()?;
    let mesh = Mesh::join(node::SENSORS, instance, &cfg.mesh)?;
    let mut node = Board {
        adc: Some(adc),
        lines,
        torso_tx: mesh.sealed_publisher::<TorsoSample>(&key)?,
        switches_tx: mesh.sealed_publisher::<Switches>(&key)?,
        acq: Acquisition::new(s.clone(), cfg.calibration.clone()),
        cfg: s.clone(),
        timeout_us,
        tick: Tick::new(cfg.mesh.period_ns()),
        failing_since: None,
        sweep_errors: Throttle::new(ONCE_PER_S),
        restart_errors: Throttle::new(ONCE_PER_S),
        line_errors: Throttle::new(ONCE_PER_S),
    };
    let mut heartbeat = HeartbeatTx::new(&mesh, cfg.mesh.heartbeat_hz)?;
    tracing::info!("sensors running (ADS1256 x{} over spidev)", s.adc.chips());
    Ok(run_loop(&mut node, &mut heartbeat, &|| mesh.running())?)
}

/// The real board and lines.
struct Board {
    /// None while the chips are down: no sweep waits out its timeout on a dead board.
    adc: Option<HardwareAdc>,
    lines: CdevLines,
    torso_tx: Pub<TorsoSample>,
    switches_tx: Pub<Switches>,
    acq: Acquisition,
    cfg: SensorsConfig,
    timeout_us: u32,
    tick: Tick,
    /// Since when the chips fail (or were last restarted).
    failing_since: Option<u64>,
    sweep_errors: Throttle,
    restart_errors: Throttle,
    line_errors: Throttle,
}

impl Board {
    /// This cycle's torso sample: a sweep, or every channel invalid (and a restart of the
    /// chips once a second while they fail).
    fn torso(&mut self, now: u64) -> TorsoSample {
        let swept = match self.adc.as_mut() {
            Some(a) => a.sweep().map_err(SweepFault::Failed),
            None => Err(SweepFault::NotStarted),
        };
        match swept {
            Ok(codes) => {
                if self.failing_since.take().is_some() {
                    let n = self.sweep_errors.clear();
                    self.restart_errors.clear();
                    tracing::info!("ADC delivering again ({n} more failed sweeps unsaid)");
                }
                self.acq.torso(&codes)
            }
            Err(e) => {
                if let Some(n) = self.sweep_errors.hit(now) {
                    tracing::error!("{e}{}", repeats(n));
                }
                let since = *self.failing_since.get_or_insert(now);
                if now.saturating_sub(since) >= ONCE_PER_S {
                    // The old chips hold their GPIO lines: release them before asking again.
                    self.adc = None;
                    match HardwareAdc::open(&self.cfg.adc, self.timeout_us) {
                        Ok(fresh) => self.adc = Some(fresh),
                        Err(e) => {
                            if let Some(n) = self.restart_errors.hit(now) {
                                tracing::warn!("ADC restart failed: {e}{}", repeats(n));
                            }
                        }
                    }
                    self.failing_since = Some(now_ns());
                }
                adc_timeout()
            }
        }
    }
}

impl NodeLoop for Board {
    type Error = MeshError;

    fn wait(&mut self, _: &dyn Fn() -> bool) {
        self.tick.wait();
    }

    fn cycle(&mut self, now: u64, stats: &mut LoopStats) -> Result<Cycle, MeshError> {
        let torso = self.torso(now);
        // A failed publish ends the loop: the exit always runs (the DRDY report; then the
        // chips and lines are let go of, and the consumers see our samples go stale, which
        // stops the device within 10 ms).
        self.torso_tx.publish(torso, now)?;
        let l = match self.lines.levels() {
            Ok(levels) => {
                let n = self.line_errors.clear();
                if n > 0 {
                    tracing::info!("switch lines readable again ({n} more failed reads unsaid)");
                }
                Lines::from_levels(levels, &self.cfg.gpio.active_low)
            }
            Err(e) => {
                if let Some(n) = self.line_errors.hit(now) {
                    tracing::warn!("{e}: switches read as unsafe{}", repeats(n));
                }
                Lines::unsafe_state()
            }
        };
        self.switches_tx
            .publish_quiet(self.acq.switches(&l, now), now)?;
        stats.deadline_misses = self.tick.misses();
        Ok(Cycle::Ran)
    }

    fn state(&self) -> NodeState {
        NodeState::running_if(self.failing_since.is_none())
    }

    fn exit(&mut self, _: Option<&MeshError>) {
        if let Some(a) = &self.adc {
            let e = a.edge_stats();
            tracing::info!(
                "DRDY: {} edges ({} stale), {} waits by level, edge to wake-up {} us (worst {} us)",
                e.edges,
                e.stale,
                e.by_level,
                e.last_latency_ns / 1000,
                e.max_latency_ns / 1000
            );
        }
        tracing::info!("sensors stopped");
    }
}
