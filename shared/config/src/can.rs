//! `[can]`: the servo's robot as CANopen CiA 402 drives (`servo.backend =
//! "can"`), on SocketCAN or on an emulated bus (cannelloni v2 over UDP) with
//! `mbfc drive-sim` playing the drives and the force sensor.
//!
//! The force sensor is not a drive: it is its own CANopen node
//! (`force_sensor_node`) that sends one TPDO per SYNC with Fx and Fy (i32,
//! mN), watched like the drives (missing TPDOs, heartbeat, EMCY).

use crate::check::*;
use crate::{Config, ConfigError};
use serde::{Deserialize, Serialize};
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
    pub from: FaultClock,
    /// Drop every TPDO of `drop_tpdos_node` for `drop_tpdos_cycles` SYNCs.
    pub drop_tpdos_s: f64,
    pub drop_tpdos_node: u8,
    pub drop_tpdos_cycles: u32,
    /// `emcy_node` sends EMCY `emcy_code`; a drive also enters Fault
    /// (transient: a fault reset clears it).
    pub emcy_s: f64,
    pub emcy_node: u8,
    pub emcy_code: u16,
    /// `heartbeat_stop_node` stops producing heartbeats, for good.
    pub heartbeat_stop_s: f64,
    pub heartbeat_stop_node: u8,
    /// A bus-off error frame appears on the bus.
    pub bus_off_s: f64,
    /// `late_tpdos_node` sends each TPDO `late_tpdos_us` after its SYNC,
    /// for `late_tpdos_cycles` SYNCs.
    pub late_tpdos_s: f64,
    pub late_tpdos_node: u8,
    pub late_tpdos_us: u32,
    pub late_tpdos_cycles: u32,
    /// Drive `reboot_node` reboots (a power glitch): boot-up, every object
    /// back to its default.
    pub reboot_s: f64,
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
    pub force_sensor: NodeIdentity,
}

/// `[can]`. Only read with `servo.backend = "can"` (and by `mbfc drive-sim`,
/// `mbfc can-load`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CanConfig {
    pub transport: CanTransport,
    /// SocketCAN interface; also the interface name in `--can-trace` files.
    pub interface: String,
    /// Bit rate of the bus (bit/s): for the bus-load check (SocketCAN's own
    /// bit rate is set with `ip link`).
    pub bitrate: u32,
    /// UDP transport: the servo's endpoint and the drive-sim's; each is the
    /// other's peer (a real cannelloni bridge takes the drive-sim's place).
    pub udp_servo: String,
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
    pub feedback: CanFeedback,
    /// How long after SYNC the servo waits for the TPDOs (µs) before it runs
    /// the controller with what it has.
    pub tpdo_wait_us: u32,
    /// Cycles in a row without a node's TPDO before that is a fault.
    pub missed_tpdo_limit: u16,
    /// Heartbeat each node produces (ms; 0 = none) and the servo's timeout
    /// for it (ms; at least 1.5 × the producer time).
    pub heartbeat_producer_ms: u16,
    pub heartbeat_consumer_ms: u16,
    /// Start-up: per-SDO timeout and the wait for boot-ups and enable (ms).
    pub sdo_timeout_ms: u32,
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
    pub identity: CanIdentities,
    pub drive_sim_faults: DriveSimFaults,
}

impl CanConfig {
    /// The UDP endpoints (validated at load).
    pub fn udp_servo_addr(&self) -> SocketAddr {
        self.udp_servo.parse().unwrap_or(([127, 0, 0, 1], 0).into())
    }

    pub fn udp_drive_sim_addr(&self) -> SocketAddr {
        self.udp_drive_sim
            .parse()
            .unwrap_or(([127, 0, 0, 1], 0).into())
    }
}

fn invalid(field: &str, value: impl std::fmt::Display, reason: &str) -> ConfigError {
    ConfigError::invalid(field, value, reason)
}

fn node_id(field: &str, v: u8) -> Result<(), ConfigError> {
    int(field, v, 1, 127, "(a CANopen node id)")
}

/// The servo drives a 2-DOF arm.
const JOINTS: usize = 2;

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
    for (field, v) in [
        ("can.udp_servo", &k.udp_servo),
        ("can.udp_drive_sim", &k.udp_drive_sim),
    ] {
        let shown: String = v.chars().take(60).collect();
        let addr = v.parse::<SocketAddr>().map_err(|e| {
            invalid(
                field,
                format!("{shown:?}"),
                &format!("must be an IP address and port such as \"127.0.0.1:29810\" ({e})"),
            )
        })?;
        if !addr.ip().is_loopback() && !k.allow_remote {
            return Err(invalid(
                field,
                format!("{v:?}"),
                "is not a loopback address: anything that can send from the peer's address \
                 drives the robot; set can.allow_remote = true to allow it on a trusted, \
                 isolated network",
            ));
        }
    }
    if k.udp_servo == k.udp_drive_sim {
        return Err(invalid(
            "can.udp_drive_sim",
            format!("{:?}", k.udp_drive_sim),
            "must differ from can.udp_servo",
        ));
    }
    if k.joint_nodes.len() != JOINTS {
        return Err(invalid(
            "can.joint_nodes",
            format!("{:?}", k.joint_nodes),
            "the arm has 2 joints: give 2 node ids",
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
    let on_drives = c.arm.is_present() || c.servo.backend == crate::Backend::Can;
    for d in c.drives().iter().filter(|_| on_drives) {
        // The drives' clamp must cover the joint torque limit, or the plant's
        // limit is silently replaced by a lower one.
        let max_joint =
            f64::from(k.max_torque_permille) / 1000.0 * k.rated_torque_nm * d.gear_ratio;
        if max_joint + 1e-9 < d.torque_limit {
            return Err(invalid(
                "can.max_torque_permille",
                k.max_torque_permille,
                &format!(
                    "the drives would clamp at {max_joint:.2} N m at joint {}, below its \
                     torque limit {} N m (raise it or can.rated_torque_nm)",
                    d.name, d.torque_limit
                ),
            ));
        }
        // The resolution of a 1 ‰ step at the joint.
        let step = k.rated_torque_nm * d.gear_ratio / 1000.0;
        if step > 0.05 {
            return Err(invalid(
                "can.rated_torque_nm",
                k.rated_torque_nm,
                &format!(
                    "1 per mille is {step:.3} N m at joint {}: too coarse for force control \
                     (at most 0.05 N m)",
                    d.name
                ),
            ));
        }
        // Positions are i32 counts: ±π at the joint must fit.
        let half_turn = f64::from(k.counts_per_rev) * d.gear_ratio / 2.0;
        if half_turn >= f64::from(i32::MAX) {
            return Err(invalid(
                "can.counts_per_rev",
                k.counts_per_rev,
                &format!(
                    "half a turn of joint {} overflows the i32 position actual",
                    d.name
                ),
            ));
        }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Loader;

    fn load(sets: &[&str]) -> Result<Config, ConfigError> {
        Loader::new().overrides(sets.iter().copied()).load()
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
