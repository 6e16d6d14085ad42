//! `qolo-intent`: maps every torso sample to a velocity intent. `qolo-intent eval` maps lines
//! of channel voltages from stdin, for checking and tuning without the mesh.

// Heartbeats carry the allocation count: the steady loop must make none.
qolo_mesh::count_allocations!();

use clap::{Parser, Subcommand};
use qolo_config::{CalibrationConfig, IntentConfig, Profile, CHANNELS};
use qolo_intent::Mapper;
use qolo_mesh::{
    load_or_exit, now_ns, run_loop, CommonArgs, Cycle, HeartbeatTx, LoopStats, Mesh, MeshError,
    NodeLoop, Pub, Sub,
};
use qolo_msg::{node, Intent, TorsoSample};
use std::io::{BufRead, Write};
use std::process::ExitCode;
use std::time::Duration;

#[derive(Parser)]
#[command(version, about = "Qolo intention mapper: torso pressure to [v, omega]")]
struct Cli {
    #[command(flatten)]
    common: CommonArgs,
    #[command(subcommand)]
    cmd: Option<Cmd>,
}

#[derive(Subcommand)]
enum Cmd {
    /// Map lines of 10 channel voltages [mV] (bar order 0..9, before calibration) from stdin to
    /// lines `v omega` [m/s rad/s] on stdout, with the profile's default calibration.
    Eval {
        /// `smooth` or `lasa-2019`.
        #[arg(long, default_value = "lasa-2019", value_parser = parse_profile)]
        profile: Profile,
        /// Sample period assumed between lines [ms] (the smooth profile filters over time).
        #[arg(long, default_value_t = 2.5)]
        period_ms: f64,
    },
}

fn parse_profile(s: &str) -> Result<Profile, String> {
    match s {
        "lasa-2019" => Ok(Profile::Lasa2019),
        "smooth" => Ok(Profile::Smooth),
        _ => Err(format!("unknown profile {s:?}: use smooth or lasa-2019")),
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.cmd {
        Some(Cmd::Eval { profile, period_ms }) => eval(profile, period_ms),
        None => {
            let cfg = load_or_exit(&cli.common, "qolo-intent");
            qolo_mesh::init_tracing(node::INTENT);
            if cli.common.realtime {
                if let Err(e) = qolo_mesh::config::realtime(node::INTENT, &cfg) {
                    tracing::error!("{e}");
                    return ExitCode::FAILURE;
                }
            }
            match run(&cfg, &cli.common.instance) {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => {
                    tracing::error!("{e}");
                    ExitCode::FAILURE
                }
            }
        }
    }
}

fn eval(profile: Profile, period_ms: f64) -> ExitCode {
    if !(period_ms.is_finite() && period_ms > 0.0) {
        eprintln!("qolo-intent eval: --period-ms must be a positive number, got {period_ms}");
        return ExitCode::from(2);
    }
    let cal = CalibrationConfig::default();
    let mut mapper = Mapper::new(&IntentConfig {
        profile,
        ..IntentConfig::default()
    });
    let stdin = std::io::stdin();
    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
    let mut t_ns = 0u64;
    for (n, line) in stdin.lock().lines().enumerate() {
        let line = match line {
            Ok(l) => l,
            Err(e) => {
                eprintln!("qolo-intent eval: reading stdin: {e}");
                return ExitCode::from(2);
            }
        };
        if line.trim().is_empty() || line.trim_start().starts_with('#') {
            continue;
        }
        let values: Result<Vec<f64>, _> = line.split_whitespace().map(str::parse::<f64>).collect();
        let mv = match values {
            Ok(v) if v.len() == CHANNELS && v.iter().all(|x| x.is_finite()) => v,
            Ok(v) if v.len() != CHANNELS => {
                eprintln!(
                    "qolo-intent eval: line {}: expected {CHANNELS} voltages in mV, got {}",
                    n + 1,
                    v.len()
                );
                return ExitCode::from(2);
            }
            _ => {
                eprintln!("qolo-intent eval: line {}: every value must be a finite number in mV: {line:?}", n + 1);
                return ExitCode::from(2);
            }
        };
        let mut pressure = [0.0; CHANNELS];
        for (i, (p, u)) in pressure.iter_mut().zip(mv.iter()).enumerate() {
            *p = cal.pressure(i, *u);
        }
        let m = mapper.step(&pressure, 0x3FF, t_ns);
        t_ns += (period_ms * 1e6) as u64;
        if writeln!(out, "{} {}", m.v_mps, m.omega_radps).is_err() {
            return ExitCode::SUCCESS; // stdout closed (e.g. piped into head)
        }
    }
    let _ = out.flush();
    ExitCode::SUCCESS
}

fn run(cfg: &qolo_config::Config, instance: &str) -> Result<(), Box<dyn std::error::Error>> {
    // Only our sensors' sealed samples are mapped; our intents are sealed for the supervisor.
    let key = qolo_mesh::load_command_key()?;
    let mesh = Mesh::join(node::INTENT, instance, &cfg.mesh)?;
    let mut node = IntentNode {
        torso: mesh.sealed_subscriber::<TorsoSample>(4, true, &key)?,
        intent: mesh.sealed_publisher::<Intent>(&key)?,
        mapper: Mapper::for_mesh(cfg),
        late_ns: 2 * cfg.mesh.period_ns(),
    };
    let mut heartbeat = HeartbeatTx::new(&mesh, cfg.mesh.heartbeat_hz)?;
    tracing::info!(profile = ?cfg.intent.profile, "intent running");
    Ok(run_loop(&mut node, &mut heartbeat, &|| mesh.running())?)
}

/// The mapper between the torso samples and the intents.
struct IntentNode {
    torso: Sub<TorsoSample>,
    intent: Pub<Intent>,
    mapper: Mapper,
    /// A sample older than this when we take it counts as our own deadline miss [ns].
    late_ns: u64,
}

impl NodeLoop for IntentNode {
    type Error = MeshError;

    fn wait(&mut self, _: &dyn Fn() -> bool) {
        // Woken by each torso sample; the timeout only keeps the heartbeat going without one.
        self.torso.wait(Duration::from_millis(50));
    }

    fn cycle(&mut self, now: u64, stats: &mut LoopStats) -> Result<Cycle, MeshError> {
        let Some(rx) = self.torso.latest() else {
            return Ok(Cycle::Idle);
        };
        let t = rx.msg;
        // our own lateness, not our input's: how long the sample waited for us
        if now.saturating_sub(t.header.stamp_ns) > self.late_ns {
            stats.deadline_misses += 1;
        }
        if rx.restarted {
            tracing::warn!("sensors restarted");
        }
        let m = self
            .mapper
            .step(&t.pressure, t.valid_mask, t.header.stamp_ns);
        self.intent.publish(m.intent(t.header.stamp_ns), now_ns())?;
        stats
            .latency
            .record(now_ns().saturating_sub(t.header.stamp_ns));
        Ok(Cycle::Ran)
    }

    /// Nothing of ours moves anything: the supervisor sees our intents go stale and stops.
    fn exit(&mut self, _: Option<&MeshError>) {
        tracing::info!("intent stopped");
    }
}
