//! The launcher's own watchdog. A `qolo up` whose supervision loop stops making progress (a
//! call into the shared-memory library that never returns, say) supervises nothing and would
//! hang whoever waits for it: a CI job, a developer's terminal. The watchdog notices, says in
//! which step the loop stopped, removes the command key and exits; the children die with
//! it (each was started with `die_with_parent`), so the device stops as if the launcher had
//! been killed, and the next `qolo up` on the instance starts from nothing half-made.

use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Exit code of a launcher that its watchdog stopped.
pub const STUCK_EXIT: i32 = 3;

pub struct LoopWatch {
    shared: Arc<Shared>,
}

struct Shared {
    base: Instant,
    /// When the loop last made progress [ns since `base`].
    progress_ns: AtomicU64,
    /// The step the loop was in then.
    step: Mutex<&'static str>,
    disarmed: std::sync::atomic::AtomicBool,
}

impl LoopWatch {
    /// Starts the watchdog: `limit` without progress ends the launcher.
    pub fn start(limit: Duration, credentials: PathBuf) -> LoopWatch {
        let shared = Arc::new(Shared {
            base: Instant::now(),
            progress_ns: AtomicU64::new(0),
            step: Mutex::new("starting"),
            disarmed: std::sync::atomic::AtomicBool::new(false),
        });
        let s = Arc::clone(&shared);
        let spawned = std::thread::Builder::new()
            .name("qolo-up-watch".into())
            .spawn(move || loop {
                std::thread::sleep(Duration::from_millis(250));
                let last = Duration::from_nanos(s.progress_ns.load(Ordering::Relaxed));
                let idle = s.base.elapsed().saturating_sub(last);
                if idle > limit && !s.disarmed.load(Ordering::Relaxed) {
                    let step = s.step.lock().map(|g| *g).unwrap_or("unknown");
                    eprintln!(
                        "qolo up: the supervision loop made no progress for {:.1} s (stuck in: \
                         {step}); exiting, and every process of the instance stops with it",
                        idle.as_secs_f64()
                    );
                    let _ = std::fs::remove_dir_all(&credentials);
                    std::process::exit(STUCK_EXIT);
                }
            });
        if let Err(e) = spawned {
            eprintln!("qolo up: cannot start the launcher's watchdog: {e}");
        }
        LoopWatch { shared }
    }

    /// Stops watching: what is left (printing the verdict, writing the summary) may take its
    /// time, and a slow disk must not turn a judged run into a stuck one.
    pub fn disarm(&self) {
        self.shared.disarmed.store(true, Ordering::Relaxed);
    }

    /// The loop made progress and is now in `step`.
    pub fn at(&self, step: &'static str) {
        let now = u64::try_from(self.shared.base.elapsed().as_nanos()).unwrap_or(u64::MAX);
        self.shared.progress_ns.store(now, Ordering::Relaxed);
        if let Ok(mut g) = self.shared.step.lock() {
            *g = step;
        }
    }
}
