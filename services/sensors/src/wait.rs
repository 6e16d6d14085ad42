//! Waiting by the clock: how the ADS1256 driver waits for DRDY and does the datasheet's
//! microsecond delays (t6, t11). Every wait ends by a deadline read from a monotonic clock,
//! never by adding up requested sleeps: on Linux a `thread::sleep` of 5 us lasts 55 us or more
//! (a normal thread's 50 us timer slack, plus the wake-up), so a timeout counted as 2000 sleeps
//! of 5 us lasts about 0.1 s, not 10 ms.
//!
//! The [`Clock`] is passed in, so the emulator can run the same waits on its own time
//! ([`crate::ads1256_emu::EmuClock`]). Two ways to wait for DRDY implement [`DrdyWait`]:
//! [`SpinWait`] reads the lines' levels on the clock (a spin near the moment DRDY is due, short
//! sleeps only for long waits), and [`crate::edge::EdgeWait`] sleeps in the kernel on the falling
//! edges of the GPIO character device.

use embedded_hal::delay::DelayNs;
use embedded_hal::digital::InputPin;
use std::fmt;
use std::time::Duration;

/// A wait shorter than this spins on the clock: no sleep can be that short.
pub const SPIN_BELOW_NS: u64 = 10_000;

/// Most DRDY lines one wait watches (the config allows 2 chips); the lines come in a fixed
/// array, so a wait allocates nothing.
pub const MAX_WAIT_LINES: usize = 8;

/// A monotonic clock, and a way to give the CPU away.
pub trait Clock {
    /// Monotonic time [ns], any origin: only differences count.
    fn now_ns(&mut self) -> u64;
    /// Gives the CPU away for at least `ns`; the OS may take longer ([`SleepGranularity`]).
    fn sleep_ns(&mut self, ns: u64);
}

impl<C: Clock + ?Sized> Clock for &mut C {
    fn now_ns(&mut self) -> u64 {
        (**self).now_ns()
    }

    fn sleep_ns(&mut self, ns: u64) {
        (**self).sleep_ns(ns)
    }
}

/// CLOCK_MONOTONIC (the mesh's clock, and the GPIO event timestamps' since Linux 5.7) and
/// `thread::sleep`.
#[derive(Debug, Clone, Copy, Default)]
pub struct MonotonicClock;

impl Clock for MonotonicClock {
    fn now_ns(&mut self) -> u64 {
        qolo_mesh::now_ns()
    }

    fn sleep_ns(&mut self, ns: u64) {
        std::thread::sleep(Duration::from_nanos(ns));
    }
}

/// How much later than asked a short sleep of this thread returns, measured on its clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SleepGranularity {
    /// The median overshoot of a 1 us sleep [ns].
    pub typical_ns: u64,
    /// The largest overshoot seen [ns].
    pub worst_ns: u64,
}

/// Sleeps of the calibration (about 60 us each on a normal thread).
const CALIBRATION_SLEEPS: usize = 21;

impl SleepGranularity {
    /// Measures a few 1 us sleeps on `clock` (about 1.3 ms on a normal Linux thread, 21 sleeps
    /// of 1 us that take some 60 us each; far less under SCHED_FIFO, which has no timer slack).
    pub fn measure(clock: &mut impl Clock) -> SleepGranularity {
        let mut over = [0u64; CALIBRATION_SLEEPS];
        for o in over.iter_mut() {
            let t0 = clock.now_ns();
            clock.sleep_ns(1_000);
            *o = clock.now_ns().saturating_sub(t0).saturating_sub(1_000);
        }
        over.sort_unstable();
        SleepGranularity {
            typical_ns: over.get(CALIBRATION_SLEEPS / 2).copied().unwrap_or(0),
            worst_ns: over.last().copied().unwrap_or(0),
        }
    }
}

/// Waits on `clock` until `until_ns`: sleeps while more than a sleep's overshoot plus
/// [`SPIN_BELOW_NS`] is left, then spins. Returns at or after `until_ns`, never before.
pub fn wait_until(clock: &mut impl Clock, granularity: SleepGranularity, until_ns: u64) {
    let margin = granularity.typical_ns.saturating_add(SPIN_BELOW_NS);
    loop {
        let now = clock.now_ns();
        if now >= until_ns {
            return;
        }
        let left = until_ns - now;
        if left > margin {
            clock.sleep_ns(left - margin);
        } else {
            std::hint::spin_loop();
        }
    }
}

/// `DelayNs` by the clock, for the delays inside SPI transactions (t6 = 6.5 us, t11 = 3.1 us):
/// under [`SPIN_BELOW_NS`] it spins, longer delays sleep and spin the end ([`wait_until`]).
#[derive(Debug, Clone, Copy)]
pub struct ClockDelay<C> {
    clock: C,
    granularity: SleepGranularity,
}

impl<C: Clock> ClockDelay<C> {
    /// Delays on `clock`, whose sleeps overshoot by `granularity`.
    pub fn new(clock: C, granularity: SleepGranularity) -> Self {
        ClockDelay { clock, granularity }
    }
}

impl<C: Clock> DelayNs for ClockDelay<C> {
    fn delay_ns(&mut self, ns: u32) {
        let until = self.clock.now_ns().saturating_add(u64::from(ns));
        wait_until(&mut self.clock, self.granularity, until);
    }
}

/// How a chip's driver waits for DRDY (low: a conversion is ready) on one or more lines.
pub trait DrdyWait<P> {
    /// What can go wrong reading the lines or waiting on them.
    type Error: fmt::Debug;

    /// Now on this wait's monotonic clock [ns]: deadlines and due times are on it.
    fn now_ns(&mut self) -> u64;

    /// Returns `Ok(true)` as soon as one of `lines` reads low, `Ok(false)` once `deadline_ns`
    /// has passed with none low; `None` entries are skipped. `due_ns` is when the caller expects
    /// the first DRDY (the chip's settling time after it started a conversion; 0 or a past time
    /// when it does not know): a wait without edge events sleeps until shortly before it and
    /// spins from there.
    fn wait_any(
        &mut self,
        lines: &mut [Option<&mut P>],
        due_ns: u64,
        deadline_ns: u64,
    ) -> Result<bool, Self::Error>;
}

/// One of `lines` reads low.
pub fn any_low<P: InputPin>(lines: &mut [Option<&mut P>]) -> Result<bool, P::Error> {
    for l in lines.iter_mut().flatten() {
        if l.is_low()? {
            return Ok(true);
        }
    }
    Ok(false)
}

/// DRDY by level, on the clock: sleeps until [`SPIN_BELOW_NS`] plus a sleep's overshoot before
/// DRDY is due, then reads the lines in a spin until one is low; a chip later than due by a
/// sleep's overshoot (spinning that long wakes no later than one sleep would) is read between
/// short sleeps until the deadline. For lines without edge events, and for the emulator.
#[derive(Debug, Clone, Copy)]
pub struct SpinWait<C> {
    clock: C,
    granularity: SleepGranularity,
}

impl<C: Clock> SpinWait<C> {
    /// Waits on `clock`, whose sleeps overshoot by `granularity`.
    pub fn new(clock: C, granularity: SleepGranularity) -> Self {
        SpinWait { clock, granularity }
    }

    /// The sleep overshoot it plans with.
    pub fn granularity(&self) -> SleepGranularity {
        self.granularity
    }
}

impl<C: Clock, P: InputPin> DrdyWait<P> for SpinWait<C> {
    type Error = P::Error;

    fn now_ns(&mut self) -> u64 {
        self.clock.now_ns()
    }

    fn wait_any(
        &mut self,
        lines: &mut [Option<&mut P>],
        due_ns: u64,
        deadline_ns: u64,
    ) -> Result<bool, P::Error> {
        if any_low(lines)? {
            return Ok(true);
        }
        // Asleep until shortly before DRDY is due, never past the deadline.
        wait_until(&mut self.clock, self.granularity, due_ns.min(deadline_ns));
        let now = self.clock.now_ns();
        let spin_until = now
            .max(due_ns)
            .saturating_add(self.granularity.typical_ns.max(SPIN_BELOW_NS));
        loop {
            if any_low(lines)? {
                return Ok(true);
            }
            let now = self.clock.now_ns();
            if now >= deadline_ns {
                return Ok(false);
            }
            if now < spin_until {
                std::hint::spin_loop();
            } else {
                // Late: a short sleep between reads (the wait still ends by the deadline).
                self.clock.sleep_ns((deadline_ns - now).min(SPIN_BELOW_NS));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::convert::Infallible;

    /// A clock that reads advance by 50 ns and whose sleeps last 60 us more than asked.
    struct FakeClock {
        now: u64,
        sleeps: u64,
        spins: u64,
    }

    const OVERSHOOT_NS: u64 = 60_000;

    impl Clock for FakeClock {
        fn now_ns(&mut self) -> u64 {
            self.now += 50;
            self.spins += 1;
            self.now
        }
        fn sleep_ns(&mut self, ns: u64) {
            self.sleeps += 1;
            self.now += ns + OVERSHOOT_NS;
        }
    }

    fn clock() -> FakeClock {
        FakeClock {
            now: 1_000_000,
            sleeps: 0,
            spins: 0,
        }
    }

    /// A DRDY line that never falls.
    struct NeverLow;
    impl embedded_hal::digital::ErrorType for NeverLow {
        type Error = Infallible;
    }
    impl InputPin for NeverLow {
        fn is_high(&mut self) -> Result<bool, Infallible> {
            Ok(true)
        }
        fn is_low(&mut self) -> Result<bool, Infallible> {
            Ok(false)
        }
    }

    #[test]
    fn the_granularity_is_the_median_overshoot_of_a_short_sleep() {
        let mut c = clock();
        let g = SleepGranularity::measure(&mut c);
        assert!(
            (OVERSHOOT_NS..OVERSHOOT_NS + 200).contains(&g.typical_ns),
            "{g:?}"
        );
        assert!(g.worst_ns >= g.typical_ns);
    }

    #[test]
    fn a_short_delay_spins_and_never_sleeps() {
        let mut c = clock();
        let g = SleepGranularity {
            typical_ns: OVERSHOOT_NS,
            worst_ns: OVERSHOOT_NS,
        };
        let t0 = c.now;
        ClockDelay::new(&mut c, g).delay_ns(7_000);
        assert_eq!(c.sleeps, 0, "t6 must not sleep");
        assert!(c.now - t0 >= 7_000 && c.now - t0 < 7_200, "{}", c.now - t0);
    }

    #[test]
    fn a_long_delay_sleeps_then_spins_to_its_end_without_overshooting() {
        let mut c = clock();
        let g = SleepGranularity {
            typical_ns: OVERSHOOT_NS,
            worst_ns: OVERSHOOT_NS,
        };
        let t0 = c.now;
        ClockDelay::new(&mut c, g).delay_ns(1_000_000);
        assert_eq!(c.sleeps, 1);
        let took = c.now - t0;
        assert!((1_000_000..1_000_200).contains(&took), "{took}");
    }

    #[test]
    fn a_wait_times_out_at_its_deadline_on_the_clock_not_after_a_count_of_sleeps() {
        // Every sleep here lasts 60 us more than asked: a timeout counted in requested sleeps
        // of 5 us would last 13 times as long as it says.
        let mut c = clock();
        let g = SleepGranularity {
            typical_ns: OVERSHOOT_NS,
            worst_ns: OVERSHOOT_NS,
        };
        let t0 = c.now;
        let deadline = t0 + 2_000_000;
        let mut pin = NeverLow;
        let ready = SpinWait::new(&mut c, g)
            .wait_any(&mut [Some(&mut pin)], t0, deadline)
            .unwrap_or(true);
        assert!(!ready);
        let waited = c.now - t0;
        // Late by at most one short sleep's overshoot past the deadline.
        assert!(
            (2_000_000..2_000_000 + SPIN_BELOW_NS + OVERSHOOT_NS + 200).contains(&waited),
            "waited {waited} ns"
        );
    }

    #[test]
    fn a_wait_sleeps_until_shortly_before_drdy_is_due_then_spins() {
        let mut c = clock();
        let g = SleepGranularity {
            typical_ns: OVERSHOOT_NS,
            worst_ns: OVERSHOOT_NS,
        };
        let t0 = c.now;
        let due = t0 + 200_000;
        let mut pin = NeverLow;
        // Deadline at the due time: the wait must get there in one sleep and a spin.
        let _ = SpinWait::new(&mut c, g).wait_any(&mut [Some(&mut pin)], due, due);
        assert_eq!(c.sleeps, 1);
        assert!(
            c.now >= due && c.now < due + 200,
            "{} past due",
            c.now - due
        );
    }
}
