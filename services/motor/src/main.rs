//! `qolo-motor`: wheel loop on the CAN bus. Wakes on every drive command; without one it keeps
//! the bus cycle going at the control period and its own watchdog ramps the wheels to zero.

use clap::Parser;
use qolo_config::Backend;
use qolo_mesh::{now_ns, CommonArgs, HeartbeatTx, LoopStats, Mesh, Pub, Sub};
use qolo_motor::{BusError, CanBus, CanFrame, Driver};
use qolo_msg::{node, CanToDrives, CanToMaster, DriveCommand, Header, SimCanFrame, WheelState};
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

    fn try_recv(&mut self) -> Result<Option<CanFrame>, BusError> {
        let mut out = None;
        // one frame per call; the subscriber keeps the rest queued in order
        self.rx.drain_one(|m: &CanToMaster| {
            out = Some(CanFrame {
                id: m.0.id,
                extended: m.0.extended,
                len: m.0.len.min(8),
                data: m.0.data,
            })
        });
        Ok(out)
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    qolo_mesh::service_main("qolo-motor", node::MOTOR, &cli.common, run)
}

fn run(cfg: &qolo_config::Config, instance: &str) -> Result<(), Box<dyn std::error::Error>> {
    let mesh = Mesh::join(node::MOTOR, instance)?;
    let mut bus = match cfg.motor.backend {
        Backend::Sim => SimBus {
            tx: mesh.publisher::<CanToDrives>()?,
            rx: mesh.subscriber::<CanToMaster>(256, false)?,
        },
        Backend::Hardware => {
            return Err(format!(
            "motor.backend = \"hardware\" (SocketCAN on {}): not in this build yet; use \"sim\"",
            cfg.motor.interface
        )
            .into())
        }
    };
    let mut drive_rx = mesh.subscriber::<DriveCommand>(4, true)?;
    let mut wheels_tx = mesh.publisher::<WheelState>()?;
    let mut heartbeat = HeartbeatTx::new(&mesh, cfg.mesh.heartbeat_hz)?;
    let mut driver = Driver::new(cfg.motor.clone());
    let mut stats = LoopStats::default();
    let mut cmd: Option<DriveCommand> = None;
    let period = cfg.mesh.period_ns();
    let mut last_cycle = now_ns();
    let mut measured_origin = 0;
    tracing::info!(profile = ?cfg.motor.profile, "motor running");
    while mesh.running() {
        let now = now_ns();
        let fresh = driver.command_fresh(cmd.as_ref(), now);
        // With a live supervisor, its command paces the loop (woken within 1.5 periods at the
        // latest); without one, the loop runs at the period on its own.
        let deadline = if fresh {
            last_cycle + period + period / 2
        } else {
            last_cycle + period
        };
        drive_rx.wait(Duration::from_nanos(deadline.saturating_sub(now)));
        if let Some(rx) = drive_rx.latest() {
            if rx.restarted {
                tracing::warn!("drive command publisher restarted");
            }
            cmd = Some(rx.msg);
        }
        // `now` after receiving: the command in hand is then never from the future.
        let start = now_ns();
        loop {
            match bus.try_recv() {
                Ok(Some(f)) => driver.receive(&f, start),
                Ok(None) => break,
                Err(e) => {
                    tracing::warn!("{e}");
                    break;
                }
            }
        }
        let (frames, state) = driver.step(cmd.as_ref(), start);
        let mut failed = 0;
        for f in frames {
            if bus.send(f).is_err() {
                failed += 1;
            }
        }
        let sent = now_ns();
        for _ in 0..failed {
            driver.tx_failed();
        }
        wheels_tx.publish_quiet(state, sent)?;
        if let Some(c) =
            cmd.filter(|c| c.header.origin_ns != 0 && c.header.origin_ns != measured_origin)
        {
            // once per torso sample: a supervisor stopping on stale input repeats the old origin
            stats
                .latency
                .record(sent.saturating_sub(c.header.origin_ns));
            measured_origin = c.header.origin_ns;
        }
        if start > last_cycle + 2 * period {
            stats.deadline_misses += 1;
        }
        last_cycle = start;
        stats.cycle(now_ns().saturating_sub(start));
        heartbeat.maybe_send(now_ns(), 1, &mut stats);
    }
    // Leaving: command zero and disable, so the drives do not wait for their bus timeout.
    let (frames, _) = driver.step(None, now_ns() + 1_000_000_000);
    for f in frames {
        let _ = bus.send(f);
    }
    tracing::info!("motor stopped");
    Ok(())
}
