//! ADS1256 driver on embedded-hal 1.0: one chip behind an `SpiDevice` (the chip select is the
//! device's) with its DRDY line as an `InputPin`. Facts from the datasheet (SBAS288) and
//! ../shared/reference/qolo-lasa-2019.md.
//!
//! Multiplexer cycling: after DRDY falls, the next input is written to MUX, then SYNC, WAKEUP
//! and RDATA: the data read is the conversion that just completed, which is the input selected
//! *before* the write. [`Ads1256::read_and_advance`] returns it under that input's index.
//!
//! Timing: DRDY is waited for through a [`DrdyWait`] and every timeout is measured on its
//! monotonic clock; the t6 and t11 waits inside a transaction are `Operation::DelayNs`, done by
//! the bus's own delay (on the board a [`crate::wait::ClockDelay`]: a spin on the clock).

use crate::wait::DrdyWait;
use embedded_hal::digital::InputPin;
use embedded_hal::spi::{Operation, SpiDevice};
use std::fmt;

/// Command bytes.
pub mod cmd {
    /// Leave SYNC/STANDBY: starts the conversion.
    pub const WAKEUP: u8 = 0x00;
    /// Read the newest conversion.
    pub const RDATA: u8 = 0x01;
    /// Read data continuously (not used: we cycle the multiplexer).
    pub const RDATAC: u8 = 0x03;
    /// Stop reading data continuously.
    pub const SDATAC: u8 = 0x0F;
    /// Read registers from `r`: `0x10 | r`, then count - 1.
    pub const RREG: u8 = 0x10;
    /// Write registers from `r`: `0x50 | r`, then count - 1, then the values.
    pub const WREG: u8 = 0x50;
    /// Offset and gain self-calibration.
    pub const SELFCAL: u8 = 0xF0;
    /// Synchronise the conversion: the next WAKEUP starts a fresh one.
    pub const SYNC: u8 = 0xFC;
    /// Standby.
    pub const STANDBY: u8 = 0xFD;
    /// Reset every register to its default.
    pub const RESET: u8 = 0xFE;
}

/// Register addresses.
pub mod reg {
    /// ID (bits 7..4), ORDER, ACAL, BUFEN, DRDY.
    pub const STATUS: u8 = 0x00;
    /// Positive input (7..4), negative input (3..0).
    pub const MUX: u8 = 0x01;
    /// Clock out, sensor detect, PGA (2..0).
    pub const ADCON: u8 = 0x02;
    /// Data rate code.
    pub const DRATE: u8 = 0x03;
    /// GPIO of the chip.
    pub const IO: u8 = 0x04;
}

/// STATUS bit: auto-calibration after a change of PGA, data rate or buffer.
pub const STATUS_ACAL: u8 = 0x04;
/// STATUS bit: input buffer enabled.
pub const STATUS_BUFEN: u8 = 0x02;
/// The chip id in STATUS bits 7..4.
pub const CHIP_ID: u8 = 3;
/// The multiplexer's common input (AINCOM), for single-ended channels.
pub const AINCOM: u8 = 0x08;
/// At most this many inputs per chip (AIN0..AIN7).
pub const MAX_INPUTS: usize = 8;

/// Data rate code 0xF0: 30 kSPS, the fastest; the multiplexer's settling sets the sweep rate.
pub const DRATE_30K: u8 = 0xF0;

/// Wait from RDATA (or RREG) to the first data bit: t6 = 50 master-clock periods, 6.5 us at
/// 7.68 MHz; 7 us leaves a margin.
pub const T6_NS: u32 = 7_000;
/// Wait after SYNC before the next command: t11 = 24 master-clock periods, 3.1 us at
/// 7.68 MHz; 4 us leaves a margin. (After other commands t11 is 4 periods, less than the
/// gap between two transfers.)
pub const T11_SYNC_NS: u32 = 4_000;

/// Settling time t18 from SYNC/WAKEUP to DRDY for a DRATE code, fCLKIN = 7.68 MHz (SBAS288K,
/// Table 13) [ns]: when the next DRDY is due after a multiplexer change. 0 for a code the table
/// does not list (the wait then does not know when DRDY is due).
pub fn settle_ns(drate: u8) -> u64 {
    match drate {
        0xF0 => 210_000,
        0xE0 => 250_000,
        0xD0 => 310_000,
        0xC0 => 440_000,
        0xB0 => 680_000,
        0xA1 => 1_180_000,
        0x92 => 2_180_000,
        0x82 => 10_180_000,
        0x72 => 16_840_000,
        0x63 => 20_180_000,
        0x53 => 33_510_000,
        0x43 => 40_180_000,
        0x33 => 66_840_000,
        0x23 => 100_180_000,
        0x13 => 200_180_000,
        0x03 => 400_180_000,
        _ => 0,
    }
}

/// The chip's set-up, written at start-up and read back.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChipSetup {
    /// DRATE code (0xF0 = 30 kSPS).
    pub drate: u8,
    /// PGA code, gain 2^code (0 = gain 1).
    pub pga: u8,
    /// Input buffer on (higher input impedance, smaller range).
    pub buffer: bool,
    /// Self-calibration after every change of PGA, data rate or buffer.
    pub auto_calibration: bool,
    /// The single-ended inputs this chip cycles through, in the order read (AIN number).
    pub inputs: [u8; MAX_INPUTS],
    /// How many of `inputs` are used.
    pub n_inputs: usize,
}

impl ChipSetup {
    /// The inputs in use.
    pub fn inputs(&self) -> &[u8] {
        self.inputs.get(..self.n_inputs).unwrap_or(&[])
    }

    fn status(&self) -> u8 {
        (if self.auto_calibration {
            STATUS_ACAL
        } else {
            0
        }) | (if self.buffer { STATUS_BUFEN } else { 0 })
    }

    /// ADCON: clock out off (CLK = 00), sensor detect off, PGA.
    fn adcon(&self) -> u8 {
        self.pga & 0x07
    }
}

/// Multiplexer value for single-ended input `ain` against AINCOM.
pub fn mux(ain: u8) -> u8 {
    ((ain & 0x0F) << 4) | AINCOM
}

/// A 24-bit two's complement code, most significant byte first, to i32.
pub fn sign_extend(bytes: [u8; 3]) -> i32 {
    let [a, b, c] = bytes;
    i32::from_be_bytes([a, b, c, 0]) >> 8
}

/// What can go wrong with a chip. `E` is the bus's or pin's own error.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum AdsError<E> {
    /// The SPI transfer failed.
    Spi(E),
    /// The DRDY line could not be read.
    Drdy(String),
    /// STATUS carried another id: wrong chip, no chip, or a broken SPI line (0 or 15).
    WrongId(u8),
    /// A register read back other than written.
    ReadBack {
        /// Register address.
        reg: u8,
        /// Value written.
        wrote: u8,
        /// Value read.
        read: u8,
    },
    /// DRDY did not fall in time.
    Timeout {
        /// What we were waiting for.
        during: &'static str,
        /// How long we waited, on the wait's monotonic clock [us] (at least the timeout).
        waited_us: u32,
    },
    /// The set-up names no input, more than 8, or an input over AIN7.
    BadSetup(String),
}

impl<E: fmt::Debug> fmt::Display for AdsError<E> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            AdsError::Spi(e) => write!(f, "SPI transfer failed: {e:?}"),
            AdsError::Drdy(e) => write!(f, "DRDY line unreadable: {e}"),
            AdsError::WrongId(id) => write!(
                f,
                "chip id {id} (expected {CHIP_ID}): check the board, its chip select and the SPI wiring"
            ),
            AdsError::ReadBack { reg, wrote, read } => write!(
                f,
                "register 0x{reg:02X} reads back 0x{read:02X}, wrote 0x{wrote:02X}: SPI unreliable (clock too fast? mode must be 1)"
            ),
            AdsError::Timeout { during, waited_us } => write!(
                f,
                "DRDY did not fall within {waited_us} us during {during}: check the DRDY line and the chip's clock"
            ),
            AdsError::BadSetup(why) => write!(f, "bad chip set-up: {why}"),
        }
    }
}

/// One ADS1256.
#[derive(Debug)]
pub struct Ads1256<SPI, DRDY> {
    spi: SPI,
    drdy: DRDY,
    setup: ChipSetup,
    /// Index into `setup.inputs` of the conversion in progress.
    converting: usize,
}

impl<SPI, DRDY> Ads1256<SPI, DRDY>
where
    SPI: SpiDevice,
    DRDY: InputPin,
{
    /// A chip not yet started; call [`Ads1256::init`].
    pub fn new(spi: SPI, drdy: DRDY, setup: ChipSetup) -> Self {
        Ads1256 {
            spi,
            drdy,
            setup,
            converting: 0,
        }
    }

    /// The set-up in use.
    pub fn setup(&self) -> &ChipSetup {
        &self.setup
    }

    /// Gives the bus and the pin back.
    pub fn release(self) -> (SPI, DRDY) {
        (self.spi, self.drdy)
    }

    /// The DRDY line, for a [`DrdyWait`] that watches several chips at once.
    pub fn drdy_mut(&mut self) -> &mut DRDY {
        &mut self.drdy
    }

    fn write(&mut self, bytes: &[u8]) -> Result<(), AdsError<SPI::Error>> {
        self.spi.write(bytes).map_err(AdsError::Spi)
    }

    /// Reads `N` registers from `first`.
    pub fn read_registers<const N: usize>(
        &mut self,
        first: u8,
    ) -> Result<[u8; N], AdsError<SPI::Error>> {
        let mut out = [0u8; N];
        let count = (N as u8).saturating_sub(1);
        self.spi
            .transaction(&mut [
                Operation::Write(&[cmd::RREG | (first & 0x0F), count]),
                Operation::DelayNs(T6_NS),
                Operation::Read(&mut out),
            ])
            .map_err(AdsError::Spi)?;
        Ok(out)
    }

    /// DRDY is low: a conversion is ready.
    pub fn is_ready(&mut self) -> Result<bool, AdsError<SPI::Error>> {
        self.drdy
            .is_low()
            .map_err(|e| AdsError::Drdy(format!("{e:?}")))
    }

    /// Waits for DRDY low for at most `timeout_us` on `wait`'s monotonic clock.
    pub fn wait_ready<W: DrdyWait<DRDY>>(
        &mut self,
        wait: &mut W,
        timeout_us: u32,
        during: &'static str,
    ) -> Result<(), AdsError<SPI::Error>> {
        let start = wait.now_ns();
        let deadline = start.saturating_add(u64::from(timeout_us) * 1000);
        let ready = wait
            .wait_any(&mut [Some(&mut self.drdy)], start, deadline)
            .map_err(|e| AdsError::Drdy(format!("{e:?}")))?;
        if ready {
            return Ok(());
        }
        let waited_ns = wait.now_ns().saturating_sub(start);
        Err(AdsError::Timeout {
            during,
            waited_us: u32::try_from(waited_ns / 1000).unwrap_or(u32::MAX),
        })
    }

    /// Resets the chip by command, checks its id, writes the set-up and reads it back, runs a
    /// self-calibration, and starts converting the first input. `timeout_us` bounds each wait
    /// for DRDY (a self-calibration at 30 kSPS takes about 0.8 ms).
    pub fn init<W: DrdyWait<DRDY>>(
        &mut self,
        wait: &mut W,
        timeout_us: u32,
    ) -> Result<(), AdsError<SPI::Error>> {
        let s = self.setup;
        if s.n_inputs == 0 || s.n_inputs > MAX_INPUTS || s.inputs().iter().any(|&a| a > 7) {
            return Err(AdsError::BadSetup(format!(
                "inputs {:?}: 1 to 8 inputs, each AIN0..AIN7",
                s.inputs()
            )));
        }
        self.write(&[cmd::RESET])?;
        self.wait_ready(wait, timeout_us, "reset")?;
        self.write(&[cmd::SDATAC])?;
        let [status] = self.read_registers::<1>(reg::STATUS)?;
        let id = status >> 4;
        if id != CHIP_ID {
            return Err(AdsError::WrongId(id));
        }
        let first = s.inputs().first().copied().unwrap_or(0);
        let wanted = [s.status(), mux(first), s.adcon(), s.drate];
        self.write(&[
            cmd::WREG | reg::STATUS,
            3,
            wanted[0],
            wanted[1],
            wanted[2],
            wanted[3],
        ])?;
        if s.auto_calibration {
            // Writing ADCON or DRATE with ACAL set starts a calibration.
            self.wait_ready(wait, timeout_us, "auto-calibration")?;
        }
        let read = self.read_registers::<4>(reg::STATUS)?;
        // STATUS: compare ORDER, ACAL, BUFEN only (ID and DRDY are the chip's).
        let masks = [0x0E, 0xFF, 0x7F, 0xFF];
        for (i, ((w, r), m)) in wanted.iter().zip(read).zip(masks).enumerate() {
            if w & m != r & m {
                return Err(AdsError::ReadBack {
                    reg: i as u8,
                    wrote: *w,
                    read: r,
                });
            }
        }
        self.write(&[cmd::SELFCAL])?;
        self.wait_ready(wait, timeout_us, "self-calibration")?;
        self.spi
            .transaction(&mut [
                Operation::Write(&[cmd::SYNC]),
                Operation::DelayNs(T11_SYNC_NS),
                Operation::Write(&[cmd::WAKEUP]),
            ])
            .map_err(AdsError::Spi)?;
        self.converting = 0;
        Ok(())
    }

    /// With DRDY low: selects the next input, restarts the conversion on it, and reads the one
    /// that just completed. Returns the index (into the set-up's inputs) of the input that code
    /// belongs to.
    pub fn read_and_advance(&mut self) -> Result<(usize, i32), AdsError<SPI::Error>> {
        let n = self.setup.n_inputs.max(1);
        let done = self.converting % n;
        let next = (done + 1) % n;
        let ain = self.setup.inputs().get(next).copied().unwrap_or(0);
        let mut data = [0u8; 3];
        self.spi
            .transaction(&mut [
                Operation::Write(&[cmd::WREG | reg::MUX, 0, mux(ain)]),
                Operation::Write(&[cmd::SYNC]),
                Operation::DelayNs(T11_SYNC_NS),
                Operation::Write(&[cmd::WAKEUP]),
                Operation::Write(&[cmd::RDATA]),
                Operation::DelayNs(T6_NS),
                Operation::Read(&mut data),
            ])
            .map_err(AdsError::Spi)?;
        self.converting = next;
        Ok((done, sign_extend(data)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sign_extension_covers_both_ends_and_zero() {
        assert_eq!(sign_extend([0x7F, 0xFF, 0xFF]), 8_388_607);
        assert_eq!(sign_extend([0x80, 0x00, 0x00]), -8_388_608);
        assert_eq!(sign_extend([0xFF, 0xFF, 0xFF]), -1);
        assert_eq!(sign_extend([0x00, 0x00, 0x01]), 1);
        assert_eq!(sign_extend([0x00, 0x00, 0x00]), 0);
        assert_eq!(sign_extend([0x12, 0x34, 0x56]), 0x123456);
    }

    #[test]
    fn every_data_rate_code_has_its_settling_time_and_faster_rates_settle_sooner() {
        let codes = qolo_config::ADS1256_DRATES;
        for w in codes.windows(2) {
            if let [fast, slow] = w {
                assert!(settle_ns(*fast) > 0, "0x{fast:02X}");
                assert!(settle_ns(*fast) < settle_ns(*slow), "0x{fast:02X}");
            }
        }
        assert_eq!(settle_ns(DRATE_30K), 210_000);
        assert_eq!(settle_ns(0x00), 0);
    }

    #[test]
    fn single_ended_mux_pairs_the_input_with_aincom() {
        assert_eq!(mux(0), 0x08);
        assert_eq!(mux(7), 0x78);
    }
}
