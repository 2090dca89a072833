//! A cannelloni UDP hub: a software "bus" joining more than two nodes.
//!
//! cannelloni is point-to-point; a bus with a master and two drives needs a
//! star. The hub forwards every datagram from one member to all others,
//! rewriting the sequence number per destination so each member sees one
//! contiguous sequence (and can count real losses).

use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use super::cannelloni;
use super::{BusName, CanError};

/// How often the hub thread checks its stop flag.
const STOP_POLL: Duration = Duration::from_millis(10);

/// The hub's counters, readable while it runs.
#[derive(Debug, Default)]
pub struct HubStats {
    /// Datagrams received from members.
    pub received: AtomicU64,
    /// Datagrams sent (one per destination).
    pub forwarded: AtomicU64,
    /// Datagrams from non-members or not cannelloni v2 data (dropped).
    pub dropped: AtomicU64,
}

/// The hub (a namespace for [`CannelloniHub::spawn`]).
#[derive(Debug)]
pub struct CannelloniHub;

/// A running hub; stops (and joins its thread) on [`HubHandle::stop`] or
/// drop.
#[derive(Debug)]
pub struct HubHandle {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    stats: Arc<HubStats>,
    thread: Option<JoinHandle<()>>,
}

impl CannelloniHub {
    /// Binds `addr` and forwards among `members` on a new thread.
    pub fn spawn(addr: SocketAddr, members: &[SocketAddr]) -> Result<HubHandle, CanError> {
        let sock = UdpSocket::bind(addr).map_err(|e| CanError::Unavailable {
            bus: BusName::Other("cannelloni hub"),
            reason: format!("cannelloni hub: cannot bind {addr}: {e}"),
            os_error: e.raw_os_error(),
        })?;
        let local = sock.local_addr().map_err(|e| CanError::Io {
            bus: BusName::Other("cannelloni hub"),
            op: "getsockname",
            source: e,
        })?;
        sock.set_read_timeout(Some(STOP_POLL))
            .map_err(|e| CanError::Io {
                bus: BusName::Other("cannelloni hub"),
                op: "set SO_RCVTIMEO",
                source: e,
            })?;
        let stop = Arc::new(AtomicBool::new(false));
        let stats = Arc::new(HubStats::default());
        let members = members.to_vec();
        let (stop2, stats2) = (stop.clone(), stats.clone());
        let thread = std::thread::Builder::new()
            .name("cannelloni-hub".into())
            .spawn(move || run(sock, members, &stop2, &stats2))
            .map_err(|e| CanError::Io {
                bus: BusName::Other("cannelloni hub"),
                op: "spawn thread",
                source: e,
            })?;
        Ok(HubHandle {
            addr: local,
            stop,
            stats,
            thread: Some(thread),
        })
    }
}

fn run(sock: UdpSocket, members: Vec<SocketAddr>, stop: &AtomicBool, stats: &HubStats) {
    let mut seqs = vec![0u8; members.len()];
    let mut buf = vec![0u8; 65_536];
    while !stop.load(Ordering::Relaxed) {
        let (n, from) = match sock.recv_from(&mut buf) {
            Ok(x) => x,
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock
                        | io::ErrorKind::TimedOut
                        | io::ErrorKind::Interrupted
                ) || e.raw_os_error() == Some(libc::ECONNREFUSED) =>
            {
                continue;
            }
            Err(_) => {
                std::thread::sleep(STOP_POLL);
                continue;
            }
        };
        if !members.contains(&from) || cannelloni::decode_header(&buf[..n]).is_err() {
            stats.dropped.fetch_add(1, Ordering::Relaxed);
            continue;
        }
        stats.received.fetch_add(1, Ordering::Relaxed);
        for (i, m) in members.iter().enumerate() {
            if *m == from {
                continue;
            }
            buf[2] = seqs[i];
            seqs[i] = seqs[i].wrapping_add(1);
            // A member that is not up yet just misses the datagram, as a
            // node that is switched off misses frames on a real bus.
            if sock.send_to(&buf[..n], m).is_ok() {
                stats.forwarded.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

impl HubHandle {
    /// The hub's address: the `peer` of every member.
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// Live counters.
    pub fn stats(&self) -> &HubStats {
        &self.stats
    }

    /// Stops the thread and waits for it.
    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for HubHandle {
    fn drop(&mut self) {
        self.shutdown();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::CanFrame;
    use crate::time::MonoTime;
    use crate::transport::{CanBus, UdpCanBus};

    #[test]
    fn hub_forwards_to_all_others() {
        let any: SocketAddr = "127.0.0.1:0".parse().unwrap();
        let mut nodes: Vec<UdpCanBus> =
            (0..3).map(|_| UdpCanBus::bind(any, any).unwrap()).collect();
        let addrs: Vec<SocketAddr> = nodes.iter().map(|n| n.local_addr()).collect();
        let hub = CannelloniHub::spawn(any, &addrs).unwrap();
        for n in &mut nodes {
            n.set_peer(hub.local_addr());
        }
        let f = CanFrame::new(0x80, &[]).unwrap();
        nodes[0].send(&f).unwrap();
        for n in &mut nodes[1..] {
            assert_eq!(
                n.recv_until(MonoTime::now().add_millis(200)).unwrap(),
                Some(f)
            );
        }
        assert_eq!(nodes[0].try_recv().unwrap(), None);
        let g = CanFrame::new(0x181, &[1]).unwrap();
        nodes[2].send(&g).unwrap();
        for n in &mut nodes[..2] {
            assert_eq!(
                n.recv_until(MonoTime::now().add_millis(200)).unwrap(),
                Some(g)
            );
        }
        assert_eq!(nodes[1].stats().rx_seq_gaps, 0);
        // The hub counts after sending: give it a moment.
        let until = MonoTime::now().add_millis(1000);
        while hub.stats().forwarded.load(Ordering::Relaxed) < 4 && MonoTime::now() < until {
            std::thread::yield_now();
        }
        assert_eq!(hub.stats().received.load(Ordering::Relaxed), 2);
        assert_eq!(hub.stats().forwarded.load(Ordering::Relaxed), 4);
        assert_eq!(hub.stats().dropped.load(Ordering::Relaxed), 0);
        hub.stop();
    }
}
