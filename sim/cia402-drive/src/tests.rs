//! The drive against CiA 301 and CiA 402, frame by frame. Expected frames are written out as
//! byte literals from the standards' layouts, never built with the master's codec.

use super::*;
use proptest::prelude::*;
use qolo_wheelbus::CanFrame;

const MS: u64 = 1_000_000;
/// The wheel bus cycle: 400 Hz.
const P: u64 = 2_500_000;

fn f(id: u32, data: &[u8]) -> CanFrame {
    CanFrame::new(id, data).unwrap()
}

/// An expedited download request built here from CiA 301: 0x2F / 0x2B / 0x23 by size.
fn dl(index: u16, sub: u8, value: u32, size: u8) -> [u8; 8] {
    let c = match size {
        1 => 0x2F,
        2 => 0x2B,
        _ => 0x23,
    };
    let i = index.to_le_bytes();
    let v = value.to_le_bytes();
    [c, i[0], i[1], sub, v[0], v[1], v[2], v[3]]
}

fn ul(index: u16, sub: u8) -> [u8; 8] {
    let i = index.to_le_bytes();
    [0x40, i[0], i[1], sub, 0, 0, 0, 0]
}

/// An abort response as CiA 301 lays it out.
fn abort(index: u16, sub: u8, code: u32) -> [u8; 8] {
    let i = index.to_le_bytes();
    let c = code.to_le_bytes();
    [0x80, i[0], i[1], sub, c[0], c[1], c[2], c[3]]
}

/// One drive (node 1) on a bench, booted at t = 1 s.
struct Bench {
    d: Drive,
    t: u64,
    /// Frames that came out with SDO responses (EMCY queued before, event TPDOs...).
    side: Vec<CanFrame>,
}

impl Bench {
    fn new() -> Bench {
        let mut b = Bench {
            d: Drive::new(1, WheelModel::QOLO),
            t: 1_000_000_000,
            side: Vec::new(),
        };
        let mut out = Vec::new();
        b.d.step(0.0, b.t, false, &mut out);
        assert_eq!(out, [f(0x701, &[0x00])], "boot-up");
        b
    }

    fn tx(&mut self, id: u32, data: &[u8]) -> Vec<CanFrame> {
        let mut out = Vec::new();
        self.d.on_frame(&f(id, data), self.t, &mut out);
        out
    }

    fn step(&mut self) -> Vec<CanFrame> {
        self.step_braked(false)
    }

    fn step_braked(&mut self, brake: bool) -> Vec<CanFrame> {
        self.t += P;
        let mut out = Vec::new();
        self.d.step(0.0025, self.t, brake, &mut out);
        out
    }

    fn run_ms(&mut self, ms: u64) -> Vec<CanFrame> {
        let mut out = Vec::new();
        for _ in 0..ms * MS / P {
            out.extend(self.step());
        }
        out
    }

    /// An SDO request: exactly one response, from 0x581 (other frames go to `side`).
    fn sdo(&mut self, req: [u8; 8]) -> [u8; 8] {
        let (resp, other): (Vec<_>, Vec<_>) = self
            .tx(0x601, &req)
            .into_iter()
            .partition(|f| f.id == 0x581);
        self.side.extend(other);
        assert_eq!(resp.len(), 1, "one response to {req:02X?}: {resp:02X?}");
        assert_eq!(resp[0].len, 8);
        resp[0].data
    }

    /// A download; 0 when acknowledged, else the abort code.
    fn write(&mut self, index: u16, sub: u8, value: u32, size: u8) -> u32 {
        let r = self.sdo(dl(index, sub, value, size));
        let i = index.to_le_bytes();
        if r[0] == 0x80 {
            assert_eq!(r[1..4], [i[0], i[1], sub]);
            u32::from_le_bytes([r[4], r[5], r[6], r[7]])
        } else {
            assert_eq!(r, [0x60, i[0], i[1], sub, 0, 0, 0, 0]);
            0
        }
    }

    fn ok(&mut self, index: u16, sub: u8, value: u32, size: u8) {
        assert_eq!(
            self.write(index, sub, value, size),
            0,
            "{index:#06x}:{sub} = {value:#x}"
        );
    }

    fn nmt(&mut self, cs: u8) -> Vec<CanFrame> {
        self.tx(0x000, &[cs, 0x01])
    }

    fn cw(&mut self, cw: u16) {
        self.ok(0x6040, 0, u32::from(cw), 2);
    }

    /// Mode, operational, then shutdown, switch on, enable operation on RPDO1 (the factory
    /// mapping: controlword only).
    fn enable(&mut self, mode: u8) {
        self.ok(0x6060, 0, u32::from(mode), 1);
        self.nmt(0x01);
        for c in [0x06u8, 0x07, 0x0F] {
            assert!(self.tx(0x201, &[c, 0x00]).is_empty());
        }
        assert_eq!(self.d.state(), PowerState::OperationEnabled);
    }

    /// Enabled in csv, at `mps` on the ground.
    fn cruise(&mut self, mps: f64) {
        self.enable(9);
        let units = WheelModel::QOLO.mps_to_units(mps).round() as i32;
        self.ok(0x60FF, 0, units as u32, 4);
        for _ in 0..200 {
            self.tx(0x201, &[0x0F, 0x00]);
            self.step();
        }
        assert!(
            (self.d.speed_mps() - mps).abs() < 0.01,
            "{}",
            self.d.speed_mps()
        );
    }
}

/// The EMCY frames among `out`.
fn emcys(out: &[CanFrame]) -> Vec<CanFrame> {
    out.iter().copied().filter(|f| f.id == 0x081).collect()
}

fn emcy(code: u16, register: u8) -> CanFrame {
    let c = code.to_le_bytes();
    f(0x081, &[c[0], c[1], register, 0, 0, 0, 0, 0])
}

// ------------------------------------------------------------------ boot, NMT, heartbeat

#[test]
fn deaf_until_boot_up_then_pre_operational_and_silent_by_default() {
    let mut d = Drive::new(1, WheelModel::QOLO);
    let mut out = Vec::new();
    d.on_frame(&f(0x601, &ul(0x1000, 0)), 0, &mut out);
    d.on_frame(&f(0x000, &[0x01, 0x00]), 0, &mut out);
    assert!(out.is_empty(), "nothing before boot-up");
    assert_eq!(d.state(), PowerState::NotReadyToSwitchOn);
    d.step(0.0025, 1_000, false, &mut out);
    assert_eq!(out, [f(0x701, &[0x00])]);
    assert_eq!((d.nmt(), d.state()), (0x7F, PowerState::SwitchOnDisabled));
    // 0x1017 = 0: no heartbeat at all
    out.clear();
    for k in 1..=4000u64 {
        d.step(0.0025, 1_000 + k * P, false, &mut out);
    }
    assert!(out.is_empty(), "{out:02X?}");
}

#[test]
fn heartbeat_at_the_producer_time_with_the_nmt_state_and_0x1017_zero_stops_it() {
    let mut b = Bench::new();
    // [0x2B, 0x17, 0x10, 0x00, 0x64, 0x00, 0, 0]: 100 ms
    assert_eq!(
        b.sdo([0x2B, 0x17, 0x10, 0x00, 0x64, 0x00, 0, 0]),
        [0x60, 0x17, 0x10, 0x00, 0, 0, 0, 0]
    );
    let beats = b.run_ms(1000);
    assert_eq!(beats, vec![f(0x701, &[0x7F]); 10]);
    b.nmt(0x01);
    assert!(b
        .run_ms(200)
        .iter()
        .filter(|f| f.id == 0x701)
        .all(|f| f.data[0] == 0x05));
    b.nmt(0x02);
    // heartbeats continue while stopped
    assert_eq!(b.run_ms(200), vec![f(0x701, &[0x04]); 2]);
    b.tx(0x000, &[0x80, 0x00]); // broadcast
    assert_eq!(b.d.nmt(), 0x7F);
    assert_eq!(
        b.sdo([0x2B, 0x17, 0x10, 0x00, 0x00, 0x00, 0, 0]),
        [0x60, 0x17, 0x10, 0x00, 0, 0, 0, 0]
    );
    assert!(b.run_ms(2000).is_empty(), "0x1017 = 0 stops the heartbeat");
}

#[test]
fn nmt_commands_to_other_nodes_or_of_the_wrong_length_do_nothing() {
    let mut b = Bench::new();
    b.tx(0x000, &[0x01, 0x02]);
    b.tx(0x000, &[0x01]);
    b.tx(0x000, &[0x01, 0x01, 0x00]);
    b.tx(0x000, &[0x55, 0x01]);
    assert_eq!(b.d.nmt(), 0x7F);
    b.tx(0x000, &[0x01, 0x00]);
    assert_eq!(b.d.nmt(), 0x05);
    b.tx(0x000, &[0x02, 0x01]);
    assert_eq!(b.d.nmt(), 0x04);
    b.tx(0x000, &[0x01, 0x01]);
    assert_eq!(b.d.nmt(), 0x05);
}

#[test]
fn reset_communication_restores_the_communication_area_and_boots() {
    let mut b = Bench::new();
    b.ok(0x1017, 0, 50, 2);
    b.ok(0x6060, 0, 9, 1);
    b.ok(0x1800, 1, 0x8000_0181, 4);
    b.ok(0x1A00, 0, 0, 1);
    b.ok(0x1A00, 1, 0x606C_0020, 4);
    b.ok(0x1016, 1, 0x007E_0032, 4);
    b.nmt(0x01);
    let out = b.nmt(0x82);
    assert_eq!(out, [f(0x701, &[0x00])]);
    assert_eq!(b.d.nmt(), 0x7F);
    for (index, sub, v) in [
        (0x1017, 0, 0),
        (0x1016, 1, 0),
        (0x1800, 1, 0x181),
        (0x1A00, 0, 1),
        (0x1A00, 1, 0x6041_0010),
        (0x1400, 1, 0x201),
        (0x1600, 1, 0x6040_0010),
    ] {
        assert_eq!(b.d.read(index, sub), Some(v), "{index:#06x}:{sub}");
    }
    // the device profile area is not communication: the mode stays
    assert_eq!(b.d.read(0x6060, 0), Some(9));
    // and the heartbeat producer is off again
    assert!(b.run_ms(500).is_empty());
}

#[test]
fn reset_node_restores_everything_and_the_power_state() {
    let mut b = Bench::new();
    b.enable(9);
    b.ok(0x6085, 0, 1234, 4);
    b.ok(0x1017, 0, 100, 2);
    assert_eq!(b.nmt(0x81), [f(0x701, &[0x00])]);
    assert_eq!(
        (b.d.nmt(), b.d.state()),
        (0x7F, PowerState::SwitchOnDisabled)
    );
    assert_eq!(b.d.read(0x6060, 0), Some(0));
    assert_eq!(b.d.read(0x6061, 0), Some(0));
    assert_eq!(b.d.read(0x6085, 0), Some(10_000));
    assert_eq!(b.d.read(0x6040, 0), Some(0));
    assert_eq!(b.d.read(0x1017, 0), Some(0));
    // a fresh controlword sequence is needed
    b.nmt(0x01);
    b.tx(0x201, &[0x0F, 0x00]);
    assert_eq!(b.d.state(), PowerState::SwitchOnDisabled);
}

// ------------------------------------------------------------------ object dictionary, SDO

#[test]
fn the_predefined_connection_set_and_cia402_mappings() {
    for node in [1u8, 2, 0x7F] {
        let d = Drive::new(node, WheelModel::QOLO);
        let n = u32::from(node);
        for (index, sub, v) in [
            (0x1400, 1, 0x200 + n),
            (0x1400, 2, 0xFF),
            (0x1600, 0, 1),
            (0x1600, 1, 0x6040_0010),
            (0x1401, 1, 0x300 + n),
            (0x1401, 2, 0xFF),
            (0x1601, 0, 2),
            (0x1601, 1, 0x6040_0010),
            (0x1601, 2, 0x6060_0008),
            (0x1402, 1, 0x8000_0400 + n),
            (0x1403, 1, 0x8000_0500 + n),
            (0x1602, 0, 0),
            (0x1800, 1, 0x180 + n),
            (0x1800, 2, 0xFF),
            (0x1A00, 0, 1),
            (0x1A00, 1, 0x6041_0010),
            (0x1801, 1, 0x280 + n),
            (0x1801, 2, 0xFF),
            (0x1A01, 0, 2),
            (0x1A01, 1, 0x6041_0010),
            (0x1A01, 2, 0x6061_0008),
            (0x1802, 1, 0x8000_0380 + n),
            (0x1803, 1, 0x8000_0480 + n),
            (0x1A03, 0, 0),
            (0x1400, 5, 0),
            (0x1800, 3, 0),
            (0x1800, 5, 0),
            (0x1014, 0, 0x80 + n),
            (0x1018, 4, n),
        ] {
            assert_eq!(
                d.read(index, sub),
                Some(v),
                "node {node} {index:#06x}:{sub}"
            );
        }
    }
}

#[test]
fn uploads_carry_the_object_size_and_value() {
    let mut b = Bench::new();
    for (req, resp) in [
        // device type: 0x00020192, a CiA 402 servo drive
        (
            ul(0x1000, 0),
            [0x43, 0x00, 0x10, 0x00, 0x92, 0x01, 0x02, 0x00],
        ),
        (ul(0x1001, 0), [0x4F, 0x01, 0x10, 0x00, 0x00, 0, 0, 0]),
        (ul(0x1005, 0), [0x43, 0x05, 0x10, 0x00, 0x80, 0, 0, 0]),
        (ul(0x1016, 0), [0x4F, 0x16, 0x10, 0x00, 0x01, 0, 0, 0]),
        (ul(0x1016, 1), [0x43, 0x16, 0x10, 0x01, 0, 0, 0, 0]),
        (ul(0x1017, 0), [0x4B, 0x17, 0x10, 0x00, 0, 0, 0, 0]),
        (ul(0x1018, 0), [0x4F, 0x18, 0x10, 0x00, 0x04, 0, 0, 0]),
        (ul(0x1400, 0), [0x4F, 0x00, 0x14, 0x00, 0x05, 0, 0, 0]),
        (ul(0x1400, 1), [0x43, 0x00, 0x14, 0x01, 0x01, 0x02, 0, 0]),
        (
            ul(0x1802, 1),
            [0x43, 0x02, 0x18, 0x01, 0x81, 0x03, 0x00, 0x80],
        ),
        (
            ul(0x1A01, 2),
            [0x43, 0x01, 0x1A, 0x02, 0x08, 0x00, 0x61, 0x60],
        ),
        (ul(0x603F, 0), [0x4B, 0x3F, 0x60, 0x00, 0, 0, 0, 0]),
        (ul(0x6007, 0), [0x4B, 0x07, 0x60, 0x00, 0x01, 0, 0, 0]),
        // switch on disabled, quick stop not active, remote, target reached
        (ul(0x6041, 0), [0x4B, 0x41, 0x60, 0x00, 0x60, 0x06, 0, 0]),
        (ul(0x605A, 0), [0x4B, 0x5A, 0x60, 0x00, 0x02, 0, 0, 0]),
        (ul(0x6060, 0), [0x4F, 0x60, 0x60, 0x00, 0x00, 0, 0, 0]),
        (ul(0x6061, 0), [0x4F, 0x61, 0x60, 0x00, 0x00, 0, 0, 0]),
        (ul(0x606C, 0), [0x43, 0x6C, 0x60, 0x00, 0, 0, 0, 0]),
        (ul(0x6080, 0), [0x43, 0x80, 0x60, 0x00, 0xB8, 0x0B, 0, 0]),
        (ul(0x60FF, 0), [0x43, 0xFF, 0x60, 0x00, 0, 0, 0, 0]),
        // supported drive modes: pv (bit 2) and csv (bit 8)
        (ul(0x6502, 0), [0x43, 0x02, 0x65, 0x00, 0x04, 0x01, 0, 0]),
    ] {
        assert_eq!(b.sdo(req), resp, "{req:02X?}");
    }
}

#[test]
fn downloads_are_acknowledged_and_read_back() {
    let mut b = Bench::new();
    assert_eq!(
        b.sdo([0x2F, 0x60, 0x60, 0x00, 0x09, 0, 0, 0]),
        [0x60, 0x60, 0x60, 0x00, 0, 0, 0, 0]
    );
    assert_eq!(
        b.sdo([0x40, 0x60, 0x60, 0x00, 0, 0, 0, 0]),
        [0x4F, 0x60, 0x60, 0x00, 0x09, 0, 0, 0]
    );
    assert_eq!(b.d.read(0x6061, 0), Some(9), "the display follows");
    // size not indicated (0x22): the object's size is taken
    assert_eq!(
        b.sdo([0x22, 0xFF, 0x60, 0x00, 0x10, 0x27, 0x00, 0x00]),
        [0x60, 0xFF, 0x60, 0x00, 0, 0, 0, 0]
    );
    assert_eq!(b.d.target_units(), 10_000);
    // target velocity is signed
    assert_eq!(
        b.sdo([0x23, 0xFF, 0x60, 0x00, 0x9C, 0xFF, 0xFF, 0xFF]),
        [0x60, 0xFF, 0x60, 0x00, 0, 0, 0, 0]
    );
    assert_eq!(b.d.target_units(), -100);
    assert_eq!(
        b.sdo(ul(0x60FF, 0)),
        [0x43, 0xFF, 0x60, 0x00, 0x9C, 0xFF, 0xFF, 0xFF]
    );
    // the password object takes anything and cannot be read
    assert_eq!(b.write(0x2000, 0, 0x1234_5678, 4), 0);
    // an unused bit of a 1-byte download is ignored (only the indicated bytes count)
    assert_eq!(
        b.sdo([0x2F, 0x60, 0x60, 0x00, 0x03, 0xAA, 0xBB, 0xCC]),
        [0x60, 0x60, 0x60, 0x00, 0, 0, 0, 0]
    );
    assert_eq!(b.d.read(0x6060, 0), Some(3));
}

#[test]
fn sdo_abort_codes_per_cia301() {
    let mut b = Bench::new();
    for (req, resp) in [
        // object does not exist
        (ul(0x1234, 0), abort(0x1234, 0, 0x0602_0000)),
        (dl(0x1234, 0, 1, 1), abort(0x1234, 0, 0x0602_0000)),
        // sub-index does not exist
        (ul(0x1018, 5), abort(0x1018, 5, 0x0609_0011)),
        (ul(0x1400, 3), abort(0x1400, 3, 0x0609_0011)),
        (dl(0x6040, 1, 0, 2), abort(0x6040, 1, 0x0609_0011)),
        // write to read-only and to const
        (dl(0x6041, 0, 0, 2), abort(0x6041, 0, 0x0601_0002)),
        (dl(0x606C, 0, 0, 4), abort(0x606C, 0, 0x0601_0002)),
        (dl(0x1018, 1, 0, 4), abort(0x1018, 1, 0x0601_0002)),
        (dl(0x1000, 0, 0, 4), abort(0x1000, 0, 0x0601_0002)),
        (dl(0x1400, 0, 5, 1), abort(0x1400, 0, 0x0601_0002)),
        (dl(0x6502, 0, 0, 4), abort(0x6502, 0, 0x0601_0002)),
        // read of write-only
        (ul(0x2000, 0), abort(0x2000, 0, 0x0601_0001)),
        // length indicated and not the object's
        (dl(0x1017, 0, 100, 4), abort(0x1017, 0, 0x0607_0010)),
        (dl(0x1017, 0, 100, 1), abort(0x1017, 0, 0x0607_0010)),
        (dl(0x6060, 0, 9, 2), abort(0x6060, 0, 0x0607_0010)),
        (dl(0x60FF, 0, 9, 2), abort(0x60FF, 0, 0x0607_0010)),
        (
            [0x27, 0xFF, 0x60, 0x00, 1, 2, 3, 0],
            abort(0x60FF, 0, 0x0607_0010),
        ),
        // value range
        (dl(0x6060, 0, 5, 1), abort(0x6060, 0, 0x0609_0030)),
        (dl(0x6060, 0, 0xFF, 1), abort(0x6060, 0, 0x0609_0030)),
        (dl(0x6060, 0, 1, 1), abort(0x6060, 0, 0x0609_0030)),
        (dl(0x6007, 0, 4, 2), abort(0x6007, 0, 0x0609_0030)),
        (dl(0x6007, 0, 0xFFFF, 2), abort(0x6007, 0, 0x0609_0030)),
        (dl(0x605A, 0, 9, 2), abort(0x605A, 0, 0x0609_0030)),
        (dl(0x1016, 1, 0x0080_0032, 4), abort(0x1016, 1, 0x0609_0030)),
        (dl(0x1016, 1, 0x0100_0032, 4), abort(0x1016, 1, 0x0609_0030)),
        (dl(0x1005, 0, 0x4000_0080, 4), abort(0x1005, 0, 0x0609_0030)),
        (dl(0x1400, 2, 241, 1), abort(0x1400, 2, 0x0609_0030)),
        (dl(0x1800, 2, 0xFC, 1), abort(0x1800, 2, 0x0609_0030)),
        (dl(0x1A02, 0, 9, 1), abort(0x1A02, 0, 0x0609_0030)),
        // a valid COB-ID must be an 11-bit id CiA 301 does not reserve
        (dl(0x1802, 1, 0x581, 4), abort(0x1802, 1, 0x0609_0030)),
        (dl(0x1802, 1, 0x2000_0381, 4), abort(0x1802, 1, 0x0609_0030)),
        (dl(0x1802, 1, 0x0000_0800, 4), abort(0x1802, 1, 0x0609_0030)),
        // command specifiers: download segment, segmented download, upload segment, block
        // upload, block download, and 0xE0
        (
            [0x00, 0x17, 0x10, 0x00, 0, 0, 0, 0],
            abort(0x1017, 0, 0x0504_0001),
        ),
        (
            [0x21, 0x17, 0x10, 0x00, 2, 0, 0, 0],
            abort(0x1017, 0, 0x0504_0001),
        ),
        (
            [0x60, 0x17, 0x10, 0x00, 0, 0, 0, 0],
            abort(0x1017, 0, 0x0504_0001),
        ),
        (
            [0xA0, 0x17, 0x10, 0x00, 0, 0, 0, 0],
            abort(0x1017, 0, 0x0504_0001),
        ),
        (
            [0xC0, 0x17, 0x10, 0x00, 0, 0, 0, 0],
            abort(0x1017, 0, 0x0504_0001),
        ),
        (
            [0xE0, 0x17, 0x10, 0x00, 0, 0, 0, 0],
            abort(0x1017, 0, 0x0504_0001),
        ),
        // golden: the bytes on the wire
        (
            [0x2F, 0x60, 0x60, 0x00, 0x05, 0, 0, 0],
            [0x80, 0x60, 0x60, 0x00, 0x30, 0x00, 0x09, 0x06],
        ),
    ] {
        assert_eq!(b.sdo(req), resp, "{req:02X?}");
    }
    // nothing refused was stored
    assert_eq!(b.d.read(0x6060, 0), Some(0));
    assert_eq!(b.d.read(0x1017, 0), Some(0));
    assert_eq!(b.d.read(0x1802, 1), Some(0x8000_0381));
}

#[test]
fn sdo_abort_codes_of_the_pdo_mapping_rules() {
    let mut b = Bench::new();
    // TPDO3 and RPDO3 are invalid with an empty mapping at delivery: entries may be written
    for (req, resp) in [
        // device type is not mappable
        (dl(0x1A02, 1, 0x1000_0020, 4), abort(0x1A02, 1, 0x0604_0041)),
        // the length in the entry is not the object's
        (dl(0x1A02, 1, 0x606C_0010, 4), abort(0x1A02, 1, 0x0604_0041)),
        // the statusword cannot be received, the target velocity is not read-only: RPDOs
        // map writable objects only
        (dl(0x1602, 1, 0x6041_0010, 4), abort(0x1602, 1, 0x0604_0041)),
        // no such object
        (dl(0x1A02, 1, 0x1234_0020, 4), abort(0x1A02, 1, 0x0602_0000)),
        (
            [0x23, 0x02, 0x1A, 0x01, 0x20, 0x00, 0x00, 0x10],
            [0x80, 0x02, 0x1A, 0x01, 0x41, 0x00, 0x04, 0x06],
        ),
    ] {
        assert_eq!(b.sdo(req), resp, "{req:02X?}");
    }
    // three 32-bit objects: 96 bits do not fit
    for sub in 1..=3 {
        b.ok(0x1A02, sub, 0x606C_0020, 4);
    }
    assert_eq!(
        b.sdo([0x2F, 0x02, 0x1A, 0x00, 0x03, 0, 0, 0]),
        [0x80, 0x02, 0x1A, 0x00, 0x42, 0x00, 0x04, 0x06]
    );
    // sub 0 over an entry never written
    assert_eq!(b.write(0x1A03, 0, 1, 1), 0x0604_0041);
    b.ok(0x1A02, 0, 2, 1);
    // a mapping may be changed only while the PDO does not exist, entries only while sub 0
    // is 0: 0x08000022
    for (req, resp) in [
        (dl(0x1A02, 1, 0x6041_0010, 4), abort(0x1A02, 1, 0x0800_0022)),
        (dl(0x1A00, 1, 0x606C_0020, 4), abort(0x1A00, 1, 0x0800_0022)),
        (dl(0x1A00, 0, 0, 1), abort(0x1A00, 0, 0x0800_0022)),
        (dl(0x1600, 0, 0, 1), abort(0x1600, 0, 0x0800_0022)),
        (dl(0x1600, 2, 0x60FF_0020, 4), abort(0x1600, 2, 0x0800_0022)),
        // a valid PDO's COB-ID does not change
        (dl(0x1400, 1, 0x202, 4), abort(0x1400, 1, 0x0800_0022)),
        (dl(0x1800, 1, 0x182, 4), abort(0x1800, 1, 0x0800_0022)),
        (dl(0x1014, 0, 0x82, 4), abort(0x1014, 0, 0x0800_0022)),
        // nor its inhibit time
        (dl(0x1800, 3, 10, 2), abort(0x1800, 3, 0x0800_0022)),
    ] {
        assert_eq!(b.sdo(req), resp, "{req:02X?}");
    }
    assert_eq!(b.d.read(0x1A00, 1), Some(0x6041_0010));
    assert_eq!(b.d.read(0x1400, 1), Some(0x201));
    // writing a valid PDO's COB-ID unchanged, or its transmission type, is allowed
    b.ok(0x1400, 1, 0x201, 4);
    b.ok(0x1800, 2, 1, 1);
}

#[test]
fn a_client_abort_is_never_answered_and_malformed_requests_are_ignored() {
    let mut b = Bench::new();
    for c in 0x80..=0x9Fu8 {
        assert!(b
            .tx(0x601, &[c, 0x17, 0x10, 0x00, 0x00, 0x00, 0x04, 0x05])
            .is_empty());
    }
    // 7 and 0 bytes
    assert!(b.tx(0x601, &[0x40, 0x00, 0x10, 0x00, 0, 0, 0]).is_empty());
    assert!(b.tx(0x601, &[]).is_empty());
    // a length field past 8
    let mut long = f(0x601, &ul(0x1000, 0));
    long.len = 9;
    let mut out = Vec::new();
    b.d.on_frame(&long, b.t, &mut out);
    // a 29-bit id
    let mut ext = f(0x601, &ul(0x1000, 0));
    ext.extended = true;
    b.d.on_frame(&ext, b.t, &mut out);
    assert!(out.is_empty());
    // another node's server
    assert!(b.tx(0x602, &ul(0x1000, 0)).is_empty());
    // no SDO while stopped; again once operational
    b.nmt(0x02);
    assert!(b.tx(0x601, &ul(0x1000, 0)).is_empty());
    b.nmt(0x01);
    assert_eq!(b.sdo(ul(0x1001, 0))[0], 0x4F);
}

#[test]
fn a_refused_object_aborts_downloads_with_value_range() {
    let mut b = Bench::new();
    b.d.refuse_download(0x6085, 0);
    assert_eq!(
        b.sdo(dl(0x6085, 0, 1000, 4)),
        [0x80, 0x85, 0x60, 0x00, 0x30, 0x00, 0x09, 0x06]
    );
    assert_eq!(b.d.read(0x6085, 0), Some(10_000));
    // reads still work, other objects too
    assert_eq!(b.sdo(ul(0x6085, 0))[0], 0x43);
    b.ok(0x6084, 0, 1000, 4);
}

// ------------------------------------------------------------------ PDOs

/// The configuration the motor master is to write: RPDO1 controlword + target velocity and
/// TPDO1 statusword + velocity actual, both on every SYNC; TPDO2 off.
fn configure_like_the_master(b: &mut Bench) {
    for (index, sub, v, size) in [
        (0x1400, 1, 0x8000_0201, 4),
        (0x1600, 0, 0, 1),
        (0x1600, 1, 0x6040_0010, 4),
        (0x1600, 2, 0x60FF_0020, 4),
        (0x1600, 0, 2, 1),
        (0x1400, 2, 1, 1),
        (0x1400, 1, 0x0000_0201, 4),
        (0x1800, 1, 0x8000_0181, 4),
        (0x1A00, 0, 0, 1),
        (0x1A00, 1, 0x6041_0010, 4),
        (0x1A00, 2, 0x606C_0020, 4),
        (0x1A00, 0, 2, 1),
        (0x1800, 2, 1, 1),
        (0x1800, 1, 0x0000_0181, 4),
        (0x1801, 1, 0x8000_0281, 4),
    ] {
        b.ok(index, sub, v, size);
    }
}

#[test]
fn remapping_in_the_cia301_order_works() {
    let mut b = Bench::new();
    configure_like_the_master(&mut b);
    b.ok(0x6060, 0, 9, 1);
    b.nmt(0x01);
    assert!(b.step().is_empty(), "no event-driven PDO is left");
    // RPDO1 is synchronous now: actuated at the SYNC after it, answered by TPDO1
    let mut last = Vec::new();
    for (cw, target) in [(0x06u16, 0i32), (0x07, 0), (0x0F, 397)] {
        let c = cw.to_le_bytes();
        let v = target.to_le_bytes();
        assert!(b
            .tx(0x201, &[c[0], c[1], v[0], v[1], v[2], v[3]])
            .is_empty());
        assert_eq!(b.d.target_units(), 0, "not before the SYNC");
        last = b.tx(0x080, &[]);
        b.step();
    }
    assert_eq!(b.d.state(), PowerState::OperationEnabled);
    assert_eq!(b.d.target_units(), 397);
    // statusword operation enabled, voltage, remote, csv following; velocity 0 so far
    assert_eq!(last, [f(0x181, &[0x37, 0x12, 0, 0, 0, 0])]);
    for _ in 0..400 {
        b.tx(0x201, &[0x0F, 0x00, 0x8D, 0x01, 0x00, 0x00]);
        last = b.tx(0x080, &[]);
        b.step();
    }
    // 397 units = 0x018D, target reached (bit 10)
    assert_eq!(last, [f(0x181, &[0x37, 0x16, 0x8D, 0x01, 0x00, 0x00])]);
    assert!((b.d.speed_mps() - 0.5).abs() < 0.001);
    // a 2-byte RPDO1 is the wrong length now: ignored, with EMCY 0x8210
    let out = b.tx(0x201, &[0x00, 0x00]);
    assert_eq!(out, [emcy(0x8210, 0x11)]);
    b.tx(0x080, &[]);
    assert_eq!(b.d.state(), PowerState::OperationEnabled);
}

#[test]
fn the_predefined_rpdo2_carries_controlword_and_mode() {
    let mut b = Bench::new();
    b.nmt(0x01);
    b.tx(0x301, &[0x06, 0x00, 0x09]);
    assert_eq!(b.d.state(), PowerState::ReadyToSwitchOn);
    assert_eq!((b.d.read(0x6060, 0), b.d.mode()), (Some(9), 9));
    // a mode out of range in a PDO is not taken
    b.tx(0x301, &[0x06, 0x00, 0x05]);
    assert_eq!(b.d.mode(), 9);
}

#[test]
fn tpdo_bytes_follow_the_mapping() {
    let mut b = Bench::new();
    // TPDO3: velocity actual, statusword, mode display; every 2nd SYNC
    for (index, sub, v, size) in [
        (0x1A02, 1, 0x606C_0020, 4),
        (0x1A02, 2, 0x6041_0010, 4),
        (0x1A02, 3, 0x6061_0008, 4),
        (0x1A02, 0, 3, 1),
        (0x1802, 2, 2, 1),
        (0x1802, 1, 0x0000_0381, 4),
    ] {
        b.ok(index, sub, v, size);
    }
    b.ok(0x6060, 0, 3, 1);
    b.nmt(0x01);
    b.step(); // TPDO1 and 2 go out once on entering operational
              // not yet: every 2nd SYNC
    assert!(b.tx(0x080, &[]).is_empty());
    b.d.set_speed_mps(-WheelModel::QOLO.units_to_mps(2.0));
    let out = b.tx(0x080, &[]);
    // -2 units; switch on disabled 0x0660 with pv's bit 12 "speed 0" (within the velocity
    // window, 20 units); mode 3
    assert_eq!(out, [f(0x381, &[0xFE, 0xFF, 0xFF, 0xFF, 0x60, 0x16, 0x03])]);
    assert!(b.tx(0x080, &[]).is_empty());
    assert_eq!(b.tx(0x080, &[]).len(), 1);
}

#[test]
fn event_driven_tpdos_on_change_on_the_event_timer_and_not_within_the_inhibit_time() {
    let mut b = Bench::new();
    b.nmt(0x01);
    // entering operational: both predefined TPDOs once
    assert_eq!(
        b.step(),
        [f(0x181, &[0x60, 0x06]), f(0x281, &[0x60, 0x06, 0x00])]
    );
    assert!(b.run_ms(500).is_empty(), "no change, no event timer");
    // a change: both again, at the next step
    b.tx(0x201, &[0x06, 0x00]);
    assert_eq!(
        b.step(),
        [f(0x181, &[0x21, 0x06]), f(0x281, &[0x21, 0x06, 0x00])]
    );
    // SYNC does not trigger event-driven TPDOs
    assert!(b.tx(0x080, &[]).is_empty());
    // event timer 100 ms on TPDO1 (may be written while valid)
    b.ok(0x1800, 5, 100, 2);
    let out = b.run_ms(1000);
    assert_eq!(
        out.iter().filter(|f| f.id == 0x181).count(),
        10,
        "{out:02X?}"
    );
    assert!(out.iter().all(|f| f.id == 0x181));
    // inhibit time 50 ms (500 x 100 us) on TPDO2: written while invalid
    b.ok(0x1801, 1, 0x8000_0281, 4);
    b.ok(0x1801, 3, 500, 2);
    b.ok(0x1801, 1, 0x0000_0281, 4);
    b.step();
    let mut sent = Vec::new();
    for k in 0..40u64 {
        // a change every 5 ms
        b.tx(0x201, &[if k % 2 == 0 { 0x07 } else { 0x06 }, 0x00]);
        let t = b.t;
        for _ in 0..2 {
            for f in b.step() {
                if f.id == 0x281 {
                    sent.push(t);
                }
            }
        }
    }
    assert!(sent.len() >= 3, "{sent:?}");
    for w in sent.windows(2) {
        assert!(w[1] - w[0] >= 50 * MS, "{sent:?}");
    }
}

#[test]
fn tpdo_type_0_goes_out_on_the_sync_after_a_change() {
    let mut b = Bench::new();
    b.ok(0x1800, 2, 0, 1);
    b.ok(0x1801, 1, 0x8000_0281, 4);
    b.nmt(0x01);
    assert!(b.step().is_empty());
    assert_eq!(b.tx(0x080, &[]), [f(0x181, &[0x60, 0x06])]);
    assert!(b.tx(0x080, &[]).is_empty());
    b.tx(0x201, &[0x06, 0x00]);
    assert!(b.step().is_empty());
    assert_eq!(b.tx(0x080, &[]), [f(0x181, &[0x21, 0x06])]);
    assert!(b.tx(0x080, &[]).is_empty());
}

#[test]
fn rpdos_only_when_operational_synchronous_ones_at_the_sync() {
    let mut b = Bench::new();
    // pre-operational: ignored
    b.tx(0x201, &[0x06, 0x00]);
    assert_eq!(b.d.state(), PowerState::SwitchOnDisabled);
    b.nmt(0x01);
    b.tx(0x201, &[0x06, 0x00]);
    assert_eq!(b.d.state(), PowerState::ReadyToSwitchOn, "0xFF: at once");
    b.ok(0x1400, 2, 1, 1);
    b.tx(0x201, &[0x07, 0x00]);
    assert_eq!(b.d.state(), PowerState::ReadyToSwitchOn);
    b.tx(0x080, &[]);
    assert_eq!(b.d.state(), PowerState::SwitchedOn, "type 1: at the SYNC");
    // the wrong length: ignored, EMCY once; the right one clears it
    assert_eq!(b.tx(0x201, &[0x0F]), [emcy(0x8210, 0x11)]);
    assert!(b.tx(0x201, &[0x0F]).is_empty(), "signalled already");
    assert!(
        b.tx(0x201, &[0x0F, 0x00, 0x00]).is_empty(),
        "signalled already"
    );
    b.tx(0x080, &[]);
    assert_eq!(b.d.state(), PowerState::SwitchedOn);
    assert_eq!(b.tx(0x201, &[0x07, 0x00]), [emcy(0x0000, 0x00)]);
    assert_eq!(b.tx(0x201, &[0x07, 0x00, 0x00]), [emcy(0x8220, 0x11)]);
    // stopped: ignored
    b.nmt(0x02);
    b.tx(0x201, &[0x06, 0x00]);
    b.tx(0x080, &[]);
    assert_eq!(b.d.state(), PowerState::SwitchedOn);
}

// ------------------------------------------------------------------ power state machine

/// A bench in `s` (quick stop option `qs`).
fn bench_in(s: PowerState, qs: u16) -> Bench {
    use PowerState as S;
    let mut b = Bench::new();
    b.ok(0x605A, 0, u32::from(qs), 2);
    let seq: &[u16] = match s {
        S::SwitchOnDisabled | S::Fault | S::NotReadyToSwitchOn => &[],
        S::ReadyToSwitchOn => &[0x06],
        S::SwitchedOn => &[0x06, 0x07],
        S::OperationEnabled | S::FaultReactionActive => &[0x06, 0x07, 0x0F],
        S::QuickStopActive => &[0x06, 0x07, 0x0F, 0x02],
    };
    for c in seq {
        b.cw(*c);
    }
    match s {
        S::Fault => {
            b.d.inject_fault();
            b.step();
        }
        S::FaultReactionActive => {
            b.d.set_speed_mps(1.0);
            b.d.inject_fault();
        }
        _ => {}
    }
    assert_eq!(b.d.state(), s, "setting up");
    b
}

#[test]
fn every_state_and_controlword_command_per_the_cia402_table() {
    use PowerState as S;
    const SH: u16 = 0x06;
    const SO: u16 = 0x07;
    const EN: u16 = 0x0F;
    const DV: u16 = 0x00;
    const QS: u16 = 0x02;
    const FR: u16 = 0x80;
    let table: [(S, u16, [S; 6]); 9] = [
        // state, 0x605A,  shutdown, switch on, enable op, disable voltage, quick stop, fault reset
        (
            S::SwitchOnDisabled,
            2,
            [
                S::ReadyToSwitchOn,
                S::SwitchOnDisabled,
                S::SwitchOnDisabled,
                S::SwitchOnDisabled,
                S::SwitchOnDisabled,
                S::SwitchOnDisabled,
            ],
        ),
        (
            S::ReadyToSwitchOn,
            2,
            [
                S::ReadyToSwitchOn,
                S::SwitchedOn,
                S::OperationEnabled,
                S::SwitchOnDisabled,
                S::SwitchOnDisabled,
                S::ReadyToSwitchOn,
            ],
        ),
        (
            S::SwitchedOn,
            2,
            [
                S::ReadyToSwitchOn,
                S::SwitchedOn,
                S::OperationEnabled,
                S::SwitchOnDisabled,
                S::SwitchOnDisabled,
                S::SwitchedOn,
            ],
        ),
        (
            S::OperationEnabled,
            2,
            [
                S::ReadyToSwitchOn,
                S::SwitchedOn,
                S::OperationEnabled,
                S::SwitchOnDisabled,
                S::QuickStopActive,
                S::OperationEnabled,
            ],
        ),
        (
            S::QuickStopActive,
            2,
            [
                S::QuickStopActive,
                S::QuickStopActive,
                S::QuickStopActive,
                S::SwitchOnDisabled,
                S::QuickStopActive,
                S::QuickStopActive,
            ],
        ),
        (
            S::QuickStopActive,
            6,
            [
                S::QuickStopActive,
                S::QuickStopActive,
                S::OperationEnabled,
                S::SwitchOnDisabled,
                S::QuickStopActive,
                S::QuickStopActive,
            ],
        ),
        (S::FaultReactionActive, 2, [S::FaultReactionActive; 6]),
        (
            S::Fault,
            2,
            [
                S::Fault,
                S::Fault,
                S::Fault,
                S::Fault,
                S::Fault,
                S::SwitchOnDisabled,
            ],
        ),
        (S::NotReadyToSwitchOn, 2, [S::NotReadyToSwitchOn; 6]),
    ];
    for (state, qs, next) in table {
        for (cw, want) in [SH, SO, EN, DV, QS, FR].into_iter().zip(next) {
            if state == S::NotReadyToSwitchOn {
                // initialising: deaf to the bus
                let mut d = Drive::new(1, WheelModel::QOLO);
                let mut out = Vec::new();
                let c = cw.to_le_bytes();
                d.on_frame(
                    &f(0x601, &[0x2B, 0x40, 0x60, 0, c[0], c[1], 0, 0]),
                    0,
                    &mut out,
                );
                assert!(out.is_empty());
                assert_eq!(d.state(), want);
                continue;
            }
            let mut b = bench_in(state, qs);
            b.cw(cw);
            assert_eq!(b.d.state(), want, "{state:?} (0x605A {qs}) + {cw:#06x}");
        }
    }
}

#[test]
fn every_numbered_transition_is_in_the_table() {
    use power::{transition, Command as C};
    use PowerState as S;
    let mut seen = std::collections::BTreeSet::new();
    for s in PowerState::ALL {
        for c in C::ALL {
            for qs in 0..=8 {
                if let Some((_, n)) = transition(s, c, qs) {
                    seen.insert(n);
                }
            }
        }
    }
    // 0, 1, 13, 14 are automatic and 15 is the reset edge: the drive's, tested below
    assert_eq!(
        seen.into_iter().collect::<Vec<_>>(),
        [2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 16]
    );
    assert_eq!(
        transition(S::QuickStopActive, C::EnableOperation, 5),
        Some((S::OperationEnabled, 16))
    );
    for qs in 0..=4 {
        assert_eq!(transition(S::QuickStopActive, C::EnableOperation, qs), None);
    }
}

#[test]
fn statusword_per_state() {
    use PowerState as S;
    for (s, sw) in [
        // state bits | bit 4 voltage enabled | bit 5 quick stop off | 9 remote | 10 reached
        (S::SwitchOnDisabled, 0x0660),
        (S::ReadyToSwitchOn, 0x0621),
        (S::SwitchedOn, 0x0633),
        (S::OperationEnabled, 0x0637),
        (S::QuickStopActive, 0x0617),
        // moving: target not reached
        (S::FaultReactionActive, 0x023F),
        (S::Fault, 0x0628),
    ] {
        let b = bench_in(s, 6);
        assert_eq!(b.d.statusword(), sw, "{s:?}: {:#06x}", b.d.statusword());
    }
}

#[test]
fn a_fault_clears_only_on_a_rising_reset_edge() {
    let mut b = bench_in(PowerState::OperationEnabled, 2);
    b.d.inject_fault();
    assert_eq!(emcys(&b.step()), [emcy(0x1000, 0x01)]);
    assert_eq!(b.d.state(), PowerState::Fault);
    assert_eq!(
        (b.d.read(0x603F, 0), b.d.read(0x1001, 0)),
        (Some(0x1000), Some(0x01))
    );
    b.cw(0x0F);
    assert_eq!(b.d.state(), PowerState::Fault);
    // bit 7 high without an edge: the last controlword had it already
    b.side.clear();
    b.cw(0x80);
    assert_eq!(b.d.state(), PowerState::SwitchOnDisabled);
    assert_eq!(b.side, [emcy(0x0000, 0x00)]);
    assert_eq!(
        (b.d.read(0x603F, 0), b.d.read(0x1001, 0)),
        (Some(0), Some(0))
    );
    // a second fault, and bit 7 held high through it: no edge, no reset
    b.cw(0x06);
    b.cw(0x86);
    b.d.inject_fault();
    b.step();
    b.cw(0x86);
    assert_eq!(b.d.state(), PowerState::Fault);
    b.cw(0x06);
    b.cw(0x86);
    assert_eq!(b.d.state(), PowerState::SwitchOnDisabled);
}

// ------------------------------------------------------------------ motion

#[test]
fn follows_the_target_with_the_acceleration_limit_and_first_order_response() {
    let mut b = Bench::new();
    b.ok(0x6083, 0, 794, 4); // about 1 m/s^2
    b.enable(3);
    b.ok(0x60FF, 0, 794, 4); // about 1 m/s
    b.run_ms(500);
    let v = b.d.speed_mps();
    assert!(v > 0.46 && v < 0.50, "{v}");
    b.run_ms(1000);
    assert!(
        (b.d.speed_mps() - 0.9998).abs() < 0.002,
        "{}",
        b.d.speed_mps()
    );
    assert_ne!(b.d.statusword() & 0x0400, 0, "target reached");
    // no limit: the first-order response alone (tau 20 ms)
    b.ok(0x6084, 0, 0, 4);
    b.ok(0x60FF, 0, 0, 4);
    b.run_ms(100);
    assert!(b.d.speed_mps().abs() < 0.01, "{}", b.d.speed_mps());
    // 0x607F limits the target: internal limit active
    b.ok(0x6083, 0, 0, 4);
    b.ok(0x607F, 0, 397, 4);
    b.ok(0x60FF, 0, (-2000i32) as u32, 4);
    b.run_ms(300);
    assert!(
        (b.d.speed_mps() + 0.4999).abs() < 0.002,
        "{}",
        b.d.speed_mps()
    );
    assert_ne!(b.d.statusword() & 0x0800, 0);
    // so does 0x6080
    b.ok(0x607F, 0, 3000, 4);
    b.ok(0x6080, 0, 238, 4);
    b.run_ms(300);
    assert!(
        (b.d.speed_mps() + 0.2997).abs() < 0.002,
        "{}",
        b.d.speed_mps()
    );
}

#[test]
fn an_unconfigured_drive_does_not_turn_its_wheel() {
    let mut b = Bench::new();
    b.enable(0);
    b.ok(0x60FF, 0, 794, 4);
    for _ in 0..400 {
        b.tx(0x201, &[0x0F, 0x00]);
        b.step();
    }
    assert_eq!(b.d.speed_mps(), 0.0);
}

#[test]
fn quick_stop_ramps_on_0x6085_then_switch_on_disabled() {
    let mut b = Bench::new();
    b.cruise(1.0);
    b.ok(0x6085, 0, 794, 4);
    b.cw(0x02);
    assert_eq!(b.d.state(), PowerState::QuickStopActive);
    b.run_ms(500);
    assert!((b.d.speed_mps() - 0.5).abs() < 0.01, "{}", b.d.speed_mps());
    assert_eq!(b.d.state(), PowerState::QuickStopActive);
    b.run_ms(510);
    assert_eq!(b.d.speed_mps(), 0.0);
    assert_eq!(
        b.d.state(),
        PowerState::SwitchOnDisabled,
        "option 2: transition 12"
    );
}

#[test]
fn quick_stop_option_6_holds_and_enable_operation_resumes() {
    let mut b = Bench::new();
    b.ok(0x605A, 0, 6, 2);
    b.cruise(0.5);
    b.cw(0x02);
    b.run_ms(1000);
    assert_eq!(
        (b.d.state(), b.d.speed_mps()),
        (PowerState::QuickStopActive, 0.0)
    );
    assert_eq!(b.d.statusword() & 0x6F, 0x07);
    b.cw(0x0F);
    assert_eq!(b.d.state(), PowerState::OperationEnabled, "transition 16");
    b.run_ms(300);
    assert!((b.d.speed_mps() - 0.5).abs() < 0.01);
}

#[test]
fn quick_stop_option_0_disables_the_drive_at_once() {
    let mut b = Bench::new();
    b.ok(0x605A, 0, 0, 2);
    b.cruise(1.0);
    b.cw(0x02);
    b.step();
    assert_eq!(b.d.state(), PowerState::SwitchOnDisabled);
    b.run_ms(1000);
    // coasting at 0.5 m/s^2
    assert!((b.d.speed_mps() - 0.5).abs() < 0.01, "{}", b.d.speed_mps());
}

#[test]
fn the_fault_reaction_ramps_on_the_quick_stop_deceleration() {
    let mut b = Bench::new();
    b.cruise(1.0);
    b.ok(0x6085, 0, 794, 4);
    b.d.inject_fault();
    assert_eq!(emcys(&b.step()), [emcy(0x1000, 0x01)]);
    b.run_ms(500);
    assert_eq!(b.d.state(), PowerState::FaultReactionActive);
    assert!((b.d.speed_mps() - 0.5).abs() < 0.01, "{}", b.d.speed_mps());
    b.run_ms(510);
    assert_eq!((b.d.state(), b.d.speed_mps()), (PowerState::Fault, 0.0));
}

#[test]
fn an_engaged_brake_holds_a_still_wheel_and_stops_a_rolling_one() {
    let mut b = Bench::new();
    b.enable(9);
    b.ok(0x60FF, 0, 794, 4);
    for _ in 0..200 {
        b.step_braked(true);
    }
    assert_eq!(b.d.speed_mps(), 0.0);
    for _ in 0..200 {
        b.step();
    }
    assert!(b.d.speed_mps() > 0.99);
    // the motor pushes on, the brake wins at 4 m/s^2
    for _ in 0..40 {
        b.step_braked(true);
    }
    assert!((b.d.speed_mps() - 0.6).abs() < 0.01, "{}", b.d.speed_mps());
    // a harder stop of the drive is not slowed by the brake
    b.d.set_brake_decel_mps2(0.1);
    b.ok(0x6085, 0, 7940, 4); // 10 m/s^2
    b.cw(0x02);
    for _ in 0..20 {
        b.step_braked(true);
    }
    assert!((b.d.speed_mps() - 0.1).abs() < 0.01, "{}", b.d.speed_mps());
}

// ------------------------------------------------------------------ lost master

#[test]
fn consumer_heartbeat_loss_is_emcy_0x8130_and_a_fault() {
    let mut b = Bench::new();
    // [0x23, 0x16, 0x10, 0x01, 0x32, 0x00, 0x7E, 0x00]: node 0x7E, 50 ms
    assert_eq!(
        b.sdo([0x23, 0x16, 0x10, 0x01, 0x32, 0x00, 0x7E, 0x00]),
        [0x60, 0x16, 0x10, 0x01, 0, 0, 0, 0]
    );
    b.cruise(0.3);
    let t0 = b.t;
    let mut out = Vec::new();
    while b.d.state() == PowerState::OperationEnabled {
        assert!(b.t - t0 < 300 * MS);
        if b.t - t0 <= 100 * MS && (b.t - t0).is_multiple_of(20 * MS) {
            b.tx(0x77E, &[0x05]);
        }
        b.tx(0x201, &[0x0F, 0x00]);
        out.extend(b.step());
    }
    let after = b.t - t0;
    assert!((150 * MS..=155 * MS).contains(&after), "{after}");
    assert_eq!(b.d.last_master_heartbeat_ns(), Some(t0 + 100 * MS));
    assert_eq!(emcys(&out), [emcy(0x8130, 0x11)]);
    assert!(b.d.timed_out());
    b.run_ms(500);
    assert_eq!((b.d.state(), b.d.speed_mps()), (PowerState::Fault, 0.0));
    assert_eq!(b.d.read(0x603F, 0), Some(0x8130));
    // the master is back: the heartbeat clears the communication error, the reset the fault
    assert!(emcys(&b.tx(0x77E, &[0x05])).is_empty(), "still faulted");
    b.cw(0x00);
    b.side.clear();
    b.cw(0x80);
    assert_eq!(emcys(&b.side), [emcy(0x0000, 0x00)]);
    assert!(!b.d.timed_out());
}

#[test]
fn no_heartbeat_ever_means_no_monitoring_yet() {
    let mut b = Bench::new();
    b.ok(0x1016, 1, 0x007E_0032, 4);
    b.cruise(0.3);
    assert!(emcys(&b.run_ms(1000)).is_empty());
    assert_eq!(b.d.state(), PowerState::OperationEnabled);
}

#[test]
fn the_abort_connection_option_code_chooses_the_reaction() {
    for (option, state) in [
        (0u16, PowerState::OperationEnabled),
        (2, PowerState::SwitchOnDisabled),
        (3, PowerState::QuickStopActive),
        (1, PowerState::FaultReactionActive),
    ] {
        let mut b = Bench::new();
        b.ok(0x6007, 0, u32::from(option), 2);
        b.ok(0x6085, 0, 794, 4);
        b.ok(0x1016, 1, 0x007E_0032, 4);
        b.cruise(0.5);
        b.tx(0x77E, &[0x05]);
        let out = b.run_ms(60);
        assert_eq!(emcys(&out), [emcy(0x8130, 0x11)], "option {option}");
        assert_eq!(b.d.state(), state, "option {option}");
        assert_eq!(b.d.timed_out(), option != 0);
        if option == 0 {
            // back: EMCY error reset
            assert_eq!(emcys(&b.tx(0x77E, &[0x05])), [emcy(0x0000, 0x00)]);
        }
    }
}

#[test]
fn the_rpdo_deadline_stops_the_drive_when_the_master_falls_silent() {
    let mut b = Bench::new();
    b.d.commission_rpdo_deadline_ms(50);
    assert_eq!(b.d.read(0x1400, 5), Some(50));
    b.cruise(1.0);
    for _ in 0..40 {
        b.tx(0x201, &[0x0F, 0x00]);
        b.step();
    }
    // the last RPDO1 came before the last step
    let silent_from = b.t - P;
    let mut out = Vec::new();
    while !b.d.timed_out() {
        out.extend(b.step());
        assert!(b.t - silent_from < 100 * MS);
    }
    let detected = b.t - silent_from;
    assert!(detected > 50 * MS && detected <= 50 * MS + P, "{detected}");
    assert_eq!(emcys(&out), [emcy(0x8250, 0x11)]);
    b.run_ms(500);
    assert_eq!((b.d.state(), b.d.speed_mps()), (PowerState::Fault, 0.0));
    // the commissioned deadline survives a reset node
    b.nmt(0x81);
    assert_eq!(b.d.read(0x1400, 5), Some(50));
}

#[test]
fn a_factory_drive_has_no_rpdo_deadline() {
    let mut b = Bench::new();
    b.cruise(1.0);
    assert!(emcys(&b.run_ms(2000)).is_empty());
    assert!((b.d.speed_mps() - 1.0).abs() < 0.01);
}

#[test]
fn nmt_stop_or_reset_communication_while_enabled_is_the_0x6007_reaction() {
    let mut b = Bench::new();
    b.cruise(0.5);
    b.nmt(0x02);
    assert_eq!(b.d.state(), PowerState::FaultReactionActive);
    assert!(b.run_ms(500).is_empty(), "no EMCY, no PDO while stopped");
    assert_eq!((b.d.state(), b.d.speed_mps()), (PowerState::Fault, 0.0));
    assert!(!b.d.timed_out());
    let mut b = Bench::new();
    b.cruise(0.5);
    assert_eq!(b.nmt(0x82), [f(0x701, &[0x00]), emcy(0x8100, 0x11)]);
    assert_eq!(b.d.state(), PowerState::FaultReactionActive);
    // pre-operational alone is no reaction
    let mut b = Bench::new();
    b.cruise(0.5);
    b.nmt(0x80);
    assert_eq!(b.d.state(), PowerState::OperationEnabled);
}

// ------------------------------------------------------------------ plant hooks

#[test]
fn a_reboot_keeps_the_wheel_rolling_and_forgets_the_configuration() {
    let mut b = Bench::new();
    b.d.commission_rpdo_deadline_ms(50);
    b.ok(0x1017, 0, 100, 2);
    b.cruise(1.0);
    b.d.reboot();
    assert_eq!(
        (b.d.state(), b.d.nmt()),
        (PowerState::NotReadyToSwitchOn, 0)
    );
    assert!(b.tx(0x601, &ul(0x1000, 0)).is_empty(), "deaf while booting");
    assert_eq!(b.step(), [f(0x701, &[0x00])]);
    assert_eq!(
        (b.d.state(), b.d.nmt()),
        (PowerState::SwitchOnDisabled, 0x7F)
    );
    assert!(b.d.speed_mps() > 0.99, "still rolling");
    assert_eq!(b.d.read(0x6060, 0), Some(0));
    assert_eq!(b.d.read(0x1017, 0), Some(0));
    assert_eq!(b.d.read(0x1400, 5), Some(50), "commissioned");
    b.run_ms(1000);
    assert!((b.d.speed_mps() - 0.5).abs() < 0.01, "coasting");
}

#[test]
fn commissioning_is_idempotent_and_range_checked() {
    let mut b = Bench::new();
    b.d.commission(0x6085, 0, 2382).unwrap();
    b.ok(0x6085, 0, 1191, 4);
    // the same stored value again does not overwrite what the master wrote
    b.d.commission(0x6085, 0, 2382).unwrap();
    assert_eq!(b.d.read(0x6085, 0), Some(1191));
    b.nmt(0x81);
    assert_eq!(b.d.read(0x6085, 0), Some(2382));
    assert_eq!(b.d.commission(0x6060, 0, 4), Err(0x0609_0030));
    assert_eq!(b.d.commission(0x1234, 0, 4), Err(0x0602_0000));
}

// ------------------------------------------------------------------ load: mass, torque, slope

/// Device 36 kg and the paper's mean user 68 kg.
const TOTAL_KG: f64 = 36.0 + 68.0;
const DEG6: f64 = 6.0 * std::f64::consts::PI / 180.0;

/// Torque limit / (radius * half the mass) [m/s^2].
fn a_max(total_kg: f64, torque_nm: f64) -> f64 {
    torque_nm / (WheelModel::QOLO.wheel_radius_m * total_kg / 2.0)
}

/// The rolling resistance's deceleration at `slope` [m/s^2].
fn a_roll(slope: f64) -> f64 {
    load::ROLLING_RESISTANCE * load::G_MPS2 * slope.cos()
}

/// `ms` of steps (brake released): the speed after each.
fn trace(b: &mut Bench, ms: u64) -> Vec<f64> {
    (0..ms * MS / P)
        .map(|_| {
            b.step();
            b.d.speed_mps()
        })
        .collect()
}

/// The largest change of speed between steps of `v` (from `v0`), per second.
fn peak_accel(v0: f64, v: &[f64]) -> f64 {
    let mut last = v0;
    let mut peak = 0.0f64;
    for &x in v {
        peak = peak.max((x - last).abs() / 0.0025);
        last = x;
    }
    peak
}

/// The first time [s] the speed is within 1 % of `target` in `v`.
fn reached_s(v: &[f64], target: f64) -> Option<f64> {
    v.iter()
        .position(|x| (x - target).abs() <= 0.01 * target.abs())
        .map(|i| (i + 1) as f64 * 0.0025)
}

/// From rest to 1 m/s in csv with the factory ramp (12.6 m/s^2) under `load`.
fn start_to_1mps(load: Load) -> (Vec<f64>, Vec<bool>) {
    let mut b = Bench::new();
    b.d.set_load(load);
    b.enable(9);
    b.ok(0x60FF, 0, 794, 4);
    let mut v = Vec::new();
    let mut limit = Vec::new();
    for _ in 0..600 {
        b.step();
        v.push(b.d.speed_mps());
        limit.push(b.d.statusword() & 0x0800 != 0);
    }
    (v, limit)
}

#[test]
fn a_load_accelerates_no_faster_than_the_torque_limit_gives() {
    let (free, free_limit) = start_to_1mps(Load::NONE);
    let (loaded, limit) = start_to_1mps(Load::half_of(TOTAL_KG, 40.0, 0.0));
    let cap = a_max(TOTAL_KG, 40.0);
    assert!((cap - 5.061).abs() < 1e-3, "{cap}");
    let peak = peak_accel(0.0, &loaded);
    // the motor at its limit less the rolling resistance (0.147 m/s^2)
    assert!(peak <= cap + 1e-9, "{peak}");
    assert!((peak - (cap - a_roll(0.0))).abs() < 0.01, "{peak}");
    let t_free = reached_s(&free, 1.0).unwrap();
    let t_loaded = reached_s(&loaded, 1.0).unwrap();
    eprintln!(
        "flat, 40 Nm, {TOTAL_KG} kg: peak {peak:.3} m/s^2 (cap {cap:.3}), 1 m/s within 1 % \
         after {t_loaded:.4} s, unloaded {t_free:.4} s (peak {:.2})",
        peak_accel(0.0, &free)
    );
    assert!(t_loaded > t_free + 0.05, "{t_loaded} {t_free}");
    assert!(t_loaded >= 0.99 / (cap - a_roll(0.0)), "{t_loaded}");
    // internal limit active while the torque limits, not once it cruises
    assert!(limit[10] && !free_limit[10]);
    assert!(
        !limit[599] && (loaded[599] - 1.0).abs() < 1e-3,
        "{}",
        loaded[599]
    );
}

#[test]
fn a_heavier_user_accelerates_less() {
    let (mean, _) = start_to_1mps(Load::half_of(TOTAL_KG, 40.0, 0.0));
    let (heavy, _) = start_to_1mps(Load::half_of(36.0 + 120.0, 40.0, 0.0));
    let (a_mean, a_heavy) = (peak_accel(0.0, &mean), peak_accel(0.0, &heavy));
    eprintln!("peak acceleration: 104 kg {a_mean:.3}, 156 kg {a_heavy:.3} m/s^2");
    assert!(a_heavy < a_mean * 0.7, "{a_heavy} {a_mean}");
    assert!((a_heavy - (a_max(156.0, 40.0) - a_roll(0.0))).abs() < 0.01);
    assert!(reached_s(&heavy, 1.0).unwrap() > reached_s(&mean, 1.0).unwrap());
}

#[test]
fn uphill_the_speed_holds_while_the_torque_suffices_and_drops_at_the_limit() {
    let mut b = Bench::new();
    b.cruise(1.0);
    // 6 deg uphill: gravity 1.025 and rolling 0.146 m/s^2 against 5.06 of the motor
    b.d.set_load(Load::half_of(TOTAL_KG, 40.0, DEG6));
    let v = trace(&mut b, 1000);
    assert!(v.iter().all(|x| (x - 1.0).abs() < 1e-3), "{:?}", v.last());
    assert_eq!(b.d.statusword() & 0x0800, 0);
    assert!(!b.d.torque_limited());
    // 5 Nm: 0.63 m/s^2, not enough
    b.d.set_load(Load::half_of(TOTAL_KG, 5.0, DEG6));
    let v = trace(&mut b, 1000);
    let lost = 1.0 - v[399];
    let expected = load::G_MPS2 * DEG6.sin() + a_roll(DEG6) - a_max(TOTAL_KG, 5.0);
    eprintln!("6 deg uphill, 5 Nm: loses {lost:.3} m/s in 1 s (expected {expected:.3})");
    assert!((lost - expected).abs() < 0.01, "{lost} {expected}");
    assert_ne!(b.d.statusword() & 0x0800, 0, "internal limit active");
    assert!(b.d.torque_limited());
    assert_eq!(b.d.state(), PowerState::OperationEnabled);
    // and then it rolls back
    b.run_ms(2000);
    assert!(b.d.speed_mps() < 0.0, "{}", b.d.speed_mps());
}

#[test]
fn a_powered_wheel_holds_still_on_a_slope_and_a_disabled_one_rolls_downhill() {
    let l = Load::half_of(TOTAL_KG, 40.0, DEG6);
    // enabled, target 0: the motor holds against the slope
    let mut b = Bench::new();
    b.d.set_load(l);
    b.enable(9);
    b.run_ms(1000);
    assert_eq!(b.d.speed_mps(), 0.0);
    // disabled (SWITCH ON DISABLED), unbraked: gravity beats the wheel's own friction
    let mut b = Bench::new();
    b.d.set_load(l);
    let v = trace(&mut b, 1000);
    let expected = -(load::G_MPS2 * DEG6.sin() - b.d.params().coast_decel_mps2);
    eprintln!(
        "6 deg, disabled: {:.3} m/s after 1 s (expected {expected:.3})",
        v[399]
    );
    assert!((v[399] - expected).abs() < 1e-3, "{}", v[399]);
    assert!(v.windows(2).all(|w| w[1] <= w[0]), "downhill and faster");
    // 2 deg is within the wheel's friction (0.34 < 0.5 m/s^2): it stays
    let mut b = Bench::new();
    b.d.set_load(Load::half_of(TOTAL_KG, 40.0, 2f64.to_radians()));
    b.run_ms(1000);
    assert_eq!(b.d.speed_mps(), 0.0);
}

#[test]
fn the_brake_holds_on_a_slope_within_its_deceleration_and_slides_beyond() {
    let mut b = Bench::new();
    b.d.set_load(Load::half_of(TOTAL_KG, 40.0, DEG6));
    for _ in 0..400 {
        b.step_braked(true);
    }
    assert_eq!(b.d.speed_mps(), 0.0);
    // rolling downhill, the brake stops it
    b.d.set_speed_mps(-0.5);
    for _ in 0..100 {
        b.step_braked(true);
    }
    assert_eq!(b.d.speed_mps(), 0.0);
    // enabled and braked, the motor pushing uphill: still
    b.enable(9);
    b.ok(0x60FF, 0, 794, 4);
    for _ in 0..200 {
        b.step_braked(true);
    }
    assert_eq!(b.d.speed_mps(), 0.0);
    // 30 deg (4.9 m/s^2) is beyond a 4 m/s^2 brake: it slides slowly, the motor disabled
    let mut b = Bench::new();
    b.d.set_load(Load::half_of(TOTAL_KG, 40.0, 30f64.to_radians()));
    for _ in 0..400 {
        b.step_braked(true);
    }
    let expected = -(load::G_MPS2 * 0.5 - 4.0);
    assert!(
        (b.d.speed_mps() - expected).abs() < 1e-3,
        "{}",
        b.d.speed_mps()
    );
}

#[test]
fn a_quick_stop_with_a_load_decelerates_no_faster_than_the_torque_allows() {
    let l = Load::half_of(TOTAL_KG, 40.0, 0.0);
    let cap = a_max(TOTAL_KG, 40.0);
    // the ramp asks for 10 m/s^2; the motor gives 5.06 and the rolling resistance helps
    let mut b = Bench::new();
    b.cruise(1.0);
    b.d.set_load(l);
    b.ok(0x6085, 0, 7940, 4);
    b.cw(0x02);
    let v0 = b.d.speed_mps();
    let v = trace(&mut b, 500);
    let peak = peak_accel(v0, &v);
    let t_stop = v
        .iter()
        .position(|x| *x == 0.0)
        .map(|i| (i + 1) as f64 * 0.0025);
    eprintln!(
        "quick stop at 10 m/s^2 asked, loaded: peak {peak:.3} m/s^2, stopped after {t_stop:?} s"
    );
    assert!(peak <= cap + a_roll(0.0) + 1e-9, "{peak}");
    assert!((peak - (cap + a_roll(0.0))).abs() < 0.01, "{peak}");
    assert!(t_stop.unwrap() > 0.18, "{t_stop:?}");
    assert_eq!(b.d.state(), PowerState::SwitchOnDisabled);
    // on its current limit (0x605A 3): the torque per mass, not the plant's parameter
    let mut b = Bench::new();
    b.d.set_load(l);
    assert!((b.d.current_limit_decel_mps2() - cap).abs() < 1e-12);
    b.ok(0x605A, 0, 3, 2);
    b.cruise(1.0);
    b.cw(0x02);
    let v0 = b.d.speed_mps();
    let v = trace(&mut b, 500);
    assert!(
        (peak_accel(v0, &v) - cap).abs() < 1e-6,
        "{}",
        peak_accel(v0, &v)
    );
    // downhill 6 deg the same stop is gravity's 1.025 m/s^2 slower
    let mut b = Bench::new();
    b.ok(0x605A, 0, 3, 2);
    b.cruise(1.0);
    b.d.set_load(Load::half_of(TOTAL_KG, 40.0, -DEG6));
    b.cw(0x02);
    let v0 = b.d.speed_mps();
    let mut v = trace(&mut b, 50);
    assert_ne!(b.d.statusword() & 0x0800, 0, "at the limit while stopping");
    v.extend(trace(&mut b, 450));
    let down = peak_accel(v0, &v);
    let expected = cap + a_roll(DEG6) - load::G_MPS2 * DEG6.sin();
    let t_stop = v
        .iter()
        .position(|x| *x == 0.0)
        .map(|i| (i + 1) as f64 * 0.0025);
    eprintln!(
        "current-limit stop 6 deg downhill: {down:.3} m/s^2 (flat {cap:.3}), stopped after \
         {t_stop:?} s"
    );
    assert!((down - expected).abs() < 1e-6, "{down} {expected}");
    // stopped, the drive disables (option 3): unbraked, the wheel rolls downhill again
    assert_eq!(b.d.state(), PowerState::SwitchOnDisabled);
    assert!(b.d.speed_mps() > 0.0);
    // the fault reaction on the current limit likewise
    let mut b = Bench::new();
    b.ok(0x605E, 0, 3, 2);
    b.cruise(1.0);
    b.d.set_load(l);
    b.d.inject_fault();
    let v0 = b.d.speed_mps();
    let v = trace(&mut b, 500);
    assert!((peak_accel(v0, &v) - cap).abs() < 1e-6);
    assert_eq!((b.d.state(), b.d.speed_mps()), (PowerState::Fault, 0.0));
    // without a load the parameter stays
    assert_eq!(
        Bench::new().d.current_limit_decel_mps2(),
        Params::default().current_limit_decel_mps2
    );
}

#[test]
fn a_load_out_of_range_is_no_load_or_level_ground() {
    let (free, _) = start_to_1mps(Load::NONE);
    for l in [
        Load::half_of(f64::NAN, 40.0, DEG6),
        Load::half_of(-104.0, 40.0, DEG6),
        Load::half_of(f64::INFINITY, 40.0, DEG6),
        Load::half_of(0.0, 40.0, DEG6),
        // a torque limit that is none: the massless wheel's speeds
        Load::half_of(TOTAL_KG, f64::NAN, 0.0),
        Load::half_of(TOTAL_KG, -40.0, 0.0),
        Load {
            rolling_resistance: 0.0,
            ..Load::half_of(TOTAL_KG, f64::INFINITY, 0.0)
        },
    ] {
        assert_eq!(start_to_1mps(l).0, free, "{l:?}");
    }
    let (flat, _) = start_to_1mps(Load::half_of(TOTAL_KG, 40.0, 0.0));
    assert_eq!(
        start_to_1mps(Load::half_of(TOTAL_KG, 40.0, f64::NAN)).0,
        flat
    );
    let (nan_rr, _) = start_to_1mps(Load {
        rolling_resistance: f64::NAN,
        ..Load::half_of(TOTAL_KG, 40.0, 0.0)
    });
    assert!(nan_rr.iter().all(|v| v.is_finite()));
    // beyond vertical is vertical: it falls, but finitely
    let mut b = Bench::new();
    b.d.set_load(Load::half_of(TOTAL_KG, 40.0, 1e300));
    let v = trace(&mut b, 100);
    assert!(v.iter().all(|x| x.is_finite()) && v[39] < -0.9, "{}", v[39]);
}

// ------------------------------------------------------------------ properties

#[derive(Debug, Clone)]
enum Event {
    Frame(CanFrame),
    Step {
        dt_s: f64,
        advance_ns: u64,
        brake: bool,
    },
}

fn any_frame() -> impl Strategy<Value = CanFrame> {
    (0u32..0x800, 0u8..=12, any::<bool>(), any::<[u8; 8]>()).prop_map(
        |(id, len, extended, data)| CanFrame {
            id,
            extended,
            len,
            data,
        },
    )
}

/// Frames a master would send, with some of their fields random.
fn bus_frame() -> impl Strategy<Value = CanFrame> {
    let indices = prop::sample::select(vec![
        0x1000u16, 0x1005, 0x1014, 0x1016, 0x1017, 0x1400, 0x1401, 0x1402, 0x1600, 0x1601, 0x1602,
        0x1800, 0x1801, 0x1802, 0x1A00, 0x1A01, 0x1A02, 0x2000, 0x6007, 0x6040, 0x605A, 0x605E,
        0x6060, 0x607F, 0x6083, 0x6084, 0x6085, 0x60FF,
    ]);
    let commands = prop::sample::select(vec![
        0x22u8, 0x23, 0x27, 0x2B, 0x2F, 0x40, 0x80, 0x00, 0x21, 0x60, 0xA0, 0xC0,
    ]);
    let values = prop_oneof![
        any::<u32>(),
        prop::sample::select(vec![
            0u32,
            1,
            2,
            3,
            6,
            7,
            9,
            0x80,
            0xFF,
            0x201,
            0x181,
            0x8000_0201,
            0x8000_0181,
            0x6040_0010,
            0x60FF_0020,
            0x6041_0010,
            0x606C_0020,
            0x007E_0032,
        ]),
    ];
    prop_oneof![
        (commands, indices, 0u8..=8, values).prop_map(|(c, i, s, v)| {
            let i = i.to_le_bytes();
            let v = v.to_le_bytes();
            f(0x601, &[c, i[0], i[1], s, v[0], v[1], v[2], v[3]])
        }),
        (
            prop::sample::select(vec![0x01u8, 0x02, 0x80, 0x81, 0x82, 0x00]),
            0u8..3
        )
            .prop_map(|(cs, n)| f(0x000, &[cs, n])),
        Just(f(0x080, &[])),
        (
            prop::sample::select(vec![0x201u32, 0x301, 0x401]),
            prop::collection::vec(any::<u8>(), 0..=8)
        )
            .prop_map(|(id, d)| f(id, &d)),
        any::<u8>().prop_map(|s| f(0x77E, &[s])),
    ]
}

fn events() -> impl Strategy<Value = Vec<Event>> {
    let step = (
        prop::sample::select(vec![0.0, 0.0025, 0.01, 0.5, -1.0, f64::NAN, f64::INFINITY]),
        prop::sample::select(vec![0u64, P, 10 * MS, 200 * MS, 5_000 * MS]),
        any::<bool>(),
    )
        .prop_map(|(dt_s, advance_ns, brake)| Event::Step {
            dt_s,
            advance_ns,
            brake,
        });
    prop::collection::vec(
        prop_oneof![
            1 => any_frame().prop_map(Event::Frame),
            4 => bus_frame().prop_map(Event::Frame),
            3 => step,
        ],
        0..300,
    )
}

/// Runs `events`; checks what every output frame must be. Returns whether the drive was
/// ever in OPERATION ENABLED, and whether the wheel ever moved.
fn run(events: &[Event], filter: impl Fn(CanFrame) -> CanFrame) -> (bool, bool) {
    let mut d = Drive::new(1, WheelModel::QOLO);
    let mut t = 0u64;
    let mut out = Vec::new();
    let (mut enabled, mut moved) = (false, false);
    for e in events {
        out.clear();
        match e {
            Event::Frame(fr) => {
                let fr = filter(*fr);
                d.on_frame(&fr, t, &mut out);
                let client_abort =
                    fr.id == 0x601 && fr.len == 8 && !fr.extended && fr.data[0] >> 5 == 4;
                if client_abort {
                    assert!(out.iter().all(|o| o.id != 0x581), "answered a client abort");
                }
            }
            Event::Step {
                dt_s,
                advance_ns,
                brake,
            } => {
                t += advance_ns;
                d.step(*dt_s, t, *brake, &mut out);
            }
        }
        for o in &out {
            assert!(!o.extended && o.id <= 0x7FF && o.len <= 8, "{o:?}");
            if o.id == 0x581 {
                assert_eq!(o.len, 8);
            }
        }
        assert!(d.speed_mps().is_finite());
        enabled |= d.state() == PowerState::OperationEnabled;
        moved |= d.speed_mps() != 0.0;
    }
    (enabled, moved)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 400, ..ProptestConfig::default() })]

    #[test]
    fn no_frame_sequence_panics(ev in events()) {
        run(&ev, |f| f);
    }

    /// Every way to OPERATION ENABLED takes a controlword whose low byte is "enable
    /// operation" (0xxx 1111): with no such byte anywhere on the bus, the wheel stays still.
    #[test]
    fn no_frame_sequence_without_enable_operation_moves_the_wheel(ev in events()) {
        let (enabled, moved) = run(&ev, |mut f| {
            for b in f.data.iter_mut() {
                if *b & 0x8F == 0x0F {
                    *b &= !0x01;
                }
            }
            f
        });
        prop_assert!(!enabled);
        prop_assert!(!moved);
    }
}

#[test]
fn the_enable_sequence_does_move_the_wheel() {
    // the property above is not empty: the same path with the enable byte moves it
    let ev: Vec<Event> = [
        f(0x601, &dl(0x6060, 0, 9, 1)),
        f(0x601, &dl(0x60FF, 0, 100, 4)),
        f(0x000, &[0x01, 0x01]),
        f(0x201, &[0x06, 0x00]),
        f(0x201, &[0x07, 0x00]),
        f(0x201, &[0x0F, 0x00]),
    ]
    .into_iter()
    .map(Event::Frame)
    .chain([Event::Step {
        dt_s: 0.0025,
        advance_ns: P,
        brake: false,
    }])
    .collect();
    let mut with_boot = vec![Event::Step {
        dt_s: 0.0,
        advance_ns: 0,
        brake: false,
    }];
    with_boot.extend(ev);
    assert_eq!(run(&with_boot, |f| f), (true, true));
}
