//! PDOs from the drive's own mapping objects: reading a mapping, packing a TPDO, unpacking an
//! RPDO, and the per-PDO run-time state (SYNC counters, last transmission, buffered data).

use crate::od::ObjectDictionary;
use qolo_wheelbus::cia402::pdo::COB_ID_INVALID;

/// Number of RPDOs and of TPDOs.
pub const COUNT: usize = 4;

/// A COB-ID with bit 31 set: the PDO does not exist.
pub const COB_INVALID: u32 = COB_ID_INVALID;

/// One mapped object: index, sub-index, length in bits.
pub type Mapped = (u16, u8, u8);

/// A PDO's mapping as it stands in 0x1600+n / 0x1A00+n.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Mapping {
    entries: [Mapped; 8],
    count: usize,
}

impl Mapping {
    /// Reads mapping object `index` (sub 0 count, 1..=8 entries).
    pub fn read(od: &ObjectDictionary, index: u16) -> Mapping {
        let mut m = Mapping::default();
        let count = od.get(index, 0).unwrap_or(0).min(8) as usize;
        for (slot, sub) in m.entries.iter_mut().zip(1..=count as u8) {
            let e = od.get(index, sub).unwrap_or(0);
            *slot = ((e >> 16) as u16, (e >> 8) as u8, e as u8);
        }
        m.count = count;
        m
    }

    /// The mapped objects.
    pub fn iter(&self) -> impl Iterator<Item = Mapped> + '_ {
        self.entries.iter().take(self.count).copied()
    }

    /// The PDO's length [bytes] (entries are whole bytes here).
    pub fn bytes(&self) -> usize {
        self.iter().map(|(_, _, bits)| usize::from(bits / 8)).sum()
    }
}

/// A PDO's data: up to 8 bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Data {
    /// Bytes (past `len`: zero).
    pub bytes: [u8; 8],
    /// Length.
    pub len: u8,
}

impl Data {
    /// The valid bytes.
    pub fn as_slice(&self) -> &[u8] {
        self.bytes.get(..usize::from(self.len)).unwrap_or(&[])
    }

    /// From a frame's payload (at most 8 bytes).
    pub fn from_slice(b: &[u8]) -> Data {
        let mut d = Data::default();
        for (slot, v) in d.bytes.iter_mut().zip(b) {
            *slot = *v;
        }
        d.len = b.len().min(8) as u8;
        d
    }
}

/// Packs the mapped objects' values little endian, in mapping order.
pub fn pack(od: &ObjectDictionary, m: &Mapping) -> Data {
    let mut d = Data::default();
    let mut at = 0usize;
    for (index, sub, bits) in m.iter() {
        let v = od.get(index, sub).unwrap_or(0).to_le_bytes();
        for b in v.iter().take(usize::from(bits / 8)) {
            if let Some(slot) = d.bytes.get_mut(at) {
                *slot = *b;
                at += 1;
            }
        }
    }
    d.len = at.min(8) as u8;
    d
}

/// The mapped objects' values in `data` (which has the mapping's length), little endian.
pub fn unpack<'a>(m: &'a Mapping, data: &'a [u8]) -> impl Iterator<Item = (u16, u8, u32)> + 'a {
    let mut at = 0usize;
    m.iter().map(move |(index, sub, bits)| {
        let n = usize::from(bits / 8);
        let mut v = [0u8; 4];
        for (slot, b) in v.iter_mut().zip(data.iter().skip(at).take(n)) {
            *slot = *b;
        }
        at += n;
        (index, sub, u32::from_le_bytes(v))
    })
}

/// The PDO exists (COB-ID bit 31 clear).
pub fn valid(cob_id: u32) -> bool {
    cob_id & COB_ID_INVALID == 0
}

/// Run-time state of one RPDO.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Rpdo {
    /// Data of a synchronous RPDO waiting for the next SYNC.
    pub pending: Option<Data>,
    /// Last correct reception (deadline monitoring, 0x1400+n:5).
    pub last_rx_ns: Option<u64>,
}

/// Run-time state of one TPDO.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Tpdo {
    /// SYNCs counted towards the next transmission (types 1..=240).
    pub syncs: u8,
    /// What was last sent, and when.
    pub last: Option<(Data, u64)>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::od::map_entry;
    use qolo_wheelbus::cia402::object;

    #[test]
    fn pack_and_unpack_follow_the_mapping_little_endian() {
        let mut od = ObjectDictionary::factory(1);
        let map = object::TPDO_MAP + 2;
        od.set(map, 1, map_entry(object::VELOCITY_ACTUAL, 0, 32));
        od.set(map, 2, map_entry(object::STATUSWORD, 0, 16));
        od.set(map, 3, map_entry(object::MODE_DISPLAY, 0, 8));
        od.set(map, 0, 3);
        od.set(object::VELOCITY_ACTUAL, 0, (-2i32) as u32);
        od.set(object::STATUSWORD, 0, 0x1237);
        od.set(object::MODE_DISPLAY, 0, 9);
        let m = Mapping::read(&od, map);
        assert_eq!(m.bytes(), 7);
        let d = pack(&od, &m);
        assert_eq!(d.as_slice(), &[0xFE, 0xFF, 0xFF, 0xFF, 0x37, 0x12, 0x09]);
        let back: Vec<_> = unpack(&m, d.as_slice()).collect();
        assert_eq!(
            back,
            [
                (object::VELOCITY_ACTUAL, 0, 0xFFFF_FFFE),
                (object::STATUSWORD, 0, 0x1237),
                (object::MODE_DISPLAY, 0, 9)
            ]
        );
    }
}
