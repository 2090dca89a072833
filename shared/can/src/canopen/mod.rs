//! The CiA 301 (CANopen application layer) subset a CiA 402 master needs:
//! predefined connection set COB-IDs, NMT, SYNC, EMCY, heartbeat and an
//! expedited SDO client/server codec.
//!
//! Every decoder takes any [`CanFrame`] and returns `None`/`Err` for frames
//! that do not fit; none of them panics on malformed input.

use std::fmt;

use crate::frame::CanFrame;

mod heartbeat;
pub mod sdo;

pub use heartbeat::{HeartbeatConsumer, HeartbeatEvent};
pub use sdo::{SdoAbortCode, SdoClient, SdoError, SdoResponse, SdoValue};

/// A CANopen node id, 1..=127.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct NodeId(u8);

impl NodeId {
    /// `None` outside 1..=127 (0 addresses all nodes in NMT and is not a node).
    pub const fn new(id: u8) -> Option<NodeId> {
        if id >= 1 && id <= 127 {
            Some(NodeId(id))
        } else {
            None
        }
    }

    /// The raw id.
    pub const fn get(self) -> u8 {
        self.0
    }
}

impl fmt::Display for NodeId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "node {}", self.0)
    }
}

/// The identity object 0x1018 (CiA 301 §7.5.2.29): who made the device
/// (vendor-ID, assigned by CiA), which product, which revision, which one.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct Identity {
    /// Vendor-ID (0x1018 sub 1, assigned by CiA).
    pub vendor_id: u32,
    /// Product code (0x1018 sub 2).
    pub product_code: u32,
    /// Revision number (0x1018 sub 3).
    pub revision: u32,
    /// Serial number (0x1018 sub 4).
    pub serial: u32,
}

impl fmt::Display for Identity {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "vendor {:#010x}, product {:#010x}, revision {:#010x}, serial {:#010x}",
            self.vendor_id, self.product_code, self.revision, self.serial
        )
    }
}

/// Predefined connection set COB-IDs (CiA 301 §7.3.5).
pub mod cob {
    use super::NodeId;

    /// NMT node control (master → nodes).
    pub const NMT: u16 = 0x000;
    /// SYNC.
    pub const SYNC: u16 = 0x080;
    /// EMCY base (+ node id).
    pub const EMCY: u16 = 0x080;
    /// TPDO1..4 bases (+ node id): node → master.
    pub const TPDO: [u16; 4] = [0x180, 0x280, 0x380, 0x480];
    /// RPDO1..4 bases (+ node id): master → node.
    pub const RPDO: [u16; 4] = [0x200, 0x300, 0x400, 0x500];
    /// SDO server → client base (responses).
    pub const SDO_TX: u16 = 0x580;
    /// SDO client → server base (requests).
    pub const SDO_RX: u16 = 0x600;
    /// NMT error control (heartbeat / boot-up) base.
    pub const HEARTBEAT: u16 = 0x700;

    /// EMCY of `node`.
    pub const fn emcy(node: NodeId) -> u16 {
        EMCY + node.get() as u16
    }
    /// TPDO `n` (1..=4) of `node`.
    pub const fn tpdo(n: u8, node: NodeId) -> Option<u16> {
        if n >= 1 && n <= 4 {
            Some(TPDO[(n - 1) as usize] + node.get() as u16)
        } else {
            None
        }
    }
    /// RPDO `n` (1..=4) of `node`.
    pub const fn rpdo(n: u8, node: NodeId) -> Option<u16> {
        if n >= 1 && n <= 4 {
            Some(RPDO[(n - 1) as usize] + node.get() as u16)
        } else {
            None
        }
    }
    /// TPDO1 of `node` (the feedback PDO).
    pub const fn tpdo1(node: NodeId) -> u16 {
        TPDO[0] + node.get() as u16
    }
    /// RPDO1 of `node` (the command PDO).
    pub const fn rpdo1(node: NodeId) -> u16 {
        RPDO[0] + node.get() as u16
    }
    /// SDO responses from `node`.
    pub const fn sdo_tx(node: NodeId) -> u16 {
        SDO_TX + node.get() as u16
    }
    /// SDO requests to `node`.
    pub const fn sdo_rx(node: NodeId) -> u16 {
        SDO_RX + node.get() as u16
    }
    /// Heartbeat / boot-up of `node`.
    pub const fn heartbeat(node: NodeId) -> u16 {
        HEARTBEAT + node.get() as u16
    }
}

/// What a standard COB-ID is in the predefined connection set.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CobKind {
    /// NMT node control (COB-ID 0x000).
    Nmt,
    /// SYNC (0x080).
    Sync,
    /// The node's emergency message (0x080 + node).
    Emcy(NodeId),
    /// TPDO number (1..=4) and node.
    Tpdo(u8, NodeId),
    /// RPDO number (1..=4) and node.
    Rpdo(u8, NodeId),
    /// SDO server → client (0x580 + node).
    SdoTx(NodeId),
    /// SDO client → server (0x600 + node).
    SdoRx(NodeId),
    /// Heartbeat and boot-up (0x700 + node).
    Heartbeat(NodeId),
    /// Anything else.
    Other,
}

/// Classifies an 11-bit COB-ID.
pub fn classify(id: u16) -> CobKind {
    if id == cob::NMT {
        return CobKind::Nmt;
    }
    if id == cob::SYNC {
        return CobKind::Sync;
    }
    let func = id & 0x780;
    let Some(node) = NodeId::new((id & 0x7F) as u8) else {
        return CobKind::Other;
    };
    match func {
        0x080 => CobKind::Emcy(node),
        0x180 => CobKind::Tpdo(1, node),
        0x280 => CobKind::Tpdo(2, node),
        0x380 => CobKind::Tpdo(3, node),
        0x480 => CobKind::Tpdo(4, node),
        0x200 => CobKind::Rpdo(1, node),
        0x300 => CobKind::Rpdo(2, node),
        0x400 => CobKind::Rpdo(3, node),
        0x500 => CobKind::Rpdo(4, node),
        0x580 => CobKind::SdoTx(node),
        0x600 => CobKind::SdoRx(node),
        0x700 => CobKind::Heartbeat(node),
        _ => CobKind::Other,
    }
}

/// NMT node-control commands (CiA 301 §7.2.8.3.1).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum NmtCommand {
    /// Start remote node: to operational.
    Start = 0x01,
    /// Stop remote node: to stopped.
    Stop = 0x02,
    /// Enter pre-operational.
    EnterPreOperational = 0x80,
    /// Reset node: the application and communication parameters.
    ResetNode = 0x81,
    /// Reset communication: the communication parameters.
    ResetCommunication = 0x82,
}

impl NmtCommand {
    /// Parses a command specifier.
    pub const fn from_byte(b: u8) -> Option<NmtCommand> {
        match b {
            0x01 => Some(NmtCommand::Start),
            0x02 => Some(NmtCommand::Stop),
            0x80 => Some(NmtCommand::EnterPreOperational),
            0x81 => Some(NmtCommand::ResetNode),
            0x82 => Some(NmtCommand::ResetCommunication),
            _ => None,
        }
    }

    /// The NMT frame addressed to `target` (`None` = all nodes).
    pub const fn frame(self, target: Option<NodeId>) -> CanFrame {
        let node = match target {
            Some(n) => n.get(),
            None => 0,
        };
        CanFrame::from_array(cob::NMT, 2, [self as u8, node, 0, 0, 0, 0, 0, 0])
    }

    /// Decodes an NMT frame into the command and the addressed node id
    /// (0 = all).
    pub fn decode(frame: &CanFrame) -> Option<(NmtCommand, u8)> {
        if frame.std_id()? != cob::NMT || frame.len() < 2 {
            return None;
        }
        let d = frame.data();
        let node = d[1];
        if node > 127 {
            return None;
        }
        Some((NmtCommand::from_byte(d[0])?, node))
    }

    /// True if a node with id `node` must obey an NMT frame addressed to
    /// `target`.
    pub const fn addresses(target: u8, node: NodeId) -> bool {
        target == 0 || target == node.get()
    }
}

/// NMT states as reported in heartbeat messages (CiA 301 §7.2.8.3.2).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum NmtState {
    /// Boot-up (sent once, entering pre-operational).
    BootUp = 0x00,
    /// Stopped.
    Stopped = 0x04,
    /// Operational: PDOs are exchanged.
    Operational = 0x05,
    /// Pre-operational: SDOs only.
    PreOperational = 0x7F,
}

impl NmtState {
    /// Parses a heartbeat state byte (the toggle bit 7 is ignored).
    pub const fn from_byte(b: u8) -> Option<NmtState> {
        match b & 0x7F {
            0x00 => Some(NmtState::BootUp),
            0x04 => Some(NmtState::Stopped),
            0x05 => Some(NmtState::Operational),
            0x7F => Some(NmtState::PreOperational),
            _ => None,
        }
    }
}

impl fmt::Display for NmtState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            NmtState::BootUp => "boot-up",
            NmtState::Stopped => "stopped",
            NmtState::Operational => "operational",
            NmtState::PreOperational => "pre-operational",
        })
    }
}

/// The heartbeat (or, with [`NmtState::BootUp`], boot-up) frame of `node`.
pub const fn heartbeat_frame(node: NodeId, state: NmtState) -> CanFrame {
    CanFrame::from_array(cob::heartbeat(node), 1, [state as u8, 0, 0, 0, 0, 0, 0, 0])
}

/// Decodes a heartbeat / boot-up frame.
pub fn decode_heartbeat(frame: &CanFrame) -> Option<(NodeId, NmtState)> {
    let CobKind::Heartbeat(node) = classify(frame.std_id()?) else {
        return None;
    };
    if frame.is_empty() {
        return None;
    }
    Some((node, NmtState::from_byte(frame.data()[0])?))
}

/// SYNC producer. With a counter (CiA 301 object 0x1019 > 1) the SYNC
/// carries one byte counting 1..=overflow, which lets consumers detect lost
/// SYNCs; without it the SYNC is empty (the common case for drives).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SyncProducer {
    overflow: u8,
    counter: u8,
}

impl SyncProducer {
    /// `counter_overflow` 0 or 1 = no counter; 2..=240 = counter period
    /// (values above 240 are clamped to 240 as 241..=255 are reserved).
    pub const fn new(counter_overflow: u8) -> SyncProducer {
        SyncProducer {
            overflow: if counter_overflow > 240 {
                240
            } else {
                counter_overflow
            },
            counter: 0,
        }
    }

    /// The next SYNC frame.
    pub fn next_frame(&mut self) -> CanFrame {
        if self.overflow < 2 {
            return CanFrame::from_array(cob::SYNC, 0, [0; 8]);
        }
        self.counter = if self.counter >= self.overflow {
            1
        } else {
            self.counter + 1
        };
        CanFrame::from_array(cob::SYNC, 1, [self.counter, 0, 0, 0, 0, 0, 0, 0])
    }
}

/// Decodes a SYNC: `Some(None)` without counter, `Some(Some(c))` with.
pub fn decode_sync(frame: &CanFrame) -> Option<Option<u8>> {
    if frame.std_id()? != cob::SYNC {
        return None;
    }
    Some(frame.data().first().copied())
}

/// An emergency message (CiA 301 §7.2.7).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Emergency {
    /// The node that sent it.
    pub node: NodeId,
    /// Emergency error code (CiA 301 / CiA 402 table).
    pub code: u16,
    /// Error register (object 0x1001).
    pub register: u8,
    /// Manufacturer-specific bytes.
    pub manufacturer: [u8; 5],
}

impl Emergency {
    /// Decodes an EMCY frame (0x081..=0x0FF). Short frames are accepted with
    /// missing bytes as zero, as long as the error code is present.
    pub fn decode(frame: &CanFrame) -> Option<Emergency> {
        let CobKind::Emcy(node) = classify(frame.std_id()?) else {
            return None;
        };
        if frame.len() < 2 {
            return None;
        }
        let d = frame.data_array();
        Some(Emergency {
            node,
            code: u16::from_le_bytes([d[0], d[1]]),
            register: d[2],
            manufacturer: [d[3], d[4], d[5], d[6], d[7]],
        })
    }

    /// The EMCY frame.
    pub fn frame(&self) -> CanFrame {
        let c = self.code.to_le_bytes();
        let m = self.manufacturer;
        CanFrame::from_array(
            cob::emcy(self.node),
            8,
            [c[0], c[1], self.register, m[0], m[1], m[2], m[3], m[4]],
        )
    }

    /// Code 0x0000: "error reset or no error" (the node cleared its errors).
    pub const fn is_reset(&self) -> bool {
        self.code == 0
    }

    /// Human-readable meaning of the code.
    pub fn description(&self) -> &'static str {
        emcy_description(self.code)
    }
}

impl fmt::Display for Emergency {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}: EMCY {:#06x} ({}), error register {:#04x}",
            self.node,
            self.code,
            self.description(),
            self.register
        )
    }
}

/// Meaning of an emergency error code: the common CiA 301 / CiA 402 codes
/// exactly, anything else by its class (high byte / high nibble).
pub fn emcy_description(code: u16) -> &'static str {
    match code {
        0x0000 => "error reset or no error",
        0x1000 => "generic error",
        0x2300 => "output current",
        0x2310 => "continuous over-current",
        0x2311 => "continuous over-current (device internal)",
        0x2320 => "short circuit / earth leakage",
        0x2330 => "earth leakage",
        0x2340 => "short circuit",
        0x3100 => "mains voltage",
        0x3210 => "DC link over-voltage",
        0x3220 => "DC link under-voltage",
        0x4210 => "excess temperature device",
        0x4310 => "excess temperature drive",
        0x5000 => "device hardware",
        0x5113 => "supply low voltage",
        0x5441 => "safety input (STO) active",
        0x6000 => "device software",
        0x6320 => "parameter error",
        0x7121 => "motor blocked",
        0x7122 => "motor error or commutation malfunction",
        0x7300 => "sensor",
        0x7305 => "incremental sensor 1 fault",
        0x7310 => "speed sensor",
        0x7320 => "position sensor",
        0x8110 => "CAN overrun (objects lost)",
        0x8120 => "CAN in error passive mode",
        0x8130 => "life guard or heartbeat error",
        0x8140 => "recovered from bus-off",
        0x8141 => "bus-off",
        0x8210 => "PDO not processed due to length error",
        0x8220 => "PDO length exceeded",
        0x8240 => "unexpected SYNC data length",
        0x8250 => "RPDO timeout",
        0x8400 => "velocity speed controller (deviation)",
        0x8611 => "following error",
        0x8612 => "reference limit",
        0xFF00..=0xFFFF => "device specific",
        _ => match code >> 12 {
            0x1 => "generic error",
            0x2 => "current",
            0x3 => "voltage",
            0x4 => "temperature",
            0x5 => "device hardware",
            0x6 => "device software",
            0x7 => "additional modules",
            0x8 => match code >> 8 {
                0x81 => "communication",
                0x82 => "protocol error",
                _ => "monitoring",
            },
            0x9 => "external error",
            0xF => "additional functions",
            _ => "unknown error code",
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn n(id: u8) -> NodeId {
        NodeId::new(id).unwrap()
    }

    #[test]
    fn node_ids() {
        assert!(NodeId::new(0).is_none());
        assert!(NodeId::new(128).is_none());
        assert_eq!(n(127).get(), 127);
    }

    #[test]
    fn cob_ids_and_classification() {
        let a = n(5);
        assert_eq!(cob::emcy(a), 0x085);
        assert_eq!(cob::tpdo(1, a), Some(0x185));
        assert_eq!(cob::tpdo(4, a), Some(0x485));
        assert_eq!(cob::tpdo(5, a), None);
        assert_eq!(cob::rpdo(2, a), Some(0x305));
        assert_eq!(cob::rpdo(0, a), None);
        assert_eq!(cob::sdo_tx(a), 0x585);
        assert_eq!(cob::sdo_rx(a), 0x605);
        assert_eq!(cob::heartbeat(a), 0x705);
        assert_eq!(classify(0x000), CobKind::Nmt);
        assert_eq!(classify(0x080), CobKind::Sync);
        assert_eq!(classify(0x085), CobKind::Emcy(a));
        assert_eq!(classify(0x385), CobKind::Tpdo(3, a));
        assert_eq!(classify(0x505), CobKind::Rpdo(4, a));
        assert_eq!(classify(0x585), CobKind::SdoTx(a));
        assert_eq!(classify(0x605), CobKind::SdoRx(a));
        assert_eq!(classify(0x705), CobKind::Heartbeat(a));
        assert_eq!(classify(0x700), CobKind::Other);
        assert_eq!(classify(0x7E5), CobKind::Other);
    }

    #[test]
    fn nmt_frames() {
        let f = NmtCommand::Start.frame(Some(n(1)));
        assert_eq!(f.id(), 0x000);
        assert_eq!(f.data(), &[0x01, 0x01]);
        assert_eq!(NmtCommand::decode(&f), Some((NmtCommand::Start, 1)));
        let all = NmtCommand::ResetCommunication.frame(None);
        assert_eq!(all.data(), &[0x82, 0x00]);
        assert!(NmtCommand::addresses(0, n(3)));
        assert!(!NmtCommand::addresses(2, n(3)));
        for c in [
            NmtCommand::Stop,
            NmtCommand::EnterPreOperational,
            NmtCommand::ResetNode,
        ] {
            assert_eq!(NmtCommand::decode(&c.frame(Some(n(9)))), Some((c, 9)));
        }
        assert_eq!(
            NmtCommand::decode(&CanFrame::new(0, &[0x03, 1]).unwrap()),
            None
        );
        assert_eq!(
            NmtCommand::decode(&CanFrame::new(0, &[0x01]).unwrap()),
            None
        );
    }

    #[test]
    fn heartbeats() {
        let op = heartbeat_frame(n(1), NmtState::Operational);
        assert_eq!(op.id(), 0x701);
        assert_eq!(op.data(), &[0x05]);
        let boot = heartbeat_frame(n(1), NmtState::BootUp);
        assert_eq!(boot.data(), &[0x00]);
        assert_eq!(decode_heartbeat(&op), Some((n(1), NmtState::Operational)));
        assert_eq!(decode_heartbeat(&boot), Some((n(1), NmtState::BootUp)));
        let toggled = CanFrame::new(0x702, &[0x85]).unwrap();
        assert_eq!(
            decode_heartbeat(&toggled),
            Some((n(2), NmtState::Operational))
        );
        assert_eq!(
            decode_heartbeat(&CanFrame::new(0x702, &[0x7F]).unwrap()),
            Some((n(2), NmtState::PreOperational))
        );
        assert_eq!(
            decode_heartbeat(&CanFrame::new(0x702, &[0x04]).unwrap()),
            Some((n(2), NmtState::Stopped))
        );
        assert_eq!(
            decode_heartbeat(&CanFrame::new(0x702, &[0x33]).unwrap()),
            None
        );
        assert_eq!(decode_heartbeat(&CanFrame::new(0x702, &[]).unwrap()), None);
    }

    #[test]
    fn sync_counter() {
        let mut s = SyncProducer::new(0);
        let f = s.next_frame();
        assert_eq!((f.id(), f.len()), (0x080, 0));
        assert_eq!(decode_sync(&f), Some(None));
        let mut s = SyncProducer::new(3);
        let c: Vec<u8> = (0..7).map(|_| s.next_frame().data()[0]).collect();
        assert_eq!(c, [1, 2, 3, 1, 2, 3, 1]);
        assert_eq!(decode_sync(&s.next_frame()), Some(Some(2)));
        assert_eq!(decode_sync(&CanFrame::new(0x81, &[]).unwrap()), None);
    }

    #[test]
    fn emcy_decode() {
        let f = CanFrame::new(0x081, &[0x10, 0x23, 0x02, 1, 2, 3, 4, 5]).unwrap();
        let e = Emergency::decode(&f).unwrap();
        assert_eq!(e.node, n(1));
        assert_eq!(e.code, 0x2310);
        assert_eq!(e.register, 0x02);
        assert_eq!(e.manufacturer, [1, 2, 3, 4, 5]);
        assert_eq!(e.description(), "continuous over-current");
        assert_eq!(e.frame(), f);
        assert!(e.to_string().contains("node 1"));
        assert!(e.to_string().contains("0x2310"));
        assert_eq!(emcy_description(0x2399), "current");
        assert_eq!(emcy_description(0x8199), "communication");
        assert_eq!(emcy_description(0xFF12), "device specific");
        assert_eq!(
            Emergency::decode(&CanFrame::new(0x080, &[0; 8]).unwrap()),
            None
        );
        assert_eq!(
            Emergency::decode(&CanFrame::new(0x081, &[1]).unwrap()),
            None
        );
    }
}
