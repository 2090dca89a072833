//! Why the drive-sim could not be set up, started or kept serving.

use mbfc_can::canopen::NodeId;
use mbfc_can::transport::CanError;
use mbfc_can::units::UnitsError;
use mbfc_sim::chain::ChainParamsError;

/// A value of the configuration the drive-sim refuses (the loader lets
/// none of them through; names the field).
#[derive(Debug, thiserror::Error)]
pub enum SettingsError {
    /// A node id that is none (0 or above 127).
    #[error("{field}: {id}")]
    NodeId {
        /// `can.joint_nodes` or `can.force_sensor_node`.
        field: &'static str,
        /// The value configured.
        id: u8,
    },
}

/// Why the plant behind the drives could not be built.
#[derive(Debug, thiserror::Error)]
pub enum PlantError {
    /// Neither `[arm]` nor a robot description.
    #[error("the configuration has no robot")]
    NoRobot,
    /// The description's chain refused its parameters.
    #[error("the simulated plant: {0}")]
    Chain(#[source] ChainParamsError),
}

/// Why the emulated robot (its nodes and plant) could not be built.
#[derive(Debug, thiserror::Error)]
pub enum DriveSimError {
    /// A virtual drive refused its units (names the node).
    #[error("{node}: {source}")]
    Drive {
        /// The drive's node.
        node: NodeId,
        /// The scaling parameter refused.
        #[source]
        source: UnitsError,
    },
    /// The plant could not be built.
    #[error(transparent)]
    Plant(#[from] PlantError),
}

/// Why `mbfc drive-sim` stopped serving the bus.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// A bus' cannelloni endpoint could not be bound.
    #[error(transparent)]
    Bind(CanError),
    /// The emulated robot could not be built.
    #[error(transparent)]
    Sim(#[from] DriveSimError),
    /// A bus' socket failed while receiving (other than error frames,
    /// which are the master's business).
    #[error(transparent)]
    Receive(CanError),
}

/// Why `mbfc drive-sim --eds NODE` has no EDS to print.
#[derive(Debug, thiserror::Error)]
pub enum VirtualEdsError {
    /// The emulated robot could not be built.
    #[error(transparent)]
    Sim(#[from] DriveSimError),
    /// No virtual device answers at that node id.
    #[error(
        "node {node} is no virtual device (can.joint_nodes {drives:?}, can.force_sensor_node {sensor})"
    )]
    NoDevice {
        /// The node asked for.
        node: u8,
        /// The drives' node ids.
        drives: Vec<u8>,
        /// The force sensor's node id.
        sensor: u8,
    },
}
