//! A register-level ADS1256 emulator behind the driver's own traits: `SpiDevice` (one chip
//! select per chip), `InputPin` (DRDY), `DelayNs`, [`DrdyWait`] and [`Clock`], all on the
//! board's clock. That clock is virtual by default (SPI bytes, delays and waits advance it;
//! deterministic), or follows CLOCK_MONOTONIC ([`Pace::RealTime`]: an SPI transfer then lasts
//! as long as its bytes take, and delays and waits are real), which is how a sweep's real
//! duration with this machine's sleeps is measured. The sim backend and the tests read it
//! through the real driver.
//!
//! Modelled: the command set, the registers and their reset values, the chip id, conversions
//! that settle after SYNC/WAKEUP and then follow at the data rate, the data register holding
//! the last *completed* conversion (so RDATA after a MUX change returns the previous input),
//! DRDY, self-calibration time, the serial interface reset by chip select, and the t6 wait
//! before data. A chip can be made silent or to answer with another id.
//!
//! Timing at 30 kSPS: 204 us from WAKEUP to DRDY, which with the SPI traffic of a cycle at
//! 1.92 MHz (WREG MUX, SYNC, t11, WAKEUP: 24.8 us from DRDY to WAKEUP) gives the datasheet's
//! multiplexer-cycling throughput, 4374 conversions per second (SBAS288K, Table 14: 1/t19 with
//! a 3-byte WREG at fSCLK = fCLKIN / 4), when DRDY is seen the moment it falls.

use crate::ads1256::{cmd, reg, Ads1256, ChipSetup, CHIP_ID, T6_NS};
use crate::wait::{any_low, Clock, DrdyWait};

/// t11 after SYNC [ns]: 24 periods of the 7.68 MHz master clock.
const T11_SYNC_MIN_NS: u64 = 3_125;
use crate::mv_to_code;
use embedded_hal::delay::DelayNs;
use embedded_hal::digital::{ErrorType as PinErrorType, InputPin};
use embedded_hal::spi::{self, ErrorKind, ErrorType as SpiErrorType, Operation, SpiDevice};
use std::cell::RefCell;
use std::rc::Rc;
use std::time::Duration;

/// Register count (STATUS..FSC2).
const REGS: usize = 11;
/// Reset values, STATUS without its id nibble.
const RESET_REGS: [u8; REGS] = [0x01, 0x01, 0x20, 0xF0, 0xE0, 0, 0, 0, 0, 0, 0x40];
/// Self-calibration at 30 kSPS, PGA 1 [ns] (datasheet: about 0.6-0.8 ms).
const SELFCAL_NS: u64 = 800_000;
/// RESET to DRDY [ns].
const RESET_NS: u64 = 600_000;

/// Settling from WAKEUP to the first conversion, and the period after it [ns], per data rate.
fn timing_ns(drate: u8) -> (u64, u64) {
    let sps: f64 = match drate {
        0xF0 => 30_000.0,
        0xE0 => 15_000.0,
        0xD0 => 7_500.0,
        0xC0 => 3_750.0,
        0xB0 => 2_000.0,
        0xA1 => 1_000.0,
        0x92 => 500.0,
        0x82 => 100.0,
        0x72 => 60.0,
        0x63 => 50.0,
        0x53 => 30.0,
        0x43 => 25.0,
        0x33 => 15.0,
        0x23 => 10.0,
        0x13 => 5.0,
        _ => 2.5,
    };
    let period = (1e9 / sps) as u64;
    let settle = if drate == 0xF0 { 204_000 } else { 5 * period };
    (settle, period)
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Parse {
    Command,
    Count { write: bool, first: u8 },
    Data { next: u8, left: u8 },
}

/// One emulated chip.
#[derive(Debug, Clone)]
pub struct EmuChip {
    regs: [u8; REGS],
    /// STATUS id nibble.
    pub id: u8,
    /// Never signals data ready (a dead chip or a broken DRDY line).
    pub silent: bool,
    /// Register writes are ignored (a broken MOSI line, or another chip answering).
    pub ignore_writes: bool,
    /// Voltage on AIN0..AIN7 against AINCOM [mV].
    pub input_mv: [f64; 8],
    parse: Parse,
    out: Vec<u8>,
    out_valid_ns: u64,
    data: i32,
    /// Conversion running since, on `conv_mux`; None after SYNC until WAKEUP.
    conv_start_ns: Option<u64>,
    conv_mux: u8,
    next_done_ns: u64,
    fresh: bool,
    busy_until_ns: u64,
    /// When the last SYNC byte ended (t11 runs from there).
    sync_at_ns: Option<u64>,
    /// Keep every transaction's bytes in `wire` (tests; off for long runs).
    pub record_wire: bool,
    /// Every transaction's bytes written, in order, while `record_wire`.
    pub wire: Vec<Vec<u8>>,
    /// Protocol rules the master broke (t6 not waited, reads with nothing to read).
    pub violations: Vec<String>,
    /// Conversions completed.
    pub conversions: u64,
    /// Conversions completed, per input (AIN number) as selected at their start.
    pub conversions_of: [u64; 16],
}

impl Default for EmuChip {
    fn default() -> Self {
        EmuChip {
            regs: RESET_REGS,
            id: CHIP_ID,
            silent: false,
            ignore_writes: false,
            input_mv: [0.0; 8],
            parse: Parse::Command,
            out: Vec::new(),
            out_valid_ns: 0,
            data: 0,
            conv_start_ns: Some(0),
            conv_mux: RESET_REGS[1],
            next_done_ns: timing_ns(0xF0).0,
            fresh: false,
            busy_until_ns: 0,
            sync_at_ns: None,
            record_wire: false,
            wire: Vec::new(),
            violations: Vec::new(),
            conversions: 0,
            conversions_of: [0; 16],
        }
    }
}

impl EmuChip {
    /// Register `r` as the master would read it.
    pub fn register(&self, r: u8) -> u8 {
        let v = self.regs.get(usize::from(r)).copied().unwrap_or(0);
        if r == reg::STATUS {
            (self.id << 4) | (v & 0x0E) | u8::from(!self.drdy_low_now())
        } else {
            v
        }
    }

    fn drdy_low_now(&self) -> bool {
        self.fresh && !self.silent
    }

    /// When DRDY falls next, if it will (the emulator's edge event); call after `advance`.
    fn next_fall_ns(&self) -> Option<u64> {
        if self.silent || self.conv_start_ns.is_none() {
            return None;
        }
        Some(self.next_done_ns.max(self.busy_until_ns))
    }

    fn code_of(&self, mux: u8) -> i32 {
        let ain = usize::from(mux >> 4);
        let mv = if mux & 0x0F == 0x08 {
            self.input_mv.get(ain).copied().unwrap_or(0.0)
        } else {
            0.0
        };
        let gain = f64::from(1u32 << (self.regs[2] & 0x07).min(6));
        mv_to_code(mv * gain)
    }

    /// Brings conversions up to `now_ns`.
    fn advance(&mut self, now_ns: u64) {
        let Some(_) = self.conv_start_ns else { return };
        let (_, period) = timing_ns(self.regs[3]);
        while self.next_done_ns <= now_ns {
            let at = self.next_done_ns;
            if at >= self.busy_until_ns {
                self.data = self.code_of(self.conv_mux);
                self.fresh = true;
                self.conversions += 1;
                if let Some(c) = self.conversions_of.get_mut(usize::from(self.conv_mux >> 4)) {
                    *c += 1;
                }
            }
            self.next_done_ns = at + period.max(1);
        }
    }

    fn restart(&mut self, now_ns: u64, extra_ns: u64) {
        let (settle, _) = timing_ns(self.regs[3]);
        self.conv_start_ns = Some(now_ns);
        self.conv_mux = self.regs[1];
        self.fresh = false;
        self.busy_until_ns = now_ns + extra_ns;
        self.next_done_ns = now_ns + extra_ns + settle;
    }

    /// `now_ns` is when the byte's last bit is clocked in; its first came a byte earlier.
    fn byte_in(&mut self, b: u8, now_ns: u64, byte_ns: u64) {
        self.advance(now_ns);
        if let Some(t) = self.sync_at_ns.take() {
            if now_ns.saturating_sub(byte_ns) < t + T11_SYNC_MIN_NS {
                self.violation("command within t11 (24 clock periods) of SYNC".into());
            }
        }
        match self.parse {
            Parse::Command => match b {
                cmd::WAKEUP | 0xFF => {
                    if self.conv_start_ns.is_none() {
                        self.restart(now_ns, 0);
                    }
                }
                cmd::RDATA => {
                    // reused, not reallocated: the sim backend's loop allocates nothing
                    self.out.clear();
                    self.out.extend_from_slice(&self.data.to_be_bytes()[1..]);
                    self.out_valid_ns = now_ns + u64::from(T6_NS) - 500;
                    self.fresh = false;
                }
                cmd::RDATAC | cmd::SDATAC | cmd::STANDBY => {}
                cmd::SELFCAL => self.restart(now_ns, SELFCAL_NS),
                cmd::SYNC => {
                    self.conv_start_ns = None;
                    self.fresh = false;
                    self.sync_at_ns = Some(now_ns);
                }
                cmd::RESET => {
                    self.regs = RESET_REGS;
                    self.parse = Parse::Command;
                    self.restart(now_ns, RESET_NS);
                }
                b if b & 0xF0 == cmd::RREG => {
                    self.parse = Parse::Count {
                        write: false,
                        first: b & 0x0F,
                    }
                }
                b if b & 0xF0 == cmd::WREG => {
                    self.parse = Parse::Count {
                        write: true,
                        first: b & 0x0F,
                    }
                }
                b => self.violation(format!("unknown command 0x{b:02X}")),
            },
            Parse::Count { write, first } => {
                if write {
                    self.parse = Parse::Data {
                        next: first,
                        left: b + 1,
                    };
                } else {
                    self.out.clear();
                    for r in first..=first.saturating_add(b) {
                        let v = self.register(r);
                        self.out.push(v);
                    }
                    self.out_valid_ns = now_ns + u64::from(T6_NS) - 500;
                    self.parse = Parse::Command;
                }
            }
            Parse::Data { next, left } => {
                let r = usize::from(next);
                if let Some(slot) = self.regs.get_mut(r).filter(|_| !self.ignore_writes) {
                    *slot = if r == 0 {
                        (*slot & 0x01) | (b & 0x0E)
                    } else {
                        b
                    };
                }
                // A new input, gain or rate restarts the filter; with ACAL a rate, gain or
                // buffer change also calibrates.
                let stopped = self.conv_start_ns.is_none();
                if r <= 3 && !(stopped && r == 1) {
                    let acal = self.regs[0] & 0x04 != 0 && r != 1;
                    self.restart(now_ns, if acal { SELFCAL_NS } else { 0 });
                }
                self.parse = if left <= 1 {
                    Parse::Command
                } else {
                    Parse::Data {
                        next: next + 1,
                        left: left - 1,
                    }
                };
            }
        }
    }

    fn violation(&mut self, what: String) {
        if self.violations.len() < 100 {
            self.violations.push(what);
        }
    }

    fn byte_out(&mut self, now_ns: u64) -> u8 {
        if self.out.is_empty() {
            self.violation("read with nothing to read".into());
            return 0;
        }
        if now_ns < self.out_valid_ns {
            self.violation("data read before t6 (50 clock periods) passed".into());
            self.out.clear();
            return 0xFF;
        }
        self.out.remove(0)
    }
}

/// How the board's clock runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Pace {
    /// Virtual time: only SPI bytes, delays and waits advance it. Deterministic.
    #[default]
    Virtual,
    /// Real time: the clock follows CLOCK_MONOTONIC, an SPI transaction returns once its
    /// bytes would have been clocked at `sclk_hz`, and the delays inside a transaction (t6,
    /// t11) are done as said.
    RealTime(RealDelays),
}

/// How a real-time board does the delays of a transaction (the bus's `DelayNs`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RealDelays {
    /// `thread::sleep`, as `linux_embedded_hal::Delay` does.
    Sleep,
    /// A spin on the monotonic clock, as [`crate::wait::ClockDelay`] does under 10 us.
    Spin,
}

/// A virtual clock read costs this much virtual time [ns], so that a spin on it ends.
pub const CLOCK_READ_NS: u64 = 50;

/// Both chips and the clock they share.
#[derive(Debug, Clone)]
pub struct EmuBoard {
    /// The board's time [ns]: virtual, or since `origin_ns` in real time.
    pub now_ns: u64,
    /// SPI clock [Hz]: each byte takes 8 periods.
    pub sclk_hz: u32,
    /// The chips.
    pub chips: Vec<EmuChip>,
    /// Virtual or real time.
    pub pace: Pace,
    /// CLOCK_MONOTONIC at `now_ns` 0 (real time only).
    origin_ns: u64,
    /// In virtual time, what an [`EmuClock`] sleep lasts beyond the time asked [ns]: the
    /// OS's sleep granularity, for tests (0: exact).
    pub sleep_overshoot_ns: u64,
}

impl EmuBoard {
    /// `n` chips at power-up, SPI at `sclk_hz`, virtual time.
    pub fn new(n: usize, sclk_hz: u32) -> EmuBoard {
        EmuBoard {
            now_ns: 0,
            sclk_hz: sclk_hz.max(1),
            chips: vec![EmuChip::default(); n],
            pace: Pace::Virtual,
            origin_ns: 0,
            sleep_overshoot_ns: 0,
        }
    }

    /// `n` chips at power-up, SPI at `sclk_hz`, on real time from now.
    pub fn real_time(n: usize, sclk_hz: u32, delays: RealDelays) -> EmuBoard {
        EmuBoard {
            pace: Pace::RealTime(delays),
            origin_ns: qolo_mesh::now_ns(),
            ..EmuBoard::new(n, sclk_hz)
        }
    }

    fn byte_ns(&self) -> u64 {
        8_000_000_000 / u64::from(self.sclk_hz)
    }

    /// Brings the clock up to real time (real-time pace; virtual time stays).
    fn sync(&mut self) {
        if let Pace::RealTime(_) = self.pace {
            self.now_ns = self.now_ns.max(real_since(self.origin_ns));
        }
    }
}

/// CLOCK_MONOTONIC since `origin_ns` [ns].
fn real_since(origin_ns: u64) -> u64 {
    qolo_mesh::now_ns().saturating_sub(origin_ns)
}

/// Spins until CLOCK_MONOTONIC reaches `origin_ns + t_ns`.
fn spin_real_until(origin_ns: u64, t_ns: u64) {
    while real_since(origin_ns) < t_ns {
        std::hint::spin_loop();
    }
}

/// A board shared by the chips' bus handles, DRDY pins and the delay.
pub type SharedBoard = Rc<RefCell<EmuBoard>>;

/// A new shared board on virtual time.
pub fn board(n: usize, sclk_hz: u32) -> SharedBoard {
    Rc::new(RefCell::new(EmuBoard::new(n, sclk_hz)))
}

/// A new shared board on real time ([`Pace::RealTime`]).
pub fn board_real_time(n: usize, sclk_hz: u32, delays: RealDelays) -> SharedBoard {
    Rc::new(RefCell::new(EmuBoard::real_time(n, sclk_hz, delays)))
}

/// A driver for chip `i` of the board, through the emulator's bus handle and DRDY pin.
pub fn driver(b: &SharedBoard, i: usize, setup: ChipSetup) -> Ads1256<EmuSpi, EmuDrdy> {
    Ads1256::new(
        EmuSpi {
            board: b.clone(),
            chip: i,
        },
        EmuDrdy {
            board: b.clone(),
            chip: i,
        },
        setup,
    )
}

/// Drivers for every set-up, chip `i` on the board's chip `i`.
pub fn drivers(b: &SharedBoard, setups: Vec<ChipSetup>) -> Vec<Ads1256<EmuSpi, EmuDrdy>> {
    setups
        .into_iter()
        .enumerate()
        .map(|(i, s)| driver(b, i, s))
        .collect()
}

/// The emulator's errors: a chip index out of range, or the board borrowed twice.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EmuError;

impl spi::Error for EmuError {
    fn kind(&self) -> ErrorKind {
        ErrorKind::Other
    }
}

impl embedded_hal::digital::Error for EmuError {
    fn kind(&self) -> embedded_hal::digital::ErrorKind {
        embedded_hal::digital::ErrorKind::Other
    }
}

/// One chip's select on the shared bus.
#[derive(Debug, Clone)]
pub struct EmuSpi {
    /// The board.
    pub board: SharedBoard,
    /// Which chip.
    pub chip: usize,
}

impl SpiErrorType for EmuSpi {
    type Error = EmuError;
}

impl SpiDevice for EmuSpi {
    fn transaction(&mut self, ops: &mut [Operation<'_, u8>]) -> Result<(), EmuError> {
        let mut b = self.board.try_borrow_mut().map_err(|_| EmuError)?;
        b.sync();
        let byte_ns = b.byte_ns();
        let (pace, origin) = (b.pace, b.origin_ns);
        let mut now = b.now_ns;
        let chip = b.chips.get_mut(self.chip).ok_or(EmuError)?;
        // kept only for tests that record the wire: empty, it allocates nothing
        let record = chip.record_wire;
        let mut written = Vec::new();
        for op in ops.iter_mut() {
            match op {
                Operation::Write(bytes) => {
                    for &x in bytes.iter() {
                        now += byte_ns;
                        chip.byte_in(x, now, byte_ns);
                        if record {
                            written.push(x);
                        }
                    }
                }
                Operation::Read(buf) => {
                    for x in buf.iter_mut() {
                        *x = chip.byte_out(now);
                        now += byte_ns;
                    }
                }
                Operation::Transfer(read, write) => {
                    for i in 0..read.len().max(write.len()) {
                        let out = chip.byte_out(now);
                        if let Some(r) = read.get_mut(i) {
                            *r = out;
                        }
                        now += byte_ns;
                        let w = write.get(i).copied().unwrap_or(0);
                        chip.byte_in(w, now, byte_ns);
                        if record {
                            written.push(w);
                        }
                    }
                }
                Operation::TransferInPlace(buf) => {
                    for x in buf.iter_mut() {
                        let w = *x;
                        *x = chip.byte_out(now);
                        now += byte_ns;
                        chip.byte_in(w, now, byte_ns);
                        if record {
                            written.push(w);
                        }
                    }
                }
                Operation::DelayNs(ns) => match pace {
                    Pace::Virtual => now += u64::from(*ns),
                    Pace::RealTime(delays) => {
                        // The bus is flushed first: the bytes so far take their time.
                        spin_real_until(origin, now);
                        match delays {
                            RealDelays::Sleep => {
                                std::thread::sleep(Duration::from_nanos(u64::from(*ns)))
                            }
                            RealDelays::Spin => {
                                spin_real_until(origin, real_since(origin) + u64::from(*ns))
                            }
                        }
                        now = now.max(real_since(origin));
                    }
                },
            }
        }
        if let Pace::RealTime(_) = pace {
            spin_real_until(origin, now);
        }
        // Chip select high resets the serial interface.
        chip.parse = Parse::Command;
        chip.out.clear();
        if record {
            chip.wire.push(written);
        }
        b.now_ns = now;
        Ok(())
    }
}

/// One chip's DRDY line (low: data ready).
#[derive(Debug, Clone)]
pub struct EmuDrdy {
    /// The board.
    pub board: SharedBoard,
    /// Which chip.
    pub chip: usize,
}

impl PinErrorType for EmuDrdy {
    type Error = EmuError;
}

impl InputPin for EmuDrdy {
    fn is_high(&mut self) -> Result<bool, EmuError> {
        self.is_low().map(|low| !low)
    }

    fn is_low(&mut self) -> Result<bool, EmuError> {
        let mut b = self.board.try_borrow_mut().map_err(|_| EmuError)?;
        b.sync();
        let now = b.now_ns;
        let chip = b.chips.get_mut(self.chip).ok_or(EmuError)?;
        chip.advance(now);
        Ok(chip.drdy_low_now())
    }
}

/// Delays and DRDY waits on the board's clock. As a [`DrdyWait`] it is the emulator's edge
/// event: it goes straight to the moment the first watched DRDY falls (or to the deadline),
/// in virtual time by setting the clock, in real time by spinning to it.
#[derive(Debug, Clone)]
pub struct EmuDelay {
    /// The board.
    pub board: SharedBoard,
}

impl DelayNs for EmuDelay {
    fn delay_ns(&mut self, ns: u32) {
        let Ok(mut b) = self.board.try_borrow_mut() else {
            return;
        };
        let pace = b.pace;
        match pace {
            Pace::Virtual => b.now_ns += u64::from(ns),
            Pace::RealTime(delays) => {
                drop(b);
                match delays {
                    RealDelays::Sleep => std::thread::sleep(Duration::from_nanos(u64::from(ns))),
                    RealDelays::Spin => {
                        let mut c = EmuClock {
                            board: self.board.clone(),
                        };
                        let until = c.now_ns().saturating_add(u64::from(ns));
                        while c.now_ns() < until {
                            std::hint::spin_loop();
                        }
                    }
                }
            }
        }
    }
}

impl DrdyWait<EmuDrdy> for EmuDelay {
    type Error = EmuError;

    fn now_ns(&mut self) -> u64 {
        let Ok(mut b) = self.board.try_borrow_mut() else {
            return u64::MAX;
        };
        b.sync();
        b.now_ns
    }

    fn wait_any(
        &mut self,
        lines: &mut [Option<&mut EmuDrdy>],
        _due_ns: u64,
        deadline_ns: u64,
    ) -> Result<bool, EmuError> {
        loop {
            if any_low(lines)? {
                return Ok(true);
            }
            let mut b = self.board.try_borrow_mut().map_err(|_| EmuError)?;
            b.sync();
            let now = b.now_ns;
            if now >= deadline_ns {
                return Ok(false);
            }
            let next = lines
                .iter()
                .flatten()
                .filter_map(|l| b.chips.get(l.chip).and_then(EmuChip::next_fall_ns))
                .min()
                .unwrap_or(deadline_ns)
                .min(deadline_ns)
                .max(now + 1);
            let pace = b.pace;
            match pace {
                Pace::Virtual => b.now_ns = next,
                Pace::RealTime(_) => {
                    let origin = b.origin_ns;
                    drop(b);
                    spin_real_until(origin, next);
                }
            }
        }
    }
}

/// The board's clock as a [`Clock`], for the waits of [`crate::wait`] on the emulator. In
/// virtual time a read costs [`CLOCK_READ_NS`] (a spin on it ends) and a sleep lasts what was
/// asked plus the board's `sleep_overshoot_ns`; in real time it is CLOCK_MONOTONIC and
/// `thread::sleep`. A board borrowed elsewhere reads as the end of time, which ends any wait.
#[derive(Debug, Clone)]
pub struct EmuClock {
    /// The board.
    pub board: SharedBoard,
}

impl Clock for EmuClock {
    fn now_ns(&mut self) -> u64 {
        let Ok(mut b) = self.board.try_borrow_mut() else {
            return u64::MAX;
        };
        let pace = b.pace;
        match pace {
            Pace::Virtual => b.now_ns += CLOCK_READ_NS,
            Pace::RealTime(_) => b.sync(),
        }
        b.now_ns
    }

    fn sleep_ns(&mut self, ns: u64) {
        let Ok(mut b) = self.board.try_borrow_mut() else {
            return;
        };
        let pace = b.pace;
        match pace {
            Pace::Virtual => b.now_ns += ns.saturating_add(b.sleep_overshoot_ns),
            Pace::RealTime(_) => {
                drop(b);
                std::thread::sleep(Duration::from_nanos(ns));
            }
        }
    }
}
