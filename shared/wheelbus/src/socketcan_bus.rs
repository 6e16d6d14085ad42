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
        match self.socket.read_raw_frame() {
            Ok(raw) => Ok(Some(from_parts(raw.can_id, raw.can_dlc, raw.data))),
            Err(e) => match classify(&self.interface, e) {
                BusError::WouldBlock => Ok(None),
                other => Err(other),
            },
        }
    }
}

/// A received frame from SocketCAN's id word (with its EFF/RTR/ERR flags), length and data.
fn from_parts(id: u32, dlc: u8, data: [u8; 8]) -> Received {
    if id & CAN_ERR_FLAG != 0 {
        return Received::Error {
            class: id & CAN_EFF_MASK,
            data,
        };
    }
    let extended = id & CAN_EFF_FLAG != 0;
    Received::Frame(CanFrame {
        id: id & if extended { CAN_EFF_MASK } else { CAN_SFF_MASK },
        extended,
        // Nobody on this bus uses remote frames: a length no decoder takes marks them.
        len: if id & CAN_RTR_FLAG != 0 {
            0xFF
        } else {
            dlc.min(8)
        },
        data: if id & CAN_RTR_FLAG != 0 { [0; 8] } else { data },
    })
}

impl SocketCanBus {
    /// Asks the kernel to stamp every received frame (SO_TIMESTAMPNS).
    pub fn enable_rx_timestamps(&self) -> Result<(), String> {
        self.socket
            .set_recv_timestamp(true)
            .map_err(|e| format!("{}: cannot enable receive timestamps: {e}", self.interface))
    }

    /// Like [`CanBus::try_recv`], with the kernel's arrival time of the frame (wall clock),
    /// after [`SocketCanBus::enable_rx_timestamps`].
    pub fn try_recv_stamped(
        &mut self,
    ) -> Result<Option<(Received, Option<std::time::SystemTime>)>, BusError> {
        use socketcan::Frame as _;
        match self.socket.read_frame_with_timestamps() {
            Ok((f, ts)) => {
                let mut data = [0u8; 8];
                let payload = f.data();
                if let Some(d) = data.get_mut(..payload.len().min(8)) {
                    d.copy_from_slice(payload.get(..d.len()).unwrap_or(&[]));
                }
                Ok(Some((
                    from_parts(f.id_word(), payload.len() as u8, data),
                    ts.socket,
                )))
            }
            Err(e) => match classify(&self.interface, e) {
                BusError::WouldBlock => Ok(None),
                other => Err(other),
            },
        }
    }
}
