//! The servo's robot as CANopen CiA 402 drives ([`CanRobotIo`]), on
//! SocketCAN or on an emulated bus (cannelloni v2 over UDP, with
//! `mbfc drive-sim` playing drives and force sensor).
//!
//! Start-up ([`CanRobotIo::open`], blocking, before the real-time loop):
//! open the transport, NMT reset, configure every drive by SDO (mode 10 =
//! cyclic synchronous torque, PDO mappings, SYNC period, heartbeat; rated
//! torque checked), configure the force-sensor node (see [`sensor`]), NMT
//! start, enable the drives (0x06 → 0x07 → 0x0F) and wait for fresh
//! feedback from every node.
//!
//! Every servo cycle, allocation-free:
//! - [`RobotIo::read`]: SYNC at the cycle's time, TPDOs until
//!   `can.tpdo_wait_us` after it, then the sensors: joint angles from the
//!   position actual through the gear ratio, joint velocities by backward
//!   difference of two fresh positions over the time between their SYNCs
//!   (the drives sample on SYNC): for real drives the servo periods between
//!   them (more than one after a late wake-up), for `mbfc drive-sim`'s
//!   virtual drives, whose plant ticks once per SYNC, the SYNCs between
//!   them; `can.feedback = "velocity"` uses the drives' velocity actual
//!   instead), the force from
//!   the sensor node. A TPDO carries no SYNC number: after a missed cycle,
//!   or with a late TPDO of that axis still arriving, the sample that
//!   passes for fresh may answer an older SYNC, and a difference across it
//!   is off by a factor (the emulated bus showed 40 N spikes in Fd): the
//!   velocity is then held until two clean cycles follow each other (at most
//!   5 cycles). A node whose TPDO is missing for a cycle keeps its last
//!   values; `can.missed_tpdo_limit` cycles in a row,
//!   an EMCY, a drive fault, a heartbeat loss or unexpected boot-up, bus-off
//!   or error passive are returned as `Err(IoFault)` once each (the servo
//!   latches the fault and safe-stops; later reads return the sensors again
//!   so the damping phase can use the velocities).
//! - [`RobotIo::write`]: controlword and target torque (per mille of the
//!   motor rated torque, through the gear ratio) in each drive's RPDO. The
//!   drives apply it on the next SYNC: one cycle of latency, as on real
//!   drives. Bus errors while sending are reported by the next `read`.
//!
//! The servo's mode ([`RobotIo::set_mode`]) drives the drives: Standby and
//! Enabled keep them in Operation enabled (zero torque in Standby); Fault and
//! SafeStop keep them enabled for the damping phase (`servo.safe_stop_ms`),
//! then disable them (torque off). Leaving Fault/SafeStop for Standby (the
//! operator's reset) resets the drives' faults, enables them again and
//! watches every node afresh: a fault that persists is reported again.
//! These phases are timed in the servo's periods (the sum of the cycles'
//! `period_ns`), so a skipped period counts.
//!
//! A node that rebooted lost its configuration: the master reports the
//! unexpected boot-up (the servo safe-stops), configures the node again
//! inside the cyclic exchange, one SDO per cycle, and starts it; the
//! operator's reset then enables it like the others.

pub mod load;
pub mod sensor;
mod trace;

pub use load::{CanLoadReport, FrameLoad, can_load};
pub use trace::{TRACE_RING, TraceSummary, TraceTap, TraceThread};

use crate::{Actuation, Cycle, IoFault, RobotIo, Sensors};
use mbfc_can::canopen::NodeId;
use mbfc_can::cia402::{DriveState, Goal};
use mbfc_can::eds::{Eds, EdsError};
use mbfc_can::master::{
    AxisConfig, CycleResult, ExpectedIdentity, MasterConfig, SensorNodeConfig, StartupError,
    StartupReset,
};
use mbfc_can::pdo::RPDO1_MAPPING;
use mbfc_can::transport::{CanBus, CanError, SocketCanBus, UdpCanBus};
use mbfc_can::units::AxisScaling;
use mbfc_can::{CanFault, CanFrame, CanopenMaster, MAX_AXES, MonoTime};
use mbfc_config::{CanTransport, Config, NodeIdentity};
use mbfc_protocol::ServoMode;
use nalgebra::Vector2;
use std::fmt;
use std::net::SocketAddr;
use std::os::fd::RawFd;
use std::path::{Path, PathBuf};

/// Joints of the servo's arm.
const JOINTS: usize = 2;
/// Faults held for the next reads (one is returned per read).
const PENDING: usize = 16;
/// Faults kept for the report at shutdown.
const FAULT_LOG: usize = 32;
/// A drive wanted in Operation enabled that is not, for this long, is a fault.
const ENABLE_GRACE_MS: u64 = 200;
/// After an operator reset, the drives get this long to leave Fault and
/// enable before every node is watched afresh.
const RECOVERY_MS: u64 = 300;
/// Cycles a joint velocity is held at most before positions are
/// differenced across an unclean cycle anyway.
const MAX_HELD_VELOCITY: u32 = 5;

/// A transport the servo can run on.
pub enum Transport {
    Udp(UdpCanBus),
    SocketCan(SocketCanBus),
    /// Anything else implementing the bus (in-process tests and tools).
    Custom(Box<dyn CanBus + Send>),
}

impl CanBus for Transport {
    fn send(&mut self, f: &CanFrame) -> Result<(), CanError> {
        match self {
            Transport::Udp(b) => b.send(f),
            Transport::SocketCan(b) => b.send(f),
            Transport::Custom(b) => b.send(f),
        }
    }
    fn recv_until(&mut self, deadline: MonoTime) -> Result<Option<CanFrame>, CanError> {
        match self {
            Transport::Udp(b) => b.recv_until(deadline),
            Transport::SocketCan(b) => b.recv_until(deadline),
            Transport::Custom(b) => b.recv_until(deadline),
        }
    }
    fn try_recv(&mut self) -> Result<Option<CanFrame>, CanError> {
        match self {
            Transport::Udp(b) => b.try_recv(),
            Transport::SocketCan(b) => b.try_recv(),
            Transport::Custom(b) => b.try_recv(),
        }
    }
    fn as_raw_fd(&self) -> RawFd {
        match self {
            Transport::Udp(b) => b.as_raw_fd(),
            Transport::SocketCan(b) => b.as_raw_fd(),
            Transport::Custom(b) => b.as_raw_fd(),
        }
    }
    fn flush(&mut self) -> Result<(), CanError> {
        match self {
            Transport::Udp(b) => b.flush(),
            Transport::SocketCan(b) => b.flush(),
            Transport::Custom(b) => b.flush(),
        }
    }
}

/// Which bus the servo's CAN backend opens.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum TransportSettings {
    /// SocketCAN on this interface.
    SocketCan { interface: String },
    /// cannelloni over UDP, from the servo's address to the drive-sim's.
    Udp { local: SocketAddr, peer: SocketAddr },
}

impl TransportSettings {
    /// `can.transport` with its interface or addresses.
    pub fn from_config(k: &mbfc_config::CanConfig) -> Self {
        match k.transport {
            CanTransport::Socketcan => TransportSettings::SocketCan {
                interface: k.interface.clone(),
            },
            CanTransport::Udp => TransportSettings::Udp {
                local: k.udp_servo_addr(),
                peer: k.udp_drive_sim_addr(),
            },
        }
    }
}

impl Transport {
    /// Opens the transport: SocketCAN on its interface, or UDP between the
    /// servo's and the drive-sim's addresses.
    pub fn open(t: &TransportSettings) -> Result<Transport, CanError> {
        match t {
            TransportSettings::SocketCan { interface } => {
                SocketCanBus::open(interface).map(Transport::SocketCan)
            }
            TransportSettings::Udp { local, peer } => {
                let mut b = UdpCanBus::bind(*local, *peer)?;
                // The master flushes after SYNC and after the RPDOs: one
                // datagram each.
                b.set_batching(true);
                Ok(Transport::Udp(b))
            }
        }
    }
}

/// What the CAN backend uses of the configuration, built once from the
/// validated [`Config`] at the edge ([`from_config`](Self::from_config)).
#[derive(Debug, Clone, PartialEq)]
pub struct CanIoSettings {
    pub transport: TransportSettings,
    /// The CANopen master: axes, sensor node, SYNC period, heartbeats, limits.
    pub master: MasterConfig,
    /// The servo's nominal period, for the blocking start-up and shutdown.
    pub period_ns: u64,
    /// How long a cycle waits for the TPDOs after its SYNC.
    pub tpdo_wait_ns: u64,
    /// Joint velocities from the drives' velocity actual, not differenced.
    pub velocity_feedback: bool,
    /// The safe stop's damping phase, after which the drives are disabled.
    pub safe_stop_ns: u64,
    /// The start-up's deadline for every drive to be enabled with feedback.
    pub startup_timeout_ms: u32,
    /// The CPU of the trace writer thread (`--can-trace`).
    pub trace_cpu: Option<usize>,
    /// The drives' EDS, to check the PDO mappings against (`can.drive_eds`).
    pub drive_eds: Option<PathBuf>,
    /// The drives are `mbfc drive-sim`'s virtual ones (their configured
    /// identity, which start-up checks): their plant advances one tick per
    /// SYNC, so a position difference spans the SYNCs between the samples.
    /// A real drive's position moves in wall time: the difference spans the
    /// servo time between the SYNCs (more than a period after a late cycle).
    pub sync_ticked_drives: bool,
}

impl CanIoSettings {
    /// The `can`, `control`, `servo` and `rt` values the backend uses.
    /// The loader validated them; a node id that is none is still refused
    /// here rather than trusted.
    pub fn from_config(c: &Config) -> Result<CanIoSettings, CanIoError> {
        Ok(CanIoSettings {
            transport: TransportSettings::from_config(&c.can),
            master: master_config(c)?,
            period_ns: c.control.period_ns(),
            tpdo_wait_ns: u64::from(c.can.tpdo_wait_us) * 1000,
            velocity_feedback: c.can.feedback == mbfc_config::CanFeedback::Velocity,
            safe_stop_ns: ns_of_ms(c.servo.safe_stop_ms),
            startup_timeout_ms: c.can.startup_timeout_ms,
            trace_cpu: c.rt.other_cpu(),
            drive_eds: (!c.can.drive_eds.is_empty()).then(|| PathBuf::from(&c.can.drive_eds)),
            sync_ticked_drives: c.can.identity.drives.vendor_id == mbfc_config::VIRTUAL_VENDOR_ID,
        })
    }
}

/// Options of [`CanRobotIo::open`].
#[derive(Debug, Clone, Default)]
pub struct CanIoOptions {
    /// Record every frame in `candump -L` format here.
    pub trace: Option<PathBuf>,
}

/// Why the CAN robot could not start.
#[derive(Debug)]
pub enum CanIoError {
    /// The transport could not be opened (SocketCAN without AF_CAN, no
    /// interface, UDP port in use, …).
    Transport(CanError),
    /// The master refused the configuration.
    Config(String),
    /// The CANopen start-up failed (names the node and object).
    Startup(StartupError),
    /// A node did not get ready after start-up.
    Enable { node: NodeId, detail: String },
    /// A fault during the enable phase.
    Fault(CanFault),
    /// The drives' EDS cannot be read, or does not allow a configured
    /// PDO mapping (names the file and the object).
    Eds(EdsError),
    /// The trace file could not be created.
    Trace {
        path: PathBuf,
        error: std::io::Error,
    },
}

impl fmt::Display for CanIoError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CanIoError::Transport(e) => write!(f, "{e}"),
            CanIoError::Config(m) => write!(f, "{m}"),
            CanIoError::Startup(e) => write!(
                f,
                "{e} (is `mbfc drive-sim` running on the emulated bus, or are the drives powered?)"
            ),
            CanIoError::Enable { node, detail } => {
                write!(f, "CANopen start-up: {node} did not get ready: {detail}")
            }
            CanIoError::Fault(e) => write!(f, "CANopen start-up: {e}"),
            CanIoError::Eds(e) => write!(f, "CANopen configuration (can.drive_eds): {e}"),
            CanIoError::Trace { path, error } => {
                write!(f, "cannot create CAN trace {}: {error}", path.display())
            }
        }
    }
}

impl std::error::Error for CanIoError {}

/// The drives' scaling from the configuration.
pub fn axis_scaling(c: &Config) -> AxisScaling {
    AxisScaling {
        gear_ratio: c.arm.gear_ratio,
        rated_torque_nm: c.can.rated_torque_nm,
        counts_per_rev: c.can.counts_per_rev,
        max_torque_permille: c.can.max_torque_permille,
    }
}

/// What the `i`-th node of a kind must answer in 0x1000 / 0x1018.
pub fn expected_identity(id: &NodeIdentity, i: usize) -> ExpectedIdentity {
    ExpectedIdentity {
        device_type: id.device_type,
        vendor_id: id.vendor_id,
        product_code: id.product_code,
        revision: id.revision,
        serial: id.serial_numbers.get(i).copied(),
    }
}

/// The master configuration for `c`: the joints' drives and the force sensor.
pub fn master_config(c: &Config) -> Result<MasterConfig, CanIoError> {
    let node = |id: u8, field: &str| {
        NodeId::new(id).ok_or_else(|| CanIoError::Config(format!("{field}: {id} is no node id")))
    };
    let scaling = axis_scaling(c);
    let ids = &c.can.identity;
    let mut axes = Vec::new();
    for (i, id) in c.can.joint_nodes.iter().enumerate() {
        axes.push(AxisConfig {
            node: node(*id, "can.joint_nodes")?,
            scaling,
            feedback: load::layout(c.can.feedback),
            expect: Some(expected_identity(&ids.drives, i)),
        });
    }
    let mut m = MasterConfig::new(axes);
    m.sensors = vec![SensorNodeConfig {
        node: node(c.can.force_sensor_node, "can.force_sensor_node")?,
        tpdo1_len: sensor::FORCE_TPDO1_LEN,
        expect: Some(expected_identity(&ids.force_sensor, 0)),
    }];
    m.cycle_period_us = (c.control.period_s * 1e6).round() as u32;
    m.producer_heartbeat_ms = c.can.heartbeat_producer_ms;
    m.heartbeat_timeout_ms = c.can.heartbeat_consumer_ms;
    m.tpdo_miss_limit = c.can.missed_tpdo_limit;
    m.sdo_timeout_ms = c.can.sdo_timeout_ms;
    m.boot_timeout_ms = c.can.startup_timeout_ms;
    m.check_rated_torque = true;
    m.reset = StartupReset::ResetCommunication;
    Ok(m)
}

/// Checks every PDO mapping the master will configure on the drives
/// against their EDS (`can.drive_eds`; none configured: no check).
pub fn check_eds(drive_eds: Option<&Path>, mc: &MasterConfig) -> Result<(), CanIoError> {
    let Some(path) = drive_eds else {
        return Ok(());
    };
    let eds = Eds::load(path).map_err(CanIoError::Eds)?;
    for a in &mc.axes {
        let rx = RPDO1_MAPPING.iter().map(|e| (*e, true));
        let tx = a
            .feedback
            .tpdo1_mapping()
            .iter()
            .chain(a.feedback.tpdo2_mapping())
            .map(|e| (*e, false));
        for (entry, rx) in rx.chain(tx) {
            eds.check_mapping(entry, rx).map_err(CanIoError::Eds)?;
        }
    }
    Ok(())
}

/// The servo-side fault of a CAN fault.
pub fn io_fault(f: &CanFault) -> IoFault {
    match *f {
        CanFault::TpdoMissing { node, .. } => IoFault::MissedFeedback { node: node.get() },
        CanFault::Emergency { node, emcy } => IoFault::DriveFault {
            node: node.get(),
            code: emcy.code,
        },
        // Seen in the statusword: the code is the statusword.
        CanFault::DriveFault { node, statusword } => IoFault::DriveFault {
            node: node.get(),
            code: statusword,
        },
        CanFault::HeartbeatLost { node }
        | CanFault::UnexpectedBootUp { node }
        | CanFault::ReconfigureFailed { node, .. }
        | CanFault::NotOperational { node, .. } => IoFault::Heartbeat { node: node.get() },
        // Out of the exchange like a node whose configuration failed.
        CanFault::WrongDevice(m) => IoFault::Heartbeat { node: m.node.get() },
        CanFault::BusOff { .. }
        | CanFault::ErrorPassive { .. }
        | CanFault::NoAck { .. }
        | CanFault::TxQueueFull { .. } => IoFault::Bus,
        CanFault::Transport { .. } => IoFault::Other,
    }
}

/// Counters of a run (printed at shutdown).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CanIoStats {
    pub cycles: u64,
    /// Axis-cycles and sensor-cycles without a fresh TPDO.
    pub stale_axis_cycles: u64,
    pub stale_sensor_cycles: u64,
    /// TPDOs that arrived after their cycle's deadline.
    pub late_tpdos: u64,
    /// Axis-cycles whose velocity was held rather than differenced across
    /// a missed or late TPDO.
    pub velocity_held: u64,
    /// CAN faults detected (each once).
    pub faults: u64,
    /// Faults that did not fit the pending queue.
    pub faults_dropped: u64,
    /// Rebooted nodes configured again in the cyclic exchange.
    pub reconfigured: u64,
}

/// What the drives are asked to do, from the servo's mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    /// Standby / Enabled: drives in Operation enabled.
    Run,
    /// Fault / SafeStop: drives still enabled for the damping phase, until
    /// this servo time (ns).
    Damping { until: u64 },
    /// After the damping phase, or at shutdown: drives disabled.
    Off,
    /// After an operator reset: fault reset and enable, until this servo
    /// time (ns).
    Recovering { until: u64 },
}

/// The servo's robot on CANopen drives. See the [module docs](self).
pub struct CanRobotIo {
    master: CanopenMaster,
    bus: TraceTap<Transport>,
    trace: Option<TraceThread>,
    simulated: bool,
    /// The nominal period, for the blocking phases outside the servo's cycles.
    period_ns: u64,
    wait_ns: u64,
    velocity_feedback: bool,
    safe_stop_ns: u64,
    cycle: u64,
    /// The servo's time in whole periods: the sum of the cycles' periods.
    servo_ns: u64,
    q: Vector2<f64>,
    qd: Vector2<f64>,
    fe: Vector2<f64>,
    /// `servo_ns` of each joint's last fresh position…
    fresh_ns: [u64; JOINTS],
    /// …and its SYNC (`cycle`).
    fresh_cycle: [u64; JOINTS],
    sync_ticked_drives: bool,
    prev_fresh: [bool; JOINTS],
    held: [u32; JOINTS],
    states: [Option<DriveState>; JOINTS],
    /// Since when (`servo_ns`) a drive wanted enabled is not.
    not_enabled_since: [Option<u64>; JOINTS],
    enable_reported: [bool; JOINTS],
    mode: ServoMode,
    phase: Phase,
    pending: [Option<IoFault>; PENDING],
    pending_len: usize,
    fault_log: [Option<(u64, CanFault)>; FAULT_LOG],
    fault_log_len: usize,
    stats: CanIoStats,
    iface: String,
    /// Start-up and enable went through.
    started: bool,
    torqued_off: bool,
}

fn ns_of_ms(ms: f64) -> u64 {
    (ms * 1e6).max(0.0) as u64
}

impl CanRobotIo {
    /// Opens the transport, runs the CANopen start-up and enables the
    /// drives. Blocking; call before the real-time loop.
    pub fn open(s: &CanIoSettings, options: &CanIoOptions) -> Result<CanRobotIo, CanIoError> {
        let transport = Transport::open(&s.transport).map_err(CanIoError::Transport)?;
        Self::with_transport(s, transport, options)
    }

    /// As [`open`](Self::open), on a bus the caller opened.
    pub fn with_transport(
        s: &CanIoSettings,
        transport: Transport,
        options: &CanIoOptions,
    ) -> Result<CanRobotIo, CanIoError> {
        let simulated = !matches!(transport, Transport::SocketCan(_));
        let iface = match (&transport, &s.transport) {
            (Transport::SocketCan(_), TransportSettings::SocketCan { interface }) => {
                interface.clone()
            }
            _ => "vcan0".to_string(),
        };
        let (bus, trace) = match &options.trace {
            None => (TraceTap::off(transport), None),
            Some(path) => {
                let (tap, thread) = TraceTap::to_file(transport, path, &iface, s.trace_cpu)
                    .map_err(|error| CanIoError::Trace {
                        path: path.clone(),
                        error,
                    })?;
                (tap, Some(thread))
            }
        };
        check_eds(s.drive_eds.as_deref(), &s.master)?;
        let master =
            CanopenMaster::new(&s.master).map_err(|e| CanIoError::Config(e.to_string()))?;
        let mut io = CanRobotIo {
            master,
            bus,
            trace,
            simulated,
            period_ns: s.period_ns,
            wait_ns: s.tpdo_wait_ns,
            velocity_feedback: s.velocity_feedback,
            safe_stop_ns: s.safe_stop_ns,
            cycle: 0,
            servo_ns: 0,
            q: Vector2::zeros(),
            qd: Vector2::zeros(),
            fe: Vector2::zeros(),
            fresh_ns: [0; JOINTS],
            fresh_cycle: [0; JOINTS],
            sync_ticked_drives: s.sync_ticked_drives,
            prev_fresh: [false; JOINTS],
            held: [0; JOINTS],
            states: [None; JOINTS],
            not_enabled_since: [None; JOINTS],
            enable_reported: [false; JOINTS],
            mode: ServoMode::Standby,
            phase: Phase::Run,
            pending: [None; PENDING],
            pending_len: 0,
            fault_log: [None; FAULT_LOG],
            fault_log_len: 0,
            stats: CanIoStats::default(),
            iface,
            started: false,
            torqued_off: false,
        };
        io.master
            .start_up(&mut io.bus)
            .map_err(CanIoError::Startup)?;
        io.enable_blocking(s.startup_timeout_ms)?;
        io.started = true;
        Ok(io)
    }

    /// Cycles at the servo period (ordinary sleep) until every drive is in
    /// Operation enabled and every node's feedback is fresh.
    ///
    /// A drive found in Fault is reset once: a servo that died left its
    /// drives faulted (their SYNC watchdog), and the new one comes up in
    /// Standby, so nothing moves before an explicit enable. A fault that
    /// comes back after that one reset is an error.
    fn enable_blocking(&mut self, timeout_ms: u32) -> Result<(), CanIoError> {
        self.master.enable();
        let period = std::time::Duration::from_nanos(self.period_ns);
        let start = std::time::Instant::now();
        let mut next = start;
        let mut reset_tried = false;
        loop {
            let now = MonoTime::now();
            let r = self
                .master
                .begin_cycle(&mut self.bus, now, now.add_nanos(self.wait_ns));
            let resettable =
                |f: &CanFault| !reset_tried && matches!(f, CanFault::DriveFault { .. });
            if let Some(f) = r.faults.iter().find(|f| !resettable(f)) {
                return Err(CanIoError::Fault(*f));
            }
            if !r.faults.is_empty() {
                for f in r.faults.iter() {
                    eprintln!("mbfc servo: CAN start-up: {f}: found in Fault, reset once");
                }
                reset_tried = true;
                self.master.fault_reset();
            }
            self.servo_ns += self.period_ns;
            self.absorb(&r);
            self.enable_reset_axes();
            let c = self.master.end_cycle(&mut self.bus, &[0.0; MAX_AXES]);
            if let Some(f) = c.fault {
                return Err(CanIoError::Fault(f));
            }
            let ready = r.all_enabled() && r.all_fresh() && r.sensors().iter().all(|s| s.fresh);
            if ready {
                self.qd = Vector2::zeros();
                self.stats = CanIoStats::default();
                return Ok(());
            }
            if start.elapsed().as_millis() > u128::from(timeout_ms) {
                let (node, detail) = r
                    .axes()
                    .iter()
                    .find(|a| a.state != Some(DriveState::OperationEnabled) || !a.fresh)
                    .map(|a| {
                        let detail = match (a.fresh, a.state) {
                            (false, _) => "no feedback (TPDO1)".to_string(),
                            (true, Some(s)) => {
                                format!("still {s} (statusword {:#06x})", a.statusword)
                            }
                            (true, None) => format!("statusword {:#06x}", a.statusword),
                        };
                        (a.node, detail)
                    })
                    .or_else(|| {
                        r.sensors()
                            .iter()
                            .find(|s| !s.fresh)
                            .map(|s| (s.node, "no force-sensor TPDO1".to_string()))
                    })
                    .unwrap_or((r.axes()[0].node, "not ready".to_string()));
                return Err(CanIoError::Enable { node, detail });
            }
            next += period;
            if let Some(d) = next.checked_duration_since(std::time::Instant::now()) {
                std::thread::sleep(d);
            }
        }
    }

    /// A fault reset ends with the axis' goal Disabled: enable each such
    /// axis again once it is out of Fault.
    fn enable_reset_axes(&mut self) {
        for i in 0..JOINTS {
            if self.master.goal(i) == Some(Goal::Disabled)
                && !self.states[i].is_some_and(|s| s.is_fault())
            {
                self.master.set_goal(i, Goal::Enabled);
            }
        }
    }

    /// Takes the feedback of a cycle into the sensor values.
    fn absorb(&mut self, r: &CycleResult) {
        self.cycle += 1;
        self.stats.cycles += 1;
        self.stats.late_tpdos += u64::from(r.late_tpdos);
        if r.reconfigured.is_some() {
            self.stats.reconfigured += 1;
        }
        for (i, a) in r.axes().iter().enumerate().take(JOINTS) {
            self.states[i] = a.state;
            let prev_fresh = std::mem::replace(&mut self.prev_fresh[i], a.fresh);
            if !a.fresh {
                self.stats.stale_axis_cycles += 1;
                continue;
            }

            let q = a.position_rad;
            // Difference positions only between two clean cycles: after a
            // missed or late TPDO the sample that counts as fresh may answer
            // an earlier SYNC, and a difference across it is off by a factor
            // (½, then 2): hold the velocity instead, for a cycle or two.
            let clean = prev_fresh && a.late_tpdos == 0;
            match a.velocity_rad_s {
                Some(v) if self.velocity_feedback => self.qd[i] = v,
                _ if clean || self.held[i] >= MAX_HELD_VELOCITY => {
                    let dt_ns = if self.sync_ticked_drives {
                        self.cycle.saturating_sub(self.fresh_cycle[i]).max(1) * self.period_ns
                    } else {
                        self.servo_ns.saturating_sub(self.fresh_ns[i]).max(1)
                    };
                    self.qd[i] = (q - self.q[i]) / (dt_ns as f64 * 1e-9);
                    self.held[i] = 0;
                }
                _ => {
                    self.held[i] += 1;
                    self.stats.velocity_held += 1;
                }
            }
            self.q[i] = q;
            self.fresh_ns[i] = self.servo_ns;
            self.fresh_cycle[i] = self.cycle;
        }
        match r.sensors().first() {
            Some(s) if s.fresh => {
                let (fx, fy) = sensor::decode_force(&s.data);
                self.fe = Vector2::new(fx, fy);
            }
            _ => self.stats.stale_sensor_cycles += 1,
        }
    }

    fn push_fault(&mut self, f: CanFault) {
        self.stats.faults += 1;
        if self.fault_log_len < FAULT_LOG {
            self.fault_log[self.fault_log_len] = Some((self.cycle, f));
            self.fault_log_len += 1;
        }
        self.push_io_fault(io_fault(&f));
    }

    fn push_io_fault(&mut self, f: IoFault) {
        if self.pending[..self.pending_len].contains(&Some(f)) {
            return;
        }
        if self.pending_len < PENDING {
            self.pending[self.pending_len] = Some(f);
            self.pending_len += 1;
        } else {
            self.stats.faults_dropped += 1;
        }
    }

    fn pop_fault(&mut self) -> Option<IoFault> {
        if self.pending_len == 0 {
            return None;
        }
        let f = self.pending[0];
        self.pending.copy_within(1..self.pending_len, 0);
        self.pending_len -= 1;
        self.pending[self.pending_len] = None;
        f
    }

    /// The drive goals of this cycle from the phase; enable watchdog.
    fn supervise(&mut self, now: MonoTime) {
        match self.phase {
            Phase::Run => {
                for i in 0..JOINTS {
                    match self.states[i] {
                        Some(DriveState::OperationEnabled) => {
                            self.not_enabled_since[i] = None;
                            self.enable_reported[i] = false;
                        }
                        // The master reports faults itself.
                        Some(s) if s.is_fault() => {}
                        _ => {
                            let since = *self.not_enabled_since[i].get_or_insert(self.servo_ns);
                            if self.servo_ns - since > ns_of_ms(ENABLE_GRACE_MS as f64)
                                && !self.enable_reported[i]
                            {
                                self.enable_reported[i] = true;
                                if let Some(node) = self.master.node(i) {
                                    self.push_io_fault(IoFault::DriveFault {
                                        node: node.get(),
                                        code: 0,
                                    });
                                }
                            }
                        }
                    }
                }
            }
            Phase::Damping { until } => {
                if self.servo_ns >= until {
                    self.master.disable();
                    self.phase = Phase::Off;
                }
            }
            Phase::Off => {}
            Phase::Recovering { until } => {
                let all_enabled = self
                    .states
                    .iter()
                    .all(|s| *s == Some(DriveState::OperationEnabled));
                self.enable_reset_axes();
                // A rebooted drive still being configured is not late yet.
                if all_enabled || (self.servo_ns >= until && !self.master.is_reconfiguring()) {
                    self.master.rearm(now);
                    self.not_enabled_since = [None; JOINTS];
                    self.enable_reported = [false; JOINTS];
                    self.phase = Phase::Run;
                }
            }
        }
    }

    /// Counters so far.
    pub fn stats(&self) -> CanIoStats {
        self.stats
    }

    /// The CAN faults detected so far (at most 32), with their cycle.
    pub fn fault_log(&self) -> impl Iterator<Item = &(u64, CanFault)> {
        self.fault_log[..self.fault_log_len].iter().flatten()
    }

    /// The last drive states seen.
    pub fn drive_states(&self) -> [Option<DriveState>; JOINTS] {
        self.states
    }

    /// The name frames are traced under.
    pub fn interface_name(&self) -> &str {
        &self.iface
    }

    fn report(&mut self) {
        let s = self.stats;
        if self.started {
            self.report_stats(s);
        }
        if let Some(t) = self.trace.take()
            && let Some(sum) = t.finish()
        {
            eprintln!(
                "mbfc servo: CAN trace: {} frames written to {}, {} dropped{}",
                sum.frames,
                sum.path.display(),
                sum.dropped,
                sum.error
                    .map(|e| format!(" (write error: {e})"))
                    .unwrap_or_default()
            );
        }
    }

    fn report_stats(&self, s: CanIoStats) {
        eprintln!(
            "mbfc servo: CAN: {} cycles; feedback missing in {} axis-cycles and {} \
             sensor-cycles; {} late TPDOs; velocity held in {} axis-cycles; {} faults; \
             rebooted nodes configured again: {}",
            s.cycles,
            s.stale_axis_cycles,
            s.stale_sensor_cycles,
            s.late_tpdos,
            s.velocity_held,
            s.faults,
            s.reconfigured
        );
        if let Transport::Udp(b) = self.bus.inner() {
            eprintln!(
                "mbfc servo: CAN: {} datagrams from addresses other than the peer {} ignored",
                b.stats().rx_foreign,
                b.peer_addr()
            );
        }
        for (cycle, f) in self.fault_log() {
            eprintln!("mbfc servo: CAN: cycle {cycle}: {f}");
        }
    }
}

impl RobotIo<2, 2> for CanRobotIo {
    fn name(&self) -> &'static str {
        "can"
    }

    /// The emulated bus (and any non-SocketCAN transport) is simulation.
    fn simulated(&self) -> bool {
        self.simulated
    }

    fn read(&mut self, cycle: &Cycle) -> Result<Sensors<2, 2>, IoFault> {
        let now = MonoTime::from_nanos(cycle.now_ns);
        self.servo_ns += cycle.period_ns;
        let r = self
            .master
            .begin_cycle(&mut self.bus, now, now.add_nanos(self.wait_ns));
        for f in r.faults.iter() {
            self.push_fault(*f);
        }
        self.absorb(&r);
        self.supervise(now);
        if let Some(f) = self.pop_fault() {
            return Err(f);
        }
        Ok(Sensors {
            // The drives sampled on this cycle's SYNC.
            sampled_ns: cycle.now_ns,
            q: self.q,
            qd: self.qd,
            fe: self.fe,
            energy_j: f64::NAN,
        })
    }

    fn write(&mut self, _cycle: &Cycle, cmd: &Actuation<2, 2>) -> Result<(), IoFault> {
        let mut torques = [0.0; MAX_AXES];
        if matches!(self.phase, Phase::Run | Phase::Damping { .. }) {
            torques[0] = cmd.tau[0];
            torques[1] = cmd.tau[1];
        }
        let c = self.master.end_cycle(&mut self.bus, &torques);
        if let Some(f) = c.fault {
            self.push_fault(f);
        }
        Ok(())
    }

    fn set_mode(&mut self, mode: ServoMode) {
        let from = self.mode;
        self.mode = mode;
        match mode {
            ServoMode::Standby | ServoMode::Enabled => {
                if matches!(from, ServoMode::Fault | ServoMode::SafeStop) {
                    // The operator reset the fault: so do the drives.
                    self.pending = [None; PENDING];
                    self.pending_len = 0;
                    self.master.enable();
                    self.master.fault_reset();
                    self.phase = Phase::Recovering {
                        until: self.servo_ns + ns_of_ms(RECOVERY_MS as f64),
                    };
                } else if self.phase == Phase::Off {
                    self.master.enable();
                    self.phase = Phase::Run;
                }
            }
            ServoMode::Fault | ServoMode::SafeStop => {
                if !matches!(self.phase, Phase::Damping { .. } | Phase::Off) {
                    self.phase = Phase::Damping {
                        until: self.servo_ns + self.safe_stop_ns,
                    };
                }
            }
            ServoMode::Off => {}
        }
    }

    fn foreign_datagrams(&self) -> Option<u64> {
        self.udp_foreign()
    }

    fn torque_off(&mut self) {
        // After the real-time loop: blocking is fine here.
        self.torqued_off = true;
        self.phase = Phase::Off;
        self.master.disable();
        let period = std::time::Duration::from_nanos(self.period_ns);
        for _ in 0..100 {
            let now = MonoTime::now();
            let r = self
                .master
                .begin_cycle(&mut self.bus, now, now.add_nanos(self.wait_ns));
            self.master.end_cycle(&mut self.bus, &[0.0; MAX_AXES]);
            let off = r
                .axes()
                .iter()
                .all(|a| a.state != Some(DriveState::OperationEnabled));
            if off || r.axes().iter().all(|a| !a.fresh) {
                break;
            }
            std::thread::sleep(period);
        }
        let _ = self.master.shutdown(&mut self.bus);
    }
}

impl CanRobotIo {
    fn udp_foreign(&self) -> Option<u64> {
        match self.bus.inner() {
            Transport::Udp(b) => Some(b.stats().rx_foreign),
            _ => None,
        }
    }
}

impl Drop for CanRobotIo {
    fn drop(&mut self) {
        if self.started && !self.torqued_off {
            self.torque_off();
        }
        self.report();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped_eds() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/eds/mbfc-virtual-drive.eds")
    }

    fn config(eds: &Path, feedback: mbfc_config::CanFeedback) -> Config {
        let mut c = Config::default();
        c.can.drive_eds = eds.to_string_lossy().into_owned();
        c.can.feedback = feedback;
        c
    }

    /// The shipped EDS with one line of one object's section replaced.
    fn edited(tag: &str, section: &str, key: &str, value: &str) -> PathBuf {
        let text = std::fs::read_to_string(shipped_eds()).unwrap();
        let mut out = String::new();
        let mut inside = false;
        for line in text.lines() {
            if line.starts_with('[') {
                inside = line == format!("[{section}]");
            }
            if inside && line.starts_with(&format!("{key}=")) {
                out.push_str(&format!("{key}={value}\r\n"));
            } else {
                out.push_str(line);
                out.push_str("\r\n");
            }
        }
        let path = std::env::temp_dir().join(format!("mbfc-eds-{tag}-{}.eds", std::process::id()));
        std::fs::write(&path, out).unwrap();
        path
    }

    fn check(path: &Path, feedback: mbfc_config::CanFeedback) -> Result<(), CanIoError> {
        let s = CanIoSettings::from_config(&config(path, feedback)).unwrap();
        check_eds(s.drive_eds.as_deref(), &s.master)
    }

    #[test]
    fn the_configured_pdo_mappings_are_checked_against_the_drives_eds() {
        use mbfc_config::CanFeedback::{Torque, Velocity};
        check(&shipped_eds(), Torque).unwrap();
        check(&shipped_eds(), Velocity).unwrap();
        for (tag, section, key, value, object, feedback) in [
            ("unmappable", "6077", "PDOMapping", "0", "0x6077:00", Torque),
            ("size", "6064", "DataType", "0x0006", "0x6064:00", Torque),
            ("direction", "6071", "AccessType", "ro", "0x6071:00", Torque),
            ("velocity", "606C", "PDOMapping", "0", "0x606c:00", Velocity),
        ] {
            let path = edited(tag, section, key, value);
            let e = check(&path, feedback).unwrap_err().to_string();
            let _ = std::fs::remove_file(&path);
            assert!(e.contains(&path.display().to_string()), "{tag}: {e}");
            assert!(e.contains(object), "{tag}: {e}");
        }
        let missing = Path::new("/nonexistent/drive.eds");
        let e = check(missing, Torque).unwrap_err().to_string();
        assert!(e.contains("/nonexistent/drive.eds"), "{e}");
        // No EDS configured: nothing to check.
        let s = CanIoSettings::from_config(&Config::default()).unwrap();
        assert_eq!(s.drive_eds, None);
        check_eds(None, &s.master).unwrap();
    }
}
