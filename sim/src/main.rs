//! `qolo-sim`: the plant on the mesh. Steps at the control rate on absolute deadlines and
//! publishes what the ADC and GPIO would see; its drives answer the motor process on the sim
//! bus. The scenario clock starts once every control process has said in its heartbeat that it
//! is running (the motor: its drives configured and answering).

use clap::Parser;
use qolo_mesh::{
    load_or_exit, now_ns, run_loop, CommonArgs, Cycle, HeartbeatTx, LoopStats, Mesh, MeshError,
    NodeLoop, Pub, Sub, Tick,
};
use qolo_msg::{
    node, CalibrationPrompt, CanToDrives, CanToMaster, Header, Heartbeat, NodeState, Posture,
    SimAdc, SimBrake, SimCanFrame, SimGpio, SimTruth,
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
    let truth_csv = cli.truth.as_ref().map(open_truth).transpose()?;
    // The brake line releases only for the supervisor's sealed samples.
    let key = qolo_mesh::load_command_key()?;
    let mesh = Mesh::join(node::SIM, &cli.common.instance, &cfg.mesh)?;
    let steps = scenario
        .as_ref()
        .map(|s| s.steps.clone())
        .unwrap_or_default();
    let mut plant = Plant::new(cfg.clone(), Script::new(steps, Plant::anticipation(cfg)));
    if scenario.as_ref().is_some_and(|s| s.start_standing) {
        plant.start_standing();
    }
    let faults = scenario.as_ref().map(|s| s.faults.as_slice());
    let mut node = SimNode {
        adc_tx: mesh.publisher::<SimAdc>()?,
        gpio_tx: mesh.publisher::<SimGpio>()?,
        truth_tx: mesh.publisher::<SimTruth>()?,
        can_tx: mesh.publisher::<CanToMaster>()?,
        can_rx: mesh.subscriber::<CanToDrives>(256, false)?,
        brake_rx: mesh.sealed_subscriber::<SimBrake>(4, false, &key)?,
        heartbeats: mesh.subscriber::<Heartbeat>(64, false)?,
        prompt_rx: mesh.subscriber::<CalibrationPrompt>(4, false)?,
        prompt: None,
        plant,
        injector: Injector::new(faults.unwrap_or(&[])),
        tick: Tick::new(cfg.mesh.period_ns()),
        deadline_ns: 0,
        dt_s: cfg.mesh.period_ns() as f64 * 1e-9,
        brake_hold_ns: (cfg.sim.brake_hold_ms * 1e6) as u64,
        brake_line: None,
        brake_refused_logged: (0, 0),
        brake_refused_at: 0,
        seen: BTreeSet::new(),
        start_ns: cli.no_wait.then(now_ns),
        frames_in: Vec::with_capacity(64),
        frames_out: Vec::with_capacity(64),
        truth_csv,
        next_flush: 0,
    };
    let mut heartbeat = HeartbeatTx::new(&mesh, cfg.mesh.heartbeat_hz)?;
    tracing::info!(
        scenario = scenario.as_ref().map(|s| s.name.as_str()).unwrap_or("none"),
        "sim running"
    );
    Ok(run_loop(&mut node, &mut heartbeat, &|| mesh.running())?)
}

/// `qolo calibrate`'s prompt that stopped arriving this long ago (the command died) counts as
/// none [ns].
const PROMPT_STALE_NS: u64 = 1_000_000_000;

/// The plant on the mesh: the hardware's side of every boundary, at the control rate.
struct SimNode {
    adc_tx: Pub<SimAdc>,
    gpio_tx: Pub<SimGpio>,
    truth_tx: Pub<SimTruth>,
    can_tx: Pub<CanToMaster>,
    can_rx: Sub<CanToDrives>,
    brake_rx: Sub<SimBrake>,
    heartbeats: Sub<Heartbeat>,
    prompt_rx: Sub<CalibrationPrompt>,
    prompt: Option<CalibrationPrompt>,
    plant: Plant,
    injector: Injector,
    tick: Tick,
    /// The tick's deadline this cycle woke for [ns].
    deadline_ns: u64,
    dt_s: f64,
    brake_hold_ns: u64,
    brake_line: Option<SimBrake>,
    brake_refused_logged: (u32, u32),
    brake_refused_at: u64,
    /// Control processes heard up (not starting).
    seen: BTreeSet<String>,
    /// The scenario clock's zero: once every control process is up.
    start_ns: Option<u64>,
    frames_in: Vec<CanFrame>,
    frames_out: Vec<CanFrame>,
    truth_csv: Option<BufWriter<File>>,
    next_flush: u64,
}

impl NodeLoop for SimNode {
    type Error = MeshError;

    fn wait(&mut self, _: &dyn Fn() -> bool) {
        self.deadline_ns = self.tick.wait();
    }

    fn cycle(&mut self, now: u64, stats: &mut LoopStats) -> Result<Cycle, MeshError> {
        self.scenario_clock();
        self.frames_in.clear();
        let frames_in = &mut self.frames_in;
        self.can_rx.drain(|m| {
            frames_in.push(CanFrame {
                id: m.0.id,
                extended: m.0.extended,
                len: m.0.len.min(8),
                data: m.0.data,
            })
        });
        self.frames_out.clear();
        for f in &self.frames_in {
            self.plant.can_in(f, now, &mut self.frames_out);
        }
        let release = self.brake_released(now);
        let t_s = self
            .start_ns
            .map(|s| self.deadline_ns.saturating_sub(s) as f64 * 1e-9);
        if let Some(t) = t_s {
            let w = self.plant.truth().wheel_mps;
            for line in self
                .injector
                .tick(t, ((w[0] + w[1]) / 2.0).abs(), &mut self.plant)
            {
                tracing::warn!("{line}");
            }
        }
        // `qolo calibrate`'s prompt: the user takes the posture it asks for.
        if let Some(p) = self.prompt_rx.latest() {
            self.prompt = Some(p.msg);
        }
        self.plant.set_prompt(
            self.prompt
                .filter(|p| now.saturating_sub(p.header.stamp_ns) <= PROMPT_STALE_NS)
                .map(|p| qolo_msg::CalibrationPosture::from_u8(p.posture)),
        );
        let io = self
            .plant
            .step(self.dt_s, now, t_s, release, &mut self.frames_out);
        for f in &self.frames_out {
            let msg = CanToMaster(SimCanFrame {
                header: Header::default(),
                id: f.id,
                extended: f.extended,
                len: f.len,
                data: f.data,
            });
            self.can_tx.publish_quiet(msg, now)?;
        }
        let stamp = now_ns();
        let gpio = SimGpio {
            header: Header::default(),
            lever_locked: io.lever_locked,
            standing: io.standing,
            sitting: io.sitting,
            reset: io.reset,
            emergency: io.emergency,
            brake_engaged: io.brake_engaged,
        };
        self.gpio_tx.publish_quiet(gpio, stamp)?;
        // Published last: this is the ADC's data-ready that wakes the sensors.
        let adc = SimAdc {
            header: Header::default(),
            channel_mv: io.channel_mv,
        };
        self.adc_tx.publish(adc, stamp)?;
        let truth = self.truth(t_s);
        self.truth_tx.publish_quiet(truth, stamp)?;
        self.trace(&truth, now);
        stats.deadline_misses = self.tick.misses();
        Ok(Cycle::Ran)
    }

    /// The truth trace flushed: whatever the plant did is on disk.
    fn exit(&mut self, _: Option<&MeshError>) {
        if let Some(mut w) = self.truth_csv.take() {
            let _ = w.flush();
        }
        tracing::info!("sim stopped");
    }
}

impl SimNode {
    /// Starts the scenario clock once every control process is up (a process still starting,
    /// the motor configuring its drives, is not up yet).
    fn scenario_clock(&mut self) {
        if self.start_ns.is_some() {
            self.heartbeats.drain(|_| {});
            return;
        }
        let seen = &mut self.seen;
        self.heartbeats.drain(|hb| {
            if hb.node_state() != Some(NodeState::Starting) {
                seen.insert(hb.node_name().to_string());
            }
        });
        if node::CONTROL.iter().all(|n| self.seen.contains(*n)) {
            tracing::info!("control processes up: scenario clock starts");
            self.start_ns = Some(self.deadline_ns);
        }
    }

    /// The brake is released only while the supervisor's sealed line was set within the hold
    /// time; a refused release is said once a second.
    fn brake_released(&mut self, now: u64) -> bool {
        if let Some(b) = self.brake_rx.latest() {
            self.brake_line = Some(b.msg);
        }
        let refused = self.brake_rx.refused();
        if refused != self.brake_refused_logged
            && now.saturating_sub(self.brake_refused_at) >= 1_000_000_000
        {
            tracing::warn!(
                forged = refused.0,
                replayed = refused.1,
                "brake line: refused releases not sealed by the supervisor; the brakes stay engaged"
            );
            self.brake_refused_logged = refused;
            self.brake_refused_at = now;
        }
        let hold = self.brake_hold_ns;
        self.brake_line
            .is_some_and(|b| b.release && now.saturating_sub(b.header.stamp_ns) <= hold)
    }

    /// What the plant really did this cycle.
    fn truth(&self, t_s: Option<f64>) -> SimTruth {
        let tr = self.plant.truth();
        SimTruth {
            header: Header::default(),
            t_s: t_s.unwrap_or(0.0),
            v_left_mps: tr.wheel_mps[0],
            v_right_mps: tr.wheel_mps[1],
            x_m: tr.x_m,
            y_m: tr.y_m,
            theta_rad: tr.theta_rad,
            odometer_m: tr.odometer_m,
            posture: tr.posture.unwrap_or(Posture::Unknown) as u8,
            lever_locked: tr.lever_locked,
            brake_engaged: tr.brake_engaged,
            user_present: tr.user_present,
            script_done: t_s.is_some() && self.plant.script().done(),
            injected: self.injector.injected(),
            knee_rad: tr.knee_rad,
            hip_rad: tr.hip_rad,
            trunk_pitch_rad: tr.trunk_pitch_rad,
            band_force_n: tr.band_force_n,
            accel_mps2: tr.accel_mps2,
        }
    }

    /// A row of the `--truth` trace; a trace that cannot be written is said once and dropped.
    fn trace(&mut self, msg: &SimTruth, now: u64) {
        let Some(w) = self.truth_csv.as_mut() else {
            return;
        };
        let row = writeln!(
            w,
            "{:.4},{:.5},{:.5},{:.5},{:.5},{:.5},{},{},{},{:.5},{},{:.2},{:.2},{:.2},{:.3},{:.3}",
            msg.t_s,
            msg.v_left_mps,
            msg.v_right_mps,
            msg.x_m,
            msg.y_m,
            msg.theta_rad,
            Posture::from_u8(msg.posture).name(),
            u8::from(msg.lever_locked),
            u8::from(msg.brake_engaged),
            msg.odometer_m,
            self.plant.script().index(),
            msg.knee_rad.to_degrees(),
            msg.hip_rad.to_degrees(),
            msg.trunk_pitch_rad.to_degrees(),
            msg.band_force_n,
            msg.accel_mps2,
        );
        let flushed = if now >= self.next_flush {
            self.next_flush = now + 100_000_000;
            w.flush()
        } else {
            Ok(())
        };
        if let Err(e) = row.and(flushed) {
            tracing::error!("truth trace: {e}; no longer written");
            self.truth_csv = None;
        }
    }
}
