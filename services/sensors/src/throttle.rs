//! Throttled logging: a message that repeats every cycle (400 Hz) is said at most once per
//! interval, with the count of the repeats it stands for. Pure: the time comes in.

/// One second [ns]: how often a repeating error may say itself.
pub const ONCE_PER_S: u64 = 1_000_000_000;

/// Whether a repeating message is said now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Throttle {
    interval_ns: u64,
    last_said_ns: Option<u64>,
    unsaid: u64,
}

impl Throttle {
    /// Says a message at most once per `interval_ns`.
    pub const fn new(interval_ns: u64) -> Throttle {
        Throttle {
            interval_ns,
            last_said_ns: None,
            unsaid: 0,
        }
    }

    /// The message happened at `now_ns`. `Some(n)`: say it now, adding that it also happened
    /// `n` times since it was last said; `None`: stay quiet (it is counted).
    pub fn hit(&mut self, now_ns: u64) -> Option<u64> {
        match self.last_said_ns {
            Some(t) if now_ns.saturating_sub(t) < self.interval_ns => {
                self.unsaid += 1;
                None
            }
            _ => {
                self.last_said_ns = Some(now_ns);
                Some(std::mem::take(&mut self.unsaid))
            }
        }
    }

    /// The condition is over: returns how many times it happened unsaid since it was last
    /// said, and the next occurrence is said at once.
    pub fn clear(&mut self) -> u64 {
        let n = self.unsaid;
        *self = Throttle::new(self.interval_ns);
        n
    }

    /// It happened since the last [`Throttle::clear`].
    pub fn active(&self) -> bool {
        self.last_said_ns.is_some()
    }
}

/// " (and N more times since)" for a count from [`Throttle::hit`], empty for 0.
pub fn repeats(n: u64) -> String {
    if n == 0 {
        String::new()
    } else {
        format!(" (and {n} more times since it was last said)")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn an_error_every_cycle_is_said_once_per_second_with_its_count() {
        let mut t = Throttle::new(ONCE_PER_S);
        let mut said = Vec::new();
        // 400 Hz for 2.5 s, from t = 10 s.
        for k in 0..1000u64 {
            let now = 10_000 * MS + k * 2_500_000;
            if let Some(n) = t.hit(now) {
                said.push((now, n));
            }
        }
        assert_eq!(
            said,
            vec![(10_000 * MS, 0), (11_000 * MS, 399), (12_000 * MS, 399)]
        );
    }

    #[test]
    fn a_cleared_condition_reports_what_went_unsaid_and_is_said_at_once_when_it_returns() {
        let mut t = Throttle::new(ONCE_PER_S);
        assert_eq!(t.hit(0), Some(0));
        assert_eq!(t.hit(MS), None);
        assert_eq!(t.hit(2 * MS), None);
        assert!(t.active());
        assert_eq!(t.clear(), 2);
        assert!(!t.active());
        assert_eq!(t.hit(3 * MS), Some(0), "a new failure is said at once");
    }

    #[test]
    fn the_count_reads_as_a_suffix() {
        assert_eq!(repeats(0), "");
        assert_eq!(repeats(399), " (and 399 more times since it was last said)");
    }
}
