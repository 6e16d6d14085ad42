//! `qolo replay FILE --check`: re-runs the intent and safety cores on a recording's inputs in
//! the recording's own time and compares their outputs with the recorded ones, sample by
//! sample. Any change of control logic or of a gain shows as the first sample that differs.

use qolo_msg::json::{self, Recorded};
use qolo_msg::*;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;

/// Options of `qolo replay`. Exit status of --check: 0 every compared sample agrees, 1 some
/// differ, 2 the file or config cannot be read, 3 nothing in the file can be compared.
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
    /// Safety cycles that may differ [% of the compared cycles].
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
    pub truth: Vec<SimTruth>,
    /// Messages read.
    pub messages: u64,
    /// Why reading stopped early (a killed logger's cut), if it did.
    pub cut: Option<String>,
    /// Messages that could not be decoded, and the first of them.
    pub undecodable: u64,
    pub first_undecodable: Option<String>,
}

fn push<T: Recorded>(out: &mut Vec<T>, data: &[u8]) -> Result<(), String> {
    let v: Value = serde_json::from_slice(data).map_err(|e| format!("{}: {e}", T::SERVICE))?;
    out.push(json::decode::<T>(v).map_err(|e| e.to_string())?);
    Ok(())
}

/// Reads every message of a recording (as far as it is whole).
fn read_inner(path: &std::path::Path) -> Result<Recording, String> {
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
            t if t == SimTruth::SERVICE => push(&mut rec.truth, data),
            _ => Ok(()),
        };
        if let Err(e) = r {
            // one bad message does not make the file unreadable: counted, and the cores
            // that needed it stop being compared there (their input is missing)
            rec.undecodable += 1;
            rec.first_undecodable
                .get_or_insert(format!("message {}: {e}", rec.messages));
        }
    }
    if rec.messages == 0 {
        if let Some(why) = &rec.cut {
            return Err(format!(
                "{}: not a readable MCAP file: {why}",
                path.display()
            ));
        }
    }
    Ok(rec)
}

/// [`read_inner`], with a panic in a reader of a corrupt file turned into an error.
pub fn read(path: &std::path::Path) -> Result<Recording, String> {
    std::panic::catch_unwind(|| read_inner(path)).unwrap_or_else(|_| {
        Err(format!(
            "{}: the MCAP reader gave up on a corrupt record",
            path.display()
        ))
    })
}

/// What one comparison found.
#[derive(Debug, Default)]
pub struct Compared {
    /// Outputs in the file.
    pub total: u64,
    /// Outputs compared.
    pub samples: u64,
    pub differ: u64,
    /// The first sample that differs: when, and how.
    pub first: Option<String>,
    /// Why some outputs could not be compared (one line per publisher epoch), if any.
    pub unchecked: Vec<String>,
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

/// Where a process's outputs can be compared: from its start (seq 1 in the file) up to the
/// first output or input the file does not have. A core's state depends on every sample it
/// was given, so past a hole the replay cannot know it; it says so instead of guessing.
struct Epochs {
    current: Option<u64>,
    last_seq: u64,
    /// The current epoch is not (or no longer) comparable, and why.
    stopped: Option<String>,
}

impl Epochs {
    fn new() -> Epochs {
        Epochs {
            current: None,
            last_seq: 0,
            stopped: None,
        }
    }
    /// Follows one output; returns whether its process was restarted (a fresh core is due).
    fn follow(&mut self, h: &Header, t_s: f64, out: &mut Compared) -> bool {
        let restarted = self.current != Some(h.epoch);
        if restarted {
            self.finish(out);
            self.current = Some(h.epoch);
            if h.seq > 1 {
                self.stopped = Some(format!(
                    "a process started {t_s:.3} s or earlier, before the file did (its first output in the file is seq {})",
                    h.seq
                ));
            }
        } else if self.stopped.is_none() && h.seq != self.last_seq.wrapping_add(1) {
            self.stop(format!(
                "the file lost {} output(s) at {t_s:.3} s",
                h.seq.saturating_sub(self.last_seq.saturating_add(1))
            ));
        }
        self.last_seq = h.seq;
        restarted
    }
    fn stop(&mut self, why: String) {
        if self.stopped.is_none() {
            self.stopped = Some(why);
        }
    }
    fn finish(&mut self, out: &mut Compared) {
        if let Some(why) = self.stopped.take() {
            out.unchecked.push(why);
        }
    }
}

fn close(a: f64, b: f64) -> bool {
    a == b || (a - b).abs() <= 1e-12 * a.abs().max(b.abs()).max(1.0)
}

/// The intent core on every torso sample the recorded mapper mapped (each intent names its
/// sample by `origin_ns`), compared with the recorded intent. Each publisher (`epoch`: a
/// restarted process, or a rogue beside the real one) is followed on its own.
pub fn check_intent(cfg: &qolo_config::Config, rec: &Recording) -> Compared {
    let t0 = rec.torso.first().map(|t| t.header.stamp_ns).unwrap_or(0);
    let by_stamp: BTreeMap<u64, &TorsoSample> =
        rec.torso.iter().map(|t| (t.header.stamp_ns, t)).collect();
    let mut out = Compared::default();
    let mut runs: BTreeMap<u64, (qolo_intent::Mapper, Epochs)> = BTreeMap::new();
    // publishers whose first intent names no torso sample of the file: not the mapper's
    let mut foreign: BTreeMap<u64, u64> = BTreeMap::new();
    for i in &rec.intent {
        if let Some(n) = foreign.get_mut(&i.header.epoch) {
            *n += 1;
            continue;
        }
        let t_s = i.header.stamp_ns.saturating_sub(t0) as f64 / 1e9;
        let t = by_stamp.get(&i.header.origin_ns);
        if t.is_none() && !runs.contains_key(&i.header.epoch) {
            foreign.insert(i.header.epoch, 1);
            continue;
        }
        out.total += 1;
        let (mapper, epochs) = runs
            .entry(i.header.epoch)
            .or_insert_with(|| (qolo_intent::Mapper::for_mesh(cfg), Epochs::new()));
        epochs.follow(&i.header, t_s, &mut out);
        let Some(t) = t else {
            epochs.stop(format!(
                "the file lacks the torso sample of the intent at {t_s:.3} s"
            ));
            continue;
        };
        if epochs.stopped.is_some() {
            continue;
        }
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
    for (_, (_, mut epochs)) in runs {
        epochs.finish(&mut out);
    }
    for n in foreign.values() {
        out.unchecked.push(format!(
            "{n} intents of a publisher whose samples name no torso sample of the file: not the mapper's (a rogue?), left out"
        ));
    }
    out
}

/// Every sample of a stream by publisher and sequence number: (`epoch`, `seq`) -> sample.
fn index<T: Topic>(v: &[T]) -> std::collections::HashMap<(u64, u64), T> {
    v.iter()
        .map(|m| ((m.header().epoch, m.header().seq), *m))
        .collect()
}

/// The sample a cycle judged: `Ok(None)` if it had none yet (seq 0), `Err` if the file does
/// not have it.
fn judged<T: Topic>(
    by_id: &std::collections::HashMap<(u64, u64), T>,
    seq: u64,
    epoch: u64,
) -> Result<Option<T>, ()> {
    if seq == 0 {
        return Ok(None);
    }
    by_id.get(&(epoch, seq)).copied().map(Some).ok_or(())
}

/// The safety core on the inputs each recorded cycle judged (named by the status's
/// `input_seq` and `input_epoch`), at the cycle's own time (`cycle_ns`), compared with the
/// recorded command and status.
pub fn check_safety(cfg: &qolo_config::Config, rec: &Recording) -> Compared {
    let t0 = rec.torso.first().map(|t| t.header.stamp_ns).unwrap_or(0);
    // a cycle is a status with the command of the same stamp (a rogue's commands have none)
    let drive: BTreeMap<u64, &DriveCommand> =
        rec.drive.iter().map(|d| (d.header.stamp_ns, d)).collect();
    let mut out = Compared::default();
    let mut sup = qolo_safety::Supervisor::new(cfg.safety.clone());
    let mut epochs = Epochs::new();
    let mut previous_latched: Option<u32> = None;
    let (switches_by_id, intent_by_id, wheels_by_id) =
        (index(&rec.switches), index(&rec.intent), index(&rec.wheels));
    for s in &rec.status {
        out.total += 1;
        let now = s.cycle_ns;
        let t_s = s.header.stamp_ns.saturating_sub(t0) as f64 / 1e9;
        if epochs.follow(&s.header, t_s, &mut out) {
            // A (re)started supervisor restores what its predecessor kept latched (the latch
            // file): the last latched set of the run before, or for the file's first run,
            // the best guess there is, its own first one.
            // A predecessor whose store was failing (`latch_store` not kept) left only what its
            // last good write held, which the file does not say: then the run's own first.
            sup = qolo_safety::Supervisor::new(cfg.safety.clone());
            sup.restore_latched(previous_latched.unwrap_or(s.latched_faults));
        }
        previous_latched =
            (s.latch_store & qolo_msg::LATCH_STORE_NOT_KEPT == 0).then_some(s.latched_faults);
        if s.cycle_ns == 0 {
            epochs.stop(format!(
                "the status at {t_s:.3} s does not say what its cycle judged (recorded before cycle_ns existed)"
            ));
        }
        let [seq_s, seq_i, seq_w] = s.input_seq;
        let [ep_s, ep_i, ep_w] = s.input_epoch;
        let inputs = (
            judged(&switches_by_id, seq_s, ep_s),
            judged(&intent_by_id, seq_i, ep_i),
            judged(&wheels_by_id, seq_w, ep_w),
        );
        let Some(d) = drive.get(&s.header.stamp_ns) else {
            epochs.stop(format!(
                "the file lacks the drive command of the cycle at {t_s:.3} s"
            ));
            continue;
        };
        let (Ok(switches), Ok(intent), Ok(wheels)) = inputs else {
            epochs.stop(format!(
                "the file lacks an input the cycle at {t_s:.3} s judged"
            ));
            continue;
        };
        if epochs.stopped.is_some() {
            continue;
        }
        let o = sup.step(
            &qolo_safety::Inputs {
                switches,
                intent,
                wheels,
                // what the cycle saw of its latch store, as it recorded it
                store: qolo_safety::StoreView::from_bits(s.latch_store),
            },
            now,
        );
        // a cycle the store could not record engaging went out withheld, as the loop does it
        let o = if s.latch_store & qolo_msg::LATCH_STORE_WITHHELD != 0 {
            o.withheld()
        } else {
            o
        };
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
        out.note(t0, s.header.stamp_ns, diffs);
    }
    epochs.finish(&mut out);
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
        Some(p) => qolo_mesh::load_config(Some(p)).map_err(String::from),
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
    if let Some(first) = &rec.first_undecodable {
        say!(
            "  {} message(s) could not be decoded; the first: {first}",
            rec.undecodable
        );
    }
    if rec.intent.is_empty() || rec.drive.is_empty() {
        eprintln!("qolo replay: nothing to check: the file has no intents or no drive commands");
        return ExitCode::from(3);
    }
    let intent = check_intent(&cfg, &rec);
    let safety = check_safety(&cfg, &rec);
    let pct = |c: &Compared| 100.0 * c.differ as f64 / c.samples.max(1) as f64;
    let mut ok = true;
    let mut nothing = true;
    for (what, c, allowed) in [
        ("intent", &intent, 0.0),
        ("safety", &safety, args.safety_tolerance_pct),
    ] {
        let pass = pct(c) <= allowed;
        ok &= pass;
        nothing &= c.samples == 0;
        say!(
            "  {what}: {} of {} compared, {} differ ({:.3} %, allowed {allowed} %): {}{}",
            c.samples,
            c.total,
            c.differ,
            pct(c),
            if c.samples == 0 {
                "nothing comparable"
            } else if pass {
                "same"
            } else {
                "DIFFERENT"
            },
            c.first
                .as_ref()
                .map(|f| format!("; first {f}"))
                .unwrap_or_default()
        );
        for u in &c.unchecked {
            say!("    not compared: {u}");
        }
    }
    if ok && nothing {
        eprintln!(
            "qolo replay: nothing in this file can be checked (it starts after the control processes did, or lost their outputs)"
        );
        ExitCode::from(3)
    } else if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    }
}
