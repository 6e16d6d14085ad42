//! CANopen CiA 301 / CiA 402 frames used on the wheel bus, for both sides (master and drive),
//! so that the driver and the simulated drives share one definition of the layout.

use crate::bus::CanFrame;

/// NMT command (id 0x000).
pub const NMT_ID: u32 = 0x000;
/// SYNC (id 0x080, no data).
pub const SYNC_ID: u32 = 0x080;
/// EMCY base (0x080 + node).
pub const EMCY_BASE: u32 = 0x080;
/// TPDO1 base (0x180 + node): the master maps statusword and velocity actual there.
pub const TPDO1_BASE: u32 = 0x180;
/// RPDO1 base (0x200 + node): the master maps controlword and target velocity there.
pub const RPDO1_BASE: u32 = 0x200;
/// Heartbeat base (0x700 + node).
pub const HEARTBEAT_BASE: u32 = 0x700;
/// SDO response base, server to client (0x580 + node).
pub const SDO_TX_BASE: u32 = 0x580;
/// SDO request base, client to server (0x600 + node).
pub const SDO_RX_BASE: u32 = 0x600;

/// NMT start remote node.
pub const NMT_START: u8 = 0x01;
/// NMT stop remote node.
pub const NMT_STOP: u8 = 0x02;
/// NMT enter pre-operational.
pub const NMT_PRE_OPERATIONAL: u8 = 0x80;
/// NMT reset node.
pub const NMT_RESET: u8 = 0x81;
/// NMT reset communication.
pub const NMT_RESET_COMMUNICATION: u8 = 0x82;

/// Object dictionary entries (CiA 301 communication area, CiA 402 device profile).
pub mod object {
    /// Device type (UNSIGNED32): profile number 402 in the low 16 bits.
    pub const DEVICE_TYPE: u16 = 0x1000;
    /// Error register (UNSIGNED8).
    pub const ERROR_REGISTER: u16 = 0x1001;
    /// COB-ID SYNC (UNSIGNED32).
    pub const COB_ID_SYNC: u16 = 0x1005;
    /// Identity object: 1 vendor id, 2 product code, 3 revision, 4 serial number.
    pub const IDENTITY: u16 = 0x1018;
    /// RPDO communication parameter of RPDO n+1 is `RPDO_COMM + n`: 1 COB-ID, 2 transmission
    /// type, 5 event timer.
    pub const RPDO_COMM: u16 = 0x1400;
    /// RPDO mapping parameter of RPDO n+1 is `RPDO_MAP + n`: 0 count, 1..=8 entries.
    pub const RPDO_MAP: u16 = 0x1600;
    /// TPDO communication parameter of TPDO n+1 is `TPDO_COMM + n`: 1 COB-ID, 2 transmission
    /// type, 3 inhibit time, 5 event timer.
    pub const TPDO_COMM: u16 = 0x1800;
    /// TPDO mapping parameter of TPDO n+1 is `TPDO_MAP + n`.
    pub const TPDO_MAP: u16 = 0x1A00;
    /// Abort connection option code (INTEGER16): what a drive does when its master is lost.
    pub const ABORT_CONNECTION_OPTION: u16 = 0x6007;
    /// Error code (UNSIGNED16): the last fault.
    pub const ERROR_CODE: u16 = 0x603F;
    /// Controlword (UNSIGNED16).
    pub const CONTROLWORD: u16 = 0x6040;
    /// Statusword (UNSIGNED16).
    pub const STATUSWORD: u16 = 0x6041;
    /// Velocity actual value (INTEGER32) [velocity units].
    pub const VELOCITY_ACTUAL: u16 = 0x606C;
    /// Max profile velocity (UNSIGNED32) [velocity units].
    pub const MAX_PROFILE_VELOCITY: u16 = 0x607F;
    /// Max motor speed (UNSIGNED32) [rpm].
    pub const MAX_MOTOR_SPEED: u16 = 0x6080;
    /// Target velocity (INTEGER32) [velocity units].
    pub const TARGET_VELOCITY: u16 = 0x60FF;
    /// Supported drive modes (UNSIGNED32): bit 2 pv, bit 8 csv.
    pub const SUPPORTED_DRIVE_MODES: u16 = 0x6502;
    /// Consumer heartbeat time, sub 1: `(producer node << 16) | time_ms`.
    pub const CONSUMER_HEARTBEAT: u16 = 0x1016;
    /// Producer heartbeat time [ms].
    pub const PRODUCER_HEARTBEAT: u16 = 0x1017;
    /// Quick stop option code (6: slow down on the quick stop ramp and stay in quick stop).
    pub const QUICK_STOP_OPTION: u16 = 0x605A;
    /// Modes of operation.
    pub const MODE_OF_OPERATION: u16 = 0x6060;
    /// Modes of operation display.
    pub const MODE_DISPLAY: u16 = 0x6061;
    /// Profile acceleration [velocity units/s].
    pub const PROFILE_ACCELERATION: u16 = 0x6083;
    /// Profile deceleration [velocity units/s].
    pub const PROFILE_DECELERATION: u16 = 0x6084;
    /// Quick stop deceleration [velocity units/s].
    pub const QUICK_STOP_DECELERATION: u16 = 0x6085;
}

/// PDO parameters (CiA 301 7.4.8).
pub mod pdo {
    /// COB-ID bit 31: the PDO does not exist / is not valid.
    pub const COB_ID_INVALID: u32 = 0x8000_0000;
    /// Transmission type: synchronous, every SYNC (1..=240: every nth).
    pub const SYNC_EVERY: u8 = 1;
    /// Transmission type: event-driven, manufacturer-specific.
    pub const EVENT_MANUFACTURER: u8 = 0xFE;
    /// Transmission type: event-driven, device profile.
    pub const EVENT_PROFILE: u8 = 0xFF;

    /// A mapping entry: object index, sub-index and length in bits.
    pub fn map_entry(index: u16, sub: u8, bits: u8) -> u32 {
        (u32::from(index) << 16) | (u32::from(sub) << 8) | u32::from(bits)
    }

    /// A mapping entry split into index, sub-index and length in bits.
    pub fn split_entry(entry: u32) -> (u16, u8, u8) {
        ((entry >> 16) as u16, (entry >> 8) as u8, entry as u8)
    }
}

/// SDO command specifiers (first data byte) used here: expedited transfers only.
pub mod sdo {
    /// Upload (read) request.
    pub const UPLOAD_REQUEST: u8 = 0x40;
    /// Download (write) acknowledged.
    pub const DOWNLOAD_OK: u8 = 0x60;
    /// Transfer aborted; bytes 4..8 carry the abort code.
    pub const ABORT: u8 = 0x80;
    /// Abort code: SDO protocol timed out.
    pub const ABORT_TIMEOUT: u32 = 0x0504_0000;
    /// Abort code: command specifier not valid or unknown.
    pub const ABORT_COMMAND: u32 = 0x0504_0001;
    /// Abort code: attempt to read a write-only object.
    pub const ABORT_WRITE_ONLY: u32 = 0x0601_0001;
    /// Abort code: attempt to write a read-only object.
    pub const ABORT_READ_ONLY: u32 = 0x0601_0002;
    /// Abort code: object does not exist.
    pub const ABORT_NO_OBJECT: u32 = 0x0602_0000;
    /// Abort code: object cannot be mapped to the PDO.
    pub const ABORT_NOT_MAPPABLE: u32 = 0x0604_0041;
    /// Abort code: the objects to be mapped would exceed the PDO length.
    pub const ABORT_PDO_LENGTH: u32 = 0x0604_0042;
    /// Abort code: data type does not match, length of service parameter does not match.
    pub const ABORT_LENGTH: u32 = 0x0607_0010;
    /// Abort code: sub-index does not exist.
    pub const ABORT_NO_SUB: u32 = 0x0609_0011;
    /// Abort code: invalid value for parameter (download only).
    pub const ABORT_RANGE: u32 = 0x0609_0030;
    /// Abort code: data cannot be transferred or stored because of the present device state.
    pub const ABORT_DEVICE_STATE: u32 = 0x0800_0022;

    /// What an abort code means (CiA 301 table of SDO abort codes), for messages to people.
    pub fn abort_text(code: u32) -> &'static str {
        match code {
            0x0503_0000 => "toggle bit not alternated",
            0x0504_0000 => "SDO protocol timed out",
            0x0504_0001 => "client/server command specifier not valid or unknown",
            0x0504_0002 => "invalid block size",
            0x0504_0003 => "invalid sequence number",
            0x0504_0004 => "CRC error",
            0x0504_0005 => "out of memory",
            0x0601_0000 => "unsupported access to an object",
            0x0601_0001 => "attempt to read a write only object",
            0x0601_0002 => "attempt to write a read only object",
            0x0602_0000 => "object does not exist in the object dictionary",
            0x0604_0041 => "object cannot be mapped to the PDO",
            0x0604_0042 => "the number and length of the objects to be mapped would exceed PDO length",
            0x0604_0043 => "general parameter incompatibility reason",
            0x0604_0047 => "general internal incompatibility in the device",
            0x0606_0000 => "access failed due to a hardware error",
            0x0607_0010 => "data type does not match, length of service parameter does not match",
            0x0607_0012 => "data type does not match, length of service parameter too high",
            0x0607_0013 => "data type does not match, length of service parameter too low",
            0x0609_0011 => "sub-index does not exist",
            0x0609_0030 => "invalid value for parameter (download only)",
            0x0609_0031 => "value of parameter written too high (download only)",
            0x0609_0032 => "value of parameter written too low (download only)",
            0x0609_0036 => "maximum value is less than minimum value",
            0x060A_0023 => "resource not available: SDO connection",
            0x0800_0000 => "general error",
            0x0800_0020 => "data cannot be transferred or stored to the application",
            0x0800_0021 => "data cannot be transferred or stored to the application because of local control",
            0x0800_0022 => "data cannot be transferred or stored to the application because of the present device state",
            0x0800_0023 => "object dictionary dynamic generation fails or no object dictionary is present",
            0x0800_0024 => "no data available",
            _ => "abort code not in CiA 301",
        }
    }

    /// True for an expedited upload response (`0x4n` with e = 1).
    pub fn is_expedited_upload(command: u8) -> bool {
        command & 0xE2 == 0x42
    }

    /// The valid bytes of an expedited upload's data, the rest masked off.
    pub fn expedited_value(command: u8, data: u32) -> u32 {
        let n = u32::from(expedited_size(command));
        data & (u32::MAX >> (8 * (4 - n)))
    }

    /// Expedited download (write) request with `size` (1..=4) data bytes.
    pub fn download_command(size: u8) -> u8 {
        0x23 | ((4 - size.clamp(1, 4)) << 2)
    }

    /// Expedited upload response carrying `size` (1..=4) data bytes.
    pub fn upload_response_command(size: u8) -> u8 {
        0x43 | ((4 - size.clamp(1, 4)) << 2)
    }

    /// The number of valid data bytes of an expedited transfer with size indicated.
    pub fn expedited_size(command: u8) -> u8 {
        4 - ((command >> 2) & 0x3)
    }
}

/// Heartbeat states.
pub mod nmt_state {
    /// Boot-up message.
    pub const BOOT_UP: u8 = 0x00;
    /// Stopped.
    pub const STOPPED: u8 = 0x04;
    /// Operational.
    pub const OPERATIONAL: u8 = 0x05;
    /// Pre-operational.
    pub const PRE_OPERATIONAL: u8 = 0x7F;
}

/// Controlword commands (0x6040).
pub mod cw {
    /// Disable voltage.
    pub const DISABLE_VOLTAGE: u16 = 0x0000;
    /// Quick stop.
    pub const QUICK_STOP: u16 = 0x0002;
    /// Shutdown: to ready-to-switch-on.
    pub const SHUTDOWN: u16 = 0x0006;
    /// Switch on.
    pub const SWITCH_ON: u16 = 0x0007;
    /// Enable operation.
    pub const ENABLE_OPERATION: u16 = 0x000F;
    /// Fault reset (acts on the rising edge of bit 7).
    pub const FAULT_RESET: u16 = 0x0080;
}

/// CiA 402 power state machine states, decoded from the statusword (0x6041).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State402 {
    /// Not ready to switch on.
    NotReady,
    /// Switch on disabled.
    SwitchOnDisabled,
    /// Ready to switch on.
    ReadyToSwitchOn,
    /// Switched on.
    SwitchedOn,
    /// Operation enabled.
    OperationEnabled,
    /// Quick stop active.
    QuickStopActive,
    /// Fault reaction active.
    FaultReactionActive,
    /// Fault.
    Fault,
}

impl State402 {
    /// Decodes a statusword (CiA 402 table of state bits).
    pub fn from_statusword(sw: u16) -> State402 {
        match (sw & 0x4F, sw & 0x6F) {
            (0x08, _) => State402::Fault,
            (0x0F, _) => State402::FaultReactionActive,
            (0x40, _) => State402::SwitchOnDisabled,
            (_, 0x21) => State402::ReadyToSwitchOn,
            (_, 0x23) => State402::SwitchedOn,
            (_, 0x27) => State402::OperationEnabled,
            (_, 0x07) => State402::QuickStopActive,
            _ => State402::NotReady,
        }
    }

    /// The statusword a drive reports in this state.
    pub fn statusword(self) -> u16 {
        match self {
            State402::NotReady => 0x0000,
            State402::SwitchOnDisabled => 0x0040,
            State402::ReadyToSwitchOn => 0x0021,
            State402::SwitchedOn => 0x0023,
            State402::OperationEnabled => 0x0027,
            State402::QuickStopActive => 0x0007,
            State402::FaultReactionActive => 0x000F,
            State402::Fault => 0x0008,
        }
    }
}

/// NMT command frame to `node` (0 = all nodes).
pub fn nmt(command: u8, node: u8) -> CanFrame {
    CanFrame {
        id: NMT_ID,
        extended: false,
        len: 2,
        data: [command, node, 0, 0, 0, 0, 0, 0],
    }
}

/// SYNC frame.
pub fn sync() -> CanFrame {
    CanFrame {
        id: SYNC_ID,
        ..CanFrame::default()
    }
}

/// Heartbeat of `node` in `state`.
pub fn heartbeat(node: u8, state: u8) -> CanFrame {
    CanFrame {
        id: HEARTBEAT_BASE + u32::from(node),
        extended: false,
        len: 1,
        data: [state, 0, 0, 0, 0, 0, 0, 0],
    }
}

/// An SDO frame (request to `SDO_RX_BASE`, response from `SDO_TX_BASE`): command, index,
/// sub-index, four data bytes, all little endian.
fn sdo_frame(base: u32, node: u8, command: u8, index: u16, sub: u8, data: u32) -> CanFrame {
    let i = index.to_le_bytes();
    let d = data.to_le_bytes();
    CanFrame {
        id: base + u32::from(node),
        extended: false,
        len: 8,
        data: [command, i[0], i[1], sub, d[0], d[1], d[2], d[3]],
    }
}

/// Expedited SDO download (write) of `value` (`size` bytes) to `index:sub` of `node`; the
/// bytes past `size` are zero (CiA 301: they carry no data).
pub fn sdo_download(node: u8, index: u16, sub: u8, value: u32, size: u8) -> CanFrame {
    let size = size.clamp(1, 4);
    let value = value & (u32::MAX >> (8 * (4 - u32::from(size))));
    sdo_frame(
        SDO_RX_BASE,
        node,
        sdo::download_command(size),
        index,
        sub,
        value,
    )
}

/// SDO upload (read) request of `index:sub` from `node`.
pub fn sdo_upload(node: u8, index: u16, sub: u8) -> CanFrame {
    sdo_frame(SDO_RX_BASE, node, sdo::UPLOAD_REQUEST, index, sub, 0)
}

/// A drive's SDO response (`command` from [`sdo`]).
pub fn sdo_response(node: u8, command: u8, index: u16, sub: u8, data: u32) -> CanFrame {
    sdo_frame(SDO_TX_BASE, node, command, index, sub, data)
}

/// EMCY of `node`: error code, error register, five manufacturer bytes (zero here).
pub fn emcy(node: u8, code: u16, register: u8) -> CanFrame {
    let c = code.to_le_bytes();
    CanFrame {
        id: EMCY_BASE + u32::from(node),
        extended: false,
        len: 8,
        data: [c[0], c[1], register, 0, 0, 0, 0, 0],
    }
}

/// Encodes a 16-bit word and a 32-bit value, little endian, as RPDO1/TPDO1 carry them.
fn word_and_value(id: u32, word: u16, value: i32) -> CanFrame {
    let w = word.to_le_bytes();
    let v = value.to_le_bytes();
    CanFrame {
        id,
        extended: false,
        len: 6,
        data: [w[0], w[1], v[0], v[1], v[2], v[3], 0, 0],
    }
}

fn decode_word_and_value(f: &CanFrame) -> Option<(u16, i32)> {
    if f.extended || f.len != 6 {
        return None;
    }
    let [w0, w1, v0, v1, v2, v3, _, _] = f.data;
    Some((
        u16::from_le_bytes([w0, w1]),
        i32::from_le_bytes([v0, v1, v2, v3]),
    ))
}

/// RPDO1 to `node`: controlword and target velocity.
pub fn rpdo1(node: u8, controlword: u16, target_velocity: i32) -> CanFrame {
    word_and_value(RPDO1_BASE + u32::from(node), controlword, target_velocity)
}

/// TPDO1 from `node`: statusword and actual velocity.
pub fn tpdo1(node: u8, statusword: u16, actual_velocity: i32) -> CanFrame {
    word_and_value(TPDO1_BASE + u32::from(node), statusword, actual_velocity)
}

/// What a frame means, from either side of the bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Message {
    /// NMT command to a node (0 = all).
    Nmt {
        /// Command specifier.
        command: u8,
        /// Addressed node.
        node: u8,
    },
    /// SYNC.
    Sync,
    /// Controlword and target velocity to a node.
    Rpdo1 {
        /// Node.
        node: u8,
        /// Controlword.
        controlword: u16,
        /// Target velocity [drive units].
        target: i32,
    },
    /// Statusword and actual velocity from a node.
    Tpdo1 {
        /// Node.
        node: u8,
        /// Statusword.
        statusword: u16,
        /// Actual velocity [drive units].
        actual: i32,
    },
    /// Heartbeat (or boot-up) of a node.
    Heartbeat {
        /// Node.
        node: u8,
        /// NMT state.
        state: u8,
    },
    /// SDO request to a node (we are the only client on this bus).
    SdoRequest {
        /// Node.
        node: u8,
        /// Command specifier.
        command: u8,
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// Data bytes 4..8, little endian.
        data: u32,
    },
    /// SDO response from a node.
    SdoResponse {
        /// Node.
        node: u8,
        /// Command specifier.
        command: u8,
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// Data bytes 4..8, little endian (the abort code after [`sdo::ABORT`]).
        data: u32,
    },
    /// Emergency message of a node.
    Emcy {
        /// Node.
        node: u8,
        /// Error code.
        code: u16,
        /// Error register.
        register: u8,
    },
}

fn decode_sdo(f: &CanFrame) -> (u8, u16, u8, u32) {
    let [c, i0, i1, sub, d0, d1, d2, d3] = f.data;
    (
        c,
        u16::from_le_bytes([i0, i1]),
        sub,
        u32::from_le_bytes([d0, d1, d2, d3]),
    )
}

/// Decodes a frame; anything not in this profile's layout, or of the wrong length, is `None`.
pub fn decode(f: &CanFrame) -> Option<Message> {
    if f.extended {
        return None;
    }
    let node = |base: u32| -> Option<u8> {
        let n = f.id.checked_sub(base)?;
        (1..=127).contains(&n).then_some(n as u8)
    };
    match f.id {
        NMT_ID if f.len == 2 => Some(Message::Nmt {
            command: f.data[0],
            node: f.data[1],
        }),
        SYNC_ID if f.len == 0 => Some(Message::Sync),
        0x081..=0x0FF if f.len == 8 => Some(Message::Emcy {
            node: node(EMCY_BASE)?,
            code: u16::from_le_bytes([f.data[0], f.data[1]]),
            register: f.data[2],
        }),
        0x181..=0x1FF => {
            let (statusword, actual) = decode_word_and_value(f)?;
            Some(Message::Tpdo1 {
                node: node(TPDO1_BASE)?,
                statusword,
                actual,
            })
        }
        0x201..=0x27F => {
            let (controlword, target) = decode_word_and_value(f)?;
            Some(Message::Rpdo1 {
                node: node(RPDO1_BASE)?,
                controlword,
                target,
            })
        }
        0x581..=0x5FF if f.len == 8 => {
            let (command, index, sub, data) = decode_sdo(f);
            Some(Message::SdoResponse {
                node: node(SDO_TX_BASE)?,
                command,
                index,
                sub,
                data,
            })
        }
        0x601..=0x67F if f.len == 8 => {
            let (command, index, sub, data) = decode_sdo(f);
            Some(Message::SdoRequest {
                node: node(SDO_RX_BASE)?,
                command,
                index,
                sub,
                data,
            })
        }
        0x701..=0x77F if f.len == 1 => Some(Message::Heartbeat {
            node: node(HEARTBEAT_BASE)?,
            state: f.data[0],
        }),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rpdo1_layout_is_controlword_then_target_little_endian() {
        let f = rpdo1(2, cw::ENABLE_OPERATION, -2);
        assert_eq!(f.id, 0x202);
        assert_eq!(f.payload(), &[0x0F, 0x00, 0xFE, 0xFF, 0xFF, 0xFF]);
        assert_eq!(
            decode(&f),
            Some(Message::Rpdo1 {
                node: 2,
                controlword: 0x0F,
                target: -2
            })
        );
    }

    #[test]
    fn tpdo1_round_trips() {
        let f = tpdo1(1, 0x0627, 123_456);
        assert_eq!(f.id, 0x181);
        assert_eq!(
            decode(&f),
            Some(Message::Tpdo1 {
                node: 1,
                statusword: 0x0627,
                actual: 123_456
            })
        );
    }

    #[test]
    fn nmt_sync_and_heartbeat_frames() {
        assert_eq!(nmt(NMT_START, 0).payload(), &[0x01, 0x00]);
        assert_eq!(decode(&sync()), Some(Message::Sync));
        assert_eq!(heartbeat(0x7E, 5).id, 0x77E);
        assert_eq!(
            decode(&heartbeat(3, 0x7F)),
            Some(Message::Heartbeat {
                node: 3,
                state: 0x7F
            })
        );
    }

    #[test]
    fn wrong_lengths_and_unknown_ids_decode_to_nothing() {
        let mut f = tpdo1(1, 0x27, 0);
        f.len = 5;
        assert_eq!(decode(&f), None);
        assert_eq!(
            decode(&CanFrame::new(0x123, &[1]).unwrap_or_default()),
            None
        );
        let mut ext = sync();
        ext.extended = true;
        assert_eq!(decode(&ext), None);
    }

    #[test]
    fn every_state_decodes_from_its_own_statusword() {
        use State402::*;
        for s in [
            NotReady,
            SwitchOnDisabled,
            ReadyToSwitchOn,
            SwitchedOn,
            OperationEnabled,
            QuickStopActive,
            FaultReactionActive,
            Fault,
        ] {
            assert_eq!(State402::from_statusword(s.statusword()), s);
            // manufacturer bits (8, 9, 14, 15) and voltage-enabled (4) do not change the state
            assert_eq!(State402::from_statusword(s.statusword() | 0xC310), s);
        }
    }

    proptest::proptest! {
        #[test]
        fn decode_never_panics(id in 0u32..0x800, len in 0u8..=15, data in proptest::array::uniform8(0u8..)) {
            let f = CanFrame { id, extended: false, len, data };
            let _ = decode(&f);
        }
    }
}
