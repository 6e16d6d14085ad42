//! The Qolo message contract: every payload that crosses a process boundary, and the one table
//! of service names and QoS settings that every process agrees on.
//!
//! Payloads are `#[repr(C)]`, fixed-size and free of heap types so that iceoryx2 can hand them
//! over in shared memory. Units are in field names. Fault and inhibit flags are named so that
//! `false` (a clear bit) means healthy. No logic lives here beyond naming bits.
#![deny(missing_docs)]

use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Serialize};

#[macro_use]
mod wire_enum;
mod bits;
pub mod json;
mod names;
pub use bits::{fault, inhibit, names_of};
pub use names::*;

/// Number of pressure channels on the torso band (bar order 0..9).
pub const CHANNELS: usize = 10;

/// Length of the tag that seals a control-path message [bytes] (HMAC-SHA256, truncated:
/// `qolo-auth`).
pub const AUTH_TAG_LEN: usize = 16;

/// Common header of every message.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    Eq,
    ZeroCopySend,
    Serialize,
    Deserialize,
    schemars::JsonSchema,
)]
#[repr(C)]
#[type_name("qolo::Header")]
pub struct Header {
    /// +1 per message from this publisher; a jump means lost samples.
    pub seq: u64,
    /// Random per publisher start; a change means the publisher restarted.
    pub epoch: u64,
    /// CLOCK_MONOTONIC [ns] when produced.
    pub stamp_ns: u64,
    /// Stamp [ns] of the torso sample that started this control cycle (0 if none).
    pub origin_ns: u64,
}

/// Calibrated torso band sample, published by `sensors` at the control rate.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    ZeroCopySend,
    Serialize,
    Deserialize,
    schemars::JsonSchema,
)]
#[repr(C)]
#[type_name("qolo::TorsoSample")]
pub struct TorsoSample {
    /// Common header.
    pub header: Header,
    /// Raw signed 24-bit ADC code per channel.
    pub raw_code: [i32; CHANNELS],
    /// Channel voltage [mV] as converted from the raw code.
    pub voltage_mv: [f64; CHANNELS],
    /// Calibrated pressure per channel [mV-equivalent units, >= 0].
    pub pressure: [f64; CHANNELS],
    /// Bit i set: channel i is valid. An invalid channel is never silently replaced by zero.
    pub valid_mask: u16,
    /// Per channel [`ChannelFault`] code (0 = healthy).
    pub channel_fault: [u8; CHANNELS],
    /// ADC status: 0 healthy, otherwise an [`AdcStatus`] code.
    pub adc_status: u8,
    /// The producer's seal over every other field (`qolo-auth`): consumers act only on it.
    pub auth_tag: [u8; AUTH_TAG_LEN],
}

impl json::Recorded for TorsoSample {
    const CODED: &'static [json::Field] = &[
        json::HEADER,
        json::SEAL,
        ("valid_mask", json::Coding::Bits(&json::CHANNEL_NAMES)),
        ("channel_fault", json::Coding::Name(&ChannelFault::NAMES)),
        ("adc_status", json::Coding::Name(&AdcStatus::NAMES)),
    ];
}

wire_enum! {
    /// Why a torso channel is invalid.
    pub enum ChannelFault ("channel fault") {
        /// Healthy.
        None = 0 => "none",
        /// Voltage below the open-circuit level: broken wire or floating input.
        OpenCircuit = 1 => "open_circuit",
        /// Voltage at the supply rail.
        Rail = 2 => "rail",
        /// The same raw code too many times in a row.
        Frozen = 3 => "frozen",
        /// Not a finite number.
        NonFinite = 4 => "non_finite",
        /// No variation over the stuck window while other channels varied: a sensor that no
        /// longer responds (slipped, unplugged behind a pull resistor, or shorted).
        Stuck = 5 => "stuck",
    }
}

wire_enum! {
    /// ADC status codes.
    pub enum AdcStatus ("ADC status") {
        /// Conversions arrive on time.
        Ok = 0 => "ok",
        /// The ADC did not deliver in time (DRDY timeout, or the sim plant is silent).
        Timeout = 1 => "timeout",
        /// The ADC answered with a wrong chip id or a bus error.
        BusError = 2 => "bus_error",
    }
}

/// Debounced digital inputs, published by `sensors` at the control rate.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    Eq,
    ZeroCopySend,
    Serialize,
    Deserialize,
    schemars::JsonSchema,
)]
#[repr(C)]
#[type_name("qolo::Switches")]
pub struct Switches {
    /// Common header.
    pub header: Header,
    /// The exoskeleton lock lever is locked (gas springs blocked).
    pub lever_locked: bool,
    /// The standing end-switch is closed.
    pub standing: bool,
    /// The sitting end-switch is closed.
    pub sitting: bool,
    /// The reset input is pressed.
    pub reset: bool,
    /// The emergency input is active (unsafe when true).
    pub emergency: bool,
    /// The brake feedback line reads engaged.
    pub brake_engaged: bool,
    /// Raw, undebounced lines; bit order as [`SwitchBit`].
    pub raw_bits: u8,
    /// The producer's seal over every other field (`qolo-auth`): consumers act only on it.
    pub auth_tag: [u8; AUTH_TAG_LEN],
}

impl json::Recorded for Switches {
    const CODED: &'static [json::Field] = &[
        json::HEADER,
        json::SEAL,
        ("raw_bits", json::Coding::Bits(&SwitchBit::NAMES)),
    ];
}

wire_enum! {
    /// Bit positions of [`Switches::raw_bits`].
    pub enum SwitchBit ("switch bit") {
        /// Lever locked.
        LeverLocked = 0 => "lever_locked",
        /// Standing end-switch.
        Standing = 1 => "standing",
        /// Sitting end-switch.
        Sitting = 2 => "sitting",
        /// Reset input.
        Reset = 3 => "reset",
        /// Emergency input.
        Emergency = 4 => "emergency",
        /// Brake feedback: engaged.
        BrakeEngaged = 5 => "brake_engaged",
    }
}

wire_enum! {
    /// Bar region of an intent, as decided by the intention mapper.
    #[derive(Serialize)]
    pub enum Region ("region") unknown reads as Neutral {
        /// Below threshold or no matching gesture.
        Neutral = 0 => "neutral",
        /// Centre region: forward.
        Forward = 1 => "forward",
        /// Left curve band: forward and turning.
        CurveLeft = 2 => "curve_left",
        /// Right curve band: forward and turning.
        CurveRight = 3 => "curve_right",
        /// Left outer region: turn on the spot.
        SpinLeft = 4 => "spin_left",
        /// Right outer region: turn on the spot.
        SpinRight = 5 => "spin_right",
        /// Both ends pressed, centre released.
        Backward = 6 => "backward",
    }
}

/// [`Intent::flags`] bit: forward and backward gestures at once; intent forced to zero.
pub const INTENT_AMBIGUOUS: u8 = 1 << 0;
/// [`Intent::flags`] bit: a channel needed by the gesture is invalid; intent forced to zero.
pub const INTENT_INPUT_INVALID: u8 = 1 << 1;

/// Velocity intent from the torso, published by `intent` for every torso sample.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    ZeroCopySend,
    Serialize,
    Deserialize,
    schemars::JsonSchema,
)]
#[repr(C)]
#[type_name("qolo::Intent")]
pub struct Intent {
    /// Common header; `origin_ns` is the torso sample's stamp.
    pub header: Header,
    /// Forward speed intent [m/s].
    pub v_mps: f64,
    /// Yaw rate intent [rad/s], positive counter-clockwise.
    pub omega_radps: f64,
    /// Centre of pressure along the bar [sensor-position units].
    pub cop: f64,
    /// Drive pressure: the largest calibrated pressure.
    pub drive_pressure: f64,
    /// [`Region`] as u8.
    pub region: u8,
    /// `INTENT_*` bits; 0 is healthy.
    pub flags: u8,
    /// The producer's seal over every other field (`qolo-auth`): consumers act only on it.
    pub auth_tag: [u8; AUTH_TAG_LEN],
}

impl json::Recorded for Intent {
    const CODED: &'static [json::Field] = &[
        json::HEADER,
        json::SEAL,
        ("region", json::Coding::Name(&Region::NAMES)),
        ("flags", json::Coding::Bits(&json::INTENT_FLAG_NAMES)),
    ];
}

wire_enum! {
    /// Mode of the gated drive command.
    #[derive(Serialize)]
    pub enum DriveMode ("drive mode") unknown reads as Disabled {
        /// No motion allowed; drives may be disabled.
        Disabled = 0 => "disabled",
        /// Motion allowed, following the user's intent within limits.
        Drive = 1 => "drive",
        /// Decelerating at `a_stop` because a permission was lost.
        ControlledStop = 2 => "controlled_stop",
        /// Decelerating as fast as the drives allow.
        QuickStop = 3 => "quick_stop",
    }
}

/// The gated drive command: the only message allowed to cause motion.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    ZeroCopySend,
    Serialize,
    Deserialize,
    schemars::JsonSchema,
)]
#[repr(C)]
#[type_name("qolo::DriveCommand")]
pub struct DriveCommand {
    /// Common header; `origin_ns` is carried from the intent.
    pub header: Header,
    /// Commanded forward speed [m/s].
    pub v_mps: f64,
    /// Commanded yaw rate [rad/s].
    pub omega_radps: f64,
    /// [`DriveMode`] as u8.
    pub mode: u8,
    /// Brakes released. Brakes engage whenever this is not refreshed.
    pub brake_release: bool,
    /// The supervisor's seal over every other field: the motor acts only on commands whose
    /// tag it can verify with the command key (`qolo-auth`).
    pub auth_tag: [u8; AUTH_TAG_LEN],
}

impl json::Recorded for DriveCommand {
    const CODED: &'static [json::Field] = &[
        json::HEADER,
        json::SEAL,
        ("mode", json::Coding::Name(&DriveMode::NAMES)),
    ];
}

wire_enum! {
    /// Supervisor state as published in [`SafetyStatus::state`].
    #[derive(Serialize)]
    pub enum SafetyState ("safety state") {
        /// Motion not permitted; see the inhibit bits.
        Inhibited = 0 => "inhibited",
        /// Permissions held; waiting for neutral intent held long enough.
        Arming = 1 => "arming",
        /// Driving allowed.
        Armed = 2 => "armed",
        /// A permission was lost while moving: decelerating at `a_stop`.
        Stopping = 3 => "stopping",
    }
}

wire_enum! {
    /// Posture as derived from end-switches and lever (paper stages 1-5).
    #[derive(Serialize)]
    pub enum Posture ("posture") unknown reads as Unknown {
        /// No evidence yet.
        Unknown = 0 => "unknown",
        /// Sitting switch on.
        Seated = 1 => "seated",
        /// Between the switches, coming from seated.
        StandingUp = 2 => "standing_up",
        /// Standing switch on.
        Standing = 3 => "standing",
        /// Between the switches, coming from standing.
        SittingDown = 4 => "sitting_down",
    }
}

/// Supervisor status, published with every drive command.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    Eq,
    ZeroCopySend,
    Serialize,
    Deserialize,
    schemars::JsonSchema,
)]
#[repr(C)]
#[type_name("qolo::SafetyStatus")]
pub struct SafetyStatus {
    /// Common header.
    pub header: Header,
    /// [`SafetyState`] as u8.
    pub state: u8,
    /// [`Posture`] as u8.
    pub posture: u8,
    /// Bits of [`inhibit`] that currently withhold motion.
    pub inhibit: u32,
    /// Bits of [`fault`] whose condition holds now.
    pub active_faults: u32,
    /// Bits of [`fault`] latched until the reset input is pressed with neutral intent.
    pub latched_faults: u32,
    /// The time the cycle was judged at (CLOCK_MONOTONIC [ns]; the header's stamp is taken
    /// after it). With `input_seq`, what a replay needs to judge the cycle again exactly.
    #[serde(default)] // absent from recordings made before it
    pub cycle_ns: u64,
    /// `seq` of the switches, intent and wheel samples the cycle judged (0: none yet).
    #[serde(default)] // absent from recordings made before it
    pub input_seq: [u64; 3],
    /// `epoch` of the same samples (0: none yet): which publisher sent them.
    #[serde(default)] // absent from recordings made before it
    pub input_epoch: [u64; 3],
    /// The latch store as the cycle saw it, bits [`LATCH_STORE_NAMES`]: an input of the
    /// supervisor like the samples above, so a replay judges the cycle the same way.
    #[serde(default)] // absent from recordings made before it
    pub latch_store: u8,
    /// The producer's seal over every other field (`qolo-auth`): consumers act only on it.
    pub auth_tag: [u8; AUTH_TAG_LEN],
}

impl json::Recorded for SafetyStatus {
    const CODED: &'static [json::Field] = &[
        json::HEADER,
        json::SEAL,
        ("state", json::Coding::Name(&SafetyState::NAMES)),
        ("posture", json::Coding::Name(&Posture::NAMES)),
        ("inhibit", json::Coding::Bits(&inhibit::NAMES)),
        ("active_faults", json::Coding::Bits(&fault::NAMES)),
        ("latched_faults", json::Coding::Bits(&fault::NAMES)),
        ("input_epoch", json::Coding::Decimal),
        ("latch_store", json::Coding::Bits(&LATCH_STORE_NAMES)),
    ];
}

/// [`SafetyStatus::latch_store`] bit: the store said the previous supervisor ended engaged
/// (or could not be read).
pub const LATCH_STORE_PREDECESSOR_ENGAGED: u8 = 1 << 0;
/// [`SafetyStatus::latch_store`] bit: the store's last write failed.
pub const LATCH_STORE_NOT_KEPT: u8 = 1 << 1;
/// [`SafetyStatus::latch_store`] bit: this cycle engaged, the store could not record it, and
/// its output was withheld.
pub const LATCH_STORE_WITHHELD: u8 = 1 << 2;
/// Names of the [`SafetyStatus::latch_store`] bits, in bit order.
pub const LATCH_STORE_NAMES: [&str; 3] = ["predecessor_engaged", "not_kept", "withheld"];

/// Per wheel feedback.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    ZeroCopySend,
    Serialize,
    Deserialize,
    schemars::JsonSchema,
)]
#[repr(C)]
#[type_name("qolo::Wheel")]
pub struct Wheel {
    /// Commanded ground speed [m/s].
    pub commanded_mps: f64,
    /// Measured ground speed [m/s].
    pub measured_mps: f64,
    /// Motor current [A] (0 where the drive does not report it).
    pub current_a: f64,
    /// [`DriveState`] as u8.
    pub drive_state: u8,
    /// The drive reports a fault.
    pub fault: bool,
    /// Feedback from this drive is older than the freshness limit.
    pub stale: bool,
    /// Error code of the drive's newest EMCY message (0: none or reset; CiA 301).
    pub emcy_code: u16,
    /// Error register (0x1001) from that EMCY message.
    pub error_register: u8,
}

wire_enum! {
    /// State of one wheel drive as seen by the motor process.
    #[derive(Serialize)]
    pub enum DriveState ("drive state") unknown reads as Unknown {
        /// Nothing heard from the drive yet.
        Unknown = 0 => "unknown",
        /// Powered but not enabled (CiA 402 switch-on disabled, ready, switched on).
        Disabled = 1 => "disabled",
        /// Operation enabled: following the commanded speed.
        Enabled = 2 => "enabled",
        /// Quick stop active.
        QuickStop = 3 => "quick_stop",
        /// Fault or fault reaction active.
        Fault = 4 => "fault",
    }
}

/// A wire code that names no variant of the enum it should decode to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UnknownCode {
    /// What the code should have named (`"bus state"`, `"node state"`).
    pub what: &'static str,
    /// The code as received.
    pub code: u8,
}

impl core::fmt::Display for UnknownCode {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "unknown {} code {}", self.what, self.code)
    }
}

impl std::error::Error for UnknownCode {}

wire_enum! {
    /// State of the wheels' CAN bus as published in [`WheelState::bus_state`]: the CAN
    /// controller's error levels, worst last (the order compares: `>= ErrorPassive` is a fault).
    #[derive(PartialOrd, Ord, Hash, Default, Serialize)]
    pub enum BusState ("bus state") {
        /// Error active: healthy.
        #[default]
        ErrorActive = 0 => "error_active",
        /// Error counters past the warning level.
        ErrorWarning = 1 => "error_warning",
        /// Error passive: the controller may no longer flag errors; frames may be lost.
        ErrorPassive = 2 => "error_passive",
        /// Bus off, or the interface is down: nothing is sent.
        BusOff = 3 => "bus_off",
    }
}

/// Index of the left wheel in [`WheelState::wheel`].
pub const LEFT: usize = 0;
/// Index of the right wheel in [`WheelState::wheel`].
pub const RIGHT: usize = 1;

/// Wheel and bus state, published by `motor` every cycle.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    ZeroCopySend,
    Serialize,
    Deserialize,
    schemars::JsonSchema,
)]
#[repr(C)]
#[type_name("qolo::WheelState")]
pub struct WheelState {
    /// Common header; `origin_ns` is carried from the drive command.
    pub header: Header,
    /// Left then right wheel.
    pub wheel: [Wheel; 2],
    /// Base forward speed from the measured wheel speeds [m/s].
    pub measured_v_mps: f64,
    /// Base yaw rate from the measured wheel speeds [rad/s].
    pub measured_omega_radps: f64,
    /// [`BusState`] as u8: 0 error-active (healthy), 1 error-warning, 2 error-passive, 3
    /// bus-off or interface down. After 2 or worse it stays reported until motion is off, even
    /// if the bus recovers.
    pub bus_state: u8,
    /// The motor's own command watchdog is ramping or holding the wheels at zero.
    pub watchdog_active: bool,
    /// Frames we failed to send.
    pub tx_errors: u32,
    /// Frames received with an unknown id or wrong length.
    pub rx_rejected: u32,
    /// Error frames received from the CAN controller.
    pub bus_errors: u32,
    /// Frames received that carried one of our own transmit ids.
    pub spoofed: u32,
    /// Such a frame arrived within the last second: somebody else speaks as us.
    pub spoofing: bool,
    /// Drive commands refused since start: not sealed by the supervisor, edited, or played
    /// back. None of them moved a wheel.
    pub refused_commands: u32,
    /// The producer's seal over every other field (`qolo-auth`): consumers act only on it.
    pub auth_tag: [u8; AUTH_TAG_LEN],
}

impl json::Recorded for WheelState {
    const CODED: &'static [json::Field] = &[
        json::HEADER,
        json::SEAL,
        ("wheel.drive_state", json::Coding::Name(&DriveState::NAMES)),
        ("bus_state", json::Coding::Name(&json::BUS_STATE_NAMES)),
    ];
}

impl WheelState {
    /// The bus state; `None` for a code no state has.
    pub fn bus(&self) -> Option<BusState> {
        BusState::from_u8(self.bus_state)
    }
}

/// Maximum length of a node name in a heartbeat.
pub const NODE_NAME_LEN: usize = 16;

/// Liveness and loop statistics of one process, at 10 Hz.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    Eq,
    ZeroCopySend,
    Serialize,
    Deserialize,
    schemars::JsonSchema,
)]
#[repr(C)]
#[type_name("qolo::Heartbeat")]
pub struct Heartbeat {
    /// Common header.
    pub header: Header,
    /// Node name, NUL padded.
    pub node: [u8; NODE_NAME_LEN],
    /// Process id.
    pub pid: u32,
    /// [`NodeState`] as u8: 0 starting, 1 running, 2 degraded, 3 stopping.
    pub state: u8,
    /// Build id: the crate version, NUL padded.
    pub build: [u8; 16],
    /// Control cycles since start.
    pub cycles: u64,
    /// Cycles that started later than one period after their deadline.
    pub deadline_misses: u64,
    /// Mean work time per cycle over the last heartbeat window [ns].
    pub cycle_mean_ns: u64,
    /// Longest work time per cycle over the last heartbeat window [ns].
    pub cycle_max_ns: u64,
    /// Torso-sample-to-output latency since start, 50th percentile [ns] (0 if not measured).
    pub latency_p50_ns: u64,
    /// Same, 99th percentile [ns].
    pub latency_p99_ns: u64,
    /// Same, maximum [ns].
    pub latency_max_ns: u64,
    /// Cycles whose latency was measured.
    pub latency_count: u64,
    /// Heap allocations by this process since start (0 where they are not counted): the
    /// control loops make none in steady state.
    pub allocations: u64,
    /// Heap allocations inside iceoryx2 since start (one per loaned sample in 0.10).
    pub transport_allocations: u64,
    /// Samples this process's subscribers never saw since start (gaps in `seq`; the logger
    /// counts them, others report 0).
    #[serde(default)] // absent from recordings made before it
    pub lost_samples: u64,
}

impl json::Recorded for Heartbeat {
    const CODED: &'static [json::Field] = &[
        json::HEADER,
        ("node", json::Coding::Text(NODE_NAME_LEN)),
        ("build", json::Coding::Text(16)),
        ("state", json::Coding::Name(&json::NODE_STATE_NAMES)),
    ];
}

wire_enum! {
    /// A node's own state as published in [`Heartbeat::state`].
    #[derive(Hash, Default, Serialize)]
    pub enum NodeState ("node state") {
        /// Up, but not yet doing its job (the motor: its drives have not answered yet).
        #[default]
        Starting = 0 => "starting",
        /// Doing its job.
        Running = 1 => "running",
        /// Running on with a problem it reports itself (an ADC that does not deliver, a logger
        /// that cannot write).
        Degraded = 2 => "degraded",
        /// Leaving: its loop ended and its safe exit runs.
        Stopping = 3 => "stopping",
    }
}

impl NodeState {
    /// `Running`, or `Degraded` when `healthy` is false.
    pub const fn running_if(healthy: bool) -> NodeState {
        if healthy {
            NodeState::Running
        } else {
            NodeState::Degraded
        }
    }
}

impl Heartbeat {
    /// The node's own state; `None` for a code no state has.
    pub fn node_state(&self) -> Option<NodeState> {
        NodeState::from_u8(self.state)
    }

    /// The node name as text.
    pub fn node_name(&self) -> &str {
        let end = self
            .node
            .iter()
            .position(|&b| b == 0)
            .unwrap_or(NODE_NAME_LEN);
        core::str::from_utf8(self.node.get(..end).unwrap_or(&[])).unwrap_or("?")
    }
}

/// Copies `text` into a NUL padded fixed-size field, truncating if needed.
pub fn fixed_str<const N: usize>(text: &str) -> [u8; N] {
    let mut out = [0u8; N];
    for (dst, src) in out.iter_mut().zip(text.bytes()) {
        *dst = src;
    }
    out
}

wire_enum! {
    /// The posture `qolo calibrate` asks the user to take ([`CalibrationPrompt::posture`]).
    #[derive(Serialize)]
    pub enum CalibrationPosture ("calibration posture") unknown reads as None {
        /// No prompt: calibration done, aborted, or not running.
        None = 0 => "none",
        /// Standing (or seated) relaxed, not leaning into the band.
        Relaxed = 1 => "relaxed",
        /// Leaning forward into the band as to drive.
        Forward = 2 => "forward",
        /// Leaning left as to curve left.
        Left = 3 => "left",
        /// Leaning right as to curve right.
        Right = 4 => "right",
        /// Pressing both ends of the band, centre released (the backward gesture).
        BothEnds = 5 => "both_ends",
    }
}

/// What `qolo calibrate` asks the user to do, published every ~20 ms while it guides and
/// collects a posture, and `none` once done or aborted. Read by the sim, whose user then takes
/// that posture on the band; a prompt that stops arriving counts as none.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    Eq,
    ZeroCopySend,
    Serialize,
    Deserialize,
    schemars::JsonSchema,
)]
#[repr(C)]
#[type_name("qolo::CalibrationPrompt")]
pub struct CalibrationPrompt {
    /// Common header.
    pub header: Header,
    /// [`CalibrationPosture`] as u8.
    pub posture: u8,
}

impl json::Recorded for CalibrationPrompt {
    const CODED: &'static [json::Field] = &[
        json::HEADER,
        ("posture", json::Coding::Name(&CalibrationPosture::NAMES)),
    ];
}

// ---- The sim's side of the hardware boundary (`qolo/sim/...`). Only sim backends read these.

/// What the ADC inputs see: channel voltages from the plant.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    ZeroCopySend,
    Serialize,
    Deserialize,
    schemars::JsonSchema,
)]
#[repr(C)]
#[type_name("qolo::sim::AdcInputs")]
pub struct SimAdc {
    /// Common header.
    pub header: Header,
    /// Voltage at each channel input [mV].
    pub channel_mv: [f64; CHANNELS],
}

/// What the GPIO inputs see: digital lines from the plant, electrical truth before debounce.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    Eq,
    ZeroCopySend,
    Serialize,
    Deserialize,
    schemars::JsonSchema,
)]
#[repr(C)]
#[type_name("qolo::sim::GpioLines")]
pub struct SimGpio {
    /// Common header.
    pub header: Header,
    /// Lever locked.
    pub lever_locked: bool,
    /// Standing end-switch closed.
    pub standing: bool,
    /// Sitting end-switch closed.
    pub sitting: bool,
    /// Reset pressed.
    pub reset: bool,
    /// Emergency active.
    pub emergency: bool,
    /// Brake feedback line: engaged.
    pub brake_engaged: bool,
}

/// The brake-release output line as driven by the supervisor.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    Eq,
    ZeroCopySend,
    Serialize,
    Deserialize,
    schemars::JsonSchema,
)]
#[repr(C)]
#[type_name("qolo::sim::BrakeLine")]
pub struct SimBrake {
    /// Common header.
    pub header: Header,
    /// Release requested this cycle.
    pub release: bool,
    /// The supervisor's seal (as [`DriveCommand::auth_tag`]): the line releases only for it.
    pub auth_tag: [u8; AUTH_TAG_LEN],
}

/// One classic CAN frame on the sim bus.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    Eq,
    ZeroCopySend,
    Serialize,
    Deserialize,
    schemars::JsonSchema,
)]
#[repr(C)]
#[type_name("qolo::sim::CanFrame")]
pub struct SimCanFrame {
    /// Common header.
    pub header: Header,
    /// 11- or 29-bit identifier.
    pub id: u32,
    /// 29-bit identifier.
    pub extended: bool,
    /// Data length 0..=8.
    pub len: u8,
    /// Payload; bytes past `len` are zero.
    pub data: [u8; 8],
}

/// Ground truth of the plant, one per plant step.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    ZeroCopySend,
    Serialize,
    Deserialize,
    schemars::JsonSchema,
)]
#[repr(C)]
#[type_name("qolo::sim::Truth")]
pub struct SimTruth {
    /// Common header.
    pub header: Header,
    /// Scenario time [s]; negative before the mesh was ready.
    pub t_s: f64,
    /// Left wheel ground speed [m/s].
    pub v_left_mps: f64,
    /// Right wheel ground speed [m/s].
    pub v_right_mps: f64,
    /// Base position x [m].
    pub x_m: f64,
    /// Base position y [m].
    pub y_m: f64,
    /// Base heading [rad], counter-clockwise from x.
    pub theta_rad: f64,
    /// Distance travelled by the base centre since start [m].
    pub odometer_m: f64,
    /// [`Posture`] as u8.
    pub posture: u8,
    /// Lever locked.
    pub lever_locked: bool,
    /// Brakes engaged.
    pub brake_engaged: bool,
    /// The user is on the device.
    pub user_present: bool,
    /// The scenario's user script has finished.
    pub script_done: bool,
    /// Bit i set: the sim has injected the scenario's fault i (plant faults only).
    pub injected: u32,
    /// Exoskeleton knee angle q2 [rad]: 0 thigh horizontal (seated), pi/2 vertical (standing).
    pub knee_rad: f64,
    /// Exoskeleton hip angle q3 [rad]: 0 trunk normal to the thigh, positive forward flexion.
    pub hip_rad: f64,
    /// The user's trunk pitch from vertical, forward positive [rad]: the hip-shoulder line.
    pub trunk_pitch_rad: f64,
    /// Total force of the torso on the band [N].
    pub band_force_n: f64,
    /// Forward acceleration of the base [m/s^2].
    pub accel_mps2: f64,
}

impl json::Recorded for SimTruth {
    const CODED: &'static [json::Field] = &[
        json::HEADER,
        ("posture", json::Coding::Name(&Posture::NAMES)),
    ];
}
