//! SocketCAN error frames (linux/can/error.h), decoded into what the driver reacts to. The
//! kernel reports controller state changes this way: warning, passive, bus-off, restarted.

/// Error class bits of the identifier of an error frame.
pub mod class {
    /// TX timeout (by netdevice driver).
    pub const TX_TIMEOUT: u32 = 0x001;
    /// Lost arbitration (data\[0\]: bit number).
    pub const LOST_ARBITRATION: u32 = 0x002;
    /// Controller problems (data\[1\]).
    pub const CONTROLLER: u32 = 0x004;
    /// Protocol violations (data\[2\], data\[3\]).
    pub const PROTOCOL: u32 = 0x008;
    /// Transceiver status (data\[4\]).
    pub const TRANSCEIVER: u32 = 0x010;
    /// No acknowledge on transmission.
    pub const NO_ACK: u32 = 0x020;
    /// Bus off.
    pub const BUS_OFF: u32 = 0x040;
    /// Bus error (may flood).
    pub const BUS_ERROR: u32 = 0x080;
    /// Controller restarted.
    pub const RESTARTED: u32 = 0x100;
    /// Error counters in data\[6\] (tx) and data\[7\] (rx).
    pub const COUNTERS: u32 = 0x200;
}

/// Controller problem bits (data\[1\] with [`class::CONTROLLER`]).
pub mod controller {
    /// RX buffer overflow.
    pub const RX_OVERFLOW: u8 = 0x01;
    /// TX buffer overflow.
    pub const TX_OVERFLOW: u8 = 0x02;
    /// Reached warning level for RX errors.
    pub const RX_WARNING: u8 = 0x04;
    /// Reached warning level for TX errors.
    pub const TX_WARNING: u8 = 0x08;
    /// Reached error-passive status for RX.
    pub const RX_PASSIVE: u8 = 0x10;
    /// Reached error-passive status for TX.
    pub const TX_PASSIVE: u8 = 0x20;
    /// Recovered to error-active state.
    pub const ACTIVE: u8 = 0x40;
}

/// Controller state, as `WheelState::bus_state` carries it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Default)]
pub enum BusLevel {
    /// Error active: healthy.
    #[default]
    Active = 0,
    /// Error counters past the warning level.
    Warning = 1,
    /// Error passive: the controller may no longer flag errors; frames may be lost.
    Passive = 2,
    /// Bus off, or the interface is down: nothing is sent.
    Off = 3,
}

/// One error frame, decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ErrorReport {
    /// The controller state this frame reports, if it reports one.
    pub level: Option<BusLevel>,
    /// The controller lost frames (an RX or TX overflow).
    pub overflow: bool,
    /// A problem of the transceiver was reported (data\[4\] nonzero).
    pub transceiver: bool,
    /// A protocol violation or bus error (a wiring, termination or bit-rate problem).
    pub protocol: bool,
    /// Nobody acknowledged our frame (no drive on the bus, or it is unpowered).
    pub no_ack: bool,
}

/// Decodes an error frame from its error class (the id without the error flag) and data.
pub fn decode(class_bits: u32, data: &[u8; 8]) -> ErrorReport {
    let [_, ctrl, _, _, trx, _, _, _] = *data;
    let mut level = None;
    if class_bits & class::CONTROLLER != 0 {
        if ctrl & (controller::RX_WARNING | controller::TX_WARNING) != 0 {
            level = Some(BusLevel::Warning);
        }
        if ctrl & (controller::RX_PASSIVE | controller::TX_PASSIVE) != 0 {
            level = Some(BusLevel::Passive);
        }
        if ctrl & controller::ACTIVE != 0 && level.is_none() {
            level = Some(BusLevel::Active);
        }
    }
    if class_bits & class::RESTARTED != 0 {
        level = Some(BusLevel::Active);
    }
    if class_bits & class::BUS_OFF != 0 {
        level = Some(BusLevel::Off);
    }
    ErrorReport {
        level,
        overflow: class_bits & class::CONTROLLER != 0
            && ctrl & (controller::RX_OVERFLOW | controller::TX_OVERFLOW) != 0,
        transceiver: class_bits & class::TRANSCEIVER != 0 && trx != 0,
        protocol: class_bits & (class::PROTOCOL | class::BUS_ERROR) != 0,
        no_ack: class_bits & class::NO_ACK != 0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn data(ctrl: u8, trx: u8) -> [u8; 8] {
        [0, ctrl, 0, 0, trx, 0, 0, 0]
    }

    #[test]
    fn controller_states_map_to_bus_levels() {
        let cases = [
            (
                class::CONTROLLER,
                data(controller::TX_WARNING, 0),
                Some(BusLevel::Warning),
            ),
            (
                class::CONTROLLER,
                data(controller::RX_WARNING, 0),
                Some(BusLevel::Warning),
            ),
            (
                class::CONTROLLER,
                data(controller::RX_PASSIVE, 0),
                Some(BusLevel::Passive),
            ),
            (
                class::CONTROLLER,
                data(controller::TX_PASSIVE | controller::TX_WARNING, 0),
                Some(BusLevel::Passive),
            ),
            (
                class::CONTROLLER,
                data(controller::ACTIVE, 0),
                Some(BusLevel::Active),
            ),
            (class::BUS_OFF, data(0, 0), Some(BusLevel::Off)),
            (
                class::BUS_OFF | class::CONTROLLER,
                data(controller::ACTIVE, 0),
                Some(BusLevel::Off),
            ),
            (class::RESTARTED, data(0, 0), Some(BusLevel::Active)),
            (class::LOST_ARBITRATION, data(0, 0), None),
            // controller bits without the controller class mean nothing
            (class::NO_ACK, data(controller::TX_PASSIVE, 0), None),
        ];
        for (c, d, level) in cases {
            assert_eq!(decode(c, &d).level, level, "class {c:#x} data {d:?}");
        }
    }

    #[test]
    fn overflow_transceiver_protocol_and_ack_problems_are_flagged() {
        assert!(decode(class::CONTROLLER, &data(controller::RX_OVERFLOW, 0)).overflow);
        assert!(!decode(class::CONTROLLER, &data(controller::RX_WARNING, 0)).overflow);
        assert!(decode(class::TRANSCEIVER, &data(0, 0x04)).transceiver);
        assert!(!decode(class::TRANSCEIVER, &data(0, 0)).transceiver);
        assert!(decode(class::BUS_ERROR, &data(0, 0)).protocol);
        assert!(decode(class::NO_ACK, &data(0, 0)).no_ack);
        assert_eq!(decode(0, &[0xFF; 8]), ErrorReport::default());
    }

    proptest::proptest! {
        #[test]
        fn any_error_frame_decodes_without_panic(c in 0u32..0x2000_0000, d in proptest::array::uniform8(0u8..)) {
            let r = decode(c, &d);
            if c & class::BUS_OFF != 0 {
                proptest::prop_assert_eq!(r.level, Some(BusLevel::Off));
            }
        }
    }
}
