//! Only the supervisor moves the wheels, and only our sensors, intent and motor feed it.
//!
//! Any process on the machine can open `qolo/safety/drive` (or the brake line, or take the
//! slot of a dead producer) and publish: the transport cannot tell who sends. So every
//! producer on the control path seals each sample with an HMAC-SHA256 tag over the whole
//! message under a key that is handed, per boot (or per `qolo up`), only to the control
//! processes. A consumer acts only on samples that [`Gate`] admits: authentic, and newer than
//! the last one it admitted, so a forged, edited or replayed sample counts as nothing: a
//! command moves nothing, an input is as good as missing (stale).
//!
//! Pure: no I/O, no clock. Loading the key is the runtime's job (`qolo-mesh`).
#![forbid(unsafe_code)]
#![deny(missing_docs)]
#![cfg_attr(
    not(test),
    deny(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::panic,
        clippy::indexing_slicing
    )
)]

use hmac::{Hmac, Mac};
use qolo_msg::{
    DriveCommand, Intent, SafetyStatus, SimBrake, Switches, Topic, TorsoSample, WheelState,
    AUTH_TAG_LEN,
};
use sha2::Sha256;
use std::fmt;

/// Length of the command key [bytes].
pub const KEY_LEN: usize = 32;

/// Name of the key file in a credentials directory (systemd's `LoadCredential=` name).
pub const KEY_NAME: &str = "qolo-command-key";

/// The secret that makes a command authentic. Never printed.
#[derive(Clone)]
pub struct CommandKey {
    bytes: [u8; KEY_LEN],
    /// HMAC with the key already absorbed: each message then costs only its own blocks.
    keyed: Hmac<Sha256>,
}

impl PartialEq for CommandKey {
    fn eq(&self, other: &Self) -> bool {
        self.bytes == other.bytes
    }
}

impl Eq for CommandKey {}

impl fmt::Debug for CommandKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("CommandKey(..)")
    }
}

/// What is wrong with a key file's content.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum KeyError {
    /// Not 64 hexadecimal digits.
    Format,
    /// All zero: a file that was never written.
    Zero,
}

impl fmt::Display for KeyError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            KeyError::Format => write!(f, "must be {} hexadecimal digits", 2 * KEY_LEN),
            KeyError::Zero => f.write_str("is all zeros"),
        }
    }
}

impl std::error::Error for KeyError {}

impl CommandKey {
    /// A key from its bytes (fresh randomness from the launcher).
    pub fn from_bytes(bytes: [u8; KEY_LEN]) -> Result<CommandKey, KeyError> {
        if bytes == [0; KEY_LEN] {
            return Err(KeyError::Zero);
        }
        // new_from_slice fails only for key lengths HMAC cannot take; it takes every length.
        let keyed = Hmac::<Sha256>::new_from_slice(&bytes).map_err(|_| KeyError::Format)?;
        Ok(CommandKey { bytes, keyed })
    }

    /// Parses the key file's text: 64 hexadecimal digits, surrounding white space ignored.
    pub fn from_hex(text: &str) -> Result<CommandKey, KeyError> {
        let text = text.trim().as_bytes();
        if text.len() != 2 * KEY_LEN {
            return Err(KeyError::Format);
        }
        let mut bytes = [0u8; KEY_LEN];
        for (b, pair) in bytes.iter_mut().zip(text.chunks_exact(2)) {
            let digit = |c: u8| (c as char).to_digit(16).ok_or(KeyError::Format);
            let (hi, lo) = match pair {
                [hi, lo] => (digit(*hi)?, digit(*lo)?),
                _ => return Err(KeyError::Format),
            };
            *b = (hi * 16 + lo) as u8;
        }
        CommandKey::from_bytes(bytes)
    }

    /// The key file's text.
    pub fn to_hex(&self) -> String {
        self.bytes.iter().map(|b| format!("{b:02x}")).collect()
    }

    /// The MAC of `msg` so far: the service name, a zero byte, then every field but the tag.
    /// None only for a message shape the contract does not have.
    fn mac<T: Sealed>(&self, msg: &T) -> Option<Hmac<Sha256>> {
        let mut mac = self.keyed.clone();
        // The service name separates domains: a brake tag is no drive tag.
        mac.update(T::SERVICE.as_bytes());
        mac.update(&[0]);
        feed::feed(msg, &mut |bytes| mac.update(bytes)).ok()?;
        Some(mac)
    }

    /// Seals `msg`: writes its tag over every other field, header included. (A message that
    /// cannot be fed keeps a zero tag, which no key makes: it is then never authentic.)
    pub fn seal<T: Sealed>(&self, msg: &mut T) {
        let tag = self.mac(msg).map(|m| m.finalize().into_bytes());
        let out = msg.tag_mut();
        *out = [0; AUTH_TAG_LEN];
        if let Some(tag) = tag {
            for (dst, src) in out.iter_mut().zip(tag.iter()) {
                *dst = *src;
            }
        }
    }

    /// The tag of `msg` was made with this key over exactly these field values (checked in
    /// constant time).
    pub fn authentic<T: Sealed>(&self, msg: &T) -> bool {
        self.mac(msg)
            .is_some_and(|m| m.verify_truncated_left(msg.tag()).is_ok())
    }
}

/// A message of the contract that carries a tag (field `auth_tag`) over all its other
/// fields. Which fields, in which order and encoding, comes from its `Serialize` derive
/// (`feed`): declaration order, little-endian, bools as one byte.
pub trait Sealed: Topic {
    /// The tag.
    fn tag(&self) -> &[u8; AUTH_TAG_LEN];
    /// The tag, for sealing.
    fn tag_mut(&mut self) -> &mut [u8; AUTH_TAG_LEN];
}

macro_rules! sealed {
    ($($ty:ty),*) => {
        $(impl Sealed for $ty {
            fn tag(&self) -> &[u8; AUTH_TAG_LEN] {
                &self.auth_tag
            }
            fn tag_mut(&mut self) -> &mut [u8; AUTH_TAG_LEN] {
                &mut self.auth_tag
            }
        })*
    };
}

// The control path: every stream a control process acts on.
sealed!(
    TorsoSample,
    Switches,
    Intent,
    DriveCommand,
    SafetyStatus,
    WheelState,
    SimBrake
);

/// Why a command was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// The tag does not match: not made with the key, or a field was changed.
    Forged,
    /// Authentic, but not newer than the last admitted command: a copy played back.
    Replayed,
}

/// The consumer's side: admits authentic commands, each newer than the one before.
///
/// "Newer" is by stamp (CLOCK_MONOTONIC, which every process shares) and, within one
/// publisher run (epoch), by seq. A restarted supervisor (new epoch, later stamp) is admitted
/// at once; an old run's command played back is not.
#[derive(Debug, Clone)]
pub struct Gate {
    key: CommandKey,
    /// (epoch, seq, stamp_ns) of the last admitted command.
    last: Option<(u64, u64, u64)>,
    forged: u32,
    replayed: u32,
}

impl Gate {
    /// A gate for commands sealed with `key`.
    pub fn new(key: CommandKey) -> Gate {
        Gate {
            key,
            last: None,
            forged: 0,
            replayed: 0,
        }
    }

    /// Admits `msg` or says why not (and counts it).
    pub fn admit<T: Sealed>(&mut self, msg: &T) -> Result<(), Refusal> {
        if !self.key.authentic(msg) {
            self.forged = self.forged.saturating_add(1);
            return Err(Refusal::Forged);
        }
        let h = Topic::header(msg);
        let newer = match self.last {
            None => true,
            Some((epoch, seq, stamp)) if epoch == h.epoch => h.seq > seq && h.stamp_ns >= stamp,
            Some((_, _, stamp)) => h.stamp_ns > stamp,
        };
        if !newer {
            self.replayed = self.replayed.saturating_add(1);
            return Err(Refusal::Replayed);
        }
        self.last = Some((h.epoch, h.seq, h.stamp_ns));
        Ok(())
    }

    /// Commands refused so far: forged (or edited), and replayed.
    pub fn refused(&self) -> (u32, u32) {
        (self.forged, self.replayed)
    }
}

mod feed;

#[cfg(test)]
mod tests;
