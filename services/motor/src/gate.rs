//! The gate between the driver and the bus, in the style of opendbc's safety model: a table
//! of the frames the master may receive and one of those it may send, and a clamp of the values
//! a frame to send carries. A received frame is heard only if the table names it as a drive's;
//! a frame carrying one of our own ids is somebody speaking as us. A frame to send leaves only
//! if the table names it, with its values clamped by the profile's clamp (target speed within
//! `motor.v_max_mps`, controlword among the commands we use), whatever the master above it
//! computed. The gate knows no profile: each profile's tables and clamp are in its module under
//! [`crate::master`], beside its master.

use qolo_config::MotorConfig;
use qolo_wheelbus::CanFrame;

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
pub struct Row {
    id: u32,
    extended: bool,
    len: Option<u8>,
}

impl Row {
    /// A standard (11-bit) id.
    pub fn std(id: u32, len: Option<u8>) -> Row {
        Row {
            id,
            extended: false,
            len,
        }
    }

    /// An extended (29-bit) id.
    pub fn ext(id: u32, len: Option<u8>) -> Row {
        Row {
            id,
            extended: true,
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

/// A table of at most eight rows (`None`: no row).
pub type Table = [Option<Row>; 8];

/// What a profile's clamp is given of the configuration.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Node ids of the left and right drive (for the profiles that address drives by node).
    pub nodes: [u8; 2],
    /// The largest target velocity magnitude [drive units or JW raw].
    pub max_target: i32,
}

/// A profile's clamp of a frame its transmit table names: the frame as it may leave, or why not.
pub type Clamp = fn(&Limits, &CanFrame) -> Result<CanFrame, Refused>;

/// The tables and the clamp of one profile.
#[derive(Debug, Clone)]
pub struct Gate {
    /// Frames the drives send us.
    rx: Table,
    /// Frames we send.
    tx: Table,
    limits: Limits,
    clamp: Clamp,
}

impl Gate {
    /// The gate of the configured profile, nodes and speed limit (see [`crate::master::profile`]).
    pub fn new(cfg: &MotorConfig) -> Gate {
        crate::master::profile(cfg.profile).gate(cfg)
    }

    /// A gate of the given tables and clamp: a profile's (see [`crate::master::Profile::gate`]).
    pub fn with_tables(rx: Table, tx: Table, limits: Limits, clamp: Clamp) -> Gate {
        Gate {
            rx,
            tx,
            limits,
            clamp,
        }
    }

    /// The largest target magnitude a frame may carry [drive units, or JW raw].
    pub fn max_target(&self) -> i32 {
        self.limits.max_target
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
        (self.clamp)(&self.limits, f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use qolo_config::CanProfile;
    use qolo_wheelbus::cia402::{self, cw};
    use qolo_wheelbus::yamaha_jw;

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
