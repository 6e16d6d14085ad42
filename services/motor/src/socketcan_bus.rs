//! The real backend of [`CanBus`]: a raw SocketCAN socket on an interface (`can0` on the
//! device, `vcan0` in tests), non-blocking, with error frames enabled so that the controller's
//! state changes (warning, passive, bus-off, restarted) reach the driver.

use crate::bus::{BusError, CanBus, CanFrame, Received};
use socketcan::{CanSocket, EmbeddedFrame, ExtendedId, Socket, SocketOptions, StandardId};
use std::io;

const CAN_EFF_FLAG: u32 = 0x8000_0000;
const CAN_RTR_FLAG: u32 = 0x4000_0000;
const CAN_ERR_FLAG: u32 = 0x2000_0000;
const CAN_EFF_MASK: u32 = 0x1FFF_FFFF;
const CAN_SFF_MASK: u32 = 0x7FF;

/// A SocketCAN raw socket bound to one interface.
pub struct SocketCanBus {
    socket: CanSocket,
    interface: String,
}

fn classify(interface: &str, e: io::Error) -> BusError {
    match e.raw_os_error() {
        Some(libc_errno::EAGAIN) | Some(libc_errno::ENOBUFS) => BusError::WouldBlock,
        Some(libc_errno::ENETDOWN) | Some(libc_errno::ENXIO) | Some(libc_errno::ENODEV) => {
            BusError::Down(format!("{interface}: {e}"))
        }
        _ => BusError::Other(format!("{interface}: {e}")),
    }
}

/// The errno values this backend tells apart (Linux, all architectures we build for).
mod libc_errno {
    pub const ENXIO: i32 = 6;
    pub const EAGAIN: i32 = 11;
    pub const ENODEV: i32 = 19;
    pub const ENETDOWN: i32 = 100;
    pub const ENOBUFS: i32 = 105;
}

impl SocketCanBus {
    /// Opens `interface`; the error names the interface and what to do.
    pub fn open(interface: &str) -> Result<SocketCanBus, String> {
        let socket = CanSocket::open(interface).map_err(|e| {
            format!(
                "cannot open CAN interface {interface:?}: {e} (is it up? `ip link show {interface}`; \
                 on the device systemd-networkd brings it up from deploy/networkd/)"
            )
        })?;
        socket
            .set_nonblocking(true)
            .map_err(|e| format!("{interface}: cannot make the socket non-blocking: {e}"))?;
        socket
            .set_error_filter_accept_all()
            .map_err(|e| format!("{interface}: cannot enable error frames: {e}"))?;
        Ok(SocketCanBus {
            socket,
            interface: interface.to_string(),
        })
    }

    /// The interface name.
    pub fn interface(&self) -> &str {
        &self.interface
    }
}

impl std::os::fd::AsRawFd for SocketCanBus {
    fn as_raw_fd(&self) -> std::os::fd::RawFd {
        self.socket.as_raw_fd()
    }
}

impl CanBus for SocketCanBus {
    fn send(&mut self, f: &CanFrame) -> Result<(), BusError> {
        let frame = if f.extended {
            ExtendedId::new(f.id).and_then(|id| socketcan::CanFrame::new(id, f.payload()))
        } else {
            u16::try_from(f.id)
                .ok()
                .and_then(StandardId::new)
                .and_then(|id| socketcan::CanFrame::new(id, f.payload()))
        }
        .ok_or_else(|| BusError::Other(format!("frame id {:#x} is not valid", f.id)))?;
        self.socket
            .write_frame(&frame)
            .map_err(|e| classify(&self.interface, e))
    }

    fn try_recv(&mut self) -> Result<Option<Received>, BusError> {
        let raw = match self.socket.read_raw_frame() {
            Ok(raw) => raw,
            Err(e) => {
                return match classify(&self.interface, e) {
                    BusError::WouldBlock => Ok(None),
                    other => Err(other),
                }
            }
        };
        let id = raw.can_id;
        let data = raw.data;
        if id & CAN_ERR_FLAG != 0 {
            return Ok(Some(Received::Error {
                class: id & CAN_EFF_MASK,
                data,
            }));
        }
        if id & CAN_RTR_FLAG != 0 {
            // Nobody on this bus uses remote frames: count them as unknown.
            return Ok(Some(Received::Frame(CanFrame {
                id: id & CAN_EFF_MASK,
                extended: id & CAN_EFF_FLAG != 0,
                len: 0xFF,
                data: [0; 8],
            })));
        }
        let extended = id & CAN_EFF_FLAG != 0;
        Ok(Some(Received::Frame(CanFrame {
            id: id & if extended { CAN_EFF_MASK } else { CAN_SFF_MASK },
            extended,
            len: raw.can_dlc.min(8),
            data,
        })))
    }
}
