//! What the master is given: its axes, sensor nodes and timing, and the
//! checks that run once when it is built.

use std::fmt;

use super::{MAX_AXES, MAX_SENSORS};
use crate::canopen::NodeId;
use crate::pdo::FeedbackLayout;
use crate::units::{AxisScaling, UnitsError};

/// What a node must answer in 0x1000 and 0x1018 before the master
/// writes anything to it; revision and serial number are checked if given.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ExpectedIdentity {
    /// Device type (object 0x1000).
    pub device_type: u32,
    /// Vendor-ID (0x1018 sub 1, assigned by CiA).
    pub vendor_id: u32,
    /// Product code (0x1018 sub 2).
    pub product_code: u32,
    /// Revision number (0x1018 sub 3), checked if given.
    pub revision: Option<u32>,
    /// Serial number (0x1018 sub 4), checked if given.
    pub serial: Option<u32>,
}

/// A monitored node that is not a drive (see the [module docs](super)).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SensorNodeConfig {
    /// The node.
    pub node: NodeId,
    /// TPDO1 payload bytes (1..=8); shorter frames are ignored.
    pub tpdo1_len: u8,
    /// Checked at start-up and after a reboot (`None`: not checked).
    pub expect: Option<ExpectedIdentity>,
}

/// One axis (one drive node).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AxisConfig {
    /// The node.
    pub node: NodeId,
    /// The axis's unit scaling (counts, gear, rated torque).
    pub scaling: AxisScaling,
    /// What the TPDOs carry besides statusword and position.
    pub feedback: FeedbackLayout,
    /// Checked at start-up and after a reboot (`None`: not checked). A
    /// drive that differs is never configured, started or enabled.
    pub expect: Option<ExpectedIdentity>,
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
    /// 0..=MAX_SENSORS sensor nodes, in the order of
    /// [`CycleResult::sensors`](super::CycleResult::sensors).
    pub sensors: Vec<SensorNodeConfig>,
    /// Servo period written to 0x1006 (µs).
    pub cycle_period_us: u32,
    /// Producer heartbeat written to each drive's 0x1017 (ms; 0 = off).
    pub producer_heartbeat_ms: u16,
    /// Master-side heartbeat consumer timeout (ms; 0 = no loss detection).
    pub heartbeat_timeout_ms: u16,
    /// Consecutive cycles without a TPDO before
    /// [`CanFault::TpdoMissing`](super::CanFault::TpdoMissing).
    pub tpdo_miss_limit: u16,
    /// SYNC counter overflow (0 = SYNC without counter); written to each
    /// node's 0x1019 when it is 2 or more.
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

    /// Checks everything the master relies on; returns the heartbeat
    /// consumer timeout to use (0 when the nodes send no heartbeat).
    pub(super) fn validate(&self) -> Result<u16, ConfigError> {
        if self.axes.is_empty() {
            return Err(ConfigError::NoAxes);
        }
        if self.axes.len() > MAX_AXES {
            return Err(ConfigError::TooManyAxes {
                count: self.axes.len(),
            });
        }
        if self.cycle_period_us == 0 {
            return Err(ConfigError::ZeroCyclePeriod);
        }
        if self.tpdo_miss_limit == 0 {
            return Err(ConfigError::ZeroMissLimit);
        }
        let timeout_ms = self.heartbeat_timeout()?;
        if self.sensors.len() > MAX_SENSORS {
            return Err(ConfigError::TooManySensors {
                count: self.sensors.len(),
            });
        }
        for (i, c) in self.sensors.iter().enumerate() {
            if self.axes.iter().any(|a| a.node == c.node)
                || self.sensors[..i].iter().any(|b| b.node == c.node)
            {
                return Err(ConfigError::DuplicateNode { node: c.node });
            }
            if !(1..=8).contains(&c.tpdo1_len) {
                return Err(ConfigError::SensorTpdoLength {
                    node: c.node,
                    len: c.tpdo1_len,
                });
            }
        }
        for (i, a) in self.axes.iter().enumerate() {
            if self.axes[..i].iter().any(|b| b.node == a.node) {
                return Err(ConfigError::DuplicateNode { node: a.node });
            }
            a.scaling.validate().map_err(|error| ConfigError::Scaling {
                node: a.node,
                error,
            })?;
        }
        Ok(timeout_ms)
    }

    fn heartbeat_timeout(&self) -> Result<u16, ConfigError> {
        let (producer_ms, timeout_ms) = (self.producer_heartbeat_ms, self.heartbeat_timeout_ms);
        if producer_ms == 0 {
            // Nodes will not send heartbeats: nothing to monitor.
            return Ok(0);
        }
        if timeout_ms != 0 && u32::from(timeout_ms) * 2 < u32::from(producer_ms) * 3 {
            return Err(ConfigError::HeartbeatTimeout {
                producer_ms,
                timeout_ms,
            });
        }
        Ok(timeout_ms)
    }
}

/// Invalid master configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ConfigError {
    /// No axis configured.
    NoAxes,
    /// More axes than [`MAX_AXES`](crate::MAX_AXES).
    TooManyAxes {
        /// How many were configured.
        count: usize,
    },
    /// More sensor nodes than [`MAX_SENSORS`](crate::MAX_SENSORS).
    TooManySensors {
        /// How many were configured.
        count: usize,
    },
    /// A sensor node's TPDO1 length outside 1..=8.
    SensorTpdoLength {
        /// The node.
        node: NodeId,
        /// The TPDO1 length configured.
        len: u8,
    },
    /// Two nodes with one node id.
    DuplicateNode {
        /// The node.
        node: NodeId,
    },
    /// An axis's scaling is invalid.
    Scaling {
        /// The node.
        node: NodeId,
        /// What is wrong with the scaling.
        error: UnitsError,
    },
    /// A cycle period of zero.
    ZeroCyclePeriod,
    /// A missed-feedback limit of zero.
    ZeroMissLimit,
    /// The consumer timeout must exceed the producer period (CiA 301
    /// practice: at least 1.5×), or every jittered heartbeat is a "loss".
    HeartbeatTimeout {
        /// The heartbeat producer period, ms.
        producer_ms: u16,
        /// The consumer timeout, ms.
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
