//! SocketCAN, the crane's own CAN interface, through the socketcan crate
//! (blocking sockets: the gateway runs its bus on a thread of its own).
//!
//! Opening fails cleanly where SocketCAN is missing: creating the AF_CAN
//! socket gives EAFNOSUPPORT on a kernel without it, a missing interface
//! gives ENODEV; both come back as their own [`BusError`] variants, told
//! apart by the raw OS error (io::ErrorKind is `Uncategorized` for both).

use std::time::Duration;

use protocol::can::CanFrame;
use socketcan::{EmbeddedFrame, Frame, Socket};

use super::{BusError, CanBus, Received};

/// A SocketCAN interface (`can0`, `vcan0`).
pub struct SocketCanBus {
    socket: socketcan::CanSocket,
    iface: String,
}

/// Maps the OS error of opening `iface` to what it means.
fn open_error(iface: &str, e: std::io::Error) -> BusError {
    match e.raw_os_error() {
        Some(libc::EAFNOSUPPORT) => BusError::NoSocketCan,
        Some(libc::ENODEV) => BusError::NoInterface(iface.to_owned()),
        Some(libc::EPERM | libc::EACCES) => BusError::Permission(iface.to_owned()),
        _ => BusError::Io(e),
    }
}

impl SocketCanBus {
    /// Opens an interface. The AF_CAN family is probed first, so that a
    /// kernel without SocketCAN says so rather than "no such device".
    pub fn open(iface: &str) -> Result<Self, BusError> {
        if let Err(e) = socketcan::CanSocket::open_iface(0) {
            if e.raw_os_error() == Some(libc::EAFNOSUPPORT) {
                return Err(BusError::NoSocketCan);
            }
        }
        let socket = socketcan::CanSocket::open(iface).map_err(|e| open_error(iface, e))?;
        socket.set_error_filter_accept_all().map_err(BusError::Io)?;
        // The kernel's receive time on every frame (SO_TIMESTAMPNS): the
        // gateway's log and its collection window then use when a frame
        // arrived, not when its thread got round to reading it.
        socket.set_recv_timestamp(true).map_err(BusError::Io)?;
        Ok(SocketCanBus {
            socket,
            iface: iface.to_owned(),
        })
    }
}

use socketcan::SocketOptions;

fn to_socketcan(frame: &CanFrame) -> Result<socketcan::CanFrame, BusError> {
    let id: socketcan::Id = if frame.is_extended() || frame.is_error() {
        socketcan::ExtendedId::new(frame.id())
            .map(Into::into)
            .ok_or_else(|| BusError::Frame(format!("identifier {:#x}", frame.id())))?
    } else {
        socketcan::StandardId::new(frame.id() as u16)
            .map(Into::into)
            .ok_or_else(|| BusError::Frame(format!("identifier {:#x}", frame.id())))?
    };
    let built = if frame.is_remote() {
        socketcan::CanFrame::new_remote(id, frame.len())
    } else {
        socketcan::CanFrame::new(id, frame.data())
    };
    built.ok_or_else(|| BusError::Frame("cannot build the frame".into()))
}

fn from_socketcan(frame: &socketcan::CanFrame) -> Result<CanFrame, BusError> {
    let invalid = |e: protocol::can::FrameError| BusError::Frame(e.to_string());
    match frame {
        socketcan::CanFrame::Error(e) => {
            CanFrame::new_error(e.raw_id() & 0x1fff_ffff, e.data()).map_err(invalid)
        }
        socketcan::CanFrame::Remote(r) => {
            CanFrame::new_remote(r.raw_id(), r.is_extended(), r.dlc() as u8).map_err(invalid)
        }
        socketcan::CanFrame::Data(d) if d.is_extended() => {
            CanFrame::new_extended(d.raw_id(), d.data()).map_err(invalid)
        }
        socketcan::CanFrame::Data(d) => CanFrame::new(d.raw_id(), d.data()).map_err(invalid),
    }
}

impl SocketCanBus {
    /// Waits up to `timeout` (to the millisecond above; zero: a poll) for
    /// a frame to read. socketcan's own timed read has no timestamped
    /// variant, so the wait is poll(2) here, as it does it.
    fn readable_within(&self, timeout: Duration) -> Result<bool, BusError> {
        use std::os::fd::AsRawFd;
        let mut fd = libc::pollfd {
            fd: self.socket.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        let ms = timeout.as_micros().div_ceil(1000).min(i32::MAX as u128) as i32;
        // SAFETY: one pollfd, valid for the call, on the socket this bus
        // owns (open for as long as `self`).
        match unsafe { libc::poll(&mut fd, 1, ms) } {
            0 => Ok(false),
            n if n > 0 => Ok(true),
            _ => {
                let e = std::io::Error::last_os_error();
                if e.kind() == std::io::ErrorKind::Interrupted {
                    Ok(false)
                } else {
                    Err(BusError::Io(e))
                }
            }
        }
    }
}

impl CanBus for SocketCanBus {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        match self.socket.write_frame(&to_socketcan(frame)?) {
            Ok(()) => Ok(()),
            Err(e) if e.raw_os_error() == Some(libc::ENOBUFS) => {
                Err(BusError::TransmitQueueFull(self.iface.clone()))
            }
            Err(e) => Err(BusError::Io(e)),
        }
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, BusError> {
        if !self.readable_within(timeout)? {
            return Ok(None);
        }
        let (frame, time) = self.socket.read_frame_with_timestamp()?;
        Ok(Some(Received {
            frame: from_socketcan(&frame)?,
            time,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// On this machine (and CI's) the kernel has no SocketCAN: opening says
    /// so, without a panic. Where SocketCAN exists, a missing interface is
    /// named.
    #[test]
    fn opening_without_socketcan_fails_cleanly() {
        match SocketCanBus::open("rtgnosuch0") {
            Err(BusError::NoSocketCan)
            | Err(BusError::NoInterface(_))
            | Err(BusError::Permission(_)) => {}
            Err(other) => panic!("unexpected error: {other}"),
            Ok(_) => panic!("an interface named rtgnosuch0 exists?"),
        }
        let message = BusError::NoSocketCan.to_string();
        assert!(message.contains("EAFNOSUPPORT") && message.contains("socketcand"));
    }

    #[test]
    fn frames_convert_both_ways() {
        for f in [
            CanFrame::new(0x181, &[0x27, 0x02, 0xa0, 0x86, 0x01, 0x00]).unwrap(),
            CanFrame::new_extended(0x1f33_4455, &[1, 2]).unwrap(),
            CanFrame::new_remote(0x123, false, 4).unwrap(),
        ] {
            assert_eq!(from_socketcan(&to_socketcan(&f).unwrap()).unwrap(), f);
        }
    }

    #[cfg(feature = "vcan_tests")]
    #[test]
    fn a_frame_crosses_vcan0() {
        let mut a = SocketCanBus::open("vcan0").unwrap();
        let mut b = SocketCanBus::open("vcan0").unwrap();
        let f = CanFrame::new(0x080, &[]).unwrap();
        a.send(&f).unwrap();
        assert_eq!(b.recv(Duration::from_secs(1)).unwrap().unwrap().frame, f);
    }
}
