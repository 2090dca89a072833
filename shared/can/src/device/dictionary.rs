//! The description of a device's object dictionary: which objects and
//! sub-indices exist, their data type, access and PDO mapping (CiA 301
//! §7.4, the terms of CiA 306 EDS files). The values live in the device;
//! this says what SDO access to them is allowed, and is what an EDS file
//! lists.

use crate::canopen::sdo::SdoAbortCode;

/// CiA 301 data types (the EDS `DataType` codes).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u16)]
pub enum DataType {
    /// BOOLEAN.
    Boolean = 0x0001,
    /// INTEGER8.
    Integer8 = 0x0002,
    /// INTEGER16.
    Integer16 = 0x0003,
    /// INTEGER32.
    Integer32 = 0x0004,
    /// UNSIGNED8.
    Unsigned8 = 0x0005,
    /// UNSIGNED16.
    Unsigned16 = 0x0006,
    /// UNSIGNED32.
    Unsigned32 = 0x0007,
    /// VISIBLE_STRING.
    VisibleString = 0x0009,
    /// DOMAIN (arbitrary bytes).
    Domain = 0x000F,
}

impl DataType {
    /// Bytes of a fixed-size type; `None` for strings and domains.
    pub const fn size(self) -> Option<u8> {
        match self {
            DataType::Boolean | DataType::Integer8 | DataType::Unsigned8 => Some(1),
            DataType::Integer16 | DataType::Unsigned16 => Some(2),
            DataType::Integer32 | DataType::Unsigned32 => Some(4),
            DataType::VisibleString | DataType::Domain => None,
        }
    }

    /// Signed integer types.
    pub const fn is_signed(self) -> bool {
        matches!(
            self,
            DataType::Integer8 | DataType::Integer16 | DataType::Integer32
        )
    }

    /// The EDS code.
    pub const fn code(self) -> u16 {
        self as u16
    }
}

/// Access to an object by SDO, and the PDO direction it may be mapped in.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Access {
    /// Read only (may change: a process value); TPDO-mappable.
    Ro,
    /// Read only, never changes.
    Const,
    /// Write only.
    Wo,
    /// Read/write; mappable both ways.
    Rw,
    /// Read/write, mappable into RPDOs only (a command value).
    Rww,
    /// Read/write, mappable into TPDOs only.
    Rwr,
}

impl Access {
    /// It may be read (SDO upload).
    pub const fn readable(self) -> bool {
        !matches!(self, Access::Wo)
    }

    /// It may be written (SDO download).
    pub const fn writable(self) -> bool {
        matches!(self, Access::Wo | Access::Rw | Access::Rww | Access::Rwr)
    }

    /// The EDS `AccessType`.
    pub const fn eds(self) -> &'static str {
        match self {
            Access::Ro => "ro",
            Access::Const => "const",
            Access::Wo => "wo",
            Access::Rw => "rw",
            Access::Rww => "rww",
            Access::Rwr => "rwr",
        }
    }

    /// May be mapped into a receive (`rx`) or transmit PDO.
    const fn maps(self, rx: bool) -> bool {
        match self {
            Access::Ro | Access::Const | Access::Rwr => !rx,
            Access::Wo | Access::Rww => rx,
            Access::Rw => true,
        }
    }
}

/// One sub-index (or a whole VAR object, sub-index 0).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Entry {
    /// The sub-index (0 for a VAR).
    pub sub: u8,
    /// Its name, as in the EDS.
    pub name: &'static str,
    /// Its data type.
    pub ty: DataType,
    /// Who may read and write it.
    pub access: Access,
    /// May be mapped into a PDO (in the direction `access` allows).
    pub pdo: bool,
}

impl Entry {
    /// An entry not mappable into PDOs.
    pub const fn new(sub: u8, name: &'static str, ty: DataType, access: Access) -> Entry {
        Entry {
            sub,
            name,
            ty,
            access,
            pdo: false,
        }
    }

    /// The same entry, PDO-mappable.
    pub const fn mappable(self) -> Entry {
        Entry { pdo: true, ..self }
    }

    /// Bits in a PDO mapping entry.
    pub const fn bits(&self) -> Option<u8> {
        match self.ty.size() {
            Some(n) => Some(n * 8),
            None => None,
        }
    }
}

/// CiA 301 object codes (EDS `ObjectType`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum ObjectKind {
    /// A single value (VAR).
    Var = 0x7,
    /// Values of one type, by sub-index (ARRAY).
    Array = 0x8,
    /// Values of several types, by sub-index (RECORD).
    Record = 0x9,
}

/// One object (index).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Object {
    /// The object's index.
    pub index: u16,
    /// Its name, as in the EDS.
    pub name: &'static str,
    /// VAR, ARRAY or RECORD.
    pub kind: ObjectKind,
    var: Option<Entry>,
    subs: &'static [Entry],
}

impl Object {
    /// A VAR: one value at sub-index 0.
    pub const fn var(index: u16, name: &'static str, ty: DataType, access: Access) -> Object {
        Object {
            index,
            name,
            kind: ObjectKind::Var,
            var: Some(Entry::new(0, name, ty, access)),
            subs: &[],
        }
    }

    /// The same VAR, PDO-mappable.
    pub const fn mappable(self) -> Object {
        match self.var {
            Some(e) => Object {
                var: Some(e.mappable()),
                ..self
            },
            None => self,
        }
    }

    /// An ARRAY (sub 0 is the count; the rest share one type).
    pub const fn array(index: u16, name: &'static str, subs: &'static [Entry]) -> Object {
        Object {
            index,
            name,
            kind: ObjectKind::Array,
            var: None,
            subs,
        }
    }

    /// A RECORD (sub 0 is the highest sub-index).
    pub const fn record(index: u16, name: &'static str, subs: &'static [Entry]) -> Object {
        Object {
            index,
            name,
            kind: ObjectKind::Record,
            var: None,
            subs,
        }
    }

    /// Its sub-indices in order (one for a VAR).
    pub fn entries(&self) -> &[Entry] {
        match &self.var {
            Some(e) => std::slice::from_ref(e),
            None => self.subs,
        }
    }

    /// Sub-index `sub`.
    pub fn entry(&self, sub: u8) -> Option<&Entry> {
        self.entries().iter().find(|e| e.sub == sub)
    }
}

/// A device's whole dictionary: a few static tables (the communication
/// profile, the device profile, the manufacturer's objects).
#[derive(Clone, Copy, Debug)]
pub struct Dictionary {
    parts: [&'static [Object]; Dictionary::PARTS],
}

impl Dictionary {
    const PARTS: usize = 4;

    /// The objects of `parts`, in that order (at most four tables).
    pub const fn new(parts: &[&'static [Object]]) -> Dictionary {
        let mut all: [&'static [Object]; Dictionary::PARTS] = [&[]; Dictionary::PARTS];
        let mut i = 0;
        while i < parts.len() && i < Dictionary::PARTS {
            all[i] = parts[i];
            i += 1;
        }
        Dictionary { parts: all }
    }

    /// Every object, in table order.
    pub fn objects(&self) -> impl Iterator<Item = &'static Object> + '_ {
        self.parts.iter().flat_map(|p| p.iter())
    }

    /// The object at `index`.
    pub fn object(&self, index: u16) -> Option<&'static Object> {
        self.objects().find(|o| o.index == index)
    }

    /// The highest sub-index of the object at `index` (0 if none).
    pub fn highest_sub(&self, index: u16) -> u8 {
        self.object(index)
            .and_then(|o| o.entries().iter().map(|e| e.sub).max())
            .unwrap_or(0)
    }

    /// The entry at `index`:`sub`, or the abort an SDO gets for it.
    pub fn entry(&self, index: u16, sub: u8) -> Result<Entry, SdoAbortCode> {
        let o = self.object(index).ok_or(SdoAbortCode::NO_OBJECT)?;
        o.entry(sub).copied().ok_or(SdoAbortCode::NO_SUBINDEX)
    }

    /// The checks of an SDO upload, before the device is asked for the value.
    pub fn check_read(&self, index: u16, sub: u8) -> Result<Entry, SdoAbortCode> {
        let e = self.entry(index, sub)?;
        if !e.access.readable() {
            return Err(SdoAbortCode::WRITE_ONLY);
        }
        Ok(e)
    }

    /// The checks of an SDO download of `len` bytes (if known), before
    /// the device takes them.
    pub fn check_write(
        &self,
        index: u16,
        sub: u8,
        len: Option<usize>,
    ) -> Result<Entry, SdoAbortCode> {
        let e = self.entry(index, sub)?;
        if !e.access.writable() {
            return Err(SdoAbortCode::READ_ONLY);
        }
        if let (Some(n), Some(len)) = (e.ty.size(), len)
            && usize::from(n) != len
        {
            return Err(SdoAbortCode::TYPE_MISMATCH);
        }
        Ok(e)
    }

    /// Whether a PDO mapping entry (index, sub, bits) names an object that
    /// may be mapped in a receive (`rx`) or transmit PDO, with its size.
    pub fn mappable(&self, index: u16, sub: u8, bits: u8, rx: bool) -> bool {
        self.entry(index, sub)
            .is_ok_and(|e| e.pdo && e.access.maps(rx) && e.bits() == Some(bits))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const OBJECTS: &[Object] = &[
        Object::var(0x1000, "Device type", DataType::Unsigned32, Access::Const),
        Object::var(0x6040, "Controlword", DataType::Unsigned16, Access::Rww).mappable(),
        Object::record(
            0x1018,
            "Identity object",
            &[
                Entry::new(
                    0,
                    "Highest sub-index supported",
                    DataType::Unsigned8,
                    Access::Const,
                ),
                Entry::new(1, "Vendor-ID", DataType::Unsigned32, Access::Ro),
            ],
        ),
    ];

    #[test]
    fn lookups_and_access_checks() {
        let d = Dictionary::new(&[OBJECTS]);
        assert_eq!(d.entry(0x2000, 0), Err(SdoAbortCode::NO_OBJECT));
        assert_eq!(d.entry(0x1018, 2), Err(SdoAbortCode::NO_SUBINDEX));
        assert_eq!(d.entry(0x1018, 1).unwrap().name, "Vendor-ID");
        assert_eq!(
            d.check_write(0x1000, 0, Some(4)),
            Err(SdoAbortCode::READ_ONLY)
        );
        assert_eq!(
            d.check_write(0x6040, 0, Some(1)),
            Err(SdoAbortCode::TYPE_MISMATCH)
        );
        assert!(d.check_write(0x6040, 0, Some(2)).is_ok());
        assert!(d.check_write(0x6040, 0, None).is_ok(), "size not indicated");
        assert!(d.mappable(0x6040, 0, 16, true));
        assert!(!d.mappable(0x6040, 0, 16, false), "a command is RPDO only");
        assert!(!d.mappable(0x6040, 0, 8, true), "size must match");
        assert!(!d.mappable(0x1000, 0, 32, false), "not mappable");
        assert_eq!(d.objects().count(), 3);
    }
}
