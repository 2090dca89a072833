//! The faults the cyclic exchange reports, and the fixed-size list that
//! carries them out of a cycle.

use std::fmt;

use super::startup::IdentityMismatch;
use crate::canopen::{Emergency, NmtState, NodeId, SdoError};
use crate::cia402::DriveState;
use crate::transport::{BusName, CanError};

/// A fault detected in a cycle. Node faults carry the node id.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CanFault {
    /// No (complete) TPDO set for `cycles` consecutive cycles. Reported once
    /// when the limit is reached; the axis' torque is zeroed until TPDOs
    /// return.
    TpdoMissing {
        /// The node.
        node: NodeId,
        /// Consecutive cycles without it.
        cycles: u16,
    },
    /// An EMCY with a non-zero error code.
    Emergency {
        /// The node.
        node: NodeId,
        /// The emergency message.
        emcy: Emergency,
    },
    /// The node's heartbeat stopped.
    HeartbeatLost {
        /// The node.
        node: NodeId,
    },
    /// A boot-up the master did not ask for (the node rebooted and lost its
    /// configuration).
    UnexpectedBootUp {
        /// The node.
        node: NodeId,
    },
    /// The node reports an NMT state other than operational.
    NotOperational {
        /// The node.
        node: NodeId,
        /// The NMT state it reports.
        state: NmtState,
    },
    /// The drive entered Fault reaction active / Fault.
    DriveFault {
        /// The node.
        node: NodeId,
        /// The statusword (object 0x6041).
        statusword: u16,
    },
    /// Configuring a rebooted node again failed; it stays unconfigured
    /// until the next fault reset tries again.
    ReconfigureFailed {
        /// The node.
        node: NodeId,
        /// The SDO that failed.
        error: SdoError,
    },
    /// A rebooted node is not the configured device any more (another
    /// device took its node id): it is neither configured nor started.
    WrongDevice(IdentityMismatch),
    /// Bus-off.
    BusOff {
        /// The bus.
        bus: BusName,
    },
    /// Error passive.
    ErrorPassive {
        /// The bus.
        bus: BusName,
    },
    /// Transmissions are not acknowledged.
    NoAck {
        /// The bus.
        bus: BusName,
    },
    /// The transmit queue is full (frames lost).
    TxQueueFull {
        /// The bus.
        bus: BusName,
    },
    /// Any other transport error (errno if any).
    Transport {
        /// The bus.
        bus: BusName,
        /// The operation that failed.
        op: &'static str,
        /// The OS error number, if any.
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
            CanFault::WrongDevice(m) => Some(m.node),
            _ => None,
        }
    }

    pub(super) fn from_can_error(e: &CanError) -> CanFault {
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
            CanFault::WrongDevice(m) => write!(f, "after its reboot: {m}"),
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

    pub(super) fn push(&mut self, f: CanFault) {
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
