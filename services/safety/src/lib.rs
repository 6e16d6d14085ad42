//! The safety supervisor's pure core (DESIGN.md section 6): `(state, inputs, now) -> outputs`.
//!
//! Motion starts denied. It is allowed only while every permission holds (standing, not
//! sitting, lever locked, no emergency, user present, every input fresh and plausible, no
//! fault active or latched) and after the intent was neutral for `neutral_hold_s` since the
//! permissions were last gained. Losing a permission while moving starts a controlled stop at
//! `a_stop` (the emergency input: a quick stop at `quick_stop_mps2`); nothing ever resumes by
//! itself. Contradictions between inputs are faults: they latch until the reset input is
//! pressed while the intent is neutral and the contradiction is gone.
#![forbid(unsafe_code)]
#![deny(missing_docs)]
// A panic in a core is a stopped device: none of these may fail at run time.
#![cfg_attr(
    not(test),
    deny(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::panic,
        clippy::indexing_slicing
    )
)]

pub mod brake;

use qolo_config::SafetyConfig;
pub use qolo_msg::{fault, inhibit};
use qolo_msg::{
    names_of, DriveMode, DriveState, Header, Intent, Posture, SafetyState, Switches, WheelState,
    INTENT_AMBIGUOUS, INTENT_INPUT_INVALID,
};

/// Names of the set bits of an inhibit word.
pub fn inhibit_names(bits: u32) -> impl Iterator<Item = &'static str> {
    names_of(bits, &inhibit::NAMES)
}

/// Names of the set bits of a fault word.
pub fn fault_names(bits: u32) -> impl Iterator<Item = &'static str> {
    names_of(bits, &fault::NAMES)
}

/// Faults that latch only while armed or stopping (brakes released), not while inhibited.
const LATCH_ONLY_ENGAGED: u32 = fault::TORSO_CHANNEL_INVALID | fault::WHEEL_FEEDBACK_STALE;

/// The newest sample of each input, as received. The core judges their age against `now`
/// and their `seq`/`epoch` against what it saw before: a repeated sample refreshes nothing,
/// an older one is ignored, and a new epoch is a restarted publisher.
#[derive(Debug, Clone, Copy, Default)]
pub struct Inputs {
    /// Debounced digital inputs.
    pub switches: Option<Switches>,
    /// Velocity intent.
    pub intent: Option<Intent>,
    /// Wheel feedback.
    pub wheels: Option<WheelState>,
}

/// What the supervisor commands this cycle, and why.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Output {
    /// Gated forward speed [m/s].
    pub v_mps: f64,
    /// Gated yaw rate [rad/s].
    pub omega_radps: f64,
    /// Drive mode.
    pub mode: DriveMode,
    /// Release the brakes this cycle.
    pub brake_release: bool,
    /// Supervisor state.
    pub state: SafetyState,
    /// Posture.
    pub posture: Posture,
    /// [`inhibit`] bits.
    pub inhibit: u32,
    /// [`fault`] bits whose condition holds now.
    pub active_faults: u32,
    /// [`fault`] bits latched until reset.
    pub latched_faults: u32,
    /// `origin_ns` of the intent this command follows (0 if none).
    pub origin_ns: u64,
}

/// What the core remembers of one input stream.
#[derive(Debug, Clone, Copy, Default)]
struct Stream<T> {
    /// The newest accepted sample.
    last: Option<T>,
    /// The stream was fresh at some point since its publisher (re)started.
    was_fresh: bool,
}

/// Outcome of offering a sample to a stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Accept {
    /// Nothing new.
    Same,
    /// A newer sample from the same publisher.
    Newer,
    /// A sample from a new publisher (epoch changed) after an earlier one.
    Restarted,
}

fn header_of<T: qolo_msg::Topic>(m: &T) -> &Header {
    m.header()
}

impl<T: qolo_msg::Topic + Copy> Stream<T> {
    fn offer(&mut self, sample: Option<&T>) -> Accept {
        let Some(new) = sample else {
            return Accept::Same;
        };
        let n = *header_of(new);
        let verdict = match self.last.as_ref().map(header_of) {
            None => Accept::Newer,
            Some(old) if old.epoch != n.epoch => Accept::Restarted,
            Some(old) if n.seq > old.seq => Accept::Newer,
            // The same sample again, or an older one: it proves nothing about now.
            Some(_) => return Accept::Same,
        };
        if verdict == Accept::Restarted {
            self.was_fresh = false;
        }
        self.last = Some(*new);
        verdict
    }

    /// The newest sample if it is fresh at `now_ns`.
    fn fresh(&mut self, now_ns: u64, stale_ns: u64) -> Option<&T> {
        let s = self.last.as_ref()?;
        let stamp = header_of(s).stamp_ns;
        // A stamp from the future (clock mismatch) is as bad as a stale one.
        let fresh = stamp <= now_ns && now_ns - stamp <= stale_ns;
        self.was_fresh |= fresh;
        fresh.then_some(s)
    }
}

/// The supervisor's state.
#[derive(Debug, Clone)]
pub struct Supervisor {
    cfg: SafetyConfig,
    state: SafetyState,
    quick: bool,
    neutral_since_ns: Option<u64>,
    posture: Posture,
    v_mps: f64,
    omega_radps: f64,
    brake_release: bool,
    last_ns: Option<u64>,
    switches: Stream<Switches>,
    intent: Stream<Intent>,
    wheels: Stream<WheelState>,
    latched: u32,
    reset_was: bool,
    restarted: bool,
    neither_since_ns: Option<u64>,
    standing_lost_locked: bool,
    brake_mismatch_since_ns: Option<u64>,
    divergence_since_ns: Option<u64>,
    contact_ns: Option<u64>,
}

/// Moves `x` toward `target` by at most `step` (step >= 0).
fn approach(x: f64, target: f64, step: f64) -> f64 {
    if x < target {
        (x + step).min(target)
    } else {
        (x - step).max(target)
    }
}

fn ms_ns(ms: f64) -> u64 {
    (ms * 1e6) as u64
}

/// `since` held for at least `for_ns` at `now_ns`.
fn held(since: Option<u64>, now_ns: u64, for_ns: u64) -> bool {
    since.is_some_and(|s| now_ns.saturating_sub(s) >= for_ns)
}

/// Keeps the start of a condition while it holds; forgets it when it ends.
fn track(since: &mut Option<u64>, holds: bool, now_ns: u64) {
    if holds {
        since.get_or_insert(now_ns);
    } else {
        *since = None;
    }
}

impl Supervisor {
    /// A supervisor in the inhibited state, brakes engaged, nothing latched.
    pub fn new(cfg: SafetyConfig) -> Supervisor {
        Supervisor {
            cfg,
            state: SafetyState::Inhibited,
            quick: false,
            neutral_since_ns: None,
            posture: Posture::Unknown,
            v_mps: 0.0,
            omega_radps: 0.0,
            brake_release: false,
            last_ns: None,
            switches: Stream::default(),
            intent: Stream::default(),
            wheels: Stream::default(),
            latched: 0,
            reset_was: false,
            restarted: false,
            neither_since_ns: None,
            standing_lost_locked: false,
            brake_mismatch_since_ns: None,
            divergence_since_ns: None,
            contact_ns: None,
        }
    }

    /// Current state.
    pub fn state(&self) -> SafetyState {
        self.state
    }

    /// Faults latched until reset.
    pub fn latched_faults(&self) -> u32 {
        self.latched
    }

    /// Takes over what a previous run of the supervisor had latched (a crash or restart must
    /// not clear a fault). Unknown bits are dropped.
    pub fn restore_latched(&mut self, bits: u32) {
        let known = (1u32 << fault::NAMES.len()) - 1;
        self.latched |= bits & known;
    }

    fn neutral(&self, i: &Intent) -> bool {
        i.v_mps.abs() <= self.cfg.neutral_v_mps
            && i.omega_radps.abs() <= self.cfg.neutral_omega_radps
    }

    fn update_posture(&mut self, s: &Switches) {
        self.posture = match (s.standing, s.sitting, self.posture) {
            (true, false, _) => Posture::Standing,
            (false, true, _) => Posture::Seated,
            (false, false, Posture::Standing | Posture::SittingDown) => Posture::SittingDown,
            (false, false, Posture::Seated | Posture::StandingUp) => Posture::StandingUp,
            (_, _, _) => Posture::Unknown,
        };
    }

    /// Judges the switches: inhibit bits, active faults, and whether reset rose.
    fn judge_switches(&mut self, now_ns: u64, stale_ns: u64) -> (u32, u32, bool) {
        let c = &self.cfg;
        let Some(s) = self.switches.fresh(now_ns, stale_ns).copied() else {
            // Without fresh switches nothing about posture is known; timers restart.
            self.neither_since_ns = None;
            self.brake_mismatch_since_ns = None;
            self.reset_was = false;
            return (inhibit::SWITCHES_STALE, 0, false);
        };
        // Driving, not the last millimetres of a stop that the neutral band lets run out.
        let moving =
            self.v_mps.abs() > c.neutral_v_mps || self.omega_radps.abs() > c.neutral_omega_radps;
        let was_standing = self.posture == Posture::Standing;
        let mut bits = 0;
        let mut faults = 0;
        if !s.standing {
            bits |= inhibit::NOT_STANDING;
        }
        if s.sitting {
            bits |= inhibit::SITTING;
        }
        if !s.lever_locked {
            bits |= inhibit::LEVER_UNLOCKED;
            if moving {
                faults |= fault::LEVER_UNLOCKED_MOVING;
            }
        }
        if s.emergency {
            bits |= inhibit::EMERGENCY;
        }
        if s.standing && s.sitting {
            faults |= fault::BOTH_END_SWITCHES;
        }
        track(
            &mut self.neither_since_ns,
            !s.standing && !s.sitting,
            now_ns,
        );
        if held(
            self.neither_since_ns,
            now_ns,
            (c.max_transition_s * 1e9) as u64,
        ) {
            faults |= fault::TRANSITION_TOO_LONG;
        }
        // Standing is left only with the lever unlocked (the user lowers the gas springs).
        if !s.standing && s.lever_locked && (was_standing || self.standing_lost_locked) {
            self.standing_lost_locked = true;
            faults |= fault::STANDING_LOST_LOCKED;
        } else {
            self.standing_lost_locked = false;
        }
        // The feedback follows what we commanded last cycle within the engage time.
        track(
            &mut self.brake_mismatch_since_ns,
            s.brake_engaged == self.brake_release,
            now_ns,
        );
        if held(
            self.brake_mismatch_since_ns,
            now_ns,
            ms_ns(c.brake_mismatch_ms),
        ) {
            faults |= fault::BRAKE_MISMATCH;
        }
        let reset_rose = s.reset && !self.reset_was;
        self.reset_was = s.reset;
        self.update_posture(&s);
        (bits, faults, reset_rose)
    }

    /// Judges the intent: inhibit bits, active faults, and whether it is neutral.
    fn judge_intent(&mut self, now_ns: u64, stale_ns: u64) -> (u32, u32, bool) {
        let c = &self.cfg;
        let Some(i) = self.intent.fresh(now_ns, stale_ns).copied() else {
            return (inhibit::INTENT_STALE, 0, false);
        };
        let mut bits = 0;
        let mut faults = 0;
        let finite = i.v_mps.is_finite() && i.omega_radps.is_finite();
        if i.flags & INTENT_AMBIGUOUS != 0 || !finite {
            bits |= inhibit::INTENT_AMBIGUOUS;
        }
        if i.flags & INTENT_INPUT_INVALID != 0 {
            faults |= fault::TORSO_CHANNEL_INVALID;
        }
        if c.contact_pressure > 0.0 {
            if i.drive_pressure >= c.contact_pressure {
                // the sample's own time: absence is counted from the last touch itself
                self.contact_ns = Some(i.header.stamp_ns);
            }
            let absent = self
                .contact_ns
                .is_none_or(|t| now_ns.saturating_sub(t) as f64 >= c.user_absent_s * 1e9);
            // Presence matters where the user could drive: standing.
            if absent && self.posture == Posture::Standing {
                bits |= inhibit::USER_ABSENT;
            }
        }
        (bits, faults, finite && self.neutral(&i))
    }

    /// Judges the wheel feedback: inhibit bits and active faults.
    fn judge_wheels(&mut self, now_ns: u64, stale_ns: u64) -> (u32, u32) {
        let c = &self.cfg;
        let was_fresh = self.wheels.was_fresh;
        let Some(w) = self.wheels.fresh(now_ns, stale_ns).copied() else {
            self.divergence_since_ns = None;
            let faults = if was_fresh {
                fault::WHEEL_FEEDBACK_STALE
            } else {
                0
            };
            return (inhibit::WHEELS_STALE, faults);
        };
        let mut bits = 0;
        let mut faults = 0;
        let mut diverging = false;
        for wheel in &w.wheel {
            let heard = DriveState::from_u8(wheel.drive_state) != DriveState::Unknown;
            if wheel.stale {
                bits |= inhibit::WHEELS_STALE;
                if heard {
                    faults |= fault::WHEEL_FEEDBACK_STALE;
                }
            }
            if wheel.fault || DriveState::from_u8(wheel.drive_state) == DriveState::Fault {
                faults |= fault::DRIVE_FAULT;
            }
            let off = (wheel.commanded_mps - wheel.measured_mps).abs();
            // A non-finite reading diverges by definition.
            diverging |= off.is_nan() || off > c.wheel_divergence_mps;
        }
        track(&mut self.divergence_since_ns, diverging, now_ns);
        if held(
            self.divergence_since_ns,
            now_ns,
            ms_ns(c.wheel_divergence_ms),
        ) {
            faults |= fault::WHEEL_DIVERGENCE;
        }
        if w.bus_state >= 2 {
            faults |= fault::CAN_BUS;
        }
        if w.spoofing {
            faults |= fault::CAN_SPOOFED;
        }
        (bits, faults)
    }

    /// Takes the speed the wheels really have (never more than we last commanded): a stop
    /// then continues from there instead of from a speed the wheels no longer have.
    fn resync_to_wheels(&mut self, now_ns: u64, stale_ns: u64) {
        let measured = self
            .wheels
            .fresh(now_ns, stale_ns)
            .map(|w| (w.measured_v_mps, w.measured_omega_radps))
            .filter(|(v, w)| v.is_finite() && w.is_finite())
            .unwrap_or((0.0, 0.0));
        let toward_zero = |old: f64, real: f64| real.clamp(old.min(0.0), old.max(0.0));
        self.v_mps = toward_zero(self.v_mps, measured.0);
        self.omega_radps = toward_zero(self.omega_radps, measured.1);
    }

    /// One cycle at `now_ns`.
    pub fn step(&mut self, inputs: &Inputs, now_ns: u64) -> Output {
        let dt_s = match self.last_ns {
            // A long gap (or a clock going backwards) must not turn into a large speed step.
            Some(last) => (now_ns.saturating_sub(last) as f64 * 1e-9).min(0.01),
            None => 0.0,
        };
        let stale_ns = ms_ns(self.cfg.stale_ms);
        // We ourselves did not run for longer than the freshness limit (SIGSTOP, a stall):
        // the motor has been stopping on its own since. Our old speed is void.
        let stalled = self
            .last_ns
            .is_some_and(|last| now_ns.saturating_sub(last) > stale_ns);
        self.last_ns = Some(now_ns);

        let restarted = [
            self.switches.offer(inputs.switches.as_ref()),
            self.intent.offer(inputs.intent.as_ref()),
            self.wheels.offer(inputs.wheels.as_ref()),
        ]
        .contains(&Accept::Restarted)
            || stalled;
        self.restarted |= restarted;
        if stalled {
            self.resync_to_wheels(now_ns, stale_ns);
        }

        let (sw_bits, sw_faults, reset_rose) = self.judge_switches(now_ns, stale_ns);
        let (in_bits, in_faults, neutral) = self.judge_intent(now_ns, stale_ns);
        let (wh_bits, wh_faults) = self.judge_wheels(now_ns, stale_ns);
        let active = sw_faults | in_faults | wh_faults;
        // An invalid torso channel or stale wheel feedback is a fault of the drive in
        // progress, and "in progress" starts at arming: armed, the brakes are released and
        // the user may lean at any moment, so it latches even at standstill. Inhibited, with
        // the brakes engaged (power-up, a process restarting, a hiccup), it only withholds
        // motion.
        let engaged = matches!(self.state, SafetyState::Armed | SafetyState::Stopping);
        self.latched |= if engaged {
            active
        } else {
            active & !LATCH_ONLY_ENGAGED
        };
        if reset_rose && neutral && active == 0 {
            self.latched = 0;
        }
        let mut bits = sw_bits | in_bits | wh_bits;
        if self.latched != 0 {
            bits |= inhibit::FAULT_LATCHED;
        }
        // A restarted publisher's first samples do not keep anything armed. (The explaining
        // bits AWAIT_NEUTRAL and INPUT_RESTARTED are added below: they withhold nothing.)
        let permitted = bits == 0 && active == 0 && !restarted;
        let moving = self.v_mps != 0.0 || self.omega_radps != 0.0;
        let c = &self.cfg;

        self.state = match self.state {
            // A stop, once begun, runs to standstill: permissions regained mid-stop do not
            // resume motion (re-arming needs neutral intent held again).
            SafetyState::Stopping if moving => SafetyState::Stopping,
            SafetyState::Armed if !permitted && moving => SafetyState::Stopping,
            SafetyState::Armed if permitted => SafetyState::Armed,
            SafetyState::Armed | SafetyState::Stopping => {
                self.neutral_since_ns = None;
                SafetyState::Inhibited
            }
            SafetyState::Inhibited | SafetyState::Arming if !permitted => {
                self.neutral_since_ns = None;
                SafetyState::Inhibited
            }
            SafetyState::Inhibited | SafetyState::Arming => {
                track(&mut self.neutral_since_ns, neutral, now_ns);
                if held(
                    self.neutral_since_ns,
                    now_ns,
                    (c.neutral_hold_s * 1e9) as u64,
                ) {
                    SafetyState::Armed
                } else {
                    SafetyState::Arming
                }
            }
        };
        if self.state == SafetyState::Armed {
            self.restarted = false;
        }
        if self.state == SafetyState::Arming && !neutral {
            bits |= inhibit::AWAIT_NEUTRAL;
        }
        if self.restarted {
            bits |= inhibit::INPUT_RESTARTED;
        }

        let mode = match self.state {
            SafetyState::Armed => {
                self.quick = false;
                // Neutral intent means stop: the band must not leave a creeping residue.
                let (tv, tw) = self
                    .intent
                    .last
                    .filter(|_| !neutral)
                    .map(|i| {
                        (
                            i.v_mps.clamp(-c.v_back_mps, c.v_max_mps),
                            i.omega_radps.clamp(-c.omega_max_radps, c.omega_max_radps),
                        )
                    })
                    .unwrap_or((0.0, 0.0));
                self.v_mps = approach(self.v_mps, tv, c.a_max_mps2 * dt_s);
                self.omega_radps = approach(self.omega_radps, tw, c.alpha_max_radps2 * dt_s);
                DriveMode::Drive
            }
            SafetyState::Stopping => {
                // Every stopping cycle slows down, even one that comes without elapsed time.
                let dt = dt_s.max(1e-4);
                self.quick |= bits & inhibit::EMERGENCY != 0;
                let (a, alpha) = if self.quick {
                    let k = c.quick_stop_mps2 / c.a_stop_mps2;
                    (c.quick_stop_mps2, c.alpha_stop_radps2 * k)
                } else {
                    (c.a_stop_mps2, c.alpha_stop_radps2)
                };
                self.v_mps = approach(self.v_mps, 0.0, a * dt);
                self.omega_radps = approach(self.omega_radps, 0.0, alpha * dt);
                if self.quick {
                    DriveMode::QuickStop
                } else {
                    DriveMode::ControlledStop
                }
            }
            SafetyState::Inhibited | SafetyState::Arming => {
                self.quick = false;
                self.v_mps = 0.0;
                self.omega_radps = 0.0;
                DriveMode::Disabled
            }
        };
        self.brake_release = matches!(self.state, SafetyState::Armed | SafetyState::Stopping);

        Output {
            v_mps: self.v_mps,
            omega_radps: self.omega_radps,
            mode,
            brake_release: self.brake_release,
            state: self.state,
            posture: self.posture,
            inhibit: bits,
            active_faults: active,
            latched_faults: self.latched,
            origin_ns: self.intent.last.map(|i| i.header.origin_ns).unwrap_or(0),
        }
    }
}

#[cfg(test)]
mod tests;
