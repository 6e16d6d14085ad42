//! `qolo-sim`: the plant on the mesh. Steps at the control rate on absolute deadlines and
//! publishes what the ADC and GPIO would see; its drives answer the motor process on the sim
//! bus. The scenario clock starts once every control process has said in its heartbeat that it
//! is running (the motor: its drives configured and answering).

use clap::Parser;
use qolo_mesh::{load_or_exit, now_ns, CommonArgs, HeartbeatTx, LoopStats, Mesh, MeshError, Tick};
use qolo_msg::{
    node, CanToDrives, CanToMaster, Header, Heartbeat, NodeState, Posture, SimAdc, SimBrake,
    SimCanFrame, SimGpio, SimTruth,
};
use qolo_sim::inject::Injector;
use qolo_sim::plant::Plant;
use qolo_sim::scenario::Scenario;
use qolo_sim::user::Script;
use qolo_wheelbus::CanFrame;
use std::collections::BTreeSet;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    version,
    about = "Qolo simulated plant: user, exoskeleton, brakes, CAN wheel drives, base"
)]
struct Cli {
    #[command(flatten)]
    common: CommonArgs,
    /// Scenario to play (a shipped name or a TOML file). Without one the user sits still.
    #[arg(long)]
    scenario: Option<String>,
    /// Write the ground truth as CSV, one row per plant step, flushed every 100 ms.
    #[arg(long)]
    truth: Option<PathBuf>,
    /// Start the scenario clock at once instead of waiting for the control processes.
    #[arg(long)]
    no_wait: bool,
    /// The user the plant carries, over the scenario's and the config's `sim.user_seed`: 0 the
    /// paper's mean user, any other value a draw from the study's distributions.
    #[arg(long)]
    user_seed: Option<u64>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let mut cfg = load_or_exit(&cli.common, "qolo-sim");
    let scenario = match cli.scenario.as_deref().map(Scenario::load).transpose() {
        Ok(s) => s.map(|(s, _)| s),
        Err(e) => {
            eprintln!("qolo-sim: {e}");
            return ExitCode::from(2);
        }
    };
    // The command line over the scenario over the config.
    if let Some(seed) = cli
        .user_seed
        .or(scenario.as_ref().and_then(|s| s.user_seed))
    {
        cfg.sim.user_seed = seed;
    }
    if let Some(slope) = scenario.as_ref().and_then(|s| s.slope_deg) {
        cfg.sim.slope_deg = slope;
    }
    qolo_mesh::init_tracing(node::SIM);
    match run(&cfg, &cli, scenario) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{e}");
            ExitCode::FAILURE
        }
    }
}

fn open_truth(path: &PathBuf) -> Result<BufWriter<File>, String> {
    let f = File::create(path).map_err(|e| format!("--truth {}: {e}", path.display()))?;
    let mut w = BufWriter::new(f);
    writeln!(
        w,
        "t_s,v_left,v_right,x,y,theta,posture,lever_locked,brake_engaged,odometer_m,step,knee_deg,hip_deg,trunk_deg,band_n,accel_mps2"
    )
    .map_err(|e| format!("--truth {}: {e}", path.display()))?;
    Ok(w)
}

fn run(
    cfg: &qolo_config::Config,
    cli: &Cli,
    scenario: Option<Scenario>,
) -> Result<(), Box<dyn std::error::Error>> {
    let mut truth_csv = cli.truth.as_ref().map(open_truth).transpose()?;
    // The brake line releases only for the supervisor's sealed samples.
    let key = qolo_mesh::load_command_key()?;
    let mesh = Mesh::join(node::SIM, &cli.common.instance, &cfg.mesh)?;
    let mut adc_tx = mesh.publisher::<SimAdc>()?;
    let mut gpio_tx = mesh.publisher::<SimGpio>()?;
    let mut truth_tx = mesh.publisher::<SimTruth>()?;
    let mut can_tx = mesh.publisher::<CanToMaster>()?;
    let mut can_rx = mesh.subscriber::<CanToDrives>(256, false)?;
    let mut brake_rx = mesh.sealed_subscriber::<SimBrake>(4, false, &key)?;
    let mut heartbeats = mesh.subscriber::<Heartbeat>(64, false)?;
    let mut prompt_rx = mesh.subscriber::<qolo_msg::CalibrationPrompt>(4, false)?;
    let mut prompt: Option<qolo_msg::CalibrationPrompt> = None;
    let mut heartbeat = HeartbeatTx::new(&mesh, cfg.mesh.heartbeat_hz)?;
    let steps = scenario
        .as_ref()
        .map(|s| s.steps.clone())
        .unwrap_or_default();
    let mut plant = Plant::new(cfg.clone(), Script::new(steps, Plant::anticipation(cfg)));
    if scenario.as_ref().is_some_and(|s| s.start_standing) {
        plant.start_standing();
    }
    let mut injector = Injector::new(
        scenario
            .as_ref()
            .map(|s| s.faults.as_slice())
            .unwrap_or(&[]),
    );
    let mut stats = LoopStats::default();
    let mut tick = Tick::new(cfg.mesh.period_ns());
    let dt_s = cfg.mesh.period_ns() as f64 * 1e-9;
    let brake_hold_ns = (cfg.sim.brake_hold_ms * 1e6) as u64;
    let mut brake_line: Option<SimBrake> = None;
    let mut brake_refused_logged = (0u32, 0u32);
    let mut brake_refused_at = 0u64;
    let mut seen: BTreeSet<String> = BTreeSet::new();
    let mut start_ns: Option<u64> = if cli.no_wait { Some(now_ns()) } else { None };
    let mut frames_in: Vec<CanFrame> = Vec::with_capacity(64);
    let mut frames_out: Vec<CanFrame> = Vec::with_capacity(64);
    let mut next_flush = 0u64;
    tracing::info!(
        scenario = scenario.as_ref().map(|s| s.name.as_str()).unwrap_or("none"),
        "sim running"
    );
    // A failed publish ends the loop through the exit below (the truth trace flushed), never
    // past it.
    let mut failure: Option<MeshError> = None;
    'cycle: while mesh.running() {
        let deadline = tick.wait();
        let now = now_ns();
        if start_ns.is_none() {
            // a process still starting (the motor configuring its drives) is not up yet
            heartbeats.drain(|hb| {
                if hb.node_state() != Some(NodeState::Starting) {
                    seen.insert(hb.node_name().to_string());
                }
            });
            if node::CONTROL.iter().all(|n| seen.contains(*n)) {
                tracing::info!("control processes up: scenario clock starts");
                start_ns = Some(deadline);
            }
        } else {
            heartbeats.drain(|_| {});
        }
        frames_in.clear();
        can_rx.drain(|m| {
            frames_in.push(CanFrame {
                id: m.0.id,
                extended: m.0.extended,
                len: m.0.len.min(8),
                data: m.0.data,
            })
        });
        frames_out.clear();
        for f in &frames_in {
            plant.can_in(f, now, &mut frames_out);
        }
        if let Some(b) = brake_rx.latest() {
            brake_line = Some(b.msg);
        }
        let refused = brake_rx.refused();
        if refused != brake_refused_logged && now.saturating_sub(brake_refused_at) >= 1_000_000_000
        {
            tracing::warn!(
                forged = refused.0,
                replayed = refused.1,
                "brake line: refused releases not sealed by the supervisor; the brakes stay engaged"
            );
            brake_refused_logged = refused;
            brake_refused_at = now;
        }
        // The brake is released only while the line was set within the hold time.
        let release = brake_line
            .is_some_and(|b| b.release && now.saturating_sub(b.header.stamp_ns) <= brake_hold_ns);
        let t_s = start_ns.map(|s| deadline.saturating_sub(s) as f64 * 1e-9);
        if let Some(t) = t_s {
            let w = plant.truth().wheel_mps;
            for line in injector.tick(t, ((w[0] + w[1]) / 2.0).abs(), &mut plant) {
                tracing::warn!("{line}");
            }
        }
        // `qolo calibrate`'s prompt: the user takes the posture it asks for. One that stopped
        // arriving (the command died) counts as none.
        const PROMPT_STALE_NS: u64 = 1_000_000_000;
        if let Some(p) = prompt_rx.latest() {
            prompt = Some(p.msg);
        }
        plant.set_prompt(
            prompt
                .filter(|p| now.saturating_sub(p.header.stamp_ns) <= PROMPT_STALE_NS)
                .map(|p| qolo_msg::CalibrationPosture::from_u8(p.posture)),
        );
        let io = plant.step(dt_s, now, t_s, release, &mut frames_out);
        for f in &frames_out {
            let msg = CanToMaster(SimCanFrame {
                header: Header::default(),
                id: f.id,
                extended: f.extended,
                len: f.len,
                data: f.data,
            });
            if let Err(e) = can_tx.publish_quiet(msg, now) {
                failure = Some(e);
                break 'cycle;
            }
        }
        let stamp = now_ns();
        if let Err(e) = gpio_tx.publish_quiet(
            SimGpio {
                header: Header::default(),
                lever_locked: io.lever_locked,
                standing: io.standing,
                sitting: io.sitting,
                reset: io.reset,
                emergency: io.emergency,
                brake_engaged: io.brake_engaged,
            },
            stamp,
        ) {
            failure = Some(e);
            break;
        }
        // Published last: this is the ADC's data-ready that wakes the sensors.
        if let Err(e) = adc_tx.publish(
            SimAdc {
                header: Header::default(),
                channel_mv: io.channel_mv,
            },
            stamp,
        ) {
            failure = Some(e);
            break;
        }
        let tr = plant.truth();
        let posture = tr.posture.unwrap_or(Posture::Unknown);
        let msg = SimTruth {
            header: Header::default(),
            t_s: t_s.unwrap_or(0.0),
            v_left_mps: tr.wheel_mps[0],
            v_right_mps: tr.wheel_mps[1],
            x_m: tr.x_m,
            y_m: tr.y_m,
            theta_rad: tr.theta_rad,
            odometer_m: tr.odometer_m,
            posture: posture as u8,
            lever_locked: tr.lever_locked,
            brake_engaged: tr.brake_engaged,
            user_present: tr.user_present,
            script_done: t_s.is_some() && plant.script().done(),
            injected: injector.injected(),
            knee_rad: tr.knee_rad,
            hip_rad: tr.hip_rad,
            trunk_pitch_rad: tr.trunk_pitch_rad,
            band_force_n: tr.band_force_n,
            accel_mps2: tr.accel_mps2,
        };
        if let Err(e) = truth_tx.publish_quiet(msg, stamp) {
            failure = Some(e);
            break;
        }
        if let Some(w) = truth_csv.as_mut() {
            let row = writeln!(
                w,
                "{:.4},{:.5},{:.5},{:.5},{:.5},{:.5},{},{},{},{:.5},{},{:.2},{:.2},{:.2},{:.3},{:.3}",
                msg.t_s,
                msg.v_left_mps,
                msg.v_right_mps,
                msg.x_m,
                msg.y_m,
                msg.theta_rad,
                posture.name(),
                u8::from(msg.lever_locked),
                u8::from(msg.brake_engaged),
                msg.odometer_m,
                plant.script().index(),
                msg.knee_rad.to_degrees(),
                msg.hip_rad.to_degrees(),
                msg.trunk_pitch_rad.to_degrees(),
                msg.band_force_n,
                msg.accel_mps2,
            );
            let flushed = if now >= next_flush {
                next_flush = now + 100_000_000;
                w.flush()
            } else {
                Ok(())
            };
            if let Err(e) = row.and(flushed) {
                tracing::error!("truth trace: {e}; no longer written");
                truth_csv = None;
            }
        }
        stats.deadline_misses = tick.misses();
        stats.cycle(now_ns().saturating_sub(now));
        heartbeat.maybe_send(now_ns(), NodeState::Running, &mut stats);
    }
    if let Some(mut w) = truth_csv {
        let _ = w.flush();
    }
    tracing::info!("sim stopped");
    failure.map_or(Ok(()), |e| Err(e.into()))
}
