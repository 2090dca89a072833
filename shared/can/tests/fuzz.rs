//! Random bytes through every decoder: nothing may panic.

use mbfc_can::canopen::sdo;
use mbfc_can::canopen::{
    Emergency, HeartbeatConsumer, NmtCommand, NodeId, SdoClient, SdoValue, classify,
    decode_heartbeat, decode_sync,
};
use mbfc_can::cia402::{Command, DriveState, DriveStateMachine, Goal, QuickStopOption, Sequencer};
use mbfc_can::drive::{Outbox, VirtualDrive, VirtualDriveConfig};
use mbfc_can::frame::{BusError, CAN_ERR_FLAG, CanFrame, ErrorFrameInfo};
use mbfc_can::master::{AxisConfig, CanopenMaster, MasterConfig};
use mbfc_can::pdo::{self, FeedbackLayout};
use mbfc_can::transport::{BusName, CanBus, CanError, cannelloni};
use mbfc_can::units::AxisScaling;
use mbfc_can::{MAX_AXES, MonoTime, trace};
use std::time::Duration;

/// xorshift64*: deterministic, dependency-free.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn byte(&mut self) -> u8 {
        self.next() as u8
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
    fn frame(&mut self) -> CanFrame {
        let mut d = [0u8; 8];
        for b in &mut d {
            *b = self.byte();
        }
        // Bias towards CANopen ids of nodes 1..3 so decoders get exercised.
        let id = match self.below(4) {
            0 => self.below(0x800) as u32,
            _ => {
                let funcs = [0x000, 0x080, 0x180, 0x200, 0x280, 0x580, 0x600, 0x700];
                funcs[self.below(8) as usize] + self.below(4) as u32
            }
        };
        let flags = match self.below(10) {
            0 => 0x8000_0000,
            1 => 0x4000_0000,
            2 => CAN_ERR_FLAG,
            _ => 0,
        };
        CanFrame::from_linux(id | flags, self.below(9) as u8, d).unwrap()
    }
}

fn n(id: u8) -> NodeId {
    NodeId::new(id).unwrap()
}

#[test]
fn frame_decoders_never_panic() {
    let mut r = Rng(0x1234_5678_9ABC_DEF1);
    let mut client = SdoClient::new(n(1), Duration::from_millis(1));
    let mut hb = HeartbeatConsumer::new(n(1), 10);
    for i in 0..200_000u64 {
        let f = r.frame();
        let _ = classify(f.id() as u16);
        let _ = NmtCommand::decode(&f);
        let _ = decode_heartbeat(&f);
        let _ = decode_sync(&f);
        let _ = Emergency::decode(&f).map(|e| (e.description(), e.to_string()));
        let _ = sdo::decode_request(&f);
        let _ = sdo::decode_reply(&f);
        let _ = pdo::decode_rpdo1(&f);
        let _ = pdo::decode_tpdo1(&f, FeedbackLayout::Torque);
        let _ = pdo::decode_tpdo1(&f, FeedbackLayout::Velocity);
        let _ = pdo::decode_tpdo2_velocity(&f);
        let _ = BusError::from_frame(&f).map(|e| e.to_string());
        let _ = ErrorFrameInfo::decode(&f).map(|i| (i.counters(), i.conditions().count()));
        let _ = f.to_string();
        if !client.is_busy() {
            let _ = if i % 2 == 0 {
                client.upload(0x6041, 0, MonoTime::ZERO)
            } else {
                client.download(0x6040, 0, SdoValue::U16(6), MonoTime::ZERO)
            };
        }
        let _ = client.on_frame(&f);
        let _ = hb.on_frame(&f, MonoTime::from_nanos(i * 1_000_000));
        let _ = hb.poll(MonoTime::from_nanos(i * 1_000_000));
        let mut buf = [0u8; trace::MAX_LINE];
        let len = trace::format_line(r.next(), "can0", &f, &mut buf);
        let line = std::str::from_utf8(&buf[..len]).unwrap();
        assert_eq!(trace::parse_line(line).unwrap().frame, f, "{line}");
    }
}

#[test]
fn cannelloni_decoder_never_panics() {
    let mut r = Rng(0xDEAD_BEEF_CAFE_F00D);
    let mut buf = vec![0u8; 512];
    for _ in 0..50_000 {
        let len = r.below(200) as usize;
        for b in &mut buf[..len] {
            *b = r.byte();
        }
        if len >= 2 && r.below(2) == 0 {
            buf[0] = 2; // valid header more often
            buf[1] = 0;
        }
        if let Ok((_, it)) = cannelloni::decode_packet(&buf[..len]) {
            for _ in it.take(1000) {}
        }
        // Mutate a valid packet.
        let frames: Vec<CanFrame> = (0..r.below(6)).map(|_| r.frame()).collect();
        let mut pkt = [0u8; 128];
        let n = cannelloni::encode_packet(r.byte(), &frames, &mut pkt).unwrap();
        let decoded: Vec<CanFrame> = cannelloni::decode_packet(&pkt[..n])
            .unwrap()
            .1
            .map(Result::unwrap)
            .collect();
        assert_eq!(decoded, frames);
        let k = r.below(n as u64) as usize;
        pkt[k] = r.byte();
        let cut = r.below(n as u64 + 1) as usize;
        if let Ok((_, it)) = cannelloni::decode_packet(&pkt[..cut]) {
            for _ in it.take(1000) {}
        }
    }
}

#[test]
fn trace_parser_never_panics() {
    let mut r = Rng(42);
    let alphabet = b"0123456789ABCDEFR#().can \n-x";
    for _ in 0..50_000 {
        let len = r.below(60) as usize;
        let s: String = (0..len)
            .map(|_| alphabet[r.below(alphabet.len() as u64) as usize] as char)
            .collect();
        let _ = trace::parse_line(&s);
        let _ = trace::parse_line(&format!("(1.000000) can0 {s}"));
    }
}

#[test]
fn state_machines_never_panic() {
    let mut r = Rng(7);
    for _ in 0..100_000 {
        let w = r.next() as u16;
        let _ = DriveState::decode(w);
        let _ = Command::decode(w);
    }
    let mut m = DriveStateMachine::new(QuickStopOption::StayInQuickStop);
    m.init_complete();
    let mut seq = Sequencer::new();
    for _ in 0..100_000 {
        match r.below(20) {
            0 => {
                m.raise_fault(r.below(2) == 0);
            }
            1 => m.clear_fault_cause(),
            2 => seq.set_goal(
                [
                    Goal::Disabled,
                    Goal::Enabled,
                    Goal::QuickStop,
                    Goal::FaultReset,
                ][r.below(4) as usize],
            ),
            3 => {
                m.on_controlword(r.next() as u16);
            }
            _ => {
                let c = seq.next_controlword(m.statusword());
                m.on_controlword(c);
            }
        }
        m.step();
        assert!(DriveState::decode(m.statusword()) == Some(m.state()));
    }
}

#[test]
fn virtual_drive_survives_random_frames() {
    let mut r = Rng(99);
    let scaling = AxisScaling::default();
    let mut d = VirtualDrive::new(VirtualDriveConfig::new(n(1), scaling)).unwrap();
    let mut out = Outbox::new();
    d.power_on(MonoTime::ZERO, &mut out);
    for i in 0..200_000u64 {
        let now = MonoTime::from_micros(i * 100);
        let mut f = r.frame();
        if r.below(3) == 0 {
            // A random SDO request to this node (random command, index in
            // the drive's range).
            let mut data = f.data_array();
            let idx = [
                0x1000u16, 0x1006, 0x1016, 0x1017, 0x1400, 0x1600, 0x1800, 0x1A00, 0x6040, 0x6060,
                0x6071, 0x6076,
            ][r.below(12) as usize]
                + r.below(4) as u16 * u16::from(r.below(2) == 0);
            data[1..3].copy_from_slice(&idx.to_le_bytes());
            data[3] = r.below(10) as u8;
            f = CanFrame::from_array(0x601, 8, data);
        }
        if r.below(5) == 0 {
            f = CanFrame::from_array(0x080, 0, [0; 8]); // SYNC
        }
        if r.below(50) == 0 {
            f = NmtCommand::Start.frame(None);
        }
        d.on_frame(&f, now, &mut out);
        d.poll(now, &mut out);
        let _ = d.torque_command_nm();
        out.clear();
    }
}

/// A bus that returns random frames and random transport errors.
struct NoiseBus {
    r: Rng,
    left: u32,
}

impl CanBus for NoiseBus {
    fn send(&mut self, _f: &CanFrame) -> Result<(), CanError> {
        match self.r.below(50) {
            0 => Err(CanError::TxQueueFull {
                bus: BusName::Other("noise"),
            }),
            _ => Ok(()),
        }
    }
    fn recv_until(&mut self, _d: MonoTime) -> Result<Option<CanFrame>, CanError> {
        self.try_recv()
    }
    fn try_recv(&mut self) -> Result<Option<CanFrame>, CanError> {
        if self.left == 0 {
            return Ok(None);
        }
        self.left -= 1;
        let f = self.r.frame();
        match self.r.below(40) {
            0 => Err(CanError::BusOff {
                bus: BusName::Other("noise"),
                frame: BusError::BusOff.to_frame(),
            }),
            1 => Err(CanError::Io {
                bus: BusName::Other("noise"),
                op: "recv",
                source: std::io::Error::from_raw_os_error(5),
            }),
            _ => Ok(Some(f)),
        }
    }
    fn as_raw_fd(&self) -> i32 {
        -1
    }
}

#[test]
fn master_cycle_survives_random_frames() {
    let axes = (1..=3)
        .map(|i| AxisConfig {
            node: n(i),
            scaling: AxisScaling::default(),
            feedback: if i == 2 {
                FeedbackLayout::Velocity
            } else {
                FeedbackLayout::Torque
            },
            expect: None,
        })
        .collect();
    let mut m = CanopenMaster::new(&MasterConfig::new(axes)).unwrap();
    m.enable();
    let mut bus = NoiseBus { r: Rng(5), left: 0 };
    for i in 0..20_000u64 {
        bus.left = bus.r.below(12) as u32;
        let now = MonoTime::from_micros(i * 1000);
        let t = [bus.r.next() as f64, f64::NAN, f64::INFINITY, -1e9];
        let res = m.cycle(&mut bus, now, now, &t);
        for f in res.faults.iter() {
            let _ = f.to_string();
        }
        assert!(res.axes().len() <= MAX_AXES);
        if i % 1000 == 0 {
            m.fault_reset();
            m.enable();
        }
    }
}
