//! Scenario files (TOML): the scripted user's steps, timed fault injections, and assertions
//! with their bounds. Parsed here, run by the sim (steps) and by `qolo up` (faults, asserts).
//!
//! An assertion is declared and judged in [`assert`]: `qolo up` records the run into a
//! [`Report`] ([`report`]) and asks each [`Assert`] for its [`Outcome`].

pub mod assert;
pub mod report;

pub use assert::{transitions, Assert, TransitionFigure};
pub use report::{base_speed_mps, AllocationSample, FaultRecord, Outcome, Rate, Report};

use qolo_config::clip::{bound_message, clip, quote};
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// A whole scenario.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Short name.
    pub name: String,
    /// What it shows.
    #[serde(default)]
    pub description: String,
    /// Hard time limit of the run [s]; a script still running then fails `script_done`.
    pub duration_s: f64,
    /// The user is already standing (lever locked) when the device powers up.
    #[serde(default)]
    pub start_standing: bool,
    /// Keep the latches an earlier run of the instance left (a scenario about latches across
    /// launches). Without it a scenario starts as a fresh device: `qolo up` forgets them first.
    #[serde(default)]
    pub keep_latches: bool,
    /// The user the plant carries (`sim.user_seed` when absent): 0 the paper's mean user,
    /// any other value a draw from the study's distributions.
    #[serde(default)]
    pub user_seed: Option<u64>,
    /// Slope of the ground, uphill ahead positive [deg] (`sim.slope_deg` when absent).
    #[serde(default)]
    pub slope_deg: Option<f64>,
    /// Order in which `qolo up` starts the processes after the sim (default: logger,
    /// sensors, intent, safety, motor). Each must appear once.
    #[serde(default)]
    pub start_order: Option<Vec<String>>,
    /// The user's steps, run one after the other.
    #[serde(default, rename = "step")]
    pub steps: Vec<Step>,
    /// Faults injected by `qolo up`.
    #[serde(default, rename = "fault")]
    pub faults: Vec<Fault>,
    /// Checks made on the recorded run.
    #[serde(default, rename = "assert")]
    pub asserts: Vec<Assert>,
}

/// One step of the scripted user. Each step ends when its goal is reached. The steps without
/// fields are empty struct variants, not unit ones: serde ignores `deny_unknown_fields` for
/// the unit variants of an internally tagged enum, so `hold_s` on `stand_up` went unseen.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "action", rename_all = "snake_case", deny_unknown_fields)]
pub enum Step {
    /// Stay relaxed (neutral torso) for `hold_s`.
    Wait {
        /// Duration [s].
        hold_s: f64,
    },
    /// Unlock the lever, stand up, lock the lever.
    StandUp {},
    /// Unlock the lever, sit down, lock the lever.
    SitDown {},
    /// Lock the lever.
    LockLever {},
    /// Unlock the lever.
    UnlockLever {},
    /// Lean with the torso for `hold_s`: `forward` 0..1, `rotate` -1 (left) ..1 (right).
    Lean {
        /// Lean amount 0..1.
        forward: f64,
        /// Rotation -1..1.
        #[serde(default)]
        rotate: f64,
        /// Duration [s].
        hold_s: f64,
    },
    /// Press both ends of the bar (backward gesture) with `amount` 0..1 for `hold_s`.
    PressEnds {
        /// Amount 0..1.
        amount: f64,
        /// Duration [s].
        hold_s: f64,
    },
    /// Lean forward until the base has travelled `distance_m`, then relax and wait for standstill.
    Drive {
        /// Distance [m].
        distance_m: f64,
        /// Lean amount 0..1.
        lean: f64,
    },
    /// Press the reset button for `hold_s` (clears a latched fault at rest, DESIGN section 6).
    PressReset {
        /// Duration [s].
        #[serde(default = "default_reset_hold_s")]
        hold_s: f64,
    },
    /// Rotate the torso until the heading changed by `angle_deg` (positive: counter-clockwise),
    /// then relax and wait for standstill.
    Turn {
        /// Heading change [deg].
        angle_deg: f64,
        /// Lean amount 0..1.
        lean: f64,
    },
}

fn default_two() -> usize {
    2
}

/// A press long enough for the 10 ms debounce and a few supervisor cycles.
fn default_reset_hold_s() -> f64 {
    0.2
}

/// A fault to inject. Process and mesh faults are injected by `qolo up`; plant faults by the
/// sim, which marks each in `SimTruth::injected` at the step it takes effect.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultAction {
    /// SIGKILL to `process`.
    Kill,
    /// SIGSTOP to `process`.
    Stop,
    /// SIGCONT to `process`.
    Cont,
    /// A rogue publishes drive commands (0.3 m/s forward) and brake releases at 200 Hz: its
    /// own unsealed ones, the supervisor's with the speed edited, and the supervisor's played
    /// back. None may move a wheel or release a brake.
    RogueDrivePublisher,
    /// Frames with unknown ids and wrong lengths flood the wheel bus at `rate_hz`.
    CanFlood,
    /// Busy threads, one per CPU, load the machine for `for_s` (CPU overload).
    CpuLoad,
    /// The wall clock (CLOCK_REALTIME) of every process jumps by `step_s` (via the shim that
    /// `qolo up` preloads for such scenarios). The monotonic clock is untouched.
    ClockStep,
    /// Torso channel `channel` reads 0 V (broken wire).
    SensorOpen,
    /// Torso channel `channel` reads the supply rail.
    SensorRail,
    /// Torso channel `channel` reads NaN.
    SensorNan,
    /// Torso channel `channel` reads +Inf.
    SensorInf,
    /// Torso channel `channel` holds its value exactly (a stuck sensor, no noise).
    SensorStuck,
    /// Every channel holds its value exactly (the ADC repeats its last frame).
    AdcFrozen,
    /// The sitting end-switch closes while the standing one is closed.
    BothEndSwitches,
    /// The standing end-switch opens (lever still locked).
    StandingSwitchOpen,
    /// The standing end-switch bounces open for one plant step in every eight.
    SwitchChatter,
    /// The user pulls the lock lever open.
    LeverUnlock,
    /// The exoskeleton jams where it is (no posture change any more).
    ExoJam,
    /// The brake feedback reads engaged whatever the brake does.
    BrakeFeedbackEngaged,
    /// The brake feedback reads released whatever the brake does.
    BrakeFeedbackReleased,
    /// Wheel drive `wheel` goes to its fault state.
    DriveFault,
    /// Wheel `wheel` is blocked: it does not turn whatever it is commanded.
    WheelStall,
    /// Wheel drive `wheel` reboots (boot-up, pre-operational, switch-on disabled).
    DriveReboot,
    /// The user relaxes the torso (lets go of the gesture).
    UserLetsGo,
    /// The user leaves the device: no torso contact at all.
    UserLeaves,
    /// The emergency input is pressed.
    Emergency,
    /// Something is planted where the supervisor keeps its latches (`store_path`: at the
    /// temporary path it writes through, a folder with a file in it; at the store itself, a
    /// folder in place of the file): every later write of the store fails, and a restarted
    /// supervisor cannot read it. With `for_s`, removed after that time.
    PlantAtLatchStore,
}

impl FaultAction {
    /// Injected by the sim (in the plant), not by `qolo up`.
    pub fn by_sim(self) -> bool {
        !matches!(
            self,
            FaultAction::Kill
                | FaultAction::Stop
                | FaultAction::Cont
                | FaultAction::RogueDrivePublisher
                | FaultAction::CanFlood
                | FaultAction::ClockStep
                | FaultAction::CpuLoad
                | FaultAction::PlantAtLatchStore
        )
    }

    fn needs_process(self) -> bool {
        matches!(
            self,
            FaultAction::Kill | FaultAction::Stop | FaultAction::Cont
        )
    }

    fn needs_channel(self) -> bool {
        matches!(
            self,
            FaultAction::SensorOpen
                | FaultAction::SensorRail
                | FaultAction::SensorNan
                | FaultAction::SensorInf
                | FaultAction::SensorStuck
        )
    }
}

/// A wheel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Side {
    /// Left wheel.
    #[default]
    Left,
    /// Right wheel.
    Right,
}

impl Side {
    /// Index in `WheelState::wheel`.
    pub fn index(self) -> usize {
        match self {
            Side::Left => 0,
            Side::Right => 1,
        }
    }
}

/// A timed fault injection.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Fault {
    /// Not before this scenario time [s].
    pub at_s: f64,
    /// And not before the base moves faster than this [m/s] (0: at once).
    #[serde(default)]
    pub when_speed_above_mps: f64,
    /// What to do.
    pub action: FaultAction,
    /// kill, stop, cont: to which process (sensors, intent, safety, motor, logger).
    #[serde(default)]
    pub process: Option<String>,
    /// kill, stop: a second process signalled in the same instant (two faults at once).
    #[serde(default)]
    pub with_process: Option<String>,
    /// plant_at_latch_store: `temporary` (the path the store is written through) or `store`.
    #[serde(default)]
    pub store_path: Option<String>,
    /// sensor_*: which torso channel, 0..9.
    #[serde(default)]
    pub channel: Option<usize>,
    /// drive_fault, wheel_stall, drive_reboot: which wheel.
    #[serde(default)]
    pub wheel: Side,
    /// The fault lasts this long, then clears [s]; without it, to the end of the run.
    #[serde(default)]
    pub for_s: Option<f64>,
    /// can_flood: frames per second.
    #[serde(default)]
    pub rate_hz: Option<f64>,
    /// clock_step: the jump of the wall clock [s], forward (> 0) or back (< 0).
    #[serde(default)]
    pub step_s: Option<f64>,
    /// kill: kill the process this many times (a restart storm), each time a delay after
    /// `qolo up` restarted it; the delays step evenly through `delays_ms`.
    #[serde(default)]
    pub repeat: Option<u32>,
    /// kill with repeat: the range of delays after each restart [ms] (default [2, 300]: across
    /// the whole start-up of a process).
    #[serde(default)]
    pub delays_ms: Option<[f64; 2]>,
    /// rogue_drive_publisher: start before any control process (right after the sim), so that
    /// the rogue holds the drive command before the supervisor exists. `at_s` must then be 0.
    #[serde(default)]
    pub before_start: bool,
}

impl Fault {
    /// What the fault does, in a few words.
    pub fn label(&self) -> String {
        let what = format!("{:?}", self.action);
        match (&self.process, self.channel) {
            (Some(p), _) => match &self.with_process {
                Some(q) => format!("{what} {p} and {q}"),
                None => format!("{what} {p}"),
            },
            (None, Some(c)) => format!("{what} channel {c}"),
            _ => what,
        }
    }
}

/// The processes a fault may target.
pub const PROCESSES: [&str; 5] = ["sensors", "intent", "safety", "motor", "logger"];
/// The streams a stale assertion may name.
pub const STREAMS: [&str; 1] = ["intent"];
/// Postures a scenario may name.
pub const POSTURES: [&str; 4] = ["seated", "standing_up", "standing", "sitting_down"];

/// toml's error on one line: its message, bounded, and where (toml's own `Display` adds the
/// whole source line, however long).
fn toml_error(text: &str, e: &toml::de::Error) -> String {
    let msg = bound_message(e.message());
    match e.span() {
        Some(sp) => {
            let before = &text[..sp.start.min(text.len())];
            let line = before.matches('\n').count() + 1;
            let col = before[before.rfind('\n').map_or(0, |i| i + 1)..]
                .chars()
                .count()
                + 1;
            format!("{msg} (line {line}, column {col})")
        }
        None => msg,
    }
}

/// Deserializes each element of array `key` of the file alone as a `T`; an error names the
/// element (`step[3]`) and its `tag` (the action or kind).
fn check_each<T: serde::de::DeserializeOwned>(
    table: &toml::Table,
    key: &str,
    tag: &str,
) -> Result<(), String> {
    let Some(toml::Value::Array(items)) = table.get(key) else {
        return Ok(());
    };
    for (i, item) in items.iter().enumerate() {
        if let Err(e) = item.clone().try_into::<T>() {
            // the kind, when it is one (a long one is what the error quotes)
            let what = match item.get(tag).and_then(toml::Value::as_str) {
                Some(t) if t.chars().count() <= qolo_config::clip::MAX_CHARS => {
                    format!(" ({tag} = {})", quote(t))
                }
                _ => String::new(),
            };
            return Err(format!("{key}[{i}]{what}: {}", bound_message(e.message())));
        }
    }
    Ok(())
}

fn finite_in(what: &str, v: f64, lo: f64, hi: f64) -> Result<(), String> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(format!("{what} must be within [{lo}, {hi}], got {v}"))
    }
}

impl Scenario {
    /// The scripted user asks the base to move at some point (a lean, a press of both ends,
    /// a drive or a turn): a run in which the supervisor never armed did not do what it meant.
    pub fn wants_to_drive(&self) -> bool {
        self.steps.iter().any(|s| {
            matches!(
                s,
                Step::Lean { .. } | Step::PressEnds { .. } | Step::Drive { .. } | Step::Turn { .. }
            )
        })
    }

    /// The scenario steps the wall clock: its processes run with the wall-clock shim.
    pub fn steps_clock(&self) -> bool {
        self.faults
            .iter()
            .any(|f| f.action == FaultAction::ClockStep)
    }

    /// Parses and checks a scenario; the error is one line naming what is wrong (and where),
    /// quoting at most 80 characters of a value or key ([`qolo_config::clip`]).
    pub fn from_toml_str(text: &str) -> Result<Scenario, String> {
        let table: toml::Table = toml::from_str(text).map_err(|e| toml_error(text, &e))?;
        // Each step, fault and assert alone first, so that an error names which one: toml
        // places every error inside an array of tables at the array's first header.
        check_each::<Step>(&table, "step", "action")?;
        check_each::<Fault>(&table, "fault", "action")?;
        check_each::<Assert>(&table, "assert", "kind")?;
        let s: Scenario = toml::from_str(text).map_err(|e| toml_error(text, &e))?;
        s.validate()?;
        Ok(s)
    }

    /// Loads a scenario by file path, or by name from the shipped scenarios.
    pub fn load(name_or_file: &str) -> Result<(Scenario, PathBuf), String> {
        let path = resolve(name_or_file)?;
        let shown = path.display().to_string();
        let shown = clip(&shown);
        let text = std::fs::read_to_string(&path)
            .map_err(|e| format!("scenario {shown}: cannot read: {e}"))?;
        let s = Scenario::from_toml_str(&text).map_err(|e| format!("scenario {shown}: {e}"))?;
        Ok((s, path))
    }

    /// Checks what the serde types cannot: ranges, names, and references between parts. The
    /// first error found is returned, in the order header, steps, faults, asserts.
    fn validate(&self) -> Result<(), String> {
        self.validate_header()?;
        for (i, st) in self.steps.iter().enumerate() {
            validate_step(i, st)?;
        }
        for (i, f) in self.faults.iter().enumerate() {
            self.validate_fault(i, f)?;
        }
        for (i, a) in self.asserts.iter().enumerate() {
            self.assert_limits(i, a)?;
            self.assert_ranges_and_names(i, a)?;
        }
        Ok(())
    }

    /// The run as a whole: its length, the ground, and the start order.
    fn validate_header(&self) -> Result<(), String> {
        finite_in("duration_s", self.duration_s, 0.1, 3600.0)?;
        if let Some(slope) = self.slope_deg {
            finite_in("slope_deg", slope, -20.0, 20.0)?;
        }
        if let Some(order) = &self.start_order {
            let mut sorted: Vec<&str> = order.iter().map(String::as_str).collect();
            sorted.sort_unstable();
            let mut want = PROCESSES.to_vec();
            want.sort_unstable();
            if sorted != want {
                return Err(format!(
                    "start_order {} must name each of {} exactly once",
                    clip(&format!("{order:?}")),
                    PROCESSES.join(", ")
                ));
            }
        }
        Ok(())
    }

    /// Fault `i`: when it fires (within the run), then what it targets and how it goes.
    fn validate_fault(&self, i: usize, f: &Fault) -> Result<(), String> {
        let at = |what: &str| format!("fault[{i}].{what}");
        finite_in(&at("at_s"), f.at_s, 0.0, self.duration_s)?;
        finite_in(
            &at("when_speed_above_mps"),
            f.when_speed_above_mps,
            0.0,
            5.0,
        )?;
        fault_processes(i, f)?;
        fault_store_and_channel(i, f)?;
        fault_timing(i, f)?;
        fault_step_and_rate(i, f)
    }

    /// Assert `i`: its speed, force and time bounds (finite, and such that the judge's
    /// arithmetic holds).
    fn assert_limits(&self, i: usize, a: &Assert) -> Result<(), String> {
        let bound = |what: &str, v: f64, lo: f64, hi: f64| {
            finite_in(&format!("assert[{i}].{what}"), v, lo, hi)
        };
        // Every time bound: positive, finite, and no longer than a day, so that the
        // judge's arithmetic in nanoseconds stays within u64.
        const MS: f64 = 86_400_000.0;
        match a {
            Assert::MovingAtFault { min_mps, .. } => bound("min_mps", *min_mps, 0.0, 5.0)?,
            Assert::NoSpeedUpWhileBraking { max_rise_mps } => {
                bound("max_rise_mps", *max_rise_mps, 0.0, 1.0)?
            }
            Assert::BandPressedWhenBraking { min_rise_n } => {
                bound("min_rise_n", *min_rise_n, 0.0, 1000.0)?
            }
            Assert::DeceleratesAfterStale { within_ms, .. }
            | Assert::AtRestAfterFault { within_ms, .. }
            | Assert::DeceleratesAfterFault { within_ms, .. }
            | Assert::ReportsFault { within_ms, .. }
            | Assert::WatchdogAfterFault { within_ms, .. }
            | Assert::BrakesEngagedAfterFault { within_ms, .. }
            | Assert::RecoversAfterFault { within_ms, .. } => {
                bound("within_ms", *within_ms, 0.001, MS)?
            }
            Assert::AtRestAfterStale { margin_ms, .. } => bound("margin_ms", *margin_ms, 0.0, MS)?,
            Assert::StaysAtRestAfterFault { for_s, .. } => {
                bound("for_s", *for_s, 0.001, self.duration_s)?
            }
            Assert::StopsByRamp {
                detect_ms,
                decel_mps2,
                margin_ms,
                ..
            } => {
                bound("detect_ms", *detect_ms, 0.0, MS)?;
                bound("margin_ms", *margin_ms, 0.0, MS)?;
                if let Some(d) = decel_mps2 {
                    bound("decel_mps2", *d, 0.01, 20.0)?;
                }
            }
            _ => {}
        }
        Ok(())
    }

    /// Assert `i`: its ranges and windows, and the faults, streams, postures, status names and
    /// processes it names.
    fn assert_ranges_and_names(&self, i: usize, a: &Assert) -> Result<(), String> {
        let fault_ok = |f: usize| {
            if f < self.faults.len() {
                Ok(())
            } else {
                Err(format!(
                    "assert[{i}] names fault {f}, but the scenario has {} fault(s)",
                    self.faults.len()
                ))
            }
        };
        let stream_ok = |s: &str| {
            if STREAMS.contains(&s) {
                Ok(())
            } else {
                Err(format!(
                    "assert[{i}].stream {} is not one of {}",
                    quote(s),
                    STREAMS.join(", ")
                ))
            }
        };
        match a {
            Assert::NoMotionUnlessStanding { max_mps }
            | Assert::NoCommandUnlessStanding { max_mps } => {
                finite_in(&format!("assert[{i}].max_mps"), *max_mps, 0.0, 1.0)?
            }
            Assert::Odometer { min_m, max_m } if !(min_m.is_finite() && max_m.is_finite()) || min_m > max_m => {
                return Err(format!(
                    "assert[{i}]: min_m = {min_m} and max_m = {max_m} must be finite with min_m <= max_m"
                ))
            }
            Assert::Heading { min_deg, max_deg } if !(min_deg.is_finite() && max_deg.is_finite()) || min_deg > max_deg => {
                return Err(format!(
                    "assert[{i}]: min_deg = {min_deg} and max_deg = {max_deg} must be finite with min_deg <= max_deg"
                ))
            }
            Assert::FinalPosture { posture } if !POSTURES.contains(&posture.as_str()) => {
                return Err(format!(
                    "assert[{i}].posture {} is not one of {}",
                    quote(posture),
                    POSTURES.join(", ")
                ))
            }
            Assert::MovingAtFault { fault, .. }
            | Assert::AtRestAfterFault { fault, .. }
            | Assert::StaysAtRestAfterFault { fault, .. }
            | Assert::DeceleratesAfterFault { fault, .. }
            | Assert::StopsByRamp { fault, .. }
            | Assert::WatchdogAfterFault { fault, .. }
            | Assert::BrakesEngagedAfterFault { fault, .. }
            | Assert::RecoversAfterFault { fault, .. }
            | Assert::InjectionRefused { fault } => fault_ok(*fault)?,
            Assert::ReportsFault { fault, name, .. } => {
                fault_ok(*fault)?;
                status_name_ok(i, name)?;
            }
            Assert::NeverReports { name } => status_name_ok(i, name)?,
            Assert::KeepsReporting { fault, name } => {
                fault_ok(*fault)?;
                status_name_ok(i, name)?;
            }
            Assert::MaxSpeedBetween { from_s, to_s, max_mps } => {
                finite_in(&format!("assert[{i}].from_s"), *from_s, 0.0, self.duration_s)?;
                finite_in(&format!("assert[{i}].to_s"), *to_s, *from_s, self.duration_s)?;
                finite_in(&format!("assert[{i}].max_mps"), *max_mps, 0.0, 5.0)?;
            }
            Assert::NoAllocationsBetween { from_s, to_s, processes } => {
                finite_in(&format!("assert[{i}].from_s"), *from_s, 0.0, self.duration_s)?;
                finite_in(&format!("assert[{i}].to_s"), *to_s, *from_s, self.duration_s)?;
                if processes.is_empty() {
                    return Err(format!("assert[{i}].processes is empty"));
                }
                if let Some(p) = processes
                    .iter()
                    .find(|p| !qolo_msg::node::CONTROL.contains(&p.as_str()))
                {
                    return Err(format!(
                        "assert[{i}].processes: {} does not count its allocations (only {})",
                        quote(p),
                        qolo_msg::node::CONTROL.join(", ")
                    ));
                }
            }
            Assert::DeceleratesAfterStale { fault, stream, .. }
            | Assert::AtRestAfterStale { fault, stream, .. } => {
                fault_ok(*fault)?;
                stream_ok(stream)?;
            }
            _ => {}
        }
        Ok(())
    }
}

/// Step `i`: its amounts and durations within what the scripted user can do.
fn validate_step(i: usize, st: &Step) -> Result<(), String> {
    let at = |what: &str| format!("step[{i}].{what}");
    match st {
        Step::Wait { hold_s } => finite_in(&at("hold_s"), *hold_s, 0.0, 3600.0)?,
        Step::Lean {
            forward,
            rotate,
            hold_s,
        } => {
            finite_in(&at("forward"), *forward, 0.0, 1.0)?;
            finite_in(&at("rotate"), *rotate, -1.0, 1.0)?;
            finite_in(&at("hold_s"), *hold_s, 0.0, 3600.0)?;
        }
        Step::PressEnds { amount, hold_s } => {
            finite_in(&at("amount"), *amount, 0.0, 1.0)?;
            finite_in(&at("hold_s"), *hold_s, 0.0, 3600.0)?;
        }
        Step::Drive { distance_m, lean } => {
            finite_in(&at("distance_m"), *distance_m, 0.0, 1000.0)?;
            finite_in(&at("lean"), *lean, 0.1, 1.0)?;
        }
        Step::Turn { angle_deg, lean } => {
            finite_in(&at("angle_deg"), *angle_deg, -3600.0, 3600.0)?;
            finite_in(&at("lean"), *lean, 0.1, 1.0)?;
        }
        Step::PressReset { hold_s } => finite_in(&at("hold_s"), *hold_s, 0.05, 10.0)?,
        Step::StandUp {} | Step::SitDown {} | Step::LockLever {} | Step::UnlockLever {} => {}
    }
    Ok(())
}

/// Fault `i`: the process a kill, stop or cont signals, and the second one signalled with it.
fn fault_processes(i: usize, f: &Fault) -> Result<(), String> {
    match (&f.process, f.action.needs_process()) {
        (Some(p), true) if !PROCESSES.contains(&p.as_str()) => {
            return Err(format!(
                "fault[{i}].process {} is not one of {}",
                quote(p),
                PROCESSES.join(", ")
            ))
        }
        (None, true) => {
            return Err(format!(
                "fault[{i}]: action {:?} needs process = one of {}",
                f.action,
                PROCESSES.join(", ")
            ))
        }
        (Some(_), false) => {
            return Err(format!(
                "fault[{i}]: action {:?} takes no process",
                f.action
            ))
        }
        _ => {}
    }
    if let Some(q) = &f.with_process {
        if !matches!(f.action, FaultAction::Kill | FaultAction::Stop) {
            return Err(format!(
                "fault[{i}]: action {:?} takes no with_process (kill and stop do)",
                f.action
            ));
        }
        if !PROCESSES.contains(&q.as_str()) || f.process.as_deref() == Some(q.as_str()) {
            return Err(format!(
                "fault[{i}].with_process must be another of {}",
                PROCESSES.join(", ")
            ));
        }
        if f.repeat.is_some() {
            return Err(format!(
                "fault[{i}]: with_process and repeat do not go together"
            ));
        }
    }
    Ok(())
}

/// Fault `i`: where a latch-store fault plants, and which torso channel a sensor fault hits.
fn fault_store_and_channel(i: usize, f: &Fault) -> Result<(), String> {
    match (f.store_path.as_deref(), f.action) {
        (Some("temporary" | "store"), FaultAction::PlantAtLatchStore) => {}
        (_, FaultAction::PlantAtLatchStore) => {
            return Err(format!(
                "fault[{i}]: plant_at_latch_store needs store_path = \"temporary\" or \"store\""
            ))
        }
        (Some(_), _) => {
            return Err(format!(
                "fault[{i}]: action {:?} takes no store_path",
                f.action
            ))
        }
        (None, _) => {}
    }
    match (f.channel, f.action.needs_channel()) {
        (Some(c), true) if c >= qolo_msg::CHANNELS => {
            return Err(format!(
                "fault[{i}].channel = {c} must be a torso channel 0..{}",
                qolo_msg::CHANNELS - 1
            ))
        }
        (None, true) => {
            return Err(format!(
                "fault[{i}]: action {:?} needs channel = 0..{}",
                f.action,
                qolo_msg::CHANNELS - 1
            ))
        }
        _ => {}
    }
    Ok(())
}

/// Fault `i`: how long it lasts, how often a kill repeats, and a start before the processes.
fn fault_timing(i: usize, f: &Fault) -> Result<(), String> {
    let at = |what: &str| format!("fault[{i}].{what}");
    if let Some(d) = f.for_s {
        finite_in(&at("for_s"), d, 0.0, 3600.0)?;
    }
    match (f.repeat, f.delays_ms, f.action) {
        (Some(n), _, FaultAction::Kill) if !(1..=1000).contains(&n) => {
            return Err(format!(
                "fault[{i}].repeat must be within [1, 1000], got {n}"
            ))
        }
        (None, Some(_), _) => return Err(format!("fault[{i}].delays_ms needs repeat")),
        (Some(_), _, a) if a != FaultAction::Kill => {
            return Err(format!("fault[{i}]: repeat goes with kill, not {a:?}"))
        }
        _ => {}
    }
    if let Some([lo, hi]) = f.delays_ms {
        finite_in(&at("delays_ms[0]"), lo, 0.0, 10_000.0)?;
        finite_in(&at("delays_ms[1]"), hi, lo, 10_000.0)?;
    }
    if f.before_start {
        if f.action != FaultAction::RogueDrivePublisher {
            return Err(format!(
                "fault[{i}]: before_start goes with rogue_drive_publisher, not {:?}",
                f.action
            ));
        }
        if f.at_s != 0.0 || f.when_speed_above_mps != 0.0 {
            return Err(format!(
                "fault[{i}]: before_start takes at_s = 0 and no when_speed_above_mps"
            ));
        }
    }
    Ok(())
}

/// Fault `i`: the wall-clock jump of a clock step and the frame rate of a bus flood.
fn fault_step_and_rate(i: usize, f: &Fault) -> Result<(), String> {
    let at = |what: &str| format!("fault[{i}].{what}");
    match (f.step_s, f.action) {
        (Some(d), FaultAction::ClockStep) if !(d.is_finite() && d != 0.0 && d.abs() <= 1e9) => {
            return Err(format!(
                "fault[{i}].step_s must be a non-zero number of seconds within 1e9, got {d}"
            ))
        }
        (None, FaultAction::ClockStep) => {
            return Err(format!("fault[{i}]: clock_step needs step_s"))
        }
        _ => {}
    }
    match (f.rate_hz, f.action) {
        (Some(r), FaultAction::CanFlood) => finite_in(&at("rate_hz"), r, 1.0, 100_000.0)?,
        (None, FaultAction::CanFlood) => {
            return Err(format!("fault[{i}]: can_flood needs rate_hz"))
        }
        _ => {}
    }
    Ok(())
}

fn status_name_ok(i: usize, name: &str) -> Result<(), String> {
    if qolo_msg::fault::NAMES.contains(&name) || qolo_msg::inhibit::NAMES.contains(&name) {
        Ok(())
    } else {
        Err(format!(
            "assert[{i}].name {} is not a fault ({}) nor an inhibit reason ({})",
            quote(name),
            qolo_msg::fault::NAMES.join(", "),
            qolo_msg::inhibit::NAMES.join(", ")
        ))
    }
}

/// Where shipped scenarios live: `sim/scenarios/` in the source tree, or beside the binary.
pub fn scenario_dirs() -> Vec<PathBuf> {
    let mut dirs = vec![PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/scenarios"
    ))];
    if let Ok(exe) = std::env::current_exe() {
        if let Some(d) = exe.parent() {
            dirs.push(d.join("scenarios"));
        }
    }
    dirs.push(PathBuf::from("/usr/share/qolo/scenarios"));
    dirs
}

/// The shipped scenario names.
pub fn shipped() -> Vec<String> {
    let mut names: Vec<String> = scenario_dirs()
        .iter()
        .filter_map(|d| std::fs::read_dir(d).ok())
        .flatten()
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let p = e.path();
            (p.extension()? == "toml").then(|| p.file_stem()?.to_str().map(String::from))?
        })
        .collect();
    names.sort();
    names.dedup();
    names
}

fn resolve(name_or_file: &str) -> Result<PathBuf, String> {
    let p = Path::new(name_or_file);
    if p.exists() {
        return Ok(p.to_path_buf());
    }
    if !name_or_file.contains('/') && !name_or_file.ends_with(".toml") {
        for d in scenario_dirs() {
            let candidate = d.join(format!("{name_or_file}.toml"));
            if candidate.exists() {
                return Ok(candidate);
            }
        }
    }
    Err(format!(
        "scenario {}: no such file, and not a shipped scenario (shipped: {})",
        quote(name_or_file),
        shipped().join(", ")
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_scenarios_parse() {
        let names = shipped();
        assert!(names.contains(&"stand-drive-sit".to_string()), "{names:?}");
        for n in names {
            Scenario::load(&n).unwrap();
        }
    }

    #[test]
    fn unknown_action_is_named() {
        let e = Scenario::from_toml_str("name='x'\nduration_s=1\n[[step]]\naction='fly'\n")
            .unwrap_err();
        assert!(e.contains("unknown variant `fly`"), "{e}");
    }

    #[test]
    fn unknown_step_field_is_refused() {
        let e = Scenario::from_toml_str(
            "name='x'\nduration_s=1\n[[step]]\naction='wait'\nhold_s=1\nspeed=3\n",
        )
        .unwrap_err();
        assert!(e.contains("speed"), "{e}");
    }

    #[test]
    fn out_of_range_values_are_named() {
        let e = Scenario::from_toml_str(
            "name='x'\nduration_s=1\n[[step]]\naction='lean'\nforward=2.0\nhold_s=1\n",
        )
        .unwrap_err();
        assert!(e.contains("step[0].forward"), "{e}");
        let e = Scenario::from_toml_str(
            "name='x'\nduration_s=10\n[[fault]]\nat_s=1\naction='kill'\nprocess='init'\n",
        )
        .unwrap_err();
        assert!(e.contains("fault[0].process"), "{e}");
    }

    #[test]
    fn an_assert_naming_a_missing_fault_is_refused() {
        let e = Scenario::from_toml_str(
            "name='x'\nduration_s=10\n[[assert]]\nkind='at_rest_after_fault'\nwithin_ms=10\n",
        )
        .unwrap_err();
        assert!(e.contains("names fault 0"), "{e}");
    }

    /// The kinds serde knows for tag `tag` of array `key` (from its "unknown variant" error,
    /// so a kind added later is listed here without anyone remembering this test).
    fn kinds(key: &str, tag: &str) -> Vec<String> {
        let e = Scenario::from_toml_str(&format!(
            "name='x'\nduration_s=10\n[[{key}]]\n{tag}='no_such_kind'\n"
        ))
        .unwrap_err();
        let list = e
            .split("expected one of ")
            .nth(1)
            .unwrap_or_else(|| panic!("{e}"));
        let kinds: Vec<String> = list
            .split('`')
            .skip(1)
            .step_by(2)
            .map(String::from)
            .collect();
        assert!(kinds.len() > 5, "{e}");
        kinds
    }

    /// A scenario with one fault (that asserts may name) and `body` after it.
    fn with_fault(body: &str) -> String {
        format!(
            "name='x'\nduration_s=10\n[[fault]]\nat_s=1\naction='kill'\nprocess='safety'\n{body}"
        )
    }

    #[test]
    fn every_step_and_assert_kind_refuses_an_unknown_field() {
        let name = qolo_msg::fault::NAMES[0];
        // The fields each kind needs (none for the unit-shaped ones: those were let through).
        let steps = [
            ("wait", "hold_s=1"),
            ("stand_up", ""),
            ("sit_down", ""),
            ("lock_lever", ""),
            ("unlock_lever", ""),
            ("lean", "forward=0.5\nhold_s=1"),
            ("press_ends", "amount=0.5\nhold_s=1"),
            ("drive", "distance_m=1\nlean=0.5"),
            ("press_reset", ""),
            ("turn", "angle_deg=90\nlean=0.5"),
        ];
        let name_within = format!("name='{name}'\nwithin_ms=10");
        let name_only = format!("name='{name}'");
        let asserts = [
            ("no_motion_unless_standing", ""),
            ("no_command_unless_standing", ""),
            ("odometer", "min_m=0\nmax_m=1"),
            ("heading", "min_deg=0\nmax_deg=1"),
            ("final_posture", "posture='seated'"),
            ("script_done", ""),
            ("transitions_like_paper", ""),
            ("no_speed_up_while_braking", "max_rise_mps=0.1"),
            ("band_pressed_when_braking", "min_rise_n=1"),
            ("moving_at_fault", "min_mps=0.1"),
            ("decelerates_after_stale", "stream='intent'\nwithin_ms=10"),
            ("at_rest_after_stale", "stream='intent'\nmargin_ms=10"),
            ("at_rest_after_fault", "within_ms=10"),
            ("stays_at_rest_after_fault", "for_s=1"),
            ("stops_by_ramp", "detect_ms=10\nmargin_ms=10"),
            ("decelerates_after_fault", "within_ms=10"),
            ("reports_fault", &name_within),
            ("watchdog_after_fault", "within_ms=10"),
            ("keeps_reporting", &name_only),
            ("never_reports", &name_only),
            ("brakes_engaged_after_fault", "within_ms=10"),
            ("injection_refused", ""),
            ("recovers_after_fault", "within_ms=10"),
            ("max_speed_between", "from_s=0\nto_s=1\nmax_mps=0.1"),
            (
                "no_allocations_between",
                "from_s=0\nto_s=1\nprocesses=['safety']",
            ),
        ];
        let mut wrong = Vec::new();
        for (key, tag, table) in [
            ("step", "action", &steps[..]),
            ("assert", "kind", &asserts[..]),
        ] {
            for kind in kinds(key, tag) {
                let Some((_, fields)) = table.iter().find(|(k, _)| *k == kind) else {
                    panic!("{key} kind {kind:?} has no case in this test: add one");
                };
                // the second of two, so that the error must say which
                let two = |extra: &str| {
                    with_fault(&format!(
                        "[[{key}]]\n{tag}='{kind}'\n{fields}\n[[{key}]]\n{tag}='{kind}'\n{fields}\n{extra}"
                    ))
                };
                Scenario::from_toml_str(&two(""))
                    .unwrap_or_else(|e| panic!("{key} {kind} without the field: {e}"));
                let want = format!("{key}[1] ({tag} = \"{kind}\"): unknown field `not_a_field`");
                match Scenario::from_toml_str(&two("not_a_field = 60\n")) {
                    Err(e) if e.starts_with(&want) && !e.contains('\n') => {}
                    Err(e) => wrong.push(format!("{key} {kind}: {e}")),
                    Ok(_) => wrong.push(format!("{key} {kind}: accepted")),
                }
            }
        }
        assert!(wrong.is_empty(), "{wrong:#?}");
    }

    #[test]
    fn the_unit_shaped_ones_of_the_issue_are_refused() {
        let e = Scenario::from_toml_str(
            "name='x'\nduration_s=70\n[[step]]\naction='stand_up'\nhold_s=60\n",
        )
        .unwrap_err();
        assert_eq!(
            e,
            "step[0] (action = \"stand_up\"): unknown field `hold_s`, there are no fields"
        );
        let e = Scenario::from_toml_str(
            "name='x'\nduration_s=1\n[[assert]]\nkind='script_done'\nwithin_ms=10\n",
        )
        .unwrap_err();
        assert_eq!(
            e,
            "assert[0] (kind = \"script_done\"): unknown field `within_ms`, there are no fields"
        );
    }

    #[test]
    fn every_fault_action_refuses_an_unknown_field() {
        for action in kinds("fault", "action") {
            let text = with_fault(&format!(
                "[[fault]]\nat_s=2\naction='{action}'\nnot_a_field=1\n"
            ));
            let e = Scenario::from_toml_str(&text).unwrap_err();
            assert!(
                e.starts_with(&format!(
                    "fault[1] (action = \"{action}\"): unknown field `not_a_field`"
                )),
                "{e}"
            );
        }
    }

    /// The error is one line under 400 characters; returned for more checks.
    fn one_short_line(text: &str) -> String {
        let e = Scenario::from_toml_str(text).unwrap_err();
        assert!(
            e.chars().count() < 400 && !e.contains('\n'),
            "{} characters: {}",
            e.chars().count(),
            &e[..e.len().min(1000)]
        );
        e
    }

    #[test]
    fn a_1_mb_value_or_key_is_quoted_in_part_with_its_length() {
        let big = "a".repeat(1 << 20);
        let quoted = format!("\"{}…\" (1048576 characters)", &big[..80]);
        let ticked = format!("`{}…` (1048576 characters)", &big[..80]);
        // a step's field
        let e = one_short_line(&format!(
            "name='x'\nduration_s=1\n[[step]]\naction='wait'\nhold_s='{big}'\n"
        ));
        assert_eq!(
            e,
            format!("step[0] (action = \"wait\"): invalid type: string {quoted}, expected f64")
        );
        // a step's action
        let e = one_short_line(&format!(
            "name='x'\nduration_s=1\n[[step]]\naction='{big}'\n"
        ));
        assert!(
            e.starts_with(&format!(
                "step[0]: unknown variant {ticked}, expected one of `wait`"
            )),
            "{e}"
        );
        // a step's key
        let e = one_short_line(&format!(
            "name='x'\nduration_s=1\n[[step]]\naction='wait'\nhold_s=1\n{big}=1\n"
        ));
        assert_eq!(
            e,
            format!("step[0] (action = \"wait\"): unknown field {ticked}, expected `hold_s`")
        );
        // a key of the scenario
        let e = one_short_line(&format!("name='x'\nduration_s=1\n{big}=1\n"));
        assert!(
            e.starts_with(&format!("unknown field {ticked}, expected one of")),
            "{e}"
        );
        assert!(e.ends_with("(line 3, column 1)"), "{e}");
        // a fault's process
        let e = one_short_line(&format!(
            "name='x'\nduration_s=10\n[[fault]]\nat_s=1\naction='kill'\nprocess='{big}'\n"
        ));
        assert!(
            e.starts_with(&format!("fault[0].process {quoted} is not one of")),
            "{e}"
        );
        // a fault's action (the error lists every action)
        let e = Scenario::from_toml_str(&format!(
            "name='x'\nduration_s=10\n[[fault]]\nat_s=1\naction='{big}'\n"
        ))
        .unwrap_err();
        assert!(
            e.starts_with(&format!("fault[0]: unknown variant {ticked}")),
            "{e}"
        );
        assert!(e.len() < 1000, "{} characters", e.len());
        // an assert's posture, and name
        let e = one_short_line(&format!(
            "name='x'\nduration_s=10\n[[assert]]\nkind='final_posture'\nposture='{big}'\n"
        ));
        assert!(
            e.starts_with(&format!("assert[0].posture {quoted} is not one of")),
            "{e}"
        );
        let e = Scenario::from_toml_str(&format!(
            "name='x'\nduration_s=10\n[[assert]]\nkind='never_reports'\nname='{big}'\n"
        ))
        .unwrap_err();
        assert!(
            e.starts_with(&format!("assert[0].name {quoted} is not a fault")),
            "{e}"
        );
        assert!(e.len() < 3000, "{} characters", e.len());
        // the start order
        let e = one_short_line(&format!("name='x'\nduration_s=10\nstart_order=['{big}']\n"));
        assert!(e.starts_with("start_order [\"aaaa"), "{e}");
        assert!(e.contains("(1048580 characters)"), "{e}");
    }

    #[test]
    fn a_1_mb_scenario_name_is_quoted_in_part_with_its_length() {
        let big = "a".repeat(1 << 20);
        let e = Scenario::load(&big).unwrap_err();
        let quoted = format!("\"{}…\" (1048576 characters)", &big[..80]);
        assert!(
            e.starts_with(&format!("scenario {quoted}: no such file")),
            "{e}"
        );
        let list = shipped().join(", ");
        assert!(
            e.len() < 400 + list.len() && !e.contains('\n'),
            "{}",
            e.len()
        );
    }

    #[test]
    fn a_missing_file_says_what_is_shipped() {
        let e = Scenario::load("no-such-scenario").unwrap_err();
        assert!(e.contains("stand-drive-sit"), "{e}");
    }
}
