//! The transports a bus of the CAN backend runs on.

use super::settings::TransportSettings;
use mbfc_can::transport::{CanBus, CanError, SocketCanBus, UdpCanBus};
use mbfc_can::{CanFrame, MonoTime};
use std::os::fd::RawFd;

/// A transport the servo can run on.
pub enum Transport {
    /// The emulated bus: cannelloni frames over UDP.
    Udp(UdpCanBus),
    /// A real bus through the kernel's SocketCAN.
    SocketCan(SocketCanBus),
    /// Anything else implementing the bus (in-process tests and tools).
    Custom(Box<dyn CanBus + Send>),
}

impl CanBus for Transport {
    fn send(&mut self, f: &CanFrame) -> Result<(), CanError> {
        match self {
            Transport::Udp(b) => b.send(f),
            Transport::SocketCan(b) => b.send(f),
            Transport::Custom(b) => b.send(f),
        }
    }
    fn recv_until(&mut self, deadline: MonoTime) -> Result<Option<CanFrame>, CanError> {
        match self {
            Transport::Udp(b) => b.recv_until(deadline),
            Transport::SocketCan(b) => b.recv_until(deadline),
            Transport::Custom(b) => b.recv_until(deadline),
        }
    }
    fn try_recv(&mut self) -> Result<Option<CanFrame>, CanError> {
        match self {
            Transport::Udp(b) => b.try_recv(),
            Transport::SocketCan(b) => b.try_recv(),
            Transport::Custom(b) => b.try_recv(),
        }
    }
    fn as_raw_fd(&self) -> RawFd {
        match self {
            Transport::Udp(b) => b.as_raw_fd(),
            Transport::SocketCan(b) => b.as_raw_fd(),
            Transport::Custom(b) => b.as_raw_fd(),
        }
    }
    fn flush(&mut self) -> Result<(), CanError> {
        match self {
            Transport::Udp(b) => b.flush(),
            Transport::SocketCan(b) => b.flush(),
            Transport::Custom(b) => b.flush(),
        }
    }
}

impl Transport {
    /// Opens the transport: SocketCAN on its interface, or UDP between the
    /// servo's and the drive-sim's addresses.
    pub fn open(t: &TransportSettings) -> Result<Transport, CanError> {
        match t {
            TransportSettings::SocketCan { interface } => {
                SocketCanBus::open(interface).map(Transport::SocketCan)
            }
            TransportSettings::Udp { local, peer } => {
                let mut b = UdpCanBus::bind(*local, *peer)?;
                // The master flushes after SYNC and after the RPDOs: one
                // datagram each.
                b.set_batching(true);
                Ok(Transport::Udp(b))
            }
        }
    }
}
