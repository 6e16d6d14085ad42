//! `cpu_load`: busy threads on every CPU.

use std::time::{Duration, Instant};

/// Starts one busy thread per CPU for `for_s` seconds (5 s if unset); returns how many.
pub(crate) fn load_cpus(for_s: Option<f64>) -> usize {
    let n = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(2);
    let until = Instant::now() + Duration::from_secs_f64(for_s.unwrap_or(5.0));
    for _ in 0..n {
        // plain busy loops at normal priority, like a runaway process would be
        std::thread::spawn(move || {
            let mut x = 0u64;
            while Instant::now() < until {
                for _ in 0..10_000 {
                    x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
                }
            }
        });
    }
    n
}
