//! `qolo-sensors`: reads the torso band and the digital inputs at the control rate. With the
//! sim backend, each sample is what the simulated ADC and GPIO would deliver.

use clap::Parser;
use qolo_config::{Backend, CHANNELS};
use qolo_mesh::{now_ns, CommonArgs, HeartbeatTx, LoopStats, Mesh};
use qolo_msg::{node, AdcStatus, SimAdc, SimGpio, Switches, TorsoSample};
use qolo_sensors::{mv_to_code, Acquisition, Lines};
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
        return Err("sensors.backend = \"hardware\" (ADS1256 over spidev): not in this build yet; use \"sim\"".into());
    }
    let mesh = Mesh::join(node::SENSORS, instance)?;
    let mut adc = mesh.subscriber::<SimAdc>(4, true)?;
    let mut gpio = mesh.subscriber::<SimGpio>(4, false)?;
    let mut torso_tx = mesh.publisher::<TorsoSample>()?;
    let mut switches_tx = mesh.publisher::<Switches>()?;
    let mut heartbeat = HeartbeatTx::new(&mesh, cfg.mesh.heartbeat_hz)?;
    let mut acq = Acquisition::new(cfg.sensors.clone(), cfg.calibration.clone());
    let mut stats = LoopStats::default();
    let mut lines: Option<Lines> = None;
    let timeout = Duration::from_nanos((cfg.sensors.adc_timeout_ms * 1e6) as u64);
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
                let mut codes = [0i32; CHANNELS];
                for (c, mv) in codes.iter_mut().zip(rx.msg.channel_mv.iter()) {
                    *c = mv_to_code(*mv);
                }
                let torso = acq.torso(&codes);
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
