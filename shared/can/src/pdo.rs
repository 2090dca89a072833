//! The process-data layout of a torque-mode axis and its codecs.
//!
//! - RPDO1 (master → drive, COB-ID 0x200 + node, 4 bytes):
//!   controlword (u16) + target torque (i16, ‰ of rated torque).
//! - TPDO1 (drive → master, COB-ID 0x180 + node) with
//!   [`FeedbackLayout::Torque`]: statusword (u16), position actual (i32)
//!   and torque actual (i16): 8 bytes, one frame.
//! - TPDO1 with [`FeedbackLayout::Velocity`]: statusword and position
//!   actual (6 bytes), plus TPDO2 (0x280 + node) with velocity actual
//!   (i32), because 2 + 4 + 4 = 10 bytes do not fit one classic frame.
//!
//! All little-endian, as CANopen maps objects. Encoders and decoders are
//! allocation-free and total (no panics on any input).

use crate::canopen::{CobKind, NodeId, classify, cob};
use crate::frame::CanFrame;
use crate::od;

/// Which feedback the drive sends besides statusword and position.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum FeedbackLayout {
    /// Torque actual (0x6077) in TPDO1: one 8-byte frame per axis.
    #[default]
    Torque,
    /// Velocity actual (0x606C) in a second TPDO: two frames per axis.
    Velocity,
}

const TPDO1_TORQUE: [u32; 3] = [
    od::mapping(od::STATUSWORD, 0, 16),
    od::mapping(od::POSITION_ACTUAL, 0, 32),
    od::mapping(od::TORQUE_ACTUAL, 0, 16),
];
const TPDO1_VELOCITY: [u32; 2] = [
    od::mapping(od::STATUSWORD, 0, 16),
    od::mapping(od::POSITION_ACTUAL, 0, 32),
];
const TPDO2_VELOCITY: [u32; 1] = [od::mapping(od::VELOCITY_ACTUAL, 0, 32)];

/// RPDO1 mapping: controlword + target torque.
pub const RPDO1_MAPPING: [u32; 2] = [
    od::mapping(od::CONTROLWORD, 0, 16),
    od::mapping(od::TARGET_TORQUE, 0, 16),
];

impl FeedbackLayout {
    /// TPDO1 mapping entries.
    pub const fn tpdo1_mapping(self) -> &'static [u32] {
        match self {
            FeedbackLayout::Torque => &TPDO1_TORQUE,
            FeedbackLayout::Velocity => &TPDO1_VELOCITY,
        }
    }

    /// TPDO2 mapping entries (empty: TPDO2 unused and disabled).
    pub const fn tpdo2_mapping(self) -> &'static [u32] {
        match self {
            FeedbackLayout::Torque => &[],
            FeedbackLayout::Velocity => &TPDO2_VELOCITY,
        }
    }

    /// TPDO frames per axis and cycle.
    pub const fn tpdo_count(self) -> u8 {
        match self {
            FeedbackLayout::Torque => 1,
            FeedbackLayout::Velocity => 2,
        }
    }

    /// Payload bytes of TPDO1.
    pub const fn tpdo1_len(self) -> u8 {
        match self {
            FeedbackLayout::Torque => 8,
            FeedbackLayout::Velocity => 6,
        }
    }
}

/// RPDO1 of `node`: `[cw lo, cw hi, torque lo, torque hi]`.
pub fn rpdo1_frame(node: NodeId, controlword: u16, target_torque: i16) -> CanFrame {
    let c = controlword.to_le_bytes();
    let t = target_torque.to_le_bytes();
    CanFrame::from_array(cob::rpdo1(node), 4, [c[0], c[1], t[0], t[1], 0, 0, 0, 0])
}

/// Decodes an RPDO1 (node, controlword, target torque).
pub fn decode_rpdo1(frame: &CanFrame) -> Option<(NodeId, u16, i16)> {
    let CobKind::Rpdo(1, node) = classify(frame.std_id()?) else {
        return None;
    };
    if frame.len() < 4 {
        return None;
    }
    let d = frame.data_array();
    Some((
        node,
        u16::from_le_bytes([d[0], d[1]]),
        i16::from_le_bytes([d[2], d[3]]),
    ))
}

/// Decoded TPDO1 content.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct Tpdo1 {
    /// The statusword (object 0x6041).
    pub statusword: u16,
    /// Position actual (counts).
    pub position: i32,
    /// Torque actual (‰), with [`FeedbackLayout::Torque`].
    pub torque: Option<i16>,
}

/// TPDO1 of `node` in `layout` (used by tests and reference senders; the
/// virtual drive builds its PDOs from its own mapping objects).
pub fn tpdo1_frame(node: NodeId, layout: FeedbackLayout, t: &Tpdo1) -> CanFrame {
    let s = t.statusword.to_le_bytes();
    let p = t.position.to_le_bytes();
    let q = t.torque.unwrap_or(0).to_le_bytes();
    CanFrame::from_array(
        cob::tpdo1(node),
        layout.tpdo1_len(),
        [s[0], s[1], p[0], p[1], p[2], p[3], q[0], q[1]],
    )
}

/// Decodes a TPDO1 in `layout`; `None` for other frames or short payloads.
pub fn decode_tpdo1(frame: &CanFrame, layout: FeedbackLayout) -> Option<(NodeId, Tpdo1)> {
    let CobKind::Tpdo(1, node) = classify(frame.std_id()?) else {
        return None;
    };
    if frame.len() < layout.tpdo1_len() {
        return None;
    }
    let d = frame.data_array();
    Some((
        node,
        Tpdo1 {
            statusword: u16::from_le_bytes([d[0], d[1]]),
            position: i32::from_le_bytes([d[2], d[3], d[4], d[5]]),
            torque: match layout {
                FeedbackLayout::Torque => Some(i16::from_le_bytes([d[6], d[7]])),
                FeedbackLayout::Velocity => None,
            },
        },
    ))
}

/// TPDO2 (velocity actual) of `node`.
pub fn tpdo2_velocity_frame(node: NodeId, velocity: i32) -> CanFrame {
    let v = velocity.to_le_bytes();
    CanFrame::from_array(
        cob::TPDO[1] + u16::from(node.get()),
        4,
        [v[0], v[1], v[2], v[3], 0, 0, 0, 0],
    )
}

/// Decodes a TPDO2 carrying velocity actual.
pub fn decode_tpdo2_velocity(frame: &CanFrame) -> Option<(NodeId, i32)> {
    let CobKind::Tpdo(2, node) = classify(frame.std_id()?) else {
        return None;
    };
    if frame.len() < 4 {
        return None;
    }
    let d = frame.data_array();
    Some((node, i32::from_le_bytes([d[0], d[1], d[2], d[3]])))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rpdo_bytes() {
        let n = NodeId::new(1).unwrap();
        let f = rpdo1_frame(n, 0x000F, -123);
        assert_eq!(f.id(), 0x201);
        assert_eq!(f.data(), &[0x0F, 0x00, 0x85, 0xFF]);
        assert_eq!(decode_rpdo1(&f), Some((n, 0x000F, -123)));
    }

    #[test]
    fn tpdo_roundtrip() {
        let n = NodeId::new(2).unwrap();
        let t = Tpdo1 {
            statusword: 0x1237,
            position: -100_000,
            torque: Some(-5),
        };
        let f = tpdo1_frame(n, FeedbackLayout::Torque, &t);
        assert_eq!(f.id(), 0x182);
        assert_eq!(decode_tpdo1(&f, FeedbackLayout::Torque), Some((n, t)));
        let v = tpdo1_frame(n, FeedbackLayout::Velocity, &Tpdo1 { torque: None, ..t });
        assert_eq!(v.len(), 6);
        assert_eq!(
            decode_tpdo1(&v, FeedbackLayout::Velocity).unwrap().1.torque,
            None
        );
        // A 6-byte TPDO1 is too short for the torque layout.
        assert_eq!(decode_tpdo1(&v, FeedbackLayout::Torque), None);
        let w = tpdo2_velocity_frame(n, -7);
        assert_eq!(w.id(), 0x282);
        assert_eq!(decode_tpdo2_velocity(&w), Some((n, -7)));
        assert_eq!(decode_tpdo2_velocity(&f), None);
    }
}
