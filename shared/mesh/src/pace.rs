//! When a cycle paced by its input starts. The supervisor runs on each intent and the motor on
//! each drive command, so their latency is one hop, not a period. Without input they run a
//! fill-in cycle, so the wheel bus and the freshness checks never stop: the supervisor a
//! period and a half after its last cycle, the motor behind it a quarter period later (two
//! timers of one length race, and the motor's fill-in then lands just before the supervisor's:
//! two cycles where there should be one).
//!
//! A late input arrives just after a fill-in: run at once, it would add a second cycle a
//! fraction of a period after the first (on a loaded 2-vCPU VM the wheel bus ran at 434 Hz
//! beside drive commands at 400, and CI's recording test failed at 425). So after a fill-in,
//! an input waits until half a period has passed, unless it is urgent (a change of state: in
//! the motor a mode or the brakes, in the supervisor a flag, a switch or a drive's state, so a
//! stop never waits on pacing): it takes the next slot, with the next input if that comes by
//! then. After a cycle an input started, the next input runs at once, so an on-time sample
//! behind a late one is never held (holding after every cycle raised the mesh's p99 from
//! about 340 to 560 us in the bench).
//!
//! Pure: the caller reads the clock and passes `now_ns` in.

/// The last cycle and the rule for the next.
#[derive(Debug, Clone, Copy)]
pub struct Pacer {
    period_ns: u64,
    last_ns: u64,
    last_filled_in: bool,
}

impl Pacer {
    /// A pacer whose last cycle, started by an input, was at `now_ns`.
    pub fn new(period_ns: u64, now_ns: u64) -> Pacer {
        Pacer {
            period_ns,
            last_ns: now_ns,
            last_filled_in: false,
        }
    }

    /// Start of the last cycle [ns].
    pub fn last_ns(&self) -> u64 {
        self.last_ns
    }

    /// The earliest moment a new input may start the next cycle [ns]: at once, or half a
    /// period after a fill-in.
    pub fn earliest_ns(&self) -> u64 {
        if self.last_filled_in {
            self.last_ns.saturating_add(self.period_ns / 2)
        } else {
            self.last_ns
        }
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
    /// may start it (see [`Pacer::earliest_ns`]) or is urgent.
    pub fn due(&self, now_ns: u64, deadline_ns: u64, waiting: bool, urgent: bool) -> bool {
        now_ns >= deadline_ns || (waiting && (urgent || now_ns >= self.earliest_ns()))
    }

    /// A cycle started at `now_ns`, with an input (`by_input`) or as a fill-in.
    pub fn started(&mut self, now_ns: u64, by_input: bool) {
        self.last_ns = now_ns;
        self.last_filled_in = !by_input;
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
        /// an input that came within half a period of a fill-in
        Held,
        /// no input for the deadline
        FillIn,
    }

    /// Cycle starts of a loop with a fill-in `wait_ns` after its last cycle, fed inputs at
    /// `arrivals` (sorted, with an urgent flag), woken at every arrival and at every moment
    /// the pacer asks for, up to `until`: the main loops' logic, with the clock passed in.
    fn run(arrivals: &[(u64, bool)], wait_ns: u64, until: u64) -> Vec<(u64, Cause)> {
        let mut p = Pacer::new(T, 0);
        let mut cycles = vec![];
        let mut waiting = false;
        let mut urgent = false;
        let mut next = arrivals.iter().peekable();
        loop {
            let deadline = p.idle_deadline_ns(wait_ns);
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
                p.started(now, waiting);
                cycles.push((now, cause));
                waiting = false;
                urgent = false;
            }
        }
    }

    /// The supervisor's fill-in.
    const SUPERVISOR: u64 = 3 * T / 2;
    /// The motor's, a quarter period behind.
    const MOTOR: u64 = 7 * T / 4;

    fn starts(cycles: &[(u64, Cause)]) -> Vec<u64> {
        cycles.iter().map(|c| c.0).collect()
    }

    #[test]
    fn on_time_inputs_start_a_cycle_at_once() {
        let arrivals: Vec<_> = (1..=8).map(|k| (k * T + 40_000, false)).collect();
        let cycles = run(&arrivals, SUPERVISOR, 8 * T + 100_000);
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
        let cycles = run(&arrivals, SUPERVISOR, 6 * T + 1);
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
        // held alone when no input follows by then
        let arrivals = [(T, false), (T * 27 / 10, false)];
        assert_eq!(
            run(&arrivals, SUPERVISOR, 3 * T),
            vec![
                (T, Cause::Input),
                (5 * T / 2, Cause::FillIn),
                (3 * T, Cause::Held)
            ]
        );
    }

    #[test]
    fn an_input_right_behind_an_input_is_never_held() {
        // a late sample and the on-time one behind it: both at once
        let arrivals = [(T, false), (T + T / 10, false)];
        assert_eq!(
            run(&arrivals, SUPERVISOR, 2 * T),
            vec![(T, Cause::Input), (T + T / 10, Cause::Input)]
        );
    }

    #[test]
    fn an_urgent_input_is_never_held() {
        let arrivals = [(T, false), (2 * T + 6 * T / 10, true)];
        assert_eq!(
            starts(&run(&arrivals, SUPERVISOR, 3 * T)),
            vec![T, 5 * T / 2, 2 * T + 6 * T / 10]
        );
        let arrivals = [(T, false), (2 * T + 6 * T / 10, false)];
        assert_eq!(
            starts(&run(&arrivals, SUPERVISOR, 3 * T)),
            vec![T, 5 * T / 2, 3 * T]
        );
    }

    #[test]
    fn without_input_the_loop_fills_in_at_its_wait() {
        assert_eq!(
            run(&[], SUPERVISOR, 5 * T),
            vec![
                (3 * T / 2, Cause::FillIn),
                (3 * T, Cause::FillIn),
                (9 * T / 2, Cause::FillIn)
            ]
        );
    }

    proptest! {
        /// Whatever the arrivals: no gap over the fill-in wait, nothing within half a period
        /// of a fill-in but an urgent input, a fill-in only after its wait with no input
        /// between, and never more input cycles than inputs.
        #[test]
        fn cycles_are_spaced_and_never_outnumber_their_causes(
            gaps in proptest::collection::vec((0..3 * T, 0u8..20), 1..200)
        ) {
            let mut at = 0;
            let arrivals: Vec<_> =
                gaps.iter().map(|&(g, u)| { at += g; (at, u == 0) }).collect();
            let until = at + T;
            let cycles = run(&arrivals, SUPERVISOR, until);
            let (mut last, mut last_cause) = (0, Cause::Input);
            for &(c, cause) in &cycles {
                prop_assert!(c - last <= SUPERVISOR, "gap {} before {c}", c - last);
                let urgent_now = arrivals.iter().any(|&(a, u)| a == c && u);
                if last_cause == Cause::FillIn {
                    prop_assert!(c - last >= T / 2 || urgent_now, "{} after {last}", c - last);
                }
                if cause == Cause::FillIn {
                    prop_assert_eq!(c - last, SUPERVISOR);
                    prop_assert!(!arrivals.iter().any(|&(a, _)| a > last && a < c));
                }
                (last, last_cause) = (c, cause);
            }
            prop_assert!(until - last <= SUPERVISOR);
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
            let cycles = run(&arrivals, SUPERVISOR, until);
            prop_assert_eq!(starts(&cycles), arrivals.iter().map(|a| a.0).collect::<Vec<_>>());
        }

        /// The supervisor fed intents on the grid, late by anything up to three periods, and
        /// the motor fed its commands each after a hop and a wake-up of up to a quarter period:
        /// the motor never fills in while the supervisor lives, so it runs no more cycles than
        /// it gets commands (with the supervisor's wait for its own, the two timers raced and
        /// the wheel bus ran above the control rate).
        #[test]
        fn the_motor_behind_the_supervisor_never_fills_in(
            late in proptest::collection::vec(0..3 * T, 1..300),
            hop in proptest::collection::vec(0..T / 4, 300),
        ) {
            let mut intents: Vec<_> = late
                .iter()
                .enumerate()
                .map(|(k, &d)| ((k as u64 + 1) * T + d, false))
                .collect();
            intents.sort();
            let until = intents.last().map_or(0, |a| a.0);
            let mut commands: Vec<_> = run(&intents, SUPERVISOR, until)
                .iter()
                .zip(hop.iter().cycle())
                .map(|(c, h)| (c.0 + h, false))
                .collect();
            commands.sort();
            let until = commands.last().map_or(0, |a| a.0);
            let wheel_cycles = run(&commands, MOTOR, until);
            prop_assert!(
                wheel_cycles.iter().all(|c| c.1 == Cause::Input),
                "{wheel_cycles:?}"
            );
            prop_assert!(wheel_cycles.len() <= commands.len());
        }
    }

    #[test]
    fn with_equal_waits_the_motor_would_add_cycles() {
        // the failure the quarter period prevents: a supervisor fill-in a little late
        // (wake-up 0.1 T) reaches a motor whose own timer of the same length fired first
        let commands = [(T, false), (T + 3 * T / 2 + T / 10, false)];
        let wheel = run(&commands, SUPERVISOR, 3 * T);
        assert_eq!(wheel.len(), 3, "{wheel:?}");
        assert_eq!(run(&commands, MOTOR, 3 * T).len(), 2);
    }
}
