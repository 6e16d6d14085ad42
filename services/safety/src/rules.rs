//! The supervisor's rules: one row each, traced to DESIGN.md section 6 (mechanism in
//! [`crate::engine`], policy here, as PX4's failsafe framework splits them).
//!
//! A row names its bit in the status words ([`Bit::I`]: an inhibit bit, [`Bit::F`]: a fault
//! bit; the positions are the wire format and equal `qolo_msg::{inhibit, fault}`), its
//! condition over what this cycle sees (`s`, fresh inputs only: a stale input makes every
//! condition on it false) and what the last cycle left (`p`), its [`Action`] (the strongest
//! holding row wins), its [`Clear`] condition and the words of DESIGN.md section 6 it
//! implements ([`Trace::CodeOnly`]: a policy DESIGN.md does not state yet; `why` gives it).

use crate::engine::{ms_ns, Previous, Seen};
use qolo_config::SafetyConfig;
use qolo_msg::BusState::ErrorPassive;
use qolo_msg::{DriveState, Posture, INTENT_AMBIGUOUS, INTENT_INPUT_INVALID};
use Action::{ControlledStop, Inhibit, QuickStop};
use Bit::{F, I};
use Clear::{ReportUntilArmed, ResetAtRest, ResetAtRestIfEngaged, WithCondition};
use Trace::Design;
use When::{AnyLatched, For, Now};

/// What a row does while it holds. Ordered: the strongest holding row wins.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Action {
    /// Withholds nothing (no row has it: what holds when no row does).
    Allow,
    /// Waits: withholds arming, stops nothing. Reported only while nothing stronger holds (it
    /// is then the one reason the device waits).
    Inhibit,
    /// Withholds motion: a drive in progress decelerates at `a_stop_mps2` (yaw at
    /// `alpha_stop_radps2`) to standstill; at rest the brakes stay engaged.
    ControlledStop,
    /// As [`Action::ControlledStop`], at `quick_stop_mps2`, the yaw scaled in proportion.
    QuickStop,
}

/// When a row's bit clears.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Clear {
    /// With its condition.
    WithCondition,
    /// Never by itself: latched until a reset at rest (a press of the reset input, a rising
    /// edge, while the intent is neutral and no fault's condition holds).
    ResetAtRest,
    /// As [`Clear::ResetAtRest`] if it holds while engaged (armed or stopping: the brakes
    /// are released); found while inhibited (brakes engaged) it clears with its condition.
    ResetAtRestIfEngaged,
    /// Acts while its condition holds; its bit stays reported until the next arming.
    ReportUntilArmed,
}

/// A row's bit: its word and position.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Bit {
    /// In the inhibit word (`qolo_msg::inhibit`).
    I(u32),
    /// In the fault word (`qolo_msg::fault`).
    F(u32),
}

/// A condition over this cycle (`s`) and the last (`p`).
pub type Cond = fn(&Seen, &Previous) -> bool;

/// When a row holds.
#[derive(Debug, Clone, Copy)]
pub enum When {
    /// Its condition holds this cycle.
    Now(Cond),
    /// Its condition has held for at least the configured time [ns].
    For(Cond, fn(&SafetyConfig) -> u64),
    /// A fault is latched (after this cycle's latching and reset).
    AnyLatched,
}

/// Where a row comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Trace {
    /// The first words of the item of DESIGN.md section 6 it implements.
    Design(&'static str),
    /// A policy DESIGN.md section 6 does not state; `why` gives the reason.
    CodeOnly,
}

/// One safety rule.
#[derive(Debug, Clone, Copy)]
pub struct Rule {
    /// Its bit in the status.
    pub bit: Bit,
    /// The bit's name in status lines, logs and scenario files.
    pub name: &'static str,
    /// When it holds.
    pub when: When,
    /// What it does while it holds.
    pub action: Action,
    /// When its bit clears.
    pub clear: Clear,
    /// The DESIGN.md section 6 item it implements.
    pub design: Trace,
    /// Why it is so.
    pub why: &'static str,
}

const fn r(
    bit: Bit,
    name: &'static str,
    when: When,
    action: Action,
    clear: Clear,
    design: Trace,
    why: &'static str,
) -> Rule {
    Rule {
        bit,
        name,
        when,
        action,
        clear,
        design,
        why,
    }
}

/// Every rule of the supervisor, in bit order (inhibit word, then fault word).
#[rustfmt::skip]
pub const RULES: [Rule; 25] = [
// bit    name                     condition (s: this cycle, p: the last)                                   action          clear                 DESIGN.md section 6
r(I(0),  "not_standing",          Now(|s, _| s.sw(|w| !w.standing)),                                        ControlledStop, WithCondition,        Design("standing switch on"),
    "the user drives standing only"),
r(I(1),  "sitting",               Now(|s, _| s.sw(|w| w.sitting)),                                          ControlledStop, WithCondition,        Design("sitting switch off"),
    "seated, the exoskeleton is not locked for driving"),
r(I(2),  "lever_unlocked",        Now(|s, _| s.sw(|w| !w.lever_locked)),                                    ControlledStop, WithCondition,        Design("lever locked"),
    "unlocked, the gas springs let the user sink"),
r(I(3),  "emergency",             Now(|s, _| s.sw(|w| w.emergency)),                                        QuickStop,      WithCondition,        Design("The emergency input asks for a quick stop"),
    "the emergency input asks for the fastest stop a standing user bears (quick_stop_mps2 <= 1.5); the yaw slows in proportion so the path keeps its curve"),
r(I(4),  "switches_stale",        Now(|s, _| s.switches.is_none()),                                         ControlledStop, WithCondition,        Design("torso or switch sample stale"),
    "posture unknown"),
r(I(5),  "intent_stale",          Now(|s, _| s.intent.is_none()),                                           ControlledStop, WithCondition,        Design("intent stale at the supervisor"),
    "what the user wants is unknown"),
r(I(6),  "intent_ambiguous",      Now(|s, _| s.int(|i| i.flags & INTENT_AMBIGUOUS != 0 || !finite(i.v_mps, i.omega_radps))),
                                                                                                            ControlledStop, WithCondition,        Design("ambiguous gestures (forward and backward at once) give zero intent"),
    "a non-finite intent is as ambiguous as a contradictory gesture"),
r(I(7),  "wheels_stale",          Now(|s, _| s.wheels.as_ref().is_none_or(|w| w.wheel.iter().any(|x| x.stale))),
                                                                                                            ControlledStop, WithCondition,        Design("wheel feedback stale"),
    "the motor's own staleness flag per wheel counts as well"),
r(I(8),  "user_absent",           Now(user_absent),                                                          ControlledStop, WithCondition,        Design("user leaves the device"),
    "no torso contact for user_absent_s while standing (where the user could drive): the user has left; off when contact_pressure is 0"),
r(I(9),  "fault_latched",         AnyLatched,                                                               ControlledStop, WithCondition,        Design("a latched fault needs the reset input as well"),
    "a latched fault withholds motion until reset"),
r(I(10), "input_restarted",       Now(|s, _| s.restarted),                                                  ControlledStop, ReportUntilArmed,     Design("`kill -9` and `kill -STOP` of every process"),
    "a restarted publisher's first samples, or our own stall (old speed void: the stop continues from the wheels' speed), keep nothing armed"),
r(I(11), "await_neutral",         Now(|s, p| !p.engaged() && !s.neutral),                                   Inhibit,        WithCondition,        Design("the intent was neutral for at least 0.5 s since the last arming"),
    "arming waits for neutral intent held neutral_hold_s (power-up, re-arming)"),
r(F(0),  "both_end_switches",     Now(|s, _| s.sw(|w| w.standing && w.sitting)),                            ControlledStop, ResetAtRest,          Design("both end-switches on"),
    "contradiction"),
r(F(1),  "transition_too_long",   For(|s, _| s.sw(|w| !w.standing && !w.sitting), |c| (c.max_transition_s * 1e9) as u64),
                                                                                                            ControlledStop, ResetAtRest,          Design("Limits fit the users"),
    "neither switch for longer than any user's transition: a jammed exoskeleton"),
r(F(2),  "standing_lost_locked",  Now(standing_lost_locked),                                                 ControlledStop, ResetAtRest,          Design("the standing switch lost while the lever is locked"),
    "standing is left only with the lever unlocked (the user lowers the gas springs)"),
r(F(3),  "lever_unlocked_moving", Now(|s, p| s.sw(|w| !w.lever_locked) && p.beyond_neutral(s.cfg)),          ControlledStop, ResetAtRest,          Design("lever unlocked while driving"),
    "driving: commanded beyond the neutral band (the last of a stop the band lets run out is not driving)"),
r(F(4),  "brake_mismatch",        For(|s, p| s.sw(|w| w.brake_engaged == p.brake_release), |c| ms_ns(c.brake_mismatch_ms)),
                                                                                                            ControlledStop, ResetAtRest,          Design("brake feedback contradicting posture"),
    "the feedback follows last cycle's command within the engage time"),
r(F(5),  "wheel_divergence",      For(wheels_diverge, |c| ms_ns(c.wheel_divergence_ms)),                     ControlledStop, ResetAtRest,          Design("motion commanded but wheels not turning"),
    "a non-finite reading diverges by definition"),
r(F(6),  "drive_fault",           Now(|s, _| s.wh(|w| w.wheel.iter().any(|x| x.fault || state_of(x.drive_state) == DriveState::Fault))),
                                                                                                            ControlledStop, ResetAtRest,          Design("a wheel drive in fault"),
    "the fault flag alone counts (a rebooted drive reads disabled)"),
r(F(7),  "wheel_feedback_stale",  Now(wheel_feedback_lost),                                                  ControlledStop, ResetAtRestIfEngaged, Design("wheel feedback stale"),
    "stale after it had been fresh, or a drive that was heard; at rest with brakes engaged (power-up, a restart) it only withholds"),
r(F(8),  "can_bus",               Now(|s, _| s.wh(|w| w.bus().is_none_or(|b| b >= ErrorPassive))),         ControlledStop, ResetAtRest,          Design("CAN bus-off"),
    "error-passive or bus-off; a code no state has counts too"),
r(F(9),  "torso_channel_invalid", Now(|s, _| s.int(|i| i.flags & INTENT_INPUT_INVALID != 0)),               ControlledStop, ResetAtRestIfEngaged, Design("sensor open circuit"),
    "a channel the gesture needs is invalid; at rest with brakes engaged it only withholds"),
r(F(10), "can_spoofed",           Now(|s, _| s.wh(|w| w.spoofing)),                                         ControlledStop, ResetAtRest,          Design("unknown or spoofed frames"),
    "someone sends with the motor's own ids"),
r(F(11), "supervisor_lost_engaged", Now(|s, _| s.store.predecessor_engaged),                              ControlledStop, ResetAtRest,          Design("Nothing ever resumes by itself"),
    "the supervisor before us ended while armed or stopping (or its store is unreadable): whatever was in flight then, a fault it never saw among it, is unknown; whichever process died first"),
r(F(12), "latch_not_kept",        Now(|s, _| s.store.not_kept),                                             ControlledStop, ResetAtRest,          Design("Nothing ever resumes by itself"),
    "a latch the store cannot keep would be forgotten by a restart: withhold motion until the store works again and reset is pressed"),
];

fn finite(v: f64, w: f64) -> bool {
    v.is_finite() && w.is_finite()
}

fn state_of(code: u8) -> DriveState {
    DriveState::from_u8(code)
}

/// No torso contact for `user_absent_s` (counted from the touching sample's own stamp) while
/// standing, with fresh intent; off when `contact_pressure` is 0.
fn user_absent(s: &Seen, _: &Previous) -> bool {
    let c = s.cfg;
    let absent = s
        .last_contact_ns
        .is_none_or(|t| s.now_ns.saturating_sub(t) as f64 >= c.user_absent_s * 1e9);
    c.contact_pressure > 0.0 && s.intent.is_some() && s.posture == Posture::Standing && absent
}

/// The standing switch opened with the lever locked, coming from standing; it holds until
/// the switch closes or the lever unlocks (judged on fresh switches only).
fn standing_lost_locked(s: &Seen, p: &Previous) -> bool {
    let was = p.posture == Posture::Standing || p.with_switches & F(2).mask() != 0;
    s.sw(|w| !w.standing && w.lever_locked) && was
}

/// A wheel's measured speed is off its commanded speed by more than the tolerance.
fn wheels_diverge(s: &Seen, _: &Previous) -> bool {
    s.wh(|w| {
        w.wheel.iter().any(|x| {
            let off = (x.commanded_mps - x.measured_mps).abs();
            off.is_nan() || off > s.cfg.wheel_divergence_mps
        })
    })
}

/// The wheel feedback went stale after it had been fresh, or a drive that was heard is
/// reported stale by the motor.
fn wheel_feedback_lost(s: &Seen, _: &Previous) -> bool {
    match &s.wheels {
        None => s.wheels_were_fresh,
        Some(w) => w
            .wheel
            .iter()
            .any(|x| x.stale && state_of(x.drive_state) != DriveState::Unknown),
    }
}

impl Bit {
    /// The bit as a mask in its word.
    pub const fn mask(self) -> u32 {
        match self {
            Bit::I(n) | Bit::F(n) => match 1u32.checked_shl(n) {
                Some(m) => m,
                None => 0,
            },
        }
    }
}

/// The mask of the rows in the fault word (`fault = true`) or the inhibit word.
pub fn mask(fault: bool, clear: Option<Clear>) -> u32 {
    RULES
        .iter()
        .filter(|r| matches!(r.bit, F(_)) == fault && clear.is_none_or(|c| c == r.clear))
        .fold(0, |m, r| m | r.bit.mask())
}

/// Names of the set bits of `bits` in the fault word (`fault = true`) or the inhibit word,
/// in bit order.
pub fn names(bits: u32, fault: bool) -> impl Iterator<Item = &'static str> {
    RULES
        .iter()
        .filter(move |r| matches!(r.bit, F(_)) == fault && bits & r.bit.mask() != 0)
        .map(|r| r.name)
}
