//! Why the CAN robot could not start.

use mbfc_can::CanFault;
use mbfc_can::canopen::NodeId;
use mbfc_can::eds::EdsError;
use mbfc_can::master::StartupError;
use mbfc_can::transport::CanError;
use std::fmt;
use std::path::PathBuf;

/// Why the CAN robot could not start.
#[derive(Debug)]
pub enum CanIoError {
    /// The transport could not be opened (SocketCAN without AF_CAN, no
    /// interface, UDP port in use, …).
    Transport(CanError),
    /// The settings do not fit together (named).
    Settings(String),
    /// The master refused the configuration.
    Config(String),
    /// The CANopen start-up failed (names the node and object).
    Startup(StartupError),
    /// A node did not get ready after start-up.
    Enable {
        /// The node.
        node: NodeId,
        /// What it did instead.
        detail: String,
    },
    /// A fault during the enable phase.
    Fault(CanFault),
    /// The drives' EDS cannot be read, or does not allow a configured
    /// PDO mapping (names the file and the object).
    Eds(EdsError),
    /// The trace file could not be created.
    Trace {
        /// The trace file.
        path: PathBuf,
        /// Why it could not be created.
        error: std::io::Error,
    },
}

impl fmt::Display for CanIoError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CanIoError::Transport(e) => write!(f, "{e}"),
            CanIoError::Config(m) => write!(f, "{m}"),
            CanIoError::Settings(m) => write!(f, "CAN settings: {m}"),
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

impl std::error::Error for CanIoError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            CanIoError::Transport(e) => Some(e),
            CanIoError::Eds(e) => Some(e),
            CanIoError::Trace { error, .. } => Some(error),
            _ => None,
        }
    }
}
