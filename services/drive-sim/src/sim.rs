//! The bus side of the emulated robot, free of sockets and clocks so tests
//! can drive it frame by frame: N virtual CiA 402 drives (one per joint)
//! and the force-sensor node around the plant simulator (the paper's arm's
//! own plant, or the chain of any description), on one or more buses.
//!
//! With several buses each bus has its own SYNC; the first SYNC of a cycle,
//! on whichever bus, steps the plant, and every bus' nodes answer theirs
//! from the same sample. The torques a step uses are those each drive
//! applied at its own bus' previous SYNC, so every joint sees the same
//! latency whatever bus it is on.
//!
//! On each SYNC, in this order: step the plant one tick with the torques
//! the drives were applying since the previous SYNC (zero unless Operation
//! enabled), sample its encoders and force sensor into the nodes' TPDO
//! objects, then let every node take the SYNC (the drives apply the RPDO
//! latched since the previous SYNC and send their TPDOs). A torque the servo
//! computes from the feedback of SYNC k thus acts during the tick after
//! SYNC k+1 and shows in the feedback of SYNC k+2: one cycle more than the
//! in-process simulator, as on real drives.
//!
//! The drive-sim is an ordinary process; when it was descheduled and finds
//! several SYNCs queued, the TPDOs of all but the newest are discarded
//! ([`DriveSim::on_superseded_sync`]), as real drives discard synchronous
//! PDOs outside the synchronous window.

use crate::error::{DriveSimError, PlantError, SettingsError};
use mbfc_can::canopen::{CobKind, Identity, NodeId, classify};
use mbfc_can::drive::{DEFAULT_IDENTITY, DriveFeedback, Outbox, VirtualDrive, VirtualDriveConfig};
use mbfc_can::frame::BusError;
use mbfc_can::sensor::VirtualSensorNode;
use mbfc_can::units::AxisScaling;
use mbfc_can::{CanFrame, MonoTime};
use mbfc_config::{Config, DriveSimFaults, FaultClock, NodeIdentity};
use mbfc_io::SimPlant;
use mbfc_io::can::sensor;
use mbfc_sim::{ArmPlant, ChainModel, ChainPlant};
use nalgebra::{SVector, Vector2};
use std::sync::Arc;

/// What the drive simulator reads of the true plant, whatever its size.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantTruth {
    pub t: f64,
    pub q: Vec<f64>,
    pub qd: Vec<f64>,
    /// Tool position.
    pub x: Vec<f64>,
    /// Torque actually applied after the limits.
    pub tau_applied: Vec<f64>,
}

/// A plant behind the virtual drives: one tick per SYNC.
pub trait DrivePlant: Send {
    /// One tick under the joint torques `tau`.
    fn step(&mut self, tau: &[f64]);
    /// Encoder positions, their velocity, the force sensor's reading.
    fn sensed(&self) -> (Vec<f64>, Vec<f64>, Vec<f64>);
    fn truth(&self) -> PlantTruth;
    /// Simulated time, s.
    fn time(&self) -> f64;
    /// Holding brakes (a plant without them ignores it).
    fn set_brakes(&mut self, _on: bool) {}
}

/// What [`SimPlant`] does not give of a plant: its ground truth.
trait Truth {
    fn plant_truth(&self) -> PlantTruth;
}

impl PlantTruth {
    fn of<const N: usize, const D: usize>(
        t: f64,
        q: &SVector<f64, N>,
        qd: &SVector<f64, N>,
        x: &SVector<f64, D>,
        tau_applied: &SVector<f64, N>,
    ) -> PlantTruth {
        PlantTruth {
            t,
            q: q.iter().copied().collect(),
            qd: qd.iter().copied().collect(),
            x: x.iter().copied().collect(),
            tau_applied: tau_applied.iter().copied().collect(),
        }
    }
}

impl Truth for ArmPlant {
    fn plant_truth(&self) -> PlantTruth {
        let t = self.truth();
        PlantTruth::of(t.t, &t.q, &t.qd, &t.x, &t.tau_applied)
    }
}

impl<A: ChainModel<N, D>, const N: usize, const D: usize> Truth for ChainPlant<A, N, D> {
    fn plant_truth(&self) -> PlantTruth {
        let t = self.truth();
        PlantTruth::of(t.t, &t.q, &t.qd, &t.x, &t.tau_applied)
    }
}

/// A plant of the simulated backend (the paper's arm's `ArmPlant` or any
/// `ChainPlant`, through [`SimPlant`]) behind the drives: one tick per
/// SYNC, no desired force for the energy audit.
struct OnDrives<P, const N: usize, const D: usize>(P);

impl<P: SimPlant<N, D> + Truth + Send, const N: usize, const D: usize> DrivePlant
    for OnDrives<P, N, D>
{
    fn step(&mut self, tau: &[f64]) {
        self.0
            .step(&SVector::from_fn(|i, _| tau[i]), &SVector::zeros());
    }
    fn sensed(&self) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let (q, qd, fe) = self.0.sense();
        (
            q.iter().copied().collect(),
            qd.iter().copied().collect(),
            fe.iter().copied().collect(),
        )
    }
    fn truth(&self) -> PlantTruth {
        self.0.plant_truth()
    }
    fn time(&self) -> f64 {
        self.0.tick() as f64 * self.0.dt()
    }
    fn set_brakes(&mut self, on: bool) {
        self.0.set_brakes(on)
    }
}

/// The plant of a configuration: the paper's arm's own plant at the
/// telerobotic start (as it has always been), or the description's chain
/// at its start pose with `sim.payload_kg` (as the servo's `sim` backend
/// builds it).
pub fn plant_of(c: &Config) -> Result<Box<dyn DrivePlant>, PlantError> {
    if c.arm.is_present() {
        let plant = mbfc_scenario::plant::plant_params(c);
        let q0 = plant
            .arm
            .inverse_kinematics(&Vector2::from(c.telerobotic.start), c.arm.elbow_up)
            .unwrap_or_else(|_| Vector2::zeros());
        return Ok(Box::new(OnDrives::<_, 2, 2>(ArmPlant::new(plant, q0))));
    }
    mbfc_scenario::robot::dispatch(c, ChainOf).unwrap_or(Err(PlantError::NoRobot))
}

struct ChainOf;

impl mbfc_scenario::robot::WithArm for ChainOf {
    type Output = Result<Box<dyn DrivePlant>, PlantError>;
    fn run<A, const N: usize, const D: usize>(self, c: &Config, arm: A) -> Self::Output
    where
        A: ChainModel<N, D> + Copy + Send + Sync + std::fmt::Debug + 'static,
    {
        let q0 = mbfc_scenario::robot::start_q::<A, N, D>(c);
        let arm = mbfc_scenario::Payload::from_config(c, arm);
        let plant = mbfc_scenario::robot::chain_plant(c, arm, q0).map_err(PlantError::Chain)?;
        Ok(Box::new(OnDrives(plant)))
    }
}

/// A fault the schedule fired.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Injected {
    /// Seconds after the fault clock started.
    pub t_s: f64,
    pub what: FaultKind,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultKind {
    DropTpdos { node: u8, cycles: u32 },
    Emergency { node: u8, code: u16 },
    HeartbeatStop { node: u8 },
    BusOff,
    LateTpdos { node: u8, us: u32, cycles: u32 },
    Reboot { node: u8 },
}

impl std::fmt::Display for FaultKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FaultKind::DropTpdos { node, cycles } => {
                write!(f, "node {node} drops its TPDOs for {cycles} SYNCs")
            }
            FaultKind::Emergency { node, code } => write!(f, "node {node} sends EMCY {code:#06x}"),
            FaultKind::HeartbeatStop { node } => write!(f, "node {node} stops its heartbeat"),
            FaultKind::BusOff => write!(f, "bus-off error frame"),
            FaultKind::Reboot { node } => write!(f, "node {node} reboots (a power glitch)"),
            FaultKind::LateTpdos { node, us, cycles } => {
                write!(
                    f,
                    "node {node} sends its TPDOs {us} µs late for {cycles} SYNCs"
                )
            }
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct Pending {
    at_s: f64,
    what: FaultKind,
    done: bool,
}

/// The identity the `i`-th virtual node of a kind answers: the configured
/// one (the serial number, if none is configured, is the node id).
fn identity(id: &NodeIdentity, i: usize, node: NodeId) -> Identity {
    Identity {
        vendor_id: id.vendor_id,
        product_code: id.product_code,
        revision: id.revision.unwrap_or(DEFAULT_IDENTITY.revision),
        serial: id
            .serial_numbers
            .get(i)
            .copied()
            .unwrap_or(u32::from(node.get())),
    }
}

/// The emulated bus's nodes around the plant.
pub struct DriveSim {
    drives: Vec<VirtualDrive>,
    /// The bus of each drive.
    drive_bus: Vec<usize>,
    sensor: VirtualSensorNode,
    sensor_bus: usize,
    /// The sensor's components (2: Fx, Fy; 3: Fx, Fy, Fz).
    force_dims: usize,
    plant: Box<dyn DrivePlant>,
    /// What each bus' nodes send.
    outs: Vec<Outbox>,
    /// SYNCs seen on each bus.
    bus_syncs: Vec<u64>,
    clock: FaultClock,
    clock_start: Option<MonoTime>,
    faults: Vec<Pending>,
    injected: Vec<Injected>,
    /// What the drives did by themselves (their SYNC watchdog), for the log.
    notices: Vec<String>,
    syncs: u64,
    discarded_tpdos: u64,
}

/// What the emulated robot is made of, from the validated configuration
/// ([`from_config`](Self::from_config)): the nodes, their scaling, the
/// plant and the fault schedule.
#[derive(Clone)]
pub struct DriveSimSettings {
    /// One drive per joint, in joint order.
    pub drives: Vec<DriveSpec>,
    /// A drive with torque on faults itself after this long without SYNC (0: off).
    pub sync_watchdog_ms: u32,
    pub sensor: NodeId,
    pub sensor_identity: Identity,
    /// The bus the sensor is on, and how many buses there are.
    pub sensor_bus: usize,
    pub buses: usize,
    /// The sensor's components (the task's dimension).
    pub force_dims: usize,
    /// Builds the plant, at rest at its start.
    pub plant: Arc<dyn Fn() -> Result<Box<dyn DrivePlant>, PlantError> + Send + Sync>,
    pub faults: DriveSimFaults,
}

impl std::fmt::Debug for DriveSimSettings {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DriveSimSettings")
            .field("drives", &self.drives)
            .field("sensor", &self.sensor)
            .field("sensor_bus", &self.sensor_bus)
            .field("buses", &self.buses)
            .field("force_dims", &self.force_dims)
            .finish_non_exhaustive()
    }
}

/// One virtual drive: its node, the identity (0x1018) it answers, its
/// units and its bus.
#[derive(Debug, Clone, Copy)]
pub struct DriveSpec {
    pub node: NodeId,
    pub identity: Identity,
    pub scaling: AxisScaling,
    pub bus: usize,
}

impl DriveSimSettings {
    /// `can.*` (nodes, their units and buses, watchdog,
    /// `can.drive_sim_faults`) and the robot's plant. A node id that is
    /// none is refused.
    pub fn from_config(c: &Config) -> Result<DriveSimSettings, SettingsError> {
        let node = |id: u8, field: &'static str| {
            NodeId::new(id).ok_or(SettingsError::NodeId { field, id })
        };
        let ids = &c.can.identity;
        let layout = c.can.bus_layout();
        let bus_of = |j: usize| {
            layout
                .iter()
                .position(|b| b.joints.contains(&j))
                .unwrap_or(0)
        };
        let drives = c
            .can_drives()
            .iter()
            .enumerate()
            .map(|(i, d)| {
                let n = node(d.node, "can.joint_nodes")?;
                Ok(DriveSpec {
                    node: n,
                    identity: identity(&ids.drives, i, n),
                    scaling: d.scaling(),
                    bus: bus_of(i),
                })
            })
            .collect::<Result<Vec<_>, SettingsError>>()?;
        let sensor = node(c.can.force_sensor_node, "can.force_sensor_node")?;
        let config = Arc::new(c.clone());
        Ok(DriveSimSettings {
            drives,
            sync_watchdog_ms: c.can.drive_sim_sync_watchdog_ms,
            sensor,
            sensor_identity: identity(&ids.force_sensor, 0, sensor),
            sensor_bus: layout.iter().position(|b| b.force_sensor).unwrap_or(0),
            buses: layout.len(),
            force_dims: c.can_force_dims(),
            plant: Arc::new(move || plant_of(&config)),
            faults: c.can.drive_sim_faults.clone(),
        })
    }
}

impl DriveSim {
    /// The drives, the sensor node and the plant (powered off).
    pub fn new(c: &DriveSimSettings) -> Result<DriveSim, DriveSimError> {
        let mut drives = Vec::new();
        for d in &c.drives {
            drives.push(
                VirtualDrive::new(VirtualDriveConfig {
                    sync_watchdog_ms: c.sync_watchdog_ms,
                    identity: d.identity,
                    ..VirtualDriveConfig::new(d.node, d.scaling)
                })
                .map_err(|source| DriveSimError::Drive {
                    node: d.node,
                    source,
                })?,
            );
        }
        let sensor =
            VirtualSensorNode::new(c.sensor, sensor::profile(c.force_dims), c.sensor_identity);
        let buses = c.buses.max(1);
        let f = &c.faults;
        let faults = [
            (
                f.drop_tpdos_s,
                FaultKind::DropTpdos {
                    node: f.drop_tpdos_node,
                    cycles: f.drop_tpdos_cycles,
                },
            ),
            (
                f.emcy_s,
                FaultKind::Emergency {
                    node: f.emcy_node,
                    code: f.emcy_code,
                },
            ),
            (
                f.heartbeat_stop_s,
                FaultKind::HeartbeatStop {
                    node: f.heartbeat_stop_node,
                },
            ),
            (f.bus_off_s, FaultKind::BusOff),
            (
                f.late_tpdos_s,
                FaultKind::LateTpdos {
                    node: f.late_tpdos_node,
                    us: f.late_tpdos_us,
                    cycles: f.late_tpdos_cycles,
                },
            ),
            (
                f.reboot_s,
                FaultKind::Reboot {
                    node: f.reboot_node,
                },
            ),
        ]
        .into_iter()
        .filter(|(t, _)| *t >= 0.0)
        .map(|(at_s, what)| Pending {
            at_s,
            what,
            done: false,
        })
        .collect();
        Ok(DriveSim {
            drive_bus: c.drives.iter().map(|d| d.bus.min(buses - 1)).collect(),
            drives,
            sensor,
            sensor_bus: c.sensor_bus.min(buses - 1),
            force_dims: c.force_dims,
            plant: (c.plant)()?,
            outs: (0..buses).map(|_| Outbox::new()).collect(),
            bus_syncs: vec![0; buses],
            clock: f.from,
            clock_start: None,
            faults,
            injected: Vec::new(),
            notices: Vec::new(),
            syncs: 0,
            discarded_tpdos: 0,
        })
    }

    /// Power-on of every node: boot-up messages.
    pub fn power_on(&mut self, now: MonoTime) {
        for (d, b) in self.drives.iter_mut().zip(&self.drive_bus) {
            d.power_on(now, &mut self.outs[*b]);
        }
        self.sensor.power_on(now, &mut self.outs[self.sensor_bus]);
    }

    /// The buses.
    pub fn bus_count(&self) -> usize {
        self.outs.len()
    }

    /// Frames to send on the first bus (empty with
    /// [`clear_outbox`](Self::clear_outbox)).
    pub fn outbox(&self) -> &[CanFrame] {
        self.outs[0].as_slice()
    }

    /// Frames to send on bus `bus`.
    pub fn bus_outbox(&self, bus: usize) -> &[CanFrame] {
        self.outs[bus].as_slice()
    }

    /// Empties every bus' outbox.
    pub fn clear_outbox(&mut self) {
        for o in &mut self.outs {
            o.clear();
        }
    }

    /// A SYNC whose synchronous window is already over: a later SYNC is
    /// queued behind it (the drive-sim was descheduled). The plant steps and
    /// the nodes take it as usual, but their TPDOs for it are discarded, as a
    /// drive discards synchronous TPDOs outside the synchronous window
    /// (CiA 301, object 0x1007): otherwise they would reach the master after
    /// its next SYNC and pass for the answer to that one.
    pub fn on_superseded_sync(&mut self, f: &CanFrame, now: MonoTime) {
        self.on_bus_superseded_sync(0, f, now)
    }

    /// [`on_superseded_sync`](Self::on_superseded_sync) on bus `bus`.
    pub fn on_bus_superseded_sync(&mut self, bus: usize, f: &CanFrame, now: MonoTime) {
        let before = self.outs[bus].len();
        self.on_bus_frame(bus, f, now);
        let mut keep = [CanFrame::default(); Outbox::CAPACITY];
        let mut n = 0;
        for (i, g) in self.outs[bus].as_slice().iter().enumerate() {
            let tpdo = g
                .std_id()
                .is_some_and(|id| matches!(classify(id), CobKind::Tpdo(..)));
            if i < before || !tpdo {
                keep[n] = *g;
                n += 1;
            } else {
                self.discarded_tpdos += 1;
            }
        }
        self.outs[bus].clear();
        for g in &keep[..n] {
            self.outs[bus].push(*g);
        }
    }

    /// TPDOs discarded because their synchronous window was over.
    pub fn discarded_tpdos(&self) -> u64 {
        self.discarded_tpdos
    }

    /// One frame from the (first) bus.
    pub fn on_frame(&mut self, f: &CanFrame, now: MonoTime) {
        self.on_bus_frame(0, f, now)
    }

    /// One frame from bus `bus`: its nodes take it.
    pub fn on_bus_frame(&mut self, bus: usize, f: &CanFrame, now: MonoTime) {
        let is_sync = f.std_id().is_some_and(|id| classify(id) == CobKind::Sync);
        if is_sync {
            self.on_sync(bus, f, now);
        } else {
            self.deliver(bus, f, now);
        }
    }

    /// `f` to the nodes on `bus`.
    fn deliver(&mut self, bus: usize, f: &CanFrame, now: MonoTime) {
        for (d, b) in self.drives.iter_mut().zip(&self.drive_bus) {
            if *b == bus {
                d.on_frame(f, now, &mut self.outs[bus]);
            }
        }
        if self.sensor_bus == bus {
            self.sensor.on_frame(f, now, &mut self.outs[bus]);
        }
    }

    fn on_sync(&mut self, bus: usize, f: &CanFrame, now: MonoTime) {
        self.bus_syncs[bus] += 1;
        // The first SYNC of a cycle on any bus steps the plant.
        if self.bus_syncs[bus] > self.syncs {
            self.tick();
        }
        self.deliver(bus, f, now);
        if self.clock_start.is_none() {
            let torque = self.drives.iter().any(|d| d.torque_command_nm() != 0.0);
            if self.clock == FaultClock::FirstSync || torque {
                self.clock_start = Some(now);
            }
        }
        self.run_schedule(now);
    }

    /// The tick since the previous SYNC, under the torques the drives
    /// applied during it; the sample every node then answers with.
    fn tick(&mut self) {
        self.syncs += 1;
        let tau: Vec<f64> = self.drives.iter().map(|d| d.torque_command_nm()).collect();
        // A robot whose drives all hold zero torque rests on its brakes,
        // as the simulated backend's does out of Enabled.
        self.plant.set_brakes(tau.iter().all(|t| *t == 0.0));
        self.plant.step(&tau);
        let (q, qd, fe) = self.plant.sensed();
        let applied = self.plant.truth().tau_applied;
        for (i, d) in self.drives.iter_mut().enumerate() {
            d.set_feedback(DriveFeedback {
                position_rad: q.get(i).copied().unwrap_or(0.0),
                velocity_rad_s: qd.get(i).copied().unwrap_or(0.0),
                torque_nm: applied.get(i).copied().unwrap_or(0.0),
            });
        }
        let fe: Vec<f64> = (0..self.force_dims)
            .map(|i| fe.get(i).copied().unwrap_or(0.0))
            .collect();
        self.sensor.set_payload(sensor::encode(&fe));
    }

    /// Heartbeats, delayed TPDOs, scheduled faults due at `now`.
    pub fn poll(&mut self, now: MonoTime) {
        for (d, b) in self.drives.iter_mut().zip(&self.drive_bus) {
            let was_lost = d.sync_lost();
            d.poll(now, &mut self.outs[*b]);
            if !was_lost && d.sync_lost() {
                self.notices.push(format!(
                    "node {}: no SYNC from the master: fault (EMCY 0x8700), torque off",
                    d.node().get()
                ));
            }
        }
        self.sensor.poll(now, &mut self.outs[self.sensor_bus]);
        self.run_schedule(now);
    }

    fn run_schedule(&mut self, now: MonoTime) {
        let Some(start) = self.clock_start else {
            return;
        };
        let t = now.nanos_since(start) as f64 * 1e-9;
        for i in 0..self.faults.len() {
            let p = self.faults[i];
            if p.done || t < p.at_s {
                continue;
            }
            self.faults[i].done = true;
            self.inject(p.what, now);
            self.injected.push(Injected {
                t_s: t,
                what: p.what,
            });
        }
    }

    fn drive_index(&self, node: u8) -> Option<usize> {
        self.drives.iter().position(|d| d.node().get() == node)
    }

    /// Applies a fault now.
    pub fn inject(&mut self, what: FaultKind, now: MonoTime) {
        let sensor = |node: u8, s: &VirtualSensorNode| s.node().get() == node;
        let sb = self.sensor_bus;
        let bus_of = |i: usize, s: &Self| s.drive_bus[i];
        match what {
            FaultKind::DropTpdos { node, cycles } => {
                if let Some(i) = self.drive_index(node) {
                    self.drives[i].inject_drop_tpdos(cycles);
                } else if sensor(node, &self.sensor) {
                    self.sensor.inject_drop_tpdos(cycles);
                }
            }
            FaultKind::Emergency { node, code } => {
                if let Some(i) = self.drive_index(node) {
                    let b = bus_of(i, self);
                    self.drives[i].inject_emergency(code, true, &mut self.outs[b]);
                } else if sensor(node, &self.sensor) {
                    self.sensor.inject_emergency(code, &mut self.outs[sb]);
                }
            }
            FaultKind::HeartbeatStop { node } => {
                if let Some(i) = self.drive_index(node) {
                    self.drives[i].set_heartbeat_enabled(false);
                } else if sensor(node, &self.sensor) {
                    self.sensor.set_heartbeat_enabled(false);
                }
            }
            FaultKind::BusOff => self.outs[0].push(BusError::BusOff.to_frame()),
            FaultKind::Reboot { node } => {
                if let Some(i) = self.drive_index(node) {
                    let b = bus_of(i, self);
                    self.drives[i].reboot(now, &mut self.outs[b]);
                } else if sensor(node, &self.sensor) {
                    self.sensor.reboot(now, &mut self.outs[sb]);
                }
            }
            FaultKind::LateTpdos { node, us, cycles } => {
                let ns = u64::from(us) * 1000;
                if let Some(i) = self.drive_index(node) {
                    self.drives[i].inject_tpdo_delay(ns, cycles);
                } else if sensor(node, &self.sensor) {
                    self.sensor.inject_tpdo_delay(ns, cycles);
                }
            }
        }
    }

    /// Drive notices since the last call (e.g. a SYNC watchdog that fired).
    pub fn take_notices(&mut self) -> Vec<String> {
        std::mem::take(&mut self.notices)
    }

    /// Faults fired so far, in order.
    pub fn injected(&self) -> &[Injected] {
        &self.injected
    }

    /// The fault clock's start, once running.
    pub fn clock_start(&self) -> Option<MonoTime> {
        self.clock_start
    }

    pub fn plant(&self) -> &dyn DrivePlant {
        self.plant.as_ref()
    }

    pub fn drives(&self) -> &[VirtualDrive] {
        &self.drives
    }

    pub fn sensor_node(&self) -> &VirtualSensorNode {
        &self.sensor
    }

    /// Cycles: the plant's ticks (each bus' SYNCs, counted once).
    pub fn syncs(&self) -> u64 {
        self.syncs
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mbfc_can::canopen::{NmtCommand, SyncProducer};
    use mbfc_can::pdo;

    fn started(c: &Config) -> DriveSim {
        let mut s = DriveSim::new(&DriveSimSettings::from_config(c).unwrap()).unwrap();
        let t = MonoTime::from_millis(1);
        s.power_on(t);
        s.on_frame(&NmtCommand::Start.frame(None), t);
        s.clear_outbox();
        s
    }

    #[test]
    fn sync_steps_the_plant_once_and_only_sync() {
        let c = Config::default();
        let mut s = started(&c);
        let mut sync = SyncProducer::new(0);
        for k in 1..=5u64 {
            s.on_frame(&sync.next_frame(), MonoTime::from_millis(1 + k));
            s.on_frame(
                &pdo::rpdo1_frame(s.drives()[0].node(), 0, 0),
                MonoTime::from_millis(1 + k),
            );
            assert_eq!(s.syncs(), k);
            assert!((s.plant().time() - k as f64 * c.control.period_s).abs() < 1e-12);
        }
    }

    #[test]
    fn a_superseded_sync_steps_the_plant_but_sends_no_tpdo() {
        let c = Config::default();
        let mut s = started(&c);
        // Configure TPDO1 of every node the way the master does: the
        // defaults of a drive already send the statusword on SYNC.
        let t = MonoTime::from_millis(5);
        let node = s.drives()[0].node();
        s.on_frame(
            &mbfc_can::canopen::sdo::download_request(
                node,
                0x1800,
                2,
                mbfc_can::canopen::sdo::SdoData::from_slice(&[1]),
            ),
            t,
        );
        s.clear_outbox();
        let mut sync = SyncProducer::new(0);
        s.on_frame(&sync.next_frame(), t);
        let tpdos = |s: &DriveSim| {
            s.outbox()
                .iter()
                .filter(|f| matches!(classify(f.id() as u16), CobKind::Tpdo(..)))
                .count()
        };
        assert!(tpdos(&s) > 0);
        s.clear_outbox();
        s.on_superseded_sync(&sync.next_frame(), t);
        assert_eq!(tpdos(&s), 0);
        assert_eq!(s.syncs(), 2);
        assert!((s.plant().time() - 2.0 * c.control.period_s).abs() < 1e-12);
        assert!(s.discarded_tpdos() > 0);
        // Other frames (an EMCY) survive.
        s.inject(
            FaultKind::Emergency {
                node: 1,
                code: 0x2310,
            },
            t,
        );
        s.on_superseded_sync(&sync.next_frame(), t);
        assert!(s.outbox().iter().any(|f| f.id() == 0x081));
    }

    #[test]
    fn fault_clock_waits_for_the_first_torque() {
        let mut c = Config::default();
        c.can.drive_sim_faults.bus_off_s = 0.0;
        let mut s = started(&c);
        let mut sync = SyncProducer::new(0);
        s.on_frame(&sync.next_frame(), MonoTime::from_millis(10));
        s.poll(MonoTime::from_millis(10_000));
        assert!(s.injected().is_empty(), "no torque yet: no fault clock");
        c.can.drive_sim_faults.from = FaultClock::FirstSync;
        let mut s = started(&c);
        s.on_frame(&sync.next_frame(), MonoTime::from_millis(10));
        assert_eq!(s.injected().len(), 1);
        assert_eq!(s.injected()[0].what, FaultKind::BusOff);
        assert!(s.outbox().iter().any(|f| f.is_error()));
    }
}
