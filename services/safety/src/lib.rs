//! The safety supervisor's pure core (DESIGN.md section 6): `(state, inputs, now) -> outputs`.
//!
//! Motion starts denied. It is allowed only while every permission holds (standing, not
//! sitting, lever locked, no emergency, every input fresh and valid) and after the intent was
//! neutral for `neutral_hold_s` since the permissions were last gained. Losing a permission
//! while moving starts a controlled stop at `a_stop`; nothing ever resumes by itself.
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

use qolo_config::SafetyConfig;
use qolo_msg::{
    DriveMode, Intent, Posture, SafetyState, Switches, WheelState, INTENT_AMBIGUOUS,
    INTENT_INPUT_INVALID,
};

/// Reasons that withhold motion, as bits of `SafetyStatus::inhibit`. A clear bit is healthy.
pub mod inhibit {
    /// The standing end-switch is open.
    pub const NOT_STANDING: u32 = 1 << 0;
    /// The sitting end-switch is closed.
    pub const SITTING: u32 = 1 << 1;
    /// The lock lever is unlocked.
    pub const LEVER_UNLOCKED: u32 = 1 << 2;
    /// The emergency input is active.
    pub const EMERGENCY: u32 = 1 << 3;
    /// No switch sample within the freshness limit.
    pub const SWITCHES_STALE: u32 = 1 << 4;
    /// No intent within the freshness limit.
    pub const INTENT_STALE: u32 = 1 << 5;
    /// The intent is flagged invalid or ambiguous.
    pub const INTENT_INVALID: u32 = 1 << 6;
    /// No wheel feedback within the freshness limit.
    pub const WHEELS_STALE: u32 = 1 << 7;
    /// Names of the bits, in bit order.
    pub const NAMES: [&str; 8] = [
        "not_standing",
        "sitting",
        "lever_unlocked",
        "emergency",
        "switches_stale",
        "intent_stale",
        "intent_invalid",
        "wheels_stale",
    ];
}

/// Names of the set bits of an inhibit word.
pub fn inhibit_names(bits: u32) -> impl Iterator<Item = &'static str> {
    inhibit::NAMES
        .iter()
        .enumerate()
        .filter(move |(i, _)| bits & (1 << i) != 0)
        .map(|(_, n)| *n)
}

/// The newest sample of each input, as received (the core judges their age against `now`).
#[derive(Debug, Clone, Copy, Default)]
pub struct Inputs {
    /// Debounced digital inputs.
    pub switches: Option<Switches>,
    /// Velocity intent.
    pub intent: Option<Intent>,
    /// Wheel feedback.
    pub wheels: Option<WheelState>,
}

/// What the supervisor commands this cycle.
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
    /// Inhibit bits.
    pub inhibit: u32,
    /// `origin_ns` of the intent this command follows (0 if none).
    pub origin_ns: u64,
}

/// The supervisor.
#[derive(Debug, Clone)]
pub struct Supervisor {
    cfg: SafetyConfig,
    state: SafetyState,
    neutral_since_ns: Option<u64>,
    posture: Posture,
    v_mps: f64,
    omega_radps: f64,
    last_ns: Option<u64>,
}

/// Moves `x` toward `target` by at most `step` (step >= 0).
fn approach(x: f64, target: f64, step: f64) -> f64 {
    if x < target {
        (x + step).min(target)
    } else {
        (x - step).max(target)
    }
}

impl Supervisor {
    /// A supervisor in the inhibited state, brakes engaged.
    pub fn new(cfg: SafetyConfig) -> Supervisor {
        Supervisor {
            cfg,
            state: SafetyState::Inhibited,
            neutral_since_ns: None,
            posture: Posture::Unknown,
            v_mps: 0.0,
            omega_radps: 0.0,
            last_ns: None,
        }
    }

    /// Current state.
    pub fn state(&self) -> SafetyState {
        self.state
    }

    fn fresh(&self, stamp_ns: u64, now_ns: u64) -> bool {
        // A stamp from the future (clock mismatch) is as bad as a stale one.
        stamp_ns <= now_ns && (now_ns - stamp_ns) as f64 <= self.cfg.stale_ms * 1e6
    }

    /// Inhibit bits from the inputs at `now_ns`.
    pub fn permissions(&self, inputs: &Inputs, now_ns: u64) -> u32 {
        use inhibit::*;
        let mut bits = 0;
        match inputs.switches {
            Some(s) if self.fresh(s.header.stamp_ns, now_ns) => {
                if !s.standing {
                    bits |= NOT_STANDING;
                }
                if s.sitting {
                    bits |= SITTING;
                }
                if !s.lever_locked {
                    bits |= LEVER_UNLOCKED;
                }
                if s.emergency {
                    bits |= EMERGENCY;
                }
            }
            _ => bits |= SWITCHES_STALE,
        }
        match inputs.intent {
            Some(i) if self.fresh(i.header.stamp_ns, now_ns) => {
                if i.flags & (INTENT_AMBIGUOUS | INTENT_INPUT_INVALID) != 0
                    || !i.v_mps.is_finite()
                    || !i.omega_radps.is_finite()
                {
                    bits |= INTENT_INVALID;
                }
            }
            _ => bits |= INTENT_STALE,
        }
        match inputs.wheels {
            Some(w) if self.fresh(w.header.stamp_ns, now_ns) => {}
            _ => bits |= WHEELS_STALE,
        }
        bits
    }

    fn update_posture(&mut self, s: Option<&Switches>) {
        let Some(s) = s else { return };
        self.posture = match (s.standing, s.sitting, self.posture) {
            (true, false, _) => Posture::Standing,
            (false, true, _) => Posture::Seated,
            (false, false, Posture::Standing | Posture::SittingDown) => Posture::SittingDown,
            (false, false, Posture::Seated | Posture::StandingUp) => Posture::StandingUp,
            (_, _, _) => Posture::Unknown,
        };
    }

    fn neutral(&self, intent: Option<&Intent>) -> bool {
        intent.is_some_and(|i| {
            i.v_mps.abs() <= self.cfg.neutral_v_mps
                && i.omega_radps.abs() <= self.cfg.neutral_omega_radps
        })
    }

    /// One cycle at `now_ns`.
    pub fn step(&mut self, inputs: &Inputs, now_ns: u64) -> Output {
        let dt_s = match self.last_ns {
            // A long gap (or a clock oddity) must not turn into a large speed step.
            Some(last) => (now_ns.saturating_sub(last) as f64 * 1e-9).min(0.01),
            None => 0.0,
        };
        self.last_ns = Some(now_ns);
        self.update_posture(inputs.switches.as_ref());
        let c = &self.cfg;
        let bits = self.permissions(inputs, now_ns);
        let permitted = bits == 0;
        let neutral = self.neutral(inputs.intent.as_ref());
        let moving = self.v_mps != 0.0 || self.omega_radps != 0.0;

        self.state = match self.state {
            SafetyState::Armed if !permitted && moving => SafetyState::Stopping,
            SafetyState::Armed if !permitted => SafetyState::Inhibited,
            SafetyState::Armed => SafetyState::Armed,
            SafetyState::Stopping if moving => SafetyState::Stopping,
            SafetyState::Stopping => SafetyState::Inhibited,
            SafetyState::Inhibited | SafetyState::Arming if !permitted => {
                self.neutral_since_ns = None;
                SafetyState::Inhibited
            }
            SafetyState::Inhibited | SafetyState::Arming => {
                if !neutral {
                    self.neutral_since_ns = None;
                    SafetyState::Arming
                } else {
                    let since = *self.neutral_since_ns.get_or_insert(now_ns);
                    if (now_ns - since) as f64 >= c.neutral_hold_s * 1e9 {
                        SafetyState::Armed
                    } else {
                        SafetyState::Arming
                    }
                }
            }
        };

        let (mode, brake_release) = match self.state {
            SafetyState::Armed => {
                let (tv, tw) = inputs
                    .intent
                    .map(|i| {
                        (
                            i.v_mps.clamp(-c.v_back_mps, c.v_max_mps),
                            i.omega_radps.clamp(-c.omega_max_radps, c.omega_max_radps),
                        )
                    })
                    .unwrap_or((0.0, 0.0));
                self.v_mps = approach(self.v_mps, tv, c.a_max_mps2 * dt_s);
                self.omega_radps = approach(self.omega_radps, tw, c.alpha_max_radps2 * dt_s);
                (DriveMode::Drive, true)
            }
            SafetyState::Stopping => {
                self.v_mps = approach(self.v_mps, 0.0, c.a_stop_mps2 * dt_s.max(1e-4));
                self.omega_radps =
                    approach(self.omega_radps, 0.0, c.alpha_stop_radps2 * dt_s.max(1e-4));
                (DriveMode::ControlledStop, true)
            }
            SafetyState::Inhibited | SafetyState::Arming => {
                self.v_mps = 0.0;
                self.omega_radps = 0.0;
                (DriveMode::Disabled, false)
            }
        };

        Output {
            v_mps: self.v_mps,
            omega_radps: self.omega_radps,
            mode,
            brake_release,
            state: self.state,
            posture: self.posture,
            inhibit: bits,
            origin_ns: inputs.intent.map(|i| i.header.origin_ns).unwrap_or(0),
        }
    }
}

#[cfg(test)]
mod tests;
