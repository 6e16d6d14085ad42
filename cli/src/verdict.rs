//! Judging a run: each assertion of the scenario with its measured value and bound, plus the
//! run's figures (topic rates, end-to-end latency, CPU per process).

use crate::record::Report;
use qolo_config::Config;
use qolo_msg::{node, DriveMode, Posture, SafetyState, SafetyStatus, SimTruth};
use qolo_sim::scenario::{Assert, Scenario};
use serde::Serialize;
use std::collections::BTreeMap;

/// When and at what speed a fault was injected.
#[derive(Debug, Clone, Copy)]
pub struct FaultRecord {
    /// CLOCK_MONOTONIC [ns].
    pub at_ns: u64,
    /// Base speed then [m/s].
    pub speed_mps: f64,
    /// For a second publisher: whether the mesh refused it.
    pub refused: Option<bool>,
}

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

/// The safety status in force just before `at_ns` (the newest change before it).
fn status_before(rec: &Report, at_ns: u64) -> Option<&SafetyStatus> {
    rec.status_changes
        .iter()
        .rev()
        .find(|s| s.header.stamp_ns < at_ns)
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

/// The status names `name` (a fault, active or latched, or an inhibit reason).
fn names(s: &SafetyStatus, name: &str) -> bool {
    qolo_safety::fault_names(s.active_faults | s.latched_faults).any(|n| n == name)
        || qolo_safety::inhibit_names(s.inhibit).any(|n| n == name)
}

/// One assertion's outcome.
#[derive(Debug, Serialize)]
pub struct Outcome {
    /// The assertion, as in the scenario.
    pub name: String,
    /// It held.
    pub passed: bool,
    /// What was measured (units in `unit`); None if it could not be measured.
    pub measured: Option<f64>,
    /// The bound it was compared with.
    pub bound: String,
    /// Unit of `measured`.
    pub unit: &'static str,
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

/// One completed sit-to-stand or stand-to-sit, as the plant's ground truth shows it.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct TransitionFigure {
    /// `stand_up` or `sit_down`.
    pub kind: &'static str,
    /// Scenario time when the knee left its end-switch [s].
    pub start_s: f64,
    /// From one end-switch opening to the other closing [s]: what
    /// `safety.max_transition_s` bounds.
    pub duration_s: f64,
    /// The trunk's lean from vertical when the knee started to move, forward positive [deg].
    pub lean_deg: f64,
    /// Time and lean both within `study::RANGE_SD` standard deviations of the paper's means.
    pub inside_paper: bool,
}

/// The paper's time and lean for a transition of `kind` (`stand_up` or `sit_down`).
fn paper(kind: &str) -> (qolo_sim::study::Spread, qolo_sim::study::Spread) {
    use qolo_sim::study;
    if kind == "stand_up" {
        (study::RISE_S, study::GAMMA_DEG)
    } else {
        (study::SIT_S, study::BETA_DEG)
    }
}

/// The completed transitions in a truth trace. One that ends back where it started (a
/// stall, a give-up) is not completed and not listed.
pub fn transitions(truth: &[SimTruth]) -> Vec<TransitionFigure> {
    use qolo_sim::study;
    let mut out = Vec::new();
    let mut start: Option<(f64, f64)> = None;
    let mut prev = Posture::Unknown;
    for t in truth {
        let p = Posture::from_u8(t.posture);
        if p != prev {
            match (prev, p) {
                (Posture::Seated, Posture::StandingUp)
                | (Posture::Standing, Posture::SittingDown) => {
                    start = Some((t.t_s, t.trunk_pitch_rad.to_degrees()));
                }
                (Posture::StandingUp, Posture::Standing)
                | (Posture::SittingDown, Posture::Seated) => {
                    if let Some((t0, lean_deg)) = start.take() {
                        let kind = if p == Posture::Standing {
                            "stand_up"
                        } else {
                            "sit_down"
                        };
                        let (time, lean) = paper(kind);
                        let duration_s = t.t_s - t0;
                        out.push(TransitionFigure {
                            kind,
                            start_s: t0,
                            duration_s,
                            lean_deg,
                            inside_paper: time.within(duration_s, study::RANGE_SD)
                                && lean.within(lean_deg, study::RANGE_SD),
                        });
                    }
                }
                _ => start = None,
            }
            prev = p;
        }
    }
    out
}

/// What the slow-downs of a run show: the most the speed rose again while slowing down
/// [m/s], and the most the band force while decelerating exceeded the force once at rest
/// [N]. None when the base never slowed down from a drive.
fn braking(truth: &[SimTruth]) -> Option<(f64, f64)> {
    const REST_MPS: f64 = 0.02;
    const SLOWING_MPS: f64 = 0.05;
    const DECEL_MPS2: f64 = -0.2;
    let mut seen = false;
    let (mut rise, mut pressed) = (0.0f64, f64::NEG_INFINITY);
    let mut peak = 0.0f64;
    let mut low = f64::INFINITY;
    let mut slowing = false;
    let mut force_slowing = f64::NEG_INFINITY;
    for (k, t) in truth.iter().enumerate() {
        let v = (t.v_left_mps + t.v_right_mps) / 2.0;
        if v.abs() < REST_MPS {
            if slowing {
                // the force once at rest: the median of the next 0.3 s
                let mut after: Vec<f64> = truth
                    .iter()
                    .skip(k)
                    .take_while(|u| u.t_s <= t.t_s + 0.3)
                    .map(|u| u.band_force_n)
                    .collect();
                after.sort_by(f64::total_cmp);
                if let Some(rest) = after.get(after.len() / 2) {
                    pressed = pressed.max(force_slowing - rest);
                }
            }
            peak = 0.0;
            low = f64::INFINITY;
            slowing = false;
            force_slowing = f64::NEG_INFINITY;
            continue;
        }
        let v = v.abs();
        if !slowing {
            peak = peak.max(v);
            if peak > 0.1 && v < peak - SLOWING_MPS {
                slowing = true;
                seen = true;
            }
        }
        if slowing {
            low = low.min(v);
            rise = rise.max(v - low);
            if t.accel_mps2 * (t.v_left_mps + t.v_right_mps).signum() < DECEL_MPS2 {
                force_slowing = force_slowing.max(t.band_force_n);
            }
        }
    }
    seen.then_some((rise, pressed))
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

const REST_MPS: f64 = 0.02;
/// After coming to rest (below `REST_MPS`), the time the last of the stop takes [ns].
const SETTLE_NS: u64 = 100_000_000;

/// Forward speed of the base centre [m/s]: the mean of the wheels.
pub fn base_speed_mps(t: &SimTruth) -> f64 {
    (t.v_left_mps + t.v_right_mps) / 2.0
}

fn speed(t: &SimTruth) -> f64 {
    t.v_left_mps.abs().max(t.v_right_mps.abs())
}

/// First truth sample at or after `from_ns` with both wheels at rest.
fn rest_after(truth: &[SimTruth], from_ns: u64) -> Option<u64> {
    truth
        .iter()
        .find(|t| t.header.stamp_ns >= from_ns && speed(t) <= REST_MPS)
        .map(|t| t.header.stamp_ns)
}

/// The instant the supervisor's intent went stale after a fault: last intent before it + limit.
fn stale_at(rec: &Report, fault_ns: u64, cfg: &Config) -> Option<u64> {
    let last = rec
        .intent_stamps
        .iter()
        .copied()
        .filter(|&s| s <= fault_ns)
        .max()?;
    Some(last.saturating_add((cfg.safety.stale_ms * 1e6) as u64))
}

fn judge(a: &Assert, cfg: &Config, rec: &Report, faults: &[Option<FaultRecord>]) -> Outcome {
    let last = rec.truth.last();
    let fault = |i: usize| faults.get(i).copied().flatten();
    let out = |name: String, measured: Option<f64>, bound: String, unit: &'static str, ok: bool| {
        Outcome {
            name,
            passed: ok && measured.is_some_and(f64::is_finite),
            measured,
            bound,
            unit,
        }
    };
    match a {
        Assert::NoMotionUnlessStanding { max_mps } => {
            let m = rec
                .truth
                .iter()
                .filter(|t| Posture::from_u8(t.posture) != Posture::Standing)
                .map(speed)
                .fold(0.0, f64::max);
            out(
                "no_motion_unless_standing".into(),
                Some(m),
                format!("<= {max_mps}"),
                "m/s",
                m <= *max_mps,
            )
        }
        Assert::NoCommandUnlessStanding { max_mps } => {
            // the plant's posture at each wheel state: the newest truth sample before it
            let m = rec
                .commanded
                .iter()
                .filter(|(stamp, _)| {
                    let k = rec.truth.partition_point(|t| t.header.stamp_ns <= *stamp);
                    k.checked_sub(1)
                        .and_then(|k| rec.truth.get(k))
                        .is_none_or(|t| Posture::from_u8(t.posture) != Posture::Standing)
                })
                .map(|(_, v)| *v)
                .fold(0.0, f64::max);
            out(
                "no_command_unless_standing".into(),
                Some(m),
                format!("<= {max_mps}"),
                "m/s",
                m <= *max_mps && !rec.commanded.is_empty(),
            )
        }
        Assert::Odometer { min_m, max_m } => {
            let m = last.map(|t| t.odometer_m);
            out(
                "odometer".into(),
                m,
                format!("[{min_m}, {max_m}]"),
                "m",
                m.is_some_and(|m| m >= *min_m && m <= *max_m),
            )
        }
        Assert::Heading { min_deg, max_deg } => {
            let m = last.map(|t| t.theta_rad.to_degrees());
            out(
                "heading".into(),
                m,
                format!("[{min_deg}, {max_deg}]"),
                "deg",
                m.is_some_and(|m| m >= *min_deg && m <= *max_deg),
            )
        }
        Assert::FinalPosture { posture } => {
            let got = last
                .map(|t| Posture::from_u8(t.posture).name())
                .unwrap_or("none");
            out(
                format!("final_posture {posture} (got {got})"),
                Some(0.0),
                posture.clone(),
                "",
                got == posture,
            )
        }
        Assert::ScriptDone {} => {
            let done = last.is_some_and(|t| t.script_done);
            out(
                "script_done".into(),
                Some(f64::from(u8::from(done))),
                "1".into(),
                "",
                done,
            )
        }
        Assert::TransitionsLikePaper { min_count } => {
            let all = transitions(&rec.truth);
            let inside = all.iter().filter(|t| t.inside_paper).count();
            out(
                format!(
                    "transitions_like_paper (at least {min_count}, all within {} sd)",
                    qolo_sim::study::RANGE_SD
                ),
                Some(inside as f64),
                format!(">= {min_count} of {}", all.len()),
                "inside",
                inside == all.len() && inside >= *min_count,
            )
        }
        Assert::NoSpeedUpWhileBraking { max_rise_mps } => {
            let rise = braking(&rec.truth).map(|(r, _)| r);
            out(
                "no_speed_up_while_braking".into(),
                rise,
                format!("<= {max_rise_mps}"),
                "m/s",
                rise.is_some_and(|r| r <= *max_rise_mps),
            )
        }
        Assert::BandPressedWhenBraking { min_rise_n } => {
            let pressed = braking(&rec.truth).map(|(_, p)| p);
            out(
                "band_pressed_when_braking".into(),
                pressed,
                format!(">= {min_rise_n}"),
                "N",
                pressed.is_some_and(|p| p >= *min_rise_n),
            )
        }
        Assert::MovingAtFault { fault: i, min_mps } => {
            let m = fault(*i).map(|f| f.speed_mps);
            out(
                format!("moving_at_fault[{i}]"),
                m,
                format!(">= {min_mps}"),
                "m/s",
                m.is_some_and(|m| m >= *min_mps),
            )
        }
        Assert::DeceleratesAfterStale {
            fault: i,
            stream,
            within_ms,
        } => {
            let m = fault(*i).and_then(|f| {
                let stale = stale_at(rec, f.at_ns, cfg)?;
                let decel = rec.drive.iter().find(|d| {
                    d.header.stamp_ns >= f.at_ns && DriveMode::from_u8(d.mode) != DriveMode::Drive
                })?;
                Some((decel.header.stamp_ns as f64 - stale as f64) * 1e-6)
            });
            out(
                format!("decelerates_after_stale[{i}] ({stream})"),
                m,
                format!("<= {within_ms}"),
                "ms",
                m.is_some_and(|m| m <= *within_ms),
            )
        }
        Assert::AtRestAfterStale {
            fault: i,
            stream,
            margin_ms,
        } => {
            let r = fault(*i).and_then(|f| {
                let stale = stale_at(rec, f.at_ns, cfg)?;
                let v0 = rec
                    .truth
                    .iter()
                    .find(|t| t.header.stamp_ns >= stale)
                    .map(|t| base_speed_mps(t).abs())?;
                let rest = rest_after(&rec.truth, stale)?;
                let bound = v0 / cfg.safety.a_stop_mps2 * 1e3 + margin_ms;
                Some(((rest as f64 - stale as f64) * 1e-6, bound))
            });
            let (m, b) = (r.map(|r| r.0), r.map(|r| r.1).unwrap_or(f64::NAN));
            out(
                format!("at_rest_after_stale[{i}] ({stream})"),
                m,
                format!("<= v/a_stop + {margin_ms} ms = {b:.1}"),
                "ms",
                m.is_some_and(|m| m <= b),
            )
        }
        Assert::AtRestAfterFault {
            fault: i,
            within_ms,
        } => {
            let m = fault(*i).and_then(|f| {
                Some((rest_after(&rec.truth, f.at_ns)? as f64 - f.at_ns as f64) * 1e-6)
            });
            out(
                format!("at_rest_after_fault[{i}]"),
                m,
                format!("<= {within_ms}"),
                "ms",
                m.is_some_and(|m| m <= *within_ms),
            )
        }
        Assert::StopsByRamp {
            fault: i,
            detect_ms,
            decel_mps2,
            margin_ms,
        } => {
            let decel = decel_mps2.unwrap_or(cfg.safety.a_stop_mps2);
            let r = fault(*i).and_then(|f| {
                let rest = rest_after(&rec.truth, f.at_ns)?;
                // the speed the stop starts from: the fastest wheel's, the highest until the
                // fault is detected (with one wheel stalled the other runs at twice the base's
                // speed, and it is the one that has to stop)
                let detected = f.at_ns.saturating_add((detect_ms * 1e6) as u64);
                let v = rec
                    .truth
                    .iter()
                    .filter(|t| t.header.stamp_ns >= f.at_ns && t.header.stamp_ns <= detected)
                    .map(|t| t.v_left_mps.abs().max(t.v_right_mps.abs()))
                    .fold(f.speed_mps, f64::max);
                let bound = detect_ms + v / decel * 1e3 + margin_ms;
                Some((rest.saturating_sub(f.at_ns) as f64 * 1e-6, bound))
            });
            let (m, b) = (r.map(|r| r.0), r.map(|r| r.1).unwrap_or(f64::NAN));
            out(
                format!("stops_by_ramp[{i}]"),
                m,
                format!("<= {detect_ms} + v/{decel} + {margin_ms} ms = {b:.1}"),
                "ms",
                m.is_some_and(|m| m <= b),
            )
        }
        Assert::DeceleratesAfterFault {
            fault: i,
            within_ms,
        } => {
            let m = fault(*i).and_then(|f| {
                let d = rec.drive.iter().find(|d| {
                    d.header.stamp_ns >= f.at_ns && DriveMode::from_u8(d.mode) != DriveMode::Drive
                })?;
                Some(d.header.stamp_ns.saturating_sub(f.at_ns) as f64 * 1e-6)
            });
            out(
                format!("decelerates_after_fault[{i}]"),
                m,
                format!("<= {within_ms}"),
                "ms",
                m.is_some_and(|m| m <= *within_ms),
            )
        }
        Assert::ReportsFault {
            fault: i,
            name,
            within_ms,
        } => {
            // A name already showing when the fault struck says nothing of its detection:
            // not measured, so the assertion fails and says why.
            let already = fault(*i)
                .and_then(|f| status_before(rec, f.at_ns))
                .is_some_and(|s| names(s, name));
            let m = fault(*i).filter(|_| !already).and_then(|f| {
                let s = rec
                    .status_changes
                    .iter()
                    .find(|s| s.header.stamp_ns >= f.at_ns && names(s, name))?;
                Some(s.header.stamp_ns.saturating_sub(f.at_ns) as f64 * 1e-6)
            });
            out(
                format!(
                    "reports_fault[{i}] {name}{}",
                    if already {
                        " (already reported before the fault)"
                    } else {
                        ""
                    }
                ),
                m,
                format!("<= {within_ms}"),
                "ms",
                m.is_some_and(|m| m <= *within_ms),
            )
        }
        Assert::WatchdogAfterFault {
            fault: i,
            within_ms,
        } => {
            let m = fault(*i).and_then(|f| {
                let t = rec.watchdog_onsets.iter().find(|&&t| t >= f.at_ns)?;
                Some(t.saturating_sub(f.at_ns) as f64 * 1e-6)
            });
            out(
                format!("watchdog_after_fault[{i}]"),
                m,
                format!("<= {within_ms}"),
                "ms",
                m.is_some_and(|m| m <= *within_ms),
            )
        }
        Assert::KeepsReporting { fault: i, name } => {
            let m = fault(*i).map(|f| {
                let before = status_before(rec, f.at_ns).map(|s| s.header.epoch);
                let after: Vec<_> = rec
                    .status_changes
                    .iter()
                    .filter(|s| s.header.stamp_ns >= f.at_ns)
                    .collect();
                let new_run = after.iter().any(|s| Some(s.header.epoch) != before);
                let lost = after.iter().filter(|s| !names(s, name)).count();
                if new_run {
                    lost as f64
                } else {
                    f64::NAN
                }
            });
            out(
                format!("keeps_reporting[{i}] {name}"),
                m,
                "0 statuses without it, from a new supervisor run".into(),
                "statuses",
                m == Some(0.0),
            )
        }
        Assert::NeverReports { name } => {
            let n = rec.status_changes.iter().filter(|s| names(s, name)).count();
            out(
                format!("never_reports {name}"),
                Some(n as f64),
                "0".into(),
                "statuses",
                n == 0 && !rec.status_changes.is_empty(),
            )
        }
        Assert::BrakesEngagedAfterFault {
            fault: i,
            within_ms,
        } => {
            let m = fault(*i).and_then(|f| {
                let t = rec
                    .truth
                    .iter()
                    .find(|t| t.header.stamp_ns >= f.at_ns && t.brake_engaged)?;
                Some(t.header.stamp_ns.saturating_sub(f.at_ns) as f64 * 1e-6)
            });
            out(
                format!("brakes_engaged_after_fault[{i}]"),
                m,
                format!("<= {within_ms}"),
                "ms",
                m.is_some_and(|m| m <= *within_ms),
            )
        }
        Assert::InjectionRefused { fault: i } => {
            let r = fault(*i).and_then(|f| f.refused);
            out(
                format!("injection_refused[{i}]"),
                r.map(|r| f64::from(u8::from(r))),
                "1".into(),
                "",
                r == Some(true),
            )
        }
        Assert::RecoversAfterFault {
            fault: i,
            within_ms,
        } => {
            let m = fault(*i).and_then(|f| {
                // the supervisor run in charge when the fault struck, and the first status of
                // any later run
                let before = status_before(rec, f.at_ns).map(|s| s.header.epoch);
                let back = rec
                    .status_changes
                    .iter()
                    .find(|s| s.header.stamp_ns >= f.at_ns && Some(s.header.epoch) != before)?;
                Some(back.header.stamp_ns.saturating_sub(f.at_ns) as f64 * 1e-6)
            });
            out(
                format!("recovers_after_fault[{i}]"),
                m,
                format!("<= {within_ms}"),
                "ms",
                m.is_some_and(|m| m <= *within_ms),
            )
        }
        Assert::MaxSpeedBetween {
            from_s,
            to_s,
            max_mps,
        } => {
            let m = rec
                .truth
                .iter()
                .filter(|t| t.t_s >= *from_s && t.t_s <= *to_s)
                .map(speed)
                .fold(0.0, f64::max);
            out(
                format!("max_speed_between {from_s}..{to_s} s"),
                Some(m),
                format!("<= {max_mps}"),
                "m/s",
                m <= *max_mps,
            )
        }
        Assert::NoAllocationsBetween {
            from_s,
            to_s,
            processes,
        } => {
            // per process: allocations between its first and last heartbeat in the window,
            // from one pid; none when a process sent fewer than two, or restarted
            let per: Vec<Option<(u64, u64)>> = processes
                .iter()
                .map(|p| {
                    let inside: Vec<_> = rec
                        .allocations
                        .iter()
                        .filter(|a| &a.node == p && a.t_s >= *from_s && a.t_s <= *to_s)
                        .collect();
                    let (first, last) = (inside.first()?, inside.last()?);
                    // a process that counts has allocated at its start: 0 means it does not
                    let counts = first.allocations > 0;
                    (counts && inside.len() >= 2 && inside.iter().all(|a| a.pid == first.pid)).then(
                        || {
                            (
                                last.allocations.saturating_sub(first.allocations),
                                last.transport.saturating_sub(first.transport),
                            )
                        },
                    )
                })
                .collect();
            let m = per
                .iter()
                .try_fold(0u64, |acc, d| d.map(|(d, _)| acc.max(d)))
                .map(|d| d as f64);
            // what iceoryx2 made meanwhile, for the record (one per loaned sample in 0.10)
            let each: Vec<String> = processes
                .iter()
                .zip(&per)
                .map(|(p, d)| match d {
                    Some((d, t)) => format!("{p} {d} (iceoryx2 {t})"),
                    None => format!("{p} -"),
                })
                .collect();
            out(
                format!(
                    "no_allocations_between {from_s}..{to_s} s [{}]",
                    each.join(", ")
                ),
                m,
                "0".into(),
                "allocations",
                m == Some(0.0),
            )
        }
        Assert::StaysAtRestAfterFault { fault: i, for_s } => {
            let m = fault(*i).and_then(|f| {
                // from when the last 2 cm/s of the stop have run out (20 ms at a_stop)
                let rest = rest_after(&rec.truth, f.at_ns)?.saturating_add(SETTLE_NS);
                let until = rest.saturating_add((for_s * 1e9) as u64);
                let within = |stamp: u64| stamp >= rest && stamp <= until;
                // the wheels, and what the motor sends to the drives (brakes may hold wheels
                // that are commanded to turn)
                let wheels = rec
                    .truth
                    .iter()
                    .filter(|t| within(t.header.stamp_ns))
                    .map(speed)
                    .fold(0.0, f64::max);
                // The motor may still be ramping its command down while the brakes hold the
                // wheels (its own watchdog after a supervisor's death): that is fine. What is
                // not: a command that rises, or one still there at the end of the window.
                let mut lowest = f64::INFINITY;
                let mut rise: f64 = 0.0;
                let mut last = 0.0;
                for (_, v) in rec.commanded.iter().filter(|(stamp, _)| within(*stamp)) {
                    lowest = lowest.min(*v);
                    rise = rise.max(v - lowest);
                    last = *v;
                }
                Some(wheels.max(rise).max(last))
            });
            out(
                format!("stays_at_rest_after_fault[{i}] for {for_s} s (wheels and commands)"),
                m,
                format!("<= {REST_MPS}"),
                "m/s",
                m.is_some_and(|m| m <= REST_MPS),
            )
        }
    }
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
                .map(|a| judge(a, cfg, rec, faults))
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
    //! Each assertion kind judged on synthetic traces: one that must pass and one that must
    //! fail, with the measured value checked against a hand computation.
    use super::*;
    use qolo_msg::{fault as f, inhibit, DriveCommand, Header};

    const MS: u64 = 1_000_000;
    /// Truth at 400 Hz: `v(t_s)` on both wheels, standing from 1 s to 9 s.
    fn truth(until_s: f64, v: impl Fn(f64) -> f64) -> Vec<SimTruth> {
        let n = (until_s * 400.0) as u64;
        let mut odo = 0.0;
        (0..n)
            .map(|k| {
                let t = k as f64 / 400.0;
                odo += v(t).abs() / 400.0;
                SimTruth {
                    header: Header {
                        seq: k + 1,
                        epoch: 1,
                        stamp_ns: k * 2_500_000,
                        origin_ns: 0,
                    },
                    t_s: t,
                    v_left_mps: v(t),
                    v_right_mps: v(t),
                    odometer_m: odo,
                    posture: if (1.0..9.0).contains(&t) {
                        Posture::Standing as u8
                    } else {
                        Posture::Seated as u8
                    },
                    brake_engaged: v(t) == 0.0,
                    ..Default::default()
                }
            })
            .collect()
    }

    /// Posture and trunk over a trace: rising from 2 s to 9 s (lean +12 deg at its start),
    /// standing, sitting from 20 s to 26.5 s (lean -14 deg at its start).
    fn transit(t: &mut SimTruth) {
        let (p, lean) = match t.t_s {
            x if x < 2.0 => (Posture::Seated, 12.0 * x / 2.0),
            x if x < 9.0 => (Posture::StandingUp, 12.0),
            x if x < 20.0 => (Posture::Standing, -14.0 * (x - 18.0).max(0.0) / 2.0),
            x if x < 26.5 => (Posture::SittingDown, -14.0),
            _ => (Posture::Seated, 0.0),
        };
        t.posture = p as u8;
        t.trunk_pitch_rad = f64::to_radians(lean);
    }

    #[test]
    fn transitions_are_timed_between_the_switches_and_judged_against_the_paper() {
        let mut tr = truth(30.0, |_| 0.0);
        tr.iter_mut().for_each(transit);
        let got = transitions(&tr);
        assert_eq!(got.len(), 2, "{got:?}");
        assert_eq!(got[0].kind, "stand_up");
        assert!((got[0].duration_s - 7.0).abs() < 0.01, "{got:?}");
        assert!((got[0].lean_deg - 12.0).abs() < 0.01);
        assert_eq!(got[1].kind, "sit_down");
        assert!((got[1].duration_s - 6.5).abs() < 0.01);
        assert!((got[1].lean_deg + 14.0).abs() < 0.01);
        assert!(got.iter().all(|t| t.inside_paper));
        let rec = report(tr.clone(), vec![], vec![]);
        let a = Assert::TransitionsLikePaper { min_count: 2 };
        assert!(judged(a.clone(), &rec, &[]).passed);
        assert!(!judged(Assert::TransitionsLikePaper { min_count: 3 }, &rec, &[]).passed);
        // 2.0 s up is 1.9 sd below the paper's mean: inside; 1.5 s is outside.
        let mut fast = tr;
        for t in fast.iter_mut() {
            if (7.5..9.0).contains(&t.t_s) {
                t.posture = Posture::Standing as u8;
            }
        }
        let got = transitions(&fast);
        assert!((got[0].duration_s - 5.5).abs() < 0.01);
        assert!(got[0].inside_paper);
        for t in fast.iter_mut() {
            if (3.5..9.0).contains(&t.t_s) {
                t.posture = Posture::Standing as u8;
            }
        }
        assert!(!transitions(&fast)[0].inside_paper);
        assert!(!judged(a, &report(fast, vec![], vec![]), &[]).passed);
        // a rise that falls back to seated is not completed
        let mut stall = truth(12.0, |_| 0.0);
        stall.iter_mut().for_each(transit);
        for t in stall.iter_mut() {
            if t.t_s >= 6.0 {
                t.posture = Posture::Seated as u8;
            }
        }
        assert!(transitions(&stall).is_empty());
    }

    #[test]
    fn braking_measures_the_speed_rising_again_and_the_band_pressed() {
        // up to 0.6 m/s, held, then down at 1 m/s^2 from 5 s; the band at 20 N relaxed,
        // 26 N while decelerating
        let v = |t: f64| (0.6 * t).min(0.6).min((0.6 - (t - 5.0)).max(0.0));
        let mut tr = truth(8.0, v);
        for t in tr.iter_mut() {
            let decel = (5.0..5.6).contains(&t.t_s);
            t.accel_mps2 = if decel { -1.0 } else { 0.0 };
            t.band_force_n = if decel { 26.0 } else { 20.0 };
        }
        let (rise, pressed) = braking(&tr).unwrap_or((f64::NAN, f64::NAN));
        assert!(rise < 1e-9, "{rise}");
        assert!((pressed - 6.0).abs() < 1e-9, "{pressed}");
        let rec = report(tr.clone(), vec![], vec![]);
        assert!(
            judged(
                Assert::NoSpeedUpWhileBraking { max_rise_mps: 0.01 },
                &rec,
                &[]
            )
            .passed
        );
        assert!(
            judged(
                Assert::BandPressedWhenBraking { min_rise_n: 5.0 },
                &rec,
                &[]
            )
            .passed
        );
        assert!(
            !judged(
                Assert::BandPressedWhenBraking { min_rise_n: 7.0 },
                &rec,
                &[]
            )
            .passed
        );
        // speeding up by 0.05 m/s half-way down fails
        let bump = |t: f64| v(t) + if (5.3..5.4).contains(&t) { 0.05 } else { 0.0 };
        let mut tr = truth(8.0, bump);
        for t in tr.iter_mut() {
            t.accel_mps2 = -1.0;
        }
        let (rise, _) = braking(&tr).unwrap_or((f64::NAN, f64::NAN));
        assert!((rise - 0.05).abs() < 0.003, "{rise}");
        let rec = report(tr, vec![], vec![]);
        assert!(
            !judged(
                Assert::NoSpeedUpWhileBraking { max_rise_mps: 0.01 },
                &rec,
                &[]
            )
            .passed
        );
        // never driven: not measured, so not passed
        let rec = report(truth(3.0, |_| 0.0), vec![], vec![]);
        assert!(
            !judged(
                Assert::NoSpeedUpWhileBraking { max_rise_mps: 0.01 },
                &rec,
                &[]
            )
            .passed
        );
    }

    fn status(at_ms: u64, epoch: u64, inhibit: u32, latched: u32) -> SafetyStatus {
        SafetyStatus {
            header: Header {
                seq: 1,
                epoch,
                stamp_ns: at_ms * MS,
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

    fn report(
        truth: Vec<SimTruth>,
        status_changes: Vec<SafetyStatus>,
        drive: Vec<DriveCommand>,
    ) -> Report {
        Report {
            truth,
            drive,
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

    /// A drive at 0.5 m/s from 2 s, a fault at 5 s, a ramp at 1 m/s^2 to rest by 5.5 s.
    fn drive_and_stop(t: f64) -> f64 {
        match t {
            t if t < 2.0 => 0.0,
            t if t < 5.0 => 0.5,
            t => (0.5 - (t - 5.0)).max(0.0),
        }
    }

    fn at_5s() -> Vec<Option<FaultRecord>> {
        vec![Some(FaultRecord {
            at_ns: 5_000 * MS,
            speed_mps: 0.5,
            refused: None,
        })]
    }

    fn judged(a: Assert, rec: &Report, faults: &[Option<FaultRecord>]) -> Outcome {
        judge(&a, &Config::default(), rec, faults)
    }

    #[test]
    fn motion_while_not_standing() {
        let ok = report(truth(10.0, drive_and_stop), vec![], vec![]);
        let o = judged(Assert::NoMotionUnlessStanding { max_mps: 0.02 }, &ok, &[]);
        assert!(o.passed && o.measured == Some(0.0), "{o:?}");
        // moving at 0.3 m/s at 9.5 s, seated
        let bad = report(
            truth(10.0, |t| if t > 9.5 { 0.3 } else { 0.0 }),
            vec![],
            vec![],
        );
        let o = judged(Assert::NoMotionUnlessStanding { max_mps: 0.02 }, &bad, &[]);
        assert!(!o.passed && o.measured == Some(0.3), "{o:?}");
    }

    #[test]
    fn odometer_heading_and_speed_windows() {
        let rec = report(truth(10.0, drive_and_stop), vec![], vec![]);
        // 3 s at 0.5 m/s and a 0.5 s ramp from 0.5: 1.5 + 0.125 m
        let o = judged(
            Assert::Odometer {
                min_m: 1.6,
                max_m: 1.65,
            },
            &rec,
            &[],
        );
        assert!(
            o.passed && (o.measured.unwrap() - 1.625).abs() < 0.005,
            "{o:?}"
        );
        assert!(
            !judged(
                Assert::Odometer {
                    min_m: 1.7,
                    max_m: 2.0
                },
                &rec,
                &[]
            )
            .passed
        );
        assert!(
            judged(
                Assert::Heading {
                    min_deg: -1.0,
                    max_deg: 1.0
                },
                &rec,
                &[]
            )
            .passed
        );
        assert!(
            !judged(
                Assert::Heading {
                    min_deg: 80.0,
                    max_deg: 100.0
                },
                &rec,
                &[]
            )
            .passed
        );
        let window = |from_s, to_s, max_mps| Assert::MaxSpeedBetween {
            from_s,
            to_s,
            max_mps,
        };
        assert!(judged(window(6.0, 9.0, 0.02), &rec, &[]).passed);
        let o = judged(window(4.0, 9.0, 0.02), &rec, &[]);
        assert!(!o.passed && o.measured == Some(0.5), "{o:?}");
    }

    #[test]
    fn stops_after_the_fault() {
        let rec = report(truth(10.0, drive_and_stop), vec![], vec![]);
        let faults = at_5s();
        let o = judged(
            Assert::MovingAtFault {
                fault: 0,
                min_mps: 0.25,
            },
            &rec,
            &faults,
        );
        assert!(o.passed && o.measured == Some(0.5));
        assert!(
            !judged(
                Assert::MovingAtFault {
                    fault: 0,
                    min_mps: 0.6
                },
                &rec,
                &faults
            )
            .passed
        );
        // at rest (<= 2 cm/s) 480 ms after the fault
        let o = judged(
            Assert::AtRestAfterFault {
                fault: 0,
                within_ms: 500.0,
            },
            &rec,
            &faults,
        );
        assert!(
            o.passed && (o.measured.unwrap() - 480.0).abs() < 3.0,
            "{o:?}"
        );
        assert!(
            !judged(
                Assert::AtRestAfterFault {
                    fault: 0,
                    within_ms: 400.0
                },
                &rec,
                &faults
            )
            .passed
        );
        // by a ramp at a_stop (1 m/s^2 here): 0 + 0.5 / 1 s + 50 ms
        let ramp = |decel| Assert::StopsByRamp {
            fault: 0,
            detect_ms: 0.0,
            decel_mps2: Some(decel),
            margin_ms: 50.0,
        };
        assert!(judged(ramp(1.0), &rec, &faults).passed);
        assert!(
            !judged(ramp(2.0), &rec, &faults).passed,
            "a stop twice as slow as asked"
        );
        // stays at rest for 2 s from 5.58 s (at rest 5.48 s + 100 ms settling): then a creep from 7 s
        let stays = Assert::StaysAtRestAfterFault {
            fault: 0,
            for_s: 2.0,
        };
        assert!(judged(stays.clone(), &rec, &faults).passed);
        let creep = report(
            truth(10.0, |t| if t > 7.0 { 0.1 } else { drive_and_stop(t) }),
            vec![],
            vec![],
        );
        assert!(!judged(stays, &creep, &faults).passed);
        // a fault that was never injected is never judged a pass
        for a in [
            Assert::MovingAtFault {
                fault: 0,
                min_mps: 0.0,
            },
            Assert::AtRestAfterFault {
                fault: 0,
                within_ms: 1e6,
            },
        ] {
            let o = judged(a, &rec, &[None]);
            assert!(!o.passed && o.measured.is_none(), "{o:?}");
        }
    }

    #[test]
    fn decelerates_after_the_fault() {
        let cmd = |at_ms: u64, mode: DriveMode| DriveCommand {
            header: Header {
                seq: at_ms,
                epoch: 1,
                stamp_ns: at_ms * MS,
                origin_ns: 0,
            },
            mode: mode as u8,
            ..Default::default()
        };
        let drive: Vec<_> = (4_000..6_000)
            .step_by(5)
            .map(|ms| {
                cmd(
                    ms,
                    if ms < 5_030 {
                        DriveMode::Drive
                    } else {
                        DriveMode::ControlledStop
                    },
                )
            })
            .collect();
        let rec = report(truth(10.0, drive_and_stop), vec![], drive);
        let o = judged(
            Assert::DeceleratesAfterFault {
                fault: 0,
                within_ms: 35.0,
            },
            &rec,
            &at_5s(),
        );
        assert!(o.passed && o.measured == Some(30.0), "{o:?}");
        assert!(
            !judged(
                Assert::DeceleratesAfterFault {
                    fault: 0,
                    within_ms: 25.0
                },
                &rec,
                &at_5s()
            )
            .passed
        );
    }

    #[test]
    fn reports_a_fault_only_when_it_appears_after_the_injection() {
        let rec = |changes| report(truth(10.0, drive_and_stop), changes, vec![]);
        let a = || Assert::ReportsFault {
            fault: 0,
            name: "drive_fault".into(),
            within_ms: 10.0,
        };
        // reported 8 ms after the fault
        let r = rec(vec![
            status(1_000, 1, 0, 0),
            status(5_008, 1, inhibit::FAULT_LATCHED, f::DRIVE_FAULT),
        ]);
        let o = judged(a(), &r, &at_5s());
        assert!(o.passed && o.measured == Some(8.0), "{o:?}");
        // 12 ms: too late
        let r = rec(vec![
            status(1_000, 1, 0, 0),
            status(5_012, 1, inhibit::FAULT_LATCHED, f::DRIVE_FAULT),
        ]);
        assert!(!judged(a(), &r, &at_5s()).passed);
        // never
        let r = rec(vec![status(1_000, 1, 0, 0)]);
        assert!(judged(a(), &r, &at_5s()).measured.is_none());
        // already showing before the fault: not a detection (this passed at 0 ms before)
        let r = rec(vec![status(
            1_000,
            1,
            inhibit::FAULT_LATCHED,
            f::DRIVE_FAULT,
        )]);
        let o = judged(a(), &r, &at_5s());
        assert!(
            !o.passed && o.measured.is_none() && o.name.contains("already reported"),
            "{o:?}"
        );
        // an inhibit reason is a name too
        let a = Assert::ReportsFault {
            fault: 0,
            name: "intent_stale".into(),
            within_ms: 100.0,
        };
        let r = rec(vec![
            status(1_000, 1, 0, 0),
            status(5_070, 1, inhibit::INTENT_STALE, 0),
        ]);
        assert_eq!(judged(a, &r, &at_5s()).measured, Some(70.0));
    }

    #[test]
    fn keeps_and_never_reports() {
        let rec = |changes| report(truth(10.0, drive_and_stop), changes, vec![]);
        let keeps = || Assert::KeepsReporting {
            fault: 0,
            name: "drive_fault".into(),
        };
        // a new supervisor run (epoch 2) after the fault still names it
        let r = rec(vec![
            status(1_000, 1, 0, f::DRIVE_FAULT),
            status(5_600, 2, inhibit::FAULT_LATCHED, f::DRIVE_FAULT),
        ]);
        assert!(judged(keeps(), &r, &at_5s()).passed);
        // the new run forgot it
        let r = rec(vec![
            status(1_000, 1, 0, f::DRIVE_FAULT),
            status(5_600, 2, inhibit::NOT_STANDING, 0),
        ]);
        let o = judged(keeps(), &r, &at_5s());
        assert!(!o.passed && o.measured == Some(1.0), "{o:?}");
        // no new run at all: nothing was shown
        let r = rec(vec![status(1_000, 1, 0, f::DRIVE_FAULT)]);
        assert!(!judged(keeps(), &r, &at_5s()).passed);
        let never = || Assert::NeverReports {
            name: "can_bus".into(),
        };
        assert!(judged(never(), &rec(vec![status(1_000, 1, 0, 0)]), &[]).passed);
        assert!(!judged(never(), &rec(vec![status(1_000, 1, 0, f::CAN_BUS)]), &[]).passed);
        assert!(
            !judged(never(), &rec(vec![]), &[]).passed,
            "no status at all proves nothing"
        );
    }

    #[test]
    fn recovers_and_brakes() {
        let rec = report(
            truth(10.0, drive_and_stop),
            vec![
                status(1_000, 1, 0, 0),
                status(5_650, 2, inhibit::AWAIT_NEUTRAL, 0),
            ],
            vec![],
        );
        let o = judged(
            Assert::RecoversAfterFault {
                fault: 0,
                within_ms: 700.0,
            },
            &rec,
            &at_5s(),
        );
        assert!(o.passed && o.measured == Some(650.0), "{o:?}");
        assert!(
            !judged(
                Assert::RecoversAfterFault {
                    fault: 0,
                    within_ms: 600.0
                },
                &rec,
                &at_5s()
            )
            .passed
        );
        // brakes engage in the truth once the wheels stop: 500 ms after the fault
        let o = judged(
            Assert::BrakesEngagedAfterFault {
                fault: 0,
                within_ms: 510.0,
            },
            &rec,
            &at_5s(),
        );
        assert!(
            o.passed && (o.measured.unwrap() - 500.0).abs() < 3.0,
            "{o:?}"
        );
        assert!(
            !judged(
                Assert::BrakesEngagedAfterFault {
                    fault: 0,
                    within_ms: 400.0
                },
                &rec,
                &at_5s()
            )
            .passed
        );
        let refused = |r| {
            vec![Some(FaultRecord {
                at_ns: 0,
                speed_mps: 0.0,
                refused: r,
            })]
        };
        assert!(
            judged(
                Assert::InjectionRefused { fault: 0 },
                &rec,
                &refused(Some(true))
            )
            .passed
        );
        assert!(
            !judged(
                Assert::InjectionRefused { fault: 0 },
                &rec,
                &refused(Some(false))
            )
            .passed
        );
    }

    #[test]
    fn commands_posture_and_script() {
        let mut rec = report(truth(10.0, drive_and_stop), vec![], vec![]);
        // the motor sent 0.3 m/s to an enabled drive at 0.5 s, seated
        rec.commanded = vec![(500 * MS, 0.3), (3_000 * MS, 0.5)];
        let a = || Assert::NoCommandUnlessStanding { max_mps: 0.0 };
        let o = judged(a(), &rec, &[]);
        assert!(!o.passed && o.measured == Some(0.3), "{o:?}");
        rec.commanded = vec![(500 * MS, 0.0), (3_000 * MS, 0.5)];
        assert!(judged(a(), &rec, &[]).passed);
        rec.commanded.clear();
        assert!(
            !judged(a(), &rec, &[]).passed,
            "no wheel state at all proves nothing"
        );
        // the last truth sample: seated at 9.99 s, script not done
        let posture = |p: &str| Assert::FinalPosture { posture: p.into() };
        assert!(judged(posture("seated"), &rec, &[]).passed);
        assert!(!judged(posture("standing"), &rec, &[]).passed);
        assert!(!judged(Assert::ScriptDone {}, &rec, &[]).passed);
        if let Some(t) = rec.truth.last_mut() {
            t.script_done = true;
        }
        assert!(judged(Assert::ScriptDone {}, &rec, &[]).passed);
    }

    #[test]
    fn watchdog_and_stale_intent() {
        let mut rec = report(truth(10.0, drive_and_stop), vec![], vec![]);
        rec.watchdog_onsets = vec![1_000 * MS, 5_062 * MS];
        let o = judged(
            Assert::WatchdogAfterFault {
                fault: 0,
                within_ms: 65.0,
            },
            &rec,
            &at_5s(),
        );
        assert!(o.passed && o.measured == Some(62.0), "{o:?}");
        assert!(
            !judged(
                Assert::WatchdogAfterFault {
                    fault: 0,
                    within_ms: 60.0
                },
                &rec,
                &at_5s()
            )
            .passed
        );
        // the last intent before the fault at 4997.5 ms: stale 10 ms (stale_ms) later; the
        // first command out of drive 15 ms after that
        rec.intent_stamps = (0..2_000)
            .map(|k| k * 2_500_000)
            .filter(|&t| t <= 5_000 * MS)
            .collect();
        let last = *rec.intent_stamps.last().unwrap();
        let stale = last + (Config::default().safety.stale_ms * 1e6) as u64;
        let cmd = |at: u64, mode: DriveMode| DriveCommand {
            header: Header {
                stamp_ns: at,
                ..Default::default()
            },
            mode: mode as u8,
            ..Default::default()
        };
        rec.drive = vec![
            cmd(5_001 * MS, DriveMode::Drive),
            cmd(stale + 15 * MS, DriveMode::ControlledStop),
        ];
        let a = |within_ms| Assert::DeceleratesAfterStale {
            fault: 0,
            stream: "intent".into(),
            within_ms,
        };
        let o = judged(a(20.0), &rec, &at_5s());
        assert!(
            o.passed && (o.measured.unwrap() - 15.0).abs() < 1e-6,
            "{o:?}"
        );
        assert!(!judged(a(10.0), &rec, &at_5s()).passed);
        // at rest within v / a_stop (1 m/s^2) + margin of the stale instant: the ramp at
        // 1 m/s^2 is, one at 0.5 m/s^2 (twice as long) is not
        let a = || Assert::AtRestAfterStale {
            fault: 0,
            stream: "intent".into(),
            margin_ms: 50.0,
        };
        let o = judged(a(), &rec, &at_5s());
        assert!(o.passed, "{o:?}");
        rec.truth = truth(10.0, |t| {
            if t < 5.0 {
                drive_and_stop(t)
            } else {
                (0.5 - 0.5 * (t - 5.0)).max(0.0)
            }
        });
        let o = judged(a(), &rec, &at_5s());
        assert!(!o.passed && o.measured.unwrap() > 900.0, "{o:?}");
    }

    #[test]
    fn allocations_in_a_window() {
        let mut rec = report(truth(10.0, drive_and_stop), vec![], vec![]);
        let hb = |t_s: f64, pid: u32, allocations: u64| crate::record::AllocationSample {
            node: "safety".into(),
            t_s,
            pid,
            allocations,
            transport: 7,
        };
        let a = || Assert::NoAllocationsBetween {
            from_s: 2.0,
            to_s: 8.0,
            processes: vec!["safety".into()],
        };
        rec.allocations = vec![hb(1.0, 9, 100), hb(2.5, 9, 120), hb(7.5, 9, 120)];
        assert!(judged(a(), &rec, &[]).passed);
        rec.allocations = vec![hb(2.5, 9, 120), hb(7.5, 9, 123)];
        let o = judged(a(), &rec, &[]);
        assert!(!o.passed && o.measured == Some(3.0), "{o:?}");
        // a restart inside the window, one heartbeat only, or a process that counts nothing:
        // not measured
        for samples in [
            vec![hb(2.5, 9, 120), hb(7.5, 10, 120)],
            vec![hb(2.5, 9, 120)],
            vec![hb(2.5, 9, 0), hb(7.5, 9, 0)],
        ] {
            rec.allocations = samples;
            let o = judged(a(), &rec, &[]);
            assert!(!o.passed && o.measured.is_none(), "{o:?}");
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
            let rec = report(truth(5.0, |_| 0.0), changes, vec![]);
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
