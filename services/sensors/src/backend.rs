//! The two sources of a sweep and of the switch lines: the real board (spidev, GPIO character
//! device) and the emulated one the sim feeds. Both read the torso band through the same
//! ADS1256 driver.
//!
//! On the board every wait is by the clock: DRDY by its falling edges from the GPIO character
//! device ([`EdgeWait`], by level if the controller has no edge events), t6 and t11 by a spin
//! on CLOCK_MONOTONIC ([`ClockDelay`]), timeouts measured on that clock.

use crate::ads1256::{Ads1256, AdsError};
use crate::ads1256_emu::{board, drivers, EmuDelay, EmuDrdy, EmuError, EmuSpi, SharedBoard};
use crate::edge::{EdgeLine, EdgeStats, EdgeWait};
use crate::sweep::{plan, Band};
use crate::wait::{ClockDelay, MonotonicClock, SleepGranularity};
use crate::LINES;
use embedded_hal::digital::{ErrorType, InputPin, OutputPin};
use embedded_hal_bus::spi::ExclusiveDevice;
use linux_embedded_hal::gpio_cdev::{
    Chip, EventRequestFlags, LineEventHandle, LineHandle, LineRequestFlags,
};
use linux_embedded_hal::spidev::{SpiModeFlags, SpidevOptions};
use linux_embedded_hal::{CdevPin, SpidevBus};
use qolo_config::{AdcConfig, GpioConfig, CHANNELS};
use std::os::fd::{AsFd, BorrowedFd};

/// One sweep of the bar channels, as raw codes in bar order.
pub trait TorsoAdc {
    /// What a failed sweep says: which chip, and what to check.
    type Error: std::fmt::Display + std::fmt::Debug;
    /// Converts every channel once; the error says which chip and what to check.
    fn sweep(&mut self) -> Result<[i32; CHANNELS], Self::Error>;
}

/// A sweep failed on one chip of a board. Made without allocating (a failing board fails
/// every cycle), said as `BOARD CHIP: what happened`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SweepFailed<E> {
    /// Which board: `"ADS1256"` or `"emulated ADS1256"`.
    pub board: &'static str,
    /// Which chip, from 0.
    pub chip: usize,
    /// What happened.
    pub error: AdsError<E>,
}

impl<E: std::fmt::Debug> std::fmt::Display for SweepFailed<E> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} {}: {}", self.board, self.chip, self.error)
    }
}

impl<E: std::fmt::Debug> std::error::Error for SweepFailed<E> {}

/// A failed sweep of the emulated board.
pub type EmulatedSweepFailed = SweepFailed<EmuError>;

/// A failed sweep of the real board.
pub type HardwareSweepFailed = SweepFailed<<HwSpi as embedded_hal::spi::ErrorType>::Error>;

/// The switch lines' electrical levels (true = high), in `Lines` order.
pub trait SwitchLines {
    /// Reads every line once.
    fn levels(&mut self) -> Result<[bool; LINES], String>;
}

/// The emulated board: the sim's voltages go in, codes come out of the real driver.
pub struct EmulatedAdc {
    board: SharedBoard,
    band: Band<EmuSpi, EmuDrdy>,
    delay: EmuDelay,
    map: [[u8; 2]; CHANNELS],
    timeout_us: u32,
}

impl EmulatedAdc {
    /// Chips as in `[sensors.adc]`, reset, configured and calibrated.
    pub fn new(cfg: &AdcConfig, timeout_us: u32) -> Result<EmulatedAdc, String> {
        let (setups, slots) = plan(cfg)?;
        let b = board(setups.len(), cfg.spi_hz);
        let mut band = Band::new(drivers(&b, setups), slots);
        let mut delay = EmuDelay { board: b.clone() };
        band.init(&mut delay, timeout_us)
            .map_err(|e| format!("emulated ADS1256 {}: {}", e.chip, e.error))?;
        Ok(EmulatedAdc {
            board: b,
            band,
            delay,
            map: cfg.channel_map,
            timeout_us,
        })
    }

    /// Puts the voltage of each bar channel [mV] on its chip input.
    pub fn set_inputs_mv(&mut self, bar_mv: &[f64; CHANNELS]) {
        if let Ok(mut b) = self.board.try_borrow_mut() {
            for (&[chip, ain], &mv) in self.map.iter().zip(bar_mv) {
                if let Some(slot) = b
                    .chips
                    .get_mut(usize::from(chip))
                    .and_then(|c| c.input_mv.get_mut(usize::from(ain)))
                {
                    *slot = mv;
                }
            }
        }
    }

    /// Emulated time the last sweeps took [ns] since start.
    pub fn now_ns(&self) -> u64 {
        self.board.try_borrow().map(|b| b.now_ns).unwrap_or(0)
    }
}

impl TorsoAdc for EmulatedAdc {
    type Error = EmulatedSweepFailed;
    fn sweep(&mut self) -> Result<[i32; CHANNELS], EmulatedSweepFailed> {
        self.band
            .sweep(&mut self.delay, self.timeout_us)
            .map_err(|e| SweepFailed {
                board: "emulated ADS1256",
                chip: e.chip,
                error: e.error,
            })
    }
}

/// One chip's select on the real bus: its own GPIO line around spidev transfers, the t6 and
/// t11 waits between them spun on the clock.
type HwSpi = ExclusiveDevice<SpidevBus, CdevPin, ClockDelay<MonotonicClock>>;

/// A DRDY line on the GPIO character device: with falling-edge events when the GPIO
/// controller gives them, else read by level.
#[derive(Debug)]
pub enum DrdyLine {
    /// Requested for falling-edge events; its level is read through the same handle.
    Edge(LineEventHandle),
    /// An input without events.
    Level(LineHandle),
}

/// A GPIO character device call failed.
#[derive(Debug)]
pub struct LineError(pub linux_embedded_hal::gpio_cdev::Error);

impl embedded_hal::digital::Error for LineError {
    fn kind(&self) -> embedded_hal::digital::ErrorKind {
        embedded_hal::digital::ErrorKind::Other
    }
}

impl ErrorType for DrdyLine {
    type Error = LineError;
}

impl InputPin for DrdyLine {
    fn is_high(&mut self) -> Result<bool, LineError> {
        let v = match self {
            DrdyLine::Edge(h) => h.get_value(),
            DrdyLine::Level(h) => h.get_value(),
        };
        v.map(|v| v != 0).map_err(LineError)
    }

    fn is_low(&mut self) -> Result<bool, LineError> {
        self.is_high().map(|high| !high)
    }
}

impl EdgeLine for DrdyLine {
    fn event_fd(&self) -> Option<BorrowedFd<'_>> {
        match self {
            DrdyLine::Edge(h) => Some(h.as_fd()),
            DrdyLine::Level(_) => None,
        }
    }

    fn take_edge(&mut self) -> Result<Option<u64>, LineError> {
        match self {
            DrdyLine::Edge(h) => h
                .get_event()
                .map(|e| Some(e.timestamp()))
                .map_err(LineError),
            DrdyLine::Level(_) => Ok(None),
        }
    }
}

/// The real board: spidev for the bus, the GPIO character device for chip selects, DRDY
/// and reset.
pub struct HardwareAdc {
    band: Band<HwSpi, DrdyLine>,
    wait: EdgeWait<MonotonicClock>,
    timeout_us: u32,
    granularity: SleepGranularity,
    warnings: Vec<String>,
    /// Held so that the kernel keeps the line ours (and high: out of reset).
    _reset: CdevPin,
}

fn line(
    chip: &mut Chip,
    path: &str,
    offset: u32,
    flags: LineRequestFlags,
    default: u8,
    what: &str,
) -> Result<CdevPin, String> {
    let handle = chip
        .get_line(offset)
        .and_then(|l| l.request(flags, default, "qolo-sensors"))
        .map_err(|e| {
            format!("{path} line {offset} ({what}): {e}: check the offset with gpioinfo and that nothing else holds it")
        })?;
    CdevPin::new(handle).map_err(|e| format!("{path} line {offset} ({what}): {e}"))
}

/// Requests a DRDY line for falling-edge events, or as a plain input (with a warning that
/// says so) when the GPIO controller cannot give events for it.
fn drdy_line(
    chip: &mut Chip,
    path: &str,
    offset: u32,
) -> Result<(DrdyLine, Option<String>), String> {
    let held = |e: &dyn std::fmt::Display| {
        format!("{path} line {offset} (ADC DRDY): {e}: check the offset with gpioinfo and that nothing else holds it")
    };
    let l = chip.get_line(offset).map_err(|e| held(&e))?;
    match l.events(
        LineRequestFlags::INPUT,
        EventRequestFlags::FALLING_EDGE,
        "qolo-sensors",
    ) {
        Ok(h) => Ok((DrdyLine::Edge(h), None)),
        Err(no_events) => {
            let h = l
                .request(LineRequestFlags::INPUT, 0, "qolo-sensors")
                .map_err(|e| held(&e))?;
            Ok((
                DrdyLine::Level(h),
                Some(format!(
                    "{path} line {offset} (ADC DRDY): no edge events ({no_events}): DRDY is read by level, spinning near each conversion (more CPU)"
                )),
            ))
        }
    }
}

impl HardwareAdc {
    /// Opens the chips of `[sensors.adc]`, pulses reset, and starts them.
    pub fn open(cfg: &AdcConfig, timeout_us: u32) -> Result<HardwareAdc, String> {
        let (setups, slots) = plan(cfg)?;
        // What a sleep of this thread costs, for waits that must sleep and then spin.
        let granularity = SleepGranularity::measure(&mut MonotonicClock);
        let mut warnings = Vec::new();
        let mut gpio = Chip::new(&cfg.gpiochip).map_err(|e| {
            format!(
                "{}: {e}: is the GPIO driver loaded, and may this user open it (deploy/udev)?",
                cfg.gpiochip
            )
        })?;
        let mut reset = line(
            &mut gpio,
            &cfg.gpiochip,
            cfg.reset_line,
            LineRequestFlags::OUTPUT,
            1,
            "ADC reset",
        )?;
        // RESET low for at least 4 master-clock periods; 1 ms is plenty.
        let _ = reset.set_low();
        std::thread::sleep(std::time::Duration::from_millis(1));
        let _ = reset.set_high();
        let mut chips = Vec::new();
        for (i, s) in setups.into_iter().enumerate() {
            let (Some(path), Some(&cs), Some(&drdy)) = (
                cfg.spi_devices.get(i),
                cfg.cs_lines.get(i),
                cfg.drdy_lines.get(i),
            ) else {
                return Err(format!(
                    "sensors.adc: chip {i} needs spi_devices, cs_lines and drdy_lines"
                ));
            };
            let mut bus = SpidevBus::open(path).map_err(|e| {
                format!(
                    "{path}: {e}: is SPI enabled in the BIOS and spidev bound (deploy/README.md)?"
                )
            })?;
            bus.configure(
                &SpidevOptions::new()
                    .bits_per_word(8)
                    .max_speed_hz(cfg.spi_hz)
                    .mode(SpiModeFlags::SPI_MODE_1)
                    .build(),
            )
            .map_err(|e| format!("{path}: SPI mode 1 at {} Hz refused: {e}", cfg.spi_hz))?;
            let cs = line(
                &mut gpio,
                &cfg.gpiochip,
                cs,
                LineRequestFlags::OUTPUT,
                1,
                "ADC chip select",
            )?;
            let (drdy, warning) = drdy_line(&mut gpio, &cfg.gpiochip, drdy)?;
            warnings.extend(warning);
            let dev = ExclusiveDevice::new(bus, cs, ClockDelay::new(MonotonicClock, granularity))
                .map_err(|e| format!("{path}: chip select: {e:?}"))?;
            chips.push(Ads1256::new(dev, drdy, s));
        }
        let mut band = Band::new(chips, slots);
        let mut wait = EdgeWait::new(MonotonicClock, granularity);
        band.init(&mut wait, timeout_us).map_err(|e| {
            format!(
                "ADS1256 {} ({}): {}",
                e.chip,
                cfg.spi_devices.get(e.chip).map_or("?", String::as_str),
                e.error
            )
        })?;
        Ok(HardwareAdc {
            band,
            wait,
            timeout_us,
            granularity,
            warnings,
            _reset: reset,
        })
    }

    /// What the edge wait has seen since the chips were opened.
    pub fn edge_stats(&self) -> EdgeStats {
        self.wait.stats()
    }

    /// The sleep overshoot measured at open.
    pub fn granularity(&self) -> SleepGranularity {
        self.granularity
    }

    /// What open found degraded but usable (DRDY lines without edge events), to say once.
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }
}

impl TorsoAdc for HardwareAdc {
    type Error = HardwareSweepFailed;
    fn sweep(&mut self) -> Result<[i32; CHANNELS], HardwareSweepFailed> {
        self.band
            .sweep(&mut self.wait, self.timeout_us)
            .map_err(|e| SweepFailed {
                board: "ADS1256",
                chip: e.chip,
                error: e.error,
            })
    }
}

/// The switch lines on the GPIO character device.
pub struct CdevLines {
    pins: Vec<CdevPin>,
}

impl CdevLines {
    /// Requests every line of `[sensors.gpio]` as an input.
    pub fn open(cfg: &GpioConfig) -> Result<CdevLines, String> {
        let mut chip = Chip::new(&cfg.gpiochip).map_err(|e| {
            format!(
                "{}: {e}: may this user open it (deploy/udev)?",
                cfg.gpiochip
            )
        })?;
        let names = [
            "lever",
            "standing",
            "sitting",
            "reset",
            "emergency",
            "brake",
        ];
        let pins = cfg
            .lines
            .iter()
            .zip(names)
            .map(|(&offset, name)| {
                line(
                    &mut chip,
                    &cfg.gpiochip,
                    offset,
                    LineRequestFlags::INPUT,
                    0,
                    name,
                )
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(CdevLines { pins })
    }
}

impl SwitchLines for CdevLines {
    fn levels(&mut self) -> Result<[bool; LINES], String> {
        let mut out = [false; LINES];
        for (o, p) in out.iter_mut().zip(self.pins.iter_mut()) {
            *o = p.is_high().map_err(|e| format!("GPIO read: {e}"))?;
        }
        Ok(out)
    }
}
