//! The Qolo configuration: one file, one section per process, every key typed, documented and
//! validated. Parsing and validation are pure: [`Config::parse_toml`] takes the text, and the
//! caller (the mesh runtime) reads the file and turns errors into lines and exit status 2.
//!
//! Every key is described once, in a `section!` declaration: its type, default, unit, range
//! and doc. The structs and their `Default`s, the range checks, the per-key parser and the
//! shipped `deploy/config/qolo.toml` ([`Config::default_toml`], regenerated with
//! `cargo run -p qolo-config --example gen-config > deploy/config/qolo.toml`) all come from it.
#![forbid(unsafe_code)]
#![deny(missing_docs)]

pub mod clip;
#[macro_use]
mod keys;

pub use keys::Key;
use keys::Section;
use serde::{Deserialize, Serialize};
use std::fmt;

/// Number of torso channels (bar order 0..9): the message contract's.
pub use qolo_msg::CHANNELS;

/// A configuration error: which key, and which rule it broke; where the file says it, when
/// the error comes from a file.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigError {
    /// Dotted key, e.g. `intent.v_back_mps` (empty for a whole-file error).
    pub key: String,
    /// What is wrong, phrased so that the user knows what to change.
    pub rule: String,
    /// The key's value: as the file writes it, or the value in force (a default).
    pub value: Option<String>,
    /// Line and column (1-based) in the file, when the key (or the error) is in it.
    pub at: Option<(usize, usize)>,
}

impl fmt::Display for ConfigError {
    /// `line:col: key = value: rule` (the position and value when known), on one line, with
    /// at most [`clip::MAX_CHARS`] characters of the key, the value and what the rule quotes
    /// (the fields hold them whole).
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if let Some((line, col)) = self.at {
            write!(f, "{line}:{col}: ")?;
        }
        let rule = clip::bound_message(&self.rule);
        if self.key.is_empty() {
            return write!(f, "{rule}");
        }
        write!(f, "{}", clip::clip(&self.key.escape_debug().to_string()))?;
        if let Some(v) = &self.value {
            write!(f, " = {}", clip::clip(v))?;
        }
        write!(f, ": {rule}")
    }
}

impl std::error::Error for ConfigError {}

impl ConfigError {
    /// `file:line:col: key = value: rule`, or `file: key = value: rule` for a key the file
    /// does not name (a default that breaks a rule with a key the file sets).
    pub fn in_file(&self, file: &str) -> String {
        match self.at {
            Some(_) => format!("{file}:{self}"),
            None => format!("{file}: {self}"),
        }
    }
}

/// Every error of a file, one line each, the file named on every line (see
/// [`ConfigError::in_file`]).
pub fn report(file: &str, errors: &[ConfigError]) -> String {
    errors
        .iter()
        .map(|e| e.in_file(file))
        .collect::<Vec<_>>()
        .join("\n")
}

/// The whole file.
#[derive(Debug, Clone, PartialEq, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Rates shared by every process.
    pub mesh: MeshConfig,
    /// Sensor acquisition.
    pub sensors: SensorsConfig,
    /// Zero offset and gain per torso channel.
    pub calibration: CalibrationConfig,
    /// Intention mapping.
    pub intent: IntentConfig,
    /// Safety supervisor.
    pub safety: SafetyConfig,
    /// Motor driver.
    pub motor: MotorConfig,
    /// Simulated plant.
    pub sim: SimConfig,
    /// MCAP logger.
    pub logger: LoggerConfig,
    /// Scheduling of the control chain, for processes started with `--realtime`.
    pub realtime: RealtimeConfig,
}

impl Section for Config {
    fn doc(&self) -> &'static str {
        ""
    }
    fn own_keys(&self, _prefix: &str, _out: &mut Vec<Key>) {}
    fn subs(&self) -> Vec<(&'static str, &dyn Section)> {
        vec![
            ("mesh", &self.mesh as &dyn Section),
            ("sensors", &self.sensors),
            ("calibration", &self.calibration),
            ("intent", &self.intent),
            ("safety", &self.safety),
            ("motor", &self.motor),
            ("sim", &self.sim),
            ("logger", &self.logger),
            ("realtime", &self.realtime),
        ]
    }
    fn sub_mut(&mut self, name: &str) -> Option<&mut dyn Section> {
        let s: &mut dyn Section = match name {
            "mesh" => &mut self.mesh,
            "sensors" => &mut self.sensors,
            "calibration" => &mut self.calibration,
            "intent" => &mut self.intent,
            "safety" => &mut self.safety,
            "motor" => &mut self.motor,
            "sim" => &mut self.sim,
            "logger" => &mut self.logger,
            "realtime" => &mut self.realtime,
            _ => return None,
        };
        Some(s)
    }
    fn set(&mut self, _name: &str, _text: &str) -> Option<Result<(), String>> {
        None
    }
}

/// The head of the generated `deploy/config/qolo.toml`.
const TOML_HEADER: &str = "\
# Qolo device configuration. One file, read by every process (each uses its own section).
# Every key is optional: a missing key takes the value shown here (the built-in default).
# Validation: a missing file, a syntax error, an unknown key, a NaN or out-of-range value, or an
# inconsistent pair stops every process naming the file, line and column, the key and the rule,
# every error of the file at once (exit status 2). `qolo check-config --config FILE` checks a
# file without starting anything.
# Install on the device as /etc/qolo/qolo.toml (deploy/). On shared VMs see vm.toml.
#
# GENERATED from the description of every key (shared/config/src/lib.rs, `section!`): edit
# that, then `cargo run -p qolo-config --example gen-config > deploy/config/qolo.toml`.
# Beside each key: [unit], allowed range.
";

impl Config {
    /// The description of every key, in file order, each with its default.
    pub fn description() -> Vec<Key> {
        Config::default().keys()
    }

    /// Every key with its value in this config.
    pub fn keys(&self) -> Vec<Key> {
        let mut out = Vec::new();
        keys::keys_of(self, "", &mut out);
        out
    }

    /// The shipped device file: every key at its default, with its doc, unit and range.
    pub fn default_toml() -> String {
        let mut out = TOML_HEADER.to_string();
        keys::write_toml(&Config::default(), "", &mut out);
        out
    }
}

section! {
    /// `[realtime]`: what a process started with `--realtime` (the device's units, and
    /// `qolo up --realtime`) asks of the kernel. One that is refused (no LimitRTPRIO /
    /// CAP_SYS_NICE, no LimitMEMLOCK) says so once, then exits if `required`, else runs on.
    pub struct RealtimeConfig {
        /// A process that is refused any of it exits instead of running on (the device: the
        /// brake keep-alive's margin assumes the chain runs real-time). False for laptops and VMs.
        required: bool = true;
        /// Lock all memory (mlockall): no page fault in the loops.
        lock_memory: bool = true;
        /// CPUs of the control chain (sensors, intent, safety, motor; keep the rest off them:
        /// deploy/README.md); empty: any CPU.
        cpus: Vec<usize> = vec![2, 3], range [0.0, 1023.0];
        /// SCHED_FIFO priority of sensors (the chain rises downstream, so a sample on its way
        /// out is never preempted by the acquisition of the next one).
        sensors_priority: i32 = 70, range [1.0, 99.0];
        /// SCHED_FIFO priority of intent.
        intent_priority: i32 = 71, range [1.0, 99.0];
        /// SCHED_FIFO priority of safety.
        safety_priority: i32 = 72, range [1.0, 99.0];
        /// SCHED_FIFO priority of motor (the wheel bus keeps the tightest deadline).
        motor_priority: i32 = 73, range [1.0, 99.0];
    }
}

impl RealtimeConfig {
    /// The SCHED_FIFO priority of process `node`, if it is part of the control chain.
    pub fn priority_of(&self, node: &str) -> Option<i32> {
        match node {
            "sensors" => Some(self.sensors_priority),
            "intent" => Some(self.intent_priority),
            "safety" => Some(self.safety_priority),
            "motor" => Some(self.motor_priority),
            _ => None,
        }
    }
}

section! {
    /// `[mesh]`: rates shared by every process.
    pub struct MeshConfig {
        /// Control rate: sensors sample, and every stage runs, at this rate.
        rate_hz: f64 = 400.0, unit "Hz", range [50.0, 1000.0];
        /// Heartbeat rate on qolo/health/heartbeat.
        heartbeat_hz: f64 = 10.0, unit "Hz", range [1.0, 50.0];
        /// How long a process waits for its services to be there at start; then it exits
        /// non-zero, naming the service (the instance's owner is not running).
        open_timeout_s: f64 = 3.0, unit "s", range [0.1, 60.0];
        /// Under systemd, a service kicks its watchdog for a heartbeat window only while at
        /// most this share of the window's cycles were late: a loop that runs but is
        /// chronically late is restarted like a hung one (1.0: only a hung loop is).
        watchdog_late_share: f64 = 0.1, unit "", range [0.0, 1.0];
        /// A woken consumer looks for its input this long before it sleeps on the topic's
        /// wake-up word: on an isolated core it may save the wake-up's latency, anywhere else
        /// it burns the core's time (0: sleeps at once; BENCHMARKS.md has what it measured).
        wake_spin_us: f64 = 0.0, unit "us", range [0.0, 1000.0];
    }
}

impl MeshConfig {
    /// Control period [ns].
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.rate_hz) as u64
    }
}

/// Which hardware a process talks to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Backend {
    /// The simulated plant over `qolo/sim/`.
    Sim,
    /// The real hardware.
    Hardware,
}

section! {
    /// `[sensors]`: acquisition of the torso band and the switches.
    pub struct SensorsConfig {
        /// "sim" (the plant over qolo/sim/) or "hardware" (ADS1256 + GPIO).
        backend: Backend = Backend::Sim;
        /// A switch changes after reading the same this long.
        debounce_ms: f64 = 10.0, unit "ms", range [0.0, 100.0];
        /// Below this voltage a channel reads as open circuit / floating.
        open_circuit_below_mv: f64 = 20.0, unit "mV", range [0.0, 1000.0];
        /// At or above this voltage a channel reads as at the rail.
        rail_above_mv: f64 = 4950.0, unit "mV", range [1000.0, 5000.0];
        /// The same raw code this many samples in a row marks a channel frozen.
        frozen_after_samples: u32 = 40, unit "samples", range [2.0, 1e9];
        /// No conversion for this long marks every channel invalid (ADC timeout).
        adc_timeout_ms: f64 = 10.0, unit "ms", range [1.0, 100.0];
        /// A channel whose code spans at most this over `stuck_window_samples` while at least
        /// `stuck_others_moving` other channels span more is stuck (invalid).
        stuck_band_mv: f64 = 0.5, unit "mV", range [0.0, 100.0];
        /// Samples in the stuck-sensor window (400: 1 s).
        stuck_window_samples: u32 = 400, unit "samples", range [10.0, 1e9];
        /// How many other channels must move for a still one to count as stuck.
        stuck_others_moving: u32 = 3, unit "channels", range [1.0, 9.0];
    }
    sections {
        /// `[sensors.adc]`: the ADS1256 chips (hardware backend).
        adc: AdcConfig,
        /// `[sensors.gpio]`: the digital input lines (hardware backend).
        gpio: GpioConfig,
    }
}

section! {
    /// `[sensors.adc]`, hardware backend: two Waveshare High-Precision AD/DA boards (ADS1256)
    /// on one SPI bus, each with its own chip select and DRDY line. The boards' chip selects
    /// are GPIO lines, so both chips open the same spidev bus; see deploy/README.md for
    /// enabling SPI on the UP-Squared and finding the gpiochip and offsets.
    pub struct AdcConfig {
        /// spidev device per chip, in chip order (1 or 2 chips; the same bus twice when the
        /// chip selects are GPIO lines).
        spi_devices: Vec<String> = vec!["/dev/spidev2.0".into(), "/dev/spidev2.0".into()];
        /// SPI clock, mode 1; the ADS1256 takes at most about 1.92 MHz (CLKIN / 4).
        spi_hz: u32 = 1_920_000, unit "Hz", range [10000.0, 1920000.0];
        /// GPIO character device of the lines below (the header's lines, UP pinctrl).
        gpiochip: String = "/dev/gpiochip4".into();
        /// Chip-select line per chip (board 1: BCM 22; board 2 rewired).
        cs_lines: Vec<u32> = vec![22, 27];
        /// DRDY line per chip (board 1: BCM 17; board 2 rewired).
        drdy_lines: Vec<u32> = vec![17, 26];
        /// Reset line shared by the boards (BCM 18), pulsed low at start.
        reset_line: u32 = 18;
        /// DRATE code: 240 = 0xF0 = 30 kSPS (the mux settling sets the sweep rate).
        drate: u8 = 0xF0;
        /// PGA code, gain 2^pga: 0 = +-5 V with the 2.5 V reference.
        pga: u8 = 0, range [0.0, 6.0];
        /// Input buffer on (raises input impedance, limits the range to AVDD - 2 V).
        buffer: bool = false;
        /// Self-calibration on every change of rate, gain or buffer.
        auto_calibration: bool = true;
        /// (chip, AIN) of each bar channel 0..9: each chip cycles its inputs in this order.
        channel_map: [[u8; 2]; CHANNELS] = [
            [0, 0],
            [0, 1],
            [0, 2],
            [0, 3],
            [0, 4],
            [1, 0],
            [1, 1],
            [1, 2],
            [1, 3],
            [1, 4],
        ];
    }
}

/// The ADS1256's data rate codes, 30 kSPS (0xF0) down to 2.5 SPS (0x03).
pub const ADS1256_DRATES: [u8; 16] = [
    0xF0, 0xE0, 0xD0, 0xC0, 0xB0, 0xA1, 0x92, 0x82, 0x72, 0x63, 0x53, 0x43, 0x33, 0x23, 0x13, 0x03,
];

impl AdcConfig {
    /// Chips in use.
    pub fn chips(&self) -> usize {
        self.spi_devices.len()
    }
}

section! {
    /// `[sensors.gpio]`, hardware backend: the switch lines, in the order lever locked,
    /// standing, sitting, reset, emergency, brake engaged. Wire every input so that a broken
    /// wire reads as its unsafe state: switches close to ground against a pull-up (active low:
    /// open wire = not locked, not standing); the emergency loop is normally closed to ground
    /// (open = pressed or broken = emergency).
    pub struct GpioConfig {
        /// GPIO character device.
        gpiochip: String = "/dev/gpiochip4".into();
        /// Line offset per input.
        lines: [u32; 6] = [5, 6, 13, 19, 20, 21];
        /// The input is active (closed, pressed) when its line is low.
        active_low: [bool; 6] = [true, true, true, true, false, true];
    }
}

section! {
    /// `[calibration]`: pressure_i = max(0, gain_i * (voltage_i - zero_mv_i)), bar order 0..9.
    /// The defaults are the original device's values (reference/qolo-lasa-2019.md);
    /// `qolo calibrate` writes per-user values to `file`.
    pub struct CalibrationConfig {
        /// Channel voltage at rest, per channel in bar order.
        zero_mv: [f64; CHANNELS] = [
            433.0, 1227.0, 803.0, 314.0, 906.0, 930.0, 1047.0, 195.0, 237.0, 159.0,
        ], unit "mV", range [0.0, 5000.0];
        /// Gain per channel; 0 takes a channel out of the mapping (the outer two).
        gain: [f64; CHANNELS] = [0.0, 1.03, 1.07, 1.0, 1.0, 1.0, 1.0, 1.2, 1.35, 0.0],
            range [0.0, 100.0];
        /// Per-user calibration written by `qolo calibrate`. When the file exists its zero
        /// offsets, gains and intent bounds replace the ones here; when it does not, these
        /// hold. A file that does not parse or breaks a rule stops every process with its name.
        file: String = "/var/lib/qolo/calibration.toml".into();
    }
}

/// What `qolo calibrate` writes: one user's zero offsets, gains and region bounds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UserCalibration {
    /// Channel voltage relaxed [mV], bar order.
    pub zero_mv: [f64; CHANNELS],
    /// Gain per channel (0: out of the mapping).
    pub gain: [f64; CHANNELS],
    /// `intent.bounds` for this user: left outer, left inner, right inner, right outer.
    pub bounds: [f64; 4],
}

impl Config {
    /// This config with a user calibration file's values in place, validated together.
    pub fn with_user_calibration(mut self, text: &str) -> Result<Config, ConfigError> {
        let u: UserCalibration = toml::from_str(text).map_err(|e| ConfigError {
            key: String::new(),
            rule: one_line(&e),
            value: None,
            at: e.span().map(|r| keys::line_col(text, r.start)),
        })?;
        self.calibration.zero_mv = u.zero_mv;
        self.calibration.gain = u.gain;
        self.intent.bounds = u.bounds;
        self.validate()?;
        Ok(self)
    }
}

impl CalibrationConfig {
    /// Calibrated pressure of channel `i` at voltage `mv`; NaN in gives NaN out.
    pub fn pressure(&self, i: usize, mv: f64) -> f64 {
        let (Some(z), Some(k)) = (self.zero_mv.get(i), self.gain.get(i)) else {
            return f64::NAN;
        };
        let x = k * (mv - z);
        if x.is_nan() {
            f64::NAN
        } else {
            x.max(0.0)
        }
    }
}

/// Intent profile.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Profile {
    /// The original Qolo controller, constants fixed (reference/qolo-lasa-2019.md).
    #[serde(rename = "lasa-2019")]
    Lasa2019,
    /// Same regions, with hysteresis, ramp, low-pass and NaN-proof maths.
    #[serde(rename = "smooth")]
    Smooth,
}

section! {
    /// `[intent]`: the intention mapping. The keys after `profile` tune "smooth"; "lasa-2019"
    /// uses only `profile` and the original's fixed constants. Its speed limits must be within
    /// the supervisor's ([safety]).
    pub struct IntentConfig {
        /// "smooth" or "lasa-2019" (the original controller, fixed constants).
        profile: Profile = Profile::Smooth;
        /// Sensor positions along the bar, per channel, strictly increasing.
        positions: [f64; CHANNELS] = [
            -3.125, -2.5, -1.875, -1.25, -0.625, 0.625, 1.25, 1.875, 2.5, 3.125,
        ], unit "sensor-position units", range [-100.0, 100.0];
        /// Drive pressure at which a gesture activates.
        threshold_on: f64 = 700.0, range [1.0, 1e6];
        /// Drive pressure below which an active gesture releases (hysteresis; < threshold_on).
        threshold_off: f64 = 550.0, range [0.0, 1e6];
        /// Drive pressure at which the speed reaches its maximum (> threshold_on).
        pressure_full: f64 = 2500.0, range [1.0, 1e6];
        /// Centre sensors below this pressure count as released for the backward gesture.
        backward_release: f64 = 300.0, range [0.0, 1e6];
        /// Region bounds along the bar: left outer < left inner < 0 < right inner < right outer.
        bounds: [f64; 4] = [-1.5, -0.7, 0.7, 1.5], unit "sensor-position units",
            range [-100.0, 100.0];
        /// Top forward speed (<= safety.v_max_mps).
        v_max_mps: f64 = 0.8, unit "m/s", range [0.0, 2.0];
        /// Top backward speed, positive (<= v_max_mps, <= safety.v_back_mps).
        v_back_mps: f64 = 0.3, unit "m/s", range [0.0, 2.0];
        /// Top yaw rate (<= safety.omega_max_radps).
        omega_max_radps: f64 = 1.0, unit "rad/s", range [0.0, 5.0];
        /// Low-pass cut-off on the output (below half of mesh.rate_hz).
        cutoff_hz: f64 = 4.0, unit "Hz", range [0.1, 100.0];
        /// Pressure a relaxed upper body adds on the band per m/s^2 the base slows down, in
        /// calibrated units (`smooth` only; 0: off). The smooth profile takes it off every
        /// channel while the base, following the intent through `safety.a_max_mps2`, slows
        /// down: braking pressure is not a lean, and must not drive the base on.
        brake_pressure_per_mps2: f64 = 170.0, unit "per m/s^2", range [0.0, 5000.0];
    }
}

section! {
    /// `[safety]`: the safety supervisor.
    pub struct SafetyConfig {
        /// Deceleration of a controlled stop.
        a_stop_mps2: f64 = 1.0, unit "m/s^2", range [0.1, 1.5];
        /// Yaw deceleration of a controlled stop.
        alpha_stop_radps2: f64 = 2.0, unit "rad/s^2", range [0.1, 10.0];
        /// Acceleration limit while driving.
        a_max_mps2: f64 = 0.8, unit "m/s^2", range [0.05, 3.0];
        /// Yaw acceleration limit while driving.
        alpha_max_radps2: f64 = 2.0, unit "rad/s^2", range [0.05, 10.0];
        /// Forward speed limit.
        v_max_mps: f64 = 1.0, unit "m/s", range [0.0, 2.0];
        /// Backward speed limit, positive (<= v_max_mps).
        v_back_mps: f64 = 0.4, unit "m/s", range [0.0, 2.0];
        /// Yaw rate limit.
        omega_max_radps: f64 = 1.2, unit "rad/s", range [0.0, 5.0];
        /// Neutral intent must be held this long before arming.
        neutral_hold_s: f64 = 0.5, unit "s", range [0.1, 10.0];
        /// Intent below this speed counts as neutral.
        neutral_v_mps: f64 = 0.02, unit "m/s", range [0.0, 0.2];
        /// Intent below this yaw rate counts as neutral.
        neutral_omega_radps: f64 = 0.05, unit "rad/s", range [0.0, 0.5];
        /// Any input older than this is missing: controlled stop (at least two control periods).
        stale_ms: f64 = 10.0, unit "ms", range [1.0, 100.0];
        /// Deceleration of a quick stop (emergency input): the most a standing user is asked
        /// to bear, at least `a_stop_mps2`.
        quick_stop_mps2: f64 = 1.5, unit "m/s^2", range [0.1, 1.5];
        /// Neither end-switch closed for longer than this is a fault. The study's transitions
        /// take 7.13 +/- 2.7 s up and 6.7 +/- 1.9 s down, the 5 s this was would fault four of
        /// five; of the plant's 200 drawn users the slowest completed rise took 25.6 s (a user
        /// near the heavy edge of the springs; qolo sweep), so 30 s faults none of them and
        /// still catches a jammed or stalled exoskeleton, in which posture the device cannot
        /// move anyway.
        max_transition_s: f64 = 30.0, unit "s", range [0.5, 60.0];
        /// Brake feedback may disagree with the commanded brake this long (engage time plus
        /// debounce) before it is a fault.
        brake_mismatch_ms: f64 = 100.0, unit "ms", range [10.0, 5000.0];
        /// Commanded and measured speed of a wheel may differ by this much...
        wheel_divergence_mps: f64 = 0.2, unit "m/s", range [0.01, 2.0];
        /// ...for this long before it is a fault.
        wheel_divergence_ms: f64 = 300.0, unit "ms", range [10.0, 5000.0];
        /// Drive pressure at or above this means the user touches the torso band; 0 turns the
        /// presence check off.
        contact_pressure: f64 = 50.0, range [0.0, 10000.0];
        /// No torso contact for this long while standing: the user has left; brakes engage.
        user_absent_s: f64 = 1.0, unit "s", range [0.1, 60.0];
        /// Brake-release output: "sim" (the plant's brake line) or "hardware" (GPIO).
        brake: Backend = Backend::Sim;
    }
    sections {
        /// The brake-release line on the board, for `brake = "hardware"`.
        brake_line: BrakeLineConfig,
    }
}

section! {
    /// `[safety.brake_line]` (brake = "hardware"): the release line is a keep-alive square
    /// wave, toggled every cycle while the brakes are to be released, into a retriggerable
    /// monostable that enables the brake coil. No edges (process dead, hung, stopped; line low
    /// or high) = brakes engaged. Wiring: deploy/README.md, "The brake line".
    pub struct BrakeLineConfig {
        /// GPIO character device.
        gpiochip: String = "/dev/gpiochip4".into();
        /// Line offset of the release output (BCM 16: free on the header beside the AD/DA
        /// boards, which use 17, 18, 22, 23, 26, 27).
        release_line: u32 = 16;
        /// The monostable's pulse width on the board: the brakes engage this long after the
        /// last rising edge. The loop makes one every two periods, so it must be longer than that.
        pulse_ms: f64 = 6.0, unit "ms", range [1.0, 50.0];
    }
}

/// Wheel bus protocol.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum CanProfile {
    /// CANopen CiA 301 + CiA 402 velocity mode.
    #[serde(rename = "cia402")]
    Cia402,
    /// The original Qolo wheel bus (Yamaha JW drives): 29-bit ids, no state machine.
    #[serde(rename = "yamaha-jw")]
    YamahaJw,
}

impl std::str::FromStr for CanProfile {
    type Err = String;

    /// The names the config file uses, for command lines.
    fn from_str(s: &str) -> Result<CanProfile, String> {
        match s {
            "cia402" => Ok(CanProfile::Cia402),
            "yamaha-jw" => Ok(CanProfile::YamahaJw),
            _ => Err(format!("{s:?}: expected cia402 or yamaha-jw")),
        }
    }
}

/// CiA 402 velocity mode the drives are configured to at start-up (0x6060).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum VelocityMode {
    /// Profile velocity: the drive ramps to each target on its own profile (mode 3).
    #[serde(rename = "pv")]
    ProfileVelocity,
    /// Cyclic synchronous velocity: the drive follows each target on SYNC (mode 9).
    #[serde(rename = "csv")]
    CyclicSyncVelocity,
}

impl VelocityMode {
    /// The value of "modes of operation" (0x6060).
    pub fn code(self) -> u8 {
        match self {
            VelocityMode::ProfileVelocity => 3,
            VelocityMode::CyclicSyncVelocity => 9,
        }
    }
}

section! {
    /// `[motor]`: the motor driver and its wheel bus.
    pub struct MotorConfig {
        /// "sim" (the sim bus) or "hardware" (SocketCAN on `interface`).
        backend: Backend = Backend::Sim;
        /// SocketCAN interface of the wheel bus, brought up by
        /// deploy/networkd/80-qolo-can0.network.
        interface: String = "can0".into();
        /// Wheel bus protocol: "cia402" or "yamaha-jw" (the original Qolo's).
        profile: CanProfile = CanProfile::Cia402;
        /// CANopen node id of the left drive.
        node_left: u8 = 1, range [1.0, 127.0];
        /// CANopen node id of the right drive.
        node_right: u8 = 2, range [1.0, 127.0];
        /// Our own node id for the heartbeat we produce; all three ids distinct.
        master_node: u8 = 0x7E, range [1.0, 127.0];
        /// Wheel radius.
        wheel_radius_m: f64 = 0.152, unit "m", range [0.01, 1.0];
        /// Motor revolutions per wheel revolution.
        gear_ratio: f64 = 12.64, range [0.01, 1000.0];
        /// Half the distance between the wheels.
        half_track_m: f64 = 0.274, unit "m", range [0.01, 2.0];
        /// Motor rpm per unit of the drives' velocity objects (0x60FF, 0x606C).
        rpm_per_unit: f64 = 1.0, unit "rpm", range [1e-6, 1e6];
        /// Acceleration limit at the wheels (>= safety.a_stop_mps2).
        a_max_mps2: f64 = 1.5, unit "m/s^2", range [0.1, 5.0];
        /// Yaw acceleration limit (>= safety.alpha_stop_radps2).
        alpha_max_radps2: f64 = 4.0, unit "rad/s^2", range [0.1, 20.0];
        /// A drive command older than this makes the motor ramp to zero on its own (at least
        /// two control periods).
        watchdog_ms: f64 = 10.0, unit "ms", range [1.0, 100.0];
        /// Deceleration of that ramp.
        watchdog_decel_mps2: f64 = 1.0, unit "m/s^2", range [0.1, 5.0];
        /// Wheel feedback older than this is stale (at least two control periods).
        feedback_stale_ms: f64 = 10.0, unit "ms", range [1.0, 100.0];
        /// CiA 402 mode written at start-up: "csv" (cyclic synchronous, 9) or "pv" (profile
        /// velocity, 3).
        velocity_mode: VelocityMode = VelocityMode::CyclicSyncVelocity;
        /// Deceleration of the drives' own quick stop (0x6085).
        quick_stop_decel_mps2: f64 = 1.5, unit "m/s^2", range [0.1, 5.0];
        /// Top ground speed of either wheel (>= safety.v_max_mps): the motor clamps every
        /// target to it and writes it into the drives as their max motor speed (0x6080), so
        /// neither side exceeds it.
        v_max_mps: f64 = 1.5, unit "m/s", range [0.1, 3.0];
        /// Period of the heartbeat we produce (at most half of drive_consumer_ms).
        heartbeat_ms: f64 = 10.0, unit "ms", range [5.0, 1000.0];
        /// Consumer heartbeat time written into the drives (0x1016): they stop by themselves
        /// when our heartbeat is missing this long.
        drive_consumer_ms: f64 = 50.0, unit "ms", range [10.0, 1000.0];
        /// Producer heartbeat period written into the drives (0x1017).
        drive_heartbeat_ms: f64 = 100.0, unit "ms", range [10.0, 1000.0];
        /// A drive whose heartbeat is missing this long is lost and started over.
        drive_heartbeat_timeout_ms: f64 = 300.0, unit "ms", range [20.0, 5000.0];
        /// Bit rate of the wheel bus; deploy/networkd/ must say the same.
        bitrate: u32 = 500_000, unit "bit/s", range [10000.0, 1000000.0];
        /// Automatic restart of the controller after bus-off (0: never); motion never resumes
        /// by itself after one.
        restart_ms: u32 = 100, unit "ms", range [0.0, 60000.0];
        /// Writes every frame sent and received to this file in candump log format ("": off).
        candump: String = String::new();
    }
}

section! {
    /// `[sim]`: the simulated plant.
    pub struct SimConfig {
        /// Time constant of the simulated drives' speed response.
        drive_tau_s: f64 = 0.02, unit "s", range [0.001, 1.0];
        /// A drive stops by itself when the master is silent this long (at least twice
        /// motor.heartbeat_ms).
        drive_timeout_ms: f64 = 50.0, unit "ms", range [5.0, 1000.0];
        /// Deceleration of a drive's own stop when it faults or loses its master (its fault
        /// reaction, on its current limit, without a load).
        drive_quick_stop_mps2: f64 = 3.0, unit "m/s^2", range [0.1, 20.0];
        /// Brakes engage when the release line is not refreshed within this time (longer than
        /// two control periods).
        brake_hold_ms: f64 = 20.0, unit "ms", range [1.0, 1000.0];
        /// Deceleration of a wheel held by its brake.
        brake_decel_mps2: f64 = 4.0, unit "m/s^2", range [0.1, 20.0];
        /// Seed of the plant's noise.
        seed: u64 = 1;
        /// The user the plant carries: 0 is the paper's mean user (the study's means), any
        /// other value a draw from the study's distributions with this seed. A scenario may
        /// name its own.
        user_seed: u64 = 1;
        /// Mass of the device without its user (paper section III: 36 kg).
        device_mass_kg: f64 = 36.0, unit "kg", range [10.0, 200.0];
        /// Torque each wheel motor gives at most, at the wheel: its current limit.
        wheel_torque_max_nm: f64 = 40.0, unit "Nm", range [1.0, 500.0];
        /// Slope of the ground, uphill ahead positive. A scenario may set its own.
        slope_deg: f64 = 0.0, unit "deg", range [-20.0, 20.0];
        /// Torso band: each cell's FSR divider gives V = offset + (supply - offset) * p / (p +
        /// half). Each cell's voltage with nothing pressing on it, bar order (the band the
        /// shipped [calibration] was made for, sim/src/band.rs: offsets at its zeros).
        band_offset_mv: [f64; CHANNELS] = [
            433.0, 1227.0, 803.0, 314.0, 906.0, 930.0, 1047.0, 195.0, 237.0, 159.0,
        ], unit "mV", range [0.0, 5000.0];
        /// Torso band: the pressure at which a cell's divider gives half its span (such that
        /// the shipped gains equalise every cell from relaxed to the drive lean, 0.128 N/cm^2
        /// more).
        band_half_ncm2: [f64; CHANNELS] = [
            0.247, 0.187, 0.24, 0.258, 0.206, 0.204, 0.193, 0.35, 0.406, 0.271,
        ], unit "N/cm^2", range [0.001, 10.0];
        /// Torso band: the dividers' supply, which a cell approaches when pressed hard (below
        /// sensors.rail_above_mv).
        band_supply_mv: f64 = 4900.0, unit "mV", range [1000.0, 5000.0];
        /// Torso band: amplitude of the voltage noise.
        band_noise_mv: f64 = 4.0, unit "mV", range [0.0, 100.0];
    }
}

section! {
    /// `[logger]`: the MCAP logger.
    pub struct LoggerConfig {
        /// Record every topic to MCAP.
        enabled: bool = true;
        /// Directory of the MCAP files (relative to the working directory).
        dir: String = "logs".into();
        /// Stop recording (and say so; control unaffected) when less than this is free on the
        /// disk.
        min_free_mb: u64 = 200, unit "MB";
        /// Start a new file when the current one holds this much.
        rotate_mb: u64 = 1000, unit "MB", range [1.0, 1e6];
        /// Start a new file when the current one is this old.
        rotate_s: f64 = 600.0, unit "s", range [1.0, 86400.0];
        /// Delete the oldest files of a recording while it takes more than this; 0 keeps all.
        keep_mb: u64 = 20_000, unit "MB", range [0.0, 1e9];
    }
}

/// Rule helpers; each records the error naming the key and goes on.
struct Check {
    errors: Vec<ConfigError>,
    /// Keys out of their range (each element's key, and the list's): a rule between keys is
    /// judged only when every key it reads is in range, or one bad value says itself thrice.
    bad: Vec<String>,
}

impl Check {
    /// No key of `keys` is out of its range.
    fn ok(&self, keys: &[&str]) -> bool {
        !keys.iter().any(|k| self.bad.iter().any(|b| b == k))
    }
    fn fail(&mut self, key: &str, rule: String) {
        self.errors.push(ConfigError {
            key: key.into(),
            rule,
            value: None,
            at: None,
        });
    }
    /// The described range of every number of a key (each element of a list as `key[i]`).
    fn range(&mut self, key: &str, v: &toml::Value, (lo, hi): (f64, f64), unit: &str) {
        let number = |v: &toml::Value| match v {
            toml::Value::Float(f) => Some(*f),
            toml::Value::Integer(i) => Some(*i as f64),
            _ => None,
        };
        let unit = if unit.is_empty() {
            String::new()
        } else {
            format!(" {unit}")
        };
        let mut one = |key: &str, x: f64| {
            let rule = if !x.is_finite() {
                "must be a finite number".to_string()
            } else if x < lo || x > hi {
                format!("must be within [{lo}, {hi}]{unit}")
            } else {
                return;
            };
            self.fail(key, rule);
            self.bad.push(key.to_string());
            let base = key.split('[').next().unwrap_or(key).to_string();
            if !self.bad.contains(&base) {
                self.bad.push(base);
            }
        };
        match v {
            toml::Value::Array(a) => {
                for (i, e) in a.iter().enumerate() {
                    if let Some(x) = number(e) {
                        one(&format!("{key}[{i}]"), x);
                    }
                }
            }
            v => {
                if let Some(x) = number(v) {
                    one(key, x);
                }
            }
        }
    }
    fn less(&mut self, key_a: &str, a: f64, key_b: &str, b: f64) {
        if self.ok(&[key_a, key_b]) && a.is_finite() && b.is_finite() && a >= b {
            self.fail(key_a, format!("must be below {key_b} = {b}"));
        }
    }
    fn at_most(&mut self, key_a: &str, a: f64, key_b: &str, b: f64) {
        if self.ok(&[key_a, key_b]) && a.is_finite() && b.is_finite() && a > b {
            self.fail(key_a, format!("must not exceed {key_b} = {b}"));
        }
    }
    /// `a` must be at least `b`, for `why`.
    fn at_least(&mut self, key_a: &str, a: f64, key_b: &str, b: f64, why: &str) {
        if self.ok(&[key_a, key_b]) && a.is_finite() && b.is_finite() && a < b {
            self.fail(key_a, format!("must be at least {key_b} = {b}, {why}"));
        }
    }
    /// A time `key` = `ms` must cover at least two control periods.
    fn two_periods(&mut self, key: &str, ms: f64, m: &MeshConfig, why: &str) {
        let period_ms = 1e3 / m.rate_hz;
        if self.ok(&[key, "mesh.rate_hz"])
            && ms.is_finite()
            && period_ms.is_finite()
            && ms < 2.0 * period_ms
        {
            self.fail(
                key,
                format!(
                    "must be at least two control periods ({:.2} ms at mesh.rate_hz = {}), {why}",
                    2.0 * period_ms,
                    m.rate_hz
                ),
            );
        }
    }
}

impl Config {
    /// Parses and validates the text of a config file; the first error of
    /// [`Config::parse_toml`] (the one nearest the top of the file).
    pub fn from_toml_str(text: &str) -> Result<Config, ConfigError> {
        Config::parse_toml(text).map_err(|mut e| e.remove(0))
    }

    /// Parses and validates the text of a config file, and returns every error at once, in
    /// file order, each with its line and column where the file names the key: syntax (the
    /// only error that stops the reading), unknown keys, values of the wrong type, values out
    /// of their range, and pairs that disagree (errors of keys the file does not name come
    /// last). Never an empty list.
    pub fn parse_toml(text: &str) -> Result<Config, Vec<ConfigError>> {
        let doc = match toml_edit::ImDocument::parse(text) {
            Ok(d) => d,
            Err(e) => {
                return Err(vec![ConfigError {
                    key: String::new(),
                    rule: e.message().trim().replace('\n', " "),
                    value: None,
                    at: Some(keys::line_col(text, e.span().map_or(0, |r| r.start))),
                }])
            }
        };
        let mut cfg = Config::default();
        let mut errors = Vec::new();
        keys::read_table(&mut cfg, "", doc.as_table(), text, &mut errors);
        for mut e in cfg.errors() {
            if let Some((at, value)) = keys::locate(doc.as_table(), &e.key, text) {
                e.at = Some(at);
                e.value = Some(value);
            }
            errors.push(e);
        }
        if errors.is_empty() {
            return Ok(cfg);
        }
        errors.sort_by_key(|e| (e.at.is_none(), e.at));
        Err(errors)
    }

    /// Checks ranges and cross-field rules; the first broken rule is returned (see
    /// [`Config::errors`] for all of them).
    pub fn validate(&self) -> Result<(), ConfigError> {
        match self.errors().into_iter().next() {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    /// Every broken rule: the described range of each key, then the rules between keys.
    /// Each error carries the value in force.
    pub fn errors(&self) -> Vec<ConfigError> {
        let mut c = Check {
            errors: Vec::new(),
            bad: Vec::new(),
        };
        let keys = self.keys();
        for k in &keys {
            if let Some(range) = k.range {
                c.range(&k.path, &k.value, range, k.unit);
            }
        }
        self.rules(&mut c);
        let mut errors = c.errors;
        for e in &mut errors {
            if e.value.is_none() {
                e.value = value_of(&keys, &e.key).map(|v| keys::short(&v.to_string()));
            }
        }
        errors
    }

    /// The rules no single key's range can say, section by section; the order of the calls is
    /// the order of the errors.
    fn rules(&self, c: &mut Check) {
        self.mesh_rules(c);
        self.sensors_rules(c);
        self.intent_rules(c);
        self.intent_within_supervisor(c);
        self.safety_rules(c);
        self.one_use_per_line(c);
        self.motor_rules(c);
        self.sim_rules(c);
        self.logger_rules(c);
    }

    /// `[mesh]`: no heartbeat faster than the loop that sends it.
    fn mesh_rules(&self, c: &mut Check) {
        let m = &self.mesh;
        c.at_most(
            "mesh.heartbeat_hz",
            m.heartbeat_hz,
            "mesh.rate_hz",
            m.rate_hz,
        );
    }

    /// `[sensors]`: the ADC wiring the driver can open, and times and levels that agree.
    fn sensors_rules(&self, c: &mut Check) {
        let m = &self.mesh;
        let s = &self.sensors;
        let a = &s.adc;
        let chips = a.chips();
        if !(1..=2).contains(&chips) {
            c.fail(
                "sensors.adc.spi_devices",
                format!("must name 1 or 2 chips, got {chips}"),
            );
        }
        if a.cs_lines.len() != chips || a.drdy_lines.len() != chips {
            c.fail(
                "sensors.adc.cs_lines",
                format!(
                    "cs_lines ({}) and drdy_lines ({}) need one line per spi_devices entry ({chips})",
                    a.cs_lines.len(),
                    a.drdy_lines.len()
                ),
            );
        }
        if !ADS1256_DRATES.contains(&a.drate) {
            c.fail(
                "sensors.adc.drate",
                format!(
                    "0x{:02X} is no ADS1256 data rate code (0xF0 = 30 kSPS)",
                    a.drate
                ),
            );
        }
        for (i, [chip, ain]) in a.channel_map.iter().enumerate() {
            if usize::from(*chip) >= chips.max(1) || *ain > 7 {
                c.fail(
                    &format!("sensors.adc.channel_map[{i}]"),
                    format!("[{chip}, {ain}]: chip below {chips}, input 0..=7"),
                );
            } else if a.channel_map.iter().take(i).any(|p| p == &[*chip, *ain]) {
                c.fail(
                    &format!("sensors.adc.channel_map[{i}]"),
                    format!("[{chip}, {ain}] is already read by an earlier channel"),
                );
            }
        }
        c.two_periods(
            "sensors.adc_timeout_ms",
            s.adc_timeout_ms,
            m,
            "or every late conversion invalidates the band",
        );
        c.less(
            "sensors.open_circuit_below_mv",
            s.open_circuit_below_mv,
            "sensors.rail_above_mv",
            s.rail_above_mv,
        );
    }

    /// `[intent]`: a mapping that increases, with thresholds, bounds and speeds in order.
    fn intent_rules(&self, c: &mut Check) {
        let m = &self.mesh;
        let n = &self.intent;
        if n.positions
            .iter()
            .zip(n.positions.iter().skip(1))
            .any(|(a, b)| a >= b)
        {
            c.fail(
                "intent.positions",
                "must increase strictly in bar order".into(),
            );
        }
        c.less(
            "intent.threshold_off",
            n.threshold_off,
            "intent.threshold_on",
            n.threshold_on,
        );
        c.less(
            "intent.threshold_on",
            n.threshold_on,
            "intent.pressure_full",
            n.pressure_full,
        );
        let [pl2, pl1, pr1, pr2] = n.bounds;
        if !(pl2 < pl1 && pl1 < 0.0 && 0.0 < pr1 && pr1 < pr2) {
            c.fail(
                "intent.bounds",
                "must be [left outer < left inner < 0 < right inner < right outer]".into(),
            );
        }
        c.at_most(
            "intent.v_back_mps",
            n.v_back_mps,
            "intent.v_max_mps",
            n.v_max_mps,
        );
        let nyquist = m.rate_hz / 2.0;
        if c.ok(&["intent.cutoff_hz", "mesh.rate_hz"])
            && n.cutoff_hz.is_finite()
            && nyquist.is_finite()
            && n.cutoff_hz >= nyquist
        {
            c.fail(
                "intent.cutoff_hz",
                format!("must be below half of mesh.rate_hz = {}", m.rate_hz),
            );
        }
    }

    /// The mapper asks for no more than the supervisor allows: a lean past the supervisor's
    /// limit would only be clipped there, so the top of the mapping would be dead travel.
    fn intent_within_supervisor(&self, c: &mut Check) {
        let n = &self.intent;
        let f = &self.safety;
        for (key, v, limit_key, limit) in [
            (
                "intent.v_max_mps",
                n.v_max_mps,
                "safety.v_max_mps",
                f.v_max_mps,
            ),
            (
                "intent.v_back_mps",
                n.v_back_mps,
                "safety.v_back_mps",
                f.v_back_mps,
            ),
            (
                "intent.omega_max_radps",
                n.omega_max_radps,
                "safety.omega_max_radps",
                f.omega_max_radps,
            ),
        ] {
            if c.ok(&[key, limit_key]) && v.is_finite() && limit.is_finite() && v > limit {
                c.fail(
                    key,
                    format!(
                        "must not exceed the supervisor's {limit_key} = {limit}, or the top of \
                         the lean range is clipped"
                    ),
                );
            }
        }
    }

    /// `[safety]`: stops and limits in order, and a brake line the loop can keep released.
    fn safety_rules(&self, c: &mut Check) {
        let m = &self.mesh;
        let f = &self.safety;
        c.at_most(
            "safety.a_stop_mps2",
            f.a_stop_mps2,
            "safety.quick_stop_mps2",
            f.quick_stop_mps2,
        );
        c.at_most(
            "safety.v_back_mps",
            f.v_back_mps,
            "safety.v_max_mps",
            f.v_max_mps,
        );
        c.two_periods("safety.stale_ms", f.stale_ms, m, "or every input is stale");

        let b = &f.brake_line;
        let period_ms = 1e3 / m.rate_hz;
        if c.ok(&["safety.brake_line.pulse_ms", "mesh.rate_hz"])
            && b.pulse_ms.is_finite()
            && period_ms.is_finite()
            && b.pulse_ms <= 2.0 * period_ms
        {
            c.fail(
                "safety.brake_line.pulse_ms",
                format!(
                    "must be longer than two control periods ({:.2} ms at mesh.rate_hz = {}): \
                     the release line makes a rising edge every two periods",
                    2.0 * period_ms,
                    m.rate_hz
                ),
            );
        }
        if b.gpiochip.is_empty() {
            c.fail(
                "safety.brake_line.gpiochip",
                "must name a GPIO character device".into(),
            );
        }
    }

    /// Every line of a chip has one user: a line claimed twice stops the second process at
    /// start (EBUSY), and wired twice it would let one signal drive another (an ADC's
    /// data-ready pulses retriggering the brake timer, say).
    fn one_use_per_line(&self, c: &mut Check) {
        let a = &self.sensors.adc;
        let b = &self.safety.brake_line;
        let g = &self.sensors.gpio;
        let mut lines: Vec<(&str, &str, u32)> = Vec::new();
        for l in &a.cs_lines {
            lines.push((a.gpiochip.as_str(), "sensors.adc.cs_lines", *l));
        }
        for l in &a.drdy_lines {
            lines.push((a.gpiochip.as_str(), "sensors.adc.drdy_lines", *l));
        }
        lines.push((a.gpiochip.as_str(), "sensors.adc.reset_line", a.reset_line));
        for l in &g.lines {
            lines.push((g.gpiochip.as_str(), "sensors.gpio.lines", *l));
        }
        lines.push((
            b.gpiochip.as_str(),
            "safety.brake_line.release_line",
            b.release_line,
        ));
        for (k, (chip, key, line)) in lines.iter().enumerate() {
            if let Some((_, first, _)) = lines
                .iter()
                .take(k)
                .find(|(c2, _, l2)| c2 == chip && l2 == line)
            {
                c.fail(
                    key,
                    format!("line {line} of {chip} is already {first}'s: every line has one use"),
                );
                break;
            }
        }
    }

    /// `[motor]`: a bus the drives can be named on, and a motor that neither clips what the
    /// supervisor allows nor slows its stops.
    fn motor_rules(&self, c: &mut Check) {
        let m = &self.mesh;
        let f = &self.safety;
        let o = &self.motor;
        if o.interface.is_empty() || o.interface.len() > 15 {
            c.fail(
                "motor.interface",
                "must be a network interface name of 1 to 15 characters".into(),
            );
        }
        if o.node_left == o.node_right
            || o.node_left == o.master_node
            || o.node_right == o.master_node
        {
            c.fail(
                "motor.node_left",
                format!(
                    "node ids must differ: node_left = {}, node_right = {}, master_node = {}",
                    o.node_left, o.node_right, o.master_node
                ),
            );
        }
        // Leaving ramps from the top speed on the quick stop ramp, within the 3 s a process is
        // given to stop (qolo up, systemd TimeoutStopSec).
        let leave_s = o.v_max_mps / o.quick_stop_decel_mps2;
        if c.ok(&["motor.v_max_mps", "motor.quick_stop_decel_mps2"])
            && leave_s.is_finite()
            && leave_s > 2.0
        {
            c.fail(
                "motor.v_max_mps",
                format!(
                    "at motor.quick_stop_decel_mps2 = {} takes {leave_s:.1} s to stop; at most 2 s, or a stopping motor process is killed before its wheels are at rest",
                    o.quick_stop_decel_mps2
                ),
            );
        }
        c.at_least(
            "motor.v_max_mps",
            o.v_max_mps,
            "safety.v_max_mps",
            f.v_max_mps,
            "or the motor would clip a speed the supervisor allows",
        );
        c.at_least(
            "motor.v_max_mps",
            o.v_max_mps,
            "safety.v_back_mps",
            f.v_back_mps,
            "or the motor would clip a speed the supervisor allows",
        );
        self.motor_heartbeats(c);
        c.at_least(
            "motor.a_max_mps2",
            o.a_max_mps2,
            "safety.a_stop_mps2",
            f.a_stop_mps2,
            "or the motor would slow down a controlled stop",
        );
        c.at_least(
            "motor.alpha_max_radps2",
            o.alpha_max_radps2,
            "safety.alpha_stop_radps2",
            f.alpha_stop_radps2,
            "or the motor would slow down a controlled stop's turn",
        );
        c.two_periods(
            "motor.watchdog_ms",
            o.watchdog_ms,
            m,
            "or every drive command is late",
        );
        c.two_periods(
            "motor.feedback_stale_ms",
            o.feedback_stale_ms,
            m,
            "or all wheel feedback is stale",
        );
    }

    /// A drive must hear at least two of our heartbeats within its consumer time, and we
    /// at least two of its own within ours: one lost frame is no stop.
    fn motor_heartbeats(&self, c: &mut Check) {
        let o = &self.motor;
        for (key, period, limit_key, limit) in [
            (
                "motor.heartbeat_ms",
                o.heartbeat_ms,
                "motor.drive_consumer_ms",
                o.drive_consumer_ms,
            ),
            (
                "motor.drive_heartbeat_ms",
                o.drive_heartbeat_ms,
                "motor.drive_heartbeat_timeout_ms",
                o.drive_heartbeat_timeout_ms,
            ),
            (
                "motor.heartbeat_ms",
                o.heartbeat_ms,
                "sim.drive_timeout_ms",
                self.sim.drive_timeout_ms,
            ),
        ] {
            if c.ok(&[key, limit_key])
                && period.is_finite()
                && limit.is_finite()
                && 2.0 * period > limit
            {
                c.fail(
                    key,
                    format!("must be at most half of {limit_key} = {limit}, or one lost heartbeat stops the wheels"),
                );
            }
        }
    }

    /// `[sim]`: a simulated band within the rails, and brakes held between refreshes.
    fn sim_rules(&self, c: &mut Check) {
        let m = &self.mesh;
        let p = &self.sim;
        for (i, o) in p.band_offset_mv.iter().enumerate() {
            c.less(
                &format!("sim.band_offset_mv[{i}]"),
                *o,
                "sim.band_supply_mv",
                p.band_supply_mv,
            );
        }
        c.less(
            "sim.band_supply_mv",
            p.band_supply_mv,
            "sensors.rail_above_mv",
            self.sensors.rail_above_mv,
        );
        c.two_periods(
            "sim.brake_hold_ms",
            p.brake_hold_ms,
            m,
            "or the brakes engage between two refreshes",
        );
    }

    /// `[logger]`: somewhere to write.
    fn logger_rules(&self, c: &mut Check) {
        if self.logger.dir.is_empty() {
            c.fail("logger.dir", "must not be empty".into());
        }
    }
}

/// The value of `path` (`a.b` or `a.b[i]`) among `keys`.
fn value_of(keys: &[Key], path: &str) -> Option<toml::Value> {
    let (base, index) = match path.split_once('[') {
        Some((p, rest)) => (p, rest.trim_end_matches(']').parse::<usize>().ok()),
        None => (path, None),
    };
    let v = &keys.iter().find(|k| k.path == base)?.value;
    match index {
        Some(i) => v.as_array()?.get(i).cloned(),
        None => Some(v.clone()),
    }
}

/// toml's errors span several lines with a source excerpt (the whole line, however long);
/// keep the message (an error's `Display` bounds what it quotes).
fn one_line(e: &toml::de::Error) -> String {
    e.message().trim().replace('\n', " ")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(text: &str) -> ConfigError {
        match Config::from_toml_str(text) {
            Err(e) => e,
            Ok(_) => panic!("expected an error for {text:?}"),
        }
    }

    #[test]
    fn empty_file_gives_the_defaults() {
        assert_eq!(Config::from_toml_str("").unwrap(), Config::default());
    }

    #[test]
    fn the_documented_device_file_holds_exactly_the_defaults() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../deploy/config/qolo.toml");
        let text = std::fs::read_to_string(path).unwrap();
        assert_eq!(Config::from_toml_str(&text).unwrap(), Config::default());
    }

    #[test]
    fn a_gpio_line_has_one_use() {
        // the brake release on the second ADC's data-ready line
        let e = err("[safety.brake_line]\nrelease_line = 26\n");
        assert_eq!(e.key, "safety.brake_line.release_line");
        assert!(e.rule.contains("sensors.adc.drdy_lines"), "{e}");
        let e = err("[sensors.gpio]\nlines = [5, 6, 13, 19, 20, 18]\n");
        assert_eq!(e.key, "sensors.gpio.lines");
        // another chip: no clash
        assert!(Config::from_toml_str(
            "[safety.brake_line]\ngpiochip = \"/dev/gpiochip0\"\nrelease_line = 26\n"
        )
        .is_ok());
    }

    #[test]
    fn a_brake_pulse_the_loop_cannot_keep_up_is_refused() {
        // 400 Hz: a rising edge every 5 ms, so a 5 ms pulse would let the brakes chatter
        let e = err("[safety.brake_line]\npulse_ms = 5.0\n");
        assert_eq!(e.key, "safety.brake_line.pulse_ms");
        assert!(e.rule.contains("two control periods"), "{e}");
        let e = err("[safety.brake_line]\npulse_ms = nan\n");
        assert_eq!(e.key, "safety.brake_line.pulse_ms");
        assert!(Config::from_toml_str("[safety.brake_line]\npulse_ms = 5.1\n").is_ok());
        let e = err("[mesh]\nrate_hz = 200.0\n");
        assert_eq!(
            e.key, "safety.brake_line.pulse_ms",
            "6 ms is too short at 200 Hz"
        );
    }

    #[test]
    fn adc_wiring_mistakes_are_named() {
        let e = err("[sensors.adc]\ndrate = 0x42\n");
        assert_eq!(e.key, "sensors.adc.drate");
        let e = err("[sensors.adc]\ncs_lines = [22]\n");
        assert_eq!(e.key, "sensors.adc.cs_lines");
        let e = err("[sensors.adc]\nspi_hz = 8000000\n");
        assert!(e.rule.contains("1920000"), "{e}");
        let e = err("[sensors.adc]\nchannel_map = [[0,0],[0,1],[0,2],[0,3],[0,4],[1,0],[1,1],[1,2],[1,3],[0,4]]\n");
        assert_eq!(e.key, "sensors.adc.channel_map[9]");
        assert!(e.rule.contains("already read"), "{e}");
        let e = err("[sensors.adc]\nchannel_map = [[0,0],[0,1],[0,2],[0,3],[0,4],[1,0],[1,1],[1,2],[1,3],[2,4]]\n");
        assert_eq!(e.key, "sensors.adc.channel_map[9]");
    }

    #[test]
    fn a_user_calibration_replaces_zero_gain_and_bounds_and_is_validated() {
        let u = UserCalibration {
            zero_mv: [500.0; CHANNELS],
            gain: [2.0; CHANNELS],
            bounds: [-2.0, -1.0, 1.0, 2.0],
        };
        let text = toml::to_string(&u).unwrap();
        let c = Config::default().with_user_calibration(&text).unwrap();
        assert_eq!(c.calibration.zero_mv, u.zero_mv);
        assert_eq!(c.calibration.gain, u.gain);
        assert_eq!(c.intent.bounds, u.bounds);
        // Bounds out of order: refused, naming the key.
        let bad = UserCalibration {
            bounds: [1.0, -1.0, 1.0, 2.0],
            ..u
        };
        let e = Config::default()
            .with_user_calibration(&toml::to_string(&bad).unwrap())
            .unwrap_err();
        assert_eq!(e.key, "intent.bounds");
        // Truncated file: refused.
        let e = Config::default()
            .with_user_calibration(&text[..text.len() / 2])
            .unwrap_err();
        assert!(!e.rule.is_empty());
    }

    #[test]
    fn defaults_are_valid() {
        Config::default().validate().unwrap();
    }

    #[test]
    fn unknown_key_is_named() {
        let e = err("[intent]\nv_maxx_mps = 1.0\n");
        assert!(e.rule.contains("unknown field `v_maxx_mps`"), "{e}");
    }

    /// The one line `text` gives as a file's error: exactly one, bounded.
    fn one_bounded_line(text: &str) -> String {
        let e = Config::parse_toml(text).unwrap_err();
        let line = report("big.toml", &e);
        assert_eq!(e.len(), 1, "{}", &line[..line.len().min(1000)]);
        assert!(
            line.chars().count() < 400 && !line.contains('\n'),
            "{} characters: {}",
            line.chars().count(),
            &line[..line.len().min(1000)]
        );
        line
    }

    #[test]
    fn a_1_mb_value_is_quoted_in_part_with_its_length() {
        let big = "a".repeat(1 << 20);
        // a string where a number goes
        let line = one_bounded_line(&format!("[mesh]\nrate_hz = \"{big}\"\n"));
        let quoted = format!("\"{}…\" (1048576 characters)", &big[..80]);
        assert!(
            line.starts_with(&format!("big.toml:2:11: mesh.rate_hz = {quoted}: ")),
            "{line}"
        );
        assert!(
            line.ends_with(&format!("string {quoted}, expected f64")),
            "{line}"
        );
        // a string no variant has
        let line = one_bounded_line(&format!("[sensors]\nbackend = '{big}'\n"));
        assert!(line.contains("sensors.backend"), "{line}");
        assert!(line.contains("(1048576 characters)"), "{line}");
        // a value out of its range, within a long list
        let list = vec!["1.0"; 200_000].join(", ");
        let line = one_bounded_line(&format!("[realtime]\ncpus = [{list}]\n"));
        assert!(line.contains("realtime.cpus"), "{line}");
        // a string in a user calibration file
        let e = Config::default()
            .with_user_calibration(&format!("zero_mv = '{big}'\n"))
            .unwrap_err();
        let line = e.in_file("cal.toml");
        assert!(
            line.len() < 400 && line.contains("(1048576 characters)"),
            "{line}"
        );
    }

    #[test]
    fn a_1_mb_key_is_quoted_in_part_with_its_length() {
        let big = "k".repeat(1 << 20);
        let line = one_bounded_line(&format!("[intent]\n{big} = 1.0\n"));
        assert!(line.starts_with("big.toml:2:1: intent.kkkk"), "{line}");
        assert!(line.contains("unknown field `kkkk"), "{line}");
        assert!(line.contains("(1048576 characters)"), "{line}");
        let line = one_bounded_line(&format!("[{big}]\n"));
        assert!(line.contains("unknown field `kkkk"), "{line}");
        assert!(
            line.contains("(1048576 characters) at the top level"),
            "{line}"
        );
        let line = one_bounded_line(&format!("[intent]\n\"{big}\\n\" = 1.0\n"));
        assert!(line.contains("(1048577 characters)"), "{line}");
    }

    #[test]
    fn unknown_section_is_named() {
        let e = err("[intnet]\n");
        assert!(e.rule.contains("unknown field `intnet`"), "{e}");
    }

    #[test]
    fn syntax_error_is_one_line() {
        let e = err("[intent\n");
        assert!(!e.to_string().contains('\n'), "{e}");
    }

    #[test]
    fn nan_is_refused_with_its_key() {
        let e = err("[safety]\na_stop_mps2 = nan\n");
        assert_eq!(e.key, "safety.a_stop_mps2");
        assert!(e.rule.contains("finite"), "{e}");
    }

    #[test]
    fn a_stop_above_limit_is_refused() {
        let e = err("[safety]\na_stop_mps2 = 1.6\n");
        assert_eq!(e.key, "safety.a_stop_mps2");
    }

    #[test]
    fn backward_faster_than_forward_is_inconsistent() {
        let e = err("[intent]\nv_max_mps = 0.5\nv_back_mps = 0.6\n");
        assert_eq!(e.key, "intent.v_back_mps");
        assert!(e.rule.contains("intent.v_max_mps"), "{e}");
    }

    #[test]
    fn hysteresis_must_be_below_threshold() {
        let e = err("[intent]\nthreshold_off = 800.0\n");
        assert_eq!(e.key, "intent.threshold_off");
    }

    #[test]
    fn wrong_type_is_named() {
        let e = err("[mesh]\nrate_hz = \"fast\"\n");
        assert!(
            e.rule.contains("rate_hz") || e.rule.contains("invalid type"),
            "{e}"
        );
    }

    #[test]
    fn duplicate_node_ids_are_refused() {
        let e = err("[motor]\nnode_left = 2\n");
        assert_eq!(e.key, "motor.node_left");
    }

    #[test]
    fn motor_must_not_slow_a_controlled_stop() {
        let e = err("[motor]\na_max_mps2 = 0.5\n");
        assert_eq!(e.key, "motor.a_max_mps2");
    }

    #[test]
    fn calibration_never_gives_negative_pressure() {
        let c = CalibrationConfig::default();
        assert_eq!(c.pressure(3, 0.0), 0.0);
        assert_eq!(c.pressure(3, 1314.0), 1000.0);
        assert!(c.pressure(3, f64::NAN).is_nan());
        assert!(c.pressure(42, 1.0).is_nan());
    }

    #[test]
    fn the_shipped_device_file_is_what_the_description_generates() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../deploy/config/qolo.toml");
        let text = std::fs::read_to_string(path).unwrap();
        assert!(
            text == Config::default_toml(),
            "deploy/config/qolo.toml differs from the description: regenerate it with \
             `cargo run -p qolo-config --example gen-config > deploy/config/qolo.toml`"
        );
    }

    #[test]
    fn the_generated_file_holds_every_described_key_at_its_default() {
        let text = Config::default_toml();
        assert_eq!(Config::from_toml_str(&text).unwrap(), Config::default());
        let doc: toml::Table = text.parse().unwrap();
        for k in Config::description() {
            let mut v = toml::Value::Table(doc.clone());
            for part in k.path.split('.') {
                v = v
                    .get(part)
                    .unwrap_or_else(|| panic!("{} missing", k.path))
                    .clone();
            }
            assert_eq!(v, k.value, "{}", k.path);
            assert!(!k.doc.trim().is_empty(), "{} has no doc", k.path);
        }
    }

    #[test]
    fn every_described_default_is_within_its_range() {
        for k in Config::description() {
            let Some((lo, hi)) = k.range else { continue };
            let nums: Vec<f64> = match &k.value {
                toml::Value::Array(a) => a
                    .iter()
                    .filter_map(|v| v.as_float().or(v.as_integer().map(|i| i as f64)))
                    .collect(),
                v => v
                    .as_float()
                    .or(v.as_integer().map(|i| i as f64))
                    .into_iter()
                    .collect(),
            };
            assert!(!nums.is_empty(), "{}: a range on a non-number", k.path);
            for x in nums {
                assert!(
                    (lo..=hi).contains(&x),
                    "{} = {x} outside [{lo}, {hi}]",
                    k.path
                );
            }
        }
    }

    #[test]
    fn a_file_with_three_errors_reports_all_three_with_line_and_column() {
        let text = "[mesh]\nheartbeat_hz = 10.0\n\n[safety]\na_stop_mps2 = 2.0\nstale_ms = nan\n\n[motor]\nnode_left = 200\n";
        let e = Config::parse_toml(text).unwrap_err();
        let lines: Vec<String> = e.iter().map(|e| e.in_file("bad.toml")).collect();
        assert_eq!(
            lines,
            [
                "bad.toml:5:15: safety.a_stop_mps2 = 2.0: must be within [0.1, 1.5] m/s^2",
                "bad.toml:6:12: safety.stale_ms = nan: must be a finite number",
                "bad.toml:9:13: motor.node_left = 200: must be within [1, 127]",
            ]
        );
        assert_eq!(report("bad.toml", &e), lines.join("\n"));
    }

    #[test]
    fn unknown_keys_wrong_types_and_ranges_are_reported_together() {
        let text =
            "[intent]\nv_maxx_mps = 1.0\ncutoff_hz = \"fast\"\n[sensors.adc]\npga = 9\n[intnet]\n";
        let e = Config::parse_toml(text).unwrap_err();
        let keys: Vec<(&str, Option<(usize, usize)>)> =
            e.iter().map(|e| (e.key.as_str(), e.at)).collect();
        assert_eq!(
            keys,
            [
                ("intent.v_maxx_mps", Some((2, 1))),
                ("intent.cutoff_hz", Some((3, 13))),
                ("sensors.adc.pga", Some((5, 7))),
                ("intnet", Some((6, 2))),
            ],
            "{e:?}"
        );
        assert!(e[0].rule.contains("did you mean `v_max_mps`"), "{}", e[0]);
        assert!(e[1].rule.contains("invalid type"), "{}", e[1]);
    }

    #[test]
    fn an_element_of_a_list_is_pointed_at() {
        let text = "[calibration]\ngain = [0.0, 1.03, 1.07, 1.0, 1.0, 1.0, 1.0, 1.2, 135.0, 0.0]\n";
        let e = Config::parse_toml(text).unwrap_err();
        assert_eq!(e.len(), 1, "{e:?}");
        assert_eq!(e[0].key, "calibration.gain[8]");
        assert_eq!(e[0].at, Some((2, 51)));
        assert_eq!(e[0].value.as_deref(), Some("135.0"));
    }

    #[test]
    fn a_rule_broken_by_a_default_names_the_key_without_a_position() {
        // 200 Hz: the default 6 ms pulse is too short; the file does not name it
        let e = Config::parse_toml("[mesh]\nrate_hz = 200.0\n").unwrap_err();
        assert_eq!(e.len(), 1, "{e:?}");
        assert_eq!(e[0].at, None);
        assert_eq!(
            e[0].in_file("f.toml"),
            "f.toml: safety.brake_line.pulse_ms = 6.0: must be longer than two control periods \
             (10.00 ms at mesh.rate_hz = 200): the release line makes a rising edge every two periods"
        );
    }

    #[test]
    fn an_out_of_range_value_is_not_reported_again_by_the_rules_it_takes_part_in() {
        // 2.0 also exceeds quick_stop_mps2 and motor.a_max_mps2: one error, not three
        let e = Config::parse_toml("[safety]\na_stop_mps2 = 2.0\n").unwrap_err();
        assert_eq!(e.len(), 1, "{e:?}");
    }

    #[test]
    fn the_intent_asks_for_no_more_than_the_supervisor_allows() {
        for (text, key) in [
            ("[intent]\nv_max_mps = 1.1\n", "intent.v_max_mps"),
            ("[safety]\nv_back_mps = 0.2\n", "intent.v_back_mps"),
            (
                "[intent]\nomega_max_radps = 1.3\n",
                "intent.omega_max_radps",
            ),
        ] {
            let e = err(text);
            assert_eq!(e.key, key, "{text}");
            assert!(e.rule.contains("supervisor's safety."), "{e}");
        }
        assert!(
            Config::from_toml_str("[intent]\nv_max_mps = 1.0\nomega_max_radps = 1.2\n").is_ok()
        );
    }

    #[test]
    fn timeouts_cover_two_control_periods_and_rates_agree() {
        for (text, key) in [
            ("[motor]\nwatchdog_ms = 4.0\n", "motor.watchdog_ms"),
            (
                "[motor]\nfeedback_stale_ms = 4.0\n",
                "motor.feedback_stale_ms",
            ),
            (
                "[sensors]\nadc_timeout_ms = 4.0\n",
                "sensors.adc_timeout_ms",
            ),
            ("[safety]\nstale_ms = 4.0\n", "safety.stale_ms"),
            ("[sim]\nbrake_hold_ms = 4.0\n", "sim.brake_hold_ms"),
            ("[sim]\ndrive_timeout_ms = 15.0\n", "motor.heartbeat_ms"),
            (
                "[mesh]\nrate_hz = 50.0\nheartbeat_hz = 50.0\n[intent]\ncutoff_hz = 30.0\n",
                "intent.cutoff_hz",
            ),
            (
                "[motor]\nalpha_max_radps2 = 1.0\n",
                "motor.alpha_max_radps2",
            ),
            ("[sim]\nband_supply_mv = 4960.0\n", "sim.band_supply_mv"),
        ] {
            let e = Config::parse_toml(text).unwrap_err();
            assert!(e.iter().any(|e| e.key == key), "{text}: {e:?}");
        }
    }

    #[test]
    fn validate_collects_every_error() {
        let mut c = Config::default();
        c.mesh.heartbeat_hz = 0.0;
        c.logger.dir = String::new();
        c.motor.node_right = 1;
        let keys: Vec<String> = c.errors().into_iter().map(|e| e.key).collect();
        assert_eq!(keys, ["mesh.heartbeat_hz", "motor.node_left", "logger.dir"]);
        assert_eq!(c.validate().unwrap_err().key, "mesh.heartbeat_hz");
    }

    #[test]
    fn channels_is_the_message_contracts() {
        assert_eq!(CHANNELS, qolo_msg::CHANNELS);
    }

    proptest::proptest! {
        #[test]
        fn any_out_of_range_a_stop_is_refused(a in proptest::num::f64::ANY) {
            let mut cfg = Config::default();
            cfg.safety.a_stop_mps2 = a;
            let ok = cfg.validate().is_ok();
            proptest::prop_assert_eq!(ok, a.is_finite() && (0.1..=1.5).contains(&a));
        }
    }
}
