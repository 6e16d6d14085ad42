//! `can_flood`: junk on the wheel bus.

use qolo_mesh::now_ns;
use qolo_msg::{CanToMaster, Header, SimCanFrame};
use std::ops::Range;
use std::time::{Duration, Instant};

/// Junk on the wheel bus: unknown ids, known ids with wrong lengths, extended ids.
pub(crate) struct Flood {
    tx: qolo_mesh::Pub<CanToMaster>,
    pace: Pace,
    until: Option<Instant>,
    started: Instant,
}

/// How many frames are due: `rate_hz` since the start, at most `burst` at once.
struct Pace {
    rate_hz: f64,
    burst: u64,
    sent: u64,
    /// Frames not sent because the launcher's loop came late.
    skipped: u64,
}

impl Pace {
    fn new(rate_hz: f64) -> Pace {
        // A late call must not send its backlog at once: on a real bus the junk is spread out,
        // and a burst larger than a quarter of the master's receive buffer would push the
        // drives' own frames out of it, which no bus does. What is late is skipped, not owed.
        let burst = (<CanToMaster as qolo_msg::Topic>::QOS.subscriber_max_buffer / 4) as u64;
        Pace {
            rate_hz,
            burst,
            sent: 0,
            skipped: 0,
        }
    }

    /// The numbers of the frames to send now, `elapsed` into the flood (counted as sent).
    fn take(&mut self, elapsed: Duration) -> Range<u64> {
        let due = ((elapsed.as_secs_f64() * self.rate_hz) as u64).saturating_sub(self.skipped);
        let backlog = due.saturating_sub(self.sent);
        let n = backlog.min(self.burst);
        self.skipped += backlog - n;
        let first = self.sent;
        self.sent += n;
        first..self.sent
    }
}

/// The `k`-th frame of the flood: the three kinds of junk in turn.
fn frame(k: u64) -> CanToMaster {
    let (id, extended, len) = match k % 3 {
        0 => (0x7E5, false, 8),      // nobody's id
        1 => (0x181, false, 3),      // a drive's TPDO with a wrong length
        _ => (0x1FF1_2021, true, 8), // an extended id on a CANopen bus
    };
    CanToMaster(SimCanFrame {
        header: Header::default(),
        id,
        extended,
        len,
        data: [0xA5; 8],
    })
}

impl Flood {
    pub(crate) fn new(
        tx: qolo_mesh::Pub<CanToMaster>,
        rate_hz: f64,
        until: Option<Instant>,
    ) -> Flood {
        Flood {
            tx,
            pace: Pace::new(rate_hz),
            until,
            started: Instant::now(),
        }
    }

    /// Sends what is due; false once the flood is over.
    pub(crate) fn pump(&mut self) -> bool {
        if self.until.is_some_and(|u| Instant::now() >= u) {
            let secs = self.started.elapsed().as_secs_f64().max(1e-3);
            say!(
                "\nqolo up: flood over after {} frames ({:.0} frames/s; {} not sent because the launcher was late)",
                self.pace.sent,
                self.pace.sent as f64 / secs,
                self.pace.skipped
            );
            return false;
        }
        for k in self.pace.take(self.started.elapsed()) {
            if self.tx.publish_quiet(frame(k), now_ns()).is_err() {
                return false;
            }
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_frames_cycle_through_three_kinds_of_junk() {
        let kinds: Vec<(u32, bool, u8)> = (0..6)
            .map(|k| {
                let CanToMaster(f) = frame(k);
                assert_eq!(f.data, [0xA5; 8]);
                (f.id, f.extended, f.len)
            })
            .collect();
        let three = [(0x7E5, false, 8), (0x181, false, 3), (0x1FF1_2021, true, 8)];
        assert_eq!(kinds[..3], three);
        assert_eq!(kinds[3..], three);
    }

    #[test]
    fn frames_follow_the_rate() {
        let mut p = Pace::new(1000.0);
        assert_eq!(p.take(Duration::ZERO), 0..0);
        assert_eq!(p.take(Duration::from_millis(5)), 0..5);
        assert_eq!(p.take(Duration::from_millis(5)), 5..5);
        assert_eq!(p.take(Duration::from_millis(12)), 5..12);
        assert_eq!((p.sent, p.skipped), (12, 0));
    }

    #[test]
    fn a_late_call_sends_one_burst_and_skips_the_rest_for_good() {
        // a rate and times that are exact in binary
        let mut p = Pace::new(1024.0);
        let burst = p.burst;
        assert!(burst > 0 && burst < 1024);
        // a second late: one burst, the rest skipped
        assert_eq!(p.take(Duration::from_secs(1)), 0..burst);
        assert_eq!(p.skipped, 1024 - burst);
        // what was skipped is not owed later: 1/128 s on, 8 frames
        let later = Duration::from_secs_f64(1.0 + 1.0 / 128.0);
        assert_eq!(p.take(later), burst..burst + 8);
        assert_eq!(p.sent + p.skipped, 1032);
    }
}
