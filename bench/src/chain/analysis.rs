//! From what the source sent and the sink received to the report's latencies: the records are
//! matched to the source's cycles by their origin stamp, so that a lost, repeated or stray
//! message is counted as what it is.

use super::wire::Record;
use qolo_bench::{jitter, Percentiles};

/// The latencies of the measured cycles.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Analysis {
    /// Cycles the source produced in the window.
    pub cycles: u64,
    /// Of those, how many reached the sink (each counted once).
    pub delivered: u64,
    /// Records the sink received twice for the same cycle (not counted again).
    pub repeated: u64,
    /// Source stamp to the sink's receive.
    pub end_to_end: Percentiles,
    /// source -> relay1, relay1 -> relay2, relay2 -> sink.
    pub hops: [Percentiles; 3],
    /// |interval between the sink's receives - period|.
    pub output_jitter: Percentiles,
    /// Intervals between the sink's receives over two periods.
    pub gaps_over_two_periods: u64,
}

/// Matches `records` (in the order the sink received them) to the source's `stamps` that lie
/// in `[from_ns, to_ns)`; records of cycles outside the window, or of no cycle, are left out.
pub fn analyse(
    stamps: &[u64],
    records: &[Record],
    from_ns: u64,
    to_ns: u64,
    period_ns: u64,
) -> Analysis {
    let mut window: Vec<u64> = stamps
        .iter()
        .copied()
        .filter(|s| (from_ns..to_ns).contains(s))
        .collect();
    window.sort_unstable();
    window.dedup();
    let mut seen = vec![false; window.len()];
    let mut e2e = Vec::with_capacity(window.len());
    let mut hops: [Vec<u64>; 3] = Default::default();
    let mut out = Vec::with_capacity(window.len());
    let mut repeated = 0;
    for r in records {
        let Ok(k) = window.binary_search(&r.origin) else {
            continue;
        };
        if std::mem::replace(&mut seen[k], true) {
            repeated += 1;
            continue;
        }
        e2e.push(r.received.saturating_sub(r.origin));
        hops[0].push(r.relay1.saturating_sub(r.origin));
        hops[1].push(r.relay2.saturating_sub(r.relay1));
        hops[2].push(r.received.saturating_sub(r.relay2));
        out.push(r.received);
    }
    let (output_jitter, gaps_over_two_periods) = jitter(&out, period_ns);
    let [h0, h1, h2] = &mut hops;
    Analysis {
        cycles: window.len() as u64,
        delivered: e2e.len() as u64,
        repeated,
        end_to_end: Percentiles::of(&mut e2e),
        hops: [
            Percentiles::of(h0),
            Percentiles::of(h1),
            Percentiles::of(h2),
        ],
        output_jitter,
        gaps_over_two_periods,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: u64 = 2_500_000;

    fn rec(origin: u64, lat: u64) -> Record {
        Record {
            origin,
            relay1: origin + lat,
            relay2: origin + 2 * lat,
            received: origin + 3 * lat,
        }
    }

    #[test]
    fn every_cycle_in_the_window_counts_once() {
        // cycles at 0..10 periods; the window holds 2..8 (six cycles)
        let stamps: Vec<u64> = (0..10).map(|k| 1_000_000_000 + k * P).collect();
        let (from, to) = (stamps[2], stamps[8]);
        let mut records: Vec<Record> = stamps.iter().map(|&s| rec(s, 10_000)).collect();
        records.remove(5); // cycle 5 lost
        records.push(rec(stamps[3], 10_000)); // cycle 3 again
        records.push(rec(stamps[4] + 1, 10_000)); // a stamp the source never sent
        let a = analyse(&stamps, &records, from, to, P);
        assert_eq!((a.cycles, a.delivered, a.repeated), (6, 5, 1));
        assert_eq!(a.end_to_end.count, 5);
        assert_eq!(a.end_to_end.p50_us, 30.0);
        assert!(a.hops.iter().all(|h| h.count == 5 && h.max_us == 10.0));
        // the lost cycle leaves one interval of two periods: not over two
        assert_eq!(a.gaps_over_two_periods, 0);
        assert_eq!(a.output_jitter.max_us, P as f64 / 1e3);
    }

    #[test]
    fn two_lost_cycles_in_a_row_are_a_gap() {
        let stamps: Vec<u64> = (0..6).map(|k| k * P + 1).collect();
        let records: Vec<Record> = [0, 1, 4, 5].iter().map(|&k| rec(stamps[k], 5)).collect();
        let a = analyse(&stamps, &records, 0, u64::MAX, P);
        assert_eq!((a.cycles, a.delivered, a.gaps_over_two_periods), (6, 4, 1));
    }

    #[test]
    fn nothing_delivered_is_all_zero_not_a_panic() {
        let a = analyse(&[5, 6], &[], 0, 10, P);
        assert_eq!((a.cycles, a.delivered), (2, 0));
        assert_eq!(a.end_to_end, Percentiles::default());
    }
}
