//! Test harness: virtual drives on their own threads behind a real
//! cannelloni/UDP endpoint on loopback.
#![allow(dead_code)]

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;

use mbfc_can::MonoTime;
use mbfc_can::canopen::NodeId;
use mbfc_can::device::node::{Application, Node};
use mbfc_can::drive::{DEFAULT_IDENTITY, DriveApp, Outbox, VirtualDrive, VirtualDriveConfig};
use mbfc_can::master::ExpectedIdentity;
use mbfc_can::sensor::SensorApp;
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

/// What the master expects of the virtual drive at node `id` (its
/// default identity, serial number = node id).
pub fn expected(id: u8) -> ExpectedIdentity {
    ExpectedIdentity {
        device_type: mbfc_can::od::DEVICE_TYPE_CIA402_SERVO,
        vendor_id: DEFAULT_IDENTITY.vendor_id,
        product_code: DEFAULT_IDENTITY.product_code,
        revision: Some(DEFAULT_IDENTITY.revision),
        serial: Some(u32::from(id)),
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

pub struct Shared<A> {
    pub drive: Node<A>,
    /// Frames the test injects (sent by the device's thread).
    pub out: Outbox,
}

/// A virtual device served on a thread.
pub struct Served<A> {
    shared: Arc<Mutex<Shared<A>>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

/// A virtual drive served on a thread.
pub type DriveNode = Served<DriveApp>;
/// A virtual sensor node served on a thread.
pub type SensorNode = Served<SensorApp>;

impl DriveNode {
    pub fn new_drive(id: u8) -> VirtualDrive {
        VirtualDrive::new(VirtualDriveConfig::new(node(id), scaling())).unwrap()
    }
}

impl<A: Application + Send + 'static> Served<A> {
    pub fn spawn(drive: Node<A>, mut bus: UdpCanBus) -> Served<A> {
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
        Served {
            shared,
            stop,
            thread: Some(thread),
        }
    }

    pub fn lock(&self) -> MutexGuard<'_, Shared<A>> {
        self.shared.lock().unwrap()
    }

    /// Runs `f` on the device with the injection outbox.
    pub fn with<R>(&self, f: impl FnOnce(&mut Node<A>, &mut Outbox) -> R) -> R {
        let mut g = self.lock();
        let sh = &mut *g;
        f(&mut sh.drive, &mut sh.out)
    }
}

impl<A> Drop for Served<A> {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
