//! The supervisor's rules: one row each, traced to DESIGN.md section 6 (mechanism in
//! [`crate::engine`], policy here, as PX4's failsafe framework splits them).
//!
//! A row names its bit in the status words ([`Bit::Inhibit`]: an inhibit bit, [`Bit::Fault`]:
//! a fault bit; the positions are the wire format and equal `qolo_msg::{inhibit, fault}`),
//! its condition over what this cycle sees (`s`, fresh inputs only: a stale input makes every
//! condition on it false, as [`Seen::switches_say`], [`Seen::intent_says`] and
//! [`Seen::wheels_say`] do) and what the last cycle left (`p`), its [`Action`] (the strongest
//! holding row wins), its [`Clear`] condition and the words of DESIGN.md section 6 it
//! implements ([`Trace::CodeOnly`]: a policy DESIGN.md does not state yet; `why` gives it).
//! A condition longer than a line is a named fn below the table.

use crate::engine::{ms_ns, Previous, Seen};
use qolo_config::SafetyConfig;
use qolo_msg::BusState::ErrorPassive;
use qolo_msg::{DriveState, Posture, INTENT_AMBIGUOUS, INTENT_INPUT_INVALID};
use Action::{ControlledStop, Inhibit, QuickStop};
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
    Inhibit(u32),
    /// In the fault word (`qolo_msg::fault`).
    Fault(u32),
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

/// Every rule of the supervisor, in bit order (inhibit word, then fault word). In a
/// condition, `s` is this cycle and `p` the last.
pub const RULES: [Rule; 25] = [
    Rule {
        bit: Bit::Inhibit(0),
        name: "not_standing",
        when: Now(|s, _| s.switches_say(|sw| !sw.standing)),
        action: ControlledStop,
        clear: WithCondition,
        design: Design("standing switch on"),
        why: "the user drives standing only",
    },
    Rule {
        bit: Bit::Inhibit(1),
        name: "sitting",
        when: Now(|s, _| s.switches_say(|sw| sw.sitting)),
        action: ControlledStop,
        clear: WithCondition,
        design: Design("sitting switch off"),
        why: "seated, the exoskeleton is not locked for driving",
    },
    Rule {
        bit: Bit::Inhibit(2),
        name: "lever_unlocked",
        when: Now(|s, _| s.switches_say(|sw| !sw.lever_locked)),
        action: ControlledStop,
        clear: WithCondition,
        design: Design("lever locked"),
        why: "unlocked, the gas springs let the user sink",
    },
    Rule {
        bit: Bit::Inhibit(3),
        name: "emergency",
        when: Now(|s, _| s.switches_say(|sw| sw.emergency)),
        action: QuickStop,
        clear: WithCondition,
        design: Design("The emergency input asks for a quick stop"),
        why: "the emergency input asks for the fastest stop a standing user bears \
            (quick_stop_mps2 <= 1.5); the yaw slows in proportion so the path keeps its curve",
    },
    Rule {
        bit: Bit::Inhibit(4),
        name: "switches_stale",
        when: Now(|s, _| s.switches.is_none()),
        action: ControlledStop,
        clear: WithCondition,
        design: Design("torso or switch sample stale"),
        why: "posture unknown",
    },
    Rule {
        bit: Bit::Inhibit(5),
        name: "intent_stale",
        when: Now(|s, _| s.intent.is_none()),
        action: ControlledStop,
        clear: WithCondition,
        design: Design("intent stale at the supervisor"),
        why: "what the user wants is unknown",
    },
    Rule {
        bit: Bit::Inhibit(6),
        name: "intent_ambiguous",
        when: Now(intent_ambiguous),
        action: ControlledStop,
        clear: WithCondition,
        design: Design("ambiguous gestures (forward and backward at once) give zero intent"),
        why: "a non-finite intent is as ambiguous as a contradictory gesture",
    },
    Rule {
        bit: Bit::Inhibit(7),
        name: "wheels_stale",
        when: Now(wheels_stale),
        action: ControlledStop,
        clear: WithCondition,
        design: Design("wheel feedback stale"),
        why: "the motor's own staleness flag per wheel counts as well",
    },
    Rule {
        bit: Bit::Inhibit(8),
        name: "user_absent",
        when: Now(user_absent),
        action: ControlledStop,
        clear: WithCondition,
        design: Design("user leaves the device"),
        why: "no torso contact for user_absent_s while standing (where the user could drive): \
            the user has left; off when contact_pressure is 0",
    },
    Rule {
        bit: Bit::Inhibit(9),
        name: "fault_latched",
        when: AnyLatched,
        action: ControlledStop,
        clear: WithCondition,
        design: Design("a latched fault needs the reset input as well"),
        why: "a latched fault withholds motion until reset",
    },
    Rule {
        bit: Bit::Inhibit(10),
        name: "input_restarted",
        when: Now(|s, _| s.restarted),
        action: ControlledStop,
        clear: ReportUntilArmed,
        design: Design("`kill -9` and `kill -STOP` of every process"),
        why: "a restarted publisher's first samples, or our own stall \
            (old speed void: the stop continues from the wheels' speed), keep nothing armed",
    },
    Rule {
        bit: Bit::Inhibit(11),
        name: "await_neutral",
        when: Now(|s, p| !p.engaged() && !s.neutral),
        action: Inhibit,
        clear: WithCondition,
        design: Design("the intent was neutral for at least 0.5 s since the last arming"),
        why: "arming waits for neutral intent held neutral_hold_s (power-up, re-arming)",
    },
    Rule {
        bit: Bit::Fault(0),
        name: "both_end_switches",
        when: Now(|s, _| s.switches_say(|sw| sw.standing && sw.sitting)),
        action: ControlledStop,
        clear: ResetAtRest,
        design: Design("both end-switches on"),
        why: "contradiction",
    },
    Rule {
        bit: Bit::Fault(1),
        name: "transition_too_long",
        when: For(neither_end_switch, |c| (c.max_transition_s * 1e9) as u64),
        action: ControlledStop,
        clear: ResetAtRest,
        design: Design("Limits fit the users"),
        why: "neither switch for longer than any user's transition: a jammed exoskeleton",
    },
    Rule {
        bit: Bit::Fault(2),
        name: "standing_lost_locked",
        when: Now(standing_lost_locked),
        action: ControlledStop,
        clear: ResetAtRest,
        design: Design("the standing switch lost while the lever is locked"),
        why: "standing is left only with the lever unlocked (the user lowers the gas springs)",
    },
    Rule {
        bit: Bit::Fault(3),
        name: "lever_unlocked_moving",
        when: Now(lever_unlocked_driving),
        action: ControlledStop,
        clear: ResetAtRest,
        design: Design("lever unlocked while driving"),
        why: "driving: commanded beyond the neutral band \
            (the last of a stop the band lets run out is not driving)",
    },
    Rule {
        bit: Bit::Fault(4),
        name: "brake_mismatch",
        when: For(brake_contradicts_command, |c| ms_ns(c.brake_mismatch_ms)),
        action: ControlledStop,
        clear: ResetAtRest,
        design: Design("brake feedback contradicting posture"),
        why: "the feedback follows last cycle's command within the engage time",
    },
    Rule {
        bit: Bit::Fault(5),
        name: "wheel_divergence",
        when: For(wheels_diverge, |c| ms_ns(c.wheel_divergence_ms)),
        action: ControlledStop,
        clear: ResetAtRest,
        design: Design("motion commanded but wheels not turning"),
        why: "a non-finite reading diverges by definition",
    },
    Rule {
        bit: Bit::Fault(6),
        name: "drive_fault",
        when: Now(drive_in_fault),
        action: ControlledStop,
        clear: ResetAtRest,
        design: Design("a wheel drive in fault"),
        why: "the fault flag alone counts (a rebooted drive reads disabled)",
    },
    Rule {
        bit: Bit::Fault(7),
        name: "wheel_feedback_stale",
        when: Now(wheel_feedback_lost),
        action: ControlledStop,
        clear: ResetAtRestIfEngaged,
        design: Design("wheel feedback stale"),
        why: "stale after it had been fresh, or a drive that was heard; \
            at rest with brakes engaged (power-up, a restart) it only withholds",
    },
    Rule {
        bit: Bit::Fault(8),
        name: "can_bus",
        when: Now(bus_degraded),
        action: ControlledStop,
        clear: ResetAtRest,
        design: Design("CAN bus-off"),
        why: "error-passive or bus-off; a code no state has counts too",
    },
    Rule {
        bit: Bit::Fault(9),
        name: "torso_channel_invalid",
        when: Now(|s, _| s.intent_says(|i| i.flags & INTENT_INPUT_INVALID != 0)),
        action: ControlledStop,
        clear: ResetAtRestIfEngaged,
        design: Design("sensor open circuit"),
        why: "a channel the gesture needs is invalid; \
            at rest with brakes engaged it only withholds",
    },
    Rule {
        bit: Bit::Fault(10),
        name: "can_spoofed",
        when: Now(|s, _| s.wheels_say(|wh| wh.spoofing)),
        action: ControlledStop,
        clear: ResetAtRest,
        design: Design("unknown or spoofed frames"),
        why: "someone sends with the motor's own ids",
    },
    Rule {
        bit: Bit::Fault(11),
        name: "supervisor_lost_engaged",
        when: Now(|s, _| s.store.predecessor_engaged),
        action: ControlledStop,
        clear: ResetAtRest,
        design: Design("Nothing ever resumes by itself"),
        why: "the supervisor before us ended while armed or stopping \
            (or its store is unreadable): whatever was in flight then, \
            a fault it never saw among it, is unknown; whichever process died first",
    },
    Rule {
        bit: Bit::Fault(12),
        name: "latch_not_kept",
        when: Now(|s, _| s.store.not_kept),
        action: ControlledStop,
        clear: ResetAtRest,
        design: Design("Nothing ever resumes by itself"),
        why: "a latch the store cannot keep would be forgotten by a restart: \
            withhold motion until the store works again and reset is pressed",
    },
];

fn finite(v: f64, w: f64) -> bool {
    v.is_finite() && w.is_finite()
}

fn state_of(code: u8) -> DriveState {
    DriveState::from_u8(code)
}

/// Fresh intent flagged ambiguous, or not finite.
fn intent_ambiguous(s: &Seen, _: &Previous) -> bool {
    s.intent_says(|i| i.flags & INTENT_AMBIGUOUS != 0 || !finite(i.v_mps, i.omega_radps))
}

/// No fresh wheel feedback, or the motor flags a wheel stale.
fn wheels_stale(s: &Seen, _: &Previous) -> bool {
    s.wheels
        .as_ref()
        .is_none_or(|wh| wh.wheel.iter().any(|x| x.stale))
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

/// Fresh switches with neither end-switch on (between standing and seated).
fn neither_end_switch(s: &Seen, _: &Previous) -> bool {
    s.switches_say(|sw| !sw.standing && !sw.sitting)
}

/// The standing switch opened with the lever locked, coming from standing; it holds until
/// the switch closes or the lever unlocks (judged on fresh switches only).
fn standing_lost_locked(s: &Seen, p: &Previous) -> bool {
    let was = p.posture == Posture::Standing || p.with_switches & Bit::Fault(2).mask() != 0;
    s.switches_say(|sw| !sw.standing && sw.lever_locked) && was
}

/// Fresh switches say the lever is unlocked while the last command was beyond the neutral
/// band.
fn lever_unlocked_driving(s: &Seen, p: &Previous) -> bool {
    s.switches_say(|sw| !sw.lever_locked) && p.beyond_neutral(s.cfg)
}

/// The fresh brake feedback says engaged while last cycle's command released the brakes, or
/// released while it engaged them.
fn brake_contradicts_command(s: &Seen, p: &Previous) -> bool {
    s.switches_say(|sw| sw.brake_engaged == p.brake_release)
}

/// A wheel's measured speed is off its commanded speed by more than the tolerance.
fn wheels_diverge(s: &Seen, _: &Previous) -> bool {
    s.wheels_say(|wh| {
        wh.wheel.iter().any(|x| {
            let off = (x.commanded_mps - x.measured_mps).abs();
            off.is_nan() || off > s.cfg.wheel_divergence_mps
        })
    })
}

/// Fresh wheel feedback with a wheel's fault flag set or its drive state in fault.
fn drive_in_fault(s: &Seen, _: &Previous) -> bool {
    s.wheels_say(|wh| {
        wh.wheel
            .iter()
            .any(|x| x.fault || state_of(x.drive_state) == DriveState::Fault)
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

/// Fresh wheel feedback with the CAN bus error-passive or worse, or a bus code no state has.
fn bus_degraded(s: &Seen, _: &Previous) -> bool {
    s.wheels_say(|wh| wh.bus().is_none_or(|b| b >= ErrorPassive))
}

impl Bit {
    /// The bit as a mask in its word.
    pub const fn mask(self) -> u32 {
        match self {
            Bit::Inhibit(n) | Bit::Fault(n) => match 1u32.checked_shl(n) {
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
        .filter(|r| matches!(r.bit, Bit::Fault(_)) == fault && clear.is_none_or(|c| c == r.clear))
        .fold(0, |m, r| m | r.bit.mask())
}

/// Names of the set bits of `bits` in the fault word (`fault = true`) or the inhibit word,
/// in bit order.
pub fn names(bits: u32, fault: bool) -> impl Iterator<Item = &'static str> {
    RULES
        .iter()
        .filter(move |r| matches!(r.bit, Bit::Fault(_)) == fault && bits & r.bit.mask() != 0)
        .map(|r| r.name)
}
