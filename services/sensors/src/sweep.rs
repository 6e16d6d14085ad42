//! One sweep of the torso band over one or two ADS1256: every bar channel converted once, the
//! chips settling in parallel (each has its own chip select and DRDY), so two chips of five
//! inputs sweep about twice as fast as one of ten. While no chip is ready the sweep waits on
//! every chip it still needs at once, through a [`DrdyWait`], until the first is due; its
//! timeout runs on that wait's monotonic clock.

use crate::ads1256::{settle_ns, Ads1256, AdsError, ChipSetup, MAX_INPUTS};
use crate::wait::{DrdyWait, MAX_WAIT_LINES};
use embedded_hal::digital::InputPin;
use embedded_hal::spi::SpiDevice;
use qolo_config::{AdcConfig, CHANNELS};

/// A chip this long past its due time is late [ns]: on the board DRDY comes some 20-100 us
/// after t18 (the transfers before WAKEUP, the edge's latency).
const LATE_NS: u64 = 100_000;

/// Where bar channel `i` is read: chip, and index into that chip's input list.
type Slot = (usize, usize);

/// The chips' set-ups and the bar-channel map, from `[sensors.adc]`.
pub fn plan(cfg: &AdcConfig) -> Result<(Vec<ChipSetup>, [Slot; CHANNELS]), String> {
    let chips = cfg.chips();
    let mut setups: Vec<ChipSetup> = (0..chips)
        .map(|_| ChipSetup {
            drate: cfg.drate,
            pga: cfg.pga,
            buffer: cfg.buffer,
            auto_calibration: cfg.auto_calibration,
            inputs: [0; MAX_INPUTS],
            n_inputs: 0,
        })
        .collect();
    let mut slots = [(0, 0); CHANNELS];
    for (bar, (&[chip, ain], slot)) in cfg.channel_map.iter().zip(slots.iter_mut()).enumerate() {
        let s = setups.get_mut(usize::from(chip)).ok_or_else(|| {
            format!("sensors.adc.channel_map[{bar}]: chip {chip}, only {chips} in spi_devices")
        })?;
        if s.inputs().contains(&ain) {
            return Err(format!(
                "sensors.adc.channel_map[{bar}]: chip {chip} input {ain} is read twice"
            ));
        }
        let idx = s.n_inputs;
        let place = s.inputs.get_mut(idx).ok_or_else(|| {
            format!("sensors.adc.channel_map: more than {MAX_INPUTS} inputs on chip {chip}")
        })?;
        *place = ain;
        s.n_inputs += 1;
        *slot = (usize::from(chip), idx);
    }
    if let Some(c) = setups.iter().position(|s| s.n_inputs == 0) {
        return Err(format!(
            "sensors.adc.channel_map reads nothing from chip {c}: drop its spi_devices entry"
        ));
    }
    Ok((setups, slots))
}

/// Chip `c` still lacks a conversion of this sweep.
fn wants<SPI: SpiDevice, DRDY: InputPin>(
    c: &Ads1256<SPI, DRDY>,
    got: &[Option<i32>; MAX_INPUTS],
) -> bool {
    got.iter().take(c.setup().n_inputs).any(Option::is_none)
}

/// A sweep failed on chip `chip`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SweepError<E> {
    /// Which chip.
    pub chip: usize,
    /// What happened.
    pub error: AdsError<E>,
}

/// The band's chips and where each bar channel comes from.
#[derive(Debug)]
pub struct Band<SPI, DRDY> {
    chips: Vec<Ads1256<SPI, DRDY>>,
    slots: [Slot; CHANNELS],
    /// Per chip, the codes of this sweep so far; kept so a sweep allocates nothing.
    got: Vec<[Option<i32>; MAX_INPUTS]>,
    /// Per chip, when its next DRDY is due on the wait's clock [ns] (0: now).
    due_ns: Vec<u64>,
}

impl<SPI, DRDY> Band<SPI, DRDY>
where
    SPI: SpiDevice,
    DRDY: InputPin,
{
    /// The chips, in `spi_devices` order, with the bar map from [`plan`].
    pub fn new(chips: Vec<Ads1256<SPI, DRDY>>, slots: [Slot; CHANNELS]) -> Self {
        let got = vec![[None; MAX_INPUTS]; chips.len()];
        let due_ns = vec![0; chips.len()];
        Band {
            chips,
            slots,
            got,
            due_ns,
        }
    }

    /// Starts every chip ([`Ads1256::init`]).
    pub fn init<W: DrdyWait<DRDY>>(
        &mut self,
        wait: &mut W,
        timeout_us: u32,
    ) -> Result<(), SweepError<SPI::Error>> {
        for (chip, c) in self.chips.iter_mut().enumerate() {
            c.init(wait, timeout_us)
                .map_err(|error| SweepError { chip, error })?;
        }
        let now = wait.now_ns();
        for (d, c) in self.due_ns.iter_mut().zip(&self.chips) {
            *d = now.saturating_add(settle_ns(c.setup().drate));
        }
        Ok(())
    }

    /// Converts every input of every chip once, in bar order. `timeout_us` bounds the wait for
    /// any chip's next DRDY, on `wait`'s clock.
    pub fn sweep<W: DrdyWait<DRDY>>(
        &mut self,
        wait: &mut W,
        timeout_us: u32,
    ) -> Result<[i32; CHANNELS], SweepError<SPI::Error>> {
        self.got.iter_mut().for_each(|g| *g = [None; MAX_INPUTS]);
        let got = &mut self.got;
        let timeout_ns = u64::from(timeout_us) * 1000;
        let mut left: usize = self.chips.iter().map(|c| c.setup().n_inputs).sum();
        let mut since_ns = wait.now_ns();
        while left > 0 {
            let mut progress = false;
            for (chip, ((c, g), due)) in self
                .chips
                .iter_mut()
                .zip(got.iter_mut())
                .zip(self.due_ns.iter_mut())
                .enumerate()
            {
                if !wants(c, g) {
                    continue;
                }
                let ready = c.is_ready().map_err(|error| SweepError { chip, error })?;
                if !ready {
                    continue;
                }
                // The next conversion starts in this transaction: not before now + t18.
                let started = wait.now_ns();
                let (idx, code) = c
                    .read_and_advance()
                    .map_err(|error| SweepError { chip, error })?;
                *due = started.saturating_add(settle_ns(c.setup().drate));
                // Only a conversion this sweep still lacked is progress: a chip whose DRDY
                // stays low and repeats an input times out instead of spinning here.
                if let Some(slot @ None) = g.get_mut(idx) {
                    *slot = Some(code);
                    left -= 1;
                    progress = true;
                }
            }
            let now = wait.now_ns();
            if progress {
                since_ns = now;
                continue;
            }
            // The first chip still lacking a conversion: the one a failure is blamed on.
            let lagging = self
                .chips
                .iter()
                .zip(got.iter())
                .position(|(c, g)| wants(c, g))
                .unwrap_or(0);
            let waited_ns = now.saturating_sub(since_ns);
            if waited_ns >= timeout_ns {
                return Err(SweepError {
                    chip: lagging,
                    error: AdsError::Timeout {
                        during: "a sweep",
                        waited_us: u32::try_from(waited_ns / 1000).unwrap_or(u32::MAX),
                    },
                });
            }
            // When the first chip is due; a chip already late is left out, so that a dead
            // one does not hold the wait for the others in its slow, late-chip mode.
            let due = self
                .chips
                .iter()
                .zip(got.iter())
                .zip(&self.due_ns)
                .filter(|((c, g), d)| wants(c, g) && d.saturating_add(LATE_NS) > now)
                .map(|(_, d)| *d)
                .min()
                .unwrap_or(now);
            let mut waiting = self
                .chips
                .iter_mut()
                .zip(got.iter())
                .filter(|(c, g)| wants(c, g))
                .map(|(c, _)| c.drdy_mut());
            let mut lines: [Option<&mut DRDY>; MAX_WAIT_LINES] =
                std::array::from_fn(|_| waiting.next());
            wait.wait_any(&mut lines, due, since_ns.saturating_add(timeout_ns))
                .map_err(|e| SweepError {
                    chip: lagging,
                    error: AdsError::Drdy(format!("{e:?}")),
                })?;
        }
        let mut codes = [0i32; CHANNELS];
        for (code, &(chip, idx)) in codes.iter_mut().zip(&self.slots) {
            *code = got
                .get(chip)
                .and_then(|g| g.get(idx).copied().flatten())
                .unwrap_or(0);
        }
        Ok(codes)
    }
}
