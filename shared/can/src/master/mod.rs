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
//!
//! The stages live in their own modules: [`config`](MasterConfig) (what
//! the master is given), `fault` ([`CanFault`]), `startup`
//! ([`StartupPlan`], [`CanopenMaster::start_up`]), `reconfig` (a node that
//! rebooted is configured again inside the cyclic exchange), `cycle` (the
//! exchange itself), and `watch`, the heartbeat/TPDO/boot-up watch every
//! node, axis or sensor, shares.

use std::time::Duration;

use crate::canopen::{NodeId, SyncProducer};
use crate::cia402::{DriveState, Goal, Sequencer};
use crate::time::MonoTime;

mod config;
mod cycle;
mod fault;
mod reconfig;
mod startup;
mod watch;

pub use config::{
    AxisConfig, ConfigError, ExpectedIdentity, MasterConfig, SensorNodeConfig, StartupReset,
};
pub use cycle::{AxisFeedback, Commands, CycleResult, SensorFeedback};
pub use fault::{CanFault, FaultList};
pub use startup::{IdentityField, IdentityMismatch, ReadCheck, SdoStep, StartupError, StartupPlan};

use reconfig::{ConfigState, Reconfigure};
use watch::NodeWatch;

/// Axes per master (per bus). Classic CAN at 1 Mbit/s and 1 kHz carries
/// about two to four torque-mode axes (see [`crate::busload`]).
pub const MAX_AXES: usize = 4;

/// Sensor nodes per master.
pub const MAX_SENSORS: usize = 2;

/// A drive: its watch, its CiA 402 sequencer and its latest process data.
#[derive(Clone, Copy, Debug)]
struct Axis {
    cfg: AxisConfig,
    watch: NodeWatch,
    seq: Sequencer,
    statusword: u16,
    position: i32,
    velocity: i32,
    torque: i16,
    /// Its drive fault (Fault reaction active / Fault) was reported.
    fault_reported: bool,
    cw: u16,
    target: i16,
}

impl Axis {
    fn new(cfg: AxisConfig, heartbeat_timeout_ms: u16) -> Axis {
        let need = if cfg.feedback.tpdo_count() == 2 {
            0b11
        } else {
            0b01
        };
        Axis {
            cfg,
            watch: NodeWatch::new(cfg.node, need, heartbeat_timeout_ms),
            seq: Sequencer::new(),
            statusword: 0,
            position: 0,
            velocity: 0,
            torque: 0,
            fault_reported: false,
            cw: 0,
            target: 0,
        }
    }
}

/// A sensor node: its watch and its latest TPDO1.
#[derive(Clone, Copy, Debug)]
struct Sensor {
    cfg: SensorNodeConfig,
    watch: NodeWatch,
    data: [u8; 8],
}

impl Sensor {
    fn new(cfg: SensorNodeConfig, heartbeat_timeout_ms: u16) -> Sensor {
        Sensor {
            cfg,
            watch: NodeWatch::new(cfg.node, 0b01, heartbeat_timeout_ms),
            data: [0; 8],
        }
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
    sync_counter_overflow: u8,
    sync: SyncProducer,
    started: bool,
    cycles: u64,
    /// The rebooted node being configured again, one SDO per cycle.
    reconfig: Option<Reconfigure>,
}

impl CanopenMaster {
    /// Validates the configuration; allocates nothing afterwards.
    pub fn new(config: &MasterConfig) -> Result<CanopenMaster, ConfigError> {
        let timeout_ms = config.validate()?;
        let mut axes = [None; MAX_AXES];
        for (slot, a) in axes.iter_mut().zip(&config.axes) {
            *slot = Some(Axis::new(*a, timeout_ms));
        }
        let mut sensors = [None; MAX_SENSORS];
        for (slot, s) in sensors.iter_mut().zip(&config.sensors) {
            *slot = Some(Sensor::new(*s, timeout_ms));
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
            sync_counter_overflow: config.sync_counter_overflow,
            sync: SyncProducer::new(config.sync_counter_overflow),
            started: false,
            cycles: 0,
            reconfig: None,
        })
    }

    /// Node id of axis `i`.
    pub fn node(&self, i: usize) -> Option<NodeId> {
        self.axes.get(i)?.as_ref().map(|a| a.cfg.node)
    }

    /// Number of sensor nodes.
    pub fn sensor_count(&self) -> usize {
        self.n_sensors
    }

    /// Node id of sensor node `i`.
    pub fn sensor_node(&self, i: usize) -> Option<NodeId> {
        self.sensors.get(i)?.as_ref().map(|s| s.cfg.node)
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

    fn sensor_by_node(&mut self, node: NodeId) -> Option<&mut Sensor> {
        self.sensors
            .iter_mut()
            .flatten()
            .find(|s| s.cfg.node == node)
    }

    /// Every node's watch: axes first, then sensor nodes.
    fn watches(&self) -> impl Iterator<Item = &NodeWatch> {
        let axes = self.axes.iter().flatten().map(|a| &a.watch);
        axes.chain(self.sensors.iter().flatten().map(|s| &s.watch))
    }

    fn watches_mut(&mut self) -> impl Iterator<Item = &mut NodeWatch> {
        let axes = self.axes.iter_mut().flatten().map(|a| &mut a.watch);
        axes.chain(self.sensors.iter_mut().flatten().map(|s| &mut s.watch))
    }

    fn watch_mut(&mut self, node: NodeId) -> Option<&mut NodeWatch> {
        self.watches_mut().find(|w| w.node == node)
    }

    /// Every node the master talks to, axes first, in a fixed-size array
    /// (so the bus can be borrowed while iterating).
    fn node_list(&self) -> [Option<NodeId>; MAX_AXES + MAX_SENSORS] {
        let mut nodes = [None; MAX_AXES + MAX_SENSORS];
        for (slot, w) in nodes.iter_mut().zip(self.watches()) {
            *slot = Some(w.node);
        }
        nodes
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
        }
        for w in self.watches_mut() {
            if w.config == ConfigState::Failed {
                w.config = ConfigState::Pending;
            }
        }
    }

    /// Watch every node afresh once a fault reset is through: heartbeat
    /// losses, missing TPDOs and drive faults that were reported once are
    /// reported again if they persist (a lost heartbeat consumer restarts
    /// its timeout at `now`). Call it after the drives had the time to
    /// leave Fault, or a drive still resetting is reported again.
    pub fn rearm(&mut self, now: MonoTime) {
        for w in self.watches_mut() {
            w.rearm(now);
        }
        for a in self.axes_mut() {
            a.fault_reported = false;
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
}
