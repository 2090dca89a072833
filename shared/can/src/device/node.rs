//! What every virtual CANopen device does the same way, whatever it is:
//! NMT, boot-up and heartbeat, the SDO server on its dictionary, PDOs on
//! SYNC as their communication and mapping objects say, EMCY, and the
//! fault injection the tests and `mbfc drive-sim` use. The device's own
//! behaviour (a CiA 402 drive, a sensor) is its [`Application`].

use super::Outbox;
use super::comm::{CommObjects, PDOS, pdo_of};
use super::dictionary::Dictionary;
use crate::canopen::sdo::{
    self, ObjectAccess, SdoAbortCode, SdoBuffer, SdoData, SdoServer, ServedTransfer,
};
use crate::canopen::{
    CobKind, Emergency, Identity, NmtCommand, NmtState, NodeId, classify, cob, heartbeat_frame,
};
use crate::frame::{BusError, CanFrame};
use crate::od;
use crate::time::MonoTime;

/// Requests kept in the SDO log (oldest dropped first).
pub const SDO_LOG_CAPACITY: usize = 128;

/// TPDOs held back at most by a delay injection.
pub(super) const DELAY_SLOTS: usize = 16;

/// One SDO request the device served (for tests asserting start-up order).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SdoRecord {
    /// Download (write) or upload (read).
    pub write: bool,
    /// The object's index.
    pub index: u16,
    /// The object's sub-index.
    pub sub: u8,
    /// Data written, or data returned by a read.
    pub data: SdoData,
    /// The abort code if the request was refused.
    pub abort: Option<SdoAbortCode>,
}

/// The device's own objects and behaviour (see the [module docs](self)).
pub trait Application {
    /// Its dictionary: communication objects, profile and manufacturer's.
    fn dictionary(&self) -> Dictionary;

    /// The defaults of its PDOs after power-on or reset communication.
    fn pdo_defaults(&self, comm: &mut CommObjects);

    /// Reads one of its objects (0x2000 and up; the dictionary checked it
    /// exists and is readable).
    fn read(&self, core: &NodeCore, index: u16, sub: u8) -> Result<SdoBuffer, SdoAbortCode>;

    /// Writes one of its objects, by SDO or RPDO (the dictionary checked
    /// access and size).
    fn write(
        &mut self,
        core: &mut NodeCore,
        index: u16,
        sub: u8,
        data: &SdoBuffer,
        out: &mut Outbox,
    ) -> Result<(), SdoAbortCode>;

    /// Power-on, before the boot-up message.
    fn power_on(&mut self) {}

    /// NMT reset node: the application back to its power-on state.
    fn reset(&mut self) {}

    /// A SYNC, after the RPDOs latched for it were applied and before the
    /// synchronous TPDOs are sampled.
    fn on_sync(&mut self, _core: &mut NodeCore, _now: MonoTime, _out: &mut Outbox) {}

    /// Time passes (called as often as the host can).
    fn poll(&mut self, _core: &mut NodeCore, _now: MonoTime, _out: &mut Outbox) {}
}

/// What names a device: 0x1000, 0x1018 and the strings 0x1008..0x100A.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DeviceInfo {
    /// Device type (object 0x1000).
    pub device_type: u32,
    /// The identity object 0x1018.
    pub identity: Identity,
    /// Manufacturer device name (0x1008).
    pub name: &'static str,
    /// Manufacturer hardware version (0x1009).
    pub hardware_version: &'static str,
    /// Manufacturer software version (0x100A).
    pub software_version: &'static str,
}

/// The software version every virtual device reports (0x100A).
pub const SOFTWARE_VERSION: &str = concat!("mbfc ", env!("CARGO_PKG_VERSION"));
/// The hardware version every virtual device reports (0x1009).
pub const HARDWARE_VERSION: &str = "virtual (mbfc drive-sim)";

/// The last transmission of a TPDO (event-driven change detection,
/// inhibit time, event timer).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) struct TpdoSent {
    pub frame: CanFrame,
    pub at: MonoTime,
}

/// The state every device keeps: NMT, communication objects, PDO
/// bookkeeping, fault injection.
#[derive(Clone, Debug)]
pub struct NodeCore {
    pub(super) node: NodeId,
    pub(super) info: DeviceInfo,
    pub(super) nmt: Option<NmtState>,
    pub(super) error_register: u8,
    pub(super) comm: CommObjects,
    pub(super) label: SdoBuffer,
    pub(super) rpdo_latch: [Option<[u8; 8]>; PDOS],
    pub(super) tpdo_sync_count: [u8; PDOS],
    /// A TPDO with a SYNC start value waits for it (0x1800 sub 6).
    pub(super) tpdo_started: [bool; PDOS],
    pub(super) tpdo_last: [Option<TpdoSent>; PDOS],
    /// TPDOs of type 252, sampled at the last SYNC, sent on RTR.
    pub(super) tpdo_sampled: [Option<CanFrame>; PDOS],
    pub(super) next_heartbeat: Option<MonoTime>,
    pub(super) heartbeat_enabled: bool,
    /// Node guarding: the toggle bit of the next answer.
    pub(super) guard_toggle: bool,
    /// A SYNC of the wrong length was reported (EMCY 0x8240) and no good
    /// one came since.
    pub(super) sync_length_reported: bool,
    pub(super) sync_count: u64,
    pub(super) tpdos_sent: u64,
    /// Synchronous TPDOs that would have left after the synchronous
    /// window (0x1007) closed.
    pub(super) window_discarded: u64,
    pub(super) drop_tpdo_syncs: u32,
    pub(super) tpdo_delay_ns: u64,
    /// SYNCs the delay still applies to (`None`: until it is set to 0).
    pub(super) delay_syncs: Option<u32>,
    pub(super) delayed: [Option<(MonoTime, CanFrame)>; DELAY_SLOTS],
    pub(super) sdo: SdoServer,
    /// Fault injection: the SDO server does not answer.
    pub(super) sdo_silent: bool,
    log: [Option<SdoRecord>; SDO_LOG_CAPACITY],
    log_next: usize,
    log_len: usize,
}

impl NodeCore {
    /// The node id.
    pub fn node(&self) -> NodeId {
        self.node
    }

    /// NMT state (`None` before power-on).
    pub fn nmt_state(&self) -> Option<NmtState> {
        self.nmt
    }

    /// True in NMT operational.
    pub fn operational(&self) -> bool {
        self.nmt == Some(NmtState::Operational)
    }

    /// The error register (0x1001).
    pub fn error_register(&self) -> u8 {
        self.error_register
    }

    /// The communication cycle period (0x1006, µs; 0: not used).
    pub fn cycle_period_us(&self) -> u32 {
        self.comm.cycle_period_us
    }

    /// Sets error-register bits (generic error and the class of `code`) and
    /// sends the EMCY, as a device does when an error occurs. CiA 301: EMCY
    /// only in pre-operational and operational.
    pub fn emergency(&mut self, code: u16, out: &mut Outbox) {
        self.error_register |= 0x01 | error_register_class(code);
        self.send_emcy(code, out);
    }

    /// The errors are gone: error register cleared, EMCY "error reset".
    pub fn clear_errors(&mut self, out: &mut Outbox) {
        self.error_register = 0;
        self.send_emcy(0x0000, out);
    }

    pub(super) fn send_emcy(&mut self, code: u16, out: &mut Outbox) {
        if matches!(
            self.nmt,
            Some(NmtState::PreOperational | NmtState::Operational)
        ) {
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
    }

    fn schedule_heartbeat(&mut self, now: MonoTime) {
        self.next_heartbeat = (self.comm.producer_hb_ms > 0)
            .then(|| now.add_millis(u64::from(self.comm.producer_hb_ms)));
    }

    fn log(&mut self, rec: SdoRecord) {
        self.log[self.log_next] = Some(rec);
        self.log_next = (self.log_next + 1) % SDO_LOG_CAPACITY;
        self.log_len = (self.log_len + 1).min(SDO_LOG_CAPACITY);
    }
}

/// A virtual CANopen device: the common [`NodeCore`] around its
/// [`Application`]. It never reads a clock (every entry point takes the
/// current [`MonoTime`]) and never touches a socket (frames to send are
/// appended to an [`Outbox`]). The per-SYNC path
/// ([`on_frame`](Self::on_frame) for SYNC/RPDO frames and
/// [`poll`](Self::poll)) does not allocate.
#[derive(Clone, Debug)]
pub struct Node<A> {
    pub(super) core: NodeCore,
    pub(super) app: A,
    pub(super) dict: Dictionary,
}

impl<A: Application> Node<A> {
    /// A powered-off device with `app`'s dictionary and defaults.
    pub(super) fn with_app(node: NodeId, info: DeviceInfo, app: A) -> Node<A> {
        let mut comm = CommObjects::new(node);
        app.pdo_defaults(&mut comm);
        Node {
            core: NodeCore {
                node,
                info,
                nmt: None,
                error_register: 0,
                comm,
                label: SdoBuffer::new(),
                rpdo_latch: [None; PDOS],
                tpdo_sync_count: [0; PDOS],
                tpdo_started: [false; PDOS],
                tpdo_last: [None; PDOS],
                tpdo_sampled: [None; PDOS],
                next_heartbeat: None,
                heartbeat_enabled: true,
                guard_toggle: false,
                sync_length_reported: false,
                sync_count: 0,
                tpdos_sent: 0,
                window_discarded: 0,
                drop_tpdo_syncs: 0,
                tpdo_delay_ns: 0,
                delay_syncs: None,
                delayed: [None; DELAY_SLOTS],
                sdo: SdoServer::new(node),
                sdo_silent: false,
                log: [None; SDO_LOG_CAPACITY],
                log_next: 0,
                log_len: 0,
            },
            dict: app.dictionary(),
            app,
        }
    }

    /// What it reports as device type, identity and names.
    pub fn info(&self) -> &DeviceInfo {
        &self.core.info
    }

    /// Synchronous TPDOs discarded because they would have left after the
    /// synchronous window (0x1007).
    pub fn window_discarded(&self) -> u64 {
        self.core.window_discarded
    }

    /// The node id.
    pub fn node(&self) -> NodeId {
        self.core.node
    }

    /// NMT state (`None` before power-on).
    pub fn nmt_state(&self) -> Option<NmtState> {
        self.core.nmt
    }

    /// SYNCs received.
    pub fn sync_count(&self) -> u64 {
        self.core.sync_count
    }

    /// TPDOs sent (or queued with a delay).
    pub fn tpdos_sent(&self) -> u64 {
        self.core.tpdos_sent
    }

    /// The description of its object dictionary.
    pub fn dictionary(&self) -> &Dictionary {
        &self.dict
    }

    /// The SDO requests served, oldest first (at most [`SDO_LOG_CAPACITY`]).
    pub fn sdo_log(&self) -> impl Iterator<Item = SdoRecord> + '_ {
        let c = &self.core;
        let start = (c.log_next + SDO_LOG_CAPACITY - c.log_len) % SDO_LOG_CAPACITY;
        (0..c.log_len).filter_map(move |i| c.log[(start + i) % SDO_LOG_CAPACITY])
    }

    // ---- power and NMT --------------------------------------------------

    /// Power-on: initialisation, boot-up message, NMT pre-operational.
    pub fn power_on(&mut self, now: MonoTime, out: &mut Outbox) {
        self.app.power_on();
        self.boot(now, out);
    }

    /// Resets the whole node, as NMT reset node or a power glitch does:
    /// every object back to its default, then boot-up.
    pub fn reboot(&mut self, now: MonoTime, out: &mut Outbox) {
        self.reset_communication();
        self.core.error_register = 0;
        self.core.label.clear();
        self.app.reset();
        self.boot(now, out);
    }

    fn reset_communication(&mut self) {
        let mut comm = CommObjects::new(self.core.node);
        self.app.pdo_defaults(&mut comm);
        self.core.comm = comm;
    }

    fn boot(&mut self, now: MonoTime, out: &mut Outbox) {
        let c = &mut self.core;
        out.push(heartbeat_frame(c.node, NmtState::BootUp));
        c.nmt = Some(NmtState::PreOperational);
        c.sdo.reset();
        c.guard_toggle = false;
        c.schedule_heartbeat(now);
        self.reset_pdo_runtime();
    }

    fn on_nmt(&mut self, frame: &CanFrame, now: MonoTime, out: &mut Outbox) {
        let Some((cmd, target)) = NmtCommand::decode(frame) else {
            return;
        };
        if !NmtCommand::addresses(target, self.core.node) {
            return;
        }
        match cmd {
            NmtCommand::Start => {
                self.core.nmt = Some(NmtState::Operational);
                self.send_event_tpdos(now, out);
            }
            NmtCommand::Stop => self.core.nmt = Some(NmtState::Stopped),
            NmtCommand::EnterPreOperational => self.core.nmt = Some(NmtState::PreOperational),
            NmtCommand::ResetCommunication => {
                self.reset_communication();
                self.boot(now, out);
            }
            NmtCommand::ResetNode => self.reboot(now, out),
        }
    }

    // ---- frames and time ------------------------------------------------

    /// Handles one received frame.
    pub fn on_frame(&mut self, frame: &CanFrame, now: MonoTime, out: &mut Outbox) {
        if self.core.nmt.is_none() || frame.is_extended() || frame.is_error() {
            return; // powered off, or not CANopen's
        }
        if frame.is_remote() {
            self.on_remote(frame.id() as u16, now, out);
            return;
        }
        let Some(id) = frame.std_id() else {
            return;
        };
        if id == self.core.comm.sync_id() {
            self.on_sync(frame, now, out);
            return;
        }
        match classify(id) {
            CobKind::Nmt => self.on_nmt(frame, now, out),
            CobKind::SdoRx(n) if n == self.core.node => self.on_sdo(frame, now, out),
            _ => self.on_pdo(frame, out),
        }
        // What the frame changed may be an event for a TPDO.
        self.send_event_tpdos(now, out);
    }

    /// A remote frame: node guarding, or a TPDO asked for.
    fn on_remote(&mut self, id: u16, now: MonoTime, out: &mut Outbox) {
        let c = &mut self.core;
        if id == cob::heartbeat(c.node) {
            // Node guarding (CiA 301 §7.2.8.3.1): the state, bit 7 toggling.
            let state = c.nmt.map_or(0, |s| s as u8) | (u8::from(c.guard_toggle) << 7);
            c.guard_toggle = !c.guard_toggle;
            out.push(CanFrame::from_array(id, 1, [state, 0, 0, 0, 0, 0, 0, 0]));
            return;
        }
        self.on_tpdo_request(id, now, out);
    }

    /// Heartbeats and delayed TPDOs due at `now`, and the application's time.
    pub fn poll(&mut self, now: MonoTime, out: &mut Outbox) {
        self.app.poll(&mut self.core, now, out);
        let c = &mut self.core;
        if let (Some(t), Some(state)) = (c.next_heartbeat, c.nmt)
            && now >= t
        {
            if c.heartbeat_enabled {
                out.push(heartbeat_frame(c.node, state));
            }
            let period = u64::from(c.comm.producer_hb_ms) * 1_000_000;
            let mut next = t.add_nanos(period);
            if next <= now {
                next = now.add_nanos(period); // do not burst after a stall
            }
            c.next_heartbeat = Some(next);
        }
        for slot in c.delayed.iter_mut() {
            if let Some((at, f)) = *slot
                && now >= at
            {
                out.push(f);
                *slot = None;
            }
        }
        self.send_event_tpdos(now, out);
    }

    // ---- object dictionary ----------------------------------------------

    /// Reads an object as an SDO upload would.
    pub fn read_object(&self, index: u16, sub: u8) -> Result<SdoBuffer, SdoAbortCode> {
        self.dict.check_read(index, sub)?;
        let c = &self.core;
        match (index, sub) {
            (od::DEVICE_TYPE, 0) => Ok(u32_value(c.info.device_type)),
            (od::ERROR_REGISTER, 0) => Ok(SdoData::from_slice(&[c.error_register]).into()),
            (od::DEVICE_NAME, 0) => Ok(string_value(c.info.name)),
            (od::HARDWARE_VERSION, 0) => Ok(string_value(c.info.hardware_version)),
            (od::SOFTWARE_VERSION, 0) => Ok(string_value(c.info.software_version)),
            (od::IDENTITY, _) => {
                let id = c.info.identity;
                match sub {
                    0 => Ok(SdoData::from_slice(&[self.dict.highest_sub(index)]).into()),
                    1 => Ok(u32_value(id.vendor_id)),
                    2 => Ok(u32_value(id.product_code)),
                    3 => Ok(u32_value(id.revision)),
                    4 => Ok(u32_value(id.serial)),
                    _ => Err(SdoAbortCode::NO_SUBINDEX),
                }
            }
            (od::NODE_LABEL, 0) => Ok(c.label),
            (0x1000..=0x1FFF, _) => c.comm.read(&self.dict, index, sub),
            _ => self.app.read(c, index, sub),
        }
    }

    /// Writes an object as an SDO download would (also the RPDO path).
    pub(super) fn write_object(
        &mut self,
        index: u16,
        sub: u8,
        d: &SdoBuffer,
        out: &mut Outbox,
    ) -> Result<(), SdoAbortCode> {
        self.dict.check_write(index, sub, Some(d.len()))?;
        if index == od::NODE_LABEL {
            if d.len() > od::NODE_LABEL_MAX {
                return Err(SdoAbortCode::TOO_LONG);
            }
            self.core.label = *d;
            return Ok(());
        }
        if !(0x1000..=0x1FFF).contains(&index) {
            return self.app.write(&mut self.core, index, sub, d, out);
        }
        let c = &mut self.core;
        c.comm.write(c.node, &self.dict, index, sub, d)?;
        if matches!(index, 0x1400..=0x1403 | 0x1800..=0x1803) && sub == 1 {
            let (rx, i) = pdo_of(index);
            self.reset_pdo(rx, i);
        }
        Ok(())
    }

    fn on_sdo(&mut self, frame: &CanFrame, now: MonoTime, out: &mut Outbox) {
        if self.core.sdo_silent
            || !matches!(
                self.core.nmt,
                Some(NmtState::PreOperational | NmtState::Operational)
            )
        {
            return;
        }
        let Some((_, req)) = sdo::decode_request(frame) else {
            return;
        };
        // The server is moved out for the call, so the objects can be
        // reached mutably beside it.
        let mut server = self.core.sdo;
        let (reply, served) = server.on_request(req, &mut Objects { node: self, out });
        self.core.sdo = server;
        if let Some(f) = reply {
            out.push(f);
        }
        if let Some(t) = served {
            if t.write && t.index == od::PRODUCER_HEARTBEAT && t.abort.is_none() {
                self.core.schedule_heartbeat(now);
            }
            self.core.log(record(t));
        }
    }

    // ---- fault injection ------------------------------------------------

    /// Drops all TPDOs of the next `syncs` SYNCs.
    pub fn inject_drop_tpdos(&mut self, syncs: u32) {
        self.core.drop_tpdo_syncs = syncs;
    }

    /// Holds every TPDO for `delay_ns` after its SYNC (0 = send at once);
    /// [`poll`](Self::poll) releases them.
    pub fn set_tpdo_delay(&mut self, delay_ns: u64) {
        self.core.tpdo_delay_ns = delay_ns;
        self.core.delay_syncs = None;
    }

    /// Holds the TPDOs of the next `syncs` SYNCs for `delay_ns` after their
    /// SYNC; [`poll`](Self::poll) releases them.
    pub fn inject_tpdo_delay(&mut self, delay_ns: u64, syncs: u32) {
        self.core.tpdo_delay_ns = if syncs > 0 { delay_ns } else { 0 };
        self.core.delay_syncs = Some(syncs);
    }

    /// Fault injection: the SDO server stops (`true`) or resumes answering.
    pub fn set_sdo_silent(&mut self, silent: bool) {
        self.core.sdo_silent = silent;
    }

    /// Stops (`false`) or resumes heartbeat production.
    pub fn set_heartbeat_enabled(&mut self, on: bool) {
        self.core.heartbeat_enabled = on;
    }

    /// Emits the error frame of `e` (e.g. bus-off) onto the emulated bus.
    pub fn inject_bus_error(&mut self, e: BusError, out: &mut Outbox) {
        out.push(e.to_frame());
    }
}

/// The device's objects as its SDO server reaches them.
struct Objects<'a, A> {
    node: &'a mut Node<A>,
    out: &'a mut Outbox,
}

impl<A: Application> ObjectAccess for Objects<'_, A> {
    fn read(&mut self, index: u16, sub: u8) -> Result<SdoBuffer, SdoAbortCode> {
        self.node.read_object(index, sub)
    }

    fn check_write(&mut self, index: u16, sub: u8, size: Option<u32>) -> Result<(), SdoAbortCode> {
        let len = size.map(|n| n as usize);
        self.node.dict.check_write(index, sub, len)?;
        if index == od::NODE_LABEL && len.is_some_and(|n| n > od::NODE_LABEL_MAX) {
            return Err(SdoAbortCode::TOO_LONG);
        }
        Ok(())
    }

    fn write(&mut self, index: u16, sub: u8, data: &SdoBuffer) -> Result<(), SdoAbortCode> {
        self.node.write_object(index, sub, data, self.out)
    }
}

fn u32_value(v: u32) -> SdoBuffer {
    SdoData::from_slice(&v.to_le_bytes()).into()
}

fn string_value(s: &str) -> SdoBuffer {
    SdoBuffer::from_slice(s.as_bytes()).unwrap_or_default()
}

fn record(t: ServedTransfer) -> SdoRecord {
    SdoRecord {
        write: t.write,
        index: t.index,
        sub: t.sub,
        data: t.data,
        abort: t.abort,
    }
}

/// Error-register class bit for an EMCY code (CiA 301 object 0x1001).
fn error_register_class(code: u16) -> u8 {
    match code >> 12 {
        0x2 => 0x02, // current
        0x3 => 0x04, // voltage
        0x4 => 0x08, // temperature
        0x8 => 0x10, // communication
        _ => 0x80,   // manufacturer specific
    }
}
