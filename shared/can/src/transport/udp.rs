//! cannelloni v2 over UDP: an emulated CAN bus segment.

use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::os::fd::{AsRawFd, RawFd};

use super::cannelloni::{self, FrameCursor};
use super::{BusName, CanBus, CanError, classify_error_frame, send_error};
use crate::frame::CanFrame;
use crate::time::{MonoTime, wait_readable};

/// Largest datagram accepted (cannelloni's buffers are configurable; a
/// datagram never exceeds 64 KiB).
const RX_BUF_LEN: usize = 65_536;

/// Counters of a [`UdpCanBus`] (diagnostics; never reset).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct UdpStats {
    /// UDP packets sent.
    pub tx_packets: u64,
    /// CAN frames sent.
    pub tx_frames: u64,
    /// UDP packets received.
    pub rx_packets: u64,
    /// CAN frames received.
    pub rx_frames: u64,
    /// Packets missing according to the peer's sequence numbers.
    pub rx_seq_gaps: u64,
    /// Packets or frames that failed to decode (skipped).
    pub rx_malformed: u64,
    /// CAN FD frames (skipped).
    pub rx_fd_skipped: u64,
    /// Datagrams from an address other than the peer (ignored).
    pub rx_foreign: u64,
}

/// One node's endpoint of a cannelloni/UDP bus: sends to `peer` (another
/// node, a [`CannelloniHub`](super::CannelloniHub), or a real `cannelloni`
/// bridging to hardware) and accepts datagrams from `peer` only.
///
/// Unbatched by default (one datagram per frame, the lowest latency); with
/// [`set_batching`](Self::set_batching) frames collect until
/// [`CanBus::flush`] or until the packet is full. Buffers are allocated
/// once in [`bind`](Self::bind); send and receive do not allocate.
#[derive(Debug)]
pub struct UdpCanBus {
    sock: UdpSocket,
    local: SocketAddr,
    peer: SocketAddr,
    tx_seq: u8,
    rx_expected_seq: Option<u8>,
    rx_buf: Box<[u8]>,
    rx_len: usize,
    rx_cursor: FrameCursor,
    tx_buf: Box<[u8]>,
    tx_batch: Option<usize>,
    tx_pending: usize,
    tx_count: u16,
    max_packet: usize,
    stats: UdpStats,
}

impl UdpCanBus {
    /// Binds `local` (port 0 picks a free port) and talks to `peer`.
    pub fn bind(local: SocketAddr, peer: SocketAddr) -> Result<UdpCanBus, CanError> {
        let name = BusName::Udp { local, peer };
        let sock = UdpSocket::bind(local).map_err(|e| CanError::Unavailable {
            bus: name,
            reason: format!("cannelloni udp: cannot bind {local} (peer {peer}): {e}"),
            os_error: e.raw_os_error(),
        })?;
        sock.set_nonblocking(true)
            .map_err(|e| CanError::io(name, "set O_NONBLOCK", e))?;
        let local = sock
            .local_addr()
            .map_err(|e| CanError::io(name, "getsockname", e))?;
        Ok(UdpCanBus {
            sock,
            local,
            peer,
            tx_seq: 0,
            rx_expected_seq: None,
            rx_buf: vec![0u8; RX_BUF_LEN].into_boxed_slice(),
            rx_len: 0,
            rx_cursor: FrameCursor::DONE,
            tx_buf: vec![0u8; RX_BUF_LEN].into_boxed_slice(),
            tx_batch: None,
            tx_pending: 0,
            tx_count: 0,
            max_packet: cannelloni::DEFAULT_MAX_PACKET,
            stats: UdpStats::default(),
        })
    }

    /// The bound address (with the port picked by the kernel).
    pub fn local_addr(&self) -> SocketAddr {
        self.local
    }

    /// The peer address.
    pub fn peer_addr(&self) -> SocketAddr {
        self.peer
    }

    /// Changes the peer (e.g. once a hub's address is known).
    pub fn set_peer(&mut self, peer: SocketAddr) {
        self.peer = peer;
        self.rx_expected_seq = None;
    }

    /// Enables batching: frames accumulate into one datagram until
    /// [`CanBus::flush`] (or the packet reaches `max_packet` bytes, at most
    /// 65535). `false` flushes nothing; call `flush` first.
    pub fn set_batching(&mut self, on: bool) {
        self.tx_batch = on.then_some(self.max_packet);
    }

    /// Counters.
    pub fn stats(&self) -> UdpStats {
        self.stats
    }

    fn name(&self) -> BusName {
        BusName::Udp {
            local: self.local,
            peer: self.peer,
        }
    }

    fn send_datagram(&mut self, len: usize, frames: u16) -> Result<(), CanError> {
        let r = self.sock.send_to(&self.tx_buf[..len], self.peer);
        self.tx_seq = self.tx_seq.wrapping_add(1);
        match r {
            Ok(_) => {
                self.stats.tx_packets += 1;
                self.stats.tx_frames += u64::from(frames);
                Ok(())
            }
            Err(e) => Err(send_error(self.name(), e)),
        }
    }

    fn flush_batch(&mut self) -> Result<(), CanError> {
        if self.tx_count == 0 {
            return Ok(());
        }
        let count = self.tx_count;
        let len = self.tx_pending;
        self.tx_buf[0] = cannelloni::VERSION;
        self.tx_buf[1] = cannelloni::OP_DATA;
        self.tx_buf[2] = self.tx_seq;
        self.tx_buf[3..5].copy_from_slice(&count.to_be_bytes());
        self.tx_count = 0;
        self.tx_pending = 0;
        self.send_datagram(len, count)
    }

    /// Reads one datagram into the receive buffer; `false` if none queued.
    fn read_datagram(&mut self) -> Result<bool, CanError> {
        loop {
            match self.sock.recv_from(&mut self.rx_buf) {
                Ok((n, from)) => {
                    if from != self.peer {
                        self.stats.rx_foreign += 1;
                        continue;
                    }
                    self.stats.rx_packets += 1;
                    match cannelloni::decode_packet(&self.rx_buf[..n]) {
                        Ok((h, it)) => {
                            if let Some(exp) = self.rx_expected_seq
                                && h.seq != exp
                            {
                                self.stats.rx_seq_gaps += u64::from(h.seq.wrapping_sub(exp));
                            }
                            self.rx_expected_seq = Some(h.seq.wrapping_add(1));
                            self.rx_len = n;
                            self.rx_cursor = it.cursor();
                            return Ok(true);
                        }
                        Err(_) => {
                            self.stats.rx_malformed += 1;
                            continue;
                        }
                    }
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return Ok(false),
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                // A previous send to a closed port (ICMP) must not kill the bus.
                Err(e) if e.raw_os_error() == Some(libc::ECONNREFUSED) => continue,
                Err(e) => return Err(CanError::io(self.name(), "recv", e)),
            }
        }
    }

    /// Next frame of the current datagram, skipping bad ones.
    fn next_buffered(&mut self) -> Result<Option<CanFrame>, CanError> {
        while let Some(r) = self.rx_cursor.next_frame(&self.rx_buf[..self.rx_len]) {
            match r {
                Ok(f) => {
                    self.stats.rx_frames += 1;
                    return classify_error_frame(self.name(), f).map(Some);
                }
                Err(cannelloni::CannelloniError::FdUnsupported { .. }) => {
                    self.stats.rx_fd_skipped += 1;
                }
                Err(_) => self.stats.rx_malformed += 1,
            }
        }
        Ok(None)
    }
}

impl CanBus for UdpCanBus {
    fn send(&mut self, f: &CanFrame) -> Result<(), CanError> {
        match self.tx_batch {
            None => {
                let seq = self.tx_seq;
                let n = cannelloni::encode_packet(seq, std::slice::from_ref(f), &mut self.tx_buf)
                    .map_err(|_| CanError::TxQueueFull { bus: self.name() })?;
                self.send_datagram(n, 1)
            }
            Some(max) => {
                if self.tx_count > 0
                    && (self.tx_pending + cannelloni::encoded_frame_len(f) > max
                        || self.tx_count == u16::MAX)
                {
                    self.flush_batch()?;
                }
                if self.tx_count == 0 {
                    self.tx_pending = cannelloni::HEADER_LEN;
                }
                let n = cannelloni::encode_frame(f, &mut self.tx_buf[self.tx_pending..])
                    .map_err(|_| CanError::TxQueueFull { bus: self.name() })?;
                self.tx_pending += n;
                self.tx_count += 1;
                Ok(())
            }
        }
    }

    fn recv_until(&mut self, deadline: MonoTime) -> Result<Option<CanFrame>, CanError> {
        loop {
            if let Some(f) = self.try_recv()? {
                return Ok(Some(f));
            }
            let readable = wait_readable(self.sock.as_raw_fd(), deadline)
                .map_err(|e| CanError::io(self.name(), "ppoll", e))?;
            if !readable {
                return Ok(None);
            }
        }
    }

    fn try_recv(&mut self) -> Result<Option<CanFrame>, CanError> {
        loop {
            if let Some(f) = self.next_buffered()? {
                return Ok(Some(f));
            }
            if !self.read_datagram()? {
                return Ok(None);
            }
        }
    }

    fn as_raw_fd(&self) -> RawFd {
        self.sock.as_raw_fd()
    }

    fn flush(&mut self) -> Result<(), CanError> {
        self.flush_batch()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pair() -> (UdpCanBus, UdpCanBus) {
        let any: SocketAddr = "127.0.0.1:0".parse().unwrap();
        let mut a = UdpCanBus::bind(any, any).unwrap();
        let b = UdpCanBus::bind(any, a.local_addr()).unwrap();
        a.set_peer(b.local_addr());
        (a, b)
    }

    #[test]
    fn frames_cross_a_loopback_pair() {
        let (mut a, mut b) = pair();
        let f = CanFrame::new(0x181, &[1, 2, 3]).unwrap();
        a.send(&f).unwrap();
        let got = b.recv_until(MonoTime::now().add_millis(50)).unwrap();
        assert_eq!(got, Some(f));
        assert_eq!(b.try_recv().unwrap(), None);
        assert_eq!(b.recv_until(MonoTime::now().add_micros(300)).unwrap(), None);
    }

    #[test]
    fn batching_sends_one_datagram_and_seq_counts() {
        let (mut a, mut b) = pair();
        a.set_batching(true);
        let frames: Vec<CanFrame> = (0..5)
            .map(|i| CanFrame::new(0x200 + i, &[i as u8]).unwrap())
            .collect();
        for f in &frames {
            a.send(f).unwrap();
        }
        a.flush().unwrap();
        a.flush().unwrap(); // nothing pending: no datagram
        let mut got = Vec::new();
        while let Some(f) = b.recv_until(MonoTime::now().add_millis(50)).unwrap() {
            got.push(f);
            if got.len() == frames.len() {
                break;
            }
        }
        assert_eq!(got, frames);
        assert_eq!(a.stats().tx_packets, 1);
        assert_eq!(b.stats().rx_packets, 1);
        assert_eq!(b.stats().rx_seq_gaps, 0);
    }

    #[test]
    fn error_frames_become_errors_and_foreign_packets_are_ignored() {
        let (mut a, mut b) = pair();
        a.send(&crate::frame::BusError::BusOff.to_frame()).unwrap();
        let e = b.recv_until(MonoTime::now().add_millis(50)).unwrap_err();
        assert!(matches!(e, CanError::BusOff { .. }), "{e}");
        assert!(e.to_string().contains("bus-off"));
        assert!(e.to_string().contains(&a.local_addr().to_string()));
        let stranger = UdpSocket::bind("127.0.0.1:0").unwrap();
        stranger.send_to(&[2, 0, 0, 0, 0], b.local_addr()).unwrap();
        // Garbage from the peer is counted, not fatal.
        let raw = UdpSocket::bind("127.0.0.1:0").unwrap();
        b.set_peer(raw.local_addr().unwrap());
        raw.send_to(&[9, 9, 9], b.local_addr()).unwrap();
        assert_eq!(b.recv_until(MonoTime::now().add_millis(20)).unwrap(), None);
        assert_eq!(b.stats().rx_foreign, 1);
        assert_eq!(b.stats().rx_malformed, 1);
    }
}
