//! Electronic Data Sheets (CiA 306, EDS 4.0): a device's object
//! dictionary as the INI file CANopen tools read, written from a
//! [`Dictionary`] and the values a powered-on device answers, and read
//! back far enough to check a master's PDO mappings against a device's
//! file ([`Eds::check_mapping`]).

use std::collections::BTreeMap;
use std::fmt::{self, Write as _};
use std::path::{Path, PathBuf};

use crate::canopen::NodeId;
use crate::canopen::sdo::{SdoAbortCode, SdoBuffer};
use crate::device::dictionary::{DataType, Dictionary, Entry, ObjectKind};
use crate::device::node::DeviceInfo;

/// What the file says about the device beyond its objects.
#[derive(Clone, Copy, Debug)]
pub struct EdsHeader<'a> {
    /// The file's own name (`[FileInfo] FileName`).
    pub file_name: &'a str,
    /// The vendor's name.
    pub vendor_name: &'a str,
    /// What the device is.
    pub description: &'a str,
    /// What names the device (0x1000, 0x1018, 0x1008..0x100A).
    pub info: &'a DeviceInfo,
    /// Receive PDOs the device supports.
    pub rx_pdos: u8,
    /// Transmit PDOs the device supports.
    pub tx_pdos: u8,
}

/// The EDS of a device with `dict` whose power-on values `read` gives,
/// at node `node` (COB-IDs that follow the predefined connection set are
/// written relative to `$NODEID`). `no_default` lists entries whose value
/// is the unit's own (a serial number): they get no `DefaultValue`.
pub fn write(
    header: &EdsHeader<'_>,
    dict: &Dictionary,
    node: NodeId,
    read: impl Fn(u16, u8) -> Result<SdoBuffer, SdoAbortCode>,
    no_default: &[(u16, u8)],
) -> String {
    let mut s = String::new();
    let h = header;
    let _ = write!(
        s,
        "[FileInfo]\r\nFileName={}\r\nFileVersion=1\r\nFileRevision=0\r\nEDSVersion=4.0\r\n\
         Description={}\r\nCreatedBy=mbfc drive-sim --eds\r\n\r\n\
         [DeviceInfo]\r\nVendorName={}\r\nVendorNumber={:#010X}\r\nProductName={}\r\n\
         ProductNumber={:#010X}\r\nRevisionNumber={:#010X}\r\nOrderCode=\r\n",
        h.file_name,
        h.description,
        h.vendor_name,
        h.info.identity.vendor_id,
        h.info.name,
        h.info.identity.product_code,
        h.info.identity.revision,
    );
    for rate in [10, 20, 50, 125, 250, 500, 800, 1000] {
        let _ = write!(s, "BaudRate_{rate}=1\r\n");
    }
    let _ = write!(
        s,
        "SimpleBootUpMaster=0\r\nSimpleBootUpSlave=1\r\nGranularity=8\r\n\
         DynamicChannelsSupported=0\r\nGroupMessaging=0\r\nNrOfRXPDO={}\r\nNrOfTXPDO={}\r\n\
         LSS_Supported=0\r\n\r\n[DummyUsage]\r\n",
        h.rx_pdos, h.tx_pdos
    );
    for d in 1..=7 {
        let _ = write!(s, "Dummy{d:04}=0\r\n");
    }
    s.push_str("\r\n[Comments]\r\nLines=0\r\n");
    let mut objects: Vec<_> = dict.objects().collect();
    objects.sort_by_key(|o| o.index);
    for (section, category) in [
        ("MandatoryObjects", Category::Mandatory),
        ("OptionalObjects", Category::Optional),
        ("ManufacturerObjects", Category::Manufacturer),
    ] {
        let listed: Vec<u16> = objects
            .iter()
            .map(|o| o.index)
            .filter(|i| Category::of(*i) == category)
            .collect();
        let _ = write!(
            s,
            "\r\n[{section}]\r\nSupportedObjects={}\r\n",
            listed.len()
        );
        for (k, index) in listed.iter().enumerate() {
            let _ = write!(s, "{}={index:#06X}\r\n", k + 1);
        }
    }
    for o in &objects {
        let _ = write!(s, "\r\n[{:04X}]\r\nParameterName={}\r\n", o.index, o.name);
        if o.kind == ObjectKind::Var {
            let e = &o.entries()[0];
            let value = default_value(o.index, e, node, &read, no_default);
            write_entry_keys(&mut s, e, value.as_deref());
            continue;
        }
        let _ = write!(
            s,
            "ObjectType={:#X}\r\nSubNumber={}\r\n",
            o.kind as u8,
            o.entries().len()
        );
        for e in o.entries() {
            let value = default_value(o.index, e, node, &read, no_default);
            let _ = write!(
                s,
                "\r\n[{:04X}sub{:X}]\r\nParameterName={}\r\n",
                o.index, e.sub, e.name
            );
            write_entry_keys(&mut s, e, value.as_deref());
        }
    }
    s
}

/// The EDS object lists (CiA 306 §4.5).
#[derive(Clone, Copy, PartialEq, Eq)]
enum Category {
    Mandatory,
    Optional,
    Manufacturer,
}

impl Category {
    fn of(index: u16) -> Category {
        match index {
            0x1000 | 0x1001 | 0x1018 => Category::Mandatory,
            0x2000..=0x5FFF => Category::Manufacturer,
            _ => Category::Optional,
        }
    }
}

fn write_entry_keys(s: &mut String, e: &Entry, value: Option<&str>) {
    let _ = write!(
        s,
        "ObjectType=0x7\r\nDataType={:#06X}\r\nAccessType={}\r\n",
        e.ty.code(),
        e.access.eds()
    );
    if let Some(v) = value {
        let _ = write!(s, "DefaultValue={v}\r\n");
    }
    let _ = write!(s, "PDOMapping={}\r\n", u8::from(e.pdo));
}

/// An entry's power-on value as EDS writes it.
fn default_value(
    index: u16,
    e: &Entry,
    node: NodeId,
    read: &impl Fn(u16, u8) -> Result<SdoBuffer, SdoAbortCode>,
    no_default: &[(u16, u8)],
) -> Option<String> {
    if no_default.contains(&(index, e.sub)) {
        return None;
    }
    let v = read(index, e.sub).ok()?;
    Some(match e.ty {
        DataType::VisibleString => String::from_utf8_lossy(v.as_slice()).into_owned(),
        DataType::Domain => v.as_slice().iter().map(|b| format!("{b:02X}")).collect(),
        t if t.is_signed() => v.as_i32().to_string(),
        _ => {
            let u = v.as_u32();
            match cob_id_relative(index, e.sub, u, node) {
                Some(base) => format!("$NODEID+{base:#X}"),
                None => format!("{u:#X}"),
            }
        }
    })
}

/// A COB-ID of the predefined connection set: its value less the node id.
fn cob_id_relative(index: u16, sub: u8, value: u32, node: NodeId) -> Option<u32> {
    let cob = matches!(index, 0x1400..=0x15FF | 0x1800..=0x19FF) && sub == 1;
    let n = u32::from(node.get());
    (cob && value & 0x7F == n).then(|| value - n)
}

/// One entry of an EDS file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct EdsEntry {
    /// Its `ParameterName`.
    pub name: String,
    /// Its `DataType` code (CiA 301).
    pub data_type: u16,
    /// Its `AccessType` (`ro`, `wo`, `rw`, `rww`, `rwr`, `const`).
    pub access: String,
    /// `PDOMapping=1`: it may be mapped into a PDO.
    pub pdo_mapping: bool,
    /// Its `DefaultValue`, as written.
    pub default: Option<String>,
}

impl EdsEntry {
    /// Bits of its data type (fixed-size types only).
    pub fn bits(&self) -> Option<u8> {
        match self.data_type {
            0x0001 | 0x0002 | 0x0005 => Some(8),
            0x0003 | 0x0006 => Some(16),
            0x0010 | 0x0016 => Some(24),
            0x0004 | 0x0007 | 0x0008 => Some(32),
            0x0015 | 0x001B | 0x0011 => Some(64),
            _ => None,
        }
    }

    /// May be mapped into a receive (`rx`) or transmit PDO.
    fn maps(&self, rx: bool) -> bool {
        match self.access.as_str() {
            "ro" | "const" | "rwr" => !rx,
            "wo" | "rww" => rx,
            "rw" => true,
            _ => false,
        }
    }
}

/// An EDS file read back.
#[derive(Clone, Debug, Default)]
pub struct Eds {
    /// The file.
    pub path: PathBuf,
    /// Every entry, by (index, sub); a VAR is sub 0.
    pub entries: BTreeMap<(u16, u8), EdsEntry>,
}

/// An EDS that cannot be read, or a mapping it does not allow.
#[derive(Debug)]
pub enum EdsError {
    /// The file cannot be read.
    Io {
        /// The file.
        path: PathBuf,
        /// The system's error.
        error: std::io::Error,
    },
    /// A line that is not EDS syntax.
    Syntax {
        /// The file.
        path: PathBuf,
        /// The line, from 1.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// A PDO mapping entry the file does not allow.
    Mapping {
        /// The file.
        path: PathBuf,
        /// The object's index.
        index: u16,
        /// The object's sub-index.
        sub: u8,
        /// What is wrong.
        reason: String,
    },
}

impl fmt::Display for EdsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            EdsError::Io { path, error } => write!(f, "EDS {}: {error}", path.display()),
            EdsError::Syntax { path, line, reason } => {
                write!(f, "EDS {} line {line}: {reason}", path.display())
            }
            EdsError::Mapping {
                path,
                index,
                sub,
                reason,
            } => write!(
                f,
                "EDS {}: object {index:#06x}:{sub:02x}: {reason}",
                path.display()
            ),
        }
    }
}

impl std::error::Error for EdsError {}

impl Eds {
    /// Reads and parses the file at `path`.
    pub fn load(path: &Path) -> Result<Eds, EdsError> {
        let text = std::fs::read_to_string(path).map_err(|error| EdsError::Io {
            path: path.to_path_buf(),
            error,
        })?;
        Eds::parse(path, &text)
    }

    /// Parses EDS text (`path` names it in errors).
    pub fn parse(path: &Path, text: &str) -> Result<Eds, EdsError> {
        let syntax = |line: usize, reason: &str| EdsError::Syntax {
            path: path.to_path_buf(),
            line,
            reason: reason.to_string(),
        };
        let mut sections: BTreeMap<String, BTreeMap<String, String>> = BTreeMap::new();
        let mut current: Option<String> = None;
        for (k, raw) in text.lines().enumerate() {
            let line = raw.split(';').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            if let Some(name) = line.strip_prefix('[') {
                let name = name
                    .strip_suffix(']')
                    .ok_or_else(|| syntax(k + 1, "a section header ends with ]"))?;
                current = Some(name.trim().to_ascii_lowercase());
                sections
                    .entry(current.clone().unwrap_or_default())
                    .or_default();
                continue;
            }
            let (key, value) = line
                .split_once('=')
                .ok_or_else(|| syntax(k + 1, "expected key=value"))?;
            let section = current
                .as_ref()
                .ok_or_else(|| syntax(k + 1, "a key before the first section"))?;
            sections
                .entry(section.clone())
                .or_default()
                .insert(key.trim().to_ascii_lowercase(), value.trim().to_string());
        }
        let mut eds = Eds {
            path: path.to_path_buf(),
            entries: BTreeMap::new(),
        };
        for (name, keys) in &sections {
            let Some((index, sub)) = object_section(name) else {
                continue;
            };
            // A record's or array's own section has no data type.
            let Some(data_type) = keys.get("datatype") else {
                continue;
            };
            let entry = EdsEntry {
                name: keys.get("parametername").cloned().unwrap_or_default(),
                data_type: parse_int(data_type).ok_or_else(|| EdsError::Syntax {
                    path: path.to_path_buf(),
                    line: 0,
                    reason: format!("[{name}]: DataType {data_type:?} is no number"),
                })? as u16,
                access: keys
                    .get("accesstype")
                    .map(|a| a.to_ascii_lowercase())
                    .unwrap_or_default(),
                pdo_mapping: keys
                    .get("pdomapping")
                    .and_then(|v| parse_int(v))
                    .is_some_and(|v| v != 0),
                default: keys.get("defaultvalue").cloned(),
            };
            eds.entries.insert((index, sub), entry);
        }
        Ok(eds)
    }

    /// Checks a PDO mapping entry (index << 16 | sub << 8 | bits) for a
    /// receive (`rx`) or transmit PDO against the file.
    pub fn check_mapping(&self, mapping: u32, rx: bool) -> Result<(), EdsError> {
        let (index, sub, bits) = crate::od::unmap(mapping);
        let err = |reason: String| EdsError::Mapping {
            path: self.path.clone(),
            index,
            sub,
            reason,
        };
        let e = self
            .entries
            .get(&(index, sub))
            .ok_or_else(|| err("not in the file".to_string()))?;
        let pdo = if rx { "an RPDO" } else { "a TPDO" };
        if !e.pdo_mapping {
            return Err(err(format!(
                "{} is not PDO-mappable (PDOMapping=0)",
                e.name
            )));
        }
        if !e.maps(rx) {
            return Err(err(format!(
                "{} (AccessType={}) cannot be mapped into {pdo}",
                e.name, e.access
            )));
        }
        if e.bits() != Some(bits) {
            return Err(err(format!(
                "{} is {} bits (DataType {:#06x}), the mapping says {bits}",
                e.name,
                e.bits()
                    .map_or("not a fixed number of".to_string(), |b| b.to_string()),
                e.data_type
            )));
        }
        Ok(())
    }
}

/// `1018` → (0x1018, 0), `1018sub2` → (0x1018, 2).
fn object_section(name: &str) -> Option<(u16, u8)> {
    let (index, sub) = match name.split_once("sub") {
        Some((i, s)) => (i, u8::from_str_radix(s, 16).ok()?),
        None => (name, 0),
    };
    if index.len() != 4 {
        return None;
    }
    Some((u16::from_str_radix(index, 16).ok()?, sub))
}

fn parse_int(v: &str) -> Option<u32> {
    let v = v.trim();
    match v.strip_prefix("0x").or_else(|| v.strip_prefix("0X")) {
        Some(h) => u32::from_str_radix(h, 16).ok(),
        None => v.parse().ok(),
    }
}
