//! Intention mapping (DESIGN.md section 5): calibrated torso pressures in, `[v, omega]` out.
//! Pure: no I/O, no clock; time arrives as `now_ns`.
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

pub mod lasa2019;
pub mod smooth;

use qolo_config::{IntentConfig, Profile, CHANNELS};
use qolo_msg::{Region, INTENT_INPUT_INVALID};

/// What the mapper decided for one torso sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mapped {
    /// Forward speed [m/s].
    pub v_mps: f64,
    /// Yaw rate [rad/s], positive counter-clockwise; follows the sign of the centre of pressure.
    pub omega_radps: f64,
    /// Centre of pressure [sensor-position units].
    pub cop: f64,
    /// Drive pressure (largest of the used sensors).
    pub drive_pressure: f64,
    /// Region the gesture fell in.
    pub region: Region,
    /// `INTENT_*` flags.
    pub flags: u8,
}

impl Mapped {
    /// The intent message for this decision, following the torso sample stamped `origin_ns`
    /// (seq, epoch, stamp and seal are the publisher's).
    pub fn intent(&self, origin_ns: u64) -> qolo_msg::Intent {
        qolo_msg::Intent {
            header: qolo_msg::Header {
                origin_ns,
                ..qolo_msg::Header::default()
            },
            v_mps: self.v_mps,
            omega_radps: self.omega_radps,
            cop: self.cop,
            drive_pressure: self.drive_pressure,
            region: self.region as u8,
            flags: self.flags,
            ..qolo_msg::Intent::default()
        }
    }

    /// Zero intent with the given flags.
    pub fn zero(flags: u8) -> Mapped {
        Mapped {
            v_mps: 0.0,
            omega_radps: 0.0,
            cop: 0.0,
            drive_pressure: 0.0,
            region: Region::Neutral,
            flags,
        }
    }
}

/// The eight sensors the gestures use: channels 1..=8 (`a..h`). The outer two are read but, as
/// on the original device, carry no weight.
pub const USED: core::ops::RangeInclusive<usize> = 1..=8;

/// Bit mask of the used channels.
pub const USED_MASK: u16 = 0b01_1111_1110;

/// The configured mapper, either profile behind one `step`. One lives per process, so the
/// size difference of the variants costs nothing worth a heap allocation.
#[derive(Debug, Clone)]
#[allow(clippy::large_enum_variant)]
pub enum Mapper {
    /// The original controller.
    Lasa2019,
    /// The default profile, with its filter state.
    Smooth(smooth::Smooth),
}

impl Mapper {
    /// A mapper for the configured profile, on a bench: no base follows it, so no braking
    /// pressure is taken out.
    pub fn new(cfg: &IntentConfig) -> Mapper {
        Mapper::with_base_ramp(cfg, 0.0)
    }

    /// The mapper of the mesh: the base follows its output through the supervisor's
    /// acceleration limit (`safety.a_max_mps2`), and the smooth profile takes the braking
    /// pressure that slowing down presses into the band out of it.
    pub fn for_mesh(cfg: &qolo_config::Config) -> Mapper {
        Mapper::with_base_ramp(&cfg.intent, cfg.safety.a_max_mps2)
    }

    fn with_base_ramp(cfg: &IntentConfig, ramp_mps2: f64) -> Mapper {
        match cfg.profile {
            Profile::Lasa2019 => Mapper::Lasa2019,
            Profile::Smooth => Mapper::Smooth(smooth::Smooth::new(cfg.clone(), ramp_mps2)),
        }
    }

    /// Maps one sample. `valid_mask` bit i set means channel i is valid; an invalid or
    /// non-finite used channel gives zero intent flagged [`INTENT_INPUT_INVALID`].
    pub fn step(&mut self, pressure: &[f64; CHANNELS], valid_mask: u16, now_ns: u64) -> Mapped {
        let usable = valid_mask & USED_MASK == USED_MASK
            && USED
                .clone()
                .all(|i| pressure.get(i).is_some_and(|x| x.is_finite()));
        match self {
            Mapper::Lasa2019 if usable => lasa2019::map(pressure),
            Mapper::Lasa2019 => Mapped::zero(INTENT_INPUT_INVALID),
            Mapper::Smooth(s) if usable => s.step(pressure, now_ns),
            Mapper::Smooth(s) => {
                s.reset();
                Mapped::zero(INTENT_INPUT_INVALID)
            }
        }
    }
}

/// Centre of pressure and drive pressure over the used sensors with the given positions.
pub(crate) fn cop_and_drive(x: &[f64; 8], r: &[f64; 8]) -> (f64, f64) {
    let sum: f64 = x.iter().sum();
    let moment: f64 = x.iter().zip(r.iter()).map(|(x, r)| x * r).sum();
    let rho = if sum == 0.0 { 0.0 } else { moment / sum };
    let p = x.iter().copied().fold(0.0, f64::max);
    (rho, p)
}

/// The used sensors `a..h` out of the ten channels.
pub(crate) fn used(pressure: &[f64; CHANNELS]) -> [f64; 8] {
    let mut x = [0.0; 8];
    for (dst, src) in x.iter_mut().zip(pressure.iter().skip(1)) {
        *dst = *src;
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_invalid_used_channel_gives_zero_intent() {
        let cfg = IntentConfig::default();
        let mut m = Mapper::new(&cfg);
        let mut x = [0.0; CHANNELS];
        x[4] = 3000.0;
        x[5] = 3000.0;
        let out = m.step(&x, 0x3FF & !(1 << 4), 0);
        assert_eq!(out, Mapped::zero(INTENT_INPUT_INVALID));
    }

    #[test]
    fn an_invalid_outer_channel_does_not_matter() {
        let mut m = Mapper::Lasa2019;
        let mut x = [0.0; CHANNELS];
        x[4] = 3000.0;
        x[5] = 3000.0;
        let out = m.step(&x, 0x3FF & !1, 0);
        assert!(out.v_mps > 0.0 && out.flags == 0);
    }

    #[test]
    fn nan_pressure_gives_zero_intent() {
        for profile in [Profile::Lasa2019, Profile::Smooth] {
            let mut m = Mapper::new(&IntentConfig {
                profile,
                ..IntentConfig::default()
            });
            let mut x = [1000.0; CHANNELS];
            x[3] = f64::NAN;
            assert_eq!(m.step(&x, 0x3FF, 0).flags, INTENT_INPUT_INVALID);
            x[3] = f64::INFINITY;
            assert_eq!(m.step(&x, 0x3FF, 0).flags, INTENT_INPUT_INVALID);
        }
    }
}
