//! The emulated band the sweep tests share: bar k's sensor at (k + 1) x 100 mV, so every
//! channel has a code of its own and a swapped or repeated channel shows.
#![allow(dead_code)] // each test file uses a part

use qolo_config::{AdcConfig, CHANNELS};
use qolo_sensors::ads1256_emu::{drivers, EmuDrdy, EmuSpi, SharedBoard};
use qolo_sensors::mv_to_code;
use qolo_sensors::sweep::{plan, Band};

/// The ramp's input of bar `bar` [mV].
pub fn ramp_mv(bar: usize) -> f64 {
    100.0 * (bar as f64 + 1.0)
}

/// Puts the ramp on the board's inputs, through `cfg`'s channel map.
pub fn set_ramp(b: &SharedBoard, cfg: &AdcConfig) {
    for (bar, [chip, ain]) in cfg.channel_map.iter().enumerate() {
        b.borrow_mut().chips[usize::from(*chip)].input_mv[usize::from(*ain)] = ramp_mv(bar);
    }
}

/// The band of `cfg` on the emulated board.
pub fn band(b: &SharedBoard, cfg: &AdcConfig) -> Band<EmuSpi, EmuDrdy> {
    let (setups, slots) = plan(cfg).expect("plan");
    Band::new(drivers(b, setups), slots)
}

/// The default band with the ramp on its inputs.
pub fn ramp_band(b: &SharedBoard) -> Band<EmuSpi, EmuDrdy> {
    let cfg = AdcConfig::default();
    set_ramp(b, &cfg);
    band(b, &cfg)
}

/// The codes a sweep of the ramp reads, bar by bar.
pub fn ramp_codes() -> [i32; CHANNELS] {
    std::array::from_fn(|bar| mv_to_code(ramp_mv(bar)))
}
