//! The loop every process runs, in one place: wait, cycle, heartbeat (with READY and the
//! watchdog riding on it), until SIGINT/SIGTERM or a failed cycle, then the node's safe exit,
//! whichever way the loop ended. A process writes only what is its own ([`NodeLoop`]): how
//! it waits for its input, what a cycle does, what its heartbeat says and how it leaves.
//!
//! Each copy of this loop in a `main.rs` was a place where a safe exit or a heartbeat could
//! differ (a `?` inside one skipped its safe exit); here a cycle's error can only end the loop,
//! and [`NodeLoop::exit`] always runs. The runner adds no system call and no allocation to a
//! cycle: one clock read after the wake and one after the cycle, as the loops did.

use crate::clock::now_ns;
use crate::stats::{HeartbeatTx, LoopStats};
use qolo_msg::NodeState;

/// What a wake-up came to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cycle {
    /// A cycle ran: its work time goes into the loop statistics.
    Ran,
    /// Nothing to do on this wake (no new input, not yet due): not counted as a cycle.
    Idle,
}

/// A process's own part of the loop.
pub trait NodeLoop {
    /// Why a cycle failed: it ends the loop, [`NodeLoop::exit`] runs, and it is returned.
    type Error;

    /// Sleeps until this cycle is due: the node's input (`Sub::wait_until`, to an absolute
    /// deadline) or its `Tick`. `running` turns false on SIGINT/SIGTERM: a wait that loops
    /// looks at it, so a stop is never held up by more than one wait.
    fn wait(&mut self, running: &dyn Fn() -> bool);

    /// One cycle, `now_ns` taken after the wake: read, step the core, publish.
    fn cycle(&mut self, now_ns: u64, stats: &mut LoopStats) -> Result<Cycle, Self::Error>;

    /// What the heartbeat says after this cycle (`Running`, `Starting` until the node does its
    /// job, `Degraded` with a problem it reports itself).
    fn state(&self) -> NodeState {
        NodeState::Running
    }

    /// The safe exit, however the loop ended (a signal, or `failure`): the node's last word
    /// to its outputs (stop, brakes engaged, drives disabled).
    fn exit(&mut self, failure: Option<&Self::Error>);
}

/// Runs `node` until `running` turns false or a cycle fails; then its exit. Returns the
/// failure, if one ended the loop.
pub fn run_loop<N: NodeLoop>(
    node: &mut N,
    heartbeat: &mut HeartbeatTx,
    running: &dyn Fn() -> bool,
) -> Result<(), N::Error> {
    drive(
        node,
        &mut |now, state, stats| heartbeat.maybe_send(now, state, stats),
        running,
    )
}

/// [`run_loop`] with the heartbeat as a function (tests pass their own).
fn drive<N: NodeLoop>(
    node: &mut N,
    heartbeat: &mut dyn FnMut(u64, NodeState, &mut LoopStats),
    running: &dyn Fn() -> bool,
) -> Result<(), N::Error> {
    let mut stats = LoopStats::default();
    let mut failure = None;
    while running() {
        node.wait(running);
        let start = now_ns();
        match node.cycle(start, &mut stats) {
            Ok(Cycle::Ran) => stats.cycle(now_ns().saturating_sub(start)),
            Ok(Cycle::Idle) => {}
            Err(e) => {
                failure = Some(e);
                break;
            }
        }
        heartbeat(now_ns(), node.state(), &mut stats);
    }
    node.exit(failure.as_ref());
    failure.map_or(Ok(()), Err)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cell::Cell;

    /// A node that fails at a chosen cycle and records what the runner did with it.
    struct Probe {
        fail_at: Option<u32>,
        cycles: u32,
        waits: u32,
        exits: Vec<Option<String>>,
    }

    impl NodeLoop for Probe {
        type Error = String;
        fn wait(&mut self, _: &dyn Fn() -> bool) {
            self.waits += 1;
        }
        fn cycle(&mut self, _: u64, _: &mut LoopStats) -> Result<Cycle, String> {
            self.cycles += 1;
            if Some(self.cycles) == self.fail_at {
                return Err(format!("failed at {}", self.cycles));
            }
            Ok(if self.cycles.is_multiple_of(2) {
                Cycle::Idle
            } else {
                Cycle::Ran
            })
        }
        fn exit(&mut self, failure: Option<&String>) {
            self.exits.push(failure.cloned());
        }
    }

    fn probe(fail_at: Option<u32>) -> Probe {
        Probe {
            fail_at,
            cycles: 0,
            waits: 0,
            exits: Vec::new(),
        }
    }

    /// Runs the probe for `rounds` looks at `running`; returns the result and the heartbeats
    /// (state, cycles counted so far).
    fn run(node: &mut Probe, rounds: u32) -> (Result<(), String>, Vec<(NodeState, u64)>) {
        let left = Cell::new(rounds);
        let running = || {
            let n = left.get();
            left.set(n.saturating_sub(1));
            n > 0
        };
        let mut beats = Vec::new();
        let r = drive(
            node,
            &mut |_, state, stats| beats.push((state, stats.cycles)),
            &running,
        );
        (r, beats)
    }

    #[test]
    fn a_failed_cycle_ends_the_loop_through_the_exit_with_its_error() {
        let mut p = probe(Some(3));
        let (r, beats) = run(&mut p, 10);
        assert_eq!(r, Err("failed at 3".to_string()));
        assert_eq!(p.cycles, 3, "no cycle after the failed one");
        assert_eq!(p.exits, vec![Some("failed at 3".to_string())]);
        // the failed cycle sends no heartbeat: the node's last word is its exit
        assert_eq!(beats.len(), 2);
    }

    #[test]
    fn a_stop_runs_the_exit_once_and_idle_wakes_are_not_cycles() {
        let mut p = probe(None);
        let (r, beats) = run(&mut p, 5);
        assert_eq!(r, Ok(()));
        assert_eq!((p.waits, p.cycles), (5, 5));
        assert_eq!(p.exits, vec![None]);
        // cycles 1, 3 and 5 ran; 2 and 4 were idle wakes
        let counted: Vec<u64> = beats.iter().map(|b| b.1).collect();
        assert_eq!(counted, vec![1, 1, 2, 2, 3]);
        assert!(beats.iter().all(|b| b.0 == NodeState::Running));
    }
}
