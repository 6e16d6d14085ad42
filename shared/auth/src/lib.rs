//! Only the supervisor moves the wheels.
//!
//! Any process on the machine can open `qolo/safety/drive` (or the brake line) and publish on
//! it: the transport cannot tell who sends. So the supervisor seals every command with an
//! HMAC-SHA256 tag over the whole message under a key that is handed, per boot (or per `qolo
//! up`), only to the supervisor and to the command's consumers (the motor process, the
//! brake line). A consumer acts only on samples that [`Gate`] admits: authentic, and newer
//! than the last one it admitted, so a forged, edited or replayed command moves nothing.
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
use qolo_msg::{DriveCommand, Header, SimBrake, AUTH_TAG_LEN};
use sha2::Sha256;
use std::fmt;

/// Length of the command key [bytes].
pub const KEY_LEN: usize = 32;

/// Name of the key file in a credentials directory (systemd's `LoadCredential=` name).
pub const KEY_NAME: &str = "qolo-command-key";

/// The secret that makes a command authentic. Never printed.
#[derive(Clone, PartialEq, Eq)]
pub struct CommandKey([u8; KEY_LEN]);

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
        Ok(CommandKey(bytes))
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
        self.0.iter().map(|b| format!("{b:02x}")).collect()
    }

    fn mac(&self, msg: &impl Sealed) -> Hmac<Sha256> {
        // new_from_slice fails only for key lengths HMAC cannot take; it takes every length.
        let mut mac = match Hmac::<Sha256>::new_from_slice(&self.0) {
            Ok(m) => m,
            Err(_) => unreachable_key(),
        };
        // The service name separates domains: a brake tag is no drive tag.
        mac.update(msg.domain().as_bytes());
        mac.update(&[0]);
        msg.feed(&mut |bytes| mac.update(bytes));
        mac
    }

    /// Seals `msg`: writes its tag over every other field, header included.
    pub fn seal<T: Sealed>(&self, msg: &mut T) {
        let tag = self.mac(msg).finalize().into_bytes();
        let out = msg.tag_mut();
        for (dst, src) in out.iter_mut().zip(tag.iter()) {
            *dst = *src;
        }
    }

    /// The tag of `msg` was made with this key over exactly these field values (checked in
    /// constant time).
    pub fn authentic<T: Sealed>(&self, msg: &T) -> bool {
        self.mac(msg).verify_truncated_left(msg.tag()).is_ok()
    }
}

#[cold]
fn unreachable_key() -> ! {
    // HMAC accepts keys of any length (RFC 2104 section 2); there is no way here.
    std::process::abort()
}

/// A message that carries a tag over its fields.
pub trait Sealed {
    /// The service the message travels on (separates the tags of different services).
    fn domain(&self) -> &'static str;
    /// Hands every field except the tag to `f`, in a fixed order and encoding (little-endian),
    /// so that padding and layout never enter the tag.
    fn feed(&self, f: &mut dyn FnMut(&[u8]));
    /// The tag.
    fn tag(&self) -> &[u8; AUTH_TAG_LEN];
    /// The tag, for sealing.
    fn tag_mut(&mut self) -> &mut [u8; AUTH_TAG_LEN];
    /// The header (for [`Gate`]'s order checks).
    fn header(&self) -> &Header;
}

fn feed_header(h: &Header, f: &mut dyn FnMut(&[u8])) {
    f(&h.seq.to_le_bytes());
    f(&h.epoch.to_le_bytes());
    f(&h.stamp_ns.to_le_bytes());
    f(&h.origin_ns.to_le_bytes());
}

impl Sealed for DriveCommand {
    fn domain(&self) -> &'static str {
        <DriveCommand as qolo_msg::Topic>::SERVICE
    }
    fn feed(&self, f: &mut dyn FnMut(&[u8])) {
        feed_header(&self.header, f);
        f(&self.v_mps.to_le_bytes());
        f(&self.omega_radps.to_le_bytes());
        f(&[self.mode, u8::from(self.brake_release)]);
    }
    fn tag(&self) -> &[u8; AUTH_TAG_LEN] {
        &self.auth_tag
    }
    fn tag_mut(&mut self) -> &mut [u8; AUTH_TAG_LEN] {
        &mut self.auth_tag
    }
    fn header(&self) -> &Header {
        &self.header
    }
}

impl Sealed for SimBrake {
    fn domain(&self) -> &'static str {
        <SimBrake as qolo_msg::Topic>::SERVICE
    }
    fn feed(&self, f: &mut dyn FnMut(&[u8])) {
        feed_header(&self.header, f);
        f(&[u8::from(self.release)]);
    }
    fn tag(&self) -> &[u8; AUTH_TAG_LEN] {
        &self.auth_tag
    }
    fn tag_mut(&mut self) -> &mut [u8; AUTH_TAG_LEN] {
        &mut self.auth_tag
    }
    fn header(&self) -> &Header {
        &self.header
    }
}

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
        let h = msg.header();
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

#[cfg(test)]
mod tests;
