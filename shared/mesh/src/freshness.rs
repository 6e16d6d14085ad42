//! Sequence and epoch tracking of one consumed stream. Age is judged by the pure cores, which
//! get `now` and the stamps; this tracks what only the transport can see: lost samples and
//! publisher restarts.

use qolo_msg::Header;

/// A sample as handed to a process, with what the transport learned about it.
#[derive(Debug, Clone, Copy)]
pub struct Received<T> {
    /// The newest sample.
    pub msg: T,
    /// The publisher restarted (its epoch changed) since the previous sample.
    pub restarted: bool,
    /// Samples skipped between the previous and this one (0 when none were lost).
    pub lost: u64,
}

/// Tracks seq and epoch of one stream.
#[derive(Debug, Default, Clone)]
pub struct Freshness {
    last: Option<Header>,
    restarts: u64,
    lost: u64,
}

impl Freshness {
    /// Records a header; returns (restarted, lost since the previous one).
    pub fn observe(&mut self, h: &Header) -> (bool, u64) {
        let out = match self.last {
            None => (false, 0),
            Some(prev) if prev.epoch != h.epoch => (true, 0),
            Some(prev) => (false, h.seq.saturating_sub(prev.seq).saturating_sub(1)),
        };
        if out.0 {
            self.restarts += 1;
        }
        self.lost += out.1;
        self.last = Some(*h);
        out
    }

    /// Restarts seen so far.
    pub fn restarts(&self) -> u64 {
        self.restarts
    }

    /// Samples lost so far.
    pub fn lost(&self) -> u64 {
        self.lost
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn h(epoch: u64, seq: u64) -> Header {
        Header {
            seq,
            epoch,
            stamp_ns: 0,
            origin_ns: 0,
        }
    }

    #[test]
    fn consecutive_samples_are_clean() {
        let mut f = Freshness::default();
        assert_eq!(f.observe(&h(7, 1)), (false, 0));
        assert_eq!(f.observe(&h(7, 2)), (false, 0));
    }

    #[test]
    fn a_seq_jump_counts_lost_samples() {
        let mut f = Freshness::default();
        f.observe(&h(7, 1));
        assert_eq!(f.observe(&h(7, 5)), (false, 3));
        assert_eq!(f.lost(), 3);
    }

    #[test]
    fn an_epoch_change_is_a_restart() {
        let mut f = Freshness::default();
        f.observe(&h(7, 100));
        assert_eq!(f.observe(&h(8, 1)), (true, 0));
        assert_eq!(f.restarts(), 1);
    }
}
