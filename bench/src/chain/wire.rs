//! The bytes every transport carries, and what the sink and the source hand back.
//!
//! Messages are whole 64-bit words (every size below is a multiple of 8 bytes), so that the
//! iceoryx2 services carry `[u64]` slices written in place and the sockets carry the very same
//! bytes. The first four words are the project's `Header` (seq, epoch, stamp_ns, origin_ns);
//! a relay's message carries in word 4 the stamp of the message it was made from, so that the
//! sink sees every hop's publish time.

use qolo_msg::{DriveCommand, Header, Intent, TorsoSample, AUTH_TAG_LEN, CHANNELS};
use std::mem::size_of;

/// Word of the sequence number (+1 per message of a publisher; [`STOP`] ends the run).
pub const SEQ: usize = 0;
/// Word of the publisher's epoch.
pub const EPOCH: usize = 1;
/// Word of the publish stamp [ns, CLOCK_MONOTONIC].
pub const STAMP: usize = 2;
/// Word of the origin stamp: the torso message's stamp, carried down the chain.
pub const ORIGIN: usize = 3;
/// Word of a relay's message holding the stamp of its input.
pub const PREV: usize = 4;
/// Sequence number of the message that ends the run; every stage forwards it.
pub const STOP: u64 = u64::MAX;

const fn align_up(x: usize, to: usize) -> usize {
    x.div_ceil(to) * to
}

/// Size [bytes] of a `TorsoSample` with `channels` channels, laid out as `#[repr(C)]` lays
/// out the real one: per channel an i32 raw code, an f64 voltage, an f64 pressure and a u8
/// fault code, around the fixed header, validity mask, ADC status and seal.
pub const fn torso_bytes(channels: usize) -> usize {
    let mut at = size_of::<Header>();
    at += 4 * channels; // raw_code: [i32; N]
    at = align_up(at, 8) + 8 * channels; // voltage_mv: [f64; N]
    at += 8 * channels; // pressure: [f64; N]
    at = align_up(at, 2) + 2; // valid_mask: u16
    at += channels; // channel_fault: [u8; N]
    at += 1; // adc_status: u8
    at += AUTH_TAG_LEN; // auth_tag
    align_up(at, 8) // the struct's alignment (f64, u64)
}

/// Size of the intent message [bytes] (`qolo_msg::Intent`).
pub const INTENT_BYTES: usize = size_of::<Intent>();
/// Size of the drive command [bytes] (`qolo_msg::DriveCommand`).
pub const DRIVE_BYTES: usize = size_of::<DriveCommand>();

const _: () = {
    assert!(size_of::<Header>() == 8 * PREV);
    assert!(torso_bytes(CHANNELS) == size_of::<TorsoSample>());
    assert!(INTENT_BYTES.is_multiple_of(8) && DRIVE_BYTES.is_multiple_of(8));
    assert!(INTENT_BYTES > 8 * (PREV + 1) && DRIVE_BYTES > 8 * (PREV + 1));
};

/// Channel counts the bench knows.
pub const CHANNEL_CHOICES: [usize; 3] = [10, 32, 64];

/// Words of the message each stage publishes: [source (torso), relay1 (intent), relay2
/// (drive command)].
pub fn words(channels: usize) -> [usize; 3] {
    [torso_bytes(channels) / 8, INTENT_BYTES / 8, DRIVE_BYTES / 8]
}

/// What the sink keeps of one message: the origin stamp, relay1's and relay2's publish
/// stamps and its own receive time [ns].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Record {
    /// The source's stamp.
    pub origin: u64,
    /// relay1's publish stamp.
    pub relay1: u64,
    /// relay2's publish stamp.
    pub relay2: u64,
    /// The sink's receive time.
    pub received: u64,
}

impl Record {
    /// Reads what the sink received, stamped `received`.
    pub fn of(drive: &[u64], received: u64) -> Record {
        Record {
            origin: drive[ORIGIN],
            relay1: drive[PREV],
            relay2: drive[STAMP],
            received,
        }
    }
}

/// Little-endian bytes of `words` (what a child hands its parent through its stdout).
pub fn to_bytes(words: impl IntoIterator<Item = u64>) -> Vec<u8> {
    words.into_iter().flat_map(u64::to_le_bytes).collect()
}

/// The words of [`to_bytes`]; a trailing partial word is dropped.
pub fn from_bytes(bytes: &[u8]) -> Vec<u64> {
    bytes
        .chunks_exact(8)
        .map(|c| {
            let mut w = [0u8; 8];
            w.copy_from_slice(c);
            u64::from_le_bytes(w)
        })
        .collect()
}

/// The sink's records as words, four each.
pub fn records_to_bytes(records: &[Record]) -> Vec<u8> {
    to_bytes(
        records
            .iter()
            .flat_map(|r| [r.origin, r.relay1, r.relay2, r.received]),
    )
}

/// The records of [`records_to_bytes`].
pub fn records_from_bytes(bytes: &[u8]) -> Vec<Record> {
    from_bytes(bytes)
        .chunks_exact(4)
        .map(|w| Record {
            origin: w[0],
            relay1: w[1],
            relay2: w[2],
            received: w[3],
        })
        .collect()
}
