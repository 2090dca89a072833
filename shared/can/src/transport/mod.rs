//! Transports: the [`CanBus`] trait, SocketCAN, and cannelloni over UDP.
//!
//! Every transport is non-blocking underneath and waits with `ppoll` on an
//! absolute `CLOCK_MONOTONIC` deadline, so the servo loop can say "give me
//! frames until 600 µs after SYNC" and get sub-millisecond resolution.
//!
//! Error frames: the conditions that stop the cyclic exchange (bus-off,
//! error passive, no-ack) are returned as the matching [`CanError`]
//! (carrying the error frame for tracing); milder ones (warning, restarted,
//! lost arbitration, ...) are returned as ordinary frames with
//! [`CanFrame::is_error`] set, for the caller to log or ignore.

use std::fmt;
use std::io;
use std::net::SocketAddr;
use std::os::fd::RawFd;

use crate::frame::{BusError, CanFrame, FrameError};
use crate::time::MonoTime;

pub mod cannelloni;
mod hub;
mod socketcan;
mod udp;

pub use hub::{CannelloniHub, HubHandle, HubStats};
pub use socketcan::SocketCanBus;
pub use udp::{UdpCanBus, UdpStats};

/// A CAN bus endpoint: one node's view of the bus.
///
/// `send` never blocks (a full queue is [`CanError::TxQueueFull`]); the
/// receive side either returns what is queued (`try_recv`) or waits until an
/// absolute deadline (`recv_until`). Own frames are not looped back.
pub trait CanBus {
    /// Queues one frame for transmission.
    fn send(&mut self, f: &CanFrame) -> Result<(), CanError>;
    /// Returns the next frame, waiting until `deadline` at most
    /// (`Ok(None)` at the deadline).
    fn recv_until(&mut self, deadline: MonoTime) -> Result<Option<CanFrame>, CanError>;
    /// Returns the next queued frame without waiting.
    fn try_recv(&mut self) -> Result<Option<CanFrame>, CanError>;
    /// The file descriptor to wait on (for callers multiplexing several).
    fn as_raw_fd(&self) -> RawFd;
    /// Pushes out frames a batching transport may still hold. The default
    /// (unbatched transports) does nothing.
    fn flush(&mut self) -> Result<(), CanError> {
        Ok(())
    }
}

/// The name of a bus endpoint, stored inline (`Copy`, no allocation) so
/// that errors raised in the servo loop can name it.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub enum BusName {
    /// A SocketCAN interface (`can0`); at most 15 bytes like `IFNAMSIZ`.
    SocketCan {
        /// The name's bytes (NUL-padded).
        name: [u8; 16],
        /// Bytes of the name used.
        len: u8,
    },
    /// A cannelloni/UDP endpoint.
    Udp {
        /// This end's address.
        local: SocketAddr,
        /// The peer's address.
        peer: SocketAddr,
    },
    /// Anything else (in-memory test buses).
    Other(&'static str),
}

impl BusName {
    /// The name of a SocketCAN interface; `None` if it is empty or does not
    /// fit `IFNAMSIZ` (16 bytes including the terminating NUL).
    pub fn socketcan(ifname: &str) -> Option<BusName> {
        let b = ifname.as_bytes();
        if b.is_empty() || b.len() > 15 || b.contains(&0) {
            return None;
        }
        let mut name = [0u8; 16];
        name[..b.len()].copy_from_slice(b);
        Some(BusName::SocketCan {
            name,
            len: b.len() as u8,
        })
    }
}

impl fmt::Display for BusName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BusName::SocketCan { name, len } => {
                let s = std::str::from_utf8(&name[..usize::from(*len)]).unwrap_or("?");
                write!(f, "{s}")
            }
            BusName::Udp { local, peer } => write!(f, "cannelloni udp {local} -> {peer}"),
            BusName::Other(s) => write!(f, "{s}"),
        }
    }
}

impl fmt::Debug for BusName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "BusName({self})")
    }
}

/// Transport errors. Each names the bus it happened on.
#[derive(Debug)]
pub enum CanError {
    /// The transport cannot be used on this machine (no AF_CAN, no such
    /// interface, no permission, address in use ...). Raised at open time
    /// only, so the reason may be a formatted string.
    Unavailable {
        /// The bus.
        bus: BusName,
        /// Why it cannot be used.
        reason: String,
        /// The OS error number, if any.
        os_error: Option<i32>,
    },
    /// An operating-system error on an open endpoint.
    Io {
        /// The bus.
        bus: BusName,
        /// The operation that failed.
        op: &'static str,
        /// The OS error.
        source: io::Error,
    },
    /// The controller reported bus-off: it no longer transmits.
    BusOff {
        /// The bus.
        bus: BusName,
        /// The error frame the controller sent.
        frame: CanFrame,
    },
    /// The controller reported error passive.
    ErrorPassive {
        /// The bus.
        bus: BusName,
        /// The error frame the controller sent.
        frame: CanFrame,
    },
    /// A transmitted frame got no acknowledgement.
    NoAck {
        /// The bus.
        bus: BusName,
        /// The error frame the controller sent.
        frame: CanFrame,
    },
    /// The transmit queue (socket buffer) is full; the frame was not sent.
    TxQueueFull {
        /// The bus.
        bus: BusName,
    },
    /// A frame could not be represented on this transport.
    InvalidFrame {
        /// The bus.
        bus: BusName,
        /// Why the frame cannot be represented.
        error: FrameError,
    },
}

impl CanError {
    /// The bus the error happened on.
    pub fn bus(&self) -> BusName {
        match self {
            CanError::Unavailable { bus, .. }
            | CanError::Io { bus, .. }
            | CanError::BusOff { bus, .. }
            | CanError::ErrorPassive { bus, .. }
            | CanError::NoAck { bus, .. }
            | CanError::TxQueueFull { bus }
            | CanError::InvalidFrame { bus, .. } => *bus,
        }
    }

    /// The errno behind the error, if any (`io::Error::kind()` is
    /// `Uncategorized` for `EAFNOSUPPORT`/`ENODEV`, so match on this).
    pub fn raw_os_error(&self) -> Option<i32> {
        match self {
            CanError::Unavailable { os_error, .. } => *os_error,
            CanError::Io { source, .. } => source.raw_os_error(),
            _ => None,
        }
    }

    pub(crate) fn io(bus: BusName, op: &'static str, source: io::Error) -> CanError {
        CanError::Io { bus, op, source }
    }
}

impl fmt::Display for CanError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CanError::Unavailable { reason, .. } => write!(f, "{reason}"),
            CanError::Io { bus, op, source } => write!(f, "{bus}: {op} failed: {source}"),
            CanError::BusOff { bus, .. } => write!(
                f,
                "{bus}: bus-off (the CAN controller stopped transmitting; check wiring, \
                 termination and bitrate)"
            ),
            CanError::ErrorPassive { bus, frame } => {
                let what = BusError::from_frame(frame).unwrap_or(BusError::BusError);
                write!(
                    f,
                    "{bus}: {what} (many bus errors; check wiring and termination)"
                )
            }
            CanError::NoAck { bus, .. } => write!(
                f,
                "{bus}: transmitted frames are not acknowledged (no other node on the bus, \
                 or a bitrate mismatch)"
            ),
            CanError::TxQueueFull { bus } => write!(f, "{bus}: transmit queue full"),
            CanError::InvalidFrame { bus, error } => write!(f, "{bus}: {error}"),
        }
    }
}

impl std::error::Error for CanError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            CanError::Io { source, .. } => Some(source),
            CanError::InvalidFrame { error, .. } => Some(error),
            _ => None,
        }
    }
}

/// Turns a fault-level error frame into the matching [`CanError`]; passes
/// every other frame through.
pub(crate) fn classify_error_frame(bus: BusName, frame: CanFrame) -> Result<CanFrame, CanError> {
    match BusError::from_frame(&frame) {
        Some(BusError::BusOff) => Err(CanError::BusOff { bus, frame }),
        Some(BusError::ErrorPassive { .. }) => Err(CanError::ErrorPassive { bus, frame }),
        Some(BusError::NoAck) => Err(CanError::NoAck { bus, frame }),
        _ => Ok(frame),
    }
}

/// Maps "would block"/"no buffer space" to [`CanError::TxQueueFull`].
pub(crate) fn send_error(bus: BusName, e: io::Error) -> CanError {
    match e.raw_os_error() {
        Some(libc::EAGAIN) | Some(libc::ENOBUFS) => CanError::TxQueueFull { bus },
        _ => CanError::io(bus, "send", e),
    }
}
