//! A virtual CiA 402 drive node for simulators and tests.
//!
//! [`VirtualDrive`] is the drive side of one CANopen node: it answers
//! expedited SDOs on a small object dictionary, obeys NMT, produces
//! heartbeats, runs the drive-side CiA 402 state machine and exchanges PDOs
//! on SYNC exactly as configured through its mapping objects (so a wrong
//! start-up sequence in the master shows up as wrong PDOs, as it would on
//! a real drive). It never reads a clock: every entry point takes the
//! current [`MonoTime`], and it never touches a socket: frames to send are
//! appended to an [`Outbox`] the caller drains onto its bus.
//!
//! The per-SYNC path ([`VirtualDrive::on_frame`] for SYNC/RPDO frames and
//! [`VirtualDrive::poll`]) does not allocate.

use crate::canopen::sdo::{self, SdoAbortCode, SdoData, SdoRequest};
use crate::canopen::{
    CobKind, Emergency, NmtCommand, NmtState, NodeId, classify, cob, heartbeat_frame,
};
use crate::cia402::{DriveState, DriveStateMachine, QuickStopOption, Transition};
use crate::frame::{BusError, CanFrame};
use crate::od;
use crate::time::MonoTime;
use crate::units::{AxisScaling, UnitsError};

/// Frames a drive queued for transmission (fixed capacity, no allocation).
#[derive(Clone, Debug)]
pub struct Outbox {
    frames: [CanFrame; Outbox::CAPACITY],
    len: usize,
    dropped: u32,
}

impl Default for Outbox {
    fn default() -> Self {
        Outbox::new()
    }
}

impl Outbox {
    /// Frames held at most; further pushes are counted in [`dropped`](Self::dropped).
    pub const CAPACITY: usize = 32;

    /// An empty outbox.
    pub const fn new() -> Outbox {
        Outbox {
            frames: [CanFrame::from_array(0, 0, [0; 8]); Outbox::CAPACITY],
            len: 0,
            dropped: 0,
        }
    }

    /// Queues a frame.
    pub fn push(&mut self, f: CanFrame) {
        if self.len < Self::CAPACITY {
            self.frames[self.len] = f;
            self.len += 1;
        } else {
            self.dropped = self.dropped.saturating_add(1);
        }
    }

    /// The queued frames, oldest first.
    pub fn as_slice(&self) -> &[CanFrame] {
        &self.frames[..self.len]
    }

    /// Number of queued frames.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True if nothing is queued.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Empties the outbox.
    pub fn clear(&mut self) {
        self.len = 0;
    }

    /// Frames lost to a full outbox.
    pub fn dropped(&self) -> u32 {
        self.dropped
    }
}

/// Joint-side feedback the simulator supplies (SI units).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DriveFeedback {
    /// Joint angle (rad).
    pub position_rad: f64,
    /// Joint velocity (rad/s).
    pub velocity_rad_s: f64,
    /// Joint torque actually applied (N·m).
    pub torque_nm: f64,
}

/// Parameters of a virtual drive.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VirtualDriveConfig {
    pub node: NodeId,
    pub scaling: AxisScaling,
    pub quick_stop: QuickStopOption,
    /// SYNCs spent in Fault reaction active.
    pub fault_reaction_syncs: u16,
    /// SYNCs a quick stop takes to come to rest.
    pub quick_stop_syncs: u16,
    /// No SYNC for this long while torque is on: fault (EMCY 0x8700) and
    /// torque off, as a drive whose master died. 0: off.
    pub sync_watchdog_ms: u32,
}

impl VirtualDriveConfig {
    /// Defaults: quick stop to Switch on disabled after 10 SYNCs, fault
    /// reaction over 1 SYNC, no SYNC watchdog.
    pub fn new(node: NodeId, scaling: AxisScaling) -> VirtualDriveConfig {
        VirtualDriveConfig {
            node,
            scaling,
            quick_stop: QuickStopOption::ToSwitchOnDisabled,
            fault_reaction_syncs: 1,
            quick_stop_syncs: 10,
            sync_watchdog_ms: 0,
        }
    }
}

/// One SDO request the drive served (for tests asserting start-up order).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SdoRecord {
    /// Download (write) or upload (read).
    pub write: bool,
    pub index: u16,
    pub sub: u8,
    /// Data written, or data returned by a read.
    pub data: SdoData,
    /// The abort code if the request was refused.
    pub abort: Option<SdoAbortCode>,
}

/// Requests kept in the SDO log (oldest dropped first).
pub const SDO_LOG_CAPACITY: usize = 128;

const MAX_MAP: usize = 8;
const PDOS: usize = 4;
const DELAY_SLOTS: usize = 16;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct PdoComm {
    cob_id: u32,
    transmission: u8,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct PdoMap {
    count: u8,
    entries: [u32; MAX_MAP],
}

impl PdoMap {
    const EMPTY: PdoMap = PdoMap {
        count: 0,
        entries: [0; MAX_MAP],
    };

    fn one(entry: u32) -> PdoMap {
        let mut m = PdoMap::EMPTY;
        m.entries[0] = entry;
        m.count = 1;
        m
    }

    fn bytes(&self) -> usize {
        self.entries[..usize::from(self.count)]
            .iter()
            .map(|e| usize::from(od::unmap(*e).2 / 8))
            .sum()
    }
}

/// Communication objects (reset by NMT reset communication).
#[derive(Clone, Copy, Debug)]
struct CommObjects {
    cycle_period_us: u32,
    producer_hb_ms: u16,
    consumer_hb: u32,
    rpdo_comm: [PdoComm; PDOS],
    rpdo_map: [PdoMap; PDOS],
    tpdo_comm: [PdoComm; PDOS],
    tpdo_map: [PdoMap; PDOS],
}

impl CommObjects {
    /// CiA 301 predefined connection set; PDO1 valid with the CiA 402
    /// default mapping (controlword / statusword), event-driven; PDO2..4
    /// invalid and empty.
    fn defaults(node: NodeId) -> CommObjects {
        let n = u32::from(node.get());
        let mut rpdo_comm = [PdoComm {
            cob_id: 0,
            transmission: 0xFF,
        }; PDOS];
        let mut tpdo_comm = rpdo_comm;
        for i in 0..PDOS {
            let invalid = if i == 0 { 0 } else { od::PDO_COB_INVALID };
            rpdo_comm[i].cob_id = (u32::from(cob::RPDO[i]) + n) | invalid;
            tpdo_comm[i].cob_id = (u32::from(cob::TPDO[i]) + n) | invalid;
        }
        let mut rpdo_map = [PdoMap::EMPTY; PDOS];
        let mut tpdo_map = [PdoMap::EMPTY; PDOS];
        rpdo_map[0] = PdoMap::one(od::mapping(od::CONTROLWORD, 0, 16));
        tpdo_map[0] = PdoMap::one(od::mapping(od::STATUSWORD, 0, 16));
        CommObjects {
            cycle_period_us: 0,
            producer_hb_ms: 0,
            consumer_hb: 0,
            rpdo_comm,
            rpdo_map,
            tpdo_comm,
            tpdo_map,
        }
    }
}

/// Application objects (reset by NMT reset node).
#[derive(Clone, Copy, Debug)]
struct AppObjects {
    mode: i8,
    target_torque: i16,
    max_torque: u16,
    rated_torque_mnm: u32,
    quick_stop_option: i16,
}

/// EMCY error code of the SYNC watchdog (CiA 301: sync controller error).
pub const EMCY_SYNC_LOST: u16 = 0x8700;

/// The most one poll may add to the SYNC watchdog (see `poll`).
const MAX_COUNTED_POLL_GAP_NS: u64 = 2_000_000;

/// A simulated CiA 402 drive node. See the [module docs](self).
#[derive(Clone, Debug)]
pub struct VirtualDrive {
    cfg: VirtualDriveConfig,
    nmt: Option<NmtState>,
    sm: DriveStateMachine,
    comm: CommObjects,
    app: AppObjects,
    error_register: u8,
    position: i32,
    velocity: i32,
    torque_actual: i16,
    rpdo_latch: [Option<[u8; 8]>; PDOS],
    tpdo_sync_count: [u8; PDOS],
    next_heartbeat: Option<MonoTime>,
    heartbeat_enabled: bool,
    drop_tpdo_syncs: u32,
    tpdo_delay_ns: u64,
    delayed: [Option<(MonoTime, CanFrame)>; DELAY_SLOTS],
    sync_count: u64,
    /// The SYNC watchdog that stops the drive when its master dies: time
    /// awake since the last SYNC, counted only while a master is known.
    sync_seen: bool,
    silent_ns: u64,
    last_poll: Option<MonoTime>,
    sync_lost: bool,
    /// Fault injection: the SDO server does not answer.
    sdo_silent: bool,
    log: [Option<SdoRecord>; SDO_LOG_CAPACITY],
    log_next: usize,
    log_len: usize,
    last_transition: Option<Transition>,
}

impl VirtualDrive {
    /// A powered-off drive; call [`power_on`](Self::power_on).
    pub fn new(cfg: VirtualDriveConfig) -> Result<VirtualDrive, UnitsError> {
        cfg.scaling.validate()?;
        let mut sm = DriveStateMachine::new(cfg.quick_stop);
        sm.set_timing(cfg.fault_reaction_syncs, cfg.quick_stop_syncs);
        Ok(VirtualDrive {
            cfg,
            nmt: None,
            sm,
            comm: CommObjects::defaults(cfg.node),
            app: Self::app_defaults(&cfg),
            error_register: 0,
            position: 0,
            velocity: 0,
            torque_actual: 0,
            rpdo_latch: [None; PDOS],
            tpdo_sync_count: [0; PDOS],
            next_heartbeat: None,
            heartbeat_enabled: true,
            drop_tpdo_syncs: 0,
            tpdo_delay_ns: 0,
            delayed: [None; DELAY_SLOTS],
            sync_count: 0,
            sync_seen: false,
            silent_ns: 0,
            last_poll: None,
            sync_lost: false,
            sdo_silent: false,
            log: [None; SDO_LOG_CAPACITY],
            log_next: 0,
            log_len: 0,
            last_transition: None,
        })
    }

    fn app_defaults(cfg: &VirtualDriveConfig) -> AppObjects {
        AppObjects {
            mode: 0,
            target_torque: 0,
            max_torque: cfg.scaling.max_torque_permille,
            rated_torque_mnm: cfg.scaling.rated_torque_mnm(),
            quick_stop_option: match cfg.quick_stop {
                QuickStopOption::ToSwitchOnDisabled => 2,
                QuickStopOption::StayInQuickStop => 6,
            },
        }
    }

    /// Power-on: initialisation (CiA 402 transitions 0, 1), boot-up message,
    /// NMT pre-operational.
    pub fn power_on(&mut self, now: MonoTime, out: &mut Outbox) {
        self.sm.init_complete();
        self.boot(now, out);
    }

    fn boot(&mut self, now: MonoTime, out: &mut Outbox) {
        out.push(heartbeat_frame(self.cfg.node, NmtState::BootUp));
        self.nmt = Some(NmtState::PreOperational);
        self.rpdo_latch = [None; PDOS];
        self.tpdo_sync_count = [0; PDOS];
        self.schedule_heartbeat(now);
    }

    fn schedule_heartbeat(&mut self, now: MonoTime) {
        self.next_heartbeat = (self.comm.producer_hb_ms > 0)
            .then(|| now.add_millis(u64::from(self.comm.producer_hb_ms)));
    }

    /// The node id.
    pub fn node(&self) -> NodeId {
        self.cfg.node
    }

    /// NMT state (`None` before power-on).
    pub fn nmt_state(&self) -> Option<NmtState> {
        self.nmt
    }

    /// CiA 402 state.
    pub fn state(&self) -> DriveState {
        self.sm.state()
    }

    /// Statusword as reported in TPDOs (0x6041).
    pub fn statusword(&self) -> u16 {
        let mut s = self.sm.statusword();
        if self.error_register != 0 && !self.sm.state().is_fault() {
            s |= crate::cia402::sw::WARNING;
        }
        s
    }

    /// Last controlword applied (0x6040).
    pub fn controlword(&self) -> u16 {
        self.sm.controlword()
    }

    /// The last CiA 402 transition taken.
    pub fn last_transition(&self) -> Option<Transition> {
        self.last_transition
    }

    /// Modes of operation (0x6060).
    pub fn mode(&self) -> i8 {
        self.app.mode
    }

    /// SYNCs received.
    pub fn sync_count(&self) -> u64 {
        self.sync_count
    }

    /// Target torque object (0x6071), ‰ of rated torque, whatever the state.
    pub fn target_torque_permille(&self) -> i16 {
        self.app.target_torque
    }

    /// The torque the power stage applies, at the joint (N·m): the target
    /// torque clamped to max torque (0x6072), and zero unless the drive is
    /// operational (NMT) in Operation enabled with mode CST.
    pub fn torque_command_nm(&self) -> f64 {
        if self.nmt != Some(NmtState::Operational)
            || !self.sm.torque_enabled()
            || self.app.mode != od::MODE_CST
        {
            return 0.0;
        }
        let lim = self.app.max_torque.min(i16::MAX as u16) as i16;
        let pm = self.app.target_torque.clamp(-lim, lim);
        self.cfg.scaling.permille_to_joint_torque(pm)
    }

    /// Sets the feedback sent in the next TPDOs.
    pub fn set_feedback(&mut self, fb: DriveFeedback) {
        let s = &self.cfg.scaling;
        self.position = s.joint_rad_to_counts(fb.position_rad);
        self.velocity = s.joint_rad_s_to_counts_per_s(fb.velocity_rad_s);
        self.torque_actual = s.joint_torque_to_permille(fb.torque_nm);
    }

    /// The SDO requests served, oldest first (at most [`SDO_LOG_CAPACITY`]).
    pub fn sdo_log(&self) -> impl Iterator<Item = SdoRecord> + '_ {
        let start = (self.log_next + SDO_LOG_CAPACITY - self.log_len) % SDO_LOG_CAPACITY;
        (0..self.log_len).filter_map(move |i| self.log[(start + i) % SDO_LOG_CAPACITY])
    }

    /// Forgets the SDO log.
    pub fn clear_sdo_log(&mut self) {
        self.log_len = 0;
        self.log_next = 0;
    }

    // ---- fault injection ------------------------------------------------

    /// Drops all TPDOs of the next `syncs` SYNCs.
    pub fn inject_drop_tpdos(&mut self, syncs: u32) {
        self.drop_tpdo_syncs = syncs;
    }

    /// Sends an EMCY with `code`; with `enter_fault` the drive also goes to
    /// Fault reaction active → Fault (transient cause: a fault reset clears
    /// it, and the drive then sends the "error reset" EMCY 0x0000).
    pub fn inject_emergency(&mut self, code: u16, enter_fault: bool, out: &mut Outbox) {
        self.error_register |= 0x01 | error_register_class(code);
        if enter_fault && let Some(t) = self.sm.raise_fault(false) {
            self.last_transition = Some(t);
        }
        self.send_emcy(code, out);
    }

    /// Fault injection: the SDO server stops (`true`) or resumes answering.
    pub fn set_sdo_silent(&mut self, silent: bool) {
        self.sdo_silent = silent;
    }

    /// Stops (`false`) or resumes heartbeat production.
    pub fn set_heartbeat_enabled(&mut self, on: bool) {
        self.heartbeat_enabled = on;
    }

    /// Emits the error frame of `e` (e.g. bus-off) onto the emulated bus.
    pub fn inject_bus_error(&mut self, e: BusError, out: &mut Outbox) {
        out.push(e.to_frame());
    }

    /// Holds every TPDO for `delay_ns` after its SYNC (0 = send at once);
    /// [`poll`](Self::poll) releases them.
    pub fn set_tpdo_delay(&mut self, delay_ns: u64) {
        self.tpdo_delay_ns = delay_ns;
    }

    fn send_emcy(&mut self, code: u16, out: &mut Outbox) {
        if matches!(
            self.nmt,
            Some(NmtState::PreOperational | NmtState::Operational)
        ) {
            out.push(
                Emergency {
                    node: self.cfg.node,
                    code,
                    register: self.error_register,
                    manufacturer: [0; 5],
                }
                .frame(),
            );
        }
    }

    // ---- time and frames ------------------------------------------------

    /// Whether the SYNC watchdog stopped the drive (its master went silent)
    /// and no SYNC has come since.
    pub fn sync_lost(&self) -> bool {
        self.sync_lost
    }

    /// Produces heartbeats, releases delayed TPDOs due at `now`, and stops
    /// the drive if its master's SYNC has stopped while torque is on.
    pub fn poll(&mut self, now: MonoTime, out: &mut Outbox) {
        let gap = self.last_poll.map_or(0, |p| now.nanos_since(p));
        self.last_poll = Some(now);
        let timeout_ns = u64::from(self.cfg.sync_watchdog_ms) * 1_000_000;
        if timeout_ns > 0 && self.sync_seen && self.sm.torque_enabled() {
            // A simulated drive shares the machine with its master: a stall
            // of its own process is not the master's silence, so only the
            // time it was running counts.
            self.silent_ns += gap.min(MAX_COUNTED_POLL_GAP_NS);
            if self.silent_ns > timeout_ns {
                // A dead servo must not leave torque on: fault, torque off.
                self.sync_lost = true;
                self.sync_seen = false;
                self.inject_emergency(EMCY_SYNC_LOST, true, out);
            }
        } else {
            self.silent_ns = 0;
        }
        if let (Some(t), Some(state)) = (self.next_heartbeat, self.nmt)
            && now >= t
        {
            if self.heartbeat_enabled {
                out.push(heartbeat_frame(self.cfg.node, state));
            }
            let period = u64::from(self.comm.producer_hb_ms) * 1_000_000;
            let mut next = t.add_nanos(period);
            if next <= now {
                next = now.add_nanos(period); // do not burst after a stall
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
            return; // powered off
        }
        match classify(id) {
            CobKind::Nmt => self.on_nmt(frame, now, out),
            CobKind::Sync => self.on_sync(now, out),
            CobKind::SdoRx(n) if n == self.cfg.node => self.on_sdo(frame, now, out),
            _ => self.on_pdo(frame, out),
        }
    }

    fn on_nmt(&mut self, frame: &CanFrame, now: MonoTime, out: &mut Outbox) {
        let Some((cmd, target)) = NmtCommand::decode(frame) else {
            return;
        };
        if !NmtCommand::addresses(target, self.cfg.node) {
            return;
        }
        match cmd {
            NmtCommand::Start => self.nmt = Some(NmtState::Operational),
            NmtCommand::Stop => self.nmt = Some(NmtState::Stopped),
            NmtCommand::EnterPreOperational => self.nmt = Some(NmtState::PreOperational),
            NmtCommand::ResetCommunication => {
                self.comm = CommObjects::defaults(self.cfg.node);
                self.boot(now, out);
            }
            NmtCommand::ResetNode => self.reboot(now, out),
        }
    }

    /// Resets the whole node, as NMT reset node or a power glitch does:
    /// every object back to its default, then boot-up.
    pub fn reboot(&mut self, now: MonoTime, out: &mut Outbox) {
        self.comm = CommObjects::defaults(self.cfg.node);
        self.app = Self::app_defaults(&self.cfg);
        self.error_register = 0;
        let mut sm = DriveStateMachine::new(self.cfg.quick_stop);
        sm.set_timing(self.cfg.fault_reaction_syncs, self.cfg.quick_stop_syncs);
        sm.init_complete();
        self.sm = sm;
        self.sync_seen = false;
        self.boot(now, out);
    }

    fn on_sync(&mut self, now: MonoTime, out: &mut Outbox) {
        self.sync_count += 1;
        self.sync_seen = true;
        self.silent_ns = 0;
        self.sync_lost = false;
        let operational = self.nmt == Some(NmtState::Operational);
        if operational {
            for i in 0..PDOS {
                if let Some(data) = self.rpdo_latch[i].take() {
                    self.apply_rpdo(i, &data, out);
                }
            }
        }
        if let Some(t) = self.sm.step() {
            self.last_transition = Some(t);
        }
        if !operational {
            return;
        }
        let drop = self.drop_tpdo_syncs > 0;
        if drop {
            self.drop_tpdo_syncs -= 1;
        }
        for i in 0..PDOS {
            let c = self.comm.tpdo_comm[i];
            if c.cob_id & od::PDO_COB_INVALID != 0 || !(1..=240).contains(&c.transmission) {
                continue;
            }
            self.tpdo_sync_count[i] = self.tpdo_sync_count[i].saturating_add(1);
            if self.tpdo_sync_count[i] < c.transmission {
                continue;
            }
            self.tpdo_sync_count[i] = 0;
            if drop {
                continue;
            }
            let f = self.build_tpdo(i);
            if self.tpdo_delay_ns == 0 {
                out.push(f);
            } else if let Some(slot) = self.delayed.iter_mut().find(|s| s.is_none()) {
                *slot = Some((now.add_nanos(self.tpdo_delay_ns), f));
            }
        }
    }

    fn build_tpdo(&self, i: usize) -> CanFrame {
        let map = &self.comm.tpdo_map[i];
        let mut data = [0u8; 8];
        let mut pos = 0usize;
        for e in &map.entries[..usize::from(map.count)] {
            let (index, _, bits) = od::unmap(*e);
            let n = usize::from(bits / 8);
            let v = self.mapped_value(index).to_le_bytes();
            if pos + n <= 8 {
                data[pos..pos + n].copy_from_slice(&v[..n]);
            }
            pos += n;
        }
        let id = (self.comm.tpdo_comm[i].cob_id & 0x7FF) as u16;
        CanFrame::from_array(id, pos.min(8) as u8, data)
    }

    /// Little-endian raw value of a mappable object (sign bits included).
    fn mapped_value(&self, index: u16) -> u32 {
        match index {
            od::STATUSWORD => u32::from(self.statusword()),
            od::CONTROLWORD => u32::from(self.sm.controlword()),
            od::MODES_DISPLAY | od::MODES_OF_OPERATION => self.app.mode as u8 as u32,
            od::POSITION_ACTUAL => self.position as u32,
            od::VELOCITY_ACTUAL => self.velocity as u32,
            od::TORQUE_ACTUAL => self.torque_actual as u16 as u32,
            od::TARGET_TORQUE => self.app.target_torque as u16 as u32,
            _ => 0,
        }
    }

    fn on_pdo(&mut self, frame: &CanFrame, out: &mut Outbox) {
        if self.nmt != Some(NmtState::Operational) {
            return;
        }
        let id = frame.id();
        for i in 0..PDOS {
            let c = self.comm.rpdo_comm[i];
            if c.cob_id & od::PDO_COB_INVALID != 0 || c.cob_id & 0x7FF != id {
                continue;
            }
            if usize::from(frame.len()) < self.comm.rpdo_map[i].bytes() {
                self.send_emcy(0x8210, out); // PDO not processed: length error
                return;
            }
            if c.transmission <= 240 {
                self.rpdo_latch[i] = Some(frame.data_array());
            } else {
                self.apply_rpdo(i, &frame.data_array(), out);
            }
            return;
        }
    }

    fn apply_rpdo(&mut self, i: usize, data: &[u8; 8], out: &mut Outbox) {
        let map = self.comm.rpdo_map[i];
        let mut pos = 0usize;
        for e in &map.entries[..usize::from(map.count)] {
            let (index, sub, bits) = od::unmap(*e);
            let n = usize::from(bits / 8);
            if pos + n > 8 {
                break;
            }
            let d = SdoData::from_slice(&data[pos..pos + n]);
            // Mapping was validated on write, so this cannot be refused.
            let _ = self.write_object(index, sub, d, out);
            pos += n;
        }
    }

    fn apply_controlword(&mut self, cw: u16, out: &mut Outbox) {
        let was_fault = self.sm.state() == DriveState::Fault;
        if let Some(t) = self.sm.on_controlword(cw) {
            self.last_transition = Some(t);
            if was_fault && t == Transition(15) {
                self.error_register = 0;
                self.send_emcy(0x0000, out);
            }
        }
    }

    // ---- SDO server -----------------------------------------------------

    fn on_sdo(&mut self, frame: &CanFrame, now: MonoTime, out: &mut Outbox) {
        if self.sdo_silent
            || !matches!(
                self.nmt,
                Some(NmtState::PreOperational | NmtState::Operational)
            )
        {
            return;
        }
        let Some((node, req)) = sdo::decode_request(frame) else {
            return;
        };
        let rec = match req {
            SdoRequest::Download { index, sub, data } => {
                let r = self.write_object(index, sub, data, out);
                if index == od::PRODUCER_HEARTBEAT && r.is_ok() {
                    self.schedule_heartbeat(now);
                }
                out.push(match r {
                    Ok(()) => sdo::download_response(node, index, sub),
                    Err(code) => sdo::server_abort(node, index, sub, code),
                });
                SdoRecord {
                    write: true,
                    index,
                    sub,
                    data,
                    abort: r.err(),
                }
            }
            SdoRequest::Upload { index, sub } => {
                let r = self.read_object(index, sub);
                out.push(match r {
                    Ok(d) => sdo::upload_response(node, index, sub, d),
                    Err(code) => sdo::server_abort(node, index, sub, code),
                });
                SdoRecord {
                    write: false,
                    index,
                    sub,
                    data: r.unwrap_or_default(),
                    abort: r.err(),
                }
            }
            SdoRequest::Abort { .. } => return,
            SdoRequest::Unsupported { index, sub, .. } => {
                let code = SdoAbortCode::UNSUPPORTED_ACCESS;
                out.push(sdo::server_abort(node, index, sub, code));
                SdoRecord {
                    write: true,
                    index,
                    sub,
                    data: SdoData::default(),
                    abort: Some(code),
                }
            }
        };
        self.log[self.log_next] = Some(rec);
        self.log_next = (self.log_next + 1) % SDO_LOG_CAPACITY;
        self.log_len = (self.log_len + 1).min(SDO_LOG_CAPACITY);
    }

    /// Reads an object as an SDO upload would.
    pub fn read_object(&self, index: u16, sub: u8) -> Result<SdoData, SdoAbortCode> {
        let u8d = |v: u8| Ok(SdoData::from_slice(&[v]));
        let u16d = |v: u16| Ok(SdoData::from_slice(&v.to_le_bytes()));
        let u32d = |v: u32| Ok(SdoData::from_slice(&v.to_le_bytes()));
        let only0 = |r: Result<SdoData, SdoAbortCode>| {
            if sub == 0 {
                r
            } else {
                Err(SdoAbortCode::NO_SUBINDEX)
            }
        };
        match index {
            od::DEVICE_TYPE => only0(u32d(od::DEVICE_TYPE_CIA402_SERVO)),
            od::ERROR_REGISTER => only0(u8d(self.error_register)),
            od::COMM_CYCLE_PERIOD => only0(u32d(self.comm.cycle_period_us)),
            od::CONSUMER_HEARTBEAT => match sub {
                0 => u8d(1),
                1 => u32d(self.comm.consumer_hb),
                _ => Err(SdoAbortCode::NO_SUBINDEX),
            },
            od::PRODUCER_HEARTBEAT => only0(u16d(self.comm.producer_hb_ms)),
            0x1400..=0x1403 | 0x1800..=0x1803 => {
                let i = usize::from(index & 0x3);
                let c = if index < 0x1800 {
                    self.comm.rpdo_comm[i]
                } else {
                    self.comm.tpdo_comm[i]
                };
                match sub {
                    0 => u8d(2),
                    1 => u32d(c.cob_id),
                    2 => u8d(c.transmission),
                    _ => Err(SdoAbortCode::NO_SUBINDEX),
                }
            }
            0x1600..=0x1603 | 0x1A00..=0x1A03 => {
                let i = usize::from(index & 0x3);
                let m = if index < 0x1A00 {
                    self.comm.rpdo_map[i]
                } else {
                    self.comm.tpdo_map[i]
                };
                match sub {
                    0 => u8d(m.count),
                    1..=8 => u32d(m.entries[usize::from(sub - 1)]),
                    _ => Err(SdoAbortCode::NO_SUBINDEX),
                }
            }
            od::CONTROLWORD => only0(u16d(self.sm.controlword())),
            od::STATUSWORD => only0(u16d(self.statusword())),
            od::QUICK_STOP_OPTION => only0(u16d(self.app.quick_stop_option as u16)),
            od::MODES_OF_OPERATION | od::MODES_DISPLAY => only0(u8d(self.app.mode as u8)),
            od::POSITION_ACTUAL => only0(u32d(self.position as u32)),
            od::VELOCITY_ACTUAL => only0(u32d(self.velocity as u32)),
            od::TARGET_TORQUE => only0(u16d(self.app.target_torque as u16)),
            od::MAX_TORQUE => only0(u16d(self.app.max_torque)),
            od::MOTOR_RATED_TORQUE => only0(u32d(self.app.rated_torque_mnm)),
            od::TORQUE_ACTUAL => only0(u16d(self.torque_actual as u16)),
            _ => Err(SdoAbortCode::NO_OBJECT),
        }
    }

    /// Writes an object as an SDO download would (also the RPDO path).
    fn write_object(
        &mut self,
        index: u16,
        sub: u8,
        d: SdoData,
        out: &mut Outbox,
    ) -> Result<(), SdoAbortCode> {
        fn need(d: SdoData, len: u8) -> Result<(), SdoAbortCode> {
            if d.len() == len {
                Ok(())
            } else {
                Err(SdoAbortCode::TYPE_MISMATCH)
            }
        }
        let sub0 = || {
            if sub == 0 {
                Ok(())
            } else {
                Err(SdoAbortCode::NO_SUBINDEX)
            }
        };
        match index {
            od::DEVICE_TYPE
            | od::ERROR_REGISTER
            | od::STATUSWORD
            | od::MODES_DISPLAY
            | od::POSITION_ACTUAL
            | od::VELOCITY_ACTUAL
            | od::TORQUE_ACTUAL => {
                sub0()?;
                Err(SdoAbortCode::READ_ONLY)
            }
            od::COMM_CYCLE_PERIOD => {
                sub0()?;
                need(d, 4)?;
                self.comm.cycle_period_us = d.as_u32();
                Ok(())
            }
            od::CONSUMER_HEARTBEAT => match sub {
                0 => Err(SdoAbortCode::READ_ONLY),
                1 => {
                    need(d, 4)?;
                    self.comm.consumer_hb = d.as_u32();
                    Ok(())
                }
                _ => Err(SdoAbortCode::NO_SUBINDEX),
            },
            od::PRODUCER_HEARTBEAT => {
                sub0()?;
                need(d, 2)?;
                self.comm.producer_hb_ms = d.as_u32() as u16;
                Ok(())
            }
            0x1400..=0x1403 | 0x1800..=0x1803 => {
                let i = usize::from(index & 0x3);
                let rx = index < 0x1800;
                let base = if rx { cob::RPDO[i] } else { cob::TPDO[i] };
                let c = if rx {
                    &mut self.comm.rpdo_comm[i]
                } else {
                    &mut self.comm.tpdo_comm[i]
                };
                match sub {
                    0 => Err(SdoAbortCode::READ_ONLY),
                    1 => {
                        need(d, 4)?;
                        let v = d.as_u32();
                        let valid_now = c.cob_id & od::PDO_COB_INVALID == 0;
                        let valid_new = v & od::PDO_COB_INVALID == 0;
                        // CiA 301: the COB-ID may only change while invalid;
                        // this node also only accepts its predefined id.
                        let id_ok = v & 0x7FF == u32::from(base) + u32::from(self.cfg.node.get())
                            && v & 0x6000_0000 == 0;
                        if !id_ok || (valid_now && valid_new && v != c.cob_id) {
                            return Err(SdoAbortCode::INVALID_VALUE);
                        }
                        c.cob_id = v;
                        if rx {
                            self.rpdo_latch[i] = None;
                        } else {
                            self.tpdo_sync_count[i] = 0;
                        }
                        Ok(())
                    }
                    2 => {
                        need(d, 1)?;
                        c.transmission = d.as_u32() as u8;
                        Ok(())
                    }
                    _ => Err(SdoAbortCode::NO_SUBINDEX),
                }
            }
            0x1600..=0x1603 | 0x1A00..=0x1A03 => {
                let i = usize::from(index & 0x3);
                let rx = index < 0x1A00;
                let (comm, map) = if rx {
                    (self.comm.rpdo_comm[i], &mut self.comm.rpdo_map[i])
                } else {
                    (self.comm.tpdo_comm[i], &mut self.comm.tpdo_map[i])
                };
                match sub {
                    0 => {
                        need(d, 1)?;
                        let n = d.as_u32() as u8;
                        if comm.cob_id & od::PDO_COB_INVALID == 0 {
                            return Err(SdoAbortCode::DEVICE_STATE);
                        }
                        if usize::from(n) > MAX_MAP {
                            return Err(SdoAbortCode::PDO_TOO_LONG);
                        }
                        let mut bits = 0u32;
                        for e in &map.entries[..usize::from(n)] {
                            let (idx, s, b) = od::unmap(*e);
                            if !mappable(idx, s, b, rx) {
                                return Err(SdoAbortCode::NOT_MAPPABLE);
                            }
                            bits += u32::from(b);
                        }
                        if bits > 64 {
                            return Err(SdoAbortCode::PDO_TOO_LONG);
                        }
                        map.count = n;
                        Ok(())
                    }
                    1..=8 => {
                        need(d, 4)?;
                        if map.count != 0 {
                            return Err(SdoAbortCode::DEVICE_STATE);
                        }
                        let (idx, s, b) = od::unmap(d.as_u32());
                        if !mappable(idx, s, b, rx) {
                            return Err(SdoAbortCode::NOT_MAPPABLE);
                        }
                        map.entries[usize::from(sub - 1)] = d.as_u32();
                        Ok(())
                    }
                    _ => Err(SdoAbortCode::NO_SUBINDEX),
                }
            }
            od::CONTROLWORD => {
                sub0()?;
                need(d, 2)?;
                self.apply_controlword(d.as_u32() as u16, out);
                Ok(())
            }
            od::QUICK_STOP_OPTION => {
                sub0()?;
                need(d, 2)?;
                self.app.quick_stop_option = d.as_i32() as i16;
                Ok(())
            }
            od::MODES_OF_OPERATION => {
                sub0()?;
                need(d, 1)?;
                let m = d.as_i32() as i8;
                if !matches!(m, 0 | 8 | 9 | 10) {
                    return Err(SdoAbortCode::INVALID_VALUE);
                }
                self.app.mode = m;
                Ok(())
            }
            od::TARGET_TORQUE => {
                sub0()?;
                need(d, 2)?;
                self.app.target_torque = d.as_i32() as i16;
                Ok(())
            }
            od::MAX_TORQUE => {
                sub0()?;
                need(d, 2)?;
                self.app.max_torque = d.as_u32() as u16;
                Ok(())
            }
            od::MOTOR_RATED_TORQUE => {
                sub0()?;
                need(d, 4)?;
                self.app.rated_torque_mnm = d.as_u32();
                Ok(())
            }
            _ => Err(SdoAbortCode::NO_OBJECT),
        }
    }
}

/// Objects this drive can map, with their direction and size.
fn mappable(index: u16, sub: u8, bits: u8, rx: bool) -> bool {
    if sub != 0 {
        return false;
    }
    let (size, dir_rx) = match index {
        od::CONTROLWORD => (16, true),
        od::TARGET_TORQUE => (16, true),
        od::MODES_OF_OPERATION => (8, true),
        od::STATUSWORD => (16, false),
        od::MODES_DISPLAY => (8, false),
        od::POSITION_ACTUAL => (32, false),
        od::VELOCITY_ACTUAL => (32, false),
        od::TORQUE_ACTUAL => (16, false),
        _ => return false,
    };
    bits == size && dir_rx == rx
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
