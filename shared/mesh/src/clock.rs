//! The monotonic clock and the cyclic tick. All timing in Qolo uses CLOCK_MONOTONIC: a wall
//! clock step changes nothing.

use nix::sys::time::TimeSpec;
use nix::time::{clock_gettime, clock_nanosleep, ClockId, ClockNanosleepFlags};

/// CLOCK_MONOTONIC now [ns]. Shared by all processes on the machine, so stamps compare across
/// processes.
pub fn now_ns() -> u64 {
    match clock_gettime(ClockId::CLOCK_MONOTONIC) {
        Ok(t) => (t.tv_sec() as u64)
            .saturating_mul(1_000_000_000)
            .saturating_add(t.tv_nsec() as u64),
        // CLOCK_MONOTONIC cannot fail on Linux; 0 reads as "infinitely old" everywhere.
        Err(_) => 0,
    }
}

/// Sleeps until the absolute monotonic time `deadline_ns` (returns at once if it has passed).
pub fn sleep_until(deadline_ns: u64) {
    let ts = TimeSpec::new(
        (deadline_ns / 1_000_000_000) as _,
        (deadline_ns % 1_000_000_000) as _,
    );
    // EINTR (a signal) just ends the sleep early; the caller's loop checks its deadline again.
    let _ = clock_nanosleep(
        ClockId::CLOCK_MONOTONIC,
        ClockNanosleepFlags::TIMER_ABSTIME,
        &ts,
    );
}

/// A fixed-rate tick on absolute deadlines: no drift, and a late cycle is counted, not hidden.
#[derive(Debug)]
pub struct Tick {
    period_ns: u64,
    next_ns: u64,
    misses: u64,
}

impl Tick {
    /// A tick with the given period whose first deadline is one period from now.
    pub fn new(period_ns: u64) -> Tick {
        Tick {
            period_ns,
            next_ns: now_ns() + period_ns,
            misses: 0,
        }
    }

    /// Sleeps to the next deadline and returns it. If a whole period was missed, the schedule
    /// skips ahead (no burst of catch-up cycles) and the miss is counted.
    pub fn wait(&mut self) -> u64 {
        sleep_until(self.next_ns);
        let deadline = self.next_ns;
        let now = now_ns();
        self.next_ns += self.period_ns;
        if now > self.next_ns {
            self.misses += 1;
            let behind = (now - self.next_ns) / self.period_ns + 1;
            self.next_ns += behind * self.period_ns;
        }
        deadline
    }

    /// Deadlines missed by more than a period since start.
    pub fn misses(&self) -> u64 {
        self.misses
    }

    /// The period [ns].
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_clock_moves_forward() {
        let a = now_ns();
        let b = now_ns();
        assert!(a > 0 && b >= a);
    }

    #[test]
    fn tick_deadlines_are_exact_multiples_of_the_period() {
        // A late wake (a loaded or paused VM) skips whole periods, never shifts the grid.
        let mut t = Tick::new(1_000_000);
        let d1 = t.wait();
        for _ in 0..5 {
            let d2 = t.wait();
            assert!(
                d2 > d1 && (d2 - d1).is_multiple_of(1_000_000),
                "{d1} -> {d2}"
            );
            assert!(now_ns() >= d2);
        }
    }
}
