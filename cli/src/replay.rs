//! `qolo replay FILE --check`: re-runs the intent and safety cores on a recording's inputs in
//! the recording's own time and compares their outputs with the recorded ones, sample by
//! sample. Any change of control logic or of a gain shows as the first sample that differs.

use qolo_msg::json::{self, Recorded};
use qolo_msg::*;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;

/// Options of `qolo replay`.
#[derive(Debug, Clone, clap::Args)]
pub struct ReplayArgs {
    /// The recording (an MCAP file written by qolo-logger; a killed logger's file is read up
    /// to its last whole chunk).
    pub file: PathBuf,
    /// Re-run the intent and safety cores on the recorded inputs and compare (required for
    /// now: republishing onto a mesh is not built yet).
    #[arg(long)]
    pub check: bool,
    /// Config to replay with (default: the config recorded in the file). A config with other
    /// gains or limits than the recorded run's makes the check fail where they matter.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Safety cycles that may differ [% of cycles]: where an input the cycle judged is not
    /// in the file (before the logger started, or lost by it).
    #[arg(long, default_value_t = 0.0)]
    pub safety_tolerance_pct: f64,
}

/// A recording, decoded.
#[derive(Default)]
pub struct Recording {
    pub metadata: BTreeMap<String, String>,
    pub torso: Vec<TorsoSample>,
    pub switches: Vec<Switches>,
    pub intent: Vec<Intent>,
    pub drive: Vec<DriveCommand>,
    pub status: Vec<SafetyStatus>,
    pub wheels: Vec<WheelState>,
    /// Messages read.
    pub messages: u64,
    /// Why reading stopped early (a killed logger's cut), if it did.
    pub cut: Option<String>,
}

fn push<T: Recorded>(out: &mut Vec<T>, data: &[u8]) -> Result<(), String> {
    let v: Value = serde_json::from_slice(data).map_err(|e| format!("{}: {e}", T::SERVICE))?;
    out.push(json::decode::<T>(v).map_err(|e| e.to_string())?);
    Ok(())
}

/// Reads every message of a recording (as far as it is whole).
pub fn read(path: &std::path::Path) -> Result<Recording, String> {
    use mcap::read::Options;
    let buf = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut rec = Recording::default();
    let options = Options::IgnoreEndMagic | Options::ValidateChunkCrcs;
    let linear = mcap::read::LinearReader::new_with_options(&buf, options)
        .map_err(|e| format!("{}: not an MCAP file: {e}", path.display()))?;
    for r in linear {
        match r {
            Ok(mcap::records::Record::Metadata(m)) if m.name == "qolo" => rec.metadata = m.metadata,
            Ok(_) => {}
            Err(_) => break,
        }
    }
    let stream = mcap::MessageStream::new_with_options(&buf, options)
        .map_err(|e| format!("{}: not an MCAP file: {e}", path.display()))?;
    for m in stream {
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                rec.cut = Some(e.to_string());
                break;
            }
        };
        rec.messages += 1;
        let topic = m.channel.topic.trim_start_matches('/');
        let data = &m.data;
        let r = match topic {
            t if t == TorsoSample::SERVICE => push(&mut rec.torso, data),
            t if t == Switches::SERVICE => push(&mut rec.switches, data),
            t if t == Intent::SERVICE => push(&mut rec.intent, data),
            t if t == DriveCommand::SERVICE => push(&mut rec.drive, data),
            t if t == SafetyStatus::SERVICE => push(&mut rec.status, data),
            t if t == WheelState::SERVICE => push(&mut rec.wheels, data),
            _ => Ok(()),
        };
        r.map_err(|e| format!("{}: message {}: {e}", path.display(), rec.messages))?;
    }
    Ok(rec)
}

/// What one comparison found.
#[derive(Debug, Default)]
pub struct Compared {
    pub samples: u64,
    pub differ: u64,
    /// The first sample that differs: when, and how.
    pub first: Option<String>,
}

impl Compared {
    fn note(&mut self, t0_ns: u64, stamp_ns: u64, diffs: Vec<String>) {
        self.samples += 1;
        if !diffs.is_empty() {
            self.differ += 1;
            if self.first.is_none() {
                self.first = Some(format!(
                    "at {:.3} s: {}",
                    stamp_ns.saturating_sub(t0_ns) as f64 / 1e9,
                    diffs.join(", ")
                ));
            }
        }
    }
}

fn close(a: f64, b: f64) -> bool {
    a == b || (a - b).abs() <= 1e-12 * a.abs().max(b.abs()).max(1.0)
}

/// The intent core on every torso sample the recorded mapper mapped (each intent names its
/// sample by `origin_ns`), compared with the recorded intent.
pub fn check_intent(cfg: &qolo_config::Config, rec: &Recording) -> Compared {
    let t0 = rec.torso.first().map(|t| t.header.stamp_ns).unwrap_or(0);
    let by_stamp: BTreeMap<u64, &TorsoSample> =
        rec.torso.iter().map(|t| (t.header.stamp_ns, t)).collect();
    let mut out = Compared::default();
    let mut mapper = qolo_intent::Mapper::new(&cfg.intent);
    let mut epoch = None;
    for i in &rec.intent {
        // a restarted intent process starts with a fresh mapper
        if epoch != Some(i.header.epoch) {
            epoch = Some(i.header.epoch);
            mapper = qolo_intent::Mapper::new(&cfg.intent);
        }
        let Some(t) = by_stamp.get(&i.header.origin_ns) else {
            continue; // its torso sample is not in the file (before the logger started)
        };
        let m = mapper.step(&t.pressure, t.valid_mask, t.header.stamp_ns);
        let mut d = Vec::new();
        for (what, rec_v, new_v) in [
            ("v_mps", i.v_mps, m.v_mps),
            ("omega_radps", i.omega_radps, m.omega_radps),
            ("cop", i.cop, m.cop),
            ("drive_pressure", i.drive_pressure, m.drive_pressure),
        ] {
            if !close(rec_v, new_v) {
                d.push(format!("{what} recorded {rec_v} replayed {new_v}"));
            }
        }
        if i.region != m.region as u8 || i.flags != m.flags {
            d.push(format!(
                "region/flags recorded {}/{} replayed {}/{}",
                i.region, i.flags, m.region as u8, m.flags
            ));
        }
        out.note(t0, i.header.stamp_ns, d);
    }
    out
}

/// The sample of `v` with `seq`, the newest such stamped before `t_ns` (0: none), moving the
/// cursor `k` forward.
fn judged<T: Topic>(v: &[T], k: &mut usize, t_ns: u64, seq: u64) -> Option<T> {
    while v.get(*k).is_some_and(|m| m.header().stamp_ns <= t_ns) {
        *k += 1;
    }
    if seq == 0 {
        return None;
    }
    // inputs arrive in order: the one judged is among the newest few
    v.get(k.saturating_sub(64)..*k)?
        .iter()
        .rev()
        .find(|m| m.header().seq == seq)
        .copied()
}

/// The safety core on the inputs each recorded cycle judged (named by the status's
/// `input_seq`), at the cycle's own time (`cycle_ns`), compared with the recorded command
/// and status.
pub fn check_safety(cfg: &qolo_config::Config, rec: &Recording) -> Compared {
    let t0 = rec.torso.first().map(|t| t.header.stamp_ns).unwrap_or(0);
    // a cycle is a command with the status of the same stamp (a rogue's commands have none)
    let status: BTreeMap<u64, &SafetyStatus> =
        rec.status.iter().map(|s| (s.header.stamp_ns, s)).collect();
    let mut out = Compared::default();
    let mut sup: Option<qolo_safety::Supervisor> = None;
    let mut epoch = None;
    let (mut ks, mut ki, mut kw) = (0, 0, 0);
    for d in &rec.drive {
        let Some(s) = status.get(&d.header.stamp_ns) else {
            continue;
        };
        let now = s.cycle_ns;
        let [seq_s, seq_i, seq_w] = s.input_seq;
        let inputs = qolo_safety::Inputs {
            switches: judged(&rec.switches, &mut ks, now, seq_s),
            intent: judged(&rec.intent, &mut ki, now, seq_i),
            wheels: judged(&rec.wheels, &mut kw, now, seq_w),
        };
        if epoch != Some(d.header.epoch) {
            // a (re)started supervisor: it restored what the file kept latched
            epoch = Some(d.header.epoch);
            let mut fresh = qolo_safety::Supervisor::new(cfg.safety.clone());
            fresh.restore_latched(s.latched_faults);
            sup = Some(fresh);
        }
        let Some(sup) = sup.as_mut() else { continue };
        let o = sup.step(&inputs, now);
        let mut diffs = Vec::new();
        if d.mode != o.mode as u8 || d.brake_release != o.brake_release {
            diffs.push(format!(
                "mode/brake recorded {}/{} replayed {}/{}",
                d.mode, d.brake_release, o.mode as u8, o.brake_release
            ));
        }
        if !close(d.v_mps, o.v_mps) || !close(d.omega_radps, o.omega_radps) {
            diffs.push(format!(
                "command recorded {}/{} replayed {}/{}",
                d.v_mps, d.omega_radps, o.v_mps, o.omega_radps
            ));
        }
        if s.state != o.state as u8 || s.posture != o.posture as u8 {
            diffs.push(format!(
                "state/posture recorded {}/{} replayed {}/{}",
                s.state, s.posture, o.state as u8, o.posture as u8
            ));
        }
        if s.inhibit != o.inhibit {
            diffs.push(format!(
                "inhibit recorded [{}] replayed [{}]",
                names_of(s.inhibit, &inhibit::NAMES)
                    .collect::<Vec<_>>()
                    .join(" "),
                names_of(o.inhibit, &inhibit::NAMES)
                    .collect::<Vec<_>>()
                    .join(" ")
            ));
        }
        if s.active_faults != o.active_faults || s.latched_faults != o.latched_faults {
            diffs.push(format!(
                "faults recorded [{}] replayed [{}]",
                names_of(s.active_faults | s.latched_faults, &fault::NAMES)
                    .collect::<Vec<_>>()
                    .join(" "),
                names_of(o.active_faults | o.latched_faults, &fault::NAMES)
                    .collect::<Vec<_>>()
                    .join(" ")
            ));
        }
        out.note(t0, now, diffs);
    }
    out
}

pub fn run(args: ReplayArgs) -> ExitCode {
    if !args.check {
        eprintln!("qolo replay: only --check is built so far (republishing onto a mesh is not)");
        return ExitCode::from(2);
    }
    if !(0.0..=100.0).contains(&args.safety_tolerance_pct) {
        eprintln!(
            "qolo replay: --safety-tolerance-pct {} is outside 0..=100",
            args.safety_tolerance_pct
        );
        return ExitCode::from(2);
    }
    let rec = match read(&args.file) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("qolo replay: {e}");
            return ExitCode::from(2);
        }
    };
    let cfg = match &args.config {
        Some(p) => qolo_mesh::load_config(Some(p)),
        None => match rec.metadata.get("config") {
            Some(text) if !text.is_empty() => qolo_config::Config::from_toml_str(text)
                .map_err(|e| format!("the recorded config: {e}")),
            _ => Ok(qolo_config::Config::default()),
        },
    };
    let cfg = match cfg {
        Ok(c) => c,
        Err(e) => {
            eprintln!("qolo replay: {e}");
            return ExitCode::from(2);
        }
    };
    say!(
        "qolo replay: {}: {} messages{}; config {}",
        args.file.display(),
        rec.messages,
        rec.cut
            .as_ref()
            .map(|c| format!(" (file ends early: {c})"))
            .unwrap_or_default(),
        args.config
            .as_ref()
            .map(|p| p.display().to_string())
            .unwrap_or_else(|| "as recorded".into())
    );
    if rec.intent.is_empty() || rec.drive.is_empty() {
        eprintln!("qolo replay: nothing to check: the file has no intents or no drive commands");
        return ExitCode::from(2);
    }
    let intent = check_intent(&cfg, &rec);
    let safety = check_safety(&cfg, &rec);
    let pct = |c: &Compared| 100.0 * c.differ as f64 / c.samples.max(1) as f64;
    let mut ok = true;
    for (what, c, allowed) in [
        ("intent", &intent, 0.0),
        ("safety", &safety, args.safety_tolerance_pct),
    ] {
        let pass = c.samples > 0 && pct(c) <= allowed;
        ok &= pass;
        say!(
            "  {what}: {} samples compared, {} differ ({:.3} %, allowed {allowed} %): {}{}",
            c.samples,
            c.differ,
            pct(c),
            if pass { "same" } else { "DIFFERENT" },
            c.first
                .as_ref()
                .map(|f| format!("; first {f}"))
                .unwrap_or_default()
        );
    }
    if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    }
}
