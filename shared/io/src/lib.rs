//! Robot I/O behind one trait, in the shape of ros2_control's hardware
//! interface: the servo reads sensors, runs a controller, writes torques, and
//! never knows whether a simulator or real drives are on the other side.
//! The servo's clock is handed in ([`Cycle`], as ros2_control's
//! `read(time, period)`): backends do not read the clock themselves.

#![deny(missing_docs)]

pub mod can;
pub mod sim;

pub use can::{CanIoError, CanIoOptions, CanRobotIo};
pub use sim::{SimPlant, SimRobotIo};

use nalgebra::SVector;

/// When a servo cycle runs, as the servo's periodic timer saw it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Cycle {
    /// CLOCK_MONOTONIC at the start of the cycle (the wake-up), ns.
    pub now_ns: u64,
    /// The time this cycle covers, in whole servo periods: one period, plus
    /// every period a late wake-up skipped since the previous cycle. Summed
    /// over a run it follows the wall clock to within one period.
    pub period_ns: u64,
}

impl Cycle {
    /// The period in seconds, for the controllers.
    pub fn period_s(&self) -> f64 {
        self.period_ns as f64 * 1e-9
    }
}

/// What the robot I/O read this cycle, at the precision of `f32`: finer
/// than any sensor the servo reads (1.2e-7 rad at 1.6 rad, 1e-6 N at 10 N),
/// and the log's `float` then holds each reading to the bit, so `mbfc
/// replay` steps a core over exactly what the servo's core read.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Readings<const N: usize, const D: usize> {
    /// CLOCK_MONOTONIC when these values were true, ns: the simulated
    /// plant's time, or the SYNC the drives sampled on.
    pub sampled_ns: u64,
    /// Joint positions, rad (m for a prismatic joint).
    pub q: SVector<f32, N>,
    /// Joint velocities, rad/s (m/s).
    pub qd: SVector<f32, N>,
    /// Force the robot applies to its environment.
    pub fe: SVector<f32, D>,
    /// The simulator's energy audit D(t); NaN on real hardware. Not a
    /// reading the controller uses: kept whole.
    pub energy_j: f64,
}

impl<const N: usize, const D: usize> Readings<N, D> {
    /// The readings as the core computes with them (exact: every `f32` is an `f64`).
    pub fn widen(&self) -> Sensors<N, D> {
        Sensors {
            sampled_ns: self.sampled_ns,
            q: self.q.cast(),
            qd: self.qd.cast(),
            fe: self.fe.cast(),
            energy_j: self.energy_j,
        }
    }
}

/// What the servo measures each cycle, as its core computes with it: the
/// [`Readings`] widened.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sensors<const N: usize, const D: usize> {
    /// CLOCK_MONOTONIC when these values were true, ns: the simulated
    /// plant's time, or the SYNC the drives sampled on.
    pub sampled_ns: u64,
    /// Joint positions, rad (m for a prismatic joint).
    pub q: SVector<f64, N>,
    /// Joint velocities, rad/s (m/s).
    pub qd: SVector<f64, N>,
    /// Force the robot applies to its environment.
    pub fe: SVector<f64, D>,
    /// The simulator's energy audit D(t); NaN on real hardware.
    pub energy_j: f64,
}

impl<const N: usize, const D: usize> Sensors<N, D> {
    /// The values a robot I/O hands the servo: each rounded to the nearest `f32`.
    pub fn round_to_readings(&self) -> Readings<N, D> {
        Readings {
            sampled_ns: self.sampled_ns,
            q: self.q.cast(),
            qd: self.qd.cast(),
            fe: self.fe.cast(),
            energy_j: self.energy_j,
        }
    }
}

/// What the servo commands each cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Actuation<const N: usize, const D: usize> {
    /// Joint torques at the output side of the gears.
    pub tau: SVector<f64, N>,
    /// The desired force in use; real hardware ignores it, the simulator audits energy with it.
    pub fd: SVector<f64, D>,
}

impl<const N: usize, const D: usize> Actuation<N, D> {
    /// No torque on any joint.
    pub fn zero() -> Self {
        Actuation {
            tau: SVector::zeros(),
            fd: SVector::zeros(),
        }
    }
}

/// Why robot I/O failed this cycle. Each maps to a servo fault bit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IoFault {
    /// A drive's feedback missing for several cycles (node id).
    MissedFeedback {
        /// The drive's node id.
        node: u8,
    },
    /// A drive reported an emergency or is in its fault state.
    DriveFault {
        /// The drive's node id.
        node: u8,
        /// Its EMCY error code (0: the fault state without an EMCY).
        code: u16,
    },
    /// A drive's heartbeat stopped, or it rebooted unexpectedly.
    Heartbeat {
        /// The drive's node id.
        node: u8,
    },
    /// Bus off or error passive.
    Bus,
    /// Anything else the backend cannot recover from.
    Other,
}

impl IoFault {
    /// The servo's [`mbfc_protocol::fault`] bit for it.
    pub fn fault_bit(self) -> u32 {
        use mbfc_protocol::fault;
        match self {
            IoFault::MissedFeedback { .. } => fault::IO_MISSED_FEEDBACK,
            IoFault::DriveFault { .. } => fault::IO_DRIVE_FAULT,
            IoFault::Heartbeat { .. } => fault::IO_HEARTBEAT,
            IoFault::Bus => fault::IO_BUS,
            IoFault::Other => fault::IO_OTHER,
        }
    }
}

impl std::fmt::Display for IoFault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            IoFault::MissedFeedback { node } => write!(f, "drive {node}: feedback missing"),
            IoFault::DriveFault { node, code } => {
                write!(f, "drive {node}: fault (code {code:#06x})")
            }
            IoFault::Heartbeat { node } => {
                write!(f, "drive {node}: heartbeat lost or unexpected boot-up")
            }
            IoFault::Bus => write!(f, "CAN bus off or error passive"),
            IoFault::Other => write!(f, "robot I/O failure"),
        }
    }
}

/// The hardware side of the servo. Implementations must not allocate, lock
/// or block beyond their own bounded wait in `read`.
pub trait RobotIo<const N: usize, const D: usize> {
    /// For logs: "sim", "can".
    fn name(&self) -> &'static str;
    /// A simulator, not a robot (the state's SIMULATED flag).
    fn simulated(&self) -> bool;
    /// Readings for this cycle. `cycle.period_ns` is the time that passed
    /// since the previous cycle's read.
    fn read(&mut self, cycle: &Cycle) -> Result<Readings<N, D>, IoFault>;
    /// Torques for this cycle (the same `cycle` as its `read`); they hold
    /// until the next `write`, over however many periods pass.
    fn write(&mut self, cycle: &Cycle, cmd: &Actuation<N, D>) -> Result<(), IoFault>;
    /// Command zero torque (and on drives, disable them); used on shutdown.
    fn torque_off(&mut self);
    /// The servo's mode, once before the first cycle and whenever it
    /// changes (before that cycle's `write`). Drives use it to reset their
    /// faults and enable again on the operator's reset, and to switch off
    /// after a safe stop's damping phase. The default ignores it.
    fn set_mode(&mut self, _mode: mbfc_protocol::ServoMode) {}
    /// Datagrams a network transport received from anyone but its configured
    /// peer, and ignored (None: no such transport). Read after the loop.
    fn foreign_datagrams(&self) -> Option<u64> {
        None
    }
}
