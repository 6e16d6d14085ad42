//! What every bench run reports, in one shape: the mesh (`qolo bench`), its floors (bare
//! iceoryx2 hops, the cores chained by calls in one process) and its peer (Unix sockets).
//! Latencies come from the samples' own monotonic stamps; CPU, context switches and RSS
//! from /proc, read by the parent after the run so that measuring costs the chain nothing.
#![forbid(unsafe_code)]

use serde::{Deserialize, Serialize};

/// Percentiles of one latency distribution [us].
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Percentiles {
    /// Samples.
    pub count: u64,
    /// Median [us].
    pub p50_us: f64,
    /// 99th percentile [us].
    pub p99_us: f64,
    /// 99.9th percentile [us].
    pub p999_us: f64,
    /// Maximum [us].
    pub max_us: f64,
}

impl Percentiles {
    /// From latencies [ns], in any order (sorted here); nearest-rank percentiles.
    pub fn of(ns: &mut [u64]) -> Percentiles {
        ns.sort_unstable();
        let rank = |q: f64| -> f64 {
            if ns.is_empty() {
                return 0.0;
            }
            let k = ((q * ns.len() as f64).ceil() as usize).clamp(1, ns.len()) - 1;
            ns.get(k).copied().unwrap_or(0) as f64 / 1e3
        };
        Percentiles {
            count: ns.len() as u64,
            p50_us: rank(0.5),
            p99_us: rank(0.99),
            p999_us: rank(0.999),
            max_us: ns.last().copied().unwrap_or(0) as f64 / 1e3,
        }
    }
}

/// One process's use of the machine over a run (from /proc/PID/stat and status, summed over
/// its threads).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ProcessCost {
    /// Process name.
    pub name: String,
    /// CPU (user + system) per cycle [us].
    pub cpu_us_per_cycle: f64,
    /// Of which in the kernel [us].
    pub sys_us_per_cycle: f64,
    /// Voluntary plus involuntary context switches per cycle.
    pub ctx_switches_per_cycle: f64,
    /// Peak resident set (VmHWM) [KiB].
    pub peak_rss_kib: u64,
}

/// The result of one run of a chain.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ChainReport {
    /// What ran: "mesh", "iceoryx2-bare", "inproc", "uds".
    pub chain: String,
    /// Control rate [Hz].
    pub rate_hz: f64,
    /// Torso channels in the sample.
    pub channels: usize,
    /// SCHED_FIFO priority the chain ran at (0: normal scheduling).
    pub fifo_priority: i32,
    /// Measured time [s].
    pub duration_s: f64,
    /// Cycles the source produced.
    pub cycles: u64,
    /// Samples that reached the end of the chain.
    pub delivered: u64,
    /// Source stamp to the last hop's output (for the mesh: the CAN frame written).
    pub end_to_end: Percentiles,
    /// Per hop, in chain order: name and latency.
    pub hops: Vec<(String, Percentiles)>,
    /// Interval between outputs of the last hop minus the period [us] (for the mesh: the
    /// CAN frames): |jitter| percentiles.
    pub output_jitter: Percentiles,
    /// Intervals between last-hop outputs longer than two periods.
    pub gaps_over_two_periods: u64,
    /// Cost per process.
    pub processes: Vec<ProcessCost>,
    /// Sum of the processes' CPU per cycle [us].
    pub cpu_us_per_cycle_total: f64,
    /// Sum of context switches per cycle.
    pub ctx_switches_per_cycle_total: f64,
}

/// What one run of the whole mesh measured (`qolo-bench-mesh`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MeshRun {
    /// The chain's figures.
    pub report: ChainReport,
    /// `qolo up`'s start to the first plant step with every control process running [s].
    pub ready_s: Option<f64>,
    /// Torso samples in the window whose chain did not reach the wheels (a stop, a restart).
    pub unmatched: u64,
    /// Where the run's config and logs are.
    pub log_dir: std::path::PathBuf,
}

/// CPU and switches of one process so far, for differences over a run.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ProcSnapshot {
    /// User time [clock ticks].
    pub utime: u64,
    /// System time [clock ticks].
    pub stime: u64,
    /// Time on a CPU [ns], over all threads (schedstat: exact, where the ticks above are 10 ms).
    pub cpu_ns: u64,
    /// Context switches, voluntary and not, over all threads.
    pub ctx_switches: u64,
    /// VmHWM [KiB].
    pub peak_rss_kib: u64,
}

/// Reads `pid`'s CPU times (whole process), its threads' context switches and its peak RSS.
/// None if it is gone.
pub fn snapshot(pid: u32) -> Option<ProcSnapshot> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // the command name may hold spaces: fields count from after its closing parenthesis
    let rest = stat.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    // after ')': state is field 3 of stat(5); utime 14 and stime 15 are at 11 and 12 here
    let utime = f.get(11)?.parse().ok()?;
    let stime = f.get(12)?.parse().ok()?;
    let mut ctx_switches = 0;
    let mut cpu_ns = 0;
    if let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) {
        for t in tasks.flatten() {
            if let Ok(s) = std::fs::read_to_string(t.path().join("schedstat")) {
                cpu_ns += s
                    .split_whitespace()
                    .next()
                    .and_then(|v| v.parse::<u64>().ok())
                    .unwrap_or(0);
            }
            if let Ok(s) = std::fs::read_to_string(t.path().join("status")) {
                ctx_switches += status_field(&s, "voluntary_ctxt_switches:")
                    + status_field(&s, "nonvoluntary_ctxt_switches:");
            }
        }
    }
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    Some(ProcSnapshot {
        utime,
        stime,
        cpu_ns,
        ctx_switches,
        peak_rss_kib: status_field(&status, "VmHWM:"),
    })
}

fn status_field(status: &str, key: &str) -> u64 {
    status
        .lines()
        .find_map(|l| l.strip_prefix(key))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap_or(0)
}

/// Clock ticks per second of /proc's CPU times.
pub fn ticks_per_s() -> f64 {
    nix::unistd::sysconf(nix::unistd::SysconfVar::CLK_TCK)
        .ok()
        .flatten()
        .map(|t| t as f64)
        .unwrap_or(100.0)
}

/// The cost of a process between two snapshots over `cycles` cycles.
pub fn cost(name: &str, before: ProcSnapshot, after: ProcSnapshot, cycles: u64) -> ProcessCost {
    let per = |x: u64| x as f64 / cycles.max(1) as f64;
    let us_per_tick = 1e6 / ticks_per_s();
    ProcessCost {
        name: name.to_string(),
        // the threads' exact times, unless threads ended in between: their time is only in
        // the process's tick counts
        cpu_us_per_cycle: per(after.cpu_ns.saturating_sub(before.cpu_ns)).max(
            per((after.utime + after.stime).saturating_sub(before.utime + before.stime)) * 1e6
                / ticks_per_s()
                * 1e3,
        ) / 1e3,
        // the kernel's share, from the coarser tick counts
        sys_us_per_cycle: per(after.stime.saturating_sub(before.stime)) * us_per_tick,
        ctx_switches_per_cycle: per(after.ctx_switches.saturating_sub(before.ctx_switches)),
        peak_rss_kib: after.peak_rss_kib,
    }
}

/// Output jitter and gaps from the last hop's output times [ns] at `period_ns`.
pub fn jitter(out_ns: &[u64], period_ns: u64) -> (Percentiles, u64) {
    let mut dev = Vec::with_capacity(out_ns.len());
    let mut gaps = 0;
    for w in out_ns.windows(2) {
        if let [a, b] = w {
            let d = b.saturating_sub(*a);
            if d > 2 * period_ns {
                gaps += 1;
            }
            dev.push(d.abs_diff(period_ns));
        }
    }
    (Percentiles::of(&mut dev), gaps)
}

impl ChainReport {
    /// Fills in the totals from `processes`.
    pub fn total(mut self) -> ChainReport {
        self.cpu_us_per_cycle_total = self.processes.iter().map(|p| p.cpu_us_per_cycle).sum();
        self.ctx_switches_per_cycle_total = self
            .processes
            .iter()
            .map(|p| p.ctx_switches_per_cycle)
            .sum();
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_percentiles() {
        let mut v: Vec<u64> = (1..=1000).map(|i| i * 1000).collect();
        let p = Percentiles::of(&mut v);
        assert_eq!(
            (p.p50_us, p.p99_us, p.p999_us, p.max_us),
            (500.0, 990.0, 999.0, 1000.0)
        );
        assert_eq!(Percentiles::of(&mut []).count, 0);
    }

    #[test]
    fn gaps_count_intervals_over_two_periods() {
        let t = [0, 2_500_000, 5_000_000, 12_600_000, 15_000_000];
        let (j, gaps) = jitter(&t, 2_500_000);
        assert_eq!(gaps, 1);
        assert_eq!(j.max_us, 5100.0);
    }

    #[test]
    fn reads_its_own_process() {
        let s = snapshot(std::process::id()).unwrap();
        assert!(s.peak_rss_kib > 0 && s.ctx_switches > 0 && s.cpu_ns > 0);
    }
}
