//! The recorded run an assertion is judged on: what `qolo up` recorded of the mesh
//! ([`Report`]), when each fault was injected ([`FaultRecord`]), and one assertion's verdict
//! ([`Outcome`]); with the readings of the run several assertions share (speed, rest, the
//! supervisor's status before an instant, the instant an input went stale).

use qolo_config::Config;
use qolo_msg::{DriveCommand, Header, Heartbeat, SafetyStatus, SimTruth, WheelState};
use serde::Serialize;
use std::collections::BTreeMap;

/// A finished recording.
pub struct Report {
    /// Every truth sample.
    pub truth: Vec<SimTruth>,
    /// Every drive command.
    pub drive: Vec<DriveCommand>,
    /// Stamps of every intent.
    pub intent_stamps: Vec<u64>,
    /// Every change of the safety status.
    pub status_changes: Vec<SafetyStatus>,
    /// Newest wheel state.
    pub wheels: Option<WheelState>,
    /// Per wheel state: its stamp and the largest speed commanded to an enabled drive [m/s].
    pub commanded: Vec<(u64, f64)>,
    /// Stamps at which the motor's own watchdog took over.
    pub watchdog_onsets: Vec<u64>,
    /// Newest heartbeat per node.
    pub heartbeats: BTreeMap<String, Heartbeat>,
    /// Every heartbeat's allocation count, with the scenario time it was received at.
    pub allocations: Vec<AllocationSample>,
    /// Rates per topic.
    pub rates: BTreeMap<&'static str, Rate>,
    /// Samples of the judged streams this recording never saw (gaps in their `seq`).
    pub lost: BTreeMap<&'static str, u64>,
}

/// One heartbeat's allocation count.
#[derive(Debug, Clone)]
pub struct AllocationSample {
    /// Node name.
    pub node: String,
    /// Scenario time when it was received [s].
    pub t_s: f64,
    /// The sender's pid (a restart starts counting anew).
    pub pid: u32,
    /// Allocations of the sender since its start, outside iceoryx2.
    pub allocations: u64,
    /// Allocations inside iceoryx2 since its start.
    pub transport: u64,
}

/// Rate of one topic, from its sequence numbers and stamps.
#[derive(Debug, Default, Clone, Copy)]
pub struct Rate {
    first: Option<(u64, u64, u64)>,
    last: Option<(u64, u64, u64)>,
    /// The longest silence between two samples [ns].
    pub max_gap_ns: u64,
}

impl Rate {
    /// Counts one sample of the topic.
    pub fn observe(&mut self, h: &Header) {
        if let Some((_, _, t)) = self.last {
            self.max_gap_ns = self.max_gap_ns.max(h.stamp_ns.saturating_sub(t));
        }
        let v = (h.epoch, h.seq, h.stamp_ns);
        match self.first {
            Some((e, _, _)) if e == h.epoch => {}
            _ => self.first = Some(v), // restarted publisher: measure the new run
        }
        self.last = Some(v);
    }

    /// Messages per second between the first and last sample of the current publisher.
    pub fn hz(&self) -> f64 {
        match (self.first, self.last) {
            (Some((_, s0, t0)), Some((_, s1, t1))) if t1 > t0 => {
                (s1 - s0) as f64 / ((t1 - t0) as f64 * 1e-9)
            }
            _ => 0.0,
        }
    }
}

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

impl Outcome {
    /// The outcome of a check whose comparison gave `ok`: it passed only if `ok` and
    /// something finite was measured (what was not measured never passes).
    pub fn of(
        name: String,
        measured: Option<f64>,
        bound: String,
        unit: &'static str,
        ok: bool,
    ) -> Outcome {
        Outcome {
            name,
            passed: ok && measured.is_some_and(f64::is_finite),
            measured,
            bound,
            unit,
        }
    }
}

/// Below this the wheels are at rest [m/s].
pub const REST_MPS: f64 = 0.02;
/// After coming to rest (below `REST_MPS`), the time the last of the stop takes [ns].
pub const SETTLE_NS: u64 = 100_000_000;

/// Forward speed of the base centre [m/s]: the mean of the wheels.
pub fn base_speed_mps(t: &SimTruth) -> f64 {
    (t.v_left_mps + t.v_right_mps) / 2.0
}

/// The faster wheel's speed [m/s].
pub fn speed(t: &SimTruth) -> f64 {
    t.v_left_mps.abs().max(t.v_right_mps.abs())
}

/// The status names `name` (a fault, active or latched, or an inhibit reason).
pub fn names(s: &SafetyStatus, name: &str) -> bool {
    qolo_msg::names_of(s.active_faults | s.latched_faults, &qolo_msg::fault::NAMES)
        .any(|n| n == name)
        || qolo_msg::names_of(s.inhibit, &qolo_msg::inhibit::NAMES).any(|n| n == name)
}

/// Milliseconds from `from_ns` to `to_ns` (0 if `to_ns` is earlier).
pub fn ms_after(to_ns: u64, from_ns: u64) -> f64 {
    to_ns.saturating_sub(from_ns) as f64 * 1e-6
}

impl Report {
    /// The safety status in force just before `at_ns` (the newest change before it).
    pub fn status_before(&self, at_ns: u64) -> Option<&SafetyStatus> {
        self.status_changes
            .iter()
            .rev()
            .find(|s| s.header.stamp_ns < at_ns)
    }

    /// First truth stamp at or after `from_ns` with both wheels at rest.
    pub fn rest_after(&self, from_ns: u64) -> Option<u64> {
        self.truth
            .iter()
            .find(|t| t.header.stamp_ns >= from_ns && speed(t) <= REST_MPS)
            .map(|t| t.header.stamp_ns)
    }

    /// The instant the supervisor's intent went stale after a fault: the last intent before
    /// it + the stale limit.
    pub fn stale_at(&self, fault_ns: u64, cfg: &Config) -> Option<u64> {
        let last = self
            .intent_stamps
            .iter()
            .copied()
            .filter(|&s| s <= fault_ns)
            .max()?;
        Some(last.saturating_add((cfg.safety.stale_ms * 1e6) as u64))
    }

    /// The first drive command at or after `from_ns` that is not `drive` (a controlled or
    /// quick stop, or disabled).
    pub fn first_stop_command(&self, from_ns: u64) -> Option<&DriveCommand> {
        self.drive.iter().find(|d| {
            d.header.stamp_ns >= from_ns
                && qolo_msg::DriveMode::from_u8(d.mode) != qolo_msg::DriveMode::Drive
        })
    }
}
