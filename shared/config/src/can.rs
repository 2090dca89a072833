//! `[can]`: the servo's robot as CANopen CiA 402 drives (`servo.backend =
//! "can"`), on SocketCAN or on an emulated bus (cannelloni v2 over UDP) with
//! `mbfc drive-sim` playing the drives and the force sensor.
//!
//! The force sensor is not a drive: it is its own CANopen node
//! (`force_sensor_node`) that sends one TPDO per SYNC with Fx and Fy (i32,
//! mN), watched like the drives (missing TPDOs, heartbeat, EMCY).

use crate::check::*;
use crate::{Config, ConfigError};
use mbfc_can::busload::CyclicBus;
use mbfc_can::canopen::NodeId;
use mbfc_can::master::{
    AxisConfig, ExpectedIdentity, MasterConfig, SensorNodeConfig, StartupReset,
};
use mbfc_can::pdo::FeedbackLayout;
use mbfc_can::units::AxisScaling;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::net::SocketAddr;

/// How the servo reaches the bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CanTransport {
    /// cannelloni v2 over UDP: the emulated bus of `mbfc drive-sim`, or a
    /// cannelloni bridge to a real interface.
    Udp,
    /// Linux SocketCAN (`interface`).
    Socketcan,
}

/// What the drives send back besides statusword and position.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CanFeedback {
    /// TPDO1 = statusword + position + torque actual (one 8-byte frame);
    /// joint velocity by backward difference of the positions, as the plant's
    /// encoders do.
    Torque,
    /// TPDO1 = statusword + position, TPDO2 = velocity actual (two frames
    /// per axis: more bus load).
    Velocity,
}

/// What the drive-sim fault times count from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FaultClock {
    /// The first SYNC at which a drive applies a non-zero torque (the robot
    /// moves under command): faults land while the servo is enabled.
    FirstTorque,
    /// The first SYNC the drive-sim sees.
    FirstSync,
}

/// `[can.drive_sim_faults]`: faults `mbfc drive-sim` injects. Every time is
/// in seconds from `from`; a negative time turns the fault off (default).
/// Node ids may be a joint node or the force-sensor node.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriveSimFaults {
    /// The clock the fault times count from.
    pub from: FaultClock,
    /// Drop every TPDO of `drop_tpdos_node` for `drop_tpdos_cycles` SYNCs.
    pub drop_tpdos_s: f64,
    /// The node whose TPDOs are dropped.
    pub drop_tpdos_node: u8,
    /// How many SYNCs its TPDOs are dropped for.
    pub drop_tpdos_cycles: u32,
    /// `emcy_node` sends EMCY `emcy_code`; a drive also enters Fault
    /// (transient: a fault reset clears it).
    pub emcy_s: f64,
    /// The node that sends the EMCY.
    pub emcy_node: u8,
    /// The EMCY error code (CiA 301 / 402), e.g. 0x2310 over-current.
    pub emcy_code: u16,
    /// `heartbeat_stop_node` stops producing heartbeats, for good.
    pub heartbeat_stop_s: f64,
    /// The node whose heartbeat stops.
    pub heartbeat_stop_node: u8,
    /// A bus-off error frame appears on the bus.
    pub bus_off_s: f64,
    /// `late_tpdos_node` sends each TPDO `late_tpdos_us` after its SYNC,
    /// for `late_tpdos_cycles` SYNCs.
    pub late_tpdos_s: f64,
    /// The node whose TPDOs come late.
    pub late_tpdos_node: u8,
    /// How late after its SYNC, µs.
    pub late_tpdos_us: u32,
    /// How many SYNCs its TPDOs come late for.
    pub late_tpdos_cycles: u32,
    /// Drive `reboot_node` reboots (a power glitch): boot-up, every object
    /// back to its default.
    pub reboot_s: f64,
    /// The node that reboots.
    pub reboot_node: u8,
}

impl DriveSimFaults {
    /// Any fault configured.
    pub fn any(&self) -> bool {
        [
            self.drop_tpdos_s,
            self.emcy_s,
            self.heartbeat_stop_s,
            self.bus_off_s,
            self.late_tpdos_s,
        ]
        .iter()
        .any(|t| *t >= 0.0)
    }
}

/// What one kind of node must be: its device type (0x1000) and identity
/// (0x1018). The master reads them at start-up and after a reboot and
/// refuses a node that differs; `mbfc drive-sim` gives its virtual devices
/// this identity (their device type is theirs: a CiA 402 servo drive, a
/// CiA 404 measuring device).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NodeIdentity {
    /// 0x1000 (for the drives a CiA 402 device: profile 402 in bits 0..16).
    pub device_type: u32,
    /// 0x1018:1, the CiA-assigned vendor-ID.
    pub vendor_id: u32,
    /// 0x1018:2.
    pub product_code: u32,
    /// 0x1018:3; not checked if left out.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub revision: Option<u32>,
    /// 0x1018:4 of each node in order (the joints in `can.joint_nodes`
    /// order); not checked if empty.
    #[serde(default)]
    pub serial_numbers: Vec<u32>,
}

/// The virtual devices' vendor-ID: "MBFC" in ASCII (not a CiA-assigned id).
pub const VIRTUAL_VENDOR_ID: u32 = 0x4D42_4643;

/// `[can.identity]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CanIdentities {
    /// Every joint's drive.
    pub drives: NodeIdentity,
    /// The force sensor's node.
    pub force_sensor: NodeIdentity,
}

/// `[can]`. Only read with `servo.backend = "can"` (and by `mbfc drive-sim`,
/// `mbfc can-load`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CanConfig {
    /// How the servo reaches the bus: SocketCAN or the emulated bus over UDP.
    pub transport: CanTransport,
    /// SocketCAN interface; also the interface name in `--can-trace` files.
    pub interface: String,
    /// Bit rate of the bus (bit/s): for the bus-load check (SocketCAN's own
    /// bit rate is set with `ip link`).
    pub bitrate: u32,
    /// UDP transport: the servo's endpoint and the drive-sim's; each is the
    /// other's peer (a real cannelloni bridge takes the drive-sim's place).
    pub udp_servo: String,
    /// The drive-sim's UDP endpoint (host:port).
    pub udp_drive_sim: String,
    /// Allow `udp_servo`/`udp_drive_sim` off the loopback interface. The
    /// endpoints accept datagrams from their configured peer's address only,
    /// but anything that can send from that address drives the robot: off
    /// by default, for a bridge on a trusted, isolated network only.
    pub allow_remote: bool,
    /// Node id of each joint's drive, joint 1 first.
    pub joint_nodes: Vec<u8>,
    /// Node id of the force sensor (see the module docs).
    pub force_sensor_node: u8,
    /// Motor rated torque (object 0x6076), N·m at the motor: target torques
    /// are per mille of it, through `arm.gear_ratio`.
    pub rated_torque_nm: f64,
    /// Drive torque clamp, per mille of rated torque.
    pub max_torque_permille: u16,
    /// Encoder counts per motor revolution.
    pub counts_per_rev: u32,
    /// What the drives' TPDOs carry back each cycle.
    pub feedback: CanFeedback,
    /// How long after SYNC the servo waits for the TPDOs (µs) before it runs
    /// the controller with what it has.
    pub tpdo_wait_us: u32,
    /// Cycles in a row without a node's TPDO before that is a fault.
    pub missed_tpdo_limit: u16,
    /// Heartbeat each node produces (ms; 0 = none) and the servo's timeout
    /// for it (ms; at least 1.5 × the producer time).
    pub heartbeat_producer_ms: u16,
    /// The servo's heartbeat timeout for each node, ms.
    pub heartbeat_consumer_ms: u16,
    /// Start-up: per-SDO timeout and the wait for boot-ups and enable (ms).
    pub sdo_timeout_ms: u32,
    /// The wait for boot-ups and enable, ms.
    pub startup_timeout_ms: u32,
    /// `mbfc run` starts `mbfc drive-sim` with this configuration
    /// (emulated bus; transport "udp").
    pub start_drive_sim: bool,
    /// The CPU `mbfc drive-sim` runs on; -1: rt.housekeeping_cpu. The
    /// servo's own CPU is idle while the servo waits for the TPDOs, so a
    /// drive-sim there answers at once, as a drive's own processor would.
    pub drive_sim_cpu: i32,
    /// The virtual drives' SYNC watchdog (ms; 0 = off): this long without
    /// a SYNC while torque is on, a drive faults and drops its torque, so a
    /// dead servo does not leave it on.
    pub drive_sim_sync_watchdog_ms: u32,
    /// The drives' EDS file (CiA 306): before start-up the servo checks
    /// that every object it maps into a PDO is mappable there, in that
    /// direction and size. Relative to the working directory; "" = no check.
    pub drive_eds: String,
    /// First and last node id `mbfc can-scan` asks.
    pub scan_nodes: [u8; 2],
    /// What every node must be (device type and identity).
    pub identity: CanIdentities,
    /// `[can.drive_sim_faults]`: faults `mbfc drive-sim` injects.
    pub drive_sim_faults: DriveSimFaults,
    /// `[[can.buses]]`: more than one bus, each with its own interface or
    /// emulated-bus endpoints and the nodes on it. Empty (the default): one
    /// bus, `interface` / `udp_servo` / `udp_drive_sim`, with every node.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub buses: Vec<CanBusConfig>,
    /// `[can.joint_units.<joint>]`: a joint's drive whose units differ from
    /// `rated_torque_nm`, `max_torque_permille`, `counts_per_rev` above,
    /// keyed by the joint's name in the description.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub joint_units: BTreeMap<String, CanJointUnits>,
}

/// `[[can.buses]]`: one CAN bus of several.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CanBusConfig {
    /// SocketCAN interface (`can.transport = "socketcan"`).
    pub interface: String,
    /// The emulated bus' endpoints (`can.transport = "udp"`).
    pub udp_servo: String,
    /// The drive-sim's end of this emulated bus (host:port).
    pub udp_drive_sim: String,
    /// The node ids on this bus: joint drives (of `can.joint_nodes`) and
    /// perhaps the force sensor.
    pub nodes: Vec<u8>,
}

/// `[can.joint_units.<joint>]`: one drive's units; what is left out is
/// the `[can]` value.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CanJointUnits {
    /// Motor rated torque (0x6076), N·m at the motor.
    pub rated_torque_nm: Option<f64>,
    /// Drive torque clamp, per mille of rated torque.
    pub max_torque_permille: Option<u16>,
    /// Encoder counts per motor revolution.
    pub counts_per_rev: Option<u32>,
}

/// One bus as the servo and `mbfc drive-sim` open it.
#[derive(Debug, Clone, PartialEq)]
pub struct CanBusLayout {
    /// The field it came from, for messages (`can` or `can.buses[i]`).
    pub field: String,
    /// SocketCAN interface.
    pub interface: String,
    /// The servo's end of the emulated bus.
    pub udp_servo: SocketAddr,
    /// The drive-sim's end of the emulated bus.
    pub udp_drive_sim: SocketAddr,
    /// Joint indices (0-based, joint order) whose drives are on this bus.
    pub joints: Vec<usize>,
    /// The force sensor is on this bus.
    pub force_sensor: bool,
}

/// One joint's drive: its node and units.
#[derive(Debug, Clone, PartialEq)]
pub struct CanDriveUnits {
    /// The drive's CANopen node id.
    pub node: u8,
    /// The joint's name in the description.
    pub joint: String,
    /// Gear ratio, motor turns per joint turn.
    pub gear_ratio: f64,
    /// Motor rated torque (0x6076), N·m at the motor.
    pub rated_torque_nm: f64,
    /// Drive torque clamp, per mille of rated torque.
    pub max_torque_permille: u16,
    /// Encoder counts per motor revolution.
    pub counts_per_rev: u32,
}

/// Payload bytes of the force sensor's TPDO1 for a task of `dims`
/// coordinates (see `mbfc_io::can::sensor`): Fx, Fy as i32 mN (8 bytes)
/// for 2; Fx, Fy, Fz as i16 in 10 mN (6 bytes) for 3.
pub fn force_tpdo_len(dims: usize) -> u8 {
    if dims == 3 { 6 } else { 8 }
}

/// The force a 3-D sensor's i16 in 10 mN carries at most, N.
pub const FORCE_3D_RANGE_N: f64 = 327.67;

impl CanConfig {
    /// The buses (validated at load): `[[can.buses]]`, or the one bus of
    /// `interface` / `udp_servo` / `udp_drive_sim` with every node.
    pub fn bus_layout(&self) -> Vec<CanBusLayout> {
        let addr = |v: &str| v.parse().unwrap_or(([127, 0, 0, 1], 0).into());
        if self.buses.is_empty() {
            return vec![CanBusLayout {
                field: "can".to_string(),
                interface: self.interface.clone(),
                udp_servo: self.udp_servo_addr(),
                udp_drive_sim: self.udp_drive_sim_addr(),
                joints: (0..self.joint_nodes.len()).collect(),
                force_sensor: true,
            }];
        }
        self.buses
            .iter()
            .enumerate()
            .map(|(i, b)| CanBusLayout {
                field: format!("can.buses[{i}]"),
                interface: b.interface.clone(),
                udp_servo: addr(&b.udp_servo),
                udp_drive_sim: addr(&b.udp_drive_sim),
                joints: (0..self.joint_nodes.len())
                    .filter(|j| b.nodes.contains(&self.joint_nodes[*j]))
                    .collect(),
                force_sensor: b.nodes.contains(&self.force_sensor_node),
            })
            .collect()
    }

    /// The UDP endpoints (validated at load).
    pub fn udp_servo_addr(&self) -> SocketAddr {
        self.udp_servo.parse().unwrap_or(([127, 0, 0, 1], 0).into())
    }

    /// The drive-sim's UDP endpoint (validated at load).
    pub fn udp_drive_sim_addr(&self) -> SocketAddr {
        self.udp_drive_sim
            .parse()
            .unwrap_or(([127, 0, 0, 1], 0).into())
    }
}

impl Config {
    /// The joints the CAN backend drives: the planar arm's 2, or the
    /// description's.
    pub fn can_joint_count(&self) -> usize {
        if self.arm.is_present() {
            2
        } else {
            self.drives().len()
        }
    }

    /// Each joint's drive (`can.joint_nodes` in joint order) with its units:
    /// `[can.joint_units.<joint>]` over the `[can]` values, the gear ratio
    /// the joint's (the planar arm's `arm.gear_ratio`).
    pub fn can_drives(&self) -> Vec<CanDriveUnits> {
        let k = &self.can;
        k.joint_nodes
            .iter()
            .enumerate()
            .map(|(i, node)| {
                let d = self.drives().get(i);
                let joint = d.map_or_else(|| format!("joint {}", i + 1), |d| d.name.clone());
                let gear_ratio = if self.arm.is_present() {
                    self.arm.gear_ratio
                } else {
                    d.map_or(1.0, |d| d.gear_ratio)
                };
                let u = k.joint_units.get(&joint).cloned().unwrap_or_default();
                CanDriveUnits {
                    node: *node,
                    joint,
                    gear_ratio,
                    rated_torque_nm: u.rated_torque_nm.unwrap_or(k.rated_torque_nm),
                    max_torque_permille: u.max_torque_permille.unwrap_or(k.max_torque_permille),
                    counts_per_rev: u.counts_per_rev.unwrap_or(k.counts_per_rev),
                }
            })
            .collect()
    }

    /// The task's dimension the force sensor reports.
    pub fn can_force_dims(&self) -> usize {
        if self.arm.is_present() {
            2
        } else {
            self.robot.task.dim()
        }
    }

    /// The cyclic traffic of bus `b` of [`CanConfig::bus_layout`] at the
    /// servo's rate, frame by frame (`mbfc can-load`, the load check).
    pub fn can_bus_traffic(&self, b: &CanBusLayout) -> CyclicBus<'static> {
        const SENSOR_2D: &[(u8, &str)] = &[(8, "TPDO1 force sensor Fx + Fy")];
        const SENSOR_3D: &[(u8, &str)] = &[(6, "TPDO1 force sensor Fx + Fy + Fz")];
        CyclicBus {
            bitrate: self.can.bitrate,
            cycle_hz: 1.0 / self.control.period_s,
            axes: b.joints.len(),
            feedback: self.can.feedback.layout(),
            sensors: match (b.force_sensor, self.can_force_dims()) {
                (false, _) => &[],
                (true, 3) => SENSOR_3D,
                (true, _) => SENSOR_2D,
            },
            heartbeat_ms: self.can.heartbeat_producer_ms,
        }
    }
}

impl CanDriveUnits {
    /// The drive's scaling between joint units and its own.
    pub fn scaling(&self) -> AxisScaling {
        AxisScaling {
            gear_ratio: self.gear_ratio,
            rated_torque_nm: self.rated_torque_nm,
            counts_per_rev: self.counts_per_rev,
            max_torque_permille: self.max_torque_permille,
        }
    }
}

impl NodeIdentity {
    /// What the `i`-th node of this kind must answer in 0x1000 / 0x1018.
    pub fn expected(&self, i: usize) -> ExpectedIdentity {
        ExpectedIdentity {
            device_type: self.device_type,
            vendor_id: self.vendor_id,
            product_code: self.product_code,
            revision: self.revision,
            serial: self.serial_numbers.get(i).copied(),
        }
    }
}

impl Config {
    /// The CANopen master of each bus of [`CanConfig::bus_layout`]: its
    /// joints' drives (their scaling and identity) and, on its bus, the
    /// force sensor. A node id that is none is refused (the loader checked
    /// them; this does not trust it).
    pub fn can_masters(&self) -> Result<Vec<(CanBusLayout, MasterConfig)>, String> {
        let k = &self.can;
        let node = |id: u8, field: &str| {
            NodeId::new(id).ok_or_else(|| format!("{field}: {id} is no node id"))
        };
        let drives = self.can_drives();
        let mut out = Vec::new();
        for b in k.bus_layout() {
            let mut axes = Vec::new();
            for &j in &b.joints {
                let d = &drives[j];
                axes.push(AxisConfig {
                    node: node(d.node, "can.joint_nodes")?,
                    scaling: d.scaling(),
                    feedback: k.feedback.layout(),
                    expect: Some(k.identity.drives.expected(j)),
                });
            }
            let mut m = MasterConfig::new(axes);
            if b.force_sensor {
                m.sensors = vec![SensorNodeConfig {
                    node: node(k.force_sensor_node, "can.force_sensor_node")?,
                    tpdo1_len: force_tpdo_len(self.can_force_dims()),
                    expect: Some(k.identity.force_sensor.expected(0)),
                }];
            }
            m.cycle_period_us = (self.control.period_s * 1e6).round() as u32;
            m.producer_heartbeat_ms = k.heartbeat_producer_ms;
            m.heartbeat_timeout_ms = k.heartbeat_consumer_ms;
            m.tpdo_miss_limit = k.missed_tpdo_limit;
            m.sdo_timeout_ms = k.sdo_timeout_ms;
            m.boot_timeout_ms = k.startup_timeout_ms;
            m.check_rated_torque = true;
            m.reset = StartupReset::ResetCommunication;
            out.push((b, m));
        }
        Ok(out)
    }
}

impl CanFeedback {
    /// The PDO layout it names.
    pub fn layout(self) -> FeedbackLayout {
        match self {
            CanFeedback::Torque => FeedbackLayout::Torque,
            CanFeedback::Velocity => FeedbackLayout::Velocity,
        }
    }
}

fn invalid(field: &str, value: impl std::fmt::Display, reason: &str) -> ConfigError {
    ConfigError::invalid(field, value, reason)
}

fn node_id(field: &str, v: u8) -> Result<(), ConfigError> {
    int(field, v, 1, 127, "(a CANopen node id)")
}

/// Drives per bus (the CANopen master's).
const MAX_AXES_PER_BUS: usize = mbfc_can::MAX_AXES;

/// CiA 402 in the device profile bits of 0x1000.
const CIA402_PROFILE: u32 = 402;

fn validate_identities(k: &CanConfig) -> Result<(), ConfigError> {
    let d = &k.identity.drives;
    if d.device_type & 0xFFFF != CIA402_PROFILE {
        return Err(invalid(
            "can.identity.drives.device_type",
            format!("{:#010x}", d.device_type),
            "the joints are CiA 402 drives: profile 402 (0x192) in bits 0..16",
        ));
    }
    for (field, id, nodes) in [
        ("can.identity.drives.serial_numbers", d, k.joint_nodes.len()),
        (
            "can.identity.force_sensor.serial_numbers",
            &k.identity.force_sensor,
            1,
        ),
    ] {
        if !id.serial_numbers.is_empty() && id.serial_numbers.len() != nodes {
            return Err(invalid(
                field,
                format!("{:?}", id.serial_numbers),
                &format!("one serial number per node ({nodes}), or none to not check them"),
            ));
        }
    }
    Ok(())
}

/// Range checks of `[can]`, each naming its field.
pub(crate) fn validate(c: &Config) -> Result<(), ConfigError> {
    let k = &c.can;
    let ifname = k.interface.as_bytes();
    if ifname.is_empty() || ifname.len() > 15 || ifname.contains(&0) {
        return Err(invalid(
            "can.interface",
            format!("{:?}", k.interface),
            "an interface name is 1 to 15 bytes",
        ));
    }
    if !(10_000..=1_000_000).contains(&k.bitrate) {
        return Err(invalid(
            "can.bitrate",
            k.bitrate,
            "classic CAN runs at 10 kbit/s to 1 Mbit/s",
        ));
    }
    udp_endpoints(k, "can", &k.udp_servo, &k.udp_drive_sim)?;
    let on_can = c.servo.backend == crate::Backend::Can;
    let joints = c.can_joint_count();
    if on_can && k.joint_nodes.len() != joints {
        return Err(invalid(
            "can.joint_nodes",
            format!("{:?}", k.joint_nodes),
            &format!("the arm has {joints} joints: give one drive node id per joint, {joints}"),
        ));
    }
    for (i, n) in k.joint_nodes.iter().enumerate() {
        node_id(&format!("can.joint_nodes[{i}]"), *n)?;
        if k.joint_nodes[..i].contains(n) {
            return Err(invalid(
                &format!("can.joint_nodes[{i}]"),
                n,
                "node ids must be distinct",
            ));
        }
    }
    node_id("can.force_sensor_node", k.force_sensor_node)?;
    validate_identities(k)?;
    let [first, last] = k.scan_nodes;
    node_id("can.scan_nodes[0]", first)?;
    node_id("can.scan_nodes[1]", last)?;
    if first > last {
        return Err(invalid(
            "can.scan_nodes",
            format!("{:?}", k.scan_nodes),
            "the first node id comes before the last",
        ));
    }
    if k.joint_nodes.contains(&k.force_sensor_node) {
        return Err(invalid(
            "can.force_sensor_node",
            k.force_sensor_node,
            "must differ from the joint nodes",
        ));
    }
    // Motors of a bench arm: 0.1 mN m to 100 N m rated (the resolution check
    // below bounds it further through the gear ratio).
    range("can.rated_torque_nm", k.rated_torque_nm, 1e-4, 100.0, "N m")?;
    int(
        "can.max_torque_permille",
        k.max_torque_permille,
        1,
        i64::from(i16::MAX),
        "per mille (an i16 target torque)",
    )?;
    int(
        "can.counts_per_rev",
        k.counts_per_rev,
        16,
        i64::from(u32::MAX),
        "counts",
    )?;
    // The drives' units against each joint's drive side: only for a robot
    // that runs on drives (the planar arm's defaults, or servo.backend = "can").
    let on_drives = c.arm.is_present() || on_can;
    for name in k.joint_units.keys() {
        if on_can && !c.drives().iter().any(|d| &d.name == name) {
            return Err(invalid(
                &format!("can.joint_units.{name}"),
                name,
                "is no joint of the robot's description",
            ));
        }
    }
    for (u, d) in c.can_drives().iter().zip(c.drives()).filter(|_| on_drives) {
        drive_units(k, u, d)?;
    }
    let period_us = c.control.period_s * 1e6;
    if k.tpdo_wait_us < 50 || f64::from(k.tpdo_wait_us) > 0.9 * period_us {
        return Err(invalid(
            "can.tpdo_wait_us",
            k.tpdo_wait_us,
            &format!(
                "must be 50 µs to 90 % of control.period_s ({:.0} µs)",
                0.9 * period_us
            ),
        ));
    }
    int(
        "can.missed_tpdo_limit",
        k.missed_tpdo_limit,
        1,
        1000,
        "cycles",
    )?;
    if k.heartbeat_producer_ms > 0
        && u32::from(k.heartbeat_consumer_ms) * 2 < u32::from(k.heartbeat_producer_ms) * 3
    {
        return Err(invalid(
            "can.heartbeat_consumer_ms",
            k.heartbeat_consumer_ms,
            &format!(
                "must be at least 1.5 × can.heartbeat_producer_ms = {} ms",
                k.heartbeat_producer_ms
            ),
        ));
    }
    // Below a few SYNC periods the watchdog trips on an ordinary late cycle.
    let min_watchdog_ms = (5.0 * c.control.period_s * 1e3).ceil() as u32;
    if k.drive_sim_sync_watchdog_ms != 0
        && !(min_watchdog_ms..=60_000).contains(&k.drive_sim_sync_watchdog_ms)
    {
        return Err(invalid(
            "can.drive_sim_sync_watchdog_ms",
            k.drive_sim_sync_watchdog_ms,
            &format!("must be 0 (off) or {min_watchdog_ms}..=60000 (5 SYNC periods at least)"),
        ));
    }
    int("can.sdo_timeout_ms", k.sdo_timeout_ms, 1, 60_000, "ms")?;
    int(
        "can.startup_timeout_ms",
        k.startup_timeout_ms,
        10,
        60_000,
        "ms",
    )?;
    cpu("can.drive_sim_cpu", k.drive_sim_cpu)?;
    if k.start_drive_sim && k.transport != CanTransport::Udp {
        return Err(invalid(
            "can.start_drive_sim",
            k.start_drive_sim,
            "the drive-sim is on the emulated bus: needs can.transport = \"udp\"",
        ));
    }
    if on_can {
        buses(c)?;
    }
    drive_sim_faults(k)
}

/// `[can.drive_sim_faults]`: times, nodes among the configured ones, counts.
fn drive_sim_faults(k: &CanConfig) -> Result<(), ConfigError> {
    let f = &k.drive_sim_faults;
    let nodes: Vec<u8> = k
        .joint_nodes
        .iter()
        .copied()
        .chain([k.force_sensor_node])
        .collect();
    for (field, t, node_field, node) in [
        (
            "can.drive_sim_faults.drop_tpdos_s",
            f.drop_tpdos_s,
            "can.drive_sim_faults.drop_tpdos_node",
            Some(f.drop_tpdos_node),
        ),
        (
            "can.drive_sim_faults.emcy_s",
            f.emcy_s,
            "can.drive_sim_faults.emcy_node",
            Some(f.emcy_node),
        ),
        (
            "can.drive_sim_faults.heartbeat_stop_s",
            f.heartbeat_stop_s,
            "can.drive_sim_faults.heartbeat_stop_node",
            Some(f.heartbeat_stop_node),
        ),
        ("can.drive_sim_faults.bus_off_s", f.bus_off_s, "", None),
        (
            "can.drive_sim_faults.late_tpdos_s",
            f.late_tpdos_s,
            "can.drive_sim_faults.late_tpdos_node",
            Some(f.late_tpdos_node),
        ),
        (
            "can.drive_sim_faults.reboot_s",
            f.reboot_s,
            "can.drive_sim_faults.reboot_node",
            Some(f.reboot_node),
        ),
    ] {
        if !(t < 0.0 || t <= MAX_RUN_S) {
            return Err(invalid(
                field,
                num(t),
                &format!("must be at most {} s (negative: off)", num(MAX_RUN_S)),
            ));
        }
        if let Some(n) = node
            && t >= 0.0
            && !nodes.contains(&n)
        {
            return Err(invalid(
                node_field,
                n,
                &format!("must be one of the configured nodes {nodes:?}"),
            ));
        }
    }
    if f.emcy_s >= 0.0 && f.emcy_code == 0 {
        return Err(invalid(
            "can.drive_sim_faults.emcy_code",
            f.emcy_code,
            "0x0000 means \"no error\"",
        ));
    }
    int(
        "can.drive_sim_faults.late_tpdos_us",
        f.late_tpdos_us,
        0,
        1_000_000,
        "µs",
    )?;
    // A million SYNCs is a quarter of an hour at 1 kHz.
    int(
        "can.drive_sim_faults.drop_tpdos_cycles",
        f.drop_tpdos_cycles,
        1,
        1_000_000,
        "cycles",
    )?;
    int(
        "can.drive_sim_faults.late_tpdos_cycles",
        f.late_tpdos_cycles,
        1,
        1_000_000,
        "cycles",
    )?;
    Ok(())
}

/// A UDP endpoint pair: addresses, loopback unless allowed, distinct.
fn udp_endpoints(
    k: &CanConfig,
    prefix: &str,
    servo: &str,
    drive_sim: &str,
) -> Result<(), ConfigError> {
    for (field, v) in [
        (format!("{prefix}.udp_servo"), servo),
        (format!("{prefix}.udp_drive_sim"), drive_sim),
    ] {
        let shown: String = v.chars().take(60).collect();
        let addr = v.parse::<SocketAddr>().map_err(|e| {
            invalid(
                &field,
                format!("{shown:?}"),
                &format!("must be an IP address and port such as \"127.0.0.1:29810\" ({e})"),
            )
        })?;
        if !addr.ip().is_loopback() && !k.allow_remote {
            return Err(invalid(
                &field,
                format!("{v:?}"),
                "is not a loopback address: anything that can send from the peer's address \
                 drives the robot; set can.allow_remote = true to allow it on a trusted, \
                 isolated network",
            ));
        }
    }
    if servo == drive_sim {
        return Err(invalid(
            &format!("{prefix}.udp_drive_sim"),
            format!("{drive_sim:?}"),
            &format!("must differ from {prefix}.udp_servo"),
        ));
    }
    Ok(())
}

/// One drive's units against its joint: the clamp covers the joint's
/// torque limit, 1 ‰ is fine enough, half a turn fits the position.
fn drive_units(k: &CanConfig, u: &CanDriveUnits, d: &crate::JointDrive) -> Result<(), ConfigError> {
    let per_joint = k.joint_units.contains_key(&u.joint);
    let field = |name: &str| {
        if per_joint {
            format!("can.joint_units.{}.{name}", u.joint)
        } else {
            format!("can.{name}")
        }
    };
    if per_joint {
        let j = &k.joint_units[&u.joint];
        if let Some(t) = j.rated_torque_nm {
            range(&field("rated_torque_nm"), t, 1e-4, 100.0, "N m")?;
        }
        if let Some(p) = j.max_torque_permille {
            int(
                &field("max_torque_permille"),
                p,
                1,
                i64::from(i16::MAX),
                "per mille (an i16 target torque)",
            )?;
        }
        if let Some(n) = j.counts_per_rev {
            int(
                &field("counts_per_rev"),
                n,
                16,
                i64::from(u32::MAX),
                "counts",
            )?;
        }
    }
    // The drives' clamp must cover the joint torque limit, or the plant's
    // limit is silently replaced by a lower one.
    let max_joint = f64::from(u.max_torque_permille) / 1000.0 * u.rated_torque_nm * u.gear_ratio;
    if max_joint + 1e-9 < d.torque_limit {
        return Err(invalid(
            &field("max_torque_permille"),
            u.max_torque_permille,
            &format!(
                "the drives would clamp at {max_joint:.2} N m at joint {}, below its \
                 torque limit {} N m (raise it or {})",
                d.name,
                d.torque_limit,
                field("rated_torque_nm")
            ),
        ));
    }
    // The resolution of a 1 ‰ step at the joint.
    let step = u.rated_torque_nm * u.gear_ratio / 1000.0;
    if step > 0.05 {
        return Err(invalid(
            &field("rated_torque_nm"),
            u.rated_torque_nm,
            &format!(
                "1 per mille is {step:.3} N m at joint {}: too coarse for force control \
                 (at most 0.05 N m)",
                d.name
            ),
        ));
    }
    // Positions are i32 counts: ±π at the joint must fit.
    let half_turn = f64::from(u.counts_per_rev) * u.gear_ratio / 2.0;
    if half_turn >= f64::from(i32::MAX) {
        return Err(invalid(
            &field("counts_per_rev"),
            u.counts_per_rev,
            &format!(
                "half a turn of joint {} overflows the i32 position actual",
                d.name
            ),
        ));
    }
    Ok(())
}

/// `[[can.buses]]` (every node on exactly one bus, each bus its own
/// interface or endpoints, at most 4 drives on one), the force sensor's
/// range, and each bus' worst-case cyclic load at the servo's rate, which
/// must fit the bus.
fn buses(c: &Config) -> Result<(), ConfigError> {
    let k = &c.can;
    let dims = c.can_force_dims();
    if !(2..=3).contains(&dims) {
        return Err(invalid(
            "robot.task",
            c.robot.task.name(),
            "the CAN force sensor reports 2 or 3 force components",
        ));
    }
    if dims == 3 && c.servo.force_limit_n > FORCE_3D_RANGE_N {
        return Err(invalid(
            "servo.force_limit_n",
            num(c.servo.force_limit_n),
            &format!(
                "the 3-D force sensor on CAN sends i16 in 10 mN: at most {FORCE_3D_RANGE_N} N, \
                 so the servo's force limit must be below it"
            ),
        ));
    }
    for (i, b) in k.buses.iter().enumerate() {
        let prefix = format!("can.buses[{i}]");
        let ifname = b.interface.as_bytes();
        if ifname.is_empty() || ifname.len() > 15 || ifname.contains(&0) {
            return Err(invalid(
                &format!("{prefix}.interface"),
                format!("{:?}", b.interface),
                "an interface name is 1 to 15 bytes",
            ));
        }
        udp_endpoints(k, &prefix, &b.udp_servo, &b.udp_drive_sim)?;
        for (j, o) in k.buses[..i].iter().enumerate() {
            let clash = match k.transport {
                CanTransport::Socketcan => (o.interface == b.interface).then_some("interface"),
                CanTransport::Udp => [&o.udp_servo, &o.udp_drive_sim]
                    .iter()
                    .any(|a| **a == b.udp_servo || **a == b.udp_drive_sim)
                    .then_some("udp_servo / udp_drive_sim"),
            };
            if let Some(what) = clash {
                return Err(invalid(
                    &format!("{prefix}.{what}"),
                    format!("{:?}", b.interface),
                    &format!("each bus needs its own; can.buses[{j}] has it"),
                ));
            }
        }
        for n in &b.nodes {
            if !k.joint_nodes.contains(n) && *n != k.force_sensor_node {
                return Err(invalid(
                    &format!("{prefix}.nodes"),
                    n,
                    &format!(
                        "is neither a joint node {:?} nor the force sensor {}",
                        k.joint_nodes, k.force_sensor_node
                    ),
                ));
            }
        }
    }
    if !k.buses.is_empty() {
        for n in k.joint_nodes.iter().chain([&k.force_sensor_node]) {
            let on = k.buses.iter().filter(|b| b.nodes.contains(n)).count();
            if on != 1 {
                return Err(invalid(
                    "can.buses",
                    n,
                    &format!("node {n} is on {on} buses: every node is on exactly one"),
                ));
            }
        }
    }
    for b in k.bus_layout() {
        let field = if k.buses.is_empty() {
            "can.joint_nodes".to_string()
        } else {
            format!("{}.nodes", b.field)
        };
        let t = c.can_bus_traffic(&b);
        let bits: f64 = t.frames().iter().map(|f| f.bits_per_cycle).sum();
        let load = bits / t.bits_available();
        if load > 1.0 {
            return Err(invalid(
                &field,
                format!(
                    "{} drives{}",
                    b.joints.len(),
                    if b.force_sensor {
                        " + the force sensor"
                    } else {
                        ""
                    }
                ),
                &format!(
                    "need {bits:.0} bits per cycle at {:.0} Hz, {:.2} Mbit/s with worst-case \
                     bit stuffing: {:.0} % of the bus' {} kbit/s (can.bitrate). Spread the \
                     drives over more buses ([[can.buses]], each its own interface; \
                     docs/canopen.md), or lower the servo's rate; `mbfc can-load` shows \
                     each frame",
                    t.cycle_hz,
                    bits * t.cycle_hz / 1e6,
                    100.0 * load,
                    k.bitrate / 1000
                ),
            ));
        }
        if b.joints.len() > MAX_AXES_PER_BUS {
            return Err(invalid(
                &field,
                b.joints.len(),
                &format!(
                    "drives on one bus: the CANopen master runs at most {MAX_AXES_PER_BUS} per \
                     bus; spread them over more buses ([[can.buses]], docs/canopen.md)"
                ),
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Loader;

    /// The defaults on the CAN backend, with `sets`.
    fn load(sets: &[&str]) -> Result<Config, ConfigError> {
        Loader::new()
            .overrides(
                ["servo.backend=\"can\""]
                    .into_iter()
                    .chain(sets.iter().copied()),
            )
            .load()
    }

    #[test]
    fn defaults_are_valid_and_name_each_bad_field() {
        let c = load(&[]).unwrap();
        assert_eq!(c.can.joint_nodes, vec![1, 2]);
        assert_eq!(c.can.force_sensor_node, 0x10);
        for (set, field) in [
            ("can.joint_nodes=[1]", "can.joint_nodes"),
            ("can.joint_nodes=[1, 1]", "can.joint_nodes[1]"),
            ("can.joint_nodes=[0, 2]", "can.joint_nodes[0]"),
            ("can.force_sensor_node=2", "can.force_sensor_node"),
            ("can.force_sensor_node=200", "can.force_sensor_node"),
            ("can.udp_servo=\"localhost\"", "can.udp_servo"),
            ("can.udp_drive_sim=\"127.0.0.1:29810\"", "can.udp_drive_sim"),
            ("can.tpdo_wait_us=950", "can.tpdo_wait_us"),
            ("can.tpdo_wait_us=10", "can.tpdo_wait_us"),
            ("can.missed_tpdo_limit=0", "can.missed_tpdo_limit"),
            ("can.heartbeat_consumer_ms=60", "can.heartbeat_consumer_ms"),
            ("can.rated_torque_nm=0.0", "can.rated_torque_nm"),
            ("can.rated_torque_nm=1.0", "can.rated_torque_nm"),
            ("can.max_torque_permille=1000", "can.max_torque_permille"),
            ("can.counts_per_rev=0", "can.counts_per_rev"),
            ("can.counts_per_rev=67108864", "can.counts_per_rev"),
            ("can.bitrate=2000000", "can.bitrate"),
            ("can.interface=\"\"", "can.interface"),
            ("can.drive_sim_faults.emcy_s=1.0", ""),
            ("can.udp_servo=\"192.168.1.20:29810\"", "can.udp_servo"),
            ("can.udp_drive_sim=\"0.0.0.0:29811\"", "can.udp_drive_sim"),
            ("can.udp_drive_sim=\"[::1]:29811\"", ""),
            (
                "can.drive_sim_faults.emcy_s=1e308",
                "can.drive_sim_faults.emcy_s",
            ),
            (
                "can.drive_sim_faults.drop_tpdos_cycles=0",
                "can.drive_sim_faults.drop_tpdos_cycles",
            ),
            ("can.drive_sim_cpu=5000", "can.drive_sim_cpu"),
            (
                "can.identity.drives.device_type=0x00000194",
                "can.identity.drives.device_type",
            ),
            (
                "can.identity.drives.serial_numbers=[7]",
                "can.identity.drives.serial_numbers",
            ),
            ("can.scan_nodes=[20, 10]", "can.scan_nodes"),
            ("can.scan_nodes=[0, 10]", "can.scan_nodes[0]"),
        ] {
            let r = load(&[set]);
            if field.is_empty() {
                assert!(r.is_ok(), "{set}: {r:?}");
                continue;
            }
            let e = r.expect_err(set).to_string();
            assert!(e.contains(&format!("`{field}`")), "{set}: {e}");
        }
        let e = load(&[
            "can.drive_sim_faults.emcy_s=1.0",
            "can.drive_sim_faults.emcy_node=9",
        ])
        .unwrap_err()
        .to_string();
        assert!(e.contains("can.drive_sim_faults.emcy_node"), "{e}");
        let e = load(&["can.transport=\"socketcan\"", "can.start_drive_sim=true"])
            .unwrap_err()
            .to_string();
        assert!(e.contains("can.start_drive_sim"), "{e}");
        let remote = load(&[
            "can.udp_servo=\"192.168.1.20:29810\"",
            "can.udp_drive_sim=\"192.168.1.21:29811\"",
            "can.allow_remote=true",
        ])
        .expect("remote endpoints with can.allow_remote");
        assert!(!remote.can.udp_servo_addr().ip().is_loopback());
        let e = load(&["can.udp_servo=\"10.0.0.1:29810\""])
            .unwrap_err()
            .to_string();
        assert!(e.contains("can.allow_remote"), "the message says how: {e}");
        let e = load(&["can.bogus=1"]).unwrap_err().to_string();
        assert!(e.contains("can.bogus"), "{e}");
    }
}
