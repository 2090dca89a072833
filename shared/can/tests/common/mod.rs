//! Test harness: virtual drives on their own threads behind a real
//! cannelloni/UDP endpoint on loopback.
#![allow(dead_code)]

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;

use mbfc_can::MonoTime;
use mbfc_can::canopen::NodeId;
use mbfc_can::drive::{Outbox, VirtualDrive, VirtualDriveConfig};
use mbfc_can::transport::{CanBus, CannelloniHub, HubHandle, UdpCanBus};
use mbfc_can::units::AxisScaling;

pub fn node(id: u8) -> NodeId {
    NodeId::new(id).unwrap()
}

/// Gear 100:1, 2 N·m rated, 4096 counts/rev: 1 ‰ = 0.2 N·m at the joint.
pub fn scaling() -> AxisScaling {
    AxisScaling {
        gear_ratio: 100.0,
        rated_torque_nm: 2.0,
        counts_per_rev: 4096,
        max_torque_permille: 3000,
    }
}

pub fn any() -> SocketAddr {
    "127.0.0.1:0".parse().unwrap()
}

/// A master/drive endpoint pair talking directly.
pub fn pair() -> (UdpCanBus, UdpCanBus) {
    let mut a = UdpCanBus::bind(any(), any()).unwrap();
    let b = UdpCanBus::bind(any(), a.local_addr()).unwrap();
    a.set_peer(b.local_addr());
    (a, b)
}

/// `n` endpoints joined by a hub.
pub fn hub(n: usize) -> (HubHandle, Vec<UdpCanBus>) {
    let mut buses: Vec<UdpCanBus> = (0..n)
        .map(|_| UdpCanBus::bind(any(), any()).unwrap())
        .collect();
    let addrs: Vec<SocketAddr> = buses.iter().map(|b| b.local_addr()).collect();
    let h = CannelloniHub::spawn(any(), &addrs).unwrap();
    for b in &mut buses {
        b.set_peer(h.local_addr());
    }
    (h, buses)
}

pub struct Shared {
    pub drive: VirtualDrive,
    /// Frames the test injects (sent by the drive thread).
    pub out: Outbox,
}

/// A virtual drive served on a thread.
pub struct DriveNode {
    shared: Arc<Mutex<Shared>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl DriveNode {
    pub fn spawn(drive: VirtualDrive, mut bus: UdpCanBus) -> DriveNode {
        let shared = Arc::new(Mutex::new(Shared {
            drive,
            out: Outbox::new(),
        }));
        let stop = Arc::new(AtomicBool::new(false));
        let (s2, stop2) = (shared.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            let mut out = Outbox::new();
            s2.lock().unwrap().drive.power_on(MonoTime::now(), &mut out);
            while !stop2.load(Ordering::Relaxed) {
                for f in out.as_slice() {
                    let _ = bus.send(f);
                }
                out.clear();
                // Bus errors (injected error frames) are the master's business.
                let frame = bus
                    .recv_until(MonoTime::now().add_micros(500))
                    .unwrap_or_default();
                let now = MonoTime::now();
                let mut g = s2.lock().unwrap();
                let sh = &mut *g;
                if let Some(f) = frame {
                    sh.drive.on_frame(&f, now, &mut out);
                }
                sh.drive.poll(now, &mut out);
                for f in sh.out.as_slice() {
                    out.push(*f);
                }
                sh.out.clear();
            }
        });
        DriveNode {
            shared,
            stop,
            thread: Some(thread),
        }
    }

    pub fn new_drive(id: u8) -> VirtualDrive {
        VirtualDrive::new(VirtualDriveConfig::new(node(id), scaling())).unwrap()
    }

    pub fn lock(&self) -> MutexGuard<'_, Shared> {
        self.shared.lock().unwrap()
    }

    /// Runs `f` on the drive with the injection outbox.
    pub fn with<R>(&self, f: impl FnOnce(&mut VirtualDrive, &mut Outbox) -> R) -> R {
        let mut g = self.lock();
        let sh = &mut *g;
        f(&mut sh.drive, &mut sh.out)
    }
}

impl Drop for DriveNode {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
