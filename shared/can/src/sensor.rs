//! A virtual CANopen sensor node: a device that is not a drive (a force
//! sensor, an I/O module) and sends one TPDO per SYNC.
//!
//! [`VirtualSensorNode`] is the device side that the master's sensor nodes
//! ([`crate::master::SensorNodeConfig`]) talk to: NMT, boot-up and
//! heartbeat, an expedited SDO server on a small object dictionary (device
//! type, error register, producer heartbeat, TPDO1 communication parameter
//! and its fixed mapping), TPDO1 with the payload the caller sets on every
//! SYNC (transmission type 1..=240), EMCY, and the same fault injection as
//! [`crate::VirtualDrive`]. Like the drive it never reads a clock and never
//! touches a socket; the per-SYNC path does not allocate.

use crate::canopen::sdo::{self, SdoAbortCode, SdoData, SdoRequest};
use crate::canopen::{
    CobKind, Emergency, NmtCommand, NmtState, NodeId, classify, cob, heartbeat_frame,
};
use crate::drive::Outbox;
use crate::frame::{BusError, CanFrame};
use crate::od;
use crate::time::MonoTime;

const DELAY_SLOTS: usize = 16;

/// A simulated sensor node. See the [module docs](self).
#[derive(Clone, Debug)]
pub struct VirtualSensorNode {
    node: NodeId,
    device_type: u32,
    /// TPDO1 mapping entries (read-only: the device's fixed mapping).
    mapping: [u32; 8],
    mapping_len: u8,
    nmt: Option<NmtState>,
    producer_hb_ms: u16,
    next_heartbeat: Option<MonoTime>,
    heartbeat_enabled: bool,
    tpdo_cob: u32,
    transmission: u8,
    sync_counter: u8,
    payload: [u8; 8],
    payload_len: u8,
    error_register: u8,
    drop_tpdo_syncs: u32,
    tpdo_delay_ns: u64,
    delayed_syncs: u32,
    delayed: [Option<(MonoTime, CanFrame)>; DELAY_SLOTS],
    sync_count: u64,
    tpdos_sent: u64,
}

impl VirtualSensorNode {
    /// A powered-off node with `device_type` (object 0x1000) whose TPDO1
    /// carries the objects of `mapping` (entries as in
    /// [`od::mapping`], at most 8, at most 64 bits in all).
    pub fn new(node: NodeId, device_type: u32, mapping: &[u32]) -> VirtualSensorNode {
        let mut m = [0u32; 8];
        let mut bits = 0u32;
        let mut n = 0u8;
        for (slot, e) in m.iter_mut().zip(mapping) {
            let b = u32::from(od::unmap(*e).2);
            if bits + b > 64 {
                break;
            }
            bits += b;
            *slot = *e;
            n += 1;
        }
        VirtualSensorNode {
            node,
            device_type,
            mapping: m,
            mapping_len: n,
            nmt: None,
            producer_hb_ms: 0,
            next_heartbeat: None,
            heartbeat_enabled: true,
            tpdo_cob: u32::from(cob::tpdo1(node)) | od::PDO_COB_INVALID,
            transmission: 0xFF,
            sync_counter: 0,
            payload: [0; 8],
            payload_len: (bits / 8) as u8,
            error_register: 0,
            drop_tpdo_syncs: 0,
            tpdo_delay_ns: 0,
            delayed_syncs: 0,
            delayed: [None; DELAY_SLOTS],
            sync_count: 0,
            tpdos_sent: 0,
        }
    }

    /// The node id.
    pub fn node(&self) -> NodeId {
        self.node
    }

    /// NMT state (`None` before power-on).
    pub fn nmt_state(&self) -> Option<NmtState> {
        self.nmt
    }

    /// SYNCs received.
    pub fn sync_count(&self) -> u64 {
        self.sync_count
    }

    /// TPDOs sent (or queued with a delay).
    pub fn tpdos_sent(&self) -> u64 {
        self.tpdos_sent
    }

    /// Payload bytes of TPDO1 (from the mapping).
    pub fn payload_len(&self) -> u8 {
        self.payload_len
    }

    /// Power-on: boot-up message, NMT pre-operational, communication
    /// objects at their defaults (TPDO1 invalid, heartbeat off).
    pub fn power_on(&mut self, now: MonoTime, out: &mut Outbox) {
        self.reset_communication();
        self.boot(now, out);
    }

    fn reset_communication(&mut self) {
        self.producer_hb_ms = 0;
        self.tpdo_cob = u32::from(cob::tpdo1(self.node)) | od::PDO_COB_INVALID;
        self.transmission = 0xFF;
        self.sync_counter = 0;
    }

    fn boot(&mut self, now: MonoTime, out: &mut Outbox) {
        out.push(heartbeat_frame(self.node, NmtState::BootUp));
        self.nmt = Some(NmtState::PreOperational);
        self.schedule_heartbeat(now);
    }

    fn schedule_heartbeat(&mut self, now: MonoTime) {
        self.next_heartbeat =
            (self.producer_hb_ms > 0).then(|| now.add_millis(u64::from(self.producer_hb_ms)));
    }

    /// The payload of the next TPDO1s (the first [`payload_len`] bytes are
    /// sent).
    ///
    /// [`payload_len`]: Self::payload_len
    pub fn set_payload(&mut self, data: [u8; 8]) {
        self.payload = data;
    }

    // ---- fault injection ------------------------------------------------

    /// Drops the TPDOs of the next `syncs` SYNCs.
    pub fn inject_drop_tpdos(&mut self, syncs: u32) {
        self.drop_tpdo_syncs = syncs;
    }

    /// Sends an EMCY with `code` (and sets the error register).
    pub fn inject_emergency(&mut self, code: u16, out: &mut Outbox) {
        self.error_register |= 0x01;
        out.push(
            Emergency {
                node: self.node,
                code,
                register: self.error_register,
                manufacturer: [0; 5],
            }
            .frame(),
        );
    }

    /// Stops (`false`) or resumes heartbeat production.
    pub fn set_heartbeat_enabled(&mut self, on: bool) {
        self.heartbeat_enabled = on;
    }

    /// Emits the error frame of `e` onto the emulated bus.
    pub fn inject_bus_error(&mut self, e: BusError, out: &mut Outbox) {
        out.push(e.to_frame());
    }

    /// Holds the TPDOs of the next `syncs` SYNCs for `delay_ns` after their
    /// SYNC; [`poll`](Self::poll) releases them.
    pub fn inject_tpdo_delay(&mut self, delay_ns: u64, syncs: u32) {
        self.tpdo_delay_ns = delay_ns;
        self.delayed_syncs = syncs;
    }

    // ---- cyclic ---------------------------------------------------------

    /// Heartbeats and delayed TPDOs due at `now`.
    pub fn poll(&mut self, now: MonoTime, out: &mut Outbox) {
        if let (Some(t), Some(state)) = (self.next_heartbeat, self.nmt)
            && now >= t
        {
            if self.heartbeat_enabled {
                out.push(heartbeat_frame(self.node, state));
            }
            let period = u64::from(self.producer_hb_ms) * 1_000_000;
            let mut next = t.add_nanos(period);
            if next <= now {
                next = now.add_nanos(period);
            }
            self.next_heartbeat = Some(next);
        }
        for slot in self.delayed.iter_mut() {
            if let Some((at, f)) = *slot
                && now >= at
            {
                out.push(f);
                *slot = None;
            }
        }
    }

    /// Handles one received frame.
    pub fn on_frame(&mut self, frame: &CanFrame, now: MonoTime, out: &mut Outbox) {
        let Some(id) = frame.std_id() else {
            return;
        };
        if self.nmt.is_none() {
            return;
        }
        match classify(id) {
            CobKind::Nmt => self.on_nmt(frame, now, out),
            CobKind::Sync => self.on_sync(now, out),
            CobKind::SdoRx(n) if n == self.node => self.on_sdo(frame, now, out),
            _ => {}
        }
    }

    fn on_nmt(&mut self, frame: &CanFrame, now: MonoTime, out: &mut Outbox) {
        let Some((cmd, target)) = NmtCommand::decode(frame) else {
            return;
        };
        if !NmtCommand::addresses(target, self.node) {
            return;
        }
        match cmd {
            NmtCommand::Start => self.nmt = Some(NmtState::Operational),
            NmtCommand::Stop => self.nmt = Some(NmtState::Stopped),
            NmtCommand::EnterPreOperational => self.nmt = Some(NmtState::PreOperational),
            NmtCommand::ResetCommunication | NmtCommand::ResetNode => {
                self.reset_communication();
                if cmd == NmtCommand::ResetNode {
                    self.error_register = 0;
                }
                self.boot(now, out);
            }
        }
    }

    fn on_sync(&mut self, now: MonoTime, out: &mut Outbox) {
        self.sync_count += 1;
        if self.nmt != Some(NmtState::Operational)
            || self.tpdo_cob & od::PDO_COB_INVALID != 0
            || !(1..=240).contains(&self.transmission)
        {
            return;
        }
        self.sync_counter = self.sync_counter.saturating_add(1);
        if self.sync_counter < self.transmission {
            return;
        }
        self.sync_counter = 0;
        if self.drop_tpdo_syncs > 0 {
            self.drop_tpdo_syncs -= 1;
            return;
        }
        let f = CanFrame::from_array(
            (self.tpdo_cob & 0x7FF) as u16,
            self.payload_len,
            self.payload,
        );
        self.tpdos_sent += 1;
        if self.delayed_syncs > 0 && self.tpdo_delay_ns > 0 {
            self.delayed_syncs -= 1;
            if let Some(slot) = self.delayed.iter_mut().find(|s| s.is_none()) {
                *slot = Some((now.add_nanos(self.tpdo_delay_ns), f));
            }
        } else {
            out.push(f);
        }
    }

    fn on_sdo(&mut self, frame: &CanFrame, now: MonoTime, out: &mut Outbox) {
        let Some((node, req)) = sdo::decode_request(frame) else {
            return;
        };
        match req {
            SdoRequest::Download { index, sub, data } => {
                out.push(match self.write_object(index, sub, data, now) {
                    Ok(()) => sdo::download_response(node, index, sub),
                    Err(code) => sdo::server_abort(node, index, sub, code),
                });
            }
            SdoRequest::Upload { index, sub } => {
                out.push(match self.read_object(index, sub) {
                    Ok(d) => sdo::upload_response(node, index, sub, d),
                    Err(code) => sdo::server_abort(node, index, sub, code),
                });
            }
            SdoRequest::Abort { .. } => {}
            SdoRequest::Unsupported { index, sub, .. } => {
                out.push(sdo::server_abort(
                    node,
                    index,
                    sub,
                    SdoAbortCode::UNSUPPORTED_ACCESS,
                ));
            }
        }
    }

    /// Reads an object as an SDO upload would.
    pub fn read_object(&self, index: u16, sub: u8) -> Result<SdoData, SdoAbortCode> {
        let sub0 = |d: SdoData| {
            if sub == 0 {
                Ok(d)
            } else {
                Err(SdoAbortCode::NO_SUBINDEX)
            }
        };
        match index {
            od::DEVICE_TYPE => sub0(SdoData::from_slice(&self.device_type.to_le_bytes())),
            od::ERROR_REGISTER => sub0(SdoData::from_slice(&[self.error_register])),
            od::PRODUCER_HEARTBEAT => sub0(SdoData::from_slice(&self.producer_hb_ms.to_le_bytes())),
            od::TPDO1_COMM => match sub {
                0 => Ok(SdoData::from_slice(&[2])),
                1 => Ok(SdoData::from_slice(&self.tpdo_cob.to_le_bytes())),
                2 => Ok(SdoData::from_slice(&[self.transmission])),
                _ => Err(SdoAbortCode::NO_SUBINDEX),
            },
            od::TPDO1_MAPPING => match sub {
                0 => Ok(SdoData::from_slice(&[self.mapping_len])),
                1..=8 if sub <= self.mapping_len => Ok(SdoData::from_slice(
                    &self.mapping[usize::from(sub - 1)].to_le_bytes(),
                )),
                _ => Err(SdoAbortCode::NO_SUBINDEX),
            },
            _ => Err(SdoAbortCode::NO_OBJECT),
        }
    }

    fn write_object(
        &mut self,
        index: u16,
        sub: u8,
        d: SdoData,
        now: MonoTime,
    ) -> Result<(), SdoAbortCode> {
        let need = |len: u8| {
            if d.len() == len {
                Ok(())
            } else {
                Err(SdoAbortCode::TYPE_MISMATCH)
            }
        };
        match (index, sub) {
            (od::DEVICE_TYPE | od::ERROR_REGISTER, 0) | (od::TPDO1_MAPPING, _) => {
                Err(SdoAbortCode::READ_ONLY)
            }
            (od::PRODUCER_HEARTBEAT, 0) => {
                need(2)?;
                self.producer_hb_ms = d.as_u32() as u16;
                self.schedule_heartbeat(now);
                Ok(())
            }
            (od::TPDO1_COMM, 1) => {
                need(4)?;
                let v = d.as_u32();
                let valid_now = self.tpdo_cob & od::PDO_COB_INVALID == 0;
                let valid_new = v & od::PDO_COB_INVALID == 0;
                let id_ok = v & 0x7FF == u32::from(cob::tpdo1(self.node)) && v & 0x6000_0000 == 0;
                if !id_ok || (valid_now && valid_new && v != self.tpdo_cob) {
                    return Err(SdoAbortCode::INVALID_VALUE);
                }
                self.tpdo_cob = v;
                self.sync_counter = 0;
                Ok(())
            }
            (od::TPDO1_COMM, 2) => {
                need(1)?;
                self.transmission = d.as_u32() as u8;
                Ok(())
            }
            (od::TPDO1_COMM, 0) => Err(SdoAbortCode::READ_ONLY),
            (od::DEVICE_TYPE | od::ERROR_REGISTER | od::PRODUCER_HEARTBEAT | od::TPDO1_COMM, _) => {
                Err(SdoAbortCode::NO_SUBINDEX)
            }
            _ => Err(SdoAbortCode::NO_OBJECT),
        }
    }
}
