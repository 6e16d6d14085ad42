//! Judging a run: each assertion of the scenario with its measured value and bound, plus the
//! run's figures (topic rates, end-to-end latency, CPU per process). Each assertion is judged
//! where it is declared (`qolo_sim::scenario::assert`); what is here is which assertions a
//! run has, the ones about the run itself (faults injected, recording complete), and the
//! summary.

use qolo_config::Config;
use qolo_msg::{node, SafetyState};
use qolo_sim::scenario::{assert::paper, transitions, Outcome, Report, Scenario, TransitionFigure};
pub use qolo_sim::scenario::{base_speed_mps, FaultRecord};
use serde::Serialize;
use std::collections::BTreeMap;

/// Completes the fault log with the plant faults: each took effect at the first truth sample
/// that marks it injected.
pub fn add_plant_faults(scenario: &Scenario, rec: &Report, log: &mut [Option<FaultRecord>]) {
    for (i, (f, slot)) in scenario.faults.iter().zip(log.iter_mut()).enumerate() {
        if !f.action.by_sim() || slot.is_some() {
            continue;
        }
        // the speed is the one the fault met: the sample before it took effect
        let k = rec.truth.iter().position(|t| t.injected & (1 << i) != 0);
        *slot = k.and_then(|k| {
            let t = rec.truth.get(k)?;
            let before = rec.truth.get(k.saturating_sub(1))?;
            Some(FaultRecord {
                at_ns: t.header.stamp_ns,
                speed_mps: base_speed_mps(before).abs(),
                refused: None,
            })
        });
    }
}

/// Why a fault waiting for the base to move may never have come: the supervisor never armed
/// (a latched fault restored at start, a lean before arming). Empty if it did arm.
fn never_armed(rec: &Report) -> String {
    if rec
        .status_changes
        .iter()
        .any(|s| s.state == SafetyState::Armed as u8)
    {
        return String::new();
    }
    let why: Vec<&str> = rec
        .status_changes
        .last()
        .map(|s| {
            qolo_safety::inhibit_names(s.inhibit)
                .chain(qolo_safety::fault_names(s.latched_faults))
                .collect()
        })
        .unwrap_or_default();
    format!("; the supervisor never armed: [{}]", why.join(", "))
}

/// Figures of the end-to-end latency, torso sample to CAN frame [us].
#[derive(Debug, Serialize, Default)]
pub struct Latency {
    /// 50th percentile [us].
    pub p50_us: f64,
    /// 99th percentile [us].
    pub p99_us: f64,
    /// Maximum [us].
    pub max_us: f64,
    /// Cycles measured.
    pub count: u64,
}

/// The run's summary.
#[derive(Debug, Serialize)]
pub struct Summary {
    /// Every assertion held (and a scenario ran to its end), or no scenario.
    pub passed: bool,
    /// Scenario name.
    pub scenario: Option<String>,
    /// Why the run ended.
    pub outcome: String,
    /// Why the device never drove in a scenario that meant it to (the supervisor never
    /// armed, and what held it): said first, before the assertions it explains.
    pub held_back: Option<String>,
    /// The run judged nothing (latches an earlier run left kept the supervisor from ever
    /// arming): a verdict on it would be about that run, not this one. Why, and what to do.
    pub not_measured: Option<String>,
    /// Assertions.
    pub assertions: Vec<Outcome>,
    /// Messages per second per topic.
    pub rates_hz: BTreeMap<String, f64>,
    /// Torso sample to CAN frame, as measured by the motor process.
    pub latency: Latency,
    /// CPU per process [% of one core].
    pub cpu_percent: BTreeMap<String, f64>,
    /// Restarts per process.
    pub restarts: BTreeMap<String, u32>,
    /// The completed sit-to-stand and stand-to-sit transitions.
    pub transitions: Vec<TransitionFigure>,
    /// Frames the motor process rejected from the wheel bus (unknown id, wrong length).
    pub can_rx_rejected: u32,
    /// The longest silence of a stream that no injected fault silenced [ms].
    pub unexplained_gap_ms: f64,
    /// That silence exceeded the freshness limit: the machine itself stalled (a VM pause, a
    /// starved vCPU), and what was judged is the machine, not the software. The test harness
    /// runs such a scenario once more.
    pub machine_stalled: bool,
}

/// The streams a fault silences on its own: those of the process it stops, and downstream.
fn silenced_by(f: &qolo_sim::scenario::Fault) -> Vec<&'static str> {
    use qolo_msg::Topic;
    use qolo_sim::scenario::FaultAction as A;
    const SENSORS: &[&str] = &[
        qolo_msg::TorsoSample::SERVICE,
        qolo_msg::Switches::SERVICE,
        qolo_msg::Intent::SERVICE,
    ];
    const INTENT: &[&str] = &[qolo_msg::Intent::SERVICE];
    const SAFETY: &[&str] = &[
        qolo_msg::DriveCommand::SERVICE,
        qolo_msg::SafetyStatus::SERVICE,
    ];
    const MOTOR: &[&str] = &[qolo_msg::WheelState::SERVICE];
    const ALL: &[&str] = &[
        qolo_msg::TorsoSample::SERVICE,
        qolo_msg::Switches::SERVICE,
        qolo_msg::Intent::SERVICE,
        qolo_msg::DriveCommand::SERVICE,
        qolo_msg::SafetyStatus::SERVICE,
        qolo_msg::WheelState::SERVICE,
        qolo_msg::SimTruth::SERVICE,
    ];
    let of = |p: Option<&str>| -> &'static [&'static str] {
        match (f.action, p) {
            (A::Kill | A::Stop, Some("sensors")) => SENSORS,
            (A::Kill | A::Stop, Some("intent")) => INTENT,
            (A::Kill | A::Stop, Some("safety")) => SAFETY,
            (A::Kill | A::Stop, Some("motor")) => MOTOR,
            // a machine loaded on purpose stalls everything
            (A::CpuLoad, _) => ALL,
            _ => &[],
        }
    };
    // a double fault silences what either process publishes
    [of(f.process.as_deref()), of(f.with_process.as_deref())].concat()
}

/// What `qolo up` knows of a run besides the recording.
pub struct Run<'a> {
    /// Each scenario fault, if it was injected.
    pub faults: &'a [Option<FaultRecord>],
    /// CPU per process [% of one core].
    pub cpu: &'a [(&'a str, f64)],
    /// Restarts per process.
    pub restarts: &'a [(&'a str, u32)],
    /// False when a scenario's mesh never came up: nothing it asserts was really run.
    pub mesh_ready: bool,
    /// Why the run ended.
    pub outcome: &'a str,
    /// What the latch store held at start and was kept (not a fresh device), if anything.
    pub inherited: Option<&'a crate::launch::latches::Kept>,
    /// The instance (for the command that clears what was inherited).
    pub instance: &'a str,
}

/// Builds the summary of a run.
pub fn summarise(cfg: &Config, scenario: Option<&Scenario>, rec: &Report, run: &Run) -> Summary {
    let Run {
        faults,
        cpu,
        restarts,
        mesh_ready,
        outcome,
        inherited,
        instance,
    } = *run;
    let assertions: Vec<Outcome> = scenario
        .map(|s| {
            s.asserts
                .iter()
                .map(|a| a.judge(cfg, rec, faults))
                .collect()
        })
        .unwrap_or_default();
    let mut assertions = assertions;
    if let Some(s) = scenario {
        for (i, f) in faults.iter().enumerate() {
            if f.is_none() {
                assertions.push(Outcome {
                    name: format!(
                        "fault[{i}] injected ({}{})",
                        s.faults.get(i).map(|f| f.label()).unwrap_or_default(),
                        never_armed(rec)
                    ),
                    passed: false,
                    measured: None,
                    bound: "injected".into(),
                    unit: "",
                });
            }
        }
    }
    let latency = rec
        .heartbeats
        .get(node::MOTOR)
        .map(|h| Latency {
            p50_us: h.latency_p50_ns as f64 / 1e3,
            p99_us: h.latency_p99_ns as f64 / 1e3,
            max_us: h.latency_max_ns as f64 / 1e3,
            count: h.latency_count,
        })
        .unwrap_or_default();
    let mut rates_hz = BTreeMap::new();
    for (topic, r) in &rec.rates {
        rates_hz.insert((*topic).to_string(), (r.hz() * 10.0).round() / 10.0);
    }
    // Only a fault that was injected explains a silence: one whose moment never came (the
    // drive it waits for did not happen, because the machine stalled) explains nothing.
    let silenced: Vec<&str> = scenario
        .map(|s| {
            s.faults
                .iter()
                .enumerate()
                .filter(|(i, _)| faults.get(*i).is_some_and(|r| r.is_some()))
                .flat_map(|(_, f)| silenced_by(f))
                .collect()
        })
        .unwrap_or_default();
    let unexplained_gap_ms = rec
        .rates
        .iter()
        .filter(|(topic, _)| !silenced.contains(*topic))
        .map(|(_, r)| r.max_gap_ns as f64 * 1e-6)
        .fold(0.0, f64::max);
    // A verdict on a recording with holes is no verdict: the stop it did not see may be the
    // one that failed. (Its recorder fell behind: the machine stalled.)
    let lost: u64 = rec.lost.values().sum();
    if scenario.is_some() {
        assertions.push(Outcome {
            name: "recording_complete".into(),
            passed: lost == 0,
            measured: Some(lost as f64),
            bound: "0".into(),
            unit: "samples lost",
        });
    }
    let held_back = scenario
        .filter(|s| s.wants_to_drive())
        .map(|_| never_armed(rec))
        .filter(|w| !w.is_empty())
        .map(|w| {
            let w = w.trim_start_matches("; ").to_string();
            match inherited {
                Some(k) => format!(
                    "{w}: {} kept from an earlier run; `qolo clean --instance {instance} \
                     --latched-faults` forgets them",
                    k.describe()
                ),
                None => w,
            }
        });
    let machine_stalled = unexplained_gap_ms > cfg.safety.stale_ms || lost > 0;
    let not_measured = held_back
        .clone()
        .filter(|_| inherited.is_some())
        .or_else(|| {
            // a failed check on a run the machine stalled in judged the machine: say so
            (machine_stalled && assertions.iter().any(|a| !a.passed)).then(|| {
                format!(
                    "the machine stalled (a stream no fault touched was silent for {:.1} ms; \
                     {lost} samples missing from the live copy): what failed may be the \
                     machine's pause, not the software",
                    unexplained_gap_ms
                )
            })
        });
    Summary {
        passed: mesh_ready && not_measured.is_none() && assertions.iter().all(|a| a.passed),
        scenario: scenario.map(|s| s.name.clone()),
        outcome: outcome.into(),
        held_back,
        not_measured,
        assertions,
        rates_hz,
        latency,
        cpu_percent: cpu
            .iter()
            .map(|(n, c)| ((*n).to_string(), (c * 10.0).round() / 10.0))
            .collect(),
        restarts: restarts
            .iter()
            .map(|(n, r)| ((*n).to_string(), *r))
            .collect(),
        transitions: transitions(&rec.truth),
        can_rx_rejected: rec.wheels.map(|w| w.rx_rejected).unwrap_or(0),
        unexplained_gap_ms: (unexplained_gap_ms * 10.0).round() / 10.0,
        machine_stalled,
    }
}

/// Prints the summary for a person.
pub fn print(s: &Summary) {
    if let Some(name) = &s.scenario {
        match (&s.not_measured, &s.held_back) {
            (Some(why), _) => say!("scenario {name}: NOT MEASURED: {why}"),
            (None, Some(why)) if !s.passed => say!("scenario {name}: FAILED: {why}"),
            _ => say!(
                "scenario {name}: {}",
                if s.passed { "PASSED" } else { "FAILED" }
            ),
        }
        for a in &s.assertions {
            let m = a
                .measured
                .map(|m| format!("{m:.3} {}", a.unit))
                .unwrap_or_else(|| "not measured".into());
            say!(
                "  [{}] {:48} {m:>16}  (bound {})",
                if a.passed { "ok" } else { "FAIL" },
                a.name,
                a.bound
            );
        }
    }
    let rates: Vec<String> = s.rates_hz.iter().map(|(t, r)| format!("{t} {r}")).collect();
    say!("  rates [Hz]: {}", rates.join(", "));
    say!(
        "  latency torso->CAN: p50 {:.0} us, p99 {:.0} us, max {:.0} us over {} cycles",
        s.latency.p50_us,
        s.latency.p99_us,
        s.latency.max_us,
        s.latency.count
    );
    let cpu: Vec<String> = s
        .cpu_percent
        .iter()
        .map(|(n, c)| format!("{n} {c}%"))
        .collect();
    say!("  cpu: {}", cpu.join(", "));
    let restarted: Vec<String> = s
        .restarts
        .iter()
        .filter(|(_, r)| **r > 0)
        .map(|(n, r)| format!("{n} x{r}"))
        .collect();
    if !restarted.is_empty() {
        say!("  restarted: {}", restarted.join(", "));
    }
    for t in &s.transitions {
        let (time, lean) = paper(t.kind);
        say!(
            "  {} at {:.1} s: {:.2} s (paper {} +/- {} s), lean {:+.1} deg at start (paper {:+} +/- {} deg){}",
            t.kind.replace('_', " "),
            t.start_s,
            t.duration_s,
            time.mean,
            time.sd,
            t.lean_deg,
            lean.mean,
            lean.sd,
            if t.inside_paper {
                ""
            } else {
                "  OUTSIDE the paper's range"
            }
        );
    }
    if s.can_rx_rejected > 0 {
        say!("  wheel bus frames rejected: {}", s.can_rx_rejected);
    }
    if s.machine_stalled {
        say!(
            "  the machine stalled: a stream no fault touched was silent for {:.1} ms",
            s.unexplained_gap_ms
        );
    }
}

#[cfg(test)]
mod tests {
    //! What the summary adds to the assertions (each assertion's own judging is tested where
    //! it is declared, in `qolo_sim::scenario::assert`).
    use super::*;
    use qolo_msg::{fault as f, inhibit, Header, SafetyStatus, SimTruth};

    fn status(at_ms: u64, epoch: u64, inhibit: u32, latched: u32) -> SafetyStatus {
        SafetyStatus {
            header: Header {
                seq: 1,
                epoch,
                stamp_ns: at_ms * 1_000_000,
                origin_ns: 0,
            },
            state: if inhibit == 0 {
                SafetyState::Armed as u8
            } else {
                SafetyState::Inhibited as u8
            },
            inhibit,
            latched_faults: latched,
            ..Default::default()
        }
    }

    /// Standing still for 5 s at 400 Hz, with the supervisor's status changes `changes`.
    fn at_rest(status_changes: Vec<SafetyStatus>) -> Report {
        Report {
            truth: (0..2_000)
                .map(|k| SimTruth {
                    header: Header {
                        seq: k + 1,
                        epoch: 1,
                        stamp_ns: k * 2_500_000,
                        origin_ns: 0,
                    },
                    t_s: k as f64 / 400.0,
                    brake_engaged: true,
                    ..Default::default()
                })
                .collect(),
            drive: vec![],
            intent_stamps: vec![],
            status_changes,
            wheels: None,
            commanded: vec![],
            watchdog_onsets: vec![],
            heartbeats: BTreeMap::new(),
            allocations: vec![],
            rates: BTreeMap::new(),
            lost: BTreeMap::new(),
        }
    }

    /// A fault that waits for the base to move and never came says why: the supervisor
    /// never armed, with what held it (the CI failure of a latched fault or a lean too early).
    #[test]
    fn a_fault_never_injected_names_what_kept_the_supervisor_from_arming() {
        let sc = Scenario::from_toml_str(
            "name = \"x\"\nduration_s = 5.0\n[[fault]]\nat_s = 1.0\nwhen_speed_above_mps = 0.25\naction = \"standing_switch_open\"\n",
        )
        .unwrap();
        let held = status(10, 1, inhibit::FAULT_LATCHED, f::STANDING_LOST_LOCKED);
        let run = |changes| {
            let rec = at_rest(changes);
            let s = summarise(
                &Config::default(),
                Some(&sc),
                &rec,
                &Run {
                    faults: &[None],
                    cpu: &[],
                    restarts: &[],
                    mesh_ready: true,
                    outcome: "",
                    inherited: None,
                    instance: "test",
                },
            );
            s.assertions
                .iter()
                .find(|a| a.name.starts_with("fault[0]"))
                .map(|a| a.name.clone())
                .unwrap()
        };
        assert_eq!(
            run(vec![held]),
            "fault[0] injected (StandingSwitchOpen; the supervisor never armed: [fault_latched, standing_lost_locked])"
        );
        // armed once, then the fault's moment never came: no claim about arming
        assert_eq!(
            run(vec![status(10, 1, 0, 0), held]),
            "fault[0] injected (StandingSwitchOpen)"
        );
    }
}
