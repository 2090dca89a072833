//! Object dictionary indices used by the master and the virtual drives.

/// Device type (u32, ro).
pub const DEVICE_TYPE: u16 = 0x1000;
/// Error register (u8, ro).
pub const ERROR_REGISTER: u16 = 0x1001;
/// COB-ID of the SYNC message (u32).
pub const COB_ID_SYNC: u16 = 0x1005;
/// Communication cycle period (u32, µs).
pub const COMM_CYCLE_PERIOD: u16 = 0x1006;
/// Synchronous window length (u32, µs).
pub const SYNC_WINDOW: u16 = 0x1007;
/// Manufacturer device name (visible string).
pub const DEVICE_NAME: u16 = 0x1008;
/// Manufacturer hardware version (visible string).
pub const HARDWARE_VERSION: u16 = 0x1009;
/// Manufacturer software version (visible string).
pub const SOFTWARE_VERSION: u16 = 0x100A;
/// Consumer heartbeat time (array of u32: node id << 16 | time in ms).
pub const CONSUMER_HEARTBEAT: u16 = 0x1016;
/// Producer heartbeat time (u16, ms; 0 = off).
pub const PRODUCER_HEARTBEAT: u16 = 0x1017;
/// Identity object (record: 1 vendor-ID, 2 product code, 3 revision, 4
/// serial number, all u32).
pub const IDENTITY: u16 = 0x1018;
/// Synchronous counter overflow value (u8).
pub const SYNC_OVERFLOW: u16 = 0x1019;
/// RPDO1 communication parameter (sub 1 COB-ID u32, sub 2 transmission type u8).
pub const RPDO1_COMM: u16 = 0x1400;
/// RPDO1 mapping (sub 0 count u8, subs 1..=8 entries u32).
pub const RPDO1_MAPPING: u16 = 0x1600;
/// TPDO1 communication parameter.
pub const TPDO1_COMM: u16 = 0x1800;
/// TPDO1 mapping.
pub const TPDO1_MAPPING: u16 = 0x1A00;

/// Node label (visible string, manufacturer-specific: a name the user
/// gives the node, at most [`NODE_LABEL_MAX`] bytes).
pub const NODE_LABEL: u16 = 0x2000;
/// Longest node label.
pub const NODE_LABEL_MAX: usize = 32;

/// Controlword (u16).
pub const CONTROLWORD: u16 = 0x6040;
/// Statusword (u16).
pub const STATUSWORD: u16 = 0x6041;
/// Quick stop option code (i16).
pub const QUICK_STOP_OPTION: u16 = 0x605A;
/// Modes of operation (i8).
pub const MODES_OF_OPERATION: u16 = 0x6060;
/// Modes of operation display (i8).
pub const MODES_DISPLAY: u16 = 0x6061;
/// Position actual value (i32, counts).
pub const POSITION_ACTUAL: u16 = 0x6064;
/// Velocity actual value (i32, counts/s).
pub const VELOCITY_ACTUAL: u16 = 0x606C;
/// Target torque (i16, per mille of rated torque).
pub const TARGET_TORQUE: u16 = 0x6071;
/// Max torque (u16, per mille of rated torque).
pub const MAX_TORQUE: u16 = 0x6072;
/// Motor rated torque (u32, mN·m).
pub const MOTOR_RATED_TORQUE: u16 = 0x6076;
/// Torque actual value (i16, per mille of rated torque).
pub const TORQUE_ACTUAL: u16 = 0x6077;
/// Supported drive modes (u32, bit per mode: bit 9 = cyclic synchronous
/// torque).
pub const SUPPORTED_DRIVE_MODES: u16 = 0x6502;

/// Mode of operation: cyclic synchronous torque.
pub const MODE_CST: i8 = 10;
/// Its bit in 0x6502.
pub const SUPPORTS_CST: u32 = 1 << 9;
/// PDO transmission type: synchronous, every SYNC.
pub const TRANSMISSION_SYNC_EVERY: u8 = 1;
/// Bit 31 of a PDO COB-ID entry: PDO not valid (disabled).
pub const PDO_COB_INVALID: u32 = 0x8000_0000;
/// CiA 402 device type: profile 402, servo drive.
pub const DEVICE_TYPE_CIA402_SERVO: u32 = 0x0002_0192;

/// The device profile number in a device type (0x1000 bits 0..16).
pub const fn device_profile(device_type: u32) -> u16 {
    device_type as u16
}

/// A PDO mapping entry: index << 16 | sub << 8 | length in bits.
pub const fn mapping(index: u16, sub: u8, bits: u8) -> u32 {
    (index as u32) << 16 | (sub as u32) << 8 | bits as u32
}

/// Splits a mapping entry into (index, sub, bits).
pub const fn unmap(entry: u32) -> (u16, u8, u8) {
    ((entry >> 16) as u16, (entry >> 8) as u8, entry as u8)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mapping_entries() {
        assert_eq!(mapping(CONTROLWORD, 0, 16), 0x6040_0010);
        assert_eq!(mapping(POSITION_ACTUAL, 0, 32), 0x6064_0020);
        assert_eq!(unmap(0x6077_0010), (TORQUE_ACTUAL, 0, 16));
    }
}
