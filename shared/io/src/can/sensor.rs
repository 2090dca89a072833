//! The force sensor as a CANopen node.
//!
//! The end-effector force sensor is not a drive: on the lab robot it is a
//! device of its own. Here it is a CANopen node (`can.force_sensor_node`,
//! 0x10 by default) whose TPDO1 (COB-ID 0x180 + node, every SYNC) carries
//! the force the robot applies to its environment: Fx and Fy as i32 in mN
//! (little-endian), objects 0x2100 sub 1 and sub 2. `mbfc drive-sim` plays
//! it from the plant's sensor model; [`crate::can::CanRobotIo`] reads it like
//! any TPDO, and a missing one is a fault like a drive's.

use mbfc_can::device::dictionary::{Access, DataType, Entry, Object};
use mbfc_can::od;
use mbfc_can::sensor::SensorProfile;

/// Manufacturer-specific object holding the force: sub 1 Fx, sub 2 Fy (i32, mN).
pub const FORCE_OBJECT: u16 = 0x2100;

/// The force object as the sensor's dictionary describes it.
pub const FORCE_OBJECTS: &[Object] = &[Object::record(
    FORCE_OBJECT,
    "Force",
    &[
        Entry::new(
            0,
            "Highest sub-index supported",
            DataType::Unsigned8,
            Access::Const,
        ),
        Entry::new(1, "Fx (mN)", DataType::Integer32, Access::Ro).mappable(),
        Entry::new(2, "Fy (mN)", DataType::Integer32, Access::Ro).mappable(),
    ],
)];

/// TPDO1 mapping of the force sensor node.
pub const FORCE_TPDO1_MAPPING: [u32; 2] = [
    od::mapping(FORCE_OBJECT, 1, 32),
    od::mapping(FORCE_OBJECT, 2, 32),
];

/// TPDO1 payload length.
pub const FORCE_TPDO1_LEN: u8 = 8;

/// Device type (object 0x1000): CiA 404 (measuring devices).
pub const FORCE_SENSOR_DEVICE_TYPE: u32 = 0x0000_0194;

/// The force sensor as `mbfc drive-sim` plays it.
pub const FORCE_SENSOR: SensorProfile = SensorProfile {
    device_type: FORCE_SENSOR_DEVICE_TYPE,
    name: "mbfc virtual force sensor",
    objects: FORCE_OBJECTS,
    tpdo1: &FORCE_TPDO1_MAPPING,
};

fn to_mn(f: f64) -> i32 {
    if f.is_nan() {
        0
    } else {
        (f * 1000.0)
            .round()
            .clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
    }
}

/// TPDO1 payload for a force (N): rounded to mN, saturating; NaN → 0.
pub fn encode_force(fx: f64, fy: f64) -> [u8; 8] {
    let x = to_mn(fx).to_le_bytes();
    let y = to_mn(fy).to_le_bytes();
    [x[0], x[1], x[2], x[3], y[0], y[1], y[2], y[3]]
}

/// The force (N) in a TPDO1 payload.
pub fn decode_force(data: &[u8; 8]) -> (f64, f64) {
    let fx = i32::from_le_bytes([data[0], data[1], data[2], data[3]]);
    let fy = i32::from_le_bytes([data[4], data[5], data[6], data[7]]);
    (f64::from(fx) / 1000.0, f64::from(fy) / 1000.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn force_roundtrip_in_millinewton() {
        let d = encode_force(-6.4876, 0.0004);
        assert_eq!(&d[..4], &(-6488i32).to_le_bytes());
        assert_eq!(decode_force(&d), (-6.488, 0.0));
        assert_eq!(
            decode_force(&encode_force(1e12, f64::NAN)),
            (f64::from(i32::MAX) / 1000.0, 0.0)
        );
        assert_eq!(FORCE_TPDO1_MAPPING[0], 0x2100_0120);
    }
}
