//! Sensor acquisition's pure core: raw ADC codes and digital lines in, calibrated pressures
//! with per-channel health and debounced switches out. Invalid channels are marked, never
//! silently replaced by zero.
#![forbid(unsafe_code)]
#![deny(missing_docs)]

pub mod ads1256;
pub mod ads1256_emu;
pub mod backend;
pub mod edge;
pub mod sweep;
pub mod throttle;
pub mod wait;

use qolo_config::{CalibrationConfig, SensorsConfig, CHANNELS};
use qolo_msg::{ChannelFault, Header, SwitchBit, Switches, TorsoSample};

/// ADS1256 at PGA 1 with a 2.5 V reference: +-5 V full scale over 2^23 codes.
pub const MV_PER_CODE: f64 = 5000.0 / 8_388_608.0;

/// Signed 24-bit code to millivolts.
pub fn code_to_mv(code: i32) -> f64 {
    f64::from(code) * MV_PER_CODE
}

/// Millivolts to the code the ADC would produce (rounded, saturated to 24 bits).
pub fn mv_to_code(mv: f64) -> i32 {
    if mv.is_nan() {
        return 0;
    }
    (mv / MV_PER_CODE).round().clamp(-8_388_608.0, 8_388_607.0) as i32
}

/// The digital lines as read (after polarity), before debounce.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Lines {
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
    /// Brake feedback: engaged.
    pub brake_engaged: bool,
}

/// Number of digital input lines.
pub const LINES: usize = 6;

impl Lines {
    /// The lines from their electrical levels (true = high), in the order lever locked,
    /// standing, sitting, reset, emergency, brake engaged; `active_low` per line.
    pub fn from_levels(levels: [bool; LINES], active_low: &[bool; LINES]) -> Lines {
        Lines::from_bits(std::array::from_fn(|i| {
            levels.get(i).copied().unwrap_or(false) != active_low.get(i).copied().unwrap_or(false)
        }))
    }

    /// Every input in its unsafe state: what unreadable lines are taken to say.
    pub fn unsafe_state() -> Lines {
        Lines::from_bits(UNSAFE)
    }

    fn from_bits(bits: [bool; LINES]) -> Lines {
        let [lever_locked, standing, sitting, reset, emergency, brake_engaged] = bits;
        Lines {
            lever_locked,
            standing,
            sitting,
            reset,
            emergency,
            brake_engaged,
        }
    }

    fn bits(&self) -> [bool; LINES] {
        [
            self.lever_locked,
            self.standing,
            self.sitting,
            self.reset,
            self.emergency,
            self.brake_engaged,
        ]
    }
}

/// The state lines start in, and fall back to: the unsafe reading of every input (brake
/// feedback: released, which the supervisor must see contradicted before it trusts it).
const UNSAFE: [bool; LINES] = [false, false, false, false, true, false];

/// Acquisition state: frozen-code counters and the debouncers.
#[derive(Debug, Clone)]
pub struct Acquisition {
    sensors: SensorsConfig,
    calibration: CalibrationConfig,
    last_code: [Option<i32>; CHANNELS],
    same_count: [u32; CHANNELS],
    debounced: [bool; LINES],
    candidate: [bool; LINES],
    candidate_since_ns: [u64; LINES],
    window: Window,
}

/// The stuck-sensor window: each channel's span over a block of samples.
#[derive(Debug, Clone)]
struct Window {
    min_mv: [f64; CHANNELS],
    max_mv: [f64; CHANNELS],
    samples: u32,
    /// Judged stuck at the end of the last block; holds until a block shows it moving.
    stuck: [bool; CHANNELS],
}

impl Window {
    fn new() -> Window {
        Window {
            min_mv: [f64::INFINITY; CHANNELS],
            max_mv: [f64::NEG_INFINITY; CHANNELS],
            samples: 0,
            stuck: [false; CHANNELS],
        }
    }

    /// Adds one sweep; at the end of a block, judges which channels stood still while at
    /// least `others` other channels moved more than `band_mv`.
    fn add(&mut self, mv: &[f64; CHANNELS], s: &SensorsConfig) {
        for ((lo, hi), &v) in self.min_mv.iter_mut().zip(self.max_mv.iter_mut()).zip(mv) {
            if v.is_finite() {
                *lo = lo.min(v);
                *hi = hi.max(v);
            }
        }
        self.samples += 1;
        if self.samples < s.stuck_window_samples {
            return;
        }
        let span = |i: usize| match (self.min_mv.get(i), self.max_mv.get(i)) {
            (Some(lo), Some(hi)) if hi >= lo => hi - lo,
            _ => f64::NAN,
        };
        let n_moving = (0..CHANNELS).filter(|&i| span(i) > s.stuck_band_mv).count() as u32;
        for (i, stuck) in self.stuck.iter_mut().enumerate() {
            let still = span(i) <= s.stuck_band_mv;
            *stuck = still && n_moving >= s.stuck_others_moving;
        }
        *self = Window {
            stuck: self.stuck,
            ..Window::new()
        };
    }
}

impl Acquisition {
    /// Acquisition with every switch in its unsafe state until debounced.
    pub fn new(sensors: SensorsConfig, calibration: CalibrationConfig) -> Acquisition {
        Acquisition {
            sensors,
            calibration,
            last_code: [None; CHANNELS],
            same_count: [0; CHANNELS],
            debounced: UNSAFE,
            candidate: UNSAFE,
            candidate_since_ns: [0; LINES],
            window: Window::new(),
        }
    }

    /// Converts and checks one sweep of raw codes.
    pub fn torso(&mut self, codes: &[i32; CHANNELS]) -> TorsoSample {
        let mut t = TorsoSample {
            header: Header::default(),
            raw_code: *codes,
            ..TorsoSample::default()
        };
        let s = &self.sensors;
        for i in 0..CHANNELS {
            let (Some(&code), Some(last), Some(same)) = (
                codes.get(i),
                self.last_code.get_mut(i),
                self.same_count.get_mut(i),
            ) else {
                continue;
            };
            *same = if *last == Some(code) {
                same.saturating_add(1)
            } else {
                1
            };
            *last = Some(code);
            let mv = code_to_mv(code);
            let fault = if !mv.is_finite() {
                ChannelFault::NonFinite
            } else if mv < s.open_circuit_below_mv {
                ChannelFault::OpenCircuit
            } else if mv >= s.rail_above_mv {
                ChannelFault::Rail
            } else if *same >= s.frozen_after_samples {
                ChannelFault::Frozen
            } else if self.window.stuck.get(i).copied().unwrap_or(false) {
                ChannelFault::Stuck
            } else {
                ChannelFault::None
            };
            let p = self.calibration.pressure(i, mv);
            if let (Some(v), Some(pr), Some(f)) = (
                t.voltage_mv.get_mut(i),
                t.pressure.get_mut(i),
                t.channel_fault.get_mut(i),
            ) {
                *v = mv;
                *pr = p;
                *f = fault as u8;
            }
            if fault == ChannelFault::None && p.is_finite() {
                t.valid_mask |= 1 << i;
            }
        }
        self.window.add(&t.voltage_mv, &self.sensors);
        t
    }

    /// Debounces one reading of the lines at `now_ns`: a line changes only after it read the
    /// same for `debounce_ms`.
    pub fn switches(&mut self, lines: &Lines, now_ns: u64) -> Switches {
        let debounce_ns = (self.sensors.debounce_ms * 1e6) as u64;
        let raw = lines.bits();
        let mut raw_bits = 0u8;
        for (i, &r) in raw.iter().enumerate() {
            raw_bits |= u8::from(r) << i;
            let (Some(cand), Some(since), Some(deb)) = (
                self.candidate.get_mut(i),
                self.candidate_since_ns.get_mut(i),
                self.debounced.get_mut(i),
            ) else {
                continue;
            };
            if *cand != r {
                *cand = r;
                *since = now_ns;
            }
            if now_ns.saturating_sub(*since) >= debounce_ns {
                *deb = *cand;
            }
        }
        let d = self.debounced;
        Switches {
            header: Header::default(),
            lever_locked: d[SwitchBit::LeverLocked as usize],
            standing: d[SwitchBit::Standing as usize],
            sitting: d[SwitchBit::Sitting as usize],
            reset: d[SwitchBit::Reset as usize],
            emergency: d[SwitchBit::Emergency as usize],
            brake_engaged: d[SwitchBit::BrakeEngaged as usize],
            raw_bits,
            ..Switches::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn acq() -> Acquisition {
        Acquisition::new(SensorsConfig::default(), CalibrationConfig::default())
    }

    #[test]
    fn codes_convert_to_millivolts_and_back() {
        assert_eq!(mv_to_code(code_to_mv(123_456)), 123_456);
        assert_eq!(mv_to_code(1e9), 8_388_607);
        assert_eq!(mv_to_code(f64::NAN), 0);
    }

    #[test]
    fn healthy_channels_are_valid_and_calibrated() {
        let mut a = acq();
        let codes = [mv_to_code(1314.0); CHANNELS];
        let t = a.torso(&codes);
        assert_eq!(t.raw_code, codes, "the raw codes travel with the sample");
        assert_eq!(t.valid_mask, 0x3FF);
        assert!((t.pressure[3] - 1000.0).abs() < 0.01, "{}", t.pressure[3]);
        assert_eq!(t.pressure[0], 0.0); // gain 0
    }

    #[test]
    fn open_circuit_and_rail_are_marked_invalid() {
        let mut a = acq();
        let mut codes = [mv_to_code(1000.0); CHANNELS];
        codes[2] = mv_to_code(1.0);
        codes[7] = mv_to_code(4999.0);
        let t = a.torso(&codes);
        assert_eq!(t.valid_mask, 0x3FF & !(1 << 2) & !(1 << 7));
        assert_eq!(t.channel_fault[2], ChannelFault::OpenCircuit as u8);
        assert_eq!(t.channel_fault[7], ChannelFault::Rail as u8);
    }

    #[test]
    fn a_frozen_code_is_marked_after_the_configured_count() {
        let mut a = acq();
        let n = SensorsConfig::default().frozen_after_samples;
        let mut t = TorsoSample::default();
        for k in 0..n {
            let mut codes = [mv_to_code(1000.0) + k as i32; CHANNELS];
            codes[4] = mv_to_code(1000.0);
            t = a.torso(&codes);
        }
        assert_eq!(t.channel_fault[4], ChannelFault::Frozen as u8);
        assert_eq!(t.valid_mask, 0x3FF & !(1 << 4));
    }

    #[test]
    fn switches_start_unsafe_and_change_only_after_the_debounce_time() {
        let mut a = acq();
        let on = Lines {
            lever_locked: true,
            standing: true,
            ..Lines::default()
        };
        let s = a.switches(&on, 1_000_000_000);
        assert!(!s.lever_locked && !s.standing && s.emergency);
        assert_eq!(s.raw_bits, 0b00011);
        let s = a.switches(&on, 1_009_000_000);
        assert!(!s.standing);
        let s = a.switches(&on, 1_010_000_000);
        assert!(s.standing && s.lever_locked && !s.emergency);
    }

    /// Codes that wander by `amp_mv` around `mv`, sample by sample.
    fn wobble(mv: f64, amp_mv: f64, k: usize, ch: usize) -> i32 {
        mv_to_code(mv + amp_mv * (((k * 7 + ch * 3) % 11) as f64 / 10.0 - 0.5))
    }

    #[test]
    fn a_still_channel_among_moving_ones_is_marked_stuck_then_released_when_it_moves() {
        let mut a = acq();
        let n = SensorsConfig::default().stuck_window_samples as usize;
        let mut t = TorsoSample::default();
        // Channel 6 moves by under 0.5 mV (never the same code twice: not frozen).
        for k in 0..n {
            let mut codes: [i32; CHANNELS] = std::array::from_fn(|c| wobble(1000.0, 20.0, k, c));
            codes[6] = mv_to_code(1000.0) + (k % 5) as i32;
            t = a.torso(&codes);
            if k + 1 < n {
                assert_eq!(t.channel_fault[6], ChannelFault::None as u8, "sample {k}");
            }
        }
        let t2 = a.torso(&std::array::from_fn(|c| wobble(1000.0, 20.0, 0, c)));
        assert_eq!(t2.channel_fault[6], ChannelFault::Stuck as u8);
        assert_eq!(t2.valid_mask & (1 << 6), 0);
        assert_eq!(t.valid_mask | (1 << 6), 0x3FF);
        // Moving again for a whole window releases it.
        for k in 1..n {
            a.torso(&std::array::from_fn(|c| wobble(1000.0, 20.0, k, c)));
        }
        let t3 = a.torso(&std::array::from_fn(|c| wobble(1000.0, 20.0, 3, c)));
        assert_eq!(t3.channel_fault[6], ChannelFault::None as u8);
        assert_eq!(t3.valid_mask, 0x3FF);
    }

    #[test]
    fn nobody_is_stuck_when_the_whole_band_is_still() {
        let mut a = acq();
        let n = 3 * SensorsConfig::default().stuck_window_samples as usize;
        for k in 0..n {
            let codes: [i32; CHANNELS] = std::array::from_fn(|c| wobble(1000.0, 0.2, k, c));
            let t = a.torso(&codes);
            assert_eq!(t.valid_mask, 0x3FF, "sample {k}");
        }
    }

    #[test]
    fn levels_follow_the_polarity_and_a_dead_line_reads_unsafe() {
        let g = qolo_config::GpioConfig::default();
        // Every line floating at its pull-up (high): a broken harness.
        let l = Lines::from_levels([true; LINES], &g.active_low);
        assert_eq!(l, Lines::unsafe_state());
        assert!(!l.lever_locked && !l.standing && l.emergency);
        // Switches closed to ground, emergency loop closed (low).
        let l = Lines::from_levels([false; LINES], &g.active_low);
        assert!(l.lever_locked && l.standing && l.sitting && !l.emergency);
    }

    #[test]
    fn chatter_shorter_than_the_debounce_never_gets_through() {
        let mut a = acq();
        let on = Lines {
            standing: true,
            ..Lines::default()
        };
        let off = Lines::default();
        let mut t = 1_000_000_000;
        for k in 0..200 {
            let s = a.switches(if k % 3 == 0 { &off } else { &on }, t);
            assert!(!s.standing);
            t += 2_500_000;
        }
    }
}
