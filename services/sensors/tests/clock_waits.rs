//! The driver's waits by the clock: timeouts last what they say on the monotonic clock however
//! long a sleep really takes, short delays spin instead of sleeping, and sweeps through the
//! clock-timed waits still give every channel its own code, in virtual and in real time.

mod common;
use common::*;
use embedded_hal::delay::DelayNs;
use embedded_hal::digital::{ErrorType, InputPin};
use qolo_sensors::ads1256::{AdsError, ChipSetup, DRATE_30K};
use qolo_sensors::ads1256_emu::{
    board, board_real_time, driver, EmuClock, EmuDelay, EmuDrdy, RealDelays, SharedBoard,
};
use qolo_sensors::sweep::SweepError;
use qolo_sensors::wait::{ClockDelay, DrdyWait, MonotonicClock, SleepGranularity, SpinWait};
use std::convert::Infallible;
use std::time::Instant;

const TIMEOUT_US: u32 = 5_000;
/// What a sleep costs beyond the time asked on a normal Linux thread (50 us of timer slack and
/// the wake-up), put on the emulator's virtual clock.
const OVERSHOOT_NS: u64 = 60_000;

fn spin_wait(b: &SharedBoard) -> SpinWait<EmuClock> {
    let mut clock = EmuClock { board: b.clone() };
    let g = SleepGranularity::measure(&mut clock);
    SpinWait::new(clock, g)
}

/// Board time per sweep over `n` sweeps through `wait`, checking every code.
fn sweep_ns<W: DrdyWait<EmuDrdy>>(b: &SharedBoard, wait: &mut W, n: u64, timeout_us: u32) -> u64 {
    let mut band = ramp_band(b);
    band.init(wait, timeout_us).expect("init");
    let start = b.borrow().now_ns;
    for k in 0..n {
        let codes = band.sweep(wait, timeout_us).expect("sweep");
        assert_eq!(codes, ramp_codes(), "sweep {k}");
    }
    for c in &b.borrow().chips {
        assert!(c.violations.is_empty(), "{:?}", c.violations);
    }
    (b.borrow().now_ns - start) / n
}

fn one_input() -> ChipSetup {
    ChipSetup {
        drate: DRATE_30K,
        pga: 0,
        buffer: false,
        auto_calibration: true,
        inputs: [0; 8],
        n_inputs: 1,
    }
}

/// A DRDY line that never falls.
struct Dead;
impl ErrorType for Dead {
    type Error = Infallible;
}
impl InputPin for Dead {
    fn is_high(&mut self) -> Result<bool, Infallible> {
        Ok(true)
    }
    fn is_low(&mut self) -> Result<bool, Infallible> {
        Ok(false)
    }
}

#[test]
fn sweeps_through_the_clock_timed_wait_give_every_channel_its_code_as_fast_as_edges() {
    let edges = board(2, 1_920_000);
    let by_edge = sweep_ns(
        &edges,
        &mut EmuDelay {
            board: edges.clone(),
        },
        100,
        TIMEOUT_US,
    );
    let b = board(2, 1_920_000);
    b.borrow_mut().sleep_overshoot_ns = OVERSHOOT_NS;
    let mut wait = spin_wait(&b);
    assert!(wait.granularity().typical_ns >= OVERSHOOT_NS);
    let by_spin = sweep_ns(&b, &mut wait, 100, TIMEOUT_US);
    // Asleep until just before each DRDY, then a spin: late on the edges by no more than the
    // clock reads of the spin.
    assert!(by_spin < 2_500_000, "{by_spin} ns per sweep");
    assert!(
        by_spin <= by_edge + by_edge / 50,
        "spin {by_spin} ns against edges {by_edge} ns per sweep"
    );
}

#[test]
fn the_emulated_edges_cycle_at_the_datasheets_multiplexer_throughput() {
    // SBAS288K Table 14: 4374 conversions/s at 30 kSPS; two chips of five in parallel.
    let b = board(2, 1_920_000);
    let per_sweep = sweep_ns(&b, &mut EmuDelay { board: b.clone() }, 50, TIMEOUT_US);
    let per_conversion = per_sweep as f64 / 5.0;
    assert!(
        (1e9 / per_conversion - 4374.0).abs() < 50.0,
        "{per_conversion} ns per conversion"
    );
}

#[test]
fn a_timeout_lasts_what_it_says_on_the_clock_however_long_each_sleep_takes() {
    // Each sleep lasts 60 us more than asked: a timeout counted as requested 5 us sleeps would
    // last 13 times as long as it says.
    let b = board(1, 1_920_000);
    b.borrow_mut().sleep_overshoot_ns = OVERSHOOT_NS;
    b.borrow_mut().chips[0].silent = true;
    let mut c = driver(&b, 0, one_input());
    let mut wait = spin_wait(&b);
    let start = b.borrow().now_ns;
    let err = c.init(&mut wait, 2_000).expect_err("silent chip");
    let waited = b.borrow().now_ns - start;
    assert!(
        matches!(err, AdsError::Timeout { during: "reset", waited_us } if (2_000..2_100).contains(&waited_us)),
        "{err:?}"
    );
    // Past the deadline by at most one short sleep.
    assert!(
        (2_000_000..2_000_000 + 10_000 + OVERSHOOT_NS + 1_000).contains(&waited),
        "waited {waited} ns"
    );
}

#[test]
fn a_sweep_timeout_runs_on_the_clock_and_names_the_silent_chip() {
    let b = board(2, 1_920_000);
    b.borrow_mut().sleep_overshoot_ns = OVERSHOOT_NS;
    let mut band = ramp_band(&b);
    let mut wait = spin_wait(&b);
    band.init(&mut wait, TIMEOUT_US).expect("init");
    band.sweep(&mut wait, 1_000).expect("first sweep");
    b.borrow_mut().chips[0].silent = true;
    let start = b.borrow().now_ns;
    let err = band.sweep(&mut wait, 1_000).expect_err("timeout");
    let waited = b.borrow().now_ns - start;
    assert!(
        matches!(
            err,
            SweepError {
                chip: 0,
                error: AdsError::Timeout {
                    during: "a sweep",
                    ..
                }
            }
        ),
        "{err:?}"
    );
    // Chip 1 delivers its five meanwhile, each seen as it falls (228.8 us a cycle), although
    // chip 0 is overdue; its last one starts the 1 ms; then at most one short sleep.
    assert!(
        waited < 5 * 230_000 + 1_000_000 + 10_000 + OVERSHOOT_NS + 1_000,
        "waited {waited} ns"
    );
}

#[test]
fn a_spin_delay_of_5_us_takes_at_least_5_us_and_does_not_sleep() {
    let g = SleepGranularity::measure(&mut MonotonicClock);
    let mut d = ClockDelay::new(MonotonicClock, g);
    let mut best = u128::MAX;
    for _ in 0..20 {
        let t0 = Instant::now();
        d.delay_ns(5_000);
        let took = t0.elapsed().as_nanos();
        assert!(took >= 5_000, "a 5 us delay returned after {took} ns");
        best = best.min(took);
    }
    // A sleep would take the timer slack (50 us) at least.
    assert!(best < 40_000, "best 5 us delay took {best} ns: it slept");
}

#[test]
fn a_level_wait_times_out_after_its_monotonic_timeout_not_after_a_count_of_sleeps() {
    let g = SleepGranularity::measure(&mut MonotonicClock);
    let mut wait = SpinWait::new(MonotonicClock, g);
    let mut best = u128::MAX;
    // The best of three: a loaded VM may deschedule one attempt.
    for _ in 0..3 {
        let t0 = Instant::now();
        let now = qolo_mesh::now_ns();
        let ready = wait
            .wait_any(&mut [Some(&mut Dead)], now, now + 5_000_000)
            .expect("wait");
        let took = t0.elapsed().as_nanos();
        assert!(!ready);
        assert!(took >= 5_000_000, "a 5 ms timeout returned after {took} ns");
        best = best.min(took);
    }
    // 1000 polls with 5 us sleeps, the old way, take over 50 ms here.
    assert!(best < 8_000_000, "a 5 ms timeout took {best} ns");
}

#[test]
fn a_real_time_emulated_sweep_through_the_clock_timed_waits_gives_the_right_codes() {
    let b = board_real_time(2, 1_920_000, RealDelays::Spin);
    let mut wait = SpinWait::new(
        EmuClock { board: b.clone() },
        SleepGranularity::measure(&mut MonotonicClock),
    );
    // A generous timeout: a busy VM may stop this thread for milliseconds.
    let per_sweep = sweep_ns(&b, &mut wait, 20, 100_000);
    // The chips alone take about 1.1 ms; this only checks that real time went by.
    assert!(per_sweep >= 1_000_000, "{per_sweep} ns per sweep");
}
