//! Named bits of [`crate::SafetyStatus`]: why motion is withheld, and which contradictions
//! were found. A clear bit is healthy. The names are what status lines, logs and scenario
//! files say.

/// Reasons that withhold motion now (not latched: each clears with its condition).
pub mod inhibit {
    /// The standing end-switch is open.
    pub const NOT_STANDING: u32 = 1 << 0;
    /// The sitting end-switch is closed.
    pub const SITTING: u32 = 1 << 1;
    /// The lock lever is unlocked.
    pub const LEVER_UNLOCKED: u32 = 1 << 2;
    /// The emergency input is active.
    pub const EMERGENCY: u32 = 1 << 3;
    /// No fresh switch sample.
    pub const SWITCHES_STALE: u32 = 1 << 4;
    /// No fresh intent.
    pub const INTENT_STALE: u32 = 1 << 5;
    /// The intent is flagged ambiguous (forward and backward at once) or is not finite.
    pub const INTENT_AMBIGUOUS: u32 = 1 << 6;
    /// No fresh wheel feedback.
    pub const WHEELS_STALE: u32 = 1 << 7;
    /// No torso contact for longer than `user_absent_s`: the user has left.
    pub const USER_ABSENT: u32 = 1 << 8;
    /// A fault is latched: the reset input with neutral intent clears it.
    pub const FAULT_LATCHED: u32 = 1 << 9;
    /// An input's publisher restarted: motion re-arms only after neutral intent again.
    pub const INPUT_RESTARTED: u32 = 1 << 10;
    /// Permissions hold but the intent is not neutral: waiting for it (power-up, re-arming).
    pub const AWAIT_NEUTRAL: u32 = 1 << 11;
    /// Names of the bits, in bit order.
    pub const NAMES: [&str; 12] = [
        "not_standing",
        "sitting",
        "lever_unlocked",
        "emergency",
        "switches_stale",
        "intent_stale",
        "intent_ambiguous",
        "wheels_stale",
        "user_absent",
        "fault_latched",
        "input_restarted",
        "await_neutral",
    ];
}

/// Contradictions found by the supervisor. Each latches until reset.
pub mod fault {
    /// Both end-switches closed at once.
    pub const BOTH_END_SWITCHES: u32 = 1 << 0;
    /// Neither end-switch closed for longer than a transition takes.
    pub const TRANSITION_TOO_LONG: u32 = 1 << 1;
    /// The standing end-switch opened while the lever was locked.
    pub const STANDING_LOST_LOCKED: u32 = 1 << 2;
    /// The lever was unlocked while the base moved.
    pub const LEVER_UNLOCKED_MOVING: u32 = 1 << 3;
    /// The brake feedback disagreed with the commanded brake for longer than allowed.
    pub const BRAKE_MISMATCH: u32 = 1 << 4;
    /// A wheel's measured speed left its commanded speed for longer than allowed.
    pub const WHEEL_DIVERGENCE: u32 = 1 << 5;
    /// A wheel drive reports a fault.
    pub const DRIVE_FAULT: u32 = 1 << 6;
    /// Wheel feedback went stale after it had been fresh (the motor process or a drive).
    pub const WHEEL_FEEDBACK_STALE: u32 = 1 << 7;
    /// The CAN bus is error-passive or off.
    pub const CAN_BUS: u32 = 1 << 8;
    /// A torso channel the current gesture needs is invalid.
    pub const TORSO_CHANNEL_INVALID: u32 = 1 << 9;
    /// A frame on the wheel bus carried one of the motor's own transmit ids.
    pub const CAN_SPOOFED: u32 = 1 << 10;
    /// The supervisor found that its predecessor died engaged (armed or stopping): whatever
    /// was in flight then is unknown, so it is held as a fault until reset.
    pub const SUPERVISOR_LOST_ENGAGED: u32 = 1 << 11;
    /// The supervisor cannot keep its latches (the store in the instance's folder cannot be
    /// read or written): a restart would forget them, so nothing moves.
    pub const LATCH_NOT_KEPT: u32 = 1 << 12;
    /// Names of the bits, in bit order.
    pub const NAMES: [&str; 13] = [
        "both_end_switches",
        "transition_too_long",
        "standing_lost_locked",
        "lever_unlocked_moving",
        "brake_mismatch",
        "wheel_divergence",
        "drive_fault",
        "wheel_feedback_stale",
        "can_bus",
        "torso_channel_invalid",
        "can_spoofed",
        "supervisor_lost_engaged",
        "latch_not_kept",
    ];
}

/// Names of the set bits of `bits` from a `NAMES` table.
pub fn names_of(bits: u32, names: &'static [&'static str]) -> impl Iterator<Item = &'static str> {
    names
        .iter()
        .enumerate()
        .filter(move |(i, _)| bits & (1u32 << i) != 0)
        .map(|(_, n)| *n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_follow_bit_order() {
        let all: Vec<_> = names_of(
            inhibit::AWAIT_NEUTRAL | inhibit::NOT_STANDING,
            &inhibit::NAMES,
        )
        .collect();
        assert_eq!(all, ["not_standing", "await_neutral"]);
        let all: Vec<_> = names_of(fault::TORSO_CHANNEL_INVALID, &fault::NAMES).collect();
        assert_eq!(all, ["torso_channel_invalid"]);
    }
}
