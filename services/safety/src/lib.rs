//! The safety supervisor's pure core (DESIGN.md section 6): `(state, inputs, now) -> outputs`.
//!
//! Motion starts denied. It is allowed only while every permission holds (standing, not
//! sitting, lever locked, no emergency, user present, every input fresh and plausible, no
//! fault active or latched) and after the intent was neutral for `neutral_hold_s` since the
//! permissions were last gained. Losing a permission while moving starts a controlled stop at
//! `a_stop` (the emergency input: a quick stop at `quick_stop_mps2`); nothing ever resumes by
//! itself. Contradictions between inputs are faults: they latch until the reset input is
//! pressed while the intent is neutral and the contradiction is gone.
//!
//! Every rule is one row of [`rules::RULES`] (bit, name, condition, action, clear, DESIGN.md
//! item, reason); [`engine`] applies the table with the last cycle's state passed in.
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
pub mod engine;
pub mod rules;
pub mod store;

use qolo_config::SafetyConfig;
pub use qolo_msg::{fault, inhibit};
use qolo_msg::{DriveMode, Intent, Posture, SafetyState, Switches, WheelState};

/// Names of the set bits of an inhibit word (from [`rules::RULES`]).
pub fn inhibit_names(bits: u32) -> impl Iterator<Item = &'static str> {
    rules::names(bits, false)
}

/// Names of the set bits of a fault word (from [`rules::RULES`]).
pub fn fault_names(bits: u32) -> impl Iterator<Item = &'static str> {
    rules::names(bits, true)
}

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
    /// What the latch store says ([`store`]): the supervisor's own memory across restarts.
    pub store: StoreView,
}

/// The latch store as the loop finds it (DESIGN.md section 6, "Nothing ever resumes by
/// itself": a restart must not forget what was happening).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StoreView {
    /// The store said the previous supervisor was engaged (armed or stopping) when it ended,
    /// or could not be read: what was in flight is unknown. The loop keeps this until the
    /// latch it causes is persisted.
    pub predecessor_engaged: bool,
    /// The last write of the store failed, or the store cannot be used: a latch would not
    /// outlive a restart.
    pub not_kept: bool,
}

impl StoreView {
    /// As `SafetyStatus::latch_store` bits (`qolo_msg::LATCH_STORE_*`).
    pub fn bits(self) -> u8 {
        (if self.predecessor_engaged {
            qolo_msg::LATCH_STORE_PREDECESSOR_ENGAGED
        } else {
            0
        }) | if self.not_kept {
            qolo_msg::LATCH_STORE_NOT_KEPT
        } else {
            0
        }
    }

    /// From `SafetyStatus::latch_store` bits (a recorded cycle's view, for a replay).
    pub fn from_bits(bits: u8) -> StoreView {
        StoreView {
            predecessor_engaged: bits & qolo_msg::LATCH_STORE_PREDECESSOR_ENGAGED != 0,
            not_kept: bits & qolo_msg::LATCH_STORE_NOT_KEPT != 0,
        }
    }
}

impl Inputs {
    /// Takes the newer samples in. True if one changes a state a rule reads, not only a
    /// value of motion: a flag of the intent, a switch, the bus, a drive's state, fault,
    /// staleness or watchdog. The loop then runs the cycle at once rather than in its next
    /// slot (`qolo_mesh::Pacer`), so no stop waits on pacing.
    pub fn take(
        &mut self,
        intent: Option<Intent>,
        switches: Option<Switches>,
        wheels: Option<WheelState>,
    ) -> bool {
        let mut changed = false;
        if let Some(new) = intent {
            changed |= self.intent.is_none_or(|old| old.flags != new.flags);
            self.intent = Some(new);
        }
        if let Some(new) = switches {
            let state = |s: &Switches| {
                (
                    s.lever_locked,
                    s.standing,
                    s.sitting,
                    s.reset,
                    s.emergency,
                    s.brake_engaged,
                )
            };
            changed |= self.switches.is_none_or(|old| state(&old) != state(&new));
            self.switches = Some(new);
        }
        if let Some(new) = wheels {
            let state = |w: &WheelState| {
                (
                    w.bus_state,
                    w.watchdog_active,
                    w.spoofing,
                    w.wheel.map(|d| (d.drive_state, d.fault, d.stale)),
                )
            };
            changed |= self.wheels.is_none_or(|old| state(&old) != state(&new));
            self.wheels = Some(new);
        }
        changed
    }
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

impl Output {
    /// This output with motion withheld: no speed, drives disabled, brakes engaged, and
    /// [`fault::LATCH_NOT_KEPT`] reported. For the cycle in which the store could not record
    /// that the supervisor engages: nothing may move on a state a restart would forget.
    pub fn withheld(self) -> Output {
        Output {
            v_mps: 0.0,
            omega_radps: 0.0,
            mode: DriveMode::Disabled,
            brake_release: false,
            state: SafetyState::Inhibited,
            inhibit: self.inhibit | inhibit::FAULT_LATCHED,
            active_faults: self.active_faults | fault::LATCH_NOT_KEPT,
            latched_faults: self.latched_faults | fault::LATCH_NOT_KEPT,
            ..self
        }
    }

    /// What the latch store must hold after this cycle.
    pub fn record(&self) -> store::Record {
        store::Record {
            latched: self.latched_faults,
            engaged: matches!(self.state, SafetyState::Armed | SafetyState::Stopping)
                || self.brake_release
                || self.mode != DriveMode::Disabled,
        }
    }

    /// The drive command for this cycle (seq, epoch, stamp and seal are the publisher's).
    pub fn drive_command(&self) -> qolo_msg::DriveCommand {
        qolo_msg::DriveCommand {
            header: qolo_msg::Header {
                origin_ns: self.origin_ns,
                ..qolo_msg::Header::default()
            },
            v_mps: self.v_mps,
            omega_radps: self.omega_radps,
            mode: self.mode as u8,
            brake_release: self.brake_release,
            auth_tag: [0; qolo_msg::AUTH_TAG_LEN],
        }
    }
}

/// The supervisor: its configuration and the engine's state between cycles.
#[derive(Debug, Clone)]
pub struct Supervisor {
    cfg: SafetyConfig,
    state: engine::State,
}

impl Supervisor {
    /// A supervisor in the inhibited state, brakes engaged, nothing latched.
    pub fn new(cfg: SafetyConfig) -> Supervisor {
        Supervisor {
            cfg,
            state: engine::State::default(),
        }
    }

    /// Current state.
    pub fn state(&self) -> SafetyState {
        self.state.prev.state
    }

    /// Faults latched until reset.
    pub fn latched_faults(&self) -> u32 {
        self.state.prev.latched
    }

    /// Takes over what a previous run of the supervisor had latched (a crash or restart must
    /// not clear a fault). Unknown bits are dropped.
    pub fn restore_latched(&mut self, bits: u32) {
        self.state.prev.latched |= bits & rules::mask(true, None);
    }

    /// One cycle at `now_ns`.
    pub fn step(&mut self, inputs: &Inputs, now_ns: u64) -> Output {
        let (next, out) = engine::step(&self.cfg, &self.state, inputs, now_ns);
        self.state = next;
        out
    }
}

#[cfg(test)]
mod rules_tests;
#[cfg(test)]
mod tests;
