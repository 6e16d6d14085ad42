//! The gate between the driver and the bus, in the style of opendbc's safety model: per
//! profile, a table of the frames the master may receive and send. A received frame is heard
//! only if the table names it as a drive's; a frame carrying one of our own ids is somebody
//! speaking as us. A frame to send leaves only if the table names it, with its values clamped
//! (target speed within `motor.v_max_mps`, controlword among the commands we use), whatever
//! the master above it computed.

use crate::kinematics::to_drive_units;
use qolo_config::{CanProfile, MotorConfig};
use qolo_wheelbus::cia402::{self, cw};
use qolo_wheelbus::{yamaha_jw, CanFrame};

/// What a received frame is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Heard {
    /// From one of our drives: for the master.
    Drive,
    /// One of our own ids: somebody else speaks as us.
    Spoofed,
    /// Not in the table.
    Rejected,
}

/// Why a frame was not sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refused {
    /// Its id (or length) is not in the profile's transmit table.
    NotInTable,
    /// A controlword that is none of the commands we use.
    Controlword(u16),
}

/// One row of a table: an id, standard or extended, and the length it must have (`None`: any).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Row {
    id: u32,
    extended: bool,
    len: Option<u8>,
}

impl Row {
    fn std(id: u32, len: Option<u8>) -> Row {
        Row {
            id,
            extended: false,
            len,
        }
    }

    fn matches_id(&self, f: &CanFrame) -> bool {
        self.id == f.id && self.extended == f.extended
    }

    fn matches(&self, f: &CanFrame) -> bool {
        self.matches_id(f) && self.len.is_none_or(|l| l == f.len)
    }
}

/// The tables of one profile.
#[derive(Debug, Clone)]
pub struct Gate {
    profile: CanProfile,
    /// Frames the drives send us.
    rx: [Option<Row>; 8],
    /// Frames we send.
    tx: [Option<Row>; 8],
    nodes: [u8; 2],
    /// The largest target velocity magnitude [drive units or JW raw].
    max_target: i32,
}

/// The controlwords the CiA 402 master uses (CiA 402 command table).
const CONTROLWORDS: [u16; 6] = [
    cw::DISABLE_VOLTAGE,
    cw::QUICK_STOP,
    cw::SHUTDOWN,
    cw::SWITCH_ON,
    cw::ENABLE_OPERATION,
    cw::FAULT_RESET,
];

impl Gate {
    /// The tables for the configured profile, nodes and speed limit.
    pub fn new(cfg: &MotorConfig) -> Gate {
        let nodes = [cfg.node_left, cfg.node_right];
        let n = |base: u32, i: usize| base + u32::from(nodes.get(i).copied().unwrap_or(0));
        let (rx, tx, max_target) = match cfg.profile {
            CanProfile::Cia402 => (
                [
                    // TPDO1 of any length: the master tells a mapping it did not ask for
                    Some(Row::std(n(cia402::TPDO1_BASE, 0), None)),
                    Some(Row::std(n(cia402::TPDO1_BASE, 1), None)),
                    Some(Row::std(n(cia402::EMCY_BASE, 0), Some(8))),
                    Some(Row::std(n(cia402::EMCY_BASE, 1), Some(8))),
                    Some(Row::std(n(cia402::SDO_TX_BASE, 0), Some(8))),
                    Some(Row::std(n(cia402::SDO_TX_BASE, 1), Some(8))),
                    Some(Row::std(n(cia402::HEARTBEAT_BASE, 0), Some(1))),
                    Some(Row::std(n(cia402::HEARTBEAT_BASE, 1), Some(1))),
                ],
                [
                    Some(Row::std(cia402::NMT_ID, Some(2))),
                    Some(Row::std(cia402::SYNC_ID, Some(0))),
                    Some(Row::std(n(cia402::RPDO1_BASE, 0), Some(6))),
                    Some(Row::std(n(cia402::RPDO1_BASE, 1), Some(6))),
                    Some(Row::std(n(cia402::SDO_RX_BASE, 0), Some(8))),
                    Some(Row::std(n(cia402::SDO_RX_BASE, 1), Some(8))),
                    Some(Row::std(
                        cia402::HEARTBEAT_BASE + u32::from(cfg.master_node),
                        Some(1),
                    )),
                    None,
                ],
                to_drive_units(cfg.v_max_mps, cfg).saturating_abs(),
            ),
            CanProfile::YamahaJw => {
                let ext = |id| {
                    Some(Row {
                        id,
                        extended: true,
                        len: Some(4),
                    })
                };
                (
                    [
                        ext(yamaha_jw::FEEDBACK_LEFT_ID),
                        ext(yamaha_jw::FEEDBACK_RIGHT_ID),
                        None,
                        None,
                        None,
                        None,
                        None,
                        None,
                    ],
                    [
                        ext(yamaha_jw::COMMAND_ID),
                        None,
                        None,
                        None,
                        None,
                        None,
                        None,
                        None,
                    ],
                    i32::from(yamaha_jw::to_raw(cfg.v_max_mps, cfg.wheel_radius_m)).abs(),
                )
            }
        };
        Gate {
            profile: cfg.profile,
            rx,
            tx,
            nodes,
            max_target,
        }
    }

    /// The largest target magnitude a frame may carry [drive units, or JW raw].
    pub fn max_target(&self) -> i32 {
        self.max_target
    }

    /// What a received frame is.
    pub fn rx(&self, f: &CanFrame) -> Heard {
        if self.rx.iter().flatten().any(|r| r.matches(f)) {
            Heard::Drive
        } else if self.tx.iter().flatten().any(|r| r.matches_id(f)) {
            Heard::Spoofed
        } else {
            Heard::Rejected
        }
    }

    /// The frame as it may leave: in the table, values clamped; or why not.
    pub fn tx(&self, f: &CanFrame) -> Result<CanFrame, Refused> {
        if !self.tx.iter().flatten().any(|r| r.matches(f)) {
            return Err(Refused::NotInTable);
        }
        let mut out = *f;
        match self.profile {
            CanProfile::Cia402 => {
                let rpdo1 = self
                    .nodes
                    .iter()
                    .any(|&n| f.id == cia402::RPDO1_BASE + u32::from(n));
                if f.id == cia402::NMT_ID {
                    // commands to our drives only, never to all nodes of the bus
                    let [_, node, ..] = f.data;
                    if !self.nodes.contains(&node) {
                        return Err(Refused::NotInTable);
                    }
                }
                if rpdo1 {
                    let [c0, c1, v0, v1, v2, v3, ..] = f.data;
                    let control = u16::from_le_bytes([c0, c1]);
                    if !CONTROLWORDS.contains(&control) {
                        return Err(Refused::Controlword(control));
                    }
                    let target = i32::from_le_bytes([v0, v1, v2, v3])
                        .clamp(-self.max_target, self.max_target);
                    let [t0, t1, t2, t3] = target.to_le_bytes();
                    out.data = [c0, c1, t0, t1, t2, t3, 0, 0];
                }
            }
            CanProfile::YamahaJw => {
                let [a0, a1, b0, b1, ..] = f.data;
                let lim = self.max_target.clamp(0, i32::from(i16::MAX)) as i16;
                let a = i16::from_be_bytes([a0, a1]).clamp(-lim, lim).to_be_bytes();
                let b = i16::from_be_bytes([b0, b1]).clamp(-lim, lim).to_be_bytes();
                out.data = [a[0], a[1], b[0], b[1], 0, 0, 0, 0];
            }
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(id: u32, data: &[u8]) -> CanFrame {
        CanFrame::new(id, data).unwrap_or_default()
    }

    #[test]
    fn the_cia402_tables_hear_our_drives_and_call_our_own_ids_spoofed() {
        let g = Gate::new(&MotorConfig::default());
        assert_eq!(g.rx(&frame(0x181, &[0x27, 0])), Heard::Drive);
        assert_eq!(g.rx(&frame(0x702, &[5])), Heard::Drive);
        assert_eq!(
            g.rx(&frame(0x582, &[0x60, 0, 0, 0, 0, 0, 0, 0])),
            Heard::Drive
        );
        // a drive's TPDO2, another node's heartbeat, an EMCY of the wrong length
        assert_eq!(g.rx(&frame(0x281, &[0x27, 0])), Heard::Rejected);
        assert_eq!(g.rx(&frame(0x703, &[5])), Heard::Rejected);
        assert_eq!(g.rx(&frame(0x081, &[0, 0x10, 1])), Heard::Rejected);
        // our heartbeat, SYNC, NMT, RPDO and SDO requests to our drives
        for id in [0x77E, 0x080, 0x000, 0x201, 0x602] {
            assert_eq!(g.rx(&frame(id, &[0])), Heard::Spoofed, "{id:#x}");
        }
    }

    #[test]
    fn targets_are_clamped_to_v_max_and_unknown_commands_refused() {
        let cfg = MotorConfig::default();
        let g = Gate::new(&cfg);
        // 1.5 m/s is 1191 motor rpm with the original wheels
        assert_eq!(g.max_target(), 1191);
        let sent = g.tx(&cia402::rpdo1(1, cw::ENABLE_OPERATION, 5000));
        assert_eq!(sent, Ok(cia402::rpdo1(1, cw::ENABLE_OPERATION, 1191)));
        let sent = g.tx(&cia402::rpdo1(2, cw::ENABLE_OPERATION, i32::MIN));
        assert_eq!(sent, Ok(cia402::rpdo1(2, cw::ENABLE_OPERATION, -1191)));
        assert_eq!(
            g.tx(&cia402::rpdo1(1, 0x001F, 0)),
            Err(Refused::Controlword(0x1F))
        );
        assert_eq!(
            g.tx(&cia402::rpdo1(3, cw::SHUTDOWN, 0)),
            Err(Refused::NotInTable)
        );
        assert_eq!(
            g.tx(&cia402::nmt(cia402::NMT_RESET, 0)),
            Err(Refused::NotInTable)
        );
        assert!(g.tx(&cia402::nmt(cia402::NMT_RESET, 2)).is_ok());
        assert!(g.tx(&cia402::sync()).is_ok());
        assert!(g.tx(&cia402::heartbeat(0x7E, 5)).is_ok());
        assert_eq!(g.tx(&cia402::heartbeat(1, 5)), Err(Refused::NotInTable));
    }

    #[test]
    fn the_jw_table_clamps_both_wheels() {
        let cfg = MotorConfig {
            profile: CanProfile::YamahaJw,
            ..MotorConfig::default()
        };
        let g = Gate::new(&cfg);
        let lim = g.max_target() as i16;
        let out = g.tx(&yamaha_jw::command(i16::MAX, i16::MIN));
        assert_eq!(out, Ok(yamaha_jw::command(lim, -lim)));
        assert_eq!(
            g.rx(&yamaha_jw::feedback(yamaha_jw::Side::Left, 0, 0)),
            Heard::Drive
        );
        assert_eq!(g.rx(&yamaha_jw::command(0, 0)), Heard::Spoofed);
    }

    proptest::proptest! {
        #[test]
        fn no_frame_leaves_above_v_max(id in 0u32..0x800, len in 0u8..=8, data in proptest::array::uniform8(0u8..)) {
            let cfg = MotorConfig::default();
            let g = Gate::new(&cfg);
            let f = CanFrame { id, extended: false, len, data };
            if let Ok(out) = g.tx(&f) {
                if let Some(cia402::Message::Rpdo1 { target, .. }) = cia402::decode(&out) {
                    proptest::prop_assert!(target.abs() <= g.max_target());
                }
            }
        }
    }
}
