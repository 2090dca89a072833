//! The per-cycle path allocates nothing: `CanopenMaster::cycle` (SYNC, PDO
//! encode/decode, fault detection) and the virtual drives' SYNC/RPDO/poll
//! handling, counted with a global allocator while 3000 cycles run over an
//! in-process bus, with a drive that reboots and is configured again in the
//! middle.

use std::collections::VecDeque;

use mbfc_can::canopen::NodeId;
use mbfc_can::drive::{DEFAULT_IDENTITY, DriveFeedback, Outbox, VirtualDrive, VirtualDriveConfig};
use mbfc_can::master::{AxisConfig, CanFault, CanopenMaster, ExpectedIdentity, MasterConfig};
use mbfc_can::pdo::FeedbackLayout;
use mbfc_can::transport::{CanBus, CanError};
use mbfc_can::units::AxisScaling;
use mbfc_can::{CanFrame, MAX_AXES, MonoTime};
use mbfc_rt::alloc::{CountingAllocator, allocations_during};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

/// Drives on the same thread: every frame sent reaches every drive at
/// once, their answers queue for the master.
struct SimBus {
    drives: Vec<VirtualDrive>,
    rx: VecDeque<CanFrame>,
    out: Outbox,
}

impl SimBus {
    fn pump(&mut self, f: Option<&CanFrame>) {
        let now = MonoTime::now();
        for d in &mut self.drives {
            if let Some(f) = f {
                d.on_frame(f, now, &mut self.out);
            }
            d.poll(now, &mut self.out);
        }
        for f in self.out.as_slice() {
            // Within the reserved capacity: no allocation.
            assert!(self.rx.len() < self.rx.capacity());
            self.rx.push_back(*f);
        }
        self.out.clear();
    }
}

impl CanBus for SimBus {
    fn send(&mut self, f: &CanFrame) -> Result<(), CanError> {
        self.pump(Some(f));
        Ok(())
    }
    fn recv_until(&mut self, deadline: MonoTime) -> Result<Option<CanFrame>, CanError> {
        loop {
            if let Some(f) = self.try_recv()? {
                return Ok(Some(f));
            }
            if MonoTime::now() >= deadline {
                return Ok(None);
            }
            std::hint::spin_loop();
        }
    }
    fn try_recv(&mut self) -> Result<Option<CanFrame>, CanError> {
        if self.rx.is_empty() {
            self.pump(None);
        }
        Ok(self.rx.pop_front())
    }
    fn as_raw_fd(&self) -> i32 {
        -1
    }
}

#[test]
fn cycle_and_drive_do_not_allocate() {
    let scaling = AxisScaling {
        gear_ratio: 160.0,
        rated_torque_nm: 1.5,
        counts_per_rev: 1 << 17,
        max_torque_permille: 3000,
    };
    let layouts = [FeedbackLayout::Torque, FeedbackLayout::Velocity];
    let axes: Vec<AxisConfig> = (1..=2u8)
        .map(|i| AxisConfig {
            node: NodeId::new(i).unwrap(),
            scaling,
            feedback: layouts[usize::from(i - 1)],
            // The identity is read again after the reboot, in the cycle.
            expect: Some(ExpectedIdentity {
                device_type: mbfc_can::od::DEVICE_TYPE_CIA402_SERVO,
                vendor_id: DEFAULT_IDENTITY.vendor_id,
                product_code: DEFAULT_IDENTITY.product_code,
                revision: Some(DEFAULT_IDENTITY.revision),
                serial: Some(u32::from(i)),
            }),
        })
        .collect();
    let mut bus = SimBus {
        drives: axes
            .iter()
            .map(|a| VirtualDrive::new(VirtualDriveConfig::new(a.node, scaling)).unwrap())
            .collect(),
        rx: VecDeque::with_capacity(4096),
        out: Outbox::new(),
    };
    let mut out = Outbox::new();
    for d in &mut bus.drives {
        d.power_on(MonoTime::now(), &mut out);
    }
    out.clear();
    let mut cfg = MasterConfig::new(axes);
    cfg.producer_heartbeat_ms = 5;
    cfg.heartbeat_timeout_ms = 1000;
    let mut m = CanopenMaster::new(&cfg).unwrap();
    m.start_up(&mut bus).unwrap();
    m.enable();
    let torques = [30.0, -12.0, 0.0, 0.0];

    let mut faults = Vec::with_capacity(64);
    let mut enabled = 0;
    let mut reconfigured = 0;
    let allocs = allocations_during(|| {
        for k in 0..3000 {
            if k == 1500 {
                bus.drives[0].reboot(MonoTime::now(), &mut bus.out);
                bus.pump(None);
            }
            for d in &mut bus.drives {
                d.set_feedback(DriveFeedback {
                    position_rad: f64::from(k) * 1e-3,
                    velocity_rad_s: 1.0,
                    torque_nm: 5.0,
                });
            }
            let now = MonoTime::now();
            let r = m.cycle(&mut bus, now, now.add_millis(5), &torques);
            for f in r.faults.iter() {
                assert!(faults.len() < faults.capacity());
                faults.push(*f);
            }
            if r.reconfigured.is_some() {
                reconfigured += 1;
            }
            if r.all_enabled() {
                enabled += 1;
            }
        }
    });
    assert_eq!(allocs, 0, "allocations in the cycle path");
    let n1 = NodeId::new(1).unwrap();
    assert_eq!(
        faults[0],
        CanFault::UnexpectedBootUp { node: n1 },
        "{faults:?}"
    );
    assert!(
        faults[1..]
            .iter()
            .all(|f| matches!(f, CanFault::TpdoMissing { node, .. } if *node == n1)),
        "{faults:?}"
    );
    assert_eq!(reconfigured, 1);
    assert!(enabled > 2800, "{enabled}");
    assert!((bus.drives[0].torque_command_nm() - 30.0).abs() < 0.01);
    assert_eq!(MAX_AXES, 4);
}
