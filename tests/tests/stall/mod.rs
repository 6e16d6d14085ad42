//! The test process's own stall meter, for the one rule of the harnesses (as the scenario
//! harness's `machine_stalled`, tests/uml/stalls.py for the guests): a check of a timing that
//! failed while the machine stalled longer than the check's own bound is "not measured", not
//! violated, and is run once more; only a second such run fails, and it says "not measured".
//!
//! A thread wakes every 5 ms on the monotonic clock and keeps every wake-up that came late by
//! more than 20 ms: what any process of this machine (the mesh's too) may have waited for a
//! CPU, the VM paused or the cores taken.
// each test crate that has this module uses a part of it
#![allow(dead_code)]

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const NAP: Duration = Duration::from_millis(5);
const KEPT: Duration = Duration::from_millis(20);

/// Why an attempt at a check did not pass.
pub enum Failed {
    /// The check failed: violated, unless the machine stalled over the bound meanwhile.
    Check(String),
    /// The check's precondition was never reached: not measured, whatever the machine did.
    Unreached(String),
}

pub struct StallMeter {
    stop: Arc<AtomicBool>,
    /// (start, end) of each stall
    stalls: Arc<Mutex<Vec<(Instant, Instant)>>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl StallMeter {
    pub fn start() -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let stalls = Arc::new(Mutex::new(Vec::new()));
        let thread = {
            let (stop, stalls) = (stop.clone(), stalls.clone());
            std::thread::spawn(move || {
                let mut last = Instant::now();
                while !stop.load(Ordering::Relaxed) {
                    std::thread::sleep(NAP);
                    let now = Instant::now();
                    if now.duration_since(last) > NAP + KEPT {
                        stalls.lock().unwrap().push((last + NAP, now));
                    }
                    last = now;
                }
            })
        };
        Self {
            stop,
            stalls,
            thread: Some(thread),
        }
    }

    /// The longest stall that overlaps [since, now].
    pub fn worst_since(&self, since: Instant) -> Duration {
        self.stalls
            .lock()
            .unwrap()
            .iter()
            .filter(|(_, end)| *end >= since)
            .map(|(a, b)| b.duration_since(*a))
            .max()
            .unwrap_or_default()
    }

    /// Judges `what` by the one rule: `attempt` returns Err when it did not pass. A check
    /// that failed while the machine stalled longer than `bound`, or whose precondition was
    /// never reached, is not measured: said, and run once more; a second such run panics
    /// saying "not measured"; a failure with no such stall panics as violated.
    pub fn judge(
        &self,
        what: &str,
        bound: Duration,
        mut attempt: impl FnMut() -> Result<(), Failed>,
    ) {
        for k in 0..2 {
            let t0 = Instant::now();
            let msg = match attempt() {
                Ok(()) => return,
                Err(Failed::Unreached(why)) => format!("{what}: not measured: {why}"),
                Err(Failed::Check(why)) => {
                    let stall = self.worst_since(t0);
                    assert!(stall > bound, "{what}: violated: {why}");
                    format!(
                        "{what}: not measured: the machine stalled {} ms during it (the test's own monotonic clock), over the bound of {} ms ({why})",
                        stall.as_millis(),
                        bound.as_millis()
                    )
                }
            };
            assert!(k == 0, "{msg}; it was so twice");
            qolo_tests::say_not_measured(&format!("{msg}; running it once more"));
        }
    }
}

impl Drop for StallMeter {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
