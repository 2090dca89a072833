//! The servo's robot as CANopen CiA 402 drives ([`CanRobotIo`]): one drive
//! node per joint, on one or more buses (each SocketCAN or an emulated bus,
//! cannelloni v2 over UDP, with `mbfc drive-sim` playing drives and force
//! sensor), each bus with its own CANopen master.
//!
//! The files: [`settings`] (what the backend is given, built at the edge
//! from the configuration), [`transport`], [`error`], `startup` (open,
//! start-up, enable), `joint` (per-joint feedback state), `robot_io` (the
//! [`RobotIo`](crate::RobotIo) impl), [`sensor`], [`load`], `trace`.
//!
//! Start-up ([`CanRobotIo::open`], blocking, before the real-time loop):
//! open the transport, NMT reset, configure every drive by SDO (mode 10 =
//! cyclic synchronous torque, PDO mappings, SYNC period, heartbeat; rated
//! torque checked), configure the force-sensor node (see [`sensor`]), NMT
//! start, enable the drives (0x06 → 0x07 → 0x0F) and wait for fresh
//! feedback from every node.
//!
//! Every servo cycle, allocation-free:
//! - [`RobotIo::read`](crate::RobotIo::read): SYNC on every bus at the cycle's time, TPDOs until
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
//! - [`RobotIo::write`](crate::RobotIo::write): controlword and target torque (per mille of the
//!   motor rated torque, through the gear ratio) in each drive's RPDO. The
//!   drives apply it on the next SYNC: one cycle of latency, as on real
//!   drives. Bus errors while sending are reported by the next `read`.
//!
//! The servo's mode ([`RobotIo::set_mode`](crate::RobotIo::set_mode)) drives the drives: Standby and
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

pub mod error;
mod joint;
pub mod load;
mod robot_io;
pub mod sensor;
pub mod settings;
mod startup;
mod trace;
pub mod transport;

pub use error::CanIoError;
pub use load::{BusLoadReport, CanLoadReport, can_load};
pub use mbfc_can::busload::FrameShare as FrameLoad;
pub use robot_io::{CanIoStats, CanRobotIo};
pub use settings::{BusSettings, CanIoOptions, CanIoSettings, TransportSettings, check_eds};
pub use trace::{TRACE_RING, TraceSummary, TraceTap, TraceThread};
pub use transport::Transport;

use crate::IoFault;
use mbfc_can::CanFault;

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
