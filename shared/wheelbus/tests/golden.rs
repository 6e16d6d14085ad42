//! Golden vectors for the wheel bus codecs, copied from the standards' own tables, not from
//! this crate's code: CiA 301 (CANopen application layer, v4.2), CiA 402-2 / IEC 61800-7-201
//! (drive profile), linux/include/uapi/linux/can/error.h, can-utils candump.c / lib.c, and
//! the Yamaha JW layout of the original Qolo (shared/reference/qolo-lasa-2019.md).
//!
//! Every literal below is written the way the source spells it; where the source gives a bit
//! pattern, the pattern string itself is copied and parsed here.

use qolo_wheelbus::bus::{CanFrame, Received};
use qolo_wheelbus::cia402::{self, cw, nmt_state, object, pdo, sdo, Message, State402};
use qolo_wheelbus::errframe::{self, BusLevel, ErrorReport};
use qolo_wheelbus::{candump, yamaha_jw};

/// Mask and value of a bit pattern as the standards print them, most significant bit first,
/// `0`/`1` fixed, `x` don't care, spaces ignored ("xxxx xxxx x01x 0111").
fn pattern(p: &str) -> (u16, u16) {
    let bits: Vec<char> = p.chars().filter(|c| !c.is_whitespace()).collect();
    assert!(bits.len() <= 16, "pattern {p:?} is wider than 16 bits");
    let (mut mask, mut value) = (0u16, 0u16);
    for (i, c) in bits.iter().rev().enumerate() {
        match c {
            '0' => mask |= 1 << i,
            '1' => {
                mask |= 1 << i;
                value |= 1 << i;
            }
            'x' => {}
            _ => panic!("pattern {p:?}: {c:?} is not 0, 1 or x"),
        }
    }
    (mask, value)
}

fn frame(id: u32, data: &[u8]) -> CanFrame {
    CanFrame::new(id, data).expect("a valid standard frame")
}

// ---------------------------------------------------------------------------------------------
// CiA 402-2 (IEC 61800-7-201), object 6041h Statusword: the table "State coding" of the power
// drive system state machine (bits 0 ready to switch on, 1 switched on, 2 operation enabled,
// 3 fault, 5 quick stop, 6 switch on disabled; the other bits do not code the state).
// ---------------------------------------------------------------------------------------------

const STATUSWORD_TABLE: [(&str, State402); 8] = [
    ("xxxx xxxx x0xx 0000", State402::NotReady),
    ("xxxx xxxx x1xx 0000", State402::SwitchOnDisabled),
    ("xxxx xxxx x01x 0001", State402::ReadyToSwitchOn),
    ("xxxx xxxx x01x 0011", State402::SwitchedOn),
    ("xxxx xxxx x01x 0111", State402::OperationEnabled),
    ("xxxx xxxx x00x 0111", State402::QuickStopActive),
    ("xxxx xxxx x0xx 1111", State402::FaultReactionActive),
    ("xxxx xxxx x0xx 1000", State402::Fault),
];

/// The state the CiA 402 table gives a statusword, or `None` for a bit combination the table
/// does not list.
fn table_state(sw: u16) -> Option<State402> {
    let mut found = None;
    for (p, s) in STATUSWORD_TABLE {
        let (mask, value) = pattern(p);
        if sw & mask == value {
            assert!(found.is_none(), "{sw:#06x} matches two rows of the table");
            found = Some(s);
        }
    }
    found
}

#[test]
fn cia402_statusword_patterns_are_the_tables_masks() {
    // the masks, as the table's x positions give them
    assert_eq!(pattern("xxxx xxxx x0xx 0000"), (0x004F, 0x0000));
    assert_eq!(pattern("xxxx xxxx x1xx 0000"), (0x004F, 0x0040));
    assert_eq!(pattern("xxxx xxxx x01x 0001"), (0x006F, 0x0021));
    assert_eq!(pattern("xxxx xxxx x01x 0011"), (0x006F, 0x0023));
    assert_eq!(pattern("xxxx xxxx x01x 0111"), (0x006F, 0x0027));
    assert_eq!(pattern("xxxx xxxx x00x 0111"), (0x006F, 0x0007));
    assert_eq!(pattern("xxxx xxxx x0xx 1111"), (0x004F, 0x000F));
    assert_eq!(pattern("xxxx xxxx x0xx 1000"), (0x004F, 0x0008));
}

#[test]
fn cia402_statusword_decode_agrees_with_the_table_on_all_65536_words() {
    let mut undefined = 0u32;
    for sw in 0..=u16::MAX {
        let decoded = State402::from_statusword(sw);
        match table_state(sw) {
            Some(s) => assert_eq!(decoded, s, "statusword {sw:#06x} ({sw:016b})"),
            None => {
                // Bit combinations the table does not list (e.g. x1xx 0001, x00x 0011): the
                // crate reports them as "not ready to switch on", never as a state that
                // drives or that needs a fault reset.
                undefined += 1;
                assert_eq!(
                    decoded,
                    State402::NotReady,
                    "undefined statusword {sw:#06x}"
                );
            }
        }
    }
    // Six bits code the state (0, 1, 2, 3, 5, 6): of their 64 values the table names
    // 2 + 2 + 1 + 1 + 1 + 1 + 2 + 2 = 12 and leaves 52, each swept over the 2^10 other bits.
    assert_eq!(undefined, 52 * 1024);
}

#[test]
fn cia402_each_state_reports_a_statusword_of_its_own_row() {
    for (p, s) in STATUSWORD_TABLE {
        let (mask, value) = pattern(p);
        assert_eq!(s.statusword() & mask, value, "{s:?} against {p}");
        assert_eq!(table_state(s.statusword()), Some(s));
    }
    // typical words of real drives: 0x0250 switch on disabled (remote, voltage), 0x0231 ready,
    // 0x0233 switched on, 0x0237 / 0x1637 operation enabled, 0x0217 quick stop active,
    // 0x0218 / 0x0208 fault
    for (sw, s) in [
        (0x0250, State402::SwitchOnDisabled),
        (0x0231, State402::ReadyToSwitchOn),
        (0x0233, State402::SwitchedOn),
        (0x0237, State402::OperationEnabled),
        (0x1637, State402::OperationEnabled),
        (0x0217, State402::QuickStopActive),
        (0x021F, State402::FaultReactionActive),
        (0x0218, State402::Fault),
        (0x0208, State402::Fault),
    ] {
        assert_eq!(State402::from_statusword(sw), s, "{sw:#06x}");
    }
}

// ---------------------------------------------------------------------------------------------
// CiA 402-2, object 6040h Controlword: the table "Command coding" over bits 7 (fault reset),
// 3 (enable operation), 2 (quick stop, active low), 1 (enable voltage), 0 (switch on).
// ---------------------------------------------------------------------------------------------

/// Bits 7, 3, 2, 1, 0 of the controlword, as the command table lists them.
fn command_bits(p: &str) -> (u16, u16) {
    let b: Vec<char> = p.chars().filter(|c| !c.is_whitespace()).collect();
    assert_eq!(b.len(), 5);
    // bit 7 then bits 3..0: padded to a 16-bit pattern with x at 15..8 and 6..4
    let full = format!("xxxx xxxx {}xxx {}{}{}{}", b[0], b[1], b[2], b[3], b[4]);
    pattern(&full)
}

#[test]
fn cia402_controlword_constants_match_the_command_table() {
    //         command            bit 7 3 2 1 0       constant
    let table = [
        ("Shutdown", "0 x 1 1 0", cw::SHUTDOWN),
        ("Switch on", "0 0 1 1 1", cw::SWITCH_ON),
        ("Disable voltage", "0 x x 0 x", cw::DISABLE_VOLTAGE),
        ("Quick stop", "0 x 0 1 x", cw::QUICK_STOP),
        ("Disable operation", "0 0 1 1 1", cw::SWITCH_ON),
        ("Enable operation", "0 1 1 1 1", cw::ENABLE_OPERATION),
    ];
    for (name, p, c) in table {
        let (mask, value) = command_bits(p);
        assert_eq!(c & mask, value, "{name}: {c:#06x} against {p}");
    }
    // Fault reset is the rising edge of bit 7 ("0 -> 1, x x x x"): the word has bit 7 set,
    // every other command has it clear so that sending one then this makes the edge.
    assert_eq!(cw::FAULT_RESET & 0x0080, 0x0080);
    for c in [
        cw::SHUTDOWN,
        cw::SWITCH_ON,
        cw::DISABLE_VOLTAGE,
        cw::QUICK_STOP,
        cw::ENABLE_OPERATION,
    ] {
        assert_eq!(c & 0x0080, 0, "{c:#06x} would reset a fault");
    }
    // the conventional words, the don't-care bits clear
    assert_eq!(cw::SHUTDOWN, 0x0006);
    assert_eq!(cw::SWITCH_ON, 0x0007);
    assert_eq!(cw::DISABLE_VOLTAGE, 0x0000);
    assert_eq!(cw::QUICK_STOP, 0x0002);
    assert_eq!(cw::ENABLE_OPERATION, 0x000F);
    assert_eq!(cw::FAULT_RESET, 0x0080);
    // bits 4..6 and 9 are operation mode specific, bit 8 is halt, 10 reserved, 11..15
    // manufacturer specific: none of the commands may set them (halt would stop the wheels)
    for c in [
        cw::SHUTDOWN,
        cw::SWITCH_ON,
        cw::DISABLE_VOLTAGE,
        cw::QUICK_STOP,
        cw::ENABLE_OPERATION,
        cw::FAULT_RESET,
    ] {
        assert_eq!(c & 0xFF70, 0, "{c:#06x}");
    }
}

#[test]
fn cia402_commands_lead_through_the_state_table() {
    // the transitions of the state machine figure, checked by what each command's bits say
    // about the state bits it asks for: shutdown keeps switch-on off with voltage and quick
    // stop on; switch on adds bit 0; enable operation adds bit 3.
    assert_eq!(cw::SHUTDOWN & 0x000F, 0b0110);
    assert_eq!(cw::SWITCH_ON & 0x000F, 0b0111);
    assert_eq!(cw::ENABLE_OPERATION & 0x000F, 0b1111);
    // quick stop is active low: bit 2 clear, voltage kept (bit 1 set)
    assert_eq!(cw::QUICK_STOP & 0b0110, 0b0010);
}

// ---------------------------------------------------------------------------------------------
// CiA 402-2 / CiA 301: object dictionary indices used by the master.
// ---------------------------------------------------------------------------------------------

#[test]
fn object_indices_match_cia301_and_cia402() {
    // CiA 301 communication profile area
    assert_eq!(object::DEVICE_TYPE, 0x1000);
    assert_eq!(object::ERROR_REGISTER, 0x1001);
    assert_eq!(object::COB_ID_SYNC, 0x1005);
    assert_eq!(object::CONSUMER_HEARTBEAT, 0x1016);
    assert_eq!(object::PRODUCER_HEARTBEAT, 0x1017);
    assert_eq!(object::IDENTITY, 0x1018);
    assert_eq!(object::RPDO_COMM, 0x1400);
    assert_eq!(object::RPDO_MAP, 0x1600);
    assert_eq!(object::TPDO_COMM, 0x1800);
    assert_eq!(object::TPDO_MAP, 0x1A00);
    // CiA 402-2 drive profile area
    assert_eq!(object::ABORT_CONNECTION_OPTION, 0x6007);
    assert_eq!(object::ERROR_CODE, 0x603F);
    assert_eq!(object::CONTROLWORD, 0x6040);
    assert_eq!(object::STATUSWORD, 0x6041);
    assert_eq!(object::QUICK_STOP_OPTION, 0x605A);
    assert_eq!(object::MODE_OF_OPERATION, 0x6060);
    assert_eq!(object::MODE_DISPLAY, 0x6061);
    assert_eq!(object::VELOCITY_ACTUAL, 0x606C);
    assert_eq!(object::MAX_PROFILE_VELOCITY, 0x607F);
    assert_eq!(object::MAX_MOTOR_SPEED, 0x6080);
    assert_eq!(object::PROFILE_ACCELERATION, 0x6083);
    assert_eq!(object::PROFILE_DECELERATION, 0x6084);
    assert_eq!(object::QUICK_STOP_DECELERATION, 0x6085);
    assert_eq!(object::TARGET_VELOCITY, 0x60FF);
    assert_eq!(object::SUPPORTED_DRIVE_MODES, 0x6502);
}

// ---------------------------------------------------------------------------------------------
// CiA 301 (v4.2) §7.2.4.3 SDO protocols, "SDO download initiate" / "SDO upload initiate",
// expedited transfer. Byte 0 of an initiate frame:
// bits 7..5 command specifier (ccs/scs), bit 4 reserved, bits 3..2 n (bytes of d that carry no
// data), bit 1 e (expedited), bit 0 s (size indicated). Bytes 1..2 index (little endian),
// byte 3 sub-index, bytes 4..7 data (little endian).
// ---------------------------------------------------------------------------------------------

fn initiate_byte(cs: u8, n: u8, e: u8, s: u8) -> u8 {
    (cs << 5) | (n << 2) | (e << 1) | s
}

#[test]
fn sdo_expedited_command_bytes() {
    // download initiate request (ccs = 1) and upload initiate response (scs = 2), e = s = 1
    let download = [(1u8, 0x2Fu8), (2, 0x2B), (3, 0x27), (4, 0x23)];
    let upload = [(1u8, 0x4Fu8), (2, 0x4B), (3, 0x47), (4, 0x43)];
    for (size, byte) in download {
        assert_eq!(initiate_byte(1, 4 - size, 1, 1), byte);
        assert_eq!(
            sdo::download_command(size),
            byte,
            "download of {size} bytes"
        );
        assert_eq!(sdo::expedited_size(byte), size);
    }
    for (size, byte) in upload {
        assert_eq!(initiate_byte(2, 4 - size, 1, 1), byte);
        assert_eq!(
            sdo::upload_response_command(size),
            byte,
            "upload of {size} bytes"
        );
        assert_eq!(sdo::expedited_size(byte), size);
        assert!(sdo::is_expedited_upload(byte), "{byte:#04x}");
    }
    // upload initiate request: ccs = 2, the rest 0
    assert_eq!(sdo::UPLOAD_REQUEST, 0x40);
    assert_eq!(sdo::UPLOAD_REQUEST, initiate_byte(2, 0, 0, 0));
    // download initiate response: scs = 3
    assert_eq!(sdo::DOWNLOAD_OK, 0x60);
    assert_eq!(sdo::DOWNLOAD_OK, initiate_byte(3, 0, 0, 0));
    // abort transfer: cs = 4
    assert_eq!(sdo::ABORT, 0x80);
    assert_eq!(sdo::ABORT, initiate_byte(4, 0, 0, 0));
    // e = 1, s = 0: expedited, size not indicated (all four bytes are data)
    assert!(sdo::is_expedited_upload(0x42));
    assert_eq!(sdo::expedited_size(0x42), 4);
    // not expedited uploads: segmented initiate (e = 0, s = 1), download responses, aborts
    for byte in [0x41u8, 0x40, 0x60, 0x80, 0x2B, 0x23] {
        assert!(!sdo::is_expedited_upload(byte), "{byte:#04x}");
    }
}

#[test]
fn sdo_download_frames() {
    // 0x1017:00 producer heartbeat time = 100 ms (UNSIGNED16) on node 1
    let f = cia402::sdo_download(1, 0x1017, 0x00, 100, 2);
    assert_eq!((f.id, f.extended), (0x601, false));
    assert_eq!(
        f.payload(),
        &[0x2B, 0x17, 0x10, 0x00, 0x64, 0x00, 0x00, 0x00]
    );
    // 0x6060:00 modes of operation = 3 (profile velocity, INTEGER8) on node 2
    let f = cia402::sdo_download(2, 0x6060, 0x00, 3, 1);
    assert_eq!(f.id, 0x602);
    assert_eq!(
        f.payload(),
        &[0x2F, 0x60, 0x60, 0x00, 0x03, 0x00, 0x00, 0x00]
    );
    // 0x60FF:00 target velocity = -1000 (INTEGER32) on node 127
    let f = cia402::sdo_download(127, 0x60FF, 0x00, (-1000i32) as u32, 4);
    assert_eq!(f.id, 0x67F);
    assert_eq!(
        f.payload(),
        &[0x23, 0xFF, 0x60, 0x00, 0x18, 0xFC, 0xFF, 0xFF]
    );
    // 0x1800:01 TPDO1 COB-ID = 0x80000181 (bit 31: PDO not valid) on node 1
    let f = cia402::sdo_download(1, 0x1800, 0x01, pdo::COB_ID_INVALID | 0x181, 4);
    assert_eq!(
        f.payload(),
        &[0x23, 0x00, 0x18, 0x01, 0x81, 0x01, 0x00, 0x80]
    );
    // and what the drive sees
    assert_eq!(
        cia402::decode(&frame(
            0x601,
            &[0x2B, 0x17, 0x10, 0x00, 0x64, 0x00, 0x00, 0x00]
        )),
        Some(Message::SdoRequest {
            node: 1,
            command: 0x2B,
            index: 0x1017,
            sub: 0,
            data: 100
        })
    );
}

#[test]
fn sdo_upload_frames() {
    // request 0x6041:00 statusword from node 2
    let f = cia402::sdo_upload(2, 0x6041, 0x00);
    assert_eq!(f.id, 0x602);
    assert_eq!(
        f.payload(),
        &[0x40, 0x41, 0x60, 0x00, 0x00, 0x00, 0x00, 0x00]
    );
    // the drive's expedited response with 2 bytes (n = 2): the bytes past them carry nothing
    let rsp = frame(0x582, &[0x4B, 0x41, 0x60, 0x00, 0x37, 0x06, 0xAA, 0x55]);
    let Some(Message::SdoResponse {
        node,
        command,
        index,
        sub,
        data,
    }) = cia402::decode(&rsp)
    else {
        panic!("not an SDO response: {rsp:?}");
    };
    assert_eq!((node, command, index, sub), (2, 0x4B, 0x6041, 0));
    assert!(sdo::is_expedited_upload(command));
    assert_eq!(sdo::expedited_value(command, data), 0x0637);
    // 1 byte (n = 3): 0x6061:00 modes of operation display = 3
    let rsp = frame(0x581, &[0x4F, 0x61, 0x60, 0x00, 0x03, 0xEE, 0xEE, 0xEE]);
    let Some(Message::SdoResponse { command, data, .. }) = cia402::decode(&rsp) else {
        panic!("not an SDO response");
    };
    assert_eq!(sdo::expedited_value(command, data), 3);
    // 3 bytes (n = 1)
    assert_eq!(sdo::expedited_value(0x47, 0xFF12_3456), 0x12_3456);
    // 4 bytes (n = 0): 0x1000:00 device type 0x00020192 (CiA 402, servo drive)
    let rsp = frame(0x581, &[0x43, 0x00, 0x10, 0x00, 0x92, 0x01, 0x02, 0x00]);
    let Some(Message::SdoResponse { command, data, .. }) = cia402::decode(&rsp) else {
        panic!("not an SDO response");
    };
    assert_eq!(sdo::expedited_value(command, data), 0x0002_0192);
    assert_eq!(sdo::expedited_value(command, data) & 0xFFFF, 402);
    // the drive's side of it
    let f = cia402::sdo_response(2, sdo::upload_response_command(2), 0x6041, 0, 0x0637);
    assert_eq!(f.id, 0x582);
    assert_eq!(
        f.payload(),
        &[0x4B, 0x41, 0x60, 0x00, 0x37, 0x06, 0x00, 0x00]
    );
    // download acknowledged: scs = 3, index and sub-index echoed, data reserved
    let f = cia402::sdo_response(1, sdo::DOWNLOAD_OK, 0x1017, 0, 0);
    assert_eq!(f.id, 0x581);
    assert_eq!(
        f.payload(),
        &[0x60, 0x17, 0x10, 0x00, 0x00, 0x00, 0x00, 0x00]
    );
}

#[test]
fn sdo_abort_frame() {
    // CiA 301 §7.2.4.3 "Protocol SDO abort transfer": cs = 4, index, sub-index, abort code (UNSIGNED32,
    // little endian). Node 1 aborts a read of 0x2000:00 with 0602 0000h.
    let f = cia402::sdo_response(1, sdo::ABORT, 0x2000, 0x00, 0x0602_0000);
    assert_eq!(f.id, 0x581);
    assert_eq!(
        f.payload(),
        &[0x80, 0x00, 0x20, 0x00, 0x00, 0x00, 0x02, 0x06]
    );
    // node 3 refuses a write of the read-only statusword: 0601 0002h
    let raw = frame(0x583, &[0x80, 0x41, 0x60, 0x00, 0x02, 0x00, 0x01, 0x06]);
    assert_eq!(
        cia402::decode(&raw),
        Some(Message::SdoResponse {
            node: 3,
            command: 0x80,
            index: 0x6041,
            sub: 0,
            data: 0x0601_0002
        })
    );
    assert_eq!(
        sdo::abort_text(0x0601_0002),
        "attempt to write a read only object"
    );
    // a client abort (client to server) on 0x600 + n: abort of a timed-out transfer
    let raw = frame(0x601, &[0x80, 0x17, 0x10, 0x00, 0x00, 0x00, 0x04, 0x05]);
    assert_eq!(
        cia402::decode(&raw),
        Some(Message::SdoRequest {
            node: 1,
            command: 0x80,
            index: 0x1017,
            sub: 0,
            data: sdo::ABORT_TIMEOUT
        })
    );
}

/// CiA 301 §7.2.4.3, the table "SDO abort codes" (all of its rows), with a word of each description that the crate's text
/// must carry (so that no two codes are swapped).
const ABORT_TABLE: [(u32, &str, &str); 31] = [
    (0x0503_0000, "toggle", "Toggle bit not alternated."),
    (0x0504_0000, "timed out", "SDO protocol timed out."),
    (
        0x0504_0001,
        "command specifier",
        "Client/server command specifier not valid or unknown.",
    ),
    (
        0x0504_0002,
        "block size",
        "Invalid block size (block mode only).",
    ),
    (
        0x0504_0003,
        "sequence number",
        "Invalid sequence number (block mode only).",
    ),
    (0x0504_0004, "crc", "CRC error (block mode only)."),
    (0x0504_0005, "memory", "Out of memory."),
    (
        0x0601_0000,
        "unsupported access",
        "Unsupported access to an object.",
    ),
    (
        0x0601_0001,
        "read a write only",
        "Attempt to read a write only object.",
    ),
    (
        0x0601_0002,
        "write a read only",
        "Attempt to write a read only object.",
    ),
    (
        0x0602_0000,
        "does not exist in the object dictionary",
        "Object does not exist in the object dictionary.",
    ),
    (
        0x0604_0041,
        "cannot be mapped",
        "Object cannot be mapped to the PDO.",
    ),
    (
        0x0604_0042,
        "exceed pdo length",
        "The number and length of the objects to be mapped would exceed PDO length.",
    ),
    (
        0x0604_0043,
        "parameter incompatibility",
        "General parameter incompatibility reason.",
    ),
    (
        0x0604_0047,
        "internal incompatibility",
        "General internal incompatibility in the device.",
    ),
    (
        0x0606_0000,
        "hardware error",
        "Access failed due to an hardware error.",
    ),
    (
        0x0607_0010,
        "does not match",
        "Data type does not match, length of service parameter does not match",
    ),
    (
        0x0607_0012,
        "too high",
        "Data type does not match, length of service parameter too high",
    ),
    (
        0x0607_0013,
        "too low",
        "Data type does not match, length of service parameter too low",
    ),
    (0x0609_0011, "sub-index", "Sub-index does not exist."),
    (
        0x0609_0030,
        "invalid value",
        "Invalid value for parameter (download only).",
    ),
    (
        0x0609_0031,
        "written too high",
        "Value of parameter written too high (download only).",
    ),
    (
        0x0609_0032,
        "written too low",
        "Value of parameter written too low (download only).",
    ),
    (
        0x0609_0036,
        "maximum value is less than minimum",
        "Maximum value is less than minimum value.",
    ),
    (
        0x060A_0023,
        "sdo connection",
        "Resource not available: SDO connection",
    ),
    (0x0800_0000, "general error", "General error"),
    (
        0x0800_0020,
        "to the application",
        "Data cannot be transferred or stored to the application.",
    ),
    (
        0x0800_0021,
        "local control",
        "Data cannot be transferred or stored to the application because of local control.",
    ),
    (
        0x0800_0022,
        "present device state",
        "Data cannot be transferred or stored to the application because of the present \
         device state.",
    ),
    (
        0x0800_0023,
        "object dictionary",
        "Object dictionary dynamic generation fails or no object dictionary is present.",
    ),
    (0x0800_0024, "no data", "No data available"),
];

#[test]
fn sdo_every_abort_code_of_cia301_has_its_text() {
    let default = sdo::abort_text(0xFFFF_FFFF);
    assert!(default.contains("not in CiA 301"), "{default:?}");
    let mut texts = std::collections::HashSet::new();
    for (code, word, description) in ABORT_TABLE {
        let text = sdo::abort_text(code);
        assert_ne!(
            text, default,
            "{code:#010x} ({description}) falls to the default"
        );
        assert!(
            text.to_lowercase().contains(word),
            "{code:#010x}: {text:?} is not {description:?}"
        );
        assert!(texts.insert(text), "{code:#010x}: {text:?} is used twice");
    }
    // codes the table does not list
    for code in [
        0,
        0x0503_0001,
        0x0504_0006,
        0x0602_0002,
        0x0604_0044,
        0x0800_0025,
    ] {
        assert_eq!(sdo::abort_text(code), default, "{code:#010x}");
    }
    // the crate's named codes are rows of the table
    for (code, word) in [
        (sdo::ABORT_TIMEOUT, "timed out"),
        (sdo::ABORT_COMMAND, "command specifier"),
        (sdo::ABORT_WRITE_ONLY, "read a write only"),
        (sdo::ABORT_READ_ONLY, "write a read only"),
        (
            sdo::ABORT_NO_OBJECT,
            "does not exist in the object dictionary",
        ),
        (sdo::ABORT_NOT_MAPPABLE, "cannot be mapped"),
        (sdo::ABORT_PDO_LENGTH, "exceed pdo length"),
        (sdo::ABORT_LENGTH, "does not match"),
        (sdo::ABORT_NO_SUB, "sub-index"),
        (sdo::ABORT_RANGE, "invalid value"),
        (sdo::ABORT_DEVICE_STATE, "present device state"),
    ] {
        let row = ABORT_TABLE.iter().find(|r| r.0 == code);
        assert_eq!(row.map(|r| r.1), Some(word), "{code:#010x}");
    }
}

// ---------------------------------------------------------------------------------------------
// CiA 301 §7.2.7 Emergency object: COB-ID 80h + node-ID, 8 bytes: emergency error code
// (UNSIGNED16, little endian), error register (object 1001h), 5 bytes manufacturer specific.
// ---------------------------------------------------------------------------------------------

#[test]
fn emcy_frame_layout() {
    // 2310h "continuous over current" (CiA 402; CiA 301 table "Emergency error codes": 23xxh
    // current, device output side), error register bits 0 (generic) and 1 (current)
    let f = cia402::emcy(3, 0x2310, 0b0000_0011);
    assert_eq!((f.id, f.extended), (0x083, false));
    assert_eq!(
        f.payload(),
        &[0x10, 0x23, 0x03, 0x00, 0x00, 0x00, 0x00, 0x00]
    );
    // 8130h "life guard error or heartbeat error", register bits 0 and 4 (communication),
    // with manufacturer bytes that the decode does not read
    let raw = frame(0x0FF, &[0x30, 0x81, 0x11, 0xDE, 0xAD, 0xBE, 0xEF, 0x01]);
    assert_eq!(
        cia402::decode(&raw),
        Some(Message::Emcy {
            node: 127,
            code: 0x8130,
            register: 0x11
        })
    );
    // 0000h "error reset or no error"
    let raw = frame(0x081, &[0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00]);
    assert_eq!(
        cia402::decode(&raw),
        Some(Message::Emcy {
            node: 1,
            code: 0,
            register: 0
        })
    );
}

// ---------------------------------------------------------------------------------------------
// CiA 301 §7.2.8.3 NMT protocols, "node control" (start, stop, enter pre-operational, reset
// node, reset communication): COB-ID 0, 2 bytes: command specifier, node-ID (0: all).
// ---------------------------------------------------------------------------------------------

#[test]
fn nmt_command_specifiers_and_frames() {
    assert_eq!(cia402::NMT_START, 0x01);
    assert_eq!(cia402::NMT_STOP, 0x02);
    assert_eq!(cia402::NMT_PRE_OPERATIONAL, 0x80);
    assert_eq!(cia402::NMT_RESET, 0x81);
    assert_eq!(cia402::NMT_RESET_COMMUNICATION, 0x82);
    let f = cia402::nmt(cia402::NMT_START, 0);
    assert_eq!((f.id, f.extended), (0x000, false));
    assert_eq!(f.payload(), &[0x01, 0x00]);
    assert_eq!(cia402::nmt(cia402::NMT_STOP, 1).payload(), &[0x02, 0x01]);
    assert_eq!(
        cia402::nmt(cia402::NMT_PRE_OPERATIONAL, 0).payload(),
        &[0x80, 0x00]
    );
    assert_eq!(cia402::nmt(cia402::NMT_RESET, 2).payload(), &[0x81, 0x02]);
    assert_eq!(
        cia402::nmt(cia402::NMT_RESET_COMMUNICATION, 127).payload(),
        &[0x82, 0x7F]
    );
    assert_eq!(
        cia402::decode(&frame(0x000, &[0x82, 0x05])),
        Some(Message::Nmt {
            command: 0x82,
            node: 5
        })
    );
}

// ---------------------------------------------------------------------------------------------
// CiA 301 §7.2.8.3 NMT error control, heartbeat protocol: COB-ID 700h + node-ID, 1 byte state: 00h boot-up, 04h stopped,
// 05h operational, 7Fh pre-operational. SYNC (§7.2.5): COB-ID 80h, no data.
// ---------------------------------------------------------------------------------------------

#[test]
fn heartbeat_states_and_sync() {
    assert_eq!(nmt_state::BOOT_UP, 0x00);
    assert_eq!(nmt_state::STOPPED, 0x04);
    assert_eq!(nmt_state::OPERATIONAL, 0x05);
    assert_eq!(nmt_state::PRE_OPERATIONAL, 0x7F);
    let f = cia402::heartbeat(1, nmt_state::BOOT_UP);
    assert_eq!((f.id, f.extended), (0x701, false));
    assert_eq!(f.payload(), &[0x00]);
    assert_eq!(
        cia402::heartbeat(2, nmt_state::OPERATIONAL).payload(),
        &[0x05]
    );
    assert_eq!(
        cia402::decode(&frame(0x77F, &[0x7F])),
        Some(Message::Heartbeat {
            node: 127,
            state: 0x7F
        })
    );
    assert_eq!(
        cia402::decode(&frame(0x705, &[0x04])),
        Some(Message::Heartbeat {
            node: 5,
            state: 0x04
        })
    );
    let s = cia402::sync();
    assert_eq!((s.id, s.extended, s.len), (0x080, false, 0));
    assert_eq!(cia402::decode(&frame(0x080, &[])), Some(Message::Sync));
}

// ---------------------------------------------------------------------------------------------
// CiA 301 pre-defined connection set: COB-ID = function code (bits 10..7) << 7 | node-ID
// (bits 6..0). Broadcast: NMT 0000b, SYNC 0001b with node 0. Peer-to-peer: EMCY 0001b,
// TPDO1 0011b, RPDO1 0100b, TPDO2 0101b, RPDO2 0110b, TPDO3 0111b, RPDO3 1000b, TPDO4 1001b,
// RPDO4 1010b, SDO server to client 1011b, SDO client to server 1100b, NMT error control
// (heartbeat) 1110b.
// ---------------------------------------------------------------------------------------------

fn cob_id(function_code: u32, node: u8) -> u32 {
    (function_code << 7) | u32::from(node)
}

#[test]
fn predefined_connection_set_cob_ids() {
    assert_eq!(cia402::NMT_ID, cob_id(0b0000, 0));
    assert_eq!(cia402::SYNC_ID, cob_id(0b0001, 0));
    assert_eq!(cia402::EMCY_BASE, cob_id(0b0001, 0));
    assert_eq!(cia402::TPDO1_BASE, cob_id(0b0011, 0));
    assert_eq!(cia402::RPDO1_BASE, cob_id(0b0100, 0));
    assert_eq!(cia402::SDO_TX_BASE, cob_id(0b1011, 0));
    assert_eq!(cia402::SDO_RX_BASE, cob_id(0b1100, 0));
    assert_eq!(cia402::HEARTBEAT_BASE, cob_id(0b1110, 0));
    // the same as the table prints them
    assert_eq!(
        [
            cob_id(0b0011, 0),
            cob_id(0b0101, 0),
            cob_id(0b0111, 0),
            cob_id(0b1001, 0)
        ],
        [0x180, 0x280, 0x380, 0x480],
        "TPDO1..4"
    );
    assert_eq!(
        [
            cob_id(0b0100, 0),
            cob_id(0b0110, 0),
            cob_id(0b1000, 0),
            cob_id(0b1010, 0)
        ],
        [0x200, 0x300, 0x400, 0x500],
        "RPDO1..4"
    );
    assert_eq!(
        [
            cia402::EMCY_BASE,
            cia402::TPDO1_BASE,
            cia402::RPDO1_BASE,
            cia402::SDO_TX_BASE,
            cia402::SDO_RX_BASE,
            cia402::HEARTBEAT_BASE
        ],
        [0x080, 0x180, 0x200, 0x580, 0x600, 0x700]
    );
    // every node 1..=127 gets its frames on base + node, and decodes back to that node
    for node in 1..=127u8 {
        let n = u32::from(node);
        assert_eq!(cia402::emcy(node, 0, 0).id, 0x080 + n);
        assert_eq!(cia402::tpdo1(node, 0, 0).id, 0x180 + n);
        assert_eq!(cia402::rpdo1(node, 0, 0).id, 0x200 + n);
        assert_eq!(cia402::sdo_response(node, 0x60, 0, 0, 0).id, 0x580 + n);
        assert_eq!(cia402::sdo_upload(node, 0x6041, 0).id, 0x600 + n);
        assert_eq!(cia402::heartbeat(node, 0).id, 0x700 + n);
        let decoded_node = |f: &CanFrame| match cia402::decode(f) {
            Some(
                Message::Emcy { node, .. }
                | Message::Tpdo1 { node, .. }
                | Message::Rpdo1 { node, .. }
                | Message::SdoResponse { node, .. }
                | Message::SdoRequest { node, .. }
                | Message::Heartbeat { node, .. },
            ) => Some(node),
            _ => None,
        };
        assert_eq!(decoded_node(&frame(0x080 + n, &[0; 8])), Some(node));
        assert_eq!(decoded_node(&frame(0x180 + n, &[0; 6])), Some(node));
        assert_eq!(decoded_node(&frame(0x200 + n, &[0; 6])), Some(node));
        assert_eq!(decoded_node(&frame(0x580 + n, &[0; 8])), Some(node));
        assert_eq!(decoded_node(&frame(0x600 + n, &[0; 8])), Some(node));
        assert_eq!(decoded_node(&frame(0x700 + n, &[0])), Some(node));
        // PDO2..4 are not mapped in this profile: they never pass for PDO1
        for base in [0x280, 0x300, 0x380, 0x400, 0x480, 0x500] {
            assert_eq!(cia402::decode(&frame(base + n, &[0; 6])), None);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// CiA 301 objects 1600h.. RPDO / 1A00h.. TPDO mapping parameter, sub 1..8: UNSIGNED32 with index in
// bits 31..16, sub-index in bits 15..8, object length in bits (7..0). PDO data are the mapped
// objects in mapping order, each little endian, packed from byte 0.
// ---------------------------------------------------------------------------------------------

#[test]
fn pdo_mapping_entries() {
    let entries = [
        (0x6040u16, 0x00u8, 16u8, 0x6040_0010u32), // controlword
        (0x6041, 0x00, 16, 0x6041_0010),           // statusword
        (0x606C, 0x00, 32, 0x606C_0020),           // velocity actual value
        (0x60FF, 0x00, 32, 0x60FF_0020),           // target velocity
        (0x1018, 0x04, 32, 0x1018_0420),           // identity: serial number
        (0x6060, 0x00, 8, 0x6060_0008),            // modes of operation
    ];
    for (index, sub, bits, entry) in entries {
        assert_eq!(pdo::map_entry(index, sub, bits), entry, "{entry:#010x}");
        assert_eq!(pdo::split_entry(entry), (index, sub, bits), "{entry:#010x}");
    }
    assert_eq!(pdo::COB_ID_INVALID, 0x8000_0000); // COB-ID bit 31: PDO not valid
    assert_eq!(pdo::SYNC_EVERY, 0x01); // transmission type 1: synchronous, every SYNC
    assert_eq!(pdo::EVENT_MANUFACTURER, 0xFE); // 254: event-driven, manufacturer specific
    assert_eq!(pdo::EVENT_PROFILE, 0xFF); // 255: event-driven, device profile
}

#[test]
fn pdo1_frames_are_the_mapped_objects_in_order() {
    // RPDO1 mapped 0x60400010, 0x60FF0020: 16 + 32 bits = 6 bytes
    let bits: u32 = [0x6040_0010u32, 0x60FF_0020]
        .iter()
        .map(|e| u32::from(pdo::split_entry(*e).2))
        .sum();
    assert_eq!(bits / 8, 6);
    let f = cia402::rpdo1(1, cw::ENABLE_OPERATION, 1000);
    assert_eq!((f.id, f.extended), (0x201, false));
    assert_eq!(f.payload(), &[0x0F, 0x00, 0xE8, 0x03, 0x00, 0x00]);
    let f = cia402::rpdo1(2, cw::QUICK_STOP, -1000);
    assert_eq!(f.payload(), &[0x02, 0x00, 0x18, 0xFC, 0xFF, 0xFF]);
    // TPDO1 mapped 0x60410010, 0x606C0020
    assert_eq!(
        cia402::decode(&frame(0x181, &[0x37, 0x06, 0x18, 0xFC, 0xFF, 0xFF])),
        Some(Message::Tpdo1 {
            node: 1,
            statusword: 0x0637,
            actual: -1000
        })
    );
    assert_eq!(
        cia402::tpdo1(2, 0x0237, i32::MIN).payload(),
        &[0x37, 0x02, 0x00, 0x00, 0x00, 0x80]
    );
}

// ---------------------------------------------------------------------------------------------
// linux/include/uapi/linux/can/error.h: the error class in can_id (with CAN_ERR_FLAG
// 0x20000000) and the controller status in data[1].
// ---------------------------------------------------------------------------------------------

const CAN_ERR_TX_TIMEOUT: u32 = 0x0000_0001;
const CAN_ERR_LOSTARB: u32 = 0x0000_0002;
const CAN_ERR_CRTL: u32 = 0x0000_0004;
const CAN_ERR_PROT: u32 = 0x0000_0008;
const CAN_ERR_TRX: u32 = 0x0000_0010;
const CAN_ERR_ACK: u32 = 0x0000_0020;
const CAN_ERR_BUSOFF: u32 = 0x0000_0040;
const CAN_ERR_BUSERROR: u32 = 0x0000_0080;
const CAN_ERR_RESTARTED: u32 = 0x0000_0100;
const CAN_ERR_CNT: u32 = 0x0000_0200;

const CAN_ERR_CRTL_UNSPEC: u8 = 0x00;
const CAN_ERR_CRTL_RX_OVERFLOW: u8 = 0x01;
const CAN_ERR_CRTL_TX_OVERFLOW: u8 = 0x02;
const CAN_ERR_CRTL_RX_WARNING: u8 = 0x04;
const CAN_ERR_CRTL_TX_WARNING: u8 = 0x08;
const CAN_ERR_CRTL_RX_PASSIVE: u8 = 0x10;
const CAN_ERR_CRTL_TX_PASSIVE: u8 = 0x20;
const CAN_ERR_CRTL_ACTIVE: u8 = 0x40;

const CAN_ERR_PROT_BIT0: u8 = 0x08;
const CAN_ERR_PROT_LOC_ACK: u8 = 0x19;
const CAN_ERR_TRX_CANH_NO_WIRE: u8 = 0x04;

#[test]
fn error_class_and_controller_constants_are_the_headers() {
    use errframe::{class, controller};
    assert_eq!(class::TX_TIMEOUT, CAN_ERR_TX_TIMEOUT);
    assert_eq!(class::LOST_ARBITRATION, CAN_ERR_LOSTARB);
    assert_eq!(class::CONTROLLER, CAN_ERR_CRTL);
    assert_eq!(class::PROTOCOL, CAN_ERR_PROT);
    assert_eq!(class::TRANSCEIVER, CAN_ERR_TRX);
    assert_eq!(class::NO_ACK, CAN_ERR_ACK);
    assert_eq!(class::BUS_OFF, CAN_ERR_BUSOFF);
    assert_eq!(class::BUS_ERROR, CAN_ERR_BUSERROR);
    assert_eq!(class::RESTARTED, CAN_ERR_RESTARTED);
    assert_eq!(class::COUNTERS, CAN_ERR_CNT);
    assert_eq!(controller::RX_OVERFLOW, CAN_ERR_CRTL_RX_OVERFLOW);
    assert_eq!(controller::TX_OVERFLOW, CAN_ERR_CRTL_TX_OVERFLOW);
    assert_eq!(controller::RX_WARNING, CAN_ERR_CRTL_RX_WARNING);
    assert_eq!(controller::TX_WARNING, CAN_ERR_CRTL_TX_WARNING);
    assert_eq!(controller::RX_PASSIVE, CAN_ERR_CRTL_RX_PASSIVE);
    assert_eq!(controller::TX_PASSIVE, CAN_ERR_CRTL_TX_PASSIVE);
    assert_eq!(controller::ACTIVE, CAN_ERR_CRTL_ACTIVE);
}

fn level(class: u32, data: [u8; 8]) -> Option<BusLevel> {
    errframe::decode(class, &data).level
}

#[test]
fn error_frames_as_the_kernel_sends_them() {
    // can_change_state(): CAN_ERR_CRTL with the TX and/or RX state bit in data[1], the
    // counters in data[6] (tx) and data[7] (rx) with CAN_ERR_CNT
    let c = CAN_ERR_CRTL | CAN_ERR_CNT;
    assert_eq!(
        level(c, [0, CAN_ERR_CRTL_TX_WARNING, 0, 0, 0, 0, 96, 0]),
        Some(BusLevel::Warning)
    );
    assert_eq!(
        level(c, [0, CAN_ERR_CRTL_RX_WARNING, 0, 0, 0, 0, 0, 96]),
        Some(BusLevel::Warning)
    );
    assert_eq!(
        level(
            c,
            [
                0,
                CAN_ERR_CRTL_TX_WARNING | CAN_ERR_CRTL_RX_WARNING,
                0,
                0,
                0,
                0,
                100,
                100
            ]
        ),
        Some(BusLevel::Warning)
    );
    assert_eq!(
        level(c, [0, CAN_ERR_CRTL_TX_PASSIVE, 0, 0, 0, 0, 128, 0]),
        Some(BusLevel::Passive)
    );
    assert_eq!(
        level(c, [0, CAN_ERR_CRTL_RX_PASSIVE, 0, 0, 0, 0, 0, 128]),
        Some(BusLevel::Passive)
    );
    // one counter passive, the other past warning: passive wins
    assert_eq!(
        level(
            CAN_ERR_CRTL,
            [
                0,
                CAN_ERR_CRTL_TX_PASSIVE | CAN_ERR_CRTL_RX_WARNING,
                0,
                0,
                0,
                0,
                0,
                0
            ]
        ),
        Some(BusLevel::Passive)
    );
    // back to error active
    assert_eq!(
        level(c, [0, CAN_ERR_CRTL_ACTIVE, 0, 0, 0, 0, 10, 0]),
        Some(BusLevel::Active)
    );
    // CAN_ERR_CRTL_UNSPEC says nothing about the state
    assert_eq!(
        level(CAN_ERR_CRTL, [0, CAN_ERR_CRTL_UNSPEC, 0, 0, 0, 0, 0, 0]),
        None
    );
    // can_bus_off(): CAN_ERR_BUSOFF, no data
    assert_eq!(level(CAN_ERR_BUSOFF, [0; 8]), Some(BusLevel::Off));
    // bus-off outranks whatever else the same frame carries
    assert_eq!(
        level(
            CAN_ERR_BUSOFF | CAN_ERR_CRTL | CAN_ERR_CNT,
            [0, CAN_ERR_CRTL_TX_PASSIVE, 0, 0, 0, 0, 255, 0]
        ),
        Some(BusLevel::Off)
    );
    // can_restart(): CAN_ERR_RESTARTED, back to error active
    assert_eq!(level(CAN_ERR_RESTARTED, [0; 8]), Some(BusLevel::Active));
    // classes that are not state changes
    for class in [
        CAN_ERR_TX_TIMEOUT,
        CAN_ERR_LOSTARB,
        CAN_ERR_PROT,
        CAN_ERR_TRX,
        CAN_ERR_ACK,
        CAN_ERR_BUSERROR,
        CAN_ERR_CNT,
    ] {
        assert_eq!(
            level(class, [0, 0x3C, 0, 0, 0, 0, 0, 0]),
            None,
            "{class:#x}"
        );
    }
}

#[test]
fn error_frame_problems_other_than_the_level() {
    let d = |i: usize, v: u8| {
        let mut a = [0u8; 8];
        a[i] = v;
        a
    };
    let r = errframe::decode(CAN_ERR_CRTL, &d(1, CAN_ERR_CRTL_RX_OVERFLOW));
    assert_eq!(
        r,
        ErrorReport {
            overflow: true,
            ..ErrorReport::default()
        }
    );
    assert!(errframe::decode(CAN_ERR_CRTL, &d(1, CAN_ERR_CRTL_TX_OVERFLOW)).overflow);
    // protocol violation: dominant bit not sent, in the ACK slot
    let mut prot = [0u8; 8];
    prot[2] = CAN_ERR_PROT_BIT0;
    prot[3] = CAN_ERR_PROT_LOC_ACK;
    assert!(errframe::decode(CAN_ERR_PROT | CAN_ERR_BUSERROR, &prot).protocol);
    assert!(errframe::decode(CAN_ERR_BUSERROR, &[0; 8]).protocol);
    // transceiver: CAN_H not wired
    let r = errframe::decode(CAN_ERR_TRX, &d(4, CAN_ERR_TRX_CANH_NO_WIRE));
    assert!(r.transceiver && !r.protocol && r.level.is_none());
    // no ACK
    let r = errframe::decode(CAN_ERR_ACK | CAN_ERR_BUSERROR, &[0; 8]);
    assert!(r.no_ack && r.protocol);
    // lost arbitration in bit 5 and a TX timeout report nothing the driver acts on
    assert_eq!(
        errframe::decode(CAN_ERR_LOSTARB, &d(0, 5)),
        ErrorReport::default()
    );
    assert_eq!(
        errframe::decode(CAN_ERR_TX_TIMEOUT, &[0; 8]),
        ErrorReport::default()
    );
}

// ---------------------------------------------------------------------------------------------
// can-utils candump -l (candump.c: "(%010lu.%06lu) " then "%*s %s\n" with lib.c's
// sprint_canframe: SFF "%03X#", EFF "%08X#", error frames "%08X#" of can_id with
// CAN_ERR_FLAG, data "%02X" per byte without separator).
// ---------------------------------------------------------------------------------------------

fn line(stamp_ns: u64, interface: &str, rx: &Received) -> String {
    let mut s = String::new();
    candump::format_line(&mut s, stamp_ns, interface, rx);
    s
}

#[test]
fn candump_log_lines() {
    let t = 1_700_000_000_123_456_000;
    let std = frame(0x123, &[0xDE, 0xAD, 0xBE, 0xEF]);
    assert_eq!(
        line(t, "can0", &Received::Frame(std)),
        "(1700000000.123456) can0 123#DEADBEEF\n"
    );
    let ext = CanFrame::new_extended(0x1234_5678, &[0xDE, 0xAD, 0xBE, 0xEF]).expect("29 bits");
    assert_eq!(
        line(t, "can0", &Received::Frame(ext)),
        "(1700000000.123456) can0 12345678#DEADBEEF\n"
    );
    // an extended id is always 8 digits, a standard id always 3
    let ext = CanFrame::new_extended(0x123, &[0x01]).expect("29 bits");
    assert_eq!(
        line(t, "can0", &Received::Frame(ext)),
        "(1700000000.123456) can0 00000123#01\n"
    );
    assert_eq!(
        line(t, "can1", &Received::Frame(frame(0x001, &[0x0A, 0xB0]))),
        "(1700000000.123456) can1 001#0AB0\n"
    );
    assert_eq!(
        line(t, "can0", &Received::Frame(frame(0x7FF, &[0xFF; 8]))),
        "(1700000000.123456) can0 7FF#FFFFFFFFFFFFFFFF\n"
    );
    // no data: nothing after '#'
    assert_eq!(
        line(t, "vcan0", &Received::Frame(cia402::sync())),
        "(1700000000.123456) vcan0 080#\n"
    );
    // nanoseconds are cut to microseconds, not rounded (the kernel's timeval)
    assert_eq!(
        line(1_700_000_000_999_999_999, "can0", &Received::Frame(std)),
        "(1700000000.999999) can0 123#DEADBEEF\n"
    );
    // the seconds are zero-padded to 10 digits
    assert_eq!(
        line(5_000, "can0", &Received::Frame(cia402::sync())),
        "(0000000000.000005) can0 080#\n"
    );
    // error frame: class | CAN_ERR_FLAG as an 8-digit id, all CAN_ERR_DLC = 8 data bytes
    let err = Received::Error {
        class: CAN_ERR_CRTL | CAN_ERR_CNT,
        data: [0, CAN_ERR_CRTL_TX_PASSIVE, 0, 0, 0, 0, 0x80, 0x00],
    };
    assert_eq!(
        line(t, "can0", &err),
        "(1700000000.123456) can0 20000204#0020000000008000\n"
    );
    let busoff = Received::Error {
        class: CAN_ERR_BUSOFF,
        data: [0; 8],
    };
    assert_eq!(
        line(t, "can0", &busoff),
        "(1700000000.123456) can0 20000040#0000000000000000\n"
    );
}

#[test]
fn candump_lines_of_the_wheel_bus_profiles() {
    let t = 1_700_000_000_000_000_000;
    assert_eq!(
        line(
            t,
            "can0",
            &Received::Frame(cia402::sdo_download(1, 0x1017, 0, 100, 2))
        ),
        "(1700000000.000000) can0 601#2B17100064000000\n"
    );
    assert_eq!(
        line(t, "can0", &Received::Frame(cia402::nmt(0x01, 0))),
        "(1700000000.000000) can0 000#0100\n"
    );
    assert_eq!(
        line(t, "can0", &Received::Frame(yamaha_jw::command(-300, 1524))),
        "(1700000000.000000) can0 1FF11011#05F4FED4\n"
    );
}

// ---------------------------------------------------------------------------------------------
// Yamaha JW (shared/reference/qolo-lasa-2019.md, "Wheel bus of the original platform"):
// 29-bit ids; command 0x1FF11011 bytes 0-1 right, 2-3 left; feedback 0x1FF12021 (right) and
// 0x1FF12022 (left) bytes 0-1 echoed command, 2-3 actual; big-endian int16; raw / 152.4 =
// wheel rpm.
// ---------------------------------------------------------------------------------------------

#[test]
fn yamaha_jw_ids_and_layout() {
    assert_eq!(yamaha_jw::COMMAND_ID, 0x1FF1_1011);
    assert_eq!(yamaha_jw::FEEDBACK_RIGHT_ID, 0x1FF1_2021);
    assert_eq!(yamaha_jw::FEEDBACK_LEFT_ID, 0x1FF1_2022);
    assert_eq!(yamaha_jw::RAW_PER_WHEEL_RPM, 152.4);
    // right 1524 (10 wheel rpm) = 05F4h, left -300 = FED4h
    let f = yamaha_jw::command(-300, 1524);
    assert_eq!((f.id, f.extended), (0x1FF1_1011, true));
    assert_eq!(f.payload(), &[0x05, 0xF4, 0xFE, 0xD4]);
    let raw = CanFrame::new_extended(0x1FF1_2021, &[0x05, 0xF4, 0x05, 0xDC]).expect("29 bits");
    assert_eq!(
        yamaha_jw::decode(&raw),
        Some(yamaha_jw::Message::Feedback {
            side: yamaha_jw::Side::Right,
            echo: 1524,
            actual: 1500
        })
    );
    let raw = CanFrame::new_extended(0x1FF1_2022, &[0xFE, 0xD4, 0x80, 0x00]).expect("29 bits");
    assert_eq!(
        yamaha_jw::decode(&raw),
        Some(yamaha_jw::Message::Feedback {
            side: yamaha_jw::Side::Left,
            echo: -300,
            actual: i16::MIN
        })
    );
    // the same id as a standard frame is not this profile
    let mut std = raw;
    std.extended = false;
    assert_eq!(yamaha_jw::decode(&std), None);
}

#[test]
fn yamaha_jw_speed_unit_is_raw_over_152_4_wheel_rpm() {
    use std::f64::consts::PI;
    let r = 0.152; // wheel radius [m] of the reference
    let mps_per_wheel_rpm = 2.0 * PI * r / 60.0;
    // 1524 raw = 10 wheel rpm
    assert!((yamaha_jw::from_raw(1524, r) - 10.0 * mps_per_wheel_rpm).abs() < 1e-12);
    assert!((yamaha_jw::from_raw(-152, r) + 152.0 / 152.4 * mps_per_wheel_rpm).abs() < 1e-12);
    assert_eq!(yamaha_jw::to_raw(10.0 * mps_per_wheel_rpm, r), 1524);
    // the reference's top speed: 1200 motor rpm through the 12.64 gear,
    // v = 1200 / 12.64 * 0.152 * pi / 30 m/s, is 94.937 wheel rpm = 14468.35 raw
    let v = 1200.0 / 12.64 * 0.152 * PI / 30.0;
    assert_eq!(yamaha_jw::to_raw(v, r), 14468);
    assert_eq!(yamaha_jw::to_raw(-v, r), -14468);
}
