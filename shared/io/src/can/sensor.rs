//! The force sensor as a CANopen node.
//!
//! The end-effector force sensor is not a drive: on the lab robot it is a
//! device of its own. Here it is a CANopen node (`can.force_sensor_node`,
//! 0x10 by default) whose TPDO1 (COB-ID 0x180 + node, every SYNC) carries
//! the force the robot applies to its environment: for a planar task Fx and
//! Fy as i32 in mN (little-endian), objects 0x2100 sub 1 and sub 2; for a
//! 3-D task Fx, Fy, Fz as i16 in 10 mN (±327.67 N; the configuration keeps
//! the servo's force limit below it), objects 0x2101 sub 1 to 3, 6 bytes
//! (three i32 would need 12 bytes: two frames per SYNC). `mbfc drive-sim` plays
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

/// Manufacturer-specific object of a 3-D sensor: sub 1 Fx, 2 Fy, 3 Fz
/// (i16, 10 mN).
pub const FORCE_3D_OBJECT: u16 = 0x2101;

/// The 3-D force object as the sensor's dictionary describes it.
pub const FORCE_3D_OBJECTS: &[Object] = &[Object::record(
    FORCE_3D_OBJECT,
    "Force 3-D",
    &[
        Entry::new(
            0,
            "Highest sub-index supported",
            DataType::Unsigned8,
            Access::Const,
        ),
        Entry::new(1, "Fx (10 mN)", DataType::Integer16, Access::Ro).mappable(),
        Entry::new(2, "Fy (10 mN)", DataType::Integer16, Access::Ro).mappable(),
        Entry::new(3, "Fz (10 mN)", DataType::Integer16, Access::Ro).mappable(),
    ],
)];

/// TPDO1 mapping of a 3-D force sensor node.
pub const FORCE_3D_TPDO1_MAPPING: [u32; 3] = [
    od::mapping(FORCE_3D_OBJECT, 1, 16),
    od::mapping(FORCE_3D_OBJECT, 2, 16),
    od::mapping(FORCE_3D_OBJECT, 3, 16),
];

/// The 3-D force sensor as `mbfc drive-sim` plays it.
pub const FORCE_SENSOR_3D: SensorProfile = SensorProfile {
    device_type: FORCE_SENSOR_DEVICE_TYPE,
    name: "mbfc virtual 3-D force sensor",
    objects: FORCE_3D_OBJECTS,
    tpdo1: &FORCE_3D_TPDO1_MAPPING,
};

/// The sensor profile for a task of `dims` coordinates.
pub fn profile(dims: usize) -> &'static SensorProfile {
    if dims == 3 {
        &FORCE_SENSOR_3D
    } else {
        &FORCE_SENSOR
    }
}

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

fn to_cn(f: f64) -> i16 {
    if f.is_nan() {
        0
    } else {
        (f * 100.0)
            .round()
            .clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16
    }
}

/// TPDO1 payload for a force of 2 (i32 mN) or 3 (i16 10 mN) components.
pub fn encode(f: &[f64]) -> [u8; 8] {
    if f.len() == 3 {
        let mut d = [0; 8];
        for (i, v) in f.iter().enumerate() {
            d[2 * i..2 * i + 2].copy_from_slice(&to_cn(*v).to_le_bytes());
        }
        d
    } else {
        encode_force(
            f.first().copied().unwrap_or(0.0),
            f.get(1).copied().unwrap_or(0.0),
        )
    }
}

/// The force of a D-dimensional task in a TPDO1 payload (D = 3: i16 in
/// 10 mN; otherwise Fx, Fy as i32 mN and the rest zero). Allocation-free.
pub fn decode_force<const D: usize>(data: &[u8; 8]) -> nalgebra::SVector<f64, D> {
    if D == 3 {
        nalgebra::SVector::from_fn(|i, _| {
            f64::from(i16::from_le_bytes([data[2 * i], data[2 * i + 1]])) / 100.0
        })
    } else {
        let (fx, fy) = decode_force_2d(data);
        nalgebra::SVector::from_fn(|i, _| match i {
            0 => fx,
            1 => fy,
            _ => 0.0,
        })
    }
}

/// The force (N) in a TPDO1 payload.
pub fn decode_force_2d(data: &[u8; 8]) -> (f64, f64) {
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
        assert_eq!(decode_force_2d(&d), (-6.488, 0.0));
        assert_eq!(
            decode_force_2d(&encode_force(1e12, f64::NAN)),
            (f64::from(i32::MAX) / 1000.0, 0.0)
        );
        assert_eq!(FORCE_TPDO1_MAPPING[0], 0x2100_0120);
    }

    #[test]
    fn three_d_force_in_10_mn_saturating() {
        let d = encode(&[-6.4876, 0.004, 250.0]);
        let f = decode_force::<3>(&d);
        assert_eq!((f[0], f[1], f[2]), (-6.49, 0.0, 250.0));
        let f = decode_force::<3>(&encode(&[1e6, -1e6, f64::NAN]));
        assert_eq!((f[0], f[1], f[2]), (327.67, -327.68, 0.0));
        assert_eq!(FORCE_3D_TPDO1_MAPPING[2], 0x2101_0310);
        let f2 = decode_force::<2>(&encode(&[1.5, -2.25]));
        assert_eq!((f2[0], f2[1]), (1.5, -2.25));
    }
}
