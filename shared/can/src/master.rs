//! The CANopen master for up to [`MAX_AXES`] CiA 402 torque-mode axes.
//!
//! Two phases:
//! 1. [`CanopenMaster::start_up`] (blocking, before the RT loop): NMT reset
//!    communication, wait for boot-ups, configure every drive by SDO (mode
//!    10 = cyclic synchronous torque, RPDO1/TPDO1(/TPDO2) mappings, SYNC
//!    period, producer heartbeat), verify mode and rated torque, NMT start,
//!    wait until every drive reports operational.
//! 2. Every servo period, allocation-free, in two halves so the controller
//!    can run between them: [`CanopenMaster::begin_cycle`] sends SYNC,
//!    collects the TPDOs until a deadline, decodes feedback and detects
//!    faults; [`CanopenMaster::end_cycle`] steps each axis' CiA 402
//!    [`Sequencer`] and sends the RPDOs with the torques computed from that
//!    feedback. The drives apply an RPDO on the *next* SYNC (transmission
//!    type 1), so a torque passed to `end_cycle` k acts from SYNC k+1 on:
//!    one cycle of latency, as on real drives. [`CanopenMaster::cycle`] is
//!    both halves with torques known in advance (tests, tools).
//!
//! Besides the drives the master can monitor *sensor nodes*
//! ([`SensorNodeConfig`]): CANopen devices that are not drives (a force
//! sensor) and send one TPDO per SYNC. They are started, watched (missing
//! TPDOs, heartbeat, boot-up, EMCY) and waited for like the axes; their
//! TPDO1 payload is handed out raw ([`SensorFeedback`]).

use std::fmt;
use std::time::Duration;

use crate::canopen::sdo::{SdoData, SdoResponse, SdoValue};
use crate::canopen::{
    CobKind, Emergency, HeartbeatConsumer, HeartbeatEvent, NmtCommand, NmtState, NodeId, SdoClient,
    SdoError, SyncProducer, classify, cob,
};
use crate::cia402::{DriveState, Goal, Sequencer};
use crate::frame::CanFrame;
use crate::od;
use crate::pdo::{self, FeedbackLayout, RPDO1_MAPPING};
use crate::time::MonoTime;
use crate::transport::{BusName, CanBus, CanError};
use crate::units::{AxisScaling, UnitsError};

/// Axes per master (per bus). Classic CAN at 1 Mbit/s and 1 kHz carries
/// about two to four torque-mode axes (see [`crate::busload`]).
pub const MAX_AXES: usize = 4;

/// Sensor nodes per master.
pub const MAX_SENSORS: usize = 2;

/// Frames read before SYNC at most (stale frames from the previous cycle).
const MAX_DRAIN: usize = 64;

/// A monitored node that is not a drive (see the [module docs](self)).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SensorNodeConfig {
    pub node: NodeId,
    /// TPDO1 payload bytes (1..=8); shorter frames are ignored.
    pub tpdo1_len: u8,
}

/// One axis (one drive node).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AxisConfig {
    pub node: NodeId,
    pub scaling: AxisScaling,
    pub feedback: FeedbackLayout,
}

/// NMT command the start-up begins with.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum StartupReset {
    /// Reset communication (PDO configuration back to defaults); waits for
    /// the boot-ups.
    #[default]
    ResetCommunication,
    /// Reset node (application parameters too); waits for the boot-ups.
    ResetNode,
    /// No reset: just enter pre-operational (drives already booted).
    None,
}

/// Master configuration (filled from the mbfc config by the caller).
#[derive(Clone, Debug, PartialEq)]
pub struct MasterConfig {
    /// 1..=MAX_AXES axes; their order is the order of `torques` and feedback.
    pub axes: Vec<AxisConfig>,
    /// 0..=MAX_SENSORS sensor nodes, in the order of [`CycleResult::sensors`].
    pub sensors: Vec<SensorNodeConfig>,
    /// Servo period written to 0x1006 (µs).
    pub cycle_period_us: u32,
    /// Producer heartbeat written to each drive's 0x1017 (ms; 0 = off).
    pub producer_heartbeat_ms: u16,
    /// Master-side heartbeat consumer timeout (ms; 0 = no loss detection).
    pub heartbeat_timeout_ms: u16,
    /// Consecutive cycles without a TPDO before [`CanFault::TpdoMissing`].
    pub tpdo_miss_limit: u16,
    /// SYNC counter overflow (0 = SYNC without counter).
    pub sync_counter_overflow: u8,
    /// Per-SDO timeout during start-up (ms).
    pub sdo_timeout_ms: u32,
    /// Boot-up and operational wait during start-up (ms).
    pub boot_timeout_ms: u32,
    /// Read 0x6076 and refuse to start if it differs from the configured
    /// rated torque (a wrong scaling would silently scale every force).
    pub check_rated_torque: bool,
    /// First NMT command of the start-up.
    pub reset: StartupReset,
}

impl MasterConfig {
    /// Defaults for 1 kHz: heartbeat 50 ms / timeout 150 ms, 3 missed TPDOs.
    pub fn new(axes: Vec<AxisConfig>) -> MasterConfig {
        MasterConfig {
            axes,
            sensors: Vec::new(),
            cycle_period_us: 1000,
            producer_heartbeat_ms: 50,
            heartbeat_timeout_ms: 150,
            tpdo_miss_limit: 3,
            sync_counter_overflow: 0,
            sdo_timeout_ms: 100,
            boot_timeout_ms: 2000,
            check_rated_torque: true,
            reset: StartupReset::ResetCommunication,
        }
    }
}

/// Invalid master configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ConfigError {
    NoAxes,
    TooManyAxes {
        count: usize,
    },
    TooManySensors {
        count: usize,
    },
    /// A sensor node's TPDO1 length outside 1..=8.
    SensorTpdoLength {
        node: NodeId,
        len: u8,
    },
    DuplicateNode {
        node: NodeId,
    },
    Scaling {
        node: NodeId,
        error: UnitsError,
    },
    ZeroCyclePeriod,
    ZeroMissLimit,
    /// The consumer timeout must exceed the producer period (CiA 301
    /// practice: at least 1.5×), or every jittered heartbeat is a "loss".
    HeartbeatTimeout {
        producer_ms: u16,
        timeout_ms: u16,
    },
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ConfigError::NoAxes => write!(f, "CANopen master: no axes configured"),
            ConfigError::TooManyAxes { count } => {
                write!(
                    f,
                    "CANopen master: {count} axes, at most {MAX_AXES} per bus"
                )
            }
            ConfigError::TooManySensors { count } => write!(
                f,
                "CANopen master: {count} sensor nodes, at most {MAX_SENSORS} per bus"
            ),
            ConfigError::SensorTpdoLength { node, len } => write!(
                f,
                "CANopen master: {node}: sensor TPDO1 length {len} must be 1 to 8 bytes"
            ),
            ConfigError::DuplicateNode { node } => {
                write!(f, "CANopen master: {node} configured twice")
            }
            ConfigError::Scaling { node, error } => write!(f, "CANopen master: {node}: {error}"),
            ConfigError::ZeroCyclePeriod => write!(f, "CANopen master: cycle period must be > 0"),
            ConfigError::ZeroMissLimit => {
                write!(f, "CANopen master: TPDO miss limit must be at least 1")
            }
            ConfigError::HeartbeatTimeout {
                producer_ms,
                timeout_ms,
            } => write!(
                f,
                "CANopen master: heartbeat timeout {timeout_ms} ms must exceed the producer \
                 period {producer_ms} ms (use at least 1.5×)"
            ),
        }
    }
}

impl std::error::Error for ConfigError {}

/// Why the start-up failed.
#[derive(Debug)]
pub enum StartupError {
    /// The bus failed (or reported bus-off/error passive/no-ack).
    Bus(CanError),
    /// No boot-up message within the boot timeout.
    BootUpTimeout { node: NodeId },
    /// An SDO failed (names node and object).
    Sdo(SdoError),
    /// The drive does not report mode 10 after it was set.
    ModeNotAccepted { node: NodeId, display: i8 },
    /// 0x6076 differs from the configured rated torque.
    RatedTorqueMismatch {
        node: NodeId,
        configured_mnm: u32,
        drive_mnm: u32,
    },
    /// The drive did not report operational after NMT start.
    NotOperational {
        node: NodeId,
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

/// A fault detected in a cycle. Node faults carry the node id.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CanFault {
    /// No (complete) TPDO set for `cycles` consecutive cycles. Reported once
    /// when the limit is reached; the axis' torque is zeroed until TPDOs
    /// return.
    TpdoMissing { node: NodeId, cycles: u16 },
    /// An EMCY with a non-zero error code.
    Emergency { node: NodeId, emcy: Emergency },
    /// The node's heartbeat stopped.
    HeartbeatLost { node: NodeId },
    /// A boot-up the master did not ask for (the node rebooted and lost its
    /// configuration).
    UnexpectedBootUp { node: NodeId },
    /// The node reports an NMT state other than operational.
    NotOperational { node: NodeId, state: NmtState },
    /// The drive entered Fault reaction active / Fault.
    DriveFault { node: NodeId, statusword: u16 },
    /// Configuring a rebooted node again failed; it stays unconfigured
    /// until the next fault reset tries again.
    ReconfigureFailed { node: NodeId, error: SdoError },
    /// Bus-off.
    BusOff { bus: BusName },
    /// Error passive.
    ErrorPassive { bus: BusName },
    /// Transmissions are not acknowledged.
    NoAck { bus: BusName },
    /// The transmit queue is full (frames lost).
    TxQueueFull { bus: BusName },
    /// Any other transport error (errno if any).
    Transport {
        bus: BusName,
        op: &'static str,
        errno: Option<i32>,
    },
}

impl CanFault {
    /// The node concerned, for node faults.
    pub fn node(&self) -> Option<NodeId> {
        match *self {
            CanFault::TpdoMissing { node, .. }
            | CanFault::Emergency { node, .. }
            | CanFault::HeartbeatLost { node }
            | CanFault::UnexpectedBootUp { node }
            | CanFault::NotOperational { node, .. }
            | CanFault::DriveFault { node, .. }
            | CanFault::ReconfigureFailed { node, .. } => Some(node),
            _ => None,
        }
    }

    fn from_can_error(e: &CanError) -> CanFault {
        match e {
            CanError::BusOff { bus, .. } => CanFault::BusOff { bus: *bus },
            CanError::ErrorPassive { bus, .. } => CanFault::ErrorPassive { bus: *bus },
            CanError::NoAck { bus, .. } => CanFault::NoAck { bus: *bus },
            CanError::TxQueueFull { bus } => CanFault::TxQueueFull { bus: *bus },
            CanError::Io { bus, op, source } => CanFault::Transport {
                bus: *bus,
                op,
                errno: source.raw_os_error(),
            },
            CanError::Unavailable { bus, os_error, .. } => CanFault::Transport {
                bus: *bus,
                op: "open",
                errno: *os_error,
            },
            CanError::InvalidFrame { bus, .. } => CanFault::Transport {
                bus: *bus,
                op: "encode frame",
                errno: None,
            },
        }
    }
}

impl fmt::Display for CanFault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CanFault::TpdoMissing { node, cycles } => {
                write!(f, "{node}: no TPDO for {cycles} consecutive cycles")
            }
            CanFault::Emergency { emcy, .. } => write!(f, "{emcy}"),
            CanFault::HeartbeatLost { node } => write!(f, "{node}: heartbeat lost"),
            CanFault::UnexpectedBootUp { node } => {
                write!(
                    f,
                    "{node}: unexpected boot-up (it rebooted and lost its configuration)"
                )
            }
            CanFault::NotOperational { node, state } => {
                write!(f, "{node}: NMT state {state}, expected operational")
            }
            CanFault::DriveFault { node, statusword } => match DriveState::decode(*statusword) {
                Some(s) => write!(f, "{node}: drive fault ({s}, statusword {statusword:#06x})"),
                None => write!(f, "{node}: drive fault (statusword {statusword:#06x})"),
            },
            CanFault::ReconfigureFailed { node, error } => {
                write!(
                    f,
                    "{node}: configuring it again after its reboot failed: {error}"
                )
            }
            CanFault::BusOff { bus } => write!(f, "{bus}: bus-off"),
            CanFault::ErrorPassive { bus } => write!(f, "{bus}: error passive"),
            CanFault::NoAck { bus } => write!(f, "{bus}: frames not acknowledged"),
            CanFault::TxQueueFull { bus } => write!(f, "{bus}: transmit queue full"),
            CanFault::Transport { bus, op, errno } => match errno {
                Some(e) => write!(
                    f,
                    "{bus}: {op} failed: {}",
                    std::io::Error::from_raw_os_error(*e)
                ),
                None => write!(f, "{bus}: {op} failed"),
            },
        }
    }
}

/// Faults of one cycle (fixed capacity; overflow is counted).
#[derive(Clone, Copy, Debug, Default)]
pub struct FaultList {
    items: [Option<CanFault>; FaultList::CAPACITY],
    len: usize,
    dropped: u16,
}

impl FaultList {
    /// Faults kept per cycle.
    pub const CAPACITY: usize = 16;

    fn push(&mut self, f: CanFault) {
        if self.len < Self::CAPACITY {
            self.items[self.len] = Some(f);
            self.len += 1;
        } else {
            self.dropped = self.dropped.saturating_add(1);
        }
    }

    /// The faults, in detection order.
    pub fn iter(&self) -> impl Iterator<Item = &CanFault> {
        self.items[..self.len].iter().flatten()
    }

    /// Number of faults kept.
    pub fn len(&self) -> usize {
        self.len
    }

    /// No fault this cycle.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Faults that did not fit.
    pub fn dropped(&self) -> u16 {
        self.dropped
    }
}

/// Feedback and command of one axis after a cycle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AxisFeedback {
    pub node: NodeId,
    /// Latest statusword (0 before the first TPDO).
    pub statusword: u16,
    pub state: Option<DriveState>,
    /// Joint angle (rad).
    pub position_rad: f64,
    /// Joint velocity (rad/s), with [`FeedbackLayout::Velocity`].
    pub velocity_rad_s: Option<f64>,
    /// Joint torque actual (N·m), with [`FeedbackLayout::Torque`].
    pub torque_nm: Option<f64>,
    /// All TPDOs of this axis arrived in this cycle.
    pub fresh: bool,
    /// Consecutive cycles without a complete TPDO set.
    pub missed_cycles: u16,
    /// This axis' TPDOs that arrived after the previous cycle's deadline
    /// (read before this cycle's SYNC). After such a cycle the first TPDO
    /// that follows a SYNC may still be the answer to an earlier SYNC.
    pub late_tpdos: u16,
    /// Controlword sent this cycle.
    pub controlword: u16,
    /// Target torque sent this cycle (‰ of rated torque).
    pub target_torque_permille: i16,
}

/// The latest TPDO1 of a sensor node after a cycle.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SensorFeedback {
    pub node: NodeId,
    /// Payload of the latest TPDO1 (zeros before the first).
    pub data: [u8; 8],
    /// The TPDO1 arrived in this cycle.
    pub fresh: bool,
    /// Consecutive cycles without it.
    pub missed_cycles: u16,
}

/// Controlwords and target torques one [`CanopenMaster::end_cycle`] sent.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Commands {
    pub controlwords: [u16; MAX_AXES],
    pub target_torque_permille: [i16; MAX_AXES],
    /// A send or flush that failed (the first of the cycle).
    pub fault: Option<CanFault>,
}

/// What one cycle saw and did.
#[derive(Clone, Copy, Debug)]
pub struct CycleResult {
    axes: [AxisFeedback; MAX_AXES],
    n_axes: usize,
    sensors: [SensorFeedback; MAX_SENSORS],
    n_sensors: usize,
    /// Faults detected in this cycle (each reported once, on detection).
    pub faults: FaultList,
    /// Frames received in this cycle.
    pub frames_received: u16,
    /// TPDOs that arrived after the previous cycle's deadline.
    pub late_tpdos: u16,
    /// A rebooted node whose configuration was completed in this cycle
    /// (NMT start sent): it is back in the exchange.
    pub reconfigured: Option<NodeId>,
}

impl CycleResult {
    /// Per-axis feedback, in configuration order.
    pub fn axes(&self) -> &[AxisFeedback] {
        &self.axes[..self.n_axes]
    }

    /// Per-sensor-node feedback, in configuration order.
    pub fn sensors(&self) -> &[SensorFeedback] {
        &self.sensors[..self.n_sensors]
    }

    /// All axes delivered fresh TPDOs.
    pub fn all_fresh(&self) -> bool {
        self.axes().iter().all(|a| a.fresh)
    }

    /// All axes report Operation enabled.
    pub fn all_enabled(&self) -> bool {
        self.axes()
            .iter()
            .all(|a| a.state == Some(DriveState::OperationEnabled))
    }
}

/// One SDO of the start-up sequence.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SdoStep {
    /// Expedited download.
    Write {
        index: u16,
        sub: u8,
        value: SdoValue,
    },
    /// Upload and check.
    Read {
        index: u16,
        sub: u8,
        check: ReadCheck,
    },
}

/// Checks of uploaded values.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ReadCheck {
    /// Modes of operation display must equal this.
    Mode(i8),
    /// Motor rated torque (mN·m) must equal this.
    RatedTorque(u32),
}

/// The start-up SDO sequence of one axis (fixed capacity).
#[derive(Clone, Copy, Debug)]
pub struct StartupPlan {
    steps: [Option<SdoStep>; StartupPlan::CAPACITY],
    len: usize,
}

impl StartupPlan {
    const CAPACITY: usize = 64;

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

#[derive(Clone, Copy, Debug)]
struct Axis {
    cfg: AxisConfig,
    seq: Sequencer,
    hb: HeartbeatConsumer,
    statusword: u16,
    position: i32,
    velocity: i32,
    torque: i16,
    got: u8,
    need: u8,
    missed: u16,
    late: u16,
    miss_reported: bool,
    fault_reported: bool,
    booted: bool,
    config: ConfigState,
    cw: u16,
    target: i16,
}

#[derive(Clone, Copy, Debug)]
struct Sensor {
    cfg: SensorNodeConfig,
    hb: HeartbeatConsumer,
    data: [u8; 8],
    got: bool,
    missed: u16,
    miss_reported: bool,
    booted: bool,
    config: ConfigState,
}

/// Where a node stands with its configuration after a reboot nobody asked for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum ConfigState {
    /// Configured (by the start-up, or again after its reboot).
    Done,
    /// Rebooted unasked: to be configured again in the cyclic exchange.
    Pending,
    /// Being configured again now (the master's `reconfig`).
    Running,
    /// That configuration failed: tried again on the next fault reset.
    Failed,
}

impl ConfigState {
    /// Rebooted and not configured yet: its NMT state and heartbeat are not
    /// faults of their own meanwhile.
    fn in_progress(self) -> bool {
        matches!(self, ConfigState::Pending | ConfigState::Running)
    }
}

/// The CANopen master. See the [module docs](self).
#[derive(Debug)]
pub struct CanopenMaster {
    axes: [Option<Axis>; MAX_AXES],
    n: usize,
    sensors: [Option<Sensor>; MAX_SENSORS],
    n_sensors: usize,
    cycle_period_us: u32,
    producer_hb_ms: u16,
    miss_limit: u16,
    sdo_timeout: Duration,
    boot_timeout: Duration,
    check_rated_torque: bool,
    reset: StartupReset,
    sync: SyncProducer,
    started: bool,
    cycles: u64,
    /// The rebooted node being configured again, one SDO per cycle.
    reconfig: Option<Reconfigure>,
}

/// Configuring a rebooted node inside the cyclic exchange (what CiA 302
/// calls booting a slave): its start-up plan, one SDO per cycle, then NMT
/// start. Fixed size, so the RT loop can run it.
#[derive(Clone, Copy, Debug)]
struct Reconfigure {
    client: SdoClient,
    plan: StartupPlan,
    next: usize,
    /// A failure seen in the frame handler, reported by the bookkeeping.
    failed: Option<SdoError>,
}

impl CanopenMaster {
    /// Validates the configuration; allocates nothing afterwards.
    pub fn new(config: &MasterConfig) -> Result<CanopenMaster, ConfigError> {
        if config.axes.is_empty() {
            return Err(ConfigError::NoAxes);
        }
        if config.axes.len() > MAX_AXES {
            return Err(ConfigError::TooManyAxes {
                count: config.axes.len(),
            });
        }
        if config.cycle_period_us == 0 {
            return Err(ConfigError::ZeroCyclePeriod);
        }
        if config.tpdo_miss_limit == 0 {
            return Err(ConfigError::ZeroMissLimit);
        }
        let (producer_ms, mut timeout_ms) =
            (config.producer_heartbeat_ms, config.heartbeat_timeout_ms);
        if producer_ms == 0 {
            // Drives will not send heartbeats: nothing to monitor.
            timeout_ms = 0;
        } else if timeout_ms != 0 && u32::from(timeout_ms) * 2 < u32::from(producer_ms) * 3 {
            return Err(ConfigError::HeartbeatTimeout {
                producer_ms,
                timeout_ms,
            });
        }
        if config.sensors.len() > MAX_SENSORS {
            return Err(ConfigError::TooManySensors {
                count: config.sensors.len(),
            });
        }
        let mut sensors = [None; MAX_SENSORS];
        for (i, c) in config.sensors.iter().enumerate() {
            if config.axes.iter().any(|a| a.node == c.node)
                || config.sensors[..i].iter().any(|b| b.node == c.node)
            {
                return Err(ConfigError::DuplicateNode { node: c.node });
            }
            if !(1..=8).contains(&c.tpdo1_len) {
                return Err(ConfigError::SensorTpdoLength {
                    node: c.node,
                    len: c.tpdo1_len,
                });
            }
            sensors[i] = Some(Sensor {
                cfg: *c,
                hb: HeartbeatConsumer::new(c.node, timeout_ms),
                data: [0; 8],
                got: false,
                missed: 0,
                miss_reported: false,
                booted: false,
                config: ConfigState::Done,
            });
        }
        let mut axes = [None; MAX_AXES];
        for (i, a) in config.axes.iter().enumerate() {
            if config.axes[..i].iter().any(|b| b.node == a.node) {
                return Err(ConfigError::DuplicateNode { node: a.node });
            }
            a.scaling.validate().map_err(|error| ConfigError::Scaling {
                node: a.node,
                error,
            })?;
            let need = if a.feedback.tpdo_count() == 2 {
                0b11
            } else {
                0b01
            };
            axes[i] = Some(Axis {
                cfg: *a,
                seq: Sequencer::new(),
                hb: HeartbeatConsumer::new(a.node, timeout_ms),
                statusword: 0,
                position: 0,
                velocity: 0,
                torque: 0,
                got: 0,
                need,
                missed: 0,
                late: 0,
                miss_reported: false,
                fault_reported: false,
                booted: false,
                config: ConfigState::Done,
                cw: 0,
                target: 0,
            });
        }
        Ok(CanopenMaster {
            axes,
            n: config.axes.len(),
            sensors,
            n_sensors: config.sensors.len(),
            cycle_period_us: config.cycle_period_us,
            producer_hb_ms: config.producer_heartbeat_ms,
            miss_limit: config.tpdo_miss_limit,
            sdo_timeout: Duration::from_millis(u64::from(config.sdo_timeout_ms)),
            boot_timeout: Duration::from_millis(u64::from(config.boot_timeout_ms)),
            check_rated_torque: config.check_rated_torque,
            reset: config.reset,
            sync: SyncProducer::new(config.sync_counter_overflow),
            started: false,
            cycles: 0,
            reconfig: None,
        })
    }

    /// Number of axes.
    pub fn axis_count(&self) -> usize {
        self.n
    }

    /// Node id of axis `i`.
    pub fn node(&self, i: usize) -> Option<NodeId> {
        self.axes.get(i)?.as_ref().map(|a| a.cfg.node)
    }

    /// True after a successful [`start_up`](Self::start_up).
    pub fn is_started(&self) -> bool {
        self.started
    }

    /// Cycles run.
    pub fn cycles(&self) -> u64 {
        self.cycles
    }

    fn axes_mut(&mut self) -> impl Iterator<Item = &mut Axis> {
        self.axes.iter_mut().flatten()
    }

    fn axis_by_node(&mut self, node: NodeId) -> Option<&mut Axis> {
        self.axes_mut().find(|a| a.cfg.node == node)
    }

    fn sensors_mut(&mut self) -> impl Iterator<Item = &mut Sensor> {
        self.sensors.iter_mut().flatten()
    }

    fn sensor_by_node(&mut self, node: NodeId) -> Option<&mut Sensor> {
        self.sensors_mut().find(|s| s.cfg.node == node)
    }

    /// Number of sensor nodes.
    pub fn sensor_count(&self) -> usize {
        self.n_sensors
    }

    /// Node id of sensor node `i`.
    pub fn sensor_node(&self, i: usize) -> Option<NodeId> {
        self.sensors.get(i)?.as_ref().map(|s| s.cfg.node)
    }

    /// Every node the master talks to: axes, then sensor nodes.
    fn all_nodes(&self) -> impl Iterator<Item = NodeId> + '_ {
        self.axes
            .iter()
            .flatten()
            .map(|a| a.cfg.node)
            .chain(self.sensors.iter().flatten().map(|s| s.cfg.node))
    }

    // ---- requests -------------------------------------------------------

    /// Enable all axes (enable sequence 0x06 → 0x07 → 0x0F over cycles).
    pub fn enable(&mut self) {
        self.axes_mut().for_each(|a| a.seq.set_goal(Goal::Enabled));
    }

    /// Disable voltage on all axes (→ Switch on disabled; torque off).
    pub fn disable(&mut self) {
        self.axes_mut().for_each(|a| a.seq.set_goal(Goal::Disabled));
    }

    /// Quick stop all axes.
    pub fn quick_stop(&mut self) {
        self.axes_mut()
            .for_each(|a| a.seq.set_goal(Goal::QuickStop));
    }

    /// Fault reset on every axis that is in Fault (reaction); those axes end
    /// in Switch on disabled and need [`enable`](Self::enable) again. Axes
    /// without a fault keep their goal. A rebooted node whose configuration
    /// failed is configured again.
    pub fn fault_reset(&mut self) {
        for a in self.axes_mut() {
            if DriveState::decode(a.statusword).is_some_and(|s| s.is_fault()) {
                a.seq.set_goal(Goal::FaultReset);
            }
            if a.config == ConfigState::Failed {
                a.config = ConfigState::Pending;
            }
        }
        for s in self.sensors_mut() {
            if s.config == ConfigState::Failed {
                s.config = ConfigState::Pending;
            }
        }
    }

    /// Watch every node afresh once a fault reset is through: heartbeat
    /// losses, missing TPDOs and drive faults that were reported once are
    /// reported again if they persist (a lost heartbeat consumer restarts
    /// its timeout at `now`). Call it after the drives had the time to
    /// leave Fault, or a drive still resetting is reported again.
    pub fn rearm(&mut self, now: MonoTime) {
        for a in self.axes_mut() {
            if a.hb.is_lost() {
                a.hb.arm(now);
            }
            a.miss_reported = false;
            a.fault_reported = false;
        }
        for s in self.sensors_mut() {
            if s.hb.is_lost() {
                s.hb.arm(now);
            }
            s.miss_reported = false;
        }
    }

    /// Sets the goal of axis `i` only.
    pub fn set_goal(&mut self, i: usize, goal: Goal) {
        if let Some(Some(a)) = self.axes.get_mut(i) {
            a.seq.set_goal(goal);
        }
    }

    /// Current goal of axis `i`.
    pub fn goal(&self, i: usize) -> Option<Goal> {
        self.axes.get(i)?.as_ref().map(|a| a.seq.goal())
    }

    // ---- start-up -------------------------------------------------------

    /// The SDO sequence [`start_up`](Self::start_up) runs on axis `i`.
    pub fn startup_plan(&self, i: usize) -> Option<StartupPlan> {
        let a = self.axes.get(i)?.as_ref()?;
        let node = a.cfg.node;
        let n = u32::from(node.get());
        let mut p = StartupPlan {
            steps: [None; StartupPlan::CAPACITY],
            len: 0,
        };
        use SdoValue::{I8, I16, U8, U16, U32};
        // Power stage off and zero torque before anything else: the drive
        // may still be enabled from a previous session.
        p.write(od::CONTROLWORD, 0, U16(0));
        p.write(od::TARGET_TORQUE, 0, I16(0));
        p.write(od::MODES_OF_OPERATION, 0, I8(od::MODE_CST));
        // PDOs: CiA 301 procedure per PDO: invalidate, clear mapping, map,
        // set count, set transmission type, validate.
        let pdo = |p: &mut StartupPlan, comm: u16, map: u16, base: u16, entries: &[u32]| {
            let id = u32::from(base) + n;
            p.write(comm, 1, U32(id | od::PDO_COB_INVALID));
            if entries.is_empty() {
                return;
            }
            p.write(map, 0, U8(0));
            for (k, e) in entries.iter().enumerate() {
                p.write(map, k as u8 + 1, U32(*e));
            }
            p.write(map, 0, U8(entries.len() as u8));
            p.write(comm, 2, U8(od::TRANSMISSION_SYNC_EVERY));
            p.write(comm, 1, U32(id));
        };
        pdo(
            &mut p,
            od::RPDO1_COMM,
            od::RPDO1_MAPPING,
            cob::RPDO[0],
            &RPDO1_MAPPING,
        );
        for k in 1..4u16 {
            pdo(
                &mut p,
                od::RPDO1_COMM + k,
                od::RPDO1_MAPPING + k,
                cob::RPDO[k as usize],
                &[],
            );
        }
        let layout = a.cfg.feedback;
        pdo(
            &mut p,
            od::TPDO1_COMM,
            od::TPDO1_MAPPING,
            cob::TPDO[0],
            layout.tpdo1_mapping(),
        );
        pdo(
            &mut p,
            od::TPDO1_COMM + 1,
            od::TPDO1_MAPPING + 1,
            cob::TPDO[1],
            layout.tpdo2_mapping(),
        );
        for k in 2..4u16 {
            pdo(
                &mut p,
                od::TPDO1_COMM + k,
                od::TPDO1_MAPPING + k,
                cob::TPDO[k as usize],
                &[],
            );
        }
        p.write(od::COMM_CYCLE_PERIOD, 0, U32(self.cycle_period_us));
        p.write(od::PRODUCER_HEARTBEAT, 0, U16(self.producer_hb_ms));
        p.push(SdoStep::Read {
            index: od::MODES_DISPLAY,
            sub: 0,
            check: ReadCheck::Mode(od::MODE_CST),
        });
        if self.check_rated_torque {
            p.push(SdoStep::Read {
                index: od::MOTOR_RATED_TORQUE,
                sub: 0,
                check: ReadCheck::RatedTorque(a.cfg.scaling.rated_torque_mnm()),
            });
        }
        Some(p)
    }

    /// The SDO sequence [`start_up`](Self::start_up) runs on sensor node
    /// `i`: TPDO1 on every SYNC (invalidate, transmission type 1,
    /// validate) and the producer heartbeat. The TPDO1 mapping is the
    /// device's own.
    pub fn sensor_startup_plan(&self, i: usize) -> Option<StartupPlan> {
        let c = self.sensors.get(i)?.as_ref()?.cfg;
        let id = u32::from(cob::tpdo1(c.node));
        let mut p = StartupPlan {
            steps: [None; StartupPlan::CAPACITY],
            len: 0,
        };
        use SdoValue::{U8, U16, U32};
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
    pub fn start_up(&mut self, bus: &mut impl CanBus) -> Result<(), StartupError> {
        self.started = false;
        drain(bus)?;
        self.reconfig = None;
        for a in self.axes_mut() {
            a.booted = false;
            a.config = ConfigState::Done;
            a.hb.disarm();
            a.seq = Sequencer::new();
        }
        for s in self.sensors_mut() {
            s.booted = false;
            s.config = ConfigState::Done;
            s.hb.disarm();
        }
        let reset = match self.reset {
            StartupReset::ResetCommunication => Some(NmtCommand::ResetCommunication),
            StartupReset::ResetNode => Some(NmtCommand::ResetNode),
            StartupReset::None => None,
        };
        if let Some(cmd) = reset {
            for i in 0..self.n {
                let a = self.axes[i].as_mut().expect("axis");
                a.hb.expect_boot_up();
                bus.send(&cmd.frame(Some(a.cfg.node)))?;
            }
            for i in 0..self.n_sensors {
                let s = self.sensors[i].as_mut().expect("sensor");
                s.hb.expect_boot_up();
                bus.send(&cmd.frame(Some(s.cfg.node)))?;
            }
            bus.flush()?;
            let deadline = MonoTime::now() + self.boot_timeout;
            // A lost NMT frame or boot-up (UDP, a node still starting) is
            // asked for again, as often as four times within the timeout.
            let resend_every = self.boot_timeout / 4;
            let mut next_resend = MonoTime::now() + resend_every;
            while let Some(missing) = self
                .axes
                .iter()
                .flatten()
                .find(|a| !a.booted)
                .map(|a| a.cfg.node)
                .or_else(|| {
                    self.sensors
                        .iter()
                        .flatten()
                        .find(|s| !s.booted)
                        .map(|s| s.cfg.node)
                })
            {
                let wait_until = if next_resend < deadline {
                    next_resend
                } else {
                    deadline
                };
                match bus.recv_until(wait_until)? {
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
        let mut nodes = [None; MAX_AXES + MAX_SENSORS];
        for (slot, node) in nodes.iter_mut().zip(self.all_nodes()) {
            *slot = Some(node);
        }
        for node in nodes.iter().flatten() {
            bus.send(&NmtCommand::EnterPreOperational.frame(Some(*node)))?;
        }
        bus.flush()?;
        for i in 0..self.n {
            let plan = self.startup_plan(i).expect("axis");
            let node = plan_node(self, i);
            let mut client = SdoClient::new(node, self.sdo_timeout);
            for step in plan.steps() {
                self.run_sdo(bus, &mut client, step)?;
            }
        }
        for i in 0..self.n_sensors {
            let plan = self.sensor_startup_plan(i).expect("sensor");
            let node = self.sensor_node(i).expect("sensor");
            let mut client = SdoClient::new(node, self.sdo_timeout);
            for step in plan.steps() {
                self.run_sdo(bus, &mut client, step)?;
            }
        }
        for node in nodes.iter().flatten() {
            bus.send(&NmtCommand::Start.frame(Some(*node)))?;
        }
        bus.flush()?;
        if self.producer_hb_ms > 0 {
            let deadline = MonoTime::now() + self.boot_timeout;
            loop {
                let pending = self
                    .axes
                    .iter()
                    .flatten()
                    .find(|a| a.hb.state() != Some(NmtState::Operational))
                    .map(|a| (a.cfg.node, a.hb.state()))
                    .or_else(|| {
                        self.sensors
                            .iter()
                            .flatten()
                            .find(|s| s.hb.state() != Some(NmtState::Operational))
                            .map(|s| (s.cfg.node, s.hb.state()))
                    });
                let Some((node, state)) = pending else { break };
                match bus.recv_until(deadline)? {
                    Some(f) => self.startup_frame(&f, MonoTime::now()),
                    None => return Err(StartupError::NotOperational { node, state }),
                }
            }
        }
        let now = MonoTime::now();
        for a in self.axes_mut() {
            a.hb.arm(now);
            a.statusword = 0;
            a.got = 0;
            a.missed = 0;
            a.miss_reported = false;
            a.fault_reported = false;
            a.cw = 0;
            a.target = 0;
        }
        for s in self.sensors_mut() {
            s.hb.arm(now);
            s.data = [0; 8];
            s.got = false;
            s.missed = 0;
            s.miss_reported = false;
        }
        self.started = true;
        Ok(())
    }

    fn startup_frame(&mut self, f: &CanFrame, now: MonoTime) {
        let Some(id) = f.std_id() else { return };
        let CobKind::Heartbeat(node) = classify(id) else {
            return;
        };
        if let Some(a) = self.axis_by_node(node) {
            if let Some(HeartbeatEvent::BootUp { .. }) = a.hb.on_frame(f, now) {
                a.booted = true;
            }
        } else if let Some(s) = self.sensor_by_node(node)
            && let Some(HeartbeatEvent::BootUp { .. }) = s.hb.on_frame(f, now)
        {
            s.booted = true;
        }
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
                    if let Some(r) = client.on_frame(&f) {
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

    // ---- cyclic exchange ------------------------------------------------

    /// One servo cycle with the torques known in advance: [`begin_cycle`]
    /// then [`end_cycle`] (see the [module docs](self)). `now` is the cycle
    /// start (SYNC time), `deadline` the latest time to wait for TPDOs;
    /// `torques[i]` is the joint torque (N·m) for axis `i` (ignored unless
    /// the axis is enabled). Allocation-free.
    ///
    /// [`begin_cycle`]: Self::begin_cycle
    /// [`end_cycle`]: Self::end_cycle
    pub fn cycle(
        &mut self,
        bus: &mut impl CanBus,
        now: MonoTime,
        deadline: MonoTime,
        torques: &[f64; MAX_AXES],
    ) -> CycleResult {
        let mut res = self.begin_cycle(bus, now, deadline);
        let cmd = self.end_cycle(bus, torques);
        for (i, a) in res.axes[..res.n_axes].iter_mut().enumerate() {
            a.controlword = cmd.controlwords[i];
            a.target_torque_permille = cmd.target_torque_permille[i];
        }
        if let Some(f) = cmd.fault {
            res.faults.push(f);
        }
        res
    }

    /// The first half of a cycle: drain late frames, send SYNC, collect
    /// TPDOs until all are in or `deadline` passes, and detect faults.
    /// Each axis' `controlword` and `target_torque_permille` are those sent
    /// in the previous [`end_cycle`](Self::end_cycle). Allocation-free.
    pub fn begin_cycle(
        &mut self,
        bus: &mut impl CanBus,
        now: MonoTime,
        deadline: MonoTime,
    ) -> CycleResult {
        let mut res = CycleResult {
            axes: [empty_feedback(); MAX_AXES],
            n_axes: self.n,
            sensors: [empty_sensor_feedback(); MAX_SENSORS],
            n_sensors: self.n_sensors,
            faults: FaultList::default(),
            frames_received: 0,
            late_tpdos: 0,
            reconfigured: None,
        };
        self.cycles += 1;
        for a in self.axes_mut() {
            a.late = 0;
        }

        // 1. Frames that arrived since the last deadline: TPDOs among them
        //    are late (they belong to the previous SYNC).
        for _ in 0..MAX_DRAIN {
            match bus.try_recv() {
                Ok(Some(f)) => self.on_cycle_frame(&f, now, true, &mut res),
                Ok(None) => break,
                Err(e) => {
                    let io = matches!(e, CanError::Io { .. });
                    res.faults.push(CanFault::from_can_error(&e));
                    if io {
                        break;
                    }
                }
            }
        }
        for a in self.axes_mut() {
            a.got = 0;
        }
        for s in self.sensors_mut() {
            s.got = false;
        }

        // 2. SYNC.
        let sync = self.sync.next_frame();
        if let Err(e) = bus.send(&sync).and_then(|()| bus.flush()) {
            res.faults.push(CanFault::from_can_error(&e));
        }

        // 3. Collect until every TPDO is in or the deadline passes.
        while !self.all_tpdos_in() {
            match bus.recv_until(deadline) {
                Ok(Some(f)) => self.on_cycle_frame(&f, now, false, &mut res),
                Ok(None) => break,
                Err(e) => {
                    let io = matches!(e, CanError::Io { .. });
                    res.faults.push(CanFault::from_can_error(&e));
                    if io {
                        break;
                    }
                }
            }
        }

        // 4. Bookkeeping and faults.
        self.check_reconfig(bus, now, &mut res);
        let miss_limit = self.miss_limit;
        for i in 0..self.n {
            let Some(a) = self.axes[i].as_mut() else {
                continue;
            };
            let fresh = a.got & a.need == a.need;
            if fresh {
                a.missed = 0;
                a.miss_reported = false;
            } else {
                a.missed = a.missed.saturating_add(1);
                if a.missed >= miss_limit && !a.miss_reported {
                    a.miss_reported = true;
                    res.faults.push(CanFault::TpdoMissing {
                        node: a.cfg.node,
                        cycles: a.missed,
                    });
                }
            }
            // A rebooted node has no heartbeat until it is configured again.
            if let Some(HeartbeatEvent::Lost) = a.hb.poll(now)
                && !a.config.in_progress()
            {
                res.faults
                    .push(CanFault::HeartbeatLost { node: a.cfg.node });
            }
            let state = DriveState::decode(a.statusword);
            let in_fault = state.is_some_and(|s| s.is_fault());
            if in_fault && !a.fault_reported {
                res.faults.push(CanFault::DriveFault {
                    node: a.cfg.node,
                    statusword: a.statusword,
                });
            }
            a.fault_reported = in_fault;

            let s = &a.cfg.scaling;
            res.axes[i] = AxisFeedback {
                node: a.cfg.node,
                statusword: a.statusword,
                state,
                position_rad: s.counts_to_joint_rad(a.position),
                velocity_rad_s: (a.cfg.feedback == FeedbackLayout::Velocity)
                    .then(|| s.counts_per_s_to_joint_rad_s(a.velocity)),
                torque_nm: (a.cfg.feedback == FeedbackLayout::Torque)
                    .then(|| s.permille_to_joint_torque(a.torque)),
                fresh,
                missed_cycles: a.missed,
                late_tpdos: a.late,
                controlword: a.cw,
                target_torque_permille: a.target,
            };
        }
        for i in 0..self.n_sensors {
            let Some(s) = self.sensors[i].as_mut() else {
                continue;
            };
            if s.got {
                s.missed = 0;
                s.miss_reported = false;
            } else {
                s.missed = s.missed.saturating_add(1);
                if s.missed >= miss_limit && !s.miss_reported {
                    s.miss_reported = true;
                    res.faults.push(CanFault::TpdoMissing {
                        node: s.cfg.node,
                        cycles: s.missed,
                    });
                }
            }
            if let Some(HeartbeatEvent::Lost) = s.hb.poll(now)
                && !s.config.in_progress()
            {
                res.faults
                    .push(CanFault::HeartbeatLost { node: s.cfg.node });
            }
            res.sensors[i] = SensorFeedback {
                node: s.cfg.node,
                data: s.data,
                fresh: s.got,
                missed_cycles: s.missed,
            };
        }
        res
    }

    /// The second half of a cycle: the next controlword of each axis and
    /// its RPDO with `torques[i]` (joint N·m; zero unless the axis is
    /// enabled and its feedback is not missing). Allocation-free.
    pub fn end_cycle(&mut self, bus: &mut impl CanBus, torques: &[f64; MAX_AXES]) -> Commands {
        let mut out = Commands::default();
        let mut send_err = None;
        for (i, torque) in torques.iter().enumerate().take(self.n) {
            let Some(a) = self.axes[i].as_mut() else {
                continue;
            };
            a.cw = a.seq.next_controlword(a.statusword);
            a.target = if a.seq.torque_allowed(a.statusword) && !a.miss_reported {
                a.cfg.scaling.joint_torque_to_permille(*torque)
            } else {
                0
            };
            out.controlwords[i] = a.cw;
            out.target_torque_permille[i] = a.target;
            if let Err(e) = bus.send(&pdo::rpdo1_frame(a.cfg.node, a.cw, a.target)) {
                send_err.get_or_insert(e);
            }
        }
        if let Err(e) = self.advance_reconfig(bus) {
            send_err.get_or_insert(e);
        }
        if let Err(e) = bus.flush() {
            send_err.get_or_insert(e);
        }
        out.fault = send_err.as_ref().map(CanFault::from_can_error);
        out
    }

    fn mark_for_config(&mut self, node: NodeId) {
        self.set_config(node, ConfigState::Pending);
        if let Some(a) = self.axis_by_node(node) {
            // Its state before the reboot is gone: no torque, and the
            // enable sequence starts from its new statusword.
            a.statusword = 0;
        }
        // A node that reboots in the middle of its configuration starts over.
        if self.reconfig.is_some_and(|r| r.client.node() == node) {
            self.reconfig = None;
        }
    }

    /// Every node's configuration state, with its id.
    fn config_states(&self) -> impl Iterator<Item = (NodeId, ConfigState)> + '_ {
        let axes = self.axes.iter().flatten().map(|a| (a.cfg.node, a.config));
        axes.chain(
            self.sensors
                .iter()
                .flatten()
                .map(|s| (s.cfg.node, s.config)),
        )
    }

    /// Whether `node` rebooted and is not configured yet.
    fn configuring(&self, node: NodeId) -> bool {
        self.config_states()
            .any(|(n, c)| n == node && c.in_progress())
    }

    /// True while a rebooted node is being configured again.
    pub fn is_reconfiguring(&self) -> bool {
        self.config_states().any(|(_, c)| c.in_progress())
    }

    /// Sends the next SDO of a rebooted node's configuration, or its NMT
    /// start once the plan is through; picks the next rebooted node.
    fn advance_reconfig(&mut self, bus: &mut impl CanBus) -> Result<(), CanError> {
        if self.reconfig.is_none() {
            let pending = |c: ConfigState| c == ConfigState::Pending;
            let axis = (0..self.n).find(|&i| self.axes[i].is_some_and(|a| pending(a.config)));
            let sensor =
                (0..self.n_sensors).find(|&i| self.sensors[i].is_some_and(|s| pending(s.config)));
            let (node, plan) = match (axis, sensor) {
                (Some(i), _) => {
                    let plan = self.startup_plan(i).expect("axis");
                    let a = self.axes[i].as_mut().expect("axis");
                    a.config = ConfigState::Running;
                    (a.cfg.node, plan)
                }
                (None, Some(i)) => {
                    let plan = self.sensor_startup_plan(i).expect("sensor");
                    let s = self.sensors[i].as_mut().expect("sensor");
                    s.config = ConfigState::Running;
                    (s.cfg.node, plan)
                }
                (None, None) => return Ok(()),
            };
            self.reconfig = Some(Reconfigure {
                client: SdoClient::new(node, self.sdo_timeout),
                plan,
                next: 0,
                failed: None,
            });
        }
        let Some(r) = self.reconfig.as_mut() else {
            return Ok(());
        };
        if r.client.is_busy() || r.failed.is_some() {
            return Ok(());
        }
        let now = MonoTime::now();
        let req = match r.plan.step(r.next) {
            Some(SdoStep::Write { index, sub, value }) => r.client.download(index, sub, value, now),
            Some(SdoStep::Read { index, sub, .. }) => r.client.upload(index, sub, now),
            None => return Ok(()),
        };
        match req {
            Ok(frame) => bus.send(&frame),
            Err(e) => {
                r.failed = Some(e);
                Ok(())
            }
        }
    }

    /// Bookkeeping of a reconfiguration at the end of `begin_cycle`:
    /// timeouts, failures, and the NMT start when the plan is through.
    fn check_reconfig(&mut self, bus: &mut impl CanBus, now: MonoTime, res: &mut CycleResult) {
        let Some(r) = self.reconfig.as_mut() else {
            return;
        };
        let node = r.client.node();
        if let Some((e, abort)) = r.client.poll(now) {
            let _ = bus.send(&abort);
            r.failed = Some(e);
        }
        if let Some(error) = r.failed {
            res.faults.push(CanFault::ReconfigureFailed { node, error });
            self.reconfig = None;
            self.set_config(node, ConfigState::Failed);
            return;
        }
        if !r.client.is_busy() && r.next >= r.plan.len() {
            self.reconfig = None;
            self.set_config(node, ConfigState::Done);
            if let Err(e) = bus.send(&NmtCommand::Start.frame(Some(node))) {
                res.faults.push(CanFault::from_can_error(&e));
                return;
            }
            // It comes back with a new heartbeat and TPDOs; watch it afresh.
            if let Some(a) = self.axis_by_node(node) {
                a.hb.arm(now);
                a.missed = 0;
                a.miss_reported = false;
                a.fault_reported = false;
            } else if let Some(s) = self.sensor_by_node(node) {
                s.hb.arm(now);
                s.missed = 0;
                s.miss_reported = false;
            }
            res.reconfigured = Some(node);
        }
    }

    fn set_config(&mut self, node: NodeId, state: ConfigState) {
        if let Some(a) = self.axis_by_node(node) {
            a.config = state;
        } else if let Some(s) = self.sensor_by_node(node) {
            s.config = state;
        }
    }

    fn all_tpdos_in(&self) -> bool {
        self.axes.iter().flatten().all(|a| a.got & a.need == a.need)
            && self.sensors.iter().flatten().all(|s| s.got)
    }

    fn on_cycle_frame(&mut self, f: &CanFrame, now: MonoTime, late: bool, res: &mut CycleResult) {
        res.frames_received = res.frames_received.saturating_add(1);
        // Non-fault error frames (warnings, restarts) are diagnostics only.
        let Some(id) = f.std_id() else { return };
        match classify(id) {
            CobKind::Tpdo(1, node) if self.sensor_by_node(node).is_some() => {
                let Some(s) = self.sensor_by_node(node) else {
                    return;
                };
                if f.len() < s.cfg.tpdo1_len {
                    return;
                }
                s.data = f.data_array();
                if late {
                    res.late_tpdos = res.late_tpdos.saturating_add(1);
                } else {
                    s.got = true;
                }
            }
            CobKind::Tpdo(n @ 1..=2, node) => {
                let Some(a) = self.axis_by_node(node) else {
                    return;
                };
                let layout = a.cfg.feedback;
                let bit = if n == 1 {
                    let Some((_, t)) = pdo::decode_tpdo1(f, layout) else {
                        return;
                    };
                    a.statusword = t.statusword;
                    a.position = t.position;
                    if let Some(q) = t.torque {
                        a.torque = q;
                    }
                    0b01
                } else {
                    if layout != FeedbackLayout::Velocity {
                        return;
                    }
                    let Some((_, v)) = pdo::decode_tpdo2_velocity(f) else {
                        return;
                    };
                    a.velocity = v;
                    0b10
                };
                if late {
                    a.late = a.late.saturating_add(1);
                    res.late_tpdos = res.late_tpdos.saturating_add(1);
                } else {
                    a.got |= bit;
                }
            }
            CobKind::SdoTx(node) => {
                if let Some(r) = self.reconfig.as_mut()
                    && r.client.node() == node
                    && let Some(outcome) = r.client.on_frame(f)
                {
                    match outcome.and_then(|o| check_step(node, r.plan.step(r.next), o)) {
                        Ok(()) => r.next += 1,
                        Err(e) => r.failed = Some(e),
                    }
                }
            }
            CobKind::Emcy(node) => {
                let Some(emcy) = Emergency::decode(f) else {
                    return;
                };
                let known =
                    self.axis_by_node(node).is_some() || self.sensor_by_node(node).is_some();
                if !emcy.is_reset() && known {
                    res.faults.push(CanFault::Emergency { node, emcy });
                }
            }
            CobKind::Heartbeat(node) => {
                let ev = if let Some(a) = self.axis_by_node(node) {
                    a.hb.on_frame(f, now)
                } else if let Some(s) = self.sensor_by_node(node) {
                    s.hb.on_frame(f, now)
                } else {
                    return;
                };
                match ev {
                    Some(HeartbeatEvent::BootUp { expected: false }) => {
                        res.faults.push(CanFault::UnexpectedBootUp { node });
                        self.mark_for_config(node);
                    }
                    Some(
                        HeartbeatEvent::StateChanged { to, .. } | HeartbeatEvent::Recovered(to),
                    ) if to != NmtState::Operational
                        && to != NmtState::BootUp
                        && !self.configuring(node) =>
                    {
                        res.faults
                            .push(CanFault::NotOperational { node, state: to });
                    }
                    _ => {}
                }
            }
            _ => {}
        }
    }

    /// Leaves the cyclic exchange: RPDOs with disable voltage and zero
    /// torque, one SYNC so the drives apply them, then NMT pre-operational.
    pub fn shutdown(&mut self, bus: &mut impl CanBus) -> Result<(), CanError> {
        for i in 0..self.n {
            let Some(a) = self.axes[i].as_mut() else {
                continue;
            };
            a.seq.set_goal(Goal::Disabled);
            bus.send(&pdo::rpdo1_frame(a.cfg.node, 0, 0))?;
        }
        bus.send(&self.sync.next_frame())?;
        let mut nodes = [None; MAX_AXES + MAX_SENSORS];
        for (slot, node) in nodes.iter_mut().zip(self.all_nodes()) {
            *slot = Some(node);
        }
        for node in nodes.iter().flatten() {
            bus.send(&NmtCommand::EnterPreOperational.frame(Some(*node)))?;
        }
        bus.flush()?;
        self.started = false;
        Ok(())
    }
}

fn plan_node(m: &CanopenMaster, i: usize) -> NodeId {
    m.axes[i].as_ref().expect("axis").cfg.node
}

/// A reconfiguration step's outcome, with the start-up's read checks.
fn check_step(node: NodeId, step: Option<SdoStep>, outcome: SdoResponse) -> Result<(), SdoError> {
    let (Some(SdoStep::Read { index, sub, check }), SdoResponse::Uploaded { data, .. }) =
        (step, outcome)
    else {
        return Ok(());
    };
    check_read(node, check, data).map_err(|_| SdoError::Protocol {
        node,
        index,
        sub,
        reason: match check {
            ReadCheck::Mode(_) => "the drive does not accept mode 10 (cyclic synchronous torque)",
            ReadCheck::RatedTorque(_) => "motor rated torque differs from the configured one",
        },
    })
}

fn check_read(node: NodeId, check: ReadCheck, data: SdoData) -> Result<(), StartupError> {
    match check {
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

const fn empty_sensor_feedback() -> SensorFeedback {
    SensorFeedback {
        node: match NodeId::new(127) {
            Some(n) => n,
            None => unreachable!(),
        },
        data: [0; 8],
        fresh: false,
        missed_cycles: 0,
    }
}

const fn empty_feedback() -> AxisFeedback {
    AxisFeedback {
        node: match NodeId::new(127) {
            Some(n) => n,
            None => unreachable!(),
        },
        statusword: 0,
        state: None,
        position_rad: 0.0,
        velocity_rad_s: None,
        torque_nm: None,
        fresh: false,
        missed_cycles: 0,
        late_tpdos: 0,
        controlword: 0,
        target_torque_permille: 0,
    }
}
