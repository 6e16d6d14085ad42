//! A drive-level trace in the candump log format (`candump -l`), so that can-utils
//! (`log2asc`, `canplayer`, `cansniffer -r`) and other CAN tools read it:
//! `(1436509052.249713) can0 1FF11011#00640064`.

use crate::bus::{CanFrame, Received};
use std::fmt::Write as _;
use std::io::{self, Write};

const CAN_ERR_FLAG: u32 = 0x2000_0000;

/// Appends one candump log line for `rx` at `stamp_ns` (wall clock) on `interface`; the
/// seconds are zero-padded to 10 digits, as candump.c writes them (`"(%010lu.%06lu) "`).
pub fn format_line(out: &mut String, stamp_ns: u64, interface: &str, rx: &Received) {
    let _ = write!(
        out,
        "({:010}.{:06}) {} ",
        stamp_ns / 1_000_000_000,
        stamp_ns % 1_000_000_000 / 1_000,
        interface
    );
    let (id, extended, payload): (u32, bool, &[u8]) = match rx {
        Received::Frame(f) => (f.id, f.extended, f.payload()),
        Received::Error { class, data } => (class | CAN_ERR_FLAG, true, &data[..]),
    };
    if extended {
        let _ = write!(out, "{id:08X}#");
    } else {
        let _ = write!(out, "{id:03X}#");
    }
    for b in payload {
        let _ = write!(out, "{b:02X}");
    }
    out.push('\n');
}

/// Writes frames to a file, buffered; a write error stops the trace (never the wheels).
pub struct Candump<W: Write> {
    out: io::BufWriter<W>,
    line: String,
    interface: String,
    failed: Option<io::Error>,
    reported: bool,
}

impl<W: Write> Candump<W> {
    /// A trace into `out`, naming `interface` on every line.
    pub fn new(out: W, interface: &str) -> Candump<W> {
        Candump {
            out: io::BufWriter::with_capacity(64 * 1024, out),
            line: String::with_capacity(64),
            interface: interface.to_string(),
            failed: None,
            reported: false,
        }
    }

    /// Records a frame sent or received.
    pub fn record(&mut self, stamp_ns: u64, rx: &Received) {
        if self.failed.is_some() {
            return;
        }
        self.line.clear();
        format_line(&mut self.line, stamp_ns, &self.interface, rx);
        if let Err(e) = self.out.write_all(self.line.as_bytes()) {
            self.failed = Some(e);
        }
    }

    /// Records a frame we sent.
    pub fn sent(&mut self, stamp_ns: u64, f: &CanFrame) {
        self.record(stamp_ns, &Received::Frame(*f));
    }

    /// Flushes; returns the error that stopped the trace, once.
    pub fn flush(&mut self) -> Option<io::Error> {
        if self.failed.is_none() {
            self.failed = self.out.flush().err();
        }
        self.failed
            .as_ref()
            .filter(|_| !std::mem::replace(&mut self.reported, true))
            .map(|e| io::Error::new(e.kind(), e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{cia402, yamaha_jw};

    fn line(stamp_ns: u64, rx: &Received) -> String {
        let mut s = String::new();
        format_line(&mut s, stamp_ns, "can0", rx);
        s
    }

    #[test]
    fn lines_follow_candump_log_format() {
        let t = 1_436_509_052_249_713_000;
        assert_eq!(
            line(t, &Received::Frame(cia402::rpdo1(1, 0x0F, 794))),
            "(1436509052.249713) can0 201#0F001A030000\n"
        );
        assert_eq!(
            line(t, &Received::Frame(yamaha_jw::command(100, -1))),
            "(1436509052.249713) can0 1FF11011#FFFF0064\n"
        );
        assert_eq!(
            line(5_000, &Received::Frame(cia402::sync())),
            "(0000000000.000005) can0 080#\n"
        );
        assert_eq!(
            line(
                0,
                &Received::Error {
                    class: 0x40,
                    data: [0; 8]
                }
            ),
            "(0000000000.000000) can0 20000040#0000000000000000\n"
        );
    }

    #[test]
    fn a_trace_collects_lines_in_order() {
        let mut buf = Vec::new();
        {
            let mut d = Candump::new(&mut buf, "vcan0");
            d.sent(1_000_000_000, &cia402::sync());
            d.record(2_000_000_000, &Received::Frame(cia402::heartbeat(1, 5)));
            assert!(d.flush().is_none());
        }
        assert_eq!(
            String::from_utf8_lossy(&buf),
            "(0000000001.000000) vcan0 080#\n(0000000002.000000) vcan0 701#05\n"
        );
    }
}
