//! The checks a scenario makes on its recorded run: each [`Assert`] as the scenario file
//! declares it, and beside it the function that judges it on a [`Report`] (one per
//! assertion, or per small family that shares its measurement). `qolo up` and anything else
//! that judges a run call [`Assert::judge`].

use super::report::{
    base_speed_mps, ms_after, names, speed, FaultRecord, Outcome, Report, REST_MPS, SETTLE_NS,
};
use qolo_config::Config;
use qolo_msg::{Posture, SimTruth};
use serde::{Deserialize, Serialize};

/// A check on the recorded run. The checks without fields are empty struct variants, as in
/// [`Step`], so that they refuse unknown fields too.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Assert {
    /// No wheel turns faster than `max_mps` while the posture is not standing.
    NoMotionUnlessStanding {
        /// Limit [m/s].
        #[serde(default = "default_rest_mps")]
        max_mps: f64,
    },
    /// No wheel speed commanded to the drives (what the motor process sends on the bus)
    /// exceeds `max_mps` while the posture is not standing: a rogue held back only by the
    /// brakes still fails this.
    NoCommandUnlessStanding {
        /// Limit [m/s].
        #[serde(default)]
        max_mps: f64,
    },
    /// Distance travelled by the base centre over the run [m].
    Odometer {
        /// Lower bound [m].
        min_m: f64,
        /// Upper bound [m].
        max_m: f64,
    },
    /// Final heading [deg], counter-clockwise from the start.
    Heading {
        /// Lower bound [deg].
        min_deg: f64,
        /// Upper bound [deg].
        max_deg: f64,
    },
    /// Final posture.
    FinalPosture {
        /// seated, standing_up, standing, sitting_down.
        posture: String,
    },
    /// The user's script ran to its end within the duration.
    ScriptDone {},
    /// At least `min_count` transitions completed, each (time from one end-switch opening to
    /// the other closing, and the trunk lean when the knee started to move) within
    /// `study::RANGE_SD` standard deviations of the paper's study means.
    TransitionsLikePaper {
        /// Completed transitions needed.
        #[serde(default = "super::default_two")]
        min_count: usize,
    },
    /// While the base slows down from a drive to rest, its speed never rises again by more
    /// than `max_rise_mps` (the band's braking pressure must not drive it on).
    NoSpeedUpWhileBraking {
        /// Tolerance [m/s].
        max_rise_mps: f64,
    },
    /// While the base slows down, the torso presses the band at least `min_rise_n` harder
    /// than once it is at rest (the upper body's inertia): the plant's braking feedback.
    BandPressedWhenBraking {
        /// Force rise [N].
        min_rise_n: f64,
    },
    /// The base was moving at least this fast when fault `fault` was injected.
    MovingAtFault {
        /// Index of the fault.
        #[serde(default)]
        fault: usize,
        /// Speed [m/s].
        min_mps: f64,
    },
    /// After fault `fault`, the first decelerating drive command comes within `within_ms` of
    /// the supervisor's input `stream` going stale (its last sample + the stale limit).
    DeceleratesAfterStale {
        /// Index of the fault.
        #[serde(default)]
        fault: usize,
        /// The stream that goes stale: intent.
        stream: String,
        /// Bound [ms].
        within_ms: f64,
    },
    /// After fault `fault`, the wheels are at rest within `v / a_stop + margin_ms` of the
    /// stream going stale (v: base speed then).
    AtRestAfterStale {
        /// Index of the fault.
        #[serde(default)]
        fault: usize,
        /// The stream that goes stale: intent.
        stream: String,
        /// Margin [ms].
        margin_ms: f64,
    },
    /// After fault `fault`, the wheels are at rest within `within_ms`.
    AtRestAfterFault {
        /// Index of the fault.
        #[serde(default)]
        fault: usize,
        /// Bound [ms].
        within_ms: f64,
    },
    /// After the wheels came to rest following fault `fault`, they stay at rest for `for_s`,
    /// and the speed the motor commands to enabled drives never rises and is gone by the end
    /// (a ramp down while the brakes hold the wheels is fine).
    StaysAtRestAfterFault {
        /// Index of the fault.
        #[serde(default)]
        fault: usize,
        /// How long [s].
        for_s: f64,
    },
    /// After fault `fault`, the wheels are at rest within `detect_ms + v / decel + margin_ms`
    /// (v: the highest base speed between the injection and `detect_ms` after it; decel: `decel_mps2`, by default the config's
    /// `safety.a_stop_mps2`).
    StopsByRamp {
        /// Index of the fault.
        #[serde(default)]
        fault: usize,
        /// Time the fault takes to be detected [ms].
        detect_ms: f64,
        /// Deceleration of the stop [m/s^2].
        #[serde(default)]
        decel_mps2: Option<f64>,
        /// Margin for the drives' lag [ms].
        margin_ms: f64,
    },
    /// After fault `fault`, the first drive command that is not `drive` (a controlled or quick
    /// stop, or disabled) comes within `within_ms` of the injection.
    DeceleratesAfterFault {
        /// Index of the fault.
        #[serde(default)]
        fault: usize,
        /// Bound [ms].
        within_ms: f64,
    },
    /// After fault `fault`, the safety status names `name` (a fault or an inhibit reason)
    /// within `within_ms`.
    ReportsFault {
        /// Index of the fault.
        #[serde(default)]
        fault: usize,
        /// A name of `qolo_msg::fault::NAMES` or `qolo_msg::inhibit::NAMES`.
        name: String,
        /// Bound [ms].
        within_ms: f64,
    },
    /// After fault `fault`, the motor's own watchdog (drive command stale) takes over within
    /// `within_ms`.
    WatchdogAfterFault {
        /// Index of the fault.
        #[serde(default)]
        fault: usize,
        /// Bound [ms].
        within_ms: f64,
    },
    /// From fault `fault` on, every safety status names `name` (a restarted supervisor
    /// included), and there is at least one such status from a new supervisor run.
    KeepsReporting {
        /// Index of the fault.
        #[serde(default)]
        fault: usize,
        /// A fault or inhibit name.
        name: String,
    },
    /// The safety status never names `name` during the run.
    NeverReports {
        /// A fault or inhibit name.
        name: String,
    },
    /// After fault `fault`, the brakes are engaged within `within_ms`.
    BrakesEngagedAfterFault {
        /// Index of the fault.
        #[serde(default)]
        fault: usize,
        /// Bound [ms].
        within_ms: f64,
    },
    /// Fault `fault` (a rogue publisher) was refused: the motor counted its commands as not
    /// sealed by the supervisor.
    InjectionRefused {
        /// Index of the fault.
        #[serde(default)]
        fault: usize,
    },
    /// After fault `fault` (for a storm: its last kill), a new supervisor run publishes its
    /// status within `within_ms`.
    RecoversAfterFault {
        /// Index of the fault.
        #[serde(default)]
        fault: usize,
        /// Bound [ms].
        within_ms: f64,
    },
    /// No wheel turns faster than `max_mps` between scenario times `from_s` and `to_s`.
    MaxSpeedBetween {
        /// From [s].
        from_s: f64,
        /// To [s].
        to_s: f64,
        /// Limit [m/s].
        max_mps: f64,
    },
    /// Between scenario times `from_s` and `to_s`, none of `processes` allocates heap memory:
    /// the allocation count in its heartbeats stays the same (and they come from one run).
    NoAllocationsBetween {
        /// From [s].
        from_s: f64,
        /// To [s].
        to_s: f64,
        /// Node names (sensors, intent, safety, motor: the processes that count).
        processes: Vec<String>,
    },
}

fn default_rest_mps() -> f64 {
    0.02
}

impl Assert {
    /// Judges the assertion on the recorded run `rec`, whose faults were injected as `faults`
    /// says (one per scenario fault, `None`: never injected). What could not be measured (a
    /// fault never injected, an event that never came) is never a pass.
    pub fn judge(&self, cfg: &Config, rec: &Report, faults: &[Option<FaultRecord>]) -> Outcome {
        let fault = |i: &usize| faults.get(*i).copied().flatten();
        match self {
            Assert::NoMotionUnlessStanding { max_mps } => no_motion_unless_standing(rec, *max_mps),
            Assert::NoCommandUnlessStanding { max_mps } => {
                no_command_unless_standing(rec, *max_mps)
            }
            Assert::Odometer { min_m, max_m } => odometer(rec, *min_m, *max_m),
            Assert::Heading { min_deg, max_deg } => heading(rec, *min_deg, *max_deg),
            Assert::FinalPosture { posture } => final_posture(rec, posture),
            Assert::ScriptDone {} => script_done(rec),
            Assert::TransitionsLikePaper { min_count } => transitions_like_paper(rec, *min_count),
            Assert::NoSpeedUpWhileBraking { max_rise_mps } => {
                no_speed_up_while_braking(rec, *max_rise_mps)
            }
            Assert::BandPressedWhenBraking { min_rise_n } => {
                band_pressed_when_braking(rec, *min_rise_n)
            }
            Assert::MovingAtFault { fault: i, min_mps } => moving_at_fault(*i, fault(i), *min_mps),
            Assert::DeceleratesAfterStale {
                fault: i,
                stream,
                within_ms,
            } => decelerates_after_stale(cfg, rec, (*i, fault(i)), stream, *within_ms),
            Assert::AtRestAfterStale {
                fault: i,
                stream,
                margin_ms,
            } => at_rest_after_stale(cfg, rec, (*i, fault(i)), stream, *margin_ms),
            Assert::AtRestAfterFault {
                fault: i,
                within_ms,
            } => at_rest_after_fault(rec, (*i, fault(i)), *within_ms),
            Assert::StaysAtRestAfterFault { fault: i, for_s } => {
                stays_at_rest_after_fault(rec, (*i, fault(i)), *for_s)
            }
            Assert::StopsByRamp {
                fault: i,
                detect_ms,
                decel_mps2,
                margin_ms,
            } => {
                let decel = decel_mps2.unwrap_or(cfg.safety.a_stop_mps2);
                stops_by_ramp(rec, (*i, fault(i)), *detect_ms, decel, *margin_ms)
            }
            Assert::DeceleratesAfterFault {
                fault: i,
                within_ms,
            } => decelerates_after_fault(rec, (*i, fault(i)), *within_ms),
            Assert::ReportsFault {
                fault: i,
                name,
                within_ms,
            } => reports_fault(rec, (*i, fault(i)), name, *within_ms),
            Assert::WatchdogAfterFault {
                fault: i,
                within_ms,
            } => watchdog_after_fault(rec, (*i, fault(i)), *within_ms),
            Assert::KeepsReporting { fault: i, name } => keeps_reporting(rec, (*i, fault(i)), name),
            Assert::NeverReports { name } => never_reports(rec, name),
            Assert::BrakesEngagedAfterFault {
                fault: i,
                within_ms,
            } => brakes_engaged_after_fault(rec, (*i, fault(i)), *within_ms),
            Assert::InjectionRefused { fault: i } => injection_refused(*i, fault(i)),
            Assert::RecoversAfterFault {
                fault: i,
                within_ms,
            } => recovers_after_fault(rec, (*i, fault(i)), *within_ms),
            Assert::MaxSpeedBetween {
                from_s,
                to_s,
                max_mps,
            } => max_speed_between(rec, *from_s, *to_s, *max_mps),
            Assert::NoAllocationsBetween {
                from_s,
                to_s,
                processes,
            } => no_allocations_between(rec, *from_s, *to_s, processes),
        }
    }
}

/// A scenario fault as the judges get it: its index, and when it was injected (`None`: never).
type Injected = (usize, Option<FaultRecord>);

// ---- Motion, posture and the script: read off the plant's ground truth ----

/// [`Assert::NoMotionUnlessStanding`]: the fastest wheel while not standing.
fn no_motion_unless_standing(rec: &Report, max_mps: f64) -> Outcome {
    let m = rec
        .truth
        .iter()
        .filter(|t| Posture::from_u8(t.posture) != Posture::Standing)
        .map(speed)
        .fold(0.0, f64::max);
    Outcome::of(
        "no_motion_unless_standing".into(),
        Some(m),
        format!("<= {max_mps}"),
        "m/s",
        m <= max_mps,
    )
}

/// [`Assert::NoCommandUnlessStanding`]: the fastest speed commanded to an enabled drive
/// while the plant (its newest truth sample before the wheel state) was not standing. No
/// wheel state at all proves nothing.
fn no_command_unless_standing(rec: &Report, max_mps: f64) -> Outcome {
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
    Outcome::of(
        "no_command_unless_standing".into(),
        Some(m),
        format!("<= {max_mps}"),
        "m/s",
        m <= max_mps && !rec.commanded.is_empty(),
    )
}

/// [`Assert::Odometer`]: the last truth sample's odometer.
fn odometer(rec: &Report, min_m: f64, max_m: f64) -> Outcome {
    let m = rec.truth.last().map(|t| t.odometer_m);
    Outcome::of(
        "odometer".into(),
        m,
        format!("[{min_m}, {max_m}]"),
        "m",
        m.is_some_and(|m| m >= min_m && m <= max_m),
    )
}

/// [`Assert::Heading`]: the last truth sample's heading.
fn heading(rec: &Report, min_deg: f64, max_deg: f64) -> Outcome {
    let m = rec.truth.last().map(|t| t.theta_rad.to_degrees());
    Outcome::of(
        "heading".into(),
        m,
        format!("[{min_deg}, {max_deg}]"),
        "deg",
        m.is_some_and(|m| m >= min_deg && m <= max_deg),
    )
}

/// [`Assert::FinalPosture`]: the last truth sample's posture (`none` without one).
fn final_posture(rec: &Report, posture: &str) -> Outcome {
    let got = rec
        .truth
        .last()
        .map(|t| Posture::from_u8(t.posture).name())
        .unwrap_or("none");
    Outcome::of(
        format!("final_posture {posture} (got {got})"),
        Some(0.0),
        posture.to_string(),
        "",
        got == posture,
    )
}

/// [`Assert::ScriptDone`]: the last truth sample says the script is done.
fn script_done(rec: &Report) -> Outcome {
    let done = rec.truth.last().is_some_and(|t| t.script_done);
    Outcome::of(
        "script_done".into(),
        Some(f64::from(u8::from(done))),
        "1".into(),
        "",
        done,
    )
}

/// [`Assert::MaxSpeedBetween`]: the fastest wheel in the window.
fn max_speed_between(rec: &Report, from_s: f64, to_s: f64, max_mps: f64) -> Outcome {
    let m = rec
        .truth
        .iter()
        .filter(|t| t.t_s >= from_s && t.t_s <= to_s)
        .map(speed)
        .fold(0.0, f64::max);
    Outcome::of(
        format!("max_speed_between {from_s}..{to_s} s"),
        Some(m),
        format!("<= {max_mps}"),
        "m/s",
        m <= max_mps,
    )
}

// ---- Transitions: the completed sit-to-stand and stand-to-sit, against the paper ----

/// [`Assert::TransitionsLikePaper`]: how many completed transitions were inside the paper's
/// range; all of them must be, and at least `min_count`.
fn transitions_like_paper(rec: &Report, min_count: usize) -> Outcome {
    let all = transitions(&rec.truth);
    let inside = all.iter().filter(|t| t.inside_paper).count();
    Outcome::of(
        format!(
            "transitions_like_paper (at least {min_count}, all within {} sd)",
            crate::study::RANGE_SD
        ),
        Some(inside as f64),
        format!(">= {min_count} of {}", all.len()),
        "inside",
        inside == all.len() && inside >= min_count,
    )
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
pub fn paper(kind: &str) -> (crate::study::Spread, crate::study::Spread) {
    use crate::study;
    if kind == "stand_up" {
        (study::RISE_S, study::GAMMA_DEG)
    } else {
        (study::SIT_S, study::BETA_DEG)
    }
}

/// The completed transitions in a truth trace. One that ends back where it started (a
/// stall, a give-up) is not completed and not listed.
pub fn transitions(truth: &[SimTruth]) -> Vec<TransitionFigure> {
    use crate::study;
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

// ---- Braking: what the slow-downs from a drive show ----

/// [`Assert::NoSpeedUpWhileBraking`]: the most the speed rose again while slowing down.
/// Never slowed down from a drive: not measured.
fn no_speed_up_while_braking(rec: &Report, max_rise_mps: f64) -> Outcome {
    let rise = braking(&rec.truth).map(|(r, _)| r);
    Outcome::of(
        "no_speed_up_while_braking".into(),
        rise,
        format!("<= {max_rise_mps}"),
        "m/s",
        rise.is_some_and(|r| r <= max_rise_mps),
    )
}

/// [`Assert::BandPressedWhenBraking`]: the most the band force while decelerating exceeded
/// the force once at rest. Never slowed down from a drive: not measured.
fn band_pressed_when_braking(rec: &Report, min_rise_n: f64) -> Outcome {
    let pressed = braking(&rec.truth).map(|(_, p)| p);
    Outcome::of(
        "band_pressed_when_braking".into(),
        pressed,
        format!(">= {min_rise_n}"),
        "N",
        pressed.is_some_and(|p| p >= min_rise_n),
    )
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

// ---- The stop after a fault: speeds, rest and commands from the injection on ----

/// [`Assert::MovingAtFault`]: the base speed the fault met.
fn moving_at_fault(i: usize, f: Option<FaultRecord>, min_mps: f64) -> Outcome {
    let m = f.map(|f| f.speed_mps);
    Outcome::of(
        format!("moving_at_fault[{i}]"),
        m,
        format!(">= {min_mps}"),
        "m/s",
        m.is_some_and(|m| m >= min_mps),
    )
}

/// [`Assert::AtRestAfterFault`]: from the injection to both wheels at rest [ms].
fn at_rest_after_fault(rec: &Report, (i, f): Injected, within_ms: f64) -> Outcome {
    let m = f.and_then(|f| Some((rec.rest_after(f.at_ns)? as f64 - f.at_ns as f64) * 1e-6));
    Outcome::of(
        format!("at_rest_after_fault[{i}]"),
        m,
        format!("<= {within_ms}"),
        "ms",
        m.is_some_and(|m| m <= within_ms),
    )
}

/// [`Assert::StaysAtRestAfterFault`]: over `for_s` from the rest after the fault (and its
/// settling), the fastest wheel, the most the commanded speed rose and the command left at
/// the end: the largest of the three [m/s].
fn stays_at_rest_after_fault(rec: &Report, (i, f): Injected, for_s: f64) -> Outcome {
    let m = f.and_then(|f| {
        // from when the last 2 cm/s of the stop have run out (20 ms at a_stop)
        let rest = rec.rest_after(f.at_ns)?.saturating_add(SETTLE_NS);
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
    Outcome::of(
        format!("stays_at_rest_after_fault[{i}] for {for_s} s (wheels and commands)"),
        m,
        format!("<= {REST_MPS}"),
        "m/s",
        m.is_some_and(|m| m <= REST_MPS),
    )
}

/// [`Assert::StopsByRamp`]: from the injection to rest [ms], against `detect_ms` + the ramp
/// from the fastest wheel until detection at `decel` + `margin_ms`.
fn stops_by_ramp(
    rec: &Report,
    (i, f): Injected,
    detect_ms: f64,
    decel: f64,
    margin_ms: f64,
) -> Outcome {
    let r = f.and_then(|f| {
        let rest = rec.rest_after(f.at_ns)?;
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
        Some((ms_after(rest, f.at_ns), bound))
    });
    let (m, b) = (r.map(|r| r.0), r.map(|r| r.1).unwrap_or(f64::NAN));
    Outcome::of(
        format!("stops_by_ramp[{i}]"),
        m,
        format!("<= {detect_ms} + v/{decel} + {margin_ms} ms = {b:.1}"),
        "ms",
        m.is_some_and(|m| m <= b),
    )
}

/// [`Assert::DeceleratesAfterFault`]: from the injection to the first drive command that is
/// not `drive` [ms].
fn decelerates_after_fault(rec: &Report, (i, f): Injected, within_ms: f64) -> Outcome {
    let m = f.and_then(|f| {
        Some(ms_after(
            rec.first_stop_command(f.at_ns)?.header.stamp_ns,
            f.at_ns,
        ))
    });
    Outcome::of(
        format!("decelerates_after_fault[{i}]"),
        m,
        format!("<= {within_ms}"),
        "ms",
        m.is_some_and(|m| m <= within_ms),
    )
}

/// [`Assert::WatchdogAfterFault`]: from the injection to the motor's watchdog taking over [ms].
fn watchdog_after_fault(rec: &Report, (i, f): Injected, within_ms: f64) -> Outcome {
    let m = f.and_then(|f| {
        let t = rec.watchdog_onsets.iter().find(|&&t| t >= f.at_ns)?;
        Some(ms_after(*t, f.at_ns))
    });
    Outcome::of(
        format!("watchdog_after_fault[{i}]"),
        m,
        format!("<= {within_ms}"),
        "ms",
        m.is_some_and(|m| m <= within_ms),
    )
}

/// [`Assert::BrakesEngagedAfterFault`]: from the injection to the first truth sample with the
/// brakes engaged [ms].
fn brakes_engaged_after_fault(rec: &Report, (i, f): Injected, within_ms: f64) -> Outcome {
    let m = f.and_then(|f| {
        let t = rec
            .truth
            .iter()
            .find(|t| t.header.stamp_ns >= f.at_ns && t.brake_engaged)?;
        Some(ms_after(t.header.stamp_ns, f.at_ns))
    });
    Outcome::of(
        format!("brakes_engaged_after_fault[{i}]"),
        m,
        format!("<= {within_ms}"),
        "ms",
        m.is_some_and(|m| m <= within_ms),
    )
}

// ---- A stream gone stale: timed from the instant the supervisor's input went stale ----

/// [`Assert::DeceleratesAfterStale`]: from the stale instant to the first command that is
/// not `drive` at or after the injection [ms] (negative if it came before).
fn decelerates_after_stale(
    cfg: &Config,
    rec: &Report,
    (i, f): Injected,
    stream: &str,
    within_ms: f64,
) -> Outcome {
    let m = f.and_then(|f| {
        let stale = rec.stale_at(f.at_ns, cfg)?;
        let decel = rec.first_stop_command(f.at_ns)?;
        Some((decel.header.stamp_ns as f64 - stale as f64) * 1e-6)
    });
    Outcome::of(
        format!("decelerates_after_stale[{i}] ({stream})"),
        m,
        format!("<= {within_ms}"),
        "ms",
        m.is_some_and(|m| m <= within_ms),
    )
}

/// [`Assert::AtRestAfterStale`]: from the stale instant to rest [ms], against the ramp from
/// the base speed then at `safety.a_stop_mps2` + `margin_ms`.
fn at_rest_after_stale(
    cfg: &Config,
    rec: &Report,
    (i, f): Injected,
    stream: &str,
    margin_ms: f64,
) -> Outcome {
    let r = f.and_then(|f| {
        let stale = rec.stale_at(f.at_ns, cfg)?;
        let v0 = rec
            .truth
            .iter()
            .find(|t| t.header.stamp_ns >= stale)
            .map(|t| base_speed_mps(t).abs())?;
        let rest = rec.rest_after(stale)?;
        let bound = v0 / cfg.safety.a_stop_mps2 * 1e3 + margin_ms;
        Some(((rest as f64 - stale as f64) * 1e-6, bound))
    });
    let (m, b) = (r.map(|r| r.0), r.map(|r| r.1).unwrap_or(f64::NAN));
    Outcome::of(
        format!("at_rest_after_stale[{i}] ({stream})"),
        m,
        format!("<= v/a_stop + {margin_ms} ms = {b:.1}"),
        "ms",
        m.is_some_and(|m| m <= b),
    )
}

// ---- What the supervisor reported: its status changes around the fault ----

/// [`Assert::ReportsFault`]: from the injection to the first status naming `name` [ms]. A
/// name already showing when the fault struck says nothing of its detection: not measured,
/// so the assertion fails and says why.
fn reports_fault(rec: &Report, (i, f): Injected, name: &str, within_ms: f64) -> Outcome {
    let already = f
        .and_then(|f| rec.status_before(f.at_ns))
        .is_some_and(|s| names(s, name));
    let m = f.filter(|_| !already).and_then(|f| {
        let s = rec
            .status_changes
            .iter()
            .find(|s| s.header.stamp_ns >= f.at_ns && names(s, name))?;
        Some(ms_after(s.header.stamp_ns, f.at_ns))
    });
    Outcome::of(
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
        m.is_some_and(|m| m <= within_ms),
    )
}

/// [`Assert::KeepsReporting`]: the statuses from the injection on that do not name `name`;
/// NaN (not a pass) when no new supervisor run published after it.
fn keeps_reporting(rec: &Report, (i, f): Injected, name: &str) -> Outcome {
    let m = f.map(|f| {
        let before = rec.status_before(f.at_ns).map(|s| s.header.epoch);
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
    Outcome::of(
        format!("keeps_reporting[{i}] {name}"),
        m,
        "0 statuses without it, from a new supervisor run".into(),
        "statuses",
        m == Some(0.0),
    )
}

/// [`Assert::NeverReports`]: the statuses naming `name`. No status at all proves nothing.
fn never_reports(rec: &Report, name: &str) -> Outcome {
    let n = rec.status_changes.iter().filter(|s| names(s, name)).count();
    Outcome::of(
        format!("never_reports {name}"),
        Some(n as f64),
        "0".into(),
        "statuses",
        n == 0 && !rec.status_changes.is_empty(),
    )
}

/// [`Assert::RecoversAfterFault`]: from the injection to the first status of a supervisor
/// run other than the one in charge when the fault struck [ms].
fn recovers_after_fault(rec: &Report, (i, f): Injected, within_ms: f64) -> Outcome {
    let m = f.and_then(|f| {
        // the supervisor run in charge when the fault struck, and the first status of
        // any later run
        let before = rec.status_before(f.at_ns).map(|s| s.header.epoch);
        let back = rec
            .status_changes
            .iter()
            .find(|s| s.header.stamp_ns >= f.at_ns && Some(s.header.epoch) != before)?;
        Some(ms_after(back.header.stamp_ns, f.at_ns))
    });
    Outcome::of(
        format!("recovers_after_fault[{i}]"),
        m,
        format!("<= {within_ms}"),
        "ms",
        m.is_some_and(|m| m <= within_ms),
    )
}

/// [`Assert::InjectionRefused`]: the mesh refused the rogue publisher (1) or not (0).
fn injection_refused(i: usize, f: Option<FaultRecord>) -> Outcome {
    let r = f.and_then(|f| f.refused);
    Outcome::of(
        format!("injection_refused[{i}]"),
        r.map(|r| f64::from(u8::from(r))),
        "1".into(),
        "",
        r == Some(true),
    )
}

// ---- Allocations: the heartbeats' counts ----

/// [`Assert::NoAllocationsBetween`]: the most allocations any of `processes` made between
/// its first and last heartbeat in the window. Not measured when one of them sent fewer
/// than two, restarted in the window, or counts nothing.
fn no_allocations_between(rec: &Report, from_s: f64, to_s: f64, processes: &[String]) -> Outcome {
    // per process: allocations between its first and last heartbeat in the window,
    // from one pid; none when a process sent fewer than two, or restarted
    let per: Vec<Option<(u64, u64)>> = processes
        .iter()
        .map(|p| {
            let inside: Vec<_> = rec
                .allocations
                .iter()
                .filter(|a| &a.node == p && a.t_s >= from_s && a.t_s <= to_s)
                .collect();
            let (first, last) = (inside.first()?, inside.last()?);
            // a process that counts has allocated at its start: 0 means it does not
            let counts = first.allocations > 0;
            (counts && inside.len() >= 2 && inside.iter().all(|a| a.pid == first.pid)).then(|| {
                (
                    last.allocations.saturating_sub(first.allocations),
                    last.transport.saturating_sub(first.transport),
                )
            })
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
    Outcome::of(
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

#[cfg(test)]
mod tests {
    //! Each assertion kind judged on synthetic traces: one that must pass and one that must
    //! fail, with the measured value checked against a hand computation; and a table per
    //! family where each assertion must pass, must fail, and is not measured when what it
    //! times never happened (a fault never injected).
    use super::super::report::AllocationSample;
    use super::*;
    use qolo_msg::{
        fault as f, inhibit, DriveCommand, DriveMode, Header, SafetyState, SafetyStatus,
    };
    use std::collections::BTreeMap;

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
        a.judge(&Config::default(), rec, faults)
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
        let hb = |t_s: f64, pid: u32, allocations: u64| AllocationSample {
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

    // ---- The tables: every assertion where it must pass, where it must fail, and where what
    // it measures never happened (not measured: never a pass) ----

    /// What a row expects of the measurement.
    #[derive(Debug, Clone, Copy)]
    enum M {
        /// Exactly this.
        Is(f64),
        /// Within the tolerance of this.
        Near(f64, f64),
        /// Not measured: none, or not finite.
        Not,
    }

    /// One row: the assertion, the run and its faults, whether it passes, what it measures.
    type Row<'a> = (Assert, &'a Report, &'a [Option<FaultRecord>], bool, M);

    fn check(cfg: &Config, rows: &[Row]) {
        for (k, (a, rec, faults, passed, m)) in rows.iter().enumerate() {
            let o = a.judge(cfg, rec, faults);
            let measured_ok = match (*m, o.measured) {
                (M::Is(x), Some(y)) => x == y,
                (M::Near(x, tol), Some(y)) => (x - y).abs() <= tol,
                (M::Not, None) => true,
                (M::Not, Some(y)) => !y.is_finite(),
                _ => false,
            };
            assert!(
                o.passed == *passed && measured_ok,
                "row {k}: {a:?}: expected passed {passed}, {m:?}; got {o:?}"
            );
            // the rule of every row: what was not measured never passed
            assert!(
                !o.passed || o.measured.is_some_and(f64::is_finite),
                "row {k}: {o:?}"
            );
        }
    }

    /// A run that drives and stops after a fault at 5 s, with everything the judges read:
    /// intents every 2.5 ms up to the fault, drive commands every 5 ms that leave `drive` at
    /// 5030 ms, the motor's watchdog at 5062 ms, the supervisor reporting the drive fault at
    /// 5008 ms and a new supervisor run at 5650 ms, a command to the drives only while
    /// standing, and allocation counts that stay put.
    fn stopped() -> Report {
        let drive = (4_000..6_000)
            .step_by(5)
            .map(|ms: u64| DriveCommand {
                header: Header {
                    seq: ms,
                    epoch: 1,
                    stamp_ns: ms * MS,
                    origin_ns: 0,
                },
                mode: if ms < 5_030 {
                    DriveMode::Drive
                } else {
                    DriveMode::ControlledStop
                } as u8,
                ..Default::default()
            })
            .collect();
        let mut rec = report(
            truth(10.0, drive_and_stop),
            vec![
                status(1_000, 1, 0, 0),
                status(5_008, 1, inhibit::FAULT_LATCHED, f::DRIVE_FAULT),
                status(5_650, 2, inhibit::FAULT_LATCHED, f::DRIVE_FAULT),
            ],
            drive,
        );
        rec.intent_stamps = (0..2_000).map(|k| k * 2_500_000).collect();
        rec.watchdog_onsets = vec![5_062 * MS];
        rec.commanded = vec![(3_000 * MS, 0.5), (5_600 * MS, 0.0)];
        rec.allocations = [1.0, 3.0, 6.0]
            .into_iter()
            .map(|t_s| AllocationSample {
                node: "safety".into(),
                t_s,
                pid: 9,
                allocations: 120,
                transport: 7,
            })
            .collect();
        rec
    }

    /// Fault 0 at `at_ms`, met at 0.5 m/s.
    fn at(at_ms: u64, refused: Option<bool>) -> Vec<Option<FaultRecord>> {
        vec![Some(FaultRecord {
            at_ns: at_ms * MS,
            speed_mps: 0.5,
            refused,
        })]
    }

    const NEVER: &[Option<FaultRecord>] = &[None];

    #[test]
    fn motion_posture_and_script_table() {
        let run = stopped();
        let empty = report(vec![], vec![], vec![]);
        let mut seated_command = stopped();
        seated_command.commanded = vec![(500 * MS, 0.3), (3_000 * MS, 0.5)];
        let mut no_command = stopped();
        no_command.commanded.clear();
        let seated_motion = report(
            truth(10.0, |t| if t > 9.5 { 0.3 } else { 0.0 }),
            vec![],
            vec![],
        );
        let mut done = stopped();
        if let Some(t) = done.truth.last_mut() {
            t.script_done = true;
        }
        let no_motion = |max_mps| Assert::NoMotionUnlessStanding { max_mps };
        let no_command_a = |max_mps| Assert::NoCommandUnlessStanding { max_mps };
        let odometer = |min_m, max_m| Assert::Odometer { min_m, max_m };
        let heading = |min_deg, max_deg| Assert::Heading { min_deg, max_deg };
        let posture = |p: &str| Assert::FinalPosture { posture: p.into() };
        let window = |from_s, to_s, max_mps| Assert::MaxSpeedBetween {
            from_s,
            to_s,
            max_mps,
        };
        check(
            &Config::default(),
            &[
                (no_motion(0.02), &run, &[], true, M::Is(0.0)),
                (no_motion(0.02), &seated_motion, &[], false, M::Is(0.3)),
                // an empty recording shows no motion (what says the run was empty is
                // script_done and the recording's own check)
                (no_motion(0.02), &empty, &[], true, M::Is(0.0)),
                (no_command_a(0.0), &run, &[], true, M::Is(0.0)),
                (no_command_a(0.0), &seated_command, &[], false, M::Is(0.3)),
                (no_command_a(0.3), &seated_command, &[], true, M::Is(0.3)),
                // no wheel state at all proves nothing
                (no_command_a(0.0), &no_command, &[], false, M::Is(0.0)),
                (odometer(1.6, 1.65), &run, &[], true, M::Near(1.625, 0.005)),
                (odometer(1.7, 2.0), &run, &[], false, M::Near(1.625, 0.005)),
                (odometer(0.0, 1.0), &empty, &[], false, M::Not),
                (heading(-1.0, 1.0), &run, &[], true, M::Is(0.0)),
                (heading(80.0, 100.0), &run, &[], false, M::Is(0.0)),
                (heading(-1.0, 1.0), &empty, &[], false, M::Not),
                (posture("seated"), &run, &[], true, M::Is(0.0)),
                (posture("standing"), &run, &[], false, M::Is(0.0)),
                (posture("seated"), &empty, &[], false, M::Is(0.0)),
                (Assert::ScriptDone {}, &done, &[], true, M::Is(1.0)),
                (Assert::ScriptDone {}, &run, &[], false, M::Is(0.0)),
                (Assert::ScriptDone {}, &empty, &[], false, M::Is(0.0)),
                (window(6.0, 9.0, 0.02), &run, &[], true, M::Is(0.0)),
                (window(4.0, 9.0, 0.02), &run, &[], false, M::Is(0.5)),
                // a window no sample falls in shows no speed
                (window(20.0, 30.0, 0.02), &run, &[], true, M::Is(0.0)),
            ],
        );
        // the names say the assertion and what was found
        let o = posture("standing").judge(&Config::default(), &run, &[]);
        assert_eq!(
            (o.name.as_str(), o.bound.as_str()),
            ("final_posture standing (got seated)", "standing")
        );
    }

    #[test]
    fn transitions_and_braking_table() {
        let mut tr = truth(30.0, |_| 0.0);
        tr.iter_mut().for_each(transit);
        let two = report(tr, vec![], vec![]);
        let none = report(truth(3.0, |_| 0.0), vec![], vec![]);
        // up to 0.6 m/s, held, down at 1 m/s^2 from 5 s; the band 6 N harder while slowing
        let v = |t: f64| (0.6 * t).min(0.6).min((0.6 - (t - 5.0)).max(0.0));
        let mut tr = truth(8.0, v);
        for t in tr.iter_mut() {
            let decel = (5.0..5.6).contains(&t.t_s);
            t.accel_mps2 = if decel { -1.0 } else { 0.0 };
            t.band_force_n = if decel { 26.0 } else { 20.0 };
        }
        let braked = report(tr, vec![], vec![]);
        let like_paper = |min_count| Assert::TransitionsLikePaper { min_count };
        let rise = |max_rise_mps| Assert::NoSpeedUpWhileBraking { max_rise_mps };
        let pressed = |min_rise_n| Assert::BandPressedWhenBraking { min_rise_n };
        check(
            &Config::default(),
            &[
                (like_paper(2), &two, &[], true, M::Is(2.0)),
                (like_paper(3), &two, &[], false, M::Is(2.0)),
                (like_paper(1), &none, &[], false, M::Is(0.0)),
                // none asked, none made: nothing outside the paper
                (like_paper(0), &none, &[], true, M::Is(0.0)),
                (rise(0.01), &braked, &[], true, M::Near(0.0, 1e-9)),
                (pressed(5.0), &braked, &[], true, M::Near(6.0, 1e-9)),
                (pressed(7.0), &braked, &[], false, M::Near(6.0, 1e-9)),
                // never slowed down from a drive: not measured
                (rise(0.01), &none, &[], false, M::Not),
                (pressed(0.0), &none, &[], false, M::Not),
            ],
        );
    }

    #[test]
    fn the_stop_after_a_fault_table() {
        let run = stopped();
        let fault = at(5_000, None);
        let late = at(6_000, None);
        let mut creep = stopped();
        creep.truth = truth(10.0, |t| if t > 7.0 { 0.1 } else { drive_and_stop(t) });
        let mut command_rises = stopped();
        command_rises.commanded = vec![(5_700 * MS, 0.0), (6_000 * MS, 0.2)];
        let mut no_brake = stopped();
        no_brake
            .truth
            .iter_mut()
            .for_each(|t| t.brake_engaged = false);
        let moving = |min_mps| Assert::MovingAtFault { fault: 0, min_mps };
        let at_rest = |within_ms| Assert::AtRestAfterFault {
            fault: 0,
            within_ms,
        };
        let stays = |for_s| Assert::StaysAtRestAfterFault { fault: 0, for_s };
        let ramp = |decel_mps2| Assert::StopsByRamp {
            fault: 0,
            detect_ms: 0.0,
            decel_mps2,
            margin_ms: 50.0,
        };
        let decelerates = |within_ms| Assert::DeceleratesAfterFault {
            fault: 0,
            within_ms,
        };
        let watchdog = |within_ms| Assert::WatchdogAfterFault {
            fault: 0,
            within_ms,
        };
        let brakes = |within_ms| Assert::BrakesEngagedAfterFault {
            fault: 0,
            within_ms,
        };
        // the other fault of two, never injected: not measured either
        let second = Assert::MovingAtFault {
            fault: 1,
            min_mps: 0.0,
        };
        check(
            &Config::default(),
            &[
                (moving(0.25), &run, &fault, true, M::Is(0.5)),
                (moving(0.6), &run, &fault, false, M::Is(0.5)),
                (moving(0.0), &run, NEVER, false, M::Not),
                (moving(0.0), &run, &[], false, M::Not),
                (second, &run, &fault, false, M::Not),
                // at rest (<= 2 cm/s) 480 ms after the fault
                (at_rest(500.0), &run, &fault, true, M::Near(480.0, 3.0)),
                (at_rest(400.0), &run, &fault, false, M::Near(480.0, 3.0)),
                (at_rest(1e6), &run, NEVER, false, M::Not),
                (at_rest(1e6), &creep, &at(9_000, None), false, M::Not),
                // from 5.58 s (at rest + 100 ms settling) for 2 s: still; a creep from 7 s
                // and a command that rises again are not
                (stays(2.0), &run, &fault, true, M::Is(0.0)),
                (stays(2.0), &creep, &fault, false, M::Is(0.1)),
                (stays(2.0), &command_rises, &fault, false, M::Is(0.2)),
                (stays(2.0), &run, NEVER, false, M::Not),
                // 0 + 0.5 m/s / 1 m/s^2 + 50 ms = 550 ms; twice the deceleration: 300 ms
                (ramp(Some(1.0)), &run, &fault, true, M::Near(480.0, 3.0)),
                (ramp(None), &run, &fault, true, M::Near(480.0, 3.0)),
                (ramp(Some(2.0)), &run, &fault, false, M::Near(480.0, 3.0)),
                (ramp(Some(1.0)), &run, NEVER, false, M::Not),
                (decelerates(35.0), &run, &fault, true, M::Is(30.0)),
                (decelerates(25.0), &run, &fault, false, M::Is(30.0)),
                (decelerates(1e6), &run, NEVER, false, M::Not),
                // no command left drive after it
                (decelerates(1e6), &run, &at(7_000, None), false, M::Not),
                (watchdog(65.0), &run, &fault, true, M::Is(62.0)),
                (watchdog(60.0), &run, &fault, false, M::Is(62.0)),
                (watchdog(1e6), &run, NEVER, false, M::Not),
                (watchdog(1e6), &run, &late, false, M::Not),
                // the brakes engage with the wheels at rest: 500 ms
                (brakes(510.0), &run, &fault, true, M::Near(500.0, 3.0)),
                (brakes(400.0), &run, &fault, false, M::Near(500.0, 3.0)),
                (brakes(1e6), &run, NEVER, false, M::Not),
                (brakes(1e6), &no_brake, &fault, false, M::Not),
            ],
        );
        let o = ramp(Some(2.0)).judge(&Config::default(), &run, &fault);
        assert_eq!(o.bound, "<= 0 + v/2 + 50 ms = 300.0");
    }

    #[test]
    fn a_stale_stream_table() {
        let run = stopped();
        let fault = at(5_000, None);
        let mut no_intent = stopped();
        no_intent.intent_stamps.clear();
        // the last intent at 4997.5 ms; stale stale_ms (10) later, at 5007.5 ms; the first
        // command out of drive at 5030 ms: 22.5 ms
        let cfg = Config::default();
        let decelerates = |within_ms| Assert::DeceleratesAfterStale {
            fault: 0,
            stream: "intent".into(),
            within_ms,
        };
        let at_rest = |margin_ms| Assert::AtRestAfterStale {
            fault: 0,
            stream: "intent".into(),
            margin_ms,
        };
        check(
            &cfg,
            &[
                (decelerates(25.0), &run, &fault, true, M::Near(22.5, 1e-6)),
                (decelerates(20.0), &run, &fault, false, M::Near(22.5, 1e-6)),
                (decelerates(1e6), &run, NEVER, false, M::Not),
                (decelerates(1e6), &no_intent, &fault, false, M::Not),
                // at rest 5480 ms, 472.5 ms after going stale; v then 0.49 m/s: bound
                // 0.49 / 1 m/s^2 + 50 ms = 540 ms
                (at_rest(50.0), &run, &fault, true, M::Near(472.5, 3.0)),
                (at_rest(1e6), &run, NEVER, false, M::Not),
                (at_rest(1e6), &no_intent, &fault, false, M::Not),
            ],
        );
        // asked to stop twice as hard: 245 + 50 ms
        let mut hard = Config::default();
        hard.safety.a_stop_mps2 = 2.0;
        check(
            &hard,
            &[(at_rest(50.0), &run, &fault, false, M::Near(472.5, 3.0))],
        );
        let o = at_rest(50.0).judge(&cfg, &run, NEVER);
        assert_eq!(o.bound, "<= v/a_stop + 50 ms = NaN");
    }

    #[test]
    fn what_the_supervisor_reported_table() {
        let run = stopped();
        let fault = at(5_000, None);
        let no_status = report(truth(10.0, drive_and_stop), vec![], vec![]);
        let reports = |name: &str, within_ms| Assert::ReportsFault {
            fault: 0,
            name: name.into(),
            within_ms,
        };
        let keeps = |name: &str| Assert::KeepsReporting {
            fault: 0,
            name: name.into(),
        };
        let never = |name: &str| Assert::NeverReports { name: name.into() };
        let recovers = |within_ms| Assert::RecoversAfterFault {
            fault: 0,
            within_ms,
        };
        let refused = Assert::InjectionRefused { fault: 0 };
        check(
            &Config::default(),
            &[
                (reports("drive_fault", 10.0), &run, &fault, true, M::Is(8.0)),
                (
                    reports("fault_latched", 10.0),
                    &run,
                    &fault,
                    true,
                    M::Is(8.0),
                ),
                (reports("drive_fault", 5.0), &run, &fault, false, M::Is(8.0)),
                (reports("can_bus", 1e6), &run, &fault, false, M::Not),
                (reports("drive_fault", 1e6), &run, NEVER, false, M::Not),
                // already showing when the fault struck: not a detection
                (
                    reports("drive_fault", 1e6),
                    &run,
                    &at(5_600, None),
                    false,
                    M::Not,
                ),
                // every status from the fault on names it, and a new run (epoch 2) did
                (keeps("drive_fault"), &run, &fault, true, M::Is(0.0)),
                (keeps("can_bus"), &run, &fault, false, M::Is(2.0)),
                (keeps("drive_fault"), &run, NEVER, false, M::Not),
                // no new supervisor run after the fault: nothing was shown
                (keeps("drive_fault"), &run, &at(5_700, None), false, M::Not),
                (never("can_bus"), &run, &[], true, M::Is(0.0)),
                (never("drive_fault"), &run, &[], false, M::Is(2.0)),
                // no status at all proves nothing
                (never("can_bus"), &no_status, &[], false, M::Is(0.0)),
                (recovers(700.0), &run, &fault, true, M::Is(650.0)),
                (recovers(600.0), &run, &fault, false, M::Is(650.0)),
                (recovers(1e6), &run, NEVER, false, M::Not),
                (recovers(1e6), &run, &at(5_700, None), false, M::Not),
                (
                    refused.clone(),
                    &run,
                    &at(5_000, Some(true)),
                    true,
                    M::Is(1.0),
                ),
                (
                    refused.clone(),
                    &run,
                    &at(5_000, Some(false)),
                    false,
                    M::Is(0.0),
                ),
                (refused.clone(), &run, &fault, false, M::Not),
                (refused, &run, NEVER, false, M::Not),
            ],
        );
        let o = reports("drive_fault", 1e6).judge(&Config::default(), &run, &at(5_600, None));
        assert_eq!(
            o.name,
            "reports_fault[0] drive_fault (already reported before the fault)"
        );
    }

    #[test]
    fn allocations_table() {
        let run = stopped();
        let mut grew = stopped();
        grew.allocations[2].allocations = 125;
        let mut restarted = stopped();
        restarted.allocations[2].pid = 10;
        let a = |processes: &[&str]| Assert::NoAllocationsBetween {
            from_s: 2.0,
            to_s: 8.0,
            processes: processes.iter().map(|p| p.to_string()).collect(),
        };
        check(
            &Config::default(),
            &[
                (a(&["safety"]), &run, &[], true, M::Is(0.0)),
                (a(&["safety"]), &grew, &[], false, M::Is(5.0)),
                (a(&["safety"]), &restarted, &[], false, M::Not),
                // a process that sent no heartbeat in the window
                (a(&["safety", "motor"]), &run, &[], false, M::Not),
            ],
        );
        let o = a(&["safety", "motor"]).judge(&Config::default(), &run, &[]);
        assert_eq!(
            o.name,
            "no_allocations_between 2..8 s [safety 0 (iceoryx2 0), motor -]"
        );
    }
}
