//! `qolo-sensors`: reads the torso band and the digital inputs at the control rate. With the
//! sim backend, each sample is what the simulated ADC and GPIO would deliver.

// Heartbeats carry the allocation count: the steady loop must make none.
qolo_mesh::count_allocations!();

use clap::Parser;
use qolo_config::Backend;
use qolo_mesh::{now_ns, CommonArgs, HeartbeatTx, LoopStats, Mesh};
use qolo_msg::{node, AdcStatus, SimAdc, SimGpio, Switches, TorsoSample};
use qolo_sensors::backend::{CdevLines, EmulatedAdc, HardwareAdc, SwitchLines, TorsoAdc};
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
    let mut last_conversion_ns = now_ns();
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
            heartbeat.maybe_send(now_ns(), 1, &mut stats);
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
                    Ok(codes) => acq.torso(&codes),
                    Err(e) => {
                        tracing::warn!("{e}");
                        TorsoSample {
                            adc_status: AdcStatus::Timeout as u8,
                            ..TorsoSample::default()
                        }
                    }
                };
                torso_tx.publish(torso, now)?;
                if let Some(l) = lines {
                    let sw = acq.switches(&l, now);
                    switches_tx.publish_quiet(sw, now)?;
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
                torso_tx.publish(torso, now)?;
            }
        }
        heartbeat.maybe_send(now_ns(), if adc_silent { 2 } else { 1 }, &mut stats);
    }
    tracing::info!("sensors stopped");
    Ok(())
}

/// The real board, paced by our own clock at the mesh rate. A failed sweep publishes every
/// channel invalid (ADC timeout) and restarts the chips once a second until they answer;
/// unreadable lines read as the unsafe state.
fn run_hardware(
    cfg: &qolo_config::Config,
    instance: &str,
) -> Result<(), Box<dyn std::error::Error>> {
    let s = &cfg.sensors;
    let timeout_us = (s.adc_timeout_ms * 1e3) as u32;
    // None while the chips are down: no sweep waits out its timeout on a dead board.
    let mut adc = Some(HardwareAdc::open(&s.adc, timeout_us)?);
    let mut lines = CdevLines::open(&s.gpio)?;
    let key = qolo_mesh::load_command_key()?;
    let mesh = Mesh::join(node::SENSORS, instance, &cfg.mesh)?;
    let mut torso_tx = mesh.sealed_publisher::<TorsoSample>(&key)?;
    let mut switches_tx = mesh.sealed_publisher::<Switches>(&key)?;
    let mut heartbeat = HeartbeatTx::new(&mesh, cfg.mesh.heartbeat_hz)?;
    let mut acq = Acquisition::new(s.clone(), cfg.calibration.clone());
    let mut stats = LoopStats::default();
    let period = Duration::from_nanos(cfg.mesh.period_ns());
    let mut next = std::time::Instant::now();
    let mut failing: Option<std::time::Instant> = None;
    tracing::info!("sensors running (ADS1256 x{} over spidev)", s.adc.chips());
    while mesh.running() {
        let now = now_ns();
        stats.started(now, cfg.mesh.period_ns());
        let swept = match adc.as_mut() {
            Some(a) => a.sweep(),
            None => Err("ADC not started".into()),
        };
        let torso = match swept {
            Ok(codes) => {
                if failing.take().is_some() {
                    tracing::info!("ADC delivering again");
                }
                acq.torso(&codes)
            }
            Err(e) => {
                let since = *failing.get_or_insert_with(|| {
                    tracing::error!("{e}");
                    std::time::Instant::now()
                });
                if since.elapsed() >= Duration::from_secs(1) {
                    // The old chips hold their GPIO lines: release them before asking again.
                    adc = None;
                    match HardwareAdc::open(&s.adc, timeout_us) {
                        Ok(fresh) => adc = Some(fresh),
                        Err(e) => tracing::warn!("ADC restart failed: {e}"),
                    }
                    failing = Some(std::time::Instant::now());
                }
                TorsoSample {
                    adc_status: AdcStatus::Timeout as u8,
                    ..TorsoSample::default()
                }
            }
        };
        torso_tx.publish(torso, now)?;
        let l = match lines.levels() {
            Ok(levels) => Lines::from_levels(levels, &s.gpio.active_low),
            Err(e) => {
                tracing::warn!("{e}: switches read as unsafe");
                Lines::unsafe_state()
            }
        };
        switches_tx.publish_quiet(acq.switches(&l, now), now)?;
        stats.cycle(now_ns().saturating_sub(now));
        heartbeat.maybe_send(now_ns(), if failing.is_some() { 2 } else { 1 }, &mut stats);
        next += period;
        match next.checked_duration_since(std::time::Instant::now()) {
            Some(wait) => std::thread::sleep(wait),
            None => next = std::time::Instant::now(),
        }
    }
    tracing::info!("sensors stopped");
    Ok(())
}
