//! The CAN frame and the bus trait every backend implements (sim bus, SocketCAN).

use std::fmt;

/// One classic CAN data frame.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CanFrame {
    /// 11-bit (or 29-bit when `extended`) identifier.
    pub id: u32,
    /// 29-bit identifier.
    pub extended: bool,
    /// Data length 0..=8.
    pub len: u8,
    /// Payload; bytes past `len` are zero.
    pub data: [u8; 8],
}

impl CanFrame {
    /// A standard-id frame; data longer than 8 bytes is refused.
    pub fn new(id: u32, data: &[u8]) -> Option<CanFrame> {
        if data.len() > 8 || id > 0x7FF {
            return None;
        }
        let mut d = [0u8; 8];
        d.get_mut(..data.len())?.copy_from_slice(data);
        Some(CanFrame {
            id,
            extended: false,
            len: data.len() as u8,
            data: d,
        })
    }

    /// A 29-bit-id frame; data longer than 8 bytes or an id over 29 bits is refused.
    pub fn new_extended(id: u32, data: &[u8]) -> Option<CanFrame> {
        if id > 0x1FFF_FFFF {
            return None;
        }
        let mut f = CanFrame::new(0, data)?;
        f.id = id;
        f.extended = true;
        Some(f)
    }

    /// The valid payload bytes.
    pub fn payload(&self) -> &[u8] {
        self.data.get(..usize::from(self.len.min(8))).unwrap_or(&[])
    }
}

/// What a receive returns: a data frame, or an error frame of the controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Received {
    /// A data frame.
    Frame(CanFrame),
    /// A SocketCAN error frame: its error class bits (the id without the error flag) and data.
    Error {
        /// Error class (linux/can/error.h).
        class: u32,
        /// Details per class.
        data: [u8; 8],
    },
}

/// What went wrong on the bus, in terms generic code can react to.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BusError {
    /// The transmit queue is full; the frame was not sent.
    WouldBlock,
    /// The interface is down or bus-off.
    Down(String),
    /// Anything else from the backend.
    Other(String),
}

impl fmt::Display for BusError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BusError::WouldBlock => write!(f, "transmit queue full"),
            BusError::Down(s) => write!(f, "bus down: {s}"),
            BusError::Other(s) => write!(f, "bus error: {s}"),
        }
    }
}

/// A CAN bus: send a frame, receive without blocking.
pub trait CanBus {
    /// Queues one frame for transmission.
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError>;
    /// The next received frame or error frame, if any, without blocking.
    fn try_recv(&mut self) -> Result<Option<Received>, BusError>;
}

/// Frames produced by one cycle; fixed capacity, no allocation.
#[derive(Debug, Clone, Default)]
pub struct FrameBuf {
    frames: [CanFrame; 12],
    len: usize,
}

impl FrameBuf {
    /// Appends a frame; a full buffer drops it and returns false.
    pub fn push(&mut self, f: CanFrame) -> bool {
        match self.frames.get_mut(self.len) {
            Some(slot) => {
                *slot = f;
                self.len += 1;
                true
            }
            None => false,
        }
    }

    /// The frames, in transmit order.
    pub fn as_slice(&self) -> &[CanFrame] {
        self.frames.get(..self.len).unwrap_or(&[])
    }

    /// Iterates over the frames.
    pub fn iter(&self) -> core::slice::Iter<'_, CanFrame> {
        self.as_slice().iter()
    }

    /// Empties the buffer.
    pub fn clear(&mut self) {
        self.len = 0;
    }
}
