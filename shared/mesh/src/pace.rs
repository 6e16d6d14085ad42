//! When a cycle paced by its input starts. The supervisor runs on each intent and the motor on
//! each drive command, so their latency is one hop, not a period; without input they still run
//! a fill-in cycle (the supervisor a period and a half after its last cycle, the motor behind
//! it a quarter period later, so the two timers do not race), and the wheel bus and the freshness checks never
//! stop. A late input then arrives just after such a fill-in: run at once it would add a
//! second cycle a fraction of a period after the first (on a loaded 2-vCPU VM the wheel bus
//! ran at 434 Hz instead of 400, and CI's recording test failed at 425). So an input starts a
//! cycle no sooner than half a period after the last one, unless it is urgent (a stop): the
//! late input takes the next slot, and the loop runs at its input's rate, not above it.
//!
//! Pure: the caller reads the clock and passes `now_ns` in.

/// The start of the last cycle and the rule for the next.
#[derive(Debug, Clone, Copy)]
pub struct Pacer {
    period_ns: u64,
    last_ns: u64,
}

impl Pacer {
    /// A pacer whose last cycle was at `now_ns`.
    pub fn new(period_ns: u64, now_ns: u64) -> Pacer {
        Pacer {
            period_ns,
            last_ns: now_ns,
        }
    }

    /// Start of the last cycle [ns].
    pub fn last_ns(&self) -> u64 {
        self.last_ns
    }

    /// The earliest moment a new input may start the next cycle [ns]: half a period after the
    /// last.
    pub fn earliest_ns(&self) -> u64 {
        self.last_ns.saturating_add(self.period_ns / 2)
    }

    /// The moment the next cycle starts without input, `wait_ns` after the last [ns].
    pub fn idle_deadline_ns(&self, wait_ns: u64) -> u64 {
        self.last_ns.saturating_add(wait_ns)
    }

    /// When to wake next [ns]: the deadline, or earlier, when an input is waiting, the moment
    /// it may start a cycle.
    pub fn wake_ns(&self, deadline_ns: u64, waiting: bool) -> u64 {
        if waiting {
            deadline_ns.min(self.earliest_ns())
        } else {
            deadline_ns
        }
    }

    /// Whether a cycle starts at `now_ns`: the deadline has come, or an input is waiting and
    /// either half a period has passed or it is urgent.
    pub fn due(&self, now_ns: u64, deadline_ns: u64, waiting: bool, urgent: bool) -> bool {
        now_ns >= deadline_ns || (waiting && (urgent || now_ns >= self.earliest_ns()))
    }

    /// A cycle started at `now_ns`.
    pub fn started(&mut self, now_ns: u64) {
        self.last_ns = now_ns;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const T: u64 = 2_500_000;

    #[derive(Debug, Clone, Copy, PartialEq)]
    enum Cause {
        /// an input, at its arrival
        Input,
        /// an input that arrived within half a period of the last cycle
        Held,
        /// no input for the deadline
        FillIn,
    }

    /// Cycle starts of a loop fed inputs at `arrivals` (sorted, with an urgent flag), woken at
    /// every arrival and at every moment the pacer asks for, up to `until`: the main loops'
    /// logic, with the clock passed in.
    fn run(arrivals: &[(u64, bool)], until: u64) -> Vec<(u64, Cause)> {
        let mut p = Pacer::new(T, 0);
        let mut cycles = vec![];
        let mut waiting = false;
        let mut urgent = false;
        let mut next = arrivals.iter().peekable();
        loop {
            let deadline = p.idle_deadline_ns(3 * T / 2);
            let wake = p.wake_ns(deadline, waiting);
            let (now, arrived) = match next.peek() {
                Some(&&(at, _)) if at <= wake => (at, true),
                _ => (wake, false),
            };
            if now > until {
                return cycles;
            }
            let was_waiting = waiting;
            while let Some(&&(at, u)) = next.peek() {
                if at > now {
                    break;
                }
                waiting = true;
                urgent |= u;
                next.next();
            }
            if p.due(now, deadline, waiting, urgent) {
                let cause = match (arrived && !was_waiting, waiting) {
                    (true, _) => Cause::Input,
                    (false, true) => Cause::Held,
                    (false, false) => Cause::FillIn,
                };
                p.started(now);
                cycles.push((now, cause));
                waiting = false;
                urgent = false;
            }
        }
    }

    fn starts(cycles: &[(u64, Cause)]) -> Vec<u64> {
        cycles.iter().map(|c| c.0).collect()
    }

    #[test]
    fn on_time_inputs_start_a_cycle_at_once() {
        let arrivals: Vec<_> = (1..=8).map(|k| (k * T + 40_000, false)).collect();
        let cycles = run(&arrivals, 8 * T + 100_000);
        assert_eq!(
            starts(&cycles),
            arrivals.iter().map(|a| a.0).collect::<Vec<_>>()
        );
    }

    #[test]
    fn a_late_input_takes_the_next_slot_instead_of_adding_a_cycle() {
        // input 3 comes 0.6 T late, 0.1 T after the fill-in at 3.5 T (1.5 T after input 2's
        // cycle): it waits to 4 T, where input 4 joins it. Six inputs, six cycles (run at once,
        // input 3 would have made seven).
        let mut arrivals: Vec<_> = (1..=6).map(|k| (k * T, false)).collect();
        arrivals[2].0 = 3 * T + 6 * T / 10;
        let cycles = run(&arrivals, 6 * T + 1);
        assert_eq!(
            cycles,
            vec![
                (T, Cause::Input),
                (2 * T, Cause::Input),
                (7 * T / 2, Cause::FillIn),
                (4 * T, Cause::Held),
                (5 * T, Cause::Input),
                (6 * T, Cause::Input),
            ]
        );
        // held alone when no input follows at once
        let arrivals = [(T, false), (T + T / 5, false)];
        assert_eq!(
            run(&arrivals, 2 * T),
            vec![(T, Cause::Input), (3 * T / 2, Cause::Held)]
        );
    }

    #[test]
    fn an_urgent_input_is_never_held() {
        let arrivals = [(T, false), (T + T / 10, true)];
        assert_eq!(starts(&run(&arrivals, T + T / 5)), vec![T, T + T / 10]);
        let arrivals = [(T, false), (T + T / 10, false)];
        assert_eq!(starts(&run(&arrivals, T + T / 5)), vec![T]);
    }

    #[test]
    fn without_input_the_loop_runs_every_period_and_a_half() {
        assert_eq!(
            run(&[], 5 * T),
            vec![
                (3 * T / 2, Cause::FillIn),
                (3 * T, Cause::FillIn),
                (9 * T / 2, Cause::FillIn)
            ]
        );
    }

    proptest! {
        /// Whatever the arrivals: no gap over a period and a half, no two cycles within half
        /// a period but for an urgent input, never more input cycles than inputs, and a fill-in
        /// only after a period and a half with no input waiting.
        #[test]
        fn cycles_are_spaced_and_never_outnumber_their_causes(
            gaps in proptest::collection::vec((0..3 * T, 0u8..20), 1..200)
        ) {
            let mut at = 0;
            let arrivals: Vec<_> =
                gaps.iter().map(|&(g, u)| { at += g; (at, u == 0) }).collect();
            let until = at + T;
            let cycles = run(&arrivals, until);
            let mut last = 0;
            for &(c, cause) in &cycles {
                prop_assert!(c - last <= 3 * T / 2, "gap {} before {c}", c - last);
                let urgent_now = arrivals.iter().any(|&(a, u)| a == c && u);
                prop_assert!(c - last >= T / 2 || urgent_now, "{} after {last}", c - last);
                if cause == Cause::FillIn {
                    prop_assert_eq!(c - last, 3 * T / 2);
                    prop_assert!(!arrivals.iter().any(|&(a, _)| a > last && a < c));
                }
                last = c;
            }
            prop_assert!(until - last <= 3 * T / 2);
            let by_input = cycles.iter().filter(|c| c.1 != Cause::FillIn).count();
            prop_assert!(by_input <= arrivals.len());
        }

        /// Inputs on a period's grid, each late by less than half a period (a loaded machine):
        /// exactly one cycle per input, at its arrival: no fill-in, no hold, nothing added.
        #[test]
        fn inputs_late_by_under_half_a_period_each_start_one_cycle(
            late in proptest::collection::vec(0..T / 2, 1..300)
        ) {
            let arrivals: Vec<_> = late
                .iter()
                .enumerate()
                .map(|(k, &d)| ((k as u64 + 1) * T + d, false))
                .collect();
            let until = arrivals.last().map_or(0, |a| a.0);
            let cycles = run(&arrivals, until);
            prop_assert_eq!(starts(&cycles), arrivals.iter().map(|a| a.0).collect::<Vec<_>>());
        }
    }
}
