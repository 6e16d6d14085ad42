//! Sensor acquisition's pure core: raw ADC codes and digital lines in, calibrated pressures
//! with per-channel health and debounced switches out. Invalid channels are marked, never
//! silently replaced by zero.
#![forbid(unsafe_code)]
#![deny(missing_docs)]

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
const LINES: usize = 6;

impl Lines {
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
