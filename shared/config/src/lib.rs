//! The Qolo configuration: one file, one section per process, every key typed, documented and
//! validated. Parsing and validation are pure: [`Config::from_toml_str`] takes the text, and the
//! caller (the mesh runtime) reads the file and turns errors into one line and exit status 2.
#![forbid(unsafe_code)]
#![deny(missing_docs)]

use serde::{Deserialize, Serialize};
use std::fmt;

/// Number of torso channels (bar order 0..9).
pub const CHANNELS: usize = 10;

/// A configuration error: which key, and which rule it broke.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigError {
    /// Dotted key, e.g. `intent.v_back_mps` (empty for a whole-file error).
    pub key: String,
    /// What is wrong, phrased so that the user knows what to change.
    pub rule: String,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.key.is_empty() {
            write!(f, "{}", self.rule)
        } else {
            write!(f, "{}: {}", self.key, self.rule)
        }
    }
}

impl std::error::Error for ConfigError {}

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

/// `[realtime]`: what a process started with `--realtime` (the device's units) asks of the
/// kernel. One that is refused says so once, then exits if `required`, else runs on.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RealtimeConfig {
    /// A process that is refused any of it exits instead of running on (the device: the
    /// brake keep-alive's margin assumes the chain runs real-time). False for laptops and VMs.
    pub required: bool,
    /// Lock all memory (mlockall): no page fault in the loops.
    pub lock_memory: bool,
    /// CPUs of the control chain (sensors, intent, safety, motor); empty: any CPU.
    pub cpus: Vec<usize>,
    /// SCHED_FIFO priority of sensors (1..99; the chain rises downstream, so a sample on
    /// its way out is never preempted by the acquisition of the next one).
    pub sensors_priority: i32,
    /// SCHED_FIFO priority of intent.
    pub intent_priority: i32,
    /// SCHED_FIFO priority of safety.
    pub safety_priority: i32,
    /// SCHED_FIFO priority of motor (the wheel bus keeps the tightest deadline).
    pub motor_priority: i32,
}

impl Default for RealtimeConfig {
    fn default() -> Self {
        RealtimeConfig {
            required: true,
            lock_memory: true,
            cpus: vec![2, 3],
            sensors_priority: 70,
            intent_priority: 71,
            safety_priority: 72,
            motor_priority: 73,
        }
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

/// `[mesh]`
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MeshConfig {
    /// Control rate [Hz]: sensors sample, and every stage runs, at this rate.
    pub rate_hz: f64,
    /// Heartbeat rate [Hz].
    pub heartbeat_hz: f64,
    /// How long a process waits for its services to be there at start [s]; then it exits
    /// non-zero, naming the service (the instance's owner is not running).
    pub open_timeout_s: f64,
}

impl Default for MeshConfig {
    fn default() -> Self {
        MeshConfig {
            rate_hz: 400.0,
            heartbeat_hz: 10.0,
            open_timeout_s: 3.0,
        }
    }
}

impl MeshConfig {
    /// Control period [ns].
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.rate_hz) as u64
    }
}

/// Which hardware a process talks to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Backend {
    /// The simulated plant over `qolo/sim/`.
    Sim,
    /// The real hardware.
    Hardware,
}

/// `[sensors]`
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorsConfig {
    /// `sim` or `hardware`.
    pub backend: Backend,
    /// Switch debounce time [ms].
    pub debounce_ms: f64,
    /// Below this voltage a channel reads as open circuit [mV].
    pub open_circuit_below_mv: f64,
    /// At or above this voltage a channel reads as at the rail [mV].
    pub rail_above_mv: f64,
    /// The same raw code this many samples in a row marks a channel frozen.
    pub frozen_after_samples: u32,
    /// No conversion for this long marks every channel invalid (ADC timeout) [ms].
    pub adc_timeout_ms: f64,
    /// A channel whose code spans at most `stuck_band_mv` over `stuck_window_samples`
    /// while at least `stuck_others_moving` other channels span more is stuck [mV].
    pub stuck_band_mv: f64,
    /// Samples in the stuck-sensor window.
    pub stuck_window_samples: u32,
    /// How many other channels must move for a still one to count as stuck.
    pub stuck_others_moving: u32,
    /// `[sensors.adc]`: the ADS1256 chips (hardware backend).
    pub adc: AdcConfig,
    /// `[sensors.gpio]`: the digital input lines (hardware backend).
    pub gpio: GpioConfig,
}

/// `[sensors.adc]`: two Waveshare High-Precision AD/DA boards on one SPI bus, each with its
/// own chip select and DRDY line.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AdcConfig {
    /// spidev device per chip, in chip order (the same bus twice when the chip selects are
    /// GPIO lines).
    pub spi_devices: Vec<String>,
    /// SPI clock [Hz]; the ADS1256 takes at most about 1.92 MHz (CLKIN / 4).
    pub spi_hz: u32,
    /// GPIO character device of the lines below.
    pub gpiochip: String,
    /// Chip-select line per chip (the Waveshare board's CS is a GPIO, BCM 22).
    pub cs_lines: Vec<u32>,
    /// DRDY line per chip (BCM 17 on the Waveshare board).
    pub drdy_lines: Vec<u32>,
    /// Reset line shared by the boards (BCM 18), pulsed low at start.
    pub reset_line: u32,
    /// DRATE code; 0xF0 = 30 kSPS.
    pub drate: u8,
    /// PGA code (gain 2^code), 0..=6.
    pub pga: u8,
    /// Input buffer on.
    pub buffer: bool,
    /// Self-calibration on every change of rate, gain or buffer.
    pub auto_calibration: bool,
    /// (chip, AIN) of each bar channel, in bar order.
    pub channel_map: [[u8; 2]; CHANNELS],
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

impl Default for AdcConfig {
    fn default() -> Self {
        AdcConfig {
            spi_devices: vec!["/dev/spidev2.0".into(), "/dev/spidev2.0".into()],
            spi_hz: 1_920_000,
            gpiochip: "/dev/gpiochip4".into(),
            cs_lines: vec![22, 27],
            drdy_lines: vec![17, 26],
            reset_line: 18,
            drate: 0xF0,
            pga: 0,
            buffer: false,
            auto_calibration: true,
            channel_map: [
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
            ],
        }
    }
}

/// `[sensors.gpio]`: the switch lines, in the order lever locked, standing, sitting, reset,
/// emergency, brake engaged. Wire each so that a broken wire reads as its unsafe state.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GpioConfig {
    /// GPIO character device.
    pub gpiochip: String,
    /// Line offset per input.
    pub lines: [u32; 6],
    /// The input is active (closed, pressed) when its line is low.
    pub active_low: [bool; 6],
}

impl Default for GpioConfig {
    /// Switches to ground with pull-ups (active low; open wire = not active). The emergency
    /// line is a normally-closed loop to ground: open (pressed or broken) = emergency.
    fn default() -> Self {
        GpioConfig {
            gpiochip: "/dev/gpiochip4".into(),
            lines: [5, 6, 13, 19, 20, 21],
            active_low: [true, true, true, true, false, true],
        }
    }
}

impl Default for SensorsConfig {
    fn default() -> Self {
        SensorsConfig {
            backend: Backend::Sim,
            debounce_ms: 10.0,
            open_circuit_below_mv: 20.0,
            rail_above_mv: 4950.0,
            frozen_after_samples: 40,
            adc_timeout_ms: 10.0,
            stuck_band_mv: 0.5,
            stuck_window_samples: 400,
            stuck_others_moving: 3,
            adc: AdcConfig::default(),
            gpio: GpioConfig::default(),
        }
    }
}

/// `[calibration]`: pressure `x_i = max(0, gain_i * (u_i - zero_mv_i))`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CalibrationConfig {
    /// Channel voltage at rest [mV], per channel in bar order.
    pub zero_mv: [f64; CHANNELS],
    /// Gain per channel; 0 takes a channel out of the mapping.
    pub gain: [f64; CHANNELS],
    /// Per-user calibration written by `qolo calibrate`. When the file exists its zero
    /// offsets, gains and region bounds replace the ones here; when it does not, these hold.
    pub file: String,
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
        })?;
        self.calibration.zero_mv = u.zero_mv;
        self.calibration.gain = u.gain;
        self.intent.bounds = u.bounds;
        self.validate()?;
        Ok(self)
    }
}

impl Default for CalibrationConfig {
    /// The original device's calibration (reference/qolo-lasa-2019.md).
    fn default() -> Self {
        CalibrationConfig {
            zero_mv: [
                433.0, 1227.0, 803.0, 314.0, 906.0, 930.0, 1047.0, 195.0, 237.0, 159.0,
            ],
            gain: [0.0, 1.03, 1.07, 1.0, 1.0, 1.0, 1.0, 1.2, 1.35, 0.0],
            file: "/var/lib/qolo/calibration.toml".into(),
        }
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
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub enum Profile {
    /// The original Qolo controller, constants fixed (reference/qolo-lasa-2019.md).
    #[serde(rename = "lasa-2019")]
    Lasa2019,
    /// Same regions, with hysteresis, ramp, low-pass and NaN-proof maths.
    #[serde(rename = "smooth")]
    Smooth,
}

/// `[intent]`. The `lasa-2019` profile uses only `profile` and the fixed original constants.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IntentConfig {
    /// `smooth` or `lasa-2019`.
    pub profile: Profile,
    /// Sensor positions along the bar, per channel [sensor-position units].
    pub positions: [f64; CHANNELS],
    /// Drive pressure at which a gesture activates.
    pub threshold_on: f64,
    /// Drive pressure below which an active gesture releases (hysteresis; < threshold_on).
    pub threshold_off: f64,
    /// Drive pressure at which the speed reaches its maximum (> threshold_on).
    pub pressure_full: f64,
    /// Centre sensors below this pressure count as released for the backward gesture.
    pub backward_release: f64,
    /// Region bounds along the bar, left outer, left inner, right inner, right outer.
    pub bounds: [f64; 4],
    /// Top forward speed [m/s].
    pub v_max_mps: f64,
    /// Top backward speed [m/s], positive (<= v_max_mps).
    pub v_back_mps: f64,
    /// Top yaw rate [rad/s].
    pub omega_max_radps: f64,
    /// Low-pass cut-off on the output [Hz].
    pub cutoff_hz: f64,
    /// Pressure a relaxed upper body adds on the band per m/s^2 the base slows down, in
    /// calibrated units (`smooth` only; 0: off). The smooth profile takes it off every channel
    /// while the base, following the intent through `safety.a_max_mps2`, slows down: braking
    /// pressure is not a lean, and must not drive the base on.
    pub brake_pressure_per_mps2: f64,
}

impl Default for IntentConfig {
    fn default() -> Self {
        IntentConfig {
            profile: Profile::Smooth,
            positions: [
                -3.125, -2.5, -1.875, -1.25, -0.625, 0.625, 1.25, 1.875, 2.5, 3.125,
            ],
            threshold_on: 700.0,
            threshold_off: 550.0,
            pressure_full: 2500.0,
            backward_release: 300.0,
            bounds: [-1.5, -0.7, 0.7, 1.5],
            v_max_mps: 0.8,
            v_back_mps: 0.3,
            omega_max_radps: 1.0,
            cutoff_hz: 4.0,
            brake_pressure_per_mps2: 170.0,
        }
    }
}

/// `[safety]`
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyConfig {
    /// Deceleration of a controlled stop [m/s^2] (at most 1.5).
    pub a_stop_mps2: f64,
    /// Yaw deceleration of a controlled stop [rad/s^2].
    pub alpha_stop_radps2: f64,
    /// Acceleration limit while driving [m/s^2].
    pub a_max_mps2: f64,
    /// Yaw acceleration limit while driving [rad/s^2].
    pub alpha_max_radps2: f64,
    /// Forward speed limit [m/s].
    pub v_max_mps: f64,
    /// Backward speed limit [m/s], positive.
    pub v_back_mps: f64,
    /// Yaw rate limit [rad/s].
    pub omega_max_radps: f64,
    /// Neutral intent must be held this long before arming [s].
    pub neutral_hold_s: f64,
    /// Intent below this speed counts as neutral [m/s].
    pub neutral_v_mps: f64,
    /// Intent below this yaw rate counts as neutral [rad/s].
    pub neutral_omega_radps: f64,
    /// Any input older than this is missing [ms].
    pub stale_ms: f64,
    /// Deceleration of a quick stop (emergency input) [m/s^2]: the most a standing user is
    /// asked to bear, at least `a_stop_mps2` and at most 1.5.
    pub quick_stop_mps2: f64,
    /// Neither end-switch closed for longer than this is a fault [s]: above every transition
    /// of the plant's user population (the study's 7.13 +/- 2.7 s up, 6.7 +/- 1.9 s down),
    /// short enough to catch a jammed exoskeleton.
    pub max_transition_s: f64,
    /// Brake feedback may disagree with the commanded brake this long (engage time plus
    /// debounce) before it is a fault [ms].
    pub brake_mismatch_ms: f64,
    /// Commanded and measured speed of a wheel may differ by this much [m/s]...
    pub wheel_divergence_mps: f64,
    /// ...for this long before it is a fault [ms].
    pub wheel_divergence_ms: f64,
    /// Drive pressure at or above this means the user touches the torso band; 0 turns the
    /// presence check off.
    pub contact_pressure: f64,
    /// No torso contact for this long while standing: the user has left; brakes engage [s].
    pub user_absent_s: f64,
    /// Brake-release output: `sim` (the plant's brake line) or `hardware` (GPIO).
    pub brake: Backend,
    /// The brake-release line on the board, for `brake = "hardware"`.
    pub brake_line: BrakeLineConfig,
}

/// `[safety.brake_line]`: the release line is a keep-alive square wave into a retriggerable
/// monostable that enables the brake coil (deploy/README.md, "The brake line").
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BrakeLineConfig {
    /// GPIO character device.
    pub gpiochip: String,
    /// Line offset of the release output.
    pub release_line: u32,
    /// The monostable's pulse width on the board [ms]: the brakes engage this long after the
    /// last rising edge. The loop makes one every two periods, so it must be longer than that.
    pub pulse_ms: f64,
}

impl Default for BrakeLineConfig {
    fn default() -> Self {
        BrakeLineConfig {
            gpiochip: "/dev/gpiochip4".into(),
            // BCM 16: free on the header (the AD/DA boards use 17, 18, 22, 23, 26, 27)
            release_line: 16,
            pulse_ms: 6.0,
        }
    }
}

impl Default for SafetyConfig {
    fn default() -> Self {
        SafetyConfig {
            a_stop_mps2: 1.0,
            alpha_stop_radps2: 2.0,
            a_max_mps2: 0.8,
            alpha_max_radps2: 2.0,
            v_max_mps: 1.0,
            v_back_mps: 0.4,
            omega_max_radps: 1.2,
            neutral_hold_s: 0.5,
            neutral_v_mps: 0.02,
            neutral_omega_radps: 0.05,
            stale_ms: 10.0,
            quick_stop_mps2: 1.5,
            max_transition_s: 30.0,
            brake_mismatch_ms: 100.0,
            wheel_divergence_mps: 0.2,
            wheel_divergence_ms: 300.0,
            contact_pressure: 50.0,
            user_absent_s: 1.0,
            brake: Backend::Sim,
            brake_line: BrakeLineConfig::default(),
        }
    }
}

/// Wheel bus protocol.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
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
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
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

/// `[motor]`
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MotorConfig {
    /// `sim` (the sim bus) or `hardware` (SocketCAN on `interface`).
    pub backend: Backend,
    /// SocketCAN interface of the wheel bus.
    pub interface: String,
    /// Wheel bus protocol.
    pub profile: CanProfile,
    /// CANopen node id of the left drive (1..=127).
    pub node_left: u8,
    /// CANopen node id of the right drive (1..=127).
    pub node_right: u8,
    /// Our own node id for the heartbeat we produce (1..=127).
    pub master_node: u8,
    /// Wheel radius [m].
    pub wheel_radius_m: f64,
    /// Motor revolutions per wheel revolution.
    pub gear_ratio: f64,
    /// Half the distance between the wheels [m].
    pub half_track_m: f64,
    /// Motor rpm per unit of the drive's target velocity object (0x60FF).
    pub rpm_per_unit: f64,
    /// Acceleration limit at the wheels [m/s^2] (>= safety.a_stop_mps2).
    pub a_max_mps2: f64,
    /// Yaw acceleration limit [rad/s^2].
    pub alpha_max_radps2: f64,
    /// A drive command older than this makes the motor ramp to zero on its own [ms].
    pub watchdog_ms: f64,
    /// Deceleration of that ramp [m/s^2].
    pub watchdog_decel_mps2: f64,
    /// Wheel feedback older than this is stale [ms].
    pub feedback_stale_ms: f64,
    /// CiA 402 velocity mode: `csv` (cyclic synchronous) or `pv` (profile velocity).
    pub velocity_mode: VelocityMode,
    /// Deceleration of the drives' own quick stop (0x6085) [m/s^2].
    pub quick_stop_decel_mps2: f64,
    /// Top ground speed of either wheel [m/s]: the motor clamps every target to it and writes
    /// it into the drives as their max motor speed (0x6080), so neither side exceeds it.
    pub v_max_mps: f64,
    /// Period of the heartbeat we produce [ms].
    pub heartbeat_ms: f64,
    /// Consumer heartbeat time written into the drives (0x1016): they stop by themselves when
    /// our heartbeat is missing this long [ms].
    pub drive_consumer_ms: f64,
    /// Producer heartbeat period written into the drives (0x1017) [ms].
    pub drive_heartbeat_ms: f64,
    /// A drive whose heartbeat is missing this long is lost and started over [ms].
    pub drive_heartbeat_timeout_ms: f64,
    /// Bit rate of the wheel bus [bit/s]; deploy/ brings the interface up with it.
    pub bitrate: u32,
    /// Automatic restart of the controller after bus-off [ms] (0: never); motion never
    /// resumes by itself after one.
    pub restart_ms: u32,
    /// Writes every frame sent and received to this file in candump log format ("": off).
    pub candump: String,
}

impl Default for MotorConfig {
    fn default() -> Self {
        MotorConfig {
            backend: Backend::Sim,
            interface: "can0".into(),
            profile: CanProfile::Cia402,
            node_left: 1,
            node_right: 2,
            master_node: 0x7E,
            wheel_radius_m: 0.152,
            gear_ratio: 12.64,
            half_track_m: 0.274,
            rpm_per_unit: 1.0,
            a_max_mps2: 1.5,
            alpha_max_radps2: 4.0,
            watchdog_ms: 10.0,
            watchdog_decel_mps2: 1.0,
            feedback_stale_ms: 10.0,
            velocity_mode: VelocityMode::CyclicSyncVelocity,
            quick_stop_decel_mps2: 1.5,
            v_max_mps: 1.5,
            heartbeat_ms: 10.0,
            drive_consumer_ms: 50.0,
            drive_heartbeat_ms: 100.0,
            drive_heartbeat_timeout_ms: 300.0,
            bitrate: 500_000,
            restart_ms: 100,
            candump: String::new(),
        }
    }
}

/// `[sim]`
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Time constant of the simulated drives' speed response [s].
    pub drive_tau_s: f64,
    /// A drive stops by itself when the master is silent this long [ms].
    pub drive_timeout_ms: f64,
    /// Deceleration of a drive's own stop when it faults or loses its master (its fault
    /// reaction, on its current limit) [m/s^2].
    pub drive_quick_stop_mps2: f64,
    /// Brakes engage when the release line is not refreshed within this time [ms].
    pub brake_hold_ms: f64,
    /// Deceleration of a wheel held by its brake [m/s^2].
    pub brake_decel_mps2: f64,
    /// Seed of the plant's noise.
    pub seed: u64,
    /// The user the plant carries: 0 is the paper's mean user (the study's means), any other
    /// value a draw from the study's distributions with this seed. A scenario may name its own.
    pub user_seed: u64,
    /// Mass of the device without its user [kg] (paper section III: 36 kg).
    pub device_mass_kg: f64,
    /// Torque each wheel motor gives at most, at the wheel [Nm]: its current limit.
    pub wheel_torque_max_nm: f64,
    /// Slope of the ground, uphill ahead positive [deg]. A scenario may set its own.
    pub slope_deg: f64,
    /// Torso band: each cell's voltage with nothing pressing on it [mV], bar order.
    pub band_offset_mv: [f64; CHANNELS],
    /// Torso band: the pressure at which a cell's divider gives half its span [N/cm^2].
    pub band_half_ncm2: [f64; CHANNELS],
    /// Torso band: the dividers' supply, which a cell approaches when pressed hard [mV].
    pub band_supply_mv: f64,
    /// Torso band: amplitude of the voltage noise [mV].
    pub band_noise_mv: f64,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            drive_tau_s: 0.02,
            drive_timeout_ms: 50.0,
            drive_quick_stop_mps2: 3.0,
            brake_hold_ms: 20.0,
            brake_decel_mps2: 4.0,
            seed: 1,
            user_seed: 1,
            device_mass_kg: 36.0,
            wheel_torque_max_nm: 40.0,
            slope_deg: 0.0,
            // The band the shipped [calibration] was made for (sim/src/band.rs): offsets at
            // its zeros; halves such that its gains equalise every cell from relaxed to the
            // drive lean (0.128 N/cm^2 more); a supply below sensors.rail_above_mv.
            band_offset_mv: [
                433.0, 1227.0, 803.0, 314.0, 906.0, 930.0, 1047.0, 195.0, 237.0, 159.0,
            ],
            band_half_ncm2: [
                0.247, 0.187, 0.24, 0.258, 0.206, 0.204, 0.193, 0.35, 0.406, 0.271,
            ],
            band_supply_mv: 4900.0,
            band_noise_mv: 4.0,
        }
    }
}

/// `[logger]`
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoggerConfig {
    /// Record at all.
    pub enabled: bool,
    /// Directory of the MCAP files (relative to the working directory).
    pub dir: String,
    /// Stop recording (and say so) when less than this is free on the disk [MB].
    pub min_free_mb: u64,
    /// Start a new file when the current one holds this much [MB].
    pub rotate_mb: u64,
    /// Start a new file when the current one is this old [s].
    pub rotate_s: f64,
    /// Delete the oldest files of a recording while it takes more than this [MB]; 0 keeps all.
    pub keep_mb: u64,
}

impl Default for LoggerConfig {
    fn default() -> Self {
        LoggerConfig {
            enabled: true,
            dir: "logs".into(),
            min_free_mb: 200,
            rotate_mb: 1000,
            rotate_s: 600.0,
            keep_mb: 20_000,
        }
    }
}

/// Rule helpers; each returns the error naming the key.
struct Check {
    errors: Vec<ConfigError>,
}

impl Check {
    fn fail(&mut self, key: &str, rule: String) {
        self.errors.push(ConfigError {
            key: key.into(),
            rule,
        });
    }
    fn range(&mut self, key: &str, v: f64, lo: f64, hi: f64) {
        if !v.is_finite() {
            self.fail(key, format!("must be a finite number, got {v}"));
        } else if v < lo || v > hi {
            self.fail(key, format!("must be within [{lo}, {hi}], got {v}"));
        }
    }
    fn less(&mut self, key_a: &str, a: f64, key_b: &str, b: f64) {
        if a.is_finite() && b.is_finite() && a >= b {
            self.fail(key_a, format!("= {a} must be below {key_b} = {b}"));
        }
    }
    fn at_most(&mut self, key_a: &str, a: f64, key_b: &str, b: f64) {
        if a.is_finite() && b.is_finite() && a > b {
            self.fail(key_a, format!("= {a} must not exceed {key_b} = {b}"));
        }
    }
}

impl Config {
    /// Parses and validates the text of a config file.
    pub fn from_toml_str(text: &str) -> Result<Config, ConfigError> {
        let cfg: Config = toml::from_str(text).map_err(|e| ConfigError {
            key: String::new(),
            rule: one_line(&e),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks ranges and cross-field rules; the first broken rule is returned.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let mut c = Check { errors: Vec::new() };
        let m = &self.mesh;
        c.range("mesh.rate_hz", m.rate_hz, 50.0, 1000.0);
        c.range("mesh.heartbeat_hz", m.heartbeat_hz, 1.0, 50.0);
        c.range("mesh.open_timeout_s", m.open_timeout_s, 0.1, 60.0);
        let r = &self.realtime;
        for (key, p) in [
            ("realtime.sensors_priority", r.sensors_priority),
            ("realtime.intent_priority", r.intent_priority),
            ("realtime.safety_priority", r.safety_priority),
            ("realtime.motor_priority", r.motor_priority),
        ] {
            if !(1..=99).contains(&p) {
                c.fail(
                    key,
                    format!("must be a SCHED_FIFO priority within [1, 99], got {p}"),
                );
            }
        }
        if let Some(cpu) = r.cpus.iter().find(|c| **c >= 1024) {
            c.fail(
                "realtime.cpus",
                format!("CPU numbers are below 1024, got {cpu}"),
            );
        }

        let s = &self.sensors;
        c.range("sensors.debounce_ms", s.debounce_ms, 0.0, 100.0);
        c.range(
            "sensors.open_circuit_below_mv",
            s.open_circuit_below_mv,
            0.0,
            1000.0,
        );
        c.range("sensors.rail_above_mv", s.rail_above_mv, 1000.0, 5000.0);
        c.range("sensors.adc_timeout_ms", s.adc_timeout_ms, 1.0, 100.0);
        c.range("sensors.stuck_band_mv", s.stuck_band_mv, 0.0, 100.0);
        if s.stuck_window_samples < 10 || s.stuck_others_moving == 0 {
            c.fail(
                "sensors.stuck_window_samples",
                format!(
                    "must be at least 10 (got {}), with stuck_others_moving at least 1 (got {})",
                    s.stuck_window_samples, s.stuck_others_moving
                ),
            );
        }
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
        if !(10_000..=1_920_000).contains(&a.spi_hz) {
            c.fail(
                "sensors.adc.spi_hz",
                format!(
                    "must be within [10000, 1920000] (CLKIN / 4), got {}",
                    a.spi_hz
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
        if a.pga > 6 {
            c.fail(
                "sensors.adc.pga",
                format!("must be 0..=6 (gain 1..64), got {}", a.pga),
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
        if s.frozen_after_samples < 2 {
            c.fail(
                "sensors.frozen_after_samples",
                format!("must be at least 2, got {}", s.frozen_after_samples),
            );
        }

        for (i, (z, k)) in self
            .calibration
            .zero_mv
            .iter()
            .zip(self.calibration.gain.iter())
            .enumerate()
        {
            c.range(&format!("calibration.zero_mv[{i}]"), *z, 0.0, 5000.0);
            c.range(&format!("calibration.gain[{i}]"), *k, 0.0, 100.0);
        }

        let n = &self.intent;
        for (i, p) in n.positions.iter().enumerate() {
            c.range(&format!("intent.positions[{i}]"), *p, -100.0, 100.0);
        }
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
        c.range("intent.threshold_on", n.threshold_on, 1.0, 1e6);
        c.range("intent.threshold_off", n.threshold_off, 0.0, 1e6);
        c.range("intent.pressure_full", n.pressure_full, 1.0, 1e6);
        c.range("intent.backward_release", n.backward_release, 0.0, 1e6);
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
        for (i, b) in n.bounds.iter().enumerate() {
            c.range(&format!("intent.bounds[{i}]"), *b, -100.0, 100.0);
        }
        let [pl2, pl1, pr1, pr2] = n.bounds;
        if !(pl2 < pl1 && pl1 < 0.0 && 0.0 < pr1 && pr1 < pr2) {
            c.fail(
                "intent.bounds",
                format!(
                    "must be [left outer < left inner < 0 < right inner < right outer], got {:?}",
                    n.bounds
                ),
            );
        }
        c.range("intent.v_max_mps", n.v_max_mps, 0.0, 2.0);
        c.range("intent.v_back_mps", n.v_back_mps, 0.0, 2.0);
        c.range("intent.omega_max_radps", n.omega_max_radps, 0.0, 5.0);
        c.range("intent.cutoff_hz", n.cutoff_hz, 0.1, 100.0);
        c.range(
            "intent.brake_pressure_per_mps2",
            n.brake_pressure_per_mps2,
            0.0,
            5000.0,
        );
        c.at_most(
            "intent.v_back_mps",
            n.v_back_mps,
            "intent.v_max_mps",
            n.v_max_mps,
        );

        let f = &self.safety;
        c.range("safety.a_stop_mps2", f.a_stop_mps2, 0.1, 1.5);
        c.range("safety.alpha_stop_radps2", f.alpha_stop_radps2, 0.1, 10.0);
        c.range("safety.a_max_mps2", f.a_max_mps2, 0.05, 3.0);
        c.range("safety.alpha_max_radps2", f.alpha_max_radps2, 0.05, 10.0);
        c.range("safety.v_max_mps", f.v_max_mps, 0.0, 2.0);
        c.range("safety.v_back_mps", f.v_back_mps, 0.0, 2.0);
        c.range("safety.omega_max_radps", f.omega_max_radps, 0.0, 5.0);
        c.range("safety.neutral_hold_s", f.neutral_hold_s, 0.1, 10.0);
        c.range("safety.neutral_v_mps", f.neutral_v_mps, 0.0, 0.2);
        c.range(
            "safety.neutral_omega_radps",
            f.neutral_omega_radps,
            0.0,
            0.5,
        );
        c.range("safety.stale_ms", f.stale_ms, 1.0, 100.0);
        c.range("safety.quick_stop_mps2", f.quick_stop_mps2, 0.1, 1.5);
        c.at_most(
            "safety.a_stop_mps2",
            f.a_stop_mps2,
            "safety.quick_stop_mps2",
            f.quick_stop_mps2,
        );
        c.range("safety.max_transition_s", f.max_transition_s, 0.5, 60.0);
        c.range(
            "safety.brake_mismatch_ms",
            f.brake_mismatch_ms,
            10.0,
            5000.0,
        );
        c.range(
            "safety.wheel_divergence_mps",
            f.wheel_divergence_mps,
            0.01,
            2.0,
        );
        c.range(
            "safety.wheel_divergence_ms",
            f.wheel_divergence_ms,
            10.0,
            5000.0,
        );
        c.range("safety.contact_pressure", f.contact_pressure, 0.0, 10000.0);
        c.range("safety.user_absent_s", f.user_absent_s, 0.1, 60.0);
        c.at_most(
            "safety.v_back_mps",
            f.v_back_mps,
            "safety.v_max_mps",
            f.v_max_mps,
        );
        let period_ms = 1e3 / m.rate_hz;
        if f.stale_ms.is_finite() && period_ms.is_finite() && f.stale_ms < 2.0 * period_ms {
            c.fail(
                "safety.stale_ms",
                format!(
                    "= {} must be at least two control periods ({:.2} ms at mesh.rate_hz = {})",
                    f.stale_ms,
                    2.0 * period_ms,
                    m.rate_hz
                ),
            );
        }

        let b = &f.brake_line;
        c.range("safety.brake_line.pulse_ms", b.pulse_ms, 1.0, 50.0);
        if b.pulse_ms.is_finite() && period_ms.is_finite() && b.pulse_ms <= 2.0 * period_ms {
            c.fail(
                "safety.brake_line.pulse_ms",
                format!(
                    "= {} must be longer than two control periods ({:.2} ms at mesh.rate_hz = {}): \
                     the release line makes a rising edge every two periods",
                    b.pulse_ms,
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
        // Every line of a chip has one user: a line claimed twice stops the second process at
        // start (EBUSY), and wired twice it would let one signal drive another (an ADC's
        // data-ready pulses retriggering the brake timer, say).
        let a = &self.sensors.adc;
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

        let o = &self.motor;
        if o.interface.is_empty() || o.interface.len() > 15 {
            c.fail(
                "motor.interface",
                format!(
                    "must be a network interface name of 1 to 15 characters, got {:?}",
                    o.interface
                ),
            );
        }
        for (key, id) in [
            ("motor.node_left", o.node_left),
            ("motor.node_right", o.node_right),
            ("motor.master_node", o.master_node),
        ] {
            if !(1..=127).contains(&id) {
                c.fail(
                    key,
                    format!("must be a CANopen node id in [1, 127], got {id}"),
                );
            }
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
        c.range("motor.wheel_radius_m", o.wheel_radius_m, 0.01, 1.0);
        c.range("motor.gear_ratio", o.gear_ratio, 0.01, 1000.0);
        c.range("motor.half_track_m", o.half_track_m, 0.01, 2.0);
        c.range("motor.rpm_per_unit", o.rpm_per_unit, 1e-6, 1e6);
        c.range("motor.a_max_mps2", o.a_max_mps2, 0.1, 5.0);
        c.range("motor.alpha_max_radps2", o.alpha_max_radps2, 0.1, 20.0);
        c.range("motor.watchdog_ms", o.watchdog_ms, 1.0, 100.0);
        c.range("motor.watchdog_decel_mps2", o.watchdog_decel_mps2, 0.1, 5.0);
        c.range("motor.feedback_stale_ms", o.feedback_stale_ms, 1.0, 100.0);
        c.range(
            "motor.quick_stop_decel_mps2",
            o.quick_stop_decel_mps2,
            0.1,
            5.0,
        );
        c.range("motor.v_max_mps", o.v_max_mps, 0.1, 3.0);
        // Leaving ramps from the top speed on the quick stop ramp, within the 3 s a process is
        // given to stop (qolo up, systemd TimeoutStopSec).
        let leave_s = o.v_max_mps / o.quick_stop_decel_mps2;
        if leave_s.is_finite() && leave_s > 2.0 {
            c.fail(
                "motor.v_max_mps",
                format!(
                    "= {} at motor.quick_stop_decel_mps2 = {} takes {leave_s:.1} s to stop; at most 2 s, or a stopping motor process is killed before its wheels are at rest",
                    o.v_max_mps, o.quick_stop_decel_mps2
                ),
            );
        }
        if o.v_max_mps.is_finite() && f.v_max_mps.is_finite() && o.v_max_mps < f.v_max_mps {
            c.fail(
                "motor.v_max_mps",
                format!(
                    "= {} must be at least safety.v_max_mps = {}, or the motor would clip a speed the supervisor allows",
                    o.v_max_mps, f.v_max_mps
                ),
            );
        }
        c.range("motor.heartbeat_ms", o.heartbeat_ms, 5.0, 1000.0);
        c.range("motor.drive_consumer_ms", o.drive_consumer_ms, 10.0, 1000.0);
        c.range(
            "motor.drive_heartbeat_ms",
            o.drive_heartbeat_ms,
            10.0,
            1000.0,
        );
        c.range(
            "motor.drive_heartbeat_timeout_ms",
            o.drive_heartbeat_timeout_ms,
            20.0,
            5000.0,
        );
        // A drive must hear at least two of our heartbeats within its consumer time, and we
        // at least two of its own within ours: one lost frame is no stop.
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
        ] {
            if period.is_finite() && limit.is_finite() && 2.0 * period > limit {
                c.fail(
                    key,
                    format!("= {period} must be at most half of {limit_key} = {limit}, or one lost heartbeat stops the wheels"),
                );
            }
        }
        if !(10_000..=1_000_000).contains(&o.bitrate) {
            c.fail(
                "motor.bitrate",
                format!(
                    "must be a CAN bit rate in [10000, 1000000] bit/s, got {}",
                    o.bitrate
                ),
            );
        }
        if o.restart_ms > 60_000 {
            c.fail(
                "motor.restart_ms",
                format!("must be within [0, 60000] ms, got {}", o.restart_ms),
            );
        }
        if o.a_max_mps2.is_finite() && f.a_stop_mps2.is_finite() && o.a_max_mps2 < f.a_stop_mps2 {
            c.fail(
                "motor.a_max_mps2",
                format!(
                    "= {} must be at least safety.a_stop_mps2 = {}, or the motor would slow down a controlled stop",
                    o.a_max_mps2, f.a_stop_mps2
                ),
            );
        }

        let p = &self.sim;
        c.range("sim.drive_tau_s", p.drive_tau_s, 0.001, 1.0);
        c.range("sim.drive_timeout_ms", p.drive_timeout_ms, 5.0, 1000.0);
        c.range(
            "sim.drive_quick_stop_mps2",
            p.drive_quick_stop_mps2,
            0.1,
            20.0,
        );
        c.range("sim.brake_hold_ms", p.brake_hold_ms, 1.0, 1000.0);
        c.range("sim.brake_decel_mps2", p.brake_decel_mps2, 0.1, 20.0);
        c.range("sim.device_mass_kg", p.device_mass_kg, 10.0, 200.0);
        c.range("sim.wheel_torque_max_nm", p.wheel_torque_max_nm, 1.0, 500.0);
        c.range("sim.slope_deg", p.slope_deg, -20.0, 20.0);
        c.range("sim.band_supply_mv", p.band_supply_mv, 1000.0, 5000.0);
        for (i, (o, h)) in p.band_offset_mv.iter().zip(&p.band_half_ncm2).enumerate() {
            c.range(&format!("sim.band_offset_mv[{i}]"), *o, 0.0, 5000.0);
            c.less(
                &format!("sim.band_offset_mv[{i}]"),
                *o,
                "sim.band_supply_mv",
                p.band_supply_mv,
            );
            c.range(&format!("sim.band_half_ncm2[{i}]"), *h, 0.001, 10.0);
        }
        c.range("sim.band_noise_mv", p.band_noise_mv, 0.0, 100.0);

        if self.logger.dir.is_empty() {
            c.fail("logger.dir", "must not be empty".into());
        }
        let l = &self.logger;
        c.range("logger.rotate_mb", l.rotate_mb as f64, 1.0, 1e6);
        c.range("logger.rotate_s", l.rotate_s, 1.0, 86400.0);
        c.range("logger.keep_mb", l.keep_mb as f64, 0.0, 1e9);

        match c.errors.into_iter().next() {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }
}

/// toml's errors span several lines with a source excerpt; keep the message and the position.
fn one_line(e: &toml::de::Error) -> String {
    let msg = e.message().trim().replace('\n', " ");
    match e.span() {
        Some(span) => format!("{msg} (at byte {})", span.start),
        None => msg,
    }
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
