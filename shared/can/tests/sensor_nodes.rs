//! The split cycle (`begin_cycle` / `end_cycle`) and sensor nodes, against a
//! virtual drive and a virtual sensor node behind one cannelloni/UDP
//! endpoint on loopback (as `mbfc drive-sim` serves them). No timing
//! assertions.

mod common;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use common::{DriveNode, node, pair, scaling};
use mbfc_can::canopen::{Identity, NmtState};
use mbfc_can::device::dictionary::{Access, DataType, Entry, Object};
use mbfc_can::drive::{Outbox, VirtualDrive};
use mbfc_can::master::{
    AxisConfig, CanFault, CanopenMaster, CycleResult, ExpectedIdentity, IdentityField,
    MasterConfig, ReadCheck, SdoStep, SensorNodeConfig,
};
use mbfc_can::od;
use mbfc_can::pdo::FeedbackLayout;
use mbfc_can::sensor::{SensorProfile, VirtualSensorNode};
use mbfc_can::transport::{CanBus, UdpCanBus};
use mbfc_can::{MAX_AXES, MonoTime};

const IDENTITY: Identity = Identity {
    vendor_id: 0x0000_1234,
    product_code: 0x0000_0404,
    revision: 3,
    serial: 77,
};

/// A sensor with two i32 process values in TPDO1.
const SENSOR: SensorProfile = SensorProfile {
    device_type: 0x0001_0194,
    name: "test sensor",
    objects: &[Object::record(
        0x2100,
        "Measured values",
        &[
            Entry::new(
                0,
                "Highest sub-index supported",
                DataType::Unsigned8,
                Access::Const,
            ),
            Entry::new(1, "Value 1", DataType::Integer32, Access::Ro).mappable(),
            Entry::new(2, "Value 2", DataType::Integer32, Access::Ro).mappable(),
        ],
    )],
    tpdo1: &[od::mapping(0x2100, 1, 32), od::mapping(0x2100, 2, 32)],
};

struct Nodes {
    drive: VirtualDrive,
    sensor: VirtualSensorNode,
    out: Outbox,
    /// Torque the drive applied at each SYNC (N·m), in SYNC order.
    applied: Vec<f64>,
}

struct Served {
    nodes: Arc<Mutex<Nodes>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Served {
    fn spawn(mut bus: UdpCanBus) -> Served {
        let sensor = VirtualSensorNode::new(node(16), &SENSOR, IDENTITY);
        let nodes = Arc::new(Mutex::new(Nodes {
            drive: DriveNode::new_drive(1),
            sensor,
            out: Outbox::new(),
            applied: Vec::new(),
        }));
        let stop = Arc::new(AtomicBool::new(false));
        let (n2, s2) = (nodes.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            let mut out = Outbox::new();
            {
                let mut g = n2.lock().unwrap();
                g.drive.power_on(MonoTime::now(), &mut out);
                g.sensor.power_on(MonoTime::now(), &mut out);
            }
            while !s2.load(Ordering::Relaxed) {
                for f in out.as_slice() {
                    let _ = bus.send(f);
                }
                out.clear();
                let frame = bus
                    .recv_until(MonoTime::now().add_micros(500))
                    .unwrap_or_default();
                let now = MonoTime::now();
                let mut g = n2.lock().unwrap();
                let n = &mut *g;
                if let Some(f) = frame {
                    n.drive.on_frame(&f, now, &mut out);
                    if f.id() == 0x080 {
                        let t = n.drive.torque_command_nm();
                        n.applied.push(t);
                        // The sensor reports the torque it "feels" (mN·m).
                        let v = ((t * 1000.0).round() as i32).to_le_bytes();
                        n.sensor.set_payload([v[0], v[1], v[2], v[3], 1, 0, 0, 0]);
                    }
                    n.sensor.on_frame(&f, now, &mut out);
                }
                n.drive.poll(now, &mut out);
                n.sensor.poll(now, &mut out);
                for f in n.out.as_slice() {
                    out.push(*f);
                }
                n.out.clear();
            }
        });
        Served {
            nodes,
            stop,
            thread: Some(thread),
        }
    }

    fn with<R>(&self, f: impl FnOnce(&mut Nodes) -> R) -> R {
        f(&mut self.nodes.lock().unwrap())
    }
}

impl Drop for Served {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn config() -> MasterConfig {
    let mut c = MasterConfig::new(vec![AxisConfig {
        node: node(1),
        scaling: scaling(),
        feedback: FeedbackLayout::Torque,
        expect: None,
    }]);
    c.sensors = vec![SensorNodeConfig {
        node: node(16),
        tpdo1_len: 8,
        expect: Some(ExpectedIdentity {
            device_type: 0x0001_0194,
            vendor_id: IDENTITY.vendor_id,
            product_code: IDENTITY.product_code,
            revision: None,
            serial: Some(IDENTITY.serial),
        }),
    }];
    c
}

fn rig() -> (CanopenMaster, UdpCanBus, Served) {
    let (mut bus, dbus) = pair();
    let served = Served::spawn(dbus);
    let mut m = CanopenMaster::new(&config()).unwrap();
    m.start_up(&mut bus).unwrap();
    (m, bus, served)
}

/// Half a cycle at a time, torque chosen from the feedback of the same cycle.
fn split_cycle(
    m: &mut CanopenMaster,
    bus: &mut UdpCanBus,
    torque: impl FnOnce(&CycleResult) -> f64,
) -> CycleResult {
    let now = MonoTime::now();
    let r = m.begin_cycle(bus, now, now.add_millis(20));
    let mut t = [0.0; MAX_AXES];
    t[0] = torque(&r);
    let c = m.end_cycle(bus, &t);
    assert_eq!(c.fault, None);
    std::thread::sleep(Duration::from_micros(500));
    r
}

#[test]
fn sensor_node_starts_up_and_its_tpdo_is_waited_for() {
    let (mut m, mut bus, served) = rig();
    served.with(|n| {
        assert_eq!(n.sensor.nmt_state(), Some(NmtState::Operational));
        // TPDO1 every SYNC, heartbeat as configured.
        assert_eq!(n.sensor.read_object(0x1800, 2).unwrap().as_u32(), 1);
        assert_eq!(n.sensor.read_object(0x1800, 1).unwrap().as_u32(), 0x190);
        assert_eq!(n.sensor.read_object(0x1017, 0).unwrap().as_u32(), 50);
    });
    assert_eq!(m.sensor_count(), 1);
    // Device type, vendor, product, serial checked; then TPDO1 and heartbeat.
    let plan: Vec<_> = m.sensor_startup_plan(0).unwrap().steps().collect();
    assert_eq!(plan.len(), 8);
    assert!(matches!(
        plan[0],
        SdoStep::Read {
            index: 0x1000,
            check: ReadCheck::Identity(IdentityField::DeviceType, 0x0001_0194),
            ..
        }
    ));
    let mut fresh = 0;
    for _ in 0..50 {
        let r = split_cycle(&mut m, &mut bus, |_| 0.0);
        assert!(r.faults.is_empty(), "{:?}", r.faults);
        let s = r.sensors()[0];
        assert_eq!(s.node, node(16));
        if s.fresh {
            fresh += 1;
            assert_eq!(s.data[4], 1, "payload reaches the master: {s:?}");
        }
    }
    assert!(fresh > 40, "sensor TPDO fresh in only {fresh} of 50 cycles");
}

#[test]
fn a_torque_from_end_cycle_k_acts_from_sync_k_plus_1() {
    let (mut m, mut bus, served) = rig();
    m.enable();
    for _ in 0..200 {
        let r = split_cycle(&mut m, &mut bus, |_| 0.0);
        if r.all_enabled() {
            break;
        }
    }
    served.with(|n| n.applied.clear());
    // Torque k = 0.2 N·m · k (1 ‰ steps with this scaling): the drive must
    // apply them in order, one SYNC behind, none skipped or repeated.
    let mut k = 0i32;
    for _ in 0..30 {
        split_cycle(&mut m, &mut bus, |_| {
            k += 1;
            0.2 * f64::from(k)
        });
    }
    let applied = served.with(|n| n.applied.clone());
    let steps: Vec<i64> = applied.iter().map(|t| (t / 0.2).round() as i64).collect();
    // SYNC 1 of this run applies nothing new (the previous RPDO said 0),
    // SYNC j applies the torque of end_cycle j − 1.
    assert_eq!(steps[0], 0, "{steps:?}");
    for (j, s) in steps.iter().enumerate().skip(1) {
        assert_eq!(*s, j as i64, "SYNC {j}: {steps:?}");
    }
    // The sensor's report of the torque it felt comes with the same SYNC.
    let r = split_cycle(&mut m, &mut bus, |_| 0.0);
    let felt = i32::from_le_bytes(r.sensors()[0].data[..4].try_into().unwrap());
    assert_eq!(felt, 6000, "30 × 0.2 N·m in mN·m");
}

#[test]
fn missing_sensor_tpdos_and_sensor_heartbeat_loss_are_faults_and_rearm_reports_again() {
    let (mut m, mut bus, served) = rig();
    served.with(|n| n.sensor.inject_drop_tpdos(5));
    let mut faults = Vec::new();
    for _ in 0..20 {
        let r = split_cycle(&mut m, &mut bus, |_| 0.0);
        faults.extend(r.faults.iter().copied());
    }
    assert_eq!(
        faults,
        vec![CanFault::TpdoMissing {
            node: node(16),
            cycles: 3
        }]
    );
    served.with(|n| n.sensor.set_heartbeat_enabled(false));
    let mut faults = Vec::new();
    for _ in 0..3000 {
        let r = split_cycle(&mut m, &mut bus, |_| 0.0);
        faults.extend(r.faults.iter().copied());
        if !faults.is_empty() {
            break;
        }
    }
    assert_eq!(faults, vec![CanFault::HeartbeatLost { node: node(16) }]);
    // Reported once…
    for _ in 0..200 {
        let r = split_cycle(&mut m, &mut bus, |_| 0.0);
        assert!(r.faults.is_empty(), "{:?}", r.faults);
    }
    // …and again after a re-arm, since it persists.
    m.rearm(MonoTime::now());
    let mut again = Vec::new();
    for _ in 0..3000 {
        let r = split_cycle(&mut m, &mut bus, |_| 0.0);
        again.extend(r.faults.iter().copied());
        if !again.is_empty() {
            break;
        }
    }
    assert_eq!(again, vec![CanFault::HeartbeatLost { node: node(16) }]);
}

#[test]
fn sensor_emcy_is_reported_and_config_is_checked() {
    let (mut m, mut bus, served) = rig();
    served.with(|n| {
        let mut out = Outbox::new();
        n.sensor.inject_emergency(0x5000, &mut out);
        for f in out.as_slice() {
            n.out.push(*f);
        }
    });
    let mut faults = Vec::new();
    for _ in 0..50 {
        let r = split_cycle(&mut m, &mut bus, |_| 0.0);
        faults.extend(r.faults.iter().copied());
    }
    assert!(
        matches!(faults.as_slice(), [CanFault::Emergency { node: n, emcy }] if *n == node(16) && emcy.code == 0x5000),
        "{faults:?}"
    );
    let mut dup = config();
    dup.sensors[0].node = node(1);
    assert!(CanopenMaster::new(&dup).is_err());
    let mut bad = config();
    bad.sensors[0].tpdo1_len = 9;
    assert!(
        CanopenMaster::new(&bad)
            .unwrap_err()
            .to_string()
            .contains("node 16")
    );
}
