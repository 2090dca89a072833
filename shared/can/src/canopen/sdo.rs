//! Expedited SDO (CiA 301 §7.2.4): request/response codecs for both sides
//! and a non-blocking client state machine.
//!
//! Only expedited transfers (≤ 4 bytes) are implemented: every object a
//! CiA 402 torque-mode start-up touches fits, and it keeps the codec free
//! of buffers. Segmented/block transfers are answered with an abort.

use std::fmt;
use std::time::Duration;

use super::{CobKind, NodeId, classify, cob};
use crate::frame::CanFrame;
use crate::time::MonoTime;

/// A typed value for an expedited download.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SdoValue {
    U8(u8),
    I8(i8),
    U16(u16),
    I16(i16),
    U32(u32),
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

/// An SDO abort code (CiA 301 §7.2.4.3.17).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct SdoAbortCode(pub u32);

impl SdoAbortCode {
    pub const TOGGLE_BIT: SdoAbortCode = SdoAbortCode(0x0503_0000);
    pub const TIMEOUT: SdoAbortCode = SdoAbortCode(0x0504_0000);
    pub const BAD_COMMAND: SdoAbortCode = SdoAbortCode(0x0504_0001);
    pub const UNSUPPORTED_ACCESS: SdoAbortCode = SdoAbortCode(0x0601_0000);
    pub const WRITE_ONLY: SdoAbortCode = SdoAbortCode(0x0601_0001);
    pub const READ_ONLY: SdoAbortCode = SdoAbortCode(0x0601_0002);
    pub const NO_OBJECT: SdoAbortCode = SdoAbortCode(0x0602_0000);
    pub const NOT_MAPPABLE: SdoAbortCode = SdoAbortCode(0x0604_0041);
    pub const PDO_TOO_LONG: SdoAbortCode = SdoAbortCode(0x0604_0042);
    pub const TYPE_MISMATCH: SdoAbortCode = SdoAbortCode(0x0607_0010);
    pub const NO_SUBINDEX: SdoAbortCode = SdoAbortCode(0x0609_0011);
    pub const INVALID_VALUE: SdoAbortCode = SdoAbortCode(0x0609_0030);
    pub const VALUE_TOO_HIGH: SdoAbortCode = SdoAbortCode(0x0609_0031);
    pub const VALUE_TOO_LOW: SdoAbortCode = SdoAbortCode(0x0609_0032);
    pub const GENERAL: SdoAbortCode = SdoAbortCode(0x0800_0000);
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
    Busy { node: NodeId },
    /// No response before the deadline.
    Timeout { node: NodeId, index: u16, sub: u8 },
    /// The server aborted the transfer.
    Aborted {
        node: NodeId,
        index: u16,
        sub: u8,
        code: SdoAbortCode,
    },
    /// The server answered something this client does not speak.
    Protocol {
        node: NodeId,
        index: u16,
        sub: u8,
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

/// A request as seen by a server.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SdoRequest {
    /// Expedited download (write) of `data`.
    Download { index: u16, sub: u8, data: SdoData },
    /// Upload (read).
    Upload { index: u16, sub: u8 },
    /// The client aborted.
    Abort {
        index: u16,
        sub: u8,
        code: SdoAbortCode,
    },
    /// Segmented/block transfers and unknown command specifiers.
    Unsupported { index: u16, sub: u8, command: u8 },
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
        1 if cs & 0x02 != 0 => {
            let len = if cs & 0x01 != 0 {
                4 - ((cs >> 2) & 0x03)
            } else {
                4
            };
            SdoRequest::Download {
                index,
                sub,
                data: SdoData::from_slice(&d[4..4 + usize::from(len)]),
            }
        }
        2 => SdoRequest::Upload { index, sub },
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

/// A reply as seen by a client.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SdoReply {
    /// Download confirmed.
    DownloadAck { index: u16, sub: u8 },
    /// Expedited upload data.
    Upload { index: u16, sub: u8, data: SdoData },
    /// The server aborted.
    Abort {
        index: u16,
        sub: u8,
        code: SdoAbortCode,
    },
    /// Segmented upload initiation and unknown server command specifiers.
    Unsupported { index: u16, sub: u8, command: u8 },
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
        3 => SdoReply::DownloadAck { index, sub },
        2 if cs & 0x02 != 0 => {
            let len = if cs & 0x01 != 0 {
                4 - ((cs >> 2) & 0x03)
            } else {
                4
            };
            SdoReply::Upload {
                index,
                sub,
                data: SdoData::from_slice(&d[4..4 + usize::from(len)]),
            }
        }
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
    Downloaded { index: u16, sub: u8 },
    Uploaded { index: u16, sub: u8, data: SdoData },
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Pending {
    upload: bool,
    index: u16,
    sub: u8,
    deadline: MonoTime,
}

/// Non-blocking expedited SDO client for one server node.
///
/// Start a transfer (`download`/`upload` return the request frame to
/// send), feed every received frame to [`on_frame`](Self::on_frame) and
/// call [`poll`](Self::poll) with the current time to detect timeouts. One
/// transfer at a time, as CiA 301 allows per SDO channel.
#[derive(Clone, Copy, Debug)]
pub struct SdoClient {
    node: NodeId,
    timeout_ns: u64,
    pending: Option<Pending>,
}

impl SdoClient {
    /// A client for `node` with a per-transfer `timeout`.
    pub fn new(node: NodeId, timeout: Duration) -> SdoClient {
        SdoClient {
            node,
            timeout_ns: u64::try_from(timeout.as_nanos()).unwrap_or(u64::MAX),
            pending: None,
        }
    }

    /// The server node.
    pub fn node(&self) -> NodeId {
        self.node
    }

    /// True while a transfer waits for its response.
    pub fn is_busy(&self) -> bool {
        self.pending.is_some()
    }

    /// Starts an expedited download; returns the frame to send.
    pub fn download(
        &mut self,
        index: u16,
        sub: u8,
        value: SdoValue,
        now: MonoTime,
    ) -> Result<CanFrame, SdoError> {
        self.start(false, index, sub, now)?;
        Ok(download_request(self.node, index, sub, value.data()))
    }

    /// Starts an upload; returns the frame to send.
    pub fn upload(&mut self, index: u16, sub: u8, now: MonoTime) -> Result<CanFrame, SdoError> {
        self.start(true, index, sub, now)?;
        Ok(upload_request(self.node, index, sub))
    }

    fn start(&mut self, upload: bool, index: u16, sub: u8, now: MonoTime) -> Result<(), SdoError> {
        if self.pending.is_some() {
            return Err(SdoError::Busy { node: self.node });
        }
        self.pending = Some(Pending {
            upload,
            index,
            sub,
            deadline: now.add_nanos(self.timeout_ns),
        });
        Ok(())
    }

    /// Drops a pending transfer without notice.
    pub fn cancel(&mut self) {
        self.pending = None;
    }

    /// Feeds a received frame. Returns the outcome when it completes the
    /// pending transfer; frames for other nodes/objects are ignored.
    pub fn on_frame(&mut self, frame: &CanFrame) -> Option<Result<SdoResponse, SdoError>> {
        let p = self.pending?;
        let (node, reply) = decode_reply(frame)?;
        if node != self.node {
            return None;
        }
        let (index, sub) = match reply {
            SdoReply::DownloadAck { index, sub }
            | SdoReply::Upload { index, sub, .. }
            | SdoReply::Abort { index, sub, .. }
            | SdoReply::Unsupported { index, sub, .. } => (index, sub),
        };
        if (index, sub) != (p.index, p.sub) {
            // A late answer to an earlier, timed-out request.
            return None;
        }
        self.pending = None;
        let node = self.node;
        Some(match reply {
            SdoReply::DownloadAck { .. } if !p.upload => Ok(SdoResponse::Downloaded { index, sub }),
            SdoReply::Upload { data, .. } if p.upload => {
                Ok(SdoResponse::Uploaded { index, sub, data })
            }
            SdoReply::Abort { code, .. } => Err(SdoError::Aborted {
                node,
                index,
                sub,
                code,
            }),
            SdoReply::Unsupported { .. } if p.upload => Err(SdoError::Protocol {
                node,
                index,
                sub,
                reason: "server started a segmented upload (only expedited is supported)",
            }),
            _ => Err(SdoError::Protocol {
                node,
                index,
                sub,
                reason: "unexpected server command specifier",
            }),
        })
    }

    /// Checks the deadline. On timeout returns the error and the abort frame
    /// (0x05040000) to send, and frees the client.
    pub fn poll(&mut self, now: MonoTime) -> Option<(SdoError, CanFrame)> {
        let p = self.pending?;
        if now < p.deadline {
            return None;
        }
        self.pending = None;
        Some((
            SdoError::Timeout {
                node: self.node,
                index: p.index,
                sub: p.sub,
            },
            client_abort(self.node, p.index, p.sub, SdoAbortCode::TIMEOUT),
        ))
    }

    /// The deadline of the pending transfer.
    pub fn deadline(&self) -> Option<MonoTime> {
        self.pending.map(|p| p.deadline)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
        c.upload(0x1000, 0, MonoTime::ZERO).unwrap();
        let seg = CanFrame::from_array(0x581, 8, [0x41, 0x00, 0x10, 0, 10, 0, 0, 0]);
        assert!(matches!(
            c.on_frame(&seg),
            Some(Err(SdoError::Protocol { .. }))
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
        // Segmented download initiation is "unsupported".
        let f = CanFrame::from_array(0x601, 8, [0x21, 0x06, 0x10, 0, 9, 0, 0, 0]);
        assert!(matches!(
            decode_request(&f),
            Some((_, SdoRequest::Unsupported { command: 0x21, .. }))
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
