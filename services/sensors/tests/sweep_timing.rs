//! How long one sweep of the ten channels takes in real time on this machine: the emulated
//! chips on CLOCK_MONOTONIC (their settling and SPI bytes take real time), read through the
//! driver with the waits as they were (DRDY polled between 5 us `thread::sleep`s, t6 and t11
//! slept, timeouts counted in requested sleeps) and as they are (a calibrated spin on the
//! clock, or an ideal edge), the loop paced by the mesh's absolute-deadline tick at 400 Hz.
//! Prints a table; asserts nothing about speed (a figure, not a test):
//!
//!     cargo test -p qolo-sensors --release --test sweep_timing -- --ignored --nocapture
//!
//! The emulator has no spidev or GPIO system calls: the board adds those (BENCHMARKS.md).

mod common;
use common::*;
use embedded_hal::digital::InputPin;
use nix::time::{clock_gettime, ClockId};
use qolo_config::AdcConfig;
use qolo_sensors::ads1256_emu::{
    board, board_real_time, EmuClock, EmuDelay, EmuDrdy, RealDelays, SharedBoard,
};
use qolo_sensors::wait::{any_low, DrdyWait, MonotonicClock, SleepGranularity, SpinWait};
use std::time::Duration;

/// 400 Hz.
const PERIOD_NS: u64 = 2_500_000;
/// One second of cycles per variant.
const CYCLES: usize = 400;
/// The configured ADC timeout (`sensors.adc_timeout_ms` = 10).
const TIMEOUT_US: u32 = 10_000;

/// The waits as they were: DRDY read between `thread::sleep`s of 5 us, and a clock that only
/// the requested sleeps advance, so that a timeout is a count of sleeps.
struct SleepPoll {
    counted_ns: u64,
}

impl<P: InputPin> DrdyWait<P> for SleepPoll {
    type Error = P::Error;

    fn now_ns(&mut self) -> u64 {
        self.counted_ns
    }

    fn wait_any(
        &mut self,
        lines: &mut [Option<&mut P>],
        _due_ns: u64,
        deadline_ns: u64,
    ) -> Result<bool, P::Error> {
        loop {
            if any_low(lines)? {
                return Ok(true);
            }
            if self.counted_ns >= deadline_ns {
                return Ok(false);
            }
            std::thread::sleep(Duration::from_nanos(5_000));
            self.counted_ns += 5_000;
        }
    }
}

/// A wait that counts the CPU time spent inside it.
struct Metered<W> {
    inner: W,
    cpu_ns: u64,
}

impl<P, W: DrdyWait<P>> DrdyWait<P> for Metered<W> {
    type Error = W::Error;

    fn now_ns(&mut self) -> u64 {
        self.inner.now_ns()
    }

    fn wait_any(
        &mut self,
        lines: &mut [Option<&mut P>],
        due_ns: u64,
        deadline_ns: u64,
    ) -> Result<bool, W::Error> {
        let t0 = cpu_ns();
        let r = self.inner.wait_any(lines, due_ns, deadline_ns);
        self.cpu_ns += cpu_ns() - t0;
        r
    }
}

fn cpu_ns() -> u64 {
    clock_gettime(ClockId::CLOCK_THREAD_CPUTIME_ID)
        .map(|t| t.tv_sec() as u64 * 1_000_000_000 + t.tv_nsec() as u64)
        .unwrap_or(0)
}

fn quantiles(mut v: Vec<u64>) -> (u64, u64, u64, u64) {
    v.sort_unstable();
    let q = |f: f64| v[((v.len() - 1) as f64 * f).round() as usize];
    (q(0.5), q(0.9), q(0.99), *v.last().unwrap_or(&0))
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1e3
}

/// Sweeps paced by the tick: sweep durations (real), CPU per sweep, and CPU in DRDY waits.
fn paced<W: DrdyWait<EmuDrdy>>(label: &str, b: &SharedBoard, wait: W) {
    let wait = &mut Metered {
        inner: wait,
        cpu_ns: 0,
    };
    let mut band = ramp_band(b);
    band.init(wait, TIMEOUT_US).expect("init");
    let want = ramp_codes();
    let mut took = Vec::with_capacity(CYCLES);
    let mut tick = qolo_mesh::Tick::new(PERIOD_NS);
    let cpu0 = cpu_ns();
    let mut failed = 0;
    for _ in 0..CYCLES {
        tick.wait();
        let t0 = qolo_mesh::now_ns();
        match band.sweep(wait, TIMEOUT_US) {
            Ok(codes) => assert_eq!(codes, want),
            Err(_) => failed += 1,
        }
        took.push(qolo_mesh::now_ns() - t0);
    }
    let cpu = (cpu_ns() - cpu0) / CYCLES as u64;
    let in_waits = wait.cpu_ns / CYCLES as u64;
    let (p50, p90, p99, max) = quantiles(took);
    let v = b
        .borrow()
        .chips
        .iter()
        .map(|c| c.violations.len())
        .sum::<usize>();
    println!(
        "{label:<44} p50 {:7.1}  p90 {:7.1}  p99 {:7.1}  max {:8.1} us; CPU {:6.1} us/sweep, {:6.1} of it in DRDY waits; tick misses {}, failed {failed}, protocol violations {v}",
        us(p50),
        us(p90),
        us(p99),
        us(max),
        us(cpu),
        us(in_waits),
        tick.misses()
    );
}

/// What `thread::sleep(ask)` really lasts here.
fn sleep_figures(ask_ns: u64) {
    let v: Vec<u64> = (0..200)
        .map(|_| {
            let t0 = qolo_mesh::now_ns();
            std::thread::sleep(Duration::from_nanos(ask_ns));
            qolo_mesh::now_ns() - t0
        })
        .collect();
    let (p50, p90, p99, max) = quantiles(v);
    println!(
        "thread::sleep({:5.1} us) lasts             p50 {:7.1}  p90 {:7.1}  p99 {:7.1}  max {:8.1} us",
        us(ask_ns),
        us(p50),
        us(p90),
        us(p99),
        us(max)
    );
}

/// A silent chip: how long the configured 10 ms sweep timeout really lasts.
fn timeout<W: DrdyWait<EmuDrdy>>(label: &str, b: &SharedBoard, wait: &mut W) {
    let mut band = ramp_band(b);
    band.init(wait, TIMEOUT_US).expect("init");
    band.sweep(wait, TIMEOUT_US).expect("sweep");
    b.borrow_mut().chips[1].silent = true;
    let t0 = qolo_mesh::now_ns();
    let err = band.sweep(wait, TIMEOUT_US).expect_err("timeout");
    let took = qolo_mesh::now_ns() - t0;
    println!(
        "{label:<44} the 10 ms timeout lasted {:8.2} ms ({})",
        took as f64 / 1e6,
        err.error
    );
}

#[test]
#[ignore = "a timing figure for BENCHMARKS.md, not a test: run it alone with --release"]
fn sweep_timing() {
    let cfg = AdcConfig::default();
    println!(
        "two emulated ADS1256, 5 + 5 channels, 30 kSPS, SPI {} Hz, paced at 400 Hz, {CYCLES} sweeps per row",
        cfg.spi_hz
    );
    for ask in [1_000, 5_000, 7_000, 50_000] {
        sleep_figures(ask);
    }
    let g = SleepGranularity::measure(&mut MonotonicClock);
    println!(
        "calibrated sleep overshoot: typical {:.1} us, worst {:.1} us",
        us(g.typical_ns),
        us(g.worst_ns)
    );

    // The chips' own time: virtual, DRDY seen the moment it falls.
    let v = board(2, cfg.spi_hz);
    {
        let mut band = ramp_band(&v);
        let mut w = EmuDelay { board: v.clone() };
        band.init(&mut w, TIMEOUT_US).expect("init");
        band.sweep(&mut w, TIMEOUT_US).expect("sweep");
        // Paced: the sweep starts well after the last conversion, whose result waits.
        let mut per = Vec::new();
        for _ in 0..100 {
            v.borrow_mut().now_ns += PERIOD_NS;
            let t0 = v.borrow().now_ns;
            band.sweep(&mut w, TIMEOUT_US).expect("sweep");
            per.push(v.borrow().now_ns - t0);
        }
        let (p50, _, _, max) = quantiles(per);
        println!(
            "{:<44} p50 {:7.1}  max {:7.1} us (the chips and the SPI bytes alone)",
            "virtual time, ideal edges",
            us(p50),
            us(max)
        );
    }

    let before = board_real_time(2, cfg.spi_hz, RealDelays::Sleep);
    paced(
        "sleep-timed: 5 us sleep polls, t6/t11 slept",
        &before,
        SleepPoll { counted_ns: 0 },
    );
    let now = board_real_time(2, cfg.spi_hz, RealDelays::Spin);
    let spin = SpinWait::new(EmuClock { board: now.clone() }, g);
    paced("clock-timed: calibrated spin, t6/t11 spun", &now, spin);
    let ideal = board_real_time(2, cfg.spi_hz, RealDelays::Spin);
    paced(
        "ideal edge (spins to the fall), t6/t11 spun",
        &ideal,
        EmuDelay {
            board: ideal.clone(),
        },
    );
    println!(
        "(CPU includes the emulator spinning through each transfer's bytes, 10 x 9 bytes at {} Hz = {:.0} us a sweep; the ideal edge spins by construction, a kernel edge wait sleeps)",
        cfg.spi_hz,
        90.0 * 8.0 / f64::from(cfg.spi_hz) * 1e6
    );

    let b = board_real_time(2, cfg.spi_hz, RealDelays::Sleep);
    timeout(
        "sleep-timed, a silent chip:",
        &b,
        &mut SleepPoll { counted_ns: 0 },
    );
    let b = board_real_time(2, cfg.spi_hz, RealDelays::Spin);
    let mut spin = SpinWait::new(EmuClock { board: b.clone() }, g);
    timeout("clock-timed, a silent chip:", &b, &mut spin);
}
