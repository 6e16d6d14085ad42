//! `qolo-sensors`: reads the torso band and the digital inputs at the control rate. With the
//! sim backend, each sample is what the simulated ADC and GPIO would deliver.

// Heartbeats carry the allocation count: the steady loop must make none.
qolo_mesh::count_allocations!();

use clap::Parser;
use qolo_config::Backend;
use qolo_mesh::{now_ns, CommonArgs, HeartbeatTx, LoopStats, Mesh, MeshError, Tick};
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
    let mut adc = mesh.subscriber::<SimAdc>(4, true)?;
    let mut gpio = mesh.subscriber::<SimGpio>(4, false)?;
    let mut torso_tx = mesh.sealed_publisher::<TorsoSample>(&key)?;
    let mut switches_tx = mesh.sealed_publisher::<Switches>(&key)?;
    let mut heartbeat = HeartbeatTx::new(&mesh, cfg.mesh.heartbeat_hz)?;
    let mut acq = Acquisition::new(cfg.sensors.clone(), cfg.calibration.clone());
    let mut stats = LoopStats::default();
    let mut lines: Option<Lines> = None;
    let timeout = Duration::from_nanos((cfg.sensors.adc_timeout_ms * 1e6) as u64);
    // The sim's voltages reach the codes through the real driver and an emulated chip.
    let mut emulated = EmulatedAdc::new(&cfg.sensors.adc, timeout.as_micros() as u32)?;
    let mut adc_silent = false;
    let mut sweep_errors = Throttle::new(ONCE_PER_S);
    let mut last_conversion_ns = now_ns();
    // A failed publish ends the loop through the exit below (see `run_hardware`).
    let mut failure: Option<MeshError> = None;
    tracing::info!("sensors running (sim backend)");
    while mesh.running() {
        // The ADC's data-ready paces us: here, the plant's sample event.
        adc.wait(timeout);
        let now = now_ns();
        if let Some(g) = gpio.latest() {
            let g = g.msg;
            lines = Some(Lines {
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
        let sample = adc.latest();
        if sample.is_none() && now.saturating_sub(last_conversion_ns) < timeout.as_nanos() as u64 {
            heartbeat.maybe_send(now_ns(), NodeState::Running, &mut stats);
            continue;
        }
        match sample {
            Some(rx) => {
                last_conversion_ns = now;
                if adc_silent {
                    tracing::info!("ADC delivering again");
                    adc_silent = false;
                }
                emulated.set_inputs_mv(&rx.msg.channel_mv);
                let torso = match emulated.sweep() {
                    Ok(codes) => {
                        let n = sweep_errors.clear();
                        if n > 0 {
                            tracing::info!("emulated ADC sweeps again ({n} more failed unsaid)");
                        }
                        acq.torso(&codes)
                    }
                    Err(e) => {
                        if let Some(n) = sweep_errors.hit(now) {
                            tracing::warn!("{e}{}", repeats(n));
                        }
                        TorsoSample {
                            adc_status: AdcStatus::Timeout as u8,
                            ..TorsoSample::default()
                        }
                    }
                };
                if let Err(e) = torso_tx.publish(torso, now) {
                    failure = Some(e);
                    break;
                }
                if let Some(l) = lines {
                    let sw = acq.switches(&l, now);
                    if let Err(e) = switches_tx.publish_quiet(sw, now) {
                        failure = Some(e);
                        break;
                    }
                }
                stats.cycle(now_ns().saturating_sub(now));
            }
            None => {
                // Data-ready timed out: say so with every channel invalid; publish no switches
                // from lines we can no longer vouch for.
                if !adc_silent {
                    tracing::warn!("ADC silent for {timeout:?}");
                    adc_silent = true;
                }
                let torso = TorsoSample {
                    adc_status: AdcStatus::Timeout as u8,
                    ..TorsoSample::default()
                };
                if let Err(e) = torso_tx.publish(torso, now) {
                    failure = Some(e);
                    break;
                }
            }
        }
        heartbeat.maybe_send(now_ns(), NodeState::running_if(!adc_silent), &mut stats);
    }
    tracing::info!("sensors stopped");
    failure.map_or(Ok(()), |e| Err(e.into()))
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
    // None while the chips are down: no sweep waits out its timeout on a dead board.
    let mut adc = Some(HardwareAdc::open(&s.adc, timeout_us)?);
    if let Some(a) = &adc {
        a.warnings().iter().for_each(|w| tracing::warn!("{w}"));
        tracing::info!(
            "sleep overshoot {} us (worst {} us): shorter waits spin on the clock",
            a.granularity().typical_ns / 1000,
            a.granularity().worst_ns / 1000
        );
    }
    let mut lines = CdevLines::open(&s.gpio)?;
    let key = qolo_mesh::load_command_key()?;
    let mesh = Mesh::join(node::SENSORS, instance, &cfg.mesh)?;
    let mut torso_tx = mesh.sealed_publisher::<TorsoSample>(&key)?;
    let mut switches_tx = mesh.sealed_publisher::<Switches>(&key)?;
    let mut heartbeat = HeartbeatTx::new(&mesh, cfg.mesh.heartbeat_hz)?;
    let mut acq = Acquisition::new(s.clone(), cfg.calibration.clone());
    let mut stats = LoopStats::default();
    let mut tick = Tick::new(cfg.mesh.period_ns());
    // Since when the chips fail (or were last restarted).
    let mut failing_since: Option<u64> = None;
    let (mut sweep_errors, mut restart_errors, mut line_errors) = (
        Throttle::new(ONCE_PER_S),
        Throttle::new(ONCE_PER_S),
        Throttle::new(ONCE_PER_S),
    );
    let mut failure: Option<MeshError> = None;
    tracing::info!("sensors running (ADS1256 x{} over spidev)", s.adc.chips());
    while mesh.running() {
        tick.wait();
        let now = now_ns();
        let swept = match adc.as_mut() {
            Some(a) => a.sweep().map_err(SweepFault::Failed),
            None => Err(SweepFault::NotStarted),
        };
        let torso = match swept {
            Ok(codes) => {
                if failing_since.take().is_some() {
                    let n = sweep_errors.clear();
                    restart_errors.clear();
                    tracing::info!("ADC delivering again ({n} more failed sweeps unsaid)");
                }
                acq.torso(&codes)
            }
            Err(e) => {
                if let Some(n) = sweep_errors.hit(now) {
                    tracing::error!("{e}{}", repeats(n));
                }
                let since = *failing_since.get_or_insert(now);
                if now.saturating_sub(since) >= ONCE_PER_S {
                    // The old chips hold their GPIO lines: release them before asking again.
                    adc = None;
                    match HardwareAdc::open(&s.adc, timeout_us) {
                        Ok(fresh) => adc = Some(fresh),
                        Err(e) => {
                            if let Some(n) = restart_errors.hit(now) {
                                tracing::warn!("ADC restart failed: {e}{}", repeats(n));
                            }
                        }
                    }
                    failing_since = Some(now_ns());
                }
                TorsoSample {
                    adc_status: AdcStatus::Timeout as u8,
                    ..TorsoSample::default()
                }
            }
        };
        // A failed publish ends the loop, never the function from inside it: the exit below
        // always runs (the DRDY report; then the chips and lines are let go of, and the
        // consumers see our samples go stale, which stops the device within 10 ms).
        if let Err(e) = torso_tx.publish(torso, now) {
            failure = Some(e);
            break;
        }
        let l = match lines.levels() {
            Ok(levels) => {
                let n = line_errors.clear();
                if n > 0 {
                    tracing::info!("switch lines readable again ({n} more failed reads unsaid)");
                }
                Lines::from_levels(levels, &s.gpio.active_low)
            }
            Err(e) => {
                if let Some(n) = line_errors.hit(now) {
                    tracing::warn!("{e}: switches read as unsafe{}", repeats(n));
                }
                Lines::unsafe_state()
            }
        };
        if let Err(e) = switches_tx.publish_quiet(acq.switches(&l, now), now) {
            failure = Some(e);
            break;
        }
        stats.deadline_misses = tick.misses();
        stats.cycle(now_ns().saturating_sub(now));
        let healthy = failing_since.is_none();
        heartbeat.maybe_send(now_ns(), NodeState::running_if(healthy), &mut stats);
    }
    if let Some(a) = &adc {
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
    failure.map_or(Ok(()), |e| Err(e.into()))
}
