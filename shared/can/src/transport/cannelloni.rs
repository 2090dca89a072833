//! The cannelloni v2 UDP packet format, as pure encode/decode functions.
//!
//! Wire format (all big-endian), byte-compatible with the `cannelloni`
//! tool so an emulated bus can be bridged to real hardware:
//!
//! ```text
//! header:  version=2 (u8) | op_code=0 DATA (u8) | seq (u8) | count (u16)
//! frame:   can_id (u32, Linux EFF/RTR/ERR flags) | len (u8)
//!          [flags (u8) if len & 0x80: CAN FD]    | data (len & 0x7F bytes;
//!          none for RTR frames)
//! ```
//!
//! CAN FD frames are parsed past (so a mixed packet still yields its
//! classic frames) but reported as [`CannelloniError::FdUnsupported`].

use std::fmt;

use crate::frame::{CAN_RTR_FLAG, CanFrame};

/// Protocol version written and accepted.
pub const VERSION: u8 = 2;
/// Op code of a data packet (cannelloni's `enum op_codes {DATA, ACK, NACK}`).
pub const OP_DATA: u8 = 0;
/// Header length in bytes.
pub const HEADER_LEN: usize = 5;
/// Length of a frame's `can_id` + `len` fields.
pub const FRAME_BASE_LEN: usize = 5;
/// `len` flag marking a CAN FD frame.
pub const CANFD_FRAME: u8 = 0x80;
/// Largest UDP payload we emit by default (Ethernet MTU minus IP/UDP headers),
/// and cannelloni's default buffer size order of magnitude.
pub const DEFAULT_MAX_PACKET: usize = 1472;

/// Packet header fields.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PacketHeader {
    /// Protocol version (2).
    pub version: u8,
    /// Operation code (0: DATA).
    pub op_code: u8,
    /// Sequence number, wrapping at 256.
    pub seq: u8,
    /// Frames in the packet.
    pub count: u16,
}

/// Malformed or unsupported packet content.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CannelloniError {
    /// Shorter than the 5-byte header.
    ShortHeader {
        /// Bytes received.
        len: usize,
    },
    /// Not protocol version 2.
    BadVersion {
        /// The version received.
        version: u8,
    },
    /// Not a DATA packet.
    BadOpCode {
        /// The op code received.
        op_code: u8,
    },
    /// The packet ends inside frame `index`.
    Truncated {
        /// The frame's position in the packet.
        index: u16,
    },
    /// A classic frame with a length above 8.
    BadLength {
        /// The frame's position in the packet.
        index: u16,
        /// The length given.
        len: u8,
    },
    /// A well-formed frame whose id/flags are not a valid classic frame.
    BadFrame {
        /// The frame's position in the packet.
        index: u16,
        /// The frame's CAN id field.
        can_id: u32,
    },
    /// A CAN FD frame (skipped: this crate speaks classic CAN).
    FdUnsupported {
        /// The frame's position in the packet.
        index: u16,
        /// The frame's CAN id field.
        can_id: u32,
    },
    /// The output buffer cannot hold the packet.
    BufferTooSmall {
        /// Bytes the packet needs.
        needed: usize,
        /// Bytes the buffer has.
        available: usize,
    },
    /// More than 65535 frames.
    TooManyFrames,
}

impl fmt::Display for CannelloniError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            CannelloniError::ShortHeader { len } => {
                write!(
                    f,
                    "cannelloni packet of {len} bytes is shorter than its header"
                )
            }
            CannelloniError::BadVersion { version } => {
                write!(f, "cannelloni packet version {version}, expected {VERSION}")
            }
            CannelloniError::BadOpCode { op_code } => {
                write!(f, "cannelloni op code {op_code}, expected DATA ({OP_DATA})")
            }
            CannelloniError::Truncated { index } => {
                write!(f, "cannelloni packet truncated in frame {index}")
            }
            CannelloniError::BadLength { index, len } => {
                write!(
                    f,
                    "cannelloni frame {index}: classic frame length {len} > 8"
                )
            }
            CannelloniError::BadFrame { index, can_id } => {
                write!(f, "cannelloni frame {index}: invalid can_id {can_id:#010x}")
            }
            CannelloniError::FdUnsupported { index, can_id } => write!(
                f,
                "cannelloni frame {index} (can_id {can_id:#010x}) is CAN FD: not supported"
            ),
            CannelloniError::BufferTooSmall { needed, available } => write!(
                f,
                "cannelloni packet needs {needed} bytes, buffer holds {available}"
            ),
            CannelloniError::TooManyFrames => write!(f, "more than 65535 frames in one packet"),
        }
    }
}

impl std::error::Error for CannelloniError {}

/// Bytes one frame takes on the wire.
pub fn encoded_frame_len(f: &CanFrame) -> usize {
    FRAME_BASE_LEN
        + if f.is_remote() {
            0
        } else {
            usize::from(f.len())
        }
}

/// Writes one frame at the start of `out`; returns the bytes written.
pub fn encode_frame(f: &CanFrame, out: &mut [u8]) -> Result<usize, CannelloniError> {
    let n = encoded_frame_len(f);
    if out.len() < n {
        return Err(CannelloniError::BufferTooSmall {
            needed: n,
            available: out.len(),
        });
    }
    out[0..4].copy_from_slice(&f.linux_id().to_be_bytes());
    out[4] = f.len();
    if !f.is_remote() {
        out[5..n].copy_from_slice(f.data());
    }
    Ok(n)
}

/// Writes a complete packet (header + `frames`) into `out`; returns its
/// length.
pub fn encode_packet(
    seq: u8,
    frames: &[CanFrame],
    out: &mut [u8],
) -> Result<usize, CannelloniError> {
    let mut w = PacketWriter::new(out)?;
    for f in frames {
        w.push(f)?;
    }
    Ok(w.finish(seq))
}

/// Incremental packet builder over a caller-owned buffer (no allocation),
/// for batching frames of one cycle into one datagram.
#[derive(Debug)]
pub struct PacketWriter<'a> {
    buf: &'a mut [u8],
    pos: usize,
    count: u16,
}

impl<'a> PacketWriter<'a> {
    /// Starts a packet in `buf` (at least [`HEADER_LEN`] bytes).
    pub fn new(buf: &'a mut [u8]) -> Result<PacketWriter<'a>, CannelloniError> {
        if buf.len() < HEADER_LEN {
            return Err(CannelloniError::BufferTooSmall {
                needed: HEADER_LEN,
                available: buf.len(),
            });
        }
        Ok(PacketWriter {
            buf,
            pos: HEADER_LEN,
            count: 0,
        })
    }

    /// Appends a frame; `BufferTooSmall` leaves the packet unchanged.
    pub fn push(&mut self, f: &CanFrame) -> Result<(), CannelloniError> {
        if self.count == u16::MAX {
            return Err(CannelloniError::TooManyFrames);
        }
        let n = encode_frame(f, &mut self.buf[self.pos..])?;
        self.pos += n;
        self.count += 1;
        Ok(())
    }

    /// Frames appended so far.
    pub fn count(&self) -> u16 {
        self.count
    }

    /// Bytes used so far, header included.
    pub fn len(&self) -> usize {
        self.pos
    }

    /// True if no frame has been appended.
    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// Writes the header; returns the packet length.
    pub fn finish(self, seq: u8) -> usize {
        self.buf[0] = VERSION;
        self.buf[1] = OP_DATA;
        self.buf[2] = seq;
        self.buf[3..5].copy_from_slice(&self.count.to_be_bytes());
        self.pos
    }
}

/// Parses and checks the header.
pub fn decode_header(buf: &[u8]) -> Result<PacketHeader, CannelloniError> {
    if buf.len() < HEADER_LEN {
        return Err(CannelloniError::ShortHeader { len: buf.len() });
    }
    let h = PacketHeader {
        version: buf[0],
        op_code: buf[1],
        seq: buf[2],
        count: u16::from_be_bytes([buf[3], buf[4]]),
    };
    if h.version != VERSION {
        return Err(CannelloniError::BadVersion { version: h.version });
    }
    if h.op_code != OP_DATA {
        return Err(CannelloniError::BadOpCode { op_code: h.op_code });
    }
    Ok(h)
}

/// Decodes a packet: the header and an iterator over its frames.
///
/// The iterator yields one `Result` per frame; after a `Truncated` error it
/// stops, after other per-frame errors it continues with the next frame.
pub fn decode_packet(buf: &[u8]) -> Result<(PacketHeader, FrameIter<'_>), CannelloniError> {
    let h = decode_header(buf)?;
    Ok((
        h,
        FrameIter {
            buf,
            pos: HEADER_LEN,
            index: 0,
            count: h.count,
        },
    ))
}

/// Iterator over the frames of a packet (borrowing the packet buffer).
#[derive(Clone, Debug)]
pub struct FrameIter<'a> {
    buf: &'a [u8],
    pos: usize,
    index: u16,
    count: u16,
}

impl FrameIter<'_> {
    /// A position-independent cursor (for callers that keep the packet in a
    /// buffer of their own and decode one frame at a time).
    pub fn cursor(&self) -> FrameCursor {
        FrameCursor {
            pos: self.pos,
            index: self.index,
            count: self.count,
        }
    }
}

/// Where decoding stopped: lets a receiver keep the datagram in its own
/// buffer and pull frames lazily without a self-referential struct.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FrameCursor {
    pos: usize,
    index: u16,
    count: u16,
}

impl FrameCursor {
    /// An exhausted cursor.
    pub const DONE: FrameCursor = FrameCursor {
        pos: 0,
        index: 0,
        count: 0,
    };

    /// True when all frames were consumed.
    pub fn is_done(&self) -> bool {
        self.index >= self.count
    }

    /// Decodes the next frame of `buf` (the same packet the cursor came
    /// from).
    pub fn next_frame(&mut self, buf: &[u8]) -> Option<Result<CanFrame, CannelloniError>> {
        let mut it = FrameIter {
            buf,
            pos: self.pos,
            index: self.index,
            count: self.count,
        };
        let r = it.next();
        *self = it.cursor();
        r
    }
}

impl Iterator for FrameIter<'_> {
    type Item = Result<CanFrame, CannelloniError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.index >= self.count {
            return None;
        }
        let index = self.index;
        self.index += 1;
        let rest = self.buf.get(self.pos..).unwrap_or(&[]);
        if rest.len() < FRAME_BASE_LEN {
            self.index = self.count;
            return Some(Err(CannelloniError::Truncated { index }));
        }
        let can_id = u32::from_be_bytes([rest[0], rest[1], rest[2], rest[3]]);
        let len_byte = rest[4];
        let mut p = FRAME_BASE_LEN;
        let fd = len_byte & CANFD_FRAME != 0;
        if fd {
            if rest.len() < p + 1 {
                self.index = self.count;
                return Some(Err(CannelloniError::Truncated { index }));
            }
            p += 1; // FD flags byte
        }
        let len = len_byte & !CANFD_FRAME;
        let data_len = if can_id & CAN_RTR_FLAG != 0 {
            0
        } else {
            usize::from(len)
        };
        if rest.len() < p + data_len {
            self.index = self.count;
            return Some(Err(CannelloniError::Truncated { index }));
        }
        let payload = &rest[p..p + data_len];
        self.pos += p + data_len;
        if fd {
            return Some(Err(CannelloniError::FdUnsupported { index, can_id }));
        }
        if len > 8 {
            return Some(Err(CannelloniError::BadLength { index, len }));
        }
        let mut data = [0u8; 8];
        data[..payload.len()].copy_from_slice(payload);
        Some(
            CanFrame::from_linux(can_id, len, data)
                .map_err(|_| CannelloniError::BadFrame { index, can_id }),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::BusError;

    #[test]
    fn encode_known_bytes() {
        let frames = [
            CanFrame::new(0x123, &[0xDE, 0xAD]).unwrap(),
            CanFrame::new_extended(0x1234_5678, &[1]).unwrap(),
            CanFrame::new_remote(0x701, false, 1).unwrap(),
            BusError::BusOff.to_frame(),
        ];
        let mut buf = [0u8; 128];
        let n = encode_packet(7, &frames, &mut buf).unwrap();
        #[rustfmt::skip]
        let expect: &[u8] = &[
            2, 0, 7, 0, 4,
            0x00, 0x00, 0x01, 0x23, 2, 0xDE, 0xAD,
            0x92, 0x34, 0x56, 0x78, 1, 0x01,
            0x40, 0x00, 0x07, 0x01, 1,
            0x20, 0x00, 0x00, 0x40, 8, 0, 0, 0, 0, 0, 0, 0, 0,
        ];
        assert_eq!(&buf[..n], expect);
        let (h, it) = decode_packet(expect).unwrap();
        assert_eq!(
            h,
            PacketHeader {
                version: 2,
                op_code: 0,
                seq: 7,
                count: 4
            }
        );
        let got: Vec<_> = it.map(Result::unwrap).collect();
        assert_eq!(got, frames);
    }

    #[test]
    fn decode_fd_is_skipped_and_rest_decoded() {
        #[rustfmt::skip]
        let pkt: &[u8] = &[
            2, 0, 1, 0, 2,
            0x00, 0x00, 0x01, 0x00, 0x80 | 12, 0x01, 0,1,2,3,4,5,6,7,8,9,10,11,
            0x00, 0x00, 0x02, 0x01, 1, 0xAA,
        ];
        let (_, mut it) = decode_packet(pkt).unwrap();
        assert_eq!(
            it.next(),
            Some(Err(CannelloniError::FdUnsupported {
                index: 0,
                can_id: 0x100
            }))
        );
        assert_eq!(it.next(), Some(Ok(CanFrame::new(0x201, &[0xAA]).unwrap())));
        assert_eq!(it.next(), None);
    }

    #[test]
    fn decode_rejects_bad_headers_and_truncation() {
        assert_eq!(
            decode_header(&[2, 0, 0]),
            Err(CannelloniError::ShortHeader { len: 3 })
        );
        assert_eq!(
            decode_header(&[1, 0, 0, 0, 0]),
            Err(CannelloniError::BadVersion { version: 1 })
        );
        assert_eq!(
            decode_header(&[2, 1, 0, 0, 0]),
            Err(CannelloniError::BadOpCode { op_code: 1 })
        );
        let (_, mut it) = decode_packet(&[2, 0, 0, 0, 2, 0, 0, 1, 0, 4, 1, 2]).unwrap();
        assert_eq!(
            it.next(),
            Some(Err(CannelloniError::Truncated { index: 0 }))
        );
        assert_eq!(it.next(), None);
        let (_, mut it) =
            decode_packet(&[2, 0, 0, 0, 1, 0, 0, 1, 0, 9, 0, 0, 0, 0, 0, 0, 0, 0, 0]).unwrap();
        assert_eq!(
            it.next(),
            Some(Err(CannelloniError::BadLength { index: 0, len: 9 }))
        );
        let (_, mut it) = decode_packet(&[2, 0, 0, 0, 1, 0, 0, 0x08, 0, 0]).unwrap();
        assert_eq!(
            it.next(),
            Some(Err(CannelloniError::BadFrame {
                index: 0,
                can_id: 0x800
            }))
        );
    }

    #[test]
    fn writer_reports_full_buffer() {
        let mut buf = [0u8; 12];
        let mut w = PacketWriter::new(&mut buf).unwrap();
        w.push(&CanFrame::new(1, &[1, 2]).unwrap()).unwrap();
        assert!(matches!(
            w.push(&CanFrame::new(1, &[1]).unwrap()),
            Err(CannelloniError::BufferTooSmall { .. })
        ));
        assert_eq!(w.count(), 1);
        assert_eq!(w.finish(0), 12);
        assert!(PacketWriter::new(&mut [0u8; 4]).is_err());
    }

    #[test]
    fn cursor_walks_like_iterator() {
        let frames = [
            CanFrame::new(0x1, &[1]).unwrap(),
            CanFrame::new(0x2, &[2, 2]).unwrap(),
        ];
        let mut buf = [0u8; 64];
        let n = encode_packet(0, &frames, &mut buf).unwrap();
        let (_, it) = decode_packet(&buf[..n]).unwrap();
        let mut c = it.cursor();
        assert_eq!(c.next_frame(&buf[..n]), Some(Ok(frames[0])));
        assert_eq!(c.next_frame(&buf[..n]), Some(Ok(frames[1])));
        assert!(c.is_done());
        assert_eq!(c.next_frame(&buf[..n]), None);
    }
}
