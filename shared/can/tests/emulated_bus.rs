//! The master against virtual drives over a real cannelloni/UDP bus on
//! loopback: start-up SDO sequence, enable → run → fault → reset, and every
//! fault the cyclic exchange must report. No timing assertions; deadlines
//! are generous.

mod common;

use std::time::Duration;

use common::{DriveNode, expected, hub, node, pair, scaling};
use mbfc_can::canopen::NmtCommand;
use mbfc_can::canopen::{Identity, NmtState};
use mbfc_can::cia402::DriveState;
use mbfc_can::drive::{DEFAULT_IDENTITY, DriveFeedback, VirtualDrive, VirtualDriveConfig};
use mbfc_can::frame::BusError;
use mbfc_can::master::{
    AxisConfig, CanFault, CanopenMaster, CycleResult, IdentityField, MasterConfig, StartupError,
};
use mbfc_can::pdo::FeedbackLayout;
use mbfc_can::sensor::{SensorProfile, VirtualSensorNode};
use mbfc_can::transport::{CanBus, UdpCanBus};
use mbfc_can::{MAX_AXES, MonoTime};

type Log = Vec<(bool, u16, u8, u32)>;

fn w(index: u16, sub: u8, v: u32) -> (bool, u16, u8, u32) {
    (true, index, sub, v)
}

/// The start-up SDOs a drive must see, written out by hand: first who it
/// is, then its configuration.
fn expected_log(id: u8, layout: FeedbackLayout) -> Log {
    let n = u32::from(id);
    let mut v = vec![
        (false, 0x1000, 0, 0x0002_0192),
        (false, 0x1018, 1, DEFAULT_IDENTITY.vendor_id),
        (false, 0x1018, 2, DEFAULT_IDENTITY.product_code),
        (false, 0x1018, 3, DEFAULT_IDENTITY.revision),
        (false, 0x1018, 4, n),
        w(0x6040, 0, 0),
        w(0x6071, 0, 0),
        w(0x6060, 0, 10),
        // RPDO1: controlword + target torque, every SYNC.
        w(0x1400, 1, 0x8000_0200 + n),
        w(0x1600, 0, 0),
        w(0x1600, 1, 0x6040_0010),
        w(0x1600, 2, 0x6071_0010),
        w(0x1600, 0, 2),
        w(0x1400, 2, 1),
        w(0x1400, 1, 0x200 + n),
        w(0x1401, 1, 0x8000_0300 + n),
        w(0x1402, 1, 0x8000_0400 + n),
        w(0x1403, 1, 0x8000_0500 + n),
        // TPDO1.
        w(0x1800, 1, 0x8000_0180 + n),
        w(0x1A00, 0, 0),
        w(0x1A00, 1, 0x6041_0010),
        w(0x1A00, 2, 0x6064_0020),
    ];
    match layout {
        FeedbackLayout::Torque => v.extend([
            w(0x1A00, 3, 0x6077_0010),
            w(0x1A00, 0, 3),
            w(0x1800, 2, 1),
            w(0x1800, 1, 0x180 + n),
            w(0x1801, 1, 0x8000_0280 + n),
        ]),
        FeedbackLayout::Velocity => v.extend([
            w(0x1A00, 0, 2),
            w(0x1800, 2, 1),
            w(0x1800, 1, 0x180 + n),
            w(0x1801, 1, 0x8000_0280 + n),
            w(0x1A01, 0, 0),
            w(0x1A01, 1, 0x606C_0020),
            w(0x1A01, 0, 1),
            w(0x1801, 2, 1),
            w(0x1801, 1, 0x280 + n),
        ]),
    }
    v.extend([
        w(0x1802, 1, 0x8000_0380 + n),
        w(0x1803, 1, 0x8000_0480 + n),
        w(0x1006, 0, 1000),
        w(0x1017, 0, 50),
        (false, 0x6061, 0, 10),
        (false, 0x6076, 0, 2000),
    ]);
    v
}

fn drive_log(d: &DriveNode) -> Log {
    d.with(|drive, _| {
        drive
            .sdo_log()
            .map(|r| {
                assert_eq!(r.abort, None, "{:#06x}:{} aborted", r.index, r.sub);
                (r.write, r.index, r.sub, r.data.as_u32())
            })
            .collect()
    })
}

fn axis(id: u8, feedback: FeedbackLayout) -> AxisConfig {
    AxisConfig {
        node: node(id),
        scaling: scaling(),
        feedback,
        expect: Some(expected(id)),
    }
}

fn one_cycle(m: &mut CanopenMaster, bus: &mut UdpCanBus, torques: &[f64; MAX_AXES]) -> CycleResult {
    let now = MonoTime::now();
    let r = m.cycle(bus, now, now.add_millis(20), torques);
    std::thread::sleep(Duration::from_micros(500));
    r
}

/// Runs cycles until `pred` holds (at most `max` cycles); returns every
/// fault seen and the last result.
fn run_until(
    m: &mut CanopenMaster,
    bus: &mut UdpCanBus,
    torques: &[f64; MAX_AXES],
    max: usize,
    mut pred: impl FnMut(&CycleResult, &[CanFault]) -> bool,
) -> (Vec<CanFault>, CycleResult) {
    let mut faults = Vec::new();
    for _ in 0..max {
        let r = one_cycle(m, bus, torques);
        faults.extend(r.faults.iter().copied());
        if pred(&r, &faults) {
            return (faults, r);
        }
    }
    panic!("condition not reached in {max} cycles; faults: {faults:?}");
}

struct Rig {
    master: CanopenMaster,
    bus: UdpCanBus,
    drive: DriveNode,
}

fn started_rig(cfg: impl FnOnce(&mut MasterConfig)) -> Rig {
    let (mut bus, dbus) = pair();
    let drive = DriveNode::spawn(DriveNode::new_drive(1), dbus);
    let mut c = MasterConfig::new(vec![axis(1, FeedbackLayout::Torque)]);
    cfg(&mut c);
    let mut master = CanopenMaster::new(&c).unwrap();
    master.start_up(&mut bus).unwrap();
    Rig { master, bus, drive }
}

fn enable(r: &mut Rig) {
    r.master.enable();
    run_until(&mut r.master, &mut r.bus, &[0.0; MAX_AXES], 200, |c, _| {
        c.all_enabled()
    });
}

#[test]
fn startup_sequence_over_udp_pair() {
    let r = started_rig(|_| {});
    assert!(r.master.is_started());
    assert_eq!(drive_log(&r.drive), expected_log(1, FeedbackLayout::Torque));
    r.drive.with(|d, _| {
        assert_eq!(
            d.nmt_state(),
            Some(mbfc_can::canopen::NmtState::Operational)
        );
        assert_eq!(d.mode(), 10);
        assert_eq!(d.state(), DriveState::SwitchOnDisabled);
    });
    // The plan the master reports is what the drive received.
    let plan: Vec<_> = r.master.startup_plan(0).unwrap().steps().collect();
    assert_eq!(plan.len(), expected_log(1, FeedbackLayout::Torque).len());
}

#[test]
fn startup_sequence_through_hub_two_drives() {
    let (_hub, mut buses) = hub(3);
    let b2 = buses.pop().unwrap();
    let b1 = buses.pop().unwrap();
    let mut mbus = buses.pop().unwrap();
    let d1 = DriveNode::spawn(DriveNode::new_drive(1), b1);
    let d2 = DriveNode::spawn(DriveNode::new_drive(2), b2);
    let cfg = MasterConfig::new(vec![
        axis(1, FeedbackLayout::Torque),
        axis(2, FeedbackLayout::Velocity),
    ]);
    let mut m = CanopenMaster::new(&cfg).unwrap();
    m.start_up(&mut mbus).unwrap();
    assert_eq!(drive_log(&d1), expected_log(1, FeedbackLayout::Torque));
    assert_eq!(drive_log(&d2), expected_log(2, FeedbackLayout::Velocity));

    d1.with(|d, _| {
        d.set_feedback(DriveFeedback {
            position_rad: 0.5,
            velocity_rad_s: 0.0,
            torque_nm: 3.0,
        })
    });
    d2.with(|d, _| {
        d.set_feedback(DriveFeedback {
            position_rad: -0.25,
            velocity_rad_s: 1.5,
            torque_nm: 0.0,
        })
    });
    m.enable();
    let torques = [20.0, -40.0, 0.0, 0.0];
    let (_, r) = run_until(&mut m, &mut mbus, &torques, 300, |c, _| {
        c.all_enabled() && c.all_fresh() && c.axes()[1].target_torque_permille != 0
    });
    let a = r.axes();
    assert!((a[0].position_rad - 0.5).abs() < 1e-4, "{:?}", a[0]);
    assert!((a[0].torque_nm.unwrap() - 3.0).abs() < 0.11);
    assert_eq!(a[0].velocity_rad_s, None);
    assert!((a[1].position_rad + 0.25).abs() < 1e-4);
    assert!((a[1].velocity_rad_s.unwrap() - 1.5).abs() < 1e-3);
    assert_eq!(a[1].torque_nm, None);
    assert_eq!(a[1].target_torque_permille, -200);
    // One more cycle so the drives apply the RPDO on the next SYNC.
    run_until(&mut m, &mut mbus, &torques, 100, |_, _| {
        d2.with(|d, _| d.torque_command_nm() != 0.0)
    });
    d1.with(|d, _| assert!((d.torque_command_nm() - 20.0).abs() < 1e-9));
    d2.with(|d, _| assert!((d.torque_command_nm() + 40.0).abs() < 1e-9));
}

#[test]
fn enable_run_fault_reset_cycle() {
    let mut r = started_rig(|_| {});
    enable(&mut r);
    // Run: torque reaches the drive, feedback reaches the master.
    let torques = [12.4, 0.0, 0.0, 0.0];
    for k in 0..50 {
        let pos = 0.01 * f64::from(k);
        r.drive.with(|d, _| {
            d.set_feedback(DriveFeedback {
                position_rad: pos,
                velocity_rad_s: 0.1,
                torque_nm: 12.4,
            })
        });
        let c = one_cycle(&mut r.master, &mut r.bus, &torques);
        assert!(c.faults.is_empty(), "{:?}", c.faults);
        assert_eq!(c.axes()[0].target_torque_permille, 62);
        if c.axes()[0].fresh {
            assert!((c.axes()[0].position_rad - pos).abs() < 1e-4);
        }
    }
    r.drive.with(|d, _| {
        assert_eq!(d.target_torque_permille(), 62);
        assert!((d.torque_command_nm() - 12.4).abs() < 1e-9);
        assert!(d.sync_count() >= 50);
    });

    // Fault: over-current EMCY, drive goes to Fault. The EMCY may arrive
    // after the TPDO of the same SYNC, i.e. in the next cycle.
    r.drive.with(|d, out| d.inject_emergency(0x2310, true, out));
    let (faults, c) = run_until(&mut r.master, &mut r.bus, &torques, 100, |_, f| {
        f.iter().any(|x| matches!(x, CanFault::DriveFault { .. }))
            && f.iter().any(|x| matches!(x, CanFault::Emergency { .. }))
    });
    assert!(
        faults.iter().any(|f| matches!(
            f,
            CanFault::Emergency { node: n, emcy } if *n == node(1) && emcy.code == 0x2310
        )),
        "{faults:?}"
    );
    assert_eq!(c.axes()[0].target_torque_permille, 0);
    r.drive.with(|d, _| {
        assert_eq!(d.state(), DriveState::Fault);
        assert_eq!(d.torque_command_nm(), 0.0);
    });
    let shown = faults
        .iter()
        .map(|f| f.to_string())
        .collect::<Vec<_>>()
        .join("; ");
    assert!(shown.contains("node 1"), "{shown}");
    assert!(shown.contains("continuous over-current"), "{shown}");

    // Fault reset → Switch on disabled, then enable again.
    r.master.fault_reset();
    let (faults, _) = run_until(&mut r.master, &mut r.bus, &torques, 200, |c, _| {
        c.axes()[0].state == Some(DriveState::SwitchOnDisabled)
    });
    assert!(faults.is_empty(), "{faults:?}");
    r.drive
        .with(|d, _| assert_eq!(d.state(), DriveState::SwitchOnDisabled));
    enable(&mut r);
    run_until(&mut r.master, &mut r.bus, &torques, 50, |_, _| {
        r.drive.with(|d, _| d.torque_command_nm() != 0.0)
    });
}

#[test]
fn quick_stop_and_disable() {
    let mut r = started_rig(|_| {});
    enable(&mut r);
    r.master.quick_stop();
    run_until(&mut r.master, &mut r.bus, &[5.0; MAX_AXES], 200, |c, _| {
        c.axes()[0].state == Some(DriveState::SwitchOnDisabled)
    });
    enable(&mut r);
    r.master.disable();
    run_until(&mut r.master, &mut r.bus, &[5.0; MAX_AXES], 200, |c, _| {
        c.axes()[0].state == Some(DriveState::SwitchOnDisabled)
            && c.axes()[0].target_torque_permille == 0
    });
    r.master.shutdown(&mut r.bus).unwrap();
}

#[test]
fn three_missed_tpdos_are_reported_once() {
    let mut r = started_rig(|_| {});
    enable(&mut r);
    r.drive.with(|d, _| d.inject_drop_tpdos(5));
    let (faults, _) = run_until(&mut r.master, &mut r.bus, &[0.0; MAX_AXES], 100, |c, f| {
        !f.is_empty() && c.all_fresh()
    });
    assert_eq!(
        faults,
        vec![CanFault::TpdoMissing {
            node: node(1),
            cycles: 3
        }]
    );
}

#[test]
fn late_tpdos_count_as_missing() {
    let mut r = started_rig(|_| {});
    r.drive.with(|d, _| d.set_tpdo_delay(15_000_000));
    let mut late = 0;
    let mut faults = Vec::new();
    for _ in 0..20 {
        let now = MonoTime::now();
        let c = r
            .master
            .cycle(&mut r.bus, now, now.add_millis(2), &[0.0; MAX_AXES]);
        late += c.late_tpdos;
        faults.extend(c.faults.iter().copied());
        std::thread::sleep(Duration::from_millis(3));
    }
    assert!(late > 0);
    assert!(faults.contains(&CanFault::TpdoMissing {
        node: node(1),
        cycles: 3
    }));
}

#[test]
fn emergency_without_fault_is_reported() {
    let mut r = started_rig(|_| {});
    r.drive
        .with(|d, out| d.inject_emergency(0x4310, false, out));
    let (faults, _) = run_until(&mut r.master, &mut r.bus, &[0.0; MAX_AXES], 100, |_, f| {
        !f.is_empty()
    });
    match faults[0] {
        CanFault::Emergency { node: n, emcy } => {
            assert_eq!(n, node(1));
            assert_eq!(emcy.code, 0x4310);
            assert_eq!(emcy.description(), "excess temperature drive");
        }
        f => panic!("{f:?}"),
    }
}

#[test]
fn heartbeat_loss_is_reported() {
    let mut r = started_rig(|c| {
        c.producer_heartbeat_ms = 10;
        c.heartbeat_timeout_ms = 40;
    });
    // Heartbeats flow: a few hundred cycles without fault.
    for _ in 0..100 {
        let c = one_cycle(&mut r.master, &mut r.bus, &[0.0; MAX_AXES]);
        assert!(c.faults.is_empty(), "{:?}", c.faults);
    }
    r.drive.with(|d, _| d.set_heartbeat_enabled(false));
    let (faults, _) = run_until(&mut r.master, &mut r.bus, &[0.0; MAX_AXES], 5000, |_, f| {
        !f.is_empty()
    });
    assert_eq!(faults, vec![CanFault::HeartbeatLost { node: node(1) }]);
}

#[test]
fn bus_off_error_frames_are_reported() {
    let mut r = started_rig(|_| {});
    r.drive
        .with(|d, out| d.inject_bus_error(BusError::BusOff, out));
    let (faults, _) = run_until(&mut r.master, &mut r.bus, &[0.0; MAX_AXES], 100, |_, f| {
        !f.is_empty()
    });
    assert!(matches!(faults[0], CanFault::BusOff { .. }), "{faults:?}");
    assert_eq!(faults[0].node(), None);
    r.drive.with(|d, out| {
        d.inject_bus_error(
            BusError::ErrorPassive {
                tx: true,
                rx: false,
            },
            out,
        );
        d.inject_bus_error(BusError::NoAck, out);
        // A warning is a diagnostic, not a fault.
        d.inject_bus_error(
            BusError::ErrorWarning {
                tx: true,
                rx: false,
            },
            out,
        );
    });
    let (faults, _) = run_until(&mut r.master, &mut r.bus, &[0.0; MAX_AXES], 100, |_, f| {
        f.len() >= 2
    });
    assert!(
        matches!(faults[0], CanFault::ErrorPassive { .. }),
        "{faults:?}"
    );
    assert!(matches!(faults[1], CanFault::NoAck { .. }), "{faults:?}");
    for _ in 0..5 {
        let c = one_cycle(&mut r.master, &mut r.bus, &[0.0; MAX_AXES]);
        assert!(c.faults.is_empty(), "{:?}", c.faults);
    }
}

#[test]
fn unexpected_boot_up_is_reported() {
    let mut r = started_rig(|_| {});
    enable(&mut r);
    // The drive reboots (as after a power glitch): boot-up, PDOs back to
    // defaults, so the TPDOs stop too.
    r.drive.with(|d, out| {
        d.on_frame(
            &NmtCommand::ResetCommunication.frame(None),
            MonoTime::now(),
            out,
        )
    });
    let (faults, _) = run_until(&mut r.master, &mut r.bus, &[0.0; MAX_AXES], 100, |_, f| {
        f.iter().any(|x| matches!(x, CanFault::TpdoMissing { .. }))
    });
    assert_eq!(faults[0], CanFault::UnexpectedBootUp { node: node(1) });
    assert_eq!(
        faults[1],
        CanFault::TpdoMissing {
            node: node(1),
            cycles: 3
        }
    );
}

#[test]
fn a_rebooted_drive_is_configured_again_in_the_exchange_and_enables() {
    let mut r = started_rig(|_| {});
    enable(&mut r);
    // A power glitch: every object back to its default, boot-up.
    r.drive.with(|d, out| d.reboot(MonoTime::now(), out));
    let (faults, _) = run_until(&mut r.master, &mut r.bus, &[0.0; MAX_AXES], 1000, |c, _| {
        c.reconfigured.is_some()
    });
    assert_eq!(faults[0], CanFault::UnexpectedBootUp { node: node(1) });
    assert!(
        !faults
            .iter()
            .any(|f| matches!(f, CanFault::ReconfigureFailed { .. })),
        "{faults:?}"
    );
    assert!(!r.master.is_reconfiguring());
    // The whole start-up plan again, in order, then NMT start.
    let expected = expected_log(1, FeedbackLayout::Torque);
    let log = drive_log(&r.drive);
    assert!(log.len() >= expected.len());
    assert_eq!(log[log.len() - expected.len()..], expected[..]);
    // Back in the exchange: fresh TPDOs, enable, torque reaches the drive.
    run_until(&mut r.master, &mut r.bus, &[0.0; MAX_AXES], 200, |c, _| {
        c.all_fresh()
    });
    r.drive.with(|d, _| {
        assert_eq!(
            d.nmt_state(),
            Some(mbfc_can::canopen::NmtState::Operational)
        );
        assert_eq!(d.mode(), 10);
    });
    enable(&mut r);
    run_until(&mut r.master, &mut r.bus, &[5.0; MAX_AXES], 50, |_, _| {
        r.drive.with(|d, _| d.torque_command_nm() != 0.0)
    });
}

#[test]
fn a_failed_configuration_after_a_reboot_is_reported_and_tried_again_on_fault_reset() {
    let mut r = started_rig(|_| {});
    enable(&mut r);
    r.drive.with(|d, out| d.reboot(MonoTime::now(), out));
    // The SDO server goes silent: the first SDO of the plan times out.
    r.drive.with(|d, _| d.set_sdo_silent(true));
    let (faults, _) = run_until(&mut r.master, &mut r.bus, &[0.0; MAX_AXES], 2000, |_, f| {
        f.iter()
            .any(|x| matches!(x, CanFault::ReconfigureFailed { .. }))
    });
    let failed = faults
        .iter()
        .find(|f| matches!(f, CanFault::ReconfigureFailed { .. }))
        .unwrap();
    assert_eq!(failed.node(), Some(node(1)));
    assert!(failed.to_string().contains("timed out"), "{failed}");
    assert!(!r.master.is_reconfiguring());
    // Not again by itself: the operator's fault reset tries again.
    for _ in 0..50 {
        one_cycle(&mut r.master, &mut r.bus, &[0.0; MAX_AXES]);
        assert!(!r.master.is_reconfiguring());
    }
    r.drive.with(|d, _| d.set_sdo_silent(false));
    r.master.fault_reset();
    assert!(r.master.is_reconfiguring());
    let (faults, _) = run_until(&mut r.master, &mut r.bus, &[0.0; MAX_AXES], 1000, |c, _| {
        c.reconfigured == Some(node(1))
    });
    assert!(faults.is_empty(), "{faults:?}");
    enable(&mut r);
}

#[test]
fn nmt_state_other_than_operational_is_reported() {
    let mut r = started_rig(|c| c.producer_heartbeat_ms = 10);
    r.drive
        .with(|d, out| d.on_frame(&NmtCommand::Stop.frame(None), MonoTime::now(), out));
    let (faults, _) = run_until(&mut r.master, &mut r.bus, &[0.0; MAX_AXES], 2000, |_, f| {
        f.iter()
            .any(|x| matches!(x, CanFault::NotOperational { .. }))
            && f.iter().any(|x| matches!(x, CanFault::TpdoMissing { .. }))
    });
    assert!(faults.contains(&CanFault::NotOperational {
        node: node(1),
        state: mbfc_can::canopen::NmtState::Stopped
    }));
    assert!(faults.contains(&CanFault::TpdoMissing {
        node: node(1),
        cycles: 3
    }));
}

#[test]
fn startup_fails_cleanly_without_drive() {
    let (mut bus, _silent) = pair();
    let mut c = MasterConfig::new(vec![axis(7, FeedbackLayout::Torque)]);
    c.boot_timeout_ms = 50;
    let mut m = CanopenMaster::new(&c).unwrap();
    let e = m.start_up(&mut bus).unwrap_err();
    assert!(e.to_string().contains("node 7"), "{e}");
    assert!(e.to_string().contains("boot-up"), "{e}");
    // No reset: the first SDO (the device type, before anything is
    // written) times out instead, naming the object.
    c.reset = mbfc_can::master::StartupReset::None;
    c.sdo_timeout_ms = 20;
    let mut m = CanopenMaster::new(&c).unwrap();
    let e = m.start_up(&mut bus).unwrap_err();
    assert!(e.to_string().contains("0x1000"), "{e}");
    assert!(e.to_string().contains("timed out"), "{e}");
    drop(bus.flush());
}

#[test]
fn startup_detects_rated_torque_mismatch() {
    let (mut bus, dbus) = pair();
    let _d = DriveNode::spawn(DriveNode::new_drive(1), dbus);
    let mut a = axis(1, FeedbackLayout::Torque);
    a.scaling.rated_torque_nm = 2.5;
    let mut m = CanopenMaster::new(&MasterConfig::new(vec![a])).unwrap();
    let e = m.start_up(&mut bus).unwrap_err();
    assert!(e.to_string().contains("2000 mN·m"), "{e}");
    assert!(e.to_string().contains("2500 mN·m"), "{e}");
}

#[test]
fn batched_master_endpoint_works() {
    // One datagram per cycle for SYNC, and one for all RPDOs.
    let (mut bus, dbus) = pair();
    bus.set_batching(true);
    let drive = DriveNode::spawn(DriveNode::new_drive(1), dbus);
    let mut m =
        CanopenMaster::new(&MasterConfig::new(vec![axis(1, FeedbackLayout::Torque)])).unwrap();
    m.start_up(&mut bus).unwrap();
    assert_eq!(drive_log(&drive), expected_log(1, FeedbackLayout::Torque));
    m.enable();
    run_until(&mut m, &mut bus, &[1.0; MAX_AXES], 200, |c, _| {
        c.all_enabled()
    });
    assert!(bus.stats().tx_frames > bus.stats().tx_packets / 2);
}

/// A drive at node 1 with `identity` and a master expecting the default.
fn wrong_device_start(drive: VirtualDrive) -> (DriveNode, StartupError) {
    let (mut bus, dbus) = pair();
    let d = DriveNode::spawn(drive, dbus);
    let mut m =
        CanopenMaster::new(&MasterConfig::new(vec![axis(1, FeedbackLayout::Torque)])).unwrap();
    let e = m.start_up(&mut bus).unwrap_err();
    assert!(!m.is_started());
    (d, e)
}

/// Nothing was written to it, and it was never started.
fn untouched(d: &DriveNode) {
    d.with(|drive, _| {
        assert!(drive.sdo_log().all(|r| !r.write), "written to");
        assert_eq!(drive.nmt_state(), Some(NmtState::PreOperational));
        assert_eq!(drive.state(), DriveState::SwitchOnDisabled);
    });
}

#[test]
fn startup_refuses_a_drive_of_another_vendor_or_product_naming_both_values() {
    for (field, identity) in [
        (
            IdentityField::VendorId,
            Identity {
                vendor_id: 0x0000_00AB,
                ..DEFAULT_IDENTITY
            },
        ),
        (
            IdentityField::ProductCode,
            Identity {
                product_code: 0x0000_0777,
                ..DEFAULT_IDENTITY
            },
        ),
    ] {
        let cfg = VirtualDriveConfig {
            identity: Identity {
                serial: 1,
                ..identity
            },
            ..VirtualDriveConfig::new(node(1), scaling())
        };
        let (d, e) = wrong_device_start(VirtualDrive::new(cfg).unwrap());
        let StartupError::WrongDevice(m) = e else {
            panic!("{e}");
        };
        assert_eq!(m.field, field);
        let (expected, found) = match field {
            IdentityField::VendorId => (DEFAULT_IDENTITY.vendor_id, 0xAB),
            _ => (DEFAULT_IDENTITY.product_code, 0x777),
        };
        assert_eq!((m.node, m.expected, m.found), (node(1), expected, found));
        let text = e.to_string();
        assert!(text.contains("node 1"), "{text}");
        assert!(text.contains(&format!("{expected:#010x}")), "{text}");
        assert!(text.contains(&format!("{found:#010x}")), "{text}");
        untouched(&d);
    }
}

#[test]
fn startup_refuses_a_node_that_is_not_a_cia402_drive() {
    // A force sensor (CiA 404) answers at the axis' node id.
    let (mut bus, dbus) = pair();
    let sensor = VirtualSensorNode::new(node(1), &NOT_A_DRIVE, DEFAULT_IDENTITY);
    let served = common::SensorNode::spawn(sensor, dbus);
    let mut m =
        CanopenMaster::new(&MasterConfig::new(vec![axis(1, FeedbackLayout::Torque)])).unwrap();
    let e = m.start_up(&mut bus).unwrap_err();
    let StartupError::WrongDevice(w) = e else {
        panic!("{e}");
    };
    assert_eq!(w.field, IdentityField::DeviceType);
    assert_eq!((w.expected, w.found), (0x0002_0192, 0x0000_0194));
    assert!(e.to_string().contains("0x00020192"), "{e}");
    assert!(e.to_string().contains("0x00000194"), "{e}");
    served.with(|s, _| {
        assert_eq!(s.nmt_state(), Some(NmtState::PreOperational));
        assert!(s.sdo_log().all(|r| !r.write), "written to");
    });
}

/// A device that is not a drive (a CiA 404 measuring device).
const NOT_A_DRIVE: SensorProfile = SensorProfile {
    device_type: 0x0000_0194,
    name: "not a drive",
    objects: &[],
    tpdo1: &[],
};

#[test]
fn a_different_drive_after_a_reboot_is_refused_and_never_enabled() {
    let mut r = started_rig(|_| {});
    enable(&mut r);
    // Another drive takes node 1's place (a swap, or a wrong spare).
    r.drive.with(|d, out| {
        let cfg = VirtualDriveConfig {
            identity: Identity {
                serial: 1,
                vendor_id: 0x0000_0042,
                ..DEFAULT_IDENTITY
            },
            ..VirtualDriveConfig::new(node(1), scaling())
        };
        *d = VirtualDrive::new(cfg).unwrap();
        d.power_on(MonoTime::now(), out);
    });
    let (faults, _) = run_until(&mut r.master, &mut r.bus, &[0.0; MAX_AXES], 1000, |_, f| {
        f.iter().any(|x| matches!(x, CanFault::WrongDevice(_)))
    });
    assert_eq!(faults[0], CanFault::UnexpectedBootUp { node: node(1) });
    let wrong = faults
        .iter()
        .find_map(|f| match f {
            CanFault::WrongDevice(m) => Some(*m),
            _ => None,
        })
        .unwrap();
    assert_eq!(wrong.field, IdentityField::VendorId);
    assert_eq!(
        (wrong.expected, wrong.found),
        (DEFAULT_IDENTITY.vendor_id, 0x42)
    );
    assert!(!r.master.is_reconfiguring());
    // Asked to enable, with torque, it stays unconfigured and off.
    r.master.fault_reset();
    r.master.enable();
    for _ in 0..100 {
        one_cycle(&mut r.master, &mut r.bus, &[5.0; MAX_AXES]);
    }
    r.drive.with(|d, _| {
        assert_eq!(d.nmt_state(), Some(NmtState::PreOperational));
        assert_ne!(d.state(), DriveState::OperationEnabled);
        assert_eq!(d.torque_command_nm(), 0.0);
        assert!(d.sdo_log().all(|rec| !rec.write), "written to");
    });
}
