//! The brake-release line as the board wants it: a train of edges, not a level.
//!
//! The brakes are spring-applied; only a powered coil holds them released. On the board the
//! coil's driver is enabled by a retriggerable monostable (half a 74HC123: the GPIO line on
//! input B, A tied low, CLR high, the pulse width `t_w` set by its RC) that every rising edge
//! starts anew. While the supervisor's loop runs and wants the brakes released, each cycle
//! pulls the line low and lets it up again: a rising edge per cycle, so the pulse never ends
//! while cycles come closer than `t_w` (6 ms: a wake every 2.5 ms, or every 3.75 ms while the
//! supervisor waits on a stale intent). Every other line makes no edges: held high, held low,
//! or let go (the process died and the kernel freed the line; a pull-down holds it low).
//! `t_w` after the last edge the springs engage. A dead, hung, stopped or stalled supervisor
//! thus engages the brakes with no software involved, and a supervisor that wants them
//! engaged just holds the line low.

/// Where the level goes: the GPIO line on the device, a recorder in tests.
pub trait ReleaseLine {
    /// What a failed write says.
    type Error;
    /// Drives the line to `high`.
    fn set_level(&mut self, high: bool) -> Result<(), Self::Error>;
}

/// Drives `line` for one cycle: low then high (a rising edge) while `release` is wanted, low
/// otherwise. An error leaves the line where it was: at worst constant, which the monostable
/// turns into engaged brakes.
pub fn drive<L: ReleaseLine>(line: &mut L, release: bool) -> Result<(), L::Error> {
    line.set_level(false)?;
    if release {
        line.set_level(true)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The retriggerable monostable as its datasheet describes it (74HC123, B input): a rising
    /// edge at `t` holds the output high until `t + t_w`, a later edge extends it. The tests'
    /// judge of what the coil sees.
    #[derive(Debug, Clone)]
    struct Monostable {
        t_w_ns: u64,
        level: bool,
        until_ns: Option<u64>,
    }

    impl Monostable {
        /// A monostable of pulse width `t_w_ns`, its input low, its output low (engaged).
        fn new(t_w_ns: u64) -> Monostable {
            Monostable {
                t_w_ns,
                level: false,
                until_ns: None,
            }
        }

        /// The input goes to `high` at `at_ns`.
        fn input(&mut self, high: bool, at_ns: u64) {
            if high && !self.level {
                self.until_ns = Some(at_ns.saturating_add(self.t_w_ns));
            }
            self.level = high;
        }

        /// True while the output holds the brakes released.
        fn released(&self, now_ns: u64) -> bool {
            self.until_ns.is_some_and(|u| now_ns < u)
        }
    }

    /// The test double: every level with the time it was set.
    struct Recorder {
        now_ns: u64,
        levels: Vec<(u64, bool)>,
        fail: bool,
    }

    impl ReleaseLine for Recorder {
        type Error = String;
        fn set_level(&mut self, high: bool) -> Result<(), String> {
            if self.fail {
                return Err("gpio: line lost".into());
            }
            self.levels.push((self.now_ns, high));
            Ok(())
        }
    }

    const P: u64 = 2_500_000; // 400 Hz
    const T_W: u64 = 6_000_000; // two periods and a margin for jitter

    /// Replays the recorded levels into the monostable and samples its output every 100 us
    /// up to `end_ns`: the times at which the brakes were released.
    fn released_at(levels: &[(u64, bool)], end_ns: u64) -> Vec<(u64, bool)> {
        let mut m = Monostable::new(T_W);
        let mut out = Vec::new();
        let mut k = 0;
        let mut t = 0;
        while t <= end_ns {
            while let Some((at, high)) = levels.get(k).copied().filter(|(at, _)| *at <= t) {
                m.input(high, at);
                k += 1;
            }
            out.push((t, m.released(t)));
            t += 100_000;
        }
        out
    }

    fn run(cycles: &[(u64, bool)]) -> Recorder {
        let mut line = Recorder {
            now_ns: 0,
            levels: Vec::new(),
            fail: false,
        };
        for (at, release) in cycles {
            line.now_ns = *at;
            drive(&mut line, *release).unwrap();
        }
        line
    }

    #[test]
    fn a_running_loop_that_wants_release_holds_the_brakes_released() {
        let cycles: Vec<_> = (0..400).map(|k| (k * P, true)).collect();
        let line = run(&cycles);
        let seen = released_at(&line.levels, 399 * P);
        // released from the first edge on, without a gap
        assert!(seen.iter().all(|(t, r)| *r || *t < P), "{seen:?}");
    }

    #[test]
    fn the_line_goes_low_within_one_period_of_a_stop_and_the_brakes_follow_within_t_w() {
        for stop_at in [10, 11, 50, 51] {
            let cycles: Vec<_> = (0..100).map(|k| (k * P, k < stop_at)).collect();
            let line = run(&cycles);
            let low_from = line
                .levels
                .iter()
                .find(|(t, high)| *t >= stop_at * P && !high)
                .map(|(t, _)| *t)
                .unwrap();
            assert!(low_from <= stop_at * P + P, "{low_from}");
            // and it stays low: no edge after the stop
            assert!(line.levels.iter().all(|(t, h)| *t < stop_at * P || !h));
            let seen = released_at(&line.levels, 100 * P);
            let engaged_from = seen
                .iter()
                .rev()
                .take_while(|(_, r)| !r)
                .last()
                .map(|(t, _)| *t)
                .unwrap();
            assert!(engaged_from <= stop_at * P + T_W, "{engaged_from}");
        }
    }

    #[test]
    fn a_stalled_loop_engages_the_brakes_while_it_is_stalled() {
        // 40 cycles, a stall of 20 ms (a stopped or hung process), then 40 more
        let mut cycles: Vec<_> = (0..40).map(|k| (k * P, true)).collect();
        let resume = 39 * P + 20_000_000;
        cycles.extend((0..40).map(|k| (resume + k * P, true)));
        let line = run(&cycles);
        let seen = released_at(&line.levels, resume + 39 * P);
        let last_edge = line
            .levels
            .iter()
            .filter(|(t, h)| *h && *t < resume)
            .map(|(t, _)| *t)
            .max()
            .unwrap();
        for (t, r) in &seen {
            if *t >= last_edge + T_W && *t < resume {
                assert!(!r, "released at {t} during the stall");
            }
        }
        // and the wheel comes free again only once the loop runs
        assert!(seen.iter().any(|(t, r)| *t > resume + 2 * P && *r));
    }

    #[test]
    fn waking_on_a_stale_intent_every_period_and_a_half_keeps_the_brakes_released() {
        // a controlled stop: the supervisor wakes every 1.5 periods and holds the release
        let cycles: Vec<_> = (0..200).map(|k| (k * 3 * P / 2, true)).collect();
        let line = run(&cycles);
        let seen = released_at(&line.levels, 199 * 3 * P / 2);
        assert!(
            seen.iter().all(|(t, r)| *r || *t < P),
            "a gap in the release"
        );
    }

    #[test]
    fn two_missed_cycles_engage_the_brakes_one_does_not() {
        // cycles every period, with one gap of two periods (one cycle missed) and one of
        // three (two missed)
        let mut t = 0;
        let mut cycles = Vec::new();
        for k in 0..60u64 {
            t += match k {
                20 => 2 * P,
                40 => 3 * P,
                _ => P,
            };
            cycles.push((t, true));
        }
        let line = run(&cycles);
        let seen = released_at(&line.levels, t);
        let gap1 = cycles[19].0..cycles[20].0;
        let gap2 = cycles[39].0..cycles[40].0;
        assert!(seen
            .iter()
            .filter(|(t, _)| gap1.contains(t))
            .all(|(_, r)| *r));
        assert!(seen
            .iter()
            .filter(|(t, _)| gap2.contains(t))
            .any(|(_, r)| !r));
    }

    #[test]
    fn a_line_error_is_reported_and_leaves_no_edge() {
        let mut line = Recorder {
            now_ns: 0,
            levels: Vec::new(),
            fail: true,
        };
        assert!(drive(&mut line, true).is_err());
        assert!(line.levels.is_empty());
    }

    proptest! {
        /// Whatever the loop does (release or not, any gaps), the brakes are released at `t`
        /// only if the loop ran and wanted release at most `t_w` before `t`.
        #[test]
        fn released_only_shortly_after_a_cycle_that_wanted_it(
            steps in proptest::collection::vec((1u64..30_000_000, any::<bool>()), 1..200)
        ) {
            let mut t = 0;
            let cycles: Vec<_> = steps.iter().map(|(gap, r)| { t += gap; (t, *r) }).collect();
            let line = run(&cycles);
            let end = t + 2 * T_W;
            for (now, released) in released_at(&line.levels, end) {
                if released {
                    prop_assert!(cycles.iter().any(|(at, r)| *r && *at <= now && now < at + T_W));
                }
            }
        }

        /// A line held at one level, high or low, for longer than `t_w` engages the brakes.
        #[test]
        fn a_constant_line_engages(high in any::<bool>(), hold in T_W..100_000_000u64) {
            let mut m = Monostable::new(T_W);
            m.input(false, 0);
            m.input(high, 1);
            prop_assert!(!m.released(1 + hold));
        }
    }
}
