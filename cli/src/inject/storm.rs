//! `kill` with `repeat`: a restart storm, each new incarnation killed a little later into its
//! start-up.

use std::time::Duration;

/// A restart storm under way.
pub(crate) struct Storm {
    pub(crate) fault: usize,
    pub(crate) process: &'static str,
    /// Kills so far (the first one is the fault's own).
    kills: u32,
    repeat: u32,
    lo_ms: f64,
    hi_ms: f64,
    /// The pid of the incarnation killed last (not killed twice).
    killed: Option<u32>,
}

impl Storm {
    /// A storm of `repeat` kills whose first, the fault's own, hit `pid`; the later ones come
    /// `delays_ms` ([2, 300] if unset) into the start-up of each new incarnation.
    pub(crate) fn new(
        fault: usize,
        process: &'static str,
        repeat: u32,
        delays_ms: Option<[f64; 2]>,
        pid: u32,
    ) -> Storm {
        let [lo, hi] = delays_ms.unwrap_or([2.0, 300.0]);
        Storm {
            fault,
            process,
            kills: 1,
            repeat,
            lo_ms: lo,
            hi_ms: hi,
            killed: Some(pid),
        }
    }

    /// All its kills done.
    pub(crate) fn over(&self) -> bool {
        self.kills >= self.repeat
    }

    /// The incarnation `pid`, started `age` ago, is to be killed now.
    pub(crate) fn due(&self, pid: u32, age: Duration) -> bool {
        !self.over() && self.killed != Some(pid) && age >= self.delay()
    }

    /// `pid` was killed; true if that was the storm's last kill.
    pub(crate) fn killed(&mut self, pid: u32) -> bool {
        self.killed = Some(pid);
        self.kills += 1;
        self.kills == self.repeat
    }

    /// Kills so far.
    pub(crate) fn kills(&self) -> u32 {
        self.kills
    }

    /// How long after its restart the next incarnation is killed: the delays step evenly from
    /// `lo_ms` to `hi_ms` over the storm, so that every phase of the start-up is hit.
    fn delay(&self) -> Duration {
        let k = f64::from(self.kills.saturating_sub(1));
        let steps = f64::from(self.repeat.saturating_sub(2).max(1));
        let ms = self.lo_ms + (self.hi_ms - self.lo_ms) * (k / steps).min(1.0);
        Duration::from_secs_f64(ms.max(0.0) * 1e-3)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(d: Duration) -> f64 {
        (d.as_secs_f64() * 1e3 * 1e6).round() / 1e6
    }

    #[test]
    fn the_delays_step_evenly_from_lo_to_hi() {
        // 5 kills: the fault's own, then 4 more at 0, 1/3, 2/3 and 3/3 of the way
        let mut st = Storm::new(0, "safety", 5, Some([10.0, 40.0]), 100);
        let mut delays = Vec::new();
        for pid in 101.. {
            delays.push(ms(st.delay()));
            if st.killed(pid) {
                break;
            }
        }
        assert_eq!(delays, [10.0, 20.0, 30.0, 40.0]);
        assert!(st.over());
        assert_eq!(st.kills(), 5);
    }

    #[test]
    fn the_default_delays_and_a_storm_of_two() {
        let st = Storm::new(3, "motor", 2, None, 7);
        assert_eq!(ms(st.delay()), 2.0);
        let st = Storm::new(3, "motor", 10, None, 7);
        assert_eq!((st.fault, st.process), (3, "motor"));
        assert_eq!(ms(st.delay()), 2.0);
    }

    #[test]
    fn an_incarnation_is_killed_once_and_only_after_its_delay() {
        let mut st = Storm::new(0, "intent", 3, Some([50.0, 100.0]), 10);
        // the one the fault killed: never again
        assert!(!st.due(10, Duration::from_secs(5)));
        // its successor: once it is 50 ms into its start-up
        assert!(!st.due(11, Duration::from_millis(49)));
        assert!(st.due(11, Duration::from_millis(50)));
        assert!(!st.killed(11));
        assert!(!st.due(11, Duration::from_secs(1)));
        assert!(!st.due(12, Duration::from_millis(99)));
        assert!(st.due(12, Duration::from_millis(100)));
        assert!(st.killed(12));
        // over: nobody else is killed
        assert!(st.over());
        assert!(!st.due(13, Duration::from_secs(10)));
    }

    #[test]
    fn negative_delays_are_no_delay() {
        let st = Storm::new(0, "sensors", 4, Some([-5.0, -1.0]), 1);
        assert_eq!(st.delay(), Duration::ZERO);
    }
}
