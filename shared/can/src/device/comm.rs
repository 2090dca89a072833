//! The communication profile area of a device's dictionary (CiA 301,
//! 0x1000–0x1FFF): the values and the rules a write must follow (the PDO
//! mapping procedure, COB-IDs and inhibit times that only change while
//! the PDO is invalid, the SYNC counter only without a cycle period). NMT
//! reset communication puts all of it back to its defaults.

use super::dictionary::Dictionary;
use crate::canopen::sdo::{SdoAbortCode, SdoBuffer, SdoData};
use crate::canopen::{NodeId, cob};
use crate::od;

/// PDOs per direction.
pub const PDOS: usize = 4;
/// Entries per PDO mapping.
pub const MAX_MAP: usize = 8;

/// COB-ID bit 30: no RTR allowed on this PDO (TPDO) / SYNC producer (0x1005).
pub const COB_BIT30: u32 = 0x4000_0000;
/// COB-ID bit 29: 29-bit identifier (not supported here).
const COB_EXTENDED: u32 = 0x2000_0000;

/// A PDO communication parameter (0x1400.. / 0x1800..).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PdoComm {
    pub cob_id: u32,
    pub transmission: u8,
    /// TPDO: minimum time between two transmissions (100 µs units).
    pub inhibit_100us: u16,
    /// TPDO: event-driven transmission at least this often (ms; 0 off).
    pub event_timer_ms: u16,
    /// TPDO: the SYNC counter value that starts a cyclic TPDO (0: any).
    pub sync_start: u8,
}

impl PdoComm {
    pub fn valid(&self) -> bool {
        self.cob_id & od::PDO_COB_INVALID == 0
    }

    /// The 11-bit identifier.
    pub fn id(&self) -> u16 {
        (self.cob_id & 0x7FF) as u16
    }

    /// A TPDO: remote requests are answered (bit 30 clear).
    pub fn rtr_allowed(&self) -> bool {
        self.cob_id & COB_BIT30 == 0
    }
}

/// A PDO mapping parameter (0x1600.. / 0x1A00..).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PdoMap {
    pub count: u8,
    pub entries: [u32; MAX_MAP],
}

impl PdoMap {
    pub const EMPTY: PdoMap = PdoMap {
        count: 0,
        entries: [0; MAX_MAP],
    };

    /// A mapping of `entries` (at most [`MAX_MAP`] are kept).
    pub fn of(entries: &[u32]) -> PdoMap {
        let mut m = PdoMap::EMPTY;
        for (slot, e) in m.entries.iter_mut().zip(entries) {
            *slot = *e;
            m.count += 1;
        }
        m
    }

    /// The mapped entries.
    pub fn mapped(&self) -> &[u32] {
        &self.entries[..usize::from(self.count)]
    }

    /// Payload bytes.
    pub fn bytes(&self) -> usize {
        self.mapped()
            .iter()
            .map(|e| usize::from(od::unmap(*e).2 / 8))
            .sum()
    }
}

/// The communication objects' values.
#[derive(Clone, Copy, Debug)]
pub struct CommObjects {
    /// 0x1005: the SYNC this node consumes.
    pub sync_cob_id: u32,
    /// 0x1006 (µs; 0: not used).
    pub cycle_period_us: u32,
    /// 0x1007: synchronous TPDOs later than this after their SYNC are
    /// discarded (µs; 0: no window).
    pub sync_window_us: u32,
    pub producer_hb_ms: u16,
    pub consumer_hb: u32,
    /// 0x1019: SYNC counter overflow (0: SYNC without counter).
    pub sync_overflow: u8,
    pub rpdo_comm: [PdoComm; PDOS],
    pub rpdo_map: [PdoMap; PDOS],
    pub tpdo_comm: [PdoComm; PDOS],
    pub tpdo_map: [PdoMap; PDOS],
}

impl CommObjects {
    /// The CiA 301 predefined connection set with every PDO invalid and
    /// empty, event-driven (type 255), heartbeat off; the device's
    /// profile adds its defaults.
    pub fn new(node: NodeId) -> CommObjects {
        let n = u32::from(node.get());
        let pdo = |base: u16| PdoComm {
            cob_id: (u32::from(base) + n) | od::PDO_COB_INVALID,
            transmission: 0xFF,
            inhibit_100us: 0,
            event_timer_ms: 0,
            sync_start: 0,
        };
        CommObjects {
            sync_cob_id: u32::from(cob::SYNC),
            cycle_period_us: 0,
            sync_window_us: 0,
            producer_hb_ms: 0,
            consumer_hb: 0,
            sync_overflow: 0,
            rpdo_comm: cob::RPDO.map(pdo),
            rpdo_map: [PdoMap::EMPTY; PDOS],
            tpdo_comm: cob::TPDO.map(pdo),
            tpdo_map: [PdoMap::EMPTY; PDOS],
        }
    }

    /// The SYNC identifier this node listens to.
    pub fn sync_id(&self) -> u16 {
        (self.sync_cob_id & 0x7FF) as u16
    }

    /// Reads a communication object (`dict` checked it exists).
    pub fn read(&self, dict: &Dictionary, index: u16, sub: u8) -> Result<SdoBuffer, SdoAbortCode> {
        let u8d = |v: u8| Ok(SdoData::from_slice(&[v]).into());
        let u16d = |v: u16| Ok(SdoData::from_slice(&v.to_le_bytes()).into());
        let u32d = |v: u32| Ok(SdoData::from_slice(&v.to_le_bytes()).into());
        match (index, sub) {
            // The highest sub-index of a record, as the dictionary has it.
            (od::CONSUMER_HEARTBEAT | 0x1400..=0x1403 | 0x1800..=0x1803, 0) => {
                u8d(dict.highest_sub(index))
            }
            (od::COB_ID_SYNC, 0) => u32d(self.sync_cob_id),
            (od::COMM_CYCLE_PERIOD, 0) => u32d(self.cycle_period_us),
            (od::SYNC_WINDOW, 0) => u32d(self.sync_window_us),
            (od::CONSUMER_HEARTBEAT, 1) => u32d(self.consumer_hb),
            (od::PRODUCER_HEARTBEAT, 0) => u16d(self.producer_hb_ms),
            (od::SYNC_OVERFLOW, 0) => u8d(self.sync_overflow),
            (0x1400..=0x1403 | 0x1800..=0x1803, _) => {
                let (rx, i) = pdo_of(index);
                let c = if rx {
                    self.rpdo_comm[i]
                } else {
                    self.tpdo_comm[i]
                };
                match sub {
                    1 => u32d(c.cob_id),
                    2 => u8d(c.transmission),
                    3 if !rx => u16d(c.inhibit_100us),
                    5 if !rx => u16d(c.event_timer_ms),
                    6 if !rx => u8d(c.sync_start),
                    _ => Err(SdoAbortCode::NO_SUBINDEX),
                }
            }
            (0x1600..=0x1603 | 0x1A00..=0x1A03, _) => {
                let (rx, i) = pdo_of(index);
                let m = if rx {
                    self.rpdo_map[i]
                } else {
                    self.tpdo_map[i]
                };
                match sub {
                    0 => u8d(m.count),
                    1..=8 => u32d(m.entries[usize::from(sub - 1)]),
                    _ => Err(SdoAbortCode::NO_SUBINDEX),
                }
            }
            _ => Err(SdoAbortCode::NO_OBJECT),
        }
    }

    /// Writes a communication object (the dictionary checked access and
    /// size); `dict` tells which objects may be mapped.
    pub fn write(
        &mut self,
        node: NodeId,
        dict: &Dictionary,
        index: u16,
        sub: u8,
        d: &SdoBuffer,
    ) -> Result<(), SdoAbortCode> {
        match (index, sub) {
            (od::COB_ID_SYNC, 0) => {
                // A consumer only (bit 30 clear), 11-bit identifiers.
                let v = d.as_u32();
                if v & (COB_BIT30 | COB_EXTENDED) != 0 || v & 0x1FFF_F800 != 0 {
                    return Err(SdoAbortCode::INVALID_VALUE);
                }
                self.sync_cob_id = v;
            }
            (od::COMM_CYCLE_PERIOD, 0) => self.cycle_period_us = d.as_u32(),
            (od::SYNC_WINDOW, 0) => self.sync_window_us = d.as_u32(),
            (od::CONSUMER_HEARTBEAT, 1) => self.consumer_hb = d.as_u32(),
            (od::PRODUCER_HEARTBEAT, 0) => self.producer_hb_ms = d.as_u32() as u16,
            (od::SYNC_OVERFLOW, 0) => {
                // CiA 301: only while no communication cycle period runs.
                let v = d.as_u32() as u8;
                if self.cycle_period_us != 0 {
                    return Err(SdoAbortCode::DEVICE_STATE);
                }
                if v == 1 || v > 240 {
                    return Err(SdoAbortCode::INVALID_VALUE);
                }
                self.sync_overflow = v;
            }
            (0x1400..=0x1403 | 0x1800..=0x1803, _) => self.write_pdo_comm(node, index, sub, d)?,
            (0x1600..=0x1603 | 0x1A00..=0x1A03, _) => self.write_pdo_map(dict, index, sub, d)?,
            _ => return Err(SdoAbortCode::NO_OBJECT),
        }
        Ok(())
    }

    fn write_pdo_comm(
        &mut self,
        node: NodeId,
        index: u16,
        sub: u8,
        d: &SdoBuffer,
    ) -> Result<(), SdoAbortCode> {
        let (rx, i) = pdo_of(index);
        let base = if rx { cob::RPDO[i] } else { cob::TPDO[i] };
        let c = if rx {
            &mut self.rpdo_comm[i]
        } else {
            &mut self.tpdo_comm[i]
        };
        match sub {
            1 => {
                let v = d.as_u32();
                let valid_new = v & od::PDO_COB_INVALID == 0;
                // CiA 301: the COB-ID may only change while invalid (bit 30,
                // RTR, included); this node only takes its predefined
                // 11-bit id.
                let id_ok =
                    v & 0x7FF == u32::from(base) + u32::from(node.get()) && v & COB_EXTENDED == 0;
                if !id_ok || (c.valid() && valid_new && v != c.cob_id) {
                    return Err(SdoAbortCode::INVALID_VALUE);
                }
                c.cob_id = v;
            }
            2 => {
                let t = d.as_u32() as u8;
                // 241..=251 are reserved; an RPDO is synchronous or not.
                if (241..=251).contains(&t) || (rx && (252..=253).contains(&t)) {
                    return Err(SdoAbortCode::INVALID_VALUE);
                }
                c.transmission = t;
            }
            3 => {
                // CiA 301: not while the PDO is valid.
                if c.valid() {
                    return Err(SdoAbortCode::INVALID_VALUE);
                }
                c.inhibit_100us = d.as_u32() as u16;
            }
            5 => c.event_timer_ms = d.as_u32() as u16,
            6 => {
                if c.valid() {
                    return Err(SdoAbortCode::INVALID_VALUE);
                }
                c.sync_start = d.as_u32() as u8;
            }
            _ => return Err(SdoAbortCode::NO_SUBINDEX),
        }
        Ok(())
    }

    fn write_pdo_map(
        &mut self,
        dict: &Dictionary,
        index: u16,
        sub: u8,
        d: &SdoBuffer,
    ) -> Result<(), SdoAbortCode> {
        let (rx, i) = pdo_of(index);
        let (comm, map) = if rx {
            (self.rpdo_comm[i], &mut self.rpdo_map[i])
        } else {
            (self.tpdo_comm[i], &mut self.tpdo_map[i])
        };
        match sub {
            0 => {
                // CiA 301 mapping procedure: the count is written last,
                // while the PDO is invalid; it validates the entries.
                let n = d.as_u32() as u8;
                if comm.valid() {
                    return Err(SdoAbortCode::DEVICE_STATE);
                }
                if usize::from(n) > MAX_MAP {
                    return Err(SdoAbortCode::PDO_TOO_LONG);
                }
                let mut bits = 0u32;
                for e in &map.entries[..usize::from(n)] {
                    let (idx, s, b) = od::unmap(*e);
                    if !dict.mappable(idx, s, b, rx) {
                        return Err(SdoAbortCode::NOT_MAPPABLE);
                    }
                    bits += u32::from(b);
                }
                if bits > 64 {
                    return Err(SdoAbortCode::PDO_TOO_LONG);
                }
                map.count = n;
            }
            1..=8 => {
                if map.count != 0 {
                    return Err(SdoAbortCode::DEVICE_STATE);
                }
                let (idx, s, b) = od::unmap(d.as_u32());
                if !dict.mappable(idx, s, b, rx) {
                    return Err(SdoAbortCode::NOT_MAPPABLE);
                }
                map.entries[usize::from(sub - 1)] = d.as_u32();
            }
            _ => return Err(SdoAbortCode::NO_SUBINDEX),
        }
        Ok(())
    }
}

/// Direction (`true`: receive) and number (0..4) of a PDO parameter index.
pub fn pdo_of(index: u16) -> (bool, usize) {
    (index < 0x1800, usize::from(index & 0x3))
}

// ---- the dictionary of the communication area ---------------------------

use super::dictionary::{Access, DataType, Entry, Object};

const HIGHEST_SUB: &str = "Highest sub-index supported";

/// Every device: identity, error register, SYNC consumption, heartbeat,
/// the strings that name it, and a label the user may set.
pub const COMMON_OBJECTS: &[Object] = {
    use Access::{Const, Ro, Rw};
    use DataType::{Unsigned8 as U8, Unsigned16 as U16, Unsigned32 as U32, VisibleString};
    &[
        Object::var(od::DEVICE_TYPE, "Device type", U32, Const),
        Object::var(od::ERROR_REGISTER, "Error register", U8, Ro),
        Object::var(od::COB_ID_SYNC, "COB-ID SYNC message", U32, Rw),
        Object::var(od::COMM_CYCLE_PERIOD, "Communication cycle period", U32, Rw),
        Object::var(od::SYNC_WINDOW, "Synchronous window length", U32, Rw),
        Object::var(
            od::DEVICE_NAME,
            "Manufacturer device name",
            VisibleString,
            Const,
        ),
        Object::var(
            od::HARDWARE_VERSION,
            "Manufacturer hardware version",
            VisibleString,
            Const,
        ),
        Object::var(
            od::SOFTWARE_VERSION,
            "Manufacturer software version",
            VisibleString,
            Const,
        ),
        Object::var(od::PRODUCER_HEARTBEAT, "Producer heartbeat time", U16, Rw),
        Object::record(
            od::IDENTITY,
            "Identity object",
            &[
                Entry::new(0, HIGHEST_SUB, U8, Const),
                Entry::new(1, "Vendor-ID", U32, Ro),
                Entry::new(2, "Product code", U32, Ro),
                Entry::new(3, "Revision number", U32, Ro),
                Entry::new(4, "Serial number", U32, Ro),
            ],
        ),
        Object::var(
            od::SYNC_OVERFLOW,
            "Synchronous counter overflow value",
            U8,
            Rw,
        ),
        Object::var(od::NODE_LABEL, "Node label", VisibleString, Rw),
    ]
};

const RPDO_COMM: &[Entry] = &[
    Entry::new(0, HIGHEST_SUB, DataType::Unsigned8, Access::Const),
    Entry::new(1, "COB-ID used by RPDO", DataType::Unsigned32, Access::Rw),
    Entry::new(2, "Transmission type", DataType::Unsigned8, Access::Rw),
];

const TPDO_COMM: &[Entry] = &[
    Entry::new(0, HIGHEST_SUB, DataType::Unsigned8, Access::Const),
    Entry::new(1, "COB-ID used by TPDO", DataType::Unsigned32, Access::Rw),
    Entry::new(2, "Transmission type", DataType::Unsigned8, Access::Rw),
    Entry::new(3, "Inhibit time", DataType::Unsigned16, Access::Rw),
    Entry::new(5, "Event timer", DataType::Unsigned16, Access::Rw),
    Entry::new(6, "SYNC start value", DataType::Unsigned8, Access::Rw),
];

/// A mapping parameter whose entries `access` allows to change.
macro_rules! mapping_entries {
    ($access:expr) => {
        &[
            Entry::new(0, "Number of mapped objects", DataType::Unsigned8, $access),
            Entry::new(1, "Mapped object 1", DataType::Unsigned32, $access),
            Entry::new(2, "Mapped object 2", DataType::Unsigned32, $access),
            Entry::new(3, "Mapped object 3", DataType::Unsigned32, $access),
            Entry::new(4, "Mapped object 4", DataType::Unsigned32, $access),
            Entry::new(5, "Mapped object 5", DataType::Unsigned32, $access),
            Entry::new(6, "Mapped object 6", DataType::Unsigned32, $access),
            Entry::new(7, "Mapped object 7", DataType::Unsigned32, $access),
            Entry::new(8, "Mapped object 8", DataType::Unsigned32, $access),
        ]
    };
}

const PDO_MAP: &[Entry] = mapping_entries!(Access::Rw);
const FIXED_PDO_MAP: &[Entry] = mapping_entries!(Access::Const);

/// A drive: heartbeat consumer, four PDOs each way with configurable
/// mappings.
pub const DRIVE_OBJECTS: &[Object] = &[
    Object::array(
        od::CONSUMER_HEARTBEAT,
        "Consumer heartbeat time",
        &[
            Entry::new(0, HIGHEST_SUB, DataType::Unsigned8, Access::Const),
            Entry::new(
                1,
                "Consumer heartbeat time 1",
                DataType::Unsigned32,
                Access::Rw,
            ),
        ],
    ),
    Object::record(0x1400, "RPDO1 communication parameter", RPDO_COMM),
    Object::record(0x1401, "RPDO2 communication parameter", RPDO_COMM),
    Object::record(0x1402, "RPDO3 communication parameter", RPDO_COMM),
    Object::record(0x1403, "RPDO4 communication parameter", RPDO_COMM),
    Object::record(0x1600, "RPDO1 mapping parameter", PDO_MAP),
    Object::record(0x1601, "RPDO2 mapping parameter", PDO_MAP),
    Object::record(0x1602, "RPDO3 mapping parameter", PDO_MAP),
    Object::record(0x1603, "RPDO4 mapping parameter", PDO_MAP),
    Object::record(0x1800, "TPDO1 communication parameter", TPDO_COMM),
    Object::record(0x1801, "TPDO2 communication parameter", TPDO_COMM),
    Object::record(0x1802, "TPDO3 communication parameter", TPDO_COMM),
    Object::record(0x1803, "TPDO4 communication parameter", TPDO_COMM),
    Object::record(0x1A00, "TPDO1 mapping parameter", PDO_MAP),
    Object::record(0x1A01, "TPDO2 mapping parameter", PDO_MAP),
    Object::record(0x1A02, "TPDO3 mapping parameter", PDO_MAP),
    Object::record(0x1A03, "TPDO4 mapping parameter", PDO_MAP),
];

/// A sensor: one TPDO with the device's fixed mapping.
pub const SENSOR_OBJECTS: &[Object] = &[
    Object::record(0x1800, "TPDO1 communication parameter", TPDO_COMM),
    Object::record(0x1A00, "TPDO1 mapping parameter", FIXED_PDO_MAP),
];
