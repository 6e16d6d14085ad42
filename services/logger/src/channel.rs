//! One recorded topic: its subscriber, its channel in the open segment, and its losses.

use crate::segment::{Loss, McapWriter, Segment};
use mcap::records::MessageHeader;
use qolo_mesh::{Mesh, Sub};
use qolo_msg::json::{self, Recorded};
use qolo_msg::*;
use std::collections::BTreeMap;

/// One recorded topic.
pub(crate) struct Channel<T: Topic> {
    pub(crate) sub: Sub<T>,
    /// Its channel in the current segment.
    pub(crate) id: u16,
    pub(crate) seq: u32,
    /// Newest `seq` seen per publisher (`epoch`): a jump is a loss. Few publishers per topic.
    pub(crate) last_seq: Vec<(u64, u64)>,
    /// Samples drained while no file was open (recording paused), since the last segment.
    pub(crate) unrecorded: u64,
    pub(crate) lost_total: u64,
}

/// What one drain of a topic did.
#[derive(Default)]
pub(crate) struct Drained {
    pub(crate) samples: usize,
    pub(crate) lost: u64,
    /// Bytes written to the file.
    pub(crate) bytes: u64,
}

/// Everything the logger does with one topic, whatever its type.
pub(crate) trait Record {
    /// Adds the topic's schema and channel to a new segment.
    fn register(&mut self, w: &mut McapWriter) -> Result<(), String>;
    /// Drains the topic into the segment (or, with none, counts what was not recorded);
    /// returns what it drained, or the write error. `offset_ns` puts the messages'
    /// monotonic stamps on the wall clock.
    fn record(
        &mut self,
        seg: Option<&mut Segment>,
        buf: &mut Vec<u8>,
        offset_ns: i64,
    ) -> Result<Drained, String>;
    /// Writes, first thing in a new segment, what was drained without a file since the last
    /// one (at `stamp` [ns, wall clock]).
    fn write_unrecorded(
        &mut self,
        seg: &mut Segment,
        buf: &mut Vec<u8>,
        stamp: u64,
    ) -> Result<(), String>;
}

impl<T: Recorded> Channel<T> {
    /// A sample drained with no file to write it to.
    fn not_recorded(&mut self) {
        self.unrecorded += 1;
        self.lost_total += 1;
    }

    /// Lost samples before `h`, counted per publisher.
    fn gap(&mut self, h: &Header) -> u64 {
        let found = self.last_seq.iter_mut().find(|(e, _)| *e == h.epoch);
        match found {
            // only forward: a repeated or older sample (a replay) is no loss and moves nothing
            Some((_, last)) if h.seq > *last => {
                let lost = h.seq.saturating_sub(last.saturating_add(1));
                *last = h.seq;
                lost
            }
            Some(_) => 0,
            None => {
                if self.last_seq.len() >= 32 {
                    self.last_seq.remove(0);
                }
                self.last_seq.push((h.epoch, h.seq));
                0
            }
        }
    }
}

impl<T: Recorded> Record for Channel<T> {
    fn write_unrecorded(
        &mut self,
        seg: &mut Segment,
        buf: &mut Vec<u8>,
        stamp: u64,
    ) -> Result<(), String> {
        if self.unrecorded == 0 {
            return Ok(());
        }
        let loss = Loss {
            topic: T::SERVICE,
            lost: self.unrecorded,
            lost_total: self.lost_total,
            seq: self.last_seq.last().map_or(0, |(_, s)| s.saturating_add(1)),
            why: "not recorded",
        };
        seg.write_loss(&loss, stamp, buf)?;
        self.unrecorded = 0;
        Ok(())
    }

    fn register(&mut self, w: &mut McapWriter) -> Result<(), String> {
        let schema = serde_json::to_vec(&json::schema::<T>()).map_err(|e| e.to_string())?;
        let schema = w
            .add_schema(&format!("qolo.{}", T::schema_name()), "jsonschema", &schema)
            .map_err(|e| format!("schema of {}: {e}", T::SERVICE))?;
        self.id = w
            .add_channel(
                schema,
                &format!("/{}", T::SERVICE),
                "json",
                &BTreeMap::new(),
            )
            .map_err(|e| format!("channel of {}: {e}", T::SERVICE))?;
        self.seq = 0;
        Ok(())
    }

    fn record(
        &mut self,
        mut seg: Option<&mut Segment>,
        buf: &mut Vec<u8>,
        offset_ns: i64,
    ) -> Result<Drained, String> {
        let mut out = Drained::default();
        let mut msgs = Vec::new();
        self.sub.drain(|msg| msgs.push(*msg));
        let mut failed = None;
        for msg in msgs {
            out.samples += 1;
            let lost = self.gap(msg.header());
            out.lost += lost;
            self.lost_total += lost;
            match seg.as_deref_mut().filter(|_| failed.is_none()) {
                None => self.not_recorded(),
                Some(seg) => match self.write(seg, &msg, lost, buf, offset_ns) {
                    Ok(n) => out.bytes += n,
                    Err(e) => {
                        // this sample and the rest of the drain wait for the next segment
                        self.not_recorded();
                        failed = Some(e);
                    }
                },
            }
        }
        match failed {
            Some(e) => Err(e),
            None => Ok(out),
        }
    }
}

impl<T: Recorded> Channel<T> {
    /// Writes one sample, after what went missing before it; returns the bytes written.
    fn write(
        &mut self,
        seg: &mut Segment,
        msg: &T,
        lost: u64,
        buf: &mut Vec<u8>,
        offset_ns: i64,
    ) -> Result<u64, String> {
        let stamp = msg.header().stamp_ns.saturating_add_signed(offset_ns);
        if lost > 0 {
            let loss = Loss {
                topic: T::SERVICE,
                lost,
                lost_total: self.lost_total,
                seq: msg.header().seq,
                why: "seq gap",
            };
            seg.write_loss(&loss, stamp, buf)?;
        }
        buf.clear();
        serde_json::to_writer(&mut *buf, &json::encode(msg))
            .map_err(|e| format!("encoding {}: {e}", T::SERVICE))?;
        self.seq = self.seq.wrapping_add(1);
        let header = MessageHeader {
            channel_id: self.id,
            sequence: self.seq,
            log_time: stamp,
            publish_time: stamp,
        };
        seg.writer
            .write_to_known_channel(&header, buf)
            .map_err(|e| format!("writing {}: {e}", T::SERVICE))?;
        // the message record's own fields: opcode, length, header
        let n = buf.len() as u64 + 31;
        seg.bytes += n;
        Ok(n)
    }
}

pub(crate) fn channel<T: Recorded>(
    mesh: &Mesh,
) -> Result<Box<dyn Record>, Box<dyn std::error::Error>> {
    Ok(Box::new(Channel::<T> {
        sub: mesh.subscriber::<T>(qolo_msg::RECORDER_BUFFER, false)?,
        id: 0,
        seq: 0,
        last_seq: Vec::new(),
        unrecorded: 0,
        lost_total: 0,
    }))
}

/// A channel for every topic of the contract's recorded list (`qolo_msg::visit_recorded`).
pub(crate) fn channels(mesh: &Mesh) -> Result<Vec<Box<dyn Record>>, Box<dyn std::error::Error>> {
    struct Open<'a>(&'a Mesh, Vec<Box<dyn Record>>);
    impl RecordedVisitor for Open<'_> {
        type Error = Box<dyn std::error::Error>;
        fn visit<T: Recorded>(&mut self) -> Result<(), Self::Error> {
            self.1.push(channel::<T>(self.0)?);
            Ok(())
        }
    }
    let mut open = Open(mesh, Vec::new());
    visit_recorded(&mut open)?;
    Ok(open.1)
}
