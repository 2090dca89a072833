//! SocketCAN transport (Linux `AF_CAN`, `CAN_RAW`) on socketcan 4.

use std::io;
use std::os::fd::{AsRawFd, RawFd};

use socketcan::{CanSocket, Socket, SocketOptions};

use super::{BusName, CanBus, CanError, classify_error_frame, send_error};
use crate::frame::CanFrame;
use crate::time::{MonoTime, wait_readable};

/// A raw SocketCAN socket bound to one interface: non-blocking, error
/// frames enabled (`CAN_RAW_ERR_FILTER` = all classes) so bus-off, error
/// passive and missing ACKs surface as [`CanError`]s.
#[derive(Debug)]
pub struct SocketCanBus {
    sock: CanSocket,
    name: BusName,
}

impl SocketCanBus {
    /// Opens `ifname` (e.g. `can0`).
    ///
    /// Fails with [`CanError::Unavailable`] when the kernel has no `AF_CAN`
    /// (errno 97) or the interface does not exist (errno 19), with a message
    /// that says how to fix it.
    pub fn open(ifname: &str) -> Result<SocketCanBus, CanError> {
        let name = BusName::socketcan(ifname).ok_or_else(|| CanError::Unavailable {
            bus: BusName::Other("socketcan"),
            reason: format!(
                "SocketCAN interface name {ifname:?} is invalid (1 to 15 bytes, no NUL)"
            ),
            os_error: None,
        })?;
        probe_af_can(ifname, name)?;
        let sock = CanSocket::open(ifname).map_err(|e| open_error(ifname, name, "open", e))?;
        sock.set_nonblocking(true)
            .map_err(|e| CanError::io(name, "set O_NONBLOCK", e))?;
        sock.set_error_filter(socketcan::id::ERR_MASK_ALL)
            .map_err(|e| CanError::io(name, "set CAN_RAW_ERR_FILTER", e))?;
        Ok(SocketCanBus { sock, name })
    }

    /// The interface name.
    pub fn name(&self) -> BusName {
        self.name
    }
}

/// Creates and closes a bare `AF_CAN` socket: `CanSocket::open` resolves
/// the interface name first, so without this a kernel lacking `AF_CAN`
/// would be misreported as a missing interface.
fn probe_af_can(ifname: &str, name: BusName) -> Result<(), CanError> {
    // SAFETY: plain socket(2) call; the fd is closed right below.
    let fd = unsafe {
        libc::socket(
            libc::AF_CAN,
            libc::SOCK_RAW | libc::SOCK_CLOEXEC,
            libc::CAN_RAW,
        )
    };
    if fd < 0 {
        return Err(open_error(
            ifname,
            name,
            "socket(AF_CAN)",
            io::Error::last_os_error(),
        ));
    }
    // SAFETY: `fd` is a socket we own and do not use afterwards.
    unsafe { libc::close(fd) };
    Ok(())
}

fn open_error(ifname: &str, bus: BusName, op: &'static str, e: io::Error) -> CanError {
    let errno = e.raw_os_error();
    let reason = match errno {
        Some(libc::EAFNOSUPPORT) => format!(
            "SocketCAN unavailable for {ifname}: the kernel has no AF_CAN support (load the \
             can and can_raw modules; vcan for testing) [{op}: {e}]"
        ),
        Some(libc::ENODEV) | Some(libc::ENXIO) => format!(
            "SocketCAN interface {ifname} not found (ip link show; ip link set {ifname} up \
             type can bitrate 1000000) [{op}: {e}]"
        ),
        Some(libc::ENETDOWN) => format!(
            "SocketCAN interface {ifname} is down (ip link set {ifname} up type can bitrate \
             1000000) [{op}: {e}]"
        ),
        Some(libc::EPERM) | Some(libc::EACCES) => format!(
            "SocketCAN interface {ifname}: permission denied (raw CAN sockets need \
             CAP_NET_RAW) [{op}: {e}]"
        ),
        Some(libc::EPROTONOSUPPORT) => format!(
            "SocketCAN unavailable for {ifname}: no CAN_RAW protocol (modprobe can_raw) \
             [{op}: {e}]"
        ),
        _ => format!("SocketCAN interface {ifname}: {op} failed: {e}"),
    };
    CanError::Unavailable {
        bus,
        reason,
        os_error: errno,
    }
}

impl CanBus for SocketCanBus {
    fn send(&mut self, f: &CanFrame) -> Result<(), CanError> {
        let mut raw = socketcan::frame::can_frame_default();
        raw.can_id = f.linux_id();
        raw.can_dlc = f.len();
        raw.data = f.data_array();
        let frame = socketcan::CanFrame::from(raw);
        self.sock
            .write_frame(&frame)
            .map_err(|e| send_error(self.name, e))
    }

    fn recv_until(&mut self, deadline: MonoTime) -> Result<Option<CanFrame>, CanError> {
        loop {
            if let Some(f) = self.try_recv()? {
                return Ok(Some(f));
            }
            let readable = wait_readable(self.sock.as_raw_fd(), deadline)
                .map_err(|e| CanError::io(self.name, "ppoll", e))?;
            if !readable {
                return Ok(None);
            }
        }
    }

    fn try_recv(&mut self) -> Result<Option<CanFrame>, CanError> {
        loop {
            match self.sock.read_raw_frame() {
                Ok(raw) => {
                    let frame = match CanFrame::from_linux(raw.can_id, raw.can_dlc.min(8), raw.data)
                    {
                        Ok(f) => f,
                        // The kernel never delivers such a frame; skip it
                        // rather than fail the cycle.
                        Err(_) => continue,
                    };
                    return classify_error_frame(self.name, frame).map(Some);
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return Ok(None),
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(CanError::io(self.name, "recv", e)),
            }
        }
    }

    fn as_raw_fd(&self) -> RawFd {
        self.sock.as_raw_fd()
    }
}
