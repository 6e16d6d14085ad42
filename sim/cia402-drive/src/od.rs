//! The drive's object dictionary: one table entry per index and sub-index, with access, size,
//! value, PDO mappability and the value a reset restores. Values are kept as the raw
//! little-endian bits of their size (signed objects sign-extend on reading).
//!
//! Communication area per CiA 301 (with the predefined connection set and the CiA 402
//! predefined PDO mappings), device profile area per CiA 402.

use qolo_wheelbus::cia402::{object, sdo};

/// Object indices the wheel bus crate does not name.
pub mod index {
    /// COB-ID EMCY (UNSIGNED32, CiA 301).
    pub const COB_ID_EMCY: u16 = 0x1014;
    /// Manufacturer-specific, write only (UNSIGNED32): a password object as on many drives.
    /// Any value is accepted and nothing is unlocked; it is here so that the write-only
    /// access class exists (an upload of it is refused with 0x06010001).
    pub const PASSWORD: u16 = 0x2000;
    /// Fault reaction option code (INTEGER16, CiA 402): 0 disable drive function (coast), 1
    /// slow down ramp (0x6084), 2 quick stop ramp (0x6085), 3 current limit, 4 voltage limit.
    pub const FAULT_REACTION_OPTION: u16 = 0x605E;
    /// Velocity window (UNSIGNED16) [velocity units]: target reached within it (pv, csv).
    pub const VELOCITY_WINDOW: u16 = 0x606D;
}

/// How an object may be accessed over SDO.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// Read only: the drive changes it, a client cannot.
    Ro,
    /// Write only.
    Wo,
    /// Read and write.
    Rw,
    /// Constant.
    Const,
}

impl Access {
    /// An SDO upload may read it.
    pub fn readable(self) -> bool {
        !matches!(self, Access::Wo)
    }

    /// An SDO download may write it.
    pub fn writable(self) -> bool {
        matches!(self, Access::Rw | Access::Wo)
    }
}

/// One object dictionary entry (an index and sub-index).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Entry {
    /// Index.
    pub index: u16,
    /// Sub-index.
    pub sub: u8,
    /// SDO access.
    pub access: Access,
    /// Size [bytes]: 1, 2 or 4.
    pub size: u8,
    /// INTEGERn (sign-extends on reading).
    pub signed: bool,
    /// May be mapped into a PDO (RPDO: writable ones, TPDO: readable ones).
    pub mappable: bool,
    /// The value now: the low `size` bytes.
    pub value: u32,
    /// The value a reset (and power-on) restores: the factory value or, where the drive was
    /// commissioned, the stored one.
    pub default: u32,
}

impl Entry {
    /// All ones in the entry's size.
    pub fn mask(&self) -> u32 {
        mask(self.size)
    }

    /// The value, sign-extended for INTEGERn objects.
    pub fn as_i64(&self) -> i64 {
        signed_value(self.value, self.size, self.signed)
    }
}

/// All ones in `size` bytes.
pub fn mask(size: u8) -> u32 {
    match size {
        1 => 0xFF,
        2 => 0xFFFF,
        _ => 0xFFFF_FFFF,
    }
}

fn signed_value(raw: u32, size: u8, signed: bool) -> i64 {
    match (signed, size) {
        (true, 1) => i64::from(raw as u8 as i8),
        (true, 2) => i64::from(raw as u16 as i16),
        (true, _) => i64::from(raw as i32),
        (false, _) => i64::from(raw & mask(size)),
    }
}

/// What the drive reports about itself, and the profile values it is delivered with.
pub mod identity {
    /// Device type: profile 402 (0x0192), servo drive (0x02 in bits 16-23).
    pub const DEVICE_TYPE: u32 = 0x0002_0192;
    /// Vendor id (not a CiA-assigned one: this is a simulation).
    pub const VENDOR_ID: u32 = 0x0051_4F4C;
    /// Product code.
    pub const PRODUCT_CODE: u32 = 0x0402_0001;
    /// Revision number: major 1, minor 0.
    pub const REVISION: u32 = 0x0001_0000;
    /// Supported drive modes: bit 2 profile velocity (mode 3), bit 8 cyclic synchronous
    /// velocity (mode 9).
    pub const SUPPORTED_MODES: u32 = (1 << 2) | (1 << 8);
    /// Max motor speed (0x6080) and max profile velocity (0x607F) as delivered [rpm, units].
    pub const MAX_SPEED: u32 = 3000;
    /// Profile acceleration, deceleration and quick stop deceleration as delivered
    /// [velocity units / s].
    pub const ACCELERATION: u32 = 10_000;
}

/// The object dictionary.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ObjectDictionary {
    /// Sorted by (index, sub).
    entries: Vec<Entry>,
}

const RO: Access = Access::Ro;
const RW: Access = Access::Rw;
const WO: Access = Access::Wo;
const CONST: Access = Access::Const;

fn entry(index: u16, sub: u8, access: Access, size: u8, signed: bool, value: u32) -> Entry {
    let value = value & mask(size);
    Entry {
        index,
        sub,
        access,
        size,
        signed,
        mappable: false,
        value,
        default: value,
    }
}

fn mappable(mut e: Entry) -> Entry {
    e.mappable = true;
    e
}

/// A CiA 301 PDO mapping entry: index, sub-index, length in bits.
pub const fn map_entry(index: u16, sub: u8, bits: u8) -> u32 {
    ((index as u32) << 16) | ((sub as u32) << 8) | bits as u32
}

impl ObjectDictionary {
    /// The dictionary of a factory-new drive with node id `node`.
    pub fn factory(node: u8) -> ObjectDictionary {
        let n = u32::from(node);
        let invalid = 0x8000_0000u32;
        let mut t = vec![
            entry(
                object::DEVICE_TYPE,
                0,
                CONST,
                4,
                false,
                identity::DEVICE_TYPE,
            ),
            mappable(entry(object::ERROR_REGISTER, 0, RO, 1, false, 0)),
            entry(object::COB_ID_SYNC, 0, RW, 4, false, 0x80),
            entry(index::COB_ID_EMCY, 0, RW, 4, false, 0x80 + n),
            entry(object::CONSUMER_HEARTBEAT, 0, CONST, 1, false, 1),
            entry(object::CONSUMER_HEARTBEAT, 1, RW, 4, false, 0),
            entry(object::PRODUCER_HEARTBEAT, 0, RW, 2, false, 0),
            entry(object::IDENTITY, 0, CONST, 1, false, 4),
            entry(object::IDENTITY, 1, RO, 4, false, identity::VENDOR_ID),
            entry(object::IDENTITY, 2, RO, 4, false, identity::PRODUCT_CODE),
            entry(object::IDENTITY, 3, RO, 4, false, identity::REVISION),
            entry(object::IDENTITY, 4, RO, 4, false, n),
        ];
        // Predefined connection set (CiA 301) with the CiA 402 predefined mappings.
        let rpdo: [(u32, &[u32]); 4] = [
            (0x200 + n, &[map_entry(object::CONTROLWORD, 0, 16)]),
            (
                0x300 + n,
                &[
                    map_entry(object::CONTROLWORD, 0, 16),
                    map_entry(object::MODE_OF_OPERATION, 0, 8),
                ],
            ),
            (invalid | (0x400 + n), &[]),
            (invalid | (0x500 + n), &[]),
        ];
        let tpdo: [(u32, &[u32]); 4] = [
            (0x180 + n, &[map_entry(object::STATUSWORD, 0, 16)]),
            (
                0x280 + n,
                &[
                    map_entry(object::STATUSWORD, 0, 16),
                    map_entry(object::MODE_DISPLAY, 0, 8),
                ],
            ),
            (invalid | (0x380 + n), &[]),
            (invalid | (0x480 + n), &[]),
        ];
        for (k, (cob, map)) in (0u16..).zip(rpdo) {
            t.push(entry(object::RPDO_COMM + k, 0, CONST, 1, false, 5));
            t.push(entry(object::RPDO_COMM + k, 1, RW, 4, false, cob));
            t.push(entry(object::RPDO_COMM + k, 2, RW, 1, false, 0xFF));
            t.push(entry(object::RPDO_COMM + k, 5, RW, 2, false, 0));
            push_mapping(&mut t, object::RPDO_MAP + k, map);
        }
        for (k, (cob, map)) in (0u16..).zip(tpdo) {
            t.push(entry(object::TPDO_COMM + k, 0, CONST, 1, false, 5));
            t.push(entry(object::TPDO_COMM + k, 1, RW, 4, false, cob));
            t.push(entry(object::TPDO_COMM + k, 2, RW, 1, false, 0xFF));
            t.push(entry(object::TPDO_COMM + k, 3, RW, 2, false, 0));
            t.push(entry(object::TPDO_COMM + k, 5, RW, 2, false, 0));
            push_mapping(&mut t, object::TPDO_MAP + k, map);
        }
        t.extend([
            entry(index::PASSWORD, 0, WO, 4, false, 0),
            entry(object::ABORT_CONNECTION_OPTION, 0, RW, 2, true, 1),
            mappable(entry(object::ERROR_CODE, 0, RO, 2, false, 0)),
            mappable(entry(object::CONTROLWORD, 0, RW, 2, false, 0)),
            mappable(entry(object::STATUSWORD, 0, RO, 2, false, 0)),
            entry(object::QUICK_STOP_OPTION, 0, RW, 2, true, 2),
            entry(index::FAULT_REACTION_OPTION, 0, RW, 2, true, 2),
            mappable(entry(object::MODE_OF_OPERATION, 0, RW, 1, true, 0)),
            mappable(entry(object::MODE_DISPLAY, 0, RO, 1, true, 0)),
            mappable(entry(object::VELOCITY_ACTUAL, 0, RO, 4, true, 0)),
            entry(index::VELOCITY_WINDOW, 0, RW, 2, false, 20),
            mappable(entry(
                object::MAX_PROFILE_VELOCITY,
                0,
                RW,
                4,
                false,
                identity::MAX_SPEED,
            )),
            entry(
                object::MAX_MOTOR_SPEED,
                0,
                RW,
                4,
                false,
                identity::MAX_SPEED,
            ),
            mappable(entry(
                object::PROFILE_ACCELERATION,
                0,
                RW,
                4,
                false,
                identity::ACCELERATION,
            )),
            mappable(entry(
                object::PROFILE_DECELERATION,
                0,
                RW,
                4,
                false,
                identity::ACCELERATION,
            )),
            mappable(entry(
                object::QUICK_STOP_DECELERATION,
                0,
                RW,
                4,
                false,
                identity::ACCELERATION,
            )),
            mappable(entry(object::TARGET_VELOCITY, 0, RW, 4, true, 0)),
            entry(
                object::SUPPORTED_DRIVE_MODES,
                0,
                CONST,
                4,
                false,
                identity::SUPPORTED_MODES,
            ),
        ]);
        t.sort_by_key(|e| (e.index, e.sub));
        ObjectDictionary { entries: t }
    }

    /// Every entry, sorted by index and sub-index.
    pub fn entries(&self) -> &[Entry] {
        &self.entries
    }

    fn position(&self, index: u16, sub: u8) -> Result<usize, u32> {
        self.entries
            .binary_search_by_key(&(index, sub), |e| (e.index, e.sub))
            .map_err(|_| {
                if self.has_index(index) {
                    sdo::ABORT_NO_SUB
                } else {
                    sdo::ABORT_NO_OBJECT
                }
            })
    }

    /// The entry, or the SDO abort code for its absence (0x06020000 no such object,
    /// 0x06090011 no such sub-index).
    pub fn entry(&self, index: u16, sub: u8) -> Result<&Entry, u32> {
        let i = self.position(index, sub)?;
        self.entries.get(i).ok_or(sdo::ABORT_NO_OBJECT)
    }

    /// The object exists (with any sub-index).
    pub fn has_index(&self, index: u16) -> bool {
        let i = self.entries.partition_point(|e| e.index < index);
        self.entries.get(i).is_some_and(|e| e.index == index)
    }

    /// The raw value.
    pub fn get(&self, index: u16, sub: u8) -> Option<u32> {
        self.entry(index, sub).ok().map(|e| e.value)
    }

    /// The value, sign-extended for INTEGERn objects (0 for a missing one).
    pub fn get_i64(&self, index: u16, sub: u8) -> i64 {
        self.entry(index, sub).map(|e| e.as_i64()).unwrap_or(0)
    }

    /// Stores a value (masked to the size) without any check: the drive's own writes.
    pub fn set(&mut self, index: u16, sub: u8, value: u32) {
        if let Some(e) = self
            .position(index, sub)
            .ok()
            .and_then(|i| self.entries.get_mut(i))
        {
            e.value = value & e.mask();
        }
    }

    /// Changes the value a reset restores (commissioning: stored parameters).
    pub fn set_default(&mut self, index: u16, sub: u8, value: u32) {
        if let Some(e) = self
            .position(index, sub)
            .ok()
            .and_then(|i| self.entries.get_mut(i))
        {
            e.default = value & e.mask();
        }
    }

    /// Restores the defaults of the objects with an index in `lo..=hi`.
    pub fn restore(&mut self, lo: u16, hi: u16) {
        for e in self.entries.iter_mut() {
            if (lo..=hi).contains(&e.index) {
                e.value = e.default;
            }
        }
    }
}

fn push_mapping(t: &mut Vec<Entry>, index: u16, map: &[u32]) {
    t.push(entry(index, 0, RW, 1, false, map.len() as u32));
    for sub in 1..=8u8 {
        let v = map.get(usize::from(sub) - 1).copied().unwrap_or(0);
        t.push(entry(index, sub, RW, 4, false, v));
    }
}

/// CAN-IDs CiA 301 (7.3.5) reserves: no PDO or EMCY may use them.
pub fn restricted_can_id(id: u32) -> bool {
    matches!(id, 0x000..=0x07F | 0x101..=0x180 | 0x581..=0x5FF | 0x601..=0x67F | 0x6E0..=0x6FF | 0x701..=0x7FF)
}

/// The checks of a value that need nothing but the value: the object's value range. The
/// checks that depend on the drive's state (PDO rules) are the drive's.
pub fn check_range(e: &Entry, value: u32) -> Result<(), u32> {
    let v = signed_value(value, e.size, e.signed);
    let ok = match (e.index, e.sub) {
        (object::MODE_OF_OPERATION, 0) => matches!(v, 0 | 3 | 9),
        (object::ABORT_CONNECTION_OPTION, 0) => (0..=3).contains(&v),
        (object::QUICK_STOP_OPTION, 0) => (0..=8).contains(&v),
        (index::FAULT_REACTION_OPTION, 0) => (0..=4).contains(&v),
        // bits 31-24 reserved, node id 0 (entry not used) or 1..=127
        (object::CONSUMER_HEARTBEAT, 1) => value >> 24 == 0 && (value >> 16) & 0xFF <= 127,
        // this drive neither produces SYNC (bit 30) nor uses 29-bit ids (bit 29)
        (object::COB_ID_SYNC, 0) => value & 0x7FFF_F800 == 0,
        (0x1400..=0x1403, 2) => matches!(value, 0..=240 | 0xFE | 0xFF),
        // 0xFC, 0xFD (RTR only) are not supported
        (0x1800..=0x1803, 2) => matches!(value, 0..=240 | 0xFE | 0xFF),
        (0x1600..=0x1603 | 0x1A00..=0x1A03, 0) => value <= 8,
        _ => true,
    };
    if ok {
        Ok(())
    } else {
        Err(sdo::ABORT_RANGE)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_is_sorted_without_duplicates_and_sizes_are_cia_sizes() {
        let od = ObjectDictionary::factory(1);
        for w in od.entries().windows(2) {
            assert!((w[0].index, w[0].sub) < (w[1].index, w[1].sub), "{w:?}");
        }
        for e in od.entries() {
            assert!(matches!(e.size, 1 | 2 | 4), "{e:?}");
            assert_eq!(e.value, e.default);
            assert_eq!(e.value & !e.mask(), 0);
        }
    }

    #[test]
    fn signed_objects_sign_extend() {
        let mut od = ObjectDictionary::factory(1);
        od.set(object::TARGET_VELOCITY, 0, (-5i32) as u32);
        assert_eq!(od.get_i64(object::TARGET_VELOCITY, 0), -5);
        od.set(object::MODE_OF_OPERATION, 0, 0xFF);
        assert_eq!(od.get_i64(object::MODE_OF_OPERATION, 0), -1);
        assert_eq!(od.get(object::MODE_OF_OPERATION, 0), Some(0xFF));
    }

    #[test]
    fn missing_objects_and_sub_indices_have_their_own_codes() {
        let od = ObjectDictionary::factory(1);
        assert_eq!(od.entry(0x1234, 0), Err(sdo::ABORT_NO_OBJECT));
        assert_eq!(od.entry(object::IDENTITY, 5), Err(sdo::ABORT_NO_SUB));
        assert_eq!(od.entry(object::RPDO_COMM, 3), Err(sdo::ABORT_NO_SUB));
        assert!(od.entry(object::TPDO_COMM, 3).is_ok());
    }
}
