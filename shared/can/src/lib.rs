//! CAN transports and the CANopen (CiA 301 / CiA 402) subset mbfc needs.
//!
//! Layers, bottom up:
//! - [`frame`]: a `Copy`, allocation-free [`CanFrame`] and Linux
//!   error-frame decoding ([`BusError`]);
//! - [`time`]: [`MonoTime`] (`CLOCK_MONOTONIC`) and `ppoll` on absolute
//!   deadlines;
//! - [`transport`]: the [`CanBus`] trait, [`SocketCanBus`] (socketcan 4),
//!   [`UdpCanBus`] (cannelloni v2 over UDP) and a [`CannelloniHub`];
//! - [`canopen`]: CiA 301 COB-IDs, NMT, SYNC, EMCY, heartbeat, SDO client;
//! - [`cia402`]: the drive state machine, both master and drive side;
//! - [`od`], [`pdo`], [`units`]: object indices, the torque-mode PDO
//!   layout, and SI ↔ drive unit conversions;
//! - [`master`]: [`CanopenMaster`], start-up and the per-cycle exchange;
//! - [`device`]: virtual devices sharing one CANopen node behaviour and
//!   an object dictionary description: [`drive`] ([`VirtualDrive`], a
//!   simulated CiA 402 drive) and [`sensor`]
//!   ([`sensor::VirtualSensorNode`], a non-drive node such as a force
//!   sensor sending one TPDO per SYNC);
//! - [`eds`]: CiA 306 EDS files written from a device's dictionary, and
//!   read back to check a master's PDO mappings;
//! - [`scan`]: a bus scan (NMT state, device type, identity, device name
//!   of every node in a range), for `mbfc can-scan`;
//! - [`trace`]: `candump -L` log writer; [`busload`]: bus-load arithmetic.

#![deny(missing_docs)]

pub mod busload;
pub mod canopen;
pub mod cia402;
pub mod device;
pub mod eds;
pub mod frame;
pub mod master;
pub mod od;
pub mod pdo;
pub mod scan;
pub mod time;
pub mod trace;
pub mod transport;
pub mod units;

pub use canopen::NodeId;
pub use device::{drive, sensor};
pub use drive::VirtualDrive;
pub use frame::{BusError, CanFrame};
pub use master::{CanFault, CanopenMaster, CycleResult, MAX_AXES, MAX_SENSORS};
pub use time::MonoTime;
pub use transport::{CanBus, CanError, CannelloniHub, HubHandle, SocketCanBus, UdpCanBus};
