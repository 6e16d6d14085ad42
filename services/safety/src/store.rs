//! The latch store's record and when to write it (pure; the file is the loop's business).
//!
//! The record holds what a restarted supervisor must not forget: the latched faults, and
//! whether the supervisor was engaged (armed or stopping: brakes released, drives enabled).
//! It is written *before* the supervisor engages (a restart after that must find "engaged")
//! and right after anything else changes (a new latch is acted on first: the stop must not
//! wait for a file).

use crate::fault;

/// What the store holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Record {
    /// Latched fault bits (`qolo_msg::fault`).
    pub latched: u32,
    /// The supervisor was engaged: armed or stopping.
    pub engaged: bool,
}

/// The first line of every record: a file of another format is refused, not guessed at.
const MAGIC: &str = "qolo-latch-store 1";

/// A store whose contents cannot be trusted.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BadRecord(pub String);

impl std::fmt::Display for BadRecord {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.0)
    }
}

impl Record {
    /// The record as the file holds it.
    pub fn to_text(self) -> String {
        format!(
            "{MAGIC}\nlatched {}\nengaged {}\n",
            self.latched,
            u8::from(self.engaged)
        )
    }

    /// Reads a record. Anything but the exact format is refused: a store we cannot read is
    /// treated by the loop as the worst case (engaged, nothing known), never as empty.
    pub fn parse(text: &str) -> Result<Record, BadRecord> {
        let bad = |why: &str| BadRecord(why.to_string());
        let mut lines = text.lines();
        if lines.next() != Some(MAGIC) {
            return Err(bad(
                "not a latch store (its first line is not the format's)",
            ));
        }
        let mut field = |name: &str| -> Result<u32, BadRecord> {
            let line = lines
                .next()
                .ok_or_else(|| bad(&format!("no {name} line")))?;
            line.strip_prefix(name)
                .and_then(|v| v.strip_prefix(' '))
                .and_then(|v| v.parse::<u32>().ok())
                .ok_or_else(|| bad(&format!("its {name} line is not `{name} <number>`")))
        };
        let latched = field("latched")?;
        let engaged = match field("engaged")? {
            0 => false,
            1 => true,
            _ => return Err(bad("engaged is neither 0 nor 1")),
        };
        if lines.next().is_some() {
            return Err(bad("lines after the record"));
        }
        Ok(Record { latched, engaged })
    }
}

/// When the loop writes the store this cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Plan {
    /// The store already holds the record.
    Nothing,
    /// Before the cycle's output goes out: the supervisor engages. If the write fails the
    /// output must be [`crate::Output::withheld`].
    Before(Record),
    /// After the cycle's output went out (a stop is never held for a file).
    After(Record),
}

/// What the loop knows of the store between cycles.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Keeper {
    /// What the store holds as far as we know (`None`: unknown, e.g. after a failed write).
    saved: Option<Record>,
    /// A failed write is retried no sooner than this [ns, monotonic].
    retry_at_ns: u64,
    /// The last write failed.
    failing: bool,
    /// The last cycle's output was engaged (and went out so).
    engaged_last: bool,
}

/// A failed write is tried again this often: a store that does not work is not hammered.
pub const RETRY_NS: u64 = 1_000_000_000;

impl Keeper {
    /// After reading the store at start: `saved` is what it held (`None` if it could not be
    /// read or did not exist).
    pub fn new(saved: Option<Record>) -> Keeper {
        Keeper {
            saved,
            retry_at_ns: 0,
            failing: false,
            engaged_last: false,
        }
    }

    /// What to write at `now_ns` so that the store holds `want`, this cycle's record. Once
    /// per cycle: it remembers whether this cycle engages.
    pub fn plan(&mut self, want: Record, now_ns: u64) -> Plan {
        let engaging = want.engaged && !self.engaged_last;
        self.engaged_last = want.engaged;
        if self.saved == Some(want) {
            return Plan::Nothing;
        }
        if engaging {
            // Never engage on a state a restart would forget, retry or not. Only the step
            // into engaged waits for the file: a stop in progress never does (withholding
            // it would end the controlled deceleration at once).
            return Plan::Before(want);
        }
        if self.failing && now_ns < self.retry_at_ns {
            return Plan::Nothing;
        }
        Plan::After(want)
    }

    /// The write of `rec` at `now_ns` succeeded (`ok`) or failed. True if this is the first
    /// failure after success (the loop then says why, once).
    pub fn written(&mut self, rec: Record, ok: bool, now_ns: u64) -> bool {
        if ok {
            self.saved = Some(rec);
            self.failing = false;
            false
        } else {
            // what the file holds now is unknown: the next plan writes again
            self.saved = None;
            self.retry_at_ns = now_ns.saturating_add(RETRY_NS);
            let first = !self.failing;
            self.failing = true;
            first
        }
    }

    /// The cycle's output was withheld (a failed [`Plan::Before`]): it did not engage.
    pub fn withheld(&mut self) {
        self.engaged_last = false;
    }

    /// The last write failed: the store does not keep the latches.
    pub fn failing(&self) -> bool {
        self.failing
    }

    /// What the next cycle sees of the store, after this cycle's writes: whether it keeps the
    /// latches, and the predecessor's engaged end only until the latch it causes is kept (its
    /// cause is then gone, and a reset may clear it).
    pub fn update_view(&self, view: &mut crate::StoreView) {
        view.not_kept = self.failing;
        if self
            .saved
            .is_some_and(|s| s.latched & fault::SUPERVISOR_LOST_ENGAGED != 0)
        {
            view.predecessor_engaged = false;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn a_record_reads_back_as_written_and_nothing_else_is_read() {
        let r = Record {
            latched: fault::DRIVE_FAULT | fault::CAN_BUS,
            engaged: true,
        };
        assert_eq!(Record::parse(&r.to_text()), Ok(r));
        for bad in [
            "",
            "64\n",
            "qolo-latch-store 1\n",
            "qolo-latch-store 1\nlatched 64\n",
            "qolo-latch-store 1\nlatched x\nengaged 0\n",
            "qolo-latch-store 1\nlatched 64\nengaged 2\n",
            "qolo-latch-store 1\nlatched 64\nengaged 0\nmore\n",
            "qolo-latch-store 2\nlatched 64\nengaged 0\n",
            "qolo-latch-store 1\nlatched  64\nengaged 0\n",
            "qolo-latch-store 1\nlatched -1\nengaged 0\n",
        ] {
            assert!(Record::parse(bad).is_err(), "{bad:?} was read");
        }
    }

    #[test]
    fn the_view_reads_back_from_its_status_bits_and_the_withheld_bit_is_not_a_view() {
        for predecessor_engaged in [false, true] {
            for not_kept in [false, true] {
                let v = crate::StoreView {
                    predecessor_engaged,
                    not_kept,
                };
                assert_eq!(crate::StoreView::from_bits(v.bits()), v);
                assert_eq!(
                    crate::StoreView::from_bits(v.bits() | qolo_msg::LATCH_STORE_WITHHELD),
                    v
                );
            }
        }
    }

    #[test]
    fn engaging_is_written_before_and_never_waits_for_a_retry() {
        let idle = Record::default();
        let engaged = Record {
            latched: 0,
            engaged: true,
        };
        let mut k = Keeper::new(Some(idle));
        assert_eq!(k.plan(idle, 0), Plan::Nothing);
        assert_eq!(k.plan(engaged, 0), Plan::Before(engaged));
        // a failure (the output was withheld): the next engaging cycle writes again at once
        assert!(k.written(engaged, false, 10));
        k.withheld();
        assert!(k.failing());
        assert_eq!(k.plan(engaged, 11), Plan::Before(engaged));
        assert!(!k.written(engaged, false, 11), "said once");
        k.withheld();
        // a disengaged record waits for the retry time
        assert_eq!(k.plan(idle, 12), Plan::Nothing);
        assert_eq!(k.plan(idle, 11 + RETRY_NS), Plan::After(idle));
        assert!(!k.written(idle, true, 11 + RETRY_NS));
        assert!(!k.failing());
        // a new latch while engaged goes after the output
        let mut k = Keeper::new(Some(idle));
        assert_eq!(k.plan(engaged, 0), Plan::Before(engaged));
        k.written(engaged, true, 0);
        let latched = Record {
            latched: fault::DRIVE_FAULT,
            engaged: true,
        };
        assert_eq!(k.plan(latched, 1), Plan::After(latched));
        // ... and a stop in progress whose write failed is never withheld for the file
        k.written(latched, false, 1);
        assert_eq!(k.plan(latched, 2), Plan::Nothing);
        assert_eq!(k.plan(latched, 1 + RETRY_NS), Plan::After(latched));
        k.written(latched, true, 1 + RETRY_NS);
        assert_eq!(k.plan(latched, 2 + RETRY_NS), Plan::Nothing);
    }

    proptest! {
        /// Whatever the store held and whatever failed before, over any run of cycles: a cycle
        /// that engages after one that did not is written before its output goes out, and no
        /// cycle that continues an engagement is ever held for the file.
        #[test]
        fn nothing_engages_unrecorded_and_no_stop_waits(
            saved in proptest::option::of((any::<u32>(), any::<bool>())),
            cycles in proptest::collection::vec(((0u32..4, any::<bool>()), any::<bool>()), 1..40),
        ) {
            let rec = |(latched, engaged): (u32, bool)| Record { latched, engaged };
            let mut k = Keeper::new(saved.map(rec));
            let mut went_out_engaged = false;
            for (i, (want, ok)) in cycles.into_iter().enumerate() {
                let now = i as u64 * 300_000_000;
                let want = rec(want);
                let plan = k.plan(want, now);
                if want.engaged && !went_out_engaged {
                    prop_assert_eq!(plan, Plan::Before(want));
                }
                if want.engaged && went_out_engaged {
                    prop_assert_ne!(plan, Plan::Before(want));
                }
                went_out_engaged = want.engaged;
                match plan {
                    Plan::Before(r) => {
                        k.written(r, ok, now);
                        if !ok {
                            // withheld: the cycle went out disengaged
                            k.withheld();
                            went_out_engaged = false;
                        }
                    }
                    Plan::After(r) => {
                        k.written(r, ok, now);
                    }
                    Plan::Nothing => {}
                }
            }
        }
    }
}
