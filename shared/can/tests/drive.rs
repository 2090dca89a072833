//! The virtual drive on its own, with synthetic time: OD rules, NMT, PDO
//! timing, heartbeats and fault injection.

use mbfc_can::MonoTime;
use mbfc_can::canopen::sdo::{self, SdoAbortCode, SdoData, SdoReply};
use mbfc_can::canopen::{NmtCommand, NmtState, NodeId, SdoValue, decode_heartbeat};
use mbfc_can::cia402::DriveState;
use mbfc_can::drive::{DriveFeedback, Outbox, VirtualDrive, VirtualDriveConfig};
use mbfc_can::frame::{BusError, CanFrame};
use mbfc_can::master::{AxisConfig, CanopenMaster, ConfigError, MasterConfig};
use mbfc_can::pdo::{self, FeedbackLayout};
use mbfc_can::units::AxisScaling;

const SYNC: CanFrame = CanFrame::from_array(0x080, 0, [0; 8]);

fn n1() -> NodeId {
    NodeId::new(1).unwrap()
}

fn scaling() -> AxisScaling {
    AxisScaling {
        gear_ratio: 100.0,
        rated_torque_nm: 2.0,
        counts_per_rev: 4096,
        max_torque_permille: 3000,
    }
}

struct T {
    d: VirtualDrive,
    out: Outbox,
    now: MonoTime,
}

impl T {
    fn new() -> T {
        T::with_watchdog_ms(0)
    }
    fn with_watchdog_ms(ms: u32) -> T {
        let cfg = VirtualDriveConfig {
            sync_watchdog_ms: ms,
            ..VirtualDriveConfig::new(n1(), scaling())
        };
        let mut t = T {
            d: VirtualDrive::new(cfg).unwrap(),
            out: Outbox::new(),
            now: MonoTime::from_millis(1000),
        };
        t.d.power_on(t.now, &mut t.out);
        t
    }
    fn feed(&mut self, f: &CanFrame) -> Vec<CanFrame> {
        self.out.clear();
        self.d.on_frame(f, self.now, &mut self.out);
        self.out.as_slice().to_vec()
    }
    fn write(&mut self, index: u16, sub: u8, v: SdoValue) -> Result<(), SdoAbortCode> {
        let r = self.feed(&sdo::download_request(n1(), index, sub, v.data()));
        match sdo::decode_reply(&r[0]).unwrap().1 {
            SdoReply::DownloadAck { .. } => Ok(()),
            SdoReply::Abort { code, .. } => Err(code),
            other => panic!("{other:?}"),
        }
    }
    fn read(&mut self, index: u16, sub: u8) -> Result<SdoData, SdoAbortCode> {
        let r = self.feed(&sdo::upload_request(n1(), index, sub));
        match sdo::decode_reply(&r[0]).unwrap().1 {
            SdoReply::Upload { data, .. } => Ok(data),
            SdoReply::Abort { code, .. } => Err(code),
            other => panic!("{other:?}"),
        }
    }
    /// Configures CST and the torque-layout PDOs the way the master does.
    fn configure(&mut self) {
        let m = CanopenMaster::new(&MasterConfig::new(vec![AxisConfig {
            node: n1(),
            scaling: scaling(),
            feedback: FeedbackLayout::Torque,
            expect: None,
        }]))
        .unwrap();
        for step in m.startup_plan(0).unwrap().steps() {
            if let mbfc_can::master::SdoStep::Write { index, sub, value } = step {
                self.write(index, sub, value).unwrap();
            }
        }
        self.feed(&NmtCommand::Start.frame(Some(n1())));
    }
}

#[test]
fn boot_up_and_heartbeats() {
    let mut t = T::new();
    assert_eq!(
        decode_heartbeat(&t.out.as_slice()[0]),
        Some((n1(), NmtState::BootUp))
    );
    assert_eq!(t.d.nmt_state(), Some(NmtState::PreOperational));
    assert_eq!(t.d.state(), DriveState::SwitchOnDisabled);
    t.write(0x1017, 0, SdoValue::U16(10)).unwrap();
    let mut beats = 0;
    for ms in 0..100 {
        t.out.clear();
        t.d.poll(t.now.add_millis(ms), &mut t.out);
        beats += t.out.len();
    }
    assert_eq!(beats, 9); // at 10, 20, ..., 90 ms
    t.d.set_heartbeat_enabled(false);
    t.out.clear();
    t.d.poll(t.now.add_millis(500), &mut t.out);
    assert!(t.out.is_empty());
}

#[test]
fn od_rules_and_abort_codes() {
    let mut t = T::new();
    assert_eq!(t.read(0x1000, 0).unwrap().as_u32(), 0x0002_0192);
    assert_eq!(t.read(0x6076, 0).unwrap().as_u32(), 2000);
    assert_eq!(t.read(0x2FFF, 0), Err(SdoAbortCode::NO_OBJECT));
    assert_eq!(t.read(0x6041, 1), Err(SdoAbortCode::NO_SUBINDEX));
    assert_eq!(
        t.write(0x6041, 0, SdoValue::U16(0)),
        Err(SdoAbortCode::READ_ONLY)
    );
    assert_eq!(
        t.write(0x6060, 0, SdoValue::U16(10)),
        Err(SdoAbortCode::TYPE_MISMATCH)
    );
    assert_eq!(
        t.write(0x6060, 0, SdoValue::I8(99)),
        Err(SdoAbortCode::INVALID_VALUE)
    );
    t.write(0x6060, 0, SdoValue::I8(10)).unwrap();
    assert_eq!(t.read(0x6061, 0).unwrap().as_i32(), 10);
    // PDO mapping procedure: mapping only while the PDO is invalid and
    // its count is 0; only mappable objects; at most 64 bits.
    assert_eq!(
        t.write(0x1A00, 0, SdoValue::U8(0)),
        Err(SdoAbortCode::DEVICE_STATE)
    );
    t.write(0x1800, 1, SdoValue::U32(0x8000_0181)).unwrap();
    assert_eq!(
        t.write(0x1A00, 1, SdoValue::U32(0x6064_0020)),
        Err(SdoAbortCode::DEVICE_STATE)
    );
    t.write(0x1A00, 0, SdoValue::U8(0)).unwrap();
    assert_eq!(
        t.write(0x1A00, 1, SdoValue::U32(0x6071_0010)),
        Err(SdoAbortCode::NOT_MAPPABLE)
    );
    assert_eq!(
        t.write(0x1A00, 1, SdoValue::U32(0x6064_0010)),
        Err(SdoAbortCode::NOT_MAPPABLE)
    );
    for s in 1..=3 {
        t.write(0x1A00, s, SdoValue::U32(0x6064_0020)).unwrap();
    }
    assert_eq!(
        t.write(0x1A00, 0, SdoValue::U8(3)),
        Err(SdoAbortCode::PDO_TOO_LONG)
    );
    assert_eq!(
        t.write(0x1A00, 0, SdoValue::U8(9)),
        Err(SdoAbortCode::PDO_TOO_LONG)
    );
    t.write(0x1A00, 0, SdoValue::U8(2)).unwrap();
    // COB-ID: only the node's own, and not changed while valid.
    assert_eq!(
        t.write(0x1800, 1, SdoValue::U32(0x182)),
        Err(SdoAbortCode::INVALID_VALUE)
    );
    t.write(0x1800, 1, SdoValue::U32(0x181)).unwrap();
    assert_eq!(
        t.write(0x1800, 1, SdoValue::U32(0x4000_0181)),
        Err(SdoAbortCode::INVALID_VALUE)
    );
    // A segmented download is refused at its start when the object is
    // read-only; block transfers are not spoken.
    let r = t.feed(&CanFrame::from_array(
        0x601,
        8,
        [0x21, 0x00, 0x10, 0, 4, 0, 0, 0],
    ));
    assert!(matches!(
        sdo::decode_reply(&r[0]).unwrap().1,
        SdoReply::Abort {
            code: SdoAbortCode::READ_ONLY,
            ..
        }
    ));
    let r = t.feed(&CanFrame::from_array(
        0x601,
        8,
        [0xA0, 0x00, 0x10, 0, 0x7F, 0, 0, 0],
    ));
    assert!(matches!(
        sdo::decode_reply(&r[0]).unwrap().1,
        SdoReply::Abort {
            code: SdoAbortCode::BAD_COMMAND,
            ..
        }
    ));
    // Requests for other nodes are ignored.
    assert!(
        t.feed(&sdo::upload_request(NodeId::new(2).unwrap(), 0x1000, 0))
            .is_empty()
    );
    let log: Vec<_> = t.d.sdo_log().collect();
    assert!(
        log.iter()
            .any(|r| r.abort == Some(SdoAbortCode::PDO_TOO_LONG))
    );
}

#[test]
fn pdos_on_sync_with_one_cycle_latency() {
    let mut t = T::new();
    t.configure();
    t.d.set_feedback(DriveFeedback {
        position_rad: 1.0,
        velocity_rad_s: 0.0,
        torque_nm: -4.0,
    });
    let r = t.feed(&SYNC);
    assert_eq!(r.len(), 1);
    let (_, tp) = pdo::decode_tpdo1(&r[0], FeedbackLayout::Torque).unwrap();
    assert_eq!(
        DriveState::decode(tp.statusword),
        Some(DriveState::SwitchOnDisabled)
    );
    assert_eq!(tp.position, scaling().joint_rad_to_counts(1.0));
    assert_eq!(tp.torque, Some(-20));
    // An RPDO is latched until the next SYNC.
    let mut prev = 0;
    for cw in [0x06u16, 0x07, 0x0F] {
        assert!(t.feed(&pdo::rpdo1_frame(n1(), cw, 100)).is_empty());
        assert_eq!(t.d.controlword(), prev, "applied before SYNC");
        t.feed(&SYNC);
        assert_eq!(t.d.controlword(), cw);
        prev = cw;
    }
    assert_eq!(t.d.state(), DriveState::OperationEnabled);
    assert!((t.d.torque_command_nm() - 20.0).abs() < 1e-9);
    // Clamped to max torque (0x6072).
    t.write(0x6072, 0, SdoValue::U16(50)).unwrap();
    assert!((t.d.torque_command_nm() - 10.0).abs() < 1e-9);
    // A short RPDO is not processed and reported by EMCY 0x8210.
    let short = CanFrame::new(0x201, &[0x0F, 0x00]).unwrap();
    let r = t.feed(&short);
    assert_eq!(
        mbfc_can::canopen::Emergency::decode(&r[0]).unwrap().code,
        0x8210
    );
    // Not operational: no PDOs, no torque.
    t.feed(&NmtCommand::EnterPreOperational.frame(None));
    assert!(t.feed(&SYNC).is_empty());
    assert_eq!(t.d.torque_command_nm(), 0.0);
}

#[test]
fn fault_injection() {
    let mut t = T::new();
    t.configure();
    t.d.inject_drop_tpdos(2);
    assert!(t.feed(&SYNC).is_empty());
    assert!(t.feed(&SYNC).is_empty());
    assert_eq!(t.feed(&SYNC).len(), 1);
    t.d.set_tpdo_delay(3_000_000);
    assert!(t.feed(&SYNC).is_empty());
    t.out.clear();
    t.d.poll(t.now.add_millis(2), &mut t.out);
    assert!(t.out.is_empty());
    t.d.poll(t.now.add_millis(3), &mut t.out);
    assert_eq!(t.out.len(), 1);
    t.d.set_tpdo_delay(0);
    t.out.clear();
    t.d.inject_bus_error(BusError::BusOff, &mut t.out);
    assert_eq!(
        BusError::from_frame(&t.out.as_slice()[0]),
        Some(BusError::BusOff)
    );
    t.out.clear();
    t.d.inject_emergency(0x3210, true, &mut t.out);
    let e = mbfc_can::canopen::Emergency::decode(&t.out.as_slice()[0]).unwrap();
    assert_eq!((e.code, e.register), (0x3210, 0x05));
    assert_eq!(t.d.state(), DriveState::FaultReactionActive);
    t.feed(&SYNC);
    assert_eq!(t.d.state(), DriveState::Fault);
    t.feed(&pdo::rpdo1_frame(n1(), 0x80, 0));
    let r = t.feed(&SYNC);
    // The reset EMCY (0x0000) comes with the SYNC that applied the reset.
    assert!(
        r.iter()
            .any(|f| mbfc_can::canopen::Emergency::decode(f).is_some_and(|e| e.is_reset()))
    );
    assert_eq!(t.d.state(), DriveState::SwitchOnDisabled);
    assert_eq!(t.read(0x1001, 0).unwrap().as_u32(), 0);
}

#[test]
fn nmt_resets() {
    let mut t = T::new();
    t.configure();
    assert_eq!(t.d.mode(), 10);
    let r = t.feed(&NmtCommand::ResetCommunication.frame(None));
    assert_eq!(decode_heartbeat(&r[0]), Some((n1(), NmtState::BootUp)));
    assert_eq!(t.read(0x1800, 1).unwrap().as_u32(), 0x181);
    assert_eq!(t.read(0x1A00, 0).unwrap().as_u32(), 1);
    assert_eq!(t.d.mode(), 10); // application objects survive
    t.feed(&NmtCommand::ResetNode.frame(Some(n1())));
    assert_eq!(t.d.mode(), 0);
    // Addressed to another node: ignored.
    t.feed(&NmtCommand::Start.frame(NodeId::new(2)));
    assert_eq!(t.d.nmt_state(), Some(NmtState::PreOperational));
    t.feed(&NmtCommand::Stop.frame(None));
    assert!(t.feed(&sdo::upload_request(n1(), 0x1000, 0)).is_empty());
}

#[test]
fn master_config_is_validated() {
    let a = AxisConfig {
        node: n1(),
        scaling: scaling(),
        feedback: FeedbackLayout::Torque,
        expect: None,
    };
    let err = |c: MasterConfig| CanopenMaster::new(&c).unwrap_err();
    assert_eq!(err(MasterConfig::new(vec![])), ConfigError::NoAxes);
    assert_eq!(
        err(MasterConfig::new(vec![a; 5])),
        ConfigError::TooManyAxes { count: 5 }
    );
    assert_eq!(
        err(MasterConfig::new(vec![a, a])),
        ConfigError::DuplicateNode { node: n1() }
    );
    let mut bad = a;
    bad.scaling.gear_ratio = 0.0;
    assert!(matches!(
        err(MasterConfig::new(vec![bad])),
        ConfigError::Scaling { .. }
    ));
    let mut c = MasterConfig::new(vec![a]);
    c.heartbeat_timeout_ms = 60;
    let e = err(c);
    assert!(e.to_string().contains("60 ms"), "{e}");
    let mut c = MasterConfig::new(vec![a]);
    c.cycle_period_us = 0;
    assert_eq!(err(c), ConfigError::ZeroCyclePeriod);
    let mut c = MasterConfig::new(vec![a]);
    c.tpdo_miss_limit = 0;
    assert_eq!(err(c), ConfigError::ZeroMissLimit);
}

#[test]
fn sync_watchdog_turns_torque_off_when_the_master_goes_silent() {
    let mut t = T::with_watchdog_ms(10);
    t.configure();
    for cw in [0x06u16, 0x07, 0x0F] {
        t.feed(&pdo::rpdo1_frame(n1(), cw, 100));
        t.feed(&SYNC);
    }
    assert_eq!(t.d.state(), DriveState::OperationEnabled);
    // 9 ms of silence, polled each millisecond: still running.
    for _ in 0..9 {
        t.now = t.now.add_millis(1);
        t.out.clear();
        t.d.poll(t.now, &mut t.out);
        assert!(!t.d.sync_lost());
    }
    assert_eq!(t.d.state(), DriveState::OperationEnabled);
    // A SYNC restarts the count.
    t.feed(&SYNC);
    let mut emcy = None;
    for ms in 1..=12 {
        t.now = t.now.add_millis(1);
        t.out.clear();
        t.d.poll(t.now, &mut t.out);
        if let Some(e) = t
            .out
            .as_slice()
            .iter()
            .find_map(mbfc_can::canopen::Emergency::decode)
        {
            emcy = Some((ms, e.code));
            break;
        }
    }
    assert_eq!(emcy, Some((11, 0x8700)), "10 ms of silence");
    assert!(t.d.sync_lost());
    assert_eq!(t.d.torque_command_nm(), 0.0);
    assert!(matches!(
        t.d.state(),
        DriveState::FaultReactionActive | DriveState::Fault
    ));
    // A stall of the drive's own process is not the master's silence.
    let mut t = T::with_watchdog_ms(10);
    t.configure();
    for cw in [0x06u16, 0x07, 0x0F] {
        t.feed(&pdo::rpdo1_frame(n1(), cw, 100));
        t.feed(&SYNC);
    }
    t.d.poll(t.now, &mut t.out);
    t.now = t.now.add_millis(200);
    t.d.poll(t.now, &mut t.out);
    t.feed(&SYNC);
    assert!(!t.d.sync_lost());
    assert_eq!(t.d.state(), DriveState::OperationEnabled);
}

/// The TPDOs (0x180..0x4FF) among frames.
fn tpdos(frames: &[CanFrame]) -> Vec<CanFrame> {
    frames
        .iter()
        .filter(|f| (0x181..0x500).contains(&f.id()) && f.id() & 0x7F == 1 && !f.is_remote())
        .copied()
        .collect()
}

#[test]
fn the_fault_reaction_completes_without_sync() {
    let mut t = T::new();
    t.configure();
    for cw in [0x06u16, 0x07, 0x0F] {
        t.feed(&pdo::rpdo1_frame(n1(), cw, 0));
        t.feed(&SYNC);
    }
    assert_eq!(t.d.state(), DriveState::OperationEnabled);
    t.d.inject_emergency(0x2310, true, &mut t.out);
    assert_eq!(t.d.state(), DriveState::FaultReactionActive);
    // No SYNC any more: the drive's own 1 ms cycle ends the reaction.
    for _ in 0..5 {
        t.now = t.now.add_millis(1);
        t.d.poll(t.now, &mut t.out);
    }
    assert_eq!(t.d.state(), DriveState::Fault);
}

#[test]
fn event_driven_tpdos_follow_changes_event_timer_and_inhibit_time() {
    let mut t = T::new();
    // The CiA 402 default: TPDO1 = statusword, type 255.
    assert_eq!(t.read(0x1800, 2).unwrap().as_u32(), 255);
    t.write(0x1800, 1, SdoValue::U32(0x8000_0181)).unwrap();
    t.write(0x1800, 3, SdoValue::U16(50)).unwrap(); // 5 ms inhibit
    t.write(0x1800, 5, SdoValue::U16(20)).unwrap(); // 20 ms event timer
    t.write(0x1800, 1, SdoValue::U32(0x181)).unwrap();
    // The inhibit time cannot change while the PDO is valid.
    assert_eq!(
        t.write(0x1800, 3, SdoValue::U16(1)),
        Err(SdoAbortCode::INVALID_VALUE)
    );
    let start = t.feed(&NmtCommand::Start.frame(None));
    assert_eq!(tpdos(&start).len(), 1, "sent on entering operational");
    let mut sent = Vec::new();
    for ms in 1..=100u64 {
        t.out.clear();
        t.d.poll(t.now.add_millis(ms), &mut t.out);
        if !tpdos(t.out.as_slice()).is_empty() {
            sent.push(ms);
        }
    }
    assert_eq!(sent, vec![20, 40, 60, 80, 100], "every event timer period");
    // A change goes at once, unless within the inhibit time of the last.
    t.now = t.now.add_millis(101);
    t.out.clear();
    t.d.on_frame(&pdo::rpdo1_frame(n1(), 0x06, 0), t.now, &mut t.out);
    t.d.on_frame(&SYNC, t.now, &mut t.out);
    assert!(
        tpdos(t.out.as_slice()).is_empty(),
        "1 ms after the last: inhibited"
    );
    t.out.clear();
    t.d.poll(t.now.add_millis(4), &mut t.out);
    assert_eq!(
        tpdos(t.out.as_slice()).len(),
        1,
        "sent once the inhibit time is over"
    );
    let sw = u16::from_le_bytes([t.out.as_slice()[0].data()[0], t.out.as_slice()[0].data()[1]]);
    assert_eq!(DriveState::decode(sw), Some(DriveState::ReadyToSwitchOn));
}

#[test]
fn rtr_per_cob_id_bit_30_and_acyclic_synchronous_tpdos() {
    let mut t = T::new();
    t.configure();
    // TPDO2: statusword, acyclic synchronous (type 0), RTR allowed.
    t.write(0x1801, 1, SdoValue::U32(0x8000_0281)).unwrap();
    t.write(0x1A01, 0, SdoValue::U8(0)).unwrap();
    t.write(0x1A01, 1, SdoValue::U32(0x6041_0010)).unwrap();
    t.write(0x1A01, 0, SdoValue::U8(1)).unwrap();
    t.write(0x1801, 2, SdoValue::U8(0)).unwrap();
    t.write(0x1801, 1, SdoValue::U32(0x281)).unwrap();
    let tpdo2 = |f: &[CanFrame]| {
        f.iter()
            .filter(|f| f.id() == 0x281 && !f.is_remote())
            .count()
    };
    assert_eq!(tpdo2(&t.feed(&SYNC)), 1, "first SYNC: new data");
    assert_eq!(tpdo2(&t.feed(&SYNC)), 0, "no change, no TPDO");
    t.feed(&pdo::rpdo1_frame(n1(), 0x06, 0));
    assert_eq!(tpdo2(&t.feed(&SYNC)), 1, "the statusword changed");
    let rtr = CanFrame::new_remote(0x281, false, 2).unwrap();
    assert_eq!(tpdo2(&t.feed(&rtr)), 1, "RTR answered");
    // Bit 30 set: no RTR (a COB-ID change needs the PDO invalid first).
    t.write(0x1801, 1, SdoValue::U32(0x8000_0281)).unwrap();
    t.write(0x1801, 1, SdoValue::U32(0x4000_0281)).unwrap();
    assert_eq!(tpdo2(&t.feed(&rtr)), 0, "RTR not allowed");
    // 29-bit COB-IDs are not supported.
    assert_eq!(
        t.write(0x1801, 1, SdoValue::U32(0xA000_0281)),
        Err(SdoAbortCode::INVALID_VALUE)
    );
}

#[test]
fn sync_window_counter_and_cob_id_sync() {
    let mut t = T::new();
    t.configure();
    // TPDOs later than the synchronous window are discarded.
    t.write(0x1007, 0, SdoValue::U32(500)).unwrap();
    t.d.set_tpdo_delay(800_000);
    assert!(tpdos(&t.feed(&SYNC)).is_empty());
    assert_eq!(t.d.window_discarded(), 1);
    t.d.set_tpdo_delay(0);
    // 0x1019 only while 0x1006 is 0; then SYNCs carry a counter, and a
    // SYNC without one is reported (EMCY 0x8240).
    assert_eq!(
        t.write(0x1019, 0, SdoValue::U8(4)),
        Err(SdoAbortCode::DEVICE_STATE)
    );
    t.write(0x1006, 0, SdoValue::U32(0)).unwrap();
    assert_eq!(
        t.write(0x1019, 0, SdoValue::U8(1)),
        Err(SdoAbortCode::INVALID_VALUE)
    );
    t.write(0x1019, 0, SdoValue::U8(4)).unwrap();
    let r = t.feed(&SYNC);
    let emcy: Vec<_> = r
        .iter()
        .filter_map(mbfc_can::canopen::Emergency::decode)
        .collect();
    assert_eq!(emcy.len(), 1);
    assert_eq!(emcy[0].code, 0x8240);
    let counted = CanFrame::new(0x080, &[1]).unwrap();
    assert_eq!(tpdos(&t.feed(&counted)).len(), 1);
    // 0x1005: the SYNC moves to another COB-ID.
    t.write(0x1005, 0, SdoValue::U32(0x0F0)).unwrap();
    let before = t.d.sync_count();
    t.feed(&counted);
    let moved = CanFrame::new(0x0F0, &[2]).unwrap();
    t.feed(&moved);
    assert_eq!(t.d.sync_count(), before + 1);
    assert_eq!(
        t.write(0x1005, 0, SdoValue::U32(0x4000_0080)),
        Err(SdoAbortCode::INVALID_VALUE),
        "a drive produces no SYNC"
    );
}
