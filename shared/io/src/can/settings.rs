//! What the CAN backend is given: plain settings, built once at the edge
//! (the servo, `mbfc drive-sim`'s tools) from the validated configuration.
//! This layer never sees the configuration itself.

use super::error::CanIoError;
use mbfc_can::eds::Eds;
use mbfc_can::master::MasterConfig;
use mbfc_can::pdo::RPDO1_MAPPING;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

/// Which bus the servo's CAN backend opens.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum TransportSettings {
    /// SocketCAN on this interface.
    SocketCan {
        /// The interface (`can0`).
        interface: String,
    },
    /// cannelloni over UDP, from the servo's address to the drive-sim's.
    Udp {
        /// The servo's endpoint.
        local: SocketAddr,
        /// The drive-sim's (or a cannelloni bridge's) endpoint.
        peer: SocketAddr,
    },
}

/// One bus: its transport, its CANopen master and the joints on it.
#[derive(Debug, Clone, PartialEq)]
pub struct BusSettings {
    /// The interface name (in `--can-trace` files and messages).
    pub interface: String,
    /// How the bus is reached.
    pub transport: TransportSettings,
    /// The CANopen master of this bus: its axes (in `joints` order), the
    /// force sensor if it is on this bus, SYNC period, heartbeats, limits.
    pub master: MasterConfig,
    /// The joint (0-based) of each of the master's axes.
    pub joints: Vec<usize>,
}

/// What the CAN backend uses: every bus, and the servo's timing.
#[derive(Debug, Clone, PartialEq)]
pub struct CanIoSettings {
    /// One or more buses; together they hold every joint once and the
    /// force sensor once.
    pub buses: Vec<BusSettings>,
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
    /// The CPU of the trace writer threads (`--can-trace`).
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
    /// Checks that the buses hold joints 0..N once each and the force
    /// sensor once, for an arm of `joints` joints.
    pub fn check(&self, joints: usize) -> Result<(), CanIoError> {
        let mut seen = vec![0usize; joints];
        let mut sensors = 0;
        if self.buses.is_empty() {
            return Err(CanIoError::Settings("no bus".to_string()));
        }
        for (i, b) in self.buses.iter().enumerate() {
            if b.joints.len() != b.master.axes.len() {
                return Err(CanIoError::Settings(format!(
                    "bus {i} ({}): {} joints for {} axes",
                    b.interface,
                    b.joints.len(),
                    b.master.axes.len()
                )));
            }
            for &j in &b.joints {
                match seen.get_mut(j) {
                    Some(n) => *n += 1,
                    None => {
                        return Err(CanIoError::Settings(format!(
                            "bus {i} ({}): joint {} of an arm of {joints}",
                            b.interface,
                            j + 1
                        )));
                    }
                }
            }
            sensors += b.master.sensors.len();
        }
        if let Some(j) = seen.iter().position(|n| *n != 1) {
            return Err(CanIoError::Settings(format!(
                "joint {} is on {} buses: every joint's drive is on exactly one",
                j + 1,
                seen[j]
            )));
        }
        if sensors != 1 {
            return Err(CanIoError::Settings(format!(
                "{sensors} force-sensor nodes: the servo reads exactly one"
            )));
        }
        Ok(())
    }
}

/// Options of [`CanRobotIo::open`](super::CanRobotIo::open).
#[derive(Debug, Clone, Default)]
pub struct CanIoOptions {
    /// Record every frame in `candump -L` format here (the first bus; bus
    /// `i` > 0 in this path with `.i` appended).
    pub trace: Option<PathBuf>,
}

impl CanIoOptions {
    /// The trace file of bus `i`.
    pub fn trace_path(&self, i: usize) -> Option<PathBuf> {
        self.trace.as_ref().map(|p| {
            if i == 0 {
                p.clone()
            } else {
                let mut s = p.clone().into_os_string();
                s.push(format!(".{i}"));
                PathBuf::from(s)
            }
        })
    }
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
