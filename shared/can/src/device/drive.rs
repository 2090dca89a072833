//! A virtual CiA 402 drive: the drive-side state machine, cyclic
//! synchronous torque, the CiA 402 objects it maps into PDOs, and a SYNC
//! watchdog that turns the torque off when its master goes silent. PDOs
//! go as configured through the mapping objects, so a wrong start-up
//! sequence in the master shows up as wrong PDOs, as on a real drive.

pub use super::Outbox;
use super::comm::{self, CommObjects, PdoMap};
use super::dictionary::{Access, DataType, Dictionary, Object};
use super::node::{Application, DeviceInfo, HARDWARE_VERSION, Node, NodeCore, SOFTWARE_VERSION};
use crate::canopen::sdo::{SdoAbortCode, SdoBuffer, SdoData};
use crate::canopen::{Identity, NodeId};
use crate::cia402::{DriveState, DriveStateMachine, QuickStopOption, Transition};
use crate::od;
use crate::time::MonoTime;
use crate::units::{AxisScaling, UnitsError};

pub use super::node::{SDO_LOG_CAPACITY, SdoRecord};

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
    /// The drive's node id.
    pub node: NodeId,
    /// The axis's unit scaling (counts, gear, rated torque).
    pub scaling: AxisScaling,
    /// What the drive does on a quick stop (0x605A).
    pub quick_stop: QuickStopOption,
    /// SYNCs spent in Fault reaction active.
    pub fault_reaction_syncs: u16,
    /// SYNCs a quick stop takes to come to rest.
    pub quick_stop_syncs: u16,
    /// No SYNC for this long while torque is on: fault (EMCY 0x8700) and
    /// torque off, as a drive whose master died. 0: off.
    pub sync_watchdog_ms: u32,
    /// What it answers in 0x1018.
    pub identity: Identity,
}

impl VirtualDriveConfig {
    /// Defaults: quick stop to Switch on disabled after 10 SYNCs, fault
    /// reaction over 1 SYNC, no SYNC watchdog, the
    /// [`DEFAULT_IDENTITY`] with the node id as serial number.
    pub fn new(node: NodeId, scaling: AxisScaling) -> VirtualDriveConfig {
        VirtualDriveConfig {
            node,
            scaling,
            quick_stop: QuickStopOption::ToSwitchOnDisabled,
            fault_reaction_syncs: 1,
            quick_stop_syncs: 10,
            sync_watchdog_ms: 0,
            identity: Identity {
                serial: u32::from(node.get()),
                ..DEFAULT_IDENTITY
            },
        }
    }
}

/// The virtual drive's identity unless configured: vendor-ID 0x4D424643
/// ("MBFC", not a CiA-assigned id), product 0x0402, revision 1.0.
pub const DEFAULT_IDENTITY: Identity = Identity {
    vendor_id: 0x4D42_4643,
    product_code: 0x0000_0402,
    revision: 0x0001_0000,
    serial: 0,
};

/// What it calls itself (0x1008).
pub const DEVICE_NAME: &str = "mbfc virtual CiA 402 drive";

/// The modes it runs (0x6502): cyclic synchronous torque only.
const SUPPORTED_MODES: u32 = od::SUPPORTS_CST;

/// No mode (0), or one 0x6502 says it runs (mode n is bit n - 1).
fn mode_supported(mode: i8) -> bool {
    mode == 0 || (1..=32).contains(&mode) && SUPPORTED_MODES & (1 << (mode - 1)) != 0
}

/// The drive's own control cycle when no SYNC sets it (0x1006 is 0).
const DEFAULT_TICK_NS: u64 = 1_000_000;

/// EMCY error code of the SYNC watchdog (CiA 301: sync controller error).
pub const EMCY_SYNC_LOST: u16 = 0x8700;

/// The most one poll may add to the SYNC watchdog (see `poll`).
const MAX_COUNTED_POLL_GAP_NS: u64 = 2_000_000;

/// The CiA 402 objects of the drive.
const CIA402_OBJECTS: &[Object] = {
    use Access::{Const, Ro, Rw, Rww};
    use DataType::{Integer8 as I8, Integer16 as I16, Integer32 as I32};
    use DataType::{Unsigned16 as U16, Unsigned32 as U32};
    &[
        Object::var(od::CONTROLWORD, "Controlword", U16, Rww).mappable(),
        Object::var(od::STATUSWORD, "Statusword", U16, Ro).mappable(),
        Object::var(od::QUICK_STOP_OPTION, "Quick stop option code", I16, Rw),
        Object::var(od::MODES_OF_OPERATION, "Modes of operation", I8, Rww).mappable(),
        Object::var(od::MODES_DISPLAY, "Modes of operation display", I8, Ro).mappable(),
        Object::var(od::POSITION_ACTUAL, "Position actual value", I32, Ro).mappable(),
        Object::var(od::VELOCITY_ACTUAL, "Velocity actual value", I32, Ro).mappable(),
        Object::var(od::TARGET_TORQUE, "Target torque", I16, Rww).mappable(),
        Object::var(od::MAX_TORQUE, "Max torque", U16, Rw),
        Object::var(od::MOTOR_RATED_TORQUE, "Motor rated torque", U32, Rw),
        Object::var(od::TORQUE_ACTUAL, "Torque actual value", I16, Ro).mappable(),
        Object::var(
            od::SUPPORTED_DRIVE_MODES,
            "Supported drive modes",
            U32,
            Const,
        ),
    ]
};

/// Application objects (reset by NMT reset node).
#[derive(Clone, Copy, Debug)]
struct AppObjects {
    mode: i8,
    target_torque: i16,
    max_torque: u16,
    rated_torque_mnm: u32,
    quick_stop_option: i16,
}

impl AppObjects {
    fn defaults(cfg: &VirtualDriveConfig) -> AppObjects {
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
}

/// The drive's application: what makes the node a CiA 402 drive.
#[derive(Clone, Debug)]
pub struct DriveApp {
    cfg: VirtualDriveConfig,
    sm: DriveStateMachine,
    objects: AppObjects,
    position: i32,
    velocity: i32,
    torque_actual: i16,
    last_transition: Option<Transition>,
    /// The SYNC watchdog that stops the drive when its master dies: time
    /// awake since the last SYNC, counted only while a master is known.
    sync_seen: bool,
    silent_ns: u64,
    last_poll: Option<MonoTime>,
    sync_lost: bool,
    /// The drive's own control cycle: the state machine's timed
    /// transitions (fault reaction, quick stop) go on without SYNC. While
    /// SYNCs come they set the pace; this tick is the fallback.
    next_tick: Option<MonoTime>,
}

/// A simulated CiA 402 drive node. See the [module docs](self).
pub type VirtualDrive = Node<DriveApp>;

impl DriveApp {
    fn state_machine(cfg: &VirtualDriveConfig) -> DriveStateMachine {
        let mut sm = DriveStateMachine::new(cfg.quick_stop);
        sm.set_timing(cfg.fault_reaction_syncs, cfg.quick_stop_syncs);
        sm
    }

    fn statusword(&self, core: &NodeCore) -> u16 {
        let mut s = self.sm.statusword();
        if core.error_register() != 0 && !self.sm.state().is_fault() {
            s |= crate::cia402::sw::WARNING;
        }
        s
    }

    fn apply_controlword(&mut self, core: &mut NodeCore, cw: u16, out: &mut Outbox) {
        let was_fault = self.sm.state() == DriveState::Fault;
        if let Some(t) = self.sm.on_controlword(cw) {
            self.last_transition = Some(t);
            if was_fault && t == Transition(15) {
                core.clear_errors(out);
            }
        }
    }

    /// One step of the state machine's timed transitions.
    fn step(&mut self) {
        if let Some(t) = self.sm.step() {
            self.last_transition = Some(t);
        }
    }

    fn raise_fault(&mut self, core: &mut NodeCore, code: u16, out: &mut Outbox) {
        if let Some(t) = self.sm.raise_fault(false) {
            self.last_transition = Some(t);
        }
        core.emergency(code, out);
    }
}

impl Application for DriveApp {
    fn dictionary(&self) -> Dictionary {
        Dictionary::new(&[comm::COMMON_OBJECTS, comm::DRIVE_OBJECTS, CIA402_OBJECTS])
    }

    /// CiA 402 defaults: PDO1 valid with controlword / statusword,
    /// event-driven; PDO2..4 invalid and empty.
    fn pdo_defaults(&self, comm: &mut CommObjects) {
        comm.rpdo_comm[0].cob_id &= !od::PDO_COB_INVALID;
        comm.tpdo_comm[0].cob_id &= !od::PDO_COB_INVALID;
        comm.rpdo_map[0] = PdoMap::of(&[od::mapping(od::CONTROLWORD, 0, 16)]);
        comm.tpdo_map[0] = PdoMap::of(&[od::mapping(od::STATUSWORD, 0, 16)]);
    }

    fn read(&self, core: &NodeCore, index: u16, _sub: u8) -> Result<SdoBuffer, SdoAbortCode> {
        let u8d = |v: u8| Ok(SdoData::from_slice(&[v]).into());
        let u16d = |v: u16| Ok(SdoData::from_slice(&v.to_le_bytes()).into());
        let u32d = |v: u32| Ok(SdoData::from_slice(&v.to_le_bytes()).into());
        let o = &self.objects;
        match index {
            od::CONTROLWORD => u16d(self.sm.controlword()),
            od::STATUSWORD => u16d(self.statusword(core)),
            od::QUICK_STOP_OPTION => u16d(o.quick_stop_option as u16),
            od::MODES_OF_OPERATION | od::MODES_DISPLAY => u8d(o.mode as u8),
            od::POSITION_ACTUAL => u32d(self.position as u32),
            od::VELOCITY_ACTUAL => u32d(self.velocity as u32),
            od::TARGET_TORQUE => u16d(o.target_torque as u16),
            od::MAX_TORQUE => u16d(o.max_torque),
            od::MOTOR_RATED_TORQUE => u32d(o.rated_torque_mnm),
            od::TORQUE_ACTUAL => u16d(self.torque_actual as u16),
            od::SUPPORTED_DRIVE_MODES => u32d(SUPPORTED_MODES),
            _ => Err(SdoAbortCode::NO_OBJECT),
        }
    }

    fn write(
        &mut self,
        core: &mut NodeCore,
        index: u16,
        _sub: u8,
        d: &SdoBuffer,
        out: &mut Outbox,
    ) -> Result<(), SdoAbortCode> {
        let o = &mut self.objects;
        match index {
            od::CONTROLWORD => self.apply_controlword(core, d.as_u32() as u16, out),
            od::QUICK_STOP_OPTION => o.quick_stop_option = d.as_i32() as i16,
            od::MODES_OF_OPERATION => {
                let m = d.as_i32() as i8;
                if !mode_supported(m) {
                    return Err(SdoAbortCode::INVALID_VALUE);
                }
                o.mode = m;
            }
            od::TARGET_TORQUE => o.target_torque = d.as_i32() as i16,
            od::MAX_TORQUE => o.max_torque = d.as_u32() as u16,
            od::MOTOR_RATED_TORQUE => o.rated_torque_mnm = d.as_u32(),
            _ => return Err(SdoAbortCode::NO_OBJECT),
        }
        Ok(())
    }

    /// Initialisation: CiA 402 transitions 0 and 1.
    fn power_on(&mut self) {
        self.sm.init_complete();
    }

    fn reset(&mut self) {
        self.objects = AppObjects::defaults(&self.cfg);
        self.sm = Self::state_machine(&self.cfg);
        self.sm.init_complete();
        self.sync_seen = false;
    }

    fn on_sync(&mut self, core: &mut NodeCore, now: MonoTime, _out: &mut Outbox) {
        self.sync_seen = true;
        self.silent_ns = 0;
        self.sync_lost = false;
        self.step();
        // The next own tick only if a SYNC is clearly overdue.
        let period = tick_ns(core);
        self.next_tick = Some(now.add_nanos(period + period / 2));
    }

    /// The drive's own cycle and the SYNC watchdog.
    fn poll(&mut self, core: &mut NodeCore, now: MonoTime, out: &mut Outbox) {
        let period = tick_ns(core);
        match self.next_tick {
            Some(t) if now >= t => {
                self.step();
                let next = t.add_nanos(period);
                self.next_tick = Some(if next <= now {
                    now.add_nanos(period)
                } else {
                    next
                });
            }
            Some(_) => {}
            None => self.next_tick = Some(now.add_nanos(period)),
        }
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
                self.raise_fault(core, EMCY_SYNC_LOST, out);
            }
        } else {
            self.silent_ns = 0;
        }
    }
}

/// The drive's control cycle: the communication cycle period, else 1 ms.
fn tick_ns(core: &NodeCore) -> u64 {
    match core.cycle_period_us() {
        0 => DEFAULT_TICK_NS,
        us => u64::from(us) * 1000,
    }
}

impl Node<DriveApp> {
    /// A powered-off drive; call [`power_on`](Self::power_on).
    pub fn new(cfg: VirtualDriveConfig) -> Result<VirtualDrive, UnitsError> {
        cfg.scaling.validate()?;
        let app = DriveApp {
            cfg,
            sm: DriveApp::state_machine(&cfg),
            objects: AppObjects::defaults(&cfg),
            position: 0,
            velocity: 0,
            torque_actual: 0,
            last_transition: None,
            sync_seen: false,
            silent_ns: 0,
            last_poll: None,
            sync_lost: false,
            next_tick: None,
        };
        let info = DeviceInfo {
            device_type: od::DEVICE_TYPE_CIA402_SERVO,
            identity: cfg.identity,
            name: DEVICE_NAME,
            hardware_version: HARDWARE_VERSION,
            software_version: SOFTWARE_VERSION,
        };
        Ok(Node::with_app(cfg.node, info, app))
    }

    /// CiA 402 state.
    pub fn state(&self) -> DriveState {
        self.app.sm.state()
    }

    /// Statusword as reported in TPDOs (0x6041).
    pub fn statusword(&self) -> u16 {
        self.app.statusword(&self.core)
    }

    /// Last controlword applied (0x6040).
    pub fn controlword(&self) -> u16 {
        self.app.sm.controlword()
    }

    /// The last CiA 402 transition taken.
    pub fn last_transition(&self) -> Option<Transition> {
        self.app.last_transition
    }

    /// Modes of operation (0x6060).
    pub fn mode(&self) -> i8 {
        self.app.objects.mode
    }

    /// Target torque object (0x6071), ‰ of rated torque, whatever the state.
    pub fn target_torque_permille(&self) -> i16 {
        self.app.objects.target_torque
    }

    /// The torque the power stage applies, at the joint (N·m): the target
    /// torque clamped to max torque (0x6072), and zero unless the drive is
    /// operational (NMT) in Operation enabled with mode CST.
    pub fn torque_command_nm(&self) -> f64 {
        let o = &self.app.objects;
        if !self.core.operational() || !self.app.sm.torque_enabled() || o.mode != od::MODE_CST {
            return 0.0;
        }
        let lim = o.max_torque.min(i16::MAX as u16) as i16;
        let pm = o.target_torque.clamp(-lim, lim);
        self.app.cfg.scaling.permille_to_joint_torque(pm)
    }

    /// Sets the feedback sent in the next TPDOs.
    pub fn set_feedback(&mut self, fb: DriveFeedback) {
        let s = &self.app.cfg.scaling;
        self.app.position = s.joint_rad_to_counts(fb.position_rad);
        self.app.velocity = s.joint_rad_s_to_counts_per_s(fb.velocity_rad_s);
        self.app.torque_actual = s.joint_torque_to_permille(fb.torque_nm);
    }

    /// Whether the SYNC watchdog stopped the drive (its master went silent)
    /// and no SYNC has come since.
    pub fn sync_lost(&self) -> bool {
        self.app.sync_lost
    }

    /// Sends an EMCY with `code`; with `enter_fault` the drive also goes to
    /// Fault reaction active → Fault (transient cause: a fault reset clears
    /// it, and the drive then sends the "error reset" EMCY 0x0000).
    pub fn inject_emergency(&mut self, code: u16, enter_fault: bool, out: &mut Outbox) {
        if enter_fault {
            self.app.raise_fault(&mut self.core, code, out);
        } else {
            self.core.emergency(code, out);
        }
    }
}
