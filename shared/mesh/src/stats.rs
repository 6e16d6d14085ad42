//! Loop statistics, latency histogram and the heartbeat.

use crate::mesh::{Mesh, MeshError, Pub};
use crate::notify::ServiceManager;
use qolo_msg::{fixed_str, Header, Heartbeat, NodeState};

/// Log-linear latency histogram with fixed storage (no allocation in the loop): 1 us buckets
/// up to 1 ms, then 10 us buckets up to 10 ms, then one overflow bucket.
#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    fine: [u64; 1000],
    coarse: [u64; 900],
    over: u64,
    max_ns: u64,
    count: u64,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        LatencyHistogram {
            fine: [0; 1000],
            coarse: [0; 900],
            over: 0,
            max_ns: 0,
            count: 0,
        }
    }
}

impl LatencyHistogram {
    /// Records one latency [ns].
    pub fn record(&mut self, ns: u64) {
        let us = ns / 1000;
        if us < 1000 {
            if let Some(b) = self.fine.get_mut(us as usize) {
                *b += 1;
            }
        } else if let Some(b) = self.coarse.get_mut(((us - 1000) / 10) as usize) {
            *b += 1;
        } else {
            self.over += 1;
        }
        self.max_ns = self.max_ns.max(ns);
        self.count += 1;
    }

    /// The q-quantile (0..=1) [ns], as the upper edge of its bucket; 0 if empty.
    pub fn quantile(&self, q: f64) -> u64 {
        if self.count == 0 {
            return 0;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.count as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (i, n) in self.fine.iter().enumerate() {
            seen += n;
            if seen >= rank {
                return (i as u64 + 1) * 1000;
            }
        }
        for (i, n) in self.coarse.iter().enumerate() {
            seen += n;
            if seen >= rank {
                return 1_000_000 + (i as u64 + 1) * 10_000;
            }
        }
        self.max_ns
    }

    /// Largest recorded latency [ns].
    pub fn max_ns(&self) -> u64 {
        self.max_ns
    }

    /// Number of recorded latencies.
    pub fn count(&self) -> u64 {
        self.count
    }
}

/// Cycle statistics over one heartbeat window.
#[derive(Debug, Default, Clone)]
pub struct LoopStats {
    /// Cycles since start.
    pub cycles: u64,
    /// Late cycles since start.
    pub deadline_misses: u64,
    window_sum_ns: u64,
    window_n: u64,
    window_max_ns: u64,
    last_start_ns: u64,
    /// Latency from the torso sample to this process's output.
    pub latency: LatencyHistogram,
    /// Samples this process's subscribers missed since start (gaps in `seq`).
    pub lost_samples: u64,
}

impl LoopStats {
    /// Counts the cycle that starts at `start_ns` as late if more than two periods passed
    /// since the previous one (for loops woken by their input rather than by a `Tick`).
    pub fn started(&mut self, start_ns: u64, period_ns: u64) {
        if self.last_start_ns != 0 && start_ns > self.last_start_ns.saturating_add(2 * period_ns) {
            self.deadline_misses += 1;
        }
        self.last_start_ns = start_ns;
    }

    /// Records the work time of one cycle [ns].
    pub fn cycle(&mut self, work_ns: u64) {
        self.cycles += 1;
        self.window_sum_ns += work_ns;
        self.window_n += 1;
        self.window_max_ns = self.window_max_ns.max(work_ns);
    }
}

/// Publishes this node's heartbeat at the configured rate.
pub struct HeartbeatTx {
    publisher: Pub<Heartbeat>,
    node: [u8; qolo_msg::NODE_NAME_LEN],
    period_ns: u64,
    next_ns: u64,
    /// READY and the watchdog kicks ride on the heartbeat: both come from the loop itself.
    manager: ServiceManager,
}

impl HeartbeatTx {
    /// A heartbeat publisher for this node.
    pub fn new(mesh: &Mesh, rate_hz: f64) -> Result<HeartbeatTx, MeshError> {
        let period_ns = (1e9 / rate_hz) as u64;
        let manager = ServiceManager::from_env().with_late_share(mesh.watchdog_late_share());
        if let Some(w) = manager.watchdog_ns().filter(|w| *w < 3 * period_ns) {
            tracing::warn!(
                "WatchdogSec= ({} ms) is under three heartbeat periods ({} ms): one late \
                 heartbeat window and systemd restarts us",
                w / 1_000_000,
                3 * period_ns / 1_000_000
            );
        }
        Ok(HeartbeatTx {
            publisher: mesh.publisher::<Heartbeat>()?,
            node: fixed_str(mesh.name()),
            period_ns,
            next_ns: 0,
            manager,
        })
    }

    /// Publishes if a heartbeat is due at `now_ns`, then starts a new statistics window.
    pub fn maybe_send(&mut self, now_ns: u64, state: NodeState, stats: &mut LoopStats) {
        if now_ns < self.next_ns {
            return;
        }
        self.next_ns = now_ns + self.period_ns;
        let hb = Heartbeat {
            header: Header::default(),
            node: self.node,
            pid: std::process::id(),
            state: state.as_u8(),
            build: fixed_str(env!("CARGO_PKG_VERSION")),
            cycles: stats.cycles,
            deadline_misses: stats.deadline_misses,
            cycle_mean_ns: stats.window_sum_ns.checked_div(stats.window_n).unwrap_or(0),
            cycle_max_ns: stats.window_max_ns,
            latency_p50_ns: stats.latency.quantile(0.5),
            latency_p99_ns: stats.latency.quantile(0.99),
            latency_max_ns: stats.latency.max_ns(),
            latency_count: stats.latency.count(),
            allocations: crate::alloc::allocations(),
            transport_allocations: crate::alloc::transport_allocations(),
            lost_samples: stats.lost_samples,
        };
        self.manager.window(stats.window_n, stats.deadline_misses);
        stats.window_sum_ns = 0;
        stats.window_n = 0;
        stats.window_max_ns = 0;
        if let Err(e) = self.publisher.publish_quiet(hb, now_ns) {
            tracing::warn!("heartbeat: {e}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_quantiles_follow_the_data() {
        let mut h = LatencyHistogram::default();
        for us in 1..=100u64 {
            h.record(us * 1000 + 500);
        }
        assert_eq!(h.quantile(0.5), 51_000);
        assert_eq!(h.quantile(0.99), 100_000);
        assert_eq!(h.max_ns(), 100_500);
        h.record(5_000_000);
        assert_eq!(h.quantile(1.0), 5_010_000);
        h.record(50_000_000);
        assert_eq!(h.quantile(1.0), 50_000_000);
    }

    #[test]
    fn empty_histogram_reports_zero() {
        assert_eq!(LatencyHistogram::default().quantile(0.5), 0);
    }
}
