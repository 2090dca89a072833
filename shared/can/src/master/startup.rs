//! The start-up: NMT reset, boot-ups, each node's SDO plan, NMT start.
//! Blocking, on the wall monotonic clock; run before the RT loop.

use std::fmt;

use super::CanopenMaster;
use crate::canopen::sdo::{SdoData, SdoResponse, SdoValue};
use crate::canopen::{CobKind, NmtCommand, NmtState, NodeId, SdoClient, SdoError, classify, cob};
use crate::cia402::Sequencer;
use crate::frame::CanFrame;
use crate::od;
use crate::pdo::RPDO1_MAPPING;
use crate::time::MonoTime;
use crate::transport::{CanBus, CanError};

use super::config::{ExpectedIdentity, StartupReset};

/// Why the start-up failed.
#[derive(Debug)]
pub enum StartupError {
    /// The bus failed (or reported bus-off/error passive/no-ack).
    Bus(CanError),
    /// No boot-up message within the boot timeout.
    BootUpTimeout {
        /// The node.
        node: NodeId,
    },
    /// An SDO failed (names node and object).
    Sdo(SdoError),
    /// The node is not the configured device (0x1000 / 0x1018).
    WrongDevice(IdentityMismatch),
    /// The drive does not report mode 10 after it was set.
    ModeNotAccepted {
        /// The node.
        node: NodeId,
        /// The mode the drive reports (0x6061).
        display: i8,
    },
    /// 0x6076 differs from the configured rated torque.
    RatedTorqueMismatch {
        /// The node.
        node: NodeId,
        /// The configured rated torque, mN·m.
        configured_mnm: u32,
        /// The drive's rated torque (0x6076), mN·m.
        drive_mnm: u32,
    },
    /// The drive did not report operational after NMT start.
    NotOperational {
        /// The node.
        node: NodeId,
        /// The NMT state it reports (`None`: none heard).
        state: Option<NmtState>,
    },
}

impl fmt::Display for StartupError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            StartupError::Bus(e) => write!(f, "CANopen start-up: {e}"),
            StartupError::BootUpTimeout { node } => {
                write!(
                    f,
                    "CANopen start-up: {node}: no boot-up message (powered? node id?)"
                )
            }
            StartupError::Sdo(e) => write!(f, "CANopen start-up: {e}"),
            StartupError::WrongDevice(m) => write!(f, "CANopen start-up: {m}"),
            StartupError::ModeNotAccepted { node, display } => write!(
                f,
                "CANopen start-up: {node}: modes of operation display is {display}, \
                 expected {} (cyclic synchronous torque)",
                od::MODE_CST
            ),
            StartupError::RatedTorqueMismatch {
                node,
                configured_mnm,
                drive_mnm,
            } => write!(
                f,
                "CANopen start-up: {node}: motor rated torque (0x6076) is {drive_mnm} mN·m, \
                 configured {configured_mnm} mN·m"
            ),
            StartupError::NotOperational { node, state } => match state {
                Some(s) => write!(f, "CANopen start-up: {node}: still {s} after NMT start"),
                None => write!(f, "CANopen start-up: {node}: no heartbeat after NMT start"),
            },
        }
    }
}

impl std::error::Error for StartupError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            StartupError::Bus(e) => Some(e),
            StartupError::Sdo(e) => Some(e),
            _ => None,
        }
    }
}

impl From<CanError> for StartupError {
    fn from(e: CanError) -> Self {
        StartupError::Bus(e)
    }
}

impl From<SdoError> for StartupError {
    fn from(e: SdoError) -> Self {
        StartupError::Sdo(e)
    }
}

/// One SDO of the start-up sequence.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SdoStep {
    /// Expedited download.
    Write {
        /// The object's index.
        index: u16,
        /// The object's sub-index.
        sub: u8,
        /// The value to write.
        value: SdoValue,
    },
    /// Upload and check.
    Read {
        /// The object's index.
        index: u16,
        /// The object's sub-index.
        sub: u8,
        /// What the value read must be.
        check: ReadCheck,
    },
}

/// Checks of uploaded values.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ReadCheck {
    /// 0x1000 or a sub of 0x1018 must equal this.
    Identity(IdentityField, u32),
    /// Modes of operation display must equal this.
    Mode(i8),
    /// Motor rated torque (mN·m) must equal this.
    RatedTorque(u32),
}

impl ReadCheck {
    /// What a failed check means, for a fault raised in the cyclic exchange.
    pub fn failure(self) -> &'static str {
        match self {
            ReadCheck::Identity(..) => "the node is not the configured device",
            ReadCheck::Mode(_) => "the drive does not accept mode 10 (cyclic synchronous torque)",
            ReadCheck::RatedTorque(_) => "motor rated torque differs from the configured one",
        }
    }
}

/// The values that say which device a node is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum IdentityField {
    /// Device type (0x1000).
    DeviceType,
    /// Vendor-ID (0x1018 sub 1).
    VendorId,
    /// Product code (0x1018 sub 2).
    ProductCode,
    /// Revision number (0x1018 sub 3).
    Revision,
    /// Serial number (0x1018 sub 4).
    Serial,
}

impl IdentityField {
    /// Where the value is.
    pub const fn object(self) -> (u16, u8) {
        match self {
            IdentityField::DeviceType => (od::DEVICE_TYPE, 0),
            IdentityField::VendorId => (od::IDENTITY, 1),
            IdentityField::ProductCode => (od::IDENTITY, 2),
            IdentityField::Revision => (od::IDENTITY, 3),
            IdentityField::Serial => (od::IDENTITY, 4),
        }
    }

    /// Its CiA 301 name.
    pub const fn name(self) -> &'static str {
        match self {
            IdentityField::DeviceType => "device type",
            IdentityField::VendorId => "vendor-ID",
            IdentityField::ProductCode => "product code",
            IdentityField::Revision => "revision number",
            IdentityField::Serial => "serial number",
        }
    }
}

/// A node that is not the configured device.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct IdentityMismatch {
    /// The node.
    pub node: NodeId,
    /// Which value differs.
    pub field: IdentityField,
    /// The value configured.
    pub expected: u32,
    /// The value the node answered.
    pub found: u32,
}

impl fmt::Display for IdentityMismatch {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (index, sub) = self.field.object();
        write!(
            f,
            "{}: wrong device: {} ({index:#06x}:{sub}) is {:#010x}, expected {:#010x}; \
             the node is not configured or started",
            self.node,
            self.field.name(),
            self.found,
            self.expected
        )
    }
}

/// The start-up SDO sequence of one node (fixed capacity).
#[derive(Clone, Copy, Debug)]
pub struct StartupPlan {
    steps: [Option<SdoStep>; StartupPlan::CAPACITY],
    len: usize,
}

impl StartupPlan {
    const CAPACITY: usize = 64;

    fn new() -> StartupPlan {
        StartupPlan {
            steps: [None; StartupPlan::CAPACITY],
            len: 0,
        }
    }

    fn push(&mut self, s: SdoStep) {
        // Capacity covers the longest plan; a debug build would catch growth.
        debug_assert!(self.len < Self::CAPACITY);
        if self.len < Self::CAPACITY {
            self.steps[self.len] = Some(s);
            self.len += 1;
        }
    }

    fn write(&mut self, index: u16, sub: u8, value: SdoValue) {
        self.push(SdoStep::Write { index, sub, value });
    }

    fn read(&mut self, index: u16, sub: u8, check: ReadCheck) {
        self.push(SdoStep::Read { index, sub, check });
    }

    /// The reads that prove a node is the configured device.
    fn identity(&mut self, expect: Option<ExpectedIdentity>) {
        let Some(e) = expect else {
            return;
        };
        use IdentityField::*;
        let fields = [
            (DeviceType, Some(e.device_type)),
            (VendorId, Some(e.vendor_id)),
            (ProductCode, Some(e.product_code)),
            (Revision, e.revision),
            (Serial, e.serial),
        ];
        for (field, value) in fields {
            if let Some(v) = value {
                let (index, sub) = field.object();
                self.read(index, sub, ReadCheck::Identity(field, v));
            }
        }
    }

    /// One PDO by the CiA 301 procedure: invalidate, clear the mapping,
    /// map, set the count, set the transmission type, validate. An empty
    /// mapping leaves the PDO invalid.
    fn pdo(&mut self, comm: u16, map: u16, cob_id: u32, entries: &[u32]) {
        use SdoValue::{U8, U32};
        self.write(comm, 1, U32(cob_id | od::PDO_COB_INVALID));
        if entries.is_empty() {
            return;
        }
        self.write(map, 0, U8(0));
        for (k, e) in entries.iter().enumerate() {
            self.write(map, k as u8 + 1, U32(*e));
        }
        self.write(map, 0, U8(entries.len() as u8));
        self.write(comm, 2, U8(od::TRANSMISSION_SYNC_EVERY));
        self.write(comm, 1, U32(cob_id));
    }

    /// The steps in order.
    pub fn steps(&self) -> impl Iterator<Item = SdoStep> + '_ {
        self.steps[..self.len].iter().flatten().copied()
    }

    /// Step `i`, if the plan has it.
    pub fn step(&self, i: usize) -> Option<SdoStep> {
        self.steps[..self.len].get(i).copied().flatten()
    }

    /// Number of steps.
    pub fn len(&self) -> usize {
        self.len
    }

    /// No steps.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

impl CanopenMaster {
    /// The SDO sequence [`start_up`](Self::start_up) runs on axis `i`.
    pub fn startup_plan(&self, i: usize) -> Option<StartupPlan> {
        let a = self.axes.get(i)?.as_ref()?;
        let n = u32::from(a.cfg.node.get());
        let mut p = StartupPlan::new();
        use SdoValue::{I8, I16, U16};
        // Nothing is written to a node before it proved to be the one.
        p.identity(a.cfg.expect);
        // Power stage off and zero torque before anything else: the drive
        // may still be enabled from a previous session.
        p.write(od::CONTROLWORD, 0, U16(0));
        p.write(od::TARGET_TORQUE, 0, I16(0));
        p.write(od::MODES_OF_OPERATION, 0, I8(od::MODE_CST));
        let layout = a.cfg.feedback;
        let rpdos: [&[u32]; 4] = [&RPDO1_MAPPING, &[], &[], &[]];
        let tpdos: [&[u32]; 4] = [layout.tpdo1_mapping(), layout.tpdo2_mapping(), &[], &[]];
        for (k, entries) in (0u16..).zip(rpdos) {
            let id = u32::from(cob::RPDO[usize::from(k)]) + n;
            p.pdo(od::RPDO1_COMM + k, od::RPDO1_MAPPING + k, id, entries);
        }
        for (k, entries) in (0u16..).zip(tpdos) {
            let id = u32::from(cob::TPDO[usize::from(k)]) + n;
            p.pdo(od::TPDO1_COMM + k, od::TPDO1_MAPPING + k, id, entries);
        }
        self.sync_objects(&mut p);
        p.write(od::PRODUCER_HEARTBEAT, 0, U16(self.producer_hb_ms));
        p.read(od::MODES_DISPLAY, 0, ReadCheck::Mode(od::MODE_CST));
        if self.check_rated_torque {
            let mnm = a.cfg.scaling.rated_torque_mnm();
            p.read(od::MOTOR_RATED_TORQUE, 0, ReadCheck::RatedTorque(mnm));
        }
        Some(p)
    }

    /// The SYNC period, and the SYNC counter if the SYNC carries one
    /// (0x1019 may only change while 0x1006 is 0).
    fn sync_objects(&self, p: &mut StartupPlan) {
        use SdoValue::{U8, U32};
        if self.sync_counter_overflow >= 2 {
            p.write(od::COMM_CYCLE_PERIOD, 0, U32(0));
            p.write(od::SYNC_OVERFLOW, 0, U8(self.sync_counter_overflow));
        }
        p.write(od::COMM_CYCLE_PERIOD, 0, U32(self.cycle_period_us));
    }

    /// The SDO sequence [`start_up`](Self::start_up) runs on sensor node
    /// `i`: TPDO1 on every SYNC (invalidate, transmission type 1,
    /// validate) and the producer heartbeat. The TPDO1 mapping is the
    /// device's own.
    pub fn sensor_startup_plan(&self, i: usize) -> Option<StartupPlan> {
        let c = self.sensors.get(i)?.as_ref()?.cfg;
        let id = u32::from(cob::tpdo1(c.node));
        let mut p = StartupPlan::new();
        use SdoValue::{U8, U16, U32};
        p.identity(c.expect);
        p.write(od::TPDO1_COMM, 1, U32(id | od::PDO_COB_INVALID));
        p.write(od::TPDO1_COMM, 2, U8(od::TRANSMISSION_SYNC_EVERY));
        p.write(od::TPDO1_COMM, 1, U32(id));
        p.write(od::PRODUCER_HEARTBEAT, 0, U16(self.producer_hb_ms));
        Some(p)
    }

    /// Brings every drive from power-on to NMT operational with its PDOs
    /// configured. Blocking (uses the wall monotonic clock); run it before
    /// the RT loop. Afterwards all goals are [`Goal::Disabled`]: call
    /// [`enable`](Self::enable) and run cycles to enable the drives.
    ///
    /// [`Goal::Disabled`]: crate::cia402::Goal::Disabled
    pub fn start_up(&mut self, bus: &mut impl CanBus) -> Result<(), StartupError> {
        self.started = false;
        drain(bus)?;
        self.reconfig = None;
        for w in self.watches_mut() {
            w.before_start_up();
        }
        for a in self.axes_mut() {
            a.seq = Sequencer::new();
        }
        let reset = match self.reset {
            StartupReset::ResetCommunication => Some(NmtCommand::ResetCommunication),
            StartupReset::ResetNode => Some(NmtCommand::ResetNode),
            StartupReset::None => None,
        };
        if let Some(cmd) = reset {
            self.reset_and_wait_for_boot_ups(bus, cmd)?;
        }
        let nodes = self.node_list();
        for node in nodes.iter().flatten() {
            bus.send(&NmtCommand::EnterPreOperational.frame(Some(*node)))?;
        }
        bus.flush()?;
        for i in 0..self.n {
            if let (Some(plan), Some(node)) = (self.startup_plan(i), self.node(i)) {
                self.run_plan(bus, node, &plan)?;
            }
        }
        for i in 0..self.n_sensors {
            if let (Some(plan), Some(node)) = (self.sensor_startup_plan(i), self.sensor_node(i)) {
                self.run_plan(bus, node, &plan)?;
            }
        }
        for node in nodes.iter().flatten() {
            bus.send(&NmtCommand::Start.frame(Some(*node)))?;
        }
        bus.flush()?;
        if self.producer_hb_ms > 0 {
            self.wait_until_operational(bus)?;
        }
        let now = MonoTime::now();
        for w in self.watches_mut() {
            w.watch_afresh(now);
            w.new_cycle();
        }
        for a in self.axes_mut() {
            a.statusword = 0;
            a.fault_reported = false;
            a.cw = 0;
            a.target = 0;
        }
        for s in self.sensors.iter_mut().flatten() {
            s.data = [0; 8];
        }
        self.started = true;
        Ok(())
    }

    /// Sends `cmd` to every node and waits for their boot-ups. A lost NMT
    /// frame or boot-up (UDP, a node still starting) is asked for again,
    /// as often as four times within the timeout.
    fn reset_and_wait_for_boot_ups(
        &mut self,
        bus: &mut impl CanBus,
        cmd: NmtCommand,
    ) -> Result<(), StartupError> {
        let nodes = self.node_list();
        for w in self.watches_mut() {
            w.hb.expect_boot_up();
        }
        for node in nodes.iter().flatten() {
            bus.send(&cmd.frame(Some(*node)))?;
        }
        bus.flush()?;
        let deadline = MonoTime::now() + self.boot_timeout;
        let resend_every = self.boot_timeout / 4;
        let mut next_resend = MonoTime::now() + resend_every;
        loop {
            let missing = self.watches().find(|w| !w.booted).map(|w| w.node);
            let Some(missing) = missing else {
                return Ok(());
            };
            match bus.recv_until(next_resend.min(deadline))? {
                Some(f) => self.startup_frame(&f, MonoTime::now()),
                None if MonoTime::now() < deadline => {
                    bus.send(&cmd.frame(Some(missing)))?;
                    bus.flush()?;
                    next_resend = MonoTime::now() + resend_every;
                }
                None => return Err(StartupError::BootUpTimeout { node: missing }),
            }
        }
    }

    /// Waits for every node's heartbeat to say operational.
    fn wait_until_operational(&mut self, bus: &mut impl CanBus) -> Result<(), StartupError> {
        let deadline = MonoTime::now() + self.boot_timeout;
        loop {
            let pending = self
                .watches()
                .find(|w| w.hb.state() != Some(NmtState::Operational))
                .map(|w| (w.node, w.hb.state()));
            let Some((node, state)) = pending else {
                return Ok(());
            };
            match bus.recv_until(deadline)? {
                Some(f) => self.startup_frame(&f, MonoTime::now()),
                None => return Err(StartupError::NotOperational { node, state }),
            }
        }
    }

    fn startup_frame(&mut self, f: &CanFrame, now: MonoTime) {
        let Some(id) = f.std_id() else { return };
        let CobKind::Heartbeat(node) = classify(id) else {
            return;
        };
        if let Some(w) = self.watch_mut(node) {
            w.on_startup_heartbeat(f, now);
        }
    }

    fn run_plan(
        &mut self,
        bus: &mut impl CanBus,
        node: NodeId,
        plan: &StartupPlan,
    ) -> Result<(), StartupError> {
        let mut client = SdoClient::new(node, self.sdo_timeout);
        for step in plan.steps() {
            self.run_sdo(bus, &mut client, step)?;
        }
        Ok(())
    }

    fn run_sdo(
        &mut self,
        bus: &mut impl CanBus,
        client: &mut SdoClient,
        step: SdoStep,
    ) -> Result<(), StartupError> {
        let now = MonoTime::now();
        let node = client.node();
        let req = match step {
            SdoStep::Write { index, sub, value } => client.download(index, sub, value, now)?,
            SdoStep::Read { index, sub, .. } => client.upload(index, sub, now)?,
        };
        bus.send(&req)?;
        bus.flush()?;
        let outcome = loop {
            let deadline = client.deadline().unwrap_or(now);
            match bus.recv_until(deadline)? {
                Some(f) => {
                    let outcome = client.on_frame(&f);
                    if let Some(next) = client.next_request() {
                        bus.send(&next)?;
                        bus.flush()?;
                    }
                    if let Some(r) = outcome {
                        break r;
                    }
                    self.startup_frame(&f, MonoTime::now());
                }
                None => {
                    if let Some((e, abort)) = client.poll(MonoTime::now()) {
                        let _ = bus.send(&abort).and_then(|()| bus.flush());
                        return Err(e.into());
                    }
                }
            }
        }?;
        if let (SdoStep::Read { check, .. }, SdoResponse::Uploaded { data, .. }) = (step, outcome) {
            check_read(node, check, data)?;
        }
        Ok(())
    }
}

/// An uploaded value against its check.
pub(super) fn check_read(
    node: NodeId,
    check: ReadCheck,
    data: SdoData,
) -> Result<(), StartupError> {
    match check {
        ReadCheck::Identity(field, expected) => {
            let found = data.as_u32();
            if data.len() != 4 || found != expected {
                return Err(StartupError::WrongDevice(IdentityMismatch {
                    node,
                    field,
                    expected,
                    found,
                }));
            }
        }
        ReadCheck::Mode(m) => {
            let display = data.as_i32() as i8;
            if data.len() != 1 || display != m {
                return Err(StartupError::ModeNotAccepted { node, display });
            }
        }
        ReadCheck::RatedTorque(mnm) => {
            let drive = data.as_u32();
            if drive != mnm {
                return Err(StartupError::RatedTorqueMismatch {
                    node,
                    configured_mnm: mnm,
                    drive_mnm: drive,
                });
            }
        }
    }
    Ok(())
}

/// Empties the receive queue of what came before the start-up.
fn drain(bus: &mut impl CanBus) -> Result<(), CanError> {
    for _ in 0..4096 {
        match bus.try_recv() {
            Ok(Some(_)) => {}
            Ok(None) => return Ok(()),
            // Stale error frames from before start-up are not this run's.
            Err(
                CanError::BusOff { .. } | CanError::ErrorPassive { .. } | CanError::NoAck { .. },
            ) => {}
            Err(e) => return Err(e),
        }
    }
    Ok(())
}
