//! DRDY by its falling edges: the GPIO character device queues an event per edge on a line
//! requested for events, and its file descriptor is readable while one is queued. The wait
//! sleeps in `ppoll` on every watched line at once, with the time left to the deadline (ns
//! resolution, on the monotonic clock), so the CPU is free while the chips settle and the
//! wake-up comes with the edge's interrupt, not with a poll step.
//!
//! An edge is a hint, the level is the truth: an event queued while nobody waited (the
//! conversion that completed during the last cycle's sleep) wakes the wait once, is consumed,
//! and the level read after it says whether a conversion is ready. A line without events
//! (a GPIO controller that cannot interrupt) is waited for by level through a [`SpinWait`].

use crate::wait::{
    any_low, wait_until, Clock, DrdyWait, SleepGranularity, SpinWait, MAX_WAIT_LINES,
};
use embedded_hal::digital::InputPin;
use nix::errno::Errno;
use nix::poll::{ppoll, PollFd, PollFlags};
use nix::sys::time::TimeSpec;
use std::os::fd::BorrowedFd;
use std::time::Duration;

/// A DRDY input that may have falling-edge events.
pub trait EdgeLine: InputPin {
    /// The descriptor that is readable while an edge is queued; `None` if the line has no
    /// events (it is then read by level).
    fn event_fd(&self) -> Option<BorrowedFd<'_>>;

    /// Takes one queued edge; call only after [`EdgeLine::event_fd`] polled readable (it may
    /// block otherwise). Returns the edge's kernel timestamp (CLOCK_MONOTONIC [ns]) if known.
    fn take_edge(&mut self) -> Result<Option<u64>, Self::Error>;
}

/// What the edge wait has seen since start.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EdgeStats {
    /// Edges taken.
    pub edges: u64,
    /// Edges after which no watched line read low (queued from an earlier conversion).
    pub stale: u64,
    /// Waits that found no event descriptor and waited by level.
    pub by_level: u64,
    /// From an edge's kernel timestamp to the wait seeing it, last one [ns].
    pub last_latency_ns: u64,
    /// ... and the largest [ns].
    pub max_latency_ns: u64,
}

/// The edge wait's errors.
#[derive(Debug)]
pub enum EdgeError<E> {
    /// Reading a line or taking its edge failed.
    Line(E),
    /// `ppoll` failed (not by a signal: that just waits again).
    Poll(Errno),
}

/// Waits on the falling edges of the watched lines ([`EdgeLine`]), with the timeout on `C`.
/// Give it the clock the kernel stamps events with ([`crate::wait::MonotonicClock`]) and the
/// latency statistics are true.
#[derive(Debug, Clone)]
pub struct EdgeWait<C> {
    clock: C,
    by_level: SpinWait<C>,
    stats: EdgeStats,
}

impl<C: Clock + Clone> EdgeWait<C> {
    /// Edges on `clock`; a line without events is waited for by level with sleeps that
    /// overshoot by `granularity`.
    pub fn new(clock: C, granularity: SleepGranularity) -> Self {
        EdgeWait {
            by_level: SpinWait::new(clock.clone(), granularity),
            clock,
            stats: EdgeStats::default(),
        }
    }
}

impl<C> EdgeWait<C> {
    /// What it has seen since start.
    pub fn stats(&self) -> EdgeStats {
        self.stats
    }
}

impl<C: Clock, L: EdgeLine> DrdyWait<L> for EdgeWait<C> {
    type Error = EdgeError<L::Error>;

    fn now_ns(&mut self) -> u64 {
        self.clock.now_ns()
    }

    fn wait_any(
        &mut self,
        lines: &mut [Option<&mut L>],
        due_ns: u64,
        deadline_ns: u64,
    ) -> Result<bool, Self::Error> {
        if lines.iter().flatten().any(|l| l.event_fd().is_none()) {
            self.stats.by_level += 1;
            return self
                .by_level
                .wait_any(lines, due_ns, deadline_ns)
                .map_err(EdgeError::Line);
        }
        loop {
            if any_low(lines).map_err(EdgeError::Line)? {
                return Ok(true);
            }
            let now = self.clock.now_ns();
            if now >= deadline_ns {
                return Ok(false);
            }
            // Which entries of `lines` are polled, in poll order; then which had an edge.
            let mut polled = [usize::MAX; MAX_WAIT_LINES];
            let mut readable = [false; MAX_WAIT_LINES];
            let n = {
                let mut fds = lines
                    .iter()
                    .enumerate()
                    .filter_map(|(i, l)| l.as_ref().and_then(|l| l.event_fd()).map(|fd| (i, fd)));
                let Some((first_i, first_fd)) = fds.next() else {
                    // Nothing to wait on: nothing can fall before the deadline.
                    wait_until(&mut self.clock, self.by_level.granularity(), deadline_ns);
                    return Ok(false);
                };
                let mut pfds = [PollFd::new(first_fd, PollFlags::POLLIN); MAX_WAIT_LINES];
                let mut n = 1;
                if let Some(p) = polled.first_mut() {
                    *p = first_i;
                }
                for ((slot, p), (i, fd)) in pfds.iter_mut().zip(polled.iter_mut()).skip(1).zip(fds)
                {
                    *slot = PollFd::new(fd, PollFlags::POLLIN);
                    *p = i;
                    n += 1;
                }
                let timeout = TimeSpec::from(Duration::from_nanos(deadline_ns - now));
                let Some(active) = pfds.get_mut(..n) else {
                    return Ok(false);
                };
                match ppoll(active, Some(timeout), None) {
                    Ok(_) => {}
                    Err(Errno::EINTR) => continue,
                    Err(e) => return Err(EdgeError::Poll(e)),
                }
                for (r, p) in readable.iter_mut().zip(active.iter()) {
                    let flags = p.revents().unwrap_or(PollFlags::POLLERR);
                    if !flags.contains(PollFlags::POLLIN)
                        && flags.intersects(
                            PollFlags::POLLERR | PollFlags::POLLHUP | PollFlags::POLLNVAL,
                        )
                    {
                        // The line's descriptor broke: it would wake us at once, forever.
                        return Err(EdgeError::Poll(Errno::EIO));
                    }
                    *r = flags.contains(PollFlags::POLLIN);
                }
                n
            };
            let mut took = false;
            for (&i, _) in polled.iter().zip(readable).take(n).filter(|(_, r)| *r) {
                let Some(Some(line)) = lines.get_mut(i) else {
                    continue;
                };
                let stamp = line.take_edge().map_err(EdgeError::Line)?;
                took = true;
                self.stats.edges += 1;
                if let Some(t) = stamp {
                    let seen = self.clock.now_ns();
                    // Only a stamp on our clock counts (kernels before 5.7 stamp real time).
                    if t <= seen && seen - t < 1_000_000_000 {
                        self.stats.last_latency_ns = seen - t;
                        self.stats.max_latency_ns = self.stats.max_latency_ns.max(seen - t);
                    }
                }
            }
            if took && !any_low(lines).map_err(EdgeError::Line)? {
                self.stats.stale += 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wait::MonotonicClock;
    use std::io::{PipeReader, PipeWriter, Read, Write};
    use std::os::fd::AsFd;
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;

    /// A DRDY line made of a pipe (a byte is an edge) and a level another thread sets.
    struct PipeLine {
        events: PipeReader,
        low: Arc<AtomicBool>,
    }

    #[derive(Debug)]
    struct PipeError;
    impl embedded_hal::digital::Error for PipeError {
        fn kind(&self) -> embedded_hal::digital::ErrorKind {
            embedded_hal::digital::ErrorKind::Other
        }
    }
    impl embedded_hal::digital::ErrorType for PipeLine {
        type Error = PipeError;
    }
    impl InputPin for PipeLine {
        fn is_high(&mut self) -> Result<bool, PipeError> {
            Ok(!self.low.load(Ordering::SeqCst))
        }
        fn is_low(&mut self) -> Result<bool, PipeError> {
            Ok(self.low.load(Ordering::SeqCst))
        }
    }
    impl EdgeLine for PipeLine {
        fn event_fd(&self) -> Option<BorrowedFd<'_>> {
            Some(self.events.as_fd())
        }
        fn take_edge(&mut self) -> Result<Option<u64>, PipeError> {
            let mut b = [0u8; 8];
            self.events.read_exact(&mut b).map_err(|_| PipeError)?;
            Ok(Some(u64::from_le_bytes(b)))
        }
    }

    fn line() -> (PipeLine, PipeWriter, Arc<AtomicBool>) {
        let (r, w) = std::io::pipe().expect("pipe");
        let low = Arc::new(AtomicBool::new(false));
        (
            PipeLine {
                events: r,
                low: low.clone(),
            },
            w,
            low,
        )
    }

    fn edge_wait() -> EdgeWait<MonotonicClock> {
        EdgeWait::new(MonotonicClock, SleepGranularity::default())
    }

    /// Falls: level low, then the edge event with its timestamp.
    fn fall(w: &mut PipeWriter, low: &AtomicBool) {
        low.store(true, Ordering::SeqCst);
        let _ = w.write_all(&qolo_mesh::now_ns().to_le_bytes());
    }

    #[test]
    fn the_edge_wait_times_out_on_the_monotonic_clock() {
        let (mut l, _w, _low) = line();
        let mut wait = edge_wait();
        // The best of three: a loaded VM may deschedule one attempt.
        let mut best = u64::MAX;
        for _ in 0..3 {
            let t0 = qolo_mesh::now_ns();
            let ready = wait
                .wait_any(&mut [Some(&mut l)], t0, t0 + 5_000_000)
                .expect("wait");
            assert!(!ready);
            let took = qolo_mesh::now_ns() - t0;
            assert!(took >= 5_000_000, "returned {took} ns into a 5 ms timeout");
            best = best.min(took);
        }
        assert!(best < 8_000_000, "5 ms timeout took {best} ns");
    }

    #[test]
    fn the_edge_wait_wakes_on_the_edge_of_either_line() {
        let (mut a, _wa, _la) = line();
        let (mut b, mut wb, lb) = line();
        let mut wait = edge_wait();
        let t0 = qolo_mesh::now_ns();
        let falls = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(3));
            fall(&mut wb, &lb);
            wb
        });
        let ready = wait
            .wait_any(
                &mut [Some(&mut a), None, Some(&mut b)],
                t0,
                t0 + 1_000_000_000,
            )
            .expect("wait");
        let took = qolo_mesh::now_ns() - t0;
        let _ = falls.join();
        assert!(ready);
        assert!(
            (3_000_000..500_000_000).contains(&took),
            "woke {took} ns after start for an edge at 3 ms"
        );
        let s = wait.stats();
        assert_eq!((s.edges, s.stale), (1, 0));
        assert!(
            s.max_latency_ns > 0 && s.max_latency_ns < 500_000_000,
            "{s:?}"
        );
    }

    #[test]
    fn a_stale_edge_is_consumed_and_the_wait_goes_on_to_its_deadline() {
        let (mut l, mut w, low) = line();
        fall(&mut w, &low);
        // The conversion was read since: the level is high again, the event still queued.
        low.store(false, Ordering::SeqCst);
        let mut wait = edge_wait();
        let t0 = qolo_mesh::now_ns();
        let ready = wait
            .wait_any(&mut [Some(&mut l)], t0, t0 + 3_000_000)
            .expect("wait");
        assert!(!ready);
        assert!(qolo_mesh::now_ns() - t0 >= 3_000_000);
        let s = wait.stats();
        assert_eq!((s.edges, s.stale), (1, 1));
    }

    #[test]
    fn a_line_already_low_returns_at_once_without_polling() {
        let (mut l, _w, low) = line();
        low.store(true, Ordering::SeqCst);
        let mut wait = edge_wait();
        let t0 = qolo_mesh::now_ns();
        assert!(wait
            .wait_any(&mut [Some(&mut l)], t0, t0 + 1_000_000_000)
            .expect("wait"));
        assert_eq!(wait.stats().edges, 0);
    }
}
