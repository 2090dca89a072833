//! SDO (CiA 301 §7.2.4): expedited and segmented transfers, request and
//! response codecs for both sides, a non-blocking client ([`SdoClient`])
//! and a server ([`SdoServer`]) for the virtual devices.
//!
//! Expedited transfers (≤ 4 bytes, one frame each way) are the fast path:
//! every value the CiA 402 start-up writes or checks fits, and the client
//! needs no buffer for them. Longer objects (strings such as the device
//! name 0x1008, domains) go segmented, 7 bytes per frame with a toggle
//! bit, through a fixed [`SdoBuffer`] of [`SDO_BUFFER`] bytes. Block
//! transfers are not supported (answered with abort 0x05040001).

use std::fmt;

use super::{CobKind, NodeId, classify, cob};
use crate::frame::CanFrame;

mod client;
mod server;

pub use client::SdoClient;
pub use server::{ObjectAccess, SdoServer, ServedTransfer};

/// A typed value for an expedited download.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SdoValue {
    /// An unsigned 8-bit value.
    U8(u8),
    /// A signed 8-bit value.
    I8(i8),
    /// An unsigned 16-bit value.
    U16(u16),
    /// A signed 16-bit value.
    I16(i16),
    /// An unsigned 32-bit value.
    U32(u32),
    /// A signed 32-bit value.
    I32(i32),
}

impl SdoValue {
    /// The raw little-endian bytes.
    pub fn data(&self) -> SdoData {
        match *self {
            SdoValue::U8(v) => SdoData::from_slice(&[v]),
            SdoValue::I8(v) => SdoData::from_slice(&v.to_le_bytes()),
            SdoValue::U16(v) => SdoData::from_slice(&v.to_le_bytes()),
            SdoValue::I16(v) => SdoData::from_slice(&v.to_le_bytes()),
            SdoValue::U32(v) => SdoData::from_slice(&v.to_le_bytes()),
            SdoValue::I32(v) => SdoData::from_slice(&v.to_le_bytes()),
        }
    }
}

/// 1 to 4 bytes of expedited data (little-endian, as on the wire).
#[derive(Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct SdoData {
    bytes: [u8; 4],
    len: u8,
}

impl SdoData {
    /// Takes the first `min(4, len)` bytes of `b`.
    pub fn from_slice(b: &[u8]) -> SdoData {
        let n = b.len().min(4);
        let mut bytes = [0u8; 4];
        bytes[..n].copy_from_slice(&b[..n]);
        SdoData {
            bytes,
            len: n as u8,
        }
    }

    /// The bytes.
    pub fn as_slice(&self) -> &[u8] {
        &self.bytes[..usize::from(self.len)]
    }

    /// Number of bytes.
    pub fn len(&self) -> u8 {
        self.len
    }

    /// True for zero bytes.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Zero-extended unsigned value.
    pub fn as_u32(&self) -> u32 {
        u32::from_le_bytes(self.bytes)
    }

    /// Sign-extended signed value (by length).
    pub fn as_i32(&self) -> i32 {
        match self.len {
            1 => i32::from(self.bytes[0] as i8),
            2 => i32::from(i16::from_le_bytes([self.bytes[0], self.bytes[1]])),
            3 => {
                (u32::from_le_bytes([self.bytes[0], self.bytes[1], self.bytes[2], 0]) << 8) as i32
                    >> 8
            }
            _ => i32::from_le_bytes(self.bytes),
        }
    }
}

impl fmt::Debug for SdoData {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "SdoData({:02X?})", self.as_slice())
    }
}

/// Bytes an [`SdoBuffer`] holds: the longest object a segmented transfer
/// carries here.
pub const SDO_BUFFER: usize = 256;

/// The value of a whole object, up to [`SDO_BUFFER`] bytes (little-endian
/// for numbers, as on the wire). Fixed size: no allocation.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct SdoBuffer {
    bytes: [u8; SDO_BUFFER],
    len: u16,
}

impl Default for SdoBuffer {
    fn default() -> Self {
        SdoBuffer::new()
    }
}

impl SdoBuffer {
    /// Empty.
    pub const fn new() -> SdoBuffer {
        SdoBuffer {
            bytes: [0; SDO_BUFFER],
            len: 0,
        }
    }

    /// A copy of `b`; `None` if it is longer than [`SDO_BUFFER`].
    pub fn from_slice(b: &[u8]) -> Option<SdoBuffer> {
        let mut s = SdoBuffer::new();
        s.push(b).then_some(s)
    }

    /// Appends `b`; `false` (and nothing appended) if it does not fit.
    pub fn push(&mut self, b: &[u8]) -> bool {
        let at = usize::from(self.len);
        if at + b.len() > SDO_BUFFER {
            return false;
        }
        self.bytes[at..at + b.len()].copy_from_slice(b);
        self.len += b.len() as u16;
        true
    }

    /// Empties it.
    pub fn clear(&mut self) {
        self.len = 0;
    }

    /// The bytes.
    pub fn as_slice(&self) -> &[u8] {
        &self.bytes[..usize::from(self.len)]
    }

    /// Number of bytes.
    pub fn len(&self) -> usize {
        usize::from(self.len)
    }

    /// True for zero bytes.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The first (up to) four bytes, as an expedited transfer carries them.
    pub fn head(&self) -> SdoData {
        SdoData::from_slice(self.as_slice())
    }

    /// Zero-extended unsigned value of the first four bytes.
    pub fn as_u32(&self) -> u32 {
        self.head().as_u32()
    }

    /// Sign-extended signed value (by length, up to four bytes).
    pub fn as_i32(&self) -> i32 {
        self.head().as_i32()
    }
}

impl From<SdoData> for SdoBuffer {
    fn from(d: SdoData) -> SdoBuffer {
        let mut s = SdoBuffer::new();
        s.push(d.as_slice());
        s
    }
}

impl fmt::Debug for SdoBuffer {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "SdoBuffer({:02X?})", self.as_slice())
    }
}

/// An SDO abort code (CiA 301 §7.2.4.3.17).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct SdoAbortCode(pub u32);

impl SdoAbortCode {
    /// Toggle bit not alternated.
    pub const TOGGLE_BIT: SdoAbortCode = SdoAbortCode(0x0503_0000);
    /// SDO protocol timed out.
    pub const TIMEOUT: SdoAbortCode = SdoAbortCode(0x0504_0000);
    /// Client/server command specifier not valid or unknown.
    pub const BAD_COMMAND: SdoAbortCode = SdoAbortCode(0x0504_0001);
    /// Unsupported access to an object.
    pub const UNSUPPORTED_ACCESS: SdoAbortCode = SdoAbortCode(0x0601_0000);
    /// Attempt to read a write-only object.
    pub const WRITE_ONLY: SdoAbortCode = SdoAbortCode(0x0601_0001);
    /// Attempt to write a read-only object.
    pub const READ_ONLY: SdoAbortCode = SdoAbortCode(0x0601_0002);
    /// Object does not exist in the object dictionary.
    pub const NO_OBJECT: SdoAbortCode = SdoAbortCode(0x0602_0000);
    /// Object cannot be mapped to the PDO.
    pub const NOT_MAPPABLE: SdoAbortCode = SdoAbortCode(0x0604_0041);
    /// The objects to be mapped would exceed the PDO length.
    pub const PDO_TOO_LONG: SdoAbortCode = SdoAbortCode(0x0604_0042);
    /// Out of memory.
    pub const OUT_OF_MEMORY: SdoAbortCode = SdoAbortCode(0x0504_0005);
    /// Data type does not match: length of service parameter does not match.
    pub const TYPE_MISMATCH: SdoAbortCode = SdoAbortCode(0x0607_0010);
    /// Data type does not match: length of service parameter too high.
    pub const TOO_LONG: SdoAbortCode = SdoAbortCode(0x0607_0012);
    /// Data type does not match: length of service parameter too low.
    pub const TOO_SHORT: SdoAbortCode = SdoAbortCode(0x0607_0013);
    /// Sub-index does not exist.
    pub const NO_SUBINDEX: SdoAbortCode = SdoAbortCode(0x0609_0011);
    /// Invalid value for parameter (download only).
    pub const INVALID_VALUE: SdoAbortCode = SdoAbortCode(0x0609_0030);
    /// Value of parameter written too high.
    pub const VALUE_TOO_HIGH: SdoAbortCode = SdoAbortCode(0x0609_0031);
    /// Value of parameter written too low.
    pub const VALUE_TOO_LOW: SdoAbortCode = SdoAbortCode(0x0609_0032);
    /// General error.
    pub const GENERAL: SdoAbortCode = SdoAbortCode(0x0800_0000);
    /// Data cannot be transferred or stored because of the present device state.
    pub const DEVICE_STATE: SdoAbortCode = SdoAbortCode(0x0800_0022);

    /// The standard's text for the code.
    pub fn description(&self) -> &'static str {
        match self.0 {
            0x0503_0000 => "toggle bit not alternated",
            0x0504_0000 => "SDO protocol timed out",
            0x0504_0001 => "client/server command specifier not valid or unknown",
            0x0504_0002 => "invalid block size",
            0x0504_0003 => "invalid sequence number",
            0x0504_0004 => "CRC error",
            0x0504_0005 => "out of memory",
            0x0601_0000 => "unsupported access to an object",
            0x0601_0001 => "attempt to read a write only object",
            0x0601_0002 => "attempt to write a read only object",
            0x0602_0000 => "object does not exist in the object dictionary",
            0x0604_0041 => "object cannot be mapped to the PDO",
            0x0604_0042 => {
                "the number and length of the objects to be mapped would exceed PDO length"
            }
            0x0604_0043 => "general parameter incompatibility",
            0x0604_0047 => "general internal incompatibility in the device",
            0x0606_0000 => "access failed due to a hardware error",
            0x0607_0010 => "data type does not match, length of service parameter does not match",
            0x0607_0012 => "data type does not match, length of service parameter too high",
            0x0607_0013 => "data type does not match, length of service parameter too low",
            0x0609_0011 => "sub-index does not exist",
            0x0609_0030 => "invalid value for parameter",
            0x0609_0031 => "value of parameter written too high",
            0x0609_0032 => "value of parameter written too low",
            0x0609_0036 => "maximum value is less than minimum value",
            0x060A_0023 => "resource not available: SDO connection",
            0x0800_0000 => "general error",
            0x0800_0020 => "data cannot be transferred or stored to the application",
            0x0800_0021 => {
                "data cannot be transferred or stored to the application because of local control"
            }
            0x0800_0022 => {
                "data cannot be transferred or stored to the application because of the present device state"
            }
            0x0800_0023 => {
                "object dictionary dynamic generation fails or no object dictionary is present"
            }
            0x0800_0024 => "no data available",
            _ => "unknown abort code",
        }
    }
}

impl fmt::Display for SdoAbortCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:#010x} ({})", self.0, self.description())
    }
}

/// SDO failures, naming node and object.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SdoError {
    /// A transfer is already pending on this client.
    Busy {
        /// The node.
        node: NodeId,
    },
    /// No response before the deadline.
    Timeout {
        /// The node.
        node: NodeId,
        /// The object's index.
        index: u16,
        /// The object's sub-index.
        sub: u8,
    },
    /// The server aborted the transfer.
    Aborted {
        /// The node.
        node: NodeId,
        /// The object's index.
        index: u16,
        /// The object's sub-index.
        sub: u8,
        /// The server's abort code.
        code: SdoAbortCode,
    },
    /// The object is longer than the client's buffer ([`SDO_BUFFER`]).
    TooLong {
        /// The node.
        node: NodeId,
        /// The object's index.
        index: u16,
        /// The object's sub-index.
        sub: u8,
        /// The object's size, bytes.
        size: usize,
    },
    /// The server answered something this client does not speak.
    Protocol {
        /// The node.
        node: NodeId,
        /// The object's index.
        index: u16,
        /// The object's sub-index.
        sub: u8,
        /// What was not understood.
        reason: &'static str,
    },
}

impl fmt::Display for SdoError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            SdoError::Busy { node } => write!(f, "{node}: SDO transfer already in progress"),
            SdoError::Timeout { node, index, sub } => {
                write!(f, "{node}: SDO {index:#06x}:{sub:02x} timed out")
            }
            SdoError::Aborted {
                node,
                index,
                sub,
                code,
            } => write!(f, "{node}: SDO {index:#06x}:{sub:02x} aborted: {code}"),
            SdoError::TooLong {
                node,
                index,
                sub,
                size,
            } => write!(
                f,
                "{node}: SDO {index:#06x}:{sub:02x}: {size} bytes, more than the {SDO_BUFFER} \
                 a transfer holds"
            ),
            SdoError::Protocol {
                node,
                index,
                sub,
                reason,
            } => write!(f, "{node}: SDO {index:#06x}:{sub:02x}: {reason}"),
        }
    }
}

impl std::error::Error for SdoError {}

fn mux(index: u16, sub: u8) -> [u8; 3] {
    let i = index.to_le_bytes();
    [i[0], i[1], sub]
}

fn sdo_frame(id: u16, cs: u8, index: u16, sub: u8, payload: [u8; 4]) -> CanFrame {
    let m = mux(index, sub);
    CanFrame::from_array(
        id,
        8,
        [
            cs, m[0], m[1], m[2], payload[0], payload[1], payload[2], payload[3],
        ],
    )
}

fn padded(d: SdoData) -> [u8; 4] {
    let mut p = [0u8; 4];
    p[..usize::from(d.len())].copy_from_slice(d.as_slice());
    p
}

/// Expedited download request (client → `node`, COB-ID 0x600 + node):
/// `0x2F`/`0x2B`/`0x27`/`0x23` for 1/2/3/4 bytes.
pub fn download_request(node: NodeId, index: u16, sub: u8, data: SdoData) -> CanFrame {
    let n = 4 - data.len().clamp(1, 4);
    sdo_frame(cob::sdo_rx(node), 0x23 | (n << 2), index, sub, padded(data))
}

/// Expedited upload request (`0x40`).
pub fn upload_request(node: NodeId, index: u16, sub: u8) -> CanFrame {
    sdo_frame(cob::sdo_rx(node), 0x40, index, sub, [0; 4])
}

/// Abort sent by the client (on COB-ID 0x600 + node).
pub fn client_abort(node: NodeId, index: u16, sub: u8, code: SdoAbortCode) -> CanFrame {
    sdo_frame(cob::sdo_rx(node), 0x80, index, sub, code.0.to_le_bytes())
}

/// Download confirmation by the server (`0x60`, COB-ID 0x580 + node).
pub fn download_response(node: NodeId, index: u16, sub: u8) -> CanFrame {
    sdo_frame(cob::sdo_tx(node), 0x60, index, sub, [0; 4])
}

/// Expedited upload response: `0x4F`/`0x4B`/`0x47`/`0x43` for 1/2/3/4 bytes.
pub fn upload_response(node: NodeId, index: u16, sub: u8, data: SdoData) -> CanFrame {
    let n = 4 - data.len().clamp(1, 4);
    sdo_frame(cob::sdo_tx(node), 0x43 | (n << 2), index, sub, padded(data))
}

/// Abort sent by the server.
pub fn server_abort(node: NodeId, index: u16, sub: u8, code: SdoAbortCode) -> CanFrame {
    sdo_frame(cob::sdo_tx(node), 0x80, index, sub, code.0.to_le_bytes())
}

/// Initiates a segmented download of `size` bytes (`0x21`).
pub fn segmented_download_request(node: NodeId, index: u16, sub: u8, size: u32) -> CanFrame {
    sdo_frame(cob::sdo_rx(node), 0x21, index, sub, size.to_le_bytes())
}

/// The command byte of a segment: toggle, bytes without data, last.
fn segment_cs(base: u8, toggle: bool, len: usize, last: bool) -> u8 {
    base | (u8::from(toggle) << 4) | (((7 - len.min(7)) as u8) << 1) | u8::from(last)
}

fn segment_frame(id: u16, cs: u8, data: &[u8]) -> CanFrame {
    let mut d = [0u8; 8];
    d[0] = cs;
    let n = data.len().min(7);
    d[1..1 + n].copy_from_slice(&data[..n]);
    CanFrame::from_array(id, 8, d)
}

/// A download segment (client → server): up to 7 bytes.
pub fn download_segment(node: NodeId, toggle: bool, data: &[u8], last: bool) -> CanFrame {
    let cs = segment_cs(0x00, toggle, data.len(), last);
    segment_frame(cob::sdo_rx(node), cs, data)
}

/// The server confirms a download segment (`0x20` | toggle).
pub fn download_segment_response(node: NodeId, toggle: bool) -> CanFrame {
    segment_frame(cob::sdo_tx(node), 0x20 | (u8::from(toggle) << 4), &[])
}

/// The server starts a segmented upload of `size` bytes (`0x41`).
pub fn segmented_upload_response(node: NodeId, index: u16, sub: u8, size: u32) -> CanFrame {
    sdo_frame(cob::sdo_tx(node), 0x41, index, sub, size.to_le_bytes())
}

/// The client asks for the next upload segment (`0x60` | toggle).
pub fn upload_segment_request(node: NodeId, toggle: bool) -> CanFrame {
    segment_frame(cob::sdo_rx(node), 0x60 | (u8::from(toggle) << 4), &[])
}

/// An upload segment (server → client): up to 7 bytes.
pub fn upload_segment_response(node: NodeId, toggle: bool, data: &[u8], last: bool) -> CanFrame {
    let cs = segment_cs(0x00, toggle, data.len(), last);
    segment_frame(cob::sdo_tx(node), cs, data)
}

/// Up to 7 bytes of a segment.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Segment {
    /// The toggle bit.
    pub toggle: bool,
    /// The last segment of the transfer.
    pub last: bool,
    data: [u8; 7],
    len: u8,
}

impl Segment {
    /// The data bytes.
    pub fn data(&self) -> &[u8] {
        &self.data[..usize::from(self.len)]
    }

    fn decode(d: &[u8; 8]) -> Segment {
        let cs = d[0];
        let len = 7 - ((cs >> 1) & 0x07);
        let mut data = [0u8; 7];
        data.copy_from_slice(&d[1..8]);
        Segment {
            toggle: cs & 0x10 != 0,
            last: cs & 0x01 != 0,
            data,
            len,
        }
    }
}

/// A request as seen by a server.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SdoRequest {
    /// Expedited download (write) of `data`.
    Download {
        /// The object's index.
        index: u16,
        /// The object's sub-index.
        sub: u8,
        /// The value (up to four bytes).
        data: SdoData,
    },
    /// A segmented download starts (`size` if indicated).
    SegmentedDownload {
        /// The object's index.
        index: u16,
        /// The object's sub-index.
        sub: u8,
        /// The total size in bytes, if indicated.
        size: Option<u32>,
    },
    /// The next segment of a segmented download.
    DownloadSegment(Segment),
    /// Upload (read).
    Upload {
        /// The object's index.
        index: u16,
        /// The object's sub-index.
        sub: u8,
    },
    /// The next segment of a segmented upload, please.
    UploadSegment {
        /// The toggle bit.
        toggle: bool,
    },
    /// The client aborted.
    Abort {
        /// The object's index.
        index: u16,
        /// The object's sub-index.
        sub: u8,
        /// The client's abort code.
        code: SdoAbortCode,
    },
    /// Block transfers and unknown command specifiers.
    Unsupported {
        /// The object's index.
        index: u16,
        /// The object's sub-index.
        sub: u8,
        /// The command specifier byte.
        command: u8,
    },
}

/// Decodes a request frame (COB-ID 0x600 + node) for the addressed node.
pub fn decode_request(frame: &CanFrame) -> Option<(NodeId, SdoRequest)> {
    let CobKind::SdoRx(node) = classify(frame.std_id()?) else {
        return None;
    };
    if frame.len() != 8 {
        return None;
    }
    let d = frame.data_array();
    let index = u16::from_le_bytes([d[1], d[2]]);
    let sub = d[3];
    let cs = d[0];
    let req = match cs >> 5 {
        0 => SdoRequest::DownloadSegment(Segment::decode(&d)),
        1 if cs & 0x02 != 0 => SdoRequest::Download {
            index,
            sub,
            data: expedited_data(cs, &d),
        },
        1 => SdoRequest::SegmentedDownload {
            index,
            sub,
            size: (cs & 0x01 != 0).then(|| u32::from_le_bytes([d[4], d[5], d[6], d[7]])),
        },
        2 => SdoRequest::Upload { index, sub },
        3 => SdoRequest::UploadSegment {
            toggle: cs & 0x10 != 0,
        },
        4 => SdoRequest::Abort {
            index,
            sub,
            code: SdoAbortCode(u32::from_le_bytes([d[4], d[5], d[6], d[7]])),
        },
        _ => SdoRequest::Unsupported {
            index,
            sub,
            command: cs,
        },
    };
    Some((node, req))
}

/// The data of an expedited initiate frame (`n` bytes without data if
/// the size is indicated, else four).
fn expedited_data(cs: u8, d: &[u8; 8]) -> SdoData {
    let len = if cs & 0x01 != 0 {
        4 - ((cs >> 2) & 0x03)
    } else {
        4
    };
    SdoData::from_slice(&d[4..4 + usize::from(len)])
}

/// A reply as seen by a client.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SdoReply {
    /// Download confirmed (expedited, or the start of a segmented one).
    DownloadAck {
        /// The object's index.
        index: u16,
        /// The object's sub-index.
        sub: u8,
    },
    /// A download segment confirmed.
    DownloadSegmentAck {
        /// The toggle bit.
        toggle: bool,
    },
    /// Expedited upload data.
    Upload {
        /// The object's index.
        index: u16,
        /// The object's sub-index.
        sub: u8,
        /// The value (up to four bytes).
        data: SdoData,
    },
    /// The server starts a segmented upload (`size` if indicated).
    SegmentedUpload {
        /// The object's index.
        index: u16,
        /// The object's sub-index.
        sub: u8,
        /// The total size in bytes, if indicated.
        size: Option<u32>,
    },
    /// The next segment of a segmented upload.
    UploadSegment(Segment),
    /// The server aborted.
    Abort {
        /// The object's index.
        index: u16,
        /// The object's sub-index.
        sub: u8,
        /// The server's abort code.
        code: SdoAbortCode,
    },
    /// Block transfers and unknown server command specifiers.
    Unsupported {
        /// The object's index.
        index: u16,
        /// The object's sub-index.
        sub: u8,
        /// The command specifier byte.
        command: u8,
    },
}

/// Decodes a reply frame (COB-ID 0x580 + node).
pub fn decode_reply(frame: &CanFrame) -> Option<(NodeId, SdoReply)> {
    let CobKind::SdoTx(node) = classify(frame.std_id()?) else {
        return None;
    };
    if frame.len() != 8 {
        return None;
    }
    let d = frame.data_array();
    let index = u16::from_le_bytes([d[1], d[2]]);
    let sub = d[3];
    let cs = d[0];
    let reply = match cs >> 5 {
        0 => SdoReply::UploadSegment(Segment::decode(&d)),
        1 => SdoReply::DownloadSegmentAck {
            toggle: cs & 0x10 != 0,
        },
        3 => SdoReply::DownloadAck { index, sub },
        2 if cs & 0x02 != 0 => SdoReply::Upload {
            index,
            sub,
            data: expedited_data(cs, &d),
        },
        2 => SdoReply::SegmentedUpload {
            index,
            sub,
            size: (cs & 0x01 != 0).then(|| u32::from_le_bytes([d[4], d[5], d[6], d[7]])),
        },
        4 => SdoReply::Abort {
            index,
            sub,
            code: SdoAbortCode(u32::from_le_bytes([d[4], d[5], d[6], d[7]])),
        },
        _ => SdoReply::Unsupported {
            index,
            sub,
            command: cs,
        },
    };
    Some((node, reply))
}

/// A completed transfer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SdoResponse {
    /// A download (write) completed.
    Downloaded {
        /// The object's index.
        index: u16,
        /// The object's sub-index.
        sub: u8,
    },
    /// `data` is the first (up to) four bytes; a segmented upload's whole
    /// value is [`SdoClient::uploaded`].
    Uploaded {
        /// The object's index.
        index: u16,
        /// The object's sub-index.
        sub: u8,
        /// The first (up to) four bytes.
        data: SdoData,
    },
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::time::MonoTime;
    use std::time::Duration;

    fn n1() -> NodeId {
        NodeId::new(1).unwrap()
    }

    #[test]
    fn data_sign_extension() {
        assert_eq!(SdoData::from_slice(&[0xF6]).as_i32(), -10);
        assert_eq!(SdoData::from_slice(&[0x85, 0xFF]).as_i32(), -123);
        assert_eq!(SdoData::from_slice(&[0xFF, 0xFF, 0xFF]).as_i32(), -1);
        assert_eq!(SdoData::from_slice(&[0xFF, 0xFF, 0x7F]).as_i32(), 0x7F_FFFF);
        assert_eq!(SdoData::from_slice(&[1, 2, 3, 4, 5]).len(), 4);
        assert_eq!(SdoData::from_slice(&[0x85, 0xFF]).as_u32(), 0xFF85);
    }

    #[test]
    fn client_timeout_and_busy() {
        let mut c = SdoClient::new(n1(), Duration::from_millis(10));
        let t0 = MonoTime::from_millis(100);
        c.upload(0x6041, 0, t0).unwrap();
        assert_eq!(
            c.download(0x6040, 0, SdoValue::U16(6), t0),
            Err(SdoError::Busy { node: n1() })
        );
        assert!(c.poll(t0.add_millis(9)).is_none());
        let (e, abort) = c.poll(t0.add_millis(10)).unwrap();
        assert_eq!(
            e,
            SdoError::Timeout {
                node: n1(),
                index: 0x6041,
                sub: 0
            }
        );
        assert_eq!(abort.id(), 0x601);
        assert_eq!(
            abort.data(),
            &[0x80, 0x41, 0x60, 0x00, 0x00, 0x00, 0x04, 0x05]
        );
        assert!(!c.is_busy());
        assert!(e.to_string().contains("node 1"));
        assert!(e.to_string().contains("0x6041"));
    }

    #[test]
    fn client_ignores_foreign_and_stale_replies() {
        let mut c = SdoClient::new(n1(), Duration::from_millis(10));
        c.download(0x6060, 0, SdoValue::I8(10), MonoTime::ZERO)
            .unwrap();
        let n2 = NodeId::new(2).unwrap();
        assert_eq!(c.on_frame(&download_response(n2, 0x6060, 0)), None);
        assert_eq!(c.on_frame(&download_response(n1(), 0x1017, 0)), None);
        // An upload reply to a download is a protocol error.
        let r = c.on_frame(&upload_response(n1(), 0x6060, 0, SdoData::from_slice(&[1])));
        assert!(matches!(r, Some(Err(SdoError::Protocol { .. }))));
        // ... and queues the client's abort.
        assert_eq!(c.next_request().unwrap().data()[0], 0x80);
        c.upload(0x1000, 0, MonoTime::ZERO).unwrap();
        // A block transfer answer is not spoken here.
        let block = CanFrame::from_array(0x581, 8, [0xC4, 0x00, 0x10, 0, 10, 0, 0, 0]);
        assert!(matches!(
            c.on_frame(&block),
            Some(Err(SdoError::Protocol { .. }))
        ));
    }

    /// A server over a small object store: one string, one u32.
    struct Store {
        name: SdoBuffer,
        value: u32,
    }

    impl ObjectAccess for Store {
        fn read(&mut self, index: u16, _sub: u8) -> Result<SdoBuffer, SdoAbortCode> {
            match index {
                0x1008 => Ok(self.name),
                0x2000 => Ok(SdoData::from_slice(&self.value.to_le_bytes()).into()),
                _ => Err(SdoAbortCode::NO_OBJECT),
            }
        }
        fn check_write(
            &mut self,
            index: u16,
            _sub: u8,
            size: Option<u32>,
        ) -> Result<(), SdoAbortCode> {
            match (index, size) {
                (0x1008, Some(n)) if n as usize > 40 => Err(SdoAbortCode::TOO_LONG),
                (0x1008, _) => Ok(()),
                (0x2000, _) => Err(SdoAbortCode::TYPE_MISMATCH),
                _ => Err(SdoAbortCode::NO_OBJECT),
            }
        }
        fn write(&mut self, index: u16, _sub: u8, data: &SdoBuffer) -> Result<(), SdoAbortCode> {
            match index {
                0x1008 => self.name = *data,
                0x2000 => self.value = data.as_u32(),
                _ => return Err(SdoAbortCode::NO_OBJECT),
            }
            Ok(())
        }
    }

    /// Runs a transfer between client and server; returns the frames of
    /// both sides and the outcome.
    fn exchange(
        c: &mut SdoClient,
        s: &mut SdoServer,
        store: &mut Store,
        first: CanFrame,
    ) -> (usize, Result<SdoResponse, SdoError>) {
        let mut req = first;
        for frames in 1.. {
            let (node, r) = decode_request(&req).unwrap();
            assert_eq!(node, n1());
            let (reply, _) = s.on_request(r, store);
            if let Some(done) = c.on_frame(&reply.unwrap()) {
                return (frames, done);
            }
            req = c.next_request().expect("the client goes on");
        }
        unreachable!()
    }

    #[test]
    fn segmented_upload_and_download_between_client_and_server() {
        let name = b"mbfc virtual CiA 402 drive";
        let mut store = Store {
            name: SdoBuffer::from_slice(name).unwrap(),
            value: 7,
        };
        let mut s = SdoServer::new(n1());
        let mut c = SdoClient::new(n1(), Duration::from_secs(1));
        // Upload: initiate, then 26 bytes in 4 segments of 7 (toggle 0101).
        let up = c.upload(0x1008, 0, MonoTime::now()).unwrap();
        let (frames, r) = exchange(&mut c, &mut s, &mut store, up);
        assert_eq!(frames, 5);
        assert!(matches!(r, Ok(SdoResponse::Uploaded { index: 0x1008, .. })));
        assert_eq!(c.uploaded(), name);
        // Expedited stays expedited: one frame.
        let up = c.upload(0x2000, 0, MonoTime::now()).unwrap();
        let (frames, r) = exchange(&mut c, &mut s, &mut store, up);
        assert_eq!(frames, 1);
        assert_eq!(c.uploaded(), &7u32.to_le_bytes());
        assert!(r.is_ok());
        // Download of 15 bytes: initiate, then segments of 7, 7, 1.
        let down = c
            .download_bytes(0x1008, 0, b"axis 1 shoulder", MonoTime::now())
            .unwrap();
        assert_eq!(down.data()[0], 0x21);
        let (frames, r) = exchange(&mut c, &mut s, &mut store, down);
        assert_eq!(frames, 4);
        assert_eq!(
            r,
            Ok(SdoResponse::Downloaded {
                index: 0x1008,
                sub: 0
            })
        );
        assert_eq!(store.name.as_slice(), b"axis 1 shoulder");
        // The server refuses at the start when the object cannot take it.
        let big = [b'x'; 41];
        let down = c.download_bytes(0x1008, 0, &big, MonoTime::now()).unwrap();
        let (_, r) = exchange(&mut c, &mut s, &mut store, down);
        assert!(matches!(
            r,
            Err(SdoError::Aborted {
                code: SdoAbortCode::TOO_LONG,
                ..
            })
        ));
        // An empty string: segmented, one empty last segment.
        store.name = SdoBuffer::new();
        let up = c.upload(0x1008, 0, MonoTime::now()).unwrap();
        let (frames, r) = exchange(&mut c, &mut s, &mut store, up);
        assert_eq!(frames, 2);
        assert!(r.is_ok());
        assert!(c.uploaded().is_empty());
        assert!(!s.is_busy());
    }

    #[test]
    fn a_toggle_bit_that_does_not_alternate_is_aborted() {
        let mut store = Store {
            name: SdoBuffer::from_slice(b"0123456789abcdef").unwrap(),
            value: 0,
        };
        let mut s = SdoServer::new(n1());
        let (reply, _) = s.on_request(
            SdoRequest::Upload {
                index: 0x1008,
                sub: 0,
            },
            &mut store,
        );
        assert_eq!(reply.unwrap().data()[0], 0x41);
        assert_eq!(reply.unwrap().data()[4], 16, "size indicated");
        let first = upload_segment_request(n1(), false);
        let (reply, _) = s.on_request(decode_request(&first).unwrap().1, &mut store);
        assert_eq!(reply.unwrap().data()[0] & 0x10, 0);
        // The same toggle again: the server aborts with 0x05030000.
        let (reply, done) = s.on_request(decode_request(&first).unwrap().1, &mut store);
        let (_, r) = decode_reply(&reply.unwrap()).unwrap();
        assert_eq!(
            r,
            SdoReply::Abort {
                index: 0x1008,
                sub: 0,
                code: SdoAbortCode::TOGGLE_BIT
            }
        );
        assert_eq!(done.unwrap().abort, Some(SdoAbortCode::TOGGLE_BIT));
        // A segment outside any transfer: command specifier not valid.
        let (reply, _) = s.on_request(decode_request(&first).unwrap().1, &mut store);
        let (_, r) = decode_reply(&reply.unwrap()).unwrap();
        assert!(matches!(
            r,
            SdoReply::Abort {
                code: SdoAbortCode::BAD_COMMAND,
                ..
            }
        ));
        // The client side: a segment with the wrong toggle fails and aborts.
        let mut c = SdoClient::new(n1(), Duration::from_secs(1));
        c.upload(0x1008, 0, MonoTime::now()).unwrap();
        assert_eq!(
            c.on_frame(&segmented_upload_response(n1(), 0x1008, 0, 16)),
            None
        );
        assert_eq!(c.next_request().unwrap().data()[0], 0x60);
        let wrong = upload_segment_response(n1(), true, b"0123456", false);
        assert!(matches!(
            c.on_frame(&wrong),
            Some(Err(SdoError::Protocol { .. }))
        ));
        let abort = c.next_request().unwrap();
        assert_eq!(&abort.data()[4..], &0x0503_0000u32.to_le_bytes());
        // An upload longer than the client's buffer is refused up front.
        c.upload(0x1008, 0, MonoTime::now()).unwrap();
        let huge = segmented_upload_response(n1(), 0x1008, 0, 10_000);
        assert!(matches!(
            c.on_frame(&huge),
            Some(Err(SdoError::TooLong { size: 10_000, .. }))
        ));
    }

    #[test]
    fn server_side_decode() {
        let f = download_request(n1(), 0x1017, 0, SdoValue::U16(50).data());
        assert_eq!(
            decode_request(&f),
            Some((
                n1(),
                SdoRequest::Download {
                    index: 0x1017,
                    sub: 0,
                    data: SdoData::from_slice(&[50, 0])
                }
            ))
        );
        let up = upload_request(n1(), 0x6041, 0);
        assert_eq!(
            decode_request(&up),
            Some((
                n1(),
                SdoRequest::Upload {
                    index: 0x6041,
                    sub: 0
                }
            ))
        );
        // Expedited without size indication carries 4 bytes.
        let f = CanFrame::from_array(0x601, 8, [0x22, 0x06, 0x10, 0, 1, 2, 3, 4]);
        assert_eq!(
            decode_request(&f),
            Some((
                n1(),
                SdoRequest::Download {
                    index: 0x1006,
                    sub: 0,
                    data: SdoData::from_slice(&[1, 2, 3, 4])
                }
            ))
        );
        // Segmented download initiation, with the size.
        let f = CanFrame::from_array(0x601, 8, [0x21, 0x08, 0x10, 0, 9, 0, 0, 0]);
        assert_eq!(
            decode_request(&f),
            Some((
                n1(),
                SdoRequest::SegmentedDownload {
                    index: 0x1008,
                    sub: 0,
                    size: Some(9)
                }
            ))
        );
        // A download segment: toggle 1, 3 bytes, last.
        let f = download_segment(n1(), true, b"abc", true);
        assert_eq!(f.data()[0], 0x19);
        let Some((_, SdoRequest::DownloadSegment(seg))) = decode_request(&f) else {
            panic!("{f:?}");
        };
        assert!(seg.toggle && seg.last);
        assert_eq!(seg.data(), b"abc");
        // Block download initiation is unsupported.
        let f = CanFrame::from_array(0x601, 8, [0xC6, 0x08, 0x10, 0, 9, 0, 0, 0]);
        assert!(matches!(
            decode_request(&f),
            Some((_, SdoRequest::Unsupported { command: 0xC6, .. }))
        ));
        let a = client_abort(n1(), 0x6040, 0, SdoAbortCode::TIMEOUT);
        assert_eq!(
            decode_request(&a),
            Some((
                n1(),
                SdoRequest::Abort {
                    index: 0x6040,
                    sub: 0,
                    code: SdoAbortCode::TIMEOUT
                }
            ))
        );
        assert_eq!(
            decode_request(&CanFrame::new(0x601, &[0x40]).unwrap()),
            None
        );
    }

    #[test]
    fn abort_texts() {
        assert_eq!(
            SdoAbortCode::NO_OBJECT.description(),
            "object does not exist in the object dictionary"
        );
        assert!(SdoAbortCode(0x0609_0011).to_string().contains("sub-index"));
        assert_eq!(
            SdoAbortCode(0x1234_5678).description(),
            "unknown abort code"
        );
    }
}
