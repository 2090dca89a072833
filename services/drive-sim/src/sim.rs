//! The bus side of the emulated robot, free of sockets and clocks so tests
//! can drive it frame by frame: two virtual CiA 402 drives (one per joint)
//! and the force-sensor node around the plant simulator.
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

use mbfc_can::canopen::{CobKind, Identity, NodeId, classify};
use mbfc_can::drive::{DEFAULT_IDENTITY, DriveFeedback, Outbox, VirtualDrive, VirtualDriveConfig};
use mbfc_can::frame::BusError;
use mbfc_can::sensor::VirtualSensorNode;
use mbfc_can::units::AxisScaling;
use mbfc_can::{CanFrame, MonoTime};
use mbfc_config::{Config, DriveSimFaults, FaultClock, NodeIdentity};
use mbfc_io::can::sensor;
use mbfc_sim::{ArmPlant, ArmPlantParams};
use nalgebra::Vector2;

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
    sensor: VirtualSensorNode,
    plant: ArmPlant,
    out: Outbox,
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
#[derive(Debug, Clone)]
pub struct DriveSimSettings {
    /// One drive per joint, in joint order, and the identity (0x1018) it answers.
    pub drives: Vec<(NodeId, Identity)>,
    pub scaling: AxisScaling,
    /// A drive with torque on faults itself after this long without SYNC (0: off).
    pub sync_watchdog_ms: u32,
    pub sensor: NodeId,
    pub sensor_identity: Identity,
    /// The plant, at rest at `q0`.
    pub plant: ArmPlantParams,
    pub q0: Vector2<f64>,
    pub faults: DriveSimFaults,
}

impl DriveSimSettings {
    /// `can.*` (nodes, scaling, watchdog, `can.drive_sim_faults`) and the
    /// plant of the telerobotic start. A node id that is none is refused.
    pub fn from_config(c: &Config) -> Result<DriveSimSettings, String> {
        let node = |id: u8, field: &str| NodeId::new(id).ok_or_else(|| format!("{field}: {id}"));
        let ids = &c.can.identity;
        let drives = c
            .can
            .joint_nodes
            .iter()
            .enumerate()
            .map(|(i, id)| {
                let n = node(*id, "can.joint_nodes")?;
                Ok((n, identity(&ids.drives, i, n)))
            })
            .collect::<Result<Vec<_>, String>>()?;
        let sensor = node(c.can.force_sensor_node, "can.force_sensor_node")?;
        let plant = mbfc_scenario::plant::plant_params(c);
        let q0 = plant
            .arm
            .inverse_kinematics(&Vector2::from(c.telerobotic.start), c.arm.elbow_up)
            .unwrap_or_else(|_| Vector2::zeros());
        Ok(DriveSimSettings {
            drives,
            scaling: mbfc_io::can::axis_scaling(c),
            sync_watchdog_ms: c.can.drive_sim_sync_watchdog_ms,
            sensor,
            sensor_identity: identity(&ids.force_sensor, 0, sensor),
            plant,
            q0,
            faults: c.can.drive_sim_faults.clone(),
        })
    }
}

impl DriveSim {
    /// The drives, the sensor node and the plant (powered off).
    pub fn new(c: &DriveSimSettings) -> Result<DriveSim, String> {
        let mut drives = Vec::new();
        for &(node, identity) in &c.drives {
            drives.push(
                VirtualDrive::new(VirtualDriveConfig {
                    sync_watchdog_ms: c.sync_watchdog_ms,
                    identity,
                    ..VirtualDriveConfig::new(node, c.scaling)
                })
                .map_err(|e| format!("{node}: {e}"))?,
            );
        }
        let sensor = VirtualSensorNode::new(c.sensor, &sensor::FORCE_SENSOR, c.sensor_identity);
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
            drives,
            sensor,
            plant: ArmPlant::new(c.plant, c.q0),
            out: Outbox::new(),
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
        for d in &mut self.drives {
            d.power_on(now, &mut self.out);
        }
        self.sensor.power_on(now, &mut self.out);
    }

    /// Frames to send (drain with [`take_outbox`](Self::take_outbox)).
    pub fn outbox(&self) -> &[CanFrame] {
        self.out.as_slice()
    }

    /// Empties the outbox.
    pub fn clear_outbox(&mut self) {
        self.out.clear();
    }

    /// A SYNC whose synchronous window is already over: a later SYNC is
    /// queued behind it (the drive-sim was descheduled). The plant steps and
    /// the nodes take it as usual, but their TPDOs for it are discarded, as a
    /// drive discards synchronous TPDOs outside the synchronous window
    /// (CiA 301, object 0x1007): otherwise they would reach the master after
    /// its next SYNC and pass for the answer to that one.
    pub fn on_superseded_sync(&mut self, f: &CanFrame, now: MonoTime) {
        let before = self.out.len();
        self.on_frame(f, now);
        let mut keep = [CanFrame::default(); Outbox::CAPACITY];
        let mut n = 0;
        for (i, g) in self.out.as_slice().iter().enumerate() {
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
        self.out.clear();
        for g in &keep[..n] {
            self.out.push(*g);
        }
    }

    /// TPDOs discarded because their synchronous window was over.
    pub fn discarded_tpdos(&self) -> u64 {
        self.discarded_tpdos
    }

    /// One frame from the bus.
    pub fn on_frame(&mut self, f: &CanFrame, now: MonoTime) {
        let is_sync = f.std_id().is_some_and(|id| classify(id) == CobKind::Sync);
        if is_sync {
            self.on_sync(f, now);
        } else {
            for d in &mut self.drives {
                d.on_frame(f, now, &mut self.out);
            }
            self.sensor.on_frame(f, now, &mut self.out);
        }
    }

    fn on_sync(&mut self, f: &CanFrame, now: MonoTime) {
        self.syncs += 1;
        // The tick since the previous SYNC, under the torques applied during it.
        let mut tau = Vector2::zeros();
        for (i, d) in self.drives.iter().enumerate().take(2) {
            tau[i] = d.torque_command_nm();
        }
        self.plant.step(&tau, &Vector2::zeros());
        let s = self.plant.sense();
        let applied = self.plant.truth().tau_applied;
        for (i, d) in self.drives.iter_mut().enumerate().take(2) {
            d.set_feedback(DriveFeedback {
                position_rad: s.q[i],
                velocity_rad_s: s.qd[i],
                torque_nm: applied[i],
            });
        }
        self.sensor
            .set_payload(sensor::encode_force(s.fe[0], s.fe[1]));
        for d in &mut self.drives {
            d.on_frame(f, now, &mut self.out);
        }
        self.sensor.on_frame(f, now, &mut self.out);
        if self.clock_start.is_none() {
            let torque = self.drives.iter().any(|d| d.torque_command_nm() != 0.0);
            if self.clock == FaultClock::FirstSync || torque {
                self.clock_start = Some(now);
            }
        }
        self.run_schedule(now);
    }

    /// Heartbeats, delayed TPDOs, scheduled faults due at `now`.
    pub fn poll(&mut self, now: MonoTime) {
        for d in &mut self.drives {
            let was_lost = d.sync_lost();
            d.poll(now, &mut self.out);
            if !was_lost && d.sync_lost() {
                self.notices.push(format!(
                    "node {}: no SYNC from the master: fault (EMCY 0x8700), torque off",
                    d.node().get()
                ));
            }
        }
        self.sensor.poll(now, &mut self.out);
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
                    self.drives[i].inject_emergency(code, true, &mut self.out);
                } else if sensor(node, &self.sensor) {
                    self.sensor.inject_emergency(code, &mut self.out);
                }
            }
            FaultKind::HeartbeatStop { node } => {
                if let Some(i) = self.drive_index(node) {
                    self.drives[i].set_heartbeat_enabled(false);
                } else if sensor(node, &self.sensor) {
                    self.sensor.set_heartbeat_enabled(false);
                }
            }
            FaultKind::BusOff => self.out.push(BusError::BusOff.to_frame()),
            FaultKind::Reboot { node } => {
                if let Some(i) = self.drive_index(node) {
                    self.drives[i].reboot(now, &mut self.out);
                } else if sensor(node, &self.sensor) {
                    self.sensor.reboot(now, &mut self.out);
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

    pub fn plant(&self) -> &ArmPlant {
        &self.plant
    }

    pub fn drives(&self) -> &[VirtualDrive] {
        &self.drives
    }

    pub fn sensor_node(&self) -> &VirtualSensorNode {
        &self.sensor
    }

    /// SYNCs seen.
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
